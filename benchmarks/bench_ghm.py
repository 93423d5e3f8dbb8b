"""Benchmarks of the nonlinear Gauss-Helmert estimator (run with `make bench`).

Rows of the peer-ratio table (``compare`` marker): ``ghm.gauss_helmert`` fitting one circle to
1e4 and 1e6 points with isotropic errors (sigma / r = 1 %, the implicit constraint
``|y_i - c|^2 - r^2 = 0``, Jacobians at the fitted observations) against
``scipy.optimize.least_squares(method="lm")`` on the geometric residual ``|l_i - c| - r`` with
its analytic Jacobian. With isotropic errors both minimize the same sum of squared orthogonal
distances, so they must find the same estimate. The peer runs twice: with its default tolerances
(it stops after 3 Jacobians, 2e-8 to 1e-7 sigma short of the minimum) and with all tolerances at
1e-15. Each result is checked: the Gauss-Newton step of the geometric problem at the estimate
(the distance to the minimum) must be below 1e-8 sigma for pcvnotes (it is recorded for the
peers: at 1e6 points even the tight peer stops about 6e-8 sigma short), and the estimates must
agree to 1e-6 sigma. Iterations and Jacobian evaluations go into ``extra_info``.
Nothing here asserts on time.
"""

import numpy as np
import pytest
from scipy.optimize import least_squares

from pcvnotes.ghm import gauss_helmert

SIGMA, RADIUS, CENTRE = 0.03, 3.0, np.array([1.0, 2.0])
X0 = np.array([1.2, 1.8, 2.7])                    # about 1000 sigma (1e4 points) from the fit


def circle_points(n, seed=0):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    P = CENTRE + RADIUS * np.column_stack([np.cos(th), np.sin(th)])
    return P + SIGMA * rng.standard_normal((n, 2))


def circle_g(x, y):
    d = y - x[..., None, :2]
    return (d[..., 0] ** 2 + d[..., 1] ** 2 - x[..., None, 2] ** 2)[..., None]


def circle_jx(x, y):
    out = np.empty(y.shape[:-1] + (1, 3))
    np.multiply(x[..., None, :2] - y, 2.0, out=out[..., 0, :2])
    out[..., 0, 2] = -2 * x[..., None, 2]
    return out


def circle_jy(x, y):
    return (2 * (y - x[..., None, :2]))[..., None, :]


def ghm_fit(L):
    res = gauss_helmert(circle_g, L, SIGMA**2 * np.eye(2), X0, jac_x=circle_jx, jac_y=circle_jy)
    return res.x, res.iterations


def _residual(L):
    def f(x):
        return np.hypot(L[:, 0] - x[0], L[:, 1] - x[1]) - x[2]

    def jac(x):
        d = L - x[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        return np.column_stack([-d / r[:, None], -np.ones(len(L))])
    return f, jac


def peer_fit(L, tight):
    f, jac = _residual(L)
    tol = {"xtol": 1e-15, "ftol": 1e-15, "gtol": 1e-15} if tight else {}
    res = least_squares(f, X0, jac=jac, method="lm", **tol)
    return res.x, res.njev


def gauss_newton_step(L, x):
    """Step of the geometric problem at x, in units of the standard deviations of the fit."""
    f, jac = _residual(L)
    J = jac(x)
    N = J.T @ J
    return np.linalg.solve(N, -J.T @ f(x)) / (SIGMA * np.sqrt(np.diag(np.linalg.inv(N))))


PEERS = {"scipy least_squares lm, tol 1e-15": True, "scipy least_squares lm, defaults": False}
IDS = {"pcvnotes": "pcvnotes", "scipy least_squares lm, tol 1e-15": "scipy-tight",
       "scipy least_squares lm, defaults": "scipy-defaults"}


def _kernel(n):
    return f"circle fit, {n:.0e} points, sigma/r = 1 %"


ROWS = [pytest.param(n, role, marks=pytest.mark.compare(_kernel(n), role),
                     id=f"{n:.0e}-{IDS[role]}")
        for n in (10_000, 1_000_000) for role in ["pcvnotes"] + list(PEERS)]


@pytest.fixture(scope="module")
def reference():
    """The pcvnotes estimate per size, computed once, for the agreement checks."""
    return {n: ghm_fit(circle_points(n))[0] for n in (10_000, 1_000_000)}


@pytest.mark.parametrize("n, role", ROWS)
def test_compare(benchmark, n, role, reference):
    L = circle_points(n)
    kw = {"rounds": 5 if n < 1e6 else 2, "warmup_rounds": 1 if n < 1e6 else 0}
    if role == "pcvnotes":
        x, its = benchmark.pedantic(ghm_fit, (L,), **kw)
        benchmark.extra_info["iterations"] = its
    else:
        x, njev = benchmark.pedantic(peer_fit, (L, PEERS[role]), **kw)
        benchmark.extra_info["jacobian evaluations"] = njev
    step = np.abs(gauss_newton_step(L, x)).max()
    benchmark.extra_info["distance to the minimum [sigma]"] = float(step)
    sig = SIGMA * np.sqrt(np.diag(np.linalg.inv((lambda J: J.T @ J)(_residual(L)[1](x)))))
    benchmark.extra_info["difference to pcvnotes [sigma]"] = float(
        np.abs(x - reference[n]).max() / sig.min())
    if role == "pcvnotes":
        assert step < 1e-8, step        # the peer's own stopping is its business: recorded only
    np.testing.assert_array_less(np.abs(x - reference[n]) / sig, 1e-6)
