"""Uncertain rotations and motions in the exponential and the partially exponential representation.

Förstner, note 5 (book chapter :doc:`/notes/04_motions/motions`). A motion is the 4x4 matrix
``M = [[R, Z], [0, 1]]`` (``Z`` the translation; for a camera pose, the projection centre). Its
uncertainty is a 6-vector of small noise, applied from the left, in one of two representations:

``"s"`` (exponential, (5.52))
    ``M_ = exp(hat(s)) M`` with ``s = (r, t)``; this is :func:`pcvnotes.lie.se3_exp`, the
    "global" perturbation of pytransform3d and the left perturbation of pycolmap.
``"zeta"`` (partially exponential, (5.54))
    ``M_ = [[R(rho) R, Z + tau], [0, 1]]`` with ``zeta = (rho, tau)``.

Both put the rotation part first. The rotation parts agree, the translation parts differ by the
rotation acting on the whole translation: ``ds = J_s_zeta(Z) dzeta`` (5.67)/(5.68). A covariance
of a pose therefore means nothing until its representation is stated; every object here carries
it. GTSAM perturbs on the right, ``T Exp(xi)`` with ``xi = (omega, v)``:
:meth:`UncertainMotion.from_gtsam` and :meth:`UncertainMotion.to_gtsam` convert.

First-order propagation (Tables 5.1/5.2 of the note, rows 5-14) through inverse, concatenation
and relative motion of possibly correlated pairs is implemented as Jacobians that act on batches
``(..., 6, 6)``; the classes are thin containers around them. Nothing loops in Python over poses
or samples; large batches are processed in chunks of a few thousand so that the cost stays linear
in the batch size. Arguments are validated once, at the public entry; objects the package builds
itself are not validated again.
"""

from dataclasses import dataclass

import numpy as np

from ._optional import import_gtsam
from .errors import (
    ArgumentTypeError,
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
)
from .ghm import solve_spd
from .lie import (
    _cross,
    _motion_matrix,
    _se3_adjoint,
    _se3_exp,
    _se3_log,
    _skew,
    _so3_exp,
    _so3_log,
    procrustes_rotation,
)
from .stats import sample_gaussian
from .validation import (
    _cholesky_soa_ok,
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_matrices,
    check_motion,
    check_option,
    check_point_configuration,
    check_positive,
    check_rng,
    check_rotation,
    check_vectors,
)

__all__ = [
    "REPRESENTATIONS",
    "J_s_zeta",
    "J_zeta_s",
    "convert_covariance",
    "perturb_rotation",
    "perturb_motion",
    "small_motion_zeta",
    "rotation_deviation",
    "motion_deviation",
    "empirical_twist_covariance",
    "adjoint",
    "inverse_jacobian",
    "concatenation_jacobians",
    "relative_jacobians",
    "rotation_inverse_jacobian",
    "rotation_concatenation_jacobians",
    "rotation_relative_jacobians",
    "propagate_pair",
    "UncertainRotation",
    "UncertainMotion",
    "concatenate",
    "relative",
    "concatenate_rotations",
    "relative_rotations",
    "joint_covariance",
    "split_joint_covariance",
    "pair_from_joint",
    "euler_matrix",
    "euler_jacobian",
    "euler_jacobian_inv",
    "MotionEstimate",
    "motion_from_points_closed_form",
    "motion_design_matrix",
    "estimate_motion",
    "ray_pose_covariance",
]

#: The two representations of an uncertain motion: exponential ``"s"``, partially exponential
#: ``"zeta"``.
REPRESENTATIONS = ("s", "zeta")

_EYE3 = np.eye(3)

# Batches longer than this are processed in chunks: the temporaries of one chunk stay in the
# cache, which keeps the cost linear in the batch size.
_CHUNK = 4096


def _rep(representation, name="representation"):
    return check_option(representation, REPRESENTATIONS, name)


def _t(A):
    return np.swapaxes(A, -1, -2)


def _mv(A, x):
    return np.einsum("...ij,...j->...i", A, x)


def _block(A, B, C, D):
    """Stack 3x3 blocks [[A, B], [C, D]] (broadcast over leading axes) into (..., 6, 6)."""
    shape = np.broadcast_shapes(*(np.shape(X) for X in (A, B, C, D)))
    out = np.empty(shape[:-2] + (6, 6))
    out[..., :3, :3], out[..., :3, 3:], out[..., 3:, :3], out[..., 3:, 3:] = A, B, C, D
    return out


def _shear(K):
    """``[[I, 0], [K, I]]`` (..., 6, 6) for 3x3 blocks K (..., 3, 3)."""
    out = np.zeros(K.shape[:-2] + (6, 6))
    out[..., :3, :3] = _EYE3
    out[..., 3:, 3:] = _EYE3
    out[..., 3:, :3] = K
    return out


