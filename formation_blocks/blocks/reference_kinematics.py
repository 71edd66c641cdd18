"""Signal names, options and kinematics (4.10)-(4.13) of the reference controller.

The block is :func:`formation_blocks.blocks.reference.reference_controller`; the
equations and their ERRATA are described there.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from formation_blocks.core.rotations import euler_rate_matrix

__all__ = [
    "LIMITS_VELOCITY_OPTIONS",
    "QP_SOLVERS",
    "REFERENCE_CONTROLLER_STATES",
    "REFERENCE_CONTROLLER_INPUTS",
    "REFERENCE_CONTROLLER_OUTPUTS",
    "acceleration_constraint_function",
    "required_acceleration",
    "required_acceleration_function",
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
