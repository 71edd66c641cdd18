"""Bench keys of the engine's checks: ``error_check`` (what watching the integration
error costs) and ``ct_parity`` (fb against python-control on every peer system).

Both are measured by :mod:`formation_blocks.analysis.bench` (``--keys error_check``,
``--keys ct_parity``, and in ``all``); ratios in one process, CPU time.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from . import InputError

__all__ = ["error_check_point", "ct_parity_benchmark", "format_error_check", "format_ct_parity"]


def error_check_point(n: int, repeat: int = 5) -> dict:
    """Item 6, one size: ``simulate`` with ``check_error`` on and off, best CPU of ``repeat``.

    n = 6 is the thesis run (12 s, outputs every 10 ms, correction on); larger n a
    grid swarm as in item 2 (outputs every 0.1 s). The two sides alternate in one
    process and must give the same states.
    """
    import formation_blocks as fb

    if n == 6:
        diagram, timepts = fb.formation_diagram(correction=True), np.linspace(0, 12, 1201)
    else:
        graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=1)
        diagram = fb.formation_diagram(shape=fb.grid(n), graph=graph, correction=True)
        timepts = np.linspace(0, 12, 121)
    x0 = diagram.info["initial_state"]
    runs = {flag: fb.simulate(diagram, timepts, initial_state=x0, check_error=flag)
            for flag in (False, True)}  # fmt: skip
    same = bool(np.array_equal(runs[False].states, runs[True].states))
    best = {False: math.inf, True: math.inf}
    for _ in range(repeat):
        for flag in (False, True):
            start = time.process_time()
            fb.simulate(diagram, timepts, initial_state=x0, check_error=flag)
            best[flag] = min(best[flag], time.process_time() - start)
    return {"n": n, "off_cpu_s": best[False], "on_cpu_s": best[True],
            "ratio": best[True] / best[False], "same_states": same, "target_ratio": 1.10}  # fmt: skip


def _error_points() -> list[dict]:
    points = [error_check_point(6)]
    cmd = [sys.executable, "-m", "formation_blocks.analysis.bench", "--error-point", "1000"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return [*points, {"n": 1000, "error": done.stderr.strip().splitlines()[-1:]}]
    return [*points, json.loads(done.stdout.strip().splitlines()[-1])]


def format_error_check(points: list[dict]) -> str:
    """The ``error_check`` key as a markdown table."""
    lines = ["| n | check off (CPU s) | check on (CPU s) | on / off | same states |",
             "|---|---|---|---|---|"]  # fmt: skip
    for p in points:
        if "error" in p:
            lines.append(f"| {p['n']} | failed: {p['error']} | | | |")
            continue
        lines.append(f"| {p['n']} | {p['off_cpu_s']:.4f} | {p['on_cpu_s']:.4f} | "
                     f"{p['ratio']:.3f} | {p['same_states']} |")  # fmt: skip
    return "Integration-error check (target: on / off <= 1.10)\n\n" + "\n".join(lines)


def _peer_suite():
    """The peer suite's module, from the source checkout's ``tests`` folder."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tests" / "test_peer_python_control.py"
    if not path.is_file():
        raise InputError(f"ct_parity needs the source checkout's {path.name} (not found: {path})")
    spec = importlib.util.spec_from_file_location("fb_peer_suite", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def ct_parity_benchmark(repeat: int = 3) -> dict:
    """Item 7: fb against ``ct.input_output_response`` on every peer system, CPU time.

    Per system: python-control's best of ``repeat``; fb's first call on a fresh copy
    of the system (tracing and compiling included; a process cache may already hold
    equal parts built for an earlier case) and its best warm call. Ratios are fb / ct.
    """
    import warnings

    import control as ct

    import formation_blocks as fb

    peer = _peer_suite()
    cases = {**peer.CASES, **getattr(peer, "MORE_CASES", {})}
    out = {}
    for name in sorted(cases):
        build, T, inputs, x0, params = cases[name]
        U = 0.0 if inputs is None else inputs(T)
        X0 = 0.0 if x0 is None else x0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ct_best = math.inf
            for _ in range(repeat):
                sys_ = build()
                start = time.process_time()
                ct.input_output_response(sys_, T, U, X0, params=params)
                ct_best = min(ct_best, time.process_time() - start)
            sys_ = build()
            start = time.process_time()
            fb.simulate(sys_, T, U, initial_state=x0, params=params)
            first = time.process_time() - start
            warm = math.inf
            for _ in range(repeat):
                start = time.process_time()
                fb.simulate(sys_, T, U, initial_state=x0, params=params)
                warm = min(warm, time.process_time() - start)
        out[name] = {"ct_cpu_s": ct_best, "fb_first_cpu_s": first, "fb_warm_cpu_s": warm,
                     "first_ratio": first / ct_best, "warm_ratio": warm / ct_best}  # fmt: skip
    return out


def format_ct_parity(result: dict) -> str:
    """The ``ct_parity`` key as a markdown table, with the medians."""
    lines = ["| system | ct (ms) | fb first (ms) | fb warm (ms) | first / ct | warm / ct |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in result.items():
        lines.append(f"| {name} | {r['ct_cpu_s'] * 1e3:.2f} | {r['fb_first_cpu_s'] * 1e3:.2f} | "
                     f"{r['fb_warm_cpu_s'] * 1e3:.2f} | {r['first_ratio']:.2f} | "
                     f"{r['warm_ratio']:.3f} |")  # fmt: skip
    first = np.median([r["first_ratio"] for r in result.values()])
    warm = np.median([r["warm_ratio"] for r in result.values()])
    return (f"fb against python-control on {len(result)} peer systems (CPU; median first / ct "
            f"{first:.2f}, warm / ct {warm:.3f})\n\n" + "\n".join(lines))  # fmt: skip
