"""Heterogeneous fleets: per-vehicle constants and gains by name (``vehicle3.m``).

A vehicle's own value reaches that vehicle only, by every path: a vehicle
built differently (``vehicle_factory``, ``vehicle_params``), call-time
``params``, a sweep's batch column and a scenario's ``[vehicle.3]`` table give
the same run; the fleet-wide ``m`` still sets every vehicle.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.params import QuadrotorParams, VehicleGains
from formation_blocks.blocks.vehicle import acceleration_limits
from formation_blocks.core.diagram import scoped_names
from formation_blocks.run import RunPlan, execute
from formation_blocks.scenario.model import Scenario, ScenarioError

DURATION = 3.0  # long enough that a heavier vehicle lags visibly (J from 0.5 s)


def _heavy3(i, name):
    return fb.closed_loop_vehicle(QuadrotorParams(m=0.5) if i == 3 else None, name=name)


@pytest.fixture(scope="module")
def homogeneous():
    return fb.run_formation(correction=False, duration=DURATION)


@pytest.fixture(scope="module")
def built_heavy():
    return fb.run_formation(correction=False, duration=DURATION, vehicle_factory=_heavy3)


def test_the_naming_rule():
    assert scoped_names("m", "vehicle3") == ("vehicle3.m", "m")
    assert scoped_names("vehicle3.m", "reference_controller") == ("vehicle3.m", "m")


def test_a_vehicle_built_heavier_is_honoured_not_merged_away(homogeneous, built_heavy):
    d = built_heavy.diagram
    assert d.params["m"] == 0.45 and d.params["vehicle3.m"] == 0.5
    assert d.info["vehicle_params"] == {3: {"m": 0.5}}
    r_h, r_b = homogeneous.response, built_heavy.response
    z3 = r_b.output_labels.index("r3[2]")
    z2 = r_b.output_labels.index("r2[2]")
    assert np.max(np.abs(r_b.outputs[z3] - r_h.outputs[z3])) > 1e-3  # vehicle 3 changed
    np.testing.assert_allclose(r_b.outputs[z2], r_h.outputs[z2], atol=1e-9)  # vehicle 2 not
    assert built_heavy.metrics["J_total"] > homogeneous.metrics["J_total"] + 1.0


@pytest.mark.parametrize("correction", [False, True])
def test_call_time_param_equals_the_fleet_built_that_way(correction):
    built = fb.run_formation(correction=correction, duration=DURATION, vehicle_factory=_heavy3)
    called = fb.run_formation(correction=correction, duration=DURATION,
                              params={"vehicle3.m": 0.5})  # fmt: skip
    assert built.diagram.info["fleet_limits"] and called.diagram.info["fleet_limits"]
    np.testing.assert_array_equal(called.response.outputs, built.response.outputs)


def test_fleet_wide_m_sets_every_vehicle_and_the_scoped_name_wins(homogeneous):
    all_heavy = fb.run_formation(correction=False, duration=DURATION, params={"m": 0.5})
    d = fb.formation_diagram(correction=False, fleet_limits=True)
    both = fb.run_formation(diagram=d, duration=DURATION, params={"m": 0.5, "vehicle3.m": 0.45})
    heavy_but_3 = fb.run_formation(
        diagram=d, duration=DURATION, params={f"vehicle{i}.m": 0.5 for i in (1, 2, 4, 5, 6)}
    )
    assert all_heavy.metrics["J_total"] > homogeneous.metrics["J_total"] + 1.0
    np.testing.assert_array_equal(both.response.outputs, heavy_but_3.response.outputs)


def test_gains_per_vehicle_by_name():
    built = fb.run_formation(correction=False, duration=DURATION,
                             vehicle_params={5: {"k1x": 0.8}})  # fmt: skip
    called = fb.run_formation(correction=False, duration=DURATION, params={"vehicle5.k1x": 0.8})
    np.testing.assert_array_equal(built.response.outputs, called.response.outputs)
    assert built.diagram.params["vehicle5.k1x"] == 0.8 and not built.diagram.info["fleet_limits"]


def test_python_control_own_path_resolves_the_scoped_names():
    """ct's own dynamics (no compiled model) see vehicle3.m exactly as the engine does."""
    sys = fb.formation_system(correction=False, fleet_limits=True)
    model = fb.engine.compile_model(sys) if hasattr(fb, "engine") else None
    x = sys.initial_state.copy()
    rng = np.random.default_rng(3)
    x += 0.01 * rng.standard_normal(x.size)
    u = np.zeros(sys.ninputs)
    params = {"vehicle3.m": 0.5, "k1z": 90.0}
    ours = sys.dynamics(0.3, x, u, params)
    assert model is not None
    np.testing.assert_allclose(model.rhs(0.3, x, u, params), ours, rtol=1e-12, atol=1e-12)
    plain = sys.dynamics(0.3, x, u, {"k1z": 90.0})
    k = sys.state_labels.index("vehicle3_quadrotor_zdot")
    assert abs(ours[k] - plain[k]) > 1e-6  # the heavier vehicle accelerates differently
    assert isinstance(sys, ct.InterconnectedSystem)


