"""The quadrotor: Newton-Euler model (3.29)-(3.34) and its acceleration limits.

Block ``quadrotor``
    states   x y z phi theta psi xdot ydot zdot phidot thetadot psidot
    inputs   u1 (total thrust f_t [N]), u2 u3 u4 (roll, pitch, yaw angular
             accelerations [rad/s^2], (3.28)); with ``disturbances=("wind",)``
             also wind[0] wind[1] wind[2] (:data:`VEHICLE_DISTURBANCES`)
    outputs  the 12 states

Disturbances and other extra inputs of the vehicle are declared once, in
:data:`VEHICLE_DISTURBANCES`: the quadrotor takes the declared inputs when asked
(``quadrotor(disturbances=...)``), :func:`~formation_blocks.closed_loop_vehicle`
passes them through under the same names, and
:func:`~formation_blocks.formation_diagram` wires each vehicle's from one source
block per vehicle (``disturbances={"wind": fb.WindSettings(...)}``). Without
them the quadrotor is exactly the thesis's (3.29)-(3.34).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from types import MappingProxyType

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.params import QuadrotorParams, check_params, param_values
from formation_blocks.core.block import casadi_nlsys, make_function
from formation_blocks.core.renames import renamed_keywords

__all__ = [
    "QUADROTOR_STATES",
    "QUADROTOR_INPUTS",
    "QUADROTOR_PARAMS",
    "VEHICLE_DISTURBANCES",
    "quadrotor",
    "drag_acceleration",
    "acceleration_limits",
    "acceleration_limits_function",
    "terminal_velocities",
]

QUADROTOR_STATES = (
    "x", "y", "z", "phi", "theta", "psi",
    "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot",
)  # fmt: skip
QUADROTOR_INPUTS = ("u1", "u2", "u3", "u4")

VEHICLE_DISTURBANCES: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "wind": ("wind[0]", "wind[1]", "wind[2]"),  # air velocity, world frame [m/s]: drag on v - w
})  # fmt: skip
"""Extra inputs of the quadrotor, by disturbance name: the one place they are declared.

