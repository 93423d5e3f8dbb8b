"""Uncertain planes: centroid form, planes from points, similarity from plane pairs.

Förstner, Selected Notes 2024, notes 6, 7 and 8 (book chapter 5, labels ``plane-...``).

Conventions
-----------
* A plane in **centroid form** is ``{X0, Q; sigma_q^2, sigma_phi^2, sigma_psi^2}`` (note 6, (6.1)):
  centroid ``X0``, rotation ``Q = [q1, q2, q3]`` with normal ``N = q3 = Q e3`` (6.4), and the
  variances of the *reduced* parameters ``A° = [q3^T dX0, q1^T dN, q2^T dN]`` (6.8)-(6.15): the
  shift across the plane and the two components of the normal along ``q1`` (tilt about ``q2``)
  and along ``q2`` (tilt about ``q1``).
* Homogeneous plane coordinates ``A = [N; -D]`` with ``D = N^T X0`` (Euclidean normalization,
  (6.17)); a point ``X`` lies on the plane iff ``N^T X - D = 0``.
* Moments of a weighted point set are stored as an (..., 11) array
  ``[m000, m100, m010, m001, m200, m110, m101, m020, m011, m002, I]`` ((6.28)-(6.38)); they are
  additive, so patches are merged (6.100) and removed (6.103) by adding and subtracting.
* A similarity maps points ``X' = lambda R X + T``; planes map as ``A' ~ H^{-T} A`` with
  ``H = [[lambda R, T], [0, 1]]`` (note 8, (8.1)-(8.2)).
"""

from dataclasses import dataclass

import numpy as np

from .errors import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NotARotationError,
    ShapeError,
)
from .ghm import gauss_helmert
from .lie import procrustes_rotation, skew, so3_exp
from .validation import (
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_matrices,
    check_point_configuration,
    check_positive,
    check_rng,
    check_rotation,
    check_vectors,
)

__all__ = [
    "CentroidPlane",
    "plane_moments",
    "centroid_from_moments",
    "fit_plane_isotropic",
    "centroid_jacobian",
    "centroid_covariance",
    "reduced_deviation",
    "homogeneous_from_centroid",
    "homogeneous_covariance",
    "centroid_from_homogeneous",
    "plane_null_basis",
    "sample_plane_points",
    "PlaneFit",
    "conditioning_matrix",
    "fit_plane_correlated",
    "fit_planes_correlated",
    "plane_pi_bar",
    "similarity_from_four_planes",
    "motion_from_three_planes",
    "similarity_from_planes_one_step",
    "rotation_from_normals",
    "rotation_from_normals_sign_free",
    "orient_plane_pairs",
    "translation_scale_from_planes",
    "similarity_from_planes_two_step",
    "similarity_matrix",
    "mean_plane",
    "mean_plane_algebraic",
    "motion_from_planes",
    "perturb_centroid_planes",
    "transform_planes",
    "patch_insertion_test",
    "motion_from_planes_direct",
    "two_step_covariance",
]

_EPS = np.finfo(float).eps
#: Relative size below which a singular value (of unit normals, of conditioned plane
#: coordinates, of a moment matrix) counts as zero: the configuration is degenerate.
_RTOL_DEGENERATE = 1e-10


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _check_orthogonal(R, name="R"):
    """``R`` (..., 3, 3) orthogonal (a rotation or a reflection)."""
    R = check_matrices(R, (3, 3), name)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(initial=0.0)
    if err > 1e-6:
        raise NotARotationError(f"{name} is not orthogonal (max |R^T R - I| = {err:.2e})")
    return R


# ----------------------------------------------------------------------------------------------
# centroid form (note 6)


@dataclass
class CentroidPlane:
    """Uncertain plane in centroid form (note 6, (6.1); book {eq}`plane-eq-centroid-form`).

    Attributes
    ----------
    X0 : ndarray (..., 3)
        Centroid.
    Q : ndarray (..., 3, 3)
        Rotation ``[q1, q2, N]``; ``q1`` the major in-plane axis (6.3)-(6.4).
    var : ndarray (..., 3)
        ``[sigma_q^2, sigma_phi^2, sigma_psi^2]`` (6.9), non-negative.
    eigenvalues : ndarray (..., 3) or None
        Eigenvalues ``lambda_1 >= lambda_2 >= lambda_3`` of the weighted moment matrix (6.18),
        when the plane was fitted to points.
    count : ndarray (...) or None
        Number I of points.

    Raises
    ------
    ShapeError, NonFiniteError, NotARotationError, InvalidValueError
        On construction, for a centroid that is not a 3-vector, a ``Q`` that is not a rotation,
        or negative variances.
    """

    X0: np.ndarray
    Q: np.ndarray
    var: np.ndarray
    eigenvalues: object = None
    count: object = None

    def __post_init__(self):
        self.X0 = check_vectors(self.X0, 3, "X0")
        self.Q = check_rotation(self.Q, "Q", atol=1e-6)
        self.var = check_vectors(self.var, 3, "var")
        if np.any(self.var < 0):
            raise InvalidValueError(f"the variances var must be non-negative, got "
                                    f"{np.min(self.var):.3g}")
        check_batch(X0=(self.X0, 1), Q=(self.Q, 2), var=(self.var, 1))

    @property
    def normal(self):
        """``N = Q e3`` (6.4)."""
        return self.Q[..., :, 2]

    @property
    def distance(self):
        """``D = N^T X0``, distance of the plane from the origin (6.5)."""
        return _dot(self.normal, self.X0)

    @property
    def A(self):
        """Homogeneous coordinates ``[N; -D]`` (6.17)."""
        return homogeneous_from_centroid(self.X0, self.normal)

    @property
    def cov_reduced(self):
        """``Sigma_{A°A°} = Diag(var)`` (6.15)."""
        return self.var[..., :, None] * np.eye(3)

    @property
    def cov_X0N(self):
        """Covariance of ``[X0; N]`` (6x6, rank 3), (6.12)-(6.13)."""
        return centroid_covariance(self.Q, self.var)

    @property
    def cov_A(self):
        """Covariance of ``A = [N; -D]`` (4x4, rank 3), (6.70)-(6.72)."""
        return homogeneous_covariance(self.X0, self.Q, self.var)


_MOMENT_EXPONENTS = np.array([
    (0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1),
    (2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2)])


def _weights(weights, shape):
    """Point weights broadcast to ``shape`` (default 1), non-negative and finite."""
    if weights is None:
        return np.ones(shape)
    w = check_finite(weights, "weights")
    try:
        w = np.broadcast_to(w, shape)
    except ValueError:
        raise ShapeError(f"weights of shape {w.shape} do not match the points, shape "
                         f"{shape}") from None
    if np.any(w < 0):
        raise InvalidValueError(f"weights must be non-negative, got {np.min(w):.3g}")
    return w


def plane_moments(X, weights=None, origin=None):
    """Non-central weighted moments of a point set and the number of points, (6.27)-(6.38).

    Parameters
    ----------
    X : ndarray (..., I, 3)
        Points.
    weights : ndarray (..., I) or float, optional
        ``w_i = 1 / sigma_i^2`` of isotropic points (6.19); default 1.
    origin : ndarray (..., 3), optional
        Point the moments refer to (default the origin): the moments of ``X - origin``. Moments
        are additive only if they refer to the same point; refer them to a point near the data
        (note 6, remark 4 after (6.107)): the central moment matrix is computed from them by a
        difference, which loses the digits of ``|X0 - origin|^2 / spread^2``.

    Returns
    -------
    ndarray (..., 11)
        ``[m000, m100, m010, m001, m200, m110, m101, m020, m011, m002, I]``, book
        {eq}`plane-eq-moments`. Moments are additive over disjoint point sets (6.100).
    """
    X = check_vectors(X, 3, "X")
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., I, 3), got {X.shape}")
    if X.shape[-2] == 0:
        raise InsufficientDataError("X holds no points")
    if origin is not None:
        origin = check_vectors(origin, 3, "origin")
        check_batch(X=(X, 2), origin=(origin, 1))
        X = X - origin[..., None, :]
    w = _weights(weights, X.shape[:-1])
    mono = np.prod(X[..., None, :] ** _MOMENT_EXPONENTS, axis=-1)        # (..., I, 10)
    m = np.einsum("...i,...ik->...k", w, mono)
    count = np.full(m.shape[:-1] + (1,), float(X.shape[-2]))
    return np.concatenate([m, count], axis=-1)


def _second_moment_matrix(m):
    return np.stack([np.stack([m[..., 4], m[..., 5], m[..., 6]], -1),
                     np.stack([m[..., 5], m[..., 7], m[..., 8]], -1),
                     np.stack([m[..., 6], m[..., 8], m[..., 9]], -1)], -2)


def _centroid_form(X0, M, m000, count, estimate_variance, floor):
    """Centroid form from the centroid, the central unnormalized moment matrix ``M`` (6.18),
    ``m000 = sum w`` and the count; ``floor`` the rounding error of ``M`` (absolute)."""
    if np.any(count < 3):
        raise InsufficientDataError("a plane needs at least 3 points with positive weight")
    if estimate_variance and np.any(count < 4):
        raise InsufficientDataError("estimating the variance needs redundancy I - 3 > 0")
    lam, V = np.linalg.eigh(M)
    lam = lam[..., ::-1]
    V = V[..., ::-1]
    scale = np.maximum(lam[..., 0], np.finfo(float).tiny)
    if np.any(lam[..., 1] <= _RTOL_DEGENERATE * scale):
        raise DegenerateGeometryError("the points are collinear or coincide (second eigenvalue "
                                      "of the moment matrix is zero relative to the first): the "
                                      "plane normal is undetermined")
    if np.any(lam[..., 1] - lam[..., 2] <= 1e6 * floor):
        raise DegenerateGeometryError(
            "the two smallest eigenvalues of the moment matrix agree to within 1e6 times its "
            "rounding error: the normal is undetermined (points not near a plane, or moments "
            "about an origin far from the points: give plane_moments an origin near them)")
    lam = np.maximum(lam, 0.0)
    V = V * np.sign(np.linalg.det(V))[..., None, None]            # right-handed frame
    var = np.stack([1.0 / m000, 1.0 / lam[..., 0], 1.0 / lam[..., 1]], -1)
    if estimate_variance:
        var = var * (lam[..., 2] / (count - 3))[..., None]                # (6.26)
    return CentroidPlane(X0=X0, Q=V, var=var, eigenvalues=lam, count=count)


