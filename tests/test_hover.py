"""The hover study (analysis/hover.py) and ``formation-blocks hover`` end to end."""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import formation_blocks.analysis.hover as hover_study
from formation_blocks.analysis import cli

PRODUCTS = ("fig5_01.png", "fig5_02.png", "fig5_03.png", "accel_limits.png", "summary.json")


# ---------------------------------------------------------------- poles


def test_loops_decouple_and_cover_every_pole(hover):
    loops = hover_study.loop_analysis(hover)
    assert set(loops) == {"altitude", "yaw", "x", "y"}
    assert all(loop.decoupled for loop in loops.values())
    together = np.concatenate([loop.poles for loop in loops.values()])
    every = hover.linearization.poles()

    def canonical(poles):  # sort on rounded parts: repeated pairs differ in the last bits
        return sorted(poles, key=lambda p: (round(p.real, 6), round(p.imag, 6)))

    np.testing.assert_allclose(canonical(together), canonical(every), atol=1e-9)
    for loop in loops.values():
        np.testing.assert_allclose(loop.wn, np.abs(loop.poles))
        assert np.all((loop.zeta > 0) & (loop.zeta <= 1))


def test_loop_polynomials_follow_from_the_gains(hover, quad_params, vehicle_gains):
    """Independent check of the wiring: the characteristic polynomials that the
    laws (3.35)-(3.36), (3.40), (3.50)-(3.51) and (3.59)-(3.60, ERRATA E2, E3)
    give on the linearized model (3.39), (3.44)-(3.45), (3.53)-(3.54)."""
    loops = hover_study.loop_analysis(hover)
    m, g, k = quad_params.m, quad_params.g, vehicle_gains
    np.testing.assert_allclose(
        loops["altitude"].characteristic_polynomial, [1, k.k2z / m, k.k1z / m], rtol=1e-12
    )
    np.testing.assert_allclose(loops["yaw"].characteristic_polynomial, [1, k.k2psi, k.k1psi])
    x_poly = [1, k.k2theta, k.k1theta, g * k.k1theta * k.k2x, g * k.k1theta * k.k1x]
    y_poly = [1, k.k2phi, k.k1phi, g * k.k1phi * k.k2y, g * k.k1phi * k.k1y]
    np.testing.assert_allclose(loops["x"].characteristic_polynomial, x_poly, rtol=1e-12)
    np.testing.assert_allclose(loops["y"].characteristic_polynomial, y_poly, rtol=1e-12)


def test_thesis_gains_leave_a_lightly_damped_pair(hover):
    """What the poles say about Table 5.2: the x and y loops are stable but carry a
    pair with zeta = 0.06 at 8.3 rad/s; the inner attitude loop (wn = 10 rad/s) is
    not much faster than the outer loop, against the assumption of Section 3.4.2."""
    loops = hover_study.loop_analysis(hover)
    for name in ("x", "y"):
        assert min(loops[name].zeta) == pytest.approx(0.0605, abs=1e-3)
        assert loops[name].wn[np.argmin(loops[name].zeta)] == pytest.approx(8.298, abs=1e-3)
    assert loops["altitude"].zeta.tolist() == [1.0, 1.0]  # overdamped: zeta_loop = 1.49


# ---------------------------------------------------------------- limits


@pytest.fixture(scope="module")
def manoeuvres(hover):
    # the same runs (ends and tolerances) as the study's; fewer output samples, since each is
    # a Python call of the closed loop's dynamics
    return hover_study.limit_manoeuvres(hover, samples=61)


def test_table_5_1_measured(manoeuvres, quad_params):
    measured = {r.manoeuvre.limit: r for r in manoeuvres.values()}
    assert measured["x_pos"].initial_acceleration == pytest.approx(0.5, abs=0.01)
    assert measured["y_pos"].initial_acceleration == pytest.approx(0.5, abs=0.01)
    assert measured["z_pos"].initial_acceleration == pytest.approx(1.8, abs=1e-6)
    assert measured["z_neg"].initial_acceleration == pytest.approx(-9.81, abs=1e-6)
    analytic = hover_study.accel_limits(quad_params)
    for key in ("x_pos", "z_pos", "z_neg"):
        assert measured[key].initial_acceleration == pytest.approx(analytic[key], rel=1e-6)
    # (3.64) divides by cos(theta_max): it assumes full pitch too. Rolling alone
    # gives g tan(phi_max), 0.125 % less.
    y_ratio = measured["y_pos"].initial_acceleration / analytic["y_pos"]
    assert y_ratio == pytest.approx(math.cos(quad_params.theta_max), rel=1e-6)


def test_terminal_velocities_measured(manoeuvres, quad_params):
    import formation_blocks as fb

    vt = fb.terminal_velocities(quad_params)
    by_terminal = {r.manoeuvre.terminal: r for r in manoeuvres.values()}
    # five drag time constants: within 1 - tanh(5) = 1e-4 of terminal
    for key in ("x", "z_up", "z_down"):
        assert abs(by_terminal[key].terminal_velocity) == pytest.approx(vt[key], rel=3e-4)
        assert abs(by_terminal[key].final_acceleration) < 2e-3
    assert abs(by_terminal["y"].terminal_velocity) == pytest.approx(vt["y"], rel=2e-3)
    assert by_terminal["z_down"].terminal_velocity < 0 < by_terminal["z_up"].terminal_velocity
    # the altitude loop holds z while the vehicle translates at full tilt
    assert by_terminal["x"].altitude_drift < 1e-6
    assert by_terminal["y"].altitude_drift < 1e-6


