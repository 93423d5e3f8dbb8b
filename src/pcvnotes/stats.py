"""Statistical tests on Monte Carlo samples: mean, covariance matrix, variance factor.

These are the tests by which the book proves a formula: simulate, then test the hypothesis "the
samples follow the predicted distribution" at a stated level ``alpha``. Each returns a
:class:`TestResult` with the statistic, its critical interval and the verdict, so that a chapter
can ``assert result.accepted`` and a reader can print it.

References: Förstner & Wrobel (2016), Sect. 3.2 and 4.6.8; Anderson (2003), Sect. 10.8, for the
small-sample (Bartlett) correction of the covariance test.
"""

from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

from .errors import InsufficientDataError, ShapeError
from .validation import check_covariance, check_finite, check_vectors

__all__ = [
    "TestResult",
    "empirical_covariance",
    "test_mean",
    "test_covariance",
    "test_variance_factor",
    "test_distribution",
    "check_sample",
    "sample_gaussian",
    "ellipse_points",
    "inside_ellipse",
]


@dataclass(frozen=True)
class TestResult:
    """Outcome of a statistical test.

    Attributes
    ----------
    name : str
        What was tested.
    statistic : float
        Value of the test statistic.
    dof : float or tuple
        Degrees of freedom of its distribution under the null hypothesis.
    lower, upper : float
        Critical interval: the hypothesis is accepted iff ``lower <= statistic <= upper``.
    alpha : float
        Significance level (probability of rejecting a true hypothesis).
    accepted : bool
    p_value : float
    """

    __test__ = False  # not a pytest test class

    name: str
    statistic: float
    dof: object
    lower: float
    upper: float
    alpha: float
    accepted: bool
    p_value: float

    def __str__(self):
        verdict = "accepted" if self.accepted else "REJECTED"
        return (
            f"{self.name}: statistic {self.statistic:.4g} in [{self.lower:.4g}, {self.upper:.4g}]"
            f" (dof {self.dof}, alpha {self.alpha:g}, p {self.p_value:.3g}) -> {verdict}"
        )


def _samples(samples, name="samples"):
    x = check_finite(samples, name)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ShapeError(f"{name} must have shape (N, U), got {x.shape}")
    return x


def _alpha(alpha):
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    return float(alpha)


def empirical_covariance(samples, mean=None):
    """Empirical covariance of samples (N, U).

    With ``mean=None`` the sample mean is removed and the divisor is ``N - 1``; with a given
    (true) mean the divisor is ``N``. Either way the estimate is unbiased.
    """
    x = _samples(samples)
    n, u = x.shape
    if mean is None:
        if n < 2:
            raise InsufficientDataError("need at least two samples for an empirical covariance")
        d, nu = x - x.mean(0), n - 1
    else:
        d, nu = x - check_vectors(mean, u, "mean"), n
    return d.T @ d / nu


def test_mean(samples, mean, cov, alpha=0.001):
    """Test that samples (N, U) have expectation ``mean``, each sample having covariance ``cov``.

    Statistic ``N (xbar - mu)^T cov^-1 (xbar - mu) ~ chi2_U`` under the hypothesis
    (Förstner & Wrobel 2016, (3.33)); accepted when below the ``1 - alpha`` quantile.
    """
    x = _samples(samples)
    n, u = x.shape
    mu = check_vectors(mean, u, "mean")
    cov = check_covariance(np.atleast_2d(cov), u, "cov")
    d = x.mean(0) - mu
    stat = float(n * d @ np.linalg.solve(cov, d))
    upper = float(_st.chi2.ppf(1 - _alpha(alpha), u))
    return TestResult("mean test", stat, u, 0.0, upper, alpha, bool(stat <= upper),
                      float(_st.chi2.sf(stat, u)))


def test_covariance(samples, cov, mean=None, alpha=0.001, correction=True):
    """Test that samples (N, U) have covariance matrix ``cov``.

    Likelihood-ratio statistic (Förstner & Wrobel 2016, Sect. 4.6.8)

    ``X^2 = nu (ln det cov - ln det S + tr(cov^-1 S) - U)``, approximately ``chi2_{U(U+1)/2}``,

    with ``S`` the empirical covariance and ``nu = N - 1`` if the mean is estimated (``mean=None``),
    ``nu = N`` if the true mean is given. With ``correction`` the statistic is multiplied by
    Bartlett's factor ``1 - (2U + 1 - 2/(U + 1)) / (6 nu)`` (Anderson 2003, Sect. 10.8), which makes
    the level exact to O(nu^-2) for moderate N. Accepted when below the ``1 - alpha`` quantile.

    Raises
    ------
    InsufficientDataError
        If there are not more samples than dimensions (S would be singular).
    """
    x = _samples(samples)
    n, u = x.shape
    cov = check_covariance(np.atleast_2d(cov), u, "cov")
    nu = n - 1 if mean is None else n
    if nu <= u:
        raise InsufficientDataError(
            f"covariance test of a {u}-dimensional distribution needs more than {u} degrees of "
            f"freedom; got N = {n} samples")
    S = empirical_covariance(x, mean)
    ld_cov = np.linalg.slogdet(cov)[1]
    sign_s, ld_s = np.linalg.slogdet(S)
    if sign_s <= 0:
        raise InsufficientDataError("the empirical covariance is singular (samples are degenerate)")
    stat = nu * (ld_cov - ld_s + np.trace(np.linalg.solve(cov, S)) - u)
    if correction:
        stat *= 1 - (2 * u + 1 - 2 / (u + 1)) / (6 * nu)
    dof = u * (u + 1) // 2
    upper = float(_st.chi2.ppf(1 - _alpha(alpha), dof))
    return TestResult("covariance test", float(stat), dof, 0.0, upper, alpha, bool(stat <= upper),
                      float(_st.chi2.sf(stat, dof)))


