"""Uncertain rotations and motions in the exponential and the partially exponential representation.

Förstner, note 5 (book chapter :doc:`/notes/04_motions/motions`). A motion is the 4x4 matrix
``M = [[R, Z], [0, 1]]`` (``Z`` the translation; for a camera pose, the projection centre). Its
uncertainty is a 6-vector of small noise, applied from the left, in one of two representations:

``"s"`` (exponential, (5.52))
    ``M_ = exp(hat(s)) M`` with ``s = (r, t)``; this is :func:`pcvnotes.lie.se3_exp`, the
    "global" perturbation of pytransform3d.
``"zeta"`` (partially exponential, (5.54))
    ``M_ = [[R(rho) R, Z + tau], [0, 1]]`` with ``zeta = (rho, tau)``.

Both put the rotation part first. The rotation parts agree, the translation parts differ by the
rotation acting on the whole translation: ``ds = J_s_zeta(Z) dzeta`` (5.67)/(5.68). A covariance
of a pose therefore means nothing until its representation is stated; every object here carries
it.

First-order propagation (Tables 5.1/5.2 of the note, rows 5-14) through inverse, concatenation
and relative motion of possibly correlated pairs is implemented as Jacobians that act on batches
``(..., 6, 6)``; the classes are thin containers around them. Nothing loops in Python over poses
or samples.
"""

from dataclasses import dataclass

import numpy as np

from .errors import (
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    MissingDependencyError,
    ShapeError,
)
from .lie import (
    check_rotation,
    motion_inverse,
    motion_matrix,
    se3_adjoint,
    se3_exp,
    se3_log,
    skew,
    so3_exp,
    so3_log,
)
from .stats import sample_gaussian
from .validation import check_covariance, check_matrices, check_motion, check_vectors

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

REPRESENTATIONS = ("s", "zeta")

_EYE3 = np.eye(3)


def _rep(representation):
    if representation not in REPRESENTATIONS:
        raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")
    return representation


def _t(A):
    return np.swapaxes(A, -1, -2)


def _block(A, B, C, D):
    """Stack 3x3 blocks [[A, B], [C, D]] (broadcast over leading axes) into (..., 6, 6)."""
    shape = np.broadcast_shapes(A.shape, B.shape, C.shape, D.shape)
    out = np.empty(shape[:-2] + (6, 6))
    out[..., :3, :3], out[..., :3, 3:], out[..., 3:, :3], out[..., 3:, 3:] = A, B, C, D
    return out


def _zeros33(*arrays):
    shape = np.broadcast_shapes(*(a.shape[:-2] for a in arrays))
    return np.zeros(shape + (3, 3))


def _sandwich(J, cov):
    return J @ cov @ _t(J)


def _gtsam():
    """GTSAM, imported only when a conversion is asked for (the package works without it)."""
    try:
        import gtsam
    except ImportError as err:
        raise MissingDependencyError(
            "this conversion needs GTSAM: pip install gtsam (pinned in environment.txt)"
        ) from err
    return gtsam


def _pose_matrix(pose, name="pose"):
    """A 4x4 motion matrix from a ``gtsam.Pose3`` or an array."""
    if hasattr(pose, "matrix") and callable(pose.matrix):
        pose = pose.matrix()
    return check_motion(pose, name)


# --------------------------------------------------------------------------------------------
# switching the representation, (5.65)-(5.69)
# --------------------------------------------------------------------------------------------


def J_s_zeta(Z):
    """Jacobian ``ds/dzeta = [[I, 0], [S(Z), I]]`` at a motion with translation ``Z`` (5.68).

    Parameters
    ----------
    Z : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 6, 6)
    """
    S = skew(check_vectors(Z, 3, "Z"))
    return _block(_EYE3 + 0 * S, 0 * S, S, _EYE3 + 0 * S)


def J_zeta_s(Z):
    """Jacobian ``dzeta/ds = J_s_zeta(Z)^-1 = [[I, 0], [-S(Z), I]]`` (5.68)."""
    S = skew(check_vectors(Z, 3, "Z"))
    return _block(_EYE3 + 0 * S, 0 * S, -S, _EYE3 + 0 * S)


def convert_covariance(cov, Z, source, target):
    """Covariance of the twist in ``target`` representation from one in ``source`` (5.69).

    ``Sigma_ss = J_s_zeta Sigma_zz J_s_zeta^T`` and ``Sigma_zz = J_zeta_s Sigma_ss J_zeta_s^T``
    (the note prints ``J_s_zeta`` in the second formula too; see the book's errata).
    """
    _rep(source), _rep(target)
    cov = check_covariance(cov, 6, "cov", semidefinite=True)
    if source == target:
        return cov.copy()
    J = J_s_zeta(Z) if target == "s" else J_zeta_s(Z)
    return _sandwich(J, cov)


