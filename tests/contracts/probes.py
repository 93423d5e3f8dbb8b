"""Contracts of pcvnotes.probes: every public function refuses bad input with a pcvnotes error,
detects degenerate geometry, and gives results that do not depend on the origin or the unit.

Invariance checks translate every input by 1e7 (mm) and scale it by 1e-6 and 1e6. Rotations must
agree to 1e-9; positions and covariances of errors at points to the relative accuracy that the
coordinates carry: a layout of 50 mm at 1e7 mm from the origin keeps 1e-16 * 1e7 / 50 = 2e-11 of
its spread, and an error covariance referred to that origin loses the square of that lever
(``(1e7 / 50)^2 * 1e-16``, about 4e-6) when it is brought back to the markers.
"""

import contextlib
import io
import tempfile
from pathlib import Path

import numpy as np

from contracts import Contract, rotation
from pcvnotes import (
    DataFormatError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NotARotationError,
    ShapeError,
)
from pcvnotes import probes as P
from pcvnotes.errors import CovarianceError, PcvNotesError
from pcvnotes.lie import so3_exp

SIX = np.array([[0, 0, 0], [60, 0, 5], [0, 45, -5], [-40, 10, 20], [25, -35, 10], [10, 20, 40.0]])
R0 = rotation(5)
T0 = np.array([100.0, -50.0, 1500.0])
SHIFT, SCALES = 1e7, (1e-6, 1e6)


def _pairs(n=4, seed=0):
    rng = np.random.default_rng(seed)
    x = SIX + rng.normal(size=(n, 6, 3)) * 0.5
    y = SIX @ R0.T + T0 + rng.normal(size=(n, 6, 3)) * 0.5
    return x, y


def _H(seed=0):
    x, y = _pairs(1, seed)
    return P.cross_covariance(x[0], y[0])[0]


def _close(a, b, rtol, what):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.abs(b).max()
    assert np.abs(a - b).max() <= rtol * scale, (what, np.abs(a - b).max() / scale)


def _transforms():
    """(scale, shift) pairs of the invariance checks."""
    return [(1.0, SHIFT)] + [(s, 0.0) for s in SCALES] + [(SCALES[1], SHIFT)]


def _orientation_invariance(fn):
    x, y = _pairs()
    w = np.array([1, 2, 1, 0.5, 1, 3.0])
    for method in ("horn", "svd"):
        R, T = fn(x, y, weights=w, method=method)
        fit = np.einsum("nij,nkj->nki", R, x) + T[:, None]
        for s, t in _transforms():
            R1, T1 = fn(s * x + t, s * y + t, weights=w, method=method)
            _close(R1, R, 1e-9, "rotation")
            fit1 = (np.einsum("nij,nkj->nki", R1, s * x + t) + T1[:, None] - t) / s
            assert np.abs(fit1 - fit).max() <= 1e-9 * 50, np.abs(fit1 - fit).max()


def _cross_covariance_invariance(fn):
    x, y = _pairs()
    H, xb, yb = fn(x, y)
    for s, t in _transforms():
        H1, xb1, yb1 = fn(s * x + t, s * y + t)
        _close(H1 / s**2, H, 1e-9, "H")
        _close((xb1 - t) / s, xb, 1e-9 * (1 + t / 100), "centroid")


def _scale_free(fn, n_args=1):
    """Results of functions of H (and dH) do not change when both are scaled."""
    def check(f):
        rng = np.random.default_rng(3)
        H, dH = _H(), rng.normal(size=(3, 3))
        args = (H, dH)[:n_args]
        ref = f(*args)
        for s in SCALES:
            _close(f(*(s * a for a in args)), ref, 1e-9, fn)
    return check


def _first_order_invariance(fn):
    rng = np.random.default_rng(4)
    y = SIX @ R0.T + T0
    dx, dy = rng.normal(size=(2, 20, 6, 3)) * 0.1
    R, T = fn(SIX, y, dx, dy)
    fit = np.einsum("nij,kj->nki", R, SIX) + T[:, None]
    for s, t in _transforms():
        R1, T1 = fn(s * SIX + t, s * y + t, s * dx, s * dy)
        _close(R1, R, 1e-9, "rotation")
        fit1 = (np.einsum("nij,kj->nki", R1, s * SIX + t) + T1[:, None] - t) / s
        assert np.abs(fit1 - fit).max() <= 1e-9 * 50, np.abs(fit1 - fit).max()


