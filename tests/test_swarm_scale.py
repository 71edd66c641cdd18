"""A swarm run's memory, from the chunks' scratch to the response.

A run's chunks write into a scratch block kept with the model and copied into the
result's columns; the result is the only fresh memory of a run, backed by small pages
(:func:`formation_blocks.engine.memory.empty`) and held by the response without a copy
(:class:`formation_blocks.engine.memory.Handover`). These tests hold that path to the
integrator's numbers and check that nothing of one run reaches another.
"""

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine import memory as _memory
from formation_blocks.engine.codegen import simd as _simd
from formation_blocks.engine.model import CHUNK, compile_model

N = 120  # 2172 states: the swarm path (past SX_TICK_STATES)
TIMEPTS = np.linspace(0.0, 1.2, 61)  # 60 intervals: a chunk of CHUNK and one of 10


def _vm_flags(address: int) -> list[str]:
    """The VmFlags of the mapping holding ``address`` (/proc/self/smaps)."""
    lines = Path("/proc/self/smaps").read_text().splitlines()
    inside = False
    for line in lines:
        head = line.split()[0]
        if "-" in head and ":" not in head:
            lo, hi = (int(v, 16) for v in head.split("-"))
            inside = lo <= address < hi
        elif inside and line.startswith("VmFlags:"):
            return line.split()[1:]
    raise AssertionError(f"no mapping holds {address:#x}")


