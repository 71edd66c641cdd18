"""Any python-control system as a :class:`~formation_blocks.core.block.SymbolicBlock`.

A CasADi-backed block gives its own functions; an interconnection is composed
from its subsystems (:mod:`~formation_blocks.core.compose`); a ``StateSpace`` is
written out from its matrices; a plain ``ct.nlsys`` is traced into CasADi where
that is safe (:mod:`~formation_blocks.core.tracing`) and otherwise wrapped in a
callback that evaluates it numerically.
"""

from __future__ import annotations

import casadi as ca
import control as ct
import numpy as np
import scipy.sparse as sp

from formation_blocks.core.block import (
    _ATTR,
    SymbolicBlock,
    _as_vector,
    attach,
    function_name,
    make_function,
)
from formation_blocks.core.compose import compose
from formation_blocks.core.ctcompat import current_params
from formation_blocks.core.tracing import _traced_block

__all__ = ["symbolic_block", "compose_interconnect"]


def symbolic_block(sys: ct.InputOutputSystem) -> SymbolicBlock:
    """The CasADi definition of any python-control system.

    CasADi-backed blocks return their own functions; an interconnection is
    composed from its subsystems; a ``StateSpace`` is written out from its
    matrices; any other ``ct.nlsys`` is wrapped in a CasADi callback that
    evaluates it numerically (``compiled=False``).

    Parameters
    ----------
    sys : control.InputOutputSystem
        Any python-control system.

    Returns
    -------
    SymbolicBlock
    """
    block = getattr(sys, _ATTR, None)
    if block is not None:
        return block
    if isinstance(sys, ct.InterconnectedSystem):
        from formation_blocks.core.adapt import compose_interconnect

        block = compose_interconnect(sys)
    elif isinstance(sys, ct.StateSpace):
        block = _statespace_block(sys)
    elif isinstance(sys, ct.NonlinearIOSystem):
        block = _callback_block(sys)
    else:
        raise TypeError(
            f"{type(sys).__name__} {sys.name!r} cannot be simulated by formation_blocks: "
            "use ct.nlsys, ct.ss or ct.interconnect"
        )
    attach(sys, block)
    return block


def _sparse(matrix) -> ca.DM:
    """A DM holding only the nonzeros, so a zero D is no feedthrough."""
    import scipy.sparse as sparse

    csc = sparse.csc_matrix(np.asarray(matrix, dtype=float))
    csc.eliminate_zeros()
    csc.sort_indices()
    sparsity = ca.Sparsity(csc.shape[0], csc.shape[1], csc.indptr.tolist(), csc.indices.tolist())
    return ca.DM(sparsity, csc.data)


def _statespace_block(sys: ct.StateSpace) -> SymbolicBlock:
    A, B, C, D = (_sparse(M) for M in (sys.A, sys.B, sys.C, sys.D))
    base = function_name(sys.name or "statespace")
    upd = make_function(
        f"{base}_update", lambda t, x, u: ca.mtimes(A, x) + ca.mtimes(B, u), *B.shape
    )
    out = make_function(
        f"{base}_output", lambda t, x, u: ca.mtimes(C, x) + ca.mtimes(D, u), *B.shape
    )
    if not sys.nstates:
        return SymbolicBlock(None, out)
    if sys.dt:
        return SymbolicBlock(None, out, upd, dt=float(sys.dt))
    return SymbolicBlock(upd, out)


