"""Tests of pcvnotes.means (Förstner notes 3 and 4)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sst

from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    SingularMatrixError,
)
from pcvnotes import means as m
from pcvnotes import stats as pst

floats = st.floats(0.1, 5.0)
corr = st.floats(-0.95, 0.95)


def _spd(rng, n, cond=1.0):
    A = rng.standard_normal((n, n + 3))
    return A @ A.T / (n + 3) + cond * np.eye(n)


# ---------------------------------------------------------------- bias / equicorrelation

@given(n=st.integers(1, 12), sd=floats, sb=st.floats(0.0, 5.0))
@settings(max_examples=60, deadline=None)
def test_bias_weight_is_inverse(n, sd, sb):
    S = m.bias_covariance(n, sd, sb)
    W = m.bias_weight(n, sd, sb)
    np.testing.assert_allclose(S @ W, np.eye(n), atol=1e-10)


@given(n=st.integers(1, 12), sd=floats, sb=st.floats(0.0, 5.0))
@settings(max_examples=60, deadline=None)
def test_bias_mean_is_arithmetic_and_variance(n, sd, sb):
    S = m.bias_covariance(n, sd, sb)
    c, var = m.mean_weights(S)
    np.testing.assert_allclose(c, np.full(n, 1 / n), atol=1e-12)
    np.testing.assert_allclose(var, m.bias_mean_variance(n, sd, sb), rtol=1e-10)


def test_bias_batched():
    sd = np.array([1.0, 2.0, 0.5])
    sb = np.array([[0.0], [1.0]])
    S = m.bias_covariance(4, sd, sb)
    assert S.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(S[1, 2], 0.25 * np.eye(4) + np.ones((4, 4)))
    W = m.bias_weight(4, sd, sb)
    np.testing.assert_allclose(S @ W, np.broadcast_to(np.eye(4), S.shape), atol=1e-12)
    assert m.bias_mean_variance(4, sd, sb).shape == (2, 3)


def test_bias_bad_input():
    with pytest.raises(InvalidValueError):
        m.bias_covariance(3, 0.0, 1.0)
    with pytest.raises(InvalidValueError):
        m.bias_covariance(3, 1.0, -1.0)
    with pytest.raises(InsufficientDataError):
        m.bias_covariance(0, 1.0, 1.0)
    with pytest.raises(ArgumentTypeError):
        m.bias_covariance(2.5, 1.0, 1.0)
    with pytest.raises(NonFiniteError):
        m.bias_covariance(3, np.nan, 1.0)


@given(n=st.integers(2, 15), rho=st.floats(0.001, 1.0))
@settings(max_examples=60, deadline=None)
def test_equicorrelation_eigen_and_inverse(n, rho):
    lo = m.equicorrelation_bound(n)
    r = lo + (0.999 - lo) * rho  # strictly inside
    S = m.equicorrelation_covariance(n, 1.7, r)
    ev = np.linalg.eigvalsh(S)
    np.testing.assert_allclose(ev[0], 1.7**2 * min(1 - r, 1 + (n - 1) * r), rtol=1e-8, atol=1e-12)
    W = m.equicorrelation_weight(n, 1.7, r)
    np.testing.assert_allclose(S @ W, np.eye(n), atol=1e-7)


def test_equicorrelation_bound():
    assert m.equicorrelation_bound(2) == -1.0
    assert m.equicorrelation_bound(3) == -0.5
    S = m.equicorrelation_covariance(5, 1.0, -0.25)  # on the bound: singular but admissible
    assert abs(np.linalg.eigvalsh(S)[0]) < 1e-12
    np.testing.assert_allclose(np.ones(5) @ S @ np.ones(5), 0.0, atol=1e-12)
    with pytest.raises(SingularMatrixError):
        m.equicorrelation_weight(5, 1.0, -0.25)
    with pytest.raises(CovarianceError):
        m.equicorrelation_covariance(5, 1.0, -0.26)
    with pytest.raises(CovarianceError):
        m.equicorrelation_covariance(5, 1.0, 1.01)


# ---------------------------------------------------------------- AR(1)

@given(n=st.integers(1, 25), a=st.floats(-0.95, 0.95), se=floats)
@settings(max_examples=60, deadline=None)
def test_ar1_weight_is_tridiagonal_inverse(n, a, se):
    S = m.ar1_covariance(n, a, se)
    W = m.ar1_weight(n, a, se)
    np.testing.assert_allclose(S @ W, np.eye(n), atol=1e-8)
    assert np.all(np.triu(W, 2) == 0)


@given(n=st.integers(1, 25), a=st.floats(-0.95, 0.95), se=floats)
@settings(max_examples=60, deadline=None)
def test_ar1_gls_closed_forms(n, a, se):
    S = m.ar1_covariance(n, a, se)
    c, var = m.mean_weights(S)
    np.testing.assert_allclose(c, m.ar1_gls_coefficients(n, a), atol=1e-9)
    np.testing.assert_allclose(var, m.ar1_gls_variance(n, a, se), rtol=1e-8)
    one = np.ones(n) / n
    np.testing.assert_allclose(m.ar1_mean_variance(n, a, se), one @ S @ one, rtol=1e-10)
    # Gauss-Markov: the best mean is never worse than the arithmetic mean
    assert var <= m.ar1_mean_variance(n, a, se) * (1 + 1e-12)


def test_ar1_printed_summary_formula_is_wrong():
    # (3.7) as printed: (1 + a) / (1 + (1 - 2/N) a) * sigma_e^2 / N
    n, a, se = 2, 0.5, 1.0
    printed = (1 + a) / (1 + (1 - 2 / n) * a) * se**2 / n
    assert abs(printed - m.ar1_gls_variance(n, a, se)) > 0.2
    sy2 = se**2 / (1 - a**2)
    corrected = (1 + a) / (1 - (1 - 2 / n) * a) * sy2 / n
    np.testing.assert_allclose(corrected, m.ar1_gls_variance(n, a, se))


def test_ar1_batched_and_bad_input():
    a = np.array([0.0, 0.5, -0.3])
    assert m.ar1_covariance(4, a, 1.0).shape == (3, 4, 4)
    assert m.ar1_weight(4, a, 2.0).shape == (3, 4, 4)
    assert m.ar1_gls_coefficients(4, a).shape == (3, 4)
    np.testing.assert_allclose(m.ar1_gls_coefficients(4, a).sum(-1), 1.0)
    assert m.ar1_gls_variance(4, a, 1.0).shape == (3,)
    assert m.ar1_mean_variance(4, a, 1.0).shape == (3,)
    for bad in (1.0, -1.0, 1.5):
        with pytest.raises(CovarianceError):
            m.ar1_covariance(4, bad, 1.0)
    with pytest.raises(InvalidValueError):
        m.ar1_gls_variance(4, 0.2, 0.0)


def test_ar1_simulate_distribution():
    rng = np.random.default_rng(3)
    n, a, se = 6, 0.7, 0.8
    b = m.ar1_simulate(rng, 40000, n, a, se)
    assert b.shape == (40000, n)
    S = m.ar1_covariance(n, a, se)
    assert pst.test_mean(b, np.zeros(n), S, alpha=0.001).accepted
    assert pst.test_covariance(b, S, mean=np.zeros(n), alpha=0.001).accepted
    # power: a 10 % larger innovation std is detected
    assert not pst.test_covariance(b, m.ar1_covariance(n, a, 1.1 * se), mean=np.zeros(n)).accepted


# ---------------------------------------------------------------- gls mean

def test_gls_mean_batched_and_unbiased():
    rng = np.random.default_rng(5)
    S = _spd(rng, 5)
    y = rng.multivariate_normal(np.full(5, 3.0), S, size=50000)
    mu, var = m.gls_mean(y, S)
    assert mu.shape == (50000,) and np.ndim(var) == 0
    z = (mu.mean() - 3.0) / np.sqrt(var / mu.size)
    assert abs(z) < sst.norm.ppf(1 - 0.0005)
    stat = (mu.size - 1) * mu.var(ddof=1) / var
    assert sst.chi2.ppf(0.0005, mu.size - 1) < stat < sst.chi2.ppf(0.9995, mu.size - 1)


def test_gls_mean_errors():
    with pytest.raises(CovarianceError):
        m.gls_mean(np.ones(3), -np.eye(3))
    with pytest.raises(ShapeError):
        m.gls_mean(np.ones(4), np.eye(3))


# ---------------------------------------------------------------- general case (3.51)-(3.60)

@given(seed=st.integers(0, 10_000), n=st.integers(3, 8), u=st.integers(1, 3))
@settings(max_examples=40, deadline=None)
def test_bias_parameter_covariance_three_ways(seed, n, u):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, u))
    Syy = _spd(rng, n)
    Sbb = _spd(rng, u, 0.2)
    Smm = m.bias_parameter_covariance(X, Syy, Sbb)
    Ninv = np.linalg.inv(m.bias_normal_matrix(X, Syy, Sbb))
    np.testing.assert_allclose(Ninv[:u, :u], Smm, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(m.optimal_covariance(X, Syy + X @ Sbb @ X.T), Smm,
                               rtol=1e-7, atol=1e-9)


def test_negative_prior_condition():
    X = np.ones((4, 1))
    Syy = np.eye(4)
    np.testing.assert_allclose(m.bias_parameter_covariance(X, Syy, [[-0.2]]), [[0.05]])
    with pytest.raises(CovarianceError):
        m.bias_parameter_covariance(X, Syy, [[-0.3]])
    with pytest.raises(ShapeError):
        m.bias_parameter_covariance(X, Syy, [[0.0, 1.0]])
    X2 = np.column_stack([np.ones(4), np.arange(4.0)])
    with pytest.raises(CovarianceError):
        m.bias_parameter_covariance(X2, Syy, [[0.0, 1.0], [0.0, 0.0]])


# ---------------------------------------------------------------- note 4

@given(seed=st.integers(0, 10_000), n=st.integers(2, 9), u=st.integers(1, 3))
@settings(max_examples=60, deadline=None)
def test_wrong_covariance_factor_at_least_one(seed, n, u):
    if u > n:
        u = n
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, u))
    S, T = _spd(rng, n, 0.1), _spd(rng, n, 0.1)
    lam = m.wrong_covariance_factor(X, S, T)
    assert lam.shape == (u,)
    assert np.all(lam >= 1 - 1e-9)
    # direct eigenvalues of (4.7)
    direct = np.linalg.eigvals(m.sandwich_covariance(X, S, T)
                               @ np.linalg.inv(m.optimal_covariance(X, T)))
    np.testing.assert_allclose(np.sort(direct.real), lam, rtol=1e-6, atol=1e-9)
    # scale invariance and the right covariance gives exactly 1
    np.testing.assert_allclose(m.wrong_covariance_factor(X, 7.0 * S, T), lam, rtol=1e-7)
    np.testing.assert_allclose(m.wrong_covariance_factor(X, T, T), np.ones(u), atol=1e-9)


def test_rao_structure_loses_nothing():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((6, 2))
    G = _spd(rng, 2)
    T = 2.0 * np.eye(6) + X @ G @ X.T
    np.testing.assert_allclose(m.wrong_covariance_factor(X, np.eye(6), T), 1.0, atol=1e-9)


def test_hat_matrix_form():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((7, 2))
    T = _spd(rng, 7, 0.1)
    H = m.hat_matrix(X)
    np.testing.assert_allclose(H @ H, H, atol=1e-12)
    ev = np.sort(np.linalg.eigvals(H @ T @ H @ np.linalg.inv(T)).real)
    np.testing.assert_allclose(ev[:5], 0.0, atol=1e-9)
    np.testing.assert_allclose(ev[5:], m.wrong_covariance_factor(X, np.eye(7), T), rtol=1e-8)


@given(v=st.lists(st.floats(0.01, 100.0), min_size=1, max_size=30))
@settings(max_examples=80, deadline=None)
def test_equal_weight_factor(v):
    v = np.array(v)
    lam = m.equal_weight_factor(v)
    assert lam >= 1 - 1e-12
    one = np.ones((v.size, 1))
    np.testing.assert_allclose(m.wrong_covariance_factor(one, np.eye(v.size), np.diag(v))[0],
                               lam, rtol=1e-9)


def test_equal_weight_factor_errors_and_axis():
    assert m.equal_weight_factor(np.ones((3, 4))).shape == (3,)
    np.testing.assert_allclose(m.equal_weight_factor([1.0, 4.0]), 2.5 * 0.625)
    with pytest.raises(InvalidValueError):
        m.equal_weight_factor([1.0, 0.0])


def test_gamma_parameters_and_factor():
    alpha, beta = m.gamma_weight_parameters(2.0, 0.5)
    g = sst.gamma(alpha, scale=1 / beta)
    np.testing.assert_allclose([g.mean(), g.std()], [2.0, 0.5])
    ig = sst.invgamma(alpha, scale=beta)
    np.testing.assert_allclose(ig.mean(), beta / (alpha - 1))
    np.testing.assert_allclose(g.mean() * ig.mean(), m.gamma_weight_factor(0.25))
    np.testing.assert_allclose(m.gamma_weight_factor([0.0, 0.5]), [1.0, 4 / 3])
    assert np.all(np.isinf(m.gamma_weight_factor([1.0, 2.0])))
    np.testing.assert_allclose(m.gamma_weight_factor_expected(0.5, 4), 0.25 + 0.75 * 4 / 3)
    np.testing.assert_allclose(m.gamma_weight_factor_expected(0.5, 1), 1.0)


def test_inverse_gamma_moments():
    alpha = np.array([0.8, 1.0, 1.5, 2.0, 2.5, 4.0, 9.0])
    mean, var = m.inverse_gamma_moments(alpha, 1.3)
    ig = sst.invgamma(alpha, scale=1.3)
    np.testing.assert_allclose(mean[2:], ig.mean()[2:], rtol=1e-12)
    np.testing.assert_allclose(var[4:], ig.var()[4:], rtol=1e-12)
    np.testing.assert_allclose([mean[5], var[5]], [1.3 / 3, 1.3**2 / 18], rtol=1e-12)
    assert np.all(np.isinf(mean[:2])) and np.all(np.isinf(var[:4]))     # alpha <= 1, <= 2
    # the variance range: printed (4.25) is negative for 1 < alpha < 2, the true one infinite
    assert 1.3**2 / ((1.5 - 1) ** 2 * (1.5 - 2)) < 0 and np.isinf(var[2])


def test_gamma_factor_expected_by_simulation():
    rng = np.random.default_rng(11)
    c, n, K = 0.4, 5, 200_000
    alpha, beta = m.gamma_weight_parameters(1.0, c)
    w = rng.gamma(alpha, 1 / beta, size=(K, n))
    lam = m.equal_weight_factor(1 / w)
    z = (lam.mean() - m.gamma_weight_factor_expected(c, n)) / (lam.std(ddof=1) / np.sqrt(K))
    assert abs(z) < sst.norm.ppf(1 - 0.0005)


def test_centroids():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((3, 2))
    C = np.stack([_spd(rng, 2, 0.05) for _ in range(3)])
    xa, Ca = m.arithmetic_centroid(x, C)
    xw, Cw = m.weighted_centroid(x, C)
    X = np.tile(np.eye(2), (3, 1))
    T = np.zeros((6, 6))
    for k in range(3):
        T[2 * k:2 * k + 2, 2 * k:2 * k + 2] = C[k]
    np.testing.assert_allclose(Ca, m.sandwich_covariance(X, np.eye(6), T), atol=1e-12)
    np.testing.assert_allclose(Cw, m.optimal_covariance(X, T), atol=1e-12)
    mu, _ = np.linalg.lstsq(np.linalg.cholesky(np.linalg.inv(T)).T @ X,
                            np.linalg.cholesky(np.linalg.inv(T)).T @ x.ravel(), rcond=None)[:2]
    np.testing.assert_allclose(xw, mu, atol=1e-10)
    np.testing.assert_allclose(xa, x.mean(0))
    assert m.weighted_centroid(np.stack([x, x]), np.stack([C, C]))[0].shape == (2, 2)
    with pytest.raises(ShapeError):
        m.weighted_centroid(x, C[:2])


@pytest.mark.benchmark
def test_benchmark_gls_mean(benchmark):
    rng = np.random.default_rng(0)
    S = m.ar1_covariance(50, 0.6, 1.0)
    y = rng.standard_normal((10000, 50))
    benchmark(m.gls_mean, y, S)


@pytest.mark.benchmark
def test_benchmark_wrong_covariance_factor_batched(benchmark):
    rng = np.random.default_rng(0)
    X = rng.standard_normal((2000, 6, 2))
    S = np.broadcast_to(np.eye(6), (2000, 6, 6))
    T = _spd(rng, 6)
    benchmark(m.wrong_covariance_factor, X, S, T)


@given(seed=st.integers(0, 10_000), n=st.integers(1, 8), shift=st.floats(-100, 100),
       scale=st.floats(0.01, 100))
@settings(max_examples=50, deadline=None)
def test_gls_mean_equivariance(seed, n, shift, scale):
    rng = np.random.default_rng(seed)
    S = _spd(rng, n)
    y = rng.standard_normal((3, n))
    mu, var = m.gls_mean(y, S)
    mu2, var2 = m.gls_mean(y + shift, scale * S)      # shift moves the mean, scale only the var
    np.testing.assert_allclose(mu2, mu + shift, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(var2, scale * var, rtol=1e-9)
    c, _ = m.mean_weights(S)
    np.testing.assert_allclose(c.sum(), 1.0, rtol=1e-12)


def test_ar1_simulate_needs_generator():
    with pytest.raises(TypeError):
        m.ar1_simulate(np.random.RandomState(0), 10, 3, 0.5, 1.0)


def test_mean_weights_negative_weight():
    # sigma = (1, 2), rho = 0.9: the second observation gets a negative weight (3.19) with X = 1
    S = np.array([[1.0, 1.8], [1.8, 4.0]])
    c, var = m.mean_weights(S)
    np.testing.assert_allclose(c, np.array([2.2, -0.8]) / 1.4, rtol=1e-12)
    np.testing.assert_allclose(var, (4.0 - 1.8**2) / 1.4, rtol=1e-12)
    np.testing.assert_allclose(var, c @ S @ c, rtol=1e-12)
