"""Unit and property tests of pcvnotes.lie: closed forms against expm, round trips, group laws,
and the behaviour at angle 0 and pi."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm, logm

from pcvnotes import NonFiniteError, NotARotationError, ShapeError, SingularMatrixError, lie

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
vec3 = arrays(float, 3, elements=st.floats(-3, 3))
twist = arrays(float, 6, elements=st.floats(-3, 3))


def rotvec_with_angle(rng, angles):
    axis = rng.normal(size=(len(angles), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return np.asarray(angles)[:, None] * axis


ANGLES = [0.0, 1e-12, 1e-8, 1e-5, 1e-3, 0.00999, 0.01, 0.01001, 0.3, 1.0, 2.0, 3.0,
          np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9, np.pi]


def test_skew_is_cross_product():
    rng = np.random.default_rng(0)
    v, w = rng.normal(size=(2, 10, 3))
    assert np.allclose(lie.skew(v) @ w[..., None], np.cross(v, w)[..., None])
    assert np.allclose(lie.vee(lie.skew(v)), v)
    assert np.allclose(lie.skew(v), -np.swapaxes(lie.skew(v), -1, -2))


def test_exp_matches_expm_at_all_angles():
    r = rotvec_with_angle(np.random.default_rng(1), ANGLES)
    R = lie.so3_exp(r)
    for ri, Ri in zip(r, R):
        assert np.abs(Ri - expm(lie.skew(ri))).max() < 1e-14


def test_log_inverts_exp_near_zero_and_pi():
    r = rotvec_with_angle(np.random.default_rng(2), ANGLES)
    R = lie.so3_exp(r)
    back = lie.so3_log(R)
    assert np.abs(lie.so3_exp(back) - R).max() < 1e-14
    # below pi the rotation vector itself is recovered, to relative precision
    below = np.array(ANGLES) < np.pi - 1e-7
    err = np.linalg.norm(back[below] - r[below], axis=1)
    assert np.all(err <= 1e-14 * np.maximum(1, np.linalg.norm(r[below], axis=1)) + 1e-15)
    assert np.allclose(np.linalg.norm(back, axis=1), ANGLES, atol=1e-12, rtol=0)


def test_log_at_exactly_pi_is_a_half_turn():
    for axis in np.eye(3):
        R = lie.so3_exp(np.pi * axis)
        r = lie.so3_log(R)
        assert np.isclose(np.linalg.norm(r), np.pi)
        assert np.allclose(np.abs(r), np.pi * axis)


def test_left_jacobian_is_derivative_of_exp():
    """V(r) = sum_k S(r)^k/(k+1)!, i.e. the integral of R(s r) over s in [0, 1]."""
    rng = np.random.default_rng(3)
    r = rotvec_with_angle(rng, [1e-6, 0.5, 2.0, 3.1])
    s = np.linspace(0, 1, 2001)
    for ri in r:
        Rs = lie.so3_exp(s[:, None] * ri)
        integral = np.trapezoid(Rs, s, axis=0)
        assert np.abs(lie.so3_left_jacobian(ri) - integral).max() < 1e-6


def test_left_jacobian_inverse():
    r = rotvec_with_angle(np.random.default_rng(4), ANGLES)
    prod = lie.so3_left_jacobian(r) @ lie.so3_left_jacobian_inv(r)
    assert np.abs(prod - np.eye(3)).max() < 1e-13
    with pytest.raises(SingularMatrixError):
        lie.so3_left_jacobian_inv([2 * np.pi, 0, 0])


def test_se3_exp_matches_expm_and_log_inverts():
    rng = np.random.default_rng(5)
    s = rng.normal(size=(50, 6))
    M = lie.se3_exp(s)
    for si, Mi in zip(s, M):
        assert np.abs(Mi - expm(lie.se3_hat(si))).max() < 1e-12
    small = s[np.linalg.norm(s[:, :3], axis=1) < np.pi]
    assert np.abs(lie.se3_log(lie.se3_exp(small)) - small).max() < 1e-12
    assert np.allclose(lie.se3_vee(lie.se3_hat(s)), s)


def test_se3_log_matches_logm():
    rng = np.random.default_rng(6)
    s = rng.normal(size=(10, 6)) * 0.7
    for si in s:
        assert np.allclose(lie.se3_hat(lie.se3_log(lie.se3_exp(si))),
                           logm(lie.se3_exp(si)).real, atol=1e-10)


def test_adjoint_conjugates_twists():
    rng = np.random.default_rng(7)
    M = lie.se3_exp(rng.normal(size=(20, 6)))
    s = rng.normal(size=(20, 6))
    lhs = M @ lie.se3_hat(s) @ lie.motion_inverse(M)
    rhs = lie.se3_hat((lie.se3_adjoint(M) @ s[..., None])[..., 0])
    assert np.abs(lhs - rhs).max() < 1e-12
    # exp(Ad s) = M exp(s) M^-1
    assert np.allclose(lie.se3_exp((lie.se3_adjoint(M) @ s[..., None])[..., 0]),
                       M @ lie.se3_exp(s) @ lie.motion_inverse(M))


def test_batching_broadcasts():
    rng = np.random.default_rng(8)
    r = rng.normal(size=(4, 5, 3))
    assert lie.so3_exp(r).shape == (4, 5, 3, 3)
    assert lie.so3_log(lie.so3_exp(r)).shape == (4, 5, 3)
    assert lie.se3_exp(rng.normal(size=(2, 3, 6))).shape == (2, 3, 4, 4)
    assert lie.motion_matrix(np.eye(3), rng.normal(size=(7, 3))).shape == (7, 4, 4)


@settings(max_examples=200, deadline=None)
@given(vec3, vec3)
def test_rotation_group_laws(a, b):
    Ra, Rb = lie.so3_exp(a), lie.so3_exp(b)
    assert np.allclose(Ra.T @ Ra, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(Ra), 1.0)
    # inverse: R(-r) = R(r)^T; the log of a product is a rotation vector of that product
    assert np.allclose(lie.so3_exp(-a), Ra.T, atol=1e-12)
    Rab = Ra @ Rb
    assert np.allclose(lie.so3_exp(lie.so3_log(Rab)), Rab, atol=1e-11)
    assert np.linalg.norm(lie.so3_log(Rab)) <= np.pi + 1e-12


@settings(max_examples=200, deadline=None)
@given(twist, twist)
def test_motion_group_laws(a, b):
    Ma, Mb = lie.se3_exp(a), lie.se3_exp(b)
    assert np.allclose(lie.motion_inverse(Ma) @ Ma, np.eye(4), atol=1e-10)
    assert np.allclose(lie.se3_exp(-a), lie.motion_inverse(Ma), atol=1e-10)
    Mab = Ma @ Mb
    assert np.allclose(lie.se3_exp(lie.se3_log(Mab)), Mab, atol=1e-9)
    # adjoint is a homomorphism: Ad(Ma Mb) = Ad(Ma) Ad(Mb)
    assert np.allclose(lie.se3_adjoint(Mab), lie.se3_adjoint(Ma) @ lie.se3_adjoint(Mb), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.floats(0, np.pi), vec3)
def test_log_exp_roundtrip_any_angle(angle, direction):
    n = np.linalg.norm(direction)
    if n < 1e-6:
        direction, n = np.array([0.0, 0.0, 1.0]), 1.0
    r = angle * direction / n
    R = lie.so3_exp(r)
    assert np.allclose(lie.so3_exp(lie.so3_log(R)), R, atol=1e-13)


def test_bad_input_is_rejected():
    with pytest.raises(ShapeError):
        lie.skew([1, 2])
    with pytest.raises(NonFiniteError):
        lie.so3_exp([np.nan, 0, 0])
    with pytest.raises(NotARotationError):
        lie.so3_log(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(NotARotationError):
        lie.so3_log(2 * np.eye(3))
    bad = np.eye(4)
    bad[3, 0] = 1
    with pytest.raises(NotARotationError):
        lie.se3_log(bad)
    with pytest.raises(ShapeError):
        lie.se3_exp(np.zeros(5))


def test_procrustes_rotation_recovers_rotation_and_stays_proper():
    rng = np.random.default_rng(9)
    R_true = lie.so3_exp(rng.normal(size=(50, 3)))
    x = rng.normal(size=(50, 6, 3))
    x -= x.mean(axis=1, keepdims=True)
    y = np.einsum("nij,nkj->nki", R_true, x)
    H = np.einsum("nki,nkj->nij", x, y)
    assert np.abs(lie.procrustes_rotation(H) - R_true).max() < 1e-12
    # a reflected configuration: the best proper rotation, never a reflection
    mirrored = y * np.array([1.0, 1.0, -1.0])
    Hm = np.einsum("nki,nkj->nij", x, mirrored)
    R = lie.procrustes_rotation(Hm)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.all(np.linalg.det(lie.procrustes_rotation(Hm, proper=False)) < 0)
    # it maximizes tr(R H) over proper rotations: no random rotation does better
    trial = lie.so3_exp(rng.normal(size=(2000, 3)))
    best = np.trace(R[0] @ Hm[0])
    assert np.all(np.einsum("nij,ji->n", trial, Hm[0]) <= best + 1e-12)


def test_procrustes_planar_configurations_and_degenerate_ones():
    """Coplanar points (H of rank 2) determine a proper rotation; collinear ones (rank 1) or
    none do not, judged relative to the largest singular value (any unit)."""
    from pcvnotes import DegenerateGeometryError

    rng = np.random.default_rng(10)
    R_true = lie.so3_exp(rng.normal(size=3))
    x = rng.normal(size=(7, 3)) * [1.0, 1.0, 0.0]
    x -= x.mean(0)
    y = x @ R_true.T
    H = x.T @ y
    assert np.linalg.matrix_rank(H) == 2
    for scale in (1e-6, 1.0, 1e6):
        assert np.abs(lie.procrustes_rotation(scale * H) - R_true).max() < 1e-12
    line = np.outer(np.arange(-3.0, 4.0), [1.0, 2.0, -1.0])
    for scale in (1e-150, 1.0, 1e150):
        with pytest.raises(DegenerateGeometryError, match="not determined"):
            lie.procrustes_rotation(scale * line.T @ (line @ R_true.T))
    with pytest.raises(DegenerateGeometryError):
        lie.procrustes_rotation(np.zeros((3, 3)))
    with pytest.raises(DegenerateGeometryError):   # orthogonal (not proper) needs rank 3
        lie.procrustes_rotation(H, proper=False)


def test_exp_matches_scipy_rotation_at_all_angles():
    from scipy.spatial.transform import Rotation

    r = rotvec_with_angle(np.random.default_rng(11), ANGLES + [4.0, 6.0, 2 * np.pi, 9.0])
    assert np.abs(lie.so3_exp(r) - Rotation.from_rotvec(r).as_matrix()).max() < 1e-15 * 4


# ---------------------------------------------------------------- Cayley form (1.85)


def test_cayley_matches_the_matrix_form_and_the_half_angle():
    rng = np.random.default_rng(11)
    r = rotvec_with_angle(rng, ANGLES[:-1]) * 3.0   # Cayley vectors of length up to ~9.4
    S = lie.skew(0.5 * r)
    ref = (np.eye(3) + S) @ np.linalg.inv(np.eye(3) - S)          # (1.85) as written
    C = lie.so3_cayley(r)
    assert np.abs(C - ref).max() < 1e-14
    # a rotation about r/|r| by 2 atan(|r|/2)
    t = np.linalg.norm(r, axis=-1, keepdims=True)
    axis = np.divide(r, t, out=np.zeros_like(r), where=t > 0)
    assert np.abs(C - lie.so3_exp(2 * np.arctan(0.5 * t) * axis)).max() < 1e-14
    assert np.allclose(C @ np.swapaxes(C, -1, -2), np.eye(3), atol=1e-14)
    assert np.allclose(np.linalg.det(C), 1.0, atol=1e-14)


def test_cayley_third_order_term():
    """Cayley - exp = S^3/12 + O(|r|^4): the scaled difference converges to it."""
    rng = np.random.default_rng(12)
    d = rng.normal(size=3)
    for eps in (1e-2, 1e-3):
        r = eps * d
        diff = lie.so3_cayley(r) - lie.so3_exp(r)
        S = lie.skew(r)
        assert np.abs(diff - S @ S @ S / 12).max() < 2 * eps**4 * np.linalg.norm(d) ** 4


@given(vec3)
@settings(max_examples=50, deadline=None)
def test_cayley_round_trip(r):
    back = lie.so3_cayley_inv(lie.so3_cayley(r))
    assert np.allclose(back, r, atol=1e-12 * (1 + np.linalg.norm(r)) ** 2)


def test_cayley_batched_and_refused_at_half_turn():
    r = np.random.default_rng(13).normal(size=(4, 2, 3))
    C = lie.so3_cayley(r)
    assert C.shape == (4, 2, 3, 3)
    assert np.allclose(C[2, 1], lie.so3_cayley(r[2, 1]))
    assert np.allclose(lie.so3_cayley_inv(C), r, atol=1e-12)
    with pytest.raises(SingularMatrixError):
        lie.so3_cayley_inv(lie.so3_exp([np.pi, 0.0, 0.0]))
    with pytest.raises(NotARotationError):
        lie.so3_cayley_inv(2 * np.eye(3))
    with pytest.raises(ShapeError):
        lie.so3_cayley(np.ones(4))
    with pytest.raises(NonFiniteError):
        lie.so3_cayley([np.nan, 0.0, 0.0])
