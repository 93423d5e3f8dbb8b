"""Tests of pcvnotes.rao: Rao's lemma, the selected inverse, the self-calibration models A-D,
and the appendix covariance families (note 2)."""

import numpy as np
import pytest
import scipy.sparse as sps
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    SingularMatrixError,
    rao,
    stats,
)
from pcvnotes.ghm import gauss_markov


def _spd(rng, n, cond=10.0):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (Q * np.geomspace(1, cond, n)) @ Q.T


def _rao_setup(rng, n=7, u=2, m=3):
    X = rng.standard_normal((n, u))
    cov0 = _spd(rng, n)
    # Z with Z^T X = 0: the orthogonal complement of the range of X
    Q, _ = np.linalg.qr(X, mode="complete")
    Z = Q[:, u:u + m] @ rng.standard_normal((m, m))
    G = rng.standard_normal((u, u))
    T = rng.standard_normal((m, m))
    return X, cov0, Z, G @ G.T, T @ T.T


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=30, deadline=None)
def test_rao_lemma_estimate_unchanged(seed):
    rng = np.random.default_rng(seed)
    X, cov0, Z, gamma, theta = _rao_setup(rng)
    S = rao.rao_covariance(X, cov0, gamma, Z, theta)
    l = rng.standard_normal(X.shape[0])
    r0 = gauss_markov(X, l, cov0)
    r1 = gauss_markov(X, l, S)
    np.testing.assert_allclose(r1.x, r0.x, rtol=1e-8, atol=1e-9)
    # covariance: N_0^-1 + Gamma, independent of Theta
    np.testing.assert_allclose(r1.cov_x, rao.rao_parameter_covariance(X, cov0, gamma),
                               rtol=1e-8, atol=1e-10)


def test_rao_counterexample_changes_estimate():
    rng = np.random.default_rng(1)
    X, cov0, _, _, _ = _rao_setup(rng)
    Z = rng.standard_normal((X.shape[0], 2))               # Z^T X != 0
    with pytest.raises(CovarianceError, match="Z\\^T X"):
        rao.rao_covariance(X, cov0, Z=Z)
    S = rao.rao_covariance(X, cov0, Z=Z, check=False)
    l = rng.standard_normal(X.shape[0])
    assert np.abs(gauss_markov(X, l, S).x - gauss_markov(X, l, cov0).x).max() > 1e-3


def test_rao_rejects_bad_input():
    rng = np.random.default_rng(2)
    X, cov0, Z, gamma, theta = _rao_setup(rng)
    with pytest.raises(ShapeError):
        rao.rao_covariance(X, cov0[:-1, :-1])
    with pytest.raises(CovarianceError):
        rao.rao_covariance(X, cov0, gamma=-100 * np.eye(2) * np.abs(cov0).max())
    with pytest.raises(CovarianceError):
        rao.rao_covariance(X, cov0, gamma=np.array([[1.0, 2.0], [0.0, 1.0]]))


def test_equicorrelated_mean():
    n, sigma = 6, 2.0
    for rho in (-0.19, 0.0, 0.4, 0.9):
        cov = sigma**2 * ((1 - rho) * np.eye(n) + rho * np.ones((n, n)))
        l = np.arange(n, dtype=float) ** 2
        r = gauss_markov(np.ones((n, 1)), l, cov)
        assert r.x[0] == pytest.approx(l.mean())
        assert r.cov_x[0, 0] == pytest.approx(rao.equicorrelated_mean_variance(sigma, rho, n))
    with pytest.raises(CovarianceError):
        rao.equicorrelated_mean_variance(sigma, -0.21, n)
    with pytest.raises(CovarianceError):
        rao.equicorrelated_mean_variance(sigma, 1.01, n)


def test_conjugate_point_and_ellipse():
    cov = np.array([[2.0, 0.7], [0.7, 0.5]])
    x = np.array([1.0, 0.4])
    p = rao.conjugate_point(cov, x)
    W = np.linalg.inv(cov)
    assert p @ W @ p == pytest.approx(1.0)
    assert x @ W @ p == pytest.approx(0.0, abs=1e-12)
    e = stats.ellipse_points([1, 2], cov, num=181)
    q = e - [1, 2]
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", q, W, q), 1.0, rtol=1e-12)


