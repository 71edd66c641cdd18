"""Setup: what a swarm pays before its first step, without changing a number.

The engine integrates a swarm (a model composed by gathers, ``param_split``) with
an unrolled chunk that reads the parameters once, instead of a ``mapaccum`` whose
construction cost most of the first call. These tests hold the unrolled chunk to
the ``mapaccum`` bit for bit, on the real compiler's kernels.
"""

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine.codegen import simd as _simd
from formation_blocks.engine.model import _Buffered, compile_model

pytestmark = pytest.mark.skipif(not _simd.available(), reason="needs a C compiler")

N = 120  # 2172 states: past GATHER_STATES, so composed by gathers (param_split)


@pytest.fixture(scope="module")
def swarm():
    graph = fb.CommunicationGraph.erdos_renyi_tree(N, rng=4)
    diagram = fb.formation_diagram(shape=fb.grid(N), graph=graph, correction=True)
    model = compile_model(diagram)
    assert model.block.param_split is not None
    return diagram, model


def _evaluate(chunk, ins, model, count, per_row=True):
    X, Y = np.empty((count, model.nstates)), np.empty((count, model.noutputs))
    outs = (*X, *Y) if per_row else (X.reshape(-1), Y.reshape(-1))
    _Buffered(chunk)(ins, outs)
    return X, Y


@pytest.mark.parametrize("count", [1, 4])
def test_unrolled_chunk_equals_the_mapaccum_bit_for_bit(swarm, count):
    diagram, model = swarm
    timepts = np.linspace(0.0, 0.1 * count, count + 1)
    fun = model._time_grid(timepts, None, "rk4")[1].fun
    rng = np.random.default_rng(3)
    x0 = np.asarray(diagram.info["initial_state"], dtype=float)
    x0 = x0 + rng.normal(scale=0.2, size=x0.size)  # off the start, so every block works
    t0 = np.sort(rng.uniform(0.0, 5.0, count))  # uneven: a column read twice would show
    U0 = rng.normal(size=(count, model.ninputs))
    U1 = rng.normal(size=(count, model.ninputs))
    P = model.param_vector()
    unrolled = model._chunk_unrolled(fun, count)
    mapped = model._chunk(fun, count)
    assert unrolled.size_in(4) == (model.nparams, 1)  # P once, not once per interval
    assert unrolled.n_out() == 2 * count  # x_1 .. x_count, y_0 .. y_count-1: one row each
    X, Y = _evaluate(unrolled, (x0, t0, U0.ravel(), U1.ravel(), P), model, count)
    Pm = np.tile(P, count)
    Xm, Ym = _evaluate(mapped, (x0, t0, U0.ravel(), U1.ravel(), Pm), model, count, per_row=False)
    np.testing.assert_array_equal(X, Xm)
    np.testing.assert_array_equal(Y, Ym)
    assert np.all(np.isfinite(X)) and np.abs(X[-1] - x0).max() > 1e-4  # it integrated
    # the intervals chain: the last state is the interval function applied count times
    x = x0
    for k in range(count):
        x = np.asarray(fun(x, t0[k], U0[k], U1[k], P)[0]).ravel()
    np.testing.assert_array_equal(X[-1], x)
    # and it reads P: other parameters, other states
    other = P * 1.01
    Xo, _ = _evaluate(unrolled, (x0, t0, U0.ravel(), U1.ravel(), other), model, count)
    assert not np.array_equal(Xo, X)


def test_a_swarm_run_builds_no_mapaccum(swarm):
    """simulate integrates a swarm with the unrolled chunk (the mapaccum took most of setup)."""
    diagram, model = swarm
    model._cache.clear()
    timepts = np.linspace(0.0, 7.0, 71)  # 70 intervals: a full chunk and a shorter one
    resp = model.simulate(timepts, initial_state=diagram.info["initial_state"])
    kinds = {key[0] for key in model._cache if isinstance(key, tuple)}
    assert "chunk_unrolled" in kinds and "chunk" not in kinds
    X = model.integrator(timepts)(diagram.info["initial_state"], 0.0, model.param_vector())
    np.testing.assert_array_equal(resp.states[:, 1:], np.asarray(X))  # integrator(): mapaccum


