"""Reference governors compared: ``formation-blocks study governors --out DIR``.

Every governor of :mod:`formation_blocks.blocks.governors` (``thesis``, ``anti_windup``,
``regularized``, ``per_vehicle``, ``mpc``) flies a set of manoeuvres:

``thesis_20s``   the Chapter 5 run (5.5)-(5.10) extended to 20 s, so the turn can finish;
``slow_climb``   the same with the climb accelerations halved (12 m instead of 24 m);
``fast_climb``   ... multiplied by 1.5 (36 m);
``turn_beta``    the turn about the reference y-axis instead of x;
``turn_gamma``   the turn about the vertical axis;
``circle_12``    12 vehicles on a circle, a seeded random spanning tree;
``grid_30``      30 vehicles on a grid, a seeded random spanning tree;
``circle_yaw``   8 vehicles on a circle, the climb with a 180 degree turn about z.

The MPC also flies without preview (``mpc_no_preview``: it tracks the present
command, extrapolated, instead of the trajectory ahead) and with its plan free
to move the axes the command leaves alone (``mpc_free``), and every
manoeuvre is flown without correction (``none``), the row every governor is
measured against: does it lower J against the commanded frame (``J_cmd``) or
the shape error below ``none``, and at what cost in completion time
(``against_no_correction`` in the summary). On ``thesis_20s``, ``circle_yaw``
and ``grid_30`` the uncommanded rotation of every row is checked against
:data:`UNCOMMANDED_MAX` (``stability``): a kind that claims it
(:attr:`~formation_blocks.blocks.governors.GovernorKind.holds_uncommanded`)
either holds it or is listed as refuted, with its number. Every run lasts until
its command ends plus :data:`SETTLING` s (the window, 0.5-20 s here, is in each
row). For each run it reports J_total (5.14) over 0.5-12 s (the thesis's window) and
over the window, J_ref (the lag of xi_contr behind xi^r, weighted as J),
the completion time (the pose; and over six degrees of freedom with no drift,
``completion_time_6dof``), the largest limit violation (bounding-box extremes and
every vehicle), and the CPU time per integration step; for the MPC also the
plan QP's solve time per replan (measured by replaying its sampled step on
the run's own inputs) and its failed solves. The completion goal is checked on
``thesis_20s``. Writes ``summary.json``, ``summary.md``, ``pareto.png``
(formation error against manoeuvre lag), ``thesis_20s_reference.png`` and
``versus_none.png`` (J_cmd and the shape error over no correction's).
The machine's load distorts the times; compare them as ratios within one run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import formation_blocks as fb
from formation_blocks.blocks.governors import GOVERNOR_KINDS
from formation_blocks.blocks.shapes import circle, grid
from formation_blocks.blocks.trajectory import THESIS_TRAJECTORY, PiecewiseConstantTrajectory
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.metrics import (
    HONEST_UNITS,
    J_START,
    MANOEUVRE_UNITS,
    formation_performance,
    reference_lag,
    signal,
    vehicle_limit_violation,
)

from . import InputError, atomic_output_dir, write_json

__all__ = [
    "BASELINE", "GOAL", "MANOEUVRES", "STABILITY_CASES", "UNCOMMANDED_MAX", "VARIANTS",
    "add_arguments", "against_no_correction", "circle_yaw", "claims_stability", "failed_row",
    "main", "manoeuvre", "run", "run_one", "stability",
]  # fmt: skip

SETTLING = 10.0
"""Every manoeuvre runs until its command ends plus this time [s] (its window is reported)."""
DURATION = 20.0
"""The thesis command ends at 10 s: its run lasts 20 s (every manoeuvre here ends at 10 s)."""

VARIANTS = {
    "mpc_no_preview": ("mpc", fb.GovernorSettings(preview=False)),
    "mpc_free": ("mpc", fb.GovernorSettings(hold_uncommanded=False)),
}
"""Rows beside the registered kinds: label -> (kind, settings). The MPC without preview
tracks only the present command, extrapolated (``GovernorSettings.preview``); the MPC
whose plan may move the axes the command leaves alone (``hold_uncommanded=False``)."""
BASELINE = "none"
"""The row flown without correction (c_a = 0), against which every governor is measured."""
STABILITY_CASES = ("thesis_20s", "circle_yaw", "grid_30")
"""The manoeuvres on which the uncommanded rotation of every row is checked."""
UNCOMMANDED_MAX = 0.01
"""Largest rotation about an axis the command never turns that counts as holding it [rad]."""

GOAL = {"time_s": 16.0, "alpha_fraction": 0.99, "z_m": 24.0, "z_tol_m": 0.1,
        "max_violation": 1e-6, "J_total_12s_max": 100.0, "cost_ratio_max": 3.0}  # fmt: skip
"""The goal on the thesis run extended to 20 s."""

MANOEUVRES = (
    "thesis_20s", "slow_climb", "fast_climb", "turn_beta", "turn_gamma", "circle_12", "grid_30",
    "circle_yaw",
)  # fmt: skip
QUICK = ("thesis_20s", "circle_12")
"""The manoeuvres of ``--quick`` (tests, the notebook)."""


def _retimed(
    z_factor: float = 1.0, turn_axis: int = 3, turn_factor: float = 1.0
) -> PiecewiseConstantTrajectory:
    """The thesis trajectory with its climb scaled and its turn about another axis, scaled."""
    segments = []
    for s in THESIS_TRAJECTORY.segments:
        comp, value = s.component, s.value
        if comp == 2:
            value *= z_factor
        if comp == 3:
            comp, value = turn_axis, value * turn_factor
        segments.append((comp, s.t_start, s.t_end, value))
    return PiecewiseConstantTrajectory(segments, duration=DURATION)


def circle_yaw(n: int = 8, radius: float = 4.0) -> dict:
    """Formation arguments of ``n`` vehicles on a circle flying the climb with a 180 deg yaw.

    The thesis climb (5.5)-(5.10) with its turn moved to gamma and doubled; alpha and
    beta are never commanded. A seeded random spanning tree (seed 1), ideal links.

    Parameters
    ----------
    n : int
        Number of vehicles.
    radius : float
        Radius of the circle in the reference x-y plane [m].

    Returns
    -------
    dict
        ``shape``, ``graph`` and ``trajectory`` for :func:`formation_blocks.formation_diagram`.
    """
    graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=1)
    return {"shape": circle(n, radius=radius), "graph": graph,
            "trajectory": _retimed(turn_axis=5, turn_factor=2.0)}  # fmt: skip


def manoeuvre(name: str) -> dict:
    """Formation arguments of one manoeuvre of :data:`MANOEUVRES`."""
    if name == "thesis_20s":
        return {}
    if name == "slow_climb":
        return {"trajectory": _retimed(z_factor=0.5)}
    if name == "fast_climb":
        return {"trajectory": _retimed(z_factor=1.5)}
    if name == "turn_beta":
        return {"trajectory": _retimed(turn_axis=4)}
    if name == "turn_gamma":
        return {"trajectory": _retimed(turn_axis=5)}
    if name == "circle_12":
        graph = fb.CommunicationGraph.erdos_renyi_tree(12, rng=1)
        return {"shape": circle(12), "graph": graph}
    if name == "circle_yaw":  # the climb with a 180 deg yaw: are uncommanded axes held?
        return circle_yaw(8)
    if name == "grid_30":
        graph = fb.CommunicationGraph.erdos_renyi_tree(30, rng=1)
        return {"shape": grid(30), "graph": graph}
    raise InputError(f"unknown manoeuvre {name!r}: choose from {', '.join(MANOEUVRES)}")


def _final_targets(response) -> tuple[float, float]:
    """Commanded final z_c and the commanded turn angle (the largest |angle|)."""
    xi_r = signal(response, "xi_r", 6)[:, -1]
    return float(xi_r[2]), float(np.abs(xi_r[3:6]).max())


def mpc_solve_times(diagram, response) -> dict:
    """Solve time of the MPC's plan QP per replan [ms], by replaying its sampled step.

    The governor's own state depends only on its inputs d_max, d_min (the
    zeta the run recorded), so calling its step function along the run's
    samples reproduces every solve; each replanning call is timed in CPU time.
    """
    block = diagram.block("governor")
    step = symbolic_block(block).step
    zeta = signal(response, "zeta", 6)
    x = np.zeros(block.nstates)
    tick = block.state_labels.index("tick")
    times = []
    for k, t in enumerate(response.time[:-1]):
        solving = x[tick] < 0.5
        start = time.process_time()
        x = np.asarray(step(t, x, zeta[:, k])).ravel()
        if solving:
            times.append(time.process_time() - start)
    times = np.asarray(times) * 1e3
    fails = float(x[block.state_labels.index("failures")])
    return {"mpc_solve_ms_mean": float(times.mean()), "mpc_solve_ms_max": float(times.max()),
            "mpc_solves": len(times), "mpc_failures": int(fails)}  # fmt: skip


def window_end(name: str) -> float:
    """The end of a manoeuvre's run: its command's end plus :data:`SETTLING` [s]."""
    trajectory = manoeuvre(name).get("trajectory", THESIS_TRAJECTORY)
    return max(s.t_end for s in trajectory.segments) + SETTLING


def claims_stability(label: str) -> bool:
    """Whether a row (a kind, a label of :data:`VARIANTS`, or ``none``) claims to hold
    the uncommanded axes (:attr:`~formation_blocks.blocks.governors.GovernorKind.holds_uncommanded`)."""
    if label == BASELINE:
        return False
    kind, settings = VARIANTS.get(label, (label, None))
    return GOVERNOR_KINDS[kind].holds_uncommanded and (
        settings is None or settings.hold_uncommanded
    )


def run_one(kind: str, name: str) -> dict:
    """One governor (a kind, a label of :data:`VARIANTS`, or ``none``) on one manoeuvre."""
    label = kind
    kind, settings = VARIANTS.get(kind, (kind, None))
    if kind == BASELINE:
        diagram = fb.formation_diagram(correction=False, **manoeuvre(name))
    else:
        diagram = fb.formation_diagram(correction=kind, governor=settings, **manoeuvre(name))
    duration = window_end(name)
    timepts = np.linspace(0.0, duration, int(round(duration / 0.01)) + 1)
    fb.simulate(diagram, timepts[:3], initial_state=diagram.info["initial_state"])  # compile
    start = time.process_time()
    run = fb.run_formation(diagram=diagram, duration=duration, warn=False)
    cpu = time.process_time() - start
    r, m, info = run.response, run.metrics, run.diagram.info
    xi_c = signal(r, "xi_c", 6)
    z_end, turn = _final_targets(r)
    after = r.time >= GOAL["time_s"] - 1e-9
    turned = np.abs(xi_c[3:6, after]).max(axis=0) >= GOAL["alpha_fraction"] * turn
    climbed = np.abs(xi_c[2, after] - z_end) <= GOAL["z_tol_m"]
    result = {
        "governor": label,
        "manoeuvre": name,
        "n": info["n"],
        "window_s": [J_START, duration],
        "J_total_12s": formation_performance(r, end=12.0)["J_total"],
        "J_total": m["J_total"],
        "J_ref_12s": reference_lag(r, end=12.0)["J_ref"],
        "J_ref": m["J_ref"],
        "completion_time": m["completion_time"],
        "completion_time_6dof": m["completion_time_6dof"],
        "final_turn_rate_error": m["final_turn_rate_error"],
        "final_pose_error": m["final_pose_error"],
        "max_limit_violation": m["max_limit_violation"],
        "max_limit_violation_box": m["max_limit_violation_box"],
        "max_vehicle_limit_violation": vehicle_limit_violation(
            r, info["vehicle"], info["limits_velocity"]
        )["max"],
        "J_cmd": m["J_cmd"],
        "J_axes": m["J_axes"],
        "shape_error_max": m["shape_error_max"],
        "shape_error_mean": m["shape_error_mean"],
        "uncommanded_rotation_max": m["uncommanded_rotation_max"],
        "uncommanded_rotation_final": m["uncommanded_rotation_final"],
        "max_abs_c_a": float(np.abs(signal(r, "c_a", 6)).max()),
        "turn_and_climb_done_by_16s": bool(turned.all() and climbed.all()),
        "cpu_s": cpu,
        "cpu_ms_per_step": cpu / (len(r.time) - 1) * 1e3,
    }
    if kind == "mpc":
        result.update(mpc_solve_times(diagram, r))
    if name == "thesis_20s":
        result["_response"] = r
    return result


def stability(rows: list[dict]) -> dict:
    """Uncommanded rotation of every row on :data:`STABILITY_CASES`, and its verdict.

    A row holds the uncommanded axes when its largest rotation about an axis the
    command never turns is at most :data:`UNCOMMANDED_MAX` on every case flown, and
    is ``refuted`` (with its largest rotation and the case) otherwise; ``claims``
    says whether its kind claims it (:func:`claims_stability`).
    """
    out = {}
    for r in rows:
        if r["manoeuvre"] not in STABILITY_CASES:
            continue
        entry = out.setdefault(r["governor"], {"claims": claims_stability(r["governor"]),
                                               "cases": {}})  # fmt: skip
        entry["cases"][r["manoeuvre"]] = {"max": r["uncommanded_rotation_max"],
                                          "final": r["uncommanded_rotation_final"]}  # fmt: skip
    for entry in out.values():
        failed = [c for c, v in entry["cases"].items() if np.isnan(v["max"])]
        worst = max(entry["cases"], key=lambda c: np.nan_to_num(entry["cases"][c]["max"], nan=-1))
        entry["worst_case"], entry["worst_rad"] = worst, entry["cases"][worst]["max"]
        entry["holds"] = entry["worst_rad"] <= UNCOMMANDED_MAX and not failed
        entry["verdict"] = "holds" if entry["holds"] else "refuted"
        if failed:  # a run that failed neither holds nor refutes: it is named
            entry["verdict"] = "refuted" if entry["worst_rad"] > UNCOMMANDED_MAX else "failed"
            entry["failed_cases"] = failed
    return out


RATIO_FLOOR = 1e-6
"""Below this [m, m s] the row without correction is exact: a ratio to it means nothing."""


def _ratio(value: float, base: float) -> float | None:
    return None if base < RATIO_FLOOR else value / base


def against_no_correction(rows: list[dict]) -> dict:
    """Every governor against the row without correction, on every manoeuvre.

    Per manoeuvre and row: J against the commanded frame (``J_cmd``), the shape
    error (largest and mean), each as a ratio to ``none``'s, and the completion
    time against ``none``'s (``completion_delay_s``; None when either never
    completes; a ratio is None where ``none``'s value is below :data:`RATIO_FLOOR`,
    e.g. the shape error of a rigid turn); and ``answer``, the rows and manoeuvres where a governor is below
    ``none`` on J_cmd or on the shape error, with the largest violation beside.
    """
    out: dict = {"cases": {}, "lower_J_cmd": [], "lower_shape_error": [],
                 "failed": [[r["manoeuvre"], r["governor"], r["failed"]]
                            for r in rows if "failed" in r]}  # fmt: skip
    for name in dict.fromkeys(r["manoeuvre"] for r in rows):
        here = [r for r in rows if r["manoeuvre"] == name and "failed" not in r]
        base = next((r for r in here if r["governor"] == BASELINE), None)
        if base is None:
            continue
        case = {}
        for r in here:
            if r["governor"] == BASELINE:
                continue
            done, done0 = r["completion_time"], base["completion_time"]
            delay = None if np.isnan(done) or np.isnan(done0) else done - done0
            entry = {
                "J_cmd": r["J_cmd"],
                "J_cmd_ratio": _ratio(r["J_cmd"], base["J_cmd"]),
                "J_ref": r["J_ref"],
                "shape_error_max": r["shape_error_max"],
                "shape_error_max_ratio": _ratio(r["shape_error_max"], base["shape_error_max"]),
                "shape_error_mean_ratio": _ratio(r["shape_error_mean"], base["shape_error_mean"]),
                "completion_time": done,
                "completion_delay_s": delay,
                "max_limit_violation": r["max_limit_violation"],
            }
            case[r["governor"]] = entry
            if entry["J_cmd_ratio"] is not None and entry["J_cmd_ratio"] < 1:
                out["lower_J_cmd"].append([name, r["governor"], entry["J_cmd_ratio"]])
            if entry["shape_error_max_ratio"] is not None and entry["shape_error_max_ratio"] < 1:
                out["lower_shape_error"].append(
                    [name, r["governor"], entry["shape_error_max_ratio"]]
                )
        out["cases"][name] = {
            "none": {k: base[k] for k in ("J_cmd", "shape_error_max", "shape_error_mean",
                                          "completion_time", "max_limit_violation")},
            "governors": case,
        }  # fmt: skip
    return out


def _answer(versus: dict) -> list[str]:
    """The study's answer, in numbers: below no correction on J_cmd, on the shape error."""
    lines = []
    best = {}
    for name, case in versus["cases"].items():
        for label, e in case["governors"].items():
            if e["J_cmd_ratio"] is not None and (
                name not in best or e["J_cmd_ratio"] < best[name][1]
            ):
                best[name] = (label, e["J_cmd_ratio"], e["J_cmd"], case["none"]["J_cmd"])
    lower = versus["lower_J_cmd"]
    if lower:
        lines.append("J against the commanded frame below no correction: " + "; ".join(
            f"{g} on {m} (x{ratio:.3f})" for m, g, ratio in lower) + ".")  # fmt: skip
    else:
        lines.append(
            "No governor lowers J against the commanded frame below no correction, on any "
            "manoeuvre. The lowest per manoeuvre: "
            + "; ".join(
                f"{m}: {g} {j:.1f} against {j0:.1f} m s (x{r:.2f})"
                for m, (g, r, j, j0) in best.items()
            )  # fmt: skip
            + ". Every correction holds the controlled frame behind the commanded one "
            "(J_ref), and J_cmd counts that lag."
        )
    shape = versus["lower_shape_error"]
    cases = versus["cases"]
    for name, label, why in versus["failed"]:
        lines.append(f"{name}: {label} failed, not compared ({why}).")
    for name in cases:
        here = [(g, ratio) for m, g, ratio in shape if m == name]
        none = cases[name]["none"]
        if here:
            lines.append(
                f"{name}: the largest shape error is below no correction's "
                f"({none['shape_error_max']:.3g} m, its vehicles up to "
                f"{none['max_limit_violation']:.3g} m/s^2 outside their limits) for "
                + ", ".join(f"{g} (x{ratio:.2f})" for g, ratio in here)
                + "."
            )
        elif none["shape_error_max"] < RATIO_FLOOR:
            lines.append(f"{name}: without correction the shape is kept exactly "
                         f"({none['shape_error_max']:.1e} m): nothing to lower.")  # fmt: skip
        else:
            lines.append(f"{name}: no governor lowers the largest shape error below no "
                         f"correction's ({none['shape_error_max']:.3g} m).")  # fmt: skip
        done = [(g, e["completion_time"], e["completion_delay_s"])
                for g, e in cases[name]["governors"].items()
                if e["completion_delay_s"] is not None]  # fmt: skip
        t0 = none["completion_time"]
        never = [g for g, e in cases[name]["governors"].items() if np.isnan(e["completion_time"])]
        if done:
            lines.append(
                f"{name}: completion costs "
                + ", ".join(f"{g} +{d:.2f} s ({t:.2f} s)" for g, t, d in done)
                + f" against {t0:.2f} s without correction"
                + (f"; {', '.join(never)} never complete." if never else ".")
            )
        elif not np.isnan(t0):
            lines.append(f"{name}: no governor completes within the window; no correction "
                         f"completes at {t0:.2f} s.")  # fmt: skip
        else:
            lines.append(f"{name}: nothing completes within the window, not even without "
                         "correction.")  # fmt: skip
    return lines


