"""A block diagram held as the arguments of ``ct.interconnect``.

:class:`Diagram` keeps the block list and the connection spec exactly as
``ct.interconnect`` takes them. ``diagram.interconnect()`` gives the ordinary
python-control system; :func:`sparse_wiring` reads the same spec into sparse
matrices, so the compiled engine can run a thousand vehicles without ever
building python-control's dense connection matrices.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import control as ct
import numpy as np
import scipy.sparse as sp

from formation_blocks.core.ctcompat import replace_update_params, update_params

__all__ = ["Diagram", "sparse_wiring", "merged_params", "scoped_names", "push_params"]


# --------------------------------------------------------------------------- scoped params
#
# python-control pushes one flat params dict into every block, so two blocks that
# read "m" get one value. A value of one block has a name of its own: "<block>.<name>"
# (``vehicle3.m``: the ``m`` of block vehicle3), as python-control writes
# ``vehicle3.x`` for signal x of vehicle3. Rule, at each level (call time, then the
# diagram's params, then the block's own): the scoped name before the plain one; a
# value given at call time before a value given when the diagram was built. A block
# that itself declares a scoped name (the reference controller reads each vehicle's
# limits as ``vehicle3.m``) takes the plain ``m`` at a level that has no
# ``vehicle3.m``. docs/params.md states it for users.


def scoped_names(key: str, scope: str) -> tuple[str, str]:
    """The names ``key`` of a block of the diagram called ``scope`` answers to, best first.

    Parameters
    ----------
    key : str
        A name the block reads (``"m"``, or a scoped ``"vehicle3.m"``).
    scope : str
        The name of the diagram's block it belongs to (``"vehicle3"``).

    Returns
    -------
    tuple of str
        ``("vehicle3.m", "m")`` for both examples.
    """
    if "." in key:
        return key, key.split(".", 1)[1]
    return f"{scope}.{key}", key


def merged_params(blocks, base: dict | None = None) -> dict:
    """The diagram's params: the blocks' merged, each block's own values kept.

    ``ct.interconnect`` merges the blocks' dicts (later blocks win), which would
    give every block the last block's value of a name. Here ``base`` (or the
    merge) sets the plain names, and a block whose own value of a name differs
    from it keeps that value as ``<block>.<name>``: nothing is overridden.

    Parameters
    ----------
    blocks : sequence of InputOutputSystem
        The diagram's blocks.
    base : dict, optional
        Values of plain names that the merge does not decide (the fleet's ``m``).

    Returns
    -------
    dict
    """
    merged: dict = {}
    for b in blocks:
        merged = merged | b.params
    merged |= dict(base or {})
    out = dict(merged)
    for b in blocks:
        for key, value in b.params.items():
            if "." not in key and not _same(value, merged[key]):
                out[f"{b.name}.{key}"] = value
    return out


def _same(a, b) -> bool:
    if a is b:
        return True
    if type(a) is float and type(b) is float:
        return a == b
    try:
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    except (TypeError, ValueError):
        return a == b


def push_params(blocks, own: dict, params: dict | None) -> None:
    """Push ``own`` (the diagram's) and call-time ``params`` into ``blocks``, scoped.

    The scoped form of ``InterconnectedSystem._update_params`` (see
    :func:`scoped_names` for the rule).

    Parameters
    ----------
    blocks : sequence of InputOutputSystem
        The blocks to update.
    own : dict
        The diagram's params.
    params : dict or None
        Call-time values.
    """
    levels = [d for d in (own, params) if d]
    for sys in blocks:
        local = sys.params.copy()
        prefix = sys.name + "."
        for level in levels:
            local.update(level)
            for key, value in level.items():
                if key.startswith(prefix):
                    local[key[len(prefix) :]] = value
            for key in sys.params:
                if "." in key and key not in level:
                    plain = key.split(".", 1)[1]
                    if plain in level:
                        local[key] = level[plain]
        update_params(sys, local)


@dataclass
class Diagram:
    """Blocks and wiring, in ``ct.interconnect``'s own format.

    Parameters
    ----------
    blocks : list of InputOutputSystem
        Subsystems, each with a unique name.
    connections : list of list
        ``[dest, src, src, ...]``; each spec is ``"block.signal"``, optionally
        prefixed with ``-``, or a tuple ``(block, signal, gain)``.
    inplist, outlist : list
        External inputs and outputs, each a spec or a list of specs.
    inputs, outputs : list of str
        Names of the external signals.
    name : str
        Name of the system.
    ignore_outputs : list of str
        Subsystem outputs deliberately left unconnected (``ct.interconnect``'s
        ``ignore_outputs``); anything else unconnected is a wiring error.
    info : dict
        What built the diagram (graph, shape, options), for reports.
    params : dict, optional
        Parameter values pushed to every block, as ``ct.interconnect``'s
        ``params``; by default the blocks' own ``params`` merged (later
        blocks win, as ``ct.interconnect`` does), and a block whose own value
        differs from the merged one keeps it under ``<block>.<name>``
        (:func:`merged_params`). Names are resolved per block as
        :func:`scoped_names` says: ``vehicle3.m`` before ``m``.
    """

    blocks: list
    connections: list
    inplist: list
    outlist: list
    inputs: list
    outputs: list
    name: str = "diagram"
    ignore_outputs: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    params: dict | None = None

    def __post_init__(self) -> None:
        if self.params is None:
            self.params = merged_params(self.blocks)
        else:
            self.params = dict(self.params)
        names = [b.name for b in self.blocks]
        seen: set[str] = set()
        dup = sorted({n for n in names if n in seen or seen.add(n)})
        if dup:
            raise ValueError(f"{self.name}: duplicate block names {dup}; give each block its own")

    @property
    def sample_periods(self) -> set[float]:
        """Sample periods of the sampled blocks (empty for a continuous diagram)."""
        return {float(b.dt) for b in self.blocks if b.dt and b.nstates}

    def interconnect(self, **kwargs) -> ct.InterconnectedSystem:
        """The python-control system, ``ct.interconnect(*this diagram)``.

        Raises
        ------
        ValueError
            If sampled and continuous blocks are mixed: python-control needs
            one timebase; simulate such a diagram with
            :func:`formation_blocks.simulate`.
        """
        periods = self.sample_periods
        continuous = any(not b.dt for b in self.blocks if b.nstates)
        if periods and continuous:
            raise ValueError(
                f"{self.name}: sampled blocks (period {sorted(periods)} s) beside continuous "
                "ones cannot form one python-control system (ct.interconnect needs one "
                "timebase); simulate the Diagram with formation_blocks.simulate, or use "
                "links='ideal'"
            )
        sys = ct.interconnect(
            self.blocks,
            connections=self.connections,
            inplist=self.inplist,
            inputs=self.inputs,
            outlist=self.outlist,
            outputs=self.outputs,
            name=self.name,
            ignore_outputs=self.ignore_outputs or None,
            **({"params": self.params} | kwargs),
        )

        def scoped_push(params=None):  # scoped names reach their block (merged_params)
            push_params(sys.syslist, sys.params, params)

        replace_update_params(sys, scoped_push)
        return sys

    def _update_params(self, params=None) -> None:
        """Push the params to every block, as ``InterconnectedSystem._update_params``,
        with scoped names (:func:`push_params`)."""
        push_params(self.blocks, self.params, params)

    def block(self, name: str):
        """The block called ``name``."""
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"{self.name} has no block {name!r}")

    @property
    def nstates(self) -> int:
        return sum(b.nstates for b in self.blocks)

    @property
    def state_labels(self) -> list[str]:
        """State names as ``ct.interconnect`` gives them: ``<block>_<state>``."""
        return [f"{b.name}_{s}" for b in self.blocks for s in b.state_labels]


def _parse(spec, index: dict, kind: str, diagram: str):
    """``(block position, signal position, gain)`` for one signal spec."""
    gain = 1.0
    if isinstance(spec, tuple):
        if len(spec) == 3:
            block, signal, gain = spec
        elif len(spec) == 2:
            block, signal = spec
        else:
            raise ValueError(f"{diagram}: cannot read signal spec {spec!r}")
    else:
        text = str(spec)
        if text.startswith("-"):
            gain, text = -1.0, text[1:]
        block, _, signal = text.partition(".")
    try:
        pos, sys = index[block]
    except KeyError:
        raise ValueError(f"{diagram}: no block named {block!r} (in {spec!r})") from None
    table = sys.input_index if kind == "input" else sys.output_index
    if signal not in table:
        raise ValueError(f"{diagram}: block {block!r} has no {kind} {signal!r}")
    return pos, table[signal], float(gain)


def sparse_wiring(diagram: Diagram):
    """The wiring of ``diagram`` as sparse matrices (``ct.interconnect``'s maps).

    Parameters
    ----------
    diagram : Diagram
        Blocks and connection spec.

    Returns
    -------
    connect, input_map, output_map : scipy.sparse.csr_matrix
        Same meaning and shape as ``InterconnectedSystem.connect_map``,
        ``input_map`` and ``output_map``.
    """
    blocks = diagram.blocks
    index = {b.name: (k, b) for k, b in enumerate(blocks)}
    in_off = np.concatenate([[0], np.cumsum([b.ninputs for b in blocks])]).astype(int)
    out_off = np.concatenate([[0], np.cumsum([b.noutputs for b in blocks])]).astype(int)
    nin, nout = int(in_off[-1]), int(out_off[-1])
    start = {"input": in_off.tolist(), "output": out_off.tolist()}

    def as_list(spec) -> Sequence:
        return spec if isinstance(spec, list) else [spec]

    def reader(kind: str):
        """``specs -> (rows or columns of the map, gains)``. Plain ``"block.signal"``
        strings are looked up through per-block tables in one loop without a call per
        spec (183 000 of them at n = 3000); anything else goes through ``_parse``."""
        offsets = start[kind]
        tables = {
            b.name: (offsets[k], b.input_index if kind == "input" else b.output_index)
            for k, b in enumerate(blocks)
        }

        def read(specs) -> tuple[list[int], list[float]]:
            at, gains = [], []
            for spec in specs:
                if type(spec) is str and spec[:1] != "-":
                    block, _, signal = spec.partition(".")
                    hit = tables.get(block)
                    if hit is not None:
                        i = hit[1].get(signal)
                        if i is not None:
                            at.append(hit[0] + i)
                            gains.append(1.0)
                            continue
                k, i, g = _parse(spec, index, kind, diagram.name)  # the general form, its errors
                at.append(offsets[k] + i)
                gains.append(g)
            return at, gains

        return read

    def matrix(rows, cols, gains, shape):
        return sp.csr_matrix((np.asarray(gains, dtype=float), (rows, cols)), shape=shape)

    read_input, read_output = reader("input"), reader("output")
    conns = diagram.connections
    dest_rows, _ = read_input([c[0] for c in conns])  # a destination's sign is not a gain
    counts = [len(c) - 1 for c in conns]
    cols, gains = read_output([src for c in conns for src in c[1:]])
    rows = np.repeat(np.asarray(dest_rows, dtype=np.int64), counts)
    connect = matrix(rows, cols, gains, (nin, nout))

    specs = [as_list(spec) for spec in diagram.inplist]
    rows, gains = read_input([s for group in specs for s in group])
    cols = np.repeat(np.arange(len(specs), dtype=np.int64), [len(g) for g in specs])
    input_map = matrix(rows, cols, gains, (nin, len(diagram.inplist)))

    specs = [as_list(spec) for spec in diagram.outlist]
    cols, gains = read_output([s for group in specs for s in group])
    rows = np.repeat(np.arange(len(specs), dtype=np.int64), [len(g) for g in specs])
    output_map = matrix(rows, cols, gains, (len(diagram.outlist), nout + nin))
    return connect, input_map, output_map
