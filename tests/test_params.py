"""Parameter dataclasses: Table 5.2 defaults and validation naming the field."""

from __future__ import annotations

import dataclasses
import math

import pytest

import formation_blocks as fb


def test_quadrotor_defaults_are_table_5_2():
    p = fb.QuadrotorParams()
    assert (p.m, p.g, p.k_aer_x, p.k_aer_y, p.k_aer_z) == (0.45, 9.81, 0.1, 0.1, 0.2)
    assert (p.theta_max, p.phi_max, p.ft_max) == (0.05, 0.05, 5.2245)
    assert p.hover_thrust == pytest.approx(0.45 * 9.81)


def test_gain_defaults_are_table_5_2():
    k = fb.VehicleGains()
    assert (k.k1z, k.k2z, k.k1psi, k.k2psi) == (100, 20, 100, 15)
    assert (k.k1theta, k.k2theta, k.k1phi, k.k2phi) == (100, 15, 100, 15)
    assert (k.k1x, k.k2x, k.k1y, k.k2y) == (1.2, 1, 1.2, 1)


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        fb.QuadrotorParams().m = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        fb.VehicleGains().k1z = 1.0


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"m": -0.45}, "m"),
        ({"m": 0.0}, "m"),
        ({"g": -9.81}, "g"),
        ({"k_aer_z": -0.2}, "k_aer_z"),
        ({"theta_max": math.pi / 2}, "theta_max"),
        ({"phi_max": 2.0}, "phi_max"),
        ({"theta_max": 0.0}, "theta_max"),
        ({"ft_max": 4.0}, "ft_max"),  # below the hover thrust m g = 4.41 N
        ({"m": 1.0}, "ft_max"),  # a heavier vehicle cannot hover on 5.2245 N
        ({"m": math.nan}, "m"),
        ({"ft_max": math.inf}, "ft_max"),
        ({"k_aer_x": "0.1"}, "k_aer_x"),
    ],
)
def test_bad_quadrotor_params_name_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"QuadrotorParams\.{field} = "):
        fb.QuadrotorParams(**changes)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"k1z": -100.0}, "k1z"),
        ({"k1x": 0.0}, "k1x"),
        ({"k2theta": -15.0}, "k2theta"),
        ({"k2y": -1.0}, "k2y"),
        ({"k1phi": math.nan}, "k1phi"),
        ({"k2psi": True}, "k2psi"),
    ],
)
def test_bad_gains_name_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"VehicleGains\.{field} = "):
        fb.VehicleGains(**changes)


def test_zero_damping_gain_is_allowed():
    assert fb.VehicleGains(k2x=0.0).k2x == 0.0