def _diag2(R):
    """``diag(R, R)`` (..., 6, 6)."""
    out = np.zeros(R.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    return out


def _sym(C, out=None):
    out = np.add(C, _t(C), out=out)
    out *= 0.5
    return out


def _sandwich(J, cov, out=None):
    return _sym(J @ cov @ _t(J), out)


def _propagate(J1, J2, C11, C22, C12, out=None):
    """``J1 C11 J1^T + J2 C22 J2^T + J1 C12 J2^T + (J1 C12 J2^T)^T``; ``J2 = None`` is I.

    The cross term enters as ``2 J1 C12 J2^T`` before the symmetrization, which adds its
    transpose: the same sum, one transposed pass fewer.
    """
    acc = J1 @ C11 @ _t(J1)
    acc = acc + (C22 if J2 is None else J2 @ C22 @ _t(J2))
    if C12 is not None:
        X = J1 @ C12 if J2 is None else J1 @ C12 @ _t(J2)
        acc += 2.0 * X
    return _sym(acc, out)


def _flatten(batch, *items):
    """Broadcast ``(array, core_ndim)`` items to the batch shape and flatten the batch axes."""
    out = []
    for a, core in items:
        if a is None:
            out.append(None)
            continue
        full = batch + a.shape[a.ndim - core:]
        out.append(np.broadcast_to(a, full).reshape((-1,) + full[len(batch):]))
    return out


def _chunked(kernel, n, arrays, cores):
    """``kernel(*arrays, out)`` on consecutive slices of the leading axis (length n); the kernel
    writes its results into ``out``, slices of arrays ``(n,) + core`` for each core shape."""
    results = tuple(np.empty((n,) + core) for core in cores)
    for start in range(0, n, _CHUNK):
        sl = slice(start, start + _CHUNK)
        kernel(*(None if a is None else a[sl] for a in arrays), tuple(r[sl] for r in results))
    return results


def _motion_into(R, T, out):
    out[..., :3, :3] = R
    out[..., :3, 3] = T
    out[..., 3, :3] = 0.0
    out[..., 3, 3] = 1.0
    return out


def _gtsam():
    return import_gtsam("this conversion")


def _pose_matrix(pose, name="pose"):
    """A 4x4 motion matrix from a ``gtsam.Pose3`` or an array."""
    if hasattr(pose, "matrix") and callable(pose.matrix):
        pose = pose.matrix()
    return check_motion(pose, name)


# --------------------------------------------------------------------------------------------
# switching the representation, (5.65)-(5.69)
# --------------------------------------------------------------------------------------------


def _jsz(Z):
    return _shear(_skew(Z))


def _jzs(Z):
    return _shear(-_skew(Z))


def J_s_zeta(Z):
    """Jacobian ``ds/dzeta = [[I, 0], [S(Z), I]]`` at a motion with translation ``Z`` (5.68).

    Parameters
    ----------
    Z : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    return _jsz(check_vectors(Z, 3, "Z"))


def J_zeta_s(Z):
    """Jacobian ``dzeta/ds = J_s_zeta(Z)^-1 = [[I, 0], [-S(Z), I]]`` (5.68)."""
    return _jzs(check_vectors(Z, 3, "Z"))


def _convert(cov, Z, target, out=None):
    return _sandwich(_jsz(Z) if target == "s" else _jzs(Z), cov, out)


def convert_covariance(cov, Z, source, target):
    """Covariance of the twist in ``target`` representation from one in ``source`` (5.69).

    ``Sigma_ss = J_s_zeta Sigma_zz J_s_zeta^T`` and ``Sigma_zz = J_zeta_s Sigma_ss J_zeta_s^T``
    (the note prints ``J_s_zeta`` in the second formula too; see the book's errata).
    """
    _rep(source, "source"), _rep(target, "target")
    cov = check_covariance(cov, 6, "cov", semidefinite=True)
    Z = check_vectors(Z, 3, "Z")
    check_batch(cov=(cov, 2), Z=(Z, 1))
    if source == target:
        return cov.copy()
    return _convert(cov, Z, target)


# --------------------------------------------------------------------------------------------
# generating and reading noise, (5.21), (5.52), (5.54), (5.90), (5.110)-(5.119)
# --------------------------------------------------------------------------------------------


def perturb_rotation(R, r):
    """Uncertain rotation ``R_ = R(r) R`` (5.21); ``r`` (..., 3), ``R`` (..., 3, 3)."""
    R = check_rotation(R, "R")
    r = check_vectors(r, 3, "r")
    check_batch(R=(R, 2), r=(r, 1))
    return _so3_exp(r) @ R


def _perturb_motion(M, x, rep):
    if rep == "s":
        return _se3_exp(x) @ M
    return _motion_matrix(_so3_exp(x[..., :3]) @ M[..., :3, :3], M[..., :3, 3] + x[..., 3:])


def perturb_motion(M, x, representation):
    """Motion perturbed by the twist ``x`` (..., 6) from the left.

    ``"s"``: ``exp(hat(s)) M`` (5.52); ``"zeta"``: ``[[R(rho) R, Z + tau], [0, 1]]`` (5.54).
    """
    rep = _rep(representation)
    M = check_motion(M, "M")
    x = check_vectors(x, 6, "x")
    check_batch(M=(M, 2), x=(x, 1))
    return _perturb_motion(M, x, rep)


def small_motion_zeta(zeta, Z):
    """The small motion ``M(zeta) = [[R(rho), (I - R(rho)) Z + tau], [0, 1]]`` (5.90).

    It is the left factor of the partially exponential perturbation: ``M(zeta) M`` equals
    :func:`perturb_motion` ``(M, zeta, "zeta")`` for any ``M`` with translation ``Z``.
    """
    zeta = check_vectors(zeta, 6, "zeta")
    Z = check_vectors(Z, 3, "Z")
    check_batch(zeta=(zeta, 1), Z=(Z, 1))
    Rr = _so3_exp(zeta[..., :3])
    return _motion_matrix(Rr, Z - _mv(Rr, Z) + zeta[..., 3:])


def _rotation_deviation(R_hat, R):
    return _so3_log(R_hat @ _t(R))


def rotation_deviation(R_hat, R):
    """Rotation vector ``r`` with ``R_hat = R(r) R``: ``log(R_hat R^T)^vee`` (exact (5.117))."""
    R_hat = check_rotation(R_hat, "R_hat")
    R = check_rotation(R, "R")
    check_batch(R_hat=(R_hat, 2), R=(R, 2))
    return _rotation_deviation(R_hat, R)


def _motion_deviation(M_hat, M, rep):
    R_hat, Z_hat, R, Z = M_hat[..., :3, :3], M_hat[..., :3, 3], M[..., :3, :3], M[..., :3, 3]
    G = R_hat @ _t(R)
    if rep == "s":  # L = M_hat M^-1 = [[G, Z_hat - G Z], [0, 1]], s = log(L)^vee (5.115)
        return _se3_log(_motion_matrix(G, Z_hat - _mv(G, Z)))
    return np.concatenate([_so3_log(G), Z_hat - Z], -1)


def motion_deviation(M_hat, M, representation):
    """Twist of ``M_hat`` about the reference ``M`` in the given representation (exact).

    ``"s"``: ``s = log(M_hat M^-1)^vee`` (5.115); ``"zeta"``: ``rho = log(R_hat R^T)^vee``,
    ``tau = Z_hat - Z`` (5.117)/(5.118). These invert :func:`perturb_motion` exactly. (The note's
    element-wise reading (5.114)/(5.118) of the skew matrix has the wrong signs and order; see the
    errata.)
    """
    rep = _rep(representation)
    M_hat = check_motion(M_hat, "M_hat")
    M = check_motion(M, "M")
    check_batch(M_hat=(M_hat, 2), M=(M, 2))
    return _motion_deviation(M_hat, M, rep)


def empirical_twist_covariance(M_samples, M_true, representation):
    """Empirical covariance ``1/K sum_k x_k x_k^T`` of K estimates about the true motion.

    (5.109), (5.116), (5.119): ``x_k`` is the twist of ``M_samples[k]`` about ``M_true`` in the
    given representation (:func:`motion_deviation`); the divisor is K since the true mean (0) is
    known.

    Parameters
    ----------
    M_samples : array_like, shape (K, 4, 4)
    M_true : array_like, shape (4, 4)

    Returns
    -------
    cov : ndarray (6, 6)
    deviations : ndarray (K, 6)
    """
    rep = _rep(representation)
    M_samples = check_motion(M_samples, "M_samples")
    if M_samples.ndim != 3 or M_samples.shape[0] < 1:
        raise ShapeError(f"M_samples must have shape (K, 4, 4) with K >= 1, got "
                         f"{M_samples.shape}")
    M_true = check_motion(M_true, "M_true")
    if M_true.ndim != 2:
        raise ShapeError(f"M_true must have shape (4, 4), got {M_true.shape}")
    x = _motion_deviation(M_samples, M_true, rep)
    return x.T @ x / x.shape[0], x


# --------------------------------------------------------------------------------------------
# Jacobians of Tables 5.1 and 5.2
# --------------------------------------------------------------------------------------------


def adjoint(M, representation="s"):
    """Adjoint matrix ``Ad(M) = [[R, 0], [S(Z) R, R]]`` (5.73); the same for "zeta" (5.94).

    ``ds_ad = Ad(M) ds`` with ``M(ds_ad) M = M M(ds)`` (5.71)/(5.92), to first order.
    """
    _rep(representation)
    return _se3_adjoint(check_motion(M, "M"))


def _ad(R, Z):
    """``Ad(M) = [[R, 0], [S(Z) R, R]]`` (5.73) from ``R`` and ``Z``."""
    out = _diag2(R)
    out[..., 3:, :3] = _skew(Z) @ R
    return out


def _ad_inv(Rt, Z):
    """``Ad(M)^-1 = [[R^T, 0], [-R^T S(Z), R^T]]`` (5.74) from ``R^T`` and ``Z``."""
    out = np.empty(Rt.shape[:-2] + (6, 6))
    out[..., :3, :3] = Rt
    out[..., 3:, 3:] = Rt
    out[..., :3, 3:] = 0.0
    out[..., 3:, :3] = _cross(np.broadcast_to(Z[..., None, :], Rt.shape), Rt)  # rows Z x r_i
    return out


def _inverse_jacobian(R, Z, rep):
    Rt = _t(R)
    if rep == "s":
        return -_ad_inv(Rt, Z)                       # (5.78)
    J = -_diag2(Rt)
    J[..., 3:, :3] = -Rt @ _skew(Z)                  # (5.97): the lower block changes sign
    return J


def inverse_jacobian(M, representation):
    """Jacobian of the twist of ``M_^-1`` w.r.t. the twist of ``M_`` (Table 5.2, row 10).

    ``"s"``: ``-Ad(M)^-1 = -[[R^T, 0], [-R^T S(Z), R^T]]`` (5.78), (5.74).
    ``"zeta"``: ``-[[R^T, 0], [R^T S(Z), R^T]]`` (5.97), (5.233). Shape (..., 6, 6).
    """
    rep = _rep(representation)
    M = check_motion(M, "M")
    return _inverse_jacobian(M[..., :3, :3], M[..., :3, 3], rep)


def _concatenation_jacobians(R2, Z2, Z1, rep):
    """``(J1, J2)``; ``J2 = None`` stands for the identity."""
    if rep == "s":
        return _ad(R2, Z2), None                                  # (5.238)
    return _diag2(R2), _shear(-_skew(_mv(R2, Z1)))               # (5.244)/(5.246)


def concatenation_jacobians(M2, M1, representation):
    """Jacobians ``(J1, J2)`` of ``dx = J1 dx1 + J2 dx2`` for ``M = M2 M1`` (Table 5.2, row 12).

    ``"s"``: ``J1 = Ad(M2)``, ``J2 = I`` (5.238) -- depends on ``M2`` only.
    ``"zeta"``: ``J1 = diag(R2, R2)``, ``J2 = [[I, 0], [-S(R2 Z1), I]]`` (5.244)/(5.246) -- depends
    on both. Shapes (..., 6, 6).
    """
    rep = _rep(representation)
    M2 = check_motion(M2, "M2")
    M1 = check_motion(M1, "M1")
    shape = check_batch(M2=(M2, 2), M1=(M1, 2))
    J1, J2 = _concatenation_jacobians(M2[..., :3, :3], M2[..., :3, 3], M1[..., :3, 3], rep)
    J2 = np.eye(6) if J2 is None else J2
    return (np.broadcast_to(J1, shape + (6, 6)).copy(), np.broadcast_to(J2, shape + (6, 6)).copy())


def _relative_jacobians(R1, Z1, Z2, rep):
    R1t = _t(R1)
    if rep == "s":
        A = _ad_inv(R1t, Z1)
        return -A, A                                              # (5.263)
    J1 = -_diag2(R1t)
    J1[..., 3:, :3] = R1t @ _skew(Z2 - Z1)                        # (5.108), the lever arm
    return J1, _diag2(R1t)                                        # (5.107)


def relative_jacobians(M1, M2, representation):
    """Jacobians ``(J1, J2)`` of ``dx12 = J1 dx1 + J2 dx2`` for ``M12 = M1^-1 M2`` (row 14).

    ``"s"``: ``J1 = -Ad(M1)^-1``, ``J2 = Ad(M1)^-1`` (5.263), i.e. ``Ad(M1)^-1 (ds2 - ds1)``; the
    note prints ``M_1^T`` in (5.87) and ``M_1^-1`` in Table 5.2 for ``Ad(M1)^-1``.
    ``"zeta"``: ``drho12 = R1^T (drho2 - drho1)`` (5.107),
    ``dtau12 = R1^T S(Z2 - Z1) drho1 + R1^T (dtau2 - dtau1)`` (5.108).
    """
    rep = _rep(representation)
    M1 = check_motion(M1, "M1")
    M2 = check_motion(M2, "M2")
    shape = check_batch(M1=(M1, 2), M2=(M2, 2))
    J1, J2 = _relative_jacobians(M1[..., :3, :3], M1[..., :3, 3], M2[..., :3, 3], rep)
    return (np.broadcast_to(J1, shape + (6, 6)).copy(), np.broadcast_to(J2, shape + (6, 6)).copy())


def rotation_inverse_jacobian(R):
    """``dr^(-1) = -R^T dr`` (5.38) for ``R_^-1 = R(r^(-1)) R^T``."""
    return -_t(check_rotation(R, "R"))


def rotation_concatenation_jacobians(R2, R1):
    """``(R2, I)`` of ``dr = R2 dr1 + dr2`` for ``R = R2 R1`` (5.42)."""
    R2 = check_rotation(R2, "R2")
    R1 = check_rotation(R1, "R1")
    shape = check_batch(R2=(R2, 2), R1=(R1, 2))
    return (np.broadcast_to(R2, shape + (3, 3)).copy(),
            np.broadcast_to(_EYE3, shape + (3, 3)).copy())


def rotation_relative_jacobians(R1, R2):
    """``(-R1^T, R1^T)`` of ``dr12 = R1^T (dr2 - dr1)`` for ``R12 = R1^T R2`` (5.49)."""
    R1 = check_rotation(R1, "R1")
    R2 = check_rotation(R2, "R2")
    shape = check_batch(R1=(R1, 2), R2=(R2, 2))
    R1t = np.broadcast_to(_t(R1), shape + (3, 3))
    return -R1t, R1t.copy()


def _check_joint(C11, C22, C12, name="joint covariance"):
    """The joint covariance ``[[C11, C12], [C12^T, C22]]`` (k, 2d, 2d) must be positive
    semidefinite; C11 and C22 are known to be (validated), C12 need not be finite.

    The fast test factors the lower triangle only, batch axis last (see
    ``pcvnotes.validation._cholesky_soa_ok``); where it fails, the exact check of the full matrix
    decides (and names a NaN in the cross covariance).
    """
    d = C11.shape[-1]
    for s in range(0, C11.shape[0], _CHUNK):
        c11, c22, c12 = C11[s:s + _CHUNK], C22[s:s + _CHUNK], C12[s:s + _CHUNK]
        K = np.empty((2 * d, 2 * d, len(c11)))
        K[:d, :d], K[d:, d:] = np.moveaxis(c11, 0, -1), np.moveaxis(c22, 0, -1)
        K[d:, :d] = np.moveaxis(c12, 0, -1).swapaxes(0, 1)     # lower block: C21 = C12^T
        if not np.all(_cholesky_soa_ok(K)):
            break
    else:
        return
    check_finite(C12, "cross_cov")
    joint = np.concatenate([np.concatenate([C11, C12], -1),
                            np.concatenate([_t(C12), C22], -1)], -2)
    check_covariance(joint, 2 * d, name, semidefinite=True)


def propagate_pair(J1, J2, cov1, cov2, cross_cov=None, check=True):
    """Covariance of ``J1 x1 + J2 x2`` for a correlated pair (5.43)/(5.44).

    ``J1 S11 J1^T + J2 S22 J2^T + J1 S12 J2^T + (J1 S12 J2^T)^T`` with ``S12 = cross_cov =
    Cov(x1, x2)`` (zero if None). Batched over leading axes.

    Parameters
    ----------
    J1, J2 : array_like (..., m, d1), (..., m, d2)
    cov1, cov2 : array_like (..., d1, d1), (..., d2, d2)
        Positive semidefinite.
    cross_cov : array_like (..., d1, d2), optional
    check : bool
        Verify that the joint covariance of ``(x1, x2)`` is positive semidefinite.

    Raises
    ------
    ShapeError, NonFiniteError, CovarianceError
    """
    J1 = check_matrices(J1, (None, None), "J1")
    J2 = check_matrices(J2, (None, None), "J2")
    m, d1, d2 = J1.shape[-2], J1.shape[-1], J2.shape[-1]
    if J2.shape[-2] != m:
        raise ShapeError(f"J1 {J1.shape} and J2 {J2.shape} must have the same number of rows")
    cov1 = check_covariance(cov1, d1, "cov1", semidefinite=True)
    cov2 = check_covariance(cov2, d2, "cov2", semidefinite=True)
    items = dict(J1=(J1, 2), J2=(J2, 2), cov1=(cov1, 2), cov2=(cov2, 2))
    if cross_cov is not None:
        cross_cov = check_matrices(cross_cov, (d1, d2), "cross_cov")
        items["cross_cov"] = (cross_cov, 2)
    shape = check_batch(**items)
    if cross_cov is not None and check:
        c1, c2, c12 = _flatten(shape, (cov1, 2), (cov2, 2), (cross_cov, 2))
        if d1 == d2:
            _check_joint(c1, c2, c12)
        else:
            joint = np.concatenate([np.concatenate([c1, c12], -1),
                                    np.concatenate([_t(c12), c2], -1)], -2)
            check_covariance(joint, d1 + d2, "joint covariance", semidefinite=True)
    return _propagate(J1, J2, cov1, cov2, cross_cov)


# --------------------------------------------------------------------------------------------
# the classes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UncertainRotation:
    """Uncertain rotation ``R_ = R(r) R`` with ``D(r) = cov`` (5.20)/(5.21).

    Parameters
    ----------
    R : array_like (..., 3, 3)
        Mean rotation.
    cov : array_like (..., 3, 3)
        Covariance of the small left rotation vector ``r`` (positive semidefinite).
    """

    R: np.ndarray
    cov: np.ndarray

    def __post_init__(self):
        R = check_rotation(self.R, "R")
        cov = check_covariance(self.cov, 3, "cov", semidefinite=True)
        check_batch(R=(R, 2), cov=(cov, 2))
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "cov", cov)

    @classmethod
    def _trusted(cls, R, cov):
        obj = object.__new__(cls)
        object.__setattr__(obj, "R", R)
        object.__setattr__(obj, "cov", cov)
        return obj

    @classmethod
    def from_euler(cls, alpha, cov_alpha, axes="xyz"):
        """From Euler angles and their covariance: ``Sigma_rr = J_r_alpha Sigma_aa J_r_alpha^T``.

        (5.22)/(5.189), axes as in :func:`euler_matrix`.
        """
        alpha = check_vectors(alpha, 3, "alpha")
        ax = _axes(axes)
        cov_alpha = check_covariance(cov_alpha, 3, "cov_alpha", semidefinite=True)
        check_batch(alpha=(alpha, 1), cov_alpha=(cov_alpha, 2))
        J = _euler_jacobian(alpha, ax)
        return cls._trusted(_euler_matrix(alpha, ax), _sandwich(J, cov_alpha))

    def euler_covariance(self, alpha, axes="xyz", tol=1e-8):
        """Covariance of the Euler angles ``alpha`` of ``R``: ``J^-1 Sigma_rr J^-T`` (5.23).

        Raises
        ------
        InvalidValueError
            If ``alpha`` are not the Euler angles of ``R`` for these axes.
        DegenerateGeometryError
            At gimbal lock.
        """
        alpha = check_vectors(alpha, 3, "alpha")
        ax = _axes(axes)
        if np.max(np.abs(_euler_matrix(alpha, ax) - self.R), initial=0.0) > 1e-8:
            raise InvalidValueError("alpha are not the Euler angles of R for these axes")
        return _sandwich(_euler_jacobian_inv(alpha, ax, tol), self.cov)

    def inverse(self):
        """``R_^-1 = R(r^(-1)) R^T`` with ``dr^(-1) = -R^T dr`` (5.36)/(5.38)."""
        Rt = _t(self.R)
        return UncertainRotation._trusted(Rt.copy(), _sandwich(-Rt, self.cov))

    def sample(self, n, rng):
        """``n`` draws ``R(r_k) R`` with ``r_k ~ N(0, cov)``; shape (n, ..., 3, 3)."""
        check_rng(rng)
        n = check_integer(n, "n", minimum=1)
        return _so3_exp(sample_gaussian(self.cov, n, rng)) @ self.R

    @classmethod
    def from_gtsam(cls, rot, cov):
        """From GTSAM's convention: ``rot`` a ``gtsam.Rot3`` (or a 3x3 matrix) perturbed on the
        right, ``R_ = R Exp(w)``, ``Cov(w) = cov``.

        Since ``R Exp(w) = Exp(R w) R``, the book's left rotation vector is ``r = R w`` to every
        order (the adjoint of SO(3) is ``R``, (5.34)), and ``Sigma_rr = R cov R^T``.
        """
        R = check_rotation(rot.matrix() if hasattr(rot, "matrix") else rot, "rot")
        cov = check_covariance(cov, 3, "cov", semidefinite=True)
        check_batch(rot=(R, 2), cov=(cov, 2))
        return cls._trusted(R, _sandwich(R, cov))

    def to_gtsam(self):
        """``(gtsam.Rot3, cov)`` in GTSAM's right-perturbation convention: ``R^T Sigma_rr R``.

        Raises
        ------
        MissingDependencyError
            If GTSAM is not installed.
        ShapeError
            For a batch of rotations (GTSAM objects hold one).
        """
        gtsam = _gtsam()
        if self.R.ndim != 2 or self.cov.ndim != 2:
            raise ShapeError(f"to_gtsam converts one rotation, got a batch {self.R.shape[:-2]}")
        return gtsam.Rot3(self.R), _sandwich(_t(self.R), self.cov)

    @property
    def std(self):
        return np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))


@dataclass(frozen=True)
class UncertainMotion:
    """Uncertain motion: mean ``M`` (..., 4, 4) and covariance (..., 6, 6) of its twist.

    Parameters
    ----------
    M : array_like (..., 4, 4)
        Mean motion ``[[R, Z], [0, 1]]``.
    cov : array_like (..., 6, 6)
        Covariance of the twist, rotation part first (positive semidefinite).
    representation : {"s", "zeta"}
        ``"s"``: ``M_ = exp(hat(s)) M`` (5.52); ``"zeta"``: ``M_ = [[R(rho) R, Z + tau], [0, 1]]``
        (5.54).
    """

    M: np.ndarray
    cov: np.ndarray
    representation: str = "s"

    def __post_init__(self):
        _rep(self.representation)
        M = check_motion(self.M, "M")
        cov = check_covariance(self.cov, 6, "cov", semidefinite=True)
        check_batch(M=(M, 2), cov=(cov, 2))
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "cov", cov)

    @classmethod
    def from_rt(cls, R, Z, cov, representation="s"):
        """From the rotation ``R`` (..., 3, 3) and the translation ``Z`` (..., 3)."""
        R = check_rotation(R, "R")
        Z = check_vectors(Z, 3, "Z")
        check_batch(R=(R, 2), Z=(Z, 1))
        return cls(_motion_matrix(R, Z), cov, representation)

    @classmethod
    def _trusted(cls, M, cov, representation):
        """Result of a propagation: positive semidefinite by construction, not re-validated."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "M", M)
        object.__setattr__(obj, "cov", cov)
        object.__setattr__(obj, "representation", representation)
        return obj

    @property
    def R(self):
        return self.M[..., :3, :3]

    @property
    def Z(self):
        return self.M[..., :3, 3]

    @property
    def std(self):
        return np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))

    @property
    def correlation(self):
        """Correlation matrix of the twist (0 off the diagonal where a variance vanishes)."""
        s = self.std
        ss = s[..., :, None] * s[..., None, :]
        return np.divide(self.cov, ss, out=np.zeros(np.broadcast_shapes(self.cov.shape,
                                                                        ss.shape)), where=ss > 0)

    def adjoint(self):
        """``Ad(M)`` (5.73)/(5.94)."""
        return _se3_adjoint(self.M)

    def to(self, representation):
        """The same uncertain motion with its covariance in the other representation (5.69)."""
        rep = _rep(representation)
        if rep == self.representation:
            return self
        shape = np.broadcast_shapes(self.M.shape[:-2], self.cov.shape[:-2])
        Z, cov = _flatten(shape, (self.Z, 1), (self.cov, 2))
        (out,) = _chunked(lambda z, c, o: _convert(c, z, rep, o[0]), Z.shape[0], (Z, cov),
                          ((6, 6),))
        return UncertainMotion._trusted(self.M, out.reshape(shape + (6, 6)), rep)

    def inverse(self):
        """Uncertain inverse, same representation (5.77)/(5.78), (5.95)/(5.97)."""
        rep = self.representation
        shape = np.broadcast_shapes(self.M.shape[:-2], self.cov.shape[:-2])
        M, cov = _flatten(shape, (self.M, 2), (self.cov, 2))

        def kernel(M, C, out):
            R, Z = M[:, :3, :3], M[:, :3, 3]
            Rt = _t(R)
            _motion_into(Rt, -_mv(Rt, Z), out[0])
            _sandwich(_inverse_jacobian(R, Z, rep), C, out[1])

        Mi, Ci = _chunked(kernel, M.shape[0], (M, cov), ((4, 4), (6, 6)))
        return UncertainMotion._trusted(Mi.reshape(shape + (4, 4)), Ci.reshape(shape + (6, 6)),
                                        rep)

    def sample(self, n, rng):
        """``n`` motions drawn from this distribution (twist normal), shape (n, ..., 4, 4)."""
        return self.sample_twists(n, rng)[1]

    def sample_twists(self, n, rng):
        """``n`` twists ``x_k ~ N(0, cov)``, shape (n, ..., 6), and the motions they give."""
        check_rng(rng)
        n = check_integer(n, "n", minimum=1)
        x = sample_gaussian(self.cov, n, rng)
        return x, _perturb_motion(self.M, x, self.representation)

    @classmethod
    def from_gtsam(cls, pose, cov, representation="s"):
        """From GTSAM's convention to the book's.

        GTSAM perturbs a pose on the right, ``T_ = T Exp(xi)``, with the tangent ordered
        ``xi = (omega, v)`` (rotation first, as here) and ``Exp`` the SE(3) exponential
        (:func:`pcvnotes.lie.se3_exp`). Since ``T Exp(xi) T^-1 = Exp(Ad(T) xi)``, the book's
        left twist is ``s = Ad(T) xi`` exactly, so ``Sigma_ss = Ad(T) cov Ad(T)^T``; the
        ``"zeta"`` covariance follows by (5.69), and since ``J_zeta_s(Z) Ad(T) = diag(R, R)``
        it is ``diag(R, R) cov diag(R, R)^T``: GTSAM's tangent is the partially exponential
        twist expressed in the body frame, to first order.

        Parameters
        ----------
        pose : gtsam.Pose3 or array_like (..., 4, 4)
        cov : array_like (..., 6, 6)
            GTSAM's covariance of ``xi`` (e.g. a block of ``gtsam.Marginals``).
        representation : {"s", "zeta"}

        Raises
        ------
        NotARotationError, ShapeError, CovarianceError, InvalidValueError
        """
        rep = _rep(representation)
        M = _pose_matrix(pose)
        cov = check_covariance(cov, 6, "cov", semidefinite=True)
        check_batch(pose=(M, 2), cov=(cov, 2))
        return cls._trusted(M, _sandwich(_se3_adjoint(M), cov), "s").to(rep)

    def to_gtsam(self):
        """``(gtsam.Pose3, cov)`` with GTSAM's right-perturbation covariance
        ``Ad(T)^-1 Sigma_ss Ad(T)^-T`` (the inverse of :meth:`from_gtsam`).

        Raises
        ------
        MissingDependencyError
            If GTSAM is not installed.
        ShapeError
            For a batch of motions (a ``gtsam.Pose3`` holds one).
        """
        gtsam = _gtsam()
        if self.M.ndim != 2 or self.cov.ndim != 2:
            raise ShapeError(f"to_gtsam converts one motion, got a batch {self.M.shape[:-2]}")
        s = self.to("s")
        A_inv = _ad_inv(_t(self.R), self.Z)
        return gtsam.Pose3(self.M), _sandwich(A_inv, s.cov)


