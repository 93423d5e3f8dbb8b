"""Rao's lemma, pre-calibration and in-situ self-calibration (Förstner, note 2).

The module collects what chapter 2 of the book needs and what a reader would reuse:

* Rao's Lemma 5a (note (2.5)-(2.9), book {eq}`rao-eq-modified`): the modified covariance matrix
  ``Sigma = X Gamma X^T + Sigma_0 Z Theta Z^T Sigma_0 + Sigma_0`` with ``Z^T X = 0`` leaves the
  weighted least squares estimate unchanged and changes its covariance to
  ``(X^T Sigma_0^-1 X)^-1 + Gamma`` (:func:`rao_covariance`, :func:`rao_parameter_covariance`).
* The footnote's equicorrelated mean (:func:`equicorrelated_mean_variance`).
* The four self-calibration models A-D of Sect. 2.4 on a simulated laser scan with a sparse
  surface design (:class:`SelfCalibration`, :func:`laser_scan_problem`, :func:`estimate_model`,
  :func:`table_covariances`), and the sparse machinery that makes model A fast: the selected
  (Takahashi) inverse :func:`selected_inverse`.
* Appendix 2.7: covariance matrices that reproduce a given mean and variance of two values
  (:func:`two_mean_special_solution`, :func:`generalized_mean_covariance`).

The chapter and the tests cross-check the dense estimates with :func:`pcvnotes.ghm.gauss_markov`.
"""

from dataclasses import dataclass
from time import perf_counter

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from ._supernodal import (
    _asymmetry,
    _block_offsets,
    _colcounts,
    _etree,
    _extract,
    _factor,
    _postorder,
    _scatter_input,
    _selinv,
    _supernodes,
    _symbolic,
    _unit_factor_csc,
)
from .errors import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    SingularMatrixError,
)
from .validation import (
    MAX_CONDITION,
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_matrices,
    check_option,
    check_positive,
    check_rng,
    check_vectors,
)

__all__ = [
    "rao_covariance",
    "rao_parameter_covariance",
    "equicorrelated_mean_variance",
    "conjugate_point",
    "weight_change_first_order",
    "selected_inverse",
    "ldl_factor",
    "SelfCalibration",
    "SelfCalibrationResult",
    "bilinear_surface_design",
    "scanner_calibration_design",
    "laser_scan_problem",
    "sample_scan",
    "estimate_model",
    "partial_calibration",
    "fusion_model",
    "table_covariances",
    "loewner_eigenvalues",
    "fit_model_a_sparse",
    "fit_model_c_dense",
    "two_mean_special_solution",
    "generalized_mean_covariance",
]


def _sym(a):
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _inv_spd(N, name="normal matrix"):
    """Inverse of a symmetric positive definite matrix, refusing numerically singular ones by a
    scale-free criterion: the Cholesky pivots of the diagonally equilibrated matrix (each the
    fraction of a variable's weight not explained by the ones before it) must exceed
    ``1 / MAX_CONDITION``."""
    d = np.diagonal(N, axis1=-2, axis2=-1)
    if np.any(~(d > 0)):
        raise SingularMatrixError(f"{name} is singular (a diagonal entry is {np.min(d):.3g})")
    s = 1.0 / np.sqrt(d)
    Ns = N * s[..., :, None] * s[..., None, :]
    try:
        Lc = np.linalg.cholesky(Ns)
    except np.linalg.LinAlgError:
        raise SingularMatrixError(f"{name} is singular or not positive definite") from None
    piv = np.diagonal(Lc, axis1=-2, axis2=-1) ** 2
    if np.any(piv * MAX_CONDITION < 1):
        raise SingularMatrixError(f"{name} is numerically singular (smallest relative pivot "
                                  f"{np.min(piv):.2g}, bound 1/{MAX_CONDITION:.0e}): the "
                                  "unknowns are not determined")
    Li = np.linalg.inv(Lc)
    inv = np.swapaxes(Li, -1, -2) @ Li
    return _sym(inv * s[..., :, None] * s[..., None, :])


def _check_symmetric(a, name, rtol=1e-9):
    scale = np.abs(a).max(initial=0.0)
    if np.abs(a - np.swapaxes(a, -1, -2)).max(initial=0.0) > rtol * scale:
        raise CovarianceError(f"{name} must be symmetric")
    return a


# --------------------------------------------------------------------------------------------
# Rao's lemma
# --------------------------------------------------------------------------------------------


def rao_covariance(X, cov0, gamma=None, Z=None, theta=None, check=True, rtol=1e-9):
    """Modified covariance matrix of Rao's Lemma 5a, note (2.7), book {eq}`rao-eq-modified`.

    ``Sigma = X Gamma X^T + Sigma_0 Z Theta Z^T Sigma_0 + Sigma_0``  with  ``Z^T X = 0``.

    Parameters
    ----------
    X : ndarray (N, U)
        Design matrix.
    cov0 : ndarray (N, N)
        Reference covariance ``Sigma_0`` (symmetric positive definite).
    gamma : ndarray (U, U), optional
        Symmetric ``Gamma`` (zero if omitted). It may be indefinite as long as Sigma stays
        positive definite.
    Z : ndarray (N, M), optional
        Matrix with ``Z^T X = 0`` (no second term if omitted).
    theta : ndarray (M, M), optional
        Symmetric ``Theta`` (identity if ``Z`` is given and ``theta`` omitted).
    check : bool
        Require ``Z^T X = 0`` (relative tolerance ``rtol``). Switch off to build counterexamples.

    Raises
    ------
    ShapeError, CovarianceError
        Also if ``Z^T X != 0`` while ``check`` is on, or if Sigma is not positive definite.
    """
    X = _check_design(X)
    n, u = X.shape
    cov0 = check_covariance(cov0, n, "cov0")
    out = cov0.copy()
    if gamma is not None:
        gamma = _check_symmetric(check_matrices(gamma, (u, u), "gamma"), "gamma", rtol)
        if gamma.ndim != 2:
            raise ShapeError(f"gamma must be ({u}, {u}), got {gamma.shape}")
        out = out + X @ gamma @ X.T
    if Z is not None:
        Z = check_matrices(Z, (n, None), "Z")
        if Z.ndim != 2:
            raise ShapeError(f"Z must be ({n}, m), got {Z.shape}")
        m = Z.shape[1]
        theta = np.eye(m) if theta is None else check_matrices(theta, (m, m), "theta")
        theta = _check_symmetric(theta, "theta", rtol)
        if check:
            zx = np.abs(Z.T @ X).max()
            scale = np.abs(Z).max() * np.abs(X).max() * n
            if zx > rtol * scale:
                raise CovarianceError(f"Rao's condition Z^T X = 0 of (2.7) is violated "
                                      f"(max |Z^T X| = {zx:.3g})")
        out = out + cov0 @ Z @ theta @ Z.T @ cov0
    return check_covariance(_sym(out), n, "Sigma of (2.7)")


