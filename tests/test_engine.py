"""The compiled engine against python-control, and its own contracts."""

import warnings

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.diagram import Diagram
from formation_blocks.engine.model import SimulationError, compile_model, linearize, simulate
from formation_blocks.run import run_formation


def _ct_response(sys, timepts, u, x0=None):
    return ct.input_output_response(
        sys,
        timepts,
        u,
        x0 if x0 is not None else 0.0,
        solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-11, "max_step": 0.01},
    )


@pytest.mark.slow  # over 10 s
def test_vehicle_matches_input_output_response():
    veh = fb.closed_loop_vehicle()
    timepts = np.linspace(0, 6, 601)
    u = [0.3, -0.2, 0.5, 0.1]
    ref = _ct_response(veh, timepts, u)
    eng = simulate(veh, timepts, inputs=u, dt=0.001)
    assert eng.output_labels == ref.output_labels
    assert eng.state_labels == ref.state_labels
    assert eng.input_labels == ref.input_labels
    # the tilt clip is a kink: fixed-step RK4 at 1 ms is first order there
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-5)
    np.testing.assert_allclose(eng.states, ref.states, atol=1e-5)


@pytest.mark.slow  # over 10 s
def test_time_varying_inputs_are_interpolated_like_python_control():
    veh = fb.closed_loop_vehicle()
    timepts = np.linspace(0, 3, 31)
    U = np.zeros((4, timepts.size))
    U[2] = np.sin(timepts)
    ref = _ct_response(veh, timepts, U)
    eng = simulate(veh, timepts, inputs=U, dt=0.001)
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-5)  # thrust clip kinks


def test_step_halving_converges_on_the_thesis_run():
    """The default step: halving it changes J_total by far less than the tolerance."""
    diagram = fb.formation_diagram(correction=True)
    J = [run_formation(diagram=diagram, dt=dt, warn=False).metrics["J_total"]
         for dt in (0.01, 0.005, 0.0025)]  # fmt: skip
    e1, e2 = abs(J[0] - J[2]), abs(J[1] - J[2])
    assert e2 < 1e-4 * J[2]
    assert e2 < e1  # the error shrinks with the step


@pytest.mark.parametrize("traceable", [True, False])
def test_user_block_without_casadi_is_compiled_or_evaluated_numerically(traceable):
    """A NumPy output function is traced into CasADi; one that branches stays a callback."""

    def law(t, x, u, params):
        z_des, z, zdot = u
        if not traceable and float(z) > 1e9:  # a branch on a value: cannot be traced
            return [0.0]
        return [np.clip(12 * (z_des - z) - 6 * zdot + 0.45 * 9.81, 0.0, 5.2245)]

    mine = ct.nlsys(None, law, inputs=["z_des", "z", "zdot"], outputs=["u1"], name="my_altitude")
    assert symbolic_block(mine).compiled == traceable
    quad = fb.quadrotor()
    sys = ct.interconnect(
        [quad, mine],
        connections=[
            ["quadrotor.u1", "my_altitude.u1"],
            ["my_altitude.z", "quadrotor.z"],
            ["my_altitude.zdot", "quadrotor.zdot"],
        ],
        inplist=["my_altitude.z_des", "quadrotor.u2", "quadrotor.u3", "quadrotor.u4"],
        inputs=["z_des", "u2", "u3", "u4"],
        outlist=["quadrotor.z", "quadrotor.zdot"],
        outputs=["z", "zdot"],
        ignore_outputs=[
            f"quadrotor.{s}" for s in fb.quadrotor().output_labels if s not in ("z", "zdot")
        ],
    )
    # 2 s: the thrust clip holds until 0.63 s, z is within 3 % of the setpoint at 2 s
    timepts = np.linspace(0, 2, 201)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        eng = simulate(sys, timepts, inputs=[1, 0, 0, 0], dt=0.001)
    noticed = any("my_altitude not CasADi-backed" in str(w.message) for w in seen)
    assert noticed == (not traceable)
    ref = _ct_response(sys, timepts, [1, 0, 0, 0])
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-6)


