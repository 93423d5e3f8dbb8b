"""Readers of Bundler and BAL files and the camera model of pcvnotes.reconstruction.

Every file is written by the tests from a synthetic reconstruction whose cameras and points are
known, so the conversion into the book's conventions is checked against the truth, and every
malformed or truncated variant must raise DataFormatError naming the file and the line.
"""

import numpy as np
import pytest

from pcvnotes import ConvergenceError, DataFormatError, DegenerateGeometryError
from pcvnotes import reconstruction as rc
from pcvnotes import triangulation as tr
from pcvnotes.lie import so3_exp, so3_log

FLIP = np.diag([1.0, -1.0, -1.0])


def _scene(seed=0, C=3, P=6):
    """Cameras looking at a cloud of points near the origin from z = -5 (book convention)."""
    rng = np.random.default_rng(seed)
    R = np.stack([so3_exp(rng.normal(size=3) * 0.1) for _ in range(C)])
    Z = np.stack([[c - (C - 1) / 2, 0.3 * c, -5.0] for c in range(C)])
    X = rng.normal(size=(P, 3)) * [1.0, 1.0, 0.5]
    f = 500 + 20 * rng.random(C)
    k1 = -0.1 + 0.02 * rng.random(C)
    k2 = 0.03 * rng.random(C)
    cam = np.repeat(np.arange(C), P)
    pt = np.tile(np.arange(P), C)
    xy = rc.project(X[pt], R[cam], Z[cam], f[cam], k1[cam], k2[cam])
    return dict(R=R, Z=Z, focal=f, k1=k1, k2=k2, points=X, camera=cam, point=pt, xy=xy)


def _file_camera(R, Z):
    """Book (R, Z) -> the files' (R, t): camera looks down -z, y up."""
    Rf = FLIP @ R
    return Rf, -Rf @ Z


def _bundler_text(s, nviews=None):
    C, P = len(s["focal"]), len(s["points"])
    out = ["# Bundle file v0.3", f"{C} {P}"]
    for c in range(C):
        Rf, t = _file_camera(s["R"][c], s["Z"][c])
        out.append(f"{float(s['focal'][c])!r} {float(s['k1'][c])!r} {float(s['k2'][c])!r}")
        out += [" ".join(repr(float(v)) for v in row) for row in Rf]
        out.append(" ".join(repr(float(v)) for v in t))
    for j in range(P):
        out.append(" ".join(repr(float(v)) for v in s["points"][j]))
        out.append("200 100 50")
        m = np.nonzero(s["point"] == j)[0]
        n = len(m) if nviews is None else nviews
        views = " ".join(f"{s['camera'][i]} {i} {float(s['xy'][i, 0])!r} "
                         f"{float(-s['xy'][i, 1])!r}" for i in m)
        out.append(f"{n} {views}")
    return "\n".join(out) + "\n"


def _bal_text(s):
    C, P, M = len(s["focal"]), len(s["points"]), len(s["xy"])
    out = [f"{C} {P} {M}"]
    for i in range(M):
        out.append(f"{s['camera'][i]} {s['point'][i]} {float(s['xy'][i, 0])!r} "
                   f"{float(-s['xy'][i, 1])!r}")
    for c in range(C):
        Rf, t = _file_camera(s["R"][c], s["Z"][c])
        out += [repr(float(v)) for v in (*so3_log(Rf), *t, s["focal"][c], s["k1"][c], s["k2"][c])]
    out += [repr(float(v)) for v in s["points"].ravel()]
    return "\n".join(out) + "\n"


def _write(tmp_path, text, name="scene.out"):
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


@pytest.mark.parametrize("fmt", ["bundler", "bal"])
def test_reader_recovers_the_scene_in_book_conventions(tmp_path, fmt):
    s = _scene()
    text = _bundler_text(s) if fmt == "bundler" else _bal_text(s)
    read = rc.read_bundler if fmt == "bundler" else rc.read_bal
    rec = read(_write(tmp_path, text))
    assert np.allclose(rec.R, s["R"], atol=1e-12)
    assert np.allclose(rec.Z, s["Z"], atol=1e-12)
    assert np.allclose(rec.points, s["points"])
    for k in ("focal", "k1", "k2"):
        assert np.allclose(getattr(rec, k), s[k])
    order = np.lexsort((rec.camera, rec.point))
    ref = np.lexsort((s["camera"], s["point"]))
    assert np.array_equal(rec.camera[order], s["camera"][ref])
    assert np.allclose(rec.xy[order], s["xy"][ref])
    # the observed points are the projections: zero residuals
    assert np.abs(rc.reprojection_residuals(rec)).max() < 1e-9
    assert rec.n_cameras == 3 and rec.n_points == 6 and rec.n_observations == 18