def rao_parameter_covariance(X, cov0, gamma=None):
    """Covariance of the estimate under Rao's modified covariance, book {eq}`rao-eq-cov-gamma`.

    ``(X^T Sigma^-1 X)^-1 = (X^T Sigma_0^-1 X)^-1 + Gamma``: the ``Theta`` term of (2.7) does not
    enter, the ``Gamma`` term adds itself. This is the closed form of note (2.9) under (2.7).

    Raises
    ------
    ShapeError, NonFiniteError, ArgumentTypeError
        Shapes that do not fit, NaN/inf, complex input.
    SingularMatrixError
        If ``X`` does not have full column rank (``N_0`` numerically singular).
    CovarianceError
        If ``cov0`` is not a covariance, ``gamma`` is not symmetric, or the result is not
        positive definite.
    """
    X = _check_design(X)
    n, u = X.shape
    cov0 = check_covariance(cov0, n, "cov0")
    N0 = X.T @ np.linalg.solve(cov0, X)
    out = _inv_spd(_sym(N0), "N_0 = X^T Sigma_0^-1 X")
    if gamma is not None:
        gamma = _check_symmetric(check_matrices(gamma, (u, u), "gamma"), "gamma")
        if gamma.ndim != 2:
            raise ShapeError(f"gamma must be ({u}, {u}), got {gamma.shape}")
        out = out + gamma
    return check_covariance(_sym(out), u, "N_0^-1 + Gamma")


def _check_design(X):
    X = check_matrices(X, (None, None), "X")
    if X.ndim != 2:
        raise ShapeError(f"X must be a design matrix (N, U), got shape {X.shape}")
    if X.shape[0] < X.shape[1] or X.shape[1] == 0:
        raise InsufficientDataError(f"X has {X.shape[0]} rows for {X.shape[1]} unknowns")
    return X


def equicorrelated_mean_variance(sigma, rho, n):
    """Variance of the mean of ``n`` equicorrelated values, note 2 footnote 1.

    ``sigma_mu^2 = (1 + rho (n - 1)) sigma^2 / n``; the arithmetic mean is the best linear
    unbiased estimate by Rao's lemma (``Sigma_0 = sigma^2 (1 - rho) I``,
    ``Gamma = sigma^2 rho``). Book {eq}`rao-eq-equicorrelated`.

    Raises
    ------
    CovarianceError
        Unless ``-1/(n-1) <= rho <= 1`` (the covariance matrix is positive semidefinite only
        there; positive definite only in the open interval).
    InsufficientDataError
        If ``n < 1``.
    InvalidValueError, NonFiniteError, ArgumentTypeError
        If ``sigma`` is not positive and finite, or ``n`` not an integer.
    """
    sigma = check_positive(sigma, "sigma")
    rho = check_finite(rho, "rho")
    n = check_integer(n, "n")
    if n < 1:
        raise InsufficientDataError(f"need at least one value, got n = {n}")
    check_batch(sigma=(sigma, 0), rho=(rho, 0))
    lo = -1.0 / (n - 1) if n > 1 else -np.inf
    if np.any(rho < lo - 1e-15) or np.any(rho > 1 + 1e-15):
        raise CovarianceError(f"rho must lie in [-1/(n-1), 1] = [{lo:.4g}, 1] for n = {n}")
    return (1 + rho * (n - 1)) * np.square(sigma) / n


def conjugate_point(cov, x):
    """Point of the standard ellipse of ``cov`` (2x2, centred at 0) where the tangent is parallel
    to ``x`` (figure 2.1 of the note).

    Its direction ``u = Sigma x_perp`` is conjugate to ``x``: ``x^T Sigma^-1 u = 0``, the
    condition the residual of the weighted least squares fit satisfies. Batched over ``(..., 2)``.

    Raises
    ------
    DegenerateGeometryError
        If ``x`` is the zero vector (it has no direction).
    """
    cov = check_covariance(cov, 2, "cov")
    x = check_vectors(x, 2, "x")
    check_batch(cov=(cov, 2), x=(x, 1))
    if np.any(np.all(x == 0, axis=-1)):
        raise DegenerateGeometryError("x must not be the zero vector: it has no direction")
    x = x / np.abs(x).max(axis=-1, keepdims=True)   # scale-free: only the direction counts
    xp = np.stack([-x[..., 1], x[..., 0]], -1)
    u = (cov @ xp[..., None])[..., 0]
    w = np.einsum("...i,...i->...", u, np.linalg.solve(cov, u[..., None])[..., 0])
    return u / np.sqrt(w)[..., None]


def weight_change_first_order(X, W, dW, l):
    """First-order effect of a changed weight matrix on the estimate (note 2, footnote 2).

    ``theta(W + dW) ~ theta(W) + (X^T W X)^-1 X^T dW e``,  ``e = l - X theta(W)``.

    The note prints the correction with a minus sign for the same ``e``; book
    {ref}`rao-sec-koch` shows that the plus sign is right. Returns ``(theta(W), approximation)``.
    """
    X = _check_design(X)
    W = check_covariance(W, X.shape[0], "W")
    dW = _check_symmetric(check_matrices(dW, X.shape[:1] * 2, "dW"), "dW")
    if dW.ndim != 2:
        raise ShapeError(f"dW must be ({X.shape[0]}, {X.shape[0]}), got {dW.shape}")
    l = check_vectors(l, X.shape[0], "l")
    if l.ndim != 1:
        raise ShapeError(f"l must have shape ({X.shape[0]},), got {l.shape}")
    Ninv = _inv_spd(_sym(X.T @ W @ X))
    theta = Ninv @ (X.T @ W @ l)
    e = l - X @ theta
    return theta, theta + Ninv @ (X.T @ dW @ e)


# --------------------------------------------------------------------------------------------
# Sparse LDL^T and the selected (Takahashi) inverse
# --------------------------------------------------------------------------------------------


