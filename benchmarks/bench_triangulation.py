"""Benchmarks of the batched triangulation kernels (pcvnotes.triangulation) against their peers:
OpenCV's two-view DLT, a loop over pycolmap's multi-view triangulation, and a loop over GTSAM's
optimizing triangulation with Marginals (run with `make bench`; they report, never assert on
time). The scaling rows time the same kernel at 1e3 ... 1e6 points (log-log slope in the
chapter on triangulation with directions and in the closing note)."""

import numpy as np
import pytest

from pcvnotes import triangulation as tr
from pcvnotes.lie import so3_exp

pytestmark = pytest.mark.benchmark

N_DLT = 100_000
N_GTSAM = 1_000        # GTSAM and the book at the same size: the ratio is per point


def _scene(K, n, seed=0, sigma=1e-3):
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(K, 3)) * [2.0, 2.0, 0.3]
    X = rng.normal(size=(n, 3)) * 0.5 + [0.0, 0.0, 8.0]
    d = tr.simulate_directions(X, Z, sigma, rng)
    R = so3_exp(0.1 * rng.normal(size=(K, 3)))
    return Z, X, d, R


@pytest.fixture(scope="module")
def two_views():
    Z, X, d, R = _scene(2, N_DLT)
    P = tr.projection_matrices(R, Z)
    x = np.einsum("kij,nkj->nki", R, d)
    pts = x[..., :2] / x[..., 2:]
    return P, x, [np.ascontiguousarray(pts[:, k].T) for k in range(2)]


@pytest.fixture(scope="module")
def five_views():
    Z, X, d, R = _scene(5, N_DLT)
    P = tr.projection_matrices(R, Z)
    return P, np.einsum("kij,nkj->nki", R, d)


@pytest.mark.compare("triangulate_dlt, 2 views, 1e5 points", "pcvnotes")
def test_dlt_two_views(benchmark, two_views):
    P, x, _ = two_views
    benchmark(tr.triangulate_dlt, P, x)


@pytest.mark.compare("triangulate_dlt, 2 views, 1e5 points", "cv2.triangulatePoints")
def test_dlt_two_views_cv2(benchmark, two_views):
    cv2 = pytest.importorskip("cv2")
    P, x, pts = two_views
    h = benchmark(cv2.triangulatePoints, P[0], P[1], pts[0], pts[1])
    # the same problem, weighted differently (pixel rows against unit directions)
    assert np.median(np.abs((h[:3] / h[3]).T - tr.triangulate_dlt(P, x))) < 1e-2


@pytest.mark.compare("triangulate_dlt, 5 views, 1e5 points", "pcvnotes")
def test_dlt_five_views(benchmark, five_views):
    P, x = five_views
    benchmark(tr.triangulate_dlt, P, x)


@pytest.mark.compare("triangulate_dlt, 5 views, 1e5 points", "pycolmap loop")
def test_dlt_five_views_pycolmap(benchmark, five_views):
    pycolmap = pytest.importorskip("pycolmap")
    P, x = five_views
    cams = [np.ascontiguousarray(p) for p in P]

    def loop():
        # pycolmap returns a 3-vector ((3,) or (3, 1) depending on the release)
        return np.array([pycolmap.triangulate_multi_view_point(cams, x[i])
                         for i in range(len(x))]).reshape(len(x), 3)

    out = benchmark.pedantic(loop, rounds=2, iterations=1)
    assert np.median(np.abs(out - tr.triangulate_dlt(P, x))) < 1e-2


@pytest.fixture(scope="module")
def ml_scene():
    Z, X, d, R = _scene(5, N_GTSAM)
    return Z, d


@pytest.mark.compare("triangulate_ml with covariance, 5 views, 1e3 points", "pcvnotes")
def test_ml(benchmark, ml_scene):
    Z, d = ml_scene
    benchmark(tr.triangulate_ml, Z, d, 1e-3)


@pytest.mark.compare("triangulate_ml with covariance, 5 views, 1e3 points",
                     "gtsam loop (triangulatePoint3 + Marginals)")
def test_ml_gtsam(benchmark, ml_scene):
    pytest.importorskip("gtsam")
    Z, d = ml_scene
    X, C = benchmark.pedantic(tr.gtsam_triangulate, args=(Z, d, 1e-3), rounds=3, iterations=1)
    ours = tr.triangulate_ml(Z, d, 1e-3)
    sd = np.sqrt(np.diagonal(ours.cov_x, axis1=-2, axis2=-1))
    assert np.max(np.abs(X - ours.x) / sd) < 0.05


@pytest.fixture(scope="module")
def pinhole_scene():
    rng = np.random.default_rng(1)
    Z = rng.normal(size=(5, 3)) * [2.0, 2.0, 0.3]
    X = rng.normal(size=(N_GTSAM, 3)) * 0.5 + [0.0, 0.0, 8.0]
    f = tr.unit([0.0, 0.0, 8.0] - Z)
    J = tr.tangent_basis(f)
    R = np.stack([J[..., 0], J[..., 1], f], -2)
    R[:, 0] *= np.sign(np.linalg.det(R))[:, None]
    cal = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    x = tr.pinhole_project(X, cal, R, Z) + 0.5 * rng.normal(size=(N_GTSAM, 5, 2))
    return cal, R, Z, x


@pytest.mark.compare("triangulate_pinhole with covariance, 5 views, 1e3 points", "pcvnotes")
def test_pinhole(benchmark, pinhole_scene):
    benchmark(tr.triangulate_pinhole, *pinhole_scene, 0.5)


@pytest.mark.compare("triangulate_pinhole with covariance, 5 views, 1e3 points",
                     "gtsam loop (triangulatePoint3 + Marginals)")
def test_pinhole_gtsam(benchmark, pinhole_scene):
    pytest.importorskip("gtsam")
    benchmark.pedantic(tr.gtsam_triangulate_pinhole, args=(*pinhole_scene, 0.5), rounds=3,
                       iterations=1)


@pytest.mark.parametrize("n", [1_000, 10_000, 100_000, 1_000_000])
def test_scaling_ml(benchmark, n):
    Z, X, d, R = _scene(5, n, seed=2)
    benchmark.pedantic(tr.triangulate_ml, args=(Z, d, 1e-3), rounds=3, iterations=1)
    benchmark.extra_info["per_point_us"] = benchmark.stats.stats.min / n * 1e6


@pytest.mark.parametrize("n", [1_000, 10_000, 100_000, 1_000_000])
def test_scaling_dlt(benchmark, n):
    Z, X, d, R = _scene(2, n, seed=3)
    P = tr.projection_matrices(R, Z)
    x = np.einsum("kij,nkj->nki", R, d)
    benchmark.pedantic(tr.triangulate_dlt, args=(P, x), rounds=3, iterations=1)
    benchmark.extra_info["per_point_us"] = benchmark.stats.stats.min / n * 1e6
