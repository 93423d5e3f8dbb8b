"""Check the PDF edition against the HTML book it was built beside.

- every chapter title of the table of contents is in the PDF text;
- every figure of the LaTeX source is embedded (each ``\\sphinxincludegraphics`` file exists in
  the LaTeX folder, the LaTeX log reports no missing file, and the PDF holds at least as many
  images and vector figures);
- no unresolved reference ("??" in the text, "undefined" references in the LaTeX log);
- every equation number of a numbered chapter in the HTML (``span.eqno``) appears in the PDF
  text, so equations are numbered as in HTML;
- the page count is printed.

Usage: python .ci/check_pdf.py _build/latex/pcvnotes.pdf --html _build/html [--toc _toc.yml]
"""

import argparse
import re
import subprocess
import sys
from pathlib import Path

import yaml


def toc_files(toc):
    data = yaml.safe_load(Path(toc).read_text())
    files = [data["root"]]

    def walk(entries):
        for e in entries or []:
            if "file" in e:
                files.append(e["file"])
            walk(e.get("sections"))
            walk(e.get("chapters"))

    for part in data.get("parts", []):
        walk(part.get("chapters"))
    return files


def title_of(md):
    for line in Path(md).read_text(encoding="utf8").splitlines():
        if line.startswith("# "):
            return re.sub(r"`([^`]*)`", r"\1", line[2:]).strip()
    return None


def squash(text):
    text = text.replace("\u00ad", "").replace("-\n", "").replace("’", "'")
    return re.sub(r"\s+", " ", text)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pdf", type=Path)
    ap.add_argument("--html", type=Path, required=True)
    ap.add_argument("--toc", type=Path, default=Path("_toc.yml"))
    args = ap.parse_args()
    if not args.pdf.is_file():
        sys.exit(f"{args.pdf} does not exist (run make pdf)")
    problems = []
    text = subprocess.run(["pdftotext", str(args.pdf), "-"], capture_output=True, text=True,
                          check=True).stdout
    flat = squash(text)
    info = subprocess.run(["pdfinfo", str(args.pdf)], capture_output=True, text=True,
                          check=True).stdout
    pages = int(re.search(r"Pages:\s+(\d+)", info).group(1))

    # the root page is the PDF's title page, which carries the book's title instead
    titles = [(f, title_of(f + ".md")) for f in toc_files(args.toc)[1:]]
    book_title = yaml.safe_load(Path("_config.yml").read_text())["title"]
    if squash(book_title) not in flat:
        problems.append(f"the book's title {book_title!r} is not in the PDF")
    for f, t in titles:
        if t and squash(t) not in flat:
            problems.append(f"chapter title missing from the PDF: {t!r} ({f})")

    if "??" in text:
        for line in text.splitlines():
            if "??" in line:
                problems.append(f"unresolved reference in the PDF text: {line.strip()[:100]!r}")
    latex_dir = args.pdf.parent
    log = (latex_dir / (args.pdf.stem + ".log")).read_text(errors="replace")
    undefined = re.findall(r"(?:Reference|Citation) `([^']+)' on page", log.replace("\n", ""))
    problems += [f"undefined reference in the LaTeX log: {u}" for u in sorted(set(undefined))]
    if re.search(r"File `[^']+' not found", log):
        problems.append("the LaTeX log reports a missing file")
    missing_glyphs = sorted(set(re.findall(r"Missing character: There is no (\S+)", log)))

    tex = (latex_dir / (args.pdf.stem + ".tex")).read_text(encoding="utf8")
    # Sphinx writes {{name}.ext} (the name braced so that dots in it are safe) or {name.ext}
    graphics = ["".join(m) for m in re.findall(
        r"\\sphinxincludegraphics(?:\[[^\]]*\])?\{(?:\{([^}]+)\}([^}]*)|([^{}]+))\}", tex)]
    for g in graphics:
        if not any((latex_dir / (g + ext)).is_file() for ext in ("", ".pdf", ".png", ".jpg")):
            problems.append(f"figure file missing: {g}")
    images = subprocess.run(["pdfimages", "-list", str(args.pdf)], capture_output=True,
                            text=True, check=True).stdout.splitlines()[2:]
    vector = sum(1 for g in graphics if g.endswith(".pdf"))
    if len(images) + vector < len(graphics):
        problems.append(f"{len(graphics)} figures in the LaTeX source but only {len(images)} "
                        f"images and {vector} vector figures in the PDF")

    eq_total = 0
    for f, _ in titles:
        page = args.html / (f + ".html")
        if not f.startswith("notes/") or not page.is_file():
            continue
        numbers = re.findall(r'class="eqno">\(([0-9]+\.[0-9]+)\)', page.read_text())
        eq_total += len(numbers)
        for n in numbers:
            if f"({n})" not in flat:
                problems.append(f"equation ({n}) of {f} is not numbered so in the PDF")

    print(f"PDF {args.pdf}: {pages} pages, {len(titles)} chapter titles checked, "
          f"{len(graphics)} figures, {eq_total} numbered equations compared with the HTML")
    if missing_glyphs:
        print(f"note: the fonts lack {len(missing_glyphs)} character(s): "
              f"{' '.join(missing_glyphs)}")
    if problems:
        print("PDF check FAILED:\n" + "\n".join("- " + p for p in problems))
        return 1
    print("PDF check passed.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
