"""Orthogonal routing of the arrows: ports, lanes in the gaps, feedback channels, paths."""

from __future__ import annotations

from collections import defaultdict

from formation_blocks.viz.diagram_view._style import (
    _ARROW,
    _CHANNEL,
    _FONT_SIGNAL,
    _GAP_MARGIN,
    _LANE,
    _MARGIN,
    _MONO,
    _SLOT,
    _STACK,
    _lines_width,
)
from formation_blocks.viz.diagram_view.layout import _Node, _Placement, _Route


class _Layout(_Placement):
    """Layered layout and orthogonal routing of one block diagram."""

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
