"""CasADi-backed python-control blocks.

A block's equations are written once, as CasADi functions of ``(t, x, u)``.
:func:`casadi_nlsys` wraps them in an ordinary ``ct.nlsys`` whose callbacks
evaluate those functions numerically, and keeps the functions on the system so
that the compiled engine and the exact linearization reuse the *same*
definitions.
"""

from __future__ import annotations

import contextlib
import copy
import difflib
import functools
import re
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import control as ct
import numpy as np

from .params import ParamValues, check_param_values

__all__ = [
    "SymbolicBlock",
    "casadi_nlsys",
    "make_function",
    "leaf_systems",
    "pack_params",
    "param_namespace",
    "resolve_params",
    "symbolic_block",
]

_ATTR = "_formation_blocks_symbolic"


ParamSpec = tuple[tuple[str, int], ...]
"""Names and sizes of one leaf block's parameter vector ``p``, in order."""


@dataclass(frozen=True, eq=False)
class SymbolicBlock:
    """The CasADi definition of one block.

    Every function takes ``(t, x, u, p)``: ``p`` is the block's parameter
    vector (empty for a block without parameters), so one compiled function
    serves every parameter value. Functions of ``(t, x, u)`` given to the
    constructor are wrapped to take an empty ``p``.

    Attributes
    ----------
    update_p : casadi.Function or None
        ``(t, x, u, p) -> dx/dt``; zero for sampled states. None when the
        block has no continuous states.
    output_p : casadi.Function
        ``(t, x, u, p) -> y``.
    step_p : casadi.Function or None
        ``(t, x, u, p) -> x[k+1]`` for the sampled states (continuous states
        pass through unchanged); None when nothing is sampled.
    dt : float
        Sample period of ``step_p`` [s]; 0 when nothing is sampled.
    compiled : bool
        False when the functions call back into Python (a user's own block).
    param_spec : tuple of ParamSpec
        One entry per leaf block (python-control system without subsystems),
        in the order python-control lists them (depth first through
        ``syslist``): the names and sizes that make up ``p``. A composed
        block's ``p`` is its leaves' vectors one after the other.
    param_default : ndarray
        ``p`` from the block's own ``params`` (its defaults): what
        :attr:`update`, :attr:`output` and :attr:`step` are bound to.
    """

    update_p: ca.Function | None
    output_p: ca.Function
    step_p: ca.Function | None = None
    dt: float = 0.0
    compiled: bool = True
    param_spec: tuple = ((),)
    param_default: np.ndarray | None = None
    children: tuple = ()
    """Blocks this one was composed from: keeps numeric callbacks alive."""
    direct: np.ndarray | None = None
    """For a block CasADi cannot see into (a Python callback): which outputs
    depend directly on which inputs, (noutputs x ninputs) booleans; None:
    assume all do."""
    kernel: Callable[..., ca.Function | None] | None = None
    """For simulation only: a factory of compiled C that computes exactly what
    :attr:`output_p` computes (same inputs and outputs, no derivatives), or
    None when it cannot be built; the engine's SIMD path uses it in place of
    the interpreted function (the ideal links, issue 15). ``kernel(order)``
    asks for the outputs permuted (output j is the block's output
    ``order[j]``, the order its readers take them); None if it cannot."""
    update_output_p: ca.Function | None = None
    """``(t, x, u, p) -> (dx/dt, y)`` from one graph, so that what both need
    (a correction QP, the links) is evaluated once; a composed block has it
    (see :func:`formation_blocks._compose.compose`), None elsewhere."""
    param_split: tuple | None = None
    """For a swarm composed by gathers: a :class:`formation_blocks._compose.Split`,
    its functions of the state and parameter slices of each run of identical
    blocks (``(t, x_1, ..., x_m, u, p_1, ..., p_k) -> (dx_1, ..., dx_m)``). The
    engine cuts x and p once per output interval and keeps the runs apart
    through the steps; None elsewhere."""

    def __post_init__(self) -> None:
        for name in ("update_p", "output_p", "step_p"):
            fcn = getattr(self, name)
            if fcn is not None and fcn.n_in() == 3:
                object.__setattr__(self, name, _with_empty_p(fcn))
        if self.param_default is None:
            object.__setattr__(self, "param_default", np.zeros(self.nparams))
        else:
            object.__setattr__(
                self, "param_default", np.asarray(self.param_default, dtype=float).reshape(-1)
            )
        if self.param_default.size != self.nparams or self.output_p.size1_in(3) != self.nparams:
            raise ValueError(
                f"{self.output_p.name()}: parameter vector of {self.output_p.size1_in(3)} "
                f"values, {self.nparams} in the parameter names and {self.param_default.size} "
                "defaults; make them agree"
            )

    @property
    def nstates(self) -> int:
        return self.output_p.size1_in(1)

    @property
    def ninputs(self) -> int:
        return self.output_p.size1_in(2)

    @property
    def noutputs(self) -> int:
        return self.output_p.size1_out(0)

    @functools.cached_property
    def nparams(self) -> int:
        """Length of ``p``."""
        return sum(size for leaf in self.param_spec for _, size in leaf)

    @property
    def nleaves(self) -> int:
        return len(self.param_spec)

    # the (t, x, u) forms, bound to the defaults: for tests, plots, notebooks
    @functools.cached_property
    def update(self) -> ca.Function | None:
        """``(t, x, u) -> dx/dt`` at :attr:`param_default`."""
        return _bind(self.update_p, self.param_default) if self.update_p is not None else None

    @functools.cached_property
    def output(self) -> ca.Function:
        """``(t, x, u) -> y`` at :attr:`param_default`."""
        return _bind(self.output_p, self.param_default)

    @functools.cached_property
    def step(self) -> ca.Function | None:
        """``(t, x, u) -> x[k+1]`` at :attr:`param_default`."""
        return _bind(self.step_p, self.param_default) if self.step_p is not None else None

    def feedthrough(self) -> np.ndarray:
        """Boolean matrix (noutputs x ninputs): does output i depend on input j."""
        if self.ninputs == 0 or self.noutputs == 0:
            return np.zeros((self.noutputs, self.ninputs), dtype=bool)
        if not self.compiled:
            if self.direct is not None:
                return np.asarray(self.direct, dtype=bool)
            return np.ones((self.noutputs, self.ninputs), dtype=bool)
        sp = self.output_p.jac_sparsity(0, 2)
        dense = np.zeros((self.noutputs, self.ninputs), dtype=bool)
        rows, cols = sp.get_triplet()
        dense[rows, cols] = True
        return dense


