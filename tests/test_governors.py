"""Reference governors: limits held, unique QP, bounded PD error, the MPC flies."""

from __future__ import annotations

import math

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.governors import (
    GOVERNOR_KINDS,
    GovernorSettings,
    governor_controller,
    governor_correction_function,
    reference_stage,
)
from formation_blocks.metrics import formation_performance, signal, vehicle_limit_violation


@pytest.fixture(scope="module")
def runs_12s():
    return {
        k: fb.run_formation(correction=k, duration=12.0, warn=False)
        for k in ("thesis", "anti_windup", "regularized", "per_vehicle")
    }


def test_thesis_is_the_default_and_unchanged(runs_12s):
    default = fb.run_formation(duration=12.0, warn=False)
    assert default.diagram.info["correction"] == "thesis"
    np.testing.assert_array_equal(default.response.outputs, runs_12s["thesis"].response.outputs)
    assert default.metrics["J_total"] == pytest.approx(79.65, abs=0.01)
    block = default.diagram.block("reference_controller")
    assert block.noutputs == 43 and block.nstates == 12


@pytest.mark.parametrize("kind", ["anti_windup", "regularized", "per_vehicle"])
def test_governors_hold_the_limits(runs_12s, kind):
    run = runs_12s[kind]
    assert run.diagram.info["correction"] == kind
    assert run.metrics["qp_infeasible_steps"] == 0
    assert vehicle_limit_violation(run.response)["max"] <= 1e-6
    assert run.metrics["max_limit_violation"] <= 1e-6


def test_same_signals_as_the_thesis_block():
    thesis = fb.reference_controller()
    for kind in ("anti_windup", "regularized", "per_vehicle"):
        block = governor_controller(kind, shape=fb.line(6) if kind == "per_vehicle" else None)
        assert block.input_labels == thesis.input_labels
        assert block.output_labels == thesis.output_labels
        assert block.state_labels == thesis.state_labels


def _random_cases(rng, count, symmetric):
    for _ in range(count):
        xi = np.r_[rng.normal(size=3), rng.uniform(-0.6, 0.6, 3)]
        dxi = np.r_[rng.normal(scale=1.5, size=3), rng.normal(scale=0.5, size=3)]
        u_r = rng.normal(scale=6.0, size=6)
        d_max = np.abs(rng.normal(scale=2.0, size=3))
        d_min = -d_max if symmetric else -np.abs(rng.normal(scale=2.0, size=3))
        cmd = np.zeros(6)
        cmd[rng.integers(0, 6, size=2)] = 1.0  # two commanded DOFs, four uncommanded
        yield xi, dxi, u_r, d_max, d_min, cmd


@pytest.mark.parametrize("symmetric", [False, True])
def test_regularized_qp_has_one_solution_two_solvers_agree(symmetric):
    rng = np.random.default_rng(12)
    daqp = governor_correction_function(solver="daqp")
    qpoases = governor_correction_function(solver="qpoases")
    active = 0
    for xi, dxi, u_r, d_max, d_min, cmd in _random_cases(rng, 60, symmetric):
        args = (xi, dxi, u_r, d_max, d_min, cmd, 0 * cmd, 0 * cmd)
        a, b = daqp(*args), qpoases(*args)
        active += int(float(a[2]) > 0.5)
        np.testing.assert_allclose(np.asarray(a[0]), np.asarray(b[0]), atol=1e-6)
        assert float(a[1]) == pytest.approx(float(b[1]), abs=1e-6)
    assert active > 30  # the cases exercise the QP, not only the c = 0 short-circuit


def test_regularized_qp_spares_uncommanded_dofs():
    # only z commanded; a correction is needed; the uncommanded DOFs carry far less of it
    rng = np.random.default_rng(3)
    plain = governor_correction_function(settings=GovernorSettings(uncommanded_weight=1.0))
    heavy = governor_correction_function()
    cmd = np.array([0, 0, 1.0, 0, 0, 0])
    spared = 0
    for xi, dxi, u_r, d_max, d_min, _ in _random_cases(rng, 40, False):
        args = (xi, dxi, u_r, d_max, d_min, cmd, 0 * cmd, 0 * cmd)
        c_plain, c_heavy = np.asarray(plain(*args)[0]).ravel(), np.asarray(heavy(*args)[0]).ravel()
        if np.abs(c_plain).max() < 1e-9:
            continue
        other = [0, 1, 3, 4, 5]
        spared += np.linalg.norm(c_heavy[other]) <= np.linalg.norm(c_plain[other]) + 1e-9
    assert spared >= 20


