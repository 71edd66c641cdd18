"""The Figure 4.3 interconnection: labels, equilibrium, wiring errors, a closed loop."""

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine import compile_model, simulate
from formation_blocks.formation import formation_diagram, formation_system
from formation_blocks.graph import CommunicationGraph
from formation_blocks.metrics import run_metrics, signal
from formation_blocks.shapes import circle, line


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


def test_n3_closed_loop_ct_and_engine_agree_with_and_without_correction():
    graph = CommunicationGraph.from_edges(3, [(1, 2), (2, 3)], vl_links=(1,))
    timepts = np.linspace(0, 1.5, 151)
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
        eng = simulate(sys, timepts, dt=0.001)
        assert eng.output_labels == ref.output_labels
        assert eng.state_labels == ref.state_labels
        np.testing.assert_allclose(eng.states, ref.states, atol=2e-5, rtol=1e-5)
        np.testing.assert_allclose(eng.outputs, ref.outputs, atol=2e-4, rtol=1e-5)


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
    resp = simulate(diagram, np.linspace(0, 1, 101))
    zeta3 = signal(resp, "max_distance3_zeta[1]")
    assert zeta3[-1] == pytest.approx(2.0)  # vehicle 3 has heard of vehicle 6 at y = +2 m
    default = simulate(formation_diagram(links="networked"), np.linspace(0, 1, 101))
    assert not np.allclose(signal(resp, "r1", 3), signal(default, "r1", 3))
    with pytest.raises(ValueError, match="must be named vehicle1"):
        formation_diagram(vehicle_factory=lambda i, name: fb.closed_loop_vehicle(name="car"))
