"""User functions are called only as python-control calls them.

A plain ``ct.nlsys`` is traced, probed and checked by calling its functions before a
run. That is harmless for a function without side effects and wrong for one that
keeps state: :mod:`formation_blocks.core.purity` reads the bytecode, and a system
with side effects runs in a NumPy loop that calls python-control's own evaluation
once per evaluation (:mod:`formation_blocks.engine.pyloop`).
"""

from __future__ import annotations

import warnings

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.purity import impure_reason, impure_system

GAIN = 2.0
LOG: list = []
TABLE = {"calls": 0}
RNG = np.random.default_rng(0)


def _helper(x):
    return np.sin(x)


def _pure_arith(t, x, u, params):
    return -GAIN * x + _helper(u)


def _pure_local_buffer(t, x, u, params):
    dx = np.zeros(2)
    dx[0] = x[1]
    dx[1:] = -params.get("k", 1.0) * x[0] + u[0]
    return np.add(dx, 0.0)


def _pure_comprehension_and_branch(t, x, u, params):
    total = 0.0

    def add(v):
        nonlocal total  # a cell of this call: local to it
        total += v

    for v in [xi * 2 for xi in x]:
        add(v)
    return -x if total > 0 else x


def _appends(t, x, u, params):
    LOG.append(t)
    return -x


def _counts_in_a_global_dict(t, x, u, params):
    TABLE["calls"] = TABLE["calls"] + 1
    return -x


def _writes_a_global(t, x, u, params):
    global GAIN
    GAIN = GAIN * 1.0
    return -x


def _draws(t, x, u, params):
    return -x + 1e-3 * RNG.standard_normal(x.shape)


def _through_a_helper(t, x, u, params):
    return _appends(t, x, u, params)


def _into_out(t, x, u, params):
    buf = np.empty_like(x)
    return np.multiply(x, -1.0, out=GLOBAL_BUF) + buf * 0


GLOBAL_BUF = np.zeros(1)


class _Counter:
    def __init__(self):
        self.n = 0

    def update(self, t, x, u, params):
        self.n += 1
        return -x

    def scaled(self, t, x, u, params):
        return -self.n * x


def _closure_counter():
    calls = 0

    def update(t, x, u, params):
        nonlocal calls
        calls += 1
        return -x

    return update


@pytest.mark.parametrize(
    ("fn", "pure"),
    [
        (_pure_arith, True),
        (_pure_local_buffer, True),
        (_pure_comprehension_and_branch, True),
        (_Counter().scaled, True),
        (_appends, False),
        (_counts_in_a_global_dict, False),
        (_writes_a_global, False),
        (_draws, False),
        (_through_a_helper, False),
        (_into_out, False),
        (_Counter().update, False),
        (_closure_counter(), False),
    ],
    ids=lambda v: getattr(v, "__qualname__", str(v)),
)
def test_side_effects_are_read_from_the_bytecode(fn, pure):
    reason = impure_reason(fn)
    assert (reason is None) is pure, reason


def test_a_kept_verdict_follows_a_rebound_helper(monkeypatch):
    """The verdict is kept per function, and rests on the helper it resolved."""
    assert impure_reason(_pure_arith) is None
    monkeypatch.setitem(globals(), "_helper", lambda x: LOG.append(x) or x)
    assert "append" in impure_reason(_pure_arith)
    monkeypatch.undo()
    assert impure_reason(_pure_arith) is None


def _lag_system(update, name="lag"):
    return ct.nlsys(update, None, states=1, inputs=1, outputs=1, name=name)


def test_a_function_with_side_effects_is_called_only_to_integrate():
    """No call while compiling; four per RK4 step; the answer is the pure twin's."""
    calls = []

    def logged(t, x, u, params):
        calls.append(t)  # a side effect: the function is not traced or probed
        return -x + u

    sys = _lag_system(logged)
    assert "append" in impure_system(sys)
    T = np.linspace(0.0, 1.0, 11)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        resp = fb.simulate(sys, T, 1.0, initial_state=[0.5], dt=0.05)
        twin = fb.simulate(_lag_system(lambda t, x, u, p: -x + u), T, 1.0, [0.5], dt=0.05)
    assert len(calls) == 4 * 20  # ten intervals of two RK4 steps, nothing else
    np.testing.assert_allclose(resp.outputs, twin.outputs, rtol=1e-12, atol=1e-14)
    exact = 1.0 - 0.5 * np.exp(-T)
    np.testing.assert_allclose(resp.outputs, exact, atol=1e-6)


def test_a_counting_discrete_block_sees_python_controls_calls():
    """The update is called once per time point, in python-control's order."""

    def make():
        seen = []

        def update(t, x, u, params):
            seen.append(("update", round(t, 9)))
            return 0.5 * x + u

        def output(t, x, u, params):
            seen.append(("output", round(t, 9)))
            return x

        sys = ct.nlsys(update, output, states=1, inputs=1, outputs=1, dt=0.1, name="count")
        return sys, seen

    T = np.arange(8) * 0.1
    sys_ct, seen_ct = make()
    ref = ct.input_output_response(sys_ct, T, np.sin(T), [1.0])
    sys_fb, seen_fb = make()
    got = fb.simulate(sys_fb, T, np.sin(T), [1.0])
    np.testing.assert_array_equal(got.outputs, ref.outputs)
    assert seen_fb == seen_ct


def test_an_edit_that_adds_a_side_effect_is_followed():
    """The same system object, its update replaced by one that logs: the loop takes over."""
    sys = _lag_system(lambda t, x, u, p: -x + u)
    T = np.linspace(0.0, 1.0, 6)
    first = fb.simulate(sys, T, 1.0, [0.0])
    assert "called as python-control" not in first.message
    log = []
    sys.updfcn = lambda t, x, u, p: log.append(t) or (-x + u)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        second = fb.simulate(sys, T, 1.0, [0.0])
    assert "called as python-control" in second.message and log
    np.testing.assert_allclose(second.outputs, first.outputs, rtol=1e-12, atol=1e-14)


def test_a_batch_of_a_counting_block_sees_python_controls_calls_run_by_run():
    """``compile_model(...).simulate_batch`` follows the same rule as ``simulate``: each
    run is python-control's loop, with that run's params, and nothing else calls."""

    def make():
        seen = []

        def update(t, x, u, params):
            seen.append(round(t, 9))
            return params.get("a", 0.5) * x + u

        return ct.nlsys(update, None, states=1, inputs=1, outputs=1, dt=0.1, name="c"), seen

    T = np.arange(8) * 0.1
    sets = [{"a": 0.5}, {"a": -0.9}]
    refs, seen_ct = [], []
    for p in sets:
        sys_ct, seen = make()
        refs.append(ct.input_output_response(sys_ct, T, np.sin(T), [1.0], params=p))
        seen_ct += seen
    sys_fb, seen_fb = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fb.compile_model(sys_fb)
        assert seen_fb == []  # compiling called nothing
        runs = model.simulate_batch(T, sets, inputs=np.sin(T), initial_state=[1.0])
    for ref, got in zip(refs, runs, strict=True):
        np.testing.assert_array_equal(got.outputs, ref.outputs)
        assert "called as python-control" in got.message
    assert seen_fb == seen_ct
    with pytest.raises(TypeError, match="one dict of name -> value per run"):
        model.simulate_batch(T, np.ones((model.nparams, 2)))
