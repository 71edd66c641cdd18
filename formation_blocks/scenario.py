"""Scenario files: one formation run described in TOML (``formation-blocks simulate``).

A scenario file says which formation to fly and how to simulate it. Every
table and every key is optional: an empty file is the thesis Chapter 5 run
with reference correction (6 vehicles, line formation, thesis tree, trajectory
(5.5)-(5.10), 12 s, Tables 5.2-5.3, ideal links). ``docs/scenarios.md`` is the
full guide, with examples; this is the reference.

``[run]``  how long and how finely to simulate
    ``duration``     float > 0 [s], default 12 (t_sim of Section 5.2.3); a whole
                     number of ``output_step``.
    ``output_step``  float > 0 [s], default 0.01: spacing of the reported samples.
    ``dt``           float > 0 [s], optional: integrator (RK4) step, default
                     :data:`formation_blocks.engine.DEFAULT_DT`; must divide
                     ``output_step`` (ideal links) or ``links.sample_period``
                     (networked links).
    ``name``         string, default the file name without ``.toml``.
    ``description``  string, default "": one line for the summary.

``[formation]``  the desired relative positions r_rel,i (Section 5.2.2)
    ``n``            integer >= 1: number of vehicles. Optional: taken from
                     ``positions``, the thesis tree (6) or the largest vehicle in
                     ``graph.edges``; required with ``graph.kind = "erdos_renyi"``.
    ``shape``        "line" (default) | "circle" | "grid" | "explicit".
    ``s_min``, ``s_max``  line only: ends of the line on the reference y-axis
                     [m], defaults -2 and 2, (5.1)-(5.2) and ERRATA E10.
    ``radius``       circle only: circle radius [m] > 0, default 2.
    ``spacing``      grid only: row and column spacing [m] > 0, default 1.
    ``columns``      grid only: vehicles per row, 1..n, default ceil(sqrt(n)).
    ``positions``    explicit only (and required there): ``[[x, y, z], ...]`` [m],
                     row i is vehicle i; ``[x, y]`` means z = 0.

``[graph]``  who talks to whom (Section 2.1)
    ``kind``         "thesis" (default: the tree of ERRATA C8, 6 vehicles) |
                     "erdos_renyi" (the random spanning tree of Section 5.2.1) |
                     "edges" (an explicit list).
    ``seed``         erdos_renyi only: integer >= 0, default 0; the same seed
                     gives the same tree.
    ``p``            erdos_renyi only: edge probability in (0, 1], default 0.6.
    ``edges``        edges only (and required there): ``[[i, j], ...]`` or
                     ``[[i, j, weight], ...]``, undirected, vehicles numbered 1..n.
    ``vl_links``     vehicles that hear the virtual leader, ``[1, ...]``
                     (default ``[1]``); a single integer is accepted.

``[links]``  how the vehicles exchange their xi_j (ERRATA C4)
    ``mode``           "ideal" (default: (4.4) solved exactly, maximum distance
                       converged at once) | "networked" (sampled, one period of delay).
    ``sample_period``  networked only: link period T [s] > 0, default 0.01; must
                       divide ``run.output_step``.
    ``kappa``          consensus gain of (4.4) > 0, default 100.

``[trajectory]``  the reference xi^r(t) (Section 5.2.3); give one of
    ``preset``       a name in :data:`~formation_blocks.trajectory.TRAJECTORY_PRESETS`
                     ("thesis" (default), "hover", "climb_and_turn_slow").
    ``segments``     a table of constant accelerations, integrated exactly from
                     rest (ERRATA C10): ``[{component = "z", start = 0, end = 2,
                     value = 1.5}, ...]`` (or ``[[trajectory.segments]]`` tables),
                     ``component`` one of x, y, z, alpha, beta, gamma; ``start``
                     >= 0 and ``end`` > ``start`` [s], half-open [start, end);
                     ``value`` [m/s^2 or rad/s^2]. Segments of one component must
                     not overlap. An empty list is a hover.

``[vehicle]``  overrides of :class:`~formation_blocks.params.QuadrotorParams`
    (Table 5.2): ``m``, ``g``, ``k_aer_x``, ``k_aer_y``, ``k_aer_z``,
    ``theta_max``, ``phi_max``, ``ft_max``.

``[gains]``  overrides of :class:`~formation_blocks.params.VehicleGains`
    (Table 5.2): ``k1z``, ``k2z``, ``k1psi``, ``k2psi``, ``k1theta``, ``k2theta``,
    ``k1phi``, ``k2phi``, ``k1x``, ``k2x``, ``k1y``, ``k2y``.

``[correction]``  the reference controller (Section 4.4, Table 5.3)
    ``enabled``          boolean, default true: the correction QP on or off (c_a = 0).
    ``limits_velocity``  "point" (default) | "origin" | "zero": velocity at which
                         the limits are evaluated (ERRATA C6).
    ``solver``           "daqp" (default) | "qpoases" | "osqp" | "highs".
    ``kind``             "thesis" (default) | "anti_windup" | "regularized" |
                         "per_vehicle" | "mpc": the reference controller
                         (:mod:`formation_blocks.governors`, issue 12).
    ``kp``, ``kd``       PD gains of (4.16) (ERRATA E5), defaults 100 and 15; used
                         with or without correction.
    ``h1``, ``h2``, ``h3``, ``h4``, ``h5``, ``h6``  QP weights on the six corrections,
                         default 1 (Table 5.3).
    ``slack_weight``     default 1e4: L1 penalty on the limit violation accepted
                         where the QP is infeasible.

Errors
    Every mistake raises :class:`ScenarioError` naming the full dotted key and
    the problem: an unknown key (with the known ones), a wrong type, a value out
    of range, a key that belongs to another choice (``formation.radius`` with
    ``shape = "line"``), sizes that disagree, and the library's own checks
    re-raised under the key they concern. Array entries are numbered from 1, as
    vehicles are: ``formation.positions[3]`` is vehicle 3,
    ``trajectory.segments[1]`` the first segment.

Examples
--------
>>> from formation_blocks.scenario import Scenario
>>> s = Scenario.from_dict({"formation": {"shape": "circle", "radius": 3.0}})
>>> s.n, s.formation.shape, s.links.mode
(6, 'circle', 'ideal')
>>> Scenario.from_dict({"formation": {"n": "six"}})
Traceback (most recent call last):
...
formation_blocks.scenario.ScenarioError: formation.n: expected an integer, got 'six'
>>> try:
...     Scenario.from_dict({"graph": {"sed": 3}})
... except ValueError as err:
...     print(err)
graph.sed: unknown key; known keys: kind, seed, p, edges, vl_links
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .consensus import NetworkedLinks
from .engine import DEFAULT_DT
from .experiment import OUTPUT_STEP, THESIS_DURATION, FormationRun, run_formation
from .formation import LINK_MODES
from .governors import GOVERNORS
from .graph import THESIS_TREE, CommunicationGraph
from .params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from .reference_control import LIMITS_VELOCITY_OPTIONS, QP_SOLVERS
from .shapes import SHAPES, as_shape
from .trajectory import (
    COMPONENTS,
    TRAJECTORY_PRESETS,
    PiecewiseConstantTrajectory,
    Trajectory,
)

__all__ = [
    "ScenarioError",
    "Scenario",
    "RunSettings",
    "FormationSettings",
    "GraphSettings",
    "LinkSettings",
    "TrajectorySettings",
    "TrajectorySegment",
    "CorrectionSettings",
    "TABLES",
    "SCENARIO_DIR",
    "load_scenario",
    "list_scenarios",
    "scenario_path",
]

SCENARIO_DIR = Path(__file__).with_name("scenarios")
"""Folder of the example scenarios shipped with the package."""

SHAPE_KINDS = ("line", "circle", "grid", "explicit")
GRAPH_KINDS = ("thesis", "erdos_renyi", "edges")

DEFAULT_SAMPLE_PERIOD = NetworkedLinks().sample_period
"""Link period of ``links.mode = "networked"`` when none is given [s]."""

_TIME_TOL = 1e-9
"""Relative tolerance of 'is a whole multiple of' between times."""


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
        """The same error with its key below ``prefix`` (``start`` -> ``x.start``)."""
        key = f"{prefix}.{self.key}" if self.key else prefix
        return ScenarioError(key, self.problem, self.source)

    def from_source(self, source: str | None) -> ScenarioError:
        """The same error, reported for the file ``source``."""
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


# --------------------------------------------------------------------------- value checks


def _integer(value: Any, key: str, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ScenarioError(key, f"expected an integer, got {_describe(value)}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ScenarioError(key, f"must be at least {minimum}, got {value}")
    return value


def _number(
    value: Any,
    key: str,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    unit: str = "",
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ScenarioError(
            key, f"expected a number{unit and ' in ' + unit}, got {_describe(value)}"
        )
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(key, f"must be finite, got {value}")
    if positive and not value > 0:
        raise ScenarioError(key, f"must be positive, got {value:g}")
    if nonnegative and value < 0:
        raise ScenarioError(key, f"must not be negative, got {value:g}")
    return value


def _string(value: Any, key: str, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str):
        raise ScenarioError(key, f"expected a string, got {_describe(value)}")
    if choices is not None and value not in choices:
        raise ScenarioError(key, f'unknown value "{value}"; choose one of {_quoted(choices)}')
    return value


def _boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ScenarioError(key, f"expected true or false, got {_describe(value)}")
    return bool(value)


def _array(value: Any, key: str, what: str) -> tuple:
    if isinstance(value, str) or not isinstance(value, list | tuple):
        raise ScenarioError(key, f"expected an array of {what}, got {_describe(value)}")
    return tuple(value)


def _multiple(big: float, small: float) -> bool:
    """True if ``big`` is a whole number (>= 1) of ``small``."""
    ratio = big / small
    return round(ratio) >= 1 and abs(ratio - round(ratio)) <= _TIME_TOL * max(1.0, ratio)


def _only_with(obj, names: tuple[str, ...], key: str, option: str, allowed: set[str]) -> None:
    """Reject the fields ``names`` of ``obj`` that are set but do not belong to ``option``."""
    table = type(obj)._TABLE
    for name in names:
        if name not in allowed and getattr(obj, name) is not None:
            owners = [o for o, keys in type(obj)._OWNERS.items() if name in keys]
            raise ScenarioError(
                f"{table}.{name}",
                f'only used with {key} = {_quoted(owners)}; {key} is "{option}"',
            )


def _set(obj, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


# --------------------------------------------------------------------------- tables


@dataclass(frozen=True)
class RunSettings:
    """Table ``[run]``: how long and how finely to simulate.

    Raises
    ------
    ScenarioError
        If a time is not a positive number, ``duration`` is not a whole number
        of ``output_step``, ``dt`` is larger than ``output_step``, or
        ``name``/``description`` is not a string.
    """

    _TABLE = "run"

    duration: float = THESIS_DURATION
    """Simulated time [s] (thesis: 12)."""
    output_step: float = OUTPUT_STEP
    """Spacing of the reported samples [s]."""
    dt: float | None = None
    """Integrator step [s]; :data:`~formation_blocks.engine.DEFAULT_DT` when None."""
    name: str = "scenario"
    """Name of the scenario (the file name when loaded from a file)."""
    description: str = ""
    """One line saying what the scenario is for."""

    def __post_init__(self) -> None:
        duration = _number(self.duration, "run.duration", positive=True, unit="s")
        step = _number(self.output_step, "run.output_step", positive=True, unit="s")
        if step > duration:
            raise ScenarioError(
                "run.output_step", f"{step:g} s is longer than run.duration = {duration:g} s"
            )
        if not _multiple(duration, step):
            raise ScenarioError(
                "run.duration",
                f"{duration:g} s is not a whole number of output steps "
                f"(run.output_step = {step:g} s)",
            )
        _set(self, "duration", duration)
        _set(self, "output_step", step)
        if self.dt is not None:
            dt = _number(self.dt, "run.dt", positive=True, unit="s")
            if dt > step * (1 + _TIME_TOL):
                raise ScenarioError(
                    "run.dt", f"{dt:g} s is longer than run.output_step = {step:g} s"
                )
            _set(self, "dt", dt)
        _string(self.name, "run.name")
        _string(self.description, "run.description")


@dataclass(frozen=True)
class FormationSettings:
    """Table ``[formation]``: number of vehicles and the formation shape.

    The shape parameters that ``shape`` does not use must be left unset;
    the ones it uses get their defaults here (line: s_min = -2, s_max = 2;
    circle: radius = 2; grid: spacing = 1).

    Raises
    ------
    ScenarioError
        For a wrong type or range, a parameter of another shape, or
        ``shape = "explicit"`` without ``positions``.
    """

    _TABLE = "formation"
    _OWNERS = {
        "line": ("s_min", "s_max"),
        "circle": ("radius",),
        "grid": ("spacing", "columns"),
        "explicit": ("positions",),
    }

    n: int | None = None
    """Number of vehicles; None: taken from the positions or the graph."""
    shape: str = "line"
    """One of ``line``, ``circle``, ``grid``, ``explicit``."""
    s_min: float | None = None
    """Line: first vehicle's place on the reference y-axis [m] (5.2)."""
    s_max: float | None = None
    """Line: last vehicle's place on the reference y-axis [m] (5.2)."""
    radius: float | None = None
    """Circle: radius [m]."""
    spacing: float | None = None
    """Grid: distance between rows and columns [m]."""
    columns: int | None = None
    """Grid: vehicles per row; ceil(sqrt(n)) when None."""
    positions: tuple[tuple[float, float, float], ...] | None = None
    """Explicit: r_rel,i of vehicle i in row i - 1 [m]."""

    def __post_init__(self) -> None:
        if self.n is not None:
            _set(self, "n", _integer(self.n, "formation.n", minimum=1))
        shape = _string(self.shape, "formation.shape", SHAPE_KINDS)
        names = ("s_min", "s_max", "radius", "spacing", "columns", "positions")
        _only_with(self, names, "shape", shape, set(self._OWNERS[shape]))
        if shape == "line":
            s_min = -2.0 if self.s_min is None else self.s_min
            s_max = 2.0 if self.s_max is None else self.s_max
            s_min = _number(s_min, "formation.s_min", unit="m")
            s_max = _number(s_max, "formation.s_max", unit="m")
            if not s_min < s_max:
                raise ScenarioError(
                    "formation.s_max",
                    f"{s_max:g} m must be greater than formation.s_min = {s_min:g} m",
                )
            _set(self, "s_min", s_min)
            _set(self, "s_max", s_max)
        elif shape == "circle":
            radius = 2.0 if self.radius is None else self.radius
            _set(self, "radius", _number(radius, "formation.radius", positive=True, unit="m"))
        elif shape == "grid":
            spacing = 1.0 if self.spacing is None else self.spacing
            _set(self, "spacing", _number(spacing, "formation.spacing", positive=True, unit="m"))
            if self.columns is not None:
                _set(self, "columns", _integer(self.columns, "formation.columns", minimum=1))
        else:
            if self.positions is None:
                raise ScenarioError(
                    "formation.positions",
                    'required with shape = "explicit": give [[x, y, z], ...] in m, '
                    "row i for vehicle i",
                )
            _set(self, "positions", _positions(self.positions))
            if self.n is not None and self.n != len(self.positions):
                count = len(self.positions)
                raise ScenarioError(
                    "formation.positions",
                    f"{count} position{'s' * (count != 1)} but formation.n = {self.n}; "
                    "give one position per vehicle",
                )

    def build(self, n: int) -> np.ndarray:
        """The (n, 3) shape array r_rel,i [m] for ``n`` vehicles."""
        if self.shape == "explicit":
            return as_shape(self.positions, n=n)
        if self.shape == "line":
            return SHAPES["line"](n, s_min=self.s_min, s_max=self.s_max)
        if self.shape == "circle":
            return SHAPES["circle"](n, radius=self.radius)
        return SHAPES["grid"](n, spacing=self.spacing, columns=self.columns)