@pytest.mark.skipif(
    not sys.platform.startswith("linux")
    or not Path("/sys/kernel/mm/transparent_hugepage/enabled").exists(),
    reason="transparent huge pages are a Linux feature",
)
def test_big_result_arrays_are_advised_small_pages():
    shape = (8, 2**20)  # 64 MB: mapped on its own, past numpy's huge-page threshold
    plain, ours = np.empty(shape), _memory.empty(shape)
    if "hg" not in _vm_flags(plain.ctypes.data + plain.nbytes // 2):
        pytest.skip("this numpy does not advise huge pages")
    assert "nh" in _vm_flags(ours.ctypes.data + ours.nbytes // 2)
    assert "hg" not in _vm_flags(ours.ctypes.data + ours.nbytes // 2)
    small = _memory.empty((4, 4))  # below the threshold: a plain array
    assert small.shape == (4, 4) and small.flags.c_contiguous


def test_handover_gives_the_array_once_then_copies():
    states, outputs = np.arange(8.0).reshape(2, 4), np.arange(4.0, 12.0).reshape(2, 4)
    resp = ct.TimeResponseData(
        np.arange(4.0), _memory.Handover(outputs), _memory.Handover(states),
        np.zeros((1, 4)), issiso=False, return_x=True,
    )  # fmt: skip
    assert resp.x is states and resp.y is outputs  # python-control's np.array: no copy
    handed = _memory.Handover(states)
    assert np.array(handed) is states
    again = np.array(handed)  # a second consumer gets its own copy
    assert again is not states and not np.shares_memory(again, states)
    np.testing.assert_array_equal(again, states)
    with pytest.raises(ValueError, match="without a copy"):
        np.asarray(handed, copy=False)
    assert np.array(_memory.Handover(states), dtype=np.float32).dtype == np.float32


@pytest.fixture(scope="module")
def swarm():
    if not _simd.available():
        pytest.skip("needs a C compiler")
    graph = fb.CommunicationGraph.erdos_renyi_tree(N, rng=4)
    diagram = fb.formation_diagram(shape=fb.grid(N), graph=graph, correction=True)
    model = compile_model(diagram)
    assert model.block.param_split is not None
    return model, np.asarray(diagram.info["initial_state"], dtype=float)


def test_swarm_run_over_two_chunk_sizes_equals_the_integrator(swarm):
    model, x0 = swarm
    assert TIMEPTS.size - 1 > CHUNK
    resp = model.simulate(TIMEPTS, initial_state=x0)
    X = model.integrator(TIMEPTS)(x0, np.zeros((model.ninputs, TIMEPTS.size)),
                                  model.param_vector())  # fmt: skip
    np.testing.assert_array_equal(resp.states[:, 0], x0)
    np.testing.assert_array_equal(resp.states[:, 1:], np.asarray(X))
    # the outputs at each instant are the model's outputs of that state
    k = [0, 17, CHUNK, TIMEPTS.size - 1]
    Y = model.block.output_p.map(len(k))(TIMEPTS[k], resp.states[:, k], 0.0, model.param_vector())
    np.testing.assert_array_equal(resp.outputs[:, k], np.asarray(Y))
    assert resp.states.flags.c_contiguous and resp.outputs.flags.c_contiguous


def test_runs_share_no_memory_with_each_other_or_the_scratch(swarm):
    model, x0 = swarm
    first = model.simulate(TIMEPTS, initial_state=x0)
    scratch = model._cache[("scratch",)]
    assert scratch[0].shape == (CHUNK, model.nstates)
    second = model.simulate(TIMEPTS, initial_state=x0)
    assert model._cache[("scratch",)] is scratch  # the same block served both runs
    short = model.simulate(TIMEPTS[:6], initial_state=x0)  # 5 intervals: still that block
    assert model._cache[("scratch",)] is scratch
    np.testing.assert_array_equal(short.states, first.states[:, :6])
    np.testing.assert_array_equal(first.states, second.states)
    np.testing.assert_array_equal(first.outputs, second.outputs)
    mine = [first.states, first.outputs, second.states, second.outputs]
    for i, a in enumerate(mine):
        assert not any(np.shares_memory(a, s) for s in scratch)  # nor with the pool
        assert not any(np.shares_memory(a, b) for b in mine[i + 1 :])
    second.states[:] = np.nan  # a user writing into one response changes nothing else
    third = model.simulate(TIMEPTS, initial_state=x0)
    np.testing.assert_array_equal(first.states, third.states)


def test_swarm_runs_from_threads_equal_one_thread(swarm):
    model, x0 = swarm
    starts = [x0 + 0.01 * k for k in range(4)]  # a different run per thread
    alone = [model.simulate(TIMEPTS, initial_state=s) for s in starts]
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        with ThreadPoolExecutor(4) as pool:
            together = list(pool.map(lambda s: model.simulate(TIMEPTS, initial_state=s), starts))
    finally:
        sys.setswitchinterval(before)
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.outputs, b.outputs)


def test_a_swarm_diverging_in_a_later_chunk_keeps_the_run_up_to_there(swarm):
    """The chunk that diverges is copied in before the check: the states up to the bad
    instant are the integrator's, NaN after, and the scratch goes back to the model."""
    model, x0 = swarm
    timepts = np.linspace(0.0, 2.4, 121)  # chunks of 50, 50 and 20 intervals
    x0 = x0.copy()
    x0[model.state_labels.index("consensus1_xi[0]")] += 1.0
    params = {"kappa": 295.0}  # |R(-2.95)| = 1.28 per RK4 step: past the bound near 1.1 s
    with pytest.raises(fb.SimulationError, match="grew past") as err:
        model.simulate(timepts, initial_state=x0, params=params, check_step=False)
    resp = err.value.response
    bad = int(np.argmin(np.abs(timepts - err.value.time)))
    assert CHUNK < bad < 2 * CHUNK  # in the second chunk
    X = np.asarray(model.integrator(timepts)(x0, np.zeros((model.ninputs, timepts.size)),
                                             model.param_vector(params)))  # fmt: skip
    np.testing.assert_array_equal(resp.states[:, 1 : bad + 1], X[:, :bad])
    assert np.all(np.isnan(resp.states[:, bad + 1 :]))
    assert model._cache[("scratch",)][0].shape[0] == CHUNK


def test_one_scratch_block_is_kept_per_model_the_largest(swarm):
    """Runs of many lengths keep one block, not one per length (36 MB each at n = 3000)."""
    model, x0 = swarm
    model._cache.pop(("scratch",), None)
    kept = []
    for npts in (3, 8, 5, 30):  # 2, 7, 4 and 29 intervals
        model.simulate(TIMEPTS[:npts], initial_state=x0)
        kept.append(model._cache[("scratch",)][0].shape[0])
    assert kept == [2, 7, 7, 29]
    assert not any(isinstance(k, tuple) and k[:1] == ("scratch",) and k != ("scratch",)
                   for k in model._cache)  # fmt: skip
