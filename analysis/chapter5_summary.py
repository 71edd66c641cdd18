"""``summary.json`` and ``summary.md`` of the Chapter 5 study.

:func:`chapter5_summary` gathers the runs' metrics, the thesis's claims checked
against them (:func:`thesis_claims`), the ERRATA conventions with the values
used and the timing; :func:`format_table` and :func:`format_summary` print it.
Used by :func:`analysis.chapter5.run_chapter5`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict

import numpy as np

from formation_blocks.blocks.graph import THESIS_TREE
from formation_blocks.blocks.trajectory import THESIS_TRAJECTORY
from formation_blocks.core.conventions import conventions_summary, summary_entry
from formation_blocks.core.tables import markdown_table
from formation_blocks.engine.model import DEFAULT_DT
from formation_blocks.metrics import (
    COMPLETION_POSITION_TOL,
    HONEST_KEYS,
    HONEST_UNITS,
    MANOEUVRE_KEYS,
    MANOEUVRE_UNITS,
    QP_SLACK_TOL,
    limit_violation,
    signal,
)
from formation_blocks.run import (
    FormationRun,
)

from . import jsonable
from .chapter5_spec import FIGURES, HOVER_KEYS, Chapter5Runs

__all__ = ["CLAIM_TOL", "chapter5_summary", "format_summary", "format_table", "thesis_claims"]


def _run_summary(run: FormationRun) -> dict:
    """The summary keys of one run, plus what the figures report about it."""
    m, r = run.metrics, run.response
    violation = limit_violation(r)
    c_a = signal(r, "c_a", 6)
    return {
        "J_total": m["J_total"],
        "J_r": list(m["J_r"]),
        "max_position_error": m["max_position_error"],
        "max_limit_violation": m["max_limit_violation"],
        "qp_infeasible_steps": m["qp_infeasible_steps"],
        "max_limit_violation_per_point": violation["max_per_point"],
        "max_qp_slack": float(signal(r, "qp_slack").max()),
        "max_abs_c_a": np.abs(c_a).max(axis=1).tolist(),
        "max_abs_xi_c_minus_xi_r": np.abs(signal(r, "xi_c", 6) - signal(r, "xi_r", 6))
        .max(axis=1)
        .tolist(),
        "J_alpha": list(m["J_alpha"]),
        **{k: m[k] for k in MANOEUVRE_KEYS},
        **{k: m[k] for k in HONEST_KEYS},
        "alpha_contr_end": float(signal(r, "xi_c[3]")[-1]),
        "alpha_r_end": float(signal(r, "xi_r[3]")[-1]),
    }


CLAIM_TOL = 1e-6
"""A correction component counts as used when max |c_a| exceeds this [m/s^2, rad/s^2]."""


def thesis_claims(with_c: dict, without_c: dict, consensus: dict) -> list[dict]:
    """Each claim of the thesis about Chapter 5, checked against these runs.

    Parameters
    ----------
    with_c, without_c : dict
        The run summaries (:func:`chapter5_summary`'s ``with_correction`` ...).
    consensus : dict
        Its ``consensus`` block (the networked run).

    Returns
    -------
    list of dict
        ``claim``, ``source`` (where the thesis says it), ``status``
        (``reproduced``, ``refuted`` or ``untested``), ``measure`` and ``value``
        (the number behind the status; None when untested).
    """
    factor = without_c["J_total"] / with_c["J_total"] if with_c["J_total"] > 0 else None
    c_a = dict(zip(["x", "y", "z", "alpha", "beta", "gamma"], with_c["max_abs_c_a"], strict=True))
    others = {k: v for k, v in c_a.items() if k not in ("z", "alpha")}
    worst = max(others, key=others.get)
    grows = consensus.get("J_alpha_grows_with_hops")

    def claim(text, source, ok, measure, value):
        status = "untested" if ok is None else "reproduced" if ok else "refuted"
        return {"claim": text, "source": source, "status": status, "measure": measure,
                "value": value}  # fmt: skip

    return [
        claim("J_total is far lower with the reference correction", "Section 5.5.3, Fig. 5.18",
              factor is not None and factor > 1, "J_total without / with", factor),
        claim("the correction improves position keeping against the commanded motion",
              "abstract, Chapter 6", with_c["J_cmd"] < without_c["J_cmd"],
              "J_cmd with / without (vehicles against xi^r)",
              with_c["J_cmd"] / without_c["J_cmd"]),
        claim("with correction the formation shape stays recognisable throughout",
              "Section 5.5.2, Fig. 5.12", with_c["shape_error_max"] <= COMPLETION_POSITION_TOL,
              "largest distance from the shape after the best rigid fit, with [m]",
              with_c["shape_error_max"]),
        claim("without correction the formation forms again once the climb stops",
              "Section 5.5.1, Fig. 5.9d",
              without_c["shape_error_final"] <= COMPLETION_POSITION_TOL,
              "RMS distance from the shape after the best rigid fit at the end, without [m]",
              without_c["shape_error_final"]),
        claim("the required accelerations stay within the corridor (3.65)-(3.66)",
              "Section 5.5.2, Figs. 5.13-5.14", with_c["max_limit_violation"] <= 1e-6,
              "largest excess of any vehicle at its own limits (C6 point velocity), "
              "with [m/s^2]", with_c["max_limit_violation"]),
        claim("the correction limits only z and alpha", "Section 5.5.2, Figs. 5.15-5.17",
              others[worst] <= CLAIM_TOL, f"max |c_a| of another component ({worst})",
              others[worst]),
        claim("vehicles further from the virtual leader track its alpha worse",
              "Section 5.3, Figs. 5.6-5.7", grows, "J_alpha grows with hops (networked)",
              consensus.get("mean_J_alpha_by_hops")),
        claim("the framework is independent of the quadrotor (other vehicle types)",
              "abstract, Chapter 6", None, "not run by this study", None),
        claim("the distributed approach is robust to changes of the communication network "
              "and to agent failures", "abstract, Chapter 6", None,
              "not run by this study (see the network study)", None),
    ]  # fmt: skip


def _conventions(runs: Chapter5Runs, overrides: dict) -> dict:
    """ERRATA E1-E10 and C1-C10 (:mod:`formation_blocks.core.conventions`) with the values used."""
    info = runs.with_correction.diagram.info
    net_info = runs.networked.diagram.info
    quad, gains, ctrl, graph = (
        info["vehicle"],
        info["gains"],
        info["controller"],
        info["graph"],
    )
    trajectory = overrides.get("trajectory") or THESIS_TRAJECTORY
    message = runs.with_correction.response.message
    network = net_info["network"]
    return {
        **conventions_summary(
            C1=summary_entry("C1", r_rel=info["shape"]),
            C3=summary_entry(
                "C3",
                thrust_range_N=[0.0, quad.ft_max],
                theta_max_rad=quad.theta_max,
                phi_max_rad=quad.phi_max,
            ),
            C4=summary_entry(
                "C4",
                info["links"],
                J_comparison=info["links"],
                consensus_experiment=net_info["links"],
                kappa=info["kappa"],
                sample_period_s=network["sample_period"],
                delay_s=network["delay"],
            ),
            C5=summary_entry(
                "C5",
                max_distance_ideal="converged at once (ideal_max_distance)",
                max_distance_networked=f"one hop per {network['sample_period']:g} s round, "
                f"memory {max(1, int(graph.diameter))} rounds (graph diameter)",
            ),
            C6=summary_entry("C6", info["limits_velocity"]),
            C7=summary_entry(
                "C7",
                solver=info["solver"],
                weights_h=list(ctrl.weights),
                slack_weight=ctrl.slack_weight,
                kp_r=ctrl.kp,
                kd_r=ctrl.kd,
                infeasible_tolerance_m_s2=QP_SLACK_TOL,
            ),
            C8=summary_entry(
                "C8",
                "thesis" if graph == THESIS_TREE else "edges",
                edges=[list(e) for e in graph.edges],
                vl_links=graph.leaders,
                hops_from_leader=graph.hops_from_leader().tolist(),
            ),
            C9=summary_entry(
                "C9", start_s=0.5, end_s=float(runs.with_correction.response.time[-1])
            ),
            C10=summary_entry("C10", trajectory=repr(trajectory)),
        ),
        "integrator": {
            "value": message,
            "method": "rk4",
            "dt_requested_s": overrides.get("dt") or DEFAULT_DT,
            "output_step_s": float(np.diff(runs.with_correction.response.time[:2])[0]),
        },
        "vehicle": {"quad_params": asdict(quad), "gains": asdict(gains)},
        "n": info["n"],
    }


def chapter5_summary(
    runs: Chapter5Runs,
    hover_summary: dict,
    timing: dict[str, float],
    figure_stats: dict | None = None,
    overrides: dict | None = None,
) -> dict:
    """The JSON-ready summary of Chapter 5 (plain types).

    Returns
    -------
    dict
        ``with_correction``, ``without_correction`` (``J_total`` [m s], ``J_r``,
        ``max_position_error`` [m], ``max_limit_violation`` [m/s^2],
        ``qp_infeasible_steps`` and more), ``improvement_factor``,
        ``consensus`` (``J_alpha`` per vehicle [rad s], ``links`` ...), the
        hover keys ``poles``, ``step_info``, ``accel_limits``,
        ``terminal_velocity``, ``conventions``, ``timing`` [s], ``figures``.
    """
    missing = [k for k in HOVER_KEYS if k not in hover_summary]
    if missing:
        raise RuntimeError(f"the hover study's summary lacks {missing}: update analysis.hover")
    figure_stats = figure_stats or {}
    overrides = overrides or {}
    on, off, net = runs.with_correction, runs.without_correction, runs.networked
    with_c, without_c = _run_summary(on), _run_summary(off)
    for name, block in (("with_correction", with_c), ("without_correction", without_c)):
        if name in figure_stats.get("snapshots", {}):
            block["snapshots"] = figure_stats["snapshots"][name]
    graph = net.diagram.info["graph"]
    hops = graph.hops_from_leader()
    j_alpha = list(net.metrics["J_alpha"])
    by_hop = {int(h): float(np.mean([j for j, k in zip(j_alpha, hops, strict=True) if k == h]))
              for h in sorted(set(hops.tolist()))}  # fmt: skip
    network = net.diagram.info["network"]
    consensus = {
        "J_alpha": j_alpha,
        "links": {
            "mode": net.diagram.info["links"],
            "sample_period": network["sample_period"],
            "delay": network["delay"],
            "kappa": net.diagram.info["kappa"],
            "max_distance_rounds_remembered": max(1, int(graph.diameter)),
            "description": "each vehicle's (xi, dxi) sampled every sample_period and "
            "delivered one period later, held in between; the maximum-distance broadcast "
            "advances one hop per period",
        },
        "hops_from_leader": hops.tolist(),
        "worst_vehicle": int(np.argmax(j_alpha)) + 1,
        "mean_J_alpha_by_hops": by_hop,
        "J_alpha_grows_with_hops": bool(np.all(np.diff(list(by_hop.values())) > 0)),
        "J_alpha_ideal_links": list(off.metrics["J_alpha"]),
        "max_distance": {"vehicle": runs.zeta_vehicle, **figure_stats.get("zeta", {})},
        "networked_formation": {
            k: v for k, v in _run_summary(net).items() if k in ("J_total", "max_limit_violation")
        },
    }
    summary = {
        "study": "chapter5",
        "thesis": "Chapter 5: Figures 5.1-5.20, Sections 5.1-5.5",
        "duration": float(off.response.time[-1]),
        "with_correction": with_c,
        "without_correction": without_c,
        "improvement_factor": without_c["J_total"] / with_c["J_total"]
        if with_c["J_total"] > 0
        else None,
        "consensus": consensus,
        "claims": thesis_claims(with_c, without_c, consensus),
        **{k: hover_summary[k] for k in HOVER_KEYS},
        "hover": {
            "products": "hover/ (the hover study's own summary.json and figures)",
            "table_5_1": hover_summary.get("table_5_1"),
            "loops_decoupled": {
                name: loop.get("decoupled")
                for name, loop in hover_summary.get("loops", {}).items()
            },
        },
        "conventions": _conventions(runs, overrides),
        "timing": timing,
        "figures": {spec.filename: f"Figure {spec.number}: {spec.shows}" for spec in FIGURES},
        "units": {
            "J_total": "m s",
            "J_r": "m s",
            "J_alpha": "rad s",
            "max_position_error": "m",
            "max_limit_violation": "m/s^2",
            "max_abs_c_a": "m/s^2 (x, y, z), rad/s^2 (alpha, beta, gamma)",
            "timing": "s (wall clock)",
            **MANOEUVRE_UNITS,
            **HONEST_UNITS,
        },
    }
    return jsonable(summary)


def _g(value, digits: int = 4) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, int | np.integer):
        return str(value)
    if value != 0 and (abs(value) < 10 ** -(digits - 1) or abs(value) >= 1e5):
        return f"{value:.{max(digits - 2, 1)}e}"
    return f"{value:.{digits}g}"


def _table(header: Sequence[str], rows: Sequence[Sequence]) -> list[str]:
    return markdown_table(header, rows, cell=_g, align=True)


def format_table(summary: dict) -> str:
    """The headline tables (formation performance, consensus): what the command prints."""
    on, off = summary["with_correction"], summary["without_correction"]
    lines = [f"Chapter 5, {summary['duration']:g} s, ideal links (J comparison)", ""]
    lines += _table(
        ["quantity", "without correction", "with correction"],
        [
            ["J_total (5.14), the thesis's measure [m s]", off["J_total"], on["J_total"]],
            *[[f"  J_total, {a} part [m s]", b, c] for a, b, c in
              zip("xyz", off["J_axes"], on["J_axes"], strict=True)],
            ["J_cmd, vehicles against xi^r [m s]", off["J_cmd"], on["J_cmd"]],
            *[[f"  J_cmd, {a} part [m s]", b, c] for a, b, c in
              zip("xyz", off["J_cmd_axes"], on["J_cmd_axes"], strict=True)],
            ["shape error after rigid fit, max [m]", off["shape_error_max"],
             on["shape_error_max"]],
            ["shape error after rigid fit, at the end [m]", off["shape_error_final"],
             on["shape_error_final"]],
            ["max position error [m]", off["max_position_error"], on["max_position_error"]],
            ["max limit violation, every vehicle [m/s^2]", off["max_limit_violation"],
             on["max_limit_violation"]],
            ["max limit violation, box corners [m/s^2]", off["max_limit_violation_box"],
             on["max_limit_violation_box"]],
            ["QP infeasible steps", off["qp_infeasible_steps"], on["qp_infeasible_steps"]],
            ["J_ref, lag behind xi^r [m s]", off["J_ref"], on["J_ref"]],
            ["completion time [s]", off["completion_time"], on["completion_time"]],
            ["final pose error [m]", off["final_pose_error"], on["final_pose_error"]],
        ],
    )  # fmt: skip
    lines.append("")
    lines.append(f"improvement factor J_total(without) / J_total(with) = "
                 f"{_g(summary['improvement_factor'])}; against the command, "
                 f"J_cmd(without) / J_cmd(with) = {_g(off['J_cmd'] / on['J_cmd'])}")  # fmt: skip
    lines += ["", "Thesis claims", ""]
    lines += _table(["status", "claim (where)", "measure", "value"],
                    [[c["status"], f"{c['claim']} ({c['source']})", c["measure"],
                      _claim_value(c["value"])] for c in summary.get("claims", ())])  # fmt: skip
    c = summary["consensus"]
    links = c["links"]
    lines += [
        "",
        f"Reference consensus (Section 5.3): {links['mode']} links, sample period "
        f"{links['sample_period'] * 1e3:g} ms, delay {links['delay'] * 1e3:g} ms, "
        f"kappa {links['kappa']:g}",
        "",
    ]
    lines += _table(
        ["vehicle", "hops from VL", "J_alpha networked [rad s]", "J_alpha ideal [rad s]"],
        [
            [str(i + 1), str(h), j, ji]
            for i, (h, j, ji) in enumerate(
                zip(c["hops_from_leader"], c["J_alpha"], c["J_alpha_ideal_links"], strict=True)
            )
        ],
    )
    return "\n".join(lines)


def format_summary(summary: dict) -> str:
    """``summary.md``: every part of the summary as Markdown tables."""
    on, off = summary["with_correction"], summary["without_correction"]
    out = ["# Thesis Chapter 5: reproduction summary", ""]
    out += [format_table(summary), ""]
    out += ["## J_ri per vehicle (5.13) [m s]", ""]
    out += _table(
        ["vehicle", "without correction", "with correction"],
        [[str(i + 1), a, b] for i, (a, b) in enumerate(zip(off["J_r"], on["J_r"], strict=True))],
    )
    out += ["", "## Correction and the controlled reference (with correction)", ""]
    names = ["x_c", "y_c", "z_c", "alpha", "beta", "gamma"]
    out += _table(
        ["component", "max abs c_a", "max abs (xi_contr - xi^r)"],
        [
            [n, a, b]
            for n, a, b in zip(
                names, on["max_abs_c_a"], on["max_abs_xi_c_minus_xi_r"], strict=True
            )
        ],
    )
    out += [
        "",
        f"At t = {summary['duration']:g} s the controlled frame has turned by alpha_contr = "
        f"{on['alpha_contr_end']:.3f} rad with correction and {off['alpha_contr_end']:.3f} rad "
        f"without (alpha^r = {on['alpha_r_end']:.3f} rad).",
    ]
    if "snapshots" in off:
        out += ["", "## Snapshots (Figures 5.9, 5.12): largest component of r^d - r [m]", ""]
        rows = []
        for a, b in zip(off["snapshots"], on.get("snapshots", off["snapshots"]), strict=True):
            rows.append([f"{a['time']:.2f} s", a["max_error"], b["max_error"]])
        out += _table(["time", "without correction", "with correction"], rows)
    md = summary["consensus"]["max_distance"]
    out += ["", f"## Maximum-distance consensus (Figure 5.8), vehicle {md['vehicle']}", ""]
    rows = [[k, v.get("max_error"), v.get("max_error_after_0.1s")]
            for k, v in md.items() if isinstance(v, dict)]  # fmt: skip
    out += _table(["links", "max abs(zeta_i - zeta^r) [m]", "after 0.1 s [m]"], rows)

    out += ["", "## Hover study (Section 5.1)", ""]
    rows = []
    for loop, poles in summary["poles"].items():
        text = ", ".join(f"{re:.3f}{im:+.3f}j" if abs(im) > 1e-9 else f"{re:.3f}"
                         for re, im in poles)  # fmt: skip
        rows.append([loop, text])
    out += _table(["loop", "poles [rad/s]"], rows)
    out.append("")
    rows = []
    for axis, info in summary["step_info"].items():
        lin, nl = info["linear"], info["nonlinear"]
        rows.append([axis, lin["rise_time"], nl["rise_time"], lin["settling_time"],
                     nl["settling_time"], lin["overshoot"], nl["overshoot"]])  # fmt: skip
    out += _table(["step", "rise lin [s]", "rise nonlin [s]", "settle lin [s]",
                   "settle nonlin [s]", "overshoot lin [%]", "overshoot nonlin [%]"], rows)  # fmt: skip
    out.append("")
    out += _table(["acceleration limit", "[m/s^2]"],
                  [[k, v] for k, v in summary["accel_limits"].items()])  # fmt: skip
    out.append("")
    out += _table(["terminal velocity", "[m/s]"],
                  [[k, v] for k, v in summary["terminal_velocity"].items()])  # fmt: skip

    out += ["", "## Conventions (ERRATA C1-C10) used by these runs", ""]
    rows = []
    for key, entry in summary["conventions"].items():
        if isinstance(entry, dict):
            values = "; ".join(f"{k} = {_short(v)}" for k, v in entry.items() if k != "value")
            text = entry.get("value", "")
            if values:
                text = f"{text} ({values})" if text else values
            rows.append([key, text])
        else:
            rows.append([key, _short(entry)])
    out += _table(["convention", "value"], rows)
    out += ["", "## Timing (wall clock) [s]", ""]
    out += _table(["step", "seconds"], [[k, v] for k, v in summary["timing"].items()])
    out += ["", "## Figures", ""]
    out += _table(["file", "shows"], [[k, v] for k, v in summary["figures"].items()])
    return "\n".join(out) + "\n"


def _claim_value(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_g(v, 3)}" for k, v in value.items())
    return _g(value)


def _short(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