def _mean_error_invariance(fn):
    y = SIX @ R0.T + T0
    Re = np.stack([so3_exp(np.array([1e-3, -2e-3, 5e-4]) * k) @ R0 for k in range(3)])
    Te = T0 + np.arange(9.0).reshape(3, 3) * 0.1
    e = fn(SIX, y, Re, Te)
    for s, t in _transforms():
        # moving both frames by t: T_err' = s T_err + t - R_err t
        Te1 = s * Te + t - np.einsum("nij,j->ni", Re, np.full(3, t))
        _close(fn(s * SIX + t, s * y + t, Re, Te1) / s, e, 1e-8, "E")


def _pose_covariance_invariance(fn):
    w = np.array([1, 2, 1, 0.5, 1, 3.0])
    cov_t = np.diag([0.05, 0.05, 0.2]) ** 2
    for kw in ({"weights": w}, {"model": "gauss_markov"}):
        C = fn(SIX, 0.1, cov_t, R=R0, **kw)
        pts = SIX @ R0.T
        E = P.point_error_covariance(C, pts)
        for s, t in _transforms():
            C1 = fn(s * SIX + t, 0.1 * s, s**2 * cov_t, R=R0, **kw)
            _close(C1[:3, :3], C[:3, :3], 1e-9, "rotation block")
            E1 = P.point_error_covariance(C1, (s * SIX + t) @ R0.T) / s**2
            _close(E1, E, 1e-4 if t else 1e-9, "error covariance at the markers")


def _point_covariance_invariance(fn):
    C = P.pose_covariance(SIX, 0.1, 0.2, R=R0)
    pts = np.array([[0.0, 0, 150], [30, 40, 50]])
    E = fn(C, pts)
    for s in SCALES:
        G = np.diag([1, 1, 1, s, s, s])
        _close(fn(G @ C @ G, s * pts) / s**2, E, 1e-9, "point error covariance")


def _expected_norm_invariance(fn):
    C = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 0.5]])
    e = fn(C)
    for s in SCALES:
        _close(fn(s**2 * C) / s, e, 1e-12, "E|e|")


def _predict_invariance(fn):
    tip = np.array([10.0, 20, 150])
    for method in ("covariance", "first_order"):
        p = fn(SIX, 0.2, 0.1, R=R0, T=T0, method=method, rng=np.random.default_rng(0),
               n_samples=200, target=tip)
        for s, t in _transforms():
            q = fn(s * SIX + t, 0.2 * s, 0.1 * s, R=R0, T=s * T0 + t - R0 @ np.full(3, t),
                   method=method, rng=np.random.default_rng(0), n_samples=200,
                   target=s * tip + t)
            tol = (1e-7 if method == "first_order" else 1e-4) if t else 1e-9
            _close(q.mean_error / s, p.mean_error, tol, "E")
            _close(q.target_rms / s, p.target_rms, tol, "tip error")
            _close(q.rotation_std, p.rotation_std, max(tol, 1e-8), "rotation std")


def _tre_invariance(fn):
    tip = np.array([[10.0, 20, 150], [0, 0, 0]])
    e = fn(SIX, tip, 0.3)
    for s, t in _transforms():
        _close(fn(s * SIX + t, s * tip + t, 0.3 * s) / s, e, 1e-8, "TRE")


def _axes_invariance(fn):
    c, axes, f = fn(SIX)
    for s, t in _transforms():
        c1, axes1, f1 = fn(s * SIX + t)
        _close((c1 - t) / s, c, 1e-9, "centroid")
        _close(np.abs(axes1.T @ axes), np.eye(3), 1e-8, "axes")
        _close(f1 / s, f, 1e-8, "f")


def _validity_invariance(fn):
    r = fn(SIX, 0.2, 0.1)
    for s, t in _transforms():
        _close(fn(s * SIX + t, 0.2 * s, 0.1 * s), r, 1e-8, "sigma / size")


# -- read_layout and the command line: files written by the contract ---------------------------


