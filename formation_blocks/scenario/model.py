"""Scenario files: one formation run described in TOML (``formation-blocks simulate``).

A scenario file says which formation to fly and how to simulate it. Every
table and every key is optional: an empty file is the thesis Chapter 5 run
with reference correction (6 vehicles, line formation, thesis tree, trajectory
(5.5)-(5.10), 12 s, Tables 5.2-5.3, ideal links).

The format is defined once, here, as a schema: one frozen pydantic dataclass
per table (:class:`RunSettings`, :class:`FormationSettings`,
:class:`GraphSettings`, :class:`LinksSettings`, :class:`TrajectorySettings`,
:class:`CorrectionSettings`, :class:`WindTable`), unknown keys forbidden, choices as ``Literal``
types, each key with its type, range, default and a one-line description;
tables ``[vehicle]``, ``[gains]`` and the weights in ``[correction]`` are the
library's own parameter dataclasses (Tables 5.2-5.3). The key reference in
``docs/scenarios.md`` is generated from this schema (:func:`key_reference`;
``python -m formation_blocks.scenario.model --docs`` rewrites it, and a test checks
it is current).

The schema checks what one key can say about itself (type, range, choice, a
key that belongs to another choice); :class:`Scenario` checks what the tables
say together (sizes, periods); everything else -- a graph not reachable from
the virtual leader, two vehicles at one place, overlapping trajectory
segments, a thrust too small to hover -- is checked by the library object
itself, and its message is reported under the key it concerns.

Errors
    Every mistake raises :class:`ScenarioError` naming the full dotted key and
    the problem. Array entries are numbered from 1, as vehicles are:
    ``formation.positions[3]`` is vehicle 3, ``trajectory.segments[1]`` the
    first segment.

Examples
--------
>>> from formation_blocks.scenario.model import Scenario
>>> s = Scenario.from_dict({"formation": {"shape": "circle", "radius": 3.0}})
>>> s.n, s.formation.shape, s.links.mode
(6, 'circle', 'ideal')
>>> Scenario.from_dict({"formation": {"n": "six"}})
Traceback (most recent call last):
...
formation_blocks.scenario.model.ScenarioError: formation.n: expected an integer, got 'six'
>>> try:
...     Scenario.from_dict({"graph": {"sed": 3}})
... except ValueError as err:
...     print(err)
graph.sed: unknown key; known keys: kind, seed, p, edges, vl_links
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import os
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import asdict, field, fields, replace
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
)
from pydantic import dataclasses as pydantic_dataclasses
from pydantic_core import PydanticCustomError

from formation_blocks.blocks.consensus import NetworkedLinks
from formation_blocks.blocks.disturbances.wind import WindSettings
from formation_blocks.blocks.governors import GOVERNOR_KINDS, build_reads
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.blocks.params import (
    ParameterError,
    QuadrotorParams,
    ReferenceControllerParams,
    VehicleGains,
)
from formation_blocks.blocks.reference import LIMITS_VELOCITY_OPTIONS, QP_SOLVERS
from formation_blocks.blocks.shapes import SHAPES, as_shape
from formation_blocks.blocks.trajectory import (
    SCALE_PARAM,
    TRAJECTORY_PRESETS,
    PiecewiseConstantTrajectory,
    Trajectory,
)
from formation_blocks.core.conventions import conventions_summary, summary_entry
from formation_blocks.core.tables import markdown_table
from formation_blocks.engine.model import DEFAULT_DT
from formation_blocks.formation import LINK_MODES
from formation_blocks.network.faults import (
    VEHICLE_MODES,
    FaultError,
    LinkAddition,
    LinkFault,
    RandomLinkFailures,
    VehicleFault,
    check_faults,
)
from formation_blocks.network.model import GilbertElliott, NetworkModel
from formation_blocks.network.model import LinkSettings as NetworkLinkSettings
from formation_blocks.run import (
    OUTPUT_STEP,
    THESIS_DURATION,
    DurationError,
    FormationRun,
    RunPlan,
    SwarmSizeError,
    _is_thesis_tree,
    check_duration,
    check_swarm_size,
    execute,
    warn_ideal_graph,
)

__all__ = [
    "ScenarioError",
    "Scenario",
    "RunSettings",
    "FormationSettings",
    "GraphSettings",
    "LinksSettings",
    "TrajectorySettings",
    "TrajectorySegment",
    "CorrectionSettings",
    "TABLES",
    "SCENARIO_DIR",
    "attribute_docstrings",
    "docs_with_reference",
    "key_reference",
    "load_scenario",
    "list_scenarios",
    "scenario_path",
]

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
"""Folder of the example scenarios shipped with the package."""

DEFAULT_SAMPLE_PERIOD = NetworkedLinks().sample_period
"""Link period of ``links.mode = "networked"`` when none is given [s]."""


# --------------------------------------------------------------------------- errors


class ScenarioError(ValueError):
    """A scenario that cannot be run: names the dotted key and the problem.

    Parameters
    ----------
    key : str or None
        Dotted key the problem concerns (``"graph.seed"``,
        ``"formation.positions[3]"``), or None for the file as a whole.
    problem : str
        What is wrong, and if possible what to do.
    source : str, optional
        The scenario file, prefixed to the message.

    Examples
    --------
    >>> str(ScenarioError("run.duration", "must be positive, got -1", source="a.toml"))
    'a.toml: run.duration: must be positive, got -1'
    """

    def __init__(self, key: str | None, problem: str, source: str | None = None):
        self.key = key
        self.problem = problem
        self.source = source
        parts = [p for p in (source, key, problem) if p]
        super().__init__(": ".join(parts))

    def within(self, prefix: str) -> ScenarioError:
        """The same error with its key below ``prefix`` (``start`` -> ``x.start``).

        Parameters
        ----------
        prefix : str
            Dotted key to put in front.

        Returns
        -------
        ScenarioError
        """
        key = f"{prefix}.{self.key}" if self.key else prefix
        return ScenarioError(key, self.problem, self.source)

    def from_source(self, source: str | None) -> ScenarioError:
        """The same error, reported for the file ``source``.

        Parameters
        ----------
        source : str or None
            The scenario file.

        Returns
        -------
        ScenarioError
        """
        return ScenarioError(self.key, self.problem, source)


def _describe(value: Any) -> str:
    """A value as the error messages show it (TOML spelling where it differs)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        return f"an array {list(value)!r}" if len(repr(value)) < 60 else "an array"
    return repr(value)


def _quoted(options) -> str:
    return ", ".join(f'"{o}"' for o in options)


def _problem(key: str | None, problem: str) -> PydanticCustomError:
    """A schema check's failure, ``key`` relative to the table (None: the key that failed)."""
    return PydanticCustomError("scenario", "{problem}", {"problem": problem, "key": key})


# --------------------------------------------------------------------------- schema pieces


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
            owner = TrajectorySegment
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
        if owner is not TrajectorySegment:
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


# --------------------------------------------------------------------------- tables


@_schema("run")
class RunSettings:
    """``[run]`` -- how long and how finely to simulate."""

    duration: Annotated[Number, Field(gt=0)] = _key(
        THESIS_DURATION, "Simulated time (t_sim of Section 5.2.3); a whole number of output_step.",
        unit="s")  # fmt: skip
    output_step: Annotated[Number, Field(gt=0)] = _key(
        OUTPUT_STEP, "Spacing of the reported samples (figures, response.npz, the J integrals).",
        unit="s")  # fmt: skip
    dt: Annotated[Number, Field(gt=0)] | None = _key(
        None, "Integrator (RK4) step, any positive step: the engine also steps to every "
        "output instant and every links.sample_period instant (python-control's time "
        "bases); a step past RK4's stability limit is refused when the run starts.", unit="s",
        shown=f"engine default ({DEFAULT_DT:g})")  # fmt: skip
    name: Text = _key("scenario", "Name shown in the summary and figure titles.",
                      shown="the file name without .toml")  # fmt: skip
    description: Text = _key("", "One line saying what the scenario is for.")

    def __post_init__(self) -> None:
        try:
            check_duration(self.duration, self.output_step)
        except DurationError as err:
            raise _problem(err.key, err.problem) from None


