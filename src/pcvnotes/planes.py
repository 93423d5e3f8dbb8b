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
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    ShapeError,
)
from .ghm import gauss_helmert
from .lie import procrustes_rotation, skew, so3_exp
from .validation import check_covariance, check_finite, check_matrices, check_vectors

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
]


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
        ``[sigma_q^2, sigma_phi^2, sigma_psi^2]`` (6.9).
    eigenvalues : ndarray (..., 3) or None
        Eigenvalues ``lambda_1 >= lambda_2 >= lambda_3`` of the weighted moment matrix (6.18),
        when the plane was fitted to points.
    count : ndarray (...) or None
        Number I of points.
    """

    X0: np.ndarray
    Q: np.ndarray
    var: np.ndarray
    eigenvalues: object = None
    count: object = None

    @property
    def normal(self):
        """``N = Q e3`` (6.4)."""
        return self.Q[..., :, 2]

    @property
    def distance(self):
        """``D = N^T X0``, distance of the plane from the origin (6.5)."""
        return np.einsum("...i,...i->...", self.normal, self.X0)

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


def plane_moments(X, weights=None):
    """Non-central weighted moments of a point set and the number of points, (6.27)-(6.38).

    Parameters
    ----------
    X : ndarray (..., I, 3)
        Points.
    weights : ndarray (..., I) or float, optional
        ``w_i = 1 / sigma_i^2`` of isotropic points (6.19); default 1.

    Returns
    -------
    ndarray (..., 11)
        ``[m000, m100, m010, m001, m200, m110, m101, m020, m011, m002, I]``, book
        {eq}`plane-eq-moments`. Moments are additive over disjoint point sets (6.100).
    """
    X = check_vectors(X, 3, "X")
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., I, 3), got {X.shape}")
    w = np.ones(X.shape[:-1]) if weights is None else np.broadcast_to(
        check_finite(weights, "weights"), X.shape[:-1])
    if np.any(w < 0):
        raise ValueError("weights must be non-negative")
    e = _MOMENT_EXPONENTS
    mono = np.prod(X[..., None, :] ** e, axis=-1)                     # (..., I, 10)
    m = np.einsum("...i,...ik->...k", w, mono)
    count = np.full(X.shape[:-2] + (1,), float(X.shape[-2]))
    return np.concatenate([m, count], axis=-1)


def _moment_matrix(m):
    """Central, *unnormalized* moment matrix ``sum w (X - X0)(X - X0)^T`` (6.18) from moments."""
    m000 = m[..., 0]
    X0 = m[..., 1:4] / m000[..., None]
    second = np.stack([
        np.stack([m[..., 4], m[..., 5], m[..., 6]], -1),
        np.stack([m[..., 5], m[..., 7], m[..., 8]], -1),
        np.stack([m[..., 6], m[..., 8], m[..., 9]], -1)], -2)
    M = second - m000[..., None, None] * X0[..., :, None] * X0[..., None, :]
    return X0, M


def centroid_from_moments(m, estimate_variance=False):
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

    Returns
    -------
    CentroidPlane

    Raises
    ------
    InsufficientDataError
        Fewer than 3 points, or fewer than 4 with ``estimate_variance`` (redundancy I - 3).
    DegenerateGeometryError
        Collinear points (``lambda_2 = 0``): the normal is not defined.
    """
    m = check_vectors(m, 11, "m")
    count = m[..., 10]
    if np.any(count < 3) or np.any(m[..., 0] <= 0):
        raise InsufficientDataError("a plane needs at least 3 points with positive weight")
    if estimate_variance and np.any(count < 4):
        raise InsufficientDataError("estimating the variance needs redundancy I - 3 > 0")
    X0, M = _moment_matrix(m)
    lam, V = np.linalg.eigh(M)
    lam = lam[..., ::-1]
    V = V[..., ::-1]
    scale = np.maximum(lam[..., :1], np.finfo(float).tiny)
    if np.any(lam[..., 1] <= 1e-12 * scale[..., 0]):
        raise DegenerateGeometryError("the points are collinear (second eigenvalue of the moment "
                                      "matrix is zero): the plane normal is undetermined")
    lam = np.maximum(lam, 0.0)
    # right-handed frame
    det = np.linalg.det(V)
    V = V.copy()
    V[..., :, 0] *= np.sign(det)[..., None]
    var = np.stack([1.0 / m[..., 0], 1.0 / lam[..., 0], 1.0 / lam[..., 1]], -1)
    if estimate_variance:
        var = var * (lam[..., 2] / (count - 3))[..., None]
    return CentroidPlane(X0=X0, Q=V, var=var, eigenvalues=lam, count=count)


def fit_plane_isotropic(X, sigma=None, estimate_variance=False):
    """Best fitting plane through points with isotropic uncertainty (note 6, Sect. 6.3.1).

    ``X`` (..., I, 3); ``sigma`` scalar or (..., I) standard deviations (default 1), weights
    ``1/sigma^2`` (6.19). Returns :class:`CentroidPlane` (see :func:`centroid_from_moments`).
    """
    w = None
    if sigma is not None:
        s = check_finite(sigma, "sigma")
        if np.any(s <= 0):
            raise ValueError("sigma must be positive")
        w = 1.0 / s**2
    return centroid_from_moments(plane_moments(X, w), estimate_variance)


