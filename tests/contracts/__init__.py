"""Contracts of the public functions of pcvnotes, and the bad inputs generated from them.

Each module ``tests/contracts/<module>.py`` holds ``CONTRACTS = {name: Contract(...)}`` for
every name in ``pcvnotes.<module>.__all__`` (or ``EXEMPT = {name: reason}`` for names that are
not callables taking data: exception classes, constants). ``tests/test_contracts.py`` checks
that every public name has an entry, that the valid call works, that every generated and every
declared bad input raises a :class:`pcvnotes.PcvNotesError` (a specific subclass where the case
names one), and runs the declared invariance checks (shift of the origin, change of the unit).

Argument kinds and the bad inputs generated for them (each from the valid call, one at a time):

=========== ==========================================================================
kind        generated bad values
=========== ==========================================================================
array       NaN, inf, complex, strings, last axis one shorter
data        NaN, inf, complex, strings (any length is valid)
points      as array, plus no points at all (``x[..., :0, :]``)
cov         as array, plus asymmetric, negative definite, singular (unless semidefinite)
covsemi     as array, plus asymmetric, negative definite
rotation    as array, plus scaled by 1.1, a reflection (``-R``)
motion      as array, plus a last row (0.5, 0, 0, 1), a scaled rotation block
positive    0, -1, NaN, inf, a string
nonneg      -1, NaN, inf, a string
count       0, -1, 2.5, a string (an integer >= 1 is expected)
prob        0, 1, 1.5, NaN
rng         an int seed, a legacy ``RandomState``
option      an unknown option name
=========== ==========================================================================
"""

from dataclasses import dataclass, field

import numpy as np

from pcvnotes import (
    ArgumentTypeError,
    CovarianceError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    NotARotationError,
    PcvNotesError,
    ShapeError,
)

__all__ = ["Contract", "generated_cases", "KINDS", "call_with"]


@dataclass
class Contract:
    """How to call a public function correctly, and how it must refuse bad input.

    Attributes
    ----------
    valid : callable
        ``valid() -> dict`` of keyword arguments of a valid call (fresh objects each time).
    args : dict
        Argument name -> kind (see the module docstring) for the generated bad inputs.
    bad : list
        Declared bad cases ``(description, change, error)``: ``change`` is a dict of argument
        overrides or a callable ``kwargs -> kwargs``; ``error`` the expected error class
        (default :class:`PcvNotesError`).
    batch : list
        Pairs of argument names with batch axes that must match: a leading axis of length 2 is
        added to the first and of length 3 to the second, which must raise :class:`ShapeError`.
    invariance : callable, optional
        ``invariance(fn) -> None``: asserts that shifted / scaled input gives the transformed
        result (origin and unit independence).
    call : callable, optional
        ``call(fn, kwargs)`` when the function is not called as ``fn(**kwargs)`` (methods,
        constructors with positional-only arguments).
    """

    valid: object
    args: dict = field(default_factory=dict)
    bad: list = field(default_factory=list)
    batch: list = field(default_factory=list)
    invariance: object = None
    call: object = None


def _nan(x):
    a = np.array(x, dtype=float, copy=True)
    a.flat[0] = np.nan
    return a


def _inf(x):
    a = np.array(x, dtype=float, copy=True)
    a.flat[-1] = np.inf
    return a


def _complex(x):
    return np.asarray(x, dtype=float) + 1e-3j


def _strings(x):
    return np.full(np.shape(x), "a")


def _shorter(x):
    a = np.asarray(x, dtype=float)
    return a[..., :-1]


def _no_points(x):
    a = np.asarray(x, dtype=float)
    return a[..., :0, :]


def _asymmetric(c):
    a = np.array(c, dtype=float, copy=True)
    s = np.abs(a).max()
    a[..., 0, -1] += 0.1 * s
    return a


def _negative(c):
    return -np.asarray(c, dtype=float)


def _singular(c):
    """The last variable made an exact multiple of the first (same variance as before)."""
    a = np.array(c, dtype=float, copy=True)
    if a.shape[-1] < 2:
        return np.zeros_like(a)
    f = np.sqrt(a[..., -1, -1] / a[..., 0, 0])[..., None]
    a[..., -1, :] = f * a[..., 0, :]
    a[..., :, -1] = f * a[..., :, 0]
    a[..., -1, -1] = f[..., 0] ** 2 * a[..., 0, 0]
    return a


def _scaled(R):
    return 1.1 * np.asarray(R, dtype=float)


def _reflected(R):
    return -np.asarray(R, dtype=float)


def _bad_last_row(M):
    a = np.array(M, dtype=float, copy=True)
    a[..., 3, 0] = 0.5
    return a


def _scaled_block(M):
    a = np.array(M, dtype=float, copy=True)
    a[..., :3, :3] *= 1.1
    return a


