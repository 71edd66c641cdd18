"""Faults: links that fail and recover, edges that appear, vehicles that fail.

A fault list goes to ``formation_diagram(links="networked", faults=[...])``::

    LinkFault((1, 3), start=4.0, end=8.0)      edge 1-3 carries nothing in [4, 8) s
    LinkFault((0, 1), start=5.0)               the virtual-leader link of vehicle 1 is lost
    LinkAddition((2, 5), time=3.0)             a new edge 2-5 from t = 3 s
    RandomLinkFailures(mttf=5.0, mttr=1.0, seed=2)
                                               every edge fails and recovers at random
                                               (exponential up and down times)
    VehicleFault(5, time=6.0, mode="hover")    vehicle 5 stops taking part at 6 s

A failed link or a failed vehicle simply stops delivering packets
(:mod:`formation_blocks.network`): the receivers hold the last value, drop the
neighbour once its value is older than the timeout, and the maximum-distance
consensus then forgets what came only through it within diameter rounds (the
hop-indexed forgetting of (4.8)). Nothing is told to the vehicles: they find
out from the silence, as they would in flight.

A failed vehicle stops broadcasting and follows its ``mode``:
``hover`` holds the position it had at the failure; ``fall`` follows a
free-fall reference down to z = 0 (the model has no motor-failure input, so
its own controller tracks that reference within its thrust limits);
``leave`` climbs away at :data:`LEAVE_SPEED`.

:func:`reachability` lists when each vehicle loses (and regains) a path to the
virtual leader over the links that are up; :func:`fault_metrics` reports J
with and without the failed vehicles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from ._symbolic import casadi_nlsys, make_function
from .consensus import vector_signal
from .graph import CommunicationGraph

__all__ = [
    "LinkFault",
    "LinkAddition",
    "RandomLinkFailures",
    "VehicleFault",
    "VEHICLE_MODES",
    "LEAVE_SPEED",
    "check_faults",
    "link_outages",
    "union_graph",
    "reachability",
    "failure_gate",
    "fault_metrics",
    "faults_from_tables",
]

VEHICLE_MODES = ("hover", "fall", "leave")
LEAVE_SPEED = 1.0
"""Climb rate of a vehicle that leaves [m/s]."""
GRAVITY = 9.81
"""Free-fall acceleration of a falling vehicle's reference [m/s^2] (Table 5.2 g)."""
FOREVER = 1.0e9


def _time(value, key: str, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{key} = {value!r}: must be a time in s")
    value = float(value)
    if math.isnan(value) or value < 0 or (math.isinf(value) and not allow_inf):
        raise ValueError(f"{key} = {value!r}: must be a time >= 0 s")
    return value


def _edge(edge, key: str) -> tuple[int, int]:
    if (
        not isinstance(edge, Sequence)
        or len(edge) != 2
        or not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in edge)
    ):
        raise ValueError(f"{key} = {edge!r}: give two vehicle numbers, e.g. [1, 3] (0 = VL)")
    a, b = sorted(int(v) for v in edge)
    if a == b:
        raise ValueError(f"{key} = {edge!r}: an edge joins two different vehicles")
    return a, b


@dataclass(frozen=True)
class LinkFault:
    """Edge ``(i, j)`` (both directions; ``(0, i)``: the VL link of i) is down in [start, end).

    Parameters
    ----------
    edge : (int, int)
        The edge; 0 is the virtual leader.
    start, end : float
        Outage [s]; ``end`` inf (default) for a permanent failure.
    """

    edge: tuple[int, int]
    start: float
    end: float = math.inf

    def __post_init__(self):
        object.__setattr__(self, "edge", _edge(self.edge, "edge"))
        object.__setattr__(self, "start", _time(self.start, "start"))
        object.__setattr__(self, "end", _time(self.end, "end", allow_inf=True))
        if not self.end > self.start:
            raise ValueError(f"end = {self.end} must be after start = {self.start}")


