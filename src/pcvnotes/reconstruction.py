"""Real reconstructions from photographs: readers of Bundler ``.out`` and BAL files in the book's
conventions, and the quantities the chapter "Real data" computes from them.

Conventions of the files (Bundler v0.3 and Bundle Adjustment in the Large, which share the camera
model): a scene point ``X`` goes into the camera frame as ``P = R X + t``; the camera looks down
its **negative** z axis; the normalized image point is ``p = -P[:2] / P[2]``; the measured image
point is ``f r(p) p`` with the radial factor ``r(p) = 1 + k1 |p|^2 + k2 |p|^4``, in pixels from
the image centre, x to the right and **y up**. BAL stores ``R`` as a rotation vector
(angle-axis).

The book's conventions (those of :mod:`pcvnotes.triangulation` and :mod:`pcvnotes.motions`, and
of GTSAM): ``R`` rotates the scene into the camera frame, the camera looks along its positive
third axis, image y points **down**, ``x' = pi(K R (X - Z))``. The readers convert once:
``R_book = diag(1, -1, -1) R_file``, centre ``Z = -R_file^T t``, observed image points
``(x, -y)``; the distortion is unchanged (it depends on ``|p|`` only), so the measured point is
``f r(p) p`` with ``p = pi(R_book (X - Z))``, the model GTSAM's ``Cal3Bundler`` evaluates with
the pose ``(R_book^T, Z)``.

The readers refuse malformed, truncated or inconsistent files with a
:class:`~pcvnotes.errors.DataFormatError` that names the file and the line.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sps
from scipy.stats import norm

from ._optional import import_gtsam
from .errors import (
    ConvergenceError,
    DataFormatError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    ShapeError,
    SingularMatrixError,
)
from .lie import so3_exp
from .rao import selected_inverse
from .validation import (
    check_batch,
    check_covariance,
    check_finite,
    check_integer,
    check_option,
    check_positive,
    check_probability,
    check_rng,
    check_rotation,
    check_vectors,
)

__all__ = [
    "Reconstruction",
    "read_bundler",
    "read_bal",
    "distort",
    "undistort",
    "project",
    "reprojection_residuals",
    "observation_directions",
    "pixel_directions",
    "direction_sigmas",
    "track_lengths",
    "tracks_of_length",
    "gtsam_cameras",
    "BundleResult",
    "gtsam_bundle_adjust",
    "ransac_plane",
]

#: ``diag(1, -1, -1)``: turns a camera frame looking down -z with y up into the book's.
FLIP = np.diag([1.0, -1.0, -1.0])

#: Largest deviation from orthonormality, ``max |R^T R - I|``, accepted for a rotation read from
#: a file (the files print 9-10 significant digits); the rotation is then projected onto the
#: nearest rotation matrix.
ROTATION_TOL = 1e-5


# ----------------------------------------------------------------------------------------------
# the container


@dataclass(frozen=True)
class Reconstruction:
    """Cameras, points and image observations of a reconstruction, in the book's conventions.

    Attributes
    ----------
    R : ndarray (C, 3, 3)
        Rotations scene -> camera (camera looks along +z, image y down).
    Z : ndarray (C, 3)
        Projection centres.
    focal : ndarray (C,)
        Focal lengths [pixels].
    k1, k2 : ndarray (C,)
        Radial distortion, ``r(p) = 1 + k1 |p|^2 + k2 |p|^4`` of the normalized point ``p``.
    points : ndarray (P, 3)
    camera, point : ndarray (M,) of int
        Camera and point of each observation.
    xy : ndarray (M, 2)
        Observed image points [pixels], from the image centre, x right, y down.
    colors : ndarray (P, 3) of int, optional
    source : str
        The file it was read from.
    """

    R: np.ndarray
    Z: np.ndarray
    focal: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    points: np.ndarray
    camera: np.ndarray
    point: np.ndarray
    xy: np.ndarray
    colors: np.ndarray = None
    source: str = ""

    def __post_init__(self):
        R = check_rotation(self.R, "R")
        if R.ndim != 3:
            raise ShapeError(f"R must have shape (C, 3, 3), got {R.shape}")
        C = R.shape[0]
        Z = check_vectors(self.Z, 3, "Z")
        if Z.shape != (C, 3):
            raise ShapeError(f"Z must have shape ({C}, 3) to match R, got {Z.shape}")
        vals = {}
        for name in ("focal", "k1", "k2"):
            a = check_finite(getattr(self, name), name)
            if a.shape != (C,):
                raise ShapeError(f"{name} must have shape ({C},), got {a.shape}")
            vals[name] = a
        check_positive(vals["focal"], "focal")
        X = check_vectors(self.points, 3, "points")
        if X.ndim != 2:
            raise ShapeError(f"points must have shape (P, 3), got {X.shape}")
        xy = check_vectors(self.xy, 2, "xy")
        if xy.ndim != 2:
            raise ShapeError(f"xy must have shape (M, 2), got {xy.shape}")
        M = xy.shape[0]
        idx = {}
        for name, n in (("camera", C), ("point", X.shape[0])):
            a = np.asarray(getattr(self, name))
            if a.dtype.kind not in "iu":
                raise ShapeError(f"{name} must be an integer array, got dtype {a.dtype}")
            if a.shape != (M,):
                raise ShapeError(f"{name} must have shape ({M},) to match xy, got {a.shape}")
            if M and (a.min() < 0 or a.max() >= n):
                raise InvalidValueError(f"{name} indices must lie in [0, {n}), got "
                                        f"[{a.min()}, {a.max()}]")
            idx[name] = a.astype(np.intp)
        colors = self.colors
        if colors is not None:
            colors = np.asarray(colors)
            if colors.shape != X.shape:
                raise ShapeError(f"colors must have shape {X.shape}, got {colors.shape}")
        for name, v in (("R", R), ("Z", Z), ("points", X), ("xy", xy), ("colors", colors),
                        *vals.items(), *idx.items()):
            object.__setattr__(self, name, v)

    @property
    def n_cameras(self):
        return self.R.shape[0]

    @property
    def n_points(self):
        return self.points.shape[0]

    @property
    def n_observations(self):
        return self.xy.shape[0]

    def __repr__(self):
        return (f"Reconstruction({self.n_cameras} cameras, {self.n_points} points, "
                f"{self.n_observations} observations, from {self.source or 'memory'!r})")


# ----------------------------------------------------------------------------------------------
# reading


class _Tokens:
    """Whitespace-separated tokens of a text file with their line numbers."""

    def __init__(self, path, skip_comments):
        self.path = str(path)
        try:
            text = Path(path).read_bytes().decode("utf-8")
        except UnicodeDecodeError as err:
            raise DataFormatError(f"{path}: not a text file ({err.reason} at byte "
                                  f"{err.start})") from None
        except OSError as err:
            raise DataFormatError(f"{path}: cannot be read ({err.strerror})") from None
        self.lines = text.splitlines()
        self.toks = []
        for i, line in enumerate(self.lines, 1):
            if skip_comments and line.lstrip().startswith("#"):
                continue
            self.toks.extend((t, i) for t in line.split())
        self.pos = 0

    def _next(self, what):
        if self.pos >= len(self.toks):
            last = len(self.lines)
            raise DataFormatError(f"{self.path}, line {last}: the file ends early (truncated?): "
                                  f"expected {what}")
        tok = self.toks[self.pos]
        self.pos += 1
        return tok

    def line(self):
        """Line of the next token (or the last line)."""
        return self.toks[self.pos][1] if self.pos < len(self.toks) else len(self.lines)

    def floats(self, n, what):
        out = np.empty(n)
        for j in range(n):
            t, i = self._next(what)
            try:
                v = float(t)
            except ValueError:
                raise DataFormatError(f"{self.path}, line {i}: expected {what}, got {t!r}"
                                      ) from None
            if not math.isfinite(v):
                raise DataFormatError(f"{self.path}, line {i}: {what} must be finite, got {t!r}")
            out[j] = v
        return out

    def int(self, what, lo=0, hi=None):
        t, i = self._next(what)
        try:
            v = int(t)
        except ValueError:
            raise DataFormatError(f"{self.path}, line {i}: expected {what} (an integer), got "
                                  f"{t!r}") from None
        if v < lo or (hi is not None and v >= hi):
            rng = f"lie in [{lo}, {hi})" if hi is not None else f"be at least {lo}"
            raise DataFormatError(f"{self.path}, line {i}: {what} must {rng}, got {v}")
        return v

    def end(self):
        if self.pos < len(self.toks):
            t, i = self.toks[self.pos]
            raise DataFormatError(f"{self.path}, line {i}: unexpected data after the last "
                                  f"record: {t!r}")


def _rotation(Rf, path, line, cam):
    """Checked rotation from a file, projected onto SO(3)."""
    dev = np.abs(Rf.T @ Rf - np.eye(3)).max()
    if not dev <= ROTATION_TOL or not np.linalg.det(Rf) > 0:
        what = ("all zero: a camera Bundler did not reconstruct; such files are not supported"
                if not np.any(Rf) else f"not a rotation (max |R^T R - I| = {dev:.2g}, "
                f"det = {np.linalg.det(Rf):.3g})")
        raise DataFormatError(f"{path}, line {line}: rotation of camera {cam} is {what}")
    U, _, Vt = np.linalg.svd(Rf)
    return U @ Vt


def _convert(Rf, t):
    """File camera (R, t) -> the book's rotation and centre."""
    return FLIP @ Rf, -Rf.T @ t


