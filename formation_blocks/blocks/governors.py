"""Reference governors: alternatives to the thesis's PD + QP reference controller.

The thesis controller (Section 4.4, :mod:`formation_blocks.blocks.reference`)
keeps the formation inside the acceleration limits but, on the thesis run,
never flies the commanded turn: at the terminal climb speed no correction of
the current acceleration makes the turn feasible, the PD error winds up, and
J_total (5.14) rewards the refusal. The governors here keep the block's
signals (states ``xi_c, dxi_c``, inputs ``xi_r, dxi_r, ddxi_r, d_max, d_min``,
the 43 outputs of :data:`~formation_blocks.blocks.reference.REFERENCE_CONTROLLER_OUTPUTS`),
so :func:`formation_blocks.formation_diagram` swaps them with ``reference=``:

``thesis``       the block of Figure 4.7 itself (default; numbers unchanged).
``anti_windup``  (4.16) with the position error bounded componentwise
                 (|e| <= e_max): the PD demand stays bounded while the
                 correction holds the frame back, so nothing accumulates.
``regularized``  a strictly convex correction QP (a quadratic as well as the
                 exact L1 term on the slack) with a unique solution, whose
                 weights on uncommanded degrees of freedom (xi^r, its rate and
                 acceleration all zero) are ``uncommanded_weight`` times larger.
``per_vehicle``  the regularized QP with exact rows for every vehicle's own
                 required acceleration (4.10) at its desired offset
                 W_R_R(delta_c) r_rel,i, instead of the bounding-box extremes
                 d_max, d_min (4.9), which are not vehicles in general.
``mpc``          a receding-horizon reference governor (:func:`mpc_governor`)
                 that plans the reference over a horizon with the
                 velocity-dependent limits (3.61)-(3.66) and drag, with
                 preview of the commanded trajectory, so the climb slows
                 early enough for the turn to stay feasible; its plan feeds
                 the anti-windup + per-vehicle (regularized) controller,
                 whose exact QP still holds every vehicle's limits at every
                 instant.

Equations used, each written once elsewhere and called here: the point
kinematics (4.10)-(4.13) and their affine form (4.26)/(4.36)
(:func:`~formation_blocks.blocks.reference.acceleration_constraint_function`),
the limits (3.61)-(3.66) (:func:`~formation_blocks.blocks.vehicle.acceleration_limits_function`),
the rotation W_R_R of (4.5) (:func:`~formation_blocks.core.rotations.rotation_matrix`).
The PD (4.16, ERRATA E5) is written in :func:`_pd` with its optional bound.

Correction QP of the ``anti_windup``, ``regularized`` and ``per_vehicle``
governors, with one slack ``s >= 0`` (the largest violation, L-infinity)::

    min  1/2 c' H c + 1/2 rho s^2 + w s
    s.t. a_neg(v_k) - s <= A_k c + a_k(u^r) <= a_pos(v_k) + s   for every point k

H = diag(h_j * (1 + (uncommanded_weight - 1) * [DOF j uncommanded])) > 0 and
rho > 0 make it strictly convex in (c, s): the minimiser is unique, so every
solver that solves it returns the same c (tests compare DAQP and qpOASES). As
in the thesis block, c = 0 is returned exactly (no solve) when it is feasible.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.params import (
    _RULES,
    QuadrotorParams,
    ReferenceControllerParams,
    _check_rules,
    _each,
    param_values,
)
from formation_blocks.blocks.reference import (
    CORRECTION_PARAMS,
    QP_SOLVERS,
    REFERENCE_CONTROLLER_INPUTS,
    REFERENCE_CONTROLLER_OUTPUTS,
    REFERENCE_CONTROLLER_STATES,
    _check_options,
    _check_params,
    _limits_function,
    acceleration_constraint_function,
    correction_rows,
    pd_law,
    reference_controller,
    slacked_constraints,
)
from formation_blocks.blocks.trajectory import REFERENCE_OUTPUTS, Trajectory, _resolve
from formation_blocks.blocks.vehicle import LIMIT_PARAMS, acceleration_limits_function
from formation_blocks.core.block import casadi_nlsys, param_namespace
from formation_blocks.core.rotations import rotation_matrix

__all__ = [
    "GOVERNORS",
    "GovernorSettings",
    "MPC_OUTPUTS",
    "ReferenceStage",
    "governor_controller",
    "governor_correction_function",
    "mpc_governor",
    "reference_stage",
]

GOVERNORS = ("thesis", "anti_windup", "regularized", "per_vehicle", "mpc")
"""Kinds of reference controller :func:`reference_stage` builds; ``thesis`` by default."""

BUILD_READS = {
    "thesis": frozenset(),
    "anti_windup": frozenset({"shape", "trajectory"}),
    "regularized": frozenset({"shape", "trajectory"}),
    "per_vehicle": frozenset({"shape", "trajectory"}),
    "mpc": frozenset({"shape", "trajectory", "vehicle"}),
}
"""Per kind, the inputs whose *values* its build reads (``"shape"``: r_rel,i;
``"trajectory"``; ``"vehicle"``: the QuadrotorParams constants), so that they are
fixed in the built model instead of python-control params: a run with other
values needs a model of its own (``diagram.info["fixed_params"]``)."""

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

    def __post_init__(self) -> None:
        if self.solver not in QP_SOLVERS:
            raise ValueError(
                f"GovernorSettings.solver = {self.solver!r}: choose one of "
                + ", ".join(QP_SOLVERS)
            )
        _check_rules(self, names=_SETTINGS_NUMBERS)


_SETTINGS_NUMBERS = tuple(f.name for f in fields(GovernorSettings) if f.name != "solver")
_SETTINGS_RULES = (
    _each(_SETTINGS_NUMBERS, lambda v: v > 0, "must be positive")
    + _each(["uncommanded_weight"], lambda v: v >= 1, "must be >= 1 (1 = no extra penalty)")
    + _each(["horizon", "replan_every"], lambda v: int(v) == v, "must be a whole number")
)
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


def _correction_param_names(regularize: bool) -> tuple[str, ...]:
    """python-control params the governors' correction QP reads, in the order of its ``p``."""
    return (
        CORRECTION_PARAMS + ("slack_quadratic",) + (("uncommanded_weight",) if regularize else ())
    )


