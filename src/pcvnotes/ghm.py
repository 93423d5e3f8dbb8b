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
    ArgumentTypeError,
    ConvergenceError,
    CovarianceError,
    InsufficientDataError,
    ShapeError,
    SingularMatrixError,
)
from .validation import (
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_matrices,
    check_option,
    check_positive,
)

__all__ = [
    "GHMResult",
    "gauss_markov",
    "linear_gauss_helmert",
    "constraints_only",
    "quasi_gauss_markov",
    "weighted_pinv",
    "pinv_gauss_helmert",
    "gauss_helmert",
    "solve_spd",
]

_COND_LIMIT = 1e13
_CBRT_EPS = np.finfo(float).eps ** (1 / 3)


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
    N = check_finite(N, name)
    if N.ndim < 2 or N.shape[-1] != N.shape[-2]:
        raise ShapeError(f"{name} must be square, shape (..., U, U), got {N.shape}")
    U = N.shape[-1]
    if rhs is not None:
        rhs = check_finite(rhs, "rhs")
        if rhs.ndim < 1 or (rhs.shape[-1] != U and (rhs.ndim < 2 or rhs.shape[-2] != U)):
            raise ShapeError(f"rhs must have shape (..., {U}) or (..., {U}, K) to match the "
                             f"{U}x{U} {name}, got {rhs.shape}")
        vec = rhs.shape[-1] == U and rhs.ndim == N.ndim - 1
        check_batch(**{name.split(" ")[0]: (N, 2), "rhs": (rhs, 1 if vec else 2)})
    if U == 0:
        return np.zeros(N.shape if rhs is None else np.shape(rhs))
    scale = np.max(np.abs(N), axis=(-2, -1), keepdims=True)
    if np.any(np.abs(N - _mT(N)) > 1e-9 * scale):
        raise CovarianceError(f"{name} is not symmetric")
    d = np.diagonal(N, axis1=-2, axis2=-1)
    if np.any(d <= 0):
        raise SingularMatrixError(f"{name} is singular or indefinite (a diagonal element is "
                                  f"{d.min():.3g} <= 0)")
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
    vec = rhs.ndim == N.ndim - 1 and rhs.shape[-1] == U
    r = rhs[..., None] if vec else rhs
    out = s[..., :, None] * np.linalg.solve(Ns, s[..., :, None] * r)
    return out[..., 0] if vec else out


def _quad(v, cov):
    """v^T cov^{-1} v over the batch axes of v.

    A covariance without batch axes is shared by every batch entry: it is solved once with all
    entries as right-hand sides, instead of being broadcast and factored once per entry.
    """
    if cov.ndim == 2:
        n = cov.shape[-1]
        w = np.linalg.solve(cov, v.reshape(-1, n).T).T.reshape(v.shape)
    else:
        w = np.linalg.solve(cov, v[..., None])[..., 0]
    return np.einsum("...i,...i->...", v, w)


def _sigma0(omega, R):
    if R > 0:
        return omega / R
    return np.ones_like(omega) if np.ndim(omega) else 1.0


def _check_observations(l, N, b, n_b, cov_ll, **matrices):
    """Observations (..., N), constant b (..., n_b) (0 if None), covariance (I if None).

    The batch axes of all arrays, including the model ``matrices`` (name -> array), must
    broadcast against each other.
    """
    l = check_finite(l, "l")
    if l.ndim < 1 or l.shape[-1] != N:
        raise ShapeError(f"l must have shape (..., {N}) to match the model, got {l.shape}")
    b = np.zeros(n_b) if b is None else check_finite(b, "b")
    if b.shape[-1:] != (n_b,):
        raise ShapeError(f"b must have shape (..., {n_b}), got {b.shape}")
    cov_ll = np.eye(N) if cov_ll is None else check_covariance(cov_ll, N, "cov_ll")
    check_batch(**{k: (v, 2) for k, v in matrices.items()}, l=(l, 1), b=(b, 1),
                cov_ll=(cov_ll, 2))
    return l, b, cov_ll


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
    if W is None:
        AtW = _mT(A)
    else:
        W = check_covariance(W, A.shape[-2], "W")
        check_batch(A=(A, 2), W=(W, 2))
        AtW = _mT(A) @ W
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
    l, b, cov_ll = _check_observations(l, N, b, G, cov_ll, X=X, Y=Y)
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
    l, b, cov_ll = _check_observations(l, N, b, N, cov_ll, A=A)
    R = N - U
    if R < 0:
        raise InsufficientDataError(f"redundancy R = N - U = {N} - {U} < 0: too few observations")
    WA = np.linalg.solve(cov_ll, A)                       # W_ll A
    cov_x = solve_spd(_mT(A) @ WA, name="normal matrix A^T W_ll A")
    x = (cov_x @ (_mT(WA) @ (l - b)[..., None]))[..., 0]
    y = (A @ x[..., None])[..., 0] + b
    v = y - l
    omega = _quad(v, cov_ll if cov_ll.ndim == 2 else np.broadcast_to(cov_ll, v.shape + (N,)))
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
    l, b, cov_ll = _check_observations(l, N, b, G, cov_ll, X=X, Y=Y)
    n = (_mT(Y) @ l[..., None])[..., 0] + b
    cov_nn = _mT(Y) @ cov_ll @ Y
    W_nn = solve_spd(cov_nn, name="Sigma_nn = Y^T Sigma_ll Y")
    step1 = gauss_markov(-X, n, cov_nn)
    c = (X @ step1.x[..., None])[..., 0] + b
    step2 = constraints_only(Y, c, l, cov_ll)
    R = G - U
    omega = step2.omega
    # cov_y of the joint model: constraints-only part plus the propagated parameter uncertainty
    SY = cov_ll @ Y
    cov_y = step2.cov_y + SY @ W_nn @ X @ step1.cov_x @ _mT(X) @ W_nn @ _mT(SY)
    return GHMResult(x=step1.x, cov_x=step1.cov_x, sigma0_sq=_sigma0(omega, R), redundancy=R,
                     y=step2.y, v=step2.v, omega=omega, cov_y=cov_y)


