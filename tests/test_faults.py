"""Link and vehicle faults: forgetting, reachability, metrics, and clear errors."""

import re

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.formation import formation_diagram
from formation_blocks.metrics import signal
from formation_blocks.network.faults import (
    LinkAddition,
    LinkFault,
    RandomLinkFailures,
    VehicleFault,
    check_faults,
    reachability,
    union_graph,
)
from formation_blocks.network.model import NetworkModel

T = 0.01


def test_a_failed_vehicles_zeta_is_forgotten_within_timeout_plus_diameter_rounds():
    """Vehicle 6 (y = +2 m, the maximum) fails at round 100 on the thesis tree (diameter 5).

    Its neighbour notices the silence after ``timeout`` rounds; the hop-indexed
    forgetting of (4.8) then clears it from every vehicle within diameter rounds.
    """
    timeout, fail_round = 3, 100
    graph = fb.THESIS_TREE
    hops = int(graph.diameter)
    extra = [f"max_distance{i}.zeta[1]" for i in range(2, 6)]
    diagram = formation_diagram(
        links="networked",
        trajectory="hover",
        network=NetworkModel(timeout=timeout),
        faults=[VehicleFault(6, time=fail_round * T, mode="hover")],
        extra_outputs=extra,
    )
    resp = fb.simulate(
        diagram, np.linspace(0, 1.4, 141), initial_state=diagram.info["initial_state"]
    )
    ymax = np.vstack(
        [signal(resp, "zeta[1]")] + [signal(resp, s.replace(".", "_")) for s in extra]
    )
    # before: everyone has learnt y_max = 2 (vehicle 6); it is still held through a short silence
    np.testing.assert_allclose(ymax[:, hops + 2 : fail_round + timeout], 2.0)
    # within timeout + diameter rounds (+1 for the round's output) every survivor has forgotten it
    done = fail_round + timeout + hops + 1
    np.testing.assert_allclose(ymax[:, done:], 1.2)  # vehicle 5, the largest survivor
    assert np.any(ymax[:, done - 2] == 2.0)  # and not much earlier: the bound is tight-ish
    # the failed vehicle hovers where it was; the others keep their places
    r6 = signal(resp, "r6", 3)
    np.testing.assert_allclose(r6[:, -1], r6[:, fail_round], atol=0.02)
    r5 = signal(resp, "r5", 3)
    np.testing.assert_allclose(r5[:, -1], fb.line(6)[4], atol=1e-6)


def test_link_faults_cut_vehicles_off_and_the_run_says_who_and_when():
    faults = [LinkFault((1, 3), start=0.5, end=1.0), LinkFault((0, 1), start=1.2, end=1.4)]
    run = fb.run_formation(
        duration=1.6, links="networked", correction=False, faults=faults, warn=False
    )
    events = run.metrics["unreachable_events"]
    assert [(e["time"], e["vehicle"], e["event"]) for e in events[:6]] == [
        (0.5, 3, "unreachable"), (0.5, 4, "unreachable"), (0.5, 5, "unreachable"),
        (1.0, 3, "reachable"), (1.0, 4, "reachable"), (1.0, 5, "reachable"),
    ]  # fmt: skip
    assert {e["vehicle"] for e in events if e["time"] == 1.2} == set(range(1, 7))
    assert run.metrics["unreachable_seconds"]["3"] == pytest.approx(0.5 + 0.2)
    assert run.metrics["failed_vehicles"] == []
    assert run.metrics["J_total_excluding_failed"] == pytest.approx(run.metrics["J_total"])
    assert np.all(np.isfinite(run.response.outputs))