_ROW_NUMBERS = (
    "J_total_12s", "J_total", "J_ref_12s", "J_ref", "completion_time", "completion_time_6dof",
    "final_turn_rate_error", "final_pose_error", "max_limit_violation",
    "max_limit_violation_box", "max_vehicle_limit_violation", "J_cmd", "shape_error_max",
    "shape_error_mean", "uncommanded_rotation_max", "uncommanded_rotation_final", "max_abs_c_a",
    "cpu_s", "cpu_ms_per_step",
)  # fmt: skip


def failed_row(label: str, name: str, error: Exception) -> dict:
    """The row of a run whose simulation failed: its numbers NaN, its error in ``failed``.

    A governor that diverges on one manoeuvre is reported, with the engine's one-line
    reason, and the study goes on with the other rows.

    Parameters
    ----------
    label : str
        The row (a kind, a label of :data:`VARIANTS`, or ``none``).
    name : str
        The manoeuvre.
    error : Exception
        What the run raised (a :class:`formation_blocks.SimulationError`).

    Returns
    -------
    dict
    """
    row = dict.fromkeys(_ROW_NUMBERS, float("nan"))
    row.update(governor=label, manoeuvre=name, n=None, window_s=[J_START, window_end(name)],
               J_axes=[float("nan")] * 3, turn_and_climb_done_by_16s=False,
               failed=str(error).strip().splitlines()[0])  # fmt: skip
    return row


