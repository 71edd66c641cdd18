"""The key reference of ``docs/scenarios.md``, generated from the schema (:func:`key_reference`)."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import fields
from pathlib import Path

from formation_blocks.blocks.ground_robot import GroundRobotParams
from formation_blocks.blocks.params import (
    QuadrotorParams,
    ReferenceControllerParams,
    VehicleGains,
)
from formation_blocks.core.tables import markdown_table
from formation_blocks.scenario.disturbances import sync_disturbances
from formation_blocks.scenario.schema import _bounds, _choices, _fields
from formation_blocks.scenario.tables import (
    _PER_VEHICLE,
    _SCHEMAS,
    FAULT_TABLES,
    PerLinkTable,
    TrajectorySegment,
)

__all__ = ["attribute_docstrings", "docs_with_reference", "key_reference"]


def _type_text(info, cls) -> str:
    choices = _choices(info.annotation, info.metadata)
    if choices:
        return ", ".join(f'`"{c}"`' for c in choices)
    kind = (info.json_schema_extra or {}).get("kind") or _base_kind(info.annotation)
    bounds = _bounds(info)
    signs = {"gt": ">", "ge": ">=", "le": "<="}
    rules = [f"{signs[name]} {value:g}" for name, value in bounds.items()]
    unit = (info.json_schema_extra or {}).get("unit")
    return " ".join([kind, *rules, f"[{unit}]" if unit else ""]).strip()


def _base_kind(annotation) -> str:
    """ "number", "integer", "string", "boolean" or "array" for a field's annotation."""
    names = {bool: "boolean", int: "integer", float: "number", str: "string", tuple: "array"}
    if annotation in names:
        return names[annotation]
    if typing.get_origin(annotation) is tuple:
        return "array"
    for arg in typing.get_args(annotation):
        if arg is not type(None) and not isinstance(arg, str | int | float):
            kind = _base_kind(arg)
            if kind:
                return kind
    return ""


def _default_text(info) -> str:
    extra = info.json_schema_extra or {}
    if "shown" in extra:
        return extra["shown"]
    value = info.default
    if value is dataclasses.MISSING or value is Ellipsis or repr(value) == "PydanticUndefined":
        return "required"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, tuple):
        return f"`{list(value)}`"
    return f"{value:g}" if isinstance(value, float) else str(value)


def attribute_docstrings(cls) -> dict[str, str]:
    """The docstring under each field of a class body (the parameter dataclasses' style).

    Parameters
    ----------
    cls : type
        A class whose fields are each followed by a string literal.

    Returns
    -------
    dict of str to str
        Field name -> its docstring, joined to one line.
    """
    import ast
    import inspect
    import textwrap

    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or klass.__module__ in ("builtins", "typing"):
            continue
        try:
            body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        except (OSError, TypeError):
            continue
        for node, after in zip(body, body[1:], strict=False):
            target = node.target if isinstance(node, ast.AnnAssign) else None
            if isinstance(node, ast.Assign) and len(node.targets) == 1:
                target = node.targets[0]
            text = after.value.value if isinstance(after, ast.Expr) and isinstance(
                after.value, ast.Constant) else None  # fmt: skip
            if isinstance(target, ast.Name) and isinstance(text, str):
                docs[target.id] = " ".join(text.split())
    return docs


def _param_rows(cls) -> list[list[str]]:
    docs = attribute_docstrings(cls)
    return [[f"`{f.name}`", "number", f"{f.default:g}", docs.get(f.name, "")] for f in fields(cls)]


def _schema_rows(cls) -> list[list[str]]:
    return [
        [f"`{name}`", _type_text(info, cls), _default_text(info), info.description]
        for name, info in _fields(cls).items()
    ]


