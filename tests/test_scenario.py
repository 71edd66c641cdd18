"""Scenario files (formation_blocks.scenario.model) and `formation-blocks simulate`."""

import json
import re
import shutil
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import formation_blocks.scenario.model as scenario_module
from formation_blocks.analysis import simulate
from formation_blocks.blocks.graph import THESIS_TREE
from formation_blocks.blocks.shapes import line
from formation_blocks.blocks.trajectory import THESIS_TRAJECTORY, TRAJECTORY_PRESETS
from formation_blocks.run import run_formation
from formation_blocks.scenario.model import (
    SCENARIO_DIR,
    TABLES,
    Scenario,
    ScenarioError,
    list_scenarios,
    load_scenario,
    scenario_path,
)

SHIPPED = list_scenarios()
DOCS = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"


# --------------------------------------------------------------------------- shipped files


def test_the_examples_are_shipped():
    assert {
        "thesis",
        "no_correction",
        "circle_networked",
        "random_graph_grid",
        "slow_trajectory",
    } <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_loads_and_round_trips(name):
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.run_settings.description, "each example says what it is for"
    again = Scenario.from_dict(scenario.to_dict())
    assert again == scenario
    assert again.to_dict() == scenario.to_dict()
    assert scenario.shape.shape == (scenario.n, 3)
    assert scenario.communication_graph.n == scenario.n


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_runs_briefly(name):
    scenario = load_scenario(name).with_run(duration=1.0)
    metrics = scenario.run().metrics
    assert np.isfinite(metrics["J_total"]) and metrics["J_total"] > 0
    assert len(metrics["J_r"]) == scenario.n


def test_thesis_scenario_is_the_default_run():
    scenario = load_scenario("thesis")
    assert scenario.with_run(name="scenario", description="") == Scenario()
    kwargs = scenario.formation_kwargs()
    assert kwargs["graph"] is THESIS_TREE
    assert kwargs["trajectory"] is THESIS_TRAJECTORY
    np.testing.assert_array_equal(kwargs["shape"], line(6))
    assert kwargs["correction"] == "thesis" and kwargs["links"] == "ideal"


def test_thesis_scenario_gives_the_numbers_of_run_formation():
    from_file = load_scenario("thesis").run(warn=False).metrics
    direct = run_formation(correction=True, warn=False).metrics
    assert from_file["J_total"] == pytest.approx(direct["J_total"], rel=1e-9)
    np.testing.assert_allclose(from_file["J_r"], direct["J_r"], rtol=1e-9)
    assert from_file["max_position_error"] == pytest.approx(direct["max_position_error"])


def test_no_correction_scenario_gives_the_uncorrected_run():
    from_file = load_scenario("no_correction").run(warn=False).metrics
    direct = run_formation(correction=False, warn=False).metrics
    assert from_file["J_total"] == pytest.approx(direct["J_total"], rel=1e-9)


def test_slow_trajectory_segments_are_the_slow_preset():
    times = np.linspace(0.0, 12.0, 241)
    table = load_scenario("slow_trajectory").reference_trajectory.evaluate(times)
    preset = TRAJECTORY_PRESETS["climb_and_turn_slow"].evaluate(times)
    for got, want in zip(table, preset, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_random_graph_grid_is_reproducible():
    a, b = load_scenario("random_graph_grid"), load_scenario("random_graph_grid")
    assert a.n == 12
    assert a.communication_graph.edges == b.communication_graph.edges
    assert a.communication_graph.is_tree()
    assert a.communication_graph.leaders == [1, 12]


def test_bare_names_resolve_to_shipped_files(tmp_path, monkeypatch):
    assert scenario_path("thesis") == SCENARIO_DIR / "thesis.toml"
    assert scenario_path("thesis.toml") == SCENARIO_DIR / "thesis.toml"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "thesis.toml").write_text('[run]\nname = "mine"\n')
    assert load_scenario("thesis.toml").name == "mine"  # a local file wins
    with pytest.raises(ScenarioError, match="no shipped scenario.*shipped: .*thesis"):
        load_scenario("no_such_scenario")


