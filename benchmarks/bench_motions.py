"""Benchmarks of batched uncertainty propagation (pcvnotes.motions) against Python loops over
pycolmap (Rigid3d and its covariance propagation) and GTSAM (Pose3 with Jacobians), and against
pytransform3d's per-call functions (run with `make bench`).

Each peer computes what pcvnotes returns: the resulting pose and its covariance. pycolmap
perturbs on the left with the twist ordered (rotation, translation), as the book's ``s``; its
relative pose is ``target * base^-1``, so it is given the inverse poses (and the covariance of
their twists), which makes its result ``M1^-1 M2``. GTSAM perturbs on the right; its loop
propagates with the Jacobians of ``between`` / ``compose``. Agreement is asserted once per
comparison on a subset (not timed); benchmarks never assert on time.
"""

import numpy as np
import pytest

from pcvnotes import lie
from pcvnotes import motions as mo

N = 100_000
SIZES = [1_000, 10_000, 100_000, 1_000_000]


def _pairs(n, seed=0):
    rng = np.random.default_rng(seed)
    MA = lie.motion_matrix(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))
    MB = lie.motion_matrix(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))
    # a random 12x12 joint covariance per pair, built in chunks to bound the temporaries
    J = np.empty((n, 12, 12))
    for s in range(0, n, 50_000):
        L = rng.normal(size=(min(50_000, n - s), 12, 12)) * 1e-3
        J[s:s + len(L)] = L @ np.swapaxes(L, -1, -2)
    return MA, MB, np.ascontiguousarray(J[:, :6, :6]), np.ascontiguousarray(J[:, 6:, 6:]), \
        np.ascontiguousarray(J[:, :6, 6:])


@pytest.fixture(scope="module")
def pairs():
    return _pairs(N)


def _joint(CA, CB, CAB):
    return np.concatenate([np.concatenate([CA, CAB], -1),
                           np.concatenate([np.swapaxes(CAB, -1, -2), CB], -1)], -2)


# -- relative motion of correlated pairs, check=True ----------------------------------------

KERNEL_REL = "motions.relative, correlated, check=True, 1e5 pairs"


@pytest.mark.compare(KERNEL_REL, "pcvnotes")
def test_relative_correlated(benchmark, pairs):
    MA, MB, CA, CB, CAB = pairs
    ua, ub = mo.UncertainMotion(MA, CA), mo.UncertainMotion(MB, CB)
    out = benchmark(mo.relative, ua, ub, CAB)
    assert out.cov.shape == (N, 6, 6)


@pytest.mark.compare(KERNEL_REL, "pycolmap loop")
def test_relative_correlated_pycolmap(benchmark, pairs):
    pycolmap = pytest.importorskip("pycolmap")
    MA, MB, CA, CB, CAB = pairs
    # pycolmap: T B^-1 with base B = M2^-1 and target T = M1^-1 is M1^-1 M2; the twists of the
    # inverses are -Ad(M^-1) s, ordered (base, target)
    IA, IB = lie.motion_inverse(MA), lie.motion_inverse(MB)
    KA, KB = -lie.se3_adjoint(IA), -lie.se3_adjoint(IB)
    zero = np.zeros((N, 6, 6))
    K = np.concatenate([np.concatenate([zero, KB], -1), np.concatenate([KA, zero], -1)], -2)
    joint = K @ _joint(CA, CB, CAB) @ np.swapaxes(K, -1, -2)
    base = [pycolmap.Rigid3d(m[:3]) for m in IB]
    target = [pycolmap.Rigid3d(m[:3]) for m in IA]

    def loop():
        return [(target[i] * base[i].inverse(),
                 pycolmap.get_covariance_for_relative_rigid3d(base[i], target[i], joint[i]))
                for i in range(N)]

    out = benchmark.pedantic(loop, rounds=3, iterations=1)
    ours = mo.relative(mo.UncertainMotion(MA[:100], CA[:100]),
                       mo.UncertainMotion(MB[:100], CB[:100]), CAB[:100])
    np.testing.assert_allclose(np.stack([c for _, c in out[:100]]), ours.cov, rtol=1e-9,
                               atol=1e-9 * np.abs(ours.cov).max())
    np.testing.assert_allclose(np.stack([p.matrix() for p, _ in out[:100]]), ours.M[:, :3],
                               atol=1e-12)


@pytest.mark.compare(KERNEL_REL, "gtsam loop (between, Jacobians)")
def test_relative_correlated_gtsam(benchmark, pairs):
    gtsam = pytest.importorskip("gtsam")
    MA, MB, CA, CB, CAB = pairs
    n = N
    # GTSAM's covariances of the right twists: Ad^-1 Sigma_ss Ad^-T
    AiA = lie.se3_adjoint(lie.motion_inverse(MA[:n]))
    AiB = lie.se3_adjoint(lie.motion_inverse(MB[:n]))
    Z = np.zeros((n, 6, 6))
    K = np.concatenate([np.concatenate([AiA, Z], -1), np.concatenate([Z, AiB], -1)], -2)
    joint = K @ _joint(CA[:n], CB[:n], CAB[:n]) @ np.swapaxes(K, -1, -2)
    TA = [gtsam.Pose3(m) for m in MA[:n]]
    TB = [gtsam.Pose3(m) for m in MB[:n]]
    H1, H2 = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")

    def loop():
        out = []
        for i in range(n):
            pose = TA[i].between(TB[i], H1, H2)
            H = np.hstack([H1, H2])
            out.append((pose, H @ joint[i] @ H.T))
        return out

    out = benchmark.pedantic(loop, rounds=3, iterations=1)
    ours = mo.relative(mo.UncertainMotion(MA[:50], CA[:50]), mo.UncertainMotion(MB[:50], CB[:50]),
                       CAB[:50])
    for i in range(50):
        pose, cov = mo.UncertainMotion(ours.M[i], ours.cov[i]).to_gtsam()
        np.testing.assert_allclose(cov, out[i][1], rtol=1e-9, atol=1e-9 * np.abs(cov).max())


