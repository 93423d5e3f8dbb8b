"""Pose accuracy of marker-based tracking probes (Davis, Clarkson & Rolland 2003).

A tracking probe is a rigid set of ``K >= 3`` markers with known coordinates ``x_k`` in the probe
frame; the tracker measures them as ``y_k = R x_k + T`` in its own frame (paper (1), book
{eq}`probe-eq-model`). This module estimates ``(R, T)`` by least squares (absolute orientation,
paper Appendix A.1) and predicts how marker errors in both frames propagate to the pose and to any
point on the tool:

* :func:`absolute_orientation`: Horn's unit quaternion (default) or the SVD solution with the det
  correction (paper (17)-(23)), optional per-marker weights, batched over many point sets.
* :func:`svd_perturbation`, :func:`rotation_perturbation`, :func:`first_order_pose`: the paper's
  first-order propagation dH (28), the antisymmetric ``A`` and ``B`` (59)-(60) (with the corrected
  left side of (60)), ``dR = e^A R e^-B R^T`` (12), ``dT`` (15), and the stable combination
  ``A - R B R^T`` that stays finite for repeated singular values.
* :func:`pose_covariance`: closed-form first-order covariance of the pose, as the sandwich
  ``N^-1 (sum J^T W Sigma W J) N^-1`` (Danilchenko & Fitzpatrick 2011) or the covariance of the
  Gauss-Markov model with the full marker weights, batched over layouts.
* :func:`predict_pose_error`: the average marker error ``E`` (16), the pose covariance and the error
  at a target, by first-order propagation, Monte Carlo or the closed form.
* :func:`tre`: Fitzpatrick, West & Maurer (1998) target registration error.

Conventions: ``sigma`` values are standard deviations per coordinate axis (mm); a pose error is the
6-vector ``theta = (omega, dT)`` (rotation first, as in :mod:`pcvnotes.lie`) with
``R_err = exp(S(omega)) R`` and ``T_err = T + dT``, so a probe point ``r`` moves by
``e(r) = omega x (R r) + dT = [-S(R r), I] theta``.

Degenerate geometry is judged by scale-free criteria: a layout is collinear when the second
eigenvalue of its (weighted) scatter matrix is at most ``COLLINEAR_RTOL**2`` of the first, and the
rotation of absolute orientation is undetermined when ``(gamma_2 + d gamma_3) <= RANK_RTOL
gamma_1`` for the singular values ``gamma`` of the cross-covariance ``H`` and ``d = sign det H``
(the gap between the two largest eigenvalues of Horn's matrix, relative to the largest singular
value).

Command line: ``python -m pcvnotes.probes LAYOUT.csv --sigma-probe MM --sigma-tracker MM
[--tip X,Y,Z] [--samples N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from .errors import (
    CovarianceError,
    DataFormatError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    PcvNotesError,
    ShapeError,
)
from .lie import procrustes_rotation, skew, so3_exp, so3_log, vee
from .validation import (
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_matrices,
    check_option,
    check_positive,
    check_rng,
    check_rotation,
    check_vectors,
)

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
    "validity_ratio",
    "main",
]

#: relative size of the second singular value of the centred markers below which a layout is
#: treated as collinear (a ratio of ``COLLINEAR_RTOL**2`` of the scatter matrix's eigenvalues)
COLLINEAR_RTOL = 1e-6
#: relative gap ``(gamma_2 + d gamma_3) / gamma_1`` of the cross-covariance below which the
#: rotation of absolute orientation is not determined
RANK_RTOL = 1e-12
#: relative gap of squared singular values below which ``A`` and ``B`` are not defined
REPEATED_RTOL = 1e-9
#: the first-order model is trusted up to ``sigma / size = VALIDITY_LIMIT`` (the paper's "an order
#: of magnitude smaller than the scale of the probe", confirmed in the chapter's adequacy section)
VALIDITY_LIMIT = 0.1
_VEE_PAIRS = (np.array([2, 0, 1]), np.array([1, 2, 0]))
#: point sets per chunk of the batched solvers (keeps the working set in the CPU caches)
_CHUNK = 1024


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------


def _check_pairs(x, y):
    x = check_vectors(x, 3, "x")
    y = check_vectors(y, 3, "y")
    if x.ndim < 2 or y.ndim < 2:
        raise ShapeError(f"x and y must have shape (..., K, 3), got {x.shape} and {y.shape}")
    if x.shape[-2] != y.shape[-2]:
        raise ShapeError(f"x and y must have the same number of markers, got {x.shape} and "
                         f"{y.shape}")
    if x.shape[-2] < 3:
        raise InsufficientDataError(
            f"absolute orientation needs K >= 3 markers, got K = {x.shape[-2]}")
    if x.shape == y.shape:
        return x, y, x.shape[:-2]
    batch = check_batch(x=(x, 2), y=(y, 2))
    return x, y, batch


def _check_weights(weights, K, batch=()):
    """None (all markers weigh alike) or non-negative weights (..., K) with a positive sum."""
    if weights is None:
        return None
    w = check_finite(weights, "weights")
    if w.ndim < 1 or w.shape[-1] != K:
        raise ShapeError(f"weights must have shape (..., {K}) for K = {K} markers, got {w.shape}")
    try:
        np.broadcast_shapes(batch, w.shape[:-1])
    except ValueError:
        raise ShapeError(f"the batch axes of weights {w.shape[:-1]} (shape {w.shape}) do not "
                         f"broadcast against those of the point sets {batch}") from None
    if np.any(w < 0):
        raise InvalidValueError(f"weights must be non-negative, got {w.min():.3g}")
    if np.any(w.sum(axis=-1) <= 0):
        raise InvalidValueError("weights must have a positive sum")
    return w


def _collinear(xc, w):
    """Mask of the weighted centred point sets ``xc`` (..., K, 3) that are coincident or collinear.

    Uses the scatter matrix ``M = sum w x~ x~^T`` with eigenvalues ``l1 >= l2 >= l3``: collinear
    means ``l2 = 0``. The second invariant ``c2 = l1 l2 + l1 l3 + l2 l3`` (sum of the principal
    2x2 minors) over ``tr(M)^2`` is between ``l2 / (9 l1)`` and ``3 l2 / l1``; it is computed
    elementwise, much faster than a batched SVD, and resolves ratios down to about 1e-15.
    """
    y = xc if w is None else np.sqrt(w)[..., None] * xc
    M = np.swapaxes(y, -1, -2) @ y
    m = M.reshape(M.shape[:-2] + (9,))
    tr = m[..., 0] + m[..., 4] + m[..., 8]
    c2 = (m[..., 0] * m[..., 4] - m[..., 1] ** 2 + m[..., 0] * m[..., 8] - m[..., 2] ** 2
          + m[..., 4] * m[..., 8] - m[..., 5] ** 2)
    return c2 <= COLLINEAR_RTOL**2 * tr**2, tr


def _raise_collinear(bad, tr, subject):
    bad = np.atleast_1d(bad)
    tr = np.atleast_1d(tr)
    kind = "coincident" if np.all(tr[bad] == 0) else "collinear"
    where = ""
    if bad.size > 1:
        idx = np.flatnonzero(bad)
        where = (f" in {idx.size} of {bad.size} point sets (first: "
                 f"{', '.join(str(i) for i in idx[:5])})")
    raise DegenerateGeometryError(
        f"{subject} are {kind}{where}: the second eigenvalue of their (weighted) scatter "
        f"matrix is at most {COLLINEAR_RTOL**2:g} of the first, so the rotation about their line "
        "is not determined; a probe needs at least three markers (of positive weight) that are "
        "not on one line")


def _check_layout(markers, name="markers", weights=None):
    """A single probe layout (K, 3) of at least three non-collinear markers."""
    x = check_vectors(markers, 3, name)
    if x.ndim != 2:
        raise ShapeError(f"{name} must have shape (K, 3), got {x.shape}")
    if x.shape[0] < 3:
        raise InsufficientDataError(f"a probe needs K >= 3 markers, got K = {x.shape[0]}")
    w = _check_weights(weights, x.shape[0])
    _check_not_collinear(x, w, name)
    return x, w


def _check_not_collinear(x, w, name):
    if w is None:
        c = x.mean(axis=-2, keepdims=True)
    else:
        c = np.einsum("...k,...ki->...i", w / w.sum(-1, keepdims=True), x)[..., None, :]
    bad, tr = _collinear(x - c, w)
    if np.any(bad):
        _raise_collinear(bad, tr, f"the {name}")


def _rotation(R, name="R"):
    return np.eye(3) if R is None else check_rotation(R, name)


# ----------------------------------------------------------------------------------------------
# absolute orientation (Appendix A.1)
# ----------------------------------------------------------------------------------------------


def cross_covariance(x, y, weights=None):
    """Centroids and the cross-covariance matrix ``H = sum_k w_k x~_k y~_k^T`` (paper (18)-(20)).

    Parameters
    ----------
    x, y : array_like, shape (..., K, 3)
        Corresponding points in the probe and tracker frames; batch axes broadcast.
    weights : array_like, shape (..., K), optional
        Non-negative weights; the centroids are weighted means.

    Returns
    -------
    H : ndarray (..., 3, 3)
    x_bar, y_bar : ndarray (..., 3)
    """
    x, y, batch = _check_pairs(x, y)
    w = _check_weights(weights, x.shape[-2], batch)
    H, x_bar, y_bar, _, _ = _centre(x, y, w)
    return H, x_bar, y_bar


def _centre(x, y, w):
    if w is None:
        x_bar, y_bar = x.mean(axis=-2), y.mean(axis=-2)
    else:
        wn = w / w.sum(axis=-1, keepdims=True)
        x_bar = np.einsum("...k,...ki->...i", wn, x)
        y_bar = np.einsum("...k,...ki->...i", wn, y)
    xc = x - x_bar[..., None, :]
    yc = y - y_bar[..., None, :]
    H = np.swapaxes(xc if w is None else w[..., None] * xc, -1, -2) @ yc
    return H, x_bar, y_bar, xc, yc


def _rank_gap(H):
    """``(gamma_2 + d gamma_3) / gamma_1`` of H (..., 3, 3), ``d = sign det H``; 0 for H = 0."""
    s = np.linalg.svd(H, compute_uv=False)
    d = np.where(np.linalg.det(H) < 0, -1.0, 1.0)
    gap = s[..., 1] + d * s[..., 2]
    return np.where(s[..., 0] > 0, gap / np.where(s[..., 0] > 0, s[..., 0], 1.0), 0.0)


def _raise_rank(bad, name="H"):
    bad = np.atleast_1d(bad)
    where = ""
    if bad.size > 1:
        idx = np.flatnonzero(bad)
        where = f" in {idx.size} of {bad.size} sets (first: {', '.join(map(str, idx[:5]))})"
    raise DegenerateGeometryError(
        f"the cross-covariance {name} does not determine a rotation{where}: (gamma_2 + d gamma_3) "
        f"/ gamma_1 <= {RANK_RTOL:g} for its singular values gamma and d = sign det {name} (it is "
        "zero, of rank one, or a reflection with two equal smallest singular values); the point "
        "sets are coincident, collinear or do not correspond")


def svd_rotation(H):
    """Rotation ``R = V D U^T`` from ``H = U Gamma V^T`` with ``D = diag(1, 1, det(V U^T))``
    (paper (21)-(23), book {eq}`probe-eq-svd`).

    ``R`` maximizes ``tr(R H)``, i.e. minimizes ``sum ||y~ - R x~||^2``, over proper rotations.
    The sign flip sits on the smallest singular value (numpy orders them decreasingly). The SVD
    step itself is :func:`pcvnotes.lie.procrustes_rotation`.

    Parameters
    ----------
    H : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray (..., 3, 3)

    Raises
    ------
    DegenerateGeometryError
        If the rotation is not unique: ``gamma_2 + d gamma_3 <= RANK_RTOL gamma_1`` with
        ``d = sign det H`` (``H`` zero or of rank one, or a reflection whose two smallest singular
        values coincide).
    """
    H = check_matrices(H, (3, 3), "H")
    bad = _rank_gap(H) <= RANK_RTOL
    if np.any(bad):
        _raise_rank(bad)
    return procrustes_rotation(H)


def _sparse_terms(A):
    """(index, coefficient) arrays (t, rows) of a matrix with at most t nonzeros per row, so that
    ``A @ v == (coef[..., None] * v[index]).sum(0)``: sums of a few rows instead of a BLAS
    product (which would start threads for long rows)."""
    t = int((A != 0).sum(axis=1).max())
    idx = np.zeros((t, A.shape[0]), dtype=int)
    coef = np.zeros((t, A.shape[0]))
    for r, row in enumerate(A):
        nz = np.flatnonzero(row)
        idx[:nz.size, r], coef[:nz.size, r] = nz, row[nz]
    return idx, coef[:, :, None]


# Horn's symmetric 4x4 matrix N (row-major, 16 entries) as a linear map of the 9 entries of H.
_HORN = np.zeros((16, 9))
for _e, _terms in {0: ((0, 1), (4, 1), (8, 1)), 1: ((5, 1), (7, -1)), 2: ((6, 1), (2, -1)),
                   3: ((1, 1), (3, -1)), 5: ((0, 1), (4, -1), (8, -1)), 6: ((1, 1), (3, 1)),
                   7: ((6, 1), (2, 1)), 10: ((0, -1), (4, 1), (8, -1)), 11: ((5, 1), (7, 1)),
                   15: ((0, -1), (4, -1), (8, 1))}.items():
    for _h, _c in _terms:
        _HORN[_e, _h] = _HORN[4 * (_e % 4) + _e // 4, _h] = _c
# 2x2 minors of rows (0, 1) and (2, 3) of a 4x4 matrix, and its adjugate from them (Laplace)
_MINOR = np.array([[0, 0, 0, 1, 1, 2, 8, 8, 8, 9, 9, 10],
                   [5, 6, 7, 6, 7, 7, 13, 14, 15, 14, 15, 15],
                   [4, 4, 4, 5, 5, 6, 12, 12, 12, 13, 13, 14],
                   [1, 2, 3, 2, 3, 3, 9, 10, 11, 10, 11, 11]])
_ADJ_A = np.array([[5, 1, 13, 9, 4, 0, 12, 8, 4, 0, 12, 8, 4, 0, 12, 8],
                   [6, 2, 14, 10, 6, 2, 14, 10, 5, 1, 13, 9, 5, 1, 13, 9],
                   [7, 3, 15, 11, 7, 3, 15, 11, 7, 3, 15, 11, 6, 2, 14, 10]])
_ADJ_M = np.array([[11, 11, 5, 5, 11, 11, 5, 5, 10, 10, 4, 4, 9, 9, 3, 3],
                   [10, 10, 4, 4, 8, 8, 2, 2, 8, 8, 2, 2, 7, 7, 1, 1],
                   [9, 9, 3, 3, 7, 7, 1, 1, 6, 6, 0, 0, 6, 6, 0, 0]])
_ADJ_SIGN = np.array([1, -1, 1, -1, -1, 1, -1, 1, 1, -1, 1, -1, -1, 1, -1, 1.0])[:, None]
_ADJ_SIGNS = np.array([1.0, -1.0, 1.0])[:, None, None] * _ADJ_SIGN
_EYE4 = np.eye(4).reshape(16, 1)
# row 0 of the adjugate from the minors s3, s4, s5, c3, c4, c5 (the first column of the Laplace
# formula above): adj_0j = sum_t sign * a[_ROW0_A[t, j]] * m6[_ROW0_M[t, j]]
_ROW0_A = np.array([[5, 1, 13, 9], [6, 2, 14, 10], [7, 3, 15, 11]])
_ROW0_M = np.array([[5, 5, 2, 2], [4, 4, 1, 1], [3, 3, 0, 0]])
_MINOR6 = _MINOR[:, [3, 4, 5, 9, 10, 11]]
_ROW0_SIGN = np.array([[1, -1, 1, -1], [-1, 1, -1, 1], [1, -1, 1, -1.0]])[:, :, None]
_DET_SIGN = np.array([1, -1, 1, 1, -1, 1.0])[:, None]
_DIAG4 = np.array([0, 5, 10, 15])
# rotation matrix (row-major, 9 entries) as a linear map of the products of quaternion entries
_QPAIRS = np.array([[0, 0, 0, 0, 1, 1, 1, 2, 2, 3], [0, 1, 2, 3, 1, 2, 3, 2, 3, 3]])
_QNORM = np.array([0, 4, 7, 9])  # ww + aa + bb + cc
_QROT = np.array([
    # ww  wa  wb  wc  aa  ab  ac  bb  bc  cc
    [1, 0, 0, 0, 1, 0, 0, -1, 0, -1],
    [0, 0, 0, -2, 0, 2, 0, 0, 0, 0],
    [0, 0, 2, 0, 0, 0, 2, 0, 0, 0],
    [0, 0, 0, 2, 0, 2, 0, 0, 0, 0],
    [1, 0, 0, 0, -1, 0, 0, 1, 0, -1],
    [0, -2, 0, 0, 0, 0, 0, 0, 2, 0],
    [0, 0, -2, 0, 0, 0, 2, 0, 0, 0],
    [0, 2, 0, 0, 0, 0, 0, 0, 2, 0],
    [1, 0, 0, 0, -1, 0, 0, -1, 0, 1.0]])
_QROT_TERMS = _sparse_terms(_QROT)
_HORN_TERMS = _sparse_terms(_HORN)


def _minors(a):
    p = a[_MINOR]
    return p[0] * p[1] - p[2] * p[3]


def _eigvec(N, lam):
    """Unit eigenvector (4, n) of N (16, n) for its simple eigenvalue lam (n,): the row of
    adj(N - lam I) with the largest diagonal entry (adj = c v v^T at a simple eigenvalue)."""
    a = N - _EYE4 * lam
    adj = np.einsum("tin,tin->in", _ADJ_SIGNS * a[_ADJ_A], _minors(a)[_ADJ_M]).reshape(4, 4, -1)
    j = np.argmax(np.abs(adj[_DIAG4 // 5, _DIAG4 // 5]), axis=0)
    q = np.take_along_axis(adj, j[None, None, :], axis=0)[0]
    return q / np.sqrt(np.einsum("in,in->n", q, q))


# entries of the 6x6 moment matrix G = sum z~ z~^T of z = (x, y): diagonals and off-diagonals of
# the scatter matrices of x and of y, and the cross-covariance H = G[:3, 3:]
_G_DIAG = np.array([0, 7, 14, 21, 28, 35])
_G_OFF = np.array([1, 2, 8, 22, 23, 29])
_G_H = np.array([3, 4, 5, 9, 10, 11, 15, 16, 17])
_DET3 = np.array([[4, 5, 3], [8, 6, 7], [5, 3, 4], [7, 8, 6]])  # cofactors of the first row




def _newton_largest_root(c2, c1, c0, upper):
    """Largest root of ``lam^4 + c2 lam^2 + c1 lam + c0`` (all roots real) by Newton's method
    from an upper bound, where it decreases monotonically and, at a simple root, quadratically:
    a set has converged when the predicted next step ``step^2 P'' / (2 P')`` is below 1e-16 of the
    bound. Returns the root, the derivative ``P'`` at the last iterate and the mask of converged
    sets."""
    lam = upper.copy()
    tol = 1e-16 * upper
    c2x2 = 2.0 * c2
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for it in range(100):
            l2 = lam * lam
            dP = (4.0 * l2 + c2x2) * lam + c1
            step = (((l2 + c2) * lam + c1) * lam + c0) / dP
            lam -= step
            if it >= 1:
                converged = step * step * (6.0 * l2 + c2) <= tol * dP
                if converged.all():
                    break
    return lam, dP, converged


def _horn_rotation(g, upper):
    """Horn (1987): R from the unit eigenvector of the largest eigenvalue of the 4x4 matrix N.

    ``g`` (36, n) holds the moment matrices of the centred point pairs (see ``_G_H``), ``upper``
    (n,) the bound ``(sum |x~|^2 + sum |y~|^2) / 2 >= lam_max``. The eigenvalue is found by
    Newton's method on the characteristic polynomial ``lam^4 - 2 ||H||^2 lam^2 - 8 det(H) lam +
    det(N)`` (Theobald 2005); the eigenvector is a row of the adjugate ``adj(N - lam I) = -P'(lam)
    q q^T``: the first row where the rotation is not near a half turn (``q_w^2 >= 0.1``), else
    the row with the largest diagonal entry, refined once with the Rayleigh quotient where the
    eigenvalues are not well separated. All of it elementwise over the batch, with sums of a few
    rows instead of BLAS products. The collinearity of the point sets is checked only where this
    fast path does not apply (it implies their non-collinearity). Where the largest eigenvalue
    may be repeated (the rotation not determined), :func:`svd_rotation` decides and computes R.
    Returns R as (9, n) entries.
    """
    h = g[_G_H]
    N = (_HORN_TERMS[1] * h[_HORN_TERMS[0]]).sum(axis=0)
    p = h[_DET3]
    minor = p[0] * p[1] - p[2] * p[3]
    m = _minors(N)
    lam, dP, converged = _newton_largest_root(
        -2.0 * np.einsum("in,in->n", h, h),
        -8.0 * np.einsum("in,in->n", h[:3], minor),                       # -8 det(H)
        np.einsum("in,in->n", _DET_SIGN * m[:6], m[[11, 10, 9, 8, 7, 6]]),  # det(N)
        upper)
    rel = dP / upper**3
    a = N - _EYE4 * lam
    p = a[_MINOR6]
    m6 = p[0] * p[1] - p[2] * p[3]                              # s3, s4, s5, c3, c4, c5
    q = np.einsum("tin,tin->in", _ROW0_SIGN * a[_ROW0_A], m6[_ROW0_M])  # row 0 of adj(N - lam I)
    fast = converged & (rel >= 0.05) & (-q[0] >= 0.1 * dP)
    # rel >= 0.05 implies that neither point set is collinear: with gamma_1 <= upper and
    # gamma_2 <= s_2(x~) s_1(y~), P' <= 64 gamma_1^2 gamma_2 gives s_2/s_1 >= 1/3200 for the
    # singular values s of either centred set, far above COLLINEAR_RTOL
    if not fast.all():
        _check_moments(g)
        # a (nearly) repeated largest eigenvalue: Newton slows down and P'(lam) -> 0
        suspect = ~(converged & (rel > 1e-6))
        if suspect.any():
            Rf = np.empty((9, h.shape[1]))
            Rf[:, suspect] = svd_rotation(h[:, suspect].T.reshape(-1, 3, 3)).reshape(-1, 9).T
            ok = ~suspect
            if ok.any():
                Rf[:, ok] = _horn_rotation(g[:, ok], upper[ok])
            return Rf
        # near a half turn, or close eigenvalues: the best row, refined by the Rayleigh quotient
        slow = ~fast
        Ns = N[:, slow]
        qs = _eigvec(Ns, lam[slow])
        q[:, slow] = _eigvec(Ns, np.einsum("in,ijn,jn->n", qs, Ns.reshape(4, 4, -1), qs))
    qq = q[_QPAIRS]
    qq = qq[0] * qq[1]
    return (_QROT_TERMS[1] * qq[_QROT_TERMS[0]]).sum(axis=0) / qq[_QNORM].sum(axis=0)


def _check_moments(g):
    """Refuse collinear x or y from the moment matrices g (36, n) (criterion of _collinear)."""
    n = g.shape[1]
    D = g[_G_DIAG].reshape(2, 3, n)
    O = g[_G_OFF].reshape(2, 3, n)
    tr = D.sum(axis=1)
    c2 = 0.5 * (tr * tr - np.einsum("ijn,ijn->in", D, D)) - np.einsum("ijn,ijn->in", O, O)
    bad = c2 <= COLLINEAR_RTOL**2 * tr * tr
    for b, t, name in ((bad[0], tr[0], "x"), (bad[1], tr[1], "y")):
        if b.any():
            _raise_collinear(b, t, f"the points {name}")


def _orientation_chunk(x, y, w, method):
    """R (n, 3, 3), T (n, 3) for point sets x, y (n, K, 3), weights w (n, K) or None."""
    n, K, _ = x.shape
    z = np.ascontiguousarray(np.concatenate((x, y), axis=2).transpose(1, 2, 0))  # (K, 6, n)
    if w is None:
        c = z.sum(axis=0) * (1.0 / K)
        zw = z - c
    else:
        wt = w.T[:, None, :]
        c = (wt * z).sum(axis=0) / wt.sum(axis=0)
        zw = np.sqrt(wt) * (z - c)
    g = np.einsum("kin,kjn->ijn", zw, zw).reshape(36, n)
    if method == "svd":
        _check_moments(g)
        Rf = svd_rotation(g[_G_H].T.reshape(n, 3, 3)).reshape(n, 9).T
    else:
        Rf = _horn_rotation(g, 0.5 * g[_G_DIAG].sum(axis=0))
    T = c[3:] - np.einsum("ijn,jn->in", Rf.reshape(3, 3, n), c[:3])
    return Rf.T.reshape(n, 3, 3), T.T


def absolute_orientation(x, y, weights=None, method="horn"):
    """Least-squares rigid motion ``y_k ~ R x_k + T`` from ``K >= 3`` corresponding points.

    Minimizes ``e(R, T) = sum_k w_k ||y_k - R x_k - T||^2`` (paper (17), book
    {eq}`probe-eq-lsq`): ``T = y_bar - R x_bar`` with weighted centroids (18), and ``R`` the
    proper rotation maximizing ``tr(R H)`` for the cross-covariance ``H`` (20). ``method="horn"``
    (default) takes it from Horn's unit quaternion, the eigenvector of the largest eigenvalue of a
    symmetric 4x4 matrix, found elementwise over the batch by Newton's method on its characteristic
    polynomial; ``method="svd"`` from the SVD of ``H`` (21)-(23) (Arun et al. with the det
    correction, :func:`svd_rotation`). Both give the same rotation to rounding and always a proper
    one. Large batches are solved in chunks, so the cost grows linearly with the batch.

    Parameters
    ----------
    x, y : array_like, shape (..., K, 3)
        Probe-frame and tracker-frame coordinates; batch axes broadcast.
    weights : array_like, shape (..., K), optional
        Non-negative per-marker weights (default all ones).
    method : {"horn", "svd"}

    Returns
    -------
    R : ndarray (..., 3, 3)
    T : ndarray (..., 3)

    Raises
    ------
    InsufficientDataError
        Fewer than three markers.
    DegenerateGeometryError
        Coincident or collinear markers (of positive weight) in either frame, or a cross-covariance
        that does not determine the rotation (see :func:`svd_rotation`).
    """
    method = check_option(method, ("horn", "svd"), "method")
    x, y, batch = _check_pairs(x, y)
    K = x.shape[-2]
    w = _check_weights(weights, K, batch)
    n = int(np.prod(batch, dtype=int))
    if x.shape[:-2] != batch:
        x = np.broadcast_to(x, batch + (K, 3))
    if y.shape[:-2] != batch:
        y = np.broadcast_to(y, batch + (K, 3))
    x, y = x.reshape(n, K, 3), y.reshape(n, K, 3)
    if w is not None:
        w = np.broadcast_to(w, batch + (K,)).reshape(n, K)
    if n <= _CHUNK:
        R, T = _orientation_chunk(x, y, w, method)
        return R.reshape(batch + (3, 3)), T.reshape(batch + (3,))
    R = np.empty((n, 3, 3))
    T = np.empty((n, 3))
    for i in range(0, n, _CHUNK):
        s = slice(i, i + _CHUNK)
        try:
            R[s], T[s] = _orientation_chunk(x[s], y[s], None if w is None else w[s], method)
        except DegenerateGeometryError as err:
            raise DegenerateGeometryError(f"{err} (point sets counted from {i})") from None
    return R.reshape(batch + (3, 3)), T.reshape(batch + (3,))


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


def _check_perturbation(H, dH):
    H = check_matrices(H, (3, 3), "H")
    dH = check_matrices(dH, (3, 3), "dH")
    check_batch(H=(H, 2), dH=(dH, 2))
    return H, dH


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
        Batch axes broadcast.
    rtol : float
        Relative gap of the squared singular values below which they count as repeated.

    Returns
    -------
    A, B : ndarray (..., 3, 3)

    Raises
    ------
    DegenerateGeometryError
        If ``|mu_m - mu_n| <= rtol * mu_1`` for some pair (repeated singular values, e.g. a
        symmetric probe): use :func:`rotation_perturbation` instead, which stays finite.
    """
    H, dH = _check_perturbation(H, dH)
    rtol = check_positive(rtol, "rtol")
    U, s, V, _ = _svd_parts(H)
    mu = s**2
    gap = mu[..., None, :] - mu[..., :, None]  # gap[n, m] = mu_m - mu_n
    off = ~np.eye(3, dtype=bool)
    small = np.abs(gap) <= rtol * mu[..., :1, None]
    if np.any(small & off):
        raise DegenerateGeometryError(
            "repeated singular values of H (relative gap of squared singular values <= "
            f"{rtol:g}): A and B of (59)-(60) are not defined; rotation_perturbation gives the "
            "finite combination A - R B R^T")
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
        Batch axes broadcast.

    Returns
    -------
    omega : ndarray (..., 3)

    Raises
    ------
    DegenerateGeometryError
        If a denominator vanishes (H of rank <= 1: collinear markers).
    """
    H, dH = _check_perturbation(H, dH)
    U, s, V, dvec = _svd_parts(H)
    P = np.swapaxes(U, -1, -2) @ dH @ V
    # the entries (n, m) = (2, 1), (0, 2), (1, 0) of the antisymmetric W are vee(W)
    n_, m_ = _VEE_PAIRS
    Pnm, Pmn = P[..., n_, m_], P[..., m_, n_]
    g_n, g_m = s[..., n_], s[..., m_]
    same = dvec[..., n_] * dvec[..., m_] > 0
    den = np.where(same, g_n + g_m, g_m - g_n)
    num = np.where(same, Pmn - Pnm, Pnm + Pmn)
    if np.any(np.abs(den) <= COLLINEAR_RTOL * s[..., :1]):
        raise DegenerateGeometryError(
            "the rotation of the SVD solution is not differentiable here (two singular values of H "
            "vanish, or coincide under a det correction): collinear or degenerate markers")
    w = num / den
    # S(omega) = V S(w) V^T, i.e. omega = det(V) V w
    return np.linalg.det(V)[..., None] * (V @ w[..., None])[..., 0]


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
        Marker errors (batch axes first; they broadcast against each other).
    form : {"stable", "paper"}

    Returns
    -------
    R_err : ndarray (..., 3, 3)
    T_err : ndarray (..., 3)
    """
    form = check_option(form, ("stable", "paper"), "form")
    x, y, _ = _check_pairs(x, y)
    if x.ndim != 2 or y.ndim != 2:
        raise ShapeError(f"x and y must be single layouts of shape (K, 3), got {x.shape} and "
                         f"{y.shape}")
    dx = check_vectors(dx, 3, "dx")
    dy = check_vectors(dy, 3, "dy")
    if dx.shape[-2:] != x.shape or dy.shape[-2:] != x.shape:
        raise ShapeError(f"dx and dy must have shape (..., {x.shape[0]}, 3), got {dx.shape} and "
                         f"{dy.shape}")
    check_batch(dx=(dx, 2), dy=(dy, 2))
    R, T = absolute_orientation(x, y)
    K = x.shape[0]
    x_bar, y_bar = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - x_bar, y - y_bar
    H = xc.T @ yc
    # (28), with (3): centring the errors changes nothing, since sum x~ = sum y~ = 0
    dH = np.swapaxes(yc.T @ dx, -1, -2) + xc.T @ dy
    if form == "paper":
        A, B = svd_perturbation(H, dH)
        dR = so3_exp(vee(A)) @ R @ so3_exp(-vee(B)) @ R.T  # (12)
    else:
        dR = so3_exp(rotation_perturbation(H, dH))
    o = np.full(K, 1.0 / K)
    x_cn = x_bar + o @ dx  # (14)
    y_cn = y_bar + o @ dy
    dRR = dR @ R
    dT = y_cn - (dRR @ x_cn[..., None])[..., 0] - y_bar + R @ x_bar  # (15)
    return dRR, T + dT


def mean_marker_error(x, y, R_err, T_err):
    """Average marker error ``E = 1/K sum_k ||y_k - R_err x_k - T_err||`` (paper (16), book
    {eq}`probe-eq-E`).

    Parameters
    ----------
    x, y : array_like, shape (K, 3)
        True markers in the probe and tracker frames.
    R_err, T_err : array_like, shape (..., 3, 3) and (..., 3)
        Estimated poses (batch axes broadcast). ``R_err`` is not required to be a rotation: ``E``
        is the mean residual of the map ``x -> R_err x + T_err`` (checking orthogonality would
        cost more than the residual itself).

    Returns
    -------
    ndarray (...)
    """
    x, y, _ = _check_pairs(x, y)
    R_err = check_matrices(R_err, (3, 3), "R_err")  # E is the residual of any linear map
    T_err = check_vectors(T_err, 3, "T_err")
    check_batch(R_err=(R_err, 2), T_err=(T_err, 1))
    e = y - x @ np.swapaxes(R_err, -1, -2) - T_err[..., None, :]
    return np.sqrt(np.einsum("...ki,...ki->...k", e, e)) @ np.full(x.shape[0], 1.0 / x.shape[0])


def pose_error_vector(R, T, R_err, T_err):
    """Pose error ``theta = (omega, dT)`` with ``R_err = exp(S(omega)) R``, ``T_err = T + dT``.

    Parameters
    ----------
    R, R_err : array_like (..., 3, 3)
        True and estimated rotations (batch axes broadcast).
    T, T_err : array_like (..., 3)

    Returns
    -------
    ndarray (..., 6)
    """
    R = check_rotation(R, "R")
    R_err = check_rotation(R_err, "R_err")
    T = check_vectors(T, 3, "T")
    T_err = check_vectors(T_err, 3, "T_err")
    check_batch(R=(R, 2), R_err=(R_err, 2), T=(T, 1), T_err=(T_err, 1))
    omega = so3_log(R_err @ np.swapaxes(R, -1, -2))
    dT = T_err - T
    shape = np.broadcast_shapes(omega.shape, dT.shape)
    return np.concatenate([np.broadcast_to(omega, shape), np.broadcast_to(dT, shape)], axis=-1)


# ----------------------------------------------------------------------------------------------
# closed-form covariance
# ----------------------------------------------------------------------------------------------


def marker_covariances(sigma, K, name="sigma"):
    """Per-marker 3x3 covariance matrices ``(K, 3, 3)`` from a standard deviation per axis.

    ``sigma`` is a scalar (isotropic, ``sigma^2 I``, zero allowed), a ``(3, 3)`` covariance shared
    by all markers, or ``(K, 3, 3)`` covariances, one per marker (inhomogeneous); covariances may
    be singular (positive semidefinite).

    Raises
    ------
    InvalidValueError
        A negative standard deviation, or one whose square overflows.
    ShapeError, CovarianceError
    """
    K = check_integer(K, "K", minimum=1)
    s = check_finite(sigma, name)
    if s.ndim == 0:
        s = check_positive(s, name, allow_zero=True)
        if not np.isfinite(s * s):
            raise InvalidValueError(f"{name} = {s:g} is too large: its square overflows")
        return np.broadcast_to(s * s * np.eye(3), (K, 3, 3)).copy()
    if s.shape == (3, 3):
        s = np.broadcast_to(s, (K, 3, 3))
    if s.shape != (K, 3, 3):
        raise ShapeError(f"{name} must be a scalar, (3, 3) or ({K}, 3, 3), got {s.shape}")
    return np.array(check_covariance(s, 3, f"{name} (a covariance)", semidefinite=True))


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
    covariance ``(A^T Sigma^-1 A)^-1 = (sum_k J_k^T Sigma_k^-1 J_k)^-1`` of the best linear
    unbiased estimate with the full anisotropic weights (the covariance of
    :func:`pcvnotes.ghm.gauss_markov` for this model, and of the iterative estimate
    :func:`pcvnotes.motions.estimate_motion`); it equals the sandwich for the SVD estimator when
    the noise is isotropic and ``w_k ~ 1/sigma_k^2``.

    Parameters
    ----------
    markers : array_like (..., K, 3)
        Probe-frame marker coordinates; leading axes are a batch of layouts.
    sigma_probe, sigma_tracker
        Standard deviations per axis (scalar) or covariances, see :func:`marker_covariances`;
        the probe's in the probe frame, the tracker's in the tracker frame.
    R : array_like (3, 3), optional
        Orientation of the probe (default identity). The translation does not matter.
    weights : array_like (..., K), optional
        Registration weights (sandwich model only; the Gauss-Markov model weighs by the inverse
        covariances).
    model : {"sandwich", "gauss_markov"}

    Returns
    -------
    ndarray (..., 6, 6)

    Raises
    ------
    DegenerateGeometryError
        Markers (of positive weight) that are coincident or collinear.
    CovarianceError
        ``model="gauss_markov"`` with a singular marker covariance.
    """
    model = check_option(model, ("sandwich", "gauss_markov"), "model")
    x = check_vectors(markers, 3, "markers")
    if x.ndim < 2:
        raise ShapeError(f"markers must have shape (..., K, 3), got {x.shape}")
    K = x.shape[-2]
    if K < 3:
        raise InsufficientDataError(f"a probe needs K >= 3 markers, got K = {K}")
    R = _rotation(R)
    w = _check_weights(weights, K, x.shape[:-2])
    if model == "gauss_markov" and w is not None:
        raise InvalidValueError("weights apply to the sandwich model; the Gauss-Markov model "
                                "weighs each marker by its inverse covariance")
    _check_not_collinear(x, w, "markers")
    Sig = marker_covariances(sigma_tracker, K, "sigma_tracker") + R @ marker_covariances(
        sigma_probe, K, "sigma_probe") @ R.T
    p = x @ R.T
    if w is None:
        c = p.mean(axis=-2)
    else:
        c = np.einsum("...k,...ki->...i", w / w.sum(-1, keepdims=True), p)
    J = _jacobians(p - c[..., None, :])  # (..., K, 3, 6)
    Jt = np.swapaxes(J, -1, -2)
    from .ghm import solve_spd

    if model == "gauss_markov":
        try:
            Wk = solve_spd(Sig, name="marker covariance")  # (K, 3, 3)
        except PcvNotesError:
            raise CovarianceError(
                "the Gauss-Markov model needs positive definite marker covariances "
                "Sigma_y,k + R Sigma_x,k R^T; one is singular") from None
        cov_c = solve_spd((Jt @ Wk @ J).sum(axis=-3), name="normal matrix of the pose")
    else:
        wk = np.ones(x.shape[:-1]) if w is None else np.broadcast_to(w, x.shape[:-1])
        Nm = (wk[..., None, None] * (Jt @ J)).sum(axis=-3)
        M = ((wk**2)[..., None, None] * (Jt @ Sig @ J)).sum(axis=-3)
        Ninv = solve_spd(Nm, name="normal matrix of the pose")
        cov_c = Ninv @ M @ Ninv
    G = np.broadcast_to(np.eye(6), c.shape[:-1] + (6, 6)).copy()
    G[..., 3:, :3] = skew(c)
    cov = G @ cov_c @ np.swapaxes(G, -1, -2)
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))


def point_error_covariance(cov_pose, points):
    """Covariance ``A Cov A^T`` of the error ``e = [-S(p), I] theta`` at points ``p = R r``
    (probe points rotated into the tracker frame, not translated; book {eq}`probe-eq-point`).

    Parameters
    ----------
    cov_pose : array_like (..., 6, 6)
        Covariance of the pose error ``theta = (omega, dT)`` (positive semidefinite).
    points : array_like (..., 3)
        Batch axes broadcast against those of ``cov_pose``.

    Returns
    -------
    ndarray (..., 3, 3)
    """
    cov = check_covariance(cov_pose, 6, "cov_pose", semidefinite=True)
    p = check_vectors(points, 3, "points")
    check_batch(cov_pose=(cov, 2), points=(p, 1))
    A = _jacobians(p)
    out = A @ cov @ np.swapaxes(A, -1, -2)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def expected_norm(cov):
    """``E||e||`` for ``e ~ N(0, cov)`` in 3D, in closed form (book {eq}`probe-eq-norm`).

    With ``e = L z``, ``z`` standard normal, ``||e|| = ||z|| sqrt(n^T cov n)`` for the direction
    ``n = z / ||z||``, which is uniform on the sphere and independent of ``||z||``; so
    ``E||e|| = E||z|| * mean_n sqrt(n^T cov n) = 2 sqrt(2/pi) R_G(l_1, l_2, l_3)`` with
    ``E||z|| = 2 sqrt(2/pi)`` (the mean of a chi distribution with 3 degrees of freedom), the
    eigenvalues ``l_i`` of ``cov`` and Carlson's symmetric elliptic integral ``R_G``, the mean of
    ``sqrt(sum l_i n_i^2)`` over the sphere (``scipy.special.elliprg``). Accurate to rounding,
    also for singular covariances.

    Parameters
    ----------
    cov : array_like (..., 3, 3)
        Positive semidefinite.

    Returns
    -------
    ndarray (...)
    """
    from scipy.special import elliprg

    cov = check_covariance(cov, 3, "cov", semidefinite=True)
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    return 2 * np.sqrt(2 / np.pi) * elliprg(lam[..., 0], lam[..., 1], lam[..., 2])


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


def _draw(cov, n, rng):
    """n draws (n, K, 3) of independent N(0, cov_k) marker errors (cov (K, 3, 3), PSD)."""
    lam, V = np.linalg.eigh(cov)
    L = V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]
    return (rng.standard_normal((n,) + cov.shape[:-1])[..., None, :] * L).sum(axis=-1)


def predict_pose_error(markers, sigma_probe, sigma_tracker, R=None, T=None,
                       method="first_order", rng=None, n_samples=1000, estimator="horn",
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
        exactly with ``estimator`` ("horn" or "svd"); ``"covariance"``: closed form
        (:func:`pose_covariance`, sandwich), ``E`` from :func:`expected_norm`.
    rng : numpy.random.Generator
        Required for the sampled methods.
    n_samples : int
        At least 2.
    estimator : {"horn", "svd"}
    target : array_like (3,), optional
        Probe-frame point (e.g. the tool tip) whose RMS error is reported.
    weights : array_like (K,), optional
        Registration weights (methods ``monte_carlo`` and ``covariance``).

    Returns
    -------
    PosePrediction
    """
    method = check_option(method, ("first_order", "monte_carlo", "covariance"), "method")
    estimator = check_option(estimator, ("horn", "svd"), "estimator")
    x, w = _check_layout(markers, "markers", weights)
    K = x.shape[0]
    R = _rotation(R)
    T = np.zeros(3) if T is None else check_vectors(T, 3, "T")
    if T.shape != (3,):
        raise ShapeError(f"T must have shape (3,), got {T.shape}")
    cov_x = marker_covariances(sigma_probe, K, "sigma_probe")
    cov_y = marker_covariances(sigma_tracker, K, "sigma_tracker")
    tgt = None
    if target is not None:
        tgt = check_vectors(target, 3, "target")
        if tgt.shape != (3,):
            raise ShapeError(f"target must have shape (3,), got {tgt.shape}")
    y = x @ R.T + T
    if method == "covariance":
        # errors at points are computed from the covariance referred to the centroid: referred
        # to a far origin they would be differences of large numbers
        c = x.mean(axis=0)
        cov_c = pose_covariance(x - c, cov_x, cov_y, R=R, weights=w)
        ce = point_error_covariance(cov_c, (x - c) @ R.T)
        mean_error = float(expected_norm(ce).mean())
        rms = float(np.sqrt(np.trace(ce, axis1=-2, axis2=-1).mean()))
        trms = None
        if tgt is not None:
            trms = float(np.sqrt(np.trace(point_error_covariance(cov_c, R @ (tgt - c)))))
        G = np.eye(6)
        G[3:, :3] = skew(R @ c)
        cov = G @ cov_c @ G.T
        cov = 0.5 * (cov + cov.T)
        n = 0
    else:
        check_rng(rng)
        n = check_integer(n_samples, "n_samples", minimum=2)
        if method == "first_order" and w is not None:
            raise InvalidValueError("the paper's first-order method is unweighted; use "
                                    "method='monte_carlo' or 'covariance' with weights")
        dx = _draw(cov_x, n, rng)
        dy = _draw(cov_y, n, rng)
        if method == "first_order":
            R_err, T_err = first_order_pose(x, y, dx, dy)
        else:
            R_err, T_err = absolute_orientation(x + dx, y + dy, weights=w, method=estimator)
        e = y - np.einsum("nij,kj->nki", R_err, x) - T_err[:, None, :]
        mean_error = float(np.linalg.norm(e, axis=-1).mean())
        rms = float(np.sqrt((e**2).sum(axis=-1).mean()))
        theta = np.concatenate([so3_log(R_err @ R.T), T_err - T], axis=-1)
        cov = np.cov(theta, rowvar=False)
        trms = None
        if tgt is not None:
            et = (R_err @ tgt) + T_err - (R @ tgt + T)
            trms = float(np.sqrt((et**2).sum(axis=-1).mean()))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return PosePrediction(method, mean_error, rms, cov, sd[:3], sd[3:], trms, n)


def validity_ratio(markers, sigma_probe, sigma_tracker):
    """``sigma / size``: the total marker error per axis over the probe's size.

    ``sigma^2 = sigma_probe^2 + sigma_tracker^2`` (the largest eigenvalue of each covariance where
    covariances are given), ``size`` the RMS distance of the markers from their centroid. The
    first-order prediction is trusted up to ``VALIDITY_LIMIT = 0.1`` (book, section "Where first
    order stops being adequate": there the predicted ``E`` is within 0.4 % of the exact one).

    Returns
    -------
    float
    """
    x, _ = _check_layout(markers)
    K = x.shape[0]
    s2 = sum(np.linalg.eigvalsh(marker_covariances(s, K, nm))[:, -1].max()
             for s, nm in ((sigma_probe, "sigma_probe"), (sigma_tracker, "sigma_tracker")))
    size = np.sqrt(((x - x.mean(axis=0)) ** 2).sum(axis=1).mean())
    return float(np.sqrt(s2) / size)


# ----------------------------------------------------------------------------------------------
# target registration error (Fitzpatrick, West & Maurer 1998)
# ----------------------------------------------------------------------------------------------


def principal_axes(markers):
    """Centroid, principal axes (columns) and RMS distances ``f_k`` of the markers from each axis.

    Parameters
    ----------
    markers : array_like (K, 3)

    Returns
    -------
    centroid : ndarray (3,)
    axes : ndarray (3, 3)
        Orthonormal columns: eigenvectors of the scatter matrix of the centred markers.
    f : ndarray (3,)
        ``f_k = sqrt(mean_i (||x~_i||^2 - (a_k . x~_i)^2))``.
    """
    x, _ = _check_layout(markers)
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
    fle = check_positive(fle, "fle", allow_zero=True)
    if np.ndim(fle) != 0:
        raise ShapeError(f"fle must be a scalar, got shape {np.shape(fle)}")
    rc = (r - c) @ axes
    d2 = (rc**2).sum(-1)[..., None] - rc**2
    N = len(markers)
    return np.sqrt(fle**2 / N * (1 + (d2 / f**2).sum(-1) / 3))


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------


def read_layout(path):
    """Read marker coordinates (mm) from a CSV file: one marker per row ``x,y,z``; an optional
    header line and ``#`` comment lines are skipped.

    Raises
    ------
    DataFormatError
        Text that is not UTF-8, rows that are not three finite numbers (naming file and line).
    InsufficientDataError, DegenerateGeometryError
        Fewer than three markers, coincident or collinear markers (naming the file and lines).
    """
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except UnicodeDecodeError as err:
        raise DataFormatError(f"{path}: not a UTF-8 text file ({err.reason} at byte "
                              f"{err.start})") from None
    rows, where = [], []
    header_seen = False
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
            raise DataFormatError(f"{path}, line {i}: not numeric: {line!r}") from None
        if len(vals) != 3:
            raise DataFormatError(f"{path}, line {i}: expected 3 columns x,y,z, got "
                                  f"{len(vals)}: {line!r}")
        if not all(np.isfinite(vals)):
            raise DataFormatError(f"{path}, line {i}: coordinates must be finite numbers, got "
                                  f"{line!r}")
        rows.append(vals)
        where.append(i)
    x = np.array(rows, dtype=float).reshape(-1, 3)
    lines_txt = f"lines {where[0]}-{where[-1]}" if where else "no marker lines"
    if x.shape[0] < 3:
        raise InsufficientDataError(f"{path} ({lines_txt}): a probe needs K >= 3 markers, got "
                                    f"K = {x.shape[0]}")
    try:
        _check_not_collinear(x, None, f"{x.shape[0]} markers")
    except DegenerateGeometryError as err:
        raise DegenerateGeometryError(f"{path} ({lines_txt}): {err}") from None
    return x


def _is_number(s):
    try:
        float(s)
    except ValueError:
        return False
    return True


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message):
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def _parse_tip(s):
    try:
        v = np.array([float(p) for p in s.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be three numbers X,Y,Z in mm, got {s!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be three finite numbers X,Y,Z in mm, got {s!r}")
    return v


def _sigma(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative number of mm, got {s!r}")
    if not np.isfinite(v * v * 1e6):
        raise argparse.ArgumentTypeError(f"{s} mm is too large to compute with")
    return v


def _int_in(lo, hi):
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {s!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be between {lo} and {hi}, got {v}")
        return v
    return parse


def _table(header, rows):
    """Right-aligned columns (the first left-aligned), each as wide as its widest cell."""
    widths = [max(len(r[j]) for r in [header] + rows) for j in range(len(header))]
    out = []
    for r in [header] + rows:
        cells = [r[0].ljust(widths[0])] + [c.rjust(wd) for c, wd in zip(r[1:], widths[1:])]
        out.append("  ".join(cells))
    return out


def _num(v):
    return f"{v:.4f}" if 1e-3 <= abs(v) < 1e5 or v == 0 else f"{v:.3e}"


def main(argv=None) -> int:
    """Command line: predicted pose error of a probe layout by each method side by side.

    Returns the exit code: 0 on success, 1 if the layout file cannot be used or the computation
    fails, 2 for bad arguments. Every error is one line on stderr naming what is wrong (and the
    file and line where it is); a warning on stderr says when sigma exceeds the validity limit of
    the first-order prediction.
    """
    ap = _Parser(
        prog="python -m pcvnotes.probes",
        description="Predict the pose error of a marker-based tracking probe "
        "(Davis, Clarkson & Rolland 2003; Fitzpatrick et al. 1998).",
    )
    ap.add_argument("layout", help="CSV file, one marker per row: x,y,z in mm")
    ap.add_argument("--sigma-probe", type=_sigma, required=True,
                    help="std per axis of the marker positions in the probe frame, mm (>= 0)")
    ap.add_argument("--sigma-tracker", type=_sigma, required=True,
                    help="std per axis of the tracker's marker measurements, mm (>= 0)")
    ap.add_argument("--tip", type=_parse_tip, default=None, help="tool tip X,Y,Z in mm")
    ap.add_argument("--samples", type=_int_in(2, 10**6), default=1000,
                    help="simulated poses, 2 to 1000000 (default 1000)")
    ap.add_argument("--seed", type=_int_in(0, 2**63 - 1), default=0,
                    help="seed of the simulations, a non-negative integer (default 0)")
    argv = list(sys.argv[1:] if argv is None else argv)
    i = 0
    while i < len(argv) - 1:  # "--tip -110,0,0": a negative first coordinate is not an option
        if argv[i] == "--tip":
            argv[i:i + 2] = ["--tip=" + argv[i + 1]]
        i += 1
    try:
        args = ap.parse_args(argv)
    except _UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        x = read_layout(args.layout)
    except OSError as exc:
        print(f"error: cannot read {args.layout}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except PcvNotesError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sp, st = args.sigma_probe, args.sigma_tracker
    # the sampled methods see the same draws, so their differences are the methods' own
    runs = [
        ("first order, stable (16)", dict(method="first_order")),
        ("Monte Carlo, Horn", dict(method="monte_carlo", estimator="horn")),
        ("Monte Carlo, SVD", dict(method="monte_carlo", estimator="svd")),
        ("closed-form covariance", dict(method="covariance")),
    ]
    tip = args.tip
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            preds = [predict_pose_error(x, sp, st, target=tip, n_samples=args.samples,
                                        rng=np.random.default_rng(args.seed), **kw)
                     for _, kw in runs]
            ratio = validity_ratio(x, sp, st)
            fle = np.sqrt(3 * (sp**2 + st**2))
            t_fitz = None if tip is None else float(tre(x, tip, fle))
    except (PcvNotesError, FloatingPointError) as exc:
        print(f"error: {args.layout}: the prediction failed: {exc}", file=sys.stderr)
        return 1
    print(f"probe: {x.shape[0]} markers from {args.layout}; sigma probe {sp:g} mm, "
          f"sigma tracker {st:g} mm (per axis); {args.samples} simulated poses")
    if ratio > VALIDITY_LIMIT:
        print(f"warning: sigma = {np.hypot(sp, st):.3g} mm is {ratio:.3g} times the probe size "
              f"(RMS distance of the markers from their centroid), above the validity limit "
              f"{VALIDITY_LIMIT:g} of the first-order model: the first-order and closed-form rows "
              "are not reliable, the Monte Carlo rows are", file=sys.stderr)
    header = ["method", "E (16) mm", "RMS mm", "rot std x deg", "y deg", "z deg",
              "trans std x mm", "y mm", "z mm"] + (["tip RMS mm"] if tip is not None else [])
    rows = []
    for (label, _), p in zip(runs, preds):
        row = [label, _num(p.mean_error), _num(p.rms_error)]
        row += [_num(v) for v in np.degrees(p.rotation_std)]
        row += [_num(v) for v in p.translation_std]
        if tip is not None:
            row.append(_num(p.target_rms))
        rows.append(row)
    for line in _table(header, rows):
        print(line)
    if tip is not None:
        print(f"Fitzpatrick TRE at tip (FLE = {_num(fle)} mm RMS): {_num(t_fitz)} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
