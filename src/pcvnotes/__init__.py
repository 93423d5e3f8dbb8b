"""pcvnotes: estimation with uncertain geometry, the shared package of the book.

Modules: :mod:`~pcvnotes.lie` (rotations and motions), :mod:`~pcvnotes.stats` (tests on Monte
Carlo samples), :mod:`~pcvnotes.symbolic` (sympy helpers), :mod:`~pcvnotes.validation` (input
checks), and one module per chapter topic (``ghm``, ``rao``, ``means``, ``motions``, ``planes``,
``triangulation``, ``probes``).
"""

from .errors import (
    ConvergenceError,
    CovarianceError,
    DegenerateGeometryError,
    InsufficientDataError,
    NotARotationError,
    PcvNotesError,
    ShapeError,
    SingularMatrixError,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "PcvNotesError",
    "ShapeError",
    "CovarianceError",
    "DegenerateGeometryError",
    "InsufficientDataError",
    "SingularMatrixError",
    "ConvergenceError",
    "NotARotationError",
]
