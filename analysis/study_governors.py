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
command, extrapolated, instead of the trajectory ahead). Every run lasts until
its command ends plus :data:`SETTLING` s (the window, 0.5-20 s here, is in each
row). For each run it reports J_total (5.14) over 0.5-12 s (the thesis's window) and
over the window, J_ref (the lag of xi_contr behind xi^r, weighted as J),
the completion time (the pose; and over six degrees of freedom with no drift,
``completion_time_6dof``), the largest limit violation (bounding-box extremes and
every vehicle), and the CPU time per integration step; for the MPC also the
plan QP's solve time per replan (measured by replaying its sampled step on
the run's own inputs) and its failed solves. The completion goal is checked on
``thesis_20s``. Writes ``summary.json``, ``summary.md``, ``pareto.png``
(formation error against manoeuvre lag) and ``thesis_20s_reference.png``.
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

__all__ = ["MANOEUVRES", "GOAL", "add_arguments", "main", "manoeuvre", "run", "run_one"]

SETTLING = 10.0
"""Every manoeuvre runs until its command ends plus this time [s] (its window is reported)."""
DURATION = 20.0
"""The thesis command ends at 10 s: its run lasts 20 s (every manoeuvre here ends at 10 s)."""

VARIANTS = {"mpc_no_preview": ("mpc", fb.GovernorSettings(preview=False))}
"""Rows beside the registered kinds: label -> (kind, settings). The MPC without preview
tracks only the present command, extrapolated (``GovernorSettings.preview``)."""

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
        graph = fb.CommunicationGraph.erdos_renyi_tree(8, rng=1)
        return {"shape": circle(8, radius=4.0), "graph": graph,
                "trajectory": _retimed(turn_axis=5, turn_factor=2.0)}  # fmt: skip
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


def run_one(kind: str, name: str) -> dict:
    """One governor (a kind, or a label of :data:`VARIANTS`) on one manoeuvre: its metrics."""
    label = kind
    kind, settings = VARIANTS.get(kind, (kind, None))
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
        "mpc_no_preview": "^"
    }
    drawn = [g for g in (*GOVERNOR_KINDS, *VARIANTS) if any(r["governor"] == g for r in rows)]
    for r in rows:
        if r["manoeuvre"] == "thesis_20s":
            ax1.scatter(r["J_ref"], r["J_total"], marker=markers[r["governor"]], s=60,
                        label=r["governor"])  # fmt: skip
    none = fb.run_formation(correction=False, duration=window_end("thesis_20s"), warn=False)
    none = none.metrics
    ax1.scatter(none["J_ref"], none["J_total"], marker="x", color="k", s=60, label="no correction")
    ax1.set_xlabel(r"manoeuvre lag $J_{ref}$ [m s]")
    ax1.set_ylabel(r"formation error $J_{total}$ (5.14) [m s]")
    ax1.set_title("thesis run extended to 20 s (0.5-20 s)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    names = sorted({r["manoeuvre"] for r in rows}, key=MANOEUVRES.index)
    colors = {m: f"C{k}" for k, m in enumerate(names)}
    for r in rows:
        ref = next(
            q for q in rows if q["manoeuvre"] == r["manoeuvre"] and q["governor"] == "thesis"
        )
        ax2.scatter(r["J_ref"] / max(ref["J_ref"], 1e-9), r["J_total"] / ref["J_total"],
                    marker=markers[r["governor"]], color=colors[r["manoeuvre"]], s=40)  # fmt: skip
    handles = [ax2.scatter([], [], marker=markers[g], color="gray", label=g) for g in drawn]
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
        return f"{v:.3g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"

    lines = ["# Reference governors", "", summary["note"], ""]
    lines += ["## Goal on the thesis run extended to 20 s", "",
              "| governor | completes by 16 s | within limits | J_total 0.5-12 s <= 100 | "
              "cost <= 3x thesis (ratio) | goal met |", "|---|---|---|---|---|---|"]  # fmt: skip
    for kind, c in summary["goal"].items():
        lines.append(f"| {kind} | {g(c['completes_by_16s'])} | {g(c['within_limits'])} | "
                     f"{g(c['J_total_12s_at_most_100'])} | {g(c['cost_within_3x_thesis'])} "
                     f"({g(c['cost_ratio'])}) | **{g(c['met'])}** |")  # fmt: skip
    lines += ["", "## Every run", "",
              "| manoeuvre | governor | n | window [s] | J_total 0.5-12 s [m s] | "
              "J_total, window [m s] | "
              "J_ref [m s] | J_cmd [m s] | shape error max [m] | completion [s] | "
              "completion, 6 DOF and no drift [s] | "
              "max violation box / vehicles [m/s^2] | "
              "CPU per step [ms] | MPC solve mean / max [ms], failures |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in summary["runs"]:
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
            f"{g(r['cpu_ms_per_step'])} | {mpc} |"
        )
    lines += ["", "Figures: `pareto.png`, `thesis_20s_reference.png`.", ""]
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

    products = ("summary.json", "summary.md", "pareto.png", "thesis_20s_reference.png")
    with atomic_output_dir(out_dir, products=products) as tmp:  # checked before the runs
        rows = []
        labels = governors + tuple(v for v, (k, _) in VARIANTS.items() if k in governors)
        for name in manoeuvres:
            for kind in labels:
                rows.append(run_one(kind, name))
                if not quiet:
                    r = rows[-1]
                    print(f"{name:11s} {kind:12s} J_total(12 s) {r['J_total_12s']:8.2f}  "
                          f"J_ref {r['J_ref']:8.2f}  done {r['completion_time']:6.2f} s  "
                          f"violation {r['max_vehicle_limit_violation']:.1e}", flush=True)  # fmt: skip
        summary = {
            "note": "CPU times measured on a shared, loaded machine: compare them as ratios.",
            "duration_s": DURATION,
            "goal_definition": GOAL,
            "goal": _goal(rows),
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
        print(f"goal {kind:12s} {'MET' if c['met'] else 'not met'}  (cost x{c['cost_ratio']:.2f})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    cli = argparse.ArgumentParser()
    add_arguments(cli)
    raise SystemExit(main(cli.parse_args()))
