"""Test configuration shared by all test modules.

Hypothesis runs derandomized by default: the examples it tries are a fixed function of the test,
so a run that passes passes again (no flaky property tests in CI). Set
``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples when hunting for bugs.
"""

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "deterministic", derandomize=True, deadline=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("explore", deadline=None, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


def pytest_terminal_summary(terminalreporter):
    """Report the size of the contract tests (issue: number of bad-input cases tried)."""
    passed = terminalreporter.stats.get("passed", [])
    counts = {}
    for rep in passed:
        if "test_contracts.py::" in rep.nodeid:
            kind = rep.nodeid.split("::")[1].split("[")[0]
            counts[kind] = counts.get(kind, 0) + 1
    if counts:
        terminalreporter.write_line(
            "contract tests passed: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
