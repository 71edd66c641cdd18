"""``formation-blocks study feedback --out DIR``: when does formation feedback help?

The thesis concludes from one run that the reference correction (formation
feedback, Section 4.4) "substantially improves formation keeping accuracy".
This study flies the same framework over 1080 conditions, each once with and
once without the correction (paired: everything else equal):

- manoeuvre aggressiveness: the thesis accelerations (5.5)-(5.10) scaled by
  0.25, 0.5, 0.75, 1, 1.5, 2 (``trajectory.scale``);
- formation size n = 3, 6, 12, 20, 30 and shape line / circle / grid;
- tilt limit theta_max = phi_max = 0.05 (Table 5.2), 0.1, 0.2 rad;
- the limits convention of ERRATA C6: limits at each extreme point's velocity
  ("point", the default) or at zero velocity ("zero", Table 5.1's constants).

Ideal links (the graph then has no effect, so one seeded random spanning tree
serves every n), 12 s, Table 5.2/5.3 gains.

It reports the share of conditions in which the correction lowers J_total and
by how much, and how far the controlled reference xi_c lags the commanded
xi^r at the end: J_total measures tracking of xi_c, so the correction can
"win" by not flying the manoeuvre.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from . import InputError
from .sweep import SAME_TOL

__all__ = ["SPEC", "QUICK_SPEC", "add_arguments", "main", "run", "findings"]

SPEC = {
    "name": "feedback",
    "description": "when does formation feedback help? 1080 conditions, paired with/without "
    "correction",
    "base": {
        "run": {"name": "feedback", "duration": 12.0},
        "graph": {"kind": "erdos_renyi", "seed": 0},
        "links": {"mode": "ideal"},
        "trajectory": {"preset": "thesis"},
    },
    "trace_step": 0.1,
    "grid": {
        "correction.limits_velocity": ["point", "zero"],
        "trajectory.scale": [0.25, 0.5, 0.75, 1.0, 1.5, 2.0],
        "formation.n": [3, 6, 12, 20, 30],
        "formation.shape": ["line", "circle", "grid"],
        "vehicle.theta_max,vehicle.phi_max": [0.05, 0.1, 0.2],
        "correction.enabled": [True, False],
    },
}
"""The sweep (the form of a sweep file, see :mod:`formation_blocks.sweeps.runner`)."""

QUICK_SPEC = {
    **SPEC,
    "name": "feedback-quick",
    "description": "the feedback study on a small grid, 4 s (smoke test)",
    "base": {**SPEC["base"], "run": {"name": "feedback", "duration": 4.0}},
    "grid": {
        "correction.limits_velocity": ["point", "zero"],
        "trajectory.scale": [0.5, 1.0],
        "formation.n": [3, 6],
        "correction.enabled": [True, False],
    },
}

X_CLIP = 2.0
"""The lag figure draws a turn not flown beyond 200 % (a spinning xi_c) at 200 %."""
TURN_TOL = 0.01
"""The turn counts as flown when the final alpha lag is at most 1 % of the commanded turn."""
POSITION_TOL = 0.1
"""... and the final position lag |r^r - r_c| at most 0.1 m (the completion tolerance)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .sweep import add_sweep_options

    parser.add_argument("--out", required=True, help="output folder (results.zarr, figures)")
    add_sweep_options(parser)
    parser.add_argument(
        "--quick", action="store_true", help="a 16-run, 4 s version (smoke test, not the study)"
    )


def main(args: argparse.Namespace) -> int:
    result = run(args.out, args=args, quick=args.quick)
    f = result["findings"]
    print(
        f"{f['conditions']} paired conditions: the correction lowers J_total in "
        f"{f['lower_share'] * 100:.1f} % (median ratio {f['ratio_median']:.3g}); "
        f"it completes the manoeuvre in {f['with_completes_share'] * 100:.1f} % of its wins. "
        f"Summary: {Path(args.out) / 'summary.md'}"
    )
    return 0


def run(out_dir, args: argparse.Namespace | None = None, quick: bool = False, **kw) -> dict:
    """Run the study into ``out_dir``: store, figures, ``summary.md`` with the findings."""
    from formation_blocks.analysis import write_json

    from .sweep import paired_table, run_sweep

    spec = QUICK_SPEC if quick else SPEC
    result = {}

    def study(ds, table, folder: Path) -> str:  # written with the figures, all or nothing
        pairs = paired_table(table, json.loads(ds.attrs["axes"]))
        if pairs is None or not len(pairs):
            raise InputError("the sweep has no paired runs yet (all failed?)")
        result.update(findings(pairs))
        figure = lag_figure(pairs, folder / "figures")
        write_json(folder / "findings.json", result)
        return format_findings(result, figure)

    ds = run_sweep(spec, out_dir, args=args, extra=study, **kw)
    return {"findings": result, "dataset": ds}


