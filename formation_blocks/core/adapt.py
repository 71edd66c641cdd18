"""Any python-control system as a :class:`~formation_blocks.core.block.SymbolicBlock`.

A CasADi-backed block gives its own functions; an interconnection is composed
from its subsystems (:mod:`~formation_blocks.core.compose`); a ``StateSpace`` is
written out from its matrices; a plain ``ct.nlsys`` is traced into CasADi where
that is safe (:mod:`~formation_blocks.core.tracing`) and otherwise wrapped in a
callback that evaluates it numerically.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict

import casadi as ca
import control as ct
import numpy as np
import scipy.sparse as sp

from formation_blocks.core.block import (
    _ATTR,
    SymbolicBlock,
    _as_vector,
    function_name,
    make_function,
    sampling,
)
from formation_blocks.core.compose import compose
from formation_blocks.core.ctcompat import current_params
from formation_blocks.core.fingerprint import (
    Same,
    Unprovable,
    array_token,
    casadi_token,
    function_token,
    value_token,
)
from formation_blocks.core.purity import impure_reason
from formation_blocks.core.tracing import _traced_block

__all__ = ["symbolic_block", "system_key", "system_objects", "compose_interconnect"]


def symbolic_block(sys: ct.InputOutputSystem) -> SymbolicBlock:
    """The CasADi definition of any python-control system, as it is now.

    CasADi-backed blocks return their own functions; an interconnection is
    composed from its subsystems; a ``StateSpace`` is written out from its
    matrices; any other ``ct.nlsys`` is traced (:mod:`~formation_blocks.core.tracing`)
    or else wrapped in a CasADi callback that evaluates it numerically
    (``compiled=False``).

    Nothing is stored on ``sys``: what is built is kept in a process cache under
    the system's content key (:func:`system_key`), so an unchanged system is not
    built twice and a changed one (a matrix edited in place, a closure's gain,
    new names) is built again.

    Parameters
    ----------
    sys : control.InputOutputSystem
        Any python-control system.

    Returns
    -------
    SymbolicBlock
    """
    return _symbolic(sys, {})


def system_key(sys) -> tuple | None:
    """The content key of a python-control system or Diagram, None when unprovable.

    Two systems with equal keys have the same CasADi definition, up to parameter
    values (inputs of its functions, read at each call). See
    :mod:`formation_blocks.core.fingerprint`.

    Parameters
    ----------
    sys : control.InputOutputSystem or Diagram
        The system.

    Returns
    -------
    tuple or None
        The key; None when some value it depends on cannot be read with certainty.
    """
    try:
        return _key(sys, {})
    except Unprovable:
        return None


def system_objects(sys) -> tuple[int, ...]:
    """``id`` of ``sys`` and of every system below it (what a parameter lookup holds).

    Parameters
    ----------
    sys : control.InputOutputSystem or Diagram
        The system.

    Returns
    -------
    tuple of int
    """
    out = [id(sys)]
    for sub in getattr(sys, "blocks", None) or getattr(sys, "syslist", None) or ():
        out.extend(system_objects(sub))
    return tuple(out)


CACHE_SIZE = 256
"""Most definitions kept by content key (least recently used dropped first)."""
_BLOCKS: OrderedDict = OrderedDict()
_TRACED: OrderedDict = OrderedDict()  # content -> traced block, or None: not traceable


_LOCK = threading.Lock()


def _remember(cache: OrderedDict, key, value) -> None:
    with _LOCK:
        cache[key] = value
        cache.move_to_end(key)
        while len(cache) > CACHE_SIZE:
            cache.popitem(last=False)


def _recall(cache: OrderedDict, key):
    with _LOCK:
        try:
            value = cache[key]
        except KeyError:
            return _MISSING
        cache.move_to_end(key)
        return value


_MISSING = object()


def _labels(sys) -> tuple:
    dt = sys.dt
    return (
        type(sys).__name__,
        sys.name,
        (type(dt), dt),
        tuple(sys.state_index),  # the labels, in order (the dicts python-control keeps)
        tuple(sys.input_index),
        tuple(sys.output_index),
    )


_BLOCK_TOKENS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def block_token(block: SymbolicBlock) -> tuple:
    """The content of a :class:`SymbolicBlock`: its functions, sizes, parameter layout.

    Parameters
    ----------
    block : SymbolicBlock
        The block.

    Returns
    -------
    tuple
    """
    static = _BLOCK_TOKENS.get(block)
    if static is None:
        split = block.param_split
        static = (
            tuple(None if f is None else casadi_token(f)
                  for f in (block.update_p, block.output_p, block.step_p,
                            block.update_output_p)),
            (type(block.dt), block.dt),
            block.compiled,
            block.param_spec,
            None if block.direct is None else array_token(np.asarray(block.direct)),
            None if block.kernel is None else ("kernel", Same(block.kernel)),
            None if split is None else (split.states, split.params, casadi_token(split.update),
                                        casadi_token(split.update_output)),
        )  # fmt: skip
        _BLOCK_TOKENS[block] = static
    return (static, array_token(block.param_default))


def _key(sys, memo: dict):
    from formation_blocks.core.diagram import Diagram

    hit = memo.get(id(sys))
    if hit is not None:
        return hit[0]
    if isinstance(sys, Diagram):
        key = (
            "diagram",
            sys.name,
            tuple(_key(b, memo) for b in sys.blocks),
            value_token([sys.connections, sys.inplist, sys.outlist, sys.inputs, sys.outputs,
                         sys.ignore_outputs]),
        )  # fmt: skip
        memo[id(sys)] = (key, sys)
        return key
    if not isinstance(sys, ct.InputOutputSystem):
        raise TypeError(
            f"cannot simulate a {type(sys).__name__}: pass a python-control system "
            "(ct.nlsys, ct.ss, ct.interconnect) or a formation_blocks Diagram"
        )
    block = getattr(sys, _ATTR, None)
    if block is not None:
        key = ("library", _labels(sys), block_token(block))
    elif isinstance(sys, ct.InterconnectedSystem):
        key = (
            "interconnect",
            _labels(sys),
            array_token(sys.connect_map),
            array_token(sys.input_map),
            array_token(sys.output_map),
            tuple(_key(s, memo) for s in sys.syslist),
        )
    elif isinstance(sys, ct.StateSpace):
        key = ("statespace", _labels(sys), *(array_token(M) for M in (sys.A, sys.B, sys.C, sys.D)))
    elif isinstance(sys, ct.NonlinearIOSystem):
        content = (
            "nlsys",
            _labels(sys),
            function_token(sys.updfcn),
            function_token(sys.outfcn),
            _param_kinds(sys.params),
        )
        traced = _recall(_TRACED, content)
        if traced is _MISSING:
            traced = _traced_block(sys)
            _remember(_TRACED, content, traced)
        if traced is not None:
            key = content
        else:  # a callback evaluates this very object (its functions and params, live)
            key = ("callback", content, value_token(sys.params), Same(sys))
    else:
        raise TypeError(
            f"{type(sys).__name__} {sys.name!r} cannot be simulated by formation_blocks: "
            "use ct.nlsys, ct.ss or ct.interconnect"
        )
    memo[id(sys)] = (key, sys)
    return key


def _param_kinds(params: dict) -> tuple:
    """Names of the params and, for values that are not numbers, the values (tracing
    makes a number an input and refuses anything else)."""
    out = []
    for k, v in params.items():
        number = isinstance(v, int | float | np.floating) and not isinstance(v, bool)
        out.append((value_token(k), "number" if number else value_token(v)))
    return tuple(out)


def _symbolic(sys, memo: dict) -> SymbolicBlock:
    block = getattr(sys, _ATTR, None)
    if block is not None:
        return block
    try:
        key = _key(sys, memo)
    except Unprovable:
        key = None
    if key is not None:
        hit = _recall(_BLOCKS, key)
        if hit is not _MISSING:
            return hit
    if isinstance(sys, ct.InterconnectedSystem):
        block = compose_interconnect(sys, memo)
    elif isinstance(sys, ct.StateSpace):
        block = _statespace_block(sys)
    elif isinstance(sys, ct.NonlinearIOSystem):
        if key is None:  # not provably the same as anything built: trace it afresh
            traced = _traced_block(sys)
        else:
            traced = _recall(_TRACED, key[1] if key[0] == "callback" else key)
        block = traced if isinstance(traced, SymbolicBlock) else _callback_block(sys)
    else:
        raise TypeError(
            f"{type(sys).__name__} {sys.name!r} cannot be simulated by formation_blocks: "
            "use ct.nlsys, ct.ss or ct.interconnect"
        )
    if key is not None:
        _remember(_BLOCKS, key, block)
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
        return SymbolicBlock(None, out, upd, dt=sampling(sys.dt))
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

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        """:meth:`eval` on CasADi's own memory: no DM on the way in or out (a DM's
        conversion to numpy and back is most of a small callback's cost). The user's
        function gets fresh arrays, as python-control gives it."""
        t = float(_doubles(arg[0])[0])
        x, u = _doubles(arg[1]).copy(), _doubles(arg[2]).copy()
        value = _as_vector(self._fcn(t, x, u, current_params(self._sys)))
        out = _doubles(res[0])
        if value.size != out.size:
            raise ValueError(f"{self.name()}: the function gave {value.size} values, "
                             f"expected {out.size}")  # fmt: skip
        out[:] = value
        return 0


def _doubles(view) -> np.ndarray:
    """A CasADi buffer (a memoryview of doubles) as a numpy array on the same memory."""
    return np.frombuffer(view, dtype=float) if len(view) else np.zeros(0)


def _callback_block(sys: ct.NonlinearIOSystem) -> SymbolicBlock:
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
        return SymbolicBlock(
            None, output, update, dt=sampling(sys.dt), compiled=False, direct=direct
        )
    return SymbolicBlock(update, output, compiled=False, direct=direct)


def _probe_feedthrough(sys: ct.NonlinearIOSystem) -> np.ndarray:
    """Which outputs of a Python output function depend directly on which inputs.

    python-control's own rule first: an ``nlsys`` without an output function
    outputs its state, so nothing feeds through. Otherwise the function is
    evaluated at random points of three scales with each input perturbed in
    turn; an output that moves depends on that input. A function that fails
    at a probe point is taken to depend on everything (the safe answer: at
    worst a false algebraic loop, never a wrong evaluation order), and so is one
    with side effects, which is not probed.
    """
    nout, m = sys.noutputs, sys.ninputs
    if sys.outfcn is None or m == 0:
        return np.zeros((nout, m), dtype=bool)
    if impure_reason(sys.outfcn):  # never called before the run: taken to feed through
        return np.ones((nout, m), dtype=bool)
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


def compose_interconnect(sys: ct.InterconnectedSystem, memo: dict | None = None) -> SymbolicBlock:
    """The CasADi definition of a ``ct.interconnect`` result.

    Parameters
    ----------
    sys : control.InterconnectedSystem
        The interconnection; its subsystems are adapted one by one.
    memo : dict, optional
        Content keys already computed in this walk (by ``id``).

    Returns
    -------
    SymbolicBlock
    """
    memo = {} if memo is None else memo
    blocks = [_symbolic(s, memo) for s in sys.syslist]
    return compose(
        blocks,
        sp.csr_matrix(sys.connect_map),
        sp.csr_matrix(sys.input_map),
        sp.csr_matrix(sys.output_map),
        name=sys.name or "interconnect",
        names=[s.name for s in sys.syslist],
    )