def _finish(path, R, Z, f, k1, k2, X, cam, pt, xy, colors, first_cam_line):
    for c in range(len(f)):
        if not f[c] > 0:
            raise DataFormatError(f"{path}, line {first_cam_line[c]}: focal length of camera {c} "
                                  f"must be positive, got {f[c]}")
    xy = np.asarray(xy, dtype=float).reshape(-1, 2) * np.array([1.0, -1.0])
    return Reconstruction(R=np.asarray(R).reshape(-1, 3, 3), Z=np.asarray(Z).reshape(-1, 3),
                          focal=np.asarray(f, float), k1=np.asarray(k1, float),
                          k2=np.asarray(k2, float), points=np.asarray(X).reshape(-1, 3),
                          camera=np.asarray(cam, dtype=np.intp),
                          point=np.asarray(pt, dtype=np.intp), xy=xy, colors=colors,
                          source=str(path))


def read_bundler(path):
    """Read a Bundler v0.3 ``.out`` file into a :class:`Reconstruction` (book conventions).

    File layout: a ``# Bundle file v0.3`` header; ``C P``; per camera ``f k1 k2``, three rows of
    ``R`` and ``t``; per point its position, its colour (three integers) and its view list
    ``n  c_1 key_1 x_1 y_1 ... c_n key_n x_n y_n``. The conversion into the book's conventions
    is the module's (``R_book = diag(1, -1, -1) R``, ``Z = -R^T t``, image y flipped).

    Raises
    ------
    DataFormatError
        Unreadable, malformed or truncated file, non-finite numbers, a matrix that is not a
        rotation (or an all-zero camera), a non-positive focal length, a view of a camera that
        does not exist, data after the last point; the message names the file and the line.
    """
    tk = _Tokens(path, skip_comments=True)
    C = tk.int("the number of cameras", 1)
    P = tk.int("the number of points", 1)
    R, Z, f, k1, k2, lines = [], [], [], [], [], []
    for c in range(C):
        lines.append(tk.line())
        fk = tk.floats(3, f"f k1 k2 of camera {c}")
        line = tk.line()
        Rf = tk.floats(9, f"the rotation of camera {c}").reshape(3, 3)
        t = tk.floats(3, f"the translation of camera {c}")
        Rb, Zb = _convert(_rotation(Rf, path, line, c), t)
        R.append(Rb)
        Z.append(Zb)
        f.append(fk[0])
        k1.append(fk[1])
        k2.append(fk[2])
    X, colors, cam, pt, xy = [], [], [], [], []
    for j in range(P):
        X.append(tk.floats(3, f"the position of point {j}"))
        colors.append(tk.floats(3, f"the colour of point {j}"))
        n = tk.int(f"the number of views of point {j}", 0, C + 1)
        seen = set()
        for _ in range(n):
            line = tk.line()
            c = tk.int(f"a camera index of point {j}", 0, C)
            if c in seen:
                raise DataFormatError(f"{path}, line {line}: point {j} is seen twice in camera "
                                      f"{c}")
            seen.add(c)
            tk.int(f"a key index of point {j}", 0)
            xy.append(tk.floats(2, f"the image point of point {j} in camera {c}"))
            cam.append(c)
            pt.append(j)
    tk.end()
    return _finish(path, R, Z, f, k1, k2, X, cam, pt, xy,
                   np.asarray(colors).reshape(-1, 3).astype(int), lines)


