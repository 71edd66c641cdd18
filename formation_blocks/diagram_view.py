"""Block diagrams of python-control interconnections, drawn with matplotlib.

:func:`block_diagram` draws any ``ct.InterconnectedSystem`` (made by
``ct.interconnect``, from formation_blocks or from plain python-control
systems) or a :class:`formation_blocks.diagram.Diagram` as a left-to-right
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
:func:`formation_blocks.diagram.sparse_wiring`, which has the same meaning).

Examples
--------
>>> import control as ct
>>> import formation_blocks as fb
>>> from formation_blocks.diagram_view import block_diagram
>>> fig = block_diagram(fb.closed_loop_vehicle())        # Figure 3.4
>>> fig = block_diagram(fb.formation_system())           # Figure 4.3, vehicles stacked
>>> P = ct.tf2ss(ct.tf([1], [1, 2, 1]), inputs="u", outputs="y", name="P")
>>> C = ct.tf2ss(ct.tf([2, 1], [1, 0]), inputs="e", outputs="u", name="C")
>>> S = ct.summing_junction(["r", "-y"], "e", name="sum")
>>> fig = block_diagram(ct.interconnect([S, C, P], inputs="r", outputs="y"))

In Jupyter the returned figure shows inline (as SVG where the front end
prefers it); ``fig.save("diagram.svg")`` or ``filename=`` writes a file whose
format follows the extension.

Run ``python -m formation_blocks.diagram_view [folder]`` to redraw the
documentation's diagrams (Figures 3.4, 4.3, 4.7 and a plain feedback loop).
"""

from __future__ import annotations

import io
import math
import re
import sys as _sys
from collections import defaultdict
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import control as ct
import matplotlib as mpl
import numpy as np
import scipy.sparse as sp
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.patches import FancyBboxPatch, Polygon
from matplotlib.textpath import TextPath

from .diagram import Diagram, sparse_wiring

__all__ = [
    "BlockDiagramFigure",
    "block_diagram",
    "compact_signals",
    "signal_label",
    "reference_controller_structure",
    "plain_feedback_example",
    "save_thesis_diagrams",
]

# --------------------------------------------------------------------------- style
# All lengths are typographic points (1/72 inch): the figure is sized so that
# one data unit is one point, hence text never scales with the diagram.
_FONT_BOX = 9.5  # box name
_FONT_SMALL = 7.0  # counts, family index
_FONT_SIGNAL = 7.5  # arrow labels (monospace)
_FONT_TERMINAL = 8.0  # external inputs/outputs (monospace)
_FONT_TITLE = 11.5
_LINE = 1.22  # line height / font size
_PAD_BOX = 9.0  # text padding inside a box
_MIN_BOX_W, _MIN_BOX_H = 78.0, 34.0
_SLOT = 11.0  # minimum vertical room per port
_LANE = 7.0  # spacing of vertical tracks in a gap
_CHANNEL = 9.0  # spacing of return-path channels
_GAP_MARGIN = 8.0
_ARROW = 6.0  # arrowhead length
_STACK = 3.5  # offset of the cards behind a collapsed box
_SEP = {"block": 16.0, "in": 6.0, "out": 6.0, "dummy": 5.0}
_MARGIN = 14.0

_COLOR = {
    "forward": "#222222",
    "back": "#1f5fae",
    "in": "#2e7d32",
    "out": "#7b1fa2",
}
_BOX_FACE, _BOX_EDGE, _STACK_FACE = "#eef3fa", "#2b3a4a", "#dfe7f2"
_MONO = "DejaVu Sans Mono"
_SANS = "DejaVu Sans"


@lru_cache(maxsize=4096)
def _text_width(text: str, size: float, family: str = _SANS, weight: str = "normal") -> float:
    """Width of one line of text [pt], measured from its glyph outline."""
    if not text.strip():
        return 0.0
    prop = FontProperties(family=family, size=size, weight=weight)
    ext = TextPath((0, 0), text, prop=prop).get_extents()
    # advance width is a little more than the ink extent; add a small margin
    return float(ext.x1 - min(ext.x0, 0.0)) + 0.15 * size


def _lines_width(lines, size, family=_SANS, weight="normal") -> float:
    return max((_text_width(s, size, family, weight) for s in lines), default=0.0)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _wrap_name(name: str, longest: int = 16) -> list[str]:
    """A long ``snake_case`` name on two lines, split after the most central ``_``."""
    if len(name) <= longest or "_" not in name.strip("_"):
        return [name]
    cuts = [k + 1 for k, c in enumerate(name) if c == "_" and 0 < k < len(name) - 1]
    cut = min(cuts, key=lambda k: max(k, len(name) - k))
    return [name[:cut], name[cut:]]


# --------------------------------------------------------------------------- labels
_INDEXED = re.compile(r"^(?P<base>.*)\[(?P<index>\d+)\]$")


def _ranges(indices: list[int]) -> str:
    """``[0, 1, 2, 3, 5]`` -> ``"0..3,5"`` (runs of three or more as ``a..b``)."""
    values = sorted(set(indices))
    parts, start = [], 0
    while start < len(values):
        end = start
        while end + 1 < len(values) and values[end + 1] == values[end] + 1:
            end += 1
        run = values[start : end + 1]
        if len(run) >= 3:
            parts.append(f"{run[0]}..{run[-1]}")
        else:
            parts.extend(str(v) for v in run)
        start = end + 1
    return ",".join(parts)


def compact_signals(names) -> list[str]:
    """Group signal names by their vector base: ``xi[0] ... xi[5]`` -> ``xi[0..5]``.

    Parameters
    ----------
    names : iterable of str
        Signal names; ``base[k]`` (one integer index, python-control's
        convention) are grouped by ``base``, other names kept as they are.
        Bases keep the order in which they first appear.

    Returns
    -------
    list of str
        One entry per base, e.g. ``["xi[0..5]", "dxi[0..2,5]", "qp_slack"]``.

    Examples
    --------
    >>> compact_signals(["x", "xi[0]", "xi[1]", "xi[2]", "xi[4]", "y"])
    ['x', 'xi[0..2,4]', 'y']
    """
    order: list[str] = []
    indexed: dict[str, list[int]] = {}
    for name in names:
        match = _INDEXED.match(name)
        key = match["base"] + "[]" if match else name
        if key not in indexed:
            order.append(key)
            indexed[key] = []
        if match:
            indexed[key].append(int(match["index"]))
    return [f"{key[:-2]}[{_ranges(indexed[key])}]" if indexed[key] else key for key in order]


