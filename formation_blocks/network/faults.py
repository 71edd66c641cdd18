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
(:mod:`formation_blocks.network.model`): the receivers hold the last value, drop the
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
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.consensus import vector_signal
from formation_blocks.blocks.graph import CommunicationGraph
from formation_blocks.core.block import casadi_nlsys, make_function
from formation_blocks.core.params import ParameterError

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
    "leader_handover",
    "VirtualLeaderLinkWarning",
    "zeta_select",
    "fault_metrics",
    "FaultError",
]

VEHICLE_MODES = ("hover", "fall", "leave")
LEAVE_SPEED = 1.0
"""Climb rate of a vehicle that leaves [m/s]."""
GRAVITY = 9.81
"""Free-fall acceleration of a falling vehicle's reference [m/s^2] (Table 5.2 g)."""
FOREVER = 1.0e9


class FaultError(ParameterError):
    """Entry ``index`` of a fault list does not fit the graph or the run.

    Parameters
    ----------
    index : int
        Position of the fault in the list (from 0, as Python counts).
    field : str
        The fault's field (``"vehicle"``, ``"edge"``, ``"start"``, ...).
    value : object
        The value given.
    problem : str
        What is wrong with it.
    """

    def __init__(self, index: int, field: str, value, problem: str):
        self.index = index
        super().__init__(f"faults[{index}]", field, value, problem)


