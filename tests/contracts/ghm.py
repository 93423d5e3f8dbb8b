"""Contracts of pcvnotes.ghm: bad input raises a clear pcvnotes error (NaN, complex or string
arrays, shapes that do not fit the model, batch axes that do not broadcast, covariances that are
not symmetric positive definite, rank-deficient normal matrices, constraints that do not depend
on the observations, unknown options), and the nonlinear estimate of a circle does not depend on
the origin or the unit of length.

Invariance check of :func:`pcvnotes.ghm.gauss_helmert`: a circle of radius 3 through 12 points
with sigma = 0.05 is fitted, then the origin is moved by 1e6 and the unit scaled by 1e-3 and 1e3.
The centre must move with the origin and scale with the unit, the radius scale with the unit,
the covariance scale with the square of the unit and not change with the origin. Tolerances:
coordinates at 1e6 keep 1e-16 * 1e6 = 1e-10 of absolute precision, 1e-8 of the standard
deviation (about 1e-2) of the centre; the iteration stops at corrections below 1e-8 sigma and
converges quadratically. Estimates must agree to 1e-6 sigma, covariances (which depend on the
estimate only to first order) to a relative 1e-6 with a shift and 1e-9 without.
"""

import numpy as np
from test_ghm import circle_g, circle_jx, circle_jy  # the circle model of the unit tests

from contracts import Contract, spd
from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
    SingularMatrixError,
)

SHIFT, SCALES = 1e6, (1e-3, 1e3)


# -- linear models ---------------------------------------------------------------------------

def _linear(seed=0, N=7, G=5, U=2):
    """A random linear Gauss-Helmert model X x + Y^T y + b = 0 with observations."""
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((G, U))
    Y = rng.standard_normal((N, G))
    b = rng.standard_normal(G)
    return {"X": X, "Y": Y, "b": b, "l": rng.standard_normal(N), "cov_ll": spd(N, seed)}


def _gmm(seed=0, N=6, U=2):
    rng = np.random.default_rng(seed)
    return {"A": rng.standard_normal((N, U)), "l": rng.standard_normal(N),
            "cov_ll": spd(N, seed), "b": rng.standard_normal(N)}


_RANK1 = np.outer(np.arange(1.0, 6.0), [1.0, -2.0])          # two dependent columns (5, 2)
_LIN_ARGS = {"X": "data", "Y": "array", "b": "array", "l": "array", "cov_ll": "cov"}
_LIN_BAD = [
    ("rank-deficient X (dependent parameters)", {"X": _RANK1}, SingularMatrixError),
    ("rank-deficient X scaled by 1e-200", {"X": 1e-200 * _RANK1}, SingularMatrixError),
    ("more parameters than constraints", {"X": np.ones((5, 6))}, InsufficientDataError),
    ("Y of rank 1 (Sigma_nn singular)", {"Y": np.outer(np.ones(7), np.arange(1.0, 6.0))},
     SingularMatrixError),
    ("X with 4 constraints, Y with 5", {"X": np.ones((4, 2))}, ShapeError),
    ("X a vector", {"X": np.ones(5)}, ShapeError),
]


def _gmm_unit_invariance(fn):
    """Observations in another unit: x (a linear function of l) scales with it."""
    kw = _gmm()
    r = fn(**kw)
    for s in SCALES:
        r1 = fn(kw["A"], s * kw["l"], s**2 * kw["cov_ll"], s * kw["b"])
        np.testing.assert_allclose(r1.x / s, r.x, rtol=1e-12, atol=1e-12 * np.abs(r.x).max())
        np.testing.assert_allclose(r1.cov_x / s**2, r.cov_x, rtol=1e-12)
        np.testing.assert_allclose(r1.sigma0_sq, r.sigma0_sq, rtol=1e-11)


# -- the nonlinear model: a circle through points --------------------------------------------

def _circle(seed=0, I=12, s=0.05):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, I)
    P = np.array([1.0, 2.0]) + 3.0 * np.column_stack([np.cos(th), np.sin(th)])
    return P + s * rng.standard_normal((I, 2)), s**2 * np.eye(2)


