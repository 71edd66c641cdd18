"""The schema's machinery: scenario keys (``_key``), the strict value types, the decorator that
makes a table a frozen pydantic dataclass (:func:`_schema`), pydantic's errors as
:class:`~formation_blocks.scenario.errors.ScenarioError` naming the dotted key, and the
table generated from a settings dataclass (:func:`_settings_table`)."""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    ConfigDict,
    Field,
    ValidationError,
)
from pydantic import dataclasses as pydantic_dataclasses

from formation_blocks.blocks.params import (
    ParameterError,
)
from formation_blocks.scenario.errors import ScenarioError, _describe, _problem, _quoted

__all__ = []


def _key(
    default: Any = None,
    doc: str = "",
    *,
    unit: str = "",
    shown: str | None = None,
    kind: str | None = None,
    **rules,
):
    """A scenario key: default, one-line description, unit and range (pydantic ``Field``).

    ``shown`` is the default as the reference prints it when the stored default
    is a placeholder (None: filled in from other keys); ``kind`` the type as it
    prints where the annotation does not say it (a value of two forms).
    """
    extra = {"unit": unit}
    if shown is not None:
        extra["shown"] = shown
    if kind is not None:
        extra["kind"] = kind
    return Field(default=default, description=doc, json_schema_extra=extra, **rules)


Number = Annotated[float, Field(strict=True)]
"""A TOML float or integer (never a boolean or a string)."""
Integer = Annotated[int, Field(strict=True)]
"""A TOML integer (never 6.0 or true)."""
Text = Annotated[str, Field(strict=True)]
Flag = Annotated[bool, Field(strict=True)]
Row = Annotated[tuple[Number, ...], Field(min_length=2, max_length=3)]
"""``[x, y, z]``, ``[x, y]``, ``[i, j]`` or ``[i, j, weight]``."""


def _one_or_many(value: Any) -> Any:
    """``vl_links = 2`` means ``[2]``."""
    return (value,) if isinstance(value, int) and not isinstance(value, bool) else value


_CONFIG = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

_TABLE_OF: dict[type, str] = {}
"""Schema class -> table name (``RunSettings`` -> ``"run"``)."""
_INDEXED = ("positions", "edges", "segments")
"""Arrays whose entries the messages number (``formation.positions[3]``)."""
_ROW_FORM = {
    "edge": "[i, j] with vehicle numbers (0: the virtual leader)",
    "positions": "[x, y, z] or [x, y] in m",
    "edges": "[i, j] or [i, j, weight] with vehicle numbers",
}
_EMPTY = {
    "positions": "is empty: give at least one position",
    "vl_links": "is empty: at least one vehicle must hear the virtual leader",
}
_ITEMS = {"positions": "positions [x, y, z]", "edges": "edges [i, j]",
          "vl_links": "vehicle numbers", "segments": "segment tables"}  # fmt: skip


def _schema(table: str):
    """Make ``cls`` a frozen pydantic dataclass whose errors are ScenarioErrors under ``table``."""

    def wrap(cls):
        cls = pydantic_dataclasses.dataclass(config=_CONFIG)(cls)
        init = cls.__init__

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            try:
                init(self, *args, **kwargs)
            except ValidationError as err:
                raise _scenario_error(err, table, type(self)) from None

        cls.__init__ = __init__
        _TABLE_OF[cls] = table
        return cls

    return wrap


SEGMENT = "trajectory.segments[]"
"""The table name of a trajectory segment (an entry of ``trajectory.segments``)."""


def _table_class(table: str) -> type | None:
    """The schema class registered under ``table`` (the inverse of ``_TABLE_OF``)."""
    return next((cls for cls, name in _TABLE_OF.items() if name == table), None)


def _fields(cls) -> dict:
    return getattr(cls, "__pydantic_fields__", {})


def _meta_rules(metadata) -> dict[str, float]:
    return {name: getattr(m, name) for m in metadata for name in ("gt", "ge", "le")
            if getattr(m, name, None) is not None}  # fmt: skip


def _bounds(info) -> dict[str, float]:
    """Every bound of a field: on its annotation and in its ``Field``."""
    return {**_rules(info.annotation), **_meta_rules(info.metadata)} if info else {}