def centroid_from_moments(m, estimate_variance=False, origin=None):
    """Centroid form of the best fitting plane from the moments, the map ``c(m)`` of (6.50).

    The plane passes through the weighted centroid ``X0 = m_{100..001}/m000`` (6.40)-(6.42);
    ``Q`` holds the eigenvectors of the moment matrix ``M = sum_i w_i (X_i - X0)(X_i - X0)^T``
    (6.18), eigenvalues in decreasing order (6.21), normal ``N = q3`` (6.22, corrected: the
    printed ``e3^T Q`` is the third *row*; book {eq}`plane-eq-moment-matrix`). Variances (6.24)::

        sigma_q^2 = 1 / m000,  sigma_phi^2 = 1 / lambda_1,  sigma_psi^2 = 1 / lambda_2

    (theoretical, weights ``1/sigma_i^2``), or with ``estimate_variance`` the estimated ones
    (6.26), all multiplied by ``sigma0_hat^2 = lambda_3 / (I - 3)``.

    Note: ``M`` here is ``m000`` times the matrix of normalized central moments ``mu`` of
    (6.43)-(6.49); using the eigenvalues of (6.49) in (6.24)/(6.26) is wrong by that factor
    (book {ref}`plane-sec-moments`).

    Parameters
    ----------
    m : ndarray (..., 11)
        Output of :func:`plane_moments` (possibly summed over patches).
    estimate_variance : bool
    origin : ndarray (..., 3), optional
        The point the moments refer to (as given to :func:`plane_moments`).

    Returns
    -------
    CentroidPlane

    Raises
    ------
    InsufficientDataError
        Fewer than 3 points, or fewer than 4 with ``estimate_variance`` (redundancy I - 3).
    DegenerateGeometryError
        Collinear points (``lambda_2 = 0``): the normal is not defined.
    InvalidValueError
        Moments that are not moments of a point set (negative weight sum or second moments),
        or that lost the digits of the normal (origin far from the points).
    """
    m = check_vectors(m, 11, "m")
    count = m[..., 10]
    if np.any(count != np.round(count)) or np.any(count < 0):
        raise InvalidValueError("the last entry of m must be the number of points (an integer)")
    if np.any(m[..., 0] <= 0):
        raise InsufficientDataError("the weight sum m000 must be positive (no weighted points)")
    if np.any(m[..., [4, 7, 9]] < 0):
        raise InvalidValueError("second moments m200, m020, m002 must be non-negative")
    m000 = np.maximum(m[..., 0], np.finfo(float).tiny)
    Xc = m[..., 1:4] / m000[..., None]
    second = _second_moment_matrix(m)
    M = second - m000[..., None, None] * Xc[..., :, None] * Xc[..., None, :]
    floor = 16 * _EPS * (m[..., 4] + m[..., 7] + m[..., 9])
    X0 = Xc if origin is None else Xc + check_vectors(origin, 3, "origin")
    return _centroid_form(X0, M, m[..., 0], count, estimate_variance, floor)


def fit_plane_isotropic(X, sigma=None, estimate_variance=False):
    """Best fitting plane through points with isotropic uncertainty (note 6, Sect. 6.3.1).

    ``X`` (..., I, 3); ``sigma`` scalar or (..., I) standard deviations (default 1), weights
    ``1/sigma^2`` (6.19). Returns :class:`CentroidPlane` (see :func:`centroid_from_moments`).
    The moment matrix (6.18) is formed from the coordinates *centred* at the weighted centroid,
    so the fit does not depend on where the origin is (moments about a distant origin would
    lose the normal in the difference (6.43)-(6.49)).
    """
    X = check_vectors(X, 3, "X")
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., I, 3), got {X.shape}")
    if X.shape[-2] < 3:
        raise InsufficientDataError(f"a plane needs at least 3 points, got {X.shape[-2]}")
    w = None
    if sigma is not None:
        w = 1.0 / check_positive(sigma, "sigma") ** 2
    w = _weights(w, X.shape[:-1])
    m000 = w.sum(-1)
    if np.any(m000 <= 0):
        raise InsufficientDataError("all weights are zero")
    X0 = np.einsum("...i,...ij->...j", w, X) / m000[..., None]
    d = X - X0[..., None, :]
    M = np.einsum("...i,...ij,...ik->...jk", w, d, d, optimize=True)
    count = np.broadcast_to(np.count_nonzero(w > 0, axis=-1).astype(float), m000.shape)
    floor = 16 * _EPS * np.trace(M, axis1=-2, axis2=-1)
    return _centroid_form(X0, M, m000, count, estimate_variance, floor)


def centroid_jacobian(Q):
    """``J_r(Q) = [[q3, 0, 0], [0, q1, q2]]`` (6x3), (6.11), book {eq}`plane-eq-jr`.

    Maps the reduced parameters ``dA° = [dq, dN_1', dN_2']`` to ``[dX0; dN]`` (6.10); its
    transpose is the inverse relation (6.14) (``J_r^T J_r = I_3``).
    """
    Q = check_rotation(Q, "Q", atol=1e-6)
    J = np.zeros(Q.shape[:-2] + (6, 3))
    J[..., :3, 0] = Q[..., :, 2]
    J[..., 3:, 1] = Q[..., :, 0]
    J[..., 3:, 2] = Q[..., :, 1]
    return J


def _check_var(var, name="var"):
    var = check_vectors(var, 3, name)
    if np.any(var < 0):
        raise InvalidValueError(f"the variances {name} must be non-negative, got "
                                f"{np.min(var):.3g}")
    return var


def centroid_covariance(Q, var):
    """Covariance of ``[X0; N]`` (6x6, rank 3): ``J_r Diag(var) J_r^T`` (6.10)-(6.13).

    Blocks: ``Sigma_X0X0 = sigma_q^2 N N^T`` (6.12), ``Sigma_NN = sigma_phi^2 q1 q1^T +
    sigma_psi^2 q2 q2^T`` (6.13), ``Sigma_X0N = 0``.
    """
    J = centroid_jacobian(Q)
    var = _check_var(var)
    check_batch(Q=(J, 2), var=(var, 1))
    return (J * var[..., None, :]) @ np.swapaxes(J, -1, -2)


def reduced_deviation(plane, X0, N):
    """Reduced coordinates ``J_r^T(Q) [X0 - X0_ref; N - N_ref]`` (6.14) of a plane ``(X0, N)``
    relative to the reference ``plane`` (a :class:`CentroidPlane`).

    ``N`` is first given the sign of the reference normal (a plane has two normals). Returns
    (..., 3): ``[q3^T (X0 - X0_ref), q1^T N, q2^T N]``; their covariance is ``Diag(var)`` (6.15).
    """
    if not isinstance(plane, CentroidPlane):
        raise ArgumentTypeError(f"plane must be a CentroidPlane, got {type(plane).__name__}")
    X0 = check_vectors(X0, 3, "X0")
    N = check_vectors(N, 3, "N")
    check_batch(X0=(X0, 1), N=(N, 1), plane=(plane.X0, 1))
    Q = plane.Q
    s = np.sign(_dot(N, Q[..., :, 2]))
    s = np.where(s == 0, 1.0, s)
    N = N * s[..., None]
    d = X0 - plane.X0
    return np.stack([_dot(Q[..., :, 2], d), _dot(Q[..., :, 0], N), _dot(Q[..., :, 1], N)], -1)


def _check_normal(N, name="N"):
    N = check_vectors(N, 3, name)
    if np.any(np.linalg.norm(N, axis=-1) == 0):
        raise DegenerateGeometryError(f"{name} has a zero normal vector")
    return N


def homogeneous_from_centroid(X0, N):
    """``A = [N; -N^T X0]`` (6.5), (6.17)."""
    X0 = check_vectors(X0, 3, "X0")
    N = _check_normal(N)
    B = check_batch(X0=(X0, 1), N=(N, 1))
    D = _dot(N, X0)
    return np.concatenate([np.broadcast_to(N, B + (3,)), -D[..., None]], -1)


def homogeneous_covariance(X0, Q, var):
    """Covariance of ``A = [N; -D]`` from the centroid form (6.70)-(6.72).

    ``dA = [dN; -X0^T dN - N^T dX0]``, hence ``Sigma_NN`` as (6.13), ``Sigma_ND = Sigma_NN X0``
    and ``sigma_D^2 = X0^T Sigma_NN X0 + sigma_q^2`` (book {eq}`plane-eq-cov-homogeneous`).
    """
    X0 = check_vectors(X0, 3, "X0")
    Q = check_rotation(Q, "Q", atol=1e-6)
    var = _check_var(var)
    B = check_batch(X0=(X0, 1), Q=(Q, 2), var=(var, 1))
    N = Q[..., :, 2]
    J = np.zeros(B + (4, 6))
    J[..., :3, 3:] = np.eye(3)
    J[..., 3, :3] = -N
    J[..., 3, 3:] = -X0
    C = centroid_covariance(Q, var)
    return J @ C @ np.swapaxes(J, -1, -2)


def centroid_from_homogeneous(A, cov_A, rtol=1e-10):
    """Centroid form of an uncertain plane given as ``{A, Sigma_AA}`` (6.76)-(6.87).

    The plane is Euclideanly normalized first (``|N| = 1``, covariance propagated). ``Q`` holds
    the eigenvectors of ``Sigma_NN`` (6.76) with the normal as third column. The centroid is the
    point of the plane whose distance has minimal variance, book {eq}`plane-eq-centroid-min`::

        X0 = D N + Sigma_NN^+ Sigma_ND

    (corrected (6.86)/(6.87): the printed forms lack the factor ``D`` and have the wrong sign;
    (6.87) moreover inverts ``Sigma_ND`` instead of ``Sigma_NN``). ``sigma_q^2`` is the variance
    of the distance at ``X0``.

    Parameters
    ----------
    A : ndarray (..., 4)
    cov_A : ndarray (..., 4, 4), symmetric positive semidefinite, rank 3 after normalization
    rtol : float
        Relative size below which the second eigenvalue of ``Sigma_NN`` counts as zero.

    Raises
    ------
    DegenerateGeometryError
        A plane at infinity (``N = 0`` relative to ``|A|``).
    CovarianceError
        ``Sigma_NN`` not of rank 2 (the normal is not uncertain in two directions).
    """
    A = check_vectors(A, 4, "A")
    cov = check_covariance(cov_A, 4, "cov_A", semidefinite=True)
    check_batch(A=(A, 1), cov_A=(cov, 2))
    n = np.linalg.norm(A[..., :3], axis=-1)
    if np.any(n <= 1e-12 * np.linalg.norm(A, axis=-1)) or np.any(n == 0):
        raise DegenerateGeometryError("the plane is at infinity (normal of length zero)")
    An = A / n[..., None]
    N = An[..., :3]
    # Jacobian of the Euclidean normalization A / |A_h|
    P = np.concatenate([np.eye(3), np.zeros((3, 1))], -1)
    J = (np.eye(4) - An[..., :, None] * (N @ P)[..., None, :]) / n[..., None, None]
    C = J @ cov @ np.swapaxes(J, -1, -2)
    S_NN = C[..., :3, :3]
    S_ND = -C[..., :3, 3]
    var_D = C[..., 3, 3]
    D = -An[..., 3]
    lam, V = np.linalg.eigh(S_NN)       # ascending: lam[0] ~ 0 belongs to N
    if np.any(lam[..., 1] <= rtol * np.maximum(lam[..., 2], np.finfo(float).tiny)):
        raise CovarianceError("Sigma_NN must have rank 2 (uncertain normal in both directions)")
    # q1: direction of the smallest normal variance (the major axis of a fitted point cloud)
    q1 = V[..., :, 1]
    q1 = q1 - _dot(q1, N)[..., None] * N
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = np.cross(N, q1)
    Q = np.stack([q1, q2, N], -1)
    pinv = (q1[..., :, None] * q1[..., None, :] / lam[..., 1, None, None]
            + q2[..., :, None] * q2[..., None, :] / lam[..., 2, None, None])
    M = np.einsum("...ij,...j->...i", pinv, S_ND)
    X0 = D[..., None] * N + M
    var_q = np.maximum(var_D - _dot(S_ND, M), 0.0)
    var = np.stack([var_q, lam[..., 1], lam[..., 2]], -1)
    return CentroidPlane(X0=X0, Q=Q, var=var)


