"""CasADi-backed python-control blocks.

A block's equations are written once, as CasADi functions of ``(t, x, u)``.
:func:`casadi_nlsys` wraps them in an ordinary ``ct.nlsys`` whose callbacks
evaluate those functions numerically, and keeps the functions on the system so
that the compiled engine and the exact linearization reuse the *same*
definitions.
"""

from __future__ import annotations

import copy
import functools
import re
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.core.ctcompat import set_params
from formation_blocks.core.params import ParamValues

__all__ = ["SymbolicBlock", "casadi_nlsys", "make_function"]
"""The block-writing API; the other functions here serve the engine and the diagrams."""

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
    dt : float or True
        Sample period of ``step_p`` [s]; 0 when nothing is sampled; True for
        python-control's unspecified period (``dt=True``).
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
    the interpreted function (the ideal links). ``kernel(order)``
    asks for the outputs permuted (output j is the block's output
    ``order[j]``, the order its readers take them); None if it cannot."""
    update_output_p: ca.Function | None = None
    """``(t, x, u, p) -> (dx/dt, y)`` from one graph, so that what both need
    (a correction QP, the links) is evaluated once; a composed block has it
    (see :func:`formation_blocks.core.compose.compose`), None elsewhere."""
    param_split: tuple | None = None
    """For a swarm composed by gathers: a :class:`formation_blocks.core.compose.Split`,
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


def sampling(dt) -> float | bool:
    """A block's sample period as a number, or True: python-control's unspecified period
    (it takes the period of the blocks it is interconnected with).

    Parameters
    ----------
    dt : float or True
        python-control's ``dt`` of a discrete-time system.

    Returns
    -------
    float or True
    """
    return True if dt is True else float(dt)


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

    Parameters
    ----------
    name : str
        Name of the CasADi function.
    body : callable
        ``body(t, x, u)`` or ``body(t, x, u, p)`` returning a CasADi expression
        or a list of scalar expressions.
    nstates, ninputs : int
        Sizes of ``x`` and ``u``.
    nparams : int, optional
        Size of a plain parameter vector ``p``.
    params : sequence of str or dict, optional
        Named parameters (``p`` is then a namespace; see above).

    Returns
    -------
    casadi.Function
        ``name(t, x, u[, p]) -> y``.

    Examples
    --------
    >>> f = make_function("f", lambda t, x, u, p: -p.a * x + u, 1, 1, params={"a": 2.0})
    >>> float(f(0, 1.0, 0.0, 2.0))
    -2.0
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
        block = SymbolicBlock(None, output, update, dt=sampling(dt), param_spec=(spec,),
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
    upd_p = block.step_p if block.dt else block.update_p
    outfcn = _Evaluate(block.output_p, spec, default, name)
    return (None if upd_p is None else _Evaluate(upd_p, spec, default, name)), outfcn


class _Evaluate:
    """One CasADi function of ``(t, x, u, p)`` as a python-control callback ``f(t, x, u,
    params)``: ``p`` packed from ``params`` (missing names: the defaults). A class, not a
    closure, so that the system pickles and deep-copies (CasADi functions do)."""

    def __init__(self, fun: ca.Function, spec: ParamSpec, default: np.ndarray, name: str):
        self.fun, self.spec, self.default, self.name = fun, spec, default, name

    def __call__(self, t, x, u, params):
        p = (
            pack_params(self.spec, params, self.default, self.name)
            if self.spec and params
            else (self.default)
        )
        return _as_vector(self.fun(t, x, u, p))


def restamp(proto: ct.NonlinearIOSystem, name: str, params: dict) -> ct.NonlinearIOSystem:
    """A copy of the :func:`casadi_nlsys` block ``proto`` with its own name and params.

    What ``casadi_nlsys`` with the same functions and signals would build, at
    once: ``ct.nlsys`` parses every signal name again for each of n blocks
    (1000 consensus blocks were a third of building n = 1000). The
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
    set_params(new, params)
    new.updfcn, new.outfcn = _callbacks(stamped, name)
    setattr(new, _ATTR, stamped)
    return new


def _shallow_copy(obj):
    """``copy.copy(obj)`` for an object with a plain instance dict and no copy hooks (a
    python-control system, a :class:`SymbolicBlock`): the same new object, without the
    pickle protocol's detour (several times cheaper over a large fleet)."""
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