_SHAPE_KEYS = {"line": ("s_min", "s_max"), "circle": ("radius",),
               "grid": ("spacing", "columns"), "explicit": ("positions",)}  # fmt: skip


@_schema("formation")
class FormationSettings:
    """``[formation]`` -- the desired relative positions r_rel,i (Section 5.2.2).

    A key of another shape must be left out; the ones the shape uses get their
    defaults. ``n`` is taken from ``positions``, the thesis tree (6) or the
    largest vehicle in ``graph.edges`` when omitted; it is required with
    ``graph.kind = "erdos_renyi"``.
    """

    n: Annotated[Integer, Field(ge=1)] | None = _key(None, "Number of vehicles.",
                                                     shown="see above")  # fmt: skip
    shape: Literal["line", "circle", "grid", "explicit"] = _key(
        "line", "The shape, in the reference frame."
    )
    s_min: Number | None = _key(None, "line: first vehicle on the reference y-axis, (5.1)-(5.2), "
                                "ERRATA E10.", unit="m", shown="-2")  # fmt: skip
    s_max: Number | None = _key(None, "line: last vehicle on the reference y-axis; > s_min.",
                                unit="m", shown="2")  # fmt: skip
    radius: Annotated[Number, Field(gt=0)] | None = _key(
        None, "circle: vehicle i at angle 2 pi (i-1)/n in the reference x-y plane.", unit="m",
        shown="2")  # fmt: skip
    spacing: Annotated[Number, Field(gt=0)] | None = _key(
        None, "grid: distance between rows and between columns.", unit="m", shown="1"
    )
    columns: Annotated[Integer, Field(ge=1)] | None = _key(
        None, "grid: vehicles per row (along the reference y-axis), 1..n.",
        shown="ceil(sqrt(n))")  # fmt: skip
    positions: tuple[Row, ...] | None = _key(
        None, "explicit (required there): [[x, y, z], ...], row i is vehicle i; [x, y] means "
        "z = 0.", unit="m", shown="--")  # fmt: skip

    def __post_init__(self) -> None:
        _only_with(self, "shape", _SHAPE_KEYS)
        if self.shape == "line":
            _fill(self, s_min=-2.0, s_max=2.0)
            if not self.s_min < self.s_max:
                raise _problem("s_max", f"{self.s_max:g} m must be greater than formation.s_min "
                                        f"= {self.s_min:g} m")  # fmt: skip
        elif self.shape == "circle":
            _fill(self, radius=2.0)
        elif self.shape == "grid":
            _fill(self, spacing=1.0)
        elif self.positions is None:
            raise _problem("positions", 'required with shape = "explicit": give [[x, y, z], '
                                        "...] in m, row i for vehicle i")  # fmt: skip
        else:
            rows = tuple(r if len(r) == 3 else (*r, 0.0) for r in self.positions)
            object.__setattr__(self, "positions", rows)
            if not rows:
                raise _problem("positions", _EMPTY["positions"])
            if self.n is not None and self.n != len(rows):
                raise _problem("positions", f"{len(rows)} position{'s' * (len(rows) != 1)} but "
                                            f"formation.n = {self.n}; give one position per "
                                            "vehicle")  # fmt: skip

    def build(self, n: int) -> np.ndarray:
        """The (n, 3) shape array r_rel,i [m] for ``n`` vehicles.

        Parameters
        ----------
        n : int
            Number of vehicles.

        Returns
        -------
        numpy.ndarray
        """
        if self.shape == "explicit":
            return as_shape(self.positions, n=n)
        if self.shape == "line":
            return SHAPES["line"](n, s_min=self.s_min, s_max=self.s_max)
        if self.shape == "circle":
            return SHAPES["circle"](n, radius=self.radius)
        return SHAPES["grid"](n, spacing=self.spacing, columns=self.columns)


_GRAPH_KEYS = {"thesis": (), "erdos_renyi": ("seed", "p"), "edges": ("edges",)}


@_schema("graph")
class GraphSettings:
    """``[graph]`` -- who talks to whom (Section 2.1)."""

    kind: Literal["thesis", "erdos_renyi", "edges"] = _key(
        "thesis", "thesis: the tree of ERRATA C8 (6 vehicles); erdos_renyi: the random spanning "
        "tree of Section 5.2.1; edges: an explicit list.")  # fmt: skip
    seed: Annotated[Integer, Field(ge=0)] | None = _key(
        None, "erdos_renyi: random seed; the same seed gives the same tree.", shown="0"
    )
    p: Annotated[Number, Field(gt=0, le=1)] | None = _key(
        None, "erdos_renyi: edge probability of G(n, p), in (0, 1].", shown="0.6"
    )
    edges: tuple[Row, ...] | None = _key(
        None, "edges (required there): [[i, j], ...] or [[i, j, weight], ...], undirected, "
        "vehicles 1..n; weight 1 unless given.", shown="--")  # fmt: skip
    vl_links: Annotated[tuple[Annotated[Integer, Field(ge=1)], ...], Field(min_length=1),
                        BeforeValidator(_one_or_many)] = _key(
        (1,), "Vehicles that hear the virtual leader (one integer is accepted).")  # fmt: skip

    def __post_init__(self) -> None:
        _only_with(self, "kind", _GRAPH_KEYS)
        if self.kind == "erdos_renyi":
            _fill(self, seed=0, p=0.6)
        elif self.kind == "edges":
            if self.edges is None:
                raise _problem("edges", 'required with kind = "edges": give [[i, j], ...]')
            for k, edge in enumerate(self.edges, start=1):
                if not all(float(v).is_integer() and v >= 1 for v in edge[:2]):
                    raise _problem(f"edges[{k}]", "expected [i, j] or [i, j, weight] with vehicle "
                                                  f"numbers, got {_describe(list(edge))}")  # fmt: skip
            object.__setattr__(
                self, "edges", tuple((int(e[0]), int(e[1]), *e[2:]) for e in self.edges)
            )
        # vl_links lists each vehicle once: the graph checks this too, but would report it
        # under whichever key built the graph
        twice = sorted({v for v in self.vl_links if self.vl_links.count(v) > 1})
        if twice:
            raise _problem("vl_links", f"lists vehicle {twice[0]} twice")

    @property
    def largest_vehicle(self) -> int:
        """The largest vehicle number the table mentions (edges, VL links)."""
        return max([*self.vl_links, *(v for e in self.edges or () for v in e[:2])])

    def build(self, n: int) -> CommunicationGraph:
        """The :class:`~formation_blocks.blocks.graph.CommunicationGraph` for ``n`` vehicles.

        Parameters
        ----------
        n : int
            Number of vehicles.

        Returns
        -------
        CommunicationGraph
        """
        if self.kind == "thesis":
            if self.vl_links == tuple(THESIS_TREE.leaders):
                return THESIS_TREE
            return CommunicationGraph.from_edges(n, THESIS_TREE.edges, vl_links=self.vl_links)
        if self.kind == "erdos_renyi":
            return CommunicationGraph.erdos_renyi_tree(
                n, p=self.p, rng=self.seed, vl_links=self.vl_links
            )
        return CommunicationGraph.from_edges(n, self.edges, vl_links=self.vl_links)


