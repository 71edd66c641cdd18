"""Mixed fleets under the governors, and ``formation-blocks study heterogeneous``."""

from __future__ import annotations

import json

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.analysis import InputError
from formation_blocks.analysis import study_heterogeneous as study


def _governed_climb(vehicle_params):
    run = fb.run_formation(
        correction="mpc", vehicle_params=vehicle_params, duration=3.0, warn=False,
        extra_outputs=("governor.ddxi_r[2]",),
    )  # fmt: skip
    return float(fb.signal(run.response, "governor_ddxi_r[2]").max()), run


def test_mpc_plans_at_the_weakest_vehicles_corridor():
    heavy = fb.QuadrotorParams(m=0.5)
    z_max = float(fb.acceleration_limits(heavy)[0][2])  # 0.639 m/s^2 of climb at rest
    climb, run = _governed_climb({3: {"m": 0.5}})
    assert climb <= z_max  # the plan itself keeps vehicle 3's corridor
    assert run.metrics["max_limit_violation"] <= 1e-9
    # the plan's corridor is python-control params: a call-time vehicle3.m on a model built
    # with fleet_limits=True flies as the model built with it, and the change path: the same
    # model with vehicle 3 nominal plans the nominal climb
    diagram = fb.formation_diagram(correction="mpc", fleet_limits=True,
                                   extra_outputs=("governor.ddxi_r[2]",))  # fmt: skip
    assert "vehicle3.m" in diagram.params and "vehicle3.m" not in diagram.info["fixed_params"]
    called = {}
    for m in (0.5, 0.45):
        resp = fb.run_formation(diagram=diagram, params={"vehicle3.m": m}, duration=3.0,
                                warn=False).response  # fmt: skip
        called[m] = float(fb.signal(resp, "governor_ddxi_r[2]").max())
    assert called[0.5] == pytest.approx(climb, abs=1e-9)  # 0.589 m/s^2
    assert called[0.45] > 1.5 * z_max  # 1.61
    nominal = fb.formation_diagram(correction="mpc")  # the fleet's corridor: vehicle3.m fixed
    with pytest.raises(ValueError, match=r"\['vehicle3.m'\].*fleet_limits=True"):
        fb.simulate(nominal, np.linspace(0.0, 0.1, 11), params={"vehicle3.m": 0.5},
                    initial_state=nominal.info["initial_state"])  # fmt: skip


@pytest.mark.slow  # the study end to end: three 16-s runs, figure and summary
def test_study_on_the_mixed_fleet(tmp_path):
    summary = study.run(tmp_path / "out", fleets=("mixed_types",),
                        controllers=("none", "thesis_own", "mpc"), quiet=True)  # fmt: skip
    out = tmp_path / "out"
    for name in ("summary.json", "summary.md", "heterogeneous.png"):
        assert (out / name).stat().st_size > 500, name
    rows = {r["controller"]: r for r in json.loads((out / "summary.json").read_text())["runs"]}
    assert rows["mpc"]["vehicle_types"] == ["quadrotor", "ground_robot", "quadrotor",
                                            "quadrotor", "ground_robot", "quadrotor"]  # fmt: skip
    assert rows["mpc"]["window_s"] == [0.5, 16.0]  # the command's end (6 s) plus settling
    # the QP's box corners are not vehicles once the line turns: the MPC's rows hold them
    assert rows["thesis_own"]["max_limit_violation"] > 0.05
    assert rows["mpc"]["max_limit_violation"] < 1e-6
    assert rows["none"]["max_speed_violation"] > 0.3  # robot 5 asked for 1.6 m/s, v_max 1.2
    assert rows["none"]["shape_error_max"] > 1.5 * rows["mpc"]["shape_error_max"]
    assert np.isfinite(rows["mpc"]["completion_time"])
    assert summary["settling_s"] == study.SETTLING


def test_bad_fleet_is_an_input_error(tmp_path, capsys):
    with pytest.raises(InputError, match="unknown fleet 'bus'"):
        study.fleet("bus")
    from formation_blocks.analysis.cli import main

    assert main(["study", "heterogeneous", "--out", str(tmp_path), "--fleets", "bus"]) == 2
    assert "unknown fleet ['bus']" in capsys.readouterr().err


def test_simulate_refuses_a_value_its_build_fixed():
    T = np.linspace(0.0, 0.2, 21)
    nominal = fb.formation_diagram(fleet_limits=False)
    with pytest.raises(ValueError, match=r"\['vehicle3.m'\]: this model's build read .*"
                       r"fleet_limits=True"):  # fmt: skip
        fb.simulate(nominal, T, initial_state=nominal.info["initial_state"],
                    params={"vehicle3.m": 0.5})  # fmt: skip
    own = fb.formation_diagram(fleet_limits=True)  # the change path: now the corridor reads it
    resp = fb.simulate(own, T, initial_state=own.info["initial_state"], params={"vehicle3.m": 0.5})
    assert np.isfinite(resp.outputs).all()


def _frame_response(time, xi_c, dxi_c):
    import control as ct

    xi_r = np.zeros((6, len(time)))
    ddxi_r = np.zeros_like(xi_r)
    ddxi_r[0, time < 1.0] = 1.0  # the command ends at 1 s
    labels, rows = [], []
    for name, values in (("xi_r", xi_r), ("dxi_r", np.zeros_like(xi_r)), ("ddxi_r", ddxi_r),
                         ("xi_c", xi_c), ("dxi_c", dxi_c)):  # fmt: skip
        labels += [f"{name}[{k}]" for k in range(6)]
        rows += list(values)
    return ct.TimeResponseData(time, np.array(rows), output_labels=labels, issiso=False)


def test_six_dof_completion_sees_drift_that_the_pose_check_passes():
    from formation_blocks.metrics import completion_time, six_dof_completion

    time = np.linspace(0.0, 20.0, 2001)
    xi_c, dxi_c = np.zeros((6, len(time))), np.zeros((6, len(time)))
    still = six_dof_completion(_frame_response(time, xi_c, dxi_c))
    assert still["completion_time_6dof"] == pytest.approx(1.0)
    assert still["completion_axes"] == pytest.approx([1.0] * 6)
    # beta starts to turn at 2 mrad/s at 15 s: 0.010 rad at 20 s, inside the 0.0157 rad
    # pose tolerance, but it would leave it within the drift horizon
    late = time >= 15.0
    xi_c[4, late], dxi_c[4, late] = 2e-3 * (time[late] - 15.0), 2e-3
    drifting = _frame_response(time, xi_c, dxi_c)
    assert completion_time(drifting) == pytest.approx(1.0)  # the pose check passes it
    out = six_dof_completion(drifting)
    assert np.isnan(out["completion_time_6dof"])  # 2 mrad/s > 0.0157 rad / 10 s
    assert out["final_turn_rate_error"] == pytest.approx(2e-3)
    assert out["completion_axes"][4] == pytest.approx(1.0)  # each axis alone is inside
    # a slower drift passes: 0.1 mrad/s is within the tolerance per DRIFT_HORIZON
    dxi_c[4] = 1e-4
    xi_c[4] = 1e-4 * time
    assert six_dof_completion(_frame_response(time, xi_c, dxi_c))["completion_time_6dof"] == (
        pytest.approx(1.0)
    )
    # an axis that never settles is named: gamma 0.1 rad off from 5 s on
    xi_c[5, time >= 5.0] = 0.1
    assert np.isnan(six_dof_completion(_frame_response(time, xi_c, dxi_c))["completion_axes"][5])
