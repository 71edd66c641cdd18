"""Peer suite: systems rebuilt from python-control's documented examples and test fixtures,
run through ``fb.simulate``, ``fb.linearize`` and ``fb.block_diagram`` and compared with
python-control itself.

Sources (python-control 0.10.2): examples/steering-gainsched.py (kinematic car with a
gain-scheduled controller), examples/cruise-control.py (vehicle with a PI controller, as
``nlsys`` and as a transfer function), examples/pvtol-lqr.py (planar VTOL with LQR), and the
fixtures of the installed control/tests/iosys_test.py (``pvtol_full``, ``secord_update``,
``test_discrete``, ``test_discrete_iosys``) and interconnect_test.py (LTI blocks with
feedthrough, summing junctions, MIMO, params). Each case says what it covers: loops of plain
nlsys blocks, LTI feedthrough, summing junctions, interconnect params, params at call time,
discrete time (numeric dt and dt=True), uneven timepts, MIMO. 13 distinct systems.
"""

from __future__ import annotations

import copy
import pickle
import warnings

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.compose import AlgebraicLoopError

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
    """A plain nlsys plant and a static nlsys controller."""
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
    """Interconnect params (a = -1) override the block's a = 2."""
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


def discrete_nl_loop():
    """iosys_test.py::test_discrete_iosys (dt=True, matrices as params) in a loop with a gain."""

    def nlsys_update(t, x, u, params):
        A, B = params["A"], params["B"]
        return A @ x + B @ u

    def nlsys_output(t, x, u, params):
        return params["C"] @ x

    linsys = ct.ss([[-1, 1], [0, -2]], [[0], [1]], [[1, 0]], [[0]], True)
    plant = ct.nlsys(nlsys_update, nlsys_output, inputs="u", outputs="y", states=2, dt=True,
                     params={"A": linsys.A, "B": linsys.B, "C": linsys.C}, name="plant")  # fmt: skip
    gain = ct.nlsys(None, lambda t, x, u, p: [p.get("k", 0.4) * (u[0] - u[1])],
                    inputs=["r", "y"], outputs="u", dt=True, name="gain")  # fmt: skip
    return ct.interconnect([plant, gain], inplist="gain.r", outlist=["plant.y", "gain.u"],
                           outputs=["y", "u"], name="discrete_nl_loop")  # fmt: skip


def discrete_mimo_loop():
    """iosys_test.py::test_discrete with mimo_linsys1 (c2d, dt = 0.1), MIMO unity feedback."""
    cont = ct.ss([[-1, 1], [0, -2]], [[1, 0], [0, 1]], [[1, 0], [0, 1]], np.zeros((2, 2)))
    plant = ct.ss(ct.c2d(cont, 0.1), inputs=["u0", "u1"], outputs=["y0", "y1"],
                  states=["p0", "p1"], name="plant")  # fmt: skip
    K = ct.ss([[0.5]], [[0.1, 0.0]], [[1.0], [0.0]], [[2.0, 0.5], [0.0, 1.5]], dt=0.1,
              inputs=["e0", "e1"], outputs=["u0", "u1"], states=["k"], name="K")  # fmt: skip
    sums = ct.summing_junction(inputs=["r", "-y"], output="e", dimension=2, name="sum")
    return ct.interconnect([plant, K, sums], connections=[["K.e0", "sum.e[0]"],
                           ["K.e1", "sum.e[1]"], ["plant.u0", "K.u0"], ["plant.u1", "K.u1"],
                           ["sum.y[0]", "plant.y0"], ["sum.y[1]", "plant.y1"]],
                           inplist=["sum.r[0]", "sum.r[1]"], outlist=["plant.y0", "plant.y1"],
                           name="discrete_mimo")  # fmt: skip


def discrete_tf_loop():
    """A discrete plant and PI as transfer functions (dt = 0.05) around a summing junction."""
    plant = ct.tf2ss(ct.tf([0.1], [1, -0.9], 0.05), inputs="u", outputs="y", name="plant")
    pi = ct.tf2ss(ct.tf([0.8, -0.7], [1, -1], 0.05), inputs="e", outputs="u", name="pi")
    sums = ct.summing_junction(["r", "-y"], "e", name="sum")
    return ct.interconnect([plant, pi, sums], inplist="sum.r", outlist=["plant.y", "pi.u"],
                           name="discrete_tf")  # fmt: skip


def _pvtol_full(t, x, u, params):
    """iosys_test.py's pvtol_full fixture (its ``l`` reads the key 'c', kept as it is)."""
    from math import cos, sin

    m, J, r = params.get("m", 4.0), params.get("J", 0.0475), params.get("r", 0.25)
    g, c, l = params.get("g", 9.8), params.get("c", 0.05), params.get("c", 0.1)
    return np.array([
        x[3], x[4], x[5],
        -c / m * x[3] + 1 / m * cos(x[2]) * u[0] - 1 / m * sin(x[2]) * u[1],
        -g - c / m * x[4] + 1 / m * sin(x[2]) * u[0] + 1 / m * cos(x[2]) * u[1],
        -l / J * sin(x[2]) + r / J * u[0],
    ])  # fmt: skip


def pvtol_lqr():
    """examples/pvtol-lqr.py: pvtol_full with the LQR u = ud - K (x - xd) (a static LTI)."""
    states = ["x", "y", "theta", "xdot", "ydot", "thetadot"]
    plant = ct.nlsys(_pvtol_full, None, inputs=["F1", "F2"], outputs=states, states=states,
                     params={"m": 4.0}, name="pvtol")  # fmt: skip
    lin = ct.linearize(plant, np.zeros(6), [0, 4.0 * 9.8])
    K, _, _ = ct.lqr(lin.A, lin.B, np.diag([1, 1, 10, 0, 0, 0]), np.diag([10, 1]))
    D = np.hstack([K, np.eye(2), -K])
    ctrl = ct.ss([], [], [], D, inputs=[f"xd[{i}]" for i in range(6)] + ["ud[0]", "ud[1]"]
                 + [f"x[{i}]" for i in range(6)], outputs=["F1", "F2"], name="lqr")  # fmt: skip
    return ct.interconnect(
        [plant, ctrl],
        connections=[[f"lqr.x[{i}]", f"pvtol.{s}"] for i, s in enumerate(states)]
        + [["pvtol.F1", "lqr.F1"], ["pvtol.F2", "lqr.F2"]],
        inplist=[f"lqr.xd[{i}]" for i in range(6)] + ["lqr.ud[0]", "lqr.ud[1]"],
        outlist=["pvtol.x", "pvtol.y", "pvtol.theta"], name="pvtol_lqr",
    )  # fmt: skip


