"""Reference trajectories (Section 5.2.3) and the reference_trajectory block."""

import math

import casadi as ca
import control as ct
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, quad

from formation_blocks.blocks.trajectory import (
    COMPONENTS,
    REFERENCE_OUTPUTS,
    THESIS_TRAJECTORY,
    TRAJECTORY_PRESETS,
    FunctionTrajectory,
    PiecewiseConstantTrajectory,
    reference_trajectory,
)
from formation_blocks.core.adapt import symbolic_block

X, Z, ALPHA = 0, 2, 3


def test_thesis_hand_values():
    xi, xi_dot, xi_ddot = THESIS_TRAJECTORY.evaluate(2.0)
    assert xi[X] == pytest.approx(1.0, abs=1e-14)  # 0.5 * 0.5 * 2^2
    assert xi_dot[X] == pytest.approx(1.0, abs=1e-14)
    assert xi[Z] == pytest.approx(3.0, abs=1e-14)  # 0.5 * 1.5 * 2^2
    assert xi_dot[Z] == pytest.approx(3.0, abs=1e-14)
    assert xi_ddot[X] == 0 and xi_ddot[Z] == 0  # half-open: [0, 2) ends at 2 s
    xi, xi_dot, xi_ddot = THESIS_TRAJECTORY.evaluate(12.0)
    assert xi[ALPHA] == pytest.approx(math.pi / 2, rel=1e-15)
    assert xi_dot[ALPHA] == 0.0
    assert xi_dot[Z] == 0.0 and xi[Z] == pytest.approx(3 + 3 * 6 + 3, abs=1e-12)  # 24 m
    assert xi[X] == pytest.approx(11.0) and xi_dot[X] == pytest.approx(1.0)
    np.testing.assert_array_equal(xi[[1, 4, 5]], 0)
    assert THESIS_TRAJECTORY.duration == 12.0


def test_thesis_accelerations_5_5_to_5_10():
    t = np.array([0.0, 1.0, 1.999, 2.0, 4.0, 4.5, 5.0, 5.5, 6.0, 8.0, 9.0, 10.0, 11.0])
    _, _, acc = THESIS_TRAJECTORY.evaluate(t)
    np.testing.assert_array_equal(acc[X], np.where(t < 2, 0.5, 0.0))  # (5.5)
    np.testing.assert_array_equal(
        acc[Z], np.select([t < 2, (t >= 8) & (t < 10)], [1.5, -1.5], 0.0)
    )  # (5.7)
    np.testing.assert_array_equal(
        acc[ALPHA],
        np.select([(t >= 4) & (t < 5), (t >= 5) & (t < 6)], [np.pi / 2, -np.pi / 2], 0.0),
    )  # (5.8)
    np.testing.assert_array_equal(acc[[1, 4, 5]], 0)  # (5.6), (5.9), (5.10)


@pytest.mark.parametrize("name", sorted(TRAJECTORY_PRESETS))
def test_presets_integrate_exactly(name):
    """xi_dot is the integral of xi_ddot and xi of xi_dot (cumulative trapezoid, fine grid)."""
    traj = TRAJECTORY_PRESETS[name]
    t = np.linspace(0.0, 12.0, 24001)
    xi, xi_dot, xi_ddot = traj.evaluate(t)
    assert xi.shape == xi_dot.shape == xi_ddot.shape == (6, t.size)
    vel = xi_dot[:, :1] + cumulative_trapezoid(xi_ddot, t, initial=0, axis=1)
    pos = xi[:, :1] + cumulative_trapezoid(xi_dot, t, initial=0, axis=1)
    # xi_ddot jumps: the trapezoid errs by at most |jump| * dt / 2 at each step
    np.testing.assert_allclose(xi_dot, vel, atol=2e-3)
    np.testing.assert_allclose(xi, pos, atol=1e-6)  # xi_dot is continuous, piecewise linear
    np.testing.assert_array_equal(xi[:, 0], 0)
    np.testing.assert_array_equal(xi_dot[:, 0], 0)