def sample_plane_points(plane, n_points, extent, sigma, rng, size=()):
    """Points on a plane with isotropic Gaussian noise, for simulations.

    ``plane``: :class:`CentroidPlane` (only ``X0``, ``Q`` used, no batch axes); ``extent`` =
    (a, b): points uniform in ``[-a, a] x [-b, b]`` along ``q1``, ``q2`` (recentred so their mean
    is ``X0`` exactly); ``sigma`` noise standard deviation; ``size`` leading Monte Carlo axes.

    Returns ``(X_true (n, 3), X (*size, n, 3))``.
    """
    if not isinstance(plane, CentroidPlane):
        raise ArgumentTypeError(f"plane must be a CentroidPlane, got {type(plane).__name__}")
    if plane.X0.shape != (3,):
        raise ShapeError("sample_plane_points needs a single plane (no batch axes)")
    n_points = check_integer(n_points, "n_points", minimum=3)
    extent = check_vectors(extent, 2, "extent")
    if extent.shape != (2,) or np.any(extent <= 0):
        raise InvalidValueError(f"extent must be two positive half-widths, got {extent}")
    sigma = check_positive(sigma, "sigma", allow_zero=True)
    check_rng(rng)
    size = (size,) if np.isscalar(size) else tuple(size)
    for s in size:
        check_integer(s, "size", minimum=0)
    a, b = extent
    u = rng.uniform(-1, 1, (n_points, 2)) * np.array([a, b])
    u -= u.mean(0)
    X_true = plane.X0 + u[:, :1] * plane.Q[:, 0] + u[:, 1:] * plane.Q[:, 1]
    X = X_true + sigma * rng.standard_normal(size + (n_points, 3))
    return X_true, X


# ----------------------------------------------------------------------------------------------
# planes from points with full covariance (note 7)


def plane_null_basis(A):
    """Orthonormal basis ``J_r(A)`` (..., 4, 3) of the tangent space ``null(A^T)`` of a unit
    4-vector (used for the reduced, minimal update of a spherically normalized plane)."""
    A = check_vectors(A, 4, "A")
    nrm = np.linalg.norm(A, axis=-1, keepdims=True)
    if np.any(nrm == 0):
        raise DegenerateGeometryError("A is the zero vector: it represents no plane")
    a = A / nrm
    # Householder reflection mapping e_k to a (k the largest component for stability)
    k = np.argmax(np.abs(a), axis=-1)
    e = np.eye(4)[k]
    s = np.where(np.take_along_axis(a, k[..., None], -1)[..., 0] >= 0, 1.0, -1.0)
    v = a + s[..., None] * e
    H = np.eye(4) - 2 * v[..., :, None] * v[..., None, :] / _dot(v, v)[..., None, None]
    # columns of H other than k span a-perp
    idx = np.argsort(np.arange(4) == k[..., None], axis=-1, kind="stable")[..., :3]
    return np.take_along_axis(H, idx[..., None, :], axis=-1)


def conditioning_matrix(X):
    """Conditioning ``M = [[I/s, -mu/s], [0, 1]]`` of points (7.7)-(7.8), book
    {eq}`plane-eq-uncondition`.

    ``mu`` is the mean point, ``s = sqrt(tr(Cov_emp(X)) / 3)`` the RMS spread per coordinate.
    Points transform as ``X^c = M X``, planes contragrediently, ``A = M^T A^c`` (corrected (7.10)).

    Raises
    ------
    DegenerateGeometryError
        If all points coincide (scale-free: relative to the precision of their coordinates).
    """
    X = check_vectors(X, 3, "X")
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., I, 3), got {X.shape}")
    check_point_configuration(X, 1, "X")
    mu = X.mean(-2)
    s = np.sqrt(np.mean(np.sum((X - mu[..., None, :]) ** 2, -1), -1) / 3)
    M = np.zeros(X.shape[:-2] + (4, 4))
    M[..., :3, :3] = np.eye(3) / s[..., None, None]
    M[..., :3, 3] = -mu / s[..., None]
    M[..., 3, 3] = 1.0
    return M


@dataclass
class PlaneFit:
    """Result of :func:`fit_plane_correlated` / :func:`fit_planes_correlated`.

    ``A`` (..., K, 4) spherically normalized planes (K = 1 squeezed for one plane), ``cov_A``
    joint covariance (..., 4K, 4K), rank 3K (theoretical, computed with the given covariance),
    ``sigma0_sq`` variance factor ``Omega / R``, ``redundancy`` R = I - 3K, ``ghm`` the raw
    :class:`pcvnotes.ghm.GHMResult` in conditioned coordinates, ``M`` conditioning matrix,
    ``var_g`` (..., I) variances ``A^T Sigma_ii A`` of the constraints (inverse diagonal
    of ``W_gg`` for independent points) and ``c_g`` (..., I) contradictions ``-X_i^T A_hat`` at
    the observed points.
    """

    A: np.ndarray
    cov_A: np.ndarray
    sigma0_sq: object
    redundancy: int
    ghm: object
    M: np.ndarray
    c_g: np.ndarray
    var_g: np.ndarray


def _unit_update(K):
    """The minimal update (7.17) ``A := N(A + J_r(A) dA_r)`` of K spherically normalized planes."""
    def update(x, dx):
        x = x.reshape(x.shape[:-1] + (K, 4))
        d = dx.reshape(dx.shape[:-1] + (K, 3))
        J = plane_null_basis(x)
        xn = x + (J @ d[..., None])[..., 0]
        xn = xn / np.linalg.norm(xn, axis=-1, keepdims=True)
        return xn.reshape(xn.shape[:-2] + (4 * K,))
    return update


def _check_labels(labels, I):
    if labels is None:
        return np.zeros(I, dtype=int)
    raw = np.asarray(labels)
    if raw.dtype.kind not in "biuf":
        raise ArgumentTypeError(f"labels must be integers, got dtype {raw.dtype}")
    lab = check_finite(raw, "labels")
    if lab.shape != (I,):
        raise ShapeError(f"labels must have shape ({I},), one plane index per point, got "
                         f"{lab.shape}")
    if np.any(lab != np.round(lab)):
        raise InvalidValueError("labels must be integer plane indices 0..K-1 (got fractions)")
    if np.any(lab < 0):
        raise InvalidValueError("labels must be non-negative plane indices")
    return lab.astype(int)


def _precision_floor_tol(tol, Xc, cov_c):
    """``tol`` raised to the rounding floor of the convergence test (in units of sigma)."""
    sig_min = np.sqrt(np.min(np.diagonal(cov_c)))
    scale = max(1.0, float(np.max(np.abs(Xc))))
    return max(float(tol), 1e3 * _EPS * np.sqrt(Xc.shape[-2]) * scale / sig_min)


def fit_planes_correlated(X, cov, labels=None, A0=None, condition=True, tol=1e-10, maxiter=30):
    """Jointly optimal planes through points with a full covariance matrix (note 7, (7.1)-(7.34)).

    Gauss-Helmert model with constraints ``g_i = X_i^T A_k(i) = 0`` (homogeneous points, (7.3))
    and spherically normalized planes ``|A_k| = 1`` (7.2); the length constraint is enforced by
    the minimal update ``A := N(A + J_r(A) dA_r)`` ((7.17) with the tangent basis of
    :func:`plane_null_basis`), which is equivalent to the bordered normal equations (7.16)/(7.34).
    Solved by :func:`pcvnotes.ghm.gauss_helmert` with the dense covariance, so correlations
    between all points, also between points of different planes, are used (7.32).

    Parameters
    ----------
    X : ndarray (..., I, 3)
        Observed points (optional Monte Carlo batch axes B).
    cov : ndarray (3I, 3I) or (I, 3, 3)
        Joint covariance of all coordinates (ordered point by point), or independent blocks.
    labels : ndarray (I,) of int in 0..K-1, optional
        Plane of each point (default: one plane).
    A0 : ndarray (..., K, 4), optional
        Approximate planes in unconditioned coordinates; default: algebraic fit per plane
        with unit covariance (Sect. 7.3.3).
    condition : bool
        Condition coordinates (7.7)-(7.9) with the mean and spread of all points.
    tol : float
        Convergence threshold on the corrections in units of their standard deviations; raised
        to the rounding floor of the data where it lies below it.

    Returns
    -------
    PlaneFit

    Raises
    ------
    InsufficientDataError
        A plane with fewer than 3 points, or redundancy I - 3K < 0.
    DegenerateGeometryError
        The points of a plane are collinear or coincide (scale-free test).
    """
    X = check_vectors(X, 3, "X")
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., I, 3), got {X.shape}")
    B, I = X.shape[:-2], X.shape[-2]
    if I == 0:
        raise InsufficientDataError("X holds no points")
    labels = _check_labels(labels, I)
    K = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=K)
    if np.any(counts < 3):
        raise InsufficientDataError(f"each plane needs at least 3 points, got counts {counts}")
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    cov = check_finite(cov, "cov")
    if cov.shape == (I, 3, 3):
        full = np.zeros((I, 3, I, 3))
        full[np.arange(I), :, np.arange(I), :] = cov
        cov = full.reshape(3 * I, 3 * I)
    if cov.shape != (3 * I, 3 * I):
        raise ShapeError(f"cov must have shape ({3 * I}, {3 * I}) or ({I}, 3, 3), got {cov.shape}")
    cov = check_covariance(cov, 3 * I, "cov")
    members = [labels == k for k in range(K)]
    for k, sel in enumerate(members):
        check_point_configuration(X[..., sel, :], 2, f"points of plane {k}")
    if condition:
        M = conditioning_matrix(X.reshape((-1, 3))[None])[0]
    else:
        M = np.eye(4)
    s = 1.0 / M[0, 0]
    mu = -M[:3, 3] * s
    Xc = (X - mu) / s
    cov_c = cov / s**2
    tol = _precision_floor_tol(tol, Xc, cov_c)
    Xh = np.concatenate([Xc, np.ones(Xc.shape[:-1] + (1,))], -1)
    onehot = np.eye(K)[labels]                                    # (I, K)
    if A0 is None:
        A0c = np.empty(B + (K, 4))
        for k, sel in enumerate(members):                         # loop over planes, not points
            _, _, Vt = np.linalg.svd(Xh[..., sel, :])
            A0c[..., k, :] = Vt[..., -1, :]
    else:
        A0 = check_vectors(A0, 4, "A0")
        try:
            A0 = np.broadcast_to(A0, B + (K, 4))
        except ValueError:
            raise ShapeError(f"A0 must have shape (..., {K}, 4), got {A0.shape}") from None
        if np.any(np.linalg.norm(A0, axis=-1) == 0):
            raise DegenerateGeometryError("A0 contains a zero vector")
        # A^c = M^{-T} A with M^{-T} = [[s I, 0], [mu^T, 1]]
        A0c = np.concatenate([s * A0[..., :3], (A0[..., :3] @ mu + A0[..., 3])[..., None]], -1)
        A0c = A0c / np.linalg.norm(A0c, axis=-1, keepdims=True)

    def planes_of(x):
        return x.reshape(x.shape[:-1] + (K, 4))[..., labels, :]   # (..., I, 4)

    def g(x, y):
        Ai = planes_of(x)
        return (_dot(y, Ai[..., :3]) + Ai[..., 3])[..., None]

    def jac_x(x, y):
        Ak = x.reshape(x.shape[:-1] + (K, 4))
        Jk = plane_null_basis(Ak)                                 # (..., K, 4, 3)
        yh = np.concatenate([y, np.ones(y.shape[:-1] + (1,))], -1)
        row = (yh[..., None, :] @ Jk[..., labels, :, :])[..., 0, :]          # (..., I, 3)
        out = (row[..., :, None, :] * onehot[:, :, None]).reshape(row.shape[:-1] + (3 * K,))
        return out[..., None, :]

    def jac_y(x, y):
        return planes_of(x)[..., None, :3]

    res = gauss_helmert(g, Xc, cov_c, A0c.reshape(B + (4 * K,)), jac_x=jac_x, jac_y=jac_y,
                        update_x=_unit_update(K), tol=tol, maxiter=maxiter)
    Ac = res.x.reshape(B + (K, 4))
    # reduced covariance -> 4K x 4K in conditioned coordinates
    Jk = plane_null_basis(Ac)
    Jbig = np.zeros(B + (4 * K, 3 * K))
    for k in range(K):
        Jbig[..., 4 * k:4 * k + 4, 3 * k:3 * k + 3] = Jk[..., k, :, :]
    cov_c_A = Jbig @ res.cov_x @ np.swapaxes(Jbig, -1, -2)
    # uncondition: A = N(M^T A^c)
    Au = np.einsum("ji,...kj->...ki", M, Ac)
    nrm = np.linalg.norm(Au, axis=-1, keepdims=True)
    A = Au / nrm
    Jn = (np.eye(4) - A[..., :, None] * A[..., None, :]) / nrm[..., None] @ M.T   # (...,K,4,4)
    Jbig2 = np.zeros(B + (4 * K, 4 * K))
    for k in range(K):
        Jbig2[..., 4 * k:4 * k + 4, 4 * k:4 * k + 4] = Jn[..., k, :, :]
    cov_A = Jbig2 @ cov_c_A @ np.swapaxes(Jbig2, -1, -2)
    # contradictions at the observed points and their variances, in original coordinates
    Ai = A[..., labels, :]
    c_g = -(_dot(X, Ai[..., :3]) + Ai[..., 3])
    blocks = cov.reshape(I, 3, I, 3)[np.arange(I), :, np.arange(I), :]      # (I, 3, 3)
    var_g = _dot((Ai[..., None, :3] @ blocks)[..., 0, :], Ai[..., :3])
    if K == 1:
        A = A[..., 0, :]
    return PlaneFit(A=A, cov_A=cov_A, sigma0_sq=res.sigma0_sq, redundancy=res.redundancy,
                    ghm=res, M=M, c_g=c_g, var_g=var_g)