def test_directions_triangulate_the_points(tmp_path):
    s = _scene(1)
    rec = rc.read_bundler(_write(tmp_path, _bundler_text(s)))
    d = rc.observation_directions(rec)
    pts, obs = rc.tracks_of_length(rec, 3)
    assert np.array_equal(pts, np.arange(6))
    assert np.all(rec.point[obs] == pts[:, None])
    assert np.all(np.diff(rec.camera[obs], axis=1) > 0)
    X = tr.triangulate_ml(rec.Z[rec.camera[obs]], d[obs], rc.direction_sigmas(rec)[obs]).x
    assert np.abs(X - s["points"]).max() < 1e-9
    # the directions point from the centres to the points
    u = s["points"][rec.point] - rec.Z[rec.camera]
    assert np.abs(d - u / np.linalg.norm(u, axis=1, keepdims=True)).max() < 1e-12


def test_distortion_round_trip_and_model():
    rng = np.random.default_rng(2)
    p = rng.uniform(-0.6, 0.6, size=(200, 2))
    k1, k2 = -0.12, 0.05
    q = rc.distort(p, k1, k2)
    r2 = np.sum(p**2, axis=1, keepdims=True)
    assert np.allclose(q, p * (1 + k1 * r2 + k2 * r2**2), rtol=0, atol=1e-15)
    assert np.abs(rc.undistort(q, k1, k2) - p).max() < 1e-13
    # Newton's method converges quadratically: six steps reach rounding from rho = |q|
    assert np.abs(rc.undistort(q, k1, k2, maxiter=6) - p).max() < 1e-13
    assert np.array_equal(rc.undistort(np.zeros((1, 2)), k1, k2), np.zeros((1, 2)))


def test_undistort_beyond_the_fold_is_refused():
    # rho (1 - rho^2) has its maximum 2/(3 sqrt 3) = 0.385 at rho = 0.577
    with pytest.raises(DegenerateGeometryError):
        rc.undistort(np.array([[0.5, 0.0]]), -1.0, 0.0)
    with pytest.raises(ConvergenceError):
        rc.undistort(np.array([[0.3, 0.0]]), -1.0, 0.0, maxiter=1)


def test_direction_sigmas_match_the_propagated_jacobian():
    """Geometric mean of the singular values of d(direction)/d(pixel), numerically."""
    s = _scene(3)
    rec = rc.Reconstruction(**s)
    sig = rc.direction_sigmas(rec, 0.5)
    d0 = rc.observation_directions(rec)
    h = 1e-4
    for m in range(0, rec.n_observations, 5):
        G = np.empty((3, 2))
        for a in range(2):
            xy = rec.xy.copy()
            xy[m, a] += h
            r2 = rc.Reconstruction(**{**s, "xy": xy})
            G[:, a] = (rc.observation_directions(r2)[m] - d0[m]) / h
        sv = np.linalg.svd(G, compute_uv=False)
        assert np.isclose(sig[m], 0.5 * np.sqrt(sv[0] * sv[1]), rtol=1e-4), m
    # on the axis without distortion: sigma / f
    one = {**s, "k1": 0 * s["k1"], "k2": 0 * s["k2"]}
    r0 = rc.Reconstruction(**one)
    axis = rc.project(r0.Z[0] + r0.R[0][2] * 7.0, r0.R[0], r0.Z[0], r0.focal[0])
    r1 = rc.Reconstruction(**{**one, "xy": np.tile(axis, (len(s["xy"]), 1))})
    assert np.isclose(rc.direction_sigmas(r1, 0.5)[0], 0.5 / s["focal"][0], rtol=1e-12)


def test_project_refuses_points_behind_and_matches_gtsam():
    s = _scene(4)
    rec = rc.Reconstruction(**s)
    with pytest.raises(DegenerateGeometryError):
        rc.project(rec.Z[0] - 3 * rec.R[0][2], rec.R[0], rec.Z[0], 500.0)
    gtsam = pytest.importorskip("gtsam")
    cams = rc.gtsam_cameras(rec)
    for m in range(rec.n_observations):
        g = cams[rec.camera[m]].project(rec.points[rec.point[m]])
        assert np.allclose(g, rec.xy[m], atol=1e-9)
    assert isinstance(cams[0], gtsam.PinholeCameraCal3Bundler)


