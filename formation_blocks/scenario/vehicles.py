"""The per-vehicle tables (``[vehicle.i]``, ``[gains.i]``, ``[ground_robot.i]``) and the
tables that are the library's parameter dataclasses, read and checked for a :class:`Scenario`."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from pydantic import (
    ValidationError,
)

from formation_blocks.blocks.params import (
    ParameterError,
)
from formation_blocks.scenario.errors import ScenarioError, _describe
from formation_blocks.scenario.schema import _scenario_error
from formation_blocks.scenario.tables import (
    _PARAM_TYPES,
    _PARAMS,
    _PER_VEHICLE,
    TABLES,
)

__all__: list[str] = []


_QUAD_KEYS = frozenset(TABLES["vehicle"])
_ROBOT_KEYS = frozenset(TABLES["ground_robot"])


def _table_of(key: str) -> str:
    """The per-vehicle table a key of ``Scenario.vehicles`` belongs to."""
    return "vehicle" if key in _QUAD_KEYS else "ground_robot" if key in _ROBOT_KEYS else "gains"


def _robot_numbers(data: Mapping) -> tuple:
    """The vehicles that ``[ground_robot.i]`` subtables make ground robots, ascending."""
    robots = dict(data.get("ground_robot", {}))
    return tuple(sorted(int(k) for k, v in robots.items() if _is_vehicle_table(k, v)))


def _is_vehicle_table(key, value) -> bool:
    return isinstance(value, Mapping) and str(key).isdigit()


def _vehicle_tables(data: Mapping) -> tuple:
    """The ``[vehicle.i]`` and ``[gains.i]`` subtables as ``Scenario.vehicles``, checked."""
    merged: dict[int, dict] = {}
    for table in _PER_VEHICLE:
        for key, values in dict(data.get(table, {})).items():
            if not _is_vehicle_table(key, values):
                continue
            for name, value in values.items():
                where = f"{table}.{key}.{name}"
                if name not in TABLES[table]:
                    raise ScenarioError(
                        where, "unknown key; known keys: " + ", ".join(TABLES[table])
                    )
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ScenarioError(where, f"expected a number, got {_describe(value)}")
                merged.setdefault(int(key), {})[name] = float(value)
    return tuple((i, tuple(sorted(v.items()))) for i, v in sorted(merged.items()))


def _params(table: str, values: Mapping) -> Any:
    """A Table 5.2/5.3 dataclass with the overrides of ``[table]``, checked by the library."""
    try:
        _PARAM_TYPES[table](**values)
    except ValidationError as err:
        raise _scenario_error(err, table, _PARAMS[table]) from None
    try:
        return _PARAMS[table](**values)
    except ParameterError as err:
        raise ScenarioError(f"{table}.{err.field}", f"{err.value!r} {err.problem}") from None


def _build(key: str, make: Callable[[], Any]) -> Any:
    """Call a library constructor; its ValueError becomes a ScenarioError under ``key``."""
    try:
        return make()
    except ScenarioError:
        raise
    except ValueError as err:
        raise ScenarioError(key, str(err)) from None
