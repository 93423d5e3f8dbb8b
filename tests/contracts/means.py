"""Contracts of pcvnotes.means: bad input raises a clear pcvnotes error (non-integer or too small
counts, non-positive standard deviations, a common correlation outside ``[-1/(N-1), 1]``, an
AR(1) parameter with ``|a| >= 1``, indefinite or singular covariances, a design with dependent
columns, mismatched shapes and batch axes), and the results transform as they must under a change
of the origin (means and centroids move with it, variances do not) and of the unit (means scale
with it, variances with its square, variance ratios not at all).

The invariance checks shift by 1e7 and scale by 1e-6 and 1e6 (units of the observations).
"""

import numpy as np

from contracts import Contract, spd
from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    PcvNotesError,
    ShapeError,
    SingularMatrixError,
)

SHIFT, SCALES = 1e7, (1e-6, 1e6)


def _close(a, b, rtol, what, atol=0.0):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(np.abs(b).max(), 1e-300)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    assert np.abs(a - b).max() <= rtol * scale + atol, (what, np.abs(a - b).max() / scale)


#: absolute accuracy of a coordinate of size SHIFT in double precision (a few ulps)
_ULPS = 8 * np.finfo(float).eps * SHIFT


def _X(n=6, u=2):
    return np.column_stack([np.ones(n), np.linspace(-1.0, 2.0, n)])[:, :u]


def _dependent_X(n=6):
    x = np.linspace(-1.0, 2.0, n)
    return np.column_stack([x, 1e6 * x])  # dependent, whatever the unit of each column


def _points(k=4, d=2, seed=1):
    return np.random.default_rng(seed).standard_normal((k, d)) * 3.0 + 10.0


def _point_covs(k=4, d=2):
    return np.stack([spd(d, seed=s, scale=0.1 * (s + 1)) for s in range(k)])


# -- invariance checks -------------------------------------------------------------------------

def _sigma_scaling(name, *, argnames=("sigma",), power=2):
    """Covariances and variances scale with the unit squared, weights with its inverse square,
    coefficients not at all."""
    def check(fn):
        base = {"bias_covariance": {"n": 5, "sigma_d": 0.7, "sigma_b": 0.4},
                "bias_weight": {"n": 5, "sigma_d": 0.7, "sigma_b": 0.4},
                "bias_mean_variance": {"n": 5, "sigma_d": 0.7, "sigma_b": 0.4},
                "equicorrelation_covariance": {"n": 5, "sigma": 1.3, "rho": -0.1},
                "equicorrelation_weight": {"n": 5, "sigma": 1.3, "rho": -0.1},
                "ar1_covariance": {"n": 5, "a": 0.6, "sigma_e": 0.8},
                "ar1_weight": {"n": 5, "a": 0.6, "sigma_e": 0.8},
                "ar1_gls_variance": {"n": 5, "a": 0.6, "sigma_e": 0.8},
                "ar1_mean_variance": {"n": 5, "a": 0.6, "sigma_e": 0.8}}[name]
        ref = fn(**base)
        for s in SCALES:
            kw = {k: (s * v if k in argnames else v) for k, v in base.items()}
            _close(fn(**kw) / s**power, ref, 1e-12, name)
    return check


def _gls_mean_invariance(fn):
    rng = np.random.default_rng(0)
    S = spd(5, seed=2)
    y = rng.standard_normal((7, 5))
    mu, var = fn(y, S)
    for s in SCALES:
        mu1, var1 = fn(s * y, s**2 * S)
        _close(mu1 / s, mu, 1e-12, "gls mean")
        _close(var1 / s**2, var, 1e-12, "gls variance")
    mu1, var1 = fn(y + SHIFT, S)
    _close(mu1 - SHIFT, mu, 0.0, "gls mean shifted", atol=_ULPS)
    _close(var1, var, 1e-14, "gls variance shifted")


def _mean_weights_invariance(fn):
    S = spd(5, seed=3)
    c, var = fn(S)
    for s in SCALES:
        c1, var1 = fn(s**2 * S)
        _close(c1, c, 1e-12, "weights")
        _close(var1 / s**2, var, 1e-12, "variance")


def _parameter_cov_invariance(fn, nargs):
    """All covariances scaled by s^2: the result (a parameter covariance with X fixed) scales by
    s^2; a column of X scaled by k: the parameter's row and column scale by 1/k."""
    def check(f):
        X = _X()
        args = [spd(6, seed=4), spd(6, seed=5)] if nargs == 2 else [spd(6, seed=4),
                                                                     spd(2, seed=6, scale=0.3)]
        ref = f(X, *args)
        for s in SCALES:
            _close(f(X, *(s**2 * a for a in args)) / s**2, ref, 1e-9, f.__name__)
        k = np.array([1.0, 1e3])
        if nargs == 2:
            out = f(X * k, *args)
        else:  # the prior on the parameters is in their units too
            out = f(X * k, args[0], args[1] / np.outer(k, k))
        _close(out * np.outer(k, k), ref, 1e-9, f.__name__ + " (unit of a parameter)")
    return check


