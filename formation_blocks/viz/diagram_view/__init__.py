"""Block diagrams of python-control interconnections, drawn with matplotlib.

:func:`block_diagram` draws any ``ct.InterconnectedSystem`` (made by
``ct.interconnect``, from formation_blocks or from plain python-control
systems) or a :class:`formation_blocks.core.diagram.Diagram` as a left-to-right
block diagram:

* every subsystem is a box with its name and, optionally, its signal counts;
* every group of signals from one box to another is one arrow, labelled
  compactly with the names of the signals it carries (``xi[0..5]``,
  ``xi_nbr{i}[0..5]``, or ``12 signals`` when the list is long);
* external inputs enter from the left, external outputs leave to the right
  (grouped the same way);
* feedback (a signal returning to an earlier column) is drawn as a blue
  return path above or below the diagram, one bus per source box.

The layout is layered (Sugiyama style): the boxes are ordered by a
breadth-first walk from the sources of the signal flow, the edges that point
back along that order are the feedback edges, the remaining acyclic graph is
layered by longest path, long edges pass through their intermediate columns
on reserved tracks, the order in each column is chosen by barycentre sweeps
and the heights by an order-preserving least-squares alignment. Repeated
blocks that differ only by a trailing number (``vehicle1`` ... ``vehicle6``
with identical signals) can be drawn as one stacked box ``vehicle{i}``
(``collapse``); ``{i}`` then stands for the member's number in the signal
names too.

Nothing here changes the system: the drawing reads ``syslist``,
``connect_map``, ``input_map`` and ``output_map`` (or, for a ``Diagram``,
:func:`formation_blocks.core.diagram.sparse_wiring`, which has the same meaning).

Examples
--------
>>> import control as ct
>>> import formation_blocks as fb
>>> from formation_blocks.viz.diagram_view import block_diagram
>>> fig = block_diagram(fb.closed_loop_vehicle())        # Figure 3.4
>>> fig = block_diagram(fb.formation_system())           # Figure 4.3, vehicles stacked
>>> P = ct.tf2ss(ct.tf([1], [1, 2, 1]), inputs="u", outputs="y", name="P")
>>> C = ct.tf2ss(ct.tf([2, 1], [1, 0]), inputs="e", outputs="u", name="C")
>>> S = ct.summing_junction(["r", "-y"], "e", name="sum")
>>> fig = block_diagram(ct.interconnect([S, C, P], inputs="r", outputs="y"))

In Jupyter the returned figure shows inline (as SVG where the front end
prefers it); ``fig.save("diagram.svg")`` or ``filename=`` writes a file whose
format follows the extension.

Run ``python -m formation_blocks.viz.diagram_view [folder]`` to redraw the
documentation's diagrams (Figures 3.4, 4.3, 4.7 and a plain feedback loop).
"""

from formation_blocks.viz.diagram_view.drawing import (
    VECTOR_TEXT,
    BlockDiagramFigure,
    block_diagram,
)
from formation_blocks.viz.diagram_view.wiring import compact_signals, signal_label

__all__ = [
    "BlockDiagramFigure",
    "block_diagram",
    "compact_signals",
    "signal_label",
    "VECTOR_TEXT",
]

_MOVED = {  # kept importable from here: the model builders and the docs script live elsewhere
    "reference_controller_structure": "formation_blocks.blocks.reference",
    "reference_controller_internals": "formation_blocks.blocks.reference",
    "plain_feedback_example": "formation_blocks.analysis.diagrams",
    "save_thesis_diagrams": "formation_blocks.analysis.diagrams",
}


def __getattr__(name: str):
    """The names that moved out (PEP 562), imported on first use: no import cycle."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
