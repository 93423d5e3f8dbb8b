"""Means of correlated observations and the cost of a wrong covariance (Förstner, notes 3 and 4).

Book chapter: ``notes/03_correlated_means`` (labels prefixed ``means-``).

Note 3 covers the mean of observations that share a random constant bias (equicorrelated
observations, including negative correlation down to ``-1/(N-1)``), the mean of observations with
AR(1) noise, and the general model with a random bias on the parameters (Rao's lemma). Note 4
covers the covariance of an estimate computed with a wrong covariance matrix (the sandwich form),
the eigenvalue ratio that measures the loss, equal weights for unequal variances, Gamma distributed
weights, and the centroid of anisotropically uncertain points.

All functions broadcast over leading batch axes; matrices are ``(..., N, N)``.

Every public function validates its arguments once, at entry: counts must be integers
(:class:`~pcvnotes.errors.ArgumentTypeError`) and at least one
(:class:`~pcvnotes.errors.InsufficientDataError`); standard deviations and variances positive,
bias standard deviations non-negative (:class:`~pcvnotes.errors.InvalidValueError`); a common
correlation inside ``[-1/(N-1), 1]`` and an AR(1) parameter with ``|a| < 1``
(:class:`~pcvnotes.errors.CovarianceError`); covariances symmetric positive definite; batch axes
that broadcast (:class:`~pcvnotes.errors.ShapeError`). A design matrix must have full column
rank, judged scale-free on its columns scaled to unit length, so the verdict does not depend on
the units of the parameters (:class:`~pcvnotes.errors.SingularMatrixError`).
"""

import numpy as np

from .errors import (
    CovarianceError,
    InsufficientDataError,
    ShapeError,
    SingularMatrixError,
)
from .validation import (
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_matrices,
    check_positive,
    check_rng,
    check_vectors,
)

__all__ = [
    "bias_covariance",
    "bias_weight",
    "bias_mean_variance",
    "equicorrelation_bound",
    "equicorrelation_covariance",
    "equicorrelation_weight",
    "ar1_covariance",
    "ar1_weight",
    "ar1_gls_coefficients",
    "ar1_gls_variance",
    "ar1_mean_variance",
    "ar1_simulate",
    "mean_weights",
    "gls_mean",
    "bias_normal_matrix",
    "bias_parameter_covariance",
    "sandwich_covariance",
    "optimal_covariance",
    "wrong_covariance_factor",
    "hat_matrix",
    "equal_weight_factor",
    "gamma_weight_parameters",
    "inverse_gamma_moments",
    "gamma_weight_factor",
    "gamma_weight_factor_expected",
    "arithmetic_centroid",
    "weighted_centroid",
]


# --------------------------------------------------------------------------------------------
# helpers

def _check_n(n, minimum=1, name="n"):
    n = check_integer(n, name)
    if n < minimum:
        raise InsufficientDataError(f"{name} must be >= {minimum}, got {n}")
    return n


def _positive(x, name, allow_zero=False):
    return np.asarray(check_positive(x, name, allow_zero=allow_zero), dtype=float)


def _rank_one_update(n, d, b):
    """``d I + b 1 1^T`` of size n, batched over the broadcast shape of d and b."""
    d, b = np.broadcast_arrays(np.asarray(d, float), np.asarray(b, float))
    eye = np.eye(n)
    return d[..., None, None] * eye + b[..., None, None] * np.ones((n, n))


def _rank_one_inverse(n, d, b):
    """Closed-form inverse of ``d I + b 1 1^T``: ``(I - b/(d + n b) 1 1^T) / d``, (3.15)-(3.18)."""
    d, b = np.broadcast_arrays(np.asarray(d, float), np.asarray(b, float))
    s = d + n * b
    scale = np.abs(d) + n * np.abs(b)
    tol = 1e-12 * scale
    if np.any(np.abs(d) <= tol) or np.any(np.abs(s) <= tol):
        raise SingularMatrixError("d I + b 1 1^T is singular (d = 0 or d + N b = 0)")
    return _rank_one_update(n, 1.0 / d, -b / (d * s))


