"""Multi-view triangulation from directions and image points, and its precision (Förstner,
notes 9 and 10).

A scene point ``X`` is observed from K projection centres ``Z_k`` as unit directions ``d_k``
(for a perspective camera ``d_k = N(H^{-1} x_k)``, note 10, (10.3)). This module provides

* estimators from directions: the weighted "midpoint" solution (10.12)/(10.17)
  (:func:`triangulate_midpoint`) with the reweighting by the distances (10.21)
  (:func:`triangulate_directions`), the maximum-likelihood solution in a Gauss-Markov model
  of the tangent coordinates of the directions (:func:`triangulate_ml`, and its reference
  version through :func:`pcvnotes.ghm.gauss_helmert`, :func:`triangulate_ml_ghm`), the
  estimator (10.34) for directions with correlated errors from least-squares matching
  (:func:`triangulate_correlated`), and an independent homogeneous linear (DLT) solution from
  projection matrices (:func:`triangulate_dlt`);
* estimators from image coordinates of calibrated pinhole cameras
  (:func:`triangulate_pinhole`, maximum likelihood with image-coordinate noise), and the link
  between the two noise models through the calibration (:func:`image_directions`);
* covariances: the first-order covariance ``(sum_k (I - d_k d_k^T) / (s_k sigma_k)^2)^{-1}``
  (:func:`triangulation_covariance`), its form for image-coordinate noise
  (:func:`pinhole_covariance`, and note 9's nadir cameras, :func:`nadir_covariance`), the
  covariance of (10.34) under correlated errors (:func:`correlated_covariance`), and the
  estimated variance factor (10.20), corrected (:func:`variance_factor`);
* the rules of thumb of note 9 for the depth precision of cameras along a line, on a square or
  rectangular grid and on a spherical cap (corrected where the note is wrong, see the book's
  errata), the binocular rules (10.39)-(10.44), and generators of these camera configurations;
* simulators for Monte Carlo tests (:func:`simulate_directions`, :func:`simulate_matching`,
  :func:`simulate_correlated_directions`) and reference wrappers of GTSAM's triangulation
  (:func:`gtsam_triangulate`, :func:`gtsam_triangulate_pinhole`).

Shapes: points ``(..., 3)``, centres ``(..., K, 3)``, directions ``(..., K, 3)``, standard
deviations scalar or ``(..., K)``; leading batch axes broadcast (many points, or many Monte
Carlo samples, in one call). Directional standard deviations are in radians.

Conventions that make the results independent of the origin and the unit of length: every
estimator works in coordinates centred on the projection centres (results are shifted back);
convergence and degeneracy tests are relative (to the standard deviations, to the scene size,
to the largest eigenvalue). Degenerate geometry raises
:class:`~pcvnotes.errors.DegenerateGeometryError`: rays that do not meet in front of their
cameras, and (nearly) parallel rays, i.e. a normal matrix whose condition number exceeds
:data:`MAX_RAY_CONDITION` (for a bundle of rays with angular spread ``beta`` the condition is
about ``2 / beta^2``, so the bound refuses spreads below about 4e-7 rad).
"""

import numpy as np

from . import ghm
from ._optional import import_gtsam
from .errors import (
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
)
from .validation import (
    check_batch,
    check_covariance,
    check_integer,
    check_matrices,
    check_positive,
    check_rng,
    check_rotation,
    check_vectors,
)

__all__ = [
    "MAX_RAY_CONDITION",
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
    "pinhole_project",
    "image_directions",
    "pinhole_covariance",
    "triangulate_pinhole",
    "matching_covariance",
    "matching_weights",
    "simulate_matching",
    "simulate_correlated_directions",
    "triangulate_correlated",
    "correlated_covariance",
    "nadir_covariance",
    "line_centers",
    "grid_centers",
    "cap_centers",
    "rule_lateral",
    "rule_depth",
    "rule_depth_line",
    "rule_depth_grid",
    "rule_depth_rectangle",
    "rule_depth_cap",
    "rule_lateral_cap",
    "rule_depth_binocular",
    "rule_inverse_depth_binocular",
    "matching_precision",
    "gtsam_triangulate",
    "gtsam_triangulate_pinhole",
]

#: Largest condition number of a triangulation's normal matrix that is accepted: beyond it the
#: rays are so nearly parallel (angular spread below about 4e-7 rad) that the point is not
#: determined to three significant digits.
MAX_RAY_CONDITION = 1e13

_EPS = np.finfo(float).eps
_CHUNK = 4096  # points per block of the batched kernels: the temporaries stay in cache


# ----------------------------------------------------------------------------------------------
# small batched linear algebra in closed form (no per-matrix LAPACK call)