def test_variance_factor(sigma0_sq, redundancy, alpha=0.001, sigma0_sq_ref=1.0, ref_dof=None):
    """Test estimated variance factors against their distribution (two-sided).

    For ``K`` independent estimates ``s_k`` (a scalar is ``K = 1``), each with redundancy ``R``:

    - reference known (``ref_dof=None``): ``R sum_k s_k / sigma0_sq_ref ~ chi2_{K R}``
      (Förstner & Wrobel 2016, (4.96));
    - reference estimated with ``ref_dof`` degrees of freedom:
      ``mean(s) / sigma0_sq_ref ~ F(K R, ref_dof)``.

    Accepted when the statistic lies between the ``alpha/2`` and ``1 - alpha/2`` quantiles.
    """
    s = check_finite(np.atleast_1d(sigma0_sq), "sigma0_sq").ravel()
    if s.size == 0:
        raise InsufficientDataError("no variance factors given")
    if np.any(s < 0):
        raise ValueError("variance factors must be non-negative")
    if not (redundancy > 0 and sigma0_sq_ref > 0):
        raise InsufficientDataError(
            f"redundancy ({redundancy}) and reference variance ({sigma0_sq_ref}) must be positive")
    a = _alpha(alpha)
    k = s.size
    if ref_dof is None:
        dist, dof = _st.chi2(k * redundancy), k * redundancy
        stat = redundancy * s.sum() / sigma0_sq_ref
    else:
        if ref_dof <= 0:
            raise InsufficientDataError("ref_dof must be positive")
        dist, dof = _st.f(k * redundancy, ref_dof), (k * redundancy, ref_dof)
        stat = s.mean() / sigma0_sq_ref
    lo, hi = (float(q) for q in dist.ppf([a / 2, 1 - a / 2]))
    p = float(2 * min(dist.cdf(stat), dist.sf(stat)))
    return TestResult("variance factor test", float(stat), dof, lo, hi, alpha,
                      bool(lo <= stat <= hi), p)


def test_distribution(samples, cdf, alpha=0.001, name="Kolmogorov-Smirnov test"):
    """Kolmogorov-Smirnov test that scalar samples follow the distribution with the given ``cdf``.

    ``cdf`` is a callable (e.g. ``scipy.stats.chi2(5).cdf``). Accepted when the p-value is at
    least ``alpha``; the interval reported is ``[0, critical distance]``.
    """
    x = check_finite(samples, "samples").ravel()
    if x.size < 5:
        raise InsufficientDataError("a Kolmogorov-Smirnov test needs at least 5 samples")
    res = _st.kstest(x, cdf)
    crit = float(_st.kstwo.ppf(1 - _alpha(alpha), x.size))
    return TestResult(name, float(res.statistic), x.size, 0.0, crit, alpha,
                      bool(res.pvalue >= alpha), float(res.pvalue))


def check_sample(samples, mean, cov, alpha=0.001):
    """Both :func:`test_mean` and :func:`test_covariance` (mean estimated) on one sample.

    Returns
    -------
    (TestResult, TestResult)
    """
    return test_mean(samples, mean, cov, alpha), test_covariance(samples, cov, None, alpha)




def sample_gaussian(cov, n, rng):
    """``n`` draws of ``N(0, cov)`` for a batch of covariances, shape (n, ..., d).

    ``cov`` (..., d, d) may be semidefinite: the square root is taken from its eigenvalue
    decomposition (negative rounding noise clipped to zero), so a singular covariance samples
    its support exactly.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    cov = check_covariance(cov, name="cov", semidefinite=True)
    w, V = np.linalg.eigh(cov)
    L = V * np.sqrt(np.clip(w, 0, None))[..., None, :]
    z = rng.standard_normal((int(n),) + cov.shape[:-1])
    return (L @ z[..., None])[..., 0]


def ellipse_points(mean, cov, k=1.0, num=200):
    """Points on the ellipse ``(x - mean)^T cov^-1 (x - mean) = k^2`` of 2D covariances.

    ``k = 1`` gives the standard ellipse. ``mean`` (..., 2), ``cov`` (..., 2, 2) positive
    definite; returns (..., num, 2), a closed curve (first and last point coincide).
    """
    mean = check_vectors(mean, 2, "mean")
    cov = check_covariance(cov, dim=2, name="cov")
    t = np.linspace(0.0, 2.0 * np.pi, num)
    circle = np.stack([np.cos(t), np.sin(t)], axis=-1)
    L = np.linalg.cholesky(cov)
    return mean[..., None, :] + k * np.einsum("...ij,nj->...ni", L, circle)


def inside_ellipse(x, mean, cov, k=1.0):
    """True where ``(x - mean)^T cov^-1 (x - mean) <= k^2``: coverage of a confidence ellipse.

    ``x`` (..., d) broadcasts against ``mean`` (..., d) and ``cov`` (..., d, d).
    """
    cov = check_covariance(cov, name="cov")
    d = check_vectors(x, cov.shape[-1], "x") - check_vectors(mean, cov.shape[-1], "mean")
    q = np.einsum("...i,...i->...", d, np.linalg.solve(cov, d[..., None])[..., 0])
    return q <= k**2