_EMPTY_P: dict[int, tuple[ca.Function, ca.Function]] = {}


def _with_empty_p(fcn: ca.Function) -> ca.Function:
    """``(t, x, u) -> f`` as ``(t, x, u, p) -> f`` with an empty ``p``, cached per function."""
    hit = _EMPTY_P.get(id(fcn))
    if hit is not None and hit[0] is fcn:
        return hit[1]
    sym = ca.SX if fcn.is_a("SXFunction") else ca.MX
    args = [sym.sym(fcn.name_in(i), fcn.sparsity_in(i)) for i in range(3)] + [sym.sym("p", 0)]
    wrapped = ca.Function(
        fcn.name(), args, fcn.call(args[:3]), ["t", "x", "u", "p"], fcn.name_out()
    )
    _EMPTY_P[id(fcn)] = (fcn, wrapped)
    return wrapped


_CONSTANT = "#constant"
"""Parameter name of a ``casadi_nlsys(param=...)`` vector: never in a params dict."""


def pack_params(spec: ParamSpec, values: dict, default: np.ndarray, label: str) -> np.ndarray:
    """One leaf's ``p`` from a python-control params dict (missing names: default)."""
    out = np.array(default, dtype=float)
    pos = 0
    for name, size in spec:
        if name in values:
            try:
                value = np.asarray(values[name], dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise TypeError(
                    f"{label}: parameter {name!r} = {values[name]!r} is not a number"
                ) from None
            if value.size != size:
                raise ValueError(
                    f"{label}: parameter {name!r} needs {size} value(s), got {value.size}"
                )
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{label}: parameter {name!r} = {values[name]!r} must be finite")
            out[pos : pos + size] = value
        pos += size
    return out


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
    params: Sequence[str] | dict | None = None,
) -> ca.Function:
    """Build ``name(t, x, u)`` from a function of CasADi symbols.

    ``body`` receives scalar ``t`` and column vectors ``x``, ``u`` and returns
    one expression, or a list of scalars that are stacked. With ``nparams``
    the function is ``name(t, x, u, p)`` and ``body`` also gets ``p``, a
    vector of that length. With ``params`` (parameter names, or a dict of
    name -> default whose sizes are taken from the values) it is
    ``name(t, x, u, p)`` too, and ``body`` gets a namespace whose attributes
    are the named pieces of ``p`` (scalars for scalar parameters).
    """
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", nstates)
    u = ca.SX.sym("u", ninputs)
    if params is not None:
        sizes = (
            {k: int(np.asarray(v).size) for k, v in params.items()}
            if isinstance(params, dict)
            else dict.fromkeys(params, 1)
        )
        p = ca.SX.sym("p", sum(sizes.values()))
        args, names = [t, x, u, p], ["t", "x", "u", "p"]
        out = body(t, x, u, param_namespace(p, sizes))
    elif nparams is None:
        args, names = [t, x, u], ["t", "x", "u"]
        out = body(*args)
    else:
        args, names = [t, x, u, ca.SX.sym("p", nparams)], ["t", "x", "u", "p"]
        out = body(*args)
    if isinstance(out, list | tuple):
        out = ca.vertcat(*out)
    return ca.Function(name, args, [out], names, ["y"])