def _mT(a):
    return np.swapaxes(a, -1, -2)


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _dot3(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _adj3(N):
    """Adjugate and determinant of symmetric 3x3 matrices (..., 3, 3)."""
    a, b, c = N[..., 0, 0], N[..., 0, 1], N[..., 0, 2]
    d, e, f = N[..., 1, 1], N[..., 1, 2], N[..., 2, 2]
    A00 = d * f - e * e
    A01 = c * e - b * f
    A02 = b * e - c * d
    A11 = a * f - c * c
    A12 = b * c - a * e
    A22 = a * d - b * b
    det = a * A00 + b * A01 + c * A02
    adj = np.stack([np.stack([A00, A01, A02], -1), np.stack([A01, A11, A12], -1),
                    np.stack([A02, A12, A22], -1)], -2)
    return adj, det


def _spd3(N, what):
    """Inverse of symmetric positive definite 3x3 normal matrices, refusing (nearly) singular
    ones: the Frobenius condition number ``|N|_F |N^-1|_F`` (between the 2-norm condition and
    three times it, scale-free) must not exceed :data:`MAX_RAY_CONDITION`."""
    adj, det = _adj3(N)
    normN = np.sqrt(np.sum(N * N, axis=(-2, -1)))
    normA = np.sqrt(np.sum(adj * adj, axis=(-2, -1)))
    bad = ~(det > 0) | (normN * normA > MAX_RAY_CONDITION * det)
    if np.any(bad):
        cond = normN * normA / np.where(det > 0, det, np.nan)
        worst = np.nanmax(cond, initial=np.inf) if np.any(det > 0) else np.inf
        raise DegenerateGeometryError(
            f"{what} is singular or nearly so (condition number {worst:.3g}, bound "
            f"{MAX_RAY_CONDITION:.0e}): the rays are (nearly) parallel, the point is not "
            f"determined ({int(np.count_nonzero(bad))} of {bad.size} points)")
    return adj / det[..., None, None]


def _core(a, core):
    """Batch shape of ``a`` (all but its ``core`` trailing axes)."""
    return a.shape[:a.ndim - core]


def _blocks(batch, arrays, kernel):
    """Run ``kernel(*arrays)`` in blocks of :data:`_CHUNK` points over the batch axes.

    ``arrays`` are ``(array, core_ndim)`` pairs. The kernel sees the batch axes flattened: an
    array with batch axes as ``(n, *core)``, an array without (or with only axes of length
    one) as ``core``, shared by all points. It returns a tuple of arrays ``(n, ...)`` (or
    scalars, combined by ``max``), which are reshaped to ``batch + (...)``. Blocking keeps the
    temporaries in cache, so that the cost grows linearly with the number of points.
    """
    n = int(np.prod(batch, dtype=np.int64))
    if n == 0:
        raise InsufficientDataError(f"no points to triangulate (batch shape {batch})")
    flat = []
    for a, core in arrays:
        tail = a.shape[a.ndim - core:]
        if a.ndim == core or all(s == 1 for s in _core(a, core)):
            flat.append((a.reshape(tail), False))
        else:
            flat.append((np.broadcast_to(a, batch + tail).reshape((n,) + tail), True))
    if not any(b for _, b in flat):                                # one problem: n = 1
        flat[0] = (flat[0][0][None], True)
    parts = [kernel(*[a[i:i + _CHUNK] if b else a for a, b in flat])
             for i in range(0, n, _CHUNK)]
    out = []
    for j, first in enumerate(parts[0]):
        if np.ndim(first) == 0:
            out.append(max(p[j] for p in parts))
        else:
            cat = np.concatenate([np.broadcast_to(p[j], (min(_CHUNK, n - i * _CHUNK),)
                                                  + np.shape(p[j])[1:])
                                  for i, p in enumerate(parts)])
            out.append(cat.reshape(batch + cat.shape[1:]))
    return tuple(out)


def _soa_rays(a):
    """Per-ray vectors (n, K, 3) or shared (K, 3) -> three arrays (K, n) or (K, 1)."""
    if a.ndim == 2:
        return [a[:, i][:, None] for i in range(3)]
    return [np.ascontiguousarray(a[..., i].T) for i in range(3)]


def _soa_dirs(d):
    """Directions (n, K, 3) or (K, 3), normalized -> (AoS unit vectors, three arrays (K, n|1))."""
    u = _unit_safe(d, "d")
    return u, _soa_rays(u)


def _soa_weights(w, K):
    """Per-ray weights (n, K or 1) or shared (K or 1,) -> (K, n) or (K, 1)."""
    w = w.T if w.ndim == 2 else w[:, None]
    return np.ascontiguousarray(np.broadcast_to(w, (K, w.shape[1])))


def _soa_points(X, n):
    """Points (n, 3) (or one shared (3,)) -> three arrays (n,)."""
    X = np.broadcast_to(X, (n, 3))
    return [np.ascontiguousarray(X[:, i]) for i in range(3)]


def _batch_size(*arrays):
    """Number of points of a block: the largest leading axis of the per-point arrays."""
    return max([a.shape[0] for a, core in arrays if a.ndim > core] + [1])


def _inv3_soa(n00, n01, n02, n11, n12, n22, what):
    """Inverse of symmetric positive definite 3x3 matrices given by their 6 entries (arrays),
    refusing (nearly) singular ones (Frobenius condition above :data:`MAX_RAY_CONDITION`).
    Returns the 6 entries of the inverse."""
    A00 = n11 * n22 - n12 * n12
    A01 = n02 * n12 - n01 * n22
    A02 = n01 * n12 - n02 * n11
    A11 = n00 * n22 - n02 * n02
    A12 = n01 * n02 - n00 * n12
    A22 = n00 * n11 - n01 * n01
    det = n00 * A00 + n01 * A01 + n02 * A02
    nN = n00 * n00 + n11 * n11 + n22 * n22 + 2 * (n01 * n01 + n02 * n02 + n12 * n12)
    nA = A00 * A00 + A11 * A11 + A22 * A22 + 2 * (A01 * A01 + A02 * A02 + A12 * A12)
    bad = ~(det > 0) | (nN * nA > (MAX_RAY_CONDITION * det) ** 2)
    if np.any(bad):
        ok = det > 0
        worst = np.max(np.sqrt(nN * nA)[ok] / det[ok], initial=0.0) if np.all(ok) else np.inf
        raise DegenerateGeometryError(
            f"{what} is singular or nearly so (condition number {worst:.3g}, bound "
            f"{MAX_RAY_CONDITION:.0e}): the rays are (nearly) parallel, the point is not "
            f"determined ({int(np.count_nonzero(bad))} of {bad.size} points)")
    r = 1.0 / det
    return A00 * r, A01 * r, A02 * r, A11 * r, A12 * r, A22 * r


def _sym3_mul(m, v):
    """``M v`` for symmetric 3x3 ``M`` given by 6 entries (n00, n01, n02, n11, n12, n22)."""
    m00, m01, m02, m11, m12, m22 = m
    return [m00 * v[0] + m01 * v[1] + m02 * v[2], m01 * v[0] + m11 * v[1] + m12 * v[2],
            m02 * v[0] + m12 * v[1] + m22 * v[2]]


def _sym3_stack(m):
    """(n, 3, 3) from the 6 entries."""
    m00, m01, m02, m11, m12, m22 = m
    return np.stack([np.stack([m00, m01, m02], -1), np.stack([m01, m11, m12], -1),
                     np.stack([m02, m12, m22], -1)], -2)


def _midpoint_soa(Z, d, w):
    """Weighted midpoint (10.12) in SoA layout: Z, d lists of (K, n|1), w (K, n|1)."""
    dZ = d[0] * Z[0] + d[1] * Z[1] + d[2] * Z[2]
    sw = np.sum(w, axis=0)
    wd = [w * di for di in d]
    m = (sw - np.sum(wd[0] * d[0], 0), -np.sum(wd[0] * d[1], 0), -np.sum(wd[0] * d[2], 0),
         sw - np.sum(wd[1] * d[1], 0), -np.sum(wd[1] * d[2], 0), sw - np.sum(wd[2] * d[2], 0))
    rhs = [np.sum(w * Z[i] - wd[i] * dZ, axis=0) for i in range(3)]
    inv = _inv3_soa(*m, "the normal matrix sum_k w_k (I - d d^T)")
    return _sym3_mul(inv, rhs)


def _reweighted_soa(Z, d, sig2, iterations):
    """Midpoint with weights 1/sigma^2, then ``iterations`` reweightings 1/(s sigma)^2."""
    X = _midpoint_soa(Z, d, 1.0 / sig2)
    for _ in range(iterations):
        s2 = sum((X[i] - Z[i]) ** 2 for i in range(3))
        X = _midpoint_soa(Z, d, 1.0 / (s2 * sig2))
    return X


# ----------------------------------------------------------------------------------------------
# checked inputs


def unit(v, name="v"):
    """Normalize vectors ``(..., 3)`` to unit length, ``N(v) = v / |v|``.

    Each vector is scaled by its largest component first, so the result does not depend on the
    length of the vector (1e-300 and 1e300 are as good as 1). Only exact zero vectors have no
    direction.

    Raises
    ------
    DegenerateGeometryError
        If a vector is exactly zero.
    """
    return _unit_safe(check_vectors(v, 3, name), name)


def _unit_safe(v, name):
    """Normalization of finite vectors, scale-free, refusing exact zeros."""
    with np.errstate(over="ignore", under="ignore"):
        n2 = _norm2(v)[..., None]
    if np.all((n2 > 1e-280) & (n2 < 1e280)):                      # no under- or overflow
        return v / np.sqrt(n2)
    m = np.max(np.abs(v), axis=-1, keepdims=True)
    if np.any(m == 0):
        raise DegenerateGeometryError(
            f"{name} contains a zero vector ({int(np.count_nonzero(m == 0))} of "
            f"{m.size}); no direction is defined")
    w = v / m
    return w / np.sqrt(np.sum(w * w, axis=-1, keepdims=True))


def _norm2(v):
    """Squared lengths of vectors (..., 3) (componentwise: faster than a reduction)."""
    return v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2


def _unit(v):
    """Unchecked normalization of vectors the package built itself."""
    return v / np.sqrt(_norm2(v))[..., None]


def _cross(a, b):
    """Cross products of vectors (..., 3) (componentwise; ``np.cross`` is slow on batches)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def tangent_basis(u):
    """Orthonormal basis ``J (..., 3, 2)`` of the plane perpendicular to unit vectors ``u``.

    ``[u, J]`` is a right-handed orthonormal frame; the helper axis is the coordinate axis with
    the smallest component of ``u``, so the construction is well conditioned for every ``u``.
    """
    return _tangent_basis(unit(u, "u"))


def _tangent_basis(u):
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    ax, ay, az = np.abs(x), np.abs(y), np.abs(z)
    zero = np.zeros_like(x)
    # u x e for the axis e of the smallest component
    ex = (ax <= ay) & (ax <= az)
    ey = ~ex & (ay <= az)
    a = np.where(ex[..., None], np.stack([zero, z, -y], -1),
                 np.where(ey[..., None], np.stack([-z, zero, x], -1),
                          np.stack([y, -x, zero], -1)))
    a = _unit(a)
    return np.stack([a, _cross(u, a)], axis=-1)


def _centers(Z, K_min=2, name="Z"):
    Z = check_vectors(Z, 3, name)
    if Z.ndim < 2:
        raise ShapeError(f"centres {name} must have shape (..., K, 3), got {Z.shape}")
    if Z.shape[-2] < K_min:
        raise InsufficientDataError(
            f"triangulation needs at least {K_min} rays, got K = {Z.shape[-2]} (redundancy "
            f"2K - 3 = {2 * Z.shape[-2] - 3})")
    return Z


def _sigmas(sigma, K, name="sigma"):
    s = check_positive(sigma, name)
    s = np.asarray(s, dtype=float)
    if s.ndim and s.shape[-1] not in (1, K):
        raise ShapeError(f"{name} must be a scalar or have shape (..., {K}), got {s.shape}")
    return s if s.ndim else s[None]


def _rays(Z, d, sigma=None, normalize=True):
    """Checked centres (..., K, 3), directions (..., K, 3) and sigmas (..., K or 1).

    With ``normalize=False`` the directions are only checked for shape and finiteness: the
    blocked kernels normalize them block by block (:func:`_soa_dirs`), which keeps the
    temporaries in cache."""
    Z = _centers(Z)
    K = Z.shape[-2]
    d = check_matrices(d, (K, 3), "d")
    if d.shape[-2] != K:
        raise ShapeError(f"d must have shape (..., {K}, 3) to match Z {Z.shape}, got {d.shape}")
    if normalize:
        d = unit(d, "d")
    sig = None if sigma is None else _sigmas(sigma, K)
    arrays = {"Z": (Z, 2), "d": (d, 2)}
    if sig is not None:
        arrays["sigma"] = (sig, 1)
    batch = check_batch(**arrays)
    return Z, d, sig, batch


def _shift(Z):
    """Origin of the centred coordinates: the centroid of the projection centres."""
    return Z.mean(axis=-2)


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

    Raises
    ------
    DegenerateGeometryError
        If the point coincides with a projection centre.
    """
    X = check_vectors(X, 3, "X")
    Z = _centers(Z, 1)
    check_batch(X=(X, 1), Z=(Z, 2))
    diff = X[..., None, :] - Z
    s = np.sqrt(np.sum(diff * diff, axis=-1))
    if np.any(s == 0):
        raise DegenerateGeometryError("the point coincides with a projection centre")
    return diff / s[..., None], s


def _front(cos, what="the rays"):
    """Refuse estimates behind a camera: every ray must meet the point in front of it."""
    behind = ~(cos > 0)
    if np.any(behind):
        k = np.unique(np.nonzero(behind)[-1])
        raise DegenerateGeometryError(
            f"{what} do not meet in front of the cameras: the estimated point lies behind "
            f"ray(s) {k.tolist()} in {int(np.count_nonzero(np.any(behind, -1)))} of "
            f"{behind[..., 0].size} problems (reversed directions?)")


# ----------------------------------------------------------------------------------------------
# normal matrix and covariance (note 10, (10.17)-(10.21))


def _weights_of_cov(cov_d, u):
    """Weight matrices of direction covariances in the tangent planes of ``u``.

    ``W = (P Sigma P + tau u u^T)^{-1}`` with ``P = I - u u^T`` and ``tau`` half the trace of
    ``P Sigma P`` (which balances the two parts): on the plane perpendicular to the ray it is
    the inverse of the covariance; its radial part (``u u^T / tau``, meaningless for a unit
    vector) is removed by the projections ``P W P`` of the normal matrix.
    """
    P = np.eye(3) - u[..., :, None] * u[..., None, :]
    C = P @ cov_d @ P
    tau = 0.5 * np.trace(C, axis1=-2, axis2=-1)[..., None, None]
    if np.any(~(tau > 0)):
        raise DegenerateGeometryError("cov_d is zero across a ray")
    adj, det = _adj3(C + tau * u[..., :, None] * u[..., None, :])
    if np.any(~(det > 0)):
        raise DegenerateGeometryError("cov_d is singular across a ray: give a covariance "
                                      "of rank 2 in the plane perpendicular to each direction")
    return adj / det[..., None, None]


def normal_matrix(X, Z, sigma=1.0, cov_d=None):
    """Normal matrix of triangulation from directions (note 10, (10.17)/(10.18), (10.21)).

    ``N = sum_k (I_3 - d_k d_k^T) / (s_k sigma_k)^2`` with ``d_k = N(X - Z_k)`` and ``s_k =
    |X - Z_k|``; book {eq}`tri-eq-normal`. It is the Fisher information of ``X`` when each
    direction has isotropic error of standard deviation ``sigma_k`` [rad] in its tangent plane;
    it also equals (9.33) for ``s_k = Z`` (note 9).

    With ``cov_d`` (..., K, 3, 3), the covariances of the directions (rank 2, in the planes
    perpendicular to the rays; e.g. propagated from image coordinates by
    :func:`image_directions`), ``N = sum_k P_k W_k P_k / s_k^2`` with ``P_k = I - d_k d_k^T``
    and ``W_k`` the inverse of ``cov_d`` in the tangent plane; ``sigma`` is then ignored.

    Parameters
    ----------
    X : ndarray (..., 3)
    Z : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)
    cov_d : ndarray (..., K, 3, 3), optional

    Returns
    -------
    ndarray (..., 3, 3)
    """
    d, s = directions_to(X, Z)
    K = d.shape[-2]
    if cov_d is not None:
        cov_d = check_covariance(cov_d, 3, "cov_d", semidefinite=True)
        if cov_d.ndim < 3 or cov_d.shape[-3] != K:
            raise ShapeError(f"cov_d must have shape (..., {K}, 3, 3), got {cov_d.shape}")
        check_batch(d=(d, 2), cov_d=(cov_d, 3))
        W = _weights_of_cov(cov_d, d)
        P = np.eye(3) - d[..., :, None] * d[..., None, :]
        return np.sum(P @ W @ P / (s**2)[..., None, None], axis=-3)
    sig = _sigmas(sigma, K)
    check_batch(d=(d, 2), sigma=(sig, 1))
    return _normal(d, 1.0 / (s * sig) ** 2)


def _normal(d, w):
    """``sum_k w_k (I - d_k d_k^T)`` for unit d (..., K, 3), weights (..., K)."""
    w = np.broadcast_to(w, np.broadcast_shapes(w.shape, d.shape[:-1]))
    wd = w[..., :, None] * d
    N = -np.einsum("...ki,...kj->...ij", wd, d)
    tr = np.sum(w, axis=-1)
    for i in range(3):
        N[..., i, i] += tr
    return N


def triangulation_covariance(X, Z, sigma=1.0, cov_d=None):
    """Theoretical covariance of the triangulated point, ``N^{-1}`` (note 10, (10.19), (10.21)).

    First-order (Cramér-Rao) covariance of the maximum-likelihood estimate from K directions with
    isotropic errors ``sigma_k`` [rad] (or covariances ``cov_d``, see :func:`normal_matrix`);
    book {eq}`tri-eq-cov`. The note prints ``sigma_0 N^{-1}`` in (10.19); with a variance factor
    it is ``sigma_0^2 N^{-1}``.

    Raises
    ------
    DegenerateGeometryError
        If the rays are (nearly) parallel (condition of N above :data:`MAX_RAY_CONDITION`).
    """
    N = normal_matrix(X, Z, sigma, cov_d)
    return _spd3(N, "the normal matrix sum_k (I - d d^T)/(s sigma)^2")


# ----------------------------------------------------------------------------------------------
# estimators from directions


def triangulate_midpoint(Z, d, weights=1.0):
    """Weighted least-squares point closest to K lines (note 10, (10.12), (10.13), (10.17)).

    ``X = (sum_k w_k (I - d_k d_k^T))^{-1} sum_k w_k (I - d_k d_k^T) Z_k``, which minimizes the
    weighted sum of squared distances ``sum_k w_k |d_k x (X - Z_k)|^2`` of the point to the
    lines (10.8)/(10.16); book {eq}`tri-eq-midpoint`. The lines are not oriented: the closed
    form does not ask whether the point lies in front of the cameras (the estimators that
    treat the observations as rays, :func:`triangulate_directions` and :func:`triangulate_ml`,
    do).

    Parameters
    ----------
    Z : ndarray (..., K, 3)
        Projection centres.
    d : ndarray (..., K, 3)
        Line directions (normalized here).
    weights : float or ndarray (..., K)
        ``w_k = 1 / sigma_dk^2`` (10.17).

    Returns
    -------
    ndarray (..., 3)

    Raises
    ------
    InsufficientDataError (K < 2), DegenerateGeometryError (parallel lines)
    """
    Z, d, w, batch = _rays(Z, d, weights, normalize=False)
    c = _shift(Z)
    arrays = [(Z - c[..., None, :], 2), (d, 2), (w, 1)]

    def kernel(Zc, dd, ww):
        X = _midpoint_soa(_soa_rays(Zc), _soa_dirs(dd)[1], _soa_weights(ww, dd.shape[-2]))
        return (np.stack(np.broadcast_arrays(*X), -1),)

    return _blocks(batch, arrays, kernel)[0] + c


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

    Raises
    ------
    DegenerateGeometryError
        Parallel rays, or rays that do not meet in front of their cameras.
    """
    Z, d, sig, batch = _rays(Z, d, sigma, normalize=False)
    iterations = check_integer(iterations, "iterations", minimum=0)
    c = _shift(Z)

    def kernel(Zc, dd, ss):
        sig2 = _soa_weights(ss, dd.shape[-2]) ** 2
        dd, D = _soa_dirs(dd)
        X = _reweighted_soa(_soa_rays(Zc), D, sig2, iterations)
        X = np.stack(np.broadcast_arrays(*X), -1)                  # (n, 3)
        D = X[..., None, :] - Zc
        s = np.sqrt(np.sum(D * D, axis=-1))
        u = D / s[..., None]
        _front(_dot(u, dd))
        return X, _spd3(_normal(u, 1.0 / (s * ss) ** 2), "the normal matrix")

    X, cov = _blocks(batch, [(Z - c[..., None, :], 2), (d, 2), (sig, 1)], kernel)
    return X + c, cov


def _ml_step(X, Z, d, w):
    """Gauss-Newton quantities of the ML model at ``X`` (SoA, centred coordinates).

    Reduced observations ``r_k = J_k^T u_k`` (``J_k J_k^T = I - d_k d_k^T``), Jacobian
    ``A_k = J_k^T (I - u_k u_k^T) / s_k`` (book {eq}`tri-eq-jacobian`). Without forming
    ``J_k``: with ``b_k = d_k - cos_k u_k`` (``cos_k = d_k^T u_k``),
    ``A_k^T A_k = (I - u_k u_k^T - b_k b_k^T) / s_k^2`` and ``A_k^T r_k = -cos_k b_k / s_k``.
    Returns the 6 entries of the normal matrix ``sum_k w_k A_k^T A_k``, the gradient
    ``sum_k w_k A_k^T r_k``, the directions ``u`` and the cosines.
    """
    D = [X[i] - Z[i] for i in range(3)]
    s2 = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
    s = np.sqrt(s2)
    u = [Di / s for Di in D]
    cos = d[0] * u[0] + d[1] * u[1] + d[2] * u[2]
    b = [d[i] - cos * u[i] for i in range(3)]
    ws = w / s2
    sw = np.sum(ws, axis=0)

    def e(i, j):
        return np.sum(ws * (u[i] * u[j] + b[i] * b[j]), axis=0)

    m = (sw - e(0, 0), -e(0, 1), -e(0, 2), sw - e(1, 1), -e(1, 2), sw - e(2, 2))
    f = w / s * cos
    g = [-np.sum(f * b[i], axis=0) for i in range(3)]
    return m, g, u, cos


def _converged(step, prev, tol, conv):
    """Convergence test of the Gauss-Newton iterations, per point, on the largest correction
    in units of its standard deviation: below ``tol``, or, below 1e-6, no longer halving (the
    rounding level of the normal equations, reached before ``tol`` when the normal matrix is
    ill-conditioned). A point that has converged stays converged (at the rounding level its
    corrections fluctuate). Returns (all converged, the steps, the converged points)."""
    ok = step <= tol
    if prev is not None:
        ok |= (step <= 1e-6) & (step >= 0.5 * prev)
    conv = ok if conv is None else conv | ok
    return bool(np.all(conv)), step, conv


def _ml_kernel(Zc, d, sig, X0, tol, maxiter):
    """Gauss-Newton iteration of the ML triangulation for one block of points."""
    n = _batch_size((Zc, 2), (d, 2), (sig, 1), *([] if X0 is None else [(X0, 1)]))
    d, D = _soa_dirs(d)
    Z, sig2 = _soa_rays(Zc), _soa_weights(sig, d.shape[-2]) ** 2
    w = 1.0 / sig2
    X = _reweighted_soa(Z, D, sig2, 1) if X0 is None else _soa_points(X0, n)
    X = [np.broadcast_to(Xi, (n,)).copy() for Xi in X]
    scale = np.max(np.abs(Zc)) + np.max(np.abs(np.stack(X)), axis=0)
    floor = 64 * _EPS * scale
    it, done, prev, conv = 0, False, None, None
    what = "the normal matrix of the ML triangulation"
    while not done and it < maxiter:
        m, g, _, _ = _ml_step(X, Z, D, w)
        inv = _inv3_soa(*m, what)
        dX = [-v for v in _sym3_mul(inv, g)]
        X = [X[i] + dX[i] for i in range(3)]
        it += 1
        sd = (np.sqrt(inv[0]), np.sqrt(inv[3]), np.sqrt(inv[5]))
        step = np.max([np.where(np.abs(dX[i]) <= floor, 0.0, np.abs(dX[i]) / sd[i])
                       for i in range(3)], axis=0)
        done, prev, conv = _converged(step, prev, tol, conv)
    m, _, u, cos = _ml_step(X, Z, D, w)
    cov = _sym3_stack(_inv3_soa(*m, what))
    a = [u[i] - cos * D[i] for i in range(3)]                      # J J^T u, |a| = sin(theta)
    omega = np.sum(w * (a[0] ** 2 + a[1] ** 2 + a[2] ** 2), axis=0)
    a = np.stack([np.broadcast_to(ai, cos.shape).T for ai in a], -1)
    # residuals in the tangent basis of each observed ray: r_k = J_k^T u_k = J_k^T a_k
    J = _tangent_basis(np.broadcast_to(d, a.shape))
    r = np.stack([_dot3(J[..., 0], a), _dot3(J[..., 1], a)], -1)
    return (np.stack(X, -1), cov, np.broadcast_to(omega, (n,)), np.ascontiguousarray(cos.T), r,
            it, 0.0 if done else 1.0)


def _ml_solve(Z, d, sig, batch, x0, tol, maxiter):
    """Checked-input ML triangulation: (result, cosines, failed)."""
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    c = _shift(Z)
    arrays = [(Z - c[..., None, :], 2), (d, 2), (sig, 1)]
    if x0 is not None:
        x0 = check_vectors(x0, 3, "x0")
        batch = check_batch(Z=(Z, 2), d=(d, 2), sigma=(sig, 1), x0=(x0, 1))
        arrays.append((np.broadcast_to(x0 - c, batch + (3,)), 1))

    def kernel(Zc, dd, ss, X0=None):
        return _ml_kernel(Zc, dd, ss, X0, tol, maxiter)

    X, cov, omega, cos, r, it, failed = _blocks(batch, arrays, kernel)
    R = 2 * Z.shape[-2] - 3
    res = ghm.GHMResult(x=X + c, cov_x=cov, sigma0_sq=omega / R, redundancy=R, y=r, v=r,
                        omega=omega, iterations=int(it), converged=not failed)
    return res, cos, failed


def triangulate_ml(Z, d, sigma=1.0, x0=None, tol=1e-10, maxiter=20):
    """Maximum-likelihood triangulation from directions (Gauss-Newton on the normal equations).

    The model is that of :func:`triangulate_ml_ghm`: the reduced observations
    ``J_k^T d_k = 0`` of each direction are ``J_k^T N(X - Z_k)`` plus isotropic noise of
    standard deviation ``sigma_k``, with ``J_k`` a basis of the plane perpendicular to the
    observed ``d_k`` (the cost ``sum_k sin^2(theta_k) / sigma_k^2`` of the residual angles is the
    same for every choice of basis; it is the cost of GTSAM's ``SphericalCamera``). Each
    Gauss-Newton step solves the 3x3 normal equations ``N dX = -sum_k A_k^T r_k / sigma_k^2``
    with ``A_k = J_k^T (I - u_k u_k^T) / s_k`` (book {eq}`tri-eq-jacobian`) and ``r_k =
    J_k^T u_k``, for all point sets at once, in coordinates centred on the projection centres.
    At convergence ``cov_x = N^{-1}`` at the estimate (book {eq}`tri-eq-cov`; to first order the
    :func:`triangulation_covariance` of the true point; it is what ``gtsam.Marginals`` returns)
    and ``sigma0_sq = Omega / (2K - 3)`` the variance factor ((10.20), corrected,
    {eq}`tri-eq-variance-factor`).

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)
    x0 : ndarray (..., 3), optional
        Approximate point; default: the midpoint solution reweighted once (Sect. 10.5).
    tol : float
        Stop when every correction is below ``tol`` times its standard deviation, or below the
        precision of the coordinates (64 eps times the size of the scene), or when corrections
        below 1e-6 standard deviations stop decreasing (rounding).
    maxiter : int

    Returns
    -------
    pcvnotes.ghm.GHMResult
        ``x`` (..., 3), ``cov_x`` (..., 3, 3), ``sigma0_sq`` (...), ``redundancy`` 2K - 3,
        fitted reduced directions ``y`` = residuals ``v`` (..., K, 2) in the basis
        :func:`tangent_basis` of each observed direction (the observations are 0), ``omega``,
        ``iterations``.

    Raises
    ------
    InsufficientDataError
        K < 2.
    DegenerateGeometryError
        Parallel rays, or rays that do not meet in front of their cameras (the estimate lies
        behind a camera).
    ConvergenceError
        No convergence within ``maxiter`` steps; ``.result`` holds the last iterate.
    """
    Z, d, sig, batch = _rays(Z, d, sigma, normalize=False)
    res, cos, failed = _ml_solve(Z, d, sig, batch, x0, tol, maxiter)
    if failed:
        raise ConvergenceError(f"ML triangulation did not converge in {maxiter} iterations "
                               "(the last iterate is in .result)", result=res)
    _front(cos)
    return res


def _reweighted_aos(Zc, d, sig):
    """Start point of the ML estimators: the midpoint reweighted once (any batch shape)."""
    batch = np.broadcast_shapes(Zc.shape[:-2], d.shape[:-2], sig.shape[:-1])

    def kernel(Zb, db, sb):
        X = _reweighted_soa(_soa_rays(Zb), _soa_dirs(db)[1], _soa_weights(sb, db.shape[-2]) ** 2,
                            1)
        return (np.stack(np.broadcast_arrays(*X), -1),)

    return _blocks(batch, [(Zc, 2), (d, 2), (sig, 1)], kernel)[0]


def triangulate_ml_ghm(Z, d, sigma=1.0, x0=None, tol=1e-8, maxiter=20):
    """Reference implementation of :func:`triangulate_ml` through ``ghm.gauss_helmert``.

    Each observed direction ``d_k`` gets a fixed tangent basis ``J_k`` (:func:`tangent_basis`);
    its reduced observation ``l_k = J_k^T d_k = 0`` is modelled by the group constraint
    ``g_k(X, y_k) = J_k^T N(X - Z_k) - y_k = 0`` with ``Sigma_{l_k l_k} = sigma_k^2 I_2``, i.e.
    a Gauss-Markov model written as K groups of a Gauss-Helmert model. The Jacobian is
    ``A_k = J_k^T (I - u_k u_k^T) / s_k`` (book {eq}`tri-eq-jacobian`). One batched call of
    :func:`pcvnotes.ghm.gauss_helmert` iterates all point sets at once, in coordinates centred
    on the projection centres. The generic estimator is slower than :func:`triangulate_ml`,
    which solves the same model with the 3x3 normal equations directly; the book asserts that
    both agree. ``sigma0_sq`` is the estimated variance factor with redundancy ``2K - 3``
    ((10.20), corrected, book {eq}`tri-eq-variance-factor`); ``cov_x`` is the inverse normal
    matrix at the estimate, {eq}`tri-eq-normal`.

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    sigma : float or ndarray (..., K)
    x0 : ndarray (..., 3), optional
        Approximate point; default: the midpoint solution reweighted once.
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
    Z, d, sig, batch = _rays(Z, d, sigma)
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    K = Z.shape[-2]
    c = _shift(Z)
    Zc = Z - c[..., None, :]
    if x0 is None:
        X = _reweighted_aos(Zc, d, sig)
    else:
        X = check_vectors(x0, 3, "x0") - c
    batch = np.broadcast_shapes(batch, X.shape[:-1])
    X = np.broadcast_to(X, batch + (3,)).copy()
    J = tangent_basis(d)

    def g(x, y):
        u = _unit(x[..., None, :] - Zc)
        return np.einsum("...kia,...ki->...ka", J, u) - y

    def jac_x(x, y):
        D = x[..., None, :] - Zc
        s = np.sqrt(np.sum(D * D, axis=-1))
        u = D / s[..., None]
        P = np.eye(3) - u[..., :, None] * u[..., None, :]
        return np.einsum("...kia,...kij->...kaj", J, P) / s[..., None, None]

    def jac_y(x, y):
        return np.broadcast_to(-np.eye(2), y.shape + (2,))

    var = np.broadcast_to(sig**2, sig.shape[:-1] + (K,))
    cov_ll = var[..., None, None] * np.eye(2)                      # (..., K, 2, 2)
    l = np.zeros(batch + (K, 2))
    res = ghm.gauss_helmert(g, l, cov_ll, X, jac_x=jac_x, jac_y=jac_y, grouped=True, tol=tol,
                            maxiter=maxiter)
    _front(_dot(d, _unit(res.x[..., None, :] - Zc)))
    res.x = res.x + c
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
    check_batch(u=(u, 2), sigma=(sig, 1))
    w = 1.0 / (s * sig) ** 2
    N_inv = _spd3(_normal(u, w), "the normal matrix")
    # tr((I - u u^T) N^-1) = tr(N^-1) - u^T N^-1 u
    h = (np.trace(N_inv, axis1=-2, axis2=-1)[..., None]
         - np.einsum("...ki,...ij,...kj->...k", u, N_inv, u)) * w
    g = np.einsum("...k,...ki->...i", (2 - h) / s, u)
    return -np.einsum("...ij,...j->...i", N_inv, g)


def projection_matrices(R, Z, calibration=None):
    """Projection matrices ``P_k = K_k R_k [I_3 | -Z_k]`` (note 9, (9.4); note 10, (10.2)).

    Parameters
    ----------
    R : ndarray (..., K, 3, 3)
        Rotations from the scene to the camera system.
    Z : ndarray (..., K, 3)
        Projection centres.
    calibration : ndarray (..., K, 3, 3) or (3, 3), optional
        Calibration matrices (see :func:`pinhole_project`); default the identity (calibrated
        cameras, whose image points are directions in the camera system).

    Returns
    -------
    ndarray (..., K, 3, 4)
    """
    R = check_rotation(R, "R")
    Z = check_vectors(Z, 3, "Z")
    check_batch(R=(R, 2), Z=(Z, 1))
    H = R if calibration is None else _calibration(calibration) @ R
    return np.concatenate([H, -(H @ Z[..., None])], axis=-1)


def _calibration(cal, name="calibration"):
    """Check upper-triangular calibration matrices [[fx, s, x0], [0, fy, y0], [0, 0, 1]]."""
    cal = check_matrices(cal, (3, 3), name)
    low = np.abs(cal[..., [1, 2, 2], [0, 0, 1]])
    scale = np.abs(cal).max(axis=(-2, -1))
    if np.any(low > 1e-12 * scale[..., None]) or np.any(np.abs(cal[..., 2, 2] - 1) > 1e-12) \
            or np.any(cal[..., 0, 0] <= 0) or np.any(cal[..., 1, 1] <= 0):
        raise InvalidValueError(f"{name} must be upper triangular [[fx, s, x0], [0, fy, y0], "
                                "[0, 0, 1]] with positive focal lengths")
    return cal


def triangulate_dlt(P, x):
    """Homogeneous linear (DLT) triangulation from projection matrices and image points.

    Each image point is mapped to its scene direction ``d_k = N(H_k^{-1} x_k)`` (note 10,
    (10.3), with the sign of ``det H_k`` so that ``d_k`` points at the scene), each camera to
    its centre ``Z_k = -H_k^{-1} h_k`` (10.1), and the equations ``S(d_k) [I | -Z_k] X = 0`` of
    all K cameras are solved in the homogeneous least-squares sense: the eigenvector of the
    smallest eigenvalue of the 4x4 normal matrix ``M = sum_k [I | -Z_k]^T (I - d_k d_k^T)
    [I | -Z_k]`` (equivalently the right singular vector of the stacked system). For
    calibrated cameras ``P_k = R_k [I | -Z_k]`` this is exactly the stack ``S(x_k) P_k X = 0``
    with unit ``x_k`` (OpenCV's ``triangulatePoints`` for two views, up to the weighting of its
    rows); for pixel coordinates the mapping removes the dependence on the calibration and the
    image units that Hartley's normalization addresses. The scene frame is normalized too
    (origin at the centroid of the centres, unit RMS distance of the centres), and the
    eigenvector is found in closed form for all points at once: inverse iteration with the
    adjugate of ``M``, then Rayleigh-quotient steps (cubic convergence). Independent of the
    direction-based estimators, hence a cross-check (book {ref}`tri-sec-dlt`). Not
    statistically optimal.

    Parameters
    ----------
    P : ndarray (..., K, 3, 4)
        Finite projective cameras ``[H_k | h_k]`` (``H_k`` invertible).
    x : ndarray (..., K, 3)
        Homogeneous image points with positive scale along the ray (pixels ``[x, y, 1]``, or,
        for calibrated cameras, directions in the camera system).

    Returns
    -------
    ndarray (..., 3)

    Raises
    ------
    InsufficientDataError
        K < 2.
    DegenerateGeometryError
        A camera at infinity, coincident projection centres, (nearly) parallel rays (the three
        largest eigenvalues of the normalized ``M`` have ``l1 l2 l3 / (tr M / 3)^3 < 1e-13``), a
        point at infinity, or rays that do not meet in front of the cameras.
    """
    P = check_matrices(P, (3, 4), "P")
    if P.ndim < 3 or P.shape[-3] < 2:
        raise InsufficientDataError("DLT triangulation needs at least two cameras, P of shape "
                                    f"(..., K >= 2, 3, 4); got {P.shape}")
    K = P.shape[-3]
    x = check_matrices(x, (K, 3), "x")
    if x.shape[-2] != K:
        raise ShapeError(f"x must have shape (..., {K}, 3) to match P {P.shape}, got {x.shape}")
    batch = check_batch(P=(P, 3), x=(x, 2))
    H, h = P[..., :3], P[..., 3]
    detH = np.linalg.det(H)
    if np.any(np.abs(detH) <= 1e-12 * np.abs(H).max(axis=(-2, -1)) ** 3):
        raise DegenerateGeometryError("a camera of P has a singular left 3x3 block (a camera "
                                      "at infinity); the DLT here needs finite cameras")
    Hinv = np.linalg.inv(H) * np.sign(detH)[..., None, None]
    Zk = -np.einsum("...kij,...kj->...ki", Hinv, h) * np.sign(detH)[..., None]   # (10.1)
    c = Zk.mean(axis=-2)
    spread = np.sqrt(np.mean(np.sum((Zk - c[..., None, :]) ** 2, axis=-1), axis=-1))
    if np.any(spread <= 1e-12 * (np.abs(c).max(axis=-1) + np.abs(Zk).max(axis=(-2, -1)))):
        raise DegenerateGeometryError("the projection centres coincide: no base line")
    Zn = (Zk - c[..., None, :]) / spread[..., None, None]           # normalized centres

    def kernel(Zb, xb, Hb):
        db = _unit_safe(np.einsum("...kij,...kj->...ki", Hb, xb), "x")   # (10.3), oriented
        # structure of arrays: q_k = [I | -Z_k]^T d_k, M = sum_k (P_k^T P_k - q_k q_k^T)
        n = _batch_size((Zb, 2), (db, 2))
        Zs = np.moveaxis(np.broadcast_to(Zb, (n, K, 3)), 0, -1)     # (K, 3, n)
        ds = np.moveaxis(np.broadcast_to(db, (n, K, 3)), 0, -1)
        q = [ds[:, 0], ds[:, 1], ds[:, 2], -np.einsum("kin,kin->kn", Zs, ds)]
        Pc = [None, None, None, -Zs]                                # columns of [I | -Z]

        def a0(i, j):                                              # sum_k (P_k^T P_k)_ij
            if i < 3 and j < 3:
                return float(K) if i == j else 0.0
            if i < 3:
                return np.sum(Pc[3][:, i], axis=0)
            return np.sum(np.sum(Zs * Zs, axis=1), axis=0)

        M = {(i, j): a0(i, j) - np.einsum("kn,kn->n", q[i], q[j])
             for i in range(4) for j in range(i, 4)}
        v, ratio = _dlt_eig(M)
        flip = np.where(v[3] < 0, -1.0, 1.0)
        v = [flip * vi for vi in v]
        front = sum(q[i] * v[i] for i in range(4))                  # d_k . (X - Z_k h_4)
        return np.stack(v, -1), ratio, front.T

    v, ratio, front = _blocks(batch, [(Zn, 2), (x, 2), (Hinv, 3)], kernel)
    if np.any(ratio < 1e-13):
        raise DegenerateGeometryError(
            "the DLT system has a multiple null space: the rays are (nearly) parallel "
            f"(l1 l2 l3 / (tr M / 3)^3 = {np.min(ratio):.2g} < 1e-13)")
    w = v[..., 3]
    if np.any(np.abs(w) <= 1e-12):
        raise DegenerateGeometryError("the DLT solution is a point at infinity")
    _front(front, "the image rays")                                # h_4 > 0 by the choice above
    return c + spread[..., None] * v[..., :3] / w[..., None]


def _sym4_adj(m, mu=0.0):
    """The 10 entries ``b[i, j]`` (i <= j) of ``adj(M - mu I)`` for symmetric 4x4 ``M`` given
    by its entries ``m[i, j]`` (arrays of shape (n,)), by 2x2 minors."""
    a00, a11, a22, a33 = (m[i, i] - mu for i in range(4)) if np.ndim(mu) else \
        (m[i, i] for i in range(4))
    a01, a02, a03, a12, a13, a23 = m[0, 1], m[0, 2], m[0, 3], m[1, 2], m[1, 3], m[2, 3]
    s0 = a00 * a11 - a01 * a01
    s1 = a00 * a12 - a01 * a02
    s2 = a00 * a13 - a01 * a03
    s3 = a01 * a12 - a11 * a02
    s4 = a01 * a13 - a11 * a03
    s5 = a02 * a13 - a12 * a03
    c5 = a22 * a33 - a23 * a23
    c4 = a12 * a33 - a13 * a23
    c3 = a12 * a23 - a13 * a22
    c2 = a02 * a33 - a03 * a23
    c1 = a02 * a23 - a03 * a22
    c0 = a02 * a13 - a03 * a12
    return {(0, 0): a11 * c5 - a12 * c4 + a13 * c3,
            (0, 1): -a01 * c5 + a02 * c4 - a03 * c3,
            (0, 2): a13 * s5 - a23 * s4 + a33 * s3,
            (0, 3): -a12 * s5 + a22 * s4 - a23 * s3,
            (1, 1): a00 * c5 - a02 * c2 + a03 * c1,
            (1, 2): -a03 * s5 + a23 * s2 - a33 * s1,
            (1, 3): a02 * s5 - a22 * s2 + a23 * s1,
            (2, 2): a03 * s4 - a13 * s2 + a33 * s0,
            (2, 3): -a02 * s4 + a12 * s2 - a23 * s0,
            (3, 3): a02 * s3 - a12 * s1 + a22 * s0,
            "c0": c0}


def _sym4_mul(b, v):
    """``B v`` for a symmetric 4x4 ``B`` given by its entries (i <= j)."""
    def e(i, j):
        return b[(i, j) if i <= j else (j, i)]
    return [e(i, 0) * v[0] + e(i, 1) * v[1] + e(i, 2) * v[2] + e(i, 3) * v[3]
            for i in range(4)]


def _dlt_eig(m):
    """Unit eigenvector of the smallest eigenvalue of symmetric PSD 4x4 matrices (entries
    ``m[i, j]``, i <= j, arrays (n,)), and ``l1 l2 l3 / (tr / 3)^3`` of the other three
    eigenvalues (a scale-free rank test).

    ``adj(M - mu I) = sum_i prod_{j != i} (l_j - mu) v_i v_i^T`` is dominated by the wanted
    ``v_4`` as ``mu`` approaches ``l_4``: start from the column of ``adj(M)`` with the largest
    diagonal entry (one step of inverse iteration from the best coordinate axis), then
    Rayleigh-quotient steps (cubic convergence) until the iterate no longer moves. The norm of
    the last product is ``prod_{j != 4} (l_j - l_4)``.
    """
    b = _sym4_adj(m)
    j = np.argmax(np.stack([b[i, i] for i in range(4)]), axis=0)
    v = [np.choose(j, [b[(i, c) if i <= c else (c, i)] for c in range(4)]) for i in range(4)]
    n = np.sqrt(sum(vi * vi for vi in v))
    v = [vi / np.where(n > 0, n, 1.0) for vi in v]

    def rqi(m, v):
        Mv = _sym4_mul(m, v)
        mu = sum(vi * mi for vi, mi in zip(v, Mv))
        y = _sym4_mul(_sym4_adj(m, mu), v)
        n = np.sqrt(sum(yi * yi for yi in y))
        y = [yi / np.where(n > 0, n, 1.0) for yi in y]             # n = 0: rank <= 2
        sgn = np.where(sum(yi * vi for yi, vi in zip(y, v)) < 0, -1.0, 1.0)
        y = [sgn * yi for yi in y]
        return y, mu, n, sum((yi - vi) ** 2 for yi, vi in zip(y, v))

    # RQI is cubic: once an iterate moves by e < 3e-6, the next is exact to e^3 ~ eps
    v, mu, p3, moved = rqi(m, v)
    v, mu, p3, moved = rqi(m, v)
    idx = np.nonzero(moved > 1e-11)[0]
    for _ in range(6):
        if idx.size == 0:
            break
        sub = {k: val[idx] for k, val in m.items()}
        y, mus, n, mv = rqi(sub, [vi[idx] for vi in v])
        for vi, yi in zip(v, y):
            vi[idx] = yi
        mu[idx], p3[idx] = mus, n
        idx = idx[mv > 1e-11]
    tr = m[0, 0] + m[1, 1] + m[2, 2] + m[3, 3] - mu
    return v, p3 / np.maximum((tr / 3) ** 3, 1e-300)


def variance_factor(X, Z, d, sigma=1.0, printed=False):
    """Estimated variance factor of a triangulation (note 10, (10.14)/(10.20), corrected).

    ``sigma0_sq = Omega / (2K - 3)`` with ``Omega = sum_k |d_k x (X - Z_k)|^2 / (s_k sigma_k)^2``,
    the squared sines of the angles between the observed rays and the directions to the estimate,
    weighted (book {eq}`tri-eq-variance-factor`).

    ``printed=True`` evaluates the note's (10.20) as printed: ``Omega = sum_k (d_k^T (X - Z_k) /
    |X - Z_k|)^2`` (cosines, no weights), kept to show that it is wrong.
    """
    Z, d, sig, _ = _rays(Z, d, sigma)
    K = Z.shape[-2]
    u, s = directions_to(X, Z)
    if printed:
        omega = np.sum(_dot(d, u) ** 2, axis=-1)
    else:
        omega = np.sum(_norm2(_cross(d, u)) / sig**2, axis=-1)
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
    size : int or tuple
        Leading sample shape, e.g. ``(M,)`` for M Monte Carlo samples.

    Returns
    -------
    ndarray ``(*size, ..., K, 3)``
    """
    check_rng(rng)
    u, _ = directions_to(X, Z)
    sig = _sigmas(sigma, u.shape[-2])
    size = _size(size)
    J = tangent_basis(u)
    e = rng.standard_normal(size + u.shape[:-1] + (2,))
    t = np.einsum("...kia,...ka->...ki", J, e) * sig[..., None]
    a = np.sqrt(np.sum(t * t, axis=-1, keepdims=True))
    sinc = np.where(a > 0, np.sin(a) / np.where(a > 0, a, 1.0), 1.0)
    return np.cos(a) * u + sinc * t


def _size(size):
    sz = (size,) if np.ndim(size) == 0 and not isinstance(size, tuple) else tuple(size)
    return tuple(check_integer(n, "size", minimum=0) for n in sz)


# ----------------------------------------------------------------------------------------------
# calibrated pinhole cameras with image-coordinate noise


def _cameras(calibration, R, Z):
    """Checked calibration (..., T, 3, 3) or (3, 3), rotations, centres; returns H = K R."""
    Z = _centers(Z, 1)
    R = check_rotation(R, "R")
    cal = _calibration(calibration)
    if R.ndim < 3 or R.shape[-3] != Z.shape[-2]:
        raise ShapeError(f"R must have shape (..., {Z.shape[-2]}, 3, 3) to match Z {Z.shape}, "
                         f"got {R.shape}")
    H = cal @ R
    check_batch(R=(R, 3), Z=(Z, 2), calibration=(cal, 3 if cal.ndim > 2 else 2))
    return H, Z


def _project(Xc, H, Zc):
    """Camera coordinates ``p = H (X - Z)`` and pixels ``p[:2] / p[2]``."""
    p = np.einsum("...kij,...kj->...ki", H, Xc[..., None, :] - Zc)
    return p, p[..., :2] / p[..., 2:]


def pinhole_project(X, calibration, R, Z):
    """Image coordinates of points in pinhole cameras: ``x' = pi(K R (X - Z))`` [pixels].

    The camera looks along the third axis of its system (points in front have positive depth);
    ``R`` rotates the scene into the camera system, ``K`` (``calibration``) is
    ``[[fx, s, x0], [0, fy, y0], [0, 0, 1]]``, ``pi([a, b, c]) = [a / c, b / c]``
    (the ``P = K R [I | -Z]`` of note 9, (9.4), and note 10, (10.2); GTSAM's
    ``PinholeCameraCal3_S2`` with pose ``(R^T, Z)``).

    Parameters
    ----------
    X : ndarray (..., 3)
    calibration : ndarray (3, 3) or (..., T, 3, 3)
    R : ndarray (..., T, 3, 3)
    Z : ndarray (..., T, 3)

    Returns
    -------
    ndarray (..., T, 2)

    Raises
    ------
    DegenerateGeometryError
        If the point is not in front of a camera.
    """
    X = check_vectors(X, 3, "X")
    H, Z = _cameras(calibration, R, Z)
    check_batch(X=(X, 1), Z=(Z, 2))
    c = _shift(Z)
    p, x = _project(X - c, H, Z - c[..., None, :])
    _front(p[..., 2], "the cameras")
    return x


def image_directions(calibration, R, x, jacobian=False):
    """Scene directions of image points, ``d = N(R^T K^{-1} [x'; 1])`` (note 10, (10.3)).

    With ``jacobian=True`` also ``dd/dx'`` (..., T, 3, 2) ``= (I - d d^T) R^T K^{-1}[:, :2] /
    |R^T K^{-1} [x'; 1]|``: the calibration maps image-coordinate noise ``Sigma_x'x'`` into the
    direction covariance ``G Sigma_x'x' G^T`` (rank 2, across the ray), the link between the
    two noise models of the book (for isotropic pixel noise ``sigma`` the two principal
    standard deviations of the direction are ``sigma cos^2(theta) / f`` radially and
    ``sigma cos(theta) / f`` tangentially at the off-axis angle ``theta``, book
    {eq}`tri-eq-pixel-angle`).

    Parameters
    ----------
    calibration : ndarray (3, 3) or (..., T, 3, 3)
    R : ndarray (..., T, 3, 3)
    x : ndarray (..., T, 2)
        Image coordinates [pixels].

    Returns
    -------
    d : ndarray (..., T, 3)
    G : ndarray (..., T, 3, 2)
        Only with ``jacobian=True``.
    """
    R = check_rotation(R, "R")
    cal = _calibration(calibration)
    x = check_vectors(x, 2, "x")
    check_batch(R=(R, 2), x=(x, 1))
    Kinv = np.linalg.inv(cal)
    B = _mT(R) @ Kinv                                              # (..., T, 3, 3)
    v = np.einsum("...ij,...j->...i", B[..., :2], x) + B[..., 2]
    n = np.sqrt(np.sum(v * v, axis=-1))
    d = v / n[..., None]
    if not jacobian:
        return d
    P = np.eye(3) - d[..., :, None] * d[..., None, :]
    return d, P @ B[..., :2] / n[..., None, None]


def _pinhole_normal(Xc, H, Zc, w):
    """Normal matrix, gradient and Omega of the reprojection error, and the depths."""
    p, pi = _project(Xc, H, Zc)
    z = p[..., 2]
    A = (H[..., :2, :] - pi[..., :, None] * H[..., 2:3, :]) / z[..., None, None]  # (..., T, 2, 3)
    wA = w[..., None, None] * A
    N = np.einsum("...tai,...taj->...ij", wA, A)
    return N, A, pi, z


def pinhole_covariance(X, calibration, R, Z, sigma_x=1.0):
    """Covariance of a point from pinhole cameras with isotropic image-coordinate noise.

    ``(sum_t A_t^T A_t / sigma_t^2)^{-1}`` with the Jacobian ``A_t = d pi(K R_t (X - Z_t)) /
    dX`` (2x3) of :func:`pinhole_project`; note 9's (9.6)/(9.7) for any camera orientation and
    calibration (book {eq}`tri-eq-pinhole-normal`). It is the marginal covariance that
    ``gtsam.Marginals`` gives for the point in a graph of ``TriangulationFactorCal3_S2``.

    Parameters
    ----------
    X : ndarray (..., 3)
    calibration : ndarray (3, 3) or (..., T, 3, 3)
    R : ndarray (..., T, 3, 3)
    Z : ndarray (..., T, 3)
    sigma_x : float or ndarray (..., T)
        Standard deviation of each image coordinate [pixels].

    Returns
    -------
    ndarray (..., 3, 3)
    """
    X = check_vectors(X, 3, "X")
    H, Z = _cameras(calibration, R, Z)
    sig = _sigmas(sigma_x, Z.shape[-2], "sigma_x")
    check_batch(X=(X, 1), Z=(Z, 2), sigma_x=(sig, 1))
    c = _shift(Z)
    N, _, _, z = _pinhole_normal(X - c, H, Z - c[..., None, :], 1.0 / sig**2)
    _front(z, "the cameras")
    return _spd3(N, "the normal matrix of the image coordinates")


def triangulate_pinhole(calibration, R, Z, x, sigma_x=1.0, x0=None, tol=1e-10, maxiter=20):
    """Maximum-likelihood triangulation from image coordinates of pinhole cameras.

    Minimizes the reprojection error ``Omega = sum_t |x'_t - pi(K R_t (X - Z_t))|^2 /
    sigma_t^2`` by Gauss-Newton on the 3x3 normal equations (for all points at once, in
    coordinates centred on the projection centres), starting from :func:`triangulate_dlt`.
    ``cov_x`` is :func:`pinhole_covariance` at the estimate (the inverse normal matrix; what
    ``gtsam.Marginals`` returns), ``sigma0_sq = Omega / (2T - 3)``. The cost is GTSAM's for
    ``triangulatePoint3`` with ``optimize=True``.

    Parameters
    ----------
    calibration : ndarray (3, 3) or (..., T, 3, 3)
    R : ndarray (..., T, 3, 3)
    Z : ndarray (..., T, 3)
    x : ndarray (..., T, 2)
        Observed image coordinates [pixels].
    sigma_x : float or ndarray (..., T)
        Standard deviation of each image coordinate [pixels].
    x0 : ndarray (..., 3), optional
        Approximate point (default: the DLT solution).
    tol : float
        Stop when every correction is below ``tol`` times its standard deviation (or below the
        precision of the coordinates, or stagnates below 1e-6 standard deviations).
    maxiter : int

    Returns
    -------
    pcvnotes.ghm.GHMResult
        ``x`` (..., 3), ``cov_x``, ``sigma0_sq``, ``redundancy`` 2T - 3, fitted image
        coordinates ``y`` (..., T, 2) and residuals ``v = y - x'``, ``omega``, ``iterations``.

    Raises
    ------
    InsufficientDataError, DegenerateGeometryError, ConvergenceError
    """
    H, Z = _cameras(calibration, R, Z)
    T = Z.shape[-2]
    if T < 2:
        raise InsufficientDataError(f"triangulation needs at least 2 images, got {T}")
    x = check_matrices(x, (T, 2), "x")
    if x.shape[-2] != T:
        raise ShapeError(f"x must have shape (..., {T}, 2) to match Z {Z.shape}, got {x.shape}")
    sig = _sigmas(sigma_x, T, "sigma_x")
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    batch = check_batch(Z=(Z, 2), x=(x, 2), sigma_x=(sig, 1), H=(H, 3))
    c = _shift(Z)
    Zc = Z - c[..., None, :]
    if x0 is None:                                                 # DLT in centred coordinates
        P = np.concatenate([H, -np.einsum("...kij,...kj->...ki", H, Zc)[..., None]], -1)
        X0 = triangulate_dlt(P, np.concatenate([x, np.ones(x.shape[:-1] + (1,))], -1))
    else:
        X0 = check_vectors(x0, 3, "x0") - c
        batch = check_batch(Z=(Z, 2), x=(x, 2), sigma_x=(sig, 1), H=(H, 3), x0=(X0, 1))
    X0 = np.broadcast_to(X0, batch + (3,))
    w = 1.0 / sig**2

    def kernel(Hk, Zk, xk, wk, X):
        scale = np.max(np.abs(Zk), axis=(-2, -1)) + np.max(np.abs(X), axis=-1)
        floor = 64 * _EPS * scale[..., None]
        it, done, prev, conv = 0, False, None, None
        while not done and it < maxiter:
            N, A, pi, _ = _pinhole_normal(X, Hk, Zk, wk)
            Ninv = _spd3(N, "the normal matrix of the image coordinates")
            g = np.einsum("...t,...tai,...ta->...i", wk, A, xk - pi)
            dX = np.einsum("...ij,...j->...i", Ninv, g)
            X = X + dX
            it += 1
            sd = np.sqrt(np.diagonal(Ninv, axis1=-2, axis2=-1))
            step = np.max(np.where(np.abs(dX) <= floor, 0.0, np.abs(dX) / sd), axis=-1)
            done, prev, conv = _converged(step, prev, tol, conv)
        N, _, pi, z = _pinhole_normal(X, Hk, Zk, wk)
        omega = np.sum(wk * np.sum((pi - xk) ** 2, axis=-1), axis=-1)
        return (X, _spd3(N, "the normal matrix of the image coordinates"), omega, pi, z, it,
                0.0 if done else 1.0)

    X, cov, omega, pi, z, it, failed = _blocks(
        batch, [(H, 3), (Zc, 2), (x, 2), (w, 1), (X0, 1)], kernel)
    R_ = 2 * T - 3
    res = ghm.GHMResult(x=X + c, cov_x=cov, sigma0_sq=omega / R_, redundancy=R_, y=pi,
                        v=pi - x, omega=omega, iterations=int(it), converged=not failed)
    if failed:
        raise ConvergenceError(f"pinhole triangulation did not converge in {maxiter} "
                               "iterations (the last iterate is in .result)", result=res)
    _front(z, "the cameras")
    return res


# ----------------------------------------------------------------------------------------------
# correlated directions from least-squares matching (note 10, Sect. 10.6)


def matching_covariance(K, sigma_x0, sigma_p):
    """Covariance factor of K matched points, ``sigma_x0^2 J_K + sigma_p^2 (I_K - J_K / K)``.

    The K x K factor of (10.25) (``Sigma_xx = matching_covariance(...) (x) I_2``): a common
    detection error of standard deviation ``sigma_x0`` plus parallaxes from least-squares
    matching with covariance ``(I_K - J_K / K) sigma_p^2`` (10.22)-(10.24), ``J_K = 1 1^T``;
    also (10.28), the covariance of the lateral ray displacements (book {eq}`tri-eq-wdd`).
    """
    K = check_integer(K, "K", minimum=2)
    s0 = check_positive(sigma_x0, "sigma_x0")
    sp = check_positive(sigma_p, "sigma_p")
    J = np.ones((K, K))
    return s0**2 * J + sp**2 * (np.eye(K) - J / K)


def matching_weights(K, sigma_x0, sigma_p):
    """Inverse of :func:`matching_covariance` in closed form (note 10, (10.30)).

    ``W_dd = I_K / sigma_p^2 - (K sigma_x0^2 - sigma_p^2) / (K^2 sigma_p^2 sigma_x0^2) J_K``
    (book {eq}`tri-eq-wdd`).
    """
    K = check_integer(K, "K", minimum=2)
    s0 = check_positive(sigma_x0, "sigma_x0")
    sp = check_positive(sigma_p, "sigma_p")
    return (np.eye(K) / sp**2
            - (K * s0**2 - sp**2) / (K**2 * sp**2 * s0**2) * np.ones((K, K)))


def simulate_matching(K, sigma_x0, sigma_p, rng, size=()):
    """Errors of K matched image points: detection plus parallaxes (note 10, (10.22)-(10.24)).

    ``Delta x_k = Delta x_0 + Delta p_k`` with a common ``Delta x_0 ~ N(0, sigma_x0^2 I_2)`` and
    parallaxes ``Delta p_k = e_k - mean(e)``, ``e_k ~ N(0, sigma_p^2 I_2)`` independent: the
    parallaxes sum to zero ("the mean coordinate derived from the parallaxes is 0") and have
    the covariance ``(I_K - J_K / K) (x) sigma_p^2 I_2`` of (10.23).

    Returns
    -------
    ndarray ``(*size, K, 2)``
    """
    check_rng(rng)
    K = check_integer(K, "K", minimum=2)
    s0 = check_positive(sigma_x0, "sigma_x0")
    sp = check_positive(sigma_p, "sigma_p")
    size = _size(size)
    x0 = s0 * rng.standard_normal(size + (1, 2))
    e = sp * rng.standard_normal(size + (K, 2))
    return x0 + e - e.mean(axis=-2, keepdims=True)


def _ray_covariance(cov_dd, K):
    cov = check_covariance(cov_dd, K, "cov_dd")
    if cov.ndim != 2:
        raise ShapeError(f"cov_dd must be one K x K matrix ({K} x {K}), got {cov.shape}")
    return cov


def _patch_basis(u, normal):
    """Basis (..., 3, 2) of the patch plane perpendicular to ``normal`` (default: the mean
    viewing direction)."""
    n = _unit(np.sum(u, axis=-2)) if normal is None else unit(normal, "normal")
    return tangent_basis(n)


def simulate_correlated_directions(X, Z, cov_dd, rng, size=(), normal=None):
    """Directions aimed at correlated displacements of the point (note 10, Sect. 10.6.2).

    Ray ``k`` passes through ``X + delta_k`` with ``delta_k = B eta_k`` in the plane of a
    fronto-parallel surface patch (``B`` an orthonormal basis of the plane perpendicular to
    ``normal``, by default the mean viewing direction) and ``eta ~ N(0, cov_dd (x) I_2)``: the
    lateral displacements of the K rays at the point are correlated as ``cov_dd`` (K x K, in
    units of length), e.g. ``(Z / c)^2`` :func:`matching_covariance` for nadir images at height
    ``Z`` with principal distance ``c`` (10.27)-(10.28).

    Returns
    -------
    ndarray ``(*size, ..., K, 3)``
    """
    check_rng(rng)
    u, _ = directions_to(X, Z)
    K = u.shape[-2]
    cov = _ray_covariance(cov_dd, K)
    size = _size(size)
    B = _patch_basis(u, normal)
    L = np.linalg.cholesky(cov)
    eta = np.einsum("kl,...la->...ka", L, rng.standard_normal(size + u.shape[:-2] + (K, 2)))
    delta = np.einsum("...ia,...ka->...ki", B, eta)
    X = check_vectors(X, 3, "X")
    return unit(X[..., None, :] + delta - Z)


def _correlated_normal(d, W):
    """``N = sum_kl w_kl S(d_k)^T S(d_l) = tr(W D D^T) I - D^T W D`` (D rows d_k)."""
    C = np.einsum("...ki,...li->...kl", d, d)
    N = -np.einsum("...ki,kl,...lj->...ij", d, W, d)
    tr = np.sum(W * C, axis=(-2, -1))
    for i in range(3):
        N[..., i, i] += tr
    return N


def triangulate_correlated(Z, d, cov_dd):
    """Triangulation from directions with correlated lateral errors (note 10, (10.34), corrected).

    ``X = N^{-1} n`` with ``N = sum_kl w_kl S(d_k)^T S(d_l)`` and ``n = sum_kl w_kl S(d_k)^T
    S(d_l) Z_l``, ``[w_kl] = cov_dd^{-1}`` (10.30): the weighted least-squares point for the
    ray residuals ``e_k = d_k x (X - Z_k)`` with the weight ``W_dd (x) I_3``. (10.33) prints
    ``w_kl S(d_k) S(d_l)``, which has the wrong sign (book {ref}`tri-sec-correlated`). With a
    diagonal ``cov_dd`` it is :func:`triangulate_midpoint` with ``w_k = 1 / cov_dd,kk``.

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    cov_dd : ndarray (K, K)
        Covariance of the lateral displacements of the rays at the point [units of length^2],
        e.g. from :func:`matching_covariance`.

    Returns
    -------
    ndarray (..., 3)
    """
    Z, d, _, batch = _rays(Z, d)
    W = np.linalg.inv(_ray_covariance(cov_dd, Z.shape[-2]))
    W = 0.5 * (W + W.T)
    c = _shift(Z)

    def kernel(Zc, dd):
        N = _correlated_normal(dd, W)
        C = np.einsum("...ki,...li->...kl", dd, dd)
        DZ = np.einsum("...ki,...li->...kl", dd, Zc)              # d_k . Z_l
        n = (np.einsum("...kl,...li->...i", W * C, Zc)
             - np.einsum("...kl,...li->...i", W * DZ, dd))
        X = np.einsum("...ij,...j->...i", _spd3(N, "the normal matrix (10.34)"), n)
        front = _dot(dd, X[..., None, :] - Zc)
        m = _batch_size((Zc, 2), (dd, 2))
        return np.broadcast_to(X, (m, 3)), np.broadcast_to(front, (m,) + front.shape[-1:])

    X, front = _blocks(batch, [(Z - c[..., None, :], 2), (d, 2)], kernel)
    _front(front)
    return X + c


def correlated_covariance(X, Z, cov_dd, normal=None, naive=False):
    """First-order covariance of :func:`triangulate_correlated` under correlated ray errors.

    For rays aimed at ``X + delta_k`` (:func:`simulate_correlated_directions`, ``delta_k`` in
    the patch plane with basis ``B``) the estimate is ``X + N^{-1} sum_l G_l delta_l`` with
    ``G_l = sum_k w_kl S(d_k)^T S(d_l)``, so

    ``Sigma = N^{-1} (sum_lm Sigma_dd,lm G_l B B^T G_m^T) N^{-1}``

    (book {eq}`tri-eq-corr-cov`). ``naive=True`` returns ``N^{-1}``, the covariance by analogy
    with (10.19), which holds only in the limit of parallel rays, where all ``S(d_k)`` agree.

    Parameters
    ----------
    X : ndarray (..., 3)
    Z : ndarray (..., K, 3)
    cov_dd : ndarray (K, K)
    normal : ndarray (3,), optional
        Normal of the surface patch (default: the mean viewing direction).
    naive : bool

    Returns
    -------
    ndarray (..., 3, 3)
    """
    u, _ = directions_to(X, Z)
    cov = _ray_covariance(cov_dd, u.shape[-2])
    W = np.linalg.inv(cov)
    W = 0.5 * (W + W.T)
    Ninv = _spd3(_correlated_normal(u, W), "the normal matrix (10.34)")
    if naive:
        return Ninv
    B = _patch_basis(u, normal)
    C = np.einsum("...ki,...li->...kl", u, u)
    a = np.sum(W * C, axis=-2)                                     # sum_k w_kl (d_k . d_l)
    m = np.einsum("kl,...ki->...li", W, u)                         # sum_k w_kl d_k
    G = a[..., :, None, None] * np.eye(3) - u[..., :, :, None] * m[..., :, None, :]
    F = np.einsum("...lij,...ja->...lia", G, B)
    Q = np.einsum("lm,...lia,...mja->...ij", cov, F, F)
    return Ninv @ Q @ Ninv


# ----------------------------------------------------------------------------------------------
# note 9: nadir cameras, configurations, rules of thumb


def nadir_covariance(X, Z, c=1.0, sigma_x=1.0):
    """Covariance of a point from nadir perspective cameras with image-coordinate noise (note 9).

    Cameras with ``R = I`` and principal distance ``c`` at ``Z_t`` observe
    ``x'_t = c [X - X_t, Y - Y_t] / (Z - Z_t)`` ((9.4)/(9.5), corrected: the note swaps the
    coordinates), each coordinate with standard deviation ``sigma_x``. Returns ``N^{-1}`` with
    ``N = sum_t A_t^T A_t / sigma_x^2`` and the Jacobian (9.6), generalized to any point
    (book {eq}`tri-eq-nadir-jacobian`). It equals :func:`pinhole_covariance` of cameras looking
    down, ``R = diag(1, -1, -1)``, ``K = diag(c, c, 1)``.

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
    c = check_positive(c, "c")
    sigma_x = check_positive(sigma_x, "sigma_x")
    check_batch(X=(X, 1), Z=(Z, 2))
    D = X[..., None, :] - Z                                        # (..., T, 3)
    h = D[..., 2]
    if np.any(np.abs(h) <= 1e-12 * np.max(np.abs(D), axis=-1)):
        raise DegenerateGeometryError("the point lies in the height of a projection centre")
    zero = np.zeros_like(h)
    A = c * np.stack([np.stack([1 / h, zero, -D[..., 0] / h**2], -1),
                      np.stack([zero, 1 / h, -D[..., 1] / h**2], -1)], -2)   # (..., T, 2, 3)
    N = np.einsum("...tai,...taj->...ij", A, A) / sigma_x**2
    return _spd3(N, "the normal matrix of the nadir cameras")


def line_centers(T, B, Z):
    """T centres on a line in X direction with spacing B at height Z, centred (note 9, (9.15))."""
    T = check_integer(T, "T", minimum=2)
    B = check_positive(B, "B")
    Z = check_positive(Z, "Z")
    t = np.arange(1, T + 1)
    X = (t - (T + 1) / 2) * B
    return np.stack([X, np.zeros(T), np.full(T, float(Z))], -1)


def grid_centers(N, B, Z, M=None, B_Y=None):
    """Centres on a grid at height Z, centred (note 9, (9.23), corrected).

    ``M`` columns in X with spacing ``B`` and ``N`` rows in Y with spacing ``B_Y``:
    ``X_m = (m - (M + 1)/2) B``, ``Y_n = (n - (N + 1)/2) B_Y`` (the note's (9.23) writes
    ``(M + 1)/2`` for Y too). Default ``M = N``, ``B_Y = B``: ``T = N^2`` centres on a square
    grid. Returns (M N, 3), X varying slowest.
    """
    N = check_integer(N, "N", minimum=1)
    M = N if M is None else check_integer(M, "M", minimum=1)
    if M * N < 2:
        raise InsufficientDataError("a grid configuration needs at least 2 cameras")
    B = check_positive(B, "B")
    B_Y = B if B_Y is None else check_positive(B_Y, "B_Y")
    Z = check_positive(Z, "Z")
    gx = (np.arange(1, M + 1) - (M + 1) / 2) * B
    gy = (np.arange(1, N + 1) - (N + 1) / 2) * B_Y
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), np.full(M * N, float(Z))], -1)


