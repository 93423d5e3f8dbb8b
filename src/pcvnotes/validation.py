"""Input checks shared by all modules: types, shapes, finiteness, covariances, rotations, counts,
and scale-free tests of degenerate point configurations.

Each public function of the package validates its arguments once, at entry, with these checks.
Each check returns the argument as a float array (or a Python scalar) and raises a
:mod:`pcvnotes.errors` exception whose message names the argument and says what was expected,
so that bad input never travels on as a silent NaN or a wrong answer.

Degeneracy criteria are *scale-free*: they compare singular values or pivots with each other,
never with an absolute threshold in units of length, so a configuration is judged the same in
millimetres and in kilometres, and wherever the origin is.
"""

import numbers

import numpy as np

from .errors import (
    ArgumentTypeError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    NonFiniteError,
    NotARotationError,
    ShapeError,
)

__all__ = [
    "check_finite",
    "check_vectors",
    "check_matrices",
    "check_covariance",
    "check_rotation",
    "check_motion",
    "check_positive",
    "check_integer",
    "check_probability",
    "check_option",
    "check_rng",
    "check_batch",
    "check_point_configuration",
    "MAX_CONDITION",
]

#: Largest condition accepted for a matrix that is inverted or factored: beyond it, fewer than
#: about three significant digits survive in double precision.
MAX_CONDITION = 1e13

_TINY = np.finfo(float).tiny
_CHUNK = 4096  # matrices per block of the batched Cholesky test: the block stays in the cache


def check_finite(a, name="array"):
    """Return ``a`` as a float array.

    Raises
    ------
    ArgumentTypeError
        If ``a`` is complex, strings, objects or anything else that is not real numbers.
    NonFiniteError
        If an entry is NaN or inf.
    """
    if isinstance(a, np.ndarray) and a.dtype == float:
        arr = a
    else:
        raw = a if isinstance(a, np.ndarray) else _asarray(a, name)
        if np.iscomplexobj(raw):
            raise ArgumentTypeError(f"{name} must be real, got complex values")
        if raw.dtype.kind not in "biuf":
            raise ArgumentTypeError(f"{name} must be an array of real numbers, got dtype "
                                    f"{raw.dtype}")
        arr = raw.astype(float, copy=False)
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise NonFiniteError(f"{name} contains NaN or inf ({bad} of {arr.size} entries)")
    return arr


def _asarray(a, name):
    try:
        return np.asarray(a)
    except (ValueError, TypeError) as err:  # ragged nested lists
        raise ShapeError(f"{name} is not a rectangular array: {err}") from None


def check_vectors(x, dim, name="x", min_count=None):
    """Return ``x`` as a float array of shape ``(..., dim)``.

    Parameters
    ----------
    min_count : int, optional
        Require ``x`` to be (N, dim) with at least ``min_count`` rows (a set of points).

    Raises
    ------
    ShapeError
        If the last axis does not have length ``dim``.
    InsufficientDataError
        If fewer than ``min_count`` vectors are given.
    """
    arr = check_finite(x, name)
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ShapeError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    if min_count is not None:
        if arr.ndim < 2:
            raise ShapeError(f"{name} must have shape (..., N, {dim}), got {arr.shape}")
        if arr.shape[-2] < min_count:
            raise InsufficientDataError(f"{name} needs at least {min_count} vectors, got "
                                        f"{arr.shape[-2]}")
    return arr


def check_matrices(a, shape, name="A"):
    """Return ``a`` as a float array ``(..., *shape)``; ``None`` in ``shape`` matches any length."""
    arr = check_finite(a, name)
    k = len(shape)
    if arr.ndim < k or any(s is not None and s != t for s, t in zip(shape, arr.shape[-k:])):
        want = ", ".join("n" if s is None else str(s) for s in shape)
        raise ShapeError(f"{name} must have shape (..., {want}), got {arr.shape}")
    return arr