def read_bal(path):
    """Read a Bundle Adjustment in the Large (BAL) file into a :class:`Reconstruction`.

    File layout: ``C P M``; ``M`` lines ``camera point x y``; per camera nine numbers (rotation
    vector, translation, ``f``, ``k1``, ``k2``); per point three coordinates. The camera model is
    Bundler's (the module docstring); the rotation is ``exp(S(r))`` of the rotation vector
    ``r`` (:func:`pcvnotes.lie.so3_exp`).

    Raises
    ------
    DataFormatError
        As :func:`read_bundler`; also an observation of a point or camera that does not exist
        and a repeated (camera, point) pair.
    """
    tk = _Tokens(path, skip_comments=False)
    C = tk.int("the number of cameras", 1)
    P = tk.int("the number of points", 1)
    M = tk.int("the number of observations", 0)
    cam = np.empty(M, dtype=np.intp)
    pt = np.empty(M, dtype=np.intp)
    xy = np.empty((M, 2))
    obs_line = np.empty(M, dtype=np.intp)
    for m in range(M):
        obs_line[m] = tk.line()
        cam[m] = tk.int("a camera index", 0, C)
        pt[m] = tk.int("a point index", 0, P)
        xy[m] = tk.floats(2, f"the image point of observation {m}")
    key = cam * P + pt
    u, first, counts = np.unique(key, return_index=True, return_counts=True)
    if np.any(counts > 1):
        k = int(np.nonzero(counts > 1)[0][0])
        dup = np.nonzero(key == u[k])[0]
        raise DataFormatError(f"{path}, line {obs_line[dup[1]]}: point {pt[dup[1]]} is seen "
                              f"twice in camera {cam[dup[1]]} (also line {obs_line[dup[0]]})")
    R, Z, f, k1, k2, lines = [], [], [], [], [], []
    for c in range(C):
        v = tk.floats(9, f"the nine parameters of camera {c}")
        lines.append(tk.toks[tk.pos - 3][1])                      # the line of f
        Rf = so3_exp(v[:3])
        Rb, Zb = _convert(Rf, v[3:6])
        R.append(Rb)
        Z.append(Zb)
        f.append(v[6])
        k1.append(v[7])
        k2.append(v[8])
    X = tk.floats(3 * P, "the point coordinates").reshape(P, 3)
    tk.end()
    return _finish(path, R, Z, f, k1, k2, X, cam, pt, xy, None, lines)


# ----------------------------------------------------------------------------------------------
# camera model


def _k(k, shape, name):
    k = check_finite(k, name)
    try:
        return np.broadcast_to(k, shape)
    except ValueError:
        raise ShapeError(f"{name} of shape {k.shape} does not broadcast to {shape}") from None