def _time(value, cls: str, key: str, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ParameterError(cls, key, value, "must be a time in s")
    value = float(value)
    if math.isnan(value) or value < 0 or (math.isinf(value) and not allow_inf):
        raise ParameterError(cls, key, value, "must be a time >= 0 s")
    return value


def _edge(edge, cls: str) -> tuple[int, int]:
    if (
        not isinstance(edge, Sequence)
        or len(edge) != 2
        or not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in edge)
    ):
        raise ParameterError(cls, "edge", edge, "give two vehicle numbers, e.g. [1, 3] (0 = VL)")
    a, b = sorted(int(v) for v in edge)
    if a == b:
        raise ParameterError(cls, "edge", edge, "must join two different vehicles")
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
        object.__setattr__(self, "edge", _edge(self.edge, "LinkFault"))
        object.__setattr__(self, "start", _time(self.start, "LinkFault", "start"))
        object.__setattr__(self, "end", _time(self.end, "LinkFault", "end", allow_inf=True))
        if not self.end > self.start:
            raise ParameterError(
                "LinkFault", "end", self.end, f"must be after start = {self.start:g} s"
            )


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
        object.__setattr__(self, "edge", _edge(self.edge, "LinkAddition"))
        object.__setattr__(self, "time", _time(self.time, "LinkAddition", "time"))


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
            value = _time(getattr(self, key), "RandomLinkFailures", key)
            if value <= 0:
                raise ParameterError("RandomLinkFailures", key, value, "must be a positive time")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ParameterError("RandomLinkFailures", "seed", self.seed, "must be an integer")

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
            raise ParameterError("VehicleFault", "vehicle", v, "must be a vehicle number >= 1")
        object.__setattr__(self, "time", _time(self.time, "VehicleFault", "time"))
        if self.mode not in VEHICLE_MODES:
            raise ParameterError(
                "VehicleFault",
                "mode",
                self.mode,
                f"choose one of {', '.join(map(repr, VEHICLE_MODES))}",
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
        if not isinstance(f, FAULT_TYPES):
            raise FaultError(
                k, "kind", type(f).__name__,
                "is not a fault; use LinkFault, LinkAddition, RandomLinkFailures or VehicleFault",
            )  # fmt: skip
        times = []
        if isinstance(f, LinkFault | LinkAddition):
            edge = list(f.edge)
            for v in f.edge:
                if v > graph.n:
                    raise FaultError(
                        k, "edge", edge, f"names vehicle {v}, which is not in the graph (vehicles "
                        f"1..{graph.n}, 0 = the virtual leader)",
                    )  # fmt: skip
            if isinstance(f, LinkFault) and f.edge not in edges | added:
                raise FaultError(
                    k, "edge", edge, f"is not an edge of the graph (edges {sorted(edges)}); "
                    "add it with a LinkAddition first",
                )  # fmt: skip
            if isinstance(f, LinkAddition):
                if f.edge in edges:
                    raise FaultError(k, "edge", edge, "exists already")
                added.add(f.edge)
                times.append(("time", f.time))
            else:
                times.append(("start", f.start))
        elif isinstance(f, VehicleFault):
            if f.vehicle > graph.n:
                raise FaultError(
                    k, "vehicle", f.vehicle, f"is not in the graph (vehicles 1..{graph.n})"
                )
            if f.vehicle in failed:
                raise FaultError(
                    k, "vehicle", f.vehicle, "fails twice: give one fault per vehicle"
                )
            failed.add(f.vehicle)
            times.append(("time", f.time))
        if duration is not None:
            for key, t in times:
                if t >= duration:
                    raise FaultError(k, key, t, f"is not inside the run (0 to {duration:g} s)")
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
    A = graph.sparse_adjacency.tolil()  # sparse: no n x n array for a swarm
    vl = graph.vl_links.copy()
    for a, b in adds:
        if a == 0:  # a new virtual-leader link of b
            vl[b - 1] = 1.0
        else:
            A[a - 1, b - 1] = A[b - 1, a - 1] = 1.0
    return CommunicationGraph(A.tocsr(), vl)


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
            for d in ((a, b), (b, a)) if a else ((0, b),):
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
# the vehicle linked to the virtual leader


class VirtualLeaderLinkWarning(UserWarning):
    """Random failures of the virtual-leader links, which the VL does not hand over."""


def leader_handover(graph: CommunicationGraph, faults, detection: float) -> tuple:
    """The virtual-leader link passes on when the last vehicle that hears the VL fails.

    The virtual leader (the reference controller) finds out from the silence,
    like any receiver, ``detection`` seconds after the failure; it then links
    to the surviving vehicle nearest (in hops) to the failed one, lowest
    number first. No hand-over while another vehicle linked to the VL is
    alive: the VL goes on with that one.

    The hand-over is decided here, when the model is built, from the fault
    schedule; it answers vehicle failures only. A VL *link* that is down
    (``LinkFault((0, i), ...)`` or ``RandomLinkFailures(include_leader=True)``)
    is not handed over: the vehicles behind it are cut off until it recovers.
    For random VL-link failures, where that is easy to overlook, this warns
    (:class:`VirtualLeaderLinkWarning`).

    Parameters
    ----------
    graph : CommunicationGraph
        The union graph (:func:`union_graph`).
    faults : sequence
        Checked fault objects.
    detection : float
        Seconds from the failure to the hand-over (the links' timeout).

    Returns
    -------
    tuple of LinkAddition
        One ``LinkAddition((0, s), t)`` per hand-over, in time order.
    """
    failed = {f.vehicle: f.time for f in faults if isinstance(f, VehicleFault)}
    linked = list(graph.leaders)
    if any(isinstance(f, RandomLinkFailures) and f.include_leader for f in faults):
        warnings.warn(
            "random_links with include_leader = true: the virtual leader hands its link over "
            "only when a vehicle fails, not when a VL link fails at random; while the VL "
            f"link{'s' if len(linked) > 1 else ''} to vehicle{'s' if len(linked) > 1 else ''} "
            f"{', '.join(map(str, linked))} {'are' if len(linked) > 1 else 'is'} down, the "
            "vehicles behind it are cut off from the reference until it recovers (see "
            "unreachable_events). Give the graph more VL links (graph.vl_links) to keep them "
            "reachable.",
            VirtualLeaderLinkWarning,
            stacklevel=3,
        )
    out = []
    for lost, t in sorted(failed.items(), key=lambda kv: (kv[1], kv[0])):
        if lost not in linked:
            continue

        def alive(v, t=t):
            return not (v in failed and failed[v] <= t)

        if any(alive(v) for v in linked if v != lost):
            continue
        seen, frontier, successor = {lost}, [lost], None
        while frontier and successor is None:  # breadth first, ring by ring
            ring = sorted({j for i in frontier for j in graph.neighbors(i)} - seen)
            seen.update(ring)
            successor = next((j for j in ring if alive(j)), None)
            frontier = ring
        if successor is not None:
            linked.append(successor)
            out.append(LinkAddition((0, successor), t + detection))
    return tuple(out)


def _zeta_select_functions(count: int):
    def active(t, p, k):  # VL link of candidate k present, and the vehicle alive
        return ca.logic_and(t >= p[2 * k] - 1e-9, t < p[2 * k + 1] - 1e-9)

    def pick(t, x, u, p):
        value = x  # nobody linked to the VL is left: hold the last zeta received
        for k in reversed(range(count)):
            value = ca.if_else(active(t, p, k), u[6 * k : 6 * k + 6], value)
        return value

    upd = make_function(f"zeta_select{count}_update", pick, 6, 6 * count, nparams=2 * count)
    out = make_function(f"zeta_select{count}_output", pick, 6, 6 * count, nparams=2 * count)
    return upd, out


def zeta_select(windows: Sequence[tuple[float, float]], sample_period: float, name: str):
    """The zeta the reference controller reads: from the first VL-linked vehicle still there.

    Candidate k (a vehicle linked to the VL, in order) counts on
    ``[windows[k][0], windows[k][1])``: from when its VL link exists until it
    fails. With none left the block holds the last zeta it passed on.

    Parameters
    ----------
    windows : sequence of (float, float)
        Per candidate, (start, end) [s].
    sample_period : float
        Round T [s].
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Sampled; inputs ``zeta{k}[0..5]`` per candidate, output ``zeta[0..5]``.
    """
    count = len(windows)
    upd, out = _zeta_select_functions(count)
    return casadi_nlsys(
        upd,
        out,
        param=[float(min(v, FOREVER)) for w in windows for v in w],
        inputs=[label for k in range(count) for label in vector_signal(f"zeta{k}", 6)],
        outputs=vector_signal("zeta", 6),
        states=vector_signal("held", 6),
        name=name,
        dt=sample_period,
    )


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
    ``J_alpha_excluding_failed`` likewise. ``vehicle_failed`` (1 or 0) and
    ``unreachable_s`` (seconds cut off from the virtual leader) are per vehicle.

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
        # undefined, not 0, when every vehicle failed
        "J_total_excluding_failed": float(sum(metrics["J_r"][i - 1] for i in keep))
        if keep
        else math.nan,
        "unreachable_events": reach["events"],
        "unreachable_vehicles": sorted(
            {e["vehicle"] for e in reach["events"] if e["event"] == "unreachable"}
        ),  # fmt: skip
        "unreachable_seconds": {str(k): v for k, v in reach["unreachable_time"].items()},
        # the same per vehicle, as numbers (one column per vehicle in a sweep's store)
        "vehicle_failed": [float(i in failed) for i in range(1, graph.n + 1)],
        "unreachable_s": [
            float(reach["unreachable_time"].get(i, 0.0)) for i in range(1, graph.n + 1)
        ],
    }
    if "J_alpha" in metrics:
        out["J_alpha_excluding_failed"] = [metrics["J_alpha"][i - 1] for i in keep]
    return out