def test_weight_change_sign():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((8, 2))
    W = np.linalg.inv(_spd(rng, 8))
    dW = _spd(rng, 8)
    l = rng.standard_normal(8)
    eps = 1e-6
    th0, approx = rao.weight_change_first_order(X, W, eps * dW, l)
    exact = np.linalg.solve(X.T @ (W + eps * dW) @ X, X.T @ (W + eps * dW) @ l)
    printed = 2 * th0 - approx                 # the note's minus sign
    assert np.abs(exact - approx).max() < 1e-3 * np.abs(exact - th0).max()
    assert np.abs(exact - printed).max() > 1.5 * np.abs(exact - th0).max()


# ----- selected inverse -------------------------------------------------------------------


def _random_sparse_spd(seed, n, density):
    rng = np.random.default_rng(seed)
    A = sps.random(n, n, density=density, random_state=rng)
    return (A @ A.T + sps.diags(rng.uniform(0.1, 2.0, n))).tocsc()


@given(st.integers(0, 2**32 - 1), st.integers(1, 60), st.floats(0.0, 0.15))
@settings(max_examples=40, deadline=None)
def test_selected_inverse_matches_dense(seed, n, density):
    N = _random_sparse_spd(seed, n, density)
    Z = rao.selected_inverse(N)
    D = np.linalg.inv(N.toarray())
    Nc = N.tocoo()
    mask = np.zeros((n, n), bool)
    mask[Nc.row, Nc.col] = True
    Zd = Z.toarray()
    np.testing.assert_allclose(Zd[mask], D[mask], rtol=1e-9, atol=1e-12 * np.abs(D).max())
    assert np.all(Zd[~mask] == 0)                      # nothing outside N's pattern
    assert Z.nnz <= N.nnz


def test_selected_inverse_banded_and_arrow():
    n = 200
    main = np.full(n, 4.0)
    N = sps.diags([main, -np.ones(n - 1), -np.ones(n - 1)], [0, -1, 1], format="lil")
    N[:, -1] = 0.5
    N[-1, :] = 0.5
    N[-1, -1] = 200.0
    N = N.tocsc()
    Z, info = rao.selected_inverse(N, return_info=True)
    D = np.linalg.inv(N.toarray())
    Nc = N.tocoo()
    np.testing.assert_allclose(Z.toarray()[Nc.row, Nc.col], D[Nc.row, Nc.col], rtol=1e-10)
    assert info["nnz_L"] < 3 * n                       # the ordering keeps the fill linear


def test_selected_inverse_rejects():
    with pytest.raises(ArgumentTypeError):
        rao.selected_inverse(np.eye(3))
    with pytest.raises(SingularMatrixError):
        rao.selected_inverse(sps.csc_matrix(np.ones((3, 3)) + 1e-15 * np.eye(3)))
    with pytest.raises(CovarianceError):
        rao.selected_inverse(sps.csc_matrix(np.array([[1.0, 2.0], [0.0, 1.0]])))
    with pytest.raises(CovarianceError):
        rao.selected_inverse(sps.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]])))
    with pytest.raises(CovarianceError):
        rao.selected_inverse(sps.csc_matrix(np.diag([1.0, -1.0, 2.0])))


# ----- self-calibration models --------------------------------------------------------------


@pytest.fixture(scope="module")
def scan():
    rng = np.random.default_rng(20)
    sc, geo = rao.laser_scan_problem(rng, 300, 5)
    theta = np.concatenate([rng.normal(0, 100, sc.n_obj), [0.5, 0.2, 0.1]])
    return sc, theta


def test_models_estimates_and_tables(scan):
    sc, theta = scan
    rng = np.random.default_rng(21)
    y, c_a = rao.sample_scan(sc, theta, rng, 4)
    res = {m: rao.estimate_model(sc, y, m, c_a=c_a) for m in "ABCD"}
    scale = np.abs(res["A"].theta).max()
    np.testing.assert_allclose(res["C"].theta, res["A"].theta, atol=1e-10 * scale)   # (2.45)
    np.testing.assert_allclose(sc.split(res["D"].theta)[1], c_a, atol=1e-9)           # (2.58)
    gm = gauss_markov(sc.X.toarray(), y[0], sc.cov_full())
    np.testing.assert_allclose(res["C"].theta[0], gm.x, atol=1e-10 * scale)
    np.testing.assert_allclose(res["C"].cov_theta, gm.cov_x, rtol=1e-9, atol=1e-12)
    T = rao.table_covariances(sc)
    for m in "ABCD":
        np.testing.assert_allclose(res[m].cov_theta, T[m], rtol=1e-8,
                                   atol=1e-10 * np.abs(T[m]).max())
    # model C by (2.47): sandwich of the model-A estimator with the full Sigma
    X = sc.X.toarray()
    H = T["A"] @ X.T @ sc.W0.toarray()
    np.testing.assert_allclose(H @ sc.cov_full() @ H.T, T["C"], rtol=1e-8, atol=1e-10)