def test_blocks_of_one_vehicle_that_disagree_are_refused():
    def mismatch(i, name):
        veh = fb.closed_loop_vehicle(name=name)
        if i == 2:
            veh.syslist[0].params["m"] = 0.6  # the plant heavier than its controller thinks
        return veh

    with pytest.raises(ValueError, match=r"vehicle2: its blocks disagree on param 'm'"):
        fb.formation_diagram(vehicle_factory=mismatch)


def test_bad_vehicle_params_are_refused():
    with pytest.raises(ValueError, match=r"vehicle_params: key 7 must be a vehicle number 1..6"):
        fb.formation_diagram(vehicle_params={7: {"m": 0.5}})
    with pytest.raises(ValueError, match=r"\['mass'\] are not fields"):
        fb.formation_diagram(vehicle_params={3: {"mass": 0.5}})
    with pytest.raises(ValueError, match=r"vehicle_params\[3\]: .*hover thrust"):
        fb.formation_diagram(vehicle_params={3: {"m": 0.6}})
    with pytest.raises(ValueError, match="not both"):
        fb.formation_diagram(vehicle_params={3: {"m": 0.5}}, vehicle_factory=_heavy3)
    with pytest.raises(ValueError, match=r"vehicle3\.mass.*did you mean 'vehicle3\.m'"):
        fb.simulate(fb.formation_diagram(correction=False), np.linspace(0, 0.1, 11),
                    params={"vehicle3.mass": 0.5})  # fmt: skip


def test_a_vehicle_limit_on_a_model_reading_the_fleet_limits_is_refused():
    d = fb.formation_diagram(correction=False)
    assert not d.info["fleet_limits"]
    with pytest.raises(ValueError, match=r"fleet_limits=True"):
        fb.run_formation(diagram=d, duration=0.6, params={"vehicle3.m": 0.5})
    fb.run_formation(diagram=d, duration=0.6, params={"vehicle3.k1x": 1.0})  # gains: fine


def test_thesis_qp_keeps_the_weakest_corridor_and_per_vehicle_each_own():
    weak = {"ft_max": 5.0}  # vehicle 4 climbs less: a_z,max = 5.0/0.45 - 9.81
    run = fb.run_formation(duration=1.0, vehicle_params={4: weak})
    y = run.response
    a_pos = np.asarray(y.outputs[y.output_labels.index("a_pos1[2]")])
    expected = acceleration_limits(replace(QuadrotorParams(), **weak))[0][2]
    strong = acceleration_limits(QuadrotorParams())[0][2]
    assert expected < strong
    assert np.max(a_pos) <= expected + 1e-9  # never the stronger vehicles' corridor
    homogeneous = fb.run_formation(duration=1.0)
    assert run.metrics["J_total"] != homogeneous.metrics["J_total"]
    blocks = fb.formation_diagram(correction="per_vehicle", vehicle_params={4: weak})
    ctrl = blocks.block("reference_controller")
    assert ctrl.params["vehicle4.ft_max"] == 5.0 and ctrl.params["vehicle1.ft_max"] == 5.2245


def test_a_sweep_column_over_vehicle3_m_equals_separate_runs():
    values = [0.45, 0.48, 0.5]
    build = {"correction": True}
    plans = [
        RunPlan(build=build, params={"vehicle3.m": v}, duration=1.5, structure="fleet")
        for v in values
    ]
    batch = execute(plans, warn=False)
    for v, run in zip(values, batch, strict=True):
        assert not isinstance(run, BaseException), run
        alone = fb.run_formation(duration=1.5, params={"vehicle3.m": v}, warn=False)
        np.testing.assert_allclose(run.response.outputs, alone.response.outputs, atol=1e-12)
    assert len({round(r.metrics["J_total"], 9) for r in batch}) == 3