def _as_pair(m1, m2, cross_cov, rep, names=("m1", "m2"), check=True):
    """Both motions in ``rep``, the cross covariance converted alike; batch shape.

    With ``check`` a NaN in the cross covariance is left to the joint check (whose fast test
    fails on it and whose exact test names it), saving a pass over the batch.
    """
    for m, name in zip((m1, m2), names):
        if not isinstance(m, UncertainMotion):
            raise ArgumentTypeError(f"{name} must be an UncertainMotion, got {type(m).__name__}")
    if cross_cov is not None:
        if check and isinstance(cross_cov, np.ndarray) and cross_cov.dtype == float:
            if cross_cov.ndim < 2 or cross_cov.shape[-2:] != (6, 6):
                raise ShapeError(f"cross_cov must have shape (..., 6, 6), got {cross_cov.shape}")
        else:
            cross_cov = check_matrices(cross_cov, (6, 6), "cross_cov")
    shape = check_batch(**{f"{names[0]}.M": (m1.M, 2), f"{names[0]}.cov": (m1.cov, 2),
                           f"{names[1]}.M": (m2.M, 2), f"{names[1]}.cov": (m2.cov, 2),
                           "cross_cov": (np.empty((0, 0)) if cross_cov is None else cross_cov,
                                         2)})
    if cross_cov is not None:
        if m1.representation != rep:
            cross_cov = (_jsz(m1.Z) if rep == "s" else _jzs(m1.Z)) @ cross_cov
        if m2.representation != rep:
            cross_cov = cross_cov @ _t(_jsz(m2.Z) if rep == "s" else _jzs(m2.Z))
    return m1.to(rep), m2.to(rep), cross_cov, shape


