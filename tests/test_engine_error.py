"""The integration error is watched over the whole run, not only at its start.

The step check at t = 0 sees the linearization there; a run that becomes stiff
later, or whose step stands on a spurious fixed point of RK4, was accepted and
settled at a wrong value. Step doubling on a part of the output intervals (and
the last) catches it, names the time and a step that works.
"""

from __future__ import annotations

import re
import warnings

import casadi as ca
import control as ct
import numpy as np
import pytest

import formation_blocks as fb


def _tanh_decay():
    """dx/dt = -1000 tanh(x): mild at x = 5 (the start check passes), stiff near 0."""
    upd = fb.make_function("tanh_update", lambda t, x, u: -1000 * ca.tanh(x), 1, 0)
    out = fb.make_function("tanh_output", lambda t, x, u: x, 1, 0)
    return fb.casadi_nlsys(upd, out, inputs=[], outputs=["y"], states=["x"], name="tanh")


def _suggested(err) -> float:
    return float(re.search(r"[Uu]se dt <= ([0-9.e-]+) s", str(err)).group(1))


def test_a_run_that_settles_on_a_spurious_fixed_point_is_refused():
    T = np.linspace(0.0, 1.0, 101)
    sys = _tanh_decay()
    with pytest.raises(fb.SimulationError, match=r"inaccurate at t = 0 s.*use dt <=") as info:
        fb.simulate(sys, T, initial_state=[5.0])
    assert info.value.state == "x" and info.value.response is not None
    spurious = fb.simulate(sys, T, initial_state=[5.0], check_error=False)
    assert spurious.states[0, -1] == pytest.approx(2.2729, abs=1e-3)  # what it used to give
    good = fb.simulate(sys, T, initial_state=[5.0], dt=_suggested(info.value))
    assert abs(good.states[0, -1]) < 1e-9  # the true solution has decayed to 0


def _saturated_loop(gain):
    return ct.nlsys(lambda t, x, u, p: -gain * np.clip(x - 1.0, -0.05, 0.05), None,
                    states=1, inputs=0, outputs=1, name="saturated")  # fmt: skip


@pytest.mark.parametrize(("gain", "uneven"), [(400.0, False), (400.0, True), (1000.0, False)])
def test_a_loop_that_becomes_stiff_after_the_start_is_caught_where_it_does(gain, uneven):
    """Saturated at the start (df/dx = 0: the start check passes), too stiff for the step
    once it leaves saturation: it used to end 0.8 % (gain 400, oscillating) or 8 % (gain
    1000, at rest) off. Both kinds of grid."""
    T = np.linspace(0.0, 3.0, 301)
    if uneven:
        T = np.sort(np.r_[T, T[1:-1:7] + 0.003])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the traced block's notice
        with pytest.raises(fb.SimulationError, match="inaccurate|past the stability") as info:
            fb.simulate(_saturated_loop(gain), T, initial_state=[0.0])
        assert info.value.time > 0.0  # found after the start, which the start check passed
        off = fb.simulate(_saturated_loop(gain), T, initial_state=[0.0], check_error=False)
        assert abs(off.states[0, -1] - 1.0) > 1e-3
        good = fb.simulate(_saturated_loop(gain), T, initial_state=[0.0],
                           dt=_suggested(info.value))  # fmt: skip
        mild = fb.simulate(_saturated_loop(200.0), T, initial_state=[0.0])  # not stiff: passes
    assert good.states[0, -1] == pytest.approx(1.0, abs=1e-9)
    assert mild.states[0, -1] == pytest.approx(1.0, abs=1e-9)


def _tanh_with_gain():
    """dx/dt = -k tanh(x), the gain a parameter: k = 1000 is stiff near 0, k = 10 is not."""
    upd = fb.make_function("tanhk_update", lambda t, x, u, q: -q.k * ca.tanh(x), 1, 0,
                           params=["k"])  # fmt: skip
    out = fb.make_function("tanhk_output", lambda t, x, u, q: x, 1, 0, params=["k"])
    return fb.casadi_nlsys(upd, out, inputs=[], outputs=["y"], states=["x"], name="tanhk",
                           params={"k": 10.0})  # fmt: skip


@pytest.mark.parametrize("uneven", [False, True])
def test_a_batch_watches_each_runs_error_and_names_the_run(uneven):
    """simulate_batch checks every run as simulate does (both kinds of grid); the run
    that settles spuriously is named, the mild one passes, and the switch turns it off."""
    T = np.linspace(0.0, 1.0, 101)
    if uneven:
        T = np.sort(np.r_[T, T[1:-1:7] + 0.003])
    model = fb.compile_model(_tanh_with_gain())
    sets = [{"k": 10.0}, {"k": 1000.0}]
    with pytest.raises(fb.SimulationError, match="inaccurate") as info:
        model.simulate_batch(T, sets, initial_state=[5.0])
    assert info.value.run == 1 and info.value.state == "x"
    alone = model.simulate(T, initial_state=[5.0], params=sets[1], check_error=False)
    off = model.simulate_batch(T, sets, initial_state=[5.0], check_error=False)
    np.testing.assert_array_equal(off[1].states, alone.states)  # the numbers are the same
    mild = model.simulate_batch(T, sets[:1] * 2, initial_state=[5.0])
    fine = model.simulate(T, initial_state=[5.0], params=sets[0], dt=0.001)
    np.testing.assert_allclose(mild[1].states, fine.states, atol=1e-6)  # accurate: accepted
