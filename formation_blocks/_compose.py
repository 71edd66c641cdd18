"""Compose the CasADi definitions of wired blocks into one block.

This is the single place where a block diagram becomes one function
``(t, x, u) -> (dx/dt, y)``. It reads the wiring as sparse matrices, orders the
blocks with direct feedthrough once, and evaluates identical blocks (the same
CasADi functions) in one vectorised ``Function.map`` call, so the result grows
linearly with the number of vehicles. Both the exact linearization and the
compiled engine use it.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import casadi as ca
import control as ct
import numpy as np
import scipy.sparse as sp

from ._symbolic import SymbolicBlock, symbolic_block

__all__ = ["compose", "compose_interconnect", "sparse_dm"]


def sparse_dm(matrix) -> ca.DM:
    """A CasADi sparse DM from any scipy sparse or dense matrix."""
    coo = sp.coo_matrix(matrix)
    sparsity = ca.Sparsity.triplet(coo.shape[0], coo.shape[1], coo.row.tolist(), coo.col.tolist())
    return ca.DM(sparsity, coo.data.astype(float))


class AlgebraicLoopError(ValueError):
    """The wiring closes a loop through blocks with direct feedthrough."""


def _order_levels(blocks, connect, in_off, out_off) -> list[list[int]]:
    """Group blocks into levels: a block's outputs need only earlier levels."""
    nblocks = len(blocks)
    out_owner = np.empty(out_off[-1], dtype=int)
    for k in range(nblocks):
        out_owner[out_off[k] : out_off[k + 1]] = k
    connect = sp.csr_matrix(connect)
    depends: list[set[int]] = [set() for _ in range(nblocks)]
    for k, block in enumerate(blocks):
        through = block.feedthrough()
        if not through.any():
            continue
        rows = in_off[k] + np.flatnonzero(through.any(axis=0))
        cols = connect[rows].indices
        depends[k] = set(out_owner[cols].tolist())
    level = [-1] * nblocks
    remaining = set(range(nblocks))
    current = 0
    levels = []
    while remaining:
        ready = [k for k in remaining if all(level[j] >= 0 for j in depends[k] if j != k)]
        ready = [k for k in ready if k not in depends[k]]
        if not ready:
            raise AlgebraicLoopError(
                "algebraic loop: blocks "
                + ", ".join(sorted(str(k) for k in remaining))
                + " feed each other through direct feedthrough; break the loop with a state"
            )
        for k in ready:
            level[k] = current
        remaining -= set(ready)
        levels.append(sorted(ready))
        current += 1
    return levels


def _group(indices: Sequence[int], blocks) -> dict:
    groups = defaultdict(list)
    for k in indices:
        b = blocks[k]
        groups[(id(b.update), id(b.output))].append(k)
    return groups


def _mapped(fcn: ca.Function, count: int) -> ca.Function:
    return fcn if count == 1 else fcn.map(count, "serial")