def _check_sparse_spd(N, name="N"):
    """A square, symmetric, finite scipy.sparse matrix as canonical CSC (sorted, no duplicates);
    the caller's matrix is never modified."""
    if not sps.issparse(N):
        raise ArgumentTypeError(f"{name} must be a scipy.sparse matrix, got {type(N).__name__}")
    if N.ndim != 2 or N.shape[0] != N.shape[1]:
        raise ShapeError(f"{name} must be square, got shape {N.shape}")
    if N.shape[0] == 0:
        raise ShapeError(f"{name} is empty")
    if np.iscomplexobj(N.data) or N.dtype.kind not in "biuf":
        raise ArgumentTypeError(f"{name} must have real entries, got dtype {N.dtype}")
    N = N.tocsc(copy=False) if N.format == "csc" else N.tocsc()
    if N.dtype != np.float64:
        N = N.astype(np.float64)
    if not N.has_canonical_format:
        N = N.copy()
        N.sum_duplicates()
    if not np.all(np.isfinite(N.data)):
        raise NonFiniteError(f"{name} contains NaN or inf")
    scale = np.abs(N.data).max(initial=0.0)
    asym = _asymmetry(N.indptr, N.indices, N.data)
    if asym < 0:  # the stored pattern is not symmetric (explicit zeros on one side only)
        asym = abs(N - N.T).max()
    if asym > 1e-10 * scale:
        raise CovarianceError(f"{name} is not symmetric (largest |N_ij - N_ji| = {asym:.3g}, "
                              f"largest entry {scale:.3g})")
    return N