# --------------------------------------------------------------------------------------------
# generating and reading noise, (5.21), (5.52), (5.54), (5.90), (5.110)-(5.119)
# --------------------------------------------------------------------------------------------


def perturb_rotation(R, r):
    """Uncertain rotation ``R_ = R(r) R`` (5.21); ``r`` (..., 3), ``R`` (..., 3, 3)."""
    return so3_exp(r) @ check_matrices(R, (3, 3), "R")


def perturb_motion(M, x, representation):
    """Motion perturbed by the twist ``x`` (..., 6) from the left.

    ``"s"``: ``exp(hat(s)) M`` (5.52); ``"zeta"``: ``[[R(rho) R, Z + tau], [0, 1]]`` (5.54).
    """
    _rep(representation)
    M = check_matrices(M, (4, 4), "M")
    x = check_vectors(x, 6, "x")
    if representation == "s":
        return se3_exp(x) @ M
    R = so3_exp(x[..., :3]) @ M[..., :3, :3]
    return motion_matrix(R, M[..., :3, 3] + x[..., 3:])


def small_motion_zeta(zeta, Z):
    """The small motion ``M(zeta) = [[R(rho), (I - R(rho)) Z + tau], [0, 1]]`` (5.90).

    It is the left factor of the partially exponential perturbation: ``M(zeta) M`` equals
    :func:`perturb_motion` ``(M, zeta, "zeta")`` for any ``M`` with translation ``Z``.
    """
    zeta = check_vectors(zeta, 6, "zeta")
    Z = check_vectors(Z, 3, "Z")
    Rr = so3_exp(zeta[..., :3])
    T = ((_EYE3 - Rr) @ Z[..., None])[..., 0] + zeta[..., 3:]
    return motion_matrix(Rr, T)


def rotation_deviation(R_hat, R):
    """Rotation vector ``r`` with ``R_hat = R(r) R``: ``log(R_hat R^T)^vee`` (exact (5.117))."""
    return so3_log(check_rotation(R_hat, "R_hat") @ _t(check_rotation(R, "R")))


def motion_deviation(M_hat, M, representation):
    """Twist of ``M_hat`` about the reference ``M`` in the given representation (exact).

    ``"s"``: ``s = log(M_hat M^-1)^vee`` (5.115); ``"zeta"``: ``rho = log(R_hat R^T)^vee``,
    ``tau = Z_hat - Z`` (5.117)/(5.118). These invert :func:`perturb_motion` exactly. (The note's
    element-wise reading (5.114)/(5.118) of the skew matrix has the wrong signs and order; see the
    errata.)
    """
    _rep(representation)
    M_hat = check_matrices(M_hat, (4, 4), "M_hat")
    M = check_matrices(M, (4, 4), "M")
    if representation == "s":
        return se3_log(M_hat @ motion_inverse(M))
    rho = rotation_deviation(M_hat[..., :3, :3], M[..., :3, :3])
    return np.concatenate([rho, M_hat[..., :3, 3] - M[..., :3, 3]], -1)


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
    M_samples = check_matrices(M_samples, (4, 4), "M_samples")
    if M_samples.ndim != 3 or M_samples.shape[0] < 1:
        raise ShapeError(f"M_samples must have shape (K, 4, 4), got {M_samples.shape}")
    x = motion_deviation(M_samples, M_true, representation)
    return x.T @ x / x.shape[0], x


# --------------------------------------------------------------------------------------------
# Jacobians of Tables 5.1 and 5.2
# --------------------------------------------------------------------------------------------


def adjoint(M, representation="s"):
    """Adjoint matrix ``Ad(M) = [[R, 0], [S(Z) R, R]]`` (5.73); the same for "zeta" (5.94).

    ``ds_ad = Ad(M) ds`` with ``M(ds_ad) M = M M(ds)`` (5.71)/(5.92), to first order.
    """
    _rep(representation)
    return se3_adjoint(M)


def inverse_jacobian(M, representation):
    """Jacobian of the twist of ``M_^-1`` w.r.t. the twist of ``M_`` (Table 5.2, row 10).

    ``"s"``: ``-Ad(M)^-1 = -[[R^T, 0], [-R^T S(Z), R^T]]`` (5.78), (5.74).
    ``"zeta"``: ``-[[R^T, 0], [R^T S(Z), R^T]]`` (5.97), (5.233). Shape (..., 6, 6).
    """
    _rep(representation)
    M = check_matrices(M, (4, 4), "M")
    Rt = _t(M[..., :3, :3])
    RtS = Rt @ skew(M[..., :3, 3])
    lower = -RtS if representation == "s" else RtS
    return -_block(Rt, _zeros33(Rt), lower, Rt)


