"""A matplotlib style for slides and print: large type, thick lines, vector output with real text.

Figures drawn for a screen (the notebooks' inline plots, about 100 dpi, 10-pt type) are hard
to read on a projector and blurry in print. :func:`slide_style` gives

* type large enough to read from the back of a lecture room (14 pt, titles 15 pt),
* thicker lines and markers,
* vector files whose labels stay text: ``svg.fonttype = "none"`` writes ``<text>``
  elements (editable in Inkscape or PowerPoint, searchable), PDF and PS embed TrueType
  fonts (type 42) instead of outlines,
* raster output at 200 dpi (inline in a notebook) and 300 dpi (saved), with a tight
  bounding box, so nothing is clipped at the edges,
* matplotlib's constrained layout on every figure, so that the titles, labels and tick
  labels of a multi-panel figure do not overlap at this type size. Do not call
  ``fig.tight_layout()`` on such a figure: it would replace the layout (matplotlib warns
  "The figure layout has changed to tight"); the notebooks use constrained layout too and
  call neither.

:func:`as_slide` gives a finished figure the 16:9 shape of a slide
(``formation-blocks thesis --slides`` writes its figures so, at :data:`SLIDE_DPI`).

Examples
--------
>>> import matplotlib.pyplot as plt
>>> import formation_blocks as fb
>>> with fb.slide_style():
...     fig, ax = plt.subplots()
...     _ = ax.plot([0, 1], [0, 1], label="a line")
...     _ = ax.set(xlabel="time [s]", ylabel="x [m]")
...     fig.savefig("slide.svg")  # doctest: +SKIP
>>> plt.close("all")
"""

from __future__ import annotations

import matplotlib as mpl

__all__ = ["SLIDE_DPI", "SLIDE_STYLE", "as_slide", "slide_style", "use_slide_style"]

SLIDE_DPI = 200
"""Resolution of a slide figure [dpi]: 16:9 at 7.2 in high is 2560 x 1440 pixels."""

SLIDE_STYLE: dict = {
    "figure.figsize": (8.0, 4.5),  # 16:9
    "figure.dpi": 200,  # inline figures in a notebook at slide resolution
    "figure.constrained_layout.use": True,  # multi-panel figures: nothing overlaps
    "savefig.dpi": 300,
    "savefig.bbox": "tight",
    "savefig.pad_inches": 0.05,
    "savefig.facecolor": "white",
    "font.size": 14,
    "axes.titlesize": 15,
    "axes.labelsize": 14,
    "xtick.labelsize": 12,
    "ytick.labelsize": 12,
    "legend.fontsize": 12,
    "legend.framealpha": 0.9,
    "lines.linewidth": 2.0,
    "lines.markersize": 7,
    "axes.linewidth": 1.0,
    "axes.grid": True,
    "grid.alpha": 0.4,
    "svg.fonttype": "none",  # labels stay <text> elements, not glyph outlines
    "pdf.fonttype": 42,  # TrueType fonts embedded, text selectable
    "ps.fonttype": 42,
}
"""The rcParams of :func:`slide_style` (a copy is applied; change it with ``**overrides``)."""


def slide_style(**overrides):
    """The slide/print style as a context manager (or decorator).

    The rcParams are ``formation_blocks.viz.style.SLIDE_STYLE``: 16:9
    figures, 14-pt type, 2-pt lines, 200 dpi inline and 300 dpi saved with a
    tight bounding box, constrained layout (titles and labels of a
    multi-panel figure kept apart; call no ``fig.tight_layout()``), and
    vector output with real text (``svg.fonttype = "none"``: SVG ``<text>``
    elements; ``pdf.fonttype = 42``: embedded TrueType).

    Parameters
    ----------
    **overrides
        rcParams to change on top of the style, with dots written as
        underscores: ``slide_style(font_size=18)`` sets ``font.size``.

    Returns
    -------
    contextlib.AbstractContextManager
        ``matplotlib.rc_context`` with the style; figures created inside it
        keep the sizes and are saved with its settings while inside it.
    """
    return mpl.rc_context(_style(overrides))


def use_slide_style(**overrides) -> None:
    """Apply the slide style to every figure from now on (``plt.rcParams.update``).

    Parameters
    ----------
    **overrides
        As for :func:`slide_style`.
    """
    mpl.rcParams.update(_style(overrides))


def _style(overrides: dict) -> dict:
    style = dict(SLIDE_STYLE)
    for key, value in overrides.items():
        name = key.replace("_", ".", 1) if key not in mpl.rcParams else key
        if name not in mpl.rcParams:
            raise ValueError(
                f"{key!r} is not a matplotlib rcParam: write 'font_size' for font.size"
            )
        style[name] = value
    return style


def as_slide(fig, height: float = 7.2, aspect: float = 16 / 9):
    """Give ``fig`` the shape of a slide: ``aspect`` (16:9) at ``height`` inches.

    A figure drawn for print (tall, several panels) keeps its content; the
    layout engine spreads it over the new size when it is drawn, so use a
    figure with constrained layout (:func:`slide_style` sets it). Save it
    without a tight bounding box (``bbox_inches=None``) to keep the exact
    shape: at :data:`SLIDE_DPI` and 7.2 in that is 2560 x 1440 pixels.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure, changed in place.
    height : float, optional
        Height [in]; 7.2 in is a 12.8 x 7.2 in slide (16:9).
    aspect : float, optional
        Width over height.

    Returns
    -------
    matplotlib.figure.Figure
        ``fig``.
    """
    if not (height > 0 and aspect > 0):
        raise ValueError(f"height = {height!r} in and aspect = {aspect!r} must be positive")
    fig.set_size_inches(height * aspect, height)
    return fig
