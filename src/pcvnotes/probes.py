"""Pose accuracy of marker-based tracking probes (Davis, Clarkson & Rolland 2003).

A tracking probe is a rigid set of ``K >= 3`` markers with known coordinates ``x_k`` in the probe
frame; the tracker measures them as ``y_k = R x_k + T`` in its own frame (paper (1), book
{eq}`probe-eq-model`). This module estimates ``(R, T)`` by least squares (absolute orientation,
paper Appendix A.1) and predicts how marker errors in both frames propagate to the pose and to any
point on the tool:

* :func:`absolute_orientation`: SVD solution with the det correction (paper (17)-(23)) or Horn's
  unit quaternion, optional per-marker weights, batched over many point sets.
* :func:`svd_perturbation`, :func:`rotation_perturbation`, :func:`first_order_pose`: the paper's
  first-order propagation dH (28), the antisymmetric ``A`` and ``B`` (59)-(60) (with the corrected
  left side of (60)), ``dR = e^A R e^-B R^T`` (12), ``dT`` (15), and the stable combination
  ``A - R B R^T`` that stays finite for repeated singular values.
* :func:`pose_covariance`: closed-form first-order covariance of the pose, as the sandwich
  ``N^-1 (sum J^T W Sigma W J) N^-1`` (Danilchenko & Fitzpatrick 2011) or from the Gauss-Markov
  model (:func:`pcvnotes.ghm.gauss_markov`).
* :func:`predict_pose_error`: the average marker error ``E`` (16), the pose covariance and the error
  at a target, by first-order propagation, Monte Carlo or the closed form.
* :func:`tre`: Fitzpatrick, West & Maurer (1998) target registration error.

Conventions: ``sigma`` values are standard deviations per coordinate axis (mm); a pose error is the
6-vector ``theta = (omega, dT)`` (rotation first, as in :mod:`pcvnotes.lie`) with
``R_err = exp(S(omega)) R`` and ``T_err = T + dT``, so a probe point ``r`` moves by
``e(r) = omega x (R r) + dT = [-S(R r), I] theta``.

Command line: ``python -m pcvnotes.probes LAYOUT.csv --sigma-probe MM --sigma-tracker MM
[--tip X,Y,Z]``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from .errors import (
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    PcvNotesError,
    ShapeError,
)
from .lie import procrustes_rotation, skew, so3_exp, so3_log, vee
from .stats import sample_gaussian
from .validation import check_finite, check_vectors

__all__ = [
    "absolute_orientation",
    "cross_covariance",
    "svd_rotation",
    "svd_perturbation",
    "rotation_perturbation",
    "first_order_pose",
    "mean_marker_error",
    "pose_error_vector",
    "marker_covariances",
    "pose_covariance",
    "point_error_covariance",
    "expected_norm",
    "PosePrediction",
    "predict_pose_error",
    "tre",
    "principal_axes",
    "read_layout",
    "main",
]

#: relative size of the second singular value of the centred markers below which a layout is
#: treated as collinear (a ratio of 1e-12 of the scatter matrix's eigenvalues)
COLLINEAR_RTOL = 1e-6
#: relative gap of squared singular values below which ``A`` and ``B`` are not defined
REPEATED_RTOL = 1e-9


# ----------------------------------------------------------------------------------------------
# absolute orientation (Appendix A.1)
# ----------------------------------------------------------------------------------------------


def _check_pairs(x, y):
    x = check_vectors(x, 3, "x")
    y = check_vectors(y, 3, "y")
    if x.ndim < 2 or y.ndim < 2:
        raise ShapeError("x and y must have shape (..., K, 3)")
    if x.shape[-2] != y.shape[-2]:
        raise ShapeError(f"x and y must have the same number of markers, got {x.shape} {y.shape}")
    if x.shape[-2] < 3:
        raise InsufficientDataError(
            f"absolute orientation needs K >= 3 markers, got K = {x.shape[-2]}"
        )
    return x, y


def _check_weights(weights, K):
    if weights is None:
        return np.ones(K)
    w = check_finite(weights, "weights")
    if w.ndim < 1 or w.shape[-1] != K:
        raise ShapeError(f"weights must have shape (..., {K}), got {w.shape}")
    if np.any(w < 0):
        raise ShapeError("weights must be non-negative")
    if np.any(w.sum(axis=-1) <= 0):
        raise ShapeError("weights must have a positive sum")
    return w


def _check_not_collinear(xc, sw, name):
    """Raise DegenerateGeometryError if the weighted centred points ``xc`` (..., K, 3) are
    coincident or collinear.

    Uses the scatter matrix ``M = sum w x~ x~^T`` with eigenvalues ``l1 >= l2 >= l3``: collinear
    means ``l2 = 0``. The second invariant ``c2 = l1 l2 + l1 l3 + l2 l3`` (sum of the principal
    2x2 minors) over ``tr(M)^2`` is about ``l2 / l1``; it is computed elementwise, much faster
    than a batched SVD, and resolves ratios down to about 1e-15.
    """
    y = sw[..., None] * xc
    M = np.swapaxes(y, -1, -2) @ y
    tr = np.trace(M, axis1=-2, axis2=-1)
    c2 = (M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] ** 2 + M[..., 0, 0] * M[..., 2, 2]
          - M[..., 0, 2] ** 2 + M[..., 1, 1] * M[..., 2, 2] - M[..., 1, 2] ** 2)
    bad = c2 <= COLLINEAR_RTOL**2 * tr**2
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[:5].tolist()
        kind = "coincident" if np.all(tr[bad] == 0) else "collinear"
        raise DegenerateGeometryError(
            f"the markers in {name} are {kind} (second over first eigenvalue of their scatter "
            f"matrix <= {COLLINEAR_RTOL**2:g}); the rotation about their line is undetermined. "
            f"Need >= 3 non-collinear markers (first bad sets: {idx})"
        )


def cross_covariance(x, y, weights=None):
    """Centroids and the cross-covariance matrix ``H = sum_k w_k x~_k y~_k^T`` (paper (18)-(20)).

    Parameters
    ----------
    x, y : array_like, shape (..., K, 3)
        Corresponding points in the probe and tracker frames.
    weights : array_like, shape (..., K), optional
        Non-negative weights; the centroids are weighted means.

    Returns
    -------
    H : ndarray (..., 3, 3)
    x_bar, y_bar : ndarray (..., 3)
    """
    x, y = _check_pairs(x, y)
    w = _check_weights(weights, x.shape[-2])
    wn = w / w.sum(axis=-1, keepdims=True)
    x_bar = np.einsum("...k,...ki->...i", wn, x)
    y_bar = np.einsum("...k,...ki->...i", wn, y)
    xc = x - x_bar[..., None, :]
    yc = y - y_bar[..., None, :]
    H = np.swapaxes(w[..., None] * xc, -1, -2) @ yc
    return H, x_bar, y_bar


def svd_rotation(H):
    """Rotation ``R = V D U^T`` from ``H = U Gamma V^T`` with ``D = diag(1, 1, det(V U^T))``
    (paper (21)-(23), book {eq}`probe-eq-svd`).

    ``R`` maximizes ``tr(R H)``, i.e. minimizes ``sum ||y~ - R x~||^2``, over proper rotations.
    The sign flip sits on the smallest singular value (numpy orders them decreasingly).
    """
    return procrustes_rotation(check_vectors(H, 3, "H"))


def _horn_rotation(H):
    """Horn (1987): R from the unit eigenvector of the largest eigenvalue of the 4x4 matrix N."""
    S = H
    Sxx, Sxy, Sxz = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    Syx, Syy, Syz = S[..., 1, 0], S[..., 1, 1], S[..., 1, 2]
    Szx, Szy, Szz = S[..., 2, 0], S[..., 2, 1], S[..., 2, 2]
    N = np.stack(
        [
            np.stack([Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx], -1),
            np.stack([Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz], -1),
            np.stack([Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy], -1),
            np.stack([Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz], -1),
        ],
        -2,
    )
    _, vecs = np.linalg.eigh(N)
    q = vecs[..., :, -1]
    w, a, b, c = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.stack(
        [
            np.stack([w * w + a * a - b * b - c * c, 2 * (a * b - w * c), 2 * (a * c + w * b)], -1),
            np.stack([2 * (a * b + w * c), w * w - a * a + b * b - c * c, 2 * (b * c - w * a)], -1),
            np.stack([2 * (a * c - w * b), 2 * (b * c + w * a), w * w - a * a - b * b + c * c], -1),
        ],
        -2,
    )
    return R


def absolute_orientation(x, y, weights=None, method="svd"):
    """Least-squares rigid motion ``y_k ~ R x_k + T`` from ``K >= 3`` corresponding points.

    Minimizes ``e(R, T) = sum_k w_k ||y_k - R x_k - T||^2`` (paper (17), book
    {eq}`probe-eq-lsq`): ``T = y_bar - R x_bar`` with weighted centroids (18), and ``R`` from the
    SVD of ``H`` (20)-(23) (Arun et al. with the det correction, ``method="svd"``) or from Horn's
    unit quaternion (``method="horn"``). Both always return a proper rotation.

    Parameters
    ----------
    x, y : array_like, shape (..., K, 3)
        Probe-frame and tracker-frame coordinates; batch axes broadcast.
    weights : array_like, shape (..., K), optional
        Non-negative per-marker weights (default all ones).
    method : {"svd", "horn"}

    Returns
    -------
    R : ndarray (..., 3, 3)
    T : ndarray (..., 3)

    Raises
    ------
    InsufficientDataError
        Fewer than three markers.
    DegenerateGeometryError
        Coincident or collinear markers in either frame.
    """
    if method not in ("svd", "horn"):
        raise ValueError(f"method must be 'svd' or 'horn', got {method!r}")
    x, y = _check_pairs(x, y)
    w = _check_weights(weights, x.shape[-2])
    H, x_bar, y_bar = cross_covariance(x, y, w)
    sw = np.sqrt(w)
    _check_not_collinear(x - x_bar[..., None, :], sw, "x")
    _check_not_collinear(y - y_bar[..., None, :], sw, "y")
    R = svd_rotation(H) if method == "svd" else _horn_rotation(H)
    T = y_bar - np.einsum("...ij,...j->...i", R, x_bar)
    return R, T


# ----------------------------------------------------------------------------------------------
# first-order propagation (Sect. 3, Appendix A.2)
# ----------------------------------------------------------------------------------------------


def _svd_parts(H):
    U, s, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.where(np.linalg.det(U) * np.linalg.det(V) < 0, -1.0, 1.0)  # det(V U^T)
    dvec = np.ones(H.shape[:-2] + (3,))
    dvec[..., 2] = d
    return U, s, V, dvec


def svd_perturbation(H, dH, rtol=REPEATED_RTOL):
    """First-order perturbations ``dV = A V``, ``dU = B U`` of the SVD ``H = U Gamma V^T``
    (paper (8), (41), (59), (60); book {eq}`probe-eq-P`).

    With ``P = U^T dH V`` and ``mu_m = gamma_m^2``, for ``m != n``::

        v_n^T A v_m = (gamma_n P_nm + gamma_m P_mn) / (mu_m - mu_n)      (59)
        u_n^T B u_m = (gamma_m P_nm + gamma_n P_mn) / (mu_m - mu_n)      (60), corrected

    (the paper prints the left side of (60) as ``v_n^T B v_m``; ``B`` acts on the ``u``). Both are
    antisymmetric. They are undefined when two singular values coincide.

    Parameters
    ----------
    H, dH : array_like, shape (..., 3, 3)

    Returns
    -------
    A, B : ndarray (..., 3, 3)

    Raises
    ------
    DegenerateGeometryError
        If ``|mu_m - mu_n| <= rtol * mu_1`` for some pair (repeated singular values, e.g. a
        symmetric probe): use :func:`rotation_perturbation` instead, which stays finite.
    """
    H = check_vectors(H, 3, "H")
    dH = check_vectors(dH, 3, "dH")
    U, s, V, _ = _svd_parts(H)
    mu = s**2
    gap = mu[..., None, :] - mu[..., :, None]  # gap[n, m] = mu_m - mu_n
    off = ~np.eye(3, dtype=bool)
    small = np.abs(gap) <= rtol * mu[..., :1, None]
    if np.any(small & off):
        raise DegenerateGeometryError(
            "repeated singular values of H (relative gap of squared singular values <= "
            f"{rtol:g}): A and B of (59)-(60) are not defined; rotation_perturbation gives the "
            "finite combination A - R B R^T"
        )
    P = np.swapaxes(U, -1, -2) @ dH @ V
    Pt = np.swapaxes(P, -1, -2)
    g_n = s[..., :, None]
    g_m = s[..., None, :]
    safe = np.where(off, gap, 1.0)
    WA = np.where(off, (g_n * P + g_m * Pt) / safe, 0.0)  # WA[n, m] = v_n^T A v_m
    WB = np.where(off, (g_m * P + g_n * Pt) / safe, 0.0)  # WB[n, m] = u_n^T B u_m
    A = V @ WA @ np.swapaxes(V, -1, -2)
    B = U @ WB @ np.swapaxes(U, -1, -2)
    return A, B


def rotation_perturbation(H, dH):
    """Rotation vector ``omega`` of the first-order change ``dR R^T = S(omega)`` of
    ``R = svd_rotation(H)`` (book {eq}`probe-eq-omega`).

    ``dR R^T = A - R B R^T``; in the basis of ``V`` its entries are, for ``d_n d_m = +1``,
    ``(P_mn - P_nm) / (gamma_n + gamma_m)``: the factor ``gamma_m - gamma_n`` cancels against the
    denominator of (59)-(60), so this stays finite for repeated singular values (symmetric probes).
    For ``d_n d_m = -1`` (a reflection corrected by D) it is ``(P_nm + P_mn)/(gamma_m - gamma_n)``.

    Parameters
    ----------
    H, dH : array_like, shape (..., 3, 3)

    Returns
    -------
    omega : ndarray (..., 3)

    Raises
    ------
    DegenerateGeometryError
        If a denominator vanishes (H of rank <= 1: collinear markers).
    """
    H = check_vectors(H, 3, "H")
    dH = check_vectors(dH, 3, "dH")
    U, s, V, dvec = _svd_parts(H)
    P = np.swapaxes(U, -1, -2) @ dH @ V
    Pt = np.swapaxes(P, -1, -2)
    g_n = s[..., :, None]
    g_m = s[..., None, :]
    dd = dvec[..., :, None] * dvec[..., None, :]
    den = np.where(dd > 0, g_n + g_m, g_m - g_n)
    num = np.where(dd > 0, Pt - P, P + Pt)
    off = ~np.eye(3, dtype=bool)
    if np.any(off & (np.abs(den) <= COLLINEAR_RTOL * s[..., :1, None])):
        raise DegenerateGeometryError(
            "the rotation of the SVD solution is not differentiable here (two singular values of H "
            "vanish, or coincide under a det correction): collinear or degenerate markers"
        )
    W = np.where(off, num / np.where(off, den, 1.0), 0.0)
    Omega = V @ W @ np.swapaxes(V, -1, -2)
    return vee(0.5 * (Omega - np.swapaxes(Omega, -1, -2)))


def first_order_pose(x, y, dx, dy, form="stable"):
    """Pose with propagated marker errors by the paper's first-order model (Sect. 3).

    ``H`` and its SVD are taken at the ideal markers ``x``, ``y`` (noise-free, ``y = R x + T``);
    the errors ``dx``, ``dy`` enter through ``dH = sum (dx~ y~^T + x~ dy~^T)`` (28, book
    {eq}`probe-eq-dH`), and

    * ``form="paper"``: ``dR = e^A R e^-B R^T`` (12) with ``A``, ``B`` from (59)-(60);
    * ``form="stable"``: ``dR = exp(S(omega))`` with ``S(omega) = A - R B R^T`` (equal to first
      order, finite for repeated singular values);

    then ``dT = y_c - dR R x_c - y_bar + R x_bar`` (15) with the noisy centroids (14), and
    ``R_err = dR R`` (6), ``T_err = T + dT``.

    Parameters
    ----------
    x, y : array_like, shape (K, 3)
        Ideal markers in the probe and the tracker frame.
    dx, dy : array_like, shape (..., K, 3)
        Marker errors (batch axes first).
    form : {"stable", "paper"}

    Returns
    -------
    R_err : ndarray (..., 3, 3)
    T_err : ndarray (..., 3)
    """
    if form not in ("stable", "paper"):
        raise ValueError(f"form must be 'stable' or 'paper', got {form!r}")
    x, y = _check_pairs(x, y)
    if x.ndim != 2 or y.ndim != 2:
        raise ShapeError("x and y must be single layouts of shape (K, 3)")
    dx = check_vectors(dx, 3, "dx")
    dy = check_vectors(dy, 3, "dy")
    if dx.shape[-2:] != x.shape or dy.shape[-2:] != x.shape:
        raise ShapeError(f"dx and dy must have shape (..., {x.shape[0]}, 3)")
    R, T = absolute_orientation(x, y)
    x_bar, y_bar = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - x_bar, y - y_bar
    H = xc.T @ yc
    dxc = dx - dx.mean(axis=-2, keepdims=True)  # (3)
    dyc = dy - dy.mean(axis=-2, keepdims=True)
    dH = np.einsum("...ki,kj->...ij", dxc, yc) + np.einsum("ki,...kj->...ij", xc, dyc)  # (28)
    if form == "paper":
        A, B = svd_perturbation(H, dH)
        dR = so3_exp(vee(A)) @ R @ so3_exp(-vee(B)) @ R.T  # (12)
    else:
        dR = so3_exp(rotation_perturbation(H, dH))
    x_cn = x_bar + dx.mean(axis=-2)  # (14)
    y_cn = y_bar + dy.mean(axis=-2)
    dT = y_cn - np.einsum("...ij,jk,...k->...i", dR, R, x_cn) - y_bar + R @ x_bar  # (15)
    return dR @ R, T + dT


def mean_marker_error(x, y, R_err, T_err):
    """Average marker error ``E = 1/K sum_k ||y_k - R_err x_k - T_err||`` (paper (16), book
    {eq}`probe-eq-E`).

    Parameters
    ----------
    x, y : array_like, shape (K, 3)
        True markers in the probe and tracker frames.
    R_err, T_err : array_like, shape (..., 3, 3) and (..., 3)

    Returns
    -------
    ndarray (...)
    """
    x = check_vectors(x, 3, "x")
    y = check_vectors(y, 3, "y")
    e = y - np.einsum("...ij,kj->...ki", R_err, x) - np.asarray(T_err)[..., None, :]
    return np.linalg.norm(e, axis=-1).mean(axis=-1)


def pose_error_vector(R, T, R_err, T_err):
    """Pose error ``theta = (omega, dT)`` with ``R_err = exp(S(omega)) R``, ``T_err = T + dT``."""
    omega = so3_log(R_err @ np.swapaxes(R, -1, -2))
    return np.concatenate([omega, np.asarray(T_err) - T], axis=-1)


# ----------------------------------------------------------------------------------------------
# closed-form covariance
# ----------------------------------------------------------------------------------------------


def marker_covariances(sigma, K, name="sigma"):
    """Per-marker 3x3 covariance matrices ``(K, 3, 3)`` from a standard deviation per axis.

    ``sigma`` is a scalar (isotropic, ``sigma^2 I``), a ``(3, 3)`` covariance shared by all
    markers, or ``(K, 3, 3)`` covariances, one per marker (inhomogeneous).
    """
    s = check_finite(sigma, name)
    if s.ndim == 0:
        if s < 0:
            raise CovarianceError(f"{name} must be a non-negative standard deviation, got {s}")
        return np.broadcast_to(s**2 * np.eye(3), (K, 3, 3)).copy()
    if s.shape == (3, 3):
        s = np.broadcast_to(s, (K, 3, 3))
    if s.shape != (K, 3, 3):
        raise ShapeError(f"{name} must be a scalar, (3, 3) or ({K}, 3, 3), got {s.shape}")
    if not np.allclose(s, np.swapaxes(s, -1, -2)):
        raise CovarianceError(f"{name} covariance matrices must be symmetric")
    if np.any(np.linalg.eigvalsh(s)[..., 0] < -1e-12 * np.abs(s).max()):
        raise CovarianceError(f"{name} covariance matrices must be positive semidefinite")
    return np.array(s)


def _jacobians(p):
    """J_k = [-S(p_k), I] (..., 3, 6) for rotated probe-frame vectors p_k."""
    return np.concatenate([-skew(p), np.broadcast_to(np.eye(3), p.shape + (3,))], axis=-1)


def pose_covariance(markers, sigma_probe, sigma_tracker, R=None, weights=None,
                    model="sandwich"):
    """First-order covariance of the pose error ``theta = (omega, dT)`` (6x6).

    The estimator of :func:`absolute_orientation` with weights ``w_k`` is linearized: with
    ``p_k = R x_k``, the centroid ``c = sum w p / sum w`` and ``J_k = [-S(p_k - c), I]``, the error
    of ``(omega, dc)`` (``dc`` the error at the centroid) is ``N^-1 sum_k w_k J_k^T eps_k`` with
    ``N = sum w_k J_k^T J_k`` and ``eps_k = dy_k - R dx_k``, ``Cov(eps_k) = Sigma_y,k + R Sigma_x,k
    R^T``. Hence (Danilchenko & Fitzpatrick 2011; book {eq}`probe-eq-sandwich`)::

        Cov = N^-1 (sum_k w_k^2 J_k^T Sigma_k J_k) N^-1,

    transformed to ``dT = dc + S(c) omega``. ``model="gauss_markov"`` instead returns the
    covariance ``(A^T Sigma^-1 A)^-1`` of the best linear unbiased estimate with the full
    anisotropic weights, computed by :func:`pcvnotes.ghm.gauss_markov`; it equals the sandwich for
    the SVD estimator when the noise is isotropic and ``w_k ~ 1/sigma_k^2``.

    Parameters
    ----------
    markers : array_like (K, 3)
        Probe-frame marker coordinates.
    sigma_probe, sigma_tracker
        Standard deviations per axis (scalar) or covariances, see :func:`marker_covariances`;
        the probe's in the probe frame, the tracker's in the tracker frame.
    R : array_like (3, 3), optional
        Orientation of the probe (default identity). The translation does not matter.
    weights : array_like (K,), optional
    model : {"sandwich", "gauss_markov"}

    Returns
    -------
    ndarray (6, 6)
    """
    x = _check_layout(markers)
    K = x.shape[0]
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    w = _check_weights(weights, K)
    Sig = marker_covariances(sigma_tracker, K, "sigma_tracker") + R @ marker_covariances(
        sigma_probe, K, "sigma_probe") @ R.T
    p = x @ R.T
    c = (w @ p) / w.sum()
    if model == "gauss_markov":
        from .ghm import gauss_markov

        A = _jacobians(p).reshape(3 * K, 6)
        cov_ll = np.zeros((3 * K, 3 * K))
        idx = np.arange(K)
        cov_ll.reshape(K, 3, K, 3)[idx, :, idx, :] = Sig
        res = gauss_markov(A, np.zeros(3 * K), cov_ll)
        cov = np.asarray(res.cov_x)
        return 0.5 * (cov + cov.T)
    if model != "sandwich":
        raise ValueError(f"model must be 'sandwich' or 'gauss_markov', got {model!r}")
    J = _jacobians(p - c)
    N = np.einsum("k,kai,kaj->ij", w, J, J)
    M = np.einsum("k,kai,kab,kbj->ij", w**2, J, Sig, J)
    Ninv = np.linalg.inv(N)
    cov_c = Ninv @ M @ Ninv
    G = np.eye(6)
    G[3:, :3] = skew(c)
    cov = G @ cov_c @ G.T
    return 0.5 * (cov + cov.T)


def point_error_covariance(cov_pose, points):
    """Covariance ``A Cov A^T`` of the error ``e = [-S(p), I] theta`` at points ``p = R r``
    (probe points rotated into the tracker frame, not translated; book {eq}`probe-eq-point`).

    Parameters
    ----------
    cov_pose : array_like (6, 6)
    points : array_like (..., 3)

    Returns
    -------
    ndarray (..., 3, 3)
    """
    p = check_vectors(points, 3, "points")
    A = _jacobians(p)
    return A @ np.asarray(cov_pose) @ np.swapaxes(A, -1, -2)


def expected_norm(cov):
    """``E||e||`` for ``e ~ N(0, cov)`` in 3D, by a deterministic 1D quadrature.

    With ``Q = ||e||^2 = sum_i lambda_i z_i^2`` (``lambda_i`` the eigenvalues of ``cov``) and
    ``sqrt(q) = 1/(2 sqrt(pi)) int_0^inf (1 - exp(-t q)) t^(-3/2) dt``,
    ``E||e|| = 1/(2 sqrt(pi)) int_0^inf (1 - prod_i (1 + 2 t lambda_i)^(-1/2)) t^(-3/2) dt``.
    After ``t = exp(u) / lambda_max`` the integrand is analytic and decays like
    ``exp(-|u|/2)``; the trapezoid rule on ``u in [-75, 75]`` with step 0.5 is accurate to
    about 1e-15 relative, also for singular covariances.

    Parameters
    ----------
    cov : array_like (..., 3, 3)

    Returns
    -------
    ndarray (...)
    """
    cov = check_vectors(cov, 3, "cov")
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    lmax = lam[..., -1]
    scale = np.where(lmax > 0, lmax, 1.0)
    u = np.arange(-75.0, 75.0 + 0.25, 0.5)
    logg = np.log1p(2 * np.exp(u) * (lam / scale[..., None])[..., :, None])  # (..., 3, n)
    f = -np.expm1(-0.5 * logg.sum(axis=-2)) * np.exp(-u / 2)  # no cancellation as u -> -inf
    return np.sqrt(lmax) / (2 * np.sqrt(np.pi)) * 0.5 * f.sum(axis=-1)


# ----------------------------------------------------------------------------------------------
# prediction
# ----------------------------------------------------------------------------------------------


@dataclass
class PosePrediction:
    """Predicted pose error of a probe.

    Attributes
    ----------
    method : str
    mean_error : float
        Average marker error ``E`` (paper (16)), mm.
    rms_error : float
        Root mean square marker error ``sqrt(1/K sum E||e_k||^2)``, mm.
    cov_pose : ndarray (6, 6)
        Covariance of ``theta = (omega [rad], dT [mm])`` (empirical for sampled methods).
    rotation_std : ndarray (3,)
        Standard deviations of ``omega`` about the tracker axes, rad.
    translation_std : ndarray (3,)
        Standard deviations of ``dT`` (the probe origin), mm.
    target_rms : float or None
        RMS 3D error at the target point, mm.
    n_samples : int
        Number of simulated poses (0 for the closed form).
    """

    method: str
    mean_error: float
    rms_error: float
    cov_pose: np.ndarray
    rotation_std: np.ndarray
    translation_std: np.ndarray
    target_rms: float | None
    n_samples: int


def _check_layout(markers):
    x = check_vectors(markers, 3, "markers")
    if x.ndim != 2:
        raise ShapeError(f"markers must have shape (K, 3), got {x.shape}")
    if x.shape[0] < 3:
        raise InsufficientDataError(f"a probe needs K >= 3 markers, got K = {x.shape[0]}")
    _check_not_collinear(x - x.mean(axis=0), np.ones(x.shape[0]), "markers")
    return x


def predict_pose_error(markers, sigma_probe, sigma_tracker, R=None, T=None,
                       method="first_order", rng=None, n_samples=1000, estimator="svd",
                       target=None, weights=None):
    """Predict the pose error of a probe before building it.

    Parameters
    ----------
    markers : array_like (K, 3)
        Probe-frame marker coordinates ``x_k`` (mm).
    sigma_probe, sigma_tracker
        Standard deviation per axis of the marker errors in the probe frame (manufacturing,
        ``dx``) and in the tracker frame (measurement, ``dy``), or covariances (see
        :func:`marker_covariances`).
    R, T : array_like, optional
        Pose of the probe in the tracker frame (default identity, zero).
    method : {"first_order", "monte_carlo", "covariance"}
        ``"first_order"``: the paper's method, ``n_samples`` draws of ``dx``, ``dy`` propagated by
        (12), (15) (stable form); ``"monte_carlo"``: the same draws, but the pose re-estimated
        exactly with ``estimator`` ("svd" or "horn"); ``"covariance"``: closed form
        (:func:`pose_covariance`, sandwich), ``E`` from :func:`expected_norm`.
    rng : numpy.random.Generator
        Required for the sampled methods.
    n_samples : int
    estimator : {"svd", "horn"}
    target : array_like (3,), optional
        Probe-frame point (e.g. the tool tip) whose RMS error is reported.
    weights : array_like (K,), optional
        Registration weights (sampled methods ``monte_carlo`` and the closed form).

    Returns
    -------
    PosePrediction
    """
    x = _check_layout(markers)
    K = x.shape[0]
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    T = np.zeros(3) if T is None else check_vectors(T, 3, "T")
    y = x @ R.T + T
    cov_x = marker_covariances(sigma_probe, K, "sigma_probe")
    cov_y = marker_covariances(sigma_tracker, K, "sigma_tracker")
    tgt = None if target is None else check_vectors(target, 3, "target")
    if method == "covariance":
        cov = pose_covariance(x, cov_x, cov_y, R=R, weights=weights)
        ce = point_error_covariance(cov, x @ R.T)
        mean_error = float(expected_norm(ce).mean())
        rms = float(np.sqrt(np.trace(ce, axis1=-2, axis2=-1).mean()))
        trms = None
        if tgt is not None:
            trms = float(np.sqrt(np.trace(point_error_covariance(cov, R @ tgt))))
        n = 0
    elif method in ("first_order", "monte_carlo"):
        if rng is None:
            raise ValueError(f"method={method!r} needs rng (a numpy.random.Generator)")
        if int(n_samples) < 2:
            raise InsufficientDataError("n_samples must be >= 2")
        n = int(n_samples)
        dx = sample_gaussian(cov_x, n, rng)
        dy = sample_gaussian(cov_y, n, rng)
        if method == "first_order":
            if weights is not None:
                raise ValueError("the paper's first-order method is unweighted")
            R_err, T_err = first_order_pose(x, y, dx, dy)
        else:
            R_err, T_err = absolute_orientation(x + dx, y + dy, weights=weights,
                                                method=estimator)
        e = y - np.einsum("nij,kj->nki", R_err, x) - T_err[:, None, :]
        mean_error = float(np.linalg.norm(e, axis=-1).mean())
        rms = float(np.sqrt((e**2).sum(axis=-1).mean()))
        theta = pose_error_vector(R, T, R_err, T_err)
        cov = np.cov(theta, rowvar=False)
        trms = None
        if tgt is not None:
            et = np.einsum("nij,j->ni", R_err, tgt) + T_err - (R @ tgt + T)
            trms = float(np.sqrt((et**2).sum(axis=-1).mean()))
    else:
        raise ValueError(
            f"method must be 'first_order', 'monte_carlo' or 'covariance', got {method!r}"
        )
    sd = np.sqrt(np.diag(cov))
    return PosePrediction(method, mean_error, rms, cov, sd[:3], sd[3:], trms, n)


# ----------------------------------------------------------------------------------------------
# target registration error (Fitzpatrick, West & Maurer 1998)
# ----------------------------------------------------------------------------------------------


def principal_axes(markers):
    """Centroid, principal axes (columns) and RMS distances ``f_k`` of the markers from each axis.

    Returns
    -------
    centroid : ndarray (3,)
    axes : ndarray (3, 3)
        Orthonormal columns: eigenvectors of the scatter matrix of the centred markers.
    f : ndarray (3,)
        ``f_k = sqrt(mean_i (||x~_i||^2 - (a_k . x~_i)^2))``.
    """
    x = _check_layout(markers)
    c = x.mean(axis=0)
    xc = x - c
    _, axes = np.linalg.eigh(xc.T @ xc)
    proj = xc @ axes
    f = np.sqrt(((xc**2).sum(-1)[:, None] - proj**2).mean(axis=0))
    return c, axes, f


def tre(markers, target, fle):
    """RMS target registration error (Fitzpatrick, West & Maurer 1998, eq. 46; book
    {eq}`probe-eq-tre`)::

        TRE^2(r) ~ FLE^2 / N (1 + 1/3 sum_k d_k^2 / f_k^2),

    ``d_k`` the distance of ``r`` from the k-th principal axis of the markers (through their
    centroid), ``f_k`` the RMS distance of the markers from that axis. Assumes independent,
    identical, isotropic, zero-mean localization errors and unweighted least squares, to first
    order. For errors in both frames use ``FLE^2 = 3 (sigma_tracker^2 + sigma_probe^2)``.

    Parameters
    ----------
    markers : array_like (N, 3)
    target : array_like (..., 3)
        Target points in the marker frame.
    fle : float
        RMS fiducial localization error, ``sqrt(E||eps||^2)`` (3D, = sqrt(3) sigma per axis).

    Returns
    -------
    ndarray (...)
        RMS TRE at each target.
    """
    c, axes, f = principal_axes(markers)
    r = check_vectors(target, 3, "target")
    fle = float(check_finite(fle, "fle"))
    if fle < 0:
        raise CovarianceError(f"fle must be non-negative, got {fle}")
    rc = (r - c) @ axes
    d2 = (rc**2).sum(-1)[..., None] - rc**2
    N = np.asarray(markers).shape[0]
    return np.sqrt(fle**2 / N * (1 + (d2 / f**2).sum(-1) / 3))


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------


def read_layout(path):
    """Read marker coordinates (mm) from a CSV file: one marker per row ``x,y,z``; an optional
    header line and ``#`` comment lines are skipped.

    Raises
    ------
    ShapeError
        Unreadable rows or not three numeric columns.
    InsufficientDataError, DegenerateGeometryError
        Fewer than three markers, collinear markers.
    """
    rows = []
    header_seen = False
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    for i, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            if not rows and not header_seen and not any(_is_number(p) for p in parts):
                header_seen = True  # a header line such as "x,y,z"
                continue
            raise ShapeError(f"{path}, line {i}: not numeric: {line!r}") from None
        if len(vals) != 3:
            raise ShapeError(f"{path}, line {i}: expected 3 columns x,y,z, got {len(vals)}")
        rows.append(vals)
    x = np.array(rows, dtype=float).reshape(-1, 3)
    return _check_layout(x)


def _is_number(s):
    try:
        float(s)
    except ValueError:
        return False
    return True


def _parse_tip(s):
    try:
        v = [float(p) for p in s.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--tip must be X,Y,Z, got {s!r}") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"--tip must be X,Y,Z, got {s!r}")
    return np.array(v)


def _positive(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"sigma must be a positive number of mm, got {s!r}")
    return v


def main(argv=None) -> int:
    """Command line: predicted pose error of a probe layout by each method side by side."""
    ap = argparse.ArgumentParser(
        prog="python -m pcvnotes.probes",
        description="Predict the pose error of a marker-based tracking probe "
        "(Davis, Clarkson & Rolland 2003; Fitzpatrick et al. 1998).",
    )
    ap.add_argument("layout", help="CSV file, one marker per row: x,y,z in mm")
    ap.add_argument("--sigma-probe", type=_positive, required=True,
                    help="std per axis of the marker positions in the probe frame, mm")
    ap.add_argument("--sigma-tracker", type=_positive, required=True,
                    help="std per axis of the tracker's marker measurements, mm")
    ap.add_argument("--tip", type=_parse_tip, default=None, help="tool tip X,Y,Z in mm")
    ap.add_argument("--samples", type=int, default=1000, help="simulated poses (default 1000)")
    ap.add_argument("--seed", type=int, default=0)
    argv = list(sys.argv[1:] if argv is None else argv)
    i = 0
    while i < len(argv) - 1:  # "--tip -110,0,0": a negative first coordinate is not an option
        if argv[i] == "--tip":
            argv[i:i + 2] = ["--tip=" + argv[i + 1]]
        i += 1
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.samples < 2:
        print("error: --samples must be >= 2", file=sys.stderr)
        return 2
    try:
        x = read_layout(args.layout)
    except (OSError, UnicodeDecodeError) as exc:
        print(f"error: cannot read {args.layout}: {exc}", file=sys.stderr)
        return 1
    except PcvNotesError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sp, st = args.sigma_probe, args.sigma_tracker
    # the sampled methods see the same draws, so their differences are the methods' own
    runs = [
        ("first order, stable (16)", dict(method="first_order")),
        ("Monte Carlo, SVD", dict(method="monte_carlo", estimator="svd")),
        ("Monte Carlo, Horn", dict(method="monte_carlo", estimator="horn")),
        ("closed-form covariance", dict(method="covariance")),
    ]
    tip = args.tip
    print(f"probe: {x.shape[0]} markers from {args.layout}; sigma probe {sp:g} mm, "
          f"sigma tracker {st:g} mm (per axis); {args.samples} simulated poses")
    head = f"{'method':<24}{'E (16) mm':>11}{'RMS mm':>9}{'rot std deg (x y z)':>24}" \
           f"{'trans std mm (x y z)':>26}"
    if tip is not None:
        head += f"{'tip RMS mm':>12}"
    print(head)
    for label, kw in runs:
        p = predict_pose_error(x, sp, st, target=tip, n_samples=args.samples,
                               rng=np.random.default_rng(args.seed), **kw)
        rot = " ".join(f"{v:7.4f}" for v in np.degrees(p.rotation_std))
        tr = " ".join(f"{v:7.4f}" for v in p.translation_std)
        line = f"{label:<24}{p.mean_error:11.4f}{p.rms_error:9.4f}{rot:>24}{tr:>26}"
        if tip is not None:
            line += f"{p.target_rms:12.4f}"
        print(line)
    if tip is not None:
        fle = np.sqrt(3 * (sp**2 + st**2))
        print(f"Fitzpatrick TRE at tip (FLE = {fle:.4f} mm RMS): {float(tre(x, tip, fle)):.4f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