def _controller_param_names(features: frozenset) -> tuple[str, ...]:
    """python-control params of a governor block of these features, in the order of its ``p``."""
    regularize = "regularized" in features or "per_vehicle" in features
    bounds = ("error_bound_position", "error_bound_attitude") if "anti_windup" in features else ()
    return ("kp", "kd") + _correction_param_names(regularize) + bounds


def governor_correction_function(
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
    settings: GovernorSettings | None = None,
    limits_velocity: str = "point",
    solver: str = "daqp",
    shape=None,
    regularize: bool = True,
) -> ca.Function:
    """The governors' correction QP as one CasADi function (MX, solver inside).

    ``governor_correction(xi, dxi, u_r, d_max, d_min, xi_r, dxi_r, ddxi_r) ->
    (c_a, qp_slack, active, a_max1, a_max2, a_pos1, a_neg1, a_pos2, a_neg2,
    lam)``: as :func:`~formation_blocks.blocks.reference.correction_function`,
    with the rows of the bounding-box extremes (``shape=None``) or of every
    vehicle (``shape`` (n, 3), the offsets r_rel,i rotated by W_R_R(delta_c)),
    and, with ``regularize``, the uncommanded-DOF weights (the command enters
    through ``xi_r, dxi_r, ddxi_r``). ``a_max*``, ``a_pos*``, ``a_neg*`` are
    always those of d_max and d_min (the signals of the thesis block);
    ``lam`` the multipliers of the rows (2 x rows). The parameter values are
    fixed here; the blocks read them as python-control ``params``.

    Parameters
    ----------
    quad_params : QuadrotorParams, optional
        Vehicle constants for the limits (3.61)-(3.66); Table 5.2 when None.
    params : ReferenceControllerParams, optional
        PD gains (4.16) and QP weights (4.19); the thesis values when None.
    settings : GovernorSettings, optional
        The governors' own settings; the defaults when None.
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits are evaluated (ERRATA C6).
    solver : str
        CasADi conic plugin for the QP (one of ``QP_SOLVERS``).
    shape : array_like (n, 3), optional
        The offsets r_rel,i: constrain every vehicle; None for the two extremes.
    regularize : bool
        Add the uncommanded-DOF weights of the ``regularized`` governor.

    Returns
    -------
    casadi.Function
        The QP as one function of the inputs listed above.
    """
    _check_options(limits_velocity, solver)
    quad_params, params = _check_params(quad_params, params)
    settings = settings or GovernorSettings()
    key = None if shape is None else tuple(map(tuple, np.asarray(shape, dtype=float)))
    fcn = _correction(limits_velocity, solver, key, bool(regularize))
    values = param_values((quad_params, params, settings), _correction_param_names(regularize))
    args = [ca.MX.sym(fcn.name_in(i), fcn.sparsity_in(i)) for i in range(8)]
    return ca.Function(
        "governor_correction", args, fcn(*args, ca.DM(list(values.values()))),
        fcn.name_in()[:8], fcn.name_out(),
    )  # fmt: skip