def secord_lead():
    """iosys_test.py's secord_update/secord_output plant under a lead compensator (D != 0)."""

    def secord_update(t, x, u, params):
        omega0, zeta = params.get("omega0", 1.0), params.get("zeta", 0.5)
        return np.array([x[1], -2 * zeta * omega0 * x[1] - omega0 * omega0 * x[0] + u[0]])

    plant = ct.nlsys(secord_update, lambda t, x, u, p: np.array([x[0]]), inputs="u",
                     outputs="y", states=2, params={"omega0": 1.0, "zeta": 0.5},
                     name="secord")  # fmt: skip
    lead = ct.tf2ss(ct.tf([4, 4], [1, 8]), inputs="e", outputs="u", name="lead")
    sums = ct.summing_junction(["r", "-y"], "e", name="sum")
    return ct.interconnect([plant, lead, sums], inplist="sum.r", outlist="secord.y",
                           name="secord_lead")  # fmt: skip


# uneven output times: python-control integrates between them (solve_ivp with t_eval)
UNEVEN = np.concatenate(
    [np.linspace(0, 1, 21), [1.13, 1.5, 1.51, 2.2, 3.0, 3.7], np.linspace(4, 6, 9)]
)


def _pvtol_inputs(T):
    xd = np.zeros((6, T.size))
    xd[0], xd[1] = 1.0, 0.5 * np.minimum(T, 2.0)  # a step in x, a ramp then hold in y
    return np.vstack([xd, 0 * T, 4.0 * 9.8 + 0 * T])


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
    "discrete_nl_loop": (
        discrete_nl_loop,
        np.arange(25) * 0.37,  # dt=True: one update per time point, whatever the spacing
        lambda T: np.sin(T),
        [0.5, -0.5],
        {"k": 0.3},
    ),  # fmt: skip
    "discrete_mimo_loop": (
        discrete_mimo_loop,
        np.arange(0, 41) * 0.1,
        lambda T: np.vstack([1 + 0 * T, np.sin(T)]),
        None,
        None,
    ),  # fmt: skip
    "discrete_tf_loop": (discrete_tf_loop, np.arange(81) * 0.05, lambda T: 1 + 0 * T, None, None),
    "pvtol_lqr": (pvtol_lqr, UNEVEN, _pvtol_inputs, None, {"m": 4.5}),
    "secord_lead_uneven": (
        secord_lead,
        UNEVEN,
        lambda T: np.where(T < 2, 1.0, -0.5) + 0 * T,
        [0.2, 0.0, 0.0],
        {"zeta": 0.3},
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
    dt = 0.005 if ct.isctime(sys) else None  # discrete time: one update per time point
    eng = _quiet(fb.simulate, sys, T, U, initial_state=x0, params=params, dt=dt)
    np.testing.assert_array_equal(eng.time, ref.time)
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
    assert mine.dt == ref.dt  # the same time base (0, 0.1, True)


SYSTEMS = sorted({build.__name__: build for build, *_ in CASES.values()}.items())


def test_the_suite_has_at_least_twelve_distinct_systems():
    assert len(SYSTEMS) >= 12
    kinds = [CASES[c][0]() for c in CASES]
    assert any(s.dt is True for s in kinds) and any(s.dt == 0.1 for s in kinds)
    assert any(np.ptp(np.diff(CASES[c][1])) > 1e-9 for c in CASES)  # uneven timepts


@pytest.mark.parametrize(("case", "build"), SYSTEMS)
def test_block_diagram_draws_the_peer_systems(case, build):
    sys = build()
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
    from formation_blocks.core.adapt import symbolic_block

    plant = ct.nlsys(lambda t, x, u, p: [p.get("k", 2.0) * np.sin(x[0]) + u[0]], None,
                     states=1, inputs="u", outputs="y", name="plant")  # fmt: skip
    branchy = ct.nlsys(None, lambda t, x, u, p: [u[0] if u[0] > 0 else 0.0], inputs="e",
                       outputs="y", name="branchy")  # fmt: skip
    assert symbolic_block(plant).compiled
    assert symbolic_block(branchy).compiled  # a branch on a value: both paths, joined by if_else
    T = np.linspace(0, 2, 21)
    ref = ct.input_output_response(plant, T, 0.1, [0.5], params={"k": -1.0},
                                   solve_ivp_kwargs=TIGHT)  # fmt: skip
    eng = fb.simulate(plant, T, 0.1, initial_state=[0.5], params={"k": -1.0}, dt=0.001)
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-8)
    lin = fb.linearize(plant, [0.5], [0.1], params={"k": -1.0})
    assert lin.A[0, 0] == pytest.approx(-np.cos(0.5), rel=1e-12)  # exact AD, not differences