# -- concatenation including the construction (validation) of the inputs ---------------------

KERNEL_CAT = "motions.concatenate incl. construction, correlated, 1e5"


@pytest.mark.compare(KERNEL_CAT, "pcvnotes")
def test_concatenate_with_construction(benchmark, pairs):
    MA, MB, CA, CB, CAB = pairs

    def run():
        return mo.concatenate(mo.UncertainMotion(MB, CB), mo.UncertainMotion(MA, CA), CAB)

    out = benchmark(run)
    assert out.cov.shape == (N, 6, 6)


@pytest.mark.compare(KERNEL_CAT, "pycolmap loop")
def test_concatenate_with_construction_pycolmap(benchmark, pairs):
    pycolmap = pytest.importorskip("pycolmap")
    MA, MB, CA, CB, CAB = pairs
    # pycolmap composes left * right with the joint covariance ordered (left, right)
    joint = _joint(CB, CA, np.swapaxes(CAB, -1, -2))

    def loop():
        out = []
        for i in range(N):
            a, b = pycolmap.Rigid3d(MA[i, :3]), pycolmap.Rigid3d(MB[i, :3])
            out.append((b * a, pycolmap.get_covariance_for_composed_rigid3d(b, joint[i])))
        return out

    out = benchmark.pedantic(loop, rounds=3, iterations=1)
    ours = mo.concatenate(mo.UncertainMotion(MB[:100], CB[:100]),
                          mo.UncertainMotion(MA[:100], CA[:100]), CAB[:100])
    np.testing.assert_allclose(np.stack([c for _, c in out[:100]]), ours.cov, rtol=1e-9,
                               atol=1e-9 * np.abs(ours.cov).max())


# -- linear scaling (the ratio table compares; these rows give the log-log slope) -----------


@pytest.fixture(scope="module", params=SIZES, ids=[f"n={n:.0e}" for n in SIZES])
def sized(request):
    return _pairs(request.param, seed=1)


def test_relative_scaling(benchmark, sized):
    MA, MB, CA, CB, CAB = sized
    ua, ub = mo.UncertainMotion(MA, CA), mo.UncertainMotion(MB, CB)
    benchmark.extra_info["n"] = len(MA)
    benchmark.pedantic(mo.relative, (ua, ub, CAB), rounds=3, iterations=1)


# -- pytransform3d (one pose per call) -----------------------------------------------------

N_PT = 10_000


@pytest.mark.compare("motions inverse, 1e4 poses", "pcvnotes")
def test_inverse_batched(benchmark, pairs):
    MA, _, CA, _, _ = pairs
    u = mo.UncertainMotion(MA[:N_PT], CA[:N_PT], "s")
    out = benchmark(u.inverse)
    assert out.cov.shape == (N_PT, 6, 6)


@pytest.mark.compare("motions inverse, 1e4 poses", "pytransform3d loop")
def test_inverse_pytransform3d_loop(benchmark, pairs):
    pt_unc = pytest.importorskip("pytransform3d.uncertainty")
    MA, _, CA, _, _ = pairs

    def loop():
        return [pt_unc.invert_uncertain_transform(MA[i], CA[i]) for i in range(N_PT)]

    out = benchmark(loop)
    ours = mo.UncertainMotion(MA[:N_PT], CA[:N_PT]).inverse().cov
    np.testing.assert_allclose(np.stack([c for _, c in out]), ours, rtol=1e-10, atol=1e-18)


@pytest.mark.compare("motions concatenate (independent), 1e4 poses", "pcvnotes")
def test_concatenate_batched(benchmark, pairs):
    MA, MB, CA, CB, _ = pairs
    ua = mo.UncertainMotion(MA[:N_PT], CA[:N_PT])
    ub = mo.UncertainMotion(MB[:N_PT], CB[:N_PT])
    out = benchmark(mo.concatenate, ub, ua)
    assert out.cov.shape == (N_PT, 6, 6)


@pytest.mark.compare("motions concatenate (independent), 1e4 poses", "pytransform3d loop")
def test_concatenate_pytransform3d_loop(benchmark, pairs):
    pt_unc = pytest.importorskip("pytransform3d.uncertainty")
    MA, MB, CA, CB, _ = pairs

    def loop():
        return [pt_unc.concat_globally_uncertain_transforms(MA[i], CA[i], MB[i], CB[i])
                for i in range(N_PT)]

    out = benchmark(loop)
    ours = mo.concatenate(mo.UncertainMotion(MB[:N_PT], CB[:N_PT]),
                          mo.UncertainMotion(MA[:N_PT], CA[:N_PT])).cov
    pt = np.stack([c for _, c in out])
    assert np.abs(pt - ours).max() / np.abs(ours).max() < 1e-3  # fourth-order terms only
