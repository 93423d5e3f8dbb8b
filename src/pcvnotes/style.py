"""The book's one figure style: sizes, fonts, a colour-blind-safe palette, constrained layout.

Each chapter calls :func:`use` once at its top. In a notebook this also makes figures come out
as high-resolution PNG (for the HTML book) and as vector PDF (for the PDF edition, which takes
the PDF output of a cell where there is one).
"""

from importlib import resources

__all__ = ["use", "STYLE", "PALETTE"]

#: Path of the matplotlib style file shipped with the package.
STYLE = str(resources.files("pcvnotes") / "book.mplstyle")

#: Okabe & Ito's palette, in the order of the style's colour cycle.
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442",
           "#000000")


def use(pdf=True):
    """Apply the book's style to matplotlib (and, inside IPython, set PNG + PDF outputs).

    Parameters
    ----------
    pdf : bool
        Also emit each figure as PDF (vector) for the PDF edition.
    """
    import matplotlib.pyplot as plt

    plt.style.use(STYLE)
    try:
        from IPython import get_ipython
        from matplotlib_inline.backend_inline import set_matplotlib_formats
    except ImportError:
        return
    if get_ipython() is not None:
        set_matplotlib_formats(*(("png", "pdf") if pdf else ("png",)))
