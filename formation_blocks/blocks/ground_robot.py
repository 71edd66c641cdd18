"""A second vehicle type: a planar ground robot (unicycle / differential drive).

The thesis closes on "the framework ... could also be realized for a group of
ground robots". This module is that robot, as blocks of the same kind as the
quadrotor's, so that it can fly (drive) in a formation beside quadrotors.

Block ``ground_robot`` (the plant)
    states   x y z theta       the robot's reference point P, a distance
                               ``l_ahead`` ahead of the wheel axle [m], its
                               height (constant: the robot stays on its plane)
                               and its heading [rad]
    inputs   v omega           forward speed of the axle [m/s], turn rate [rad/s]
    outputs  the 4 states

Block ``ground_robot_controller`` (static)
    inputs   x_des y_des z_des psi_des x y theta
    outputs  v omega           the speed commands, limited to |v| <= v_max and
                               |omega| <= omega_max

Closed loop ``ground_robot_vehicle``: the controller wired to the plant, with
the inputs of every vehicle of a formation (``x_des y_des z_des psi_des``) and
the outputs ``x y z theta v omega``; states ``ground_robot_x`` ...

Model: the unicycle x_a' = v cos(theta), y_a' = v sin(theta), theta' = omega,
written for the point P = (x_a + l cos(theta), y_a + l sin(theta)), (U1) below.
Control: input/output linearisation of P (Siciliano, Sciavicco, Villani and
Oriolo, *Robotics: Modelling, Planning and Control*, Springer 2009, Section 11.6,
"input/output linearization" of the unicycle about a point B at distance b
ahead of the axle; also De Luca, Oriolo and Vendittelli, "Control of wheeled
mobile robots: an experimental overview", 2001). With T(theta) the map
(v, omega) -> P' of (U1), the command (v, omega) = T(theta)^-1 k (P_des - P)
gives P' = k (P_des - P) exactly: every robot point is a first-order lag of
its desired position, without feed-forward (as the quadrotors', ERRATA C2).
Over the limits both commands are scaled by one factor, so P still moves
towards P_des, only slower. The heading is the zero dynamics of this law: it
turns towards the direction of travel (at speed v its linearisation has the
pole -v / l_ahead); ``psi_des`` and ``z_des`` are inputs for the common
vehicle interface and do not act. A robot can only be placed where its desired
height is its own: a formation refuses a ground robot whose offset r_rel,i
has a z component (:func:`formation_blocks.formation_diagram`).

Limits model (:func:`ground_robot_limit_violation`): a reference the robot can
follow keeps its point's horizontal speed within ``v_max``, has no vertical
speed and turns its direction of travel at most at ``omega_max``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.core.block import casadi_nlsys, make_function
from formation_blocks.core.params import _RULES, _check_rules, _each, check_params, param_values
from formation_blocks.core.renames import renamed_keywords

__all__ = [
    "GroundRobotParams",
    "GROUND_ROBOT_STATES",
    "GROUND_ROBOT_INPUTS",
    "GROUND_ROBOT_OUTPUTS",
    "GROUND_ROBOT_PARAMS",
    "ground_robot",
    "ground_robot_controller",
    "ground_robot_vehicle",
    "ground_robot_limit_violation",
    "VEHICLE_TYPES",
    "vehicle_type",
    "check_vehicle_types",
    "check_ground_robot_place",
]


@dataclass(frozen=True)
class GroundRobotParams:
    """Constants and gain of one ground robot (a choice, not a datasheet).

    The values describe a small outdoor differential-drive robot; the speed
    limit lies above the thesis frame's 1 m/s cruise, so that a formation's
    translation is feasible and its turns are what tests the limits.

    Raises
    ------
    ValueError
        If a value is not finite and positive.
    """

    v_max: float = 1.5
    """Largest forward speed of the axle, |v| <= v_max [m/s] (chosen)."""
    omega_max: float = 2.0
    """Largest turn rate, |omega| <= omega_max [rad/s] (chosen)."""
    l_ahead: float = 0.2
    """Distance of the reference point P ahead of the wheel axle [m] (chosen);
    P is the robot's position in the formation."""
    k_track: float = 2.0
    """Tracking gain of the point, P' = k_track (P_des - P) [1/s] (chosen)."""

    def __post_init__(self) -> None:
        _check_rules(self)


