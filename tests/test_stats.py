"""Tests of pcvnotes.stats, including the level and power of each test checked by simulation.

Level checks: a test at level alpha applied to many independent samples that satisfy its
hypothesis must reject in a fraction compatible with alpha (binomial test at 1e-4, so the check
itself fails by chance about once in 10^4 seeds; the seeds are fixed, so it does not flake).
Power checks: a covariance 10 % too large in one standard deviation is rejected.
"""

import numpy as np
import pytest
from scipy import stats as st

from pcvnotes import (
    CovarianceError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    stats,
)

U = 4
COV = np.array([[4.0, 1.0, 0.5, 0.0],
                [1.0, 2.0, 0.3, 0.2],
                [0.5, 0.3, 1.0, -0.4],
                [0.0, 0.2, -0.4, 3.0]])


def rejection_rate_is_compatible(rejected, alpha):
    """Two-sided binomial test that the observed rejections are compatible with level alpha."""
    k, n = int(np.sum(rejected)), len(rejected)
    return st.binomtest(k, n, alpha).pvalue > 1e-4


@pytest.mark.parametrize("n", [30, 300])
def test_covariance_test_has_its_level(n):
    rng = np.random.default_rng(10 + n)
    reps, alpha = 4000, 0.05
    x = rng.multivariate_normal(np.zeros(U), COV, size=(reps, n))
    rejected = [not stats.test_covariance(xi, COV, alpha=alpha).accepted for xi in x]
    assert rejection_rate_is_compatible(rejected, alpha), np.mean(rejected)


def test_covariance_test_has_its_level_at_small_n():
    """N = 12, U = 4: here the degree of freedom taken by the estimated mean matters (nu = N - 1
    instead of N changes the statistic by 9 %), so the level check sees it."""
    rng = np.random.default_rng(11)
    reps, alpha = 20_000, 0.05
    x = rng.standard_normal((reps, 12, U)) @ np.linalg.cholesky(COV).T
    rejected = [not stats.test_covariance(xi, COV, alpha=alpha).accepted for xi in x]
    assert rejection_rate_is_compatible(rejected, alpha), np.mean(rejected)


def test_covariance_test_with_known_mean_has_its_level():
    rng = np.random.default_rng(12)
    reps, alpha = 4000, 0.05
    mu = np.arange(U, dtype=float)
    x = rng.multivariate_normal(mu, COV, size=(reps, 50))
    rejected = [not stats.test_covariance(xi, COV, mean=mu, alpha=alpha).accepted for xi in x]
    assert rejection_rate_is_compatible(rejected, alpha)


def test_covariance_test_detects_ten_percent_in_one_sigma():
    """Power at alpha = 0.001, N = 5000: sigma_1 10 % too large is rejected in >= 99 % of runs."""
    rng = np.random.default_rng(13)
    wrong = COV.copy()
    wrong[0, :] *= 1.1
    wrong[:, 0] *= 1.1
    reps = 200
    x = rng.multivariate_normal(np.zeros(U), COV, size=(reps, 5000))
    accepted_wrong = [stats.test_covariance(xi, wrong).accepted for xi in x]
    accepted_right = [stats.test_covariance(xi, COV).accepted for xi in x]
    assert np.mean(accepted_wrong) <= 0.01
    assert np.mean(accepted_right) >= 0.98


def test_mean_test_has_its_level_and_power():
    rng = np.random.default_rng(14)
    reps, alpha, n = 4000, 0.05, 20
    x = rng.multivariate_normal(np.zeros(U), COV, size=(reps, n))
    rejected = [not stats.test_mean(xi, np.zeros(U), COV, alpha).accepted for xi in x]
    assert rejection_rate_is_compatible(rejected, alpha)
    # a bias of 0.1 sigma in the first coordinate, N = 10^4 samples, is found at alpha = 0.001
    y = rng.multivariate_normal([0.2, 0, 0, 0], COV, size=10_000)
    assert not stats.test_mean(y, np.zeros(U), COV).accepted
    assert stats.test_mean(y, [0.2, 0, 0, 0], COV).accepted


def test_variance_factor_test_level_and_power():
    rng = np.random.default_rng(15)
    red, reps, alpha = 7, 4000, 0.05
    s = rng.chisquare(red, size=(reps, 25)) / red
    rejected = [not stats.test_variance_factor(si, red, alpha).accepted for si in s]
    assert rejection_rate_is_compatible(rejected, alpha)
    # 1000 estimates with sigma 10 % too large: rejected
    big = 1.21 * rng.chisquare(red, size=1000) / red
    assert not stats.test_variance_factor(big, red).accepted
    assert stats.test_variance_factor(big, red, sigma0_sq_ref=1.21).accepted


