"""Tests of pcvnotes.motions: Tables 5.1/5.2 of Förstner's note 5 by finite differences, group laws,
Monte Carlo checks (the counterparts of the seed's check_basics_* and check_simulated_*)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from pcvnotes import lie, stats
from pcvnotes import motions as mo
from pcvnotes.errors import (
    ConvergenceError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    MissingDependencyError,
    NonFiniteError,
    NotARotationError,
    ShapeError,
)

REPS = ["s", "zeta"]


def rand_motion(rng, shape=()):
    return lie.motion_matrix(lie.so3_exp(rng.normal(size=shape + (3,))),
                             2 * rng.normal(size=shape + (3,)))


def rand_cov(rng, d=6, scale=1e-2):
    A = rng.normal(size=(d, d)) * scale
    return A @ A.T + np.eye(d) * scale**2 * 0.1


def num_jac(f, n, h=1e-6):
    cols = []
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        cols.append((f(e) - f(-e)) / (2 * h))
    return np.stack(cols, -1)


vec3 = st.lists(st.floats(-2.5, 2.5), min_size=3, max_size=3).map(np.array)
vec3t = st.lists(st.floats(-5, 5), min_size=3, max_size=3).map(np.array)


def motion_from(r, t):
    return lie.motion_matrix(lie.so3_exp(r), t)


# ---- check_basics: every Jacobian of Tables 5.1/5.2 against finite differences of exact ops


@pytest.mark.parametrize("rep", REPS)
def test_switching_jacobian_fd(rep):
    rng = np.random.default_rng(1)
    M = rand_motion(rng)
    other = "s" if rep == "zeta" else "zeta"
    J = num_jac(lambda x: mo.motion_deviation(mo.perturb_motion(M, x, rep), M, other), 6)
    expected = mo.J_s_zeta(M[:3, 3]) if other == "s" else mo.J_zeta_s(M[:3, 3])
    np.testing.assert_allclose(J, expected, atol=1e-8)
    np.testing.assert_allclose(mo.J_s_zeta(M[:3, 3]) @ mo.J_zeta_s(M[:3, 3]), np.eye(6), atol=1e-14)


@pytest.mark.parametrize("rep", REPS)
def test_adjoint_fd(rep):
    rng = np.random.default_rng(2)
    M = rand_motion(rng)
    Mi = lie.motion_inverse(M)
    J = num_jac(lambda x: mo.motion_deviation(M @ mo.perturb_motion(np.eye(4), x, rep) @ Mi,
                                              np.eye(4), rep), 6)
    np.testing.assert_allclose(J, mo.adjoint(M, rep), atol=1e-8)
    # right perturbation = left perturbation with the adjoint twist, (5.75)
    x = 1e-7 * rng.normal(size=6)
    lhs = M @ lie.se3_exp(x)
    rhs = lie.se3_exp(mo.adjoint(M) @ x) @ M
    np.testing.assert_allclose(lhs, rhs, atol=1e-13)


@pytest.mark.parametrize("rep", REPS)
def test_inverse_fd(rep):
    rng = np.random.default_rng(3)
    M = rand_motion(rng)
    Mi = lie.motion_inverse(M)
    J = num_jac(lambda x: mo.motion_deviation(lie.motion_inverse(mo.perturb_motion(M, x, rep)),
                                              Mi, rep), 6)
    np.testing.assert_allclose(J, mo.inverse_jacobian(M, rep), atol=1e-8)


def test_inverse_s_is_minus_inverse_adjoint_and_zeta_is_not():
    rng = np.random.default_rng(4)
    M = rand_motion(rng)
    Ad = mo.adjoint(M)
    np.testing.assert_allclose(mo.inverse_jacobian(M, "s"), -np.linalg.inv(Ad), atol=1e-12)
    assert not np.allclose(mo.inverse_jacobian(M, "zeta"), -np.linalg.inv(Ad), atol=1e-3)
    # (5.74): the printed inverse of the adjoint is right
    R, Z = M[:3, :3], M[:3, 3]
    printed = np.block([[R.T, np.zeros((3, 3))], [R.T @ lie.skew(Z).T, R.T]])
    np.testing.assert_allclose(printed, np.linalg.inv(Ad), atol=1e-12)


@pytest.mark.parametrize("rep", REPS)
def test_concatenation_fd(rep):
    rng = np.random.default_rng(5)
    M1, M2 = rand_motion(rng), rand_motion(rng)
    J1, J2 = mo.concatenation_jacobians(M2, M1, rep)
    F1 = num_jac(lambda x: mo.motion_deviation(M2 @ mo.perturb_motion(M1, x, rep), M2 @ M1, rep), 6)
    F2 = num_jac(lambda x: mo.motion_deviation(mo.perturb_motion(M2, x, rep) @ M1, M2 @ M1, rep), 6)
    np.testing.assert_allclose(F1, J1, atol=1e-8)
    np.testing.assert_allclose(F2, J2, atol=1e-8)


def test_concatenation_zeta_printed_5_8_is_wrong():
    """(5.8) prints -S(R2^T Z1) drho2; (5.102) -S(R2 Z1) drho2 is right."""
    rng = np.random.default_rng(6)
    M1, M2 = rand_motion(rng), rand_motion(rng)
    _, J2 = mo.concatenation_jacobians(M2, M1, "zeta")
    R2, Z1 = M2[:3, :3], M1[:3, 3]
    np.testing.assert_allclose(J2[3:, :3], -lie.skew(R2 @ Z1), atol=1e-12)
    assert not np.allclose(J2[3:, :3], -lie.skew(R2.T @ Z1), atol=1e-3)


@pytest.mark.parametrize("rep", REPS)
def test_relative_fd(rep):
    rng = np.random.default_rng(7)
    M1, M2 = rand_motion(rng), rand_motion(rng)
    M12 = lie.motion_inverse(M1) @ M2
    J1, J2 = mo.relative_jacobians(M1, M2, rep)
    F1 = num_jac(lambda x: mo.motion_deviation(
        lie.motion_inverse(mo.perturb_motion(M1, x, rep)) @ M2, M12, rep), 6)
    F2 = num_jac(lambda x: mo.motion_deviation(
        lie.motion_inverse(M1) @ mo.perturb_motion(M2, x, rep), M12, rep), 6)
    np.testing.assert_allclose(F1, J1, atol=1e-8)
    np.testing.assert_allclose(F2, J2, atol=1e-8)


def test_relative_equals_inverse_then_concatenation():
    rng = np.random.default_rng(8)
    for rep in REPS:
        m1 = mo.UncertainMotion(rand_motion(rng), rand_cov(rng), rep)
        m2 = mo.UncertainMotion(rand_motion(rng), rand_cov(rng), rep)
        a = mo.relative(m1, m2)
        b = mo.concatenate(m1.inverse(), m2)
        np.testing.assert_allclose(a.M, b.M, atol=1e-12)
        np.testing.assert_allclose(a.cov, b.cov, atol=1e-14)


def test_rotation_jacobians_fd():
    rng = np.random.default_rng(9)
    R1, R2 = lie.so3_exp(rng.normal(size=3)), lie.so3_exp(rng.normal(size=3))
    J = num_jac(lambda r: mo.rotation_deviation((lie.so3_exp(r) @ R1).T, R1.T), 3)
    np.testing.assert_allclose(J, mo.rotation_inverse_jacobian(R1), atol=1e-8)
    A, B = mo.rotation_concatenation_jacobians(R2, R1)
    F = num_jac(lambda r: mo.rotation_deviation(R2 @ lie.so3_exp(r) @ R1, R2 @ R1), 3)
    np.testing.assert_allclose(F, A, atol=1e-8)
    np.testing.assert_allclose(B, np.eye(3))
    A, B = mo.rotation_relative_jacobians(R1, R2)
    F = num_jac(lambda r: mo.rotation_deviation((lie.so3_exp(r) @ R1).T @ R2, R1.T @ R2), 3)
    np.testing.assert_allclose(F, A, atol=1e-8)
    np.testing.assert_allclose(B, R1.T, atol=1e-15)


def test_small_motion_zeta():
    rng = np.random.default_rng(10)
    M = rand_motion(rng)
    z = rng.normal(size=6)
    np.testing.assert_allclose(mo.small_motion_zeta(z, M[:3, 3]) @ M,
                               mo.perturb_motion(M, z, "zeta"), atol=1e-12)


# ---- group laws and round trips (hypothesis)


@settings(max_examples=40, deadline=None)
@given(vec3, vec3t, vec3, vec3t)
def test_deviation_inverts_perturbation(r, t, a, b):
    M = motion_from(r, t)
    x = np.concatenate([0.3 * a, b])
    for rep in REPS:
        np.testing.assert_allclose(mo.motion_deviation(mo.perturb_motion(M, x, rep), M, rep), x,
                                   atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(vec3, vec3t, vec3, vec3t)
def test_uncertain_inverse_is_involution(r1, t1, r2, t2):
    rng = np.random.default_rng(0)
    for rep in REPS:
        m = mo.UncertainMotion(motion_from(r1, t1), rand_cov(rng), rep)
        mm = m.inverse().inverse()
        np.testing.assert_allclose(mm.M, m.M, atol=1e-10)
        np.testing.assert_allclose(mm.cov, m.cov, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(vec3, vec3t, vec3, vec3t)
def test_to_round_trip_and_propagation_commutes(r1, t1, r2, t2):
    """Propagating in zeta and converting equals converting and propagating in s."""
    rng = np.random.default_rng(0)
    L = rng.normal(size=(12, 12)) * 1e-2
    S11, S22, C = mo.split_joint_covariance(L @ L.T)
    m1 = mo.UncertainMotion(motion_from(r1, t1), S11, "zeta")
    m2 = mo.UncertainMotion(motion_from(r2, t2), S22, "zeta")
    Cs = mo.J_s_zeta(m1.Z) @ C @ mo.J_s_zeta(m2.Z).T
    np.testing.assert_allclose(m1.to("s").to("zeta").cov, m1.cov, atol=1e-13)
    for z, s in ((mo.concatenate(m2, m1, C, "zeta").to("s"),
                  mo.concatenate(m2.to("s"), m1.to("s"), Cs, "s")),
                 (mo.relative(m1, m2, C, "zeta").to("s"),
                  mo.relative(m1.to("s"), m2.to("s"), Cs, "s"))):
        np.testing.assert_allclose(z.M, s.M, atol=1e-12)
        np.testing.assert_allclose(z.cov, s.cov, atol=1e-11 * (1 + np.abs(s.cov).max()))
    zi = m1.inverse().to("s")
    si = m1.to("s").inverse()
    np.testing.assert_allclose(zi.cov, si.cov, atol=1e-11 * (1 + np.abs(si.cov).max()))


def test_correlated_pair_mixed_representations():
    rng = np.random.default_rng(11)
    L = rng.normal(size=(12, 12)) * 1e-2
    cov = L @ L.T
    M1, M2 = rand_motion(rng), rand_motion(rng)
    S11, S22, S12 = mo.split_joint_covariance(cov)
    np.testing.assert_allclose(mo.joint_covariance(S11, S22, S12), cov)
    z1, z2 = mo.UncertainMotion(M1, S11, "zeta"), mo.UncertainMotion(M2, S22, "zeta")
    ref = mo.relative(z1, z2, S12, "s")
    s1, s2 = z1.to("s"), z2.to("s")
    S12s = mo.J_s_zeta(M1[:3, 3]) @ S12 @ mo.J_s_zeta(M2[:3, 3]).T
    np.testing.assert_allclose(mo.relative(s1, s2, S12s).cov, ref.cov, atol=1e-14)
    # mixed: m1 in s, m2 in zeta
    S12m = mo.J_s_zeta(M1[:3, 3]) @ S12
    np.testing.assert_allclose(mo.relative(s1, z2, S12m, "s").cov, ref.cov, atol=1e-14)
    p1, p2, C = mo.pair_from_joint(M1, M2, cov, "zeta")
    np.testing.assert_allclose(mo.relative(p1, p2, C, "s").cov, ref.cov, atol=1e-14)
    # an impossible cross covariance is rejected
    with pytest.raises(CovarianceError):
        mo.relative(z1, z2, 10 * np.eye(6) + S12)


def test_batched_propagation_matches_single():
    rng = np.random.default_rng(12)
    n = 7
    M1, M2 = rand_motion(rng, (n,)), rand_motion(rng, (n,))
    C1 = np.stack([rand_cov(rng) for _ in range(n)])
    C2 = np.stack([rand_cov(rng) for _ in range(n)])
    for rep in REPS:
        b = mo.concatenate(mo.UncertainMotion(M2, C2, rep), mo.UncertainMotion(M1, C1, rep))
        r = mo.relative(mo.UncertainMotion(M1, C1, rep), mo.UncertainMotion(M2, C2, rep))
        i = mo.UncertainMotion(M1, C1, rep).inverse()
        for k in range(n):
            bk = mo.concatenate(mo.UncertainMotion(M2[k], C2[k], rep),
                                mo.UncertainMotion(M1[k], C1[k], rep))
            rk = mo.relative(mo.UncertainMotion(M1[k], C1[k], rep),
                             mo.UncertainMotion(M2[k], C2[k], rep))
            np.testing.assert_allclose(b.cov[k], bk.cov, atol=1e-15)
            np.testing.assert_allclose(r.cov[k], rk.cov, atol=1e-15)
            np.testing.assert_allclose(i.cov[k],
                                       mo.UncertainMotion(M1[k], C1[k], rep).inverse().cov,
                                       atol=1e-15)


# ---- closed forms against scipy


@settings(max_examples=40, deadline=None)
@given(vec3, vec3t)
def test_closed_form_exp_against_expm(r, t):
    s = np.concatenate([r, t])
    np.testing.assert_allclose(lie.se3_exp(s), expm(lie.se3_hat(s)), atol=1e-11)
    np.testing.assert_allclose(lie.so3_exp(r), expm(lie.skew(r)), atol=1e-12)


@pytest.mark.parametrize("axes", ["xyz", "zyx", "zxz", "xyx", "yzx"])
def test_euler_matrix_and_jacobian(axes):
    rng = np.random.default_rng(13)
    a = rng.uniform(-1.2, 1.2, size=3)
    np.testing.assert_allclose(mo.euler_matrix(a, axes),
                               Rotation.from_euler(axes, a).as_matrix(), atol=1e-14)
    F = num_jac(lambda d: mo.rotation_deviation(mo.euler_matrix(a + d, axes),
                                                mo.euler_matrix(a, axes)), 3)
    J = mo.euler_jacobian(a, axes)
    np.testing.assert_allclose(F, J, atol=1e-8)
    proper = axes[0] == axes[2]
    expected = np.abs(np.sin(a[1])) if proper else np.abs(np.cos(a[1]))
    np.testing.assert_allclose(abs(np.linalg.det(J)), expected, atol=1e-12)
    np.testing.assert_allclose(mo.euler_jacobian_inv(a, axes) @ J, np.eye(3), atol=1e-12)


def test_gimbal_lock_is_reported():
    with pytest.raises(DegenerateGeometryError, match="gimbal lock"):
        mo.euler_jacobian_inv([0.3, np.pi / 2, -0.2], "xyz")
    with pytest.raises(DegenerateGeometryError):
        mo.euler_jacobian_inv([0.3, 0.0, -0.2], "zxz")
    with pytest.raises(ValueError):
        mo.euler_matrix([0, 0, 0], "xxy")


def test_euler_covariance_round_trip():
    a = np.array([0.2, -0.4, 1.0])
    C = np.diag([1e-4, 2e-4, 3e-4])
    q = mo.UncertainRotation.from_euler(a, C, "xyz")
    np.testing.assert_allclose(q.euler_covariance(a, "xyz"), C, atol=1e-16)


# ---- check_simulated: Monte Carlo covariance tests (fixed seeds, alpha = 0.001)


@pytest.mark.parametrize("rep", REPS)
def test_simulated_concatenation_and_relative(rep):
    rng = np.random.default_rng(14)
    M1, M2 = rand_motion(rng), rand_motion(rng)
    L = rng.normal(size=(12, 12)) * 1e-3  # small: the second-order bias stays undetectable
    joint = L @ L.T
    S11, S22, S12 = mo.split_joint_covariance(joint)
    m1, m2 = mo.UncertainMotion(M1, S11, rep), mo.UncertainMotion(M2, S22, rep)
    K = 4000
    x = rng.multivariate_normal(np.zeros(12), joint, size=K)
    A = mo.perturb_motion(M1, x[:, :6], rep)
    B = mo.perturb_motion(M2, x[:, 6:], rep)
    for pred, samples in ((mo.concatenate(m2, m1, S12), B @ A),
                          (mo.relative(m1, m2, S12), lie.motion_inverse(A) @ B),
                          (m1.inverse(), lie.motion_inverse(A))):
        _, dev = mo.empirical_twist_covariance(samples, pred.M, rep)
        assert stats.test_covariance(dev, pred.cov, mean=np.zeros(6)).accepted
        assert stats.test_mean(dev, np.zeros(6), pred.cov).accepted
    # power: ignoring the correlation is detected
    wrong = mo.relative(m1, m2)
    _, dev = mo.empirical_twist_covariance(lie.motion_inverse(A) @ B, wrong.M, rep)
    assert not stats.test_covariance(dev, wrong.cov, mean=np.zeros(6)).accepted


def test_simulated_rotation_concatenation():
    rng = np.random.default_rng(15)
    R1, R2 = lie.so3_exp(rng.normal(size=3)), lie.so3_exp(rng.normal(size=3))
    L = rng.normal(size=(6, 6)) * 5e-3
    joint = L @ L.T
    q1 = mo.UncertainRotation(R1, joint[:3, :3])
    q2 = mo.UncertainRotation(R2, joint[3:, 3:])
    x = rng.multivariate_normal(np.zeros(6), joint, size=4000)
    A, B = mo.perturb_rotation(R1, x[:, :3]), mo.perturb_rotation(R2, x[:, 3:])
    c = mo.concatenate_rotations(q2, q1, joint[:3, 3:])
    r = mo.relative_rotations(q1, q2, joint[:3, 3:])
    for pred, samples in ((c, B @ A), (r, np.swapaxes(A, -1, -2) @ B), (q1.inverse(),
                                                                         np.swapaxes(A, -1, -2))):
        dev = mo.rotation_deviation(samples, pred.R)
        assert stats.test_covariance(dev, pred.cov, mean=np.zeros(3)).accepted


def test_sampling_reproduces_covariance():
    rng = np.random.default_rng(16)
    for rep in REPS:
        m = mo.UncertainMotion(rand_motion(rng), rand_cov(rng, scale=1e-2), rep)
        S = m.sample(5000, rng)
        assert S.shape == (5000, 4, 4)
        C, dev = mo.empirical_twist_covariance(S, m.M, rep)
        assert stats.test_covariance(dev, m.cov, mean=np.zeros(6)).accepted


def test_motivating_example_other_representation_rejected():
    """(5.5): simulate in zeta, read in s: rotation agrees, translation is rejected."""
    rng = np.random.default_rng(17)
    M = lie.motion_matrix(lie.so3_exp([0.4, -0.2, 0.9]), [2.0, -1.0, 3.0])
    m = mo.UncertainMotion(M, np.diag([0.01] * 3 + [0.02] * 3) ** 2, "zeta")
    S = m.sample(2000, rng)
    _, dz = mo.empirical_twist_covariance(S, M, "zeta")
    _, ds = mo.empirical_twist_covariance(S, M, "s")
    np.testing.assert_allclose(dz[:, :3], ds[:, :3], atol=1e-15)
    assert not stats.test_covariance(ds[:, 3:], m.cov[3:, 3:], mean=np.zeros(3)).accepted
    assert stats.test_covariance(ds, m.to("s").cov, mean=np.zeros(6)).accepted


@pytest.mark.parametrize("rep", REPS)
def test_estimate_motion(rep):
    rng = np.random.default_rng(18)
    X = rng.normal(size=(8, 3))
    M = lie.motion_matrix(lie.so3_exp([0.5, 0.2, -1.1]), [1.0, -2.0, 0.5])
    cov = np.diag([0.01, 0.02, 0.015]) ** 2
    K = 1500
    Y = X @ M[:3, :3].T + M[:3, 3] + rng.multivariate_normal(np.zeros(3), cov, size=(K, 8))
    est = mo.estimate_motion(X, Y, cov, rep)
    assert est.redundancy == 18
    assert est.motion.M.shape == (K, 4, 4)
    _, dev = mo.empirical_twist_covariance(est.motion.M, M, rep)
    theo = mo.estimate_motion(X, X @ M[:3, :3].T + M[:3, 3], cov, rep).motion.cov
    assert stats.test_covariance(dev, theo, mean=np.zeros(6)).accepted
    assert stats.test_mean(dev, np.zeros(6), theo).accepted
    assert stats.test_variance_factor(est.sigma0_sq, est.redundancy).accepted
    # normal matrices of (5.146) are related by J_zeta_s
    other = "zeta" if rep == "s" else "s"
    N_o = mo.estimate_motion(X, X @ M[:3, :3].T + M[:3, 3], cov, other).normal_matrix
    N_r = mo.estimate_motion(X, X @ M[:3, :3].T + M[:3, 3], cov, rep).normal_matrix
    J = mo.J_zeta_s(M[:3, 3]) if rep == "s" else mo.J_s_zeta(M[:3, 3])
    np.testing.assert_allclose(N_r, J.T @ N_o @ J, rtol=1e-9, atol=1e-6)


def test_estimate_motion_single_and_closed_form():
    rng = np.random.default_rng(19)
    X = rng.normal(size=(5, 3))
    M = rand_motion(rng)
    Y = X @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(mo.motion_from_points_closed_form(X, Y), M, atol=1e-12)
    est = mo.estimate_motion(X, Y + 1e-3 * rng.normal(size=Y.shape), 1e-6 * np.eye(3))
    assert est.motion.M.shape == (4, 4)
    R_sp, _ = Rotation.align_vectors(Y - Y.mean(0), X - X.mean(0))
    np.testing.assert_allclose(R_sp.as_matrix(), M[:3, :3], atol=5e-3)


def test_bad_input():
    rng = np.random.default_rng(20)
    M = rand_motion(rng)
    with pytest.raises(ValueError):
        mo.UncertainMotion(M, np.eye(6), "t")
    with pytest.raises(CovarianceError):
        mo.UncertainMotion(M, -np.eye(6))
    with pytest.raises(ShapeError):
        mo.UncertainMotion(M, np.eye(5))
    with pytest.raises(NotARotationError):
        mo.UncertainMotion(2 * np.eye(4), np.eye(6))
    X = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]])
    with pytest.raises(DegenerateGeometryError):
        mo.estimate_motion(X, X, np.eye(3))
    with pytest.raises(InsufficientDataError):
        mo.estimate_motion(X[:2], X[:2], np.eye(3))
    with pytest.raises(TypeError):
        mo.UncertainMotion(M, np.eye(6)).sample(3, 42)


def test_ray_pose_covariance_gauge():
    """The free network has a 7-dof datum; the covariance is invariant to the point layout order,
    and the s and zeta versions are related by J_s_zeta per camera."""
    R = np.stack([np.eye(3), np.eye(3)])
    Z = np.array([[0, 0, 3.0], [0, 0, 2.0]])
    ang = np.arange(6) * np.pi / 3
    P = np.stack([0.4 * np.cos(ang), 0.4 * np.sin(ang), 0.15 * (-1.0) ** np.arange(6)], -1)
    Cz, red = mo.ray_pose_covariance(R, Z, P, 1e-4, "zeta")
    Cs, _ = mo.ray_pose_covariance(R, Z, P, 1e-4, "s")
    assert red == 24 - (12 + 18 - 7)
    J = np.zeros((12, 12))
    J[:6, :6], J[6:, 6:] = mo.J_s_zeta(Z[0]), mo.J_s_zeta(Z[1])
    np.testing.assert_allclose(J @ Cz @ J.T, Cs, rtol=1e-6, atol=1e-14)
    Cz2, _ = mo.ray_pose_covariance(R, Z, P[::-1], 1e-4, "zeta")
    np.testing.assert_allclose(Cz2, Cz, rtol=1e-6, atol=1e-14)


def test_batched_sampling_shapes():
    rng = np.random.default_rng(21)
    M = rand_motion(rng, (4,))
    C = np.stack([rand_cov(rng) for _ in range(4)])
    for rep in REPS:
        m = mo.UncertainMotion(M, C, rep)
        x, S = m.sample_twists(3, rng)
        assert x.shape == (3, 4, 6) and S.shape == (3, 4, 4, 4)
        np.testing.assert_allclose(mo.motion_deviation(S, M, rep), x, atol=1e-12)
    q = mo.UncertainRotation(M[:, :3, :3], C[:, :3, :3])
    assert q.sample(5, rng).shape == (5, 4, 3, 3)


def test_bundle_relative_pose_5_149_and_5_150():
    """Fig. 5.1 rebuilt (hexagon of radius 0.3 m): (5.148) and (5.149) are reproduced; (5.150)'s
    -0.4963 only results when the lever-arm term R1^T S(Z2 - Z1) d rho_1 of (5.108) is dropped."""
    R = np.stack([np.eye(3), np.eye(3)])
    Z = np.array([[0, 0, 3.0], [0, 0, 2.0]])
    ang = np.arange(6) * np.pi / 3
    P = np.stack([0.3 * np.cos(ang), 0.3 * np.sin(ang), 0.15 * (-1.0) ** np.arange(6)], -1)
    C, _ = mo.ray_pose_covariance(R, Z, P, 1e-4, "zeta")
    np.testing.assert_allclose(np.sqrt(np.diag(C))[:6].round(4),
                               [0.0141, 0.0141, 0.0004, 0.0425, 0.0425, 0.0121], atol=1e-12)
    m1, m2 = (mo.UncertainMotion.from_rt(R[i], Z[i], C[6 * i:6 * i + 6, 6 * i:6 * i + 6], "zeta")
              for i in range(2))
    rel = mo.relative(m1, m2, C[:6, 6:])
    np.testing.assert_allclose(rel.std.round(4), [0.0014, 0.0014, 0.0005, 0.0028, 0.0028, 0.0045],
                               atol=1e-12)                                            # (5.149)
    assert round(rel.correlation[0, 4], 4) == -0.9972                     # not (5.150)'s -0.4963
    J1, J2 = mo.relative_jacobians(m1.M, m2.M, "zeta")
    J1[3:, :3] = 0
    cov = mo.propagate_pair(J1, J2, m1.cov, m2.cov, C[:6, 6:])
    assert round(cov[0, 4] / np.sqrt(cov[0, 0] * cov[4, 4]), 4) == -0.4963


def test_gtsam_conversion_round_trip_and_exact_left_twist():
    """``from_gtsam`` maps GTSAM's right perturbation to the book's left twist (s = Ad(T) xi)."""
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(41)
    T = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3) * 3)
    A = rng.normal(size=(6, 6))
    C = A @ A.T * 1e-4
    for rep in ("s", "zeta"):
        um = mo.UncertainMotion.from_gtsam(T, C, rep)
        pose, back = um.to_gtsam()
        np.testing.assert_allclose(back, C, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(pose.matrix(), T.matrix(), atol=1e-14)
    # a GTSAM right perturbation read as the book's left twist, exactly (no sampling needed)
    xi = rng.normal(size=6) * 1e-2
    left = lie.se3_log(T.compose(gtsam.Pose3.Expmap(xi)).matrix() @ np.linalg.inv(T.matrix()))
    np.testing.assert_allclose(left, lie.se3_adjoint(T.matrix()) @ xi, atol=1e-14)
    R = gtsam.Rot3.Expmap(rng.normal(size=3))
    ur = mo.UncertainRotation.from_gtsam(R, C[:3, :3])
    np.testing.assert_allclose(ur.to_gtsam()[1], C[:3, :3], rtol=1e-12, atol=1e-18)


# ---- GTSAM conventions (issue 13): round trip, composition, samples, bad input


def _gtsam_pose(gtsam, rng, angle=None):
    r = rng.normal(size=3)
    if angle is not None:
        r = angle * r / np.linalg.norm(r)
    return gtsam.Pose3(gtsam.Rot3.Expmap(r), 3 * rng.normal(size=3))


def test_from_gtsam_zeta_is_the_rotated_body_twist():
    """J_zeta_s(Z) Ad(T) = diag(R, R): GTSAM's (omega, v) is the zeta twist in the body frame,
    exactly for the covariance (no gtsam needed: a 4x4 matrix is accepted)."""
    rng = np.random.default_rng(40)
    M = rand_motion(rng)
    C = rand_cov(rng)
    D = np.zeros((6, 6))
    D[:3, :3] = D[3:, 3:] = M[:3, :3]
    np.testing.assert_allclose(mo.UncertainMotion.from_gtsam(M, C, "zeta").cov, D @ C @ D.T,
                               rtol=1e-12, atol=1e-15)
    A = lie.se3_adjoint(M)
    np.testing.assert_allclose(mo.UncertainMotion.from_gtsam(M, C, "s").cov, A @ C @ A.T,
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mo.J_zeta_s(M[:3, 3]) @ A, D, atol=1e-14)


@settings(max_examples=25, deadline=None)
@given(vec3, vec3t, st.integers(0, 2**31 - 1))
def test_gtsam_round_trip_property(r, t, seed):
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(seed)
    C = rand_cov(rng, scale=1e-2)
    T = gtsam.Pose3(motion_from(r, t))
    for rep in REPS:
        pose, back = mo.UncertainMotion.from_gtsam(T, C, rep).to_gtsam()
        np.testing.assert_allclose(back, C, rtol=1e-9, atol=1e-12 * np.abs(C).max())
        np.testing.assert_allclose(pose.matrix(), T.matrix(), atol=1e-14)
    q = mo.UncertainRotation.from_gtsam(T.rotation(), C[:3, :3])
    np.testing.assert_allclose(q.to_gtsam()[1], C[:3, :3], rtol=1e-9,
                               atol=1e-12 * np.abs(C).max())


def _gtsam_propagated(gtsam, T1, T2, joint, op):
    """GTSAM's own first-order propagation with its Jacobians (right perturbations)."""
    H1, H2 = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    if op == "inverse":
        out = T1.inverse(H1)
        return out, H1 @ joint[:6, :6] @ H1.T
    out = T1.compose(T2, H1, H2) if op == "compose" else T1.between(T2, H1, H2)
    K = np.hstack([H1, H2])
    return out, K @ joint @ K.T