@pytest.mark.parametrize("mode", ["fall", "leave"])
def test_failed_vehicle_modes_and_metrics_exclude_it_explicitly(mode):
    run = fb.run_formation(
        duration=2.0,
        links="networked",
        correction=False,
        faults=[VehicleFault(5, time=1.0, mode=mode)],
        warn=False,
    )
    z5 = signal(run.response, "r5[2]")
    z_at_failure = z5[100]
    if mode == "fall":
        assert z5[-1] < z_at_failure - 0.3 and z5.min() > -0.3
    else:
        assert z5[-1] > z_at_failure + 0.5
    m = run.metrics
    assert m["failed_vehicles"] == [5]
    assert m["J_total_including_failed"] == m["J_total"]
    assert m["J_total_excluding_failed"] == pytest.approx(m["J_total"] - m["J_r"][4])
    assert m["J_total_excluding_failed"] < m["J_total"]
    assert len(m["J_alpha_excluding_failed"]) == 5


def test_reachability_of_random_failures_and_additions():
    graph = fb.THESIS_TREE
    random = RandomLinkFailures(mttf=2.0, mttr=0.5, seed=4, horizon=10.0)
    first = reachability(graph, [random], 10.0)
    assert first == reachability(graph, [random], 10.0)  # deterministic for a seed
    assert first["events"], "some edge of the tree fails in 10 s at mttf = 2 s"
    # a new edge 2-5 keeps 3, 4 and 5 reachable when 1-3 fails after it appeared, not before
    from formation_blocks.network.faults import union_graph

    faults = [
        LinkAddition((2, 5), time=1.0),
        LinkFault((1, 3), start=0.2, end=0.5),
        LinkFault((1, 3), start=2.0, end=3.0),
    ]
    events = reachability(union_graph(graph, faults), faults, 4.0)["events"]
    assert [(e["time"], e["vehicle"], e["event"]) for e in events] == [
        (0.2, 3, "unreachable"), (0.2, 4, "unreachable"), (0.2, 5, "unreachable"),
        (0.5, 3, "reachable"), (0.5, 4, "reachable"), (0.5, 5, "reachable"),
    ]  # fmt: skip


@pytest.mark.parametrize(
    "fault, key, words",
    [
        (VehicleFault(9, time=1.0), "faults[0].vehicle", "vehicles 1..6"),
        (LinkFault((2, 4), start=1.0), "faults[0].edge", "is not an edge of the graph"),
        (LinkFault((1, 7), start=1.0), "faults[0].edge", "vehicle 7, which is not in the graph"),
        (VehicleFault(2, time=20.0), "faults[0].time", "not inside the run"),
        (LinkFault((1, 2), start=13.0), "faults[0].start", "not inside the run"),
        (LinkAddition((1, 2), time=1.0), "faults[0].edge", "exists already"),
    ],
)
def test_invalid_fault_specs_name_the_key(fault, key, words):
    with pytest.raises(ValueError, match=re.escape(key) + ".*" + re.escape(words)):
        check_faults([fault], fb.THESIS_TREE, duration=12.0)


def test_invalid_fault_fields_name_the_field():
    with pytest.raises(ValueError, match="mode = 'explode'"):
        VehicleFault(2, time=1.0, mode="explode")
    with pytest.raises(ValueError, match="end = 1.0: must be after start"):
        LinkFault((1, 2), start=2.0, end=1.0)
    with pytest.raises(ValueError, match='faults need links="networked"'):
        formation_diagram(faults=[VehicleFault(2, time=1.0)])


@pytest.mark.parametrize(
    "tables, message",
    [
        ([{"kind": "vehicle", "vehicle": 9, "time": 1.0}], "faults[1].vehicle: 9 is not in the graph"),
        ([{"kind": "vehicle", "time": 1.0}], 'faults[1].vehicle: missing: kind = "vehicle" needs'),
        ([{"kind": "vehicle", "vehicle": 2, "time": 1.0, "mode": "x"}], "faults[1].mode"),
        ([{"kind": "link", "edge": [2, 5], "start": 1.0}], "faults[1].edge: [2, 5] is not an edge"),
        ([{"kind": "link", "start": 1.0}], "faults[1].edge: missing"),
        ([{"kind": "link", "edge": [1, 3], "start": 14.0}], "faults[1].start: 14.0 is not inside"),
        ([{"kind": "link", "edge": [1, 3], "start": 3.0, "end": 2.0}], "faults[1].end: 2.0 must"),
        ([{"kind": "link", "edge": [1, 3], "start": 1.0, "stop": 2.0}], "faults[1].stop: unknown"),
        ([{"kind": "vehicle", "vehicle": 2, "time": 1.0}, {"kind": "zap"}], "faults[2].kind"),
        ([{}], "faults[1].kind: missing key 'kind'"),
    ],
)  # fmt: skip
def test_fault_tables_of_a_scenario_name_the_key(tables, message):
    from formation_blocks.scenario.model import Scenario, ScenarioError

    with pytest.raises(ScenarioError, match="^" + re.escape(message)):
        Scenario.from_dict({"links": {"mode": "networked"}, "faults": tables})


