"""Every vehicle against its own limits (3.61)-(3.66), at the velocity of ERRATA C6."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from formation_blocks.core.renames import renamed_keywords
from formation_blocks.metrics.desired import formation_shape
from formation_blocks.metrics.signals import signal


@renamed_keywords(quad_params="vehicle")
def vehicle_limit_violation(
    response, vehicle=None, limits_velocity: str = "point", shape=None, fleet=None
) -> dict:
    """How far each *vehicle's* required acceleration leaves its own corridor [m/s^2].

    :func:`limit_violation` checks the two bounding-box extremes d_max, d_min
    (4.9) that the thesis controller constrains; they are vehicles only for
    some shapes (the line). This evaluates (4.10) at every vehicle's desired
    offset W_R_R(delta_c) r_rel,i with the controlled reference's
    acceleration ``ddxi_c``, against that vehicle's (3.65)-(3.66) at the
    point's velocity (ERRATA C6), so it cannot be passed by constraining other
    points.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run with the signals ``xi_c``, ``dxi_c`` and ``ddxi_c``.
    vehicle : QuadrotorParams, optional
        Vehicle constants of the limits, for every vehicle; Table 5.2 when None.
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits are evaluated (ERRATA C6).
    shape : array_like (n, 3), optional
        The offsets r_rel,i; read from ``response`` when None.
    fleet : sequence of QuadrotorParams or GroundRobotParams, optional
        Each vehicle's own constants (a mixed fleet); overrides ``vehicle``.
        A ground robot is held to its own limits model instead
        (:func:`~formation_blocks.blocks.ground_robot.ground_robot_limit_violation`:
        the speed [m/s] and turn rate [rad/s] its point's reference asks for).

    Returns
    -------
    dict
        ``max`` [m/s^2], ``over_time`` (per sample, the largest amount) and
        ``per_vehicle`` (each vehicle's largest amount; 0 for a robot), the
        quadrotors'; ``max_speed`` [m/s], ``max_turn_rate`` [rad/s] and their
        ``speed_per_vehicle``, ``turn_rate_per_vehicle`` the robots' (0 for a
        quadrotor).
    """
    from formation_blocks.blocks.ground_robot import (
        GroundRobotParams,
        ground_robot_limit_violation,
    )
    from formation_blocks.blocks.params import QuadrotorParams

    shape = formation_shape(response) if shape is None else np.asarray(shape, dtype=float)
    n = len(shape)
    fleet = list(fleet) if fleet else [vehicle or QuadrotorParams()] * n
    if len(fleet) != n:
        raise ValueError(f"fleet has {len(fleet)} vehicles, the response {n}: one per vehicle")
    xi, dxi = signal(response, "xi_c", 6), signal(response, "dxi_c", 6)
    ddxi = signal(response, "ddxi_c", 6)
    npts = xi.shape[1]
    # (4.10) and the point velocity (C6) are affine in the offset d: their values at
    # d = 0, e1, e2, e3 (one CasADi evaluation per sample and point) give every vehicle's
    a0, A, v0, B = _affine_kinematics(xi, dxi, ddxi)
    (R,) = _evaluate(_rotation_map(npts), (xi[3:6],), (9,))
    R = R.reshape(3, 3, npts, order="F")
    d = _apply(R, shape[:, :, None])  # W_R_R(delta_c) r_rel,i, (4.5)
    a = a0[None] + _apply(A, d)
    v = v0[None] + _apply(B, d)
    velocity = {"point": v, "origin": np.broadcast_to(dxi[None, 0:3], v.shape),
                "zero": np.zeros_like(v)}[limits_velocity]  # fmt: skip
    over = np.zeros((n, npts))
    speed, turn = np.zeros((n, npts)), np.zeros((n, npts))
    for q in dict.fromkeys(fleet):  # each distinct set of constants once
        rows = [k for k, other in enumerate(fleet) if other == q]
        if isinstance(q, GroundRobotParams):  # its own limits model: speed and turn rate
            for k in rows:
                robot = ground_robot_limit_violation(q, v[k], a[k])
                speed[k], turn[k] = robot["speed"], robot["turn_rate"]
            continue
        hi, lo = _limits_at(q, velocity[rows])
        ak = a[rows]
        over[rows] = np.maximum(np.maximum(ak - hi, lo - ak), 0.0).max(axis=1)
    over_time = over.max(axis=0) if n else np.zeros(npts)
    return {
        "max": float(over_time.max(initial=0.0)),
        "over_time": over_time,
        "per_vehicle": over.max(axis=1, initial=0.0).tolist(),
        "max_speed": float(speed.max(initial=0.0)),
        "max_turn_rate": float(turn.max(initial=0.0)),
        "speed_per_vehicle": speed.max(axis=1, initial=0.0).tolist(),
        "turn_rate_per_vehicle": turn.max(axis=1, initial=0.0).tolist(),
    }


def _affine_kinematics(xi, dxi, ddxi):
    """(4.10) and the point velocity as ``a = a0 + A d``, ``v = v0 + B d`` per sample.

    Both are affine in the world-frame offset d (a = r_c'' + omega' x d + omega x
    (omega x d), v = r_c' + omega x d): the one definition evaluated once per sample at
    d = 0 gives a0, v0 and the omega, omega' it uses, and A = [omega']_x + [omega]_x^2,
    B = [omega]_x (3, 3, N) are those cross products as matrices.
    """
    npts = xi.shape[1]
    a0, v0, omega, omega_dot = _evaluate(
        _kinematics_map(npts), (xi, dxi, ddxi, np.zeros((3, npts))), (3, 3, 3, 3)
    )
    B = _cross_matrices(omega)
    A = _cross_matrices(omega_dot) + np.einsum("ijt,jkt->ikt", B, B)
    return a0, A, v0, B


def _apply(M: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``M d`` per vehicle and sample: M (3, 3, N), d (n, 3, N) -> (n, 3, N).

    The three products summed in order, as ``einsum("ikt,nkt->nit")`` sums them,
    without its general loop; ``d`` may be (n, 3, 1), the same offsets at every sample.
    """
    return (
        M[:, 0][None] * d[:, 0, None]
        + M[:, 1][None] * d[:, 1, None]
        + M[:, 2][None] * d[:, 2, None]
    )


def _cross_matrices(w: np.ndarray) -> np.ndarray:
    """[w]_x per column of ``w`` (3, N): ``[w]_x d = w x d``, shaped (3, 3, N)."""
    out = np.zeros((3, 3, w.shape[1]))
    out[0, 1], out[0, 2], out[1, 2] = -w[2], w[1], -w[0]
    out[1, 0], out[2, 0], out[2, 1] = w[2], -w[1], w[0]
    return out


def _evaluate(fun: ca.Function, args, rows) -> list[np.ndarray]:
    """``fun`` (a map over N columns) on numpy arrays through a CasADi buffer: no DM.

    ``args`` are (rows, N) arrays; the outputs come back as (rows[k], N) arrays.
    """
    buffer, evaluate = fun.buffer()
    ins = [np.asfortranarray(a, dtype=float) for a in args]  # each column after the other
    outs = [np.empty((r, fun.size2_out(k)), order="F") for k, r in enumerate(rows)]
    for k, a in enumerate(ins):
        buffer.set_arg(k, memoryview(a.reshape(-1, order="F")))
    for k, o in enumerate(outs):
        buffer.set_res(k, memoryview(o.reshape(-1, order="F")))
    evaluate()
    if buffer.ret():
        raise RuntimeError(f"evaluating {fun.name()} failed")
    return outs


@lru_cache(maxsize=8)
def _kinematics_map(count: int) -> ca.Function:
    """(4.10) over ``count`` samples, built once per run length."""
    from formation_blocks.blocks.reference import required_acceleration_function

    return required_acceleration_function().map(count)


@lru_cache(maxsize=8)
def _rotation_map(npts: int) -> ca.Function:
    from formation_blocks.core.rotations import rotation_matrix

    delta = ca.SX.sym("delta", 3)
    R = ca.Function("W_R_R", [delta], [ca.reshape(rotation_matrix(delta), 9, 1)])
    return R.map(npts)


def _limits_at(quad_params, velocity: np.ndarray):
    """(3.65)-(3.66) of one vehicle at velocities (m, 3, N), from the one definition.

    The limits are affine in w = v|v| per axis (the drag (3.11)), so their values at
    v = 0 and v = e_k give them exactly for every velocity.
    """
    from formation_blocks.blocks.vehicle import acceleration_limits

    hi, lo = acceleration_limits(quad_params, np.concatenate([np.zeros((3, 1)), np.eye(3)], 1))
    slope_hi = np.diag(hi[:, 1:] - hi[:, :1])[None, :, None]  # d a_pos,k / d w_k
    slope_lo = np.diag(lo[:, 1:] - lo[:, :1])[None, :, None]
    w = velocity * np.abs(velocity)
    return hi[None, :, :1] + slope_hi * w, lo[None, :, :1] + slope_lo * w
