"""Tests of pcvnotes.triangulation (Förstner notes 9 and 10)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import (
    DegenerateGeometryError,
    InsufficientDataError,
    NonFiniteError,
    PcvNotesError,
    ShapeError,
)
from pcvnotes import stats as pst
from pcvnotes import triangulation as tr
from pcvnotes.lie import so3_exp


def _config(rng, K=5, dist=5.0):
    Z = rng.normal(size=(K, 3))
    X = np.array([0.2, -0.1, dist]) + 0.1 * rng.normal(size=3)
    return X, Z


def _random_rotations(rng, K):
    return so3_exp(rng.normal(size=(K, 3)))


# ---------------------------------------------------------------- exact data

@given(seed=st.integers(0, 2**31), K=st.integers(2, 9))
@settings(max_examples=40, deadline=None)
def test_estimators_exact_without_noise(seed, K):
    rng = np.random.default_rng(seed)
    X, Z = _config(rng, K)
    d, _ = tr.directions_to(X, Z)
    np.testing.assert_allclose(tr.triangulate_midpoint(Z, d), X, atol=1e-9)
    np.testing.assert_allclose(tr.triangulate_directions(Z, d, 0.01)[0], X, atol=1e-9)
    np.testing.assert_allclose(tr.triangulate_ml(Z, d, 0.01).x, X, atol=1e-9)
    R = _random_rotations(rng, K)
    P = tr.projection_matrices(R, Z)
    x = np.einsum("kij,kj->ki", R, d) * rng.uniform(0.5, 2.0, size=(K, 1))  # any scale
    np.testing.assert_allclose(tr.triangulate_dlt(P, x), X, atol=1e-8)


@given(seed=st.integers(0, 2**31))
@settings(max_examples=30, deadline=None)
def test_invariance_under_motion(seed):
    """Triangulating moved rays gives the moved point; the covariance transforms as R C R^T."""
    rng = np.random.default_rng(seed)
    X, Z = _config(rng, 4)
    d = tr.simulate_directions(X, Z, 0.01, rng)
    R = so3_exp(rng.normal(size=3))
    t = rng.normal(size=3)
    Xa = tr.triangulate_ml(Z, d, 0.01).x
    Xb = tr.triangulate_ml(Z @ R.T + t, d @ R.T, 0.01).x
    np.testing.assert_allclose(Xb, R @ Xa + t, atol=1e-8)
    Ca = tr.triangulation_covariance(Xa, Z, 0.01)
    Cb = tr.triangulation_covariance(Xb, Z @ R.T + t, 0.01)
    np.testing.assert_allclose(Cb, R @ Ca @ R.T, rtol=1e-9, atol=1e-14)


def test_batched_equals_loop():
    rng = np.random.default_rng(3)
    X, Z = _config(rng, 6)
    d = tr.simulate_directions(X, Z, 0.01, rng, size=(7,))
    batch = tr.triangulate_ml(Z, d, 0.01).x
    loop = np.array([tr.triangulate_ml(Z, d[i], 0.01).x for i in range(7)])
    np.testing.assert_allclose(batch, loop, atol=1e-12)
    Xs = rng.normal(size=(4, 3)) + [0, 0, 6]
    C = tr.triangulation_covariance(Xs, Z, 0.01)
    for i in range(4):
        np.testing.assert_allclose(C[i], tr.triangulation_covariance(Xs[i], Z, 0.01))


def test_covariance_matches_numeric_jacobian():
    """N^{-1} equals (A^T A)^{-1} with A the numeric Jacobian of the tangent coordinates."""
    rng = np.random.default_rng(4)
    X, Z = _config(rng, 5)
    sig = rng.uniform(0.5, 2.0, 5) * 1e-2
    d, _ = tr.directions_to(X, Z)
    J = tr.tangent_basis(d)

    def f(Xv):
        u, _ = tr.directions_to(Xv, Z)
        return (np.einsum("kia,ki->ka", J, u) / sig[:, None]).ravel()

    h = 1e-6
    A = np.stack([(f(X + h * e) - f(X - h * e)) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(tr.triangulation_covariance(X, Z, sig),
                               np.linalg.inv(A.T @ A), rtol=1e-6)


def test_tangent_basis_orthonormal():
    rng = np.random.default_rng(5)
    u = tr.unit(rng.normal(size=(50, 3)))
    u[0] = [0, 0, 1]
    u[1] = [1, 0, 0]
    J = tr.tangent_basis(u)
    F = np.concatenate([u[..., None], J], -1)
    np.testing.assert_allclose(np.swapaxes(F, -1, -2) @ F, np.broadcast_to(np.eye(3), F.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(F), 1.0)


def test_simulated_directions_have_stated_angle():
    rng = np.random.default_rng(6)
    X, Z = _config(rng, 3)
    d = tr.simulate_directions(X, Z, 0.02, rng, size=(20000,))
    u, _ = tr.directions_to(X, Z)
    ang = np.arccos(np.clip(np.einsum("mki,ki->mk", d, u), -1, 1))
    # angle^2 / sigma^2 ~ chi2_2: mean 2
    res = pst.test_variance_factor((ang / 0.02) ** 2 / 2, 2)
    assert res.accepted, res
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-14)


# ---------------------------------------------------------------- Monte Carlo

def test_monte_carlo_covariance_and_variance_factor():
    rng = np.random.default_rng(20240917)
    X, Z = _config(rng, 6)
    sig = np.array([1.0, 2.0, 1.0, 1.5, 3.0, 1.0]) * 1e-3
    M = 8000
    d = tr.simulate_directions(X, Z, sig, rng, size=(M,))
    res = tr.triangulate_ml(Z, d, sig)
    C = tr.triangulation_covariance(X, Z, sig)
    assert pst.test_covariance(res.x, C, mean=X).accepted
    assert pst.test_mean(res.x, X, C).accepted
    assert pst.test_variance_factor(res.sigma0_sq, res.redundancy).accepted
    # power: a 10 % larger standard deviation and the unweighted covariance are rejected
    assert not pst.test_covariance(res.x, 1.1**2 * C, mean=X).accepted
    s = np.linalg.norm(X - Z, axis=-1)
    C_no_dist = tr.triangulation_covariance(X, Z, sig * np.mean(s) / s)  # s_k ignored
    assert not pst.test_covariance(res.x, C_no_dist, mean=X).accepted
    # the variance factor as printed in (10.20) is rejected
    printed = tr.variance_factor(res.x, Z, d, sig, printed=True)
    assert not pst.test_variance_factor(printed, res.redundancy).accepted
    np.testing.assert_allclose(tr.variance_factor(res.x, Z, d, sig), res.sigma0_sq, rtol=1e-9)


def test_reweighting_differs_from_ml_in_second_order():
    rng = np.random.default_rng(11)
    X, Z = _config(rng, 5)
    gaps = []
    for sig in (4e-3, 2e-3, 1e-3):
        d = tr.simulate_directions(X, Z, sig, np.random.default_rng(1), size=(2000,))
        gap = tr.triangulate_directions(Z, d, sig)[0] - tr.triangulate_ml(Z, d, sig).x
        gaps.append(np.sqrt(np.mean(np.sum(gap**2, -1))))
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.1)  # halving sigma quarters the gap


# ---------------------------------------------------------------- rules of thumb

@pytest.mark.parametrize("T", [2, 3, 7, 20])
def test_line_rule_is_exact_for_nadir_cameras(T):
    Z0, B, sig = 10.0, 0.7, 1e-3
    C = tr.nadir_covariance(np.zeros(3), tr.line_centers(T, B, Z0), 1.0, sig)
    np.testing.assert_allclose(np.sqrt(C[2, 2]), tr.rule_depth_line(T, Z0, sig, B=B), rtol=1e-12)
    np.testing.assert_allclose(np.sqrt(C[2, 2]), tr.rule_depth_line(T, Z0, sig, D=(T - 1) * B),
                               rtol=1e-12)
    np.testing.assert_allclose(np.sqrt(C[0, 0]), tr.rule_lateral(T, Z0, sig), rtol=1e-12)


@pytest.mark.parametrize("N", [2, 3, 5, 10])
def test_grid_rule_is_exact_and_printed_930_is_not(N):
    Z0, B, sig = 10.0, 0.7, 1e-3
    T = N * N
    D = np.sqrt(2) * (N - 1) * B
    C = tr.nadir_covariance(np.zeros(3), tr.grid_centers(N, B, Z0), 1.0, sig)
    exact = np.sqrt(C[2, 2])
    np.testing.assert_allclose(exact, tr.rule_depth_grid(T, Z0, sig, B=B), rtol=1e-12)
    np.testing.assert_allclose(exact, tr.rule_depth_grid(T, Z0, sig, D=D), rtol=1e-12)
    assert abs(tr.rule_depth_grid(T, Z0, sig, D=D, printed=True) / exact - 1) > 0.4


def test_cap_rule_converges_and_printed_937_fails():
    Z0, sig, delta = 10.0, 1e-3, 1.2
    T = 4000
    C = tr.triangulation_covariance(np.zeros(3), tr.cap_centers(T, delta, Z0), sig)
    exact = np.sqrt(C[2, 2])
    np.testing.assert_allclose(tr.rule_depth_cap(T, Z0, delta, sig), exact, rtol=2e-3)
    assert abs(tr.rule_depth_cap(T, Z0, delta, sig, printed=True) / exact - 1) > 0.3
    # full sphere: isotropic
    C = tr.triangulation_covariance(np.zeros(3), tr.cap_centers(T, 2 * np.pi, Z0), sig)
    np.testing.assert_allclose(np.diag(C), 3 / 2 * (Z0 * sig) ** 2 / T, rtol=2e-3)


def test_binocular_rule():
    D, b, sig = 50.0, 0.5, 1e-3
    Z = np.array([[-b / 2, 0, 0], [b / 2, 0, 0]])
    C = tr.triangulation_covariance(np.array([0, 0, D]), Z, sig)
    np.testing.assert_allclose(np.sqrt(C[2, 2]), tr.rule_depth_binocular(D, b, sig), rtol=1e-3)
    alpha, W, sp = np.pi, 2000, 0.3
    sd = tr.rule_depth_binocular(D, b, sigma_p=sp, alpha=alpha, W=W)
    np.testing.assert_allclose(sd, tr.rule_depth_binocular(D, b, alpha / W * sp / np.sqrt(2)))
    np.testing.assert_allclose(tr.rule_inverse_depth_binocular(b, sp, alpha, W), sd / D**2)


# ---------------------------------------------------------------- bad input

def test_bad_input_raises():
    rng = np.random.default_rng(0)
    X, Z = _config(rng, 3)
    d, _ = tr.directions_to(X, Z)
    with pytest.raises(InsufficientDataError):
        tr.triangulate_midpoint(Z[:1], d[:1])
    with pytest.raises(ShapeError):
        tr.triangulate_midpoint(Z, d[:2])
    with pytest.raises(DegenerateGeometryError):  # parallel rays
        tr.triangulate_midpoint(Z, np.broadcast_to([0, 0, 1.0], (3, 3)))
    with pytest.raises(DegenerateGeometryError):
        tr.triangulation_covariance(np.array([0, 0, 5.0]), np.array([[0, 0, 0], [0, 0, 1.0]]))
    with pytest.raises(DegenerateGeometryError):
        tr.unit(np.zeros(3))
    with pytest.raises(DegenerateGeometryError):
        tr.directions_to(Z[0], Z)
    with pytest.raises(NonFiniteError):
        tr.triangulate_midpoint(Z, np.full((3, 3), np.nan))
    with pytest.raises(ValueError):
        tr.triangulate_directions(Z, d, sigma=-1.0)
    with pytest.raises(PcvNotesError):
        tr.triangulate_dlt(np.zeros((1, 3, 4)), np.ones((1, 3)))


# ---------------------------------------------------------------- benchmark

@pytest.mark.benchmark
def test_benchmark_ml_batched(benchmark):
    rng = np.random.default_rng(0)
    X, Z = _config(rng, 8)
    d = tr.simulate_directions(X, Z, 1e-3, rng, size=(5000,))
    benchmark(tr.triangulate_ml, Z, d, 1e-3)


def test_fast_ml_equals_ghm_reference():
    rng = np.random.default_rng(12)
    X, Z = _config(rng, 5)
    sig = np.array([1.0, 2.0, 1.0, 3.0, 1.5]) * 1e-3
    d = tr.simulate_directions(X, Z, sig, rng, size=(50,))
    fast = tr.triangulate_ml(Z, d, sig)
    ref = tr.triangulate_ml_ghm(Z, d, sig)
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-12)
    np.testing.assert_allclose(fast.sigma0_sq, ref.sigma0_sq, rtol=1e-8)
    np.testing.assert_allclose(fast.cov_x, ref.cov_x, rtol=1e-10)
    assert fast.redundancy == ref.redundancy == 7


def test_reweighting_bias_predicted():
    """Weak geometry (5x5 grid, D/Z = 0.1): reweighted minus ML has the predicted offset."""
    rng = np.random.default_rng(13)
    Zg = tr.grid_centers(5, 1.0 / (np.sqrt(2) * 4), 10.0)
    d = tr.simulate_directions(np.zeros(3), Zg, 1e-3, rng, size=(4000,))
    diff = tr.triangulate_directions(Zg, d, 1e-3)[0] - tr.triangulate_ml(Zg, d, 1e-3).x
    pred = tr.reweighting_bias(np.zeros(3), Zg, 1e-3)
    assert pred[2] > 0 and abs(pred[2]) > 0.2 * np.sqrt(tr.triangulation_covariance(
        np.zeros(3), Zg, 1e-3)[2, 2])
    cov_mean = pst.empirical_covariance(diff) + 1e-18 * np.eye(3)
    assert pst.test_mean(diff, pred, cov_mean).accepted
    assert not pst.test_mean(diff, np.zeros(3), cov_mean).accepted


@pytest.mark.parametrize("delta", [0.2, 1.0, 2.5, 2 * np.pi])
def test_cap_lateral_rule(delta):
    T, Z0, sig = 3000, 10.0, 1e-3
    C = tr.triangulation_covariance(np.zeros(3), tr.cap_centers(T, delta, Z0), sig)
    lat = tr.rule_lateral_cap(T, Z0, delta, sig)
    np.testing.assert_allclose(np.sqrt(C[0, 0]), lat, rtol=3e-3)
    np.testing.assert_allclose(np.sqrt(C[1, 1]), lat, rtol=3e-3)
