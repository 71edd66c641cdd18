"""The scenario tables of the registered disturbance kinds (``[wind]`` ...), generated.

Each kind of :data:`~formation_blocks.blocks.disturbances.DISTURBANCE_KINDS` gets a
table from its settings dataclass (:func:`~formation_blocks.scenario.schema._settings_table`:
fields, defaults, ranges and descriptions written once, in the kind's module), entered
in :data:`~formation_blocks.scenario.tables.TABLES` beside the others.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from formation_blocks.blocks.disturbances import DISTURBANCE_KINDS
from formation_blocks.scenario.errors import ScenarioError
from formation_blocks.scenario.schema import _settings_table
from formation_blocks.scenario.tables import _SCHEMAS, TABLES

__all__ = ["DISTURBANCE_TABLES", "WindTable", "sync_disturbances", "disturbance_kwargs"]

DISTURBANCE_TABLES: dict[str, type] = {}
"""The scenario table of each registered disturbance kind, generated from its settings."""


def sync_disturbances() -> dict[str, type]:
    """Bring the disturbances' tables in line with the registry; the tables, by kind.

    A kind registered since the last call gets its table (:func:`_settings_table` of its
    settings dataclass) in :data:`TABLES`; a kind no longer registered loses it. Every
    reader of a scenario or sweep file calls this first.

    Returns
    -------
    dict of str to type
        :data:`DISTURBANCE_TABLES`.
    """
    for name in [k for k in DISTURBANCE_TABLES if k not in DISTURBANCE_KINDS]:
        globals().pop(DISTURBANCE_TABLES.pop(name).__name__, None)
        TABLES.pop(name, None)
        _SCHEMAS.pop(name, None)
    for name, kind in DISTURBANCE_KINDS.items():
        if name in DISTURBANCE_TABLES and DISTURBANCE_TABLES[name].settings is kind.settings:
            continue
        if name in TABLES and name not in DISTURBANCE_TABLES:
            raise ValueError(f"disturbance {name!r}: a scenario table of that name exists")
        title, _, rest = kind.description.partition(". ")
        doc = (
            f"``[{name}]`` -- {title[:1].lower()}{title[1:].rstrip('.')}.\n\n    {rest} The keys "
            f"are the fields of ``{kind.settings.__name__}``, with their defaults, ranges and "
            "descriptions.\n    "
        )
        table = _settings_table(name, kind.settings, doc, __name__)
        table.settings = kind.settings
        DISTURBANCE_TABLES[name] = _SCHEMAS[name] = table
        globals()[table.__name__] = table  # where pickle finds it
        TABLES[name] = tuple(f.name for f in fields(table))
    return DISTURBANCE_TABLES


sync_disturbances()
WindTable = DISTURBANCE_TABLES["wind"]
"""The ``[wind]`` table (generated from :class:`~formation_blocks.WindSettings`)."""


def disturbance_kwargs(built: dict[str, Any]) -> dict[str, Any]:
    """``{"disturbances": {input: settings}}`` for ``formation_diagram``, or {} for none.

    Parameters
    ----------
    built : dict
        Kind -> its settings object, as a scenario built them.

    Returns
    -------
    dict
    """
    by_input: dict[str, tuple[str, Any]] = {}
    for kind, settings in built.items():
        drives = DISTURBANCE_KINDS[kind].drives
        if drives in by_input:
            raise ScenarioError(
                kind, f"[{kind}] and [{by_input[drives][0]}] both drive the vehicles' "
                f"{drives!r} inputs: keep one of the two tables"
            )  # fmt: skip
        by_input[drives] = (kind, settings)
    return {"disturbances": {k: v for k, (_, v) in by_input.items()}} if by_input else {}
