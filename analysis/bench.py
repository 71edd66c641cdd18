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
   default step, outputs reported every 0.1 s, best of three warm runs. Each size
   runs in its own process so its peak memory is its own.
3. The correction QP: microseconds per solve by CasADi plugin.
4. The C floor (:mod:`formation_blocks.analysis.cfloor`): a hand-written C
   implementation of the same equations (ideal links, no QP), built here with
   the system C compiler and run in the same bench, with its vectorised twin
   (``formation_floor_simd.c``, glibc's vector sine); each engine time above is
   reported beside both as a ratio of CPU times (``time.process_time`` for the
   engine, ``CLOCK_PROCESS_CPUTIME_ID`` inside the floor), so load from other
   processes on a shared machine distorts the ratio far less than wall time.
5. ``governors``: the thesis run extended to 20 s with every reference
   governor, engine CPU time against the thesis controller's (the
   MPC within 3x).
6. ``error_check``: the run's integration-error check on against off (thesis,
   and n = 1000 in its own process), CPU, interleaved in one process.
7. ``ct_parity``: every system of the peer suite (``tests/test_peer_python_control.py``
   of the source checkout): fb's first call and its best warm call against
   ``ct.input_output_response`` on the same system, CPU time.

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
import tempfile
import time
from pathlib import Path

import numpy as np

from . import InputError, atomic_output_dir, die_with_parent, write_json
from .bench_checks import (
    _error_points,
    ct_parity_benchmark,
    error_check_point,
    format_ct_parity,
    format_error_check,
)
from .bench_floor import (  # noqa: F401  (_floor_beside: tests reach it from here)
    TARGETS,
    _floor_beside,
    floor_benchmark,
    floor_targets,
    format_floor_report,
)
from .bench_reuse import params_reuse_benchmark, user_block_speed_benchmark
from .bench_run import format_run_cost, run_cost_benchmark
from .bench_sweep import (
    SWEEP_RSS_RUNS,
    SWEEP_RUNS,
    format_sweep,
    sweep_benchmark,
    sweep_breakdown,
    sweep_rss_point,
)

__all__ = [
    "add_arguments",
    "main",
    "thesis_benchmark",
    "swarm_point",
    "floor_benchmark",
    "run",
    "governors_benchmark",
    # the parts that live in their own modules, importable from here as before
    "TARGETS",
    "floor_targets",
    "format_floor_report",
    "params_reuse_benchmark",
    "user_block_speed_benchmark",
    "sweep_benchmark",
    "sweep_breakdown",
    "sweep_rss_point",
    "format_sweep",
]

SIZES = (10, 100, 1000, 3000)
SWARM_REPEATS = 3
"""Warm runs of each swarm size and of its floor; the best counts (best of 3).
A single run at n = 1000 or 3000 moves by 20-30 % on a 2-core machine between runs."""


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
    P = model.param_vector()  # the parameters, resolved once for the run
    ticks = int(round((timepts[1] - timepts[0]) / dt))
    out = [x.copy()]
    for t0 in timepts[:-1]:
        for j in range(ticks):
            t = t0 + j * dt
            k1 = model.rhs(t, x, u, P)
            k2 = model.rhs(t + dt / 2, x + dt / 2 * k1, u, P)
            k3 = model.rhs(t + dt / 2, x + dt / 2 * k2, u, P)
            k4 = model.rhs(t + dt, x + dt * k3, u, P)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out).T


def thesis_benchmark(ct_horizon: float = 12.0, repeat: int = 3) -> dict:
    """Item 1: engine vs ``ct.input_output_response`` vs the numpy RK4 baseline."""
    import control as ct

    import formation_blocks as fb
    from formation_blocks.engine.model import DEFAULT_DT, compile_model

    timepts = np.linspace(0.0, 12.0, 1201)
    sys_ = fb.formation_system(correction=True)
    x0 = sys_.initial_state

    start = time.perf_counter()
    model = compile_model(sys_)
    # build the compiled step once, as a sweep does when the model gets hot (engine
    # CSTEP_BUILD_STEPS); the runs below load it, as any later process would
    compile_model(sys_, simd=True).simulate(timepts, initial_state=x0)
    fb.simulate(sys_, timepts, initial_state=x0)
    first = time.perf_counter() - start
    engine, engine_cpu = [], []
    for _ in range(repeat):
        start, cpu = time.perf_counter(), time.process_time()
        resp = fb.simulate(sys_, timepts, initial_state=x0)
        engine.append(time.perf_counter() - start)
        engine_cpu.append(time.process_time() - cpu)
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
        "engine_cpu_s": min(engine_cpu),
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


