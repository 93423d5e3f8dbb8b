"""Selected inverse (rao.selected_inverse) against SelInv and CHOLMOD (issue 12).

Matrices: a 2D grid Laplacian plus 0.1 I (n = 1e5), and a banded bundle-like matrix (6x6 blocks,
each coupled with the next three; n = 1e5 and 1e6). Peak memory of each call goes into
``extra_info["peak_MB"]``: the rise of the process's peak resident set during the call (the peak
is reset through /proc/self/clear_refs first). The peers are optional
(benchmarks/requirements-peers.txt) and skipped cleanly when they are not installed.
"""

import gc

import numpy as np
import pytest
import scipy.sparse as sps

from pcvnotes import rao


def grid(n):
    m = int(round(np.sqrt(n)))
    T = sps.diags([-np.ones(m - 1), 2 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    return (sps.kron(T, sps.identity(m)) + sps.kron(sps.identity(m), T)
            + 0.1 * sps.identity(m * m)).tocsc()


def banded(n, block=6, neighbours=3, seed=0):
    rng = np.random.default_rng(seed)
    nb = n // block
    base = np.arange(nb) * block
    ii, jj = np.meshgrid(np.arange(block), np.arange(block), indexing="ij")
    rows, cols, vals = [], [], []
    for k in range(0, neighbours + 1):
        b = base[:nb - k]
        v = rng.standard_normal((b.size, block, block)) * 0.1
        r = (b[:, None, None] + k * block + ii).ravel()
        c = (b[:, None, None] + jj).ravel()
        rows += [r, c]
        cols += [c, r]
        vals += [v.ravel(), v.ravel()]
    A = sps.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(nb * block,) * 2).tocsc()
    return (A + sps.diags(np.asarray(abs(A).sum(1)).ravel() + 1.0)).tocsc()


def _status(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) / 1024
    return float("nan")


def _peak_mb(fn):
    gc.collect()
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return float("nan")
    base = _status("VmRSS")
    fn()
    return _status("VmHWM") - base


CASES = {"grid, n = 1e5": (grid, 100_000), "banded, n = 1e5": (banded, 100_000),
         "banded, n = 1e6": (banded, 1_000_000)}
_MATS = {}


def _matrix(case):
    if case not in _MATS:
        make, n = CASES[case]
        _MATS.clear()
        _MATS[case] = make(n)
    return _MATS[case]


def _run(benchmark, case, fn, rounds):
    benchmark.extra_info["peak_MB"] = _peak_mb(fn)
    benchmark.pedantic(fn, rounds=rounds, iterations=1)


def _pcvnotes(benchmark, case, rounds=3):
    N = _matrix(case)
    rao.selected_inverse(grid(400))        # compiled kernels loaded before timing
    _run(benchmark, case, lambda: rao.selected_inverse(N), rounds)


def _selinv(benchmark, case, rounds=3):
    selinv = pytest.importorskip("selinv")
    lower = sps.tril(_matrix(case)).tocsc()
    _run(benchmark, case, lambda: selinv.selinv(lower), rounds)


def _cholmod(benchmark, case, rounds=3):
    cholmod = pytest.importorskip("sksparse.cholmod")
    N = _matrix(case)
    _run(benchmark, case, lambda: cholmod.cholesky(N), rounds)


K1 = "selected inverse, grid, n = 1e5"
K2 = "selected inverse, banded, n = 1e5"
K3 = "selected inverse, banded, n = 1e6"


@pytest.mark.compare(K1, "pcvnotes")
def test_grid_1e5_pcvnotes(benchmark):
    _pcvnotes(benchmark, "grid, n = 1e5")


@pytest.mark.compare(K1, "SelInv")
def test_grid_1e5_selinv(benchmark):
    _selinv(benchmark, "grid, n = 1e5")


@pytest.mark.compare(K1, "CHOLMOD factorization only")
def test_grid_1e5_cholmod(benchmark):
    _cholmod(benchmark, "grid, n = 1e5")


@pytest.mark.compare(K2, "pcvnotes")
def test_banded_1e5_pcvnotes(benchmark):
    _pcvnotes(benchmark, "banded, n = 1e5")


@pytest.mark.compare(K2, "SelInv")
def test_banded_1e5_selinv(benchmark):
    _selinv(benchmark, "banded, n = 1e5")


@pytest.mark.compare(K2, "CHOLMOD factorization only")
def test_banded_1e5_cholmod(benchmark):
    _cholmod(benchmark, "banded, n = 1e5")


@pytest.mark.compare(K3, "pcvnotes")
def test_banded_1e6_pcvnotes(benchmark):
    _pcvnotes(benchmark, "banded, n = 1e6", rounds=1)


@pytest.mark.compare(K3, "SelInv")
def test_banded_1e6_selinv(benchmark):
    _selinv(benchmark, "banded, n = 1e6", rounds=1)


# -- a real sparse problem: the pose graph sphere2500 that ships with GTSAM (issue 13) -----------

K4 = "selected inverse, sphere2500 pose graph (15000 unknowns), all 2500 pose blocks"


@pytest.fixture(scope="module")
def sphere2500():
    """Normal matrix of sphere2500 linearized at the odometry chain, gauge fixed by a prior on
    pose 0 (as in chapter 2), with the graph and values for gtsam.Marginals."""
    gtsam = pytest.importorskip("gtsam")
    graph_all, _ = gtsam.load3D(gtsam.findExampleDataFile("sphere2500.txt"))
    graph, poses = gtsam.NonlinearFactorGraph(), {0: gtsam.Pose3()}
    for i in range(graph_all.size()):
        f = graph_all.at(i)
        a, b = f.keys()
        graph.add(f)
        if b == a + 1 and a in poses and b not in poses:
            poses[b] = poses[a].compose(f.measured())
    values = gtsam.Values()
    for k, p in poses.items():
        values.insert(k, p)
    graph.add(gtsam.PriorFactorPose3(0, poses[0], gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    r, c, v = graph.linearize(values).sparseJacobian_()
    J = sps.csc_matrix((v, (r.astype(int) - 1, c.astype(int) - 1)))[:, :6 * len(poses)]
    return (J.T @ J).tocsc(), graph, values, len(poses)


@pytest.mark.compare(K4, "pcvnotes")
def test_sphere2500_selected_inverse(benchmark, sphere2500):
    N, graph, values, P = sphere2500
    Z = benchmark.pedantic(rao.selected_inverse, (N,), rounds=3, iterations=1)
    import gtsam
    marg = gtsam.Marginals(graph, values)
    rel = 0.0
    for k in range(0, P, 25):
        B = marg.marginalCovariance(k)
        rel = max(rel, np.abs(Z[6 * k:6 * k + 6, 6 * k:6 * k + 6].toarray() - B).max()
                  / np.abs(B).max())
    benchmark.extra_info["max_rel_block_difference"] = rel
    assert rel < 1e-8      # measured 2.4e-9: the conditioning of N limits both solvers


@pytest.mark.compare(K4, "gtsam.Marginals (all blocks)")
def test_sphere2500_gtsam_marginals(benchmark, sphere2500):
    import gtsam
    _, graph, values, P = sphere2500

    def marginals():
        marg = gtsam.Marginals(graph, values)
        return [marg.marginalCovariance(k) for k in range(P)]

    benchmark.pedantic(marginals, rounds=1, iterations=1)