def concatenation_jacobians(M2, M1, representation):
    """Jacobians ``(J1, J2)`` of ``dx = J1 dx1 + J2 dx2`` for ``M = M2 M1`` (Table 5.2, row 12).

    ``"s"``: ``J1 = Ad(M2)``, ``J2 = I`` (5.238) -- depends on ``M2`` only.
    ``"zeta"``: ``J1 = diag(R2, R2)``, ``J2 = [[I, 0], [-S(R2 Z1), I]]`` (5.244)/(5.246) -- depends
    on both. Shapes (..., 6, 6).
    """
    _rep(representation)
    M1 = check_matrices(M1, (4, 4), "M1")
    M2 = check_matrices(M2, (4, 4), "M2")
    shape = np.broadcast_shapes(M1.shape[:-2], M2.shape[:-2])
    eye6 = np.broadcast_to(np.eye(6), shape + (6, 6)).copy()
    if representation == "s":
        return np.broadcast_to(se3_adjoint(M2), shape + (6, 6)).copy(), eye6
    R2 = M2[..., :3, :3]
    Z = np.zeros(shape + (3, 3))
    J1 = _block(R2, Z, Z, R2)
    S = skew((R2 @ M1[..., :3, 3, None])[..., 0])
    J2 = _block(_EYE3 + Z, Z, -S, _EYE3 + Z)
    return J1, J2


def relative_jacobians(M1, M2, representation):
    """Jacobians ``(J1, J2)`` of ``dx12 = J1 dx1 + J2 dx2`` for ``M12 = M1^-1 M2`` (row 14).

    ``"s"``: ``J1 = -Ad(M1)^-1``, ``J2 = Ad(M1)^-1`` (5.263), i.e. ``Ad(M1)^-1 (ds2 - ds1)``; the
    note prints ``M_1^T`` in (5.87) and ``M_1^-1`` in Table 5.2 for ``Ad(M1)^-1``.
    ``"zeta"``: ``drho12 = R1^T (drho2 - drho1)`` (5.107),
    ``dtau12 = R1^T S(Z2 - Z1) drho1 + R1^T (dtau2 - dtau1)`` (5.108).
    """
    _rep(representation)
    M1 = check_matrices(M1, (4, 4), "M1")
    M2 = check_matrices(M2, (4, 4), "M2")
    shape = np.broadcast_shapes(M1.shape[:-2], M2.shape[:-2])
    if representation == "s":
        Ai = np.broadcast_to(se3_adjoint(motion_inverse(M1)), shape + (6, 6)).copy()
        return -Ai, Ai
    R1t = np.broadcast_to(_t(M1[..., :3, :3]), shape + (3, 3))
    Z = np.zeros(shape + (3, 3))
    S = skew(M2[..., :3, 3] - M1[..., :3, 3])
    J1 = _block(-R1t, Z, R1t @ S, -R1t)
    J2 = _block(R1t, Z, Z, R1t)
    return J1, J2


def rotation_inverse_jacobian(R):
    """``dr^(-1) = -R^T dr`` (5.38) for ``R_^-1 = R(r^(-1)) R^T``."""
    return -_t(check_rotation(R))


def rotation_concatenation_jacobians(R2, R1):
    """``(R2, I)`` of ``dr = R2 dr1 + dr2`` for ``R = R2 R1`` (5.42)."""
    R2 = check_rotation(R2, "R2")
    check_rotation(R1, "R1")
    return R2.copy(), np.broadcast_to(_EYE3, R2.shape).copy()


def rotation_relative_jacobians(R1, R2):
    """``(-R1^T, R1^T)`` of ``dr12 = R1^T (dr2 - dr1)`` for ``R12 = R1^T R2`` (5.49)."""
    R1t = _t(check_rotation(R1, "R1"))
    check_rotation(R2, "R2")
    return -R1t, R1t.copy()