def _goal(rows: list[dict]) -> dict:
    """The goal per governor on thesis_20s."""
    base = next(r for r in rows if r["manoeuvre"] == "thesis_20s" and r["governor"] == "thesis")
    out = {}
    for r in rows:
        if r["manoeuvre"] != "thesis_20s":
            continue
        ratio = r["cpu_s"] / base["cpu_s"]
        checks = {
            "completes_by_16s": r["turn_and_climb_done_by_16s"],
            "within_limits": max(
                r["max_limit_violation"],
                r["max_limit_violation_box"],
                r["max_vehicle_limit_violation"],
            )
            <= GOAL["max_violation"],
            "J_total_12s_at_most_100": r["J_total_12s"] <= GOAL["J_total_12s_max"],
            "cost_within_3x_thesis": ratio <= GOAL["cost_ratio_max"],
        }
        out[r["governor"]] = {**checks, "cost_ratio": ratio, "met": all(checks.values())}
    return out


def pareto_figure(rows: list[dict]):
    """Formation error J_total against manoeuvre lag J_ref, one marker per governor."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    markers = {name: kind.marker for name, kind in GOVERNOR_KINDS.items()} | {
        "mpc_no_preview": "<", "mpc_free": ">", BASELINE: "x",
    }  # fmt: skip
    drawn = [g for g in (*GOVERNOR_KINDS, *VARIANTS, BASELINE)
             if any(r["governor"] == g for r in rows)]  # fmt: skip
    for r in rows:
        if r["manoeuvre"] == "thesis_20s":
            none = r["governor"] == BASELINE
            ax1.scatter(r["J_ref"], r["J_total"], marker=markers.get(r["governor"], "o"), s=60,
                        label="no correction" if none else r["governor"],
                        color="k" if none else None)  # fmt: skip
    ax1.set_xlabel(r"manoeuvre lag $J_{ref}$ [m s]")
    ax1.set_ylabel(r"formation error $J_{total}$ (5.14) [m s]")
    ax1.set_title("thesis run extended to 20 s (0.5-20 s)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    names = sorted({r["manoeuvre"] for r in rows}, key=MANOEUVRES.index)
    colors = {m: f"C{k}" for k, m in enumerate(names)}
    for r in rows:
        if r["governor"] == BASELINE:  # J_ref 0: the ratios are of the governors
            continue
        ref = next(
            q for q in rows if q["manoeuvre"] == r["manoeuvre"] and q["governor"] == "thesis"
        )
        ax2.scatter(r["J_ref"] / max(ref["J_ref"], 1e-9), r["J_total"] / ref["J_total"],
                    marker=markers.get(r["governor"], "o"), color=colors[r["manoeuvre"]],
                    s=40)  # fmt: skip
    handles = [ax2.scatter([], [], marker=markers.get(g, "o"), color="gray", label=g)
               for g in drawn if g != BASELINE]  # fmt: skip
    handles += [ax2.scatter([], [], marker="s", color=colors[m], label=m) for m in names]
    ax2.legend(handles=handles, fontsize=7, ncol=2)
    ax2.set_xlabel(r"$J_{ref}$ / $J_{ref}$ of the thesis controller [-]")
    ax2.set_ylabel(r"$J_{total}$ / $J_{total}$ of the thesis controller [-]")
    ax2.set_title("every manoeuvre, relative to the thesis controller")
    ax2.grid(alpha=0.3)
    fig.suptitle(
        "Reference governors: formation error against manoeuvre lag (lower left is better)"
    )
    return fig


def versus_figure(versus: dict):
    """J against the commanded frame and the largest shape error, each over no correction's."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.6), layout="constrained")
    axes = fig.subplots(1, 2)
    cases = list(versus["cases"])
    labels = list(dict.fromkeys(g for c in cases for g in versus["cases"][c]["governors"]))
    width = 0.8 / max(len(labels), 1)
    x = np.arange(len(cases))
    panels = (("J_cmd_ratio", r"$J_{cmd}$ / $J_{cmd}$ without correction [-]",
               "vehicles against the commanded frame"),
              ("shape_error_max_ratio", "largest shape error / without correction [-]",
               "shape after the best rigid fit"))  # fmt: skip
    for ax, (key, ylabel, title) in zip(axes, panels, strict=True):
        for k, g in enumerate(labels):
            values = [versus["cases"][c]["governors"].get(g, {}).get(key) for c in cases]
            values = [np.nan if v is None else v for v in values]  # not run, or no ratio
            ax.bar(x + (k - (len(labels) - 1) / 2) * width, values, width, label=g)
        ax.axhline(1.0, color="k", lw=1.2, ls="--", label="no correction (= 1)")
        ax.set_xticks(x, cases, rotation=20, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.set_title(title + " (below 1: better than no correction)", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle("Every governor against no correction, per manoeuvre (0.5 s to the window's end)")
    return fig


def reference_figure(rows: list[dict]):
    """z_c and alpha_contr of every governor on thesis_20s, against xi^r."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    first = True
    for r in rows:
        if "_response" not in r:
            continue
        resp = r["_response"]
        if first:
            ax1.plot(resp.time, signal(resp, "xi_r[2]"), "k--", label=r"commanded $z_c^r$")
            ax2.plot(resp.time, signal(resp, "xi_r[3]"), "k--", label=r"commanded $\alpha^r$")
            first = False
        ax1.plot(resp.time, signal(resp, "xi_c[2]"), label=r["governor"])
        ax2.plot(resp.time, signal(resp, "xi_c[3]"), label=r["governor"])
    for ax in (ax1, ax2):
        ax.axvline(GOAL["time_s"], color="gray", lw=0.8, ls=":")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax1.set_ylabel(r"$z_c$ of $\xi_{contr}$ [m]")
    ax2.set_ylabel(r"$\alpha$ of $\xi_{contr}$ [rad]")
    ax1.set_title("climb")
    ax2.set_title("turn (goal: done by 16 s, dotted)")
    fig.suptitle("Controlled reference of each governor, thesis run extended to 20 s")
    return fig


def _md(summary: dict) -> str:
    def g(v):
        if v is None:
            return "n/a"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, int):
            return str(v)
        if np.isnan(v):
            return "never"
        return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"

    def x(ratio):
        return "--" if ratio is None else f"x{ratio:.2f}"

    lines = ["# Reference governors", "", summary["note"], ""]
    lines += ["## Goal on the thesis run extended to 20 s", "",
              "| governor | completes by 16 s | within limits | J_total 0.5-12 s <= 100 | "
              "cost <= 3x thesis (ratio) | goal met |", "|---|---|---|---|---|---|"]  # fmt: skip
    for kind, c in summary["goal"].items():
        lines.append(f"| {kind} | {g(c['completes_by_16s'])} | {g(c['within_limits'])} | "
                     f"{g(c['J_total_12s_at_most_100'])} | {g(c['cost_within_3x_thesis'])} "
                     f"({g(c['cost_ratio'])}) | **{g(c['met'])}** |")  # fmt: skip
    lines += ["", "## Against no correction", ""]
    lines += [f"- {line}" for line in summary["answer"]]
    lines += ["", "| manoeuvre | governor | J_cmd [m s] (x none) | J_ref [m s] | "
              "shape error max [m] (x none) | shape error mean (x none) | completion [s] "
              "(+ s over none) | vehicles over own limits [m/s^2] |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, case in summary["against_no_correction"]["cases"].items():
        n0 = case["none"]
        lines.append(f"| {name} | **none** | {g(n0['J_cmd'])} | 0 | {g(n0['shape_error_max'])} "
                     f"| 1 | {g(n0['completion_time'])} | {g(n0['max_limit_violation'])} |")  # fmt: skip
        for label, e in case["governors"].items():
            delay = "" if e["completion_delay_s"] is None else f" (+{e['completion_delay_s']:.2f})"
            lines.append(
                f"| {name} | {label} | {g(e['J_cmd'])} ({x(e['J_cmd_ratio'])}) | "
                f"{g(e['J_ref'])} | {g(e['shape_error_max'])} "
                f"({x(e['shape_error_max_ratio'])}) | {x(e['shape_error_mean_ratio'])} | "
                f"{g(e['completion_time'])}{delay} | {g(e['max_limit_violation'])} |"
            )
    cases = [c for c in STABILITY_CASES if any(c in e["cases"] for e in summary["stability"]
                                                   .values())]  # fmt: skip
    lines += ["", f"## Uncommanded axes (claim: at most {UNCOMMANDED_MAX:g} rad)", "",
              "Largest / final rotation about an axis the command never turns [rad].", "",
              "| governor | claims it | " + " | ".join(cases) + " | verdict |",
              "|---|---|" + "---|" * len(cases) + "---|"]  # fmt: skip
    for label, e in summary["stability"].items():
        cells = []
        for c in cases:
            v = e["cases"].get(c)
            cells.append("--" if v is None else f"{g(v['max'])} / {g(v['final'])}")
        verdict = e["verdict"]
        if not e["holds"]:
            verdict += f" ({g(e['worst_rad'])} rad on {e['worst_case']})"
        lines.append(
            f"| {label} | {g(e['claims'])} | " + " | ".join(cells) + f" | **{verdict}** |"
        )
    failed = [r for r in summary["runs"] if "failed" in r]
    if failed:
        lines += ["", "## Runs that failed", ""]
        lines += [f"- {r['manoeuvre']}, {r['governor']}: {r['failed']}" for r in failed]
    lines += ["", "## Every run", "",
              "| manoeuvre | governor | n | window [s] | J_total 0.5-12 s [m s] | "
              "J_total, window [m s] | "
              "J_ref [m s] | J_cmd [m s] | shape error max [m] | completion [s] | "
              "completion, 6 DOF and no drift [s] | "
              "max violation box / vehicles [m/s^2] | uncommanded rotation max / final [rad] | "
              "CPU per step [ms] | MPC solve mean / max [ms], failures |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in (r for r in summary["runs"] if "failed" not in r):
        mpc = ""
        if "mpc_solve_ms_mean" in r:
            mpc = f"{g(r['mpc_solve_ms_mean'])} / {g(r['mpc_solve_ms_max'])}, {r['mpc_failures']}"
        lines.append(
            f"| {r['manoeuvre']} | {r['governor']} | {r['n']} | "
            f"{r['window_s'][0]:g}-{r['window_s'][1]:g} | {g(r['J_total_12s'])} | "
            f"{g(r['J_total'])} | {g(r['J_ref'])} | {g(r['J_cmd'])} | "
            f"{g(r['shape_error_max'])} | {g(r['completion_time'])} | "
            f"{g(r['completion_time_6dof'])} | "
            f"{g(r['max_limit_violation_box'])} / {g(r['max_limit_violation'])} | "
            f"{g(r['uncommanded_rotation_max'])} / {g(r['uncommanded_rotation_final'])} | "
            f"{g(r['cpu_ms_per_step'])} | {mpc} |"
        )
    lines += ["", "Figures: `pareto.png`, `thesis_20s_reference.png`, `versus_none.png`.", ""]
    return "\n".join(lines)


def run(out_dir, manoeuvres=MANOEUVRES, governors=None, quiet: bool = False) -> dict:
    """Every governor on every manoeuvre; writes the products into ``out_dir``.

    ``governors`` defaults to every registered kind (``GOVERNOR_KINDS``), those
    registered after import included.
    """
    governors = tuple(GOVERNOR_KINDS) if governors is None else tuple(governors)
    if "thesis_20s" not in manoeuvres or "thesis" not in governors:
        raise InputError("the study needs the thesis_20s manoeuvre and the thesis governor")
    from .figures import save_figure

    products = ("summary.json", "summary.md", "pareto.png", "thesis_20s_reference.png",
                "versus_none.png")  # fmt: skip
    with atomic_output_dir(out_dir, products=products) as tmp:  # checked before the runs
        rows = []
        labels = governors + tuple(v for v, (k, _) in VARIANTS.items() if k in governors)
        labels += (BASELINE,)
        for name in manoeuvres:
            for kind in labels:
                try:
                    rows.append(run_one(kind, name))
                except fb.SimulationError as exc:  # reported in its row, the others go on
                    rows.append(failed_row(kind, name, exc))
                if not quiet and "failed" in rows[-1]:
                    print(f"{name:11s} {kind:12s} failed: {rows[-1]['failed']}", flush=True)
                elif not quiet:
                    r = rows[-1]
                    print(f"{name:11s} {kind:12s} J_total(12 s) {r['J_total_12s']:8.2f}  "
                          f"J_ref {r['J_ref']:8.2f}  done {r['completion_time']:6.2f} s  "
                          f"violation {r['max_vehicle_limit_violation']:.1e}", flush=True)  # fmt: skip
        versus = against_no_correction(rows)
        summary = {
            "note": "CPU times measured on a shared, loaded machine: compare them as ratios.",
            "duration_s": DURATION,
            "goal_definition": GOAL,
            "goal": _goal(rows),
            "uncommanded_max_rad": UNCOMMANDED_MAX,
            "stability": stability(rows),
            "against_no_correction": versus,
            "answer": _answer(versus),
            "runs": [{k: v for k, v in r.items() if k != "_response"} for r in rows],
            "units": {
                "J_total_12s": "m s",
                "J_total": "m s",
                "J_ref_12s": "m s",
                "max_vehicle_limit_violation": "m/s^2 (every vehicle's desired offset, "
                "the run's own limits convention)",
                **HONEST_UNITS,
                "cpu_ms_per_step": "ms of CPU per 10 ms output step",
                "mpc_solve_ms_mean": "ms of CPU per plan QP (data + solve)",
                **MANOEUVRE_UNITS,
            },  # fmt: skip
        }
        save_figure(pareto_figure(rows), Path(tmp) / "pareto.png")
        save_figure(reference_figure(rows), Path(tmp) / "thesis_20s_reference.png")
        save_figure(versus_figure(versus), Path(tmp) / "versus_none.png")
        (Path(tmp) / "summary.md").write_text(_md(summary))
        write_json(Path(tmp) / "summary.json", summary)
    return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--quick", action="store_true",
                        help=f"only the manoeuvres {', '.join(QUICK)}")  # fmt: skip
    parser.add_argument("--manoeuvres", default=None,
                        help="comma-separated subset of " + ", ".join(MANOEUVRES))  # fmt: skip


def main(args: argparse.Namespace) -> int:
    names = QUICK if args.quick else MANOEUVRES
    if args.manoeuvres:
        names = tuple(s.strip() for s in args.manoeuvres.split(",") if s.strip())
        unknown = [s for s in names if s not in MANOEUVRES]
        if unknown:
            raise InputError(
                f"--manoeuvres: unknown {unknown}; choose from {', '.join(MANOEUVRES)}"
            )
    summary = run(args.out, names)
    for kind, c in summary["goal"].items():
        print(f"goal {kind:14s} {'MET' if c['met'] else 'not met'}  (cost x{c['cost_ratio']:.2f})")
    for kind, e in summary["stability"].items():
        print(
            f"uncommanded {kind:14s} {e['verdict']}: {e['worst_rad']:.3g} rad on {e['worst_case']}"
        )
    for line in summary["answer"]:
        print(line)
    return 0


if __name__ == "__main__":  # pragma: no cover
    cli = argparse.ArgumentParser()
    add_arguments(cli)
    raise SystemExit(main(cli.parse_args()))