@pytest.mark.parametrize("k", [X, Z, ALPHA])
def test_thesis_matches_quad(k):
    def acc(s):
        return float(THESIS_TRAJECTORY.evaluate(s)[2][k])

    def vel(s):
        return float(THESIS_TRAJECTORY.evaluate(s)[1][k])

    breaks = [2.0, 4.0, 5.0, 6.0, 8.0, 10.0]
    for t_end in (1.3, 5.5, 9.1, 12.0):
        points = [b for b in breaks if b < t_end]
        xi, xi_dot, _ = THESIS_TRAJECTORY.evaluate(t_end)
        assert xi_dot[k] == pytest.approx(quad(acc, 0, t_end, points=points)[0], abs=1e-10)
        assert xi[k] == pytest.approx(quad(vel, 0, t_end, points=points)[0], abs=1e-10)


def test_initial_conditions_and_extrapolation():
    xi0 = [1, 2, 3, 0.1, 0.2, 0.3]
    xi_dot0 = [0.5, 0, 0, 0, 0, -0.1]
    traj = PiecewiseConstantTrajectory([("y", 1.0, 3.0, 2.0)], xi0=xi0, xi_dot0=xi_dot0)
    xi, xi_dot, xi_ddot = traj.evaluate(np.array([0.0, 5.0]))
    np.testing.assert_allclose(xi[:, 0], xi0)
    np.testing.assert_allclose(xi_dot[:, 0], xi_dot0)
    # t = 5: y = 2 + 0.5*2*2^2 + 2*2*2, ydot = 4; x = 1 + 0.5*5; gamma = 0.3 - 0.5
    np.testing.assert_allclose(xi[:, 1], [3.5, 2 + 4 + 8, 3, 0.1, 0.2, 0.3 - 0.5])
    np.testing.assert_allclose(xi_dot[:, 1], [0.5, 4, 0, 0, 0, -0.1])
    np.testing.assert_array_equal(xi_ddot, 0)
    # before t = 0 the frame keeps its initial velocity
    xi_neg, _, _ = traj.evaluate(-1.0)
    np.testing.assert_allclose(xi_neg, np.array(xi0) - np.array(xi_dot0))


def test_component_indices_names_and_touching_segments():
    by_name = PiecewiseConstantTrajectory([("gamma", 0, 1, 1.0), ("gamma", 1, 2, -1.0)])
    by_index = PiecewiseConstantTrajectory([(5, 0, 1, 1.0), (5, 1, 2, -1.0)])
    t = np.linspace(0, 3, 7)
    for a, b in zip(by_name.evaluate(t), by_index.evaluate(t), strict=True):
        np.testing.assert_array_equal(a, b)
    assert by_name.segments[0].component == COMPONENTS.index("gamma")


def test_evaluate_shapes_and_uses_the_casadi_function():
    xi, xi_dot, xi_ddot = THESIS_TRAJECTORY.evaluate(3.0)
    assert xi.shape == (6,)
    grid = np.linspace(0, 12, 12).reshape(3, 4)
    assert THESIS_TRAJECTORY.evaluate(grid)[0].shape == (6, 3, 4)
    assert THESIS_TRAJECTORY.evaluate([])[0].shape == (6, 0)
    fcn = THESIS_TRAJECTORY.casadi_function()
    assert isinstance(fcn, ca.Function)
    assert fcn.name_out() == ["xi", "xi_dot", "xi_ddot"]
    direct = fcn(3.0)
    for a, b in zip(direct, (xi, xi_dot, xi_ddot), strict=True):
        np.testing.assert_array_equal(np.asarray(a).ravel(), b)
    with pytest.raises(ValueError, match="t contains NaN or inf"):
        THESIS_TRAJECTORY.evaluate([0.0, np.nan])


def test_scaled_preset():
    slow = TRAJECTORY_PRESETS["climb_and_turn_slow"]
    t = np.linspace(0, 12, 49)
    for a, b in zip(slow.evaluate(t), THESIS_TRAJECTORY.evaluate(t), strict=True):
        np.testing.assert_allclose(a, 0.5 * b, atol=1e-12)
    for value in TRAJECTORY_PRESETS["hover"].evaluate(t):
        np.testing.assert_array_equal(value, 0)


