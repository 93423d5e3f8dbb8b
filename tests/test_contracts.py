"""Every public function keeps its contract (see tests/contracts/__init__.py).

For every module of the package, every name in ``__all__`` must have a contract (or an
exemption with a reason); a new public function without one fails
``test_every_public_name_has_a_contract``. For each contract: the valid call works and returns
finite numbers, every generated and declared bad input raises the expected
:class:`pcvnotes.PcvNotesError`, and the invariance checks hold.
"""

import importlib
import pkgutil
import warnings

import numpy as np
import pytest
from contracts import call_with, declared_cases, generated_cases

import pcvnotes
from pcvnotes import PcvNotesError

MODULES = sorted(m.name for m in pkgutil.iter_modules(pcvnotes.__path__)
                 if not m.name.startswith("_"))


def _contracts(module):
    try:
        return importlib.import_module(f"contracts.{module}")
    except ModuleNotFoundError as err:
        if err.name == f"contracts.{module}":
            return None
        raise


def _all_contracts():
    out = []
    for module in MODULES:
        spec = _contracts(module)
        if spec is None:
            continue
        for name, contract in getattr(spec, "CONTRACTS", {}).items():
            out.append((module, name, contract))
    return out


ALL = _all_contracts()


def _fn(module, name):
    obj = importlib.import_module(f"pcvnotes.{module}")
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("module", MODULES)
def test_every_public_name_has_a_contract(module):
    mod = importlib.import_module(f"pcvnotes.{module}")
    names = set(getattr(mod, "__all__", ()))
    assert names, f"pcvnotes.{module} has no __all__"
    spec = _contracts(module)
    assert spec is not None, f"tests/contracts/{module}.py is missing"
    covered = set(getattr(spec, "CONTRACTS", {})) | set(getattr(spec, "EXEMPT", {}))
    top = {n.split(".")[0] for n in covered}
    missing = sorted(names - top)
    assert not missing, f"pcvnotes.{module}: no contract for {missing}"
    stale = sorted(top - names)
    assert not stale, f"tests/contracts/{module}.py names what is not public: {stale}"
    for name, reason in getattr(spec, "EXEMPT", {}).items():
        assert isinstance(reason, str) and len(reason) > 10, f"{module}.{name}: give a reason"


def _finite(out):
    if isinstance(out, np.ndarray) and out.dtype.kind in "fc":
        return bool(np.all(np.isfinite(out)))
    if isinstance(out, tuple | list):
        return all(_finite(o) for o in out)
    if isinstance(out, float):
        return np.isfinite(out)
    return True


@pytest.mark.parametrize("module,name,contract", ALL, ids=[f"{m}.{n}" for m, n, _ in ALL])
def test_valid_call_works(module, name, contract):
    out = call_with(_fn(module, name), contract, contract.valid())
    assert _finite(out), f"{module}.{name} returned NaN or inf on valid input"


CASES = [(m, n, c, what, change, err)
         for m, n, c in ALL for what, change, err in generated_cases(c) + declared_cases(c)]


@pytest.mark.parametrize("module,name,contract,what,change,error", CASES,
                         ids=[f"{m}.{n}: {w}" for m, n, _, w, _, _ in CASES])
def test_bad_input_raises_a_clear_error(module, name, contract, what, change, error):
    fn = _fn(module, name)
    kwargs = change(contract.valid())
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a NaN on the way is a failure too
        try:
            out = call_with(fn, contract, kwargs)
        except PcvNotesError as err:
            assert isinstance(err, error), (
                f"{module}.{name} ({what}) raised {type(err).__name__}: {err}; expected "
                f"{error.__name__}")
            assert str(err), "the error message is empty"
            return
        except Exception as err:  # noqa: BLE001 - the point is to report what leaked out
            pytest.fail(f"{module}.{name} ({what}) raised {type(err).__name__} "
                        f"(not a pcvnotes error): {err}")
    pytest.fail(f"{module}.{name} accepted bad input ({what}) and returned {out!r:.200}")


INVARIANT = [(m, n, c) for m, n, c in ALL if c.invariance is not None]


@pytest.mark.parametrize("module,name,contract", INVARIANT,
                         ids=[f"{m}.{n}" for m, n, _ in INVARIANT])
def test_invariance(module, name, contract):
    contract.invariance(_fn(module, name))
