"""The swarm-wide glue as index gathers in an MX graph.

Past ``GATHER_STATES`` states a composed model is wired by gathers (no scalar
SX instruction per signal) and its step is inlined and cse'd. These tests hold
that path to the numbers of the products-and-expansion path it replaces, bit
for bit, on the real compiler's kernels.
"""

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

import formation_blocks as fb
from formation_blocks.core import compose as _compose
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.compose import _selection, _sources, compose
from formation_blocks.core.diagram import sparse_wiring
from formation_blocks.engine.codegen import simd as _simd
from formation_blocks.engine.model import compile_model

pytestmark = pytest.mark.skipif(not _simd.available(), reason="needs a C compiler")

N = 120  # 2172 states: past GATHER_STATES


def _swarm(n=N, seed=4):
    graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=seed)
    return fb.formation_diagram(shape=fb.grid(n), graph=graph, correction=True)


def _composed(diagram, gather):
    blocks = [symbolic_block(b) for b in diagram.blocks]
    return compose(
        blocks, *sparse_wiring(diagram), name="swarm", simd=_simd.batched, gather=gather
    )


def test_selection_reads_plain_copies_and_refuses_sums_and_gains():
    copy = sp.csr_matrix(([1.0, 1.0], ([0, 2], [3, 1])), shape=(4, 5))
    np.testing.assert_array_equal(_selection(copy), [3, -1, 1, -1])
    summed = sp.csr_matrix(([1.0, 1.0], ([0, 0], [3, 1])), shape=(4, 5))
    gained = sp.csr_matrix(([-1.0], ([0], [3])), shape=(4, 5))
    assert _selection(summed) is None and _selection(gained) is None
    # an input fed both by a subsystem and from outside is a sum too
    assert _sources(copy, sp.csr_matrix(([1.0], ([0], [0])), shape=(4, 1)), 5) is None
    np.testing.assert_array_equal(
        _sources(copy, sp.csr_matrix(([1.0], ([1], [0])), shape=(4, 1)), 5), [3, 5, 1, 6]
    )


def test_reader_order_sorts_outputs_by_their_first_reader():
    # outputs 10..13 of [y; u; 0]: 12 is read first (input 0), 10 by inputs 1 and 4, 11 never
    source = np.array([12, 10, 13, 2, 10, 99])
    np.testing.assert_array_equal(_compose._reader_order(source, 10, 14), [2, 0, 3, 1])


def test_swarm_links_write_their_outputs_as_the_consensus_blocks_read_them():
    """The links kernel's interleaved form is in the step: no 12 n gather per evaluation."""
    from formation_blocks.blocks.consensus import _interleaved

    diagram = _swarm()
    wide = _composed(diagram, True)
    links = next(b for b in wide.children if b.kernel is not None and b.noutputs == 12 * N)
    called = {g.name() for g in wide.param_split.update.find_functions()}
    assert links.kernel(_interleaved(N)).name() in called
    assert links.kernel().name() not in called


def test_gathered_glue_equals_the_products_bit_for_bit():
    diagram = _swarm()
    assert diagram.nstates > _compose.GATHER_STATES
    wide, narrow = _composed(diagram, True), _composed(diagram, False)
    assert wide.update_p.is_a("MXFunction") and narrow.update_p.is_a("SXFunction")
    assert narrow.param_split is None
    split = wide.param_split  # each run's states and parameters one input
    ranges, update_split = split.params, split.update
    assert sum(r * c for _, r, c in ranges) <= wide.nparams
    # the runs' states cover x in order, and each run's rates are their own output
    starts = np.cumsum([0] + [r * c for _, r, c in split.states])
    assert [s for s, _, _ in split.states] == starts[:-1].tolist() and starts[-1] == wide.nstates
    assert update_split.n_in() == 2 + len(split.states) + len(ranges)
    assert update_split.n_out() == len(split.states)
    # the SX form reads every state and parameter with its own instruction
    assert narrow.update_p.n_instructions() > 5 * wide.update_p.n_instructions()
    model = compile_model(diagram)
    rng = np.random.default_rng(7)
    x0 = np.asarray(diagram.info["initial_state"], dtype=float)
    P = model.param_vector()
    pieces = [P[s : s + r * c].reshape(c, r).T for s, r, c in ranges]

    def runs(x):
        return [x[s : s + r * c].reshape(c, r).T for s, r, c in split.states]

    for scale in (0.0, 0.3, 2.0):
        x = x0 + rng.normal(scale=scale, size=x0.size)
        t = float(rng.uniform(0, 10))
        for fcn in ("update_p", "output_p"):
            got = np.asarray(getattr(wide, fcn)(t, x, 0.0, P)).ravel()
            want = np.asarray(getattr(narrow, fcn)(t, x, 0.0, P)).ravel()
            np.testing.assert_array_equal(got, want)
            assert np.all(np.isfinite(got))
        rates = update_split(t, *runs(x), 0.0, *pieces)
        rates = np.concatenate([np.asarray(d).T.ravel() for d in rates])
        np.testing.assert_array_equal(rates, np.asarray(narrow.update_p(t, x, 0.0, P)).ravel())


def test_wide_swarm_run_equals_the_expanded_glue(monkeypatch):
    """The whole run (inlined, cse'd step; in-place chunks) against the former SX glue."""
    timepts = np.linspace(0.0, 1.5, 16)
    runs = {}
    for gather in (True, False):
        if not gather:  # the products path: every size counts as small for the glue
            monkeypatch.setattr(_compose, "GATHER_STATES", 10**9)
        diagram = _swarm()
        model = compile_model(diagram)
        assert model.block.update_p.is_a("MXFunction") == gather
        runs[gather] = fb.simulate(diagram, timepts, initial_state=diagram.info["initial_state"])
    np.testing.assert_array_equal(runs[True].states, runs[False].states)
    np.testing.assert_array_equal(runs[True].outputs, runs[False].outputs)
    moved = np.abs(runs[True].states[:, -1] - runs[True].states[:, 0]).max()
    assert moved > 1e-3, "the swarm must move for the comparison to mean much"