def distort(p, k1, k2):
    """Distorted normalized image points ``r(p) p``, ``r(p) = 1 + k1 |p|^2 + k2 |p|^4``.

    Parameters
    ----------
    p : ndarray (..., 2)
    k1, k2 : float or ndarray (...)

    Returns
    -------
    ndarray (..., 2)
    """
    p = check_vectors(p, 2, "p")
    k1 = _k(k1, p.shape[:-1], "k1")
    k2 = _k(k2, p.shape[:-1], "k2")
    r2 = np.sum(p * p, axis=-1)
    return (1 + k1 * r2 + k2 * r2**2)[..., None] * p


def undistort(q, k1, k2, tol=1e-14, maxiter=50):
    """Normalized image points ``p`` with ``r(p) p = q``, the inverse of :func:`distort`.

    The radius ``rho = |p|`` solves ``rho (1 + k1 rho^2 + k2 rho^4) = |q|`` (Newton's method
    from ``rho = |q|``); ``p = q rho / |q|``.

    Raises
    ------
    DegenerateGeometryError
        Where the distortion is not invertible along the way (``d(rho r)/d rho <= 0``): a point
        beyond the fold of the distortion polynomial.
    ConvergenceError
        No convergence within ``maxiter`` steps.
    """
    q = check_vectors(q, 2, "q")
    k1 = _k(k1, q.shape[:-1], "k1")
    k2 = _k(k2, q.shape[:-1], "k2")
    check_integer(maxiter, "maxiter", minimum=1)
    s = np.sqrt(np.sum(q * q, axis=-1))
    rho = s.copy()
    for _ in range(maxiter):
        r2 = rho**2
        g = rho * (1 + k1 * r2 + k2 * r2**2) - s
        dg = 1 + 3 * k1 * r2 + 5 * k2 * r2**2
        if np.any(~(dg > 0)):
            raise DegenerateGeometryError(
                "the radial distortion is not invertible at some image points (the "
                "polynomial rho (1 + k1 rho^2 + k2 rho^4) folds before reaching |q|)")
        step = g / dg
        rho = rho - step
        if np.all(np.abs(step) <= tol * (1 + rho)):
            break
    else:
        raise ConvergenceError(f"undistortion did not converge in {maxiter} steps")
    scale = np.divide(rho, s, out=np.ones_like(s), where=s > 0)
    return q * scale[..., None]


def project(X, R, Z, focal, k1=0.0, k2=0.0):
    """Measured image points ``f r(p) p`` with ``p = pi(R (X - Z))`` [pixels from the centre].

    Parameters
    ----------
    X : ndarray (..., 3)
    R : ndarray (..., 3, 3)
        Rotations scene -> camera (book convention).
    Z : ndarray (..., 3)
    focal, k1, k2 : float or ndarray (...)

    Returns
    -------
    ndarray (..., 2)

    Raises
    ------
    DegenerateGeometryError
        If a point is not in front of its camera.
    """
    X = check_vectors(X, 3, "X")
    R = check_rotation(R, "R")
    Z = check_vectors(Z, 3, "Z")
    batch = check_batch(X=(X, 1), R=(R, 2), Z=(Z, 1))
    f = check_positive(focal, "focal")
    shape = np.broadcast_shapes(batch, np.shape(f))
    Pc = np.einsum("...ij,...j->...i", R, X - Z)
    if np.any(~(Pc[..., 2] > 0)):
        raise DegenerateGeometryError(
            f"{int(np.count_nonzero(~(Pc[..., 2] > 0)))} point(s) not in front of the camera")
    p = Pc[..., :2] / Pc[..., 2:]
    return np.broadcast_to(f, shape)[..., None] * distort(np.broadcast_to(p, shape + (2,)),
                                                           _k(k1, shape, "k1"),
                                                           _k(k2, shape, "k2"))


def reprojection_residuals(rec, points=None):
    """Observed minus projected image points, ``(M, 2)`` [pixels], of every observation.

    ``points`` (P, 3) replaces the reconstruction's points (e.g. re-triangulated ones).
    """
    rec = _rec(rec)
    X = rec.points if points is None else check_vectors(points, 3, "points")
    if X.shape != rec.points.shape:
        raise ShapeError(f"points must have shape {rec.points.shape}, got {X.shape}")
    c, j = rec.camera, rec.point
    return rec.xy - project(X[j], rec.R[c], rec.Z[c], rec.focal[c], rec.k1[c], rec.k2[c])


def _rec(rec):
    if not isinstance(rec, Reconstruction):
        raise InvalidValueError(f"expected a Reconstruction, got {type(rec).__name__}")
    return rec


def _normalized(rec):
    c = rec.camera
    return undistort(rec.xy / rec.focal[c, None], rec.k1[c], rec.k2[c])


def observation_directions(rec):
    """Unit scene directions ``d = N(R^T [p; 1])`` of every observation, ``(M, 3)``.

    ``p`` is the undistorted normalized image point (:func:`undistort` of ``xy / f``); these are
    the directions the triangulation functions of :mod:`pcvnotes.triangulation` take, with the
    projection centres ``Z[camera]``.
    """
    rec = _rec(rec)
    return _directions(rec, _normalized(rec))