def signal_label(signals, max_chars: int = 28, max_lines: int = 3) -> list[str]:
    """The label of an arrow carrying ``signals``, as lines of text.

    Parameters
    ----------
    signals : iterable of str or (str, float)
        Signal names, optionally with the connection gain; a gain of -1 is
        shown as a leading minus, any other gain but 1 as ``0.5·name``.
    max_chars : int
        Longest line; groups are wrapped at ``", "``.
    max_lines : int
        When the wrapped label needs more lines, it becomes ``"<n> signals"``.

    Returns
    -------
    list of str
        The lines; empty for no signals.

    Examples
    --------
    >>> signal_label(["xi_c[%d]" % k for k in range(6)] + ["dxi_c[%d]" % k for k in range(6)])
    ['xi_c[0..5], dxi_c[0..5]']
    >>> signal_label([("y", -1.0)])
    ['-y']
    >>> signal_label(["s%d" % k for k in range(40)], max_lines=2)
    ['40 signals']
    """
    items = [(s, 1.0) if isinstance(s, str) else (str(s[0]), float(s[1])) for s in signals]
    # unique, in order
    seen: dict[tuple[str, float], None] = {}
    for item in items:
        seen.setdefault(item, None)
    items = list(seen)
    if not items:
        return []
    by_gain: dict[float, list[str]] = {}
    for name, gain in items:
        by_gain.setdefault(gain, []).append(name)
    groups: list[str] = []
    for gain, names in by_gain.items():
        if gain == 1.0:
            prefix = ""
        elif gain == -1.0:
            prefix = "-"
        else:
            prefix = f"{gain:.3g}·"
        groups += [prefix + g for g in compact_signals(names)]
    lines: list[str] = []
    for group in groups:
        if lines and len(lines[-1]) + 2 + len(group) <= max_chars:
            lines[-1] += ", " + group
        else:
            if lines:
                lines[-1] += ","
            lines.append(group)
    if len(lines) > max_lines or any(len(line) > max_chars + 8 for line in lines):
        return [f"{len(items)} signals"]
    return lines


# --------------------------------------------------------------------------- wiring
@dataclass
class _Wiring:
    """Subsystems and nonzero entries of the three interconnection maps."""

    name: str
    blocks: list
    inputs: list[str]
    outputs: list[str]
    connect: list[tuple[int, int, int, int, float]]  # src block, out, dst block, in, gain
    ext_in: list[tuple[int, int, int, float]]  # ext input, dst block, in, gain
    ext_out: list[tuple[int, int, str, int, float]]  # ext output, src block, kind, idx, gain


def _entries(matrix) -> list[tuple[int, int, float]]:
    coo = sp.coo_matrix(matrix)
    return [(int(r), int(c), float(v)) for r, c, v in zip(coo.row, coo.col, coo.data) if v != 0]


def _wiring(system) -> _Wiring:
    if isinstance(system, Diagram):
        connect, input_map, output_map = sparse_wiring(system)
        blocks, name = list(system.blocks), system.name
        inputs = [str(s) for s in system.inputs] if system.inputs else []
        outputs = [str(s) for s in system.outputs] if system.outputs else []
    elif isinstance(system, ct.InterconnectedSystem):
        blocks, name = list(system.syslist), system.name
        connect, input_map, output_map = system.connect_map, system.input_map, system.output_map
        inputs, outputs = list(system.input_labels), list(system.output_labels)
    else:
        kind = type(system).__name__
        label = getattr(system, "name", None)
        raise TypeError(
            f"block_diagram draws a ct.InterconnectedSystem (made by ct.interconnect) or a "
            f"formation_blocks Diagram; got a {kind}"
            + (f" {label!r}" if label else "")
            + ", which has no subsystems to draw: build it with ct.interconnect([block, ...])"
        )
    if not blocks:
        raise ValueError(f"{name}: the interconnection has no subsystems to draw")
    in_off = np.cumsum([0] + [b.ninputs for b in blocks])
    out_off = np.cumsum([0] + [b.noutputs for b in blocks])
    nin, nout = int(in_off[-1]), int(out_off[-1])

    def where(offsets, index):
        k = int(np.searchsorted(offsets, index, side="right") - 1)
        return k, int(index - offsets[k])

    conn = []
    for row, col, gain in _entries(connect):
        (kd, i), (ks, j) = where(in_off, row), where(out_off, col)
        conn.append((ks, j, kd, i, gain))
    ext_in = []
    for row, col, gain in _entries(input_map):
        kd, i = where(in_off, row)
        ext_in.append((col, kd, i, gain))
    ext_out = []
    for row, col, gain in _entries(output_map):
        if col < nout:
            ks, j = where(out_off, col)
            ext_out.append((row, ks, "output", j, gain))
        elif col < nout + nin:
            ks, j = where(in_off, col - nout)
            ext_out.append((row, ks, "input", j, gain))
    n_ext_in = max([e[0] for e in ext_in], default=-1) + 1
    n_ext_out = max([e[0] for e in ext_out], default=-1) + 1
    inputs = inputs + [f"u[{k}]" for k in range(len(inputs), n_ext_in)]
    outputs = outputs + [f"y[{k}]" for k in range(len(outputs), n_ext_out)]
    return _Wiring(name, blocks, inputs, outputs, conn, ext_in, ext_out)


# --------------------------------------------------------------------------- groups
@dataclass
class _Group:
    """One drawn box: a subsystem, or a family of identical numbered subsystems."""

    title: str
    members: list[int]
    numbers: list[int] | None  # member numbers of a family
    ninputs: int
    noutputs: int
    nstates: int

    @property
    def is_family(self) -> bool:
        return self.numbers is not None


_NUMBERED = re.compile(r"^(?P<prefix>.*\D)(?P<number>\d+)$")


def _groups(blocks, collapse) -> tuple[list[_Group], dict[int, int], dict[int, int]]:
    """Boxes to draw; block index -> group; block index -> member number."""
    if collapse == "auto":
        collapse = len(blocks) > 10
    families: dict[tuple, list[tuple[int, int]]] = defaultdict(list)
    if collapse:
        for k, b in enumerate(blocks):
            match = _NUMBERED.match(str(b.name))
            if match:
                key = (
                    match["prefix"],
                    tuple(b.input_labels),
                    tuple(b.output_labels),
                    b.nstates,
                )
                families[key].append((int(match["number"]), k))
    member_of: dict[int, tuple] = {}
    for key, members in families.items():
        if len(members) >= 2 and len({n for n, _ in members}) == len(members):
            for _, k in members:
                member_of[k] = key
    groups: list[_Group] = []
    group_of: dict[int, int] = {}
    number: dict[int, int] = {}
    done: set[tuple] = set()
    for k, b in enumerate(blocks):
        if k in member_of:
            key = member_of[k]
            if key in done:
                continue
            done.add(key)
            members = sorted(families[key])
            g = len(groups)
            groups.append(
                _Group(
                    title=f"{key[0]}{{i}}",
                    members=[m for _, m in members],
                    numbers=[n for n, _ in members],
                    ninputs=b.ninputs,
                    noutputs=b.noutputs,
                    nstates=b.nstates,
                )
            )
            for n, m in members:
                group_of[m], number[m] = g, n
        else:
            group_of[k] = len(groups)
            groups.append(_Group(str(b.name), [k], None, b.ninputs, b.noutputs, b.nstates))
    return groups, group_of, number


