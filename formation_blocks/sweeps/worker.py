"""What a worker runs: one chunk of a sweep's runs (:func:`run_chunk`), its runs
batched on the compiled models it keeps."""

from __future__ import annotations

import contextlib
import io
import json
import os
import time
import warnings
from dataclasses import replace
from typing import Any

import numpy as np

from formation_blocks.run import _json, execute
from formation_blocks.sweeps.plan import (
    SCALE_KEY,
    _trajectory_of,
    build_scenario,
    scenario_tables,
    scenario_toml,
)

__all__ = ["run_chunk"]

# --------------------------------------------------------------------------- running


def _metric_arrays(metrics: dict, n: int) -> tuple[dict, dict]:
    scalars, per_vehicle = {}, {}
    for key, value in metrics.items():
        if key == "status":
            continue
        if isinstance(value, bool | np.bool_):
            scalars[key] = float(value)
        elif isinstance(value, int | float | np.integer | np.floating):
            scalars[key] = value
        elif isinstance(value, list | tuple | np.ndarray):
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):  # records, not numbers (a run's fault events)
                continue
            if arr.shape == (n,):
                per_vehicle[key] = arr
    return scalars, per_vehicle


def _prepare(base, overrides) -> dict:
    """Build and validate one run's scenario; a run that cannot be built is recorded.

    A run of a ``trajectory.scale`` axis also keeps the trajectory it scales
    and the factor (``_scaled_from``), so that its run plan can make the
    factor a parameter column.
    """
    out: dict[str, Any] = {"error": "", "scalars": {}, "per_vehicle": {}}
    try:
        scenario = build_scenario(base, overrides)
        out["scenario"] = scenario_toml(scenario.to_dict())
        if SCALE_KEY in overrides:
            unscaled = scenario_tables(base, {k: v for k, v in overrides.items()
                                              if k != SCALE_KEY})  # fmt: skip
            table = json.dumps(unscaled.get("trajectory", {}), sort_keys=True)
            out["_scaled_from"] = (_trajectory_of(table), float(overrides[SCALE_KEY]))
    except Exception as err:  # noqa: BLE001 - a run that cannot be built is recorded
        out.update(status="failed", error=f"{type(err).__name__}: {err}", scenario="")
        return out
    out["_scenario"] = scenario
    return out


def _record(out: dict, response, metrics: dict, n: int, trace_times, nveh: int) -> None:
    """A finished run's metrics and thinned traces into ``out`` (one run of a chunk)."""
    from formation_blocks.metrics import position_errors, signal

    out["status"] = metrics["status"]
    out["scalars"], out["per_vehicle"] = _metric_arrays(metrics, n)
    time_ = np.asarray(response.time)
    lag = signal(response, "xi_r", 6) - signal(response, "xi_c", 6)
    out["final_lag"] = lag[:, -1]
    idx = np.rint(np.asarray(trace_times) / (time_[1] - time_[0])).astype(int)
    ok = idx < time_.size
    pos = np.full((nveh, len(trace_times)), np.nan)
    pos[:n, ok] = position_errors(response).sum(axis=1)[:, idx[ok]]
    lag_t = np.full((6, len(trace_times)), np.nan)
    lag_t[:, ok] = lag[:, idx[ok]]
    out["position_error"], out["reference_lag"] = pos, lag_t


def _record_failure(out: dict, err: BaseException) -> None:
    from formation_blocks.engine.model import RunStatus, SimulationError

    if isinstance(err, SimulationError):
        out.update(status=RunStatus.DIVERGED.value, error=str(err))
    else:
        out.update(status="failed", error=f"{type(err).__name__}: {err}")


# --------------------------------------------------------------------------- batches
#
# A sweep's runs go through the one run path (formation_blocks.run.execute): each
# run is its scenario's RunPlan (Scenario.run_plan), whose structure key leaves
# out the values the model may take as python-control params. Runs of one
# structure share one compiled model, kept by the worker for its next chunks;
# which values really are columns of the batch the run path reads from the model.

