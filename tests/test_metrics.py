"""The manoeuvre metrics: J_ref, completion_time, final_pose_error."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.rotations import rotation_matrix
from formation_blocks.metrics import (
    COMPLETION_ATTITUDE_TOL,
    MANOEUVRE_KEYS,
    completion_time,
    final_pose_error,
    formation_shape,
    reference_lag,
)


def _response(time, xi_r, xi_c, shape, ddxi_r=None):
    """A formation-shaped response with chosen xi^r, xi_contr; vehicles on xi_contr."""
    npts = len(time)
    ddxi_r = np.zeros((6, npts)) if ddxi_r is None else ddxi_r
    labels, rows = [], []

    def add(name, values):
        for k, row in enumerate(values):
            labels.append(f"{name}[{k}]")
            rows.append(row)

    add("xi_r", xi_r)
    add("ddxi_r", ddxi_r)
    add("xi_c", xi_c)
    for i, r in enumerate(shape, start=1):
        rd = np.stack([xi_c[0:3, j] + rotation_matrix(xi_c[3:6, j]) @ r for j in range(npts)], 1)
        add(f"r{i}", rd)
        add(f"rd{i}", rd)
        add(f"xi{i}", xi_c)
    return ct.TimeResponseData(time, np.array(rows), output_labels=labels, issiso=False)


def test_j_ref_of_a_constant_offset_is_n_times_offset_times_time():
    time = np.linspace(0, 4, 401)
    shape = fb.line(4)
    xi_r = np.zeros((6, len(time)))
    xi_c = xi_r.copy()
    xi_c[2] -= 0.3  # 0.3 m low
    xi_c[0] += 0.1
    resp = _response(time, xi_r, xi_c, shape)
    np.testing.assert_allclose(formation_shape(resp), shape, atol=1e-12)
    assert reference_lag(resp)["J_ref"] == pytest.approx(4 * 0.4 * 3.5, rel=1e-12)
    assert reference_lag(resp, end=2.5)["J_ref"] == pytest.approx(4 * 0.4 * 2.0, rel=1e-12)


def test_j_ref_of_a_rotation_agrees_with_the_geometry():
    # a frame turned by alpha about x: vehicle at y offset r moves by r*(1-cos a), r*sin a
    time = np.linspace(0, 2, 201)
    shape = np.array([[0.0, 1.0, 0.0], [0.0, -2.0, 0.0], [1.0, 0.0, 0.0]])
    xi_r = np.zeros((6, len(time)))
    xi_r[3] = 0.3 * time
    xi_c = np.zeros_like(xi_r)
    resp = _response(time, xi_r, xi_c, shape)
    a = 0.3 * time
    per_t = 3.0 * ((1 - np.cos(a)) + np.abs(np.sin(a)))  # |y| sum 1 + 2, x vehicle unmoved
    keep = time >= 0.5
    expected = np.trapezoid(per_t[keep], time[keep])
    assert reference_lag(resp)["J_ref"] == pytest.approx(expected, rel=1e-12)
    fin = final_pose_error(resp)
    assert fin["final_pose_error"] == pytest.approx(per_t[-1], rel=1e-12)
    assert fin["final_attitude_error"] == pytest.approx(0.6)
    assert fin["final_position_error"] == 0.0


def test_completion_time_is_when_the_pose_is_reached_and_kept():
    time = np.linspace(0, 10, 1001)
    xi_r = np.zeros((6, len(time)))
    xi_r[3] = math.pi / 2
    ddxi_r = np.zeros_like(xi_r)
    ddxi_r[3, time < 2.0] = 1.0  # the command ends at 2 s
    xi_c = xi_r.copy()
    xi_c[3] = math.pi / 2 * np.minimum(time / 6.0, 1.0)  # reaches pi/2 at 6 s
    resp = _response(time, xi_r, xi_c, np.zeros((1, 3)), ddxi_r)
    # within tol from alpha >= pi/2 - tol, i.e. t = 6 (1 - tol / (pi/2)) = 5.94 s
    assert completion_time(resp) == pytest.approx(
        6 * (1 - COMPLETION_ATTITUDE_TOL / (math.pi / 2)), abs=0.011
    )
    xi_c[3, 900] = 0.0  # leaves the tolerance at 9 s: only the return counts
    resp = _response(time, xi_r, xi_c, np.zeros((1, 3)), ddxi_r)
    assert completion_time(resp) == pytest.approx(9.01)
    xi_c[3, -1] = 0.0
    resp = _response(time, xi_r, xi_c, np.zeros((1, 3)), ddxi_r)
    assert math.isnan(completion_time(resp))
    with pytest.raises(ValueError, match="position_tol"):
        completion_time(resp, position_tol=0.0)


@pytest.fixture(scope="module")
def thesis_runs():
    return {c: fb.run_formation(correction=c, duration=12.0, warn=False) for c in (True, False)}


def test_thesis_runs_report_the_manoeuvre(thesis_runs):
    on, off = thesis_runs[True].metrics, thesis_runs[False].metrics
    for m in (on, off):
        assert set(MANOEUVRE_KEYS) <= set(m)
    # unchanged thesis numbers
    assert on["J_total"] == pytest.approx(79.65, abs=0.01)
    assert off["J_total"] == pytest.approx(338.7, abs=0.05)
    # the J_total winner never turns: a large lag and no completion
    assert math.isnan(on["completion_time"])
    assert on["final_attitude_error"] == pytest.approx(math.pi / 2, abs=1e-6)
    assert on["J_ref"] > 100 * off["J_ref"]
    # without correction xi_contr = xi^r: done when the command ends at 10 s
    assert off["completion_time"] == pytest.approx(10.0)
    assert off["final_pose_error"] < 1e-6
    assert formation_shape(thesis_runs[True].response) == pytest.approx(fb.line(6), abs=1e-9)


def test_a_run_shorter_than_the_measure_is_refused_before_it_runs():
    """J (5.13)-(5.14) integrates from 0.5 s (ERRATA C9): a 0.1 s run has nothing to measure."""
    from formation_blocks.run import DurationError

    with pytest.raises(DurationError, match=r"0.1 s ends before J .* starts at 0.5 s"):
        fb.run_formation(duration=0.1)
    assert fb.run_formation(duration=0.5, warn=False).metrics["J_total"] == 0.0


def test_desired_positions_kernel_gives_the_interpreters_numbers_bit_for_bit():
    """(4.5) through the compiled kernel (real gcc), in blocks with a padded last one,
    equals one interpreted evaluation of the block's function exactly; and r^d is
    r_c + W_R_R(delta) r_rel (the rotation of formation_blocks.core.rotations)."""
    from formation_blocks import metrics
    from formation_blocks.engine.codegen import simd as _simd

    if not _simd.available():
        pytest.skip("no C compiler")
    assert metrics._desired_positions_kernel(build=True) is not None
    rng = np.random.default_rng(7)
    columns = 3 * metrics.DESIRED_BLOCK + 17
    xi = rng.uniform(-2.0, 2.0, (6, columns))
    r_rel = rng.uniform(-3.0, 3.0, (3, columns))
    compiled = metrics._desired_positions(xi, r_rel)
    rd = np.empty((columns, 3))
    metrics._evaluate(*metrics._desired_positions_map(columns).buffer(),
                      np.ascontiguousarray(xi.T), np.ascontiguousarray(r_rel.T), rd)  # fmt: skip
    assert np.array_equal(compiled, rd.T)
    k = 1234
    expected = xi[0:3, k] + rotation_matrix(xi[3:6, k]) @ r_rel[:, k]
    np.testing.assert_allclose(compiled[:, k], expected, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- honest measures


def _with_positions(response, positions):
    """``response`` with the vehicles' outputs r_i replaced by ``positions`` (n, 3, N)."""
    labels = list(response.output_labels)
    Y = np.array(response.outputs, dtype=float)
    for i, p in enumerate(positions, start=1):
        for k in range(3):
            Y[labels.index(f"r{i}[{k}]")] = p[k]
    return ct.TimeResponseData(response.time, Y, output_labels=labels, issiso=False)


