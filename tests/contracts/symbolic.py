"""Contracts of pcvnotes.symbolic."""

import sympy as sp

from contracts import Contract
from pcvnotes import ShapeError

a, b = sp.symbols("a b", positive=True)

CONTRACTS = {
    "is_identity": Contract(lambda: {"lhs": (a + b) ** 2, "rhs": a**2 + 2 * a * b + b**2},
                            bad=[("matrices of different shapes",
                                  {"lhs": sp.eye(2), "rhs": sp.eye(3)}, ShapeError)]),
    "assert_identity": Contract(lambda: {"lhs": sp.eye(2), "rhs": sp.eye(2)},
                                bad=[("matrices of different shapes",
                                      {"rhs": sp.eye(3)}, ShapeError)]),
    "assert_identity_at_points": Contract(
        lambda: {"lhs": (a + b) ** 2, "rhs": a**2 + 2 * a * b + b**2},
        bad=[("matrices of different shapes", {"lhs": sp.eye(2), "rhs": sp.eye(3)},
              ShapeError)]),
    "first_order": Contract(lambda: {"expr": sp.exp(a), "small_symbols": [a]}),
    "lambdify_jacobians": Contract(lambda: {"g": [a * b - 1], "x_syms": [a], "y_syms": [b]}),
}