def check_covariance(cov, dim=None, name="cov", semidefinite=False, rtol=1e-9,
                     max_condition=MAX_CONDITION):
    """Return ``cov`` as float symmetric positive (semi)definite matrices ``(..., U, U)``.

    Symmetry is checked relative to the largest entry. Definiteness is checked on the
    correlation matrix ``D^-1/2 cov D^-1/2`` (``D`` the diagonal), which makes the check
    independent of the units of the variables: its Cholesky pivots are the fractions of each
    variable's variance not explained by the preceding ones, and a pivot below
    ``1 / max_condition`` means the matrix is numerically singular.

    Parameters
    ----------
    cov : array_like, shape (..., U, U)
    dim : int, optional
        Required size U.
    semidefinite : bool
        Accept singular matrices (eigenvalues >= -rtol * largest) instead of requiring a
        well-conditioned positive definite matrix.
    rtol : float
        Relative tolerance of the symmetry check and of the semidefinite eigenvalue check.
    max_condition : float
        Bound on the inverse of the smallest relative pivot (definite case).

    Raises
    ------
    ShapeError, ArgumentTypeError, NonFiniteError, CovarianceError
    """
    arr = check_finite(cov, name)
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2]:
        raise ShapeError(f"{name} must be square, shape (..., U, U), got {arr.shape}")
    if dim is not None and arr.shape[-1] != dim:
        raise ShapeError(f"{name} must be {dim}x{dim}, got {arr.shape[-2:]}")
    if arr.shape[-1] == 0:
        raise ShapeError(f"{name} is empty, shape {arr.shape}")
    scale = np.max(np.abs(arr), axis=(-2, -1), keepdims=True)
    asym = np.abs(arr - np.swapaxes(arr, -1, -2))
    if np.any(asym > rtol * np.maximum(scale, _TINY)):
        raise CovarianceError(f"{name} is not symmetric (largest asymmetry "
                              f"{np.max(asym / np.maximum(scale, _TINY)):.2g} of its largest "
                              "entry)")
    if semidefinite:
        flat = arr.reshape((-1,) + arr.shape[-2:])
        if all(np.all(_cholesky_soa_ok(np.moveaxis(flat[k:k + _CHUNK], 0, -1).copy()))
               for k in range(0, flat.shape[0], _CHUNK)):
            return arr  # certainly semidefinite within the tolerance below (see _cholesky_soa_ok)
        eig = np.linalg.eigvalsh(arr)
        if np.any(eig < -rtol * np.maximum(eig[..., -1:], _TINY)):
            raise CovarianceError(f"{name} is not positive semidefinite (smallest eigenvalue "
                                  f"{eig.min():.3g}, largest {eig.max():.3g})")
        return arr
    d = np.diagonal(arr, axis1=-2, axis2=-1)
    if np.any(d <= 0):
        raise CovarianceError(f"{name} is not positive definite (a variance is "
                              f"{d.min():.3g})")
    s = 1.0 / np.sqrt(d)
    corr = arr * s[..., :, None] * s[..., None, :]
    try:
        L = np.linalg.cholesky(corr)
    except np.linalg.LinAlgError:
        raise CovarianceError(f"{name} is not positive definite") from None
    pivot = np.min(np.diagonal(L, axis1=-2, axis2=-1), axis=-1) ** 2
    if np.any(pivot * max_condition < 1):
        raise CovarianceError(
            f"{name} is numerically singular: a variable is a linear combination of the others "
            f"up to a fraction {np.min(pivot):.2g} of its variance (bound 1/{max_condition:.0e})")
    return arr


def check_rotation(R, name="R", atol=1e-8):
    """Return ``R`` as a float array (..., 3, 3).

    Raises
    ------
    NotARotationError
        Unless ``R^T R = I`` to within ``atol`` (entrywise) and ``det R = +1``.
    """
    R = check_matrices(R, (3, 3), name)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1), initial=0.0)
    # the determinant as a triple product: a batched np.linalg.det costs ten times this test
    det = np.einsum("...i,...i->...", R[..., 0, :], np.cross(R[..., 1, :], R[..., 2, :]))
    if np.any(err > atol) or np.any(det < 0):
        raise NotARotationError(
            f"{name} is not a rotation matrix (max |R^T R - I| = {np.max(err, initial=0):.2e}, "
            f"det = {np.min(det, initial=1):.3f}; expected orthonormal with det +1)")
    return R


