"""The network study: its grid, and one real quick run (slow)."""

import json

import pytest

from formation_blocks.analysis import study_network


def test_the_grid_covers_the_issue():
    runs = study_network.cases()
    sweeps = {r["sweep"] for r in runs}
    assert sweeps == {"delay", "loss", "loss_ge", "link_faults", "vehicle_faults"}
    latency = sorted({r["x"] for r in runs if r["sweep"] == "delay"})
    assert latency[0] == 0.0 and latency[-1] == pytest.approx(100.0)  # 0 (ideal) .. 100 ms
    assert max(r["x"] for r in runs if r["sweep"] == "loss") == 50.0
    assert {r["correction"] for r in runs} == {True, False}
    assert {r["graph"] for r in runs} == {"thesis tree", "random tree 1", "random tree 2"}
    labels = {r["label"] for r in runs if r["sweep"] == "vehicle_faults"}
    assert any("cut vertex" in s for s in labels) and any("fall" in s for s in labels)


@pytest.mark.slow
def test_quick_study_writes_figures_and_a_summary_with_numbers(tmp_path):
    out = tmp_path / "net"
    summary = study_network.run(out, quick=True, workers=1)
    for name in ("fig_delay.png", "fig_loss.png", "fig_link_faults.png",
                 "fig_vehicle_faults.png", "fig_delay_margin.png", "runs.csv", "summary.md"):  # fmt: skip
        assert (out / name).stat().st_size > 1000 or name == "runs.csv"
    text = (out / "summary.md").read_text()
    assert "## Verdict" in text and "no finite margin" in text
    stored = json.loads((out / "summary.json").read_text())
    assert len(stored["runs"]) == len(summary["runs"]) == len(study_network.cases(quick=True))
    ideal_off = next(r for r in stored["runs"] if r["label"] == "ideal" and not r["correction"])
    assert ideal_off["J_total"] == pytest.approx(338.7, abs=0.05)  # the thesis number


def test_registered_as_formation_blocks_study_network(capsys):
    from formation_blocks.analysis import cli

    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["study", "network", "--help"])
    assert "--replot" in capsys.readouterr().out
    assert cli.main(["study", "network", "--out", "x", "--workers", "0"]) == 2
