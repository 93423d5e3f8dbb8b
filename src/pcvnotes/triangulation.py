"""Multi-view triangulation from directions and its precision (Förstner, notes 9 and 10).

A scene point ``X`` is observed from K projection centres ``Z_k`` as unit directions ``d_k``
(for a perspective camera ``d_k = N(H^{-1} x_k)``, note 10, (10.3)). This module provides

* estimators: the weighted "midpoint" solution (10.12)/(10.17) with the reweighting by the
  distances (10.21) (:func:`triangulate_directions`), the maximum-likelihood solution in a
  Gauss-Markov model of the tangent coordinates of the directions (:func:`triangulate_ml`,
  and its reference version through :func:`pcvnotes.ghm.gauss_helmert`,
  :func:`triangulate_ml_ghm`), and an independent homogeneous
  linear (DLT) solution from projection matrices (:func:`triangulate_dlt`);
* the exact first-order covariance ``(sum_k (I - d_k d_k^T) / (s_k sigma_k)^2)^{-1}`` of the
  maximum-likelihood estimate (:func:`triangulation_covariance`), the covariance for nadir
  perspective cameras with image-coordinate noise (note 9, (9.6)-(9.7),
  :func:`nadir_covariance`), and the estimated variance factor (10.20), corrected;
* the rules of thumb of note 9 for the depth precision of cameras along a line, on a square grid
  and on a spherical cap (corrected where the note is wrong, see the book's errata), the
  binocular rule (10.39)-(10.43), and generators of these camera configurations;
* :func:`simulate_directions`, isotropic directional noise for Monte Carlo tests.

Shapes: points ``(..., 3)``, centres ``(..., K, 3)``, directions ``(..., K, 3)``, standard
deviations scalar or ``(..., K)``; leading batch axes broadcast (many points, or many Monte
Carlo samples, in one call). Directional standard deviations are in radians.
"""

import numpy as np

from . import ghm
from .errors import (
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    ShapeError,
)
from .lie import skew
from .validation import check_finite, check_matrices, check_vectors

__all__ = [
    "unit",
    "tangent_basis",
    "directions_to",
    "normal_matrix",
    "triangulation_covariance",
    "triangulate_midpoint",
    "triangulate_directions",
    "triangulate_ml",
    "triangulate_ml_ghm",
    "reweighting_bias",
    "triangulate_dlt",
    "projection_matrices",
    "variance_factor",
    "simulate_directions",
    "nadir_covariance",
    "line_centers",
    "grid_centers",
    "cap_centers",
    "rule_lateral",
    "rule_depth",
    "rule_depth_line",
    "rule_depth_grid",
    "rule_depth_cap",
    "rule_lateral_cap",
    "rule_depth_binocular",
    "rule_inverse_depth_binocular",
]

_DEGENERATE = 1e-12  # smallest/largest eigenvalue of the normal matrix below which we refuse


def _mT(a):
    return np.swapaxes(a, -1, -2)


def unit(v, name="v"):
    """Normalize vectors ``(..., 3)`` to unit length, ``N(v) = v / |v|``.

    Raises
    ------
    DegenerateGeometryError
        If a vector has (numerically) zero length.
    """
    v = check_vectors(v, 3, name)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n <= 1e-300) or np.any(n <= 1e-14 * np.max(n, initial=0.0)):
        raise DegenerateGeometryError(f"{name} contains a zero vector; no direction defined")
    return v / n


def tangent_basis(u):
    """Orthonormal basis ``J (..., 3, 2)`` of the plane perpendicular to unit vectors ``u``.

    ``[u, J]`` is a right-handed orthonormal frame; the helper axis is the coordinate axis with
    the smallest component of ``u``, so the construction is well conditioned for every ``u``.
    """
    u = unit(u, "u")
    helper = np.zeros_like(u)
    idx = np.argmin(np.abs(u), axis=-1)
    np.put_along_axis(helper, idx[..., None], 1.0, axis=-1)
    a = unit(np.cross(u, helper), "u x e")
    b = np.cross(u, a)
    return np.stack([a, b], axis=-1)


