"""Drawing: the figure class, the boxes and arrows in matplotlib, and :func:`block_diagram`."""

from __future__ import annotations

import io
import math
from collections import defaultdict
from pathlib import Path

import matplotlib as mpl
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyBboxPatch, Polygon

from formation_blocks.viz.diagram_view._style import (
    _ARROW,
    _BOX_EDGE,
    _BOX_FACE,
    _CHANNEL,
    _COLOR,
    _FONT_BOX,
    _FONT_SIGNAL,
    _FONT_SMALL,
    _FONT_TERMINAL,
    _FONT_TITLE,
    _GAP_MARGIN,
    _LINE,
    _MARGIN,
    _MONO,
    _STACK,
    _STACK_FACE,
    _plural,
    _text_width,
)
from formation_blocks.viz.diagram_view.routing import _Layout
from formation_blocks.viz.diagram_view.wiring import (
    _wiring,
)


# --------------------------------------------------------------------------- drawing
class BlockDiagramFigure(Figure):
    """A matplotlib Figure holding a block diagram, with notebook conveniences.

    It is an ordinary :class:`matplotlib.figure.Figure` (``savefig`` and all),
    not registered with pyplot, so a notebook shows it exactly once: when it
    is the value of a cell. It adds :meth:`save` and ``_repr_svg_`` (crisp,
    zoomable display in Jupyter). :func:`block_diagram` makes one, sized so
    that one layout unit is one typographic point.

    Parameters
    ----------
    figsize, dpi, facecolor, edgecolor, linewidth, frameon, subplotpars : optional
        As for :class:`matplotlib.figure.Figure`.
    tight_layout, constrained_layout, layout : optional
        As for :class:`matplotlib.figure.Figure` (:func:`block_diagram` uses none).
    **kwargs
        Further :class:`matplotlib.figure.Figure` arguments.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> fig = fb.block_diagram(fb.closed_loop_vehicle())
    >>> type(fig).__name__, fig.axes[0].get_title() == ""
    ('BlockDiagramFigure', True)
    """

    def save(self, filename, dpi: float = 150, **kwargs) -> Path:
        """Write the diagram; the format follows the extension (``.svg``, ``.png``, ``.pdf``).

        SVG keeps every label as a ``<text>`` element and PDF embeds the font
        (:data:`VECTOR_TEXT`), so labels stay editable and searchable.

        Parameters
        ----------
        filename : str or Path
            Where to write; missing folders are made.
        dpi : float
            Resolution of raster formats (PNG).
        **kwargs
            Further arguments of ``savefig``.

        Returns
        -------
        Path
            The file written.
        """
        path = Path(filename)
        path.parent.mkdir(parents=True, exist_ok=True)
        with mpl.rc_context(VECTOR_TEXT):
            self.savefig(path, dpi=dpi, facecolor="white", **kwargs)
        return path

    def _repr_svg_(self) -> str:
        buffer = io.StringIO()
        with mpl.rc_context(VECTOR_TEXT):
            self.savefig(buffer, format="svg", facecolor="white")
        return buffer.getvalue()


VECTOR_TEXT = {"svg.fonttype": "none", "pdf.fonttype": 42, "ps.fonttype": 42}
"""rcParams for vector output with real text: SVG ``<text>`` elements, embedded TrueType."""


def _Y(y: float) -> float:  # the layout is y-down
    return -y


def _draw(
    layout: _Layout, ax: Axes, title: str, subtitle: str, legend: bool, scale: float = 1.0
) -> None:
    """Draw ``layout`` into ``ax``; ``scale`` multiplies font sizes and line widths.

    Routes first (under the boxes), then their branch points, the boxes and
    terminals, the title and the legend.
    """
    for route in layout.routes:
        _draw_route(ax, route, scale)
    for x, y in _branch_points(layout.routes):
        ax.plot([x], [_Y(y)], "o", ms=3.2 * scale, color="#444444", zorder=3.5)
    for node in layout.nodes:
        if node.kind == "block":
            _draw_block(ax, node, scale)
        elif node.kind in ("in", "out"):
            _draw_terminal(ax, node, scale)
    top = layout.top - (_GAP_MARGIN + 4 + layout.n_top * _CHANNEL if layout.n_top else 0)
    bottom = layout.bottom + (
        _GAP_MARGIN + 4 + layout.n_bottom * _CHANNEL if layout.n_bottom else 0
    )
    head = _draw_heading(ax, layout, top, title, subtitle, scale)
    y_bottom = bottom + _MARGIN
    width = layout.width
    if legend:
        width, y_bottom = _draw_legend(ax, layout, bottom, scale)
    y_head = top - _MARGIN - head
    ax.set_xlim(0, width)
    ax.set_ylim(_Y(y_bottom), _Y(y_head - _MARGIN * 0.3))
    ax.set_axis_off()
    layout.extent = (width, y_bottom - (y_head - _MARGIN * 0.3))


