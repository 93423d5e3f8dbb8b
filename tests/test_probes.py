"""Tests of pcvnotes.probes: absolute orientation, first-order propagation, covariance, TRE, CLI.

Statistical checks use fixed seeds; their tolerances are stated in standard errors of the
simulated quantity (z <= 4, a two-sided level of 6e-5 per check). Exact checks compare with an
independent route: finite differences of the estimator, the dense Gauss-Markov model of
:mod:`pcvnotes.ghm`, closed forms.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import (
    CovarianceError,
    DataFormatError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    NotARotationError,
    ShapeError,
)
from pcvnotes.errors import ArgumentTypeError
from pcvnotes.ghm import gauss_markov
from pcvnotes.lie import skew, so3_exp, so3_log
from pcvnotes.probes import (
    _CHUNK,
    COLLINEAR_RTOL,
    VALIDITY_LIMIT,
    absolute_orientation,
    cross_covariance,
    expected_norm,
    first_order_pose,
    main,
    marker_covariances,
    mean_marker_error,
    point_error_covariance,
    pose_covariance,
    pose_error_vector,
    predict_pose_error,
    principal_axes,
    read_layout,
    rotation_perturbation,
    svd_perturbation,
    svd_rotation,
    tre,
    validity_ratio,
)
from pcvnotes.stats import test_covariance as cov_test

SIX = np.array([[0, 0, 0], [60, 0, 5], [0, 45, -5], [-40, 10, 20], [25, -35, 10], [10, 20, 40.0]])
TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1.0]]) * 30
SQUARE = np.array([[-25, -25, 0], [25, -25, 0], [25, 25, 0], [-25, 25, 0.0]])
Z = 4.0  # tolerance of the statistical checks, in standard errors


def random_pose(rng):
    return so3_exp(rng.normal(size=3)), rng.normal(size=3) * 100


vec3 = st.lists(st.floats(-3, 3), min_size=3, max_size=3).map(np.array)


# ---------------------------------------------------------------- absolute orientation


@settings(max_examples=40, deadline=None)
@given(r=vec3, t=vec3, seed=st.integers(0, 2**31 - 1))
def test_exact_round_trip_svd_and_horn(r, t, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(5, 3)) * 40
    R = so3_exp(r)
    y = x @ R.T + 100 * t
    for method in ("svd", "horn"):
        R2, T2 = absolute_orientation(x, y, method=method)
        np.testing.assert_allclose(R2, R, atol=1e-10)
        np.testing.assert_allclose(T2, 100 * t, atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(r=vec3, t=vec3, seed=st.integers(0, 2**31 - 1))
def test_equivariance_under_rigid_motions(r, t, seed):
    # moving the tracker frame by G moves the estimate by G; moving the probe frame, by G^-1
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(5, 3)) * 40
    y = x @ so3_exp(rng.normal(size=3)).T + rng.normal(size=(5, 3)) * 2
    Rg, Tg = so3_exp(r), 50 * t
    for method in ("svd", "horn"):
        R, T = absolute_orientation(x, y, method=method)
        R1, T1 = absolute_orientation(x, y @ Rg.T + Tg, method=method)
        np.testing.assert_allclose(R1, Rg @ R, atol=1e-10)
        np.testing.assert_allclose(T1, Rg @ T + Tg, atol=1e-8)
        R2, T2 = absolute_orientation(x @ Rg.T + Tg, y, method=method)
        np.testing.assert_allclose(R2, R @ Rg.T, atol=1e-10)
        np.testing.assert_allclose(T2, T - R @ Rg.T @ Tg, atol=1e-8)


def _cost(x, y, R, T):
    return ((y - x @ np.swapaxes(R, -1, -2) - T[..., None, :]) ** 2).sum(axis=(-1, -2))


def test_svd_equals_horn_on_noisy_batch_and_is_optimal():
    rng = np.random.default_rng(1)
    R, T = random_pose(rng)
    x = SIX + rng.normal(size=(500, 6, 3))
    y = SIX @ R.T + T + rng.normal(size=(500, 6, 3))
    Ra, Ta = absolute_orientation(x, y)
    Rb, Tb = absolute_orientation(x, y, method="svd")
    assert Ra.shape == (500, 3, 3) and Ta.shape == (500, 3)
    np.testing.assert_allclose(Ra, Rb, atol=1e-12)
    np.testing.assert_allclose(Ta, Tb, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(Ra), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(Ra, -1, -2) @ Ra, np.broadcast_to(np.eye(3), Ra.shape),
                               atol=1e-12)
    # no small rotation of the estimate lowers the cost (first-order optimality)
    c0 = _cost(x, y, Ra, Ta)
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-4
        Rp = so3_exp(d) @ Ra
        Tp = y.mean(1) - np.einsum("nij,nj->ni", Rp, x.mean(1))
        assert np.all(_cost(x, y, Rp, Tp) >= c0 - 1e-9)


@pytest.mark.parametrize("layout", ["six", "planar", "tetra", "square", "elongated"])
@pytest.mark.parametrize("angle", [0.0, 1.2, np.pi - 1e-3, np.pi])
@pytest.mark.parametrize("noise", [0.0, 1e-3, 1.0, 40.0])
def test_horn_paths_agree_with_svd(layout, angle, noise):
    # the quaternion solver's branches: ordinary, half turns (q_w -> 0), close eigenvalues
    # (symmetric and elongated layouts), pure noise; all must give the SVD solution
    lay = {"six": SIX, "planar": SIX * [1, 1, 0], "tetra": TETRA, "square": SQUARE,
           "elongated": SIX * [1, 1e-3, 1]}[layout]
    rng = np.random.default_rng(2)
    axis = rng.normal(size=3)
    R = so3_exp(angle * axis / np.linalg.norm(axis))
    x = lay + noise * rng.normal(size=(200,) + lay.shape)
    y = lay @ R.T + 7.0 + noise * rng.normal(size=(200,) + lay.shape)
    Rh, Th = absolute_orientation(x, y)
    Rs, Ts = absolute_orientation(x, y, method="svd")
    np.testing.assert_allclose(Rh, Rs, atol=1e-11)
    np.testing.assert_allclose(Th, Ts, atol=1e-9 * (1 + noise))


def test_chunked_batch_equals_single_sets():
    rng = np.random.default_rng(3)
    n = _CHUNK + 17
    x = SIX + rng.normal(size=(n, 6, 3))
    y = SIX @ so3_exp(np.array([0.3, 2.0, -1.0])).T + rng.normal(size=(n, 6, 3))
    R, T = absolute_orientation(x.reshape(n, 1, 6, 3), y.reshape(n, 1, 6, 3))
    assert R.shape == (n, 1, 3, 3)
    for i in (0, _CHUNK - 1, _CHUNK, n - 1):
        R1, T1 = absolute_orientation(x[i], y[i], method="svd")
        np.testing.assert_allclose(R[i, 0], R1, atol=1e-12)
        np.testing.assert_allclose(T[i, 0], T1, atol=1e-9)
    bad = x.copy()
    bad[_CHUNK + 3] = np.outer(np.arange(6.0), [1, 2, 3])
    with pytest.raises(DegenerateGeometryError, match="counted from"):
        absolute_orientation(bad, y)


def test_det_correction_on_reflected_data():
    # y is a mirror image of x: the orthogonal Procrustes optimum is a reflection; the det
    # correction (23) returns the best proper rotation, the same as Horn's method.
    rng = np.random.default_rng(2)
    x = rng.normal(size=(6, 3)) * 30
    y = x * np.array([1, 1, -1]) + rng.normal(size=(6, 3)) * 0.1
    H, _, _ = cross_covariance(x, y)
    U, _, Vt = np.linalg.svd(H)
    assert np.linalg.det(Vt.T @ U.T) < 0
    R, T = absolute_orientation(x, y, method="svd")
    assert np.isclose(np.linalg.det(R), 1.0)
    Rh, Th = absolute_orientation(x, y)
    np.testing.assert_allclose(R, Rh, atol=1e-10)
    # no proper rotation does better (random ones, plus small perturbations of the optimum)
    Rs = np.concatenate([so3_exp(rng.normal(size=(2000, 3)) * 2),
                         so3_exp(rng.normal(size=(2000, 3)) * 1e-3) @ R])
    Ts = y.mean(0) - x.mean(0) @ np.swapaxes(Rs, -1, -2)
    assert _cost(x, y, R, T) <= _cost(x, y, Rs, Ts).min() + 1e-9


def test_cross_covariance_is_the_weighted_sum():
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(2, 6, 3)) * 10 + 3
    w = rng.uniform(0.2, 2.0, size=6)
    H, xb, yb = cross_covariance(x, y, w)
    np.testing.assert_allclose(xb, (w[:, None] * x).sum(0) / w.sum())
    np.testing.assert_allclose(yb, (w[:, None] * y).sum(0) / w.sum())
    ref = sum(wk * np.outer(a - xb, b - yb) for wk, a, b in zip(w, x, y))
    np.testing.assert_allclose(H, ref, rtol=1e-12, atol=1e-12)


def test_weights_zero_drops_marker_and_integer_weights_duplicate():
    rng = np.random.default_rng(3)
    R0, T0 = random_pose(rng)
    x = SIX + rng.normal(size=(6, 3))
    y = SIX @ R0.T + T0 + rng.normal(size=(6, 3))
    w = np.array([1, 0, 1, 1, 1, 1.0])
    R1, T1 = absolute_orientation(x, y, weights=w)
    R2, T2 = absolute_orientation(np.delete(x, 1, 0), np.delete(y, 1, 0))
    np.testing.assert_allclose(R1, R2, atol=1e-12)
    np.testing.assert_allclose(T1, T2, atol=1e-9)
    w = np.array([2, 1, 1, 3, 1, 1.0])
    idx = np.repeat(np.arange(6), w.astype(int))
    for m in ("svd", "horn"):
        R1, T1 = absolute_orientation(x, y, weights=w, method=m)
        R2, T2 = absolute_orientation(x[idx], y[idx], method=m)
        np.testing.assert_allclose(R1, R2, atol=1e-12)
        np.testing.assert_allclose(T1, T2, atol=1e-9)


def test_weights_leaving_two_markers_are_degenerate():
    w = [1, 1, 0, 0, 0, 0]
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        absolute_orientation(SIX, SIX, weights=w)
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        pose_covariance(SIX, 0.1, 0.2, weights=w)
    with pytest.raises(DegenerateGeometryError):
        predict_pose_error(SIX, 0.1, 0.2, method="covariance", weights=w)
    # scale-free: tiny but positive weights on the other markers are still two markers
    with pytest.raises(DegenerateGeometryError):
        pose_covariance(SIX, 0.1, 0.2, weights=[1, 1, 1e-20, 1e-20, 1e-20, 1e-20])
    # three markers of positive weight are enough
    assert np.all(np.isfinite(pose_covariance(SIX, 0.1, 0.2, weights=[1, 1, 1, 0, 0, 0])))


def test_planar_layout_is_fine():
    x = np.array([[0, 0, 0], [50, 0, 0], [0, 30, 0], [20, 20, 0.0]])
    rng = np.random.default_rng(4)
    R, T = random_pose(rng)
    for m in ("svd", "horn"):
        R2, _ = absolute_orientation(x, x @ R.T + T, method=m)
        np.testing.assert_allclose(R2, R, atol=1e-10)


def test_degenerate_cross_covariance():
    for H in (np.zeros((3, 3)), np.diag([1.0, 0, 0]), np.diag([1.0, 1e-13, 0]),
              np.diag([1.0, 1.0, -1.0]), np.diag([2.0, 1.0, -1.0])):
        with pytest.raises(DegenerateGeometryError, match="does not determine a rotation"):
            svd_rotation(H)
    # a rank-2 H (planar probe) and a reflection with distinct singular values are fine
    assert np.isclose(np.linalg.det(svd_rotation(np.diag([2.0, 1.0, 0.0]))), 1)
    assert np.isclose(np.linalg.det(svd_rotation(np.diag([3.0, 2.0, -1.0]))), 1)
    # scale-free
    for s in (1e-9, 1e9):
        with pytest.raises(DegenerateGeometryError):
            svd_rotation(s * np.diag([1.0, 1e-13, 0]))
        svd_rotation(s * np.diag([1.0, 1e-6, 0]))
    # point sets that are each fine but do not correspond: H = 0
    xa = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    ya = np.array([[1, 0, 1], [0, 0, -1], [-1, 0, 1], [0, 0, -1.0]])
    for m in ("horn", "svd"):
        with pytest.raises(DegenerateGeometryError, match="does not determine"):
            absolute_orientation(xa, ya, method=m)


def test_bad_input():
    x = SIX
    with pytest.raises(InsufficientDataError):
        absolute_orientation(x[:2], x[:2])
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        absolute_orientation(line, line)
    with pytest.raises(DegenerateGeometryError, match="coincident"):
        absolute_orientation(np.ones((4, 3)), np.ones((4, 3)))
    with pytest.raises(DegenerateGeometryError, match="points y are collinear"):
        absolute_orientation(x, np.outer(np.arange(6.0), [1, 0, 0]))
    with pytest.raises(ShapeError):
        absolute_orientation(x, x[:5])
    with pytest.raises(ShapeError):
        absolute_orientation(x[:, :2], x[:, :2])
    with pytest.raises(ShapeError):
        absolute_orientation(np.stack([x] * 2), np.stack([x] * 3))
    with pytest.raises(InvalidValueError, match="non-negative"):
        absolute_orientation(x, x, weights=-np.ones(6))
    with pytest.raises(InvalidValueError, match="positive sum"):
        absolute_orientation(x, x, weights=np.zeros(6))
    with pytest.raises(ShapeError):
        absolute_orientation(x, x, weights=np.ones(5))
    with pytest.raises(NonFiniteError):
        absolute_orientation(x, x * np.nan)
    with pytest.raises(InvalidValueError, match="method"):
        absolute_orientation(x, x, method="qr")


# ---------------------------------------------------------------- first-order propagation


def test_svd_perturbation_matches_finite_differences():
    rng = np.random.default_rng(5)
    R, T = random_pose(rng)
    H, _, _ = cross_covariance(SIX, SIX @ R.T + T)
    for _ in range(5):
        dH = rng.normal(size=(3, 3))
        A, B = svd_perturbation(H, dH)
        np.testing.assert_allclose(A, -A.T, atol=1e-15)
        np.testing.assert_allclose(B, -B.T, atol=1e-15)
        eps = 1e-5
        U1, _, V1t = np.linalg.svd(H + eps * dH)
        U0, _, V0t = np.linalg.svd(H - eps * dH)
        sgn_u = np.sign(np.sum(U1 * U0, axis=0))  # align signs of singular vectors
        sgn_v = np.sign(np.sum(V1t * V0t, axis=1))
        dU = (U1 - U0 * sgn_u) / (2 * eps)
        dV = (V1t.T - V0t.T * sgn_v) / (2 * eps)
        U, _, Vt = np.linalg.svd(H)
        np.testing.assert_allclose(dV, A @ Vt.T, atol=1e-7)
        np.testing.assert_allclose(dU, B @ U, atol=1e-7)
        dR = (svd_rotation(H + eps * dH) - svd_rotation(H - eps * dH)) / (2 * eps)
        R0 = svd_rotation(H)
        np.testing.assert_allclose(dR, A @ R0 - R0 @ B, atol=1e-9)
        np.testing.assert_allclose(dR @ R0.T, skew(rotation_perturbation(H, dH)), atol=1e-9)
    # batched and broadcast
    dHs = rng.normal(size=(4, 3, 3))
    A, B = svd_perturbation(H, dHs)
    np.testing.assert_allclose(A[2], svd_perturbation(H, dHs[2])[0])
    with pytest.raises(ShapeError):
        svd_perturbation(np.stack([H] * 2), np.stack([dHs[0]] * 3))


def test_printed_eq60_left_side_is_wrong():
    # (60) printed as v_n^T B v_m; the right side is u_n^T B u_m
    rng = np.random.default_rng(6)
    H = rng.normal(size=(3, 3))
    dH = rng.normal(size=(3, 3))
    U, s, Vt = np.linalg.svd(H)
    V = Vt.T
    _, B = svd_perturbation(H, dH)
    n, m = 0, 1
    rhs = (s[m] * U[:, n] @ dH @ V[:, m] + s[n] * U[:, m] @ dH @ V[:, n]) / (s[m]**2 - s[n]**2)
    assert np.isclose(U[:, n] @ B @ U[:, m], rhs, rtol=1e-12)
    assert not np.isclose(V[:, n] @ B @ V[:, m], rhs, rtol=1e-3)


def test_repeated_singular_values():
    # regular tetrahedron: scatter matrix 3600 I, all singular values equal
    rng = np.random.default_rng(7)
    R, T = random_pose(rng)
    H, _, _ = cross_covariance(TETRA, TETRA @ R.T + T)
    dH = rng.normal(size=(3, 3))
    with pytest.raises(DegenerateGeometryError, match="repeated"):
        svd_perturbation(H, dH)
    om = rotation_perturbation(H, dH)
    eps = 1e-6
    dR = (svd_rotation(H + eps * dH) - svd_rotation(H - eps * dH)) / (2 * eps)
    np.testing.assert_allclose(dR @ R.T, skew(om), atol=1e-8)
    with pytest.raises(DegenerateGeometryError):
        rotation_perturbation(np.diag([1.0, 0, 0]), dH)


def test_rotation_perturbation_with_det_correction():
    # det(V U^T) = -1: D flips the smallest singular value; the d_n d_m = -1 branch
    rng = np.random.default_rng(17)
    for _ in range(5):
        H = rng.normal(size=(3, 3))
        if np.linalg.det(H) > 0:
            H[:, 0] *= -1
        U, _, Vt = np.linalg.svd(H)
        assert np.linalg.det(Vt.T @ U.T) < 0
        dH = rng.normal(size=(3, 3))
        eps = 1e-6
        R0 = svd_rotation(H)
        assert np.isclose(np.linalg.det(R0), 1)
        dR = (svd_rotation(H + eps * dH) - svd_rotation(H - eps * dH)) / (2 * eps)
        np.testing.assert_allclose(dR @ R0.T, skew(rotation_perturbation(H, dH)), atol=1e-7)
        A, B = svd_perturbation(H, dH)
        np.testing.assert_allclose(dR, A @ R0 - R0 @ B, atol=1e-7)


def test_first_order_pose_is_the_derivative_of_the_estimator():
    # first order: the pose from (12), (15) and the exact re-estimate differ by O(sigma^2) in
    # rotation and translation, for both forms, and the difference quarters when sigma halves
    rng = np.random.default_rng(8)
    R, T = random_pose(rng)
    y = SIX @ R.T + T
    z1, z2 = rng.normal(size=(2, 200, 6, 3))
    errs = []
    for s in (0.1, 0.05):
        R1, T1 = first_order_pose(SIX, y, s * z1, s * z2)
        Rp, Tp = first_order_pose(SIX, y, s * z1, s * z2, form="paper")
        R2, T2 = absolute_orientation(SIX + s * z1, y + s * z2)
        d = pose_error_vector(R2, T2, R1, T1)
        dp = pose_error_vector(R2, T2, Rp, Tp)
        errs.append(np.abs(d).max())
        # the first-order error itself is O(s): its remainder must be a small part of it
        full = np.abs(pose_error_vector(R, T, R2, T2)).max()
        assert np.abs(d).max() < 0.05 * full and np.abs(dp).max() < 0.05 * full
    ratio = errs[0] / errs[1]
    assert 3.5 < ratio < 4.5  # quadratic: halving sigma quarters the difference


def test_first_order_pose_bad_input():
    with pytest.raises(ShapeError):
        first_order_pose(SIX, SIX, np.zeros((5, 3)), np.zeros((6, 3)))
    with pytest.raises(ShapeError):
        first_order_pose(SIX, SIX, np.zeros((2, 6, 3)), np.zeros((3, 6, 3)))
    with pytest.raises(InvalidValueError, match="form"):
        first_order_pose(SIX, SIX, np.zeros((6, 3)), np.zeros((6, 3)), form="x")
    with pytest.raises(ShapeError):
        first_order_pose(np.stack([SIX] * 2), np.stack([SIX] * 2), np.zeros((6, 3)),
                         np.zeros((6, 3)))


def test_mean_marker_error_and_pose_error_vector():
    rng = np.random.default_rng(18)
    R, T = random_pose(rng)
    y = SIX @ R.T + T
    om = rng.normal(size=(5, 3)) * 0.01
    dT = rng.normal(size=(5, 3))
    Re, Te = so3_exp(om) @ R, T + dT
    np.testing.assert_allclose(pose_error_vector(R, T, Re, Te), np.concatenate([om, dT], -1),
                               atol=1e-12)
    e = np.linalg.norm(y - np.einsum("nij,kj->nki", Re, SIX) - Te[:, None], axis=-1).mean(-1)
    np.testing.assert_allclose(mean_marker_error(SIX, y, Re, Te), e, rtol=1e-12)
    # any linear map: the residual of 2 R_err
    e2 = np.linalg.norm(y - np.einsum("nij,kj->nki", 2 * Re, SIX) - Te[:, None], axis=-1).mean(-1)
    np.testing.assert_allclose(mean_marker_error(SIX, y, 2 * Re, Te), e2, rtol=1e-12)
    with pytest.raises(ShapeError):
        mean_marker_error(SIX, y, Re[:, :2], Te)


# ---------------------------------------------------------------- covariance


def _estimator_jacobians(x, y, weights=None, h=1e-5):
    """Central differences of theta = (omega, dT) of absolute_orientation w.r.t. each coordinate
    of x and of y: an independent route to the first-order covariance."""
    K = x.shape[0]
    R, T = absolute_orientation(x, y, weights=weights, method="svd")
    E = np.eye(3 * K).reshape(3 * K, K, 3) * h
    xs = np.concatenate([x + E, x - E, np.broadcast_to(x, E.shape), np.broadcast_to(x, E.shape)])
    ys = np.concatenate([np.broadcast_to(y, E.shape), np.broadcast_to(y, E.shape), y + E, y - E])
    Rs, Ts = absolute_orientation(xs, ys, weights=weights, method="svd")
    th = pose_error_vector(R, T, Rs, Ts).reshape(4, 3 * K, 6)
    return ((th[0] - th[1]) / (2 * h)).T, ((th[2] - th[3]) / (2 * h)).T


def _blockdiag(C):
    K = C.shape[0]
    out = np.zeros((3 * K, 3 * K))
    for k in range(K):
        out[3 * k:3 * k + 3, 3 * k:3 * k + 3] = C[k]
    return out


def test_sandwich_is_the_linearized_estimator():
    # anisotropic, inhomogeneous, probe-frame anisotropy turned by R, weights, origin far from
    # the centroid: every term of (probe-eq-sandwich) matters
    rng = np.random.default_rng(9)
    R, T = random_pose(rng)
    x = SIX + [30.0, -80, 20]
    y = x @ R.T + T
    w = np.array([1, 2, 1, 0.5, 1, 3.0])
    cov_t = np.diag([0.05, 0.05, 0.2]) ** 2
    A = rng.normal(size=(6, 3, 3)) * 0.05
    cov_p = A @ np.swapaxes(A, -1, -2)
    Jx, Jy = _estimator_jacobians(x, y, w)
    ref = Jx @ _blockdiag(cov_p) @ Jx.T + Jy @ _blockdiag(np.broadcast_to(cov_t, (6, 3, 3))) @ Jy.T
    got = pose_covariance(x, cov_p, cov_t, R=R, weights=w)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
    # scalar sigmas: sigma^2 I per marker
    Jx, Jy = _estimator_jacobians(x, y)
    ref = 0.2**2 * Jx @ Jx.T + 0.1**2 * Jy @ Jy.T
    np.testing.assert_allclose(pose_covariance(x, 0.2, 0.1, R=R), ref, rtol=1e-6,
                               atol=1e-6 * np.abs(ref).max())


def test_gauss_markov_model_is_the_dense_blue():
    rng = np.random.default_rng(19)
    R, _ = random_pose(rng)
    x = SIX + [10.0, 20, -30]
    cov_t = np.diag([0.05, 0.08, 0.3]) ** 2
    cov_p = np.linspace(0.02, 0.08, 6)[:, None, None] ** 2 * np.eye(3)
    Sig = cov_t + R @ cov_p @ R.T
    p = x @ R.T
    A = np.concatenate([-skew(p), np.broadcast_to(np.eye(3), (6, 3, 3))], -1).reshape(18, 6)
    ref = gauss_markov(A, np.zeros(18), _blockdiag(Sig)).cov_x
    got = pose_covariance(x, cov_p, cov_t, R=R, model="gauss_markov")
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    # isotropic noise, equal weights: the sandwich is the Gauss-Markov covariance
    np.testing.assert_allclose(pose_covariance(x, 0.25, 0.15, R=R),
                               pose_covariance(x, 0.25, 0.15, R=R, model="gauss_markov"),
                               rtol=1e-10, atol=1e-16)
    # anisotropic: the SVD estimator is no longer best; BLUE is smaller (Loewner order)
    a = pose_covariance(x, 0.05, cov_t, R=R)
    b = pose_covariance(x, 0.05, cov_t, R=R, model="gauss_markov")
    assert np.linalg.eigvalsh(a - b).min() > -1e-15 and np.linalg.eigvalsh(a - b).max() > 1e-6
    with pytest.raises(CovarianceError):
        pose_covariance(x, 0.0, np.diag([0.1, 0.1, 0.0]), model="gauss_markov")
    with pytest.raises(InvalidValueError):
        pose_covariance(x, 0.1, 0.1, weights=np.ones(6), model="gauss_markov")


def test_pose_covariance_is_batched_over_layouts():
    rng = np.random.default_rng(20)
    lays = rng.normal(size=(4, 5, 3)) * [40, 30, 10]
    R, _ = random_pose(rng)
    C = pose_covariance(lays, 0.2, 0.1, R=R)
    assert C.shape == (4, 6, 6)
    for i in range(4):
        np.testing.assert_allclose(C[i], pose_covariance(lays[i], 0.2, 0.1, R=R), rtol=1e-12)
    Cw = pose_covariance(lays, 0.2, 0.1, weights=rng.uniform(1, 2, size=(4, 5)))
    assert Cw.shape == (4, 6, 6)
    with pytest.raises(ShapeError):
        pose_covariance(lays, 0.2, 0.1, weights=np.ones((3, 5)))


@pytest.mark.parametrize("estimator", ["svd", "horn"])
def test_covariance_matches_monte_carlo(estimator):
    # anisotropic, inhomogeneous noise, weighted; chi-square covariance test at alpha = 0.001
    rng = np.random.default_rng(10)
    R, T = random_pose(rng)
    cov_t = np.diag([0.05, 0.05, 0.2]) ** 2
    cov_p = np.linspace(0.02, 0.08, 6)[:, None, None] ** 2 * np.eye(3)
    w = np.array([1, 2, 1, 0.5, 1, 3.0])
    cov = pose_covariance(SIX, cov_p, cov_t, R=R, weights=w)
    n = 20000
    L = np.linalg.cholesky(cov_p)
    dx = np.einsum("kij,nkj->nki", L, rng.standard_normal((n, 6, 3)))
    dy = rng.standard_normal((n, 6, 3)) @ np.linalg.cholesky(cov_t).T
    y = SIX @ R.T + T
    Re, Te = absolute_orientation(SIX + dx, y + dy, weights=w, method=estimator)
    theta = pose_error_vector(R, T, Re, Te)
    assert cov_test(theta, cov, mean=np.zeros(6), alpha=0.001).accepted
    assert not cov_test(theta, 1.21 * cov, mean=np.zeros(6), alpha=0.001).accepted


def test_covariance_invariances():
    rng = np.random.default_rng(11)
    R, _ = random_pose(rng)
    a = pose_covariance(SIX, 0.2, 0.1, R=R)
    # rotating the probe rotates both blocks of the covariance
    G = np.kron(np.eye(2), R)
    b = pose_covariance(SIX, 0.2, 0.1)
    np.testing.assert_allclose(a, G @ b @ G.T, atol=1e-14)
    # the error at a point does not depend on where the probe origin is
    shift = np.array([30.0, -20, 7])
    tgt = np.array([10.0, 50, 100])
    c1 = point_error_covariance(b, tgt)
    c2 = point_error_covariance(pose_covariance(SIX - shift, 0.2, 0.1), tgt - shift)
    np.testing.assert_allclose(c1, c2, atol=1e-14)
    # scaling the layout and the errors by s scales the translation block by s^2 only
    s = 1e3
    cs = pose_covariance(SIX * s, 0.2 * s, 0.1 * s)
    np.testing.assert_allclose(cs[:3, :3], b[:3, :3], rtol=1e-9)
    np.testing.assert_allclose(cs[3:, 3:], s**2 * b[3:, 3:], rtol=1e-9)


def test_point_error_covariance_is_the_propagated_pose_error():
    rng = np.random.default_rng(21)
    R, T = random_pose(rng)
    cov = pose_covariance(SIX, 0.2, 0.1, R=R)
    r = rng.normal(size=(7, 3)) * 100
    # linear map theta -> e(r) = R_err r + T_err - (R r + T) by finite differences
    h = 1e-7
    cols = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        Re, Te = so3_exp(d[:3]) @ R, T + d[3:]
        cols.append((r @ Re.T + Te - (r @ R.T + T)) / h)
    A = np.stack(cols, -1)                                     # (7, 3, 6)
    np.testing.assert_allclose(point_error_covariance(cov, r @ R.T),
                               A @ cov @ np.swapaxes(A, -1, -2), rtol=1e-5, atol=1e-12)
    # broadcasting a batch of covariances against points
    covs = np.stack([cov, 2 * cov])
    out = point_error_covariance(covs[:, None], (r @ R.T)[None])
    assert out.shape == (2, 7, 3, 3)
    np.testing.assert_allclose(out[1], 2 * out[0], rtol=1e-12)


def test_marker_covariances_checks():
    assert marker_covariances(0.5, 4).shape == (4, 3, 3)
    np.testing.assert_allclose(marker_covariances(0.5, 2)[1], 0.25 * np.eye(3))
    assert np.all(marker_covariances(0.0, 3) == 0)
    with pytest.raises(InvalidValueError):
        marker_covariances(-1.0, 4)
    with pytest.raises(InvalidValueError, match="overflows"):
        marker_covariances(1e200, 4)
    with pytest.raises(CovarianceError):
        marker_covariances(np.diag([1.0, -1, 1]), 4)
    with pytest.raises(CovarianceError):
        marker_covariances(np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), 4)
    with pytest.raises(ShapeError):
        marker_covariances(np.ones((2, 3, 3)), 4)


def test_expected_norm():
    rng = np.random.default_rng(12)
    # 3D isotropic: E|z| = 2 sqrt(2/pi) sigma (chi with 3 degrees of freedom)
    np.testing.assert_allclose(expected_norm(4 * np.eye(3)), 2 * 2 * np.sqrt(2 / np.pi),
                               rtol=1e-13)
    # 1D limit (singular covariance): E|z| = sqrt(2/pi); zero covariance: 0
    np.testing.assert_allclose(expected_norm(np.diag([1.0, 0, 0])), np.sqrt(2 / np.pi), rtol=1e-13)
    assert expected_norm(np.zeros((3, 3))) == 0
    # 2D limit: E|z| of a 2D standard normal (Rayleigh mean) = sqrt(pi/2)
    np.testing.assert_allclose(expected_norm(np.diag([0, 1.0, 1])), np.sqrt(np.pi / 2), rtol=1e-13)
    M = rng.normal(size=(3, 3))
    cov = M @ M.T
    z = rng.standard_normal((400000, 3)) @ np.linalg.cholesky(cov).T
    n = np.linalg.norm(z, axis=1)
    assert abs(expected_norm(cov) - n.mean()) < Z * n.std() / np.sqrt(n.size)
    assert expected_norm(np.stack([cov, 2 * cov])).shape == (2,)
    with pytest.raises(CovarianceError):
        expected_norm(-cov)


# ---------------------------------------------------------------- prediction and TRE


def test_tre_equals_closed_form_covariance_for_isotropic_noise():
    rng = np.random.default_rng(13)
    R, _ = random_pose(rng)
    sp, s_t = 0.2, 0.1
    cov = pose_covariance(SIX, sp, s_t, R=R)
    tg = rng.normal(size=(20, 3)) * 100
    rms = np.sqrt(np.trace(point_error_covariance(cov, tg @ R.T), axis1=-2, axis2=-1))
    fle = np.sqrt(3 * (sp**2 + s_t**2))
    np.testing.assert_allclose(tre(SIX, tg, fle), rms, rtol=1e-10)
    # at the centroid: FLE / sqrt(N)
    np.testing.assert_allclose(tre(SIX, SIX.mean(0), 1.0), 1 / np.sqrt(6), rtol=1e-12)
    with pytest.raises(InvalidValueError):
        tre(SIX, tg, -1.0)


def test_tre_against_sksurgerycore():
    errors = pytest.importorskip("sksurgerycore.algorithms.errors")
    tgt = np.array([[10.0, 20, 150]])
    centred = np.array([[40, 0, 0], [-40, 0, 0], [0, 25, 0], [0, -25, 0], [0, 0, 10.0],
                        [0, 0, -10]])
    ours = tre(centred, tgt[0], 1.0)
    # centred and axis-aligned: the library agrees
    np.testing.assert_allclose(errors.compute_tre_from_fle(centred, 1.0, tgt), ours**2, rtol=1e-12)
    # shifted or rotated layouts (with the target moved along) have the same TRE, but the library
    # draws its axes through the centroid and the eigenvector read as a point, and reads the
    # eigenvectors as rows of numpy's eigenvector matrix (they are its columns)
    R = so3_exp(np.array([0.3, -0.5, 0.9]))
    shift = np.array([5.0, -3, 2])
    for F, t in ((centred + shift, tgt + shift), (centred @ R.T, tgt @ R.T)):
        np.testing.assert_allclose(tre(F, t[0], 1.0), ours, rtol=1e-12)
        assert abs(errors.compute_tre_from_fle(F, 1.0, t) - ours**2) > 0.05 * ours**2


def test_principal_axes():
    c, axes, f = principal_axes(SIX)
    np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(c, SIX.mean(0))
    xc = SIX - c
    for k in range(3):
        d2 = (xc**2).sum(1) - (xc @ axes[:, k]) ** 2   # squared distance from axis k
        np.testing.assert_allclose(f[k], np.sqrt(d2.mean()), rtol=1e-12)


def test_predict_methods_agree():
    rng = np.random.default_rng(14)
    R, T = random_pose(rng)
    tip = np.array([0, 0, 150.0])
    n = 20000
    ps = {m: predict_pose_error(SIX, 0.254, 0.15, R=R, T=T, method=m, rng=rng, n_samples=n,
                                target=tip)
          for m in ("first_order", "monte_carlo", "covariance")}
    ref = ps["covariance"]
    assert ref.n_samples == 0
    ce = point_error_covariance(ref.cov_pose, SIX @ R.T)
    ct = point_error_covariance(ref.cov_pose, R @ tip)
    # standard errors of the simulated means: of |e| (mean of K correlated norms; bounded by the
    # standard deviation of one norm), of |e|^2 (2 tr C^2 per draw), and of a variance (2 var^2)
    se_E = np.sqrt(np.trace(ce, axis1=-2, axis2=-1).max() / n)
    se_ms = np.sqrt(2 * (ce @ ce).trace(axis1=-2, axis2=-1).max() / n)
    se_tip = np.sqrt(2 * np.trace(ct @ ct) / n)
    for p in (ps["first_order"], ps["monte_carlo"]):
        assert abs(p.mean_error - ref.mean_error) < Z * se_E
        assert abs(p.rms_error**2 - ref.rms_error**2) < Z * se_ms
        assert abs(p.target_rms**2 - ref.target_rms**2) < Z * se_tip
        var, var_ref = np.diag(p.cov_pose), np.diag(ref.cov_pose)
        assert np.all(np.abs(var / var_ref - 1) < Z * np.sqrt(2 / n))
    fle = np.sqrt(3 * (0.254**2 + 0.15**2))
    np.testing.assert_allclose(tre(SIX, tip, fle), ref.target_rms, rtol=1e-10)
    p = predict_pose_error(SIX, 0.254, 0.15, method="monte_carlo", rng=rng, n_samples=200,
                           estimator="svd")
    assert p.n_samples == 200


def test_predict_bad_input():
    with pytest.raises(ArgumentTypeError, match="rng"):
        predict_pose_error(SIX, 0.1, 0.1, method="monte_carlo")
    with pytest.raises(ArgumentTypeError, match="rng"):
        predict_pose_error(SIX, 0.1, 0.1, method="monte_carlo", rng=0)
    with pytest.raises(InvalidValueError, match="method"):
        predict_pose_error(SIX, 0.1, 0.1, method="exact")
    with pytest.raises(InvalidValueError, match="estimator"):
        predict_pose_error(SIX, 0.1, 0.1, estimator="qr")
    with pytest.raises(InsufficientDataError):
        predict_pose_error(SIX[:2], 0.1, 0.1, method="covariance")
    with pytest.raises(DegenerateGeometryError):
        predict_pose_error(np.outer(np.arange(4.0), [1, 1, 0]), 0.1, 0.1, method="covariance")
    with pytest.raises(InvalidValueError):
        predict_pose_error(SIX, -0.1, 0.1, method="covariance")
    with pytest.raises(NotARotationError):
        predict_pose_error(SIX, 0.1, 0.1, R=2 * np.eye(3), method="covariance")
    with pytest.raises(NotARotationError):
        pose_covariance(SIX, 0.1, 0.2, R=2 * np.eye(3))
    with pytest.raises(InvalidValueError):
        predict_pose_error(SIX, 0.1, 0.1, rng=np.random.default_rng(0), n_samples=1)
    with pytest.raises(InvalidValueError, match="unweighted"):
        predict_pose_error(SIX, 0.1, 0.1, rng=np.random.default_rng(0), weights=np.ones(6))


def test_validity_ratio():
    size = np.sqrt(((SIX - SIX.mean(0)) ** 2).sum(1).mean())
    assert np.isclose(validity_ratio(SIX, 0.3, 0.4), 0.5 / size, rtol=1e-12)
    assert np.isclose(validity_ratio(SIX * 1e-6, 0.3e-6, 0.4e-6), 0.5 / size, rtol=1e-9)
    assert np.isclose(validity_ratio(SIX, np.diag([0.1, 0.3, 0.2]) ** 2, 0.4), 0.5 / size)


# ---------------------------------------------------------------- command line


def _write(tmp_path, text, name="layout.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _layout(tmp_path, lay=SIX, name="layout.csv"):
    rows = "\n".join(",".join(repr(float(v)) for v in r) for r in lay)
    return _write(tmp_path, "x,y,z\n" + rows, name)


def test_cli_ok(tmp_path, capsys):
    path = _layout(tmp_path)
    assert main([path, "--sigma-probe", "0.254", "--sigma-tracker", "0.15", "--tip", "0,0,150",
                 "--samples", "300"]) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    for word in ("first order", "Monte Carlo, SVD", "Monte Carlo, Horn", "closed-form",
                 "Fitzpatrick TRE"):
        assert word in cap.out
    np.testing.assert_allclose(read_layout(path), SIX)
    # the closed-form row is the library's prediction
    p = predict_pose_error(SIX, 0.254, 0.15, method="covariance", target=[0, 0, 150])
    row = next(line for line in cap.out.splitlines() if line.startswith("closed-form"))
    assert f"{p.mean_error:.4f}" in row and f"{p.target_rms:.4f}" in row
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--tip", "-110,0,-5",
                 "--samples", "100", "--seed", "3"]) == 0
    assert "tip RMS" in capsys.readouterr().out
    # zero errors in one frame are allowed (the library accepts them)
    assert main([path, "--sigma-probe", "0", "--sigma-tracker", "0.1", "--samples", "50"]) == 0


def _table_columns(out):
    lines = [line for line in out.splitlines() if line.startswith(("method", "first", "Monte",
                                                                   "closed"))]
    assert len(lines) == 5 and len({len(line) for line in lines}) == 1
    return lines


def test_cli_warns_beyond_the_validity_limit_and_keeps_columns(tmp_path, capsys):
    # markers 1e-9 mm apart: sigma is 1e8 times the size; first order and Monte Carlo disagree
    tiny = _layout(tmp_path, SIX * 1e-9, "tiny.csv")
    assert main([tiny, "--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--samples", "200"]) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith("warning:") and "validity limit" in cap.err
    assert len(cap.err.strip().splitlines()) == 1
    lines = _table_columns(cap.out)
    assert all(len(line.split("  ")) >= 9 for line in lines)
    # just inside the limit: no warning
    size = np.sqrt(((SIX - SIX.mean(0)) ** 2).sum(1).mean())
    s = 0.99 * VALIDITY_LIMIT * size / np.sqrt(2)
    path = _layout(tmp_path)
    sig = repr(float(s))
    assert main([path, "--sigma-probe", sig, "--sigma-tracker", sig, "--samples", "50"]) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    _table_columns(cap.out)
    s = 1.01 * VALIDITY_LIMIT * size / np.sqrt(2)
    sig = repr(float(s))
    assert main([path, "--sigma-probe", sig, "--sigma-tracker", sig, "--samples", "50"]) == 0
    assert "warning" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, line, msg",
    [
        ("1,2,3\n4,5\n7,8,9\n", 2, "3 columns"),
        ("1,2,3\n4,a,6\n7,8,9\n1,1,1\n", 2, "not numeric"),
        ("1,a,3\n4,5,6\n7,8,9\n1,1,1\n", 1, "not numeric"),
        ("x,y,z\nu,v,w\n4,5,6\n7,8,9\n1,1,1\n", 2, "not numeric"),
        ("1,2,3\nnan,5,6\n7,8,0\n1,1,1\n", 2, "finite"),
        ("1,2,3\n4,inf,6\n7,8,0\n1,1,1\n", 2, "finite"),
    ],
)
def test_cli_bad_rows_name_file_and_line(tmp_path, capsys, text, line, msg):
    path = _write(tmp_path, text)
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:")
    assert path in err and f"line {line}" in err and msg in err
    assert cap.out == ""
    with pytest.raises(DataFormatError, match=f"line {line}"):
        read_layout(path)


@pytest.mark.parametrize(
    "text, msg",
    [
        ("# only two\n1,2,3\n4,5,6\n", "K >= 3"),
        ("0,0,0\n1,1,1\n2,2,2\n3,3,3\n", "the 4 markers are collinear"),
        ("5,5,5\n5,5,5\n5,5,5\n", "coincident"),
        ("", "K >= 3"),
    ],
)
def test_cli_bad_layouts(tmp_path, capsys, text, msg):
    path = _write(tmp_path, text)
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and path in err and msg in err
    assert "first bad sets" not in err and "[[" not in err


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--sigma-probe", "-1", "--sigma-tracker", "0.1"], "--sigma-probe"),
        (["--sigma-probe", "abc", "--sigma-tracker", "0.1"], "not a number"),
        (["--sigma-probe", "nan", "--sigma-tracker", "0.1"], "--sigma-probe"),
        (["--sigma-probe", "1e200", "--sigma-tracker", "0.1"], "too large"),
        (["--sigma-probe", "0.1"], "required"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--tip", "nan,0,0"], "--tip"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--tip", "1,2"], "--tip"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--tip", "1,2,x"], "--tip"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--seed", "-1"], "--seed"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--seed", "1.5"], "--seed"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--samples", "1"], "--samples"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--samples", "1e9"], "--samples"),
        (["--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--bogus"], "unrecognized"),
    ],
)
def test_cli_bad_arguments(tmp_path, capsys, args, msg):
    path = _layout(tmp_path)
    assert main([path] + args) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:") and msg in err
    assert cap.out == ""


def test_cli_unreadable_files(tmp_path, capsys):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x81binary")
    assert main([str(p), "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "UTF-8" in err and str(p) in err
    assert main([str(tmp_path / "nope.csv"), "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot read" in err and "nope.csv" in err
    assert main([str(tmp_path), "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    assert "cannot read" in capsys.readouterr().err


def test_cli_huge_sigma_is_one_line(tmp_path, capsys):
    # large but representable: either a prediction with the validity warning, or one error line
    path = _layout(tmp_path)
    code = main([path, "--sigma-probe", "1e140", "--sigma-tracker", "0.1", "--samples", "50"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code in (0, 1) and len(err) == 1
    assert err[0].startswith("warning:" if code == 0 else "error:")


def test_cli_subprocess(tmp_path):
    path = _layout(tmp_path)
    src = Path(__file__).resolve().parents[1] / "src"
    res = subprocess.run(
        [sys.executable, "-m", "pcvnotes.probes", path, "--sigma-probe", "0.25",
         "--sigma-tracker", "0.15", "--samples", "200"],
        capture_output=True, text=True, timeout=120, env={"PYTHONPATH": str(src)},
    )
    assert res.returncode == 0, res.stderr
    assert "closed-form covariance" in res.stdout
    bad = _write(tmp_path, "1,2,3\n", "bad.csv")
    res = subprocess.run(
        [sys.executable, "-m", "pcvnotes.probes", bad, "--sigma-probe", "0.25",
         "--sigma-tracker", "0.15", "--seed", "-1"],
        capture_output=True, text=True, timeout=120, env={"PYTHONPATH": str(src)},
    )
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--seed" in res.stderr
    res = subprocess.run(
        [sys.executable, "-m", "pcvnotes.probes", bad, "--sigma-probe", "0.25",
         "--sigma-tracker", "0.15"],
        capture_output=True, text=True, timeout=120, env={"PYTHONPATH": str(src)},
    )
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "bad.csv" in res.stderr
    assert "Traceback" not in res.stderr


# ---------------------------------------------------------------- contradictions with the paper


def test_printed_eigen_relations_of_appendix_a2():
    # (33): Q^T = H^T H does not have the u_m as eigenvectors (H H^T does); (56): U^T H = Gamma V^T
    rng = np.random.default_rng(15)
    H = rng.normal(size=(3, 3))
    U, s, Vt = np.linalg.svd(H)
    Q = H.T @ H
    assert not np.allclose(Q.T @ U, U * s**2)
    np.testing.assert_allclose(H @ H.T @ U, U * s**2, atol=1e-12)
    assert not np.allclose(U.T @ H, np.diag(s) @ Vt.T)
    np.testing.assert_allclose(U.T @ H, np.diag(s) @ Vt, atol=1e-12)


def test_mean_error_is_scale_invariant_to_first_order():
    # Fig. 2 of the paper: E (16) at fixed sigma does not fall with the probe size
    rng = np.random.default_rng(16)
    R, _ = random_pose(rng)
    e = [predict_pose_error(SIX * sc, 0.1, 0.1, R=R, method="covariance").mean_error
         for sc in (0.1, 1, 10, 100)]
    np.testing.assert_allclose(e, e[0], rtol=1e-10)
    tip = [predict_pose_error(SIX * sc, 0.1, 0.1, R=R, method="covariance",
                              target=[0, 0, 200]).target_rms for sc in (1, 10)]
    assert tip[1] < 0.5 * tip[0]


@settings(max_examples=30, deadline=None)
@given(K=st.integers(3, 12), seed=st.integers(0, 2**31 - 1))
def test_rms_marker_error_is_layout_free_and_bounds(K, seed):
    rng = np.random.default_rng(seed)
    lay = rng.normal(size=(K, 3)) * rng.uniform(1, 100, size=3)
    sp_, s_t = rng.uniform(0.01, 1, size=2)
    p = predict_pose_error(lay, sp_, s_t, R=so3_exp(rng.normal(size=3)), method="covariance")
    s = np.hypot(sp_, s_t)
    np.testing.assert_allclose(p.rms_error, s * np.sqrt(6 / K), rtol=1e-9)
    assert 2 * np.sqrt(2 / np.pi) * s / np.sqrt(K) * (1 - 1e-12) <= p.mean_error
    # the sharper upper bound: E|e_k| <= 2 sqrt(2/(3 pi)) sqrt(E|e_k|^2) (isotropic is the
    # extreme spectrum), then Jensen over the markers: E <= 4 sigma / sqrt(pi K)
    assert p.mean_error <= 4 * s / np.sqrt(np.pi * K) * (1 + 1e-12)


def test_paper_probe1_prediction_violates_the_lower_bound():
    # Sect. 4.2: K = 6, dx = 0.254 mm, dy = 0.15 mm; predicted E = 0.105 mm
    for f in (1.0, 1 / np.sqrt(3)):  # sigma per axis, or the RMS 3D error
        s = np.hypot(0.254, 0.15) * f
        assert 2 * np.sqrt(2 / np.pi) * s / np.sqrt(6) > 0.105


def test_collinearity_criterion_is_scale_free():
    base = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]])
    for scale, shift in ((1.0, 0.0), (1e-6, 0.0), (1e6, 1e7)):
        ok = base * scale + shift + [[0, 0, 0], [0, 1e-4 * scale, 0], [0, 0, 0], [0, 0, 0]]
        bad = base * scale + shift + [[0, 0, 0], [0, 1e-9 * scale, 0], [0, 0, 0], [0, 0, 0]]
        absolute_orientation(ok, ok)
        with pytest.raises(DegenerateGeometryError):
            absolute_orientation(bad, bad)
    assert COLLINEAR_RTOL == 1e-6


def test_results_do_not_depend_on_origin_and_unit():
    rng = np.random.default_rng(22)
    R, T = random_pose(rng)
    x = SIX + rng.normal(size=(50, 6, 3)) * 0.5
    y = SIX @ R.T + T + rng.normal(size=(50, 6, 3)) * 0.5
    R0, T0 = absolute_orientation(x, y)
    for s, t in ((1.0, 1e7), (1e-6, 0.0), (1e6, 0.0), (1e6, 1e7)):
        R1, T1 = absolute_orientation(s * x + t, s * y + t)
        np.testing.assert_allclose(R1, R0, atol=1e-8)
        # T transforms as T' = s T + t - R t
        np.testing.assert_allclose(T1, s * T0 + t - np.einsum("nij,j->ni", R0, np.full(3, t)),
                                   atol=1e-8 * max(s, 1) * (1 + abs(t) / 1e3))
    c0 = pose_covariance(SIX, 0.2, 0.1, R=R)
    for s in (1e-6, 1e6):
        c1 = pose_covariance(s * SIX, 0.2 * s, 0.1 * s, R=R)
        np.testing.assert_allclose(c1[:3, :3], c0[:3, :3], rtol=1e-9)
        np.testing.assert_allclose(c1[3:, 3:], s**2 * c0[3:, 3:], rtol=1e-9)
    assert np.isclose(so3_log(R0[0] @ R0[0].T) @ np.ones(3), 0)
