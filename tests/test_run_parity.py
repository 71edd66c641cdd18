"""One run path: a sweep over any scenario key equals separate runs of the same scenarios.

The cases are generated from the scenario schema, not listed: for every key of
every table, two valid values that give two different scenarios (found by
trying values of the key's type around its default, on the thesis base and on
a networked base where the key matters only there). A key added to the schema
is covered without an edit here; one for which no two values can be found is
named by the coverage test. Each case is run through a sweep (in this process
with chunks of one run in this process and of the default size on the local cluster) and
alone through ``Scenario.run``, and the two must agree to 1e-12 relative.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from formation_blocks.scenario import TABLES, load_scenario
from formation_blocks.sweeps.plan import SCALE_KEY, build_scenario
from formation_blocks.sweeps.runner import SweepError, load_sweep, sweep

DURATION = 1.0
BASES = {
    "thesis": ("thesis", {}),
    "networked": ("circle_networked", {}),
    "grid": ("random_graph_grid", {"links": {"mode": "networked"}}),  # where the graph matters
    "mixed": ("mixed_fleet", {"correction": {"kind": "thesis"}}),  # where ground robots are
}
UNCOVERED = {
    "run.name": "inert: a sweep refuses it (the name changes no number)",
    "run.description": "inert: a sweep refuses it",
    "formation.positions": "a list of positions: covered by formation.shape and the r_rel params",
    "graph.edges": "a list of edges: covered by graph.kind and graph.seed",
    "graph.vl_links": "a list: covered by graph.kind",
    "trajectory.segments": "a list of tables: covered by trajectory.preset and trajectory.scale",
    "links.per_link": "a list of tables: covered by links.send_every",
}
"""Keys whose two values are not generated, and why."""


def _base(name: str) -> dict:
    shipped, changes = BASES[name]
    tables = load_scenario(shipped).to_dict()
    for table, values in changes.items():
        tables[table].update(values)
    tables["run"]["duration"] = DURATION
    tables["run"].pop("name", None)
    return tables


def _literal_options(table: str, key: str) -> list:
    """The options of a key with a fixed set of values (a Literal or a registry), else []."""
    from formation_blocks.scenario import schema

    for cls, name in schema._TABLE_OF.items():
        if name == table:
            info = schema._fields(cls).get(key)
            if info is not None:
                return list(schema._choices(info.annotation, info.metadata))
    return []


def _candidates(table: str, key: str, value) -> list:
    if isinstance(value, bool):
        return [not value, value]
    if isinstance(value, int):
        return [value + 1, value + 2, max(1, value - 1), value]
    if isinstance(value, float):
        if value == 0:
            return [0.1, 0.2, 1.0]
        return [value * 1.1, value * 0.9, value * 1.5, value * 0.5, value]
    if isinstance(value, str):
        return [o for o in _literal_options(table, key) if o != value] + [value]
    if value is None:
        return [0.005, 0.0025, 1.0, 0.5, 3, 2, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    if isinstance(value, list) and value and all(isinstance(v, float) for v in value):
        return [[v * 1.1 + 0.1 for v in value], [v * 0.9 - 0.1 for v in value]]
    return []


def _scenario_text(base: dict, overrides: dict):
    try:
        return build_scenario(base, overrides).to_dict()
    except Exception:  # noqa: BLE001 - not a valid value here: try the next one
        return None


def _pair(base: dict, table: str, key: str, value) -> list | None:
    """Two values of ``table.key`` that give two valid, different scenarios, or None."""
    dotted = f"{table}.{key}"
    found, texts = [], []
    for candidate in _candidates(table, key, value):
        text = _scenario_text(base, {dotted: candidate})
        if text is None or text in texts:
            continue
        found.append(candidate)
        texts.append(text)
        if len(found) == 2:
            try:
                load_sweep({"base": base, "grid": {dotted: found}})
            except SweepError:
                found.pop()
                texts.pop()
                continue
            return found
    return None


def _cases() -> dict[str, tuple[str, str, list]]:
    """dotted key -> (base name, key, two values), the first base that gives a pair."""
    cases: dict[str, tuple[str, str, list]] = {}
    for base_name in BASES:
        base = _base(base_name)
        for table, keys in TABLES.items():
            entries = base.get(table, {})
            for key in keys:
                dotted = f"{table}.{key}"
                if dotted in cases or dotted in UNCOVERED:
                    continue
                pair = _pair(base, table, key, entries.get(key))
                if pair is not None:
                    cases[dotted] = (base_name, dotted, pair)
    base = _base("thesis")
    cases[SCALE_KEY] = ("thesis", SCALE_KEY, [0.5, 1.5])
    cases["vehicle.theta_max,vehicle.phi_max"] = (
        "thesis",
        "vehicle.theta_max,vehicle.phi_max",
        [0.1, 0.2],
    )
    del base
    return cases


CASES = _cases()


def test_every_schema_key_has_a_case_or_a_reason():
    every = {f"{t}.{k}" for t, keys in TABLES.items() for k in keys}
    missing = sorted(every - set(CASES) - set(UNCOVERED))
    assert not missing, f"no two values found for {missing}: extend _candidates or UNCOVERED"
    assert len(CASES) >= 40


def _separate(base_name: str, dotted: str, value) -> dict:
    base = _base(base_name)
    keys = dotted.split(",")
    overrides = {k: value for k in keys}
    if dotted == SCALE_KEY:
        from formation_blocks.sweeps.plan import scenario_tables

        scenario = build_scenario(scenario_tables(base, overrides), {})
    else:
        scenario = build_scenario(base, overrides)
    run = scenario.run(warn=False)
    return run.metrics


def _sweep_cases(tmp_path, base_name: str, chunk_size, workers: int):
    """One sweep per base, a named-case axis holding every distinct scenario of its cases.

    Returns the dataset and, per case name, its run (cases that give the same
    scenario, such as two keys at their defaults, share one run).
    """
    base = _base(base_name)
    cases, runs, seen = {}, {}, {}
    for b, dotted, values in CASES.values():
        if b != base_name:
            continue
        for value in values:
            name = f"{dotted}={value!r}"
            overrides = {k: value for k in dotted.split(",")}
            text = json.dumps(_scenario_text(base, overrides), sort_keys=True, default=str)
            if text not in seen:
                seen[text] = len(cases)
                cases[name] = overrides
            runs[name] = seen[text]
    spec = {"base": base, "grid": {"case": cases}}
    if chunk_size is not None:
        spec["chunk_size"] = chunk_size
    out = tmp_path / f"{base_name}-{chunk_size}-{workers}"
    ds = sweep(spec, out, workers=workers, progress=False)
    return ds, runs


def _close(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True))


@pytest.fixture(scope="module")
def separate():
    """Every case run alone, once for the module."""
    return {
        (dotted, repr(value)): _separate(b, dotted, value)
        for b, dotted, values in CASES.values()
        for value in values
    }


@pytest.mark.slow
# chunks of one run in this process, the default chunks on the local cluster: each of the
# two chunkings and each of the two places, once
@pytest.mark.parametrize(("chunk_size", "workers"), [(1, 1), (None, 2)])
def test_a_sweep_equals_separate_runs(tmp_path, separate, chunk_size, workers):
    wrong = []
    for base_name in BASES:
        ds, runs = _sweep_cases(tmp_path, base_name, chunk_size, workers)
        for name, run in runs.items():
            dotted, _, value = name.partition("=")
            alone = separate[(dotted, value)]
            row = ds.isel(run=run)
            for metric in ("J_total", "max_position_error", "max_limit_violation"):
                if not _close(row[metric].values, alone[metric]):
                    wrong.append(f"{name}: {metric} {float(row[metric])!r} != {alone[metric]!r}")
            n = len(alone["J_r"])
            if not _close(row["J_r"].values[:n], alone["J_r"]):
                wrong.append(f"{name}: J_r differs")
    assert not wrong, "\n".join(wrong)


def test_a_new_run_key_reaches_the_engine(monkeypatch):
    """A ``[run]`` key beyond duration, output_step and dt is passed to the engine."""
    scenario = load_scenario("thesis").with_run(duration=1.0)
    plan = scenario.run_plan()
    assert set(plan.options) == set()  # today's schema has none: the mechanism below
    from dataclasses import replace

    from formation_blocks.run import execute

    plain = replace(plan, params={}, structure=None)
    euler = replace(plain, options={"method": "euler"})
    unknown = replace(plain, options={"method": "no such method"})
    rk4, fe, bad = execute([plain, euler, unknown], warn=False)
    assert rk4.metrics["J_total"] != fe.metrics["J_total"]  # the option changed the run
    assert isinstance(bad, ValueError) and "no such method" in str(bad)


def test_a_structural_vehicle_field_is_not_a_batch_column():
    """A parameter-class field marked ``structural`` stays in the structure key."""
    import dataclasses

    from formation_blocks.blocks.params import QuadrotorParams

    scenario = load_scenario("thesis")
    plan = scenario.run_plan()
    assert "m" in plan.params
    structural = [
        f.name for f in dataclasses.fields(QuadrotorParams) if f.metadata.get("structural")
    ]
    assert not set(structural) & set(plan.params)


def test_runs_that_differ_in_a_fixed_value_get_models_of_their_own():
    """A value the model does not take at call time splits the batch: the mpc plan bakes
    the trajectory it previews (its scale), and reads the mass as a param."""
    from formation_blocks.run import execute

    base = _base("thesis")
    base["correction"]["kind"] = "mpc"
    light = build_scenario(base, {"trajectory.scale": 1.0})
    heavy = build_scenario(base, {"trajectory.scale": 1.2})
    plans = [s.run_plan() for s in (light, heavy)]
    assert "trajectory_scale" not in plans[0].params  # the plan previews it: not a column
    assert "m" in plans[0].params  # the plan's corridor is a param
    assert plans[0].structure != plans[1].structure
    together = execute(plans, warn=False, models={})
    alone = [s.run(warn=False) for s in (light, heavy)]
    for a, b in zip(together, alone, strict=True):
        assert _close(a.metrics["J_total"], b.metrics["J_total"])
    assert not _close(alone[0].metrics["J_total"], alone[1].metrics["J_total"])