def test_builders_pause_the_cyclic_collector_and_restore_it():
    """formation_diagram and compile_model run without the collector (its full passes
    walk the whole heap of a swarm being built), and leave it as they found it."""
    import gc

    from formation_blocks.blocks.control import closed_loop_vehicle
    from formation_blocks.engine.nogc import without_gc

    seen = []

    def vehicle(i, name):
        seen.append(gc.isenabled())
        return closed_loop_vehicle(name=name)

    assert gc.isenabled()
    diagram = fb.formation_diagram(vehicle_factory=vehicle, correction=False)  # the thesis's 6
    assert seen == [False] * 6 and gc.isenabled()

    @without_gc
    def fails():
        seen.append(gc.isenabled())
        raise KeyError("boom")

    with pytest.raises(KeyError, match="boom"):
        fails()
    assert seen[-1] is False and gc.isenabled()  # restored on an error too
    gc.disable()
    try:
        compile_model(diagram)
        assert not gc.isenabled()  # a caller's own pause is left alone
    finally:
        gc.enable()


def test_casadi_nlsys_signal_tables_are_nlsys_own():
    """casadi_nlsys builds the signal tables itself (no regex per name); they are the
    ones ct.nlsys builds from the same names, and a '.' in a name is refused as there."""
    import casadi as ca
    import control as ct

    from formation_blocks.core.block import casadi_nlsys

    inputs, outputs = ["a[0]", "b", "a[0]"], ["y[0]", "y[1]"]  # a repeated name, as ct allows
    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", 0), ca.SX.sym("u", 3)
    out = ca.Function("out", [t, x, u], [ca.vertcat(u[0] + u[2], u[1])])
    ours = casadi_nlsys(None, out, inputs=inputs, outputs=outputs, name="blk")
    theirs = ct.nlsys(None, lambda t, x, u, p: u[:2], inputs=inputs, outputs=outputs, name="blk")
    assert ours.input_index == theirs.input_index and ours.output_index == theirs.output_index
    assert (ours.ninputs, ours.noutputs) == (3, 2) and ours.input_labels == theirs.input_labels
    with pytest.raises(ValueError, match=r"invalid output name 'y\.1'"):
        casadi_nlsys(None, out, inputs=inputs, outputs=["y[0]", "y.1"], name="blk")
    with pytest.raises(ValueError, match=r"'\.' not allowed"):
        ct.nlsys(None, lambda t, x, u, p: u[:2], inputs=inputs, outputs=["y[0]", "y.1"])
    with pytest.raises(TypeError, match="input names must be strings"):
        casadi_nlsys(None, out, inputs=["a", 3, "c"], outputs=outputs, name="blk")


@pytest.mark.parametrize("count", [10, 3000])
def test_a_batch_library_wrong_in_one_checked_column_is_refused(count):
    """The load check (_simd._agrees) interprets a swarm's batch on some columns only:
    the first and last CHECK_COLUMNS (vector loop start, scalar tail) and drawn ones.
    A library off in any of them is refused; the right one passes."""
    import casadi as ca

    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    sx = ca.Function("f", [t, x, u], [ca.vertcat(ca.sin(x) * u[0] + t, u[1] * x[0])])
    T, X, U = ca.MX.sym("t"), ca.MX.sym("x", 3, count), ca.MX.sym("u", 2, count)
    (Y,) = sx.map(count, "serial").call([T, X, U])
    right = ca.Function("lib", [T, X, U], [Y])
    assert _simd._agrees(right, sx, count)
    k = _simd.CHECK_COLUMNS
    checked = [0, count - 1] if count > 3 * k else list(range(count))
    for col in checked:
        bump = np.zeros((4, count))
        bump[3, col] = 1e-3
        wrong = ca.Function("lib", [T, X, U], [Y + ca.DM(bump)])
        assert not _simd._agrees(wrong, sx, count), col