def cap_centers(T, delta, Z):
    """T centres evenly spread on a spherical cap of radius Z and angular diameter delta.

    The cap is centred on the +Z axis around the origin (the point); an equal-area Fibonacci
    spiral: ``cos phi_t`` uniform in ``[cos(delta/2), 1]`` and golden-angle azimuths (the
    evenly distributed centres of note 9, Sect. 9.5.3). ``delta = 2 pi`` covers the full sphere
    (omnidirectional configuration).
    """
    T = check_integer(T, "T", minimum=2)
    delta = check_positive(delta, "delta")
    Z = check_positive(Z, "Z")
    if not delta <= 2 * np.pi:
        raise InvalidValueError(f"delta must lie in (0, 2 pi], got {delta}")
    cz = 1 - (np.arange(T) + 0.5) / T * (1 - np.cos(delta / 2))
    lam = np.arange(T) * np.pi * (3 - np.sqrt(5))
    sz = np.sqrt(1 - cz**2)
    return Z * np.stack([np.cos(lam) * sz, np.sin(lam) * sz, cz], -1)


def _count(T, name="T", minimum=1.0):
    """Numbers of cameras (scalar or array, real for the large-T forms), at least ``minimum``."""
    T = check_positive(T, name)
    if np.any(np.asarray(T) < minimum):
        raise InvalidValueError(f"{name} must be at least {minimum:g}, got {np.min(T):g}")
    return T