def centroid_jacobian(Q):
    """``J_r(Q) = [[q3, 0, 0], [0, q1, q2]]`` (6x3), (6.11), book {eq}`plane-eq-jr`.

    Maps the reduced parameters ``dA° = [dq, dN_1', dN_2']`` to ``[dX0; dN]`` (6.10); its
    transpose is the inverse relation (6.14) (``J_r^T J_r = I_3``).
    """
    Q = check_matrices(Q, (3, 3), "Q")
    J = np.zeros(Q.shape[:-2] + (6, 3))
    J[..., :3, 0] = Q[..., :, 2]
    J[..., 3:, 1] = Q[..., :, 0]
    J[..., 3:, 2] = Q[..., :, 1]
    return J


def centroid_covariance(Q, var):
    """Covariance of ``[X0; N]`` (6x6, rank 3): ``J_r Diag(var) J_r^T`` (6.10)-(6.13).

    Blocks: ``Sigma_X0X0 = sigma_q^2 N N^T`` (6.12), ``Sigma_NN = sigma_phi^2 q1 q1^T +
    sigma_psi^2 q2 q2^T`` (6.13), ``Sigma_X0N = 0``.
    """
    J = centroid_jacobian(Q)
    var = check_vectors(var, 3, "var")
    return np.einsum("...ik,...k,...jk->...ij", J, var, J)


def reduced_deviation(plane, X0, N):
    """Reduced coordinates ``J_r^T(Q) [X0 - X0_ref; N - N_ref]`` (6.14) of a plane ``(X0, N)``
    relative to the reference ``plane`` (a :class:`CentroidPlane`).

    ``N`` is first given the sign of the reference normal (a plane has two normals). Returns
    (..., 3): ``[q3^T (X0 - X0_ref), q1^T N, q2^T N]``; their covariance is ``Diag(var)`` (6.15).
    """
    X0 = check_vectors(X0, 3, "X0")
    N = check_vectors(N, 3, "N")
    Q = plane.Q
    s = np.sign(np.einsum("...i,...i->...", N, Q[..., :, 2]))
    s = np.where(s == 0, 1.0, s)
    N = N * s[..., None]
    d = X0 - plane.X0
    return np.stack([np.einsum("...i,...i->...", Q[..., :, 2], d),
                     np.einsum("...i,...i->...", Q[..., :, 0], N),
                     np.einsum("...i,...i->...", Q[..., :, 1], N)], -1)


def homogeneous_from_centroid(X0, N):
    """``A = [N; -N^T X0]`` (6.5), (6.17)."""
    X0 = check_vectors(X0, 3, "X0")
    N = check_vectors(N, 3, "N")
    D = np.einsum("...i,...i->...", N, X0)
    return np.concatenate([N, -D[..., None]], -1)


