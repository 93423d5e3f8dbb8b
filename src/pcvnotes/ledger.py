"""A chapter's ledger: which results of its note are derived, implemented and proven, and how
strong each Monte Carlo proof is.

Each chapter keeps one :class:`Ledger`. It declares the key results of its source note
(:meth:`Ledger.result`, or :meth:`Ledger.left_out` with a reason), marks them in the cells that
prove them (:meth:`Ledger.derived` after a sympy identity holds, :meth:`Ledger.proven` after a
simulation or cross-check passes), and records every statistical test with its computed power
(:meth:`Ledger.power`). Marks are set by cells that ran, never typed into a table: the closing
section shows :meth:`Ledger.coverage_table` and :meth:`Ledger.power_table`, generated from what
the chapter did, and :meth:`Ledger.publish` hands both to the book's appendix
("How strong are the proofs").
"""

import importlib
import json
from dataclasses import dataclass, field

from . import stats
from .errors import InvalidValueError

__all__ = ["Ledger", "LedgerError", "GLUE_KEY"]

#: Key under which :meth:`Ledger.publish` glues the ledger for the appendix page.
GLUE_KEY = "pcvnotes-ledger"


class LedgerError(AssertionError):
    """A ledger claim that does not hold (an unmarked result, too little power, ...).

    An ``AssertionError``: in a chapter it fails the cell exactly as an ``assert`` would."""


@dataclass
class _Result:
    key: str
    what: str
    implemented: tuple = ()
    derived: bool = False
    proven: bool = False
    by: list = field(default_factory=list)
    reason: str = ""