def _normal_matrix_invariance(fn):
    X, Syy, Sbb = _X(), spd(6, seed=4), spd(2, seed=6, scale=0.3)
    ref = fn(X, Syy, Sbb)
    for s in SCALES:
        _close(fn(X, s**2 * Syy, s**2 * Sbb) * s**2, ref, 1e-9, "normal matrix")


def _factor_invariance(fn):
    X, S, T = _X(), spd(6, seed=7), spd(6, seed=8)
    ref = fn(X, S, T)
    for s in SCALES:
        _close(fn(X, s**2 * S, s**2 * T), ref, 1e-9, "factor (unit)")
        _close(fn(X, s * S, T), ref, 1e-9, "factor (scale of the assumed covariance)")
    _close(fn(X @ np.array([[2.0, 1.0], [0.0, 1e3]]), S, T), ref, 1e-8, "factor (reparameterised)")


def _hat_invariance(fn):
    X = _X()
    ref = fn(X)
    for s in SCALES:
        _close(fn(s * X), ref, 1e-12, "hat (unit)")
    XA = X @ np.array([[1.0, 5.0], [0.0, 1e-3]])
    # H is formed from XA^T XA: its rounding error grows with the squared condition of XA
    _close(fn(XA), ref, 100 * np.finfo(float).eps * np.linalg.cond(XA) ** 2,
           "hat (reparameterised)")


def _equal_weight_invariance(fn):
    v = np.array([0.5, 1.0, 4.0, 2.0])
    ref = fn(v)
    for s in SCALES:
        _close(fn(s**2 * v), ref, 1e-12, "equal-weight factor")


def _inverse_gamma_invariance(fn):
    """Weights in other units (w' = s w, so beta' = s beta): the mean of 1/w scales by 1/s, its
    variance by 1/s^2; the shape alpha, which decides finiteness, is unit-free."""
    alpha = np.array([1.5, 2.5, 4.0])
    mean, var = fn(alpha, 1.3)
    for s in SCALES:
        m1, v1 = fn(alpha, 1.3 / s)
        _close(m1 * s, mean, 1e-12, "mean of 1/w")
        _close(v1[1:] * s**2, var[1:], 1e-12, "variance of 1/w")
        assert np.isinf(v1[0])


def _gamma_parameters_invariance(fn):
    """Weights in other units (w' = s w): the shape stays, the rate scales by 1/s."""
    alpha, beta = fn(2.0, 0.5)
    for s in SCALES:
        a1, b1 = fn(s * 2.0, s * 0.5)
        _close(a1, alpha, 1e-12, "shape")
        _close(b1 * s, beta, 1e-12, "rate")


def _centroid_invariance(fn):
    x, C = _points(), _point_covs()
    ref, Cref = fn(x, C)
    for s in SCALES:
        c1, C1 = fn(s * x, s**2 * C)
        _close(c1 / s, ref, 1e-12, "centroid")
        _close(C1 / s**2, Cref, 1e-12, "centroid covariance")
    c1, C1 = fn(x + SHIFT, C)
    _close(c1 - SHIFT, ref, 0.0, "shifted centroid", atol=_ULPS)
    _close(C1, Cref, 1e-14, "shifted centroid covariance")


# -- contracts -----------------------------------------------------------------------------------

_BIAS = {"n": "count", "sigma_d": "positive", "sigma_b": "nonneg"}
_RHO_BAD = [("rho above one", {"rho": 1.5}, CovarianceError),
            ("rho below -1/(N-1)", {"rho": -0.3}, CovarianceError),
            ("rho NaN", {"rho": np.nan}, NonFiniteError),
            ("rho a string", {"rho": "0.1"}, ArgumentTypeError),
            ("rho complex", {"rho": 0.1 + 0.1j}, ArgumentTypeError)]
_A_BAD = [("a = 1 (random walk)", {"a": 1.0}, CovarianceError),
          ("a = -1", {"a": -1.0}, CovarianceError),
          ("|a| > 1 (explosive)", {"a": 1.5}, CovarianceError),
          ("a NaN", {"a": np.nan}, NonFiniteError),
          ("a a string", {"a": "0.5"}, ArgumentTypeError)]


def _bias_kw():
    return {"n": 5, "sigma_d": 0.7, "sigma_b": 0.4}


