"""Numerical guards fail closed: NaN, inf or overflow inside a check is a refusal, not a pass."""

from __future__ import annotations

import math
import re
import warnings

import casadi as ca
import control as ct
import numpy as np
import pytest

from formation_blocks.engine.model import SimulationError, simulate
from formation_blocks.scenario.model import Scenario, ScenarioError

TIMES = np.linspace(0.0, 1.0, 11)


def _decay(a: float) -> ct.NonlinearIOSystem:
    """dx/dt = -a x + u: one eigenvalue, -a."""
    return ct.nlsys(
        lambda t, x, u, p: -p["a"] * x + u,
        lambda t, x, u, p: x,
        inputs=1, outputs=1, states=1, params={"a": a}, name="decay",
    )  # fmt: skip


@pytest.mark.parametrize("a", [1e10, 1e100, 1e200, 1e300])
def test_step_check_refuses_an_eigenvalue_whose_amplification_overflows(a):
    """RK4's R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 is inf - inf = NaN for z = -1e98."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on the way to the refusal
        with pytest.raises(SimulationError, match=r"past the stability limit of rk4") as err:
            simulate(_decay(a), TIMES, initial_state=[1.0], dt=0.01)
    assert f"{-a:.4g}" in str(err.value) and "dt <= " in str(err.value)


def test_step_check_refuses_a_linearization_that_is_not_finite():
    """df/dx = -a^2 overflows to -inf for a = 1e200: no eigenvalue to check, so no run."""
    sys = ct.nlsys(
        lambda t, x, u, p: -(p["a"] * p["a"]) * x + u,
        lambda t, x, u, p: x,
        inputs=1, outputs=1, states=1, params={"a": 1e200}, name="square",
    )  # fmt: skip
    with pytest.raises(SimulationError, match="not finite numbers.*check the parameters"):
        simulate(sys, TIMES, initial_state=[1.0], dt=0.01)


def test_a_stable_step_still_runs():
    response = simulate(_decay(50.0), TIMES, initial_state=[1.0], dt=0.01)
    np.testing.assert_allclose(response.states[0, -1], math.exp(-50.0), rtol=1e-3, atol=1e-15)


@pytest.mark.parametrize("growth", [float("nan"), float("inf"), 0.0, -1.0, True, "1e12"])
def test_max_growth_that_would_switch_the_bound_off_is_refused(growth):
    with pytest.raises(ValueError, match="max_growth = .*positive finite factor, or None"):
        simulate(_decay(1.0), TIMES, initial_state=[1.0], max_growth=growth)


def test_growth_bound_of_a_huge_factor_still_stops_a_blow_up():
    """max_growth * scale overflows to inf: the bound is the largest float, not off."""
    grow = ct.nlsys(
        lambda t, x, u, p: x * x + u, lambda t, x, u, p: x,
        inputs=1, outputs=1, states=1, name="grow",
    )  # fmt: skip
    with pytest.raises(SimulationError, match="diverged"):
        simulate(grow, np.linspace(0, 2, 21), initial_state=[1.0], dt=0.01, max_growth=1e308,
                 check_step=False)  # fmt: skip


@pytest.mark.parametrize("key", ["gains.k1x", "vehicle.m", "correction.kp", "correction.h1"])
@pytest.mark.parametrize("value", [1e100, 1e300, 1e-300, -1e300, 1e13])
def test_extreme_finite_parameters_are_refused_by_name(key, value):
    table, name = key.split(".")
    with pytest.raises(ScenarioError, match=rf"{key}: .*(out of range|must be)"):
        Scenario.from_dict({table: {name: value}, "run": {"duration": 1.0}})


def test_a_certificate_of_non_finite_numbers_is_refused():
    """The QP's exact-penalty certificate: an overflowed scale used to accept any residual."""
    from formation_blocks.blocks.reference import _exact_penalty_optimum

    A = ca.DM.eye(2)
    check = _exact_penalty_optimum(A.sparsity().serialize())
    ok = [1.0, 1.0], A, [0.0, 0.0], [0.0, 0.0], [-1.0, -1.0], [1.0, 1.0], 10.0
    assert float(check(*ok)) == 1.0
    huge = [1e300, 1.0], A, [1e10, 0.0], [0.0, 0.0], [-1e11, -1.0], [1e11, 1.0], 10.0
    assert float(check(*huge)) == 0.0  # weights * c overflows: not a certificate
    nan = [1.0, 1.0], A, [0.0, 0.0], [float("nan"), 0.0], [-1.0, -1.0], [1.0, 1.0], 10.0
    assert float(check(*nan)) == 0.0


def test_the_mpc_plan_check_refuses_a_nan_answer():
    """A solver's NaN used to pass: the residual's mmax skips it."""
    from formation_blocks.blocks.governors.mpc import _accepted

    A, z, uba = ca.MX.sym("A", 2, 2), ca.MX.sym("z", 2), ca.MX.sym("uba", 2)
    check = ca.Function("accepted", [A, z, uba], [_accepted(A, z, uba)])
    assert float(check(ca.DM.eye(2), [0.5, 0.5], [1.0, 1.0])) == 1.0
    assert float(check(ca.DM.eye(2), [0.5, 2.0], [1.0, 1.0])) == 0.0  # a row not met
    assert float(check(ca.DM.eye(2), [float("nan"), 0.5], [1.0, 1.0])) == 0.0
    assert float(check(ca.DM.eye(2), [1e308, 1e308], [ca.inf, ca.inf])) == 0.0  # overflows


# --------------------------------------------------------------------------- property

KEYS = [
    "gains.k1x", "gains.k1z", "gains.k2x", "gains.k1phi", "vehicle.m", "vehicle.Ixx",
    "vehicle.theta_max", "correction.kp", "correction.h1", "correction.slack_weight",
]  # fmt: skip


def test_parameters_drawn_over_the_float_range_are_refused_clearly_or_run_finite():
    """Log-uniform magnitudes from 1e-308 to 1e308: one clear line, or a finite run that
    agrees with the run at half the step."""
    rng = np.random.default_rng(7)
    outcomes = {"refused": 0, "ran": 0}
    # the whole float range, then the range the schema accepts (where the engine decides)
    decades = [rng.uniform(-308, 308) for _ in range(24)] + [
        rng.uniform(-12, 12) for _ in range(16)
    ]
    for decade in decades:
        key = KEYS[rng.integers(len(KEYS))]
        value = float(10.0**decade)
        table, name = key.split(".")
        tables = {table: {name: value}, "run": {"duration": 0.6}}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)  # no overflow on the way
                run = Scenario.from_dict(tables).run(warn=False)
        except ScenarioError as err:  # names a key: this one, or the rule it breaks
            assert re.match(rf"{table}\.\w+: ", str(err)) and "\n" not in str(err), str(err)
            outcomes["refused"] += 1
            continue
        except SimulationError as err:  # the step check or the growth bound, one line
            assert "dt" in str(err) and "\n" not in str(err), str(err)
            outcomes["refused"] += 1
            continue
        outcomes["ran"] += 1
        J = run.metrics["J_total"]
        assert math.isfinite(J) and np.all(np.isfinite(run.response.states)), (key, value)
        half = Scenario.from_dict({**tables, "run": {"duration": 0.6, "dt": 0.005}})
        assert half.run(warn=False).metrics["J_total"] == pytest.approx(J, rel=1e-3), (key, value)
    assert outcomes["refused"] >= 20 and outcomes["ran"] >= 3
