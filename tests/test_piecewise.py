"""Piecewise Python models linearize as python-control linearizes them.

A plain ``ct.nlsys`` that reads ``int(gear)`` (python-control's cruise-control
example) is differentiated by the same forward differences of 1e-6 as
``ct.linearize``: at an integer gear a central difference would straddle the
jump of ``int`` and give a slope of 1e8.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import formation_blocks as fb


def _motor_torque(omega, params):
    Tm, omega_m, beta = params.get("Tm", 190.0), params.get("omega_m", 420.0), 0.4
    return np.clip(Tm * (1 - beta * (omega / omega_m - 1) ** 2), 0, None)


def _vehicle_update(t, x, u, params):
    """python-control's examples/cruise-control: gear read with int()."""
    v, throttle, gear, theta = x[0], np.clip(u[0], 0, 1), u[1], u[2]
    m, g, Cr, Cd, rho, A = params.get("m", 1600.0), 9.8, 0.01, 0.32, 1.3, 2.4
    alpha = [40, 25, 16, 12, 10]
    omega = alpha[int(gear) - 1] * v
    F = alpha[int(gear) - 1] * _motor_torque(omega, params) * throttle
    Fd = m * g * np.sin(theta) + m * g * Cr * np.sign(v) + 0.5 * rho * Cd * A * abs(v) * v
    return (F - Fd) / m


def _gear_switch(t, x, u, params):
    return np.array([-x[0] + (2.0 if round(u[1]) > 3 else 1.0) * u[0]])


CASES = {
    "cruise_int_gear": (
        ct.nlsys(_vehicle_update, None, inputs=("u", "gear", "theta"), outputs="v", states="v",
                 name="vehicle"),
        [20.0],
        [0.2, 4, 0.0],
    ),
    "round_branch": (
        ct.nlsys(_gear_switch, None, inputs=2, states=1, outputs=1, name="switch"),
        [0.5],
        [1.0, 4.0],
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_linearize_agrees_with_python_control_on_piecewise_models(case):
    sys, x0, u0 = CASES[case]
    ours, theirs = fb.linearize(sys, x0, u0), ct.linearize(sys, x0, u0)
    for name in "ABCD":
        np.testing.assert_allclose(
            getattr(ours, name), getattr(theirs, name), rtol=1e-9, atol=1e-9, err_msg=name
        )
    assert abs(ours.B[0, 1]) < 1e-9  # the gear does not act on v through a derivative


def test_the_piecewise_model_still_simulates_as_python_control_does():
    sys, x0, u0 = CASES["cruise_int_gear"]
    T = np.linspace(0, 5, 51)
    U = np.tile(np.array(u0)[:, None], (1, T.size))
    ours = fb.simulate(sys, T, U, x0)
    theirs = ct.input_output_response(sys, T, U, x0, solve_ivp_kwargs={"rtol": 1e-10})
    np.testing.assert_allclose(ours.outputs, theirs.outputs, rtol=1e-6)
