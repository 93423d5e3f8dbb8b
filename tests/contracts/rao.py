"""Contracts of pcvnotes.rao (note 2: Rao's lemma, self-calibration, the selected inverse)."""

import numpy as np
import scipy.sparse as sps

from contracts import Contract, spd
from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
    SingularMatrixError,
    rao,
)


def _X(n=7, u=2, seed=0):
    return np.random.default_rng(seed).standard_normal((n, u))


def _Z(X, m=3):
    Q, _ = np.linalg.qr(X, mode="complete")
    return Q[:, X.shape[1]:X.shape[1] + m]


def _N(m=6):
    T = sps.diags([-np.ones(m - 1), 2 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    return (sps.kron(T, sps.identity(m)) + sps.kron(sps.identity(m), T)
            + 0.1 * sps.identity(m * m)).tocsc()


def _scan():
    sc, _ = rao.laser_scan_problem(np.random.default_rng(0), 60, 3)
    return sc


def _theta(sc):
    return np.concatenate([np.linspace(-1, 1, sc.n_obj), [0.4, -0.2, 0.1]])


def _rank_deficient():
    X = _X(7, 3)
    X[:, 2] = X[:, 0] - 2 * X[:, 1]
    return X


def _sparse_bad():
    N = _N()
    asym = N.tolil()
    asym[0, 1] += 1.0
    nan = N.copy()
    nan.data[3] = np.nan
    indefinite = N - 2.0 * sps.identity(N.shape[0])
    singular = sps.csc_matrix(np.ones((4, 4)))
    return [("a dense array", {"N": N.toarray()}, ArgumentTypeError),
            ("asymmetric", {"N": asym.tocsc()}, CovarianceError),
            ("NaN", {"N": nan}, NonFiniteError),
            ("indefinite", {"N": indefinite}, CovarianceError),
            ("singular", {"N": singular}, SingularMatrixError),
            ("rectangular", {"N": sps.csc_matrix(np.ones((3, 4)))}, ShapeError),
            ("complex", {"N": sps.csc_matrix(np.eye(3) * (1 + 1j))}, ArgumentTypeError),
            ("empty", {"N": sps.csc_matrix((0, 0))}, ShapeError),
            ("unknown ordering", {"ordering": "metis"}, InvalidValueError)]


def _scaled_inverse(fn):
    """Unit of the weights: N -> c N gives N^-1 -> N^-1 / c, on the same pattern."""
    N = _N()
    Z = fn(N)
    for c in (1e-6, 1e6):
        np.testing.assert_allclose((fn(c * N) * c).toarray(), Z.toarray(), rtol=1e-12,
                                   atol=1e-15 * abs(Z).max())


def _scaled_ldl(fn):
    N = _N()
    perm, L, d = fn(N)
    for c in (1e-6, 1e6):
        p2, L2, d2 = fn(c * N)
        assert np.array_equal(perm, p2)
        np.testing.assert_allclose(L2.toarray(), L.toarray(), atol=1e-12)
        np.testing.assert_allclose(d2 / c, d, rtol=1e-12)


def _scaled_rao_cov(fn):
    X, cov0 = _X(), spd(7, seed=1)
    G = spd(2, seed=2)
    ref = fn(X, cov0, G)
    for c in (1e-6, 1e6):
        np.testing.assert_allclose(fn(X, c**2 * cov0, c**2 * G) / c**2, ref, rtol=1e-10)
        np.testing.assert_allclose(fn(c * X, cov0, G / c**2) * c**2, ref, rtol=1e-10)


def _scaled_conjugate(fn):
    cov = spd(2, seed=3)
    x = np.array([1.0, 0.4])
    ref = fn(cov, x)
    for c in (1e-6, 1e6):
        np.testing.assert_allclose(fn(c**2 * cov, x) / c, ref, rtol=1e-10)
        np.testing.assert_allclose(fn(cov, c * x), ref, rtol=1e-12)


def _shifted_two_mean(fn):
    s2, rho, _ = fn(1.0, 0.0, -1.0, 0.3, 0.7)
    for shift, scale in ((1e7, 1.0), (0.0, 1e-6), (0.0, 1e6)):
        s2b, rhob, _ = fn(scale * 1.0 + shift, shift, scale * -1.0 + shift, 0.3 * scale**2, 0.7)
        assert np.isclose(rhob, rho, rtol=1e-6) and np.isclose(s2b / scale**2, s2, rtol=1e-6)


def _scaled_equicorrelated(fn):
    ref = fn(2.0, 0.3, 5)
    for c in (1e-6, 1e6):
        assert np.isclose(fn(2.0 * c, 0.3, 5) / c**2, ref, rtol=1e-13)


def _scaled_generalized_mean(fn):
    x, y = np.ones(2), np.array([1.0, 0.0])
    ref = fn(x, y, -1.0, 0.3, 0.8)
    for shift, c in ((1e7, 1.0), (0.0, 1e-6), (0.0, 1e6)):
        # y -> c y + shift x is the same problem with theta -> c theta + shift, v -> c^2 v
        S = fn(x, c * y + shift * x, c * -1.0 + shift, c**2 * 0.3, c * 0.8)
        np.testing.assert_allclose(S / c**2, ref, rtol=1e-6, atol=1e-9)


SC = _scan()

CONTRACTS = {
    "rao_covariance": Contract(
        lambda: {"X": _X(), "cov0": spd(7, seed=1), "gamma": spd(2, seed=2),
                 "Z": _Z(_X()), "theta": spd(3, seed=4)},
        {"X": "data", "cov0": "cov", "gamma": "array", "Z": "array", "theta": "array"},
        bad=[("Z^T X != 0", {"Z": np.ones((7, 3))}, CovarianceError),
             ("asymmetric gamma", {"gamma": np.array([[1.0, 2.0], [0.0, 1.0]])},
              CovarianceError),
             ("gamma making Sigma indefinite", {"gamma": -1e3 * np.eye(2)}, CovarianceError),
             ("batched gamma", {"gamma": np.stack([np.eye(2)] * 2)}, ShapeError)]),
    "rao_parameter_covariance": Contract(
        lambda: {"X": _X(), "cov0": spd(7, seed=1), "gamma": spd(2, seed=2)},
        {"X": "data", "cov0": "cov", "gamma": "array"},
        bad=[("rank-deficient design", {"X": _rank_deficient(), "gamma": None},
              SingularMatrixError),
             ("more unknowns than observations", {"X": _X(2, 3), "cov0": np.eye(2),
                                                   "gamma": None}, InsufficientDataError),
             ("asymmetric gamma", {"gamma": np.array([[1.0, 2.0], [0.0, 1.0]])},
              CovarianceError),
             ("gamma making the covariance indefinite", {"gamma": -1e3 * np.eye(2)},
              CovarianceError)],
        invariance=_scaled_rao_cov),
    "equicorrelated_mean_variance": Contract(
        lambda: {"sigma": 2.0, "rho": 0.3, "n": 5},
        {"sigma": "positive", "rho": "data", "n": "count"},
        bad=[("rho below -1/(n-1)", {"rho": -0.3}, CovarianceError),
             ("rho above 1", {"rho": 1.2}, CovarianceError),
             ("sigma and rho do not broadcast", {"sigma": np.ones(2), "rho": np.zeros(3)},
              ShapeError)],
        invariance=_scaled_equicorrelated),
    "conjugate_point": Contract(
        lambda: {"cov": spd(2, seed=3), "x": np.array([1.0, 0.4])},
        {"cov": "cov", "x": "array"}, batch=[("cov", "x")],
        bad=[("x = 0", {"x": np.zeros(2)}, DegenerateGeometryError)],
        invariance=_scaled_conjugate),
    "weight_change_first_order": Contract(
        lambda: {"X": _X(8, 2), "W": spd(8, seed=5), "dW": 0.01 * spd(8, seed=6),
                 "l": np.linspace(0, 1, 8)},
        {"X": "data", "W": "cov", "dW": "data", "l": "array"},
        bad=[("asymmetric dW", {"dW": np.triu(np.ones((8, 8)))}, CovarianceError),
             ("rank-deficient design", {"X": np.ones((8, 2))}, SingularMatrixError)]),
    "selected_inverse": Contract(lambda: {"N": _N()}, {}, bad=_sparse_bad(),
                                 invariance=_scaled_inverse),
    "ldl_factor": Contract(lambda: {"N": _N()}, {}, bad=_sparse_bad(),
                           invariance=_scaled_ldl),
    "SelfCalibration": Contract(
        lambda: {"B": SC.B, "C": SC.C, "cov0_blocks": SC.cov0_blocks, "cov_ca": SC.cov_ca},
        {"C": "data", "cov0_blocks": "cov", "cov_ca": "cov"},
        bad=[("B dense", {"B": SC.B.toarray()}, ArgumentTypeError),
             ("blocks do not fit n", {"cov0_blocks": SC.cov0_blocks[:-1]}, ShapeError)]),
    "bilinear_surface_design": Contract(
        lambda: {"u": np.linspace(0, 1, 9), "v": np.linspace(1, 0, 9), "knots": 3},
        {"u": "data", "v": "data", "knots": "count"},
        bad=[("u outside [0, 1]", {"u": np.linspace(0, 2, 9)}, InvalidValueError),
             ("u and v of different length", {"v": np.zeros(4)}, ShapeError),
             ("one knot", {"knots": 1}, InvalidValueError)]),
    "scanner_calibration_design": Contract(
        lambda: {"u": np.linspace(0, 1, 6), "v": np.linspace(1, 0, 6),
                 "stations": np.array([[-3.0, 5.0, 1.5], [13.0, 3.0, 2.5]]),
                 "station_index": np.array([0, 0, 0, 1, 1, 1]), "extent": 10.0},
        {"u": "data", "v": "data", "stations": "array", "extent": "positive"},
        bad=[("station index out of range", {"station_index": np.array([0, 0, 0, 1, 1, 2])},
              InvalidValueError),
             ("float station index", {"station_index": np.zeros(6)}, ArgumentTypeError),
             ("station below the surface", {"stations": np.array([[0, 0, -1.0], [1, 1, 1.0]])},
              InvalidValueError)]),
    "laser_scan_problem": Contract(
        lambda: {"rng": np.random.default_rng(0), "n_points": 60, "knots": 3, "sigma": 1.0,
                 "extent": 10.0, "cal_std": (0.5, 0.3, 0.2)},
        {"rng": "rng", "n_points": "count", "knots": "count", "sigma": "positive",
         "extent": "positive", "cal_std": "positive"},
        bad=[("n_points not a multiple of block", {"n_points": 61}, InsufficientDataError),
             ("fewer observations than unknowns", {"n_points": 9}, InsufficientDataError),
             ("rho_block 1", {"rho_block": 1.0}, CovarianceError),
             ("rho_block NaN", {"rho_block": np.nan}, NonFiniteError),
             ("two calibration sigmas", {"cal_std": (0.5, 0.3)}, ShapeError)]),
    "sample_scan": Contract(
        lambda: {"sc": SC, "theta": _theta(SC), "rng": np.random.default_rng(0), "size": 3},
        {"theta": "array", "rng": "rng", "size": "count"},
        bad=[("not a problem", {"sc": "scan"}, ArgumentTypeError)]),
    "estimate_model": Contract(
        lambda: {"sc": SC, "y": np.ones((2, SC.n)), "model": "B", "c_a": np.zeros((2, 3))},
        {"y": "array", "model": "option", "c_a": "array"}, batch=[("y", "c_a")],
        bad=[("model B without c_a", {"c_a": None}, ShapeError),
             ("not a problem", {"sc": None}, ArgumentTypeError)]),
    "partial_calibration": Contract(
        lambda: {"sc": SC, "y": np.ones((2, SC.n)), "C1": np.ones((SC.n, 2)),
                 "c_a1": np.zeros((2, 2)), "c_a2": np.zeros((2, 3)),
                 "cov_ca1": np.eye(2)},
        {"y": "array", "C1": "data", "c_a2": "array", "cov_ca1": "cov"},
        batch=[("y", "c_a1")],
        bad=[("c_a1 of the wrong length", {"c_a1": np.zeros((2, 3))}, ShapeError)]),
    "fusion_model": Contract(lambda: {"sc": SC}, bad=[("not a problem", {"sc": 1.0},
                                                          ArgumentTypeError)]),
    "table_covariances": Contract(lambda: {"sc": SC}, bad=[("not a problem", {"sc": 1.0},
                                                               ArgumentTypeError)]),
    "loewner_eigenvalues": Contract(
        lambda: {"A": spd(3, seed=1), "B": spd(3, seed=2)}, {"A": "array", "B": "array"},
        bad=[("empty", {"A": np.zeros((0, 0)), "B": np.zeros((0, 0))}, ShapeError)]),
    "fit_model_a_sparse": Contract(lambda: {"sc": SC, "y": np.ones(SC.n)}, {"y": "array"},
                                   bad=[("batched y", {"y": np.ones((2, SC.n))}, ShapeError)]),
    "fit_model_c_dense": Contract(lambda: {"sc": SC, "y": np.ones(SC.n)}, {"y": "array"},
                                  bad=[("batched y", {"y": np.ones((2, SC.n))}, ShapeError)]),
    "two_mean_special_solution": Contract(
        lambda: {"l1": 1.0, "l2": 0.0, "x": -1.0, "v": 0.3, "k": 0.7},
        {"l1": "data", "l2": "data", "x": "data", "v": "positive", "k": "positive"},
        bad=[("k outside (0.5, 1)", {"k": 1.3}, CovarianceError),
             ("l1 + l2 = 2 x", {"x": 0.5}, DegenerateGeometryError),
             ("l1 = l2", {"l2": 1.0}, DegenerateGeometryError),
             ("vector l1", {"l1": np.ones(2)}, ShapeError)],
        invariance=_shifted_two_mean),
    "generalized_mean_covariance": Contract(
        lambda: {"x": np.ones(2), "y": np.array([1.0, 0.0]), "theta": -1.0, "v": 0.3,
                 "f": 0.8},
        {"x": "array", "y": "array", "theta": "data", "v": "positive", "f": "positive"},
        bad=[("y on the line", {"y": np.array([-1.0, -1.0])}, DegenerateGeometryError),
             ("batched x", {"x": np.ones((2, 2))}, ShapeError)],
        invariance=_scaled_generalized_mean),
}

EXEMPT = {"SelfCalibrationResult": "a frozen record returned by estimate_model, not built by "
                                   "users"}