def _centers(Z, K_min=2):
    Z = check_vectors(Z, 3, "Z")
    if Z.ndim < 2:
        raise ShapeError(f"centres Z must have shape (..., K, 3), got {Z.shape}")
    if Z.shape[-2] < K_min:
        raise InsufficientDataError(
            f"triangulation needs at least {K_min} rays, got K = {Z.shape[-2]} (redundancy "
            f"2K - 3 = {2 * Z.shape[-2] - 3})")
    return Z


def _sigmas(sigma, K):
    s = check_finite(sigma, "sigma")
    if np.any(s <= 0):
        raise ValueError("standard deviations sigma must be positive")
    if s.ndim and s.shape[-1] not in (1, K):
        raise ShapeError(f"sigma must be a scalar or have shape (..., {K}), got {s.shape}")
    return s if s.ndim else s[..., None]


def directions_to(X, Z):
    """Unit directions ``d_k = N(X - Z_k)`` and distances ``s_k = |X - Z_k|``.

    Parameters
    ----------
    X : ndarray (..., 3)
    Z : ndarray (..., K, 3)

    Returns
    -------
    d : ndarray (..., K, 3)
    s : ndarray (..., K)
    """
    X = check_vectors(X, 3, "X")
    Z = _centers(Z, 1)
    diff = X[..., None, :] - Z
    s = np.linalg.norm(diff, axis=-1)
    if np.any(s <= 0):
        raise DegenerateGeometryError("the point coincides with a projection centre")
    return diff / s[..., None], s


def _check_spd(N, what):
    ev = np.linalg.eigvalsh(N)
    if np.any(ev[..., 0] <= _DEGENERATE * ev[..., -1]):
        raise DegenerateGeometryError(
            f"{what} is singular: the rays are (nearly) parallel, the point is not determined")


def normal_matrix(X, Z, sigma=1.0):
    """Normal matrix of triangulation from isotropic directions (note 10, (10.17)/(10.18), (10.21)).

    ``N = sum_k (I_3 - d_k d_k^T) / (s_k sigma_k)^2`` with ``d_k = N(X - Z_k)`` and ``s_k =
    |X - Z_k|``; book {eq}`tri-eq-normal`. It is the Fisher information of ``X`` when each
    direction has isotropic error of standard deviation ``sigma_k`` [rad] in its tangent plane;
    it also equals (9.33) for ``s_k = Z`` (note 9).

    Parameters
    ----------
    X : ndarray (..., 3)
    Z : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)

    Returns
    -------
    ndarray (..., 3, 3)
    """
    d, s = directions_to(X, Z)
    w = 1.0 / (s * _sigmas(sigma, d.shape[-2])) ** 2
    P = np.eye(3) - d[..., :, None] * d[..., None, :]
    return np.einsum("...k,...kij->...ij", w, P)


def triangulation_covariance(X, Z, sigma=1.0):
    """Theoretical covariance of the triangulated point, ``N^{-1}`` (note 10, (10.19), (10.21)).

    First-order (Cramér-Rao) covariance of the maximum-likelihood estimate from K directions with
    isotropic errors ``sigma_k`` [rad]; book {eq}`tri-eq-cov`. The note prints ``sigma_0 N^{-1}``
    in (10.19); with a variance factor it is ``sigma_0^2 N^{-1}``.

    Raises
    ------
    DegenerateGeometryError
        If all rays are parallel (N singular).
    """
    N = normal_matrix(X, Z, sigma)
    _check_spd(N, "the normal matrix sum_k (I - d d^T)/(s sigma)^2")
    return ghm.solve_spd(N)


def triangulate_midpoint(Z, d, weights=1.0):
    """Weighted least-squares point closest to K rays (note 10, (10.12), (10.13), (10.17)).

    ``X = (sum_k w_k (I - d_k d_k^T))^{-1} sum_k w_k (I - d_k d_k^T) Z_k``, which minimizes the
    weighted sum of squared distances ``sum_k w_k |d_k x (X - Z_k)|^2`` of the point to the rays
    (10.8)/(10.16); book {eq}`tri-eq-midpoint`.

    Parameters
    ----------
    Z : ndarray (..., K, 3)
        Projection centres.
    d : ndarray (..., K, 3)
        Ray directions (normalized here).
    weights : float or ndarray (..., K)
        ``w_k = 1 / sigma_dk^2`` (10.17).

    Returns
    -------
    ndarray (..., 3)

    Raises
    ------
    InsufficientDataError (K < 2), DegenerateGeometryError (parallel rays)
    """
    Z = _centers(Z)
    d = unit(check_matrices(d, (Z.shape[-2], 3), "d"), "d")
    w = check_finite(weights, "weights")
    if np.any(w <= 0):
        raise ValueError("weights must be positive")
    w = w if w.ndim else w[..., None]
    P = np.eye(3) - d[..., :, None] * d[..., None, :]
    N = np.einsum("...k,...kij->...ij", w, P)
    n = np.einsum("...k,...kij,...kj->...i", w, P, Z)
    _check_spd(N, "the normal matrix sum_k w_k (I - d d^T)")
    return np.linalg.solve(N, n[..., None])[..., 0]