def _delay_value(value: Any) -> Any:
    """``links.delay``: whole periods, or ``{ uniform = [lo, hi] }`` (per-packet jitter)."""
    if isinstance(value, Mapping):
        if set(value) != {"uniform"}:
            extra = sorted(set(value) - {"uniform"})
            raise _problem(extra[0] if extra else None, "unknown key; a delay table has only "
                           "uniform = [lo, hi] (whole periods)")  # fmt: skip
        bounds = value["uniform"]
        if not (isinstance(bounds, list | tuple) and len(bounds) == 2
                and all(isinstance(b, int) and not isinstance(b, bool) for b in bounds)):  # fmt: skip
            raise _problem(
                "uniform", f"expected [lo, hi] in whole periods, got {_describe(bounds)}"
            )
        return tuple(bounds)
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise _problem(None, "expected whole sample periods (an integer) or { uniform = [lo, hi] }, "
                   f"got {_describe(value)}")  # fmt: skip


_GE_KEYS = tuple(f.name for f in fields(GilbertElliott))


def _loss_value(value: Any) -> Any:
    """``links.loss``: a Bernoulli probability, or ``{ gilbert_elliott = { p_gb, p_bg } }``."""
    if isinstance(value, Mapping):
        if set(value) != {"gilbert_elliott"}:
            extra = sorted(set(value) - {"gilbert_elliott"})
            raise _problem(extra[0] if extra else None, "unknown key; a loss table has only "
                           "gilbert_elliott = { p_gb = ..., p_bg = ... }")  # fmt: skip
        ge = value["gilbert_elliott"]
        if not isinstance(ge, Mapping):
            raise _problem("gilbert_elliott", f"expected a table {{ p_gb = ..., p_bg = ... }}, "
                                              f"got {_describe(ge)}")  # fmt: skip
        for key, v in ge.items():
            if key not in _GE_KEYS:
                raise _problem(f"gilbert_elliott.{key}", "unknown key; known keys: "
                               + ", ".join(_GE_KEYS))  # fmt: skip
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise _problem(f"gilbert_elliott.{key}", f"expected a number, got {_describe(v)}")
        for key in ("p_gb", "p_bg"):
            if key not in ge:
                raise _problem("gilbert_elliott", f"missing key {key!r}; give p_gb and p_bg")
        try:  # the ranges are the model's own checks
            return GilbertElliott(**ge)
        except ParameterError as err:
            raise _problem(
                f"gilbert_elliott.{err.field}", f"{err.value!r} {err.problem}"
            ) from None
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    raise _problem(None, "expected a probability or { gilbert_elliott = { p_gb = ..., p_bg = ... "
                   f"}} }}, got {_describe(value)}")  # fmt: skip


@_schema("links.per_link[]")
class PerLinkTable:
    """One entry of ``[[links.per_link]]``: the settings of one directed link.

    Keys not given are those of ``[links]``.
    """

    link: tuple[Integer, Integer] = _key(
        ..., "The directed link [j, i], from j to i; [0, i] is the virtual leader's link to i."
    )
    both: Flag = _key(False, "Also the link [i, j] back (two vehicles only).")
    delay: Annotated[Any, BeforeValidator(_delay_value)] = _key(
        None, "Extra delay of this link, as links.delay.", kind="integer or table",
        shown="links.delay")  # fmt: skip
    loss: Annotated[Any, BeforeValidator(_loss_value)] = _key(
        None, "Packet loss of this link, as links.loss.", kind="number or table",
        shown="links.loss")  # fmt: skip
    send_every: Integer | None = _key(
        None, "This link sends every send_every-th round.", shown="links.send_every"
    )

    def __post_init__(self) -> None:
        j, i = self.link
        if i == 0:
            raise _problem("link", f"{list(self.link)}: the virtual leader (0) only sends; "
                           "write [0, i] for its link to vehicle i")  # fmt: skip
        if j == i or min(j, i) < 0:
            raise _problem("link", f"{list(self.link)} is not a link between two vehicles "
                           "(0 is the virtual leader)")  # fmt: skip
        if self.both and j == 0:
            raise _problem("both", "the virtual leader's link has one direction only")
        if all(getattr(self, k) is None for k in ("delay", "loss", "send_every")):
            raise _problem(None, "sets nothing: give delay, loss or send_every")
        try:  # the ranges are the link model's own checks
            NetworkLinkSettings(**{k: getattr(self, k) for k in ("delay", "loss", "send_every")
                                   if getattr(self, k) is not None})  # fmt: skip
        except ParameterError as err:
            raise _problem(err.field, f"{err.value!r} {err.problem}") from None

    @property
    def directed(self) -> list[tuple[int, int]]:
        """The directed links this entry sets."""
        j, i = self.link
        return [(j, i), (i, j)] if self.both else [(j, i)]


def _per_link_value(value: Any) -> Any:
    """``[[links.per_link]]``: an array of :class:`PerLinkTable`, numbered from 1 in errors."""
    if not isinstance(value, list | tuple):
        raise _problem(None, f"expected [[links.per_link]] tables, got {_describe(value)}")
    out, seen = [], {}
    for k, entry in enumerate(value, start=1):
        if isinstance(entry, PerLinkTable):
            table = entry
        elif not isinstance(entry, Mapping):
            raise _problem(f"[{k}]", f"expected a table with link = [j, i], got "
                                     f"{_describe(entry)}")  # fmt: skip
        else:
            try:
                table = PerLinkTable(**entry)
            except ScenarioError as err:
                rest = (err.key or "").removeprefix("links.per_link[]")
                raise _problem(f"[{k}]{rest}", err.problem) from None
        for link in table.directed:
            if link in seen:
                raise _problem(f"[{k}].link", f"the link {list(link)} is already set by "
                                              f"links.per_link[{seen[link]}]")  # fmt: skip
            seen[link] = k
        out.append(table)
    return tuple(out)


_MODEL_KEYS = ("delay", "loss", "seed", "send_every", "timeout", "per_link")
"""Keys of ``[links]`` that turn the links into the modelled network (:mod:`formation_blocks.network`)."""