def rule_lateral(T, Z, sigma):
    """Lateral standard deviation ``Z sigma / sqrt(T)`` (note 9, (9.14)); sigma = sigma_x'/c."""
    T = _count(T)
    return check_positive(Z, "Z") * check_positive(sigma, "sigma") / np.sqrt(T)


def rule_depth(S, T, Z, sigma):
    """Depth standard deviation ``Z^2 sigma / (S sqrt(T))`` (note 9, (9.14)).

    ``S`` is the RMS distance of the centres from their centroid (9.12); sigma = sigma_x'/c.
    """
    S = check_positive(S, "S")
    T = _count(T)
    Z = check_positive(Z, "Z")
    return Z**2 * check_positive(sigma, "sigma") / (S * np.sqrt(T))


def _base(B, D, T, diagonal):
    if (B is None) == (D is None):
        raise InvalidValueError("give exactly one of B (spacing) and D (extent)")
    if B is not None:
        return check_positive(B, "B")
    return check_positive(D, "D") / diagonal(T)


def rule_depth_line(T, Z, sigma, B=None, D=None, large_T=False):
    """Depth standard deviation for T centres on a line (note 9, (9.17), (9.18), (9.21), (9.22)).

    Give the spacing ``B`` or the extent ``D = (T - 1) B``. Exact (for nadir cameras, point
    below the centroid): ``sqrt(12 / (T (T^2 - 1))) Z^2 sigma / B``; for large T
    ``sqrt(12) / T^{3/2} Z^2 sigma / B`` = ``sqrt(12 / T) Z^2 sigma / D``.
    """
    T = _count(T, minimum=2)
    Z = check_positive(Z, "Z")
    sigma = check_positive(sigma, "sigma")
    B = _base(B, D, T, lambda t: t - 1)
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
    T = _count(T, minimum=4)
    Z = check_positive(Z, "Z")
    sigma = check_positive(sigma, "sigma")
    r = np.sqrt(T)
    if printed:
        if D is None or B is not None:
            raise InvalidValueError("the printed (9.30) is a formula in D: give D, not B")
        D = check_positive(D, "D")
        return np.sqrt(12 * (r - 1) / (T - 1)) * Z**2 * sigma / D
    B = _base(B, D, T, lambda t: np.sqrt(2.0) * (np.sqrt(t) - 1))
    if large_T:
        return np.sqrt(6.0) / T * Z**2 * sigma / B
    return np.sqrt(6.0 / (T * (T - 1))) * Z**2 * sigma / B