def triangulate_directions(Z, d, sigma=1.0, iterations=3):
    """Triangulation with isotropic directional uncertainty by reweighting (note 10, Sect. 10.5).

    Starts with ``s_k = 1`` (the unweighted midpoint solution, or weights ``1/sigma_k^2``) and
    repeats :func:`triangulate_midpoint` with the weights ``1/(s_k sigma_k)^2`` of (10.21), the
    distances ``s_k = |X - Z_k|`` taken from the previous iterate. The fixed point differs from
    the maximum-likelihood estimate only in second order of the noise (book
    {ref}`tri-sec-reweighting`).

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)
        Directional standard deviations [rad].
    iterations : int
        Number of reweighting steps after the initial solution (the note: one or two suffice).

    Returns
    -------
    X : ndarray (..., 3)
    cov : ndarray (..., 3, 3)
        :func:`triangulation_covariance` at the estimate (with the given ``sigma``).
    """
    Z = _centers(Z)
    sig = _sigmas(sigma, Z.shape[-2])
    X = triangulate_midpoint(Z, d, 1.0 / sig**2)
    for _ in range(int(iterations)):
        s = np.linalg.norm(X[..., None, :] - Z, axis=-1)
        if np.any(s <= 0):
            raise DegenerateGeometryError("an iterate coincides with a projection centre")
        X = triangulate_midpoint(Z, d, 1.0 / (s * sig) ** 2)
    return X, triangulation_covariance(X, Z, sigma)


def _ml_setup(Z, d, sigma, x0):
    """Checked inputs of the ML estimators, the start point and the tangent bases J of the rays."""
    Z = _centers(Z)
    K = Z.shape[-2]
    d = unit(check_matrices(d, (K, 3), "d"), "d")
    sig = _sigmas(sigma, K)
    X = triangulate_directions(Z, d, sigma, iterations=2)[0] if x0 is None else \
        check_vectors(x0, 3, "x0")
    return Z, d, sig, X, tangent_basis(d)                          # J (..., K, 3, 2)


def _reduced_residual(X, Z, J):
    """Reduced (tangent-plane) coordinates J_k^T u_k of the predicted directions, (..., K, 2)."""
    u, _ = directions_to(X, Z)
    return np.einsum("...kia,...ki->...ka", J, u)


def _reduced_jacobian(X, Z, J):
    """Their Jacobian w.r.t. the point, J_k^T (I - u_k u_k^T) / s_k, (..., K, 2, 3)."""
    u, s = directions_to(X, Z)
    P = np.eye(3) - u[..., :, None] * u[..., None, :]
    return np.einsum("...kia,...kij->...kaj", J, P) / s[..., None, None]


