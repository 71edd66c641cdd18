"""Tests of the reference controller (Section 4.4): kinematics, QP correction, block."""

from __future__ import annotations

import casadi as ca
import control as ct
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import formation_blocks.blocks.reference as rc
from formation_blocks import QuadrotorParams, ReferenceControllerParams, acceleration_limits
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.rotations import rotation_matrix

EXACT_SOLVERS = ("daqp", "qpoases", "highs")
D_MAX = np.array([1.5, 1.0, 0.5])
D_MIN = np.array([-1.5, -1.0, -0.5])


# ----------------------------------------------------------------------------- oracles


def skew(d) -> np.ndarray:
    """[d]x, so that skew(d) @ w == np.cross(d, w)."""
    return np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])


def w_r_e_printed(delta) -> np.ndarray:
    """W_R_E as printed in (4.12) (the test's own copy, the oracle)."""
    _, b, g = delta
    return np.array(
        [
            [np.cos(g) * np.cos(b), -np.sin(g), 0],
            [np.sin(g) * np.cos(b), np.cos(g), 0],
            [-np.sin(b), 0, 1],
        ]
    )


def rotation_scipy(delta) -> np.ndarray:
    """W_R_R = Rz(gamma) Ry(beta) Rx(alpha) (ERRATA E1), from scipy."""
    return Rotation.from_euler("ZYX", [delta[2], delta[1], delta[0]]).as_matrix()


class Smooth:
    """xi(t) = c + b sin(w t + p) per component, with exact derivatives."""

    def __init__(self, rng):
        self.c = np.r_[rng.normal(size=3), rng.uniform(-0.4, 0.4, 3)]
        self.b = np.r_[rng.uniform(0.5, 2, 3), rng.uniform(0.2, 0.6, 3)]
        self.w = rng.uniform(0.5, 2.5, 6)
        self.p = rng.uniform(0, 2 * np.pi, 6)

    def __call__(self, t, order=0):
        phase = self.w * t + self.p
        return [
            self.c + self.b * np.sin(phase),
            self.b * self.w * np.cos(phase),
            -self.b * self.w**2 * np.sin(phase),
        ][order]


def split_outputs(y) -> dict[str, np.ndarray]:
    """Block outputs by signal name, e.g. ``out['c_a']`` (6,)."""
    y = np.asarray(y, dtype=float).reshape(-1)
    groups: dict[str, list[float]] = {}
    for label, value in zip(rc.REFERENCE_CONTROLLER_OUTPUTS, y, strict=True):
        groups.setdefault(label.split("[")[0], []).append(value)
    return {k: np.array(v) for k, v in groups.items()}


def block_inputs(xi_r=None, dxi_r=None, ddxi_r=None, d_max=D_MAX, d_min=D_MIN) -> np.ndarray:
    zero = np.zeros(6)
    return np.r_[
        zero if xi_r is None else xi_r,
        zero if dxi_r is None else dxi_r,
        zero if ddxi_r is None else ddxi_r,
        d_max,
        d_min,
    ]


def corridor_violation(res) -> float:
    """Largest amount by which the corrected accelerations leave the corridor."""
    return max(
        0.0,
        *(res.a_max1 - res.a_pos1),
        *(res.a_neg1 - res.a_max1),
        *(res.a_max2 - res.a_pos2),
        *(res.a_neg2 - res.a_max2),
    )


def constraint_matrices(xi, dxi, u_r):
    """A = [A_dmax; A_dmin] and a(u_r), from the library's affine split."""
    fcn = rc.acceleration_constraint_function()
    rows, acc = [], []
    for d in (D_MAX, D_MIN):
        A_d, b, _ = (np.asarray(m) for m in fcn(xi, dxi, d))
        rows.append(A_d)
        acc.append(A_d @ u_r + b.ravel())
    return np.vstack(rows), np.concatenate(acc)


