"""Parameter sweeps: sweep files, the zarr store, resume, real Dask processes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_blocks.scenario.model import Scenario
from formation_blocks.sweeps.plan import build_scenario
from formation_blocks.sweeps.runner import SweepError, load_sweep, run_chunk, sweep

xr = pytest.importorskip("xarray")

# 1 s runs: short enough for the suite, long enough that the correction acts (t > 0.5 s)
SPEC = {
    "name": "test",
    "base": "thesis",
    "fixed": {"run.duration": 0.6},
    "chunk_size": 2,
    "grid": {"correction.enabled": [True, False], "correction.limits_velocity": ["point", "zero"]},
    "random": {
        "samples": 2,
        "seed": 4,
        "gains.k1x": {"uniform": [0.2, 0.4]},
        "correction.kp": {"loguniform": [30.0, 300.0]},
    },
}
N_RUNS = 8


def _toml(spec: dict) -> str:
    from formation_blocks.sweeps.plan import _toml_value

    lines = [f"{k} = {_toml_value(v)}" for k, v in spec.items() if not isinstance(v, dict)]
    for table in ("fixed", "grid", "random"):
        if table in spec:
            lines.append(f"[{table}]")
            lines += [f'"{k}" = {_toml_value(v)}' for k, v in spec[table].items()]
    return "\n".join(lines) + "\n"


def _cli(*args, timeout=240, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "formation_blocks.analysis.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _done_count(store: Path) -> int:
    import zarr

    try:
        return int(np.sum(zarr.open_group(store, mode="r")["done"][:]))
    except Exception:  # noqa: BLE001 - not created yet
        return 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep run uninterrupted in this process: the dataset every other path must give."""
    out = tmp_path_factory.mktemp("reference")
    ds = sweep(SPEC, out, workers=1).load()
    return ds


# --------------------------------------------------------------------------- the sweep file