def key_reference() -> str:
    """The key reference of ``docs/scenarios.md``, generated from the schema.

    Returns
    -------
    str
        Markdown: one table per scenario table (key, type, default, meaning).
    """
    out = [
        "Units are SI: metres, seconds, radians. Vehicles are numbered 1..n; entries of",
        "arrays are numbered from 1 in error messages (`formation.positions[3]` is",
        "vehicle 3, `trajectory.segments[1]` the first segment).",
        "",
    ]
    sync_disturbances()
    header = ["key", "type", "default", "meaning"]
    sections = [*(("schema", t, c) for t, c in _SCHEMAS.items()),
                ("params", "vehicle", QuadrotorParams), ("params", "gains", VehicleGains),
                ("params", "ground_robot", GroundRobotParams)]  # fmt: skip
    for what, table, cls in sections:
        doc = (cls.__doc__ or "").strip().split("\n\n")
        title = doc[0].strip().replace("``", "`").replace(" -- ", " — ").rstrip(".")
        if what == "params":
            title = f"`[{table}]` — {cls.__doc__.strip().splitlines()[0].rstrip('.')}"
        out += [f"### {title}", ""]
        body = " ".join(" ".join(p.split()) for p in doc[1:]).replace("``", "`")
        if what == "params":
            where = cls.__module__.replace(".", "/") + ".py"
            body = f"Overrides of `{cls.__name__}` (`{where}`)."
        if body:
            out += [body, ""]
        rows = _schema_rows(cls) if what == "schema" else _param_rows(cls)
        if table == "correction":
            rows += _param_rows(ReferenceControllerParams)
        out += markdown_table(header, rows)
        if table == "links":
            out += [
                "",
                "Each `[[links.per_link]]` entry (numbered from 1 in error messages, "
                "`links.per_link[1].delay`) sets one link apart from the rest; the link must be "
                "an edge of the graph, a virtual-leader link or an `add_link` fault's edge:",
                "",
                *markdown_table(header, _schema_rows(PerLinkTable)),
            ]
        if table == "ground_robot":
            out += [
                "",
                "A table `[ground_robot.2]` (empty for the defaults) makes vehicle 2 a ground "
                "robot (`fb.ground_robot_vehicle`): a unicycle on the reference frame's x-y "
                "plane, so its row of the shape must have z = 0, and the run has no `[wind]`. "
                "Its keys, and `[ground_robot]`'s for every robot, are these; it takes no keys "
                "of `[vehicle]` or `[gains]`. The run reports its limits as "
                "`max_speed_violation` and `max_turn_rate_violation`.",
            ]
        elif table in _PER_VEHICLE:
            out += [
                "",
                f"A vehicle that differs from the fleet has a table of its own, `[{table}.3]` "
                f"for vehicle 3, with any of these keys; the others keep `[{table}]`'s values. "
                f"It becomes the run's param `vehicle3.<key>` (a sweep may vary it: "
                f"`vehicle.3.m`... is written `{table}.3.<key>`). With a vehicle's own limit "
                "constant the reference correction reads every vehicle's limits (the thesis QP "
                "the weakest vehicle's corridor, `per_vehicle` each vehicle's own).",
            ]
        if table == "trajectory":
            out += [
                "",
                "Each segment:",
                "",
                *markdown_table(header, _schema_rows(TrajectorySegment)),
            ]
        out.append("")
    out += [
        "### `[[faults]]` — links and vehicles that fail",
        "",
        "An array of tables, one per fault, in any order; they need `links.mode = "
        '"networked"`. `kind` chooses the keys. Times must lie inside the run; vehicles and '
        "edges must be in the graph (0 is the virtual leader). Entries are numbered from 1 in "
        "error messages (`faults[1].start`). See the network page for what each fault does.",
        "",
    ]
    for kind, cls in FAULT_TABLES.items():
        title = (cls.__doc__ or "").strip().splitlines()[0].replace("``", "`")
        out += [f'`kind = "{kind}"` — {title.split(": ", 1)[-1]}', ""]
        out += markdown_table(header, _schema_rows(cls)[1:]) + [""]
    return "\n".join(out).rstrip() + "\n"


DOCS_BEGIN = "<!-- key reference: generated by `python -m formation_blocks.scenario --docs` -->"
DOCS_END = "<!-- end of the generated key reference -->"


def _docs_page() -> Path:
    """``docs/scenarios.md`` of the source checkout (where ``--docs`` writes)."""
    return Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"


def docs_with_reference(text: str) -> str:
    """``text`` (docs/scenarios.md) with its generated key reference replaced.

    Parameters
    ----------
    text : str
        The page, holding :data:`DOCS_BEGIN` and :data:`DOCS_END`.

    Returns
    -------
    str
    """
    start, end = text.index(DOCS_BEGIN) + len(DOCS_BEGIN), text.index(DOCS_END)
    return text[:start] + "\n\n" + key_reference() + "\n" + text[end:]