def _mmd_order(N):
    """SuperLU's multiple minimum degree ordering of ``N + N^T``. scipy exposes SuperLU's
    orderings only with a factorization; an incomplete one that drops every fill entry costs
    about as much as the ordering itself."""
    lu = spla.spilu(N, drop_tol=np.inf, fill_factor=1, permc_spec="MMD_AT_PLUS_A",
                    diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    return np.argsort(lu.perm_c)


def _inverse_permutation(p):
    ip = np.empty(p.size, np.int64)
    ip[p] = np.arange(p.size)
    return ip


def _analyse(N, ordering):
    """Ordering, postordered elimination tree, column counts and supernodes of N."""
    n = N.shape[0]
    indptr, indices = N.indptr, N.indices
    lower = (N.nnz + n) // 2
    candidates = []
    if ordering in ("auto", "natural"):
        candidates.append(np.arange(n))
    if ordering in ("auto", "mmd"):
        candidates.append(None)
    best = None
    for p0 in candidates:
        if p0 is None:
            if best is not None and best[0] <= 1.2 * lower:
                break  # the natural ordering is within 20 % of the no-fill bound: keep it
            p0 = _mmd_order(N)
        parent0 = _etree(indptr, indices, p0, _inverse_permutation(p0))
        post = _postorder(parent0)
        perm = p0[post]
        iperm = _inverse_permutation(perm)
        ipost = _inverse_permutation(post)
        pp = parent0[post]
        parent = np.where(pp >= 0, ipost[np.maximum(pp, 0)], -1)
        counts = _colcounts(indptr, indices, perm, iperm, parent)
        nnz = int(counts.sum())
        if best is None or nnz < best[0]:
            best = (nnz, perm, iperm, parent, counts)
    nnz, perm, iperm, parent, counts = best
    sstart = _supernodes(parent, counts)
    snode, _, rptr, rind = _symbolic(indptr, indices, perm, iperm, parent, sstart)
    lptr = _block_offsets(sstart, rptr)
    return _Symbolic(perm, iperm, sstart, snode, rptr, rind, lptr, nnz - n)


@dataclass(frozen=True)
class _Symbolic:
    perm: np.ndarray
    iperm: np.ndarray
    sstart: np.ndarray
    snode: np.ndarray
    rptr: np.ndarray
    rind: np.ndarray
    lptr: np.ndarray
    nnz_L: int


def _cholesky(N, ordering):
    sym = _analyse(N, ordering)
    vals = _scatter_input(N.indptr, N.indices, N.data, sym.perm, sym.iperm, sym.sstart,
                          sym.snode, sym.rptr, sym.rind, sym.lptr)
    pivot = np.zeros(1)
    bad = _factor(vals, sym.sstart, sym.snode, sym.rptr, sym.rind, sym.lptr, pivot)
    if bad:
        j = bad - 1
        if abs(pivot[0]) * MAX_CONDITION <= N[sym.perm[j], sym.perm[j]]:
            raise SingularMatrixError(f"N is numerically singular (pivot {j} of the ordered "
                                      f"matrix vanishes to rounding: {pivot[0]:.2g})")
        raise CovarianceError(f"N is not positive definite (pivot {j} of the ordered matrix is "
                              f"{pivot[0]:.3g})")
    # scale-free singularity test: the pivot over the diagonal entry is the fraction of the
    # variable's weight not explained by the variables ordered before it
    piv = _diagonal_of_factor(sym.sstart, sym.lptr, vals) ** 2
    diag = N.diagonal()[sym.perm]
    if np.any(piv * MAX_CONDITION < diag):
        raise SingularMatrixError(f"N is numerically singular (smallest relative pivot "
                                  f"{np.min(piv / diag):.2g}, bound 1/{MAX_CONDITION:.0e})")
    return sym, vals


def _diagonal_of_factor(sstart, lptr, vals):
    w = np.diff(sstart)
    col = np.arange(sstart[-1]) - np.repeat(sstart[:-1], w)
    return vals[np.repeat(lptr[:-1], w) + col * np.repeat(w, w) + col]


def ldl_factor(N, ordering="auto"):
    """Sparse ``P N P^T = L D L^T`` with a fill-reducing ordering, by the book's supernodal
    Cholesky factorization.

    The ordering is the natural one when its factor has at most 20 % more nonzeros than the
    lower triangle of ``N`` (a banded matrix), else SuperLU's multiple minimum degree on
    ``N + N^T``; the elimination tree is postordered, columns with nested patterns are grouped
    into supernodes (dense blocks, CHOLMOD's relaxed amalgamation), and the factorization is a
    right-looking supernodal Cholesky ``N = L_c L_c^T`` with ``D = diag(L_c)^2``,
    ``L = L_c D^-1/2``.

    Parameters
    ----------
    N : scipy.sparse matrix (n, n)
        Symmetric positive definite.
    ordering : {"auto", "mmd", "natural"}

    Returns
    -------
    perm : ndarray (n,)
        ``N[perm][:, perm] = L D L^T``.
    L : scipy.sparse.csc_matrix
        Strictly lower triangular part of the unit lower factor, with the structural pattern of
        the supernodal factor (explicit zeros kept; the pattern is closed under the fill rule).
    d : ndarray (n,)
        Diagonal of D (all positive).

    Raises
    ------
    ArgumentTypeError, ShapeError, NonFiniteError
        N not a real square sparse matrix, or not finite.
    CovarianceError
        N not symmetric or not positive definite.
    SingularMatrixError
        N numerically singular (a relative pivot below ``1 / MAX_CONDITION``).
    """
    check_option(ordering, ("auto", "mmd", "natural"), "ordering")
    N = _check_sparse_spd(N)
    sym, vals = _cholesky(N, ordering)
    indptr, indices, data, d = _unit_factor_csc(sym.sstart, sym.rptr, sym.rind, sym.lptr, vals)
    n = N.shape[0]
    return sym.perm, sps.csc_matrix((data, indices, indptr), shape=(n, n)), d


def selected_inverse(N, return_info=False, ordering="auto"):
    """Entries of ``N^-1`` on the sparsity pattern of ``N``, without forming the dense inverse.

    Takahashi, Fagan & Chen (1973) recursion on the sparse factorization ``P N P^T = L D L^T``
    (cited in note 2, Sect. 2.4.2 (ii); book {ref}`rao-sec-selected`): with ``Z = (P N P^T)^-1``,
    for ``j = n-1, ..., 0`` and ``J`` the pattern of column j of L,

    ``Z[J, j] = -Z[J, J] L[J, j]``,   ``Z[j, j] = 1/d_j - L[J, j]^T Z[J, j]``,

    book {eq}`rao-eq-takahashi`. It runs blocked, one supernode ``S`` (columns with a common
    pattern ``R`` below them) at a time, with dense kernels (book {eq}`rao-eq-takahashi-block`):
    ``Z[R, S] = -Z[R, R] Lhat[R, S]``, ``Z[S, S] = D_S^-1 - Lhat[R, S]^T Z[R, S]``, where
    ``Lhat[R, S] = L_c[R, S] L_c[S, S]^-1`` and ``D_S = L_c[S, S] L_c[S, S]^T`` come from the
    supernodal Cholesky factor of :func:`ldl_factor`. The factor is overwritten by Z in place,
    so the memory is that of the factor. Only entries on the (closed) pattern of ``L + L^T``
    are computed; it contains the pattern of N. The cost grows like that of the factorization.

    Parameters
    ----------
    N : scipy.sparse matrix (n, n)
        Symmetric positive definite.
    return_info : bool
        Also return a dict with ``nnz_N``, ``nnz_L`` (strictly lower factor incl. fill),
        ``perm``, ``supernodes`` and ``stored`` (entries of the supernodal blocks).
    ordering : {"auto", "mmd", "natural"}
        Fill-reducing ordering, see :func:`ldl_factor`.

    Returns
    -------
    scipy.sparse.csc_matrix (n, n)
        ``(N^-1)_ij`` for every structurally nonzero ``N_ij`` (N's pattern), zero elsewhere.

    Raises
    ------
    ArgumentTypeError, ShapeError, NonFiniteError, CovarianceError, SingularMatrixError
        As :func:`ldl_factor`.
    """
    check_option(ordering, ("auto", "mmd", "natural"), "ordering")
    N = _check_sparse_spd(N)
    sym, vals = _cholesky(N, ordering)
    _selinv(vals, sym.sstart, sym.snode, sym.rptr, sym.rind, sym.lptr)
    out = _extract(N.indptr, N.indices, sym.perm, sym.iperm, sym.sstart, sym.snode, sym.rptr,
                   sym.rind, sym.lptr, vals)
    res = sps.csc_matrix((out, N.indices.copy(), N.indptr.copy()), shape=N.shape)
    if return_info:
        return res, {"nnz_N": int(N.nnz), "nnz_L": sym.nnz_L, "perm": sym.perm,
                     "supernodes": int(sym.sstart.size - 1), "stored": int(sym.lptr[-1])}
    return res


# --------------------------------------------------------------------------------------------
# Self-calibration: the four models of Sect. 2.4
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SelfCalibration:
    """Linear self-calibration problem of note 2, Sect. 2.4, with ``C = C_a`` (2.42).

    ``E(y) = B y_obj + C c`` (2.27), ``D(y | A) = Sigma_0`` block diagonal (2.18),
    ``D(y | C) = Sigma_0 + C Sigma_ca C^T`` (2.19), prior ``c_a ~ N(c, Sigma_ca)`` (2.13).

    Attributes
    ----------
    B : scipy.sparse.csr_matrix (n, Y)
        Sparse design of the object (surface) parameters.
    C : ndarray (n, Cn)
        Dense design of the calibration parameters (acts on all points).
    cov0_blocks : ndarray (I, b, b)
        Blocks of the block-diagonal ``Sigma_0 = Sigma_yy,p``; ``n = I b``.
    cov_ca : ndarray (Cn, Cn)
        Covariance ``Sigma_ca`` of the prior calibration.
    """

    B: object
    C: np.ndarray
    cov0_blocks: np.ndarray
    cov_ca: np.ndarray

    def __post_init__(self):
        if not sps.issparse(self.B):
            raise ArgumentTypeError(f"B must be a scipy.sparse matrix, got {type(self.B).__name__}")
        if not np.all(np.isfinite(self.B.data)):
            raise NonFiniteError("B contains NaN or inf")
        n, _ = self.B.shape
        C = check_matrices(self.C, (n, None), "C")
        blocks = check_covariance(self.cov0_blocks, None, "cov0_blocks")
        if blocks.ndim != 3 or blocks.shape[0] * blocks.shape[1] != n:
            raise ShapeError(f"cov0_blocks must have shape (I, b, b) with I b = n = {n}, "
                             f"got {blocks.shape}")
        cov_ca = check_covariance(self.cov_ca, C.shape[1], "cov_ca")
        object.__setattr__(self, "B", sps.csr_matrix(self.B, dtype=float))
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "cov0_blocks", blocks)
        object.__setattr__(self, "cov_ca", cov_ca)

    @property
    def n(self):
        """Number of observations."""
        return self.B.shape[0]

    @property
    def n_obj(self):
        """Number Y of object parameters."""
        return self.B.shape[1]

    @property
    def n_cal(self):
        """Number C of calibration parameters."""
        return self.C.shape[1]

    @property
    def X(self):
        """Sparse design ``X = [B, C]`` (2.27)."""
        return sps.hstack([self.B, sps.csr_matrix(self.C)], format="csr")

    @property
    def W0(self):
        """Sparse block-diagonal weight matrix ``W_0 = Sigma_0^-1`` (2.16)."""
        return sps.block_diag(np.linalg.inv(self.cov0_blocks), format="csr")

    @property
    def cov0(self):
        """Sparse block-diagonal ``Sigma_0`` (2.18)."""
        return sps.block_diag(self.cov0_blocks, format="csr")

    def cov_full(self):
        """Dense fully populated ``Sigma = Sigma_0 + C Sigma_ca C^T`` (2.19), (2.41)."""
        return _sym(self.cov0.toarray() + self.C @ self.cov_ca @ self.C.T)

    def normal_matrix(self, prior=False):
        """Sparse normal matrix ``N_0`` (2.29), or ``M_0`` (2.35) if ``prior``."""
        X = self.X
        N = (X.T @ self.W0 @ X).tocsc()
        if prior:
            pad = sps.block_diag([sps.csc_matrix((self.n_obj, self.n_obj)),
                                  sps.csc_matrix(np.linalg.inv(self.cov_ca))], format="csc")
            N = (N + pad).tocsc()
        return _sym_sparse(N)

    def split(self, theta):
        """``(y_obj, c)`` parts of ``theta (..., Y + C)``."""
        theta = np.asarray(theta)
        return theta[..., :self.n_obj], theta[..., self.n_obj:]