def test_branches_on_signal_values_are_traced_along_every_path():
    """The steering example's ``if vd != 0`` gain schedule compiles, and both branches agree
    with python-control: vd = 10 (the scheduled gain) and vd = 0 (the other branch)."""
    from formation_blocks.core.adapt import symbolic_block

    sys = steering_gainsched()
    assert all(symbolic_block(s).compiled for s in sys.syslist)
    _, T, inputs, x0, _ = CASES["steering_gainsched"]
    for vd in (10.0, 0.0):
        U = inputs(T)
        U[3] = vd
        ref = ct.input_output_response(sys, T, U, x0, solve_ivp_kwargs=TIGHT)
        eng = fb.simulate(sys, T, U, initial_state=x0, dt=0.005)
        np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6)
    # the exact Jacobian differs between the branches, as the Python function's does
    ctrl = sys.syslist[1]
    u = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.1, 0.2, 0.0])
    for vd, dy in ((10.0, 0.1), (0.0, 0.0)):
        u[3] = vd
        lin = fb.linearize(ctrl, [], u)
        assert lin.D[1, 6] == pytest.approx(-dy, abs=1e-12)  # d delta / d y = -latpole^2 / vd


def test_a_loop_on_a_symbol_or_a_raise_stays_a_callback():
    from formation_blocks.core.adapt import symbolic_block

    def count(t, x, u, p):
        n, v = 0, u[0]
        while v > 1.0:  # as many branches as halvings: no finite set of paths
            v, n = v / 2, n + 1
        return [n]

    def guarded(t, x, u, p):
        if u[0] > 5.0:
            raise RuntimeError("out of range")
        return [2 * u[0]]

    for fcn in (count, guarded):
        sys = ct.nlsys(None, fcn, inputs=1, outputs=1, name=fcn.__name__)
        assert not symbolic_block(sys).compiled


# ------------------------------------------------------------- the system as it is at the call
#
# What fb simulates and linearizes is the system as it is when called: edited in place,
# renamed, copied with other params, its Python functions reading changed closures and
# globals. Each case is checked against python-control on the same object, after the edit.

LAG_GAIN = 1.0
"""A global the traced update below reads (a notebook's way of tuning a gain)."""


def _lag_global(t, x, u, params):
    return -LAG_GAIN * x + u


def _lag_params(t, x, u, params):
    return -params.get("a", 1.0) * x + u


def _ct_and_fb(sys, T, U, x0=None, params=None):
    ref = ct.input_output_response(sys, T, U, 0.0 if x0 is None else x0, params=params,
                                   solve_ivp_kwargs=TIGHT)  # fmt: skip
    eng = _quiet(fb.simulate, sys, T, U, initial_state=x0, params=params, dt=0.005)
    return ref, eng


def _agree(ref, eng):
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6, rtol=1e-6)
    assert eng.output_labels == ref.output_labels
    assert eng.state_labels == ref.state_labels
    assert eng.sysname == ref.sysname


def test_an_lti_edited_in_place_is_simulated_and_linearized_as_edited():
    sys = ct.ss([[-1.0, 1.0], [0.0, -2.0]], [[0.0], [1.0]], [[1.0, 0.0]], 0, name="lti")
    T = np.linspace(0, 10, 101)
    before = fb.simulate(sys, T, 1.0)
    sys.A[0, 0] = -5.0  # in place: the same object, the same array
    ref, eng = _ct_and_fb(sys, T, 1.0)
    _agree(ref, eng)
    assert abs(eng.outputs[-1] - before.outputs[-1]) > 0.1  # the edit shows
    np.testing.assert_allclose(fb.linearize(sys, [0, 0], 0).A, ct.linearize(sys, [0, 0], 0).A)


def test_a_global_and_a_closure_read_by_a_traced_function_are_read_at_the_call():
    global LAG_GAIN
    T = np.linspace(0, 5, 51)
    sys = ct.nlsys(_lag_global, None, states=1, inputs=1, outputs=1, name="lag")
    try:
        LAG_GAIN = 1.0
        first = fb.simulate(sys, T, 1.0)
        LAG_GAIN = 5.0
        ref, eng = _ct_and_fb(sys, T, 1.0)
        _agree(ref, eng)
        assert abs(eng.outputs[-1] - first.outputs[-1]) > 0.5
        lin = fb.linearize(sys, [0.0], [0.0])
        np.testing.assert_allclose(lin.A, ct.linearize(sys, [0.0], [0.0]).A, rtol=1e-6)
    finally:
        LAG_GAIN = 1.0

    def lag_with(k):
        def update(t, x, u, params):
            return -k * x + u

        return update

    update = lag_with(1.0)
    sys = ct.nlsys(update, None, states=1, inputs=1, outputs=1, name="closure")
    fb.simulate(sys, T, 1.0)
    update.__closure__[0].cell_contents = 0.2  # the gain in the closure cell, changed
    ref, eng = _ct_and_fb(sys, T, 1.0)
    _agree(ref, eng)
    np.testing.assert_allclose(eng.outputs[-1], 5 * (1 - np.exp(-1.0)), rtol=1e-6)


def test_update_names_copy_with_params_and_a_new_dt_are_followed():
    T = np.linspace(0, 4, 41)
    sys = ct.nlsys(_lag_params, None, states=1, inputs=1, outputs=1, name="lag",
                   params={"a": 1.0})  # fmt: skip
    fb.simulate(sys, T, 1.0)
    sys.update_names(name="renamed", outputs=["z"], states=["q"], inputs=["v"])
    _agree(*_ct_and_fb(sys, T, 1.0))
    other = copy.copy(sys)
    other.name, other.params = "other", {"a": 3.0}
    ref, eng = _ct_and_fb(other, T, 1.0)
    _agree(ref, eng)
    np.testing.assert_allclose(eng.outputs[-1], (1 - np.exp(-12.0)) / 3, rtol=1e-6)
    _agree(*_ct_and_fb(sys, T, 1.0))  # the original is still itself

    disc = ct.nlsys(lambda t, x, u, p: 0.5 * x + u, None, states=1, inputs=1, outputs=1,
                    dt=0.1, name="disc")  # fmt: skip
    fb.simulate(disc, np.arange(11) * 0.1, 1.0)
    disc.dt = 0.2
    T2 = np.arange(11) * 0.2
    ref = ct.input_output_response(disc, T2, 1.0)
    np.testing.assert_allclose(fb.simulate(disc, T2, 1.0).outputs, ref.outputs, rtol=1e-12)


