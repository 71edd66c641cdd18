"""Cascaded PD control of one quadrotor (Section 3.4) and the closed loop of Figure 3.4.

Blocks (all static, CasADi-backed)::

    altitude_yaw_controller  z_des psi_des z zdot psi psidot phi theta -> u1 u4
    attitude_controller      phi_des theta_des phi theta phidot thetadot -> u2 u3
    position_controller      x_des y_des x y xdot ydot -> theta_des phi_des

Wiring (:func:`closed_loop_vehicle`)::

    x_des,y_des --> [position_controller] --theta_des,phi_des--> [attitude_controller] --u2,u3--+
                          ^                                                                    v
    z_des,psi_des ----------------------> [altitude_yaw_controller] --u1,u4--------------> [quadrotor] --> 12 states
                          |_____________________________ states ____________________________________|
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from functools import lru_cache
from types import MappingProxyType

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.params import (
    QuadrotorParams,
    VehicleGains,
    check_params,
    param_values,
)
from formation_blocks.blocks.vehicle import (
    QUADROTOR_STATES,
    _check_disturbances,
    disturbance_inputs,
    quadrotor,
)
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.block import (
    SymbolicBlock,
    _shallow_copy,
    attach,
    casadi_nlsys,
    make_function,
)
from formation_blocks.core.ctcompat import current_params, evaluate, set_params, update_params
from formation_blocks.core.insert import insert_blocks
from formation_blocks.core.renames import renamed_keywords

__all__ = [
    "altitude_yaw_controller",
    "attitude_controller",
    "position_controller",
    "closed_loop_vehicle",
    "VEHICLE_INPUTS",
    "VEHICLE_SIGNALS",
]

VEHICLE_INPUTS = ("x_des", "y_des", "z_des", "psi_des")

_COMMANDS = {
    "u1": "altitude_yaw_controller.u1",
    "u2": "attitude_controller.u2",
    "u3": "attitude_controller.u3",
    "u4": "altitude_yaw_controller.u4",
    "theta_des": "position_controller.theta_des",
    "phi_des": "position_controller.phi_des",
}
VEHICLE_SIGNALS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "f_t": (_COMMANDS["u1"],),  # the thrust command, u1 of (3.35)
    **{name: (src,) for name, src in _COMMANDS.items()},
    "u": tuple(_COMMANDS[f"u{k}"] for k in range(1, 5)),  # all four commands
    "tilt_des": (_COMMANDS["theta_des"], _COMMANDS["phi_des"]),  # (3.51) and (3.60)
    **{s: (f"quadrotor.{s}",) for s in QUADROTOR_STATES},  # what the controllers measure
    "position": tuple(f"quadrotor.{s}" for s in ("x", "y", "z")),
    "attitude": tuple(f"quadrotor.{s}" for s in ("phi", "theta", "psi")),
    "velocity": tuple(f"quadrotor.{s}" for s in ("xdot", "ydot", "zdot")),
    "rates": tuple(f"quadrotor.{s}" for s in ("phidot", "thetadot", "psidot")),
})  # fmt: skip
"""The signals of Figure 3.4 that ``closed_loop_vehicle(insert=...)`` can put a block on.