def _positions(value: Any) -> tuple[tuple[float, float, float], ...]:
    rows = _array(value, "formation.positions", "positions [x, y, z]")
    if not rows:
        raise ScenarioError("formation.positions", "is empty: give at least one position")
    out = []
    for k, row in enumerate(rows, start=1):
        key = f"formation.positions[{k}]"
        if isinstance(row, str) or not isinstance(row, list | tuple) or len(row) not in (2, 3):
            raise ScenarioError(key, f"expected [x, y, z] or [x, y] in m, got {_describe(row)}")
        xyz = [_number(v, key, unit="m") for v in row]
        out.append(tuple(xyz) if len(xyz) == 3 else (xyz[0], xyz[1], 0.0))
    return tuple(out)


@dataclass(frozen=True)
class GraphSettings:
    """Table ``[graph]``: the communication graph and the virtual-leader links.

    Raises
    ------
    ScenarioError
        For a wrong type or range, a key of another kind, or ``kind =
        "edges"`` without ``edges``.
    """

    _TABLE = "graph"
    _OWNERS = {"thesis": (), "erdos_renyi": ("seed", "p"), "edges": ("edges",)}

    kind: str = "thesis"
    """One of ``thesis``, ``erdos_renyi``, ``edges``."""
    seed: int | None = None
    """Erdős–Rényi: random seed (default 0)."""
    p: float | None = None
    """Erdős–Rényi: edge probability in (0, 1] (default 0.6)."""
    edges: tuple[tuple[int, int] | tuple[int, int, float], ...] | None = None
    """Edges: undirected (i, j) or (i, j, weight), 1-based."""
    vl_links: tuple[int, ...] = (1,)
    """1-based numbers of the vehicles that hear the virtual leader."""

    def __post_init__(self) -> None:
        kind = _string(self.kind, "graph.kind", GRAPH_KINDS)
        _only_with(self, ("seed", "p", "edges"), "kind", kind, set(self._OWNERS[kind]))
        if kind == "erdos_renyi":
            seed = 0 if self.seed is None else self.seed
            _set(self, "seed", _integer(seed, "graph.seed", minimum=0))
            p = 0.6 if self.p is None else self.p
            p = _number(p, "graph.p")
            if not 0 < p <= 1:
                raise ScenarioError("graph.p", f"must lie in (0, 1], got {p:g}")
            _set(self, "p", p)
        elif kind == "edges":
            if self.edges is None:
                raise ScenarioError(
                    "graph.edges", 'required with kind = "edges": give [[i, j], ...]'
                )
            _set(self, "edges", _edges(self.edges))
        vl = self.vl_links
        if isinstance(vl, int | np.integer) and not isinstance(vl, bool):
            vl = (vl,)
        vl = _array(vl, "graph.vl_links", "vehicle numbers")
        if not vl:
            raise ScenarioError(
                "graph.vl_links", "is empty: at least one vehicle must hear the virtual leader"
            )
        numbers = tuple(_integer(v, "graph.vl_links", minimum=1) for v in vl)
        twice = sorted({v for v in numbers if numbers.count(v) > 1})
        if twice:
            raise ScenarioError("graph.vl_links", f"lists vehicle {twice[0]} twice")
        _set(self, "vl_links", numbers)

    @property
    def largest_vehicle(self) -> int:
        """The largest vehicle number the table mentions (edges, VL links)."""
        mentioned = list(self.vl_links)
        for edge in self.edges or ():
            mentioned += [edge[0], edge[1]]
        return max(mentioned)

    def build(self, n: int) -> CommunicationGraph:
        """The :class:`~formation_blocks.graph.CommunicationGraph` for ``n`` vehicles."""
        if self.kind == "thesis":
            if self.vl_links == tuple(THESIS_TREE.leaders):
                return THESIS_TREE
            return CommunicationGraph.from_edges(n, THESIS_TREE.edges, vl_links=self.vl_links)
        if self.kind == "erdos_renyi":
            return CommunicationGraph.erdos_renyi_tree(
                n, p=self.p, rng=self.seed, vl_links=self.vl_links
            )
        return CommunicationGraph.from_edges(n, self.edges, vl_links=self.vl_links)