def _outcome(operation, sys):
    """``"ok"`` or the exception type an operation gives (what "as before" compares)."""
    try:
        operation(sys)
    except Exception as err:  # noqa: BLE001 - the type is the outcome
        return type(err)
    return "ok"


def _plain_nlsys(name="plain"):
    return ct.nlsys(_lag_params, None, states=1, inputs=1, outputs=1, name=name,
                    params={"a": 2.0})  # fmt: skip


def _casadi_block(name="cblock"):
    law = fb.make_function("lag_update", lambda t, x, u, q: (u - x) / q.tau, 1, 1,
                           params=["tau"])  # fmt: skip
    out = fb.make_function("lag_output", lambda t, x, u, q: x, 1, 1, params=["tau"])
    return fb.casadi_nlsys(law, out, inputs=["u"], outputs=["y"], states=["x"], name=name,
                           params={"tau": 0.5})  # fmt: skip


OBJECTS = {
    "statespace": lambda: ct.ss([[-1.0]], [[1.0]], [[1.0]], 0, name="ss"),
    "nlsys": _plain_nlsys,
    "interconnect": lambda: ct.interconnect(
        [_plain_nlsys("p1"), ct.ss([[-2.0]], [[1.0]], [[1.0]], 0, name="s2",
                                   inputs="u", outputs="y2")],
        connections=[["s2.u", "p1.y[0]"]], inplist=["p1.u[0]"], outlist=["s2.y2"],
        inputs="r", outputs="y", name="ic"),
    "casadi_nlsys": _casadi_block,
}  # fmt: skip


OPERATIONS = {
    "copy": lambda s: s.copy(),
    "copy.copy": lambda s: copy.copy(s),
    "deepcopy": lambda s: copy.deepcopy(s),
    "pickle": lambda s: pickle.loads(pickle.dumps(s)),
    "series": lambda s: s * s,
    "feedback": lambda s: ct.feedback(s, s),
    "interconnect": lambda s: ct.interconnect([s, s], inplist=[], outlist=[]),
}


@pytest.mark.parametrize("kind", sorted(OBJECTS))
def test_python_control_objects_behave_after_fb_as_before(kind):
    """After fb.simulate and fb.linearize, every operation gives what it gives on an
    untouched twin, and nothing was added to or replaced on the object."""
    touched, twin = OBJECTS[kind](), OBJECTS[kind]()
    before = dict(vars(touched))
    T = np.linspace(0, 1, 11)
    _quiet(fb.simulate, touched, T, 1.0)
    _quiet(fb.linearize, touched, np.zeros(touched.nstates), np.zeros(touched.ninputs))
    assert vars(touched).keys() == before.keys()
    assert all(vars(touched)[k] is v for k, v in before.items())
    for name, operation in OPERATIONS.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert _outcome(operation, touched) == _outcome(operation, twin), name


def test_a_casadi_block_survives_copy_deepcopy_and_pickle_and_still_runs():
    block = _casadi_block()
    T = np.linspace(0, 2, 21)
    want = fb.simulate(block, T, 1.0)
    ref = ct.input_output_response(block, T, 1.0, solve_ivp_kwargs=TIGHT)
    for again in (block.copy("again"), copy.deepcopy(block), pickle.loads(pickle.dumps(block))):
        np.testing.assert_array_equal(fb.simulate(again, T, 1.0).outputs, want.outputs)
        again_ref = ct.input_output_response(again, T, 1.0, solve_ivp_kwargs=TIGHT)
        np.testing.assert_allclose(again_ref.outputs, ref.outputs, rtol=1e-12)
    np.testing.assert_allclose(want.outputs, ref.outputs, atol=1e-6)


# ------------------------------------------------------------------ python-control's calling forms


def _two_by_two():
    return ct.ss([[-1.0, 0.5], [0.0, -2.0]], [[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]],
                 [[0.0, 0.0], [0.0, 0.1]], name="two")  # fmt: skip


def test_lists_of_inputs_and_states_are_stacked_as_python_control_stacks_them():
    sys = _two_by_two()
    T = np.linspace(0, 3, 31)
    ramp = np.minimum(T, 1.0)
    for U, X0 in (([ramp, 0.5], [1.0, [0.5]]), ([0, np.sin(T)], [np.array([0.2]), 0])):
        ref = ct.input_output_response(sys, T, U, X0, solve_ivp_kwargs=TIGHT)
        eng = fb.simulate(sys, T, U, X0, dt=0.005)
        np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6)
        np.testing.assert_allclose(eng.inputs, ref.inputs, atol=1e-15)


def test_a_short_initial_state_is_padded_with_zeros_and_warned_as_in_python_control():
    sys = _two_by_two()
    T = np.linspace(0, 3, 31)
    with pytest.warns(UserWarning, match="X0 too short; padding with zeros"):
        ref = ct.input_output_response(sys, T, 0.0, [1.0], solve_ivp_kwargs=TIGHT)
    with pytest.warns(UserWarning, match="X0 too short; padding with zeros"):
        eng = fb.simulate(sys, T, 0.0, [1.0], dt=0.005)
    np.testing.assert_allclose(eng.states[:, 0], [1.0, 0.0])
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a trailing zero: padded without a word, as in ct
        np.testing.assert_allclose(fb.simulate(sys, T, 0.0, [0.0]).states[:, 0], [0.0, 0.0])
    nl = steering_gainsched()
    with pytest.warns(UserWarning, match="x0 too short"):
        mine = _quiet_lin(nl, [0.0, 1.0], [10, 0, 0, 10, 0])
    with pytest.warns(UserWarning, match="x0 too short"):
        ref = ct.linearize(nl, [0.0, 1.0], [10, 0, 0, 10, 0])
    np.testing.assert_allclose(mine.A, ref.A, atol=2e-4)