@pytest.mark.parametrize("angle", [None, np.pi - 1e-3])
def test_gtsam_inverse_compose_between_agree(angle):
    """Correlated pairs propagated by pcvnotes in both representations and by GTSAM's
    Jacobians agree to 1e-9 relative after the mapping, also near the half turn."""
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(42)
    for _ in range(5):
        T1, T2 = _gtsam_pose(gtsam, rng, angle), _gtsam_pose(gtsam, rng, angle)
        L = rng.normal(size=(12, 12)) * 1e-2
        joint = L @ L.T
        A1, A2 = lie.se3_adjoint(T1.matrix()), lie.se3_adjoint(T2.matrix())
        for rep in REPS:
            m1 = mo.UncertainMotion.from_gtsam(T1, joint[:6, :6], rep)
            m2 = mo.UncertainMotion.from_gtsam(T2, joint[6:, 6:], rep)
            C12 = A1 @ joint[:6, 6:] @ A2.T                      # Cov(s1, s2)
            if rep == "zeta":
                C12 = mo.J_zeta_s(m1.Z) @ C12 @ mo.J_zeta_s(m2.Z).T
            ours = {"inverse": m1.inverse(),
                    # GTSAM T1 T2: T2 acts first, so it is the book's m1 of concatenate(m2, m1)
                    "compose": mo.concatenate(m1, m2, C12.T),
                    "between": mo.relative(m1, m2, C12)}
            for op, um in ours.items():
                pose, cov_g = _gtsam_propagated(gtsam, T1, T2, joint, op)
                pose_b, cov_b = um.to_gtsam()
                np.testing.assert_allclose(pose_b.matrix(), pose.matrix(), atol=1e-12)
                np.testing.assert_allclose(cov_b, cov_g, rtol=1e-9,
                                           atol=1e-9 * np.abs(cov_g).max(), err_msg=op + rep)