def pixel_directions(rec, xy):
    """Scene directions of image points ``xy (..., M, 2)`` given for every observation.

    The observations' cameras and calibrations are the reconstruction's; ``xy`` replaces the
    observed points (e.g. simulated ones, with leading sample axes). Returns ``(..., M, 3)``.
    """
    rec = _rec(rec)
    xy = check_vectors(xy, 2, "xy")
    if xy.ndim < 2 or xy.shape[-2] != rec.n_observations:
        raise ShapeError(f"xy must have shape (..., {rec.n_observations}, 2), got {xy.shape}")
    c = rec.camera
    return _directions(rec, undistort(xy / rec.focal[c, None], rec.k1[c], rec.k2[c]))


def _directions(rec, p):
    v = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1)
    d = np.einsum("mji,...mj->...mi", rec.R[rec.camera], v)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def direction_sigmas(rec, sigma_px=1.0):
    """Isotropic angular standard deviations [rad] of the directions for image noise ``sigma_px``.

    Isotropic pixel noise ``sigma_px`` maps, through the distortion and the perspective, into a
    direction error with the principal standard deviations ``sigma_px cos^2(theta) / (f (r +
    2 rho^2 r'))`` radially and ``sigma_px cos(theta) / (f r)`` tangentially (``theta`` the
    off-axis angle, ``rho = |p| = tan(theta)``, ``r' = k1 + 2 k2 rho^2`` the derivative of
    ``r`` in ``rho^2``). The isotropic model of :func:`pcvnotes.triangulation.triangulate_ml`
    takes their geometric mean (the same area of the standard ellipse); on the optical axis
    without distortion it is ``sigma_px / f``.

    Returns
    -------
    ndarray (M,)
    """
    rec = _rec(rec)
    s = check_positive(sigma_px, "sigma_px")
    c = rec.camera
    p = _normalized(rec)
    r2 = np.sum(p * p, axis=1)
    g = 1 + rec.k1[c] * r2 + rec.k2[c] * r2**2
    gr = g + 2 * r2 * (rec.k1[c] + 2 * rec.k2[c] * r2)
    cos = 1 / np.sqrt(1 + r2)
    if np.any(~(gr > 0)) or np.any(~(g > 0)):
        raise DegenerateGeometryError("the distortion folds at some observations")
    return s * np.sqrt(cos**3 / (g * gr)) / rec.focal[c]


def track_lengths(rec):
    """Number of views of every point, ``(P,)``."""
    rec = _rec(rec)
    return np.bincount(rec.point, minlength=rec.n_points)


def tracks_of_length(rec, K):
    """The points seen in exactly ``K`` views, as arrays for the batched triangulation.

    Returns
    -------
    points : ndarray (n,) of int
        Indices of the points.
    obs : ndarray (n, K) of int
        Their observations, sorted by camera.
    """
    rec = _rec(rec)
    K = check_integer(K, "K", minimum=1)
    lengths = track_lengths(rec)
    pts = np.nonzero(lengths == K)[0]
    order = np.lexsort((rec.camera, rec.point))            # by point, then camera
    sel = order[np.isin(rec.point[order], pts)]
    return pts, sel.reshape(len(pts), K)


def gtsam_cameras(rec):
    """The cameras as GTSAM ``PinholeCameraCal3Bundler`` (pose ``(R^T, Z)``, ``Cal3Bundler(f,
    k1, k2, 0, 0)``); GTSAM's projection of a point is then :func:`project`'s."""
    rec = _rec(rec)
    gtsam = import_gtsam("gtsam_cameras")
    return [gtsam.PinholeCameraCal3Bundler(
        gtsam.Pose3(gtsam.Rot3(rec.R[c].T), rec.Z[c]),
        gtsam.Cal3Bundler(rec.focal[c], rec.k1[c], rec.k2[c], 0.0, 0.0))
        for c in range(rec.n_cameras)]


# ----------------------------------------------------------------------------------------------
# bundle adjustment with GTSAM


@dataclass(frozen=True)
class BundleResult:
    """A bundle adjustment by :func:`gtsam_bundle_adjust`.

    Attributes
    ----------
    rec : Reconstruction
        The adjusted cameras and points (observations as given, the rejected ones included).
    used : ndarray (M,) of bool
        The observations that entered the adjustment.
    residuals : ndarray (M, 2)
        Observed minus projected image points [pixels] at the solution (all observations).
    redundancy_numbers : ndarray (M, 2)
        Diagonal of ``I - A (A^T A)^{-1} A^T`` for each coordinate of the used observations
        (NaN for the others): the share of an error that shows in its own residual.
    sigma0 : float
        ``sqrt(Omega / r)`` in units of ``sigma_px``: the estimated standard deviation of an
        image coordinate is ``sigma0 * sigma_px``.
    redundancy : int
        ``r = 2 M_used - u + d`` (``d`` the datum defect the gauge removes).
    marginals : gtsam.Marginals
    keys : dict
        ``"pose"``, ``"point"``, ``"calibration"``: lists of the GTSAM keys.
    """

    rec: Reconstruction
    used: np.ndarray
    residuals: np.ndarray
    redundancy_numbers: np.ndarray
    sigma0: float
    redundancy: int
    marginals: object
    keys: dict

    def point_covariance(self, j):
        """Marginal covariance (3, 3) of point ``j`` (scene coordinates)."""
        return self._gtsam(lambda: self.marginals.marginalCovariance(self.keys["point"][j]))

    def _gtsam(self, call):
        if self.marginals is None:
            raise SingularMatrixError("GTSAM could not factor the information matrix")
        try:
            return call()
        except RuntimeError as err:
            raise SingularMatrixError(f"GTSAM could not factor the information matrix: "
                                      f"{str(err).strip().splitlines()[0]}") from None

    def joint_covariance(self, keys):
        """Joint marginal covariance of the given GTSAM keys, as one dense matrix."""
        gtsam = import_gtsam("joint_covariance")
        kv = gtsam.KeyVector()
        for k in keys:
            kv.append(k)
        return self._gtsam(lambda: self.marginals.jointMarginalCovariance(kv).fullMatrix())