def _quiet_lin(sys, x0, u0):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "not CasADi-backed")
        return fb.linearize(sys, x0, u0)


def test_python_controls_keywords_aliases_and_unpacking():
    sys = ct.ss([[-1.0]], [[1.0]], [[2.0]], 0, name="first")
    T = np.linspace(0, 2, 21)
    ref = ct.input_output_response(sys, T=T, U=1.0, X0=0.5, solve_ivp_kwargs=TIGHT)
    eng = fb.simulate(sys, T=T, U=1.0, X0=0.5)
    t, y = eng  # as python-control's response unpacks
    t_ref, y_ref = ref
    np.testing.assert_allclose(y, y_ref, atol=1e-6)
    assert y.shape == y_ref.shape == T.shape  # a SISO response squeezed, as ct
    t, y, x = fb.simulate(sys, T, 1.0, 0.5, return_x=True)
    assert x.shape == ct.input_output_response(sys, T, 1.0, 0.5, return_x=True)[2].shape
    for flags in ({"squeeze": False}, {"transpose": True}, {"squeeze": False, "transpose": True}):
        mine = fb.simulate(sys, T, 1.0, 0.5, **flags).outputs
        theirs = ct.input_output_response(sys, T, 1.0, 0.5, **flags).outputs
        assert mine.shape == theirs.shape, flags
    with pytest.warns(PendingDeprecationWarning, match="legacy"):
        legacy = fb.simulate(sys, T, u=1.0, x0=0.5)
    np.testing.assert_array_equal(legacy.outputs, eng.outputs)
    with pytest.raises(TypeError, match="initial_state twice"):
        fb.simulate(sys, T, 1.0, 0.5, X0=0.5)
    with pytest.raises(TypeError, match="unexpected keyword.*'timestep'"):
        fb.simulate(sys, T, timestep=0.1)


def test_evaluation_times_report_between_the_input_points_as_python_control():
    sys = ct.ss([[-1.0, 2.0], [-2.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]], 0, name="osc")
    T = np.linspace(0, 4, 9)
    U = np.where(T < 2, 1.0, -1.0)  # linear between the points, a kink at each
    t_eval = np.array([0.3, 0.77, 1.5, 2.01, 3.9])
    ref = ct.input_output_response(sys, T, U, [0.5, 0], t_eval=t_eval, solve_ivp_kwargs=TIGHT)
    eng = fb.simulate(sys, T, U, [0.5, 0], t_eval=t_eval, dt=0.001)
    np.testing.assert_array_equal(eng.time, ref.time)
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6)
    np.testing.assert_allclose(eng.inputs, ref.inputs, atol=1e-15)
    with pytest.raises(ValueError, match="within timepts"):
        fb.simulate(sys, T, U, t_eval=[5.0])


def test_scipys_solver_options_are_refused_in_one_line_saying_why():
    sys = ct.ss([[-1.0]], [[1.0]], [[1.0]], 0)
    T = np.linspace(0, 1, 11)
    for kwargs in ({"solve_ivp_method": "LSODA"}, {"solve_ivp_kwargs": {"rtol": 1e-9}},
                   {"method": "RK45"}):  # fmt: skip
        with pytest.raises(ValueError, match="own fixed step.*ct.input_output_response") as err:
            fb.simulate(sys, T, **kwargs)
        assert "\n" not in str(err.value)


def _half_update(t, x, u, params):
    return 0.5 * x + u


def test_a_dt_true_block_takes_the_period_of_the_blocks_beside_it():
    """python-control: dt=True interconnected with dt=0.1 runs at 0.1."""
    free = ct.nlsys(_half_update, None, states=1, inputs=1, outputs=1, dt=True, name="free")
    fixed = ct.ss([[0.8]], [[1.0]], [[1.0]], 0, dt=0.1, name="fixed")
    sys = ct.interconnect([free, fixed], connections=[["fixed.u[0]", "free.y[0]"]],
                          inplist=["free.u[0]"], outlist=["fixed.y[0]"], inputs="r",
                          outputs="y")  # fmt: skip
    assert sys.dt == 0.1
    T = np.arange(21) * 0.1
    ref = ct.input_output_response(sys, T, np.sin(T), [0.3, -0.2])
    eng = fb.simulate(sys, T, np.sin(T), [0.3, -0.2])
    np.testing.assert_allclose(eng.outputs, ref.outputs, rtol=1e-12, atol=1e-14)
    lin, want = fb.linearize(sys, [0, 0], 0), ct.linearize(sys, [0, 0], 0)
    assert lin.dt == want.dt == 0.1
    np.testing.assert_allclose(lin.A, want.A, atol=1e-6)


def _sampled_data_controller(controller, plant_dt):
    """examples/simulating_discrete_nonlinear.ipynb: a sampler with a counter in a closure."""
    controller = ct.ss(controller)
    nsteps = int(round(controller.dt / plant_dt))
    step = 0

    def updatefunction(t, x, u, params):  # update if it is time to sample
        nonlocal step
        if step == 0:
            x = controller.dynamics(t, x, u)
        step += 1
        if step == nsteps:
            step = 0
        return x

    y = np.zeros((controller.noutputs, 1))

    def outputfunction(t, x, u, params):  # update if it is time to sample
        nonlocal y
        if step == 0:  # last time updatefunction was called was a sample time
            y = controller.output(t, x, u)
        return y

    return ct.nlsys(updatefunction, outputfunction, dt=plant_dt, name=controller.name,
                    inputs=controller.input_labels, outputs=controller.output_labels,
                    states=controller.state_labels)  # fmt: skip


def _sampled_loop():
    simulation_dt = 0.02
    controller = ct.tf(1, [1, -0.9], 0.1, inputs="e", outputs="u")
    plant = ct.c2d(ct.tf(0.5, (0.1, 1), inputs="u", outputs="y"), simulation_dt, "zoh")
    summer = ct.summing_junction(inputs=["-y", "r"], outputs="e")
    return ct.interconnect(
        [_sampled_data_controller(controller, simulation_dt), plant, summer],
        inputs="r", outputs=["y", "u"],
    )  # fmt: skip