def triangulate_ml(Z, d, sigma=1.0, x0=None, tol=1e-10, maxiter=20):
    """Maximum-likelihood triangulation from directions (Gauss-Newton on the normal equations).

    The model is that of :func:`triangulate_ml_ghm`: the reduced observations
    ``J_k^T d_k = 0`` of each direction are ``J_k^T N(X - Z_k)`` plus isotropic noise of
    standard deviation ``sigma_k``. Each Gauss-Newton step solves the 3x3 normal equations
    ``N dX = -sum_k A_k^T r_k / sigma_k^2`` with ``A_k = J_k^T (I - u_k u_k^T) / s_k`` (book
    {eq}`tri-eq-jacobian`) and ``r_k = J_k^T u_k``, assembled with einsum for all point sets at
    once (:func:`pcvnotes.ghm.solve_spd`). At convergence ``cov_x`` is
    :func:`triangulation_covariance` (book {eq}`tri-eq-cov`) and ``sigma0_sq = Omega / (2K - 3)``
    the variance factor ((10.20), corrected, {eq}`tri-eq-variance-factor`).

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)
    x0 : ndarray (..., 3), optional
        Approximate point; default :func:`triangulate_directions` (two reweighting steps).
    tol : float
        Stop when every correction is below ``tol`` times its standard deviation.
    maxiter : int

    Returns
    -------
    pcvnotes.ghm.GHMResult
        ``x`` (..., 3), ``cov_x`` (..., 3, 3), ``sigma0_sq`` (...), ``redundancy`` 2K - 3,
        fitted reduced directions ``y`` = residuals ``v`` (..., K, 2) (the observations are 0),
        ``omega``, ``iterations``.

    Raises
    ------
    InsufficientDataError, DegenerateGeometryError, ConvergenceError
    """
    Z, d, sig, X, J = _ml_setup(Z, d, sigma, x0)
    w = 1.0 / sig**2
    it, crit = 0, np.inf
    while it < maxiter and not crit < tol:
        it += 1
        r, A = _reduced_residual(X, Z, J), _reduced_jacobian(X, Z, J)
        N = np.einsum("...k,...kai,...kaj->...ij", w, A, A)
        m = -np.einsum("...k,...kai,...ka->...i", w, A, r)
        N_inv = ghm.solve_spd(N, name="normal matrix of the triangulation")
        dX = np.einsum("...ij,...j->...i", N_inv, m)
        if not np.all(np.isfinite(dX)):
            raise ConvergenceError("non-finite corrections in the ML triangulation")
        X = X + dX
        crit = np.max(np.abs(dX) / np.sqrt(np.diagonal(N_inv, axis1=-2, axis2=-1)),
                      initial=0.0)
    if not crit < tol:
        raise ConvergenceError(f"ML triangulation did not converge in {maxiter} iterations "
                               f"(largest correction {crit:.3g} sigma)")
    r = _reduced_residual(X, Z, J)
    omega = np.sum(w * np.sum(r**2, axis=-1), axis=-1)
    R = 2 * Z.shape[-2] - 3
    return ghm.GHMResult(x=X, cov_x=triangulation_covariance(X, Z, sigma), sigma0_sq=omega / R,
                         redundancy=R, y=r, v=r, omega=omega, iterations=it)


def triangulate_ml_ghm(Z, d, sigma=1.0, x0=None, tol=1e-8, maxiter=20):
    """Reference implementation of :func:`triangulate_ml` through ``ghm.gauss_helmert``.

    Each observed direction ``d_k`` gets a fixed tangent basis ``J_k`` (:func:`tangent_basis`);
    its reduced observation ``l_k = J_k^T d_k = 0`` is modelled by the group constraint
    ``g_k(X, y_k) = J_k^T N(X - Z_k) - y_k = 0`` with ``Sigma_{l_k l_k} = sigma_k^2 I_2``, i.e.
    a Gauss-Markov model written as K groups of a Gauss-Helmert model. The Jacobian is
    ``A_k = J_k^T (I - u_k u_k^T) / s_k`` (book {eq}`tri-eq-jacobian`). One batched call of
    :func:`pcvnotes.ghm.gauss_helmert` iterates all point sets at once. The generic estimator
    is 2-3 times slower than :func:`triangulate_ml`, which solves the same model with
    the 3x3 normal equations directly; the book asserts that both agree. ``sigma0_sq`` is the
    estimated variance factor with redundancy ``2K - 3`` ((10.20), corrected, book
    {eq}`tri-eq-variance-factor`); ``cov_x`` is replaced by :func:`triangulation_covariance` at
    the estimate, the normal matrix {eq}`tri-eq-normal`.

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)
    x0 : ndarray (..., 3), optional
        Approximate point; default :func:`triangulate_directions` (two reweighting steps).
    tol : float
        Convergence threshold of ``gauss_helmert`` (corrections relative to their standard
        deviations).
    maxiter : int

    Returns
    -------
    pcvnotes.ghm.GHMResult
        ``x`` (..., 3), ``cov_x`` (..., 3, 3), ``sigma0_sq`` (...), ``redundancy`` 2K - 3,
        fitted reduced directions ``y`` and residuals ``v`` (..., K, 2), ``iterations``.

    Raises
    ------
    InsufficientDataError, DegenerateGeometryError, ConvergenceError
    """
    Z, d, sig, X, J = _ml_setup(Z, d, sigma, x0)
    K = Z.shape[-2]
    batch = np.broadcast_shapes(X.shape[:-1], d.shape[:-2], Z.shape[:-2], sig.shape[:-1])
    X = np.broadcast_to(X, batch + (3,)).copy()

    def g(x, y):
        return _reduced_residual(x, Z, J) - y

    def jac_x(x, y):
        return _reduced_jacobian(x, Z, J)

    def jac_y(x, y):
        return np.broadcast_to(-np.eye(2), y.shape + (2,))

    var = np.broadcast_to(sig**2, sig.shape[:-1] + (K,))
    cov_ll = var[..., None, None] * np.eye(2)                      # (..., K, 2, 2)
    l = np.zeros(batch + (K, 2))
    res = ghm.gauss_helmert(g, l, cov_ll, X, jac_x=jac_x, jac_y=jac_y, grouped=True, tol=tol,
                            maxiter=maxiter)
    res.cov_x = triangulation_covariance(res.x, Z, sigma)
    return res