def _flags(pairs):
    """Did the controlled reference fly the commanded manoeuvre, with and without correction?"""
    turn = np.abs(pairs["trajectory.scale"].astype(float)) * np.pi / 2  # (5.8): pi/2 at scale 1
    out = {}
    for side in ("on", "off"):
        lag_alpha = pairs[f"lag_alpha_{side}"].astype(float)
        lag_pos = pairs[f"lag_position_{side}"].astype(float)
        out[side] = (lag_alpha <= TURN_TOL * turn) & (lag_pos <= POSITION_TOL)
        out[f"alpha_share_{side}"] = lag_alpha / turn
    return out


def findings(pairs) -> dict:
    """The study's numbers from the paired table (see :func:`format_findings`)."""
    flags = _flags(pairs)
    lower = pairs["lower"].to_numpy(bool)
    higher = pairs["higher"].to_numpy(bool)
    completes_on = flags["on"].to_numpy(bool)
    completes_off = flags["off"].to_numpy(bool)
    ratio = pairs["ratio"].astype(float)
    res = {
        "conditions": int(len(pairs)),
        "unchanged_tolerance_relative": SAME_TOL,
        "lower_count": int(lower.sum()),
        "lower_share": float(lower.mean()),
        "ratio_median": float(ratio.median()),
        "ratio_q25": float(ratio.quantile(0.25)),
        "ratio_q75": float(ratio.quantile(0.75)),
        "ratio_min": float(ratio.min()),
        "ratio_max": float(ratio.max()),
        "J_reduction_median_when_lower": float(
            (1 - ratio[lower]).median() if lower.any() else np.nan
        ),
        "higher_count": int(higher.sum()),
        "higher_share": float(higher.mean()),
        "unchanged_count": int((~lower & ~higher).sum()),
        "J_increase_median_when_higher": float(
            (ratio[higher] - 1).median() if higher.any() else np.nan
        ),
        "with_completes_share": float(completes_on[lower].mean()) if lower.any() else np.nan,
        "with_completes_share_all": float(completes_on.mean()),
        "without_completes_share_all": float(completes_off.mean()),
        "honest_wins": int((lower & completes_on).sum()),
        "honest_win_share": float((lower & completes_on).mean()),
        "final_alpha_lag_share_with_median": float(flags["alpha_share_on"].median()),
        "final_alpha_lag_share_without_median": float(flags["alpha_share_off"].median()),
        "final_position_lag_with_median_m": float(pairs["lag_position_on"].median()),
        "final_position_lag_without_median_m": float(pairs["lag_position_off"].median()),
        "turn_tolerance_share": TURN_TOL,
        "position_tolerance_m": POSITION_TOL,
        "by_axis": {},
    }
    axes = [
        "correction.limits_velocity",
        "trajectory.scale",
        "formation.n",
        "formation.shape",
        "vehicle.theta_max,vehicle.phi_max",
    ]
    for axis in axes:
        if axis not in pairs:
            continue
        rows = []
        for value in sorted(pairs[axis].unique(), key=lambda v: (str(type(v)), v)):
            m = (pairs[axis] == value).to_numpy()
            rows.append(
                {
                    "value": value.item() if hasattr(value, "item") else value,
                    "conditions": int(m.sum()),
                    "lower_share": float(lower[m].mean()),
                    "ratio_median": float(ratio[m].median()),
                    "honest_win_share": float((lower & completes_on)[m].mean()),
                    "with_completes_share": float(completes_on[m].mean()),
                    "final_alpha_lag_share_with_median": float(
                        flags["alpha_share_on"][m].median()
                    ),
                    "final_z_lag_with_median_m": float(pairs["lag_z_on"][m].median()),
                }
            )
        res["by_axis"][axis] = rows
    return res


