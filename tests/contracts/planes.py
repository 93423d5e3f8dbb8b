"""Contracts of pcvnotes.planes (notes 6, 7, 8).

Invariance: every estimator is run on its data, on the data moved by 1e7 (every point, every
plane) and on the data in units 1e-6 and 1e6 times as large; the estimates, transformed back,
must agree with the stated accuracy. The accuracies are what double precision allows: a
coordinate of 1e7 carries an absolute rounding of about 2e-9, which limits directions to about
1e-9 rad for data of unit extent; we allow 1e-7 (normals, rotations) and, for positions,
1e-14 of the shift plus 1e-7 of the extent. Under a change of unit alone results agree to
1e-9 relative.
"""

import numpy as np

from contracts import Contract, rotation
from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NotARotationError,
    ShapeError,
)
from pcvnotes import planes as pl
from pcvnotes.lie import so3_exp

SHIFT = np.array([1e7, -2e7, 3e6])
SHIFT_P = np.array([-5e6, 1e7, 2e7])
UNITS = (1e-6, 1e6)
Q0 = rotation(4)
VAR = np.array([1e-4, 1e-4, 4e-4])


def _points(n=20, seed=0, noise=1e-2):
    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1, 1, n), noise * rng.standard_normal(n)]
    return P @ Q0.T + np.array([1.0, 2.0, 3.0])


def _plane():
    return pl.CentroidPlane(np.array([1.0, 2.0, 3.0]), Q0, VAR)


def _frames(n, seed=1):
    rng = np.random.default_rng(seed)
    N = rng.standard_normal((n, 3)) + np.array([0, 0, 0.0])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    q1 = np.cross(N, [0.3, 0.5, 0.8])
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    return np.stack([q1, np.cross(N, q1), N], -1)


