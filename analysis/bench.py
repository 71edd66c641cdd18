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

__all__ = [
    "add_arguments",
    "main",
    "thesis_benchmark",
    "swarm_point",
    "floor_benchmark",
    "run",
    "governors_benchmark",
]

SIZES = (10, 100, 1000, 3000)
SWARM_REPEATS = 3
"""Warm runs of each swarm size and of its floor; the best counts (best of 3).
A single run at n = 1000 or 3000 moves by 20-30 % on a 2-core machine between runs."""
SWEEP_RUNS = 1000
SWEEP_RSS_RUNS = 10000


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


def params_reuse_benchmark(sets: int = 50, duration: float = 12.0) -> dict:
    """``sets`` gain sets on one compiled thesis model (correction on).

    Per-run CPU time with new parameter values against a repeated run with
    the same values, and how many compiles the new values caused (0 after
    the first: the parameters are inputs of the compiled functions).
    """
    import formation_blocks as fb
    from formation_blocks.engine.model import compile_model, compile_stats

    diagram = fb.formation_diagram(correction=True)
    x0 = diagram.info["initial_state"]
    timepts = np.linspace(0.0, duration, int(round(duration / 0.01)) + 1)
    before = compile_stats()
    model = compile_model(diagram)
    model.simulate(timepts, initial_state=x0)
    rng = np.random.default_rng(9)
    gain_sets = [
        {"k1z": float(k1z), "kp": float(kp), "kd": float(kd), "kappa": float(kappa)}
        for k1z, kp, kd, kappa in zip(
            rng.uniform(60, 140, sets), rng.uniform(60, 140, sets), rng.uniform(10, 20, sets),
            rng.uniform(50, 150, sets), strict=True,
        )
    ]  # fmt: skip
    new, same, j_total = [], [], []
    for params in gain_sets:  # interleaved, so machine load hits both alike
        start = time.process_time()
        resp = model.simulate(timepts, initial_state=x0, params=params)
        new.append(time.process_time() - start)
        start = time.process_time()
        model.simulate(timepts, initial_state=x0)
        same.append(time.process_time() - start)
        j_total.append(float(fb.run_metrics(resp, warn=False)["J_total"]))
    after = compile_stats()
    return {
        "sets": sets,
        "per_run_new_params_s": float(np.mean(new)),
        "per_run_same_params_s": float(np.mean(same)),
        "ratio_new_over_same": float(np.mean(new) / np.mean(same)),
        "models_compiled": after["models"] - before["models"],
        "integrators_compiled": after["integrators"] - before["integrators"],
        "J_total_range": [min(j_total), max(j_total)],
        "target_ratio_max": 1.10,
    }


def _steering():
    """python-control examples/steering-gainsched.py, the kinematic car in closed loop."""
    import control as ct

    def vehicle_update(t, x, u, params):
        a, b, maxsteer = 1.5, 3.0, 0.5
        delta = np.clip(u[1], -maxsteer, maxsteer)
        alpha = np.arctan2(a * np.tan(delta), b)
        return np.array(
            [u[0] * np.cos(x[2] + alpha), u[0] * np.sin(x[2] + alpha), (u[0] / a) * np.sin(alpha)]
        )

    vehicle = ct.nlsys(vehicle_update, None, states=3, inputs=("v", "delta"),
                       outputs=("x", "y", "theta"), name="vehicle")  # fmt: skip

    def control_output(t, x, u, params):
        longpole, latpole = -2.0, -1.0
        xd, yd, thetad, vd, phid, xp, yp, thetap = u
        if vd != 0:  # the example's gain schedule: a branch on a signal value
            K = np.array([[-2 * longpole, 0, 0], [0, latpole**2 / vd, -2 * latpole]])
        else:
            K = np.array([[-2 * longpole, 0, 0], [0, 0, 0]])
        return np.array([vd, phid]) - K @ np.array([xp - xd, yp - yd, thetap - thetad])

    controller = ct.nlsys(None, control_output, name="controller",
                          inputs=("xd", "yd", "thetad", "vd", "phid", "x", "y", "theta"),
                          outputs=("v", "delta"))  # fmt: skip
    sys_ = ct.interconnect(
        (vehicle, controller),
        inplist=["controller.xd", "controller.yd", "controller.thetad", "controller.vd",
                 "controller.phid"],
        inputs=["xd", "yd", "thetad", "vd", "phid"],
        outlist=["vehicle.x", "vehicle.y", "vehicle.theta"],
        name="steering",
    )  # fmt: skip
    T = np.linspace(0, 5, 51)
    return sys_, T, np.vstack([10 * T, 0 * T, 0 * T, 10 + 0 * T, 0 * T]), [0.0, 1.0, 0.1]


