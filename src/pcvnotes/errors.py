"""Exception classes of pcvnotes.

Every error the package raises on bad input is one of these, so a caller can catch
``PcvNotesError`` for all of them, or the built-in base (``ValueError``, ...) it also derives from.
"""

import numpy as np

__all__ = [
    "PcvNotesError",
    "ShapeError",
    "CovarianceError",
    "DegenerateGeometryError",
    "InsufficientDataError",
    "SingularMatrixError",
    "ConvergenceError",
    "NotARotationError",
]


class PcvNotesError(Exception):
    """Base class of all errors raised by pcvnotes."""


class ShapeError(PcvNotesError, ValueError):
    """An array does not have the shape the function expects."""


class CovarianceError(PcvNotesError, ValueError):
    """A matrix given as a covariance is not symmetric positive (semi)definite, or not finite."""


class DegenerateGeometryError(PcvNotesError, ValueError):
    """The geometry does not determine the unknowns (collinear points, parallel planes, ...)."""


class InsufficientDataError(PcvNotesError, ValueError):
    """Too few observations or samples for what is asked (negative redundancy, N <= U, ...)."""


class SingularMatrixError(PcvNotesError, np.linalg.LinAlgError):
    """A matrix that must be inverted (typically a normal matrix) is singular."""


class ConvergenceError(PcvNotesError, RuntimeError):
    """An iteration did not converge within the allowed number of steps."""


class NotARotationError(PcvNotesError, ValueError):
    """A matrix given as a rotation is not orthonormal with determinant +1."""