def _edges(value: Any) -> tuple:
    edges = _array(value, "graph.edges", "edges [i, j]")
    out = []
    for k, edge in enumerate(edges, start=1):
        key = f"graph.edges[{k}]"
        if isinstance(edge, str) or not isinstance(edge, list | tuple) or len(edge) not in (2, 3):
            raise ScenarioError(
                key,
                f"expected [i, j] or [i, j, weight] with vehicle numbers, got {_describe(edge)}",
            )
        i, j = (_integer(v, key, minimum=1) for v in edge[:2])
        if len(edge) == 3:
            out.append((i, j, _number(edge[2], key, positive=True)))
        else:
            out.append((i, j))
    return tuple(out)


@dataclass(frozen=True)
class LinkSettings:
    """Table ``[links]``: ideal or sampled communication, and the consensus gain.

    Raises
    ------
    ScenarioError
        For an unknown mode, a non-positive ``kappa`` or ``sample_period``,
        or a ``sample_period`` with ideal links.
    """

    _TABLE = "links"
    _OWNERS = {"ideal": (), "networked": ("sample_period",)}

    mode: str = "ideal"
    """``ideal`` or ``networked`` (ERRATA C4)."""
    sample_period: float | None = None
    """Networked: link period T [s] (default 0.01)."""
    kappa: float = 100.0
    """Consensus gain of (4.4) [1/s]."""

    def __post_init__(self) -> None:
        mode = _string(self.mode, "links.mode", LINK_MODES)
        _only_with(self, ("sample_period",), "mode", mode, set(self._OWNERS[mode]))
        if mode == "networked":
            period = DEFAULT_SAMPLE_PERIOD if self.sample_period is None else self.sample_period
            _set(
                self,
                "sample_period",
                _number(period, "links.sample_period", positive=True, unit="s"),
            )
        _set(self, "kappa", _number(self.kappa, "links.kappa", positive=True))

    @property
    def network(self) -> NetworkedLinks | None:
        """The :class:`~formation_blocks.consensus.NetworkedLinks`, or None for ideal links."""
        return NetworkedLinks(self.sample_period) if self.mode == "networked" else None