@lru_cache(maxsize=64)
def _correction(limits_velocity, solver, shape, regularize):
    """``(xi, dxi, u_r, d_max, d_min, xi_r, dxi_r, ddxi_r, p) -> ...``, p symbolic."""
    xi, dxi, u_r = ca.MX.sym("xi", 6), ca.MX.sym("dxi", 6), ca.MX.sym("u_r", 6)
    d_max, d_min = ca.MX.sym("d_max", 3), ca.MX.sym("d_min", 3)
    xi_r, dxi_r, ddxi_r = ca.MX.sym("xi_r", 6), ca.MX.sym("dxi_r", 6), ca.MX.sym("ddxi_r", 6)
    names = _correction_param_names(regularize)
    p = ca.MX.sym("p", len(names))
    q = param_namespace(p, dict.fromkeys(names, 1))
    limits_p = _limits_function()  # (3.61)-(3.66) with the limits read from p

    def limits(v):
        return limits_p(v, p[: len(LIMIT_PARAMS)])

    if shape is None:
        points = [d_max, d_min]
    else:
        R = rotation_matrix(xi[3:6])  # W_R_R of (4.5): each vehicle's desired offset
        points = [ca.mtimes(R, ca.DM(r)) for r in shape]
    A, a_of, upper, lower = correction_rows(xi, dxi, points, limits, limits_velocity)
    nrows = A.size1()
    a_ur = ca.mtimes(A, u_r) + a_of  # required accelerations with c_a = 0

    weights = ca.vertcat(q.h1, q.h2, q.h3, q.h4, q.h5, q.h6)
    if regularize:
        busy = ca.fabs(xi_r) + ca.fabs(dxi_r) + ca.fabs(ddxi_r) > 0
        weights = weights * (1 + (q.uncommanded_weight - 1) * (1 - busy))
    H = ca.diag(ca.vertcat(weights, q.slack_quadratic))
    g = ca.vertcat(ca.DM.zeros(6), q.slack_weight)  # exact L-infinity penalty
    rows = slacked_constraints(A, a_ur, lower, upper, 1)  # (4.38), E7, one slack for all
    qp = _qp(solver, nrows)

    def solve():
        sol = qp(h=H, g=g, **rows)
        z = sol["x"]
        return ca.vertcat(z[0:6], ca.fmax(z[6], 0), 1, sol["lam_a"])

    inside = ca.logic_and(ca.mmin(a_ur - lower) >= 0, ca.mmin(upper - a_ur) >= 0)
    result = ca.if_else(inside, ca.DM.zeros(8 + 2 * nrows), solve(), True)
    c_a, slack, active, lam = result[0:6], result[6], result[7], result[8:]

    box = correction_rows(xi, dxi, [d_max, d_min], limits, limits_velocity)
    a_box = ca.mtimes(box[0], u_r + c_a) + box[1]  # (4.10)-(4.11) of the corrected motion
    return ca.Function(
        "governor_correction_p",
        [xi, dxi, u_r, d_max, d_min, xi_r, dxi_r, ddxi_r, p],
        [c_a, slack, active, a_box[0:3], a_box[3:6],
         box[2][0:3], box[3][0:3], box[2][3:6], box[3][3:6], lam],
        ["xi", "dxi", "u_r", "d_max", "d_min", "xi_r", "dxi_r", "ddxi_r", "p"],
        ["c_a", "qp_slack", "active", "a_max1", "a_max2",
         "a_pos1", "a_neg1", "a_pos2", "a_neg2", "lam"],
        {"never_inline": True},
    )  # fmt: skip