@_schema("links")
class LinksSettings:
    """``[links]`` -- how the vehicles exchange their xi_j (ERRATA C4).

    With ``mode = "networked"`` and none of ``delay``, ``loss``, ``seed``,
    ``send_every``, ``timeout``, ``per_link`` the links are today's (one period of delay, no
    loss; every number unchanged). Any of them makes every link a modelled
    link of ``formation_blocks.network.model`` (the network page): extra delay
    (constant or jitter), Bernoulli or Gilbert-Elliott loss, a longer period
    per link, and a receiver that holds the last value and knows its age.
    """

    mode: Literal[LINK_MODES] = _key(  # type: ignore[valid-type]
        "ideal", "ideal: (4.4) solved exactly, maximum distance converged at once (the thesis "
        "J comparison); networked: (xi, dxi) sampled every sample_period and delivered one "
        "period later, maximum distance one hop per round.")  # fmt: skip
    sample_period: Annotated[Number, Field(gt=0)] | None = _key(
        None, "networked: the link period T; any positive period (the links sample at k T "
        "whatever run.output_step and run.dt are).", unit="s",
        shown=f"{DEFAULT_SAMPLE_PERIOD:g}")  # fmt: skip
    kappa: Annotated[Number, Field(gt=0)] = _key(100.0, "Consensus gain of (4.4) (Section 5.3).",
                                                 unit="1/s")  # fmt: skip
    delay: Annotated[Any, BeforeValidator(_delay_value)] = _key(
        None, "networked: extra delay in sample periods beyond the first, constant, or drawn "
        "per packet from {uniform = [lo, hi]} (jitter).", kind="integer or table",
        shown="0")  # fmt: skip
    loss: Annotated[Any, BeforeValidator(_loss_value)] = _key(
        None, "networked: packet loss, Bernoulli probability, or bursts "
        "{gilbert_elliott = {p_gb = ..., p_bg = ...}} (per-round probabilities of entering "
        "and leaving the bad state); the receiver holds the last value.",
        kind="number or table", shown="0")  # fmt: skip
    seed: Integer | None = _key(
        None, "networked: seed of the loss and jitter draws (link m uses stream (seed, m)).",
        shown="0")  # fmt: skip
    send_every: Integer | None = _key(
        None, "networked: every link sends every send_every-th round (its period is "
        "send_every * sample_period).", shown="1")  # fmt: skip
    timeout: Integer | None = _key(
        None, "networked: rounds after which a receiver drops a silent neighbour.",
        shown="largest latency + 20")  # fmt: skip
    per_link: Annotated[Any, BeforeValidator(_per_link_value)] = _key(
        None, "networked: [[links.per_link]] tables, settings of single links "
        "(NetworkModel.per_link); see below.", kind="array of tables", shown="none")  # fmt: skip

    def __post_init__(self) -> None:
        _only_with(self, "mode", {"ideal": (), "networked": ("sample_period", *_MODEL_KEYS)})
        if self.mode == "networked":
            _fill(self, sample_period=DEFAULT_SAMPLE_PERIOD)
            try:
                object.__setattr__(self, "_model", self._network_model())
            except ParameterError as err:
                raise _problem(err.field, f"{err.value!r} {err.problem}") from None

    @property
    def modelled(self) -> bool:
        """True if any key of the modelled network is given."""
        return any(getattr(self, key) is not None for key in _MODEL_KEYS)

    def _network_model(self) -> NetworkModel | None:
        if not self.modelled:
            return None
        given = {key: getattr(self, key) for key in _MODEL_KEYS if getattr(self, key) is not None}
        given.pop("per_link", None)
        default = NetworkModel(sample_period=self.sample_period, **given)
        per_link = {}
        for entry in self.per_link or ():
            mine = {k: getattr(entry, k) for k in ("delay", "loss", "send_every")}
            settings = NetworkLinkSettings(
                delay=default.delay if mine["delay"] is None else mine["delay"],
                loss=default.loss if mine["loss"] is None else mine["loss"],
                send_every=default.send_every
                if mine["send_every"] is None
                else mine["send_every"],
            )
            per_link.update({link: settings for link in entry.directed})
        return replace(default, per_link=per_link) if per_link else default

    @property
    def network(self) -> NetworkedLinks | NetworkModel | None:
        """The links of ``formation_diagram(network=...)``, or None for ideal links.

        Returns
        -------
        NetworkedLinks, NetworkModel or None
            :class:`~formation_blocks.network.model.NetworkModel` when a key of the
            modelled network is given, else
            :class:`~formation_blocks.blocks.consensus.NetworkedLinks`.
        """
        if self.mode != "networked":
            return None
        return getattr(self, "_model", None) or NetworkedLinks(self.sample_period)


# ``[[faults]]``: one table per fault; ``kind`` chooses the table's schema.


class _FaultTable:
    """What every ``[[faults]]`` schema shares: the library fault it builds."""

    fault: ClassVar[type]

    def build(self, duration: float):
        """The fault object of :mod:`formation_blocks.network.faults`; it checks its own ranges.

        Parameters
        ----------
        duration : float
            The run's length [s] (how far random failures are drawn).

        Returns
        -------
        LinkFault, LinkAddition, RandomLinkFailures or VehicleFault
        """
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "kind"}
        if self.fault is RandomLinkFailures:
            values["horizon"] = duration
        return self.fault(**{k: v for k, v in values.items() if v is not None})


@_schema("faults[]")
class LinkFaultTable(_FaultTable):
    """``kind = "link"``: edge [i, j] carries nothing from start to end ([0, i]: i's VL link)."""

    fault: ClassVar[type] = LinkFault
    kind: Literal["link"] = _key("link", "An edge (both directions) fails.")
    edge: tuple[Integer, Integer] = _key(..., "The edge [i, j]; 0 is the virtual leader.")
    start: Number = _key(..., "Start of the outage, inside the run.", unit="s")
    end: Number | None = _key(None, "End of the outage (excluded); > start.", unit="s",
                              shown="never (permanent)")  # fmt: skip


@_schema("faults[]")
class AddLinkTable(_FaultTable):
    """``kind = "add_link"``: a new edge [i, j] carries packets from time on ([0, i]: a VL link)."""

    fault: ClassVar[type] = LinkAddition
    kind: Literal["add_link"] = _key("add_link", "An edge appears.")
    edge: tuple[Integer, Integer] = _key(..., "Two vehicles not yet joined.")
    time: Number = _key(..., "When the edge appears, inside the run.", unit="s")


@_schema("faults[]")
class RandomLinksTable(_FaultTable):
    """``kind = "random_links"``: every edge fails and recovers at random (exponential times)."""

    fault: ClassVar[type] = RandomLinkFailures
    kind: Literal["random_links"] = _key("random_links", "Random link failures.")
    mttf: Number = _key(..., "Mean time to failure of each edge.", unit="s")
    mttr: Number = _key(..., "Mean time to repair.", unit="s")
    seed: Integer = _key(0, "Seed of the up and down times (one stream per edge).")
    include_leader: Flag = _key(False, "Let the virtual-leader links fail too (no hand-over: "
                                "the vehicles behind a failed VL link are cut off until it "
                                "recovers; warns).")  # fmt: skip


@_schema("faults[]")
class VehicleFaultTable(_FaultTable):
    """``kind = "vehicle"``: the vehicle stops taking part at time and does mode."""

    fault: ClassVar[type] = VehicleFault
    kind: Literal["vehicle"] = _key("vehicle", "A vehicle fails.")
    vehicle: Integer = _key(..., "The vehicle, 1..n.")
    time: Number = _key(..., "When it fails, inside the run.", unit="s")
    mode: Literal[VEHICLE_MODES] = _key(  # type: ignore[valid-type]
        "hover", "hover: holds its position; fall: a free-fall reference to z = 0; leave: "
        "climbs away. It stops broadcasting in every mode.")  # fmt: skip


FAULT_TABLES: dict[str, type] = {
    "link": LinkFaultTable,
    "add_link": AddLinkTable,
    "random_links": RandomLinksTable,
    "vehicle": VehicleFaultTable,
}
"""``[[faults]]`` kinds and their schemas."""


def _fault_table(k: int, table: Any):
    """Entry k (from 0) of ``[[faults]]`` as its schema; errors say ``faults[k+1].key``."""
    where = f"faults[{k + 1}]"
    if not isinstance(table, Mapping):
        raise ScenarioError(where, f"expected a table with a kind, got {_describe(table)}")
    kind = table.get("kind")
    if kind not in FAULT_TABLES:
        problem = "missing key 'kind'" if kind is None else f"unknown value {_describe(kind)}"
        raise ScenarioError(f"{where}.kind", f"{problem}; choose one of {_quoted(FAULT_TABLES)}")
    try:
        return FAULT_TABLES[kind](**table)
    except ScenarioError as err:
        raise ScenarioError(err.key.replace("faults[]", where, 1), err.problem) from None


