"""Tests of pcvnotes.probes: absolute orientation, first-order propagation, covariance, TRE, CLI."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import DegenerateGeometryError, InsufficientDataError, ShapeError
from pcvnotes.errors import CovarianceError, NonFiniteError
from pcvnotes.lie import skew, so3_exp
from pcvnotes.probes import (
    absolute_orientation,
    cross_covariance,
    expected_norm,
    first_order_pose,
    main,
    marker_covariances,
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
)
from pcvnotes.stats import test_covariance as cov_test

SIX = np.array([[0, 0, 0], [60, 0, 5], [0, 45, -5], [-40, 10, 20], [25, -35, 10], [10, 20, 40.0]])
TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1.0]]) * 30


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


def test_svd_equals_horn_on_noisy_batch():
    rng = np.random.default_rng(1)
    R, T = random_pose(rng)
    x = SIX + rng.normal(size=(500, 6, 3))
    y = SIX @ R.T + T + rng.normal(size=(500, 6, 3))
    Ra, Ta = absolute_orientation(x, y)
    Rb, Tb = absolute_orientation(x, y, method="horn")
    assert Ra.shape == (500, 3, 3) and Ta.shape == (500, 3)
    np.testing.assert_allclose(Ra, Rb, atol=1e-12)
    np.testing.assert_allclose(Ta, Tb, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(Ra), 1.0, atol=1e-12)


def _cost(x, y, R, T):
    return ((y - x @ np.swapaxes(R, -1, -2) - T[..., None, :]) ** 2).sum(axis=(-1, -2))


def test_det_correction_on_reflected_data():
    # y is a mirror image of x: the orthogonal Procrustes optimum is a reflection; the det
    # correction (23) returns the best proper rotation, the same as Horn's method.
    rng = np.random.default_rng(2)
    x = rng.normal(size=(6, 3)) * 30
    y = x * np.array([1, 1, -1]) + rng.normal(size=(6, 3)) * 0.1
    H, _, _ = cross_covariance(x, y)
    U, _, Vt = np.linalg.svd(H)
    assert np.linalg.det(Vt.T @ U.T) < 0
    R, T = absolute_orientation(x, y)
    assert np.isclose(np.linalg.det(R), 1.0)
    Rh, Th = absolute_orientation(x, y, method="horn")
    np.testing.assert_allclose(R, Rh, atol=1e-10)
    # no proper rotation does better (random ones, plus small perturbations of the optimum)
    Rs = np.concatenate([so3_exp(rng.normal(size=(2000, 3)) * 2),
                         so3_exp(rng.normal(size=(2000, 3)) * 1e-3) @ R])
    Ts = y.mean(0) - x.mean(0) @ np.swapaxes(Rs, -1, -2)
    assert _cost(x, y, R, T) <= _cost(x, y, Rs, Ts).min() + 1e-9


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


def test_planar_layout_is_fine():
    x = np.array([[0, 0, 0], [50, 0, 0], [0, 30, 0], [20, 20, 0.0]])
    rng = np.random.default_rng(4)
    R, T = random_pose(rng)
    R2, _ = absolute_orientation(x, x @ R.T + T)
    np.testing.assert_allclose(R2, R, atol=1e-10)


def test_bad_input():
    x = SIX
    with pytest.raises(InsufficientDataError):
        absolute_orientation(x[:2], x[:2])
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        absolute_orientation(line, line)
    with pytest.raises(DegenerateGeometryError, match="coincident"):
        absolute_orientation(np.ones((4, 3)), np.ones((4, 3)))
    with pytest.raises(DegenerateGeometryError):
        absolute_orientation(x, np.outer(np.arange(6.0), [1, 0, 0]))
    with pytest.raises(ShapeError):
        absolute_orientation(x, x[:5])
    with pytest.raises(ShapeError):
        absolute_orientation(x[:, :2], x[:, :2])
    with pytest.raises(ShapeError):
        absolute_orientation(x, x, weights=-np.ones(6))
    with pytest.raises(NonFiniteError):
        absolute_orientation(x, x * np.nan)
    with pytest.raises(ValueError, match="method"):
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


def test_first_order_pose_is_second_order_close_to_exact():
    rng = np.random.default_rng(8)
    R, T = random_pose(rng)
    y = SIX @ R.T + T
    z1, z2 = rng.normal(size=(2, 200, 6, 3))
    errs = []
    for s in (0.1, 0.05):
        R1, T1 = first_order_pose(SIX, y, s * z1, s * z2)
        Rp, Tp = first_order_pose(SIX, y, s * z1, s * z2, form="paper")
        R2, T2 = absolute_orientation(SIX + s * z1, y + s * z2)
        errs.append(np.abs(T1 - T2).max())
        np.testing.assert_allclose(R1, R2, atol=50 * s**2 * 1e-3)
        assert np.abs(Rp - R1).max() < 1e-3 * s**2 * 50
    ratio = errs[0] / errs[1]
    assert 3.0 < ratio < 5.0  # quadratic: halving sigma quarters the difference


def test_first_order_pose_bad_input():
    with pytest.raises(ShapeError):
        first_order_pose(SIX, SIX, np.zeros((5, 3)), np.zeros((6, 3)))
    with pytest.raises(ValueError, match="form"):
        first_order_pose(SIX, SIX, np.zeros((6, 3)), np.zeros((6, 3)), form="x")


# ---------------------------------------------------------------- covariance


def test_sandwich_equals_gauss_markov_for_isotropic_noise():
    rng = np.random.default_rng(9)
    R, _ = random_pose(rng)
    a = pose_covariance(SIX, 0.25, 0.15, R=R)
    b = pose_covariance(SIX, 0.25, 0.15, R=R, model="gauss_markov")
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-16)
    # anisotropic: the SVD estimator is no longer best; BLUE is smaller (Loewner order)
    cov_t = np.diag([0.1, 0.1, 0.5]) ** 2
    a = pose_covariance(SIX, 0.05, cov_t, R=R)
    b = pose_covariance(SIX, 0.05, cov_t, R=R, model="gauss_markov")
    assert np.linalg.eigvalsh(a - b).min() > -1e-15
    assert np.linalg.eigvalsh(a - b).max() > 1e-6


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
    # power: the same test rejects a covariance whose standard deviations are 10 % too large
    assert not cov_test(theta, 1.21 * cov, mean=np.zeros(6), alpha=0.001).accepted


def test_covariance_invariances():
    rng = np.random.default_rng(11)
    R, _ = random_pose(rng)
    a = pose_covariance(SIX, 0.2, 0.1, R=R)
    # rotating the probe rotates both blocks of the covariance
    G = np.kron(np.eye(2), R)
    b = pose_covariance(SIX, 0.2, 0.1)
    np.testing.assert_allclose(a, G @ b @ G.T, atol=1e-14)
    # TRE at a point does not depend on where the probe origin is
    shift = np.array([30.0, -20, 7])
    tgt = np.array([10.0, 50, 100])
    c1 = point_error_covariance(b, tgt)
    c2 = point_error_covariance(pose_covariance(SIX - shift, 0.2, 0.1), tgt - shift)
    np.testing.assert_allclose(c1, c2, atol=1e-14)


def test_marker_covariances_checks():
    assert marker_covariances(0.5, 4).shape == (4, 3, 3)
    with pytest.raises(CovarianceError):
        marker_covariances(-1.0, 4)
    with pytest.raises(CovarianceError):
        marker_covariances(np.diag([1.0, -1, 1]), 4)
    with pytest.raises(ShapeError):
        marker_covariances(np.ones((2, 3, 3)), 4)


def test_expected_norm():
    rng = np.random.default_rng(12)
    np.testing.assert_allclose(expected_norm(4 * np.eye(3)), 2 * 2 * np.sqrt(2 / np.pi), rtol=1e-13)
    # 1D limit (singular covariance): E|z| = sqrt(2/pi); zero covariance: 0
    np.testing.assert_allclose(expected_norm(np.diag([1.0, 0, 0])), np.sqrt(2 / np.pi), rtol=1e-13)
    assert expected_norm(np.zeros((3, 3))) == 0
    # 2D limit: E|z| of a 2D standard normal (Rayleigh mean) = sqrt(pi/2)
    np.testing.assert_allclose(expected_norm(np.diag([0, 1.0, 1])), np.sqrt(np.pi / 2), rtol=1e-13)
    M = rng.normal(size=(3, 3))
    cov = M @ M.T
    z = rng.standard_normal((400000, 3)) @ np.linalg.cholesky(cov).T
    n = np.linalg.norm(z, axis=1)
    assert abs(expected_norm(cov) - n.mean()) < 4 * n.std() / np.sqrt(n.size)
    assert expected_norm(np.stack([cov, 2 * cov])).shape == (2,)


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
    assert np.all(f > 0)


def test_predict_methods_agree():
    rng = np.random.default_rng(14)
    R, T = random_pose(rng)
    tip = np.array([0, 0, 150.0])
    ps = {m: predict_pose_error(SIX, 0.254, 0.15, R=R, T=T, method=m, rng=rng, n_samples=20000,
                                target=tip)
          for m in ("first_order", "monte_carlo", "covariance")}
    ref = ps["covariance"]
    assert ref.n_samples == 0
    for p in ps.values():
        # E is a mean of 20000 draws: its relative standard error is well below 1 %
        assert abs(p.mean_error - ref.mean_error) < 0.02 * ref.mean_error
        assert abs(p.rms_error - ref.rms_error) < 0.02 * ref.rms_error
        assert abs(p.target_rms - ref.target_rms) < 0.03 * ref.target_rms
        np.testing.assert_allclose(p.rotation_std, ref.rotation_std, rtol=0.05)
        np.testing.assert_allclose(p.translation_std, ref.translation_std, rtol=0.05)
    fle = np.sqrt(3 * (0.254**2 + 0.15**2))
    np.testing.assert_allclose(tre(SIX, tip, fle), ref.target_rms, rtol=1e-10)
    p = predict_pose_error(SIX, 0.254, 0.15, method="monte_carlo", rng=rng, n_samples=200,
                           estimator="horn")
    assert p.n_samples == 200


def test_predict_bad_input():
    with pytest.raises(ValueError, match="rng"):
        predict_pose_error(SIX, 0.1, 0.1, method="monte_carlo")
    with pytest.raises(ValueError, match="method"):
        predict_pose_error(SIX, 0.1, 0.1, method="exact")
    with pytest.raises(InsufficientDataError):
        predict_pose_error(SIX[:2], 0.1, 0.1, method="covariance")
    with pytest.raises(DegenerateGeometryError):
        predict_pose_error(np.outer(np.arange(4.0), [1, 1, 0]), 0.1, 0.1, method="covariance")
    with pytest.raises(CovarianceError):
        predict_pose_error(SIX, -0.1, 0.1, method="covariance")


# ---------------------------------------------------------------- command line


def _write(tmp_path, text, name="layout.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_cli_ok(tmp_path, capsys):
    path = _write(tmp_path, "x,y,z\n" + "\n".join(",".join(str(v) for v in r) for r in SIX))
    assert main([path, "--sigma-probe", "0.254", "--sigma-tracker", "0.15", "--tip", "0,0,150",
                 "--samples", "300"]) == 0
    out = capsys.readouterr().out
    for word in ("first order", "Monte Carlo, SVD", "Monte Carlo, Horn", "closed-form",
                 "Fitzpatrick TRE"):
        assert word in out
    np.testing.assert_allclose(read_layout(path), SIX)
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--tip", "-110,0,-5",
                 "--samples", "100"]) == 0
    assert "tip RMS" in capsys.readouterr().out


@pytest.mark.parametrize(
    "text, msg",
    [
        ("1,2,3\n4,5\n7,8,9\n", "3 columns"),
        ("1,2,3\n4,a,6\n7,8,9\n1,1,1\n", "not numeric"),
        ("1,a,3\n4,5,6\n7,8,9\n1,1,1\n", "not numeric"),
        ("x,y,z\nu,v,w\n4,5,6\n7,8,9\n1,1,1\n", "not numeric"),
        ("1,2,3\n4,5,6\n", "K >= 3"),
        ("0,0,0\n1,1,1\n2,2,2\n3,3,3\n", "collinear"),
        ("", "K >= 3"),
    ],
)
def test_cli_bad_files(tmp_path, capsys, text, msg):
    path = _write(tmp_path, text)
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) != 0
    assert msg in capsys.readouterr().err


@pytest.mark.parametrize("sp, s_t", [("0", "0.1"), ("0.1", "-1"), ("abc", "0.1")])
def test_cli_bad_sigma(tmp_path, capsys, sp, s_t):
    path = _write(tmp_path, "\n".join(",".join(str(v) for v in r) for r in SIX))
    assert main([path, "--sigma-probe", sp, "--sigma-tracker", s_t]) != 0
    err = capsys.readouterr().err
    assert "sigma" in err or "number" in err


def test_cli_binary_and_nan_files(tmp_path, capsys):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x81binary")
    assert main([str(p), "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    assert "cannot read" in capsys.readouterr().err
    path = _write(tmp_path, "1,2,3\nnan,5,6\n7,8,0\n1,1,1\n")
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    assert "NaN" in capsys.readouterr().err


def test_cli_missing_file_and_bad_tip(tmp_path, capsys):
    assert main([str(tmp_path / "nope.csv"), "--sigma-probe", "0.1", "--sigma-tracker", "0.1"]) == 1
    assert "cannot read" in capsys.readouterr().err
    path = _write(tmp_path, "\n".join(",".join(str(v) for v in r) for r in SIX))
    assert main([path, "--sigma-probe", "0.1", "--sigma-tracker", "0.1", "--tip", "1,2"]) != 0


def test_cli_subprocess(tmp_path):
    path = _write(tmp_path, "\n".join(",".join(str(v) for v in r) for r in SIX))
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
         "--sigma-tracker", "0.15"],
        capture_output=True, text=True, timeout=120, env={"PYTHONPATH": str(src)},
    )
    assert res.returncode != 0 and "error" in res.stderr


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
    assert p.mean_error <= s * np.sqrt(6 / K) * (1 + 1e-12)


def test_paper_probe1_prediction_violates_the_lower_bound():
    # Sect. 4.2: K = 6, dx = 0.254 mm, dy = 0.15 mm; predicted E = 0.105 mm
    for f in (1.0, 1 / np.sqrt(3)):  # sigma per axis, or the RMS 3D error
        s = np.hypot(0.254, 0.15) * f
        assert 2 * np.sqrt(2 / np.pi) * s / np.sqrt(6) > 0.105
