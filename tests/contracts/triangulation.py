"""Contracts of pcvnotes.triangulation.

Invariance checks translate every length by 1e7 and scale by 1e-6 / 1e6. Results must come back
the same after transforming back: to 1e-9 relative to the scene where only the scale changes,
and, after a shift by 1e7 (where the coordinates themselves carry only eps * 1e7 = 2e-9), to
1e-7 of the scene extent; estimates are also compared in units of their standard deviation.
"""

import numpy as np

from contracts import Contract, rotation
from pcvnotes import (
    ConvergenceError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
)
from pcvnotes import triangulation as tr

SIG = 1e-3
K = 5
SCALES = ((1.0, 1e7), (1e-6, 0.0), (1e6, 0.0))   # (scale, shift) of every length


def _Z():
    return np.random.default_rng(1).normal(size=(K, 3))


def _X():
    return np.array([0.2, -0.1, 5.0])


def _d(n=None):
    size = () if n is None else (n,)
    return tr.simulate_directions(_X(), _Z(), SIG, np.random.default_rng(2), size=size)


def _look(Z, X):
    """Rotations of cameras at Z whose optical axes point at X (det +1)."""
    f = tr.unit(X - Z)
    J = tr.tangent_basis(f)
    R = np.stack([J[..., 0], J[..., 1], f], -2)
    R[:, 0] *= np.sign(np.linalg.det(R))[:, None]
    return R


CAL = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])


def _pix(n=None):
    x = tr.pinhole_project(_X(), CAL, _look(_Z(), _X()), _Z())
    size = () if n is None else (n,)
    return x + 0.5 * np.random.default_rng(3).normal(size=size + x.shape)


def _sd(cov):
    return np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))


def _parallel():
    """Rays from centres on one line through the point: all parallel."""
    return {"Z": np.outer(np.arange(K, dtype=float), [0.0, 0.0, 1.0]),
            "d": np.broadcast_to([0.0, 0.0, 1.0], (K, 3)).copy()}


def _close(a, b, rtol, scale):
    err = np.max(np.abs(np.asarray(a) - np.asarray(b)))
    assert err <= rtol * scale, (err, rtol * scale)


def _tol(shift):
    return 1e-7 if shift else 1e-9


# -- invariance checks -----------------------------------------------------------------------

def _estimator_invariance(call, sd_tol=1e-4):
    """``call(fn, Z, d) -> X`` (or a result with .x, .cov_x): shift and scale the centres."""
    def check(fn):
        Z, d = _Z(), _d(4)
        base = call(fn, Z, d)
        Xb = getattr(base, "x", base)
        for scale, shift in SCALES:
            out = call(fn, scale * Z + shift, d)
            X = getattr(out, "x", out)
            _close((X - shift) / scale, Xb, _tol(shift), np.abs(Z).max() + np.abs(Xb).max())
            if hasattr(base, "cov_x"):
                _close(out.cov_x / scale**2, base.cov_x, 1e-8, np.abs(base.cov_x).max())
                dev = np.abs((X - shift) / scale - Xb) / _sd(base.cov_x)
                assert dev.max() < sd_tol, dev.max()
    return check


def _covariance_invariance(call, power=2):
    """``call(fn, X, Z) -> matrix`` scaling like length**power, independent of the origin."""
    def check(fn):
        X, Z = _X(), _Z()
        base = call(fn, X, Z)
        for scale, shift in SCALES:
            out = call(fn, scale * X + shift, scale * Z + shift)
            _close(out / scale**power, base, 1e-6 if shift else 1e-9, np.abs(base).max())
    return check


def _length_invariance(call, power=1):
    """``call(fn, lam) -> value`` for all lengths scaled by lam: the value scales like lam**p."""
    def check(fn):
        base = call(fn, 1.0)
        for lam in (1e-6, 1e6):
            _close(np.asarray(call(fn, lam)) / lam**power, base, 1e-12,
                   np.abs(np.asarray(base)).max())
    return check