@dataclass(frozen=True)
class LinkAddition:
    """A new edge ``(i, j)`` that carries packets from ``time`` on.

    Parameters
    ----------
    edge : (int, int)
        Two vehicles not yet joined.
    time : float
        When the edge appears [s].
    """

    edge: tuple[int, int]
    time: float

    def __post_init__(self):
        object.__setattr__(self, "edge", _edge(self.edge, "edge"))
        object.__setattr__(self, "time", _time(self.time, "time"))


@dataclass(frozen=True)
class RandomLinkFailures:
    """Every follower edge (and the VL links if ``include_leader``) fails and recovers.

    Up and down times are exponential with means ``mttf`` and ``mttr`` [s],
    drawn from ``seed`` (one stream per edge, in edge order) over ``horizon``.

    Parameters
    ----------
    mttf, mttr : float
        Mean time to failure and to repair [s].
    seed : int
        Seed of the up/down times.
    include_leader : bool
        Let the VL links fail too.
    horizon : float
        Up to which time failures are drawn [s] (the run's duration).
    """

    mttf: float
    mttr: float
    seed: int = 0
    include_leader: bool = False
    horizon: float = 12.0

    def __post_init__(self):
        for key in ("mttf", "mttr", "horizon"):
            value = _time(getattr(self, key), key)
            if value <= 0:
                raise ValueError(f"{key} = {value!r}: must be a positive time in s")

    def intervals(self, edges: Sequence[tuple[int, int]]) -> dict:
        """Down intervals per edge.

        Parameters
        ----------
        edges : sequence of (int, int)
            The edges, in a fixed order (stream m for the m-th).

        Returns
        -------
        dict
            ``edge -> [(start, end), ...]`` [s].
        """
        out = {}
        for m, edge in enumerate(edges):
            rng = np.random.default_rng([int(self.seed), m])
            t, down = 0.0, []
            while True:
                t += rng.exponential(self.mttf)
                if t >= self.horizon:
                    break
                repair = rng.exponential(self.mttr)
                down.append((t, min(t + repair, FOREVER)))
                t += repair
            out[edge] = down
        return out


@dataclass(frozen=True)
class VehicleFault:
    """Vehicle ``vehicle`` stops taking part at ``time`` and does ``mode``.

    Parameters
    ----------
    vehicle : int
        The vehicle number.
    time : float
        When it fails [s].
    mode : {"hover", "fall", "leave"}
        What it does then (module docstring).
    """

    vehicle: int
    time: float
    mode: str = "hover"

    def __post_init__(self):
        v = self.vehicle
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"vehicle = {v!r}: must be a vehicle number >= 1")
        object.__setattr__(self, "time", _time(self.time, "time"))
        if self.mode not in VEHICLE_MODES:
            raise ValueError(
                f"mode = {self.mode!r}: choose one of {', '.join(map(repr, VEHICLE_MODES))}"
            )


FAULT_TYPES = (LinkFault, LinkAddition, RandomLinkFailures, VehicleFault)


def check_faults(faults, graph: CommunicationGraph, duration: float | None = None) -> tuple:
    """Validate ``faults`` against the graph and the run; errors name ``faults[k].key``.

    Parameters
    ----------
    faults : sequence
        Fault objects.
    graph : CommunicationGraph
        The graph they act on.
    duration : float, optional
        The run's length [s]: fault times must lie inside it.

    Returns
    -------
    tuple
        The faults.
    """
    faults = tuple(faults or ())
    edges = set(graph.edges) | {(0, i) for i in graph.leaders}
    added = set()
    failed = set()
    for k, f in enumerate(faults):
        where = f"faults[{k}]"
        if not isinstance(f, FAULT_TYPES):
            raise ValueError(
                f"{where}: {type(f).__name__} is not a fault; use LinkFault, LinkAddition, "
                "RandomLinkFailures or VehicleFault"
            )
        times = []
        if isinstance(f, LinkFault | LinkAddition):
            a, b = f.edge
            for v in (a, b):
                if v > graph.n or (v == 0 and isinstance(f, LinkAddition)):
                    raise ValueError(
                        f"{where}.edge = {list(f.edge)}: vehicle {v} is not in the graph "
                        f"(vehicles 1..{graph.n}, 0 = the virtual leader for a LinkFault)"
                    )
            if isinstance(f, LinkFault) and f.edge not in edges | added:
                raise ValueError(
                    f"{where}.edge = {list(f.edge)}: the graph has no such edge (edges "
                    f"{sorted(edges)}); add it with a LinkAddition first"
                )
            if isinstance(f, LinkAddition):
                if f.edge in edges:
                    raise ValueError(f"{where}.edge = {list(f.edge)}: the edge exists already")
                added.add(f.edge)
                times.append(("time", f.time))
            else:
                times.append(("start", f.start))
        elif isinstance(f, VehicleFault):
            if f.vehicle > graph.n:
                raise ValueError(
                    f"{where}.vehicle = {f.vehicle}: the graph has vehicles 1..{graph.n}"
                )
            if f.vehicle in failed:
                raise ValueError(f"{where}.vehicle = {f.vehicle}: that vehicle fails twice")
            failed.add(f.vehicle)
            times.append(("time", f.time))
        if duration is not None:
            for key, t in times:
                if t >= duration:
                    raise ValueError(
                        f"{where}.{key} = {t:g} s is not inside the run (0 to {duration:g} s)"
                    )
    return faults