def test_loewner_orders(scan):
    sc, _ = scan
    T = rao.table_covariances(sc)
    Y = sc.n_obj
    tol = 1e-9 * np.abs(T["C"]).max()
    assert rao.loewner_eigenvalues(T["A"], T["B"]).min() > -tol                # (2.3), (2.69)
    assert rao.loewner_eigenvalues(T["C"], T["A"]).min() > -tol                # (2.3), (2.67)
    yy = {m: T[m][:Y, :Y] for m in "ABCD"}
    assert rao.loewner_eigenvalues(yy["B"], yy["D"]).min() > -tol              # (2.70)
    assert rao.loewner_eigenvalues(yy["A"], yy["B"]).min() > -tol
    np.testing.assert_allclose(yy["A"], yy["C"], atol=tol)                     # (2.68)


@pytest.mark.parametrize("seed, n_points, knots, block, rho", [
    (40, 120, 3, 2, 0.1), (41, 240, 4, 3, 0.6), (42, 200, 5, 4, -0.2), (43, 90, 3, 1, 0.0)])
def test_loewner_orders_hold_on_other_configurations(seed, n_points, knots, block, rho):
    """(2.3), (2.67)-(2.70) are orderings of the models, not properties of one scan: they must
    hold for other sizes, surfaces, block lengths and correlations (negative ones included)."""
    sc, _ = rao.laser_scan_problem(np.random.default_rng(seed), n_points, knots, block=block,
                                   rho_block=rho)
    T = rao.table_covariances(sc)
    Y = sc.n_obj
    tol = 1e-9 * np.abs(T["C"]).max()
    yy = {m: T[m][:Y, :Y] for m in "ABCD"}
    assert rao.loewner_eigenvalues(T["A"], T["B"]).min() > -tol
    assert rao.loewner_eigenvalues(T["C"], T["A"]).min() > -tol
    assert rao.loewner_eigenvalues(yy["B"], yy["D"]).min() > -tol
    assert rao.loewner_eigenvalues(yy["A"], yy["B"]).min() > -tol
    np.testing.assert_allclose(yy["A"], yy["C"], atol=tol)
    # the orderings are strict somewhere: the models do differ
    assert rao.loewner_eigenvalues(T["A"], T["B"]).max() > 1e-6 * np.abs(T["A"]).max()


def test_selected_covariance_model_c(scan):
    sc, theta = scan
    y, _ = rao.sample_scan(sc, theta, np.random.default_rng(22), 1)
    th_a, cov_sel, info = rao.fit_model_a_sparse(sc, y[0])
    th_c, cov_c, info_c = rao.fit_model_c_dense(sc, y[0])
    np.testing.assert_allclose(th_a, th_c, atol=1e-9 * np.abs(th_c).max())
    m = cov_sel.tocoo()
    np.testing.assert_allclose(m.data, cov_c[m.row, m.col], rtol=1e-7,
                               atol=1e-10 * np.abs(cov_c).max())
    assert info["bytes"] < info_c["bytes"]


def test_monte_carlo_model_c_covariance(scan):
    """alpha = 0.001; 3000 samples of the calibration block: D(c|C) accepted, D(c|A) rejected."""
    sc, theta = scan
    rng = np.random.default_rng(23)
    y, c_a = rao.sample_scan(sc, theta, rng, 3000, joint=True)
    est = rao.estimate_model(sc, y, "A").theta
    T = rao.table_covariances(sc)
    c = slice(sc.n_obj, None)
    assert stats.test_mean(est, theta, T["C"]).accepted
    assert stats.test_covariance(est[:, c], T["C"][c, c], mean=theta[c]).accepted
    assert not stats.test_covariance(est[:, c], T["A"][c, c], mean=theta[c]).accepted


