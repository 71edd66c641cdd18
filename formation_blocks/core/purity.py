"""Whether a Python update or output function can be called more often than python-control
calls it: a proof from its bytecode that it has no side effects.

The engine traces, probes and checks a plain ``ct.nlsys`` by calling its functions
before a run (:mod:`~formation_blocks.core.tracing`), and evaluates them at its own
points. For a function without side effects that changes nothing; for one that
keeps a sample counter in a closure or appends to a log it changes the answer.
:func:`impure_reason` reads a function's bytecode, and that of every Python
function it calls that can be resolved (globals, closure cells, attributes of
modules, bound methods, callable objects), for:

- writes to closure cells (``nonlocal``), to globals (``global``) and to attributes;
- item assignment into anything but a fresh local (``buf[0] = v`` where ``buf =
  np.zeros(2)`` is fine, ``log[k] = v`` on a global or an argument is not);
- calls of mutating methods (``append``, ``extend``, ``update``, ``pop``, ...) on
  anything but a fresh local, ``out=`` arguments, and builtins with effects
  (``setattr``, ``exec``, ``next``, ``print``, ...);
- random numbers (``numpy.random``, ``random``, a ``Generator``).

When in doubt (an instruction sequence it does not follow) the answer is "impure".
Library code (NumPy, SciPy, python-control, CasADi, this package) is taken as pure.
"""

from __future__ import annotations

import builtins
import dis
import random
import types
import weakref

import control as ct
import numpy as np

from formation_blocks.core.block import _ATTR

__all__ = ["impure_reason", "impure_system"]

MUTATORS = frozenset(
    {
        "append", "extend", "insert", "pop", "popitem", "remove", "clear", "update",
        "setdefault", "add", "discard", "sort", "reverse", "__setitem__", "__delitem__",
        "__iadd__", "__setattr__", "fill", "put", "itemset", "resize", "setflags", "write",
        "writelines", "send", "throw", "appendleft", "extendleft", "popleft", "rotate",
    }
)  # fmt: skip
"""Method names that change the object they are called on."""
EFFECT_BUILTINS = frozenset(
    {"setattr", "delattr", "exec", "eval", "next", "print", "open", "input", "globals",
     "vars", "locals", "__import__", "compile", "breakpoint"}
)  # fmt: skip
"""Builtins with effects beyond their result."""
PURE_LIBRARIES = ("numpy", "scipy", "math", "cmath", "control", "casadi", "formation_blocks")
"""Modules whose functions are taken as pure (not read); ``numpy.random`` is not."""
MAX_DEPTH = 12
"""Deepest chain of calls followed; deeper is impure (in doubt)."""

_FRESH = frozenset(
    {"CALL", "CALL_FUNCTION_EX", "CALL_KW", "BINARY_OP", "BUILD_LIST", "BUILD_MAP",
     "BUILD_SET", "BUILD_TUPLE", "BUILD_STRING", "LIST_EXTEND", "SET_UPDATE", "DICT_UPDATE",
     "DICT_MERGE", "UNARY_NEGATIVE", "UNARY_INVERT", "UNARY_NOT", "COMPARE_OP",
     "LOAD_CONST", "LIST_TO_TUPLE", "BUILD_CONST_KEY_MAP", "RETURN_CONST"}
)  # fmt: skip
"""Instructions whose result is a new object (stored into a local: the local is fresh)."""
_VERDICTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def impure_reason(fn) -> str | None:
    """Why calling ``fn`` more often than python-control does could change an answer.

    Parameters
    ----------
    fn : callable
        An update or output function (a Python function, bound method or callable
        object); None is pure.

    Returns
    -------
    str or None
        None when its bytecode (and that of the Python functions it calls) shows no
        side effect; else one line naming the function and what it does.
    """
    if fn is None:
        return None
    code = getattr(getattr(fn, "__func__", fn), "__code__", None)
    try:
        hit = _VERDICTS.get(fn)
    except TypeError:  # not weakly referable
        hit = None
    if hit is not None and hit[0] is code and _unchanged(hit[2]):
        return hit[1]
    seen = _Seen()
    reason = _callable_reason(fn, seen, 0)
    try:
        _VERDICTS[fn] = (code, reason, tuple(seen.deps))
    except TypeError:
        pass
    return reason


class _Seen(set):
    """Code objects read in one scan, and what the verdict rests on: ``deps``, the
    (namespace or cell, name, object) of every global, cell and module attribute
    resolved, so that a kept verdict is reused only while each still holds its object."""

    def __init__(self):
        super().__init__()
        self.deps: list = []


def _unchanged(deps) -> bool:
    for where, name, value in deps:
        if name is None:
            try:
                now = where.cell_contents
            except ValueError:
                now = _MISSING
        else:
            now = where.get(name, _MISSING)
        if now is not value:
            return False
    return True