def _frame_response():
    time = np.linspace(0, 3, 61)
    xi = np.zeros((6, len(time)))
    xi[0] = 0.5 * time
    xi[5] = 0.4 * time  # the frame turns about z
    shape = fb.circle(5, radius=2.0)
    return _response(time, xi, xi, shape), shape


def test_shape_error_ignores_a_rigid_motion_and_sees_a_distortion():
    from formation_blocks.metrics import shape_error

    resp, shape = _frame_response()
    n, N = len(shape), len(resp.time)
    r = np.stack([np.stack([resp.outputs[resp.output_labels.index(f"r{i}[{k}]")]
                            for k in range(3)]) for i in range(1, n + 1)])  # fmt: skip
    R = rotation_matrix([0.3, -0.2, 1.1])
    moved = np.einsum("ij,njt->nit", R, r) + np.array([4.0, -1.0, 7.0])[None, :, None]
    rigid = shape_error(_with_positions(resp, moved), shape=shape)
    assert rigid["max"] < 1e-12 and rigid["final"] < 1e-12  # late, turned, moved: still 0
    bent = moved.copy()
    bent[2, 2] += 0.3  # vehicle 3 0.3 m out of the plane
    out = shape_error(_with_positions(resp, bent), shape=shape)
    assert 0.05 < out["max"] < 0.3  # the fit spreads part of it over the others
    # the fit's residual is invariant under a rotation of the whole fleet
    turned = np.einsum("ij,njt->nit", rotation_matrix([0, 0, 2.0]), bent)
    np.testing.assert_allclose(shape_error(_with_positions(resp, turned), shape=shape)["over_time"],
                               out["over_time"], atol=1e-12)  # fmt: skip
    assert N == len(out["over_time"])


