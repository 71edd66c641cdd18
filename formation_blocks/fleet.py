"""The vehicles of a formation: built, checked, their own values, and where they start.

:func:`build_fleet` is the vehicle stage of :func:`~formation_blocks.formation_diagram`
(Figure 4.3's ``[vehicle1..n]``): the closed loops of Figure 3.4, each vehicle's own
values (``vehicle_params``, a ``vehicle_factory``'s blocks), ground robots, and the
limits the reference correction reads. :func:`vehicle_constants` reads each vehicle's
constants back for a run; :func:`formation_initial_state` places the vehicles (ERRATA C1).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from formation_blocks.blocks.control import vehicle_stamper
from formation_blocks.blocks.ground_robot import (
    GROUND_ROBOT_STATES,
    GroundRobotParams,
    check_ground_robot_place,
    check_vehicle_types,
    ground_robot_vehicle,
    vehicle_type,
)
from formation_blocks.blocks.params import QuadrotorParams, VehicleGains
from formation_blocks.blocks.vehicle import LIMIT_PARAMS, QUADROTOR_STATES
from formation_blocks.core.diagram import Diagram
from formation_blocks.core.linearization import operating_point
from formation_blocks.core.renames import renamed_keywords
from formation_blocks.core.resolve import leaf_systems

__all__ = ["FormationFleet", "build_fleet", "vehicle_constants", "formation_initial_state"]


@dataclasses.dataclass(frozen=True)
class FormationFleet:
    """A formation's vehicles and how they differ from the fleet's values."""

    vehicles: list
    """The closed loops, vehicle 1 first (named ``vehicle1`` ...)."""
    types: tuple[str, ...]
    """Each vehicle's type (``quadrotor``, ``ground_robot``)."""
    fleet_values: dict
    """The fleet-wide values every vehicle starts from (QuadrotorParams, VehicleGains)."""
    differ: dict
    """Vehicle i -> its values that differ from ``fleet_values``."""
    fleet_limits: bool
    """Whether the reference correction reads each vehicle's limit constants."""
    limits_of: tuple | None
    """Each vehicle's QuadrotorParams for the correction (``fleet_limits``), else None."""


@renamed_keywords(quad_params="vehicle")
def build_fleet(
    n: int,
    shape: np.ndarray,
    vehicle: QuadrotorParams,
    gains: VehicleGains,
    disturbances: dict,
    extra_inputs: tuple,
    vehicle_factory=None,
    vehicle_params: dict | None = None,
    vehicle_insert: dict | None = None,
    vehicle_types: dict | None = None,
    fleet_limits: bool | None = None,
) -> FormationFleet:
    """Build and check the n vehicles of a formation (the arguments of formation_diagram).

    Parameters
    ----------
    n : int
        Number of vehicles.
    shape : ndarray (n, 3)
        Offsets r_rel,i [m] (a ground robot's must lie in the plane z = 0).
    vehicle, gains : QuadrotorParams, VehicleGains
        The fleet's values.
    disturbances : dict
        The formation's disturbances (each vehicle takes their inputs).
    extra_inputs : tuple of str
        The vehicle inputs those disturbances drive.
    vehicle_factory, vehicle_params, vehicle_insert, vehicle_types, fleet_limits
        As :func:`~formation_blocks.formation_diagram` takes them.

    Returns
    -------
    FormationFleet
    """
    vehicles = range(1, n + 1)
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
        stamp = vehicle_stamper(vehicle, gains, disturbances, vehicle_insert)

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
                quad = dataclasses.replace(vehicle, **{k: v for k, v in values.items()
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
    fleet_values = {**dataclasses.asdict(vehicle), **dataclasses.asdict(gains)}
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
            dataclasses.replace(vehicle, **{k: float(v) for k, v in differ[i].items()
                                                if k in _QUAD_FIELDS})
            for i in vehicles
        )  # fmt: skip
    return FormationFleet(fleet, types, fleet_values, differ, bool(fleet_limits), limits_of)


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
    the diagram's params, ``vehicle<i>.m`` before ``m``; the fleet's constants
    (``diagram.info["vehicle"]``) for a name neither gives.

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
    base = diagram.info.get("vehicle") or QuadrotorParams()
    levels = [d for d in (params or {}, diagram.params) if d]
    out = []
    made: dict = {}  # vehicles with equal values share one (checked) instance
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
        key = (robot, tuple(values.items()))
        if key not in made and robot:
            made[key] = GroundRobotParams(**values)
        elif key not in made:
            made[key] = dataclasses.replace(base, **values) if values else base
        out.append(made[key])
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
    inserted = [where[b] for b in diagram.info.get("inserted", ()) if where[b][0].nstates]
    if inserted:
        _inserted_at_rest(diagram, x0, inserted, given)
    return x0


def _inserted_at_rest(diagram: Diagram, x0: np.ndarray, inserted: list, params: dict) -> None:
    """Blocks put on formation signals (``insert=``) at rest with their inputs at t = 0.

    The signals they read are evaluated at t = 0 by the engine on this diagram with
    those signals as its outputs (their blocks at zero state), then each block's
    states are solved alone, its inputs held (:func:`~formation_blocks.operating_point`).
    """
    from formation_blocks.engine.model import simulate

    reads = {b.name: [] for b, _ in inserted}
    for dest, *sources in diagram.connections:
        block = dest.split(".", 1)[0]
        if block in reads:
            reads[block].append((dest.split(".", 1)[1], sources[0]))
    specs = [src for block, _ in inserted for _, src in reads[block.name]]
    probe = dataclasses.replace(
        diagram,
        outlist=[*diagram.outlist, *specs],
        outputs=[*diagram.outputs, *(f"insert_probe[{k}]" for k in range(len(specs)))],
        info={},
    )  # every signal still read, and the inserted blocks' inputs besides
    response = simulate(probe, [0.0, 1e-3], initial_state=x0, params=params)
    at_start = response.outputs[len(diagram.outputs) :, 0]
    k = 0
    for block, start in inserted:
        u = np.zeros(block.ninputs)
        for name, _ in reads[block.name]:
            u[block.input_index[name]] = at_start[k]
            k += 1
        try:
            op = operating_point(block, np.zeros(block.nstates), u)
        except ValueError as err:
            raise ValueError(
                f"insert: block {block.name!r} has no rest state with its inputs at their "
                f"values at t = 0 ({np.round(u, 6).tolist()}): {err}; pass initial_state= "
                "to run_formation or simulate"
            ) from None
        x0[start : start + block.nstates] = np.asarray(op.states, dtype=float)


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
