"""Compose the CasADi definitions of wired blocks into one block.

This is the single place where a block diagram becomes one function
``(t, x, u) -> (dx/dt, y)``. It reads the wiring as sparse matrices, orders the
blocks with direct feedthrough once, and evaluates identical blocks (the same
CasADi functions) in one vectorised ``Function.map`` call, so the result grows
linearly with the number of vehicles. Both the exact linearization and the
compiled engine use it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import casadi as ca
import numpy as np
import scipy.sparse as sp

from formation_blocks.core.block import SymbolicBlock, function_name

__all__ = ["AlgebraicLoopError"]
"""The rest is the engine's: :func:`compose_interconnect` behind ``symbolic_block``."""


def sparse_dm(matrix) -> ca.DM:
    """A CasADi sparse DM from any scipy sparse or dense matrix.

    CasADi stores nonzeros column by column (CCS), so the values are taken
    from a canonical CSC copy in that same order.
    """
    csc = sp.csc_matrix(matrix)
    csc.sum_duplicates()
    csc.sort_indices()
    sparsity = ca.Sparsity(csc.shape[0], csc.shape[1], csc.indptr.tolist(), csc.indices.tolist())
    return ca.DM(sparsity, csc.data.astype(float))


class AlgebraicLoopError(RuntimeError, ValueError):
    """The wiring closes a loop through blocks with direct feedthrough.

    A ``RuntimeError``, as python-control raises for an algebraic loop (and a
    ``ValueError``, as formation-blocks raised before).
    """


_FEEDTHROUGH: dict[int, tuple[ca.Function, tuple[np.ndarray, np.ndarray]]] = {}


def _feedthrough(block: SymbolicBlock) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the outputs that depend directly on inputs, cached per function.

    From the Jacobian's sparsity, never a dense (noutputs x ninputs) array: for
    the ideal links at n = 3000 that would be 36000 x 18000 booleans.
    """
    fcn = block.output_p
    hit = _FEEDTHROUGH.get(id(fcn))
    if hit is None or hit[0] is not fcn:
        if block.compiled and block.ninputs and block.noutputs:
            rows, cols = fcn.jac_sparsity(0, 2).get_triplet()
            pattern = (np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64))
        else:
            pattern = tuple(np.asarray(a, dtype=np.int64) for a in np.nonzero(block.feedthrough()))
        hit = (fcn, pattern)
        _FEEDTHROUGH[id(fcn)] = hit
    return hit[1]


def _rowmax(matrix: sp.csr_matrix, values: np.ndarray, empty: float) -> np.ndarray:
    """Per row, the max of ``values`` over the row's nonzero columns."""
    out = np.full(matrix.shape[0], empty, dtype=float)
    if matrix.nnz:
        data = values[matrix.indices]
        rows = np.flatnonzero(np.diff(matrix.indptr))
        out[rows] = np.maximum.reduceat(data, matrix.indptr[rows])
    return out


def _output_depths(blocks, connect, in_off, out_off, names=None) -> np.ndarray:
    """Depth of every output: 0 if it needs no input, else 1 + its inputs' depth.

    Ordering by signal, not by block, lets a block whose state outputs feed a
    loop that comes back into its feedthrough outputs (the reference
    controller) be evaluated in two parts without an algebraic loop.
    """
    patterns = [_feedthrough(b) for b in blocks]  # block diagonal, by offsets: O(nnz)
    rows = np.concatenate([r + out_off[k] for k, (r, _) in enumerate(patterns)] + [[]])
    cols = np.concatenate([c + in_off[k] for k, (_, c) in enumerate(patterns)] + [[]])
    F = sp.csr_matrix(
        (np.ones(rows.size), (rows.astype(np.int64), cols.astype(np.int64))),
        shape=(int(out_off[-1]), int(in_off[-1])),
    )
    C = sp.csr_matrix(connect != 0)
    depth = np.zeros(int(out_off[-1]))
    for _ in range(int(out_off[-1]) + 2):
        d_in = _rowmax(C, depth, -1.0)
        new = _rowmax(F, d_in + 1.0, 0.0)
        if np.array_equal(new, depth):
            return depth.astype(int)
        depth = new
    owner = np.searchsorted(out_off, np.flatnonzero(depth > out_off[-1]), side="right") - 1
    label = (lambda k: names[k]) if names else str
    raise AlgebraicLoopError(
        "algebraic loop through blocks "
        + ", ".join(label(int(k)) for k in sorted({int(k) for k in owner}))
        + ": their outputs feed back into their own inputs through direct feedthrough; "
        "break the loop with a state or a sampled block"
    )


