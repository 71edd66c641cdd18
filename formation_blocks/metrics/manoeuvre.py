"""Whether and when the manoeuvre is flown: the lag behind the commanded frame,
completion (three and six degrees of freedom), the final pose."""

from __future__ import annotations

import math

import numpy as np

from formation_blocks.metrics.desired import _reference_errors, formation_shape
from formation_blocks.metrics.signals import J_START, _integral, _running_integral, signal

COMPLETION_POSITION_TOL = 0.1
"""A manoeuvre counts as complete when the reference origin r_c is this close
to the commanded one on every axis [m] (|z_c - 24 m| <= 0.1 m)."""
COMPLETION_ATTITUDE_TOL = 0.01 * math.pi / 2
"""... and every Euler angle this close [rad] (alpha >= 0.99 pi/2)."""
DRIFT_HORIZON = 10.0
"""A completed frame must not drift out of the tolerances within this time [s]: its rate
errors stay within COMPLETION_POSITION_TOL / DRIFT_HORIZON [m/s] and
COMPLETION_ATTITUDE_TOL / DRIFT_HORIZON [rad/s] (:func:`six_dof_completion`)."""


MANOEUVRE_KEYS = (
    "J_ref",
    "completion_time",
    "final_pose_error",
    "final_position_error",
    "final_attitude_error",
    "completion_tolerance_m",
    "completion_tolerance_rad",
    "completion_time_6dof",
    "final_speed_error",
    "final_turn_rate_error",
)
"""Keys :func:`manoeuvre_metrics` adds to every run's metrics."""
MANOEUVRE_UNITS = {
    "J_ref": "m s (from 0.5 s, weighted as J_total)",
    "completion_time": "s (null: not completed within the run)",
    "final_pose_error": "m (sum over vehicles of the L1 desired-position error)",
    "final_position_error": "m",
    "final_attitude_error": "rad",
    "completion_tolerance_m": "m",
    "completion_tolerance_rad": "rad",
    "completion_time_6dof": "s (as completion_time, and every rate error of xi_contr within "
    "the tolerances per DRIFT_HORIZON s from then on: no drift about any axis; null: never)",
    "final_speed_error": "m/s (largest |r_c' - r_c'^r| at the last sample)",
    "final_turn_rate_error": "rad/s (largest |delta' - delta'^r| at the last sample)",
}
"""Units of the :data:`MANOEUVRE_KEYS`, for summaries."""


def reference_lag(response, start: float = J_START, end: float | None = None, shape=None) -> dict:
    """J_ref: how far the controlled reference lags the commanded one [m s].

    ``J_ref = sum_i integral ||r^d_i(xi^r) - r^d_i(xi_contr)||_1 dt`` over the
    interval of J_total (ERRATA C9: from 0.5 s), with r^d from (4.5): the
    deviation of xi_contr from xi^r weighted exactly as J weighs a position
    error, the L1 norm of each vehicle's desired position, summed over the
    vehicles. It is zero only when xi_contr = xi^r.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        ``J_ref`` [m s] and ``J_ref_over_time`` (running integral, zero before ``start``).
    """
    time = np.asarray(response.time)
    l1 = _reference_errors(response, shape).sum(axis=(0, 1))
    return {
        "J_ref": float(_integral(time, l1, start, end)),
        "J_ref_over_time": _running_integral(time, l1, start),
    }


def completion_time(
    response,
    position_tol: float = COMPLETION_POSITION_TOL,
    attitude_tol: float = COMPLETION_ATTITUDE_TOL,
) -> float:
    """When xi_contr reaches the commanded final pose and stays there [s].

    The command ends at the first sample after the last one where xi_ddot^r is nonzero (10 s in
    the thesis trajectory (5.5)-(5.10)); after it the commanded pose is
    xi^r(t) (a constant velocity, such as the thesis's 1 m/s in x, is part of
    it). The completion time is the first instant at or after the end of the
    command from which, to the end of the run, |r_c - r_c^r| <= position_tol
    on every axis and |delta - delta^r| <= attitude_tol on every angle. NaN
    when that never happens within the run (reported as null in JSON).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    position_tol : float, optional
        Largest |r_c - r_c^r| per axis [m].
    attitude_tol : float, optional
        Largest |delta - delta^r| per angle [rad].

    Returns
    -------
    float
        Time [s], or NaN.
    """
    for value, what in ((position_tol, "position_tol"), (attitude_tol, "attitude_tol")):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{what} = {value!r} must be a positive tolerance")
    err = np.abs(signal(response, "xi_c", 6) - signal(response, "xi_r", 6))
    inside = (err[0:3].max(axis=0) <= position_tol) & (err[3:6].max(axis=0) <= attitude_tol)
    return _settled_from(response, inside)