def pinv_gauss_helmert(X, Y, b, l, cov_ll=None):
    """Linear Gauss-Helmert model solved with weighted pseudo-inverses (note 1, (1.66)-(1.77)).

    ``x_hat = -X^+_{W_nn} n(l)`` and ``y_hat = l - (Y^+_{Sigma_ll})^T g(x_hat, l)`` with
    ``n = Y^T l + b``, ``W_nn = (Y^T Sigma_ll Y)^{-1}``, ``Y^+_{Sigma} = (Y^T Sigma Y)^{-1} Y^T
    Sigma`` (Table 1.1, rows 1-6; book {ref}`ghm-sec-table`).  Same result as
    :func:`linear_gauss_helmert`; ``X`` may have zero columns (constraints only) and ``Y = -I``
    gives the Gauss-Markov model.

    Returns
    -------
    GHMResult
        ``x``, ``y``, ``v``, ``cov_x = (X^T W_nn X)^{-1}``, ``sigma0_sq``, ``redundancy``
        (``cov_y`` is not computed: use :func:`linear_gauss_helmert` for it).
    """
    X = check_matrices(X, (None, None), "X")
    G, U = X.shape[-2:]
    Y = check_matrices(Y, (None, G), "Y")
    N = Y.shape[-2]
    l, b, cov_ll = _check_observations(l, N, b, G, cov_ll, X=X, Y=Y)
    R = G - U
    if R < 0:
        raise InsufficientDataError(f"redundancy R = G - U = {G} - {U} < 0: not enough constraints")
    n = (_mT(Y) @ l[..., None])[..., 0] + b
    cov_nn = _mT(Y) @ cov_ll @ Y
    W_nn = solve_spd(cov_nn, name="Sigma_nn = Y^T Sigma_ll Y")
    if U:
        Xp = weighted_pinv(X, W_nn)                               # (1.68)
        x = -(Xp @ n[..., None])[..., 0]
        cov_x = solve_spd(_mT(X) @ W_nn @ X, name="normal matrix X^T W_nn X")
    else:
        x = np.zeros(n.shape[:-1] + (0,))
        cov_x = np.zeros(X.shape[:-2] + (0, 0))
    Yp = solve_spd(cov_nn, _mT(Y) @ cov_ll, name="Y^T Sigma_ll Y")   # Y^+_Sigma (1.70)
    g_hat = (X @ x[..., None])[..., 0] + n
    v = -(_mT(Yp) @ g_hat[..., None])[..., 0]
    omega = np.einsum("...g,...g->...", g_hat, (W_nn @ g_hat[..., None])[..., 0])
    return GHMResult(x=x, cov_x=cov_x, sigma0_sq=_sigma0(omega, R), redundancy=R, y=l + v, v=v,
                     omega=omega)


# ----------------------------------------------------------------------------------------------
# nonlinear Gauss-Helmert model


def _add(a, da):
    return a + da


def _sub(y, l):
    return y - l


def _numeric_jac_x(g, update_x, x, y, U, h=1e-6):
    """Central differences of g w.r.t. the U parameter corrections (one call pair per u).

    The step is ``h`` times ``max(1, |x_u|)`` when ``x`` is a plain vector of length U (largest
    over batch axes), else ``h``.
    """
    scale = np.ones(U)
    top = np.zeros(U)
    if isinstance(x, np.ndarray) and x.ndim >= 1 and x.shape[-1] == U:
        top = np.abs(x).reshape(-1, U).max(axis=0)
        scale = np.maximum(1.0, top)
    cols = []
    for u in range(U):
        e = np.zeros(U)
        e[u] = (top[u] + h * scale[u]) - top[u]   # a step that is exact at the largest |x_u|
        diff = np.asarray(g(update_x(x, e), y)) - np.asarray(g(update_x(x, -e), y))
        cols.append(diff / (2 * e[u]))
    return np.stack(cols, axis=-1)


