"""Plain Python update and output functions traced into CasADi.

A ``ct.nlsys`` written with numpy is called once with CasADi symbols in place
of numbers; where every operation it does has a symbolic meaning, the result is
its exact CasADi definition (linearized by AD, compiled like any block).

Not thread-safe: while a function is traced, CasADi's symbol classes refuse
``float()`` process-wide (:func:`_no_float`), so that a function converting a
symbol to a number is caught and falls back to the numeric callback. Do not
trace in one thread while another computes with CasADi.
"""

from __future__ import annotations

import contextlib

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.core.block import SymbolicBlock, _as_vector, function_name, sampling
from formation_blocks.core.purity import impure_reason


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

    A function with side effects (:func:`~formation_blocks.core.purity.impure_reason`)
    is not called at all: None, so that it is called only as python-control calls it.
    """
    import warnings

    if impure_reason(sys.updfcn) or impure_reason(sys.outfcn):
        return None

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
        return SymbolicBlock(None, output, update, dt=sampling(sys.dt), param_spec=(spec,),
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
