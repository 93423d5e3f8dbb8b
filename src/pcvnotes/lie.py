"""Rotations and motions as Lie groups: skew/vee, exp and log on SO(3) and SE(3), V(r).

Conventions (book: :doc:`/book/notation`): a rotation vector ``r`` has angle ``|r|`` and axis
``r/|r|``; ``R(r) = exp(S(r))``. A motion is the 4x4 matrix ``M = [[R, T], [0, 1]]`` acting on
homogeneous points, ``X' = M X``. Its exponential twist is ``s = (r, t)`` (rotation part first) with
``M = exp(hat(s))``, so ``R = R(r)`` (5.57) and ``T = V(r) t`` (Förstner note 5, (5.56), (5.58)).

All functions accept leading batch axes and broadcast; they never loop in Python. The closed forms
switch to Taylor series near angle 0 and to the symmetric part of ``R`` near angle pi, where the
textbook formulas lose all precision.
"""

import numpy as np

from .errors import NotARotationError, SingularMatrixError
from .validation import check_matrices, check_rotation, check_vectors

__all__ = [
    "skew",
    "vee",
    "so3_exp",
    "so3_log",
    "so3_left_jacobian",
    "so3_left_jacobian_inv",
    "se3_hat",
    "se3_vee",
    "se3_exp",
    "se3_log",
    "se3_adjoint",
    "motion_matrix",
    "motion_inverse",
    "check_rotation",
    "procrustes_rotation",
]

# Below this angle the coefficient functions use their Taylor series; the first omitted term
# (theta^8) is below 1e-18 relative there, while the closed forms would lose up to 1e-12 to
# cancellation.
_SMALL = 1e-2


def skew(v):
    """Skew-symmetric matrix ``S(v)`` with ``S(v) w = v x w``.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = check_vectors(v, 3, "v")
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def vee(S):
    """Inverse of :func:`skew`: the vector of the antisymmetric part of ``S``, shape (..., 3)."""
    S = check_matrices(S, (3, 3), "S")
    A = 0.5 * (S - np.swapaxes(S, -1, -2))
    return np.stack([A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]], -1)


def _angle(r):
    return np.linalg.norm(r, axis=-1)


def _coefficients(theta):
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3, each robust at t -> 0."""
    t2 = theta * theta
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1 - t2 / 6 + t2**2 / 120 - t2**3 / 5040, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24 + t2**2 / 720 - t2**3 / 40320, (1 - np.cos(safe)) / safe**2)
    c = np.where(small, 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880,
                 (safe - np.sin(safe)) / safe**3)
    return a, b, c


def so3_exp(r):
    """Rotation ``R(r) = exp(S(r)) = I + sin(t)/t S + (1-cos t)/t^2 S^2`` (Rodrigues, (5.57)).

    Parameters
    ----------
    r : array_like, shape (..., 3)
        Rotation vector, angle ``t = |r|`` in radians.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    r = check_vectors(r, 3, "r")
    a, b, _ = _coefficients(_angle(r))
    S = skew(r)
    return np.eye(3) + a[..., None, None] * S + b[..., None, None] * (S @ S)


def so3_log(R):
    """Rotation vector ``r`` with ``so3_exp(r) = R`` and angle ``|r|`` in ``[0, pi]``.

    The angle is taken from ``atan2(|w|, (tr R - 1)/2)`` with ``w = vee(R)``, accurate at every
    angle. For angles above pi/2 the axis is read from the symmetric part
    ``(R + R^T)/2 = cos(t) I + (1 - cos t) a a^T``, since ``w = sin(t) a`` vanishes at pi. At
    exactly pi, ``r`` and ``-r`` are the same rotation; either may be returned.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    R = check_rotation(R)
    w = vee(R)
    sin_t = np.linalg.norm(w, axis=-1)
    cos_t = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1)
    theta = np.arctan2(sin_t, cos_t)
    a, _, _ = _coefficients(theta)
    r_small = w / a[..., None]

    # axis from the symmetric part, using the column with the largest diagonal entry
    one_minus_cos = np.maximum(1 - cos_t, 1.0)[..., None, None]  # only used where cos_t < 0
    B = (0.5 * (R + np.swapaxes(R, -1, -2)) - cos_t[..., None, None] * np.eye(3)) / one_minus_cos
    k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
    col = np.take_along_axis(B, k[..., None, None].repeat(3, -1), axis=-2)[..., 0, :]
    norm = np.linalg.norm(col, axis=-1, keepdims=True)
    axis = col / np.where(norm > 0, norm, 1.0)
    sign = np.where(np.sum(axis * w, axis=-1) < 0, -1.0, 1.0)
    r_large = (sign * theta)[..., None] * axis
    return np.where((cos_t < 0)[..., None], r_large, r_small)