def _unit_is_scale_free(fn):
    v = np.random.default_rng(0).normal(size=(6, 3))
    base = fn(v)
    for lam in (1e-300, 1e-20, 1e20, 1e300):
        _close(fn(lam * v), base, 1e-15, 1.0)
    mixed = fn(np.array([[1e-20, 0, 0], [1, 0, 0], [0, 1e300, 1e300]]))
    _close(mixed, [[1, 0, 0], [1, 0, 0], [0, 2**-0.5, 2**-0.5]], 1e-15, 1.0)


def _dlt_invariance(fn):
    Z, d = _Z(), _d(4)
    R = np.stack([rotation(k) for k in range(K)])
    x = np.einsum("kij,mkj->mki", R, d) * 3.0
    base = fn(tr.projection_matrices(R, Z), x)
    for scale, shift in SCALES:
        out = fn(tr.projection_matrices(R, scale * Z + shift), x)
        _close((out - shift) / scale, base, _tol(shift), np.abs(Z).max() + 5)


def _pinhole_invariance(fn):
    R, Z, x = _look(_Z(), _X()), _Z(), _pix(3)
    base = fn(CAL, R, Z, x, 0.5)
    for scale, shift in SCALES:
        out = fn(CAL, R, scale * Z + shift, x, 0.5)
        _close((out.x - shift) / scale, base.x, _tol(shift), 6.0)
        _close(out.cov_x / scale**2, base.cov_x, 1e-8, np.abs(base.cov_x).max())


def _project_invariance(fn):
    R, Z, X = _look(_Z(), _X()), _Z(), _X()
    base = fn(X, CAL, R, Z)
    for scale, shift in SCALES:
        _close(fn(scale * X + shift, CAL, R, scale * Z + shift), base, 1e-5 if shift else 1e-9,
               np.abs(base).max())


def _correlated_invariance(fn):
    Z = tr.grid_centers(3, 0.5, 10.0)
    cov = 100 * tr.matching_covariance(9, 1e-4, 1e-5)
    d = tr.simulate_correlated_directions(np.zeros(3), Z, cov, np.random.default_rng(0), 3)
    base = fn(Z, d, cov)
    for scale, shift in SCALES:
        out = fn(scale * Z + shift, d, scale**2 * cov)
        _close((out - shift) / scale, base, _tol(shift), 10.0)


def _correlated_covariance_invariance(fn):
    X, Z = np.zeros(3), tr.grid_centers(3, 0.5, 10.0)
    cov = 100 * tr.matching_covariance(9, 1e-4, 1e-5)
    for naive in (False, True):
        base = fn(X, Z, cov, naive=naive)
        for scale, shift in SCALES:
            out = fn(scale * X + shift, scale * Z + shift, scale**2 * cov, naive=naive)
            _close(out / scale**2, base, 1e-6 if shift else 1e-9, np.abs(base).max())


def _simulation_invariance(call):
    """The same seed gives the same directions for a shifted / scaled scene."""
    def check(fn):
        base = call(fn, _X(), _Z())
        for scale, shift in SCALES:
            _close(call(fn, scale * _X() + shift, scale * _Z() + shift), base,
                   1e-6 if shift else 1e-12, 1.0)
    return check


def _bias_invariance(fn):
    X, Z = _X(), _Z()
    base = fn(X, Z, SIG)
    for scale, shift in SCALES:
        _close(fn(scale * X + shift, scale * Z + shift, SIG) / scale, base,
               1e-6 if shift else 1e-9, np.abs(base).max())


def _variance_factor_invariance(fn):
    Z, d = _Z(), _d(3)
    X = tr.triangulate_ml(Z, d, SIG).x
    base = fn(X, Z, d, SIG)
    for scale, shift in SCALES:
        _close(fn(scale * X + shift, scale * Z + shift, d, SIG), base, 1e-6 if shift else 1e-9,
               np.abs(base).max())


def _centers_invariance(call):
    def check(fn):
        base = call(fn, 1.0)
        for lam in (1e-6, 1e6):
            _close(call(fn, lam) / lam, base, 1e-15, np.abs(base).max())
    return check


# -- contracts --------------------------------------------------------------------------------

