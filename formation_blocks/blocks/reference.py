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

The correction QP is always solvable: each of the six rows gets a slack
``s >= 0`` with an exact L1 penalty ``slack_weight * sum(s)``::

    min  1/2 c' H_a c + w 1's   s.t.  a_neg - s <= A c + a(u^r) <= a_pos + s,  s >= 0

When the limits can be met (and ``w`` exceeds the largest multiplier) the
slack is zero and ``c`` is the solution of (4.19)-(4.38). They cannot always
be met: the 6x6 matrix ``A = [A_dmax; A_dmin]`` has rank 5, because the
difference ``a_1 - a_2`` along ``d_max - d_min`` is the centripetal term
``-|omega x (d_max - d_min)|^2 / |d_max - d_min|``, which no acceleration
changes. At a large rate ``omega`` no correction fits the corridor; the QP
then returns the least violation and ``qp_slack > 0`` reports it.

With DAQP (the default) the QP is solved first without slack, as (4.19)-(4.38)
print it: H_a is positive definite there, so DAQP needs none of the proximal
iterations the singular slacked Hessian needs. Its answer is taken when it
meets the slacked QP's optimality conditions at s = 0 (the rows met,
``H_a c + A' lam = 0``, complementarity, ``|lam_i| < w``); otherwise, and
where the corridor is empty (a_neg > a_pos), the slacked QP is solved. The
minimiser in c is unique, so both give the same c_a (to 1e-14 against
qpOASES on the slacked QP, against 4e-10 from DAQP's proximal iterations).

When ``c = 0`` already satisfies the limits, c_a is *exactly* zero: the QP
(whose unique minimiser is then c = 0) is skipped by a short-circuit
``ca.if_else`` and no solver round-off leaks into the reference. The QP
solver (``ca.conic``) is built once per plugin and shared by every parameter
set; it is called symbolically inside the block's CasADi function of
``(t, x, u)``, so the composed engine and the exact linearization see it
(CasADi differentiates through the QP solution).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.params import (
    QuadrotorParams,
    ReferenceControllerParams,
    check_params,
    param_values,
)
from formation_blocks.blocks.vehicle import LIMIT_PARAMS, _limits_expr
from formation_blocks.core.block import casadi_nlsys, param_namespace
from formation_blocks.core.params import ParamValues
from formation_blocks.core.rotations import euler_rate_matrix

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

LIMITS_VELOCITY_OPTIONS = ("point", "origin", "zero")
"""Velocity at which the limits (3.61)-(3.66) are evaluated (ERRATA C6):
each extreme point's own velocity ``dr_c + omega x d`` (default), the
reference origin's ``dr_c``, or zero (the constant limits of Table 5.1)."""

QP_SOLVERS = ("daqp", "qpoases", "osqp", "highs")
"""CasADi ``conic`` plugins the correction QP can use; ``daqp`` by default."""

# Options per plugin: quiet, never raise inside a simulation, tight tolerances.
# DAQP needs ``eps_prox > 0`` (proximal-point iterations) because the Hessian is
# only semidefinite in the slack variables; with a small ``eta_prox`` the
# iterations converge to the exact minimiser (agrees with qpOASES to ~1e-9 on
# random active and infeasible cases, analysis/benchmark_reference_qp.py).
# OSQP is a first-order (ADMM) method: even with polishing it is only
# approximate here (errors up to ~1e-2 m/s^2 seen on random active cases),
# because the exact-penalty weight makes the problem badly scaled.
_SOLVER_OPTIONS: dict[str, dict] = {
    "daqp": {"daqp": {"eps_prox": 1e-2, "eta_prox": 1e-10}},
    "qpoases": {"printLevel": "none"},
    "osqp": {
        "osqp": {
            "verbose": False,
            "eps_abs": 1e-7,
            "eps_rel": 1e-7,
            "polish": True,
            "polish_refine_iter": 10,
            "max_iter": 50000,
        }
    },
    "highs": {"highs": {"output_flag": False}},
}


def _labels(name: str, n: int) -> list[str]:
    return [f"{name}[{i}]" for i in range(n)]


REFERENCE_CONTROLLER_STATES = tuple(_labels("xi_c", 6) + _labels("dxi_c", 6))
REFERENCE_CONTROLLER_INPUTS = tuple(
    _labels("xi_r", 6)
    + _labels("dxi_r", 6)
    + _labels("ddxi_r", 6)
    + _labels("d_max", 3)
    + _labels("d_min", 3)
)
REFERENCE_CONTROLLER_OUTPUTS = tuple(
    _labels("xi_c", 6)
    + _labels("dxi_c", 6)
    + _labels("ddxi_c", 6)
    + _labels("c_a", 6)
    + _labels("a_max1", 3)
    + _labels("a_max2", 3)
    + _labels("a_pos1", 3)
    + _labels("a_neg1", 3)
    + _labels("a_pos2", 3)
    + _labels("a_neg2", 3)
    + ["qp_slack"]
)


# --------------------------------------------------------------------------- kinematics


def _vector(value, n: int, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size != n:
        raise ValueError(f"{what} must have {n} entries, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite, got {v}")
    return v


@lru_cache(maxsize=1)
def required_acceleration_function() -> ca.Function:
    """CasADi function of the motion of one extreme point, (4.10)-(4.13).

    ``required_acceleration(xi, dxi, ddxi, d) -> (a, v, omega, omega_dot)``

    Inputs: the reference state ``xi = (r_c, delta)`` (6), its rate ``dxi``
    (6) and acceleration ``ddxi`` (6), and the world-frame offset ``d`` (3) of
    the point from the reference origin. Outputs: the point's acceleration
    ``a`` (4.10)/(4.11) [m/s^2], its velocity ``v = dr_c + omega x d`` [m/s]
    (ERRATA C6), the angular velocity ``omega`` (4.12) [rad/s] and
    acceleration ``omega_dot`` (4.13) [rad/s^2], world frame.

    Returns
    -------
    casadi.Function
    """
    xi, dxi, ddxi = ca.SX.sym("xi", 6), ca.SX.sym("dxi", 6), ca.SX.sym("ddxi", 6)
    d = ca.SX.sym("d", 3)
    delta, ddelta, dddelta = xi[3:6], dxi[3:6], ddxi[3:6]
    omega = ca.mtimes(euler_rate_matrix(delta), ddelta)  # (4.12), W_R_R per ERRATA E1
    # (4.13): d/dt of (4.12) along the trajectory, = W_R_E dddelta + (dW_R_E/dt) ddelta
    omega_dot = ca.jtimes(omega, ca.vertcat(delta, ddelta), ca.vertcat(ddelta, dddelta))
    a = ddxi[0:3] + ca.cross(omega_dot, d) + ca.cross(omega, ca.cross(omega, d))  # (4.10)
    v = dxi[0:3] + ca.cross(omega, d)  # ERRATA C6: velocity of the point
    return ca.Function(
        "required_acceleration",
        [xi, dxi, ddxi, d],
        [a, v, omega, omega_dot],
        ["xi", "dxi", "ddxi", "d"],
        ["a", "v", "omega", "omega_dot"],
    )


def required_acceleration(xi, dxi, ddxi, d) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration (4.10) and velocity (ERRATA C6) of a point of the reference frame.

    Parameters
    ----------
    xi, dxi, ddxi : array_like, shape (6,)
        Reference state (x_c, y_c, z_c, alpha, beta, gamma), rate, acceleration.
    d : array_like, shape (3,)
        World-frame offset of the point from the reference origin [m].

    Returns
    -------
    a, v : ndarray, shape (3,)
        Acceleration [m/s^2] and velocity [m/s] of the point.
    """
    a, v, _, _ = required_acceleration_function()(
        _vector(xi, 6, "xi"), _vector(dxi, 6, "dxi"), _vector(ddxi, 6, "ddxi"), _vector(d, 3, "d")
    )
    return np.asarray(a).reshape(-1), np.asarray(v).reshape(-1)


@lru_cache(maxsize=1)
def acceleration_constraint_function() -> ca.Function:
    """The affine form of (4.10): ``a = A_d ddxi + b`` (ERRATA E6).

    ``acceleration_constraint(xi, dxi, d) -> (A_d, b, v)`` with
    ``A_d = da/dddxi = [I3, G(d)]`` (3x6) from ``ca.jacobian`` and
    ``b = a(ddxi = 0)`` (the terms h of (4.23) and the centripetal term
    ``omega x (omega x d)``), ``v`` the point velocity.

    Returns
    -------
    casadi.Function
    """
    xi, dxi, ddxi = ca.SX.sym("xi", 6), ca.SX.sym("dxi", 6), ca.SX.sym("ddxi", 6)
    d = ca.SX.sym("d", 3)
    a, v, _, _ = required_acceleration_function()(xi, dxi, ddxi, d)
    A_d = ca.jacobian(a, ddxi)  # (4.26) [I3, G], derived, not typed (ERRATA E6)
    if ca.depends_on(A_d, ddxi):  # pragma: no cover - guards the derivation
        raise RuntimeError("(4.10) is not affine in the acceleration: check the kinematics")
    b = ca.substitute(a, ddxi, ca.DM.zeros(6))
    return ca.Function(
        "acceleration_constraint", [xi, dxi, d], [A_d, b, v], ["xi", "dxi", "d"], ["A", "b", "v"]
    )


# --------------------------------------------------------------------------- correction QP


def _check_options(limits_velocity: str, solver: str) -> None:
    if limits_velocity not in LIMITS_VELOCITY_OPTIONS:
        raise ValueError(
            f"limits_velocity={limits_velocity!r} is not known: choose one of "
            + ", ".join(repr(o) for o in LIMITS_VELOCITY_OPTIONS)
            + " (ERRATA C6)"
        )
    if solver not in QP_SOLVERS:
        raise ValueError(
            f"solver={solver!r} is not a supported QP plugin: choose one of "
            + ", ".join(repr(o) for o in QP_SOLVERS)
        )


def _check_params(quad_params, params) -> tuple[QuadrotorParams, ReferenceControllerParams]:
    quad_params = QuadrotorParams() if quad_params is None else quad_params
    params = ReferenceControllerParams() if params is None else params
    if not isinstance(quad_params, QuadrotorParams):
        raise TypeError(f"quad_params must be a QuadrotorParams, got {type(quad_params).__name__}")
    if not isinstance(params, ReferenceControllerParams):
        raise TypeError(f"params must be a ReferenceControllerParams, got {type(params).__name__}")
    return quad_params, params


@lru_cache(maxsize=64)
def _qp_solver(solver: str, a_sparsity: str, nc: int) -> ca.Function:
    """The conic solver of the slacked QP, built once per plugin and (serialized) sparsity."""
    a_sparsity = ca.Sparsity.deserialize(a_sparsity)
    h_sparsity = ca.diagcat(ca.Sparsity.diag(nc), ca.Sparsity(nc, nc))  # no Hessian on s
    options = dict(_SOLVER_OPTIONS[solver], error_on_fail=False)
    if solver == "qpoases":
        _drop_qpoases_banner()
    return ca.conic(
        f"reference_correction_{solver}", solver, {"h": h_sparsity, "a": a_sparsity}, options
    )


@lru_cache(maxsize=64)
def _hard_qp_solver(solver: str, a_sparsity: str, nc: int) -> ca.Function:
    """The conic solver of (4.19)-(4.38) without slack: H_a positive definite, no
    proximal iterations (:data:`_HARD_SOLVER_OPTIONS`)."""
    options = dict(_HARD_SOLVER_OPTIONS[solver], error_on_fail=False)
    sparsity = {"h": ca.Sparsity.diag(nc), "a": ca.Sparsity.deserialize(a_sparsity)}
    return ca.conic(f"reference_correction_hard_{solver}", solver, sparsity, options)


# The plugins that solve the QP without slack first. DAQP needs proximal iterations
# on the slacked QP (its Hessian is singular in s): 10.5 of them a solve on the thesis
# run, against 3.5 active-set iterations without slack, where H_a is positive definite
# and DAQP solves it directly (analysis/benchmark_reference_qp.py). qpOASES raises on
# an infeasible QP instead of returning, OSQP and HiGHS gain nothing: they solve the
# slacked QP only.
_HARD_SOLVER_OPTIONS: dict[str, dict] = {"daqp": {}}

# How closely the hard QP's answer must satisfy its optimality conditions to be taken
# (see _exact_penalty_optimum): the rows to DAQP's own primal tolerance [m/s^2], the
# stationarity and complementarity relative to the sizes involved.
_KKT_PRIMAL_TOL = 1e-6
_KKT_RELATIVE_TOL = 1e-9


@lru_cache(maxsize=8)
def _exact_penalty_optimum(a_sparsity: str) -> ca.Function:
    """``(weights, A, c, lam, lo, hi, w) -> 1`` where (c, s = 0) solves the slacked QP.

    ``c`` and ``lam`` come from the QP without slack, ``min 1/2 c' H_a c`` s.t.
    ``lo <= A c <= hi``. They solve it when the KKT conditions hold: the rows
    are met, ``H_a c + A' lam = 0``, and ``lam_i`` is nonzero only at the bound
    its sign names (CasADi's convention: positive at hi). (c, s = 0) then also
    solves the slacked QP when ``|lam_i| < w`` (the KKT condition of slack
    ``s_i``: ``w - |lam_i| = mu_i >= 0``). ``c`` is that QP's unique minimiser
    (H_a is positive definite in c): the same correction, found without the
    slack variables and the proximal iterations they need. NaN or inf give 0.
    """
    A = ca.SX.sym("A", ca.Sparsity.deserialize(a_sparsity))
    nc, nrows = A.size2(), A.size1()
    weights, c, w = ca.SX.sym("weights", nc), ca.SX.sym("c", nc), ca.SX.sym("w")
    lam, lo, hi = ca.SX.sym("lam", nrows), ca.SX.sym("lo", nrows), ca.SX.sym("hi", nrows)
    rows = ca.mtimes(A, c)
    # a bound enters the gap only where its multiplier is nonzero (no 0 * inf)
    gap = ca.if_else(lam > 0, lam * (hi - rows), ca.if_else(lam < 0, -lam * (rows - lo), 0))
    # every number the certificate reads must be finite: fmax and mmax skip a NaN, and an
    # overflowed scale (inf) would accept any residual. sum |v| < inf fails NaN, inf and
    # sums that overflow.
    parts = [c, lam, rows, weights * c, ca.mtimes(A.T, lam), gap]
    finite = ca.sum1(ca.vertcat(*[ca.sum1(ca.fabs(v)) for v in parts])) < ca.inf
    primal = ca.mmax(ca.vertcat(lo - rows, rows - hi)) <= _KKT_PRIMAL_TOL
    scale = 1 + ca.mmax(ca.fabs(weights * c))
    stationary = ca.mmax(ca.fabs(weights * c + ca.mtimes(A.T, lam))) <= _KKT_RELATIVE_TOL * scale
    complementary = ca.mmax(gap) <= _KKT_PRIMAL_TOL * (1 + ca.mmax(ca.fabs(lam)))
    penalty = ca.mmax(ca.fabs(lam)) < w
    optimal = ca.logic_and(ca.logic_and(stationary, complementary), penalty)
    return ca.Function(
        "exact_penalty_optimum",
        [weights, A, c, lam, lo, hi, w],
        [ca.logic_and(ca.logic_and(finite, primal), optimal)],
        ["weights", "A", "c", "lam", "lo", "hi", "w"],
        ["exact"],
    )


def _slacked_solution(qp: ca.Function, weights, A, lo, hi, w, nc: int):
    """``(c, lam, qp_slack, 1)`` from the slacked QP: (4.19) with (4.38) per ERRATA E7."""
    rows = slacked_constraints(A, 0, lo, hi, nc)  # (4.38), E7, one slack a row
    H = ca.diagcat(ca.diag(weights), ca.MX(nc, nc))  # (4.19) H_a, none on s
    g = ca.vertcat(ca.DM.zeros(nc), w * ca.DM.ones(nc))  # L1 exact penalty
    sol = qp(h=H, g=g, **rows)
    z, lam_a = sol["x"], sol["lam_a"]
    slack = ca.fmax(ca.mmax(z[nc:]), 0)
    return ca.vertcat(z[:nc], lam_a[:nc] + lam_a[nc:], slack, ca.MX(1))


@lru_cache(maxsize=64)
def _hard_then_slacked(solver: str, a_sparsity: str, nc: int) -> ca.Function:
    """``(weights, A, lo, hi, w) -> (c, lam, qp_slack, 1)``: the QP without slack first.

    (4.19)-(4.38) as printed, without slack (H_a positive definite: no proximal
    iterations); the slacked QP only when that answer is not the slacked QP's
    minimiser (:func:`_exact_penalty_optimum`: infeasible, or a multiplier above
    the penalty weight) or the corridor is empty somewhere (a_neg > a_pos: no QP
    without slack, the plugins refuse it). The QP without slack is solved once;
    its answer enters the choice as an argument of the short-circuit.
    """
    A = ca.MX.sym("A", ca.Sparsity.deserialize(a_sparsity))
    nrows = A.size1()
    weights, c, w = ca.MX.sym("weights", nc), ca.MX.sym("c", nc), ca.MX.sym("w")
    lam, lo, hi = ca.MX.sym("lam", nrows), ca.MX.sym("lo", nrows), ca.MX.sym("hi", nrows)
    slacked_qp = _qp_solver(solver, _slacked_sparsity(a_sparsity, nc), nc)
    slacked = _slacked_solution(slacked_qp, weights, A, lo, hi, w, nc)
    exact = _exact_penalty_optimum(a_sparsity)(weights, A, c, lam, lo, hi, w)
    choose = ca.Function(
        "take_or_slacked",
        [c, lam, weights, A, lo, hi, w],
        [ca.if_else(exact, ca.vertcat(c, lam, 0, 1), slacked, True)],
    )
    hard_qp = _hard_qp_solver(solver, a_sparsity, nc)
    sol = hard_qp(h=ca.diag(weights), g=ca.DM.zeros(nc), a=A, lba=lo, uba=hi)
    (hard,) = choose.call([sol["x"], sol["lam_a"], weights, A, lo, hi, w], True, False)
    result = ca.if_else(ca.mmin(hi - lo) >= 0, hard, slacked, True)
    return ca.Function("hard_then_slacked", [weights, A, lo, hi, w], [result])


def _slacked_sparsity(a_sparsity: str, nc: int) -> str:
    """The serialized sparsity of the slacked QP's rows for rows of ``a_sparsity``."""
    A = ca.MX.sym("A", ca.Sparsity.deserialize(a_sparsity))
    bound = ca.MX(A.size1(), 1)
    return slacked_constraints(A, 0, bound, bound, nc)["a"].sparsity().serialize()


class _WithoutBanner:
    """sys.stdout, less qpOASES's licence banner (and nothing else)."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        if _QPOASES_BANNER in text:
            text = text.replace(_QPOASES_BANNER, "")
        return self._stream.write(text) if text else 0

    def __getattr__(self, name):  # flush, fileno, isatty, encoding, ... of the real stream
        return getattr(self._stream, name)


# qpOASES prints this from its constructor, before CasADi passes printLevel "none"
# on, and again for every new solver memory (the first call of each function that
# embeds the QP). CasADi sends it through Python's sys.stdout, so it would land in
# every notebook cell that uses solver="qpoases".
_QPOASES_BANNER = (
    "\nqpOASES -- An Implementation of the Online Active Set Strategy.\n"
    "Copyright (C) 2007-2015 by Hans Joachim Ferreau, Andreas Potschka,\n"
    "Christian Kirches et al. All rights reserved.\n\n"
    "qpOASES is distributed under the terms of the \n"
    "GNU Lesser General Public License 2.1 in the hope that it will be \n"
    "useful, but WITHOUT ANY WARRANTY; without even the implied warranty \n"
    "of MERCHANTABILITY or FITNESS FOR A PARTICULAR PURPOSE. \n"
    "See the GNU Lesser General Public License for more details.\n\n"
)


def _drop_qpoases_banner() -> None:
    """Filter the banner out of sys.stdout from now on (once; idempotent)."""
    import sys

    if sys.stdout is not None and not isinstance(sys.stdout, _WithoutBanner):
        sys.stdout = _WithoutBanner(sys.stdout)


def correction_function(
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
    limits_velocity: str = "point",
    solver: str = "daqp",
    correction: bool = True,
) -> ca.Function:
    """The correction (4.19)-(4.38) as one CasADi function (MX, solver inside).

    ``reference_correction(xi, dxi, u_r, d_max, d_min) -> (c_a, qp_slack, lam,
    a_max1, a_max2, a_pos1, a_neg1, a_pos2, a_neg2, active)``

    ``u_r`` is the PD output (4.16); ``a_max1, a_max2`` are the required
    accelerations (4.10)-(4.11) of the corrected acceleration ``u_r + c_a``;
    ``a_pos*, a_neg*`` the corridor (3.65)-(3.66) at each point's velocity per
    ``limits_velocity``. ``lam`` (6) are the multipliers of the rows
    ``a_neg <= A c + a(u_r) <= a_pos`` (positive at an upper, negative at a
    lower limit, CasADi's convention), so ``H_a c_a + A' lam = 0`` when the
    slack is zero. ``active`` is 1 when ``c = 0`` violated the limits and the
    QP was solved, 0 when c_a = 0 was returned exactly without a solve.
    With ``correction=False`` c_a, lam, qp_slack and active are zero.

    Parameters
    ----------
    quad_params : QuadrotorParams, optional
        Limits (3.61)-(3.66); Table 5.2 by default.
    params : ReferenceControllerParams, optional
        Weights h1..h6 and slack_weight; Table 5.3 by default.
    limits_velocity : {"point", "origin", "zero"}
        See :data:`LIMITS_VELOCITY_OPTIONS` (ERRATA C6).
    solver : {"daqp", "qpoases", "osqp", "highs"}
        CasADi conic plugin.
    correction : bool
        False: no QP, c_a = 0.

    Returns
    -------
    casadi.Function
    """
    _check_options(limits_velocity, solver)
    quad_params, params = _check_params(quad_params, params)
    return _bound_correction(quad_params, params, limits_velocity, solver, bool(correction))


CORRECTION_PARAMS = LIMIT_PARAMS + ("h1", "h2", "h3", "h4", "h5", "h6", "slack_weight")
"""The values the correction QP reads: the limits (3.61)-(3.66) and the weights."""
CONTROLLER_PARAMS = ("kp", "kd") + CORRECTION_PARAMS
"""python-control params of ``reference_controller`` (QuadrotorParams and
ReferenceControllerParams fields)."""


def fleet_limit_names(n: int) -> tuple[str, ...]:
    """The limit constants of a mixed fleet of ``n`` vehicles: ``vehicle1.m`` ... ``vehicleN.ft_max``."""
    return tuple(f"vehicle{i}.{k}" for i in range(1, n + 1) for k in LIMIT_PARAMS)


def correction_param_names(nfleet: int = 0) -> tuple[str, ...]:
    """The params a correction QP reads, in the order of its ``p``: the limit constants
    (the fleet's, or each of ``nfleet`` vehicles' own), then the weights."""
    limits = fleet_limit_names(nfleet) if nfleet else LIMIT_PARAMS
    return limits + CORRECTION_PARAMS[len(LIMIT_PARAMS) :]


def fleet_limits(p, nfleet: int):
    """``v -> (a_pos, a_neg)`` from the limit constants at the head of ``p``.

    With ``nfleet`` vehicles, each of the ``nfleet`` blocks of LIMIT_PARAMS is
    one vehicle's, and the corridor is the weakest vehicle's, componentwise (the
    smallest a_pos and the largest a_neg): the conservative reading of the
    thesis's one corridor for a fleet whose vehicles differ. Also returns the
    per-vehicle functions, for constraints of each vehicle's own.
    """
    limits_p = _limits_function()
    size = len(LIMIT_PARAMS)
    own = [
        (lambda v, k=k: limits_p(v, p[k * size : (k + 1) * size])) for k in range(max(1, nfleet))
    ]
    if len(own) == 1:
        return own[0], own

    def weakest(v):
        pairs = [f(v) for f in own]
        a_pos, a_neg = pairs[0]
        for hi, lo in pairs[1:]:
            a_pos, a_neg = ca.fmin(a_pos, hi), ca.fmax(a_neg, lo)
        return a_pos, a_neg

    return weakest, own


def _param_values(quad_params, params, names) -> dict[str, float]:
    return param_values((quad_params, params), names)  # checked by their rules at call time too


@lru_cache(maxsize=64)
def _bound_correction(quad_params, params, limits_velocity, solver, correction) -> ca.Function:
    """The correction at fixed parameter values (the 5-input form)."""
    fcn = _correction_function(limits_velocity, solver, correction)
    args = [ca.MX.sym(fcn.name_in(i), fcn.sparsity_in(i)) for i in range(5)]
    p = ca.DM(list(_param_values(quad_params, params, CORRECTION_PARAMS).values()))
    return ca.Function(
        "reference_correction", args, fcn(*args, p), fcn.name_in()[:5], fcn.name_out()
    )


@lru_cache(maxsize=1)
def _limits_function() -> ca.Function:
    """``(v, p) -> (a_pos, a_neg)``, (3.61)-(3.66), p = LIMIT_PARAMS (symbolic)."""
    v, p = ca.SX.sym("v", 3), ca.SX.sym("p", len(LIMIT_PARAMS))
    a_pos, a_neg = _limits_expr(param_namespace(p, dict.fromkeys(LIMIT_PARAMS, 1)), v)
    return ca.Function("acceleration_limits_p", [v, p], [a_pos, a_neg], ["v", "p"],
                       ["a_pos", "a_neg"])  # fmt: skip


def correction_rows(xi, dxi, points, limits, limits_velocity: str):
    """The rows of the correction QP and their corridor, one triple per point.

    ``a_k = A_k ddxi + b_k`` (4.26)/(4.36) from :func:`acceleration_constraint_function`
    for each world-frame offset in ``points``, and the corridor (3.65)-(3.66)
    ``limits(v) -> (a_pos, a_neg)`` at the velocity ``limits_velocity``
    chooses (ERRATA C6). Shared by this block and :mod:`formation_blocks.blocks.governors`.

    Parameters
    ----------
    xi, dxi : casadi.MX
        Reference state and rate (6 each).
    points : sequence of casadi.MX
        Offsets d (3 each) of the points whose acceleration is limited.
    limits : callable or sequence of callables
        ``v -> (a_pos, a_neg)``, the limits (3.61)-(3.66); one per point
        when each point has limits of its own (a vehicle of a mixed fleet).
    limits_velocity : {"point", "origin", "zero"}
        See :data:`LIMITS_VELOCITY_OPTIONS`.

    Returns
    -------
    A, b, upper, lower : casadi.MX
        Stacked rows (3 per point x 6), offsets, a_pos and a_neg.
    """
    constraint = acceleration_constraint_function()
    rows, offsets, upper, lower = [], [], [], []
    each = list(limits) if isinstance(limits, list | tuple) else [limits] * len(points)
    for d, point_limits in zip(points, each, strict=True):
        A_d, b, v_point = constraint(xi, dxi, d)  # a_k = A_d ddxi + b, (4.26)/(4.36)
        velocity = {"point": v_point, "origin": dxi[0:3], "zero": ca.DM.zeros(3)}
        a_pos, a_neg = point_limits(velocity[limits_velocity])  # (3.65)-(3.66), ERRATA C6
        rows.append(A_d)
        offsets.append(b)
        upper.append(a_pos)
        lower.append(a_neg)
    return ca.vertcat(*rows), ca.vertcat(*offsets), ca.vertcat(*upper), ca.vertcat(*lower)


def slacked_constraints(A, a_ur, lower, upper, nslack: int) -> dict:
    """(4.38) with ERRATA E7 and slack ``s >= 0``, as ``ca.conic`` arguments.

    The decision vector is ``(c, s)`` with ``c`` the correction (6) and
    ``nslack`` slacks: ``A c + S s >= lower - a(u)`` and ``A c - S s <=
    upper - a(u)`` with ``S = I`` (one slack per row, ``nslack`` = rows, an
    L1 penalty) or ``S = 1`` (one slack for every row, ``nslack`` = 1, an
    L-infinity penalty).

    Parameters
    ----------
    A : casadi.MX
        The rows (rows x 6).
    a_ur : casadi.MX
        The required accelerations with c = 0, ``A u_r + b``.
    lower, upper : casadi.MX
        The corridor a_neg, a_pos.
    nslack : int
        1 or the number of rows.

    Returns
    -------
    dict
        ``a, lba, uba, lbx, ubx`` for the conic solver.
    """
    nrows = A.size1()
    if nslack == nrows:
        S = ca.DM.eye(nrows)
    elif nslack == 1:
        S = ca.DM.ones(nrows, 1)
    else:  # pragma: no cover - internal use only
        raise ValueError(f"nslack = {nslack}: 1 or the number of rows ({nrows})")
    inf = ca.DM.inf(nrows)
    return {
        "a": ca.vertcat(ca.horzcat(A, S), ca.horzcat(A, -S)),
        "lba": ca.vertcat(lower - a_ur, -inf),
        "uba": ca.vertcat(inf, upper - a_ur),
        "lbx": ca.vertcat(-ca.DM.inf(A.size2()), ca.DM.zeros(nslack)),
        "ubx": ca.DM.inf(A.size2() + nslack),
    }


@lru_cache(maxsize=64)
def _correction_function(
    limits_velocity: str, solver: str, correction: bool, nfleet: int = 0
) -> ca.Function:
    """``(xi, dxi, u_r, d_max, d_min, p) -> ...``, p = correction_param_names(nfleet)."""
    xi, dxi, u_r = ca.MX.sym("xi", 6), ca.MX.sym("dxi", 6), ca.MX.sym("u_r", 6)
    d_max, d_min = ca.MX.sym("d_max", 3), ca.MX.sym("d_min", 3)
    names = correction_param_names(nfleet)
    p = ca.MX.sym("p", len(names))
    nlimits = len(names) - len(CORRECTION_PARAMS) + len(LIMIT_PARAMS)
    q = param_namespace(p[nlimits:], dict.fromkeys(CORRECTION_PARAMS[len(LIMIT_PARAMS) :], 1))
    limits, _ = fleet_limits(p, nfleet)  # SX calls inside the MX function, not MX operations
    A, a_of, upper, lower = correction_rows(
        xi, dxi, (d_max, d_min), limits, limits_velocity
    )  # [A_dmax; A_dmin], 6x6, rank 5; a(ddxi) = A ddxi + a_of
    corridor = [(upper[0:3], lower[0:3]), (upper[3:6], lower[3:6])]
    a_ur = ca.mtimes(A, u_r) + a_of  # required accelerations with c = 0

    zero6 = ca.DM.zeros(6)
    if correction:
        nc = 6
        weights = ca.vertcat(q.h1, q.h2, q.h3, q.h4, q.h5, q.h6)  # (4.19) H_a = diag
        lo, hi = lower - a_ur, upper - a_ur  # the rows lo <= A c <= hi of (4.38)

        def solve():
            if solver in _HARD_SOLVER_OPTIONS:
                qp = _hard_then_slacked(solver, A.sparsity().serialize(), nc)
                return qp.call([weights, A, lo, hi, q.slack_weight], True, False)[0]
            sparsity = _slacked_sparsity(A.sparsity().serialize(), nc)
            return _slacked_solution(
                _qp_solver(solver, sparsity, nc), weights, A, lo, hi, q.slack_weight, nc
            )

        # c = 0 feasible <=> it is the unique minimiser: return exact zeros, skip the QP
        inside = ca.logic_and(ca.mmin(a_ur - lower) >= 0, ca.mmin(upper - a_ur) >= 0)
        result = ca.if_else(inside, ca.DM.zeros(2 * nc + 2), solve(), True)
        c_a, lam, qp_slack, active = (
            result[:nc],
            result[nc : 2 * nc],
            result[2 * nc],
            result[2 * nc + 1],
        )
    else:
        c_a, lam, qp_slack, active = zero6, zero6, ca.MX(0), ca.MX(0)

    a_corr = ca.mtimes(A, u_r + c_a) + a_of  # (4.10)-(4.11) of the corrected motion
    return ca.Function(
        "reference_correction_p",
        [xi, dxi, u_r, d_max, d_min, p],
        [
            c_a,
            qp_slack,
            lam,
            a_corr[0:3],
            a_corr[3:6],
            corridor[0][0],
            corridor[0][1],
            corridor[1][0],
            corridor[1][1],
            active,
        ],
        ["xi", "dxi", "u_r", "d_max", "d_min", "p"],
        [
            "c_a",
            "qp_slack",
            "lam",
            "a_max1",
            "a_max2",
            "a_pos1",
            "a_neg1",
            "a_pos2",
            "a_neg2",
            "active",
        ],
        # kept as one call node when a composed function is expanded to SX, so
        # the short-circuit survives and the QP is still skipped inside the limits
        {"never_inline": correction},
    )


@dataclass(frozen=True)
class CorrectionResult:
    """One evaluation of the correction QP (see :func:`solve_correction`)."""

    c_a: np.ndarray
    """Correction of the acceleration (4.19) [m/s^2, rad/s^2], shape (6,)."""
    qp_slack: float
    """Largest limit violation the QP could not remove [m/s^2]; 0 when feasible."""
    lam: np.ndarray
    """Multipliers of the six rows a_neg <= a <= a_pos (>0 upper, <0 lower active)."""
    a_max1: np.ndarray
    """Required acceleration (4.10) at d_max of the corrected motion [m/s^2]."""
    a_max2: np.ndarray
    """Required acceleration (4.11) at d_min of the corrected motion [m/s^2]."""
    a_pos1: np.ndarray
    """Upper limit (3.65) at the velocity chosen for d_max [m/s^2]."""
    a_neg1: np.ndarray
    """Lower limit (3.66) at the velocity chosen for d_max [m/s^2]."""
    a_pos2: np.ndarray
    """Upper limit (3.65) at the velocity chosen for d_min [m/s^2]."""
    a_neg2: np.ndarray
    """Lower limit (3.66) at the velocity chosen for d_min [m/s^2]."""
    active: bool
    """True when c = 0 violated the limits and the QP was solved."""


def solve_correction(
    xi_c,
    dxi_c,
    u_r,
    d_max,
    d_min,
    *,
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
    limits_velocity: str = "point",
    solver: str = "daqp",
) -> CorrectionResult:
    """Evaluate the block's correction QP (4.19)-(4.38) at one instant.

    The same CasADi function the block uses (:func:`correction_function`);
    for tests, notebooks and plots.

    Parameters
    ----------
    xi_c, dxi_c : array_like, shape (6,)
        Controlled reference state and rate.
    u_r : array_like, shape (6,)
        Requested acceleration, the PD output (4.16).
    d_max, d_min : array_like, shape (3,)
        Extreme offsets (4.9) in the world frame [m].
    quad_params, params, limits_velocity, solver
        As for :func:`reference_controller`.

    Returns
    -------
    CorrectionResult

    Examples
    --------
    >>> from formation_blocks.blocks.reference import solve_correction
    >>> res = solve_correction([0] * 6, [0] * 6, [0, 0, 5, 0, 0, 0], [1, 1, 0], [-1, -1, 0])
    >>> res.active, round(float(res.c_a[2]), 3)
    (True, -3.2)
    """
    fcn = correction_function(quad_params, params, limits_velocity, solver, True)
    out = fcn(
        _vector(xi_c, 6, "xi_c"),
        _vector(dxi_c, 6, "dxi_c"),
        _vector(u_r, 6, "u_r"),
        _vector(d_max, 3, "d_max"),
        _vector(d_min, 3, "d_min"),
    )
    arrays = [np.asarray(o, dtype=float).reshape(-1) for o in out]
    c_a, slack, lam, a1, a2, ap1, an1, ap2, an2, active = arrays
    return CorrectionResult(
        c_a, float(slack[0]), lam, a1, a2, ap1, an1, ap2, an2, bool(active[0] > 0.5)
    )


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


def reference_controller(
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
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
    quad_params : QuadrotorParams, optional
        Physical limits; Table 5.2 by default.
    params : ReferenceControllerParams, optional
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
        reading of the thesis's single corridor. None: ``quad_params`` for all.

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
    quad_params, params = _check_params(quad_params, params)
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
            _param_values(quad_params, params, ("kp", "kd"))
            | fleet_param_values(fleet, quad_params, params)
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


def fleet_param_values(fleet: tuple, quad_params, params) -> dict:
    """The correction's params (:func:`correction_param_names`) of ``fleet`` (or the fleet's)."""
    if not fleet:
        return _param_values(quad_params, params, CORRECTION_PARAMS)
    values = {
        f"vehicle{i}.{k}": float(getattr(q, k))
        for i, q in enumerate(fleet, start=1)
        for k in LIMIT_PARAMS
    }
    return values | _param_values(quad_params, params, CORRECTION_PARAMS[len(LIMIT_PARAMS) :])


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


def reference_controller_internals(
    name: str = "reference_controller_internals",
    quad_params: QuadrotorParams | None = None,
    params: ReferenceControllerParams | None = None,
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
    quad_params, params, limits_velocity, solver
        As for :func:`formation_blocks.reference_controller` (``params`` is its
        :class:`ReferenceControllerParams`).

    Returns
    -------
    control.InterconnectedSystem
    """
    from formation_blocks.blocks.trajectory import reference_trajectory
    from formation_blocks.blocks.vehicle import acceleration_limits

    quad = check_params(quad_params, QuadrotorParams, "quad_params")
    gains = check_params(params, ReferenceControllerParams, "params")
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
                quad_params=quad,
                params=gains,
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
