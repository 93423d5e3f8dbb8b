"""Tests of pcvnotes.validation beyond its contracts: the fast batched semidefinite test accepts
exactly what the eigenvalue criterion accepts."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcvnotes import CovarianceError, NotARotationError
from pcvnotes.validation import check_covariance, check_rotation


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-1e-6, 1e-6), st.sampled_from([3, 6, 12]),
       st.integers(1, 3))
def test_semidefinite_check_is_the_eigenvalue_criterion(seed, shift, d, batch):
    """Matrices with their smallest eigenvalue moved to `shift` times the largest: accepted iff
    every eigenvalue is >= -1e-9 times the largest (the documented criterion), input unchanged.
    The fast Cholesky path decides most of them; the criterion is evaluated here independently."""
    rng = np.random.default_rng(seed)
    Cs = []
    for _ in range(batch):
        Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
        w = rng.uniform(0.1, 1.0, size=d) * 10.0 ** rng.uniform(-4, 4)
        w[0] = shift * w.max()
        C = (Q * w) @ Q.T
        Cs.append(0.5 * (C + C.T))
    C = np.stack(Cs)
    before = C.copy()
    eig = np.linalg.eigvalsh(C)
    criterion = bool(np.all(eig >= -1e-9 * eig[..., -1:]))
    try:
        check_covariance(C, d, "C", semidefinite=True)
        accepted = True
    except CovarianceError:
        accepted = False
    # within a hair of the bound the two evaluations of the eigenvalues may round differently
    margin = np.min(np.abs(eig[..., 0] + 1e-9 * eig[..., -1]) / eig[..., -1])
    if margin > 1e-12:
        assert accepted == criterion
    np.testing.assert_array_equal(C, before)


def test_semidefinite_fast_path_over_chunks():
    """A batch longer than one block (4096) with one bad matrix in the last block is refused."""
    C = np.tile(np.eye(4), (5000, 1, 1))
    check_covariance(C, 4, "C", semidefinite=True)
    C[-1, 0, 0] = -1e-3
    with pytest.raises(CovarianceError):
        check_covariance(C, 4, "C", semidefinite=True)


def test_rotation_determinant_by_triple_product():
    R = np.eye(3)
    check_rotation(np.stack([R, R]))
    with pytest.raises(NotARotationError):
        check_rotation(np.stack([R, np.diag([1.0, 1.0, -1.0])]))