def impure_system(sys) -> str | None:
    """The first leaf of a python-control system whose functions have side effects.

    Parameters
    ----------
    sys : control.InputOutputSystem
        Any system; an interconnection is read leaf by leaf. LTI systems and
        CasADi-backed blocks have no Python functions to read.

    Returns
    -------
    str or None
        ``"<leaf name>: <reason>"`` (:func:`impure_reason`), or None when every
        leaf is pure.
    """
    if isinstance(sys, ct.InterconnectedSystem):
        for sub in sys.syslist:
            why = impure_system(sub)
            if why:
                return why
        return None
    if (
        not isinstance(sys, ct.NonlinearIOSystem)
        or isinstance(sys, ct.StateSpace)
        or getattr(sys, _ATTR, None) is not None
    ):
        return None
    why = impure_reason(sys.updfcn) or impure_reason(sys.outfcn)
    return f"{sys.name}: {why}" if why else None


def _library(obj) -> bool:
    module = getattr(obj, "__module__", None) or ""
    if module.startswith("numpy.random") or module == "random":
        return False
    return module.split(".")[0] in PURE_LIBRARIES


def _random(obj) -> bool:
    if isinstance(obj, np.random.Generator | np.random.RandomState | random.Random):
        return True
    if obj is np.random or obj is random:
        return True
    module = getattr(obj, "__module__", None) or ""
    return module.startswith("numpy.random") or module == "random"


def _callable_reason(obj, seen: set, depth: int) -> str | None:
    """The side effect of calling ``obj`` (resolved), or None."""
    if _random(obj):
        return f"{getattr(obj, '__name__', obj)!r} draws random numbers"
    if isinstance(obj, types.BuiltinFunctionType | types.BuiltinMethodType):
        name = getattr(obj, "__name__", "")
        if getattr(obj, "__self__", None) is builtins and name in EFFECT_BUILTINS:
            return f"it calls {name}()"
        return None
    if isinstance(obj, type) or _library(obj):
        return None
    if isinstance(obj, types.MethodType):
        return _callable_reason(obj.__func__, seen, depth)
    if isinstance(obj, types.FunctionType):
        if id(obj.__code__) in seen:
            return None
        if depth > MAX_DEPTH:
            return f"{obj.__qualname__} calls too deep to be read"
        seen.add(id(obj.__code__))
        cells = dict(zip(obj.__code__.co_freevars, obj.__closure__ or (), strict=True))
        return _code_reason(obj.__code__, obj.__globals__, cells, set(), seen, depth + 1)
    call = next((vars(c)["__call__"] for c in type(obj).__mro__ if "__call__" in vars(c)), None)
    if isinstance(call, types.FunctionType):
        return _callable_reason(call, seen, depth)
    return None  # a C-level callable (a ufunc, a CasADi function): no Python side effects


def _pops_pushes(ins) -> tuple[int, int] | None:
    """Stack items an instruction takes and leaves, for the few the walk follows."""
    op, arg = ins.opname, ins.arg or 0
    if op in ("LOAD_FAST", "LOAD_CONST", "LOAD_DEREF", "LOAD_CLOSURE", "LOAD_NAME",
              "LOAD_FAST_CHECK", "PUSH_NULL"):  # fmt: skip
        return 0, 1
    if op == "LOAD_GLOBAL":
        return 0, 1 + (arg & 1)
    if op == "LOAD_ATTR":
        return 1, 1 + (arg & 1 if _LOAD_ATTR_METHOD_BIT else 0)
    if op in ("BINARY_OP", "BINARY_SUBSCR", "COMPARE_OP"):
        return 2, 1
    if op in ("UNARY_NEGATIVE", "UNARY_NOT", "UNARY_INVERT", "UNARY_POSITIVE"):
        return 1, 1
    if op in ("BUILD_TUPLE", "BUILD_SLICE", "BUILD_LIST"):
        return arg, 1
    if op == "BINARY_SLICE":
        return 3, 1
    if op in ("NOP", "EXTENDED_ARG", "CACHE"):
        return 0, 0
    return None


_LOAD_ATTR_METHOD_BIT = dis.opmap.get("LOAD_METHOD") is None  # Python 3.12+: method bit in arg


def _producer(instructions: list, at: int, k: int):
    """The instruction that left the value at stack position ``k`` just before ``at``.

    Position 0 is the top. Walks back over instructions of known stack effect; None
    when it meets anything else (a jump target, a call, a swap).
    """
    j = at - 1
    while j >= 0:
        ins = instructions[j]
        effect = _pops_pushes(ins)
        if effect is None or ins.is_jump_target:
            return None
        pops, pushes = effect
        if k < pushes:
            return ins if k == 0 else None  # a NULL pushed with a global or a method
        k += pops - pushes
        j -= 1
    return None