def fit_plane_correlated(X, cov, A0=None, condition=True, tol=1e-10, maxiter=30):
    """Optimal plane through points with a full covariance matrix (note 7, Algorithm 2).

    Single-plane case of :func:`fit_planes_correlated` (book {eq}`plane-eq-ghm-single`):
    returns :class:`PlaneFit` with ``A`` (..., 4), ``cov_A`` (..., 4, 4) of rank 3,
    ``redundancy`` R = I - 3 (Algorithm 2, line 1; the printed (7.21) divides by I - 4).
    """
    return fit_planes_correlated(X, cov, None, A0, condition, tol, maxiter)


# ----------------------------------------------------------------------------------------------
# similarity from plane pairs (note 8)


def similarity_matrix(R, T, lam=1.0):
    """``H = [[lambda R, T], [0, 1]]`` (8.2): points ``X' = lambda R X + T``."""
    R = check_rotation(R, "R", atol=1e-6)
    T = check_vectors(T, 3, "T")
    lam = check_positive(lam, "lam")
    B = check_batch(R=(R, 2), T=(T, 1), lam=(lam, 0))
    H = np.zeros(B + (4, 4))
    H[..., :3, :3] = np.asarray(lam)[..., None, None] * R
    H[..., :3, 3] = T
    H[..., 3, 3] = 1.0
    return H


def transform_planes(H, A):
    """Planes mapped by the point transformation ``H``: ``A' = N_e(H^{-T} A)``, Euclideanly
    normalized (8.1), (8.3). ``A`` (..., I, 4); ``H`` (..., 4, 4) invertible.

    Raises
    ------
    DegenerateGeometryError
        ``H`` singular (scale-free: its upper left block for an affinity, else the whole matrix
        after equilibration), or a plane mapped to infinity.
    """
    H = check_matrices(H, (4, 4), "H")
    A = check_vectors(A, 4, "A")
    if A.ndim < 2:
        raise ShapeError(f"A must have shape (..., I, 4), got {A.shape}")
    check_batch(H=(H, 2), A=(A, 2))
    aff = np.all(H[..., 3, :3] == 0, axis=-1) & (H[..., 3, 3] != 0)
    sv3 = np.linalg.svd(H[..., :3, :3], compute_uv=False)
    rows = np.max(np.abs(H), axis=-1, keepdims=True)
    sv4 = np.linalg.svd(H / np.where(rows > 0, rows, 1.0), compute_uv=False)
    singular = np.where(aff, sv3[..., -1] <= _RTOL_DEGENERATE * sv3[..., 0],
                        sv4[..., -1] <= _RTOL_DEGENERATE * sv4[..., 0])
    if np.any(singular):
        raise DegenerateGeometryError("H is singular: it does not map planes to planes")
    Ht = np.swapaxes(H, -1, -2)
    Ap = np.swapaxes(np.linalg.solve(Ht, np.swapaxes(A, -1, -2)), -1, -2)
    n = np.linalg.norm(Ap[..., :3], axis=-1, keepdims=True)
    if np.any(n <= 1e-12 * np.linalg.norm(Ap, axis=-1, keepdims=True)):
        raise DegenerateGeometryError("a plane is mapped to the plane at infinity")
    return Ap / n


def _split_similarity(H):
    """From ``H ~ [[lambda R, T], [0, 1]]`` (any scale) return ``(R, T, lambda)``."""
    H = H / H[..., 3:4, 3:4]
    Aff = H[..., :3, :3]
    U, d, Vt = np.linalg.svd(Aff)
    lam = np.cbrt(np.prod(d, -1))
    R = U @ Vt
    return R, H[..., :3, 3], lam


def _euclidean_planes(A, name, min_count=None):
    """Planes (..., I, 4) Euclideanly normalized (8.3); refuses planes at infinity."""
    A = check_vectors(A, 4, name)
    if A.ndim < 2:
        raise ShapeError(f"{name} must have shape (..., I, 4), got {A.shape}")
    if min_count is not None and A.shape[-2] < min_count:
        raise InsufficientDataError(f"{name} needs at least {min_count} planes, got "
                                    f"{A.shape[-2]}")
    n = np.linalg.norm(A[..., :3], axis=-1, keepdims=True)
    if np.any(n <= 1e-12 * np.linalg.norm(A, axis=-1, keepdims=True)) or np.any(n == 0):
        raise DegenerateGeometryError(f"{name} contains the plane at infinity (zero normal)")
    return A / n


def _plane_frame(A, name, weights=None):
    """Conditioning frame of Euclidean planes (..., I, 4) (note 8, Sect. 8.1): the centre ``c``
    is the point closest to all planes in the least squares sense, the scale ``s`` the RMS
    distance of ``c`` from the planes; in the frame ``X_c = (X - c) / s`` the planes have
    distances ``S_c = (S - N^T c) / s`` of RMS 1. Equivariant under motions and changes of unit,
    so estimates computed in the frames do not depend on the origin or the unit.

    Raises DegenerateGeometryError for coplanar (or parallel) normals, which leave the
    translation undetermined (Sect. 8.4)."""
    N, S = A[..., :3], -A[..., 3]
    w = np.ones(S.shape) if weights is None else weights
    NtN = np.swapaxes(N * w[..., None], -1, -2) @ N
    ev = np.linalg.eigvalsh(NtN)
    if np.any(ev[..., 0] <= _RTOL_DEGENERATE * ev[..., -1]):
        raise DegenerateGeometryError(f"the normals of {name} are coplanar or parallel: the "
                                      "translation is not determined (Sect. 8.4)")
    c = np.linalg.solve(NtN, (np.swapaxes(N * w[..., None], -1, -2) @ S[..., None]))[..., 0]
    r = S - _dot(N, c[..., None, :])
    s = np.sqrt(np.sum(w * r**2, axis=-1) / np.sum(w, axis=-1))
    return c, s, r


def _conditioned(A, name, need_scale=True, weights=None):
    """Euclidean planes, their frame ``(c, s)`` and the conditioned planes ``[N; -S_c]``
    (frame weighted by ``weights``, so that a weight acts like a repeated plane)."""
    c, s, r = _plane_frame(A, name, weights)
    if need_scale and np.any(s <= _RTOL_DEGENERATE * np.max(np.abs(A[..., 3]), axis=-1)):
        raise DegenerateGeometryError(f"the planes of {name} meet in one point: the scale is "
                                      "not determined (Sect. 8.4)")
    s = np.where(s > 0, s, 1.0)
    Ac = np.concatenate([A[..., :3], -(r / s[..., None])[..., None]], -1)
    return Ac, c, s


def _unconditioned(R, Tc, lam_c, c, s, cp, sp):
    """(R, T, lambda) of ``X' = lambda R X + T`` from the similarity between the frames."""
    lam = lam_c * sp / s
    T = sp[..., None] * Tc + cp - lam[..., None] * (R @ c[..., None])[..., 0]
    return R, T, lam


def _pair(A, Ap, min_count):
    A = _euclidean_planes(A, "A", min_count)
    Ap = _euclidean_planes(Ap, "Ap", min_count)
    if A.shape[-2] != Ap.shape[-2]:
        raise ShapeError(f"A and Ap must hold the same number of planes, got {A.shape[-2]} "
                         f"and {Ap.shape[-2]}")
    check_batch(A=(A, 2), Ap=(Ap, 2))
    return np.broadcast_arrays(A, Ap)


def plane_pi_bar(A):
    """``Pi_bar(A) = [[S(N), 0], [-S I_3, -N]]`` (6x4) for ``A = [N; -S]`` (8.13), (6.108):
    ``Pi_bar(A) B = 0`` iff ``B`` and ``A`` are the same plane (any scale and sign)."""
    A = check_vectors(A, 4, "A")
    P = np.zeros(A.shape[:-1] + (6, 4))
    P[..., :3, :3] = skew(A[..., :3])
    P[..., 3:, :3] = A[..., 3, None, None] * np.eye(3)
    P[..., 3:, 3] = -A[..., :3]
    return P


def similarity_from_four_planes(A, Ap):
    """Minimal one-step similarity from four plane pairs with consistent normals (8.4)-(8.7).

    ``A``, ``Ap`` (..., 4, 4): rows are planes ``A_i``, ``A'_i`` (Euclideanly normalized here).
    In conditioned frames (:func:`similarity_from_planes_two_step`, Sect. 8.1) it solves
    ``A = A' H`` for ``H ~ [[R, T/lambda], [0, 1/lambda]]`` (8.5), then enforces a rotation by
    the SVD of the upper left block (8.6)-(8.7). Returns ``(R, T, lambda)`` (``R`` may be a
    reflection if the data contain one).

    Raises DegenerateGeometryError if the normals are coplanar or the four planes (nearly)
    meet in one point (8.4), scale-free.
    """
    A, Ap = _pair(A, Ap, 4)
    if A.shape[-2] != 4:
        raise ShapeError(f"exactly four plane pairs are needed, got {A.shape[-2]}")
    Ac, c, s = _conditioned(A, "A")
    Apc, cp, sp = _conditioned(Ap, "Ap")
    sv = np.linalg.svd(Apc, compute_uv=False)
    if np.any(sv[..., -1] <= _RTOL_DEGENERATE * sv[..., 0]):
        raise DegenerateGeometryError("the four planes meet in one point: A' is singular")
    R, Tc, lam_c = _split_similarity(np.linalg.solve(Apc, Ac))
    return _unconditioned(R, Tc, lam_c, c, s, cp, sp)


