"""Benchmarks of batched uncertainty propagation (pcvnotes.motions) against pytransform3d's
per-call functions, N = 10^4 poses (run with `make bench`)."""

import numpy as np
import pytest

from pcvnotes import lie
from pcvnotes import motions as mo

pt_unc = pytest.importorskip("pytransform3d.uncertainty")

N = 10_000
N_LOOP = 1_000  # pytransform3d is called in a Python loop on this many poses

pytestmark = pytest.mark.benchmark


@pytest.fixture(scope="module")
def poses():
    rng = np.random.default_rng(0)
    MA = lie.motion_matrix(lie.so3_exp(rng.normal(size=(N, 3))), rng.normal(size=(N, 3)))
    MB = lie.motion_matrix(lie.so3_exp(rng.normal(size=(N, 3))), rng.normal(size=(N, 3)))
    L = rng.normal(size=(N, 12, 12)) * 1e-3
    J = L @ np.swapaxes(L, -1, -2)
    return MA, MB, J


def test_inverse_batched(benchmark, poses):
    MA, _, J = poses
    u = mo.UncertainMotion(MA, J[:, :6, :6], "s")
    out = benchmark(u.inverse)
    assert out.cov.shape == (N, 6, 6)


def test_concatenate_batched(benchmark, poses):
    MA, MB, J = poses
    ua, ub = mo.UncertainMotion(MA, J[:, :6, :6]), mo.UncertainMotion(MB, J[:, 6:, 6:])
    out = benchmark(mo.concatenate, ub, ua)
    assert out.cov.shape == (N, 6, 6)


@pytest.mark.parametrize("check", [True, False])
def test_relative_correlated_batched(benchmark, poses, check):
    MA, MB, J = poses
    ua, ub = mo.UncertainMotion(MA, J[:, :6, :6]), mo.UncertainMotion(MB, J[:, 6:, 6:])
    out = benchmark(mo.relative, ua, ub, J[:, :6, 6:], None, check)
    assert out.cov.shape == (N, 6, 6)


def test_inverse_pytransform3d_loop(benchmark, poses):
    MA, _, J = poses

    def loop():
        return [pt_unc.invert_uncertain_transform(MA[i], J[i, :6, :6]) for i in range(N_LOOP)]

    out = benchmark(loop)
    ours = mo.UncertainMotion(MA[:N_LOOP], J[:N_LOOP, :6, :6]).inverse().cov
    np.testing.assert_allclose(np.stack([c for _, c in out]), ours, rtol=1e-10, atol=1e-18)


def test_concatenate_pytransform3d_loop(benchmark, poses):
    MA, MB, J = poses

    def loop():
        return [pt_unc.concat_globally_uncertain_transforms(MA[i], J[i, :6, :6], MB[i],
                                                            J[i, 6:, 6:]) for i in range(N_LOOP)]

    out = benchmark(loop)
    ours = mo.concatenate(mo.UncertainMotion(MB[:N_LOOP], J[:N_LOOP, 6:, 6:]),
                          mo.UncertainMotion(MA[:N_LOOP], J[:N_LOOP, :6, :6])).cov
    pt = np.stack([c for _, c in out])
    assert np.abs(pt - ours).max() / np.abs(ours).max() < 1e-3  # fourth-order terms only
