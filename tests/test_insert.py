"""A block put on a named signal of the vehicle, and the operating point it rests at.

``closed_loop_vehicle(insert={"f_t": lag})`` wires a thrust lag without copying
Figure 3.4; ``fb.operating_point`` finds where the new state rests (m g), and
``fb.linearize`` warns when asked to linearize anywhere else.
"""

from __future__ import annotations

import warnings

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.formation import formation_diagram

TAU = 0.05  # [s]


def _lag(tau=TAU, name="thrust_lag", width=1):
    return ct.nlsys(
        lambda t, f, u, p: (np.asarray(u) - np.asarray(f)) / tau,
        None,
        inputs=width,
        outputs=width,
        states=[f"f{k}" for k in range(width)] if width > 1 else ["f"],
        name=name,
    )


def _sorted(poles):
    poles = np.asarray(poles)
    return poles[np.lexsort((poles.imag, poles.real))]


def test_thrust_lag_rests_at_m_g_and_adds_a_pole_to_the_altitude_loop():
    params, gains = fb.QuadrotorParams(), fb.VehicleGains()
    veh = fb.closed_loop_vehicle(insert={"f_t": _lag()})
    assert veh.nstates == 13 and veh.state_labels[-1] == "thrust_lag_f"
    hover = fb.operating_point(veh, np.zeros(13), np.zeros(4))
    assert hover.states[-1] == pytest.approx(params.m * params.g, rel=1e-9)
    np.testing.assert_allclose(hover.states[:12], 0.0, atol=1e-9)

    with warnings.catch_warnings():
        warnings.simplefilter("error", fb.OperatingPointWarning)
        lagged = fb.linearize(veh, hover)
    # independent: the lag-free vehicle's poles, its altitude pair (m s^2 + k2z s + k1z)
    # replaced by the roots of (tau s + 1) m s^2 + k2z s + k1z (u1 -> f -> m zddot)
    base = fb.linearize(fb.closed_loop_vehicle(), np.zeros(12), np.zeros(4)).poles()
    altitude = np.roots([params.m, gains.k2z, gains.k1z])
    keep = list(base)
    for p in altitude:
        keep.pop(int(np.argmin(np.abs(np.asarray(keep) - p))))
    want = np.concatenate([keep, np.roots([params.m * TAU, params.m, gains.k2z, gains.k1z])])
    np.testing.assert_allclose(_sorted(lagged.poles()), _sorted(want), rtol=1e-8, atol=1e-8)
    # equilibrium=True finds the same point from the zero guess
    again = fb.linearize(veh, np.zeros(13), np.zeros(4), equilibrium=True)
    np.testing.assert_allclose(again.A, lagged.A, atol=1e-9)

    # at zeros the lag state is not at rest (and the vehicle falls): a warning says so
    with pytest.warns(fb.OperatingPointWarning, match=r"not at rest: thrust_lag_f .*zdot"):
        fb.linearize(veh, np.zeros(13), np.zeros(4))


def test_a_block_on_another_signal_follows_it():
    """The change path: a two-wide block on tilt_des, and a lag on a measured state."""
    gains = fb.VehicleGains()
    tilt = fb.closed_loop_vehicle(insert={"tilt_des": _lag(0.1, "tilt_lag", width=2)})
    assert tilt.state_labels[-2:] == ["tilt_lag_f0", "tilt_lag_f1"]
    op = fb.operating_point(tilt, np.zeros(14), np.zeros(4))
    np.testing.assert_allclose(op.states, 0.0, atol=1e-12)  # zero is its rest
    lin = fb.linearize(tilt, op)
    # x loop: x'' = g theta, theta'' = k1theta (f0 - theta) - k2theta theta',
    # f0' = (k1x (x_des - x) - k2x x' - f0) / tau: the lag-free thesis loop (zeta 0.06) times
    # (tau s + 1) in its attitude path, s^2 (s^2 + k2th s + k1th)(tau s + 1) + g k1th (k2x s + k1x)
    g = fb.QuadrotorParams().g
    char = np.polyadd(
        np.polymul(np.polymul([1, 0, 0], [1, gains.k2theta, gains.k1theta]), [0.1, 1]),
        g * gains.k1theta * np.array([gains.k2x, gains.k1x]),
    )
    loop = [
        "quadrotor_x",
        "quadrotor_xdot",
        "quadrotor_theta",
        "quadrotor_thetadot",
        "tilt_lag_f0",
    ]
    np.testing.assert_allclose(
        _sorted(fb.loop_poles(lin, loop)), _sorted(np.roots(char)), rtol=1e-9
    )
    assert fb.loop_coupling(lin, loop)["from_others"] == 0.0
    assert np.max(np.roots(char).real) > 0.7  # 100 ms of tilt lag: the x loop is unstable
    # a lag on the measured yaw (psidot unlagged): (tau s + 1)(s^2 + k2psi s) + k1psi
    yaw = fb.closed_loop_vehicle(insert={"psi": _lag(0.2, "psi_sensor")})
    lin = fb.linearize(yaw, np.zeros(13), np.zeros(4))
    loop = ["quadrotor_psi", "quadrotor_psidot", "psi_sensor_f"]
    want = np.roots(np.polyadd(np.polymul([0.2, 1.0], [1.0, gains.k2psi, 0.0]), [gains.k1psi]))
    np.testing.assert_allclose(_sorted(fb.loop_poles(lin, loop)), _sorted(want), rtol=1e-9)
    assert fb.loop_coupling(lin, loop)["from_others"] == 0.0
    # the vehicle's outputs stay the true states, not the sensor's
    resp = fb.simulate(yaw, np.linspace(0, 1, 11), inputs=[0, 0, 0, 0.3])
    assert resp.outputs[5, -1] == pytest.approx(resp.states[5, -1])


