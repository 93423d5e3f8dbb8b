"""Benchmarks report ratios against a peer measured in the same run; they never assert on time.

Convention: each benchmark that belongs to a comparison marks itself with
``@pytest.mark.compare("<kernel, size>", role)`` where ``role`` is ``"pcvnotes"`` or the peer's
name (``"SelInv"``, ``"cv2.triangulatePoints"``, ...). At the end of ``make bench`` this file
prints one row per comparison: the minimum time of each contender and the ratio
``peer time / pcvnotes time`` (above 1: pcvnotes is faster). Memory, where a benchmark measures
it, goes into ``benchmark.extra_info["peak_MB"]`` and is printed beside the time.
"""

import pytest


def pytest_configure(config):
    config.addinivalue_line("markers", "compare(kernel, role): a row of the peer-ratio table")


def _rows(session):
    bs = getattr(session.config, "_benchmarksession", None)
    if bs is None:
        return {}
    marks = getattr(session, "_compare_marks", {})
    rows = {}
    for bench in bs.benchmarks:
        key = marks.get(bench.fullname)
        if key is None or bench.stats is None:
            continue
        kernel, role = key
        rows.setdefault(kernel, {})[role] = (bench.stats.min, dict(bench.extra_info))
    return rows


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(session, config, items):
    session._compare_marks = {}
    for item in items:
        m = item.get_closest_marker("compare")
        if m is not None:
            session._compare_marks[item.nodeid] = (m.args[0], m.args[1])


def pytest_sessionstart(session):
    session.config._compare_session = session


def pytest_terminal_summary(terminalreporter, config):
    session = getattr(config, "_compare_session", None)
    rows = _rows(session) if session is not None else {}
    if not rows:
        return
    w = terminalreporter.write_line
    w("")
    w("peer ratios (peer time / pcvnotes time; above 1 means pcvnotes is faster)")
    w(f"{'kernel, size':60s} {'pcvnotes':>12s} {'peer':>28s} {'ratio':>8s}")
    for kernel in sorted(rows):
        r = rows[kernel]
        if "pcvnotes" not in r:
            continue
        own, info = r["pcvnotes"]
        mem = f" {info['peak_MB']:.0f} MB" if "peak_MB" in info else ""
        for role, (t, pinfo) in sorted(r.items()):
            if role == "pcvnotes":
                continue
            pmem = f" {pinfo['peak_MB']:.0f} MB" if "peak_MB" in pinfo else ""
            w(f"{kernel:60s} {own * 1e3:10.2f}ms{mem} {role + ' ' + f'{t * 1e3:.2f}ms' + pmem:>28s}"
              f" {t / own:8.3f}")