def test_j_cmd_is_j_against_the_commanded_frame():
    from formation_blocks.metrics import commanded_performance, formation_performance

    time = np.linspace(0, 4, 401)
    shape = fb.line(4)
    xi_r = np.zeros((6, len(time)))
    xi_c = xi_r.copy()
    xi_c[2] -= 0.3  # vehicles on xi_contr, 0.3 m below the command
    resp = _response(time, xi_r, xi_c, shape)
    cmd = commanded_performance(resp)
    assert cmd["J_cmd"] == pytest.approx(4 * 0.3 * 3.5, rel=1e-12)
    np.testing.assert_allclose(cmd["J_cmd_axes"], [0, 0, 4 * 0.3 * 3.5], atol=1e-12)
    assert formation_performance(resp)["J_total"] == pytest.approx(0.0, abs=1e-12)


def test_thesis_runs_report_the_honest_measures(thesis_runs):
    on, off = thesis_runs[True].metrics, thesis_runs[False].metrics
    for m in (on, off):
        assert sum(m["J_axes"]) == pytest.approx(m["J_total"], rel=1e-12)
        assert sum(m["J_cmd_axes"]) == pytest.approx(m["J_cmd"], rel=1e-12)
        assert m["J_cmd"] <= m["J_total"] + m["J_ref"] + 1e-9  # triangle inequality
    assert on["J_cmd"] > off["J_cmd"]  # against the command the correction is worse
    assert on["J_axes"][0] > 0.6 * on["J_total"]  # most of the corrected J is x lag
    assert off["shape_error_max"] > 1.0 > on["shape_error_max"]
    assert off["max_limit_violation"] > 5.0 and on["max_limit_violation"] < 1e-9


def test_max_limit_violation_is_every_vehicle_at_its_own_limits():
    """Not the bounding-box corners under the run's convention: each vehicle, C6 point."""
    base = fb.run_formation(correction=True, limits_velocity="zero", duration=3.0, warn=False)
    m = base.metrics
    assert m["max_limit_violation_box"] < 1e-9  # the QP keeps its own (zero-velocity) box
    assert m["max_limit_violation"] > 0.1  # the vehicles at their real, drag-reduced limits
    weak = fb.run_formation(correction=False, duration=3.0, params={"vehicle3.ft_max": 4.8})
    strong = fb.run_formation(correction=False, duration=3.0)
    assert weak.metrics["max_limit_violation"] > strong.metrics["max_limit_violation"] + 0.5


