"""The correction QP of the reference controller, (4.19)-(4.38) (Section 4.4).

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

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from formation_blocks.blocks.params import (
    QuadrotorParams,
    ReferenceControllerParams,
    param_values,
)
from formation_blocks.blocks.vehicle import LIMIT_PARAMS, _limits_expr
from formation_blocks.core.block import param_namespace

__all__ = [
    "CorrectionResult",
    "correction_function",
    "solve_correction",
]

from formation_blocks.blocks.reference_kinematics import (
    _SOLVER_OPTIONS,
    LIMITS_VELOCITY_OPTIONS,
    QP_SOLVERS,
    _vector,
    acceleration_constraint_function,
)
from formation_blocks.core.renames import renamed_keywords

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


def _check_params(vehicle, controller) -> tuple[QuadrotorParams, ReferenceControllerParams]:
    vehicle = QuadrotorParams() if vehicle is None else vehicle
    controller = ReferenceControllerParams() if controller is None else controller
    if not isinstance(vehicle, QuadrotorParams):
        raise TypeError(f"vehicle must be a QuadrotorParams, got {type(vehicle).__name__}")
    if not isinstance(controller, ReferenceControllerParams):
        raise TypeError(
            f"controller must be a ReferenceControllerParams, got {type(controller).__name__}"
        )
    return vehicle, controller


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


@renamed_keywords(quad_params="vehicle", params="controller")
def correction_function(
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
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
    vehicle : QuadrotorParams, optional
        Limits (3.61)-(3.66); Table 5.2 by default.
    controller : ReferenceControllerParams, optional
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
    vehicle, controller = _check_params(vehicle, controller)
    return _bound_correction(vehicle, controller, limits_velocity, solver, bool(correction))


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


@renamed_keywords(quad_params="vehicle", params="controller")
def solve_correction(
    xi_c,
    dxi_c,
    u_r,
    d_max,
    d_min,
    *,
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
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
    vehicle, controller, limits_velocity, solver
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
    fcn = correction_function(vehicle, controller, limits_velocity, solver, True)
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