@dataclass(frozen=True)
class TrajectorySegment:
    """One row of ``trajectory.segments``: xi_ddot^r[component] = value on [start, end).

    Raises
    ------
    ScenarioError
        Keyed relative to the segment (``start``, ``value`` ...); the
        :class:`TrajectorySettings` holding it adds ``trajectory.segments[k]``.
    """

    component: str
    """One of x, y, z, alpha, beta, gamma."""
    start: float
    """Start [s], included, >= 0."""
    end: float
    """End [s], excluded, > start."""
    value: float
    """Acceleration [m/s^2] (x, y, z) or angular acceleration [rad/s^2]."""

    def __post_init__(self) -> None:
        _string(self.component, "component", COMPONENTS)
        start = _number(self.start, "start", nonnegative=True, unit="s")
        end = _number(self.end, "end", unit="s")
        if not end > start:
            raise ScenarioError("end", f"{end:g} s must be after start = {start:g} s")
        _set(self, "start", start)
        _set(self, "end", end)
        _set(self, "value", _number(self.value, "value"))

    def as_tuple(self) -> tuple[str, float, float, float]:
        """``(component, t_start, t_end, value)`` as PiecewiseConstantTrajectory takes it."""
        return (self.component, self.start, self.end, self.value)


_SEGMENT_KEYS = tuple(f.name for f in fields(TrajectorySegment))