def _pairs(n=6, seed=2, noise=1e-3):
    rng = np.random.default_rng(seed)
    N = rng.standard_normal((n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    A = np.c_[N, -rng.uniform(-1, 1, n)]
    H = pl.similarity_matrix(so3_exp(np.array([0.3, -0.2, 0.6])), np.array([0.5, -1.0, 2.0]),
                             1.4)
    Ap = pl.transform_planes(H, A)
    return A + noise * rng.standard_normal(A.shape), Ap + noise * rng.standard_normal(A.shape)


def _moved(A, t, k=1.0):
    """Planes of points moved by t, then measured in units 1/k (X -> k (X + t))."""
    A = np.asarray(A, dtype=float)
    return np.concatenate([A[..., :3], (k * (A[..., 3] - A[..., :3] @ t))[..., None]], -1)


def _close(a, b, atol, what):
    assert np.allclose(a, b, rtol=0, atol=atol), (what, np.max(np.abs(np.asarray(a) - b)))


def _same_plane(N1, N2, atol=1e-7):
    assert np.all(np.abs(np.abs(np.sum(N1 * N2, -1)) - 1) < atol), (N1, N2)


# -- invariance checks -------------------------------------------------------------------------

def _fit_isotropic_invariance(fn):
    P = _points()
    f0 = fn(X=P, sigma=0.01)
    for t in (SHIFT, -10 * SHIFT):
        f = fn(X=P + t, sigma=0.01)
        _same_plane(f.normal, f0.normal, 1e-12)
        _close(f.X0 - t, f0.X0, 1e-14 * np.abs(t).max(), "centroid")
        assert np.allclose(f.var, f0.var, rtol=1e-6)
    for k in UNITS:
        f = fn(X=k * P, sigma=0.01 * k)
        _same_plane(f.normal, f0.normal, 1e-12)
        assert np.allclose(f.var / [k**2, 1, 1], f0.var, rtol=1e-9)


def _moments_invariance(fn):
    P = _points()
    m0 = fn(X=P, origin=np.zeros(3))
    m1 = fn(X=P + SHIFT, origin=SHIFT)
    assert np.allclose(m1, m0, rtol=1e-6, atol=1e-8 * np.abs(m0).max())


def _from_moments_invariance(fn):
    P = _points()
    f0 = fn(m=pl.plane_moments(P))
    f1 = fn(m=pl.plane_moments(P + SHIFT, origin=SHIFT), origin=SHIFT)
    _same_plane(f1.normal, f0.normal, 1e-9)
    _close(f1.X0 - SHIFT, f0.X0, 1e-14 * 3e7, "centroid")


def _homogeneous_invariance(fn):
    X0 = np.array([1.0, 2.0, 3.0])
    b0 = fn(A=pl.homogeneous_from_centroid(X0, Q0[:, 2]),
            cov_A=pl.homogeneous_covariance(X0, Q0, VAR))
    for t, k in ((SHIFT / 1e3, 1.0), (np.zeros(3), 1e-6), (np.zeros(3), 1e6)):
        X = k * (X0 + t)
        b = fn(A=pl.homogeneous_from_centroid(X, Q0[:, 2]),
               cov_A=pl.homogeneous_covariance(X, Q0, VAR * [k**2, 1, 1]))
        _close(b.X0 / k - t, b0.X0, 1e-9 * (1 + np.abs(t).max()), "centroid")
        # the distance variance is a difference of terms |X0|^2 times larger: digits lost
        assert np.allclose(b.var / [k**2, 1, 1], b0.var, rtol=1e-6 + 1e-15 * np.sum(t**2) / 1e-4)


def _conditioning_invariance(fn):
    P = _points()
    M0 = fn(X=P)
    for t, k in ((SHIFT, 1.0), (np.zeros(3), 1e-6), (np.zeros(3), 1e6)):
        M = fn(X=k * (P + t))
        Xc0 = P @ M0[:3, :3].T + M0[:3, 3]
        Xc = k * (P + t) @ M[:3, :3].T + M[:3, 3]
        _close(Xc, Xc0, 1e-8, "conditioned points")


def _correlated_invariance(multi):
    def check(fn):
        P = _points(12)
        cov = 1e-4 * np.eye(36)
        kw = {"labels": np.r_[np.zeros(6, int), np.ones(6, int)]} if multi else {}
        if multi:
            P = P.copy()
            P[6:] = P[6:] @ so3_exp(np.array([0.8, 0, 0])).T
        f0 = fn(X=P, cov=cov, **kw)
        for t, k in ((SHIFT, 1.0), (np.zeros(3), 1e-6), (np.zeros(3), 1e6)):
            f = fn(X=k * (P + t), cov=k**2 * cov, **kw)
            # back to the original frame X = X'/k - t: A = [N; (A_4 + k N^T t) / k] up to scale
            A = f.A
            A4 = (A[..., 3] + k * (A[..., :3] @ t)) / k
            Aback = np.concatenate([A[..., :3], A4[..., None]], -1)
            Aback = Aback / np.linalg.norm(Aback[..., :3], axis=-1, keepdims=True)
            A0 = f0.A / np.linalg.norm(f0.A[..., :3], axis=-1, keepdims=True)
            s = np.sign(np.sum(Aback[..., :3] * A0[..., :3], -1))[..., None]
            _close(s * Aback, A0, 1e-7, "plane")
            assert np.allclose(f.sigma0_sq, f0.sigma0_sq, rtol=1e-6)
    return check


def _similarity_invariance(fn, n=6):
    A, Ap = _pairs()
    A, Ap = A[:n], Ap[:n]
    R0, T0, l0 = fn(A=A, Ap=Ap)
    R1, T1, l1 = fn(A=_moved(A, SHIFT), Ap=_moved(Ap, SHIFT_P))
    _close(R1, R0, 1e-7, "rotation")
    _close(T1 - SHIFT_P + l1 * R1 @ SHIFT, T0, 1e-14 * 3e7, "translation")
    assert np.isclose(l1, l0, rtol=1e-7)
    for k in UNITS:
        R2, T2, l2 = fn(A=_moved(A, np.zeros(3), k), Ap=_moved(Ap, np.zeros(3), k))
        _close(R2, R0, 1e-12, "rotation")
        _close(T2 / k, T0, 1e-12, "translation")
        assert np.isclose(l2, l0, rtol=1e-12)


def _three_planes_invariance(fn):
    A, Ap = _pairs()
    A, Ap = A[:3], Ap[:3]
    R0, T0 = fn(A=A, Ap=Ap)
    R1, T1 = fn(A=_moved(A, SHIFT), Ap=_moved(Ap, SHIFT_P))
    _close(R1, R0, 1e-12, "rotation")
    _close(T1 - SHIFT_P + R1 @ SHIFT, T0, 1e-14 * 3e7, "translation")
    for k in UNITS:
        R2, T2 = fn(A=_moved(A, np.zeros(3), k), Ap=_moved(Ap, np.zeros(3), k))
        _close(R2, R0, 1e-12, "rotation")
        _close(T2 / k, T0, 1e-12, "translation")


def _translation_scale_invariance(fn):
    A, Ap = _pairs()
    R = pl.rotation_from_normals_sign_free(A[:, :3], Ap[:, :3])
    Ap = pl.orient_plane_pairs(A, Ap, R)
    T0, l0 = fn(A=A, Ap=Ap, R=R)
    T1, l1 = fn(A=_moved(A, SHIFT), Ap=_moved(Ap, SHIFT_P), R=R)
    _close(T1 - SHIFT_P + l1 * R @ SHIFT, T0, 1e-14 * 3e7, "translation")
    assert np.isclose(l1, l0, rtol=1e-7)


def _centroid_scene(n=5, seed=3):
    rng = np.random.default_rng(seed)
    Q = _frames(n, seed)
    X0 = rng.uniform(-2, 2, (n, 3))
    var = np.tile([1e-4, 4e-6, 1.6e-5], (n, 1))
    e = rng.standard_normal((n, 3)) * np.sqrt(var)
    return X0, Q, var, e


def _motion_invariance(fn):
    X0, Q, var, e = _centroid_scene()
    R, T = so3_exp(np.array([0.3, -0.4, 0.5])), np.array([1.0, 2.0, -1.0])
    Xa, Qa = pl.perturb_centroid_planes(X0, Q, e)
    Xb, Qb = pl.perturb_centroid_planes(X0 @ R.T + T, R @ Q, -e[::-1])
    R0, T0, r0 = fn(X0=Xa, Q=Qa, var=var, X0p=Xb, Qp=Qb, varp=var)
    R1, T1, r1 = fn(X0=Xa + SHIFT, Q=Qa, var=var, X0p=Xb + SHIFT_P, Qp=Qb, varp=var)
    _close(R1, R0, 1e-7, "rotation")
    _close(T1 - SHIFT_P + R1 @ SHIFT, T0, 1e-14 * 3e7 + 1e-7, "translation")
    for k in UNITS:
        sv = var * [k**2, 1, 1]
        R2, T2, r2 = fn(X0=k * Xa, Q=Qa, var=sv, X0p=k * Xb, Qp=Qb, varp=sv)
        _close(R2, R0, 1e-9, "rotation")
        _close(T2 / k, T0, 1e-9, "translation")
        assert np.allclose(r2.sigma0_sq, r0.sigma0_sq, rtol=1e-6)


def _direct_motion_invariance(fn):
    X0, Q, var, e = _centroid_scene()
    R, T = so3_exp(np.array([0.3, -0.4, 0.5])), np.array([1.0, 2.0, -1.0])
    Xa, Qa = pl.perturb_centroid_planes(X0, Q, e)
    N, Np = Qa[:, :, 2], (R @ Q)[:, :, 2]
    Xb = X0 @ R.T + T
    R0, T0 = fn(X0=Xa, N=N, X0p=Xb, Np=Np)
    R1, T1 = fn(X0=Xa + SHIFT, N=N, X0p=Xb + SHIFT_P, Np=Np)
    _close(R1, R0, 1e-12, "rotation")
    _close(T1 - SHIFT_P + R1 @ SHIFT, T0, 1e-14 * 3e7, "translation")
    for k in UNITS:
        R2, T2 = fn(X0=k * Xa, N=N, X0p=k * Xb, Np=Np)
        _close(T2 / k, T0, 1e-12, "translation")


def _mean_plane_invariance(fn):
    X0, Q, var, e = _mean_scene()
    m0, _ = fn(X0=X0, Q=Q, var=var)
    m1, _ = fn(X0=X0 + SHIFT, Q=Q, var=var)
    _same_plane(m1.normal, m0.normal)
    _close(np.sum(m1.normal * (m1.X0 - SHIFT - m0.X0)), 0.0, 1e-14 * 3e7, "offset")
    for k in UNITS:
        m2, _ = fn(X0=k * X0, Q=Q, var=var * [k**2, 1, 1])
        _same_plane(m2.normal, m0.normal, 1e-12)
        assert np.allclose(m2.var / [k**2, 1, 1], m0.var, rtol=1e-6)


def _mean_scene(n=5, seed=5):
    rng = np.random.default_rng(seed)
    X0 = np.c_[rng.uniform(-2, 2, (n, 2)), np.zeros(n)] @ Q0.T
    Q = np.broadcast_to(Q0, (n, 3, 3))
    var = np.tile(VAR, (n, 1))
    X0, Q = pl.perturb_centroid_planes(X0, Q, rng.standard_normal((n, 3)) * np.sqrt(var))
    return X0, Q, var, None


def _algebraic_mean_invariance(fn):
    X0, Q, var, _ = _mean_scene()
    A0, C0 = fn(A=pl.homogeneous_from_centroid(X0, Q[:, :, 2]),
                cov_A=pl.homogeneous_covariance(X0, Q, var))
    for t, k in ((SHIFT / 1e3, 1.0), (np.zeros(3), 1e-6), (np.zeros(3), 1e6)):
        X = k * (X0 + t)
        A1, C1 = fn(A=pl.homogeneous_from_centroid(X, Q[:, :, 2]),
                    cov_A=pl.homogeneous_covariance(X, Q, var * [k**2, 1, 1]))
        _same_plane(A1[:3], A0[:3], 1e-9)
        back = A1[3] / k + A1[:3] @ t
        _close(back, A0[3], 1e-9 * (1 + np.abs(t).max()), "distance")


# -- contracts ---------------------------------------------------------------------------------

def _two_step_cov_valid():
    X0, Q, var, _ = _centroid_scene(6, 7)
    R, T, lam = so3_exp(np.array([0.3, -0.5, 0.4])), np.array([2.0, -1.0, 0.5]), 1.3
    return {"X0": X0, "Q": Q, "var": var, "X0p": lam * X0 @ R.T + T, "Qp": R @ Q, "varp": var,
            "R": R, "T": T, "lam": lam}


def _motion_valid():
    X0, Q, var, e = _centroid_scene()
    R, T = so3_exp(np.array([0.3, -0.4, 0.5])), np.array([1.0, 2.0, -1.0])
    Xa, Qa = pl.perturb_centroid_planes(X0, Q, e)
    return {"X0": Xa, "Q": Qa, "var": var, "X0p": X0 @ R.T + T, "Qp": R @ Q, "varp": var}


PAIRS = {"A": "array", "Ap": "array"}

CONTRACTS = {
    "CentroidPlane": Contract(
        lambda: {"X0": np.array([1.0, 2.0, 3.0]), "Q": Q0, "var": VAR},
        {"X0": "array", "Q": "rotation", "var": "array"},
        bad=[("negative variance", {"var": [-1e-4, 1e-4, 1e-4]}, InvalidValueError)],
        batch=[("X0", "var")]),
    "plane_moments": Contract(
        lambda: {"X": _points()}, {"X": "points"},
        bad=[("negative weight", {"weights": -np.ones(20)}, InvalidValueError),
             ("weights of the wrong length", {"weights": np.ones(19)}, ShapeError),
             ("origin of length 2", {"origin": [0.0, 0.0]}, ShapeError)],
        invariance=_moments_invariance),
    "centroid_from_moments": Contract(
        lambda: {"m": pl.plane_moments(_points())}, {"m": "array"},
        bad=[("two points", {"m": pl.plane_moments(_points()[:2])}, InsufficientDataError),
             ("zero weight sum", {"m": np.r_[0.0, pl.plane_moments(_points())[1:]]},
              InsufficientDataError),
             ("non-integer count", {"m": np.r_[pl.plane_moments(_points())[:10], 2.5]},
              InvalidValueError),
             ("collinear points", {"m": pl.plane_moments(np.outer(np.arange(5.0), [1, 2, 3]))},
              DegenerateGeometryError),
             ("moments about an origin 1e8 away", {"m": pl.plane_moments(_points() + 1e8)},
              DegenerateGeometryError),
             ("too few points for the variance", {"m": pl.plane_moments(_points()[:3]),
                                                   "estimate_variance": True},
              InsufficientDataError)],
        invariance=_from_moments_invariance),
    "fit_plane_isotropic": Contract(
        lambda: {"X": _points(), "sigma": 0.01}, {"X": "points", "sigma": "positive"},
        bad=[("collinear points", {"X": np.outer(np.arange(5.0), [1, 2, 3]) + 1e7},
              DegenerateGeometryError),
             ("coincident points", {"X": np.full((5, 3), 3.0)}, DegenerateGeometryError),
             ("two points", {"X": _points()[:2]}, InsufficientDataError),
             ("sigma of the wrong length", {"sigma": np.ones(7)}, ShapeError)],
        invariance=_fit_isotropic_invariance),
    "centroid_jacobian": Contract(lambda: {"Q": Q0}, {"Q": "rotation"}),
    "centroid_covariance": Contract(
        lambda: {"Q": Q0, "var": VAR}, {"Q": "rotation", "var": "array"},
        bad=[("negative variance", {"var": -VAR}, InvalidValueError)], batch=[("Q", "var")]),
    "reduced_deviation": Contract(
        lambda: {"plane": _plane(), "X0": np.array([1.0, 2.0, 3.1]),
                 "N": Q0[:, 2] + [0.01, 0, 0]},
        {"X0": "array", "N": "array"},
        bad=[("plane not a CentroidPlane", {"plane": np.ones(3)}, ArgumentTypeError)],
        batch=[("X0", "N")]),
    "homogeneous_from_centroid": Contract(
        lambda: {"X0": np.array([1.0, 2.0, 3.0]), "N": Q0[:, 2]}, {"X0": "array", "N": "array"},
        bad=[("zero normal", {"N": np.zeros(3)}, DegenerateGeometryError)],
        batch=[("X0", "N")]),
    "homogeneous_covariance": Contract(
        lambda: {"X0": np.array([1.0, 2.0, 3.0]), "Q": Q0, "var": VAR},
        {"X0": "array", "Q": "rotation", "var": "array"},
        bad=[("negative variance", {"var": -VAR}, InvalidValueError)], batch=[("X0", "Q")]),
    "centroid_from_homogeneous": Contract(
        lambda: {"A": _plane().A, "cov_A": _plane().cov_A}, {"A": "array", "cov_A": "covsemi"},
        bad=[("plane at infinity", {"A": np.array([0, 0, 0, 1.0])}, DegenerateGeometryError),
             ("normal certain in one direction",
              {"cov_A": pl.homogeneous_covariance([1.0, 2, 3], Q0, [1e-4, 1e-4, 0.0])},
              CovarianceError)],
        batch=[("A", "cov_A")], invariance=_homogeneous_invariance),
    "plane_null_basis": Contract(
        lambda: {"A": np.array([0.1, 0.2, 0.9, -1.0])}, {"A": "array"},
        bad=[("zero vector", {"A": np.zeros(4)}, DegenerateGeometryError)]),
    "sample_plane_points": Contract(
        lambda: {"plane": _plane(), "n_points": 10, "extent": (2.0, 1.0), "sigma": 0.01,
                 "rng": np.random.default_rng(0), "size": 3},
        {"n_points": "count", "sigma": "nonneg", "rng": "rng", "extent": "array"},
        bad=[("plane not a CentroidPlane", {"plane": "a plane"}, ArgumentTypeError),
             ("negative extent", {"extent": (-1.0, 1.0)}, InvalidValueError),
             ("two points", {"n_points": 2}, InvalidValueError),
             ("negative size", {"size": -1}, InvalidValueError)]),
    "conditioning_matrix": Contract(
        lambda: {"X": _points()}, {"X": "points"},
        bad=[("coincident points far from the origin", {"X": np.full((5, 3), 1e7)},
              DegenerateGeometryError),
             ("one point", {"X": _points()[:1]}, InsufficientDataError)],
        invariance=_conditioning_invariance),
    "fit_plane_correlated": Contract(
        lambda: {"X": _points(8), "cov": 1e-4 * np.eye(24)}, {"X": "points", "cov": "cov"},
        bad=[("collinear points", {"X": np.outer(np.arange(8.0), [1, 2, 3])},
              DegenerateGeometryError),
             ("two points", {"X": _points(2), "cov": 1e-4 * np.eye(6)}, InsufficientDataError),
             ("cov of another size", {"cov": np.eye(21)}, ShapeError),
             ("tol zero", {"tol": 0.0}, InvalidValueError),
             ("maxiter 0", {"maxiter": 0}, InvalidValueError),
             ("zero A0", {"A0": np.zeros(4)}, DegenerateGeometryError)],
        invariance=_correlated_invariance(False)),
    "fit_planes_correlated": Contract(
        lambda: {"X": _points(8), "cov": 1e-4 * np.eye(24),
                 "labels": np.r_[np.zeros(4, int), np.ones(4, int)]},
        {"X": "points", "cov": "cov"},
        bad=[("fractional labels", {"labels": [0, 0, 0, 0, .5, .5, .5, .5]}, InvalidValueError),
             ("labels of the wrong length", {"labels": np.zeros(7, int)}, ShapeError),
             ("negative labels", {"labels": -np.ones(8, int)}, InvalidValueError),
             ("string labels", {"labels": np.array(["a"] * 8)}, ArgumentTypeError),
             ("a plane with two points", {"labels": np.r_[np.zeros(6, int), 1, 1]},
              InsufficientDataError),
             ("an empty plane index", {"labels": np.r_[np.zeros(4, int), 2 * np.ones(4, int)]},
              InsufficientDataError),
             ("block covariances (I, 3, 3), one not SPD",
              {"cov": np.r_[-np.eye(3)[None], np.tile(np.eye(3), (7, 1, 1))]}, CovarianceError)],
        invariance=_correlated_invariance(True)),
    "plane_pi_bar": Contract(lambda: {"A": np.array([0.1, 0.2, 0.9, -1.0])}, {"A": "array"}),
    "similarity_from_four_planes": Contract(
        lambda: dict(zip(("A", "Ap"), (a[:4] for a in _pairs()))), PAIRS,
        bad=[("five planes", lambda kw: dict(zip(("A", "Ap"), _pairs()[0][:5][None].repeat(2, 0))),
              ShapeError),
             ("through one point", {"A": np.c_[_pairs()[0][:4, :3], np.zeros(4)]},
              DegenerateGeometryError),
             ("plane at infinity", {"A": np.r_[_pairs()[0][:3], [[0, 0, 0, 1.0]]]},
              DegenerateGeometryError)],
        batch=[("A", "Ap")], invariance=lambda fn: _similarity_invariance(fn, 4)),
    "motion_from_three_planes": Contract(
        lambda: dict(zip(("A", "Ap"), (a[:3] for a in _pairs()))), PAIRS,
        bad=[("coplanar normals", {"A": np.array([[1, 0, 0, 1.0], [0, 1, 0, 2], [1, 1, 0, 0]])},
              DegenerateGeometryError),
             ("four planes", lambda kw: dict(zip(("A", "Ap"), (a[:4] for a in _pairs()))),
              ShapeError)],
        batch=[("A", "Ap")], invariance=_three_planes_invariance),
    "similarity_from_planes_one_step": Contract(
        lambda: dict(zip(("A", "Ap"), _pairs())), PAIRS,
        bad=[("three planes", lambda kw: dict(zip(("A", "Ap"), (a[:3] for a in _pairs()))),
              InsufficientDataError),
             ("parallel normals", {"A": np.c_[np.tile([0, 0, 1.0], (6, 1)), np.arange(6.0)]},
              DegenerateGeometryError),
             ("different counts", lambda kw: {"A": kw["A"][:5], "Ap": kw["Ap"]}, ShapeError)],
        batch=[("A", "Ap")], invariance=_similarity_invariance),
    "rotation_from_normals": Contract(
        lambda: {"N": _pairs()[0][:, :3], "Np": _pairs()[1][:, :3]},
        {"N": "array", "Np": "array"},
        bad=[("parallel normals", {"N": np.tile([0, 0, 1.0], (6, 1)),
                                   "Np": np.tile([0, 0, 1.0], (6, 1))}, DegenerateGeometryError),
             ("negative weights", {"weights": -np.ones(6)}, InvalidValueError),
             ("a zero normal", {"N": np.r_[np.zeros((1, 3)), _pairs()[0][1:, :3]]},
              DegenerateGeometryError),
             ("one normal", lambda kw: {"N": kw["N"][:1], "Np": kw["Np"][:1]},
              InsufficientDataError)],
        batch=[("N", "Np")]),
    "rotation_from_normals_sign_free": Contract(
        lambda: {"N": _pairs()[0][:, :3], "Np": _pairs()[1][:, :3]},
        {"N": "array", "Np": "array"},
        bad=[("coplanar normals", {"N": np.c_[np.random.default_rng(0).standard_normal((6, 2)),
                                              np.zeros(6)]}, DegenerateGeometryError),
             ("weights of the wrong length", {"weights": np.ones(5)}, ShapeError)],
        batch=[("N", "Np")]),
    "orient_plane_pairs": Contract(
        lambda: {**dict(zip(("A", "Ap"), _pairs())), "R": np.eye(3)},
        {"A": "array", "Ap": "array", "R": "array"},
        bad=[("R scaled by 1.1", {"R": 1.1 * np.eye(3)}, NotARotationError)]),
    "translation_scale_from_planes": Contract(
        lambda: {**dict(zip(("A", "Ap"), _pairs())),
                 "R": so3_exp(np.array([0.3, -0.2, 0.6]))},
        {"A": "array", "Ap": "array", "R": "array"},
        bad=[("R scaled by 1.1", lambda kw: {**kw, "R": 1.1 * kw["R"]}, NotARotationError),
             ("through one point", {"A": np.c_[_pairs()[0][:, :3], np.zeros(6)]},
              DegenerateGeometryError),
             ("negative weights", {"weights": -np.ones(6)}, InvalidValueError)],
        invariance=_translation_scale_invariance),
    "similarity_from_planes_two_step": Contract(
        lambda: dict(zip(("A", "Ap"), _pairs())), PAIRS,
        bad=[("coplanar normals", {"A": np.c_[_pairs()[0][:, :2], np.zeros(6),
                                              _pairs()[0][:, 3]]}, DegenerateGeometryError),
             ("three planes", lambda kw: dict(zip(("A", "Ap"), (a[:3] for a in _pairs()))),
              InsufficientDataError)],
        batch=[("A", "Ap")],
        invariance=lambda fn: [_similarity_invariance(fn),
                               _similarity_invariance(lambda **kw: fn(**kw, consistent=True))]),
    "similarity_matrix": Contract(
        lambda: {"R": Q0, "T": np.array([1.0, 2.0, 3.0]), "lam": 1.5},
        {"R": "rotation", "T": "array", "lam": "positive"}, batch=[("R", "T")]),
    "mean_plane": Contract(
        lambda: dict(zip(("X0", "Q", "var"), _mean_scene()[:3])),
        {"X0": "array", "Q": "rotation", "var": "array"},
        bad=[("zero variance", lambda kw: {**kw, "var": 0 * kw["var"]}, CovarianceError),
             ("one plane", lambda kw: {k: v[:1] for k, v in kw.items()}, InsufficientDataError),
             ("zero x0 normal", {"x0": np.zeros(4)}, DegenerateGeometryError)],
        batch=[("X0", "var")], invariance=_mean_plane_invariance),
    "mean_plane_algebraic": Contract(
        lambda: {"A": pl.homogeneous_from_centroid(_mean_scene()[0], _mean_scene()[1][:, :, 2]),
                 "cov_A": pl.homogeneous_covariance(*_mean_scene()[:3])},
        {"A": "array", "cov_A": "covsemi"},
        bad=[("one plane", lambda kw: {k: v[:1] for k, v in kw.items()}, InsufficientDataError),
             ("plane at infinity", lambda kw: {**kw, "A": np.r_[kw["A"][:4], [[0, 0, 0, 1.0]]]},
              DegenerateGeometryError)],
        batch=[("A", "cov_A")], invariance=_algebraic_mean_invariance),
    "motion_from_planes": Contract(
        _motion_valid,
        {"X0": "array", "Q": "rotation", "var": "array", "X0p": "array", "Qp": "rotation",
         "varp": "array"},
        bad=[("two pairs", lambda kw: {k: v[:2] for k, v in kw.items()}, InsufficientDataError),
             ("zero variances", lambda kw: {**kw, "varp": 0 * kw["varp"]}, CovarianceError),
             ("different counts", lambda kw: {**kw, "X0p": kw["X0p"][:4], "Qp": kw["Qp"][:4],
                                              "varp": kw["varp"][:4]}, ShapeError),
             ("R0 not a rotation", {"R0": 2 * np.eye(3)}, NotARotationError),
             ("maxiter 0", {"maxiter": 0}, InvalidValueError)],
        batch=[("X0", "X0p")], invariance=_motion_invariance),
    "perturb_centroid_planes": Contract(
        lambda: {"X0": np.array([1.0, 2.0, 3.0]), "Q": Q0, "e": np.array([1e-3, 2e-3, 3e-3])},
        {"X0": "array", "Q": "rotation", "e": "array"}, batch=[("X0", "e")]),
    "transform_planes": Contract(
        lambda: {"H": pl.similarity_matrix(Q0, [1.0, 2, 3], 1.5), "A": _pairs()[0]},
        {"H": "array", "A": "array"},
        bad=[("singular H", {"H": np.diag([1.0, 1, 0, 1])}, DegenerateGeometryError),
             ("one plane without its axis", {"A": np.array([0.0, 0, 1, 1])}, ShapeError),
             ("H maps a plane to infinity",
              {"H": np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]),
               "A": np.array([[0, 0, 1.0, 1.0]])}, DegenerateGeometryError)]),
    "patch_insertion_test": Contract(
        lambda: {"patch": pl.CentroidPlane([1.0, 2.0, 3.0], Q0, VAR),
                 "mean": pl.CentroidPlane([2.0, 2.0, 3.0], Q0, VAR / 4)},
        bad=[("patch not a CentroidPlane", {"patch": np.ones(4)}, ArgumentTypeError),
             ("zero variance", {"mean": pl.CentroidPlane([2.0, 2.0, 3.0], Q0, 0 * VAR)},
              CovarianceError)]),
    "motion_from_planes_direct": Contract(
        lambda: (lambda s: {"X0": s["X0"], "N": s["Q"][:, :, 2], "X0p": s["X0p"],
                            "Np": s["Qp"][:, :, 2]})(_motion_valid()),
        {"X0": "array", "N": "array", "X0p": "array", "Np": "array"},
        bad=[("coplanar normals", lambda kw: {**kw, "N": kw["N"] * [1, 1, 0],
                                              "Np": kw["Np"] * [1, 1, 0]},
              DegenerateGeometryError),
             ("two pairs", lambda kw: {k: v[:2] for k, v in kw.items()}, InsufficientDataError)],
        batch=[("X0", "X0p")], invariance=_direct_motion_invariance),
    "two_step_covariance": Contract(
        _two_step_cov_valid,
        {"X0": "array", "Q": "rotation", "var": "array", "X0p": "array", "Qp": "rotation",
         "varp": "array", "R": "rotation", "T": "array", "lam": "positive"},
        bad=[("three planes", lambda kw: {**kw, **{k: kw[k][:3] for k in
                                                   ("X0", "Q", "var", "X0p", "Qp", "varp")}},
              InsufficientDataError),
             ("batch axes", lambda kw: {**kw, "X0": np.stack([kw["X0"]] * 2)}, ShapeError)]),
}

EXEMPT = {"PlaneFit": "a record returned by the correlated plane fits, not built by users"}
