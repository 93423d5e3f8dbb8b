"""Benchmarks of batched absolute orientation against a loop over scipy (run with `make bench`).

The chapter (section "Batched absolute orientation") reports the speed-up per point set; the
target of issue 7 is at least 10x against a Python loop over ``Rotation.align_vectors``.
"""

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcvnotes import probes
from pcvnotes.lie import so3_exp

N = 2000
SIX = np.array([[0, 0, 0], [62, 4, 3], [8, 48, -6], [-35, 22, 18], [30, -30, 12], [15, 18, 42.0]])


@pytest.fixture(scope="module")
def point_sets():
    rng = np.random.default_rng(0)
    R = so3_exp(np.array([0.4, -0.3, 1.1]))
    x = SIX + rng.normal(size=(N, 6, 3))
    y = SIX @ R.T + np.array([100, -50, 1500.0]) + rng.normal(size=(N, 6, 3))
    return x, y


def _loop_scipy(x, y):
    xc = x - x.mean(1, keepdims=True)
    yc = y - y.mean(1, keepdims=True)
    return np.stack([Rotation.align_vectors(b, a)[0].as_matrix() for a, b in zip(xc, yc)])


@pytest.mark.benchmark(group="absolute orientation, 2000 sets of 6 markers")
@pytest.mark.parametrize("method", ["svd", "horn"])
def test_batched(benchmark, point_sets, method):
    R, _ = benchmark(probes.absolute_orientation, *point_sets, method=method)
    assert R.shape == (N, 3, 3)


@pytest.mark.benchmark(group="absolute orientation, 2000 sets of 6 markers")
def test_loop_align_vectors(benchmark, point_sets):
    R = benchmark(_loop_scipy, *point_sets)
    assert R.shape == (N, 3, 3)


@pytest.mark.benchmark(group="absolute orientation, 2000 sets of 6 markers")
def test_speedup_at_least_10x(point_sets):
    def best(f):
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            out = f()
            ts.append(time.perf_counter() - t0)
        return min(ts), out

    t_batch, (R_b, _) = best(lambda: probes.absolute_orientation(*point_sets))
    t_loop, R_l = best(lambda: _loop_scipy(*point_sets))
    assert np.abs(R_b - R_l).max() < 1e-12
    assert t_loop / t_batch >= 10, f"speed-up only {t_loop / t_batch:.1f}x"