def test_track_lengths():
    s = _scene(5)
    keep = ~((s["camera"] == 0) & (s["point"] < 2))
    rec = rc.Reconstruction(**{**s, "camera": s["camera"][keep], "point": s["point"][keep],
                               "xy": s["xy"][keep]})
    assert np.array_equal(rc.track_lengths(rec), [2, 2, 3, 3, 3, 3])
    pts, obs = rc.tracks_of_length(rec, 2)
    assert np.array_equal(pts, [0, 1]) and obs.shape == (2, 2)
    assert rc.tracks_of_length(rec, 4)[1].shape == (0, 4)


def _bad_bundler(s):
    good = _bundler_text(s)
    lines = good.splitlines()
    cases = {
        "truncated": ("\n".join(lines[:-3]) + "\n", len(lines) - 3, "ends early"),
        "not a number": (good.replace(lines[2], "abc 0 0", 1), 3, "f k1 k2"),
        "nan": (good.replace(lines[2], "nan 0 0", 1), 3, "finite"),
        "bad rotation": (good.replace(lines[3], "2 0 0", 1), 4, "not a rotation"),
        "zero camera": ("\n".join(lines[:3] + ["0 0 0"] * 3 + lines[6:]) + "\n", 4,
                        "all zero"),
        "camera out of range": (good.replace(lines[-1], "1 7 0 1.0 2.0", 1), len(lines),
                                "camera index"),
        "too many views": (good.replace(lines[-1], "9 " + lines[-1][2:], 1), len(lines),
                           "views"),
        "view twice": (good.replace(lines[-1], "2 0 0 1.0 2.0 0 1 3.0 4.0", 1), len(lines),
                       "twice"),
        "negative focal": (good.replace(lines[2], "-500 0 0", 1), 3, "positive"),
        "extra data": (good + "1 2 3\n", len(lines) + 1, "unexpected"),
        "no points": (good.replace(lines[1], "3 0", 1), 2, "number of points"),
    }
    return cases


@pytest.mark.parametrize("case", list(_bad_bundler(_scene())))
def test_bad_bundler_files_name_file_and_line(tmp_path, case):
    text, line, what = _bad_bundler(_scene())[case]
    path = _write(tmp_path, text, "bad.out")
    with pytest.raises(DataFormatError) as err:
        rc.read_bundler(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}, line {line}:"), msg
    assert what in msg, msg


def _bad_bal(s):
    good = _bal_text(s)
    lines = good.splitlines()
    n_obs = len(s["xy"])
    return {
        "truncated": ("\n".join(lines[:-1]) + "\n", len(lines) - 1, "ends early"),
        "point out of range": (good.replace(lines[1], "0 99 1.0 2.0", 1), 2, "point index"),
        "duplicate": (good.replace(lines[2], lines[1], 1), 3, "twice"),
        "text in camera": (good.replace(lines[n_obs + 7], "x", 1), n_obs + 8, "nine"),
        "inf point": (good.replace(lines[-1], "inf", 1), len(lines), "finite"),
        "zero focal": (good.replace(lines[n_obs + 7], "0.0", 1), n_obs + 8, "positive"),
    }


@pytest.mark.parametrize("case", list(_bad_bal(_scene())))
def test_bad_bal_files_name_file_and_line(tmp_path, case):
    text, line, what = _bad_bal(_scene())[case]
    path = _write(tmp_path, text, "bad.txt")
    with pytest.raises(DataFormatError) as err:
        rc.read_bal(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}, line {line}:"), msg
    assert what in msg, msg


def test_binary_and_missing_files(tmp_path):
    with pytest.raises(DataFormatError, match="not a text file"):
        rc.read_bundler(_write(tmp_path, b"\xff\xfe\x00\x81", "bin.out"))
    with pytest.raises(DataFormatError, match="cannot be read"):
        rc.read_bal(tmp_path / "missing.txt")