# --------------------------------------------------------------------------- QP governors


def governor_controller(
    kind: str,
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
    settings: GovernorSettings | None = None,
    limits_velocity: str = "point",
    solver: str = "daqp",
    shape=None,
    name: str = "reference_controller",
) -> ct.NonlinearIOSystem:
    """A reference-controller block of kind ``anti_windup``, ``regularized`` or ``per_vehicle``.

    Same states, inputs and outputs as
    :func:`~formation_blocks.blocks.reference.reference_controller`; see the
    module docstring for what each kind changes. ``shape`` (n, 3), the
    desired offsets r_rel,i, is required for ``per_vehicle``. The kind
    ``anti_windup+regularized`` combines both (the inner controller of ``mpc``).

    Parameters
    ----------
    kind : str
        ``anti_windup``, ``regularized`` or ``per_vehicle``, or several joined by ``+``.
    quad_params : QuadrotorParams, optional
        Vehicle constants for the limits (3.61)-(3.66); Table 5.2 when None.
    params : ReferenceControllerParams, optional
        PD gains (4.16) and QP weights (4.19); the thesis values when None.
    settings : GovernorSettings, optional
        The governors' own settings; the defaults when None.
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits are evaluated (ERRATA C6).
    solver : str
        CasADi conic plugin for the QP (one of ``QP_SOLVERS``).
    shape : array_like (n, 3), optional
        The desired offsets r_rel,i of the vehicles; required for ``per_vehicle``.
    name : str
        Name of the block (the formation wires ``reference_controller``).

    Returns
    -------
    control.NonlinearIOSystem
        The controller block, with the inputs, outputs and states of the thesis block.

    Raises
    ------
    ValueError
        If ``kind`` names an unknown feature, or ``per_vehicle`` lacks ``shape``.
    """
    features = set(kind.split("+"))
    known = {"anti_windup", "regularized", "per_vehicle"}
    if not features <= known:
        raise ValueError(
            f"governor kind {kind!r} is not known: combine {', '.join(sorted(known))} with '+'"
        )
    if "per_vehicle" in features and shape is None:
        raise ValueError("the per_vehicle governor needs the formation shape r_rel (n, 3)")
    _check_options(limits_velocity, solver)
    quad_params, params = _check_params(quad_params, params)
    settings = settings or GovernorSettings()
    key = tuple(map(tuple, np.asarray(shape, dtype=float))) if "per_vehicle" in features else None
    features = frozenset(features)
    update, output = _governor_functions(limits_velocity, solver, key, features)
    names = _controller_param_names(features)
    return casadi_nlsys(
        update,
        output,
        inputs=REFERENCE_CONTROLLER_INPUTS,
        outputs=REFERENCE_CONTROLLER_OUTPUTS,
        states=REFERENCE_CONTROLLER_STATES,
        name=name,
        params=param_values((quad_params, params, settings), names),
    )


