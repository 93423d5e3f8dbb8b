"""Formula-mutation suite: every declared single-formula mutation of the package must make the
unit tests of its module fail.

Each ``tests/mutation/<module>.toml`` declares mutants as ``[[mutant]]`` tables::

    [[mutant]]
    id = "stats-cov-dof"                 # unique, stable name
    file = "src/pcvnotes/stats.py"
    find = "dof = u * (u + 1) // 2"      # must occur exactly once in the file (or give `nth`)
    replace = "dof = u * (u + 1)"
    kind = "wrong degrees of freedom"    # sign, transpose, factor, dof, power, index, dropped term
    what = "the covariance test with twice its degrees of freedom"
    tests = ["tests/test_stats.py"]      # optional; default tests/test_<module>.py

For each mutant the runner copies ``src/`` to a scratch folder, applies the one edit, and runs
the module's tests against the copy (``PYTHONPATH`` puts it before the installed package),
stopping at the first failure. A mutant *survives* if the tests pass; any survivor fails the
run. The report (``book/generated/mutants.json``, rendered in the appendix "How strong are the
proofs") lists every mutant with the test that killed it, as observed in this run.

Usage: ``python tests/mutation/run.py [--jobs 2] [--only ID ...] [--report PATH]``
"""

import argparse
import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
REQUIRED = ("id", "file", "find", "replace", "kind", "what")
TIMEOUT = 600


def load_mutants():
    mutants, seen = [], set()
    for path in sorted(HERE.glob("*.toml")):
        module = path.stem
        for m in tomllib.loads(path.read_text()).get("mutant", []):
            missing = [k for k in REQUIRED if k not in m]
            if missing:
                sys.exit(f"{path.name}: mutant {m.get('id', '?')} lacks {missing}")
            if m["id"] in seen:
                sys.exit(f"{path.name}: duplicate mutant id {m['id']}")
            seen.add(m["id"])
            m["module"] = module
            m.setdefault("tests", [f"tests/test_{module}.py"])
            mutants.append(m)
    return mutants


def locate(m):
    """Return (source text, offset of the edit, line number); exit if the mutant does not apply."""
    text = (ROOT / m["file"]).read_text()
    count = text.count(m["find"])
    nth = m.get("nth")
    if nth is None and count != 1:
        sys.exit(f"mutant {m['id']}: `find` occurs {count} times in {m['file']} (must be once, "
                 "or give `nth`); update the mutant to the current source")
    if nth is not None and not 1 <= nth <= count:
        sys.exit(f"mutant {m['id']}: nth = {nth} but `find` occurs {count} times")
    offset = -1
    for _ in range(nth or 1):
        offset = text.index(m["find"], offset + 1)
    if m["find"] == m["replace"]:
        sys.exit(f"mutant {m['id']}: replace equals find")
    return text, offset, text.count("\n", 0, offset) + 1


def run_tests(src_dir, tests, junit, workers=None):
    env = dict(os.environ, PYTHONPATH=str(src_dir), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
           "-p", "no:randomly", "--benchmark-disable", f"--junitxml={junit}", *tests]
    if workers:
        cmd[3:3] = ["-n", str(workers)]
    Path(junit).unlink(missing_ok=True)
    start = time.monotonic()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        return "timeout", None, "", time.monotonic() - start
    outcome = {0: "passed", 1: "failed"}.get(proc.returncode, f"error {proc.returncode}")
    return outcome, first_failure(junit), proc.stdout[-4000:] + proc.stderr[-2000:], \
        time.monotonic() - start


def first_failure(junit):
    try:
        tree = ET.parse(junit)
    except (ET.ParseError, FileNotFoundError):
        return None
    for case in tree.iter("testcase"):
        if case.find("failure") is not None or case.find("error") is not None:
            cls = case.get("classname", "").replace(".", "/")
            return f"{cls}.py::{case.get('name')}"
    return None


def previous_killers(report):
    """Killers observed in the last run: run first, they make a killed mutant fail fast."""
    try:
        data = json.loads(Path(report).read_text())
    except (OSError, ValueError):
        return {}
    return {r["id"]: r["killed_by"] for r in data.get("mutants", []) if r.get("killed_by")}


def previous_seconds(report):
    """Time each mutant took in the last run: the slowest start first, so that two workers
    finish together instead of one waiting on a long mutant drawn last."""
    try:
        data = json.loads(Path(report).read_text())
    except (OSError, ValueError):
        return {}
    return {r["id"]: r.get("seconds", 0.0) for r in data.get("mutants", [])}


