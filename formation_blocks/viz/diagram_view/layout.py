"""Layered (Sugiyama-style) placement of the boxes: order, layers, sizes, heights.

:class:`_Placement` puts every box in a column and at a height; the routing of the
arrows between them is :mod:`.routing`.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

from formation_blocks.viz.diagram_view._style import (
    _FONT_BOX,
    _FONT_SIGNAL,
    _FONT_SMALL,
    _FONT_TERMINAL,
    _LINE,
    _MIN_BOX_H,
    _MIN_BOX_W,
    _MONO,
    _PAD_BOX,
    _SEP,
    _SLOT,
    _STACK,
    _lines_width,
    _plural,
    _wrap_name,
)
from formation_blocks.viz.diagram_view.wiring import (
    _Group,
    _groups,
    _member_name,
    _ranges,
    _Wiring,
    signal_label,
)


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


class _Placement:
    """Layered placement of one block diagram; :class:`.routing._Layout` adds the arrows."""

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
            label = (
                []
                if signal_names == "none"
                else signal_label(signals, self.max_chars, self.max_lines)
            )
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