def motion_from_three_planes(A, Ap):
    """Two-step motion from three plane pairs (8.8)-(8.10): rotation ``R = B' B^{-1}``
    (corrected (8.9), printed ``B^{-1} B'``), projected to the nearest orthogonal matrix, and
    ``T = Y' - R Y`` from the intersection points of the three planes.

    ``A``, ``Ap`` (..., 3, 4), consistent normals. Returns ``(R, T)`` with ``X' = R X + T``
    (``R`` a reflection if the data contain one).

    Raises DegenerateGeometryError for coplanar normals (``|det B| <= 1e-10`` for unit normals).
    """
    A, Ap = _pair(A, Ap, 3)
    if A.shape[-2] != 3:
        raise ShapeError(f"exactly three plane pairs are needed, got {A.shape[-2]}")
    Nm, Npm = A[..., :3], Ap[..., :3]                              # rows N_i^T
    if np.any(np.abs(np.linalg.det(Nm)) <= _RTOL_DEGENERATE) or np.any(
            np.abs(np.linalg.det(Npm)) <= _RTOL_DEGENERATE):
        raise DegenerateGeometryError("the normals are coplanar: no unique intersection point")
    # R B = B' with B = Nm^T: R = B' B^{-1}, i.e. R^T = solve(B^T, B'^T) = solve(Nm, Npm)
    Rr = np.swapaxes(np.linalg.solve(Nm, Npm), -1, -2)
    U, _, Vt = np.linalg.svd(Rr)
    R = U @ Vt
    Y = np.linalg.solve(Nm, -A[..., 3:])[..., 0]
    Yp = np.linalg.solve(Npm, -Ap[..., 3:])[..., 0]
    return R, Yp - (R @ Y[..., None])[..., 0]


def similarity_from_planes_one_step(A, Ap):
    """One-step direct similarity from I >= 4 plane pairs, normals of any sign (8.11)-(8.17).

    Each pair gives ``Pi_bar(A_i) H^T A'_i = 0``, i.e. ``(A'_i^T kron Pi_bar(A_i)) h = 0`` with
    ``h`` the row-major ``vec`` of ``H`` (corrected (8.12): ``A'_i``, not ``A_i``; book
    {eq}`plane-eq-one-step`). The three entries ``H[3, :3]`` are zero, leaving 13 unknowns (12 up
    to scale; printed: 12 columns). ``h`` is the right singular vector of the smallest singular
    value; its sign is fixed by ``H[3, 3] > 0`` (otherwise (8.17) returns a reflection), and the
    affine block is projected to a scaled rotation (8.16)-(8.17). The algebraic solution depends
    on the coordinate frame, so it is computed in the conditioned frames of both plane sets
    (Sect. 8.1) and transformed back. Returns ``(R, T, lambda)``.
    """
    A, Ap = _pair(A, Ap, 4)
    Ac, c, s = _conditioned(A, "A")
    Apc, cp, sp = _conditioned(Ap, "Ap")
    coef = np.einsum("...ni,...nrc->...nric", Apc, plane_pi_bar(Ac))   # (..., I, 6, 4, 4)
    coef = coef.reshape(coef.shape[:-4] + (coef.shape[-4] * 6, 16))
    keep = np.array([c_ for c_ in range(16) if c_ not in (12, 13, 14)])
    Bm = coef[..., keep]
    _, sv, Vt = np.linalg.svd(Bm)
    if np.any(sv[..., -2] <= _RTOL_DEGENERATE * sv[..., 0]):
        raise DegenerateGeometryError("the plane configuration does not determine the similarity")
    h = np.zeros(Bm.shape[:-2] + (16,))
    h[..., keep] = Vt[..., -1, :]
    R, Tc, lam_c = _split_similarity(h.reshape(h.shape[:-1] + (4, 4)))
    return _unconditioned(R, Tc, lam_c, c, s, cp, sp)


def _normal_pairs(N, Np, weights, min_count):
    N = _check_normal(N)
    Np = _check_normal(Np, "Np")
    if N.ndim < 2:
        raise ShapeError(f"N must have shape (..., I, 3), got {N.shape}")
    if N.shape[-2] != Np.shape[-2]:
        raise ShapeError(f"N and Np must hold the same number of normals, got {N.shape[-2]} "
                         f"and {Np.shape[-2]}")
    if N.shape[-2] < min_count:
        raise InsufficientDataError(f"need at least {min_count} normal pairs, got {N.shape[-2]}")
    B = check_batch(N=(N, 2), Np=(Np, 2))
    p = _weights(weights, B + N.shape[-2:-1])
    N = N / np.linalg.norm(N, axis=-1, keepdims=True)
    Np = Np / np.linalg.norm(Np, axis=-1, keepdims=True)
    return N, Np, p


def rotation_from_normals(N, Np, weights=None, proper=True):
    """Rotation from corresponding normals with consistent signs, ``N'_i ~ R N_i`` (8.20)-(8.24).

    Maximizes ``tr(R H)`` with ``H = sum_i p_i N_i N'_i^T = U D V^T``, ``R = V U^T`` (8.24);
    with ``proper`` the last singular vector is flipped if needed so that ``det R = +1``.
    ``N``, ``Np`` (..., I, 3), normalized here; ``weights`` (..., I) the ``p_i`` of (8.22).

    Raises
    ------
    DegenerateGeometryError
        Fewer than two independent normals (the rotation about a common normal is free), or,
        with ``proper=False``, fewer than three (the reflection is not determined); scale-free:
        singular values of ``H`` relative to the largest.
    """
    N, Np, p = _normal_pairs(N, Np, weights, 2)
    Hm = np.swapaxes(N * p[..., None], -1, -2) @ Np
    sv = np.linalg.svd(Hm, compute_uv=False)
    need = 2 if proper else 3
    if np.any(sv[..., need - 1] <= _RTOL_DEGENERATE * sv[..., 0]):
        raise DegenerateGeometryError(f"fewer than {need} independent (weighted) normals: the "
                                      "rotation is not determined")
    return procrustes_rotation(Hm, proper)


def rotation_from_normals_sign_free(N, Np, weights=None):
    """Rotation from normals of unknown sign (8.25)-(8.27).

    ``S(N'_i) R N_i = (N_i^T kron S(N'_i)) vec(R) = 0`` (column-major vec) for all i, each row
    block weighted by ``sqrt(p_i)``; ``vec(R)`` is the right singular vector of the smallest
    singular value, ``R_hat = U V^T sign(det(U V^T))`` for ``R~ = U D V^T``. Always proper
    (``det R = +1``): reflections cannot be recovered.

    Raises DegenerateGeometryError unless the null space is one-dimensional (coplanar or
    parallel normals, scale-free).
    """
    N, Np, p = _normal_pairs(N, Np, weights, 3)
    blk = N[..., :, None, :, None] * skew(Np)[..., :, :, None, :]    # (..., I, row, j, k)
    blk = blk * np.sqrt(p)[..., None, None, None]
    Bm = blk.reshape(blk.shape[:-4] + (blk.shape[-4] * 3, 9))
    _, sv, Vt = np.linalg.svd(Bm)
    if np.any(sv[..., -2] <= _RTOL_DEGENERATE * sv[..., 0]):
        raise DegenerateGeometryError("the normals do not determine the rotation linearly "
                                      "(parallel or coplanar normals)")
    r = Vt[..., -1, :]
    Rt = np.swapaxes(r.reshape(r.shape[:-1] + (3, 3)), -1, -2)      # column-major vec
    U, _, Vt2 = np.linalg.svd(Rt)
    R = U @ Vt2
    return R * np.sign(np.linalg.det(R))[..., None, None]


def orient_plane_pairs(A, Ap, R):
    """Flip the sign of ``A'_i`` where ``N'_i^T R N_i < 0``, making the normals consistent."""
    A = check_vectors(A, 4, "A")
    Ap = check_vectors(Ap, 4, "Ap")
    R = _check_orthogonal(R)
    check_batch(A=(A, 1), Ap=(Ap, 1), R=(R[..., None, :, :], 2))
    s = np.sign(_dot(Ap[..., :3], (R[..., None, :, :] @ A[..., :3, None])[..., 0]))
    s = np.where(s == 0, 1.0, s)
    return Ap * s[..., None]


def translation_scale_from_planes(A, Ap, R, weights=None):
    """Translation and scale given the rotation, consistent normals (Sect. 8.3.2.3, corrected).

    With ``X' = lambda R X + T`` a plane ``N^T X = S`` maps to ``N' = R N``,
    ``S' = lambda S + N'^T T`` (book {eq}`plane-eq-translation-scale`); the weighted least
    squares solution (8.33) of ``S'_i = [N'_i^T, S_i] [T; lambda]`` with weights ``w_i`` is
    returned as ``(T, lambda)``. ``N'_i`` is taken as ``R N_i`` (the rotated normal of the first
    cloud), so only the distances carry the noise of this step. Solved in the conditioned frames
    of both plane sets (Sect. 8.1), which makes it independent of origin and unit.

    Raises DegenerateGeometryError for coplanar normals or planes through one point (8.4).
    """
    A, Ap = _pair(A, Ap, 4)
    R = _check_orthogonal(R)
    w = _weights(weights, A.shape[:-1])
    Ac, c, s = _conditioned(A, "A", weights=w)
    Apc, cp, sp = _conditioned(Ap, "Ap", weights=w)
    Nr = (R[..., None, :, :] @ Ac[..., :3, None])[..., 0]
    Bm = np.concatenate([Nr, -Ac[..., 3:]], -1)
    b = -Apc[..., 3]
    Nm = np.swapaxes(Bm * w[..., None], -1, -2) @ Bm
    d = np.sqrt(np.maximum(np.diagonal(Nm, axis1=-2, axis2=-1), np.finfo(float).tiny))
    ev = np.linalg.eigvalsh(Nm / d[..., :, None] / d[..., None, :])
    if np.any(ev[..., 0] <= _RTOL_DEGENERATE * ev[..., -1]):
        raise DegenerateGeometryError("normals coplanar or planes through one point: translation "
                                      "and scale are not determined")
    x = np.linalg.solve(Nm, (np.swapaxes(Bm * w[..., None], -1, -2) @ b[..., None]))[..., 0]
    _, T, lam = _unconditioned(R, x[..., :3], x[..., 3], c, s, cp, sp)
    return T, lam


def similarity_from_planes_two_step(A, Ap, weights_rot=None, weights_dist=None,
                                    consistent=False, proper=True):
    """Two-step direct similarity from I >= 4 plane pairs (Sect. 8.3.2).

    Rotation from the normals: with ``consistent`` by (8.20)-(8.24), otherwise sign-free by
    (8.25)-(8.27) with the weights ``weights_rot`` (``p_i`` of (8.22)); then the pairs are
    oriented consistently (:func:`orient_plane_pairs`) and ``T``, ``lambda`` follow from the
    distances with the weights ``weights_dist`` (``w_i`` of (8.31)-(8.33),
    :func:`translation_scale_from_planes`). Returns ``(R, T, lambda)`` with
    ``X' = lambda R X + T``. With ``consistent`` and ``proper=False`` the rotation step may
    return a reflection, as Table 8.1 allows for consistent normals; the sign-free rotation is
    always proper.
    """
    A, Ap = _pair(A, Ap, 4)
    if consistent:
        R = rotation_from_normals(A[..., :3], Ap[..., :3], weights_rot, proper=proper)
    else:
        R = rotation_from_normals_sign_free(A[..., :3], Ap[..., :3], weights_rot)
    Ap = orient_plane_pairs(A, Ap, R)
    T, lam = translation_scale_from_planes(A, Ap, R, weights_dist)
    return R, T, lam


