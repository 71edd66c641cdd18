"""The Figure 4.3 interconnection: labels, equilibrium, wiring errors, a closed loop."""

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.graph import CommunicationGraph
from formation_blocks.blocks.shapes import circle, line
from formation_blocks.engine.model import compile_model, simulate
from formation_blocks.formation import formation_diagram, formation_system
from formation_blocks.metrics import run_metrics, signal


def test_thesis_system_labels_and_names():
    sys = formation_system(correction=True)
    assert isinstance(sys, ct.InterconnectedSystem)
    assert sys.input_labels == ["psi_des"]
    names = [s.name for s in sys.syslist]
    assert names[:2] == ["reference_trajectory", "reference_controller"]
    assert [f"vehicle{i}" for i in range(1, 7)] == names[2:8]
    assert [f"consensus{i}" for i in range(1, 7)] == names[8:14]
    assert {"links", "max_distance"} <= set(names)
    for label in ("r5[2]", "rd5[2]", "xi3[3]", "c_a[3]", "a_max1[2]", "qp_slack", "zeta[4]"):
        assert label in sys.output_labels
    assert "vehicle5_quadrotor_z" in sys.state_labels
    assert "reference_controller_xi_c[3]" in sys.state_labels


def test_initial_state_is_an_equilibrium_of_the_hover_trajectory():
    """ERRATA C1: at rest at r_rel with a hovering reference nothing moves."""
    diagram = formation_diagram(trajectory="hover")
    model = compile_model(diagram)
    x0 = diagram.info["initial_state"]
    np.testing.assert_allclose(model.rhs(0.0, x0, [0.0]), 0.0, atol=1e-12)
    y = model.output(0.0, x0, [0.0])
    rd = np.array(
        [y[model.output_labels.index(f"rd{i}[{k}]")] for i in range(1, 7) for k in range(3)]
    )
    np.testing.assert_allclose(rd.reshape(6, 3), line(6), atol=1e-12)


@pytest.mark.slow  # over 10 s
def test_n3_closed_loop_ct_and_engine_agree_with_and_without_correction():
    graph = CommunicationGraph.from_edges(3, [(1, 2), (2, 3)], vl_links=(1,))
    timepts = np.linspace(0, 1.0, 101)  # the correction acts from about 0.5 s on
    for correction in (False, True):
        sys = formation_system(shape=circle(3), graph=graph, correction=correction)
        ref = ct.input_output_response(
            sys,
            timepts,
            0.0,
            sys.initial_state,
            solve_ivp_method="RK45",
            solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10, "max_step": 0.01},
        )
        eng = simulate(sys, timepts, initial_state=sys.initial_state, dt=0.001)
        assert eng.output_labels == ref.output_labels
        assert eng.state_labels == ref.state_labels
        np.testing.assert_allclose(eng.states, ref.states, atol=2e-5, rtol=1e-5)
        np.testing.assert_allclose(eng.outputs, ref.outputs, atol=2e-4, rtol=1e-5)
        c_a = ref.outputs[[i for i, label in enumerate(ref.output_labels) if "c_a" in label]]
        assert (np.abs(c_a).max() > 0.1) == correction  # the QP's correction is compared too


def test_correction_keeps_limits_and_lowers_J():
    runs = {c: fb.run_formation(correction=c, duration=6.0, warn=False) for c in (False, True)}
    assert runs[True].metrics["max_limit_violation"] < 1e-6
    assert runs[False].metrics["max_limit_violation"] > 1.0
    assert runs[True].metrics["J_total"] < 0.5 * runs[False].metrics["J_total"]
    c_a = signal(runs[False].response, "c_a", 6)
    assert np.all(c_a == 0.0)


