"""The network study: its sweeps, and one real quick run through the sweep layer (slow)."""

import json
import tomllib

import pytest

from formation_blocks.analysis import study_network
from formation_blocks.sweeps.runner import load_sweep


def test_the_sweeps_cover_the_issue():
    specs = study_network.specs()
    assert set(specs) == {"ideal", "delay", "jitter", "period", "loss", "bursts",
                          "faults_thesis_tree", "faults_random_tree_1",
                          "faults_random_tree_2"}  # fmt: skip
    for spec in specs.values():
        assert spec["grid"]["correction.enabled"] == [True, False]  # each with and without
        load_sweep(spec)  # every part is a valid sweep
    delay = specs["delay"]["grid"]
    assert set(delay["graph"]) == {"thesis tree", "random tree 1", "random tree 2"}
    latency = [study_network.figure_x("delay", d) for d in delay["links.delay"]]
    assert latency[0] == pytest.approx(10.0) and latency[-1] == pytest.approx(100.0)
    assert max(specs["loss"]["grid"]["links.loss"]) == 0.5
    assert specs["period"]["grid"]["links.send_every"] == list(study_network.PERIODS)
    assert all("uniform" in v for v in specs["jitter"]["grid"]["links.delay"])
    faults = specs["faults_thesis_tree"]["grid"]["fault"]
    assert any("cut vertex" in s for s in faults) and any("fall" in s for s in faults)
    kinds = {f["kind"] for case in faults.values() for f in case.get("faults", [])}
    assert kinds == {"link", "random_links", "vehicle"}
    # the thesis tree: vehicle 1 holds the VL link, 5 is the leaf farthest from it
    assert faults["leaf 5 hover"]["faults"][0]["vehicle"] == 5
    assert faults["VL link lost at 6 s"]["faults"][0]["edge"] == [0, 1]


def test_a_part_written_as_a_sweep_file_is_the_same_sweep(tmp_path):
    """The parts are ordinary sweeps: the fault part as TOML text loads to the same spec."""
    from formation_blocks.sweeps.plan import _toml_value

    spec = study_network.specs(quick=True)["faults_thesis_tree"]
    lines = [f'name = "{spec["name"]}"', "[base.run]", 'name = "network"', "duration = 12.0",
             "[base.links]", 'mode = "networked"', "[fixed]"]  # fmt: skip
    lines += [f'"{k}" = {_toml_value(v)}' for k, v in spec["fixed"].items()]
    lines += ["[grid]", '"correction.enabled" = [true, false]', "[grid.fault]"]
    lines += [f'"{k}" = {_toml_value(v)}' for k, v in spec["grid"]["fault"].items()]
    path = tmp_path / "faults.toml"
    path.write_text("\n".join(lines) + "\n")
    tomllib.loads(path.read_text())
    from_file, from_dict = load_sweep(path), load_sweep(spec)
    assert {a.name: a for a in from_file.axes} == {a.name: a for a in from_dict.axes}
    assert from_file.fixed == from_dict.fixed
    assert len(from_file) == len(from_dict)


@pytest.mark.slow
def test_quick_study_runs_through_the_sweep_layer(tmp_path):
    out = tmp_path / "net"
    # each part's own sweep figures and summary are run_sweep's (tests/test_sweep.py)
    result = study_network.run(out, quick=True, workers=1, figures=False)
    for name in study_network.PRODUCTS:
        assert (out / name).stat().st_size > 1000, name
    for part in study_network.specs(quick=True):
        assert (out / part / "results.zarr").is_dir()
    text = (out / "summary.md").read_text()
    assert "## Verdict" in text and "no finite margin" in text
    rows = result["rows"]
    assert len(rows) == sum(len(load_sweep(s)) for s in study_network.specs(quick=True).values())
    ideal_off = next(r for r in rows if r["part"] == "ideal" and not r["correction"])
    assert ideal_off["J_total"] == pytest.approx(338.7, abs=0.05)  # the thesis number
    assert ideal_off["J_xi"] == 0.0  # ideal links: no lag behind xi_c
    # the network's cost: the lag behind xi_c grows with the latency
    d0, d4 = (
        study_network.find_row(rows, "thesis tree", False, "delay", x=x) for x in (10.0, 50.0)
    )
    assert d4["J_xi"] > 2 * d0["J_xi"] > 0
    # a lost VL link cuts every vehicle off the leader, for the rest of the run
    lost = next(r for r in rows if r["label"] == "VL link lost at 6 s" and r["correction"])
    assert lost["unreachable_s"] == pytest.approx([6.0] * 6)
    leaf = next(r for r in rows if r["label"].startswith("leaf") and r["correction"])
    assert leaf["failed"] == [5]
    stored = json.loads((out / "findings.json").read_text())
    assert stored["findings"]["network_runs"]["diverged"] == 0


def test_registered_as_formation_blocks_study_network(capsys):
    from formation_blocks.analysis import cli

    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["study", "network", "--help"])
    help_text = capsys.readouterr().out
    assert "--resume" in help_text and "--scheduler" in help_text and "--quick" in help_text
    assert cli.main(["study", "network", "--out", "x", "--workers", "0"]) == 2