def propagate_pair(J1, J2, cov1, cov2, cross_cov=None):
    """Covariance of ``J1 x1 + J2 x2`` for a correlated pair (5.43)/(5.44).

    ``J1 S11 J1^T + J2 S22 J2^T + J1 S12 J2^T + (J1 S12 J2^T)^T`` with ``S12 = cross_cov =
    Cov(x1, x2)`` (zero if None). Batched over leading axes.
    """
    out = _sandwich(J1, cov1) + _sandwich(J2, cov2)
    if cross_cov is not None:
        C = J1 @ cross_cov @ _t(J2)
        out = out + C + _t(C)
    return 0.5 * (out + _t(out))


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
        Covariance of the small left rotation vector ``r``.
    """

    R: np.ndarray
    cov: np.ndarray

    def __post_init__(self):
        R = check_rotation(self.R)
        cov = check_covariance(self.cov, 3, "cov", semidefinite=True)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "cov", cov)

    @classmethod
    def from_euler(cls, alpha, cov_alpha, axes="xyz"):
        """From Euler angles and their covariance: ``Sigma_rr = J_r_alpha Sigma_aa J_r_alpha^T``.

        (5.22)/(5.189), axes as in :func:`euler_matrix`.
        """
        J = euler_jacobian(alpha, axes)
        return cls(euler_matrix(alpha, axes), _sandwich(J, check_covariance(cov_alpha, 3,
                                                                               "cov_alpha", True)))

    def euler_covariance(self, alpha, axes="xyz"):
        """Covariance of the Euler angles ``alpha`` of ``R``: ``J^-1 Sigma_rr J^-T`` (5.23).

        Raises DegenerateGeometryError at gimbal lock.
        """
        if not np.allclose(euler_matrix(alpha, axes), self.R, atol=1e-8):
            raise ValueError("alpha are not the Euler angles of R for these axes")
        return _sandwich(euler_jacobian_inv(alpha, axes), self.cov)

    def inverse(self):
        """``R_^-1 = R(r^(-1)) R^T`` with ``dr^(-1) = -R^T dr`` (5.36)/(5.38)."""
        J = rotation_inverse_jacobian(self.R)
        return UncertainRotation(_t(self.R).copy(), _sandwich(J, self.cov))

    def sample(self, n, rng):
        """``n`` draws ``R(r_k) R`` with ``r_k ~ N(0, cov)``; shape (n, ..., 3, 3)."""
        return perturb_rotation(self.R, sample_gaussian(self.cov, n, rng))

    @classmethod
    def from_gtsam(cls, rot, cov):
        """From GTSAM's convention: ``rot`` a ``gtsam.Rot3`` (or a 3x3 matrix) perturbed on the
        right, ``R_ = R Exp(w)``, ``Cov(w) = cov``.

        Since ``R Exp(w) = Exp(R w) R``, the book's left rotation vector is ``r = R w`` to every
        order, and ``Sigma_rr = R cov R^T``.
        """
        R = check_rotation(rot.matrix() if hasattr(rot, "matrix") else rot, "rot")
        cov = check_covariance(cov, 3, "cov", semidefinite=True)
        return cls(R, _sandwich(R, cov))

    def to_gtsam(self):
        """``(gtsam.Rot3, cov)`` in GTSAM's right-perturbation convention: ``R^T Sigma_rr R``."""
        gtsam = _gtsam()
        if self.R.ndim != 2:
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
        Covariance of the twist, rotation part first.
    representation : {"s", "zeta"}
        ``"s"``: ``M_ = exp(hat(s)) M`` (5.52); ``"zeta"``: ``M_ = [[R(rho) R, Z + tau], [0, 1]]``
        (5.54).
    """

    M: np.ndarray
    cov: np.ndarray
    representation: str = "s"

    def __post_init__(self):
        _rep(self.representation)
        M = check_matrices(self.M, (4, 4), "M")
        check_rotation(M[..., :3, :3], "the rotation of M")
        cov = check_covariance(self.cov, 6, "cov", semidefinite=True)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "cov", cov)

    @classmethod
    def from_rt(cls, R, Z, cov, representation="s"):
        return cls(motion_matrix(R, Z), cov, representation)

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
        s = self.std
        return self.cov / (s[..., :, None] * s[..., None, :])

    def adjoint(self):
        """``Ad(M)`` (5.73)/(5.94)."""
        return adjoint(self.M, self.representation)

    def to(self, representation):
        """The same uncertain motion with its covariance in the other representation (5.69)."""
        _rep(representation)
        if representation == self.representation:
            return self
        J = J_s_zeta(self.Z) if representation == "s" else J_zeta_s(self.Z)
        return UncertainMotion._trusted(self.M, _sandwich(J, self.cov), representation)

    def inverse(self):
        """Uncertain inverse, same representation (5.77)/(5.78), (5.95)/(5.97)."""
        J = inverse_jacobian(self.M, self.representation)
        return UncertainMotion._trusted(motion_inverse(self.M), _sandwich(J, self.cov),
                                        self.representation)

    def sample(self, n, rng):
        """``n`` motions drawn from this distribution (twist normal), shape (n, ..., 4, 4)."""
        return perturb_motion(self.M, sample_gaussian(self.cov, n, rng), self.representation)

    def sample_twists(self, n, rng):
        """``n`` twists ``x_k ~ N(0, cov)``, shape (n, ..., 6), and the motions they give."""
        x = sample_gaussian(self.cov, n, rng)
        return x, perturb_motion(self.M, x, self.representation)

    @classmethod
    def from_gtsam(cls, pose, cov, representation="s"):
        """From GTSAM's convention to the book's.

        GTSAM perturbs a pose on the right, ``T_ = T Exp(xi)``, with the tangent ordered
        ``xi = (omega, v)`` (rotation first, as here) and ``Exp`` the SE(3) exponential
        (:func:`pcvnotes.lie.se3_exp`). Since ``T Exp(xi) T^-1 = Exp(Ad(T) xi)``, the book's
        left twist is ``s = Ad(T) xi`` exactly, so ``Sigma_ss = Ad(T) cov Ad(T)^T``; the
        ``"zeta"`` covariance follows by (5.69).

        Parameters
        ----------
        pose : gtsam.Pose3 or array_like (..., 4, 4)
        cov : array_like (..., 6, 6)
            GTSAM's covariance of ``xi`` (e.g. a block of ``gtsam.Marginals``).
        representation : {"s", "zeta"}
        """
        M = _pose_matrix(pose)
        cov = check_covariance(cov, 6, "cov", semidefinite=True)
        _rep(representation)
        return cls._trusted(M, _sandwich(se3_adjoint(M), cov), "s").to(representation)

    def to_gtsam(self):
        """``(gtsam.Pose3, cov)`` with GTSAM's right-perturbation covariance
        ``Ad(T)^-1 Sigma_ss Ad(T)^-T`` (the inverse of :meth:`from_gtsam`)."""
        gtsam = _gtsam()
        if self.M.ndim != 2:
            raise ShapeError(f"to_gtsam converts one motion, got a batch {self.M.shape[:-2]}")
        s = self.to("s")
        A_inv = se3_adjoint(motion_inverse(self.M))
        return gtsam.Pose3(self.M), _sandwich(A_inv, s.cov)


def _as_pair(m1, m2, cross_cov, representation, check=True):
    rep = _rep(representation)
    if not isinstance(m1, UncertainMotion) or not isinstance(m2, UncertainMotion):
        raise TypeError("expected two UncertainMotion objects")
    if cross_cov is not None:
        cross_cov = check_matrices(cross_cov, (6, 6), "cross_cov")
        J1 = J2 = None
        if m1.representation != rep:
            J1 = J_s_zeta(m1.Z) if rep == "s" else J_zeta_s(m1.Z)
        if m2.representation != rep:
            J2 = J_s_zeta(m2.Z) if rep == "s" else J_zeta_s(m2.Z)
        if J1 is not None:
            cross_cov = J1 @ cross_cov
        if J2 is not None:
            cross_cov = cross_cov @ _t(J2)
    m1, m2 = m1.to(rep), m2.to(rep)
    if cross_cov is not None and check:
        # the joint covariance must be positive semidefinite
        check_covariance(joint_covariance(m1.cov, m2.cov, cross_cov), 12, "joint covariance",
                         semidefinite=True)
    return m1, m2, cross_cov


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
        Verify that the joint covariance with ``cross_cov`` is positive semidefinite (an
        eigenvalue decomposition of each 12x12 matrix, the most expensive step for large batches).

    Raises
    ------
    CovarianceError
        If the joint covariance is not positive semidefinite.
    """
    rep = m2.representation if representation is None else representation
    m1, m2, C = _as_pair(m1, m2, cross_cov, rep, check)
    J1, J2 = concatenation_jacobians(m2.M, m1.M, rep)
    return UncertainMotion._trusted(m2.M @ m1.M, propagate_pair(J1, J2, m1.cov, m2.cov, C), rep)


