"""The one-step governors: ``anti_windup``, ``regularized`` and ``per_vehicle``.

Each keeps the thesis block's signals and replaces its correction QP by a
strictly convex one (see :mod:`formation_blocks.blocks.governors`); they differ
in their features: a bounded PD error, uncommanded weights, and exact rows for
every vehicle instead of the bounding-box extremes.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.governors.common import (
    GovernorSettings,
    _pd,
    _qp,
)
from formation_blocks.blocks.governors.registry import (
    GovernorKind,
    register_governor,
)
from formation_blocks.blocks.params import (
    QuadrotorParams,
    ReferenceControllerParams,
    param_values,
)
from formation_blocks.blocks.reference import (
    REFERENCE_CONTROLLER_INPUTS,
    REFERENCE_CONTROLLER_OUTPUTS,
    REFERENCE_CONTROLLER_STATES,
    _check_options,
    _check_params,
    check_fleet,
    correction_param_names,
    correction_rows,
    fleet_limits,
    fleet_param_values,
    slacked_constraints,
)
from formation_blocks.blocks.vehicle import LIMIT_PARAMS
from formation_blocks.core.block import casadi_nlsys, param_namespace
from formation_blocks.core.params import ParamValues
from formation_blocks.core.renames import renamed_keywords
from formation_blocks.core.rotations import rotation_matrix

__all__ = ["governor_controller", "governor_correction_function"]


def _correction_param_names(regularize: bool, nfleet: int = 0) -> tuple[str, ...]:
    """python-control params the governors' correction QP reads, in the order of its ``p``."""
    return (
        correction_param_names(nfleet)
        + ("slack_quadratic",)
        + (("uncommanded_weight",) if regularize else ())
    )


def _controller_param_names(features: frozenset, nfleet: int = 0) -> tuple[str, ...]:
    """python-control params of a governor block of these features, in the order of its ``p``."""
    regularize = "regularized" in features or "per_vehicle" in features
    bounds = ("error_bound_position", "error_bound_attitude") if "anti_windup" in features else ()
    return ("kp", "kd") + _correction_param_names(regularize, nfleet) + bounds


def _governor_param_values(names, fleet, quad_params, params, settings) -> ParamValues:
    fleet_values = fleet_param_values(fleet, quad_params, params)
    others = param_values((quad_params, params, settings),
                          [k for k in names if k not in fleet_values])  # fmt: skip
    return ParamValues({k: fleet_values[k] if k in fleet_values else others[k] for k in names})


