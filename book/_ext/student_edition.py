"""Make ``hide_solutions`` (the student edition) work for gated solutions.

sphinx-exercise 1.2.1 drops a ``solution-start`` node when ``hide_solutions`` is set but keeps the
matching ``solution-end`` node and everything between them, so the build crashes on the orphaned
end node and would show the solution's cells. Here the gated directives are always merged into one
solution node first, and that node is removed afterwards when solutions are hidden. The notebook
still executes every solution cell, so the student edition is proven like the teacher's.
"""

from sphinx.transforms import SphinxTransform
from sphinx_exercise.directive import SolutionStartDirective
from sphinx_exercise.nodes import solution_node


class GatedSolutionStart(SolutionStartDirective):
    def run(self):
        config = self.env.app.config
        hidden = config.hide_solutions
        config.hide_solutions = False
        try:
            return super().run()
        finally:
            config.hide_solutions = hidden


class RemoveSolutions(SphinxTransform):
    default_priority = 11  # after sphinx-exercise's MergeGatedSolutions (10)

    def apply(self):
        if self.config.hide_solutions:
            for node in list(self.document.findall(solution_node)):
                node.parent.remove(node)


def setup(app):
    app.setup_extension("sphinx_exercise")
    app.add_directive("solution-start", GatedSolutionStart, override=True)
    app.add_transform(RemoveSolutions)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
