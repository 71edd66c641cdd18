"""Parameter values: their errors, their rules, and the params a block declares.

The parameter classes (:mod:`formation_blocks.blocks.params`) register the
rules on their fields in :data:`_RULES`; the same rules check the dataclasses
(``__post_init__``) and the values passed at call time
(:func:`check_param_values`): one source.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

__all__ = ["ParameterError", "check_params", "check_param_values", "param_values"]


class ParameterError(ValueError):
    """A constant out of its range, naming the class, the field and the problem.

    Parameters
    ----------
    cls : str
        Name of the parameter class (``"QuadrotorParams"``).
    field : str
        The field (``"m"``).
    value : object
        The value given.
    problem : str
        What is wrong with it.
    """

    def __init__(self, cls: str, field: str, value, problem: str):
        self.cls, self.field, self.value, self.problem = cls, field, value, problem
        super().__init__(f"{cls}.{field} = {value!r}: {problem}")


def _require(ok: bool, cls: str, field: str, value: float, what: str) -> None:
    if not ok:
        raise ParameterError(cls, field, value, what)


MAGNITUDE = 1e12
"""A nonzero constant, gain or weight lies within 1/MAGNITUDE and MAGNITUDE in its unit.

The defaults span 0.01 to 1e4. The models multiply constants, gains and states into
terms up to the fourth power (RK4's amplification, the QP's weighted residuals), which
overflow or vanish in double precision long before 1e308: 1e100 as a gain once ran to
the end on overflowed arithmetic. A value past the range is refused by name."""

_MAGNITUDE_PROBLEM = (
    f"is out of range: a nonzero value must lie within {1 / MAGNITUDE:g} and {MAGNITUDE:g} "
    "in magnitude (beyond that the model's arithmetic overflows or vanishes in double "
    "precision)"
)


def _in_range(value: float) -> bool:
    return value == 0 or 1 / MAGNITUDE <= abs(value) <= MAGNITUDE


def _check_finite(obj, names=None) -> None:
    for name in [f.name for f in fields(obj)] if names is None else names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(type(obj).__name__, name, value, "expected a number")
        _require(math.isfinite(value), type(obj).__name__, name, value, "must be finite")
        _require(_in_range(value), type(obj).__name__, name, value, _MAGNITUDE_PROBLEM)


@dataclass(frozen=True)
class _Rule:
    """One rule on the values of ``fields``; an error names the last field."""

    fields: tuple[str, ...]
    ok: Callable[..., bool]
    what: Callable[..., str]


def _each(names, ok, what: str) -> tuple[_Rule, ...]:
    return tuple(_Rule((name,), ok, lambda *_: what) for name in names)


_RULES: dict[type, tuple[_Rule, ...]] = {}
"""The rules of each parameter class, filled below its definition. The same
rules check the dataclasses (``__post_init__``) and the values passed at call
time (:func:`check_param_values`): one source."""


def _check_rules(obj, rules=None, names=None) -> None:
    """Numbers in ``names`` (every field) finite, then ``rules`` (the class's :data:`_RULES`)."""
    _check_finite(obj, names)
    name = type(obj).__name__
    for rule in _RULES[type(obj)] if rules is None else rules:
        args = [getattr(obj, f) for f in rule.fields]
        _require(rule.ok(*args), name, rule.fields[-1], args[-1], rule.what(*args))


def check_params(value, cls: type, argument: str):
    """``value``, or ``cls()`` for None; TypeError naming ``argument`` for anything else.

    ``{}`` is not "defaults": a dict here is almost always a mistake
    (python-control parameters go to ``simulate(..., params=...)``).

    Parameters
    ----------
    value : object
        What the caller passed.
    cls : type
        The expected parameter class (``QuadrotorParams``, ``VehicleGains``, ...).
    argument : str
        The argument's name, for the error message.

    Returns
    -------
    object
        ``value``, or ``cls()`` when it is None.

    Raises
    ------
    TypeError
        If ``value`` is neither None nor a ``cls``.
    """
    if value is None:
        return cls()
    if not isinstance(value, cls):
        raise TypeError(
            f"{argument} must be a {cls.__name__} (or None for the thesis values), "
            f"got {type(value).__name__} {value!r}; to vary single values use "
            f"dataclasses.replace({cls.__name__}(), ...) or params={{...}} at simulation time"
        )
    return value


class ParamValues(dict):
    """A block's python-control params taken from the parameter classes.

    A block built with such a dict (:func:`formation_blocks.casadi_nlsys`)
    has its call-time values checked by the classes' rules
    (:func:`check_param_values`); a user's own block with a parameter of the
    same name (its own ``kp``) is not.
    """


def param_values(objs, names) -> ParamValues:
    """``{name: value}`` from the first of ``objs`` with that field: a block's params.

    Parameters
    ----------
    objs : parameter object or tuple of them
        QuadrotorParams, VehicleGains, ReferenceControllerParams, searched in order.
    names : sequence of str
        The fields the block uses.

    Returns
    -------
    ParamValues
    """
    objs = objs if isinstance(objs, tuple) else (objs,)
    out = ParamValues()
    for name in names:
        obj = next((o for o in objs if o is not None and hasattr(o, name)), None)
        if obj is None:
            raise KeyError(f"no parameter class given has a field {name!r}")
        out[name] = float(getattr(obj, name))
    return out


def check_param_values(values: dict, label: str) -> None:
    """Check call-time parameter values by the rules of the parameter classes.

    Every rule whose fields are all in ``values`` is applied (so ``kp =
    -1`` or ``m = -2`` passed as ``params=`` is refused as
    ``ReferenceControllerParams(kp=-1)`` would be); the values must already
    be numbers.

    Parameters
    ----------
    values : dict
        Parameter name -> value as one block sees them.
    label : str
        The block, for the message.

    Raises
    ------
    ValueError
        Naming the block, the parameter, its value and the rule.
    """
    for cls in _RULES:
        for f in fields(cls):
            try:
                value = float(values[f.name]) if f.name in values else 0.0
            except (TypeError, ValueError):
                continue  # not a scalar: the size check names it
            if not _in_range(value) and math.isfinite(value):
                raise ValueError(
                    f"{label}: parameter {f.name!r} = {value!r}: {_MAGNITUDE_PROBLEM} "
                    f"(the rule of {cls.__name__}.{f.name})"
                )
    for cls, rules in _RULES.items():
        for rule in rules:
            if not all(f in values for f in rule.fields):
                continue
            try:
                args = [float(values[f]) for f in rule.fields]
            except (TypeError, ValueError):
                continue  # not a scalar: the size check names it
            if not rule.ok(*args):
                raise ValueError(
                    f"{label}: parameter {rule.fields[-1]!r} = {args[-1]!r}: "
                    f"{rule.what(*args)} (the rule of {cls.__name__}.{rule.fields[-1]})"
                )