def concatenate(m2, m1, cross_cov=None, representation=None, check=True):
    """Uncertain concatenation ``M = M2 M1`` of a possibly correlated pair.

    (5.79)-(5.82) for "s", (5.99)-(5.102) for "zeta".

    Parameters
    ----------
    m2, m1 : UncertainMotion
        Note the order: ``m2`` acts after ``m1``, as in ``M2 M1``.
    cross_cov : array_like (..., 6, 6), optional
        ``Cov(x1, x2)``, the off-diagonal block ``Sigma_12`` of the joint covariance of the twists
        ordered ``(x1, x2)`` as in (5.79); expressed in the representations of ``m1`` and ``m2``.
    representation : {"s", "zeta"}, optional
        Of the result (and the propagation); default that of ``m2``.
    check : bool
        Verify that the joint covariance with ``cross_cov`` is positive semidefinite (a
        Cholesky factorization of each 12x12 matrix).

    Raises
    ------
    ArgumentTypeError, ShapeError, CovarianceError
    """
    if not isinstance(m2, UncertainMotion):
        raise ArgumentTypeError(f"m2 must be an UncertainMotion, got {type(m2).__name__}")
    rep = _rep(m2.representation if representation is None else representation)
    m1, m2, C12, shape = _as_pair(m1, m2, cross_cov, rep, ("m1", "m2"), check)
    M1, M2, C11, C22, C12 = _flatten(shape, (m1.M, 2), (m2.M, 2), (m1.cov, 2), (m2.cov, 2),
                                     (C12, 2))

    if check and C12 is not None:
        _check_joint(C11, C22, C12)

    def kernel(M1, M2, C11, C22, C12, out):
        J1, J2 = _concatenation_jacobians(M2[:, :3, :3], M2[:, :3, 3], M1[:, :3, 3], rep)
        np.matmul(M2, M1, out=out[0])
        _propagate(J1, J2, C11, C22, C12, out[1])

    M, cov = _chunked(kernel, M1.shape[0], (M1, M2, C11, C22, C12), ((4, 4), (6, 6)))
    return UncertainMotion._trusted(M.reshape(shape + (4, 4)), cov.reshape(shape + (6, 6)), rep)