def test_variance_factor_f_test():
    rng = np.random.default_rng(16)
    red, ref_dof, reps, alpha = 5, 40, 4000, 0.05
    s = rng.chisquare(red, size=reps) / red
    ref = rng.chisquare(ref_dof, size=reps) / ref_dof
    rejected = [not stats.test_variance_factor(a, red, alpha, b, ref_dof).accepted
                for a, b in zip(s, ref)]
    assert rejection_rate_is_compatible(rejected, alpha)


def test_distribution_test():
    rng = np.random.default_rng(17)
    x = rng.chisquare(3, size=2000)
    assert stats.test_distribution(x, st.chi2(3).cdf).accepted
    assert not stats.test_distribution(1.1 * x, st.chi2(3).cdf).accepted


def test_result_reads_well():
    rng = np.random.default_rng(18)
    r = stats.test_mean(rng.normal(size=(100, 2)), [0, 0], np.eye(2))
    text = str(r)
    assert "mean test" in text and ("accepted" in text or "REJECTED" in text)
    assert r.lower <= r.statistic <= r.upper if r.accepted else r.statistic > r.upper


def test_empirical_covariance_is_unbiased_both_ways():
    rng = np.random.default_rng(19)
    x = rng.multivariate_normal(np.zeros(U), COV, size=(2000, 5))
    est = np.mean([stats.empirical_covariance(xi) for xi in x], axis=0)
    est_known = np.mean([stats.empirical_covariance(xi, np.zeros(U)) for xi in x], axis=0)
    # each entry's standard error is about sqrt(2 * 4^2 / (4 * 2000)) < 0.1
    assert np.abs(est - COV).max() < 0.2
    assert np.abs(est_known - COV).max() < 0.2


def test_bad_input():
    x = np.random.default_rng(20).normal(size=(10, 3))
    with pytest.raises(InsufficientDataError):
        stats.test_covariance(x[:3], np.eye(3))
    with pytest.raises(CovarianceError):
        stats.test_covariance(x, -np.eye(3))
    with pytest.raises(CovarianceError):
        stats.test_mean(x, np.zeros(3), np.array([[1, 2, 0], [0, 1, 0], [0, 0, 1.0]]))
    with pytest.raises(ShapeError):
        stats.test_mean(x, np.zeros(2), np.eye(3))
    with pytest.raises(NonFiniteError):
        stats.test_mean(np.full((10, 3), np.nan), np.zeros(3), np.eye(3))
    with pytest.raises(InsufficientDataError):
        stats.test_mean(np.zeros((0, 3)), np.zeros(3), np.eye(3))
    with pytest.raises(InsufficientDataError):
        stats.test_variance_factor([1.0], 0)
    with pytest.raises(ValueError):
        stats.test_mean(x, np.zeros(3), np.eye(3), alpha=1.5)


def test_ellipse_points_and_coverage():
    cov = np.array([[4.0, 1.0], [1.0, 0.5]])
    pts = stats.ellipse_points([1.0, -1.0], cov, num=50)
    assert pts.shape == (50, 2)
    d = pts - [1.0, -1.0]
    q = np.einsum("ni,ni->n", d, np.linalg.solve(cov, d.T).T)
    np.testing.assert_allclose(q, 1.0)
    d2 = stats.ellipse_points([1.0, -1.0], cov, k=2.0, num=50) - [1.0, -1.0]
    np.testing.assert_allclose(np.einsum("ni,ni->n", d2, np.linalg.solve(cov, d2.T).T), 4.0)
    rng = np.random.default_rng(9)
    x = rng.multivariate_normal([1.0, -1.0], cov, size=20000)
    frac = stats.inside_ellipse(x, [1.0, -1.0], cov).mean()
    res = st.binomtest(int(frac * 20000), 20000, 1 - np.exp(-0.5))
    assert res.pvalue > 0.001
    with pytest.raises(ShapeError):
        stats.ellipse_points([0.0, 0.0, 0.0], np.eye(3))


def test_sample_gaussian_batched_and_semidefinite():
    rng = np.random.default_rng(21)
    covs = np.stack([COV, 2 * COV])
    x = stats.sample_gaussian(covs, 20_000, rng)
    assert x.shape == (20_000, 2, U)
    assert stats.test_covariance(x[:, 0], COV, mean=np.zeros(U)).accepted
    assert stats.test_covariance(x[:, 1], 2 * COV, mean=np.zeros(U)).accepted
    singular = np.outer([1.0, 2.0], [1.0, 2.0])  # rank one: all draws on the line (1, 2) t
    y = stats.sample_gaussian(singular, 100, rng)
    assert np.allclose(y[:, 1], 2 * y[:, 0])
    with pytest.raises(TypeError):
        stats.sample_gaussian(COV, 10, 0)
    with pytest.raises(CovarianceError):
        stats.sample_gaussian(-COV, 10, rng)