def test_bad_formation_inputs():
    with pytest.raises(ValueError, match="links"):
        formation_diagram(links="radio")
    with pytest.raises(ValueError, match="graph has 6 vehicles"):
        formation_diagram(n=4, graph=fb.THESIS_TREE)
    with pytest.raises(ValueError, match="4 positions but the graph has 6"):
        formation_diagram(shape=line(4), graph=fb.THESIS_TREE)
    with pytest.raises(ValueError, match="not reachable"):
        formation_diagram(graph=CommunicationGraph.from_edges(3, [(1, 2)], vl_links=(1,)))
    with pytest.raises(ValueError, match="no graph was given"):
        formation_diagram(n=4)


def test_networked_diagram_is_not_one_python_control_system():
    diagram = formation_diagram(links="networked")
    with pytest.raises(ValueError, match="timebase"):
        diagram.interconnect()
    with pytest.raises(ValueError, match="timebase"):
        formation_system(links="networked")


def test_networked_formation_runs_and_keeps_formation():
    run = fb.run_formation(links="networked", correction=True, duration=4.0, warn=False)
    assert np.all(np.isfinite(run.response.states))
    ideal = fb.run_formation(correction=True, duration=4.0, warn=False)
    # a 10 ms link changes the outcome little
    assert run.metrics["J_total"] == pytest.approx(ideal.metrics["J_total"], rel=0.1)
    assert run_metrics(run.response, warn=False)["qp_infeasible_steps"] == 0


def test_infeasible_qp_does_not_stop_the_run_and_is_reported():
    """A line spinning at 3 rad/s: its centripetal acceleration (about 36 m/s^2 at
    4 m) cannot be changed by any c_a (the QP has rank 5), so the limits cannot be met."""
    spin = fb.PiecewiseConstantTrajectory([], xi_dot0=[0, 0, 0, 3.0, 0, 0], duration=2.0)
    diagram = formation_diagram(shape=line(6, -4.0, 4.0), trajectory=spin)
    labels = diagram.state_labels
    diagram.info["initial_state"][labels.index("reference_controller_dxi_c[3]")] = 3.0
    with pytest.warns(RuntimeWarning, match="could not keep the limits") as record:
        run = fb.run_formation(diagram=diagram, duration=2.0)
    assert len([w for w in record if "could not keep" in str(w.message)]) == 1
    assert run.status is fb.RunStatus.LIMITS_INFEASIBLE
    assert run.metrics["qp_infeasible_steps"] > 0
    assert np.all(np.isfinite(run.response.states))
    assert np.all(np.isfinite(signal(run.response, "c_a", 6)))


def test_own_vehicles_and_extra_outputs():
    """Swap in a user's closed loop (here: the thesis vehicle with softer x/y gains)
    and export a signal the default outputs leave out."""
    soft = fb.VehicleGains(k1x=0.6, k2x=0.8, k1y=0.6, k2y=0.8)

    def mine(i, name):
        return fb.closed_loop_vehicle(gains=soft, name=name)

    diagram = formation_diagram(
        links="networked", vehicle_factory=mine, extra_outputs=["max_distance3.zeta[1]"]
    )
    resp = simulate(diagram, np.linspace(0, 1, 101), initial_state=diagram.info["initial_state"])
    zeta3 = signal(resp, "max_distance3_zeta[1]")
    assert zeta3[-1] == pytest.approx(2.0)  # vehicle 3 has heard of vehicle 6 at y = +2 m
    plain = formation_diagram(links="networked")
    default = simulate(plain, np.linspace(0, 1, 101), initial_state=plain.info["initial_state"])
    assert not np.allclose(signal(resp, "r1", 3), signal(default, "r1", 3))
    with pytest.raises(ValueError, match="must be named vehicle1"):
        formation_diagram(vehicle_factory=lambda i, name: fb.closed_loop_vehicle(name="car"))


# --- blocks added to a vehicle start at their equilibrium ---------------------