def reweighting_bias(X, Z, sigma=1.0):
    """Second-order offset of the reweighted solution from the ML solution (book derivation).

    The reweighting of :func:`triangulate_directions` keeps the weights ``1/(s_k sigma_k)^2``
    fixed while solving, so its fixed point drops the derivative of ``1/s_k^2`` from the
    gradient of ``Omega``. To second order in the noise the difference of the two estimates has
    the expectation (book {eq}`tri-eq-rw-bias`)::

        E(X_rw - X_ml) = -N^{-1} sum_k (2 - h_k) u_k / s_k,
        h_k = tr((I - u_k u_k^T) N^{-1}) / (s_k sigma_k)^2,

    with ``N`` the normal matrix {eq}`tri-eq-normal`, ``u_k = N(X - Z_k)`` and ``h_k`` the
    leverage of ray k (``sum_k h_k = 3``; ``2 - h_k`` is the expected squared residual angle in
    units of ``sigma_k^2``). The offset points from the point towards the cameras and grows like
    ``sigma^2 / beta^2`` for a ray bundle of angular spread ``beta``.

    Returns
    -------
    ndarray (..., 3)
    """
    u, s = directions_to(X, Z)
    sig = _sigmas(sigma, u.shape[-2])
    N_inv = triangulation_covariance(X, Z, sigma)
    P = np.eye(3) - u[..., :, None] * u[..., None, :]
    h = np.einsum("...kij,...ji->...k", P, N_inv) / (s * sig) ** 2
    g = np.einsum("...k,...ki->...i", (2 - h) / s, u)
    return -np.einsum("...ij,...j->...i", N_inv, g)


def projection_matrices(R, Z):
    """Projection matrices ``P_k = R_k [I_3 | -Z_k]`` (calibrated cameras, note 9, (9.4)).

    Parameters
    ----------
    R : ndarray (..., K, 3, 3)
        Rotations from the scene to the camera system.
    Z : ndarray (..., K, 3)

    Returns
    -------
    ndarray (..., K, 3, 4)
    """
    R = check_matrices(R, (3, 3), "R")
    Z = check_vectors(Z, 3, "Z")
    return np.concatenate([R, -(R @ Z[..., None])], axis=-1)


def triangulate_dlt(P, x):
    """Homogeneous linear (DLT) triangulation from projection matrices and image points.

    Stacks ``S(x_k) P_k X = 0`` for all K cameras (``x_k`` normalized to unit length) and takes
    the right singular vector of the smallest singular value, as OpenCV's ``triangulatePoints``
    does for two views. Independent of the direction-based estimators, hence a cross-check
    (book {ref}`tri-sec-dlt`). Not statistically optimal.

    Parameters
    ----------
    P : ndarray (..., K, 3, 4)
    x : ndarray (..., K, 3)
        Homogeneous image points (calibrated: directions in the camera system).

    Returns
    -------
    ndarray (..., 3)

    Raises
    ------
    InsufficientDataError (K < 2), DegenerateGeometryError (point at infinity or parallel rays)
    """
    P = check_matrices(P, (3, 4), "P")
    K = P.shape[-3] if P.ndim >= 3 else 1
    if P.ndim < 3 or K < 2:
        raise InsufficientDataError("DLT triangulation needs at least two cameras")
    x = unit(check_matrices(x, (K, 3), "x"), "x")
    A = skew(x) @ P                                                # (..., K, 3, 4)
    A = A.reshape(A.shape[:-3] + (3 * K, 4))
    scale = np.linalg.norm(A, axis=(-2, -1), keepdims=True)
    _, sv, Vh = np.linalg.svd(A / scale)
    if np.any(sv[..., -2] <= 1e-10 * sv[..., 0]):
        raise DegenerateGeometryError("DLT system has a multiple null space (parallel rays)")
    h = Vh[..., -1, :]
    if np.any(np.abs(h[..., 3]) <= 1e-12 * np.linalg.norm(h, axis=-1)):
        raise DegenerateGeometryError("DLT solution is a point at infinity")
    return h[..., :3] / h[..., 3:]