def param_namespace(p, sizes: dict[str, int]) -> types.SimpleNamespace:
    """Attributes named as the parameters, each its slice of the symbol ``p``."""
    pieces, pos = {}, 0
    for key, size in sizes.items():
        pieces[key] = p[pos] if size == 1 else p[pos : pos + size]
        pos += size
    return types.SimpleNamespace(**pieces)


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
    params: dict | None = None,
    param=None,
) -> ct.NonlinearIOSystem:
    """An ``ct.nlsys`` whose update and output functions are CasADi functions.

    Parameters
    ----------
    update, output : casadi.Function or None
        Functions of ``(t, x, u)``, or of ``(t, x, u, p)`` when ``params`` is
        given (``p`` stacks the parameter values in the order of ``params``);
        ``update`` is None for a static block.
    inputs, outputs, states : sequence of str
        Signal names, in the order of the function's vectors.
    name : str
        Name of the system.
    dt : float, optional
        Sample period; 0 (default) for continuous time.
    params : dict, optional
        The block's python-control parameters and their defaults (numbers or
        arrays): ``sys.params``. Each is a symbolic input of the compiled
        model, so changing a value never recompiles.
    param : array_like, optional
        A constant vector ``p`` of this block that is not a python-control
        parameter (blocks of one kind differing only in it are batched);
        the functions then take ``(t, x, u, p)`` with this ``p``. Not with
        ``params``.

    Returns
    -------
    control.NonlinearIOSystem
        An ordinary python-control system (``ct.input_output_response``,
        ``ct.interconnect`` and ``ct.linearize`` use its callbacks) whose
        CasADi functions the engine compiles and differentiates exactly.

    Examples
    --------
    A first-order lag with its time constant as a parameter:

    >>> import numpy as np
    >>> import formation_blocks as fb
    >>> law = lambda t, x, u, q: (u - x) / q.tau  # q: the named parameters
    >>> upd = fb.make_function("lag_update", law, 1, 1, params=["tau"])
    >>> out = fb.make_function("lag_output", lambda t, x, u, q: x, 1, 1, params=["tau"])
    >>> lag = fb.casadi_nlsys(upd, out, inputs=["u"], outputs=["y"], states=["x"],
    ...                       name="lag", params={"tau": 0.5})
    >>> resp = fb.simulate(lag, np.linspace(0, 2, 21), 1.0, params={"tau": 0.25})
    >>> round(float(resp.outputs[-1]), 4)
    0.9997
    """
    inputs, outputs, states = list(inputs), list(outputs), list(states)
    checked = isinstance(params, ParamValues)  # thesis constants: their rules hold at call time
    params = dict(params or {})
    spec = tuple(
        (str(key), int(np.asarray(value, dtype=float).size)) for key, value in params.items()
    )
    default = pack_params(spec, params, np.zeros(sum(s for _, s in spec)), name)
    if param is not None:
        if params:
            raise ValueError(f"block {name!r}: give params or param, not both")
        default = np.asarray(param, dtype=float).reshape(-1)
        spec = ((_CONSTANT, default.size),)  # a name no params dict holds: always the default
    for fcn in (update, output):
        if fcn is not None and fcn.n_in() == 3 and spec:
            raise ValueError(
                f"block {name!r}: params given but {fcn.name()} takes (t, x, u); "
                "write it as a function of (t, x, u, p)"
            )
    if dt:
        block = SymbolicBlock(None, output, update, dt=float(dt), param_spec=(spec,),
                              param_default=default)  # fmt: skip
    else:
        block = SymbolicBlock(update, output, param_spec=(spec,), param_default=default)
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
    updfcn, outfcn = _callbacks(block, name)
    sys = ct.nlsys(
        updfcn,
        outfcn,
        inputs=len(inputs),  # the names below: ct.nlsys matches a regex per name (54 000
        outputs=len(outputs),  # for the ideal links at n = 3000, 0.15 s)
        **({} if updfcn is None else {"states": states}),
        name=name,
        dt=dt,
        params=params,
    )
    sys.input_index = _signal_index(inputs, name, "input")
    sys.output_index = _signal_index(outputs, name, "output")
    setattr(sys, _ATTR, block)
    if checked:
        sys._formation_blocks_checked = True
    return sys


