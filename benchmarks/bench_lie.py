"""Benchmarks of the batched Lie group functions (run with `make bench`)."""

import numpy as np
import pytest

from pcvnotes import lie

N = 100_000


@pytest.fixture(scope="module")
def twists():
    return np.random.default_rng(0).normal(size=(N, 6))


def test_se3_exp_batched(benchmark, twists):
    M = benchmark(lie.se3_exp, twists)
    assert M.shape == (N, 4, 4)


def test_so3_log_batched(benchmark, twists):
    R = lie.so3_exp(twists[:, :3])
    r = benchmark(lie.so3_log, R)
    assert np.allclose(lie.so3_exp(r), R, atol=1e-12)


@pytest.mark.compare("lie.so3_exp, 1e4 rotation vectors", "pcvnotes")
def test_compare_so3_exp(benchmark):
    r = np.random.default_rng(0).normal(size=(10_000, 3))
    benchmark(lie.so3_exp, r)


@pytest.mark.compare("lie.so3_exp, 1e4 rotation vectors", "scipy Rotation.from_rotvec")
def test_compare_so3_exp_scipy(benchmark):
    from scipy.spatial.transform import Rotation
    r = np.random.default_rng(0).normal(size=(10_000, 3))
    benchmark(lambda: Rotation.from_rotvec(r).as_matrix())


@pytest.mark.compare("lie.so3_exp, 1e5 rotation vectors", "pcvnotes")
def test_compare_so3_exp_1e5(benchmark):
    r = np.random.default_rng(0).normal(size=(100_000, 3))
    benchmark(lie.so3_exp, r)


@pytest.mark.compare("lie.so3_exp, 1e5 rotation vectors", "scipy Rotation.from_rotvec")
def test_compare_so3_exp_1e5_scipy(benchmark):
    from scipy.spatial.transform import Rotation
    r = np.random.default_rng(0).normal(size=(100_000, 3))
    benchmark(lambda: Rotation.from_rotvec(r).as_matrix())


@pytest.mark.compare("lie.so3_log, 1e5 rotations", "pcvnotes")
def test_compare_so3_log(benchmark):
    R = lie.so3_exp(np.random.default_rng(0).normal(size=(100_000, 3)))
    benchmark(lie.so3_log, R)


@pytest.mark.compare("lie.so3_log, 1e5 rotations", "scipy Rotation.as_rotvec")
def test_compare_so3_log_scipy(benchmark):
    from scipy.spatial.transform import Rotation
    R = lie.so3_exp(np.random.default_rng(0).normal(size=(100_000, 3)))
    benchmark(lambda: Rotation.from_matrix(R).as_rotvec())
