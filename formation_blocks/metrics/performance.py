"""The thesis's own measures: J of (5.13)-(5.14), the consensus measure, the
limit check at the bounding-box corners, the QP's infeasible instants."""

from __future__ import annotations

import numpy as np

from formation_blocks.metrics.signals import (
    J_START,
    _integral,
    _running_integral,
    position_errors,
    signal,
    vehicle_count,
)

QP_SLACK_TOL = 1e-6
"""A QP instant counts as infeasible when its slack exceeds this [m/s^2]."""


def formation_performance(response, start: float = J_START, end: float | None = None) -> dict:
    """J_ri (5.13) and J_total (5.14), ERRATA C9.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.

    Returns
    -------
    dict
        ``J_r`` (list, per vehicle [m s]), ``J_total`` [m s],
        ``J_axes`` (J_total's share of x, y and z [m s], summing to it),
        ``J_r_over_time`` (n x len(time), the running integral, for Figures
        5.18-5.20), ``max_position_error`` (largest component of
        |r_i^d - r_i| after ``start`` [m]).
    """
    time = np.asarray(response.time)
    err = position_errors(response)
    l1 = err.sum(axis=1)  # ||e_ri||_1
    J_r = _integral(time, l1, start, end)
    after = time >= start - 1e-12
    return {
        "J_r": J_r.tolist(),
        "J_total": float(J_r.sum()),
        "J_axes": _integral(time, err.sum(axis=0), start, end).tolist(),  # x, y, z of J_total
        "J_r_over_time": _running_integral(time, l1, start),
        "max_position_error": float(err[:, :, after].max()),
    }


def consensus_performance(response, component: int = 3, end: float | None = None) -> list[float]:
    """J_alpha per vehicle, (5.11) with ERRATA E8: integral of |alpha^r - alpha_i| [rad s].

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    component : int, optional
        Element of xi (3 = alpha; 0-2 positions [m s], 3-5 angles [rad s]).
    end : float, optional
        End of the integral [s] (from the first sample); the last sample by default.

    Returns
    -------
    list of float
        One integral per vehicle.
    """
    time = np.asarray(response.time)
    n = vehicle_count(response)
    ref = signal(response, f"xi_r[{component}]")
    errs = np.stack(
        [np.abs(ref - signal(response, f"xi{i}[{component}]")) for i in range(1, n + 1)]
    )
    return _integral(time, errs, time[0], end).tolist()


def limit_violation(response) -> dict:
    """How far the required accelerations (4.10)/(4.11) leave the corridor [m/s^2].

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).

    Returns
    -------
    dict
        ``max`` (largest amount over time, axes and both points), ``over_time``
        (per sample, the largest amount), ``max_per_point`` (``d_max``,
        ``d_min``).
    """
    out = {}
    over = []
    for k, label in ((1, "d_max"), (2, "d_min")):
        a = signal(response, f"a_max{k}", 3)
        hi = signal(response, f"a_pos{k}", 3)
        lo = signal(response, f"a_neg{k}", 3)
        v = np.maximum(np.maximum(a - hi, lo - a), 0.0).max(axis=0)
        over.append(v)
        out[label] = float(v.max())
    over_time = np.maximum(*over)
    return {"max": float(over_time.max()), "over_time": over_time, "max_per_point": out}


def infeasible_steps(response, tol: float = QP_SLACK_TOL) -> int:
    """Output instants where the correction QP could not meet the limits.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    tol : float, optional
        Slack above which an instant counts [m/s^2].

    Returns
    -------
    int
    """
    return int(np.count_nonzero(signal(response, "qp_slack") > tol))
