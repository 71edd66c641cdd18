"""CasADi-backed python-control blocks.

A block's equations are written once, as CasADi functions of ``(t, x, u)``.
:func:`casadi_nlsys` wraps them in an ordinary ``ct.nlsys`` whose callbacks
evaluate those functions numerically, and keeps the functions on the system so
that the compiled engine and the exact linearization reuse the *same*
definitions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import control as ct
import numpy as np

__all__ = ["SymbolicBlock", "casadi_nlsys", "make_function", "symbolic_block"]

_ATTR = "_formation_blocks_symbolic"


@dataclass(frozen=True, eq=False)
class SymbolicBlock:
    """The CasADi definition of one block.

    Attributes
    ----------
    update : casadi.Function or None
        ``(t, x, u) -> dx/dt`` (continuous) or ``x[k+1]`` (``dt > 0``);
        None for a static block.
    output : casadi.Function
        ``(t, x, u) -> y``.
    dt : float
        0 for continuous time, else the sample period [s].
    compiled : bool
        False when the functions call back into Python (a user's own block).
    """

    update: ca.Function | None
    output: ca.Function
    dt: float = 0.0
    compiled: bool = True

    @property
    def nstates(self) -> int:
        return self.output.size1_in(1)

    @property
    def ninputs(self) -> int:
        return self.output.size1_in(2)

    @property
    def noutputs(self) -> int:
        return self.output.size1_out(0)

    def feedthrough(self) -> np.ndarray:
        """Boolean matrix (noutputs x ninputs): does output i depend on input j."""
        if self.ninputs == 0 or self.noutputs == 0:
            return np.zeros((self.noutputs, self.ninputs), dtype=bool)
        if not self.compiled:
            return np.ones((self.noutputs, self.ninputs), dtype=bool)
        sp = self.output.jac_sparsity(0, 2)
        dense = np.zeros((self.noutputs, self.ninputs), dtype=bool)
        rows, cols = sp.get_triplet()
        dense[rows, cols] = True
        return dense


def make_function(
    name: str,
    body: Callable[[ca.SX, ca.SX, ca.SX], ca.SX | Sequence[ca.SX]],
    nstates: int,
    ninputs: int,
) -> ca.Function:
    """Build ``name(t, x, u)`` from a function of CasADi symbols.

    ``body`` receives scalar ``t`` and column vectors ``x``, ``u`` and returns
    one expression, or a list of scalars that are stacked.
    """
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", nstates)
    u = ca.SX.sym("u", ninputs)
    out = body(t, x, u)
    if isinstance(out, list | tuple):
        out = ca.vertcat(*out)
    return ca.Function(name, [t, x, u], [out], ["t", "x", "u"], ["y"])


def _as_vector(value) -> np.ndarray:
    return np.asarray(value, dtype=float).reshape(-1)


def casadi_nlsys(
    update: ca.Function | None,
    output: ca.Function,
    *,
    inputs: Sequence[str],
    outputs: Sequence[str],
    states: Sequence[str] = (),
    name: str,
    dt: float = 0,
) -> ct.NonlinearIOSystem:
    """An ``ct.nlsys`` whose update and output functions are CasADi functions.

    Parameters
    ----------
    update, output : casadi.Function or None
        Functions of ``(t, x, u)``; ``update`` is None for a static block.
    inputs, outputs, states : sequence of str
        Signal names, in the order of the function's vectors.
    name : str
        Name of the system.
    dt : float, optional
        Sample period; 0 (default) for continuous time.

    Returns
    -------
    control.NonlinearIOSystem
    """
    inputs, outputs, states = list(inputs), list(outputs), list(states)
    block = SymbolicBlock(update, output, float(dt or 0))
    if (block.nstates, block.ninputs, block.noutputs) != (
        len(states),
        len(inputs),
        len(outputs),
    ):
        raise ValueError(
            f"block {name!r}: the CasADi functions have "
            f"{block.nstates} states, {block.ninputs} inputs, {block.noutputs} outputs "
            f"but {len(states)}, {len(inputs)}, {len(outputs)} names were given"
        )

    def _outfcn(t, x, u, params):
        return _as_vector(output(t, x, u))

    if update is None:
        sys = ct.nlsys(None, _outfcn, inputs=inputs, outputs=outputs, name=name, dt=dt)
    else:

        def _updfcn(t, x, u, params):
            return _as_vector(update(t, x, u))

        sys = ct.nlsys(
            _updfcn, _outfcn, inputs=inputs, outputs=outputs, states=states, name=name, dt=dt
        )
    setattr(sys, _ATTR, block)
    return sys


def attach(sys: ct.InputOutputSystem, block: SymbolicBlock) -> None:
    """Record ``block`` as the symbolic definition of ``sys``."""
    setattr(sys, _ATTR, block)


def symbolic_block(sys: ct.InputOutputSystem) -> SymbolicBlock:
    """The CasADi definition of any python-control system.

    CasADi-backed blocks return their own functions; an interconnection is
    composed from its subsystems; a ``StateSpace`` is written out from its
    matrices; any other ``ct.nlsys`` is wrapped in a CasADi callback that
    evaluates it numerically (``compiled=False``).
    """
    block = getattr(sys, _ATTR, None)
    if block is not None:
        return block
    if isinstance(sys, ct.InterconnectedSystem):
        from ._compose import compose_interconnect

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


def _statespace_block(sys: ct.StateSpace) -> SymbolicBlock:
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    upd = make_function(
        f"{sys.name}_update", lambda t, x, u: ca.mtimes(A, x) + ca.mtimes(B, u), *B.shape
    )
    out = make_function(
        f"{sys.name}_output", lambda t, x, u: ca.mtimes(C, x) + ca.mtimes(D, u), *B.shape
    )
    return SymbolicBlock(upd if sys.nstates else None, out, float(sys.dt or 0))


class _NumericCallback(ca.Callback):
    """Evaluate a python-control callback ``f(t, x, u, params)`` inside CasADi."""

    def __init__(self, name: str, fcn, nstates: int, ninputs: int, nout: int, params):
        ca.Callback.__init__(self)
        self._fcn, self._sizes, self._params = fcn, (nstates, ninputs, nout), params
        self.construct(name, {"enable_fd": True})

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
        return [_as_vector(self._fcn(t, x, u, self._params))]


def _callback_block(sys: ct.NonlinearIOSystem) -> SymbolicBlock:
    params = dict(sys.params)
    n, m = sys.nstates, sys.ninputs

    def wrap(label, fcn, nout):
        cb = _NumericCallback(f"{sys.name}_{label}_cb", fcn, n, m, nout, params)
        t, x, u = ca.MX.sym("t"), ca.MX.sym("x", n), ca.MX.sym("u", m)
        f = ca.Function(f"{sys.name}_{label}", [t, x, u], [cb(t, x, u)], ["t", "x", "u"], ["y"])
        f._callback = cb  # keep the callback object alive as long as the function
        return f

    update = wrap("update", sys.updfcn, n) if n else None
    output = wrap("output", sys.outfcn, sys.noutputs)
    return SymbolicBlock(update, output, float(sys.dt or 0), compiled=False)