def two_step_covariance(X0, Q, var, X0p, Qp, varp, R, T, lam, weights_rot=None,
                        weights_dist=None):
    """Analytic first-order covariance of the two-step similarity from planes in centroid form
    (Sect. 8.3.2, sign-free rotation (8.25)-(8.27), translation and scale (8.30)-(8.33)).

    The planes ``{X0_i, Q_i; var_i}`` and ``{X0'_i, Q'_i; var'_i}`` are perturbed by their
    reduced parameters (6.10): ``dN = e_2 q_1 + e_3 q_2``, ``dS = e_1 + X0^T dN``.

    *Rotation.* The constraints ``c_i = S(N'_i) R N_i`` (8.25) change by
    ``dc_i = S(m_i)(R dN_i - dN'_i)``, ``m_i = R N_i``; the null vector ``r = vec R`` of the
    weighted design ``B = [sqrt(p_i) N_i^T kron S(N'_i)]`` (8.26) moves by
    ``dr = -(B^T B)^+ B^T W^(1/2) dc`` (first-order perturbation of a singular vector), and
    the projection to a rotation (8.27) keeps the skew part: ``dtheta = vee(skew(dR R^T))``,
    ``dR = unvec(dr)``.

    *Translation and scale.* With rows ``b_i = [m_i^T, S_i]`` and weights ``w_i`` the least
    squares solution (8.33) of ``S'_i = m_i^T T + lambda S_i`` changes by
    ``(B_2^T W_2 B_2)^-1 B_2^T W_2 drho``, ``drho_i = dS'_i - (m_i x T)^T dtheta - T^T R dN_i
    - lambda dS_i + (dm_i - dN'_i)^T c'``, the last term because the package refers the
    distances of the second cloud to its conditioning centre ``c'`` (Sect. 8.1), which makes
    the estimate independent of the origin.

    Parameters
    ----------
    X0, Q, var, X0p, Qp, varp : ndarray (I, 3), (I, 3, 3), (I, 3)
        The true (or fitted) planes of both clouds in centroid form.
    R, T, lam : the similarity ``X' = lam R X + T`` at which to linearize.
    weights_rot, weights_dist : ndarray (I,), optional
        The weights ``p_i`` and ``w_i`` given to :func:`similarity_from_planes_two_step`.

    Returns
    -------
    ndarray (7, 7)
        Covariance of ``[dtheta, T, lambda]`` (``R := R(dtheta) R``).
    """
    X0, Q, var, B1 = _centroid_planes(X0, Q, var)
    X0p, Qp, varp, B2 = _centroid_planes(X0p, Qp, varp, "p")
    if B1 or B2:
        raise ShapeError("two_step_covariance takes one configuration (no batch axes)")
    I = X0.shape[0]
    if X0p.shape[0] != I or I < 4:
        raise InsufficientDataError("need the same number I >= 4 of planes in both clouds")
    R = check_rotation(R, "R", atol=1e-6)
    T = check_vectors(T, 3, "T")
    lam = check_positive(lam, "lam")
    p = _weights(weights_rot, (I,))
    w = _weights(weights_dist, (I,))
    N, q1, q2 = Q[:, :, 2], Q[:, :, 0], Q[:, :, 1]
    m = N @ R.T                                                     # R N_i
    sgn = np.sign(_dot(Qp[:, :, 2], m))
    sgn = np.where(sgn == 0, 1.0, sgn)
    Jn = np.stack([np.zeros_like(q1), q1, q2], -1)                  # dN_i / de_i (I, 3, 3)
    Jnp = sgn[:, None, None] * np.stack([np.zeros_like(q1), Qp[:, :, 0], Qp[:, :, 1]], -1)
    Js = np.stack([np.ones(I), _dot(X0, q1), _dot(X0, q2)], -1)     # dS_i / de_i (I, 3)
    Jsp = sgn[:, None] * np.stack([np.ones(I), _dot(X0p, Qp[:, :, 0]), _dot(X0p, Qp[:, :, 1])],
                                  -1)
    # rotation: dc_i = S(m_i) (R dN_i - dN'_i), as a map of e = [e_1..e_I, e'_1..e'_I]
    Sm = skew(m)
    dc = np.zeros((I, 3, 2 * I, 3))
    dc[np.arange(I), :, np.arange(I), :] = Sm @ R @ Jn
    dc[np.arange(I), :, I + np.arange(I), :] = -Sm @ Jnp
    dc = (np.sqrt(p)[:, None, None, None] * dc).reshape(3 * I, 6 * I)
    Np_al = m                                                       # true N'_i = R N_i
    Bm = (np.sqrt(p)[:, None, None, None]
          * (N[:, None, :, None] * skew(Np_al)[:, :, None, :])).reshape(3 * I, 9)
    dr = -np.linalg.pinv(Bm.T @ Bm, rcond=1e-10, hermitian=True) @ Bm.T @ dc   # (9, 6I)
    dR = np.swapaxes(dr.T.reshape(6 * I, 3, 3), -1, -2)             # column-major unvec
    K = dR @ R.T
    Kskew = 0.5 * (K - np.swapaxes(K, -1, -2))
    Lrot = np.stack([Kskew[:, 2, 1], Kskew[:, 0, 2], Kskew[:, 1, 0]], 0)   # (3, 6I)
    # translation and scale
    S = _dot(N, X0)
    B2m = np.c_[m, S]
    Nm2 = (B2m * w[:, None]).T @ B2m
    drho = np.zeros((I, 6 * I))
    drho[np.arange(I)[:, None], 3 * (I + np.arange(I))[:, None] + np.arange(3)] = Jsp
    drho[np.arange(I)[:, None], 3 * np.arange(I)[:, None] + np.arange(3)] = (
        -np.einsum("j,jk,ika->ia", T, R, Jn) - lam * Js)
    drho -= np.cross(m, T) @ Lrot
    # the distances of the second cloud are referred to its conditioning centre c' (Sect. 8.1),
    # which adds (dm_i - dN'_i)^T c' with dm_i = dtheta x m_i + R dN_i
    Ap_true = np.c_[Qp[:, :, 2] * sgn[:, None], -sgn * _dot(Qp[:, :, 2], X0p)]
    cp = _plane_frame(Ap_true, "the planes of the second cloud", w)[0]
    drho += np.cross(m, cp) @ Lrot
    drho[np.arange(I)[:, None], 3 * np.arange(I)[:, None] + np.arange(3)] += (
        np.einsum("j,jk,ika->ia", cp, R, Jn))
    drho[np.arange(I)[:, None], 3 * (I + np.arange(I))[:, None] + np.arange(3)] -= (
        np.einsum("j,ija->ia", cp, Jnp))
    Lts = np.linalg.solve(Nm2, (B2m * w[:, None]).T @ drho)          # (4, 6I)
    L = np.concatenate([Lrot, Lts], 0)
    Sig = np.concatenate([var.ravel(), varp.ravel()])
    return (L * Sig) @ L.T


# ----------------------------------------------------------------------------------------------
# optimal mean of planes given in centroid form (note 6, Sect. 6.4)


def _null3(N):
    """Orthonormal basis (..., 3, 2) of the plane orthogonal to the unit 3-vectors ``N``."""
    N = N / np.linalg.norm(N, axis=-1, keepdims=True)
    k = np.argmin(np.abs(N), axis=-1)
    e = np.eye(3)[k]
    u = np.cross(N, e)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(N, u)
    return np.stack([u, v], -1)


def _centroid_planes(X0, Q, var, suffix=""):
    X0 = check_vectors(X0, 3, "X0" + suffix)
    Q = check_rotation(Q, "Q" + suffix, atol=1e-6)
    var = check_vectors(var, 3, "var" + suffix)
    if np.any(var <= 0):
        raise CovarianceError(f"the variances var{suffix} of the planes must be positive")
    if X0.ndim < 2:
        raise ShapeError(f"X0{suffix} must have shape (..., I, 3), got {X0.shape}")
    B = check_batch(**{"X0" + suffix: (X0, 2), "Q" + suffix: (Q, 3), "var" + suffix: (var, 2)})
    return X0, Q, var, B


def mean_plane(X0, Q, var, x0=None, tol=1e-10, maxiter=30):
    """Statistically optimal mean of I planes given in centroid form (note 6, Sect. 6.4.3).

    Each plane ``i`` ``{X0_i, Q_i; var_i}`` contributes the three conditions (6.122)-(6.127),
    written as reduced deviations of the mean plane ``(N, D)`` from plane ``i``::

        f_i = [N^T X0_i - D,  q_i1^T N,  q_i2^T N]  ~  N(0, Diag(var_i))

    (to first order ``q_i1^T N = -(N_i - N)^T q_i1``, ``N^T X0_i - D`` the distance of the
    i-th centroid from the mean plane). The estimate minimizes ``sum_i f_i^T Diag(var_i)^{-1}
    f_i`` with :func:`pcvnotes.ghm.gauss_helmert` (observations ``l_i = 0``, constraints
    ``f_i(x) - y_i = 0``), parameters ``x = [N; D]`` with ``|N| = 1`` updated minimally.
    The normal matrix is (6.134)-(6.138) (book {eq}`plane-eq-mean-normal`). The centroids are
    referred to their weighted mean ``c`` before estimating, so the result does not depend on
    the origin.

    Parameters
    ----------
    X0 : ndarray (..., I, 3); Q : (..., I, 3, 3); var : (..., I, 3)
        The planes; optional leading batch axes B are estimated simultaneously.
    x0 : ndarray (..., 4), optional
        Approximate ``[N; D]``; default from the weighted mean normal and centroid.

    Returns
    -------
    (CentroidPlane, GHMResult)
        The mean plane in centroid form (via :func:`centroid_from_homogeneous`), and the raw
        estimation result (``x = [N; D]`` with ``D`` relative to ``c``, ``cov_x`` for the
        corrections ``[dN_u, dN_v, dD]``, redundancy ``3I - 3``).
    """
    X0, Q, var, B0 = _centroid_planes(X0, Q, var)
    I = X0.shape[-2]
    if I < 2:
        raise InsufficientDataError("averaging needs at least two planes")
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    X0, Q, var = (np.broadcast_to(a, B0 + a.shape[-k:]) for a, k in ((X0, 2), (Q, 3), (var, 2)))
    wq = 1.0 / var[..., 0]
    c = np.einsum("...i,...ij->...j", wq, X0) / wq.sum(-1)[..., None]
    X0 = X0 - c[..., None, :]
    Ni = Q[..., :, 2]
    if x0 is None:
        s = np.sign(_dot(Ni, Ni[..., :1, :]))
        w = 1.0 / var[..., 1]
        N0 = np.einsum("...i,...i,...ij->...j", w, s, Ni)
        N0 = N0 / np.linalg.norm(N0, axis=-1, keepdims=True)
        x0 = np.concatenate([N0, np.zeros(N0.shape[:-1] + (1,))], -1)
    else:
        x0 = check_vectors(x0, 4, "x0")
        if np.any(np.linalg.norm(x0[..., :3], axis=-1) == 0):
            raise DegenerateGeometryError("x0 has a zero normal")
        x0 = np.concatenate([x0[..., :3], x0[..., 3:] - _dot(x0[..., :3], c)[..., None]], -1)
    B = np.broadcast_shapes(B0, x0.shape[:-1])
    l = np.zeros(B + (I, 3))
    cov = np.broadcast_to(var[..., :, None] * np.eye(3), B + (I, 3, 3))
    q1, q2 = Q[..., :, 0], Q[..., :, 1]

    def g(x, y):
        N, D = x[..., None, :3], x[..., None, 3]
        return np.stack([_dot(X0, N) - D, _dot(q1, N), _dot(q2, N)], -1) - y

    def jac_x(x, y):
        Jn = _null3(x[..., :3])[..., None, :, :]                     # (..., 1, 3, 2)
        out = np.zeros(B + (I, 3, 3))
        out[..., 0, :2] = (X0[..., None, :] @ Jn)[..., 0, :]
        out[..., 0, 2] = -1.0
        out[..., 1, :2] = (q1[..., None, :] @ Jn)[..., 0, :]
        out[..., 2, :2] = (q2[..., None, :] @ Jn)[..., 0, :]
        return out

    def jac_y(x, y):
        return np.broadcast_to(-np.eye(3), B + (I, 3, 3))

    def update(x, dx):
        Jn = _null3(x[..., :3])
        N = x[..., :3] + (Jn @ dx[..., :2, None])[..., 0]
        N = N / np.linalg.norm(N, axis=-1, keepdims=True)
        return np.concatenate([N, x[..., 3:] + dx[..., 2:]], -1)

    res = gauss_helmert(g, l, cov, np.broadcast_to(x0, B + (4,)).copy(), jac_x=jac_x,
                        jac_y=jac_y, update_x=update, tol=tol, maxiter=maxiter)
    x = res.x
    J = np.zeros(B + (4, 3))
    J[..., :3, :2] = _null3(x[..., :3])
    J[..., 3, 2] = -1.0
    cov_A = J @ res.cov_x @ np.swapaxes(J, -1, -2)
    A = np.concatenate([x[..., :3], -x[..., 3:]], -1)
    plane = centroid_from_homogeneous(A, cov_A)
    plane.X0 = plane.X0 + c
    return plane, res