def test_sampled_block_holds_and_delays_one_period():
    """A sampled link: what it had at t_k is seen during [t_k + T, t_k + 2T)."""
    ramp = ct.nlsys(lambda t, x, u, p: [1.0], lambda t, x, u, p: x, states=["s"],
                    inputs=[], outputs=["s"], name="ramp")  # fmt: skip
    hold = fb.link(fb.NetworkedLinks(sample_period=0.1), signals=("xi",), name="hold")
    diagram = Diagram(
        blocks=[ramp, hold],
        connections=[["hold.xi[0]", "ramp.s"]] + [[f"hold.xi[{k}]"] for k in range(1, 6)],
        inplist=[],
        outlist=["hold.xi_rx[0]", "ramp.s"],
        inputs=[],
        outputs=["held", "s"],
    )
    timepts = np.linspace(0, 1, 11)
    resp = simulate(diagram, timepts, dt=0.01)
    held, s = resp.outputs
    np.testing.assert_allclose(s, timepts, atol=1e-12)
    np.testing.assert_allclose(held[1:], timepts[:-1], atol=1e-12)


def test_exact_linearization_matches_ct_linearize():
    veh = fb.closed_loop_vehicle()
    x0 = np.r_[0.1, -0.2, 1.0, 0.01, 0.02, 0.0, 0.1, 0.0, 0.2, 0.0, 0.0, 0.0]
    u0 = [0.2, -0.1, 1.0, 0.0]
    exact = linearize(veh, x0, u0)
    fd = ct.linearize(veh, x0, u0, copy_names=True)
    for M in "ABCD":
        np.testing.assert_allclose(getattr(exact, M), getattr(fd, M), atol=1e-4)
    assert exact.state_labels == fd.state_labels
    # the formation: every pole of the corrected loop is stable at the hover equilibrium
    diagram = fb.formation_diagram(trajectory="hover", correction=False)
    lin = linearize(diagram, diagram.info["initial_state"], [0.0])
    poles = lin.poles()
    assert poles.real.max() < 1e-9
    assert np.sum(np.abs(poles + 100.0) < 1e-6) >= 36  # kappa = 100: e_i' = -kappa e_i (C4)


def test_divergence_is_reported():
    unstable = ct.ss([[50.0]], [[0.0]], [[1.0]], [[0.0]], name="unstable")
    with pytest.raises(SimulationError, match="diverged at t ="):
        simulate(unstable, np.linspace(0, 20, 201), initial_state=[1.0])


def test_bad_arguments():
    veh = fb.closed_loop_vehicle()
    with pytest.raises(ValueError, match="increasing"):
        simulate(veh, [0, 2, 1])
    with pytest.raises(ValueError, match="initial_state has 13 elements"):
        simulate(veh, np.linspace(0, 1, 11), initial_state=np.zeros(13))  # short: padded, as ct
    with pytest.raises(ValueError, match="method"):
        simulate(veh, np.linspace(0, 1, 11), method="dopri")
    with pytest.raises(ValueError, match="inputs must be"):
        simulate(veh, np.linspace(0, 1, 11), inputs=[1, 2])
    with pytest.raises(TypeError, match="cannot simulate"):
        compile_model("not a system")


# a 40-vehicle swarm end to end, two runs and two linearizations: the kernels against
# Function.map are tests/test_simd_vector.py's, in the fast loop
@pytest.mark.slow
def test_simd_runs_agree_with_mapped_runs():
    """A 40-vehicle swarm: vectorised C for the vehicle and consensus runs vs Function.map."""
    from formation_blocks.engine.codegen import simd as _simd

    if not _simd.available():
        pytest.skip("no C compiler on this machine")
    graph = fb.CommunicationGraph.erdos_renyi_tree(40, rng=5)
    diagram = fb.formation_diagram(shape=fb.grid(40), graph=graph, correction=True)
    timepts = np.linspace(0, 3, 31)
    fast = simulate(diagram, timepts, simd=True, initial_state=diagram.info["initial_state"])
    plain = simulate(diagram, timepts, simd=False, initial_state=diagram.info["initial_state"])
    np.testing.assert_allclose(fast.states, plain.states, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast.outputs, plain.outputs, rtol=1e-9, atol=1e-9)
    # derivatives never go through the compiled C: the linearization is the exact one
    lin_fast = compile_model(diagram, simd=True).linearize(diagram.info["initial_state"])
    lin_plain = compile_model(diagram, simd=False).linearize(diagram.info["initial_state"])
    np.testing.assert_array_equal(lin_fast.A, lin_plain.A)