def rule_depth_rectangle(M, N, Z, sigma, B_X, B_Y):
    """Depth standard deviation for T = M N centres on a rectangular grid (note 9, (9.24)).

    ``S^2 = ((M^2 - 1) B_X^2 + (N^2 - 1) B_Y^2) / 12`` (9.24) in the rule (9.14):
    ``sigma_W = Z^2 sigma / (S sqrt(M N))`` (book {eq}`tri-eq-rectangle`); the square grid
    (9.26) is ``M = N``, ``B_X = B_Y``, the line (9.17) ``N = 1``.
    """
    M = _count(M, "M")
    N = _count(N, "N")
    Z = check_positive(Z, "Z")
    sigma = check_positive(sigma, "sigma")
    S2 = ((M**2 - 1) * check_positive(B_X, "B_X") ** 2
          + (N**2 - 1) * check_positive(B_Y, "B_Y") ** 2) / 12
    if np.any(S2 <= 0):
        raise InsufficientDataError("a single camera (M = N = 1) has no spread")
    return Z**2 * sigma / np.sqrt(S2 * M * N)


def rule_depth_cap(T, Z, delta, sigma, small_delta=False, printed=False):
    """Depth standard deviation for T centres evenly on a spherical cap (note 9, (9.37), (9.38)).

    ``sqrt(3 / (T (2 - c - c^2))) Z sigma_alpha`` with ``c = cos(delta/2)`` (book
    {eq}`tri-eq-cap`); the note's (9.3)/(9.37) lack the square root over ``2 - c - c^2``
    (returned with ``printed=True``). For small delta: ``sqrt(8 / T) Z sigma / delta`` (9.38).
    """
    T = _count(T)
    Z = check_positive(Z, "Z")
    sigma = check_positive(sigma, "sigma")
    delta = check_positive(delta, "delta")
    if np.any(np.asarray(delta) > 2 * np.pi):
        raise InvalidValueError("delta must lie in (0, 2 pi]")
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
    T = _count(T)
    Z = check_positive(Z, "Z")
    sigma = check_positive(sigma, "sigma")
    delta = check_positive(delta, "delta")
    if np.any(np.asarray(delta) > 2 * np.pi):
        raise InvalidValueError("delta must lie in (0, 2 pi]")
    c = np.cos(np.asarray(delta) / 2)
    return np.sqrt(6.0 / (T * (4 + c + c**2))) * Z * sigma