def _call_read_layout(fn, kw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "layout.csv"
        data = kw["text"]
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return fn(path)


def _layout_text(lay=SIX):
    return "x,y,z\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in lay) + "\n"


class CliExit(InvalidValueError):
    """Raised by the contract's adapter when ``main`` exits with an error code (the CLI's own
    contract: one line on stderr, exit code 1 for unusable files, 2 for bad arguments)."""


def _call_main(fn, kw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "layout.csv"
        path.write_text(kw["text"])
        argv = [str(path)] + [str(a) for a in kw["args"]]
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = fn(argv)
    lines = err.getvalue().strip().splitlines()
    if code == 0:
        return 0
    assert len(lines) == 1 and lines[0].startswith("error:"), lines
    assert code == kw.get("code", code), (code, lines)
    raise CliExit(f"exit code {code}: {lines[0]}")


_ARGS = ["--sigma-probe", "0.2", "--sigma-tracker", "0.1", "--samples", "50"]

CONTRACTS = {
    "absolute_orientation": Contract(
        lambda: dict(zip(("x", "y"), _pairs())) | {"weights": np.ones(6), "method": "horn"},
        {"x": "points", "y": "points", "weights": "data", "method": "option"},
        bad=[("collinear x", {"x": np.outer(np.arange(6.0), [1, 2, 3])}, DegenerateGeometryError),
             ("coincident y", {"y": np.ones((6, 3))}, DegenerateGeometryError),
             ("weights leave two markers", {"weights": [1, 1, 0, 0, 0, 0]},
              DegenerateGeometryError),
             ("negative weight", {"weights": [1, -1, 1, 1, 1, 1]}, InvalidValueError),
             ("zero weights", {"weights": np.zeros(6)}, InvalidValueError),
             ("weights of the wrong length", {"weights": np.ones(5)}, ShapeError),
             ("two markers", lambda kw: {**kw, "x": kw["x"][:, :2], "y": kw["y"][:, :2],
                                         "weights": None}, InsufficientDataError),
             ("sets that do not correspond (H = 0)",
              {"x": np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]]),
               "y": np.array([[1, 0, 1], [0, 0, -1], [-1, 0, 1], [0, 0, -1.0]]),
               "weights": None}, DegenerateGeometryError),
             ("different marker counts", lambda kw: {**kw, "y": kw["y"][:, :5], "weights": None},
              ShapeError)],
        batch=[("x", "y")],
        invariance=_orientation_invariance),
    "cross_covariance": Contract(
        lambda: dict(zip(("x", "y"), _pairs())) | {"weights": np.ones(6)},
        {"x": "points", "y": "points", "weights": "data"},
        bad=[("negative weight", {"weights": [1, -1, 1, 1, 1, 1]}, InvalidValueError)],
        batch=[("x", "y")],
        invariance=_cross_covariance_invariance),
    "svd_rotation": Contract(
        lambda: {"H": _H()}, {"H": "array"},
        bad=[("zero H", {"H": np.zeros((3, 3))}, DegenerateGeometryError),
             ("rank one", {"H": np.outer([1.0, 2, 3], [3.0, -1, 2])}, DegenerateGeometryError),
             ("reflection, two equal smallest singular values", {"H": np.diag([2.0, 1, -1])},
              DegenerateGeometryError),
             ("not square", {"H": np.ones((3, 4))}, ShapeError)],
        invariance=_scale_free("svd_rotation")),
    "svd_perturbation": Contract(
        lambda: {"H": _H(), "dH": np.ones((3, 3)), "rtol": 1e-9},
        {"H": "array", "dH": "array", "rtol": "positive"},
        bad=[("repeated singular values", {"H": np.eye(3) * 5}, DegenerateGeometryError),
             ("zero H", {"H": np.zeros((3, 3))}, DegenerateGeometryError)],
        batch=[("H", "dH")],
        invariance=_scale_free("svd_perturbation", 2)),
    "rotation_perturbation": Contract(
        lambda: {"H": _H(), "dH": np.ones((3, 3))}, {"H": "array", "dH": "array"},
        bad=[("rank one H", {"H": np.diag([1.0, 0, 0])}, DegenerateGeometryError)],
        batch=[("H", "dH")],
        invariance=_scale_free("rotation_perturbation", 2)),
    "first_order_pose": Contract(
        lambda: {"x": SIX, "y": SIX @ R0.T + T0, "dx": np.full((2, 6, 3), 0.01),
                 "dy": np.full((2, 6, 3), -0.02), "form": "stable"},
        {"x": "points", "y": "points", "dx": "array", "dy": "array", "form": "option"},
        bad=[("batched layouts", {"x": np.stack([SIX] * 2), "y": np.stack([SIX] * 2)},
              ShapeError),
             ("errors for five markers", {"dx": np.zeros((2, 5, 3))}, ShapeError),
             ("symmetric probe, paper form", {"x": np.eye(3) * 10 - 10 / 3,
                                              "y": np.eye(3) * 10 - 10 / 3, "form": "paper",
                                              "dx": np.zeros((3, 3)), "dy": np.zeros((3, 3))},
              DegenerateGeometryError),
             ("collinear layout", {"x": np.outer(np.arange(6.0), [1, 2, 3]),
                                   "y": np.outer(np.arange(6.0), [1, 2, 3])},
              DegenerateGeometryError)],
        batch=[("dx", "dy")],
        invariance=_first_order_invariance),
    "mean_marker_error": Contract(
        lambda: {"x": SIX, "y": SIX @ R0.T + T0, "R_err": np.stack([R0] * 2),
                 "T_err": np.stack([T0, T0 + 0.1])},
        {"x": "points", "y": "points", "R_err": "array", "T_err": "array"},
        batch=[("R_err", "T_err")],
        invariance=_mean_error_invariance),
    "pose_error_vector": Contract(
        lambda: {"R": R0, "T": T0, "R_err": np.stack([R0, rotation(2)]),
                 "T_err": np.stack([T0, T0 + 1])},
        {"R": "rotation", "T": "array", "R_err": "rotation", "T_err": "array"},
        batch=[("R_err", "T_err")]),
    "marker_covariances": Contract(
        lambda: {"sigma": 0.2, "K": 4, "name": "sigma"},
        {"sigma": "nonneg", "K": "count"},
        bad=[("asymmetric (3, 3)", {"sigma": [[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]},
              CovarianceError),
             ("negative definite (3, 3)", {"sigma": -np.eye(3)}, CovarianceError),
             ("(2, 3, 3) for K = 4", {"sigma": np.ones((2, 3, 3))}, ShapeError),
             ("a vector", {"sigma": np.ones(3)}, ShapeError),
             ("square overflows", {"sigma": 1e200}, InvalidValueError)]),
    "pose_covariance": Contract(
        lambda: {"markers": SIX, "sigma_probe": 0.2, "sigma_tracker": 0.1, "R": R0,
                 "weights": np.ones(6), "model": "sandwich"},
        {"markers": "points", "sigma_probe": "nonneg", "sigma_tracker": "nonneg",
         "R": "rotation", "weights": "data", "model": "option"},
        bad=[("weights leave two markers (issue 11)", {"weights": [1, 1, 0, 0, 0, 0]},
              DegenerateGeometryError),
             ("R = 2 I", {"R": 2 * np.eye(3)}, NotARotationError),
             ("collinear markers", {"markers": np.outer(np.arange(6.0), [1, 2, 3])},
              DegenerateGeometryError),
             ("two markers", {"markers": SIX[:2], "weights": None}, InsufficientDataError),
             ("singular marker covariance, Gauss-Markov",
              {"sigma_probe": 0.0, "sigma_tracker": np.diag([0.1, 0.1, 0.0]), "weights": None,
               "model": "gauss_markov"}, CovarianceError),
             ("weights with Gauss-Markov", {"model": "gauss_markov"}, InvalidValueError),
             ("asymmetric tracker covariance", {"sigma_tracker": [[1.0, 0.5, 0], [0, 1, 0],
                                                                  [0, 0, 1]]}, CovarianceError)],
        batch=[("markers", "weights")],
        invariance=_pose_covariance_invariance),
    "point_error_covariance": Contract(
        lambda: {"cov_pose": P.pose_covariance(SIX, 0.1, 0.2), "points": np.ones((4, 3))},
        {"cov_pose": "covsemi", "points": "array"},
        bad=[("5x5 covariance", {"cov_pose": np.eye(5)}, ShapeError)],
        batch=[("cov_pose", "points")],
        invariance=_point_covariance_invariance),
    "expected_norm": Contract(
        lambda: {"cov": np.diag([1.0, 2.0, 0.5])}, {"cov": "covsemi"},
        bad=[("2x2 covariance", {"cov": np.eye(2)}, ShapeError)],
        invariance=_expected_norm_invariance),
    "predict_pose_error": Contract(
        lambda: {"markers": SIX, "sigma_probe": 0.2, "sigma_tracker": 0.1, "R": R0, "T": T0,
                 "method": "monte_carlo", "rng": np.random.default_rng(0), "n_samples": 50,
                 "estimator": "horn", "target": np.array([0.0, 0, 150]),
                 "weights": np.ones(6)},
        {"markers": "points", "sigma_probe": "nonneg", "sigma_tracker": "nonneg",
         "R": "rotation", "T": "array", "method": "option", "rng": "rng", "n_samples": "count",
         "estimator": "option", "target": "array", "weights": "data"},
        bad=[("one sample", {"n_samples": 1}, InvalidValueError),
             ("weights with the first-order method", {"method": "first_order"},
              InvalidValueError),
             ("collinear markers", {"markers": np.outer(np.arange(6.0), [1, 2, 3])},
              DegenerateGeometryError),
             ("weights leave two markers", {"weights": [1, 1, 0, 0, 0, 0]},
              DegenerateGeometryError),
             ("a batch of targets", {"target": np.ones((2, 3))}, ShapeError),
             ("T of two poses", {"T": np.ones((2, 3))}, ShapeError),
             ("no rng", {"rng": None}, PcvNotesError)],
        invariance=_predict_invariance),
    "tre": Contract(
        lambda: {"markers": SIX, "target": np.array([[10.0, 20, 150]]), "fle": 0.3},
        {"markers": "points", "target": "array", "fle": "nonneg"},
        bad=[("collinear markers", {"markers": np.outer(np.arange(6.0), [1, 2, 3])},
              DegenerateGeometryError),
             ("fle a vector", {"fle": np.ones(2)}, ShapeError)],
        invariance=_tre_invariance),
    "principal_axes": Contract(
        lambda: {"markers": SIX}, {"markers": "points"},
        bad=[("collinear", {"markers": np.outer(np.arange(6.0), [1, 2, 3])},
              DegenerateGeometryError),
             ("batched layouts", {"markers": np.stack([SIX] * 2)}, ShapeError)],
        invariance=_axes_invariance),
    "validity_ratio": Contract(
        lambda: {"markers": SIX, "sigma_probe": 0.2, "sigma_tracker": 0.1},
        {"markers": "points", "sigma_probe": "nonneg", "sigma_tracker": "nonneg"},
        invariance=_validity_invariance),
    "read_layout": Contract(
        lambda: {"text": _layout_text()},
        bad=[("NaN row", {"text": "1,2,3\nnan,5,6\n7,8,0\n1,1,1\n"}, DataFormatError),
             ("two columns", {"text": "1,2,3\n4,5\n7,8,9\n"}, DataFormatError),
             ("not numeric", {"text": "1,2,3\n4,a,6\n7,8,9\n1,1,1\n"}, DataFormatError),
             ("not UTF-8", {"text": b"\xff\xfe\x00\x81binary"}, DataFormatError),
             ("collinear", {"text": "0,0,0\n1,1,1\n2,2,2\n3,3,3\n"}, DegenerateGeometryError),
             ("two markers", {"text": "0,0,0\n1,1,1\n"}, InsufficientDataError),
             ("empty", {"text": ""}, InsufficientDataError)],
        call=_call_read_layout),
    "main": Contract(
        lambda: {"text": _layout_text(), "args": list(_ARGS)},
        bad=[("NaN tip", {"args": _ARGS + ["--tip", "nan,0,0"], "code": 2}, CliExit),
             ("sigma 1e200", {"args": ["--sigma-probe", "1e200", "--sigma-tracker", "0.1"],
                              "code": 2}, CliExit),
             ("negative seed", {"args": _ARGS + ["--seed", "-1"], "code": 2}, CliExit),
             ("one sample", {"args": _ARGS[:4] + ["--samples", "1"], "code": 2}, CliExit),
             ("negative sigma", {"args": ["--sigma-probe", "-0.1", "--sigma-tracker", "0.1"],
                                 "code": 2}, CliExit),
             ("NaN in the layout", {"text": "1,2,3\nnan,5,6\n7,8,0\n1,1,1\n", "code": 1},
              CliExit),
             ("collinear layout", {"text": "0,0,0\n1,1,1\n2,2,2\n3,3,3\n", "code": 1}, CliExit),
             ("missing argument", {"args": ["--sigma-probe", "0.1"], "code": 2}, CliExit)],
        call=_call_main),
}

EXEMPT = {
    "PosePrediction": "a record (dataclass) returned by predict_pose_error, not built by users",
}
