"""Run one scenario file: ``formation-blocks simulate SCENARIO.toml --out DIR``.

The scenario format is :mod:`formation_blocks.scenario.model` (guide:
``docs/scenarios.md``). ``SCENARIO`` is a TOML file or the name of a shipped
example (``thesis``, ``no_correction``, ``circle_networked``,
``random_graph_grid``, ``slow_trajectory``; ``--list`` shows them).

Products written into ``DIR``:

``summary.json``
    ``scenario`` (every key, defaults filled in), ``source``, ``metrics``
    (``J_total``, ``J_r``, ``J_alpha``, ``max_position_error``,
    ``max_limit_violation``, ``qp_infeasible_steps``, per-vehicle
    ``hops_from_leader``), ``conventions`` (the ERRATA choices by name, each
    with a ``value`` sentence and the settings behind it), ``timing`` (wall seconds) and ``versions``.
``summary.md``
    The same as readable tables.
``response.npz``
    ``time`` [s], ``outputs`` (one row per signal) and ``output_labels``
    (``r1[0]``, ``rd1[0]``, ``xi_r[0]``, ``a_max1[0]`` ...): every named output
    of the formation model. ``np.load(path)`` reads it without pickles.
``positions.png``
    x, y, z of every vehicle over time, actual (solid) against desired
    r_i^d of (4.5) (dashed), with the reference origin.
``position_errors.png``
    ||r_i^d - r_i||_1 per vehicle, the integrand of J_ri (5.13).
``accel_corridor.png``
    The required accelerations (4.10)/(4.11) of the two extreme points
    against the velocity-dependent corridor of the limits (3.61)-(3.64).
``graph.png``
    The communication graph with the virtual leader.

Nothing half-written is left in ``DIR``: the products are written into a
temporary folder beside it and moved in only when all are complete
(:func:`analysis.atomic_output_dir`; in an existing ``DIR`` each product is
replaced, other files are kept). A scenario error prints one line naming the
key and exits with status 2; a diverged simulation prints one line with the
time and the state that went bad and exits with status 3; in both cases
``DIR`` is untouched (it is checked before the simulation starts).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import sys
import time
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from formation_blocks.blocks.disturbances import DISTURBANCE_KINDS
from formation_blocks.core.tables import markdown_table
from formation_blocks.engine.model import SimulationError
from formation_blocks.metrics import (
    HONEST_UNITS,
    MANOEUVRE_UNITS,
    QP_SLACK_TOL,
    formation_performance,
    position_errors,
    signal,
)
from formation_blocks.run import FormationRun
from formation_blocks.scenario.model import Scenario, ScenarioError, list_scenarios, load_scenario
from formation_blocks.viz.animation import vehicle_colors

from . import EXIT_SIMULATION, InputError, atomic_output_dir, jsonable, write_json
from .figures import plain_text, write_png

__all__ = ["PRODUCTS", "add_arguments", "format_summary", "main", "run", "summarize"]

PROG = "formation-blocks simulate"

PRODUCTS = (
    "positions.png",
    "position_errors.png",
    "accel_corridor.png",
    "graph.png",
    "response.npz",
    "summary.md",
    "summary.json",
)
"""Files :func:`run` writes into the output folder."""

AXES = ("x", "y", "z")
DPI = 120


# --------------------------------------------------------------------------- summary


def summarize(scenario: Scenario, result: FormationRun, total_seconds: float) -> dict:
    """The JSON-ready summary of one scenario run.

    Parameters
    ----------
    scenario : Scenario
    result : FormationRun
        ``scenario.run()``.
    total_seconds : float
        Wall time of building and simulating [s].

    Returns
    -------
    dict
        ``name``, ``description``, ``source``, ``scenario``, ``metrics``,
        ``conventions``, ``timing``, ``versions``, ``files``.
    """
    import casadi
    import control

    import formation_blocks

    metrics = dict(result.metrics)
    metrics["hops_from_leader"] = scenario.communication_graph.hops_from_leader().tolist()
    return jsonable(
        {
            "name": scenario.name,
            "description": scenario.run_settings.description,
            "source": scenario.source,
            "scenario": scenario.to_dict(),
            "metrics": metrics,
            "units": {
                "J_total": "m s",
                "J_r": "m s",
                "J_alpha": "rad s",
                "max_position_error": "m (after 0.5 s)",
                "max_limit_violation": "m/s^2",
                "qp_infeasible_steps": "output instants",
                **MANOEUVRE_UNITS,
                **HONEST_UNITS,
            },
            "conventions": scenario.conventions(),
            "timing": {
                "simulate_s": result.wall_time,
                "build_and_simulate_s": total_seconds,
            },
            "versions": {
                "formation_blocks": formation_blocks.__version__,
                "control": control.__version__,
                "casadi": casadi.__version__,
                "numpy": np.__version__,
            },
            "files": list(PRODUCTS),
        }
    )


def _setup_rows(summary: dict) -> list[tuple[str, str]]:
    s = summary["scenario"]
    formation, graph, links = s["formation"], s["graph"], s["links"]
    shape = formation["shape"]
    shape_args = ", ".join(
        f"{k} = {v}" for k, v in formation.items() if k not in ("n", "shape", "positions")
    )
    graph_text = graph["kind"]
    if graph["kind"] == "erdos_renyi":
        graph_text += f" (p = {graph['p']:g}, seed = {graph['seed']})"
    elif graph["kind"] == "edges":
        graph_text += " " + ", ".join(f"{e[0]}-{e[1]}" for e in graph["edges"])
    graph_text += "; VL linked to " + ", ".join(str(v) for v in graph["vl_links"])
    links_text = links["mode"]
    if links["mode"] == "networked":
        links_text += f" (sample period {links['sample_period']:g} s)"
    links_text += f", kappa = {links['kappa']:g}"
    trajectory = s["trajectory"]
    trajectory_text = (
        f"preset {trajectory['preset']}"
        if "preset" in trajectory
        else f"{len(trajectory['segments'])} segments"
    )
    correction = s["correction"]
    correction_text = (
        f"on (limits at {correction['limits_velocity']} velocity, {correction['solver']})"
        if correction["enabled"]
        else "off"
    )
    run = s["run"]
    # every registered kind, the ones of a module of the user's too (absent: still air)
    disturbances = "; ".join(
        f"[{name}] " + ", ".join(f"{k} = {v}" for k, v in s[name].items())
        for name in DISTURBANCE_KINDS
        if name in s
    )
    return [
        ("vehicles", str(formation["n"])),
        ("shape", shape + (f" ({shape_args})" if shape_args else "")),
        ("graph", graph_text),
        ("links", links_text),
        ("trajectory", trajectory_text),
        ("correction", correction_text),
        ("disturbances", disturbances or "none"),
        ("duration", f"{run['duration']:g} s, output every {run['output_step']:g} s"),
    ]


def _numbers(values) -> str:
    return "n/a" if values is None else ", ".join(_number(v) for v in values)


def _number(value) -> str:
    return "n/a" if value is None else f"{value:.6g}"


def format_summary(summary: dict, markdown: bool = True) -> str:
    """``summary.md``: the setup, the metrics and the conventions as tables."""
    m = summary["metrics"]
    lines = [f"# Scenario `{summary['name']}`", ""]
    if summary["description"]:
        lines += [summary["description"], ""]
    if summary["source"]:
        lines += [f"Scenario file: `{summary['source']}`", ""]
    lines += ["## Setup", ""]
    lines += markdown_table(["", ""], [[k, str(v)] for k, v in _setup_rows(summary)])
    completion = (
        f"completion time (within {_number(m.get('completion_tolerance_m'))} m, "
        f"{_number(m.get('completion_tolerance_rad'))} rad)"
    )
    lines += ["", "## Results", ""]
    lines += markdown_table(
        ["metric", "value", "unit"],
        [
            ["J_total (5.14), the thesis's measure", _number(m["J_total"]), "m s"],
            ["J_total x, y, z parts", _numbers(m.get("J_axes")), "m s"],
            ["J_cmd (vehicles against the commanded frame xi^r)", _number(m.get("J_cmd")), "m s"],
            ["J_cmd x, y, z parts", _numbers(m.get("J_cmd_axes")), "m s"],
            [
                "shape error after the best rigid fit: max, at the end",
                f"{_number(m.get('shape_error_max'))}, {_number(m.get('shape_error_final'))}",
                "m",
            ],
            ["max position error after 0.5 s", _number(m["max_position_error"]), "m"],
            [
                "max limit violation, every vehicle at its own limits (C6 point velocity)",
                _number(m["max_limit_violation"]),
                "m/s²",
            ],
            [
                "max limit violation, bounding-box corners (the run's convention)",
                _number(m.get("max_limit_violation_box")),
                "m/s²",
            ],
            *(
                [
                    [
                        "ground robots: speed over v_max (or vertical), turn rate over omega_max",
                        f"{_number(m['max_speed_violation'])}, "
                        f"{_number(m['max_turn_rate_violation'])}",
                        "m/s, rad/s",
                    ]
                ]
                if "max_speed_violation" in m
                else []
            ),  # fmt: skip
            ["QP infeasible instants", str(m["qp_infeasible_steps"]), "of the output samples"],
            ["J_ref (lag of xi_contr behind xi^r)", _number(m.get("J_ref")), "m s"],
            [completion, _number(m.get("completion_time")), "s"],
            ["final pose error", _number(m.get("final_pose_error")), "m"],
        ],
    )
    if m.get("reference_heard") is False:
        lines += [
            "",
            "**No vehicle ever heard the virtual leader** (its links down from the start, "
            "or every packet lost): J_total, its parts, J_r and the max position error "
            "compare each vehicle with its own copy of a reference it never received, so "
            "they are undefined (n/a), not 0. J_cmd measures against the commanded frame.",
        ]
    lines.append("")
    lines += markdown_table(
        ["vehicle", "hops from VL", "J_r (5.13) [m s]", "J_alpha (5.11) [rad s]"],
        [
            [str(i), str(hops), _number(J_r), _number(J_alpha)]
            for i, (hops, J_r, J_alpha) in enumerate(
                zip(m["hops_from_leader"], m["J_r"], m["J_alpha"], strict=True), start=1
            )
        ],
    )
    t = summary["timing"]
    lines += [
        "",
        f"Simulated in {t['simulate_s']:.2f} s (build and simulate "
        f"{t['build_and_simulate_s']:.2f} s).",
    ]
    if not markdown:
        return "\n".join(lines)
    lines += [
        "",
        "## Conventions",
        "",
        "The modelling choices of `ERRATA.md` this run uses.",
        "",
    ]
    rows = []
    for name, entry in summary["conventions"].items():
        number, _, topic = name.partition("_")
        if not topic or not number[1:].isdigit():
            number, topic = "", name
        rows.append([number, topic.replace("_", " "), str(entry["value"])])
    lines += markdown_table(["#", "topic", "used"], rows)
    lines += ["", "## Figures", ""]
    lines += [f"![{p}]({p})" for p in PRODUCTS if p.endswith(".png")]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figures


def positions_figure(scenario: Scenario, result: FormationRun) -> Figure:
    """x, y, z of every vehicle against its desired position r_i^d (4.5)."""
    response, n = result.response, scenario.n
    t = np.asarray(response.time)
    colors = vehicle_colors(n)
    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    origin = signal(response, "xi_r", 3)
    for k, ax in enumerate(axes):
        for i in range(1, n + 1):
            c = colors[i - 1]
            ax.plot(t, signal(response, f"r{i}[{k}]"), color=c, lw=1.4, label=f"vehicle {i}")
            ax.plot(t, signal(response, f"rd{i}[{k}]"), color=c, lw=1.0, ls="--")
        ax.plot(t, origin[k], color="k", lw=1.0, ls=":", label="reference origin $\\xi^r$")
        ax.set_ylabel(f"{AXES[k]} [m]")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].plot([], [], color="0.4", ls="--", label="desired $r_i^d$ (dashed)")
    axes[0].legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", title="solid: actual"
    )
    fig.suptitle(
        f"{plain_text(scenario.name)}: vehicle positions, actual (solid) and desired (dashed)"
    )
    return fig


def position_errors_figure(scenario: Scenario, result: FormationRun) -> Figure:
    """||r_i^d - r_i||_1 per vehicle over time, the integrand of (5.13)."""
    response, n = result.response, scenario.n
    t = np.asarray(response.time)
    l1 = position_errors(response).sum(axis=1)
    colors = vehicle_colors(n)
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax = fig.subplots()
    for i in range(n):
        ax.plot(t, l1[i], color=colors[i], lw=1.3, label=f"vehicle {i + 1}")
    ax.axvspan(t[0], min(0.5, t[-1]), color="0.85", label="not counted in J (before 0.5 s)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$\|r_i^d - r_i\|_1$ [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    J = formation_performance(response)["J_total"]
    measure = f"J_total = {J:.4g} m s (5.13)-(5.14)"
    if result.metrics.get("reference_heard") is False:
        measure = "J_total undefined: no vehicle heard the virtual leader"
    ax.set_title(f"{plain_text(scenario.name)}: position errors, {measure}")
    return fig


def accel_corridor_figure(scenario: Scenario, result: FormationRun) -> Figure:
    """Required accelerations of the two extreme points inside their corridors."""
    response = result.response
    t = np.asarray(response.time)
    fig = Figure(figsize=(12, 8), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for col, (k, point) in enumerate(((1, "d_max"), (2, "d_min"))):
        required = signal(response, f"a_max{k}", 3)
        upper = signal(response, f"a_pos{k}", 3)
        lower = signal(response, f"a_neg{k}", 3)
        for row in range(3):
            ax = axes[row, col]
            ax.fill_between(
                t, lower[row], upper[row], color="C2", alpha=0.18, label="corridor (3.61)-(3.64)"
            )
            ax.plot(t, upper[row], color="C2", lw=0.9)
            ax.plot(t, lower[row], color="C2", lw=0.9)
            ax.plot(t, required[row], color="C0", lw=1.3, label="required (4.10)/(4.11)")
            # the QP's own tolerance: a 1e-13 rounding excess is not a violation
            excess = np.maximum(required[row] - upper[row], lower[row] - required[row])
            outside = excess > QP_SLACK_TOL
            if outside.any():
                ax.fill_between(
                    t,
                    np.clip(required[row], lower[row], upper[row]),
                    required[row],
                    where=outside,
                    color="C3",
                    alpha=0.35,
                    label="outside the limits",
                )
            ax.grid(True, alpha=0.3)
            ax.set_ylabel(f"$a_{AXES[row]}$ [m/s²]")
            if row == 0:
                ax.set_title(f"extreme point {point}")
        axes[-1, col].set_xlabel("time [s]")
    handles: dict = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    fig.legend(handles.values(), handles.keys(), loc="outside lower center", ncol=3)
    state = "on" if scenario.correction.enabled else "off"
    box = result.metrics.get("max_limit_violation_box", float("nan"))
    vehicles = result.metrics["max_limit_violation"]
    fig.suptitle(
        f"{plain_text(scenario.name)}: required acceleration and limits at the box corners "
        f"(correction {state})\nlargest violation here {box:.3g} m/s², "
        f"at any vehicle's own limits {vehicles:.3g} m/s²"
    )
    return fig


def graph_figure(scenario: Scenario) -> Figure:
    """The communication graph with the virtual leader (compare Figure 5.4)."""
    fig = Figure(figsize=(6.5, 5), layout="constrained")
    ax = fig.subplots()
    scenario.communication_graph.plot(ax=ax)
    return fig


# --------------------------------------------------------------------------- run


def write_response(path: str | os.PathLike, result: FormationRun) -> None:
    """``response.npz``: ``time``, ``outputs`` and ``output_labels`` (no pickles)."""
    response = result.response
    np.savez_compressed(
        path,
        time=np.asarray(response.time, dtype=float),
        outputs=np.asarray(response.outputs, dtype=float),
        output_labels=np.array(response.output_labels, dtype=str),
    )


_DUMP_START = re.compile(r"^Function \S+ \(0x[0-9a-f]+\)$")
_DUMP_LINE = re.compile(r"^(Input|Output) \d+ \(|^[ \[]")


@contextlib.contextmanager
def _without_casadi_dumps():
    """Pass the run's stderr on without CasADi's print of a failing function's inputs.

    CasADi writes every input of a function whose evaluation failed (100-300 lines of
    matrices) through ``sys.stderr`` before the error reaches Python; the error itself is
    reported in one line. Everything else written to stderr (warnings) is passed on.
    """
    buffer = io.StringIO()
    try:
        with contextlib.redirect_stderr(buffer):
            yield
    finally:
        kept, dropping = [], False
        for line in buffer.getvalue().splitlines(keepends=True):
            if _DUMP_START.match(line.rstrip("\n")):
                dropping = True
                continue
            if dropping and _DUMP_LINE.match(line):
                continue
            dropping = False
            kept.append(line)
        sys.stderr.write("".join(kept))


def run(
    scenario: Scenario | str | os.PathLike,
    out_dir: str | os.PathLike,
    quiet: bool = False,
) -> dict:
    """Load, simulate and write the products of one scenario.

    Parameters
    ----------
    scenario : Scenario, str or path
        A scenario, a scenario file, or the name of a shipped one.
    out_dir : path
        Output folder; see the module docstring for what is written.
    quiet : bool, optional
        Do not print the results table.

    Returns
    -------
    dict
        The summary, as written to ``summary.json``.

    Raises
    ------
    ScenarioError
        If the scenario is invalid (before anything is written).
    InputError
        If ``out_dir`` exists and is not a folder.
    SimulationError
        If the simulation diverged (nothing is written).
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    out = out_dir
    with atomic_output_dir(out, PRODUCTS) as tmp:  # checked before the simulation
        start = time.perf_counter()
        with _without_casadi_dumps():
            result = scenario.run()
        total = time.perf_counter() - start
        summary = summarize(scenario, result, total)
        figures = {
            "positions.png": positions_figure(scenario, result),
            "position_errors.png": position_errors_figure(scenario, result),
            "accel_corridor.png": accel_corridor_figure(scenario, result),
            "graph.png": graph_figure(scenario),
        }
        for name, fig in figures.items():
            write_png(fig, tmp / name, dpi=DPI)
        write_response(tmp / "response.npz", result)
        (tmp / "summary.md").write_text(format_summary(summary), encoding="utf-8")
        write_json(tmp / "summary.json", summary)
    if not quiet:
        print(format_summary(summary, markdown=False))
        print(f"\nwrote {', '.join(PRODUCTS)} to {out}")
    return summary


