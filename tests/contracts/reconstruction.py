"""Contracts of pcvnotes.reconstruction: the readers refuse bad files with DataFormatError, the
camera model refuses bad arrays with a pcvnotes error, and projections and directions do not
depend on the origin or the unit of the scene (a shift by 1e4 and scales 1e-3 and 1e3: the
pixels and directions agree to 1e-9 relative, what the shifted coordinates keep of a scene of
size 10 at 1e4 from the origin).
"""

import tempfile
from pathlib import Path

import numpy as np

from contracts import Contract
from pcvnotes import (
    DataFormatError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
)
from pcvnotes import reconstruction as rc
from pcvnotes.lie import so3_exp

SHIFT, SCALES = 1e4, (1e-3, 1e3)


def _scene(seed=0, C=3, P=4):
    rng = np.random.default_rng(seed)
    R = np.stack([so3_exp(rng.normal(size=3) * 0.1) for _ in range(C)])
    Z = np.stack([[c - (C - 1) / 2, 0.3 * c, -5.0] for c in range(C)])
    X = rng.normal(size=(P, 3)) * [1.0, 1.0, 0.5]
    f = 500 + 20 * rng.random(C)
    k1, k2 = -0.1 + 0.02 * rng.random(C), 0.03 * rng.random(C)
    cam, pt = np.repeat(np.arange(C), P), np.tile(np.arange(P), C)
    xy = rc.project(X[pt], R[cam], Z[cam], f[cam], k1[cam], k2[cam])
    return dict(R=R, Z=Z, focal=f, k1=k1, k2=k2, points=X, camera=cam, point=pt, xy=xy)


def _rec(**change):
    return rc.Reconstruction(**{**_scene(), **change})


def _transformed(s, t):
    sc = _scene()
    return rc.Reconstruction(**{**sc, "Z": s * sc["Z"] + t, "points": s * sc["points"] + t})


def _transforms():
    return [(1.0, SHIFT)] + [(s, 0.0) for s in SCALES] + [(SCALES[1], SHIFT)]


def _close(a, b, rtol, what):
    a, b = np.asarray(a), np.asarray(b)
    assert np.abs(a - b).max() <= rtol * np.abs(b).max(), (what, np.abs(a - b).max())


def _rec_invariance(fn):
    ref = fn(_rec())
    for s, t in _transforms():
        out = fn(_transformed(s, t))
        _close(out, ref, 1e-9, fn.__name__)


def _residual_invariance(fn):
    # residuals are ~0 (the observations are projections): compare with the pixel scale
    for s, t in _transforms():
        assert np.abs(fn(_transformed(s, t))).max() <= 1e-9 * 500


def _project_invariance(fn):
    sc = _scene()
    kw = dict(X=sc["points"][sc["point"]], R=sc["R"][sc["camera"]], Z=sc["Z"][sc["camera"]],
              focal=sc["focal"][sc["camera"]], k1=sc["k1"][sc["camera"]],
              k2=sc["k2"][sc["camera"]])
    ref = fn(**kw)
    for s, t in _transforms():
        _close(fn(**{**kw, "X": s * kw["X"] + t, "Z": s * kw["Z"] + t}), ref, 1e-9, "pixels")


def _project_valid():
    sc = _scene()
    c, j = sc["camera"], sc["point"]
    return dict(X=sc["points"][j], R=sc["R"][c], Z=sc["Z"][c], focal=sc["focal"][c],
                k1=sc["k1"][c], k2=sc["k2"][c])


# -- the readers: files written by the contract --------------------------------------------------


