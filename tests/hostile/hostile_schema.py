"""Bad values for every key of a schema, generated from the key's type and range.

:func:`bad_values` reads one field of a scenario table (its annotation, its bounds
``gt``/``ge``/``le``, its choices) and returns values that the key must refuse,
each with a fragment the refusal must contain; :func:`schema_cases` does it for
every key of every table, so a key added to the schema gets its cases without an
edit here. The tables whose ranges the library's parameter dataclasses check
themselves (``[vehicle]``, ``[gains]``, the weights of ``[correction]``) get the
cases of a number.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, fields

from formation_blocks.scenario import schema, tables
from formation_blocks.scenario.docs import _base_kind


@dataclass(frozen=True)
class Bad:
    """One bad value of one key and what its refusal must say."""

    table: str
    key: str
    value: object
    says: str
    """A fragment of the one-line message (besides the dotted key)."""

    @property
    def dotted(self) -> str:
        return f"{self.table}.{self.key}"

    @property
    def name(self) -> str:
        return f"{self.dotted}={self.value!r}"


def _kind(info) -> str:
    extra = info.json_schema_extra or {}
    if extra.get("kind"):  # a key of two forms ("integer or table"): its own validator
        return "custom"
    if schema._choices(info.annotation, info.metadata):
        return "choice"
    return _base_kind(info.annotation)


def _below(bound: float, integer: bool) -> float | int:
    """A value just outside a lower bound (gt: the bound itself is outside)."""
    if integer:
        return int(bound) - 1
    return bound - max(1.0, abs(bound))


def bad_values(table: str, key: str, info) -> list[Bad]:
    """The values ``table.key`` must refuse, from its type and range.

    Parameters
    ----------
    table, key : str
        The key's table and name.
    info : pydantic FieldInfo
        The field of the table's schema class.

    Returns
    -------
    list of Bad
    """
    kind = _kind(info)
    out: list[Bad] = []

    def bad(value, says):
        out.append(Bad(table, key, value, says))

    if kind == "number":
        bad("fast", "expected a number")
        bad(True, "expected a number")
        bad(math.nan, "finite")
        bad(math.inf, "finite")
    elif kind == "integer":
        bad(1.5, "expected an integer")
        bad("six", "expected an integer")
        bad(True, "expected an integer")
    elif kind == "boolean":
        bad("yes", "expected true or false")
        bad(1, "expected true or false")
    elif kind == "choice":
        bad("no-such-choice", "unknown value")
        bad(3, "expected a string")
    elif kind == "string":
        bad(3, "expected a string")
    elif kind == "array":
        bad("text", "expected")
        bad([True, "a"], "")
    else:  # a value of its own form: refused, naming the key, whatever the wording
        bad("??", "")
        bad(True, "")
    if kind in ("number", "integer"):
        rules = schema._bounds(info)
        integer = kind == "integer"
        if "gt" in rules:
            bad(int(rules["gt"]) if integer else float(rules["gt"]), "")
        if "ge" in rules:
            bad(_below(rules["ge"], integer), "")
        if "le" in rules:
            high = rules["le"]
            bad(int(high) + 1 if integer else high + max(1.0, abs(high)), "")
    return out


def param_bad_values(table: str, key: str) -> list[Bad]:
    """A key of a parameter dataclass (a number whose range the class checks)."""
    return [Bad(table, key, "fast", "expected a number"), Bad(table, key, True, "expected a number"),
            Bad(table, key, math.nan, ""), Bad(table, key, -math.inf, "")]  # fmt: skip


def schema_cases(schemas: typing.Mapping[str, type], params: typing.Mapping[str, type] = {}):
    """Every bad value of every key of ``schemas`` (table -> class) and ``params``.

    Parameters
    ----------
    schemas : mapping
        Table name -> a scenario schema class (pydantic dataclass).
    params : mapping, optional
        Table name -> a parameter dataclass whose fields are numbers.

    Returns
    -------
    list of Bad
    """
    out = []
    for table, cls in schemas.items():
        for key, info in schema._fields(cls).items():
            out += bad_values(table, key, info)
    for table, cls in params.items():
        for f in fields(cls):
            out += param_bad_values(table, f.name)
    return out


def scenario_cases() -> list[Bad]:
    """The cases of the scenario schema as it is now."""
    return schema_cases(tables._SCHEMAS, tables._PARAMS)