Each name stands for the controller or quadrotor outputs listed, in order
(its width is their count): ``f_t`` (= ``u1``, the thrust [N]), ``u2`` ...
``u4``, ``u`` (all four), ``theta_des``, ``phi_des``, ``tilt_des`` (both), each
quadrotor state as the controllers measure it (``z``, ``zdot``, ...) and the
groups ``position``, ``attitude``, ``velocity``, ``rates``.
"""


def _clip(value, bound):
    return ca.fmin(ca.fmax(value, -bound), bound)


ALTITUDE_YAW_PARAMS = ("m", "g", "ft_max", "k1z", "k2z", "k1psi", "k2psi")
ATTITUDE_PARAMS = ("k1phi", "k2phi", "k1theta", "k2theta")
POSITION_PARAMS = ("theta_max", "phi_max", "k1x", "k2x", "k1y", "k2y")
"""python-control params of the three controllers: fields of QuadrotorParams / VehicleGains."""


def _values(params: QuadrotorParams, gains: VehicleGains, names) -> dict[str, float]:
    return param_values((params, gains), names)  # checked by their rules at call time too


@lru_cache(maxsize=1)
def _altitude_yaw_function() -> ca.Function:
    def law(t, x, u, q):
        params = gains = q  # the named parameters, symbolic
        z_des, psi_des, z, zdot, psi, psidot, phi, theta = (u[i] for i in range(8))
        u1_tilde = gains.k1z * (z_des - z) - gains.k2z * zdot  # (3.36)
        u1 = (u1_tilde + params.m * params.g) / (ca.cos(theta) * ca.cos(phi))  # (3.35)
        u1 = ca.fmin(ca.fmax(u1, 0.0), params.ft_max)  # ERRATA C3: 0 <= f_t <= f_t,max
        u4 = gains.k1psi * (psi_des - psi) - gains.k2psi * psidot  # (3.40)
        return [u1, u4]

    return make_function("altitude_yaw_controller", law, 0, 8, params=ALTITUDE_YAW_PARAMS)


@renamed_keywords(params="vehicle")
def altitude_yaw_controller(
    vehicle: QuadrotorParams | None = None,
    gains: VehicleGains | None = None,
    name: str = "altitude_yaw_controller",
) -> ct.NonlinearIOSystem:
    """Altitude PD with feedback linearization (3.35)-(3.36) and yaw PD (3.40).

    The thrust ``u1`` is clipped to [0, f_t,max] after the feedback
    linearization (ERRATA C3).

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
    gains : VehicleGains, optional
    name : str, optional

    Returns
    -------
    control.NonlinearIOSystem
        Static block, inputs ``z_des, psi_des, z, zdot, psi, psidot, phi,
        theta``, outputs ``u1`` [N] and ``u4`` [rad/s^2].
    """
    vehicle = check_params(vehicle, QuadrotorParams, "vehicle")
    gains = check_params(gains, VehicleGains, "gains")
    return casadi_nlsys(
        None,
        _altitude_yaw_function(),
        inputs=["z_des", "psi_des", "z", "zdot", "psi", "psidot", "phi", "theta"],
        outputs=["u1", "u4"],
        name=name,
        params=_values(vehicle, gains, ALTITUDE_YAW_PARAMS),
    )


@lru_cache(maxsize=1)
def _attitude_function() -> ca.Function:
    def law(t, x, u, gains):
        phi_des, theta_des, phi, theta, phidot, thetadot = (u[i] for i in range(6))
        u2 = gains.k1phi * (phi_des - phi) - gains.k2phi * phidot  # (3.59), ERRATA E2
        u3 = gains.k1theta * (theta_des - theta) - gains.k2theta * thetadot  # (3.50)
        return [u2, u3]

    return make_function("attitude_controller", law, 0, 6, params=ATTITUDE_PARAMS)


def attitude_controller(
    gains: VehicleGains | None = None, name: str = "attitude_controller"
) -> ct.NonlinearIOSystem:
    """Inner attitude loops: roll PD (3.59, ERRATA E2) and pitch PD (3.50).

    Parameters
    ----------
    gains : VehicleGains, optional
        Table 5.2 by default.
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static block, inputs ``phi_des, theta_des, phi, theta, phidot,
        thetadot``, outputs ``u2, u3`` [rad/s^2].
    """
    gains = check_params(gains, VehicleGains, "gains")
    return casadi_nlsys(
        None,
        _attitude_function(),
        inputs=["phi_des", "theta_des", "phi", "theta", "phidot", "thetadot"],
        outputs=["u2", "u3"],
        name=name,
        params=_values(None, gains, ATTITUDE_PARAMS),
    )


@lru_cache(maxsize=1)
def _position_function() -> ca.Function:
    def law(t, x, u, q):
        params = gains = q
        x_des, y_des, px, py, xdot, ydot = (u[i] for i in range(6))
        theta_des = gains.k1x * (x_des - px) - gains.k2x * xdot  # (3.51)
        phi_des = -(gains.k1y * (y_des - py) - gains.k2y * ydot)  # (3.60), ERRATA E3
        # tilt commands limited to keep (3.43), (3.52) valid (ERRATA C3)
        return [_clip(theta_des, params.theta_max), _clip(phi_des, params.phi_max)]

    return make_function("position_controller", law, 0, 6, params=POSITION_PARAMS)


@renamed_keywords(params="vehicle")
def position_controller(
    vehicle: QuadrotorParams | None = None,
    gains: VehicleGains | None = None,
    name: str = "position_controller",
) -> ct.NonlinearIOSystem:
    """Outer position loops (3.51) and (3.60, ERRATA E3), tilt commands clipped.

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
        Table 5.2 by default (the tilt limits).
    gains : VehicleGains, optional
        Table 5.2 by default.
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static block, inputs ``x_des, y_des, x, y, xdot, ydot``, outputs
        ``theta_des`` in [-theta_max, theta_max] and ``phi_des`` in
        [-phi_max, phi_max] [rad].
    """
    vehicle = check_params(vehicle, QuadrotorParams, "vehicle")
    gains = check_params(gains, VehicleGains, "gains")
    return casadi_nlsys(
        None,
        _position_function(),
        inputs=["x_des", "y_des", "x", "y", "xdot", "ydot"],
        outputs=["theta_des", "phi_des"],
        name=name,
        params=_values(vehicle, gains, POSITION_PARAMS),
    )


def _wire_vehicle(
    params: QuadrotorParams, gains: VehicleGains, name: str, disturbances=(), insert=None
):
    plant = quadrotor(params, disturbances=disturbances)
    extra = list(disturbance_inputs(disturbances))  # passed through under the same names
    alt = altitude_yaw_controller(params, gains)
    att = attitude_controller(gains)
    pos = position_controller(params, gains)
    state = {s: f"quadrotor.{s}" for s in QUADROTOR_STATES}
    connections = [
        ["quadrotor.u1", "altitude_yaw_controller.u1"],
        ["quadrotor.u2", "attitude_controller.u2"],
        ["quadrotor.u3", "attitude_controller.u3"],
        ["quadrotor.u4", "altitude_yaw_controller.u4"],
        ["attitude_controller.phi_des", "position_controller.phi_des"],
        ["attitude_controller.theta_des", "position_controller.theta_des"],
    ]
    for block, signals in (
        ("altitude_yaw_controller", ["z", "zdot", "psi", "psidot", "phi", "theta"]),
        ("attitude_controller", ["phi", "theta", "phidot", "thetadot"]),
        ("position_controller", ["x", "y", "xdot", "ydot"]),
    ):
        connections += [[f"{block}.{s}", state[s]] for s in signals]
    blocks, connections = insert_blocks(
        [plant, alt, att, pos], connections, insert, VEHICLE_SIGNALS, name
    )
    return ct.interconnect(
        blocks,
        connections=connections,
        inplist=[
            "position_controller.x_des",
            "position_controller.y_des",
            "altitude_yaw_controller.z_des",
            "altitude_yaw_controller.psi_des",
            *[f"quadrotor.{signal}" for signal in extra],
        ],
        inputs=[*VEHICLE_INPUTS, *extra],
        outlist=[state[s] for s in QUADROTOR_STATES],
        outputs=list(QUADROTOR_STATES),
        name=name,
    )


@lru_cache(maxsize=8)
def _vehicle_template(disturbances: tuple[str, ...] = ()) -> SymbolicBlock:
    """The composed closed loop, shared by every vehicle (parameters are inputs)."""
    return symbolic_block(
        _wire_vehicle(QuadrotorParams(), VehicleGains(), "vehicle_template", disturbances)
    )


def _vehicle_block(params: QuadrotorParams | None = None, gains: VehicleGains | None = None):
    """The shared closed loop with ``params``/``gains`` as its default parameter vector."""
    template = _vehicle_template()
    if params is None and gains is None:
        return template
    sys = _wire_vehicle(params or QuadrotorParams(), gains or VehicleGains(), "vehicle_template")
    default = np.concatenate([symbolic_block(s).param_default for s in sys.syslist])
    return dataclasses.replace(template, param_default=default)


@renamed_keywords(params="vehicle")
def closed_loop_vehicle(
    vehicle: QuadrotorParams | None = None,
    gains: VehicleGains | None = None,
    name: str = "vehicle",
    disturbances=(),
    insert: dict | None = None,
) -> ct.InterconnectedSystem:
    """The closed-loop vehicle of Figure 3.4, wired with ``ct.interconnect``.

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
        Physical constants; Table 5.2 by default.
    gains : VehicleGains, optional
        Controller gains; Table 5.2 by default.
    name : str, optional
        System name.
    disturbances : sequence of str, optional
        Disturbance inputs of the quadrotor to pass through
        (:data:`~formation_blocks.blocks.vehicle.VEHICLE_DISTURBANCES`, e.g.
        ``("wind",)``); none by default.
    insert : dict, optional
        Blocks to put on signals of the loop, ``{signal: block}`` with
        ``signal`` a name of :data:`VEHICLE_SIGNALS`: ``{"f_t": lag}`` puts
        ``lag`` between the altitude controller and the rotors. The block has
        as many inputs and outputs as the signal is wide (``f_t``: one, in
        N); whatever read the signal reads the block's output instead. On a
        measured state (``{"z": sensor}``) the controllers read the block; the
        vehicle's outputs stay the quadrotor's true states. Each block is
        copied, so one block serves a fleet; its states join the vehicle's
        (``<block>_<state>``), and their equilibrium is found by
        :func:`~formation_blocks.core.linearization.operating_point`.

    Returns
    -------
    control.InterconnectedSystem
        Inputs ``x_des, y_des, z_des, psi_des`` [m, rad], then the
        disturbance inputs (``wind[0..2]`` [m/s]); outputs the 12
        quadrotor states; states ``quadrotor_x`` ... ``quadrotor_psidot``,
        then those of the inserted blocks.

    Raises
    ------
    ValueError
        If an ``insert`` signal is not in :data:`VEHICLE_SIGNALS` (the message
        lists them) or a block's input or output count is not its width.

    Examples
    --------
    >>> import control as ct, numpy as np
    >>> import formation_blocks as fb
    >>> veh = fb.closed_loop_vehicle()
    >>> x0, u0 = ct.find_eqpt(veh, np.zeros(12), np.zeros(4))
    >>> lin = ct.linearize(veh, x0, u0)
    >>> bool(np.all(lin.poles().real < 0))
    True

    A first-order thrust lag, and the hover thrust m g it holds at rest:

    >>> lag = ct.nlsys(lambda t, f, u, p: (u[0] - f[0]) / 0.05, None,
    ...                inputs=["f_cmd"], outputs=["f"], states=["f"], name="thrust_lag")
    >>> lagged = fb.closed_loop_vehicle(insert={"f_t": lag})
    >>> lagged.state_labels[-1]
    'thrust_lag_f'
    >>> hover = fb.operating_point(lagged, np.zeros(13), np.zeros(4))
    >>> round(float(hover.states[-1]), 4)  # m g [N]
    4.4145
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__} {name!r}")
    return vehicle_stamper(vehicle, gains, disturbances, insert)(name)