def relative(m1, m2, cross_cov=None, representation=None, check=True):
    """Uncertain relative motion ``M12 = M1^-1 M2`` of a possibly correlated pair.

    (5.83)-(5.87), (5.103)-(5.108). ``cross_cov = Cov(x1, x2)`` and ``check`` as in
    :func:`concatenate`; the result is in ``representation`` (default that of ``m1``).
    """
    rep = m1.representation if representation is None else representation
    m1, m2, C = _as_pair(m1, m2, cross_cov, rep, check)
    J1, J2 = relative_jacobians(m1.M, m2.M, rep)
    return UncertainMotion._trusted(motion_inverse(m1.M) @ m2.M,
                                    propagate_pair(J1, J2, m1.cov, m2.cov, C), rep)


def concatenate_rotations(q2, q1, cross_cov=None):
    """``R = R2 R1`` of a pair: ``Sigma_rr = J Sigma_pp J^T``, ``J = [R2 | I]`` (5.43)."""
    J1, J2 = rotation_concatenation_jacobians(q2.R, q1.R)
    return UncertainRotation(q2.R @ q1.R, propagate_pair(J1, J2, q1.cov, q2.cov, cross_cov))


def relative_rotations(q1, q2, cross_cov=None):
    """``R12 = R1^T R2``, ``dr12 = R1^T (dr2 - dr1)`` (5.45)-(5.49)."""
    J1, J2 = rotation_relative_jacobians(q1.R, q2.R)
    return UncertainRotation(_t(q1.R) @ q2.R, propagate_pair(J1, J2, q1.cov, q2.cov, cross_cov))


