"""The bench's keys: every ``--keys`` the docs name exists, and the run-cost report reads."""

from __future__ import annotations

import re
from pathlib import Path

from formation_blocks.analysis import bench
from formation_blocks.analysis.bench_run import format_run_cost

ROOT = Path(__file__).resolve().parents[1]


def test_every_key_the_docs_name_exists():
    named = set()
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        named |= set(re.findall(r"--keys[ =]([a-z_]+)", path.read_text(encoding="utf-8")))
    assert named, "the docs name no bench key: the pattern is out of date"
    assert named <= set(bench.KEY_GROUPS), sorted(named - set(bench.KEY_GROUPS))


def test_run_cost_report_states_the_ratio_and_the_target():
    parts = dict(run_formation_cpu_s=0.05, integrate_cpu_s=0.02, simulate_cpu_s=0.025,
                 step_check_cpu_s=0.0005, metrics_cpu_s=0.02, diagram_cpu_s=0.002,
                 compile_cpu_s=0.001)  # fmt: skip
    r = dict(parts, correction=True, repeat=7, compiled_step=True, run_over_integration=2.5,
             target_run_over_integration=1.5, load_average_start=1.0, load_average_end=1.2)  # fmt: skip
    text = format_run_cost(r)
    assert "= 2.50 (target <= 1.5: not met)" in text
    assert "| metrics (measure_run) | 20.00 | 1.00 |" in text
    r["run_over_integration"] = 1.4
    assert "met)" in format_run_cost(r) and "not met" not in format_run_cost(r)
