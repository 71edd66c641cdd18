"""The quadrotor block (3.29)-(3.34) and its acceleration limits (3.61)-(3.66)."""

from __future__ import annotations

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.vehicle import QUADROTOR_STATES

STATES = [
    "x", "y", "z", "phi", "theta", "psi",
    "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot",
]  # fmt: skip


def _state(**values) -> np.ndarray:
    x = np.zeros(12)
    for name, value in values.items():
        x[STATES.index(name)] = value
    return x


def _accel(quad, x, u) -> np.ndarray:
    """Translational acceleration (xddot, yddot, zddot) from the block."""
    return np.asarray(quad.dynamics(0.0, x, u))[6:9]


def test_labels():
    quad = fb.quadrotor()
    assert quad.name == "quadrotor"
    assert quad.state_labels == STATES
    assert quad.output_labels == STATES
    assert quad.input_labels == ["u1", "u2", "u3", "u4"]
    assert list(QUADROTOR_STATES) == STATES
    assert fb.quadrotor(name="quad3").name == "quad3"


def test_hover_gives_zero_derivative(quad_params):
    quad = fb.quadrotor(quad_params)
    # anywhere in space, any heading: level and still with u1 = m g is an equilibrium
    x = _state(x=1.0, y=-2.0, z=3.0, psi=0.7)
    dx = quad.dynamics(0.0, x, [quad_params.hover_thrust, 0, 0, 0])
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)


def test_angular_inputs_are_angular_accelerations():
    # (3.32)-(3.34): phi'' = u2, theta'' = u3, psi'' = u4
    dx = fb.quadrotor().dynamics(0.0, _state(phidot=0.3), [4.0, 1.0, -2.0, 3.0])
    np.testing.assert_allclose(dx[9:12], [1.0, -2.0, 3.0])
    assert dx[STATES.index("phi")] == pytest.approx(0.3)


def test_tilt_direction(quad_params):
    """Pitch forward accelerates along +x (3.29); roll right along -y (3.30) at psi = 0."""
    quad = fb.quadrotor(quad_params)
    u = [quad_params.hover_thrust, 0, 0, 0]
    assert _accel(quad, _state(theta=0.05), u)[0] > 0
    assert _accel(quad, _state(phi=0.05), u)[1] < 0


@pytest.mark.parametrize("velocity", [(1.0, -2.0, 3.0), (-0.5, 0.25, -4.0)])
def test_drag_opposes_velocity_and_is_quadratic(quad_params, velocity):
    quad = fb.quadrotor(quad_params)
    u = [quad_params.hover_thrust, 0, 0, 0]
    v = np.array(velocity)

    def drag(v):
        return _accel(quad, _state(xdot=v[0], ydot=v[1], zdot=v[2]), u)

    a = drag(v)
    assert np.all(np.sign(a) == -np.sign(v)), "drag must oppose the velocity on every axis"
    np.testing.assert_allclose(drag(2 * v), 4 * a, rtol=1e-12)  # quadratic (3.11)
    np.testing.assert_allclose(drag(-v), -a, rtol=1e-12)  # odd: v|v|
    # (3.12) K_aer = diag(0.1, 0.1, 0.2): per unit speed squared, z drags twice as much
    per_speed2 = np.abs(a) / v**2
    assert per_speed2[2] / per_speed2[0] == pytest.approx(2.0)


def test_table_5_1_zero_velocity_limits(quad_params):
    a_pos, a_neg = fb.acceleration_limits(quad_params)
    # Table 5.1 prints one significant digit for x, y
    assert a_pos[0] == pytest.approx(0.5, abs=0.01) and a_neg[0] == -a_pos[0]
    assert a_pos[1] == pytest.approx(0.5, abs=0.01) and a_neg[1] == -a_pos[1]
    assert a_pos[2] == pytest.approx(1.8, abs=1e-9)
    assert a_neg[2] == pytest.approx(-9.81, abs=1e-12)


def test_vertical_limits_are_the_model_at_the_thrust_bounds(quad_params):
    """(3.61)-(3.62) equal the block's zddot at f_t,max and 0 for any climb rate."""
    quad = fb.quadrotor(quad_params)
    for vz in (-3.0, 0.0, 1.5):
        a_pos, a_neg = fb.acceleration_limits(quad_params, (0.0, 0.0, vz))
        x = _state(zdot=vz)
        assert _accel(quad, x, [quad_params.ft_max, 0, 0, 0])[2] == pytest.approx(a_pos[2])
        assert _accel(quad, x, [0.0, 0, 0, 0])[2] == pytest.approx(a_neg[2])


def test_limits_vanish_at_terminal_velocities(quad_params):
    vt = fb.terminal_velocities(quad_params)
    a_pos, _ = fb.acceleration_limits(quad_params, (vt["x"], vt["y"], vt["z_up"]))
    np.testing.assert_allclose(a_pos, 0.0, atol=1e-12)
    _, a_neg = fb.acceleration_limits(quad_params, (0.0, 0.0, -vt["z_down"]))
    assert a_neg[2] == pytest.approx(0.0, abs=1e-12)


def test_limits_vectorise_over_velocity(quad_params):
    v = np.linspace(-2, 2, 7)
    a_pos, a_neg = fb.acceleration_limits(quad_params, np.vstack([v, v, v]))
    assert a_pos.shape == a_neg.shape == (3, 7)
    assert np.all(a_pos > a_neg)