# the same property as test_vehicle_control's small step, through the study's code
@pytest.mark.slow
def test_small_steps_agree_with_the_linearization(hover):
    # 2 s: past the rise of every axis (altitude 0.4 s, x and y 1.1 s; the rise times compared)
    steps = hover_study.step_responses(hover, step=0.005, duration=2.0, dt=0.01)
    for name, comparison in steps.items():
        out = comparison.axis.output
        np.testing.assert_allclose(
            comparison.nonlinear[out], comparison.linear[out], atol=0.01 * 0.005, err_msg=name
        )
        assert comparison.nonlinear_info["RiseTime"] == pytest.approx(
            comparison.linear_info["RiseTime"], abs=0.011
        )


def test_bad_step_is_an_input_error(hover):
    with pytest.raises(hover_study.InputError, match="step"):
        hover_study.step_responses(hover, step=0.0)
    with pytest.raises(ValueError, match="step"):
        hover_study.run("unused", step=math.nan)


# ---------------------------------------------------------------- end to end


def hover_from_the_command_line(folder, run):
    """``formation-blocks hover --out DIR`` in a subprocess, as a user runs it."""
    out = folder / "results"
    script = Path(sys.executable).with_name("formation-blocks")
    command = (
        [str(script)]
        if script.exists()
        else [sys.executable, "-m", "formation_blocks.analysis.cli"]
    )
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = run(
        [*command, "hover", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    return proc, out


@pytest.fixture
def cli_run(background):
    """The command's run, made in the background while the rest of the suite runs."""
    return background


@pytest.mark.slow
@pytest.mark.background(job=hover_from_the_command_line)
def test_cli_writes_every_product(cli_run):
    proc, out = cli_run
    assert proc.returncode == 0, proc.stderr
    for name in PRODUCTS:
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing half-written left beside it
    assert not [p for p in out.parent.iterdir() if ".partial-" in p.name]
    assert "Table 5.1" in proc.stdout and "loops decoupled at hover: yes" in proc.stdout


@pytest.mark.slow
@pytest.mark.background(job=hover_from_the_command_line)
def test_cli_summary_has_every_key(cli_run):
    _, out = cli_run
    summary = json.loads((out / "summary.json").read_text())
    for loop in ("altitude", "yaw", "x", "y"):
        poles = summary["poles"][loop]
        assert poles and all(len(p) == 2 and p[0] < 0 for p in poles)
        assert len(summary["loops"][loop]["zeta"]) == len(poles)
        assert len(summary["loops"][loop]["wn"]) == len(poles)
    for axis in ("altitude", "x", "y"):
        for model in ("linear", "nonlinear"):
            info = summary["step_info"][axis][model]
            assert {"rise_time", "settling_time", "overshoot"} <= set(info)
            assert all(isinstance(info[k], float) for k in ("rise_time", "settling_time"))
        # the 1 m steps saturate thrust (altitude) or tilt (x, y): slower rise
        lin, nl = summary["step_info"][axis]["linear"], summary["step_info"][axis]["nonlinear"]
        assert nl["rise_time"] > lin["rise_time"]
    limits = summary["accel_limits"]
    assert set(limits) == {"x_pos", "x_neg", "y_pos", "y_neg", "z_pos", "z_neg"}
    assert limits["z_pos"] == pytest.approx(1.8) and limits["z_neg"] == pytest.approx(-9.81)
    assert limits["x_neg"] == -limits["x_pos"]
    assert set(summary["terminal_velocity"]) == {"x", "y", "z_up", "z_down"}
    assert summary["conventions"]["C6_limits_velocity"]["limits_velocity"] == "zero"
    assert summary["conventions"]["E3_y_law"]["where"] == "(3.60)"
    for row, cells in summary["table_5_1"].items():
        assert cells["measured"] == pytest.approx(cells["thesis"], abs=0.01), row


def test_cli_rejects_bad_input(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert cli.main(["hover", "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert "is not a folder" in err and "Traceback" not in err
    assert cli.main(["hover", "--out", str(tmp_path / "r"), "--step", "0"]) == 2
    assert "--step" in capsys.readouterr().err
    assert cli.main(["hover", "--out", str(tmp_path / "r"), "--step", "nan"]) == 2
    assert cli.main(["hover"]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli.main(["nonsense"]) == 2
    assert not (tmp_path / "r").exists()
    assert cli.main(["--help"]) == 0
    assert "hover" in capsys.readouterr().out


def test_failed_run_leaves_no_trace(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(hover_study, "hover_study", broken)
    existing = tmp_path / "results"
    existing.mkdir()
    (existing / "notes.txt").write_text("keep me")
    with pytest.raises(RuntimeError, match="simulated failure"):
        hover_study.run(existing, quiet=True)
    with pytest.raises(RuntimeError):
        hover_study.run(tmp_path / "new", quiet=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
    assert [p.name for p in existing.iterdir()] == ["notes.txt"]


def test_registry_entries_point_at_studies():
    for command in cli.SUBCOMMANDS:
        module = __import__(command.module, fromlist=["main"])
        assert callable(module.main) and callable(module.add_arguments)


def test_console_script_is_declared():
    from importlib.metadata import entry_points

    scripts = {ep.name: ep.value for ep in entry_points(group="console_scripts")}
    assert scripts.get("formation-blocks") == "formation_blocks.analysis.cli:main"
    assert (
        shutil.which("formation-blocks")
        or Path(sys.executable).with_name("formation-blocks").exists()
    )
