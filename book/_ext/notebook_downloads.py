"""Offer every chapter as a Jupyter notebook (.ipynb) from its page's download button.

The chapters are MyST Markdown notebooks (jupytext). When the HTML is written, each one is
converted by jupytext into ``_sources/<docname>.ipynb`` of the built site (no outputs: a student
runs it), and sphinx-book-theme's download menu gets an ".ipynb" entry pointing there, beside the
".md" source. See the course page for how to run one in JupyterLab with the book's environment.
"""

from pathlib import Path

import jupytext


def _is_notebook(app, docname):
    path = Path(app.env.doc2path(docname))
    if path.suffix != ".md" or not path.is_file():
        return False
    head = path.read_text(encoding="utf8")[:400]
    return head.startswith("---") and "jupytext:" in head


def _context(app, pagename, templatename, context, doctree):
    if doctree is not None and _is_notebook(app, pagename):
        context["ipynb_source"] = pagename + ".ipynb"


def _write(app, exception):
    if exception is not None or app.builder.format != "html":
        return
    out = Path(app.outdir) / "_sources"
    for docname in sorted(app.env.found_docs):
        if not _is_notebook(app, docname):
            continue
        nb = jupytext.read(app.env.doc2path(docname))
        target = out / f"{docname}.ipynb"
        target.parent.mkdir(parents=True, exist_ok=True)
        jupytext.write(nb, target, fmt="ipynb")


def setup(app):
    app.connect("html-page-context", _context, priority=400)  # before the theme's buttons (501)
    app.connect("build-finished", _write)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