def relative(m1, m2, cross_cov=None, representation=None, check=True):
    """Uncertain relative motion ``M12 = M1^-1 M2`` of a possibly correlated pair.

    (5.83)-(5.87), (5.103)-(5.108). ``cross_cov = Cov(x1, x2)`` and ``check`` as in
    :func:`concatenate`; the result is in ``representation`` (default that of ``m1``).
    """
    if not isinstance(m1, UncertainMotion):
        raise ArgumentTypeError(f"m1 must be an UncertainMotion, got {type(m1).__name__}")
    rep = _rep(m1.representation if representation is None else representation)
    m1, m2, C12, shape = _as_pair(m1, m2, cross_cov, rep, ("m1", "m2"), check)
    M1, M2, C11, C22, C12 = _flatten(shape, (m1.M, 2), (m2.M, 2), (m1.cov, 2), (m2.cov, 2),
                                     (C12, 2))

    if check and C12 is not None:
        _check_joint(C11, C22, C12)

    def kernel(M1, M2, C11, C22, C12, out):
        R1t, Z1, Z2 = _t(M1[:, :3, :3]), M1[:, :3, 3], M2[:, :3, 3]
        _motion_into(R1t @ M2[:, :3, :3], _mv(R1t, Z2 - Z1), out[0])
        if rep == "s":  # Ad(M1)^-1 (ds2 - ds1), (5.263); the cross term doubled, see _propagate
            C = np.add(C11, C22, out=out[1])  # out[1] as scratch, overwritten below
            if C12 is not None:
                C -= C12
                C -= C12
            A = _ad_inv(R1t, Z1)
            _sym(A @ C @ _t(A), out[1])
        else:
            J1, J2 = _relative_jacobians(M1[:, :3, :3], Z1, Z2, rep)
            _propagate(J1, J2, C11, C22, C12, out[1])

    M, cov = _chunked(kernel, M1.shape[0], (M1, M2, C11, C22, C12), ((4, 4), (6, 6)))
    return UncertainMotion._trusted(M.reshape(shape + (4, 4)), cov.reshape(shape + (6, 6)), rep)