def test_bad_inserts_are_refused_by_name():
    with pytest.raises(ValueError, match=r"no signal 'thrust'; its signals are f_t, u1, "):
        fb.closed_loop_vehicle(insert={"thrust": _lag()})
    with pytest.raises(ValueError, match=r"signal 'u' .* is 4 wide, so the block needs 4"):
        fb.closed_loop_vehicle(insert={"u": _lag()})
    with pytest.raises(ValueError, match="named 'quadrotor', which the wiring has"):
        fb.closed_loop_vehicle(insert={"f_t": _lag(name="quadrotor")})
    with pytest.raises(ValueError, match="both sit on altitude_yaw_controller.u1"):
        fb.closed_loop_vehicle(insert={"f_t": _lag(), "u1": _lag(name="other")})
    with pytest.raises(TypeError, match="must be a python-control system"):
        fb.closed_loop_vehicle(insert={"f_t": "lag"})
    with pytest.raises(ValueError, match="vehicle_insert or vehicle_factory, not both"):
        formation_diagram(vehicle_insert={"f_t": _lag()}, vehicle_factory=lambda i, n: None)


def test_a_fleet_of_lagged_vehicles_equals_the_hand_wired_one():
    """vehicle_insert gives each vehicle its own lag; the run equals a vehicle_factory
    that wires the same lag by hand (tests/test_formation.py's copy of Figure 3.4)."""
    from tests.test_formation import _thrust_lag, _vehicle_with

    lag = ct.nlsys(
        lambda t, f, u, p: (u[0] - f[0]) / TAU, None,
        inputs=["u1_cmd"], outputs=["u1"], states=["f"], name="thrust_lag",
    )  # fmt: skip
    p = fb.QuadrotorParams()
    kw = {"correction": True, "duration": 1.0, "warn": False}
    ours = fb.run_formation(vehicle_insert={"f_t": lag}, **kw)
    hand = fb.run_formation(
        vehicle_factory=lambda i, name: _vehicle_with(_thrust_lag(), name), **kw
    )
    d = ours.diagram
    assert hand.diagram.state_labels == d.state_labels
    np.testing.assert_allclose(ours.response.states, hand.response.states, rtol=1e-9, atol=1e-9)
    assert ours.metrics["J_total"] == pytest.approx(hand.metrics["J_total"], rel=1e-12)
    # vehicle 3 with its own mass: its lag rests at its own m g, the others at the fleet's
    x0 = formation_diagram(vehicle_insert={"f_t": lag}, vehicle_params={3: {"m": 0.5}}).info[
        "initial_state"
    ]
    for i in range(1, 7):
        m = 0.5 if i == 3 else p.m
        assert x0[d.state_labels.index(f"vehicle{i}_thrust_lag_f")] == pytest.approx(m * p.g)


# --------------------------------------------------------------------------- formation signals
def _r(response, i):
    return np.stack([response.outputs[response.output_labels.index(f"r{i}[{k}]")]
                     for k in range(3)])  # fmt: skip