@renamed_keywords(params="vehicle")
def vehicle_stamper(vehicle=None, gains=None, disturbances=(), insert=None):
    """``name -> closed_loop_vehicle(vehicle, gains, name, disturbances, insert)``, checked once.

    A fleet of n vehicles checks the parameters and finds the wired prototype once,
    then stamps each vehicle from it (:func:`formation_blocks.formation_diagram`).

    Parameters
    ----------
    vehicle, gains, disturbances, insert : optional
        As for :func:`closed_loop_vehicle`.

    Returns
    -------
    callable
        ``stamp(name)``, the vehicle called ``name``: a new system each call.
    """
    vehicle = check_params(vehicle, QuadrotorParams, "vehicle")
    gains = check_params(gains, VehicleGains, "gains")
    disturbances = _check_disturbances(disturbances)
    if insert:  # wired per vehicle (the blocks are the caller's); checked now, once
        insert = dict(insert)
        _wire_vehicle(vehicle, gains, "vehicle", disturbances, insert)
        return functools.partial(_wire_vehicle, vehicle, gains, disturbances=disturbances,
                                 insert=insert)  # fmt: skip
    proto = _vehicle_prototype(vehicle, gains, disturbances)
    return functools.partial(_stamp, proto)


@lru_cache(maxsize=16)
def _vehicle_prototype(
    params: QuadrotorParams, gains: VehicleGains, disturbances: tuple[str, ...] = ()
) -> ct.InterconnectedSystem:
    """The closed loop wired once per (params, gains, disturbances); vehicles stamped from it."""
    sys = _wire_vehicle(params, gains, "vehicle", disturbances)
    template = _vehicle_template(disturbances)
    default = np.concatenate([symbolic_block(s).param_default for s in sys.syslist])
    attach(sys, dataclasses.replace(template, param_default=default))
    return sys


def _stamp(proto: ct.InterconnectedSystem, name: str) -> ct.InterconnectedSystem:
    """A vehicle from the wired prototype: what ``_wire_vehicle`` would build, at once.

    ``ct.interconnect`` parses every connection again for each of n vehicles
    (a third of building n = 1000). The copy shares what is never
    changed (the wiring matrices, the signal indices, the CasADi functions)
    and has its own subsystem objects and ``params`` dicts, and update and
    output callbacks bound to itself, so a parameter changed on one vehicle
    reaches that vehicle only.
    """
    new = _shallow_copy(proto)
    new.syslist = [_shallow_copy(s) for s in proto.syslist]
    for sub, old in zip(new.syslist, proto.syslist, strict=True):
        set_params(sub, old.params, current_params(old))
    set_params(new, proto.params, current_params(proto))
    new.name = name

    def updfcn(t, x, u, params):  # as ct.InterconnectedSystem binds them, to ``new``
        update_params(new, params)
        return evaluate(new, "rhs", t, x, u)

    def outfcn(t, x, u, params):
        update_params(new, params)
        return evaluate(new, "out", t, x, u)

    new.updfcn, new.outfcn = updfcn, outfcn
    return new