def _sym_sparse(N):
    N = ((N + N.T) * 0.5).tocsc()
    N.sort_indices()
    return N


@dataclass(frozen=True)
class SelfCalibrationResult:
    """Estimate of one self-calibration model.

    Attributes
    ----------
    model : str
        ``"A"``, ``"B"``, ``"C"`` or ``"D"``.
    theta : ndarray (..., Y + C)
        Estimated ``(y_obj, c)``; batch axes of the observations are kept.
    cov_theta : ndarray (Y + C, Y + C)
        Theoretical covariance of the estimate *under the model's own stochastic assumptions*:
        A ``N_0^-1`` (2.31), B ``M_0^-1`` (2.35), C ``(X^T Sigma^-1 X)^-1`` (2.9),
        D ``(X_D^T Sigma_D^-1 X_D)^-1``.
    """

    model: str
    theta: np.ndarray
    cov_theta: np.ndarray


def _check_problem(sc):
    if not isinstance(sc, SelfCalibration):
        raise ArgumentTypeError(f"sc must be a SelfCalibration, got {type(sc).__name__}")
    return sc


def fusion_model(sc):
    """Design and observation covariances of the fusion models B and D.

    Returns ``X_D = [[B, C], [0, I]]`` (2.32), (2.53), the covariance (2.33) of model B and the
    joint covariance (2.23) = (2.54) of model D, all dense, for the observations ``(y, c_a)``.
    """
    _check_problem(sc)
    Y, Cn = sc.n_obj, sc.n_cal
    X = sc.X.toarray()
    XD = np.block([[X], [np.zeros((Cn, Y)), np.eye(Cn)]])
    cov0 = sc.cov0.toarray()
    covB = np.block([[cov0, np.zeros((sc.n, Cn))], [np.zeros((Cn, sc.n)), sc.cov_ca]])
    G = np.vstack([sc.C, np.eye(Cn)])
    covD = np.block([[cov0, np.zeros((sc.n, Cn))], [np.zeros((Cn, sc.n + Cn))]])
    covD = _sym(covD + G @ sc.cov_ca @ G.T)
    return XD, covB, covD


def _gls_dense(X, y, cov):
    """Generalized least squares with one dense covariance for a batch of observations.

    Same estimator as :func:`pcvnotes.ghm.gauss_markov` (which the tests compare with), but the
    Cholesky factor of ``cov`` is computed once for all Monte Carlo samples.
    """
    try:
        Lc = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise CovarianceError("covariance of the observations is not positive definite") from None
    A = np.linalg.solve(Lc, X)
    b = np.linalg.solve(Lc, y.reshape(-1, y.shape[-1]).T)
    cov_x = _inv_spd(_sym(A.T @ A))
    theta = (cov_x @ (A.T @ b)).T.reshape(y.shape[:-1] + (X.shape[1],))
    return theta, _sym(cov_x)


def estimate_model(sc, y, model, c_a=None):
    """Estimate ``theta = (y_obj, c)`` with one of the models A-D of note 2, Sect. 2.4.

    * ``"A"`` (2.27)-(2.31): sparse normal equations with the block-diagonal ``Sigma_0``.
    * ``"B"`` (2.32)-(2.36): sparse normal equations with the prior ``c_a`` as observations.
    * ``"C"`` (2.40)-(2.41): dense generalized least squares with the full ``Sigma``.
    * ``"D"`` (2.53)-(2.54): dense generalized least squares of ``(y, c_a)`` with the joint
      covariance (2.23).

    Parameters
    ----------
    sc : SelfCalibration
    y : ndarray (..., n)
        Observations; leading axes are batch axes (Monte Carlo samples).
    model : {"A", "B", "C", "D"}
    c_a : ndarray (..., C), optional
        Prior calibration values; required for B and D.

    Returns
    -------
    SelfCalibrationResult

    Raises
    ------
    ArgumentTypeError, ShapeError, NonFiniteError, InvalidValueError
        Wrong problem type, shapes, NaN/inf, or an unknown model.
    """
    _check_problem(sc)
    model = check_option(model, ("A", "B", "C", "D"), "model")
    y = check_vectors(y, sc.n, "y")
    if model in ("B", "D"):
        if c_a is None:
            raise ShapeError(f"model {model} needs the prior calibration c_a")
        c_a = check_vectors(c_a, sc.n_cal, "c_a")
        check_batch(y=(y, 1), c_a=(c_a, 1))
    if model in ("A", "B"):
        N = sc.normal_matrix(prior=model == "B")
        rhs = (sc.X.T @ (sc.W0 @ y.reshape(-1, sc.n).T)).T      # (K, U): n_0 of (2.30)
        if model == "B":
            wc = np.linalg.solve(sc.cov_ca, c_a.reshape(-1, sc.n_cal).T).T
            rhs = rhs + np.hstack([np.zeros((rhs.shape[0], sc.n_obj)),
                                   np.broadcast_to(wc, (rhs.shape[0], sc.n_cal))])  # (2.36)
        try:
            lu = spla.splu(N, permc_spec="MMD_AT_PLUS_A")
        except RuntimeError as exc:
            raise SingularMatrixError(f"normal matrix of model {model} is singular") from exc
        theta = lu.solve(np.ascontiguousarray(rhs.T)).T.reshape(y.shape[:-1] + (N.shape[0],))
        cov = _sym(lu.solve(np.eye(N.shape[0])))
        return SelfCalibrationResult(model, theta, cov)
    if model == "C":
        theta, cov = _gls_dense(sc.X.toarray(), y, sc.cov_full())
        return SelfCalibrationResult(model, theta, cov)
    if model == "D":
        XD, _, covD = fusion_model(sc)
        lb = np.concatenate([y, np.broadcast_to(c_a, y.shape[:-1] + (sc.n_cal,))], axis=-1)
        theta, cov = _gls_dense(XD, lb, covD)
        return SelfCalibrationResult(model, theta, cov)