@renamed_keywords(quad_params="vehicle", params="controller")
def governor_correction_function(
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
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
    vehicle : QuadrotorParams, optional
        Vehicle constants for the limits (3.61)-(3.66); Table 5.2 when None.
    controller : ReferenceControllerParams, optional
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
    vehicle, controller = _check_params(vehicle, controller)
    settings = settings or GovernorSettings()
    key = None if shape is None else tuple(map(tuple, np.asarray(shape, dtype=float)))
    fcn = _correction(limits_velocity, solver, key, bool(regularize))
    values = param_values((vehicle, controller, settings), _correction_param_names(regularize))
    args = [ca.MX.sym(fcn.name_in(i), fcn.sparsity_in(i)) for i in range(8)]
    return ca.Function(
        "governor_correction", args, fcn(*args, ca.DM(list(values.values()))),
        fcn.name_in()[:8], fcn.name_out(),
    )  # fmt: skip


@lru_cache(maxsize=64)
def _correction(limits_velocity, solver, shape, regularize, nfleet=0):
    """``(xi, dxi, u_r, d_max, d_min, xi_r, dxi_r, ddxi_r, p) -> ...``, p symbolic."""
    xi, dxi, u_r = ca.MX.sym("xi", 6), ca.MX.sym("dxi", 6), ca.MX.sym("u_r", 6)
    d_max, d_min = ca.MX.sym("d_max", 3), ca.MX.sym("d_min", 3)
    xi_r, dxi_r, ddxi_r = ca.MX.sym("xi_r", 6), ca.MX.sym("dxi_r", 6), ca.MX.sym("ddxi_r", 6)
    names = _correction_param_names(regularize, nfleet)
    p = ca.MX.sym("p", len(names))
    nlimits = len(LIMIT_PARAMS) * max(1, nfleet)
    q = param_namespace(p[nlimits:], dict.fromkeys(names[nlimits:], 1))
    # (3.61)-(3.66) read from p: the weakest vehicle's for the box, each vehicle's own
    limits, own = fleet_limits(p, nfleet)

    if shape is None:
        points, point_limits = [d_max, d_min], limits
    else:
        R = rotation_matrix(xi[3:6])  # W_R_R of (4.5): each vehicle's desired offset
        points = [ca.mtimes(R, ca.DM(r)) for r in shape]
        point_limits = own if nfleet else limits  # per-vehicle rows at their own limits
    A, a_of, upper, lower = correction_rows(xi, dxi, points, point_limits, limits_velocity)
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


@renamed_keywords(quad_params="vehicle", params="controller")
def governor_controller(
    kind: str,
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
    settings: GovernorSettings | None = None,
    limits_velocity: str = "point",
    solver: str = "daqp",
    shape=None,
    name: str = "reference_controller",
    fleet=None,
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
    vehicle : QuadrotorParams, optional
        Vehicle constants for the limits (3.61)-(3.66); Table 5.2 when None.
    controller : ReferenceControllerParams, optional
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
    fleet : sequence of QuadrotorParams, optional
        Each vehicle's constants, for a fleet whose vehicles differ: the rows of
        vehicle i (``per_vehicle``) then use vehicle i's own limits, the
        bounding-box rows the weakest vehicle's, and the block reads them as
        ``vehicle<i>.m`` ... (see
        :func:`~formation_blocks.blocks.reference.reference_controller`).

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
    vehicle, controller = _check_params(vehicle, controller)
    settings = settings or GovernorSettings()
    fleet = check_fleet(fleet)
    key = tuple(map(tuple, np.asarray(shape, dtype=float))) if "per_vehicle" in features else None
    if fleet and key is not None and len(fleet) != len(key):
        raise ValueError(
            f"fleet has {len(fleet)} vehicles but the shape {len(key)}: give one "
            "QuadrotorParams per vehicle"
        )
    features = frozenset(features)
    update, output = _governor_functions(limits_velocity, solver, key, features, len(fleet))
    names = _controller_param_names(features, len(fleet))
    return casadi_nlsys(
        update,
        output,
        inputs=REFERENCE_CONTROLLER_INPUTS,
        outputs=REFERENCE_CONTROLLER_OUTPUTS,
        states=REFERENCE_CONTROLLER_STATES,
        name=name,
        params=_governor_param_values(names, fleet, vehicle, controller, settings),
    )


@lru_cache(maxsize=64)
def _governor_functions(limits_velocity, solver, shape, features, nfleet=0):
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", 12), ca.MX.sym("u", 24)
    names = _controller_param_names(features, nfleet)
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
    fcn = _correction(limits_velocity, solver, shape, regularize, nfleet)
    p_qp = ca.vertcat(*[getattr(q, k) for k in _correction_param_names(regularize, nfleet)])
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


def _one_step(features: str):
    def build(
        quad_params, params, settings, limits_velocity, solver, shape, trajectory, fleet=None
    ):
        block = governor_controller(
            features, quad_params, params, settings, limits_velocity, solver, shape, fleet=fleet
        )
        return [block], None, []

    return build


_READS = frozenset({"shape", "trajectory"})
# anti_windup and regularized constrain the bounding-box corners, which are no vehicles
# once a grid turns: the QP then tilts the frame about axes never commanded to keep them
register_governor(GovernorKind("anti_windup", _one_step("anti_windup"), _READS, marker="s",
    description="(4.16) with the position error bounded: nothing winds up"))  # fmt: skip
register_governor(GovernorKind("regularized", _one_step("regularized"), _READS, marker="D",
    description="a strictly convex QP, heavier on uncommanded degrees of freedom"))  # fmt: skip
register_governor(GovernorKind("per_vehicle", _one_step("per_vehicle+regularized"), _READS,
    marker="^", description="exact rows for every vehicle's own limits",
    holds_uncommanded=True))  # fmt: skip