def _member_name(name: str, number: int | None) -> str:
    """``xi_nbr3[2]`` of member 3 -> ``xi_nbr{i}[2]``: the member's number made generic."""
    if number is None:
        return name
    match = _INDEXED.match(name)
    base, tail = (match["base"], f"[{match['index']}]") if match else (name, "")
    found = re.fullmatch(rf"(.*\D|){number}", base)
    if found and found[1] != "":
        return f"{found[1]}{{i}}{tail}"
    return name


# --------------------------------------------------------------------------- layout graph
@dataclass
class _Node:
    kind: str  # "block", "in", "out", "dummy"
    layer: int
    lines: list[str] = field(default_factory=list)
    group: _Group | None = None
    width: float = 0.0
    height: float = 0.0
    y: float = 0.0  # centre, y down
    x: float = 0.0  # left edge
    rank: float = 0.0  # order in its layer
    n_title: int = 1  # leading lines of ``lines`` in bold
    left: list[int] = field(default_factory=list)  # routes ending here
    right: list[tuple] = field(default_factory=list)  # port keys starting here
    port_y: dict = field(default_factory=dict)  # port key -> y


@dataclass
class _Route:
    kind: str  # "forward", "back", "in", "out"
    src: int
    dst: int
    label: list[str]
    nsignals: int
    chain: list[int] = field(default_factory=list)
    port: tuple = ()
    points: list[tuple[float, float]] = field(default_factory=list)