@lru_cache(maxsize=64)
def _governor_functions(limits_velocity, solver, shape, features):
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", 12), ca.MX.sym("u", 24)
    names = _controller_param_names(features)
    p = ca.MX.sym("p", len(names))
    q = param_namespace(p, dict.fromkeys(names, 1))
    xi_c, dxi_c = x[0:6], x[6:12]
    xi_r, dxi_r, ddxi_r = u[0:6], u[6:12], u[12:18]
    d_max, d_min = u[18:21], u[21:24]
    bound = None
    if "anti_windup" in features:
        bound = ca.vertcat(*[q.error_bound_position] * 3, *[q.error_bound_attitude] * 3)
    u_r = _pd(q.kp, q.kd, xi_r, dxi_r, ddxi_r, xi_c, dxi_c, bound)
    regularize = "regularized" in features or "per_vehicle" in features
    fcn = _correction(limits_velocity, solver, shape, regularize)
    p_qp = ca.vertcat(*[getattr(q, k) for k in _correction_param_names(regularize)])
    c_a, slack, _, a1, a2, ap1, an1, ap2, an2, _ = fcn(
        xi_c, dxi_c, u_r, d_max, d_min, xi_r, dxi_r, ddxi_r, p_qp
    )
    ddxi_c = u_r + c_a
    args = ["t", "x", "u", "p"]
    update = ca.Function("governor_update", [t, x, u, p], [ca.vertcat(dxi_c, ddxi_c)], args, ["y"])
    output = ca.Function(
        "governor_output",
        [t, x, u, p],
        [ca.vertcat(xi_c, dxi_c, ddxi_c, c_a, a1, a2, ap1, an1, ap2, an2, slack)],
        args,
        ["y"],
    )
    return update, output


# --------------------------------------------------------------------------- MPC governor

MPC_OUTPUTS = tuple(REFERENCE_OUTPUTS) + ("mpc_slack", "mpc_failures", "mpc_solves")
"""Outputs of :func:`mpc_governor`: the governed xi^r, dxi^r, ddxi^r (the signal
names of the trajectory block, so the controller is wired the same way), the
plan's slack [m/s^2], the number of failed solves and of solves so far."""


def _mpc_state_labels(settings: GovernorSettings) -> list[str]:
    n = int(settings.horizon)
    labels = [f"xi_g[{k}]" for k in range(6)] + [f"dxi_g[{k}]" for k in range(6)]
    labels += [f"ddxi_g[{k}]" for k in range(6)] + ["t_g", "tick"]
    labels += [f"plan[{k}]" for k in range(6 * n)]
    return labels + ["slack", "failures", "solves"]