def swarm_point(n: int, seed: int = 1, dt: float | None = None, floor: str | None = None) -> dict:
    """Item 2, one size (run in a fresh process by :func:`run`).

    ``floor``: path of the built C floor, run on the same diagram afterwards
    (item 4); its child process does not count in this process's peak RSS.
    """
    import formation_blocks as fb
    from formation_blocks.engine.model import DEFAULT_DT, compile_model

    start, cpu = time.perf_counter(), time.process_time()
    graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=seed)
    diagram = fb.formation_diagram(shape=fb.grid(n), graph=graph, correction=True)
    t_build, cpu_build = time.perf_counter() - start, time.process_time() - cpu
    start, cpu = time.perf_counter(), time.process_time()
    compile_model(diagram)
    t_compile, cpu_compile = time.perf_counter() - start, time.process_time() - cpu
    timepts = np.linspace(0.0, 12.0, 121)  # reported every 0.1 s; integrated every dt
    walls, cpus = [], []
    for _ in range(1 + SWARM_REPEATS):  # the first also pays one-time loading
        start, cpu = time.perf_counter(), time.process_time()
        resp = fb.simulate(diagram, timepts, dt=dt, initial_state=diagram.info["initial_state"])
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    t_sim = min(walls)
    step = dt or DEFAULT_DT
    steps = int(round(12.0 / step))
    finite = bool(np.all(np.isfinite(resp.states)))
    point = {
        "n": n,
        "build_s": t_build,
        "compile_s": t_compile,
        "build_cpu_s": cpu_build,
        "compile_cpu_s": cpu_compile,
        "simulate_s": t_sim,
        "simulate_cpu_s": min(cpus),
        # build + compile + what the first call pays beyond a warm one (the integrator)
        "setup_s": t_build + t_compile + max(walls[0] - min(walls[1:]), 0.0),
        "setup_cpu_s": cpu_build + cpu_compile + max(cpus[0] - min(cpus[1:]), 0.0),
        "real_time_factor": 12.0 / t_sim,
        "us_per_vehicle_step": t_sim / (n * steps) * 1e6,
        "dt": step,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "finite": finite,
        "nstates": diagram.nstates,
    }
    if floor:
        point.update(_floor_beside(floor, diagram, resp, min(cpus), steps, len(timepts) - 1))
    return point