def _circle_call(**extra):
    L, cov = _circle()
    return {"g": circle_g, "l": L, "cov_ll": cov, "x0": np.array([0.8, 2.2, 2.8]),
            "jac_x": circle_jx, "jac_y": circle_jy, "tol": 1e-8, "maxiter": 50,
            "linearize_at": "fitted"} | extra


def _circle_invariance(fn):
    L, cov = _circle()
    x0 = np.array([0.8, 2.2, 2.8])
    for jac in ({"jac_x": circle_jx, "jac_y": circle_jy}, {}):
        r = fn(circle_g, L, cov, x0, **jac)
        sig = np.sqrt(np.diag(r.cov_x))
        for s, t in [(1.0, SHIFT)] + [(s, 0.0) for s in SCALES] + [(SCALES[1], SHIFT)]:
            shift = np.array([t, t, 0.0])
            r1 = fn(circle_g, s * L + t, s**2 * cov, s * x0 + shift, **jac)
            dx = np.abs((r1.x - shift) / s - r.x) / sig
            assert dx.max() < 1e-6, (s, t, jac != {}, dx)
            dcov = np.abs(r1.cov_x / s**2 - r.cov_x).max() / np.abs(r.cov_x).max()
            assert dcov < (1e-6 if t else 1e-9), (s, t, dcov)
            assert abs(r1.sigma0_sq / r.sigma0_sq - 1) < (1e-6 if t else 1e-9)
            dy = np.abs((r1.y - t) / s - r.y).max() / 0.05
            assert dy < 1e-6, (s, t, dy)


def _solve_invariance(fn):
    """Scale-free: N -> D N D (a change of the units of the unknowns) gives D^-1 N^-1 D^-1."""
    N = spd(4, 3)
    inv = fn(N)
    D = np.diag([1e-6, 1.0, 1e6, 1e3])
    np.testing.assert_allclose(D @ fn(D @ N @ D) @ D, inv, rtol=1e-9)


# ---------------------------------------------------------------------------------------------