def homogeneous_covariance(X0, Q, var):
    """Covariance of ``A = [N; -D]`` from the centroid form (6.70)-(6.72).

    ``dA = [dN; -X0^T dN - N^T dX0]``, hence ``Sigma_NN`` as (6.13), ``Sigma_ND = Sigma_NN X0``
    and ``sigma_D^2 = X0^T Sigma_NN X0 + sigma_q^2`` (book {eq}`plane-eq-cov-homogeneous`).
    """
    X0 = check_vectors(X0, 3, "X0")
    Q = check_matrices(Q, (3, 3), "Q")
    N = Q[..., :, 2]
    J = np.zeros(np.broadcast_shapes(X0.shape[:-1], Q.shape[:-2]) + (4, 6))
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
    """
    A = check_vectors(A, 4, "A")
    cov = check_covariance(cov_A, 4, "cov_A", semidefinite=True)
    n = np.linalg.norm(A[..., :3], axis=-1)
    if np.any(n < 1e-12):
        raise DegenerateGeometryError("the plane is at infinity (normal of length zero)")
    An = A / n[..., None]
    N = An[..., :3]
    # Jacobian of the Euclidean normalization A / |A_h|
    J = np.eye(4) / n[..., None, None] - An[..., :, None] * N[..., None, :] @ np.concatenate(
        [np.eye(3), np.zeros((3, 1))], -1) / n[..., None, None]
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
    q1 = q1 - np.einsum("...i,...i->...", q1, N)[..., None] * N
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = np.cross(N, q1)
    Q = np.stack([q1, q2, N], -1)
    pinv = (q1[..., :, None] * q1[..., None, :] / lam[..., 1, None, None]
            + q2[..., :, None] * q2[..., None, :] / lam[..., 2, None, None])
    M = np.einsum("...ij,...j->...i", pinv, S_ND)
    X0 = D[..., None] * N + M
    var_q = var_D - np.einsum("...i,...i->...", S_ND, M)
    var = np.stack([var_q, lam[..., 1], lam[..., 2]], -1)
    return CentroidPlane(X0=X0, Q=Q, var=var)


def sample_plane_points(plane, n_points, extent, sigma, rng, size=()):
    """Points on a plane with isotropic Gaussian noise, for simulations.

    ``plane``: :class:`CentroidPlane` (only ``X0``, ``Q`` used); ``extent`` = (a, b): points
    uniform in ``[-a, a] x [-b, b]`` along ``q1``, ``q2`` (recentred so their mean is ``X0``
    exactly); ``sigma`` noise standard deviation; ``size`` leading Monte Carlo axes.

    Returns ``(X_true (n, 3), X (*size, n, 3))``.
    """
    a, b = extent
    u = rng.uniform(-1, 1, (n_points, 2)) * np.array([a, b])
    u -= u.mean(0)
    X_true = plane.X0 + u[:, :1] * plane.Q[:, 0] + u[:, 1:] * plane.Q[:, 1]
    size = (size,) if np.isscalar(size) else tuple(size)
    X = X_true + sigma * rng.standard_normal(size + (n_points, 3))
    return X_true, X


# ----------------------------------------------------------------------------------------------
# planes from points with full covariance (note 7)


def plane_null_basis(A):
    """Orthonormal basis ``J_r(A)`` (..., 4, 3) of the tangent space ``null(A^T)`` of a unit
    4-vector (used for the reduced, minimal update of a spherically normalized plane)."""
    A = check_vectors(A, 4, "A")
    a = A / np.linalg.norm(A, axis=-1, keepdims=True)
    # Householder reflection mapping e_k to a (k the largest component for stability)
    k = np.argmax(np.abs(a), axis=-1)
    e = np.eye(4)[k]
    s = np.where(np.take_along_axis(a, k[..., None], -1)[..., 0] >= 0, 1.0, -1.0)
    v = a + s[..., None] * e
    H = np.eye(4) - 2 * v[..., :, None] * v[..., None, :] / np.einsum("...i,...i->...", v, v)[
        ..., None, None]
    # columns of H other than k span a-perp
    idx = np.argsort(np.arange(4) == k[..., None], axis=-1, kind="stable")[..., :3]
    return np.take_along_axis(H, idx[..., None, :], axis=-1)


def conditioning_matrix(X):
    """Conditioning ``M = [[I/s, -mu/s], [0, 1]]`` of points (7.7)-(7.8), book
    {eq}`plane-eq-uncondition`.

    ``mu`` is the mean point, ``s = sqrt(tr(Cov_emp(X)) / 3)`` the RMS spread per coordinate.
    Points transform as ``X^c = M X``, planes contragrediently, ``A = M^T A^c`` (corrected (7.10)).
    """
    X = check_vectors(X, 3, "X")
    mu = X.mean(-2)
    s = np.sqrt(np.mean(np.sum((X - mu[..., None, :]) ** 2, -1), -1) / 3)
    if np.any(s <= 0):
        raise DegenerateGeometryError("all points coincide")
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
    ``w_g`` (..., I) weights ``1 / (A^T Sigma_ii A)`` of the constraints (diagonal of ``W_gg``
    inverse) and ``c_g`` (..., I) contradictions ``-X_i^T A_hat`` at the observed points.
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
    def update(x, dx):
        x = x.reshape(x.shape[:-1] + (K, 4))
        d = dx.reshape(dx.shape[:-1] + (K, 3))
        J = plane_null_basis(x)
        xn = x + np.einsum("...ij,...j->...i", J, d)
        xn /= np.linalg.norm(xn, axis=-1, keepdims=True)
        return xn.reshape(xn.shape[:-2] + (4 * K,))
    return update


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

    Returns
    -------
    PlaneFit

    Raises
    ------
    InsufficientDataError
        A plane with fewer than 3 points, or redundancy I - 3K < 0.
    """
    X = check_vectors(X, 3, "X")
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., I, 3), got {X.shape}")
    B, I = X.shape[:-2], X.shape[-2]
    labels = np.zeros(I, dtype=int) if labels is None else np.asarray(labels, dtype=int)
    if labels.shape != (I,) or labels.min() < 0:
        raise ShapeError("labels must be I non-negative integers")
    K = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=K)
    if np.any(counts < 3):
        raise InsufficientDataError(f"each plane needs at least 3 points, got counts {counts}")
    cov = check_finite(cov, "cov")
    if cov.shape == (I, 3, 3):
        full = np.zeros((3 * I, 3 * I))
        for i in range(3):
            for j in range(3):
                full[i::3, j::3] = np.diag(cov[:, i, j])
        cov = full
    if cov.shape != (3 * I, 3 * I):
        raise ShapeError(f"cov must have shape ({3 * I}, {3 * I}) or ({I}, 3, 3), got {cov.shape}")
    cov = check_covariance(cov, 3 * I, "cov")
    if condition:
        Xall = X.reshape((-1, 3)) if B else X
        M = conditioning_matrix(Xall.reshape(-1, 3))
    else:
        M = np.eye(4)
    s = 1.0 / M[0, 0]
    Xc = (X + M[:3, 3] * s) / s
    cov_c = cov / s**2
    Xh = np.concatenate([Xc, np.ones(Xc.shape[:-1] + (1,))], -1)
    onehot = np.eye(K)[labels]                                    # (I, K)
    if A0 is None:
        A0c = np.empty(B + (K, 4))
        for k in range(K):                                        # loop over planes, not points
            _, _, Vt = np.linalg.svd(Xh[..., labels == k, :])
            A0c[..., k, :] = Vt[..., -1, :]
    else:
        A0 = check_vectors(A0, 4, "A0").reshape(B + (K, 4))
        A0c = np.einsum("ij,...kj->...ki", np.linalg.inv(M.T), A0)   # A^c = M^{-T} A
        A0c /= np.linalg.norm(A0c, axis=-1, keepdims=True)

    def planes_of(x):
        return x.reshape(x.shape[:-1] + (K, 4))[..., labels, :]   # (..., I, 4)

    def g(x, y):
        Ai = planes_of(x)
        return (np.einsum("...ij,...ij->...i", y, Ai[..., :3]) + Ai[..., 3])[..., None]

    def jac_x(x, y):
        Ak = x.reshape(x.shape[:-1] + (K, 4))
        Jk = plane_null_basis(Ak)                                 # (..., K, 4, 3)
        yh = np.concatenate([y, np.ones(y.shape[:-1] + (1,))], -1)
        row = np.einsum("...ia,...iab->...ib", yh, Jk[..., labels, :, :])   # (..., I, 3)
        out = np.einsum("...ib,ik->...ikb", row, onehot).reshape(row.shape[:-1] + (3 * K,))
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
    Jn = (np.eye(4) - A[..., :, None] * A[..., None, :]) / nrm[..., None] @ M.T   # (*B,K,4,4)
    Jbig2 = np.zeros(B + (4 * K, 4 * K))
    for k in range(K):
        Jbig2[..., 4 * k:4 * k + 4, 4 * k:4 * k + 4] = Jn[..., k, :, :]
    cov_A = Jbig2 @ cov_c_A @ np.swapaxes(Jbig2, -1, -2)
    # contradictions at the observed points and their variances, in original coordinates
    Xh0 = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], -1)
    Ai = A[..., labels, :]
    c_g = -np.einsum("...ij,...ij->...i", Xh0, Ai)
    blocks = cov.reshape(I, 3, I, 3)[np.arange(I), :, np.arange(I), :]      # (I, 3, 3)
    var_g = np.einsum("...ia,iab,...ib->...i", Ai[..., :3], blocks, Ai[..., :3])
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
    R = check_matrices(R, (3, 3), "R")
    T = check_vectors(T, 3, "T")
    H = np.zeros(np.broadcast_shapes(R.shape[:-2], T.shape[:-1]) + (4, 4))
    H[..., :3, :3] = np.asarray(lam)[..., None, None] * R
    H[..., :3, 3] = T
    H[..., 3, 3] = 1.0
    return H