def _runs(indices: Sequence[int], blocks) -> list[tuple[int, int]]:
    """Maximal runs ``(first, last + 1)`` of consecutive identical blocks.

    Identical means the same CasADi functions (factories cache them), so a run
    of n vehicles is evaluated by one ``Function.map`` over contiguous slices.
    """
    runs: list[tuple[int, int]] = []
    for k in sorted(indices):
        if runs and runs[-1][1] == k and _same(blocks[k], blocks[k - 1]):
            runs[-1] = (runs[-1][0], k + 1)
        else:
            runs.append((k, k + 1))
    return runs


def _same(a: SymbolicBlock, b: SymbolicBlock) -> bool:
    """Same functions (parameter values may differ: they are inputs)."""
    return a.update_p is b.update_p and a.output_p is b.output_p and a.step_p is b.step_p


_ROWS: dict[tuple, tuple[ca.Function, ca.Function]] = {}


def _rows_function(fcn: ca.Function, rows: tuple[int, ...]) -> ca.Function:
    """``fcn`` restricted to some output rows, inlined so the rest is pruned."""
    if len(rows) == fcn.size1_out(0):
        return fcn
    key = (id(fcn), rows)
    hit = _ROWS.get(key)
    if hit is None or hit[0] is not fcn:
        sym = ca.MX if fcn.is_a("MXFunction") or not fcn.is_a("SXFunction") else ca.SX
        args = [sym.sym(fcn.name_in(i), fcn.sparsity_in(i)) for i in range(fcn.n_in())]
        out = fcn.call(args, True, False)[0][list(rows)]
        hit = (fcn, ca.Function(f"{fcn.name()}_part", args, [out], fcn.name_in(), ["y"]))
        _ROWS[key] = hit
    return hit[1]


def _call(blocks, a: int, b: int, which: int, t, xs, us, ps, rows=None, simd=None):
    """Evaluate function ``which`` (0 update, 1 output, 2 step) of run a..b.

    ``ps`` holds the run's parameter vectors, one column per block.
    """
    blk, count = blocks[a], b - a
    whole = rows is None or len(rows) == blk.noutputs
    if simd and which == 1 and count == 1 and whole and blk.kernel is not None:
        kernel = blk.kernel()  # hand-written C for the same outputs (the ideal links)
        if kernel is not None:
            return kernel(t, xs, us, ps)
    fcn = (blk.update_p, blk.output_p, blk.step_p)[which]
    if rows is not None:
        fcn = _rows_function(fcn, tuple(rows))
    return _mapped(fcn, count, simd)(t, xs, us, ps)


