"""Content keys of python-control systems: equal keys, equal models.

The engine caches what it builds from a system (the CasADi definition, the
composed model, its integrators and compiled steps) under :func:`structure_key`,
a hashable description of everything the build reads: the matrices of a
``StateSpace``, the wiring maps of an interconnection, the signal names, the
sample period, and for a plain ``ct.nlsys`` its Python functions (code, default
arguments, closure cells, the values of the globals the code names, recursively).
Parameter *values* are not part of it: they are inputs of the compiled functions,
read at every call. A cached build is reused only when the key compares equal to
the one it was built under, so an edit in place (``sys.A[0, 0] = -5``, a gain in
a closure, ``update_names``) gives a new build, and nothing is stored on the
system itself.

A value whose content cannot be read with certainty (an object without a
``__dict__``, a graph deeper than :data:`MAX_DEPTH`, more than
:data:`MAX_ITEMS` values) makes the key ``None``: the caller then builds afresh.
"""

from __future__ import annotations

import enum
import functools
import hashlib
import marshal
import numbers
import types
import weakref

import casadi as ca
import numpy as np

__all__ = ["Same", "Unprovable", "array_token", "casadi_token", "function_token", "value_token"]

MAX_DEPTH = 6
"""Deepest nesting of containers and objects read in a function's environment."""
MAX_ITEMS = 200_000
"""Most values read for one key (a larger environment is not proven equal)."""
DIGEST_ABOVE = 4096
"""Arrays with more elements are keyed by a BLAKE2b digest of their bytes."""


class Unprovable(Exception):
    """A value whose content cannot be read with certainty: no key, build afresh."""


class Same:
    """An object compared by identity inside a key (whatever its own ``==`` does).

    The key holds it, so its ``id`` is not reused while the key lives.

    Parameters
    ----------
    obj : object
        The object.
    """

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other):
        return isinstance(other, Same) and other.obj is self.obj

    def __hash__(self):
        return id(self.obj)

    def __repr__(self):
        return f"Same({type(self.obj).__name__} at {id(self.obj):#x})"


class _Budget:
    __slots__ = ("items", "stack")

    def __init__(self):
        self.items = 0
        self.stack: set[int] = set()

    def spend(self, n: int = 1) -> None:
        self.items += n
        if self.items > MAX_ITEMS:
            raise Unprovable("too many values")


def array_token(a: np.ndarray) -> tuple:
    """``(dtype, shape, bytes or digest)`` of a numeric array.

    Parameters
    ----------
    a : array_like
        A numeric array (not of objects).

    Returns
    -------
    tuple
        Equal for arrays of equal dtype, shape and values (bit for bit).
    """
    a = np.asarray(a)
    if a.dtype == object:
        raise Unprovable("object array")
    if a.size > DIGEST_ABOVE:
        data = np.ascontiguousarray(a)
        return ("nd", a.dtype.str, a.shape, hashlib.blake2b(memoryview(data).cast("B")).digest())
    return ("nd", a.dtype.str, a.shape, a.tobytes())


_FUNCTION_TOKENS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def casadi_token(fun: ca.Function):
    """A CasADi function's content: a digest of ``serialize()``, once per object.

    A function that cannot be serialized (a Python callback inside) is its own token.

    Parameters
    ----------
    fun : casadi.Function
        The function.

    Returns
    -------
    tuple
        Equal for functions that serialize to the same bytes.
    """
    try:
        hit = _FUNCTION_TOKENS.get(fun)
    except TypeError:  # pragma: no cover - not weakly referable
        hit = None
    if hit is not None:
        return hit
    try:
        token = ("casadi", hashlib.blake2b(fun.serialize().encode()).digest())
    except Exception:  # noqa: BLE001 - not serializable: identity (the key keeps it alive)
        token = ("casadi-object", Same(fun))
    try:
        _FUNCTION_TOKENS[fun] = token
    except TypeError:  # pragma: no cover
        pass
    return token


_SCALARS = (type(None), bool, int, float, complex, str, bytes)
_PLAIN = frozenset({tuple, list, dict, set, frozenset})