def patch_insertion_test(patch, mean):
    """Test statistic for inserting a patch into a mean plane (note 6, (6.104)-(6.106)).

    With both planes Euclideanly normalized, the new patch's normal given the sign of the
    mean's, and ``J_r(A) = [[null(N^T), 0], [0, 1]]`` (6.107) at the current mean::

        d = J_r^T (A_patch - A_mean),  Sigma_dd = J_r^T (Sigma_patch + Sigma_mean) J_r,
        T = d^T Sigma_dd^-1 d  ~  chi2_3

    if the patch lies in the mean plane and is independent of it (the mean from the *other*
    patches). Large ``T`` rejects the insertion.

    Parameters
    ----------
    patch, mean : CentroidPlane
        The new patch and the current mean (batch axes broadcast).

    Returns
    -------
    (T, p) : ndarray (...)
        The statistic and its p-value under ``chi2_3``.
    """
    from scipy import stats as _st

    for name, p in (("patch", patch), ("mean", mean)):
        if not isinstance(p, CentroidPlane):
            raise ArgumentTypeError(f"{name} must be a CentroidPlane, got {type(p).__name__}")
    check_batch(patch=(patch.X0, 1), mean=(mean.X0, 1))
    if np.any(patch.var <= 0) or np.any(mean.var <= 0):
        raise CovarianceError("the variances of both planes must be positive")
    Am, Ap = mean.A, patch.A
    s = np.sign(_dot(Am[..., :3], Ap[..., :3]))
    Ap = Ap * np.where(s == 0, 1.0, s)[..., None]
    Jr = np.zeros(np.broadcast_shapes(Am.shape, Ap.shape)[:-1] + (4, 3))
    Jr[..., :3, :2] = _null3(Am[..., :3])
    Jr[..., 3, 2] = 1.0
    JrT = np.swapaxes(Jr, -1, -2)
    d = (JrT @ (Ap - Am)[..., None])[..., 0]
    S_dd = JrT @ (patch.cov_A + mean.cov_A) @ Jr
    T = _dot(d, np.linalg.solve(S_dd, d[..., None])[..., 0])
    return T, _st.chi2.sf(T, 3)


# ----------------------------------------------------------------------------------------------
# motion from plane pairs in centroid form (note 6, Sect. 6.5)


def _apply_reduced(X0, Q, e):
    """Centroid forms changed by reduced parameters ``e = [dq, dN_1, dN_2]`` (6.10): the centroid
    moves along the normal, the frame rotates by ``r = e_2 q_2 - e_3 q_1`` so that
    ``dN = r x N = e_2 q_1 + e_3 q_2``."""
    X0n = X0 + e[..., :1] * Q[..., :, 2]
    r = e[..., 1:2] * Q[..., :, 1] - e[..., 2:3] * Q[..., :, 0]
    return X0n, so3_exp(r) @ Q


def perturb_centroid_planes(X0, Q, e):
    """Public form of the private ``_apply_reduced``: returns ``(X0, Q)`` of planes changed by the
    reduced parameters ``e`` (..., 3); used to simulate uncertain planes in centroid form."""
    X0 = check_vectors(X0, 3, "X0")
    Q = check_rotation(Q, "Q", atol=1e-6)
    e = check_vectors(e, 3, "e")
    check_batch(X0=(X0, 1), Q=(Q, 2), e=(e, 1))
    return _apply_reduced(X0, Q, e)


def motion_from_planes_direct(X0, N, X0p, Np, weights_rot=None, weights_dist=None,
                              consistent=True):
    """Direct motion ``X' = R X + T`` from corresponding planes given by a point and a normal
    (note 6, Sect. 6.5.2, (6.156)-(6.161), written for this direction).

    The rotation follows from the normals ``N'_i = R N_i`` (6.156): by the SVD (6.157)-(6.158)
    (:func:`rotation_from_normals`, consistent signs), or with ``consistent=False`` sign-free
    (:func:`rotation_from_normals_sign_free`). The translation then solves the constraints
    (6.155) ``N'_i^T (R X0_i + T - X0'_i) = 0`` in the weighted least squares sense
    (6.159)-(6.161): ``B^T W B T = B^T W b`` with ``B = [N'_i^T]``,
    ``b = [N'_i^T (X0'_i - R X0_i)]``. The constraints do not depend on the sign of ``N'_i``.

    Parameters
    ----------
    X0, N, X0p, Np : ndarray (..., I, 3)
        Points on (e.g. centroids of) the planes and their normals, I >= 3 (I >= 2 normals
        with ``consistent``, but three non-coplanar normals for the translation).
    weights_rot, weights_dist : ndarray (..., I), optional
        Weights of the normals (e.g. ``1/(sigma_phi^2 + sigma_psi^2 + ...)``) and of the
        distances (``1/(sigma_q^2 + sigma_q'^2)``).

    Returns
    -------
    (R, T)

    Raises
    ------
    DegenerateGeometryError
        Normals that do not determine the rotation, or coplanar normals (translation).
    """
    X0 = check_vectors(X0, 3, "X0")
    X0p = check_vectors(X0p, 3, "X0p")
    N, Np, w_rot = _normal_pairs(N, Np, weights_rot, 3)
    B = check_batch(X0=(X0, 2), N=(N, 2), X0p=(X0p, 2), Np=(Np, 2))
    if consistent:
        R = rotation_from_normals(N, Np, weights_rot)
    else:
        R = rotation_from_normals_sign_free(N, Np, weights_rot)
    w = _weights(weights_dist, B + N.shape[-2:-1])
    RX0 = (R[..., None, :, :] @ X0[..., None])[..., 0]
    b = _dot(Np, X0p - RX0)
    Nm = np.swapaxes(Np * w[..., None], -1, -2) @ Np
    ev = np.linalg.eigvalsh(Nm)
    if np.any(ev[..., 0] <= _RTOL_DEGENERATE * ev[..., -1]):
        raise DegenerateGeometryError("the (weighted) normals are coplanar: the translation "
                                      "along their common perpendicular is not determined")
    T = np.linalg.solve(Nm, (np.swapaxes(Np * w[..., None], -1, -2) @ b[..., None]))[..., 0]
    return R, T