def test_gtsam_samples_read_in_the_books_convention():
    """Sample in GTSAM's convention (T Exp(xi)), read as the book's twists: the covariance is
    from_gtsam's (exactly Gaussian for s), and the adjoint-free reading is rejected."""
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(43)
    T = _gtsam_pose(gtsam, rng)
    C = rand_cov(rng, scale=3e-3)
    xi = stats.sample_gaussian(C, 8000, rng)
    samples = np.stack([T.compose(gtsam.Pose3.Expmap(x)).matrix() for x in xi])
    for rep in REPS:
        _, dev = mo.empirical_twist_covariance(samples, T.matrix(), rep)
        pred = mo.UncertainMotion.from_gtsam(T, C, rep).cov
        assert stats.test_covariance_entries(dev, pred, mean=np.zeros(6)).accepted, rep
        assert not stats.test_covariance_entries(dev, C, mean=np.zeros(6)).accepted, rep
    # the right perturbation of a rotation, (5.217): GTSAM's inverse Jacobian is -R, the
    # book's left one (5.38) is -R^T
    H = np.zeros((6, 6), order="F")
    T.inverse(H)
    R = T.rotation().matrix()
    np.testing.assert_allclose(H[:3, :3], -R, atol=1e-15)
    np.testing.assert_allclose(mo.rotation_inverse_jacobian(R), -R.T)