@_schema("trajectory.segments[]")
class TrajectorySegment:
    """One entry of ``trajectory.segments``: ddxi^r[component] = value on [start, end)."""

    component: Literal["x", "y", "z", "alpha", "beta", "gamma"] = _key(
        ..., "Which component of ddxi^r."
    )
    start: Annotated[Number, Field(ge=0)] = _key(..., "Start, included.", unit="s")
    end: Number = _key(..., "End, excluded; > start.", unit="s")
    value: Number = _key(..., "The acceleration on [start, end).", unit="m/s^2 or rad/s^2")

    def __post_init__(self) -> None:
        if not self.end > self.start:
            raise _problem("end", f"{self.end:g} s must be after start = {self.start:g} s")

    def as_tuple(self) -> tuple[str, float, float, float]:
        """``(component, t_start, t_end, value)`` as PiecewiseConstantTrajectory takes it.

        Returns
        -------
        tuple
        """
        return (self.component, self.start, self.end, self.value)


@_schema("trajectory")
class TrajectorySettings:
    """``[trajectory]`` -- the reference xi^r(t) (Section 5.2.3).

    Give one of ``preset`` and ``segments`` (neither: the thesis trajectory).
    Segments are ``[{component = "z", start = 0, end = 2, value = 1.5}, ...]``
    or ``[[trajectory.segments]]`` tables; those of one component must not
    overlap (they may touch). An empty array is a hover.
    """

    preset: Literal[tuple(TRAJECTORY_PRESETS)] | None = _key(  # type: ignore[valid-type]
        None, "A named trajectory: " + ", ".join(TRAJECTORY_PRESETS) + ".", shown='"thesis"'
    )
    segments: tuple[TrajectorySegment, ...] | None = _key(
        None, "Constant accelerations, integrated exactly from rest (ERRATA C10); each a "
        "table of component, start, end, value.", shown="--")  # fmt: skip

    def __post_init__(self) -> None:
        if self.preset is not None and self.segments is not None:
            raise _problem("segments", "give either trajectory.preset or segments, not both")
        if self.segments is None:
            _fill(self, preset="thesis")

    def build(self) -> Trajectory:
        """The :class:`~formation_blocks.blocks.trajectory.Trajectory` object.

        Returns
        -------
        Trajectory
        """
        if self.segments is None:
            return TRAJECTORY_PRESETS[self.preset]
        return PiecewiseConstantTrajectory([s.as_tuple() for s in self.segments])


@_schema("correction")
class CorrectionSettings:
    """``[correction]`` -- the reference controller (Section 4.4, Table 5.3).

    Besides these switches the table takes the gains and weights of
    ``ReferenceControllerParams`` (``kp``, ``kd``, ``h1`` ... ``h6``,
    ``slack_weight``; ``formation_blocks/blocks/params.py``).
    """

    enabled: Flag = _key(True, "The correction QP (4.19)-(4.38) on, or off (c_a = 0).")
    limits_velocity: Literal[LIMITS_VELOCITY_OPTIONS] = _key(  # type: ignore[valid-type]
        "point", "Velocity at which the limits (3.61)-(3.64) are evaluated (ERRATA C6)."
    )
    solver: Literal[QP_SOLVERS] = _key("daqp", "CasADi QP plugin.")  # type: ignore[valid-type]
    kind: _registered(lambda: tuple(GOVERNOR_KINDS)) = _key(  # type: ignore[valid-type]
        "thesis", "Reference controller: thesis (Section 4.4) or a governor of "
        "formation_blocks.blocks.governors.")  # fmt: skip


def _settings_table(table: str, settings: type, doc: str) -> type:
    """The scenario table of a settings dataclass, generated from its fields.

    Each field's default, description (``metadata["doc"]``), unit and range
    (``"ge"``, ``"gt"``, ``"le"``) are the dataclass's own, so they are written once:
    in the block's module. A tuple default is a fixed-length array of numbers.
    """
    annotations, namespace = {}, {"__doc__": doc, "__module__": __name__}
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


WindTable = _settings_table("wind", WindSettings, """``[wind]`` -- wind on every vehicle (optional; without it the air is still).

    The drag (3.11) acts on the air-relative velocity; the block is
    ``fb.wind_disturbance`` (the page "Add a block to Figure 4.3"). The keys are
    the fields of ``WindSettings``, with their defaults, ranges and descriptions.
    """)  # fmt: skip


# --------------------------------------------------------------------------- the file

_PARAMS: dict[str, type] = {
    "vehicle": QuadrotorParams,
    "gains": VehicleGains,
    "correction": ReferenceControllerParams,
}
"""Tables (or parts of them) that are the library's parameter dataclasses."""
_PARAM_TYPES = {
    table: create_model(
        cls.__name__,
        __config__=ConfigDict(extra="forbid", strict=True),
        **{f.name: (Number, f.default) for f in fields(cls)},
    )
    for table, cls in _PARAMS.items()
}
"""The types of those tables' keys (numbers); the dataclasses check the ranges themselves."""
_SCHEMAS: dict[str, type] = {
    "run": RunSettings,
    "formation": FormationSettings,
    "graph": GraphSettings,
    "links": LinksSettings,
    "trajectory": TrajectorySettings,
    "correction": CorrectionSettings,
    "wind": WindTable,
}

TABLES: dict[str, tuple[str, ...]] = {
    "run": tuple(f.name for f in fields(RunSettings)),
    "formation": tuple(f.name for f in fields(FormationSettings)),
    "graph": tuple(f.name for f in fields(GraphSettings)),
    "links": tuple(f.name for f in fields(LinksSettings)),
    "trajectory": tuple(f.name for f in fields(TrajectorySettings)),
    "vehicle": tuple(f.name for f in fields(QuadrotorParams)),
    "gains": tuple(f.name for f in fields(VehicleGains)),
    "correction": tuple(f.name for f in fields(CorrectionSettings))
    + tuple(f.name for f in fields(ReferenceControllerParams)),
    "wind": tuple(f.name for f in fields(WindTable)),
}
"""Every table of a scenario file and its keys, in documentation order."""