def _solve(A, B, what):
    try:
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        raise SingularMatrixError(f"{what} is singular") from None


def _design(X, n=None):
    X = check_finite(X, "X")
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim < 2:
        raise ShapeError(f"X must have shape (..., N, U), got {X.shape}")
    N, U = X.shape[-2:]
    if n is not None and N != n:
        raise ShapeError(f"X has {N} rows but the covariance is {n}x{n}")
    if U < 1:
        raise ShapeError(f"X must have at least one column, got shape {X.shape}")
    if N < U:
        raise InsufficientDataError(f"X has N = {N} rows and U = {U} columns: need N >= U")
    # scale-free rank test: singular values of X with unit columns (independent of the units
    # of the parameters)
    norms = np.linalg.norm(X, axis=-2, keepdims=True)
    if np.any(norms == 0):
        raise SingularMatrixError("X has a zero column: the parameters are not determined")
    sv = np.linalg.svd(X / norms, compute_uv=False)
    if np.any(sv[..., -1] <= _RANK_TOL * sv[..., 0]):
        raise SingularMatrixError("X has linearly dependent columns: X^T Sigma^-1 X is singular")
    return X


_RANK_TOL = 1e-10


def _sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


# --------------------------------------------------------------------------------------------
# note 3, section 3.3: random constant bias / equicorrelation

def bias_covariance(n, sigma_d, sigma_b):
    """Covariance of ``N`` observations sharing a random constant bias, (3.9).

    Book: {eq}`means-eq-bias-cov`.

    ``Sigma_yy = sigma_d^2 I_N + sigma_b^2 1 1^T`` for ``y_i = mu + b + d_i`` (3.1), (3.8).

    Parameters
    ----------
    n : int
        Number of observations N >= 1.
    sigma_d : array_like
        Standard deviation of the independent part, > 0.
    sigma_b : array_like
        Standard deviation of the common bias, >= 0. Broadcasts with ``sigma_d``.

    Returns
    -------
    ndarray, shape (..., n, n)
    """
    n = _check_n(n)
    sd = _positive(sigma_d, "sigma_d")
    sb = _positive(sigma_b, "sigma_b", allow_zero=True)
    return _rank_one_update(n, sd**2, sb**2)


def bias_weight(n, sigma_d, sigma_b):
    """Closed-form weight matrix ``W_yy = Sigma_yy^-1`` of the bias model, (3.17)-(3.18).

    ``W_yy = (I - sigma_b^2 / (sigma_d^2 + N sigma_b^2) 1 1^T) / sigma_d^2``,
    {eq}`means-eq-bias-weight`. Same arguments as :func:`bias_covariance`.
    """
    n = _check_n(n)
    sd = _positive(sigma_d, "sigma_d")
    sb = _positive(sigma_b, "sigma_b", allow_zero=True)
    return _rank_one_inverse(n, sd**2, sb**2)


def bias_mean_variance(n, sigma_d, sigma_b):
    """Variance of the best (= arithmetic) mean under the bias model, (3.3), (3.23), (3.33).

    ``sigma_mu^2 = sigma_d^2 / N + sigma_b^2``, {eq}`means-eq-bias-var`; it never drops below the
    bias variance however many observations are averaged.
    """
    n = _check_n(n)
    sd = _positive(sigma_d, "sigma_d")
    sb = _positive(sigma_b, "sigma_b", allow_zero=True)
    return sd**2 / n + sb**2


def equicorrelation_bound(n):
    """Smallest admissible common correlation of ``N`` observations, ``-1/(N-1)``, (3.38).

    For ``N = 1`` there is no correlation to bound and ``-1.0`` is returned (as for ``N = 2``).
    Below the bound ``sigma^2 ((1 - rho) I + rho 1 1^T)`` has the negative eigenvalue
    ``sigma^2 (1 + (N - 1) rho)``. See {eq}`means-eq-rho-bound`.
    """
    n = _check_n(n)
    return -1.0 if n == 1 else -1.0 / (n - 1)