def _reader_order(source: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Outputs ``start..stop-1`` of ``[y; u; 0]`` (less ``start``), in the order the inputs
    read them (``source``, :func:`_sources`): by the first input reading each, unread last."""
    first = np.full(stop - start, source.size, dtype=np.int64)
    reads = np.flatnonzero((source >= start) & (source < stop))
    np.minimum.at(first, source[reads] - start, reads)
    return np.argsort(first, kind="stable")


def _split_by(run: tuple[int, int], key) -> list[tuple[int, int]]:
    """Split a run where ``key`` changes."""
    a, b = run
    pieces, start = [], a
    for k in range(a + 1, b):
        if key(k) != key(k - 1):
            pieces.append((start, k))
            start = k
    pieces.append((start, b))
    return pieces


Batcher = Callable[[ca.Function, int], "ca.Function | None"]
"""``batcher(fcn, count)``: ``fcn.map(count)`` as faster code, or None where it cannot."""


def _mapped(fcn: ca.Function, count: int, simd: Batcher | None = None) -> ca.Function:
    """``fcn`` over ``count`` blocks: the batcher's code when given and possible, else a map."""
    if simd is not None:
        fast = simd(fcn, count)
        if fast is not None:
            return fast
    return fcn if count == 1 else fcn.map(count, "serial")


def _selection(matrix: sp.csr_matrix) -> np.ndarray | None:
    """Per row, the column of its one unit entry (-1: an empty row), or None.

    None when some row sums several entries or scales one: the wiring is then
    not a plain selection and is multiplied out instead.
    """
    m = sp.csr_matrix(matrix)
    m.sum_duplicates()
    m.eliminate_zeros()
    counts = np.diff(m.indptr)
    if counts.max(initial=0) > 1 or np.any(m.data != 1.0):
        return None
    out = np.full(m.shape[0], -1, dtype=np.int64)
    rows = np.flatnonzero(counts)
    out[rows] = m.indices[m.indptr[rows]]
    return out


def _sources(connect, input_map, nout: int) -> np.ndarray | None:
    """Where every subsystem input comes from, as an index into ``[y; u; 0]``.

    ``y`` holds the subsystem outputs, ``u`` the external inputs, and the last
    entry a zero (an unconnected input). None when an input is not a plain copy
    of one signal (a sum or a gain).
    """
    from_y, from_u = _selection(connect), _selection(input_map)
    if from_y is None or from_u is None or np.any((from_y >= 0) & (from_u >= 0)):
        return None
    zero = nout + input_map.shape[1]
    return np.where(from_y >= 0, from_y, np.where(from_u >= 0, nout + from_u, zero))


class Split(NamedTuple):
    """A swarm composed by gathers as functions of its state and parameter slices.

    ``update`` is ``(t, x_1, ..., x_m, u, p_1, ..., p_k) -> (dx_1, ..., dx_m)`` and
    ``update_output`` the same with ``y`` last, where ``x_i`` is the (rows x cols)
    matrix of ``x[start : start + rows * cols]`` for ``(start, rows, cols)`` in
    ``states`` (one run of identical blocks each, together all of x in order) and
    ``dx_i`` its rates, and ``p_j`` likewise from ``params``. When ``states`` is None
    (some run has no rates), the functions take and give the whole ``x`` and
    ``dx/dt`` instead: ``(t, x, u, p_1, ..., p_k) -> dx`` (and ``y``).
    """

    states: tuple[tuple[int, int, int], ...] | None
    params: tuple[tuple[int, int, int], ...]
    update: ca.Function
    update_output: ca.Function


GATHER_STATES = 2000
"""Models with more states than this, composed with ``simd``, are wired by gathers
into an MX graph (:class:`_Gathered`); smaller ones are expanded to one SX function
with one cse, which is faster for them (the engine expands their step to SX too,
``engine.SX_TICK_STATES``)."""


class _Symbols(NamedTuple):
    """The composed model's symbols and the blocks' offsets into them."""

    t: ca.MX
    x: ca.MX
    u: ca.MX
    p: ca.MX
    x_off: np.ndarray
    p_off: np.ndarray
    out_off: np.ndarray
    blocks: list
    name: str


class _Multiplied:
    """Wiring as sparse matrix products, accumulated into one output vector.

    Expanded to SX, each product becomes the scalar copies it stands for; the
    general form, for gains and summed inputs.
    """

    def __init__(self, sym: _Symbols, connect, input_map, nout: int):
        self.sym, self.connect, self.input_map, self.u = sym, connect, input_map, sym.u
        self.y = ca.MX(nout, 1)

    def states(self, a: int, b: int) -> ca.MX:
        """Blocks a..b-1's states: a slice of the one x, one column per block."""
        s = self.sym
        return ca.reshape(s.x[int(s.x_off[a]) : int(s.x_off[b])], s.blocks[a].nstates, b - a)

    def params(self, a: int, b: int) -> ca.MX:
        """Blocks a..b-1's parameter vectors: a slice of the one p."""
        s = self.sym
        return ca.reshape(s.p[int(s.p_off[a]) : int(s.p_off[b])], s.blocks[a].nparams, b - a)

    def kernel_outputs(self, a: int, b: int, us, local):
        """A swarm-wide block's own kernel: only where the wiring is by gathers."""
        return None

    def rate(self, value: ca.MX) -> ca.MX:
        return ca.reshape(value, -1, 1)

    def functions(self, rates: list, x_next: ca.MX, y_ext: ca.MX, compiled: bool):
        """``(update, output, update_output, x_next, None)`` of (t, x, u, p).

        A compiled model is expanded to SX once, with one cse for both functions:
        the QP and the links are shared.
        """
        s = self.sym
        args, names = [s.t, s.x, s.u, s.p], ["t", "x", "u", "p"]
        dx = ca.vertcat(*rates) if rates else ca.MX(0, 1)
        both = ca.Function(f"{s.name}_update_output", args, [dx, y_ext], names, ["dx", "y"])
        parts = _expanded(both) if compiled else None
        if parts is not None:
            sx_args, (dx_sx, y_sx) = parts
            both = ca.Function(both.name(), sx_args, [dx_sx, y_sx], names, ["dx", "y"])
            update = ca.Function(f"{s.name}_update", sx_args, [dx_sx], names, ["y"])
            output = ca.Function(f"{s.name}_output", sx_args, [y_sx], names, ["y"])
        else:
            update = ca.Function(f"{s.name}_update", args, [dx], names, ["y"])
            output = ca.Function(f"{s.name}_output", args, [y_ext], names, ["y"])
        return update, output, both, x_next, None

    def inputs(self, rows: list[np.ndarray], final: bool = False) -> list[ca.MX]:
        if final:  # every input of the model, then sliced per run
            u_all = ca.mtimes(sparse_dm(self.connect), self.y) + ca.mtimes(
                sparse_dm(self.input_map), self.u
            )
            self.u_all = u_all
            return [u_all[int(r[0]) : int(r[-1]) + 1] if r.size else ca.MX(0, 1) for r in rows]
        flat = np.concatenate(rows + [np.zeros(0)]).astype(int)
        level = ca.mtimes(sparse_dm(self.connect[flat]), self.y) + ca.mtimes(
            sparse_dm(self.input_map[flat]), self.u
        )
        bounds = np.cumsum([0] + [r.size for r in rows])
        return [level[int(bounds[k]) : int(bounds[k + 1])] for k in range(len(rows))]

    def add(self, targets: np.ndarray, values: ca.MX) -> None:
        scatter = sp.csr_matrix(
            (np.ones(targets.size), (targets, np.arange(targets.size))),
            shape=(self.y.shape[0], targets.size),
        )
        self.y = self.y + ca.mtimes(sparse_dm(scatter), values)

    def external(self, output_map) -> ca.MX:
        if not hasattr(self, "u_all"):
            self.inputs([], final=True)
        return ca.mtimes(sparse_dm(output_map), ca.vertcat(self.y, self.u_all))


class _Gathered:
    """Wiring as index gathers from the outputs computed so far.

    Each run's inputs are one ``GetNonzeros`` (a copy loop) from the
    concatenated outputs, the external inputs and a zero: the same numbers as
    the products (a copy of one signal), with no scalar instruction per element.
    """

    def __init__(self, sym: _Symbols, source: np.ndarray, nout: int, dyn_runs):
        self.sym, self.source, self.u, self.nout = sym, source, sym.u, nout
        self.pieces: list[ca.MX] = []
        self.position = np.full(nout, -1, dtype=np.int64)  # where each output is in pieces
        self.filled = 0
        blocks = sym.blocks
        self.slices: dict[tuple[int, int], ca.MX] = {}  # each run's parameters, an input
        self.state_of: dict[tuple[int, int], ca.MX] = {}
        # all continuous: each run's states an input too, each run's rates an output (no
        # slice of x, no concatenation of dx/dt per evaluation; the engine's step keeps them
        # apart). A run without a rate keeps the one x: x + h * (a structural zero) must stay
        # the sum it is in the whole-vector step (-0 + 0 = +0).
        self.by_run = all(blocks[a].update_p is not None for a, _ in dyn_runs)
        self.runs_x = {run: ca.MX.sym(f"x_{run[0]}_{run[1]}", blocks[run[0]].nstates,
                                      run[1] - run[0])
                       for run in dyn_runs} if self.by_run else {}  # fmt: skip

    def states(self, a: int, b: int) -> ca.MX:
        """Blocks a..b-1's states: their run's own input (one copy per evaluation)."""
        s = self.sym
        if (a, b) not in self.state_of:  # one copy per evaluation, read by every level
            if not s.blocks[a].nstates or not self.by_run:
                self.state_of[a, b] = ca.reshape(s.x[int(s.x_off[a]) : int(s.x_off[b])],
                                                 s.blocks[a].nstates, b - a)  # fmt: skip
            else:  # part of one run of identical blocks (identical blocks have equal sizes)
                (c, e), sym = next(
                    (r, m) for r, m in self.runs_x.items() if r[0] <= a and b <= r[1]
                )
                self.state_of[a, b] = sym if (c, e) == (a, b) else sym[:, a - c : b - c]
        return self.state_of[a, b]

    def params(self, a: int, b: int) -> ca.MX:
        """Blocks a..b-1's parameters: one input per run (a contiguous slice of p)."""
        if (a, b) not in self.slices:
            self.slices[a, b] = ca.MX.sym(f"p_{a}_{b}", self.sym.blocks[a].nparams, b - a)
        return self.slices[a, b]

    def kernel_outputs(self, a: int, b: int, us, local):
        """A swarm-wide block's kernel writing its outputs as they are read, or None."""
        blk = self.sym.blocks[a]
        if b - a != 1 or blk.kernel is None or len(local) != blk.noutputs:
            return None
        out_off = self.sym.out_off
        order = _reader_order(self.source, int(out_off[a]), int(out_off[a + 1]))
        kernel = blk.kernel(order)
        if kernel is None:
            return None
        return kernel(self.sym.t, self.states(a, b), us, self.params(a, b)), tuple(order.tolist())

    def rate(self, value: ca.MX) -> ca.MX:
        return value if self.by_run else ca.reshape(value, -1, 1)

    def functions(self, rates: list, x_next: ca.MX, y_ext: ca.MX, compiled: bool):
        """``(update, output, update_output, x_next, split)``: functions of the slices.

        The same functions of (t, x, u, p) call those of the slices (:class:`Split`),
        which the engine calls directly; no SX expansion (the MX graph of
        whole-vector operations is what the compiled kernels read).
        """
        s = self.sym
        t, x, u, p, name = s.t, s.x, s.u, s.p, s.name
        args, names = [t, x, u, p], ["t", "x", "u", "p"]
        by_run, runs_x = self.by_run, self.runs_x
        dx = ca.vertcat(*[ca.reshape(d, -1, 1) for d in rates]) if rates else ca.MX(0, 1)
        ranges = tuple((int(s.p_off[a]), int(sym.shape[0]), int(sym.shape[1]))
                       for (a, _), sym in self.slices.items())  # fmt: skip
        x_ranges = tuple((int(s.x_off[a]), int(sym.shape[0]), int(sym.shape[1]))
                         for (a, _), sym in runs_x.items())  # fmt: skip
        syms = list(self.slices.values())
        x_in = list(runs_x.values()) if by_run else [x]
        inner = [t, *x_in, u, *syms]
        if by_run:  # the rates of each run, as the states come: (rows x blocks) each
            update_split = ca.Function(f"{name}_update_split", inner, rates)
            both_split = ca.Function(f"{name}_update_output_split", inner, [*rates, y_ext])
        else:
            update_split = ca.Function(f"{name}_update_split", inner, [dx])
            both_split = ca.Function(f"{name}_update_output_split", inner, [dx, y_ext])
        pieces = [ca.reshape(p[s0 : s0 + r * c], r, c) for s0, r, c in ranges]
        x_pieces = (
            [ca.reshape(x[s0 : s0 + r * c], r, c) for s0, r, c in x_ranges] if by_run else [x]
        )
        outer = [t, *x_pieces, u, *pieces]

        def whole(outs):  # the split rates as one dx/dt
            return ca.vertcat(*[ca.reshape(d, -1, 1) for d in outs]) if by_run else outs[0]

        output_split = ca.Function(f"{name}_output_split", inner, [y_ext])
        x_next = ca.Function(f"{name}_step_split", inner, [x_next])(*outer)
        split = Split(x_ranges if by_run else None, ranges, update_split, both_split)
        both_out = both_split.call(outer)
        both = ca.Function(f"{name}_update_output", args, [whole(both_out[:-1]), both_out[-1]],
                           names, ["dx", "y"])  # fmt: skip
        update = ca.Function(f"{name}_update", args, [whole(update_split.call(outer))], names,
                             ["y"])  # fmt: skip
        output = ca.Function(f"{name}_output", args, [output_split(*outer)], names,
                             ["y"])  # fmt: skip
        return update, output, both, x_next, split

    def _take(self, index: np.ndarray) -> ca.MX:
        """The signals ``index`` (into ``[y; u; 0]``) as one column.

        Cut into runs read from one piece each (a block's outputs, the external
        inputs, zeros), each run one gather: no concatenation of everything
        computed so far. An output not computed yet feeds only inputs that the
        outputs of this level do not depend on (the depth order): the products
        read a zero there, and so does this.
        """
        if not index.size:
            return ca.MX(0, 1)
        nu = self.u.shape[0]
        piece = np.full(index.size, -1, dtype=np.int64)  # -1: zero, -2: external input
        offset = np.zeros(index.size, dtype=np.int64)
        out = index < self.nout
        where = np.where(out, self.position[np.minimum(index, self.nout - 1)], -1)
        computed = out & (where >= 0)
        starts = np.array([0] + [p.shape[0] for p in self.pieces]).cumsum()
        owner = np.searchsorted(starts, where[computed], side="right") - 1
        piece[computed] = owner
        offset[computed] = where[computed] - starts[owner]
        external = (index >= self.nout) & (index < self.nout + nu)
        piece[external] = -2
        offset[external] = index[external] - self.nout
        cuts = np.flatnonzero(np.diff(piece)) + 1
        if cuts.size > 8:  # interleaved (x, y, z from one block, psi from another)
            return self._interleave(piece, np.where(piece == -1, 0, offset))
        parts = []
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, index.size]):
            k = int(piece[a])
            if k == -1:
                parts.append(ca.MX.zeros(int(b - a), 1))
                continue
            src = self.u if k == -2 else self.pieces[k]
            nz = offset[a:b]
            if nz.size == src.shape[0] and np.array_equal(nz, np.arange(nz.size)):
                parts.append(src)
            elif np.array_equal(nz, np.arange(nz[0], nz[0] + nz.size)):
                parts.append(src[int(nz[0]) : int(nz[0]) + nz.size])
            else:
                parts.append(src[nz.tolist()])
        return ca.vertcat(*parts)

    def _interleave(self, piece: np.ndarray, offset: np.ndarray) -> ca.MX:
        """Entry k is ``offset[k]`` of piece ``piece[k]`` (-1: zero, -2: external input).

        One gather from the piece read most (the others' entries read its first
        element), then each other piece's entries set in place: not a concatenation
        of every piece read (the vehicles' commands: 12 000 consensus outputs copied
        to pick 3000 of them, and psi_des beside them) before the gather.
        """
        used, counts = np.unique(piece, return_counts=True)

        def source(k):
            return ca.MX.zeros(1, 1) if k == -1 else self.u if k == -2 else self.pieces[k]

        most = int(used[np.argmax(counts)])
        out = source(most)[np.where(piece == most, offset, 0).tolist()]
        for k in used.tolist():
            if k != most:
                where = np.flatnonzero(piece == k)
                out.nz[where.tolist()] = ca.vec(source(k)[offset[where].tolist()])
        return out

    def inputs(self, rows: list[np.ndarray], final: bool = False) -> list[ca.MX]:
        return [self._take(self.source[r]) for r in rows]

    def add(self, targets: np.ndarray, values: ca.MX) -> None:
        self.pieces.append(ca.densify(values))
        self.position[targets] = self.filled + np.arange(targets.size)
        self.filled += targets.size

    def external(self, output_map) -> ca.MX:
        pick = _selection(output_map)
        if pick is None:
            y_all = self._take(np.arange(self.nout))
            u_all = self._take(self.source)
            return ca.mtimes(sparse_dm(output_map), ca.vertcat(y_all, u_all))
        zero = self.nout + self.u.shape[0]
        index = np.where(
            pick < 0,
            zero,
            np.where(pick < self.nout, pick, self.source[np.maximum(pick - self.nout, 0)]),
        )
        return self._take(index)


