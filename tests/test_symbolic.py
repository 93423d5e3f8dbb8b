"""Tests of pcvnotes.symbolic."""

import numpy as np
import pytest
import sympy as sp

from pcvnotes import ShapeError, symbolic


def test_identity_checks_can_fail():
    a, b = sp.symbols("a b")
    symbolic.assert_identity((a + b) ** 2, a**2 + 2 * a * b + b**2)
    symbolic.assert_identity(sp.sin(a) ** 2 + sp.cos(a) ** 2, 1)
    with pytest.raises(AssertionError, match="residual"):
        symbolic.assert_identity((a + b) ** 2, a**2 + b**2)
    M = sp.Matrix([[a, b], [b, a]])
    symbolic.assert_identity(M.inv() * M, sp.eye(2))
    assert not symbolic.is_identity(M, sp.eye(2))
    with pytest.raises(ShapeError):
        symbolic.assert_identity(M, sp.eye(3))


def test_first_order():
    a, b, c = sp.symbols("a b c")
    expansion = symbolic.first_order(sp.exp(a) * sp.cos(b) + c * a * b, [a, b])
    assert sp.simplify(expansion - (1 + a)) == 0
    M = sp.Matrix([[sp.cos(a), -sp.sin(a)], [sp.sin(a), sp.cos(a)]])
    assert symbolic.first_order(M, [a]) == sp.Matrix([[1, -a], [a, 1]])


def test_lambdify_jacobians_vectorized():
    x0, x1, y0, y1 = sp.symbols("x0 x1 y0 y1")
    g = sp.Matrix([x0 * y0 + x1 - y1, y0**2 + 3])  # the second row has no x: constant Jacobian row
    g_fn, jx, jy = symbolic.lambdify_jacobians(g, [x0, x1], [y0, y1])
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=2), rng.normal(size=(5, 2))
    assert g_fn(x, y).shape == (5, 2)
    assert np.allclose(g_fn(x, y)[:, 0], x[0] * y[:, 0] + x[1] - y[:, 1])
    J = jx(x, y)
    assert J.shape == (5, 2, 2) and np.allclose(J[:, 1], 0) and np.allclose(J[:, 0, 1], 1)
    assert np.allclose(jy(x, y)[:, 1, 0], 2 * y[:, 0])
    with pytest.raises(ShapeError):
        g_fn(x, rng.normal(size=(5, 3)))