def random_active_cases(rng, count):
    """Moderate rates (limits reachable), large requested accelerations (QP active)."""
    cases = []
    while len(cases) < count:
        xi = np.r_[rng.normal(size=3), rng.uniform(-0.4, 0.4, 3)]
        dxi = np.r_[rng.normal(scale=0.5, size=3), rng.normal(scale=0.2, size=3)]
        u_r = np.r_[rng.normal(scale=5, size=3), rng.normal(scale=3, size=3)]
        res = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, solver="qpoases")
        if res.active and res.qp_slack == 0.0:
            cases.append((xi, dxi, u_r))
    return cases


# ----------------------------------------------------------------------------- kinematics


def test_angular_velocity_is_that_of_the_reference_rotation():
    rng = np.random.default_rng(0)
    for _ in range(3):  # the library's W_R_R is Rz Ry Rx (ERRATA E1)
        delta = rng.uniform(-1, 1, 3)
        np.testing.assert_allclose(rotation_matrix(delta), rotation_scipy(delta), atol=1e-14)
    # omega of (4.12) is the angular velocity of W_R_R(delta(t)): [omega]x = dR/dt R^T
    traj, t0, h = Smooth(rng), 0.3, 1e-6
    rot = [rotation_scipy(traj(t0 + s * h)[3:]) for s in (-1, 1)]
    omega_skew = (rot[1] - rot[0]) / (2 * h) @ rotation_scipy(traj(t0)[3:]).T
    omega_fd = np.array([omega_skew[2, 1], omega_skew[0, 2], omega_skew[1, 0]])
    _, _, omega, _ = rc.required_acceleration_function()(
        traj(t0), traj(t0, 1), traj(t0, 2), np.zeros(3)
    )
    np.testing.assert_allclose(np.asarray(omega).ravel(), omega_fd, atol=1e-8)


def test_required_acceleration_matches_finite_differences_of_4_10():
    rng = np.random.default_rng(1)
    traj, h = Smooth(rng), 1e-5
    for t0 in (0.0, 0.7, 1.9):
        xi, dxi, ddxi = traj(t0), traj(t0, 1), traj(t0, 2)
        d = rng.uniform(-2, 2, 3)

        # omega from (4.12) numerically, omega_dot by central differences, then (4.10)
        def omega(t):
            return w_r_e_printed(traj(t)[3:]) @ traj(t, 1)[3:]

        w0 = omega(t0)
        w_dot = (omega(t0 + h) - omega(t0 - h)) / (2 * h)
        a_fd = ddxi[:3] + np.cross(w_dot, d) + np.cross(w0, np.cross(w0, d))
        a, v = rc.required_acceleration(xi, dxi, ddxi, d)
        np.testing.assert_allclose(a, a_fd, atol=1e-7)
        np.testing.assert_allclose(v, dxi[:3] + np.cross(w0, d), atol=1e-12)

        # the same point as a rigid-body point: p(t) = r_c(t) + R(t) R(t0)^T d
        body = rotation_scipy(xi[3:]).T @ d

        def point(t, body=body):
            return traj(t)[:3] + rotation_scipy(traj(t)[3:]) @ body

        hp = 1e-4
        acc = (point(t0 + hp) - 2 * point(t0) + point(t0 - hp)) / hp**2
        vel = (point(t0 + hp) - point(t0 - hp)) / (2 * hp)
        np.testing.assert_allclose(a, acc, atol=1e-5)
        np.testing.assert_allclose(v, vel, atol=1e-6)

        # affine split a = [I3, G] ddxi + b (ERRATA E6)
        A_d, b, v_split = (
            np.asarray(m) for m in rc.acceleration_constraint_function()(xi, dxi, d)
        )
        np.testing.assert_allclose(A_d @ ddxi + b.ravel(), a, atol=1e-12)
        np.testing.assert_allclose(v_split.ravel(), v, atol=1e-14)