def compose(
    blocks: Sequence[SymbolicBlock],
    connect,
    input_map,
    output_map,
    name: str = "composed",
    simd: Batcher | None = None,
    names: Sequence[str] | None = None,
    gather: bool = True,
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
    simd : callable, optional
        A batcher ``simd(fcn, count)`` for long runs of identical blocks: the
        engine passes its compiled SIMD C (:func:`formation_blocks.engine.codegen.simd.batched`)
        instead of ``Function.map``. Faster for swarms, but the result has no
        derivatives: for simulation only.
    names : sequence of str, optional
        The blocks' names, for error messages.
    gather : bool
        With ``simd``, past :data:`GATHER_STATES` states, and when every input
        is a plain copy of one signal: wire by index gathers and keep the
        result an MX graph of whole-vector operations (the compiled kernels
        read their arguments as whole blocks) instead of expanding it to one
        scalar SX instruction list (n = 1000: 13k ``OP_INPUT`` alone).
    """
    if simd is not None and not callable(simd):
        raise TypeError(
            f"simd = {simd!r}: give a batcher function (the engine's "
            "formation_blocks.engine.codegen.simd.batched) or None"
        )
    blocks = list(blocks)
    name = function_name(name)
    periods = [b.dt for b in blocks if b.step_p is not None]
    numeric = sorted({float(d) for d in periods if d is not True})  # dt=True: the others'
    dts = set(numeric[:1]) if numeric else ({True} if periods else set())
    if len(numeric) > 1:
        raise ValueError(
            f"{name}: sampled blocks with different sample periods {numeric}; "
            "formation_blocks runs one sample rate beside continuous time"
        )
    in_off = np.concatenate([[0], np.cumsum([b.ninputs for b in blocks])]).astype(int)
    out_off = np.concatenate([[0], np.cumsum([b.noutputs for b in blocks])]).astype(int)
    x_off = np.concatenate([[0], np.cumsum([b.nstates for b in blocks])]).astype(int)
    p_off = np.concatenate([[0], np.cumsum([b.nparams for b in blocks])]).astype(int)
    connect = sp.csr_matrix(connect)
    input_map = sp.csr_matrix(input_map)
    output_map = sp.csr_matrix(output_map)

    t = ca.MX.sym("t")
    x = ca.MX.sym("x", int(x_off[-1]))
    u = ca.MX.sym("u", input_map.shape[1])
    p = ca.MX.sym("p", int(p_off[-1]))

    # outputs, depth by depth: an output of depth d needs only outputs of depth < d
    nout = int(out_off[-1])
    depth = _output_depths(blocks, connect, in_off, out_off, names)
    owner = np.repeat(np.arange(len(blocks)), np.diff(out_off))  # block of each output
    wide = int(x_off[-1]) > GATHER_STATES
    source = _sources(connect, input_map, nout) if simd and gather and wide else None
    dynamic = [k for k in range(len(blocks)) if blocks[k].nstates]
    dyn_runs = _runs(dynamic, blocks)
    sym = _Symbols(t, x, u, p, x_off, p_off, out_off, blocks, name)
    # one strategy: products of the one x and p (any wiring), or gathers of per-run slices
    wires = (
        _Multiplied(sym, connect, input_map, nout)
        if source is None
        else _Gathered(sym, source, nout, dyn_runs)
    )
    for level in range(int(depth.max()) + 1 if nout else 0):
        hit = np.flatnonzero(depth == level)
        own = owner[hit]  # ascending, as hit is
        starts = np.flatnonzero(np.r_[True, own[1:] != own[:-1]])
        at_level = own[starts].tolist()  # the blocks with outputs of this depth
        rows_of = np.split(hit - out_off[own], starts[1:]) if hit.size else []
        pattern = {k: tuple(rows.tolist()) for k, rows in zip(at_level, rows_of, strict=True)}
        runs = [
            piece
            for run in _runs(at_level, blocks)
            for piece in _split_by(run, pattern.__getitem__)
        ]
        inputs = wires.inputs([np.arange(in_off[a], in_off[b]) for a, b in runs])
        for (a, b), us in zip(runs, inputs):
            us = ca.reshape(us, blocks[a].ninputs, b - a)
            local = pattern[a]
            own_kernel = wires.kernel_outputs(a, b, us, local)
            if own_kernel is not None:
                ys, local = own_kernel
            else:
                ys = _call(blocks, a, b, 1, t, wires.states(a, b), us, wires.params(a, b),
                           rows=local, simd=simd)  # fmt: skip
            targets = (out_off[a:b, None] + np.asarray(local, dtype=int)[None, :]).reshape(-1)
            wires.add(targets, ca.reshape(ys, -1, 1))

    # state derivatives and sampled updates, with every input now known
    inputs = wires.inputs([np.arange(in_off[a], in_off[b]) for a, b in dyn_runs], final=True)
    rates, next_pieces = [], []
    for (a, b), us in zip(dyn_runs, inputs):
        blk, count = blocks[a], b - a
        xs, ps = wires.states(a, b), wires.params(a, b)
        us = ca.reshape(us, blk.ninputs, count)
        if blk.update_p is not None:
            rates.append(wires.rate(_call(blocks, a, b, 0, t, xs, us, ps, simd=simd)))
        else:
            rates.append(ca.MX(blk.nstates * count, 1))
        if blk.step_p is not None:
            next_pieces.append(ca.reshape(_call(blocks, a, b, 2, t, xs, us, ps, simd=simd), -1, 1))
        else:
            next_pieces.append(ca.reshape(xs, -1, 1))
    x_next = ca.vertcat(*next_pieces) if dynamic else ca.MX(0, 1)
    y_ext = wires.external(output_map)

    compiled = all(b.compiled for b in blocks)
    has_continuous = any(blocks[k].update_p is not None for k in dynamic)
    update, output, both, x_next, split = wires.functions(rates, x_next, y_ext, compiled)
    args, names = [t, x, u, p], ["t", "x", "u", "p"]
    step = ca.Function(f"{name}_step", args, [x_next], names, ["y"]) if dts else None
    if compiled and step is not None:
        step = _try_expand(step)
    return SymbolicBlock(
        update if has_continuous else None,
        output,
        step,
        dt=dts.pop() if dts else 0.0,
        compiled=compiled,
        param_spec=tuple(leaf for b in blocks for leaf in b.param_spec),
        param_default=np.concatenate([b.param_default for b in blocks] + [np.zeros(0)]),
        children=tuple(blocks),
        update_output_p=both if has_continuous else None,
        param_split=split if has_continuous else None,
    )


def _try_expand(fcn: ca.Function, cse: bool = True) -> ca.Function:
    """SX functions evaluate faster; a QP solver inside keeps the MX form.

    With ``cse`` the expanded function is rebuilt with common subexpressions
    eliminated (wiring makes several blocks compute sin/cos of the same
    state). The engine's integration step is expanded without it: there it
    made the step slower (measured on a 100-vehicle run).
    """
    if not cse:
        try:
            return fcn.expand()
        except RuntimeError:
            return fcn
    parts = _expanded(fcn)
    if parts is None:
        return fcn
    return ca.Function(fcn.name(), *parts, fcn.name_in(), fcn.name_out())


def _expanded(fcn: ca.Function):
    """``(inputs, outputs)`` of ``fcn`` expanded to SX with one cse over all outputs
    (dx and y share most of the graph), or None when it does not expand."""
    try:
        sx = fcn.expand()
    except RuntimeError:
        return None
    args = sx.sx_in()
    return args, ca.cse(sx.call(args))