def _numeric_jac_y(g, update_y, x, y, e_dim, batch_group_shape, h):
    """Central differences of g_i w.r.t. the e corrections of group i, all groups at once."""
    additive = update_y is _add and np.shape(y) == batch_group_shape + (e_dim,)
    cols = []
    for k in range(e_dim):
        d = np.zeros(batch_group_shape + (e_dim,))
        hk = h[..., k] if np.ndim(h) else h
        if additive:
            # the step actually taken: y + h rounds to a neighbour of y far from the origin
            hk = (y[..., k] + hk) - y[..., k]
        d[..., k] = hk
        step = 2 * hk
        diff = np.asarray(g(x, update_y(y, d))) - np.asarray(g(x, update_y(y, -d)))
        cols.append(diff / np.asarray(step)[..., None])
    return np.stack(cols, axis=-1)


def _check_out(a, shape, what):
    a = np.asarray(a, dtype=float)
    if a.shape != shape:
        try:
            a = np.broadcast_to(a, shape)
        except ValueError:
            raise ShapeError(f"{what} returned shape {a.shape}, expected {shape}") from None
    # one sum is finite unless an entry is NaN or inf (or the sum overflows): a cheap first test
    if not np.isfinite(np.sum(a)) and not np.all(np.isfinite(a)):
        raise ConvergenceError(f"{what} returned NaN or inf (the iteration diverged, or the "
                               "approximate values are outside the domain of the model)")
    return a


