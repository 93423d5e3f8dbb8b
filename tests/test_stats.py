"""Tests of pcvnotes.stats, including the level and power of each test checked by simulation.

Level checks: a test at level alpha applied to many independent samples that satisfy its
hypothesis must reject in a fraction compatible with alpha (binomial test at 1e-4, so the check
itself fails by chance about once in 10^4 seeds; the seeds are fixed, so it does not flake).
Power checks: a covariance 10 % too large in one standard deviation is rejected.
"""

import numpy as np
import pytest
from scipy import stats as st

from pcvnotes import CovarianceError, InsufficientDataError, ShapeError, stats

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
    with pytest.raises(ShapeError):
        stats.test_mean(np.full((10, 3), np.nan), np.zeros(3), np.eye(3))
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
