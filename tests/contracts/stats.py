"""Contracts of pcvnotes.stats."""

import numpy as np
from scipy import stats as st

from contracts import Contract, spd
from pcvnotes import (
    ArgumentTypeError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    ShapeError,
)
from pcvnotes import stats as S

COV = spd(3, seed=1)


def _x(n=400, seed=0):
    return np.random.default_rng(seed).standard_normal((n, 3)) @ np.linalg.cholesky(COV).T


def _unit_invariance(test):
    """A test's p-value does not depend on the origin or the unit: shift and scale samples,
    mean and covariance alike."""
    def check(fn):
        x = _x()
        a = test(fn, x, np.zeros(3), COV)
        b = test(fn, 1e6 * x + 1e7, np.full(3, 1e7), 1e12 * COV)
        c = test(fn, 1e-6 * x - 3.0, np.full(3, -3.0), 1e-12 * COV)
        for other in (b, c):
            assert np.isclose(a.p_value, other.p_value, rtol=1e-6, atol=1e-12), (a, other)
    return check


CONTRACTS = {
    "empirical_covariance": Contract(
        lambda: {"samples": _x()}, {"samples": "data"},
        bad=[("one sample", {"samples": _x(1)}, InsufficientDataError),
             ("no samples", {"samples": np.zeros((0, 3))}, InsufficientDataError)]),
    "test_mean": Contract(
        lambda: {"samples": _x(), "mean": np.zeros(3), "cov": COV, "alpha": 0.001},
        {"samples": "data", "mean": "array", "cov": "cov", "alpha": "prob"},
        bad=[("no samples", {"samples": np.zeros((0, 3))}, InsufficientDataError),
             ("3-D samples", {"samples": np.zeros((2, 2, 3))}, ShapeError)],
        invariance=_unit_invariance(lambda f, x, m, c: f(x, m, c))),
    "test_covariance": Contract(
        lambda: {"samples": _x(), "cov": COV, "alpha": 0.001},
        {"samples": "data", "cov": "cov", "alpha": "prob"},
        bad=[("N <= U", {"samples": _x(3)}, InsufficientDataError),
             ("coincident samples", {"samples": np.ones((50, 3))}, InsufficientDataError)],
        invariance=_unit_invariance(lambda f, x, m, c: f(x, c, mean=m))),
    "test_covariance_entries": Contract(
        lambda: {"samples": _x(), "cov": COV, "alpha": 0.001},
        {"samples": "data", "cov": "cov", "alpha": "prob"},
        bad=[("N < 11", {"samples": _x(8)}, InsufficientDataError)],
        invariance=_unit_invariance(lambda f, x, m, c: f(x, c, mean=m))),
    "test_variance_factor": Contract(
        lambda: {"sigma0_sq": np.full(5, 1.0), "redundancy": 7, "alpha": 0.001},
        {"sigma0_sq": "data", "alpha": "prob"},
        bad=[("negative factor", {"sigma0_sq": [-1.0]}, InvalidValueError),
             ("redundancy 0", {"redundancy": 0}, InsufficientDataError),
             ("redundancy negative", {"redundancy": -2}, InvalidValueError),
             ("redundancy inf", {"redundancy": np.inf}, NonFiniteError),
             ("redundancy a string", {"redundancy": "7"}, ArgumentTypeError),
             ("reference variance 0", {"sigma0_sq_ref": 0.0}, InvalidValueError),
             ("empty", {"sigma0_sq": []}, InsufficientDataError),
             ("ref_dof 0", {"ref_dof": 0}, InsufficientDataError)]),
    "test_distribution": Contract(
        lambda: {"samples": np.linspace(0.1, 5, 50), "cdf": st.chi2(3).cdf, "alpha": 0.001},
        {"samples": "data", "alpha": "prob"},
        bad=[("4 samples", {"samples": [1.0, 2.0, 3.0, 4.0]}, InsufficientDataError),
             ("cdf not callable", {"cdf": 3.0}, InvalidValueError)]),
    "check_sample": Contract(
        lambda: {"samples": _x(), "mean": np.zeros(3), "cov": COV},
        {"samples": "data", "mean": "array", "cov": "cov"}),
    "sample_gaussian": Contract(
        lambda: {"cov": COV, "n": 10, "rng": np.random.default_rng(0)},
        {"cov": "covsemi", "rng": "rng"},
        bad=[("n negative", {"n": -1}, InvalidValueError),
             ("n 2.5", {"n": 2.5}, ArgumentTypeError)]),
    "ellipse_points": Contract(
        lambda: {"mean": np.zeros(2), "cov": COV[:2, :2]}, {"mean": "array", "cov": "cov"}),
    "inside_ellipse": Contract(
        lambda: {"x": np.ones((4, 2)), "mean": np.zeros(2), "cov": COV[:2, :2]},
        {"x": "array", "mean": "array", "cov": "cov"}),
    "power": Contract(
        lambda: {"result": S.test_covariance(_x(), COV)}, {},
        bad=[("not a TestResult", {"result": 3.0}, InvalidValueError)]),
    "power_mean": Contract(
        lambda: {"cov": COV, "n": 100, "alpha": 0.001},
        {"cov": "cov", "n": "count", "alpha": "prob"},
        bad=[("bias 0", {"bias": 0.0}, InvalidValueError)]),
    "power_covariance": Contract(
        lambda: {"cov": COV, "n": 100, "reps": 200, "alpha": 0.001},
        {"cov": "cov", "n": "count", "alpha": "prob"},
        bad=[("n <= U", {"n": 3}, InsufficientDataError),
             ("no family", {"variance_error": None, "correlation_error": None},
              InvalidValueError)]),
    "power_covariance_entries": Contract(
        lambda: {"cov": COV, "n": 100, "reps": 200, "alpha": 0.001},
        {"cov": "cov", "n": "count", "alpha": "prob"}),
    "power_variance_factor": Contract(
        lambda: {"redundancy": 5, "k": 10, "alpha": 0.001, "factor": 0.1},
        {"redundancy": "positive", "k": "count", "alpha": "prob", "factor": "positive"}),
    "power_distribution": Contract(
        lambda: {"cdf": st.chi2(3).cdf, "n": 50,
                 "sampler": lambda rng, size: rng.chisquare(3, size), "alpha": 0.001},
        {"n": "count", "alpha": "prob"},
        bad=[("sampler not callable", {"sampler": 1.0}, InvalidValueError)]),
    "detectable_error": Contract(
        lambda: {"result": S.test_mean(_x(), np.zeros(3), COV)}, {},
        bad=[("not a TestResult", {"result": None}, InvalidValueError)]),
}

EXEMPT = {
    "TestResult": "a frozen record returned by the tests, not built by users",
    "PowerResult": "a frozen record returned by the power functions",
    "PowerReport": "a frozen record returned by the power functions",
    "DEFAULT_POWER": "a constant (the book's required power, 0.9)",
}
