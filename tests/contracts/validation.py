"""Contracts of pcvnotes.validation: the checks refuse what they are there to refuse."""

import numpy as np

from contracts import Contract, rotation, spd
from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
)


def _motion():
    M = np.eye(4)
    M[:3, :3] = rotation(3)
    M[:3, 3] = [1.0, 2.0, 3.0]
    return M


def _spread_is_scale_free(fn):
    P = np.random.default_rng(0).standard_normal((10, 3)) * [1.0, 1.0, 1e-3]
    for scale, shift in ((1.0, 0.0), (1e-6, 0.0), (1e6, 1e7), (1.0, -1e5)):
        s = fn(scale * P + shift, rank=3)
        s0 = fn(P, rank=3)
        assert np.allclose(s / s[0], s0 / s0[0], rtol=1e-6)
    flat = P * [1.0, 1.0, 0.0]
    for scale, shift in ((1.0, 0.0), (1e-6, 0.0), (1e6, 1e7)):
        try:
            fn(scale * flat + shift, rank=3)
        except DegenerateGeometryError:
            continue
        raise AssertionError(f"coplanar points not detected at scale {scale}, shift {shift}")


CONTRACTS = {
    "check_finite": Contract(lambda: {"a": np.ones(3)}, {"a": "data"}),
    "check_vectors": Contract(lambda: {"x": np.ones((4, 3)), "dim": 3}, {"x": "array"},
                              bad=[("too few", {"min_count": 5}, InsufficientDataError)]),
    "check_matrices": Contract(lambda: {"a": np.ones((2, 3)), "shape": (2, 3)}, {"a": "array"}),
    "check_covariance": Contract(lambda: {"cov": spd(4)}, {"cov": "cov"},
                                 bad=[("correlation 1 - 1e-15",
                                       {"cov": [[1.0, 1 - 1e-15], [1 - 1e-15, 1.0]]},
                                       CovarianceError),
                                      ("complex", {"cov": np.eye(2) + 0j}, ArgumentTypeError)]),
    "check_rotation": Contract(lambda: {"R": rotation()}, {"R": "rotation"}),
    "check_motion": Contract(lambda: {"M": _motion()}, {"M": "motion"}),
    "check_positive": Contract(lambda: {"x": 2.0}, {"x": "positive"}),
    "check_integer": Contract(lambda: {"n": 3, "minimum": 1}, {"n": "count"},
                              bad=[("above maximum", {"maximum": 2}, InvalidValueError),
                                   ("a bool", {"n": True}, ArgumentTypeError)]),
    "check_probability": Contract(lambda: {"p": 0.5}, {"p": "prob"}),
    "check_option": Contract(lambda: {"value": "a", "options": ("a", "b")},
                             {"value": "option"}),
    "check_rng": Contract(lambda: {"rng": np.random.default_rng(0)}, {"rng": "rng"}),
    "check_batch": Contract(lambda: {"R": (np.zeros((5, 3, 3)), 2), "t": (np.zeros((5, 3)), 1)},
                            bad=[("5 vs 4", {"t": (np.zeros((4, 3)), 1)}, ShapeError)]),
    "check_point_configuration": Contract(
        lambda: {"points": np.random.default_rng(1).standard_normal((6, 3)), "rank": 3},
        {"points": "points"},
        bad=[("collinear", {"points": np.outer(np.arange(5.0), [1, 2, 3]), "rank": 2},
              DegenerateGeometryError),
             ("coincident far from the origin", {"points": np.full((5, 3), 1e7), "rank": 1},
              DegenerateGeometryError),
             ("too few", {"points": np.ones((2, 3)), "rank": 2}, InsufficientDataError)],
        invariance=_spread_is_scale_free),
}

EXEMPT = {"MAX_CONDITION": "a constant (the largest condition accepted, 1e13)"}