def value_token(value, budget: _Budget | None = None, depth: int = 0):
    """The content of ``value`` as a hashable key.

    Parameters
    ----------
    value : object
        Numbers, strings, arrays, containers, functions, modules, classes, and objects
        with a ``__dict__`` of those.
    budget : optional
        The values read so far for one key (internal).
    depth : int
        Nesting level (internal).

    Returns
    -------
    tuple
        Equal for values of equal content.

    Raises
    ------
    Unprovable
        If the content cannot be read with certainty.
    """
    budget = _Budget() if budget is None else budget
    budget.spend()
    if isinstance(value, _SCALARS):
        return (type(value), value)
    if depth > MAX_DEPTH:
        raise Unprovable("too deep")
    if isinstance(value, np.ndarray):
        budget.spend(value.size // 64)
        if value.dtype == object:
            return ("ndo", value.shape, value_token(value.tolist(), budget, depth + 1))
        return array_token(value)
    if isinstance(value, np.generic):
        return (type(value), value.tobytes())
    if isinstance(value, types.ModuleType):
        return ("module", value.__name__)
    if isinstance(value, types.FunctionType | types.MethodType | functools.partial):
        return function_token(value, budget, depth + 1)
    if isinstance(value, types.BuiltinFunctionType | np.ufunc):
        return ("builtin", value)
    if isinstance(value, enum.Enum):
        return ("enum", value)
    if isinstance(value, ca.Function):
        return casadi_token(value)
    if isinstance(value, ca.DM):
        colind, row = value.sparsity().get_ccs()
        return (
            "dm",
            value.shape,
            tuple(colind),
            tuple(row),
            np.asarray(value.nonzeros()).tobytes(),
        )
    if isinstance(value, ca.SX | ca.MX):
        return ("symbolic", Same(value))  # an expression is not changed in place by the API
    if type(value) in _PLAIN:  # plain data (a wiring spec): marshal's exact bytes, in C
        try:
            data = marshal.dumps(value, 2)  # version 2: no back-references, bytes = content
        except ValueError:  # something marshal does not write: value by value below
            pass
        else:
            budget.spend(len(data) // 16)
            return ("marshal", data)
    key = id(value)
    if key in budget.stack:
        return ("cycle", type(value).__qualname__)
    budget.stack.add(key)
    try:
        if isinstance(value, tuple | list):
            budget.spend(len(value))
            return (type(value), tuple(value_token(v, budget, depth + 1) for v in value))
        if isinstance(value, dict):
            budget.spend(len(value))
            return (type(value), tuple((value_token(k, budget, depth + 1),
                                        value_token(v, budget, depth + 1))
                                       for k, v in value.items()))  # fmt: skip
        if isinstance(value, set | frozenset):
            budget.spend(len(value))
            return (type(value), frozenset(value_token(v, budget, depth + 1) for v in value))
        if isinstance(value, type):
            return _class_token(value, budget, depth)
        if isinstance(value, numbers.Number):  # Fraction, Decimal: immutable
            return (type(value), value)
        attrs = getattr(value, "__dict__", None)
        if attrs is None or hasattr(type(value), "__slots__") and type(value).__slots__:
            raise Unprovable(f"cannot read a {type(value).__name__}")
        return ("object", type(value), value_token(dict(attrs), budget, depth + 1))
    finally:
        budget.stack.discard(key)


def _class_token(cls: type, budget: _Budget, depth: int):
    """A class: itself, and its data attributes (class-level constants a function reads)."""
    data = []
    for name, attr in vars(cls).items():
        if name.startswith("__") or callable(attr) or isinstance(attr, property | classmethod |
                                                                     staticmethod):  # fmt: skip
            continue
        if isinstance(attr, _SCALARS | np.ndarray | np.generic | tuple):
            data.append((name, value_token(attr, budget, depth + 1)))
    return ("class", cls, tuple(data))


_LIBRARIES = frozenset(
    {"numpy", "scipy", "casadi", "control", "math", "cmath", "functools", "itertools",
     "operator", "builtins", "formation_blocks", "collections", "typing"}
)  # fmt: skip


def _library(fcn: types.FunctionType) -> bool:
    return str(getattr(fcn, "__module__", "") or "").split(".")[0] in _LIBRARIES


def _names(code: types.CodeType, out: set) -> set:
    """Global names a code object (and the code nested in it) may read."""
    out.update(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            _names(const, out)
    return out


def function_token(fcn, budget: _Budget | None = None, depth: int = 0):
    """The content of a Python callable: code, defaults, closure cells, globals read.

    Parameters
    ----------
    fcn : callable or None
        A function, method, ``functools.partial`` or callable object.
    budget : optional
        The values read so far for one key (internal).
    depth : int
        Nesting level (internal).

    Returns
    -------
    tuple or None
        Equal for callables that compute the same from the same environment.

    Raises
    ------
    Unprovable
        If the callable's environment cannot be read with certainty.
    """
    budget = _Budget() if budget is None else budget
    if fcn is None:
        return None
    if isinstance(fcn, types.MethodType):
        return ("method", function_token(fcn.__func__, budget, depth + 1),
                value_token(fcn.__self__, budget, depth + 1))  # fmt: skip
    if isinstance(fcn, functools.partial):
        return ("partial", function_token(fcn.func, budget, depth + 1),
                value_token(fcn.args, budget, depth + 1),
                value_token(fcn.keywords, budget, depth + 1))  # fmt: skip
    if isinstance(fcn, types.BuiltinFunctionType | np.ufunc):
        return ("builtin", fcn)
    if isinstance(fcn, types.FunctionType) and _library(fcn):
        return ("library", fcn)  # installed code does not change while it runs
    if not isinstance(fcn, types.FunctionType):
        call = next((vars(c)["__call__"] for c in type(fcn).__mro__ if "__call__" in vars(c)),
                    None)  # fmt: skip
        if not isinstance(call, types.FunctionType):
            raise Unprovable(f"cannot read the callable {type(fcn).__name__}")
        return ("callable", type(fcn), function_token(call, budget, depth + 1),
                value_token(fcn, budget, depth + 1))  # fmt: skip
    key = id(fcn)
    if key in budget.stack:  # recursion through a global: the code is already in the key
        return ("recursive", fcn.__code__)
    if depth > MAX_DEPTH:
        raise Unprovable("too deep")
    budget.stack.add(key)
    try:
        code = fcn.__code__
        cells = []
        for cell in fcn.__closure__ or ():
            try:
                contents = cell.cell_contents
            except ValueError:  # an empty cell
                cells.append(("empty",))
                continue
            cells.append(value_token(contents, budget, depth + 1))
        env = fcn.__globals__
        globals_read = tuple(
            (name, value_token(env[name], budget, depth + 1))
            for name in sorted(_names(code, set()))
            if name in env
        )
        return (
            "function",
            code,
            value_token(fcn.__defaults__, budget, depth + 1),
            value_token(fcn.__kwdefaults__, budget, depth + 1),
            tuple(cells),
            globals_read,
        )
    finally:
        budget.stack.discard(key)