def test_an_empty_file_is_the_thesis_run(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("")
    scenario = load_scenario(path)
    assert scenario.name == "empty"
    assert scenario.with_run(name="scenario") == Scenario()


# --------------------------------------------------------------------------- documentation


def test_the_key_reference_is_generated_from_the_schema():
    """docs/scenarios.md carries the reference that key_reference() makes (one source)."""
    docs = DOCS.read_text(encoding="utf-8")
    assert docs == scenario_module.docs_with_reference(docs), (
        "docs/scenarios.md is out of date: run python -m formation_blocks.scenario --docs"
    )
    for table, keys in TABLES.items():
        assert f"`[{table}]`" in docs, table
        for key in keys:
            assert f"| `{key}` |" in docs, f"docs/scenarios.md does not document {table}.{key}"
    for key in ("component", "start", "end", "value"):
        assert f"| `{key}` |" in docs


def test_documented_error_messages_are_real():
    """The examples in docs/scenarios.md are what the loader says."""
    docs = DOCS.read_text(encoding="utf-8")
    shown = re.findall(r"^formation-blocks simulate: error: my\.toml: (.*)$", docs, re.M)
    assert len(shown) >= 6
    cases = [
        {"graph": {"sed": 3}},
        {"formation": {"n": "six"}},
        {"graph": {"kind": "erdos_renyi", "p": 1.5}, "formation": {"n": 6}},
        {"formation": {"radius": 3.0}},
        {"formation": {"n": 12}},
        {"vehicle": {"ft_max": 4.0}},
    ]
    for data, text in zip(cases, shown, strict=False):
        with pytest.raises(ScenarioError) as info:
            Scenario.from_dict(data, source="my.toml")
        assert str(info.value) == "my.toml: " + text


# --------------------------------------------------------------------------- errors

ERRORS = [
    # unknown keys, at every level
    ({"runn": {}}, "runn", "unknown table; known tables: run, formation"),
    ({"duration": 12.0}, "duration", "unknown key; known tables"),
    ({"run": {"durration": 1.0}}, "run.durration", "known keys: duration, output_step"),
    ({"formation": {"radious": 1.0}}, "formation.radious", "known keys: n, shape"),
    ({"graph": {"sed": 3}}, "graph.sed", "known keys: kind, seed, p, edges, vl_links"),
    ({"links": {"moed": "ideal"}}, "links.moed", "known keys: mode, sample_period, kappa"),
    ({"trajectory": {"presett": "thesis"}}, "trajectory.presett", "known keys: preset"),
    ({"vehicle": {"mass": 1.0}}, "vehicle.mass", "known keys: m, g, k_aer_x"),
    ({"gains": {"kp": 1.0}}, "gains.kp", "known keys: k1z"),
    ({"correction": {"h7": 1.0}}, "correction.h7", "known keys: enabled, limits_velocity"),
    (
        {"trajectory": {"segments": [{"component": "z", "start": 0, "end": 2, "valu": 1}]}},
        "trajectory.segments[1].valu",
        "known keys: component, start, end, value",
    ),
    # wrong types
    ({"run": 5}, "run", "expected a table"),
    ({"formation": {"n": "six"}}, "formation.n", "expected an integer, got 'six'"),
    ({"formation": {"n": 6.0}}, "formation.n", "expected an integer, got 6.0"),
    ({"run": {"duration": "12"}}, "run.duration", "expected a number in s, got '12'"),
    ({"correction": {"enabled": "yes"}}, "correction.enabled", "expected true or false"),
    ({"vehicle": {"m": "heavy"}}, "vehicle.m", "expected a number, got 'heavy'"),
    ({"gains": {"k1z": True}}, "gains.k1z", "expected a number, got true"),
    ({"graph": {"vl_links": ["1"]}}, "graph.vl_links", "expected an integer, got '1'"),
    ({"formation": {"shape": 3}}, "formation.shape", "expected a string"),
    (
        {"formation": {"shape": "explicit", "positions": [[0, 0, 0], [0, "a", 0]]}},
        "formation.positions[2]",
        "expected a number in m, got 'a'",
    ),
    (
        {"formation": {"shape": "explicit", "positions": [[0, 0, 0], [1, 2, 3, 4]]}},
        "formation.positions[2]",
        "expected [x, y, z]",
    ),
    ({"graph": {"kind": "edges", "edges": [[1, 2, 3, 4]]}}, "graph.edges[1]", "[i, j]"),
    ({"trajectory": {"segments": ["z"]}}, "trajectory.segments[1]", "expected a table"),
    # unknown choices
    ({"formation": {"shape": "star"}}, "formation.shape", 'choose one of "line", "circle"'),
    ({"graph": {"kind": "ring"}}, "graph.kind", "choose one of"),
    ({"links": {"mode": "radio"}}, "links.mode", 'choose one of "ideal", "networked"'),
    ({"trajectory": {"preset": "fast"}}, "trajectory.preset", '"climb_and_turn_slow"'),
    ({"correction": {"solver": "cplex"}}, "correction.solver", '"daqp"'),
    ({"correction": {"limits_velocity": "max"}}, "correction.limits_velocity", '"point"'),
    (
        {"trajectory": {"segments": [{"component": "w", "start": 0, "end": 1, "value": 1}]}},
        "trajectory.segments[1].component",
        '"alpha"',
    ),
    # out of range
    ({"run": {"duration": -1.0}}, "run.duration", "must be positive, got -1"),
    ({"run": {"duration": float("nan")}}, "run.duration", "must be finite"),
    ({"run": {"output_step": 0.0}}, "run.output_step", "must be positive"),
    ({"run": {"duration": 12.005}}, "run.duration", "not a whole number of output steps"),
    ({"run": {"duration": 1.0, "output_step": 2.0}}, "run.output_step", "longer than"),
    ({"formation": {"n": 0}}, "formation.n", "must be at least 1, got 0"),
    ({"formation": {"s_min": 1.0, "s_max": -1.0}}, "formation.s_max", "greater than"),
    ({"formation": {"shape": "circle", "radius": -2.0}}, "formation.radius", "positive"),
    ({"formation": {"shape": "grid", "spacing": 0}}, "formation.spacing", "positive"),
    ({"formation": {"shape": "grid", "columns": 0}}, "formation.columns", "at least 1"),
    ({"formation": {"shape": "grid", "columns": 7}}, "formation.columns", "from 1 to n = 6"),
    (
        {"graph": {"kind": "erdos_renyi", "p": 0.0}, "formation": {"n": 6}},
        "graph.p",
        "must lie in (0, 1], got 0",
    ),
    (
        {"graph": {"kind": "erdos_renyi", "p": 1.5}, "formation": {"n": 6}},
        "graph.p",
        "must lie in (0, 1], got 1.5",
    ),
    (
        {"graph": {"kind": "erdos_renyi", "seed": -1}, "formation": {"n": 6}},
        "graph.seed",
        "at least 0",
    ),
    ({"graph": {"vl_links": []}}, "graph.vl_links", "is empty"),
    ({"graph": {"vl_links": [1, 1]}}, "graph.vl_links", "lists vehicle 1 twice"),
    ({"links": {"kappa": 0}}, "links.kappa", "must be positive"),
    (
        {"links": {"mode": "networked", "sample_period": -0.01}},
        "links.sample_period",
        "must be positive",
    ),
    ({"vehicle": {"m": -1.0}}, "vehicle.m", "-1.0 must be positive"),
    ({"vehicle": {"ft_max": 4.0}}, "vehicle.ft_max", "must exceed the hover thrust"),
    ({"vehicle": {"theta_max": 2.0}}, "vehicle.theta_max", "between 0 and pi/2"),
    ({"gains": {"k1z": 0}}, "gains.k1z", "must be positive"),
    ({"gains": {"k2z": -1}}, "gains.k2z", "cannot be negative"),
    ({"correction": {"h1": -1.0}}, "correction.h1", "must be positive"),
    ({"correction": {"kp": 0.0}}, "correction.kp", "must be positive"),
    (
        {"trajectory": {"segments": [{"component": "z", "start": 2, "end": 1, "value": 1}]}},
        "trajectory.segments[1].end",
        "must be after start",
    ),
    (
        {"trajectory": {"segments": [{"component": "z", "start": -1, "end": 1, "value": 1}]}},
        "trajectory.segments[1].start",
        "must not be negative",
    ),
    # a key that belongs to another choice
    ({"formation": {"radius": 3.0}}, "formation.radius", 'only used with shape = "circle"'),
    ({"formation": {"positions": [[0, 0, 0]]}}, "formation.positions", '"explicit"'),
    ({"graph": {"seed": 3}}, "graph.seed", 'only used with kind = "erdos_renyi"'),
    ({"graph": {"edges": [[1, 2]]}}, "graph.edges", '"edges"'),
    ({"links": {"sample_period": 0.01}}, "links.sample_period", '"networked"'),
    ({"formation": {"shape": "explicit"}}, "formation.positions", "required"),
    ({"graph": {"kind": "edges"}}, "graph.edges", "required"),
    ({"graph": {"kind": "erdos_renyi"}}, "formation.n", "required"),
    (
        {"trajectory": {"preset": "thesis", "segments": []}},
        "trajectory.segments",
        "not both",
    ),
    (
        {"trajectory": {"segments": [{"component": "z", "start": 0, "end": 2}]}},
        "trajectory.segments[1]",
        "missing key 'value'",
    ),
    # sizes that disagree
    ({"formation": {"n": 12}}, "graph.kind", "the thesis tree has 6 vehicles"),
    (
        {"formation": {"shape": "explicit", "positions": [[0, 0, 0], [1, 0, 0]]}},
        "graph.kind",
        "thesis tree has 6 vehicles",
    ),
    (
        {
            "formation": {"n": 6, "shape": "explicit", "positions": [[0, k, 0] for k in range(5)]},
            "graph": {"kind": "erdos_renyi"},
        },
        "formation.positions",
        "5 positions but formation.n = 6",
    ),
    (
        {"formation": {"n": 6}, "graph": {"kind": "edges", "edges": [[1, 2], [2, 7]]}},
        "graph.edges",  # the graph's own check: it names the edge
        "edge (2, 7) names vehicle 7",
    ),
    ({"graph": {"vl_links": [7]}}, "graph.vl_links", "names vehicle 7"),
    # the library's own checks, under the key they concern
    (
        {"formation": {"shape": "explicit", "positions": [[0, 0, 0]] * 6}},
        "formation.positions",
        "vehicles 1 and 2 are both at",
    ),
    (
        {"graph": {"kind": "edges", "edges": [[1, 2], [3, 4]]}},
        "graph.edges",
        "not reachable from the virtual leader",
    ),
    ({"graph": {"kind": "edges", "edges": [[1, 1], [1, 2]]}}, "graph.edges", "self-loop"),
    (
        {
            "trajectory": {
                "segments": [
                    {"component": "z", "start": 0, "end": 2, "value": 1},
                    {"component": "z", "start": 1, "end": 3, "value": 1},
                ]
            }
        },
        "trajectory.segments",
        "segment 2 (z = 1 on [1, 3)) overlaps segment 1",
    ),
]


@pytest.mark.parametrize(
    ("data", "key", "fragment"), ERRORS, ids=[f"{k}-{i}" for i, (_, k, _) in enumerate(ERRORS)]
)
def test_scenario_errors_name_the_key_and_the_problem(data, key, fragment):
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(data, source="bad.toml")
    err = info.value
    assert err.key == key
    assert str(err).startswith(f"bad.toml: {key}: ")
    assert fragment in err.problem
    assert isinstance(err, ValueError)


def test_direct_construction_validates_too():
    with pytest.raises(ScenarioError, match=r"^run\.duration: must be positive"):
        scenario_module.RunSettings(duration=-1.0)
    with pytest.raises(ScenarioError, match=r"^graph\.kind: the thesis tree has 6"):
        Scenario(formation=scenario_module.FormationSettings(n=3))


def test_unparsable_toml_names_the_file_and_the_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[run]\nduration = 12\nfoo bar\n")
    with pytest.raises(ScenarioError, match=r"broken\.toml: not valid TOML: .*line 3"):
        load_scenario(path)


def test_a_key_error_in_a_file_names_the_file(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text("[graph]\nsed = 3\n")
    with pytest.raises(ScenarioError, match=r"typo\.toml: graph\.sed: unknown key"):
        load_scenario(path)


# --------------------------------------------------------------------------- command line


def _short_thesis(tmp_path: Path, duration: float = 1.0) -> Path:
    """A temporary copy of the thesis scenario, shortened."""
    path = tmp_path / "short.toml"
    text = (SCENARIO_DIR / "thesis.toml").read_text(encoding="utf-8")
    text, count = re.subn(r"(?m)^duration = 12\.0", f"duration = {duration}", text)
    assert count == 1
    path.write_text(text, encoding="utf-8")
    assert tomllib.loads(text)["run"]["duration"] == duration
    return path


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if ".partial-" in p.name)


def test_cli_writes_every_product(tmp_path, capsys):
    out = tmp_path / "results" / "short"
    status = simulate.main([str(_short_thesis(tmp_path)), "--out", str(out), "--quiet"])
    assert status == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(simulate.PRODUCTS)
    assert _leftovers(out.parent) == []

    summary = json.loads((out / "summary.json").read_text())
    assert summary["name"] == "thesis"  # run.name of the copied file
    assert summary["source"].endswith("short.toml")
    assert summary["scenario"]["run"]["duration"] == 1.0
    assert set(summary["metrics"]) >= {
        "J_total",
        "J_r",
        "J_alpha",
        "max_position_error",
        "max_limit_violation",
        "qp_infeasible_steps",
    }
    conventions = summary["conventions"]
    assert conventions["C4_links"]["links"] == "ideal"
    assert conventions["C6_limits_velocity"]["limits_velocity"] == "point"
    assert {f"C{k}" for k in range(1, 11)} <= {name.split("_")[0] for name in conventions}
    assert summary["timing"]["simulate_s"] > 0
    direct = run_formation(correction=True, duration=1.0, warn=False)
    assert summary["metrics"]["J_total"] == pytest.approx(direct.metrics["J_total"], rel=1e-9)

    with np.load(out / "response.npz") as data:  # no pickles needed
        labels = list(data["output_labels"])
        assert labels == list(direct.response.output_labels)
        assert data["outputs"].shape == (len(labels), data["time"].size)
        assert data["time"][-1] == pytest.approx(1.0)
        np.testing.assert_allclose(data["outputs"], direct.response.outputs, rtol=1e-12)

    markdown = (out / "summary.md").read_text()
    assert "| J_total (5.14), the thesis's measure |" in markdown and "## Conventions" in markdown
    assert "J_cmd (vehicles against the commanded frame xi^r)" in markdown
    for name in simulate.PRODUCTS:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert f"({name})" in markdown


def test_cli_bad_scenario_exits_2_and_leaves_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[graph]\nkind = "thesis"\nsed = 3\n')
    out = tmp_path / "out"
    assert simulate.main([str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "graph.sed: unknown key; known keys: kind, seed, p, edges, vl_links" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_cli_unparsable_toml_exits_2(tmp_path, capsys):
    bad = tmp_path / "broken.toml"
    bad.write_text("[run\n")
    out = tmp_path / "out"
    assert simulate.main([str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not valid TOML" in err and "Traceback" not in err
    assert not out.exists()


def test_cli_failure_leaves_an_existing_folder_untouched(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("old")
    (out / "notes.txt").write_text("mine")

    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(simulate, "write_response", fail)
    with pytest.raises(RuntimeError, match="disk full"):
        simulate.main([str(_short_thesis(tmp_path)), "--out", str(out), "--quiet"])
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "summary.json"]
    assert (out / "summary.json").read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_cli_replaces_the_products_of_an_existing_folder(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("old")
    (out / "notes.txt").write_text("mine")
    assert simulate.main([str(_short_thesis(tmp_path)), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["source"].endswith("short.toml")
    assert (out / "notes.txt").read_text() == "mine"
    assert set(simulate.PRODUCTS) <= {p.name for p in out.iterdir()}
    assert _leftovers(tmp_path) == []


def test_cli_usage_errors_exit_2(tmp_path, capsys):
    assert simulate.main([]) == 2  # no scenario
    assert "give a scenario and an output folder" in capsys.readouterr().err
    assert simulate.main(["thesis"]) == 2  # no --out
    assert simulate.main(["no_such_scenario", "--out", str(tmp_path / "o")]) == 2
    assert "no shipped scenario" in capsys.readouterr().err
    target = tmp_path / "a_file"
    target.write_text("")
    assert simulate.main(["thesis", "--out", str(target)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert simulate.main(["--bogus"]) == 2


def test_cli_lists_the_shipped_scenarios(capsys):
    assert simulate.main(["--list"]) == 0
    listed = capsys.readouterr().out
    for name in SHIPPED:
        assert name in listed


def test_cli_accepts_options_parsed_by_the_main_command(tmp_path):
    """formation_blocks.analysis.cli passes an argparse.Namespace to main(args)."""
    import argparse

    parser = argparse.ArgumentParser()
    simulate.add_arguments(parser)
    out = tmp_path / "out"
    args = parser.parse_args([str(_short_thesis(tmp_path, 0.5)), "--out", str(out), "--quiet"])
    assert simulate.main(args) == 0
    assert (out / "summary.json").is_file()


def test_a_shipped_file_copied_elsewhere_keeps_its_meaning(tmp_path):
    copy = tmp_path / "copy.toml"
    shutil.copy(SCENARIO_DIR / "circle_networked.toml", copy)
    original = load_scenario("circle_networked")
    assert load_scenario(copy) == replace(
        original, run_settings=replace(original.run_settings, name="copy")
    )


def test_simulate_plugs_into_the_main_command(tmp_path):
    """The module honours the subcommand interface of formation_blocks.analysis.cli."""
    from formation_blocks.analysis.cli import Subcommand, build_parser

    parser = build_parser(
        (Subcommand("simulate", "formation_blocks.analysis.simulate", "run a scenario"),)
    )
    out = tmp_path / "out"
    args = parser.parse_args(
        ["simulate", str(_short_thesis(tmp_path, 0.5)), "--out", str(out), "--quiet"]
    )
    assert args._run(args) == 0
    assert (out / "summary.json").is_file()


def test_convenient_spellings_are_accepted():
    scenario = Scenario.from_dict(
        {
            "run": {"duration": 2, "output_step": 0.5},  # integers for times
            "formation": {"shape": "explicit", "positions": [[0, -1], [0, 1], [1, 0]]},
            "graph": {"kind": "edges", "edges": [[1, 2], [2, 3, 0.5]], "vl_links": 2},
            "trajectory": {"segments": []},  # a hover
        }
    )
    assert scenario.n == 3  # from the positions
    assert scenario.run_settings.duration == 2.0
    np.testing.assert_array_equal(scenario.shape[:, 2], 0.0)  # [x, y] is z = 0
    assert scenario.communication_graph.leaders == [2]
    assert scenario.communication_graph.adjacency[1, 2] == 0.5
    xi, _, _ = scenario.reference_trajectory.evaluate(1.0)
    np.testing.assert_array_equal(xi, 0.0)


# --------------------------------------------------------------------------- time bases


def _states_at(result, times):
    t = np.asarray(result.response.time)
    idx = [int(np.argmin(np.abs(t - x))) for x in times]
    assert np.allclose(t[idx], times)
    return np.asarray(result.response.states)[:, idx]


def test_periods_that_do_not_divide_each_other_load_and_run():
    """python-control's time bases: the engine samples the links at k T and reports
    at every output step whatever they are, so the scenario no longer refuses

    * a link period that does not divide run.output_step (30 ms links, 20 ms output),
    * a dt that does not divide the link period (7 ms steps, 10 ms links),
    * a dt longer than run.output_step (20 ms steps, 10 ms output, ideal links).
    """
    slow = {"run": {"duration": 1.2, "output_step": 0.02}, "links": {"mode": "networked",
            "sample_period": 0.03}}  # fmt: skip
    a = Scenario.from_dict(slow).run(warn=False)
    fine = {**slow, "run": {"duration": 1.2, "output_step": 0.01}}
    b = Scenario.from_dict(fine).run(warn=False)
    assert np.asarray(a.response.time).size == 61 and np.asarray(b.response.time).size == 121
    # the same run, reported more or less often: equal at the common instants
    common = np.arange(0.0, 1.2 + 1e-9, 0.06)
    assert np.allclose(_states_at(a, common), _states_at(b, common), rtol=0, atol=1e-9)
    # and the 30 ms links are not the 10 ms ones
    ten = Scenario.from_dict({**fine, "links": {"mode": "networked"}}).run(warn=False)
    assert abs(ten.metrics["J_total"] - b.metrics["J_total"]) > 1e-3

    odd = Scenario.from_dict({"run": {"duration": 1.2, "dt": 0.007},
                              "links": {"mode": "networked"}}).run(warn=False)  # fmt: skip
    assert odd.metrics["J_total"] == pytest.approx(ten.metrics["J_total"], rel=1e-2)
    assert odd.metrics["J_total"] != ten.metrics["J_total"]  # another integration grid

    long_dt = Scenario.from_dict({"run": {"duration": 1.2, "dt": 0.02}}).run(warn=False)
    ideal = Scenario.from_dict({"run": {"duration": 1.2}}).run(warn=False)
    assert np.asarray(long_dt.response.time).size == 121  # every 10 ms output is reported
    assert long_dt.metrics["J_total"] == pytest.approx(ideal.metrics["J_total"], rel=1e-3)


def test_a_step_past_the_integrators_limit_is_still_refused_when_the_run_starts():
    from formation_blocks.engine.model import SimulationError

    scenario = Scenario.from_dict({"run": {"duration": 1.0, "output_step": 0.1, "dt": 0.05}})
    with pytest.raises(SimulationError, match=r"dt = 0.05 s is past the stability limit"):
        scenario.run(warn=False)


# --------------------------------------------------------------------------- per-link settings

PER_LINK = """
[run]
duration = 1.0
[links]
mode = "networked"
delay = 1
[[links.per_link]]
link = [0, 1]
send_every = 5
[[links.per_link]]
link = [1, 2]
both = true
delay = { uniform = [0, 3] }
loss = { gilbert_elliott = { p_gb = 0.1, p_bg = 0.5 } }
"""


def test_per_link_settings_inherit_links_and_round_trip():
    from formation_blocks.network.model import GilbertElliott
    from formation_blocks.network.model import LinkSettings as Link
    from formation_blocks.sweeps.plan import scenario_toml

    scenario = Scenario.from_dict(tomllib.loads(PER_LINK))
    per = scenario.links.network.per_link
    assert per[(0, 1)] == Link(delay=1, loss=0.0, send_every=5)  # delay from [links]
    bursts = GilbertElliott(p_gb=0.1, p_bg=0.5)
    assert per[(1, 2)] == per[(2, 1)] == Link(delay=(0, 3), loss=bursts, send_every=1)
    assert set(per) == {(0, 1), (1, 2), (2, 1)}
    tables = scenario.to_dict()
    assert tables["links"]["per_link"][1]["delay"] == {"uniform": [0, 3]}
    again = Scenario.from_dict(tomllib.loads(scenario_toml(tables)))
    assert again == scenario and again.links.network == scenario.links.network


def test_per_link_settings_change_that_link_only():
    base = {"run": {"duration": 1.0}, "links": {"mode": "networked", "delay": 1}}
    plain = Scenario.from_dict(base).run(warn=False).metrics["J_total"]
    same = {**base, "links": {**base["links"], "per_link": [{"link": [0, 1], "delay": 1}]}}
    assert Scenario.from_dict(same).run(warn=False).metrics["J_total"] == plain
    slow = {**base, "links": {**base["links"], "per_link": [{"link": [0, 1], "send_every": 5}]}}
    assert abs(Scenario.from_dict(slow).run(warn=False).metrics["J_total"] - plain) > 1e-3


def _per_link(*entries, mode="networked"):
    return {"links": {"mode": mode, "per_link": list(entries)}}


@pytest.mark.parametrize(
    "data, message",
    [
        (
            _per_link({"link": [1, 4], "delay": 2}),
            "per_link[1].link: [1, 4]: the graph has no edge",
        ),
        (
            _per_link({"link": [0, 1], "delay": 2}, {"link": [0, 3], "loss": 0.1}),
            "per_link[2].link: [0, 3]: vehicle 3 has no link to the virtual leader",
        ),
        (_per_link({"link": [0, 1], "delay": {"uniform": [3, 1]}}), "per_link[1].delay:"),
        (_per_link({"link": [0, 1]}), "per_link[1]: sets nothing"),
        (_per_link({"link": [0, 1], "loss": 2.0}), "per_link[1].loss: 2.0 must be a probability"),
        (_per_link({"link": [0, 1], "lost": 2.0}), "per_link[1].lost: unknown key"),
        (_per_link({"delay": 2}), "per_link[1]: missing key 'link'"),
        (
            _per_link({"link": [1, 2], "delay": 2}, {"link": [2, 1], "both": True, "delay": 1}),
            "per_link[2].link: the link [1, 2] is already set by links.per_link[1]",
        ),
        (_per_link({"link": [1, 0], "delay": 2}), "the virtual leader (0) only sends"),
        (_per_link({"link": [1, 9], "delay": 2}), "[1, 9]: the formation has vehicles 1..6"),
        ({"links": {"mode": "networked", "per_link": 3}}, "links.per_link: expected"),
        (_per_link({"link": [0, 1], "delay": 2}, mode="ideal"), "per_link: only used with mode"),
        (_per_link({"link": [0, 1], "send_every": 0}), "per_link[1].send_every: 0 must be"),
        (
            _per_link({"link": [0, 1], "loss": {"gilbert_elliott": {"p_gb": 2, "p_bg": 0.1}}}),
            "links.per_link[1].loss.gilbert_elliott.p_gb: 2 must be a probability",
        ),
    ],
)
def test_bad_per_link_entries_name_the_entry(data, message):
    with pytest.raises(ScenarioError) as err:
        Scenario.from_dict(data)
    assert message in str(err.value)


def test_per_link_may_set_an_added_link():
    data = _per_link({"link": [1, 4], "both": True, "loss": 0.5})
    data["faults"] = [{"kind": "add_link", "edge": [1, 4], "time": 0.5}]
    data["run"] = {"duration": 1.0}
    per = Scenario.from_dict(data).links.network.per_link
    assert per[(1, 4)].loss == per[(4, 1)].loss == 0.5


def unheard_runs(folder: Path, run) -> dict[float, str]:
    """``formation-blocks simulate`` with every packet lost and with none, in fresh processes
    (a background job, tests/background_jobs.py): loss -> summary.md."""
    import sys

    text = '[run]\nduration = 1.0\n[links]\nmode = "networked"\nloss = {}\n'
    results = {}
    for loss in (1.0, 0.0):
        path = folder / f"loss{loss}.toml"
        path.write_text(text.format(loss))
        out = folder / f"out{loss}"
        argv = [sys.executable, "-m", "formation_blocks", "simulate", str(path), "--out", str(out)]
        done = run([*argv, "--quiet"], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        results[loss] = (out / "summary.md").read_text(encoding="utf-8")
    return results


@pytest.mark.background(job=unheard_runs)
def test_metrics_are_undefined_when_nobody_hears_the_reference(background):
    """Every packet lost: J against a reference no vehicle had is NaN and summary.md says so;
    the same run with its links working is measured as usual."""
    lost, heard = background[1.0], background[0.0]
    assert "No vehicle ever heard the virtual leader" in lost
    assert "| J_total (5.14), the thesis's measure | n/a |" in lost
    assert "No vehicle ever heard" not in heard
    row = next(ln for ln in heard.splitlines() if ln.startswith("| J_total (5.14)"))
    assert float(row.split("|")[2]) > 0.1  # the working links: a real, positive J


def test_every_vehicle_failed_leaves_j_excluding_failed_undefined():
    faults = [{"kind": "vehicle", "vehicle": i, "time": 0.6} for i in range(1, 7)]
    scenario = Scenario.from_dict(
        {"run": {"duration": 1.0}, "links": {"mode": "networked"}, "faults": faults}
    )
    metrics = scenario.run(warn=False).metrics
    assert metrics["failed_vehicles"] == [1, 2, 3, 4, 5, 6]
    assert np.isnan(metrics["J_total_excluding_failed"])
    assert np.isfinite(metrics["J_total"]) and metrics["reference_heard"]


@pytest.mark.parametrize(("name", "outside"), [("thesis", False), ("no_correction", True)])
def test_the_corridor_figure_marks_only_real_violations(name, outside):
    """With correction the required accelerations touch the corridor to rounding
    (1e-13 m/s²): that is inside; without it the climb leaves the corridor."""
    scenario = load_scenario(name)
    result = scenario.run()
    fig = simulate.accel_corridor_figure(scenario, result)
    labels = [text.get_text() for legend in fig.legends for text in legend.get_texts()]
    assert "required (4.10)/(4.11)" in labels
    assert ("outside the limits" in labels) is outside