def partial_calibration(sc, y, C1, c_a1, c_a2, cov_ca1=None):
    """Self-calibration with partly fixed calibration values, note Remark 2 of Sect. 2.4.3,
    (2.37)-(2.39), book {ref}`rao-sec-partial`.

    The observations carry the effect ``C1 c_a1 + C2 c_a2`` (2.37) of two groups of calibration
    values; ``c_a1`` are fixed values used only to correct the observations, and ``C2 = C`` of
    the problem, so (2.38) becomes (2.39): ``(y + C1 c_a1) + v = B y_obj + C (c - c_a2)``.
    The sparse model A estimates ``(y_obj, Delta c)`` from the corrected observations, and
    ``c = c_a2 + Delta c``.

    Parameters
    ----------
    sc : SelfCalibration
    y : ndarray (..., n)
        Observations (leading axes are batch axes).
    C1 : ndarray (n, C1)
        Effect of the fixed calibration values on the observations.
    c_a1 : ndarray (..., C1)
        The fixed values.
    c_a2 : ndarray (..., C)
        Prior values of the estimated calibration parameters.
    cov_ca1 : ndarray (C1, C1), optional
        Covariance of the error of ``c_a1``. The fixed values then add ``C1 Sigma C1^T`` to the
        covariance of the observations, which is *not* of Rao's form (2.7) unless ``C1`` lies in
        the column space of ``X``; the returned covariance is the sandwich of model A's
        estimator with it. Without it, model A's ``N_0^-1`` (2.31).

    Returns
    -------
    SelfCalibrationResult
        ``theta = (y_obj, c)`` and its covariance (model ``"A2"``).
    """
    _check_problem(sc)
    y = check_vectors(y, sc.n, "y")
    C1 = check_matrices(C1, (sc.n, None), "C1")
    if C1.ndim != 2:
        raise ShapeError(f"C1 must be ({sc.n}, C1), got {C1.shape}")
    c_a1 = check_vectors(c_a1, C1.shape[1], "c_a1")
    c_a2 = check_vectors(c_a2, sc.n_cal, "c_a2")
    check_batch(y=(y, 1), c_a1=(c_a1, 1), c_a2=(c_a2, 1))
    corrected = y + c_a1 @ C1.T                                                  # (2.39)
    res = estimate_model(sc, corrected, "A")
    theta = np.concatenate([res.theta[..., :sc.n_obj],
                            res.theta[..., sc.n_obj:] + c_a2], axis=-1)           # c = c_a2 + dc
    cov = res.cov_theta
    if cov_ca1 is not None:
        cov_ca1 = check_covariance(cov_ca1, C1.shape[1], "cov_ca1")
        H = cov @ (sc.X.T @ (sc.W0 @ C1))                                         # (U, C1)
        cov = _sym(cov + H @ cov_ca1 @ H.T)
    return SelfCalibrationResult("A2", theta, cov)


def table_covariances(sc):
    """Closed forms of note Tables 2.1/2.2 for ``C = C_a`` (dense, for checking).

    * A: ``N_0^-1`` (2.31)
    * B: ``M_0^-1`` (2.35)
    * C: ``N_0^-1 + [0; I] Sigma_ca [0, I]`` (2.50)-(2.52)
    * D: ``blockdiag((B^T W_0 B)^-1, Sigma_ca)`` (2.64)

    Returns
    -------
    dict
        Keys ``"A"``, ``"B"``, ``"C"``, ``"D"``; values ndarray (Y + C, Y + C).
    """
    _check_problem(sc)
    Y, Cn = sc.n_obj, sc.n_cal
    N0 = sc.normal_matrix().toarray()
    M0 = sc.normal_matrix(prior=True).toarray()
    A = _inv_spd(N0, "N_0")
    E = np.zeros((Y + Cn, Y + Cn))
    E[Y:, Y:] = sc.cov_ca
    D = np.zeros_like(E)
    D[:Y, :Y] = _inv_spd(N0[:Y, :Y], "B^T W_0 B")
    D[Y:, Y:] = sc.cov_ca
    return {"A": A, "B": _inv_spd(M0, "M_0"), "C": A + E, "D": _sym(D)}


def loewner_eigenvalues(A, B):
    """Eigenvalues of ``A - B`` (symmetrized), ascending: ``A >= B`` in the Loewner order iff all
    are >= 0."""
    A = check_finite(A, "A")
    B = check_finite(B, "B")
    if A.shape != B.shape or A.ndim != 2 or A.shape[0] != A.shape[1] or A.size == 0:
        raise ShapeError(f"need two square matrices of one shape, got {A.shape} and {B.shape}")
    return np.linalg.eigvalsh(_sym(A - B))


def bilinear_surface_design(u, v, knots):
    """Sparse design of a bilinear tensor-product spline height field on ``[0, 1]^2``.

    ``h(u, v) = sum_k beta_k phi_k(u, v)`` with hat functions on ``knots x knots`` uniformly
    spaced knots; each row has at most four nonzeros. Coefficient ``k = i_u * knots + i_v``.

    Raises
    ------
    ShapeError
        If ``u`` and ``v`` differ in length or are empty.
    InvalidValueError
        If a coordinate lies outside ``[0, 1]`` or ``knots < 2``.
    """
    u = check_finite(u, "u").ravel()
    v = check_finite(v, "v").ravel()
    if u.shape != v.shape or u.size == 0:
        raise ShapeError(f"u and v must have one, nonzero length, got {u.size} and {v.size}")
    knots = check_integer(knots, "knots", minimum=2)
    if np.any((u < 0) | (u > 1) | (v < 0) | (v > 1)):
        raise InvalidValueError("surface coordinates must lie in [0, 1]")
    h = knots - 1
    iu = np.minimum((u * h).astype(int), h - 1)
    iv = np.minimum((v * h).astype(int), h - 1)
    fu, fv = u * h - iu, v * h - iv
    rows = np.repeat(np.arange(u.size), 4)
    cols = np.stack([iu * knots + iv, (iu + 1) * knots + iv,
                     iu * knots + iv + 1, (iu + 1) * knots + iv + 1], -1).ravel()
    vals = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], -1).ravel()
    return sps.csr_matrix((vals, (rows, cols)), shape=(u.size, knots * knots))