def _check_rho(n, rho):
    rho = check_finite(rho, "rho")
    lo = equicorrelation_bound(n)
    tol = 1e-12
    if np.any(rho > 1 + tol) or np.any(rho < lo - tol):
        raise CovarianceError(
            f"common correlation rho must lie in [{lo:.6g}, 1] for N = {n} "
            f"(positive semidefiniteness, (3.38)), got {rho}")
    return rho


def equicorrelation_covariance(n, sigma, rho):
    """Covariance with equal variances and one common correlation, (3.13), (3.35).

    ``Sigma_yy = sigma^2 ((1 - rho) I + rho 1 1^T)``. It is positive semidefinite exactly for
    ``-1/(N-1) <= rho <= 1`` (eigenvalues ``sigma^2 (1 - rho)``, N-1 times, and
    ``sigma^2 (1 + (N-1) rho)``), and definite strictly inside; see {eq}`means-eq-rho-bound`.

    Raises
    ------
    CovarianceError
        If ``rho`` is outside ``[-1/(N-1), 1]``.
    """
    n = _check_n(n)
    s = _positive(sigma, "sigma")
    rho = _check_rho(n, rho)
    return _rank_one_update(n, s**2 * (1 - rho), s**2 * rho)


def equicorrelation_weight(n, sigma, rho):
    """Closed-form inverse of :func:`equicorrelation_covariance`, (3.18) with (3.34).

    It is (3.18) with ``sigma_d^2 = sigma^2 (1 - rho)`` and ``sigma_b^2 = sigma^2 rho``, which may
    be negative: the formula stays valid for negative correlation.

    Raises
    ------
    CovarianceError
        ``rho`` outside ``[-1/(N-1), 1]``.
    SingularMatrixError
        ``rho`` on the bound ``-1/(N-1)`` or equal to 1 (the covariance is singular there).
    """
    n = _check_n(n)
    s = _positive(sigma, "sigma")
    rho = _check_rho(n, rho)
    return _rank_one_inverse(n, s**2 * (1 - rho), s**2 * rho)


# --------------------------------------------------------------------------------------------
# note 3, section 3.4: AR(1) noise

def _check_a(a):
    a = check_finite(a, "a")
    if np.any(np.abs(a) >= 1):
        raise CovarianceError(f"AR(1) parameter must satisfy |a| < 1 (stationarity), got {a}")
    return a


def ar1_covariance(n, a, sigma_e):
    """Covariance of ``N`` consecutive values of a stationary AR(1) process, (3.40).

    ``Sigma_bb[i, j] = sigma_e^2 / (1 - a^2) * a^|i-j|`` for ``b_i = a b_{i-1} + e_i`` with
    ``e_i ~ (0, sigma_e^2)`` and a stationary start (3.5)-(3.6); {eq}`means-eq-ar1-cov`.

    Parameters
    ----------
    n : int
    a : array_like
        ``|a| < 1``
    sigma_e : array_like, > 0
        Standard deviation of the innovations (not of the observations:
        ``sigma_y^2 = sigma_e^2 / (1 - a^2)``).

    Returns
    -------
    ndarray, shape (..., n, n)
    """
    n = _check_n(n)
    a = _check_a(a)
    se = _positive(sigma_e, "sigma_e")
    a, se = np.broadcast_arrays(a, se)
    k = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    var = se**2 / (1 - a**2)
    return var[..., None, None] * a[..., None, None] ** k


