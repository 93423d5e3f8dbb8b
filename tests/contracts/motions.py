"""Contracts of pcvnotes.motions: bad input raises a clear pcvnotes error (non-rotations,
motions whose last row is not (0, 0, 0, 1), NaN or indefinite covariances, impossible cross
covariances, degenerate point sets, gimbal lock, a missing GTSAM), and the estimates do not
depend on the origin or the unit of length."""

import sys

import numpy as np

from contracts import Contract, rotation, spd
from pcvnotes import (
    ArgumentTypeError,
    ConvergenceError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    MissingDependencyError,
    NotARotationError,
    ShapeError,
    lie,
)
from pcvnotes import motions as mo


def _motion(seed=3, t=(1.0, -2.0, 0.5)):
    return lie.motion_matrix(rotation(seed), np.asarray(t, dtype=float))


def _cov6(seed=0, scale=1e-4):
    return spd(6, seed=seed, scale=scale)


def _joint(seed=0, scale=1e-4):
    return spd(12, seed=seed, scale=scale)


def _points(n=8, seed=1):
    return np.random.default_rng(seed).standard_normal((n, 3))


def _moved(X, M, sigma=0.0, seed=2):
    Y = X @ M[:3, :3].T + M[:3, 3]
    return Y + sigma * np.random.default_rng(seed).standard_normal(Y.shape)


def _collinear(n=6):
    return np.outer(np.arange(n, dtype=float), [1.0, 2.0, -1.0]) + [3.0, 0.0, 1.0]


def _scale_blocks(lam):
    return np.concatenate([np.ones(3), np.full(3, lam)])


# -- calls of methods and of functions that take UncertainMotion objects ---------------------


def _hide_gtsam(fn, kwargs):
    """Call with ``import gtsam`` failing, as on a machine without GTSAM."""
    saved = sys.modules.get("gtsam")
    sys.modules["gtsam"] = None
    try:
        return fn(**kwargs)
    finally:
        if saved is None:
            sys.modules.pop("gtsam", None)
        else:
            sys.modules["gtsam"] = saved


def _motion_method(method):
    def call(fn, kw):
        kw = dict(kw)
        hide = kw.pop("hide_gtsam", False)
        m = mo.UncertainMotion(kw.pop("M"), kw.pop("cov"), kw.pop("representation", "s"))
        f = getattr(m, method)
        return _hide_gtsam(f, kw) if hide else f(**kw)
    return call


def _rotation_method(method):
    def call(fn, kw):
        kw = dict(kw)
        hide = kw.pop("hide_gtsam", False)
        q = mo.UncertainRotation(kw.pop("R"), kw.pop("cov"))
        f = getattr(q, method)
        return _hide_gtsam(f, kw) if hide else f(**kw)
    return call


def _pair_call(fn, kw):
    kw = dict(kw)
    rep = kw.pop("representation", "s")
    m1 = mo.UncertainMotion(kw.pop("M1"), kw.pop("cov1"), rep)
    m2 = mo.UncertainMotion(kw.pop("M2"), kw.pop("cov2"), rep)
    if fn is mo.concatenate:
        return fn(m2, m1, **kw)
    return fn(m1, m2, **kw)


def _rotation_pair_call(fn, kw):
    kw = dict(kw)
    if kw.pop("raw", False):  # arrays instead of UncertainRotation objects
        return fn(kw["R1"], kw["R2"])
    q1 = mo.UncertainRotation(kw.pop("R1"), kw.pop("cov1"))
    q2 = mo.UncertainRotation(kw.pop("R2"), kw.pop("cov2"))
    if fn is mo.concatenate_rotations:
        return fn(q2, q1, **kw)
    return fn(q1, q2, **kw)


def _with(kw, **changes):
    return {**kw, **changes}


def _pair_kwargs(rep="s"):
    J = _joint()
    return {"M1": _motion(3), "cov1": J[:6, :6], "M2": _motion(4, (0.5, 1.0, 2.0)),
            "cov2": J[6:, 6:], "cross_cov": J[:6, 6:], "representation": rep}


# -- invariance checks -------------------------------------------------------------------------


