"""Execute the book's chapters in parallel into the jupyter-cache that `jupyter-book build` reads.

Jupyter Book 1 executes notebooks one after the other while Sphinx reads them. This runs first
(`make book`): it registers every chapter with the cache in ``_build/.jupyter_cache`` using
myst-nb's own reader (so the cache key is the one the build computes) and executes the stale ones
on all cores with jupyter-cache's ``local-parallel`` executor. The build then finds every chapter
cached. A chapter that fails here is not cached; the build executes it again and fails on it with
the traceback, so nothing is hidden.

Usage: python book/_ext/execute_chapters.py CHAPTER.md [...]
"""

import sys
import time
from pathlib import Path

from jupyter_cache import get_cache
from jupyter_cache.executors import load_executor

CACHE = "_build/.jupyter_cache"
TIMEOUT = 600


def main(paths):
    cache = get_cache(CACHE)
    uris = [str(Path(p).resolve()) for p in paths]
    for uri in uris:
        cache.add_nb_to_project(uri, read_data={"name": "myst_nb_md", "type": "plugin"})
    stale = [r.uri for r in cache.list_unexecuted() if r.uri in uris]
    print(f"{len(uris)} chapters, {len(stale)} to execute in parallel", flush=True)
    if not stale:
        return 0
    start = time.monotonic()
    result = load_executor("local-parallel", cache).run_and_cache(
        filter_uris=stale, timeout=TIMEOUT, allow_errors=False)
    print(f"executed {len(result.succeeded)}, failed {len(result.excepted) + len(result.errored)}"
          f" in {time.monotonic() - start:.0f} s (the build shows any failure)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