def gauss_helmert(g, l, cov_ll, x0, *, jac_x=None, jac_y=None, update_x=None, update_y=None,
                  residual=None, grouped=None, y0=None, tol=1e-8, maxiter=50, sigma_x=None,
                  linearize_at="fitted", raise_on_failure=True, keep_history=False, dof_x=None):
    """Nonlinear Gauss-Helmert estimator (note 1, Sect. 1.5, Algorithm 1).

    Finds parameters ``x`` and mean observations ``y`` minimizing ``v^T Sigma_ll^{-1} v`` with
    ``v = u_y^{-1}(y, l)`` subject to ``g(x, y) = 0``, by iterating the linear substitute problem
    (1.97)/(1.98) (book {eq}`ghm-eq-substitute`):

    (a) Jacobians ``X = dg/d(dx)`` and ``Y^T = dg/d(dy)`` at the current ``(x^a, y^a)`` (1.96);
    (b) contradictions ``c_g = -g(x^a, y^a) + Y^T v^a``, i.e. ``-g(x^a, l)`` linearized at
        ``y^a`` (the note's (1.99)/(1.111) ``c_g = -g(x^a, l)`` holds only to first order), and
        ``W_gg = (Y^T Sigma_ll Y)^{-1}``;
    (c) normal equations ``N dx = m``, ``N = sum_i X_i^T W_gg,i X_i``, ``m = sum_i X_i^T W_gg,i
        c_g,i`` assembled from the group contributions (1.100)/(1.118);
    (d) ``x^a := u_x(x^a, dx)`` (1.101);
    (e) ``dy = Sigma_ll Y W_gg (c_g - X dx) - v^a`` (1.103)/(1.129);
    (f) ``y^a := u_y(y^a, dy)`` (1.104),

    until ``max_u |dx_u| / sigma_u < tol`` and ``max_n |dy_n| / sigma_ln < tol`` (or ``maxiter``).
    Where the observations are far larger than their standard deviations, corrections cannot
    fall below the rounding of the data: the threshold is then raised to the rounding floor
    ``64 eps max|l| / min sigma_l`` of each problem (additive observations only).
    Then ``cov_x = N^{-1}`` at the estimate (the Cramér-Rao bound (1.136)), ``sigma0_sq =
    Omega / (G - U)`` (1.135).

    Parameters
    ----------
    g : callable ``g(x, y)``, or a tuple ``(g, jac_x, jac_y)``
        Constraints. Grouped model: ``y`` has shape (..., I, d) and ``g`` returns (..., I, c),
        group i depending on ``y[..., i, :]`` only. Dense model: ``y`` (..., N), ``g`` returns
        (..., G).  The tuple form accepts the output of
        :func:`pcvnotes.symbolic.lambdify_jacobians` (no batch axes B there).
    l : ndarray (..., I, d) (grouped) or (..., N) (dense)
        Observations; optional leading batch axes B (e.g. Monte Carlo samples) are solved
        simultaneously, without a Python loop over samples or groups.
    cov_ll : ndarray
        Covariance of the observation corrections (e per group, e = d unless the observations
        are redundantly represented): grouped model (e, e) shared by all groups, (..., I, e, e)
        block-diagonal, or dense (..., I e, I e) (recognized by its size exceeding d; for a dense
        covariance of redundantly represented observations with I e <= d use the dense model);
        dense model (..., N, N).
    x0 : ndarray (..., U) or object
        Approximate parameters, in any representation ``update_x`` understands.
    jac_x, jac_y : callable ``f(x, y)``, optional
        ``X = dg/d(dx)``: (..., I, c, U) grouped, (..., G, U) dense; ``Y^T = dg/d(dy)``:
        (..., I, c, e) grouped, (..., G, e_total) dense.  Derivatives are w.r.t. the minimal
        corrections used by ``update_x``/``update_y``.  If omitted, central differences through
        the update functions are used (U resp. e pairs of calls of ``g``; give ``dof_x`` = U if
        ``x`` is redundantly represented).
    update_x : callable ``u_x(x, dx)``, optional
        Parameter update (1.78), e.g. a rotation ``R(dr) R^a`` (1.84); default ``x + dx``.
    update_y : callable ``u_y(y, dy)``, optional
        Update of the mean observations (1.79) with dy of shape (..., I, e); default ``y + dy``.
    residual : callable ``u_y^{-1}(y, l)``, optional
        Residuals ``v`` of shape (..., I, e) (1.90), e.g. ``vee(log(R_y R_l^T))`` for a rotation
        observed as ``R_l = R(r) R_y`` (1.92); default ``y - l``.
    grouped : bool, optional
        Grouped model; default: True if ``l.ndim >= 2``. Pass False for a batched dense model.
    y0 : ndarray, optional
        Initial mean observations (default ``l``, Algorithm 1 line 3).
    tol : float
        Threshold ``T_x`` on corrections relative to their standard deviations (Alg. 1, line 12).
    maxiter : int
    sigma_x : ndarray (U,), optional
        Standard deviations for the convergence criterion; default ``sqrt(diag(N^{-1}))`` of the
        current iteration.
    linearize_at : {"fitted", "observed"}
        "observed" skips steps (e)-(f): Jacobians at ``(x^a, l)``, ``y`` fitted once at the end
        (the approximation of the note's remark after (1.109); biased for large noise).
    raise_on_failure : bool
        Raise :class:`ConvergenceError` (with the partial result as ``.result``) if the threshold
        is not met within ``maxiter``; otherwise return with ``converged`` False.
    keep_history : bool
        Store corrections and iterates per iteration in ``result.history``.
    dof_x : int, optional
        Number U of parameter corrections, needed only for numeric ``jac_x`` with a redundant
        representation of ``x`` (default: ``x.shape[-1]``).

    Returns
    -------
    GHMResult
        ``x``, ``cov_x`` (..., U, U), ``sigma0_sq`` (...), ``redundancy`` R = G - U, ``y`` fitted
        observations, ``v`` residuals (..., I, e), ``omega`` = v^T W v, ``omega_g`` = c_g^T W_gg
        c_g, ``constraint_residual`` = ``max |g(x, y)|``, ``iterations``, ``converged`` (...).

    Raises
    ------
    ShapeError, CovarianceError
        Inconsistent shapes, a covariance that is not symmetric positive definite.
    InsufficientDataError
        R = G - U < 0 (Algorithm 1, line 2).
    SingularMatrixError
        ``Y^T Sigma_ll Y`` or the normal matrix is singular (Algorithm 1, line 7).
    ConvergenceError
        No convergence within ``maxiter`` (if ``raise_on_failure``), or the iteration produced
        non-finite values.
    """
    if isinstance(g, (tuple, list)):
        if len(g) != 3:
            raise ShapeError("g must be a callable or a tuple (g, jac_x, jac_y)")
        g, jx, jy = g
        jac_x = jac_x if jac_x is not None else jx
        jac_y = jac_y if jac_y is not None else jy
    if not callable(g):
        raise ArgumentTypeError(f"g must be callable, got {type(g).__name__}")
    for name, f in (("jac_x", jac_x), ("jac_y", jac_y), ("update_x", update_x),
                    ("update_y", update_y), ("residual", residual)):
        if f is not None and not callable(f):
            raise ArgumentTypeError(f"{name} must be callable or None, got {type(f).__name__}")
    check_option(linearize_at, ("fitted", "observed"), "linearize_at")
    tol = check_positive(tol, "tol")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    if dof_x is not None:
        dof_x = check_integer(dof_x, "dof_x", minimum=0)
    if sigma_x is not None:
        sigma_x = check_positive(sigma_x, "sigma_x")
    if isinstance(x0, (np.ndarray, list, tuple, int, float, np.number)):
        x0 = check_finite(x0, "x0")
    l_in = check_finite(l, "l")
    if grouped is None:
        grouped = l_in.ndim >= 2
    additive_y = update_y is None and residual is None
    ux = update_x or _add
    uy = update_y or _add
    res_fn = residual or _sub

    # --- bring the dense model into the grouped form with one group --------------------------
    if not grouped:
        if l_in.ndim < 1:
            raise ShapeError(f"l must have shape (..., N), got {l_in.shape}")
        l_g = l_in[..., None, :]

        def G_(x, y, f=g):
            return np.asarray(f(x, y[..., 0, :]))[..., None, :]

        def wrap1(f):
            return None if f is None else (lambda x, y: np.asarray(f(x, y[..., 0, :]))[..., None,
                                                                                        :, :])

        g_, jx_, jy_ = G_, wrap1(jac_x), wrap1(jac_y)
        def uy_(y, dy):
            return np.asarray(uy(y[..., 0, :], dy[..., 0, :]))[..., None, :]

        def res_(y, ll):
            return np.asarray(res_fn(y[..., 0, :], ll[..., 0, :]))[..., None, :]

        cov = check_covariance(cov_ll, None, "cov_ll")
        if additive_y and cov.shape[-1] != l_in.shape[-1]:
            raise ShapeError(f"cov_ll of size {cov.shape[-1]} does not match l of length "
                             f"{l_in.shape[-1]} (observations updated additively)")
        _batch_of_x(x0, l_in.shape[:-1], cov)
        cov = cov[..., None, :, :]
        y0_ = None if y0 is None else np.asarray(y0, dtype=float)[..., None, :]
        out = _ghm_grouped(g_, jx_, jy_, ux, uy_, res_, l_g, cov, x0, y0_, tol, maxiter, sigma_x,
                           linearize_at, keep_history, dof_x)
        out.y = out.y[..., 0, :]
        out.v = out.v[..., 0, :]
        for h in out.history:
            h["dy"] = h["dy"][..., 0, :]
            h["y"] = h["y"][..., 0, :]
        return _finish(out, raise_on_failure)

    if l_in.ndim < 2:
        raise ShapeError(f"grouped l must have shape (..., I, d), got {l_in.shape}")
    I = l_in.shape[-2]
    if I == 0:
        raise InsufficientDataError(f"l has no observation groups, shape {l_in.shape}")
    cov = check_covariance(cov_ll, None, "cov_ll")
    e = cov.shape[-1]
    if additive_y and e not in (l_in.shape[-1], I * l_in.shape[-1]):
        raise ShapeError(f"cov_ll of size {e} matches neither the {l_in.shape[-1]} observations "
                         f"of a group nor the {I * l_in.shape[-1]} of all groups (observations "
                         "updated additively)")
    if cov.ndim > 2 and not (I > 1 and e > l_in.shape[-1]):
        check_batch(l=(l_in, 1), cov_ll=(cov, 2))
    _batch_of_x(x0, l_in.shape[:-2], cov)
    # a covariance larger than one group's observation vector is the dense (..., I e, I e) one
    # (corrections never have more elements than the stored observations of a group)
    if I > 1 and e > l_in.shape[-1]:
        if e % I:
            raise ShapeError(f"dense cov_ll of size {e} is not a multiple of I = {I} groups")
        # full covariance over all groups: one group of I*c constraints, block-diagonal Y^T
        eg = e // I
        B = l_in.shape[:-2]
        d = l_in.shape[-1]

        def split(y):
            return y.reshape(y.shape[:-2] + (I, d))

        def g_(x, y, f=g):
            a = np.asarray(f(x, split(y)))
            return a.reshape(a.shape[:-2] + (1, -1))

        jx_ = None if jac_x is None else (
            lambda x, y: (lambda a: a.reshape(a.shape[:-3] + (1, -1, a.shape[-1])))(
                np.asarray(jac_x(x, split(y)))))

        def jy_(x, y):
            if jac_y is None:
                return None
            a = np.asarray(jac_y(x, split(y)))                     # (..., I, c, eg)
            c = a.shape[-2]
            eye = np.eye(I)
            big = np.einsum("...icf,ij->...icjf", a, eye)
            return big.reshape(a.shape[:-3] + (1, I * c, I * eg))

        def uy_(y, dy):
            return np.asarray(uy(split(y), dy.reshape(dy.shape[:-2] + (I, eg)))).reshape(
                y.shape)

        def res_(y, ll):
            r = np.asarray(res_fn(split(y), split(ll)))
            return r.reshape(r.shape[:-2] + (1, I * eg))

        l_g = l_in.reshape(B + (1, I * d))
        y0_ = None if y0 is None else np.asarray(y0, dtype=float).reshape(B + (1, I * d))
        out = _ghm_grouped(g_, jx_, jy_ if jac_y is not None else None, ux, uy_, res_, l_g,
                           cov[..., None, :, :], x0, y0_, tol, maxiter, sigma_x, linearize_at,
                           keep_history, dof_x)
        out.y = split(out.y)
        out.v = out.v.reshape(out.v.shape[:-2] + (I, eg))
        for h in out.history:
            h["dy"] = h["dy"].reshape(h["dy"].shape[:-2] + (I, eg))
            h["y"] = split(h["y"])
        return _finish(out, raise_on_failure)

    if cov.ndim == 2:
        cov = cov[None]
    out = _ghm_grouped(g, jac_x, jac_y, ux, uy, res_fn, l_in, cov, x0, y0, tol, maxiter,
                       sigma_x, linearize_at, keep_history, dof_x)
    return _finish(out, raise_on_failure)


