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
:func:`formation_system` returns ``ct.interconnect`` of it.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings

import numpy as np

from formation_blocks.blocks.consensus import (
    NetworkedLinks,
    ideal_links,
    ideal_max_distance,
    link,
    max_distance_consensus,
    reference_consensus,
)
from formation_blocks.blocks.control import vehicle_stamper
from formation_blocks.blocks.governors import GovernorSettings, build_reads, reference_stage
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.blocks.ground_robot import (
    GROUND_ROBOT_STATES,
    GroundRobotParams,
    check_ground_robot_place,
    check_vehicle_types,
    ground_robot_vehicle,
    vehicle_type,
)
from formation_blocks.blocks.params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from formation_blocks.blocks.reference import REFERENCE_CONTROLLER_OUTPUTS
from formation_blocks.blocks.shapes import as_shape, line
from formation_blocks.blocks.trajectory import SCALE_PARAM, reference_trajectory
from formation_blocks.blocks.vehicle import (
    LIMIT_PARAMS,
    QUADROTOR_STATES,
    VEHICLE_DISTURBANCES,
    disturbance_inputs,
)
from formation_blocks.core.diagram import Diagram, merged_params
from formation_blocks.core.linearization import operating_point
from formation_blocks.core.resolve import leaf_systems
from formation_blocks.engine.nogc import without_gc