Each name lists the quadrotor's input signals; :func:`_quadrotor_rhs` reads them
(``d["wind"]``), and the vehicle and the formation wire them by these names.
"""


def drag_acceleration(params: QuadrotorParams, velocity):
    """Quadratic drag divided by mass, K_aer [v|v|] / m, (3.11)-(3.12).

    Works on CasADi symbols and on numbers (returns the same kind).

    Parameters
    ----------
    params : QuadrotorParams
        Mass and drag constants.
    velocity : array_like or casadi vector
        Velocity [m/s], 3 components first (numbers may carry more axes).

    Returns
    -------
    numpy.ndarray or casadi vector
        Drag acceleration [m/s^2], same shape as ``velocity``.
    """
    k = (params.k_aer_x, params.k_aer_y, params.k_aer_z)
    if isinstance(velocity, ca.SX | ca.MX | ca.DM):
        return ca.vertcat(
            *[k[i] * velocity[i] * ca.fabs(velocity[i]) / params.m for i in range(3)]
        )
    v = np.asarray(velocity, dtype=float)
    return np.asarray(k).reshape((3,) + (1,) * (v.ndim - 1)) * v * np.abs(v) / params.m


def _quadrotor_rhs(params: QuadrotorParams, disturbances: tuple[str, ...] = ()):
    def rhs(t, x, u):
        phi, theta, psi = x[3], x[4], x[5]
        vel = x[6:9]
        u1 = u[0]
        d, pos = {}, len(QUADROTOR_INPUTS)  # the declared disturbance inputs after u1..u4
        for key in disturbances:
            size = len(VEHICLE_DISTURBANCES[key])
            d[key], pos = u[pos : pos + size], pos + size
        # (3.11): drag on the velocity relative to the air, v - w (v without wind)
        drag = drag_acceleration(params, vel - d["wind"] if "wind" in d else vel)
        # (3.29)-(3.31) translational dynamics in the world frame, W_R_B from (3.3)
        xddot = (
            u1 / params.m * (ca.sin(phi) * ca.sin(psi) + ca.cos(phi) * ca.cos(psi) * ca.sin(theta))
            - drag[0]
        )  # noqa: E501
        yddot = (
            u1 / params.m * (ca.cos(phi) * ca.sin(theta) * ca.sin(psi) - ca.cos(psi) * ca.sin(phi))
            - drag[1]
        )  # noqa: E501
        zddot = u1 / params.m * ca.cos(theta) * ca.cos(phi) - params.g - drag[2]
        # (3.32)-(3.34) small-angle rotational dynamics
        return ca.vertcat(x[6:12], xddot, yddot, zddot, u[1], u[2], u[3])

    return rhs


QUADROTOR_PARAMS = ("m", "g", "k_aer_x", "k_aer_y", "k_aer_z")
"""The python-control params of ``quadrotor`` (fields of :class:`QuadrotorParams`)."""


def _check_disturbances(disturbances) -> tuple[str, ...]:
    """The disturbance names, checked against :data:`VEHICLE_DISTURBANCES`."""
    if isinstance(disturbances, str):
        disturbances = (disturbances,)
    names = tuple(disturbances or ())
    unknown = [d for d in names if d not in VEHICLE_DISTURBANCES]
    if unknown or len(set(names)) != len(names):
        raise ValueError(
            f"disturbances = {list(names)}: each at most once, from "
            f"{sorted(VEHICLE_DISTURBANCES)} (declared in vehicle_model.VEHICLE_DISTURBANCES)"
        )
    return names


def disturbance_inputs(disturbances=()) -> tuple[str, ...]:
    """The quadrotor's input signals for ``disturbances``, in order.

    Parameters
    ----------
    disturbances : sequence of str
        Names of :data:`VEHICLE_DISTURBANCES`.

    Returns
    -------
    tuple of str
        E.g. ``("wind[0]", "wind[1]", "wind[2]")``.
    """
    return tuple(s for d in _check_disturbances(disturbances) for s in VEHICLE_DISTURBANCES[d])


@lru_cache(maxsize=8)
def _quadrotor_functions(disturbances: tuple[str, ...] = ()):
    """(t, x, u, p) functions shared by every quadrotor; p = QUADROTOR_PARAMS."""
    nu = len(QUADROTOR_INPUTS) + len(disturbance_inputs(disturbances))
    update = make_function(
        "quadrotor_update",
        lambda t, x, u, q: _quadrotor_rhs(q, disturbances)(t, x, u),
        12,
        nu,
        params=QUADROTOR_PARAMS,
    )
    output = make_function(
        "quadrotor_output", lambda t, x, u, q: x, 12, nu, params=QUADROTOR_PARAMS
    )
    return update, output


@renamed_keywords(params="vehicle")
def quadrotor(
    vehicle: QuadrotorParams | None = None, name: str = "quadrotor", disturbances=()
) -> ct.NonlinearIOSystem:
    """The quadrotor model (3.29)-(3.34) as an I/O system.

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
        Physical constants; Table 5.2 by default.
    name : str, optional
        System name.
    disturbances : sequence of str, optional
        Disturbance inputs to add, names of :data:`VEHICLE_DISTURBANCES`
        (``("wind",)``: inputs ``wind[0..2]``, the drag acting on v - w).

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``x, y, z, phi, theta, psi`` and their rates
        ``xdot ... psidot``; inputs ``u1`` (thrust [N]) and ``u2, u3, u4``
        (angular accelerations [rad/s^2]), then the disturbance inputs.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> quad = fb.quadrotor()
    >>> quad.input_labels
    ['u1', 'u2', 'u3', 'u4']
    """
    vehicle = check_params(vehicle, QuadrotorParams, "vehicle")
    disturbances = _check_disturbances(disturbances)
    update, output = _quadrotor_functions(disturbances)
    return casadi_nlsys(
        update,
        output,
        inputs=QUADROTOR_INPUTS + disturbance_inputs(disturbances),
        outputs=QUADROTOR_STATES,
        states=QUADROTOR_STATES,
        name=name,
        params=param_values(vehicle, QUADROTOR_PARAMS),
    )


LIMIT_PARAMS = QUADROTOR_PARAMS + ("theta_max", "phi_max", "ft_max")
"""The QuadrotorParams fields the limits (3.61)-(3.66) depend on."""


def _limits_expr(params: QuadrotorParams, v):
    """(3.61)-(3.66): a_quadpos and a_quadneg at world-frame velocity ``v``."""
    drag = drag_acceleration(params, v)
    ax = params.g * ca.tan(params.theta_max)  # (3.63)
    ay = params.g * ca.tan(params.phi_max) / ca.cos(params.theta_max)  # (3.64)
    z_max = params.ft_max / params.m - params.g  # (3.61) at f_t,max
    z_min = -params.g  # (3.62) at f_t,min = 0
    a_pos = ca.vertcat(ax, ay, z_max) - drag  # (3.65)
    a_neg = ca.vertcat(-ax, -ay, z_min) - drag  # (3.66)
    return a_pos, a_neg


@lru_cache(maxsize=64)
def acceleration_limits_function(params: QuadrotorParams) -> ca.Function:
    """CasADi function ``v -> (a_quadpos, a_quadneg)``, (3.61)-(3.66)."""
    v = ca.SX.sym("v", 3)
    a_pos, a_neg = _limits_expr(params, v)
    return ca.Function("acceleration_limits", [v], [a_pos, a_neg], ["v"], ["a_pos", "a_neg"])


@renamed_keywords(params="vehicle")
def acceleration_limits(vehicle: QuadrotorParams | None = None, velocity=(0.0, 0.0, 0.0)):
    """Acceleration corridor of a quadrotor, (3.61)-(3.66).

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
        Physical constants; Table 5.2 by default.
    velocity : array_like, shape (3,) or (3, N)
        World-frame velocity [m/s]; zero gives the constant limits of Table 5.1.

    Returns
    -------
    a_pos, a_neg : ndarray
        Largest and smallest achievable acceleration per axis [m/s^2], same
        shape as ``velocity``.
    """
    vehicle = check_params(vehicle, QuadrotorParams, "vehicle")
    v = np.asarray(velocity, dtype=float)
    f = acceleration_limits_function(vehicle)
    flat = v.reshape(3, -1)
    a_pos, a_neg = f.map(flat.shape[1])(flat)
    return np.asarray(a_pos).reshape(v.shape), np.asarray(a_neg).reshape(v.shape)


@renamed_keywords(params="vehicle")
def terminal_velocities(vehicle: QuadrotorParams | None = None) -> dict[str, float]:
    """Speeds at which drag cancels the largest acceleration, from (3.61)-(3.64).

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
        Table 5.2 by default.

    Returns
    -------
    dict
        ``x``, ``y`` (full tilt), ``z_up`` (full thrust), ``z_down`` (no
        thrust), in m/s, all positive.
    """
    vehicle = check_params(vehicle, QuadrotorParams, "vehicle")
    a_pos, a_neg = acceleration_limits(vehicle)
    k = (vehicle.k_aer_x, vehicle.k_aer_y, vehicle.k_aer_z)

    def speed(accel, kk):
        return float(np.sqrt(abs(accel) * vehicle.m / kk)) if kk > 0 else float("inf")

    return {
        "x": speed(a_pos[0], k[0]),
        "y": speed(a_pos[1], k[1]),
        "z_up": speed(a_pos[2], k[2]),
        "z_down": speed(a_neg[2], k[2]),
    }