def union_graph(graph: CommunicationGraph, faults) -> CommunicationGraph:
    """The graph with every edge that a :class:`LinkAddition` brings.

    Parameters
    ----------
    graph : CommunicationGraph
        The graph at the start.
    faults : sequence
        Fault objects.

    Returns
    -------
    CommunicationGraph
    """
    adds = [f.edge for f in faults if isinstance(f, LinkAddition)]
    if not adds:
        return graph
    A = graph.adjacency.copy()
    for a, b in adds:
        A[a - 1, b - 1] = A[b - 1, a - 1] = 1.0
    return CommunicationGraph(A, graph.vl_links.copy())


def link_outages(graph: CommunicationGraph, faults) -> tuple[dict, set]:
    """Outage intervals per directed link (src, dst) (src 0: VL), and links absent at start.

    ``graph`` must be the :func:`union_graph`. A failed vehicle's outgoing links
    are down from its failure on.

    Parameters
    ----------
    graph : CommunicationGraph
        The union graph.
    faults : sequence
        Fault objects.

    Returns
    -------
    tuple
        ``{(src, dst): [(start, end), ...]}`` and the set of links absent at start.
    """
    directed = [(j, i) for i in range(1, graph.n + 1) for j in graph.neighbors(i)]
    directed += [(0, i) for i in graph.leaders]
    out = {d: [] for d in directed}
    absent = set()
    for f in faults:
        if isinstance(f, LinkFault):
            a, b = f.edge
            for d in ((a, b), (b, a)) if a else ((0, b),):
                out[d].append((f.start, min(f.end, FOREVER)))
        elif isinstance(f, LinkAddition):
            a, b = f.edge
            for d in ((a, b), (b, a)):
                absent.add(d)
                if f.time > 0:
                    out[d].append((0.0, f.time))
        elif isinstance(f, RandomLinkFailures):
            edges = list(graph.edges) + (
                [(0, i) for i in graph.leaders] if f.include_leader else []
            )
            for (a, b), down in f.intervals(edges).items():
                for d in ((a, b), (b, a)) if a else ((0, b),):
                    out[d].extend(down)
        elif isinstance(f, VehicleFault):
            for d in directed:
                if d[0] == f.vehicle:
                    out[d].append((f.time, FOREVER))
    return {d: _merge(v) for d, v in out.items()}, absent


def _merge(intervals):
    merged = []
    for a, b in sorted(intervals):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def _up(intervals, t: float) -> bool:
    return not any(a - 1e-9 <= t < b - 1e-9 for a, b in intervals)


