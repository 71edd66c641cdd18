"""Every measure of one run, as the run path and the summaries report them."""

from __future__ import annotations

import warnings

from formation_blocks.metrics.desired import formation_shape
from formation_blocks.metrics.honest import (
    commanded_performance,
    shape_error,
    uncommanded_rotation,
)
from formation_blocks.metrics.limits import vehicle_limit_violation
from formation_blocks.metrics.manoeuvre import manoeuvre_metrics
from formation_blocks.metrics.performance import (
    formation_performance,
    infeasible_steps,
    limit_violation,
)
from formation_blocks.metrics.signals import signal


def run_metrics(response, warn: bool = True, fleet=None) -> dict:
    """The metrics of one formation run, as ``summary.json`` reports them.

    J_total (5.14) and the limit checks, and the measures J_total cannot see
    (:func:`manoeuvre_metrics`: ``J_ref`` [m s], ``completion_time`` [s, NaN
    if not reached], ``final_pose_error`` [m]; and the :data:`HONEST_KEYS`).
    ``max_limit_violation`` is every vehicle against its own limits at its
    point's velocity (ERRATA C6, :func:`vehicle_limit_violation`), whatever
    convention the run's controller used; the bounding-box corners the thesis
    QP constrains are ``max_limit_violation_box`` (:func:`limit_violation`).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    warn : bool, optional
        Warn once (RuntimeWarning) when the correction QP was infeasible at
        some instants.
    fleet : sequence of QuadrotorParams or GroundRobotParams, optional
        Each vehicle's constants in this run; Table 5.2 for all when None. With
        a ground robot in it the metrics add ``max_speed_violation`` [m/s] and
        ``max_turn_rate_violation`` [rad/s] (its limits model; ``max_limit_violation``
        stays the quadrotors' [m/s^2]).

    Returns
    -------
    dict
        ``J_total``, ``J_r``, ``max_position_error``, ``max_limit_violation``,
        ``qp_infeasible_steps``, the :data:`MANOEUVRE_KEYS` and the
        :data:`HONEST_KEYS`.
    """
    perf = formation_performance(response)
    steps = infeasible_steps(response)
    if warn and steps:
        worst = float(signal(response, "qp_slack").max())
        warnings.warn(
            f"the correction QP could not keep the limits at {steps} of {len(response.time)} "
            f"instants (largest shortfall {worst:.3g} m/s^2); it applied the least-violation "
            "correction there",
            RuntimeWarning,
            stacklevel=2,
        )
    shape = formation_shape(response)
    fit = shape_error(response, shape=shape)
    cmd = commanded_performance(response, shape=shape)
    own = vehicle_limit_violation(response, shape=shape, fleet=fleet)
    robots = {}
    if any(type(q).__name__ == "GroundRobotParams" for q in fleet or ()):
        robots = {"max_speed_violation": own["max_speed"],
                  "max_turn_rate_violation": own["max_turn_rate"]}  # fmt: skip
    return {
        "J_total": perf["J_total"],
        "J_r": perf["J_r"],
        "max_position_error": perf["max_position_error"],
        "max_limit_violation": own["max"],
        **robots,
        "qp_infeasible_steps": steps,
        **manoeuvre_metrics(response, shape=shape),
        "max_limit_violation_box": limit_violation(response)["max"],
        "J_axes": perf["J_axes"],
        "J_cmd": cmd["J_cmd"],
        "J_cmd_axes": cmd["J_cmd_axes"],
        "shape_error_max": fit["max"],
        "shape_error_mean": fit["mean"],
        "shape_error_final": fit["final"],
        **{f"uncommanded_rotation_{k}": v for k, v in uncommanded_rotation(response).items()},
    }