_TIGHT = 1e-7          # the minimal gauge of the marginals
_GAUGE_OPT = 1e-3      # ... and of the optimization (any weight gives the same estimate)
_TIGHT_CAL = 1e-5      # held calibrations, relative (1e-7 stalls Levenberg-Marquardt on BAL data)


def gtsam_bundle_adjust(rec, sigma_px=1.0, calibration="fixed", cameras="free", used=None,
                        maxiter=100):
    """Bundle adjustment of a reconstruction with GTSAM, its precision and its residuals.

    Every used observation is a ``GeneralSFMFactor2Cal3Bundler`` (pose, point, calibration
    ``f, k1, k2``) with isotropic noise ``sigma_px``; Levenberg-Marquardt starts from the
    reconstruction's values.

    ``calibration="fixed"`` holds the calibrations at their values (pre-calibration), ``"free"``
    estimates them too (self-calibration). ``cameras="free"`` fixes the gauge as note 5 does, with
    the least number of constraints: the pose of camera 0 (6) and the distance of camera 1 from
    it (1); ``cameras="fixed"`` holds all cameras (the points are then triangulated from given
    cameras, independently of each other, with GTSAM's ``TriangulationFactorCal3Bundler``).
    The gauge constraints are priors of standard deviation 1e-3 in the optimization (tighter
    ones stall Levenberg-Marquardt; a minimal gauge does not change the estimate, whatever its
    weight) and 1e-7 (times the size of the scene for translations) in ``gtsam.Marginals``
    (at 1e-9 its Cholesky factorization fails on the Balbianello data); they add variances of
    order 1e-14 (relative) to the marginals. Held calibrations are priors of relative standard
    deviation 1e-5: they do not enter the redundancy, but their tiny variances do enter the
    marginals. Where GTSAM cannot factor the information matrix, the marginal methods of the
    result raise :class:`~pcvnotes.errors.SingularMatrixError`.

    Parameters
    ----------
    rec : Reconstruction
    sigma_px : float
        Standard deviation of an image coordinate assumed in the weights [pixels].
    calibration, cameras : {"fixed", "free"}
    used : ndarray (M,) of bool, optional
        Observations to use (default all); a point must keep two of them.
    maxiter : int

    Returns
    -------
    BundleResult

    Raises
    ------
    InsufficientDataError
        A point with fewer than two used observations, or no redundancy.
    MissingDependencyError
        Without GTSAM.
    """
    rec = _rec(rec)
    sigma_px = float(check_positive(sigma_px, "sigma_px"))
    calibration = check_option(calibration, ("fixed", "free"), "calibration")
    cameras = check_option(cameras, ("fixed", "free"), "cameras")
    maxiter = check_integer(maxiter, "maxiter", minimum=1)
    M = rec.n_observations
    used = np.ones(M, bool) if used is None else np.asarray(used)
    if used.dtype != bool or used.shape != (M,):
        raise ShapeError(f"used must be a boolean array of shape ({M},), got {used.dtype} "
                         f"{used.shape}")
    n_views = np.bincount(rec.point[used], minlength=rec.n_points)
    if np.any(n_views == 1):
        raise InsufficientDataError(f"{int(np.count_nonzero(n_views == 1))} point(s) keep a "
                                    "single observation (use none or at least two)")
    if np.any(np.bincount(rec.camera[used], minlength=rec.n_cameras) == 0):
        raise InsufficientDataError("a camera without used observations cannot be adjusted")
    if cameras == "free" and rec.n_cameras < 2:
        raise InsufficientDataError("a free network needs at least two cameras")
    gtsam = import_gtsam("gtsam_bundle_adjust")
    from gtsam.symbol_shorthand import K as Kk
    from gtsam.symbol_shorthand import P as Pk
    from gtsam.symbol_shorthand import X as Xk

    C, P = rec.n_cameras, rec.n_points
    size = float(np.max(np.ptp(np.concatenate([rec.Z, rec.points]), axis=0)))
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma_px)
    obs = np.nonzero(used)[0]
    if cameras == "fixed":               # the cameras are constants of the factors
        cams = gtsam_cameras(rec)
        for m in obs:
            graph.add(gtsam.TriangulationFactorCal3Bundler(cams[rec.camera[m]], rec.xy[m], noise,
                                                           Pk(rec.point[m])))
    else:
        for m in obs:
            graph.add(gtsam.GeneralSFMFactor2Cal3Bundler(rec.xy[m], noise, Xk(rec.camera[m]),
                                                          Pk(rec.point[m]), Kk(rec.camera[m])))
        for c in range(C):
            pose = gtsam.Pose3(gtsam.Rot3(rec.R[c].T), rec.Z[c])
            values.insert(Xk(c), pose)
            cal = gtsam.Cal3Bundler(rec.focal[c], rec.k1[c], rec.k2[c], 0.0, 0.0)
            values.insert(Kk(c), cal)
            if calibration == "fixed":
                graph.add(gtsam.PriorFactorCal3Bundler(
                    Kk(c), cal, gtsam.noiseModel.Diagonal.Sigmas(
                        _TIGHT_CAL * np.array([rec.focal[c], 1.0, 1.0]))))

    def gauged(tight):
        """The graph with the minimal gauge (pose 0, one distance) at the given tightness."""
        g = gtsam.NonlinearFactorGraph(graph)
        if cameras == "free":
            g.add(gtsam.PriorFactorPose3(
                Xk(0), gtsam.Pose3(gtsam.Rot3(rec.R[0].T), rec.Z[0]),
                gtsam.noiseModel.Diagonal.Sigmas(np.array([tight] * 3 + [tight * size] * 3))))
            g.add(gtsam.RangeFactorPose3(Xk(0), Xk(1), float(np.linalg.norm(rec.Z[1] - rec.Z[0])),
                                         gtsam.noiseModel.Isotropic.Sigma(1, tight * size)))
        return g
    for j in range(P):
        if n_views[j]:
            values.insert(Pk(j), rec.points[j])
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(maxiter)
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(0.0)
    result = gtsam.LevenbergMarquardtOptimizer(gauged(_GAUGE_OPT), values, params).optimize()
    graph = gauged(_TIGHT)
    X = np.stack([result.atPoint3(Pk(j)) if n_views[j] else rec.points[j] for j in range(P)])
    if cameras == "fixed":
        R, Z, f, k1, k2 = rec.R, rec.Z, rec.focal, rec.k1, rec.k2
    else:
        R = np.stack([result.atPose3(Xk(c)).rotation().matrix().T for c in range(C)])
        Z = np.stack([result.atPose3(Xk(c)).translation() for c in range(C)])
        cal = [result.atCal3Bundler(Kk(c)) for c in range(C)]
        f, k1, k2 = (np.array([k.fx() for k in cal]), np.array([k.k1() for k in cal]),
                     np.array([k.k2() for k in cal]))
    out = Reconstruction(R=R, Z=Z, focal=f, k1=k1, k2=k2, points=X, camera=rec.camera,
                         point=rec.point, xy=rec.xy, colors=rec.colors, source=rec.source)
    res = reprojection_residuals(out)
    n_unknown = (3 * int(np.count_nonzero(n_views)) + (6 * C if cameras == "free" else 0)
                 + (3 * C if calibration == "free" and cameras == "free" else 0))
    defect = 7 if cameras == "free" else 0
    redundancy = 2 * len(obs) - n_unknown + defect
    if redundancy < 1:
        raise InsufficientDataError(f"no redundancy (r = {redundancy})")
    omega = float(np.sum(res[used] ** 2)) / sigma_px**2
    rn = np.full((M, 2), np.nan)
    rn[obs] = (1 - _hat_diagonal(graph.linearize(result), len(obs), C,
                                 np.nonzero(n_views)[0], calibration, cameras, Xk, Kk,
                                 Pk)).reshape(-1, 2)
    keys = {"pose": [Xk(c) for c in range(C)], "point": [Pk(j) for j in range(P)],
            "calibration": [Kk(c) for c in range(C)]}  # points without views have no key
    try:
        marginals = gtsam.Marginals(graph, result)
    except RuntimeError:
        marginals = None           # point_covariance says so
    return BundleResult(rec=out, used=used, residuals=res, redundancy_numbers=rn,
                        sigma0=float(np.sqrt(omega / redundancy)), redundancy=int(redundancy),
                        marginals=marginals, keys=keys)


