"""What the governors share: their settings, the PD (4.16) with its bound, the QP solver."""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache

import casadi as ca

from formation_blocks.blocks.params import (
    _RULES,
    _check_rules,
    _each,
)
from formation_blocks.blocks.reference import (
    QP_SOLVERS,
    pd_law,
)

__all__ = ["GovernorSettings"]

# DAQP needs no proximal iterations here: the Hessian is positive definite.
_SOLVER_OPTIONS: dict[str, dict] = {
    "daqp": {"daqp": {"primal_tol": 1e-9}},
    "qpoases": {"printLevel": "none"},
    "osqp": {
        "osqp": {
            "verbose": False,
            "eps_abs": 1e-9,
            "eps_rel": 1e-9,
            "polish": True,
            "max_iter": 100000,
        }
    },
    "highs": {"highs": {"output_flag": False}},
}


@dataclass(frozen=True)
class GovernorSettings:
    """Settings of the governors (the thesis block has none)."""

    error_bound_position: float = 0.3
    """Bound on |x_r - x_c|, |y_r - y_c|, |z_r - z_c| in the PD (4.16) of ``anti_windup`` [m]."""
    error_bound_attitude: float = 0.1
    """Bound on each Euler-angle error in the PD (4.16) of ``anti_windup`` [rad]."""
    uncommanded_weight: float = 100.0
    """Factor on h_j for a DOF with xi^r_j = dxi^r_j = ddxi^r_j = 0 (``regularized``)."""
    slack_quadratic: float = 1.0
    """rho, the quadratic weight on the slack that makes the QP strictly convex [s^4/m^2]."""
    horizon: int = 8
    """MPC: number of intervals of the plan."""
    interval: float = 0.25
    """MPC: length of each interval of the plan [s] (horizon x interval = preview)."""
    tick: float = 0.01
    """MPC: sample period of the block [s]; equal to the run's output step."""
    replan_every: int = 10
    """MPC: ticks between two solves (10 x 10 ms: a new plan every 0.1 s)."""
    margin: float = 0.05
    """MPC: the plan keeps the limits this far inside the corridor [m/s^2]."""
    weight_position: float = 10.0
    """MPC: weight on |r_c - r_c^r|^2 at each node [1/(m^2 s)]."""
    weight_attitude: float = 20.0
    """MPC: weight on |delta - delta^r|^2 x (lever arm)^2 at each node [1/(m^2 s)]."""
    weight_velocity: float = 4.0
    """MPC: weight on the rate error, as the position one [s/m^2]."""
    weight_acceleration: float = 0.05
    """MPC: weight on |ddxi - ddxi^r|^2 [s^3/m^2]."""
    weight_jerk: float = 0.05
    """MPC: weight on the change of acceleration between intervals [s^3/m^2]."""
    solver: str = "daqp"
    """MPC: CasADi conic plugin for the plan QP."""
    preview: bool = True
    """MPC: the plan tracks the commanded trajectory ahead of time (True), or, without
    preview, the present command xi^r(t), dxi^r(t), ddxi^r(t) extrapolated at its
    present acceleration over the horizon (it does not know the coming segments)."""
    hold_uncommanded: bool = True
    """MPC: the plan moves no degree of freedom the command leaves alone. While the
    plan starts at rest in DOF j (its position and rate 0), its acceleration of DOF j
    is held at 0 on every interval whose start node has xi^r_j = dxi^r_j = ddxi^r_j = 0
    (previewed; the present command without preview). With False the plan may trade
    an uncommanded tilt for the limits of the two bounding-box corners it constrains,
    which are not vehicles (a circle turning about z), and the inner controller then
    follows the tilted plan."""

    def __post_init__(self) -> None:
        if self.solver not in QP_SOLVERS:
            raise ValueError(
                f"GovernorSettings.solver = {self.solver!r}: choose one of "
                + ", ".join(QP_SOLVERS)
            )
        for flag in ("preview", "hold_uncommanded"):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(
                    f"GovernorSettings.{flag} = {getattr(self, flag)!r}: give True or False"
                )
        _check_rules(self, names=_SETTINGS_NUMBERS)


_SETTINGS_NUMBERS = tuple(
    f.name
    for f in fields(GovernorSettings)
    if f.name not in ("solver", "preview", "hold_uncommanded")
)
MAX_HORIZON = 200
"""Most intervals an MPC plan may have (8 by default): a bound before anything is built."""

_SETTINGS_RULES = (
    _each(_SETTINGS_NUMBERS, lambda v: v > 0, "must be positive")
    + _each(["uncommanded_weight"], lambda v: v >= 1, "must be >= 1 (1 = no extra penalty)")
    + _each(["horizon", "replan_every"], lambda v: int(v) == v, "must be a whole number")
    + _each(["horizon"], lambda v: v <= MAX_HORIZON,
            f"must be at most {MAX_HORIZON} intervals (the plan's QP grows with its square)")
    + _each(["replan_every"], lambda v: v <= 10_000, "must be at most 10000 ticks")
)  # fmt: skip
_RULES[GovernorSettings] = _SETTINGS_RULES
"""GovernorSettings' rules, in the parameter classes' table (params.py): the same rules
check a GovernorSettings and the values a governor block gets as call-time ``params``."""


# --------------------------------------------------------------------------- PD and QP


def _pd(kp, kd, xi_r, dxi_r, ddxi_r, xi_c, dxi_c, bound=None):
    """(4.16) with ERRATA E5; with ``bound`` (6) the position error is clipped (anti-windup)."""
    e = xi_r - xi_c
    if bound is not None:
        e = ca.fmin(ca.fmax(e, -bound), bound)
    return pd_law(kp, kd, e, dxi_r - dxi_c, ddxi_r)


@lru_cache(maxsize=64)
def _qp(solver: str, nrows: int) -> ca.Function:
    """Conic solver of the correction QP in (c, s): dense rows, diagonal Hessian."""
    h = ca.Sparsity.diag(7)
    a = ca.Sparsity.dense(2 * nrows, 7)
    options = dict(_SOLVER_OPTIONS[solver], error_on_fail=False)
    return ca.conic(f"governor_correction_{solver}_{nrows}", solver, {"h": h, "a": a}, options)
