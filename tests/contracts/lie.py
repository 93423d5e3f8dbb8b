"""Contracts of pcvnotes.lie: every public function refuses bad input with a pcvnotes error, the
rank-deficient Procrustes problem is detected with a scale-free criterion, and the functions of
motions are equivariant under a change of the unit of length."""

import numpy as np

from contracts import Contract, rotation
from pcvnotes import (
    DegenerateGeometryError,
    NotARotationError,
    ShapeError,
    SingularMatrixError,
    lie,
)


def _motion(seed=3, t=(1.0, -2.0, 0.5)):
    M = np.eye(4)
    M[:3, :3] = rotation(seed)
    M[:3, 3] = t
    return M


def _twist():
    return np.array([0.3, -0.2, 0.9, 1.0, 2.0, -0.5])


def _unit_invariance_exp(fn):
    """exp of (r, lambda t) is the motion with its translation scaled by lambda."""
    s = _twist()
    M = fn(s)
    for lam in (1e-6, 1e6):
        Ml = fn(np.concatenate([s[:3], lam * s[3:]]))
        assert np.allclose(Ml[:3, :3], M[:3, :3], atol=1e-15)
        assert np.allclose(Ml[:3, 3] / lam, M[:3, 3], rtol=1e-13, atol=0)


def _unit_invariance_log(fn):
    M = _motion()
    s = fn(M)
    for lam in (1e-6, 1e6):
        Ml = M.copy()
        Ml[:3, 3] *= lam
        sl = fn(Ml)
        assert np.allclose(sl[:3], s[:3], atol=1e-15)
        assert np.allclose(sl[3:] / lam, s[3:], rtol=1e-13, atol=0)


def _unit_invariance_inverse(fn):
    M = _motion()
    Mi = fn(M)
    for lam, shift in ((1e-6, 0.0), (1e6, 1e7)):
        Ml = M.copy()
        Ml[:3, 3] = lam * M[:3, 3] + shift
        Mli = fn(Ml)
        assert np.allclose(Mli[:3, :3], Mi[:3, :3], atol=1e-15)
        # the inverse translation is -R^T Z, so it transforms linearly
        expect = -M[:3, :3].T @ (lam * M[:3, 3] + shift)
        assert np.allclose(Mli[:3, 3], expect, rtol=1e-12, atol=0)


def _adjoint_invariance(fn):
    """Ad of a motion with its translation scaled: the lower-left block scales alike."""
    M = _motion()
    A = fn(M)
    for lam in (1e-6, 1e6):
        Ml = M.copy()
        Ml[:3, 3] *= lam
        Al = fn(Ml)
        assert np.allclose(Al[3:, :3] / lam, A[3:, :3], rtol=1e-13, atol=0)
        assert np.allclose(Al[:3, :3], A[:3, :3], atol=0)


def _procrustes_invariance(fn):
    """The rotation from H does not depend on the unit (H scales by lambda^2) or the origin
    (H is built from centred points), and is the true one for exact data."""
    rng = np.random.default_rng(5)
    R = rotation(7)
    x = rng.standard_normal((6, 3))
    for lam, shift in ((1.0, 1e7), (1e-6, 0.0), (1e6, -1e7)):
        xs = lam * x + shift
        ys = xs @ R.T + 3.0
        xc, yc = xs - xs.mean(0), ys - ys.mean(0)
        assert np.allclose(fn(xc.T @ yc), R, atol=1e-8)


def _rank_one():
    v = np.array([1.0, 2.0, 3.0])
    return np.outer(v, [0.5, -1.0, 2.0])


def _reflected_equal():
    """A reflected configuration with the two smallest singular values equal."""
    return np.diag([3.0, 1.0, -1.0])


CONTRACTS = {
    "skew": Contract(lambda: {"v": np.array([1.0, 2.0, 3.0])}, {"v": "array"}),
    "vee": Contract(lambda: {"S": lie.skew([1.0, 2.0, 3.0])}, {"S": "array"}),
    "so3_exp": Contract(lambda: {"r": np.array([0.3, -1.2, 2.0])}, {"r": "array"}),
    "so3_log": Contract(lambda: {"R": rotation(1)}, {"R": "rotation"}),
    "so3_cayley": Contract(lambda: {"r": np.array([0.3, -1.2, 2.0])}, {"r": "array"}),
    "so3_cayley_inv": Contract(
        lambda: {"R": rotation(5)}, {"R": "rotation"},
        bad=[("a half turn (I + R singular)", {"R": np.diag([1.0, -1.0, -1.0])},
              SingularMatrixError)]),
    "so3_left_jacobian": Contract(lambda: {"r": np.array([0.3, -1.2, 2.0])}, {"r": "array"}),
    "so3_left_jacobian_inv": Contract(
        lambda: {"r": np.array([0.3, -1.2, 2.0])}, {"r": "array"},
        bad=[("angle 2 pi (V singular)", {"r": np.array([2 * np.pi, 0.0, 0.0])},
              SingularMatrixError)]),
    "se3_hat": Contract(lambda: {"s": _twist()}, {"s": "array"}),
    "se3_vee": Contract(lambda: {"X": lie.se3_hat(_twist())}, {"X": "array"}),
    "se3_exp": Contract(lambda: {"s": _twist()}, {"s": "array"},
                        invariance=_unit_invariance_exp),
    "se3_log": Contract(lambda: {"M": _motion()}, {"M": "motion"},
                        invariance=_unit_invariance_log),
    "se3_adjoint": Contract(lambda: {"M": _motion()}, {"M": "motion"},
                            invariance=_adjoint_invariance),
    "motion_matrix": Contract(lambda: {"R": rotation(2), "T": np.array([1.0, 2.0, 3.0])},
                              {"R": "rotation", "T": "array"}, batch=[("R", "T")]),
    "motion_inverse": Contract(lambda: {"M": _motion()}, {"M": "motion"},
                               invariance=_unit_invariance_inverse),
    "check_rotation": Contract(lambda: {"R": rotation(4)}, {"R": "rotation"},
                               bad=[("a shear", {"R": np.array([[1.0, 0.1, 0], [0, 1, 0],
                                                                 [0, 0, 1]])},
                                     NotARotationError)]),
    "procrustes_rotation": Contract(
        lambda: {"H": np.diag([3.0, 2.0, 1.0]) @ rotation(8)}, {"H": "array"},
        bad=[("H = 0 (no data)", {"H": np.zeros((3, 3))}, DegenerateGeometryError),
             ("rank 1 (collinear points)", {"H": _rank_one()}, DegenerateGeometryError),
             ("rank 1, scaled by 1e-300", {"H": 1e-300 * _rank_one()}, DegenerateGeometryError),
             ("rank 2 without the proper correction", {"H": np.diag([2.0, 1.0, 0.0]),
                                                       "proper": False},
              DegenerateGeometryError),
             ("reflected, two smallest singular values equal", {"H": _reflected_equal()},
              DegenerateGeometryError),
             ("not 3x3", {"H": np.eye(2)}, ShapeError)],
        invariance=_procrustes_invariance),
}