_ARRAY = [("NaN", _nan, NonFiniteError), ("inf", _inf, NonFiniteError),
          ("complex", _complex, ArgumentTypeError), ("strings", _strings, ArgumentTypeError)]

#: kind -> list of (name, transformation of the valid value, expected error class)
KINDS = {
    "array": _ARRAY + [("last axis one shorter", _shorter, PcvNotesError)],
    "data": _ARRAY,
    "points": _ARRAY + [("last axis one shorter", _shorter, ShapeError),
                        ("no points", _no_points, PcvNotesError)],
    "cov": _ARRAY + [("last axis one shorter", _shorter, ShapeError),
                     ("asymmetric", _asymmetric, CovarianceError),
                     ("negative definite", _negative, CovarianceError),
                     ("singular", _singular, PcvNotesError)],
    "covsemi": _ARRAY + [("last axis one shorter", _shorter, ShapeError),
                         ("asymmetric", _asymmetric, CovarianceError),
                         ("negative definite", _negative, CovarianceError)],
    "rotation": _ARRAY + [("last axis one shorter", _shorter, ShapeError),
                          ("scaled by 1.1", _scaled, NotARotationError),
                          ("a reflection", _reflected, NotARotationError)],
    "motion": _ARRAY + [("last axis one shorter", _shorter, ShapeError),
                        ("last row (0.5, 0, 0, 1)", _bad_last_row, NotARotationError),
                        ("scaled rotation block", _scaled_block, NotARotationError)],
    "positive": [("zero", lambda x: 0.0 * np.asarray(x), InvalidValueError),
                 ("negative", lambda x: -np.abs(np.asarray(x, dtype=float)) - 1.0,
                  InvalidValueError),
                 ("NaN", lambda x: np.full(np.shape(x), np.nan), PcvNotesError),
                 ("inf", lambda x: np.full(np.shape(x), np.inf), PcvNotesError),
                 ("a string", lambda x: "1", ArgumentTypeError)],
    "nonneg": [("negative", lambda x: -np.abs(np.asarray(x, dtype=float)) - 1.0,
                InvalidValueError),
               ("NaN", lambda x: np.full(np.shape(x), np.nan), PcvNotesError),
               ("inf", lambda x: np.full(np.shape(x), np.inf), PcvNotesError),
               ("a string", lambda x: "1", ArgumentTypeError)],
    "count": [("zero", lambda x: 0, PcvNotesError), ("negative", lambda x: -1, PcvNotesError),
              ("not an integer", lambda x: 2.5, ArgumentTypeError),
              ("a string", lambda x: "3", ArgumentTypeError)],
    "prob": [("zero", lambda x: 0.0, InvalidValueError), ("one", lambda x: 1.0,
                                                          InvalidValueError),
             ("above one", lambda x: 1.5, InvalidValueError),
             ("NaN", lambda x: float("nan"), InvalidValueError)],
    "rng": [("an int seed", lambda x: 0, ArgumentTypeError),
            ("a RandomState", lambda x: np.random.RandomState(0), ArgumentTypeError)],
    "option": [("unknown option", lambda x: "no-such-option", InvalidValueError)],
}


def generated_cases(contract):
    """(description, change, error) for every argument's kind."""
    out = []
    for name, kind in contract.args.items():
        if kind not in KINDS:
            raise KeyError(f"unknown argument kind {kind!r} for {name}")
        for what, f, err in KINDS[kind]:
            out.append((f"{name}: {what}", _override(name, f), err))
    for a, b in contract.batch:
        out.append((f"batch axes of {a} and {b} do not match", _batch(a, b), ShapeError))
    return out


def _override(name, f):
    def change(kw):
        kw = dict(kw)
        kw[name] = f(kw[name])
        return kw
    return change


def _batch(a, b):
    def change(kw):
        kw = dict(kw)
        kw[a] = np.stack([np.asarray(kw[a], dtype=float)] * 2)
        kw[b] = np.stack([np.asarray(kw[b], dtype=float)] * 3)
        return kw
    return change


def call_with(fn, contract, kwargs):
    if contract.call is not None:
        return contract.call(fn, kwargs)
    return fn(**kwargs)


def declared_cases(contract):
    out = []
    for case in contract.bad:
        what, change, *err = case
        if isinstance(change, dict):
            overrides = change
            change = (lambda o: (lambda kw: {**kw, **o}))(overrides)
        out.append((what, change, err[0] if err else PcvNotesError))
    return out


# -- helpers for the invariance checks --------------------------------------------------------

def rotation(seed=0):
    """A fixed random rotation (for tests)."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.sign(np.linalg.det(q))


def spd(u, seed=0, scale=1.0):
    """A fixed, well-conditioned random SPD matrix (u, u)."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((u, u))
    return scale * (a @ a.T / u + np.eye(u))


__all__ += ["rotation", "spd", "declared_cases", "InsufficientDataError"]