_PER_VEHICLE = ("vehicle", "gains")
"""Tables that take per-vehicle subtables: ``[vehicle.3]``, ``[gains.3]``."""
_QUAD_KEYS = frozenset(TABLES["vehicle"])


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


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A complete formation run, as a scenario file describes it.

    Build one with :func:`load_scenario` (a file or a shipped name) or
    :meth:`from_dict` (the parsed TOML). The attributes are the tables of
    the file, defaults filled in; ``run_settings`` is table ``[run]`` and
    ``controller`` holds the gains and weights of table ``[correction]``.
    Construction checks what the tables say together and builds the graph,
    shape and trajectory (whose own checks then apply), so a scenario that
    loads builds and runs.

    Attributes
    ----------
    run_settings : RunSettings
        Table ``[run]``.
    formation : FormationSettings
        With ``n`` resolved.
    graph : GraphSettings
        Table ``[graph]``.
    links : LinksSettings
        Table ``[links]``.
    trajectory : TrajectorySettings
        Table ``[trajectory]``.
    vehicle : QuadrotorParams
        Table ``[vehicle]``.
    gains : VehicleGains
        Table ``[gains]``.
    correction : CorrectionSettings
        The switches of table ``[correction]``.
    controller : ReferenceControllerParams
        The gains and weights of table ``[correction]``.
    wind : WindTable or None
        Table ``[wind]``; None without it (still air, the thesis).
    faults : tuple
        The ``[[faults]]`` tables (:data:`FAULT_TABLES`), in file order.
    source : str or None
        The file it was read from (not part of equality).

    Raises
    ------
    ScenarioError
        If the tables disagree (sizes, periods) or the library rejects the
        graph, shape or trajectory they describe.
    """

    run_settings: RunSettings = field(default_factory=RunSettings)
    formation: FormationSettings = field(default_factory=FormationSettings)
    graph: GraphSettings = field(default_factory=GraphSettings)
    links: LinksSettings = field(default_factory=LinksSettings)
    trajectory: TrajectorySettings = field(default_factory=TrajectorySettings)
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    gains: VehicleGains = field(default_factory=VehicleGains)
    correction: CorrectionSettings = field(default_factory=CorrectionSettings)
    controller: ReferenceControllerParams = field(default_factory=ReferenceControllerParams)
    wind: WindTable | None = None
    faults: tuple = ()
    vehicles: tuple = ()
    """Vehicles that differ from ``[vehicle]`` and ``[gains]``: ``((3, (("m", 0.5),)), ...)``,
    from tables ``[vehicle.3]`` and ``[gains.3]``, vehicle numbers ascending."""
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        try:
            n = self._resolve_n()
            try:
                check_swarm_size(n)
            except SwarmSizeError as err:
                raise ScenarioError("formation.n", err.problem) from None
            object.__setattr__(self, "formation", replace(self.formation, n=n))
            shape_key = {"explicit": "formation.positions", "grid": "formation.columns"}.get(
                self.formation.shape, "formation.shape"
            )
            graph_key = {"thesis": "graph.vl_links", "erdos_renyi": "graph.p"}.get(
                self.graph.kind, "graph.edges"
            )
            object.__setattr__(self, "_graph", _build(graph_key, lambda: self.graph.build(n)))
            object.__setattr__(self, "_shape", _build(shape_key, lambda: self.formation.build(n)))
            trajectory = _build("trajectory.segments", self.trajectory.build)
            object.__setattr__(self, "_trajectory", trajectory)
            wind = None if self.wind is None else _build("wind", self.wind.build)
            object.__setattr__(self, "_wind", wind)
            object.__setattr__(self, "_faults", self._build_faults())
            self._check_per_link()
            self._check_vehicles(n)
        except ScenarioError as err:
            raise err.from_source(err.source or self.source) from None

    def _build_faults(self) -> tuple:
        """The fault objects, checked by the library against the graph and the run."""
        if not self.faults:
            return ()
        if self.links.mode != "networked":
            raise ScenarioError(
                "faults", 'need links.mode = "networked": ideal links (ERRATA C4) cannot fail'
            )
        duration, built = self.run_settings.duration, []
        for k, table in enumerate(self.faults):
            try:
                built.append(table.build(duration))
            except ParameterError as err:
                raise ScenarioError(
                    f"faults[{k + 1}].{err.field}", f"{err.value!r} {err.problem}"
                ) from None
        try:
            return check_faults(built, self._graph, duration)
        except FaultError as err:
            raise ScenarioError(
                f"faults[{err.index + 1}].{err.field}", f"{err.value!r} {err.problem}"
            ) from None

    def _check_per_link(self) -> None:
        """Every ``[[links.per_link]]`` link is one the run has (an edge, a VL link, an added one)."""
        graph = self._graph
        have = {(0, i) for i in graph.leaders}
        added = [f.edge for f in self._faults if isinstance(f, LinkAddition)]
        for a, b in [*graph.edges, *added]:
            have |= {(a, b), (b, a)}
        for k, entry in enumerate(self.links.per_link or (), start=1):
            for link in entry.directed:
                if link not in have:
                    what = (f"vehicle {link[1]} has no link to the virtual leader (graph.vl_links)"
                            if link[0] == 0 else f"the graph has no edge {sorted(link)}")  # fmt: skip
                    if max(link) > self.n:
                        what = f"the formation has vehicles 1..{self.n}"
                    raise ScenarioError(f"links.per_link[{k}].link", f"{list(link)}: {what}")

    def _check_vehicles(self, n: int) -> None:
        """Each ``[vehicle.i]`` / ``[gains.i]``: i in 1..n, values the library accepts."""
        for i, values in self.vehicles:
            table = "vehicle" if any(k in _QUAD_KEYS for k, _ in values) else "gains"
            if not 1 <= i <= n:
                raise ScenarioError(
                    f"{table}.{i}", f"there is no vehicle {i}: vehicles are 1..{n}"
                )
            quad = {k: v for k, v in values if k in _QUAD_KEYS}
            gains = {k: v for k, v in values if k not in _QUAD_KEYS}
            for name, base, own in (("vehicle", self.vehicle, quad), ("gains", self.gains, gains)):
                try:
                    replace(base, **own)
                except ParameterError as err:
                    raise ScenarioError(
                        f"{name}.{i}.{err.field}", f"{err.value!r} {err.problem}"
                    ) from None

    def vehicle_params(self) -> dict[int, dict[str, float]]:
        """``{i: {name: value}}`` of the vehicles that differ (``[vehicle.i]``, ``[gains.i]``)."""
        return {i: dict(values) for i, values in self.vehicles}

    def _resolve_n(self) -> int:
        formation, graph = self.formation, self.graph
        n = formation.n
        if n is None and formation.positions is not None:
            n = len(formation.positions)
        if graph.kind == "thesis":
            if n is not None and n != THESIS_TREE.n:
                where = "formation.positions" if formation.n is None else "formation.n"
                raise ScenarioError(
                    "graph.kind",
                    f"the thesis tree has {THESIS_TREE.n} vehicles but {where} gives {n}; "
                    'use kind = "erdos_renyi" or "edges" for another number',
                )
            return THESIS_TREE.n
        if n is None and graph.kind == "edges":
            return graph.largest_vehicle
        if n is None:
            raise ScenarioError(
                "formation.n", 'required with graph.kind = "erdos_renyi": how many vehicles?'
            )
        return n

    # ------------------------------------------------------------------ reading

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], source: str | os.PathLike | None = None
    ) -> Scenario:
        """A scenario from parsed TOML (nested dicts).

        Parameters
        ----------
        data : mapping
            Table name -> table (``{"run": {"duration": 12.0}, ...}``).
        source : str or path, optional
            Where it came from, for messages; also the default ``run.name``
            (the file name without ``.toml``).

        Returns
        -------
        Scenario

        Raises
        ------
        ScenarioError
            Naming the dotted key and the problem.
        """
        source = None if source is None else str(source)
        try:
            return cls._from_dict(data, source)
        except ScenarioError as err:
            raise err.from_source(err.source or source) from None

    @classmethod
    def _from_dict(cls, data: Mapping[str, Any], source: str | None) -> Scenario:
        if not isinstance(data, Mapping):
            raise ScenarioError(None, f"a scenario is a set of tables, got {_describe(data)}")
        for name, table in data.items():
            if name == "faults":
                if not isinstance(table, list | tuple):
                    raise ScenarioError(
                        "faults", f"expected [[faults]] tables, got {_describe(table)}"
                    )
                continue
            if name not in TABLES:
                what = "unknown table" if isinstance(table, Mapping) else "unknown key"
                raise ScenarioError(str(name), f"{what}; known tables: " + ", ".join(TABLES))
            if not isinstance(table, Mapping):
                raise ScenarioError(name, f"expected a table [{name}], got {_describe(table)}")
            for key in table:
                if name in _PER_VEHICLE and _is_vehicle_table(key, table[key]):
                    continue  # [vehicle.3]: vehicle 3's own values, read below
                if key not in TABLES[name]:
                    raise ScenarioError(
                        f"{name}.{key}", "unknown key; known keys: " + ", ".join(TABLES[name])
                    )

        def table(name: str) -> dict:
            entries = dict(data.get(name, {}))
            if name in _PER_VEHICLE:
                entries = {k: v for k, v in entries.items() if not _is_vehicle_table(k, v)}
            return entries

        run = table("run")
        if "name" not in run and source is not None:
            run["name"] = Path(source).stem
        correction = table("correction")
        switches = {k: v for k, v in correction.items() if k in _fields(CorrectionSettings)}
        weights = {k: v for k, v in correction.items() if k not in switches}
        return cls(
            run_settings=RunSettings(**run),
            formation=FormationSettings(**table("formation")),
            graph=GraphSettings(**table("graph")),
            links=LinksSettings(**table("links")),
            trajectory=TrajectorySettings(**table("trajectory")),
            vehicle=_params("vehicle", table("vehicle")),
            gains=_params("gains", table("gains")),
            correction=CorrectionSettings(**switches),
            controller=_params("correction", weights),
            wind=WindTable(**table("wind")) if "wind" in data else None,
            faults=tuple(_fault_table(k, t) for k, t in enumerate(data.get("faults", ()))),
            vehicles=_vehicle_tables(data),
            source=source,
        )

    # ------------------------------------------------------------------ using

    @property
    def name(self) -> str:
        """``run.name``."""
        return self.run_settings.name

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return self.formation.n

    @property
    def communication_graph(self) -> CommunicationGraph:
        """The graph the run uses."""
        return self._graph

    @property
    def shape(self) -> np.ndarray:
        """The (n, 3) desired relative positions r_rel,i [m] (read-only)."""
        return self._shape

    @property
    def reference_trajectory(self) -> Trajectory:
        """The reference trajectory object."""
        return self._trajectory

    def formation_kwargs(self) -> dict[str, Any]:
        """Arguments of :func:`formation_blocks.formation_diagram` for this scenario.

        Returns
        -------
        dict
            ``n``, ``shape``, ``graph``, ``links``, ``correction``,
            ``trajectory``, ``quad_params``, ``gains``, ``controller``,
            ``kappa``, ``limits_velocity``, ``solver``, ``network``, and
            ``disturbances`` when the scenario has a ``[wind]`` table,
            ``faults`` when it has ``[[faults]]``.
        """
        wind = {} if self.wind is None else {"disturbances": {"wind": self._wind}}
        return wind | {
            "n": self.n,
            "shape": self._shape,
            "graph": self._graph,
            "links": self.links.mode,
            "correction": self.correction.enabled,
            "trajectory": self._trajectory,
            "quad_params": self.vehicle,
            "gains": self.gains,
            "controller": self.controller,
            "kappa": self.links.kappa,
            "limits_velocity": self.correction.limits_velocity,
            "solver": self.correction.solver,
            "network": self.links.network,
            "reference": self.correction.kind,
            **({"faults": self._faults} if self._faults else {}),
            **({"vehicle_params": self.vehicle_params()} if self.vehicles else {}),
        }

    def run_plan(self, scaled_from: tuple | None = None) -> RunPlan:
        """This scenario as a :class:`~formation_blocks.run.RunPlan`: the model and its values.

        The values that the built model may take as python-control params
        (the vehicle constants, gains and weights, ``kappa``, each r_rel,i and
        a scaled trajectory's factor) are the plan's ``params``; they are left
        out of its ``structure``, so that runs that differ only in them share
        one compiled model (a sweep's batch). Which of them the model really
        declares, and which its build fixes, the run path finds from the model
        itself. A field of a parameter class marked ``structural`` in its
        metadata is never a param.

        Parameters
        ----------
        scaled_from : (PiecewiseConstantTrajectory, float), optional
            The trajectory that this scenario's trajectory scales and the factor
            (a sweep's ``trajectory.scale`` axis). Where the trajectory reaches
            the model only through its block, the model is built from the
            unscaled trajectory with the factor as its ``trajectory_scale`` param.

        Returns
        -------
        RunPlan
        """
        tables = copy.deepcopy(self.to_dict())
        build = self.formation_kwargs()
        correction = tables.get("correction", {})
        enabled = correction.get("enabled", True)
        kind = correction.get("kind", "thesis") if enabled else "thesis"
        reads = set(build_reads(kind)) | ({"shape", "trajectory"} if self._faults else set())
        params: dict[str, Any] = {}

        def take(table: str, cls) -> None:
            entries = tables.get(table, {})
            for f in fields(cls):
                if f.name in entries and not f.metadata.get("structural"):
                    params[f.name] = float(entries.pop(f.name))

        for table in _PER_VEHICLE:  # [vehicle.3] -> vehicle3.m, a param like m
            entries = tables.get(table, {})
            for key in [k for k in entries if _is_vehicle_table(k, entries[k])]:
                for name, value in entries.pop(key).items():
                    params[f"vehicle{int(key)}.{name}"] = float(value)
        take("gains", VehicleGains)
        if "kappa" in tables.get("links", {}):
            params["kappa"] = float(tables["links"].pop("kappa"))
        if "vehicle" not in reads:
            take("vehicle", QuadrotorParams)
        take("correction", ReferenceControllerParams)
        if "shape" not in reads:
            tables["formation"] = {"n": tables.get("formation", {}).get("n")}
            for i, r in enumerate(np.asarray(self.shape, dtype=float), start=1):
                params[f"r_rel_{i}"] = r.copy()
        if scaled_from is not None and "trajectory" not in reads:
            base, factor = scaled_from
            tables["trajectory"] = {"scaled_from": _trajectory_key(base)}
            params[SCALE_PARAM] = float(factor)
            build["trajectory"] = base.with_scale_parameter()
        if not enabled:  # the QP's settings are inert without the correction
            correction.pop("solver", None)
            for name in QP_ONLY_PARAMS:
                params.pop(name, None)
        run = tables.get("run", {})
        for key in ("name", "description"):
            run.pop(key, None)
        settings = self.run_settings
        options = {
            f.name: getattr(settings, f.name)
            for f in fields(settings)
            if f.name not in ("duration", "output_step", "dt", "name", "description")
        }
        return RunPlan(
            build=build,
            params=params,
            duration=settings.duration,
            output_step=settings.output_step,
            dt=settings.dt,
            options=options,
            structure=json.dumps(tables, sort_keys=True, default=str),
        )

    def run(self, warn: bool = True) -> FormationRun:
        """Build, simulate and measure the scenario (:func:`formation_blocks.run.execute`).

        Parameters
        ----------
        warn : bool, optional
            Warn if the correction QP was infeasible at some instants.

        Returns
        -------
        FormationRun
            As :func:`formation_blocks.run.run_formation` returns it.

        Raises
        ------
        formation_blocks.engine.SimulationError
            If the simulation diverged.
        """
        graph = self._graph
        if warn and self.links.mode == "ideal" and not _is_thesis_tree(graph):
            warn_ideal_graph(stacklevel=3)
        plan = replace(
            self.run_plan(), params={}, structure=None
        )  # its own model, values built in
        result = execute([plan], warn=warn)[0]
        if isinstance(result, BaseException):
            raise result
        return result

    def with_run(self, **changes: Any) -> Scenario:
        """A copy with keys of ``[run]`` changed, e.g. ``with_run(duration=1.0)``.

        Parameters
        ----------
        **changes
            Keys of ``[run]``.

        Returns
        -------
        Scenario
        """
        return replace(self, run_settings=replace(self.run_settings, **changes))

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The scenario as TOML-ready tables, every default filled in.

        ``Scenario.from_dict(s.to_dict())`` equals ``s``.

        Returns
        -------
        dict
        """

        def plain(obj) -> dict[str, Any]:
            return {k: v for k, v in asdict(obj).items() if v is not None}

        out = {
            "run": plain(self.run_settings),
            "formation": plain(self.formation),
            "graph": plain(self.graph),
            "links": plain(self.links),
            "trajectory": plain(self.trajectory),
            "vehicle": asdict(self.vehicle),
            "gains": asdict(self.gains),
            "correction": {**asdict(self.correction), **asdict(self.controller)},
        }
        for i, values in self.vehicles:
            for k, v in values:
                out["vehicle" if k in _QUAD_KEYS else "gains"].setdefault(str(i), {})[k] = v
        if self.wind is not None:
            out["wind"] = asdict(self.wind) | {"mean": list(self.wind.mean)}
        formation, graph = out["formation"], out["graph"]
        if "positions" in formation:
            formation["positions"] = [list(r) for r in formation["positions"]]
        if "edges" in graph:
            graph["edges"] = [list(e) for e in graph["edges"]]
        graph["vl_links"] = list(graph["vl_links"])
        if "segments" in out["trajectory"]:
            out["trajectory"]["segments"] = [dict(s) for s in out["trajectory"]["segments"]]
        links = out["links"]
        if "per_link" in links:
            links["per_link"] = [
                {k: v for k, v in entry.items() if v is not None} | {"link": list(entry["link"])}
                for entry in links["per_link"]
            ]
        for table in [links, *links.get("per_link", ())]:
            if isinstance(table.get("delay"), tuple):
                table["delay"] = {"uniform": list(table["delay"])}
            if isinstance(table.get("loss"), dict):
                table["loss"] = {"gilbert_elliott": table["loss"]}
        if self.faults:
            out["faults"] = [plain(f) for f in self.faults]
            for f in out["faults"]:
                if "edge" in f:
                    f["edge"] = list(f["edge"])
        return out

    def conventions(self) -> dict[str, dict[str, Any]]:
        """The modelling choices of ``ERRATA.md`` this run uses, by name and value.

        Returns
        -------
        dict
            ``{"C6_limits_velocity": {"value": "point: ...", "limits_velocity":
            "point", ...}, ...}``: every erratum (E1-E10) and convention
            (C1-C10), their text from :mod:`formation_blocks.core.conventions`
            (the one copy), with the settings this run used, and the
            integrator.
        """
        links, graph, quad = self.links, self.graph, self.vehicle
        correction, run = self.correction, self.run_settings
        networked = {}
        if links.mode != "ideal":
            networked = {"sample_period_s": links.sample_period, **links.network.as_dict()}
            networked["delay_s"] = networked.pop("delay")
            networked.pop("sample_period")
        graph_settings: dict[str, Any] = {"n": self.n}
        if graph.kind == "erdos_renyi":
            graph_settings.update(p=graph.p, seed=graph.seed)
        trajectory = self.trajectory
        dt = run.dt if run.dt is not None else DEFAULT_DT
        return {
            **conventions_summary(
                C3=summary_entry(
                    "C3",
                    thrust_range_N=[0.0, quad.ft_max],
                    theta_max_rad=quad.theta_max,
                    phi_max_rad=quad.phi_max,
                ),
                C4=summary_entry("C4", links.mode, kappa=links.kappa, **networked),
                C6=summary_entry("C6", correction.limits_velocity),
                C7=summary_entry("C7", correction=correction.enabled, solver=correction.solver),
                C8=summary_entry(
                    "C8",
                    graph.kind,
                    **graph_settings,
                    edges=[list(e) for e in self._graph.edges],
                    vl_links=list(graph.vl_links),
                ),
                C9=summary_entry("C9", start_s=0.5, end_s=run.duration),
                C10=summary_entry(
                    "C10",
                    preset=trajectory.preset if trajectory.segments is None else None,
                    segments=None if trajectory.segments is None else len(trajectory.segments),
                    trajectory=repr(self._trajectory),
                ),
            ),
            "integrator": {
                "value": f"fixed-step RK4, dt = {dt:g} s requested, output every "
                f"{run.output_step:g} s",
                "method": "rk4",
                "dt_requested_s": dt,
                "output_step_s": run.output_step,
            },
        }


# --------------------------------------------------------------------------- reference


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
    header = ["key", "type", "default", "meaning"]
    sections = [*(("schema", t, c) for t, c in _SCHEMAS.items()),
                ("params", "vehicle", QuadrotorParams), ("params", "gains", VehicleGains)]  # fmt: skip
    for what, table, cls in sections:
        doc = (cls.__doc__ or "").strip().split("\n\n")
        title = doc[0].strip().replace("``", "`").replace(" -- ", " — ").rstrip(".")
        if what == "params":
            title = f"`[{table}]` — {cls.__doc__.strip().splitlines()[0].rstrip('.')}"
        out += [f"### {title}", ""]
        body = " ".join(" ".join(p.split()) for p in doc[1:]).replace("``", "`")
        if what == "params":
            body = f"Overrides of `{cls.__name__}` (`formation_blocks/blocks/params.py`)."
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
        if table in _PER_VEHICLE:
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


# --------------------------------------------------------------------------- files


def list_scenarios() -> list[str]:
    """Names of the example scenarios shipped with the package, sorted.

    Returns
    -------
    list of str
        File names without ``.toml``, in :data:`SCENARIO_DIR`.

    Examples
    --------
    >>> "thesis" in list_scenarios()
    True
    """
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(scenario: str | os.PathLike) -> Path:
    """The file for a path or the bare name of a shipped scenario.

    An existing file wins; otherwise a name without a folder (``thesis`` or
    ``thesis.toml``) is looked up in :data:`SCENARIO_DIR`.

    Parameters
    ----------
    scenario : str or os.PathLike
        A path, or the name of a shipped scenario (:func:`list_scenarios`).

    Returns
    -------
    Path

    Raises
    ------
    ScenarioError
        If there is no such file and no shipped scenario of that name.
    """
    path = Path(scenario).expanduser()
    if path.is_file():
        return path
    if path.parent == Path(".") and path.suffix in ("", ".toml"):
        shipped = SCENARIO_DIR / f"{path.stem}.toml"
        if shipped.is_file():
            return shipped
    if path.is_dir():
        raise ScenarioError(None, f"{str(scenario)!r} is a folder, not a scenario file")
    raise ScenarioError(
        None,
        f"no scenario file {str(scenario)!r} and no shipped scenario of that name; "
        "shipped: " + ", ".join(list_scenarios()),
    )


def load_scenario(scenario: str | os.PathLike) -> Scenario:
    """Read a scenario file (or a shipped scenario by name, e.g. ``"thesis"``).

    Parameters
    ----------
    scenario : str or path
        A TOML file, or the name of a file in :data:`SCENARIO_DIR`.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        If the file is missing, unreadable, not valid TOML, or describes a
        run that cannot be made (the message names the key).

    Examples
    --------
    >>> s = load_scenario("thesis")
    >>> s.n, s.correction.enabled, s.run_settings.duration
    (6, True, 12.0)
    """
    path = scenario_path(scenario)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(None, f"not valid TOML: {err}", source=str(path)) from None
    except UnicodeDecodeError as err:
        raise ScenarioError(None, f"not UTF-8 text: {err}", source=str(path)) from None
    except OSError as err:
        raise ScenarioError(
            None, f"cannot read: {err.strerror or err}", source=str(path)
        ) from None
    except RecursionError:  # tomllib recurses once per level of nested arrays/tables
        raise ScenarioError(
            None,
            "nested too deeply to read (arrays or tables inside each other)",
            source=str(path),
        ) from None
    try:
        return Scenario.from_dict(data, source=path)
    except RecursionError:
        raise ScenarioError(None, "nested too deeply to read", source=str(path)) from None


QP_ONLY_PARAMS = ("h1", "h2", "h3", "h4", "h5", "h6", "slack_weight")
"""Weights of the correction QP: inert in a run without the correction."""


def _trajectory_key(trajectory) -> list:
    """A piecewise-constant trajectory as exact JSON-able numbers (part of a structure)."""
    segments = [[s.component, s.t_start, s.t_end, s.value] for s in trajectory.segments]
    return [segments, trajectory.xi0.tolist(), trajectory.xi_dot0.tolist(), trajectory.duration]
