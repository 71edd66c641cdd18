"""Parameters as python-control params and as inputs of the compiled model.

Every block's constants are ``sys.params`` with the thesis values, resolved
exactly as python-control resolves them (call time over interconnect over
block, read at call time), and the compiled model takes them as a symbolic
input: new values never recompile.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from formation_blocks.engine.model import compile_model, compile_stats, simulate


def test_blocks_expose_thesis_values_as_params():
    sys = fb.formation_system(correction=False)
    q, g, r = QuadrotorParams(), VehicleGains(), ReferenceControllerParams()
    for name in ("m", "g", "k_aer_x", "k_aer_z", "theta_max", "phi_max", "ft_max"):
        assert sys.params[name] == getattr(q, name)
    for name in ("k1z", "k2z", "k1x", "k2y", "k1phi", "k2theta"):
        assert sys.params[name] == getattr(g, name)
    for name in ("kp", "kd", "h1", "h6", "slack_weight"):
        assert sys.params[name] == getattr(r, name)
    assert sys.params["kappa"] == 100.0
    # one flat dict is pushed to every block, so every vehicle has its own r_rel name
    shape = sys.formation_info["shape"]
    for i in range(1, 7):
        np.testing.assert_array_equal(sys.params[f"r_rel_{i}"], shape[i - 1])


def test_simulate_and_ct_agree_with_call_time_params():
    veh = fb.closed_loop_vehicle()
    T = np.linspace(0, 2, 201)
    params = {"k1z": 40.0, "k2z": 9.0, "m": 0.5}
    eng = simulate(veh, T, [0, 0, 1, 0], params=params, dt=0.001)
    ref = ct.input_output_response(
        veh, T, [0, 0, 1, 0], params=params, solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-11}
    )
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6)
    default = simulate(veh, T, [0, 0, 1, 0], dt=0.001)
    assert np.abs(default.outputs[2] - eng.outputs[2]).max() > 0.05  # the params did act


@pytest.mark.parametrize("kind", ["plain", "casadi"])
def test_precedence_call_over_interconnect_over_block(kind):
    """Interconnect params are used, and call-time params win."""
    if kind == "plain":
        s1 = ct.nlsys(lambda t, x, u, p: p["a"] * x + u, None, states=1, inputs="u",
                      outputs="y", params={"a": 2.0}, name="s1")  # fmt: skip
    else:
        import casadi as ca

        from formation_blocks.core.block import casadi_nlsys, make_function

        upd = make_function("s1_update", lambda t, x, u, q: q.a * x + u, 1, 1, params=["a"])
        out = make_function("s1_output", lambda t, x, u, q: x, 1, 1, params=["a"])
        s1 = casadi_nlsys(upd, out, inputs=["u"], outputs=["y"], states=["x"], name="s1",
                          params={"a": 2.0})  # fmt: skip
        assert isinstance(out, ca.Function)
    s2 = ct.ss(0, 0, 0, 1, inputs="v", outputs="w", name="s2")
    cl = ct.interconnect([s1, s2], connections=[["s2.v", "s1.y"]], inplist="s1.u",
                         outlist="s2.w", params={"a": -1.0})  # fmt: skip
    T = np.linspace(0, 10, 101)
    eng = simulate(cl, T, 0.0, initial_state=[1.0, 0.0], dt=0.001)
    assert eng.outputs[-1] == pytest.approx(np.exp(-10), rel=1e-6)  # a = -1, not 2
    lin = fb.linearize(cl, [1.0, 0.0])
    assert lin.A[0, 0] == pytest.approx(-1.0)
    called = simulate(cl, T, 0.0, initial_state=[1.0, 0.0], dt=0.001, params={"a": -0.5})
    assert called.outputs[-1] == pytest.approx(np.exp(-5), rel=1e-6)
    assert fb.linearize(cl, [1.0, 0.0], params={"a": -0.5}).A[0, 0] == pytest.approx(-0.5)
    ref = ct.input_output_response(cl, T, 0.0, [1.0, 0.0], params={"a": -0.5},
                                   solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12})  # fmt: skip
    np.testing.assert_allclose(called.outputs, ref.outputs, rtol=1e-6, atol=1e-9)
    # without params=, ct.interconnect merges the subsystems' params
    merged = ct.interconnect([s1, s2], connections=[["s2.v", "s1.y"]], inplist="s1.u",
                             outlist="s2.w")  # fmt: skip
    assert merged.params == {"a": 2.0}
    assert fb.linearize(merged, [1.0, 0.0]).A[0, 0] == pytest.approx(2.0)


def test_sys_params_are_read_at_call_time_and_never_recompile():
    veh = fb.closed_loop_vehicle()
    T = np.linspace(0, 1, 101)
    simulate(veh, T, [0, 0, 1, 0])
    before = compile_stats()
    first = simulate(veh, T, [0, 0, 1, 0])
    veh.params["k1z"] = 30.0  # python-control reads sys.params when it is called
    changed = simulate(veh, T, [0, 0, 1, 0])
    ref = simulate(veh, T, [0, 0, 1, 0], params={"k1z": 30.0})
    np.testing.assert_array_equal(changed.outputs, ref.outputs)
    assert np.abs(changed.outputs[2] - first.outputs[2]).max() > 0.05
    for kappa in (50.0, 80.0, 120.0):
        simulate(veh, T, [0, 0, 1, 0], params={"k2z": kappa / 5})
    assert compile_stats() == before


def test_formation_params_change_the_run_not_the_compiled_model():
    diagram = fb.formation_diagram(correction=False)
    x0 = diagram.info["initial_state"]
    T = np.linspace(0, 2, 201)
    model = compile_model(diagram)
    base = model.simulate(T, initial_state=x0)
    before = compile_stats()
    slow = model.simulate(T, initial_state=x0, params={"kappa": 20.0})
    moved = model.simulate(T, initial_state=x0, params={"r_rel_3": [0.0, 0.0, 9.0]})
    assert compile_stats() == before
    k = moved.output_labels.index("rd3[2]")
    assert abs(moved.outputs[k, -1] - base.outputs[k, -1]) > 1.0  # r_rel_3 moved rd3
    # a fresh model built with kappa = 20 gives exactly the call-time result
    rebuilt = fb.formation_diagram(correction=False, kappa=20.0)
    np.testing.assert_allclose(
        simulate(rebuilt, T, initial_state=x0).outputs, slow.outputs, rtol=1e-12, atol=1e-12
    )


def test_batch_equals_single_runs_and_integrator_maps():
    veh = fb.closed_loop_vehicle()
    model = compile_model(veh)
    T = np.linspace(0, 1, 51)
    sets = [{"k1z": k} for k in (50.0, 100.0, 150.0)]
    batch = model.simulate_batch(T, sets, inputs=[0, 0, 1, 0])
    for params, resp in zip(sets, batch, strict=True):
        single = model.simulate(T, [0, 0, 1, 0], params=params)
        np.testing.assert_allclose(resp.states, single.states, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(resp.outputs, single.outputs, rtol=1e-12, atol=1e-12)
    F = model.integrator(T)
    P = np.column_stack([model.param_vector(p) for p in sets])
    U = np.tile(np.array([[0.0], [0.0], [1.0], [0.0]]), (1, T.size))
    X = np.asarray(F.map(3)(np.zeros((12, 3)), np.tile(U, (1, 3)), P))
    np.testing.assert_allclose(X[:, -1], batch[-1].states[:, -1], rtol=1e-12, atol=1e-12)


def test_bad_params_are_refused_with_their_name():
    veh = fb.closed_loop_vehicle()
    T = np.linspace(0, 1, 11)
    with pytest.raises(ValueError, match="'k1z'.*finite"):
        simulate(veh, T, params={"k1z": np.nan})
    with pytest.raises(TypeError, match="'m'.*not a number"):
        simulate(veh, T, params={"m": "heavy"})
    with pytest.raises(TypeError, match="params must be a dict"):
        simulate(veh, T, params=[1.0])
    with pytest.raises(ValueError, match="'r_rel_1' needs 3"):
        simulate(fb.formation_diagram(correction=False), T, params={"r_rel_1": 1.0})


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"kp": -1.0}, r"reference_controller: parameter 'kp' = -1.0: must be positive"),
        ({"m": -2.0}, r"parameter 'm' = -2.0: must be positive \(the rule of QuadrotorParams.m"),
        ({"k2z": -0.5}, r"'k2z' = -0.5: gains cannot be negative"),
        ({"theta_max": 2.0}, r"'theta_max' = 2.0: a tilt limit"),
        ({"m": 0.6}, r"'ft_max' = 5.2245: must exceed the hover thrust m\*g = 5.886 N"),
    ],
)
def test_call_time_values_obey_the_dataclass_rules(params, message):
    """Call-time params are checked by the very rules of the dataclasses, naming the value."""
    diagram = fb.formation_diagram(correction=True)
    T = np.linspace(0, 0.1, 11)
    field = next(iter(params))
    cls = next(c for c in (QuadrotorParams, VehicleGains, ReferenceControllerParams)
               if field in c.__dataclass_fields__)  # fmt: skip
    with pytest.raises(ValueError):  # the dataclass refuses the same value
        cls(**params)
    with pytest.raises(ValueError, match=message):
        simulate(diagram, T, initial_state=diagram.info["initial_state"], params=params)
    with pytest.raises(ValueError, match=message):
        fb.linearize(diagram, diagram.info["initial_state"], params=params)
    # allowed values pass, and so does a user's own block with a parameter of the same name
    simulate(diagram, T, initial_state=diagram.info["initial_state"], params={"kp": 80.0})
    own = ct.nlsys(lambda t, x, u, p: -p["kp"] * x + u, None, states=1, inputs=1, outputs=1,
                   params={"kp": -1.0}, name="own")  # fmt: skip
    resp = simulate(own, T, 0.0, initial_state=[1.0])
    assert resp.states[0, -1] == pytest.approx(np.exp(0.1), rel=1e-8)


@pytest.mark.parametrize(
    "call",
    [
        lambda: fb.closed_loop_vehicle({}),
        lambda: fb.closed_loop_vehicle(gains={"k1z": 3}),
        lambda: fb.quadrotor([0.45]),
        lambda: fb.position_controller(gains="fast"),
        lambda: fb.reference_consensus([0, 0, 0], kappa="fast"),
        lambda: fb.closed_loop_vehicle(name=3),
    ],
)
def test_wrong_argument_types_raise_type_error_naming_it(call):
    """``closed_loop_vehicle({})`` is not 'defaults'."""
    with pytest.raises(TypeError, match=r"params|gains|kappa|name"):
        call()