def _batch_of_x(x0, batch, cov):
    """Refuse approximate values whose batch axes do not broadcast against those of l.

    ``x0`` is a vector (..., U) or a matrix representation (..., m, n) such as a rotation; it
    is refused only if neither reading of its batch axes broadcasts.
    """
    if not isinstance(x0, np.ndarray) or x0.ndim < 2:
        return
    if not (_broadcasts(batch, x0.shape[:-1]) or _broadcasts(batch, x0.shape[:-2])):
        check_batch(l=(np.empty(batch), 0), x0=(x0, 1))


def _broadcasts(a, b):
    try:
        np.broadcast_shapes(a, b)
    except ValueError:
        return False
    return True


def _evaluate_first(g, x, y):
    """g at the approximate values; a failure there is a mismatch of the inputs and the model."""
    try:
        return np.asarray(g(x, y), dtype=float)
    except (IndexError, ValueError, TypeError) as err:
        raise ShapeError(f"g could not be evaluated at the approximate values x0 and the "
                         f"observations ({type(err).__name__}: {err}); check their shapes") \
            from err


def _finish(out, raise_on_failure):
    if raise_on_failure and not np.all(out.converged):
        n_bad = int(np.size(out.converged) - np.count_nonzero(out.converged))
        err = ConvergenceError(
            f"Gauss-Helmert iteration did not converge within {out.iterations} iterations "
            f"({n_bad} of {np.size(out.converged)} problems); pass raise_on_failure=False to "
            "get the last iterate")
        err.result = out
        raise err
    return out


