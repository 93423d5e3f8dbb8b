"""Rotations and motions as Lie groups: skew/vee, exp and log on SO(3) and SE(3), V(r).

Conventions (book: :doc:`/book/notation`): a rotation vector ``r`` has angle ``|r|`` and axis
``r/|r|``; ``R(r) = exp(S(r))``. A motion is the 4x4 matrix ``M = [[R, T], [0, 1]]`` acting on
homogeneous points, ``X' = M X``. Its exponential twist is ``s = (r, t)`` (rotation part first) with
``M = exp(hat(s))``, so ``R = R(r)`` (5.57) and ``T = V(r) t`` (Förstner note 5, (5.56), (5.58)).

All functions accept leading batch axes and broadcast; they never loop in Python. The closed forms
switch to Taylor series near angle 0 and to the symmetric part of ``R`` near angle pi, where the
textbook formulas lose all precision. They are written entry by entry (``S^2 = r r^T - |r|^2 I``)
instead of as batched 3x3 matrix products, which is several times faster for large batches.

Each public function validates its arguments once; the private kernels (leading underscore) do
not, and are what the other functions of the package call on arrays they have built or checked.
"""

import numpy as np

from .errors import DegenerateGeometryError, SingularMatrixError
from .validation import (
    check_batch,
    check_matrices,
    check_motion,
    check_rotation,
    check_vectors,
)