CONTRACTS = {
    "gauss_markov": Contract(
        _gmm, {"A": "data", "l": "array", "cov_ll": "cov", "b": "array"},
        bad=[("rank-deficient A", {"A": np.outer(np.arange(1.0, 7.0), [1.0, 3.0])},
              SingularMatrixError),
             ("rank-deficient A scaled by 1e150", {"A": 1e150 * np.outer(np.arange(1.0, 7.0),
                                                                          [1.0, 3.0])},
              SingularMatrixError),
             ("more parameters than observations", {"A": np.ones((6, 7))},
              InsufficientDataError),
             ("A a vector", {"A": np.ones(6)}, ShapeError)],
        batch=[("A", "l"), ("l", "cov_ll")],
        invariance=_gmm_unit_invariance),
    "linear_gauss_helmert": Contract(
        _linear, _LIN_ARGS, bad=_LIN_BAD, batch=[("X", "l"), ("Y", "cov_ll"), ("b", "l")]),
    "quasi_gauss_markov": Contract(
        _linear, _LIN_ARGS, bad=_LIN_BAD, batch=[("X", "l"), ("Y", "cov_ll"), ("b", "l")]),
    "pinv_gauss_helmert": Contract(
        _linear, _LIN_ARGS, bad=_LIN_BAD, batch=[("X", "l"), ("Y", "cov_ll"), ("b", "l")]),
    "constraints_only": Contract(
        lambda: {k: v for k, v in _linear().items() if k != "X"},
        {"Y": "data", "b": "array", "l": "array", "cov_ll": "cov"},
        bad=[("Y of rank 1", {"Y": np.outer(np.ones(7), np.arange(1.0, 6.0))},
              SingularMatrixError),
             ("Y with more rows than l", {"Y": np.ones((8, 5))}, ShapeError)],
        batch=[("Y", "l"), ("b", "cov_ll")]),
    "weighted_pinv": Contract(
        lambda: {"A": np.random.default_rng(1).standard_normal((6, 3)), "W": spd(6, 1)},
        {"A": "data", "W": "cov"},
        bad=[("wide A", {"A": np.ones((3, 6)), "W": None}, ShapeError),
             ("rank-deficient A", {"A": np.outer(np.arange(1.0, 7.0), [1.0, 2.0, 3.0])},
              SingularMatrixError),
             ("rank-deficient A in mm^-6", {"A": 1e-18 * np.outer(np.arange(1.0, 7.0),
                                                                  [1.0, 2.0, 3.0])},
              SingularMatrixError)],
        batch=[("A", "W")]),
    "solve_spd": Contract(
        lambda: {"N": spd(4, 2), "rhs": np.ones(4)},
        {"N": "array", "rhs": "array"},
        bad=[("asymmetric", {"N": spd(4, 2) + np.triu(np.ones((4, 4)), 1)}, CovarianceError),
             ("negative definite", {"N": -spd(4, 2)}, SingularMatrixError),
             ("indefinite", {"N": np.diag([1.0, -1e-3, 2.0, 1.0])}, SingularMatrixError),
             ("rank 3", {"N": np.diag([1.0, 2.0, 3.0, 0.0]) + 0.0}, SingularMatrixError),
             ("rank 3 in other units", {"N": np.kron(np.diag([1e-30, 1e30]), np.ones((2, 2)))
                                        + np.diag([0.0, 0.0, 1e30, 0.0])}, SingularMatrixError),
             ("not square", {"N": np.ones((4, 3))}, ShapeError),
             ("rhs of 3 rows", {"rhs": np.ones((3, 2))}, ShapeError)],
        batch=[("N", "rhs")],
        invariance=_solve_invariance),
    "gauss_helmert": Contract(
        _circle_call,
        {"l": "array", "cov_ll": "cov", "x0": "array", "tol": "positive", "maxiter": "count",
         "linearize_at": "option"},
        bad=[("all points at one place (normal matrix of rank 1)",
              lambda kw: {**kw, "l": np.tile([[4.0, 2.0]], (12, 1))}, SingularMatrixError),
             ("all points at one place, unit 1e-3",
              lambda kw: {**kw, "l": np.tile([[4e-3, 2e-3]], (12, 1)), "cov_ll": 1e-6 * kw[
                  "cov_ll"], "x0": 1e-3 * kw["x0"]}, SingularMatrixError),
             ("a point at the approximate centre (constraint without observations)",
              lambda kw: {**kw, "l": np.vstack([kw["l"][:-1], kw["x0"][:2]]),
                          "maxiter": 1, "linearize_at": "observed"}, SingularMatrixError),
             ("two points for three parameters", lambda kw: {**kw, "l": kw["l"][:2]},
              InsufficientDataError),
             ("cov_ll 3x3 for points in the plane", {"cov_ll": np.eye(3)}, ShapeError),
             ("cov_ll of 12 groups for 11 points", lambda kw: {**kw, "l": kw["l"][:11],
                                                              "cov_ll": np.eye(24)},
              ShapeError),
             ("no points", lambda kw: {**kw, "l": kw["l"][:0]}, InsufficientDataError),
             ("g not callable", {"g": 3.0}, ArgumentTypeError),
             ("jac_x not callable", {"jac_x": np.ones(3)}, ArgumentTypeError),
             ("maxiter a string", {"maxiter": "5"}, ArgumentTypeError),
             ("negative sigma_x", {"sigma_x": -np.ones(3)}, InvalidValueError),
             ("negative definite block covariances",
              lambda kw: {**kw, "cov_ll": -np.broadcast_to(kw["cov_ll"], (12, 2, 2))},
              CovarianceError)],
        batch=[("l", "x0"), ("l", "cov_ll")],
        invariance=_circle_invariance),
}

EXEMPT = {
    "GHMResult": "a plain result dataclass returned by every estimator, not built by users",
}
