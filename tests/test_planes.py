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
    InvalidValueError,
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
    # the canonical frame makes the mean independent of the origin, also through the origin
    C = pl.homogeneous_covariance(X0, Q, var)
    t = np.array([1.0, 2.0, 3.0])
    A0 = pl.homogeneous_from_centroid(X0 - p.X0, Q[..., :, 2])         # mean plane through 0
    A1 = pl.homogeneous_from_centroid(X0 - p.X0 + t, Q[..., :, 2])
    Ak0, _ = pl.mean_plane_algebraic(pl.homogeneous_from_centroid(Xo[0] - p.X0, Qo[0, :, :, 2]),
                                     pl.homogeneous_covariance(Xo[0] - p.X0, Qo[0], var))
    Ak1, _ = pl.mean_plane_algebraic(pl.homogeneous_from_centroid(Xo[0] - p.X0 + t,
                                                                  Qo[0, :, :, 2]),
                                     pl.homogeneous_covariance(Xo[0] - p.X0 + t, Qo[0], var))
    np.testing.assert_allclose(Ak1[:3], Ak0[:3], atol=1e-12)
    np.testing.assert_allclose(Ak1[3], Ak0[3] - Ak0[:3] @ t, atol=1e-12)
    assert np.all(np.isfinite(pl.mean_plane_algebraic(A0, C)[1])) and A1.shape == A0.shape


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



# --- weights, invariance, direct motion, insertion test, analytic two-step covariance -----------

def _noisy_pairs(rng, I=7, noise=1e-2):
    R, T, lam = so3_exp(np.array([0.3, -0.2, 0.6])), np.array([0.5, -1.0, 2.0]), 1.4
    A = _random_planes(rng, I)
    Ap = pl.transform_planes(pl.similarity_matrix(R, T, lam), A)
    return A + noise * rng.standard_normal(A.shape), Ap + noise * rng.standard_normal(A.shape)


def test_weights_act_linearly_like_repeated_pairs():
    """A weight of 3 on a pair equals the pair taken three times with weight 1, exactly: the
    weights enter (8.22)/(8.26)/(8.33) linearly in the normal equations, not squared or
    inverted (noisy data, so the weights matter)."""
    rng = np.random.default_rng(21)
    A, Ap = _noisy_pairs(rng)
    w = np.array([3.0, 1, 1, 1, 1, 1, 1])
    rep = np.r_[0, 0, 0, 1:7]
    N, Np = A[:, :3], Ap[:, :3]
    for fn in (pl.rotation_from_normals, pl.rotation_from_normals_sign_free):
        np.testing.assert_allclose(fn(N, Np, w), fn(N[rep], Np[rep]), atol=1e-12)
        assert not np.allclose(fn(N, Np, w), fn(N, Np), atol=1e-6)      # the weights matter
    R = pl.rotation_from_normals_sign_free(N, Np)
    Apo = pl.orient_plane_pairs(A, Ap, R)
    Tw, lw = pl.translation_scale_from_planes(A, Apo, R, w)
    Tr, lr = pl.translation_scale_from_planes(A[rep], Apo[rep], R)
    np.testing.assert_allclose(Tw, Tr, atol=1e-12)
    np.testing.assert_allclose(lw, lr, atol=1e-12)
    assert not np.allclose(Tw, pl.translation_scale_from_planes(A, Apo, R)[0], atol=1e-6)


def test_weighted_sign_free_rotation_precision_monte_carlo():
    """The inverse-variance weighted sign-free rotation has the analytic first-order covariance
    of two_step_covariance; 8000 samples, entrywise test, alpha = 0.001."""
    rng = np.random.default_rng(22)
    X0, Q, var, X0p, Qp, R, T, lam = _similarity_scene(rng)
    wr = 1 / (var[:, 1] + var[:, 2])
    wd = 1 / (2 * var[:, 0])
    C = pl.two_step_covariance(X0, Q, var, X0p, Qp, var, R, T, lam, wr, wd)
    K = 8000
    a, Qa = pl.perturb_centroid_planes(X0, Q, rng.standard_normal((K, 6, 3)) * np.sqrt(var))
    b, Qb = pl.perturb_centroid_planes(X0p, Qp, rng.standard_normal((K, 6, 3)) * np.sqrt(var))
    A1 = pl.homogeneous_from_centroid(a, Qa[..., :, 2])
    A2 = pl.homogeneous_from_centroid(b, Qb[..., :, 2])
    Rk, Tk, lk = pl.similarity_from_planes_two_step(A1, A2, weights_rot=wr, weights_dist=wd)
    from pcvnotes.lie import so3_log
    d = np.c_[so3_log(Rk @ R.T), Tk, lk]
    res = stats.test_covariance_entries(d, C, mean=np.r_[np.zeros(3), T, lam])
    assert res.accepted, res
    assert stats.power(res).min >= 0.9