_RAYS = {"Z": "points", "d": "array", "sigma": "positive"}
_REVERSED = ("every ray reversed", lambda kw: {**kw, "d": -np.asarray(kw["d"])},
             DegenerateGeometryError)
_ONE_RAY = ("one ray", lambda kw: {**kw, "Z": kw["Z"][:1], "d": kw["d"][..., :1, :]},
            InsufficientDataError)
_PARALLEL = ("parallel rays", lambda kw: {**kw, **_parallel()}, DegenerateGeometryError)
def _near_parallel(kw):
    """Centres within 1e-8 of each other, 10 from the point: rays parallel to 1e-9 rad."""
    Z = 1e-8 * kw["Z"] + [0, 0, -5.0]
    return {**kw, "Z": Z, "d": tr.directions_to(_X(), Z)[0]}


_NEAR_PARALLEL = ("rays parallel to 1e-9 rad", _near_parallel, DegenerateGeometryError)

CONTRACTS = {
    "unit": Contract(lambda: {"v": np.array([[1.0, 2, 3], [0, 0, 1e-30]])}, {"v": "array"},
                     bad=[("zero vector", {"v": np.zeros((2, 3))}, DegenerateGeometryError),
                          ("one zero among many", {"v": [[1.0, 0, 0], [0, 0, 0]]},
                           DegenerateGeometryError)],
                     invariance=_unit_is_scale_free),
    "tangent_basis": Contract(lambda: {"u": _d()}, {"u": "array"},
                              bad=[("zero vector", {"u": np.zeros(3)},
                                    DegenerateGeometryError)]),
    "directions_to": Contract(
        lambda: {"X": _X(), "Z": _Z()}, {"X": "array", "Z": "points"},
        bad=[("point at a centre", lambda kw: {**kw, "X": kw["Z"][2]},
              DegenerateGeometryError),
             ("Z without a ray axis", {"Z": np.ones(3)}, ShapeError)],
        batch=[("X", "Z")],
        invariance=_covariance_invariance(lambda f, X, Z: f(X, Z)[0], power=0)),
    "normal_matrix": Contract(
        lambda: {"X": _X(), "Z": _Z(), "sigma": SIG},
        {"X": "array", "Z": "points", "sigma": "positive"},
        bad=[("sigma of the wrong length", {"sigma": np.ones(3)}, ShapeError),
             ("cov_d of the wrong shape", {"cov_d": np.eye(3)}, ShapeError),
             ("cov_d not symmetric", lambda kw: {**kw, "cov_d": np.broadcast_to(
                 [[1.0, 2.0, 0], [0, 1, 0], [0, 0, 1]], (K, 3, 3))}, CovarianceError)],
        batch=[("X", "Z")],
        invariance=_covariance_invariance(lambda f, X, Z: f(X, Z, SIG), power=-2)),
    "triangulation_covariance": Contract(
        lambda: {"X": _X(), "Z": _Z(), "sigma": SIG},
        {"X": "array", "Z": "points", "sigma": "positive"},
        bad=[("all centres on the ray", lambda kw: {**kw, "Z": np.outer(np.arange(K), _X())},
              DegenerateGeometryError)],
        batch=[("X", "Z")],
        invariance=_covariance_invariance(lambda f, X, Z: f(X, Z, SIG))),
    "triangulate_midpoint": Contract(
        lambda: {"Z": _Z(), "d": _d(), "weights": np.ones(K)},
        {"Z": "points", "d": "array", "weights": "positive"},
        bad=[_ONE_RAY, _PARALLEL, _NEAR_PARALLEL,
             ("d of another K", lambda kw: {**kw, "d": kw["d"][:3]}, ShapeError)],
        batch=[("Z", "d")],
        invariance=_estimator_invariance(lambda f, Z, d: f(Z, d))),
    "triangulate_directions": Contract(
        lambda: {"Z": _Z(), "d": _d(), "sigma": SIG}, _RAYS,
        bad=[_ONE_RAY, _PARALLEL, _REVERSED,
             ("negative iterations", {"iterations": -1}, InvalidValueError)],
        batch=[("Z", "d")],
        invariance=_estimator_invariance(lambda f, Z, d: f(Z, d, SIG)[0])),
    "triangulate_ml": Contract(
        lambda: {"Z": _Z(), "d": _d(), "sigma": SIG, "tol": 1e-10},
        {**_RAYS, "tol": "positive"},
        bad=[_ONE_RAY, _PARALLEL, _NEAR_PARALLEL, _REVERSED,
             ("maxiter 1", {"maxiter": 1}, ConvergenceError),
             ("maxiter 0", {"maxiter": 0}, InvalidValueError),
             ("x0 of the wrong shape", {"x0": np.zeros(2)}, ShapeError)],
        batch=[("Z", "d"), ("d", "sigma")],
        invariance=_estimator_invariance(lambda f, Z, d: f(Z, d, SIG))),
    "triangulate_ml_ghm": Contract(
        lambda: {"Z": _Z(), "d": _d(), "sigma": SIG}, _RAYS,
        bad=[_ONE_RAY, _PARALLEL, _REVERSED],
        batch=[("Z", "d")],
        invariance=_estimator_invariance(lambda f, Z, d: f(Z, d, SIG), sd_tol=1e-3)),
    "reweighting_bias": Contract(
        lambda: {"X": _X(), "Z": _Z(), "sigma": SIG},
        {"X": "array", "Z": "points", "sigma": "positive"}, batch=[("X", "Z")],
        invariance=_bias_invariance),
    "triangulate_dlt": Contract(
        lambda: {"P": tr.projection_matrices(np.stack([rotation(k) for k in range(K)]), _Z()),
                 "x": np.einsum("kij,kj->ki", np.stack([rotation(k) for k in range(K)]), _d())},
        {"P": "array", "x": "array"},
        bad=[("one camera", lambda kw: {**kw, "P": kw["P"][:1], "x": kw["x"][:1]},
              InsufficientDataError),
             ("every image point reversed", lambda kw: {**kw, "x": -kw["x"]},
              DegenerateGeometryError),
             ("coincident centres", lambda kw: {**kw, "P": tr.projection_matrices(
                 np.stack([rotation(k) for k in range(K)]), np.ones((K, 3)))},
              DegenerateGeometryError),
             ("an affine camera (at infinity)", lambda kw: {**kw, "P": np.concatenate(
                 [[[[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]]], kw["P"][1:]])},
              DegenerateGeometryError)],
        batch=[("P", "x")],
        invariance=_dlt_invariance),
    "projection_matrices": Contract(
        lambda: {"R": np.stack([rotation(k) for k in range(K)]), "Z": _Z()},
        {"R": "rotation", "Z": "array"},
        bad=[("calibration not upper triangular", {"calibration": CAL.T}, InvalidValueError),
             ("negative focal length", {"calibration": CAL * [[-1], [1], [1]]},
              InvalidValueError)],
        batch=[("R", "Z")]),
    "variance_factor": Contract(
        lambda: {"X": _X(), "Z": _Z(), "d": _d(), "sigma": SIG},
        {"X": "array", "Z": "points", "d": "array", "sigma": "positive"},
        invariance=_variance_factor_invariance),
    "simulate_directions": Contract(
        lambda: {"X": _X(), "Z": _Z(), "sigma": SIG, "rng": np.random.default_rng(0),
                 "size": 3},
        {"X": "array", "Z": "points", "sigma": "positive", "rng": "rng"},
        bad=[("negative size", {"size": -1}, InvalidValueError)],
        batch=[("X", "Z")],
        invariance=_simulation_invariance(
            lambda f, X, Z: f(X, Z, SIG, np.random.default_rng(5), size=4))),
    "pinhole_project": Contract(
        lambda: {"X": _X(), "calibration": CAL, "R": _look(_Z(), _X()), "Z": _Z()},
        {"X": "array", "calibration": "array", "R": "rotation", "Z": "points"},
        bad=[("point behind the cameras", lambda kw: {**kw, "X": 2 * kw["Z"].mean(0) - kw["X"]},
              DegenerateGeometryError),
             ("R for other cameras", lambda kw: {**kw, "R": kw["R"][:2]}, ShapeError),
             ("calibration lower triangular", {"calibration": CAL.T}, InvalidValueError)],
        invariance=_project_invariance),
    "image_directions": Contract(
        lambda: {"calibration": CAL, "R": _look(_Z(), _X()), "x": _pix()},
        {"calibration": "array", "R": "rotation", "x": "array"},
        bad=[("calibration with a zero focal length",
              {"calibration": np.diag([0.0, 800.0, 1.0])}, InvalidValueError)],
        batch=[("R", "x")]),
    "pinhole_covariance": Contract(
        lambda: {"X": _X(), "calibration": CAL, "R": _look(_Z(), _X()), "Z": _Z(),
                 "sigma_x": 0.5},
        {"X": "array", "calibration": "array", "R": "rotation", "Z": "points",
         "sigma_x": "positive"},
        bad=[("point behind the cameras", lambda kw: {**kw, "X": 2 * kw["Z"].mean(0) - kw["X"]},
              DegenerateGeometryError)],
        invariance=_covariance_invariance(
            lambda f, X, Z: f(X, CAL, _look(_Z(), _X()), Z, 0.5))),
    "triangulate_pinhole": Contract(
        lambda: {"calibration": CAL, "R": _look(_Z(), _X()), "Z": _Z(), "x": _pix(),
                 "sigma_x": 0.5, "tol": 1e-10},
        {"calibration": "array", "R": "rotation", "Z": "points", "x": "array",
         "sigma_x": "positive", "tol": "positive"},
        bad=[("one image", lambda kw: {**kw, "R": kw["R"][:1], "Z": kw["Z"][:1],
                                       "x": kw["x"][:1]}, InsufficientDataError),
             ("maxiter 1", {"maxiter": 1}, ConvergenceError),
             ("x of another T", lambda kw: {**kw, "x": kw["x"][:2]}, ShapeError)],
        batch=[("Z", "x")],
        invariance=_pinhole_invariance),
    "matching_covariance": Contract(
        lambda: {"K": 4, "sigma_x0": 1.0, "sigma_p": 0.1},
        {"K": "count", "sigma_x0": "positive", "sigma_p": "positive"},
        bad=[("one image", {"K": 1}, InvalidValueError)],
        invariance=_length_invariance(lambda f, lam: f(4, lam, 0.1 * lam), power=2)),
    "matching_weights": Contract(
        lambda: {"K": 4, "sigma_x0": 1.0, "sigma_p": 0.1},
        {"K": "count", "sigma_x0": "positive", "sigma_p": "positive"},
        invariance=_length_invariance(lambda f, lam: f(4, lam, 0.1 * lam), power=-2)),
    "simulate_matching": Contract(
        lambda: {"K": 4, "sigma_x0": 1.0, "sigma_p": 0.1, "rng": np.random.default_rng(0),
                 "size": (3,)},
        {"K": "count", "sigma_x0": "positive", "sigma_p": "positive", "rng": "rng"},
        invariance=_length_invariance(
            lambda f, lam: f(4, lam, 0.1 * lam, np.random.default_rng(1), 5))),
    "simulate_correlated_directions": Contract(
        lambda: {"X": np.zeros(3), "Z": tr.grid_centers(3, 0.5, 10.0),
                 "cov_dd": tr.matching_covariance(9, 1e-3, 1e-4),
                 "rng": np.random.default_rng(0), "size": 2},
        {"X": "array", "Z": "points", "cov_dd": "cov", "rng": "rng"},
        bad=[("cov_dd of another K", {"cov_dd": np.eye(4)}, ShapeError)]),
    "triangulate_correlated": Contract(
        lambda: {"Z": tr.grid_centers(3, 0.5, 10.0),
                 "d": tr.simulate_correlated_directions(
                     np.zeros(3), tr.grid_centers(3, 0.5, 10.0),
                     tr.matching_covariance(9, 1e-3, 1e-4), np.random.default_rng(0)),
                 "cov_dd": tr.matching_covariance(9, 1e-3, 1e-4)},
        {"Z": "points", "d": "array", "cov_dd": "cov"},
        bad=[_REVERSED, ("cov_dd of another K", {"cov_dd": np.eye(4)}, ShapeError)],
        batch=[("Z", "d")],
        invariance=_correlated_invariance),
    "correlated_covariance": Contract(
        lambda: {"X": np.zeros(3), "Z": tr.grid_centers(3, 0.5, 10.0),
                 "cov_dd": tr.matching_covariance(9, 1e-3, 1e-4)},
        {"X": "array", "Z": "points", "cov_dd": "cov"},
        bad=[("zero normal", {"normal": np.zeros(3)}, DegenerateGeometryError)],
        invariance=_correlated_covariance_invariance),
    "nadir_covariance": Contract(
        lambda: {"X": np.zeros(3), "Z": tr.grid_centers(3, 0.5, 10.0), "c": 1.0,
                 "sigma_x": 1e-3},
        {"X": "array", "Z": "points", "c": "positive", "sigma_x": "positive"},
        bad=[("point at the height of a centre", {"X": np.array([0.0, 0.0, 10.0])},
              DegenerateGeometryError),
             ("one camera", lambda kw: {**kw, "Z": kw["Z"][:1]}, InsufficientDataError)],
        batch=[("X", "Z")],
        invariance=_covariance_invariance(lambda f, X, Z: f(X, Z, 1.0, 1e-3))),
    "line_centers": Contract(lambda: {"T": 5, "B": 0.5, "Z": 10.0},
                             {"T": "count", "B": "positive", "Z": "positive"},
                             bad=[("one camera", {"T": 1}, InvalidValueError)],
                             invariance=_centers_invariance(lambda f, s: f(5, 0.5 * s, 10 * s))),
    "grid_centers": Contract(lambda: {"N": 3, "B": 0.5, "Z": 10.0, "M": 4, "B_Y": 0.3},
                             {"N": "count", "B": "positive", "Z": "positive", "M": "count",
                              "B_Y": "positive"},
                             bad=[("1 x 1 grid", {"N": 1, "M": 1}, InsufficientDataError)],
                             invariance=_centers_invariance(
                                 lambda f, s: f(3, 0.5 * s, 10 * s, 4, 0.3 * s))),
    "cap_centers": Contract(lambda: {"T": 20, "delta": 1.0, "Z": 10.0},
                            {"T": "count", "delta": "positive", "Z": "positive"},
                            bad=[("delta beyond the sphere", {"delta": 7.0}, InvalidValueError),
                                 ("one camera", {"T": 1}, InvalidValueError)],
                            invariance=_centers_invariance(lambda f, s: f(20, 1.0, 10 * s))),
    "rule_lateral": Contract(lambda: {"T": 9, "Z": 10.0, "sigma": 1e-3},
                             {"T": "positive", "Z": "positive", "sigma": "positive"},
                             invariance=_length_invariance(lambda f, s: f(9, 10 * s, 1e-3))),
    "rule_depth": Contract(lambda: {"S": 0.5, "T": 9, "Z": 10.0, "sigma": 1e-3},
                           {"S": "positive", "T": "positive", "Z": "positive",
                            "sigma": "positive"},
                           bad=[("fewer than one camera", {"T": 0.5}, InvalidValueError)],
                           invariance=_length_invariance(
                               lambda f, s: f(0.5 * s, 9, 10 * s, 1e-3))),
    "rule_depth_line": Contract(
        lambda: {"T": 5, "Z": 10.0, "sigma": 1e-3, "B": 0.5},
        {"T": "positive", "Z": "positive", "sigma": "positive", "B": "positive"},
        bad=[("one camera", {"T": 1}, InvalidValueError),
             ("both B and D", {"D": 2.0}, InvalidValueError),
             ("neither B nor D", {"B": None}, InvalidValueError)],
        invariance=_length_invariance(lambda f, s: f(5, 10 * s, 1e-3, B=0.5 * s))),
    "rule_depth_grid": Contract(
        lambda: {"T": 25, "Z": 10.0, "sigma": 1e-3, "D": 2.0},
        {"T": "positive", "Z": "positive", "sigma": "positive", "D": "positive"},
        bad=[("a single camera", {"T": 1}, InvalidValueError),
             ("printed (9.30) with B", {"D": None, "B": 0.5, "printed": True},
              InvalidValueError)],
        invariance=_length_invariance(lambda f, s: f(25, 10 * s, 1e-3, D=2.0 * s))),
    "rule_depth_rectangle": Contract(
        lambda: {"M": 4, "N": 3, "Z": 10.0, "sigma": 1e-3, "B_X": 0.5, "B_Y": 0.3},
        {"M": "positive", "N": "positive", "Z": "positive", "sigma": "positive",
         "B_X": "positive", "B_Y": "positive"},
        bad=[("one camera", {"M": 1, "N": 1}, InsufficientDataError)],
        invariance=_length_invariance(lambda f, s: f(4, 3, 10 * s, 1e-3, 0.5 * s, 0.3 * s))),
    "rule_depth_cap": Contract(
        lambda: {"T": 50, "Z": 10.0, "delta": 1.2, "sigma": 1e-3},
        {"T": "positive", "Z": "positive", "delta": "positive", "sigma": "positive"},
        bad=[("delta beyond the sphere", {"delta": 7.0}, InvalidValueError)],
        invariance=_length_invariance(lambda f, s: f(50, 10 * s, 1.2, 1e-3))),
    "rule_lateral_cap": Contract(
        lambda: {"T": 50, "Z": 10.0, "delta": 1.2, "sigma": 1e-3},
        {"T": "positive", "Z": "positive", "delta": "positive", "sigma": "positive"},
        invariance=_length_invariance(lambda f, s: f(50, 10 * s, 1.2, 1e-3))),
    "rule_depth_binocular": Contract(
        lambda: {"D": 30.0, "b": 1.0, "sigma_delta": 1e-3},
        {"D": "positive", "b": "positive", "sigma_delta": "positive"},
        bad=[("no precision", {"sigma_delta": None}, InvalidValueError),
             ("both forms", {"sigma_p": 0.3, "alpha": 3.0, "W": 2000}, InvalidValueError)],
        invariance=_length_invariance(lambda f, s: f(30 * s, 1.0 * s, 1e-3))),
    "rule_inverse_depth_binocular": Contract(
        lambda: {"b": 1.0, "sigma_p": 0.3, "alpha": np.pi, "W": 2000},
        {"b": "positive", "sigma_p": "positive", "alpha": "positive", "W": "positive"},
        invariance=_length_invariance(lambda f, s: f(1.0 * s, 0.3, np.pi, 2000), power=-1)),
    "matching_precision": Contract(
        lambda: {"b": 1.0, "sigma_s": 1e-4, "alpha": np.pi, "W": 2000},
        {"b": "positive", "sigma_s": "positive", "alpha": "positive", "W": "positive"},
        invariance=_length_invariance(lambda f, s: f(1.0 * s, 1e-4 / s, np.pi, 2000),
                                      power=0)),
    "gtsam_triangulate": Contract(
        lambda: {"Z": _Z(), "d": _d(), "sigma": SIG}, _RAYS,
        bad=[("one sigma per ray", {"sigma": SIG * np.arange(1.0, K + 1)}, InvalidValueError),
             _ONE_RAY],
        batch=[("Z", "d")]),
    "gtsam_triangulate_pinhole": Contract(
        lambda: {"calibration": CAL, "R": _look(_Z(), _X()), "Z": _Z(), "x": _pix(2),
                 "sigma_x": 0.5},
        {"calibration": "array", "R": "rotation", "Z": "points", "x": "array",
         "sigma_x": "positive"},
        bad=[("batched cameras", lambda kw: {**kw, "Z": np.stack([kw["Z"]] * 2)}, ShapeError)]),
}

EXEMPT = {"MAX_RAY_CONDITION": "a constant (the largest accepted condition number, 1e13)"}

