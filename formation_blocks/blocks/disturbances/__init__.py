"""Disturbances of the vehicles: one module per kind, each registering itself.

:mod:`~formation_blocks.blocks.disturbances.registry` holds the kinds
(:data:`DISTURBANCE_KINDS`); ``wind`` is the one the library ships.
"""

from formation_blocks.blocks.disturbances import wind as _wind  # registers "wind"
from formation_blocks.blocks.disturbances.registry import (
    DISTURBANCE_KINDS,
    DisturbanceKind,
    register_disturbance,
)

__all__ = ["DISTURBANCE_KINDS", "DisturbanceKind", "register_disturbance"]
del _wind