def _rules(annotation) -> dict[str, float]:
    """The bounds (``gt``, ``ge``, ``le``) anywhere in an ``Annotated`` annotation."""
    found: dict[str, float] = {}
    for meta in getattr(annotation, "__metadata__", ()):
        found.update(_meta_rules((meta, *getattr(meta, "metadata", ()))))
    for arg in typing.get_args(annotation):
        if arg is not type(None) and not isinstance(arg, str | int | float):
            found = {**_rules(arg), **found}
    return found


@dataclasses.dataclass(frozen=True)
class _Registered:
    """Marks a string key whose values are a registry's names at the time of validation."""

    options: Callable[[], tuple[str, ...]]


def _registered(options: Callable[[], tuple[str, ...]]):
    """A string annotation whose value must be one of ``options()`` when it is checked."""

    def check(value: str) -> str:
        if value not in options():
            raise _problem(None, f'unknown value "{value}"; choose one of {_quoted(options())}')
        return value

    return Annotated[Text, AfterValidator(check), _Registered(options)]


def _choices(annotation, metadata=()) -> tuple:
    """The options of a ``Literal`` (or ``Literal | None``) annotation, or of a registry."""
    for meta in metadata:
        if isinstance(meta, _Registered):
            return tuple(meta.options())
    for arg in (annotation, *typing.get_args(annotation)):
        if typing.get_origin(arg) is Literal:
            return typing.get_args(arg)
    return ()


def _scenario_error(err: ValidationError, table: str | None, cls) -> ScenarioError:
    """The first problem pydantic found, as a ScenarioError with the dotted key."""
    errors = err.errors(include_url=False)
    unknown = ("unexpected_keyword_argument", "extra_forbidden")  # a typo explains a missing key
    e = min(errors, key=lambda e: e["type"] not in unknown)
    loc, kind, value, ctx = e["loc"], e["type"], e["input"], e.get("ctx") or {}
    parts, owner, name, index_open = ([table] if table else []), cls, None, None
    for part in loc:
        if isinstance(part, int):
            if index_open:
                parts[-1] += f"[{part + 1}]"
                index_open = False
            continue
        if name == "segments":
            owner = _table_class(SEGMENT)
        name, index_open = str(part), str(part) in _INDEXED
        parts.append(name)
    key = ".".join(parts) or None
    info = _fields(owner).get(name) if owner is not None and name else None
    unit = ((info.json_schema_extra or {}).get("unit", "") if info else "") or ""
    in_unit = f" in {unit}" if unit else ""
    row_error = bool(loc) and isinstance(loc[-1], int) and len(loc) >= 2 and loc[-2] in _INDEXED
    if kind == "scenario":
        if ctx.get("key"):  # relative to the table (or array entry) that raised it
            sep = "" if ctx["key"].startswith("[") else "."  # an entry: per_link[2].delay
            key = sep.join([".".join(parts), ctx["key"]]) if parts else ctx["key"]
        return ScenarioError(key, ctx["problem"])
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        known = ", ".join(f.name for f in fields(owner))
        return ScenarioError(key, "unknown key; known keys: " + known)
    if kind in ("missing", "missing_argument") and table == "faults[]":
        info = _fields(owner)
        needed = ", ".join(name for name, f in info.items() if f.is_required())
        return ScenarioError(key, f'missing: kind = "{info["kind"].default}" needs {needed}')
    if kind in ("missing", "missing_argument"):
        needed = ", ".join(f.name for f in fields(owner))
        if owner is not _table_class(SEGMENT):
            needed = ", ".join(k for k, f in _fields(owner).items() if f.is_required())
            return ScenarioError(".".join(parts[:-1]), f"missing key {name!r}; give {needed}")
        return ScenarioError(
            ".".join(parts[:-1]), f"missing key {name!r}; a segment needs {needed}"
        )
    if kind in ("dataclass_type", "dataclass_args_type", "model_type"):
        return ScenarioError(
            key,
            "expected a table {component = ..., start = ..., end = ..., value = ...}, "
            f"got {_describe(value)}",
        )
    if kind.startswith("int_"):
        return ScenarioError(key, f"expected an integer, got {_describe(value)}")
    if kind.startswith("float_"):
        return ScenarioError(key, f"expected a number{in_unit}, got {_describe(value)}")
    if kind.startswith("bool_"):
        return ScenarioError(key, f"expected true or false, got {_describe(value)}")
    if kind.startswith("string_") or (kind == "literal_error" and not isinstance(value, str)):
        return ScenarioError(key, f"expected a string, got {_describe(value)}")
    if kind == "literal_error":
        options = _choices(info.annotation) if info else ()
        return ScenarioError(key, f'unknown value "{value}"; choose one of {_quoted(options)}')
    if kind == "finite_number":
        return ScenarioError(key, f"must be finite, got {value}")
    bounds = _bounds(info)
    if kind in ("greater_than", "less_than_equal") and {"gt", "le"} <= set(bounds):
        return ScenarioError(
            key, f"must lie in ({bounds['gt']:g}, {bounds['le']:g}], got {value:g}"
        )
    if kind == "greater_than":
        return ScenarioError(key, f"must be positive, got {value:g}")
    if kind == "greater_than_equal":
        if "int" in repr(info.annotation if info else ""):
            return ScenarioError(key, f"must be at least {ctx['ge']}, got {value}")
        return ScenarioError(key, f"must not be negative, got {value:g}")
    if kind == "less_than_equal":
        return ScenarioError(key, f"must be at most {ctx['le']:g}, got {value:g}")
    if row_error or (kind in ("too_short", "too_long") and name in _ROW_FORM and value):
        return ScenarioError(
            key, f"expected {_ROW_FORM.get(name, '[...]')}, got {_describe(value)}"
        )
    if kind == "too_short" and name in _EMPTY:
        return ScenarioError(key, _EMPTY[name])
    if kind in ("tuple_type", "list_type"):
        return ScenarioError(key, f"expected an array of {_ITEMS.get(name, 'values')}, got "
                                  f"{_describe(value)}")  # fmt: skip
    if kind == "value_error" and isinstance(ctx.get("error"), ParameterError):
        p = ctx["error"]
        return ScenarioError(f"{table}.{p.field}", f"{p.value!r} {p.problem}")
    return ScenarioError(key, e["msg"])