# --------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``formation-blocks simulate``."""
    parser.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO",
        help="scenario file (TOML, see docs/scenarios.md) or the name of a shipped one",
    )
    parser.add_argument("--out", metavar="DIR", help="output folder")
    parser.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    parser.add_argument("--quiet", action="store_true", help="do not print the results")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Run a formation scenario file and write its products."
    )
    add_arguments(parser)
    return parser


def _list() -> str:
    lines = []
    for name in list_scenarios():
        description = load_scenario(name).run_settings.description
        lines.append(f"{name:20s} {description}")
    return "\n".join(lines)


def main(argv: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``formation-blocks simulate SCENARIO --out DIR``.

    Parameters
    ----------
    argv : sequence of str or argparse.Namespace, optional
        The arguments after ``simulate`` (``sys.argv[1:]`` by default), or
        options already parsed by :func:`formation_blocks.analysis.cli.main`.

    Returns
    -------
    int
        0 on success; 2 for a bad scenario or bad options (one line on
        stderr, no traceback, ``DIR`` untouched); 3 if the simulation diverged.
    """
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        try:
            args = _parser().parse_args(argv)
        except SystemExit as exit_:  # --help, or a usage error (already printed)
            return int(exit_.code or 0)
    try:
        if args.list:
            print(_list())
            return 0
        if args.scenario is None or args.out is None:
            raise InputError(
                "give a scenario and an output folder: simulate SCENARIO --out DIR "
                "(--list shows the shipped scenarios)"
            )
        run(args.scenario, args.out, quiet=args.quiet)
    except (ScenarioError, InputError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except SimulationError as err:
        print(f"{PROG}: the simulation failed: {' '.join(str(err).split())}", file=sys.stderr)
        return EXIT_SIMULATION
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