def _close_cov(A, B, rtol):
    """Covariances agree entry by entry relative to ``sqrt(B_ii B_jj)`` (correlation scale):
    the only accuracy an s covariance far from the origin has, whose lever-arm terms dwarf the
    rest."""
    d = np.sqrt(np.diagonal(B, axis1=-2, axis2=-1))
    return bool(np.all(np.abs(A - B) <= rtol * d[..., :, None] * d[..., None, :]))


def _estimate_invariance(fn):
    """X' = lambda X + a, Y' = lambda Y + b: R' = R, Z' = lambda Z + b - R a, and the covariance
    transforms as the twists do (zeta: tau' = lambda tau + S(R a) rho; s: s' = Ad(T(b)) D s)."""
    M = _motion(5, (2.0, -1.0, 0.5))
    X = _points(8)
    Y = _moved(X, M, 1e-3)
    cov_Y = np.diag([1.0, 2.0, 1.5]) * 1e-6
    for rep in mo.REPRESENTATIONS:
        ref = fn(X, Y, cov_Y, rep)
        R, Z, C = ref.motion.R, ref.motion.Z, ref.motion.cov
        for lam, a, b in ((1.0, np.full(3, 1e7), np.full(3, -3e7)), (1e-6, np.zeros(3),
                                                                      np.zeros(3)),
                          (1e6, np.array([1e7, 0, 0]), np.array([0, 1e7, 5e6]))):
            est = fn(lam * X + a, lam * Y + b, lam**2 * cov_Y, rep)
            assert np.allclose(est.motion.R, R, atol=1e-8), (rep, lam)
            Zt = lam * Z + b - R @ a
            assert np.allclose(est.motion.Z, Zt, atol=1e-8 * max(lam, np.abs(Zt).max())), \
                (rep, lam)
            D = _scale_blocks(lam)
            lever = R @ a if rep == "zeta" else b
            J = mo.J_s_zeta(lever) * D
            assert _close_cov(est.motion.cov, J @ C @ J.T, 1e-6), (rep, lam)
            assert np.isclose(est.sigma0_sq, ref.sigma0_sq, rtol=1e-6)


def _closed_form_invariance(fn):
    M = _motion(6, (0.3, 0.2, -4.0))
    X = _points(7)
    Y = _moved(X, M, 1e-2)
    ref = fn(X, Y)
    for lam, a, b in ((1.0, np.full(3, 1e7), np.full(3, 2e7)), (1e-6, np.zeros(3), np.zeros(3)),
                      (1e6, np.full(3, -1e7), np.zeros(3))):
        out = fn(lam * X + a, lam * Y + b)
        assert np.allclose(out[:3, :3], ref[:3, :3], atol=1e-8)
        Zt = lam * ref[:3, 3] + b - ref[:3, :3] @ a
        assert np.allclose(out[:3, 3], Zt, atol=1e-8 * max(lam, np.abs(Zt).max()))


def _ray_invariance(fn):
    """Shifting and scaling the whole scene: the zeta covariance scales by D only; the s
    covariance is the zeta one switched at the shifted projection centres."""
    R = np.stack([np.eye(3), np.eye(3)])
    Z = np.array([[0, 0, 3.0], [0.2, 0, 2.0]])
    ang = np.arange(6) * np.pi / 3
    P = np.stack([0.3 * np.cos(ang), 0.3 * np.sin(ang), 0.15 * (-1.0) ** np.arange(6)], -1)
    ref, _ = fn(R, Z, P, 1e-4, "zeta")
    for lam, a in ((1.0, np.full(3, 1e7)), (1e-6, np.zeros(3)), (1e6, np.full(3, -1e7))):
        cz, _ = fn(R, lam * Z + a, lam * P + a, 1e-4, "zeta")
        D = np.tile(_scale_blocks(lam), 2)
        assert np.allclose(cz / D[:, None] / D[None, :], ref, rtol=1e-6,
                           atol=1e-9 * np.abs(ref).max())
        cs, _ = fn(R, lam * Z + a, lam * P + a, 1e-4, "s")
        J = np.zeros((12, 12))
        for c in range(2):
            J[6 * c:6 * c + 6, 6 * c:6 * c + 6] = mo.J_s_zeta(lam * Z[c] + a)
        assert np.allclose(cs, J @ cz @ J.T, rtol=1e-6, atol=1e-9 * np.abs(cs).max())


