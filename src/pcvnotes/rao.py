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

from .errors import (
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    ShapeError,
    SingularMatrixError,
)
from .validation import check_covariance, check_finite, check_matrices, check_vectors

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
    X = check_matrices(X, (None, None), "X")
    n, u = X.shape
    cov0 = check_covariance(cov0, n, "cov0")
    out = cov0.copy()
    if gamma is not None:
        gamma = check_matrices(gamma, (u, u), "gamma")
        if not np.allclose(gamma, gamma.T, rtol=rtol, atol=0):
            raise CovarianceError("gamma must be symmetric")
        out = out + X @ gamma @ X.T
    if Z is not None:
        Z = check_matrices(Z, (n, None), "Z")
        m = Z.shape[1]
        theta = np.eye(m) if theta is None else check_matrices(theta, (m, m), "theta")
        if not np.allclose(theta, theta.T, rtol=rtol, atol=0):
            raise CovarianceError("theta must be symmetric")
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
    """
    X = check_matrices(X, (None, None), "X")
    n, u = X.shape
    cov0 = check_covariance(cov0, n, "cov0")
    N0 = X.T @ np.linalg.solve(cov0, X)
    out = np.linalg.inv(N0)
    if gamma is not None:
        out = out + check_matrices(gamma, (u, u), "gamma")
    return _sym(out)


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
    """
    rho = np.asarray(rho, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    if n < 1:
        raise InsufficientDataError("need at least one value")
    lo = -1.0 / (n - 1) if n > 1 else -np.inf
    if np.any(rho < lo - 1e-15) or np.any(rho > 1 + 1e-15):
        raise CovarianceError(f"rho must lie in [-1/(n-1), 1] = [{lo:.4g}, 1] for n = {n}")
    return (1 + rho * (n - 1)) * sigma**2 / n


def conjugate_point(cov, x):
    """Point of the standard ellipse of ``cov`` (2x2, centred at 0) where the tangent is parallel
    to ``x`` (figure 2.1 of the note).

    Its direction ``u = Sigma x_perp`` is conjugate to ``x``: ``x^T Sigma^-1 u = 0``, the
    condition the residual of the weighted least squares fit satisfies. Batched over ``(..., 2)``.
    """
    cov = check_covariance(cov, 2, "cov")
    x = check_finite(x, "x")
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
    X = check_matrices(X, (None, None), "X")
    W = check_matrices(W, X.shape[:1] * 2, "W")
    dW = check_matrices(dW, X.shape[:1] * 2, "dW")
    l = check_finite(l, "l")
    N = X.T @ W @ X
    theta = np.linalg.solve(N, X.T @ W @ l)
    e = l - X @ theta
    return theta, theta + np.linalg.solve(N, X.T @ dW @ e)


# --------------------------------------------------------------------------------------------
# Sparse LDL^T and the selected (Takahashi) inverse
# --------------------------------------------------------------------------------------------


def _check_sparse_spd(N):
    if not sps.issparse(N):
        raise ShapeError("N must be a scipy.sparse matrix")
    if N.ndim != 2 or N.shape[0] != N.shape[1]:
        raise ShapeError(f"N must be square, got {N.shape}")
    N = sps.csc_matrix(N, dtype=float)
    N.sum_duplicates()
    N.sort_indices()
    if not np.all(np.isfinite(N.data)):
        raise ShapeError("N contains NaN or inf")
    asym = abs(N - N.T)
    scale = abs(N).max() if N.nnz else 0.0
    if asym.nnz and asym.max() > 1e-10 * scale:
        raise CovarianceError("N is not symmetric")
    return N


def _symbolic_pattern(Ap):
    """Column patterns (strictly lower, sorted) of the Cholesky factor of the symmetric CSC
    matrix ``Ap`` by the elimination tree: pattern(j) = {i > j: A_ij != 0} united with the
    patterns of the children of j, less j."""
    n = Ap.shape[0]
    children = [[] for _ in range(n)]
    pats = [None] * n
    indptr, indices = Ap.indptr, Ap.indices
    for j in range(n):
        col = indices[indptr[j]:indptr[j + 1]]
        parts = [col[col > j]]
        for c in children[j]:
            pc = pats[c]
            parts.append(pc[pc > j])
        p = np.unique(np.concatenate(parts)) if len(parts) > 1 else parts[0]
        pats[j] = p
        if p.size:
            children[p[0]].append(j)
    return pats


def ldl_factor(N):
    """Sparse ``P N P^T = L D L^T`` with a fill-reducing ordering.

    The ordering is SuperLU's multiple minimum degree on ``N + N^T``; the numeric factorization
    is SuperLU (``scipy.sparse.linalg.splu``) in symmetric mode without pivoting, so
    ``U = D L^T``; the structural pattern of ``L`` is recomputed from the elimination tree (so it
    is closed under the fill rule even where values cancel).

    Returns
    -------
    perm : ndarray (n,)
        ``N[perm][:, perm] = L D L^T``.
    L : scipy.sparse.csc_matrix
        Strictly lower triangular part of the unit lower factor, with the full structural
        pattern (explicit zeros kept).
    d : ndarray (n,)
        Diagonal of D (all positive).

    Raises
    ------
    ShapeError, CovarianceError
        N not square sparse, or not symmetric, or not positive definite.
    """
    N = _check_sparse_spd(N)
    n = N.shape[0]
    try:
        lu = spla.splu(N, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
    except RuntimeError as exc:  # exactly singular
        raise CovarianceError(f"N is not positive definite ({exc})") from None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        raise CovarianceError("N is not positive definite (the factorization had to pivot)")
    perm = np.argsort(lu.perm_c)
    d = lu.U.diagonal()
    if np.any(d <= 0) or not np.all(np.isfinite(d)):
        raise CovarianceError("N is not positive definite (non-positive pivot in L D L^T)")
    Ap = N[perm][:, perm].tocsc()
    Ap.sort_indices()
    pats = _symbolic_pattern(Ap)
    counts = np.array([p.size for p in pats], dtype=np.int64)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    indices = np.concatenate(pats) if n else np.zeros(0, int)
    cols = np.repeat(np.arange(n), counts)
    # scatter the numeric values of SuperLU's L (strictly lower part) into the pattern
    Lsl = sps.tril(lu.L, k=-1).tocoo()
    keys = cols * n + indices
    qkeys = Lsl.col.astype(np.int64) * n + Lsl.row
    pos = np.searchsorted(keys, qkeys)
    if np.any(pos >= keys.size) or np.any(keys[np.minimum(pos, keys.size - 1)] != qkeys):
        raise SingularMatrixError("internal error: numeric factor outside the symbolic pattern")
    data = np.zeros(indices.size)
    data[pos] = Lsl.data
    L = sps.csc_matrix((data, indices, indptr), shape=(n, n))
    return perm, L, d


def selected_inverse(N, return_info=False):
    """Entries of ``N^-1`` on the sparsity pattern of ``N``, without forming the dense inverse.

    Takahashi, Fagan & Chen (1973) recursion on the sparse factorization ``P N P^T = L D L^T``
    (cited in note 2, Sect. 2.4.2 (ii); book {ref}`rao-sec-selected`): with ``Z = (P N P^T)^-1``,
    for ``j = n-1, ..., 0`` and ``J`` the pattern of column j of L,

    ``Z[J, j] = -Z[J, J] L[J, j]``,   ``Z[j, j] = 1/d_j - L[J, j]^T Z[J, j]``.

    Only entries on the (closed) pattern of ``L + L^T`` are ever computed; it contains the
    pattern of N.

    Parameters
    ----------
    N : scipy.sparse matrix (n, n)
        Symmetric positive definite.
    return_info : bool
        Also return a dict with ``nnz_N``, ``nnz_L`` (strictly lower factor incl. fill), ``perm``.

    Returns
    -------
    scipy.sparse.csc_matrix (n, n)
        ``(N^-1)_ij`` for every structurally nonzero ``N_ij`` (N's pattern), zero elsewhere.

    Raises
    ------
    ShapeError, CovarianceError
        Not a square sparse matrix, not symmetric, or not positive definite.
    """
    N = _check_sparse_spd(N)
    n = N.shape[0]
    perm, L, d = ldl_factor(N)
    indptr, rows, lval = L.indptr, L.indices, L.data
    cols = np.repeat(np.arange(n), np.diff(indptr))
    keys = cols.astype(np.int64) * n + rows          # sorted: CSC with sorted rows
    z = np.zeros(rows.size)                           # Z on the strictly lower pattern
    zd = np.zeros(n)                                  # diagonal of Z
    tril_cache = {}
    for j in range(n - 1, -1, -1):
        a, b = indptr[j], indptr[j + 1]
        J = rows[a:b]
        lj = lval[a:b]
        m = J.size
        if m == 0:
            zd[j] = 1.0 / d[j]
            continue
        if m not in tril_cache:
            tril_cache[m] = np.tril_indices(m, -1)
        r, c = tril_cache[m]
        S = np.empty((m, m))
        S[np.arange(m), np.arange(m)] = zd[J]
        if r.size:
            q = J[c].astype(np.int64) * n + J[r]
            pos = np.searchsorted(keys, q)
            # the filled pattern is closed under the recursion; reading outside it would
            # silently take a wrong entry, so check membership
            if np.any(pos >= keys.size) or np.any(keys[np.minimum(pos, keys.size - 1)] != q):
                raise SingularMatrixError("internal error: Takahashi recursion left the filled "
                                          "pattern of L")
            vals = z[pos]
            S[r, c] = vals
            S[c, r] = vals
        zj = -S @ lj
        z[a:b] = zj
        zd[j] = 1.0 / d[j] - lj @ zj
    # read Z at N's pattern, mapped to the permuted ordering
    iperm = np.empty(n, dtype=np.int64)
    iperm[perm] = np.arange(n)
    Nc = N.tocoo()
    pi, pj = iperm[Nc.row], iperm[Nc.col]
    lo, hi = np.minimum(pi, pj), np.maximum(pi, pj)
    out = np.empty(Nc.nnz)
    diag = lo == hi
    out[diag] = zd[lo[diag]]
    off = ~diag
    q = lo[off] * n + hi[off]
    pos = np.searchsorted(keys, q)
    if np.any(pos >= keys.size) or np.any(keys[np.minimum(pos, keys.size - 1)] != q):
        raise SingularMatrixError("internal error: pattern of N outside the filled pattern")
    out[off] = z[pos]
    res = sps.csc_matrix((out, (Nc.row, Nc.col)), shape=N.shape)
    if return_info:
        return res, {"nnz_N": int(N.nnz), "nnz_L": int(L.nnz), "perm": perm}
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
            raise ShapeError("B must be a scipy.sparse matrix")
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


def fusion_model(sc):
    """Design and observation covariances of the fusion models B and D.

    Returns ``X_D = [[B, C], [0, I]]`` (2.32), (2.53), the covariance (2.33) of model B and the
    joint covariance (2.23) = (2.54) of model D, all dense, for the observations ``(y, c_a)``.
    """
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
    N = A.T @ A
    try:
        Lq = np.linalg.cholesky(N)
    except np.linalg.LinAlgError:
        raise SingularMatrixError("normal matrix is singular") from None
    Li = np.linalg.inv(Lq)
    cov_x = Li.T @ Li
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
    """
    y = check_finite(y, "y")
    if y.shape[-1] != sc.n:
        raise ShapeError(f"y must have shape (..., {sc.n}), got {y.shape}")
    model = str(model).upper()
    if model in ("B", "D"):
        if c_a is None:
            raise ShapeError(f"model {model} needs the prior calibration c_a")
        c_a = check_finite(c_a, "c_a")
        if c_a.shape[-1] != sc.n_cal:
            raise ShapeError(f"c_a must have shape (..., {sc.n_cal}), got {c_a.shape}")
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
    raise ValueError(f"model must be one of 'A', 'B', 'C', 'D', got {model!r}")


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
    Y, Cn = sc.n_obj, sc.n_cal
    N0 = sc.normal_matrix().toarray()
    M0 = sc.normal_matrix(prior=True).toarray()
    A = _sym(np.linalg.inv(N0))
    E = np.zeros((Y + Cn, Y + Cn))
    E[Y:, Y:] = sc.cov_ca
    D = np.zeros_like(E)
    D[:Y, :Y] = np.linalg.inv(N0[:Y, :Y])
    D[Y:, Y:] = sc.cov_ca
    return {"A": A, "B": _sym(np.linalg.inv(M0)), "C": A + E, "D": _sym(D)}


def loewner_eigenvalues(A, B):
    """Eigenvalues of ``A - B`` (symmetrized), ascending: ``A >= B`` in the Loewner order iff all
    are >= 0."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.shape != B.shape or A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ShapeError(f"need two square matrices of one shape, got {A.shape} and {B.shape}")
    return np.linalg.eigvalsh(_sym(A - B))


def bilinear_surface_design(u, v, knots):
    """Sparse design of a bilinear tensor-product spline height field on ``[0, 1]^2``.

    ``h(u, v) = sum_k beta_k phi_k(u, v)`` with hat functions on ``knots x knots`` uniformly
    spaced knots; each row has at most four nonzeros. Coefficient ``k = i_u * knots + i_v``.

    Raises
    ------
    ShapeError
        If a coordinate lies outside ``[0, 1]`` or ``knots < 2``.
    """
    u = check_finite(u, "u").ravel()
    v = check_finite(v, "v").ravel()
    if u.shape != v.shape:
        raise ShapeError("u and v must have the same length")
    if knots < 2:
        raise ShapeError("need at least 2 knots per axis")
    if np.any((u < 0) | (u > 1) | (v < 0) | (v > 1)):
        raise ShapeError("surface coordinates must lie in [0, 1]")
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
    idx = np.asarray(station_index)
    pu, pv = np.asarray(u) * extent, np.asarray(v) * extent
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
    if stations is None:
        stations = np.array([[-3.0, 5.0, 1.5], [13.0, 3.0, 2.5], [5.0, 14.0, 2.0]])
    stations = np.asarray(stations, dtype=float)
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
    theta = check_finite(theta, "theta")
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
    t0 = perf_counter()
    S = sc.cov_full()
    Lc = np.linalg.cholesky(S)
    X = sc.X.toarray()
    A = np.linalg.solve(Lc, X)
    b = np.linalg.solve(Lc, y)
    N = A.T @ A
    cov = np.linalg.inv(N)
    theta = cov @ (A.T @ b)
    seconds = perf_counter() - t0
    return theta, _sym(cov), {"bytes": 8 * S.size, "seconds": seconds}


# --------------------------------------------------------------------------------------------
# Appendix 2.7: covariance matrices reproducing a given mean and variance of two values
# --------------------------------------------------------------------------------------------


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
    """
    den = k * (l1 + l2 - 2 * x)
    if abs(den) < 1e-300 or k <= 0:
        raise DegenerateGeometryError("rho of (2.81) is undetermined (l1 + l2 = 2 x or k <= 0)")
    rho = (l2 - x + k**2 * (l1 - x)) / den
    sden = k**2 * (l1 - x) ** 2 - (l2 - x) ** 2
    if abs(sden) < 1e-300:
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
    x = check_vectors(x, 2, "x").ravel()
    y = check_vectors(y, 2, "y").ravel()
    f = np.asarray(f, dtype=float)
    r = x * theta - y
    rr, xx = r @ r, x @ x
    if rr <= 1e-300 * max(xx, 1.0) or abs(x @ r) ** 2 >= (1 - 1e-12) * rr * xx:
        raise DegenerateGeometryError("y on the line x theta, or residual parallel to x")
    s2 = v * xx
    return (s2 * np.outer(x, x) / xx + (f[..., None, None] ** 2) * np.outer(r, r) / rr)