@dataclass(frozen=True)
class TrajectorySettings:
    """Table ``[trajectory]``: a named preset or a table of segments.

    With neither, the thesis trajectory (5.5)-(5.10).

    Raises
    ------
    ScenarioError
        If both are given, the preset is unknown, or a segment is bad.
    """

    preset: str | None = None
    """Name in :data:`~formation_blocks.trajectory.TRAJECTORY_PRESETS`."""
    segments: tuple[TrajectorySegment, ...] | None = None
    """Constant-acceleration pieces, integrated from rest."""

    def __post_init__(self) -> None:
        if self.preset is not None and self.segments is not None:
            raise ScenarioError(
                "trajectory.segments", "give either trajectory.preset or segments, not both"
            )
        if self.segments is None:
            preset = "thesis" if self.preset is None else self.preset
            _set(self, "preset", _string(preset, "trajectory.preset", tuple(TRAJECTORY_PRESETS)))
            return
        rows = _array(self.segments, "trajectory.segments", "segment tables")
        segments = []
        for k, row in enumerate(rows, start=1):
            key = f"trajectory.segments[{k}]"
            try:
                if isinstance(row, TrajectorySegment):
                    segments.append(row)
                    continue
                if not isinstance(row, Mapping):
                    raise ScenarioError(
                        None,
                        "expected a table {component = ..., start = ..., end = ..., "
                        f"value = ...}}, got {_describe(row)}",
                    )
                _check_keys(row, _SEGMENT_KEYS, None)
                missing = [name for name in _SEGMENT_KEYS if name not in row]
                if missing:
                    raise ScenarioError(
                        None,
                        f"missing key {missing[0]!r}; a segment needs " + ", ".join(_SEGMENT_KEYS),
                    )
                segments.append(TrajectorySegment(**row))
            except ScenarioError as err:
                raise err.within(key) from None
        _set(self, "segments", tuple(segments))

    def build(self) -> Trajectory:
        """The :class:`~formation_blocks.trajectory.Trajectory` object."""
        if self.segments is None:
            return TRAJECTORY_PRESETS[self.preset]
        return PiecewiseConstantTrajectory([s.as_tuple() for s in self.segments])