def test_gtsam_conversions_refuse_bad_input(monkeypatch):
    rng = np.random.default_rng(44)
    M = rand_motion(rng)
    C = rand_cov(rng)
    bad = M.copy()
    bad[3, 0] = 0.5
    with pytest.raises(NotARotationError):
        mo.UncertainMotion.from_gtsam(bad, C)
    with pytest.raises(NotARotationError):
        mo.UncertainMotion.from_gtsam(M * np.r_[1.1, 1.1, 1.1, 1.0][:, None], C)
    with pytest.raises(ShapeError):
        mo.UncertainMotion.from_gtsam(M, np.eye(5))
    with pytest.raises(CovarianceError):
        mo.UncertainMotion.from_gtsam(M, -C)
    with pytest.raises(NotARotationError):
        mo.UncertainRotation.from_gtsam(2 * np.eye(3), np.eye(3))
    import sys
    monkeypatch.setitem(sys.modules, "gtsam", None)   # import gtsam now fails
    with pytest.raises(MissingDependencyError, match="GTSAM"):
        mo.UncertainMotion(M, C).to_gtsam()
    with pytest.raises(MissingDependencyError):
        mo.UncertainRotation(M[:3, :3], C[:3, :3]).to_gtsam()
    # from a 4x4 matrix the conversion needs no GTSAM
    assert mo.UncertainMotion.from_gtsam(M, C, "zeta").representation == "zeta"