def _signal_index(names: list, block: str, kind: str) -> dict[str, int]:
    """``{name: position}``, the table ``ct.nlsys`` builds from a list of signal names
    (a repeated name keeps its last position, as there), with its check that no name
    holds a ``.``, done without a regex per name."""
    for signal in names:
        if type(signal) is not str:
            raise TypeError(f"block {block!r}: {kind} names must be strings, got {signal!r}")
    if any("." in signal for signal in names):
        bad = next(signal for signal in names if "." in signal)
        raise ValueError(
            f"block {block!r}: invalid {kind} name {bad!r} ('.' not allowed: it separates "
            "the block from the signal in a spec)"
        )
    return {signal: k for k, signal in enumerate(names)}


def _callbacks(block: SymbolicBlock, name: str):
    """python-control's ``(updfcn, outfcn)`` evaluating ``block`` (updfcn None: static)."""
    (spec,), default = block.param_spec, block.param_default
    out_p = block.output_p
    upd_p = block.step_p if block.dt else block.update_p

    def pvec(values):
        return pack_params(spec, values, default, name) if spec and values else default

    def outfcn(t, x, u, params):
        return _as_vector(out_p(t, x, u, pvec(params)))

    if upd_p is None:
        return None, outfcn

    def updfcn(t, x, u, params):
        return _as_vector(upd_p(t, x, u, pvec(params)))

    return updfcn, outfcn


def restamp(proto: ct.NonlinearIOSystem, name: str, params: dict) -> ct.NonlinearIOSystem:
    """A copy of the :func:`casadi_nlsys` block ``proto`` with its own name and params.

    What ``casadi_nlsys`` with the same functions and signals would build, at
    once: ``ct.nlsys`` parses every signal name again for each of n blocks
    (issue 15: 1000 consensus blocks were a third of building n = 1000). The
    copy shares the signal tables and the CasADi functions; it has its own
    ``params`` (the same sizes in the same order as ``proto``'s; the names may
    differ) and callbacks bound to them.

    Parameters
    ----------
    proto : control.NonlinearIOSystem
        A block made by :func:`casadi_nlsys` with ``params``.
    name : str
        The new block's name.
    params : dict
        Its python-control parameters and their defaults.

    Returns
    -------
    control.NonlinearIOSystem
        The new block.

    Raises
    ------
    ValueError
        If the sizes of ``params`` are not those of ``proto``'s.
    """
    block = getattr(proto, _ATTR)
    params = dict(params)
    spec = tuple(
        (str(key), int(np.asarray(value, dtype=float).size)) for key, value in params.items()
    )
    if [n for _, n in spec] != [n for _, n in block.param_spec[0]]:
        raise ValueError(
            f"block {name!r}: params of sizes {[n for _, n in spec]}, but the block it is "
            f"stamped from has {[n for _, n in block.param_spec[0]]}"
        )
    default = pack_params(spec, params, np.zeros(sum(n for _, n in spec)), name)
    stamped = _shallow_copy(block)  # checked already: the same functions, sizes as proto's
    object.__setattr__(stamped, "param_spec", (spec,))
    object.__setattr__(stamped, "param_default", default)
    new = _shallow_copy(proto)
    new.name = name
    new.params, new._current_params = dict(params), dict(params)
    new.__dict__.pop("_formation_blocks_compiled", None)  # a compiled model is cached per system
    new.updfcn, new.outfcn = _callbacks(stamped, name)
    setattr(new, _ATTR, stamped)
    return new