def _cruise_pi():
    """python-control examples/cruise-control.py: vehicle and PI controller, both nlsys."""
    import control as ct

    def veh_update(t, x, u, params):
        v, throttle = x[0], np.clip(u[0], 0, 1)
        return [(320.0 * throttle - 0.5 * 1.3 * 0.32 * 2.4 * v * abs(v) - 156.8) / 1600.0]

    vehicle = ct.nlsys(veh_update, None, inputs=["u"], outputs=["v"], states=["v"],
                       name="vehicle")  # fmt: skip
    control = ct.nlsys(lambda t, x, u, p: [u[0] - u[1]],
                       lambda t, x, u, p: [0.5 * (u[0] - u[1]) + 0.1 * x[0]],
                       inputs=["v_ref", "v"], outputs=["u"], states=["z"], name="control")  # fmt: skip
    sys_ = ct.interconnect([vehicle, control], inplist="control.v_ref",
                           outlist=["vehicle.v", "control.u"], outputs=["v", "u"],
                           name="cruise_pi")  # fmt: skip
    T = np.linspace(0, 30, 301)
    return sys_, T, 20 + 0 * T, [19.5, 0.0]


def user_block_speed_benchmark(repeat: int = 3) -> dict:
    """Plain-nlsys loops, engine vs ``ct.input_output_response`` (ratio >= 1 wanted).

    Both get the same time points, inputs and start; python-control with its
    default solver settings, the engine with its default step. CPU time,
    best of ``repeat``; ``max_output_difference`` says how far apart they are.
    """
    import warnings

    import control as ct

    import formation_blocks as fb

    out = {}
    for name, build in (("steering", _steering), ("cruise_pi", _cruise_pi)):
        sys_, T, U, x0 = build()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "not CasADi-backed" notice
            fb.simulate(sys_, T, U, initial_state=x0)  # compile once
            t_eng, t_ct = [], []
            for _ in range(repeat):
                start = time.process_time()
                eng = fb.simulate(sys_, T, U, initial_state=x0)
                t_eng.append(time.process_time() - start)
                start = time.process_time()
                ref = ct.input_output_response(sys_, T, U, x0)
                t_ct.append(time.process_time() - start)
        out[name] = {
            "engine_s": min(t_eng),
            "ct_input_output_response_s": min(t_ct),
            "ratio_ct_over_engine": min(t_ct) / min(t_eng),
            "max_output_difference": float(np.max(np.abs(eng.outputs - ref.outputs))),
        }
    out["target_ratio_min"] = 1.0
    return out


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
        diagram = fb.formation_diagram(reference=kind)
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


KEY_GROUPS = ("engine", "error_check", "ct_parity", "all")
"""``--keys``: ``engine`` measures only the engine keys (thesis, floor, swarm,
targets); ``error_check`` only the error check's cost; ``ct_parity`` only fb against
python-control on the peer systems; ``all`` (default) every item."""