def test_the_sampled_data_example_samples_at_the_steps_python_control_samples_at():
    """A sample counter in a closure: fb must not call the update while compiling."""
    T = np.arange(0, 1.5, 0.02)
    ref = ct.input_output_response(_sampled_loop(), T, np.ones_like(T))
    got = _quiet(fb.simulate, _sampled_loop(), T, np.ones_like(T))
    np.testing.assert_array_equal(got.outputs, ref.outputs)  # python-control's loop, its calls
    samples = np.flatnonzero(np.diff(got.outputs[1])) + 1  # where the held u changes
    np.testing.assert_array_equal(samples[:3], [5, 10, 15])


# --------------------------------------------- more systems, compared at DOP853 rtol 1e-12
# Each case: (build, T, inputs(T), x0, params). The reference is python-control's own run
# with DOP853 at rtol 1e-12; fb runs at dt and dt/2. Discrete time must agree to rounding;
# in continuous time a difference counts as integration error only if it shrinks when fb's
# step is halved (by 2 or more; RK4 on a smooth model: about 16), else the case fails.

DOP853 = {"solve_ivp_method": "DOP853", "solve_ivp_kwargs": {"rtol": 1e-12, "atol": 1e-12}}


def damposc():
    """examples/phase_plane_plots.py: damped oscillator with params m, b, k."""

    def update(t, x, u, params):
        m, b, k = params["m"], params["b"], params["k"]
        return np.array([x[1], -k / m * x[0] - b / m * x[1]])

    return ct.nlsys(update, states=2, inputs=0, params={"m": 1, "b": 1, "k": 1}, name="damposc")


def invpend():
    """examples/phase_plane_plots.py: inverted pendulum (returns a list)."""

    def update(t, x, u, params):
        m, l, b, g = params["m"], params["l"], params["b"], params["g"]
        return [x[1], -b / m * x[1] + (g * l / m) * np.sin(x[0])]

    return ct.nlsys(update, states=["theta", "thdot"], inputs=0,
                    params={"m": 1, "l": 1, "b": 0.2, "g": 1}, name="invpend")  # fmt: skip


def limit_cycle():
    """examples/phase_plane_plots.py: nonlinear oscillator with a limit cycle."""

    def update(t, x, u, params):
        return [x[1] + x[0] * (1 - x[0] ** 2 - x[1] ** 2),
                -x[0] + x[1] * (1 - x[0] ** 2 - x[1] ** 2)]  # fmt: skip

    return ct.nlsys(update, states=2, inputs=0, name="oscillator")


def saddle():
    """examples/phase_plane_plots.py: a saddle point (grows as e^{4t})."""
    return ct.nlsys(lambda t, x, u, params: [x[0] - 3 * x[1], -3 * x[0] + x[1]],
                    states=2, inputs=0, name="saddle")  # fmt: skip


def congctrl():
    """examples/phase_plane_plots.py: internet congestion control (np.append, np.sum)."""

    def update(t, x, u, params):
        M = x.size - 1
        N, rho, c = params.get("N", M), params.get("rho", 2e-4), params.get("c", 10)
        return np.append(c / x[M] - (rho * c) * (1 + (x[:-1] ** 2) / 2),
                         N / M * np.sum(x[:-1]) * c / x[M] - c)  # fmt: skip

    return ct.nlsys(update, states=2, inputs=0, params={"N": 60, "rho": 2e-4, "c": 10},
                    name="congctrl")  # fmt: skip


def genswitch():
    """examples/genswitch.py: the genetic toggle switch, params mu and n."""

    def update(t, y, u, params):
        mu, n = params.get("mu", 4), params.get("n", 2)
        return [mu / (1 + y[1] ** n) - y[0], mu / (1 + y[0] ** n) - y[1]]

    return ct.nlsys(update, states=2, inputs=0, params={"mu": 4, "n": 2}, name="genswitch")


def _mrac(lyapunov: bool):
    plant = ct.ss(-1.0, 0.5, 1, 0, inputs="u", outputs="x", states="x", name="plant")
    ref = ct.ss(-2, 2, 1, 0, inputs="r", outputs="xm", states="xm", name="ref_model")
    if lyapunov:  # examples/mrac_siso_lyapunov.py

        def state(t, xc, uc, params):
            e = uc[1] - uc[2]
            return [params["gam"] * uc[0] * e * params["signB"],
                    params["gam"] * uc[2] * e * params["signB"]]  # fmt: skip

        def output(t, xc, uc, params):
            return [xc[1] * uc[2] + xc[0] * uc[0]]

        nx, params = 2, {"gam": 1, "signB": 1.0}
    else:  # examples/mrac_siso_mit.py

        def state(t, xc, uc, params):
            gam, Am, signB = params["gam"], params["Am"], params["signB"]
            r, xm, x = uc[0], uc[1], uc[2]
            e = xm - x
            return [Am * xc[0] + Am * r, -gam * xc[0] * e * signB,
                    Am * xc[2] + Am * x, -gam * xc[2] * e * signB]  # fmt: skip

        def output(t, xc, uc, params):
            return [xc[3] * uc[2] + xc[1] * uc[0]]

        nx, params = 4, {"gam": 1, "Am": -2, "Bm": 2, "signB": 1.0}
    control = ct.nlsys(state, output, inputs=("r", "xm", "x"), outputs="u", states=nx,
                       params=params, name="control", dt=0)  # fmt: skip
    return ct.interconnect(
        [plant, ref, control],
        connections=[["plant.u", "control.u"], ["control.xm", "ref_model.xm"],
                     ["control.x", "plant.x"]],
        inplist=["control.r", "ref_model.r"], outlist=["plant.x", "control.u"], dt=0,
    )  # fmt: skip