def scanner_calibration_design(u, v, stations, station_index, extent=10.0):
    """Calibration design ``C_a`` of heights observed by a terrestrial laser scanner.

    Three calibration parameters act on every point (linearized, nominal height 0, heights and
    effects in mm, positions in m, ``extent`` the side of the square patch in m):

    1. range offset ``k_0`` [mm]: height change ``-k_0 sin(e) = -k_0 H / rho``,
    2. range scale ``k_1`` [mm/m]: ``-k_1 rho sin(e) = -k_1 H``,
    3. vertical index error ``k_2`` [mrad]: ``-k_2 rho cos(e) = -k_2 d``,

    with the station height H, horizontal distance d, slant range rho and depression angle e.

    Parameters
    ----------
    u, v : ndarray (n,)
        Surface coordinates in [0, 1].
    stations : ndarray (S, 3)
        Station positions (m), the third coordinate the height above the surface.
    station_index : ndarray (n,) of int
        Which station observed each point.
    """
    st = check_matrices(stations, (None, 3), "stations")
    if st.ndim != 2 or st.shape[0] == 0:
        raise ShapeError(f"stations must be (S, 3), got {st.shape}")
    if np.any(st[:, 2] <= 0):
        raise InvalidValueError("station heights (third coordinate) must be positive")
    u = check_finite(u, "u").ravel()
    v = check_finite(v, "v").ravel()
    idx = np.asarray(station_index)
    if idx.dtype.kind not in "iu":
        raise ArgumentTypeError(f"station_index must be integers, got dtype {idx.dtype}")
    idx = idx.ravel()
    if not (u.size == v.size == idx.size) or u.size == 0:
        raise ShapeError(f"u, v and station_index must have one, nonzero length, got "
                         f"{u.size}, {v.size}, {idx.size}")
    if np.any((idx < 0) | (idx >= st.shape[0])):
        raise InvalidValueError(f"station_index must lie in [0, {st.shape[0]})")
    extent = check_positive(extent, "extent")
    pu, pv = u * extent, v * extent
    d = np.hypot(pu - st[idx, 0], pv - st[idx, 1])
    H = st[idx, 2]
    rho = np.hypot(d, H)
    return np.stack([-H / rho, -H, -d], -1)


