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
        reference="mpc", vehicle_params=vehicle_params, duration=3.0, warn=False,
        extra_outputs=("governor.ddxi_r[2]",),
    )  # fmt: skip
    return float(fb.signal(run.response, "governor_ddxi_r[2]").max()), run


def test_mpc_plans_at_the_weakest_vehicles_corridor():
    heavy = fb.QuadrotorParams(m=0.5)
    z_max = float(fb.acceleration_limits(heavy)[0][2])  # 0.639 m/s^2 of climb at rest
    climb, run = _governed_climb({3: {"m": 0.5}})
    assert climb <= z_max  # the plan itself keeps vehicle 3's corridor
    assert run.metrics["max_limit_violation"] <= 1e-9
    # the change path: the same fleet with vehicle 3 nominal plans the nominal climb
    nominal, _ = _governed_climb({3: {"m": 0.45}})
    assert nominal > 1.5 * z_max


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