def test_G_is_minus_cross_d_times_W_R_E_errata_e6():
    rng = np.random.default_rng(2)
    fcn = rc.acceleration_constraint_function()
    for _ in range(5):
        xi, dxi = rng.normal(size=6), rng.normal(size=6)
        d = rng.uniform(-2, 2, 3)
        A_d = np.asarray(fcn(xi, dxi, d)[0])
        np.testing.assert_array_equal(A_d[:, :3], np.eye(3))
        G = A_d[:, 3:]
        np.testing.assert_allclose(G, -skew(d) @ w_r_e_printed(xi[3:]), atol=1e-14)
        # the printed (4.24) with the E6 sign fixed at row 2, column 1
        _, b, g = xi[3:]
        d1, d2, d3 = d
        sb, cb, sg, cg = np.sin(b), np.cos(b), np.sin(g), np.cos(g)
        g_424 = np.array(
            [
                [d3 * cb * sg + d2 * sb, cg * d3, -d2],
                [-d1 * sb - d3 * cb * cg, d3 * sg, d1],
                [d2 * cb * cg - d1 * cb * sg, -d2 * sg - d1 * cg, 0],
            ]
        )
        np.testing.assert_allclose(G, g_424, atol=1e-14)


def test_constraint_matrix_has_rank_five():
    rng = np.random.default_rng(3)
    xi, dxi = rng.normal(size=6), rng.normal(size=6)
    A, _ = constraint_matrices(xi, dxi, np.zeros(6))
    assert np.linalg.matrix_rank(A) == 5
    delta_d = D_MAX - D_MIN  # [delta_d, -delta_d] is a left null vector: centripetal term
    np.testing.assert_allclose(np.r_[delta_d, -delta_d] @ A, 0, atol=1e-13)


# ----------------------------------------------------------------------------- the QP


@pytest.mark.parametrize("solver", EXACT_SOLVERS)
def test_correction_is_exactly_zero_inside_the_limits(solver):
    block = rc.reference_controller(solver=solver)
    out = split_outputs(block.output(0, np.zeros(12), block_inputs()))  # hover
    assert np.array_equal(out["c_a"], np.zeros(6))
    assert out["qp_slack"][0] == 0.0
    assert np.array_equal(out["ddxi_c"], np.zeros(6))

    rng = np.random.default_rng(4)
    for _ in range(20):  # small motions
        x = np.r_[rng.normal(scale=0.1, size=6), rng.normal(scale=0.05, size=6)]
        u = block_inputs(x[:6], x[6:], rng.normal(scale=0.05, size=6))
        out = split_outputs(block.output(0, x, u))
        assert np.array_equal(out["c_a"], np.zeros(6))
        assert out["qp_slack"][0] == 0.0
        assert np.all(out["a_max1"] <= out["a_pos1"]) and np.all(out["a_max1"] >= out["a_neg1"])
        assert np.all(out["a_max2"] <= out["a_pos2"]) and np.all(out["a_max2"] >= out["a_neg2"])