def laser_scan_problem(rng, n_points, knots, block=3, sigma=1.0, rho_block=0.3,
                       cal_std=(0.5, 0.3, 0.2), stations=None, extent=10.0):
    """Simulated laser-scanner self-calibration problem (book Sect. {ref}`rao-sec-models`).

    ``n_points`` heights on a ``extent x extent`` m patch, observed from the stations in turn
    (random positions, sorted along scan lines), grouped into blocks of ``block`` consecutive
    samples with correlation ``rho_block`` and standard deviations growing with the range
    (``sigma`` mm at 10 m). Surface: bilinear spline with ``knots x knots`` coefficients.

    Returns
    -------
    SelfCalibration, dict
        The problem, and geometry ``{"u", "v", "station", "stations"}``.

    Raises
    ------
    InsufficientDataError
        If ``n_points`` is not a positive multiple of ``block`` or too small for the unknowns.
    """
    check_rng(rng)
    if stations is None:
        stations = np.array([[-3.0, 5.0, 1.5], [13.0, 3.0, 2.5], [5.0, 14.0, 2.0]])
    stations = check_matrices(stations, (None, 3), "stations")
    n_points = check_integer(n_points, "n_points")
    knots = check_integer(knots, "knots", minimum=2)
    block = check_integer(block, "block", minimum=1)
    sigma = check_positive(sigma, "sigma")
    extent = check_positive(extent, "extent")
    cal_std = check_positive(cal_std, "cal_std")
    if np.ndim(cal_std) != 1 or np.size(cal_std) != 3:
        raise ShapeError(f"cal_std must hold 3 standard deviations, got {np.shape(cal_std)}")
    rho_block = float(check_finite(rho_block, "rho_block"))
    if not (-1.0 / max(block - 1, 1) < rho_block < 1):
        raise CovarianceError(f"rho_block = {rho_block} does not give a positive definite block")
    if n_points <= 0 or n_points % block:
        raise InsufficientDataError(f"n_points = {n_points} must be a positive multiple of "
                                    f"block = {block}")
    if n_points < knots * knots + 3:
        raise InsufficientDataError("fewer observations than unknowns")
    u = rng.uniform(0, 1, n_points)
    v = rng.uniform(0, 1, n_points)
    n_blocks = n_points // block                  # whole blocks per station: no block straddles
    station = np.repeat(np.arange(n_blocks) * len(stations) // n_blocks, block)
    order = np.lexsort((u, np.round(v * 20), station))   # scan lines: station, row, column
    u, v = u[order], v[order]
    B = bilinear_surface_design(u, v, knots)
    C = scanner_calibration_design(u, v, stations, station, extent)
    d = np.hypot(u * extent - stations[station, 0], v * extent - stations[station, 1])
    std = sigma * np.hypot(d, stations[station, 2]) / 10.0
    std = std.reshape(-1, block)
    R = (1 - rho_block) * np.eye(block) + rho_block * np.ones((block, block))
    blocks = std[:, :, None] * R * std[:, None, :]
    cov_ca = np.diag(np.asarray(cal_std, dtype=float) ** 2)
    return (SelfCalibration(B, C, blocks, cov_ca),
            {"u": u, "v": v, "station": station, "stations": stations})


def sample_scan(sc, theta, rng, size, joint=True):
    """Monte Carlo observations of the self-calibration problem.

    ``y = X theta + e_p (+ C f)``, ``c_a = c + f`` with ``e_p ~ N(0, Sigma_0)`` and
    ``f ~ N(0, Sigma_ca)``. With ``joint`` the same calibration deviation f acts on the points
    and on the prior, the generative model (2.21)-(2.23) of models C and D; without, the points
    are independent of the prior, the model (2.20) of models A and B.

    Returns
    -------
    y : ndarray (size, n)
    c_a : ndarray (size, C)
    """
    _check_problem(sc)
    theta = check_vectors(theta, sc.n_obj + sc.n_cal, "theta")
    if theta.ndim != 1:
        raise ShapeError(f"theta must have shape ({sc.n_obj + sc.n_cal},), got {theta.shape}")
    check_rng(rng)
    size = check_integer(size, "size", minimum=1)
    I, b, _ = sc.cov0_blocks.shape
    Lb = np.linalg.cholesky(sc.cov0_blocks)
    e = np.einsum("ijk,sik->sij", Lb, rng.standard_normal((size, I, b))).reshape(size, sc.n)
    f = rng.standard_normal((size, sc.n_cal)) @ np.linalg.cholesky(sc.cov_ca).T
    mean = sc.X @ theta
    y = mean[None] + e
    if joint:
        y = y + f @ sc.C.T
    c_a = theta[sc.n_obj:][None] + f
    return y, c_a


def fit_model_a_sparse(sc, y):
    """Model A the efficient way (note Sect. 2.4.2 (i), (ii)): sparse normal equations, sparse
    solve, and the covariance of model C on N's pattern from the selected inverse plus
    ``Sigma_ca`` on the calibration block, (2.52).

    Returns
    -------
    theta : ndarray (U,)
    cov_sel : scipy.sparse.csc_matrix
        Selected entries of ``D(theta | C)`` on the pattern of ``N_0``.
    info : dict
        ``nnz_N``, ``nnz_L``, ``bytes`` (storage of N_0 and L), ``seconds``.
    """
    _check_problem(sc)
    y = check_vectors(y, sc.n, "y")
    if y.ndim != 1:
        raise ShapeError(f"y must have shape ({sc.n},), got {y.shape}")
    t0 = perf_counter()
    N = sc.normal_matrix()
    rhs = sc.X.T @ (sc.W0 @ y)
    theta = spla.splu(N, permc_spec="MMD_AT_PLUS_A").solve(rhs)
    Zs, info = selected_inverse(N, return_info=True)
    Y = sc.n_obj
    pad = sps.block_diag([sps.csc_matrix((Y, Y)), sps.csc_matrix(sc.cov_ca)], format="csc")
    cov_sel = (Zs + pad).tocsc()
    seconds = perf_counter() - t0
    nbytes = 12 * (N.nnz + info["nnz_L"])          # 8-byte value + 4-byte index per entry
    return theta, cov_sel, {"nnz_N": info["nnz_N"], "nnz_L": info["nnz_L"], "bytes": nbytes,
                            "seconds": seconds}


def fit_model_c_dense(sc, y):
    """Model C the direct way: dense fully populated ``Sigma`` (2.41), Cholesky, GLS.

    Returns ``theta``, the dense ``D(theta | C) = (X^T Sigma^-1 X)^-1`` and an info dict with
    ``bytes`` (storage of the dense Sigma) and ``seconds``.
    """
    _check_problem(sc)
    y = check_vectors(y, sc.n, "y")
    if y.ndim != 1:
        raise ShapeError(f"y must have shape ({sc.n},), got {y.shape}")
    t0 = perf_counter()
    S = sc.cov_full()
    Lc = np.linalg.cholesky(S)
    X = sc.X.toarray()
    A = np.linalg.solve(Lc, X)
    b = np.linalg.solve(Lc, y)
    cov = _inv_spd(_sym(A.T @ A))
    theta = cov @ (A.T @ b)
    seconds = perf_counter() - t0
    return theta, _sym(cov), {"bytes": 8 * S.size, "seconds": seconds}


# --------------------------------------------------------------------------------------------
# Appendix 2.7: covariance matrices reproducing a given mean and variance of two values
# --------------------------------------------------------------------------------------------


def _not_scalar(name):
    raise ShapeError(f"{name} must be a scalar")


def two_mean_special_solution(l1, l2, x, v, k):
    """Covariance ``sigma^2 [[1, rho k], [rho k, k^2]]`` (2.72) of two values ``(l1, l2)`` whose
    weighted mean is ``x`` with variance ``v``: ``sigma^2`` from (2.79), ``rho`` from (2.81).

    Returns
    -------
    sigma2, rho, cov : float, float, ndarray (2, 2)

    Raises
    ------
    DegenerateGeometryError
        If ``l1 + l2 = 2 x`` (then rho is undetermined).
    CovarianceError
        If the resulting matrix is not a covariance (``sigma2 <= 0`` or ``|rho| >= 1``): ``k``
        is outside its admissible range, e.g. (0.5, 1) for the case (2.83)/(2.84).
    InvalidValueError, NonFiniteError, ArgumentTypeError
        Non-finite or non-scalar data, ``v <= 0`` or ``k <= 0``.
    """
    l1, l2, x = (float(check_finite(a, nm)) if np.ndim(a) == 0 else _not_scalar(nm)
                 for a, nm in ((l1, "l1"), (l2, "l2"), (x, "x")))
    v = check_positive(v, "v")
    k = check_positive(k, "k")
    if np.ndim(v) or np.ndim(k):
        raise ShapeError("v and k must be scalars")
    if l1 == l2:
        raise DegenerateGeometryError("l1 = l2: every weighting returns the same mean")
    scale = abs(l1) + abs(l2) + 2 * abs(x)
    if abs(l1 + l2 - 2 * x) <= 1e-12 * scale:
        raise DegenerateGeometryError("rho of (2.81) is undetermined (l1 + l2 = 2 x)")
    den = k * (l1 + l2 - 2 * x)
    rho = (l2 - x + k**2 * (l1 - x)) / den
    sden = k**2 * (l1 - x) ** 2 - (l2 - x) ** 2
    if abs(sden) <= 1e-12 * (k**2 * (l1 - x) ** 2 + (l2 - x) ** 2):
        raise CovarianceError("sigma^2 of (2.79) is infinite for this k")
    sigma2 = v * (l1 - l2) * (l1 + l2 - 2 * x) / sden
    if not (sigma2 > 0 and abs(rho) < 1):
        raise CovarianceError(f"k = {k:.4g} is not admissible: sigma^2 = {sigma2:.4g}, "
                              f"rho = {rho:.4g}")
    cov = sigma2 * np.array([[1.0, rho * k], [rho * k, k**2]])
    return float(sigma2), float(rho), cov


def generalized_mean_covariance(x, y, theta, v, f):
    """Covariances with conjugate diameters along ``x`` and along the residual, (2.85)-(2.88).

    ``Sigma(f) = s^2 x x^T / (x^T x) + f^2 r r^T / (r^T r)``,  ``r = x theta - y``,

    with ``s^2 = v x^T x`` so that weighted least squares of ``E(y) = x theta`` returns the
    estimate ``theta`` with variance ``v`` (the note leaves ``s`` = sigma unspecified; it is the
    standard deviation of the fitted *point* along the line, not of theta). Batched over ``f``.

    Raises
    ------
    DegenerateGeometryError
        If ``y`` lies on the line (``r = 0``) or ``x`` and ``r`` are parallel.
    """
    x = check_vectors(x, 2, "x")
    y = check_vectors(y, 2, "y")
    if x.ndim != 1 or y.ndim != 1:
        raise ShapeError(f"x and y must have shape (2,), got {x.shape} and {y.shape}")
    if np.ndim(theta) or np.ndim(v):
        raise ShapeError("theta and v must be scalars")
    theta = float(check_finite(theta, "theta"))
    v = check_positive(v, "v")
    f = np.asarray(check_positive(f, "f"))
    r = x * theta - y
    rr, xx = r @ r, x @ x
    if rr <= 1e-300 * max(xx, 1.0) or abs(x @ r) ** 2 >= (1 - 1e-12) * rr * xx:
        raise DegenerateGeometryError("y on the line x theta, or residual parallel to x")
    s2 = v * xx
    return (s2 * np.outer(x, x) / xx + (f[..., None, None] ** 2) * np.outer(r, r) / rr)