def check_motion(M, name="M", atol=1e-8):
    """Return ``M`` as a float array (..., 4, 4): a rigid motion ``[[R, t], [0, 1]]``.

    Raises
    ------
    NotARotationError
        If the last row is not ``(0, 0, 0, 1)`` or the upper-left block is not a rotation.
    """
    M = check_matrices(M, (4, 4), name)
    last = M[..., 3, :]
    if np.any(np.abs(last - np.array([0.0, 0.0, 0.0, 1.0])) > atol):
        raise NotARotationError(f"{name} is not a motion matrix: its last row must be "
                                "(0, 0, 0, 1)")
    check_rotation(M[..., :3, :3], f"the rotation block of {name}", atol)
    return M


def check_positive(x, name="x", allow_zero=False, allow_inf=False):
    """Return ``x`` as a float array (or float for a scalar) of positive values.

    Raises
    ------
    ArgumentTypeError, NonFiniteError, InvalidValueError
    """
    if allow_inf:
        raw = np.asarray(x)
        if np.iscomplexobj(raw) or raw.dtype.kind not in "biuf":
            raise ArgumentTypeError(f"{name} must be real numbers, got dtype {raw.dtype}")
        arr = raw.astype(float)
        if np.any(np.isnan(arr)):
            raise NonFiniteError(f"{name} contains NaN")
    else:
        arr = check_finite(x, name)
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        what = "non-negative" if allow_zero else "positive"
        raise InvalidValueError(f"{name} must be {what}, got {np.min(arr):.3g}")
    return float(arr) if arr.ndim == 0 else arr