# ---- contracts of issue 11 that need more than one call


def test_motions_refuse_non_motions_and_non_rotations():
    rng = np.random.default_rng(45)
    M = rand_motion(rng)
    bad = M.copy()
    bad[3, 0] = 0.5
    for f in (lambda A: mo.UncertainMotion(A, np.eye(6) * 1e-4),
              lambda A: mo.inverse_jacobian(A, "s"),
              lambda A: mo.concatenation_jacobians(A, M, "zeta"),
              lambda A: mo.relative_jacobians(M, A, "zeta"),
              lambda A: mo.perturb_motion(A, np.zeros(6), "s")):
        with pytest.raises(NotARotationError):
            f(bad)
    with pytest.raises(NotARotationError):
        mo.perturb_rotation(2 * np.eye(3), np.zeros(3))
    with pytest.raises(NotARotationError):
        mo.rotation_concatenation_jacobians(np.eye(3), -np.eye(3))
    cov = np.eye(6)
    cov[0, 0] = np.nan
    with pytest.raises(NonFiniteError):
        mo.propagate_pair(np.eye(6), np.eye(6), cov, np.eye(6))
    cross = np.zeros((6, 6))
    cross[2, 3] = np.nan
    m = mo.UncertainMotion(M, np.eye(6))
    for check in (True, False):
        with pytest.raises(NonFiniteError, match="cross_cov"):
            mo.relative(m, m, cross, check=check)