BATCH_MODELS = 4
"""Compiled models a worker keeps (least recently used dropped): one per structure."""


class _Models(dict):
    """The worker's compiled models by structure, at most :data:`BATCH_MODELS` of them."""

    def __setitem__(self, key, value) -> None:
        super().__setitem__(key, value)
        while len(self) > BATCH_MODELS:
            del self[next(iter(self))]


_MODELS = _Models()


def run_chunk(task: dict) -> dict:
    """Run one chunk of a sweep (a Dask task): ``task`` -> arrays for the store.

    ``task`` holds ``start``, ``stop``, ``base``, ``overrides`` (one dict per
    run), ``trace_times`` and ``vehicles``. Each run is built and validated
    from its scenario tables; runs that share a structure (their run plans')
    are simulated as one batch of one compiled model (kept by the worker for
    the next chunk), identical runs once; each run is measured as
    :func:`~formation_blocks.run.run_formation` measures it, and a run
    that fails is recorded with its error without stopping the others.
    ``task["batch"] = False`` runs every run alone, on a model of its own.

    Parameters
    ----------
    task : dict
        One chunk, as the sweep's scheduler builds it.

    Returns
    -------
    dict
        Numpy arrays (one row per run), the chunk's CPU seconds and how many
        runs it simulated (``simulated``: identical runs count once).
    """
    cpu0 = time.process_time()
    nveh, times = task["vehicles"], np.asarray(task["trace_times"])
    runs = [_prepare(task["base"], ov) for ov in task["overrides"]]
    live = [r for r in runs if "_scenario" in r]
    # CasADi prints a failing function's every input through sys.stderr (100-300 lines of
    # matrices); the run's error is recorded in one line, so that print is dropped here.
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        plans = [r["_scenario"].run_plan(r.get("_scaled_from")) for r in live]
        if not task.get("batch", True):  # every run alone, a model of its own
            plans = [replace(p, params={}, structure=None) for p in plans]
        results = execute(plans, warn=False, models=_MODELS if task.get("batch", True) else None)
    for r, result in zip(live, results, strict=True):
        if isinstance(result, BaseException):
            _record_failure(r, result)
            continue
        try:
            _record(r, result.response, result.metrics, r["_scenario"].n, times, nveh)
        except Exception as err:  # noqa: BLE001 - recorded with its error, not dropped
            _record_failure(r, err)
    simulated = len({(p.structure, _json(p.params)) for p in plans}) if plans else 0
    count = len(runs)
    scal_keys = sorted({k for r in runs for k in r["scalars"]})
    veh_keys = sorted({k for r in runs for k in r["per_vehicle"]})
    out: dict[str, Any] = {
        "start": task["start"],
        "stop": task["stop"],
        "status": np.array([r["status"] for r in runs], dtype=object),
        "error": np.array([r["error"] for r in runs], dtype=object),
        "scenario": np.array([r.get("scenario", "") for r in runs], dtype=object),
        "final_lag": np.full((count, 6), np.nan),
        "position_error": np.full((count, nveh, times.size), np.nan, dtype=np.float32),
        "reference_lag": np.full((count, 6, times.size), np.nan, dtype=np.float32),
        "scalars": {k: np.full(count, np.nan) for k in scal_keys},
        "per_vehicle": {k: np.full((count, nveh), np.nan) for k in veh_keys},
    }
    for i, r in enumerate(runs):
        for k, v in r["scalars"].items():
            out["scalars"][k][i] = v
        for k, v in r["per_vehicle"].items():
            out["per_vehicle"][k][i, : v.size] = v
        if "final_lag" in r:
            out["final_lag"][i] = r["final_lag"]
            out["position_error"][i] = r["position_error"]
            out["reference_lag"][i] = r["reference_lag"]
    out["cpu_seconds"] = time.process_time() - cpu0
    out["simulated"] = simulated
    out["pid"] = os.getpid()
    return out