def _lag():
    return ct.nlsys(lambda t, x, u, p: -2.0 * x + u, None, states=1, inputs=1, outputs=1,
                    name="lag")  # fmt: skip


def test_dt_is_independent_of_the_output_times():
    """dt = 0.02 with outputs every 0.01 s: the grid stays 0.02 s; off-grid outputs are branches."""
    lag = _lag()
    fine = np.linspace(0, 2, 201)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "dt shortened" warning any more
        a = simulate(lag, fine, 1.0, initial_state=[1.0], dt=0.02)
        b = simulate(lag, fine[::2], 1.0, initial_state=[1.0], dt=0.02)
    # asking for more outputs does not change the integration on the common points
    np.testing.assert_allclose(a.states[:, ::2], b.states, rtol=0, atol=1e-15)
    exact = 0.5 + 0.5 * np.exp(-2.0 * fine)
    err = np.abs(a.states[0] - exact).max()
    assert 1e-10 < err < 1e-7  # RK4 at 0.02 s, not at 0.01 s (that would be 16x smaller)
    assert "dt = 0.02" in a.message
    c = simulate(lag, fine, 1.0, initial_state=[1.0], dt=0.01)
    assert np.abs(c.states[0] - exact).max() < err / 10


def test_uneven_timepts_agree_with_python_control():
    rng = np.random.default_rng(1)
    T = np.sort(np.concatenate([[0.0, 4.0], rng.uniform(0, 4, 40)]))
    U = np.sin(3 * T)
    lag = _lag()
    ref = ct.input_output_response(lag, T, U, X0=[1.0],
                                   solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-13})  # fmt: skip
    eng = simulate(lag, T, U, initial_state=[1.0])
    np.testing.assert_array_equal(eng.time, T)
    np.testing.assert_allclose(eng.outputs, ref.outputs, atol=1e-8)
    with pytest.raises(ValueError, match="increasing"):
        simulate(lag, [0.0, 1.0, 1.0, 2.0])


def test_batch_with_varying_inputs_equals_single_runs_bit_for_bit():
    """The fast grid: several chunks (a partial last one), two time-varying inputs, and a
    model without inputs; each run's states and outputs equal a run of its own exactly."""
    osc = ct.nlsys(
        lambda t, x, u, p: [x[1], -p["w"] ** 2 * x[0] + u[0] - p["c"] * x[1] * u[1]],
        lambda t, x, u, p: [x[0] + u[1], p["w"] * x[1]],
        states=2, inputs=2, outputs=2, params={"w": 2.0, "c": 0.1}, name="osc",
    )  # fmt: skip
    model = compile_model(osc)
    T = np.linspace(0.0, 1.23, 124)  # 123 intervals: chunks of 50, 50 and 23
    U = np.vstack([np.sin(5 * T), np.cos(2 * T)])
    sets = [{"w": 1.5, "c": 0.0}, {"w": 2.0}, {"w": 3.0, "c": 0.4}]
    X0 = np.array([[1.0, 0.0, -0.5], [0.0, 0.3, 0.2]])
    runs = model.simulate_batch(T, sets, inputs=U, initial_state=X0, dt=0.005)
    for r, (run, params) in enumerate(zip(runs, sets, strict=True)):
        single = model.simulate(T, U, initial_state=X0[:, r], params=params, dt=0.005)
        np.testing.assert_array_equal(run.states, single.states)
        np.testing.assert_array_equal(run.outputs, single.outputs)
    assert not np.array_equal(runs[0].states, runs[2].states)
    # each run holds its own block of the batch's result (no copy): writing one run's
    # arrays changes no other run, and a copy taken from a response is its own
    kept = [(run.states.copy(), run.outputs.copy()) for run in runs]
    runs[1].x[:] = np.nan
    runs[1].y[:] = np.nan
    for r in (0, 2):
        np.testing.assert_array_equal(runs[r].states, kept[r][0])
        np.testing.assert_array_equal(runs[r].outputs, kept[r][1])
    free = compile_model(ct.nlsys(lambda t, x, u, p: -p["a"] * x, None, states=1, inputs=0,
                                  outputs=1, params={"a": 1.0}, name="decay"))  # fmt: skip
    T = np.linspace(0.0, 1.0, 61)
    runs = free.simulate_batch(T, [{"a": 1.0}, {"a": 2.0}], initial_state=[1.0], dt=0.01)
    for run, a in zip(runs, (1.0, 2.0), strict=True):
        single = free.simulate(T, initial_state=[1.0], params={"a": a}, dt=0.01)
        np.testing.assert_array_equal(run.outputs, single.outputs)
        np.testing.assert_allclose(run.outputs[0], np.exp(-a * T), atol=1e-8)  # RK4, dt = 0.01