class _NumericCallback(ca.Callback):
    """Evaluate a python-control callback ``f(t, x, u, params)`` inside CasADi."""

    def __init__(self, name: str, fcn, nstates: int, ninputs: int, nout: int, sys):
        ca.Callback.__init__(self)
        # the system's current params are read at every evaluation, as python-control does
        self._fcn, self._sizes, self._sys = fcn, (nstates, ninputs, nout), sys
        # derivatives as ct.linearize takes them: forward differences of 1e-6 (a piecewise
        # function, int(gear), then has the derivative python-control gives it)
        self.construct(name, {"enable_fd": True, "fd_method": "forward",
                              "fd_options": {"h": 1e-6, "h_iter": False}})  # fmt: skip

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((1, self._sizes[0], self._sizes[1])[i], 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self._sizes[2], 1)

    def eval(self, args):
        t = float(args[0])
        x = np.asarray(args[1]).reshape(-1)
        u = np.asarray(args[2]).reshape(-1)
        return [_as_vector(self._fcn(t, x, u, current_params(self._sys)))]


def _callback_block(sys: ct.NonlinearIOSystem) -> SymbolicBlock:
    traced = _traced_block(sys)
    if traced is not None:
        return traced
    n, m = sys.nstates, sys.ninputs

    def wrap(label, fcn, nout):
        base = function_name(f"{sys.name}_{label}")
        cb = _NumericCallback(f"{base}_cb", fcn, n, m, nout, sys)
        t, x, u = ca.MX.sym("t"), ca.MX.sym("x", n), ca.MX.sym("u", m)
        f = ca.Function(base, [t, x, u], [cb(t, x, u)], ["t", "x", "u"], ["y"])
        f._callback = cb  # keep the callback object alive as long as the function
        return f

    update = wrap("update", sys.updfcn, n) if n else None
    output = wrap("output", sys.outfcn or (lambda t, x, u, p: x), sys.noutputs)
    direct = _probe_feedthrough(sys)
    if sys.dt and n:
        return SymbolicBlock(None, output, update, dt=float(sys.dt), compiled=False, direct=direct)
    return SymbolicBlock(update, output, compiled=False, direct=direct)


def _probe_feedthrough(sys: ct.NonlinearIOSystem) -> np.ndarray:
    """Which outputs of a Python output function depend directly on which inputs.

    python-control's own rule first: an ``nlsys`` without an output function
    outputs its state, so nothing feeds through. Otherwise the function is
    evaluated at random points of three scales with each input perturbed in
    turn; an output that moves depends on that input. A function that fails
    at a probe point is taken to depend on everything (the safe answer: at
    worst a false algebraic loop, never a wrong evaluation order).
    """
    nout, m = sys.noutputs, sys.ninputs
    if sys.outfcn is None or m == 0:
        return np.zeros((nout, m), dtype=bool)
    found = np.zeros((nout, m), dtype=bool)
    rng = np.random.default_rng(20160)
    params = dict(sys.params)
    try:
        for scale in (0.01, 1.0, 30.0):
            t = float(rng.uniform(0.0, 1.0))
            x = scale * rng.standard_normal(sys.nstates)
            u = scale * rng.standard_normal(m)
            y0 = _as_vector(sys.outfcn(t, x, u, params))
            for j in range(m):
                for step in (1e-3 * max(scale, 1.0), 0.5 * scale + 0.1):
                    du = u.copy()
                    du[j] += step
                    y = _as_vector(sys.outfcn(t, x, du, params))
                    found[:, j] |= ~np.isclose(y, y0, rtol=0.0, atol=0.0) | ~np.isfinite(y)
    except Exception:  # noqa: BLE001 - any failure: assume full feedthrough
        return np.ones((nout, m), dtype=bool)
    return found


def compose_interconnect(sys: ct.InterconnectedSystem) -> SymbolicBlock:
    """The CasADi definition of a ``ct.interconnect`` result.

    Parameters
    ----------
    sys : control.InterconnectedSystem
        The interconnection; its subsystems are adapted one by one.

    Returns
    -------
    SymbolicBlock
    """
    blocks = [symbolic_block(s) for s in sys.syslist]
    return compose(
        blocks,
        sp.csr_matrix(sys.connect_map),
        sp.csr_matrix(sys.input_map),
        sp.csr_matrix(sys.output_map),
        name=sys.name or "interconnect",
        names=[s.name for s in sys.syslist],
    )
