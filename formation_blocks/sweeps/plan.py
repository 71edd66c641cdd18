"""One run of the plan: the base scenario's tables with a run's dotted-key overrides
(:func:`scenario_tables`), validated (:func:`build_scenario`), and written back as TOML text
(:func:`scenario_toml`, the ``scenario`` of each run in the store)."""

from __future__ import annotations

import copy
import functools
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_blocks.sweeps.errors import SweepError

__all__ = ["SCALE_KEY", "build_scenario", "scenario_tables", "scenario_toml"]

SCALE_KEY = "trajectory.scale"


@functools.lru_cache(maxsize=16)
def _trajectory_of(table_json: str):
    """The trajectory object of a ``[trajectory]`` table (JSON text), built once."""
    from formation_blocks.scenario.model import Scenario

    return Scenario.from_dict({"trajectory": json.loads(table_json)}).reference_trajectory


def _scaled_trajectory(tables: dict, factor: float) -> dict:
    """``[trajectory]`` with every acceleration of the base trajectory times ``factor``."""
    from formation_blocks.blocks.trajectory import COMPONENTS

    segments = _trajectory_of(json.dumps(tables.get("trajectory", {}), sort_keys=True)).segments
    return {
        "segments": [
            {
                "component": COMPONENTS[s.component],
                "start": float(s.t_start),
                "end": float(s.t_end),
                "value": float(s.value) * float(factor),
            }
            for s in segments
        ]
    }


def scenario_tables(base: Mapping, overrides: Mapping[str, Any]) -> dict:
    """The base scenario's tables with dotted-key ``overrides`` applied (before validation).

    Parameters
    ----------
    base : mapping
        The base scenario's tables, as read from its file.
    overrides : mapping
        Dotted key (``"gains.k1x"``, ``"vehicle.3.m"``, ``"trajectory.scale"``, or
        ``"faults"``) -> value.

    Returns
    -------
    dict
        A copy of ``base`` with the overrides set.
    """
    data = copy.deepcopy(dict(base))
    scale = None
    for key, value in overrides.items():
        if key == SCALE_KEY:
            scale = value
            continue
        if key == "faults":  # a named case's [[faults]] (named-case axes)
            data["faults"] = copy.deepcopy(list(value))
            continue
        table, _, rest = key.partition(".")
        target = data.setdefault(table, {})
        if not isinstance(target, dict):
            raise SweepError(f"{key}: [{table}] is not a table in the base scenario")
        head, _, name = rest.partition(".")
        if head.isdigit() and name:  # vehicle.3.m: the m of table [vehicle.3]
            target = target.setdefault(head, {})
            rest = name
        target[rest] = value
    if scale is not None:
        data["trajectory"] = _scaled_trajectory(data, scale)
    return data


def build_scenario(base: Mapping, overrides: Mapping[str, Any]):
    """The validated :class:`~formation_blocks.scenario.model.Scenario` of one run.

    Keys of ``base`` that belong only to a choice an override replaced are
    dropped (a line's ``formation.s_min`` when ``formation.shape`` is swept).

    Parameters
    ----------
    base : mapping
        The base scenario's tables.
    overrides : mapping
        Dotted key -> value for this run (:func:`scenario_tables`).

    Returns
    -------
    formation_blocks.scenario.Scenario
    """
    from formation_blocks.scenario.model import Scenario, ScenarioError

    data = scenario_tables(base, overrides)
    protected = set(overrides)
    for _ in range(16):
        try:
            return Scenario.from_dict(data)
        except ScenarioError as err:
            key = err.key or ""
            table, _, rest = key.partition(".")
            if (
                "only used with" in err.problem
                and key not in protected
                and isinstance(data.get(table), dict)
                and rest in data[table]
            ):
                del data[table][rest]
                continue
            raise
    raise SweepError("could not resolve the scenario's conflicting keys")  # pragma: no cover


# --------------------------------------------------------------------------- TOML text


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, np.generic):
        return _toml_value(value.item())
    raise TypeError(f"cannot write {value!r} as TOML")


def scenario_toml(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """Scenario tables (``Scenario.to_dict()``) as TOML text that loads back to the same.

    Parameters
    ----------
    tables : mapping
        Table name -> its keys (an array of tables for ``faults``).

    Returns
    -------
    str
    """
    lines = []
    for table, entries in tables.items():
        for entry in entries if isinstance(entries, list) else [entries]:  # [[faults]]
            lines.append(f"[[{table}]]" if isinstance(entries, list) else f"[{table}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in entry.items()]
            lines.append("")
    return "\n".join(lines)