def test_faults_need_networked_links_in_a_scenario():
    from formation_blocks.scenario.model import Scenario, ScenarioError

    with pytest.raises(ScenarioError, match='^faults: need links.mode = "networked"'):
        Scenario.from_dict({"faults": [{"kind": "vehicle", "vehicle": 2, "time": 1.0}]})


def test_fault_tables_build_the_faults_of_the_issue():
    from formation_blocks.scenario.model import Scenario

    scenario = Scenario.from_dict(
        {
            "links": {"mode": "networked"},
            "faults": [
                {"kind": "link", "edge": [1, 3], "start": 4.0, "end": 8.0},
                {"kind": "vehicle", "vehicle": 5, "time": 6.0, "mode": "hover"},
            ],
        }
    )
    faults = scenario.formation_kwargs()["faults"]
    assert faults == (LinkFault((1, 3), 4.0, 8.0), VehicleFault(5, 6.0, "hover"))
    assert Scenario.from_dict(scenario.to_dict()) == scenario  # the tables round-trip


def test_a_scenario_with_network_keys_and_faults_runs_and_reports_them():
    from formation_blocks.scenario.model import Scenario

    base = {"run": {"duration": 1.0}, "links": {"mode": "networked"}}
    plain = Scenario.from_dict(base).run(warn=False)
    modelled = Scenario.from_dict({**base, "links": {"mode": "networked", "delay": 0}})
    again = modelled.run(warn=False)  # modelled links, no extra delay, no loss: the same run
    assert again.metrics["J_total"] == pytest.approx(plain.metrics["J_total"], rel=1e-9)
    faulty = Scenario.from_dict(
        {**base, "faults": [{"kind": "vehicle", "vehicle": 5, "time": 0.5, "mode": "hover"}]}
    ).run(warn=False)
    assert faulty.metrics["failed_vehicles"] == [5]
    assert faulty.metrics["J_total_excluding_failed"] < faulty.metrics["J_total"]


def test_the_leader_link_passes_to_the_nearest_survivor_when_the_last_vl_vehicle_fails():
    from formation_blocks.network.faults import leader_handover

    tree = fb.THESIS_TREE  # only vehicle 1 hears the VL; its neighbours are 2 and 3
    assert leader_handover(tree, (VehicleFault(1, 0.5),), 0.21) == (LinkAddition((0, 2), 0.71),)
    assert leader_handover(tree, (VehicleFault(3, 0.5),), 0.21) == ()  # not linked to the VL
    two = fb.CommunicationGraph.from_edges(6, tree.edges, vl_links=[1, 4])
    assert leader_handover(two, (VehicleFault(1, 0.5),), 0.21) == ()  # 4 still hears the VL
    # 2 fails first, so the nearest survivor of 1 is 3
    assert leader_handover(tree, (VehicleFault(2, 0.2), VehicleFault(1, 0.5)), 0.1) == (
        LinkAddition((0, 3), 0.6),
    )
    # a VL link can be added by hand too
    graph = union_graph(tree, [LinkAddition((0, 4), 1.0)])
    assert graph.leaders == [1, 4]
    check_faults([LinkAddition((0, 4), 1.0)], tree, duration=12.0)


