"""pcvnotes: estimation with uncertain geometry, the shared package of the book.

Modules: :mod:`~pcvnotes.lie` (rotations and motions), :mod:`~pcvnotes.stats` (tests on Monte
Carlo samples and their power), :mod:`~pcvnotes.symbolic` (sympy helpers),
:mod:`~pcvnotes.validation` (input checks), :mod:`~pcvnotes.errors` (exception classes),
:mod:`~pcvnotes.ledger` (a chapter's coverage and proof-strength record), :mod:`~pcvnotes.style`
(the figure style), and one module per chapter topic (``ghm``, ``rao``, ``means``, ``motions``,
``planes``, ``triangulation``, ``probes``, and ``reconstruction`` for the real data sets).
"""

from .errors import (
    ArgumentTypeError,
    ConvergenceError,
    CovarianceError,
    DataFormatError,
    DegenerateGeometryError,
    InsufficientDataError,
    InvalidValueError,
    MissingDependencyError,
    NonFiniteError,
    NotARotationError,
    PcvNotesError,
    ShapeError,
    SingularMatrixError,
)

__version__ = "0.2.0"

__all__ = [
    "__version__",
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
