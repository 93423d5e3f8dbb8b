"""Make the PDF edition number things as the HTML book does (LaTeX builder only).

1. Chapters. In HTML only the chapters of numbered parts carry numbers (the Gauss–Helmert
   chapter is 1); LaTeX would number every ``\\chapter``, so "Notation" would be 1 and every
   equation number would be off. Before each document of the assembled tree, the chapter
   counter is set to the HTML number, and unnumbered documents (front and back matter, the
   package reference) are set with ``secnumdepth`` -1.
2. Exercises. sphinx-exercise 1.2.1 labels an exercise ``exercise:<label>`` in LaTeX while
   Sphinx's numbered references point at ``<docname>:<label>`` ("Exercise ??"), and its titles
   carry a section-level number ("Exercise 1.9.1") where HTML shows "Exercise 1.1". Titles and
   references are rewritten to the HTML numbers (chapter, then the exercise's place in it).
"""

import re

from docutils import nodes
from sphinx import addnodes
from sphinx.transforms.post_transforms import SphinxPostTransform

try:
    from sphinx_exercise.nodes import (
        exercise_enumerable_node,
        exercise_latex_number_reference,
        solution_node,
    )
except ImportError:  # pragma: no cover - sphinx-exercise is pinned
    exercise_enumerable_node = exercise_latex_number_reference = solution_node = None

PREAMBLE = r"""
% pcvnotes: chapter numbers as in the HTML book (book/_ext/latex_fixes.py)
\newcommand{\pcvnotesunnumbered}{\setcounter{secnumdepth}{-1}}
\newcommand{\pcvnotesnumbered}[1]{\setcounter{secnumdepth}{2}\setcounter{chapter}{#1}}
"""


def _html_exercise_numbers(env):
    """{label: "c.k"}: chapter number and the exercise's order within its document."""
    registry = getattr(env, "sphinx_exercise_registry", {})
    per_doc = {}
    for label, entry in registry.items():
        if exercise_enumerable_node is None or not isinstance(entry.get("node"),
                                                              exercise_enumerable_node):
            continue
        doc = entry.get("docname")
        number = env.toc_fignumbers.get(doc, {}).get("exercise", {}).get(label)
        if number:
            per_doc.setdefault(doc, []).append((tuple(number), label))
    out = {}
    for doc, items in per_doc.items():
        chapter = env.toc_secnumbers.get(doc, {}).get("")
        for k, (_, label) in enumerate(sorted(items), start=1):
            out[label] = f"{chapter[0]}.{k}" if chapter else str(k)
    return out


class NumberLikeHtml(SphinxPostTransform):
    default_priority = 900  # after the references resolver (10) and sphinx-exercise's titles
    builders = ("latex",)

    def run(self, **kwargs):
        env = self.env
        numbered = True
        for sof in list(self.document.findall(addnodes.start_of_file)):
            chapter = env.toc_secnumbers.get(sof.get("docname"), {}).get("")
            if chapter:
                raw = rf"\pcvnotesnumbered{{{chapter[0] - 1}}}"
                numbered = True
            elif numbered:
                raw = r"\pcvnotesunnumbered"
                numbered = False
            else:
                continue
            sof.parent.insert(sof.parent.index(sof), nodes.raw("", raw + "\n", format="latex"))

        numbers = _html_exercise_numbers(env)
        if exercise_latex_number_reference is not None:
            for node in list(self.document.findall(addnodes.number_reference)):
                ref = node.get("refid") or node.get("refuri", "").rpartition("#")[2]
                label = ref.split(":", 1)[-1]
                if label in numbers:
                    text = f"Exercise {numbers[label]}"
                    node.replace_self(exercise_latex_number_reference("", text, refid=label))
            for node in self.document.findall(nodes.title):
                parent = node.parent
                if not isinstance(parent, exercise_enumerable_node | solution_node):
                    continue
                label = parent.get("label") if isinstance(parent, exercise_enumerable_node) \
                    else parent.get("target_label")
                if label not in numbers:
                    continue
                for text in list(node.findall(nodes.Text)):
                    new = re.sub(r"Exercise [0-9.]+", f"Exercise {numbers[label]}", str(text))
                    if new != str(text):
                        text.parent.replace(text, nodes.Text(new))
                        break


def _preamble(app, config):
    elements = dict(config.latex_elements or {})
    elements["preamble"] = elements.get("preamble", "") + PREAMBLE
    config.latex_elements = elements


def setup(app):
    app.connect("config-inited", _preamble)
    app.add_post_transform(NumberLikeHtml)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
