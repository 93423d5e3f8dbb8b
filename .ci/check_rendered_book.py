"""Open every page of the built book in headless Chromium with no network and check it.

For each HTML page: every math element was typeset by MathJax (no ``mjx-merror``), every image
loaded, no resource failed to load, no figure or table caption shows a raw cross-reference label
(such as "(probe-eq-omega)" or "{eq}`...`"), and every chapter page (a notebook under notes/)
links its downloadable ``.ipynb``, which exists in the site. Requests that leave ``file://`` are
blocked and counted as failures, so a page that needs the network fails the check even on a
machine that has one (``.ci/run`` also runs this in a network namespace without interfaces).

Usage: python .ci/check_rendered_book.py _build/html [--chromium /usr/bin/chromium]
"""

import argparse
import re
import shutil
import sys
from pathlib import Path

from playwright.sync_api import sync_playwright

SKIP = {"genindex.html", "search.html", "py-modindex.html"}
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]

WAIT_FOR_MATHJAX = """async () => {
  if (!document.querySelector('.math')) return 'no math';
  for (let i = 0; i < 200 && !(window.MathJax && MathJax.startup && MathJax.startup.promise); i++)
    await new Promise(r => setTimeout(r, 50));
  if (!(window.MathJax && MathJax.startup && MathJax.startup.promise)) return 'MathJax not loaded';
  await MathJax.startup.promise;
  return 'typeset';
}"""

INSPECT = """() => {
  const maths = [...document.querySelectorAll('.math')];
  const untypeset = maths.filter(m => !m.querySelector('mjx-container')).length;
  const errors = document.querySelectorAll('mjx-merror').length;
  const imgs = [...document.querySelectorAll('img')];
  const broken = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src);
  const figures = document.querySelectorAll('.cell_output img, figure img').length;
  const captions = [...document.querySelectorAll('figcaption, caption, .caption-text')]
    .map(c => c.textContent);
  const ipynb = [...document.querySelectorAll('a[href$=".ipynb"]')].map(a => a.href);
  return {maths: maths.length, untypeset, errors, imgs: imgs.length, broken, figures, captions,
          ipynb};
}"""

# a label as the book writes them (chapter prefix, kind, name) or an unrendered MyST role
RAW_LABEL = re.compile(r"\b[a-z0-9]+-(?:eq|fig|tab|ex|sec|thm|alg)-[a-z0-9-]+\b|\{(?:eq|ref|numref|"
                       r"doc|py:\w+)\}|`")


def check(site, chromium):
    pages = sorted(p for p in site.rglob("*.html")
                   if p.name not in SKIP and "_static" not in p.parts and "_sources" not in p.parts
                   and 'http-equiv="refresh"' not in p.read_text(errors="replace")[:2000].lower())
    if not pages:
        sys.exit(f"no HTML pages under {site}")
    problems, totals = [], {"maths": 0, "figures": 0}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        context = browser.new_context(offline=True)
        for page_path in pages:
            page = context.new_page()
            failed = []

            def route(r, failed=failed):
                if r.request.url.startswith(("file:", "data:", "blob:")):
                    r.continue_()
                else:
                    failed.append(f"blocked network request {r.request.url}")
                    r.abort()

            page.route("**/*", route)
            page.on("requestfailed", lambda req, failed=failed:
                    failed.append(f"failed to load {req.url} ({req.failure})"))
            page.goto(page_path.as_uri(), wait_until="load")
            state = page.evaluate(WAIT_FOR_MATHJAX)
            info = page.evaluate(INSPECT)
            name = page_path.relative_to(site)
            if state == "MathJax not loaded":
                problems.append(f"{name}: MathJax did not load")
            if info["untypeset"] or info["errors"]:
                problems.append(f"{name}: {info['untypeset']} of {info['maths']} math elements not "
                                f"typeset, {info['errors']} MathJax errors")
            problems += [f"{name}: image did not load: {src}" for src in info["broken"]]
            problems += [f"{name}: a caption shows a raw label: {c.strip()[:120]!r}"
                         for c in info["captions"] if RAW_LABEL.search(c)]
            if name.parts[0] == "notes":
                if not info["ipynb"]:
                    problems.append(f"{name}: the chapter page links no .ipynb")
                for href in info["ipynb"]:
                    if href.startswith("file:") and not Path(href[7:]).is_file():
                        problems.append(f"{name}: its .ipynb link points nowhere: {href}")
            problems += [f"{name}: {f}" for f in dict.fromkeys(failed)]
            totals["maths"] += info["maths"]
            totals["figures"] += info["figures"]
            print(f"{name}: {info['maths']} math typeset, {info['imgs']} images, "
                  f"{len(failed)} failed requests")
            page.close()
        browser.close()
    if totals["maths"] == 0 or totals["figures"] == 0:
        problems.append(f"the book has {totals['maths']} math elements and {totals['figures']} "
                        "figures in all; expected some of each")
    if problems:
        print("\nRendered-book check FAILED:\n" + "\n".join("- " + p for p in problems))
        return 1
    print(f"\nRendered-book check passed: {len(pages)} pages, {totals['maths']} math elements "
          f"typeset, {totals['figures']} figures, no network.")
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", type=Path)
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = ap.parse_args()
    if not (args.site / "index.html").is_file():
        sys.exit(f"{args.site} holds no built book (run make book)")
    return check(args.site.resolve(), args.chromium)


if __name__ == "__main__":
    sys.exit(main())