def _rotation_pair(q1, q2, cross_cov, check, names):
    for q, name in zip((q1, q2), names):
        if not isinstance(q, UncertainRotation):
            raise ArgumentTypeError(f"{name} must be an UncertainRotation, got "
                                    f"{type(q).__name__}")
    if cross_cov is not None:
        cross_cov = check_matrices(cross_cov, (3, 3), "cross_cov")
    items = {f"{names[0]}.R": (q1.R, 2), f"{names[0]}.cov": (q1.cov, 2),
             f"{names[1]}.R": (q2.R, 2), f"{names[1]}.cov": (q2.cov, 2)}
    if cross_cov is not None:
        items["cross_cov"] = (cross_cov, 2)
    shape = check_batch(**items)
    if cross_cov is not None and check:
        c1, c2, c12 = _flatten(shape, (q1.cov, 2), (q2.cov, 2), (cross_cov, 2))
        _check_joint(c1, c2, c12)
    return cross_cov


def concatenate_rotations(q2, q1, cross_cov=None, check=True):
    """``R = R2 R1`` of a pair: ``Sigma_rr = J Sigma_pp J^T``, ``J = [R2 | I]`` (5.43).

    ``cross_cov = Cov(r1, r2)``; ``check`` as in :func:`concatenate`.
    """
    C = _rotation_pair(q1, q2, cross_cov, check, ("q1", "q2"))
    return UncertainRotation._trusted(q2.R @ q1.R, _propagate(q2.R, None, q1.cov, q2.cov, C))


def relative_rotations(q1, q2, cross_cov=None, check=True):
    """``R12 = R1^T R2``, ``dr12 = R1^T (dr2 - dr1)`` (5.45)-(5.49)."""
    C = _rotation_pair(q1, q2, cross_cov, check, ("q1", "q2"))
    R1t = _t(q1.R)
    cov = q1.cov + q2.cov
    if C is not None:
        cov = cov - 2.0 * C  # symmetrized in the sandwich
    return UncertainRotation._trusted(R1t @ q2.R, _sandwich(R1t, cov))


def joint_covariance(cov1, cov2, cross_cov=None):
    """Joint covariance ``[[S11, S12], [S12^T, S22]]`` of a pair, shape (..., 2d, 2d) (5.157).

    Raises
    ------
    ShapeError, NonFiniteError, CovarianceError
        Also if the cross covariance makes the joint matrix indefinite.
    """
    cov1 = check_covariance(cov1, None, "cov1", semidefinite=True)
    d = cov1.shape[-1]
    cov2 = check_covariance(cov2, d, "cov2", semidefinite=True)
    C = (np.zeros(cov1.shape[:-2] + (d, d)) if cross_cov is None
         else check_matrices(cross_cov, (d, d), "cross_cov"))
    shape = check_batch(cov1=(cov1, 2), cov2=(cov2, 2), cross_cov=(C, 2))
    cov1, cov2, C = (np.broadcast_to(a, shape + (d, d)) for a in (cov1, cov2, C))
    joint = np.concatenate([np.concatenate([cov1, C], -1), np.concatenate([_t(C), cov2], -1)], -2)
    return check_covariance(joint, 2 * d, "joint covariance", semidefinite=True)


def split_joint_covariance(cov):
    """``(S11, S22, S12)`` from a joint covariance (..., 2d, 2d)."""
    cov = check_covariance(cov, None, "cov", semidefinite=True)
    d = cov.shape[-1] // 2
    if 2 * d != cov.shape[-1]:
        raise ShapeError("a joint covariance of a pair must have even size")
    return cov[..., :d, :d], cov[..., d:, d:], cov[..., :d, d:]


def pair_from_joint(M1, M2, cov_joint, representation="s"):
    """A correlated pair from its joint covariance (..., 12, 12) of ``(x1, x2)`` (5.79)/(5.157).

    Returns
    -------
    (UncertainMotion, UncertainMotion, cross_cov)
        Ready for :func:`concatenate` and :func:`relative`.
    """
    rep = _rep(representation)
    cov_joint = check_covariance(cov_joint, 12, "cov_joint", semidefinite=True)
    M1 = check_motion(M1, "M1")
    M2 = check_motion(M2, "M2")
    check_batch(M1=(M1, 2), M2=(M2, 2), cov_joint=(cov_joint, 2))
    S11, S22, S12 = cov_joint[..., :6, :6], cov_joint[..., 6:, 6:], cov_joint[..., :6, 6:]
    return (UncertainMotion._trusted(M1, S11, rep), UncertainMotion._trusted(M2, S22, rep), S12)


# --------------------------------------------------------------------------------------------
# Euler angles, (5.17), (5.22), (5.161)-(5.190)
# --------------------------------------------------------------------------------------------

_AXIS = {"x": 0, "y": 1, "z": 2, "1": 0, "2": 1, "3": 2}


def _axes(axes):
    if isinstance(axes, str):
        if len(axes) != 3 or any(a not in _AXIS for a in axes.lower()):
            raise InvalidValueError(f"axes must be three of 'xyz' (or '123'), got {axes!r}")
        ax = [_AXIS[a] for a in axes.lower()]
    else:
        try:
            ax = [check_integer(a, "axis", 0, 2) for a in axes]
        except TypeError:
            raise ArgumentTypeError(f"axes must be a string such as 'xyz' or three integers, "
                                    f"got {axes!r}") from None
    if len(ax) != 3 or ax[0] == ax[1] or ax[1] == ax[2]:
        raise InvalidValueError(f"three axes, consecutive ones different, expected; got {axes!r}")
    return ax


def _elementary(axis, angle):
    e = np.zeros(np.shape(angle) + (3,))
    e[..., axis] = angle
    return _so3_exp(e)


def _euler_matrix(a, ax):
    return (_elementary(ax[2], a[..., 2]) @ _elementary(ax[1], a[..., 1])
            @ _elementary(ax[0], a[..., 0]))


def euler_matrix(alpha, axes="xyz"):
    """``R(alpha) = R_a3(alpha_3) R_a2(alpha_2) R_a1(alpha_1)`` for axes ``(a1, a2, a3)``.

    With ``axes="xyz"`` this is (5.162), ``R_3(a3) R_2(a2) R_1(a1)`` (the note's (5.17) prints
    ``R_2(a3)``); it equals scipy's ``Rotation.from_euler("xyz", alpha)`` (extrinsic axes).
    """
    return _euler_matrix(check_vectors(alpha, 3, "alpha"), _axes(axes))


def _euler_jacobian(a, ax):
    E = np.eye(3)
    R3 = _elementary(ax[2], a[..., 2])
    R32 = R3 @ _elementary(ax[1], a[..., 1])
    c1 = _mv(R32, E[ax[0]])
    c2 = _mv(R3, E[ax[1]])
    c3 = np.broadcast_to(E[ax[2]], c1.shape)
    return np.stack([c1, c2, c3], -1)


def euler_jacobian(alpha, axes="xyz"):
    """``J_r_alpha = [R_a3(a3) R_a2(a2) e_a1 | R_a3(a3) e_a2 | e_a3]`` (5.189), shape (..., 3, 3).

    ``dr = J_r_alpha dalpha`` for ``R(alpha + dalpha) = R(dr) R(alpha)``; ``det = cos(alpha_2)``
    for Tait-Bryan axes (5.190), ``+-sin(alpha_2)`` for proper Euler axes (a1 = a3).
    """
    return _euler_jacobian(check_vectors(alpha, 3, "alpha"), _axes(axes))


def _euler_jacobian_inv(a, ax, tol):
    J = _euler_jacobian(a, ax)
    det = np.linalg.det(J)
    if np.any(np.abs(det) < tol):
        k = int(np.argmin(np.abs(det)))
        raise DegenerateGeometryError(
            f"gimbal lock: det J_r_alpha = {np.min(np.abs(det)):.2e} (middle angle alpha_2 = "
            f"{np.rad2deg(a[..., 1]).ravel()[k]:.6g} deg); the Euler angles do not determine a "
            "small rotation uniquely")
    return np.linalg.inv(J)


