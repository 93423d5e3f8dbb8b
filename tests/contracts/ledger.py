"""Contracts of pcvnotes.ledger."""

from contracts import Contract
from pcvnotes import InvalidValueError
from pcvnotes.ledger import Ledger


def _result(fn, kw):
    led = Ledger("test", "none")
    return led.result(**kw)


def _left_out(fn, kw):
    led = Ledger("test", "none")
    return led.left_out(**kw)


CONTRACTS = {
    "Ledger": Contract(lambda: {"chapter": "c", "source": "s"}),
    "Ledger.result": Contract(
        lambda: {"key": "(1)", "what": "a result", "implemented": "pcvnotes.stats.test_mean"},
        call=_result,
        bad=[("a function that does not exist",
              {"implemented": "pcvnotes.stats.no_such_function"}, InvalidValueError),
             ("a module that does not exist", {"implemented": "pcvnotes.nothing.f"},
              InvalidValueError)]),
    "Ledger.left_out": Contract(lambda: {"key": "(2)", "what": "x", "reason": "because"},
                                call=_left_out,
                                bad=[("no reason", {"reason": " "}, InvalidValueError)]),
}

EXEMPT = {"LedgerError": "an exception class (an AssertionError for chapters)",
          "GLUE_KEY": "a constant (the glue key of the appendix)"}
