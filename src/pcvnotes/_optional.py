"""Optional peers, imported only when a function that needs them is called."""

from .errors import MissingDependencyError


def import_gtsam(purpose="this function"):
    """GTSAM, or a MissingDependencyError that says what needed it (the package works without)."""
    try:
        import gtsam
    except ImportError as err:
        raise MissingDependencyError(
            f"{purpose} needs GTSAM: pip install gtsam (pinned in environment.txt)") from err
    return gtsam