def lag_figure(pairs, fig_dir) -> str:
    """J_total ratio against how much of the turn the controlled reference did not fly."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    flags = _flags(pairs)
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.5))
    ax = axs[0]
    markers = {"point": "o", "zero": "s"}
    for conv, marker in markers.items():
        m = (pairs["correction.limits_velocity"] == conv).to_numpy()
        if not m.any():
            continue
        sc = ax.scatter(
            100 * np.minimum(flags["alpha_share_on"][m], X_CLIP),
            pairs["ratio"][m],
            c=pairs["trajectory.scale"][m].astype(float),
            cmap="viridis",
            vmin=float(pairs["trajectory.scale"].min()),
            vmax=float(pairs["trajectory.scale"].max()),
            marker=marker,
            s=14,
            alpha=0.7,
            label=f'limits at "{conv}" velocity (C6)',
        )
    fig.colorbar(sc, ax=ax, label="manoeuvre scale (x thesis accelerations) [-]")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.axvline(100 * TURN_TOL, color="tab:red", lw=0.8, ls=":", label="turn tolerance 1 %")
    ax.set_yscale("log")
    ax.set_xlabel(
        f"turn not flown (with), |alpha^r - alpha_c| / turn [%]; > {100 * X_CLIP:.0f} % at the edge"
    )
    ax.set_ylabel("J_total(with) / J_total(without) [-]")
    ax.set_title("wins (ratio < 1) and how much of the turn they skip")
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    ax = axs[1]
    scales = sorted(pairs["trajectory.scale"].astype(float).unique())
    for conv, marker in markers.items():
        m = (pairs["correction.limits_velocity"] == conv).to_numpy()
        if not m.any():
            continue
        lower = [
            pairs["lower"][m & (pairs["trajectory.scale"] == s).to_numpy()].mean() for s in scales
        ]
        honest = [
            (pairs["lower"] & flags["on"])[m & (pairs["trajectory.scale"] == s).to_numpy()].mean()
            for s in scales
        ]
        ax.plot(
            scales,
            100 * np.array(lower),
            marker + "-",
            label=f'"{conv}": correction lowers J_total',
        )
        ax.plot(
            scales,
            100 * np.array(honest),
            marker + "--",
            label=f'"{conv}": ... and flies the manoeuvre',
        )
    ax.set_xlabel("manoeuvre scale (x thesis accelerations) [-]")
    ax.set_ylabel("share of conditions [%]")
    ax.set_ylim(-3, 103)
    ax.set_title("where the correction helps, and where it helps honestly")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    name = "feedback_wins_vs_lag.png"
    fig.savefig(fig_dir / name, dpi=110)
    plt.close(fig)
    return name


def format_findings(f: dict, figure: str) -> str:
    """The findings section of ``summary.md``."""
    lines = [
        "## Findings: when does formation feedback help?",
        "",
        f"- **{f['conditions']} paired conditions.** The correction lowers J_total in "
        f"{f['lower_count']} ({100 * f['lower_share']:.1f} %), raises it in {f['higher_count']} "
        f"({100 * f['higher_share']:.1f} %), leaves it unchanged (the QP never acts) in "
        f"{f['unchanged_count']}. J_total(with)/J_total(without): "
        f"median {f['ratio_median']:.3g} (quartiles {f['ratio_q25']:.3g} - {f['ratio_q75']:.3g}, "
        f"range {f['ratio_min']:.3g} - {f['ratio_max']:.3g}); where it lowers J_total, by a "
        f"median {100 * f['J_reduction_median_when_lower']:.0f} %"
        + (
            f"; where it raises it, by a median {100 * f['J_increase_median_when_higher']:.0f} %."
            if math.isfinite(f["J_increase_median_when_higher"])
            else "."
        ),
        f"- **The wins are mostly manoeuvres not flown.** J_total measures tracking of the "
        f"*controlled* reference xi_c. With correction, xi_c ends within the tolerance of the "
        f"commanded xi^r (turn within {100 * f['turn_tolerance_share']:.0f} %, position within "
        f"{f['position_tolerance_m']:g} m) in {100 * f['with_completes_share_all']:.1f} % of the "
        f"conditions (without correction: {100 * f['without_completes_share_all']:.1f} %), and in "
        f"{100 * f['with_completes_share']:.1f} % of the conditions where it lowers J_total. "
        f"Honest wins (lower J_total *and* the manoeuvre flown): {f['honest_wins']} "
        f"({100 * f['honest_win_share']:.1f} % of all conditions).",
        f"- Median final turn not flown (|alpha^r - alpha_c| / commanded turn): "
        f"{100 * f['final_alpha_lag_share_with_median']:.0f} % with correction, "
        f"{100 * f['final_alpha_lag_share_without_median']:.1f} % without; median final position "
        f"lag {f['final_position_lag_with_median_m']:.3g} m with, "
        f"{f['final_position_lag_without_median_m']:.3g} m without.",
        "",
        "| axis | value | conditions | correction lowers J_total | median ratio | "
        "honest wins | flies it (with) | turn not flown (with, median) | z lag (with, median) [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for axis, rows in f["by_axis"].items():
        for r in rows:
            value = r["value"]
            lines.append(
                f"| `{axis}` | {value} | {r['conditions']} | {100 * r['lower_share']:.0f} % | "
                f"{r['ratio_median']:.3g} | {100 * r['honest_win_share']:.0f} % | "
                f"{100 * r['with_completes_share']:.0f} % | "
                f"{100 * r['final_alpha_lag_share_with_median']:.0f} % | "
                f"{r['final_z_lag_with_median_m']:.3g} |"
            )
    lines += ["", f"![wins against lag](figures/{figure})"]
    return "\n".join(lines)