@pytest.mark.parametrize("solver", EXACT_SOLVERS)
def test_large_request_is_corrected_into_the_corridor(solver):
    block = rc.reference_controller(solver=solver)
    params = ReferenceControllerParams()
    x = np.r_[0.1, 0.0, 0.2, 0.05, 0.0, 0.0, 0.3, 0.0, 1.0, 0.2, 0.0, 0.0]
    u = block_inputs(ddxi_r=np.array([0.0, 0.0, 20.0, 3.0, 0.0, 0.0]))
    out = split_outputs(block.output(0, x, u))
    u_r = u[12:18] + params.kd * (u[6:12] - x[6:]) + params.kp * (u[:6] - x[:6])  # (4.16)
    assert np.abs(out["c_a"]).max() > 1.0
    assert out["qp_slack"][0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(out["ddxi_c"], u_r + out["c_a"], atol=1e-12)
    np.testing.assert_allclose(block.dynamics(0, x, u), np.r_[x[6:], out["ddxi_c"]], atol=1e-12)
    for k, d in (("1", D_MAX), ("2", D_MIN)):
        a, _ = rc.required_acceleration(x[:6], x[6:], out["ddxi_c"], d)
        np.testing.assert_allclose(out[f"a_max{k}"], a, atol=1e-12)
        assert np.all(a <= out[f"a_pos{k}"] + 1e-7)
        assert np.all(a >= out[f"a_neg{k}"] - 1e-7)


@pytest.mark.parametrize("solver", EXACT_SOLVERS)
def test_kkt_conditions_at_random_active_cases(solver):
    rng = np.random.default_rng(5)
    params = ReferenceControllerParams(h1=2.0, h3=0.5, h4=3.0, h6=0.7)
    H = np.diag(params.weights)
    for xi, dxi, u_r in random_active_cases(rng, 8):
        res = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, controller=params, solver=solver)
        assert res.active and res.qp_slack <= 1e-9
        A, a_ur = constraint_matrices(xi, dxi, u_r)
        a = a_ur + A @ res.c_a
        np.testing.assert_allclose(a, np.r_[res.a_max1, res.a_max2], atol=1e-10)
        upper, lower = np.r_[res.a_pos1, res.a_pos2], np.r_[res.a_neg1, res.a_neg2]
        # primal feasibility
        assert corridor_violation(res) <= 1e-8
        # stationarity H c + A' lam = 0
        scale = 1 + np.abs(res.c_a).max()
        np.testing.assert_allclose(H @ res.c_a + A.T @ res.lam, 0, atol=1e-7 * scale)
        # complementarity with signs: lam > 0 at an upper, lam < 0 at a lower limit
        tol = 1e-7 * scale
        for i, lam in enumerate(res.lam):
            if lam > tol:
                assert a[i] == pytest.approx(upper[i], abs=1e-7)
            elif lam < -tol:
                assert a[i] == pytest.approx(lower[i], abs=1e-7)
        assert np.abs(res.lam).max() > tol  # some limit is active


def test_solvers_agree():
    rng = np.random.default_rng(6)
    for case in random_active_cases(rng, 6):
        ref = rc.solve_correction(*case, D_MAX, D_MIN, solver="qpoases").c_a
        for solver in ("daqp", "highs"):
            c_a = rc.solve_correction(*case, D_MAX, D_MIN, solver=solver).c_a
            np.testing.assert_allclose(c_a, ref, atol=1e-8)
        # OSQP (ADMM) is approximate on this badly scaled problem
        c_a = rc.solve_correction(*case, D_MAX, D_MIN, solver="osqp").c_a
        np.testing.assert_allclose(c_a, ref, atol=1e-2)


def test_daqp_takes_the_qp_without_slack_where_it_is_the_minimiser():
    # DAQP solves (4.19)-(4.38) without slack first: no proximal iterations, so c_a is
    # the exact minimiser (DAQP on the slacked QP was 4e-10 off qpOASES, analysis/
    # benchmark_reference_qp.py), and the certificate that took it holds at qpOASES's
    rng = np.random.default_rng(7)
    params = ReferenceControllerParams(h2=0.4, h5=2.5)
    exact = rc._exact_penalty_optimum(ca.Sparsity.dense(6, 6).serialize())
    for xi, dxi, u_r in random_active_cases(rng, 8):
        ref = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, controller=params, solver="qpoases")
        got = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, controller=params, solver="daqp")
        assert got.active and got.qp_slack == 0.0
        np.testing.assert_allclose(got.c_a, ref.c_a, rtol=0, atol=1e-11)
        np.testing.assert_allclose(got.lam, ref.lam, rtol=0, atol=1e-8)
        A, a_ur = constraint_matrices(xi, dxi, u_r)
        lo = np.r_[ref.a_neg1, ref.a_neg2] - a_ur
        hi = np.r_[ref.a_pos1, ref.a_pos2] - a_ur
        w = params.slack_weight

        def certified(c, lam, weight=w, A=A, lo=lo, hi=hi):
            return float(exact(params.weights, A, c, lam, lo, hi, weight))

        assert certified(got.c_a, got.lam) == 1.0
        # what it must refuse: a multiplier at the penalty weight, a point off the
        # stationarity or outside the rows, a wrong sign, NaN
        assert certified(got.c_a, got.lam, np.abs(got.lam).max()) == 0.0
        assert certified(got.c_a * (1 + 1e-6), got.lam) == 0.0
        assert certified(got.c_a, -got.lam) == 0.0
        assert certified(np.zeros(6), np.zeros(6)) == 0.0  # c = 0 violates the rows
        assert certified(np.full(6, np.nan), got.lam) == 0.0