_RULES[GroundRobotParams] = _each(
    ("v_max", "omega_max", "l_ahead", "k_track"), lambda v: v > 0, "must be positive"
)

GROUND_ROBOT_STATES = ("x", "y", "z", "theta")
GROUND_ROBOT_INPUTS = ("v", "omega")
GROUND_ROBOT_OUTPUTS = (*GROUND_ROBOT_STATES, *GROUND_ROBOT_INPUTS)
"""The closed loop's outputs: the plant's states, then the applied speeds."""
GROUND_ROBOT_PARAMS = ("v_max", "omega_max", "l_ahead", "k_track")
"""The python-control params of the robot's blocks (fields of :class:`GroundRobotParams`)."""
_PLANT_PARAMS = ("l_ahead",)
_CONTROLLER_PARAMS = GROUND_ROBOT_PARAMS


def _point_rates(theta, v, omega, ahead):
    """(U1): the unicycle's point P, l ahead of the axle, moves at T(theta) (v, omega)."""
    return (
        v * ca.cos(theta) - ahead * omega * ca.sin(theta),
        v * ca.sin(theta) + ahead * omega * ca.cos(theta),
    )


@lru_cache(maxsize=1)
def _plant_functions():
    def rhs(t, x, u, q):
        xdot, ydot = _point_rates(x[3], u[0], u[1], q.l_ahead)
        return ca.vertcat(xdot, ydot, 0.0, u[1])  # the height stays: z' = 0

    update = make_function("ground_robot_update", rhs, 4, 2, params=_PLANT_PARAMS)
    output = make_function("ground_robot_output", lambda t, x, u, q: x, 4, 2,
                           params=_PLANT_PARAMS)  # fmt: skip
    return update, output


@renamed_keywords(params="vehicle")
def ground_robot(
    vehicle: GroundRobotParams | None = None, name: str = "ground_robot"
) -> ct.NonlinearIOSystem:
    """The unicycle kinematics of the robot's point P, (U1), as an I/O system.

    Parameters
    ----------
    vehicle : GroundRobotParams, optional
        The robot's constants (``l_ahead`` is read here); defaults by default.
    name : str, optional
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``x, y, z, theta``; inputs ``v`` [m/s] and
        ``omega`` [rad/s].

    Examples
    --------
    >>> import formation_blocks as fb
    >>> fb.ground_robot().state_labels
    ['x', 'y', 'z', 'theta']
    """
    vehicle = check_params(vehicle, GroundRobotParams, "vehicle")
    update, output = _plant_functions()
    return casadi_nlsys(
        update,
        output,
        inputs=GROUND_ROBOT_INPUTS,
        outputs=GROUND_ROBOT_STATES,
        states=GROUND_ROBOT_STATES,
        name=name,
        params=param_values(vehicle, _PLANT_PARAMS),
    )


@lru_cache(maxsize=1)
def _controller_function():
    def law(t, x, u, q):
        x_des, y_des, px, py, theta = u[0], u[1], u[4], u[5], u[6]  # u[2:4]: z_des, psi_des
        ux, uy = q.k_track * (x_des - px), q.k_track * (y_des - py)  # P' = k (P_des - P)
        v = ca.cos(theta) * ux + ca.sin(theta) * uy  # T(theta)^-1, the inverse of (U1)
        omega = (-ca.sin(theta) * ux + ca.cos(theta) * uy) / q.l_ahead
        over = ca.fmax(1.0, ca.fmax(ca.fabs(v) / q.v_max, ca.fabs(omega) / q.omega_max))
        return [v / over, omega / over]  # one factor: P keeps moving towards P_des

    return make_function("ground_robot_controller", law, 0, 7, params=_CONTROLLER_PARAMS)