def test_scan_problem_rejects():
    rng = np.random.default_rng(0)
    with pytest.raises(InsufficientDataError):
        rao.laser_scan_problem(rng, 301, 5)
    with pytest.raises(InsufficientDataError):
        rao.laser_scan_problem(rng, 12, 5)
    with pytest.raises(InvalidValueError):
        rao.bilinear_surface_design([1.2], [0.3], 4)
    sc, _ = rao.laser_scan_problem(rng, 60, 3)
    with pytest.raises(ShapeError):
        rao.estimate_model(sc, np.zeros(59), "A")
    with pytest.raises(ShapeError):
        rao.estimate_model(sc, np.zeros(60), "B")
    with pytest.raises(InvalidValueError):
        rao.estimate_model(sc, np.zeros(60), "E")


def test_bilinear_partition_of_unity():
    rng = np.random.default_rng(4)
    B = rao.bilinear_surface_design(rng.uniform(size=50), rng.uniform(size=50), 4)
    np.testing.assert_allclose(np.asarray(B.sum(1)).ravel(), 1.0)
    assert B.getnnz(axis=1).max() <= 4


# ----- appendix ---------------------------------------------------------------------------


@pytest.mark.parametrize("k", [0.55, 0.7, 0.9, 0.99])
def test_two_mean_special_solution(k):
    l1, l2, x, v = 1.0, 0.0, -1.0, 0.3
    s2, rho, cov = rao.two_mean_special_solution(l1, l2, x, v, k)
    assert s2 == pytest.approx(3 * v / (4 * k**2 - 1))               # (2.84)
    assert rho == pytest.approx((2 * k**2 + 1) / (3 * k))
    r = gauss_markov(np.ones((2, 1)), np.array([l1, l2]), cov)
    assert r.x[0] == pytest.approx(x)
    assert r.cov_x[0, 0] == pytest.approx(v)


@pytest.mark.parametrize("k", [0.3, 0.5, 1.0, 1.5])
def test_two_mean_special_solution_inadmissible(k):
    with pytest.raises((CovarianceError, DegenerateGeometryError)):
        rao.two_mean_special_solution(1.0, 0.0, -1.0, 0.3, k)


@given(st.floats(-3, 3), st.floats(0.01, 5), st.floats(0.05, 10))
@settings(max_examples=40, deadline=None)
def test_generalized_mean_family(theta, v, f):
    y = np.array([0.7, -1.1])
    x = np.ones(2)
    S = rao.generalized_mean_covariance(x, y, theta, v, f)
    r = gauss_markov(x[:, None], y, S)
    assert r.x[0] == pytest.approx(theta, abs=1e-8 * (1 + abs(theta)))
    assert r.cov_x[0, 0] == pytest.approx(v, rel=1e-8)


def test_generalized_mean_degenerate():
    with pytest.raises(DegenerateGeometryError):
        rao.generalized_mean_covariance(np.ones(2), np.array([2.0, 2.0]), 2.0, 1.0, 1.0)
    with pytest.raises(ShapeError):
        rao.generalized_mean_covariance(np.ones(3), np.zeros(3), 1.0, 1.0, 1.0)


# ----- benchmark --------------------------------------------------------------------------


@pytest.mark.benchmark
@pytest.mark.parametrize("n", [300, 1200])
def test_benchmark_model_a_sparse(benchmark, n):
    rng = np.random.default_rng(5)
    sc, _ = rao.laser_scan_problem(rng, n, int(np.sqrt(n / 12)))
    y = rng.standard_normal(n)
    benchmark(rao.fit_model_a_sparse, sc, y)


@pytest.mark.benchmark
@pytest.mark.parametrize("n", [300, 1200])
def test_benchmark_model_c_dense(benchmark, n):
    rng = np.random.default_rng(5)
    sc, _ = rao.laser_scan_problem(rng, n, int(np.sqrt(n / 12)))
    y = rng.standard_normal(n)
    benchmark(rao.fit_model_c_dense, sc, y)


# ----- errata of note 2 ---------------------------------------------------------------------


def test_printed_eq282_is_wrong():
    """(2.82) has two wrong signs; (2.81) and the corrected (2.82) agree with the solution."""
    l1, l2, x, v = 1.0, 0.0, -1.0, 0.3
    for k in (0.6, 0.8, 0.95):
        _, rho, _ = rao.two_mean_special_solution(l1, l2, x, v, k)
        printed = ((l2 - k**2 * l1) + (1 - k**2) * x) / (k * (l1 + l2 - 2 * x))
        fixed = ((l2 + k**2 * l1) - (1 + k**2) * x) / (k * (l1 + l2 - 2 * x))
        assert rho == pytest.approx(fixed)
        assert abs(printed - rho) > 0.5