def test_daqp_falls_back_to_the_slacked_qp_above_the_penalty_weight():
    # a small slack weight: the QP without slack is feasible, but its multipliers exceed
    # the weight, so the slacked QP's minimiser trades violation for correction
    rng = np.random.default_rng(8)
    params = ReferenceControllerParams(slack_weight=0.05)
    fell_back = 0
    for xi, dxi, u_r in random_active_cases(rng, 6):
        ref = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, controller=params, solver="qpoases")
        got = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, controller=params, solver="daqp")
        np.testing.assert_allclose(got.c_a, ref.c_a, rtol=0, atol=1e-7)
        assert got.qp_slack == pytest.approx(ref.qp_slack, abs=1e-7)
        fell_back += got.qp_slack > 1e-6
        assert np.abs(got.lam).max() <= params.slack_weight * (1 + 1e-6)
    assert fell_back >= 4  # the slack was used: the answer is the slacked QP's


@pytest.mark.parametrize("solver", EXACT_SOLVERS)
def test_infeasible_instant_returns_finite_correction_and_positive_slack(solver):
    # a fast roll: the centripetal difference along d_max - d_min cannot be corrected
    d_max, d_min = np.ones(3), -np.ones(3)
    xi, dxi = np.zeros(6), np.r_[0.0, 0.0, 0.0, 6.0, 0.0, 0.0]
    delta_d = d_max - d_min
    w = np.array([6.0, 0.0, 0.0])
    for limits_velocity in rc.LIMITS_VELOCITY_OPTIONS:
        res = rc.solve_correction(
            xi, dxi, np.zeros(6), d_max, d_min, limits_velocity=limits_velocity, solver=solver
        )
        assert res.active
        assert np.all(np.isfinite(res.c_a)) and np.isfinite(res.qp_slack)
        assert res.qp_slack > 1.0
        # the slack is the violation that is left
        assert corridor_violation(res) == pytest.approx(res.qp_slack, rel=1e-6)
        # whatever c_a does, delta_d . (a1 - a2) = -|w x delta_d|^2
        assert delta_d @ (res.a_max1 - res.a_max2) == pytest.approx(
            -np.cross(w, delta_d) @ np.cross(w, delta_d), rel=1e-9
        )
    # with the constant limits: 2 * sum(s) >= 288 - 2 * sum(a_pos - a_neg) -> max(s) >= 21.7
    res = rc.solve_correction(xi, dxi, np.zeros(6), d_max, d_min, limits_velocity="zero")
    assert res.qp_slack >= 21.7

    block = rc.reference_controller(solver=solver)
    x, u = np.r_[xi, dxi], block_inputs(xi, dxi, d_max=d_max, d_min=d_min)  # u^r = 0
    out = split_outputs(block.output(0, x, u))
    assert np.all(np.isfinite(block.dynamics(0, x, u)))
    assert out["qp_slack"][0] > 1.0


def test_limits_velocity_options():
    quad = QuadrotorParams()
    xi = np.r_[0.0, 0.0, 0.0, 0.2, -0.1, 0.3]
    dxi = np.r_[1.0, -2.0, 0.5, 0.4, 0.3, -0.2]
    u_r = np.zeros(6)
    w = w_r_e_printed(xi[3:]) @ dxi[3:]
    expected = {
        "point": (dxi[:3] + np.cross(w, D_MAX), dxi[:3] + np.cross(w, D_MIN)),
        "origin": (dxi[:3], dxi[:3]),
        "zero": (np.zeros(3), np.zeros(3)),
    }
    for option, (v1, v2) in expected.items():
        res = rc.solve_correction(xi, dxi, u_r, D_MAX, D_MIN, limits_velocity=option)
        for (a_pos, a_neg), v in (((res.a_pos1, res.a_neg1), v1), ((res.a_pos2, res.a_neg2), v2)):
            ref_pos, ref_neg = acceleration_limits(quad, v)
            np.testing.assert_allclose(a_pos, ref_pos, atol=1e-14)
            np.testing.assert_allclose(a_neg, ref_neg, atol=1e-14)