def variance_factor(X, Z, d, sigma=1.0, printed=False):
    """Estimated variance factor of a triangulation (note 10, (10.14)/(10.20), corrected).

    ``sigma0_sq = Omega / (2K - 3)`` with ``Omega = sum_k |d_k x (X - Z_k)|^2 / (s_k sigma_k)^2``,
    the squared sines of the angles between the observed rays and the directions to the estimate,
    weighted (book {eq}`tri-eq-variance-factor`).

    ``printed=True`` evaluates the note's (10.20) as printed: ``Omega = sum_k (d_k^T (X - Z_k) /
    |X - Z_k|)^2`` (cosines, no weights), kept to show that it is wrong.
    """
    Z = _centers(Z)
    K = Z.shape[-2]
    d = unit(check_matrices(d, (K, 3), "d"), "d")
    u, s = directions_to(X, Z)
    if printed:
        omega = np.sum(np.einsum("...ki,...ki->...k", d, u) ** 2, axis=-1)
    else:
        sig = _sigmas(sigma, K)
        omega = np.sum(np.sum(np.cross(d, u) ** 2, axis=-1) / sig**2, axis=-1)
    return omega / (2 * K - 3)


def simulate_directions(X, Z, sigma, rng, size=()):
    """Noisy unit directions from centres ``Z`` to point ``X`` with isotropic angular error.

    Each true direction ``u_k`` is moved along the great circle by the tangent vector
    ``t_k = sigma_k J_k e_k``, ``e_k ~ N(0, I_2)``: ``d_k = cos|t| u + sin|t| t/|t|`` (the
    exponential map of the sphere), so the angular error is exactly ``|t_k|``.

    Parameters
    ----------
    X : ndarray (..., 3)
    Z : ndarray (..., K, 3)
    sigma : float or ndarray (..., K) [rad]
    rng : numpy.random.Generator
    size : tuple
        Leading sample shape, e.g. ``(M,)`` for M Monte Carlo samples.

    Returns
    -------
    ndarray (*size, ..., K, 3)
    """
    u, _ = directions_to(X, Z)
    sig = _sigmas(sigma, u.shape[-2])
    J = tangent_basis(u)
    shape = tuple(np.atleast_1d(size)) + u.shape[:-1] if size != () else u.shape[:-1]
    e = rng.standard_normal(shape + (2,))
    t = np.einsum("...kia,...ka->...ki", J, e) * sig[..., None]
    a = np.linalg.norm(t, axis=-1, keepdims=True)
    sinc = np.where(a > 0, np.sin(a) / np.where(a > 0, a, 1.0), 1.0)
    return np.cos(a) * u + sinc * t


# ----------------------------------------------------------------------------------------------
# note 9: nadir cameras, configurations, rules of thumb