def mrac_mit():
    return _mrac(False)


def mrac_lyapunov():
    return _mrac(True)


def _square(T):
    r = np.sign(np.sin(2 * np.pi * 0.05 * T) + 1e-12)
    return np.vstack([r, r])  # a square wave of period 20 s, from 1 to -1 at t = 10 s


def kincar():
    """control/tests/nlsys_test.py: the kinematic car with named params."""

    def update(t, x, u, params):
        l = params["l"]
        return np.array([np.cos(x[2]) * u[0], np.sin(x[2]) * u[0], np.tan(u[1]) * u[0] / l])

    def output(t, x, u, params):
        return x[0:2]

    return ct.nlsys(update, output, inputs=["v", "phi"], outputs=["x", "y"],
                    states=["x", "y", "theta"], params={"l": 1}, name="kincar")  # fmt: skip


def cruise_vehicle():
    """examples/cruise-control.py: the vehicle alone, throttle clipped, drag |v| v."""
    return _cruise_vehicle()


def type2_servo():
    """examples/type2_type3.py: type-2 PI loop around an inertia with friction (tf algebra)."""
    integrator = ct.tf([0, 1], [1, 0])
    Kp, Ki = 110.0, 55.0
    C = (1.0 + Ki * integrator) * Kp * 1.5
    return ct.ss(ct.feedback(C * ct.feedback(integrator, 10.0), 1.0))


def pvtol_nested():
    """examples/pvtol-nested.py: lead-compensated inner (pitch) and outer (position) loops."""
    m, J, r, g, c = 4, 0.0475, 0.25, 9.8, 0.05
    Pi, Po = ct.tf([r], [J, 0, 0]), ct.tf([1], [m, c, 0])
    Ci = 200 * ct.tf([1, 2], [1, 50])
    Hi = ct.parallel(ct.feedback(Ci, Pi), -m * g * ct.feedback(Ci * Pi, 1))
    Co = -2 * ct.tf([1, 0.3], [1, 10])
    return ct.ss(ct.feedback(Co * Hi * Po, 1))


def pade_loop():
    """control/tests/delay_test.py: a third-order Pade delay in a unity feedback loop."""
    num, den = ct.pade(0.5, 3)
    delay = ct.tf(num, den, inputs="u", outputs="ud", name="delay")
    plant = ct.tf([1], [1, 1], inputs="ud", outputs="y", name="plant")
    gain = ct.tf([0.8], [1], inputs="e", outputs="u", name="gain")
    err = ct.summing_junction(inputs=["r", "-y"], outputs="e", name="err")
    return ct.interconnect([delay, plant, gain, err], inputs="r", outputs="y")


def saturated_loop():
    """control/tests/descfcn_test.py: a static saturation in feedback around an LTI plant."""
    sat = ct.nlsys(None, lambda t, x, u, params: np.clip(u, -params.get("lim", 1.0),
                                                         params.get("lim", 1.0)),
                   inputs="e", outputs="u", name="sat", params={"lim": 1.0})  # fmt: skip
    plant = ct.ss(ct.tf([4], [1, 2, 1]), inputs="u", outputs="y", name="plant")
    err = ct.summing_junction(inputs=["r", "-y"], outputs="e", name="err")
    return ct.interconnect([sat, plant, err], inputs="r", outputs=["y", "u"])


def statefbk_tracking():
    """control/tests/statefbk_test.py: create_statefbk_iosystem on a double integrator (LQR)."""
    sys = ct.ss([[0, 1], [0, 0]], [[0], [1]], np.eye(2), 0, name="dblint")
    K, _, _ = ct.lqr(sys, np.eye(2), 1.0)
    _, clsys = ct.create_statefbk_iosystem(sys, K)
    return clsys


def linear_nlsys():
    """control/tests/iosys_test.py: an LTI system written as ct.nlsys lambdas (MIMO)."""
    A, B = np.array([[-2.0, 1.0], [0.5, -3.0]]), np.array([[1.0, 0.0], [0.0, 2.0]])
    C = np.array([[1.0, 0.0], [1.0, 1.0]])
    return ct.nlsys(lambda t, x, u, params: A @ x + B @ u, lambda t, x, u, params: C @ x,
                    inputs=2, outputs=2, states=2, name="linear_nl")  # fmt: skip


def implicit_pi_loop():
    """control/tests/interconnect_test.py: blocks wired by their signal names (tf, PI)."""
    P = ct.tf([1], [1, 2, 1], inputs="u", outputs="y", name="P")
    C = ct.tf([2, 1], [1, 0], inputs="e", outputs="u", name="C")
    err = ct.summing_junction(inputs=["r", "-y"], outputs="e", name="err")
    return ct.interconnect([P, C, err], inputs="r", outputs=["y", "u"])


SIMULATION_DT = 0.02


def _c2d_plant():
    """examples/simulating_discrete_nonlinear.ipynb: a plant converted with a zero-order hold."""
    return ct.ss(ct.c2d(ct.tf(1, (0.03, 1), inputs="u", outputs="y"), SIMULATION_DT, "zoh"))


def _delayer():
    """examples/simulating_discrete_nonlinear.ipynb: a pure delay of 0.1 s as a shift register."""
    n = int(round(0.1 / SIMULATION_DT))
    return ct.ss(np.eye(n, k=-1), np.eye(n, 1), np.eye(1, n, k=n - 1), np.zeros((1, 1)),
                 SIMULATION_DT, inputs="u", outputs="ud", name="delayer")  # fmt: skip


