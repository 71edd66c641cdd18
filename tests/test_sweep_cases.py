"""Sweep axes the network study needs: named cases ([[faults]], graph + seed) and
table-valued values (jitter) in the zarr coordinates."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from formation_blocks.scenario.model import Scenario
from formation_blocks.sweeps.runner import SweepError, load_sweep, sweep

xr = pytest.importorskip("xarray")

LEAF = {"kind": "vehicle", "vehicle": 6, "time": 0.3, "mode": "hover"}
SPEC = {
    "base": {"run": {"duration": 0.6}, "links": {"mode": "networked"}},
    "grid": {
        "fault": {"none": {}, "leaf 6 hovers": {"faults": [LEAF]}},
        "links.delay": [{"uniform": [0, 2]}, {"uniform": [0, 4]}],
    },
}

SWEEP_FILE = """
base = "thesis"
[fixed]
"links.mode" = "networked"
"run.duration" = 0.6
[grid.graph]
"thesis tree" = { "graph.kind" = "thesis" }
"random tree" = { "graph.kind" = "erdos_renyi", "graph.seed" = 20, "formation.n" = 6 }
[grid.fault]
"none" = {}
[grid.fault."VL link lost"]
[[grid.fault."VL link lost".faults]]
kind = "link"
edge = [0, 1]
start = 0.2
"""


def test_named_cases_and_table_values_run_and_label_the_store(tmp_path):
    ds = sweep(SPEC, out=tmp_path / "s", workers=1)
    assert list(ds["fault"].values) == ["none", "none", "leaf 6 hovers", "leaf 6 hovers"]
    labels = list(ds["links.delay"].values)
    assert labels == ["{ uniform = [0, 2] }", "{ uniform = [0, 4] }"] * 2
    # the label is TOML that reads back to the value, and the stored scenario has the full value
    for label, text in zip(labels, ds["scenario"].values, strict=True):
        value = tomllib.loads(f"v = {label}")["v"]
        assert Scenario.from_dict(tomllib.loads(text)).links.delay == tuple(value["uniform"])
    faulted = [tomllib.loads(t).get("faults") for t in ds["scenario"].values]
    assert faulted[0] is None and faulted[2][0]["vehicle"] == 6
    assert set(ds["status"].values) == {"finished"}
    j = ds["J_total"].values
    assert not np.isclose(j[0], j[2])  # the failed vehicle changes J (it hovers from 0.3 s)
    assert not np.isclose(j[0], j[1])  # the jitter range matters


def test_a_sweep_file_with_case_tables(tmp_path):
    path = tmp_path / "net.toml"
    path.write_text(SWEEP_FILE)
    spec = load_sweep(path)
    assert len(spec) == 4
    graph = next(a for a in spec.grid if a.name == "graph")
    assert graph.values == ("thesis tree", "random tree")
    assert set(graph.keys) == {"graph.kind", "graph.seed", "formation.n"}
    over = spec.overrides({"graph": "random tree", "fault": "VL link lost"})
    assert over["graph.seed"] == 20 and over["faults"][0]["edge"] == [0, 1]
    assert "faults" not in spec.overrides({"graph": "thesis tree", "fault": "none"})
    # the overrides are copies: a run cannot change the spec
    over["faults"][0]["edge"][1] = 5
    assert spec.overrides({"graph": "random tree", "fault": "VL link lost"})["faults"][0][
        "edge"
    ] == [0, 1]


@pytest.mark.parametrize(
    "grid, message",
    [
        ({"fault": {}}, 'grid."fault": a table of named cases needs at least one case'),
        ({"fault": {"a": 3}}, 'grid."fault"."a": expected a table of scenario keys'),
        ({"fault": {"a": {"faults": {"kind": "link"}}}}, '"a".faults: expected an array'),
        ({"fault": {"a": {"gains": 1}}}, '"gains" is not a dotted scenario key'),
        (
            {
                "fault": {
                    "a": {},
                    "b": {"faults": [{"kind": "vehicle", "vehicle": 9, "time": 0.3}]},
                }
            },
            "faults[1].vehicle",
        ),
        (
            {"fault": {"a": {}, "b": {"faults": [{**LEAF, "time": 5.0}]}}},
            "faults[1].time: 5.0 is not inside the run",
        ),
        ({"fault": {"a": {}, "b": {"faults": []}}}, "give the same scenario"),
        (
            {"f1": {"a": {}, "b": {"faults": [LEAF]}}, "f2": {"a": {}, "b": {"faults": [LEAF]}}},
            "faults: is swept by more than one axis",
        ),
    ],
)
def test_bad_case_axes_are_refused_naming_the_case(grid, message):
    spec = {"base": SPEC["base"], "grid": grid}
    with pytest.raises(SweepError, match=None) as err:
        load_sweep(spec)
    assert message in str(err.value)


def test_a_graph_case_with_an_edge_fault_is_checked_on_every_graph():
    """Faults are structural: each fault case is validated against each graph case."""
    spec = {
        "base": SPEC["base"],
        "grid": {
            "graph": {
                "thesis": {"graph.kind": "thesis"},
                "edges": {
                    "graph.kind": "edges",
                    "graph.edges": [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]],
                },  # fmt: skip
            },
            "fault": {"a": {}, "b": {"faults": [{"kind": "link", "edge": [1, 3], "start": 0.2}]}},
        },
    }
    with pytest.raises(SweepError, match=r"graph = 'edges', fault = 'b'.*faults\[1\]\.edge"):
        load_sweep(spec)