def _relative_invariance(fn):
    """The relative motion of two world poses does not depend on the world origin, and its
    covariance scales with the unit; in s the poses' covariances move with the origin (adjoint),
    the relative one does not."""
    kw = _pair_kwargs("zeta")
    ref = _pair_call(fn, kw)
    for rep in mo.REPRESENTATIONS:
        base = _pair_call(fn, _pair_kwargs(rep))
        # A shift of the origin by 1e7 moves s covariances by lever arms 1e7 times their
        # rotation parts: the relative s covariance then comes out of a cancellation that leaves
        # about 1e-16 * 1e14 relative accuracy, a property of the representation, not of the
        # code. So s is checked against the unit, zeta against the unit and the origin.
        shift = 1e7 if rep == "zeta" else 0.0
        for lam, a in ((1.0, np.full(3, shift)), (1e-6, np.zeros(3)),
                       (1e6, np.full(3, shift))):
            D = _scale_blocks(lam)
            k = _pair_kwargs(rep)
            A = mo.J_s_zeta(a) if rep == "s" else np.eye(6)  # Ad(T(a)) acts on s only
            for i in (1, 2):
                k[f"M{i}"] = k[f"M{i}"].copy()
                k[f"M{i}"][:3, 3] = lam * k[f"M{i}"][:3, 3] + a
            if rep == "s":  # s covariances refer to the origin: scale first, then shift
                k["cov1"] = A @ (D[:, None] * k["cov1"] * D) @ A.T
                k["cov2"] = A @ (D[:, None] * k["cov2"] * D) @ A.T
                k["cross_cov"] = A @ (D[:, None] * k["cross_cov"] * D) @ A.T
            else:
                for key in ("cov1", "cov2", "cross_cov"):
                    k[key] = D[:, None] * k[key] * D
            out = _pair_call(fn, k)
            assert np.allclose(out.R, base.R, atol=1e-12)
            assert np.allclose(out.Z / lam, base.Z, rtol=1e-8, atol=1e-8 * np.abs(base.Z).max())
            assert _close_cov(out.cov, D[:, None] * base.cov * D, 1e-6), (rep, lam)
    assert ref.representation == "zeta"


def _convert_invariance(fn):
    """Switching at a scaled translation with the covariance in the scaled unit."""
    C = _cov6()
    Z = np.array([1.0, -2.0, 3.0])
    ref = fn(C, Z, "zeta", "s")
    for lam in (1e-6, 1e6):
        D = _scale_blocks(lam)
        out = fn(D[:, None] * C * D, lam * Z, "zeta", "s")
        assert np.allclose(out / D[:, None] / D[None, :], ref, rtol=1e-10, atol=0)


# -- the contracts -----------------------------------------------------------------------------

_REP_BAD = [("representation 't'", {"representation": "t"}, InvalidValueError)]