def test_printed_eq285_sigma_must_be_sqrt_v_times_norm_x():
    """(2.85) with sigma^2 = v (the variance of theta) gives v/2; sigma^2 = v x^T x gives v."""
    x, y, theta, v = np.ones(2), np.array([1.0, 0.0]), -1.0, 0.3
    r = x * theta - y
    naive = v * np.outer(x, x) / (x @ x) + np.outer(r, r) / (r @ r)
    assert gauss_markov(x[:, None], y, naive).cov_x[0, 0] == pytest.approx(v / 2)
    good = rao.generalized_mean_covariance(x, y, theta, v, 1.0)
    assert gauss_markov(x[:, None], y, good).cov_x[0, 0] == pytest.approx(v)


def test_eq221_acts_on_points_and_prior(scan):
    """(2.21): [[I, C], [0, I]] maps (y_p, c_a), not theta, to (y, c_a); it gives (2.23)."""
    sc, _ = scan
    n, Cn = sc.n, sc.n_cal
    T = np.block([[np.eye(n), sc.C], [np.zeros((Cn, n)), np.eye(Cn)]])
    inner = np.block([[sc.cov0.toarray(), np.zeros((n, Cn))], [np.zeros((Cn, n)), sc.cov_ca]])
    _, _, covD = rao.fusion_model(sc)
    np.testing.assert_allclose(T @ inner @ T.T, covD, rtol=1e-12, atol=1e-12)
    assert T.shape[1] != sc.n_obj + sc.n_cal           # cannot multiply theta = (y, c)


def test_fusion_decreases_uncertainty(scan):
    """Text before (2.69) says 'increased'; (2.69) and the numbers say decreased."""
    sc, _ = scan
    T = rao.table_covariances(sc)
    assert np.trace(T["B"]) < np.trace(T["A"])
    assert np.all(np.diag(T["B"]) <= np.diag(T["A"]) + 1e-12)


def test_ldl_factor_reconstructs():
    N = _random_sparse_spd(7, 40, 0.08)
    perm, L, d = rao.ldl_factor(N)
    Lu = L.toarray() + np.eye(40)
    np.testing.assert_allclose(Lu @ np.diag(d) @ Lu.T, N.toarray()[perm][:, perm],
                               rtol=1e-12, atol=1e-12 * abs(N).max())
    assert np.all(d > 0)


# ----- added for issues 10, 11, 15 ----------------------------------------------------------