class _Layout:
    """Layered layout and orthogonal routing of one block diagram."""

    def __init__(
        self,
        wiring: _Wiring,
        collapse,
        show_counts: bool,
        show_inputs: bool,
        show_outputs: bool,
        terminals: str,
        signal_names: str,
        max_label_chars: int,
        max_label_lines: int,
        wrap_names: bool = True,
    ):
        self.wiring = wiring
        self.wrap_names = wrap_names
        self.show_counts = show_counts
        self.max_chars, self.max_lines = max_label_chars, max_label_lines
        groups, group_of, number = _groups(wiring.blocks, collapse)
        self.groups = groups
        self.nodes: list[_Node] = []
        self.routes: list[_Route] = []

        # ---- bundles between boxes
        blocks = wiring.blocks
        bundles: dict[tuple[int, int], list] = defaultdict(list)
        for ks, j, kd, i, gain in wiring.connect:
            src_name = blocks[ks].output_labels[j]
            dst_name = blocks[kd].input_labels[i]
            if signal_names == "destination":
                label = _member_name(dst_name, number.get(kd))
            else:
                label = _member_name(_member_name(src_name, number.get(ks)), number.get(kd))
            bundles[(group_of[ks], group_of[kd])].append((label, gain))
        ins: dict[int, set[int]] = defaultdict(set)  # ext input -> groups
        in_sig: dict[int, set[str]] = defaultdict(set)
        for e, kd, _, _ in wiring.ext_in:
            ins[e].add(group_of[kd])
            in_sig[e].add(_member_name(wiring.inputs[e], number.get(kd)))
        outs: dict[int, set[int]] = defaultdict(set)
        out_sig: dict[int, set[str]] = defaultdict(set)
        for e, ks, _, _, _ in wiring.ext_out:
            outs[e].add(group_of[ks])
            out_sig[e].add(_member_name(wiring.outputs[e], number.get(ks)))

        # ---- feedback edges from a breadth-first order; layers by longest path
        n = len(groups)
        succ: dict[int, set[int]] = defaultdict(set)
        pred: dict[int, set[int]] = defaultdict(set)
        for a, b in bundles:
            if a != b:
                succ[a].add(b)
                pred[b].add(a)
        fed = []
        for e in sorted(ins):
            fed += sorted(ins[e])
        order = self._bfs_order(n, succ, pred, fed)
        pos = {g: k for k, g in enumerate(order)}
        forward = {(a, b) for (a, b) in bundles if pos[a] < pos[b]}
        layer = dict.fromkeys(range(n), 0)
        for g in order:
            for a in pred[g]:
                if (a, g) in forward:
                    layer[g] = max(layer[g], layer[a] + 1)
        for g in reversed(order):  # pull sources towards their successors
            if not any((a, g) in forward for a in pred[g]):
                later = [layer[b] for b in succ[g] if (g, b) in forward]
                if later:
                    layer[g] = max(layer[g], min(later) - 1)
        self.order = order

        # ---- nodes
        for g, group in enumerate(groups):
            self.nodes.append(_Node("block", layer[g], group=group, rank=pos[g]))
        last = max(layer.values())
        for (a, b), signals in bundles.items():
            kind = "forward" if (a, b) in forward else "back"
            label = signal_label(signals, self.max_chars, self.max_lines)
            self.routes.append(_Route(kind, a, b, label, len(set(signals))))
        if show_inputs:
            by_targets: dict[frozenset, list[int]] = defaultdict(list)
            for e in sorted(ins):
                by_targets[frozenset(ins[e])].append(e)
            for targets, exts in by_targets.items():
                names = [s for e in exts for s in sorted(in_sig[e])]
                lines = signal_label(names, self.max_chars, self.max_lines)
                lyr = -1 if terminals == "edge" else min(layer[t] for t in targets) - 1
                t = len(self.nodes)
                rank = min(pos[g] for g in targets) - 0.5
                self.nodes.append(_Node("in", lyr, lines=lines, rank=rank))
                for g in sorted(targets, key=pos.get):
                    self.routes.append(_Route("in", t, g, [], len(names)))
        if show_outputs:
            by_sources: dict[frozenset, list[int]] = defaultdict(list)
            for e in sorted(outs):
                by_sources[frozenset(outs[e])].append(e)
            for sources, exts in by_sources.items():
                names = [s for e in exts for s in sorted(out_sig[e])]
                lines = signal_label(names, self.max_chars, self.max_lines)
                lyr = last + 1 if terminals == "edge" else max(layer[s] for s in sources) + 1
                t = len(self.nodes)
                rank = max(pos[g] for g in sources) + 0.5
                self.nodes.append(_Node("out", lyr, lines=lines, rank=rank))
                for g in sorted(sources, key=pos.get):
                    self.routes.append(_Route("out", g, t, [], len(names)))
        # dummies for edges spanning several columns
        for route in self.routes:
            if route.kind == "back":
                route.chain = [route.src, route.dst]
                continue
            a, b = route.src, route.dst
            chain = [a]
            for lyr in range(self.nodes[a].layer + 1, self.nodes[b].layer):
                chain.append(len(self.nodes))
                self.nodes.append(_Node("dummy", lyr, rank=self.nodes[a].rank + 0.25))
            chain.append(b)
            route.chain = chain

    @staticmethod
    def _bfs_order(n, succ, pred, fed) -> list[int]:
        """Breadth-first order from the sources of the flow (or the fed boxes)."""
        order: list[int] = []
        seen: set[int] = set()
        while len(order) < n:
            rest = [g for g in range(n) if g not in seen]
            seeds = [g for g in rest if not (pred[g] - {g}) - seen] or [
                g for g in dict.fromkeys(fed) if g not in seen
            ]
            seeds = seeds or [min(rest, key=lambda g: (len(pred[g] - seen), g))]
            queue = list(dict.fromkeys(seeds))
            seen.update(queue)
            while queue:
                g = queue.pop(0)
                order.append(g)
                for b in sorted(succ[g]):
                    if b not in seen:
                        seen.add(b)
                        queue.append(b)
        return order

    # ------------------------------------------------------------------ geometry
    def run(self) -> None:
        self._order_layers()
        self._size_nodes()
        self._place_y()
        self._channels()
        self._ports()
        self._align_ports()
        self._straighten_terminals()
        self._straighten_dummies()
        self._lanes_and_x()
        self._paths()

    def _layers(self) -> dict[int, list[int]]:
        layers: dict[int, list[int]] = defaultdict(list)
        for k, node in enumerate(self.nodes):
            layers[node.layer].append(k)
        for lyr in layers:
            layers[lyr].sort(key=lambda k: self.nodes[k].rank)
        return dict(sorted(layers.items()))

    def _segments(self) -> list[tuple[int, int]]:
        """Hops between neighbouring columns of every forward arrow (through dummies)."""
        hops = []
        for route in self.routes:
            if route.kind != "back":
                hops += list(zip(route.chain, route.chain[1:]))
        return hops

    def _order_layers(self) -> None:
        """Barycentre sweeps, keeping the order with the fewest crossings."""
        segs = self._segments()
        up, down = defaultdict(list), defaultdict(list)
        for a, b in segs:
            down[a].append(b)
            up[b].append(a)
        layers = self._layers()

        def crossings() -> int:
            total = 0
            rank = {k: self.nodes[k].rank for k in range(len(self.nodes))}
            by_layer = defaultdict(list)
            for a, b in segs:
                by_layer[self.nodes[a].layer].append((rank[a], rank[b]))
            for edges in by_layer.values():
                for i in range(len(edges)):
                    for j in range(i + 1, len(edges)):
                        if (edges[i][0] - edges[j][0]) * (edges[i][1] - edges[j][1]) < 0:
                            total += 1
            return total

        def renumber():
            for ks in layers.values():
                for r, k in enumerate(ks):
                    self.nodes[k].rank = r

        renumber()
        best, best_ranks = crossings(), [n.rank for n in self.nodes]
        keys = list(layers)
        for sweep in range(8):
            seq = keys if sweep % 2 == 0 else keys[::-1]
            nbrs = up if sweep % 2 == 0 else down
            for lyr in seq:
                ks = layers[lyr]

                def bary(k, nbrs=nbrs):
                    ranks = [self.nodes[m].rank for m in nbrs[k]]
                    return sum(ranks) / len(ranks) if ranks else self.nodes[k].rank

                ks.sort(key=lambda k: (bary(k), self.nodes[k].rank))
                for r, k in enumerate(ks):
                    self.nodes[k].rank = r
            c = crossings()
            if c < best:
                best, best_ranks = c, [n.rank for n in self.nodes]
        for node, r in zip(self.nodes, best_ranks):
            node.rank = r
        self.layers = self._layers()

    def _label_height(self, lines) -> float:
        return len(lines) * _FONT_SIGNAL * _LINE if lines else 0.0

    def _size_nodes(self) -> None:
        for r, route in enumerate(self.routes):
            if route.kind == "back":
                route.port = ("back", route.src)
            elif self.nodes[route.src].kind == "in":
                route.port = ("in", route.src)
            else:
                route.port = ("route", r)
            src = self.nodes[route.src]
            if route.port not in src.right:
                src.right.append(route.port)
            self.nodes[route.dst].left.append(r)
        for node in self.nodes:
            if node.kind == "block":
                g = node.group
                node.lines = _wrap_name(g.title) if self.wrap_names else [g.title]
                node.n_title = len(node.lines)
                if g.is_family:
                    node.lines.append(f"i = {_ranges(g.numbers).replace(',', ', ')}")
                if self.show_counts:
                    states = _plural(g.nstates, "state") if g.nstates else "static"
                    node.lines.append(f"{g.ninputs} in · {g.noutputs} out · {states}")
                nt = node.n_title
                w = max(
                    _lines_width(node.lines[:nt], _FONT_BOX, weight="bold"),
                    _lines_width(node.lines[nt:], _FONT_SMALL),
                )
                text_h = nt * _FONT_BOX * _LINE + len(node.lines[nt:]) * _FONT_SMALL * _LINE
                left = sum(
                    max(_SLOT, self._label_height(self.routes[r].label) + 4) for r in node.left
                )
                right = _SLOT * len(node.right)
                node.width = max(_MIN_BOX_W, w + 2 * _PAD_BOX)
                node.height = max(_MIN_BOX_H, text_h + 2 * _PAD_BOX, left + 6, right + 6)
                if g.is_family:
                    node.width += 2 * _STACK
                    node.height += 2 * _STACK
            elif node.kind in ("in", "out"):
                node.width = _lines_width(node.lines, _FONT_TERMINAL, _MONO) + 4
                node.height = max(_SLOT, len(node.lines) * _FONT_TERMINAL * _LINE)
            else:
                node.width, node.height = 0.0, _SLOT * 0.6

    def _sep(self, a: int, b: int) -> float:
        na, nb = self.nodes[a], self.nodes[b]
        return (na.height + nb.height) / 2 + max(_SEP[na.kind], _SEP[nb.kind])

    @staticmethod
    def _isotonic(values: list[float]) -> list[float]:
        blocks: list[list[float]] = []
        for v in values:
            blocks.append([v, 1.0])
            while (
                len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] > blocks[-1][0] / blocks[-1][1]
            ):
                s, c = blocks.pop()
                blocks[-1][0] += s
                blocks[-1][1] += c
        out: list[float] = []
        for s, c in blocks:
            out += [s / c] * int(c)
        return out

    def _place_layer(self, ks: list[int], desired: list[float]) -> None:
        offsets = [0.0]
        for a, b in zip(ks, ks[1:]):
            offsets.append(offsets[-1] + self._sep(a, b))
        z = self._isotonic([d - o for d, o in zip(desired, offsets)])
        for k, zk, o in zip(ks, z, offsets):
            self.nodes[k].y = zk + o

    def _place_y(self) -> None:
        """Order-preserving least-squares alignment with the neighbours, in sweeps."""
        up, down = defaultdict(list), defaultdict(list)
        for a, b in self._segments():
            down[a].append(b)
            up[b].append(a)
        for ks in self.layers.values():
            self._place_layer(ks, [0.0] * len(ks))
            mid = (self.nodes[ks[0]].y + self.nodes[ks[-1]].y) / 2
            for k in ks:
                self.nodes[k].y -= mid
        keys = list(self.layers)
        for sweep in range(16):
            if sweep < 12:
                seq = keys if sweep % 2 == 0 else keys[::-1]
                sides = [up] if sweep % 2 == 0 else [down]
            else:
                seq, sides = keys, [up, down]
            for lyr in seq:
                ks = self.layers[lyr]
                desired = []
                for k in ks:
                    ys = [self.nodes[m].y for side in sides for m in side[k]]
                    if not ys:
                        ys = [self.nodes[m].y for side in (up, down) for m in side[k]]
                    desired.append(sum(ys) / len(ys) if ys else self.nodes[k].y)
                self._place_layer(ks, desired)
        top = min(n.y - n.height / 2 for n in self.nodes)
        for node in self.nodes:
            node.y -= top
        self.top = 0.0
        self.bottom = max(n.y + n.height / 2 for n in self.nodes)

    def _channels(self) -> None:
        """A return channel above or below the diagram for each feedback bus."""
        buses: dict[int, list[int]] = defaultdict(list)
        for r, route in enumerate(self.routes):
            if route.kind == "back":
                buses[route.src].append(r)
        mid = (self.top + self.bottom) / 2
        side: dict[int, str] = {}
        for src, rs in buses.items():
            ys = [self.nodes[src].y] + [self.nodes[self.routes[r].dst].y for r in rs]
            side[src] = "top" if sum(ys) / len(ys) < mid else "bottom"
        self.buses, self.bus_side = buses, side
        self.channel_y: dict[int, float] = {}
        for where in ("top", "bottom"):
            mine = [s for s in buses if side[s] == where]
            span = {
                s: self.nodes[s].layer
                - min(self.nodes[self.routes[r].dst].layer for r in buses[s])
                for s in mine
            }
            for k, s in enumerate(sorted(mine, key=lambda s: (span[s], self.nodes[s].y))):
                off = _GAP_MARGIN + 4 + k * _CHANNEL
                self.channel_y[s] = self.top - off if where == "top" else self.bottom + off
        self.n_top = sum(1 for s in buses if side[s] == "top")
        self.n_bottom = sum(1 for s in buses if side[s] == "bottom")

    def _other_end_y(self, route: _Route, at_source: bool) -> float:
        if route.kind == "back":
            return self.channel_y[route.src]
        if at_source:
            return self.nodes[route.chain[1]].y
        return self.nodes[route.chain[-2]].y

    def _ports(self) -> None:
        for node in self.nodes:
            if node.kind == "dummy":
                continue
            # right side
            keys = node.right

            def right_key(key):
                rs = [r for r in self.routes if r.port == key]
                return sum(self._other_end_y(r, True) for r in rs) / len(rs)

            keys.sort(key=right_key)
            self._spread(node, keys, [0.0] * len(keys), "right")
            # left side
            node.left.sort(key=lambda r: self._other_end_y(self.routes[r], False))
            heights = [self._label_height(self.routes[r].label) for r in node.left]
            self._spread(node, node.left, heights, "left")

    def _spread(self, node: _Node, keys, label_heights, side: str) -> None:
        if not keys:
            return
        inner = node.height - (2 * _STACK if node.group and node.group.is_family else 0)
        top = node.y - node.height / 2 + (2 * _STACK if node.group and node.group.is_family else 0)
        if node.kind in ("in", "out"):
            for key in keys:
                node.port_y[(side, key)] = node.y
            return
        if len(keys) == 1:  # one port: at the centre, unless its label would stick out
            node.port_y[(side, keys[0])] = max(top + inner / 2, top + label_heights[0] + 3)
            return
        slots = [max(_SLOT, h + 4) for h in label_heights]
        extra = max(inner - 6 - sum(slots), 0.0) / len(slots)
        y = top + 3
        for key, slot, h in zip(keys, slots, label_heights):
            span = slot + extra
            node.port_y[(side, key)] = y + span / 2 + h / 2
            y += span

    def _shift_room(self, ks: list[int], pos: int) -> tuple[float, float]:
        """How far node ``ks[pos]`` can move up (negative) and down in its column."""
        k = ks[pos]
        node = self.nodes[k]
        lo = self.top + node.height / 2 - node.y
        hi = self.bottom - node.height / 2 - node.y
        if pos > 0:
            lo = max(lo, self.nodes[ks[pos - 1]].y + self._sep(ks[pos - 1], k) - node.y)
        if pos + 1 < len(ks):
            hi = min(hi, self.nodes[ks[pos + 1]].y - self._sep(k, ks[pos + 1]) - node.y)
        return lo, hi

    def _align_ports(self) -> None:
        """Shift boxes so that arrows between neighbouring columns run straight."""
        for _ in range(3):
            for ks in self.layers.values():
                for pos, k in enumerate(ks):
                    node = self.nodes[k]
                    if node.kind != "block":
                        continue
                    offsets = []
                    for r, route in enumerate(self.routes):
                        if route.kind == "back" or len(route.chain) != 2:
                            continue
                        a, b = self.nodes[route.src], self.nodes[route.dst]
                        if b.kind == "dummy" or a.kind == "dummy":
                            continue
                        ya = a.port_y[("right", route.port)]
                        yb = b.port_y[("left", r)]
                        if route.dst == k and a.kind == "block":
                            offsets.append((ya - yb, route.nsignals))
                        elif route.src == k and b.kind == "block":
                            offsets.append((yb - ya, route.nsignals))
                    offsets = [o for o in offsets if abs(o[0]) < 24]
                    if not offsets:
                        continue
                    # the offset that straightens one arrow and moves the others least
                    delta = min(
                        offsets, key=lambda c: (sum(abs(o - c[0]) for o, _ in offsets), -c[1])
                    )[0]
                    lo, hi = self._shift_room(ks, pos)
                    delta = min(max(delta, lo), hi)
                    if abs(delta) > 1e-9:
                        node.y += delta
                        for key in node.port_y:
                            node.port_y[key] += delta

    def _straighten_dummies(self) -> None:
        """Run a long arrow level through its intermediate columns, where there is room."""
        where = {k: (lyr, pos) for lyr, ks in self.layers.items() for pos, k in enumerate(ks)}
        for r, route in enumerate(self.routes):
            dummies = route.chain[1:-1]
            if route.kind == "back" or not dummies:
                continue
            ends = [
                self.nodes[route.chain[0]].port_y[("right", route.port)],
                self.nodes[route.chain[-1]].port_y[("left", r)],
            ]
            for target in ends:
                ok = True
                for k in dummies:
                    lyr, pos = where[k]
                    lo, hi = self._shift_room(self.layers[lyr], pos)
                    delta = target - self.nodes[k].y
                    ok = ok and lo - 1e-9 <= delta <= hi + 1e-9
                if ok:
                    for k in dummies:
                        self.nodes[k].y = target
                    break

    def _straighten_terminals(self) -> None:
        """Move a terminal with one arrow level with the port it joins, where there is room."""
        for ks in self.layers.values():
            for pos, k in enumerate(ks):
                node = self.nodes[k]
                if node.kind not in ("in", "out"):
                    continue
                mine = [
                    (r, route)
                    for r, route in enumerate(self.routes)
                    if k in (route.src, route.dst)
                ]
                if len(mine) != 1 or len(mine[0][1].chain) != 2:
                    continue
                r, route = mine[0]
                if node.kind == "out":
                    other = self.nodes[route.src]
                    target = other.port_y[("right", route.port)]
                else:
                    other = self.nodes[route.dst]
                    target = other.port_y[("left", r)]
                lo = self.top + node.height / 2
                hi = self.bottom - node.height / 2
                if pos > 0:
                    lo = max(lo, self.nodes[ks[pos - 1]].y + self._sep(ks[pos - 1], k))
                if pos + 1 < len(ks):
                    hi = min(hi, self.nodes[ks[pos + 1]].y - self._sep(k, ks[pos + 1]))
                if lo <= target <= hi:
                    node.y = target
                    for key in node.port_y:
                        node.port_y[key] = target

    # ------------------------------------------------------------------ lanes and x
    def _lanes_and_x(self) -> None:
        """Vertical tracks in each gap, then the x of every column."""
        requests: dict[int, dict] = defaultdict(dict)  # gap (layer to its right) -> key -> req

        def request(gap, key, y_from, y_to):
            req = requests[gap].setdefault(key, {"from": y_from, "to": []})
            req["to"].append(y_to)

        for r, route in enumerate(self.routes):
            if route.kind == "back":
                src, dst = self.nodes[route.src], self.nodes[route.dst]
                ych = self.channel_y[route.src]
                request(src.layer + 1, ("bx", route.src), src.port_y[("right", route.port)], ych)
                request(dst.layer, ("be", route.src, dst.layer), ych, dst.port_y[("left", r)])
                continue
            chain = route.chain
            y = self.nodes[chain[0]].port_y[("right", route.port)]
            for h in range(len(chain) - 1):
                b = self.nodes[chain[h + 1]]
                y_to = b.port_y[("left", r)] if h == len(chain) - 2 else b.y
                key = (route.port, h) if h == 0 else ("route", r, h)
                request(b.layer, key, y, y_to)
                y = y_to
        self.lane_x: dict[tuple[int, tuple], float | None] = {}
        layers = list(self.layers)
        first, last = layers[0], layers[-1]
        gaps = range(first, last + 2)
        ncols = {g: 0 for g in gaps}
        pending: dict[int, list[tuple]] = {}  # gap -> keys of its vertical tracks, left to right
        for g in gaps:
            reqs = requests.get(g, {})
            needing = []
            for key, req in reqs.items():
                ys = [req["from"], *req["to"]]
                if max(ys) - min(ys) > 0.5:
                    far = max(req["to"], key=lambda v: abs(v - req["from"]))
                    mid = (req["from"] + far) / 2
                    down = far > req["from"]
                    needing.append((0 if down else 1, -mid if down else mid, key))
                else:
                    self.lane_x[(g, key)] = None
            needing.sort()
            ncols[g] = len(needing)
            pending[g] = [key for _, _, key in needing]
        # label zone: widest label ending at a box of the column
        label_w = defaultdict(float)
        for route in self.routes:
            if route.label:
                w = _lines_width(route.label, _FONT_SIGNAL, _MONO) + _ARROW + 5
                label_w[self.nodes[route.dst].layer] = max(label_w[self.nodes[route.dst].layer], w)
        col_w = {
            lyr: max([self.nodes[k].width for k in ks] + [0.0]) for lyr, ks in self.layers.items()
        }
        x = _MARGIN
        self.col_x: dict[int, float] = {}
        for g in gaps:
            lanes_start = x + _GAP_MARGIN * 0.5
            for k, key in enumerate(pending[g]):
                self.lane_x[(g, key)] = lanes_start + (k + 0.5) * _LANE
            x = lanes_start + ncols[g] * _LANE + _GAP_MARGIN * 0.5
            if g in self.layers:
                x += max(label_w[g], _GAP_MARGIN + _ARROW)
                self.col_x[g] = x
                x += col_w[g]
        self.width = x + _MARGIN
        self.col_w = col_w
        for lyr, ks in self.layers.items():
            for k in ks:
                node = self.nodes[k]
                if node.kind == "in":
                    node.x = self.col_x[lyr] + col_w[lyr] - node.width
                elif node.kind == "out":
                    node.x = self.col_x[lyr]
                elif node.kind == "dummy":
                    node.x = self.col_x[lyr]
                    node.width = col_w[lyr]
                else:
                    node.x = self.col_x[lyr] + (col_w[lyr] - node.width) / 2

    def _right_edge(self, node: _Node) -> float:
        if node.group is not None and node.group.is_family:
            return node.x + node.width - 2 * _STACK
        return node.x + node.width

    def _paths(self) -> None:
        for r, route in enumerate(self.routes):
            if route.kind == "back":
                src, dst = self.nodes[route.src], self.nodes[route.dst]
                ys = src.port_y[("right", route.port)]
                yd = dst.port_y[("left", r)]
                ych = self.channel_y[route.src]
                xe = self.lane_x[(src.layer + 1, ("bx", route.src))]
                xi = self.lane_x[(dst.layer, ("be", route.src, dst.layer))]
                route.points = [
                    (self._right_edge(src), ys),
                    (xe, ys),
                    (xe, ych),
                    (xi, ych),
                    (xi, yd),
                    (dst.x, yd),
                ]
                continue
            chain = route.chain
            a = self.nodes[chain[0]]
            y = a.port_y[("right", route.port)]
            pts = [(self._right_edge(a), y)]
            for h in range(len(chain) - 1):
                b = self.nodes[chain[h + 1]]
                y_to = b.port_y[("left", r)] if h == len(chain) - 2 else b.y
                key = (route.port, h) if h == 0 else ("route", r, h)
                xl = self.lane_x[(b.layer, key)]
                if xl is not None:
                    pts += [(xl, y), (xl, y_to)]
                    y = y_to  # else: level within half a point, stay level
            pts.append((self.nodes[chain[-1]].x, y))
            route.points = pts


