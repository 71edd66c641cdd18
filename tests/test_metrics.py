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