__all__ = [
    "skew",
    "vee",
    "so3_exp",
    "so3_log",
    "so3_cayley",
    "so3_cayley_inv",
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


# --------------------------------------------------------------------------------------------
# skew matrices
# --------------------------------------------------------------------------------------------


def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -z, y
    S[..., 1, 0], S[..., 1, 2] = z, -x
    S[..., 2, 0], S[..., 2, 1] = -y, x
    return S


def skew(v):
    """Skew-symmetric matrix ``S(v)`` with ``S(v) w = v x w`` (note 5, (5.3)).

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    return _skew(check_vectors(v, 3, "v"))


def _vee(S):
    return 0.5 * np.stack([S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0],
                           S[..., 1, 0] - S[..., 0, 1]], -1)


def vee(S):
    """Inverse of :func:`skew`: the vector of the antisymmetric part of ``S``, shape (..., 3)."""
    return _vee(check_matrices(S, (3, 3), "S"))


# --------------------------------------------------------------------------------------------
# coefficient functions of the closed forms
# --------------------------------------------------------------------------------------------


def _angle(r):
    return np.sqrt(np.einsum("...i,...i->...", r, r))


def _series_or(theta, series, closed):
    """``closed(theta)`` where theta >= _SMALL, ``series(theta^2)`` below, evaluating each only
    where it is used."""
    theta = np.asarray(theta, dtype=float)
    small = theta < _SMALL
    if not small.any():
        return closed(theta)
    out = series(theta * theta)
    big = ~small
    if big.any():
        out = np.array(out, dtype=float, copy=True)
        out[big] = closed(theta[big])
    return out


def _sinc(theta):
    """sin(t)/t."""
    return _series_or(theta, lambda t2: 1 - t2 / 6 + t2**2 / 120 - t2**3 / 5040,
                      lambda t: np.sin(t) / t)


def _cosc(theta):
    """(1 - cos t)/t^2."""
    return _series_or(theta, lambda t2: 0.5 - t2 / 24 + t2**2 / 720 - t2**3 / 40320,
                      lambda t: (1 - np.cos(t)) / t**2)


def _sinc3(theta):
    """(t - sin t)/t^3."""
    return _series_or(theta, lambda t2: 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880,
                      lambda t: (t - np.sin(t)) / t**3)


def _cotc(theta):
    """(1 - (t/2) cot(t/2))/t^2, the S^2 coefficient of V(r)^-1."""
    return _series_or(theta, lambda t2: 1 / 12 + t2 / 720 + t2**2 / 30240 + t2**3 / 1209600,
                      lambda t: (1 - 0.5 * t * np.cos(0.5 * t) / np.sin(0.5 * t)) / t**2)


_ROWS = 4096  # rows per chunk: the temporaries of a chunk stay small (no fresh pages per op)


def _rowwise(kernel, x, core_in, core_out):
    """``kernel`` on the flattened batch of ``x`` in chunks of ``_ROWS``, written into one
    output; the elementwise kernels below allocate a dozen temporaries each, which for long
    batches would otherwise dominate their cost."""
    batch = x.shape[:x.ndim - core_in]
    n = int(np.prod(batch, dtype=int))
    if n <= _ROWS:
        return kernel(x)
    flat = x.reshape((n,) + x.shape[x.ndim - core_in:])
    out = np.empty((n,) + core_out)
    for start in range(0, n, _ROWS):
        out[start:start + _ROWS] = kernel(flat[start:start + _ROWS])
    return out.reshape(batch + core_out)


def _poly_skew(r, c0, c1, c2):
    """``c0 I + c1 S(r) + c2 r r^T`` entry by entry, batched (..., 3, 3)."""
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    out = np.empty(r.shape[:-1] + (3, 3))
    c1x, c1y, c1z = c1 * x, c1 * y, c1 * z
    c2x = c2 * x
    c2y = c2 * y
    xy, xz, yz = c2x * y, c2x * z, c2y * z
    out[..., 0, 0] = c0 + c2x * x
    out[..., 1, 1] = c0 + c2y * y
    out[..., 2, 2] = c0 + c2 * z * z
    out[..., 0, 1], out[..., 1, 0] = xy - c1z, xy + c1z
    out[..., 0, 2], out[..., 2, 0] = xz + c1y, xz - c1y
    out[..., 1, 2], out[..., 2, 1] = yz - c1x, yz + c1x
    return out


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


# --------------------------------------------------------------------------------------------
# SO(3)
# --------------------------------------------------------------------------------------------


def _so3_exp(r):
    # R = I + a S + b S^2 and S^2 = r r^T - t^2 I, so R = cos(t) I + a S + b r r^T; with the half
    # angle h = t/2: a = sin(t)/t = (sin h / h) cos h, b = (1 - cos t)/t^2 = (sin h / h)^2 / 2 and
    # cos t = 1 - 2 sin^2 h, free of cancellation at every angle and needing two sines only
    h = 0.5 * _angle(r)
    sin_h, cos_h = np.sin(h), np.cos(h)
    sinc_h = np.divide(sin_h, h, out=np.ones_like(h), where=h > 0)
    return _poly_skew(r, 1 - 2 * sin_h * sin_h, sinc_h * cos_h, 0.5 * sinc_h * sinc_h)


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
    return _rowwise(_so3_exp, check_vectors(r, 3, "r"), 1, (3, 3))


def _so3_log(R):
    w = _vee(R)
    sin_t = np.sqrt(np.einsum("...i,...i->...", w, w))
    cos_t = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1)
    theta = np.arctan2(sin_t, cos_t)
    r_small = w / _sinc(theta)[..., None]
    large = cos_t < 0
    if not np.any(large):
        return r_small
    # axis from the symmetric part (R + R^T)/2 = cos(t) I + (1 - cos t) a a^T, using the column
    # with the largest diagonal entry
    one_minus_cos = np.maximum(1 - cos_t, 1.0)[..., None, None]  # only used where cos_t < 0
    B = (0.5 * (R + np.swapaxes(R, -1, -2)) - cos_t[..., None, None] * np.eye(3)) / one_minus_cos
    k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
    col = np.take_along_axis(B, k[..., None, None].repeat(3, -1), axis=-2)[..., 0, :]
    norm = np.linalg.norm(col, axis=-1, keepdims=True)
    axis = col / np.where(norm > 0, norm, 1.0)
    sign = np.where(np.sum(axis * w, axis=-1) < 0, -1.0, 1.0)
    r_large = (sign * theta)[..., None] * axis
    return np.where(large[..., None], r_large, r_small)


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

    Raises
    ------
    NotARotationError
    """
    return _rowwise(_so3_log, check_rotation(R), 2, (3,))


def _so3_cayley(r):
    # with a = r/2: (I + S(a))(I - S(a))^-1 = I + 2 (S(a) + S(a)^2) / (1 + |a|^2), and
    # S(a)^2 = a a^T - |a|^2 I, so R = c0 I + c1 S(r) + c2 r r^T with d = 4 + |r|^2:
    # c0 = (4 - |r|^2)/d, c1 = 4/d, c2 = 2/d
    t2 = np.einsum("...i,...i->...", r, r)
    d = 4.0 + t2
    return _poly_skew(r, (4.0 - t2) / d, 4.0 / d, 2.0 / d)


def so3_cayley(r):
    """Rotation ``R = (I + S(r/2)) (I - S(r/2))^-1`` of the Cayley form (note 1, (1.85)).

    In closed form ``R = ((4 - |r|^2) I + 4 S(r) + 2 r r^T) / (4 + |r|^2)``: a rotation about
    ``r/|r|`` by the angle ``2 atan(|r|/2)``. It agrees with ``so3_exp(r)`` to second order in
    ``r``; the third-order terms differ by ``S(r)^3/12 = -|r|^2 S(r)/12``.

    Parameters
    ----------
    r : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    return _rowwise(_so3_cayley, check_vectors(r, 3, "r"), 1, (3, 3))


def so3_cayley_inv(R):
    """Inverse of :func:`so3_cayley`: ``r = 4 vee(R) / (1 + tr R)``.

    From ``vee(R) = 4 r / (4 + |r|^2)`` and ``1 + tr R = 16 / (4 + |r|^2)``. The Cayley vector
    has length ``2 tan(angle/2)`` and does not exist for a half turn.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    NotARotationError
    SingularMatrixError
        For rotations by an angle of pi (``1 + tr R = 0``: ``I + R`` is singular), detected as
        ``1 + tr R <= 1e-12`` (the trace of a rotation lies in ``[-1, 3]``, so the criterion
        is free of units).
    """
    R = check_rotation(R)
    denom = 1.0 + np.trace(R, axis1=-2, axis2=-1)
    if np.any(denom <= 1e-12):
        raise SingularMatrixError("the Cayley vector does not exist for a rotation by pi "
                                  "(1 + tr R = 0)")
    return 4.0 * _vee(R) / denom[..., None]


def _so3_left_jacobian(r):
    theta = _angle(r)
    c2 = _sinc3(theta)
    return _poly_skew(r, 1 - c2 * theta * theta, _cosc(theta), c2)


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
    return _rowwise(_so3_left_jacobian, check_vectors(r, 3, "r"), 1, (3, 3))


def _check_not_2pi(theta):
    if np.any((theta > np.pi) & (np.abs(np.sin(0.5 * theta)) < 1e-8)):
        raise SingularMatrixError("V(r) is singular at angles that are nonzero multiples of 2 pi")


def _so3_left_jacobian_inv(r):
    theta = _angle(r)
    _check_not_2pi(theta)
    d = _cotc(theta)
    return _poly_skew(r, 1 - d * theta * theta, -0.5, d)


def so3_left_jacobian_inv(r):
    """``V(r)^-1 = I - S(r)/2 + (1 - (t/2) cot(t/2))/t^2 S(r)^2``, the inverse of (5.58).

    The note gives no closed form of the inverse; this one is checked by ``V V^-1 = I`` in the
    tests at angles from 0 to pi.

    Raises
    ------
    SingularMatrixError
        For angles at a nonzero multiple of 2 pi, where ``V`` is singular.
    """
    return _so3_left_jacobian_inv(check_vectors(r, 3, "r"))


# --------------------------------------------------------------------------------------------
# SE(3)
# --------------------------------------------------------------------------------------------


def se3_hat(s):
    """4x4 matrix ``A(s) = [[S(r), t], [0, 0]]`` of the twist ``s = (r, t)`` (5.2), (..., 4, 4)."""
    s = check_vectors(s, 6, "s")
    X = np.zeros(s.shape[:-1] + (4, 4))
    X[..., :3, :3] = _skew(s[..., :3])
    X[..., :3, 3] = s[..., 3:]
    return X


def se3_vee(X):
    """Inverse of :func:`se3_hat`: ``(r, t)`` from a 4x4 Lie algebra matrix, shape (..., 6)."""
    X = check_matrices(X, (4, 4), "X")
    return np.concatenate([_vee(X[..., :3, :3]), X[..., :3, 3]], -1)


def _motion_matrix(R, T):
    shape = np.broadcast_shapes(R.shape[:-2], T.shape[:-1])
    M = np.zeros(shape + (4, 4))
    M[..., :3, :3] = R
    M[..., :3, 3] = T
    M[..., 3, 3] = 1.0
    return M


def motion_matrix(R, T):
    """Homogeneous motion ``[[R, T], [0, 1]]`` (..., 4, 4) from R (..., 3, 3) and T (..., 3).

    Raises
    ------
    NotARotationError
        If ``R`` is not a rotation.
    ShapeError
        If the batch axes of ``R`` and ``T`` do not broadcast.
    """
    R = check_rotation(R, "R")
    T = check_vectors(T, 3, "T")
    check_batch(R=(R, 2), T=(T, 1))
    return _motion_matrix(R, T)


def _motion_inverse(M):
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    return _motion_matrix(Rt, -np.einsum("...ij,...j->...i", Rt, M[..., :3, 3]))


def motion_inverse(M):
    """Inverse motion ``[[R^T, -R^T T], [0, 1]]``, shape (..., 4, 4)."""
    return _motion_inverse(check_motion(M, "M"))


def _se3_exp(s):
    r, t = s[..., :3], s[..., 3:]
    theta = _angle(r)
    rt = _cross(r, t)
    # V t = t + b r x t + c r x (r x t), without forming V
    Vt = t + _cosc(theta)[..., None] * rt + _sinc3(theta)[..., None] * _cross(r, rt)
    return _motion_matrix(_so3_exp(r), Vt)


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
    return _rowwise(_se3_exp, check_vectors(s, 6, "s"), 1, (4, 4))


def _se3_log(M):
    r = _so3_log(M[..., :3, :3])
    T = M[..., :3, 3]
    theta = _angle(r)
    _check_not_2pi(theta)
    rT = _cross(r, T)
    t = T - 0.5 * rT + _cotc(theta)[..., None] * _cross(r, rT)
    return np.concatenate([r, t], -1)


def se3_log(M):
    """Twist ``s = (r, t)`` (..., 6) with ``se3_exp(s) = M``, rotation angle in ``[0, pi]``.

    ``r = log(R)^vee`` and ``t = V(r)^-1 T`` (5.56), (5.115).
    """
    return _rowwise(_se3_log, check_motion(M, "M"), 2, (6,))


def _se3_adjoint(M):
    R, T = M[..., :3, :3], M[..., :3, 3]
    A = np.zeros(M.shape[:-2] + (6, 6))
    A[..., :3, :3] = R
    A[..., 3:, 3:] = R
    A[..., 3:, :3] = _skew(T) @ R
    return A


def se3_adjoint(M):
    """Adjoint ``Ad(M) = [[R, 0], [S(T) R, R]]``, so that ``M hat(s) M^-1 = hat(Ad(M) s)``.

    Note 5, (5.73); for the twist ordering ``s = (r, t)`` of this package. It is also the motion
    matrix of 3D lines in Plücker coordinates ``(L_h, L_0)`` (5.159). Shape (..., 6, 6).
    """
    return _se3_adjoint(check_motion(M, "M"))


# --------------------------------------------------------------------------------------------
# orthogonal Procrustes
# --------------------------------------------------------------------------------------------


def procrustes_rotation(H, proper=True, rtol=1e-9):
    """Rotation ``R`` maximizing ``tr(R H)`` for cross-covariances ``H = sum_k x_k y_k^T``.

    With ``H = U Gamma V^T``: ``R = V D U^T``, ``D = diag(1, 1, det(V U^T))`` (Arun et al. 1987,
    with the correction of Umeyama 1991), so that ``R`` is proper even for planar or reflected
    configurations; ``proper=False`` returns the orthogonal ``V U^T``, possibly a reflection. It
    minimizes ``sum_k ||y_k - R x_k||^2`` for centred point pairs and is the SVD step of absolute
    orientation (Davis et al. (21)-(23)) and of rotations from plane normals (note 8, (8.24)).

    The maximizer is unique only if ``H`` has rank 2 or more (rank 3 for ``proper=False``), and,
    for a reflected configuration, if the two smallest singular values differ. The criterion is
    scale-free: singular values are compared with the largest one.

    Parameters
    ----------
    H : array_like, shape (..., 3, 3)
    proper : bool
    rtol : float
        Singular values at or below ``rtol`` times the largest count as zero.

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Raises
    ------
    DegenerateGeometryError
        If the rotation is not determined (coincident or collinear points, parallel normals,
        ``H = 0``).
    """
    H = check_matrices(H, (3, 3), "H")
    U, s, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    floor = rtol * s[..., 0]
    need = 1 if proper else 2
    if np.any(s[..., need] <= floor):
        ratio = np.min(s[..., need] / np.maximum(s[..., 0], np.finfo(float).tiny))
        raise DegenerateGeometryError(
            f"the rotation is not determined: H has rank {need} or less (singular value "
            f"{need + 1} is {ratio:.2g} of the largest; coincident or collinear points, parallel"
            " normals)")
    if proper:
        flip = np.linalg.det(U) * np.linalg.det(V) < 0
        if np.any(flip & (s[..., 1] - s[..., 2] <= floor)):
            raise DegenerateGeometryError(
                "the rotation is not determined: the configuration is reflected and the two "
                "smallest singular values of H are equal, so a circle of rotations fits equally")
        d = np.where(flip, -1.0, 1.0)
        V = V * np.stack([np.ones_like(d), np.ones_like(d), d], -1)[..., None, :]
    return V @ np.swapaxes(U, -1, -2)