def test_estimate_motion_convergence_error_carries_the_last_iterate():
    rng = np.random.default_rng(46)
    X = rng.normal(size=(6, 3))
    M = rand_motion(rng)
    Y = X @ M[:3, :3].T + M[:3, 3] + 1e-3 * rng.normal(size=(6, 3))
    with pytest.raises(ConvergenceError) as info:
        mo.estimate_motion(X, Y, 1e-6 * np.eye(3), maxiter=0)
    last = info.value.result
    assert isinstance(last, mo.MotionEstimate) and last.iterations == 0
    np.testing.assert_allclose(last.motion.M, mo.motion_from_points_closed_form(
        X, Y), atol=1e-12)
    with pytest.raises(ConvergenceError) as info:
        mo.estimate_motion(X, Y, 1e-6 * np.eye(3), maxiter=1, tol=1e-300)
    assert info.value.result.iterations == 1


@pytest.mark.parametrize("rep", REPS)
def test_estimate_motion_far_from_the_origin(rep):
    """At 3e7 the uncentred s normal matrix was singular; the centred estimate is the same
    motion, and the covariances transform exactly as the twists do."""
    rng = np.random.default_rng(47)
    X = rng.normal(size=(8, 3))
    M = rand_motion(rng)
    cov_Y = np.diag([1.0, 2.0, 1.5]) * 1e-6
    Y = X @ M[:3, :3].T + M[:3, 3] + rng.multivariate_normal(np.zeros(3), cov_Y, size=8)
    ref = mo.estimate_motion(X, Y, cov_Y, rep)
    b = np.array([3e7, -3e7, 1e7])
    far = mo.estimate_motion(X, Y + b, cov_Y, rep)
    np.testing.assert_allclose(far.motion.R, ref.motion.R, atol=1e-8)
    np.testing.assert_allclose(far.motion.Z - b, ref.motion.Z, atol=1e-7)
    J = mo.J_s_zeta(b) if rep == "s" else np.eye(6)     # Y shifted: s moves, zeta does not
    expect = J @ ref.motion.cov @ J.T
    d = np.sqrt(np.diag(expect))
    assert np.all(np.abs(far.motion.cov - expect) <= 1e-6 * np.outer(d, d))
    # X shifted: zeta gets the lever arm S(R a) of the moved reference point
    a = np.array([5.0, -2.0, 1.0])
    shifted = mo.estimate_motion(X + a, Y, cov_Y, rep)
    J = np.eye(6) if rep == "s" else mo.J_s_zeta(ref.motion.R @ a)
    np.testing.assert_allclose(shifted.motion.cov, J @ ref.motion.cov @ J.T, rtol=1e-7,
                               atol=1e-12)
    np.testing.assert_allclose(shifted.sigma0_sq, ref.sigma0_sq, rtol=1e-8)