def _swarm(n: int, dt: float | None, floor: str | None = None) -> dict:
    cmd = [sys.executable, "-m", "formation_blocks.analysis.bench", "--swarm-point", str(n)]
    if dt:
        cmd += ["--dt", str(dt)]
    if floor:
        cmd += ["--floor", floor]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return {"n": n, "error": done.stderr.strip().splitlines()[-1:] or ["failed"]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def governors_benchmark(repeat: int = 3, duration: float = 20.0) -> dict:
    """Item 4: each governor on the thesis run extended to 20 s, CPU time per run.

    Compiled once per governor (first call, reported), then the best of
    ``repeat`` runs in ``time.process_time``; ``ratio`` is against ``thesis``.
    """
    import formation_blocks as fb
    from formation_blocks.blocks.governors import GOVERNOR_KINDS

    timepts = np.linspace(0.0, duration, int(round(duration / 0.01)) + 1)
    out: dict = {"duration_s": duration, "kinds": {}}
    for kind in GOVERNOR_KINDS:
        diagram = fb.formation_diagram(correction=kind)
        start = time.process_time()
        fb.simulate(diagram, timepts, initial_state=diagram.info["initial_state"])
        first = time.process_time() - start
        best = float("inf")
        for _ in range(repeat):
            start = time.process_time()
            fb.simulate(diagram, timepts, initial_state=diagram.info["initial_state"])
            best = min(best, time.process_time() - start)
        out["kinds"][kind] = {"first_call_cpu_s": first, "cpu_s": best}
    base = out["kinds"]["thesis"]["cpu_s"]
    for entry in out["kinds"].values():
        entry["ratio_to_thesis"] = entry["cpu_s"] / base
    out["target_ratio_mpc"] = 3.0
    return out


KEY_GROUPS = ("engine", "error_check", "ct_parity", "run_cost", "swarm_large", "sweep_cost", "all")
"""``--keys``: ``engine`` measures only the engine keys (thesis, floor, swarm,
targets); ``error_check`` only the error check's cost; ``ct_parity`` only fb against
python-control on the peer systems; ``run_cost`` only one ``run_formation`` against its
integration alone (:mod:`formation_blocks.analysis.bench_run`); ``swarm_large`` only the
swarm points of :data:`LARGE_SIZES` (each in its own process, beside the C floors; not
part of ``all``); ``sweep_cost`` only what a sweep costs beyond its runs, every process
counted (:mod:`formation_blocks.analysis.bench_sweep_cost`; ``--sweep-runs`` runs, not part
of ``all``); ``all`` (default) every other item."""

LARGE_SIZES = (10_000, 100_000)
"""Swarm sizes of the key ``swarm_large`` (``--large-sizes``)."""


def large_swarm_benchmark(sizes=LARGE_SIZES, dt: float | None = None) -> dict:
    """The swarm points of ``sizes``, each in its own process, beside the C floors.

    Parameters
    ----------
    sizes : sequence of int
        Numbers of vehicles.
    dt : float, optional
        The engine step.

    Returns
    -------
    dict
        ``swarm`` (one :func:`swarm_point` per size, or its error), ``exponents``
        (simulate CPU between successive sizes) and the load average before each.
    """
    from . import cfloor

    points, loads = [], []
    with tempfile.TemporaryDirectory(prefix="formation_floor_") as floor_dir:
        try:
            exe = cfloor.build(floor_dir)["exe"]
            try:
                cfloor.build(floor_dir, "simd")
            except cfloor.FloorUnavailable:
                pass
        except cfloor.FloorUnavailable:
            exe = None
        for n in sizes:
            loads.append(os.getloadavg()[0] if hasattr(os, "getloadavg") else None)
            points.append(_swarm(n, dt, exe))
    good = [p for p in points if "error" not in p]
    exponents = {
        f"{a['n']}->{b['n']}": float(
            np.log(b["simulate_cpu_s"] / a["simulate_cpu_s"]) / np.log(b["n"] / a["n"])
        )
        for a, b in zip(good, good[1:], strict=False)
    }
    return {"swarm": points, "exponents": exponents, "load_average_before": loads}


def format_large_swarm(result: dict) -> str:
    """The ``swarm_large`` key as markdown."""
    lines = [
        "| n | load before | setup CPU [s] | simulate CPU [s] | floor CPU [s] | simulate / floor "
        "| peak RSS [MiB] |",
        "|---|---|---|---|---|---|---|",
    ]
    for p, load in zip(result["swarm"], result["load_average_before"], strict=True):
        where = f"{load:.2f}" if load is not None else "-"
        if "error" in p:
            lines.append(f"| {p['n']} | {where} | failed: {p['error']} | | | | |")
            continue
        floor = f"{p['floor_cpu_s']:.3f}" if "floor_cpu_s" in p else "-"
        ratio = f"{p['simulate_over_floor']:.2f}" if "simulate_over_floor" in p else "-"
        lines.append(
            f"| {p['n']} | {where} | {p['setup_cpu_s']:.2f} | {p['simulate_cpu_s']:.3f} | "
            f"{floor} | {ratio} | {p['peak_rss_mib']:.0f} |"
        )
    for span, value in result["exponents"].items():
        lines.append(f"\nsimulate exponent n = {span}: {value:.3f}")
    return "\n".join(lines)


SWEEP_COST_RUNS = 200
"""Runs of the sweeps of key ``sweep_cost`` when ``--sweep-runs`` is 0."""


def run(
    out_dir,
    sizes=SIZES,
    ct_horizon: float = 12.0,
    dt: float | None = None,
    sweep_runs: tuple[int, int] = (SWEEP_RUNS, SWEEP_RSS_RUNS),
    keys: str = "all",
    large_sizes=LARGE_SIZES,
) -> dict:
    """All items (or only the engine keys); writes ``bench.json`` and ``bench.md``.

    ``out_dir`` is checked before the first measurement (an unwritable folder
    fails at once) and written atomically (:func:`analysis.atomic_output_dir`).
    ``sweep_runs`` = (runs of the sweep benchmark, 0 to skip it; runs of the
    sweep whose peak memory is measured). ``keys`` is one of :data:`KEY_GROUPS`.
    """
    from .benchmark_reference_qp import format_table, qp_benchmark

    if dt is not None and not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise InputError(f"dt = {dt!r}: the engine step must be a positive time in s")
    if keys not in KEY_GROUPS:
        raise InputError(f"keys = {keys!r}: choose one of {', '.join(KEY_GROUPS)}")
    with atomic_output_dir(out_dir, products=("bench.json", "bench.md")) as tmp:
        if keys in ("error_check", "ct_parity", "run_cost", "swarm_large", "sweep_cost"):
            result = {"machine": _machine(), "swarm": []}
            if keys == "sweep_cost":
                from .bench_sweep_cost import format_sweep_cost, sweep_cost

                result["sweep_cost"] = sweep_cost(sweep_runs[0] or SWEEP_COST_RUNS)
                text = format_sweep_cost(result["sweep_cost"])
            elif keys == "error_check":
                result["error_check"] = _error_points()
                text = format_error_check(result["error_check"])
            elif keys == "run_cost":
                result["run_cost"] = run_cost_benchmark()
                text = format_run_cost(result["run_cost"])
            elif keys == "swarm_large":
                result["swarm_large"] = large_swarm_benchmark(large_sizes, dt)
                result["swarm"] = result["swarm_large"]["swarm"]
                text = format_large_swarm(result["swarm_large"])
            else:
                result["ct_parity"] = ct_parity_benchmark()
                text = format_ct_parity(result["ct_parity"])
            write_json(Path(tmp) / "bench.json", result)
            (Path(tmp) / "bench.md").write_text(text + "\n")
            print(text)
            return result
        with tempfile.TemporaryDirectory(prefix="formation_floor_") as floor_dir:
            result = {"machine": _machine(), "thesis": thesis_benchmark(ct_horizon)}
            result["floor"] = floor_benchmark(floor_dir, result["thesis"])
            exe = result["floor"].get("exe")
            result["swarm"] = [_swarm(n, dt, exe) for n in sizes]
        result["floor"].pop("exe", None)
        good = {p["n"]: p for p in result["swarm"] if "error" not in p}
        if 100 in good and 1000 in good:
            result["time_ratio_1000_over_100"] = good[1000]["simulate_s"] / good[100]["simulate_s"]
        result["targets"] = floor_targets(result)
        if keys == "engine":
            text = format_report(result) + "\n\n" + format_floor_report(result)
            write_json(Path(tmp) / "bench.json", result)
            (Path(tmp) / "bench.md").write_text(text + "\n")
            print(text)
            return result
        result["params_reuse"] = params_reuse_benchmark()
        result["user_block_speed"] = user_block_speed_benchmark()
        result["qp_us_per_solve"] = qp_benchmark(cases=300, repeat=3)
        result["governors"] = governors_benchmark()
        result["error_check"] = _error_points()
        result["run_cost"] = run_cost_benchmark()
        try:
            result["ct_parity"] = ct_parity_benchmark()
        except InputError:  # an installed package without the source checkout's tests
            result["ct_parity"] = {}
        text = format_report(result) + "\n\n" + format_floor_report(result)
        text += "\n\n" + format_table(result["qp_us_per_solve"])
        text += "\n\n" + format_governors(result["governors"])
        text += "\n\n" + format_error_check(result["error_check"])
        text += "\n\n" + format_run_cost(result["run_cost"])
        if result["ct_parity"]:
            text += "\n\n" + format_ct_parity(result["ct_parity"])
        if sweep_runs[0] > 0:
            result["sweep"] = sweep_benchmark(*sweep_runs)
            text += "\n\n" + format_sweep(result["sweep"])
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
    lines += _params_report(result)
    return "\n".join(lines)


def format_governors(result: dict) -> str:
    """Item 4 as a markdown table."""
    lines = [
        f"| reference governor (thesis run, {result['duration_s']:g} s) | CPU [s] | "
        "first call [s] | vs thesis |",
        "|---|---|---|---|",
    ]
    for kind, e in result["kinds"].items():
        lines.append(
            f"| {kind} | {e['cpu_s']:.3f} | {e['first_call_cpu_s']:.2f} | "
            f"{e['ratio_to_thesis']:.2f}x |"
        )
    return "\n".join(lines)


def _params_report(result: dict) -> list[str]:
    """Lines for the parameter-reuse keys (parameter reuse, user blocks), when measured."""
    lines = []
    if "params_reuse" in result:
        p = result["params_reuse"]
        lines += [
            "",
            f"params_reuse: {p['sets']} gain sets on one compiled thesis model: "
            f"{p['per_run_new_params_s']:.3f} s per run with new values, "
            f"{p['per_run_same_params_s']:.3f} s repeating the same (ratio "
            f"{p['ratio_new_over_same']:.3f}); compiles caused: {p['models_compiled']} models, "
            f"{p['integrators_compiled']} integrators.",
        ]
    if "user_block_speed" in result:
        lines += ["", "| plain-nlsys loop | engine [s] | ct.input_output_response [s] | ratio |",
                  "|---|---|---|---|"]  # fmt: skip
        for name in ("steering", "cruise_pi"):
            u = result["user_block_speed"][name]
            lines.append(
                f"| {name} | {u['engine_s']:.3f} | {u['ct_input_output_response_s']:.3f} | "
                f"{u['ratio_ct_over_engine']:.2f} |"
            )
    return lines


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
    parser.add_argument(
        "--keys",
        choices=KEY_GROUPS,
        default="all",
        help="engine: only the engine keys (thesis, floor, swarm, targets); error_check: "
        "the integration-error check's cost; ct_parity: fb against python-control on the "
        "peer systems; run_cost: one run_formation against its integration alone; "
        "sweep_cost: a sweep's CPU per run, every process counted (--sweep-runs runs); all: "
        "every item",
    )
    parser.add_argument(
        "--large-sizes",
        default=",".join(map(str, LARGE_SIZES)),
        help="swarm sizes of --keys swarm_large, comma separated (each its own process)",
    )
    parser.add_argument(
        "--sweep-runs",
        type=int,
        default=SWEEP_RUNS,
        help="runs of the sweep benchmark (key sweep; 0 skips it)",
    )
    parser.add_argument(
        "--sweep-rss-runs",
        type=int,
        default=SWEEP_RSS_RUNS,
        help="runs of the sweep whose peak memory is measured",
    )


def main(args: argparse.Namespace) -> int:
    try:
        sizes = tuple(int(s) for s in str(args.sizes).split(",") if s.strip())
    except ValueError:
        raise InputError(f"--sizes {args.sizes!r}: expected integers like 10,100,1000") from None
    if not sizes or min(sizes) < 1:
        raise InputError("--sizes: give at least one positive swarm size")
    from formation_blocks.run import MAX_VEHICLES

    if max(sizes) > MAX_VEHICLES:
        raise InputError(
            f"--sizes: n = {max(sizes)} is more than the {MAX_VEHICLES} vehicles supported "
            f"(about {0.5 * max(sizes) / 1024:,.0f} GiB to build)"
        )
    try:
        large = tuple(
            int(s) for s in str(getattr(args, "large_sizes", "")).split(",") if s.strip()
        )
    except ValueError:
        raise InputError(
            f"--large-sizes {args.large_sizes!r}: expected integers like 10000,100000"
        ) from None
    if not large or min(large) < 1:
        raise InputError("--large-sizes: give at least one positive swarm size")
    if not (0 < args.ct_horizon <= 12):
        raise InputError("--ct-horizon must be in (0, 12] s")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise InputError(f"--dt {args.dt!r}: the engine step must be a positive time in s")
    result = run(
        args.out,
        sizes=sizes,
        ct_horizon=args.ct_horizon,
        dt=args.dt,
        sweep_runs=(args.sweep_runs, args.sweep_rss_runs),
        keys=getattr(args, "keys", "all"),
        large_sizes=large,
    )
    failed = [p["n"] for p in result["swarm"] if "error" in p]
    if failed:
        print(
            f"formation-blocks bench: swarm sizes {failed} failed (see bench.md)", file=sys.stderr
        )
        return 1
    return 0


if __name__ == "__main__":
    cli = argparse.ArgumentParser()
    cli.add_argument("--swarm-point", type=int)
    cli.add_argument("--error-point", type=int)
    cli.add_argument("--sweep-rss", type=int)
    cli.add_argument("--dt", type=float, default=None)
    cli.add_argument("--floor", default=None)
    ns = cli.parse_args()
    die_with_parent(os.getppid())  # a measurement point never outlives the benchmark
    if ns.sweep_rss:
        print(json.dumps(sweep_rss_point(ns.sweep_rss)))
    elif ns.error_point:
        print(json.dumps(error_check_point(ns.error_point, repeat=3)))
    else:
        print(json.dumps(swarm_point(ns.swarm_point, dt=ns.dt, floor=ns.floor)))
