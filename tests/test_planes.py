"""Tests of pcvnotes.planes (notes 6, 7, 8)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import planes as pl
from pcvnotes import stats
from pcvnotes.errors import (
    DegenerateGeometryError,
    InsufficientDataError,
    ShapeError,
)
from pcvnotes.lie import so3_exp

vec3 = st.lists(st.floats(-2, 2, allow_nan=False), min_size=3, max_size=3).map(np.array)


def _plane(r=(0.3, -0.2, 0.5), X0=(1.0, 2.0, 3.0)):
    return pl.CentroidPlane(np.array(X0, float), so3_exp(np.array(r, float)), np.ones(3))


def _random_planes(rng, n):
    N = rng.standard_normal((n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return np.concatenate([N, -rng.uniform(-1, 1, (n, 1))], 1)


# --- note 6 -------------------------------------------------------------------------------------

def test_moments_are_additive_and_fit_is_exact_on_noise_free_points():
    rng = np.random.default_rng(1)
    p = _plane()
    Xt, _ = pl.sample_plane_points(p, 40, (3, 1), 0.0, rng)
    m = pl.plane_moments(Xt)
    m12 = pl.plane_moments(Xt[:15]) + pl.plane_moments(Xt[15:])
    np.testing.assert_allclose(m, m12, rtol=1e-12)
    f = pl.centroid_from_moments(m)
    np.testing.assert_allclose(f.X0, p.X0, atol=1e-12)
    assert abs(abs(f.normal @ p.normal) - 1) < 1e-12
    assert f.eigenvalues[2] < 1e-9
    np.testing.assert_allclose(np.linalg.det(f.Q), 1.0)


def test_theoretical_variances_and_their_monte_carlo():
    rng = np.random.default_rng(2)
    p = _plane()
    sigma = 0.01
    Xt, X = pl.sample_plane_points(p, 25, (3, 1), sigma, rng, size=4000)
    ref = pl.fit_plane_isotropic(Xt, sigma)
    fits = pl.fit_plane_isotropic(X, sigma)
    d = pl.reduced_deviation(ref, fits.X0, fits.normal)
    assert stats.test_covariance(d, ref.cov_reduced, mean=np.zeros(3)).accepted
    # 10 % too small standard deviations are rejected
    assert not stats.test_covariance(d, 0.81 * ref.cov_reduced, mean=np.zeros(3)).accepted
    # estimated variance factor lambda_3 / (I - 3) / sigma^2 follows chi2_{I-3}/(I-3)
    est = pl.fit_plane_isotropic(X, sigma, estimate_variance=True)
    s0 = est.var[:, 0] / fits.var[:, 0]
    assert stats.test_variance_factor(s0, 22).accepted
    assert not stats.test_variance_factor(s0 * 22 / 21, 22).accepted


def test_centroid_homogeneous_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(5):
        Q = so3_exp(rng.standard_normal(3))
        X0 = rng.standard_normal(3) * 3
        var = rng.uniform(0.1, 2, 3)
        var[1:] = np.sort(var[1:])
        C = pl.homogeneous_covariance(X0, Q, var)
        b = pl.centroid_from_homogeneous(2.5 * pl.homogeneous_from_centroid(X0, Q[:, 2]),
                                         6.25 * C)
        np.testing.assert_allclose(b.X0, X0, atol=1e-9)
        np.testing.assert_allclose(b.var, var, rtol=1e-9)
        np.testing.assert_allclose(np.abs(np.einsum("ij,ij->j", b.Q, Q)), 1, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(vec3, vec3, st.floats(0.01, 5))
def test_centroid_jacobian_is_orthonormal_and_cov_blocks(r, X0, s):
    Q = so3_exp(r)
    J = pl.centroid_jacobian(Q)
    np.testing.assert_allclose(J.T @ J, np.eye(3), atol=1e-12)
    var = np.array([s, 2 * s, 3 * s])
    C = pl.centroid_covariance(Q, var)
    np.testing.assert_allclose(C[:3, :3], s * np.outer(Q[:, 2], Q[:, 2]), atol=1e-12)
    np.testing.assert_allclose(C[:3, 3:], 0, atol=1e-14)
    np.testing.assert_allclose(C[3:, 3:] @ Q[:, 2], 0, atol=1e-12)
    # distance variance is minimal at the centroid
    CA = pl.homogeneous_covariance(X0, Q, var)

    def var_dist(X):
        a = np.append(X, 1.0)                                     # distance = A^T [X; 1]
        return a @ CA @ a
    shift = Q[:, 0] * 0.3 + Q[:, 1] * 0.2
    assert var_dist(X0) <= var_dist(X0 + shift) + 1e-12


def test_errors_centroid():
    X = np.c_[np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)]
    with pytest.raises(DegenerateGeometryError):
        pl.fit_plane_isotropic(X)
    with pytest.raises(InsufficientDataError):
        pl.fit_plane_isotropic(np.eye(3)[:2])
    with pytest.raises(InsufficientDataError):
        pl.fit_plane_isotropic(np.eye(3), estimate_variance=True)
    with pytest.raises(ShapeError):
        pl.plane_moments(np.ones((4, 2)))


# --- note 7 -------------------------------------------------------------------------------------

def _correlated_setup(rng, I=20):
    p = _plane()
    Xt, _ = pl.sample_plane_points(p, I, (3, 1), 0.0, rng)
    L = rng.standard_normal((3 * I, 3 * I)) * 0.002
    cov = L @ L.T + 1e-4 * np.eye(3 * I)
    return p, Xt, cov


def test_plane_null_basis():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((50, 4))
    J = pl.plane_null_basis(A)
    An = A / np.linalg.norm(A, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nij,nik->njk", J, J), np.broadcast_to(np.eye(3),
                                                                                 (50, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.einsum("ni,nij->nj", An, J), 0, atol=1e-12)


def test_correlated_plane_fit_covariance_and_variance_factor():
    rng = np.random.default_rng(5)
    p, Xt, cov = _correlated_setup(rng)
    I = Xt.shape[0]
    K = 1500
    noise = (np.linalg.cholesky(cov) @ rng.standard_normal((3 * I, K))).T.reshape(K, I, 3)
    fit = pl.fit_plane_correlated(Xt + noise, cov)
    A_true = p.A / np.linalg.norm(p.A)
    s = np.sign(fit.A @ A_true)
    A = fit.A * s[:, None]
    J = pl.plane_null_basis(A_true)
    d = (A - A_true) @ J
    cov_red = J.T @ fit.cov_A[0] @ J
    assert stats.test_covariance(d, cov_red, mean=np.zeros(3)).accepted
    assert not stats.test_covariance(d, 0.81 * cov_red, mean=np.zeros(3)).accepted
    assert fit.redundancy == I - 3
    assert stats.test_variance_factor(fit.sigma0_sq, I - 3).accepted
    # the printed (7.21) divides by I - 4
    assert not stats.test_variance_factor(fit.sigma0_sq * (I - 3) / (I - 4), I - 3).accepted


def test_multiple_planes_noise_free_and_errors():
    rng = np.random.default_rng(6)
    p1, p2 = _plane(), _plane((1.0, 0.2, -0.3), (0.0, -1.0, 2.0))
    X1, _ = pl.sample_plane_points(p1, 8, (2, 1), 0.0, rng)
    X2, _ = pl.sample_plane_points(p2, 9, (2, 1), 0.0, rng)
    X = np.vstack([X1, X2])
    labels = np.r_[np.zeros(8, int), np.ones(9, int)]
    cov = 1e-4 * np.eye(3 * 17)
    fit = pl.fit_planes_correlated(X + 1e-9 * rng.standard_normal(X.shape), cov, labels)
    for k, p in enumerate((p1, p2)):
        a = p.A / np.linalg.norm(p.A)
        assert abs(abs(fit.A[k] @ a) - 1) < 1e-10
    assert fit.cov_A.shape == (8, 8)
    assert np.linalg.matrix_rank(fit.cov_A, tol=1e-14) == 6
    with pytest.raises(InsufficientDataError):
        pl.fit_planes_correlated(X[:10], cov[:30, :30], np.r_[np.zeros(8, int), 1, 1])


# --- note 8 -------------------------------------------------------------------------------------

@settings(max_examples=25, deadline=None)
@given(vec3, vec3, st.floats(0.3, 3), st.integers(0, 2**31 - 1))
def test_direct_similarities_exact_on_noise_free_data(r, T, lam, seed):
    rng = np.random.default_rng(seed)
    R = so3_exp(r)
    A = _random_planes(rng, 6)
    H = pl.similarity_matrix(R, T, lam)
    Ap = pl.transform_planes(H, A)
    if np.linalg.cond(Ap[:4]) > 1e6 or np.linalg.cond(A[:, :3].T @ A[:, :3]) > 1e6:
        return
    flips = np.where(rng.uniform(size=6) < 0.5, -1.0, 1.0)[:, None]
    for Rr, Tr, lr in (pl.similarity_from_four_planes(A[:4], Ap[:4]),
                       pl.similarity_from_planes_one_step(A, Ap * flips),
                       pl.similarity_from_planes_two_step(A, Ap * flips),
                       pl.similarity_from_planes_two_step(A, Ap, consistent=True)):
        np.testing.assert_allclose(Rr, R, atol=1e-6)
        np.testing.assert_allclose(Tr, T, atol=1e-5 * (1 + np.abs(T).max()))
        np.testing.assert_allclose(lr, lam, rtol=1e-6)


def test_motion_from_three_planes_and_printed_order():
    rng = np.random.default_rng(7)
    R, T = so3_exp(np.array([0.3, -0.5, 0.8])), np.array([1.0, 2.0, -0.5])
    A = _random_planes(rng, 3)
    Ap = pl.transform_planes(pl.similarity_matrix(R, T), A)
    Rr, Tr = pl.motion_from_three_planes(A, Ap)
    np.testing.assert_allclose(Rr, R, atol=1e-12)
    np.testing.assert_allclose(Tr, T, atol=1e-12)
    B, Bp = A[:, :3].T, Ap[:, :3].T
    assert not np.allclose(np.linalg.inv(B) @ Bp, R, atol=1e-3)   # printed (8.9)


def test_pi_bar_and_sign_free_rotation_is_proper():
    rng = np.random.default_rng(8)
    A = _random_planes(rng, 1)[0]
    np.testing.assert_allclose(pl.plane_pi_bar(A) @ (-3 * A), 0, atol=1e-14)
    B = _random_planes(rng, 1)[0]
    assert np.linalg.norm(pl.plane_pi_bar(A) @ B) > 1e-3
    N = _random_planes(rng, 5)[:, :3]
    M = np.diag([1.0, 1, -1])                                     # a reflection
    Rr = pl.rotation_from_normals_sign_free(N, N @ M.T)
    np.testing.assert_allclose(np.linalg.det(Rr), 1.0)
    Rc = pl.rotation_from_normals(N, N @ M.T, proper=False)
    np.testing.assert_allclose(Rc, M, atol=1e-12)


def test_degenerate_plane_configurations():
    N = np.array([[0, 0, 1.0]] * 4)
    A = np.c_[N, -np.arange(4.0)]
    with pytest.raises(DegenerateGeometryError):
        pl.similarity_from_planes_one_step(A, A)
    with pytest.raises(InsufficientDataError):
        pl.similarity_from_planes_one_step(A[:3], A[:3])
    with pytest.raises(DegenerateGeometryError):
        pl.motion_from_three_planes(A[:3], A[:3])


def test_two_step_is_unbiased_to_first_order_under_noise():
    rng = np.random.default_rng(9)
    R, T, lam = so3_exp(np.array([0.2, 0.4, -0.1])), np.array([0.3, -0.2, 0.1]), 1.2
    A = _random_planes(rng, 8)
    Ap = pl.transform_planes(pl.similarity_matrix(R, T, lam), A)
    K = 2000
    noisy = Ap + 1e-4 * rng.standard_normal((K, 8, 4))
    Rr, Tr, lr = pl.similarity_from_planes_two_step(A, noisy)
    # Hotelling-type mean test of (T, lambda) at alpha = 0.001 against the sample covariance
    est = np.c_[Tr, lr]
    assert stats.test_mean(est, np.r_[T, lam], np.cov(est.T), alpha=0.001).accepted
    # power: a bias of five standard errors of the mean in every component is rejected
    bias = 5 * est.std(0) / np.sqrt(K)
    assert not stats.test_mean(est, np.r_[T, lam] + bias, np.cov(est.T), alpha=0.001).accepted


# --- mean plane and optimal motion (note 6, Sects. 6.4.3 and 6.5) ------------------------------

def _frames(rng, n):
    N = rng.standard_normal((n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    q1 = np.cross(N, [0.3, 0.5, 0.8])
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    return np.stack([q1, np.cross(N, q1), N], -1)


def test_mean_plane_exact_and_monte_carlo():
    rng = np.random.default_rng(10)
    p = _plane()
    I = 5
    uv = rng.uniform(-2, 2, (I, 2))
    X0 = p.X0 + uv @ p.Q[:, :2].T
    Q = np.broadcast_to(p.Q, (I, 3, 3))
    var = np.tile([1e-4, 1e-4, 4e-4], (I, 1))
    m0, r0 = pl.mean_plane(X0, Q, var)
    assert abs(abs(m0.normal @ p.normal) - 1) < 1e-12 and r0.redundancy == 3 * I - 3
    K = 1500
    e = rng.standard_normal((K, I, 3)) * np.sqrt(var)
    Xo, Qo = pl.perturb_centroid_planes(X0, Q, e)
    m, r = pl.mean_plane(Xo, Qo, var)
    d = pl.reduced_deviation(m0, m.X0, m.normal)
    assert stats.test_covariance(d, m0.cov_reduced, mean=np.zeros(3)).accepted
    assert stats.test_variance_factor(r.sigma0_sq, r.redundancy).accepted


def test_motion_from_planes_exact_sign_free_and_monte_carlo():
    rng = np.random.default_rng(11)
    I = 5
    Q = _frames(rng, I)
    X0 = rng.uniform(-2, 2, (I, 3))
    R, T = so3_exp(np.array([0.3, -0.4, 0.5])), np.array([1.0, 2.0, -1.0])
    var = np.tile([1e-4, 4e-6, 1.6e-5], (I, 1))
    Qp = R @ Q
    Qp_flipped = Qp * np.array([1.0, -1.0, -1.0])                 # opposite normal, same plane
    Rh, Th, res = pl.motion_from_planes(X0, Q, var, X0 @ R.T + T, Qp_flipped, var)
    np.testing.assert_allclose(Rh, R, atol=1e-10)
    np.testing.assert_allclose(Th, T, atol=1e-10)
    K = 800
    a, Qa = pl.perturb_centroid_planes(X0, Q, rng.standard_normal((K, I, 3)) * np.sqrt(var))
    b, Qb = pl.perturb_centroid_planes(X0 @ R.T + T, Qp,
                                       rng.standard_normal((K, I, 3)) * np.sqrt(var))
    Rk, Tk, rk = pl.motion_from_planes(a, Qa, var, b, Qb, var)
    from pcvnotes.lie import so3_log
    d = np.concatenate([so3_log(Rk @ R.T), Tk - T], -1)
    assert stats.test_covariance(d, res.cov_x, mean=np.zeros(6)).accepted
    assert not stats.test_covariance(d, 0.81 * res.cov_x, mean=np.zeros(6)).accepted
    with pytest.raises(InsufficientDataError):
        pl.motion_from_planes(X0[:2], Q[:2], var[:2], X0[:2], Q[:2], var[:2])


def test_mean_plane_algebraic_exact_and_sandwich():
    rng = np.random.default_rng(12)
    p = _plane()
    I = 6
    X0 = p.X0 + rng.uniform(-2, 2, (I, 2)) @ p.Q[:, :2].T
    Q = np.broadcast_to(p.Q, (I, 3, 3))
    var = np.tile([1e-4, 1e-4, 4e-4], (I, 1))
    A = pl.homogeneous_from_centroid(X0, Q[..., :, 2])
    Am, Cm = pl.mean_plane_algebraic(-2 * A, 4 * pl.homogeneous_covariance(X0, Q, var))
    At = p.A
    assert abs(abs(Am @ At) / (np.linalg.norm(Am) * np.linalg.norm(At)) - 1) < 1e-12
    K = 2000
    Xo, Qo = pl.perturb_centroid_planes(X0, Q, rng.standard_normal((K, I, 3)) * np.sqrt(var))
    Ak, _ = pl.mean_plane_algebraic(pl.homogeneous_from_centroid(Xo, Qo[..., :, 2]),
                                    pl.homogeneous_covariance(Xo, Qo, var))
    Jt = np.zeros((4, 3))
    Jt[:3, :2] = np.linalg.svd(At[None, :3])[2][1:].T
    Jt[3, 2] = 1.0
    s = np.sign(Am[:3] @ At[:3])
    d = (Ak * np.sign(Ak[:, :3] @ At[:3])[:, None] - s * Am) @ Jt
    assert stats.test_covariance(d, Jt.T @ Cm @ Jt, mean=np.zeros(3)).accepted
    with pytest.raises(DegenerateGeometryError):
        pl.mean_plane_algebraic(np.c_[A[:, :3], np.zeros(I)], np.eye(4) * np.ones((I, 1, 1)))


@settings(max_examples=40, deadline=None)
@given(vec3, vec3, st.floats(1e-3, 1.0), st.floats(1e-3, 1.0), st.floats(1e-3, 1.0),
       st.floats(0.2, 5.0))
def test_property_centroid_homogeneous_round_trip(r, X0, v1, v2, v3, scale):
    Q = so3_exp(r)
    var = np.array([v1, min(v2, v3), max(v2, v3)])
    if var[2] / var[1] - 1 < 1e-6:                       # q1, q2 undetermined for equal tilts
        return
    C = pl.homogeneous_covariance(X0, Q, var)
    b = pl.centroid_from_homogeneous(-scale * pl.homogeneous_from_centroid(X0, Q[:, 2]),
                                     scale**2 * C)
    np.testing.assert_allclose(b.X0, X0, atol=1e-8 * (1 + np.abs(X0).max()))
    np.testing.assert_allclose(b.var, var, rtol=1e-6)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->j", b.Q, Q)), 1, atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(b.Q), 1.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), vec3, vec3)
def test_property_plane_fit_is_equivariant_under_motion(seed, r, T):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((10, 3)) * [2.0, 1.0, 0.05]
    R = so3_exp(r)
    f = pl.fit_plane_isotropic(X)
    g = pl.fit_plane_isotropic(X @ R.T + T)
    np.testing.assert_allclose(g.X0, R @ f.X0 + T, atol=1e-9)
    np.testing.assert_allclose(g.var, f.var, rtol=1e-8)
    assert abs(abs(g.normal @ (R @ f.normal)) - 1) < 1e-9
