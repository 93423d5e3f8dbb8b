"""Tests of pcvnotes.triangulation (Förstner notes 9 and 10)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import (
    ConvergenceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    NotARotationError,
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
    with pytest.raises(InvalidValueError):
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


# ---------------------------------------------------------------- contracts of issue 11

def test_reversed_rays_are_refused_by_every_ray_estimator():
    rng = np.random.default_rng(20)
    X, Z = _config(rng, 5)
    d = tr.simulate_directions(X, Z, 1e-4, rng)
    for f in (lambda: tr.triangulate_ml(Z, -d, 1e-4), lambda: tr.triangulate_ml_ghm(Z, -d, 1e-4),
              lambda: tr.triangulate_directions(Z, -d, 1e-4),
              lambda: tr.triangulate_correlated(Z, -d, np.eye(5))):
        with pytest.raises(DegenerateGeometryError, match="in front"):
            f()
    # one reversed ray is enough
    d1 = d.copy()
    d1[2] *= -1
    with pytest.raises(DegenerateGeometryError, match=r"ray\(s\) \[2\]"):
        tr.triangulate_ml(Z, d1, 1e-4)
    # the midpoint intersects lines, not rays: it gives the same point for reversed directions
    np.testing.assert_allclose(tr.triangulate_midpoint(Z, -d), tr.triangulate_midpoint(Z, d))


def test_convergence_error_carries_the_last_iterate():
    rng = np.random.default_rng(21)
    X, Z = _config(rng, 5)
    d = tr.simulate_directions(X, Z, 1e-2, rng, size=(3,))
    with pytest.raises(ConvergenceError) as err:
        tr.triangulate_ml(Z, d, 1e-2, maxiter=1)
    res = err.value.result
    assert res is not None and res.x.shape == (3, 3) and res.converged is False
    assert res.iterations == 1
    full = tr.triangulate_ml(Z, d, 1e-2, x0=res.x)        # continuing from it converges
    assert full.converged and full.iterations < 10


def test_unit_is_per_vector_and_scale_free():
    np.testing.assert_array_equal(tr.unit([[1e-20, 0, 0], [1, 0, 0]]), [[1, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(tr.unit([1e-320, 0, 0]), [1, 0, 0])
    np.testing.assert_allclose(tr.unit([1e308, 1e308, 0]), [2**-0.5, 2**-0.5, 0], rtol=1e-15)
    with pytest.raises(DegenerateGeometryError):
        tr.unit([[1.0, 0, 0], [0, 0, 0]])


def test_near_parallel_rays_are_refused_beyond_the_stated_condition():
    X = np.array([0.0, 0.0, 10.0])
    for beta, ok in ((1e-5, True), (1e-8, False)):
        Z = np.array([[-1, 0, 0], [1, 0, 0], [0, 1, 0.0]]) * beta * 10
        d, _ = tr.directions_to(X, Z)
        if ok:  # accepted; the depth is determined to about eps / beta^2 = 2e-6 relative
            np.testing.assert_allclose(tr.triangulate_ml(Z, d, 1e-3).x, X, atol=1e-4)
        else:
            for f in (tr.triangulate_midpoint, lambda Z, d: tr.triangulate_ml(Z, d, 1e-3)):
                with pytest.raises(DegenerateGeometryError, match="parallel"):
                    f(Z, d)


def test_rules_refuse_degenerate_arguments():
    for call in (lambda: tr.rule_depth(0, 9, 10.0, 1e-3),
                 lambda: tr.rule_depth_line(1, 10.0, 1e-3, B=1.0),
                 lambda: tr.rule_depth_cap(10, 10.0, 7.0, 1e-3),
                 lambda: tr.rule_depth_line(5, 10.0, 1e-3, B=1.0, D=4.0)):
        with pytest.raises(InvalidValueError):
            call()
    with pytest.raises(NotARotationError):
        tr.projection_matrices(1.1 * np.eye(3)[None].repeat(2, 0), np.zeros((2, 3)))


def test_results_are_origin_and_unit_free():
    rng = np.random.default_rng(22)
    X, Z = _config(rng, 6)
    d = tr.simulate_directions(X, Z, 1e-4, rng, size=(5,))
    base = tr.triangulate_ml(Z, d, 1e-4)
    sd = np.sqrt(np.diagonal(base.cov_x, axis1=-2, axis2=-1))
    for scale, shift in ((1.0, 1e7), (1e-6, 0.0), (1e6, -3e7)):
        out = tr.triangulate_ml(scale * Z + shift, d, 1e-4)
        # a shift of 1e7 leaves eps * 1e7 = 2e-9 of precision in the coordinates: 1e-5 sigma here
        dev = np.abs((out.x - shift) / scale - base.x) / sd
        assert dev.max() < (1e-5 if shift else 1e-9), dev.max()


# ---------------------------------------------------------------- ML covariance and residuals

def test_ml_covariance_is_the_inverse_normal_matrix_at_the_estimate():
    """cov_x = (A^T W A)^{-1} with A the numeric Jacobian of J_k^T N(X - Z_k) at the estimate
    (J_k fixed at the observed d_k), for noisy data (where it differs from N^{-1} at the truth
    in second order)."""
    rng = np.random.default_rng(23)
    X, Z = _config(rng, 5)
    sig = np.array([1.0, 2.0, 1.0, 3.0, 1.5]) * 1e-2
    d = tr.simulate_directions(X, Z, sig, rng)
    res = tr.triangulate_ml(Z, d, sig)
    J = tr.tangent_basis(d)

    def f(Xv):
        u, _ = tr.directions_to(Xv, Z)
        return (np.einsum("kia,ki->ka", J, u) / sig[:, None]).ravel()

    h = 1e-6
    A = np.stack([(f(res.x + h * e) - f(res.x - h * e)) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(res.cov_x, np.linalg.inv(A.T @ A), rtol=1e-7)
    # the gradient vanishes there, and omega is the sum of the squared whitened residuals
    np.testing.assert_allclose(A.T @ f(res.x), 0, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(res.omega, np.sum(f(res.x) ** 2), rtol=1e-12)
    np.testing.assert_allclose(res.v / sig[:, None], f(res.x).reshape(5, 2), atol=1e-14)
    # differs from N^{-1} at the true point in second order only
    C0 = tr.triangulation_covariance(X, Z, sig)
    assert 1e-5 < np.abs(res.cov_x - C0).max() / np.abs(C0).max() < 0.2


# ---------------------------------------------------------------- DLT

def _svd_dlt(P, x):
    """Reference: right singular vector of the stacked S(x_k) P_k (no normalization)."""
    from pcvnotes.lie import skew
    A = skew(tr.unit(x)) @ P
    A = A.reshape(A.shape[:-3] + (-1, 4))
    h = np.linalg.svd(A)[2][..., -1, :]
    return h[..., :3] / h[..., 3:]


def test_dlt_equals_the_svd_solution_to_second_order():
    rng = np.random.default_rng(24)
    X, Z = _config(rng, 4)
    R = _random_rotations(rng, 4)
    P = tr.projection_matrices(R, Z)
    C = tr.triangulation_covariance(X, Z, 1.0)
    gaps = []
    for sig in (1e-3, 1e-4):
        d = tr.simulate_directions(X, Z, sig, np.random.default_rng(1), size=(400,))
        x = np.einsum("kij,mkj->mki", R, d)
        gap = (tr.triangulate_dlt(P, x) - _svd_dlt(P, x)) / (sig * np.sqrt(np.diag(C)))
        gaps.append(np.sqrt(np.mean(gap**2)))
    # the normalized frame changes the homogeneous constraint only: the gap in units of sigma
    # is first order in sigma (second order in the point)
    assert gaps[0] < 0.05 and 7 < gaps[0] / gaps[1] < 13, gaps


def test_dlt_exact_on_near_parallel_rays_as_accurate_as_svd():
    rng = np.random.default_rng(25)
    for gam in (1e-2, 1e-4, 1e-6):
        Z = np.array([[-0.5, 0, 0], [0.5, 0, 0]]) * gam
        X = rng.normal(size=(200, 3)) * 0.1 + [0, 0, 1.0]
        R = _random_rotations(rng, 2)
        x = np.einsum("kij,nkj->nki", R, tr.directions_to(X, Z)[0])
        P = tr.projection_matrices(R, Z)
        err = np.abs(tr.triangulate_dlt(P, x) - X).max()
        ref = np.abs(_svd_dlt(P, x) - X).max()
        assert err <= 4 * ref + 1e-14, (gam, err, ref)


def test_dlt_with_calibration_and_pixels():
    rng = np.random.default_rng(26)
    X, Z = _config(rng, 3)
    R = _look_at(Z, X)
    cal = np.array([[700.0, 0.3, 300], [0, 710, 250], [0, 0, 1]])
    x = tr.pinhole_project(X, cal, R, Z)
    P = tr.projection_matrices(R, Z, cal)
    np.testing.assert_allclose(tr.triangulate_dlt(P, np.concatenate([x, np.ones((3, 1))], -1)),
                               X, atol=1e-10)
    h = np.concatenate([x, np.ones((3, 1))], -1)
    np.testing.assert_allclose(tr.triangulate_dlt(-P, h), X, atol=1e-10)   # -P: same camera
    with pytest.raises(DegenerateGeometryError, match="in front"):
        tr.triangulate_dlt(P, -h[None])


# ---------------------------------------------------------------- pinhole cameras

def _look_at(Z, X):
    f = tr.unit(X - Z)
    J = tr.tangent_basis(f)
    R = np.stack([J[..., 0], J[..., 1], f], -2)
    R[:, 0] *= np.sign(np.linalg.det(R))[:, None]
    return R


def _pinhole_scene(rng, T=4):
    X, Z = _config(rng, T)
    R = so3_exp(0.05 * rng.normal(size=(T, 3))) @ _look_at(Z, X)
    cal = np.array([[800.0, 0.5, 320], [0, 790, 240], [0, 0, 1]])
    return X, Z, R, cal


def test_pinhole_jacobian_and_covariance():
    rng = np.random.default_rng(27)
    X, Z, R, cal = _pinhole_scene(rng)
    sig = np.array([0.5, 1.0, 0.7, 0.4])

    def f(Xv):
        return (tr.pinhole_project(Xv, cal, R, Z) / sig[:, None]).ravel()

    h = 1e-6
    A = np.stack([(f(X + h * e) - f(X - h * e)) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(tr.pinhole_covariance(X, cal, R, Z, sig), np.linalg.inv(A.T @ A),
                               rtol=1e-7)


def test_pinhole_ml_exact_and_gradient_free():
    rng = np.random.default_rng(28)
    X, Z, R, cal = _pinhole_scene(rng)
    x = tr.pinhole_project(X, cal, R, Z)
    np.testing.assert_allclose(tr.triangulate_pinhole(cal, R, Z, x, 0.5).x, X, atol=1e-10)
    xn = x + 0.5 * rng.normal(size=(20,) + x.shape)
    res = tr.triangulate_pinhole(cal, R, Z, xn, 0.5)
    for i in range(3):                                    # the estimate is a stationary point
        def cost(Xv, xi=xn[i]):
            return np.sum((tr.pinhole_project(Xv, cal, R, Z) - xi) ** 2)
        h = 1e-5 * np.sqrt(np.diag(res.cov_x[i]))
        g = [(cost(res.x[i] + hh * e) - cost(res.x[i] - hh * e)) / (2 * hh)
             for hh, e in zip(h, np.eye(3))]
        assert np.max(np.abs(g) * h) < 1e-9, g
    np.testing.assert_allclose(res.omega, np.sum(res.v**2, axis=(-2, -1)) / 0.25, rtol=1e-12)


def test_pinhole_agrees_with_gtsam():
    pytest.importorskip("gtsam")
    rng = np.random.default_rng(29)
    X, Z, R, cal = _pinhole_scene(rng)
    xn = tr.pinhole_project(X, cal, R, Z) + 0.5 * rng.normal(size=(10, 4, 2))
    ours = tr.triangulate_pinhole(cal, R, Z, xn, 0.5)
    Xg, Cg = tr.gtsam_triangulate_pinhole(cal, R, Z, xn, 0.5, converge=True)
    sd = np.sqrt(np.diagonal(ours.cov_x, axis1=-2, axis2=-1))
    assert np.max(np.abs(Xg - ours.x) / sd) < 1e-8
    np.testing.assert_allclose(Cg, ours.cov_x, rtol=1e-9)


def test_image_and_direction_models_are_related_by_the_calibration():
    """pinhole covariance = direction covariance with the propagated cov_d (exact), and the
    direction Jacobian has singular values cos^2(theta)/f and cos(theta)/f."""
    rng = np.random.default_rng(30)
    X, Z, R, cal0 = _pinhole_scene(rng)
    cal = np.diag([600.0, 600.0, 1.0])
    cal[:2, 2] = [320, 240]
    x = tr.pinhole_project(X, cal, R, Z)
    d, G = tr.image_directions(cal, R, x, jacobian=True)
    np.testing.assert_allclose(d, tr.directions_to(X, Z)[0], atol=1e-14)
    h = 1e-4                                              # G against central differences
    Gn = np.stack([(tr.image_directions(cal, R, x + h * e) - tr.image_directions(cal, R, x - h * e))
                   / (2 * h) for e in np.eye(2)], -1)
    np.testing.assert_allclose(G, Gn, atol=1e-12)
    cos = np.einsum("kij,kj->ki", R, d)[:, 2]
    sv = np.linalg.svd(G, compute_uv=False)
    np.testing.assert_allclose(sv, np.stack([cos, cos**2], -1) / 600, rtol=1e-10)
    cov_d = 0.7**2 * G @ np.swapaxes(G, -1, -2)
    np.testing.assert_allclose(tr.triangulation_covariance(X, Z, cov_d=cov_d),
                               tr.pinhole_covariance(X, cal, R, Z, 0.7), rtol=1e-9)


def test_nadir_model_is_the_pinhole_model_looking_down():
    Zg = tr.grid_centers(3, 0.5, 10.0, M=4, B_Y=0.3)
    X = np.array([0.1, -0.2, 0.3])
    down = np.broadcast_to(np.diag([1.0, -1, -1]), (12, 3, 3))
    np.testing.assert_allclose(tr.nadir_covariance(X, Zg, 2.0, 1e-3),
                               tr.pinhole_covariance(X, np.diag([2.0, 2, 1]), down, Zg, 1e-3),
                               rtol=1e-12)


def test_pinhole_monte_carlo_covariance():
    rng = np.random.default_rng(31)
    X, Z, R, cal = _pinhole_scene(rng)
    x = tr.pinhole_project(X, cal, R, Z)
    xn = x + 0.5 * rng.normal(size=(8000,) + x.shape)
    res = tr.triangulate_pinhole(cal, R, Z, xn, 0.5)
    C = tr.pinhole_covariance(X, cal, R, Z, 0.5)
    assert pst.test_covariance_entries(res.x, C, mean=X).accepted
    assert pst.test_variance_factor(res.sigma0_sq, res.redundancy).accepted


# ---------------------------------------------------------------- correlated directions

def test_matching_model():
    W = tr.matching_weights(5, 1.3, 0.2)
    np.testing.assert_allclose(W @ tr.matching_covariance(5, 1.3, 0.2), np.eye(5), atol=1e-12)
    rng = np.random.default_rng(32)
    e = tr.simulate_matching(5, 1.3, 0.2, rng, size=20000)
    np.testing.assert_allclose(e[..., 1:, :].sum(-2) + e[..., 0, :] - 5 * (e.mean(-2)), 0,
                               atol=1e-12)
    C = np.kron(tr.matching_covariance(5, 1.3, 0.2), np.eye(2))
    # (10.25): with the parallaxes summing to zero the mean is the detection error alone
    assert pst.test_covariance_entries(e[..., :4, :].reshape(-1, 8), C[:8, :8],
                                       mean=np.zeros(8)).accepted
    np.testing.assert_allclose(e.mean(-2).var(0), 1.3**2, rtol=0.05)


def test_correlated_estimator():
    rng = np.random.default_rng(33)
    X, Z = _config(rng, 5)
    d, _ = tr.directions_to(X, Z)
    cov = tr.matching_covariance(5, 1e-2, 1e-3)
    np.testing.assert_allclose(tr.triangulate_correlated(Z, d, cov), X, atol=1e-10)
    dn = tr.simulate_directions(X, Z, 1e-3, rng, size=(3,))
    var = rng.uniform(0.5, 2, 5)
    np.testing.assert_allclose(tr.triangulate_correlated(Z, dn, np.diag(var)),
                               tr.triangulate_midpoint(Z, dn, 1 / var), rtol=1e-12)
    # (10.33) as printed, S(d_k) S(d_l), gives a negative definite normal matrix
    from pcvnotes.lie import skew
    W = np.linalg.inv(cov)
    S = skew(d)
    assert np.all(np.linalg.eigvalsh(np.einsum("kl,kij,ljm->im", W, S, S)) < 0)
    right = np.einsum("kl,kji,ljm->im", W, S, S)
    np.testing.assert_allclose(right, np.linalg.inv(tr.correlated_covariance(X, Z, cov,
                                                                             naive=True)),
                               rtol=1e-9)


def test_correlated_covariance_monte_carlo():
    """Nadir 3x3 grid, matching errors (Z/c)^2 (sigma_x0 = 1e-4, sigma_p = 1e-5): the sandwich
    covariance of (10.34) is accepted, N^{-1} is rejected (the common error is lateral)."""
    rng = np.random.default_rng(34)
    Zg = tr.grid_centers(3, 0.5, 10.0)
    cov = 100.0 * tr.matching_covariance(9, 1e-4, 1e-5)
    d = tr.simulate_correlated_directions(np.zeros(3), Zg, cov, rng, size=6000)
    Xh = tr.triangulate_correlated(Zg, d, cov)
    C = tr.correlated_covariance(np.zeros(3), Zg, cov)
    assert pst.test_covariance_entries(Xh, C, mean=np.zeros(3)).accepted
    assert not pst.test_covariance_entries(
        Xh, tr.correlated_covariance(np.zeros(3), Zg, cov, naive=True), mean=np.zeros(3)).accepted
    # lateral precision is the common error, 10 * 1e-4, whatever the number of images
    np.testing.assert_allclose(np.sqrt(C[0, 0]), 1e-3, rtol=1e-3)


# ---------------------------------------------------------------- note 9 and 10 rules

@pytest.mark.parametrize("M,N", [(2, 3), (4, 1), (5, 7)])
def test_rectangle_rule_is_exact_for_nadir_cameras(M, N):
    Zr = tr.grid_centers(N, 0.4, 12.0, M=M, B_Y=0.7)
    C = tr.nadir_covariance(np.zeros(3), Zr, 1.0, 1e-3)
    np.testing.assert_allclose(np.sqrt(C[2, 2]),
                               tr.rule_depth_rectangle(M, N, 12.0, 1e-3, 0.4, 0.7), rtol=1e-12)
    S = np.sqrt(np.mean(np.sum(Zr[:, :2] ** 2, -1)))
    np.testing.assert_allclose(tr.rule_depth(S, M * N, 12.0, 1e-3),
                               tr.rule_depth_rectangle(M, N, 12.0, 1e-3, 0.4, 0.7), rtol=1e-12)


def test_matching_precision_inverts_the_inverse_depth_rule():
    s = tr.rule_inverse_depth_binocular(0.3, 0.25, 3.0, 1800)
    np.testing.assert_allclose(tr.matching_precision(0.3, s, 3.0, 1800), 0.25, rtol=1e-14)
    np.testing.assert_allclose(s, 3.0 / 1800 * 0.25 / 0.3, rtol=1e-14)