@lru_cache(maxsize=16)
def _mpc_plan_data(quad_params, settings, limits_velocity, trajectory):
    """The plan QP's data as one SX function of the state and the linearisation point.

    ``(x0, v0, t1, plan, d_max, d_min) -> (H, q, A, lba, uba)`` in z = (plan, s).
    The plan is the acceleration on each interval; the frame moves as a double
    integrator between the nodes (exact); at both ends of every interval the
    required accelerations (4.10)-(4.11) of the two extreme points, rotated
    with the planned attitude, must stay ``margin`` inside the corridor
    (3.65)-(3.66) at their velocity (ERRATA C6), linearised about ``plan``
    (one real-time SQP iteration per solve, warm-started by the last plan).
    """
    n, dt = int(settings.horizon), float(settings.interval)
    x0, v0, t1 = ca.SX.sym("x0", 6), ca.SX.sym("v0", 6), ca.SX.sym("t1")
    plan_bar, d_max, d_min = ca.SX.sym("plan", 6 * n), ca.SX.sym("d_max", 3), ca.SX.sym("d_min", 3)
    plan, s = ca.SX.sym("u", 6 * n), ca.SX.sym("s")
    z = ca.vertcat(plan, s)
    R0t = rotation_matrix(x0[3:6]).T
    lever = ca.fmax(ca.sumsqr(d_max), ca.sumsqr(d_min))  # (m/rad)^2: attitude error as distance
    constraint = acceleration_constraint_function()
    limits = acceleration_limits_function(quad_params)
    trajectory_fcn = trajectory.casadi_function()

    def nodes(u):
        xs, vs = [x0], [v0]
        for j in range(n):
            a = u[6 * j : 6 * j + 6]
            xs.append(xs[-1] + dt * vs[-1] + dt**2 / 2 * a)
            vs.append(vs[-1] + dt * a)
        return xs, vs

    def violations(u):
        xs, vs = nodes(u)
        out = []
        for j in range(n):
            a = u[6 * j : 6 * j + 6]
            for xi, v in ((xs[j], vs[j]), (xs[j + 1], vs[j + 1])):
                R = ca.mtimes(rotation_matrix(xi[3:6]), R0t)  # the frame turns the points
                for d in (d_max, d_min):
                    A_d, b, v_point = constraint(xi, v, ca.mtimes(R, d))
                    vel = {"point": v_point, "origin": v[0:3], "zero": ca.DM.zeros(3)}
                    a_pos, a_neg = limits(vel[limits_velocity])
                    acc = ca.mtimes(A_d, a) + b  # (4.10)/(4.11) at this node
                    out += [acc - a_pos + settings.margin, a_neg - acc + settings.margin]
        return ca.vertcat(*out)

    g_bar = violations(plan_bar)
    J = ca.jacobian(g_bar, plan_bar)
    rows = g_bar.size1()
    # linearised rows: g(plan_bar) + J (plan - plan_bar) - s <= 0
    A = ca.horzcat(J, -ca.DM.ones(rows, 1))
    uba = ca.mtimes(J, plan_bar) - g_bar
    lba = -ca.DM.inf(rows)

    xs, vs = nodes(plan)
    cost = 0
    prev = None
    for j in range(n + 1):
        ref_xi, ref_v, ref_a = trajectory_fcn(t1 + j * dt)
        ex, ev = xs[j] - ref_xi, vs[j] - ref_v
        cost += settings.weight_position * ca.sumsqr(
            ex[0:3]
        ) + settings.weight_attitude * lever * ca.sumsqr(ex[3:6])
        cost += settings.weight_velocity * (ca.sumsqr(ev[0:3]) + lever * ca.sumsqr(ev[3:6]))
        if j < n:
            a = plan[6 * j : 6 * j + 6]
            cost += settings.weight_acceleration * ca.sumsqr(a - ref_a)
            if prev is not None:
                cost += settings.weight_jerk * ca.sumsqr(a - prev)
            prev = a
    cost = dt * cost + 0.5 * settings.slack_quadratic * s**2 + 1e4 * s
    H, q = ca.hessian(cost, z)
    q = ca.substitute(q, z, ca.DM.zeros(z.size1()))
    return ca.Function(
        "mpc_plan_data",
        [x0, v0, t1, plan_bar, d_max, d_min],
        [ca.densify(H), q, ca.densify(A), lba, uba],
        ["x0", "v0", "t1", "plan", "d_max", "d_min"],
        ["H", "q", "A", "lba", "uba"],
    )


@lru_cache(maxsize=16)
def _mpc_functions(quad_params, settings, limits_velocity, trajectory):
    n = int(settings.horizon)
    nx = len(_mpc_state_labels(settings))
    T = float(settings.tick)
    data = _mpc_plan_data(quad_params, settings, limits_velocity, trajectory)
    nz = 6 * n + 1
    nrows = data.size1_out(2)
    qp = ca.conic(
        f"mpc_plan_{settings.solver}",
        settings.solver,
        {"h": ca.Sparsity.dense(nz, nz), "a": ca.Sparsity.dense(nrows, nz)},
        dict(_SOLVER_OPTIONS[settings.solver], error_on_fail=False),
    )
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", nx), ca.MX.sym("u", 6)
    xi_g, dxi_g, a_g, t_g, tick = x[0:6], x[6:12], x[12:18], x[18], x[19]
    plan = x[20 : 20 + 6 * n]
    slack, failures, solves = x[20 + 6 * n], x[21 + 6 * n], x[22 + 6 * n]
    d_max, d_min = u[0:3], u[3:6]

    # the held segment moved on by one tick: where the plan starts (x[k+1] acts at t_k + T)
    x1 = xi_g + T * dxi_g + T**2 / 2 * a_g
    v1 = dxi_g + T * a_g
    t1 = t_g + T

    def replan():
        H, q, A, lba, uba = data(x1, v1, t1, plan, d_max, d_min)
        sol = qp(h=H, g=q, a=A, lba=lba, uba=uba, x0=ca.vertcat(plan, slack),
                 lbx=ca.vertcat(-ca.DM.inf(6 * n), 0), ubx=ca.DM.inf(nz))  # fmt: skip
        zz = sol["x"]
        residual = ca.mmax(ca.mtimes(A, zz) - uba)
        ok = residual <= 1e-6  # false for NaN too: the solver failed
        new_plan = ca.if_else(ok, zz[0 : 6 * n], plan)  # failure: keep the previous plan
        return ca.vertcat(new_plan, ca.if_else(ok, zz[6 * n], slack), 1 - ok)

    hold = ca.vertcat(plan, slack, 0)
    res = ca.if_else(tick < 0.5, replan(), hold, True)
    new_plan, new_slack, failed = res[0 : 6 * n], res[6 * n], res[6 * n + 1]
    a_next = ca.if_else(tick < 0.5, new_plan[0:6], a_g)
    tick_next = ca.if_else(tick + 1 >= settings.replan_every - 0.5, 0, tick + 1)
    step = ca.Function(
        "mpc_governor_step",
        [t, x, u],
        [ca.vertcat(x1, v1, a_next, t1, tick_next, new_plan, new_slack,
                    failures + failed, solves + ca.if_else(tick < 0.5, 1, 0))],
        ["t", "x", "u"],
        ["y"],
        # one call node when the engine expands its step to SX: the short-circuit
        # survives, so the QP is solved only every replan_every ticks
        {"never_inline": True},
    )  # fmt: skip
    tau = ca.fmax(t - t_g, 0)
    output = ca.Function(
        "mpc_governor_output",
        [t, x, u],
        [ca.vertcat(xi_g + tau * dxi_g + tau**2 / 2 * a_g, dxi_g + tau * a_g, a_g,
                    slack, failures, solves)],
    )  # fmt: skip
    return step, output