def ar1_weight(n, a, sigma_e):
    """Tridiagonal inverse of :func:`ar1_covariance`, (3.42), {eq}`means-eq-ar1-weight`.

    ``W = Tri[1, 1 + a^2, ..., 1 + a^2, 1][-a, ..., -a] / sigma_e^2`` for ``N >= 2`` and
    ``(1 - a^2) / sigma_e^2`` for ``N = 1``.
    """
    n = _check_n(n)
    a = _check_a(a)
    se = _positive(sigma_e, "sigma_e")
    a, se = np.broadcast_arrays(a, se)
    a4 = a[..., None, None]
    if n == 1:
        return ((1 - a**2) / se**2)[..., None, None]
    diag = np.full(n, 1.0)
    inner = np.zeros(n, dtype=bool)
    inner[1:-1] = True
    eye = np.eye(n)
    off = np.eye(n, k=1) + np.eye(n, k=-1)
    W = (eye * diag + eye * inner * a4**2) - off * a4
    return W / (se**2)[..., None, None]


def ar1_gls_coefficients(n, a):
    """Coefficients ``c`` of the best mean ``mu_hat = c^T y`` under AR(1) noise, (3.45)-(3.46).

    ``c = (1, 1 - a, ..., 1 - a, 1) / (N - (N - 2) a)``: the end values get more weight than the
    inner ones when ``a > 0``; ``c`` sums to one. {eq}`means-eq-ar1-gls`.

    Returns
    -------
    ndarray, shape (..., n)
    """
    n = _check_n(n)
    a = _check_a(a)
    if n == 1:
        return np.ones(a.shape + (1,))
    c = np.broadcast_to((1 - a)[..., None], a.shape + (n,)).copy()
    c[..., 0] = 1.0
    c[..., -1] = 1.0
    return c / (n - (n - 2) * a)[..., None]


def ar1_gls_variance(n, a, sigma_e):
    """Variance of the best mean under AR(1) noise, (3.47)-(3.48), {eq}`means-eq-ar1-var`.

    ``sigma_mu^2 = sigma_e^2 / ((1 - a) (N - (N - 2) a))``. (The summary formula (3.7) of the note
    is wrong; see the book's errata.) Valid for ``N = 1`` too (``sigma_e^2 / (1 - a^2)``).
    """
    n = _check_n(n)
    a = _check_a(a)
    se = _positive(sigma_e, "sigma_e")
    return se**2 / ((1 - a) * (n - (n - 2) * a))


def ar1_mean_variance(n, a, sigma_e):
    """Variance of the arithmetic mean under AR(1) noise, ``1^T Sigma_bb 1 / N^2``.

    ``sigma_y^2 / N * (1 + 2/N sum_{k=1}^{N-1} (N - k) a^k)``, ``sigma_y^2 = sigma_e^2/(1-a^2)``,
    in closed form ``sigma_y^2 / N * ((1 + a)/(1 - a) - 2 a (1 - a^N) / (N (1 - a)^2))``;
    {eq}`means-eq-ar1-am-var`. Not in the note; evaluated by the sum (no cancellation near a = 1).
    """
    n = _check_n(n)
    a = _check_a(a)
    se = _positive(sigma_e, "sigma_e")
    a, se = np.broadcast_arrays(a, se)
    k = np.arange(1, n)
    s = np.sum((n - k) * a[..., None] ** k, axis=-1)
    return se**2 / (1 - a**2) / n * (1 + 2 * s / n)


def ar1_simulate(rng, size, n, a, sigma_e):
    """Draw ``size`` independent series of ``N`` stationary AR(1) values, (3.5)-(3.6).

    ``b_1 = e_1 / sqrt(1 - a^2)``, ``b_i = a b_{i-1} + e_i``, ``e_i ~ N(0, sigma_e^2)``. Vectorized
    over the samples; the recursion runs over the N time steps. ``a`` and ``sigma_e`` must be
    scalars or broadcast against ``(size,)``.

    Returns
    -------
    ndarray, shape (size, n)
    """
    rng = check_rng(rng)
    size = _check_n(size, name="size")
    n = _check_n(n)
    a = _check_a(a)
    se = _positive(sigma_e, "sigma_e")
    try:
        ok = np.broadcast_shapes(a.shape, se.shape, (size,)) == (size,)
    except ValueError:
        ok = False
    if not ok:
        raise ShapeError(f"a {a.shape} and sigma_e {se.shape} must be scalars or broadcast "
                         f"against (size,) = ({size},)")
    e = rng.standard_normal((size, n)) * np.asarray(se)[..., None]
    b = np.empty_like(e)
    b[:, 0] = e[:, 0] / np.sqrt(1 - a**2)
    for i in range(1, n):
        b[:, i] = a * b[:, i - 1] + e[:, i]
    return b