def rule_depth_binocular(D, b, sigma_delta=None, sigma_p=None, alpha=None, W=None):
    """Distance precision of a binocular pair with small parallactic angle (note 10, Sect. 10.7).

    ``sigma_D = sqrt(2) D^2 / b sigma_delta`` (10.39) for directional precision ``sigma_delta``
    [rad] of each ray, or ``D^2 / b (alpha / W) sigma_p`` (10.41) for a parallax precision
    ``sigma_p`` [pixel] of a camera with angular range ``alpha`` over ``W`` pixels.
    """
    D = check_positive(D, "D")
    b = check_positive(b, "b")
    if sigma_delta is not None:
        if any(v is not None for v in (sigma_p, alpha, W)):
            raise InvalidValueError("give sigma_delta, or sigma_p with alpha and W, not both")
        return np.sqrt(2.0) * D**2 / b * check_positive(sigma_delta, "sigma_delta")
    if any(v is None for v in (sigma_p, alpha, W)):
        raise InvalidValueError("give sigma_delta, or sigma_p with alpha and W")
    return (D**2 / b * check_positive(alpha, "alpha") / check_positive(W, "W")
            * check_positive(sigma_p, "sigma_p"))


def rule_inverse_depth_binocular(b, sigma_p, alpha, W):
    """Precision of the inverse depth, ``(1/b) (alpha/W) sigma_p`` (note 10, (10.43))."""
    return (check_positive(alpha, "alpha") / (check_positive(W, "W") * check_positive(b, "b"))
            * check_positive(sigma_p, "sigma_p"))