def _similarity_scene(rng):
    R, T, lam = so3_exp(np.array([0.3, -0.5, 0.4])), np.array([2.0, -1.0, 0.5]), 1.3
    N = np.array([[1, 0, 0.1], [0, 1, 0.05], [0, 0.1, 1], [-0.7, 0, 0.7], [0.6, 0.8, 0.1],
                  [0.1, -0.6, 0.8]], float)
    Q = _frames_for(N)
    X0 = rng.uniform(-1.5, 1.5, (6, 3))
    var = np.tile([5e-3**2, 2e-3**2, 4e-3**2], (6, 1)) * np.array([1, 4, 0.25, 9, 1, 0.5])[:, None]
    return X0, Q, var, lam * X0 @ R.T + T, R @ Q, R, T, lam


def _frames_for(N):
    N = N / np.linalg.norm(N, axis=1, keepdims=True)
    q1 = np.cross(N, [0.3, 0.5, 0.8])
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    return np.stack([q1, np.cross(N, q1), N], -1)


def test_two_step_covariance_equals_numerical_propagation():
    rng = np.random.default_rng(23)
    X0, Q, var, X0p, Qp, R, T, lam = _similarity_scene(rng)
    wr, wd = 1 / (var[:, 1] + var[:, 2]), 1 / (2 * var[:, 0])
    from pcvnotes.lie import so3_log

    def f(e):
        a, Qa = pl.perturb_centroid_planes(X0, Q, e[:18].reshape(6, 3))
        b, Qb = pl.perturb_centroid_planes(X0p, Qp, e[18:].reshape(6, 3))
        Rk, Tk, lk = pl.similarity_from_planes_two_step(
            pl.homogeneous_from_centroid(a, Qa[:, :, 2]),
            pl.homogeneous_from_centroid(b, Qb[:, :, 2]), weights_rot=wr, weights_dist=wd)
        return np.r_[so3_log(Rk @ R.T), Tk, lk]
    h = 1e-7
    J = np.array([(f(h * e) - f(-h * e)) / (2 * h) for e in np.eye(36)]).T
    C_num = J @ np.diag(np.r_[var.ravel(), var.ravel()]) @ J.T
    C = pl.two_step_covariance(X0, Q, var, X0p, Qp, var, R, T, lam, wr, wd)
    np.testing.assert_allclose(C, C_num, atol=1e-6 * np.abs(C).max())


def test_invariance_to_origin_and_unit():
    rng = np.random.default_rng(24)
    P = np.c_[rng.uniform(-1, 1, (20, 2)), 1e-2 * rng.standard_normal(20)]
    f0 = pl.fit_plane_isotropic(P)
    for t in (1e7, -1e8):
        f = pl.fit_plane_isotropic(P + t)
        assert abs(abs(f.normal @ f0.normal) - 1) < 1e-14
        np.testing.assert_allclose(f.X0 - t, f0.X0, atol=1e-14 * abs(t))
        np.testing.assert_allclose(f.var, f0.var, rtol=1e-6)
    with pytest.raises(DegenerateGeometryError):          # moments about a distant origin
        pl.centroid_from_moments(pl.plane_moments(P + 1e8))
    o = np.full(3, 1e8)
    f = pl.centroid_from_moments(pl.plane_moments(P + 1e8, origin=o), origin=o)
    np.testing.assert_allclose(f.X0 - 1e8, f0.X0, atol=1e-6)
    A, Ap = _noisy_pairs(rng, noise=1e-3)
    t, tp = np.array([1e7, -2e7, 3e6]), np.array([-5e6, 1e7, 2e7])

    def moved(A, t, k=1.0):
        return np.c_[A[:, :3], k * (A[:, 3] - A[:, :3] @ t)]
    for fn in (pl.similarity_from_planes_one_step, pl.similarity_from_planes_two_step,
               lambda a, b: pl.similarity_from_four_planes(a[:4], b[:4])):
        R0, T0, l0 = fn(A, Ap)
        R1, T1, l1 = fn(moved(A, t), moved(Ap, tp))
        np.testing.assert_allclose(R1, R0, atol=1e-7)
        np.testing.assert_allclose(T1 - tp + l1 * R1 @ t, T0, atol=1e-15 * 3e7)
        np.testing.assert_allclose(l1, l0, rtol=1e-7)
        for k in (1e-6, 1e6):
            R2, T2, l2 = fn(moved(A, 0 * t, k), moved(Ap, 0 * t, k))
            np.testing.assert_allclose(R2, R0, atol=1e-12)
            np.testing.assert_allclose(T2 / k, T0, atol=1e-12)
            np.testing.assert_allclose(l2, l0, rtol=1e-12)


def test_degenerate_normals_are_refused():
    N = np.array([[0, 0, 1.0]] * 4) + 1e-14
    with pytest.raises(DegenerateGeometryError):
        pl.rotation_from_normals(N, N)
    N2 = np.array([[1.0, 0, 0], [0, 1, 0], [1, 1, 0]])
    pl.rotation_from_normals(N2, N2)                     # two directions: proper rotation fine
    with pytest.raises(DegenerateGeometryError):
        pl.rotation_from_normals(N2, N2, proper=False)   # the reflection is not determined
    with pytest.raises(InvalidValueError):
        pl.fit_planes_correlated(np.ones((6, 3)), np.eye(18), labels=[0, 0, 0, .5, .5, .5])


