"""Numerical blow-ups never look like results."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine.model import MAX_GROWTH, SimulationError, compile_model, simulate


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
    """dt = 0.04 is past the stability limit of the consensus pole -kappa."""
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


def test_rk4_stable_radius_is_inside_the_stability_region():
    """|R(z)| <= 1 on the half-disc of RK4_STABLE_RADIUS (its boundary, by the maximum
    modulus principle), and the half-disc cannot be made much larger."""
    from formation_blocks.engine.model import RK4_STABLE_RADIUS, _amplification

    rho = RK4_STABLE_RADIUS
    arc = rho * np.exp(1j * np.linspace(np.pi / 2, 3 * np.pi / 2, 100001))
    axis = 1j * np.linspace(-rho, rho, 100001)
    # (1 - y^6/72 + y^8/576 on the axis: 1 up to rounding near 0; the check allows 1e-9)
    assert np.abs(_amplification(np.concatenate([arc, axis]), "rk4")).max() <= 1.0 + 1e-12
    wider = 2.62 * np.exp(1j * np.linspace(np.pi / 2, 3 * np.pi / 2, 100001))
    assert np.abs(_amplification(wider, "rk4")).max() > 1.0


def _linear_model(fast: float):
    """Eigenvalues fast, -1, -2 with a coupling of 5000 (||A||_inf = 5001)."""
    A = np.array([[fast, 0.0, 0.0], [0.0, -1.0, 5000.0], [0.0, 0.0, -2.0]])
    return compile_model(ct.ss(A, np.zeros((3, 1)), np.eye(3), 0))


def test_step_check_proves_a_step_by_the_balanced_norm():
    """lambda dt = -1 with ||A||_inf dt = 50: the balanced norm proves it, no eigenvalues."""
    model = _linear_model(-100.0)
    model.check_step(np.linspace(0, 1, 101), initial_state=[1, 1, 1], dt=0.01)
    assert model._cache.get("step_check_eigs", 0) == 0


@pytest.mark.parametrize(("fast", "refused"), [(-270.0, False), (-290.0, True)])
def test_step_check_decides_by_eigenvalues_where_the_norm_proves_nothing(fast, refused):
    """lambda dt = -2.7 is outside the half-disc but inside RK4's region (|R| = 0.88):
    accepted; -2.9 (|R| = 1.19) is refused, with the eigenvalue named."""
    model = _linear_model(fast)
    check = lambda: model.check_step(  # noqa: E731
        np.linspace(0, 1, 101), initial_state=[1, 1, 1], dt=0.01
    )
    if refused:
        with pytest.raises(SimulationError, match=r"eigenvalue -290"):
            check()
    else:
        check()
    assert model._cache["step_check_eigs"] == 1


def test_step_check_norm_bounds_the_thesis_eigenvalues():
    """For the thesis model at random sweep gains the proof holds, and it is a true bound:
    every eigenvalue (dense, all of them) has |lambda dt| <= the balanced norm times dt."""
    from formation_blocks.engine.model import RK4_STABLE_RADIUS, _balanced_norm

    diagram = fb.formation_diagram(correction=True)
    model = compile_model(diagram)
    x0 = diagram.info["initial_state"]
    T = np.linspace(0, 1, 101)
    rng = np.random.default_rng(3)
    for _ in range(5):
        params = {"k1x": rng.uniform(0.2, 0.4), "k2y": rng.uniform(0.3, 0.6),
                  "kp": float(np.exp(rng.uniform(np.log(30.0), np.log(300.0))))}  # fmt: skip
        P = model.param_vector(params)
        model.check_step(T, P, x0)
        J = model._cache["jac_x"](0.0, x0, np.zeros(model.ninputs), P)
        colind, row = J.sparsity().get_ccs()
        col = np.repeat(np.arange(model.nstates), np.diff(colind))
        bound = _balanced_norm(np.abs(np.asarray(J.nonzeros())), np.asarray(row), col,
                               model._cache["step_check_scale"], model.nstates)  # fmt: skip
        rho = np.abs(np.linalg.eigvals(J.full())).max()
        assert rho <= bound * (1 + 1e-12)
        assert bound * 0.01 <= RK4_STABLE_RADIUS
    assert model._cache.get("step_check_eigs", 0) == 0


def test_a_large_jacobian_is_balanced_sparse_and_still_bounds_its_eigenvalues():
    """Past DENSE_BALANCING states the scaling comes from sparse sweeps: 300 blocks
    [[-100, 5e4], [-0.01, -2]] (eigenvalues -94.6 and -7.4, ||A||_inf dt = 500) are
    proved stable at dt = 0.01 without an eigenvalue or a dense matrix, and the bound
    holds. A block with an eigenvalue -298 (lambda dt outside RK4's region) is refused."""
    import scipy.sparse as sps

    from formation_blocks.engine import stability

    blocks = (stability.DENSE_BALANCING + 100) // 2
    n = 2 * blocks
    for fast, refused in ((-100.0, False), (-300.0, True)):
        parts = [np.array([[-100.0, 5e4], [-0.01, -2.0]]) for _ in range(blocks)]
        parts[blocks // 2][0, 0] = fast
        A = sps.block_diag(parts).toarray()
        model = compile_model(ct.ss(A, np.zeros((n, 1)), np.zeros((1, n)), 0))
        check = lambda m=model: m.check_step(  # noqa: E731
            np.linspace(0, 0.1, 11), initial_state=np.ones(n), dt=0.01
        )
        if refused:
            with pytest.raises(SimulationError, match=r"eigenvalue -298"):
                check()
            continue
        check()
        assert model._cache.get("step_check_eigs", 0) == 0  # the norm proved it
        scale = model._cache["step_check_scale"]
        J = model._cache["jac_x"](0.0, np.ones(n), np.zeros(1), model.param_vector())
        colind, row = J.sparsity().get_ccs()
        col = np.repeat(np.arange(n), np.diff(colind))
        a = np.abs(np.asarray(J.nonzeros()))
        bound = stability._balanced_norm(a, np.asarray(row), col, scale, n)
        assert 94.6 <= bound <= stability.RK4_STABLE_RADIUS / 0.01  # >= rho, proves dt
        assert stability._balanced_norm(a, np.asarray(row), col, np.ones(n), n) > 5e4
