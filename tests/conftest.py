"""Shared fixtures: the Table 5.2 vehicle at hover, built once per session."""

from __future__ import annotations

import pytest

import formation_blocks as fb


@pytest.fixture(scope="session")
def quad_params() -> fb.QuadrotorParams:
    """Table 5.2 physical constants."""
    return fb.QuadrotorParams()


@pytest.fixture(scope="session")
def vehicle_gains() -> fb.VehicleGains:
    """Table 5.2 controller gains."""
    return fb.VehicleGains()


@pytest.fixture(scope="session")
def hover(quad_params, vehicle_gains):
    """The closed-loop vehicle at its hover equilibrium, exactly linearized."""
    from formation_blocks.analysis.hover import hover_equilibrium

    return hover_equilibrium(quad_params, vehicle_gains)
