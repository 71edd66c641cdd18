"""One compiled model used from several threads at once gives each thread its own numbers.

The engine evaluates its chunks through CasADi ``FunctionBuffer`` objects, which hold
pointers to the arrays of one call. A buffer shared by two threads would let one
thread's inputs reach the other's evaluation (a Dask worker with several threads,
a ``ThreadPoolExecutor`` over parameter sets). The GIL is switched every microsecond
here so that the threads interleave between the pointers being set and the call.
"""

import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks import metrics
from formation_blocks.engine.model import compile_model


@pytest.fixture
def fast_switching():
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(before)


def _in_threads(fun, jobs, workers=4):
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(fun, jobs))


def test_simulate_batch_from_threads_equals_one_thread(fast_switching):
    sys_ = fb.formation_system(correction=True)
    model = compile_model(sys_)
    timepts = np.linspace(0.0, 1.0, 101)
    gains = [[{"kp": 2.0 + 0.5 * j}, {"kp": 9.0 - 0.5 * j}] for j in range(8)]

    def run(sets):
        batch = model.simulate_batch(timepts, sets, initial_state=sys_.initial_state)
        return np.stack([r.states for r in batch]), np.stack([r.outputs for r in batch])

    alone = [run(sets) for sets in gains]
    for _ in range(3):
        for (xs, ys), (xa, ya) in zip(_in_threads(run, gains), alone, strict=True):
            np.testing.assert_array_equal(xs, xa)
            np.testing.assert_array_equal(ys, ya)


def test_desired_positions_from_threads_equal_one_thread(fast_switching):
    """(4.5) over many columns, where the compiled kernel is used when there is one."""
    rng = np.random.default_rng(4)
    columns = 3 * metrics.DESIRED_BLOCK + 17
    cases = [(rng.normal(size=(6, columns)), rng.normal(size=(3, columns))) for _ in range(8)]
    metrics._desired_positions_kernel(build=True)  # the kernel, where a C compiler is present

    def run(case):
        return metrics._desired_positions(*case)

    alone = [run(case) for case in cases]
    for _ in range(3):
        for got, want in zip(_in_threads(run, cases), alone, strict=True):
            np.testing.assert_array_equal(got, want)
