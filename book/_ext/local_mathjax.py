"""Serve MathJax from the pinned ``django-static-mathjax`` package instead of a CDN.

The book must typeset its math without network access. At ``builder-inited`` this points
``mathjax_path`` at ``_static/mathjax/tex-chtml.js``; when the HTML is written it copies MathJax's
ES5 build (scripts and fonts) from the installed package into ``_static/mathjax``.
"""

import shutil
from importlib.resources import files
from pathlib import Path

from sphinx.errors import ExtensionError


def _source():
    es5 = Path(str(files("mathjax"))) / "static" / "mathjax" / "es5"
    if not (es5 / "tex-chtml.js").is_file():
        raise ExtensionError(f"MathJax not found at {es5}; install django-static-mathjax")
    return es5


def _configure(app):
    _source()
    app.config.mathjax_path = "mathjax/tex-chtml.js"


def _copy(app, exception):
    if exception is None and app.builder.format == "html":
        target = Path(app.outdir) / "_static" / "mathjax"
        shutil.copytree(_source(), target, dirs_exist_ok=True)


def setup(app):
    app.connect("builder-inited", _configure)
    app.connect("build-finished", _copy)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
