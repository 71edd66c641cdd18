"""Bench key ``sweep_cost``: what a sweep costs beyond its runs, every process counted.

``formation-blocks bench --keys sweep_cost --out DIR [--sweep-runs N]`` measures, in one
bench run and as ratios (the machine may be shared; the load average is printed
beside every number):

- the integration of one thesis run with correction (``CompiledModel.integrator``,
  best of five, with the compiled step a long sweep's workers use, and interpreted);
- ``formation-blocks sweep`` of ``N`` thesis runs with random gains, run as a user runs
  it (a child process), once in one process (``--workers 1``) and once on the local
  cluster (``--workers 2``): the CPU of every process (the command itself from its
  start, imports included, plus the fork server and workers of its cluster, as the
  command records them in ``sweep.json``), per run and over the integration;
- the command's own CPU outside the runs' execution (imports, the sweep's validation,
  the store), a ``--resume`` of the finished sweep whose figures are drawn already, and
  ``formation-blocks --help``.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["format_sweep_cost", "sweep_cost"]

TARGET_PER_RUN = 1.3
"""A sweep run's CPU, every process counted, over the integration of one run."""
TARGET_WALL_1000 = 30.0
"""Wall time of a 1000-run thesis sweep on an idle two-core machine [s]."""


def _load() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:  # pragma: no cover - not POSIX
        return float("nan")


def _spec_text(runs: int) -> str:
    return (
        'base = "thesis"\n[random]\n'
        f"samples = {runs}\nseed = 1\n"
        '"gains.k1x" = { uniform = [0.2, 0.4] }\n"gains.k2x" = { uniform = [0.3, 0.6] }\n'
        '"gains.k1y" = { uniform = [0.2, 0.4] }\n"gains.k2y" = { uniform = [0.3, 0.6] }\n'
        '"correction.kp" = { loguniform = [30.0, 300.0] }\n'
    )


def _subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux), so that the CPU
    of every process a command starts (a fork server it does not wait for, that
    server's workers) reaches this process's ``RUSAGE_CHILDREN``."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # SUBREAPER
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return False


def _reap(timeout: float = 30.0) -> None:
    """Wait for the descendants a command left behind (they end with it)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.05)


def _command(args: list[str], cwd: Path) -> dict:
    """Run ``formation-blocks ARGS``; its wall time, and the CPU of it and of every process
    under it (with :func:`_subreaper`; without it, of those it waited for)."""
    counted = _subreaper()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = _load()
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "formation_blocks.analysis.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - start
    if counted:
        _reap()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"formation-blocks {' '.join(args)}: {done.stderr.strip()[-500:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "every_process": counted,
        "load_before": load,
        "load_after": _load(),
    }


def _integration(repeat: int = 5) -> dict:
    """CPU of the integration alone of one thesis run with correction (best of ``repeat``)."""
    import formation_blocks as fb
    from formation_blocks.engine.model import compile_model

    timepts = np.linspace(0.0, 12.0, 1201)
    out = {}
    for kind, simd in (("compiled", True), ("interpreted", False)):
        diagram = fb.formation_diagram(correction=True)
        model = compile_model(diagram, simd=simd)
        x0 = diagram.info["initial_state"]
        U, P = np.zeros((model.ninputs, timepts.size)), model.param_vector()
        step = model.integrator(timepts)
        step(x0, U, P)  # built or loaded once
        times = []
        for _ in range(repeat):
            start = time.process_time()
            step(x0, U, P)
            times.append(time.process_time() - start)
        out[f"{kind}_cpu_s"] = min(times)
    out["load"] = _load()
    return out


def sweep_cost(runs: int = 200) -> dict:
    """Measure key ``sweep_cost`` (see the module docstring).

    Parameters
    ----------
    runs : int
        Runs of the measured sweeps (the thesis scenario, random gains).

    Returns
    -------
    dict
        ``integration``; per mode (``in_process``, ``local_cluster``) the command's
        wall and CPU, the CPU of every process per run and its ratio to the compiled
        integration, its CPU outside the execution; ``resume`` and ``help``; the load
        averages.
    """
    out: dict = {"runs": runs, "integration": _integration()}
    base = out["integration"]["compiled_cpu_s"]
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        folder = Path(tmp)
        (folder / "s.toml").write_text(_spec_text(runs))
        for mode, workers in (("in_process", "1"), ("local_cluster", "2")):
            run = _command(
                ["sweep", "s.toml", "--out", mode, "--workers", workers, "--no-figures"], folder
            )
            call = json.loads((folder / mode / "sweep.json").read_text())["calls"][-1]
            total = call["cpu_seconds_since_process_start"] + call["cpu_seconds_child_processes"]
            run.update(
                mode=call["mode"],
                workers=call.get("workers", 1),
                cpu_all_processes_s=total,
                cpu_runs_in_workers_s=call["worker_cpu_seconds"],
                cpu_setup_s=call["cpu_seconds_since_process_start"]
                - call["cpu_seconds_this_process"],
                per_run_cpu_s=total / runs,
                per_run_over_integration=total / runs / base,
                execute_wall_s=call["wall_seconds"],
            )
            out[mode] = run
        resume = ["sweep", "s.toml", "--out", "in_process", "--resume"]
        _command(resume, folder)  # draws the figures the sweep left out
        out["resume"] = _command(resume, folder)  # nothing to run, nothing to draw
        out["help"] = _command(["--help"], folder)
    out["target_per_run_over_integration"] = TARGET_PER_RUN
    return out


def format_sweep_cost(r: dict) -> str:
    """Key ``sweep_cost`` as markdown (each number with the load average at the time)."""
    i = r["integration"]
    lines = [
        f"Sweep cost ({r['runs']} thesis runs with correction and random gains; every "
        "process's CPU counted; `load` is the 1-minute load average before / after):",
        "",
        f"- integration of one run alone: {1e3 * i['compiled_cpu_s']:.1f} ms compiled, "
        f"{1e3 * i['interpreted_cpu_s']:.1f} ms interpreted (load {i['load']:.1f})",
        "",
        "| command | wall | CPU, all processes | per run | per run / integration | "
        "the command's own CPU outside the runs | load |",
        "|---|---|---|---|---|---|---|",
    ]
    for mode in ("in_process", "local_cluster"):
        m = r[mode]
        lines.append(
            f"| `sweep --workers {m['workers']}` ({m['mode']}) | {m['wall_s']:.1f} s | "
            f"{m['cpu_all_processes_s']:.1f} s | {1e3 * m['per_run_cpu_s']:.1f} ms | "
            f"{m['per_run_over_integration']:.2f} (target <= "
            f"{r['target_per_run_over_integration']:g}) | {m['cpu_setup_s']:.1f} s | "
            f"{m['load_before']:.1f} / {m['load_after']:.1f} |"
        )
    for key, label in (("resume", "`sweep --resume`, finished"), ("help", "`--help`")):
        m = r[key]
        lines.append(
            f"| {label} | {m['wall_s']:.2f} s | {m['cpu_s']:.2f} s | | | | "
            f"{m['load_before']:.1f} / {m['load_after']:.1f} |"
        )
    return "\n".join(lines)