def transform_planes(H, A):
    """Planes mapped by the point transformation ``H``: ``A' = N_e(H^{-T} A)``, Euclideanly
    normalized (8.1), (8.3). ``A`` (..., I, 4)."""
    A = check_vectors(A, 4, "A")
    Ap = np.einsum("...ji,...nj->...ni", np.linalg.inv(H), A)
    return Ap / np.linalg.norm(Ap[..., :3], axis=-1, keepdims=True)


def _split_similarity(H):
    """From ``H ~ [[lambda R, T], [0, 1]]`` (any scale) return ``(R, T, lambda)``."""
    H = H / H[..., 3:4, 3:4]
    Aff = H[..., :3, :3]
    U, d, Vt = np.linalg.svd(Aff)
    lam = np.cbrt(np.prod(d, -1))
    R = U @ Vt
    return R, H[..., :3, 3], lam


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

    ``A``, ``Ap`` (..., 4, 4): rows are Euclideanly normalized planes ``A_i``, ``A'_i``.
    Solves ``A = A' H`` for ``H ~ [[R, T/lambda], [0, 1/lambda]]`` (8.5), then enforces a
    rotation by the SVD of the upper left block (8.6)-(8.7). Returns ``(R, T, lambda)``
    (``R`` may be a reflection if the data contain one).

    Raises DegenerateGeometryError if the four planes (nearly) meet in one point (8.4).
    """
    A = check_matrices(A, (4, 4), "A")
    Ap = check_matrices(Ap, (4, 4), "Ap")
    if np.any(np.abs(np.linalg.det(Ap)) < 1e-12):
        raise DegenerateGeometryError("the four planes meet in one point: A' is singular")
    H = np.linalg.solve(Ap, A)
    return _split_similarity(H)


def motion_from_three_planes(A, Ap):
    """Two-step motion from three plane pairs (8.8)-(8.10): rotation ``R = B' B^{-1}``
    (corrected (8.9), printed ``B^{-1} B'``), projected to the nearest orthogonal matrix, and
    ``T = Y' - R Y`` from the intersection points of the three planes.

    ``A``, ``Ap`` (..., 3, 4). Returns ``(R, T)`` with ``X' = R X + T``.
    """
    A = check_matrices(A, (3, 4), "A")
    Ap = check_matrices(Ap, (3, 4), "Ap")
    Bm = np.swapaxes(A[..., :3], -1, -2)
    Bp = np.swapaxes(Ap[..., :3], -1, -2)
    if np.any(np.abs(np.linalg.det(Bm)) < 1e-12) or np.any(np.abs(np.linalg.det(Bp)) < 1e-12):
        raise DegenerateGeometryError("the normals are coplanar: no unique intersection point")
    Rr = Bp @ np.linalg.inv(Bm)
    U, _, Vt = np.linalg.svd(Rr)
    R = U @ Vt
    Y = np.linalg.solve(A[..., :3], -A[..., 3:])[..., 0]
    Yp = np.linalg.solve(Ap[..., :3], -Ap[..., 3:])[..., 0]
    return R, Yp - np.einsum("...ij,...j->...i", R, Y)


def similarity_from_planes_one_step(A, Ap):
    """One-step direct similarity from I >= 4 plane pairs, normals of any sign (8.11)-(8.17).

    Each pair gives ``Pi_bar(A_i) H^T A'_i = 0``, i.e. ``(A'_i^T kron Pi_bar(A_i)) h = 0`` with
    ``h`` the row-major ``vec`` of ``H`` (corrected (8.12): ``A'_i``, not ``A_i``; book
    {eq}`plane-eq-one-step`). The three
    entries ``H[3, :3]`` are zero, leaving 13 unknowns (12 up to scale; printed: 12 columns).
    ``h`` is the right singular vector of the smallest singular value; its sign is fixed by
    ``H[3, 3] > 0`` (otherwise (8.17) returns a reflection), and the affine block is projected
    to a scaled rotation (8.16)-(8.17). Returns ``(R, T, lambda)``.
    """
    A = check_vectors(A, 4, "A")
    Ap = check_vectors(Ap, 4, "Ap")
    A, Ap = np.broadcast_arrays(A, Ap)
    if A.shape[-2] < 4:
        raise InsufficientDataError("need the same number I >= 4 of planes in A and Ap")
    coef = np.einsum("...ni,...nrc->...nric", Ap, plane_pi_bar(A))     # (..., I, 6, 4, 4)
    coef = coef.reshape(coef.shape[:-4] + (coef.shape[-4] * 6, 16))
    keep = np.array([c for c in range(16) if c not in (12, 13, 14)])
    Bm = coef[..., keep]
    _, sv, Vt = np.linalg.svd(Bm)
    if np.any(sv[..., -2] < 1e-10 * sv[..., 0]):
        raise DegenerateGeometryError("the plane configuration does not determine the similarity")
    h = np.zeros(Bm.shape[:-2] + (16,))
    h[..., keep] = Vt[..., -1, :]
    H = h.reshape(h.shape[:-1] + (4, 4))
    return _split_similarity(H)


def rotation_from_normals(N, Np, weights=None, proper=True):
    """Rotation from corresponding normals with consistent signs, ``N'_i ~ R N_i`` (8.20)-(8.24).

    Maximizes ``tr(R H)`` with ``H = sum_i p_i N_i N'_i^T = U D V^T``, ``R = V U^T`` (8.24);
    with ``proper`` the last singular vector is flipped if needed so that ``det R = +1``.
    ``N``, ``Np`` (..., I, 3); ``weights`` (..., I) the ``p_i`` of (8.22).
    """
    N = check_vectors(N, 3, "N")
    Np = check_vectors(Np, 3, "Np")
    p = np.ones(N.shape[:-1]) if weights is None else np.broadcast_to(weights, N.shape[:-1])
    Hm = np.einsum("...n,...ni,...nj->...ij", p, N, Np)
    return procrustes_rotation(Hm, proper)


def rotation_from_normals_sign_free(N, Np, weights=None):
    """Rotation from normals of unknown sign (8.25)-(8.27).

    ``S(N'_i) R N_i = (N_i^T kron S(N'_i)) vec(R) = 0`` (column-major vec) for all i; ``vec(R)``
    is the right singular vector of the smallest singular value, ``R_hat = U V^T sign(det(U V^T))``
    for ``R~ = U D V^T``. Always proper (``det R = +1``): reflections cannot be recovered.
    """
    N = check_vectors(N, 3, "N")
    Np = check_vectors(Np, 3, "Np")
    if N.shape[-2] < 3:
        raise InsufficientDataError("need at least 3 normals (non-parallel)")
    p = np.ones(N.shape[:-1]) if weights is None else np.broadcast_to(weights, N.shape[:-1])
    blk = np.einsum("...nj,...nik->...nijk", N, skew(Np))           # (..., I, row, j, k)
    blk = blk * np.sqrt(p)[..., None, None, None]
    Bm = blk.reshape(blk.shape[:-4] + (blk.shape[-4] * 3, 9))
    _, sv, Vt = np.linalg.svd(Bm)
    if np.any(sv[..., -2] < 1e-10 * sv[..., 0]):
        raise DegenerateGeometryError("the normals do not determine the rotation linearly "
                                      "(parallel or coplanar normals)")
    r = Vt[..., -1, :]
    Rt = np.swapaxes(r.reshape(r.shape[:-1] + (3, 3)), -1, -2)      # column-major vec
    U, _, Vt2 = np.linalg.svd(Rt)
    R = U @ Vt2
    return R * np.sign(np.linalg.det(R))[..., None, None]


def orient_plane_pairs(A, Ap, R):
    """Flip the sign of ``A'_i`` where ``N'_i^T R N_i < 0``, making the normals consistent."""
    s = np.sign(np.einsum("...ni,...ij,...nj->...n", Ap[..., :3], R, A[..., :3]))
    s = np.where(s == 0, 1.0, s)
    return Ap * s[..., None]


def translation_scale_from_planes(A, Ap, R, weights=None):
    """Translation and scale given the rotation, consistent normals (Sect. 8.3.2.3, corrected).

    With ``X' = lambda R X + T`` a plane ``N^T X = S`` maps to ``N' = R N``,
    ``S' = lambda S + N'^T T`` (book {eq}`plane-eq-translation-scale`); the weighted least
    squares solution of ``S'_i = [N'_i^T, S_i] [T; lambda]`` is returned as ``(T, lambda)``.
    ``N'_i`` is taken as ``R N_i`` (the rotated normal of the first cloud), so only the distances
    carry the noise of this step.
    """
    A = check_vectors(A, 4, "A")
    Ap = check_vectors(Ap, 4, "Ap")
    if A.shape[-2] < 4:
        raise InsufficientDataError("translation and scale need at least 4 planes")
    Nr = np.einsum("...ij,...nj->...ni", R, A[..., :3])
    Bm = np.concatenate([Nr, np.broadcast_to(-A[..., 3:], Nr.shape[:-1] + (1,))], -1)
    b = -Ap[..., 3]
    w = np.ones(b.shape) if weights is None else np.broadcast_to(weights, b.shape)
    Nm = np.einsum("...n,...ni,...nj->...ij", w, Bm, Bm)
    if np.any(np.linalg.cond(Nm) > 1e12):
        raise DegenerateGeometryError("normals coplanar or planes through one point: translation "
                                      "and scale are not determined")
    x = np.linalg.solve(Nm, np.einsum("...n,...ni,...n->...i", w, Bm, b)[..., None])[..., 0]
    return x[..., :3], x[..., 3]


def similarity_from_planes_two_step(A, Ap, weights_rot=None, weights_dist=None,
                                    consistent=False):
    """Two-step direct similarity from I >= 4 plane pairs (Sect. 8.3.2).

    Rotation from the normals: with ``consistent`` by (8.20)-(8.24), otherwise sign-free by
    (8.25)-(8.27); then the pairs are oriented consistently (:func:`orient_plane_pairs`) and
    ``T``, ``lambda`` follow from the distances (:func:`translation_scale_from_planes`).
    Returns ``(R, T, lambda)`` with ``X' = lambda R X + T``.
    """
    A = check_vectors(A, 4, "A")
    Ap = check_vectors(Ap, 4, "Ap")
    A, Ap = np.broadcast_arrays(A, Ap)
    if consistent:
        R = rotation_from_normals(A[..., :3], Ap[..., :3], weights_rot)
    else:
        R = rotation_from_normals_sign_free(A[..., :3], Ap[..., :3], weights_rot)
    Ap = orient_plane_pairs(A, Ap, R)
    T, lam = translation_scale_from_planes(A, Ap, R, weights_dist)
    return R, T, lam


# ----------------------------------------------------------------------------------------------
# optimal mean of planes given in centroid form (note 6, Sect. 6.4.3)


def _null3(N):
    """Orthonormal basis (..., 3, 2) of the plane orthogonal to the unit 3-vectors ``N``."""
    N = N / np.linalg.norm(N, axis=-1, keepdims=True)
    k = np.argmin(np.abs(N), axis=-1)
    e = np.eye(3)[k]
    u = np.cross(N, e)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(N, u)
    return np.stack([u, v], -1)


def mean_plane(X0, Q, var, x0=None, tol=1e-10, maxiter=30):
    """Statistically optimal mean of I planes given in centroid form (note 6, Sect. 6.4.3).

    Each plane ``i`` ``{X0_i, Q_i; var_i}`` contributes the three conditions (6.122)-(6.127),
    written as reduced deviations of the mean plane ``(N, D)`` from plane ``i``::

        f_i = [N^T X0_i - D,  q_i1^T N,  q_i2^T N]  ~  N(0, Diag(var_i))

    (to first order ``q_i1^T N = -(N_i - N)^T q_i1``, ``N^T X0_i - D`` the distance of the
    i-th centroid from the mean plane). The estimate minimizes ``sum_i f_i^T Diag(var_i)^{-1}
    f_i`` with :func:`pcvnotes.ghm.gauss_helmert` (observations ``l_i = 0``, constraints
    ``f_i(x) - y_i = 0``), parameters ``x = [N; D]`` with ``|N| = 1`` updated minimally.
    The normal matrix is (6.134)-(6.138) (book {eq}`plane-eq-mean-normal`).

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
        estimation result (``cov_x`` for the corrections ``[dN_u, dN_v, dD]``, redundancy
        ``3I - 3``).
    """
    X0 = check_vectors(X0, 3, "X0")
    Q = check_matrices(Q, (3, 3), "Q")
    var = check_vectors(var, 3, "var")
    if np.any(var <= 0):
        raise CovarianceError("the variances of the planes must be positive")
    I = X0.shape[-2]
    if I < 2:
        raise InsufficientDataError("averaging needs at least two planes")
    Ni = Q[..., :, 2]
    if x0 is None:
        s = np.sign(np.einsum("...ij,...j->...i", Ni, Ni[..., 0, :]))
        w = 1.0 / var[..., 1]
        N0 = np.einsum("...i,...i,...ij->...j", w, s, Ni)
        N0 /= np.linalg.norm(N0, axis=-1, keepdims=True)
        wq = 1.0 / var[..., 0]
        Xc = np.einsum("...i,...ij->...j", wq, X0) / wq.sum(-1)[..., None]
        x0 = np.concatenate([N0, np.einsum("...i,...i->...", N0, Xc)[..., None]], -1)
    x0 = check_vectors(x0, 4, "x0")
    B = np.broadcast_shapes(X0.shape[:-2], x0.shape[:-1])
    l = np.zeros(B + (I, 3))
    cov = var[..., :, None] * np.eye(3)
    cov = np.broadcast_to(cov, B + (I, 3, 3))

    def f(x):
        N, D = x[..., None, :3], x[..., None, 3]
        return np.stack([np.einsum("...j,...ij->...i", N[..., 0, :], X0) - D,
                         np.einsum("...j,...ji->...i", N[..., 0, :], Q[..., :, :, 0].swapaxes(
                             -1, -2)),
                         np.einsum("...j,...ji->...i", N[..., 0, :], Q[..., :, :, 1].swapaxes(
                             -1, -2))], -1)

    def g(x, y):
        return f(x) - y

    def jac_x(x, y):
        Jn = _null3(x[..., :3])                                       # (..., 3, 2)
        a = np.einsum("...ij,...jk->...ik", X0, Jn)                   # (..., I, 2)
        b = np.einsum("...ji,...jk->...ik", Q[..., :, :, 0].swapaxes(-1, -2), Jn)
        c = np.einsum("...ji,...jk->...ik", Q[..., :, :, 1].swapaxes(-1, -2), Jn)
        out = np.zeros(B + (I, 3, 3))
        out[..., 0, :2] = a
        out[..., 0, 2] = -1.0
        out[..., 1, :2] = b
        out[..., 2, :2] = c
        return out

    def jac_y(x, y):
        return np.broadcast_to(-np.eye(3), B + (I, 3, 3))

    def update(x, dx):
        Jn = _null3(x[..., :3])
        N = x[..., :3] + np.einsum("...ij,...j->...i", Jn, dx[..., :2])
        N /= np.linalg.norm(N, axis=-1, keepdims=True)
        return np.concatenate([N, x[..., 3:] + dx[..., 2:]], -1)

    res = gauss_helmert(g, l, cov, np.broadcast_to(x0, B + (4,)).copy(), jac_x=jac_x,
                        jac_y=jac_y, update_x=update, tol=tol, maxiter=maxiter)
    x = res.x
    Jn = _null3(x[..., :3])
    J = np.zeros(B + (4, 3))
    J[..., :3, :2] = Jn
    J[..., 3, 2] = -1.0
    cov_A = J @ res.cov_x @ np.swapaxes(J, -1, -2)
    A = np.concatenate([x[..., :3], -x[..., 3:]], -1)
    return centroid_from_homogeneous(A, cov_A), res


# ----------------------------------------------------------------------------------------------
# optimal motion from plane pairs in centroid form (note 6, Sect. 6.5.3)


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
    return _apply_reduced(check_vectors(X0, 3, "X0"), check_matrices(Q, (3, 3), "Q"),
                          check_vectors(e, 3, "e"))


def motion_from_planes(X0, Q, var, X0p, Qp, varp, R0=None, T0=None, tol=1e-7, maxiter=30):
    """Optimal motion ``X' = R X + T`` from corresponding planes in centroid form (note 6,
    Sect. 6.5.3, Gauss-Helmert model).

    Per pair the three constraints (6.154)-(6.155), (6.162) (written for this direction)::

        g_i = [N'_i^T (R X0_i + T - X0'_i),  q'_i1^T R N_i,  q'_i2^T R N_i] = 0,

    the observations are both planes with their reduced covariances ``Diag(var_i)``,
    ``Diag(var'_i)`` (6.170); parameters ``dx = [dtheta, dT]`` with ``R := R(dtheta) R`` (6.172).
    Solved by :func:`pcvnotes.ghm.gauss_helmert` (numerical Jacobians through the manifold
    updates; their rounding limits the attainable ``tol`` to about 1e-8). The constraints do not
    depend on the signs of the normals.

    Parameters
    ----------
    X0, Q, var : ndarray (..., I, 3), (..., I, 3, 3), (..., I, 3)
        Planes of the first cloud; ``X0p, Qp, varp`` of the second, in the same order.
    R0, T0 : ndarray (..., 3, 3), (..., 3), optional
        Approximate motion; default: weighted two-step direct solution with the scale ignored.

    Returns
    -------
    (R, T, GHMResult)
        ``result.cov_x`` (..., 6, 6) is the covariance of ``[dtheta, dT]`` (left perturbation),
        redundancy ``3 I - 6``.
    """
    X0 = check_vectors(X0, 3, "X0")
    X0p = check_vectors(X0p, 3, "X0p")
    Q = check_matrices(Q, (3, 3), "Q")
    Qp = check_matrices(Qp, (3, 3), "Qp")
    var = check_vectors(var, 3, "var")
    varp = check_vectors(varp, 3, "varp")
    if np.any(var <= 0) or np.any(varp <= 0):
        raise CovarianceError("the variances of the planes must be positive")
    I = X0.shape[-2]
    if I < 3:
        raise InsufficientDataError("a motion from planes needs at least three plane pairs")
    B = np.broadcast_shapes(X0.shape[:-2], Q.shape[:-3], X0p.shape[:-2], Qp.shape[:-3])
    if R0 is None or T0 is None:
        A = homogeneous_from_centroid(X0, Q[..., :, 2])
        Ap = homogeneous_from_centroid(X0p, Qp[..., :, 2])
        if I >= 4:
            R_, T_, _ = similarity_from_planes_two_step(
                A, Ap, weights_rot=1 / (var[..., 1] + var[..., 2] + varp[..., 1] + varp[..., 2]))
            Ap_o = orient_plane_pairs(A, Ap, R_)
            Nr = np.einsum("...ij,...nj->...ni", R_, A[..., :3])
            T_ = np.linalg.lstsq(Nr, (-Ap_o[..., 3] + A[..., 3])[..., None], rcond=None)[0][
                ..., 0] if not B else np.linalg.solve(
                np.einsum("...ni,...nj->...ij", Nr, Nr),
                np.einsum("...ni,...n->...i", Nr, -Ap_o[..., 3] + A[..., 3])[..., None])[..., 0]
        else:
            R_ = rotation_from_normals_sign_free(Q[..., :, 2], Qp[..., :, 2])
            T_ = np.zeros(B + (3,))
        R0 = R_ if R0 is None else R0
        T0 = T_ if T0 is None else T0
    R0 = np.broadcast_to(check_matrices(R0, (3, 3), "R0"), B + (3, 3))
    T0 = np.broadcast_to(check_vectors(T0, 3, "T0"), B + (3,))
    x0 = np.concatenate([R0.reshape(B + (9,)), T0], -1)

    def pack(X0_, Q_, X0p_, Qp_):
        return np.concatenate([X0_, Q_.reshape(Q_.shape[:-2] + (9,)), X0p_,
                               Qp_.reshape(Qp_.shape[:-2] + (9,))], -1)

    def unpack(y):
        return (y[..., 0:3], y[..., 3:12].reshape(y.shape[:-1] + (3, 3)), y[..., 12:15],
                y[..., 15:24].reshape(y.shape[:-1] + (3, 3)))

    l = np.broadcast_to(pack(np.broadcast_to(X0, B + (I, 3)), np.broadcast_to(Q, B + (I, 3, 3)),
                             np.broadcast_to(X0p, B + (I, 3)),
                             np.broadcast_to(Qp, B + (I, 3, 3))), B + (I, 24)).copy()
    cov = np.zeros(np.broadcast_shapes(var.shape[:-1], varp.shape[:-1]) + (6, 6))
    idx = np.arange(3)
    cov[..., idx, idx] = var
    cov[..., idx + 3, idx + 3] = varp

    def g(x, y):
        R = x[..., :9].reshape(x.shape[:-1] + (3, 3))[..., None, :, :]
        T = x[..., None, 9:12]
        a, Qa, b, Qb = unpack(y)
        RN = np.einsum("...ij,...j->...i", R, Qa[..., :, 2])
        RX = np.einsum("...ij,...j->...i", R, a)
        return np.stack([np.einsum("...i,...i->...", Qb[..., :, 2], RX + T - b),
                         np.einsum("...i,...i->...", Qb[..., :, 0], RN),
                         np.einsum("...i,...i->...", Qb[..., :, 1], RN)], -1)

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
            Ny = Qy[..., :, 2] * np.sign(np.einsum("...i,...i->...", Qy[..., :, 2],
                                                   Ql[..., :, 2]))[..., None]
            out.append(np.stack([np.einsum("...i,...i->...", Ql[..., :, 2], ya - la),
                                 np.einsum("...i,...i->...", Ql[..., :, 0], Ny),
                                 np.einsum("...i,...i->...", Ql[..., :, 1], Ny)], -1))
        return np.concatenate(out, -1)

    res = gauss_helmert(g, l, cov, x0, update_x=update_x, update_y=update_y, residual=residual,
                        tol=tol, maxiter=maxiter, dof_x=6)
    R = res.x[..., :9].reshape(B + (3, 3))
    return R, res.x[..., 9:], res


def mean_plane_algebraic(A, cov_A):
    """Algebraic (suboptimal) mean of uncertain planes and its covariance (note 6, Sect. 6.4.2).

    Each plane ``A_j = [N_j; -D_j]`` (Euclideanly normalized here) gives the three constraints
    ``X_j A = 0`` with ``X_j = [-D_j I_3 | -N_j]`` (the last three rows of
    ``Pi_bar(A_j) A = 0``, (6.108)-(6.110); they need ``D_j != 0``). The mean is the right
    singular vector of the stacked ``3J x 4`` matrix (6.111)-(6.112), Euclideanly normalized.
    Its first-order covariance is the sandwich (6.113)-(6.119)::

        Sigma_ArAr = X_r^+ Z Sigma_yy Z^T X_r^+T,  X_r = X J_r(A),  Z = Diag(Z_j J_r(A)),
        Z_j = [D I_3 | N],  Sigma_yy = Diag(J_r^T Sigma_AjAj J_r),  Sigma_AA = J_r Sigma_ArAr J_r^T

    with ``J_r(A) = [[null(N^T), 0], [0, 1]]`` (6.107).

    Parameters
    ----------
    A : ndarray (..., J, 4); cov_A : ndarray (..., J, 4, 4)

    Returns
    -------
    (A_mean (..., 4), cov (..., 4, 4))
    """
    A = check_vectors(A, 4, "A")
    cov_A = check_matrices(cov_A, (4, 4), "cov_A")
    n = np.linalg.norm(A[..., :3], axis=-1, keepdims=True)
    A = A / n
    cov_A = cov_A / (n[..., None] ** 2)
    J = A.shape[-2]
    if J < 2:
        raise InsufficientDataError("averaging needs at least two planes")
    D = -A[..., 3]
    if np.any(np.abs(D) < 1e-9):
        raise DegenerateGeometryError("a plane passes through the origin (D = 0): the three "
                                      "constraints (6.109) vanish; shift the coordinate system")
    Xj = np.zeros(A.shape[:-1] + (3, 4))
    Xj[..., :3] = -D[..., None, None] * np.eye(3)
    Xj[..., 3] = -A[..., :3]
    Xs = Xj.reshape(A.shape[:-2] + (3 * J, 4))
    Am = np.linalg.svd(Xs)[2][..., -1, :]
    Am = Am / np.linalg.norm(Am[..., :3], axis=-1, keepdims=True)
    Am = Am * np.sign(np.einsum("...i,...i->...", Am[..., :3], A[..., 0, :3]))[..., None]
    Jr = np.zeros(Am.shape[:-1] + (4, 3))
    Jr[..., :3, :2] = _null3(Am[..., :3])
    Jr[..., 3, 2] = 1.0
    Xr = Xs @ Jr                                                   # (..., 3J, 3)
    Zj = np.zeros(Am.shape[:-1] + (3, 4))
    Zj[..., :3] = -Am[..., 3, None, None] * np.eye(3)              # D I_3 with D = -A_4
    Zj[..., 3] = Am[..., :3]
    ZJ = Zj @ Jr                                                   # (..., 3, 3), same for all j
    S_yy = np.swapaxes(Jr, -1, -2)[..., None, :, :] @ cov_A @ Jr[..., None, :, :]   # (*B,J,3,3)
    S_zz = ZJ[..., None, :, :] @ S_yy @ np.swapaxes(ZJ, -1, -2)[..., None, :, :]
    Xr_pinv = np.linalg.pinv(Xr)                                   # (..., 3, 3J)
    Pj = Xr_pinv.reshape(Xr_pinv.shape[:-1] + (J, 3))              # (..., 3, J, 3)
    cov_r = np.einsum("...ajb,...jbc,...djc->...ad", Pj, S_zz, Pj)
    return Am, Jr @ cov_r @ np.swapaxes(Jr, -1, -2)
