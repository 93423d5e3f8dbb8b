"""Estimation in the Gauss-Helmert model and its linear special cases (Förstner, note 1).

The model relates the unknown parameters ``x`` (U values, or U degrees of freedom of a possibly
redundant representation) and the unknown mean observations ``y = E(l)`` by G implicit constraints
``g(x, y) = 0`` (note 1, (1.4), book {eq}`ghm-eq-model`).  The estimate minimizes
``v^T Sigma_ll^{-1} v`` with residuals ``v = y - l`` (1.10)-(1.14).

Sign and shape conventions (those of note 1):

* linear model: ``X x + Y^T y + b = 0`` with ``X`` of shape (G, U) and ``Y`` of shape (N, G);
* Gauss-Markov model: ``E(l) = A x + b`` (``X = A``, ``Y = -I``);
* residuals ``v = y - l`` (fitted minus observed);
* ``cov_x`` is the theoretical covariance ``N^{-1}`` computed with the given ``cov_ll``
  (the Cramér-Rao bound (1.136)); multiply by ``sigma0_sq`` for the empirical version (1.109).

All linear functions broadcast over leading batch axes of ``l`` (and of the matrices), so a Monte
Carlo run of K samples is a single call with ``l`` of shape (K, N).
"""

from dataclasses import dataclass, field

import numpy as np

from .errors import (
    ConvergenceError,
    InsufficientDataError,
    ShapeError,
    SingularMatrixError,
)
from .validation import check_covariance, check_finite, check_matrices

__all__ = [
    "GHMResult",
    "gauss_markov",
    "linear_gauss_helmert",
    "constraints_only",
    "quasi_gauss_markov",
    "weighted_pinv",
    "gauss_helmert",
    "solve_spd",
]

_COND_LIMIT = 1e13


@dataclass
class GHMResult:
    """Result of an estimation in the Gauss-Helmert model or one of its special cases.

    Attributes
    ----------
    x : ndarray (..., U) or object
        Estimated parameters (in the caller's representation for the nonlinear model).
    cov_x : ndarray (..., U, U)
        Theoretical covariance of the parameter corrections, ``(X^T (Y^T Sigma_ll Y)^{-1} X)^{-1}``
        (note 1, (1.106)/(1.136)), computed with the given ``cov_ll`` (not scaled by sigma0_sq).
    sigma0_sq : float or ndarray (...)
        Estimated variance factor ``Omega / R`` (1.135); 1.0 if R = 0 (Algorithm 1, line 17).
    redundancy : int
        R = G - U (1.7).
    y : ndarray
        Fitted observations (estimated mean observations) ``y_hat``.
    v : ndarray
        Residuals ``v = y_hat - l`` (in the correction space for manifold observations).
    omega : float or ndarray (...)
        ``v^T Sigma_ll^{-1} v`` at the estimate (1.11).
    iterations : int
        Number of iterations (0 for the closed-form linear solutions).
    converged : bool or ndarray (...)
        Whether the iteration met the threshold (always True for closed forms).
    cov_y : ndarray or None
        Covariance of the fitted observations (linear models only).
    omega_g : float or ndarray or None
        ``c_g^T W_gg c_g`` at the estimate, the third form of (1.135) (nonlinear model).
    constraint_residual : float or ndarray or None
        ``max |g(x_hat, y_hat)|`` at the estimate (nonlinear model).
    history : list of dict
        Per iteration: ``dx`` (corrections of the parameters), ``dy`` (of the observations),
        ``x`` and ``y`` after the update (nonlinear model with ``keep_history=True``).
    """

    x: object
    cov_x: np.ndarray
    sigma0_sq: object
    redundancy: int
    y: np.ndarray
    v: np.ndarray
    omega: object
    iterations: int = 0
    converged: object = True
    cov_y: object = None
    omega_g: object = None
    constraint_residual: object = None
    history: list = field(default_factory=list)

    @property
    def l_hat(self):
        """Alias of :attr:`y`, the fitted observations."""
        return self.y

    @property
    def cov_x_estimated(self):
        """Empirical covariance ``sigma0_sq * cov_x`` (note 1, (1.109))."""
        return np.asarray(self.sigma0_sq)[..., None, None] * self.cov_x

    @property
    def sigma_x(self):
        """Standard deviations of the parameters, ``sqrt(diag(cov_x))``."""
        return np.sqrt(np.diagonal(self.cov_x, axis1=-2, axis2=-1))


# ----------------------------------------------------------------------------------------------
# helpers


def _mT(a):
    return np.swapaxes(a, -1, -2)