@pytest.mark.parametrize(
    ("segments", "message"),
    [
        ([("q", 0, 1, 1.0)], r"segment 1 .*unknown component 'q'; use an index 0..5"),
        ([("x", 0, 1, 1.0), (6, 0, 1, 1.0)], "segment 2 .*unknown component 6"),
        ([("x", 0, 1, np.nan)], "segment 1 .* must be finite"),
        ([("x", 0, np.inf, 1.0)], "segment 1 .* must be finite"),
        ([("x", np.nan, 1, 1.0)], "segment 1 .* must be finite"),
        ([("z", 2, 2, 1.0)], r"segment 1 .*t_end = 2 s must be after t_start = 2 s"),
        ([("z", 3, 2, 1.0)], r"segment 1 .*t_end = 2 s must be after t_start = 3 s"),
        ([("z", -1, 2, 1.0)], "segment 1 .*t_start = -1 s is negative"),
        (
            [("z", 0, 2, 1.5), ("x", 1, 3, 1.0), ("z", 1, 3, 1.0)],
            r"segment 3 \(z = 1 on \[1, 3\)\) overlaps segment 1 \(z = 1.5 on \[0, 2\)\)",
        ),
        ([("x", 0, 1)], r"segment 1 = \('x', 0, 1\): give \(component, t_start, t_end, value\)"),
        ([("x", 0, "a", 1.0)], "segment 1 .*must be numbers"),
        ("x", "segments must be a list"),
    ],
)
def test_piecewise_constant_rejects(segments, message):
    with pytest.raises(ValueError, match=message):
        PiecewiseConstantTrajectory(segments)


