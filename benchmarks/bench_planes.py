"""Benchmarks of the batched plane kernels (run with `make bench`).

Peers: OpenCV's PCA of a point set (``cv2.PCACompute2``, the normal is the last eigenvector) in
a loop over the sets, and scipy's ``Rotation.align_vectors`` (Kabsch) in a loop over the sets.
Each pair of contenders solves the same problem; the test asserts they agree, never on time.
"""

import numpy as np
import pytest

from pcvnotes import planes as pl

SETS, POINTS = 10_000, 25


@pytest.fixture(scope="module")
def point_sets():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (SETS, POINTS, 3)) * [3.0, 1.0, 0.0]
    return X + 0.01 * rng.standard_normal(X.shape) + [1.0, 2.0, 3.0]


@pytest.fixture(scope="module")
def normal_pairs():
    from pcvnotes.lie import so3_exp
    rng = np.random.default_rng(1)
    N = rng.standard_normal((SETS, 6, 3))
    N /= np.linalg.norm(N, axis=-1, keepdims=True)
    R = so3_exp(rng.standard_normal((SETS, 3)))
    Np = np.einsum("kij,knj->kni", R, N) + 0.01 * rng.standard_normal(N.shape)
    return N, Np / np.linalg.norm(Np, axis=-1, keepdims=True)


@pytest.mark.compare("plane fit, 1e4 sets of 25 points", "pcvnotes")
def test_compare_plane_fit(benchmark, point_sets):
    fit = benchmark(pl.fit_plane_isotropic, point_sets)
    assert fit.normal.shape == (SETS, 3)


@pytest.mark.compare("plane fit, 1e4 sets of 25 points", "cv2.PCACompute2 loop")
def test_compare_plane_fit_cv2(benchmark, point_sets):
    cv2 = pytest.importorskip("cv2")

    def run():
        out = np.empty((SETS, 3))
        for k in range(SETS):
            _, vec, _ = cv2.PCACompute2(point_sets[k], mean=None)
            out[k] = vec[2]
        return out

    normals = benchmark(run)
    ref = pl.fit_plane_isotropic(point_sets).normal
    assert np.allclose(np.abs(np.sum(normals * ref, -1)), 1.0, atol=1e-9)


@pytest.mark.compare("rotation from normals, 1e4 sets of 6", "pcvnotes")
def test_compare_rotation_from_normals(benchmark, normal_pairs):
    R = benchmark(pl.rotation_from_normals, *normal_pairs)
    assert R.shape == (SETS, 3, 3)


@pytest.mark.compare("rotation from normals, 1e4 sets of 6", "scipy align_vectors loop")
def test_compare_rotation_from_normals_scipy(benchmark, normal_pairs):
    from scipy.spatial.transform import Rotation
    N, Np = normal_pairs

    def run():
        return np.stack([Rotation.align_vectors(Np[k], N[k])[0].as_matrix() for k in range(SETS)])

    R = benchmark(run)
    assert np.allclose(R, pl.rotation_from_normals(N, Np), atol=1e-10)


def test_correlated_plane_fit_batch(benchmark):
    """The dense-covariance Gauss-Helmert fit of planes_from_points (no peer solves it)."""
    rng = np.random.default_rng(2)
    I, K = 12, 2000
    X = np.c_[rng.uniform(-2, 2, I), rng.uniform(-1, 1, I), np.zeros(I)]
    L = 1e-3 * rng.standard_normal((3 * I, 3 * I))
    cov = L @ L.T + 1e-6 * np.eye(3 * I)
    Xk = X + (np.linalg.cholesky(cov) @ rng.standard_normal((3 * I, K))).T.reshape(K, I, 3)
    fit = benchmark(pl.fit_plane_correlated, Xk, cov)
    assert fit.A.shape == (K, 4)