def solve_spd(N, rhs=None, name="normal matrix"):
    """Invert (or solve with) a symmetric positive definite matrix, refusing singular ones.

    Parameters
    ----------
    N : ndarray (..., U, U)
        Symmetric positive definite matrix (typically a normal matrix).
    rhs : ndarray (..., U) or (..., U, K), optional
        Right-hand side; if omitted the inverse is returned.
    name : str
        Used in the error message.

    Returns
    -------
    ndarray
        ``N^{-1} rhs`` or ``N^{-1}``.

    Raises
    ------
    SingularMatrixError
        If N is not positive definite or its condition number (after equilibration with its
        diagonal) exceeds 1e13.
    """
    N = np.asarray(N, dtype=float)
    U = N.shape[-1]
    if U == 0:
        return np.zeros(N.shape if rhs is None else np.shape(rhs))
    d = np.diagonal(N, axis1=-2, axis2=-1)
    if not np.all(np.isfinite(N)) or np.any(d <= 0):
        raise SingularMatrixError(f"{name} is singular (non-positive or non-finite diagonal)")
    s = 1.0 / np.sqrt(d)
    Ns = N * s[..., :, None] * s[..., None, :]
    ev = np.linalg.eigvalsh(Ns)
    if np.any(ev[..., 0] <= ev[..., -1] / _COND_LIMIT):
        cond = ev[..., -1].max() / max(ev[..., 0].min(), 1e-300)
        raise SingularMatrixError(
            f"{name} is singular: condition number {cond:.3g} (the unknowns are not determined)")
    if rhs is None:
        inv = np.linalg.inv(Ns) * s[..., :, None] * s[..., None, :]
        return 0.5 * (inv + _mT(inv))
    rhs = np.asarray(rhs, dtype=float)
    vec = rhs.ndim == N.ndim - 1
    r = rhs[..., None] if vec else rhs
    out = s[..., :, None] * np.linalg.solve(Ns, s[..., :, None] * r)
    return out[..., 0] if vec else out


def _quad(v, cov):
    """v^T cov^{-1} v, batched."""
    return np.einsum("...i,...i->...", v, np.linalg.solve(cov, v[..., None])[..., 0])


def _sigma0(omega, R):
    if R > 0:
        return omega / R
    return np.ones_like(omega) if np.ndim(omega) else 1.0


def weighted_pinv(A, W=None):
    """Weighted pseudo inverse ``A_W^+ = (A^T W A)^{-1} A^T W`` (note 1, (1.60)/(1.64)).

    Parameters
    ----------
    A : ndarray (..., M, N), M >= N, full column rank
    W : ndarray (..., M, M), optional
        Symmetric positive definite weight matrix; the identity if omitted ((1.58), (1.62)).

    Returns
    -------
    ndarray (..., N, M)
        Fulfils ``A A^+ A = A``, ``A^+ A A^+ = A^+``, ``(W A A^+)^T = W A A^+``, ``A^+ A = I``
        ((1.65), book {eq}`ghm-eq-pinv-relations`).
    """
    A = check_finite(A, "A")
    if A.ndim < 2 or A.shape[-2] < A.shape[-1]:
        raise ShapeError(f"A must have shape (..., M, N) with M >= N, got {A.shape}")
    AtW = _mT(A) if W is None else _mT(A) @ check_covariance(W, A.shape[-2], "W")
    return solve_spd(AtW @ A, AtW, name="A^T W A")


# ----------------------------------------------------------------------------------------------
# linear models in closed form


