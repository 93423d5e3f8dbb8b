"""sympy helpers shared by the chapters: mechanical identity checks, first-order expansions,
and turning a symbolic constraint into vectorized numpy functions with its Jacobians."""

import numpy as np
import sympy as sp

from .errors import ShapeError

__all__ = ["is_identity", "assert_identity", "assert_identity_at_points", "first_order",
           "lambdify_jacobians"]


def _difference(lhs, rhs):
    lhs, rhs = sp.sympify(lhs), sp.sympify(rhs)
    if isinstance(lhs, sp.MatrixBase) or isinstance(rhs, sp.MatrixBase):
        lhs, rhs = sp.Matrix(lhs), sp.Matrix(rhs)
        if lhs.shape != rhs.shape:
            raise ShapeError(f"cannot compare a {lhs.shape} with a {rhs.shape} matrix")
    return lhs - rhs


def _simplify_to_zero(expr):
    """Try increasingly expensive simplifications; return the simplest residual found."""
    for step in (sp.expand, sp.cancel, sp.simplify):
        if isinstance(expr, sp.MatrixBase):
            expr = expr.applyfunc(step)
            if expr.is_zero_matrix:
                return expr
        else:
            expr = step(expr)
            if expr == 0:
                return expr
    return expr


def is_identity(lhs, rhs):
    """True if ``lhs - rhs`` simplifies to zero (scalars or matrices)."""
    d = _simplify_to_zero(_difference(lhs, rhs))
    return bool(d.is_zero_matrix) if isinstance(d, sp.MatrixBase) else d == 0


def assert_identity(lhs, rhs, msg=""):
    """Assert that ``lhs - rhs`` simplifies to zero, else raise AssertionError with the residual.

    This is how the book checks a derivation mechanically instead of only displaying it.
    """
    d = _simplify_to_zero(_difference(lhs, rhs))
    ok = bool(d.is_zero_matrix) if isinstance(d, sp.MatrixBase) else d == 0
    if not ok:
        raise AssertionError(f"{msg + ': ' if msg else ''}identity does not hold; residual {d}")


def _random_rational(sym, rng):
    """A random exact rational admissible for the symbol's assumptions (never 0)."""
    if sym.is_integer:
        v = int(rng.integers(2, 40))
        return sp.Integer(v if sym.is_positive or sym.is_nonnegative else v * rng.choice([-1, 1]))
    v = sp.Rational(int(rng.integers(1, 997)), int(rng.integers(1, 211)))
    if sym.is_positive or sym.is_nonnegative:
        return v
    return v * int(rng.choice([-1, 1]))


def assert_identity_at_points(lhs, rhs, points=6, seed=0, msg=""):
    """Assert ``lhs == rhs`` by exact evaluation at random rational points.

    Every free symbol is replaced by a random rational number (respecting its positivity and
    integer assumptions) and the difference is evaluated in exact arithmetic. For rational
    functions this is the Schwartz-Zippel identity test: a non-identity vanishes at a random
    point of a large grid with negligible probability, so ``points`` exact evaluations prove
    the identity beyond reasonable doubt, and they are far cheaper than ``simplify`` on large
    symbolic matrices. Differences that are not rational at a point (radicals, trigonometric
    values) are simplified as numbers, still exactly; floating point is never used.

    Raises
    ------
    AssertionError
        With the point and the nonzero residual.
    """
    d = _difference(lhs, rhs)
    syms = sorted(d.free_symbols, key=lambda z: z.name)
    rng = np.random.default_rng(seed)
    done, tries = 0, 0
    while done < points:
        tries += 1
        if tries > 20 * points:
            raise AssertionError(f"{msg + ': ' if msg else ''}no admissible evaluation point "
                                 "found (every point hit a pole)")
        point = {z: _random_rational(z, rng) for z in syms}
        try:
            val = d.xreplace(point)
            val = val.applyfunc(sp.cancel) if isinstance(val, sp.MatrixBase) else sp.cancel(val)
        except ZeroDivisionError:
            continue
        entries = list(val) if isinstance(val, sp.MatrixBase) else [val]
        if any(e.has(sp.zoo, sp.nan, sp.oo) for e in entries):
            continue
        for e in entries:
            if e != 0 and not e.is_Rational:
                e = sp.simplify(e)
            if e != 0:
                raise AssertionError(f"{msg + ': ' if msg else ''}identity does not hold at "
                                     f"{point}: residual {e}")
        done += 1


def first_order(expr, small_symbols):
    """First-order Taylor expansion of ``expr`` jointly in ``small_symbols``.

    Every small symbol ``s`` is replaced by ``eps * s``; the result is the series in ``eps`` to
    first order, evaluated at ``eps = 1``. Works entry-wise on matrices.
    """
    eps = sp.Dummy("eps")
    subs = {s: eps * s for s in small_symbols}

    def one(e):
        e = sp.sympify(e).subs(subs, simultaneous=True)
        return sp.expand(sp.series(e, eps, 0, 2).removeO().subs(eps, 1))

    expr = sp.sympify(expr)
    return expr.applyfunc(one) if isinstance(expr, sp.MatrixBase) else one(expr)


def lambdify_jacobians(g, x_syms, y_syms):
    """Numpy functions for a constraint ``g(x, y) = 0`` of one group and its Jacobians.

    Parameters
    ----------
    g : sympy Matrix (c, 1) or sequence of c expressions
        The constraints of one group of observations.
    x_syms : sequence of U symbols
        The parameters, shared by all groups.
    y_syms : sequence of d symbols
        The observations of one group.

    Returns
    -------
    g_fn, jac_x, jac_y : callables ``f(x, y)``
        With ``x`` of shape (U,) and ``y`` of shape (G, d) for G groups they return arrays of
        shape (G, c), (G, c, U) and (G, c, d). No Python loop over groups.
    """
    g = sp.Matrix(g).reshape(len(g), 1)
    x_syms, y_syms = list(x_syms), list(y_syms)
    c, u, d = g.shape[0], len(x_syms), len(y_syms)
    args = x_syms + y_syms

    def vectorize(exprs, shape):
        f = sp.lambdify(args, list(exprs), modules="numpy")

        def call(x, y):
            x = np.asarray(x, dtype=float).reshape(-1)
            y = np.atleast_2d(np.asarray(y, dtype=float))
            if x.size != u or y.shape[-1] != d:
                raise ShapeError(f"expected x of size {u} and y of shape (G, {d}), "
                                 f"got {x.shape} and {y.shape}")
            n = y.shape[0]
            vals = f(*x, *y.T)
            out = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in vals], -1)
            return out.reshape((n,) + shape)

        return call

    return (
        vectorize(g, (c,)),
        vectorize(g.jacobian(x_syms), (c, u)),
        vectorize(g.jacobian(y_syms), (c, d)),
    )