def _vehicle_with(thrust_block, name, quad_params=None):
    """The thesis wiring of Figure 3.4 with ``thrust_block`` (u1_cmd -> u1) before quadrotor.u1."""
    blocks = [
        fb.quadrotor(quad_params),
        fb.altitude_yaw_controller(),
        fb.attitude_controller(),
        fb.position_controller(),
        thrust_block,
    ]
    conn = [
        [f"{thrust_block.name}.u1_cmd", "altitude_yaw_controller.u1"],
        ["quadrotor.u1", f"{thrust_block.name}.u1"],
        ["quadrotor.u2", "attitude_controller.u2"],
        ["quadrotor.u3", "attitude_controller.u3"],
        ["quadrotor.u4", "altitude_yaw_controller.u4"],
        ["attitude_controller.theta_des", "position_controller.theta_des"],
        ["attitude_controller.phi_des", "position_controller.phi_des"],
    ]
    for block, signals in (
        ("altitude_yaw_controller", ["z", "zdot", "psi", "psidot", "phi", "theta"]),
        ("attitude_controller", ["phi", "theta", "phidot", "thetadot"]),
        ("position_controller", ["x", "y", "xdot", "ydot"]),
    ):
        conn += [[f"{block}.{s}", f"quadrotor.{s}"] for s in signals]
    uses_z = "z" in thrust_block.input_labels  # a block of the altitude error z_des - z
    if uses_z:
        conn.append([f"{thrust_block.name}.z", "quadrotor.z"])
    return ct.interconnect(
        blocks,
        connections=conn,
        inplist=[
            "position_controller.x_des",
            "position_controller.y_des",
            ["altitude_yaw_controller.z_des"] + ([f"{thrust_block.name}.z_des"] if uses_z else []),
            "altitude_yaw_controller.psi_des",
        ],
        inputs=["x_des", "y_des", "z_des", "psi_des"],
        outlist=[f"quadrotor.{s}" for s in fb.QUADROTOR_STATES],
        outputs=list(fb.QUADROTOR_STATES),
        name=name,
    )


def _thrust_lag(tau=0.05):
    return ct.nlsys(
        lambda t, x, u, p: (u[0] - x[0]) / tau,
        lambda t, x, u, p: x,
        inputs=["u1_cmd"], outputs=["u1"], states=["f"], name="thrust_lag",
    )  # fmt: skip


def test_a_thrust_lag_starts_at_m_g_and_gives_the_thesis_J():
    """A lag starting at 0 N dropped the vehicles and gave J = 93.0, not 79.65."""
    run = fb.run_formation(
        correction=True, vehicle_factory=lambda i, name: _vehicle_with(_thrust_lag(), name)
    )
    d = run.diagram
    x0 = d.info["initial_state"]
    p = fb.QuadrotorParams()
    for i in range(1, 7):
        assert x0[d.state_labels.index(f"vehicle{i}_thrust_lag_f")] == pytest.approx(
            p.m * p.g, rel=1e-12
        )
    # the placement of C1 is untouched
    thesis_x0 = formation_diagram().info["initial_state"]
    quad = [k for k, s in enumerate(d.state_labels) if "_thrust_lag_" not in s]
    np.testing.assert_array_equal(x0[quad], thesis_x0)
    # a 50 ms lag barely changes the thesis run: 79.65 (golden 79.65), not 93.0
    assert run.metrics["J_total"] == pytest.approx(79.65, abs=0.005)
    lag = np.array(["_thrust_lag_" in s for s in d.state_labels])
    zero_start = fb.run_formation(diagram=d, initial_state=np.where(lag, 0.0, x0))
    assert zero_start.metrics["J_total"] > 90.0  # the number: the start, not the lag


def test_the_equilibrium_follows_the_run_params():
    """params={"m": ...} moves the hover thrust: the lag starts at this run's m g."""
    d = formation_diagram(vehicle_factory=lambda i, name: _vehicle_with(_thrust_lag(), name))
    p = fb.QuadrotorParams()
    x0 = fb.formation_initial_state(d, params={"m": 1.1 * p.m})  # within ft_max
    assert x0[d.state_labels.index("vehicle3_thrust_lag_f")] == pytest.approx(1.1 * p.m * p.g)