def linear_gauss_helmert(X, Y, b, l, cov_ll=None):
    """Linear Gauss-Helmert model ``X x + Y^T y + b = 0`` in closed form.

    Minimizes ``(y - l)^T Sigma_ll^{-1} (y - l)`` subject to the linear constraints (note 1,
    (1.30); book {eq}`ghm-eq-linear-ghm`).  With the substituted observations
    ``n = Y^T l + b`` and ``Sigma_nn = Y^T Sigma_ll Y`` ((1.18)/(1.31), the latter printed with
    ``Y l`` instead of ``Y^T l``) the solution is (1.32), {eq}`ghm-eq-linear-solution`::

        x_hat = -(X^T Sigma_nn^{-1} X)^{-1} X^T Sigma_nn^{-1} n
        y_hat = l - Sigma_ll Y Sigma_nn^{-1} (X x_hat + n)

    Parameters
    ----------
    X : ndarray (..., G, U)
        Jacobian of the constraints w.r.t. the parameters (U may be 0).
    Y : ndarray (..., N, G)
        Transposed Jacobian of the constraints w.r.t. the mean observations.
    b : ndarray (..., G) or None
        Constant of the constraints (zero if None).
    l : ndarray (..., N)
        Observations; leading axes are batch axes (e.g. Monte Carlo samples).
    cov_ll : ndarray (..., N, N), optional
        Covariance of the observations; the identity if omitted (model (1.16), solution (1.19)).

    Returns
    -------
    GHMResult
        With ``cov_x = (X^T Sigma_nn^{-1} X)^{-1}``, redundancy ``R = G - U``, ``cov_y`` the
        covariance of the fitted observations
        ``Sigma_ll - Sigma_ll Y W_nn (Sigma_nn - X Sigma_xx X^T) W_nn Y^T Sigma_ll``.

    Raises
    ------
    ShapeError, CovarianceError, InsufficientDataError (R < 0), SingularMatrixError
    """
    X = check_matrices(X, (None, None), "X")
    G, U = X.shape[-2:]
    Y = check_matrices(Y, (None, G), "Y")
    N = Y.shape[-2]
    l = check_finite(l, "l")
    if l.ndim < 1 or l.shape[-1] != N:
        raise ShapeError(f"l must have shape (..., {N}) to match Y {Y.shape}, got {l.shape}")
    b = np.zeros(G) if b is None else check_finite(b, "b")
    if b.shape[-1:] != (G,):
        raise ShapeError(f"b must have shape (..., {G}), got {b.shape}")
    if cov_ll is None:
        cov_ll = np.eye(N)
    cov_ll = check_covariance(cov_ll, N, "cov_ll")
    R = G - U
    if R < 0:
        raise InsufficientDataError(f"redundancy R = G - U = {G} - {U} < 0: not enough constraints")
    if G > N + U:
        raise InsufficientDataError(
            f"G = {G} constraints exceed N + U = {N + U} unknowns (1.8): the constraints are "
            "contradictory in general")
    Yt = _mT(Y)
    SY = cov_ll @ Y                                   # (..., N, G)
    cov_nn = Yt @ SY                                  # (..., G, G)
    W_nn = solve_spd(cov_nn, name="Sigma_nn = Y^T Sigma_ll Y")
    n = (Yt @ l[..., None])[..., 0] + b               # (..., G)
    XtW = _mT(X) @ W_nn
    cov_x = solve_spd(XtW @ X, name="normal matrix X^T W_nn X")
    x = -(cov_x @ (XtW @ n[..., None]))[..., 0]
    g_hat = (X @ x[..., None])[..., 0] + n            # g(x_hat, l)
    lam = (W_nn @ g_hat[..., None])[..., 0]           # Lagrange multipliers (1.27)
    v = -(SY @ lam[..., None])[..., 0]
    y = l + v
    omega = np.einsum("...g,...g->...", g_hat, lam)   # = v^T W_ll v = g^T W_nn g
    cov_gg = cov_nn - X @ cov_x @ _mT(X)
    cov_v = SY @ W_nn @ cov_gg @ W_nn @ _mT(SY)
    cov_y = cov_ll - cov_v
    return GHMResult(x=x, cov_x=cov_x, sigma0_sq=_sigma0(omega, R), redundancy=R, y=y, v=v,
                     omega=omega, cov_y=0.5 * (cov_y + _mT(cov_y)))


def gauss_markov(A, l, cov_ll=None, b=None):
    """Linear Gauss-Markov model ``E(l) = A x + b`` (note 1, (1.42)-(1.44)).

    The special case ``X = A``, ``Y = -I`` of the Gauss-Helmert model (1.39)-(1.41), book
    {eq}`ghm-eq-gmm-solution`::

        x_hat = (A^T W_ll A)^{-1} A^T W_ll (l - b),   y_hat = A x_hat + b,   W_ll = Sigma_ll^{-1}

    Parameters
    ----------
    A : ndarray (..., N, U)
        Design matrix, full column rank.
    l : ndarray (..., N)
        Observations; leading axes are batch axes (e.g. K Monte Carlo samples with one ``A``).
    cov_ll : ndarray (..., N, N), optional
        Covariance of the observations (identity if omitted).
    b : ndarray (..., N), optional
        Constant term (zero if omitted).

    Returns
    -------
    GHMResult
        ``x``, ``cov_x = (A^T W_ll A)^{-1}``, ``sigma0_sq = v^T W_ll v / (N - U)`` (1.0 if
        N = U), ``redundancy = N - U``, fitted observations ``y`` and residuals ``v = y - l``,
        ``cov_y = A cov_x A^T``.

    Raises
    ------
    ShapeError, CovarianceError, InsufficientDataError (N < U), SingularMatrixError
    """
    A = check_matrices(A, (None, None), "A")
    N, U = A.shape[-2:]
    l = check_finite(l, "l")
    if l.ndim < 1 or l.shape[-1] != N:
        raise ShapeError(f"l must have shape (..., {N}) to match A {A.shape}, got {l.shape}")
    b = np.zeros(N) if b is None else check_finite(b, "b")
    if b.shape[-1:] != (N,):
        raise ShapeError(f"b must have shape (..., {N}), got {b.shape}")
    if cov_ll is None:
        cov_ll = np.eye(N)
    cov_ll = check_covariance(cov_ll, N, "cov_ll")
    R = N - U
    if R < 0:
        raise InsufficientDataError(f"redundancy R = N - U = {N} - {U} < 0: too few observations")
    WA = np.linalg.solve(cov_ll, A)                       # W_ll A
    cov_x = solve_spd(_mT(A) @ WA, name="normal matrix A^T W_ll A")
    x = (cov_x @ (_mT(WA) @ (l - b)[..., None]))[..., 0]
    y = (A @ x[..., None])[..., 0] + b
    v = y - l
    omega = _quad(v, np.broadcast_to(cov_ll, v.shape + (N,)))
    cov_y = A @ cov_x @ _mT(A)
    return GHMResult(x=x, cov_x=cov_x, sigma0_sq=_sigma0(omega, R), redundancy=R, y=y, v=v,
                     omega=omega, cov_y=0.5 * (cov_y + _mT(cov_y)))