SCENARIO = """
[run]
duration = 1.5
[correction]
enabled = false
[vehicle.3]
m = 0.5
[gains.5]
k1x = 0.8
"""


def test_scenario_per_vehicle_tables():
    s = Scenario.from_dict(tomllib.loads(SCENARIO))
    assert s.vehicles == ((3, (("m", 0.5),)), (5, (("k1x", 0.8),)))
    assert Scenario.from_dict(s.to_dict()) == s
    plan = s.run_plan()
    assert plan.params["vehicle3.m"] == 0.5 and plan.params["vehicle5.k1x"] == 0.8
    built = fb.run_formation(correction=False, duration=1.5,
                             vehicle_params={3: {"m": 0.5}, 5: {"k1x": 0.8}})  # fmt: skip
    for run in (s.run(), execute([plan])[0]):
        np.testing.assert_allclose(run.response.outputs, built.response.outputs, atol=1e-12)


@pytest.mark.parametrize(
    "text, key",
    [
        ("[vehicle.9]\nm = 0.5", "vehicle.9"),
        ("[vehicle.3]\nmass = 0.5", "vehicle.3.mass"),
        ("[vehicle.3]\nm = 0.6", "vehicle.3.ft_max"),
        ("[gains.3]\nk1x = -1.0", "gains.3.k1x"),
        ('[gains.3]\nk1x = "a"', "gains.3.k1x"),
    ],
)
def test_bad_per_vehicle_tables_name_the_key(text, key):
    with pytest.raises(ScenarioError) as err:
        Scenario.from_dict(tomllib.loads(text))
    assert err.value.key == key


def test_sweep_key_reaches_the_vehicle_table():
    from formation_blocks.sweeps.plan import build_scenario

    s = build_scenario(Scenario().to_dict(), {"vehicle.3.m": 0.5, "gains.2.k1x": 1.0})
    assert s.vehicle_params() == {2: {"k1x": 1.0}, 3: {"m": 0.5}}
    assert s.gains == VehicleGains() and s.vehicle == QuadrotorParams()


def test_a_governor_without_fleet_keyword_is_refused_for_a_mixed_fleet():
    from formation_blocks.blocks.governors import GovernorKind, register_governor
    from formation_blocks.blocks.governors.registry import GOVERNOR_KINDS
    from formation_blocks.blocks.reference import reference_controller

    def build(vehicle, controller, settings, limits_velocity, solver, shape, trajectory):
        return [reference_controller(vehicle, controller)], None, []

    register_governor(GovernorKind("fleetless", build))
    try:
        fb.formation_diagram(correction="fleetless")  # a homogeneous fleet: fine
        with pytest.raises(ValueError, match=r"'fleetless' does not take each vehicle's limits"):
            fb.formation_diagram(correction="fleetless", vehicle_params={2: {"ft_max": 5.0}})
    finally:
        GOVERNOR_KINDS.pop("fleetless")


@pytest.mark.parametrize("enabled", [False, True])
def test_a_sweep_file_over_vehicle_3_m_equals_separate_runs(tmp_path, enabled):
    pytest.importorskip("xarray")
    from formation_blocks.sweeps.runner import sweep

    values = [0.45, 0.5]
    spec = {"name": "fleet", "base": "thesis", "chunk_size": 2,
            "fixed": {"run.duration": 1.0, "correction.enabled": enabled},
            "grid": {"vehicle.3.m": values}}  # fmt: skip
    ds = sweep(spec, tmp_path / "out", workers=1).load()
    for v, J, worst in zip(values, ds["J_total"].values, ds["max_limit_violation"].values,
                           strict=True):  # fmt: skip
        alone = fb.run_formation(correction=enabled, duration=1.0, params={"vehicle3.m": v},
                                 warn=False).metrics  # fmt: skip
        assert J == alone["J_total"] and worst == alone["max_limit_violation"]
    assert ds["J_total"].values[0] != ds["J_total"].values[1]