def nadir_covariance(X, Z, c=1.0, sigma_x=1.0):
    """Covariance of a point from nadir perspective cameras with image-coordinate noise (note 9).

    Cameras with ``R = I`` and principal distance ``c`` at ``Z_t`` observe
    ``x'_t = c [X - X_t, Y - Y_t] / (Z - Z_t)`` ((9.4)/(9.5), corrected: the note swaps the
    coordinates), each coordinate with standard deviation ``sigma_x``. Returns ``N^{-1}`` with
    ``N = sum_t A_t^T A_t / sigma_x^2`` and the Jacobian (9.6), generalized to any point
    (book {eq}`tri-eq-nadir-jacobian`).

    Parameters
    ----------
    X : ndarray (..., 3)
    Z : ndarray (..., T, 3)
    c, sigma_x : float

    Returns
    -------
    ndarray (..., 3, 3)
    """
    X = check_vectors(X, 3, "X")
    Z = _centers(Z)
    D = X[..., None, :] - Z                                        # (..., T, 3)
    h = D[..., 2]
    if np.any(np.abs(h) <= 1e-12 * np.max(np.abs(D), initial=1.0)):
        raise DegenerateGeometryError("the point lies in the height of a projection centre")
    zero = np.zeros_like(h)
    A = c * np.stack([np.stack([1 / h, zero, -D[..., 0] / h**2], -1),
                      np.stack([zero, 1 / h, -D[..., 1] / h**2], -1)], -2)   # (..., T, 2, 3)
    N = np.einsum("...tai,...taj->...ij", A, A) / sigma_x**2
    _check_spd(N, "the normal matrix of the nadir cameras")
    return ghm.solve_spd(N)


def line_centers(T, B, Z):
    """T centres on a line in X direction with spacing B at height Z, centred (note 9, (9.15))."""
    if T < 2:
        raise InsufficientDataError("a line configuration needs T >= 2 cameras")
    t = np.arange(1, T + 1)
    X = (t - (T + 1) / 2) * B
    return np.stack([X, np.zeros(T), np.full(T, float(Z))], -1)


def grid_centers(N, B, Z):
    """T = N^2 centres on a square grid with spacing B at height Z, centred ((9.23), M = N)."""
    if N < 2:
        raise InsufficientDataError("a grid configuration needs N >= 2 cameras per row")
    g = (np.arange(1, N + 1) - (N + 1) / 2) * B
    X, Y = np.meshgrid(g, g, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), np.full(N * N, float(Z))], -1)


def cap_centers(T, delta, Z):
    """T centres evenly spread on a spherical cap of radius Z and angular diameter delta.

    The cap is centred on the +Z axis around the origin (the point); an equal-area Fibonacci
    spiral: ``cos phi_t`` uniform in ``[cos(delta/2), 1]`` and golden-angle azimuths (the
    evenly distributed centres of note 9, Sect. 9.5.3). ``delta = 2 pi`` covers the full sphere
    (omnidirectional configuration).
    """
    if T < 2:
        raise InsufficientDataError("a cap configuration needs T >= 2 cameras")
    if not 0 < delta <= 2 * np.pi:
        raise ValueError("delta must lie in (0, 2 pi]")
    cz = 1 - (np.arange(T) + 0.5) / T * (1 - np.cos(delta / 2))
    lam = np.arange(T) * np.pi * (3 - np.sqrt(5))
    sz = np.sqrt(1 - cz**2)
    return Z * np.stack([np.cos(lam) * sz, np.sin(lam) * sz, cz], -1)


def rule_lateral(T, Z, sigma):
    """Lateral standard deviation ``Z sigma / sqrt(T)`` (note 9, (9.14)); sigma = sigma_x'/c."""
    return Z * sigma / np.sqrt(T)


def rule_depth(S, T, Z, sigma):
    """Depth standard deviation ``Z^2 sigma / (S sqrt(T))`` (note 9, (9.14)).

    ``S`` is the RMS distance of the centres from their centroid (9.12); sigma = sigma_x'/c.
    """
    return Z**2 * sigma / (S * np.sqrt(T))


def rule_depth_line(T, Z, sigma, B=None, D=None, large_T=False):
    """Depth standard deviation for T centres on a line (note 9, (9.17), (9.18), (9.21), (9.22)).

    Give the spacing ``B`` or the extent ``D = (T - 1) B``. Exact (for nadir cameras, point
    below the centroid): ``sqrt(12 / (T (T^2 - 1))) Z^2 sigma / B``; for large T
    ``sqrt(12) / T^{3/2} Z^2 sigma / B`` = ``sqrt(12 / T) Z^2 sigma / D``.
    """
    T = np.asarray(T, dtype=float)
    if (B is None) == (D is None):
        raise ValueError("give exactly one of B and D")
    if B is None:
        B = D / (T - 1)
    if large_T:
        return np.sqrt(12.0) / T**1.5 * Z**2 * sigma / B
    return np.sqrt(12.0 / (T * (T**2 - 1))) * Z**2 * sigma / B