def constraints_only(Y, b, l, cov_ll=None):
    """Model with constraints between the observations only, ``Y^T y + b = 0`` (X = 0).

    Note 1, (1.45)-(1.49), book {eq}`ghm-eq-constr-solution`::

        y_hat = l - Sigma_ll Y (Y^T Sigma_ll Y)^{-1} (Y^T l + b)

    ((1.47) and (1.49) print ``Y^T Sigma_ll Y^T``; the second transpose is wrong.)

    Parameters
    ----------
    Y : ndarray (..., N, G)
    b : ndarray (..., G) or None
    l : ndarray (..., N)
    cov_ll : ndarray (..., N, N), optional

    Returns
    -------
    GHMResult
        With an empty parameter vector ``x`` (shape (..., 0)), redundancy ``R = G``.
    """
    Y = check_matrices(Y, (None, None), "Y")
    G = Y.shape[-1]
    X = np.zeros(Y.shape[:-2] + (G, 0))
    return linear_gauss_helmert(X, Y, b, l, cov_ll)


def quasi_gauss_markov(X, Y, b, l, cov_ll=None):
    """Two-step solution of the linear Gauss-Helmert model via the quasi Gauss-Markov model.

    Note 1, Sect. 1.4.5, book {ref}`ghm-sec-quasi-gmm`.  Step 1: the substituted observations
    ``n = Y^T l + b`` with covariance ``Sigma_nn = Y^T Sigma_ll Y`` follow the Gauss-Markov model
    ``E(n) = -X x`` (printed as ``n = X x`` in (1.51) and solved with the wrong sign in (1.52)).
    Step 2: with ``x_hat`` fixed, the constraints-only model ``Y^T y + (X x_hat + b) = 0``
    gives the fitted observations ((1.53)-(1.56)).

    Returns
    -------
    GHMResult
        Identical (to rounding) to :func:`linear_gauss_helmert`; the redundancy is that of the
        joint model, G - U.
    """
    X = check_matrices(X, (None, None), "X")
    Y = check_matrices(Y, (None, X.shape[-2]), "Y")
    G, U = X.shape[-2:]
    N = Y.shape[-2]
    b = np.zeros(G) if b is None else check_finite(b, "b")
    l = check_finite(l, "l")
    cov_ll = np.eye(N) if cov_ll is None else check_covariance(cov_ll, N, "cov_ll")
    n = (_mT(Y) @ l[..., None])[..., 0] + b
    cov_nn = _mT(Y) @ cov_ll @ Y
    step1 = gauss_markov(-X, n, cov_nn)
    c = (X @ step1.x[..., None])[..., 0] + b
    step2 = constraints_only(Y, c, l, cov_ll)
    R = G - U
    omega = step2.omega
    # cov_y of the joint model: constraints-only part plus the propagated parameter uncertainty
    SY = cov_ll @ Y
    W_nn = solve_spd(cov_nn, name="Sigma_nn")
    cov_y = step2.cov_y + SY @ W_nn @ X @ step1.cov_x @ _mT(X) @ W_nn @ _mT(SY)
    return GHMResult(x=step1.x, cov_x=step1.cov_x, sigma0_sq=_sigma0(omega, R), redundancy=R,
                     y=step2.y, v=step2.v, omega=omega, cov_y=cov_y)


def gauss_helmert(*args, **kwargs):  # placeholder until the nonlinear estimator lands
    """Nonlinear Gauss-Helmert estimator (note 1, Algorithm 1); see below."""
    raise NotImplementedError("the nonlinear gauss_helmert estimator is not implemented yet")


_ = ConvergenceError