def test_closed_form_refuses_degenerate_points():
    rng = np.random.default_rng(48)
    X = rng.normal(size=(6, 3))
    line = np.outer(np.arange(6.0), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateGeometryError):
        mo.motion_from_points_closed_form(line, line)
    with pytest.raises(DegenerateGeometryError):
        mo.motion_from_points_closed_form(X, line)       # the rotation about Y's line is free
    with pytest.raises(DegenerateGeometryError):
        mo.motion_from_points_closed_form(X, X, weights=[1, 1, 0, 0, 0, 0])


def test_chunked_batches_equal_single_calls(monkeypatch):
    """Chunk boundaries do not change any result (chunk of 4 against 13 pairs)."""
    rng = np.random.default_rng(49)
    n = 13
    M1, M2 = rand_motion(rng, (n,)), rand_motion(rng, (n,))
    L = rng.normal(size=(n, 12, 12)) * 1e-2
    J = L @ np.swapaxes(L, -1, -2)
    out = {}
    for chunk in (4096, 4):
        monkeypatch.setattr(mo, "_CHUNK", chunk)
        for rep in REPS:
            m1 = mo.UncertainMotion(M1, J[:, :6, :6], rep)
            m2 = mo.UncertainMotion(M2, J[:, 6:, 6:], rep)
            out[chunk, rep] = [mo.relative(m1, m2, J[:, :6, 6:]), mo.concatenate(m2, m1,
                                                                                 J[:, :6, 6:]),
                               m1.inverse(), m1.to("s" if rep == "zeta" else "zeta")]
    for rep in REPS:
        for a, b in zip(out[4096, rep], out[4, rep]):
            np.testing.assert_array_equal(a.M, b.M)
            np.testing.assert_allclose(a.cov, b.cov, rtol=1e-14, atol=1e-18)
    # the joint check finds an impossible pair in the last chunk
    J[-1, :6, 6:] += np.eye(6)
    m1 = mo.UncertainMotion(M1, J[:, :6, :6])
    m2 = mo.UncertainMotion(M2, J[:, 6:, 6:])
    with pytest.raises(CovarianceError):
        mo.relative(m1, m2, J[:, :6, 6:])


@pytest.mark.parametrize("rep", REPS)
def test_design_matrix_is_the_derivative_of_the_moved_points(rep):
    """(5.133)/(5.142): [-S(X_a) | I] is d(M(x) X)/dx by finite differences of the exact
    perturbation, and (5.144) = (5.145) J_zeta_s(Z)."""
    rng = np.random.default_rng(50)
    X = rng.normal(size=(5, 3))
    M = rand_motion(rng)
    A = mo.motion_design_matrix(X, M, rep)
    F = num_jac(lambda x: (X @ mo.perturb_motion(M, x, rep)[:3, :3].T
                           + mo.perturb_motion(M, x, rep)[:3, 3]).ravel(), 6)
    np.testing.assert_allclose(A.reshape(15, 6), F, atol=1e-8)
    np.testing.assert_allclose(mo.motion_design_matrix(X, M, "s"),
                               mo.motion_design_matrix(X, M, "zeta") @ mo.J_zeta_s(M[:3, 3]),
                               atol=1e-12)