def _shallow_copy(obj):
    """``copy.copy(obj)`` for an object with a plain instance dict and no copy hooks (a
    python-control system, a :class:`SymbolicBlock`): the same new object, without the
    pickle protocol's detour (n = 3000: 6 ms instead of 30 ms over the vehicles)."""
    cls = type(obj)
    if hasattr(cls, "__copy__") or hasattr(cls, "__slots__") or not hasattr(obj, "__dict__"):
        return copy.copy(obj)
    new = object.__new__(cls)
    new.__dict__.update(obj.__dict__)
    return new


def _bind(fcn: ca.Function, param: np.ndarray) -> ca.Function:
    """``(t, x, u) -> fcn(t, x, u, param)``."""
    sym = ca.SX if fcn.is_a("SXFunction") else ca.MX
    t = sym.sym("t")
    x = sym.sym("x", fcn.size1_in(1))
    u = sym.sym("u", fcn.size1_in(2))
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
        return [_as_vector(self._fcn(t, x, u, self._sys._current_params))]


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


def leaf_systems(sys) -> list:
    """The leaf systems (no subsystems) of ``sys``, depth first, as python-control lists them."""
    from .diagram import Diagram

    if isinstance(sys, Diagram):
        return [leaf for b in sys.blocks for leaf in leaf_systems(b)]
    if isinstance(sys, ct.InterconnectedSystem):
        return [leaf for s in sys.syslist for leaf in leaf_systems(s)]
    return [sys]


def resolve_params(system, block: SymbolicBlock, params=None, cache: dict | None = None):
    """The parameter vector ``p`` of ``block`` for ``system`` and call-time ``params``.

    python-control's own ``_update_params`` pushes the values down
    (call time over interconnect over block, every ``params`` read now); ``p``
    stacks, leaf by leaf, the values of the names each CasADi-backed leaf
    declares. Plain ``ct.nlsys`` leaves read their updated dict when evaluated.
    """
    if params is not None and not isinstance(params, dict):
        raise TypeError(f"params must be a dict of name -> value, got {type(params).__name__}")
    cache = {} if cache is None else cache
    if block.compiled:  # no leaf reads its dict when evaluated: look the values up directly
        if params:
            _check_declared(system, block, params, cache)
        P = _lookup_params(system, block, params, cache)
        if P is not None:
            return P
    system._update_params(params)
    leaves = cache.get("leaves")
    if leaves is None:
        found = leaf_systems(system)
        if len(found) != block.nleaves:
            raise RuntimeError(
                f"{system.name}: {len(found)} leaf systems but its CasADi definition has "
                f"{block.nleaves}; rebuild the model"
            )
        sizes = [sum(n for _, n in spec) for spec in block.param_spec]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        leaves = [
            (leaf, spec, int(offsets[k]))
            for k, (leaf, spec) in enumerate(zip(found, block.param_spec, strict=True))
            if spec
        ]
        cache["leaves"] = leaves
    P = block.param_default.copy()
    for leaf, spec, pos in leaves:
        values = leaf._current_params
        for key, size in spec:
            value = values.get(key)
            if value is not None:
                if size == 1 and type(value) is float:  # the common case, fast
                    P[pos] = value
                else:
                    P[pos : pos + size] = pack_params(
                        ((key, size),), values, np.zeros(size), leaf.name
                    )
            pos += size
    if not np.all(np.isfinite(P)):
        bad = sorted(
            {key for leaf, spec, _ in leaves for key, _ in spec
             if not np.all(np.isfinite(np.asarray(leaf._current_params.get(key, 0.0), float)))}
        )  # fmt: skip
        raise ValueError(f"{system.name}: parameters {bad} must be finite")
    for leaf, spec, _ in leaves:  # the rules of the parameter classes (kp > 0, m > 0, ...)
        if getattr(leaf, "_formation_blocks_checked", False):
            values = leaf._current_params
            mine = {k: values[k] for k, _ in spec if k in values}
            seen = tuple(mine.items())
            if leaf.__dict__.get("_formation_blocks_passed") != seen:  # checked once per set
                check_param_values(mine, leaf.name)
                leaf._formation_blocks_passed = seen
    return P


