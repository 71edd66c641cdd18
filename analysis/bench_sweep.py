"""The sweep benchmark: a thesis sweep with random gains, and where one run's CPU goes.

Key ``sweep`` of ``formation-blocks bench`` (:mod:`formation_blocks.analysis.bench`).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["sweep_benchmark", "sweep_breakdown", "sweep_rss_point", "format_sweep"]

SWEEP_RUNS = 1000
SWEEP_RSS_RUNS = 10000


def _sweep_spec(runs: int, duration: float = 12.0) -> dict:
    """The thesis scenario (n = 6, correction on) with random gains: ``runs`` runs."""
    return {
        "name": f"bench-{runs}",
        "base": "thesis",
        "fixed": {"run.duration": duration},
        "random": {
            "samples": runs,
            "seed": 1,
            "gains.k1x": {"uniform": [0.2, 0.4]},
            "gains.k2x": {"uniform": [0.3, 0.6]},
            "gains.k1y": {"uniform": [0.2, 0.4]},
            "gains.k2y": {"uniform": [0.3, 0.6]},
            "correction.kp": {"loguniform": [30.0, 300.0]},
        },
    }


def sweep_breakdown(duration: float = 12.0, repeat: int = 3) -> dict:
    """Where the CPU time of one thesis run goes (n = 6, correction on and off).

    Per setting, best of ``repeat``: building and compiling the model; the
    integration alone (``CompiledModel.integrator``: RK4, four right-hand
    sides a step, each solving the correction QP when it is on); the outputs
    at the output instants (one more QP each); the metrics (``measure_run``);
    the step check that every run makes before its first step
    (``CompiledModel.check_step``: the Jacobian at the start, and the proof
    that the step is within RK4's stability region).

    Parameters
    ----------
    duration : float
        Simulated time [s].
    repeat : int
        Measurements per part (the best is kept).

    Returns
    -------
    dict
        ``correction_on`` / ``correction_off`` (CPU seconds per part),
        ``qp_solves_per_run``, ``qp_us_per_solve_in_run``, ``qp_share_of_simulate``.
    """
    import formation_blocks as fb
    from formation_blocks.engine.model import compile_model
    from formation_blocks.run import measure_run

    def best(fun):
        times = []
        for _ in range(repeat):
            start = time.process_time()
            fun()
            times.append(time.process_time() - start)
        return min(times)

    timepts = np.linspace(0.0, duration, int(round(duration / 0.01)) + 1)
    steps = timepts.size - 1
    out: dict = {"duration_s": duration, "output_instants": timepts.size}
    for correction in (True, False):
        diagram = fb.formation_diagram(correction=correction)
        model = compile_model(diagram)
        x0 = diagram.info["initial_state"]
        trajectory = model.integrator(timepts)
        U, P = np.zeros((model.ninputs, timepts.size)), model.param_vector()
        trajectory(x0, U, P)
        response = model.simulate(timepts, initial_state=x0)
        entry = {
            "build_compile_cpu_s": best(
                lambda c=correction: compile_model(fb.formation_diagram(correction=c))
            ),
            "integrate_cpu_s": best(lambda f=trajectory, x=x0, u=U, p=P: f(x, u, p)),
            "simulate_cpu_s": best(lambda m=model, x=x0: m.simulate(timepts, initial_state=x)),
            "metrics_cpu_s": best(lambda r=response, d=diagram: measure_run(r, d, warn=False)),
            "step_check_cpu_s": best(lambda m=model, x=x0, p=P: m.check_step(timepts, p, x)),
        }
        entry["outputs_cpu_s"] = entry["simulate_cpu_s"] - entry["integrate_cpu_s"]
        out["correction_on" if correction else "correction_off"] = entry
    on, off = out["correction_on"], out["correction_off"]
    # the RK4 stages; an instant's outputs reuse its step's first stage, the last one solves
    out["qp_solves_per_run"] = 4 * steps + 1
    qp = (on["simulate_cpu_s"] - off["simulate_cpu_s"]) / out["qp_solves_per_run"]
    out["qp_us_per_solve_in_run"] = 1e6 * qp
    out["qp_share_of_simulate"] = 1.0 - off["simulate_cpu_s"] / on["simulate_cpu_s"]
    return out


def sweep_benchmark(
    runs: int = SWEEP_RUNS, rss_runs: int = SWEEP_RSS_RUNS, scheduler: bool = True
) -> dict:
    """Key ``sweep``: a sweep of the thesis run with random gains.

    Measures, in one bench run: one ``run_formation`` (best of three, wall and
    CPU); where a run's CPU goes (:func:`sweep_breakdown`); a ``runs``-run
    sweep on the default local cluster (wall, CPU of the workers and of this
    process, store writes); the same sweep through ``--scheduler`` against a
    real ``dask scheduler`` with as many ``dask worker`` processes, and
    whether it gives the identical dataset; and, in a fresh process, the peak
    RSS of a ``rss_runs``-run sweep (its runs shortened to 1 s so that it fits
    a bench run; the store streams either way; 0 skips it). The machine may be
    shared: the CPU ratios are the robust numbers.
    """
    import tempfile

    import xarray as xr

    import formation_blocks as fb
    from formation_blocks.sweeps.runner import sweep

    from .sweep import dask_processes

    single, single_cpu = [], []
    for _ in range(3):
        w, c = time.perf_counter(), time.process_time()
        fb.run_formation(correction=True)
        single.append(time.perf_counter() - w)
        single_cpu.append(time.process_time() - c)
    out: dict = {"run_formation_s": min(single), "run_formation_cpu_s": min(single_cpu)}
    out["breakdown"] = sweep_breakdown()
    with tempfile.TemporaryDirectory() as tmp:
        w, c = time.perf_counter(), time.process_time()
        sweep(_sweep_spec(runs), Path(tmp) / "s", progress=False)
        wall, driver_cpu = time.perf_counter() - w, time.process_time() - c
        info = json.loads((Path(tmp) / "s" / "sweep.json").read_text())["calls"][-1]
        if scheduler:
            with dask_processes(info.get("workers", 1)) as (address, _):
                w = time.perf_counter()
                sweep(_sweep_spec(runs), Path(tmp) / "d", scheduler=address, progress=False)
                out["scheduler_wall_s"] = time.perf_counter() - w
            local = xr.open_zarr(Path(tmp) / "s" / "results.zarr").load()
            remote = xr.open_zarr(Path(tmp) / "d" / "results.zarr").load()
            out["scheduler_identical"] = bool(local.identical(remote))
    out.update(
        runs=runs,
        wall_s=wall,
        workers=info.get("workers", 1),
        mode=info["mode"],
        chunk_size=info["chunk_size"],
        worker_cpu_s=info["worker_cpu_seconds"],
        driver_cpu_s=driver_cpu,
        store_write_s=info["store_write_seconds"],
        store_share=info["store_write_seconds"] / wall,
        per_run_wall_s=wall / runs,
        per_run_cpu_s=(info["worker_cpu_seconds"] + driver_cpu) / runs,
        per_run_worker_cpu_s=info["worker_cpu_seconds"] / runs,
        load_average=os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        target_wall_s=30.0,
        target_per_run_share=0.2,
        target_store_share=0.1,
    )
    out["per_run_wall_over_run_formation"] = out["per_run_wall_s"] / out["run_formation_s"]
    out["per_run_cpu_over_run_formation"] = out["per_run_cpu_s"] / out["run_formation_cpu_s"]
    if rss_runs > 0:
        cmd = [
            sys.executable, "-m", "formation_blocks.analysis.bench", "--sweep-rss", str(rss_runs)
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode == 0:
            out["rss"] = json.loads(done.stdout.strip().splitlines()[-1])
        else:
            out["rss"] = {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    return out


def sweep_rss_point(runs: int) -> dict:
    """Peak RSS of a ``runs``-run sweep (1 s runs), this process and its largest worker."""
    import tempfile

    from formation_blocks.sweeps.runner import sweep

    with tempfile.TemporaryDirectory() as tmp:
        w = time.perf_counter()
        sweep(_sweep_spec(runs, duration=1.0), Path(tmp) / "s", progress=False)
        wall = time.perf_counter() - w
        size = sum(f.stat().st_size for f in (Path(tmp) / "s").rglob("*") if f.is_file())
    return {
        "runs": runs,
        "duration_s": 1.0,
        "wall_s": wall,
        "driver_peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "largest_worker_peak_rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        / 1024,
        "store_mib": size / 2**20,
        "target_peak_rss_mib": 2048,
    }


def format_sweep(s: dict) -> str:
    """The ``sweep`` key as markdown."""
    load = s.get("load_average")
    lines = [
        f"Sweep of the thesis run with random gains ({s['runs']} runs, n = 6, 12 s, "
        f"correction on; {s['mode']}, {s['workers']} workers"
        + (f"; load average {load:.1f} at the end" if load is not None else "")
        + "):",
        "",
        "| measure | value | target |",
        "|---|---|---|",
        f"| wall | {s['wall_s']:.1f} s | <= {s['target_wall_s']:g} s |",
        f"| one run_formation (wall / CPU) | {s['run_formation_s']:.3f} s / "
        f"{s['run_formation_cpu_s']:.3f} s | |",
        f"| per run in the sweep, CPU (workers + driver) | {1e3 * s['per_run_cpu_s']:.1f} ms "
        f"({1e3 * s['per_run_worker_cpu_s']:.1f} + "
        f"{1e3 * s['driver_cpu_s'] / s['runs']:.1f}) | |",
        f"| per run in the sweep, CPU / run_formation CPU | "
        f"{s['per_run_cpu_over_run_formation']:.2f} | <= {s['target_per_run_share']:g} |",
        f"| per run in the sweep, wall / run_formation wall | "
        f"{s['per_run_wall_over_run_formation']:.2f} | |",
        f"| store writes / wall | {100 * s['store_share']:.1f} % | < "
        f"{100 * s['target_store_share']:.0f} % |",
    ]
    if "scheduler_identical" in s:
        lines.append(
            f"| same sweep via --scheduler (real dask scheduler + workers) | "
            f"{s['scheduler_wall_s']:.1f} s, dataset "
            f"{'identical' if s['scheduler_identical'] else 'DIFFERENT'} | identical |"
        )
    rss = s.get("rss", {})
    if "error" in rss:
        lines.append(f"| peak RSS, big sweep | failed: {rss['error']} | |")
    elif rss:
        lines.append(
            f"| peak RSS, {rss['runs']}-run sweep of {rss['duration_s']:g} s runs (driver / "
            f"largest worker) | {rss['driver_peak_rss_mib']:.0f} / "
            f"{rss['largest_worker_peak_rss_mib']:.0f} MiB (store {rss['store_mib']:.0f} MiB, "
            f"{rss['wall_s']:.0f} s) | < 2048 MiB |"
        )
    b = s.get("breakdown")
    if b:
        on, off = b["correction_on"], b["correction_off"]
        lines += [
            "",
            f"Where one thesis run's CPU goes (correction on / off; {b['qp_solves_per_run']} "
            f"QP solves a run: 4 per RK4 step, whose first also gives the outputs, + 1 for the "
            f"last instant, "
            f"{b['qp_us_per_solve_in_run']:.1f} us each; the QP is "
            f"{100 * b['qp_share_of_simulate']:.0f} % of the simulation):",
            "",
            "| part | correction on | correction off |",
            "|---|---|---|",
        ]
        for key, label in (
            ("build_compile_cpu_s", "build + compile the model"),
            ("step_check_cpu_s", "step check (CompiledModel.check_step)"),
            ("integrate_cpu_s", "integration (RK4)"),
            ("outputs_cpu_s", "outputs at the output instants"),
            ("metrics_cpu_s", "metrics (measure_run)"),
        ):
            if key in on:
                lines.append(f"| {label} | {1e3 * on[key]:.1f} ms | {1e3 * off[key]:.1f} ms |")
        lines.append(
            f"| per run in the sweep (worker CPU) | {1e3 * s['per_run_worker_cpu_s']:.1f} ms | |"
        )
    return "\n".join(lines)