def motion_from_planes(X0, Q, var, X0p, Qp, varp, R0=None, T0=None, tol=1e-9, maxiter=30):
    """Optimal motion ``X' = R X + T`` from corresponding planes in centroid form (note 6,
    Sect. 6.5.3, Gauss-Helmert model).

    Per pair the three constraints (6.154)-(6.155), (6.162) (written for this direction)::

        g_i = [N'_i^T (R X0_i + T - X0'_i),  q'_i1^T R N_i,  q'_i2^T R N_i] = 0,

    the observations are both planes with their reduced covariances ``Diag(var_i)``,
    ``Diag(var'_i)`` (6.170); parameters ``dx = [dtheta, dT]`` with ``R := R(dtheta) R`` (6.172).
    Solved by :func:`pcvnotes.ghm.gauss_helmert` with the analytic Jacobians (6.166)-(6.168)
    (for this direction, in the reduced parameters of both planes). The constraints do not
    depend on the signs of the normals. The centroids are centred and scaled (by the RMS spread
    of the first set) before estimating, so the result does not depend on origin or unit.

    Parameters
    ----------
    X0, Q, var : ndarray (..., I, 3), (..., I, 3, 3), (..., I, 3)
        Planes of the first cloud; ``X0p, Qp, varp`` of the second, in the same order.
    R0, T0 : ndarray (..., 3, 3), (..., 3), optional
        Approximate motion; default: the weighted direct solution
        :func:`motion_from_planes_direct` (sign-free).

    Returns
    -------
    (R, T, GHMResult)
        ``result.cov_x`` (..., 6, 6) is the covariance of ``[dtheta, dT]`` (left perturbation,
        in the original coordinates), redundancy ``3 I - 6``; ``result.x`` refers to the
        centred, scaled frame.
    """
    X0, Q, var, B1 = _centroid_planes(X0, Q, var)
    X0p, Qp, varp, B2 = _centroid_planes(X0p, Qp, varp, "p")
    I = X0.shape[-2]
    if X0p.shape[-2] != I:
        raise ShapeError(f"both clouds need the same number of planes, got {I} and "
                         f"{X0p.shape[-2]}")
    if I < 3:
        raise InsufficientDataError("a motion from planes needs at least three plane pairs")
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    B = check_batch(X0=(X0, 2), X0p=(X0p, 2), Q=(Q, 3), Qp=(Qp, 3))
    # centre both clouds, scale by the spread of the first (a motion keeps the scale)
    c = X0.mean(-2)
    cp = X0p.mean(-2)
    s = np.sqrt(np.mean(np.sum((X0 - c[..., None, :]) ** 2, -1), -1))
    s = np.where(s > 0, s, np.sqrt(np.mean(var[..., 0], -1)))
    sb = s[..., None, None]
    Xa = (X0 - c[..., None, :]) / sb
    Xb = (X0p - cp[..., None, :]) / sb
    va = var / np.stack([s**2, np.ones_like(s), np.ones_like(s)], -1)[..., None, :]
    vb = varp / np.stack([s**2, np.ones_like(s), np.ones_like(s)], -1)[..., None, :]
    if R0 is None or T0 is None:
        w_rot = 1 / (va[..., 1] + va[..., 2] + vb[..., 1] + vb[..., 2])
        R_, Tc_ = motion_from_planes_direct(Xa, Q[..., :, 2], Xb, Qp[..., :, 2], w_rot,
                                            1 / (va[..., 0] + vb[..., 0]), consistent=False)
    if R0 is None:
        R0 = R_
    else:
        R0 = check_rotation(R0, "R0", atol=1e-6)
    if T0 is None:
        Tc0 = Tc_
    else:
        T0 = check_vectors(T0, 3, "T0")
        # T = s T_c + c' - R c
        Tc0 = (T0 - cp + (R0 @ c[..., None])[..., 0]) / s[..., None]
    R0 = np.broadcast_to(R0, B + (3, 3))
    Tc0 = np.broadcast_to(Tc0, B + (3,))
    x0 = np.concatenate([R0.reshape(B + (9,)), Tc0], -1)

    def pack(X0_, Q_, X0p_, Qp_):
        return np.concatenate([X0_, Q_.reshape(Q_.shape[:-2] + (9,)), X0p_,
                               Qp_.reshape(Qp_.shape[:-2] + (9,))], -1)

    def unpack(y):
        return (y[..., 0:3], y[..., 3:12].reshape(y.shape[:-1] + (3, 3)), y[..., 12:15],
                y[..., 15:24].reshape(y.shape[:-1] + (3, 3)))

    l = pack(np.broadcast_to(Xa, B + (I, 3)), np.broadcast_to(Q, B + (I, 3, 3)),
             np.broadcast_to(Xb, B + (I, 3)), np.broadcast_to(Qp, B + (I, 3, 3))).copy()
    cov = np.zeros(np.broadcast_shapes(va.shape[:-1], vb.shape[:-1]) + (6, 6))
    idx = np.arange(3)
    cov[..., idx, idx] = va
    cov[..., idx + 3, idx + 3] = vb

    def g(x, y):
        R = x[..., :9].reshape(x.shape[:-1] + (3, 3))[..., None, :, :]
        T = x[..., None, 9:12]
        a, Qa, b, Qb = unpack(y)
        RN = (R @ Qa[..., :, 2:3])[..., 0]
        RX = (R @ a[..., None])[..., 0]
        return np.stack([_dot(Qb[..., :, 2], RX + T - b), _dot(Qb[..., :, 0], RN),
                         _dot(Qb[..., :, 1], RN)], -1)

    def jac_x(x, y):
        R = x[..., :9].reshape(x.shape[:-1] + (3, 3))[..., None, :, :]
        a, Qa, _, Qb = unpack(y)
        RX = (R @ a[..., None])[..., 0]
        RN = (R @ Qa[..., :, 2:3])[..., 0]
        out = np.zeros(RX.shape[:-1] + (3, 6))
        # d(R a)/d(dtheta) = -S(R a) for R := R(dtheta) R: rows -n^T S(v) = (v x n)^T
        out[..., 0, :3] = np.cross(RX, Qb[..., :, 2])
        out[..., 0, 3:] = Qb[..., :, 2]
        out[..., 1, :3] = np.cross(RN, Qb[..., :, 0])
        out[..., 2, :3] = np.cross(RN, Qb[..., :, 1])
        return out

    def jac_y(x, y):
        R = x[..., :9].reshape(x.shape[:-1] + (3, 3))[..., None, :, :]
        a, Qa, b, Qb = unpack(y)
        T = x[..., None, 9:12]
        RQa = R @ Qa                                              # R [q1, q2, N] of plane a
        n_b, q1_b, q2_b = Qb[..., :, 2], Qb[..., :, 0], Qb[..., :, 1]
        d = (R @ a[..., None])[..., 0] + T - b
        out = np.zeros(d.shape[:-1] + (3, 6))
        # plane a: centroid along its normal (e_1), normal along q1, q2 (e_2, e_3), (6.10)
        out[..., 0, 0] = _dot(n_b, RQa[..., :, 2])
        out[..., 1, 1] = _dot(q1_b, RQa[..., :, 0])
        out[..., 1, 2] = _dot(q1_b, RQa[..., :, 1])
        out[..., 2, 1] = _dot(q2_b, RQa[..., :, 0])
        out[..., 2, 2] = _dot(q2_b, RQa[..., :, 1])
        # plane b: its frame rotates by e_2 q2 - e_3 q1, so dN = e_2 q1 + e_3 q2,
        # dq1 = -e_2 N, dq2 = -e_3 N; its centroid moves along N by e_1
        out[..., 0, 3] = -1.0
        out[..., 0, 4] = _dot(q1_b, d)
        out[..., 0, 5] = _dot(q2_b, d)
        out[..., 1, 4] = -_dot(n_b, RQa[..., :, 2])
        out[..., 2, 5] = -_dot(n_b, RQa[..., :, 2])
        return out

    def update_x(x, dx):
        R = x[..., :9].reshape(x.shape[:-1] + (3, 3))
        Rn = so3_exp(dx[..., :3]) @ R
        return np.concatenate([Rn.reshape(x.shape[:-1] + (9,)), x[..., 9:] + dx[..., 3:]], -1)

    def update_y(y, dy):
        a, Qa, b, Qb = unpack(y)
        a, Qa = _apply_reduced(a, Qa, dy[..., :3])
        b, Qb = _apply_reduced(b, Qb, dy[..., 3:])
        return pack(a, Qa, b, Qb)

    def residual(y, ll):
        out = []
        for (ya, Qy), (la, Ql) in zip((unpack(y)[:2], unpack(y)[2:]),
                                      (unpack(ll)[:2], unpack(ll)[2:])):
            Ny = Qy[..., :, 2] * np.sign(_dot(Qy[..., :, 2], Ql[..., :, 2]))[..., None]
            out.append(np.stack([_dot(Ql[..., :, 2], ya - la), _dot(Ql[..., :, 0], Ny),
                                 _dot(Ql[..., :, 1], Ny)], -1))
        return np.concatenate(out, -1)

    res = gauss_helmert(g, l, cov, x0, jac_x=jac_x, jac_y=jac_y, update_x=update_x,
                        update_y=update_y, residual=residual, tol=tol, maxiter=maxiter, dof_x=6)
    R = res.x[..., :9].reshape(B + (3, 3))
    Rc = (R @ c[..., None])[..., 0]
    T = s[..., None] * res.x[..., 9:] + cp - Rc
    # [dtheta, dT] = [[I, 0], [S(R c), s I]] [dtheta, dT_c]
    Jt = np.zeros(B + (6, 6))
    Jt[..., :3, :3] = np.eye(3)
    Jt[..., 3:, :3] = skew(Rc)
    Jt[..., 3:, 3:] = s[..., None, None] * np.eye(3)
    res.cov_x = Jt @ res.cov_x @ np.swapaxes(Jt, -1, -2)
    return R, T, res


def mean_plane_algebraic(A, cov_A):
    """Algebraic (suboptimal) mean of uncertain planes and its covariance (note 6, Sect. 6.4.2).

    Each plane ``A_j = [N_j; -D_j]`` (Euclideanly normalized here, covariance propagated) gives
    the three constraints ``X_j A = 0`` with ``X_j = [-D_j I_3 | -N_j]`` (the last three rows
    of ``Pi_bar(A_j) A = 0``, (6.108)-(6.110); they need ``D_j != 0``). The mean is the right
    singular vector of the stacked ``3J x 4`` matrix (6.111)-(6.112), Euclideanly normalized.
    Its first-order covariance is the sandwich (6.113)-(6.119)::

        Sigma_ArAr = X_r^+ Z Sigma_yy Z^T X_r^+T,  X_r = X J_r(A),  Z = Diag(Z_j J_r(A)),
        Z_j = [D I_3 | N],  Sigma_yy = Diag(J_r^T Sigma_AjAj J_r),  Sigma_AA = J_r Sigma_ArAr J_r^T

    with ``J_r(A) = [[null(N^T), 0], [0, 1]]`` (6.107).

    The algebraic solution depends on the coordinate frame (the note asks for one in which all
    ``D_j`` are non-zero). It is computed in a canonical frame: origin at ``p - s n``, unit
    ``s``, with ``p`` the mean of the planes' centroids (:func:`centroid_from_homogeneous`),
    ``n`` their mean normal and ``s^2`` the mean squared spread of the centroids plus the ratio
    of the mean distance and tilt variances; there every ``D_j`` is about 1. Mean and covariance
    are transformed back, so the result does not depend on origin or unit.

    Parameters
    ----------
    A : ndarray (..., J, 4); cov_A : ndarray (..., J, 4, 4) of rank 3

    Returns
    -------
    (A_mean (..., 4), cov (..., 4, 4))
    """
    A = check_vectors(A, 4, "A")
    if A.ndim < 2:
        raise ShapeError(f"A must have shape (..., J, 4), got {A.shape}")
    cov_A = check_covariance(cov_A, 4, "cov_A", semidefinite=True)
    B = check_batch(A=(A, 2), cov_A=(cov_A, 3))
    J = A.shape[-2]
    if J < 2:
        raise InsufficientDataError("averaging needs at least two planes")
    A, cov_A = np.broadcast_to(A, B + (J, 4)), np.broadcast_to(cov_A, B + (J, 4, 4))
    planes = centroid_from_homogeneous(A, cov_A)          # Euclidean; refuses N = 0, rank != 3
    A = planes.A
    cov_A = planes.cov_A
    N = A[..., :3]
    sgn = np.sign(_dot(N, N[..., :1, :]))
    n = np.sum(sgn[..., None] * N, -2)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    p = planes.X0.mean(-2)
    spread = np.mean(np.sum((planes.X0 - p[..., None, :]) ** 2, -1), -1)
    s = np.sqrt(spread + np.mean(planes.var[..., 0], -1)
                / np.mean(planes.var[..., 1] + planes.var[..., 2], -1))
    o = p - s[..., None] * n
    # A_c = K A with K = [[I, 0], [o^T / s, 1 / s]] (frame X_c = (X - o) / s)
    K = np.zeros(B + (4, 4))
    K[..., :3, :3] = np.eye(3)
    K[..., 3, :3] = o / s[..., None]
    K[..., 3, 3] = 1 / s
    Kj = K[..., None, :, :]
    A = (Kj @ A[..., None])[..., 0]
    cov_A = Kj @ cov_A @ np.swapaxes(Kj, -1, -2)
    D = -A[..., 3]
    if np.any(np.abs(D) < 1e-3):
        raise DegenerateGeometryError("a plane passes (nearly) through the origin of the "
                                      "canonical frame: the planes are too different to average")
    Xj = np.zeros(A.shape[:-1] + (3, 4))
    Xj[..., :3] = -D[..., None, None] * np.eye(3)
    Xj[..., 3] = -A[..., :3]
    Xs = Xj.reshape(A.shape[:-2] + (3 * J, 4))
    Am = np.linalg.svd(Xs)[2][..., -1, :]
    Am = Am / np.linalg.norm(Am[..., :3], axis=-1, keepdims=True)
    Am = Am * np.sign(_dot(Am[..., :3], A[..., 0, :3]))[..., None]
    Jr = np.zeros(Am.shape[:-1] + (4, 3))
    Jr[..., :3, :2] = _null3(Am[..., :3])
    Jr[..., 3, 2] = 1.0
    Xr = Xs @ Jr                                                   # (..., 3J, 3)
    Zj = np.zeros(Am.shape[:-1] + (3, 4))
    Zj[..., :3] = -Am[..., 3, None, None] * np.eye(3)              # D I_3 with D = -A_4
    Zj[..., 3] = Am[..., :3]
    ZJ = Zj @ Jr                                                   # (..., 3, 3), same for all j
    S_yy = np.swapaxes(Jr, -1, -2)[..., None, :, :] @ cov_A @ Jr[..., None, :, :]   # (...,J,3,3)
    S_zz = ZJ[..., None, :, :] @ S_yy @ np.swapaxes(ZJ, -1, -2)[..., None, :, :]
    Xr_pinv = np.linalg.pinv(Xr)                                   # (..., 3, 3J)
    Pj = np.swapaxes(Xr_pinv.reshape(Xr_pinv.shape[:-1] + (J, 3)), -3, -2)   # (..., J, 3, 3)
    cov_r = np.sum(Pj @ S_zz @ np.swapaxes(Pj, -1, -2), axis=-3)
    cov_c = Jr @ cov_r @ np.swapaxes(Jr, -1, -2)
    # back: A = K^{-1} A_c with K^{-1} = [[I, 0], [-o^T, s]]
    Ki = np.zeros(B + (4, 4))
    Ki[..., :3, :3] = np.eye(3)
    Ki[..., 3, :3] = -o
    Ki[..., 3, 3] = s
    return (Ki @ Am[..., None])[..., 0], Ki @ cov_c @ np.swapaxes(Ki, -1, -2)