def joint_covariance(cov1, cov2, cross_cov=None):
    """Joint covariance ``[[S11, S12], [S12^T, S22]]`` of a pair, shape (..., 2d, 2d) (5.157)."""
    cov1, cov2 = np.asarray(cov1, float), np.asarray(cov2, float)
    C = np.zeros(np.broadcast_shapes(cov1.shape, cov2.shape)) if cross_cov is None else cross_cov
    cov1, cov2, C = np.broadcast_arrays(cov1, cov2, C)
    return np.concatenate([np.concatenate([cov1, C], -1), np.concatenate([_t(C), cov2], -1)], -2)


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
    cov_joint = check_covariance(cov_joint, 12, "cov_joint", semidefinite=True)
    S11, S22, S12 = split_joint_covariance(cov_joint)
    return (UncertainMotion(M1, S11, representation), UncertainMotion(M2, S22, representation),
            S12)


# --------------------------------------------------------------------------------------------
# Euler angles, (5.17), (5.22), (5.161)-(5.190)
# --------------------------------------------------------------------------------------------

_AXIS = {"x": 0, "y": 1, "z": 2, "1": 0, "2": 1, "3": 2}


def _axes(axes):
    if isinstance(axes, str):
        if len(axes) != 3 or any(a not in _AXIS for a in axes.lower()):
            raise ValueError(f"axes must be three of 'xyz' (or '123'), got {axes!r}")
        ax = [_AXIS[a] for a in axes.lower()]
    else:
        ax = [int(a) for a in axes]
    if len(ax) != 3 or ax[0] == ax[1] or ax[1] == ax[2] or not all(0 <= a <= 2 for a in ax):
        raise ValueError(f"consecutive Euler axes must differ, got {axes!r}")
    return ax


def _elementary(axis, angle):
    e = np.zeros(np.shape(angle) + (3,))
    e[..., axis] = angle
    return so3_exp(e)


def euler_matrix(alpha, axes="xyz"):
    """``R(alpha) = R_a3(alpha_3) R_a2(alpha_2) R_a1(alpha_1)`` for axes ``(a1, a2, a3)``.

    With ``axes="xyz"`` this is (5.162), ``R_3(a3) R_2(a2) R_1(a1)`` (the note's (5.17) prints
    ``R_2(a3)``); it equals scipy's ``Rotation.from_euler("xyz", alpha)`` (extrinsic axes).
    """
    a = check_vectors(alpha, 3, "alpha")
    ax = _axes(axes)
    return _elementary(ax[2], a[..., 2]) @ _elementary(ax[1], a[..., 1]) @ _elementary(ax[0],
                                                                                      a[..., 0])


def euler_jacobian(alpha, axes="xyz"):
    """``J_r_alpha = [R_a3(a3) R_a2(a2) e_a1 | R_a3(a3) e_a2 | e_a3]`` (5.189), shape (..., 3, 3).

    ``dr = J_r_alpha dalpha`` for ``R(alpha + dalpha) = R(dr) R(alpha)``; ``det = cos(alpha_2)``
    for Tait-Bryan axes (5.190), ``+-sin(alpha_2)`` for proper Euler axes (a1 = a3).
    """
    a = check_vectors(alpha, 3, "alpha")
    ax = _axes(axes)
    E = np.eye(3)
    R3 = _elementary(ax[2], a[..., 2])
    R32 = R3 @ _elementary(ax[1], a[..., 1])
    c1 = (R32 @ E[ax[0]])
    c2 = (R3 @ E[ax[1]])
    c3 = np.broadcast_to(E[ax[2]], c1.shape)
    return np.stack([c1, c2, c3], -1)


