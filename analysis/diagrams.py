"""The documentation's block diagrams: Figures 3.4, 4.3, 4.7 and a plain loop.

``python -m formation_blocks.analysis.diagrams [folder]`` (or ``python -m
formation_blocks.viz.diagram_view [folder]``) redraws them into
``docs/_static/diagrams``. The drawing itself is :func:`formation_blocks.block_diagram`;
the Figure 4.7 models are in :mod:`formation_blocks.blocks.reference`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import control as ct

from formation_blocks.blocks.control import closed_loop_vehicle
from formation_blocks.blocks.reference import (
    reference_controller_internals,
    reference_controller_structure,
)
from formation_blocks.formation import formation_system
from formation_blocks.viz.diagram_view import block_diagram

__all__ = ["plain_feedback_example", "save_thesis_diagrams"]


def plain_feedback_example(name: str = "feedback") -> ct.InterconnectedSystem:
    """A plain python-control loop: summing junction, PI controller and plant.

    ``e = r - y``, ``C(s) = (2s + 1)/s``, ``P(s) = 1/(s + 1)^2``: the diagram
    drawn beside the thesis figures to show that any ``ct.interconnect`` works.

    Parameters
    ----------
    name : str
        Name of the interconnection.

    Returns
    -------
    control.InterconnectedSystem
        Input ``r``, output ``y``; blocks ``error``, ``controller``, ``plant``.
    """
    plant = ct.tf2ss(ct.tf([1], [1, 2, 1]), inputs="u", outputs="y", name="plant")
    controller = ct.tf2ss(ct.tf([2, 1], [1, 0]), inputs="e", outputs="u", name="controller")
    error = ct.summing_junction(["r", "-y"], "e", name="error")
    return ct.interconnect([error, controller, plant], inputs="r", outputs="y", name=name)


def save_thesis_diagrams(folder="docs/_static/diagrams") -> list[Path]:
    """Draw Figures 3.4, 4.3 (overview, stacked and in full), 4.7 and a plain loop as SVG and PNG.

    The overview of Figure 4.3 (no arrow labels, counts or outputs) is the one
    narrow enough to read at page width (619 pt wide against 992 pt for the
    labelled view); the index page shows it and links the others.

    Parameters
    ----------
    folder : str or Path
        Where to write (the documentation's ``docs/_static/diagrams`` by default).

    Returns
    -------
    list of Path
        The files written.
    """

    figures = {
        "fig3_4_vehicle": (
            closed_loop_vehicle(),
            "Figure 3.4: hierarchical control of one quadrotor (closed_loop_vehicle)",
            {},
        ),
        "fig4_3_formation": (
            formation_system(),
            "Figure 4.3: the formation control framework (formation_system, 6 vehicles)",
            {},
        ),
        "fig4_3_formation_overview": (
            formation_system(),
            "Figure 4.3: the formation control framework (overview: boxes and signal flow)",
            {"show_counts": False, "show_outputs": False, "signal_names": "none", "legend": False},
        ),
        "fig4_7_reference_controller": (
            reference_controller_internals(),
            "Figure 4.7: the reference controller, inside: PD (4.16), limits (3.61)-(3.66), QP (4.19)-(4.38)",
            {"max_label_lines": 6, "max_label_chars": 30},
        ),
        "fig4_7_reference_controller_block": (
            reference_controller_structure(),
            "Figure 4.7 as one block: reference_trajectory into reference_controller",
            {"max_label_lines": 6, "max_label_chars": 30},
        ),
        "fig4_3_formation_full": (
            formation_system(),
            "Figure 4.3, every block drawn (collapse=False)",
            {"collapse": False},
        ),
        "plain_feedback": (
            plain_feedback_example(),
            "A plain python-control loop: e = r - y, PI controller, plant",
            {},
        ),
    }
    folder = Path(folder)
    written = []
    for stem, (system, title, options) in figures.items():
        fig = block_diagram(system, title=title, **options)
        for ext in ("svg", "png"):
            written.append(fig.save(folder / f"{stem}.{ext}"))
    return written


if __name__ == "__main__":  # pragma: no cover
    for path in save_thesis_diagrams(*sys.argv[1:2]):
        print(path)