def test_piecewise_constant_rejects_bad_initial_state_and_duration():
    with pytest.raises(ValueError, match="xi0 has 3 entries; it needs 6"):
        PiecewiseConstantTrajectory([], xi0=[0, 0, 0])
    with pytest.raises(ValueError, match="xi_dot0 = .*nan.*: entries must be finite"):
        PiecewiseConstantTrajectory([], xi_dot0=[0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match=r"duration = 0.0: must be positive and finite"):
        PiecewiseConstantTrajectory([], duration=0)


# ---------------------------------------------------------------------- user functions


def _helix(t):
    c, s = np.cos(t), np.sin(t)
    return [c, s, 0.5 * t, 0, 0, t], [-s, c, 0.5, 0, 0, 1], [-c, -s, 0, 0, 0, 0]


def _branchy(t):  # a Python `if` on t: cannot be traced with CasADi symbols
    if t < 1.0:
        return np.zeros(6), np.zeros(6), np.zeros(6)
    return np.full(6, t - 1.0), np.ones(6), np.zeros(6)


def test_function_trajectory_symbolic():
    traj = FunctionTrajectory(_helix, duration=6.0)
    assert traj.compiled and traj.duration == 6.0
    t = np.linspace(0, 6, 13)
    xi, xi_dot, xi_ddot = traj.evaluate(t)
    for k, s in enumerate(t):
        for got, want in zip((xi, xi_dot, xi_ddot), _helix(s), strict=True):
            np.testing.assert_allclose(got[:, k], np.asarray(want, dtype=float), atol=1e-14)
    assert traj.casadi_function().is_a("SXFunction")


def test_function_trajectory_numeric_fallback():
    traj = FunctionTrajectory(_branchy)
    assert not traj.compiled
    xi, xi_dot, _ = traj.evaluate([0.5, 3.0])
    np.testing.assert_array_equal(xi[:, 0], 0)
    np.testing.assert_array_equal(xi[:, 1], 2.0)
    np.testing.assert_array_equal(xi_dot[:, 1], 1.0)


def test_function_trajectory_rejects():
    def nan_late(t):
        bad = np.nan if t > 5 else 0.0
        return np.zeros(6), np.zeros(6), np.full(6, bad)

    with pytest.raises(ValueError, match=r"xi_ddot at t = 5.5 s is \[nan"):
        FunctionTrajectory(nan_late)
    with pytest.raises(ValueError, match="xi_dot at t = 0 s has 3 entries"):
        FunctionTrajectory(lambda t: (np.zeros(6), np.zeros(3), np.zeros(6)))
    with pytest.raises(ValueError, match=r"must return \(xi, xi_dot, xi_ddot\)"):
        FunctionTrajectory(lambda t: np.zeros(6))
    with pytest.raises(ValueError, match="raised ZeroDivisionError at t = 0 s"):
        FunctionTrajectory(lambda t: 1 / 0)
    with pytest.raises(ValueError, match="expected a function"):
        FunctionTrajectory(3.0)
    # the probe grid decides what is checked
    FunctionTrajectory(nan_late, probe_times=[0.0, 1.0, 5.0])


# ---------------------------------------------------------------------- the block


def test_block_labels_and_shape():
    ref = reference_trajectory()
    assert ref.name == "reference_trajectory"
    assert ref.ninputs == 0 and ref.nstates == 0
    assert ref.output_labels == list(REFERENCE_OUTPUTS)
    assert ref.output_labels[:6] == [f"xi_r[{k}]" for k in range(6)]
    assert ref.output_labels[6:12] == [f"dxi_r[{k}]" for k in range(6)]
    assert ref.output_labels[12:] == [f"ddxi_r[{k}]" for k in range(6)]
    assert reference_trajectory(name="ref2").name == "ref2"


@pytest.mark.parametrize(
    ("argument", "traj"),
    [
        (None, THESIS_TRAJECTORY),
        ("thesis", THESIS_TRAJECTORY),
        ("climb_and_turn_slow", TRAJECTORY_PRESETS["climb_and_turn_slow"]),
        (FunctionTrajectory(_helix), None),
        (_branchy, FunctionTrajectory(_branchy)),
    ],
    ids=["default", "thesis", "slow", "helix", "branchy"],
)
def test_block_output_equals_evaluate(argument, traj):
    traj = traj or argument
    ref = reference_trajectory(argument)
    t = np.array([0.0, 1.0, 2.0, 4.5, 5.0, 9.0, 12.0])
    expected = np.vstack(traj.evaluate(t))
    got = np.column_stack([ref.output(s, [], []) for s in t])
    np.testing.assert_array_equal(got, expected)
    # the symbolic definition the engine uses is the same function
    block = symbolic_block(ref)
    assert block.compiled == traj.compiled
    got_sym = np.column_stack([np.asarray(block.output(s, [], [])).ravel() for s in t])
    np.testing.assert_array_equal(got_sym, expected)


def test_block_in_an_interconnection():
    """Integrating x_c of the thesis trajectory over 12 s: 2/3 + 10 + 50 m s."""
    ref = reference_trajectory()
    integ = ct.ss(0, 1, 1, 0, inputs=["a"], outputs=["y"], states=["s"], name="integ")
    sys = ct.interconnect(
        [ref, integ],
        connections=[["integ.a", "reference_trajectory.xi_r[0]"]],
        inplist=[],
        outlist=["integ.y"],
        check_unused=False,
    )
    block = symbolic_block(sys)
    assert block.compiled
    t = np.linspace(0, 12, 121)
    res = ct.input_output_response(sys, t, 0, X0=[0], solve_ivp_kwargs={"max_step": 0.05})
    assert np.ravel(res.outputs)[-1] == pytest.approx(2 / 3 + 10 + 50, rel=1e-5)


def test_block_rejects_unknown_preset():
    with pytest.raises(ValueError, match="unknown trajectory preset 'loop'; choose one of"):
        reference_trajectory("loop")
    with pytest.raises(ValueError, match="give a Trajectory, a preset name"):
        reference_trajectory(3)


def test_scale_parameter_block_equals_the_scaled_trajectory_bit_for_bit():
    """with_scale_parameter(): one block whose parameter gives every scaled() trajectory."""
    from formation_blocks.blocks.trajectory import SCALE_PARAM
    from formation_blocks.engine.model import compile_model

    traj = PiecewiseConstantTrajectory(
        [("x", 0.0, 2.0, 0.5), ("z", 1.0, 3.0, -1.5), ("alpha", 4.0, 5.0, math.pi / 2)],
        xi0=[1.0, 0, 0, 0, 0, 0.1], xi_dot0=[0, 0.2, 0, 0, 0, 0],
    )  # fmt: skip
    block = reference_trajectory(traj.with_scale_parameter())
    assert block.params == {SCALE_PARAM: 1.0}
    assert reference_trajectory(traj).params == {}  # only on request
    model = compile_model(block)
    T = np.linspace(0.0, 6.0, 601)
    for factor in (0.25, 1.0, 1.7, 2.0, -0.5, 0.0):
        mine = model.simulate(T, params={SCALE_PARAM: factor}).outputs
        ref = compile_model(reference_trajectory(traj.scaled(factor))).simulate(T).outputs
        np.testing.assert_array_equal(mine, ref)
    # the start pose and rate are not scaled
    xi0 = model.simulate(T[:2], params={SCALE_PARAM: 3.0}).outputs[:12, 0]
    np.testing.assert_array_equal(xi0, np.r_[traj.xi0, traj.xi_dot0])