# --------------------------------------------------------------------------- drawing
class BlockDiagramFigure(Figure):
    """A matplotlib Figure holding a block diagram, with notebook conveniences.

    It is an ordinary :class:`matplotlib.figure.Figure` (``savefig`` and all),
    not registered with pyplot, so a notebook shows it exactly once: when it
    is the value of a cell. It adds :meth:`save` and ``_repr_svg_`` (crisp,
    zoomable display in Jupyter).
    """

    def save(self, filename, dpi: float = 150, **kwargs) -> Path:
        """Write the diagram; the format follows the extension (``.svg``, ``.png``, ``.pdf``).

        SVG keeps every label as a ``<text>`` element and PDF embeds the font
        (:data:`VECTOR_TEXT`), so labels stay editable and searchable.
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


def _draw(
    layout: _Layout, ax: Axes, title: str, subtitle: str, legend: bool, scale: float = 1.0
) -> None:
    """Draw ``layout`` into ``ax``; ``scale`` multiplies font sizes and line widths."""

    def Y(y):  # layout is y-down
        return -y

    nodes, routes = layout.nodes, layout.routes
    # routes first (under the boxes)
    for route in routes:
        color = _COLOR[route.kind]
        lw = min(0.9 + 0.32 * math.log2(max(route.nsignals, 1)), 2.4)
        xs = [p[0] for p in route.points]
        ys = [Y(p[1]) for p in route.points]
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
    # branch points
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
    for x, y in dots:
        ax.plot([x], [Y(y)], "o", ms=3.2 * scale, color="#444444", zorder=3.5)
    # boxes and terminals
    for node in nodes:
        if node.kind == "block":
            g = node.group
            w, h = node.width, node.height
            x0, y_top = node.x, node.y - h / 2
            if g.is_family:
                w, h = w - 2 * _STACK, h - 2 * _STACK
                y_top += 2 * _STACK
                for s in (2, 1):
                    ax.add_patch(
                        FancyBboxPatch(
                            (x0 + s * _STACK, Y(y_top - s * _STACK + h)),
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
                    (x0, Y(y_top + h)),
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
                    Y(y),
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
                    Y(y),
                    line,
                    ha="center",
                    va="center",
                    fontsize=_FONT_SMALL * scale,
                    color="#4a5a6a",
                    zorder=6,
                )
                y += _FONT_SMALL * _LINE
        elif node.kind in ("in", "out"):
            color = _COLOR[node.kind]
            if node.kind == "in":
                x, ha = node.x + node.width - 2, "right"
            else:
                x, ha = node.x + 2, "left"
            ax.text(
                x,
                Y(node.y),
                "\n".join(node.lines),
                ha=ha,
                va="center",
                fontsize=_FONT_TERMINAL * scale,
                family=_MONO,
                color=color,
                linespacing=1.1,
                zorder=6,
            )
    # title, legend, frame
    top = layout.top - (_GAP_MARGIN + 4 + layout.n_top * _CHANNEL if layout.n_top else 0)
    bottom = layout.bottom + (
        _GAP_MARGIN + 4 + layout.n_bottom * _CHANNEL if layout.n_bottom else 0
    )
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
            Y(y),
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
            Y(y),
            subtitle,
            ha="center",
            va="center",
            fontsize=_FONT_SMALL * scale,
            color="#4a5a6a",
        )
    y_bottom = bottom + _MARGIN
    width = layout.width
    if legend:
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
                        Line2D([x, x + 16], [Y(y_leg)] * 2, color=_COLOR[kind], lw=1.4 * scale)
                    )
                    tx = x + 20
                else:
                    tx = x
                ax.text(
                    tx,
                    Y(y_leg),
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
    y_head = top - _MARGIN - head
    ax.set_xlim(0, width)
    ax.set_ylim(Y(y_bottom), Y(y_head - _MARGIN * 0.3))
    ax.set_axis_off()
    layout.extent = (width, y_bottom - (y_head - _MARGIN * 0.3))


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
    sys : control.InterconnectedSystem or formation_blocks.diagram.Diagram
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
    signal_names : {"source", "destination"}
        Label arrows with the names of the outputs that drive them (default)
        or of the inputs they drive.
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
    if signal_names not in ("source", "destination"):
        raise ValueError(f"signal_names = {signal_names!r}: choose 'source' or 'destination'")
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
        fig = BlockDiagramFigure(figsize=(4, 3))
        ax = fig.add_axes((0, 0, 1, 1))
        _draw(layout, ax, title, subtitle, legend)
        w, h = layout.extent
        fig.set_size_inches(w / 72, h / 72)
    else:
        fig = ax.figure
        _draw(layout, Figure().add_subplot(), title, subtitle, legend)  # measure only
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


# --------------------------------------------------------------------------- thesis figures
def reference_controller_structure(
    name: str = "reference_controller_structure", **controller_kwargs
) -> ct.InterconnectedSystem:
    """The structure of Figure 4.7: reference trajectory into the reference controller.

    The trajectory's ``xi_r``, ``dxi_r``, ``ddxi_r`` drive the controller;
    the formation's extreme points ``d_max``, ``d_min`` are external inputs and
    every controller output is an external output.

    Parameters
    ----------
    **controller_kwargs
        Arguments of :func:`formation_blocks.reference_controller`.

    Returns
    -------
    control.InterconnectedSystem
    """
    from .reference_control import reference_controller
    from .trajectory import reference_trajectory

    trajectory = reference_trajectory()
    controller = reference_controller(**controller_kwargs)
    connections = [
        [f"{controller.name}.{s}", f"{trajectory.name}.{s}"] for s in trajectory.output_labels
    ]
    extremes = [s for s in controller.input_labels if s.startswith(("d_max", "d_min"))]
    return ct.interconnect(
        [trajectory, controller],
        connections=connections,
        inplist=[f"{controller.name}.{s}" for s in extremes],
        inputs=extremes,
        outlist=[f"{controller.name}.{s}" for s in controller.output_labels],
        outputs=list(controller.output_labels),
        name=name,
    )


def reference_controller_internals(
    name: str = "reference_controller_internals", **controller_kwargs
) -> ct.InterconnectedSystem:
    """Figure 4.7 with the inside of the reference controller drawn as blocks.

    The block :func:`formation_blocks.reference_controller` is one system; here
    its parts are separate python-control blocks wired as the thesis's
    schematic shows them:

    * ``pd_law_4_16``: the PD (4.16), ``u_r = ddxi_r + kd (dxi_r - dxi_c) + kp (xi_r - xi_c)``;
    * ``point_velocities_4_10``: the velocities ``v1, v2`` of the extreme points
      ``d_max, d_min`` (4.10)-(4.13), where the limits are evaluated (ERRATA C6);
    * ``limits_3_61_3_66``: the acceleration corridor of each point;
    * ``correction_qp_4_19_4_38``: the QP, the smallest ``c_a`` that keeps
      both points in their corridors;
    * ``double_integrator``: ``ddxi_c = u_r + c_a``, the controlled reference
      ``xi_c, dxi_c`` fed back to the PD and the QP.

    Every block evaluates the library's own functions, so the system also
    simulates (slowly: the parts are not compiled together); it exists to be
    drawn (``block_diagram``, ``docs/_static/diagrams/fig4_7_reference_controller.svg``).

    Parameters
    ----------
    name : str
        Name of the interconnection.
    **controller_kwargs
        ``quad_params``, ``params`` (:class:`ReferenceControllerParams`),
        ``limits_velocity``, ``solver`` as for :func:`formation_blocks.reference_controller`.

    Returns
    -------
    control.InterconnectedSystem
    """
    from .params import QuadrotorParams, ReferenceControllerParams
    from .reference_control import required_acceleration, solve_correction
    from .trajectory import reference_trajectory
    from .vehicle_model import acceleration_limits

    quad = controller_kwargs.get("quad_params") or QuadrotorParams()
    gains = controller_kwargs.get("params") or ReferenceControllerParams()
    vec = _vector_names
    trajectory = reference_trajectory()
    pd = ct.nlsys(
        None,
        lambda t, x, u, p: (
            u[12:18] + gains.kd * (u[6:12] - u[24:30]) + gains.kp * (u[0:6] - u[18:24])
        ),
        inputs=vec("xi_r", 6)
        + vec("dxi_r", 6)
        + vec("ddxi_r", 6)
        + vec("xi_c", 6)
        + vec("dxi_c", 6),
        outputs=vec("u_r", 6),
        name="pd_law_4_16",
    )  # (4.16), ERRATA E5

    def velocities(t, x, u, p):
        xi, dxi = u[0:6], u[6:12]
        return np.r_[
            required_acceleration(xi, dxi, np.zeros(6), u[12:15])[1],
            required_acceleration(xi, dxi, np.zeros(6), u[15:18])[1],
        ]  # (4.10)-(4.13)

    points = ct.nlsys(
        None,
        velocities,
        inputs=vec("xi_c", 6) + vec("dxi_c", 6) + vec("d_max", 3) + vec("d_min", 3),
        outputs=vec("v1", 3) + vec("v2", 3),
        name="point_velocities_4_10",
    )

    def corridor(t, x, u, p):
        (pos1, neg1), (pos2, neg2) = (
            acceleration_limits(quad, u[:3]),
            acceleration_limits(quad, u[3:]),
        )
        return np.r_[pos1, neg1, pos2, neg2]  # (3.61)-(3.66)

    limits = ct.nlsys(
        None,
        corridor,
        inputs=vec("v1", 3) + vec("v2", 3),
        outputs=vec("a_pos1", 3) + vec("a_neg1", 3) + vec("a_pos2", 3) + vec("a_neg2", 3),
        name="limits_3_61_3_66",
    )
    options = {
        k: controller_kwargs[k] for k in ("limits_velocity", "solver") if k in controller_kwargs
    }
    qp = ct.nlsys(
        None,
        lambda t, x, u, p: (
            solve_correction(
                u[6:12],
                u[12:18],
                u[0:6],
                u[18:21],
                u[21:24],
                quad_params=quad,
                params=gains,
                **options,
            ).c_a
        ),  # (4.19)-(4.38); it evaluates the corridor itself from the same velocities
        inputs=vec("u_r", 6)
        + vec("xi_c", 6)
        + vec("dxi_c", 6)
        + vec("d_max", 3)
        + vec("d_min", 3)
        + vec("a_pos1", 3)
        + vec("a_neg1", 3)
        + vec("a_pos2", 3)
        + vec("a_neg2", 3),
        outputs=vec("c_a", 6),
        name="correction_qp_4_19_4_38",
    )
    integrator = ct.nlsys(
        lambda t, x, u, p: np.r_[x[6:12], u[0:6] + u[6:12]],  # ddxi_c = u_r + c_a
        lambda t, x, u, p: x,
        inputs=vec("u_r", 6) + vec("c_a", 6),
        outputs=vec("xi_c", 6) + vec("dxi_c", 6),
        states=vec("xi_c", 6) + vec("dxi_c", 6),
        name="double_integrator",
    )
    blocks = [trajectory, pd, points, limits, qp, integrator]
    extremes = vec("d_max", 3) + vec("d_min", 3)
    return ct.interconnect(
        blocks,
        inplist=[[f"{b.name}.{s}" for b in (points, qp)] for s in extremes],
        inputs=extremes,
        outlist=vec("double_integrator.xi_c", 6)
        + vec("double_integrator.dxi_c", 6)
        + vec("correction_qp_4_19_4_38.c_a", 6),
        outputs=vec("xi_c", 6) + vec("dxi_c", 6) + vec("c_a", 6),
        name=name,
    )


def _vector_names(base: str, n: int) -> list[str]:
    return [f"{base}[{k}]" for k in range(n)]


def plain_feedback_example(name: str = "feedback") -> ct.InterconnectedSystem:
    """A plain python-control loop: summing junction, PI controller and plant.

    ``e = r - y``, ``C(s) = (2s + 1)/s``, ``P(s) = 1/(s + 1)^2``.
    """
    plant = ct.tf2ss(ct.tf([1], [1, 2, 1]), inputs="u", outputs="y", name="plant")
    controller = ct.tf2ss(ct.tf([2, 1], [1, 0]), inputs="e", outputs="u", name="controller")
    error = ct.summing_junction(["r", "-y"], "e", name="error")
    return ct.interconnect([error, controller, plant], inputs="r", outputs="y", name=name)


def save_thesis_diagrams(folder="docs/_static/diagrams") -> list[Path]:
    """Draw Figures 3.4, 4.3 (stacked and in full), 4.7 and a plain loop as SVG and PNG.

    Returns
    -------
    list of Path
        The files written.
    """
    from .formation import formation_system
    from .vehicle_control import closed_loop_vehicle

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
    for path in save_thesis_diagrams(*_sys.argv[1:2]):
        print(path)