def matching_precision(b, sigma_s, alpha, W):
    """Matching (parallax) precision from the inverse-depth precision (note 10, (10.44)).

    ``sigma_p = b (W / alpha) sigma_s`` [pixel], the inverse of (10.43): the parallax precision
    a binocular omnidirectional camera with base ``b``, angular range ``alpha`` over ``W``
    pixels must reach for an inverse-depth precision ``sigma_s``.
    """
    return (check_positive(b, "b") * check_positive(W, "W") / check_positive(alpha, "alpha")
            * check_positive(sigma_s, "sigma_s"))


# ----------------------------------------------------------------------------------------------
# GTSAM as the reference peer (a loop over points; imported lazily)


def _gtsam():
    return import_gtsam("this reference")


def _common_sigma(sig, name):
    s = np.asarray(sig, dtype=float)
    if s.size and np.ptp(s) > 1e-12 * np.max(s):
        raise InvalidValueError(f"{name}: the GTSAM reference takes one isotropic noise model "
                                "for all observations of a point; give a scalar")
    return float(s.ravel()[0])


def gtsam_triangulate(Z, d, sigma=1.0, converge=False, marginals=True):
    """GTSAM's triangulation of directions, point by point (the reference peer of the book).

    For each point: ``gtsam.triangulatePoint3`` with ``SphericalCamera`` s at ``Z_k`` (identity
    rotations), the directions as ``Unit3`` measurements, ``optimize=True`` and an isotropic
    noise model ``sigma`` [rad] (GTSAM's cost is that of :func:`triangulate_ml`). With
    ``converge=True`` the estimate is then refined by ``gtsam.GaussNewtonOptimizer`` to
    convergence (``triangulatePoint3`` stops when the error decreases by less than its
    ``absoluteErrorTol = 1``). With ``marginals=True`` the covariance is ``gtsam.Marginals`` of
    the point in a factor graph of ``GeneralSFMFactorSphericalCamera`` s with the cameras fixed
    (``NonlinearEqualitySphericalCamera``), at the estimate.

    Parameters
    ----------
    Z, d : ndarray (..., K, 3)
    sigma : float
    converge, marginals : bool

    Returns
    -------
    X : ndarray (..., 3)
    cov : ndarray (..., 3, 3)
        Only with ``marginals=True``.

    Raises
    ------
    MissingDependencyError
        If GTSAM is not installed.
    """
    gtsam = _gtsam()
    Z, d, sig, batch = _rays(Z, d, sigma)
    s = _common_sigma(sig, "sigma")
    K = Z.shape[-2]
    n = int(np.prod(batch, dtype=np.int64))
    Zf = np.broadcast_to(Z, batch + (K, 3)).reshape(n, K, 3)
    df = np.broadcast_to(d, batch + (K, 3)).reshape(n, K, 3)
    model = gtsam.noiseModel.Isotropic.Sigma(2, s)
    X = np.empty((n, 3))
    C = np.empty((n, 3, 3))
    for i in range(n):
        cams = gtsam.CameraSetSpherical()
        for k in range(K):
            cams.append(gtsam.SphericalCamera(gtsam.Pose3(gtsam.Rot3(), Zf[i, k])))
        meas = [gtsam.Unit3(df[i, k]) for k in range(K)]
        X[i] = gtsam.triangulatePoint3(cams, meas, 1e-9, True, model)
        if converge or marginals:
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for k in range(K):
                graph.add(gtsam.GeneralSFMFactorSphericalCamera(meas[k], model, k, K))
                graph.add(gtsam.NonlinearEqualitySphericalCamera(k, cams[k]))
                values.insert(k, cams[k])
            values.insert(K, X[i])
            if converge:
                values = _gtsam_converge(gtsam, graph, values)
                X[i] = values.atPoint3(K)
            if marginals:
                C[i] = gtsam.Marginals(graph, values).marginalCovariance(K)
    X = X.reshape(batch + (3,))
    return (X, C.reshape(batch + (3, 3))) if marginals else X