def mutate_and_run(m, slots, hint=None):
    text, offset, line = locate(m)
    # a fixed folder per worker, and the package copied with its time stamps and __pycache__:
    # compiled caches (numba's) stay valid for every file but the mutated one
    work = slots.get()
    try:
        return _mutate_in(work, m, text, offset, line, hint)
    finally:
        slots.put(work)


def _mutate_in(work, m, text, offset, line, hint):
    shutil.rmtree(work / "src", ignore_errors=True)
    shutil.copytree(ROOT / "src", work / "src", symlinks=True)
    mutated = text[:offset] + m["replace"] + text[offset + len(m["find"]):]
    (work / m["file"]).write_text(mutated)
    outcome = "passed"
    if hint and (ROOT / hint.split("::")[0]).exists():
        # the killer of the last run alone first: a killed mutant then fails in seconds
        outcome, killer, log, seconds = run_tests(work / "src", [hint], work / "junit.xml")
        if outcome == "error 4" or outcome == "error 5":  # the test no longer exists
            outcome = "passed"
    if outcome == "passed":
        outcome, killer, log, seconds = run_tests(work / "src", m["tests"], work / "junit.xml")
    killed = outcome != "passed"
    return {"id": m["id"], "module": m["module"], "file": m["file"], "line": line,
            "kind": m["kind"], "what": m["what"], "find": m["find"], "replace": m["replace"],
            "tests": m["tests"], "killed": killed, "outcome": outcome,
            "killed_by": killer if killed else None, "seconds": round(seconds, 1)}, log, seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", nargs="*", help="run only these mutant ids")
    ap.add_argument("--report", default=str(ROOT / "book" / "generated" / "mutants.json"))
    ap.add_argument("--log-dir", default=str(ROOT / "_build" / "mutants"))
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    args = ap.parse_args()

    mutants = load_mutants()
    for m in mutants:
        locate(m)  # every mutant must apply to the current source before anything runs
    if args.list:
        for m in mutants:
            print(f"{m['id']:40s} {m['module']:14s} {m['kind']}")
        print(f"{len(mutants)} mutants")
        return 0
    selected = [m for m in mutants if not args.only or m["id"] in args.only]
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)

    # the unmutated tests must pass, or every mutant would look killed
    with tempfile.TemporaryDirectory() as scratch:
        tests = sorted({t for m in selected for t in m["tests"]})
        outcome, killer, log, _ = run_tests(ROOT / "src", tests, Path(scratch) / "junit.xml",
                                            workers=args.jobs)
        if outcome != "passed":
            print(log)
            sys.exit(f"the unmutated unit tests do not pass ({killer}); fix them first")

        start = time.monotonic()
        results = []
        slots = queue.Queue()
        for k in range(args.jobs):
            (Path(scratch) / f"worker-{k}").mkdir()
            slots.put(Path(scratch) / f"worker-{k}")
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            hints = previous_killers(args.report)
            took = previous_seconds(args.report)
            order = sorted(range(len(selected)), key=lambda i: -took.get(selected[i]["id"], 1e9))
            futures = {pool.submit(mutate_and_run, selected[i], slots,
                                   hints.get(selected[i]["id"])): i for i in order}
            for fut in as_completed(futures):
                res, log, seconds = fut.result()
                res["order"] = futures[fut]
                (log_dir / f"{res['id']}.log").write_text(log)
                status = f"killed by {res['killed_by']}" if res["killed"] else "SURVIVED"
                if res["killed"] and res["outcome"] != "failed":
                    status = f"killed ({res['outcome']})"
                print(f"{res['id']:40s} {status}  [{seconds:.1f} s]", flush=True)
                results.append(res)
    results = [{k: v for k, v in r.items() if k != "order"}
               for r in sorted(results, key=lambda r: r["order"])]   # as declared
    survivors = [r["id"] for r in results if not r["killed"]]
    per_module = {}
    for r in results:
        per_module[r["module"]] = per_module.get(r["module"], 0) + 1
    if not args.only:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(json.dumps(
            {"mutants": results, "per_module": per_module, "survivors": survivors},
            indent=1, ensure_ascii=False) + "\n")
    print(f"{len(results)} mutants, {len(results) - len(survivors)} killed, "
          f"{len(survivors)} survived; per module {per_module}; "
          f"{time.monotonic() - start:.0f} s")
    if survivors:
        print("survivors:", ", ".join(survivors))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
