"""Wiring analysis: which signals go from which box to which, grouped and labelled.

Reads an ``InterconnectedSystem`` (``connect_map``, ``input_map``, ``output_map``) or a
:class:`~formation_blocks.core.diagram.Diagram` (:func:`~formation_blocks.core.diagram.sparse_wiring`)
into :class:`_Wiring`; groups repeated blocks (``vehicle1`` ... ``vehicle6``) for stacking;
compacts signal lists into labels (``xi[0..5]``).
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.sparse as sp

from formation_blocks.core.diagram import Diagram, sparse_wiring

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
