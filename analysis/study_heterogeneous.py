"""Heterogeneous fleets: ``formation-blocks study heterogeneous --out DIR``.

The thesis assumes one vehicle type with one set of limits. Here fleets mix
masses, thrust and tilt limits, and vehicle types (quadrotors beside ground
robots, :mod:`formation_blocks.blocks.ground_robot`), and each is flown by

``none``            no correction (c_a = 0);
``thesis_nominal``  the thesis QP with the nominal limits of Table 5.2, as if
                    every vehicle were the nominal one (``fleet_limits=False``);
``thesis_own``      the thesis QP with the weakest vehicle's corridor (each
                    vehicle's own limit constants, ``fleet_limits=True``);
``mpc``             the receding-horizon governor, its plan at the weakest
                    corridor, its inner QP with a row per vehicle at its own limits.

Every vehicle is held to its own limits in the measures: ``max_limit_violation``
(quadrotors, [m/s^2]), ``max_speed_violation`` and ``max_turn_rate_violation``
(ground robots, [m/s], [rad/s]); the shape error (best rigid fit) and the
completion time of the manoeuvre. Each run lasts until the command ends plus
:data:`SETTLING` s, and the window is reported. Writes ``summary.json``,
``summary.md`` and ``heterogeneous.png``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import formation_blocks as fb
from formation_blocks.blocks.trajectory import THESIS_TRAJECTORY, PiecewiseConstantTrajectory
from formation_blocks.metrics import HONEST_UNITS, J_START, MANOEUVRE_UNITS

from . import InputError, atomic_output_dir, write_json

__all__ = ["FLEETS", "CONTROLLERS", "SETTLING", "add_arguments", "main", "fleet", "run", "run_one"]

SETTLING = 10.0
"""Time after the end of the command that every run also flies [s]."""

PLANAR = PiecewiseConstantTrajectory(
    [("x", 0.0, 2.0, 0.5), ("gamma", 4.0, 5.0, math.pi / 4), ("gamma", 5.0, 6.0, -math.pi / 4)],
    duration=12.0,
)
"""A manoeuvre on a plane: 1 m/s forward, then a turn by pi/4 about z (a robot at 1.2 m
from the centre needs 1.9 m/s at the turn's peak rate)."""

FLEETS = ("masses", "thrust_tilt", "mixed_types")
"""The fleets, all six vehicles on the thesis line (5.1)-(5.2)."""

CONTROLLERS = ("none", "thesis_nominal", "thesis_own", "mpc")
"""How each fleet is flown (see the module docstring)."""


def fleet(name: str) -> dict:
    """Formation arguments of one fleet of :data:`FLEETS`."""
    if name == "masses":  # two heavier vehicles: 0.64 and 0.85 m/s^2 of climb left, not 1.8
        return {"vehicle_params": {3: {"m": 0.5}, 5: {"m": 0.49}}}
    if name == "thrust_tilt":  # a weaker motor set and a tighter tilt limit
        return {"vehicle_params": {2: {"ft_max": 4.9}, 4: {"theta_max": 0.03, "phi_max": 0.03}}}
    if name == "mixed_types":  # two ground robots and a heavy quadrotor, on a planar manoeuvre
        return {
            "trajectory": PLANAR,
            "vehicle_types": {2: "ground_robot", 5: "ground_robot"},
            "vehicle_params": {3: {"m": 0.5}, 5: {"v_max": 1.2}},
        }
    raise InputError(f"unknown fleet {name!r}: choose from {', '.join(FLEETS)}")


def _controller(name: str) -> dict:
    return {
        "none": {"correction": False},
        "thesis_nominal": {"fleet_limits": False},
        "thesis_own": {"fleet_limits": True},
        "mpc": {"correction": "mpc", "fleet_limits": True},
    }[name]


def _command_end(trajectory) -> float:
    """The end of the commanded accelerations [s]."""
    return max(s.t_end for s in trajectory.segments)


def run_one(fleet_name: str, controller: str) -> dict:
    """One fleet flown by one controller: the study's row."""
    kwargs = fleet(fleet_name)
    trajectory = kwargs.get("trajectory", THESIS_TRAJECTORY)
    duration = _command_end(trajectory) + SETTLING
    run = fb.run_formation(duration=duration, warn=False, **kwargs, **_controller(controller))
    m = run.metrics
    types = run.diagram.info["vehicle_types"]
    return {
        "fleet": fleet_name,
        "controller": controller,
        "vehicle_types": list(types),
        "vehicle_params": {str(i): v for i, v in run.diagram.info["vehicle_params"].items()},
        "window_s": [J_START, duration],
        "command_end_s": _command_end(trajectory),
        "shape_error_max": m["shape_error_max"],
        "shape_error_mean": m["shape_error_mean"],
        "shape_error_final": m["shape_error_final"],
        "max_limit_violation": m["max_limit_violation"],
        "max_limit_violation_box": m["max_limit_violation_box"],
        "max_speed_violation": m.get("max_speed_violation"),
        "max_turn_rate_violation": m.get("max_turn_rate_violation"),
        "completion_time": m["completion_time"],
        "J_total": m["J_total"],
        "J_cmd": m["J_cmd"],
        "J_ref": m["J_ref"],
        "uncommanded_rotation_max": m["uncommanded_rotation_max"],
        "qp_infeasible_steps": m["qp_infeasible_steps"],
    }


def figure(rows: list[dict]):
    """Shape error, vehicle-level violation and completion, per fleet and controller."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    fleets = [f for f in FLEETS if any(r["fleet"] == f for r in rows)]
    controllers = [c for c in CONTROLLERS if any(r["controller"] == c for r in rows)]
    width = 0.8 / len(controllers)
    x = np.arange(len(fleets))
    panels = (
        ("shape_error_max", "largest shape error [m]", "shape error after best rigid fit"),
        ("violation", "largest violation (own limits)", "vehicle-level limit violation"),
        ("completion_time", "completion time [s]", "manoeuvre completed (no bar: not in the run)"),
    )
    for ax, (key, ylabel, title) in zip(axes, panels, strict=True):
        for k, c in enumerate(controllers):
            values = []
            for f in fleets:
                r = next((q for q in rows if q["fleet"] == f and q["controller"] == c), None)
                if r is None:
                    values.append(np.nan)
                elif key == "violation":
                    values.append(max(r["max_limit_violation"], r["max_speed_violation"] or 0.0))
                else:
                    value = r[key]
                    values.append(np.nan if value is None else value)
            where = x + (k - (len(controllers) - 1) / 2) * width
            ax.bar(where, values, width, label=c)
            for xk, value in zip(where, values, strict=True):
                if key == "violation" and value < 1e-9:  # held: say so, a bar of 0 is invisible
                    ax.text(xk, 1.2e-4, "0", ha="center", fontsize=7)
        ax.set_xticks(x, fleets)
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[1].set_yscale("symlog", linthresh=1e-3)
    axes[1].text(0.02, 0.98, "quadrotors m/s$^2$; ground robots m/s (speed)",
                 transform=axes[1].transAxes, va="top", fontsize=7)  # fmt: skip
    axes[0].legend(fontsize=8)
    fig.suptitle("Heterogeneous fleets: the thesis QP at nominal vs own limits, and the MPC")
    return fig


def _md(summary: dict) -> str:
    def g(v):
        if v is None:
            return "n/a"
        if isinstance(v, float) and math.isnan(v):
            return "not completed"
        return f"{v:.3g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"

    lines = ["# Heterogeneous fleets", "", summary["note"], ""]
    lines += ["| fleet | controller | window [s] | shape error max / final [m] | "
              "violation quadrotors [m/s^2] | robots speed [m/s] / turn [rad/s] | "
              "completion [s] | J_cmd [m s] | uncommanded rotation [rad] |",
              "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in summary["runs"]:
        robots = "--"
        if r["max_speed_violation"] is not None:
            robots = f"{g(r['max_speed_violation'])} / {g(r['max_turn_rate_violation'])}"
        lines.append(
            f"| {r['fleet']} | {r['controller']} | {r['window_s'][0]:g}-{r['window_s'][1]:g} | "
            f"{g(r['shape_error_max'])} / {g(r['shape_error_final'])} | "
            f"{g(r['max_limit_violation'])} | {robots} | {g(r['completion_time'])} | "
            f"{g(r['J_cmd'])} | {g(r['uncommanded_rotation_max'])} |"
        )
    lines += ["", "Figure: `heterogeneous.png`.", ""]
    return "\n".join(lines)


def run(out_dir, fleets=FLEETS, controllers=CONTROLLERS, quiet: bool = False) -> dict:
    """Every controller on every fleet; writes the products into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output folder (written atomically).
    fleets, controllers : sequence of str
        Subsets of :data:`FLEETS` and :data:`CONTROLLERS`.
    quiet : bool
        No progress lines.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    for names, known, what in ((fleets, FLEETS, "fleet"), (controllers, CONTROLLERS,
                                                             "controller")):  # fmt: skip
        unknown = [n for n in names if n not in known]
        if unknown:
            raise InputError(f"unknown {what} {unknown}: choose from {', '.join(known)}")
    from .figures import save_figure

    products = ("summary.json", "summary.md", "heterogeneous.png")
    with atomic_output_dir(out_dir, products=products) as tmp:
        rows = []
        for f in fleets:
            for c in controllers:
                rows.append(run_one(f, c))
                if not quiet:
                    r = rows[-1]
                    print(f"{f:12s} {c:15s} shape {r['shape_error_max']:.3f} m  violation "
                          f"{r['max_limit_violation']:.2e}  done {r['completion_time']}",
                          flush=True)  # fmt: skip
        summary = {
            "note": (
                "Each vehicle is held to its own limits. Windows: 0.5 s to the end of the "
                f"command plus {SETTLING:g} s. Ground robots' limits are speed and turn rate; "
                "the corrections' corridor (3.61)-(3.66) is the quadrotors'."
            ),
            "settling_s": SETTLING,
            "runs": rows,
            "units": {**HONEST_UNITS, **MANOEUVRE_UNITS, "window_s": "s (start, end)"},
        }
        save_figure(figure(rows), Path(tmp) / "heterogeneous.png")
        (Path(tmp) / "summary.md").write_text(_md(summary))
        write_json(Path(tmp) / "summary.json", summary)
    return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--fleets", default=None,
                        help="comma-separated subset of " + ", ".join(FLEETS))  # fmt: skip


def main(args: argparse.Namespace) -> int:
    names = FLEETS
    if args.fleets:
        names = tuple(s.strip() for s in args.fleets.split(",") if s.strip())
    run(args.out, names)
    return 0


if __name__ == "__main__":  # pragma: no cover
    cli = argparse.ArgumentParser()
    add_arguments(cli)
    raise SystemExit(main(cli.parse_args()))
