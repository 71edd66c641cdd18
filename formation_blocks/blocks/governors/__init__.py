"""Reference governors: alternatives to the thesis's PD + QP reference controller.

The thesis controller (Section 4.4, :mod:`formation_blocks.blocks.reference`)
keeps the formation inside the acceleration limits but, on the thesis run,
never flies the commanded turn: at the terminal climb speed no correction of
the current acceleration makes the turn feasible, the PD error winds up, and
J_total (5.14) rewards the refusal. The governors here keep the block's
signals (states ``xi_c, dxi_c``, inputs ``xi_r, dxi_r, ddxi_r, d_max, d_min``,
the 43 outputs of :data:`~formation_blocks.blocks.reference.REFERENCE_CONTROLLER_OUTPUTS`),
so :func:`formation_blocks.formation_diagram` swaps them with ``correction=``:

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

from formation_blocks.blocks.governors import thesis  # noqa: F401  registered first: the default
from formation_blocks.blocks.governors.common import GovernorSettings
from formation_blocks.blocks.governors.mpc import MPC_OUTPUTS, mpc_governor
from formation_blocks.blocks.governors.one_step import (
    governor_controller,
    governor_correction_function,
)
from formation_blocks.blocks.governors.registry import (
    GOVERNOR_KINDS,
    GovernorKind,
    ReferenceStage,
    reference_stage,
    register_governor,
)

__all__ = [
    "GOVERNORS",
    "GOVERNOR_KINDS",
    "GovernorKind",
    "GovernorSettings",
    "MPC_OUTPUTS",
    "ReferenceStage",
    "governor_controller",
    "governor_correction_function",
    "mpc_governor",
    "reference_stage",
    "register_governor",
]

GOVERNORS = tuple(GOVERNOR_KINDS)
"""The kinds shipped with the library; :data:`GOVERNOR_KINDS` also holds any registered later."""


def build_reads(kind: str) -> frozenset:
    """What the build of ``kind`` reads as values (:attr:`GovernorKind.reads`).

    Parameters
    ----------
    kind : str
        A registered kind.

    Returns
    -------
    frozenset of str
    """
    return GOVERNOR_KINDS[kind].reads