# --- power ----------------------------------------------------------------------------------
# Each computed power is compared with the rejection rate of the test itself, applied to samples
# drawn under the alternative (binomial test at 1e-4 on the difference).


def _compatible(power, rejected):
    k, n = int(np.sum(rejected)), len(rejected)
    return st.binomtest(k, n, min(max(power, 1e-6), 1 - 1e-6)).pvalue > 1e-4


def _changed(cov, worst):
    """The alternative named by a PowerResult.worst of the default families."""
    c1 = cov.copy()
    w = worst.split()
    if w[0] == "variance":
        i, e = int(w[1]) - 1, float(w[2]) / 100
        c1[i, i] *= 1 + e
    else:
        i, j = (int(q) - 1 for q in w[1].split(","))
        e = float(w[2]) * np.sqrt(cov[i, i] * cov[j, j])
        c1[i, j] += e
        c1[j, i] += e
    return c1


@pytest.mark.parametrize("mean_known", [False, True])
def test_power_of_covariance_test_matches_its_rejection_rate(mean_known):
    n, reps = 1500, 600
    report = stats.power_covariance(COV, n, mean_known=mean_known)
    rng = np.random.default_rng(30 + mean_known)
    for r in report:
        L = np.linalg.cholesky(_changed(COV, r.worst))
        x = rng.standard_normal((reps, n, U)) @ L.T
        mean = np.zeros(U) if mean_known else None
        rejected = [not stats.test_covariance(xi, COV, mean=mean).accepted for xi in x]
        assert _compatible(r.power, rejected), (r, np.mean(rejected))


def test_power_of_covariance_test_exact_in_one_dimension():
    """U = 1, mean known: the statistic n (s - 1 - ln s) with n s ~ lam chi2_n; the rejection
    region s < a or s > b is found by root finding and its probability is exact."""
    from scipy.optimize import brentq
    n, alpha, lam = 3000, 0.001, 1.1
    crit = st.chi2.ppf(1 - alpha, 1) / (1 - (2 + 1 - 1) / (6 * n))

    def f(s):
        return n * (s - 1 - np.log(s)) - crit

    a, b = brentq(f, 1e-3, 1.0), brentq(f, 1.0, 10.0)
    exact = st.chi2.cdf(n * a / lam, n) + st.chi2.sf(n * b / lam, n)
    worst = stats.power_covariance([[1.0]], n, alpha, mean_known=True).min
    # the default family reports the worse of +-10 %; the +10 % alternative on its own:
    plus = stats.power_covariance([[1.0]], n, alpha, mean_known=True, variance_error=None,
                                  alternatives={"+10 %": [[lam]]}).min
    assert abs(plus - exact) < 4 * np.sqrt(exact * (1 - exact) / 4000)
    assert worst <= plus


def test_power_of_mean_test_exact():
    """U = 1: the statistic is (Z + sqrt(n) b)^2, so the power is a normal probability."""
    n, b, alpha = 2500, 0.1, 0.001
    z = st.norm.isf(alpha / 2)
    exact = st.norm.sf(z - np.sqrt(n) * b) + st.norm.cdf(-z - np.sqrt(n) * b)
    r = stats.power_mean([[4.0]], n, alpha, bias=b)
    assert np.isclose(r.power, exact, rtol=1e-10)
    # correlated case: the rejection rate of the test under the reported worst bias
    rep = stats.power_mean(COV, 1500)
    i = int(rep.worst.split()[-1]) - 1
    shift = np.zeros(U)
    shift[i] = 0.1 * np.sqrt(COV[i, i])
    rng = np.random.default_rng(33)
    x = rng.standard_normal((2000, 1500, U)) @ np.linalg.cholesky(COV).T + shift
    rejected = [not stats.test_mean(xi, np.zeros(U), COV).accepted for xi in x]
    assert _compatible(rep.power, rejected), (rep, np.mean(rejected))
    # the worst component is the one with the smallest cov_ii (cov^-1)_ii
    assert i == int(np.argmin(np.diag(COV) * np.diag(np.linalg.inv(COV))))


@pytest.mark.parametrize("ref_dof", [None, 60])
def test_power_of_variance_factor_test_matches_its_rejection_rate(ref_dof):
    red, k, alpha = 12, 150, 0.001
    r = stats.power_variance_factor(red, k, alpha, 0.1, ref_dof)
    f = float(r.worst.split()[-1])
    rng = np.random.default_rng(34)
    s = f * rng.chisquare(red, size=(4000, k)) / red
    ref = (np.ones(4000) if ref_dof is None
           else rng.chisquare(ref_dof, size=4000) / ref_dof)
    rejected = [not stats.test_variance_factor(si, red, alpha, ri, ref_dof).accepted
                for si, ri in zip(s, ref)]
    assert _compatible(r.power, rejected), (r, np.mean(rejected))


