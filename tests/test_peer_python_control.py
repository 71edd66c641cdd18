"""Peer suite: systems rebuilt from python-control's documented examples and test fixtures,
run through ``fb.simulate``, ``fb.linearize`` and ``fb.block_diagram`` and compared with
python-control itself (issue 9 item 7).

Sources (python-control 0.10.2): examples/steering-gainsched.py (kinematic car with a
gain-scheduled controller), examples/cruise-control.py (vehicle with a PI controller, as
``nlsys`` and as a transfer function), and the fixtures of control/tests/iosys_test.py and
interconnect_test.py (LTI blocks with feedthrough, summing junctions, MIMO, params).
Each case says what it covers: loops of plain nlsys blocks, LTI feedthrough, summing
junctions, interconnect params, params at call time, MIMO.
"""

from __future__ import annotations

import warnings

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks._compose import AlgebraicLoopError

TIGHT = {"rtol": 1e-9, "atol": 1e-11}


def _quiet(fun, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return fun(*args, **kwargs)


# ----------------------------------------------------------------------------- the systems


def steering_gainsched():
    """examples/steering-gainsched.py: kinematic car, gain-scheduled state feedback."""

    def vehicle_update(t, x, u, params):
        a, b = params.get("refoffset", 1.5), params.get("wheelbase", 3.0)
        delta = np.clip(u[1], -params.get("maxsteer", 0.5), params.get("maxsteer", 0.5))
        alpha = np.arctan2(a * np.tan(delta), b)
        return np.array(
            [u[0] * np.cos(x[2] + alpha), u[0] * np.sin(x[2] + alpha), (u[0] / a) * np.sin(alpha)]
        )

    def vehicle_output(t, x, u, params):
        return x

    vehicle = ct.nlsys(vehicle_update, vehicle_output, states=3, name="vehicle",
                       inputs=("v", "delta"), outputs=("x", "y", "theta"),
                       params={"refoffset": 1.5, "wheelbase": 3.0, "maxsteer": 0.5})  # fmt: skip

    def control_output(t, x, u, params):
        longpole, latpole = params.get("longpole", -2.0), params.get("latpole", -1.0)
        xd, yd, thetad, vd, phid, xp, yp, thetap = u
        if vd != 0:
            K = np.array([[-2 * longpole, 0, 0], [0, latpole**2 / vd, -2 * latpole]])
        else:
            K = np.array([[-2 * longpole, 0, 0], [0, 0, 0]])
        err = np.array([xp - xd, yp - yd, thetap - thetad])
        return np.array([vd, phid]) - K @ err

    controller = ct.nlsys(None, control_output, name="controller",
                          inputs=("xd", "yd", "thetad", "vd", "phid", "x", "y", "theta"),
                          outputs=("v", "delta"), params={"longpole": -2.0, "latpole": -1.0})  # fmt: skip
    return ct.interconnect(
        (vehicle, controller),
        inplist=["controller.xd", "controller.yd", "controller.thetad", "controller.vd",
                 "controller.phid"],
        inputs=["xd", "yd", "thetad", "vd", "phid"],
        outlist=["vehicle.x", "vehicle.y", "vehicle.theta"],
        outputs=["x", "y", "theta"],
        name="steering",
    )  # fmt: skip


def _cruise_vehicle():
    """examples/cruise-control.py vehicle (simplified aerodynamics, no gear change)."""

    def update(t, x, u, params):
        m, rho, Cd, A = params["m"], 1.3, params.get("Cd", 0.32), 2.4
        v, throttle = x[0], np.clip(u[0], 0, 1)
        force = 200.0 * throttle * 4.0 * 10 / 25
        drag = 0.5 * rho * Cd * A * v * abs(v)
        return [(force - drag - m * 9.8 * 0.01 * np.sign(v)) / m]

    return ct.nlsys(update, None, inputs=["u"], outputs=["v"], states=["v"], name="vehicle",
                    params={"m": 1600.0, "Cd": 0.32})  # fmt: skip


def cruise_pi():
    """examples/cruise-control.py: PI controller as an nlsys with an integrator state."""

    def pi_update(t, x, u, params):
        return [u[0] - u[1]]

    def pi_output(t, x, u, params):
        kp, ki = params.get("kp", 0.5), params.get("ki", 0.1)
        return [kp * (u[0] - u[1]) + ki * x[0]]

    control = ct.nlsys(pi_update, pi_output, inputs=["v_ref", "v"], outputs=["u"],
                       states=["z"], name="control", params={"kp": 0.5, "ki": 0.1})  # fmt: skip
    return ct.interconnect([_cruise_vehicle(), control], inplist="control.v_ref",
                           outlist=["vehicle.v", "control.u"], outputs=["v", "u"],
                           name="cruise_pi")  # fmt: skip


def cruise_tf():
    """examples/cruise-control.py: the PI as a transfer function (an LTI block with D != 0)."""
    kp, ki = 0.5, 0.1
    control = ct.tf2ss(ct.tf([kp, ki], [1, 0.01 * ki / kp]), name="control",
                       inputs="u", outputs="y")  # fmt: skip
    veh = _cruise_vehicle()
    return ct.interconnect([veh, control, ct.summing_junction(["v_ref", "-v"], "e", name="sum")],
                           connections=[["control.u", "sum.e"], ["vehicle.u", "control.y"],
                                        ["sum.v", "vehicle.v"]],
                           inplist="sum.v_ref", outlist=["vehicle.v"], name="cruise_tf")  # fmt: skip


def plain_loop():
    """issue 9's reproducer: a plain nlsys plant and a static nlsys controller."""
    P = ct.nlsys(lambda t, x, u, p: -x + u, None, states=1, inputs="u", outputs="y", name="P")
    K = ct.nlsys(None, lambda t, x, u, p: 2 * (u[0] - u[1]), inputs=["r", "y"], outputs="u",
                 name="K")  # fmt: skip
    return ct.interconnect([P, K], inplist="K.r", outlist="P.y", name="plain_loop")


def lti_feedthrough_loop():
    """interconnect_test.py style: LTI plant, LTI PI controller (D != 0), summing junction."""
    P = ct.ss([[-1, 1], [0, -2]], [[0], [1]], [[1, 0]], 0, inputs="u", outputs="y", name="P")
    C = ct.ss(0, 1, 0.5, 2.0, inputs="e", outputs="u", name="C")
    s = ct.summing_junction(inputs=["r", "-y"], output="e", name="sum")
    return ct.interconnect([P, C, s], inplist="sum.r", outlist=["P.y", "C.u"], name="lti_fb")


def mimo_lti():
    """iosys_test.py fixture mimo_linsys1 in unity feedback with a static MIMO gain."""
    sys = ct.ss([[-1, 1], [0, -2]], [[1, 0], [0, 1]], [[1, 0], [0, 1]], np.zeros((2, 2)),
                inputs=["u0", "u1"], outputs=["y0", "y1"], name="plant")  # fmt: skip
    K = ct.ss([], [], [], [[2.0, 0.5], [0.0, 1.5]], inputs=["e0", "e1"], outputs=["u0", "u1"],
              name="K")  # fmt: skip
    sums = ct.summing_junction(inputs=["r", "-y"], output="e", dimension=2, name="sum")
    return ct.interconnect([sys, K, sums], connections=[["K.e0", "sum.e[0]"], ["K.e1", "sum.e[1]"],
                           ["plant.u0", "K.u0"], ["plant.u1", "K.u1"], ["sum.y[0]", "plant.y0"],
                           ["sum.y[1]", "plant.y1"]], inplist=["sum.r[0]", "sum.r[1]"],
                           outlist=["plant.y0", "plant.y1"], name="mimo")  # fmt: skip


def interconnect_params():
    """issue 9 item 2: interconnect params (a = -1) override the block's a = 2."""
    s1 = ct.nlsys(lambda t, x, u, p: p["a"] * x + u, None, states=1, inputs="u", outputs="y",
                  params={"a": 2.0}, name="s1")  # fmt: skip
    s2 = ct.nlsys(None, lambda t, x, u, p: 3 * u, inputs="v", outputs="w", name="s2")
    return ct.interconnect([s1, s2], connections=[["s2.v", "s1.y"]], inplist="s1.u",
                           outlist="s2.w", params={"a": -1.0}, name="ic_params")  # fmt: skip


def vehicle_thesis():
    """The thesis vehicle (CasADi-backed) with a plain nlsys outer loop on z."""
    veh = fb.closed_loop_vehicle()
    outer = ct.nlsys(None, lambda t, x, u, p: [p.get("gain", 0.5) * (u[0] - u[1])],
                     inputs=["r", "z"], outputs=["z_des"], name="outer", params={"gain": 0.5})  # fmt: skip
    return ct.interconnect([veh, outer], connections=[["vehicle.z_des", "outer.z_des"],
                           ["outer.z", "vehicle.z"]],
                           inplist=["outer.r", "vehicle.x_des", "vehicle.y_des", "vehicle.psi_des"],
                           outlist=["vehicle.z", "vehicle.x"], name="thesis_outer",
                           ignore_outputs=[f"vehicle.{s}" for s in veh.output_labels
                                           if s not in ("z", "x")])  # fmt: skip


CASES = {
    "steering_gainsched": (
        steering_gainsched,
        np.linspace(0, 5, 51),
        lambda T: np.vstack([10 * T, 0 * T, 0 * T, 10 + 0 * T, 0 * T]),
        [0.0, 1.0, 0.1],
        None,
    ),  # fmt: skip
    "cruise_pi": (cruise_pi, np.linspace(0, 10, 101), lambda T: 20 + 0 * T, [19.5, 0.0], None),
    "cruise_pi_params": (
        cruise_pi,
        np.linspace(0, 10, 101),
        lambda T: 20 + 0 * T,
        [18.0, 0.0],
        {"kp": 0.8, "ki": 0.2, "m": 1200.0},
    ),  # fmt: skip
    "cruise_tf": (cruise_tf, np.linspace(0, 10, 101), lambda T: 20 + 0 * T, [19.5, 0.0], None),
    "plain_loop": (plain_loop, np.linspace(0, 5, 51), lambda T: 1 + 0 * T, None, None),
    "lti_feedthrough_loop": (
        lti_feedthrough_loop,
        np.linspace(0, 5, 51),
        lambda T: 1 + 0 * T,
        None,
        None,
    ),  # fmt: skip
    "mimo_lti": (
        mimo_lti,
        np.linspace(0, 4, 41),
        lambda T: np.vstack([1 + 0 * T, np.sin(T)]),
        None,
        None,
    ),  # fmt: skip
    "interconnect_params": (
        interconnect_params,
        np.linspace(0, 5, 51),
        lambda T: 0 * T,
        [1.0],
        None,
    ),  # fmt: skip
    "interconnect_params_call": (
        interconnect_params,
        np.linspace(0, 5, 51),
        lambda T: 0 * T,
        [1.0],
        {"a": -0.3},
    ),  # fmt: skip
    "thesis_outer": (
        vehicle_thesis,
        np.linspace(0, 1.0, 11),
        lambda T: np.vstack([1 + 0 * T, 0 * T, 0 * T, 0 * T]),
        None,
        {"gain": 0.8},
    ),  # fmt: skip
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_simulate_matches_python_control(case):
    build, T, inputs, x0, params = CASES[case]
    sys = build()
    U = inputs(T)
    X0 = 0.0 if x0 is None else x0
    ref = ct.input_output_response(sys, T, U, X0, params=params, solve_ivp_kwargs=TIGHT)
    eng = _quiet(fb.simulate, sys, T, U, initial_state=x0, params=params, dt=0.005)
    scale = max(1.0, float(np.max(np.abs(ref.outputs))))
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=2e-5 * scale, rtol=1e-5)
    assert eng.output_labels == ref.output_labels
    assert eng.state_labels == ref.state_labels


@pytest.mark.parametrize("case", sorted(CASES))
def test_linearize_matches_python_control(case):
    build, T, inputs, x0, params = CASES[case]
    sys = build()
    xeq = np.zeros(sys.nstates) if x0 is None else np.asarray(x0, dtype=float)
    ueq = np.asarray(inputs(T))[..., 0] if sys.ninputs else []
    ref = ct.linearize(sys, xeq, ueq, params=params)
    mine = _quiet(fb.linearize, sys, xeq, ueq, params=params)
    for m in "ABCD":
        np.testing.assert_allclose(getattr(mine, m), getattr(ref, m), atol=2e-4, rtol=1e-4,
                                   err_msg=f"{case}: {m}")  # fmt: skip


@pytest.mark.parametrize("case", ["plain_loop", "lti_feedthrough_loop", "mimo_lti", "cruise_tf"])
def test_block_diagram_draws_the_peer_systems(case):
    sys = CASES[case][0]()
    import matplotlib.pyplot as plt
    from matplotlib.text import Text

    fig = fb.block_diagram(sys)
    try:
        text = " ".join(t.get_text() for t in fig.findobj(Text))
        for sub in sys.syslist:
            assert sub.name in text, f"{case}: block {sub.name} not drawn"
    finally:
        plt.close(fig)


def test_a_genuine_algebraic_loop_raises_what_python_control_raises():
    A = ct.nlsys(None, lambda t, x, u, p: 0.5 * u, inputs="a", outputs="b", name="A")
    B = ct.nlsys(None, lambda t, x, u, p: u + 1, inputs="b", outputs="a", name="B")
    loop = ct.interconnect([A, B], connections=[["A.a", "B.a"], ["B.b", "A.b"]], inplist=[],
                           outlist="A.b")  # fmt: skip
    T = np.linspace(0, 1, 11)
    with pytest.raises(RuntimeError):
        ct.input_output_response(loop, T)
    with pytest.raises(RuntimeError, match="algebraic loop through blocks A, B") as err:
        _quiet(fb.simulate, loop, T)
    assert isinstance(err.value, AlgebraicLoopError)


def test_numpy_blocks_are_traced_and_honour_params_they_only_get():
    """A plain nlsys written with NumPy is compiled by tracing; params reach it at call time."""
    from formation_blocks._symbolic import symbolic_block

    plant = ct.nlsys(lambda t, x, u, p: [p.get("k", 2.0) * np.sin(x[0]) + u[0]], None,
                     states=1, inputs="u", outputs="y", name="plant")  # fmt: skip
    branchy = ct.nlsys(None, lambda t, x, u, p: [u[0] if u[0] > 0 else 0.0], inputs="e",
                       outputs="y", name="branchy")  # fmt: skip
    assert symbolic_block(plant).compiled
    assert not symbolic_block(branchy).compiled  # a branch on a value stays a callback
    T = np.linspace(0, 2, 21)
    ref = ct.input_output_response(plant, T, 0.1, [0.5], params={"k": -1.0},
                                   solve_ivp_kwargs=TIGHT)  # fmt: skip
    eng = fb.simulate(plant, T, 0.1, initial_state=[0.5], params={"k": -1.0}, dt=0.001)
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-8)
    lin = fb.linearize(plant, [0.5], [0.1], params={"k": -1.0})
    assert lin.A[0, 0] == pytest.approx(-np.cos(0.5), rel=1e-12)  # exact AD, not differences