def reachability(graph: CommunicationGraph, faults, duration: float) -> dict:
    """When vehicles lose and regain a path from the virtual leader.

    Parameters
    ----------
    graph : CommunicationGraph
        The union graph.
    faults : sequence
        Fault objects.
    duration : float
        The run's length [s].

    Returns
    -------
    dict
        ``events``: list of ``{"time", "vehicle", "event"}`` with event
        ``"unreachable"`` or ``"reachable"``; ``unreachable_time``: seconds
        each vehicle spent without a path (keys are vehicle numbers).
        Failed vehicles are not counted (they are in ``failed``).
    """
    outages, _ = link_outages(graph, faults)
    failed = {f.vehicle: f.time for f in faults if isinstance(f, VehicleFault)}
    times = {0.0}
    for v in outages.values():
        for a, b in v:
            times.update(t for t in (a, b) if t < duration)
    times.update(t for t in failed.values())
    times = sorted(times)
    events, reach_prev = [], set(range(1, graph.n + 1))
    lost = {i: 0.0 for i in range(1, graph.n + 1)}
    for k, t in enumerate(times):
        frontier = [d for (s, d) in outages if s == 0 and _up(outages[(s, d)], t)]
        reach = set()
        while frontier:
            i = frontier.pop()
            if i in reach or (i in failed and failed[i] <= t):
                continue
            reach.add(i)
            frontier += [
                j for j in graph.neighbors(i) if _up(outages[(i, j)], t) and j not in reach
            ]
        alive = {i for i in range(1, graph.n + 1) if not (i in failed and failed[i] <= t)}
        for i in sorted(alive):
            if i in reach_prev and i not in reach:
                events.append({"time": t, "vehicle": i, "event": "unreachable"})
            elif i not in reach_prev and i in reach and t > 0:
                events.append({"time": t, "vehicle": i, "event": "reachable"})
        t_next = times[k + 1] if k + 1 < len(times) else duration
        for i in alive - reach:
            lost[i] += max(0.0, min(t_next, duration) - t)
        reach_prev = reach | (set(range(1, graph.n + 1)) - alive)
    return {
        "events": events,
        "unreachable_time": {i: v for i, v in lost.items() if v > 0},
        "failed": dict(failed),
    }


# --------------------------------------------------------------------------
# a failed vehicle's reference


@lru_cache(maxsize=16)
def _gate_functions(mode: str):
    def update(t, x, u, p):  # remember where the vehicle is until it fails
        return ca.if_else(t < p[0] - 1e-9, u[3:6], x)

    def output(t, x, u, p):
        tf = p[0]
        failed = t >= tf - 1e-9
        since = ca.fmax(t - tf, 0)
        if mode == "hover":
            target = x
        elif mode == "leave":
            target = x + ca.vertcat(0, 0, LEAVE_SPEED * since)
        else:  # fall: free fall to the ground z = 0
            target = ca.vertcat(x[0], x[1], ca.fmax(0, x[2] - 0.5 * GRAVITY * since**2))
        return ca.if_else(failed, target, u[0:3])

    upd = make_function(f"failure_gate_{mode}_update", update, 3, 6, nparams=1)
    out = make_function(f"failure_gate_{mode}_output", output, 3, 6, nparams=1)
    return upd, out


def failure_gate(fault: VehicleFault, sample_period: float, name: str) -> ct.NonlinearIOSystem:
    """Between a vehicle's consensus and its controller: rd until the failure, then ``mode``.

    Parameters
    ----------
    fault : VehicleFault
        The failure.
    sample_period : float
        Round T [s].
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Sampled (it remembers the vehicle's position at the last round
        before the failure); inputs ``rd[0..2]``, ``r[0..2]`` (the vehicle's
        position); outputs ``r_des[0..2]``.
    """
    upd, out = _gate_functions(fault.mode)
    return casadi_nlsys(
        upd,
        out,
        param=[fault.time],
        inputs=vector_signal("rd", 3) + vector_signal("r", 3),
        outputs=vector_signal("r_des", 3),
        states=vector_signal("hold", 3),
        name=name,
        dt=sample_period,
    )


# --------------------------------------------------------------------------
# metrics that say what failed


