"""Allocations are bounded before they happen: a refusal in one line, never bad_alloc.

Each case runs in a subprocess under ``ulimit -v`` (3 GiB of address space), as a
user's command would: the clean refusal must come before any large allocation.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

CASES = {
    "steps between two outputs": ({"duration": 1e7, "output_step": 1e6}, "smaller output step"),
    "steps in the run": ({"duration": 1e8, "output_step": 1e4, "dt": 0.01}, "integration steps"),
    "huge but finite": ({"duration": 1e300, "output_step": 1e299}, "integration steps"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_huge_run_is_refused_under_a_memory_limit(case, tmp_path):
    run, says = CASES[case]
    code = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))\n"
        "from formation_blocks.scenario import Scenario\n"
        f"s = Scenario.from_dict({{'run': {run!r}}})\n"
        "try:\n"
        "    s.run()\n"
        "except ValueError as err:\n"
        "    print('REFUSED', err)\n"
        "    sys.exit(3)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 3, out.stderr[-2000:]
    assert "REFUSED" in out.stdout and says in out.stdout
    assert "bad_alloc" not in out.stderr and "MemoryError" not in out.stderr
