"""Performance measures of Chapter 5, computed from a formation response.

All functions read the named outputs of :func:`formation_blocks.formation_system`
(``r{i}[k]``, ``rd{i}[k]``, ``xi{i}[k]``, ``xi_r[k]``, ``a_max1[k]`` ...).

The measures live in modules by what they ask: ``signals`` (named outputs and time
integrals), ``performance`` (the thesis's J and its checks), ``desired`` (the desired
positions of (4.5)), ``manoeuvre`` (completion and the final pose), ``limits`` (every
vehicle against its own limits), ``honest`` (shape error, J against the commanded
frame, uncommanded rotation) and ``summary`` (:func:`run_metrics`, all of them).
"""

from __future__ import annotations

# the names the one module had beside __all__ stay importable from here
# ruff: noqa: F401
from formation_blocks.metrics.desired import (
    DESIRED_BLOCK,
    DESIRED_BUILD_CALLS,
    _desired_positions,
    _desired_positions_kernel,
    _desired_positions_map,
    _evaluate,
    formation_shape,
)
from formation_blocks.metrics.honest import (
    HONEST_KEYS,
    HONEST_UNITS,
    commanded_performance,
    shape_error,
    uncommanded_rotation,
)
from formation_blocks.metrics.limits import (
    vehicle_limit_violation,
)
from formation_blocks.metrics.manoeuvre import (
    COMPLETION_ATTITUDE_TOL,
    COMPLETION_POSITION_TOL,
    DRIFT_HORIZON,
    MANOEUVRE_KEYS,
    MANOEUVRE_UNITS,
    completion_time,
    final_pose_error,
    manoeuvre_metrics,
    reference_lag,
    six_dof_completion,
)
from formation_blocks.metrics.performance import (
    QP_SLACK_TOL,
    consensus_performance,
    formation_performance,
    infeasible_steps,
    limit_violation,
)
from formation_blocks.metrics.signals import (
    J_START,
    _integral,
    position_errors,
    signal,
    vehicle_count,
)
from formation_blocks.metrics.summary import (
    run_metrics,
)

__all__ = [
    "signal",
    "vehicle_count",
    "position_errors",
    "formation_performance",
    "consensus_performance",
    "limit_violation",
    "infeasible_steps",
    "run_metrics",
    "formation_shape",
    "reference_lag",
    "completion_time",
    "six_dof_completion",
    "final_pose_error",
    "manoeuvre_metrics",
    "vehicle_limit_violation",
    "shape_error",
    "commanded_performance",
    "uncommanded_rotation",
    "MANOEUVRE_KEYS",
    "HONEST_KEYS",
    "QP_SLACK_TOL",
    "COMPLETION_POSITION_TOL",
    "COMPLETION_ATTITUDE_TOL",
    "DRIFT_HORIZON",
]
