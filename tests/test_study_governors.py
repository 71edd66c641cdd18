"""End to end: ``formation-blocks study governors``."""

from __future__ import annotations

import json

import pytest

from formation_blocks.analysis import InputError
from formation_blocks.analysis import study_governors as study


@pytest.mark.slow
def test_study_on_the_thesis_run_writes_products_and_checks_the_goal(tmp_path):
    summary = study.run(tmp_path / "out", manoeuvres=("thesis_20s",), quiet=True)
    out = tmp_path / "out"
    for name in (
        "summary.json",
        "summary.md",
        "pareto.png",
        "thesis_20s_reference.png",
        "versus_none.png",
    ):
        assert (out / name).stat().st_size > 1000, name
    saved = json.loads((out / "summary.json").read_text())
    assert {r["governor"] for r in saved["runs"]} == set(study.GOVERNOR_KINDS) | set(
        study.VARIANTS
    ) | {study.BASELINE}
    assert all(r["window_s"] == [0.5, 20.0] for r in saved["runs"])  # command end + settling
    blind = next(r for r in saved["runs"] if r["governor"] == "mpc_no_preview")
    assert blind["J_ref"] > next(r for r in saved["runs"] if r["governor"] == "mpc")["J_ref"]
    goal = summary["goal"]
    assert not goal["thesis"]["completes_by_16s"]  # the thesis controller never turns in time
    assert goal["mpc"]["completes_by_16s"] and goal["mpc"]["within_limits"]
    assert goal["mpc"]["J_total_12s_at_most_100"]
    thesis = next(r for r in saved["runs"] if r["governor"] == "thesis")
    assert thesis["J_total_12s"] == pytest.approx(79.65, abs=0.01)
    assert thesis["completion_time"] is None  # NaN written as null
    mpc = next(r for r in saved["runs"] if r["governor"] == "mpc")
    assert mpc["mpc_failures"] == 0 and mpc["mpc_solves"] == 200
    assert mpc["mpc_solve_ms_mean"] > 0
    assert "Goal on the thesis run" in (out / "summary.md").read_text()


def test_bad_manoeuvre_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="unknown manoeuvre 'loop'"):
        study.manoeuvre("loop")
    with pytest.raises(InputError, match="needs the thesis_20s"):
        study.run(tmp_path, manoeuvres=("circle_12",))


def test_wired_as_formation_blocks_study_governors(tmp_path, capsys):
    from formation_blocks.analysis.cli import main

    assert main(["study", "--help"]) == 0
    assert "governors" in capsys.readouterr().out
    assert main(["study", "governors", "--out", str(tmp_path), "--manoeuvres", "loop"]) == 2
    assert "unknown ['loop']" in capsys.readouterr().err


def _row(governor, manoeuvre, J_cmd, shape, done, rotation, violation=0.0):
    return {"governor": governor, "manoeuvre": manoeuvre, "J_cmd": J_cmd, "J_ref": 0.0,
            "shape_error_max": shape, "shape_error_mean": shape / 2, "completion_time": done,
            "uncommanded_rotation_max": rotation, "uncommanded_rotation_final": rotation / 2,
            "max_limit_violation": violation}  # fmt: skip


def test_the_verdicts_follow_the_numbers():
    nan = float("nan")
    rows = [
        _row("none", "circle_yaw", 100.0, 4.0, 10.0, 0.0, violation=56.0),
        _row("thesis", "circle_yaw", 180.0, 4.3, nan, 2.6),
        _row("per_vehicle", "circle_yaw", 150.0, 0.07, nan, 0.0),
        _row("mpc", "circle_yaw", 170.0, 0.06, 15.0, 0.02),
    ]
    held = study.stability(rows)
    assert held["thesis"]["verdict"] == "refuted" and not held["thesis"]["claims"]
    assert held["per_vehicle"]["verdict"] == "holds"
    assert held["mpc"]["verdict"] == "refuted" and held["mpc"]["worst_rad"] == 0.02
    assert held["mpc"]["claims"] and held["per_vehicle"]["claims"]
    versus = study.against_no_correction(rows)
    assert versus["lower_J_cmd"] == []
    assert [g for _, g, _ in versus["lower_shape_error"]] == ["per_vehicle", "mpc"]
    assert versus["cases"]["circle_yaw"]["governors"]["mpc"]["completion_delay_s"] == 5.0
    answer = " ".join(study._answer(versus))
    assert "No governor lowers J against the commanded frame" in answer
    assert "mpc +5.00 s (15.00 s)" in answer
    # the change path: a governor below no correction on J_cmd is named, with its ratio
    rows[2]["J_cmd"] = 90.0
    versus = study.against_no_correction(rows)
    assert versus["lower_J_cmd"] == [["circle_yaw", "per_vehicle", 0.9]]
    assert "per_vehicle on circle_yaw (x0.900)" in " ".join(study._answer(versus))


def test_a_run_that_fails_is_reported_and_the_study_goes_on(tmp_path, monkeypatch):
    import formation_blocks as fb

    real = study.run_one

    def run_one(kind, name):  # the one-step governor diverges; thesis and none fly
        if kind == "anti_windup":
            raise fb.SimulationError("formation: the simulation diverged at t = 9.58 s\nmore")
        return real(kind, name)

    monkeypatch.setattr(study, "run_one", run_one)
    summary = study.run(tmp_path / "out", manoeuvres=("thesis_20s",),
                        governors=("thesis", "anti_windup"), quiet=True)  # fmt: skip
    failed = [r for r in summary["runs"] if "failed" in r]
    assert [(r["governor"], r["failed"]) for r in failed] == [
        ("anti_windup", "formation: the simulation diverged at t = 9.58 s")
    ]
    assert summary["stability"]["anti_windup"]["verdict"] == "failed"
    assert summary["stability"]["thesis"]["verdict"] == "holds"  # the line: no tilt
    assert (
        "anti_windup" not in summary["against_no_correction"]["cases"]["thesis_20s"]["governors"]
    )
    assert any("anti_windup failed" in line for line in summary["answer"])
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "## Runs that failed" in text and "diverged at t = 9.58 s" in text
