"""The appendix "How strong are the proofs": tables generated from the runs, never typed.

Directives (each becomes a real docutils table, so it renders in HTML and in the PDF):

``{proof-strength} powers``
    Every statistical test of every chapter with its named alternatives and computed powers,
    read from the ledger that each chapter glues (:meth:`pcvnotes.ledger.Ledger.publish`).
``{proof-strength} coverage``
    Per chapter: key results declared, derived, implemented, proven, left out with a reason.
``{proof-strength} mutants``
    The formula mutations of ``make mutants`` with the test that killed each, read from
    ``book/generated/mutants.json`` (written by ``tests/mutation/run.py``).

Chapters are read (and executed) before any page is written, so the tables are filled in a
post-transform, when every chapter's glue cache exists.
"""

import json
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive, directives
from sphinx import addnodes
from sphinx.errors import ExtensionError
from sphinx.transforms.post_transforms import SphinxPostTransform

GLUE_KEY = "pcvnotes-ledger"
KINDS = ("powers", "coverage", "mutants")


class pending_proof_strength(nodes.General, nodes.Element):
    """Placeholder for a table filled when all chapters have been read."""


class ProofStrengthDirective(Directive):
    required_arguments = 1
    option_spec = {"min-power": directives.unchanged}

    def run(self):
        kind = self.arguments[0]
        if kind not in KINDS:
            raise self.error(f"proof-strength: kind must be one of {KINDS}, got {kind!r}")
        return [pending_proof_strength(kind=kind)]


def _ledgers(env):
    """{docname: ledger dict} for every document that glued a ledger."""
    folder = Path(env.mystnb_config.output_folder)
    out = {}
    for doc in sorted(env.found_docs):
        path = folder.joinpath(*doc.split("/")[:-1]) / f"{doc.split('/')[-1]}.glue.json"
        if not path.exists():
            continue
        data = json.loads(path.read_text(encoding="utf8"))
        if GLUE_KEY in data:
            out[doc] = json.loads(data[GLUE_KEY]["data"]["text/plain"])
    return out


def _table(header, rows, widths=None):
    table = nodes.table(classes=["proof-strength"])
    group = nodes.tgroup(cols=len(header))
    table += group
    for w in widths or [1] * len(header):
        group += nodes.colspec(colwidth=w)
    head = nodes.thead()
    group += head
    head += _row(header)
    body = nodes.tbody()
    group += body
    for r in rows:
        body += _row(r)
    return table


def _row(cells):
    row = nodes.row()
    for c in cells:
        entry = nodes.entry()
        if isinstance(c, nodes.Node):
            entry += nodes.paragraph("", "", c)
        else:
            entry += nodes.paragraph(text=str(c))
        row += entry
    return row


def _doc_link(doc, title):
    ref = addnodes.pending_xref("", refdomain="std", reftype="doc", reftarget="/" + doc,
                                refexplicit=True, refwarn=True)
    ref += nodes.inline(title, title)
    return ref


def _powers(env):
    rows = []
    for doc, led in _ledgers(env).items():
        first = True
        for t in led["tests"]:
            verdict = "accepted" if t["accepted"] else "rejected"
            if "detectable" in t:
                d = t["detectable"]
                alt = (f"smallest {d['family'].replace('_', ' ')} detected with power "
                       f"{t['level']:g}: {d['size']:.3g} — {d['reason']}")
                rows.append([_doc_link(doc, led["chapter"]) if first else "", t["label"],
                             t["n"], verdict, alt, "—"])
                first = False
                continue
            for i, p in enumerate(t["powers"]):
                rows.append([_doc_link(doc, led["chapter"]) if first else "",
                             t["label"] if i == 0 else "", t["n"] if i == 0 else "",
                             verdict if i == 0 else "",
                             f"{p['alternative']} (worst: {p['worst']})", f"{p['power']:.3f}"])
                first = False
    if not rows:
        raise ExtensionError("proof-strength powers: no chapter published a ledger")
    return _table(["chapter", "test", "n", "verdict", "alternative", "power"], rows,
                  [3, 5, 1, 2, 6, 1])


def _coverage(env):
    rows = []
    for doc, led in _ledgers(env).items():
        res = led["results"]
        covered = [r for r in res if not r["reason"]]
        rows.append([_doc_link(doc, led["chapter"]), led["source"], len(res),
                     sum(r["derived"] for r in covered), sum(bool(r["implemented"])
                                                             for r in covered),
                     sum(r["proven"] for r in covered), len(res) - len(covered),
                     min((p["power"] for t in led["tests"] for p in t.get("powers", [])),
                         default=float("nan"))])
    rows = [r[:-1] + [f"{r[-1]:.3f}"] for r in rows]
    return _table(["chapter", "source", "key results", "derived", "implemented", "proven",
                   "left out (with reason)", "smallest power"], rows, [3, 3, 1, 1, 1, 1, 1, 1])


def _mutants(app):
    path = Path(app.srcdir) / "book" / "generated" / "mutants.json"
    if not path.exists():
        raise ExtensionError(f"{path} is missing: run `make mutants`")
    data = json.loads(path.read_text(encoding="utf8"))
    rows = []
    for m in data["mutants"]:
        status = m["killed_by"] or m["outcome"] if m["killed"] else "SURVIVED"
        rows.append([m["id"], f"{m['file']}:{m['line']}", m["kind"], m["what"], status])
    summary = nodes.paragraph(text=(
        f"{len(data['mutants'])} mutants, {len(data['survivors'])} survivors; per module: "
        + ", ".join(f"{k} {v}" for k, v in sorted(data["per_module"].items())) + "."))
    return [summary, _table(["mutant", "where", "kind", "what", "killed by"], rows,
                            [3, 3, 2, 5, 5])]


class FillProofStrength(SphinxPostTransform):
    default_priority = 5  # before the references resolver (10) resolves the chapter links

    def apply(self, **kwargs):
        for node in list(self.document.findall(pending_proof_strength)):
            kind = node["kind"]
            if kind == "powers":
                new = [_powers(self.env)]
            elif kind == "coverage":
                new = [_coverage(self.env)]
            else:
                new = _mutants(self.app)
            node.replace_self(new)


def setup(app):
    app.add_node(pending_proof_strength)
    app.add_directive("proof-strength", ProofStrengthDirective)
    app.add_post_transform(FillProofStrength)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