# ----------------------------------------------------------------------------- the block


def test_block_labels():
    block = rc.reference_controller(name="rc0")
    assert block.name == "rc0"
    assert block.state_labels == [f"xi_c[{i}]" for i in range(6)] + [
        f"dxi_c[{i}]" for i in range(6)
    ]
    assert block.input_labels == (
        [f"xi_r[{i}]" for i in range(6)]
        + [f"dxi_r[{i}]" for i in range(6)]
        + [f"ddxi_r[{i}]" for i in range(6)]
        + [f"d_max[{i}]" for i in range(3)]
        + [f"d_min[{i}]" for i in range(3)]
    )
    names = ["xi_c", "dxi_c", "ddxi_c", "c_a"]
    names3 = ["a_max1", "a_max2", "a_pos1", "a_neg1", "a_pos2", "a_neg2"]
    assert block.output_labels == (
        [f"{n}[{i}]" for n in names for i in range(6)]
        + [f"{n}[{i}]" for n in names3 for i in range(3)]
        + ["qp_slack"]
    )
    assert (block.nstates, block.ninputs, block.noutputs) == (12, 24, 43)


def test_identical_controllers_share_functions():
    one, two = rc.reference_controller(), rc.reference_controller(name="other")
    assert symbolic_block(one).update_p is symbolic_block(two).update_p
    assert symbolic_block(one).output_p is symbolic_block(two).output_p
    # parameter values are inputs of the functions, not baked in
    four = rc.reference_controller(controller=ReferenceControllerParams(kp=50.0, h3=2.0))
    assert symbolic_block(four).update_p is symbolic_block(one).update_p
    assert four.params["kp"] == 50.0 and four.params["h3"] == 2.0
    three = rc.reference_controller(limits_velocity="zero")
    assert symbolic_block(three).update_p is not symbolic_block(one).update_p