def _hat_diagonal(lin, n_obs, C, points, calibration, cameras, Xk, Kk, Pk):
    """Diagonal of ``A N^{-1} A^T`` for the projection rows (they come first in the graph).

    Held variables (the tight priors) are removed as columns; the minimal gauge priors are
    scaled to unit weight (the hat matrix does not depend on their weight, only on the column
    space of the projection rows); the entries of ``N^{-1}`` are those of
    :func:`pcvnotes.rao.selected_inverse` on the pattern of ``N``.
    """
    gtsam = import_gtsam("the redundancy numbers")
    order = gtsam.Ordering()
    cams = [Xk(c) for c in range(C)] + [Kk(c) for c in range(C)] if cameras == "free" else []
    for key in cams + [Pk(j) for j in points]:
        order.push_back(key)
    A, _ = lin.jacobian(order)
    keep = np.ones(A.shape[1], bool)
    if calibration == "fixed" and cameras == "free":
        keep[6 * C: 9 * C] = False
    A = A[:, keep]
    prior = A[2 * n_obs:]
    norm = np.linalg.norm(prior, axis=1)
    prior = prior[norm > 0] / norm[norm > 0, None]
    A = sps.csr_matrix(np.vstack([A[: 2 * n_obs], prior]))
    Sigma = selected_inverse((A.T @ A).tocsc())
    rows = A[: 2 * n_obs]
    return np.asarray((rows @ Sigma).multiply(rows).sum(axis=1)).ravel()