def _draw_route(ax: Axes, route, scale: float) -> None:
    """One route: its line, its arrow head and its signal names."""
    color = _COLOR[route.kind]
    lw = min(0.9 + 0.32 * math.log2(max(route.nsignals, 1)), 2.4)
    xs = [p[0] for p in route.points]
    ys = [_Y(p[1]) for p in route.points]
    x_end, y_end = xs[-1], ys[-1]
    xs[-1] -= _ARROW * 0.8
    ax.add_line(Line2D(xs, ys, color=color, lw=lw * scale, solid_joinstyle="miter", zorder=2))
    half = 2.4 + 0.35 * lw
    ax.add_patch(
        Polygon(
            [(x_end, y_end), (x_end - _ARROW, y_end + half), (x_end - _ARROW, y_end - half)],
            closed=True,
            color=color,
            lw=0,
            zorder=3,
        )
    )
    if route.label:
        ax.text(
            x_end - _ARROW - 3,
            y_end + 1.8,
            "\n".join(route.label),
            ha="right",
            va="bottom",
            fontsize=_FONT_SIGNAL * scale,
            family=_MONO,
            color=color,
            linespacing=1.1,
            zorder=4,
        )


def _branch_points(routes) -> set[tuple[float, float]]:
    """Where a route leaves a lane that others run along: a dot each."""
    dots: set[tuple[float, float]] = set()
    lanes: dict[tuple, list[tuple[float, float]]] = defaultdict(list)
    for route in routes:
        for p, q in zip(route.points, route.points[1:]):
            if abs(p[0] - q[0]) < 1e-6 and abs(p[1] - q[1]) > 1e-6:
                lanes[("v", round(p[0], 3))].append((min(p[1], q[1]), max(p[1], q[1])))
            elif abs(p[1] - q[1]) < 1e-6 and abs(p[0] - q[0]) > 1e-6:
                lanes[("h", round(p[1], 3))].append((min(p[0], q[0]), max(p[0], q[0])))
    for route in routes:
        for p in route.points[1:-1]:
            for kind, fixed, moving in (("v", p[0], p[1]), ("h", p[1], p[0])):
                spans = lanes.get((kind, round(fixed, 3)), [])
                if not spans:
                    continue
                lo, hi = min(s[0] for s in spans), max(s[1] for s in spans)
                ends = [s for s in spans if abs(s[0] - moving) < 1e-6 or abs(s[1] - moving) < 1e-6]
                through = any(s[0] + 1e-6 < moving < s[1] - 1e-6 for s in spans)
                if lo + 1e-6 < moving < hi - 1e-6 and (through or len(ends) >= 2):
                    dots.add((round(p[0], 3), round(p[1], 3)))
    return dots


def _draw_block(ax: Axes, node, scale: float) -> None:
    """A block's box (a stack of three for a family of identical blocks) and its text."""
    g = node.group
    w, h = node.width, node.height
    x0, y_top = node.x, node.y - h / 2
    if g.is_family:
        w, h = w - 2 * _STACK, h - 2 * _STACK
        y_top += 2 * _STACK
        for s in (2, 1):
            ax.add_patch(
                FancyBboxPatch(
                    (x0 + s * _STACK, _Y(y_top - s * _STACK + h)),
                    w,
                    h,
                    boxstyle="round,pad=0,rounding_size=4",
                    fc=_STACK_FACE,
                    ec=_BOX_EDGE,
                    lw=0.8 * scale,
                    zorder=5 - 0.1 * s,
                )
            )
    ax.add_patch(
        FancyBboxPatch(
            (x0, _Y(y_top + h)),
            w,
            h,
            boxstyle="round,pad=0,rounding_size=4",
            fc=_BOX_FACE,
            ec=_BOX_EDGE,
            lw=1.1 * scale,
            zorder=5,
            gid=f"block:{g.title}",  # an id in SVG files, and for tests
        )
    )
    cx, cy = x0 + w / 2, y_top + h / 2
    nt = node.n_title
    sub = node.lines[nt:]
    total = nt * _FONT_BOX * _LINE + len(sub) * _FONT_SMALL * _LINE
    y = cy - total / 2 + _FONT_BOX * _LINE / 2
    for line in node.lines[:nt]:
        ax.text(
            cx,
            _Y(y),
            line,
            ha="center",
            va="center",
            fontsize=_FONT_BOX * scale,
            weight="bold",
            color="#102030",
            zorder=6,
        )
        y += _FONT_BOX * _LINE
    y += -_FONT_BOX * _LINE / 2 + _FONT_SMALL * _LINE / 2
    for line in sub:
        ax.text(
            cx,
            _Y(y),
            line,
            ha="center",
            va="center",
            fontsize=_FONT_SMALL * scale,
            color="#4a5a6a",
            zorder=6,
        )
        y += _FONT_SMALL * _LINE