def test_gains_in_the_wiring_keep_the_products():
    """A summed or scaled input is not a copy: the glue multiplies it out (and agrees)."""
    diagram = _swarm()
    blocks = [symbolic_block(b) for b in diagram.blocks]
    connect, input_map, output_map = sparse_wiring(diagram)
    connect = sp.csr_matrix(connect, copy=True)
    connect.data[0] = 0.5  # one input now reads half a signal
    block = compose(blocks, connect, input_map, output_map, simd=_simd.batched)
    assert block.update_p.is_a("SXFunction")
    x = np.asarray(diagram.info["initial_state"], dtype=float)
    P = compile_model(diagram).param_vector()
    assert np.all(np.isfinite(np.asarray(block.update_p(0.0, x, 0.0, P))))


def _one_second_run():
    """A compiled swarm, its output times over 1 s, its start state and one run."""
    diagram = _swarm()
    model = compile_model(diagram)
    timepts = np.linspace(0.0, 1.0, 11)
    x0 = np.asarray(diagram.info["initial_state"], dtype=float)
    return model, timepts, x0, model.simulate(timepts, initial_state=x0)


def test_wide_run_equals_the_mapped_integrator():
    """simulate's chunks (split step, in place) give what ``integrator()`` gives."""
    model, timepts, x0, resp = _one_second_run()
    P = model.param_vector()
    X = model.integrator(timepts)(x0, np.zeros((model.ninputs, timepts.size)), P)
    np.testing.assert_array_equal(resp.states[:, 1:], np.asarray(X))


def test_chunk_buffers_are_reused_between_runs_and_never_shared():
    """A swarm's chunk buffers (tens of MB of work vector) are made once per model."""
    from formation_blocks.engine.model import _Buffered

    model, timepts, x0, first = _one_second_run()
    pooled = dict(model._cache[("buffers",)])  # chunk function -> its one buffer
    assert pooled
    second = model.simulate(timepts, initial_state=x0)
    for fun, buffer in pooled.items():
        assert model._cache[("buffers",)][fun] is buffer  # the same buffer served the second run
    np.testing.assert_array_equal(first.states, second.states)
    np.testing.assert_array_equal(first.outputs, second.outputs)
    # while one is taken, another caller gets a new one
    fun = next(iter(pooled))
    taken = _Buffered.take(model._cache, fun)
    assert _Buffered.take(model._cache, fun) is not taken


def test_chunk_buffers_kept_are_bounded_across_run_lengths():
    """Runs of many lengths (each its own last chunk) keep POOLED_BUFFERS buffers, the newest."""
    from formation_blocks.engine.model import POOLED_BUFFERS

    model, timepts, x0, _ = _one_second_run()
    lengths = range(3, 3 + POOLED_BUFFERS + 3)  # 2 .. intervals: one chunk function each
    for npts in lengths:
        model.simulate(timepts[:npts], initial_state=x0)
    pool = model._cache[("buffers",)]
    assert len(pool) == POOLED_BUFFERS
    newest = [model._chunk_unrolled(model._time_grid(timepts[:npts], None, "rk4")[1].fun, npts - 1)
              for npts in lengths[-POOLED_BUFFERS:]]  # fmt: skip
    assert list(pool) == newest


def test_rk4_kernels_give_the_mx_step_bit_for_bit():
    """The fused stage and sum are the MX step's expressions, special values included."""
    rows, cols = 6, _simd.RK4_MIN  # at the threshold
    stage, combine = _simd.rk4_kernels(rows, cols)
    assert _simd.rk4_kernels(rows, _simd.RK4_MIN // rows - 1) is None  # too small: MX
    rng = np.random.default_rng(3)
    x, *k = (rng.normal(scale=10.0, size=(rows, cols)) for _ in range(5))
    x.flat[:4] = [-0.0, 0.0, np.inf, np.nan]
    k[0].flat[:4] = [0.0, -0.0, 1.0, 2.0]
    h = 0.01 / 6
    xs, ks = ca.MX.sym("x", rows, cols), [ca.MX.sym(f"k{i}", rows, cols) for i in range(4)]
    mx_stage = ca.Function("s", [xs, ks[0]], [xs + h * ks[0]])
    mx_sum = ca.Function("c", [xs, *ks], [xs + h * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])])
    for got, want in ((stage(x, k[0], h), mx_stage(x, k[0])), (combine(x, *k, h), mx_sum(x, *k))):
        got, want = np.asarray(got), np.asarray(want)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
    # an absent argument is a zero, as CasADi passes it
    empty = ca.DM(rows, cols)  # structurally zero
    np.testing.assert_array_equal(
        np.asarray(stage(x, empty, h)), np.asarray(mx_stage(x, np.zeros_like(x)))
    )


def test_swarm_steps_use_the_fused_rk4_kernels():
    model = compile_model(_swarm())
    fun = model._integrator(0.01, 10, 1, "rk4")
    called = {g.name() for g in fun.find_functions()}
    big = [(r, c) for _, r, c in model.block.param_split.states if r * c >= _simd.RK4_MIN]
    assert big and all({f.name() for f in _simd.rk4_kernels(r, c)} <= called for r, c in big)