def _leaf_chains(sys, above=()) -> list:
    """``(leaf, ancestors)`` for every leaf of ``sys`` in :func:`leaf_systems` order;
    ``ancestors`` from the outermost system down to the leaf's parent."""
    from .diagram import Diagram

    children = sys.blocks if isinstance(sys, Diagram) else getattr(sys, "syslist", None)
    if children is None or not isinstance(sys, Diagram | ct.InterconnectedSystem):
        return [(sys, above)]
    return [chain for s in children for chain in _leaf_chains(s, (*above, sys))]


def _check_declared(system, block: SymbolicBlock, params: dict, cache: dict) -> None:
    """Refuse call-time names that no block reads (python-control would pass them unread).

    Every leaf of a compiled model declares the names it reads (``sys.params``,
    or what tracing a plain ``ct.nlsys`` recorded), so a name outside them
    cannot change the result; a misspelt ``kp`` would otherwise be ignored
    without a word.
    """
    declared = cache.get("declared")
    if declared is None:
        declared = cache["declared"] = frozenset(k for spec in block.param_spec for k, _ in spec)
    unknown = [k for k in params if k not in declared]
    if unknown:
        near = {k: difflib.get_close_matches(str(k), declared, n=1) for k in unknown}
        hints = "; ".join(f"{k!r}" + (f" (did you mean {m[0]!r}?)" if m else "")
                          for k, m in near.items())  # fmt: skip
        raise ValueError(
            f"{system.name}: params {hints}: no block of this model reads "
            f"{'it' if len(unknown) == 1 else 'them'}, so the value would be ignored. "
            f"The model's parameters: {', '.join(sorted(declared)) or 'none'}"
        )


def _lookup_params(system, block: SymbolicBlock, params, cache: dict) -> np.ndarray | None:
    """``p`` as python-control's push would give it, without pushing (issue 15).

    ``_update_params`` copies, for every leaf, the merged dicts of all its
    ancestors: n blocks each receiving the Diagram's n-entry dict is O(n^2)
    (a fifth of a warm n = 1000 run). The value a leaf sees for a name is the
    first found in: the call-time ``params``, the outermost system's
    ``params``, ..., the leaf's parent's, the leaf's own (python-control's
    precedence). Every dict is read now. None for a non-finite value (the
    caller then takes the general path, which names every bad parameter).
    """
    chains = cache.get("chains")
    if chains is None:
        found = _leaf_chains(system)
        if len(found) != block.nleaves:
            return None
        sizes = [sum(n for _, n in spec) for spec in block.param_spec]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        chains = [
            (leaf, ancestors, spec, int(offsets[k]))
            for k, ((leaf, ancestors), spec) in enumerate(
                zip(found, block.param_spec, strict=True)
            )
            if spec
        ]
        cache["chains"] = chains
    P = block.param_default.copy()
    call = params or {}
    checks = []
    for leaf, ancestors, spec, pos in chains:
        dicts = [d for d in (call, *(a.params for a in ancestors), leaf.params) if d]
        mine = None
        if len(dicts) == 1:  # the common case: only the leaf's own dict holds values
            d = dicts[0]
            mine = {key: d[key] for key, _ in spec if key in d}
            values = list(mine.values())
            if len(mine) == len(spec) and all(type(v) is float for v in values):
                if all(size == 1 for _, size in spec):
                    P[pos : pos + len(values)] = values  # one numpy write for the leaf
                else:
                    mine = None
            else:
                mine = None
        if mine is None:
            mine = {}
            for key, size in spec:
                for d in dicts:
                    if key in d:
                        value = mine[key] = d[key]
                        if size == 1 and type(value) is float:
                            P[pos] = value
                        else:
                            P[pos : pos + size] = pack_params(
                                ((key, size),), d, P[pos : pos + size], leaf.name
                            )
                        break
                pos += size
        if getattr(leaf, "_formation_blocks_checked", False):
            checks.append((leaf, mine))
    if not np.all(np.isfinite(P)):
        return None  # the general path names every bad parameter
    for leaf, mine in checks:  # the parameter classes' rules (kp > 0, ...)
        seen = tuple(mine.items())
        if leaf.__dict__.get("_formation_blocks_passed") != seen:  # checked once per set
            _check_once(mine, seen, leaf.name)
            leaf._formation_blocks_passed = seen
    return P


_PASSED: dict = {}
"""Value sets that passed :func:`check_param_values` (1000 identical vehicles: one check)."""