def _settled_from(response, inside: np.ndarray) -> float:
    """The first instant at or after the command's end from which ``inside`` holds to the end."""
    time = np.asarray(response.time)
    moving = np.flatnonzero(np.abs(signal(response, "ddxi_r", 6)).max(axis=0) > 0)
    first = min(int(moving[-1]) + 1, len(time) - 1) if moving.size else 0
    outside = np.flatnonzero(~inside[first:])
    if outside.size == 0:
        return float(time[first])
    k = first + int(outside[-1]) + 1
    return float(time[k]) if k < len(time) else math.nan


def six_dof_completion(
    response,
    position_tol: float = COMPLETION_POSITION_TOL,
    attitude_tol: float = COMPLETION_ATTITUDE_TOL,
    horizon: float = DRIFT_HORIZON,
) -> dict:
    """Completion over all six degrees of freedom of the frame, drift included.

    :func:`completion_time` asks the pose of xi_contr to reach xi^r's and stay; a
    frame inside the tolerance at the run's end but still turning about an axis
    passes it. Here each axis is also checked alone, and the frame counts as
    complete only once every rate error is small enough that it cannot leave
    the tolerance within ``horizon`` seconds either (|r_c' - r_c'^r| <=
    position_tol / horizon, |delta' - delta'^r| <= attitude_tol / horizon).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run with ``xi_r``, ``dxi_r``, ``ddxi_r``, ``xi_c``, ``dxi_c``.
    position_tol, attitude_tol : float, optional
        As for :func:`completion_time` [m], [rad].
    horizon : float, optional
        Time the frame must not drift out of the tolerances in [s].

    Returns
    -------
    dict
        ``completion_time_6dof`` [s, NaN: never], ``completion_axes`` (six
        completion times, x, y, z, alpha, beta, gamma, each alone [s, NaN: never]),
        ``final_speed_error`` [m/s] and ``final_turn_rate_error`` [rad/s] (the
        largest rate errors at the last sample).
    """
    for value, what in ((position_tol, "position_tol"), (attitude_tol, "attitude_tol"),
                        (horizon, "horizon")):  # fmt: skip
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{what} = {value!r} must be positive")
    err = np.abs(signal(response, "xi_c", 6) - signal(response, "xi_r", 6))
    rate = np.abs(signal(response, "dxi_c", 6) - signal(response, "dxi_r", 6))
    tol = np.repeat([position_tol, attitude_tol], 3)[:, None]
    axes = [_settled_from(response, err[k] <= tol[k, 0]) for k in range(6)]
    held = np.all(err <= tol, axis=0) & np.all(rate <= tol / horizon, axis=0)
    return {
        "completion_time_6dof": _settled_from(response, held),
        "completion_axes": axes,
        "final_speed_error": float(rate[0:3, -1].max()),
        "final_turn_rate_error": float(rate[3:6, -1].max()),
    }


def final_pose_error(response, shape=None) -> dict:
    """How far xi_contr is from the commanded pose at the end of the run.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        ``final_pose_error`` (the integrand of J_ref at the last sample,
        sum_i ||r^d_i(xi^r) - r^d_i(xi_contr)||_1 [m]), ``final_position_error``
        (largest |r_c - r_c^r| [m]) and ``final_attitude_error`` (largest
        |delta - delta^r| [rad]).
    """
    err = np.abs(signal(response, "xi_c", 6)[:, -1] - signal(response, "xi_r", 6)[:, -1])
    return {
        "final_pose_error": float(_reference_errors(response, shape, slice(-1, None)).sum()),
        "final_position_error": float(err[0:3].max()),
        "final_attitude_error": float(err[3:6].max()),
    }


def manoeuvre_metrics(
    response, start: float = J_START, end: float | None = None, shape=None
) -> dict:
    """J_ref, completion_time and final_pose_error of one run (see each function).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        The :data:`MANOEUVRE_KEYS`.
    """
    if shape is None:
        shape = formation_shape(response)  # read back once for both
    shape = np.asarray(shape, dtype=float)
    return {
        "J_ref": reference_lag(response, start, end, shape)["J_ref"],
        "completion_time": completion_time(response),
        **final_pose_error(response, shape),
        "completion_tolerance_m": COMPLETION_POSITION_TOL,
        "completion_tolerance_rad": COMPLETION_ATTITUDE_TOL,
        **{k: v for k, v in six_dof_completion(response).items() if k != "completion_axes"},
    }
