"""The reference controller of Section 4.4: PD tracking (4.16) plus a QP correction (4.19)-(4.38).

Block ``reference_controller`` (continuous time, ERRATA C7: the QP is solved at
every evaluation)::

    states   xi_c[0..5]   controlled reference state xi_contr = (x_c, y_c, z_c, alpha, beta, gamma)
             dxi_c[0..5]  its rate                        (initial 0, ERRATA C1)
    inputs   xi_r[0..5], dxi_r[0..5], ddxi_r[0..5]        desired reference trajectory
             d_max[0..2], d_min[0..2]                     extreme offsets (4.9), world frame (C5)
    outputs  xi_c, dxi_c, ddxi_c (= u^r + c_a), c_a,
             a_max1[0..2], a_max2[0..2]                   (4.10)-(4.11) of the corrected motion
             a_pos1, a_neg1, a_pos2, a_neg2 [0..2]        (3.65)-(3.66) at each point's velocity
             qp_slack                                     largest limit violation left [m/s^2]

    xi_r, dxi_r, ddxi_r --> PD (4.16) --u^r--> (+) --ddxi_c--> integrator x2 --> xi_c, dxi_c
                                          |     ^                                  |
    d_max, d_min ------------------> [QP (4.19)-(4.38)] <--------------------------+

How the equations are written (each once):

* (4.12) ``omega = W_R_E(delta) ddelta`` from
  :func:`formation_blocks.core.rotations.euler_rate_matrix` (W_R_R = Rz(gamma)
  Ry(beta) Rx(alpha), ERRATA E1); (4.13) is *not* typed: ``omega_dot`` is the
  symbolic time derivative of (4.12) along the trajectory (``ca.jtimes``).
* (4.10)-(4.11) ``a = ddr_c + omega_dot x d + omega x (omega x d)``, and the
  point velocity ``v = dr_c + omega x d`` (ERRATA C6).
* (4.23)-(4.36): ``a`` is affine in the acceleration ``ddxi``, so
  ``a = [I3, G(d)] ddxi + b`` with ``[I3, G(d)] = da/dddxi`` (``ca.jacobian``)
  and ``b = a(ddxi = 0)``. This gives G(d) = -[d]x W_R_E (ERRATA E6: the
  printed (4.24) has a sign error) and collects h and the centripetal term in b.
* (4.38) with ERRATA E7, as two-sided rows ``a_neg(v_k) <= a_k(u^r + c_a) <=
  a_pos(v_k)`` for k in {d_max, d_min}, the limits (3.61)-(3.66) from
  :func:`formation_blocks.blocks.vehicle.acceleration_limits_function`.

The correction QP (4.19)-(4.38) is in :mod:`formation_blocks.blocks.reference_qp`, the
kinematics (4.10)-(4.13) and the signal names in
:mod:`formation_blocks.blocks.reference_kinematics`; every name of both is importable
from here.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.params import (
    QuadrotorParams,
    ReferenceControllerParams,
    check_params,
)
from formation_blocks.blocks.vehicle import LIMIT_PARAMS
from formation_blocks.core.block import casadi_nlsys
from formation_blocks.core.params import ParamValues

__all__ = [
    "LIMITS_VELOCITY_OPTIONS",
    "QP_SOLVERS",
    "REFERENCE_CONTROLLER_STATES",
    "REFERENCE_CONTROLLER_INPUTS",
    "REFERENCE_CONTROLLER_OUTPUTS",
    "CorrectionResult",
    "acceleration_constraint_function",
    "correction_function",
    "pd_law",
    "reference_controller",
    "reference_controller_internals",
    "reference_controller_structure",
    "required_acceleration",
    "required_acceleration_function",
    "solve_correction",
]

from formation_blocks.blocks.reference_kinematics import (
    LIMITS_VELOCITY_OPTIONS,
    QP_SOLVERS,
    REFERENCE_CONTROLLER_INPUTS,
    REFERENCE_CONTROLLER_OUTPUTS,
    REFERENCE_CONTROLLER_STATES,
    _labels,
    acceleration_constraint_function,
    required_acceleration,
    required_acceleration_function,
)
from formation_blocks.blocks.reference_qp import (  # noqa: F401 - also importable from here
    CONTROLLER_PARAMS,
    CORRECTION_PARAMS,
    CorrectionResult,
    _bound_correction,
    _check_options,
    _check_params,
    _correction_function,
    _exact_penalty_optimum,
    _param_values,
    correction_function,
    correction_param_names,
    correction_rows,
    fleet_limit_names,
    fleet_limits,
    slacked_constraints,
    solve_correction,
)
from formation_blocks.core.renames import renamed_keywords

# --------------------------------------------------------------------------- block


def pd_law(kp, kd, e, de, ddxi_r):
    """The reference PD (4.16) with ERRATA E5: ``u_r = ddxi_r + kd de + kp e``.

    The one definition of the law: the reference controller, the governors and
    the drawing of Figure 4.7 call it. Works on CasADi symbols and on numbers.

    Parameters
    ----------
    kp, kd : float or casadi expression
        Proportional and derivative gains (Table 5.3).
    e : array_like or casadi vector (6,)
        Tracking error xi_r - xi_c (the governors may bound it first).
    de : array_like or casadi vector (6,)
        Rate error dxi_r - dxi_c.
    ddxi_r : array_like or casadi vector (6,)
        Feed-forward reference acceleration.

    Returns
    -------
    numpy.ndarray or casadi vector
        The requested acceleration u_r, same kind as the inputs.

    Examples
    --------
    >>> import numpy as np
    >>> from formation_blocks.blocks.reference import pd_law
    >>> pd_law(100.0, 15.0, np.ones(6), np.zeros(6), np.zeros(6))[:2]
    array([100., 100.])
    """
    if not isinstance(e, ca.SX | ca.MX | ca.DM):
        e, de, ddxi_r = (np.asarray(v, dtype=float) for v in (e, de, ddxi_r))
    return ddxi_r + kd * de + kp * e  # (4.16), E5


@lru_cache(maxsize=64)
def _controller_functions(
    limits_velocity: str, solver: str, correction: bool, nfleet: int = 0
) -> tuple[ca.Function, ca.Function]:
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", 12), ca.MX.sym("u", 24)
    p = ca.MX.sym("p", 2 + len(correction_param_names(nfleet)))  # kp, kd, then the QP's
    kp, kd = p[0], p[1]
    xi_c, dxi_c = x[0:6], x[6:12]
    xi_r, dxi_r, ddxi_r = u[0:6], u[6:12], u[12:18]
    d_max, d_min = u[18:21], u[21:24]
    u_r = pd_law(kp, kd, xi_r - xi_c, dxi_r - dxi_c, ddxi_r)
    fcn = _correction_function(limits_velocity, solver, correction, nfleet)
    c_a, qp_slack, _, a1, a2, ap1, an1, ap2, an2, _ = fcn(xi_c, dxi_c, u_r, d_max, d_min, p[2:])
    ddxi_c = u_r + c_a  # controlled reference acceleration
    names = ["t", "x", "u", "p"]
    update = ca.Function(
        "reference_controller_update", [t, x, u, p], [ca.vertcat(dxi_c, ddxi_c)], names, ["y"]
    )
    output = ca.Function(
        "reference_controller_output",
        [t, x, u, p],
        [ca.vertcat(xi_c, dxi_c, ddxi_c, c_a, a1, a2, ap1, an1, ap2, an2, qp_slack)],
        names,
        ["y"],
    )
    if not correction:  # no solver inside: SX evaluates faster
        update, output = update.expand(), output.expand()
    return update, output


@renamed_keywords(quad_params="vehicle", params="controller")
def reference_controller(
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
    correction: bool = True,
    limits_velocity: str = "point",
    solver: str = "daqp",
    name: str = "reference_controller",
    fleet: Sequence[QuadrotorParams] | None = None,
) -> ct.NonlinearIOSystem:
    """The reference controller of Figure 4.7: PD (4.16) and correction QP (4.19)-(4.38).

    ``ddxi_c = u^r + c_a`` with ``u^r = ddxi_r + k_d (dxi_r - dxi_c) + k_p (xi_r
    - xi_c)`` (ERRATA E5) and ``c_a`` the smallest correction (weights H_a)
    that keeps the required accelerations (4.10)-(4.11) of both extreme points
    inside the corridor (3.65)-(3.66) (ERRATA E6, E7). Where that is impossible
    the least L1 violation is accepted and reported in ``qp_slack``. When the
    limits hold with c_a = 0, c_a is exactly 0.

    Parameters
    ----------
    vehicle : QuadrotorParams, optional
        Physical limits; Table 5.2 by default.
    controller : ReferenceControllerParams, optional
        Gains and QP weights; Table 5.3 by default.
    correction : bool, optional
        False: pure PD (c_a = 0); the required accelerations and the corridor
        are still output for plotting.
    limits_velocity : {"point", "origin", "zero"}, optional
        Velocity for the limits (ERRATA C6): each extreme point's velocity
        (default), the reference origin's, or zero (Table 5.1 limits).
    solver : {"daqp", "qpoases", "osqp", "highs"}, optional
        CasADi conic plugin for the QP (DAQP by default).
    name : str, optional
        System name.
    fleet : sequence of QuadrotorParams, optional
        The constants of each vehicle of a fleet whose vehicles differ: the
        corridor is then the weakest vehicle's, componentwise (the smallest
        a_pos, the largest a_neg, each at the point's velocity), and the block
        reads the limit constants of vehicle i as ``vehicle<i>.m`` ...
        (:func:`fleet_limit_names`) instead of ``m`` ...: the conservative
        reading of the thesis's single corridor. None: ``vehicle`` for all.

    Returns
    -------
    control.NonlinearIOSystem
        12 states ``xi_c[0..5], dxi_c[0..5]`` (initial 0, ERRATA C1); 24
        inputs ``xi_r, dxi_r, ddxi_r [0..5], d_max, d_min [0..2]``; 43 outputs
        ``xi_c, dxi_c, ddxi_c, c_a [0..5], a_max1, a_max2, a_pos1, a_neg1,
        a_pos2, a_neg2 [0..2], qp_slack``.

    Raises
    ------
    ValueError
        If ``limits_velocity`` or ``solver`` is not one of the options.

    Examples
    --------
    >>> import control as ct, numpy as np
    >>> import formation_blocks.blocks.reference as rc
    >>> block = rc.reference_controller(correction=False)
    >>> lin = ct.linearize(block, np.zeros(12), np.zeros(24))
    >>> np.round(sorted(set(np.round(lin.poles(), 3)), key=np.imag), 3)
    array([-7.5-6.614j, -7.5+6.614j])
    """
    _check_options(limits_velocity, solver)
    vehicle, controller = _check_params(vehicle, controller)
    fleet = check_fleet(fleet)
    update, output = _controller_functions(limits_velocity, solver, bool(correction), len(fleet))
    return casadi_nlsys(
        update,
        output,
        inputs=REFERENCE_CONTROLLER_INPUTS,
        outputs=REFERENCE_CONTROLLER_OUTPUTS,
        states=REFERENCE_CONTROLLER_STATES,
        name=name,
        params=ParamValues(
            _param_values(vehicle, controller, ("kp", "kd"))
            | fleet_param_values(fleet, vehicle, controller)
        ),
    )


def check_fleet(fleet) -> tuple:
    """``fleet`` as a tuple of QuadrotorParams (empty for None), or a TypeError."""
    fleet = tuple(fleet or ())
    bad = [k for k, q in enumerate(fleet, start=1) if not isinstance(q, QuadrotorParams)]
    if bad:
        raise TypeError(
            f"fleet: entry {bad[0]} is a {type(fleet[bad[0] - 1]).__name__}; give one "
            "QuadrotorParams per vehicle, vehicle 1 first"
        )
    return fleet


@renamed_keywords(quad_params="vehicle", params="controller")
def fleet_param_values(fleet: tuple, vehicle, controller) -> dict:
    """The correction's params (:func:`correction_param_names`) of ``fleet`` (or the fleet's)."""
    if not fleet:
        return _param_values(vehicle, controller, CORRECTION_PARAMS)
    values = {
        f"vehicle{i}.{k}": float(getattr(q, k))
        for i, q in enumerate(fleet, start=1)
        for k in LIMIT_PARAMS
    }
    return values | _param_values(vehicle, controller, CORRECTION_PARAMS[len(LIMIT_PARAMS) :])


# --------------------------------------------------------------------------- Figure 4.7 models
def reference_controller_structure(
    name: str = "reference_controller_structure", **controller_kwargs
) -> ct.InterconnectedSystem:
    """The structure of Figure 4.7: reference trajectory into the reference controller.

    The trajectory's ``xi_r``, ``dxi_r``, ``ddxi_r`` drive the controller;
    the formation's extreme points ``d_max``, ``d_min`` are external inputs and
    every controller output is an external output.

    Parameters
    ----------
    name : str
        Name of the interconnection.
    **controller_kwargs
        Arguments of :func:`formation_blocks.reference_controller`.

    Returns
    -------
    control.InterconnectedSystem
        Two blocks, ``reference_trajectory`` and ``reference_controller``;
        inputs ``d_max[0..2]``, ``d_min[0..2]``; outputs the controller's.

    Examples
    --------
    >>> from formation_blocks.blocks.reference import reference_controller_structure
    >>> sys = reference_controller_structure()
    >>> [s.name for s in sys.syslist]
    ['reference_trajectory', 'reference_controller']
    """
    from formation_blocks.blocks.trajectory import reference_trajectory

    trajectory = reference_trajectory()
    controller = reference_controller(**controller_kwargs)
    connections = [
        [f"{controller.name}.{s}", f"{trajectory.name}.{s}"] for s in trajectory.output_labels
    ]
    extremes = [s for s in controller.input_labels if s.startswith(("d_max", "d_min"))]
    return ct.interconnect(
        [trajectory, controller],
        connections=connections,
        inplist=[f"{controller.name}.{s}" for s in extremes],
        inputs=extremes,
        outlist=[f"{controller.name}.{s}" for s in controller.output_labels],
        outputs=list(controller.output_labels),
        name=name,
    )


@renamed_keywords(quad_params="vehicle", params="controller")
def reference_controller_internals(
    name: str = "reference_controller_internals",
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
    limits_velocity: str = "point",
    solver: str = "daqp",
) -> ct.InterconnectedSystem:
    """Figure 4.7 with the inside of the reference controller drawn as blocks.

    The block :func:`formation_blocks.reference_controller` is one system; here
    its parts are separate python-control blocks wired as the thesis's
    schematic shows them:

    * ``pd_law_4_16``: the PD (4.16), :func:`pd_law`, the same function the block uses;
    * ``point_velocities_4_10``: the velocities ``v1, v2`` of the extreme points
      ``d_max, d_min`` (4.10)-(4.13), where the limits are evaluated (ERRATA C6);
    * ``limits_3_61_3_66``: the acceleration corridor of each point;
    * ``correction_qp_4_19_4_38``: the QP, the smallest ``c_a`` that keeps
      both points in their corridors;
    * ``double_integrator``: ``ddxi_c = u_r + c_a``, the controlled reference
      ``xi_c, dxi_c`` fed back to the PD and the QP.

    Every block evaluates the library's own functions, so the system also
    simulates (slowly: the parts are not compiled together); it exists to be
    drawn (``block_diagram``, ``docs/_static/diagrams/fig4_7_reference_controller.svg``).

    Parameters
    ----------
    name : str
        Name of the interconnection.
    vehicle, controller, limits_velocity, solver
        As for :func:`formation_blocks.reference_controller` (``controller`` is its
        :class:`ReferenceControllerParams`).

    Returns
    -------
    control.InterconnectedSystem
    """
    from formation_blocks.blocks.trajectory import reference_trajectory
    from formation_blocks.blocks.vehicle import acceleration_limits

    quad = check_params(vehicle, QuadrotorParams, "vehicle")
    gains = check_params(controller, ReferenceControllerParams, "controller")
    vec = _labels
    trajectory = reference_trajectory()
    pd = ct.nlsys(
        None,
        lambda t, x, u, p: pd_law(
            gains.kp, gains.kd, u[0:6] - u[18:24], u[6:12] - u[24:30], u[12:18]
        ),  # (4.16), ERRATA E5: the law the reference controller itself uses
        inputs=vec("xi_r", 6)
        + vec("dxi_r", 6)
        + vec("ddxi_r", 6)
        + vec("xi_c", 6)
        + vec("dxi_c", 6),
        outputs=vec("u_r", 6),
        name="pd_law_4_16",
    )

    def velocities(t, x, u, p):
        xi, dxi = u[0:6], u[6:12]
        return np.r_[
            required_acceleration(xi, dxi, np.zeros(6), u[12:15])[1],
            required_acceleration(xi, dxi, np.zeros(6), u[15:18])[1],
        ]  # (4.10)-(4.13)

    points = ct.nlsys(
        None,
        velocities,
        inputs=vec("xi_c", 6) + vec("dxi_c", 6) + vec("d_max", 3) + vec("d_min", 3),
        outputs=vec("v1", 3) + vec("v2", 3),
        name="point_velocities_4_10",
    )

    def corridor(t, x, u, p):
        (pos1, neg1), (pos2, neg2) = (
            acceleration_limits(quad, u[:3]),
            acceleration_limits(quad, u[3:]),
        )
        return np.r_[pos1, neg1, pos2, neg2]  # (3.61)-(3.66)

    limits = ct.nlsys(
        None,
        corridor,
        inputs=vec("v1", 3) + vec("v2", 3),
        outputs=vec("a_pos1", 3) + vec("a_neg1", 3) + vec("a_pos2", 3) + vec("a_neg2", 3),
        name="limits_3_61_3_66",
    )
    options = {"limits_velocity": limits_velocity, "solver": solver}
    qp = ct.nlsys(
        None,
        lambda t, x, u, p: (
            solve_correction(
                u[6:12],
                u[12:18],
                u[0:6],
                u[18:21],
                u[21:24],
                vehicle=quad,
                controller=gains,
                **options,
            ).c_a
        ),  # (4.19)-(4.38); it evaluates the corridor itself from the same velocities
        inputs=vec("u_r", 6)
        + vec("xi_c", 6)
        + vec("dxi_c", 6)
        + vec("d_max", 3)
        + vec("d_min", 3)
        + vec("a_pos1", 3)
        + vec("a_neg1", 3)
        + vec("a_pos2", 3)
        + vec("a_neg2", 3),
        outputs=vec("c_a", 6),
        name="correction_qp_4_19_4_38",
    )
    integrator = ct.nlsys(
        lambda t, x, u, p: np.r_[x[6:12], u[0:6] + u[6:12]],  # ddxi_c = u_r + c_a
        lambda t, x, u, p: x,
        inputs=vec("u_r", 6) + vec("c_a", 6),
        outputs=vec("xi_c", 6) + vec("dxi_c", 6),
        states=vec("xi_c", 6) + vec("dxi_c", 6),
        name="double_integrator",
    )
    blocks = [trajectory, pd, points, limits, qp, integrator]
    extremes = vec("d_max", 3) + vec("d_min", 3)
    return ct.interconnect(
        blocks,
        inplist=[[f"{b.name}.{s}" for b in (points, qp)] for s in extremes],
        inputs=extremes,
        outlist=vec("double_integrator.xi_c", 6)
        + vec("double_integrator.dxi_c", 6)
        + vec("correction_qp_4_19_4_38.c_a", 6),
        outputs=vec("xi_c", 6) + vec("dxi_c", 6) + vec("c_a", 6),
        name=name,
    )