# --------------------------------------------------------------------------------------------
# best mean for any covariance

def mean_weights(cov):
    """Coefficients ``c = Sigma^-1 1 / (1^T Sigma^-1 1)`` of the best linear unbiased mean.

    ``cov`` (..., N, N) must be positive definite. Returns ``(c, var)`` with ``c`` (..., N) summing
    to one and ``var = 1 / (1^T Sigma^-1 1)`` (...,), the normal equations (3.19) with X = 1.
    """
    cov = check_covariance(cov, name="cov")
    ones = np.ones(cov.shape[:-1])
    w = _solve(cov, ones[..., None], "cov")[..., 0]
    var = 1.0 / np.sum(w, axis=-1)
    return w * var[..., None], var


def gls_mean(y, cov):
    """Best (generalized least squares) mean of correlated observations and its variance.

    Gauss-Markov model ``y + v = 1 mu`` with ``D(y) = Sigma`` (3.14), (3.43):
    ``mu_hat = 1^T Sigma^-1 y / (1^T Sigma^-1 1)``, ``sigma_mu^2 = 1 / (1^T Sigma^-1 1)``;
    for the bias model {eq}`means-eq-bias-var`, for AR(1) noise {eq}`means-eq-ar1-gls`.

    Parameters
    ----------
    y : array_like, shape (..., N)
        Observations; leading axes (e.g. Monte Carlo samples) broadcast against those of ``cov``.
    cov : array_like, shape (..., N, N)
        Positive definite covariance.

    Returns
    -------
    mu : ndarray, shape (...)
    var : ndarray
        Variance of ``mu`` (shape of the batch axes of ``cov``).
    """
    cov = check_covariance(cov, name="cov")
    y = check_vectors(y, cov.shape[-1], "y")
    check_batch(y=(y, 1), cov=(cov, 2))
    c, var = mean_weights(cov)
    return np.einsum("...n,...n->...", y, c), var


# --------------------------------------------------------------------------------------------
# note 3, section 3.5: the general case (random bias on the parameters)

def bias_normal_matrix(X, cov_yy, cov_bb):
    """Normal matrix of the augmented model (3.51), (3.52)-(3.54), {eq}`means-eq-aug-normal`.

    Model ``[y; b_0] + [v; v_b] = [[X, X], [0, I]] [mu; b]`` with ``D = diag(Sigma_yy, Sigma_bb)``:
    ``N = [[M, M], [M, M + W_bb]]``, ``M = X^T Sigma_yy^-1 X``, ``W_bb = Sigma_bb^-1``.

    Returns
    -------
    ndarray, shape (..., 2U, 2U), with the mu block first.
    """
    cov_yy = check_covariance(cov_yy, name="cov_yy")
    X = _design(X, cov_yy.shape[-1])
    U = X.shape[-1]
    cov_bb = check_covariance(cov_bb, dim=U, name="cov_bb")
    check_batch(X=(X, 2), cov_yy=(cov_yy, 2), cov_bb=(cov_bb, 2))
    M = _sym(np.swapaxes(X, -1, -2) @ _solve(cov_yy, X, "cov_yy"))
    W = _sym(np.linalg.inv(cov_bb))
    M, W = np.broadcast_arrays(M, W)
    top = np.concatenate([M, M], axis=-1)
    bottom = np.concatenate([M, M + W], axis=-1)
    return np.concatenate([top, bottom], axis=-2)