def test_a_trim_integrator_is_pinned_by_hover():
    """A rotor losing 0.3 N and an integrator making it up: the integrator's derivative is 0
    for any value, and only the vehicle at rest fixes it, at 0.3 N."""
    loss = 0.3
    trim = ct.nlsys(
        lambda t, x, u, p: np.array([2.0 * (u[1] - u[2])]),  # b' = k (z_des - z)
        lambda t, x, u, p: np.array([u[0] - loss + x[0]]),
        inputs=["u1_cmd", "z_des", "z"], outputs=["u1"], states=["b"], name="thrust_trim",
    )  # fmt: skip
    d = formation_diagram(
        trajectory="hover", vehicle_factory=lambda i, name: _vehicle_with(trim, name)
    )
    x0 = d.info["initial_state"]
    b = x0[d.state_labels.index("vehicle2_thrust_trim_b")]
    assert b == pytest.approx(loss, rel=1e-8)
    response = fb.simulate(d, np.linspace(0, 2, 21), initial_state=x0)
    z = signal(response, "r2[2]")
    np.testing.assert_allclose(z, z[0], atol=1e-9)  # it hovers: nothing moves


def test_added_states_already_at_rest_stay_zero():
    """An integrator of the position error is at rest at zero: nothing is solved."""
    integrator = ct.nlsys(
        lambda t, x, u, p: np.array([u[1] - u[2]]),
        lambda t, x, u, p: np.array([u[0] + 0.1 * x[0]]),
        inputs=["u1_cmd", "z_des", "z"], outputs=["u1"], states=["iz"], name="integral",
    )  # fmt: skip
    d = formation_diagram(vehicle_factory=lambda i, name: _vehicle_with(integrator, name))
    x0 = d.info["initial_state"]
    assert all(x0[k] == 0.0 for k, s in enumerate(d.state_labels) if s.endswith("integral_iz"))


def test_no_equilibrium_is_a_clear_error():
    clock = ct.nlsys(
        lambda t, x, u, p: np.array([1.0]),
        lambda t, x, u, p: np.array([u[0]]),
        inputs=["u1_cmd"], outputs=["u1"], states=["clock"], name="clock",
    )  # fmt: skip
    with pytest.raises(
        ValueError, match=r"vehicle1: no equilibrium .*clock_clock.*initial_state="
    ):
        formation_diagram(vehicle_factory=lambda i, name: _vehicle_with(clock, name))


def test_initial_state_of_networked_swarm_places_the_max_distance_messages():
    """C5 with the offsets computed from block sizes: zeta_i = [p_i; p_i] in every slot."""
    n = 40
    graph = CommunicationGraph.erdos_renyi_tree(n, rng=3)
    d = formation_diagram(n=n, graph=graph, links="networked", correction=False)
    x0 = d.info["initial_state"]
    shape = d.info["shape"]
    for i in (1, 17, 40):
        slots = [k for k, s in enumerate(d.state_labels) if s.startswith(f"max_distance{i}_m[")]
        assert slots, i
        want = np.resize(np.concatenate([shape[i - 1], shape[i - 1]]), len(slots))
        np.testing.assert_array_equal(x0[slots], want)
        for k, axis in enumerate("xyz"):
            assert x0[d.state_labels.index(f"vehicle{i}_quadrotor_{axis}")] == shape[i - 1][k]
    placed = {k for k, s in enumerate(d.state_labels) if "_m[" in s or "_quadrotor_" in s[:22]}
    assert not np.any(x0[[k for k in range(d.nstates) if k not in placed]])


@pytest.mark.parametrize("n", [-3, 0, 2.5, True])
def test_a_vehicle_count_that_is_not_a_whole_number_is_named(n):
    with pytest.raises(ValueError, match=r"the number of vehicles must be a whole number >= 1"):
        fb.formation_diagram(n=n)
