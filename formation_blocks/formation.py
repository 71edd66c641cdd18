"""The formation control framework of Figure 4.3, wired in one function.

::

    [reference_trajectory] --xi_r,dxi_r,ddxi_r--> [reference_controller] --xi_c,dxi_c--+
                                                        ^                              |
                                        d_max,d_min (zeta)                             v
                                                        |                        [links]  ideal: (4.4) solved jointly
                                             [max_distance ...]                        |  networked: link1..n, leader_link
                                                        ^                              v
                                                   p1..pn                 xi_nbr_i, dxi_nbr_i
                                                        |                              |
                                                 [consensus1..n] <---------------------+
                                                        | rd_i (4.5)
                                                        v
                                                 [vehicle1..n]  (closed loop of Figure 3.4)

Every block is a python-control I/O system. :func:`formation_diagram` returns
the blocks and wiring (a :class:`~formation_blocks.core.diagram.Diagram`);
:func:`formation_system` returns ``ct.interconnect`` of it. The diagram is built in
named stages, one per box of the figure: the network and its faults
(:func:`_network_stage`), the vehicles (:func:`formation_blocks.fleet.build_fleet`),
the reference controller (``reference_stage`` of the governors), each vehicle's
reference path (:func:`_reference_paths`), the links (:func:`_ideal_links`,
:func:`_networked_links`) and the exported signals (:func:`_exports`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings
from collections.abc import Iterable

import numpy as np

from formation_blocks.blocks.consensus import (
    NetworkedLinks,
    ideal_links,
    ideal_max_distance,
    link,
    max_distance_consensus,
    reference_consensus,
)
from formation_blocks.blocks.governors import (
    GOVERNOR_KINDS,
    GovernorSettings,
    build_reads,
    reference_stage,
)
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.blocks.params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from formation_blocks.blocks.reference import REFERENCE_CONTROLLER_OUTPUTS
from formation_blocks.blocks.shapes import as_shape, line
from formation_blocks.blocks.trajectory import SCALE_PARAM, reference_trajectory
from formation_blocks.blocks.vehicle import LIMIT_PARAMS, VEHICLE_DISTURBANCES, disturbance_inputs
from formation_blocks.core.diagram import Diagram, merged_params
from formation_blocks.core.insert import insert_blocks
from formation_blocks.core.renames import renamed_keywords
from formation_blocks.engine.nogc import without_gc
from formation_blocks.fleet import build_fleet, formation_initial_state, vehicle_constants

__all__ = [
    "formation_diagram",
    "formation_signals",
    "formation_system",
    "formation_initial_state",
    "vehicle_constants",
    "LINK_MODES",
]

LINK_MODES = ("ideal", "networked")


def _resolve_graph(graph, n: int | None) -> CommunicationGraph:
    if n is not None and (isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1):
        raise ValueError(f"n = {n!r}: the number of vehicles must be a whole number >= 1")
    if graph is None:
        if n is None or n == THESIS_TREE.n:
            return THESIS_TREE
        raise ValueError(
            f"n = {n} vehicles but no graph was given and the thesis tree has "
            f"{THESIS_TREE.n}: pass graph=CommunicationGraph.erdos_renyi_tree({n}, rng=seed)"
        )
    if not isinstance(graph, CommunicationGraph):
        raise TypeError(f"graph must be a CommunicationGraph, got {type(graph).__name__}")
    if n is not None and graph.n != n:
        raise ValueError(f"n = {n} but the graph has {graph.n} vehicles; make them agree")
    return graph


def _reference_as_correction(reference, correction):
    """The old ``reference=kind`` as ``correction=``: the kind, or off when it was off."""
    if correction is inspect.Parameter.empty or correction is True:
        return reference
    if correction is False or correction is None:
        return False  # as before: the pure PD (4.16) whatever the kind
    raise TypeError(
        f"formation_diagram() got correction={correction!r} and its old name "
        f"reference={reference!r}: give correction={reference!r} only"
    )


def correction_kind(correction) -> str | None:
    """The reference controller ``correction=`` names (a kind of ``GOVERNOR_KINDS``), or None.

    Parameters
    ----------
    correction : str or bool or None
        A registered kind; ``True`` is ``"thesis"``; ``False`` or None: no
        correction (the pure PD (4.16), c_a = 0).

    Returns
    -------
    str or None
        The kind, or None for no correction.

    Raises
    ------
    ValueError
        If ``correction`` is a string that names no registered kind.
    """
    if correction is None or correction is False:
        return None
    if correction is True:
        return "thesis"
    if not isinstance(correction, str) or correction not in GOVERNOR_KINDS:
        raise ValueError(
            f"correction = {correction!r} is not a known reference controller: choose one "
            f"of {', '.join(repr(k) for k in GOVERNOR_KINDS)}, or False for none"
        )
    return correction


@renamed_keywords(
    quad_params="vehicle", reference="correction", merge={"reference": _reference_as_correction}
)
@without_gc
def formation_diagram(
    n: int | None = None,
    shape=None,
    graph: CommunicationGraph | None = None,
    links: str = "ideal",
    correction: str | bool = "thesis",
    trajectory=None,
    vehicle: QuadrotorParams | None = None,
    gains: VehicleGains | None = None,
    controller: ReferenceControllerParams | None = None,
    kappa: float = 100.0,
    limits_velocity: str = "point",
    solver: str = "daqp",
    network=None,
    faults=(),
    vehicle_factory=None,
    extra_outputs=(),
    name: str = "formation",
    governor: GovernorSettings | None = None,
    disturbances: dict | None = None,
    fleet_limits: bool | None = None,
    vehicle_params: dict | None = None,
    vehicle_insert: dict | None = None,
    vehicle_types: dict | None = None,
    insert: dict | None = None,
) -> Diagram:
    """Blocks and wiring of the complete framework (Figure 4.3).

    Parameters
    ----------
    n : int, optional
        Number of vehicles; taken from ``graph`` or ``shape`` when omitted
        (thesis: 6).
    shape : array_like (n, 3), optional
        Desired relative positions r_rel,i [m]; the line (5.1)-(5.2) by default.
    graph : CommunicationGraph, optional
        Follower graph and VL links; the thesis tree (ERRATA C8) by default.
    links : {"ideal", "networked"}
        ``ideal``: (4.4) solved exactly and zeta converged at once (thesis,
        ERRATA C4). ``networked``: sampled links with one period of delay and
        the maximum-distance broadcast one hop per round; such a diagram is
        simulated with :func:`formation_blocks.simulate`.
    correction : str or bool
        The reference controller, as ``[correction] kind`` names it in a
        scenario file: ``"thesis"`` (Figure 4.7, the correction QP (4.19)-(4.38),
        default) or a governor of :data:`formation_blocks.blocks.governors.GOVERNOR_KINDS`
        (``"mpc"`` adds a sampled block, so its diagram is simulated with
        :func:`formation_blocks.simulate`). False: no correction, the pure PD
        (4.16) with c_a = 0 (``[correction] enabled = false``). True is
        ``"thesis"``. (Formerly ``correction: bool`` with ``reference=kind``;
        ``reference=`` still works, with a DeprecationWarning.)
    trajectory : Trajectory or str, optional
        Reference trajectory; (5.5)-(5.10) by default.
    vehicle, gains, controller : optional
        Tables 5.2 and 5.3 by default.
    kappa : float
        Consensus gain of (4.4) (Section 5.3: 100).
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits (3.61)-(3.64) are evaluated (ERRATA C6).
    solver : str
        CasADi QP plugin for the correction.
    network : NetworkedLinks or NetworkModel, optional
        Link sample period for ``links="networked"``; a
        :class:`~formation_blocks.network.model.NetworkModel` adds delay, jitter,
        loss and per-link periods (one modelled link per directed edge).
    faults : sequence, optional
        Link and vehicle faults (:mod:`formation_blocks.network.faults`); they need
        ``links="networked"``.
    vehicle_factory : callable, optional
        ``vehicle_factory(i, name)`` returns vehicle i's closed loop: any
        python-control system with inputs ``x_des, y_des, z_des, psi_des``
        and outputs including ``x, y, z`` (build your own controller and
        wire it with ``ct.interconnect``). The thesis vehicle
        :func:`closed_loop_vehicle` by default. A vehicle built with other
        values (``closed_loop_vehicle(QuadrotorParams(m=0.5), name=name)``)
        keeps them: they become the diagram's ``vehicle<i>.m`` ... params
        (docs/params.md). Its blocks must agree on each name (one ``m`` per
        vehicle), or the build is refused.
    extra_outputs : sequence of str
        More signals to export, as ``"block.signal"`` specs (e.g.
        ``"max_distance3.zeta[0]"``); each is exported under the name
        ``block.signal`` with the dot replaced by ``_``.
    name : str
        Name of the system.
    governor : GovernorSettings, optional
        Settings of the governor that ``correction`` names (ignored by ``thesis``).
    disturbances : dict, optional
        Disturbances acting on every vehicle, by name of
        :data:`~formation_blocks.blocks.vehicle.VEHICLE_DISTURBANCES`: each
        value is a settings object with a ``block(i, name)`` method (such as
        :class:`~formation_blocks.WindSettings`) or a callable
        ``f(i, name)``, giving vehicle i's source block ``<name><i>``
        (``wind1`` ...), whose outputs are wired to the vehicle's inputs of
        the same names. ``{"wind": fb.WindSettings(mean=(2, 0, 0))}``: a
        2 m/s wind in x. None (default): the thesis's still air.
    vehicle_params : dict, optional
        Vehicles that differ from the fleet: ``{3: {"m": 0.5}, 5: {"k1x": 0.8}}``
        builds vehicle 3 from ``replace(vehicle, m=0.5)`` and vehicle 5 from
        ``replace(gains, k1x=0.8)`` (fields of QuadrotorParams and VehicleGains).
        The values are the diagram's ``vehicle3.m`` ... params; the same values
        passed as ``params={"vehicle3.m": 0.5}`` at call time give the same run.
        A ground robot takes the fields of GroundRobotParams (``{2: {"v_max": 1.0}}``).
    fleet_limits : bool, optional
        The reference correction reads each vehicle's limit constants
        (``vehicle<i>.m``, ``vehicle<i>.ft_max``, ...): the thesis QP and the
        bounding-box governors keep the weakest vehicle's corridor, the
        ``per_vehicle`` rows each vehicle's own. None (default): on when the
        vehicles differ in a limit constant; off, the correction reads the
        fleet's ``m``, ``ft_max``, ... (the thesis's one corridor). The run path
        (:func:`~formation_blocks.run.execute`) turns it on when a run gives a
        vehicle its own limit constant.
    vehicle_insert : dict, optional
        Blocks on signals of every vehicle, as ``closed_loop_vehicle(insert=...)``
        takes them (names in :data:`~formation_blocks.VEHICLE_SIGNALS`):
        ``{"f_t": lag}`` flies a fleet with a thrust lag, each vehicle with its
        own copy of ``lag``, its states starting at their equilibrium
        (:func:`formation_initial_state`). Not with ``vehicle_factory``.
    vehicle_types : dict, optional
        Vehicles that are not quadrotors: ``{2: "ground_robot"}`` builds vehicle 2
        as :func:`~formation_blocks.blocks.ground_robot.ground_robot_vehicle`
        (a unicycle on the reference frame's x-y plane; its offset r_rel,2 must
        have z = 0, or the build is refused). The reference correction's
        corridor is the quadrotors' (3.61)-(3.66): a robot's speed and turn-rate
        limits are checked at the vehicle level (``run_metrics``), not corrected for.
    insert : dict, optional
        Blocks on named signals of the formation (:func:`formation_signals`):
        ``{"rd3": lag}`` puts ``lag`` between consensus 3's desired position
        rd_3 (4.5) and vehicle 3 (a delay or filter on one command), ``"xi_c"``
        after the reference controller, ``"zeta"`` after the maximum-distance
        module, ``"xi<i>"`` on what consensus i broadcasts. A block has as many
        inputs and outputs as its signal is wide; its states start at rest with
        the signal's value at t = 0 (:func:`formation_initial_state`). The
        diagram's outputs still read the signals before the block.

    Returns
    -------
    Diagram
        Call ``.interconnect()`` for the python-control system (ideal links).
    """
    if links not in LINK_MODES:
        raise ValueError(f"links = {links!r}: choose one of {', '.join(LINK_MODES)}")
    if n is None and shape is not None and graph is None:
        n = len(np.asarray(shape))
    net = _network_stage(_resolve_graph(graph, n), links, tuple(faults or ()), network)
    graph, n = net.graph, net.graph.n
    shape = line(n) if shape is None else as_shape(shape, n=n)
    vehicle = vehicle or QuadrotorParams()
    kind = correction_kind(correction)
    gains = gains or VehicleGains()
    controller = controller or ReferenceControllerParams()
    disturbances = dict(disturbances or {})
    extra_inputs = disturbance_inputs(tuple(disturbances))  # checks the names
    fleet = build_fleet(
        n, shape, vehicle, gains, disturbances, extra_inputs,
        vehicle_factory, vehicle_params, vehicle_insert, vehicle_types, fleet_limits,
    )  # fmt: skip
    stage = reference_stage(
        kind or "thesis", vehicle, controller, kind is not None, limits_velocity, solver,
        shape=shape, trajectory=trajectory, settings=governor, fleet=fleet.limits_of,
    )  # fmt: skip
    vehicles = range(1, n + 1)
    blocks = [reference_trajectory(trajectory), *stage.blocks, *fleet.vehicles]
    blocks += [
        reference_consensus(shape[i - 1], kappa, name=f"consensus{i}", r_rel_name=f"r_rel_{i}")
        for i in vehicles
    ]
    conn: list[list] = []
    for key, source in disturbances.items():  # one source block per vehicle: wind1, wind2 ...
        make = source.block if hasattr(source, "block") else source
        for i in vehicles:
            blocks.append(make(i, f"{key}{i}"))
            conn += [[f"vehicle{i}.{s}", f"{key}{i}.{s}"] for s in VEHICLE_DISTURBANCES[key]]
    _reference_paths(blocks, conn, net)
    ignore = [
        f"vehicle{i}.{s}" for i, veh in zip(vehicles, fleet.vehicles, strict=True)
        for s in veh.output_labels if s not in ("x", "y", "z")
    ]  # fmt: skip
    if links == "ideal":
        zeta_source = _ideal_links(blocks, conn, ignore, graph, kappa)
    else:
        zeta_source = _networked_links(blocks, conn, ignore, net)
    conn += stage.wiring(zeta_source)  # trajectory (-> governor) -> controller; zeta -> both
    before = {b.name for b in blocks}
    blocks, conn = insert_blocks(blocks, conn, insert, formation_signals(n, zeta_source), name)
    outlist, outputs = _exports(stage, zeta_source, n, extra_outputs)

    ignore = [s for s in ignore if s not in set(extra_outputs)]
    info = {
        "n": n,
        "shape": shape,
        "graph": graph,
        "links": links,
        "network": net.network.as_dict() if links == "networked" else None,
        "faults": net.faults,
        "correction": kind or False,
        "kappa": float(kappa),
        "limits_velocity": limits_velocity,
        "solver": solver,
        "vehicle": vehicle,
        "gains": gains,
        "controller": controller,
        "disturbances": disturbances,
        "fleet_limits": fleet.fleet_limits,
        "vehicle_types": fleet.types,
        "vehicle_params": {i: values for i, values in fleet.differ.items() if values},
        "inserted": tuple(b.name for b in blocks if b.name not in before),
    }
    present = {k for b in blocks for k in b.params}
    base = {k: v for k, v in fleet.fleet_values.items() if k in present}
    diagram = Diagram(
        blocks=blocks,
        connections=conn,
        inplist=[[f"vehicle{i}.psi_des" for i in vehicles]],
        inputs=["psi_des"],
        outlist=outlist,
        outputs=outputs,
        name=name,
        ignore_outputs=ignore,
        info=info,
        params=merged_params(blocks, base),
    )
    diagram.info["fixed_params"] = fixed_params(
        stage.kind, n, bool(net.faults), fleet.fleet_limits
    )
    diagram.info["initial_state"] = formation_initial_state(diagram)
    return diagram


@dataclasses.dataclass(frozen=True)
class _Network:
    """What the network stage gives the later ones."""

    links: str
    graph: CommunicationGraph  # with the links faults add (the union graph)
    faults: tuple
    network: object  # NetworkedLinks or NetworkModel
    modelled: bool  # a NetworkModel: one modelled link per directed edge
    zeta_windows: list | None  # who the VL reads zeta from, when (a failed VL-linked vehicle)


def _network_stage(graph, links: str, faults: tuple, network) -> _Network:
    """The graph with its faults' links, the link model, and the VL's zeta hand-over."""
    from formation_blocks.network.model import NetworkModel

    if faults:
        from formation_blocks.network.faults import check_faults, leader_handover, union_graph

        if links != "networked":
            raise ValueError('faults need links="networked": ideal links cannot fail')
        faults = check_faults(faults, graph)
        graph = union_graph(graph, faults)
    network = network or NetworkedLinks()
    if faults and not isinstance(network, NetworkModel):
        network = NetworkModel(sample_period=network.sample_period)
    zeta_windows = None  # a vehicle linked to the VL fails: the VL reads zeta elsewhere
    if faults:
        detection = network.timeout_rounds * network.sample_period
        handover = leader_handover(graph, faults, detection)
        faults += handover
        graph = union_graph(graph, handover)
        failed_at = {f.vehicle: f.time for f in faults if type(f).__name__ == "VehicleFault"}
        if set(failed_at) & set(graph.leaders):
            added = {f.edge[1]: f.time for f in handover}
            zeta_windows = [(added.get(i, 0.0), failed_at.get(i, math.inf)) for i in graph.leaders]
    return _Network(links, graph, faults, network, isinstance(network, NetworkModel), zeta_windows)


def _wire(conn: list, dest: str, src: str, signal: str, size: int, dest_signal: str | None = None):
    """Connect ``src.signal[k]`` to ``dest.dest_signal[k]``, k < size."""
    dest_signal = dest_signal or signal
    for k in range(size):
        conn.append([f"{dest}.{dest_signal}[{k}]", f"{src}.{signal}[{k}]"])


def _reference_paths(blocks: list, conn: list, net: _Network) -> None:
    """Each vehicle flies its consensus reference rd_i (4.5); a failing one through its gate."""
    failing = {f.vehicle: f for f in net.faults if type(f).__name__ == "VehicleFault"}
    for i in range(1, net.graph.n + 1):
        if i in failing:  # the failed vehicle's reference: rd until it fails, then its mode
            from formation_blocks.network.faults import failure_gate

            blocks.append(failure_gate(failing[i], net.network.sample_period, f"failure_gate{i}"))
            for k, axis in enumerate(("x_des", "y_des", "z_des")):
                conn.append([f"vehicle{i}.{axis}", f"failure_gate{i}.r_des[{k}]"])
                conn.append([f"failure_gate{i}.rd[{k}]", f"consensus{i}.rd[{k}]"])
                conn.append([f"failure_gate{i}.r[{k}]", f"vehicle{i}.{axis[0]}"])
            continue
        for k, axis in enumerate(("x_des", "y_des", "z_des")):
            conn.append([f"vehicle{i}.{axis}", f"consensus{i}.rd[{k}]"])


def _ideal_links(blocks: list, conn: list, ignore: list, graph, kappa: float) -> str:
    """(4.4) solved jointly and zeta converged at once (ERRATA C4); the zeta source."""
    n = graph.n
    blocks.append(ideal_links(graph, kappa))
    blocks.append(ideal_max_distance(n))
    for i in range(1, n + 1):
        _wire(conn, "links", f"consensus{i}", "xi", 6, f"xi{i}")
        _wire(conn, f"consensus{i}", "links", f"xi_nbr{i}", 6, "xi_nbr")
        _wire(conn, f"consensus{i}", "links", f"dxi_nbr{i}", 6, "dxi_nbr")
        _wire(conn, "max_distance", f"consensus{i}", "p", 3, f"p{i}")
    _wire(conn, "links", "reference_controller", "xi_c", 6)
    _wire(conn, "links", "reference_controller", "dxi_c", 6)
    ignore += [f"consensus{i}.dxi[{k}]" for i in range(1, n + 1) for k in range(6)]
    return "max_distance"


def _networked_links(blocks: list, conn: list, ignore: list, net: _Network) -> str:
    """Sampled links and the maximum-distance consensus (4.8), one hop per round."""
    graph, network = net.graph, net.network
    vehicles = range(1, graph.n + 1)
    hops = max(1, int(graph.diameter))
    max_distance = [
        max_distance_consensus(len(graph.neighbors(i)), hops, network, f"max_distance{i}")
        for i in vehicles
    ]
    if net.modelled:
        from formation_blocks.network.model import modelled_network

        wiring = modelled_network(graph, network, hops, net.faults)
        blocks += max_distance + wiring.blocks
        conn += wiring.connections
        ignore += wiring.ignore
    else:
        blocks.append(link(network, name="leader_link"))
        blocks += [link(network, name=f"link{i}") for i in vehicles]
        blocks += max_distance
        _wire(conn, "leader_link", "reference_controller", "xi_c", 6, "xi")
        _wire(conn, "leader_link", "reference_controller", "dxi_c", 6, "dxi")
        A, b, eta = graph.sparse_adjacency, graph.vl_links, graph.eta
        for i in vehicles:
            _wire(conn, f"link{i}", f"consensus{i}", "xi", 6)
            _wire(conn, f"link{i}", f"consensus{i}", "dxi", 6)
            for sig in ("xi", "dxi"):
                for k in range(6):
                    sources = [
                        (f"link{j}", f"{sig}_rx[{k}]", A[i - 1, j - 1] / eta[i - 1])
                        for j in graph.neighbors(i)
                    ]
                    if b[i - 1] > 0:
                        sources.append(("leader_link", f"{sig}_rx[{k}]", b[i - 1] / eta[i - 1]))
                    conn.append([f"consensus{i}.{sig}_nbr[{k}]", *sources])
            for slot, j in enumerate(graph.neighbors(i)):
                _wire(conn, f"max_distance{i}", f"max_distance{j}", "msg", 6 * hops, f"m{slot}")
    for i in vehicles:
        _wire(conn, f"max_distance{i}", f"consensus{i}", "p", 3)
    leaders = graph.leaders
    zeta_source, readers = f"max_distance{leaders[0]}", [leaders[0]]
    if net.zeta_windows is not None:  # from the first VL-linked vehicle still there (faults)
        from formation_blocks.network.faults import zeta_select

        blocks.append(zeta_select(net.zeta_windows, network.sample_period, "zeta_select"))
        for slot, i in enumerate(leaders):
            _wire(conn, "zeta_select", f"max_distance{i}", "zeta", 6, f"zeta{slot}")
        zeta_source, readers = "zeta_select", leaders
    ignore += [
        f"max_distance{i}.zeta[{k}]" for i in vehicles if i not in readers for k in range(6)
    ]
    ignore += [
        f"max_distance{i}.msg[{k}]"
        for i in vehicles
        if not graph.neighbors(i)
        for k in range(6 * hops)
    ]
    return zeta_source


def formation_signals(n: int, zeta_source: str = "max_distance") -> dict[str, tuple[str, ...]]:
    """The signals of Figure 4.3 that ``formation_diagram(insert=...)`` can put a block on.

    Parameters
    ----------
    n : int
        Number of vehicles.
    zeta_source : str, optional
        The block that gives zeta: ``max_distance`` (ideal links), ``max_distance<i>``
        of the first VL-linked vehicle, or ``zeta_select`` (networked links).

    Returns
    -------
    dict of str to tuple of str
        Each name and the ``"block.signal"`` outputs it stands for: ``xi_r``
        (the reference trajectory, 6), ``xi_c`` and ``dxi_c`` (the reference
        controller, 6 each), ``zeta`` (6), and per vehicle i ``rd<i>`` (consensus
        i's desired position (4.5), the command vehicle i flies, 3) and ``xi<i>``
        (consensus i's state, which its neighbours read, 6).
    """
    signals = {
        "xi_r": tuple(f"reference_trajectory.xi_r[{k}]" for k in range(6)),
        "xi_c": tuple(f"reference_controller.xi_c[{k}]" for k in range(6)),
        "dxi_c": tuple(f"reference_controller.dxi_c[{k}]" for k in range(6)),
        "zeta": tuple(f"{zeta_source}.zeta[{k}]" for k in range(6)),
    }
    for i in range(1, n + 1):
        signals[f"rd{i}"] = tuple(f"consensus{i}.rd[{k}]" for k in range(3))
        signals[f"xi{i}"] = tuple(f"consensus{i}.xi[{k}]" for k in range(6))
    return signals


def _exports(stage, zeta_source: str, n: int, extra_outputs: Iterable[str]):
    """The formation's outputs: the reference, the controller, zeta, each vehicle."""
    outlist, outputs = [], []

    def export(src: str, signal: str, size: int, as_name: str | None = None):
        for k in range(size):
            outlist.append(f"{src}.{signal}[{k}]")
            outputs.append(f"{as_name or signal}[{k}]")

    for sig in ("xi_r", "dxi_r", "ddxi_r"):
        export("reference_trajectory", sig, 6)
    for label in REFERENCE_CONTROLLER_OUTPUTS:  # xi_c ... a_neg2, qp_slack: the block's own list
        outlist.append(f"reference_controller.{label}")
        outputs.append(label)
    export(zeta_source, "zeta", 6)
    for spec, as_name in stage.exports:
        outlist.append(spec)
        outputs.append(as_name)
    for i in range(1, n + 1):
        for k, axis in enumerate(("x", "y", "z")):
            outlist.append(f"vehicle{i}.{axis}")
            outputs.append(f"r{i}[{k}]")
        export(f"consensus{i}", "rd", 3, f"rd{i}")
        export(f"consensus{i}", "xi", 6, f"xi{i}")
    for spec in extra_outputs:
        if spec in outlist:
            raise ValueError(f"extra_outputs: {spec!r} is exported already")
        outlist.append(spec)
        outputs.append(spec.replace(".", "_", 1))
    return outlist, outputs


def fixed_params(kind: str, n: int, faults: bool, fleet_limits: bool = False) -> frozenset[str]:
    """The params whose values a formation's build reads and so fixes in the model.

    A block that declares such a param still runs with a call-time value, but the
    parts of the model built from the value (a governor's plan, a fault's
    schedule) do not follow it: a run with another value needs its own model.

    Parameters
    ----------
    kind : str
        The reference controller (:func:`~formation_blocks.blocks.governors.build_reads`).
    n : int
        Number of vehicles.
    faults : bool
        Whether the formation has faults (they read the shape and the trajectory).
    fleet_limits : bool
        Whether the correction reads each vehicle's limit constants; if not, a
        vehicle's own ``vehicle<i>.m``, ``vehicle<i>.ft_max``, ... would change
        the vehicle but not the corridor, and so is fixed.

    Returns
    -------
    frozenset of str
    """
    reads = set(build_reads(kind)) | ({"shape", "trajectory"} if faults else set())
    names = set()
    if not fleet_limits:
        names |= {f"vehicle{i}.{k}" for i in range(1, n + 1) for k in LIMIT_PARAMS}
    if "shape" in reads:
        names |= {f"r_rel_{i}" for i in range(1, n + 1)}
    if "trajectory" in reads:
        names.add(SCALE_PARAM)
    if "vehicle" in reads:  # the plan's corridor: the fleet's and each vehicle's constants
        names |= {f.name for f in dataclasses.fields(QuadrotorParams)}
        names |= {f"vehicle{i}.{k}" for i in range(1, n + 1) for k in LIMIT_PARAMS}
    return frozenset(names)


def formation_system(*args, **kwargs):
    """The framework of Figure 4.3 as a python-control ``InterconnectedSystem``.

    Takes the arguments of :func:`formation_diagram` (ideal links; a diagram
    with sampled links cannot be one python-control system); its signature
    and Parameters are that function's (copied below at import, so the two
    cannot drift). The initial state of ERRATA C1 is ``sys.initial_state``.

    Parameters
    ----------
    {parameters}
    Returns
    -------
    control.InterconnectedSystem
        With ``initial_state`` (ERRATA C1) and ``formation_info`` (the
        diagram's ``info``) attached.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> sys = fb.formation_system(correction=False)
    >>> sys.noutputs > 0 and 'r5[2]' in sys.output_labels
    True
    """
    diagram = formation_diagram(*args, **kwargs)
    if diagram.info["n"] > 200:
        nin = sum(b.ninputs for b in diagram.blocks)
        nout = sum(b.noutputs for b in diagram.blocks)
        warnings.warn(
            f"n = {diagram.info['n']}: ct.interconnect stores its connection matrix densely "
            f"({nin} x {nout}, about {nin * nout * 8 / 2**30:.1f} GiB); for swarms this "
            "size use formation_diagram(...) with formation_blocks.simulate, which "
            "compiles the same blocks and wiring sparsely",
            ResourceWarning,
            stacklevel=2,
        )
    sys = diagram.interconnect()
    sys.initial_state = diagram.info["initial_state"]
    sys.formation_info = diagram.info
    return sys


def _share_signature(wrapper, wrapped) -> None:
    """Give ``wrapper(*args, **kwargs)`` the signature and Parameters of ``wrapped``."""
    doc = inspect.getdoc(wrapped)
    start = doc.index("Parameters\n----------\n") + len("Parameters\n----------\n")
    end = doc.index("\n\nReturns\n-------", start)
    parameters = doc[start:end].replace("\n", "\n    ")
    wrapper.__doc__ = wrapper.__doc__.replace("{parameters}", parameters + "\n")
    wrapper.__signature__ = inspect.signature(wrapped).replace(
        return_annotation=inspect.signature(wrapper).return_annotation
    )


_share_signature(formation_system, formation_diagram)
