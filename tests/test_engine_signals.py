"""A long compiled run answers SIGINT and SIGTERM: its C calls are sized by wall time.

A CasADi call, interpreted or compiled C, returns to Python only when it is done, and
Python answers signals only between calls. The run loops size their calls from the
measured time per output interval (:mod:`formation_blocks.engine.pacing`), so a run of
long intervals is interrupted after the call under way, not after the whole chunk.
Real processes, a real C compiler, real signals.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or os.name != "posix", reason="needs a C compiler (gcc)"
)

CHILD = textwrap.dedent(
    """
    import signal, sys
    import casadi as ca
    import numpy as np
    import formation_blocks as fb
    from formation_blocks.analysis import cli
    from formation_blocks.analysis._signals import Terminated

    upd = fb.make_function("osc_update", lambda t, x, u: ca.vertcat(x[1], -x[0]), 2, 0)
    out = fb.make_function("osc_output", lambda t, x, u: x[0], 2, 0)
    osc = fb.casadi_nlsys(upd, out, inputs=[], outputs=["y"], states=["p", "v"], name="osc")
    model = fb.compile_model(osc, simd=True)  # the output interval compiled to C
    T = np.arange(201) * 10.0  # 200 intervals of 10 s, 10**6 steps of 10 us each
    print("compiled", model._time_grid(T, 1e-5, "rk4")[1].fast[4], flush=True)
    signal.signal(signal.SIGINT, cli._raise_interrupt)  # the command line's handlers
    signal.signal(signal.SIGTERM, cli._raise_terminated)
    try:
        print("start", flush=True)
        model.simulate(T, initial_state=[1.0, 0.0], dt=1e-5, check_error=False)
        print("finished", flush=True)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(cli.EXIT_INTERRUPTED)
    except Terminated:
        print("terminated", flush=True)
        sys.exit(cli.EXIT_TERMINATED)
    """
)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One compile cache for both signals: the first child builds the library."""
    return tmp_path_factory.mktemp("signals") / "cache"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "said", "code"),
    [(signal.SIGINT, "interrupted", 130), (signal.SIGTERM, "terminated", 143)],
)
def test_a_long_compiled_run_ends_cleanly_on_a_signal(cache, sig, said, code):
    env = {**os.environ, "FORMATION_BLOCKS_CACHE": str(cache), "MPLBACKEND": "Agg"}
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    lines = []
    try:
        for line in child.stdout:
            lines.append(line.strip())
            if line.startswith("start"):
                time.sleep(0.5)  # inside the run's C calls
                sent = time.perf_counter()
                child.send_signal(sig)
                break
        rest, err = child.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        child.kill()
        child.communicate()
        pytest.fail(f"the run did not end after {signal.Signals(sig).name}")
    latency = time.perf_counter() - sent
    print(f"{signal.Signals(sig).name}: ended {latency:.2f} s after the signal")
    assert "compiled True" in lines, lines + [err]  # it ran compiled C
    assert child.returncode == code, err
    assert rest.split() == [said]  # ended by the signal's exception, not by finishing


def _oscillator():
    import casadi as ca

    import formation_blocks as fb

    upd = fb.make_function("osc_update", lambda t, x, u, q: ca.vertcat(x[1], -q.w * x[0]), 2, 0,
                           params=["w"])  # fmt: skip
    out = fb.make_function("osc_output", lambda t, x, u, q: x[0], 2, 0, params=["w"])
    return fb.casadi_nlsys(upd, out, inputs=[], outputs=["y"], states=["p", "v"], name="osc",
                           params={"w": 1.0})  # fmt: skip


@pytest.mark.parametrize("path", ["intervals", "general grid", "batch"])
def test_calls_sized_by_their_time_give_the_same_numbers(monkeypatch, path):
    """A budget of no time makes every call one interval (or step); an unlimited one,
    whole chunks. The states are the same bit for bit, on every run path."""
    import numpy as np

    import formation_blocks as fb
    from formation_blocks.engine import pacing
    from formation_blocks.engine.integrator import CHUNK

    model = fb.compile_model(_oscillator(), simd=False)
    T = np.linspace(0.0, 2.0, 201)
    if path == "general grid":
        T = np.sort(np.r_[T, T[1:-1:9] + 0.003])
    sizes: list[int] = []
    done = pacing.Pace.done
    monkeypatch.setattr(pacing.Pace, "done", lambda self, n: sizes.append(n) or done(self, n))

    def run():
        if path == "batch":
            runs = model.simulate_batch(T, [{"w": 1.0}, {"w": 4.0}], initial_state=[1.0, 0.0])
            return np.stack([r.states for r in runs])
        return model.simulate(T, initial_state=[1.0, 0.0], check_error=False).states

    results = {}
    for budget in (0.0, float("inf")):
        monkeypatch.setattr(pacing, "CALL_SECONDS", budget)
        sizes.clear()
        results[budget] = (run(), list(sizes))
    (small, one_by_one), (large, chunks) = results[0.0], results[float("inf")]
    assert set(one_by_one) == {1} and sum(one_by_one) == sum(chunks)
    assert max(chunks) == CHUNK
    np.testing.assert_array_equal(small, large)