@dataclass(frozen=True)
class CorrectionSettings:
    """Table ``[correction]`` (the QP switches; its weights are
    :class:`~formation_blocks.params.ReferenceControllerParams`)."""

    enabled: bool = True
    """Reference correction QP on (True) or off (c_a = 0)."""
    limits_velocity: str = "point"
    """Velocity for the limits (3.61)-(3.64): ``point``, ``origin`` or ``zero`` (ERRATA C6)."""
    solver: str = "daqp"
    """CasADi QP plugin."""
    kind: str = "thesis"
    """Reference controller: ``thesis`` or a governor of :data:`~formation_blocks.governors.GOVERNORS`."""

    def __post_init__(self) -> None:
        _set(self, "enabled", _boolean(self.enabled, "correction.enabled"))
        _string(self.limits_velocity, "correction.limits_velocity", LIMITS_VELOCITY_OPTIONS)
        _string(self.solver, "correction.solver", QP_SOLVERS)
        _string(self.kind, "correction.kind", GOVERNORS)


# --------------------------------------------------------------------------- the file

_PARAM_TABLES: dict[str, type] = {
    "vehicle": QuadrotorParams,
    "gains": VehicleGains,
}
_CORRECTION_SWITCHES = tuple(f.name for f in fields(CorrectionSettings))
_CONTROLLER_KEYS = tuple(f.name for f in fields(ReferenceControllerParams))

TABLES: dict[str, tuple[str, ...]] = {
    "run": tuple(f.name for f in fields(RunSettings)),
    "formation": tuple(f.name for f in fields(FormationSettings)),
    "graph": tuple(f.name for f in fields(GraphSettings)),
    "links": tuple(f.name for f in fields(LinkSettings)),
    "trajectory": tuple(f.name for f in fields(TrajectorySettings)),
    "vehicle": tuple(f.name for f in fields(QuadrotorParams)),
    "gains": tuple(f.name for f in fields(VehicleGains)),
    "correction": _CORRECTION_SWITCHES + _CONTROLLER_KEYS,
}
"""Every table of a scenario file and its keys, in documentation order."""


def _check_keys(table: Mapping, known: tuple[str, ...], prefix: str | None) -> None:
    for key in table:
        if key not in known:
            name = f"{prefix}.{key}" if prefix else str(key)
            raise ScenarioError(name, "unknown key; known keys: " + ", ".join(known))


def _library_error(err: ValueError, table: str, cls: type) -> ScenarioError:
    """``QuadrotorParams.m = -1: must be positive`` -> ``vehicle.m: -1 must be positive``."""
    message = str(err)
    match = re.match(rf"{cls.__name__}\.(\w+) = (.*?): (.*)", message, re.S)
    if match:
        name, value, problem = match.groups()
        return ScenarioError(f"{table}.{name}", f"{value} {problem}")
    return ScenarioError(table, message)


def _params(cls: type, table: str, values: Mapping) -> Any:
    """A Table 5.2/5.3 dataclass with the overrides of ``[table]``, type-checked first."""
    for name, value in values.items():
        _number(value, f"{table}.{name}")
    try:
        return cls(**values)
    except ValueError as err:
        raise _library_error(err, table, cls) from None


def _build(key: str, make: Callable[[], Any]) -> Any:
    """Call a library constructor; its ValueError becomes a ScenarioError under ``key``."""
    try:
        return make()
    except ScenarioError:
        raise
    except ValueError as err:
        raise ScenarioError(key, str(err)) from None


