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
    for name in ("summary.json", "summary.md", "pareto.png", "thesis_20s_reference.png"):
        assert (out / name).stat().st_size > 1000, name
    saved = json.loads((out / "summary.json").read_text())
    assert {r["governor"] for r in saved["runs"]} == set(study.GOVERNOR_KINDS) | set(
        study.VARIANTS
    )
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
