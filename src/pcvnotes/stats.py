"""Statistical tests on Monte Carlo samples: mean, covariance matrix, variance factor.

These are the tests by which the book proves a formula: simulate, then test the hypothesis "the
samples follow the predicted distribution" at a stated level ``alpha``. Each returns a
:class:`TestResult` with the statistic, its critical interval and the verdict, so that a chapter
can ``assert result.accepted`` and a reader can print it.

References: Förstner & Wrobel (2016), Sect. 3.2 and 4.6.8; Anderson (2003), Sect. 10.8, for the
small-sample (Bartlett) correction of the covariance test.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg as _la
from scipy import stats as _st

from .errors import InsufficientDataError, InvalidValueError, ShapeError
from .validation import (
    check_covariance,
    check_finite,
    check_integer,
    check_positive,
    check_probability,
    check_rng,
    check_vectors,
)

__all__ = [
    "TestResult",
    "empirical_covariance",
    "test_mean",
    "test_covariance",
    "test_covariance_entries",
    "test_variance_factor",
    "test_distribution",
    "check_sample",
    "sample_gaussian",
    "ellipse_points",
    "inside_ellipse",
    "PowerResult",
    "PowerReport",
    "power",
    "power_mean",
    "power_covariance",
    "power_covariance_entries",
    "power_variance_factor",
    "power_distribution",
    "detectable_error",
    "DEFAULT_POWER",
]

#: The power every Monte Carlo test of the book must have against its named alternatives.
DEFAULT_POWER = 0.9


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
    setup: dict = field(default=None, repr=False, compare=False)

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
    if x.shape[0] == 0 or x.shape[1] == 0:
        raise InsufficientDataError(f"{name} is empty, shape {x.shape}")
    return x


def _alpha(alpha):
    return check_probability(alpha, "alpha")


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
                      float(_st.chi2.sf(stat, u)), {"kind": "mean", "n": n, "cov": cov})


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
                      float(_st.chi2.sf(stat, dof)),
                      {"kind": "covariance", "n": n, "nu": nu, "cov": cov,
                       "correction": bool(correction)})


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
        raise InvalidValueError("variance factors must be non-negative")
    redundancy = check_positive(redundancy, "redundancy", allow_zero=True)
    sigma0_sq_ref = check_positive(sigma0_sq_ref, "sigma0_sq_ref")
    if redundancy == 0:
        raise InsufficientDataError("the redundancy is 0: there is no variance factor to test")
    a = _alpha(alpha)
    k = s.size
    if ref_dof is None:
        dist, dof = _st.chi2(k * redundancy), k * redundancy
        stat = redundancy * s.sum() / sigma0_sq_ref
    else:
        if check_positive(ref_dof, "ref_dof", allow_zero=True) == 0:
            raise InsufficientDataError("ref_dof must be positive")
        dist, dof = _st.f(k * redundancy, ref_dof), (k * redundancy, ref_dof)
        stat = s.mean() / sigma0_sq_ref
    lo, hi = (float(q) for q in dist.ppf([a / 2, 1 - a / 2]))
    p = float(2 * min(dist.cdf(stat), dist.sf(stat)))
    return TestResult("variance factor test", float(stat), dof, lo, hi, alpha,
                      bool(lo <= stat <= hi), p,
                      {"kind": "variance factor", "k": k, "redundancy": redundancy,
                       "ref_dof": ref_dof})


def test_distribution(samples, cdf, alpha=0.001, name="Kolmogorov-Smirnov test"):
    """Kolmogorov-Smirnov test that scalar samples follow the distribution with the given ``cdf``.

    ``cdf`` is a callable (e.g. ``scipy.stats.chi2(5).cdf``). Accepted when the p-value is at
    least ``alpha``; the interval reported is ``[0, critical distance]``.
    """
    if not callable(cdf):
        raise InvalidValueError(f"cdf must be a callable (e.g. scipy.stats.chi2(5).cdf), got "
                                f"{type(cdf).__name__}")
    x = check_finite(samples, "samples").ravel()
    if x.size < 5:
        raise InsufficientDataError("a Kolmogorov-Smirnov test needs at least 5 samples")
    res = _st.kstest(x, cdf)
    crit = float(_st.kstwo.ppf(1 - _alpha(alpha), x.size))
    return TestResult(name, float(res.statistic), x.size, 0.0, crit, alpha,
                      bool(res.pvalue >= alpha), float(res.pvalue),
                      {"kind": "distribution", "n": x.size, "cdf": cdf})


def check_sample(samples, mean, cov, alpha=0.001):
    """Both :func:`test_mean` and :func:`test_covariance` (mean estimated) on one sample.

    Returns
    -------
    (TestResult, TestResult)
    """
    return test_mean(samples, mean, cov, alpha), test_covariance(samples, cov, None, alpha)


def test_covariance_entries(samples, cov, mean=None, alpha=0.001):
    """Test each variance and each correlation of samples (N, U) against ``cov`` (Bonferroni).

    The likelihood-ratio test of :func:`test_covariance` spreads its power over all
    ``U (U + 1) / 2`` directions in which a covariance matrix can be wrong; against an error in
    a *single* entry (one variance 10 % off, one correlation off by 0.1) a test of each entry is
    far more powerful. The ``m = U (U + 1) / 2`` entry tests, each two-sided at level
    ``alpha / m`` so that the family has level at most ``alpha``, are

    - variance ``i``: ``nu s_ii / cov_ii ~ chi2_nu`` (exact);
    - correlation ``ij``: Fisher's ``z = atanh(r_ij)``, normal with mean ``atanh(rho_ij)`` and
      variance ``1 / (nu - 2)`` (Anderson 2003, Sect. 4.2.3; accurate for the sample sizes of a
      Monte Carlo proof).

    The reported statistic is the largest entry deviation as a standard normal quantile
    (``Phi^-1(1 - p_min / 2)``), accepted when at most ``Phi^-1(1 - alpha / (2 m))``.
    ``nu = N - 1`` with the mean estimated (``mean=None``), ``N`` with the true mean given.
    """
    x = _samples(samples)
    n, u = x.shape
    cov = check_covariance(np.atleast_2d(cov), u, "cov")
    a = _alpha(alpha)
    nu = n - 1 if mean is None else n
    if nu < 10:
        raise InsufficientDataError(f"the entrywise covariance test needs at least 10 degrees of "
                                    f"freedom, got N = {n}")
    S = empirical_covariance(x, mean)
    m = u * (u + 1) // 2
    dist = _st.chi2(nu)
    q = nu * np.diag(S) / np.diag(cov)
    p = 2 * np.minimum(dist.cdf(q), dist.sf(q))
    names = [f"variance {i + 1}" for i in range(u)]
    if u > 1:
        ii, jj = np.triu_indices(u, 1)
        sd = np.sqrt(np.diag(S))
        r = np.clip(S[ii, jj] / (sd[ii] * sd[jj]), -1 + 1e-15, 1 - 1e-15)
        rho = cov[ii, jj] / np.sqrt(cov[ii, ii] * cov[jj, jj])
        z = (np.arctanh(r) - np.arctanh(rho)) * np.sqrt(nu - 2)
        p = np.concatenate([p, 2 * _st.norm.sf(np.abs(z))])
        names += [f"correlation {i + 1},{j + 1}" for i, j in zip(ii, jj)]
    k = int(np.argmin(p))
    stat = float(_st.norm.isf(p[k] / 2))
    upper = float(_st.norm.isf(a / (2 * m)))
    return TestResult(f"entrywise covariance test (worst: {names[k]})", stat, m, 0.0, upper, a,
                      bool(p[k] >= a / m), float(min(1.0, m * p[k])),
                      {"kind": "covariance entries", "n": n, "nu": nu, "cov": cov})


def sample_gaussian(cov, n, rng):
    """``n`` draws of ``N(0, cov)`` for a batch of covariances, shape (n, ..., d).

    ``cov`` (..., d, d) may be semidefinite: the square root is taken from its eigenvalue
    decomposition (negative rounding noise clipped to zero), so a singular covariance samples
    its support exactly.
    """
    check_rng(rng)
    n = check_integer(n, "n", minimum=0)
    cov = check_covariance(cov, name="cov", semidefinite=True)
    w, V = np.linalg.eigh(cov)
    L = V * np.sqrt(np.clip(w, 0, None))[..., None, :]
    z = rng.standard_normal((n,) + cov.shape[:-1])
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


# --------------------------------------------------------------------------------------------
# Power: the probability that a test rejects a named, relevant alternative.
#
# A Monte Carlo proof is only as strong as the errors it would find. The functions below compute
# the power of each test above at its level and sample size, against the book's default
# alternatives, without re-running the simulation that produced the samples: the distribution of
# each test statistic under a Gaussian alternative is known (mean and variance-factor tests, in
# closed form) or cheap to simulate (covariance test, through the Bartlett decomposition of the
# Wishart distribution, 2U chi-square draws per replication).
# --------------------------------------------------------------------------------------------

#: Replications of a simulated power; the standard error of a power near 0.9 is 0.005.
POWER_REPS = 4000


@dataclass(frozen=True)
class PowerResult:
    """Power of one test against one family of alternatives (the worst member of the family).

    Attributes
    ----------
    test : str
        The test (``"covariance test"``, ...).
    alternative : str
        The family, in words (``"one variance 10 % off"``).
    power : float
        Probability of rejection under the worst member of the family.
    worst : str
        Which member is the worst (``"variance 3, -10 %"``).
    alpha : float
    n : int
        Sample size of the test.
    reps : int or None
        Replications of the simulation, or ``None`` where the power is exact (closed form).
    std_error : float
        Monte Carlo standard error of ``power`` (0 where exact).
    error : float
        Size of the error in the family (0.1 for 10 %).
    """

    test: str
    alternative: str
    power: float
    worst: str
    alpha: float
    n: int
    reps: object
    std_error: float
    error: float

    def __str__(self):
        how = "exact" if self.reps is None else f"{self.reps} reps, s.e. {self.std_error:.3f}"
        return (f"power {self.power:.3f} of the {self.test} (alpha {self.alpha:g}, n {self.n}) "
                f"against {self.alternative} (worst: {self.worst}; {how})")


@dataclass(frozen=True)
class PowerReport:
    """Powers of one test against each of its default (or given) families of alternatives."""

    results: tuple

    @property
    def min(self):
        """The smallest power over all families."""
        return min(r.power for r in self.results)

    def sufficient(self, level=DEFAULT_POWER):
        """True if the power against every family is at least ``level``."""
        return self.min >= level

    def __iter__(self):
        return iter(self.results)

    def __str__(self):
        return "\n".join(str(r) for r in self.results)


def _percent(e):
    return f"{100 * e:g} %"


def _check_n(n, minimum=1):
    return check_integer(n, "n", minimum=minimum)


def power_mean(cov, n, alpha=0.001, bias=0.1):
    """Power of :func:`test_mean` against a bias of ``bias`` standard deviations in any one
    component (the worst component), exact.

    Under a bias ``d`` the statistic is noncentral ``chi2_U`` with noncentrality
    ``n d^T cov^-1 d``; for ``d = bias sigma_i e_i`` that is ``n bias^2 cov_ii (cov^-1)_ii``.

    Parameters
    ----------
    cov : array_like (U, U)
        Covariance of one sample.
    n : int
        Number of samples.
    bias : float or array_like (U,) or (A, U)
        A relative bias (scalar: that many standard deviations in each single component), or
        explicit bias vectors (absolute, one alternative per row; the worst one is reported).
    """
    cov = check_covariance(np.atleast_2d(cov), name="cov")
    n = _check_n(n)
    a = _alpha(alpha)
    u = cov.shape[-1]
    P = np.linalg.inv(cov)
    if np.ndim(bias) == 0:
        b = check_positive(bias, "bias")
        lam = n * b**2 * np.diag(cov) * np.diag(P)
        names = [f"component {i + 1}" for i in range(u)]
        family = f"a bias of {b:g} sigma in one component"
        size = b
    else:
        d = np.atleast_2d(check_vectors(bias, u, "bias"))
        lam = n * np.einsum("ai,ij,aj->a", d, P, d)
        names = [f"bias vector {i + 1}" for i in range(len(d))]
        family = "the given bias vectors"
        size = float(np.max(np.abs(d) / np.sqrt(np.diag(cov))))
    crit = _st.chi2.ppf(1 - a, u)
    pw = _st.ncx2.sf(crit, u, lam)
    i = int(np.argmin(pw))
    return PowerResult("mean test", family, float(pw[i]), names[i], a, n, None, 0.0, size)


def power_variance_factor(redundancy, k=1, alpha=0.001, factor=0.1, ref_dof=None):
    """Power of :func:`test_variance_factor` against a variance factor ``1 +- factor`` times the
    reference (the worse of the two directions), exact.

    With the reference known, ``R sum s_k / sigma0^2`` is ``(1 + e) chi2_{K R}`` under the
    alternative; with an estimated reference it is ``(1 + e) F(K R, ref_dof)``.
    """
    red = check_positive(redundancy, "redundancy")
    k = check_integer(k, "k", minimum=1)
    a = _alpha(alpha)
    e = check_positive(factor, "factor")
    if ref_dof is None:
        dist = _st.chi2(k * red)
    else:
        dist = _st.f(k * red, check_positive(ref_dof, "ref_dof"))
    lo, hi = dist.ppf([a / 2, 1 - a / 2])
    best = None
    for sign in (+1, -1):
        f = 1 + sign * e
        if f <= 0:
            continue
        pw = float(dist.cdf(lo / f) + dist.sf(hi / f))
        if best is None or pw < best[0]:
            best = (pw, f"factor {f:g}")
    return PowerResult("variance factor test", f"a variance factor {_percent(e)} off", best[0],
                       best[1], a, k, None, 0.0, e)


def _covariance_statistic_samples(lam, nu, reps, rng, correction):
    """Covariance-test statistics under alternatives with relative spectra ``lam`` (A, U).

    The statistic is invariant under ``x -> T x``, so under a true covariance ``cov1`` it depends
    only on the eigenvalues ``lam`` of ``cov0^-1 cov1``. With ``nu S = L A A^T L^T``
    (Bartlett: ``A`` lower triangular, ``A_ii^2 ~ chi2_{nu-i+1}``, ``A_ij ~ N(0, 1)``) the
    diagonal of ``nu S`` in the eigenbasis is ``lam_i (a_i + b_i)`` with independent
    ``a_i ~ chi2_{nu-i+1}``, ``b_i ~ chi2_{i-1}``, and ``det(nu S) = prod lam_i a_i``.
    Common random numbers across alternatives make the reported worst case stable.
    """
    A, u = lam.shape
    i = np.arange(u)
    a = rng.chisquare(nu - i, size=(reps, u))
    b = np.zeros((reps, u))
    if u > 1:
        b[:, 1:] = rng.chisquare(i[1:], size=(reps, u - 1))
    ln_a = np.log(a / nu).sum(axis=1)                            # (reps,)
    tr = (a + b) / nu                                            # (reps, u)
    stat = nu * (-(np.log(lam).sum(axis=1))[:, None] - ln_a[None, :]
                 + lam @ tr.T - u)                               # (A, reps)
    if correction:
        stat *= 1 - (2 * u + 1 - 2 / (u + 1)) / (6 * nu)
    return stat


def _variance_spectra(cov, e):
    """Relative spectra of ``cov`` with one variance changed by the factor ``1 + e``."""
    u = cov.shape[-1]
    P = np.linalg.inv(cov)
    mu = 1 + e * np.diag(cov) * np.diag(P)          # the one eigenvalue that is not 1
    lam = np.ones((u, u))
    lam[:, 0] = mu   # same position for all: equal spectra get equal (common-random) estimates
    names = [f"variance {i + 1} {'+' if e > 0 else '-'}{_percent(abs(e))}" for i in range(u)]
    # lowering the variance of a variable that the others nearly determine (cov_ii P_ii >= 1/e)
    # leaves no covariance matrix: such a change is not an alternative the data could follow
    ok = mu > 0
    return lam[ok], [nm for nm, k in zip(names, ok) if k]


def _correlation_spectra(cov, e):
    """Relative spectra of ``cov`` with one correlation changed by ``e`` (valid ones only).

    ``cov1 = cov + e s_i s_j (e_i e_j^T + e_j e_i^T)`` is a rank-2 change: the eigenvalues of
    ``cov^-1 cov1`` other than 1 are ``1 + e s_i s_j (P_ij +- sqrt(P_ii P_jj))``, ``P = cov^-1``.
    """
    u = cov.shape[-1]
    if u < 2:
        return np.ones((0, u)), []
    P = np.linalg.inv(cov)
    s = np.sqrt(np.diag(cov))
    ii, jj = np.triu_indices(u, 1)
    root = np.sqrt(P[ii, ii] * P[jj, jj])
    scale = e * s[ii] * s[jj]
    mu1, mu2 = 1 + scale * (P[ii, jj] + root), 1 + scale * (P[ii, jj] - root)
    rho = cov[ii, jj] / (s[ii] * s[jj])
    ok = (mu1 > 0) & (mu2 > 0) & (np.abs(rho + e) < 1)
    lam = np.ones((len(ii), u))
    lam[:, 0], lam[:, 1] = mu1, mu2   # order is irrelevant: only the spectrum matters
    names = [f"correlation {a + 1},{b + 1} {'+' if e > 0 else '-'}{abs(e):g}"
             for a, b in zip(ii, jj)]
    return lam[ok], [nm for nm, k in zip(names, ok) if k]


def power_covariance(cov, n, alpha=0.001, mean_known=False, correction=True,
                     variance_error=0.1, correlation_error=0.1, alternatives=None,
                     reps=POWER_REPS, seed=0):
    """Power of :func:`test_covariance` against the book's default alternatives, by simulation.

    Families (each: the worst member, both signs):

    - *one variance off*: ``cov_ii -> (1 +- variance_error) cov_ii``, all else unchanged (a
      lowered variance that would leave no positive definite matrix is not an alternative);
    - *one correlation off*: ``rho_ij -> rho_ij +- correlation_error`` (where the result is still
      a covariance matrix).

    Parameters
    ----------
    cov : array_like (U, U)
        The hypothesised covariance.
    n : int
        Number of samples of the test; ``nu = n - 1`` (mean estimated) or ``n`` (``mean_known``).
    variance_error, correlation_error : float or None
        Sizes of the default families; ``None`` leaves a family out.
    alternatives : dict, optional
        ``{name: cov1}``: explicit alternative covariance matrices, reported as one family
        (worst member) in addition to the defaults.
    reps : int
        Replications (standard error about ``sqrt(p (1 - p) / reps)``).
    seed : int
        Seed of the simulation's own generator: the power is a property of the test, not of the
        chapter's random stream.

    Returns
    -------
    PowerReport
    """
    cov = check_covariance(np.atleast_2d(cov), name="cov")
    n = _check_n(n, 2)
    a = _alpha(alpha)
    reps = check_integer(reps, "reps", minimum=100)
    u = cov.shape[-1]
    nu = n if mean_known else n - 1
    if nu <= u:
        raise InsufficientDataError(f"the covariance test needs more than {u} degrees of "
                                    f"freedom; n = {n}")
    dof = u * (u + 1) // 2
    crit = _st.chi2.ppf(1 - a, dof)
    families = []
    if variance_error is not None:
        e = check_positive(variance_error, "variance_error")
        spectra = [_variance_spectra(cov, +e)]
        if e < 1:
            spectra.append(_variance_spectra(cov, -e))
        families.append((f"one variance {_percent(e)} off", spectra, e))
    if correlation_error is not None and u > 1:
        e = check_positive(correlation_error, "correlation_error")
        families.append((f"one correlation off by {e:g}",
                         [_correlation_spectra(cov, +e), _correlation_spectra(cov, -e)], e))
    if alternatives:
        lams, names = [], []
        for name, c1 in alternatives.items():
            c1 = check_covariance(c1, u, f"alternative {name!r}")
            lams.append(_la.eigh(c1, cov, eigvals_only=True))
            names.append(str(name))
        families.append(("the given alternatives", [(np.array(lams), names)], float("nan")))
    if not families:
        raise InvalidValueError("no alternative to compute a power against")
    results = []
    for label, spectra, size in families:
        lam = np.concatenate([s[0] for s in spectra])
        names = [nm for s in spectra for nm in s[1]]
        if len(lam) == 0:
            continue
        stat = _covariance_statistic_samples(lam, nu, reps, np.random.default_rng(seed),
                                             correction)
        pw = (stat > crit).mean(axis=1)
        i = int(np.argmin(pw))
        se = float(np.sqrt(pw[i] * (1 - pw[i]) / reps))
        results.append(PowerResult("covariance test", label, float(pw[i]), names[i], a, n,
                                   reps, se, size))
    return PowerReport(tuple(results))


def power_covariance_entries(cov, n, alpha=0.001, mean_known=False, variance_error=0.1,
                             correlation_error=0.1, reps=POWER_REPS, seed=0):
    """Power of :func:`test_covariance_entries` against one variance / one correlation off.

    A lower bound for the whole family of entry tests, taken as the power of the one entry test
    that the alternative targets: exact (chi-square) for a variance, simulated from the 2x2
    Wishart distribution of the pair's sample covariance for a correlation (both signs, every
    pair where the changed matrix is a covariance; worst case reported).
    """
    cov = check_covariance(np.atleast_2d(cov), name="cov")
    n = _check_n(n, 11)
    a = _alpha(alpha)
    reps = check_integer(reps, "reps", minimum=100)
    u = cov.shape[-1]
    nu = n if mean_known else n - 1
    m = u * (u + 1) // 2
    results = []
    if variance_error is not None:
        e = check_positive(variance_error, "variance_error")
        dist = _st.chi2(nu)
        lo, hi = dist.ppf([a / (2 * m), 1 - a / (2 * m)])
        worst = None
        for f in (1 + e, 1 - e):
            if f <= 0:
                continue
            pw = float(dist.cdf(lo / f) + dist.sf(hi / f))
            if worst is None or pw < worst[0]:
                worst = (pw, f"any variance {'+' if f > 1 else '-'}{_percent(e)}")
        results.append(PowerResult("entrywise covariance test", f"one variance {_percent(e)} off",
                                   worst[0], worst[1], a, n, None, 0.0, e))
    if correlation_error is not None and u > 1:
        e = check_positive(correlation_error, "correlation_error")
        ii, jj = np.triu_indices(u, 1)
        rho = cov[ii, jj] / np.sqrt(cov[ii, ii] * cov[jj, jj])
        rho1 = np.concatenate([rho + e, rho - e])
        rho0 = np.concatenate([rho, rho])
        names = ([f"correlation {i + 1},{j + 1} +{e:g}" for i, j in zip(ii, jj)]
                 + [f"correlation {i + 1},{j + 1} -{e:g}" for i, j in zip(ii, jj)])
        ok = np.abs(rho1) < 1
        rho0, rho1 = rho0[ok], rho1[ok]
        names = [nm for nm, k in zip(names, ok) if k]
        # unique pairs of (null, alternative) correlations: the power depends on nothing else
        key, inv = np.unique(np.round(np.stack([rho0, rho1], 1), 12), axis=0, return_inverse=True)
        rng = np.random.default_rng(seed)
        a11 = rng.chisquare(nu, reps)
        a22 = rng.chisquare(nu - 1, reps)
        a21 = rng.standard_normal(reps)
        # nu S = L A A^T L^T for the 2x2 correlation matrix with rho1; r is its correlation
        r1 = key[:, 1][:, None]
        s11 = a11[None, :]
        s12 = r1 * a11 + np.sqrt(1 - r1**2) * np.sqrt(a11) * a21
        s22 = r1**2 * a11 + 2 * r1 * np.sqrt(1 - r1**2) * np.sqrt(a11) * a21 \
            + (1 - r1**2) * (a21**2 + a22)
        r = np.clip(s12 / np.sqrt(s11 * s22), -1 + 1e-15, 1 - 1e-15)
        z = (np.arctanh(r) - np.arctanh(key[:, 0][:, None])) * np.sqrt(nu - 2)
        pw_key = (2 * _st.norm.sf(np.abs(z)) < a / m).mean(axis=1)
        pw = pw_key[inv.ravel()]
        k = int(np.argmin(pw))
        results.append(PowerResult("entrywise covariance test", f"one correlation off by {e:g}",
                                   float(pw[k]), names[k], a, n, reps,
                                   float(np.sqrt(pw[k] * (1 - pw[k]) / reps)), e))
    if not results:
        raise InvalidValueError("no alternative to compute a power against")
    return PowerReport(tuple(results))


def power_distribution(cdf, n, sampler, alpha=0.001, reps=1000, seed=0,
                       alternative="the given alternative"):
    """Power of :func:`test_distribution` (Kolmogorov-Smirnov) against samples from ``sampler``.

    ``sampler(rng, size)`` draws from the alternative distribution. Exact KS p-values are
    replaced by the critical distance of the level, which is the same decision.
    """
    if not callable(cdf) or not callable(sampler):
        raise InvalidValueError("cdf and sampler must be callables")
    n = _check_n(n, 5)
    a = _alpha(alpha)
    reps = check_integer(reps, "reps", minimum=50)
    rng = np.random.default_rng(seed)
    x = np.sort(np.asarray(sampler(rng, (reps, n)), dtype=float), axis=1)
    F = cdf(x)
    k = np.arange(1, n + 1)
    dist = np.maximum((k / n - F).max(axis=1), (F - (k - 1) / n).max(axis=1))
    crit = _st.kstwo.ppf(1 - a, n)
    pw = float((dist > crit).mean())
    return PowerResult("Kolmogorov-Smirnov test", alternative, pw, alternative, a, n, reps,
                       float(np.sqrt(pw * (1 - pw) / reps)), float("nan"))


def _scaled_sampler(cdf, f):
    dist = getattr(cdf, "__self__", None)
    if dist is None or not hasattr(dist, "ppf"):
        raise InvalidValueError("give `sampler`: the cdf is not a frozen scipy distribution's "
                                "cdf, so the default (scaled) alternative cannot be drawn")
    # the distribution's own sampler: inverting its cdf costs far more for large n
    return lambda rng, size: f * dist.rvs(size=size, random_state=rng)


def power(result, level=None, **alternatives):
    """Power of the test that produced ``result`` (a :class:`TestResult`) at its own level and
    sample size, against the book's default alternatives.

    Defaults per test (each the worst case over the family, both signs):

    - mean test: a bias of 0.1 sigma in any one component (``bias=``);
    - covariance test: any one variance 10 % off (``variance_error=``) and any one correlation off
      by 0.1 (``correlation_error=``), plus explicit ``alternatives={name: cov}``;
    - variance-factor test: a variance factor 10 % off (``factor=``);
    - Kolmogorov-Smirnov test: the null distribution scaled by ``1 +- 0.1`` (``factor=``, needs the
      cdf of a frozen scipy distribution), or ``sampler=`` for another alternative.

    Keyword arguments change the sizes of the defaults; ``level`` is unused here and accepted so
    that callers can pass the same options to :func:`detectable_error`.

    Returns
    -------
    PowerReport
    """
    if not isinstance(result, TestResult) or not result.setup:
        raise InvalidValueError("power() needs a TestResult returned by a test of pcvnotes.stats")
    st = result.setup
    kind = st["kind"]
    if kind == "mean":
        return PowerReport((power_mean(st["cov"], st["n"], result.alpha,
                                       alternatives.get("bias", 0.1)),))
    if kind == "covariance":
        opts = {k: alternatives[k] for k in ("variance_error", "correlation_error",
                                              "alternatives", "reps") if k in alternatives}
        return power_covariance(st["cov"], st["n"], result.alpha,
                                mean_known=st["nu"] == st["n"], correction=st["correction"],
                                **opts)
    if kind == "covariance entries":
        opts = {k: alternatives[k] for k in ("variance_error", "correlation_error", "reps")
                if k in alternatives}
        return power_covariance_entries(st["cov"], st["n"], result.alpha,
                                        mean_known=st["nu"] == st["n"], **opts)
    if kind == "variance factor":
        return PowerReport((power_variance_factor(st["redundancy"], st["k"], result.alpha,
                                                  alternatives.get("factor", 0.1),
                                                  st["ref_dof"]),))
    if kind == "distribution":
        if "sampler" in alternatives:
            return PowerReport((power_distribution(
                st["cdf"], st["n"], alternatives["sampler"], result.alpha,
                alternative=alternatives.get("alternative", "the given alternative")),))
        e = alternatives.get("factor", 0.1)
        out = [power_distribution(st["cdf"], st["n"], _scaled_sampler(st["cdf"], 1 + s * e),
                                  result.alpha, alternative=f"the distribution scaled by "
                                  f"{1 + s * e:g}") for s in (+1, -1)]
        worst = min(out, key=lambda r: r.power)
        return PowerReport((PowerResult(worst.test, f"the distribution scaled by 1 +- {e:g}",
                                        worst.power, worst.worst, worst.alpha, worst.n,
                                        worst.reps, worst.std_error, e),))
    raise InvalidValueError(f"no power function for a {kind} test")


_FAMILY_KEYS = {"mean": "bias", "variance factor": "factor", "distribution": "factor"}


def detectable_error(result, family=None, level=DEFAULT_POWER, upper=10.0, tol=0.01):
    """The smallest error size that the test behind ``result`` detects with power ``level``.

    ``family`` names the size parameter of :func:`power` (``"variance_error"``,
    ``"correlation_error"``, ``"bias"``, ``"factor"``); by default the one of the test's first
    family. Found by bisection on a log scale to a relative ``tol``; simulated powers use common
    random numbers, so the power is monotone in the size and the bisection is well defined.

    Returns
    -------
    float
        The error size (e.g. 0.23 for a variance 23 % off), or ``inf`` if even ``upper`` is not
        detected.
    """
    kind = result.setup["kind"] if isinstance(result, TestResult) and result.setup else None
    if kind is None:
        raise InvalidValueError("detectable_error() needs a TestResult of pcvnotes.stats")
    key = family or _FAMILY_KEYS.get(kind, "variance_error")
    off = ({"variance_error": None, "correlation_error": None}
           if kind in ("covariance", "covariance entries") else {})
    off.pop(key, None)

    def pw(e):
        return power(result, **off, **{key: e}).min

    hi = upper if key != "correlation_error" else 0.99
    if pw(hi) < level:
        return float("inf")
    lo = 1e-4
    if pw(lo) >= level:
        return lo
    while hi / lo > 1 + tol:
        mid = np.sqrt(lo * hi)
        if pw(mid) >= level:
            hi = mid
        else:
            lo = mid
    return float(hi)