def euler_jacobian_inv(alpha, axes="xyz", tol=1e-8):
    """``J_alpha_r = J_r_alpha^-1`` (5.23).

    Raises
    ------
    DegenerateGeometryError
        At (numerical) gimbal lock, ``|det J_r_alpha| < tol``: the middle angle is +-90 deg for
        Tait-Bryan axes, 0 or 180 deg for proper Euler axes. (``det J`` is dimensionless, a
        cosine or sine, so the criterion is scale-free.)
    """
    a = check_vectors(alpha, 3, "alpha")
    tol = check_positive(tol, "tol")
    return _euler_jacobian_inv(a, _axes(axes), tol)


# --------------------------------------------------------------------------------------------
# motion from corresponding points, (5.120)-(5.146)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionEstimate:
    """Result of :func:`estimate_motion`.

    Attributes
    ----------
    motion : UncertainMotion
        Estimated motion and its theoretical covariance ``N^-1`` in the chosen representation
        (a priori, i.e. not scaled by the estimated variance factor).
    sigma0_sq : float or ndarray (...)
        Estimated variance factor ``v^T W v / R``.
    redundancy : int
        ``3 I - 6``.
    normal_matrix : ndarray (..., 6, 6)
        ``N`` of (5.146) at the solution.
    iterations : int
    residuals : ndarray (..., I, 3)
        ``v_i`` of (5.122), ``Y_i + v_i = M X_i``.
    """

    motion: UncertainMotion
    sigma0_sq: object
    redundancy: int
    normal_matrix: np.ndarray
    iterations: int
    residuals: np.ndarray


def _check_point_pairs(X, Y):
    X = check_vectors(X, 3, "X", min_count=3)
    Y = check_vectors(Y, 3, "Y")
    if X.ndim != 2 or Y.ndim < 2 or Y.shape[-2:] != X.shape:
        raise ShapeError(f"X must have shape (I, 3) and Y (..., I, 3), got {X.shape}, {Y.shape}")
    check_point_configuration(X, 2, "points X")
    return X, Y


def _closed_form(X, Y, w):
    """Weighted Procrustes motion ``Y ~ R X + Z``; weights ``w`` (I,) sum to 1."""
    xm = w @ X
    ym = np.einsum("i,...ij->...j", w, Y)
    H = np.einsum("i,ia,...ib->...ab", w, X - xm, Y - ym[..., None, :])
    R = procrustes_rotation(H)
    return _motion_matrix(R, ym - _mv(R, xm))


def motion_from_points_closed_form(X, Y, weights=None):
    """Weighted least-squares motion ``Y ~ R X + Z`` by SVD (Kabsch/Horn), no uncertainty.

    Used as the approximate value of :func:`estimate_motion`. ``X`` (I, 3), ``Y`` (..., I, 3),
    ``weights`` (I,) non-negative; returns (..., 4, 4). The moments are centred, so the result
    does not depend on the origin; the rotation is :func:`pcvnotes.lie.procrustes_rotation`.

    Raises
    ------
    InsufficientDataError
        Fewer than 3 points.
    DegenerateGeometryError
        Coincident or collinear points ``X`` (scale-free singular-value criterion), or points
        ``Y`` (or weights) that leave the rotation undetermined.
    """
    X, Y = _check_point_pairs(X, Y)
    if weights is None:
        w = np.ones(len(X))
    else:
        w = check_positive(weights, "weights", allow_zero=True)
        if np.shape(w) != (len(X),):
            raise ShapeError(f"weights must have shape ({len(X)},), got {np.shape(w)}")
        if not np.any(w > 0):
            raise InvalidValueError("weights must not all be zero")
    return _closed_form(X, Y, w / w.sum())


def _design(Xc, Rc, Zc, rep):
    """Per-point design matrices ``[-S(X_a) | I]`` (..., I, 3, 6), (5.133)/(5.142)."""
    Xa = np.einsum("...ij,nj->...ni", Rc, Xc)
    if rep == "s":
        Xa = Xa + Zc[..., None, :]
    A = np.empty(Xa.shape + (6,))
    A[..., :3] = -_skew(Xa)
    A[..., 3:] = _EYE3
    return A


def motion_design_matrix(X, M, representation):
    """Per-point design matrices ``[-S(X_a) | I_3]`` (..., I, 3, 6) at the approximate motion ``M``.

    ``"s"``: ``X_a = R X + Z`` (the moved points, (5.133)/(5.144)); ``"zeta"``: ``X_a = R X`` (the
    rotated points, (5.142)/(5.145)). ``X`` (I, 3), ``M`` (..., 4, 4).
    """
    rep = _rep(representation)
    X = check_vectors(X, 3, "X")
    if X.ndim != 2:
        raise ShapeError(f"X must have shape (I, 3), got {X.shape}")
    M = check_motion(M, "M")
    return _design(X, M[..., :3, :3], M[..., :3, 3], rep)


def estimate_motion(X, Y, cov_Y, representation="s", M0=None, maxiter=30, tol=1e-10):
    """Motion ``Y_i + v_i = R X_i + Z`` from corresponding points as a Gauss-Markov iteration.

    Note 5, Sect. 5.6.1: each step solves the linear substitute model
    ``dy_i + v_i = [-S(X_a,i) | I] dx`` (5.132)/(5.141) with the normal equations
    ``N = sum_i X_i^T Sigma_ii^-1 X_i`` (5.146) and updates ``M <- perturb_motion(M, dx,
    representation)`` ((5.134) with the exact exponential; (5.143) for "zeta"). Batched: ``Y``
    may carry leading axes (e.g. K Monte Carlo samples), all solved at once.

    The iteration runs on centred points in units of their spread (the origin and the unit of
    length do not matter, and the normal matrix stays well conditioned however far the points
    are from the origin); the covariance and the normal matrix are transformed back exactly.

    Parameters
    ----------
    X : array_like (I, 3)
        Fixed points.
    Y : array_like (..., I, 3)
        Observed moved points.
    cov_Y : array_like (3, 3) or (I, 3, 3)
        Covariances of the ``Y_i`` (mutually independent, the same for every batch entry).
    representation : {"s", "zeta"}
    M0 : array_like (..., 4, 4), optional
        Approximate motion; default :func:`motion_from_points_closed_form`.
    maxiter : int
        Largest number of updates (0: only test the approximate motion).
    tol : float
        Convergence when the largest update is below ``tol`` (radians, and units of the spread
        of the points for the translation).

    Returns
    -------
    MotionEstimate
        ``motion.cov = N^-1`` in ``representation`` (theoretical, not scaled by ``sigma0_sq``).

    Raises
    ------
    InsufficientDataError, DegenerateGeometryError, SingularMatrixError
    ConvergenceError
        With ``.result`` the :class:`MotionEstimate` linearized at the last iterate.
    """
    rep = _rep(representation)
    X, Y = _check_point_pairs(X, Y)
    n = X.shape[0]
    cov_Y = check_covariance(cov_Y, 3, "cov_Y")
    if cov_Y.shape not in ((3, 3), (n, 3, 3)):
        raise ShapeError(f"cov_Y must have shape (3, 3) or ({n}, 3, 3), got {cov_Y.shape}")
    maxiter = check_integer(maxiter, "maxiter", minimum=0)
    tol = check_positive(tol, "tol")
    batch = Y.shape[:-2]
    if M0 is not None:
        M0 = check_motion(M0, "M0")
        if np.broadcast_shapes(M0.shape[:-2], batch) != batch:
            raise ShapeError(f"the batch axes of M0 {M0.shape[:-2]} must broadcast to those of "
                             f"Y {batch}")
    cov_Y = np.broadcast_to(cov_Y, (n, 3, 3))

    # centre and scale: X = x_m + L Xc, Y = y_m + L Yc
    xm = X.mean(0)
    ym = Y.mean(-2)
    L = float(np.sqrt(np.mean(np.sum((X - xm) ** 2, -1))))
    Xc = (X - xm) / L
    Yc = (Y - ym[..., None, :]) / L
    Wc = np.linalg.inv(cov_Y) * L**2
    if M0 is None:
        w = 1.0 / np.trace(cov_Y, axis1=-2, axis2=-1)
        Mc = _closed_form(Xc, Yc, w / w.sum())
    else:
        R0 = np.broadcast_to(M0[..., :3, :3], batch + (3, 3))
        Z0 = M0[..., :3, 3]
        Mc = _motion_matrix(R0, (Z0 + _mv(R0, xm) - ym) / L)

    def linearize(Mc):
        Rc, Zc = Mc[..., :3, :3], Mc[..., :3, 3]
        A = _design(Xc, Rc, Zc, rep)                                   # (..., I, 3, 6)
        fit = np.einsum("...ij,nj->...ni", Rc, Xc) + Zc[..., None, :]
        dl = Yc - fit
        WA = Wc @ A
        N = np.einsum("...nia,...nib->...ab", A, WA)                   # (5.146)
        rhs = np.einsum("...nia,...ni->...a", WA, dl)
        return N, rhs, dl

    def result(Mc, N, dl, iterations):
        cov_c = solve_spd(N, name="normal matrix of the motion")
        v = -dl                                                        # Y + v = M X
        omega = np.einsum("...ni,nij,...nj->...", v, Wc, v)
        red = 3 * n - 6
        sigma0_sq = omega / red if red > 0 else np.ones(batch)
        Rc = Mc[..., :3, :3]
        # back to the original frame: x = J D x_c (D: unit, J: origin), exactly
        D = np.concatenate([np.ones(3), np.full(3, L)])
        lever = ym if rep == "s" else _mv(Rc, np.broadcast_to(xm, batch + (3,)))
        J = _shear(np.broadcast_to(_skew(lever), batch + (3, 3))) * D
        Ji = _shear(-np.broadcast_to(_skew(lever), batch + (3, 3)))
        M = _motion_matrix(Rc, ym + L * Mc[..., :3, 3] - _mv(Rc, np.broadcast_to(xm, batch + (3,))))
        Nd = N / D[:, None] / D[None, :]
        return MotionEstimate(UncertainMotion._trusted(M, _sandwich(J, cov_c), rep),
                              sigma0_sq[()] if np.ndim(sigma0_sq) == 0 else sigma0_sq, red,
                              _sym(_t(Ji) @ Nd @ Ji), iterations, L * v)

    it = 0
    while True:
        N, rhs, dl = linearize(Mc)
        if it == maxiter:
            raise ConvergenceError(
                f"motion estimation did not converge in {maxiter} iterations",
                result=result(Mc, N, dl, it))
        dx = solve_spd(N, rhs, name="normal matrix of the motion")
        Mc = _perturb_motion(Mc, dx, rep)
        it += 1
        if np.max(np.abs(dx[..., :3]), initial=0) + np.max(np.abs(dx[..., 3:]), initial=0) < tol:
            break
    N, _, dl = linearize(Mc)  # at the solution: covariance, variance factor, residuals
    return result(Mc, N, dl, it)