def test_a_lag_on_one_vehicles_command_equals_the_lag_wired_into_that_vehicle():
    """insert={"rd3": lag} against an independent wiring: vehicle 3 built with the lag in
    front of its x_des, y_des, z_des inputs (a vehicle_factory and ct.interconnect)."""
    lag = _lag(0.2, "command_lag", width=3)
    ours = formation_diagram(correction=True, insert={"rd3": lag})
    x0 = ours.info["initial_state"]
    lag_states = [ours.state_labels.index(f"command_lag_f{k}") for k in range(3)]
    np.testing.assert_allclose(x0[lag_states], ours.info["shape"][2])  # at rest: rd3(0) = r_rel,3

    def factory(i, name):
        veh = fb.closed_loop_vehicle(name=f"inner{i}")
        if i != 3:
            return fb.closed_loop_vehicle(name=name)
        wrapped = ct.interconnect(
            [_lag(0.2, "lag", width=3), veh],
            connections=[[f"inner3.{a}", f"lag.y[{k}]"]
                         for k, a in enumerate(("x_des", "y_des", "z_des"))],
            inplist=[[f"lag.u[{k}]"] for k in range(3)] + [["inner3.psi_des"]],
            inputs=["x_des", "y_des", "z_des", "psi_des"],
            outlist=[f"inner3.{s}" for s in veh.output_labels],
            outputs=list(veh.output_labels),
            name=name,
        )  # fmt: skip
        return wrapped

    with warnings.catch_warnings():  # vehicle 3's states are inner3_...: placed by hand below
        warnings.simplefilter("ignore", UserWarning)
        theirs = formation_diagram(correction=True, vehicle_factory=factory)
    start = theirs.info["initial_state"].copy()
    r3 = ours.info["shape"][2]
    for k, axis in enumerate("xyz"):  # at rest at r_rel,3, its lag holding r_rel,3
        start[theirs.state_labels.index(f"vehicle3_inner3_quadrotor_{axis}")] = r3[k]
        start[theirs.state_labels.index(f"vehicle3_lag_f{k}")] = r3[k]
    t = np.linspace(0.0, 3.0, 301)
    a = fb.simulate(ours, t, initial_state=x0)
    b = fb.simulate(theirs, t, initial_state=start)
    for i in range(1, 7):
        np.testing.assert_allclose(_r(a, i), _r(b, i), rtol=0, atol=1e-9)
    base = formation_diagram(correction=True)
    plain = fb.simulate(base, t, initial_state=base.info["initial_state"])
    assert np.abs(_r(a, 3) - _r(plain, 3)).max() > 1e-3  # the lag is felt ...
    np.testing.assert_allclose(_r(a, 3)[:, 0], _r(plain, 3)[:, 0])  # ... from rest


def test_an_identity_on_a_formation_signal_changes_nothing_and_bad_ones_are_named():
    t = np.linspace(0.0, 1.0, 101)
    base = formation_diagram(correction=True)
    plain = fb.simulate(base, t, initial_state=base.info["initial_state"])
    same = ct.nlsys(None, lambda t, x, u, p: u, inputs=6, outputs=6, name="same")
    passed = fb.simulate(formation_diagram(correction=True, insert={"xi_c": same}), t,
                         initial_state=base.info["initial_state"])  # fmt: skip
    np.testing.assert_allclose(passed.outputs, plain.outputs, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"no signal 'rd7'.*rd6, xi6"):
        formation_diagram(insert={"rd7": same})
    with pytest.raises(ValueError, match=r"has 6 inputs.*'rd2'.*3 wide"):
        formation_diagram(insert={"rd2": same})
    assert set(fb.formation_signals(2)) == {"xi_r", "xi_c", "dxi_c", "zeta", "rd1", "xi1",
                                            "rd2", "xi2"}  # fmt: skip


def test_a_diagram_linearizes_at_its_equilibrium_when_asked_and_refuses_unknown_keywords():
    """fb.linearize(diagram, ..., equilibrium=True) is the system path's answer, not x0's."""
    veh = fb.closed_loop_vehicle(insert={"f_t": _lag()})
    heading = ct.nlsys(None, lambda t, x, u, p: [0.0], inputs=0, outputs=1, name="heading")
    commands = [s for s in veh.input_labels if s != "psi_des"]
    diagram = fb.Diagram(
        blocks=[veh, heading], connections=[["vehicle.psi_des", "heading.y[0]"]],
        inplist=[[f"vehicle.{s}"] for s in commands], inputs=commands,
        outlist=[f"vehicle.{s}" for s in veh.output_labels], outputs=list(veh.output_labels),
        name="one",
    )  # fmt: skip
    x0 = np.zeros(veh.nstates)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fb.OperatingPointWarning)
        want = fb.linearize(veh, x0, equilibrium=True)
        away = fb.linearize(diagram, x0[: veh.nstates], np.zeros(3))
    got = fb.linearize(diagram, x0, np.zeros(3), equilibrium=True)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(got.A)),
                               _sorted(np.linalg.eigvals(want.A)), atol=1e-8)  # fmt: skip
    assert not np.allclose(_sorted(np.linalg.eigvals(away.A)), _sorted(np.linalg.eigvals(got.A)))
    with pytest.raises(TypeError, match=r"unexpected keyword arguments \['equilibirum'\]"):
        fb.linearize(diagram, x0, equilibirum=True)
