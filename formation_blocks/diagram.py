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

__all__ = ["Diagram", "sparse_wiring"]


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
        blocks win), exactly as ``ct.interconnect`` does.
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
            merged: dict = {}
            for b in self.blocks:
                merged = merged | b.params
            self.params = merged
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
        return ct.interconnect(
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

    def _update_params(self, params=None) -> None:
        """Push the params to every block, as ``InterconnectedSystem._update_params``."""
        for sys in self.blocks:
            local = sys.params.copy()
            local.update(self.params)
            if params:
                local.update(params)
            sys._update_params(local)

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
        """``spec -> (row or column of the map, gain)``; plain ``"block.signal"`` strings
        without a dict of tuples per call (61 000 of them at n = 1000)."""
        offsets = start[kind]
        tables = {
            b.name: (offsets[k], b.input_index if kind == "input" else b.output_index)
            for k, b in enumerate(blocks)
        }

        def read(spec):
            if type(spec) is str and not spec.startswith("-"):
                block, _, signal = spec.partition(".")
                hit = tables.get(block)
                if hit is not None:
                    at = hit[1].get(signal)
                    if at is not None:
                        return hit[0] + at, 1.0
            k, i, g = _parse(spec, index, kind, diagram.name)  # the general form, its errors
            return offsets[k] + i, g

        return read

    read_input, read_output = reader("input"), reader("output")
    rows, cols, vals = [], [], []
    for connection in diagram.connections:
        dest, *sources = connection
        row, _ = read_input(dest)
        for src in sources:
            col, g = read_output(src)
            rows.append(row)
            cols.append(col)
            vals.append(g)
    connect = sp.csr_matrix((vals, (rows, cols)), shape=(nin, nout))

    rows, cols, vals = [], [], []
    for ext, spec in enumerate(diagram.inplist):
        for s in as_list(spec):
            row, g = read_input(s)
            rows.append(row)
            cols.append(ext)
            vals.append(g)
    input_map = sp.csr_matrix((vals, (rows, cols)), shape=(nin, len(diagram.inplist)))

    rows, cols, vals = [], [], []
    for ext, spec in enumerate(diagram.outlist):
        for s in as_list(spec):
            col, g = read_output(s)
            rows.append(ext)
            cols.append(col)
            vals.append(g)
    output_map = sp.csr_matrix((vals, (rows, cols)), shape=(len(diagram.outlist), nout + nin))
    return connect, input_map, output_map
