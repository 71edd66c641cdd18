"""Step-size study of the engine on the thesis run: ``formation-blocks convergence --out DIR``.

The thesis run (n = 6, 12 s, ideal links) with and without correction is
simulated with fixed-step RK4 at steps from 10 ms down to a fine reference.
For every step it reports the error against the finest run in J_total, in
the vehicle positions r_i (max over time and vehicles) and in the required
accelerations, and the wall time. :data:`formation_blocks.engine.model.DEFAULT_DT`
is the largest step whose J_total error is below 1e-5 (relative) and whose
position error is below 1 cm in both runs; the table is in
``docs/engine.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from formation_blocks.core.tables import markdown_table

from . import atomic_output_dir, write_json

__all__ = ["study", "add_arguments", "main"]

STEPS = (0.01, 0.005, 0.0025, 0.00125)  # the output spacing (10 ms) bounds the step
REFERENCE = 0.0003125


def _positions(resp, n):
    from formation_blocks.metrics import signal

    return np.stack([signal(resp, f"r{i}", 3) for i in range(1, n + 1)])


def study(steps=STEPS, reference: float = REFERENCE) -> dict:
    """Errors of each step against the ``reference`` step, per correction setting."""
    import formation_blocks as fb
    from formation_blocks.metrics import signal

    out = {}
    for correction in (True, False):
        diagram = fb.formation_diagram(correction=correction)
        ref = fb.run_formation(diagram=diagram, dt=reference, warn=False)
        p_ref = _positions(ref.response, 6)
        a_ref = signal(ref.response, "a_max1", 3)
        rows = []
        for dt in steps:
            fb.run_formation(diagram=diagram, dt=dt, warn=False)  # compile once
            start = time.perf_counter()
            run = fb.run_formation(diagram=diagram, dt=dt, warn=False)
            wall = time.perf_counter() - start
            rows.append(
                {
                    "dt": dt,
                    "J_total": run.metrics["J_total"],
                    "J_total_rel_error": abs(run.metrics["J_total"] - ref.metrics["J_total"])
                    / ref.metrics["J_total"],
                    "position_error_m": float(np.abs(_positions(run.response, 6) - p_ref).max()),
                    "a_max1_error": float(np.abs(signal(run.response, "a_max1", 3) - a_ref).max()),
                    "wall_s": wall,
                }
            )
        out["with_correction" if correction else "without_correction"] = {
            "reference_dt": reference,
            "reference_J_total": ref.metrics["J_total"],
            "rows": rows,
        }
    return out


def format_table(result: dict) -> str:
    lines = []
    for key, block in result.items():
        lines += [
            f"{key.replace('_', ' ')} (reference dt = {block['reference_dt']} s, "
            f"J_total = {block['reference_J_total']:.4f} m s)",
            "",
        ]
        lines += markdown_table(
            ["dt [s]", "J_total rel. error", "max position error [m]",
             "max a_max1 error [m/s^2]", "wall [s]"],
            [[f"{r['dt']}", f"{r['J_total_rel_error']:.1e}", f"{r['position_error_m']:.1e}",
              f"{r['a_max1_error']:.1e}", f"{r['wall_s']:.3f}"] for r in block["rows"]],
        )  # fmt: skip
        lines.append("")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder for convergence.json/.md")


def main(args: argparse.Namespace) -> int:
    with atomic_output_dir(args.out, ("convergence.json", "convergence.md")) as tmp:
        result = study()  # after the output folder was checked
        text = format_table(result)
        write_json(Path(tmp) / "convergence.json", result)
        (Path(tmp) / "convergence.md").write_text(text + "\n")
    print(text)
    return 0