CONTRACTS = {
    "J_s_zeta": Contract(lambda: {"Z": np.array([1.0, 2.0, 3.0])}, {"Z": "array"}),
    "J_zeta_s": Contract(lambda: {"Z": np.array([1.0, 2.0, 3.0])}, {"Z": "array"}),
    "convert_covariance": Contract(
        lambda: {"cov": _cov6(), "Z": np.array([1.0, 2.0, 3.0]), "source": "zeta",
                 "target": "s"},
        {"cov": "covsemi", "Z": "array", "source": "option", "target": "option"},
        batch=[("cov", "Z")], invariance=_convert_invariance),
    "perturb_rotation": Contract(lambda: {"R": rotation(1), "r": np.array([0.01, 0.02, -0.01])},
                                 {"R": "rotation", "r": "array"}, batch=[("R", "r")]),
    "perturb_motion": Contract(
        lambda: {"M": _motion(), "x": 1e-2 * np.arange(1.0, 7.0), "representation": "zeta"},
        {"M": "motion", "x": "array", "representation": "option"}, batch=[("M", "x")]),
    "small_motion_zeta": Contract(
        lambda: {"zeta": 1e-2 * np.arange(1.0, 7.0), "Z": np.array([1.0, 2.0, 3.0])},
        {"zeta": "array", "Z": "array"}, batch=[("zeta", "Z")]),
    "rotation_deviation": Contract(lambda: {"R_hat": rotation(1), "R": rotation(2)},
                                   {"R_hat": "rotation", "R": "rotation"},
                                   batch=[("R_hat", "R")]),
    "motion_deviation": Contract(
        lambda: {"M_hat": _motion(1), "M": _motion(2), "representation": "s"},
        {"M_hat": "motion", "M": "motion", "representation": "option"},
        batch=[("M_hat", "M")]),
    "empirical_twist_covariance": Contract(
        lambda: {"M_samples": np.stack([_motion(i) for i in range(5)]), "M_true": _motion(9),
                 "representation": "zeta"},
        {"M_samples": "motion", "M_true": "motion", "representation": "option"},
        bad=[("one motion, not a stack", {"M_samples": _motion(1)}, ShapeError),
             ("no samples", {"M_samples": np.zeros((0, 4, 4))}, ShapeError),
             ("a batch of true motions", {"M_true": np.stack([_motion(1)] * 5)}, ShapeError)]),
    "adjoint": Contract(lambda: {"M": _motion(), "representation": "zeta"},
                        {"M": "motion", "representation": "option"}),
    "inverse_jacobian": Contract(lambda: {"M": _motion(), "representation": "zeta"},
                                 {"M": "motion", "representation": "option"}),
    "concatenation_jacobians": Contract(
        lambda: {"M2": _motion(1), "M1": _motion(2), "representation": "zeta"},
        {"M2": "motion", "M1": "motion", "representation": "option"}, batch=[("M2", "M1")]),
    "relative_jacobians": Contract(
        lambda: {"M1": _motion(1), "M2": _motion(2), "representation": "zeta"},
        {"M1": "motion", "M2": "motion", "representation": "option"}, batch=[("M1", "M2")]),
    "rotation_inverse_jacobian": Contract(lambda: {"R": rotation(1)}, {"R": "rotation"}),
    "rotation_concatenation_jacobians": Contract(
        lambda: {"R2": rotation(1), "R1": rotation(2)}, {"R2": "rotation", "R1": "rotation"},
        batch=[("R2", "R1")]),
    "rotation_relative_jacobians": Contract(
        lambda: {"R1": rotation(1), "R2": rotation(2)}, {"R1": "rotation", "R2": "rotation"},
        batch=[("R1", "R2")]),
    "propagate_pair": Contract(
        lambda: {"J1": mo.adjoint(_motion(1)), "J2": np.eye(6), "cov1": _joint()[:6, :6],
                 "cov2": _joint()[6:, 6:], "cross_cov": _joint()[:6, 6:]},
        {"J1": "array", "J2": "array", "cov1": "covsemi", "cov2": "covsemi",
         "cross_cov": "array"},
        bad=[("impossible cross covariance", {"cross_cov": 10 * np.eye(6) * 1e-4},
              CovarianceError),
             ("J2 with another number of rows", {"J2": np.eye(6)[:5]}, ShapeError)],
        batch=[("J1", "cov1"), ("cov1", "cross_cov")]),
    "UncertainRotation": Contract(lambda: {"R": rotation(1), "cov": spd(3, scale=1e-4)},
                                  {"R": "rotation", "cov": "covsemi"}, batch=[("R", "cov")]),
    "UncertainRotation.from_euler": Contract(
        lambda: {"alpha": np.array([0.2, -0.4, 1.0]), "cov_alpha": spd(3, scale=1e-4),
                 "axes": "xyz"},
        {"alpha": "array", "cov_alpha": "covsemi", "axes": "option"}),
    "UncertainRotation.euler_covariance": Contract(
        lambda: {"R": mo.euler_matrix([0.2, -0.4, 1.0]), "cov": spd(3, scale=1e-4),
                 "alpha": np.array([0.2, -0.4, 1.0])},
        {"alpha": "array"}, call=_rotation_method("euler_covariance"),
        bad=[("angles of another rotation", {"alpha": np.array([0.3, -0.4, 1.0])},
              InvalidValueError),
             ("gimbal lock", {"R": mo.euler_matrix([0.2, np.pi / 2, 1.0]),
                              "alpha": np.array([0.2, np.pi / 2, 1.0])},
              DegenerateGeometryError)]),
    "UncertainRotation.inverse": Contract(lambda: {"R": rotation(1), "cov": spd(3, scale=1e-4)},
                                          {"R": "rotation", "cov": "covsemi"},
                                          call=_rotation_method("inverse")),
    "UncertainRotation.sample": Contract(
        lambda: {"R": rotation(1), "cov": spd(3, scale=1e-4), "n": 5,
                 "rng": np.random.default_rng(0)},
        {"n": "count", "rng": "rng"}, call=_rotation_method("sample")),
    "UncertainRotation.from_gtsam": Contract(
        lambda: {"rot": rotation(1), "cov": spd(3, scale=1e-4)},
        {"rot": "rotation", "cov": "covsemi"}, batch=[("rot", "cov")]),
    "UncertainRotation.to_gtsam": Contract(
        lambda: {"R": rotation(1), "cov": spd(3, scale=1e-4)},
        {"R": "rotation", "cov": "covsemi"}, call=_rotation_method("to_gtsam"),
        bad=[("gtsam not installed", {"hide_gtsam": True}, MissingDependencyError),
             ("a batch", {"R": np.stack([rotation(1)] * 2)}, ShapeError)]),
    "UncertainMotion": Contract(
        lambda: {"M": _motion(), "cov": _cov6(), "representation": "s"},
        {"M": "motion", "cov": "covsemi", "representation": "option"}, batch=[("M", "cov")]),
    "UncertainMotion.from_rt": Contract(
        lambda: {"R": rotation(1), "Z": np.array([1.0, 2.0, 3.0]), "cov": _cov6(),
                 "representation": "zeta"},
        {"R": "rotation", "Z": "array", "cov": "covsemi", "representation": "option"},
        batch=[("R", "Z")]),
    "UncertainMotion.to": Contract(
        lambda: {"M": _motion(), "cov": _cov6(), "representation": "s"},
        {"representation": "option"},
        call=lambda fn, kw: mo.UncertainMotion(kw["M"], kw["cov"]).to(kw["representation"])),
    "UncertainMotion.inverse": Contract(
        lambda: {"M": _motion(), "cov": _cov6(), "representation": "zeta"},
        {"M": "motion", "cov": "covsemi"}, call=_motion_method("inverse")),
    "UncertainMotion.sample": Contract(
        lambda: {"M": _motion(), "cov": _cov6(), "n": 4, "rng": np.random.default_rng(0)},
        {"n": "count", "rng": "rng"}, call=_motion_method("sample")),
    "UncertainMotion.sample_twists": Contract(
        lambda: {"M": _motion(), "cov": _cov6(), "n": 4, "rng": np.random.default_rng(0)},
        {"n": "count", "rng": "rng"}, call=_motion_method("sample_twists")),
    "UncertainMotion.from_gtsam": Contract(
        lambda: {"pose": _motion(), "cov": _cov6(), "representation": "zeta"},
        {"pose": "motion", "cov": "covsemi", "representation": "option"},
        bad=[("a 5x5 covariance", {"cov": np.eye(5)}, ShapeError),
             ("a rotation, not a pose", {"pose": rotation(1)}, ShapeError)],
        batch=[("pose", "cov")]),
    "UncertainMotion.to_gtsam": Contract(
        lambda: {"M": _motion(), "cov": _cov6(), "representation": "zeta"},
        {"M": "motion", "cov": "covsemi"}, call=_motion_method("to_gtsam"),
        bad=[("gtsam not installed", {"hide_gtsam": True}, MissingDependencyError),
             ("a batch", {"M": np.stack([_motion()] * 2)}, ShapeError)]),
    "concatenate": Contract(
        _pair_kwargs, {"M1": "motion", "M2": "motion", "cov1": "covsemi", "cov2": "covsemi",
                       "cross_cov": "array", "representation": "option"},
        call=_pair_call, batch=[("M1", "M2")],
        bad=[("impossible cross covariance", lambda kw: _with(kw, cross_cov=1e-2 * np.eye(6)),
              CovarianceError)]),
    "relative": Contract(
        _pair_kwargs, {"M1": "motion", "M2": "motion", "cov1": "covsemi", "cov2": "covsemi",
                       "cross_cov": "array", "representation": "option"},
        call=_pair_call, batch=[("M1", "M2"), ("cov1", "cross_cov")],
        bad=[("impossible cross covariance", lambda kw: _with(kw, cross_cov=1e-2 * np.eye(6)),
              CovarianceError),
             ("cross covariance 6x5", lambda kw: _with(kw, cross_cov=np.zeros((6, 5))),
              ShapeError)],
        invariance=_relative_invariance),
    "concatenate_rotations": Contract(
        lambda: {"R1": rotation(1), "R2": rotation(2), "cov1": _joint()[:3, :3],
                 "cov2": _joint()[3:6, 3:6], "cross_cov": _joint()[:3, 3:6]},
        {"R1": "rotation", "R2": "rotation", "cov1": "covsemi", "cov2": "covsemi",
         "cross_cov": "array"}, call=_rotation_pair_call, batch=[("R1", "R2")],
        bad=[("impossible cross covariance", lambda kw: _with(kw, cross_cov=np.eye(3)),
              CovarianceError)]),
    "relative_rotations": Contract(
        lambda: {"R1": rotation(1), "R2": rotation(2), "cov1": _joint()[:3, :3],
                 "cov2": _joint()[3:6, 3:6], "cross_cov": _joint()[:3, 3:6]},
        {"R1": "rotation", "R2": "rotation", "cov1": "covsemi", "cov2": "covsemi",
         "cross_cov": "array"}, call=_rotation_pair_call,
        bad=[("impossible cross covariance", lambda kw: _with(kw, cross_cov=np.eye(3)),
              CovarianceError),
             ("not UncertainRotations", {"raw": True}, ArgumentTypeError)]),
    "joint_covariance": Contract(
        lambda: {"cov1": _joint()[:6, :6], "cov2": _joint()[6:, 6:],
                 "cross_cov": _joint()[:6, 6:]},
        {"cov1": "covsemi", "cov2": "covsemi", "cross_cov": "array"},
        bad=[("impossible cross covariance", {"cross_cov": 1e-2 * np.eye(6)}, CovarianceError),
             ("blocks of different sizes", {"cov2": np.eye(3)}, ShapeError)],
        batch=[("cov1", "cov2")]),
    "split_joint_covariance": Contract(lambda: {"cov": _joint()}, {"cov": "covsemi"},
                                       bad=[("odd size", {"cov": np.eye(5)}, ShapeError)]),
    "pair_from_joint": Contract(
        lambda: {"M1": _motion(1), "M2": _motion(2), "cov_joint": _joint(),
                 "representation": "zeta"},
        {"M1": "motion", "M2": "motion", "cov_joint": "covsemi", "representation": "option"},
        batch=[("M1", "M2")]),
    "euler_matrix": Contract(lambda: {"alpha": np.array([0.1, 0.2, 0.3]), "axes": "zyx"},
                             {"alpha": "array", "axes": "option"},
                             bad=[("axes 'xxy'", {"axes": "xxy"}, InvalidValueError),
                                  ("axes (0, 1, 3)", {"axes": (0, 1, 3)}, InvalidValueError),
                                  ("axes a number", {"axes": 5}, ArgumentTypeError)]),
    "euler_jacobian": Contract(lambda: {"alpha": np.array([0.1, 0.2, 0.3]), "axes": "zxz"},
                               {"alpha": "array", "axes": "option"}),
    "euler_jacobian_inv": Contract(
        lambda: {"alpha": np.array([0.1, 0.2, 0.3]), "axes": "xyz"},
        {"alpha": "array", "axes": "option"},
        bad=[("gimbal lock (Tait-Bryan)", {"alpha": np.array([0.1, np.pi / 2, 0.3])},
              DegenerateGeometryError),
             ("gimbal lock (proper Euler)", {"alpha": np.array([0.1, 0.0, 0.3]), "axes": "zxz"},
              DegenerateGeometryError),
             ("tol 0", {"tol": 0.0}, InvalidValueError)]),
    "motion_from_points_closed_form": Contract(
        lambda: {"X": _points(), "Y": _moved(_points(), _motion(), 1e-2),
                 "weights": np.linspace(1.0, 2.0, 8)},
        {"X": "points", "Y": "points", "weights": "nonneg"},
        bad=[("collinear X", lambda kw: _with(kw, X=_collinear(8)), DegenerateGeometryError),
             ("collinear Y", lambda kw: _with(kw, Y=_collinear(8)), DegenerateGeometryError),
             ("coincident X far from the origin", lambda kw: _with(kw, X=np.full((8, 3), 1e7)),
              DegenerateGeometryError),
             ("two points", lambda kw: _with(kw, X=kw["X"][:2], Y=kw["Y"][:2], weights=None),
              InsufficientDataError),
             ("all weights zero", {"weights": np.zeros(8)}, InvalidValueError),
             ("weights that leave two points", {"weights": np.r_[1.0, 1.0, np.zeros(6)]},
              DegenerateGeometryError),
             ("weights of another length", {"weights": np.ones(5)}, ShapeError),
             ("Y with other points", lambda kw: _with(kw, Y=kw["Y"][:5]), ShapeError)],
        invariance=_closed_form_invariance),
    "motion_design_matrix": Contract(
        lambda: {"X": _points(), "M": _motion(), "representation": "s"},
        {"X": "array", "M": "motion", "representation": "option"}),
    "estimate_motion": Contract(
        lambda: {"X": _points(), "Y": _moved(_points(), _motion(), 1e-3),
                 "cov_Y": 1e-6 * np.eye(3), "representation": "s"},
        {"X": "points", "Y": "points", "cov_Y": "cov", "representation": "option"},
        bad=[("collinear X", lambda kw: _with(kw, X=_collinear(8)), DegenerateGeometryError),
             ("two points", lambda kw: _with(kw, X=kw["X"][:2], Y=kw["Y"][:2]),
              InsufficientDataError),
             ("maxiter 0 (no iteration allowed)", {"maxiter": 0}, ConvergenceError),
             ("maxiter -1", {"maxiter": -1}, InvalidValueError),
             ("tol 0", {"tol": 0.0}, InvalidValueError),
             ("cov_Y for 5 points", {"cov_Y": np.stack([np.eye(3)] * 5)}, ShapeError),
             ("M0 not a motion", {"M0": 2 * np.eye(4)}, NotARotationError)],
        invariance=_estimate_invariance),
    "ray_pose_covariance": Contract(
        lambda: {"R": np.stack([np.eye(3), np.eye(3)]), "Z": np.array([[0, 0, 3.0],
                                                                        [0.2, 0, 2.0]]),
                 "points": np.stack([0.3 * np.cos(np.arange(6.0)), 0.3 * np.sin(np.arange(6.0)),
                                     0.15 * (-1.0) ** np.arange(6)], -1),
                 "sigma_ray": 1e-4, "representation": "zeta"},
        {"R": "rotation", "Z": "array", "points": "points", "sigma_ray": "positive",
         "representation": "option"},
        bad=[("a point at a projection centre",
              lambda kw: _with(kw, points=np.vstack([kw["points"], [[0, 0, 3.0]]])),
              DegenerateGeometryError),
             ("collinear points", lambda kw: _with(kw, points=_collinear(6)),
              DegenerateGeometryError),
             ("one camera, three points: negative redundancy",
              lambda kw: _with(kw, R=kw["R"][:1], Z=kw["Z"][:1], points=kw["points"][:3]),
              InsufficientDataError),
             ("Z for three cameras", lambda kw: _with(kw, Z=np.zeros((3, 3))), ShapeError)],
        invariance=_ray_invariance),
}

EXEMPT = {
    "REPRESENTATIONS": "a constant: the names of the two representations",
    "MotionEstimate": "a frozen record returned by estimate_motion, not built by users",
}