def _last_iterate(last, l, cov, cov2, shared, B, I, e, R, it, res_fn, omega_g):
    """The last iterate at which the model was finite, as an unconverged GHMResult."""
    x, y, v, gv, lin, Ninv = last
    omega = np.sum(_quad(v, cov2 if shared else np.broadcast_to(cov, B + (I, e, e))), axis=-1)
    return GHMResult(x=x, cov_x=Ninv, sigma0_sq=_sigma0(omega, R), redundancy=R, y=y, v=v,
                     omega=omega, iterations=it, converged=np.zeros(B, dtype=bool) if B else False,
                     omega_g=omega_g(lin), constraint_residual=np.max(np.abs(gv), axis=(-2, -1)),
                     history=[])


def _dot(a, b):
    """Sum over the last axis of a * b; term by term for short axes (a reduction over an axis
    of length 2 or 3 costs ten times the products)."""
    n = a.shape[-1]
    if n > 4:
        return np.einsum("...i,...i->...", a, b)
    out = a[..., 0] * b[..., 0]
    for j in range(1, n):
        out += a[..., j] * b[..., j]
    return out


def _group_weights(S_gg):
    """Inverses of the covariances ``Y_i^T Sigma_ll Y_i`` of the constraint groups (..., I, c, c).

    Scale-free refusal of singular groups: a variance of a constraint below ``1 / MAX_CONDITION
    ** 2`` of the largest one over all groups (a constraint that does not depend on the
    observations), or an equilibrated group matrix with condition above ``MAX_CONDITION``.
    """
    d = np.diagonal(S_gg, axis1=-2, axis2=-1)
    top = np.max(d, initial=0.0)
    if not top > 0 or np.any(d <= top / _COND_LIMIT**2):
        raise SingularMatrixError(
            "Sigma_gg = Y^T Sigma_ll Y is singular for some group: a constraint does not depend "
            "on the observations (check jac_y, or the approximate values)")
    if S_gg.shape[-1] == 1:
        return 1.0 / S_gg
    s = 1.0 / np.sqrt(d)
    if S_gg.shape[-1] in (2, 3):
        return _small_spd_inverse(S_gg, s)
    try:
        L = np.linalg.cholesky(S_gg * s[..., :, None] * s[..., None, :])
    except np.linalg.LinAlgError:
        L = None
    if L is None or np.any(np.diagonal(L, axis1=-2, axis2=-1) ** 2 * _COND_LIMIT < 1):
        raise SingularMatrixError(
            "Sigma_gg = Y^T Sigma_ll Y is singular for some group: the constraints of the group "
            "do not depend on the observations independently (check jac_y)")
    return np.linalg.inv(S_gg)


def _small_spd_inverse(S, s):
    """Inverses of 2x2 or 3x3 SPD matrices (..., c, c) elementwise (no LAPACK call per matrix).

    ``s = diag(S)^-1/2``. The equilibrated matrix ``C = D S D`` must have Cholesky pivots (the
    ratios of its leading principal minors) above ``1 / MAX_CONDITION``, the same criterion as
    the batched Cholesky test; its inverse is the adjugate over the determinant, and
    ``S^-1 = D C^-1 D``.
    """
    c = S.shape[-1]
    C = S * s[..., :, None] * s[..., None, :]
    if c == 2:
        r = C[..., 0, 1]
        det = 1.0 - r * r
        pivots = det
        adj = np.stack([np.stack([np.ones_like(r), -r], -1),
                        np.stack([-r, np.ones_like(r)], -1)], -2)
    else:
        a, b, e = C[..., 0, 1], C[..., 0, 2], C[..., 1, 2]
        p2 = 1.0 - a * a
        det = 1.0 + 2.0 * a * b * e - a * a - b * b - e * e
        with np.errstate(divide="ignore", invalid="ignore"):
            pivots = np.minimum(p2, det / np.where(p2 > 0, p2, 1.0))
        adj = np.stack([np.stack([1.0 - e * e, b * e - a, a * e - b], -1),
                        np.stack([b * e - a, 1.0 - b * b, a * b - e], -1),
                        np.stack([a * e - b, a * b - e, p2], -1)], -2)
    if np.any(~(pivots * _COND_LIMIT >= 1)):
        raise SingularMatrixError(
            "Sigma_gg = Y^T Sigma_ll Y is singular for some group: the constraints of the group "
            "do not depend on the observations independently (check jac_y)")
    return adj / det[..., None, None] * s[..., :, None] * s[..., None, :]


