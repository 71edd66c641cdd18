"""Numerical blow-ups never look like results (issue 9 item 5, issue 16 section 2)."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine import MAX_GROWTH, SimulationError, compile_model, simulate


def test_kappa_past_the_rk4_limit_is_refused_up_front():
    """[links] kappa = 300 at dt = 0.01: RK4's real-axis limit is 2.785 / dt = 278.5."""
    with pytest.raises(SimulationError, match=r"eigenvalue -300.*dt <= 0\.00\d+") as err:
        fb.run_formation(correction=False, kappa=300.0, duration=1.0)
    assert err.value.time == 0.0 and err.value.state


def test_stiff_reference_gain_is_refused():
    """kp = 1e5 without correction: poles -7.5 +- 316j, past RK4's imaginary limit 2.83/dt."""
    with pytest.raises(SimulationError, match=r"316"):
        fb.run_formation(
            correction=False, controller=fb.ReferenceControllerParams(kp=1e5), duration=1.0
        )


def test_a_stable_step_is_accepted_close_to_the_limit():
    run = fb.run_formation(correction=False, kappa=250.0, duration=1.0)
    assert np.all(np.isfinite(run.response.states))


def test_thesis_dt_too_large_is_refused():
    """issue 9: dt = 0.04 is past the stability limit of the consensus pole -kappa."""
    with pytest.raises(SimulationError, match="dt = 0.04 s is past"):
        fb.run_formation(correction=False, dt=0.04, output_step=0.04, duration=1.2)


def test_growth_bound_stops_long_before_inf():
    diagram = fb.formation_diagram(correction=False)
    T = np.linspace(0, 3, 301)
    with pytest.raises(SimulationError, match="grew past") as err:
        simulate(
            diagram,
            T,
            initial_state=diagram.info["initial_state"],
            params={"kappa": 300.0},
            check_step=False,
        )
    resp = err.value.response
    k = int(np.argmin(np.abs(T - err.value.time)))
    assert np.all(np.isfinite(resp.states[:, :k]))  # the partial response is kept
    assert np.all(np.isfinite(resp.states[:, k]))  # stopped at ~1e12, far from inf
    assert np.abs(resp.states[:, k]).max() < 1e3 * MAX_GROWTH
    assert np.all(np.isnan(resp.states[:, k + 1 :]))
    assert "grew past" in str(err.value) and err.value.state in resp.state_labels


def test_blow_up_with_the_correction_qp_is_a_simulation_error():
    """With correction on, the blow-up reaches the QP: still a SimulationError with its time."""
    diagram = fb.formation_diagram(correction=True)
    x0 = diagram.info["initial_state"].copy()
    x0[diagram.state_labels.index("consensus1_xi[0]")] = 1.0
    with pytest.raises(SimulationError, match="diverged at t =") as err:
        simulate(
            diagram,
            np.linspace(0, 6, 601),
            initial_state=x0,
            params={"kappa": 400.0},
            check_step=False,
            max_growth=None,
        )
    assert err.value.response is not None and 0 < err.value.time < 6


def test_an_error_raised_inside_the_model_becomes_a_simulation_error():
    """A CasADi RuntimeError mid-run (as from a QP given inf bounds) keeps time and partial run."""

    def out(t, x, u, p):
        if abs(x[0]) > 5.0:
            raise RuntimeError("Ill-posed problem detected: LBA[0] <= UBA[0] failed: inf")
        return x

    plant = ct.nlsys(lambda t, x, u, p: x, out, states=1, inputs=0, outputs=1, name="grow")
    T = np.linspace(0, 3, 301)
    with pytest.warns(UserWarning, match="not CasADi-backed"):
        with pytest.raises(SimulationError, match="Ill-posed problem") as err:
            simulate(plant, T, initial_state=[1.0])
    assert err.value.time == pytest.approx(np.log(5.0), abs=0.02)
    states = err.value.response.states[0]
    assert np.all(np.isfinite(states[: int(np.log(5.0) / 0.01) - 1]))


def test_non_finite_inputs_are_refused():
    veh = fb.closed_loop_vehicle()
    T = np.linspace(0, 1, 11)
    with pytest.raises(ValueError, match="inputs must be finite"):
        simulate(veh, T, inputs=[0, 0, np.nan, 0])
    U = np.zeros((4, 11))
    U[1, 5] = np.inf
    with pytest.raises(ValueError, match="input 1 at time point 5"):
        simulate(veh, T, inputs=U)


def test_sizes_are_checked_before_any_allocation():
    with pytest.raises(ValueError, match=r"integration steps"):
        fb.run_formation(correction=False, dt=1e-300)
    with pytest.raises(ValueError, match=r"GiB"):
        fb.run_formation(correction=False, duration=1e12)
    model = compile_model(fb.closed_loop_vehicle())
    with pytest.raises(ValueError, match=r"integration steps"):
        model.simulate(np.linspace(0, 10, 11), dt=1e-12)