def _draw_terminal(ax: Axes, node, scale: float) -> None:
    """An external input's or output's names."""
    color = _COLOR[node.kind]
    if node.kind == "in":
        x, ha = node.x + node.width - 2, "right"
    else:
        x, ha = node.x + 2, "left"
    ax.text(
        x,
        _Y(node.y),
        "\n".join(node.lines),
        ha=ha,
        va="center",
        fontsize=_FONT_TERMINAL * scale,
        family=_MONO,
        color=color,
        linespacing=1.1,
        zorder=6,
    )


def _draw_heading(ax: Axes, layout: _Layout, top: float, title, subtitle, scale: float) -> float:
    """The title and subtitle above the diagram; the height they take."""
    head = 0.0
    if title:
        head += _FONT_TITLE * 1.6
    if subtitle:
        head += _FONT_SMALL * 1.7
    head += 8 if head else 0
    y = top - _MARGIN - head
    if title:
        y += _FONT_TITLE * 0.8
        ax.text(
            layout.width / 2,
            _Y(y),
            title,
            ha="center",
            va="center",
            fontsize=_FONT_TITLE * scale,
            weight="bold",
            color="#102030",
        )
        y += _FONT_TITLE * 0.8
    if subtitle:
        y += _FONT_SMALL * 0.85
        ax.text(
            layout.width / 2,
            _Y(y),
            subtitle,
            ha="center",
            va="center",
            fontsize=_FONT_SMALL * scale,
            color="#4a5a6a",
        )
    return head


def _draw_legend(ax: Axes, layout: _Layout, bottom: float, scale: float) -> tuple[float, float]:
    """The legend below the diagram: (the width it needs, the bottom below it)."""
    routes, nodes, width = layout.routes, layout.nodes, layout.width
    y_leg = bottom + _MARGIN + 2
    entries = [
        ("forward", "signals (named on the arrow)"),
        ("back", "feedback (return path)"),
        ("in", "external input"),
        ("out", "external output"),
    ]
    present = {route.kind for route in routes}
    entries = [(kind, text) for kind, text in entries if kind in present]
    x = _MARGIN
    rows = [[]]
    for kind, text in entries:
        w = 22 + _text_width(text, _FONT_SMALL) + 14
        if x + w > max(width, 360) - _MARGIN and rows[-1]:
            rows.append([])
            x = _MARGIN
        rows[-1].append((x, kind, text))
        x += w
    if any(n.group is not None and n.group.is_family for n in nodes):
        rows.append(
            [(_MARGIN, None, "stacked box: identical blocks 1..n; {i} = the block's number")]
        )
    for row in rows:
        for x, kind, text in row:
            if kind is not None:
                ax.add_line(
                    Line2D([x, x + 16], [_Y(y_leg)] * 2, color=_COLOR[kind], lw=1.4 * scale)
                )
                tx = x + 20
            else:
                tx = x
            ax.text(
                tx,
                _Y(y_leg),
                text,
                ha="left",
                va="center",
                fontsize=_FONT_SMALL * scale,
                color="#4a5a6a",
            )
        y_leg += _FONT_SMALL * 1.9
    width = max(
        width,
        max(x + 22 + _text_width(t, _FONT_SMALL) for row in rows for x, _, t in row) + _MARGIN,
    )
    y_bottom = y_leg + _MARGIN * 0.5
    return width, y_bottom