def rule_depth_grid(T, Z, sigma, B=None, D=None, large_T=False, printed=False):
    """Depth standard deviation for T = N^2 centres on a square grid (note 9, (9.26)-(9.31)).

    Exact (nadir cameras, point below the centre): ``sqrt(6 / (T (T - 1))) Z^2 sigma / B``
    (9.26) = ``sqrt(12 (sqrt T - 1) / (T (sqrt T + 1))) Z^2 sigma / D`` with the diagonal
    ``D = sqrt(2) (sqrt T - 1) B`` (book {eq}`tri-eq-grid-D`; (9.30) as printed,
    ``sqrt(12 (sqrt T - 1) / (T - 1))``, is wrong and returned with ``printed=True``). For large
    T: ``sqrt(6) / T Z^2 sigma / B`` (9.27) = ``sqrt(12 / T) Z^2 sigma / D`` (9.31).
    """
    T = np.asarray(T, dtype=float)
    if (B is None) == (D is None):
        raise ValueError("give exactly one of B and D")
    r = np.sqrt(T)
    if printed:
        if D is None:
            raise ValueError("the printed (9.30) is a formula in D")
        return np.sqrt(12 * (r - 1) / (T - 1)) * Z**2 * sigma / D
    if B is None:
        B = D / (np.sqrt(2.0) * (r - 1))
    if large_T:
        return np.sqrt(6.0) / T * Z**2 * sigma / B
    return np.sqrt(6.0 / (T * (T - 1))) * Z**2 * sigma / B


def rule_depth_cap(T, Z, delta, sigma, small_delta=False, printed=False):
    """Depth standard deviation for T centres evenly on a spherical cap (note 9, (9.37), (9.38)).

    ``sqrt(3 / (T (2 - c - c^2))) Z sigma_alpha`` with ``c = cos(delta/2)`` (book
    {eq}`tri-eq-cap`); the note's (9.3)/(9.37) lack the square root over ``2 - c - c^2``
    (returned with ``printed=True``). For small delta: ``sqrt(8 / T) Z sigma / delta`` (9.38).
    """
    T = np.asarray(T, dtype=float)
    if small_delta:
        return np.sqrt(8.0 / T) * Z * sigma / delta
    c = np.cos(np.asarray(delta) / 2)
    q = 2 - c - c**2
    if printed:
        return np.sqrt(3.0 / T) * Z / q * sigma
    return np.sqrt(3.0 / (T * q)) * Z * sigma


def rule_lateral_cap(T, Z, delta, sigma):
    """Lateral standard deviation for T centres evenly on a spherical cap (note 9, (9.35)).

    ``sqrt(6 / (T (4 + c + c^2))) Z sigma_alpha`` with ``c = cos(delta/2)``, the inverse square
    root of ``N_11 = N_22`` in (9.35) (book {eq}`tri-eq-cap`); ``Z sigma / sqrt(T)`` for small
    delta, ``sqrt(3 / (2 T)) Z sigma`` on the full sphere.
    """
    T = np.asarray(T, dtype=float)
    c = np.cos(np.asarray(delta) / 2)
    return np.sqrt(6.0 / (T * (4 + c + c**2))) * Z * sigma


def rule_depth_binocular(D, b, sigma_delta=None, sigma_p=None, alpha=None, W=None):
    """Distance precision of a binocular pair with small parallactic angle (note 10, Sect. 10.7).

    ``sigma_D = sqrt(2) D^2 / b sigma_delta`` (10.39) for directional precision ``sigma_delta``
    [rad] of each ray, or ``D^2 / b (alpha / W) sigma_p`` (10.41) for a parallax precision
    ``sigma_p`` [pixel] of a camera with angular range ``alpha`` over ``W`` pixels.
    """
    if sigma_delta is not None:
        return np.sqrt(2.0) * D**2 / b * sigma_delta
    if None in (sigma_p, alpha, W):
        raise ValueError("give sigma_delta, or sigma_p with alpha and W")
    return D**2 / b * alpha / W * sigma_p


def rule_inverse_depth_binocular(b, sigma_p, alpha, W):
    """Precision of the inverse depth, ``(1/b) (alpha/W) sigma_p`` (note 10, (10.43))."""
    return alpha / (W * b) * sigma_p
