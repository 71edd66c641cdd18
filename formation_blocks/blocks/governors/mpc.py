"""The ``mpc`` governor: a receding-horizon plan of the reference, with preview."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import control as ct

from formation_blocks.blocks.governors.common import _SOLVER_OPTIONS, GovernorSettings
from formation_blocks.blocks.governors.one_step import governor_controller
from formation_blocks.blocks.governors.registry import GovernorKind, register_governor
from formation_blocks.blocks.params import QuadrotorParams, param_values
from formation_blocks.blocks.reference import (
    _check_options,
    _check_params,
    acceleration_constraint_function,
    check_fleet,
    fleet_limits,
)
from formation_blocks.blocks.trajectory import REFERENCE_OUTPUTS, Trajectory, _resolve
from formation_blocks.blocks.vehicle import LIMIT_PARAMS
from formation_blocks.core.block import casadi_nlsys
from formation_blocks.core.params import ParamValues
from formation_blocks.core.renames import renamed_keywords
from formation_blocks.core.rotations import rotation_matrix

__all__ = ["MPC_OUTPUTS", "mpc_governor"]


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
def _mpc_plan_data(settings, limits_velocity, trajectory, nfleet=0):
    """The plan QP's data as one SX function of the state and the linearisation point.

    ``(x0, v0, t1, plan, d_max, d_min, p) -> (H, q, A, lba, uba, lbx, ubx)`` in z =
    (plan, s); ``p`` the limit constants (:data:`~formation_blocks.blocks.vehicle.LIMIT_PARAMS`,
    the fleet's, or each of ``nfleet`` vehicles' in turn), symbolic.
    The plan is the acceleration on each interval; the frame moves as a double
    integrator between the nodes (exact); at both ends of every interval the
    required accelerations (4.10)-(4.11) of the two extreme points, rotated
    with the planned attitude, must stay ``margin`` inside the corridor
    (3.65)-(3.66) at their velocity (ERRATA C6), linearised about ``plan``
    (one real-time SQP iteration per solve, warm-started by the last plan).
    ``lbx``, ``ubx`` bound z: with ``settings.hold_uncommanded`` an acceleration
    of a DOF the command leaves alone, while the plan is at rest in it, is 0.
    With ``nfleet`` vehicles' constants the corridor is the weakest vehicle's,
    componentwise (:func:`~formation_blocks.blocks.reference.fleet_limits`).
    """
    n, dt = int(settings.horizon), float(settings.interval)
    x0, v0, t1 = ca.SX.sym("x0", 6), ca.SX.sym("v0", 6), ca.SX.sym("t1")
    plan_bar, d_max, d_min = ca.SX.sym("plan", 6 * n), ca.SX.sym("d_max", 3), ca.SX.sym("d_min", 3)
    plan, s = ca.SX.sym("u", 6 * n), ca.SX.sym("s")
    z = ca.vertcat(plan, s)
    R0t = rotation_matrix(x0[3:6]).T
    lever = ca.fmax(ca.sumsqr(d_max), ca.sumsqr(d_min))  # (m/rad)^2: attitude error as distance
    constraint = acceleration_constraint_function()
    p = ca.SX.sym("p", len(LIMIT_PARAMS) * max(1, nfleet))
    limits = fleet_limits(p, nfleet)[0]  # (3.61)-(3.66) read from p: the weakest vehicle's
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
    now = trajectory_fcn(t1)
    at_rest = ca.logic_and(x0 == 0, v0 == 0)  # the plan starts still in DOF j
    lbx, ubx = [], []
    for j in range(n + 1):
        if settings.preview:  # the commanded trajectory, ahead of time
            ref_xi, ref_v, ref_a = trajectory_fcn(t1 + j * dt)
        else:  # no preview: the present command, extrapolated at its present acceleration
            tau = j * dt
            ref_xi = now[0] + tau * now[1] + tau**2 / 2 * now[2]
            ref_v, ref_a = now[1] + tau * now[2], now[2]
        if j < n:  # hold_uncommanded: no acceleration of a DOF the command leaves alone
            idle = ca.logic_and(ca.fabs(ref_xi) + ca.fabs(ref_v) + ca.fabs(ref_a) == 0, at_rest)
            free = ca.DM.inf(6) if not settings.hold_uncommanded else ca.if_else(
                idle, ca.DM.zeros(6), ca.DM.inf(6)
            )  # fmt: skip
            lbx.append(-free)
            ubx.append(free)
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
    lbx = ca.vertcat(*lbx, 0)  # the slack s >= 0
    ubx = ca.vertcat(*ubx, ca.inf)
    return ca.Function(
        "mpc_plan_data",
        [x0, v0, t1, plan_bar, d_max, d_min, p],
        [ca.densify(H), q, ca.densify(A), lba, uba, lbx, ubx],
        ["x0", "v0", "t1", "plan", "d_max", "d_min", "p"],
        ["H", "q", "A", "lba", "uba", "lbx", "ubx"],
    )


def _accepted(A, z, uba):
    """1 where the plan ``z`` meets its rows ``A z <= uba`` (to 1e-6) in finite numbers.

    mmax skips a NaN (fmax(NaN, x) = x), so a residual alone would pass a solver's
    NaN answer: the plan and its rows must be finite as well (sum |v| < inf fails
    NaN, inf and sums that overflow).
    """
    rows = ca.mtimes(A, z)
    finite = ca.sum1(ca.fabs(z)) + ca.sum1(ca.fabs(rows)) < ca.inf
    return ca.logic_and(finite, ca.mmax(rows - uba) <= 1e-6)


@lru_cache(maxsize=16)
def _mpc_functions(settings, limits_velocity, trajectory, nfleet=0):
    n = int(settings.horizon)
    nx = len(_mpc_state_labels(settings))
    T = float(settings.tick)
    data = _mpc_plan_data(settings, limits_velocity, trajectory, nfleet)
    nz = 6 * n + 1
    nrows = data.size1_out(2)
    qp = ca.conic(
        f"mpc_plan_{settings.solver}",
        settings.solver,
        {"h": ca.Sparsity.dense(nz, nz), "a": ca.Sparsity.dense(nrows, nz)},
        dict(_SOLVER_OPTIONS[settings.solver], error_on_fail=False),
    )
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", nx), ca.MX.sym("u", 6)
    p = ca.MX.sym("p", data.size1_in(6))
    xi_g, dxi_g, a_g, t_g, tick = x[0:6], x[6:12], x[12:18], x[18], x[19]
    plan = x[20 : 20 + 6 * n]
    slack, failures, solves = x[20 + 6 * n], x[21 + 6 * n], x[22 + 6 * n]
    d_max, d_min = u[0:3], u[3:6]

    # the held segment moved on by one tick: where the plan starts (x[k+1] acts at t_k + T)
    x1 = xi_g + T * dxi_g + T**2 / 2 * a_g
    v1 = dxi_g + T * a_g
    t1 = t_g + T

    def replan():
        H, q, A, lba, uba, lbx, ubx = data(x1, v1, t1, plan, d_max, d_min, p)
        sol = qp(h=H, g=q, a=A, lba=lba, uba=uba, x0=ca.vertcat(plan, slack),
                 lbx=lbx, ubx=ubx)  # fmt: skip
        zz = ca.fmin(ca.fmax(sol["x"], lbx), ubx)  # a held DOF exactly 0, not 1e-17
        ok = _accepted(A, zz, uba)
        new_plan = ca.if_else(ok, zz[0 : 6 * n], plan)  # failure: keep the previous plan
        return ca.vertcat(new_plan, ca.if_else(ok, zz[6 * n], slack), 1 - ok)

    hold = ca.vertcat(plan, slack, 0)
    res = ca.if_else(tick < 0.5, replan(), hold, True)
    new_plan, new_slack, failed = res[0 : 6 * n], res[6 * n], res[6 * n + 1]
    a_next = ca.if_else(tick < 0.5, new_plan[0:6], a_g)
    tick_next = ca.if_else(tick + 1 >= settings.replan_every - 0.5, 0, tick + 1)
    step = ca.Function(
        "mpc_governor_step",
        [t, x, u, p],
        [ca.vertcat(x1, v1, a_next, t1, tick_next, new_plan, new_slack,
                    failures + failed, solves + ca.if_else(tick < 0.5, 1, 0))],
        ["t", "x", "u", "p"],
        ["y"],
        # one call node when the engine expands its step to SX: the short-circuit
        # survives, so the QP is solved only every replan_every ticks
        {"never_inline": True},
    )  # fmt: skip
    tau = ca.fmax(t - t_g, 0)
    output = ca.Function(
        "mpc_governor_output",
        [t, x, u, p],
        [ca.vertcat(xi_g + tau * dxi_g + tau**2 / 2 * a_g, dxi_g + tau * a_g, a_g,
                    slack, failures, solves)],
        ["t", "x", "u", "p"],
        ["y"],
    )  # fmt: skip
    return step, output


@renamed_keywords(quad_params="vehicle")
def mpc_governor(
    trajectory=None,
    vehicle: QuadrotorParams | None = None,
    settings: GovernorSettings | None = None,
    limits_velocity: str = "point",
    name: str = "governor",
    fleet=None,
) -> ct.NonlinearIOSystem:
    """Receding-horizon reference governor (sampled, CasADi QP inside).

    Every ``replan_every`` ticks it solves a QP over ``horizon`` intervals of
    ``interval`` s: track the commanded trajectory (previewed: it evaluates
    ``trajectory`` ahead of time; with ``settings.preview=False`` only the present
    command, extrapolated at its present acceleration) subject to the limits (3.61)-(3.66) at both
    extreme points (4.10)-(4.11), linearised about the previous plan; with
    ``settings.hold_uncommanded`` (default) it moves no axis the command leaves alone. Between
    solves it plays the plan's first acceleration; its outputs are the
    governed xi^r, dxi^r, ddxi^r, continuous and piecewise quadratic in time.
    A failed solve (NaN or rows violated by more than 1e-6) keeps the
    previous plan and is counted in ``mpc_failures``.

    Parameters
    ----------
    trajectory : Trajectory or str, optional
        Commanded trajectory; (5.5)-(5.10) by default.
    vehicle : QuadrotorParams, optional
    settings : GovernorSettings, optional
    limits_velocity : {"point", "origin", "zero"}
    name : str
    fleet : sequence of QuadrotorParams, optional
        Each vehicle's constants: the plan keeps the weakest vehicle's corridor
        (as the thesis QP does for a mixed fleet); ``vehicle``' by default.
        The block reads the limit constants as python-control ``params``: ``m``,
        ``ft_max``, ... (the names of the inner controller, so one call-time value
        moves both), or with a ``fleet`` each vehicle's ``vehicle<i>.m`` ...

    Returns
    -------
    control.NonlinearIOSystem
        Discrete time (``dt = settings.tick``); inputs ``d_max[0..2],
        d_min[0..2]``; outputs :data:`MPC_OUTPUTS`.
    """
    vehicle, _ = _check_params(vehicle, None)
    _check_options(limits_velocity, "daqp")
    settings = settings or GovernorSettings()
    trajectory = _resolve(trajectory)
    if not isinstance(trajectory, Trajectory):  # pragma: no cover - _resolve guarantees it
        raise TypeError("trajectory must be a Trajectory")
    fleet = check_fleet(fleet)
    step, output = _mpc_functions(settings, limits_velocity, trajectory, len(fleet))
    if fleet:
        values = {f"vehicle{i}.{k}": float(getattr(q, k))
                  for i, q in enumerate(fleet, start=1) for k in LIMIT_PARAMS}  # fmt: skip
    else:
        values = dict(param_values((vehicle,), LIMIT_PARAMS))
    return casadi_nlsys(
        step,
        output,
        inputs=[f"d_max[{k}]" for k in range(3)] + [f"d_min[{k}]" for k in range(3)],
        outputs=MPC_OUTPUTS,
        states=_mpc_state_labels(settings),
        name=name,
        dt=settings.tick,
        params=ParamValues(values),
    )


# --------------------------------------------------------------------------- diagram hook


def _build(quad_params, params, settings, limits_velocity, solver, shape, trajectory, fleet=None):
    # the plan keeps the weakest vehicle's corridor; the inner QP each vehicle's own limits
    governor = mpc_governor(trajectory, quad_params, settings, limits_velocity, fleet=fleet)
    # the plan constrains the bounding-box extremes (cheap); the inner QP every vehicle (exact)
    inner_kind = "anti_windup+regularized" + ("" if shape is None else "+per_vehicle")
    inner = governor_controller(
        inner_kind, quad_params, params, settings, limits_velocity, solver, shape, fleet=fleet
    )
    exports = [(f"governor.{s}", s) for s in ("mpc_slack", "mpc_failures", "mpc_solves")]
    exports += [(f"governor.xi_r[{k}]", f"xi_g[{k}]") for k in range(6)]
    return [governor, inner], "governor", exports


register_governor(GovernorKind("mpc", _build, frozenset({"shape", "trajectory"}),
    marker="v", description="a receding-horizon plan with preview of the trajectory",
    holds_uncommanded=True))  # fmt: skip