@renamed_keywords(params="vehicle")
def ground_robot_controller(
    vehicle: GroundRobotParams | None = None, name: str = "ground_robot_controller"
) -> ct.NonlinearIOSystem:
    """Input/output linearisation of the point P with speed and turn-rate limits.

    Parameters
    ----------
    vehicle : GroundRobotParams, optional
        Limits, offset and gain; defaults by default.
    name : str, optional
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Static block, inputs ``x_des, y_des, z_des, psi_des, x, y, theta``
        (``z_des``, ``psi_des`` unused: see the module docstring), outputs
        ``v`` in [-v_max, v_max] and ``omega`` in [-omega_max, omega_max].
    """
    vehicle = check_params(vehicle, GroundRobotParams, "vehicle")
    return casadi_nlsys(
        None,
        _controller_function(),
        inputs=("x_des", "y_des", "z_des", "psi_des", "x", "y", "theta"),
        outputs=GROUND_ROBOT_INPUTS,
        name=name,
        params=param_values(vehicle, _CONTROLLER_PARAMS),
    )


@renamed_keywords(params="vehicle")
def ground_robot_vehicle(
    vehicle: GroundRobotParams | None = None, name: str = "vehicle"
) -> ct.InterconnectedSystem:
    """The closed-loop ground robot, with the interface of every formation vehicle.

    Parameters
    ----------
    vehicle : GroundRobotParams, optional
        The robot's constants; defaults by default.
    name : str, optional
        System name (a formation names it ``vehicle<i>``).

    Returns
    -------
    control.InterconnectedSystem
        Inputs ``x_des, y_des, z_des, psi_des`` [m, rad]; outputs ``x, y, z,
        theta, v, omega``; states ``ground_robot_x`` ... ``ground_robot_theta``.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> fb.ground_robot_vehicle(name="vehicle3").output_labels
    ['x', 'y', 'z', 'theta', 'v', 'omega']
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__} {name!r}")
    vehicle = check_params(vehicle, GroundRobotParams, "vehicle")
    plant = ground_robot(vehicle)
    control = ground_robot_controller(vehicle)
    connections = [[f"ground_robot.{s}", f"ground_robot_controller.{s}"]
                   for s in GROUND_ROBOT_INPUTS]  # fmt: skip
    connections += [[f"ground_robot_controller.{s}", f"ground_robot.{s}"]
                    for s in ("x", "y", "theta")]  # fmt: skip
    return ct.interconnect(
        [plant, control],
        connections=connections,
        inplist=[f"ground_robot_controller.{s}" for s in ("x_des", "y_des", "z_des", "psi_des")],
        inputs=["x_des", "y_des", "z_des", "psi_des"],
        outlist=[f"ground_robot.{s}" for s in GROUND_ROBOT_STATES]
        + [f"ground_robot_controller.{s}" for s in GROUND_ROBOT_INPUTS],
        outputs=list(GROUND_ROBOT_OUTPUTS),
        name=name,
    )


@renamed_keywords(params="vehicle")
def ground_robot_limit_violation(vehicle: GroundRobotParams, velocity, acceleration) -> dict:
    """How far a reference leaves what the robot can follow, per sample.

    The robot's point can be kept on a reference whose horizontal speed is at
    most ``v_max``, whose vertical speed is zero (the robot stays on its plane),
    and whose direction of travel turns at most at ``omega_max``, the turn rate
    of the path (v_x a_y - v_y a_x) / |v_xy|^2. The turn rate counts only where
    the point moves faster than ``l_ahead * omega_max``: slower, (U1) moves it
    in any direction whatever the heading (sideways at l omega), so no turn is
    needed, and a path that reverses at rest is feasible.

    Parameters
    ----------
    vehicle : GroundRobotParams
        The robot's limits.
    velocity, acceleration : array_like, shape (3, N)
        The reference point's velocity [m/s] and acceleration [m/s^2], world frame.

    Returns
    -------
    dict
        ``speed`` (N,) [m/s]: the larger of |v_xy| - v_max and |v_z|, at least 0;
        ``turn_rate`` (N,) [rad/s]: |turn rate| - omega_max, at least 0.
    """
    vehicle = check_params(vehicle, GroundRobotParams, "vehicle")
    v = np.asarray(velocity, dtype=float)
    a = np.asarray(acceleration, dtype=float)
    speed = np.hypot(v[0], v[1])
    over_speed = np.maximum(np.maximum(speed - vehicle.v_max, np.abs(v[2])), 0.0)
    moving = speed > vehicle.l_ahead * vehicle.omega_max
    turn = np.zeros_like(speed)
    turn[moving] = (v[0] * a[1] - v[1] * a[0])[moving] / speed[moving] ** 2
    return {"speed": over_speed, "turn_rate": np.maximum(np.abs(turn) - vehicle.omega_max, 0.0)}


VEHICLE_TYPES = ("quadrotor", "ground_robot")
"""The vehicle types a formation builds by name (``formation_diagram(vehicle_types=...)``)."""


def vehicle_type(vehicle) -> str:
    """``"ground_robot"`` for a vehicle with the robot's states, else ``"quadrotor"``.

    Parameters
    ----------
    vehicle : control.InputOutputSystem
        A formation vehicle (a closed loop from a factory).

    Returns
    -------
    str
        One of :data:`VEHICLE_TYPES`.
    """
    labels = set(getattr(vehicle, "state_labels", ()) or ())
    return "ground_robot" if {"ground_robot_x", "ground_robot_theta"} <= labels else "quadrotor"


def check_vehicle_types(vehicle_types, n: int) -> dict[int, str]:
    """``vehicle_types`` as ``{i: type}`` for the vehicles that are not quadrotors, checked.

    Parameters
    ----------
    vehicle_types : dict or None
        ``{3: "ground_robot"}``: vehicle numbers 1..n to names of :data:`VEHICLE_TYPES`.
    n : int
        Number of vehicles.

    Returns
    -------
    dict
        Only the entries that are not ``"quadrotor"``.

    Raises
    ------
    ValueError
        Naming the entry and the choices.
    """
    out = {}
    for i, kind in dict(vehicle_types or {}).items():
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 1 <= i <= n:
            raise ValueError(f"vehicle_types: key {i!r} must be a vehicle number 1..{n}")
        if kind not in VEHICLE_TYPES:
            raise ValueError(
                f"vehicle_types[{i}] = {kind!r}: choose one of {', '.join(VEHICLE_TYPES)}"
            )
        if kind != "quadrotor":
            out[int(i)] = kind
    return out


def check_ground_robot_place(i: int, r_rel, disturbances=()) -> None:
    """Refuse a ground robot that a formation asks to leave its plane, or to feel wind.

    Parameters
    ----------
    i : int
        The vehicle number.
    r_rel : array_like, shape (3,)
        Its offset in the reference frame [m].
    disturbances : sequence of str
        The formation's disturbances.

    Raises
    ------
    ValueError
        If ``r_rel`` has a z component or a disturbance is given.
    """
    z = float(np.asarray(r_rel, dtype=float)[2])
    if z != 0.0:
        raise ValueError(
            f"vehicle {i} is a ground robot but its offset r_rel,{i} has z = {z:g} m: a ground "
            f"robot stays in the reference frame's x-y plane; give row {i} of the shape z = 0 "
            "or make the vehicle a quadrotor"
        )
    if disturbances:
        raise ValueError(
            f"vehicle {i} is a ground robot: the disturbances {sorted(disturbances)} act on "
            "quadrotors only; leave them out or make every vehicle a quadrotor"
        )