def test_model_b_is_gls_of_the_fusion_model(scan):
    """Model B (2.32)-(2.36) from its sparse normal equations equals plain GLS of (y, c_a) with
    the block-diagonal covariance (2.33): checks M_0 and its right-hand side W_ca c_a."""
    sc, theta = scan
    rng = np.random.default_rng(24)
    y, c_a = rao.sample_scan(sc, theta, rng, 2, joint=False)
    c_a = c_a * 5.0                                # a prior far from zero weighs in clearly
    res = rao.estimate_model(sc, y, "B", c_a=c_a)
    XD, covB, _ = rao.fusion_model(sc)
    for k in range(2):
        gm = gauss_markov(XD, np.concatenate([y[k], c_a[k]]), covB)
        np.testing.assert_allclose(res.theta[k], gm.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(res.cov_theta, gm.cov_x, rtol=1e-8, atol=1e-12)


@given(st.integers(0, 2**32 - 1), st.integers(3, 6), st.floats(0.0, 0.6),
       st.floats(0.05, 3.0))
@settings(max_examples=12, deadline=None)
def test_loewner_orders_on_random_scans(seed, knots, rho_block, cal_scale):
    """(2.67)-(2.70) on scans of random size, correlation and prior precision."""
    rng = np.random.default_rng(seed)
    sc, _ = rao.laser_scan_problem(rng, 12 * knots * knots, knots, rho_block=rho_block,
                                   cal_std=tuple(cal_scale * np.array([0.5, 0.3, 0.2])))
    T = rao.table_covariances(sc)
    Y = sc.n_obj
    tol = 1e-9 * np.abs(T["C"]).max()
    assert rao.loewner_eigenvalues(T["A"], T["B"]).min() > -tol
    assert rao.loewner_eigenvalues(T["C"], T["A"]).min() > -tol
    assert rao.loewner_eigenvalues(T["B"][:Y, :Y], T["D"][:Y, :Y]).min() > -tol
    assert rao.loewner_eigenvalues(T["A"][:Y, :Y], T["B"][:Y, :Y]).min() > -tol
    np.testing.assert_allclose(T["A"][:Y, :Y], T["C"][:Y, :Y], atol=tol)
    # the orderings are strict somewhere: the prior adds information
    assert rao.loewner_eigenvalues(T["A"], T["B"]).max() > 1e3 * tol


def test_partial_calibration(scan):
    """(2.39): corrected observations, c = c_a2 + Delta c; the sandwich covariance for an
    uncertain c_a1 differs from N_0^-1 exactly by H Sigma H^T."""
    sc, theta = scan
    rng = np.random.default_rng(25)
    C1 = rng.standard_normal((sc.n, 2))
    y = rng.standard_normal((3, sc.n)) + sc.X @ theta
    c_a1, c_a2 = rng.standard_normal((3, 2)), rng.standard_normal((3, sc.n_cal))
    res = rao.partial_calibration(sc, y, C1, c_a1, c_a2)
    for k in range(3):
        gm = gauss_markov(sc.X.toarray(), y[k] + C1 @ c_a1[k], sc.cov0.toarray())
        np.testing.assert_allclose(res.theta[k, :sc.n_obj], gm.x[:sc.n_obj], rtol=1e-9,
                                   atol=1e-9)
        np.testing.assert_allclose(res.theta[k, sc.n_obj:], gm.x[sc.n_obj:] + c_a2[k],
                                   rtol=1e-9, atol=1e-9)
    S1 = np.diag([0.3, 0.2]) ** 2
    cov1 = rao.partial_calibration(sc, y, C1, c_a1, c_a2, cov_ca1=S1).cov_theta
    X, W0 = sc.X.toarray(), sc.W0.toarray()
    H = np.linalg.solve(X.T @ W0 @ X, X.T @ W0)
    np.testing.assert_allclose(cov1, H @ (sc.cov0.toarray() + C1 @ S1 @ C1.T) @ H.T,
                               rtol=1e-8, atol=1e-12)


def test_selected_inverse_orderings_and_grid():
    m = 15
    T = sps.diags([-np.ones(m - 1), 2 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    N = (sps.kron(T, sps.identity(m)) + sps.kron(sps.identity(m), T)
         + 0.1 * sps.identity(m * m)).tocsc()
    D = np.linalg.inv(N.toarray())
    c = N.tocoo()
    for ordering in ("auto", "mmd", "natural"):
        Z, info = rao.selected_inverse(N, return_info=True, ordering=ordering)
        np.testing.assert_allclose(Z.toarray()[c.row, c.col], D[c.row, c.col], rtol=1e-11)
        assert info["stored"] >= info["nnz_L"] + m * m
    perm, L, d = rao.ldl_factor(N, ordering="mmd")
    Lu = L.toarray() + np.eye(m * m)
    np.testing.assert_allclose((Lu * d) @ Lu.T, N.toarray()[perm][:, perm], atol=1e-12)
    with pytest.raises(InvalidValueError):
        rao.selected_inverse(N, ordering="metis")
    # the caller's matrix is not modified
    before = N.copy()
    rao.selected_inverse(N)
    assert (N != before).nnz == 0


def test_issue11_defects():
    rng = np.random.default_rng(26)
    X = rng.standard_normal((6, 3))
    X[:, 2] = X[:, 0] + X[:, 1]                       # rank deficient
    with pytest.raises(SingularMatrixError):
        rao.rao_parameter_covariance(X, np.eye(6))
    with pytest.raises(DegenerateGeometryError):
        rao.conjugate_point(np.eye(2), np.zeros(2))
    with pytest.raises(NonFiniteError):
        rao.equicorrelated_mean_variance(np.nan, 0.1, 3)
    with pytest.raises(InvalidValueError):
        rao.equicorrelated_mean_variance(-2.0, 0.1, 3)
    # the conjugate point depends only on the direction of x, not its length
    cov = np.array([[2.0, 0.7], [0.7, 0.5]])
    np.testing.assert_allclose(rao.conjugate_point(cov, [1e-200, 4e-201]),
                               rao.conjugate_point(cov, [1.0, 0.4]), rtol=1e-12)
