"""Tests of pcvnotes.ghm: linear closed forms and the nonlinear Gauss-Helmert estimator."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes.errors import (
    CovarianceError,
    InsufficientDataError,
    ShapeError,
    SingularMatrixError,
)
from pcvnotes.ghm import (
    constraints_only,
    gauss_markov,
    linear_gauss_helmert,
    quasi_gauss_markov,
    solve_spd,
    weighted_pinv,
)


def random_spd(rng, n, cond=10.0):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    ev = np.exp(rng.uniform(0, np.log(cond), n))
    return (Q * ev) @ Q.T


def random_linear_ghm(rng, N=7, G=5, U=2):
    X = rng.standard_normal((G, U))
    Y = rng.standard_normal((N, G))
    b = rng.standard_normal(G)
    l = rng.standard_normal(N)
    cov = random_spd(rng, N)
    return X, Y, b, l, cov


def kkt_solution(X, Y, b, l, cov):
    """Solve the Lagrangian system of (1.30) directly: unknowns (x, y, lambda)."""
    G, U = X.shape
    N = Y.shape[0]
    W = np.linalg.inv(cov)
    K = np.zeros((U + N + G, U + N + G))
    K[:U, U + N:] = X.T
    K[U:U + N, U:U + N] = W
    K[U:U + N, U + N:] = Y
    K[U + N:, :U] = X
    K[U + N:, U:U + N] = Y.T
    rhs = np.concatenate([np.zeros(U), W @ l, -b])
    sol = np.linalg.solve(K, rhs)
    return sol[:U], sol[U:U + N]


# ---------------------------------------------------------------- Gauss-Markov


def test_gauss_markov_matches_lstsq():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((10, 3))
    l = rng.standard_normal(10)
    b = rng.standard_normal(10)
    res = gauss_markov(A, l, np.eye(10), b)
    x_ref = np.linalg.lstsq(A, l - b, rcond=None)[0]
    np.testing.assert_allclose(res.x, x_ref, atol=1e-12)
    np.testing.assert_allclose(res.cov_x, np.linalg.inv(A.T @ A), atol=1e-12)
    np.testing.assert_allclose(res.y, A @ res.x + b, atol=1e-12)
    np.testing.assert_allclose(res.v, res.y - l, atol=1e-12)
    assert res.redundancy == 7
    np.testing.assert_allclose(res.sigma0_sq, res.v @ res.v / 7, rtol=1e-12)
    np.testing.assert_allclose(A.T @ res.v, 0, atol=1e-12)   # residuals orthogonal to range(A)


def test_gauss_markov_weighted_and_batched():
    rng = np.random.default_rng(2)
    A = rng.standard_normal((8, 2))
    cov = random_spd(rng, 8)
    L = rng.standard_normal((5, 8))
    res = gauss_markov(A, L, cov)
    assert res.x.shape == (5, 2) and res.sigma0_sq.shape == (5,)
    W = np.linalg.inv(cov)
    for k in range(5):
        xk = np.linalg.solve(A.T @ W @ A, A.T @ W @ L[k])
        np.testing.assert_allclose(res.x[k], xk, atol=1e-10)
        vk = A @ xk - L[k]
        np.testing.assert_allclose(res.sigma0_sq[k], vk @ W @ vk / 6, rtol=1e-10)


def test_gauss_markov_is_ghm_with_minus_identity():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 2))
    b = rng.standard_normal(6)
    l = rng.standard_normal(6)
    cov = random_spd(rng, 6)
    gm = gauss_markov(A, l, cov, b)
    gh = linear_gauss_helmert(A, -np.eye(6), b, l, cov)
    np.testing.assert_allclose(gm.x, gh.x, atol=1e-10)
    np.testing.assert_allclose(gm.y, gh.y, atol=1e-10)
    np.testing.assert_allclose(gm.cov_x, gh.cov_x, atol=1e-10)
    np.testing.assert_allclose(gm.cov_y, gh.cov_y, atol=1e-10)
    np.testing.assert_allclose(gm.sigma0_sq, gh.sigma0_sq, rtol=1e-10)


def test_gauss_markov_errors():
    A = np.ones((3, 2))
    with pytest.raises(SingularMatrixError):
        gauss_markov(A, np.zeros(3))
    with pytest.raises(InsufficientDataError):
        gauss_markov(np.eye(2, 3), np.zeros(2))
    with pytest.raises(ShapeError):
        gauss_markov(np.eye(3)[:, :2], np.zeros(4))
    with pytest.raises(CovarianceError):
        gauss_markov(np.eye(3)[:, :2], np.zeros(3), -np.eye(3))
    with pytest.raises(ShapeError):
        gauss_markov(np.eye(3)[:, :2], np.array([0.0, np.nan, 0.0]))


def test_gauss_markov_zero_redundancy_sigma0_one():
    res = gauss_markov(np.eye(2), np.array([1.0, 2.0]))
    assert res.redundancy == 0 and res.sigma0_sq == 1.0


def test_gauss_markov_variance_factor_distribution():
    """Monte Carlo: E(sigma0^2) = 1 and cov_x = empirical covariance (K = 20000, 5-sigma bounds)."""
    rng = np.random.default_rng(4)
    A = rng.standard_normal((9, 3))
    cov = random_spd(rng, 9)
    x_true = np.array([1.0, -2.0, 0.5])
    K = 20000
    L = A @ x_true + rng.multivariate_normal(np.zeros(9), cov, size=K)
    res = gauss_markov(A, L, cov)
    R = res.redundancy
    # mean of K values of chi2_R / R: std sqrt(2 / R / K)
    assert abs(res.sigma0_sq.mean() - 1) < 5 * np.sqrt(2 / R / K)
    err = res.x - x_true
    assert np.all(np.abs(err.mean(0)) < 5 * np.sqrt(np.diag(res.cov_x[0] if res.cov_x.ndim == 3
                                                            else res.cov_x) / K))
    emp = np.cov(err.T)
    np.testing.assert_allclose(emp, res.cov_x, atol=0.05 * np.max(np.abs(res.cov_x)))


# ---------------------------------------------------------------- linear GHM


def test_linear_ghm_matches_kkt():
    rng = np.random.default_rng(5)
    X, Y, b, l, cov = random_linear_ghm(rng)
    res = linear_gauss_helmert(X, Y, b, l, cov)
    x_ref, y_ref = kkt_solution(X, Y, b, l, cov)
    np.testing.assert_allclose(res.x, x_ref, atol=1e-10)
    np.testing.assert_allclose(res.y, y_ref, atol=1e-10)
    np.testing.assert_allclose(X @ res.x + Y.T @ res.y + b, 0, atol=1e-10)
    assert res.redundancy == 3
    np.testing.assert_allclose(res.omega, res.v @ np.linalg.solve(cov, res.v), rtol=1e-10)


def test_linear_ghm_unit_covariance_default():
    rng = np.random.default_rng(6)
    X, Y, b, l, _ = random_linear_ghm(rng)
    r1 = linear_gauss_helmert(X, Y, b, l)
    r2 = linear_gauss_helmert(X, Y, b, l, np.eye(len(l)))
    np.testing.assert_allclose(r1.x, r2.x)
    # (1.28)/(1.29)
    Wn = np.linalg.inv(Y.T @ Y)
    x = -np.linalg.solve(X.T @ Wn @ X, X.T @ Wn @ (Y.T @ l + b))
    np.testing.assert_allclose(r1.x, x, atol=1e-10)
    np.testing.assert_allclose(r1.y, l - Y @ Wn @ (X @ x + Y.T @ l + b), atol=1e-10)


def test_quasi_gauss_markov_equals_joint():
    rng = np.random.default_rng(7)
    X, Y, b, l, cov = random_linear_ghm(rng)
    r1 = linear_gauss_helmert(X, Y, b, l, cov)
    r2 = quasi_gauss_markov(X, Y, b, l, cov)
    for a in ("x", "y", "v", "cov_x", "cov_y", "sigma0_sq"):
        np.testing.assert_allclose(getattr(r1, a), getattr(r2, a), atol=1e-10, err_msg=a)


def test_constraints_only():
    rng = np.random.default_rng(8)
    Y = rng.standard_normal((6, 2))
    b = rng.standard_normal(2)
    l = rng.standard_normal(6)
    cov = random_spd(rng, 6)
    res = constraints_only(Y, b, l, cov)
    assert res.x.shape == (0,) and res.redundancy == 2
    np.testing.assert_allclose(Y.T @ res.y + b, 0, atol=1e-10)
    y = l - cov @ Y @ np.linalg.solve(Y.T @ cov @ Y, Y.T @ l + b)
    np.testing.assert_allclose(res.y, y, atol=1e-10)


def test_linear_ghm_cov_y_monte_carlo():
    """cov_y of the fitted observations and cov_x against a simulation (K = 20000)."""
    rng = np.random.default_rng(9)
    X, Y, b, _, cov = random_linear_ghm(rng)
    x_true = rng.standard_normal(2)
    # a point y_true on the constraint manifold: minimal-norm solution of Y^T y = -b - X x
    y_true = np.linalg.lstsq(Y.T, -b - X @ x_true, rcond=None)[0]
    K = 20000
    L = y_true + rng.multivariate_normal(np.zeros(7), cov, size=K)
    res = linear_gauss_helmert(X, Y, b, L, cov)
    scale = np.max(np.abs(res.cov_y))
    np.testing.assert_allclose(np.cov(res.y.T), res.cov_y, atol=0.05 * scale)
    np.testing.assert_allclose(np.cov(res.x.T), res.cov_x, atol=0.05 * np.max(res.cov_x))
    assert abs(res.sigma0_sq.mean() - 1) < 5 * np.sqrt(2 / 3 / K)


def test_linear_ghm_errors():
    rng = np.random.default_rng(10)
    X, Y, b, l, cov = random_linear_ghm(rng, N=4, G=2, U=3)
    with pytest.raises(InsufficientDataError):
        linear_gauss_helmert(X, Y, b, l, cov)
    X, Y, b, l, cov = random_linear_ghm(rng)
    with pytest.raises(ShapeError):
        linear_gauss_helmert(X, Y[:, :3], b, l, cov)
    X2 = np.column_stack([X[:, 0], X[:, 0]])
    with pytest.raises(SingularMatrixError):
        linear_gauss_helmert(X2, Y, b, l, cov)


# ---------------------------------------------------------------- pseudo inverse


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(2, 7), n=st.integers(1, 2))
def test_weighted_pinv_relations(seed, m, n):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, n))
    W = random_spd(rng, m)
    P = weighted_pinv(A, W)
    np.testing.assert_allclose(A @ P @ A, A, atol=1e-8)
    np.testing.assert_allclose(P @ A @ P, P, atol=1e-8)
    np.testing.assert_allclose((W @ A @ P).T, W @ A @ P, atol=1e-8)
    np.testing.assert_allclose(P @ A, np.eye(n), atol=1e-8)
    np.testing.assert_allclose(weighted_pinv(A), np.linalg.pinv(A), atol=1e-8)


def test_solve_spd():
    rng = np.random.default_rng(11)
    M = random_spd(rng, 4)
    r = rng.standard_normal(4)
    np.testing.assert_allclose(solve_spd(M, r), np.linalg.solve(M, r), atol=1e-12)
    np.testing.assert_allclose(solve_spd(M), np.linalg.inv(M), atol=1e-10)
    with pytest.raises(SingularMatrixError):
        solve_spd(np.ones((3, 3)))