def _ghm_grouped(g, jac_x, jac_y, ux, uy, res_fn, l, cov, x, y0, tol, maxiter, sigma_x,
                 linearize_at, keep_history, dof_x=None):
    """Core iteration on grouped arrays: l (..., I, d), cov broadcastable to (..., I, e, e)."""
    B = l.shape[:-2]
    I = l.shape[-2]
    e = cov.shape[-1]
    sig_l = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))        # (..., I, e)
    y = l.copy() if y0 is None else np.array(y0, dtype=float)
    fitted = linearize_at == "fitted"

    def evaluate(x, y, first=False):
        gv = _evaluate_first(g, x, y) if first else np.asarray(g(x, y), dtype=float)
        if gv.ndim < 2 or gv.shape[-2] != I:
            raise ShapeError(f"g must return shape (..., {I}, c), got {gv.shape}")
        c = gv.shape[-1]
        gv = _check_out(gv, B + (I, c), "g")
        if jac_x is not None:
            A = np.asarray(jac_x(x, y), dtype=float)
        else:
            U0 = dof_x
            if U0 is None:
                if not isinstance(x, np.ndarray) or x.ndim < 1:
                    raise ShapeError("numeric jac_x needs x as an array (..., U) or dof_x")
                U0 = x.shape[-1]
            A = _numeric_jac_x(g, ux, x, y, U0)
        if A.ndim < 3:
            raise ShapeError(f"jac_x must return shape (..., {I}, {c}, U), got {A.shape}")
        A = _check_out(A, B + (I, c, A.shape[-1]), "jac_x")
        if jac_y is not None:
            Bt = _check_out(jac_y(x, y), B + (I, c, e), "jac_y")
        else:
            Bt = _check_out(_numeric_jac_y(g, uy, x, y, e, B + (I,), y_step(y)),
                            B + (I, c, e), "numeric jac_y")
        return gv, A, Bt

    def y_step(y):
        """Central-difference steps for the observations: eps^(1/3) of their magnitude balances
        truncation against the rounding of g (a step of a fraction of sigma drowns the
        difference in rounding once sigma is far below |y|); a multiple of sigma where the
        observations are updated other than by addition (|y| then has no meaning)."""
        sig = np.broadcast_to(sig_l, B + (I, e))
        if uy is _add and np.shape(y) == B + (I, e):
            return _CBRT_EPS * np.maximum(np.abs(y), sig)
        return 1e-4 * sig

    # a covariance shared by all groups (and batch entries) multiplies as one BLAS product
    shared = all(n == 1 for n in cov.shape[:-2])
    cov2 = cov.reshape(e, e) if shared else None

    diag = shared and not np.any(cov2 - np.diag(np.diagonal(cov2)))

    def cov_times(v):
        """Sigma_ll v for v (..., I, e), group by group (elementwise for a shared covariance:
        a matrix product with an inner dimension of 2 or 3 does not reach BLAS speed)."""
        if diag:
            return v * np.diagonal(cov2)
        if shared:
            out = v[..., :1] * cov2[0]
            for j in range(1, e):
                out += v[..., j:j + 1] * cov2[j]                     # cov2 is symmetric
            return out
        return (cov @ v[..., None])[..., 0]

    def normal(gv, A, Bt, va):
        """Contradictions, group weights, normal matrix and right-hand side (steps b-c)."""
        if Bt.shape[-2] == 1:
            # one constraint per group: the weights are scalars, N one product (..., U, I) (I, U)
            b, a = Bt[..., 0, :], A[..., 0, :]
            cg = -gv[..., 0] + _dot(b, va)                            # (..., I)
            Sb = cov_times(b)                                         # Sigma_ll Y_i
            w = _group_weights(_dot(b, Sb)[..., None, None])[..., 0, 0]
            aw = _mT(a * w[..., None])                                # (..., U, I)
            Nm = aw @ a
            m = (aw @ cg[..., None])[..., 0]
            return (cg, w, Sb), Nm, m
        cg = -gv + (Bt @ va[..., None])[..., 0]
        S_gg = Bt @ cov @ _mT(Bt)
        W = _group_weights(S_gg)
        AtW = _mT(A) @ W                                          # (..., I, U, c)
        Nm = np.sum(AtW @ A, axis=-3)
        m = np.sum((AtW @ cg[..., None])[..., 0], axis=-2)
        return (cg, W, None), Nm, m

    def fit(lin, A, Bt, dx):
        """Corrections v = Sigma_ll Y W_gg (c_g - X dx) of the observations (step e)."""
        cg, W, Sb = lin
        if Sb is not None:
            k = W * (cg - (A[..., 0, :] @ dx[..., None])[..., 0])
            return Sb * k[..., None]
        k = (W @ (cg - (A @ dx[..., None, :, None])[..., 0])[..., None])[..., 0]
        return cov_times((_mT(Bt) @ k[..., None])[..., 0])

    def omega_g(lin):
        cg, W, Sb = lin
        if Sb is not None:
            return np.sum(W * cg**2, axis=-1)
        return np.einsum("...ic,...icd,...id->...", cg, W, cg)

    gv, A, Bt = evaluate(x, y, first=True)
    c = gv.shape[-1]
    U = A.shape[-1]
    G = I * c
    R = G - U
    if R < 0:
        raise InsufficientDataError(f"redundancy R = G - U = {G} - {U} < 0: not enough "
                                    "constraints (Algorithm 1, line 2)")
    if G > U + I * e:
        raise InsufficientDataError(
            f"G = {G} constraints exceed U + N = {U} + {I * e} unknowns (1.8): the constraints "
            "are contradictory in general")
    history = []
    converged = np.zeros(B, dtype=bool)
    # corrections in units of sigma cannot fall below the rounding of the observations
    threshold = tol
    if uy is _add:
        floor = (64 * np.finfo(float).eps * np.max(np.abs(l), axis=(-2, -1))
                 / np.min(np.broadcast_to(sig_l, B + (I, e)), axis=(-2, -1)))
        threshold = np.maximum(tol, floor)
    it = 0
    dx = np.zeros(B + (U,))
    while it < maxiter:
        va = res_fn(y, l) if fitted else np.zeros(B + (I, e))
        va = _check_out(va, B + (I, e), "residual")
        lin, Nm, m = normal(gv, A, Bt, va)
        Ninv = solve_spd(Nm, name="normal matrix N = X^T W_gg X")
        dx = (Ninv @ m[..., None])[..., 0]
        last = (x, y, va, gv, lin, Ninv)
        if not np.all(np.isfinite(dx)):
            raise ConvergenceError("non-finite parameter corrections: the iteration diverged")
        x = ux(x, dx)
        it += 1
        sx = np.sqrt(np.diagonal(Ninv, axis1=-2, axis2=-1)) if sigma_x is None else sigma_x
        crit = np.max(np.abs(dx) / sx, axis=-1, initial=0.0)
        if fitted:
            dy = fit(lin, A, Bt, dx) - va
            y = uy(y, dy)
            if sig_l.ndim == 2 and sig_l.shape[0] == 1:       # one sigma per coordinate
                crit_y = np.max(np.max(np.abs(dy), axis=-2) / sig_l[0], axis=-1)
            else:
                crit_y = np.max(np.abs(dy) / sig_l, axis=(-2, -1))
            crit = np.maximum(crit, crit_y)
        else:
            dy = np.zeros(B + (I, e))
        if keep_history:
            history.append({"dx": np.copy(dx), "dy": np.copy(dy),
                            "x": x.copy() if hasattr(x, "copy") else x, "y": np.copy(y)})
        converged = np.asarray(crit < threshold)
        try:
            gv, A, Bt = evaluate(x, y)
        except ConvergenceError as err:
            raise ConvergenceError(f"{err}, at iteration {it}; .result holds the iterate before",
                                   result=_last_iterate(last, l, cov, cov2, shared, B, I, e, R,
                                                        it - 1, res_fn, omega_g)) from None
        if np.all(converged):
            break

    # --- final estimates and evaluation (Sect. 1.5.2.3) ---------------------------------------
    if not fitted:
        # fit the observations once with the Jacobians at (x_hat, l)
        lin, Nm, m = normal(gv, A, Bt, np.zeros(B + (I, e)))
        y = uy(l, fit(lin, A, Bt, np.zeros(B + (U,))))
        gv_y = np.asarray(g(x, y), dtype=float)
    else:
        gv_y = gv
    v = _check_out(res_fn(y, l), B + (I, e), "residual")
    if fitted:
        lin, Nm, m = normal(gv, A, Bt, v)
    cov_x = solve_spd(Nm, name="normal matrix N = X^T W_gg X")
    omega = np.sum(_quad(v, cov2 if shared else np.broadcast_to(cov, B + (I, e, e))), axis=-1)
    return GHMResult(x=x, cov_x=cov_x, sigma0_sq=_sigma0(omega, R), redundancy=R, y=y, v=v,
                     omega=omega, iterations=it, converged=converged if B else bool(converged),
                     omega_g=omega_g(lin), constraint_residual=np.max(np.abs(gv_y), axis=(-2, -1)),
                     history=history)