def test_grid_and_random_are_combined_and_paired():
    spec = load_sweep(SPEC)
    assert len(spec) == N_RUNS
    values = spec.axis_values()
    k1x = np.array(values["gains.k1x"])
    assert np.all((0.2 <= k1x) & (k1x < 0.4))
    kp = np.array(values["correction.kp"])
    assert np.all((30 <= kp) & (kp < 300))
    # the same draws at every grid point: runs that differ only in a grid axis are paired
    assert np.array_equal(k1x[0:2], k1x[2:4]) and np.array_equal(k1x[0:2], k1x[6:8])
    assert len(set(k1x[:2])) == 2
    # each axis has its own stream: adding an axis leaves the others' draws alone
    more = {**SPEC, "random": {**SPEC["random"], "gains.k1y": {"uniform": [0.2, 0.4]}}}
    assert load_sweep(more).axis_values()["gains.k1x"] == values["gains.k1x"]
    # integers include both ends; choice picks from the list
    draws = load_sweep(
        {
            "random": {"samples": 200, "graph.vl_links": {"choice": [1, 2]}},
            "fixed": {"links.mode": "networked"},
        }
    ).axis_values()["graph.vl_links"]
    assert set(draws) == {1, 2}


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"grid": {"graph.seed": [1, 2]}, "fixed": {"graph.kind": "erdos_renyi"}}, "ideal links"),
        ({"grid": {"graph.vl_links": [[1], [1, 2]]}}, "every graph gives the same run"),
        (
            {"grid": {"correction.h1": [1.0, 2.0]}, "fixed": {"correction.enabled": False}},
            "correction is off",
        ),
        ({"grid": {"run.name": ["a", "b"]}}, "only a label"),
        ({"grid": {"formation.n": [6, 6]}}, "give the same scenario"),
        ({"grid": {"gains.k1q": [1.0]}}, "gains.k1q: unknown key"),
        ({"grid": {"formation.n": [3]}}, "the thesis tree has 6 vehicles"),
        ({"grid": {"k1x": [1.0]}}, "not a dotted scenario key"),
        ({"random": {"gains.k1x": {"uniform": [0.2, 0.4]}}}, "random.samples: required"),
        (
            {"random": {"samples": 2, "gains.k1x": {"normal": [0, 1]}}},
            'unknown distribution "normal"',
        ),
        (
            {"random": {"samples": 2, "gains.k1x": {"loguniform": [0.0, 1]}}},
            "low must be positive",
        ),
        ({"grids": {}}, "grids: unknown sweep key"),
        ({"grid": {"gains.k1x": [0.3]}, "fixed": {"gains.k1x": 0.2}}, "is also an axis"),
        ({"base": "no_such_scenario"}, "no shipped scenario"),
    ],
)
def test_bad_sweeps_are_refused_with_the_reason(spec, message):
    with pytest.raises(SweepError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_sweep(spec)


def test_chunks_are_bounded_in_runs_and_in_vehicles(tmp_path):
    """Default chunks: a sixteenth of the runs, at most 50 runs and 300 vehicles (the
    largest formation of the sweep decides); a chunk_size given is taken as it is."""
    from formation_blocks.sweeps.store import _Store

    def chunk(spec):
        return _Store(tmp_path / "s", load_sweep(spec), resume=False).chunk

    random = {"samples": 1000, "seed": 1, "gains.k1x": {"uniform": [0.2, 0.4]}}
    assert chunk({"base": "thesis", "random": random}) == 50  # 6 vehicles
    assert chunk({"base": "thesis", "random": {**random, "samples": 160}}) == 10
    from formation_blocks.analysis.study_feedback import SPEC as FEEDBACK  # n = 3 ... 30

    assert chunk(FEEDBACK) == 10
    assert chunk({"base": "thesis", "chunk_size": 7, "random": random}) == 7


def test_graph_axis_is_accepted_with_networked_links():
    spec = load_sweep(
        {
            "fixed": {"links.mode": "networked", "graph.kind": "erdos_renyi", "formation.n": 4},
            "grid": {"graph.seed": [1, 2]},
        }  # fmt: skip
    )
    assert len(spec) == 2


def test_sweep_only_axes_scale_and_linked_keys():
    base = load_sweep({}).base
    half = build_scenario(base, {"trajectory.scale": 0.5})
    preset = Scenario.from_dict({"trajectory": {"preset": "climb_and_turn_slow"}})
    assert half.reference_trajectory.segments == preset.reference_trajectory.segments
    tilt = build_scenario(base, {"vehicle.theta_max": 0.1, "vehicle.phi_max": 0.1})
    assert (tilt.vehicle.theta_max, tilt.vehicle.phi_max) == (0.1, 0.1)
    spec = load_sweep({"grid": {"vehicle.theta_max,vehicle.phi_max": [0.05, 0.1]}})
    assert spec.overrides({"vehicle.theta_max,vehicle.phi_max": 0.1}) == {
        "vehicle.theta_max": 0.1,
        "vehicle.phi_max": 0.1,
    }
    # a base line formation's s_min/s_max give way when the shape is swept to a circle
    circle = build_scenario(base, {"formation.shape": "circle"})
    assert circle.formation.shape == "circle" and circle.formation.s_min is None


def test_a_run_that_fails_is_recorded_with_its_error():
    task = {
        "start": 0,
        "stop": 2,
        "base": load_sweep({}).base,
        "overrides": [{"run.duration": 0.5}, {"run.duration": 0.5, "formation.n": 4}],
        "trace_times": np.arange(0, 0.51, 0.1),
        "vehicles": 6,
    }
    out = run_chunk(task)
    assert list(out["status"]) == ["finished", "failed"]
    assert out["error"][0] == ""
    assert "graph.kind" in out["error"][1] and "6 vehicles" in out["error"][1]
    assert np.isfinite(out["scalars"]["J_total"][0]) and np.isnan(out["scalars"]["J_total"][1])


# --------------------------------------------------------------------------- the store


def test_store_holds_what_the_issue_lists_and_agrees_with_run_formation(reference, tmp_path):
    ds = reference
    assert ds.sizes["run"] == N_RUNS and bool(ds["done"].all())
    for name in ("J_total", "max_position_error", "max_limit_violation", "qp_infeasible_steps"):
        assert ds[name].dims == ("run",)
    assert ds["J_r"].dims == ("run", "vehicle") and ds.sizes["vehicle"] == 6
    assert ds["position_error"].dims == ("run", "vehicle", "time")
    assert set(ds["status"].values) <= {"finished", "limits infeasible"}
    np.testing.assert_allclose(ds["J_r"].sum("vehicle"), ds["J_total"], rtol=1e-12)
    # run 4: its axis values, its full scenario (TOML text) and an independent run of it
    run = ds.isel(run=4)
    text = str(run["scenario"].values)
    scenario = Scenario.from_dict(tomllib.loads(text))
    assert scenario.correction.enabled == bool(run["correction.enabled"])
    assert scenario.correction.limits_velocity == str(run["correction.limits_velocity"].values)
    assert scenario.gains.k1x == float(run["gains.k1x"])
    assert scenario.controller.kp == float(run["correction.kp"])
    alone = scenario.run(warn=False)
    assert float(run["J_total"]) == pytest.approx(alone.metrics["J_total"], rel=1e-12)
    # the correction changes J_total; the limits convention changes the box-corner metric,
    # not the vehicles' own (always at the point velocity, ERRATA C6)
    assert ds["J_total"][0] != ds["J_total"][4]
    assert ds["max_limit_violation_box"][4] != ds["max_limit_violation_box"][6]
    assert float(ds["max_limit_violation"][4]) == float(ds["max_limit_violation"][6])


def test_store_opens_with_plain_open_zarr_without_warnings(reference, tmp_path):
    import warnings

    sweep({**SPEC, "grid": {"correction.enabled": [True]}, "random": {}}, tmp_path, workers=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(tmp_path / "results.zarr").load()
    assert ds.sizes["run"] == 1 and json.loads(ds.attrs["axes"]) == ["correction.enabled"]


def test_existing_store_needs_resume_and_resume_skips_stored_runs(reference, tmp_path):
    sweep(SPEC, tmp_path, workers=1)
    with pytest.raises(SweepError, match="--resume"):
        sweep(SPEC, tmp_path, workers=1)
    again = sweep(SPEC, tmp_path, workers=1, resume=True)
    calls = json.loads((tmp_path / "sweep.json").read_text())["calls"]
    assert calls[-1]["runs_this_call"] == 0 and calls[-1]["runs_already_stored"] == N_RUNS
    xr.testing.assert_identical(again.load(), reference)
    other = {**SPEC, "random": {**SPEC["random"], "seed": 5}}
    with pytest.raises(SweepError, match="another sweep"):
        sweep(other, tmp_path, workers=1, resume=True)


@pytest.mark.slow
def test_killed_sweep_resumes_to_the_same_dataset(reference, tmp_path):
    file = tmp_path / "s.toml"
    file.write_text(_toml(SPEC))
    out = tmp_path / "out"
    proc = _cli("sweep", str(file), "--out", str(out), "--workers", "1", "--no-figures")
    store = out / "results.zarr"
    deadline = time.monotonic() + 240
    while _done_count(store) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    stored = _done_count(store)
    assert 2 <= stored < N_RUNS, f"kill came too late or too early: {stored} runs stored"
    done = _cli(
        "sweep", str(file), "--out", str(out), "--resume", "--workers", "1", "--no-figures"
    )
    stdout, stderr = done.communicate(timeout=240)
    assert done.returncode == 0, stderr
    assert "run/s" not in stderr and "it/s" not in stderr  # no progress bar into a pipe
    calls = json.loads((out / "sweep.json").read_text())["calls"]
    assert calls[-1]["runs_already_stored"] == stored
    assert calls[-1]["runs_this_call"] == N_RUNS - stored
    xr.testing.assert_identical(xr.open_zarr(store).load(), reference)


@pytest.mark.slow
def test_figures_and_summary_of_a_paired_sweep(reference, tmp_path):
    from formation_blocks.analysis.sweep import (
        format_summary,
        paired_table,
        runs_table,
        write_figures,
    )

    table = runs_table(reference)
    pairs = paired_table(table, json.loads(reference.attrs["axes"]))
    assert len(pairs) == N_RUNS // 2  # every run has its partner without correction
    np.testing.assert_array_equal(pairs["gains.k1x"], table["gains.k1x"][: N_RUNS // 2])
    names = write_figures(reference, table, tmp_path)
    assert "distribution_J_total.png" in names and "sensitivity_gains_k1x.png" in names
    assert "sensitivity_correction_enabled.png" not in names  # drawn as the pairing instead
    text = format_summary(reference, table, names)
    share = pairs["lower"].mean()
    assert (
        f"the correction lowers J_total in {int(pairs['lower'].sum())} ({100 * share:.1f} %)"
        in text
    )
    # the conventions come from formation_blocks.core.conventions; the swept ones say which axis
    from formation_blocks.core.conventions import ENTRIES

    assert f"| `E9_gravity_unit` | {ENTRIES['E9'].text} |" in text
    assert (
        "| `C6_limits_velocity` | varies with `correction.limits_velocity`: "
        'limits_velocity = "point", "zero" |' in text
    )
    assert "| `C7_qp_timing` | varies with `correction.enabled`:" in text
    assert "varies with `gains.k1x`" not in text  # a gain changes no convention


@pytest.mark.slow
def test_sweep_figures_and_summary_are_written_all_or_nothing(tmp_path):
    from formation_blocks.analysis.sweep import run_sweep

    small = {"fixed": {"run.duration": 0.6}, "grid": {"correction.enabled": [True, False]}}
    out = tmp_path / "out"
    run_sweep(small, out, workers=1)
    summary = (out / "summary.md").read_text()
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert "distribution_J_total.png" in figures and summary.startswith("#")

    def broken(ds, table, folder):  # a study that fails after writing some of its products
        (folder / "findings.json").write_text("{}")
        (folder / "figures" / "extra.png").write_bytes(b"")
        raise RuntimeError("the study failed")

    with pytest.raises(RuntimeError, match="the study failed"):
        run_sweep(small, out, resume=True, workers=1, extra=broken)
    assert (out / "summary.md").read_text() == summary  # the old products, untouched
    assert sorted(p.name for p in (out / "figures").iterdir()) == figures
    assert not (out / "findings.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary folder left
    assert bool(xr.open_zarr(out / "results.zarr")["done"].all())


# --------------------------------------------------------------------------- real Dask processes


@pytest.fixture
def dask_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes on the loopback interface."""
    from formation_blocks.analysis.sweep import dask_processes

    with dask_processes(2, folder=tmp_path) as (address, workers):
        yield address, workers


@pytest.mark.slow
def test_local_cluster_sweep_matches_the_in_process_one(reference, tmp_path):
    """The default path of a big sweep: a LocalCluster of real worker processes, run with
    the sweep's Dask settings, gives the dataset of this process, every run once."""
    ds = sweep(SPEC, tmp_path, workers=2)
    call = json.loads((tmp_path / "sweep.json").read_text())["calls"][-1]
    assert call["mode"] == "LocalCluster" and call["workers"] == 2
    assert call["worker_processes"] == 2  # two processes ran chunks
    assert call["runs_this_call"] == N_RUNS
    xr.testing.assert_identical(ds.load(), reference)


@pytest.mark.slow  # over 10 s
def test_a_sweep_leaves_dask_configured_as_it_found_it(tmp_path):
    """In a fresh process (distributed not imported yet), a LocalCluster sweep's Dask
    settings are undone afterwards, and Dask's own defaults are still there."""
    code = f"""
import dask
from formation_blocks.sweeps.runner import sweep
spec = {SPEC!r}
spec["random"] = {{}}
sweep(spec, {str(tmp_path)!r}, workers=2)
assert dask.config.get("distributed.worker.profile.enabled") is True
assert dask.config.get("distributed.client.direct-to-workers") is None
print("ok")
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False)  # fmt: skip
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


@pytest.mark.slow  # a fresh process starting two local clusters
def test_local_workers_keep_glibcs_malloc_thresholds():
    """Dask spawns workers with MALLOC_TRIM_THRESHOLD_=65536 (a fresh mapping and page
    faults for every array of a batch); a sweep's local cluster does not. A fresh process,
    so that no earlier cluster left the variable in this one's environment."""
    code = """
import os, dask
from distributed import Client
from formation_blocks.sweeps import dask as sweeps
def env():
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")
os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
with dask.config.set(sweeps.DASK_CONFIG):
    cluster = sweeps._local_cluster(1)
with Client(cluster) as client:
    print("sweep", set(client.run(env).values()))
cluster.close()
cluster = sweeps._local_cluster(1)  # Dask's defaults: the variable is set
with Client(cluster) as client:
    print("dask", set(client.run(env).values()))
cluster.close()
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert lines[-2:] == ["sweep {None}", "dask {'65536'}"], done.stdout


# full-length runs, one per chunk: the sweep is still under way well after its 2nd run is
# stored, however fast the engine gets (with SPEC's 0.6 s runs it could end between two polls)
KILL_SPEC = {**SPEC, "fixed": {"run.duration": 12.0}, "chunk_size": 1,
             "random": {**SPEC["random"], "samples": 6}}  # fmt: skip
KILL_RUNS = 24


@pytest.mark.slow  # over 10 s
def test_scheduler_sweep_survives_a_killed_worker_and_matches(dask_cluster, tmp_path):
    address, workers = dask_cluster
    reference = sweep(KILL_SPEC, tmp_path / "reference", workers=1).load()
    assert reference.sizes["run"] == KILL_RUNS
    tmp_path = tmp_path / "killed"
    store = tmp_path / "results.zarr"
    killed = {}

    def kill_one_worker_mid_sweep():
        deadline = time.monotonic() + 240
        while _done_count(store) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        killed["at"] = _done_count(store)
        workers[0].kill()

    killer = threading.Thread(target=kill_one_worker_mid_sweep, daemon=True)
    killer.start()
    ds = sweep(KILL_SPEC, tmp_path, scheduler=address)
    killer.join(30)
    assert workers[0].poll() is not None, "the worker was not killed"
    assert killed["at"] < KILL_RUNS, "the worker was killed after the sweep had finished"
    calls = json.loads((tmp_path / "sweep.json").read_text())["calls"]
    assert calls[-1]["mode"] == "scheduler" and calls[-1]["runs_this_call"] == KILL_RUNS
    # every run once, none lost, and the same dataset as in this process
    xr.testing.assert_identical(ds.load(), reference)


# --------------------------------------------------------------------------- command line


def test_study_registry_lists_the_feedback_study():
    from formation_blocks.analysis.cli import build_parser
    from formation_blocks.analysis.study import STUDIES

    assert "feedback" in [s.name for s in STUDIES]
    args = build_parser().parse_args(["study", "feedback", "--out", "x", "--workers", "1"])
    assert args.study == "feedback" and args.workers == 1


def test_cli_reports_a_bad_sweep_in_one_line(tmp_path, capsys):
    from formation_blocks.analysis.cli import main

    file = tmp_path / "bad.toml"
    file.write_text('[grid]\n"graph.seed" = [1, 2]\n[fixed]\n"graph.kind" = "erdos_renyi"\n')
    assert main(["sweep", str(file), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "cannot change the result" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "results.zarr").exists()


def test_the_issue_example_file_and_its_literal_form():
    root = Path(__file__).resolve().parents[1]
    spec = load_sweep(root / "examples" / "sweep.toml")
    assert len(spec) == 2 * 2 * 20
    seeds = spec.axis_values()["graph.seed"]
    assert min(seeds) >= 0 and max(seeds) <= 1000 and len(set(seeds)) > 10
    # the issue's text as written, on the thesis base (ideal links, the 6-vehicle tree):
    literal = (root / "examples" / "sweep.toml").read_text()
    literal = literal.replace('"links.mode" = "networked"\n"graph.kind" = "erdos_renyi"\n', "")
    with pytest.raises(SweepError, match="graph.seed"):
        load_sweep(tomllib.loads(literal))


# --------------------------------------------------------------------------- batches


def test_a_batched_chunk_equals_run_formation_per_run():
    """Runs of one structure run as one batch of parameter columns; each equals its own run.

    The columns vary every kind of parameter (Table 5.2's vehicle constants and
    gains, kp and the QP weights, kappa, the shape's r_rel_i, the manoeuvre's
    scale trajectory_scale); one run's kappa is
    past RK4's limit and is refused inside the batch without touching the others.
    """
    from formation_blocks.engine.model import compile_stats
    from formation_blocks.sweeps import store as sweeps
    from formation_blocks.sweeps import worker

    spec = load_sweep(
        {
            "fixed": {"run.duration": 1.0},
            "grid": {"correction.enabled": [True, False], "links.kappa": [100.0, 400.0]},
            "random": {
                "samples": 3,
                "seed": 2,
                "gains.k1x": {"uniform": [0.8, 1.6]},
                "vehicle.m": {"uniform": [0.4, 0.5]},
                "vehicle.theta_max": {"uniform": [0.05, 0.1]},
                "correction.kp": {"loguniform": [30.0, 300.0]},
                "correction.h3": {"uniform": [0.5, 2.0]},
                "formation.s_min": {"uniform": [-3.0, -1.5]},
                "trajectory.scale": {"uniform": [0.25, 2.0]},
            },
        }
    )
    store = sweeps._Store(Path("unused.zarr"), spec, resume=False)
    task = store.task(0, len(spec))
    worker._MODELS.clear()
    before = compile_stats()["models"]
    out = run_chunk(task)
    assert compile_stats()["models"] - before == 2  # one model per correction setting
    values = spec.axis_values()
    for i, text in enumerate(out["scenario"]):
        scenario = Scenario.from_dict(tomllib.loads(text))
        if values["links.kappa"][i] == 400.0:
            assert out["status"][i] == "diverged" and "stability limit" in out["error"][i]
            with pytest.raises(Exception) as err:
                scenario.run(warn=False)
            assert str(err.value) == out["error"][i]  # the same message as alone
            continue
        alone = scenario.run(warn=False).metrics
        assert out["status"][i] == alone["status"]
        for key in ("J_total", "max_position_error", "max_limit_violation", "J_ref"):
            assert out["scalars"][key][i] == pytest.approx(alone[key], rel=1e-12, abs=1e-14)
        np.testing.assert_allclose(out["per_vehicle"]["J_r"][i], alone["J_r"], rtol=1e-12)
        assert out["scalars"]["qp_infeasible_steps"][i] == alone["qp_infeasible_steps"]
    for enabled in (True, False):  # the columns did change the runs
        mine = [
            out["scalars"]["J_total"][i]
            for i in range(len(spec))
            if values["correction.enabled"][i] == enabled and values["links.kappa"][i] == 100.0
        ]
        assert len(set(mine)) == 3


def test_identical_runs_of_a_chunk_run_once():
    """Replicates, and QP weights of runs without the correction (inert), are simulated once."""
    from formation_blocks.sweeps import store as sweeps

    spec = load_sweep(
        {
            "fixed": {"run.duration": 0.6},
            "replicates": 2,
            "grid": {"correction.enabled": [True, False], "correction.h1": [1.0, 3.0]},
        }
    )
    store = sweeps._Store(Path("unused.zarr"), spec, resume=False)
    out = run_chunk(store.task(0, len(spec)))
    assert out["simulated"] == 3  # h1 = 1 and 3 with the correction, one run without
    J = out["scalars"]["J_total"]
    assert J[0] == J[1] and J[2] == J[3] and len(set(J[4:])) == 1
    alone = Scenario.from_dict(tomllib.loads(out["scenario"][7])).run(warn=False)
    assert "h1 = 3.0" in out["scenario"][7] and J[7] == alone.metrics["J_total"]


def test_governor_runs_batch_their_gains_and_limits_and_equal_their_own_runs():
    """The governors declare kp, kd, the QP weights and the limits' vehicle constants as
    params (the mpc plan's corridor too): runs of one governor differing in them share
    one compiled model, and each equals its own Scenario.run."""
    from formation_blocks.engine.model import compile_stats
    from formation_blocks.sweeps import store as sweeps
    from formation_blocks.sweeps import worker

    spec = load_sweep(
        {
            "fixed": {"run.duration": 0.6},
            "grid": {"correction.kind": ["anti_windup", "per_vehicle", "mpc"]},
            "random": {
                "samples": 2,
                "seed": 4,
                "correction.kp": {"loguniform": [30.0, 300.0]},
                "correction.h3": {"uniform": [0.5, 2.0]},
                "vehicle.theta_max": {"uniform": [0.05, 0.1]},
            },
        }
    )
    store = sweeps._Store(Path("unused.zarr"), spec, resume=False)
    worker._MODELS.clear()
    before = compile_stats()["models"]
    out = run_chunk(store.task(0, len(spec)))
    assert out["simulated"] == len(spec)
    # one model per governor, whatever the values of the columns
    assert compile_stats()["models"] - before == 3
    for i, text in enumerate(out["scenario"]):
        alone = Scenario.from_dict(tomllib.loads(text)).run(warn=False).metrics
        assert out["status"][i] == alone["status"]
        for key in ("J_total", "max_position_error", "max_limit_violation", "J_ref"):
            assert out["scalars"][key][i] == pytest.approx(alone[key], rel=1e-12, abs=1e-14)
        assert out["scalars"]["qp_infeasible_steps"][i] == alone["qp_infeasible_steps"]
    kinds = spec.axis_values()["correction.kind"]
    for kind in ("anti_windup", "per_vehicle", "mpc"):  # the columns did change the runs
        J = [out["scalars"]["J_total"][i] for i in range(len(spec)) if kinds[i] == kind]
        assert len(set(J)) == 2


@pytest.mark.slow
def test_sweep_on_a_cluster_object_connects_with_its_security(reference, tmp_path):
    """A study's shared local cluster is passed as the object and reached with its own TLS
    credentials; its bare address, without them, is refused in one line."""
    import dask
    import distributed  # noqa: F401 - its defaults first

    from formation_blocks.sweeps.dask import DASK_CONFIG, _local_cluster

    with dask.config.set(DASK_CONFIG):
        cluster = _local_cluster(2)
    try:
        address = cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        ds = sweep(SPEC, tmp_path / "a", scheduler=cluster)
        call = json.loads((tmp_path / "a" / "sweep.json").read_text())["calls"][-1]
        assert call["mode"] == "scheduler" and call["scheduler"] == address
        xr.testing.assert_identical(ds.load(), reference)
        with pytest.raises(SweepError, match="names no CA file and client certificate"):
            sweep(SPEC, tmp_path / "b", scheduler=address)
    finally:
        cluster.close()


# --------------------------------------------------------------------------- a lazy plan

LAZY = {
    "replicates": 2,
    "fixed": {"links.mode": "networked"},
    "grid": {"gains.k1x": [0.2, 0.3, 0.35], "correction.enabled": [True, False],
             "links.delay": [{"uniform": [0, 2]}, 1]},
    "random": {"samples": 3, "seed": 4, "gains.k2x": {"uniform": [0.1, 0.2]}},
}  # fmt: skip


def test_run_i_is_computed_from_its_number_as_the_listing_orders_it():
    """Grid outermost (file order, last key fastest), then the sample, then the replicate."""
    import itertools

    spec = load_sweep(LAZY)
    draws = spec.draws()
    listed = [
        {**dict(zip([a.name for a in spec.grid], point)), "gains.k2x": draws["gains.k2x"][s],
         "sample": s, "replicate": r}
        for point in itertools.product(*(a.values for a in spec.grid))
        for s in range(spec.samples)
        for r in range(spec.replicates)
    ]  # fmt: skip
    assert list(spec.iter_runs()) == listed and len(listed) == len(spec) == 72
    assert [spec.run_values(i) for i in (0, 37, 71)] == [listed[0], listed[37], listed[71]]
    for values in (spec.axis_values(), spec.axis_arrays()):
        for name in values:
            assert list(values[name]) == [run[name] for run in listed], name


def test_the_plan_hash_is_the_hash_of_the_listed_plan():
    import hashlib
    import json

    spec = load_sweep(LAZY)
    common = json.dumps({"base": spec.base, "trace_step": spec.trace_step,
                         "axes": [a.name for a in spec.axes]}, sort_keys=True, default=str)  # fmt: skip
    listed = hashlib.sha256((common + "\n" + "\n".join(spec.run_plan())).encode()).hexdigest()
    ordered, as_set = spec.plan_hashes()
    assert ordered == listed
    swapped = load_sweep({**LAZY, "grid": dict(reversed(list(LAZY["grid"].items())))})
    other_ordered, other_set = swapped.plan_hashes()
    assert other_ordered != ordered and other_set == as_set  # the same runs, numbered otherwise


def test_a_huge_plan_is_never_listed():
    """10^9 runs are refused before any run is listed; a plan of 10^5 runs is hashed, and
    any of its runs found, in a few kB of memory (its listing takes megabytes)."""
    import tracemalloc

    values = [0.2 + i / 1000 for i in range(10)]
    huge = {
        "grid": {f"gains.k{c}{a}": values for c in "12" for a in "xyz"}
        | {f"vehicle.{k}": [0.4 + i / 100 for i in range(10)] for k in ("m", "Ixx", "Iyy")}
    }
    tracemalloc.start()
    with pytest.raises(SweepError, match=r"1e\+09 runs"):
        load_sweep(huge)
    spec = load_sweep({"grid": {k: v for k, v in list(huge["grid"].items())[:4]}})
    assert len(spec) == 10**4
    tracemalloc.reset_peak()
    spec.plan_hashes()
    last = spec.run_values(len(spec) - 1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 2**18, f"{peak / 2**20:.2f} MiB to hash the plan"
    assert all(last[a.name] == values[-1] for a in spec.grid)
    assert spec.run_values(999)["gains.k1x"] == values[0]  # the first axis changes slowest
    assert spec.run_values(1000)["gains.k1x"] == values[1]