def _only_with(obj, selector: str, owners: Mapping[str, tuple[str, ...]]) -> None:
    """Reject keys that are set but belong to another value of ``selector``."""
    option = getattr(obj, selector)
    for owner, names in owners.items():
        for name in names:
            if owner != option and getattr(obj, name) is not None:
                users = [o for o, keys in owners.items() if name in keys]
                raise _problem(name, f'only used with {selector} = {_quoted(users)}; '
                                     f'{selector} is "{option}"')  # fmt: skip


def _fill(obj, **defaults) -> None:
    """Set the keys still None to their defaults (the model is frozen, so bypass it)."""
    for name, value in defaults.items():
        if getattr(obj, name) is None:
            object.__setattr__(obj, name, value)


def _settings_table(table: str, settings: type, doc: str, module: str) -> type:
    """The scenario table of a settings dataclass, generated from its fields.

    Each field's default, description (``metadata["doc"]``), unit and range
    (``"ge"``, ``"gt"``, ``"le"``) are the dataclass's own, so they are written once:
    in the block's module. A tuple default is a fixed-length array of numbers.
    ``module`` is the module that holds the table (where pickle finds it).
    """
    annotations, namespace = {}, {"__doc__": doc, "__module__": module}
    for f in fields(settings):
        meta = dict(f.metadata)
        rules = {k: meta[k] for k in ("ge", "gt", "le") if k in meta}
        if isinstance(f.default, tuple):
            n = len(f.default)
            kind = Annotated[tuple[Number, ...], Field(min_length=n, max_length=n)]
        elif isinstance(f.default, bool):
            kind = Flag
        elif isinstance(f.default, int):
            kind = Integer
        else:
            kind = Number
        annotations[f.name] = Annotated[kind, Field(**rules)] if rules else kind
        namespace[f.name] = _key(f.default, meta.get("doc", ""), unit=meta.get("unit", ""))

    def build(self):
        return settings(**{f.name: getattr(self, f.name) for f in fields(settings)})

    build.__doc__ = f"""The library's :class:`{settings.__module__}.{settings.__name__}` of this table.

        Returns
        -------
        {settings.__name__}
        """
    namespace["__annotations__"] = annotations
    namespace["build"] = build
    return _schema(table)(type(f"{table.capitalize()}Table", (), namespace))