def mpc_governor(
    trajectory=None,
    quad_params: QuadrotorParams | None = None,
    settings: GovernorSettings | None = None,
    limits_velocity: str = "point",
    name: str = "governor",
) -> ct.NonlinearIOSystem:
    """Receding-horizon reference governor (sampled, CasADi QP inside).

    Every ``replan_every`` ticks it solves a QP over ``horizon`` intervals of
    ``interval`` s: track the commanded trajectory (previewed: it evaluates
    ``trajectory`` ahead of time) subject to the limits (3.61)-(3.66) at both
    extreme points (4.10)-(4.11), linearised about the previous plan. Between
    solves it plays the plan's first acceleration; its outputs are the
    governed xi^r, dxi^r, ddxi^r, continuous and piecewise quadratic in time.
    A failed solve (NaN or rows violated by more than 1e-6) keeps the
    previous plan and is counted in ``mpc_failures``.

    Parameters
    ----------
    trajectory : Trajectory or str, optional
        Commanded trajectory; (5.5)-(5.10) by default.
    quad_params : QuadrotorParams, optional
    settings : GovernorSettings, optional
    limits_velocity : {"point", "origin", "zero"}
    name : str

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time (``dt = settings.tick``); inputs ``d_max[0..2],
        d_min[0..2]``; outputs :data:`MPC_OUTPUTS`.
    """
    quad_params, _ = _check_params(quad_params, None)
    _check_options(limits_velocity, "daqp")
    settings = settings or GovernorSettings()
    trajectory = _resolve(trajectory)
    if not isinstance(trajectory, Trajectory):  # pragma: no cover - _resolve guarantees it
        raise TypeError("trajectory must be a Trajectory")
    step, output = _mpc_functions(quad_params, settings, limits_velocity, trajectory)
    return casadi_nlsys(
        step,
        output,
        inputs=[f"d_max[{k}]" for k in range(3)] + [f"d_min[{k}]" for k in range(3)],
        outputs=MPC_OUTPUTS,
        states=_mpc_state_labels(settings),
        name=name,
        dt=settings.tick,
    )


# --------------------------------------------------------------------------- diagram hook


