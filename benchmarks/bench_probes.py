"""Benchmarks of batched absolute orientation (run with `make bench`).

Rows of the peer-ratio table (``compare`` marker): ``probes.absolute_orientation`` (Horn's
quaternion by Newton's method, elementwise over the batch; and the SVD route) against Python loops
over GTSAM's ``Pose3.Align``, scikit-surgerycore's ``orthogonal_procrustes``, OpenCV's
``estimateAffine3D`` with ``force_rotation`` (Umeyama: the same rotation, plus a scale) and scipy's
``Rotation.align_vectors`` (after centring), at 1e2 and 1e4 sets of six markers. The scaling
benchmarks (1e3 to 1e6 sets) give the log-log slope of the batch cost. Each contender's result is
checked against the SVD solution; nothing here asserts on time.

On a shared machine, run with ``--benchmark-timer time.process_time``: runs of a second or more
are always descheduled for part of their wall time, which inflates the large sizes and the slope
(no contender here starts threads, so CPU time is their whole cost).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcvnotes import probes
from pcvnotes.lie import so3_exp

SIX = np.array([[0, 0, 0], [62, 4, 3], [8, 48, -6], [-35, 22, 18], [30, -30, 12], [15, 18, 42.0]])


def point_sets(n, seed=0):
    rng = np.random.default_rng(seed)
    R = so3_exp(np.array([0.4, -0.3, 1.1]))
    x = SIX + rng.normal(size=(n, 6, 3))
    y = SIX @ R.T + np.array([100, -50, 1500.0]) + rng.normal(size=(n, 6, 3))
    return x, y


def _reference(x, y):
    return probes.absolute_orientation(x, y, method="svd")[0]


def _loop_gtsam(x, y):
    gtsam = pytest.importorskip("gtsam")
    # Pose3.Align(a, b) returns aTb with a = aTb * b: a = tracker points, b = probe points
    return np.stack([gtsam.Pose3.Align(a.T, b.T).rotation().matrix() for a, b in zip(y, x)])


def _loop_sksurgery(x, y):
    procrustes = pytest.importorskip("sksurgerycore.algorithms.procrustes")
    return np.stack([procrustes.orthogonal_procrustes(b, a)[0] for a, b in zip(x, y)])


def _loop_cv2(x, y):
    cv2 = pytest.importorskip("cv2")
    return np.stack([cv2.estimateAffine3D(a, b, force_rotation=True)[0][:, :3]
                     for a, b in zip(x, y)])


def _loop_scipy(x, y):
    xc = x - x.mean(1, keepdims=True)
    yc = y - y.mean(1, keepdims=True)
    return np.stack([Rotation.align_vectors(b, a)[0].as_matrix() for a, b in zip(xc, yc)])


PEERS = {"gtsam Pose3.Align loop": _loop_gtsam,
         "scikit-surgerycore orthogonal_procrustes loop": _loop_sksurgery,
         "cv2.estimateAffine3D (force_rotation) loop": _loop_cv2,
         "scipy Rotation.align_vectors loop": _loop_scipy}


def _kernel(n):
    return f"absolute orientation, {n:.0e} sets of 6"


ROWS = [pytest.param(n, role, marks=pytest.mark.compare(_kernel(n), role),
                     id=f"{n:.0e}-{role.split()[0]}")
        for n in (100, 10_000)
        for role in ["pcvnotes"] + list(PEERS)[:1 if n > 100 else None]]


@pytest.mark.parametrize("n, role", ROWS)
def test_compare(benchmark, n, role):
    x, y = point_sets(n)
    if role == "pcvnotes":
        R = benchmark(probes.absolute_orientation, x, y)[0]
    else:
        R = benchmark(PEERS[role], x, y)
    # cv2 estimates a scale too; its rotation is the rigid one, to the precision of its solver
    np.testing.assert_allclose(R, _reference(x, y), atol=1e-6 if "cv2" in role else 1e-10)


@pytest.mark.benchmark(group="absolute orientation, method='svd' (the paper's route)")
@pytest.mark.parametrize("n", [100, 10_000], ids=["1e2", "1e4"])
def test_svd_route(benchmark, n):
    x, y = point_sets(n)
    R, _ = benchmark(probes.absolute_orientation, x, y, method="svd")
    assert R.shape == (n, 3, 3)


@pytest.mark.benchmark(group="absolute orientation, scaling (slope from 1e3 to 1e6)")
@pytest.mark.parametrize("n", [1_000, 10_000, 100_000, 1_000_000],
                         ids=["1e3", "1e4", "1e5", "1e6"])
def test_scaling(benchmark, n):
    x, y = point_sets(n)
    benchmark.extra_info["sets"] = n
    R, _ = benchmark.pedantic(probes.absolute_orientation, (x, y), rounds=3 if n < 1e6 else 2,
                              warmup_rounds=1)
    assert R.shape == (n, 3, 3)