def bias_parameter_covariance(X, cov_yy, cov_bb):
    """Covariance of the parameters under a random bias on them, (3.58)-(3.59).

    ``Sigma_mumu = (X^T Sigma_yy^-1 X)^-1 + Sigma_bb`` {eq}`means-eq-general`, which is also
    ``(X^T (Sigma_yy + X Sigma_bb X^T)^-1 X)^-1`` (Rao's lemma). ``cov_bb`` (the ``Gamma`` of
    the note) only needs to be symmetric: it may be negative (semi)definite, provided the result is
    positive definite, the corrected condition (3.60)
    ``(X^T Sigma_yy^-1 X)^-1 + Gamma > 0`` {eq}`means-eq-neg-gamma`; this is equivalent to
    ``Sigma_yy + X Gamma X^T`` being positive definite.

    Raises
    ------
    CovarianceError
        If ``cov_yy`` is not positive definite or the result is not (condition (3.60) fails).
    """
    cov_yy = check_covariance(cov_yy, name="cov_yy")
    X = _design(X, cov_yy.shape[-1])
    U = X.shape[-1]
    G = check_matrices(cov_bb, (U, U), "cov_bb")
    if np.any(np.abs(G - np.swapaxes(G, -1, -2)) > 1e-9 * max(np.max(np.abs(G)), 1e-300)):
        raise CovarianceError("cov_bb is not symmetric")
    check_batch(X=(X, 2), cov_yy=(cov_yy, 2), cov_bb=(G, 2))
    M = np.swapaxes(X, -1, -2) @ _solve(cov_yy, X, "cov_yy")
    out = _sym(np.linalg.inv(_sym(M)) + G)
    try:
        np.linalg.cholesky(out)
    except np.linalg.LinAlgError:
        raise CovarianceError(
            "(X^T Sigma_yy^-1 X)^-1 + Sigma_bb is not positive definite: the negative prior is "
            "too large (condition (3.60))") from None
    return out


# --------------------------------------------------------------------------------------------
# note 4: estimating with a wrong covariance

def sandwich_covariance(X, cov_assumed, cov_true):
    """True covariance of an estimate computed with a wrong covariance, (4.5).

    ``theta_hat = (X^T S^-1 X)^-1 X^T S^-1 y`` with the assumed ``S = cov_assumed`` has covariance
    ``(X^T S^-1 X)^-1 X^T S^-1 Sigma_true S^-1 X (X^T S^-1 X)^-1`` {eq}`means-eq-sandwich`.

    Parameters
    ----------
    X : array_like, shape (..., N, U)
    cov_assumed, cov_true : array_like, shape (..., N, N)
        Positive definite.

    Returns
    -------
    ndarray, shape (..., U, U)
    """
    S = check_covariance(cov_assumed, name="cov_assumed")
    T = check_covariance(cov_true, dim=S.shape[-1], name="cov_true")
    X = _design(X, S.shape[-1])
    check_batch(X=(X, 2), cov_assumed=(S, 2), cov_true=(T, 2))
    SiX = _solve(S, X, "cov_assumed")
    Xt = np.swapaxes(X, -1, -2)
    G = _solve(Xt @ SiX, np.swapaxes(SiX, -1, -2), "X^T S^-1 X")  # (U, N): estimator matrix
    return _sym(G @ T @ np.swapaxes(G, -1, -2))


def optimal_covariance(X, cov_true):
    """Covariance ``(X^T Sigma^-1 X)^-1`` of the estimate with the right covariance, (4.6)."""
    T = check_covariance(cov_true, name="cov_true")
    X = _design(X, T.shape[-1])
    check_batch(X=(X, 2), cov_true=(T, 2))
    M = np.swapaxes(X, -1, -2) @ _solve(T, X, "cov_true")
    try:
        return _sym(np.linalg.inv(_sym(M)))
    except np.linalg.LinAlgError:
        raise SingularMatrixError("X^T Sigma^-1 X is singular (X has dependent columns)") from None