def test_without_correction_is_pure_pd():
    params = ReferenceControllerParams()
    block = rc.reference_controller(correction=False)
    rng = np.random.default_rng(7)
    x = rng.normal(size=12)
    u = block_inputs(rng.normal(size=6), rng.normal(size=6), 50 * rng.normal(size=6))
    out = split_outputs(block.output(0, x, u))
    u_r = u[12:18] + params.kd * (u[6:12] - x[6:]) + params.kp * (u[:6] - x[:6])  # (4.16), E5
    assert np.array_equal(out["c_a"], np.zeros(6)) and out["qp_slack"][0] == 0.0
    np.testing.assert_allclose(out["ddxi_c"], u_r, rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(block.dynamics(0, x, u), np.r_[x[6:], u_r], rtol=1e-14, atol=1e-12)
    a, _ = rc.required_acceleration(x[:6], x[6:], u_r, D_MAX)  # still output for plotting
    np.testing.assert_allclose(out["a_max1"], a, atol=1e-12)


@pytest.mark.parametrize("correction", [False, True])
def test_error_dynamics_poles_of_4_18(correction):
    params = ReferenceControllerParams()
    block = rc.reference_controller(correction=correction)
    x0, u0 = np.zeros(12), block_inputs()  # hover: an equilibrium, limits inactive
    np.testing.assert_array_equal(block.dynamics(0, x0, u0), np.zeros(12))
    lin = ct.linearize(block, x0, u0)
    A_expected = np.block(
        [[np.zeros((6, 6)), np.eye(6)], [-params.kp * np.eye(6), -params.kd * np.eye(6)]]
    )
    np.testing.assert_allclose(lin.A, A_expected, atol=1e-5)
    # s^2 + 15 s + 100: -7.5 +- 6.614j, six times each
    poles = np.sort_complex(lin.poles())
    expected = np.sort_complex(np.repeat(np.roots([1, params.kd, params.kp]), 6))
    np.testing.assert_allclose(poles, expected, atol=1e-4)
    np.testing.assert_allclose(expected[-1], -7.5 + 6.6144j, atol=1e-4)


def test_simulation_stays_in_the_corridor_and_composes():
    block = rc.reference_controller()
    T = np.linspace(0, 1.0, 51)
    U = np.tile(block_inputs(ddxi_r=np.array([0.0, 0.0, 20.0, 3.0, 0.0, 0.0]))[:, None], T.size)
    resp = ct.input_output_response(block, T, U, np.zeros(12))
    assert np.all(np.isfinite(resp.outputs))
    for j in range(T.size):
        out = split_outputs(resp.outputs[:, j])
        assert out["qp_slack"][0] <= 1e-9
        for k in ("1", "2"):
            assert np.all(out[f"a_max{k}"] <= out[f"a_pos{k}"] + 1e-7)
            assert np.all(out[f"a_max{k}"] >= out[f"a_neg{k}"] - 1e-7)
    assert np.abs(split_outputs(resp.outputs[:, 0])["c_a"]).max() > 1.0

    # the QP sits inside the composed CasADi function of an interconnection
    wrapped = ct.interconnect(
        [block],
        inplist=[f"reference_controller.{s}" for s in block.input_labels],
        outlist=[f"reference_controller.{s}" for s in block.output_labels],
        name="wrapped",
    )
    composed = symbolic_block(wrapped)
    x, u = resp.states[:, 5], U[:, 5]
    np.testing.assert_allclose(
        np.asarray(composed.output(0, x, u)).ravel(), block.output(0, x, u), atol=1e-10
    )
    # exact sensitivities through the solver agree with finite differences
    # (qpOASES: solutions exact to round-off, so the differences are clean)
    exact = rc.reference_controller(solver="qpoases")
    assert np.abs(split_outputs(exact.output(0, x, u))["c_a"]).max() > 1.0  # QP active
    X, Uu = ca.MX.sym("x", 12), ca.MX.sym("u", 24)
    update = symbolic_block(exact).update
    jac = ca.Function("update_jacobian", [X, Uu], [ca.jacobian(update(0, X, Uu), X)])
    h = 1e-6
    jac_fd = np.column_stack(
        [
            (exact.dynamics(0, x + h * e, u) - exact.dynamics(0, x - h * e, u)) / (2 * h)
            for e in np.eye(12)
        ]
    )
    np.testing.assert_allclose(np.asarray(jac(x, u)), jac_fd, atol=1e-5)


def test_bad_options_raise():
    with pytest.raises(ValueError, match=r"limits_velocity='wind'.*'point', 'origin', 'zero'"):
        rc.reference_controller(limits_velocity="wind")
    with pytest.raises(ValueError, match=r"solver='gurobi'.*'daqp', 'qpoases', 'osqp', 'highs'"):
        rc.reference_controller(solver="gurobi")
    with pytest.raises(ValueError, match="limits_velocity"):
        rc.solve_correction(
            np.zeros(6), np.zeros(6), np.zeros(6), D_MAX, D_MIN, limits_velocity=""
        )
    with pytest.raises(ValueError, match="d_max must have 3 entries, got 2"):
        rc.solve_correction(np.zeros(6), np.zeros(6), np.zeros(6), [1, 1], D_MIN)
    with pytest.raises(ValueError, match="u_r must be finite"):
        rc.solve_correction(np.zeros(6), np.zeros(6), [np.nan] * 6, D_MAX, D_MIN)
    with pytest.raises(TypeError, match="controller must be a ReferenceControllerParams"):
        rc.reference_controller(controller={"kp": 1.0})