def _check_once(values: dict, seen: tuple, label: str) -> None:
    try:
        if seen in _PASSED:
            return
    except TypeError:  # an array value: not hashable, check it every time
        check_param_values(values, label)
        return
    check_param_values(values, label)
    if len(_PASSED) > 4096:
        _PASSED.clear()
    _PASSED[seen] = True


class _SymbolicParams(dict):
    """A params dict whose numeric values are CasADi symbols, recording what is read.

    ``params[k]`` and ``params.get(k, default)`` give a symbol (the value of
    ``k`` becomes an input of the traced function, so call-time and
    interconnect params reach it, as in python-control); the default is
    ``sys.params[k]`` or the ``get`` default.
    """

    def __init__(self, values: dict):
        super().__init__(values)
        self._values = values
        self.defaults: dict = {}
        self.symbols: dict = {}

    def _symbol(self, key, default):
        if isinstance(default, bool) or not isinstance(default, int | float | np.floating):
            raise TypeError(f"parameter {key!r} is not a number: the block is not traced")
        if key not in self.symbols:
            self.defaults[key] = float(default)
            self.symbols[key] = ca.SX.sym(str(key))
        return self.symbols[key]

    def __getitem__(self, key):
        if key in self._values:
            return self._symbol(key, self._values[key])
        raise KeyError(key)

    def get(self, key, default=None):
        if key in self._values:
            return self._symbol(key, self._values[key])
        if default is None:
            return None
        return self._symbol(key, default)


@contextlib.contextmanager
def _no_float():
    """While tracing, ``float(symbol)`` raises (CasADi returns NaN, which would
    silently turn a branch on a value into a constant)."""

    def refuse(self):
        raise TypeError("a symbol has no float value")

    saved = {name: ca.SX.__dict__.get(name) for name in ("__float__", "__int__")}
    try:
        ca.SX.__float__ = refuse
        ca.SX.__int__ = refuse
        yield
    finally:
        for name, method in saved.items():
            if method is None:
                delattr(ca.SX, name)
            else:
                setattr(ca.SX, name, method)


MAX_PATHS = 16
"""Most paths through branches on symbols that tracing follows (more: a callback)."""
MAX_BRANCHES = 32
"""Most branches on symbols in one path (a ``while`` on a symbol never ends)."""


class _TooManyPaths(Exception):
    pass


class _Paths:
    """Follow every path of a Python function through its branches on symbolic values.

    While active, ``bool(symbol)`` (an ``if`` on ``vd != 0``) does not fail:
    it answers from a script of decisions (True where the script ends) and
    records the condition. :meth:`trace` calls the function once per path
    (depth first: flip the last True) and joins the results with
    ``casadi.if_else`` along the decision tree, so the traced function is the
    Python one at every point, whichever way its branches go.
    """

    def __init__(self):
        self.script: list[bool] = []
        self.taken: list[bool] = []
        self.conds: list = []

    def decide(self, original, sx) -> bool:
        try:
            return original(sx)  # a constant: its own truth value
        except RuntimeError:
            pass
        if sx.numel() != 1 or len(self.taken) >= MAX_BRANCHES:
            raise _TooManyPaths
        k = len(self.taken)
        choice = self.script[k] if k < len(self.script) else True
        self.taken.append(choice)
        self.conds.append(sx)
        return choice

    @contextlib.contextmanager
    def active(self):
        original = ca.SX.__bool__
        ca.SX.__bool__ = lambda sx: self.decide(original, sx)
        try:
            yield
        finally:
            ca.SX.__bool__ = original

    def trace(self, run):
        """``run()``'s results (tuples of SX) joined over every path; raises when too many."""
        paths = []
        while True:
            self.taken, self.conds = [], []
            with self.active():
                result = run()
            paths.append((tuple(self.taken), list(self.conds), result))
            if len(paths) > MAX_PATHS:
                raise _TooManyPaths
            script = list(self.taken)
            while script and not script[-1]:
                script.pop()
            if not script:
                return _join(paths, 0)
            script[-1] = False
            self.script = script


def _join(paths, depth: int):
    if len(paths) == 1 and len(paths[0][0]) == depth:
        return paths[0][2]
    cond = paths[0][1][depth]
    yes = _join([p for p in paths if p[0][depth]], depth + 1)
    no = _join([p for p in paths if not p[0][depth]], depth + 1)
    return tuple(
        None if a is None else ca.if_else(cond, a, b) for a, b in zip(yes, no, strict=True)
    )