def test_a_failed_leader_vehicle_hands_zeta_and_the_vl_link_over():
    from formation_blocks.network.faults import VehicleFault as Fault

    run = fb.run_formation(links="networked", duration=2.0, faults=[Fault(1, 0.5)], warn=False)
    timeout = run.diagram.info["network"]["timeout_rounds"] * 0.01
    events = {(e["time"], e["vehicle"], e["event"]) for e in run.metrics["unreachable_events"]}
    handover = 0.5 + timeout
    assert {(0.5, i, "unreachable") for i in range(2, 7)} <= events
    back = sorted((i, t) for t, i, e in events if e == "reachable")
    assert [i for i, _ in back] == [2, 6]  # 3, 4, 5 stay cut off (a tree: 1 was their path)
    assert [t for _, t in back] == pytest.approx([handover, handover])
    labels = run.response.output_labels
    zeta = np.vstack([run.response.outputs[labels.index(f"zeta[{k}]")] for k in range(6)])
    t = run.response.time
    last, silent = int(round(0.49 / 0.01)), (t >= 0.5) & (t < handover - 0.005)
    assert silent.sum() >= 15  # nobody linked to the VL: it holds the last zeta it heard
    np.testing.assert_array_equal(zeta[:, silent], np.repeat(zeta[:, [last]], silent.sum(), 1))
    plain = fb.run_formation(links="networked", duration=2.0, warn=False).response
    zeta_plain = np.vstack(
        [plain.outputs[plain.output_labels.index(f"zeta[{k}]")] for k in range(6)]
    )
    # after the hand-over the VL sees only the formation it still reaches (2 and 6)
    assert np.abs(zeta[:, -1] - zeta_plain[:, -1]).max() > 0.5


def test_a_sweep_keeps_the_numbers_of_a_run_with_faults_and_skips_its_event_records():
    from formation_blocks.sweeps.worker import _metric_arrays

    metrics = {
        "J_total": 2.0,
        "J_r": [1.0, 1.0],
        "failed_vehicles": [2],
        "unreachable_events": [{"time": 0.5, "vehicle": 1, "event": "unreachable"}],
    }
    scalars, per_vehicle = _metric_arrays(metrics, 2)
    assert scalars == {"J_total": 2.0} and list(per_vehicle) == ["J_r"]


def test_random_vl_link_failures_warn_that_the_leader_does_not_hand_over():
    """The hand-over answers vehicle failures only; random failures of
    the VL link itself say so when the model is built, and add no hand-over link."""
    from formation_blocks.network.faults import LinkAddition, VirtualLeaderLinkWarning

    random_vl = fb.RandomLinkFailures(mttf=1.0, mttr=0.5, seed=3, include_leader=True, horizon=2)
    with pytest.warns(VirtualLeaderLinkWarning, match=r"VL link to vehicle 1 is down"):
        diagram = formation_diagram(links="networked", faults=[random_vl])
    assert not any(isinstance(f, LinkAddition) for f in diagram.info["faults"])
    # the VL link does fail in that schedule: vehicle 1 (and all behind it) is cut off
    down = random_vl.intervals([(0, 1)])[(0, 1)]
    assert down and down[0][0] < 2.0
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", VirtualLeaderLinkWarning)
        formation_diagram(links="networked", faults=[fb.RandomLinkFailures(1.0, 0.5, seed=3)])


def test_a_batch_of_a_model_with_constant_outputs_equals_its_single_run():
    """A failed vehicle makes some outputs structurally constant: the batch scatters them
    (they were left as uninitialised memory, up to 1e228, before) and equals the run."""
    from formation_blocks.engine.model import compile_model

    diagram = formation_diagram(
        links="networked", trajectory="hover", network=NetworkModel(timeout=3),
        faults=[VehicleFault(6, time=1.0, mode="hover")],
    )  # fmt: skip
    model = compile_model(diagram)
    timepts, x0 = np.linspace(0, 1.4, 141), diagram.info["initial_state"]
    single = model.simulate(timepts, initial_state=x0)
    P = np.column_stack([model.param_vector(None)] * 2)
    for run in model.simulate_batch(timepts, P, initial_state=x0):
        np.testing.assert_array_equal(run.states, single.states)
        np.testing.assert_array_equal(run.outputs, single.outputs)