def discrete_nonlinear_loop():
    """examples/simulating_discrete_nonlinear.ipynb: the sampled controller, a discrete
    nonlinear plant and the delay (a counter in a closure: python-control's loop)."""
    controller = ct.tf(1, [1, -0.9], 0.1, inputs="e", outputs="u")

    def plant_update(t, x, u, params):
        return x + SIMULATION_DT * (-10 * x * abs(x) + u)

    plant = ct.nlsys(plant_update, lambda t, x, u, params: 5 * x, dt=SIMULATION_DT,
                     inputs="ud", outputs="y", states=1, name="plant")  # fmt: skip
    summer = ct.summing_junction(inputs=["-y", "r"], outputs="e")
    return ct.interconnect(
        [_sampled_data_controller(controller, SIMULATION_DT), plant, summer, _delayer()],
        inputs="r", outputs=["y", "u"],
    )  # fmt: skip


MORE_CASES = {
    "damposc": (damposc, np.linspace(0, 5, 51), None, [1.0, 0.0], None),
    "damposc_call_params": (damposc, np.linspace(0, 5, 51), None, [1.0, 0.0], {"b": 0.3}),
    "invpend": (invpend, np.linspace(0, 4, 41), None, [0.5, 0.0], None),
    "invpend_params": (invpend, np.linspace(0, 4, 41), None, [0.2, 0.1], {"b": 1.0, "l": 2}),
    "limit_cycle": (limit_cycle, np.linspace(0, 5, 51), None, [0.1, 0.0], None),
    "saddle": (saddle, np.linspace(0, 1, 21), None, [1.0, 0.9], None),
    "congctrl": (congctrl, np.linspace(0, 2, 41), None, [1.0, 20.0], {"N": 10}),
    "genswitch": (genswitch, np.linspace(0, 6, 61), None, [1.0, 5.0], None),
    "genswitch_params": (genswitch, np.linspace(0, 6, 61), None, [1.0, 5.0], {"mu": 2.5}),
    "mrac_mit": (mrac_mit, np.linspace(0, 12, 121), _square, None, None),
    "mrac_lyapunov": (mrac_lyapunov, np.linspace(0, 12, 121), _square, None, {"gam": 2}),
    "kincar": (kincar, np.linspace(0, 3, 31),
               lambda T: np.vstack([10 + 0 * T, 0.1 * np.sin(T)]), [0.0, 0.0, 0.0], None),
    "kincar_wheelbase": (kincar, np.linspace(0, 3, 31),
                         lambda T: np.vstack([5 + 0 * T, 0.2 + 0 * T]), None, {"l": 2.5}),
    "cruise_vehicle": (cruise_vehicle, np.linspace(0, 5, 51),
                       lambda T: 0.6 + 0.5 * np.sin(T), [10.0], {"m": 1200.0}),
    "type2_servo": (type2_servo, np.linspace(0, 0.5, 251), lambda T: 1 + 0 * T, None, None),
    "pvtol_nested": (pvtol_nested, np.linspace(0, 10, 101), lambda T: 1 + 0 * T, None, None),
    "pade_loop": (pade_loop, np.linspace(0, 4, 41), lambda T: 1 + 0 * T, None, None),
    "saturated_loop": (saturated_loop, np.linspace(0, 4, 41), lambda T: 3 + 0 * T, None, None),
    "saturated_loop_params": (saturated_loop, np.linspace(0, 4, 41), lambda T: 3 + 0 * T,
                              None, {"lim": 0.5}),
    "statefbk_tracking": (statefbk_tracking, np.linspace(0, 5, 51),
                          lambda T: np.vstack([1 + 0 * T, 0 * T, 0 * T]), None, None),
    "linear_nlsys": (linear_nlsys, np.linspace(0, 3, 31),
                     lambda T: np.vstack([np.sin(T), 1 + 0 * T]), [1.0, -1.0], None),
    "implicit_pi_loop": (implicit_pi_loop, np.linspace(0, 5, 51), lambda T: 1 + 0 * T, None,
                         None),
    "c2d_plant": (_c2d_plant, np.arange(0, 0.5, SIMULATION_DT), lambda T: 1 + 0 * T, None, None),
    "delayer": (_delayer, np.arange(0, 0.5, SIMULATION_DT), lambda T: 1 + 0 * T, None, None),
    "discrete_nonlinear_loop": (discrete_nonlinear_loop, np.arange(0, 1.5, SIMULATION_DT),
                                lambda T: 1 + 0 * T, None, None),
}  # fmt: skip


def _peer_outputs(sys, T, U, x0, params, dt=None):
    return _quiet(fb.simulate, sys, T, U, initial_state=x0, params=params, dt=dt).outputs


@pytest.mark.parametrize("case", sorted(MORE_CASES))
def test_more_systems_match_python_control_to_refined_integration_error(case):
    build, T, inputs, x0, params = MORE_CASES[case]
    U = 0.0 if inputs is None else inputs(T)
    ref = _quiet(ct.input_output_response, build(), T, U, 0.0 if x0 is None else x0,
                 params=params, **({} if ct.isdtime(build(), strict=True) else DOP853))  # fmt: skip
    scale = max(1.0, float(np.max(np.abs(ref.outputs))))
    if ct.isdtime(build(), strict=True):  # one update per time point: python-control's numbers
        np.testing.assert_allclose(_peer_outputs(build(), T, U, x0, params), ref.outputs,
                                   rtol=1e-12, atol=1e-12 * scale)  # fmt: skip
        return
    step = min(0.01, float(np.min(np.diff(T))))
    coarse, fine = (
        np.max(np.abs(_peer_outputs(build(), T, U, x0, params, dt) - ref.outputs)) / scale
        for dt in (step, step / 2)
    )
    assert coarse < 1e-4, f"{case}: fb is {coarse:.3g} (relative) off python-control"
    assert fine < 1e-9 or fine < coarse / 2, (
        f"{case}: {coarse:.3g} at dt = {step:g}, {fine:.3g} at half the step: the difference "
        "does not shrink with the step, so it is not integration error"
    )


def test_the_suite_has_at_least_forty_cases():
    assert len(CASES) + len(MORE_CASES) >= 40
    assert len({b.__name__ for b, *_ in (*CASES.values(), *MORE_CASES.values())}) >= 30
