"""Cascaded PD blocks (3.35)-(3.60) and the closed-loop vehicle of Figure 3.4."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.linearization import linearize

STATES = [
    "x", "y", "z", "phi", "theta", "psi",
    "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot",
]  # fmt: skip

HUGE = 1.0e6


def _out(block, **inputs) -> dict[str, float]:
    """Evaluate a static block with named inputs (others 0); outputs by name."""
    u = np.zeros(block.ninputs)
    for name, value in inputs.items():
        u[block.input_index[name]] = value
    y = np.asarray(block.output(0.0, [], u), dtype=float)
    return dict(zip(block.output_labels, y, strict=True))


# ---------------------------------------------------------------- labels


def test_block_labels():
    alt = fb.altitude_yaw_controller()
    assert alt.input_labels == ["z_des", "psi_des", "z", "zdot", "psi", "psidot", "phi", "theta"]
    assert alt.output_labels == ["u1", "u4"] and alt.nstates == 0
    att = fb.attitude_controller()
    assert att.input_labels == ["phi_des", "theta_des", "phi", "theta", "phidot", "thetadot"]
    assert att.output_labels == ["u2", "u3"] and att.nstates == 0
    pos = fb.position_controller()
    assert pos.input_labels == ["x_des", "y_des", "x", "y", "xdot", "ydot"]
    assert pos.output_labels == ["theta_des", "phi_des"] and pos.nstates == 0


def test_closed_loop_labels():
    veh = fb.closed_loop_vehicle(name="vehicle3")
    assert veh.name == "vehicle3"
    assert veh.input_labels == ["x_des", "y_des", "z_des", "psi_des"]
    assert veh.output_labels == STATES
    assert veh.state_labels == [f"quadrotor_{s}" for s in STATES]


# ---------------------------------------------------------------- altitude and yaw


def test_altitude_hover_thrust(quad_params):
    out = _out(fb.altitude_yaw_controller(quad_params), z_des=2.0, z=2.0, psi_des=0.3, psi=0.3)
    assert out["u1"] == pytest.approx(quad_params.hover_thrust)  # (3.35) with u1~ = 0
    assert out["u4"] == pytest.approx(0.0)


@pytest.mark.parametrize("error", [HUGE, -HUGE, 1.0, -1.0])
@pytest.mark.parametrize("tilt", [0.0, 0.05, 1.5])
def test_thrust_is_clipped(quad_params, error, tilt):
    """ERRATA C3: 0 <= u1 <= ft_max, even where 1/(cos theta cos phi) is large."""
    alt = fb.altitude_yaw_controller(quad_params)
    u1 = _out(alt, z_des=error, theta=tilt, phi=tilt)["u1"]
    assert 0.0 <= u1 <= quad_params.ft_max
    if abs(error) == HUGE:
        assert u1 == (quad_params.ft_max if error > 0 else 0.0)


def test_altitude_feedback_linearization_compensates_tilt(quad_params):
    """(3.35): the vertical thrust component u1 cos(theta) cos(phi) does not depend on tilt."""
    alt = fb.altitude_yaw_controller(quad_params)
    level = _out(alt, z_des=0.001)["u1"]
    tilted = _out(alt, z_des=0.001, theta=0.04, phi=-0.03)["u1"]
    assert tilted * np.cos(0.04) * np.cos(-0.03) == pytest.approx(level)


def test_yaw_pd_sign():
    alt = fb.altitude_yaw_controller()
    assert _out(alt, psi_des=0.1)["u4"] > 0
    assert _out(alt, psidot=0.1)["u4"] < 0


# ---------------------------------------------------------------- attitude


def test_roll_law_uses_roll_error():
    """ERRATA E2: u2 reacts to e_phi, not e_theta; u3 to e_theta only."""
    att = fb.attitude_controller()
    roll = _out(att, phi_des=0.01)
    assert roll["u2"] > 0 and roll["u3"] == 0.0
    pitch = _out(att, theta_des=0.01)
    assert pitch["u3"] > 0 and pitch["u2"] == 0.0
    assert _out(att, phidot=1.0)["u2"] < 0 and _out(att, thetadot=1.0)["u3"] < 0


# ---------------------------------------------------------------- position


@pytest.mark.parametrize("error", [HUGE, -HUGE])
def test_tilt_commands_are_clipped(quad_params, error):
    pos = fb.position_controller(quad_params)
    out = _out(pos, x_des=error, y_des=error, xdot=-error, ydot=error)
    assert abs(out["theta_des"]) <= quad_params.theta_max
    assert abs(out["phi_des"]) <= quad_params.phi_max
    assert out["theta_des"] == np.sign(error) * quad_params.theta_max
    # ERRATA E3: a positive y error asks for negative roll, since yddot = -g phi (3.53)
    assert out["phi_des"] == -np.sign(error) * quad_params.phi_max


def test_position_law_signs():
    pos = fb.position_controller()
    assert _out(pos, x_des=0.01)["theta_des"] > 0
    assert _out(pos, xdot=0.01)["theta_des"] < 0  # damping
    assert _out(pos, y_des=0.01)["phi_des"] < 0  # ERRATA E3
    assert _out(pos, ydot=0.01)["phi_des"] > 0
    assert _out(pos) == {"theta_des": 0.0, "phi_des": 0.0}


# ---------------------------------------------------------------- closed loop


def test_hover_equilibrium_has_zero_derivative(hover):
    assert hover.residual < 1e-12
    np.testing.assert_allclose(hover.operating_point.states, 0.0, atol=1e-12)


def test_hover_at_altitude(quad_params, vehicle_gains):
    veh = fb.closed_loop_vehicle(quad_params, vehicle_gains)
    guess = np.zeros(12)
    guess[veh.state_index["quadrotor_z"]] = 2.495  # inside the unclipped thrust band
    op = ct.find_operating_point(veh, guess, [0.0, 0.0, 2.5, 0.0], return_result=True)
    assert op.result.success
    assert op.states[veh.state_index["quadrotor_z"]] == pytest.approx(2.5)
    np.testing.assert_allclose(veh.dynamics(0.0, op.states, op.inputs), 0.0, atol=1e-10)


def test_closed_loop_poles_in_open_left_half_plane(hover):
    poles = hover.linearization.poles()
    assert poles.size == 12
    assert np.all(poles.real < 0)


# a point away from every clip (u1 in (0, ft_max), tilt commands inside +-0.05) with
# every velocity nonzero, tilted and yawed, so every Jacobian entry is exercised
PERTURBED_X = np.array([0.1, -0.05, 0.2, 0.01, -0.02, 0.3, 0.01, -0.02, 0.05, 0.1, -0.2, 0.05])
PERTURBED_U = np.array([0.11, -0.06, 0.201, 0.35])


@pytest.mark.parametrize("where", ["hover", "perturbed"])
def test_ad_jacobians_equal_finite_differences(hover, where):
    veh = hover.vehicle
    if where == "hover":
        x0, u0 = hover.operating_point.states, hover.operating_point.inputs
    else:
        x0, u0 = PERTURBED_X, PERTURBED_U
        # the point really is off every clip: the commands are not saturated
        pos = fb.position_controller()
        cmd = pos.output(0.0, [], [u0[0], u0[1], x0[0], x0[1], x0[6], x0[7]])
        assert np.all(np.abs(cmd) < 0.05)
    exact = linearize(veh, x0, u0)
    numeric = ct.linearize(veh, x0, u0, copy_names=True)
    for m in "ABCD":
        # forward differences with eps = 1e-6 are good to ~1e-6 * |second derivative|
        np.testing.assert_allclose(
            getattr(exact, m), getattr(numeric, m), rtol=1e-5, atol=1e-5, err_msg=m
        )
    assert exact.name == numeric.name == f"{veh.name}$linearized"
    assert exact.state_labels == numeric.state_labels == veh.state_labels
    assert exact.input_labels == numeric.input_labels == veh.input_labels
    assert exact.output_labels == numeric.output_labels == veh.output_labels


def test_linearize_accepts_operating_point_and_overrides(hover):
    lin = linearize(hover.vehicle, hover.operating_point, name="at_hover")
    assert lin.name == "at_hover"
    np.testing.assert_array_equal(lin.A, hover.linearization.A)
    with pytest.raises(ValueError, match="x0 has 13 elements"):
        linearize(hover.vehicle, np.zeros(13))  # a short x0 is padded, as ct.linearize does


def test_small_step_linear_and_nonlinear_agree(hover):
    """A 5 mm step on every setpoint stays clear of every clip (thrust clips above
    ~8 mm of altitude error, tilt above ~4 cm of x/y error), so the saturated
    model and its linearization agree to 1 % of the step."""
    veh, lin, op = hover.vehicle, hover.linearization, hover.operating_point
    step = np.array([0.005, -0.005, 0.005, 0.005])
    time = np.linspace(0.0, 6.0, 601)
    setpoints = np.outer(step, np.ones_like(time))
    nonlinear = ct.input_output_response(
        veh, time, setpoints, op.states, solve_ivp_kwargs={"method": "LSODA", "rtol": 1e-8}
    )
    linear = ct.forced_response(lin, time, setpoints)
    for name in ("x", "y", "z", "psi"):
        k = veh.output_index[name]
        np.testing.assert_allclose(
            nonlinear.outputs[k], linear.outputs[k], rtol=0, atol=0.01 * 0.005, err_msg=name
        )
    # and both have settled on the setpoint
    np.testing.assert_allclose(nonlinear.outputs[[0, 1, 2, 5], -1], step, atol=1e-4)
