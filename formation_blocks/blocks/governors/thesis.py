"""The ``thesis`` kind: the reference controller of Figure 4.7 (Section 4.4), unchanged."""

from __future__ import annotations

from formation_blocks.blocks.governors.registry import GovernorKind, register_governor
from formation_blocks.blocks.reference import reference_controller


def _build(quad_params, params, settings, limits_velocity, solver, shape, trajectory, fleet=None):
    block = reference_controller(
        quad_params, params, correction=True, limits_velocity=limits_velocity, solver=solver,
        fleet=fleet,
    )  # fmt: skip
    return [block], None, []


THESIS = register_governor(GovernorKind("thesis", _build, frozenset(), marker="o",
    description="the PD (4.16) with the correction QP (4.19)-(4.38) of the bounding box"))  # fmt: skip