# ----------------------------------------------------------------------------------------------
# a plane segment


def ransac_plane(X, cov, rng, k=None, iterations=500, alpha=0.001, up=None, max_tilt=None):
    """Largest plane segment of a point cloud by RANSAC, with a statistical inlier test.

    Each trial plane passes through three points drawn at random (a draw that repeats a point
    or is collinear is skipped); a point is an inlier when its distance ``d_i`` to the plane is
    within ``k`` standard deviations ``sqrt(n^T Sigma_ii n)`` of the distance (``k`` by default
    the two-sided ``1 - alpha/2`` quantile of the normal, so ``d_i^2 / var_i`` is tested against
    chi-square(1) at level ``alpha``). With ``up`` and ``max_tilt`` only vertical planes are
    tried: a trial whose normal ``n`` makes an angle larger than ``max_tilt`` with the
    horizontal, ``|n^T up| > sin(max_tilt)``, is skipped. The plane with most inliers wins
    (ties: the first found).

    Parameters
    ----------
    X : ndarray (I, 3)
    cov : ndarray (I, 3, 3)
        Covariances of the points (e.g. GTSAM's marginals scaled by sigma0^2).
    rng : numpy.random.Generator
    k : float, optional
    iterations : int
        Number of trials (drawn in chunks, vectorized).
    alpha : float
    up : ndarray (3,), optional
        The vertical direction (normalized here); needs ``max_tilt``.
    max_tilt : float, optional
        Largest angle of the normal against the horizontal [rad], in [0, pi/2].

    Returns
    -------
    inliers : ndarray (I,) of bool
    A : ndarray (4,)
        The plane ``[n; -n^T X_0]`` of the best trial (``|n| = 1``).

    Raises
    ------
    InsufficientDataError
        Fewer than three points.
    DegenerateGeometryError
        No trial was a proper plane (within the tilt), or ``up`` is the zero vector.
    """
    X = check_vectors(X, 3, "X")
    if X.ndim != 2:
        raise ShapeError(f"X must have shape (I, 3), got {X.shape}")
    if X.shape[0] < 3:
        raise InsufficientDataError(f"a plane needs three points, got {X.shape[0]}")
    cov = check_covariance(cov, 3, "cov")
    if cov.shape != (X.shape[0], 3, 3):
        raise ShapeError(f"cov must have shape ({X.shape[0]}, 3, 3), got {cov.shape}")
    rng = check_rng(rng)
    iterations = check_integer(iterations, "iterations", minimum=1)
    alpha = check_probability(alpha, "alpha")
    k = norm.ppf(1 - alpha / 2) if k is None else check_positive(k, "k")
    if (up is None) != (max_tilt is None):
        raise InvalidValueError("up and max_tilt go together")
    if up is not None:
        up = check_vectors(up, 3, "up")
        if up.shape != (3,):
            raise ShapeError(f"up must have shape (3,), got {up.shape}")
        if not np.linalg.norm(up) > 0:
            raise DegenerateGeometryError("up is the zero vector")
        up = up / np.linalg.norm(up)
        max_tilt = float(check_finite(max_tilt, "max_tilt"))
        if not 0 <= max_tilt <= np.pi / 2:
            raise InvalidValueError(f"max_tilt must lie in [0, pi/2], got {max_tilt}")
    I = X.shape[0]
    c = X.mean(axis=0)
    Xc = X - c
    best, best_A = None, None
    for start in range(0, iterations, 1000):
        i3 = rng.integers(0, I, (min(1000, iterations - start), 3))
        S = Xc[i3]                                                    # (T, 3, 3)
        n = np.cross(S[:, 1] - S[:, 0], S[:, 2] - S[:, 0])
        nn = np.linalg.norm(n, axis=1)
        ok = nn > 1e-12 * np.sum((S - S.mean(1, keepdims=True)) ** 2, axis=(1, 2))
        ok &= (i3[:, 0] != i3[:, 1]) & (i3[:, 0] != i3[:, 2]) & (i3[:, 1] != i3[:, 2])
        n = n[ok] / nn[ok, None]
        S = S[ok]
        if up is not None:
            vertical = np.abs(n @ up) <= np.sin(max_tilt)
            n, S = n[vertical], S[vertical]
        if not len(n):
            continue
        d = n @ Xc.T - np.sum(n * S[:, 0], axis=1)[:, None]            # (T, I)
        var = np.einsum("ti,nij,tj->tn", n, cov, n)
        inl = d**2 <= k**2 * var
        count = inl.sum(axis=1)
        t = int(np.argmax(count))
        if best is None or count[t] > best.sum():
            best = inl[t]
            best_A = np.r_[n[t], -n[t] @ (S[t, 0] + c)]
    if best is None:
        raise DegenerateGeometryError("no sample of three points gave a plane"
                                      + (" within the tilt" if up is not None else ""))
    return best, best_A
