"""Exception classes of pcvnotes.

Every error the package raises on bad input is one of these, so a caller can catch
``PcvNotesError`` for all of them, or the built-in base (``ValueError``, ...) it also derives from.
Messages name the argument that is wrong and say what was expected.
"""

import numpy as np

__all__ = [
    "PcvNotesError",
    "ShapeError",
    "InvalidValueError",
    "NonFiniteError",
    "ArgumentTypeError",
    "CovarianceError",
    "DegenerateGeometryError",
    "InsufficientDataError",
    "SingularMatrixError",
    "ConvergenceError",
    "NotARotationError",
    "DataFormatError",
    "MissingDependencyError",
]


class PcvNotesError(Exception):
    """Base class of all errors raised by pcvnotes."""


class ShapeError(PcvNotesError, ValueError):
    """An array does not have the shape the function expects, or batch axes do not match."""


class InvalidValueError(PcvNotesError, ValueError):
    """An argument has a value outside its domain (a negative standard deviation, alpha = 2,
    an unknown option name, ...)."""


class NonFiniteError(InvalidValueError):
    """An array holds NaN or inf where finite numbers are required."""


class ArgumentTypeError(PcvNotesError, TypeError):
    """An argument has the wrong type (complex numbers, a string where numbers are expected, an
    rng that is not a ``numpy.random.Generator``, ...)."""


class CovarianceError(PcvNotesError, ValueError):
    """A matrix given as a covariance is not symmetric positive (semi)definite, or is so badly
    conditioned that it is numerically singular."""


class DegenerateGeometryError(PcvNotesError, ValueError):
    """The geometry does not determine the unknowns (collinear points, parallel planes, rays that
    do not meet in front of the cameras, ...)."""


class InsufficientDataError(PcvNotesError, ValueError):
    """Too few observations or samples for what is asked (negative redundancy, N <= U, ...)."""


class SingularMatrixError(PcvNotesError, np.linalg.LinAlgError):
    """A matrix that must be inverted (typically a normal matrix) is singular."""


class ConvergenceError(PcvNotesError, RuntimeError):
    """An iteration did not converge within the allowed number of steps.

    Attributes
    ----------
    result : object or None
        The last iterate (typically the estimator's result object), so that a caller can inspect
        where the iteration stopped.
    """

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result


class NotARotationError(PcvNotesError, ValueError):
    """A matrix given as a rotation is not orthonormal with determinant +1, or a matrix given as a
    motion does not have the last row (0, 0, 0, 1)."""


class DataFormatError(PcvNotesError, ValueError):
    """A data file does not follow its format; the message names the file and the line."""


class MissingDependencyError(PcvNotesError, ImportError):
    """An optional dependency (e.g. gtsam) is needed for this function but is not installed."""