def test_uncommanded_rotation_sees_a_turn_about_an_axis_never_commanded():
    from formation_blocks.metrics import uncommanded_rotation

    time = np.linspace(0, 2, 21)
    xi_r = np.zeros((6, len(time)))
    xi_r[3] = 0.5 * time  # alpha commanded
    xi_c = xi_r.copy()
    xi_c[3] *= 3.0  # overshooting the commanded axis does not count
    labels, rows = [], []
    for name, values in (("xi_r", xi_r), ("dxi_r", np.zeros_like(xi_r)),
                         ("ddxi_r", np.zeros_like(xi_r)), ("xi_c", xi_c)):  # fmt: skip
        labels += [f"{name}[{k}]" for k in range(6)]
        rows += list(values)

    def response():
        return ct.TimeResponseData(time, np.array(rows), output_labels=labels, issiso=False)

    assert uncommanded_rotation(response()) == {"max": 0.0, "final": 0.0}
    xi_c[4] = -0.2 * np.sin(time)  # beta drifts though never commanded
    rows[18 + 4] = xi_c[4]
    out = uncommanded_rotation(response())
    assert out["max"] == pytest.approx(0.2 * np.sin(time).max(), rel=1e-12)
    assert out["final"] == pytest.approx(0.2 * np.sin(2.0), rel=1e-12)


def test_vehicle_limit_violation_equals_the_definition_evaluated_directly(thesis_runs):
    """The affine fast path against (4.10) and (3.65)-(3.66) evaluated point by point."""
    from formation_blocks.blocks.reference import required_acceleration_function
    from formation_blocks.blocks.vehicle import acceleration_limits
    from formation_blocks.metrics import signal, vehicle_limit_violation

    r = thesis_runs[False].response
    shape = formation_shape(r)
    kin = required_acceleration_function()
    xi, dxi, ddxi = (signal(r, s, 6) for s in ("xi_c", "dxi_c", "ddxi_c"))
    for i in (0, 5):
        fast = vehicle_limit_violation(r, shape=shape[i : i + 1])["over_time"]
        for k in range(0, len(r.time), 97):
            d = rotation_matrix(xi[3:6, k]) @ shape[i]
            a, v, _, _ = (np.asarray(o).ravel() for o in kin(xi[:, k], dxi[:, k], ddxi[:, k], d))
            hi, lo = acceleration_limits(velocity=v)
            direct = max(0.0, float(np.max(np.maximum(a - hi, lo - a))))
            assert fast[k] == pytest.approx(direct, abs=1e-11)
    assert vehicle_limit_violation(r)["max"] > 5.0  # the test sees real excesses


def test_shared_desired_positions_follow_the_response_and_the_shape():
    """J_ref, the final pose and J_cmd share r^d per response: a change is never stale."""
    from formation_blocks.metrics import commanded_performance
    from formation_blocks.metrics.desired import _desired_positions

    time = np.linspace(0, 2, 201)
    shape = np.array([[0.0, 1.0, 0.0], [0.0, -2.0, 0.0], [1.0, 0.0, 0.5]])
    xi_r = np.zeros((6, len(time)))
    xi_r[3], xi_r[0] = 0.3 * time, 0.2 * time
    resp = _response(time, xi_r, np.zeros_like(xi_r), shape)

    def direct(response, shape):  # (4.5) per vehicle from the definition, no sharing
        xi_r, xi_c = (np.asarray(response.outputs)[[list(response.output_labels).index(
            f"{name}[{k}]") for k in range(6)]] for name in ("xi_r", "xi_c"))  # fmt: skip
        lag = sum(np.abs(_desired_positions(xi_r, np.tile(r[:, None], len(time)))
                         - _desired_positions(xi_c, np.tile(r[:, None], len(time)))).sum(0)
                  for r in shape)  # fmt: skip
        return np.trapezoid(lag[time >= 0.5], time[time >= 0.5]), lag[-1]

    for response, r_rel in ((resp, shape), (resp, 2 * shape)):  # the same response, new shape
        j_ref, final = direct(response, r_rel)
        assert reference_lag(response, shape=r_rel)["J_ref"] == pytest.approx(j_ref, rel=1e-12)
        assert final_pose_error(response, r_rel)["final_pose_error"] == pytest.approx(final)
    before = commanded_performance(resp, shape=shape)["J_cmd"]
    resp.y[list(resp.output_labels).index("xi_r[0]")] += 1.0  # the same response, edited
    assert reference_lag(resp, shape=shape)["J_ref"] == pytest.approx(
        direct(resp, shape)[0], rel=1e-12
    )
    assert commanded_performance(resp, shape=shape)["J_cmd"] > before + 1.0