def test_anti_windup_bounds_the_pd_error():
    settings = GovernorSettings()
    run = fb.run_formation(correction="anti_windup", duration=20.0, warn=False)
    r = run.response
    ctrl = fb.ReferenceControllerParams()
    u_r = signal(r, "ddxi_c", 6) - signal(r, "c_a", 6)
    pd_p = u_r - signal(r, "ddxi_r", 6) - ctrl.kd * (signal(r, "dxi_r", 6) - signal(r, "dxi_c", 6))
    bound = np.r_[[settings.error_bound_position] * 3, [settings.error_bound_attitude] * 3]
    assert (np.abs(pd_p).max(axis=1) <= ctrl.kp * bound + 1e-6).all()
    # while the true error grows past the bound (the frame is held back) ...
    err = np.abs(signal(r, "xi_r", 6) - signal(r, "xi_c", 6)).max(axis=1)
    assert err[2] > 10 * settings.error_bound_position
    # ... the correction stays small, where the thesis block winds up to hundreds
    assert np.abs(signal(r, "c_a", 6)).max() < 60.0
    # its QP holds the bounding-box corners; the vehicles themselves are not its rows
    assert run.metrics["max_limit_violation_box"] <= 1e-6


@pytest.mark.slow
def test_mpc_flies_the_thesis_manoeuvre_within_the_limits():
    run = fb.run_formation(correction="mpc", duration=20.0, warn=False)
    r, m = run.response, run.metrics
    xi_c = signal(r, "xi_c", 6)
    after = r.time >= 16.0 - 1e-9
    assert (xi_c[3, after] >= 0.99 * math.pi / 2).all()
    assert (np.abs(xi_c[2, after] - 24.0) <= 0.1).all()
    assert m["max_limit_violation"] <= 1e-6
    assert vehicle_limit_violation(r)["max"] <= 1e-6
    assert formation_performance(r, end=12.0)["J_total"] <= 100.0
    assert signal(r, "mpc_failures")[-1] == 0
    assert signal(r, "mpc_solves")[-1] == 200  # one plan per 0.1 s
    assert m["completion_time"] <= 16.0


def test_mpc_short_horizon_holds_the_limits_and_tracks():
    # a 4 s run with a short horizon: fast, and the governed reference is followed exactly
    settings = GovernorSettings(horizon=4, interval=0.2)
    diagram = fb.formation_diagram(correction="mpc", governor=settings)
    run = fb.run_formation(diagram=diagram, duration=4.0, warn=False)
    r = run.response
    assert run.metrics["max_limit_violation"] <= 1e-6
    assert signal(r, "mpc_failures")[-1] == 0
    np.testing.assert_allclose(signal(r, "xi_c", 6), signal(r, "xi_g", 6), atol=1e-6)
    assert signal(r, "xi_c[2]")[-1] > 3.0  # it climbs


def test_bad_requests_name_the_choice():
    with pytest.raises(ValueError, match="correction = 'fast'.*'thesis'"):
        fb.formation_diagram(correction="fast")
    with pytest.raises(ValueError, match="per_vehicle governor needs the formation shape"):
        governor_controller("per_vehicle")
    with pytest.raises(ValueError, match="GovernorSettings.horizon"):
        GovernorSettings(horizon=0)
    with pytest.raises(ValueError, match="at most 200 intervals"):
        GovernorSettings(horizon=10**6)  # refused before a plan of a million intervals is built
    with pytest.raises(ValueError, match="GovernorSettings.solver"):
        GovernorSettings(solver="gurobi")
    assert reference_stage("mpc", correction=False).kind == "thesis"


def test_scenario_key_selects_the_governor():
    from formation_blocks.scenario.model import Scenario, ScenarioError

    s = Scenario.from_dict({"correction": {"kind": "anti_windup"}})
    assert s.formation_kwargs()["correction"] == "anti_windup"
    assert s.to_dict()["correction"]["kind"] == "anti_windup"
    assert Scenario.from_dict({}).formation_kwargs()["correction"] == "thesis"
    with pytest.raises(ScenarioError, match=r"correction\.kind.*anti_windup"):
        Scenario.from_dict({"correction": {"kind": "pid"}})


# ------------------------------------------------------------ python-control params of the blocks

_CALL_TIME = [
    ("anti_windup", {"kp": 30.0}, {"controller": fb.ReferenceControllerParams(kp=30.0)}),
    ("anti_windup", {"error_bound_position": 0.1},
     {"governor": GovernorSettings(error_bound_position=0.1)}),
    ("regularized", {"uncommanded_weight": 10.0, "h3": 2.0},
     {"governor": GovernorSettings(uncommanded_weight=10.0),
      "controller": fb.ReferenceControllerParams(h3=2.0)}),
    ("per_vehicle", {"theta_max": 0.2}, {"vehicle": fb.QuadrotorParams(theta_max=0.2)}),
]  # fmt: skip