def _call_reader(fn, kw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "recon.txt"
        data = kw["text"]
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return fn(path)


FLIP = np.diag([1.0, -1.0, -1.0])


def _bundler_text():
    sc = _scene()
    out = ["# Bundle file v0.3", f"{len(sc['focal'])} {len(sc['points'])}"]
    for c in range(len(sc["focal"])):
        Rf = FLIP @ sc["R"][c]
        t = -Rf @ sc["Z"][c]
        out.append(" ".join(repr(float(v)) for v in (sc["focal"][c], sc["k1"][c], sc["k2"][c])))
        out += [" ".join(repr(float(v)) for v in row) for row in Rf]
        out.append(" ".join(repr(float(v)) for v in t))
    for j in range(len(sc["points"])):
        out.append(" ".join(repr(float(v)) for v in sc["points"][j]))
        out.append("1 2 3")
        m = np.nonzero(sc["point"] == j)[0]
        out.append(f"{len(m)} " + " ".join(f"{sc['camera'][i]} 0 {float(sc['xy'][i, 0])!r} "
                                           f"{float(-sc['xy'][i, 1])!r}" for i in m))
    return "\n".join(out) + "\n"


def _bal_text():
    from pcvnotes.lie import so3_log
    sc = _scene()
    out = [f"{len(sc['focal'])} {len(sc['points'])} {len(sc['xy'])}"]
    out += [f"{sc['camera'][i]} {sc['point'][i]} {float(sc['xy'][i, 0])!r} "
            f"{float(-sc['xy'][i, 1])!r}" for i in range(len(sc["xy"]))]
    for c in range(len(sc["focal"])):
        Rf = FLIP @ sc["R"][c]
        out += [repr(float(v)) for v in (*so3_log(Rf), *(-Rf @ sc["Z"][c]), sc["focal"][c],
                                         sc["k1"][c], sc["k2"][c])]
    out += [repr(float(v)) for v in sc["points"].ravel()]
    return "\n".join(out) + "\n"


def _truncate(text, n=2):
    return "\n".join(text.splitlines()[:-n]) + "\n"


_NOT_REC = [("not a Reconstruction", {"rec": np.zeros((3, 3))}, InvalidValueError)]

CONTRACTS = {
    "Reconstruction": Contract(
        _scene,
        {"R": "rotation", "Z": "points", "focal": "positive", "k1": "array", "k2": "array",
         "points": "points", "xy": "points"},
        bad=[("camera index out of range", lambda kw: {**kw, "camera": kw["camera"] + 5},
              InvalidValueError),
             ("float indices", lambda kw: {**kw, "point": kw["point"] * 1.0}, ShapeError),
             ("indices do not match xy", lambda kw: {**kw, "point": kw["point"][:-1]},
              ShapeError),
             ("one rotation", lambda kw: {**kw, "R": kw["R"][0]}, ShapeError),
             ("batched points", lambda kw: {**kw, "points": kw["points"][None]}, ShapeError),
             ("colors of the wrong shape", {"colors": np.zeros((2, 3))}, ShapeError)]),
    "read_bundler": Contract(
        lambda: {"text": _bundler_text()},
        bad=[("truncated", lambda kw: {"text": _truncate(kw["text"])}, DataFormatError),
             ("empty", {"text": ""}, DataFormatError),
             ("not UTF-8", {"text": b"\xff\xfe\x00\x81"}, DataFormatError),
             ("a BAL file", {"text": _bal_text()}, DataFormatError),
             ("NaN", lambda kw: {"text": kw["text"].replace("1 2 3", "nan 2 3", 1)},
              DataFormatError)],
        call=_call_reader),
    "read_bal": Contract(
        lambda: {"text": _bal_text()},
        bad=[("truncated", lambda kw: {"text": _truncate(kw["text"])}, DataFormatError),
             ("empty", {"text": ""}, DataFormatError),
             ("not UTF-8", {"text": b"\xff\xfe\x00\x81"}, DataFormatError),
             ("a Bundler file", {"text": _bundler_text()}, DataFormatError)],
        call=_call_reader),
    "distort": Contract(
        lambda: {"p": np.array([[0.1, -0.2], [0.3, 0.05]]), "k1": -0.1, "k2": 0.02},
        {"p": "array", "k1": "data", "k2": "data"},
        bad=[("k1 of the wrong length", {"k1": np.zeros(3)}, ShapeError)]),
    "undistort": Contract(
        lambda: {"q": np.array([[0.1, -0.2], [0.3, 0.05]]), "k1": -0.1, "k2": 0.02,
                 "maxiter": 50},
        {"q": "array", "k1": "data", "k2": "data", "maxiter": "count"},
        bad=[("beyond the fold", {"q": np.array([[0.5, 0.0]]), "k1": -1.0, "k2": 0.0})]),
    "project": Contract(
        _project_valid,
        {"X": "points", "R": "rotation", "Z": "points", "focal": "positive", "k1": "data",
         "k2": "data"},
        bad=[("point behind the camera", lambda kw: {**kw, "X": 2 * kw["Z"] - kw["X"]})],
        batch=[("X", "R")],
        invariance=_project_invariance),
    "reprojection_residuals": Contract(
        lambda: {"rec": _rec(), "points": _scene()["points"]}, {"points": "points"},
        bad=_NOT_REC + [("points of another reconstruction", {"points": np.zeros((3, 3))},
                         ShapeError)],
        invariance=_residual_invariance),
    "observation_directions": Contract(
        lambda: {"rec": _rec()}, bad=_NOT_REC, invariance=_rec_invariance),
    "direction_sigmas": Contract(
        lambda: {"rec": _rec(), "sigma_px": 0.5}, {"sigma_px": "positive"}, bad=_NOT_REC,
        invariance=_rec_invariance),
    "track_lengths": Contract(lambda: {"rec": _rec()}, bad=_NOT_REC),
    "tracks_of_length": Contract(lambda: {"rec": _rec(), "K": 3}, {"K": "count"}, bad=_NOT_REC),
    "gtsam_cameras": Contract(lambda: {"rec": _rec()}, bad=_NOT_REC),
    "pixel_directions": Contract(
        lambda: {"rec": _rec(), "xy": _scene()["xy"]}, {"xy": "points"}, bad=_NOT_REC + [
            ("xy of another length", lambda kw: {**kw, "xy": kw["xy"][:-1]}, ShapeError)]),
    "gtsam_bundle_adjust": Contract(
        lambda: {"rec": _rec(), "sigma_px": 1.0, "calibration": "fixed", "cameras": "free"},
        {"sigma_px": "positive", "calibration": "option", "cameras": "option"},
        bad=_NOT_REC + [
            ("a point left with one view", {"used": ~np.isin(np.arange(12), [0, 4])},
             InsufficientDataError),
            ("a camera without observations", {"used": np.arange(12) < 8},
             InsufficientDataError),
            ("used of the wrong type", {"used": np.ones(12)}, ShapeError),
            ("self-calibration without redundancy",
             lambda kw: {**kw, "calibration": "free",
                         "used": np.isin(np.arange(12), [0, 1, 2, 3, 4, 5, 6, 7])},
             InsufficientDataError)]),
    "ransac_plane": Contract(
        lambda: {"X": _scene(P=8)["points"], "cov": np.broadcast_to(1e-4 * np.eye(3),
                                                                     (8, 3, 3)).copy(),
                 "rng": np.random.default_rng(0), "iterations": 20, "alpha": 0.001},
        {"X": "points", "cov": "cov", "rng": "rng", "iterations": "count", "alpha": "prob"},
        bad=[("two points", lambda kw: {**kw, "X": kw["X"][:2], "cov": kw["cov"][:2]},
              InsufficientDataError),
             ("up without max_tilt", {"up": np.array([0.0, 1.0, 0.0])}, InvalidValueError),
             ("max_tilt without up", {"max_tilt": 0.1}, InvalidValueError),
             ("zero up", {"up": np.zeros(3), "max_tilt": 0.1}, DegenerateGeometryError),
             ("up of the wrong shape", {"up": np.ones(2), "max_tilt": 0.1}, ShapeError),
             ("max_tilt beyond a right angle", {"up": np.array([0.0, 1.0, 0.0]),
                                                "max_tilt": 2.0}, InvalidValueError),
             ("max_tilt not finite", {"up": np.array([0.0, 1.0, 0.0]), "max_tilt": np.nan},
              InvalidValueError)]),
    "BundleResult": Contract(
        lambda: {"rec": _rec()},
        bad=_NOT_REC,
        call=lambda fn, kw: rc.gtsam_bundle_adjust(kw["rec"], cameras="fixed").point_covariance(0)),
}