def compose(
    blocks: Sequence[SymbolicBlock],
    connect,
    input_map,
    output_map,
    name: str = "composed",
) -> SymbolicBlock:
    """One block from ``blocks`` wired as python-control wires them.

    Parameters
    ----------
    blocks : sequence of SymbolicBlock
        The subsystems, in state order.
    connect : sparse matrix (sum of inputs x sum of outputs)
        Subsystem inputs from subsystem outputs (``connect_map``).
    input_map : sparse matrix (sum of inputs x external inputs)
        Subsystem inputs from external inputs.
    output_map : sparse matrix (external outputs x (sum of outputs + sum of inputs))
        External outputs from subsystem outputs and inputs.
    name : str
        Name of the composed functions.
    """
    blocks = list(blocks)
    dts = {b.dt for b in blocks if b.nstates}
    if len(dts) > 1:
        raise ValueError(f"{name}: blocks with different sample periods {sorted(dts)}")
    in_off = np.concatenate([[0], np.cumsum([b.ninputs for b in blocks])]).astype(int)
    out_off = np.concatenate([[0], np.cumsum([b.noutputs for b in blocks])]).astype(int)
    x_off = np.concatenate([[0], np.cumsum([b.nstates for b in blocks])]).astype(int)
    connect = sp.csr_matrix(connect)
    input_map = sp.csr_matrix(input_map)
    output_map = sp.csr_matrix(output_map)
    nu_ext = input_map.shape[1]

    t = ca.MX.sym("t")
    x = ca.MX.sym("x", int(x_off[-1]))
    u = ca.MX.sym("u", nu_ext)

    outputs: list[ca.MX | None] = [None] * len(blocks)
    out_sizes = [b.noutputs for b in blocks]

    def stacked(values):
        return ca.vertcat(
            *[v if v is not None else ca.MX(s, 1) for v, s in zip(values, out_sizes)]
        )

    def block_inputs(members, u_rows):
        pieces, pos = [], 0
        for k in members:
            m = blocks[k].ninputs
            pieces.append(u_rows[pos : pos + m])
            pos += m
        return pieces

    def batch(members, values, size):
        if size == 0:
            return ca.MX(0, len(members))
        return ca.horzcat(*values)

    # outputs, level by level: a level's inputs need only earlier levels' outputs
    for level in _order_levels(blocks, connect, in_off, out_off):
        rows = np.concatenate([np.arange(in_off[k], in_off[k + 1]) for k in level]).astype(int)
        u_level = ca.mtimes(sparse_dm(connect[rows]), stacked(outputs)) + ca.mtimes(
            sparse_dm(input_map[rows]), u
        )
        level_inputs = dict(zip(level, block_inputs(level, u_level)))
        for members in _group(level, blocks).values():
            b = blocks[members[0]]
            xs = batch(members, [x[x_off[k] : x_off[k + 1]] for k in members], b.nstates)
            us = batch(members, [level_inputs[k] for k in members], b.ninputs)
            ys = _mapped(b.output, len(members))(t, xs, us)
            for j, k in enumerate(members):
                outputs[k] = ys[:, j]

    # state derivatives, with every input now known
    y_all = stacked(outputs)
    u_all = ca.mtimes(sparse_dm(connect), y_all) + ca.mtimes(sparse_dm(input_map), u)
    inputs = block_inputs(range(len(blocks)), u_all)
    derivs: list[ca.MX | None] = [None] * len(blocks)
    dynamic = [k for k in range(len(blocks)) if blocks[k].nstates]
    for members in _group(dynamic, blocks).values():
        b = blocks[members[0]]
        xs = batch(members, [x[x_off[k] : x_off[k + 1]] for k in members], b.nstates)
        us = batch(members, [inputs[k] for k in members], b.ninputs)
        dxs = _mapped(b.update, len(members))(t, xs, us)
        for j, k in enumerate(members):
            derivs[k] = dxs[:, j]
    dx = ca.vertcat(*[derivs[k] for k in dynamic]) if dynamic else ca.MX(0, 1)
    y_ext = ca.mtimes(sparse_dm(output_map), ca.vertcat(y_all, u_all))

    compiled = all(b.compiled for b in blocks)
    update = ca.Function(f"{name}_update", [t, x, u], [dx], ["t", "x", "u"], ["y"])
    output = ca.Function(f"{name}_output", [t, x, u], [y_ext], ["t", "x", "u"], ["y"])
    if compiled:
        update, output = _try_expand(update), _try_expand(output)
    dt = dts.pop() if dts else 0.0
    return SymbolicBlock(update if x_off[-1] else None, output, dt, compiled)


def _try_expand(fcn: ca.Function) -> ca.Function:
    """SX functions evaluate faster; a QP solver inside keeps the MX form."""
    try:
        return fcn.expand()
    except RuntimeError:
        return fcn


def compose_interconnect(sys: ct.InterconnectedSystem) -> SymbolicBlock:
    """The CasADi definition of a ``ct.interconnect`` result."""
    blocks = [symbolic_block(s) for s in sys.syslist]
    return compose(
        blocks,
        sp.csr_matrix(sys.connect_map),
        sp.csr_matrix(sys.input_map),
        sp.csr_matrix(sys.output_map),
        name=sys.name or "interconnect",
    )