@pytest.mark.parametrize(("kind", "params", "built"), _CALL_TIME)
def test_a_call_time_param_equals_a_block_built_with_it(kind, params, built):
    """The governors read their gains, weights, limits and settings as python-control params:
    a value passed at call time gives what a block built with that value gives."""
    base = fb.formation_diagram(correction=kind)
    assert set(params) <= set(base.block("reference_controller").params)
    called = fb.run_formation(diagram=base, params=params, duration=3.0, warn=False)
    rebuilt = fb.run_formation(correction=kind, duration=3.0, warn=False, **built)
    default = fb.run_formation(diagram=base, duration=3.0, warn=False)
    np.testing.assert_allclose(called.response.outputs, rebuilt.response.outputs,
                               rtol=1e-9, atol=1e-9)  # fmt: skip
    assert called.metrics["J_total"] != default.metrics["J_total"]  # the value is read


def test_call_time_governor_values_follow_the_settings_rules():
    diagram = fb.formation_diagram(correction="regularized")
    with pytest.raises(ValueError, match=r"uncommanded_weight.*must be >= 1"):
        fb.run_formation(diagram=diagram, params={"uncommanded_weight": 0.5}, duration=1.0)


def test_a_name_no_block_reads_is_refused():
    diagram = fb.formation_diagram(correction="anti_windup")
    with pytest.raises(ValueError, match=r"'kpp' \(did you mean 'kp'\?\).*no block"):
        fb.run_formation(diagram=diagram, params={"kpp": 30.0}, duration=1.0)


def _small(label: str, case: str) -> dict:
    """The cheapest cases that show a turn about an axis never commanded, to 14 s (4 s past
    the command's end): 4 vehicles on a 4 m circle flying the climb with a 180 deg yaw, and
    a 2 x 2 grid flying the thesis manoeuvre (its 90 deg turn about x)."""
    from formation_blocks.analysis.study_governors import VARIANTS, circle_yaw
    from formation_blocks.blocks.shapes import grid

    kind, settings = VARIANTS.get(label, (label, None))
    where = circle_yaw(4) if case == "circle" else {
        "shape": grid(4), "graph": fb.CommunicationGraph.erdos_renyi_tree(4, rng=1)}  # fmt: skip
    run = fb.run_formation(correction=kind, governor=settings, duration=14.0, warn=False, **where)
    return run.metrics


_HOLDERS = [k for k, kind in GOVERNOR_KINDS.items() if kind.holds_uncommanded]


@pytest.mark.parametrize("label", _HOLDERS)
def test_a_governor_that_claims_it_holds_the_uncommanded_axes(label):
    from formation_blocks.analysis.study_governors import UNCOMMANDED_MAX, claims_stability

    assert claims_stability(label)
    for case in ("circle", "grid"):
        m = _small(label, case)
        assert m["uncommanded_rotation_max"] <= UNCOMMANDED_MAX, case  # 0 (to 1e-14) for each
        assert m["max_limit_violation"] <= 1e-6, case  # rows at every vehicle: its own limits


@pytest.mark.parametrize(
    ("label", "case", "rad"),
    [("thesis", "circle", 1.0), ("mpc_free", "circle", 0.1), ("anti_windup", "grid", 0.1),
     ("regularized", "grid", 0.01)],
)  # fmt: skip
def test_the_governors_that_turn_about_uncommanded_axes(label, case, rad):
    """Refuted, with their numbers: the thesis QP tumbles on the circle once the PD error has
    wound up (2.87 rad, a vehicle 284 m/s^2 outside its limits); the MPC plan free to tilt
    (hold_uncommanded=False) trades 0.85 rad for the limits of its two bounding-box corners;
    on the grid the box-corner QPs tilt the frame to keep the corners, which are no
    vehicles once it turns (anti_windup 0.65 rad, regularized 0.016 rad)."""
    from formation_blocks.analysis.study_governors import claims_stability

    assert not claims_stability(label)
    m = _small(label, case)
    assert m["uncommanded_rotation_max"] > rad
    if label == "thesis":
        assert m["uncommanded_rotation_final"] > 1.0 and m["max_limit_violation"] > 10.0


def test_hold_uncommanded_is_a_flag():
    with pytest.raises(ValueError, match=r"hold_uncommanded = 1: give True or False"):
        GovernorSettings(hold_uncommanded=1)