def run(
    out_dir,
    sizes=SIZES,
    ct_horizon: float = 12.0,
    dt: float | None = None,
    sweep_runs: tuple[int, int] = (SWEEP_RUNS, SWEEP_RSS_RUNS),
    keys: str = "all",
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
        if keys in ("error_check", "ct_parity"):
            result = {"machine": _machine(), "swarm": []}
            if keys == "error_check":
                result["error_check"] = _error_points()
                text = format_error_check(result["error_check"])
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
        try:
            result["ct_parity"] = ct_parity_benchmark()
        except InputError:  # an installed package without the source checkout's tests
            result["ct_parity"] = {}
        text = format_report(result) + "\n\n" + format_floor_report(result)
        text += "\n\n" + format_table(result["qp_us_per_solve"])
        text += "\n\n" + format_governors(result["governors"])
        text += "\n\n" + format_error_check(result["error_check"])
        if result["ct_parity"]:
            text += "\n\n" + format_ct_parity(result["ct_parity"])
        if sweep_runs[0] > 0:
            result["sweep"] = sweep_benchmark(*sweep_runs)
            text += "\n\n" + format_sweep(result["sweep"])
        write_json(Path(tmp) / "bench.json", result)
        (Path(tmp) / "bench.md").write_text(text + "\n")
    print(text)
    return result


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


# --------------------------------------------------------------------------- item 4: the C floor


def floor_benchmark(workdir, thesis: dict | None = None, repeat: int = 3) -> dict:
    """Build the C floors and time them on the thesis run (n = 6, 1201 output points).

    The scalar and the vectorised floor run interleaved, ``repeat`` times
    each; the engine runs ``repeat`` times on the same run without correction
    (the floors have no QP). Checks that the trajectories agree and, given
    the thesis item's result, adds ``floor_cpu_s``, ``engine_over_floor``
    and ``engine_over_simd_floor`` to it. Returns ``{"available": False,
    "reason": ...}`` without a C compiler; the vectorised keys are absent if
    only the scalar floor builds.
    """
    import formation_blocks as fb

    from . import cfloor

    try:
        built = cfloor.build(workdir)
    except cfloor.FloorUnavailable as err:
        return {"available": False, "reason": str(err)}
    try:
        simd = cfloor.build(workdir, "simd")
    except cfloor.FloorUnavailable:
        simd = None
    timepts = np.linspace(0.0, 12.0, 1201)
    diagram = fb.formation_diagram(correction=False)
    case = cfloor.floor_case(diagram)
    runs = {"scalar": [], "simd": []}
    for _ in range(repeat):  # the two floors interleaved, so load hits both alike
        for key, exe in (("scalar", built), ("simd", simd)):
            if exe is not None:
                runs[key].append(cfloor.run(exe, case, steps=1200, every=1, repeats=5))
    floor = min(runs["scalar"], key=lambda r: r.cpu_s)
    x0 = diagram.info["initial_state"]
    fb.simulate(diagram, timepts, initial_state=x0)  # compile and warm up
    cpus = []
    for _ in range(repeat):
        cpu = time.process_time()
        resp = fb.simulate(diagram, timepts, initial_state=x0)
        cpus.append(time.process_time() - cpu)
    diff = float(np.abs(floor.states_in(diagram) - resp.states).max())
    out = {
        "available": True,
        "exe": built["exe"],
        "compiler": built["compiler"],
        "flags": built["flags"],
        "thesis_floor_cpu_s": floor.cpu_s,
        "thesis_floor_wall_s": floor.wall_s,
        "thesis_floor_repeats": floor.repeats,
        "thesis_no_correction_engine_cpu_s": min(cpus),
        "thesis_no_correction_over_floor": min(cpus) / floor.cpu_s,
        "thesis_no_correction_max_state_difference": diff,
    }
    if runs["simd"]:
        vec = min(runs["simd"], key=lambda r: r.cpu_s)
        out.update(
            simd_flags=simd["flags"],
            simd_vector_calls=simd["vector_calls"],
            thesis_simd_floor_cpu_s=vec.cpu_s,
            thesis_no_correction_over_simd_floor=min(cpus) / vec.cpu_s,
            thesis_simd_max_state_difference_vs_floor=float(
                np.abs(vec.states - floor.states).max()
            ),
        )
    if thesis is not None and "engine_cpu_s" in thesis:
        thesis["floor_cpu_s"] = floor.cpu_s
        thesis["engine_over_floor"] = thesis["engine_cpu_s"] / floor.cpu_s
        if runs["simd"]:
            thesis["engine_over_simd_floor"] = (
                thesis["engine_cpu_s"] / out["thesis_simd_floor_cpu_s"]
            )
    return out


def _floor_beside(exe: str, diagram, resp, engine_cpu: float, steps: int, nout: int) -> dict:
    """The floors on a swarm point's own diagram, with the same step and output instants.

    The vectorised floor, when :func:`floor_benchmark` built it beside ``exe``,
    runs interleaved with the scalar one.
    """
    from . import cfloor

    case = cfloor.floor_case(diagram)
    builds = {"floor": {"exe": exe}}
    simd = Path(exe).with_name(Path(cfloor.SIMD_SOURCE).stem)
    if simd.exists():
        builds["simd_floor"] = {"exe": str(simd)}
    runs = {key: [] for key in builds}
    for _ in range(2):  # interleaved; in each process the best of 2 (the first touches pages)
        for key, built in builds.items():
            runs[key].append(cfloor.run(built, case, steps=steps, every=steps // nout, repeats=2))
    floor = min(runs["floor"], key=lambda r: r.cpu_s)
    c_a = [k for k, label in enumerate(resp.output_labels) if label.startswith("c_a[")]
    out = {
        "floor_cpu_s": floor.cpu_s,
        "floor_wall_s": floor.wall_s,
        "simulate_over_floor": engine_cpu / floor.cpu_s,
        # equal to rounding while the QP stays inactive (c_a = 0 exactly, the floor's model)
        "qp_active": bool(np.any(resp.outputs[c_a] != 0)),
        "max_state_difference_vs_floor": float(
            np.abs(floor.states_in(diagram) - resp.states).max()
        ),
    }
    if runs.get("simd_floor"):
        vec = min(runs["simd_floor"], key=lambda r: r.cpu_s)
        out.update(
            simd_floor_cpu_s=vec.cpu_s,
            simulate_over_simd_floor=engine_cpu / vec.cpu_s,
            simd_max_state_difference_vs_floor=float(np.abs(vec.states - floor.states).max()),
        )
    return out


TARGETS = {  # (what, limit)
    "thesis_engine_over_floor": ("thesis run (n = 6, correction) CPU / floor", 30.0),
    "n1000_simulate_over_floor": ("n = 1000 simulate CPU / floor", 3.0),
    "n3000_simulate_over_floor": ("n = 3000 simulate CPU / floor", 3.5),
    "exponent_1000_3000": ("simulate CPU exponent, n = 1000 -> 3000", 1.1),
    "n1000_setup_cpu_s": ("n = 1000 build + compile + integrator, CPU [s]", 1.0),
    "n3000_setup_cpu_s": ("n = 3000 build + compile + integrator, CPU [s]", 3.0),
    "n3000_peak_rss_mib": ("n = 3000 peak RSS [MiB]", 1024.0),
}


def floor_targets(result: dict) -> dict:
    """Each target beside what this run measured (absent when not measured)."""
    good = {p["n"]: p for p in result.get("swarm", []) if "error" not in p}
    measured = {}
    if "engine_over_floor" in result.get("thesis", {}):
        measured["thesis_engine_over_floor"] = result["thesis"]["engine_over_floor"]
    for n in (1000, 3000):
        if n in good:
            p = good[n]
            if "simulate_over_floor" in p:
                measured[f"n{n}_simulate_over_floor"] = p["simulate_over_floor"]
            measured[f"n{n}_setup_cpu_s"] = p["setup_cpu_s"]
            if n == 3000:
                measured["n3000_peak_rss_mib"] = p["peak_rss_mib"]
    if 1000 in good and 3000 in good:
        ratio = good[3000]["simulate_cpu_s"] / good[1000]["simulate_cpu_s"]
        measured["exponent_1000_3000"] = float(np.log(ratio) / np.log(3.0))
        if "floor_cpu_s" in good[1000] and "floor_cpu_s" in good[3000]:
            floor_ratio = good[3000]["floor_cpu_s"] / good[1000]["floor_cpu_s"]
            result.setdefault("floor", {})["exponent_1000_3000"] = float(
                np.log(floor_ratio) / np.log(3.0)
            )
    return {
        key: {"what": what, "target": limit, "measured": measured[key],
              "met": bool(measured[key] <= limit)}
        for key, (what, limit) in TARGETS.items()
        if key in measured
    }  # fmt: skip


def format_floor_report(result: dict) -> str:
    """The engine beside the C floor, and the targets, as markdown."""
    floor = result.get("floor", {})
    if not floor.get("available"):
        return f"C floor: not measured ({floor.get('reason', 'no C compiler')})."
    t = result["thesis"]
    lines = [
        f"C floor (`analysis/floor/formation_floor.c`, ideal links, no QP, RK4 at the engine's "
        f"step), {floor['compiler']} `{floor['flags']}`; CPU times, same run:",
        "",
        "| run | engine CPU [s] | C floor CPU [s] | engine / floor | state difference |",
        "|---|---|---|---|---|",
        f"| thesis n = 6, correction | {t['engine_cpu_s']:.4f} | "
        f"{floor['thesis_floor_cpu_s']:.5f} | {t['engine_over_floor']:.0f}x | (QP active) |",
        f"| thesis n = 6, no correction | {floor['thesis_no_correction_engine_cpu_s']:.4f} | "
        f"{floor['thesis_floor_cpu_s']:.5f} | {floor['thesis_no_correction_over_floor']:.0f}x | "
        f"{floor['thesis_no_correction_max_state_difference']:.1e} |",
    ]
    if "thesis_simd_floor_cpu_s" in floor:
        vec = floor["thesis_simd_floor_cpu_s"]
        lines += [
            f"| thesis n = 6, correction, vectorised floor | {t['engine_cpu_s']:.4f} | "
            f"{vec:.5f} | {t['engine_over_simd_floor']:.0f}x | (QP active) |",
            f"| thesis n = 6, no correction, vectorised floor | "
            f"{floor['thesis_no_correction_engine_cpu_s']:.4f} | {vec:.5f} | "
            f"{floor['thesis_no_correction_over_simd_floor']:.0f}x | "
            f"{floor['thesis_simd_max_state_difference_vs_floor']:.1e} vs scalar floor |",
        ]
    for p in result["swarm"]:
        if "floor_cpu_s" not in p:
            continue
        diff = p["max_state_difference_vs_floor"]
        note = f"{diff:.1e}" + (" (QP active)" if p["qp_active"] else "")
        lines.append(
            f"| swarm n = {p['n']}, correction | {p['simulate_cpu_s']:.3f} | "
            f"{p['floor_cpu_s']:.4f} | {p['simulate_over_floor']:.1f}x | {note} |"
        )
        if "simd_floor_cpu_s" in p:
            lines.append(
                f"| swarm n = {p['n']}, correction, vectorised floor | "
                f"{p['simulate_cpu_s']:.3f} | {p['simd_floor_cpu_s']:.4f} | "
                f"{p['simulate_over_simd_floor']:.1f}x | "
                f"{p['simd_max_state_difference_vs_floor']:.1e} vs scalar floor |"
            )
    if "thesis_simd_floor_cpu_s" in floor:
        calls = ", ".join(floor["simd_vector_calls"]) or "none: the loop stayed scalar"
        lines += [
            "",
            f"Vectorised floor (`analysis/floor/formation_floor_simd.c`, `{floor['simd_flags']}`, "
            f"vector calls: {calls}): {floor['thesis_floor_cpu_s'] / vec:.2f}x faster than the "
            "scalar floor on the thesis run, same run.",
        ]
    if "exponent_1000_3000" in floor:
        lines += ["", f"Floor exponent n = 1000 -> 3000: {floor['exponent_1000_3000']:.2f}."]
    if result.get("targets"):
        lines += ["", "| target | limit | measured | met |", "|---|---|---|---|"]
        for v in result["targets"].values():
            lines.append(
                f"| {v['what']} | {v['target']:g} | {v['measured']:.3g} | "
                f"{'yes' if v['met'] else 'no'} |"
            )
    return "\n".join(lines)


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
        "peer systems; all: every item",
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
