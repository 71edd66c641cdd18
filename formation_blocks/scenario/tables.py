"""The tables of a scenario file, one frozen pydantic dataclass each (:class:`RunSettings`,
:class:`FormationSettings`, :class:`GraphSettings`, :class:`LinksSettings`,
:class:`TrajectorySettings`, :class:`CorrectionSettings`, the ``[wind]`` table and the
``[[faults]]`` kinds), and :data:`TABLES`: every table and its keys."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields, replace
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BeforeValidator,
    ConfigDict,
    Field,
    create_model,
)

from formation_blocks.blocks.consensus import NetworkedLinks
from formation_blocks.blocks.governors import GOVERNOR_KINDS
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.blocks.ground_robot import GroundRobotParams
from formation_blocks.blocks.params import (
    ParameterError,
    QuadrotorParams,
    ReferenceControllerParams,
    VehicleGains,
)
from formation_blocks.blocks.reference import LIMITS_VELOCITY_OPTIONS, QP_SOLVERS
from formation_blocks.blocks.shapes import SHAPES, as_shape
from formation_blocks.blocks.trajectory import (
    TRAJECTORY_PRESETS,
    PiecewiseConstantTrajectory,
    Trajectory,
)
from formation_blocks.engine.model import DEFAULT_DT
from formation_blocks.formation import LINK_MODES
from formation_blocks.network.faults import (
    VEHICLE_MODES,
    LinkAddition,
    LinkFault,
    RandomLinkFailures,
    VehicleFault,
)
from formation_blocks.network.model import GilbertElliott, NetworkModel
from formation_blocks.network.model import LinkSettings as NetworkLinkSettings
from formation_blocks.run import (
    OUTPUT_STEP,
    THESIS_DURATION,
    DurationError,
    check_duration,
)
from formation_blocks.scenario.errors import ScenarioError, _describe, _problem, _quoted
from formation_blocks.scenario.schema import (
    _EMPTY,
    Flag,
    Integer,
    Number,
    Row,
    Text,
    _fill,
    _key,
    _one_or_many,
    _only_with,
    _registered,
    _schema,
)

__all__ = [
    "RunSettings",
    "FormationSettings",
    "GraphSettings",
    "LinksSettings",
    "TrajectorySettings",
    "TrajectorySegment",
    "CorrectionSettings",
    "TABLES",
]

DEFAULT_SAMPLE_PERIOD = NetworkedLinks().sample_period
"""Link period of ``links.mode = "networked"`` when none is given [s]."""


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


_PARAMS: dict[str, type] = {
    "vehicle": QuadrotorParams,
    "gains": VehicleGains,
    "ground_robot": GroundRobotParams,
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
}

TABLES: dict[str, tuple[str, ...]] = {
    "run": tuple(f.name for f in fields(RunSettings)),
    "formation": tuple(f.name for f in fields(FormationSettings)),
    "graph": tuple(f.name for f in fields(GraphSettings)),
    "links": tuple(f.name for f in fields(LinksSettings)),
    "trajectory": tuple(f.name for f in fields(TrajectorySettings)),
    "vehicle": tuple(f.name for f in fields(QuadrotorParams)),
    "gains": tuple(f.name for f in fields(VehicleGains)),
    "ground_robot": tuple(f.name for f in fields(GroundRobotParams)),
    "correction": tuple(f.name for f in fields(CorrectionSettings))
    + tuple(f.name for f in fields(ReferenceControllerParams)),
}
"""Every table of a scenario file and its keys, in documentation order; the tables of
the registered disturbances (``[wind]`` ...) last
(:func:`formation_blocks.scenario.disturbances.sync_disturbances`)."""

_PER_VEHICLE = ("vehicle", "gains", "ground_robot")
"""Tables that take per-vehicle subtables: ``[vehicle.3]``, ``[gains.3]``; a
``[ground_robot.2]`` subtable (empty: the defaults) makes vehicle 2 a ground robot."""
