"""CasADi-backed python-control blocks.

A block's equations are written once, as CasADi functions of ``(t, x, u)``.
:func:`casadi_nlsys` wraps them in an ordinary ``ct.nlsys`` whose callbacks
evaluate those functions numerically, and keeps the functions on the system so
that the compiled engine and the exact linearization reuse the *same*
definitions.
"""

from __future__ import annotations

import re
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
        ``(t, x, u) -> dx/dt``; zero for sampled states. None when the block
        has no continuous states.
    output : casadi.Function
        ``(t, x, u) -> y``.
    step : casadi.Function or None
        ``(t, x, u) -> x[k+1]`` for the sampled states (continuous states pass
        through unchanged); None when nothing is sampled.
    dt : float
        Sample period of ``step`` [s]; 0 when nothing is sampled.
    compiled : bool
        False when the functions call back into Python (a user's own block).
    """

    update: ca.Function | None
    output: ca.Function
    step: ca.Function | None = None
    dt: float = 0.0
    compiled: bool = True
    generic: tuple | None = None
    """``(update, output, step)`` taking a 4th argument ``p``, shared by every
    block of the same kind; ``param`` is this block's value of ``p``. Blocks
    that differ only in ``param`` (vehicles at different formation positions)
    are evaluated together by one ``Function.map``."""
    param: np.ndarray | None = None
    children: tuple = ()
    """Blocks this one was composed from: keeps numeric callbacks alive."""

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


def function_name(name: str) -> str:
    """A valid CasADi function name from any system name."""
    name = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", name)).strip("_") or "block"
    return name if name[0].isalpha() else "sys_" + name


def make_function(
    name: str,
    body: Callable[..., ca.SX | Sequence[ca.SX]],
    nstates: int,
    ninputs: int,
    nparams: int | None = None,
) -> ca.Function:
    """Build ``name(t, x, u)`` from a function of CasADi symbols.

    ``body`` receives scalar ``t`` and column vectors ``x``, ``u`` (and ``p``
    of length ``nparams`` when that is given: then the function is
    ``name(t, x, u, p)``) and returns one expression, or a list of scalars
    that are stacked.
    """
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", nstates)
    u = ca.SX.sym("u", ninputs)
    if nparams is None:
        args, names = [t, x, u], ["t", "x", "u"]
    else:
        args, names = [t, x, u, ca.SX.sym("p", nparams)], ["t", "x", "u", "p"]
    out = body(*args)
    if isinstance(out, list | tuple):
        out = ca.vertcat(*out)
    return ca.Function(name, args, [out], names, ["y"])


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
    param=None,
) -> ct.NonlinearIOSystem:
    """An ``ct.nlsys`` whose update and output functions are CasADi functions.

    Parameters
    ----------
    update, output : casadi.Function or None
        Functions of ``(t, x, u)`` (or ``(t, x, u, p)`` when ``param`` is
        given); ``update`` is None for a static block.
    inputs, outputs, states : sequence of str
        Signal names, in the order of the function's vectors.
    name : str
        Name of the system.
    dt : float, optional
        Sample period; 0 (default) for continuous time.
    param : array_like, optional
        This block's constant ``p``: the functions are shared by all blocks of
        the kind, and blocks differing only in ``p`` are batched by the engine.

    Returns
    -------
    control.NonlinearIOSystem
    """
    inputs, outputs, states = list(inputs), list(outputs), list(states)
    generic = None
    if param is not None:
        param = np.asarray(param, dtype=float).reshape(-1)
        generic = (update if not dt else None, output, update if dt else None)
        update = _bind(update, param) if update is not None else None
        output = _bind(output, param)
    if dt:
        block = SymbolicBlock(
            None, output, step=update, dt=float(dt), generic=generic, param=param
        )
    else:
        block = SymbolicBlock(update, output, generic=generic, param=param)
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


def _bind(fcn: ca.Function, param: np.ndarray) -> ca.Function:
    """``(t, x, u) -> fcn(t, x, u, param)`` as an SX function."""
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", fcn.size1_in(1))
    u = ca.SX.sym("u", fcn.size1_in(2))
    return ca.Function(fcn.name(), [t, x, u], [fcn(t, x, u, ca.DM(param))], ["t", "x", "u"], ["y"])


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
        return SymbolicBlock(None, out, step=upd, dt=float(sys.dt))
    return SymbolicBlock(upd, out)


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
        base = function_name(f"{sys.name}_{label}")
        cb = _NumericCallback(f"{base}_cb", fcn, n, m, nout, params)
        t, x, u = ca.MX.sym("t"), ca.MX.sym("x", n), ca.MX.sym("u", m)
        f = ca.Function(base, [t, x, u], [cb(t, x, u)], ["t", "x", "u"], ["y"])
        f._callback = cb  # keep the callback object alive as long as the function
        return f

    update = wrap("update", sys.updfcn, n) if n else None
    output = wrap("output", sys.outfcn or (lambda t, x, u, p: x), sys.noutputs)
    if sys.dt and n:
        return SymbolicBlock(None, output, step=update, dt=float(sys.dt), compiled=False)
    return SymbolicBlock(update, output, compiled=False)
