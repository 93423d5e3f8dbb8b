"""Input checks shared by all modules: shapes, finiteness, covariance matrices.

Each check returns a float array and raises a :mod:`pcvnotes.errors` exception that says what was
expected, so that bad input never travels on as a silent NaN.
"""

import numpy as np

from .errors import CovarianceError, ShapeError

__all__ = ["check_finite", "check_vectors", "check_matrices", "check_covariance"]


def check_finite(a, name="array"):
    """Return ``a`` as a float array; raise :class:`ShapeError` if it holds NaN or inf."""
    arr = np.asarray(a, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} contains NaN or inf values")
    return arr


def check_vectors(x, dim, name="x"):
    """Return ``x`` as a float array of shape ``(..., dim)``.

    Raises
    ------
    ShapeError
        If the last axis does not have length ``dim`` or an entry is not finite.
    """
    arr = check_finite(x, name)
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ShapeError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    return arr


def check_matrices(a, shape, name="A"):
    """Return ``a`` as a float array ``(..., *shape)``; ``None`` in ``shape`` matches any length."""
    arr = check_finite(a, name)
    k = len(shape)
    if arr.ndim < k or any(s is not None and s != t for s, t in zip(shape, arr.shape[-k:])):
        want = ", ".join("n" if s is None else str(s) for s in shape)
        raise ShapeError(f"{name} must have shape (..., {want}), got {arr.shape}")
    return arr


def check_covariance(cov, dim=None, name="cov", semidefinite=False, rtol=1e-9):
    """Return ``cov`` as float symmetric positive (semi)definite matrices ``(..., U, U)``.

    Parameters
    ----------
    cov : array_like, shape (..., U, U)
    dim : int, optional
        Required size U.
    semidefinite : bool
        Accept singular matrices (eigenvalues >= -rtol * largest) instead of requiring Cholesky.
    rtol : float
        Relative tolerance of the symmetry check and of the semidefinite eigenvalue check.

    Raises
    ------
    ShapeError, CovarianceError
    """
    arr = check_finite(cov, name)
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2]:
        raise ShapeError(f"{name} must be square, shape (..., U, U), got {arr.shape}")
    if dim is not None and arr.shape[-1] != dim:
        raise ShapeError(f"{name} must be {dim}x{dim}, got {arr.shape[-2:]}")
    scale = np.max(np.abs(arr), axis=(-2, -1), keepdims=True)
    asym = np.abs(arr - np.swapaxes(arr, -1, -2))
    if np.any(asym > rtol * np.maximum(scale, np.finfo(float).tiny)):
        raise CovarianceError(f"{name} is not symmetric")
    if semidefinite:
        eig = np.linalg.eigvalsh(arr)
        if np.any(eig < -rtol * np.maximum(eig[..., -1:], np.finfo(float).tiny)):
            raise CovarianceError(f"{name} is not positive semidefinite (smallest eigenvalue "
                                  f"{eig.min():.3g})")
        return arr
    try:
        np.linalg.cholesky(arr)
    except np.linalg.LinAlgError:
        raise CovarianceError(f"{name} is not positive definite") from None
    return arr