def _fresh_locals(code, instructions: list) -> set:
    """Locals that only ever hold objects made in this call (not arguments, not aliases)."""
    nargs = code.co_argcount + code.co_kwonlyargcount
    nargs += bool(code.co_flags & 0x04) + bool(code.co_flags & 0x08)  # *args, **kwargs
    fresh = set(code.co_varnames[nargs:])
    for i, ins in enumerate(instructions):
        if ins.opname in ("STORE_FAST", "STORE_FAST_STORE_FAST", "STORE_FAST_LOAD_FAST"):
            prev = instructions[i - 1] if i else None
            if prev is None or prev.opname not in _FRESH:
                fresh.discard(ins.argval if isinstance(ins.argval, str) else None)
                if not isinstance(ins.argval, str):
                    return set()
        elif ins.opname == "DELETE_FAST":
            fresh.discard(ins.argval)
    return fresh


def _code_reason(code, globals_: dict, cells: dict, local_cells, seen, depth) -> str | None:
    """The first side effect in ``code`` (and the code it calls), or None.

    ``cells``: the closure's cells by name (resolved values); ``local_cells``: the
    free variables that are locals of an enclosing call being read (a comprehension's
    or inner function's write to them stays inside that call).
    """
    name = getattr(code, "co_qualname", code.co_name)
    instructions = list(dis.get_instructions(code))
    fresh = _fresh_locals(code, instructions)
    own_cells = set(code.co_cellvars) | set(local_cells)

    def local_fresh(ins) -> bool:
        return (
            ins is not None
            and ins.opname in ("LOAD_FAST", "LOAD_FAST_CHECK")
            and (ins.argval in fresh)
        )

    def resolve(ins):
        """The object an instruction loads, where it can be known now."""
        if ins is None:
            return _MISSING
        if ins.opname == "LOAD_GLOBAL":
            value = globals_.get(ins.argval, _MISSING)
            seen.deps.append((globals_, ins.argval, value))
            if value is _MISSING:
                return getattr(builtins, ins.argval, _MISSING)
            return value
        if ins.opname == "LOAD_DEREF" and ins.argval in cells:
            try:
                value = cells[ins.argval].cell_contents
            except ValueError:  # an empty cell
                value = _MISSING
            seen.deps.append((cells[ins.argval], None, value))
            return value
        return _MISSING

    for i, ins in enumerate(instructions):
        op = ins.opname
        if op in ("STORE_DEREF", "DELETE_DEREF") and ins.argval not in own_cells:
            return f"{name} writes the closure variable {ins.argval!r}"
        if op in ("STORE_GLOBAL", "DELETE_GLOBAL", "STORE_NAME", "DELETE_NAME"):
            return f"{name} writes the global {ins.argval!r}"
        if op in ("STORE_ATTR", "DELETE_ATTR"):
            return f"{name} writes the attribute {ins.argval!r}"
        if op in ("STORE_SUBSCR", "DELETE_SUBSCR", "STORE_SLICE"):
            k = {"STORE_SUBSCR": 1, "DELETE_SUBSCR": 1, "STORE_SLICE": 2}[op]
            if not local_fresh(_producer(instructions, i, k)):
                return f"{name} assigns items of an object it did not make"
        if op in ("LOAD_ATTR", "LOAD_METHOD"):
            owner = _producer(instructions, i, 0)
            target = resolve(owner)
            module = isinstance(target, types.ModuleType)  # np.add is no set.add
            if ins.argval in MUTATORS and not module and not local_fresh(owner):
                return f"{name} calls .{ins.argval}() on an object it did not make"
            if target is not _MISSING:
                value = getattr(target, ins.argval, _MISSING)
                if module:
                    seen.deps.append((vars(target), ins.argval, value))
                if value is not _MISSING and (_random(target) or _random(value)):
                    return f"{name} draws random numbers ({ins.argval})"
                if (
                    value is not _MISSING
                    and isinstance(target, types.ModuleType)
                    and callable(value)
                ):
                    why = _callable_reason(value, seen, depth)
                    if why:
                        return why
        if op in ("LOAD_GLOBAL", "LOAD_DEREF"):
            target = resolve(ins)
            if target is not _MISSING and callable(target):
                why = _callable_reason(target, seen, depth)
                if why:
                    return why
            elif target is not _MISSING and _random(target):
                return f"{name} draws random numbers ({ins.argval})"
        names = code.co_consts[ins.arg] if op == "KW_NAMES" else ins.argval
        if op in ("LOAD_CONST", "KW_NAMES") and isinstance(names, tuple) and "out" in names:
            return f"{name} writes into an out= argument"
        if op == "LOAD_CONST" and isinstance(ins.argval, types.CodeType):
            nested = ins.argval  # a comprehension, lambda or inner function: the same rules,
            inner = {k: v for k, v in cells.items() if k in nested.co_freevars}
            local = set(nested.co_freevars) & own_cells  # this call's own cells
            why = _code_reason(nested, globals_, inner, local, seen, depth + 1)
            if why:
                return why
    return None


_MISSING = object()