def _object_array(sym: ca.SX) -> np.ndarray:
    return np.array(ca.vertsplit(sym) if sym.numel() else [], dtype=object)


def _as_sx(value, size: int) -> ca.SX:
    if isinstance(value, ca.SX):
        out = ca.vec(value)
    else:
        items = np.ravel(np.asarray(value, dtype=object))
        out = ca.vertcat(*[ca.SX(v) for v in items]) if items.size else ca.SX(0, 1)
    if out.numel() != size:
        raise ValueError("wrong size")
    return out


def _traced_block(sys: ct.NonlinearIOSystem) -> SymbolicBlock | None:
    """A plain ``ct.nlsys`` compiled: its Python functions called once with CasADi symbols.

    Functions written with arithmetic and NumPy ufuncs (``np.cos``,
    ``np.clip``, ``@``) then run at compiled speed and get exact AD
    Jacobians. A function that branches on a symbolic value (``if vd !=
    0:``) is called once per path through its branches and the paths are
    joined with ``casadi.if_else`` (:class:`_Paths`, at most
    :data:`MAX_PATHS`). A function that converts to float or writes into a
    float array fails on symbols; one whose symbolic form disagrees with the
    Python function at random points (and at zero) is not trusted: both stay
    Python callbacks (``compiled=False``).
    """
    import warnings

    n, m, nout = sys.nstates, sys.ninputs, sys.noutputs
    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", n), ca.SX.sym("u", m)
    # NumPy-like arrays of symbols, then SX columns; then both again following branches
    attempts = [(view, paths) for paths in (False, True) for view in (_object_array, _columns)]
    for view, paths in attempts:
        params = _SymbolicParams(dict(sys.params))

        def run(view=view, params=params):
            f = _as_sx(sys.updfcn(t, view(x), view(u), params), n) if n else None
            h = _as_sx(sys.outfcn(t, view(x), view(u), params), nout) if sys.outfcn else x
            return f, h

        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"), _no_float():
                warnings.simplefilter("ignore")
                f, h = _Paths().trace(run) if paths else run()
            break
        except Exception:  # noqa: BLE001 - anything symbols cannot do: try the next way
            continue
    else:
        return None  # keep the Python callback
    spec = tuple((k, 1) for k in params.symbols)
    p = ca.vertcat(*params.symbols.values()) if spec else ca.SX.sym("p", 0)
    base = function_name(sys.name or "block")
    args, names = [t, x, u, p], ["t", "x", "u", "p"]
    try:
        output = ca.Function(f"{base}_output", args, [h], names, ["y"])
        update = ca.Function(f"{base}_update", args, [f], names, ["y"]) if n else None
    except RuntimeError:  # free symbols (a params value used outside the dict)
        return None
    default = np.array(list(params.defaults.values()), dtype=float)
    if not _agrees(sys, update, output, default):
        return None
    if sys.dt and n:
        return SymbolicBlock(None, output, update, dt=float(sys.dt), param_spec=(spec,),
                             param_default=default)  # fmt: skip
    return SymbolicBlock(update, output, param_spec=(spec,), param_default=default)


def _columns(sym: ca.SX) -> ca.SX:
    return sym


def _agrees(sys, update, output, default) -> bool:
    """The traced functions equal the Python ones at zero and random points of three scales."""
    rng = np.random.default_rng(9)
    params = dict(sys.params)
    checked = 0
    for scale in (0.0, 0.01, 1.0, 30.0):
        t = float(rng.uniform(0.0, 2.0))
        x = scale * rng.standard_normal(sys.nstates)
        u = scale * rng.standard_normal(sys.ninputs)
        try:
            with np.errstate(all="ignore"):
                pairs = [(output, sys.outfcn or (lambda t, x, u, p: x))]
                if update is not None:
                    pairs.append((update, sys.updfcn))
                for traced, python in pairs:
                    want = _as_vector(python(t, x, u, params))
                    got = np.asarray(traced(t, x, u, default), dtype=float).reshape(-1)
                    both = np.isfinite(want) & np.isfinite(got)
                    if not np.array_equal(np.isfinite(want), np.isfinite(got)):
                        return False
                    if not np.allclose(got[both], want[both], rtol=1e-9, atol=1e-12):
                        return False
        except Exception:  # noqa: BLE001 - the Python function fails here: try another point
            continue
        checked += 1
    return checked > 0
