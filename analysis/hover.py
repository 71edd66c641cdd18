"""Hover study of one closed-loop vehicle: thesis Section 5.1.

What it does, in order:

1. **Hover equilibrium** of :func:`formation_blocks.closed_loop_vehicle`, found by
   ``ct.find_operating_point`` (not assumed), and its **exact linearization**
   (:func:`formation_blocks.core.linearization.linearize`, CasADi AD).
2. **Loop poles**: the diagonal block of ``A`` on the states of each loop of
   Figure 3.4 -- altitude (z, zdot), yaw (psi, psidot), x (x, xdot, theta,
   thetadot), y (y, ydot, phi, phidot) -- with damping ratio and natural
   frequency per pole, and a check that the loops decouple at hover.
3. **Step responses** of Figures 5.1-5.3 (altitude, x, y): the linearization
   (``ct.step_response``, ``ct.step_info``) beside the saturated nonlinear
   model (``ct.input_output_response``). A 1 m step saturates the thrust
   (altitude) and the tilt (x, y): the nonlinear responses differ, and that
   is reported, not tuned away.
4. **Acceleration limits** (3.61)-(3.66): analytic at zero velocity (Table
   5.1) and as functions of velocity, and measured from four simulations of
   the saturated closed loop with a far-away setpoint: full-thrust climb,
   free fall (thrust clipped at 0), full-tilt translation in x and in y
   (tilt starting at, and held at, its limit; the altitude loop holds z).

Every number comes from evaluating the blocks; no model equation is retyped
here. :func:`hover_summary` returns the JSON-ready summary (reused by the
Chapter 5 study); :func:`run` also writes ``fig5_01.png``, ``fig5_02.png``,
``fig5_03.png``, ``accel_limits.png`` and ``summary.json``.

Steps 1-2 live in :mod:`.hover_loops`, steps 3-4 in :mod:`.hover_runs`; this module
holds the study, its summary, its figures and its command line, and re-exports every
public name of the two, so ``formation_blocks.analysis.hover`` stays the one import path.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import formation_blocks as fb
from formation_blocks.core.conventions import conventions_summary, summary_entry
from formation_blocks.core.renames import renamed_keywords

from . import InputError, atomic_output_dir, jsonable, write_json
from .figures import save_figure
from .hover_loops import (
    LOOPS,
    TABLE_5_1,
    Hover,
    LoopAnalysis,
    accel_limits,
    hover_equilibrium,
    loop_analysis,
)
from .hover_runs import (
    FAR,
    MANOEUVRES,
    MAX_STEP_DURATION,
    SOLVER,
    STEP_AXES,
    Manoeuvre,
    ManoeuvreResult,
    StepAxis,
    StepComparison,
    limit_manoeuvres,
    step_responses,
)

__all__ = [
    "FAR",
    "LOOPS",
    "MANOEUVRES",
    "MAX_STEP_DURATION",
    "SOLVER",
    "STEP_AXES",
    "TABLE_5_1",
    "Hover",
    "HoverStudy",
    "LoopAnalysis",
    "Manoeuvre",
    "ManoeuvreResult",
    "StepAxis",
    "StepComparison",
    "accel_limits",
    "add_arguments",
    "format_summary",
    "hover_equilibrium",
    "hover_study",
    "hover_summary",
    "limit_manoeuvres",
    "loop_analysis",
    "main",
    "run",
    "step_responses",
]


# --------------------------------------------------------------------------- summary


def _pole_list(poles) -> list[list[float]]:
    return [[float(p.real), float(p.imag)] for p in poles]


def _info(info: dict[str, float]) -> dict[str, float]:
    return {
        "rise_time": info["RiseTime"],
        "settling_time": info["SettlingTime"],
        "overshoot": info["Overshoot"],
        "peak": info["Peak"],
        "peak_time": info["PeakTime"],
    }


@dataclass
class HoverStudy:
    """Everything the hover study computes (the summary and the figures use it)."""

    hover: Hover
    loops: dict[str, LoopAnalysis]
    steps: dict[str, StepComparison]
    manoeuvres: dict[str, ManoeuvreResult]


@renamed_keywords(params="vehicle")
def hover_study(
    vehicle: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    step: float = 1.0,
    altitude: float = 0.0,
) -> HoverStudy:
    """Compute the whole hover study (no files written)."""
    if not (math.isfinite(step) and step != 0):
        raise InputError(f"step = {step!r}: must be a finite, nonzero distance in m")
    hover = hover_equilibrium(vehicle, gains, altitude)
    return HoverStudy(
        hover, loop_analysis(hover), step_responses(hover, step), limit_manoeuvres(hover)
    )


@renamed_keywords(params="vehicle")
def hover_summary(
    vehicle: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    step: float = 1.0,
    *,
    study: HoverStudy | None = None,
) -> dict:
    """The JSON-ready summary of the hover study.

    Parameters
    ----------
    vehicle, gains : optional
        Table 5.2 by default; ignored when ``study`` is given.
    step : float, optional
        Step size of Figures 5.1-5.3 [m].
    study : HoverStudy, optional
        A study already computed by :func:`hover_study`.

    Returns
    -------
    dict
        ``poles`` (loop -> list of [re, im]), ``loops`` (loop -> states,
        poles, zeta, wn, characteristic polynomial, coupling),
        ``step_info`` (axis -> ``linear``/``nonlinear`` -> rise_time [s],
        settling_time [s, 2 %], overshoot [%], peak, peak_time),
        ``accel_limits`` (``x_pos`` ... ``z_neg`` at zero velocity, signed,
        m/s^2), ``terminal_velocity`` (``x``, ``y``, ``z_up``, ``z_down``,
        analytic, m/s), ``measured`` (per manoeuvre: initial acceleration,
        terminal velocity), ``table_5_1`` (thesis vs analytic vs measured
        magnitudes), plus the operating point, parameters and conventions.
        Plain Python types only.
    """
    study = study or hover_study(vehicle, gains, step)
    hover = study.hover
    p = hover.params
    limits = accel_limits(p)
    terminal = fb.terminal_velocities(p)
    measured = {
        name: {
            "description": r.manoeuvre.description,
            "limit": r.manoeuvre.limit,
            "initial_acceleration": r.initial_acceleration,
            "terminal_velocity": r.terminal_velocity,
            "final_acceleration": r.final_acceleration,
            "duration": float(r.time[-1]),
            "altitude_drift": r.altitude_drift,
        }
        for name, r in study.manoeuvres.items()
    }
    by_limit = {r.manoeuvre.limit: r for r in study.manoeuvres.values()}
    table = {}
    for row, thesis in TABLE_5_1.items():
        key = {"x": "x_pos", "y": "y_pos"}.get(row, row)
        table[row] = {
            "thesis": thesis,
            "analytic": abs(limits[key]),
            "measured": abs(by_limit[key].initial_acceleration) if key in by_limit else None,
        }
    first = next(iter(study.steps.values()), None)
    summary = {
        "study": "hover",
        "thesis": "Section 5.1: Figures 5.1-5.3, Tables 5.1-5.2; Sections 3.4-3.5",
        "conventions": conventions_summary(
            ("E1", "E2", "E3", "E9", "C2", "C3", "C6"),
            C3=summary_entry(
                "C3",
                thrust_range_N=[0.0, p.ft_max],
                theta_max_rad=p.theta_max,
                phi_max_rad=p.phi_max,
            ),  # fmt: skip
            # Table 5.1 at zero velocity; accel_limits.png shows the limits against velocity
            C6=summary_entry("C6", "zero"),
        ),
        "params": asdict(p),
        "gains": asdict(hover.gains),
        "operating_point": {
            "states": dict(
                zip(hover.vehicle.state_labels, hover.operating_point.states, strict=True)
            ),
            "inputs": dict(
                zip(hover.vehicle.input_labels, hover.operating_point.inputs, strict=True)
            ),
            "max_abs_derivative": hover.residual,
        },
        "poles": {name: _pole_list(loop.poles) for name, loop in study.loops.items()},
        "loops": {
            name: {
                "states": list(loop.states),
                "poles": _pole_list(loop.poles),
                "zeta": loop.zeta,
                "wn": loop.wn,
                "characteristic_polynomial": loop.characteristic_polynomial,
                "coupling": loop.coupling,
                "decoupled": loop.decoupled,
            }
            for name, loop in study.loops.items()
        },
        "all_poles": _pole_list(
            sorted(hover.linearization.poles(), key=lambda z: (-z.real, z.imag))
        ),
        "step": first.step if first else step,
        "step_info": {
            name: {
                "linear": _info(s.linear_info),
                "nonlinear": _info(s.nonlinear_info),
                "settled": s.settled,
                "duration": float(s.time[-1]),
                "max_abs_detail": {
                    "signal": s.axis.detail,
                    "linear": float(np.max(np.abs(s.linear[s.axis.detail]))),
                    "nonlinear": float(np.max(np.abs(s.nonlinear[s.axis.detail]))),
                },
            }
            for name, s in study.steps.items()
        },
        "accel_limits": limits,
        "terminal_velocity": terminal,
        "measured": measured,
        "table_5_1": table,
        "units": {
            "poles": "rad/s",
            "wn": "rad/s",
            "rise_time": "s (10 %-90 %)",
            "settling_time": "s (2 %)",
            "overshoot": "% of the step",
            "accel_limits": "m/s^2",
            "terminal_velocity": "m/s",
        },
    }
    return jsonable(summary)


def _fmt_pole(re: float, im: float) -> str:
    if abs(im) < 1e-9:
        return f"{re:9.3f}"
    return f"{re:9.3f} ± {abs(im):6.3f}j"


def format_summary(summary: dict) -> str:
    """The summary as the short table the command line prints."""
    lines = [f"Hover study (thesis Section 5.1), step {summary['step']:g} m", ""]
    lines.append(f"{'loop':9s} {'pole [rad/s]':22s} {'zeta':>6s} {'wn [rad/s]':>11s}")
    for name, loop in summary["loops"].items():
        seen = set()
        for (re, im), zeta, wn in zip(loop["poles"], loop["zeta"], loop["wn"], strict=True):
            key = (round(re, 9), round(abs(im), 9))
            if abs(im) > 1e-9 and key in seen:
                continue  # print a complex pair once
            seen.add(key)
            lines.append(f"{name:9s} {_fmt_pole(re, im):22s} {zeta:6.3f} {wn:11.3f}")
            name = ""
    decoupled = all(loop["decoupled"] for loop in summary["loops"].values())
    lines.append(f"loops decoupled at hover: {'yes' if decoupled else 'NO'}")
    lines.append("")
    lines.append(
        f"{'step':9s} {'rise [s]':>17s} {'settle 2% [s]':>17s} {'overshoot [%]':>17s}"
        "   (linear / nonlinear)"
    )
    for name, info in summary["step_info"].items():
        cells = []
        for key in ("rise_time", "settling_time", "overshoot"):
            lin, nl = info["linear"][key], info["nonlinear"][key]
            cells.append(f"{_num(lin):>8s} /{_num(nl):>7s}")
        lines.append(f"{name:9s} " + " ".join(f"{c:>17s}" for c in cells))
    lines.append("")
    lines.append(
        f"{'Table 5.1 [m/s^2]':18s} {'thesis':>7s} {'(3.61)-(3.66)':>14s} {'measured':>9s}"
    )
    for row, cells in summary["table_5_1"].items():
        lines.append(
            f"{row:18s} {cells['thesis']:7.2f} {cells['analytic']:14.4f} "
            f"{_num(cells['measured'], 4):>9s}"
        )
    lines.append("")
    lines.append(f"{'terminal velocity [m/s]':24s} {'analytic':>9s} {'measured':>9s}")
    by_terminal = {m.terminal: m.name for m in MANOEUVRES}
    for key, value in summary["terminal_velocity"].items():
        man = summary["measured"].get(by_terminal.get(key, ""), {})
        meas = man.get("terminal_velocity")
        lines.append(f"{key:24s} {value:9.4f} {_num(None if meas is None else abs(meas), 4):>9s}")
    return "\n".join(lines)


def _num(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


# --------------------------------------------------------------------------- figures


def _step_figure(comparison: StepComparison, params: fb.QuadrotorParams) -> Figure:
    axis, t = comparison.axis, comparison.time
    lin, nl = comparison.linear, comparison.nonlinear
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    start = nl[axis.output][0]
    top.plot(t, np.where(t > 0, start + comparison.step, start), "k:", lw=1, label="setpoint")
    top.plot(t, lin[axis.output], lw=1.8, label="linearized at hover")
    top.plot(t, nl[axis.output], "--", lw=1.8, label="nonlinear, saturated")
    top.set_ylabel(f"{axis.output} [m]")
    top.legend(loc="lower right")
    top.grid(alpha=0.3)
    top.set_title(f"{axis.name} response to a {comparison.step:g} m step in {axis.setpoint}")

    bottom.plot(t, lin[axis.detail], lw=1.5, label="linearized at hover")
    bottom.plot(t, nl[axis.detail], "--", lw=1.5, label="nonlinear, saturated")
    if axis.detail in ("theta", "phi"):
        bound = getattr(params, f"{axis.detail}_max")
        for sgn in (1, -1):
            bottom.axhline(sgn * bound, color="r", lw=1, ls=":")
        bottom.plot([], [], "r:", label=f"command limit ±{bound:g} rad")
        peak = float(np.max(np.abs(lin[axis.detail])))
        if peak > 4 * bound:
            bottom.set_ylim(-4 * bound, 4 * bound)
            bottom.text(
                0.98,
                0.04,
                f"linearized peak |{axis.detail}| = {peak:.2f} rad (off scale)",
                transform=bottom.transAxes,
                ha="right",
                va="bottom",
                fontsize=9,
            )
    else:  # altitude: the thrust clip caps the slope of zdot at z_pos (climb) or z_neg
        key = "z_pos" if comparison.step > 0 else "z_neg"
        accel = accel_limits(params)[key]
        vmax = 1.1 * float(np.max(np.abs(lin[axis.detail])))
        ramp = accel * t
        shown = np.abs(ramp) < vmax
        bottom.plot(
            t[shown],
            ramp[shown],
            "r:",
            lw=1,
            label=f"zdot = {accel:.2f} m/s^2 * t (thrust clip, Table 5.1 {key})",
        )
    bottom.set_ylabel(axis.detail_label)
    bottom.set_xlabel("time t [s]")
    bottom.legend(loc="best", fontsize=9)
    bottom.grid(alpha=0.3)
    fig.suptitle(f"Figure {axis.figure}: step response, {axis.name} (thesis Section 5.1)")
    return fig


def _limits_figure(params: fb.QuadrotorParams, manoeuvres: dict[str, ManoeuvreResult]) -> Figure:
    vt = fb.terminal_velocities(params)
    fig = Figure(figsize=(13, 4.6), layout="constrained")
    panels = fig.subplots(1, 3)
    spans = {"x": 1.4 * vt["x"], "y": 1.4 * vt["y"], "z": 1.2 * vt["z_down"]}
    for i, (ax, axis) in enumerate(zip(panels, "xyz", strict=True)):
        span = spans[axis] if math.isfinite(spans[axis]) else 5.0
        v = np.linspace(-span, span, 401)
        a_pos, a_neg = fb.acceleration_limits(params, np.vstack([v, v, v]))
        ax.fill_between(
            v, a_neg[i], a_pos[i], color="C0", alpha=0.15, label="feasible (3.65)-(3.66)"
        )
        ax.plot(v, a_pos[i], "C0", lw=1.8, label="a_quadpos")
        ax.plot(v, a_neg[i], "C1", lw=1.8, label="a_quadneg")
        for k, r in enumerate(manoeuvres.values()):
            if r.manoeuvre.velocity != f"{axis}dot":
                continue
            ax.plot(
                r.velocity,
                r.acceleration,
                "o",
                ms=3,
                mfc="none",
                color=f"C{2 + k}",
                label=f"measured: {r.manoeuvre.name.replace('_', ' ')}",
            )
        keys = {"x": ("x", "x"), "y": ("y", "y"), "z": ("z_up", "z_down")}[axis]
        for sgn, key in zip((1, -1), keys, strict=True):
            if math.isfinite(vt[key]):
                ax.axvline(sgn * vt[key], color="grey", ls=":", lw=1)
                ax.annotate(
                    f"{sgn * vt[key]:+.2f} m/s",
                    (sgn * vt[key], 0),
                    textcoords="offset points",
                    xytext=(3, 4),
                    fontsize=8,
                    color="grey",
                )
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel(f"velocity {axis}dot [m/s]")
        ax.set_ylabel(f"acceleration {axis}ddot [m/s^2]")
        ax.set_title(f"{axis} axis")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    fig.suptitle(
        "Acceleration limits (3.61)-(3.66) vs velocity (Table 5.1 at zero velocity)\n"
        "with the acceleration measured in saturated closed-loop runs; dotted: terminal velocities"
    )
    return fig


# --------------------------------------------------------------------------- run


@renamed_keywords(params="vehicle")
def run(
    out_dir: str | os.PathLike,
    step: float = 1.0,
    vehicle: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    quiet: bool = False,
    slides: bool = False,
) -> dict:
    """Run the hover study and write its products into ``out_dir``.

    Writes ``fig5_01.png``, ``fig5_02.png``, ``fig5_03.png`` (Figures
    5.1-5.3), ``accel_limits.png`` and ``summary.json`` atomically (see
    :func:`analysis.atomic_output_dir`), and prints :func:`format_summary`.

    Parameters
    ----------
    out_dir : path
        Output folder; created if missing, other files in it are kept.
    step : float, optional
        Step size of Figures 5.1-5.3 [m].
    vehicle, gains : optional
        Table 5.2 by default.
    quiet : bool, optional
        Do not print the table.
    slides : bool, optional
        Figures for slides: 16:9 at 200 dpi, in ``fb.slide_style`` type.

    Returns
    -------
    dict
        The summary (as written to ``summary.json``).
    """
    if not (math.isfinite(step) and step != 0):
        raise InputError(f"step = {step!r}: must be a finite, nonzero distance in m")
    with atomic_output_dir(out_dir) as tmp:
        study = hover_study(vehicle, gains, step)
        summary = hover_summary(study=study)
        p = study.hover.params
        with fb.slide_style() if slides else contextlib.nullcontext():
            for comparison in study.steps.values():
                save_figure(_step_figure(comparison, p), tmp / comparison.axis.filename,
                            dpi=120, slide=slides)  # fmt: skip
            save_figure(_limits_figure(p, study.manoeuvres), tmp / "accel_limits.png",
                        dpi=120, slide=slides)  # fmt: skip
        write_json(tmp / "summary.json", summary)
    if not quiet:
        print(format_summary(summary))
        print(f"\nwrote {', '.join(PRODUCTS)} to {Path(out_dir)}")
    return summary


PRODUCTS = tuple(a.filename for a in STEP_AXES) + ("accel_limits.png", "summary.json")
"""Files :func:`run` writes."""

MAX_STEP = 100.0
"""Largest step the command line accepts [m] (the run time grows with it)."""


def _step_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value == 0 or abs(value) > MAX_STEP:
        raise argparse.ArgumentTypeError(
            f"{text!r}: the step must be a nonzero distance of at most {MAX_STEP:g} m"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``formation-blocks hover``."""
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--step",
        type=_step_arg,
        default=1.0,
        metavar="M",
        help="step size of Figures 5.1-5.3 in m (default 1)",
    )
    parser.add_argument("--quiet", action="store_true", help="do not print the table")


def main(args: argparse.Namespace) -> int:
    """``formation-blocks hover``: run the study with parsed options."""
    run(args.out, step=args.step, quiet=args.quiet)
    return 0