class Ledger:
    """The coverage and proof-strength record of one chapter.

    Parameters
    ----------
    chapter : str
        Short title of the chapter (``"Gauss-Helmert model"``).
    source : str
        The source it covers (``"Förstner, note 1"``).
    """

    def __init__(self, chapter, source):
        self.chapter = str(chapter)
        self.source = str(source)
        self._results = {}
        self._tests = []

    # -- coverage ---------------------------------------------------------------------------

    def result(self, key, what, implemented=()):
        """Declare a key result of the note, e.g. ``result("(1.28)", "linear GHM estimate",
        implemented="pcvnotes.ghm.linear_gauss_helmert")``.

        ``implemented`` names the package functions (dotted paths) that implement it; each is
        imported here, so a renamed or deleted function fails the chapter.
        """
        if key in self._results:
            raise InvalidValueError(f"result {key!r} is declared twice")
        names = (implemented,) if isinstance(implemented, str) else tuple(implemented)
        for name in names:
            _resolve(name)
        self._results[key] = _Result(key, str(what), names)
        return key

    def left_out(self, key, what, reason):
        """Declare a key result the chapter does not cover, with the reason a reader accepts."""
        if not reason or not str(reason).strip():
            raise InvalidValueError(f"result {key!r}: a left-out result needs a reason")
        self.result(key, what)
        self._results[key].reason = str(reason)
        return key

    def derived(self, *keys):
        """Mark results as derived (call right after the sympy check that derives them)."""
        for k in keys:
            self._get(k).derived = True

    def proven(self, *keys, by=None):
        """Mark results as proven (call right after the simulation or cross-check passes).

        ``by`` says how, in a few words (``"Monte Carlo, covariance test"``).
        """
        for k in keys:
            r = self._get(k)
            r.proven = True
            if by:
                r.by.append(str(by))

    def _get(self, key):
        try:
            return self._results[key]
        except KeyError:
            raise InvalidValueError(f"result {key!r} was not declared with Ledger.result") from None

    # -- proof strength ---------------------------------------------------------------------

    def power(self, label, result, level=stats.DEFAULT_POWER, **alternatives):
        """Compute, record and check the power of the test behind ``result``.

        The power is computed by :func:`pcvnotes.stats.power` at the test's own level and sample
        size, against its default alternatives (or those given as keyword arguments). Raises
        :class:`LedgerError` if the power against some family is below ``level``; use
        :meth:`detectable` instead where the sample size cannot reach it.

        Returns
        -------
        pcvnotes.stats.PowerReport
        """
        report = stats.power(result, **alternatives)
        self._tests.append({"label": str(label), "test": result.name,
                            "accepted": bool(result.accepted), "n": _sample_size(result),
                            "alpha": result.alpha, "level": level,
                            "powers": [_power_row(r) for r in report]})
        if report.min < level:
            raise LedgerError(f"{label}: the power is below {level}:\n{report}")
        return report

    def detectable(self, label, result, family, reason, level=stats.DEFAULT_POWER, upper=None):
        """Record the smallest error the test detects with power ``level``, with the reason that
        this is enough (used where the default 10 % cannot be reached within the budget).

        Returns
        -------
        float
            The detectable error size (e.g. 0.25 for a variance 25 % off).
        """
        if not reason or not str(reason).strip():
            raise InvalidValueError(f"{label}: a detectable-error statement needs a reason")
        kw = {} if upper is None else {"upper": upper}
        size = stats.detectable_error(result, family, level, **kw)
        self._tests.append({"label": str(label), "test": result.name,
                            "accepted": bool(result.accepted), "n": _sample_size(result),
                            "alpha": result.alpha, "level": level,
                            "detectable": {"family": family, "size": size,
                                           "reason": str(reason)}})
        return size

    # -- output -----------------------------------------------------------------------------

    def check(self):
        """Raise :class:`LedgerError` unless every declared result is derived, implemented and
        proven, or left out with a reason; return the ledger as a dict."""
        missing = []
        for r in self._results.values():
            if r.reason:
                continue
            gaps = [m for m, ok in (("derived", r.derived), ("implemented", r.implemented),
                                    ("proven", r.proven)) if not ok]
            if gaps:
                missing.append(f"{r.key} ({r.what}): not {', '.join(gaps)}")
        if missing:
            raise LedgerError("results neither covered nor left out with a reason:\n  "
                              + "\n  ".join(missing))
        return self.as_dict()

    def as_dict(self):
        return {"chapter": self.chapter, "source": self.source,
                "results": [{"key": r.key, "what": r.what, "derived": r.derived,
                             "implemented": list(r.implemented), "proven": r.proven,
                             "by": r.by, "reason": r.reason} for r in self._results.values()],
                "tests": self._tests}

    def coverage_table(self):
        """The coverage table (a displayable Markdown table), after :meth:`check`."""
        self.check()
        rows = ["| result | what | derived | implemented | proven | or: why not covered |",
                "|---|---|:-:|---|:-:|---|"]
        for r in self._results.values():
            impl = ", ".join(f"{{py:func}}`~{n}`" if _is_function(n) else f"{{py:class}}`~{n}`"
                             for n in r.implemented)
            rows.append(f"| {r.key} | {_cell(r.what)} | {_mark(r.derived, r.reason)} | "
                        f"{impl or ('—' if r.reason else '')} | {_mark(r.proven, r.reason)} | "
                        f"{_cell(r.reason)} |")
        return _Markdown("\n".join(rows))

    def power_table(self):
        """The table of this chapter's statistical tests with their alternatives and powers."""
        rows = ["| test | n | verdict | alternative | power |", "|---|--:|---|---|--:|"]
        for t in self._tests:
            verdict = "accepted" if t["accepted"] else "rejected"
            if "detectable" in t:
                d = t["detectable"]
                rows.append(f"| {_cell(t['label'])} | {t['n']} | {verdict} | smallest "
                            f"{d['family'].replace('_', ' ')} detected with power "
                            f"{t['level']:g}: {d['size']:.3g} ({_cell(d['reason'])}) | — |")
                continue
            for i, p in enumerate(t["powers"]):
                label = _cell(t["label"]) if i == 0 else ""
                rows.append(f"| {label} | {t['n'] if i == 0 else ''} | {verdict if i == 0 else ''}"
                            f" | {_cell(p['alternative'])} (worst: {_cell(p['worst'])}) | "
                            f"{p['power']:.3f} |")
        return _Markdown("\n".join(rows))

    def publish(self):
        """Check the ledger and glue it (key :data:`GLUE_KEY`) for the book's appendix page."""
        data = self.check()
        try:
            from myst_nb import glue
        except ImportError:  # outside the book build the ledger is still checked
            return data
        glue(GLUE_KEY, _Json(data), display=False)
        return data


def _sample_size(result):
    """Samples of the test (for a variance-factor test: the number of estimates)."""
    setup = result.setup or {}
    return setup.get("n", setup.get("k"))


def _power_row(r):
    return {"alternative": r.alternative, "power": r.power, "worst": r.worst, "reps": r.reps,
            "std_error": r.std_error}


def _resolve(name):
    module, _, attr = str(name).rpartition(".")
    try:
        obj = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError, ValueError):
        raise InvalidValueError(f"{name!r} is not a function or class of the package") from None
    return obj


def _is_function(name):
    return not isinstance(_resolve(name), type)


def _mark(ok, reason):
    return "✓" if ok else ("—" if reason else "✗")


def _cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


class _Markdown:
    """A Markdown table that Jupyter shows as a table and myst-nb parses as MyST."""

    def __init__(self, text):
        self.text = text

    def _repr_markdown_(self):
        return self.text

    def __repr__(self):
        return self.text


class _Json:
    """Glued as text/plain: notebook outputs keep JSON mime data only under the plain JSON type."""

    def __init__(self, data):
        self.data = data

    def __repr__(self):
        return json.dumps(self.data, ensure_ascii=False)