__all__ = [
    "formation_diagram",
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


@without_gc
def formation_diagram(
    n: int | None = None,
    shape=None,
    graph: CommunicationGraph | None = None,
    links: str = "ideal",
    correction: bool = True,
    trajectory=None,
    quad_params: QuadrotorParams | None = None,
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
    reference: str = "thesis",
    governor: GovernorSettings | None = None,
    disturbances: dict | None = None,
    fleet_limits: bool | None = None,
    vehicle_params: dict | None = None,
    vehicle_insert: dict | None = None,
    vehicle_types: dict | None = None,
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
    correction : bool
        Reference correction QP on (True) or off (c_a = 0).
    trajectory : Trajectory or str, optional
        Reference trajectory; (5.5)-(5.10) by default.
    quad_params, gains, controller : optional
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
    reference : str
        Reference controller kind, one of
        :data:`formation_blocks.blocks.governors.GOVERNORS`: ``thesis`` (Figure 4.7,
        default) or a governor. ``mpc`` adds a sampled block,
        so its diagram is simulated with :func:`formation_blocks.simulate`.
    governor : GovernorSettings, optional
        Settings of the governors (ignored by ``thesis``).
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
        builds vehicle 3 from ``replace(quad_params, m=0.5)`` and vehicle 5 from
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

    Returns
    -------
    Diagram
        Call ``.interconnect()`` for the python-control system (ideal links).
    """
    if links not in LINK_MODES:
        raise ValueError(f"links = {links!r}: choose one of {', '.join(LINK_MODES)}")
    if n is None and shape is not None and graph is None:
        n = len(np.asarray(shape))
    graph = _resolve_graph(graph, n)
    faults = tuple(faults or ())
    if faults:
        from formation_blocks.network.faults import check_faults, union_graph

        if links != "networked":
            raise ValueError('faults need links="networked": ideal links cannot fail')
        faults = check_faults(faults, graph)
        graph = union_graph(graph, faults)
    n = graph.n
    shape = line(n) if shape is None else as_shape(shape, n=n)
    quad_params = quad_params or QuadrotorParams()
    gains = gains or VehicleGains()
    controller = controller or ReferenceControllerParams()
    network = network or NetworkedLinks()
    from formation_blocks.network.model import NetworkModel

    if faults and not isinstance(network, NetworkModel):
        network = NetworkModel(sample_period=network.sample_period)
    modelled = isinstance(network, NetworkModel)
    zeta_windows = None  # a vehicle linked to the VL fails: the VL reads zeta elsewhere
    if faults:
        from formation_blocks.network.faults import leader_handover, union_graph

        detection = network.timeout_rounds * network.sample_period
        handover = leader_handover(graph, faults, detection)
        faults += handover
        graph = union_graph(graph, handover)
        failed_at = {f.vehicle: f.time for f in faults if type(f).__name__ == "VehicleFault"}
        if set(failed_at) & set(graph.leaders):
            added = {f.edge[1]: f.time for f in handover}
            zeta_windows = [(added.get(i, 0.0), failed_at.get(i, math.inf)) for i in graph.leaders]
    vehicles = range(1, n + 1)

    disturbances = dict(disturbances or {})
    extra_inputs = disturbance_inputs(tuple(disturbances))  # checks the names
    robots = check_vehicle_types(vehicle_types, n)
    if robots and vehicle_factory is not None:
        raise ValueError(
            "give vehicle_types or vehicle_factory, not both: a vehicle_factory "
            "builds each vehicle, ground_robot_vehicle(name=name) included"
        )
    own_values = _check_vehicle_params(vehicle_params, n, vehicle_factory, robots)
    if vehicle_insert and vehicle_factory is not None:
        raise ValueError(
            "give vehicle_insert or vehicle_factory, not both: a vehicle_factory wires "
            "its vehicles itself (it may call closed_loop_vehicle(insert=...))"
        )
    if vehicle_factory is None:  # closed_loop_vehicle(quad_params, gains, ...), checked once
        stamp = vehicle_stamper(quad_params, gains, disturbances, vehicle_insert)

        def vehicle_factory(i, name):
            if i in robots:  # a ground robot, from its own values over GroundRobotParams()
                check_ground_robot_place(i, shape[i - 1], tuple(disturbances))
                try:
                    robot = GroundRobotParams(**own_values.get(i, {}))
                except ValueError as err:
                    raise ValueError(f"vehicle_params[{i}]: {err}") from None
                return ground_robot_vehicle(robot, name)
            if i not in own_values:
                return stamp(name)
            values = own_values[i]
            try:
                quad = dataclasses.replace(quad_params, **{k: v for k, v in values.items()
                                                           if k in _QUAD_FIELDS})  # fmt: skip
                own_gains = dataclasses.replace(gains, **{k: v for k, v in values.items()
                                                          if k not in _QUAD_FIELDS})  # fmt: skip
            except ValueError as err:
                raise ValueError(f"vehicle_params[{i}]: {err}") from None
            return vehicle_stamper(quad, own_gains, disturbances, vehicle_insert)(name)

    fleet = [vehicle_factory(i, f"vehicle{i}") for i in vehicles]
    types = tuple(vehicle_type(veh) for veh in fleet)
    for i, kind in zip(vehicles, types, strict=True):
        if kind == "ground_robot":  # one a vehicle_factory built, too
            check_ground_robot_place(i, shape[i - 1], tuple(disturbances))
    for i, veh in zip(vehicles, fleet, strict=True):
        missing = {"x_des", "y_des", "z_des", "psi_des", "x", "y", "z", *extra_inputs} - set(
            veh.input_labels + veh.output_labels
        )
        if missing or veh.name != f"vehicle{i}":
            raise ValueError(
                f"vehicle_factory({i}, 'vehicle{i}') gave a system named {veh.name!r} "
                f"lacking {sorted(missing)}: it must be named vehicle{i}, take inputs "
                "x_des, y_des, z_des, psi_des"
                + "".join(f", {s}" for s in extra_inputs)
                + " and give outputs x, y, z"
            )
    fleet_values = {**dataclasses.asdict(quad_params), **dataclasses.asdict(gains)}
    if "ground_robot" in types:
        fleet_values |= dataclasses.asdict(GroundRobotParams())
    own = {i: _vehicle_values(i, veh) for i, veh in zip(vehicles, fleet, strict=True)}
    differ = {
        i: {k: v for k, v in values.items() if k in fleet_values and v != fleet_values[k]}
        for i, values in own.items()
    }
    if fleet_limits is None:
        fleet_limits = any(k in LIMIT_PARAMS for values in differ.values() for k in values)
    limits_of = None
    if fleet_limits:
        limits_of = tuple(
            dataclasses.replace(quad_params, **{k: float(v) for k, v in differ[i].items()
                                                if k in _QUAD_FIELDS})
            for i in vehicles
        )  # fmt: skip
    stage = reference_stage(
        reference, quad_params, controller, correction, limits_velocity, solver,
        shape=shape, trajectory=trajectory, settings=governor, fleet=limits_of,
    )  # fmt: skip
    blocks = [reference_trajectory(trajectory), *stage.blocks]
    blocks += fleet
    blocks += [
        reference_consensus(shape[i - 1], kappa, name=f"consensus{i}", r_rel_name=f"r_rel_{i}")
        for i in vehicles
    ]

    conn: list[list] = []
    for key, source in disturbances.items():  # one source block per vehicle: wind1, wind2 ...
        make = source.block if hasattr(source, "block") else source
        for i in vehicles:
            block = make(i, f"{key}{i}")
            blocks.append(block)
            conn += [[f"vehicle{i}.{s}", f"{key}{i}.{s}"] for s in VEHICLE_DISTURBANCES[key]]

    def wire(dest: str, src: str, signal: str, size: int, dest_signal: str | None = None):
        dest_signal = dest_signal or signal
        for k in range(size):
            conn.append([f"{dest}.{dest_signal}[{k}]", f"{src}.{signal}[{k}]"])

    failing = {f.vehicle: f for f in faults if type(f).__name__ == "VehicleFault"}
    for i in vehicles:
        if i in failing:  # the failed vehicle's reference: rd until it fails, then its mode
            from formation_blocks.network.faults import failure_gate

            blocks.append(failure_gate(failing[i], network.sample_period, f"failure_gate{i}"))
            for k, axis in enumerate(("x_des", "y_des", "z_des")):
                conn.append([f"vehicle{i}.{axis}", f"failure_gate{i}.r_des[{k}]"])
                conn.append([f"failure_gate{i}.rd[{k}]", f"consensus{i}.rd[{k}]"])
                conn.append([f"failure_gate{i}.r[{k}]", f"vehicle{i}.{axis[0]}"])
            continue
        for k, axis in enumerate(("x_des", "y_des", "z_des")):
            conn.append([f"vehicle{i}.{axis}", f"consensus{i}.rd[{k}]"])

    ignore = [
        f"vehicle{i}.{s}" for i, veh in zip(vehicles, fleet, strict=True)
        for s in veh.output_labels if s not in ("x", "y", "z")
    ]  # fmt: skip
    leaders = graph.leaders
    if links == "ideal":
        blocks.append(ideal_links(graph, kappa))
        blocks.append(ideal_max_distance(n))
        for i in vehicles:
            wire("links", f"consensus{i}", "xi", 6, f"xi{i}")
            wire(f"consensus{i}", "links", f"xi_nbr{i}", 6, "xi_nbr")
            wire(f"consensus{i}", "links", f"dxi_nbr{i}", 6, "dxi_nbr")
            wire("max_distance", f"consensus{i}", "p", 3, f"p{i}")
        wire("links", "reference_controller", "xi_c", 6)
        wire("links", "reference_controller", "dxi_c", 6)
        zeta_source = "max_distance"
        ignore += [f"consensus{i}.dxi[{k}]" for i in vehicles for k in range(6)]
    else:
        hops = max(1, int(graph.diameter))
        max_distance = [
            max_distance_consensus(len(graph.neighbors(i)), hops, network, f"max_distance{i}")
            for i in vehicles
        ]
    if links == "networked" and modelled:
        from formation_blocks.network.model import modelled_network

        wiring = modelled_network(graph, network, hops, faults)
        blocks += max_distance + wiring.blocks
        conn += wiring.connections
        ignore += wiring.ignore
    elif links == "networked":
        blocks.append(link(network, name="leader_link"))
        blocks += [link(network, name=f"link{i}") for i in vehicles]
        blocks += max_distance
        wire("leader_link", "reference_controller", "xi_c", 6, "xi")
        wire("leader_link", "reference_controller", "dxi_c", 6, "dxi")
        A, b, eta = graph.sparse_adjacency, graph.vl_links, graph.eta
        for i in vehicles:
            wire(f"link{i}", f"consensus{i}", "xi", 6)
            wire(f"link{i}", f"consensus{i}", "dxi", 6)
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
                wire(f"max_distance{i}", f"max_distance{j}", "msg", 6 * hops, f"m{slot}")
    if links == "networked":
        for i in vehicles:
            wire(f"max_distance{i}", f"consensus{i}", "p", 3)
        zeta_source = f"max_distance{leaders[0]}"
        readers = [leaders[0]]
        if zeta_windows is not None:  # from the first VL-linked vehicle still there (faults)
            from formation_blocks.network.faults import zeta_select

            blocks.append(zeta_select(zeta_windows, network.sample_period, "zeta_select"))
            for slot, i in enumerate(leaders):
                wire("zeta_select", f"max_distance{i}", "zeta", 6, f"zeta{slot}")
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
    conn += stage.wiring(zeta_source)  # trajectory (-> governor) -> controller; zeta -> both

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
    for i in vehicles:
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

    ignore = [s for s in ignore if s not in set(extra_outputs)]
    info = {
        "n": n,
        "shape": shape,
        "graph": graph,
        "links": links,
        "network": network.as_dict() if links == "networked" else None,
        "faults": faults,
        "correction": bool(correction),
        "reference": stage.kind,
        "kappa": float(kappa),
        "limits_velocity": limits_velocity,
        "solver": solver,
        "quad_params": quad_params,
        "gains": gains,
        "controller": controller,
        "disturbances": disturbances,
        "fleet_limits": bool(fleet_limits),
        "vehicle_types": types,
        "vehicle_params": {i: values for i, values in differ.items() if values},
    }
    present = {k for b in blocks for k in b.params}
    base = {k: v for k, v in fleet_values.items() if k in present}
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
    diagram.info["fixed_params"] = fixed_params(stage.kind, n, bool(faults), bool(fleet_limits))
    diagram.info["initial_state"] = formation_initial_state(diagram)
    return diagram


def _vehicle_values(i: int, veh) -> dict:
    """Vehicle i's params, one value per name, read from its leaf blocks.

    python-control gives every block of vehicle i one value per name (the
    formation's ``vehicle<i>.m``), so blocks that disagree cannot be honoured.
    """
    values: dict = {}
    where: dict = {}
    for leaf in leaf_systems(veh):
        for key, value in leaf.params.items():
            if key in values and not _same_value(values[key], value):
                raise ValueError(
                    f"vehicle{i}: its blocks disagree on param {key!r} ({where[key]}: "
                    f"{values[key]!r}, {leaf.name}: {value!r}); a formation gives each vehicle "
                    f"one value per name (vehicle{i}.{key}): build the vehicle from one "
                    "QuadrotorParams and VehicleGains, or give the differing block's "
                    "parameter a name of its own"
                )
            values.setdefault(key, value)
            where.setdefault(key, leaf.name)
    return values


def vehicle_constants(diagram: Diagram, params: dict | None = None) -> list:
    """Each vehicle's QuadrotorParams in a run of ``diagram`` with call-time ``params``.

    Resolved as the run resolves them (docs/params.md): at call time, then in
    the diagram's params, ``vehicle<i>.m`` before ``m``; the fleet's
    ``quad_params`` for a name neither gives.

    Parameters
    ----------
    diagram : Diagram
        A model from :func:`formation_diagram`.
    params : dict, optional
        The run's call-time params.

    Returns
    -------
    list of QuadrotorParams
        Vehicle 1 first; a ground robot's entry is its GroundRobotParams.
    """
    base = diagram.info.get("quad_params") or QuadrotorParams()
    levels = [d for d in (params or {}, diagram.params) if d]
    out = []
    types = diagram.info.get("vehicle_types") or ()
    for i in range(1, diagram.info["n"] + 1):
        robot = len(types) >= i and types[i - 1] == "ground_robot"
        values = {}
        for name in _ROBOT_FIELDS if robot else _QUAD_FIELDS:
            for level in levels:
                scoped = f"vehicle{i}.{name}"
                if scoped in level or name in level:
                    values[name] = float(level[scoped] if scoped in level else level[name])
                    break
        out.append(GroundRobotParams(**values) if robot else dataclasses.replace(base, **values))
    return out


def _check_vehicle_params(vehicle_params, n: int, factory, robots=None) -> dict:
    """``vehicle_params`` as ``{i: {name: float}}``, checked: vehicles 1..n, known names."""
    if not vehicle_params:
        return {}
    if factory is not None:
        raise ValueError(
            "give vehicle_params or vehicle_factory, not both: a vehicle_factory builds "
            "each vehicle with its own values already"
        )
    quad_known = set(_QUAD_FIELDS) | {f.name for f in dataclasses.fields(VehicleGains)}
    robot_known = {f.name for f in dataclasses.fields(GroundRobotParams)}
    out = {}
    for i, values in dict(vehicle_params).items():
        if isinstance(i, bool) or not isinstance(i, int) or not 1 <= i <= n:
            raise ValueError(f"vehicle_params: key {i!r} must be a vehicle number 1..{n}")
        robot = i in (robots or {})
        known = robot_known if robot else quad_known
        unknown = sorted(set(values) - known)
        if unknown:
            classes = "GroundRobotParams" if robot else "QuadrotorParams or VehicleGains"
            raise ValueError(
                f"vehicle_params[{i}]: {unknown} are not fields of {classes}; "
                f"known: {', '.join(sorted(known))}"
            )
        out[i] = {k: float(v) for k, v in values.items()}
    return out


def _same_value(a, b) -> bool:
    try:
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    except (TypeError, ValueError):
        return a == b


_QUAD_FIELDS = frozenset(f.name for f in dataclasses.fields(QuadrotorParams))
_ROBOT_FIELDS = frozenset(f.name for f in dataclasses.fields(GroundRobotParams))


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
    if "vehicle" in reads:
        names |= {f.name for f in dataclasses.fields(QuadrotorParams)}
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


def formation_initial_state(diagram: Diagram, params: dict | None = None) -> np.ndarray:
    """ERRATA C1: vehicles at rest, level, at r_rel,i; added states at their equilibrium.

    A vehicle is placed through its states ``quadrotor_x/y/z`` (a vehicle
    from ``vehicle_factory`` without them starts at its zero state, with a
    warning); its other quadrotor states (attitude, rates) are zero: hover.
    A vehicle built with blocks of its own (``vehicle_insert={"f_t": lag}``,
    a ``vehicle_factory`` with a thrust lag, a filter, an integrator) has
    *added states*: they start at their equilibrium at that hover operating
    point, so that a new block does not kick the vehicle at t = 0. They are
    found with the vehicle's inputs at their start values (``x_des, y_des,
    z_des`` = r_rel,i, ``psi_des`` = 0, any other input 0) and the quadrotor
    states held, by :func:`~formation_blocks.operating_point`
    (``ct.find_operating_point``): first the whole vehicle at rest, which
    also pins trim states such as an integrator carrying the weight; failing
    that, the added states' own derivatives alone. Added states whose zero
    is already an equilibrium stay zero (an integrator of the position error, a filter
    of the error), so every vehicle without added states, the thesis's
    included, starts exactly as before. Where no equilibrium exists a
    ``ValueError`` names the vehicle and asks for an explicit
    ``initial_state``.

    A sampled maximum-distance block starts knowing only its own offset,
    zeta_i = [p_i; p_i] with p_i = r_rel,i at xi_i = 0 (ERRATA C5); a link
    starts holding zeros (xi_i(0) = 0). The cost is linear in the number of
    vehicles (each block's states are located by the blocks' sizes).

    Parameters
    ----------
    diagram : Diagram
        A model from :func:`formation_diagram`.
    params : dict, optional
        Parameter values of the run (python-control params, as for
        :func:`formation_blocks.simulate`): ``r_rel_i`` places vehicle i, and
        the values set the added states' equilibrium (a thrust lag's is m g
        at this run's m).

    Returns
    -------
    numpy.ndarray
        The initial state, in the order of ``diagram.state_labels``.

    Raises
    ------
    ValueError
        If a vehicle's added states have no equilibrium at the hover
        operating point.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> d = fb.formation_diagram()
    >>> x0 = fb.formation_initial_state(d)
    >>> float(x0[d.state_labels.index("vehicle6_quadrotor_y")])  # r_rel,6 of the line (5.1)
    2.0
    """
    x0 = np.zeros(diagram.nstates)
    shape = diagram.info["shape"]
    offsets = np.concatenate([[0], np.cumsum([b.nstates for b in diagram.blocks])])
    where = {b.name: (b, int(start)) for b, start in zip(diagram.blocks, offsets, strict=False)}
    solved: list[np.ndarray] = []  # earlier vehicles' added states: the first guess
    given = dict(params or {})
    for i in range(1, diagram.info["n"] + 1):
        r = np.asarray(given.get(f"r_rel_{i}", shape[i - 1]), dtype=float)  # this run's r_rel,i
        veh, start = where[f"vehicle{i}"]
        local = veh.state_index  # the vehicle's own labels, a dict built once per vehicle
        plant = "ground_robot" if "ground_robot_x" in local else "quadrotor"
        placed = [local.get(f"{plant}_{axis}") for axis in ("x", "y", "z")]
        if None in placed:
            warnings.warn(
                f"vehicle{i} has no state quadrotor_x: it starts at its zero state, "
                "not at its formation position (ERRATA C1); build it from fb.quadrotor() "
                "or pass initial_state to simulate",
                stacklevel=3,
            )
        else:
            x0[start + np.asarray(placed)] = r
            added = [k for label, k in local.items() if not _is_quadrotor_state(label)]
            if added:
                mine = dict(veh.params)  # vehicle i's values, as the run resolves them
                for level in (diagram.params, given):
                    for k in veh.params:
                        scoped = f"vehicle{i}.{k}"
                        if scoped in level or k in level:
                            mine[k] = level[scoped] if scoped in level else level[k]
                x0[start : start + veh.nstates] = _added_state_equilibrium(
                    veh, i, x0[start : start + veh.nstates], np.asarray(added), r, mine, solved
                )
        md = where.get(f"max_distance{i}")
        if md is not None:
            block, md_start = md
            slots = [k for label, k in block.state_index.items() if label.startswith("m[")]
            for j, k in enumerate(sorted(slots)):
                x0[md_start + k] = np.concatenate([r, r])[j % 6]
    return x0


_QUADROTOR_STATE_LABELS = frozenset(f"quadrotor_{s}" for s in QUADROTOR_STATES) | frozenset(
    f"ground_robot_{s}" for s in GROUND_ROBOT_STATES
)  # a vehicle's own plant states; any other state of it is an added one


def _is_quadrotor_state(label: str) -> bool:
    return label in _QUADROTOR_STATE_LABELS


def _added_state_equilibrium(veh, i, x, added, r, params, guesses) -> np.ndarray:
    """Vehicle i's state with its ``added`` states at equilibrium at hover (see above)."""
    u = np.zeros(veh.ninputs)
    for k, name in enumerate(("x_des", "y_des", "z_des")):
        if name in veh.input_index:
            u[veh.input_index[name]] = r[k]
    scale = 1.0 + np.max(np.abs(x))

    def derivative(xa):
        full = x.copy()
        full[added] = xa
        return np.asarray(veh.dynamics(0.0, full, u, params), dtype=float).reshape(-1)

    tol = 1e-9 * scale
    candidates = [np.zeros(len(added)), *guesses[-1:]]
    for guess in candidates:  # zero first: a state already at rest stays exactly zero
        if np.max(np.abs(derivative(guess)), initial=0.0) <= tol:
            return _with(x, added, guess, guesses)
    held = [k for k in range(veh.nstates) if k not in set(added.tolist())]
    for guess in candidates:  # the quadrotor held at hover; the whole vehicle, else its own
        full = x.copy()
        full[added] = guess
        try:
            op = operating_point(veh, full, u, params=params, fixed_states=held)
        except ValueError:
            continue
        return _with(x, added, np.asarray(op.states)[added], guesses)
    labels = [veh.state_labels[k] for k in added]
    raise ValueError(
        f"vehicle{i}: no equilibrium found for its added states {labels} with the vehicle "
        f"hovering at r_rel = {r.tolist()} (their derivatives at zero are "
        f"{np.round(derivative(candidates[0])[added], 6).tolist()}, and "
        "fb.operating_point could not bring them to zero): check the block's equations, "
        "or pass initial_state= to run_formation or simulate"
    )


def _with(x, added, xa, guesses) -> np.ndarray:
    out = x.copy()
    out[added] = xa
    guesses.append(np.asarray(xa, dtype=float))
    return out