@dataclass(frozen=True)
class Scenario:
    """A complete formation run, as a scenario file describes it.

    Build one with :func:`load_scenario` (a file or a shipped name) or
    :meth:`from_dict` (the parsed TOML). The attributes are the tables of
    the file, defaults filled in; ``run_settings`` is table ``[run]`` and
    ``controller`` holds the gains and weights of table ``[correction]``.
    Construction checks everything a run needs, so a scenario that loads
    builds and runs.

    Attributes
    ----------
    run_settings : RunSettings
    formation : FormationSettings
        With ``n`` resolved.
    graph : GraphSettings
    links : LinkSettings
    trajectory : TrajectorySettings
    vehicle : QuadrotorParams
    gains : VehicleGains
    correction : CorrectionSettings
    controller : ReferenceControllerParams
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
    links: LinkSettings = field(default_factory=LinkSettings)
    trajectory: TrajectorySettings = field(default_factory=TrajectorySettings)
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    gains: VehicleGains = field(default_factory=VehicleGains)
    correction: CorrectionSettings = field(default_factory=CorrectionSettings)
    controller: ReferenceControllerParams = field(default_factory=ReferenceControllerParams)
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        try:
            n = self._resolve_n()
            _check_swarm_size(n)
            _set(self, "formation", replace(self.formation, n=n))
            self._check_periods()
            shape_key = "formation.positions" if self.formation.positions else "formation.shape"
            graph_key = {"thesis": "graph.vl_links", "erdos_renyi": "graph.p"}.get(
                self.graph.kind, "graph.edges"
            )
            _set(self, "_graph", _build(graph_key, lambda: self.graph.build(n)))
            _set(self, "_shape", _build(shape_key, lambda: self.formation.build(n)))
            _set(self, "_trajectory", _build("trajectory.segments", self.trajectory.build))
        except ScenarioError as err:
            raise err.from_source(err.source or self.source) from None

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
            n = THESIS_TREE.n
        elif n is None and graph.kind == "edges":
            n = graph.largest_vehicle
        elif n is None:
            raise ScenarioError(
                "formation.n",
                'required with graph.kind = "erdos_renyi": how many vehicles?',
            )
        if formation.columns is not None and formation.columns > n:
            raise ScenarioError(
                "formation.columns", f"{formation.columns} is more than the n = {n} vehicles"
            )
        too_big = [v for v in graph.vl_links if v > n]
        if too_big:
            raise ScenarioError(
                "graph.vl_links", f"names vehicle {too_big[0]} but vehicles are numbered 1..{n}"
            )
        for k, edge in enumerate(graph.edges or (), start=1):
            for v in edge[:2]:
                if v > n:
                    raise ScenarioError(
                        f"graph.edges[{k}]",
                        f"names vehicle {v} but the formation has n = {n} "
                        f"vehicle{'s' * (n != 1)} (1..{n})",
                    )
        return n

    def _check_periods(self) -> None:
        run, links = self.run_settings, self.links
        if links.mode == "networked":
            if not _multiple(run.output_step, links.sample_period):
                raise ScenarioError(
                    "links.sample_period",
                    f"{links.sample_period:g} s does not divide run.output_step = "
                    f"{run.output_step:g} s: the output step must be a whole number of "
                    "link periods",
                )
            if run.dt is not None and not _multiple(links.sample_period, run.dt):
                raise ScenarioError(
                    "run.dt",
                    f"{run.dt:g} s does not divide links.sample_period = "
                    f"{links.sample_period:g} s",
                )
        elif run.dt is not None and not _multiple(run.output_step, run.dt):
            raise ScenarioError(
                "run.dt",
                f"{run.dt:g} s does not divide run.output_step = {run.output_step:g} s",
            )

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
            if name not in TABLES:
                what = "unknown table" if isinstance(table, Mapping) else "unknown key"
                raise ScenarioError(str(name), f"{what}; known tables: " + ", ".join(TABLES))
            if not isinstance(table, Mapping):
                raise ScenarioError(name, f"expected a table [{name}], got {_describe(table)}")
            _check_keys(table, TABLES[name], name)

        def table(name: str) -> dict:
            return dict(data.get(name, {}))

        run = table("run")
        if "name" not in run and source is not None:
            run["name"] = Path(source).stem
        correction = table("correction")
        switches = {k: v for k, v in correction.items() if k in _CORRECTION_SWITCHES}
        weights = {k: v for k, v in correction.items() if k in _CONTROLLER_KEYS}
        return cls(
            run_settings=RunSettings(**run),
            formation=FormationSettings(**table("formation")),
            graph=GraphSettings(**table("graph")),
            links=LinkSettings(**table("links")),
            trajectory=TrajectorySettings(**table("trajectory")),
            vehicle=_params(QuadrotorParams, "vehicle", table("vehicle")),
            gains=_params(VehicleGains, "gains", table("gains")),
            correction=CorrectionSettings(**switches),
            controller=_params(ReferenceControllerParams, "correction", weights),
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
            ``kappa``, ``limits_velocity``, ``solver``, ``network``.
        """
        return {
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
        }

    def run(self, warn: bool = True) -> FormationRun:
        """Build, simulate and measure the scenario.

        Parameters
        ----------
        warn : bool, optional
            Warn if the correction QP was infeasible at some instants.

        Returns
        -------
        FormationRun
            As :func:`formation_blocks.experiment.run_formation` returns it.

        Raises
        ------
        formation_blocks.engine.SimulationError
            If the simulation diverged.
        """
        run = self.run_settings
        return run_formation(
            duration=run.duration,
            output_step=run.output_step,
            dt=run.dt,
            warn=warn,
            **self.formation_kwargs(),
        )

    def with_run(self, **changes: Any) -> Scenario:
        """A copy with keys of ``[run]`` changed, e.g. ``with_run(duration=1.0)``."""
        return replace(self, run_settings=replace(self.run_settings, **changes))

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The scenario as TOML-ready tables, every default filled in.

        ``Scenario.from_dict(s.to_dict())`` equals ``s``.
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
        formation, graph = out["formation"], out["graph"]
        if "positions" in formation:
            formation["positions"] = [list(r) for r in formation["positions"]]
        if "edges" in graph:
            graph["edges"] = [list(e) for e in graph["edges"]]
        graph["vl_links"] = list(graph["vl_links"])
        if "segments" in out["trajectory"]:
            out["trajectory"]["segments"] = [dict(s) for s in out["trajectory"]["segments"]]
        return out

    def conventions(self) -> dict[str, dict[str, Any]]:
        """The modelling choices of ``ERRATA.md`` this run uses, by name and value.

        Returns
        -------
        dict
            ``{"C6_limits_velocity": {"value": "point: ...", "limits_velocity":
            "point"}, ...}``: the errata that change the model (E1-E7), every
            convention (C1-C10) and the integrator. Each entry has a
            ``value`` sentence; some add the settings behind it. The names
            are those of the Chapter 5 study's summary.
        """
        links, graph, quad = self.links, self.graph, self.vehicle
        correction, run = self.correction, self.run_settings
        if links.mode == "ideal":
            links_entry = {
                "value": "ideal: (4.4) solved exactly, maximum distance converged at once",
                "links": "ideal",
                "kappa": links.kappa,
            }
        else:
            links_entry = {
                "value": f"networked: xi_j and dxi_j sampled every {links.sample_period:g} s "
                "and delivered one period later; maximum distance one hop per round",
                "links": "networked",
                "kappa": links.kappa,
                "sample_period_s": links.sample_period,
                "delay_s": links.network.delay,
            }
        if graph.kind == "thesis":
            graph_text = "the thesis tree (edges 1-2, 1-3, 3-4, 4-5, 2-6)"
        elif graph.kind == "erdos_renyi":
            graph_text = (
                f"Erdős–Rényi spanning tree, n = {self.n}, p = {graph.p:g}, seed = {graph.seed}"
            )
        else:
            graph_text = "explicit edge list"
        leaders = ", ".join(str(v) for v in graph.vl_links)
        limits = {
            "point": "each extreme point's velocity dr_c + omega x d",
            "origin": "the reference origin's velocity dr_c",
            "zero": "zero velocity (the constant limits of Table 5.1)",
        }[correction.limits_velocity]
        trajectory = self.trajectory
        trajectory_text = (
            f'preset "{trajectory.preset}"'
            if trajectory.segments is None
            else f"{len(trajectory.segments)} segments"
        )
        qp = (
            "QP solved at every evaluation of the reference controller (continuous time)"
            if correction.enabled
            else "correction off: no QP, c_a = 0"
        )
        dt = run.dt if run.dt is not None else DEFAULT_DT
        return {
            "E1_rotation_order": {
                "value": "W R_B = Rz(psi) Ry(theta) Rx(phi); W R_R = Rz(gamma) Ry(beta) Rx(alpha)"
            },
            "E2_roll_pd": {"value": "u2 = k1phi e_phi - k2phi dphi (3.59)"},
            "E3_y_law": {"value": "phi_des = -(k1y e_y - k2y dy) (3.60), clipped to +-phi_max"},
            "E5_reference_pd": {
                "value": "u^r = ddxi^r + kd (dxi^r - dxi_c) + kp (xi^r - xi_c) (4.16)"
            },
            "E6_G_matrix": {"value": "G(d) = -[d]x W R_E, derived symbolically from (4.10)"},
            "E7_qp_lower_bound": {"value": "lower corridor bound -a_quadneg in (4.38)"},
            "C1_initial_state": {
                "value": "vehicles at rest, level, at r_rel,i; xi_i(0) = 0; "
                "xi_contr(0) = dxi_contr(0) = 0"
            },
            "C2_feed_forward": {
                "value": "off: position loops (3.51), (3.60) use the position error and the "
                "vehicle's own velocity only",
                "feed_forward": False,
            },
            "C3_thrust_and_tilt_clipping": {
                "value": f"u1 clipped to [0, {quad.ft_max:g} N] after (3.35); theta_des to "
                f"+-{quad.theta_max:g} rad, phi_des to +-{quad.phi_max:g} rad",
                "thrust_range_N": [0.0, quad.ft_max],
                "theta_max_rad": quad.theta_max,
                "phi_max_rad": quad.phi_max,
            },
            "C4_links": links_entry,
            "C5_zeta_offsets": {
                "value": "world-frame desired offsets p_i = W R_R(delta_i) r_rel,i; "
                "zeta_i(0) = [p_i; p_i]"
            },
            "C6_limits_velocity": {
                "value": f"{correction.limits_velocity}: {limits}",
                "limits_velocity": correction.limits_velocity,
            },
            "C7_qp_timing": {"value": qp, "solver": correction.solver},
            "C8_graph": {
                "value": f"{graph_text}; VL linked to {leaders}",
                "edges": [list(e) for e in self._graph.edges],
                "vl_links": list(graph.vl_links),
            },
            "C9_performance": {
                "value": f"J_ri = integral from 0.5 s to {run.duration:g} s of "
                "||r_i^d - r_i||_1 dt; J_total = sum J_ri",
                "start_s": 0.5,
                "end_s": run.duration,
            },
            "C10_trajectory": {
                "value": f"{trajectory_text}: piecewise-constant xi_ddot^r, integrated exactly",
                "trajectory": repr(self._trajectory),
            },
            "integrator": {
                "value": f"fixed-step RK4, dt = {dt:g} s requested, output every "
                f"{run.output_step:g} s",
                "method": "rk4",
                "dt_requested_s": dt,
                "output_step_s": run.output_step,
            },
        }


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


MAX_VEHICLES = 5000
"""Largest swarm a scenario may ask for (n = 1000 runs in ~650 MiB; see docs/benchmarks.md)."""


def _check_swarm_size(n) -> None:
    """Refuse, before anything is built, a swarm too large to build on a workstation."""
    if isinstance(n, int) and n > MAX_VEHICLES:
        states = 20 * n  # 12 vehicle + 8 consensus states per vehicle (n = 6: 120)
        gib = 0.5 * n / 1024  # measured: about 0.5 MiB of peak memory per vehicle at n = 1000
        raise ScenarioError(
            "formation.n",
            f"n = {n} vehicles would be a model of about {states:,} states needing about "
            f"{gib:,.0f} GiB to build; at most {MAX_VEHICLES} vehicles are supported",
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
