"""Evaluation buffers a model keeps between runs: no fresh pages per run.

:class:`_Buffered` evaluates a CasADi function on numpy arrays in place
(CasADi's ``FunctionBuffer``), its buffers pooled per model;
:func:`take_scratch` lends the row-major block a chunk writes into.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from formation_blocks.engine import memory as _memory

__all__: list[str] = []

POOLED_BUFFERS = 4
"""Chunk functions whose evaluation buffer a model keeps between runs (a swarm run uses
two: full chunks and the last one; see :meth:`_Buffered.give_back`)."""


class _Buffered:
    """``fun`` evaluated on contiguous float64 numpy arrays (CasADi's ``FunctionBuffer``).

    Call with the inputs' and the outputs' arrays, each the dense matrix in column-major
    order; the outputs are written in place. An output with structural zeros (a constant
    output of the model) goes through its nonzeros and is scattered, as ``DM.full`` would.
    Raises RuntimeError as ``fun`` does.
    """

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self._buffer, self._evaluate = fun.buffer()
        self._sparse = {}  # output -> (linear indices of its nonzeros, their buffer)
        for i in range(fun.n_out()):
            sp = fun.sparsity_out(i)
            if not sp.is_dense():
                self._sparse[i] = (np.asarray(sp.find(), dtype=np.intp), np.empty(sp.nnz()))
        if any(not fun.sparsity_in(i).is_dense() for i in range(fun.n_in())):  # pragma: no cover
            raise ValueError(f"{fun.name()}: a sparse input cannot be bound densely")

    @classmethod
    def take(cls, cache: dict, fun: ca.Function) -> _Buffered:
        """A buffer of ``fun`` from a model's pool (:meth:`give_back`), else a new one.

        A buffer zeroes its work vector when made: for a swarm's chunk that is 11 MB
        (n = 1000) to 32 MB (n = 3000) of fresh pages, most of the page faults of a
        run. Taken out of the pool while in use, so two threads never share one.
        """
        pool = cache.get(("buffers",))
        buffer = pool.pop(fun, None) if pool else None
        return buffer if buffer is not None else cls(fun)

    @staticmethod
    def give_back(cache: dict, buffers) -> None:
        """Return buffers taken with :meth:`take`: one kept per function, for the
        :data:`POOLED_BUFFERS` functions returned last (a run of another length has
        another last chunk: without the bound, each length would keep its 32 MB at
        n = 3000)."""
        pool = cache.setdefault(("buffers",), {})
        for buffer in buffers:
            kept = pool.pop(buffer.fun, None)
            pool[buffer.fun] = kept if kept is not None else buffer  # now the newest
        for oldest in list(pool)[:-POOLED_BUFFERS]:  # list(): one step, safe beside threads
            pool.pop(oldest, None)

    def __call__(self, ins, outs) -> None:
        for i, a in enumerate(ins):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(outs):
            self._buffer.set_res(i, memoryview(self._sparse[i][1] if i in self._sparse else r))
        self._evaluate()
        if self._buffer.ret() != 0:  # pragma: no cover - CasADi raises first
            raise RuntimeError(f"{self._buffer} returned {self._buffer.ret()}")
        for i, (where, values) in self._sparse.items():
            outs[i][:] = 0.0
            outs[i][where] = values


def take_scratch(cache: dict, rows: int, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A chunk's row-major states and outputs, at least ``rows`` x nstates and x noutputs.

    One block is kept with the model between runs (``("scratch",)`` in its cache, the
    largest used, at most ``CHUNK`` rows) and taken out while in use, as
    :meth:`_Buffered.take` does with the chunk buffers: a run writes the same 12 MB
    (n = 1000; 36 MB at n = 3000) every time, without new pages, and two threads
    never share a block.
    """
    free = cache.pop(("scratch",), None)
    if free is not None and free[0].shape[0] >= rows:
        return free
    if free is not None:  # too small for this run: the new one replaces it
        rows = max(rows, free[0].shape[0])
    return _memory.empty((rows, nx)), _memory.empty((rows, ny))


def give_back_scratch(cache: dict, scratch) -> None:
    """Return a block lent by :func:`take_scratch`: the largest one is kept."""
    free = cache.get(("scratch",))
    if free is None or free[0].shape[0] < scratch[0].shape[0]:
        cache[("scratch",)] = scratch