# --------------------------------------------------------------------------------------------
# pose covariance of a free network of cameras observing rays, Sect. 5.6.2
# --------------------------------------------------------------------------------------------


def ray_pose_covariance(R, Z, points, sigma_ray, representation="zeta"):
    """Covariance of the camera poses of a free bundle adjustment, gauge at the scene points.

    Each camera ``c`` with pose ``M_c = [[R_c, Z_c], [0, 1]]`` (camera to world; ``Z_c`` the
    projection centre) observes the direction of the ray to every point, with isotropic angular
    standard deviation ``sigma_ray`` (two tangent components per ray). The unknowns are the twists
    of all poses and all points; the datum (7 dof of a similarity) is fixed by the inner
    constraints on the points only ("gauge in the centroid of the scene points"), i.e. the points'
    centroid, mean rotation and scale do not move. The poses are linearized in ``representation``.

    The normal equations are set up in the partially exponential twists of centred coordinates
    in units of the spread of the points (the result does not depend on the origin or the unit)
    and the covariance is transformed back, to ``"s"`` by (5.69) per camera.

    Parameters
    ----------
    R : array_like (C, 3, 3)
    Z : array_like (C, 3)
    points : array_like (P, 3)
    sigma_ray : float
        Angular standard deviation of a ray [rad].

    Returns
    -------
    cov : ndarray (6 C, 6 C)
        Joint covariance of the pose twists ``(x_1, ..., x_C)``.
    redundancy : int
        ``2 C P - (6 C + 3 P - 7)``.

    Raises
    ------
    ShapeError, NotARotationError, InsufficientDataError, InvalidValueError
    DegenerateGeometryError
        If a point lies at a projection centre, or the network is not determined up to a
        similarity (scale-free condition number of the bordered normal matrix above 1e13).
    """
    rep = _rep(representation)
    R = check_rotation(R, "R")
    Z = check_vectors(Z, 3, "Z")
    X = check_vectors(points, 3, "points", min_count=3)
    sigma_ray = check_positive(sigma_ray, "sigma_ray")
    if R.ndim != 3 or Z.shape != (R.shape[0], 3) or X.ndim != 2:
        raise ShapeError(f"R (C, 3, 3), Z (C, 3) and points (P, 3) expected, got {R.shape}, "
                         f"{Z.shape}, {X.shape}")
    C, P = R.shape[0], X.shape[0]
    red = 2 * C * P - (6 * C + 3 * P - 7)
    if red < 0:
        raise InsufficientDataError(f"negative redundancy {red}")
    check_point_configuration(X, 2, "points")
    xm = X.mean(0)
    L = float(np.sqrt(np.mean(np.sum((X - xm) ** 2, -1))))
    Xs, Zs = (X - xm) / L, (Z - xm) / L
    d = Xs[None, :, :] - Zs[:, None, :]  # (C, P, 3) world rays
    xc = np.einsum("cji,cpj->cpi", R, d)  # camera coordinates R^T (X - Z)
    nrm = np.linalg.norm(xc, axis=-1)
    if np.any(nrm <= 1e-9):
        raise DegenerateGeometryError("a scene point lies at a projection centre")
    u = xc / nrm[..., None]
    # tangent basis B (C, P, 3, 2) orthogonal to u
    a = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(u, b1)
    B = np.stack([b1, b2], -1)
    Jx = _t(B) / nrm[..., None, None]  # d(obs)/d(xc) (C, P, 2, 3)
    Rt = _t(R)[:, None]  # (C, 1, 3, 3)
    # zeta: R -> R(rho) R, Z -> Z + tau, so xc = R^T R(rho)^T (X - Z - tau):
    # d xc = R^T S(X - Z) d rho - R^T d tau
    dxc_drho = Rt @ _skew(d)
    dxc_dtau = -np.broadcast_to(Rt, d.shape + (3,))
    A_pose = Jx @ np.concatenate([dxc_drho, dxc_dtau], -1)  # (C, P, 2, 6)
    A_pt = Jx @ Rt  # (C, P, 2, 3)
    U = 6 * C + 3 * P
    A = np.zeros((C, P, 2, U))
    ci, pi = np.meshgrid(np.arange(C), np.arange(P), indexing="ij")
    for k in range(6):
        A[ci, pi, :, 6 * ci + k] = A_pose[..., k]
    for k in range(3):
        A[ci, pi, :, 6 * C + 3 * pi + k] = A_pt[..., k]
    A = A.reshape(2 * C * P, U)
    N = A.T @ A
    # inner constraints on the points: translation, rotation, scale of the point cloud
    H = np.zeros((U, 7))
    H[6 * C:, :3] = np.tile(_EYE3, (P, 1))
    H[6 * C:, 3:6] = -_skew(Xs).reshape(3 * P, 3)
    H[6 * C:, 6] = Xs.reshape(-1)
    K = np.block([[N, H], [H.T, np.zeros((7, 7))]])
    cond = np.linalg.cond(K)
    if not np.isfinite(cond) or cond > 1e13:
        raise DegenerateGeometryError("the network is not determined up to a similarity "
                                      f"(condition number {cond:.2e})")
    Q = np.linalg.inv(K)[: 6 * C, : 6 * C] * sigma_ray**2
    D = np.tile(np.concatenate([np.ones(3), np.full(3, L)]), C)
    cov = Q * D[:, None] * D[None, :]
    if rep == "s":
        J = np.zeros((6 * C, 6 * C))
        for c in range(C):  # block diagonal, one 6x6 block per camera (not per point)
            J[6 * c:6 * c + 6, 6 * c:6 * c + 6] = _jsz(Z[c])
        cov = J @ cov @ J.T
    return _sym(cov), red