def block_diagram(
    sys,
    ax: Axes | None = None,
    *,
    collapse: bool | str = "auto",
    show_counts: bool = True,
    show_inputs: bool = True,
    show_outputs: bool = True,
    terminals: str = "near",
    signal_names: str = "source",
    max_label_chars: int = 20,
    max_label_lines: int = 4,
    wrap_names: bool = True,
    title: str | None = None,
    legend: bool = True,
    filename=None,
    dpi: float = 150,
) -> Figure:
    """Draw an interconnected system as a block diagram.

    Parameters
    ----------
    sys : control.InterconnectedSystem or formation_blocks.core.diagram.Diagram
        What to draw: the subsystems (``sys.syslist`` or ``Diagram.blocks``)
        become boxes and the nonzero entries of ``connect_map``,
        ``input_map`` and ``output_map`` become arrows.
    ax : matplotlib.axes.Axes, optional
        Draw into this axes: its limits and aspect are set and fonts and
        lines are scaled with the diagram to fit it (text may get small in a
        small axes). By default a figure sized to the diagram is made, with
        fonts at their natural size.
    collapse : bool or "auto"
        Draw families of identical blocks whose names differ only by a
        trailing number (``consensus1`` ... ``consensus6``) as one stacked
        box ``consensus{i}``; ``{i}`` then replaces the member's number in
        signal names (``xi_nbr{i}[0..5]``). ``"auto"`` collapses when there
        are more than 10 subsystems.
    show_counts : bool
        Write the numbers of inputs, outputs and states in each box.
    show_inputs, show_outputs : bool
        Draw the external inputs and outputs.
    terminals : {"near", "edge"}
        ``"near"``: each group of external signals is written in the column
        next to its box; ``"edge"``: all inputs in the leftmost and all
        outputs in the rightmost column.
    signal_names : {"source", "destination", "none"}
        Label arrows with the names of the outputs that drive them (default)
        or of the inputs they drive, or not at all (an overview: the boxes and
        the flow only, narrow enough to read at page width).
    max_label_chars, max_label_lines : int
        Arrow labels are wrapped at this width; longer ones become
        ``"<n> signals"``.
    wrap_names : bool
        Write box names longer than 16 characters on two lines, split after
        an underscore (keeps the columns narrow).
    title : str, optional
        Title; by default ``"Block diagram of <name>"``; ``""`` for none.
    legend : bool
        A key to the arrow colours below the diagram.
    filename : str or path-like, optional
        Also write the diagram here; the extension picks the format.
    dpi : float
        Resolution of raster files written with ``filename``.

    Returns
    -------
    matplotlib.figure.Figure
        A :class:`BlockDiagramFigure` (a Figure with ``save`` and
        ``_repr_svg_``) unless ``ax`` was given, then ``ax.figure``.

    Raises
    ------
    TypeError
        If ``sys`` is neither an ``InterconnectedSystem`` nor a ``Diagram``
        (a ``StateSpace`` or ``TransferFunction`` has no blocks to draw).
    ValueError
        If the interconnection has no subsystems, or an option is not one of
        its choices.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> fig = block_diagram(fb.closed_loop_vehicle(), filename="fig3_4.svg")  # doctest: +SKIP
    """
    if terminals not in ("near", "edge"):
        raise ValueError(f"terminals = {terminals!r}: choose 'near' or 'edge'")
    if signal_names not in ("source", "destination", "none"):
        raise ValueError(
            f"signal_names = {signal_names!r}: choose 'source', 'destination' or 'none'"
        )
    if collapse not in (True, False, "auto"):
        raise ValueError(f"collapse = {collapse!r}: choose True, False or 'auto'")
    wiring = _wiring(sys)
    layout = _Layout(
        wiring,
        collapse,
        show_counts,
        show_inputs,
        show_outputs,
        terminals,
        signal_names,
        max_label_chars,
        max_label_lines,
        wrap_names,
    )
    layout.run()
    nblocks = len(wiring.blocks)
    if title is None:
        title = f"Block diagram of {wiring.name!r}"
    families = [g for g in layout.groups if g.is_family]
    parts = [_plural(nblocks, "subsystem")]
    if families:
        parts.append("stacked: " + ", ".join(f"{g.title} ×{len(g.members)}" for g in families))
    parts.append(
        f"{_plural(len(wiring.inputs), 'input')}, {_plural(len(wiring.outputs), 'output')}"
    )
    parts.append(_plural(len(wiring.connect), "internal connection"))
    subtitle = "; ".join(parts) if title else ""
    if ax is None:
        fig = BlockDiagramFigure(figsize=(4, 3), layout="none")  # placed by hand, any rcParams
        ax = fig.add_axes((0, 0, 1, 1))
        _draw(layout, ax, title, subtitle, legend)
        w, h = layout.extent
        fig.set_size_inches(w / 72, h / 72)
    else:
        fig = ax.figure
        _draw(layout, Figure(layout="none").add_subplot(), title, subtitle, legend)  # measure
        w, h = layout.extent
        box = ax.get_position()
        fig_w, fig_h = fig.get_size_inches() * 72
        scale = min(box.width * fig_w / w, box.height * fig_h / h)
        _draw(layout, ax, title, subtitle, legend, scale=scale)
        ax.set_aspect("equal")
    if filename is not None:
        path = Path(filename)
        path.parent.mkdir(parents=True, exist_ok=True)
        with mpl.rc_context(VECTOR_TEXT):
            fig.savefig(path, dpi=dpi, facecolor="white")
    return fig
