"""One directive for the "Package reference" pages: ``{api-module} pcvnotes.<module>``.

It writes, for the module, an autosummary table of every name in ``__all__`` (so a new public
function appears without editing the page) followed by ``automodule`` with all members in
source order. The docstrings are numpydoc style, rendered by ``sphinx.ext.napoleon``.
"""

import importlib

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective


class ApiModule(SphinxDirective):
    required_arguments = 1

    def run(self):
        name = self.arguments[0]
        module = importlib.import_module(name)
        public = list(getattr(module, "__all__", []))
        lines = [f".. automodule:: {name}", "   :no-members:", "", f".. currentmodule:: {name}",
                 "", ".. rubric:: Summary", "",
                 ".. autosummary::", "   :nosignatures:", ""]
        lines += [f"   {n}" for n in public]
        lines += ["", ".. rubric:: Reference", ""]
        for n in public:
            obj = getattr(module, n)
            if isinstance(obj, type):
                lines += [f".. autoclass:: {name}.{n}", "   :members:", "   :show-inheritance:",
                          ""]
            elif callable(obj):
                lines += [f".. autofunction:: {name}.{n}", ""]
            else:
                lines += [f".. autodata:: {name}.{n}", "   :no-value:", ""]
        # the page is MyST: hand the reST (autodoc's own language) to MyST's eval-rst directive
        text = ["```{eval-rst}", *lines, "```"]
        node = nodes.section()
        node.document = self.state.document
        self.state.nested_parse(StringList(text, source=f"<api {name}>"), self.content_offset,
                                node)
        return node.children


def setup(app):
    app.setup_extension("sphinx.ext.autodoc")
    app.setup_extension("sphinx.ext.autosummary")
    app.setup_extension("sphinx.ext.napoleon")
    app.add_directive("api-module", ApiModule)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