def so3_left_jacobian(r):
    """``V(r) = I + (1-cos t)/t^2 S(r) + (t - sin t)/t^3 S(r)^2`` (note 5, (5.58), corrected).

    The note prints the last coefficient as ``(1 - sin t)/t^3``; the series
    ``sum_n S^n/(n+1)!`` it gives in the same line sums to ``(t - sin t)/t^3`` (see the errata).

    It is the left Jacobian of SO(3) and maps the translational part ``t`` of the exponential
    twist to the translation ``T = V(r) t`` of the motion.

    Parameters
    ----------
    r : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    r = check_vectors(r, 3, "r")
    _, b, c = _coefficients(_angle(r))
    S = skew(r)
    return np.eye(3) + b[..., None, None] * S + c[..., None, None] * (S @ S)


def so3_left_jacobian_inv(r):
    """``V(r)^-1 = I - S(r)/2 + (1 - (t/2) cot(t/2))/t^2 S(r)^2``, the inverse of (5.58).

    The note gives no closed form of the inverse; this one is checked by ``V V^-1 = I`` in the
    tests at angles from 0 to pi.

    Raises
    ------
    SingularMatrixError
        For angles at a nonzero multiple of 2 pi, where ``V`` is singular.
    """
    r = check_vectors(r, 3, "r")
    theta = _angle(r)
    half = 0.5 * theta
    if np.any((theta > np.pi) & (np.abs(np.sin(half)) < 1e-8)):
        raise SingularMatrixError("V(r) is singular at angles that are nonzero multiples of 2 pi")
    t2 = theta * theta
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    d = np.where(
        small,
        1 / 12 + t2 / 720 + t2**2 / 30240 + t2**3 / 1209600,
        (1 - 0.5 * safe * np.cos(0.5 * safe) / np.sin(0.5 * safe)) / safe**2,
    )
    S = skew(r)
    return np.eye(3) - 0.5 * S + d[..., None, None] * (S @ S)


def se3_hat(s):
    """4x4 matrix ``[[S(r), t], [0, 0]]`` of the twist ``s = (r, t)``, shape (..., 4, 4)."""
    s = check_vectors(s, 6, "s")
    X = np.zeros(s.shape[:-1] + (4, 4))
    X[..., :3, :3] = skew(s[..., :3])
    X[..., :3, 3] = s[..., 3:]
    return X


def se3_vee(X):
    """Inverse of :func:`se3_hat`: ``(r, t)`` from a 4x4 Lie algebra matrix, shape (..., 6)."""
    X = check_matrices(X, (4, 4), "X")
    return np.concatenate([vee(X[..., :3, :3]), X[..., :3, 3]], -1)


def motion_matrix(R, T):
    """Homogeneous motion ``[[R, T], [0, 1]]`` (..., 4, 4) from R (..., 3, 3) and T (..., 3)."""
    R = check_matrices(R, (3, 3), "R")
    T = check_vectors(T, 3, "T")
    shape = np.broadcast_shapes(R.shape[:-2], T.shape[:-1])
    M = np.zeros(shape + (4, 4))
    M[..., :3, :3] = R
    M[..., :3, 3] = T
    M[..., 3, 3] = 1.0
    return M


def _check_motion(M, name="M"):
    M = check_matrices(M, (4, 4), name)
    if np.any(np.abs(M[..., 3, :] - [0, 0, 0, 1]) > 1e-12):
        raise NotARotationError(f"{name} is not a motion: its last row must be (0, 0, 0, 1)")
    check_rotation(M[..., :3, :3], f"the rotation of {name}")
    return M


def motion_inverse(M):
    """Inverse motion ``[[R^T, -R^T T], [0, 1]]``, shape (..., 4, 4)."""
    M = _check_motion(M)
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    return motion_matrix(Rt, -(Rt @ M[..., :3, 3, None])[..., 0])


def se3_exp(s):
    """Motion ``M = exp(hat(s)) = [[R(r), V(r) t], [0, 1]]`` of the twist ``s = (r, t)``.

    Note 5, (5.56).

    Parameters
    ----------
    s : array_like, shape (..., 6)

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    s = check_vectors(s, 6, "s")
    r, t = s[..., :3], s[..., 3:]
    return motion_matrix(so3_exp(r), (so3_left_jacobian(r) @ t[..., None])[..., 0])


def se3_log(M):
    """Twist ``s = (r, t)`` (..., 6) with ``se3_exp(s) = M``, rotation angle in ``[0, pi]``."""
    M = _check_motion(M)
    r = so3_log(M[..., :3, :3])
    t = (so3_left_jacobian_inv(r) @ M[..., :3, 3, None])[..., 0]
    return np.concatenate([r, t], -1)


def se3_adjoint(M):
    """Adjoint ``Ad(M) = [[R, 0], [S(T) R, R]]``, so that ``M hat(s) M^-1 = hat(Ad(M) s)``.

    For the twist ordering ``s = (r, t)`` of this package. Shape (..., 6, 6).
    """
    M = _check_motion(M)
    R, T = M[..., :3, :3], M[..., :3, 3]
    A = np.zeros(M.shape[:-2] + (6, 6))
    A[..., :3, :3] = R
    A[..., 3:, 3:] = R
    A[..., 3:, :3] = skew(T) @ R
    return A


def procrustes_rotation(H, proper=True):
    """Rotation ``R`` maximizing ``tr(R H)`` for cross-covariances ``H = sum_k x_k y_k^T``.

    With ``H = U Gamma V^T``: ``R = V D U^T``, ``D = diag(1, 1, det(V U^T))`` (Arun et al. 1987,
    with the correction of Umeyama 1991), so that ``R`` is proper even for planar or reflected
    configurations; ``proper=False`` returns the orthogonal ``V U^T``, possibly a reflection. It
    minimizes ``sum_k ||y_k - R x_k||^2`` for centred point pairs and is the SVD step of absolute
    orientation (Davis et al. (21)-(23)) and of rotations from plane normals (note 8, (8.24)).

    Parameters
    ----------
    H : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    H = check_matrices(H, (3, 3), "H")
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    if proper:
        d = np.where(np.linalg.det(U) * np.linalg.det(V) < 0, -1.0, 1.0)
        V = V * np.stack([np.ones_like(d), np.ones_like(d), d], -1)[..., None, :]
    return V @ np.swapaxes(U, -1, -2)
