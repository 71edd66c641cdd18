"""What one ``run_formation`` costs beyond its integration: the key ``run_cost``.

``formation-blocks bench --keys run_cost`` measures, in one process, the thesis run
with correction (n = 6, 12 s, 1201 samples) as a user calls it,
``fb.run_formation(correction=True)``, against its integration alone: the compiled
output intervals chained over the run (``CompiledModel.integrator``, one CasADi call,
the compiled step loaded as a warm cache gives it), and every part in between: building
the diagram, reading it (``compile_model``, a structure seen before), the step check,
``simulate`` with its checks, the metrics (``measure_run``). CPU time
(``time.process_time``), the parts interleaved round by round so that load hits them
alike, the best of ``repeat`` rounds; the load average is recorded beside them.
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np

__all__ = ["run_cost_benchmark", "format_run_cost"]


def run_cost_benchmark(repeat: int = 7, correction: bool = True) -> dict:
    """``run_formation`` against its integration alone, and the parts in between.

    Parameters
    ----------
    repeat : int
        Rounds; each part's best round counts.
    correction : bool
        The thesis run with (default) or without the correction QP.

    Returns
    -------
    dict
        CPU seconds per part (``run_formation_cpu_s``, ``integrate_cpu_s``,
        ``diagram_cpu_s``, ``compile_cpu_s``, ``step_check_cpu_s``,
        ``simulate_cpu_s``, ``metrics_cpu_s``), ``run_over_integration``,
        ``compiled_step`` (whether the integration ran compiled C) and the load
        average at the start and the end.
    """
    import formation_blocks as fb
    from formation_blocks.engine.model import compile_model
    from formation_blocks.run import measure_run

    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    timepts = np.linspace(0.0, 12.0, 1201)
    diagram = fb.formation_diagram(correction=correction)
    x0 = diagram.info["initial_state"]
    # the compiled step built (or loaded) once, as a warm cache has it; then the default path
    compile_model(diagram, simd=True).simulate(timepts, initial_state=x0)
    fb.run_formation(correction=correction)
    model = compile_model(diagram)
    trajectory = model.integrator(timepts)
    U, P = np.zeros((model.ninputs, timepts.size)), model.param_vector()
    trajectory(x0, U, P)
    response = model.simulate(timepts, initial_state=x0)
    grid_fun = next(
        (f for k, f in model._cache.items() if isinstance(k, tuple) and k[:1] == ("interval",)
         and k[-1] in ("load", "build") and f.class_name() == "External"),
        None,
    )  # fmt: skip
    compiled = grid_fun is not None
    parts = {
        "run_formation_cpu_s": lambda: fb.run_formation(correction=correction),
        "integrate_cpu_s": lambda: trajectory(x0, U, P),
        "diagram_cpu_s": lambda: fb.formation_diagram(correction=correction),
        "compile_cpu_s": None,  # a fresh diagram of the same structure, built untimed
        "step_check_cpu_s": lambda: model.check_step(timepts, P, x0),
        "simulate_cpu_s": lambda: model.simulate(timepts, initial_state=x0),
        # a fresh response object each round, as each run has: the metrics keep values
        # they share with the response they were computed for
        "metrics_cpu_s": lambda: measure_run(copy.copy(response), diagram, warn=False),
    }
    best = {key: float("inf") for key in parts}
    for _ in range(repeat):
        for key, fun in parts.items():
            fresh = fb.formation_diagram(correction=correction) if fun is None else None
            start = time.process_time()
            fun() if fun is not None else compile_model(fresh)
            best[key] = min(best[key], time.process_time() - start)
    out = dict(best)
    out.update(
        correction=correction,
        repeat=repeat,
        compiled_step=compiled,
        run_over_integration=best["run_formation_cpu_s"] / best["integrate_cpu_s"],
        simulate_over_integration=best["simulate_cpu_s"] / best["integrate_cpu_s"],
        target_run_over_integration=1.5,
        load_average_start=load0,
        load_average_end=os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    )
    return out


def format_run_cost(r: dict) -> str:
    """The ``run_cost`` key as markdown."""
    loads = f"load average {r['load_average_start']:.2f} -> {r['load_average_end']:.2f}"
    lines = [
        f"One run_formation (thesis, correction {'on' if r['correction'] else 'off'}, "
        f"n = 6, 12 s, 1201 samples) against its integration alone, CPU, best of "
        f"{r['repeat']} interleaved rounds; compiled step "
        f"{'loaded' if r['compiled_step'] else 'NOT loaded (interpreted)'}; {loads}:",
        "",
        "| part | CPU [ms] | / integration |",
        "|---|---|---|",
    ]
    for key, label in (
        ("run_formation_cpu_s", "run_formation (all of it)"),
        ("integrate_cpu_s", "integration alone (CompiledModel.integrator)"),
        ("simulate_cpu_s", "simulate (step check, integration, outputs, error check)"),
        ("step_check_cpu_s", "step check (CompiledModel.check_step)"),
        ("metrics_cpu_s", "metrics (measure_run)"),
        ("diagram_cpu_s", "formation_diagram"),
        ("compile_cpu_s", "compile_model of a structure seen before"),
    ):
        lines.append(f"| {label} | {1e3 * r[key]:.2f} | {r[key] / r['integrate_cpu_s']:.2f} |")
    met = "met" if r["run_over_integration"] <= r["target_run_over_integration"] else "not met"
    lines += [
        "",
        f"run_formation / integration alone = {r['run_over_integration']:.2f} "
        f"(target <= {r['target_run_over_integration']:g}: {met}).",
    ]
    return "\n".join(lines)