def test_power_of_entrywise_test_matches_its_rejection_rate():
    n, reps = 4000, 600
    report = stats.power_covariance_entries(COV, n)
    rng = np.random.default_rng(35)
    for r in report:
        if r.worst.startswith("any variance"):
            # the exact power is the same for every variance; test it on the last one
            c1 = COV.copy()
            c1[U - 1, U - 1] *= 1.1 if "+" in r.worst else 0.9
        else:
            c1 = _changed(COV, r.worst)
        x = rng.standard_normal((reps, n, U)) @ np.linalg.cholesky(c1).T
        rejected = [not stats.test_covariance_entries(xi, COV).accepted for xi in x]
        assert _compatible(r.power, rejected), (r, np.mean(rejected))


def test_entrywise_test_has_its_level():
    rng = np.random.default_rng(36)
    x = rng.standard_normal((4000, 300, U)) @ np.linalg.cholesky(COV).T
    rejected = [not stats.test_covariance_entries(xi, COV, alpha=0.05).accepted for xi in x]
    # Bonferroni: the level is at most alpha (and, with weakly dependent entries, close to it)
    k = int(np.sum(rejected))
    assert st.binomtest(k, 4000, 0.05, alternative="greater").pvalue > 1e-4
    assert k > 0.6 * 0.05 * 4000


def test_entrywise_test_is_more_powerful_against_one_variance():
    """The point of the entrywise test: at U = 6, n = 7000 reaches power 0.9 against one variance
    10 % off; the likelihood-ratio test needs about twice as many samples."""
    cov = np.eye(6)
    lr = stats.power_covariance(cov, 7000, correlation_error=None).min
    entries = stats.power_covariance_entries(cov, 7000, correlation_error=None).min
    assert entries >= 0.9 > lr


def test_power_dispatches_on_the_test_and_grows_with_n():
    rng = np.random.default_rng(37)
    x = rng.standard_normal((3000, U)) @ np.linalg.cholesky(COV).T
    small = stats.power(stats.test_covariance(x[:1000], COV))
    large = stats.power(stats.test_covariance(x, COV))
    assert [r.alternative for r in small] == ["one variance 10 % off", "one correlation off by 0.1"]
    assert all(a.power < b.power for a, b in zip(small, large))
    assert stats.power(stats.test_mean(x, np.zeros(U), COV)).min == pytest.approx(
        stats.power_mean(COV, 3000).power)
    with pytest.raises(InvalidValueError):
        stats.power("not a result")


def test_detectable_error_is_the_power_threshold():
    rng = np.random.default_rng(38)
    x = rng.standard_normal((2000, U)) @ np.linalg.cholesky(COV).T
    res = stats.test_covariance(x, COV)
    e = stats.detectable_error(res, "variance_error")
    at = stats.power(res, variance_error=e, correlation_error=None).min
    below = stats.power(res, variance_error=e / 1.03, correlation_error=None).min
    assert at >= 0.9 > below
    b = stats.detectable_error(stats.test_mean(x, np.zeros(U), COV), "bias")
    assert stats.power_mean(COV, 2000, bias=b).power >= 0.9
    assert stats.power_mean(COV, 2000, bias=b / 1.03).power < 0.9


def test_power_of_ks_test_matches_its_rejection_rate():
    dist = st.chi2(5)
    r = stats.power(stats.test_distribution(dist.rvs(size=800, random_state=1), dist.cdf))
    f = float(r.results[0].worst.split()[-1])
    rng = np.random.default_rng(39)
    x = f * rng.chisquare(5, size=(800, 800))
    rejected = [not stats.test_distribution(xi, dist.cdf).accepted for xi in x]
    assert _compatible(r.min, rejected), (r, np.mean(rejected))


def test_power_skips_variance_changes_that_leave_no_covariance():
    """With correlation 0.97 the lowered variance 1 - 10 % makes the matrix indefinite; that
    member is left out (it is not a distribution), the raised one and the other variable remain."""
    cov = np.array([[1.0, 0.97], [0.97, 1.0]])
    assert np.linalg.eigvalsh(cov - 0.1 * np.diag([1.0, 0.0])).min() < 0
    r = stats.power_covariance(cov, 3000, correlation_error=None)
    assert 0 < r.min <= 1 and "+" in r.results[0].worst
    assert np.isfinite(r.min)
