"""Benchmarks of the compiled engine: ``formation-blocks bench --out DIR``.

Measured in one run on this machine and reported as ratios (never asserted
by a test):

1. The thesis scenario (n = 6, 12 s, correction on): the engine against
   ``ct.input_output_response`` on the same python-control model, and against
   a plain numpy RK4 loop that calls the same compiled right-hand side once per
   stage (the baseline shows what fusing a step into one CasADi call buys; it
   retypes no equation).
2. Swarm scaling, n = 10, 100, 1000: grid formation, seeded Erdos-Renyi
   spanning tree, full framework with correction, 12 s simulated with the
   default step, outputs reported every 0.1 s, best of two runs. Each size
   runs in its own process so its peak memory is its own.
3. The correction QP: microseconds per solve by CasADi plugin.

Writes ``bench.json`` and ``bench.md`` into DIR.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from . import InputError, atomic_output_dir, die_with_parent, write_json

__all__ = ["add_arguments", "main", "thesis_benchmark", "swarm_point", "run"]

SIZES = (10, 100, 1000)


def _machine() -> dict:
    import casadi
    import control

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "control": control.__version__,
        "casadi": casadi.__version__,
        "numpy": np.__version__,
    }


def _numpy_rk4(model, timepts, x0, dt):
    """Baseline: RK4 in a Python loop, one call of the compiled RHS per stage."""
    x = np.array(x0, dtype=float)
    u = np.zeros(model.ninputs)
    ticks = int(round((timepts[1] - timepts[0]) / dt))
    out = [x.copy()]
    for t0 in timepts[:-1]:
        for j in range(ticks):
            t = t0 + j * dt
            k1 = model.rhs(t, x, u)
            k2 = model.rhs(t + dt / 2, x + dt / 2 * k1, u)
            k3 = model.rhs(t + dt / 2, x + dt / 2 * k2, u)
            k4 = model.rhs(t + dt, x + dt * k3, u)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out).T


def thesis_benchmark(ct_horizon: float = 12.0, repeat: int = 3) -> dict:
    """Item 1: engine vs ``ct.input_output_response`` vs the numpy RK4 baseline."""
    import control as ct

    import formation_blocks as fb
    from formation_blocks.engine import DEFAULT_DT, compile_model

    timepts = np.linspace(0.0, 12.0, 1201)
    sys_ = fb.formation_system(correction=True)
    x0 = sys_.initial_state

    start = time.perf_counter()
    model = compile_model(sys_)
    fb.simulate(sys_, timepts)
    first = time.perf_counter() - start
    engine = []
    for _ in range(repeat):
        start = time.perf_counter()
        resp = fb.simulate(sys_, timepts)
        engine.append(time.perf_counter() - start)
    t_engine = min(engine)

    start = time.perf_counter()
    X = _numpy_rk4(model, timepts, x0, DEFAULT_DT)
    t_numpy = time.perf_counter() - start
    agree_numpy = float(np.abs(X - resp.states).max())

    steps = int(round(ct_horizon / 0.01))
    t_ct_pts = timepts[: steps + 1]
    start = time.perf_counter()
    ref = ct.input_output_response(
        sys_, t_ct_pts, 0.0, x0, solve_ivp_kwargs={"rtol": 1e-6, "atol": 1e-8}
    )
    t_ct = time.perf_counter() - start
    agree_ct = float(np.abs(ref.states - resp.states[:, : steps + 1]).max())
    t_engine_same = t_engine * ct_horizon / 12.0
    return {
        "dt": DEFAULT_DT,
        "engine_s": t_engine,
        "engine_first_call_s": first,
        "numpy_rk4_s": t_numpy,
        "ct_input_output_response_s": t_ct,
        "ct_horizon_s": ct_horizon,
        "speedup_vs_ct": t_ct / t_engine_same,
        "speedup_vs_numpy_rk4": t_numpy / t_engine,
        "max_state_difference_vs_ct": agree_ct,
        "max_state_difference_vs_numpy_rk4": agree_numpy,
        "target_speedup_vs_ct": 50,
        "target_engine_s": 0.1,
    }


def swarm_point(n: int, seed: int = 1, dt: float | None = None) -> dict:
    """Item 2, one size (run in a fresh process by :func:`run`)."""
    import formation_blocks as fb
    from formation_blocks.engine import DEFAULT_DT, compile_model

    start = time.perf_counter()
    graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=seed)
    diagram = fb.formation_diagram(shape=fb.grid(n), graph=graph, correction=True)
    t_build = time.perf_counter() - start
    start = time.perf_counter()
    compile_model(diagram)
    t_compile = time.perf_counter() - start
    timepts = np.linspace(0.0, 12.0, 121)  # reported every 0.1 s; integrated every dt
    walls = []
    for _ in range(2):  # best of two: the first also pays one-time loading
        start = time.perf_counter()
        resp = fb.simulate(diagram, timepts, dt=dt)
        walls.append(time.perf_counter() - start)
    t_sim = min(walls)
    step = dt or DEFAULT_DT
    steps = int(round(12.0 / step))
    finite = bool(np.all(np.isfinite(resp.states)))
    return {
        "n": n,
        "build_s": t_build,
        "compile_s": t_compile,
        "simulate_s": t_sim,
        "real_time_factor": 12.0 / t_sim,
        "us_per_vehicle_step": t_sim / (n * steps) * 1e6,
        "dt": step,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "finite": finite,
        "nstates": diagram.nstates,
    }


def _swarm(n: int, dt: float | None) -> dict:
    cmd = [sys.executable, "-m", "formation_blocks.analysis.bench", "--swarm-point", str(n)]
    if dt:
        cmd += ["--dt", str(dt)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return {"n": n, "error": done.stderr.strip().splitlines()[-1:] or ["failed"]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(out_dir, sizes=SIZES, ct_horizon: float = 12.0, dt: float | None = None) -> dict:
    """All three items; writes ``bench.json`` and ``bench.md``.

    ``out_dir`` is checked before the first measurement (an unwritable folder
    fails at once) and written atomically (:func:`analysis.atomic_output_dir`).
    """
    from .benchmark_reference_qp import format_table, qp_benchmark

    if dt is not None and not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise InputError(f"dt = {dt!r}: the engine step must be a positive time in s")
    with atomic_output_dir(out_dir, products=("bench.json", "bench.md")) as tmp:
        result = {"machine": _machine(), "thesis": thesis_benchmark(ct_horizon)}
        result["swarm"] = [_swarm(n, dt) for n in sizes]
        good = {p["n"]: p for p in result["swarm"] if "error" not in p}
        if 100 in good and 1000 in good:
            result["time_ratio_1000_over_100"] = good[1000]["simulate_s"] / good[100]["simulate_s"]
        result["qp_us_per_solve"] = qp_benchmark(cases=300, repeat=3)
        text = format_report(result) + "\n\n" + format_table(result["qp_us_per_solve"])
        write_json(Path(tmp) / "bench.json", result)
        (Path(tmp) / "bench.md").write_text(text + "\n")
    print(text)
    return result


def format_report(result: dict) -> str:
    """The benchmark tables as markdown."""
    m, t = result["machine"], result["thesis"]
    lines = [
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, "
        f"python-control {m['control']}, CasADi {m['casadi']}",
        "",
        "| thesis run (n = 6, 12 s, correction) | wall [s] | engine is faster by |",
        "|---|---|---|",
        f"| engine (RK4, dt = {t['dt']} s) | {t['engine_s']:.3f} | 1 |",
        f"| numpy RK4 loop, same compiled RHS | {t['numpy_rk4_s']:.3f} | "
        f"{t['speedup_vs_numpy_rk4']:.1f}x |",
        f"| ct.input_output_response ({t['ct_horizon_s']:g} s simulated) | "
        f"{t['ct_input_output_response_s']:.2f} | {t['speedup_vs_ct']:.0f}x |",
        "",
        f"Largest state difference, engine vs ct.input_output_response: "
        f"{t['max_state_difference_vs_ct']:.2e}; first engine call (compile + run): "
        f"{t['engine_first_call_s']:.2f} s.",
        "",
        "| n | build [s] | compile [s] | simulate 12 s [s] | real-time factor | "
        "us per vehicle-step | peak RSS [MiB] |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in result["swarm"]:
        if "error" in p:
            lines.append(f"| {p['n']} | failed: {p['error']} | | | | | |")
            continue
        lines.append(
            f"| {p['n']} | {p['build_s']:.2f} | {p['compile_s']:.2f} | {p['simulate_s']:.2f} | "
            f"{p['real_time_factor']:.2f} | {p['us_per_vehicle_step']:.2f} | "
            f"{p['peak_rss_mib']:.0f} |"
        )
    if "time_ratio_1000_over_100" in result:
        lines += ["", f"time(1000) / time(100) = {result['time_ratio_1000_over_100']:.1f}"]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder for bench.json, bench.md")
    parser.add_argument(
        "--sizes", default=",".join(map(str, SIZES)), help="swarm sizes, comma separated"
    )
    parser.add_argument(
        "--ct-horizon",
        type=float,
        default=12.0,
        help="seconds simulated by ct.input_output_response (12 = the whole run)",
    )
    parser.add_argument("--dt", type=float, default=None, help="engine step [s]")


def main(args: argparse.Namespace) -> int:
    try:
        sizes = tuple(int(s) for s in str(args.sizes).split(",") if s.strip())
    except ValueError:
        raise InputError(f"--sizes {args.sizes!r}: expected integers like 10,100,1000") from None
    if not sizes or min(sizes) < 1:
        raise InputError("--sizes: give at least one positive swarm size")
    if not (0 < args.ct_horizon <= 12):
        raise InputError("--ct-horizon must be in (0, 12] s")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise InputError(f"--dt {args.dt!r}: the engine step must be a positive time in s")
    result = run(args.out, sizes=sizes, ct_horizon=args.ct_horizon, dt=args.dt)
    failed = [p["n"] for p in result["swarm"] if "error" in p]
    if failed:
        print(
            f"formation-blocks bench: swarm sizes {failed} failed (see bench.md)", file=sys.stderr
        )
        return 1
    return 0


if __name__ == "__main__":
    cli = argparse.ArgumentParser()
    cli.add_argument("--swarm-point", type=int, required=True)
    cli.add_argument("--dt", type=float, default=None)
    ns = cli.parse_args()
    die_with_parent(os.getppid())  # a measurement point never outlives the benchmark
    print(json.dumps(swarm_point(ns.swarm_point, dt=ns.dt)))
