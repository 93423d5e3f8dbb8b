"""Tests of pcvnotes.ghm: linear closed forms and the nonlinear Gauss-Helmert estimator."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import stats
from pcvnotes.errors import (
    ConvergenceError,
    CovarianceError,
    InsufficientDataError,
    NonFiniteError,
    ShapeError,
    SingularMatrixError,
)
from pcvnotes.ghm import (
    constraints_only,
    gauss_helmert,
    gauss_markov,
    linear_gauss_helmert,
    pinv_gauss_helmert,
    quasi_gauss_markov,
    solve_spd,
    weighted_pinv,
)
from pcvnotes.lie import so3_exp, so3_left_jacobian_inv, so3_log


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
    with pytest.raises(NonFiniteError):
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
    # the same claim as a test at alpha = 0.001, with power against 10 % too large stds
    cov_x = res.cov_x[0] if res.cov_x.ndim == 3 else res.cov_x
    assert stats.test_covariance(err, cov_x, mean=np.zeros(3), alpha=0.001).accepted
    assert not stats.test_covariance(err, 1.21 * cov_x, mean=np.zeros(3), alpha=0.001).accepted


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


def test_pinv_forms_equal_closed_form():
    """Table 1.1: the pseudo-inverse solutions equal the closed form, for all six rows."""
    rng = np.random.default_rng(12)
    X, Y, b, l, cov = random_linear_ghm(rng)
    A = rng.standard_normal((7, 2))
    for Xk, Yk, bk in ((X, Y, b), (A, -np.eye(7), rng.standard_normal(7)),
                       (np.zeros((5, 0)), Y, b)):
        for S in (cov, np.eye(7)):
            r1 = linear_gauss_helmert(Xk, Yk, bk, l, S)
            r2 = pinv_gauss_helmert(Xk, Yk, bk, l, S)
            for a in ("x", "y", "v", "cov_x", "sigma0_sq"):
                np.testing.assert_allclose(getattr(r2, a), getattr(r1, a), atol=1e-10)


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
    cov_x = res.cov_x[0] if res.cov_x.ndim == 3 else res.cov_x
    assert stats.test_covariance(res.x, cov_x, mean=x_true, alpha=0.001).accepted
    assert not stats.test_covariance(res.x, 1.21 * cov_x, mean=x_true, alpha=0.001).accepted
    assert abs(res.sigma0_sq.mean() - 1) < 5 * np.sqrt(2 / 3 / K)
    # cov_y is singular (the fitted observations satisfy the constraints): test it on its range
    cov_y = res.cov_y[0] if res.cov_y.ndim == 3 else res.cov_y
    w, V = np.linalg.eigh(cov_y)
    rank = int(np.sum(w > 1e-10 * w[-1]))
    assert rank == 7 - res.redundancy  # N - R: y has the freedom of the U parameters too
    Q = V[:, -rank:]
    z = (res.y - y_true) @ Q
    assert stats.test_covariance(z, Q.T @ cov_y @ Q, mean=np.zeros(rank), alpha=0.001).accepted
    assert not stats.test_covariance(z, 1.21 * Q.T @ cov_y @ Q, mean=np.zeros(rank),
                                     alpha=0.001).accepted
    assert np.allclose((res.y - y_true) @ V[:, :-rank], 0, atol=1e-8)  # nothing off the range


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


# ---------------------------------------------------------------- nonlinear Gauss-Helmert



def circle_g(x, y):
    return (np.sum((y - x[..., None, :2]) ** 2, -1) - x[..., None, 2] ** 2)[..., None]


def circle_jx(x, y):
    d = y - x[..., None, :2]
    r = np.broadcast_to(-2 * x[..., None, 2:3], d.shape[:-1] + (1,))
    return np.concatenate([-2 * d, r], -1)[..., None, :]


def circle_jy(x, y):
    return (2 * (y - x[..., None, :2]))[..., None, :]


def circle_data(rng, I=20, s=0.05, K=None):
    th = rng.uniform(0, 2 * np.pi, I)
    P = np.array([1.0, 2.0]) + 3.0 * np.column_stack([np.cos(th), np.sin(th)])
    shape = (I, 2) if K is None else (K, I, 2)
    return P, P + s * rng.standard_normal(shape), s**2 * np.eye(2)


@pytest.mark.parametrize("s", [1e-6, 1e-8, 1e-11])
def test_ghm_numeric_jacobians_converge_at_small_noise(s):
    """Far below |y|, a step of a fraction of sigma drowns the differences in rounding and the
    corrections cannot fall below the rounding of the data: numeric Jacobians must converge like
    analytic ones, and both stop at the rounding floor (issue: no convergence for s <= 1e-5)."""
    rng = np.random.default_rng(31)
    _, l, cov = circle_data(rng, I=40, s=s)
    x0 = np.array([1.02, 1.97, 3.03])
    num = gauss_helmert(circle_g, l, cov, x0)
    ana = gauss_helmert(circle_g, l, cov, x0, jac_x=circle_jx, jac_y=circle_jy)
    assert num.converged and ana.converged and num.iterations <= ana.iterations + 1
    sx = np.sqrt(np.diag(ana.cov_x))
    # both agree to the rounding floor 64 eps |l| / sigma (in units of sigma)
    floor = 64 * np.finfo(float).eps * np.abs(l).max() / s
    assert np.max(np.abs(num.x - ana.x) / sx) < max(1e-6, floor)


def test_ghm_nan_during_iteration_keeps_the_last_finite_iterate():
    rng = np.random.default_rng(32)
    _, l, cov = circle_data(rng, I=30, s=0.01)

    def g(x, y):     # undefined once the radius estimate falls below 3.02
        return np.where(x[..., None, None, 2] < 3.02, np.nan, circle_g(x, y))

    with pytest.raises(ConvergenceError) as info:
        gauss_helmert(g, l, cov, np.array([1.0, 2.0, 3.5]))
    last = info.value.result
    assert last is not None and not last.converged and last.x[2] >= 3.02
    assert np.all(np.isfinite(last.x)) and np.all(np.isfinite(last.cov_x))
    assert np.isclose(last.constraint_residual, np.abs(circle_g(last.x, last.y)).max())


def test_ghm_linear_model_one_step():
    rng = np.random.default_rng(20)
    X, Y, b, l, cov = random_linear_ghm(rng)
    ref = linear_gauss_helmert(X, Y, b, l, cov)
    res = gauss_helmert(lambda x, y: X @ x + Y.T @ y + b, l, cov, np.zeros(2),
                        jac_x=lambda x, y: X, jac_y=lambda x, y: Y.T)
    assert res.converged and res.iterations <= 2
    np.testing.assert_allclose(res.x, ref.x, atol=1e-10)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-10)
    np.testing.assert_allclose(res.cov_x, ref.cov_x, atol=1e-10)
    np.testing.assert_allclose(res.sigma0_sq, ref.sigma0_sq, rtol=1e-10)
    # numeric Jacobians
    res2 = gauss_helmert(lambda x, y: X @ x + Y.T @ y + b, l, cov, np.zeros(2))
    np.testing.assert_allclose(res2.x, ref.x, atol=1e-8)


def test_ghm_grouped_linear_model_first_step_is_the_solution():
    """One linear constraint per group (the fast path): the first step solves the linear model."""
    rng = np.random.default_rng(23)
    I, U = 9, 2
    Xg = rng.standard_normal((I, U))                  # X_i, one row per group
    Bg = rng.standard_normal((I, 2))                  # Y_i^T, one row per group
    bg = rng.standard_normal(I)
    cov = random_spd(rng, 2)
    L = rng.standard_normal((I, 2))

    def g(x, y):
        return ((Xg @ x[..., None])[..., 0] + np.sum(Bg * y, -1) + bg)[..., None]

    res = gauss_helmert(g, L, cov, np.zeros(U), jac_x=lambda x, y: Xg[:, None, :],
                        jac_y=lambda x, y: Bg[:, None, :], keep_history=True)
    Y = np.zeros((2 * I, I))
    for i in range(I):
        Y[2 * i:2 * i + 2, i] = Bg[i]
    ref = linear_gauss_helmert(Xg, Y, bg, L.ravel(), np.kron(np.eye(I), cov))
    first = res.history[0]
    np.testing.assert_allclose(first["x"], ref.x, atol=1e-12)
    np.testing.assert_allclose(first["y"].ravel(), ref.y, atol=1e-12)
    assert res.iterations <= 2
    np.testing.assert_allclose(res.cov_x, ref.cov_x, rtol=1e-10)
    np.testing.assert_allclose(res.sigma0_sq, ref.sigma0_sq, rtol=1e-10)


def test_ghm_circle_variants_agree():
    rng = np.random.default_rng(21)
    _, L, cov = circle_data(rng)
    x0 = np.array([0.5, 1.5, 2.5])
    r = gauss_helmert(circle_g, L, cov, x0, jac_x=circle_jx, jac_y=circle_jy, keep_history=True)
    assert r.converged and r.redundancy == 17
    assert r.constraint_residual < 1e-10
    # the three forms of the variance factor (1.135)
    np.testing.assert_allclose(r.omega, np.sum(r.v**2) / cov[0, 0], rtol=1e-12)
    np.testing.assert_allclose(r.omega_g, r.omega, rtol=1e-8)
    # numeric Jacobians, dense covariance, tuple form
    rn = gauss_helmert(circle_g, L, cov, x0)
    np.testing.assert_allclose(rn.x, r.x, atol=1e-9)
    rd = gauss_helmert((circle_g, circle_jx, circle_jy), L, np.kron(np.eye(20), cov), x0)
    np.testing.assert_allclose(rd.x, r.x, atol=1e-12)
    np.testing.assert_allclose(rd.cov_x, r.cov_x, atol=1e-14)
    np.testing.assert_allclose(rd.y, r.y, atol=1e-12)
    # batched dense covariance with batched observations
    rdb = gauss_helmert((circle_g, circle_jx, circle_jy), np.stack([L, L]),
                        np.stack([np.kron(np.eye(20), cov)] * 2), np.stack([x0, x0]))
    np.testing.assert_allclose(rdb.x, np.stack([r.x, r.x]), atol=1e-12)
    rb = gauss_helmert(circle_g, L, np.broadcast_to(cov, (20, 2, 2)), x0, jac_x=circle_jx,
                       jac_y=circle_jy)
    np.testing.assert_allclose(rb.x, r.x, atol=1e-12)
    # corrections shrink (Figure 1.1): last correction far below the first
    assert np.abs(r.history[-1]["dx"]).max() < 1e-6 * np.abs(r.history[0]["dx"]).max()


def test_ghm_circle_batched_equals_single():
    rng = np.random.default_rng(22)
    _, L, cov = circle_data(rng, K=4)
    x0 = np.tile([0.5, 1.5, 2.5], (4, 1))
    rb = gauss_helmert(circle_g, L, cov, x0, jac_x=circle_jx, jac_y=circle_jy)
    assert rb.x.shape == (4, 3) and rb.cov_x.shape == (4, 3, 3) and rb.converged.shape == (4,)
    for k in range(4):
        rk = gauss_helmert(circle_g, L[k], cov, x0[k], jac_x=circle_jx, jac_y=circle_jy)
        np.testing.assert_allclose(rb.x[k], rk.x, atol=1e-10)
        np.testing.assert_allclose(rb.sigma0_sq[k], rk.sigma0_sq, rtol=1e-8)


def test_ghm_circle_monte_carlo():
    """No bias, cov_x = empirical covariance, sigma0^2 ~ chi2_R / R (alpha = 0.001, K = 3000).

    Small noise (0.01 for radius 3) so the O(sigma^2) bias of the nonlinear estimate is far below
    the resolution of the mean test.
    """
    rng = np.random.default_rng(23)
    K = 3000
    _, L, cov = circle_data(rng, s=0.01, K=K)
    x0 = np.tile([0.9, 2.1, 2.9], (K, 1))
    r = gauss_helmert(circle_g, L, cov, x0, jac_x=circle_jx, jac_y=circle_jy)
    cov_x = r.cov_x.mean(0)        # the points are fixed; cov_x varies only to O(sigma)
    truth = np.array([1.0, 2.0, 3.0])
    assert stats.test_mean(r.x, truth, cov_x).accepted
    assert stats.test_covariance(r.x, cov_x).accepted
    assert stats.test_variance_factor(r.sigma0_sq, r.redundancy).accepted
    # power: a covariance 20 % too large in every std is rejected
    assert not stats.test_covariance(r.x, 1.44 * cov_x).accepted


def test_ghm_observed_linearization_runs():
    rng = np.random.default_rng(24)
    _, L, cov = circle_data(rng)
    x0 = np.array([0.5, 1.5, 2.5])
    r1 = gauss_helmert(circle_g, L, cov, x0, jac_x=circle_jx, jac_y=circle_jy)
    r2 = gauss_helmert(circle_g, L, cov, x0, jac_x=circle_jx, jac_y=circle_jy,
                       linearize_at="observed")
    assert r2.converged
    # close (noise is small) but not identical
    assert 0 < np.abs(r1.x - r2.x).max() < 0.5 * r1.sigma_x.max()


def rot_avg_model():
    """Observed rotations Y_i of one unknown rotation R: g_i = vee(log(Y_i R^T)) (c = d = 3)."""

    def g(R, Y):
        return so3_log(Y.reshape(Y.shape[:-1] + (3, 3)) @ np.swapaxes(R, -1, -2)[..., None, :, :])

    def jx(R, Y):
        phi = g(R, Y)
        return -so3_left_jacobian_inv(-phi)

    def jy(R, Y):
        return so3_left_jacobian_inv(g(R, Y))

    def upd_x(R, dr):
        return so3_exp(dr) @ R

    def upd_y(Y, dy):
        M = Y.reshape(Y.shape[:-1] + (3, 3))
        return (so3_exp(dy) @ M).reshape(Y.shape)

    def resid(Y, Lr):
        A = Y.reshape(Y.shape[:-1] + (3, 3))
        B = Lr.reshape(Lr.shape[:-1] + (3, 3))
        return so3_log(A @ np.swapaxes(B, -1, -2))

    return g, jx, jy, upd_x, upd_y, resid


def test_ghm_rotation_observations_manifold():
    rng = np.random.default_rng(25)
    I = 6
    R_true = so3_exp(np.array([0.3, -0.2, 1.0]))
    covs = np.stack([np.diag(rng.uniform(0.5, 2, 3)) * 1e-4 for _ in range(I)])
    r_noise = np.einsum("ijk,ik->ij", np.linalg.cholesky(covs), rng.standard_normal((I, 3)))
    Lr = (so3_exp(r_noise) @ R_true).reshape(I, 9)
    g, jx, jy, ux, uy, resid = rot_avg_model()
    res = gauss_helmert(g, Lr, covs, np.eye(3), jac_x=jx, jac_y=jy, update_x=ux, update_y=uy,
                        residual=resid)
    assert res.converged and res.redundancy == 15
    # the estimate is a rotation
    np.testing.assert_allclose(res.x @ res.x.T, np.eye(3), atol=1e-12)
    # first order: cov_x = (sum W_i)^-1
    # at convergence y_i = R exactly, so the Jacobians are -I and I and cov_x = (sum W_i)^-1
    np.testing.assert_allclose(res.cov_x, np.linalg.inv(np.linalg.inv(covs).sum(0)),
                               atol=1e-12 * np.max(covs))
    # a numeric jac_y through the update function gives the same estimate
    res_n = gauss_helmert(g, Lr, covs, np.eye(3), update_x=ux, update_y=uy, residual=resid,
                          jac_x=jx)
    np.testing.assert_allclose(res_n.x, res.x, atol=1e-9)
    np.testing.assert_allclose(res.omega_g, res.omega, rtol=1e-6)


def test_ghm_counting_boundaries():
    """(1.6)-(1.9): G = U gives R = 0 and sigma0^2 = 1 (Algorithm 1, line 17); G > U + N is
    refused before any matrix is inverted."""
    rng = np.random.default_rng(27)
    _, L, cov = circle_data(rng, I=3)                      # G = U = 3
    r0 = gauss_helmert(circle_g, L, cov, np.array([1.0, 2, 3]), jac_x=circle_jx, jac_y=circle_jy)
    assert r0.redundancy == 0 and r0.sigma0_sq == 1.0
    assert np.abs(r0.v).max() < 1e-9 * np.sqrt(cov.max())  # three points fix the circle

    def g3(x, y):                                          # c = 3 constraints on d = 1 value
        return (y - x[..., None, :]) * np.ones(3)

    l1 = np.array([[0.5]])
    with pytest.raises(InsufficientDataError, match="exceed"):  # G = 3 > U + N = 1 + 1
        gauss_helmert(g3, l1, np.eye(1), np.zeros(1), jac_x=lambda x, y: -np.ones((1, 3, 1)),
                      jac_y=lambda x, y: np.ones((1, 3, 1)))
    X = rng.standard_normal((7, 2))
    Y = rng.standard_normal((4, 7))
    with pytest.raises(InsufficientDataError, match="exceed"):  # G = 7 > U + N = 6
        linear_gauss_helmert(X, Y, None, rng.standard_normal(4))


def test_ghm_errors():
    rng = np.random.default_rng(26)
    _, L, cov = circle_data(rng, I=2)
    with pytest.raises(InsufficientDataError):
        gauss_helmert(circle_g, L, cov, np.array([1.0, 2, 3]), jac_x=circle_jx, jac_y=circle_jy)
    _, L, cov = circle_data(rng)
    with pytest.raises(ConvergenceError) as info:
        gauss_helmert(circle_g, L, cov, np.array([0.0, 0, 1]), jac_x=circle_jx, jac_y=circle_jy,
                      maxiter=2)
    assert info.value.result.iterations == 2
    r = gauss_helmert(circle_g, L, cov, np.array([0.0, 0, 1]), jac_x=circle_jx,
                      jac_y=circle_jy, maxiter=2, raise_on_failure=False)
    assert not r.converged
    # a parameter the constraints do not depend on: singular normal matrix
    with pytest.raises(SingularMatrixError):
        gauss_helmert(lambda x, y: circle_g(x[:3], y), L, cov, np.array([0.5, 1.5, 2.5, 0.0]))
    with pytest.raises(ShapeError):
        gauss_helmert(circle_g, L, np.eye(3), np.array([0.5, 1.5, 2.5]))
    with pytest.raises(CovarianceError):
        gauss_helmert(circle_g, L, -cov, np.array([0.5, 1.5, 2.5]))

    def bad_g(x, y):
        with np.errstate(invalid="ignore"):
            return np.log(circle_g(x, y) + 1e3 * (x[2] - 3))

    with pytest.raises(ConvergenceError):
        gauss_helmert(bad_g, L, cov, np.array([0.5, 1.5, 2.0]))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.01, 100.0),
       shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)))
def test_ghm_circle_invariances(seed, scale, shift):
    """Property: translating the data translates the centre; scaling cov_ll by k leaves x and y
    unchanged, multiplies cov_x by k and divides sigma0^2 by k."""
    rng = np.random.default_rng(seed)
    _, L, cov = circle_data(rng, I=12, s=0.05)
    x0 = np.array([1.0, 2.0, 3.0])
    kw = {"jac_x": circle_jx, "jac_y": circle_jy}
    r0 = gauss_helmert(circle_g, L, cov, x0, **kw)
    t = np.array(shift)
    r1 = gauss_helmert(circle_g, L + t, cov, x0 + np.r_[t, 0.0], **kw)
    np.testing.assert_allclose(r1.x, r0.x + np.r_[t, 0.0], atol=1e-8)
    np.testing.assert_allclose(r1.cov_x, r0.cov_x, rtol=1e-6, atol=1e-12)
    r2 = gauss_helmert(circle_g, L, scale * cov, x0, **kw)
    np.testing.assert_allclose(r2.x, r0.x, atol=1e-9)
    np.testing.assert_allclose(r2.y, r0.y, atol=1e-9)
    np.testing.assert_allclose(r2.cov_x, scale * r0.cov_x, rtol=1e-6)
    np.testing.assert_allclose(r2.sigma0_sq, r0.sigma0_sq / scale, rtol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_ghm_motion_frame_invariance(seed):
    """Property: rotating the first point set by Q changes the estimated rotation to R Q^T."""
    rng = np.random.default_rng(seed)
    I = 6
    P = rng.uniform(-1, 1, (I, 3))
    R0, t0 = so3_exp(rng.normal(size=3)), rng.normal(size=3)
    cov = 1e-4 * np.eye(6)
    L = np.concatenate([P, P @ R0.T + t0], -1) + 1e-2 * rng.standard_normal((I, 6))

    def g(x, y):
        R = x[..., :9].reshape(x.shape[:-1] + (3, 3))
        return (y[..., 3:] - np.einsum("...ij,...nj->...ni", R, y[..., :3])
                - x[..., None, 9:])

    def ux(x, dx):
        R = so3_exp(dx[..., :3]) @ x[..., :9].reshape(x.shape[:-1] + (3, 3))
        return np.concatenate([R.reshape(x.shape[:-1] + (9,)), x[..., 9:] + dx[..., 3:]], -1)

    x0 = np.concatenate([R0.ravel(), t0])
    r0 = gauss_helmert(g, L, cov, x0, update_x=ux, dof_x=6)
    Q = so3_exp(rng.normal(size=3))
    LQ = np.concatenate([L[:, :3] @ Q.T, L[:, 3:]], -1)
    x0q = np.concatenate([(R0 @ Q.T).ravel(), t0])
    r1 = gauss_helmert(g, LQ, cov, x0q, update_x=ux, dof_x=6)
    np.testing.assert_allclose(r1.x[:9].reshape(3, 3), r0.x[:9].reshape(3, 3) @ Q.T, atol=1e-8)
    np.testing.assert_allclose(r1.x[9:], r0.x[9:], atol=1e-8)
    np.testing.assert_allclose(r1.sigma0_sq, r0.sigma0_sq, rtol=1e-6)


# ---------------------------------------------------------------- errata of note 1


def test_erratum_143_gmm_fitted_observations_sign():
    """(1.43): y_hat = l - g(x_hat, l) is printed; l + g(x_hat, l) = A x_hat + b is right."""
    rng = np.random.default_rng(30)
    A, b, l = rng.standard_normal((6, 2)), rng.standard_normal(6), rng.standard_normal(6)
    res = gauss_markov(A, l, random_spd(rng, 6), b)
    g = A @ res.x - l + b
    np.testing.assert_allclose(res.y, l + g, atol=1e-12)
    assert not np.allclose(res.y, l - g)


def test_erratum_152_quasi_gmm_sign():
    """(1.51)/(1.52): E(n) = -X x, so x_hat = -(X^T W X)^-1 X^T W n (printed without minus)."""
    rng = np.random.default_rng(31)
    X, Y, b, l, cov = random_linear_ghm(rng)
    n = Y.T @ l + b
    W = np.linalg.inv(Y.T @ cov @ Y)
    printed = np.linalg.solve(X.T @ W @ X, X.T @ W @ n)
    res = linear_gauss_helmert(X, Y, b, l, cov)
    np.testing.assert_allclose(res.x, -printed, atol=1e-10)
    np.testing.assert_allclose(quasi_gauss_markov(X, Y, b, l, cov).x, res.x, atol=1e-10)


def test_erratum_165_third_pinv_relation():
    """(1.65): (U A A_U^+)^T = U A A_U^+ holds; the printed right side U A A^+ does not."""
    rng = np.random.default_rng(32)
    A, U = rng.standard_normal((4, 2)), random_spd(rng, 4)
    P = weighted_pinv(A, U)
    np.testing.assert_allclose((U @ A @ P).T, U @ A @ P, atol=1e-10)
    assert not np.allclose((U @ A @ P).T, U @ A @ np.linalg.pinv(A))


def test_erratum_186_rotation_correction():
    """(1.86)/(1.87): with R = R(dr) R^a, dr = vee log(R R^a^T); log(R^T R^a) gives -R^a^T dr."""
    rng = np.random.default_rng(33)
    Ra = so3_exp(rng.normal(size=3))
    dr = 1e-2 * rng.normal(size=3)
    R = so3_exp(dr) @ Ra
    np.testing.assert_allclose(so3_log(R @ Ra.T), dr, atol=1e-12)
    np.testing.assert_allclose(so3_log(R.T @ Ra), -Ra.T @ dr, atol=1e-12)
    assert not np.allclose(so3_log(R.T @ Ra), dr, atol=1e-4)


def test_erratum_199_contradictions_linearized_at_fitted():
    """(1.99)/(1.111): c_g = -g(x, l) is only first order; at the estimate the step from
    c_g = -g(x, y) + Y^T v is zero, the step from the printed form is not."""
    rng = np.random.default_rng(34)
    _, L, cov = circle_data(rng, s=0.1)
    res = gauss_helmert(circle_g, L, cov, np.array([1.0, 2, 3]), jac_x=circle_jx,
                        jac_y=circle_jy)
    A, B = circle_jx(res.x, res.y), circle_jy(res.x, res.y)
    W = np.linalg.inv(B @ cov @ np.swapaxes(B, -1, -2))
    N = np.einsum("icu,icd,idw->uw", A, W, A)

    def step(cg):
        return np.linalg.solve(N, np.einsum("icu,icd,id->u", A, W, cg)) / res.sigma_x

    good = -circle_g(res.x, res.y) + np.einsum("icn,in->ic", B, res.v)
    assert np.abs(step(good)).max() < 1e-8
    assert np.abs(step(-circle_g(res.x, L))).max() > 1e-2


# ---------------------------------------------------------------- benchmarks (make bench)

K_BENCH = 500


@pytest.fixture(scope="module")
def circle_batch():
    rng = np.random.default_rng(40)
    _, L, cov = circle_data(rng, I=25, s=0.02, K=K_BENCH)
    return L, cov, np.tile([0.9, 2.1, 2.9], (K_BENCH, 1))


@pytest.mark.benchmark
def test_benchmark_ghm_circle_batched(benchmark, circle_batch):
    L, cov, x0 = circle_batch
    res = benchmark(gauss_helmert, circle_g, L, cov, x0, jac_x=circle_jx, jac_y=circle_jy)
    assert np.all(res.converged)


@pytest.mark.benchmark
def test_benchmark_ghm_circle_loop(benchmark, circle_batch):
    """The same K problems in a Python loop (the reference for the batched speed-up)."""
    L, cov, x0 = circle_batch

    def loop():
        return [gauss_helmert(circle_g, L[k], cov, x0[k], jac_x=circle_jx, jac_y=circle_jy)
                for k in range(K_BENCH)]

    res = benchmark.pedantic(loop, rounds=1, iterations=1)
    assert len(res) == K_BENCH


@pytest.mark.parametrize("c", [2, 3])
def test_group_weights_small_groups(c):
    """The elementwise inverse of 2x2 / 3x3 group covariances equals LAPACK's, in any units,
    and refuses a singular group whatever its scale."""
    from pcvnotes.ghm import _group_weights

    rng = np.random.default_rng(c)
    A = rng.standard_normal((200, c, c))
    D = np.array([1e-6, 1.0, 1e6])[:c]
    S = (A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(c)) * D[:, None] * D
    W = _group_weights(S)
    ref = np.linalg.inv(S)
    err = np.abs(W - ref).max((-2, -1)) / np.abs(ref).max((-2, -1))
    assert err.max() < 1e-11
    bad = S.copy()
    v = rng.standard_normal(c) * D
    bad[3] = np.outer(v, v) * (1 + 1e-15 * np.eye(c))             # rank one, in mixed units
    with pytest.raises(SingularMatrixError):
        _group_weights(bad)
