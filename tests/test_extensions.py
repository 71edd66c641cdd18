"""Extensions flow through everything: a governor and a disturbance, each a module of its own.

The recipes of ``docs/add_a_block.md``: one file that builds the blocks and
registers them. Nothing else in the library is edited, and the new kind runs
through ``fb.run_formation`` or a scenario file, a sweep, the generated key
reference and the studies (the governors study's figure; the ``simulate``
command's summary).
"""

from __future__ import annotations

import importlib
import sys
import textwrap

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.governors import GOVERNOR_KINDS

TOY = textwrap.dedent(
    '''
    """A toy governor: the PD (4.16) alone, the correction switched off."""
    from formation_blocks.blocks.governors import GovernorKind, register_governor
    from formation_blocks.blocks.reference import reference_controller


    def _build(vehicle, controller, settings, limits_velocity, solver, shape, trajectory):
        block = reference_controller(
            vehicle, controller, correction=False, limits_velocity=limits_velocity, solver=solver
        )
        return [block], None, []


    TOY = register_governor(GovernorKind("toy_pd", _build, frozenset(), marker="*",
                                         description="the PD (4.16) alone"))
    '''
)


@pytest.fixture
def toy(tmp_path, monkeypatch):
    (tmp_path / "toy_governor.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("toy_governor")
    try:
        yield module.TOY
    finally:
        GOVERNOR_KINDS.pop("toy_pd", None)
        sys.modules.pop("toy_governor", None)


def test_a_registered_governor_runs_through_run_formation_and_scenarios(toy):
    from formation_blocks.scenario import Scenario

    none = fb.run_formation(correction=False, duration=1.0, warn=False).metrics["J_total"]
    mine = fb.run_formation(correction="toy_pd", duration=1.0, warn=False)
    assert mine.diagram.info["correction"] == "toy_pd"
    assert mine.metrics["J_total"] == pytest.approx(none, rel=1e-12)
    scenario = Scenario.from_dict({"run": {"duration": 1.0}, "correction": {"kind": "toy_pd"}})
    assert scenario.run(warn=False).metrics["J_total"] == pytest.approx(none, rel=1e-12)


def test_a_registered_governor_runs_in_a_sweep_and_is_documented(toy, tmp_path):
    from formation_blocks.scenario import key_reference
    from formation_blocks.sweeps import sweep

    spec = {"base": {"run": {"duration": 1.0}}, "grid": {"correction.kind": ["thesis", "toy_pd"]}}
    ds = sweep(spec, tmp_path / "s", workers=1, progress=False)
    none = fb.run_formation(correction=False, duration=1.0, warn=False).metrics["J_total"]
    j = {str(k): float(v) for k, v in zip(ds["correction.kind"].values, ds["J_total"].values)}
    assert j["toy_pd"] == pytest.approx(none, rel=1e-12) and j["thesis"] != j["toy_pd"]
    assert '"toy_pd"' in key_reference()


def test_a_registered_governor_is_drawn_by_the_study(toy):
    from formation_blocks.analysis.study_governors import pareto_figure

    rows = [
        {"manoeuvre": "thesis_20s", "governor": g, "J_ref": 10.0 + k, "J_total": 80.0 + k}
        for k, g in enumerate(("thesis", "toy_pd"))
    ]
    fig = pareto_figure(rows)
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "toy_pd" in labels


def test_a_governor_name_is_checked():
    from formation_blocks.blocks.governors import GovernorKind, register_governor

    with pytest.raises(ValueError, match="identifier"):
        GovernorKind("my mpc", lambda *a: None)
    with pytest.raises(ValueError, match="registered already"):
        register_governor(GovernorKind("mpc", lambda *a: None))
    with pytest.raises(ValueError, match="reads"):
        GovernorKind("x", lambda *a: None, frozenset({"weather"}))
    assert np.all([k in GOVERNOR_KINDS for k in ("thesis", "mpc")])


# --------------------------------------------------------------------------- a disturbance
CROSSWIND = textwrap.dedent(
    '''
    """A toy disturbance: a steady crosswind along y, one file."""
    from dataclasses import dataclass, field

    import formation_blocks as fb
    from formation_blocks.blocks.disturbances import DisturbanceKind, register_disturbance


    @dataclass(frozen=True)
    class CrosswindSettings:
        speed: float = field(default=1.0, metadata={"doc": "Wind speed along y.", "unit": "m/s",
                                                     "ge": 0.0})

        def block(self, i, name):
            return fb.wind_disturbance(fb.WindSettings(mean=(0.0, self.speed, 0.0)), i, name)


    CROSSWIND = register_disturbance(DisturbanceKind(
        "crosswind", CrosswindSettings, drives="wind",
        description="A steady wind along y. It acts through the drag (3.11) as [wind] does."))
    '''
)


@pytest.fixture
def crosswind(tmp_path, monkeypatch):
    from formation_blocks.blocks.disturbances import DISTURBANCE_KINDS

    (tmp_path / "toy_crosswind.py").write_text(CROSSWIND)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("toy_crosswind")
    try:
        yield module.CROSSWIND
    finally:
        DISTURBANCE_KINDS.pop("crosswind", None)
        sys.modules.pop("toy_crosswind", None)


def test_a_registered_disturbance_is_a_scenario_table_that_runs(crosswind):
    from formation_blocks.scenario import Scenario, ScenarioError, key_reference

    run = {"run": {"duration": 1.0}}
    mine = Scenario.from_dict(run | {"crosswind": {"speed": 2.0}}).run(warn=False).metrics
    same = Scenario.from_dict(run | {"wind": {"mean": [0.0, 2.0, 0.0]}}).run(warn=False).metrics
    calm = Scenario.from_dict(run).run(warn=False).metrics
    assert mine["J_total"] == pytest.approx(same["J_total"], rel=1e-12)
    assert abs(mine["J_total"] - calm["J_total"]) > 1e-3  # the crosswind is felt
    with pytest.raises(ScenarioError, match=r"crosswind\.sped.*unknown key.*speed"):
        Scenario.from_dict({"crosswind": {"sped": 1.0}})
    with pytest.raises(ScenarioError, match=r"crosswind\.speed"):
        Scenario.from_dict({"crosswind": {"speed": -1.0}})  # the range of its settings field
    with pytest.raises(ScenarioError, match=r"\[crosswind\] and \[wind\] both drive"):
        Scenario.from_dict({"wind": {}, "crosswind": {}}).formation_kwargs()
    reference = key_reference()
    section = reference[reference.index("### `[crosswind]` — a steady wind along y") :]
    assert "| `speed` | number >= 0 [m/s] | 1 | Wind speed along y. |" in section


def test_a_registered_disturbance_runs_in_a_sweep_and_leaves_with_its_module(crosswind, tmp_path):
    from formation_blocks.scenario import Scenario, ScenarioError
    from formation_blocks.sweeps import sweep

    spec = {"base": {"run": {"duration": 1.0}, "crosswind": {}},
            "grid": {"crosswind.speed": [0.5, 2.0]}}  # fmt: skip
    ds = sweep(spec, tmp_path / "s", workers=1, progress=False)
    for speed, j in zip(ds["crosswind.speed"].values, ds["J_total"].values, strict=True):
        alone = Scenario.from_dict({"run": {"duration": 1.0}, "crosswind": {"speed": speed}})
        assert float(j) == pytest.approx(alone.run(warn=False).metrics["J_total"], rel=1e-12)
    from formation_blocks.blocks.disturbances import DISTURBANCE_KINDS

    DISTURBANCE_KINDS.pop("crosswind")
    with pytest.raises(ScenarioError, match="unknown table"):
        Scenario.from_dict({"crosswind": {}})


def test_a_registered_disturbance_is_reported_by_the_simulate_command(crosswind, tmp_path):
    import json

    from formation_blocks.analysis import simulate
    from formation_blocks.scenario import Scenario

    path = tmp_path / "windy.toml"
    path.write_text("[run]\nduration = 0.5\n[crosswind]\nspeed = 2.0\n")
    assert simulate.main([str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["scenario"]["crosswind"] == {"speed": 2.0}
    alone = Scenario.from_dict({"run": {"duration": 0.5}, "crosswind": {"speed": 2.0}})
    assert summary["metrics"]["J_total"] == pytest.approx(
        alone.run(warn=False).metrics["J_total"], rel=1e-12
    )
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "| disturbances | [crosswind] speed = 2.0 |" in text
    assert "| disturbances | none |" in simulate.format_summary(
        {**summary, "scenario": {k: v for k, v in summary["scenario"].items() if k != "crosswind"}}
    )


def test_a_disturbance_kind_is_checked():
    from formation_blocks.blocks.disturbances import DisturbanceKind, register_disturbance

    WindSettings = fb.WindSettings

    with pytest.raises(ValueError, match="identifier"):
        DisturbanceKind("Cross wind", WindSettings, "wind", "")
    with pytest.raises(ValueError, match=r"drives 'rain'.*\['wind'\]"):
        DisturbanceKind("rain", WindSettings, "rain", "")
    with pytest.raises(TypeError, match="block"):
        DisturbanceKind("rain", dict, "wind", "")
    with pytest.raises(ValueError, match="registered already"):
        register_disturbance(DisturbanceKind("wind", WindSettings, "wind", ""))