def test_direct_motion_from_planes_exact_and_sign_free():
    rng = np.random.default_rng(25)
    R, T = so3_exp(np.array([0.3, -0.4, 0.5])), np.array([1.0, 2.0, -1.0])
    Q = _frames(rng, 5)
    X0 = rng.uniform(-2, 2, (5, 3))
    X0p, Np = X0 @ R.T + T, Q[..., :, 2] @ R.T
    # any point of the plane will do for the translation (6.155): move along the planes
    X0p = X0p + np.cross(Np, rng.standard_normal((5, 3)))
    for consistent, flips in ((True, 1.0), (False, np.array([1, -1, 1, -1, -1.0])[:, None])):
        Rh, Th = pl.motion_from_planes_direct(X0, Q[..., :, 2], X0p, Np * flips,
                                              consistent=consistent)
        np.testing.assert_allclose(Rh, R, atol=1e-12)
        np.testing.assert_allclose(Th, T, atol=1e-12)


def test_patch_insertion_statistic_is_chi2_3():
    import scipy.stats as sst
    rng = np.random.default_rng(26)
    p = _plane()
    X1, _ = pl.sample_plane_points(p, 30, (3, 1), 0.0, rng)
    X2 = p.X0 + 2.5 * p.Q[:, 0] + rng.uniform(-1, 1, (15, 2)) @ p.Q[:, :2].T
    K, s = 3000, 0.01
    mean = pl.fit_plane_isotropic(X1 + s * rng.standard_normal((K, 30, 3)), s)
    patch = pl.fit_plane_isotropic(X2 + s * rng.standard_normal((K, 15, 3)), s)
    T, pv = pl.patch_insertion_test(patch, mean)
    res = stats.test_distribution(T, sst.chi2(3).cdf)
    assert res.accepted, res
    assert not stats.test_distribution(T, sst.chi2(2).cdf).accepted
    assert np.allclose(pv, sst.chi2(3).sf(T))
    tilted = pl.CentroidPlane(patch.X0, so3_exp(np.array([0.0, 0.05, 0.0])) @ patch.Q,
                              patch.var)
    assert np.mean(pl.patch_insertion_test(tilted, mean)[1] < 1e-3) > 0.99



def test_algebraic_mean_sandwich_equals_numerical_propagation():
    """The sandwich (6.113)-(6.119) is the first-order covariance of the algebraic mean: it
    equals the propagation through a numerical Jacobian of the estimator itself."""
    rng = np.random.default_rng(27)
    p = _plane()
    I = 5
    X0 = p.X0 + rng.uniform(-2, 2, (I, 2)) @ p.Q[:, :2].T
    Q = p.Q @ so3_exp(np.c_[np.zeros((I, 2)), rng.uniform(-3, 3, I)])   # same plane, own axes
    var = np.tile([1e-4, 1e-4, 4e-4], (I, 1)) * rng.uniform(0.5, 2, (I, 1))

    def mean_of(e):
        Xo, Qo = pl.perturb_centroid_planes(X0, Q, e.reshape(I, 3))
        A, _ = pl.mean_plane_algebraic(pl.homogeneous_from_centroid(Xo, Qo[:, :, 2]),
                                       pl.homogeneous_covariance(Xo, Qo, var))
        return A
    A0 = mean_of(np.zeros(3 * I))
    _, C = pl.mean_plane_algebraic(pl.homogeneous_from_centroid(X0, Q[:, :, 2]),
                                   pl.homogeneous_covariance(X0, Q, var))
    h = 1e-6
    J = np.array([(mean_of(h * e) - mean_of(-h * e)) / (2 * h) for e in np.eye(3 * I)]).T
    np.testing.assert_allclose(J @ np.diag(var.ravel()) @ J.T, C, atol=1e-6 * np.abs(C).max())
    assert np.linalg.matrix_rank(C, tol=1e-9 * np.abs(C).max()) == 3 and A0.shape == (4,)


def test_two_step_consistent_reproduces_a_reflection_only_without_properness():
    rng = np.random.default_rng(28)
    A = _random_planes(rng, 6)
    M = np.diag([1.0, 1.0, -1.0]) @ so3_exp(np.array([0.2, 0.1, -0.3]))
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = M, [0.5, 0.2, -0.1]
    Ap = pl.transform_planes(H, A)
    R, T, lam = pl.similarity_from_planes_two_step(A, Ap, consistent=True, proper=False)
    np.testing.assert_allclose(R, M, atol=1e-10)
    np.testing.assert_allclose(T, H[:3, 3], atol=1e-10)
    R2, _, _ = pl.similarity_from_planes_two_step(A, Ap, consistent=True)
    assert np.linalg.det(R2) > 0