def _eq_kw():
    return {"n": 5, "sigma": 1.3, "rho": -0.1}


def _ar_kw():
    return {"n": 5, "a": 0.6, "sigma_e": 0.8}


def _design_bad(extra=()):
    return [("dependent columns of X", {"X": _dependent_X()}, SingularMatrixError),
            ("a zero column of X", {"X": np.column_stack([np.ones(6), np.zeros(6)])},
             SingularMatrixError),
            ("more columns than rows", {"X": np.ones((6, 7))}, PcvNotesError),
            ("X without columns", {"X": np.ones((6, 0))}, PcvNotesError),
            *extra]


CONTRACTS = {
    "bias_covariance": Contract(_bias_kw, _BIAS,
                                invariance=_sigma_scaling("bias_covariance",
                                                          argnames=("sigma_d", "sigma_b"))),
    "bias_weight": Contract(_bias_kw, _BIAS,
                            invariance=_sigma_scaling("bias_weight",
                                                      argnames=("sigma_d", "sigma_b"), power=-2)),
    "bias_mean_variance": Contract(_bias_kw, _BIAS,
                                   invariance=_sigma_scaling("bias_mean_variance",
                                                             argnames=("sigma_d", "sigma_b"))),
    "equicorrelation_bound": Contract(lambda: {"n": 4}, {"n": "count"}),
    "equicorrelation_covariance": Contract(
        _eq_kw, {"n": "count", "sigma": "positive"}, bad=_RHO_BAD,
        invariance=_sigma_scaling("equicorrelation_covariance")),
    "equicorrelation_weight": Contract(
        _eq_kw, {"n": "count", "sigma": "positive"},
        bad=_RHO_BAD + [("rho on the bound -1/(N-1) (singular)", {"rho": -0.25},
                         SingularMatrixError),
                        ("rho = 1 (singular)", {"rho": 1.0}, SingularMatrixError)],
        invariance=_sigma_scaling("equicorrelation_weight", power=-2)),
    "ar1_covariance": Contract(_ar_kw, {"n": "count", "sigma_e": "positive"}, bad=_A_BAD,
                               invariance=_sigma_scaling("ar1_covariance",
                                                         argnames=("sigma_e",))),
    "ar1_weight": Contract(_ar_kw, {"n": "count", "sigma_e": "positive"}, bad=_A_BAD,
                           invariance=_sigma_scaling("ar1_weight", argnames=("sigma_e",),
                                                     power=-2)),
    "ar1_gls_coefficients": Contract(lambda: {"n": 5, "a": 0.6}, {"n": "count"}, bad=_A_BAD),
    "ar1_gls_variance": Contract(_ar_kw, {"n": "count", "sigma_e": "positive"}, bad=_A_BAD,
                                 invariance=_sigma_scaling("ar1_gls_variance",
                                                           argnames=("sigma_e",))),
    "ar1_mean_variance": Contract(_ar_kw, {"n": "count", "sigma_e": "positive"}, bad=_A_BAD,
                                  invariance=_sigma_scaling("ar1_mean_variance",
                                                            argnames=("sigma_e",))),
    "ar1_simulate": Contract(
        lambda: {"rng": np.random.default_rng(0), "size": 10, "n": 4, "a": 0.5,
                 "sigma_e": 1.0},
        {"rng": "rng", "size": "count", "n": "count", "sigma_e": "positive"},
        bad=_A_BAD + [("a per sample of the wrong length", {"a": np.full(3, 0.5)}, ShapeError),
                      ("sigma_e per sample of the wrong length", {"sigma_e": np.ones(4)},
                       ShapeError)]),
    "mean_weights": Contract(lambda: {"cov": spd(5, seed=1)}, {"cov": "cov"},
                             bad=[("not square", {"cov": np.ones((3, 4))}, ShapeError)],
                             invariance=_mean_weights_invariance),
    "gls_mean": Contract(
        lambda: {"y": np.arange(10.0).reshape(2, 5), "cov": spd(5, seed=1)},
        {"y": "array", "cov": "cov"}, batch=[("y", "cov")],
        invariance=_gls_mean_invariance),
    "bias_normal_matrix": Contract(
        lambda: {"X": _X(), "cov_yy": spd(6, seed=4), "cov_bb": spd(2, seed=6, scale=0.3)},
        {"X": "array", "cov_yy": "cov", "cov_bb": "cov"},
        bad=_design_bad([("X rows do not match cov_yy", {"X": _X(5)}, ShapeError)]),
        batch=[("X", "cov_yy"), ("cov_yy", "cov_bb")],
        invariance=_normal_matrix_invariance),
    "bias_parameter_covariance": Contract(
        lambda: {"X": _X(), "cov_yy": spd(6, seed=4), "cov_bb": spd(2, seed=6, scale=0.3)},
        {"X": "array", "cov_yy": "cov", "cov_bb": "array"},
        bad=_design_bad([
            ("asymmetric cov_bb", {"cov_bb": np.array([[0.1, 0.05], [0.0, 0.1]])},
             CovarianceError),
            ("negative prior too large (3.60)", {"cov_bb": -10.0 * np.eye(2)},
             CovarianceError)]),
        batch=[("X", "cov_yy"), ("cov_yy", "cov_bb")],
        invariance=_parameter_cov_invariance("bias_parameter_covariance", 1)),
    "sandwich_covariance": Contract(
        lambda: {"X": _X(), "cov_assumed": spd(6, seed=7), "cov_true": spd(6, seed=8)},
        {"X": "data", "cov_assumed": "cov", "cov_true": "cov"},
        bad=_design_bad([("X rows do not match", {"X": _X(5)}, ShapeError),
                         ("cov sizes differ", {"cov_true": spd(5, seed=8)}, ShapeError)]),
        batch=[("X", "cov_assumed"), ("cov_assumed", "cov_true")],
        invariance=_parameter_cov_invariance("sandwich_covariance", 2)),
    "optimal_covariance": Contract(
        lambda: {"X": _X(), "cov_true": spd(6, seed=8)},
        {"X": "data", "cov_true": "cov"},
        bad=_design_bad([("X rows do not match", {"X": _X(5)}, ShapeError)]),
        batch=[("X", "cov_true")],
        invariance=lambda f: _parameter_cov_invariance("optimal", 2)(
            lambda X, S, T: f(X, S))),
    "wrong_covariance_factor": Contract(
        lambda: {"X": _X(), "cov_assumed": spd(6, seed=7), "cov_true": spd(6, seed=8)},
        {"X": "data", "cov_assumed": "cov", "cov_true": "cov"},
        bad=_design_bad([("X rows do not match", {"X": _X(5)}, ShapeError)]),
        batch=[("X", "cov_assumed"), ("cov_assumed", "cov_true")],
        invariance=_factor_invariance),
    "hat_matrix": Contract(lambda: {"X": _X()}, {"X": "data"}, bad=_design_bad(),
                           invariance=_hat_invariance),
    "equal_weight_factor": Contract(
        lambda: {"variances": np.array([0.5, 1.0, 4.0]), "axis": -1},
        {"variances": "data"},
        bad=[("a zero variance", {"variances": np.array([1.0, 0.0])}, InvalidValueError),
             ("a negative variance", {"variances": np.array([1.0, -2.0])}, InvalidValueError),
             ("no observations", {"variances": np.ones(0)}, InsufficientDataError),
             ("axis out of range", {"axis": 1}, ShapeError),
             ("axis not an integer", {"axis": 0.5}, ArgumentTypeError)],
        invariance=_equal_weight_invariance),
    "gamma_weight_parameters": Contract(lambda: {"mu_w": 2.0, "sigma_w": 0.5},
                                        {"mu_w": "positive", "sigma_w": "positive"},
                                        invariance=_gamma_parameters_invariance),
    "inverse_gamma_moments": Contract(
        lambda: {"alpha": np.array([2.5, 4.0]), "beta": 1.3},       # finite moments
        {"alpha": "positive", "beta": "positive"},
        bad=[("alpha and beta do not broadcast",
              {"beta": np.array([1.0, 2.0, 3.0])}, ShapeError)],
        invariance=_inverse_gamma_invariance),
    "gamma_weight_factor": Contract(lambda: {"c": np.array([0.0, 0.5])}, {"c": "nonneg"}),
    "gamma_weight_factor_expected": Contract(lambda: {"c": 0.5, "n": 4},
                                             {"c": "nonneg", "n": "count"}),
    "arithmetic_centroid": Contract(
        lambda: {"x": _points(), "cov": _point_covs()}, {"x": "points", "cov": "covsemi"},
        bad=[("one covariance too few", lambda kw: {**kw, "cov": kw["cov"][:-1]}, ShapeError),
             ("a single point without the point axis", {"x": np.ones(2)}, ShapeError)],
        batch=[("x", "cov")], invariance=_centroid_invariance),
    "weighted_centroid": Contract(
        lambda: {"x": _points(), "cov": _point_covs()}, {"x": "points", "cov": "cov"},
        bad=[("one covariance too few", lambda kw: {**kw, "cov": kw["cov"][:-1]}, ShapeError),
             ("a single point without the point axis", {"x": np.ones(2)}, ShapeError)],
        batch=[("x", "cov")], invariance=_centroid_invariance),
}