def _gtsam_converge(gtsam, graph, values):
    p = gtsam.GaussNewtonParams()
    p.setRelativeErrorTol(1e-15)
    p.setAbsoluteErrorTol(1e-30)
    p.setMaxIterations(50)
    return gtsam.GaussNewtonOptimizer(graph, values, p).optimize()


def gtsam_triangulate_pinhole(calibration, R, Z, x, sigma_x=1.0, converge=False,
                              marginals=True):
    """GTSAM's triangulation of image points of pinhole cameras, point by point.

    For each point: ``gtsam.triangulatePoint3`` with the poses ``(R_t^T, Z_t)``, the shared
    ``Cal3_S2`` of ``calibration``, ``optimize=True`` and an isotropic noise model
    ``sigma_x`` [pixel] (the cost of :func:`triangulate_pinhole`); ``converge`` as in
    :func:`gtsam_triangulate`. The covariance is ``gtsam.Marginals`` of the point in a graph
    of ``TriangulationFactorCal3_S2`` (the cameras are constants of the factors).

    Parameters
    ----------
    calibration : ndarray (3, 3)
    R : ndarray (T, 3, 3)
    Z : ndarray (T, 3)
    x : ndarray (..., T, 2)
    sigma_x : float

    Returns
    -------
    X : ndarray (..., 3)
    cov : ndarray (..., 3, 3)
        Only with ``marginals=True``.
    """
    gtsam = _gtsam()
    H, Z = _cameras(calibration, R, Z)
    cal = _calibration(calibration)
    R = check_rotation(R, "R")
    if cal.ndim != 2 or R.ndim != 3 or Z.ndim != 2:
        raise ShapeError("the GTSAM reference takes one calibration (3, 3) and fixed cameras "
                         "R (T, 3, 3), Z (T, 3); only x has batch axes")
    T = Z.shape[0]
    x = check_matrices(x, (T, 2), "x")
    s = _common_sigma(_sigmas(sigma_x, T, "sigma_x"), "sigma_x")
    batch = x.shape[:-2]
    n = int(np.prod(batch, dtype=np.int64))
    xf = x.reshape(n, T, 2)
    k = gtsam.Cal3_S2(cal[0, 0], cal[1, 1], cal[0, 1], cal[0, 2], cal[1, 2])
    poses = [gtsam.Pose3(gtsam.Rot3(R[t].T), Z[t]) for t in range(T)]
    cams = [gtsam.PinholeCameraCal3_S2(p, k) for p in poses]
    model = gtsam.noiseModel.Isotropic.Sigma(2, s)
    X = np.empty((n, 3))
    C = np.empty((n, 3, 3))
    for i in range(n):
        meas = [xf[i, t] for t in range(T)]
        X[i] = gtsam.triangulatePoint3(poses, k, meas, 1e-9, True, model)
        if converge or marginals:
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for t in range(T):
                graph.add(gtsam.TriangulationFactorCal3_S2(cams[t], meas[t], model, 0))
            values.insert(0, X[i])
            if converge:
                values = _gtsam_converge(gtsam, graph, values)
                X[i] = values.atPoint3(0)
            if marginals:
                C[i] = gtsam.Marginals(graph, values).marginalCovariance(0)
    X = X.reshape(batch + (3,))
    return (X, C.reshape(batch + (3, 3))) if marginals else X