def test_bundle_adjustment_redundancy_gauge_and_numbers():
    gtsam = pytest.importorskip("gtsam")
    assert gtsam
    s = _scene(6, C=3, P=15)
    rng = np.random.default_rng(6)
    noisy = rc.Reconstruction(**{**s, "xy": s["xy"] + 0.5 * rng.normal(size=s["xy"].shape)})
    M, C, P = noisy.n_observations, 3, 15
    for cal, cams, r in (("fixed", "free", 2 * M - 6 * C - 3 * P + 7),
                         ("free", "free", 2 * M - 9 * C - 3 * P + 7),
                         ("fixed", "fixed", 2 * M - 3 * P)):
        ba = rc.gtsam_bundle_adjust(noisy, 0.5, calibration=cal, cameras=cams)
        assert ba.redundancy == r, (cal, cams)
        assert abs(np.nansum(ba.redundancy_numbers) - r) < 1e-6 * r, (cal, cams)
        assert np.all((ba.redundancy_numbers > -1e-9) & (ba.redundancy_numbers < 1 + 1e-9))
        # the gauge holds camera 0 and the distance to camera 1
        assert np.allclose(ba.rec.Z[0], noisy.Z[0], atol=1e-6)
        assert np.isclose(np.linalg.norm(ba.rec.Z[1] - ba.rec.Z[0]),
                          np.linalg.norm(noisy.Z[1] - noisy.Z[0]), rtol=1e-6)
        omega = np.sum(rc.reprojection_residuals(ba.rec) ** 2) / 0.25
        assert np.isclose(ba.sigma0**2, omega / r)
        if cal == "fixed":
            assert np.array_equal(ba.rec.focal, noisy.focal) or np.allclose(
                ba.rec.focal, noisy.focal, rtol=1e-4)
    # with the cameras fixed, GTSAM's marginal is the package's pinhole covariance (no distortion)
    flat = rc.Reconstruction(**{**s, "k1": 0 * s["k1"], "k2": 0 * s["k2"],
                                "xy": rc.project(s["points"][s["point"]], s["R"][s["camera"]],
                                                 s["Z"][s["camera"]], s["focal"][s["camera"]])})
    fix = rc.gtsam_bundle_adjust(flat, 0.5, cameras="fixed")
    Kc = np.stack([np.diag([f, f, 1.0]) for f in s["focal"]])
    for j in range(3):
        ref = tr.pinhole_covariance(s["points"][j], Kc, s["R"], s["Z"], 0.5)
        assert np.allclose(fix.point_covariance(j), ref, rtol=1e-6, atol=0)


def test_ransac_finds_the_plane_and_its_inliers():
    rng = np.random.default_rng(7)
    n_in, n_out = 60, 30
    P = np.c_[rng.uniform(-1, 1, (n_in, 2)), np.zeros(n_in)]
    sig = 0.01
    P[:, 2] += sig * rng.normal(size=n_in)
    Q = rng.uniform(-1, 1, (n_out, 3)) * [1, 1, 0.5]
    Q[:, 2] += np.sign(Q[:, 2]) * 0.1                   # clearly off the plane
    X = np.concatenate([P, Q])
    cov = np.broadcast_to(sig**2 * np.eye(3), (len(X), 3, 3)).copy()
    inl, A = rc.ransac_plane(X, cov, np.random.default_rng(0))
    assert np.all(~inl[n_in:])
    assert inl[:n_in].sum() >= 0.99 * n_in - 3           # alpha = 0.001 per point
    assert abs(abs(A[2]) - 1) < 1e-2
    # the threshold is k standard deviations: with k = 0 no point but the three is inlier
    inl0, _ = rc.ransac_plane(X, cov, np.random.default_rng(0), k=1e-9, iterations=5)
    assert inl0.sum() == 3


def test_ransac_tilt_constraint_keeps_only_steep_planes():
    """A plane with its normal 30 deg above the horizontal (120 points) beats a vertical one
    (50 points) unless the tilt allowed is below 30 deg; the vertical plane wins then."""
    rng = np.random.default_rng(11)
    el = np.radians(30.0)
    n1 = np.array([np.cos(el), 0.0, np.sin(el)])          # up = e3
    n2 = np.array([0.0, 1.0, 0.0])

    def on_plane(n, m, off):
        B = np.linalg.svd(n[None])[2][1:]                    # two directions in the plane
        return off * n + rng.uniform(-1, 1, (m, 2)) @ B
    X = np.concatenate([on_plane(n1, 120, 0.0), on_plane(n2, 50, 2.0)])
    sig = 1e-3
    X += sig * rng.normal(size=X.shape)
    cov = np.broadcast_to(sig**2 * np.eye(3), (len(X), 3, 3)).copy()
    up = np.array([0.0, 0.0, 2.0])                           # normalized inside
    for kw, want, n in (({}, slice(0, 120), n1),
                        ({"up": up, "max_tilt": np.radians(35)}, slice(0, 120), n1),
                        ({"up": up, "max_tilt": np.radians(25)}, slice(120, 170), n2)):
        inl, A = rc.ransac_plane(X, cov, np.random.default_rng(3), iterations=3000, **kw)
        mask = np.zeros(len(X), bool)
        mask[want] = True
        assert np.all(~inl[~mask])
        assert inl[mask].sum() >= mask.sum() - 3
        assert abs(abs(A[:3] @ n) - 1) < 1e-3
        assert np.max(np.abs(X[inl] @ A[:3] + A[3])) < 4 * sig    # the plane through its points
    with pytest.raises(DegenerateGeometryError):             # no plane is that steep
        rc.ransac_plane(X[:120], cov[:120], np.random.default_rng(3), iterations=200, up=up,
                        max_tilt=np.radians(1))
