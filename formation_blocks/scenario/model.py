"""The :class:`Scenario`: a complete run as a scenario file describes it, what its tables say
together, and :func:`load_scenario` (the format: :mod:`formation_blocks.scenario`).

Every public name of the scenario package is importable from here as well.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from formation_blocks.blocks.disturbances import DISTURBANCE_KINDS
from formation_blocks.blocks.governors import build_reads
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.blocks.ground_robot import GroundRobotParams
from formation_blocks.blocks.params import (
    ParameterError,
    QuadrotorParams,
    ReferenceControllerParams,
    VehicleGains,
)
from formation_blocks.blocks.trajectory import (
    SCALE_PARAM,
    Trajectory,
)
from formation_blocks.core.conventions import conventions_summary, summary_entry
from formation_blocks.engine.model import DEFAULT_DT
from formation_blocks.network.faults import (
    FaultError,
    LinkAddition,
    check_faults,
)
from formation_blocks.run import (
    FormationRun,
    NetworkBoundError,
    RunPlan,
    SwarmSizeError,
    _is_thesis_tree,
    check_network_size,
    check_swarm_size,
    execute,
    warn_ideal_graph,
)
from formation_blocks.scenario.disturbances import disturbance_kwargs, sync_disturbances
from formation_blocks.scenario.docs import attribute_docstrings, docs_with_reference, key_reference
from formation_blocks.scenario.errors import ScenarioError, _describe
from formation_blocks.scenario.files import SCENARIO_DIR, list_scenarios, scenario_path
from formation_blocks.scenario.schema import _fields
from formation_blocks.scenario.tables import (
    _PER_VEHICLE,
    TABLES,
    CorrectionSettings,
    FormationSettings,
    GraphSettings,
    LinksSettings,
    RunSettings,
    TrajectorySegment,
    TrajectorySettings,
    _fault_table,
)
from formation_blocks.scenario.vehicles import (
    _QUAD_KEYS,
    _ROBOT_KEYS,
    _build,
    _is_vehicle_table,
    _params,
    _robot_numbers,
    _table_of,
    _vehicle_tables,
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
    disturbances : tuple
        ``((kind, table), ...)``: the tables of the registered disturbance kinds the
        file has (``[wind]`` ...), in registration order; none: still air, the thesis.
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
    disturbances: tuple = ()
    faults: tuple = ()
    vehicles: tuple = ()
    """Vehicles that differ from ``[vehicle]`` and ``[gains]``: ``((3, (("m", 0.5),)), ...)``,
    from tables ``[vehicle.3]`` and ``[gains.3]``, vehicle numbers ascending."""
    ground_robot: GroundRobotParams = field(default_factory=GroundRobotParams)
    """Table ``[ground_robot]``: the constants of every ground robot."""
    robots: tuple = ()
    """The vehicles that are ground robots (tables ``[ground_robot.i]``), ascending."""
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
            built = {kind: _build(kind, table.build) for kind, table in self.disturbances}
            object.__setattr__(self, "_disturbances", built)
            self._check_network_size()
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
                check_network_size(duration, None, built[-1:])  # before its schedule is drawn
            except ParameterError as err:
                raise ScenarioError(
                    f"faults[{k + 1}].{err.field}", f"{err.value!r} {err.problem}"
                ) from None
            except NetworkBoundError as err:
                raise ScenarioError(f"faults[{k + 1}].{err.key}", err.problem) from None
        try:
            return check_faults(built, self._graph, duration)
        except FaultError as err:
            raise ScenarioError(
                f"faults[{err.index + 1}].{err.field}", f"{err.value!r} {err.problem}"
            ) from None

    def _check_network_size(self) -> None:
        """Link rounds and delays within the bounds of the run path, before anything is built."""
        try:
            check_network_size(self.run_settings.duration, self.links.network)
        except NetworkBoundError as err:
            key = f"links.{err.key}"
            if err.link is not None:
                for k, entry in enumerate(self.links.per_link or (), start=1):
                    if err.link in entry.directed:
                        key = f"links.per_link[{k}].delay"
            raise ScenarioError(key, err.problem) from None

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
        self._check_robots(n)
        for i, values in self.vehicles:
            table = _table_of(values[0][0]) if values else "vehicle"
            if not 1 <= i <= n:
                raise ScenarioError(
                    f"{table}.{i}", f"there is no vehicle {i}: vehicles are 1..{n}"
                )
            if i in self.robots:
                continue  # checked by _check_robots
            quad = {k: v for k, v in values if k in _QUAD_KEYS}
            gains = {k: v for k, v in values if k not in _QUAD_KEYS}
            for name, base, own in (("vehicle", self.vehicle, quad), ("gains", self.gains, gains)):
                try:
                    replace(base, **own)
                except ParameterError as err:
                    raise ScenarioError(
                        f"{name}.{i}.{err.field}", f"{err.value!r} {err.problem}"
                    ) from None

    def _check_robots(self, n: int) -> None:
        """Each ``[ground_robot.i]``: a vehicle 1..n on the frame's plane, robot keys only."""
        if not self.robots and self.ground_robot != GroundRobotParams():
            raise ScenarioError(
                "ground_robot", "sets ground-robot constants but no vehicle is a ground robot: "
                "add a table [ground_robot.i] for each robot"
            )  # fmt: skip
        own = dict(self.vehicles)
        for i in self.robots:
            where = f"ground_robot.{i}"
            if not 1 <= i <= n:
                raise ScenarioError(where, f"there is no vehicle {i}: vehicles are 1..{n}")
            other = [k for k, _ in own.get(i, ()) if k not in _ROBOT_KEYS]
            if other:
                raise ScenarioError(
                    f"{_table_of(other[0])}.{i}.{other[0]}", f"vehicle {i} is a ground robot "
                    f"([ground_robot.{i}]): give it keys of [ground_robot] only"
                )  # fmt: skip
            z = float(self._shape[i - 1][2])
            if z != 0.0:
                raise ScenarioError(
                    where, f"vehicle {i} is a ground robot but its position in the formation "
                    f"has z = {z:g} m: a robot stays in the reference frame's x-y plane"
                )  # fmt: skip
            for kind, _ in self.disturbances:
                if DISTURBANCE_KINDS[kind].quadrotors_only:
                    raise ScenarioError(
                        kind, f"vehicle {i} is a ground robot: [{kind}] acts on quadrotors only"
                    )
            try:
                replace(self.ground_robot, **dict(own.get(i, ())))
            except ParameterError as err:
                raise ScenarioError(
                    f"{where}.{err.field}", f"{err.value!r} {err.problem}"
                ) from None

    def vehicle_params(self) -> dict[int, dict[str, float]]:
        """``{i: {name: value}}`` of the vehicles that differ (``[vehicle.i]``, ``[gains.i]``,
        and every ground robot's ``[ground_robot]`` and ``[ground_robot.i]`` values)."""
        out = {i: dict(values) for i, values in self.vehicles}
        fleet = {k: v for k, v in asdict(self.ground_robot).items()
                 if v != getattr(GroundRobotParams(), k)}  # fmt: skip
        for i in self.robots:
            if fleet or i in out:
                out[i] = fleet | out.get(i, {})
        return out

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
        sync_disturbances()  # the tables of disturbance kinds registered since import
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
            disturbances=tuple(
                (kind, cls(**table(kind)))
                for kind, cls in sync_disturbances().items()
                if kind in data
            ),
            faults=tuple(_fault_table(k, t) for k, t in enumerate(data.get("faults", ()))),
            vehicles=_vehicle_tables(data),
            ground_robot=_params("ground_robot", table("ground_robot")),
            robots=_robot_numbers(data),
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

    @property
    def wind(self):
        """Table ``[wind]`` (a :data:`WindTable`), or None: still air."""
        return dict(self.disturbances).get("wind")

    def formation_kwargs(self) -> dict[str, Any]:
        """Arguments of :func:`formation_blocks.formation_diagram` for this scenario.

        Returns
        -------
        dict
            ``n``, ``shape``, ``graph``, ``links``, ``correction`` (``[correction]
            kind``, or False when ``enabled = false``), ``trajectory``,
            ``vehicle``, ``gains``, ``controller``,
            ``kappa``, ``limits_velocity``, ``solver``, ``network``, and
            ``disturbances`` when the scenario has a ``[wind]`` table,
            ``faults`` when it has ``[[faults]]``.
        """
        return disturbance_kwargs(self._disturbances) | {
            "n": self.n,
            "shape": self._shape,
            "graph": self._graph,
            "links": self.links.mode,
            "correction": self.correction.enabled and self.correction.kind,
            "trajectory": self._trajectory,
            "vehicle": self.vehicle,
            "gains": self.gains,
            "controller": self.controller,
            "kappa": self.links.kappa,
            "limits_velocity": self.correction.limits_velocity,
            "solver": self.correction.solver,
            "network": self.links.network,
            **({"faults": self._faults} if self._faults else {}),
            **({"vehicle_params": self.vehicle_params()} if self.vehicle_params() else {}),
            **(
                {"vehicle_types": dict.fromkeys(self.robots, "ground_robot")}
                if self.robots
                else {}
            ),  # fmt: skip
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
                if table == "ground_robot":
                    entries[key] = {}  # which vehicles are robots is the model's structure
        if self.robots:
            take("ground_robot", GroundRobotParams)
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
        out["ground_robot"] = asdict(self.ground_robot)
        for i in self.robots:
            out["ground_robot"][str(i)] = {}
        for i, values in self.vehicles:
            for k, v in values:
                out[_table_of(k)].setdefault(str(i), {})[k] = v
        for kind, table in self.disturbances:
            out[kind] = {
                k: list(v) if isinstance(v, tuple) else v for k, v in asdict(table).items()
            }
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