@dataclass
class ReferenceStage:
    """The blocks between the trajectory and the formation, and their wiring.

    :func:`formation_blocks.formation_diagram` adds ``blocks``, the
    connections of :meth:`wiring` and the ``exports``.
    """

    kind: str
    """Which reference controller this is, one of :data:`GOVERNORS`."""
    blocks: list
    """The python-control blocks of the stage (the controller, and the governor for mpc)."""
    governed_by: str | None = None
    """Name of the block that feeds the controller its reference (mpc), or None."""
    exports: list = field(default_factory=list)
    """(spec, output name) of the stage's own diagnostics."""

    def wiring(self, zeta_source: str) -> list[list[str]]:
        """Connections: trajectory (-> governor) -> reference_controller; zeta -> both."""
        conn = []
        source = self.governed_by or "reference_trajectory"
        for sig in ("xi_r", "dxi_r", "ddxi_r"):
            for k in range(6):
                conn.append([f"reference_controller.{sig}[{k}]", f"{source}.{sig}[{k}]"])
        targets = ["reference_controller"] + ([self.governed_by] if self.governed_by else [])
        for target in targets:
            for k in range(3):
                conn.append([f"{target}.d_max[{k}]", f"{zeta_source}.zeta[{k}]"])
                conn.append([f"{target}.d_min[{k}]", f"{zeta_source}.zeta[{k + 3}]"])
        return conn


def reference_stage(
    kind: str = "thesis",
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
    correction: bool = True,
    limits_velocity: str = "point",
    solver: str = "daqp",
    shape=None,
    trajectory=None,
    settings: GovernorSettings | None = None,
) -> ReferenceStage:
    """The reference controller of kind ``kind`` (see :data:`GOVERNORS`), ready to wire.

    ``thesis`` is :func:`~formation_blocks.blocks.reference.reference_controller`
    unchanged (``correction=False`` gives the pure PD whatever the kind).

    Parameters
    ----------
    kind : str
        One of :data:`GOVERNORS`.
    quad_params : QuadrotorParams, optional
        Vehicle constants for the limits (3.61)-(3.66); Table 5.2 when None.
    params : ReferenceControllerParams, optional
        PD gains (4.16) and QP weights (4.19); the thesis values when None.
    correction : bool
        False gives the pure PD (4.16) whatever ``kind`` is.
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits are evaluated (ERRATA C6).
    solver : str
        CasADi conic plugin for the QP (one of ``QP_SOLVERS``).
    shape : array_like (n, 3), optional
        The offsets r_rel,i (``per_vehicle``, and the inner QP of ``mpc``).
    trajectory : optional
        The commanded trajectory the ``mpc`` governor plans along.
    settings : GovernorSettings, optional
        The governors' own settings; the defaults when None.

    Returns
    -------
    ReferenceStage
        The blocks and their wiring, for :func:`formation_blocks.formation_diagram`.

    Raises
    ------
    ValueError
        If ``kind`` is not one of :data:`GOVERNORS`.
    """
    if kind not in GOVERNORS:
        raise ValueError(
            f"reference = {kind!r} is not a known reference controller: choose one of "
            + ", ".join(repr(k) for k in GOVERNORS)
        )
    if kind == "thesis" or not correction:
        block = reference_controller(
            quad_params, params, correction=correction,
            limits_velocity=limits_velocity, solver=solver,
        )  # fmt: skip
        return ReferenceStage(kind if correction else "thesis", [block])
    if kind in ("anti_windup", "regularized", "per_vehicle"):
        features = {"per_vehicle": "per_vehicle+regularized"}.get(kind, kind)
        block = governor_controller(
            features, quad_params, params, settings, limits_velocity, solver, shape
        )
        return ReferenceStage(kind, [block])
    governor = mpc_governor(trajectory, quad_params, settings, limits_velocity)
    # the plan constrains the bounding-box extremes (cheap); the inner QP every vehicle (exact)
    inner_kind = "anti_windup+regularized" + ("" if shape is None else "+per_vehicle")
    inner = governor_controller(
        inner_kind, quad_params, params, settings, limits_velocity, solver, shape
    )
    exports = [(f"governor.{s}", s) for s in ("mpc_slack", "mpc_failures", "mpc_solves")]
    exports += [(f"governor.xi_r[{k}]", f"xi_g[{k}]") for k in range(6)]
    return ReferenceStage(kind, [governor, inner], governed_by="governor", exports=exports)