def wrong_covariance_factor(X, cov_assumed, cov_true):
    """Eigenvalues of ``Sigma_thth Sigma~_thth^-1``, the loss of using a wrong covariance, (4.7).

    ``Sigma_thth`` is the sandwich (4.5), ``Sigma~_thth`` the optimal (4.6). By the Gauss-Markov
    theorem all eigenvalues are ``>= 1`` {eq}`means-eq-lambda`; they equal one iff the assumed
    covariance gives the best estimate (e.g. ``S`` proportional to the truth, or differing from it
    by ``X Gamma X^T``, Rao's lemma). The square root of the largest is the worst-case factor on a
    standard deviation of a linear function of the parameters. Computed as a symmetric
    generalized eigenproblem (real, sorted ascending).

    Returns
    -------
    ndarray, shape (..., U)
    """
    A = sandwich_covariance(X, cov_assumed, cov_true)
    B = optimal_covariance(X, cov_true)
    L = np.linalg.cholesky(B)
    C = _solve(L, A, "optimal covariance")
    C = _solve(L, np.swapaxes(C, -1, -2), "optimal covariance")
    return np.linalg.eigvalsh(_sym(C))


def hat_matrix(X):
    """Hat matrix ``H = X (X^T X)^-1 X^T`` (4.9), the orthogonal projector onto the columns of X."""
    X = _design(X)
    Xt = np.swapaxes(X, -1, -2)
    return _sym(X @ _solve(Xt @ X, Xt, "X^T X"))


def equal_weight_factor(variances, axis=-1):
    """Variance ratio of the equally weighted to the best weighted mean, (4.13)-(4.19).

    ``lambda = mean(sigma_n^2) * mean(1 / sigma_n^2)``, the ratio of the arithmetic to the harmonic
    mean of the variances, ``>= 1`` {eq}`means-eq-amhm`.

    Parameters
    ----------
    variances : array_like, positive
    axis : int
        Axis holding the N observations.
    """
    v = _positive(variances, "variances")
    axis = check_integer(axis, "axis")
    if v.ndim == 0 or not -v.ndim <= axis < v.ndim:
        raise ShapeError(f"axis {axis} is out of range for variances of shape {v.shape}")
    if v.shape[axis] < 1:
        raise InsufficientDataError("variances: no observations along the axis")
    return np.mean(v, axis=axis) * np.mean(1.0 / v, axis=axis)


def gamma_weight_parameters(mu_w, sigma_w):
    """Shape ``alpha`` and rate ``beta`` of a Gamma law with mean ``mu_w`` and std ``sigma_w``.

    ``alpha = mu_w^2 / sigma_w^2`` and ``beta = mu_w / sigma_w^2`` (corrected (4.23); the note
    prints ``beta = sigma_w^2 / mu_w``, which is the scale ``theta = 1/beta``). For scipy use
    ``scipy.stats.gamma(alpha, scale=1/beta)``; ``1/w`` is then
    ``scipy.stats.invgamma(alpha, scale=beta)``. {eq}`means-eq-gamma-params`.
    """
    mu = _positive(mu_w, "mu_w")
    s = _positive(sigma_w, "sigma_w")
    return mu**2 / s**2, mu / s**2


def inverse_gamma_moments(alpha, beta):
    """Mean and variance of the variance ``1/w`` for Gamma weights ``w``, (4.24)-(4.25) corrected.

    With ``w ~ Gamma(alpha, rate beta)``, ``1/w ~ invGamma(alpha, scale beta)`` has the mean
    ``beta / (alpha - 1)`` for ``alpha > 1`` and the variance
    ``beta^2 / ((alpha - 1)^2 (alpha - 2))`` for ``alpha > 2``. Outside these ranges the moment
    is infinite and ``inf`` is returned (the note attaches only ``alpha > 1`` to both; its variance
    formula is negative for ``1 < alpha < 2``). ``scipy.stats.invgamma(alpha, scale=beta)`` gives
    the same numbers.

    Returns
    -------
    mean, variance : ndarray
        Broadcast over ``alpha`` and ``beta``.
    """
    a = _positive(alpha, "alpha")
    b = _positive(beta, "beta")
    try:
        a, b = np.broadcast_arrays(a, b)
    except ValueError:
        raise ShapeError(f"alpha {a.shape} and beta {b.shape} do not broadcast") from None
    mean = np.where(a > 1, b / np.where(a > 1, a - 1, 1.0), np.inf)
    var = np.where(a > 2, b**2 / np.where(a > 2, (a - 1) ** 2 * (a - 2), 1.0), np.inf)
    return mean, var