def fault_metrics(response, info: dict, metrics: dict) -> dict:
    """J with and without the failed vehicles, and who was unreachable when.

    ``J_total`` stays the sum over every vehicle (failed ones included);
    ``J_total_excluding_failed`` leaves the failed vehicles out entirely and
    ``J_alpha_excluding_failed`` likewise.

    Parameters
    ----------
    response : control.TimeResponseData
        The run.
    info : dict
        ``diagram.info`` (graph, faults).
    metrics : dict
        The run's metrics (``J_total``, ``J_r``, ``J_alpha``).

    Returns
    -------
    dict
    """
    faults = info.get("faults") or ()
    graph = info["graph"]
    duration = float(np.asarray(response.time)[-1])
    reach = reachability(graph, faults, duration)
    failed = sorted(reach["failed"])
    keep = [i for i in range(1, graph.n + 1) if i not in failed]
    out = {
        "failed_vehicles": failed,
        "J_total_including_failed": metrics["J_total"],
        "J_total_excluding_failed": float(sum(metrics["J_r"][i - 1] for i in keep)),
        "unreachable_events": reach["events"],
        "unreachable_vehicles": sorted(
            {e["vehicle"] for e in reach["events"] if e["event"] == "unreachable"}
        ),  # fmt: skip
        "unreachable_seconds": {str(k): v for k, v in reach["unreachable_time"].items()},
    }
    if "J_alpha" in metrics:
        out["J_alpha_excluding_failed"] = [metrics["J_alpha"][i - 1] for i in keep]
    return out


# --------------------------------------------------------------------------
# scenario tables: [[faults]]

_FAULT_KEYS = {
    "link": {"kind", "edge", "start", "end"},
    "add_link": {"kind", "edge", "time"},
    "random_links": {"kind", "mttf", "mttr", "seed", "include_leader"},
    "vehicle": {"kind", "vehicle", "time", "mode"},
}


def faults_from_tables(tables, graph: CommunicationGraph, duration: float) -> tuple:
    """``[[faults]]`` tables of a scenario file -> checked fault objects.

    Each table has ``kind`` = ``"link"`` (``edge``, ``start``, ``end``),
    ``"add_link"`` (``edge``, ``time``), ``"random_links"`` (``mttf``,
    ``mttr``, ``seed``, ``include_leader``) or ``"vehicle"`` (``vehicle``,
    ``time``, ``mode``). Errors name the key, e.g. ``faults[2].vehicle``.

    Parameters
    ----------
    tables : list of dict
        The ``[[faults]]`` tables.
    graph : CommunicationGraph
        The scenario's graph.
    duration : float
        The run's length [s].

    Returns
    -------
    tuple
        Checked fault objects.
    """
    if not isinstance(tables, list | tuple):
        raise ValueError("faults: must be an array of tables ([[faults]] ...)")
    out = []
    for k, table in enumerate(tables):
        where = f"faults[{k}]"
        if not isinstance(table, dict):
            raise ValueError(f"{where}: must be a table with a kind")
        kind = table.get("kind")
        if kind not in _FAULT_KEYS:
            raise ValueError(
                f"{where}.kind = {kind!r}: choose one of {', '.join(map(repr, _FAULT_KEYS))}"
            )
        unknown = sorted(set(table) - _FAULT_KEYS[kind])
        if unknown:
            raise ValueError(
                f"{where}.{unknown[0]}: unknown key for kind {kind!r}; known keys: "
                f"{', '.join(sorted(_FAULT_KEYS[kind]))}"
            )
        args = {key: v for key, v in table.items() if key != "kind"}
        required = {"link": ("edge", "start"), "add_link": ("edge", "time"),
                    "random_links": ("mttf", "mttr"), "vehicle": ("vehicle", "time")}[kind]  # fmt: skip
        for key in required:
            if key not in args:
                raise ValueError(
                    f"{where}.{key}: missing (kind {kind!r} needs {', '.join(required)})"
                )
        cls = {"link": LinkFault, "add_link": LinkAddition, "random_links": RandomLinkFailures,
               "vehicle": VehicleFault}[kind]  # fmt: skip
        if kind == "random_links":
            args["horizon"] = float(duration)
        try:
            out.append(cls(**args))
        except ValueError as err:
            text = str(err)
            key = text.split(" ", 1)[0].split(".")[0]
            key = key if key in _FAULT_KEYS[kind] else None
            raise ValueError(f"{where}.{key}: {text}" if key else f"{where}: {text}") from None
        except TypeError as err:
            raise ValueError(f"{where}: {err}") from None
    return check_faults(out, graph, duration)