def euler_jacobian_inv(alpha, axes="xyz", tol=1e-8):
    """``J_alpha_r = J_r_alpha^-1`` (5.23).

    Raises
    ------
    DegenerateGeometryError
        At (numerical) gimbal lock, ``|det J_r_alpha| < tol``: the middle angle is +-90 deg for
        Tait-Bryan axes, 0 or 180 deg for proper Euler axes.
    """
    J = euler_jacobian(alpha, axes)
    det = np.linalg.det(J)
    if np.any(np.abs(det) < tol):
        raise DegenerateGeometryError(
            f"gimbal lock: det J_r_alpha = {np.min(np.abs(det)):.2e} (middle angle alpha_2 = "
            f"{np.rad2deg(np.asarray(alpha)[..., 1]).ravel()[np.argmin(np.abs(det))]:.6g} deg);"
            " the Euler angles do not determine a small rotation uniquely")
    return np.linalg.inv(J)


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


def motion_from_points_closed_form(X, Y, weights=None):
    """Weighted least-squares motion ``Y ~ R X + Z`` by SVD (Kabsch/Horn), no uncertainty.

    Used as the approximate value of :func:`estimate_motion`. ``X`` (I, 3), ``Y`` (..., I, 3),
    ``weights`` (I,); returns (..., 4, 4).
    """
    X = check_vectors(X, 3, "X")
    Y = check_vectors(Y, 3, "Y")
    if X.ndim != 2 or Y.shape[-2:] != X.shape:
        raise ShapeError(f"X must have shape (I, 3) and Y (..., I, 3), got {X.shape}, {Y.shape}")
    w = np.ones(len(X)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    xm = w @ X
    ym = np.einsum("i,...ij->...j", w, Y)
    H = np.einsum("i,ia,...ib->...ab", w, X - xm, Y - ym[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(_t(Vt) @ _t(U)))
    D = np.zeros(d.shape + (3, 3))
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = _t(Vt) @ D @ _t(U)
    return motion_matrix(R, ym - (R @ xm[:, None])[..., 0])


def motion_design_matrix(X, M, representation):
    """Per-point design matrices ``[-S(X_a) | I_3]`` (..., I, 3, 6) at the approximate motion ``M``.

    ``"s"``: ``X_a = R X + Z`` (the moved points, (5.133)/(5.144)); ``"zeta"``: ``X_a = R X`` (the
    rotated points, (5.142)/(5.145)). ``X`` (I, 3), ``M`` (..., 4, 4).
    """
    _rep(representation)
    X = check_vectors(X, 3, "X")
    M = check_matrices(M, (4, 4), "M")
    R, Z = M[..., None, :3, :3], M[..., None, :3, 3]
    Xa = (R @ X[:, :, None])[..., 0]
    if representation == "s":
        Xa = Xa + Z
    I3 = np.broadcast_to(_EYE3, Xa.shape[:-1] + (3, 3))
    return np.concatenate([-skew(Xa), I3], -1)


def estimate_motion(X, Y, cov_Y, representation="s", M0=None, maxiter=30, tol=1e-10):
    """Motion ``Y_i + v_i = R X_i + Z`` from corresponding points as a Gauss-Markov iteration.

    Note 5, Sect. 5.6.1: each step solves the linear substitute model
    ``dy_i + v_i = [-S(X_a,i) | I] dx`` (5.132)/(5.141) with :func:`pcvnotes.ghm.gauss_markov`
    and updates ``M <- perturb_motion(M, dx, representation)`` ((5.134) with the exact
    exponential; (5.143) for "zeta"). Batched: ``Y`` may carry leading axes (e.g. K Monte Carlo
    samples), all solved at once.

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

    Returns
    -------
    MotionEstimate
        ``motion.cov = N^-1`` in ``representation`` (theoretical, not scaled by ``sigma0_sq``).

    Raises
    ------
    InsufficientDataError, DegenerateGeometryError, ConvergenceError
    """
    from .ghm import gauss_markov

    _rep(representation)
    X = check_vectors(X, 3, "X")
    Y = check_vectors(Y, 3, "Y")
    if X.ndim != 2 or Y.shape[-2:] != X.shape:
        raise ShapeError(f"X must have shape (I, 3) and Y (..., I, 3), got {X.shape}, {Y.shape}")
    if X.shape[0] < 3:
        raise InsufficientDataError(f"a motion needs at least 3 point pairs, got {X.shape[0]}")
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    if sv[1] < 1e-9 * max(sv[0], 1e-300):
        raise DegenerateGeometryError("the points X are collinear (or coincide): the rotation "
                                      "about their line is not determined")
    n = X.shape[0]
    cov_Y = np.broadcast_to(check_covariance(cov_Y, 3, "cov_Y"), (n, 3, 3))
    if M0 is None:
        M = motion_from_points_closed_form(X, Y, 1.0 / np.trace(cov_Y, axis1=-2, axis2=-1))
    else:
        M = np.broadcast_to(check_matrices(M0, (4, 4), "M0"), Y.shape[:-2] + (4, 4)).copy()
    cov_ll = np.zeros((3 * n, 3 * n))
    idx = np.arange(n)
    cov_ll.reshape(n, 3, n, 3)[idx, :, idx, :] = cov_Y
    scale = 1.0 + np.max(np.abs(Y))

    def step(M):
        A = motion_design_matrix(X, M, representation).reshape(M.shape[:-2] + (3 * n, 6))
        dl = (Y - (M[..., None, :3, :3] @ X[:, :, None])[..., 0] - M[..., None, :3, 3])
        return gauss_markov(A, dl.reshape(dl.shape[:-2] + (3 * n,)), cov_ll)

    it, change = 0, np.inf
    while True:
        it += 1
        if it > maxiter:
            raise ConvergenceError(f"motion estimation did not converge in {maxiter} iterations "
                                   f"(last update {change:.2e})")
        res = step(M)
        dx = np.asarray(res.x)
        M = perturb_motion(M, dx, representation)
        change = np.max(np.abs(dx[..., :3])) + np.max(np.abs(dx[..., 3:])) / scale
        if change < tol:
            break
    res = step(M)  # linearized at the solution: covariance, variance factor, residuals
    cov = np.asarray(res.cov_x)
    N = np.linalg.inv(cov)
    v = np.asarray(res.v).reshape(Y.shape)  # v of (5.122): Y + v = M X
    return MotionEstimate(UncertainMotion(M, 0.5 * (cov + _t(cov)), representation),
                          res.sigma0_sq, int(res.redundancy), 0.5 * (N + _t(N)), it, v)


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
    """
    _rep(representation)
    R = check_rotation(R)
    Z = check_vectors(Z, 3, "Z")
    X = check_vectors(points, 3, "points")
    C, P = R.shape[0], X.shape[0]
    if Z.shape != (C, 3) or X.ndim != 2:
        raise ShapeError("R (C, 3, 3), Z (C, 3) and points (P, 3) expected")
    red = 2 * C * P - (6 * C + 3 * P - 7)
    if red < 0:
        raise InsufficientDataError(f"negative redundancy {red}")
    d = X[None, :, :] - Z[:, None, :]  # (C, P, 3) world rays
    xc = np.einsum("cji,cpj->cpi", R, d)  # camera coordinates R^T (X - Z)
    nrm = np.linalg.norm(xc, axis=-1)
    u = xc / nrm[..., None]
    # tangent basis B (C, P, 3, 2) orthogonal to u
    a = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(u, b1)
    B = np.stack([b1, b2], -1)
    Jx = _t(B) / nrm[..., None, None]  # d(obs)/d(xc) (C, P, 2, 3)
    Rt = _t(R)[:, None]  # (C, 1, 3, 3)
    # d xc / d pose
    if representation == "zeta":
        dxc_drho = Rt @ skew(d)  # R^T S(X - Z)
        dxc_dt = -np.broadcast_to(Rt, d.shape + (3,))
    else:  # s: R -> R(r) R, Z -> R(r) Z + t  => X - Z -> X - R(r) Z - t
        dxc_drho = Rt @ skew(X[None, :, :])  # R^T S(X) (from -S(r)X + S(r)Z ... total)
        dxc_dt = -np.broadcast_to(Rt, d.shape + (3,))
    A_pose = Jx @ np.concatenate([dxc_drho, dxc_dt], -1)  # (C, P, 2, 6)
    A_pt = Jx @ Rt  # (C, P, 2, 3)
    U = 6 * C + 3 * P
    A = np.zeros((C, P, 2, U))
    ci, pi = np.meshgrid(np.arange(C), np.arange(P), indexing="ij")
    for k in range(6):
        A[ci, pi, :, 6 * ci + k] = A_pose[..., k]
    for k in range(3):
        A[ci, pi, :, 6 * C + 3 * pi + k] = A_pt[..., k]
    A = A.reshape(2 * C * P, U) / sigma_ray
    N = A.T @ A
    # inner constraints on the points: translation, rotation, scale of the point cloud
    Xc = X - X.mean(0)
    H = np.zeros((U, 7))
    H[6 * C:, :3] = np.tile(_EYE3, (P, 1))
    H[6 * C:, 3:6] = -skew(Xc).reshape(3 * P, 3)
    H[6 * C:, 6] = Xc.reshape(-1)
    K = np.block([[N, H], [H.T, np.zeros((7, 7))]])
    cond = np.linalg.cond(K)
    if not np.isfinite(cond) or cond > 1e14:
        raise DegenerateGeometryError("the network is not determined up to a similarity "
                                      f"(condition number {cond:.2e})")
    Q = np.linalg.inv(K)[:U, :U]
    cov = Q[: 6 * C, : 6 * C]
    return 0.5 * (cov + cov.T), red