def test_batch_on_an_uneven_grid_equals_single_runs():
    lag = ct.nlsys(lambda t, x, u, p: -p["a"] * x + u, None, states=1, inputs=1, outputs=1,
                   params={"a": 2.0}, name="lag_a")  # fmt: skip
    model = compile_model(lag)
    T = np.array([0.0, 0.013, 0.05, 0.31, 1.0])
    runs = model.simulate_batch(T, [{"a": 2.0}, {"a": 3.0}], inputs=1.0, initial_state=[1.0])
    for run, a in zip(runs, (2.0, 3.0), strict=True):
        single = model.simulate(T, 1.0, initial_state=[1.0], params={"a": a})
        np.testing.assert_array_equal(run.states, single.states)
        np.testing.assert_allclose(run.states[0], 1 / a + (1 - 1 / a) * np.exp(-a * T), atol=1e-9)
    with pytest.raises(ValueError, match="integrator\\(\\) needs evenly spaced"):
        model.integrator(T)


def test_sampled_blocks_between_output_instants():
    """Outputs every 0.01 s of a block sampled every 0.05 s: held between sample instants."""
    ramp = ct.nlsys(lambda t, x, u, p: [1.0], lambda t, x, u, p: x, states=["s"],
                    inputs=[], outputs=["s"], name="ramp")  # fmt: skip
    hold = fb.link(fb.NetworkedLinks(sample_period=0.05), signals=("xi",), name="hold")
    diagram = Diagram(
        blocks=[ramp, hold],
        connections=[["hold.xi[0]", "ramp.s"]] + [[f"hold.xi[{k}]"] for k in range(1, 6)],
        inplist=[],
        outlist=["hold.xi_rx[0]", "ramp.s"],
        inputs=[],
        outputs=["held", "s"],
    )
    T = np.linspace(0, 0.5, 51)
    held, s = simulate(diagram, T).outputs
    np.testing.assert_allclose(s, T, atol=1e-12)
    # during [t_k + T, t_k + 2T) the link shows what it sampled at t_k
    expected = np.maximum(np.floor(T / 0.05 + 1e-9) - 1, 0) * 0.05
    np.testing.assert_allclose(held, expected, atol=1e-12)


def test_ignore_errors_returns_the_partial_response_of_a_diverged_run():
    unstable = ct.ss([[50.0]], [[0.0]], [[1.0]], [[0.0]], name="unstable")
    T = np.linspace(0, 20, 201)
    resp = simulate(unstable, T, initial_state=[1.0], ignore_errors=True)
    assert not resp.success
    assert np.isnan(resp.states[0, -1]) and np.isfinite(resp.states[0, 1])
    with pytest.raises(SimulationError, match="diverged"):
        simulate(unstable, T, initial_state=[1.0], ignore_errors=False)


def test_a_plain_interconnect_of_167_vehicles_runs_as_each_vehicle_alone():
    """2004 states, past the size where a swarm is stepped run by run: one run of 167
    identical blocks used to come back as a 12 x 167 block ("mismatching shape")."""
    import warnings

    import control as ct

    n = 167
    vehicles = [fb.closed_loop_vehicle(name=f"v{i}") for i in range(n)]
    labels = vehicles[0].input_labels
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the outputs other than z are unused
        big = ct.interconnect(
            vehicles,
            inplist=[f"v{i}.{lab}" for i in range(n) for lab in labels],
            outlist=[f"v{i}.z" for i in range(n)],
            name="many",
        )
    assert big.nstates > 2000
    T = np.linspace(0.0, 1.0, 11)
    U = np.zeros((big.ninputs, T.size))
    U[2::4] = 1.0 + 0.01 * np.arange(n)[:, None]  # each vehicle its own altitude step
    resp = simulate(big, T, U)
    for i in (0, n - 1):
        alone = simulate(vehicles[i], T, U[4 * i : 4 * i + 4])
        np.testing.assert_allclose(resp.outputs[i], alone.outputs[2], rtol=1e-9, atol=1e-12)