def check_integer(n, name="n", minimum=None, maximum=None):
    """Return ``n`` as a Python int.

    Raises
    ------
    ArgumentTypeError
        If ``n`` is not an integer (a float with an integral value is accepted).
    InvalidValueError
        If ``n`` is below ``minimum`` or above ``maximum``.
    """
    if isinstance(n, bool) or not isinstance(n, numbers.Real):
        raise ArgumentTypeError(f"{name} must be an integer, got {type(n).__name__}")
    if isinstance(n, numbers.Integral):
        value = int(n)
    else:
        if not np.isfinite(n) or float(n) != int(n):
            raise ArgumentTypeError(f"{name} must be an integer, got {n!r}")
        value = int(n)
    if minimum is not None and value < minimum:
        raise InvalidValueError(f"{name} must be at least {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise InvalidValueError(f"{name} must be at most {maximum}, got {value}")
    return value


def check_probability(p, name="alpha"):
    """Return ``p`` as a float in the open interval (0, 1)."""
    if isinstance(p, bool) or not isinstance(p, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a real number, got {type(p).__name__}")
    if not 0 < p < 1:
        raise InvalidValueError(f"{name} must lie in (0, 1), got {p}")
    return float(p)


def check_option(value, options, name="option"):
    """Return ``value`` if it is one of ``options``; raise :class:`InvalidValueError` otherwise."""
    if not isinstance(value, str | numbers.Number | type(None)) or value not in options:
        raise InvalidValueError(f"{name} must be one of {tuple(options)}, got {value!r}")
    return value


def check_rng(rng, name="rng"):
    """Return ``rng`` if it is a ``numpy.random.Generator``.

    Simulating functions take an explicit generator so that every chapter is reproducible from
    one seed; a legacy ``RandomState`` or an integer seed is refused rather than converted.
    """
    if not isinstance(rng, np.random.Generator):
        raise ArgumentTypeError(f"{name} must be a numpy.random.Generator "
                                f"(numpy.random.default_rng(seed)), got {type(rng).__name__}")
    return rng


def check_batch(**arrays):
    """Broadcast the batch axes of several arrays; return the common batch shape.

    Each keyword maps an argument name to ``(array, core_ndim)``: the trailing ``core_ndim`` axes
    are the array's own (3 for a vector of length 3, 2 for a matrix), the leading ones are batch
    axes that must broadcast against each other.

    Raises
    ------
    ShapeError
        Naming the two arguments whose batch shapes do not broadcast, with both shapes.
    """
    shape = ()
    seen = None
    for name, (arr, core) in arrays.items():
        arr_shape = np.shape(arr)
        batch = arr_shape[:len(arr_shape) - core] if core else arr_shape
        try:
            shape = np.broadcast_shapes(shape, batch)
        except ValueError:
            raise ShapeError(
                f"the batch axes of {name} {tuple(batch)} (shape {tuple(arr_shape)}) do not "
                f"broadcast against those of {seen[0]} {tuple(seen[1])}") from None
        seen = (name, shape)
    return shape


def check_point_configuration(points, rank, name="points", rtol=1e-9):
    """Refuse point sets (..., N, d) whose centred spread has fewer than ``rank`` dimensions.

    ``rank = 1`` refuses coincident points, ``rank = 2`` collinear ones, ``rank = 3`` coplanar
    ones. The criterion is scale-free and origin-free: the singular values ``s_1 >= s_2 >= ...``
    of the centred coordinates must satisfy ``s_rank > rtol * s_1`` (and, for ``rank = 1``,
    ``s_1 > rtol * |centroid| * sqrt(N)``, the precision to which coordinates that far from the
    origin can be told apart).

    Returns
    -------
    s : ndarray (..., min(N, d))
        The singular values of the centred coordinates, largest first.

    Raises
    ------
    DegenerateGeometryError, InsufficientDataError
    """
    P = check_finite(points, name)
    if P.ndim < 2:
        raise ShapeError(f"{name} must have shape (..., N, d), got {P.shape}")
    n, d = P.shape[-2:]
    if d < rank:
        raise ShapeError(f"{name} have {d} coordinates and cannot span {rank} dimensions; "
                         f"shape {P.shape}")
    if n < rank + 1:
        raise InsufficientDataError(f"{name}: {n} points cannot span {rank} dimension(s); "
                                    f"need at least {rank + 1}")
    c = P.mean(axis=-2, keepdims=True)
    s = np.linalg.svd(P - c, compute_uv=False)
    what = {1: "coincident", 2: "collinear", 3: "coplanar"}.get(rank, f"of rank < {rank}")
    floor = rtol * np.sqrt(n) * np.linalg.norm(c[..., 0, :], axis=-1)
    if np.any(s[..., 0] <= np.maximum(floor, _TINY)):
        raise DegenerateGeometryError(f"the {name} are coincident (spread {np.min(s[..., 0]):.2g}"
                                      " at the precision of their coordinates)")
    if rank > 1 and np.any(s[..., rank - 1] <= rtol * s[..., 0]):
        ratio = np.min(s[..., rank - 1] / s[..., 0])
        raise DegenerateGeometryError(
            f"the {name} are {what}: singular value {rank} of the centred coordinates is "
            f"{ratio:.2g} of the largest (criterion > {rtol:g})")
    return s


def _cholesky_soa_ok(K):
    """True where the matrices of K (n, n, k) -- batch axis last, lower triangle used -- have a
    Cholesky factorization (all pivots positive, NaN fails). K is overwritten.

    The batch axis last makes every step one contiguous vector operation over the batch, which
    for small n is several times faster than ``np.linalg.cholesky``'s call per matrix. A
    diagonal jitter ``1e-12 diag(K)`` is added first: a factorization then exists iff the
    correlation matrix plus ``1e-12 I`` is positive definite (congruence by the diagonal), which
    bounds the smallest eigenvalue below by ``-1e-12`` times the largest variance, well inside
    the exact semidefinite check's tolerance; where it fails, the exact check decides, so the
    fast test accepts exactly what the exact one accepts.
    """
    n = K.shape[0]
    diag = K.reshape((n * n,) + K.shape[2:])[::n + 1]  # a view of the diagonals
    if np.any(diag < 0):
        return np.zeros(K.shape[2:], dtype=bool)
    dmax = np.max(diag, axis=0)
    # a zero variance gets the jitter of the largest one, so that the bound stays relative
    diag += 1e-12 * np.where(diag > 0, diag, np.where(dmax > 0, dmax, 1.0))
    ok = np.ones(K.shape[2:], dtype=bool)
    for j in range(n):
        if j:
            K[j:, j] -= np.einsum("iak,ak->ik", K[j:, :j], K[j, :j])
        pivot = K[j, j]
        ok &= pivot > 0
        K[j:, j] /= np.sqrt(np.where(pivot > 0, pivot, 1.0))  # a failed pivot need not be exact
    return ok