def gamma_weight_factor(c):
    """Limit of the equal-weight factor for Gamma weights with relative spread ``c``, (4.26)-(4.28).

    ``lambda = alpha / (alpha - 1) = 1 / (1 - c^2)`` for ``c = sigma_w / mu_w < 1``
    {eq}`means-eq-gamma-lambda`; for ``c >= 1`` the mean variance ``E(1/w)`` is infinite and the
    function returns ``inf`` (the factor grows without bound with N; it is not a NaN).
    """
    c = _positive(c, "c", allow_zero=True)
    with np.errstate(divide="ignore"):
        return np.where(c < 1, 1.0 / np.where(c < 1, 1 - c**2, 1.0), np.inf)


def gamma_weight_factor_expected(c, n):
    """Expected equal-weight factor for ``N`` Gamma weights, ``E(mean(1/w) mean(w))``.

    ``E(lambda_N) = 1/N + (1 - 1/N) / (1 - c^2)`` for ``c < 1`` (the N diagonal terms
    ``E(w_n / w_n) = 1``, the ``N(N-1)`` others are products of independent means);
    ``inf`` for ``c >= 1`` and ``N >= 2``. {eq}`means-eq-gamma-finite`. Not in the note.
    """
    n = _check_n(n)
    lam = gamma_weight_factor(c)
    return 1.0 / n + (1.0 - 1.0 / n) * lam if n > 1 else np.ones_like(lam)


def _check_points(x, cov, semidefinite=False):
    """Points (..., K, d) with one covariance (..., K, d, d) each."""
    x = check_finite(x, "x")
    if x.ndim < 2:
        raise ShapeError(f"x must have shape (..., K, d), got {x.shape}")
    K, d = x.shape[-2:]
    if K < 1 or d < 1:
        raise InsufficientDataError(f"x holds no points (shape {x.shape})")
    cov = check_covariance(cov, dim=d, name="cov", semidefinite=semidefinite)
    if cov.ndim < 3 or cov.shape[-3] != K:
        raise ShapeError(f"cov must have shape (..., {K}, {d}, {d}), got {cov.shape}")
    check_batch(x=(x, 2), cov=(cov, 3))
    return x, cov


def arithmetic_centroid(x, cov):
    """Arithmetic mean of K points and its true covariance, (4.29), (4.31).

    ``x_a = mean_k x_k`` with ``Sigma_a = sum_k Sigma_kk / K^2`` when the points are independent
    with covariances ``Sigma_kk`` (the arithmetic mean is not the best estimate then).

    Parameters
    ----------
    x : array_like, shape (..., K, d)
    cov : array_like, shape (..., K, d, d)

    Returns
    -------
    centroid : ndarray (..., d)
    cov_centroid : ndarray (..., d, d)
    """
    x, cov = _check_points(x, cov, semidefinite=True)
    K = x.shape[-2]
    return x.mean(axis=-2), cov.sum(axis=-3) / K**2


def weighted_centroid(x, cov):
    """Best (weighted) mean of K independent points with covariances ``Sigma_kk``, (4.30)-(4.31).

    ``x_w = (sum_k Sigma_kk^-1)^-1 sum_k Sigma_kk^-1 x_k``, covariance ``(sum_k Sigma_kk^-1)^-1``,
    {eq}`means-eq-centroid`. Same shapes as :func:`arithmetic_centroid`.
    """
    x, cov = _check_points(x, cov)
    W = np.linalg.inv(cov)
    Ws = W.sum(axis=-3)
    C = _sym(np.linalg.inv(Ws))
    rhs = np.einsum("...kij,...kj->...i", W, x)
    return np.einsum("...ij,...j->...i", C, rhs), C
