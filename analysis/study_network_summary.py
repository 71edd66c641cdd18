"""The network study's reading of its stores: rows, findings and ``summary.md``.

:func:`collect` turns the parts' datasets into one plain row per run; the row
queries (:func:`baseline_row`, :func:`find_row` ...) serve the figures of
:mod:`.study_network` and the numbers here; :func:`study_findings` computes what the
verdict quotes and :func:`summary_markdown` writes it out, with the tables.
"""

from __future__ import annotations

import math

import numpy as np

from .study_network_spec import P_BG, PRODUCTS, T, fault_cases, graph_cases, graph_of, safe_name

__all__ = [
    "baseline_row",
    "collect",
    "figure_x",
    "find_row",
    "graphs_of",
    "ideal_row",
    "study_findings",
    "summary_markdown",
    "survivor_totals",
]

# --------------------------------------------------------------------------
# rows from the stores


def figure_x(part: str, value) -> float:
    """The figure's x of a run: latency or period [ms], or mean loss [%]."""
    if part == "delay":
        return (1 + int(value)) * T * 1e3
    if part == "jitter":
        lo, hi = value["uniform"]
        return (1 + (lo + hi) / 2) * T * 1e3  # mean latency
    if part == "period":
        return int(value) * T * 1e3
    if part == "loss":
        return 100 * float(value)
    if part == "bursts":
        p = value["gilbert_elliott"]["p_gb"]
        return 100 * p / (p + P_BG)
    return 0.0


def collect(stores: dict, spec_of: dict, quick: bool, random_trees: int) -> list[dict]:
    """One row per stored run of every part (plain dicts: the figures' and summary's input).

    Parameters
    ----------
    stores : dict
        Part name -> the part's dataset (``results.zarr``).
    spec_of : dict
        Part name -> its sweep (:func:`specs`).
    quick : bool
    random_trees : int

    Returns
    -------
    list of dict
        ``part``, ``graph``, ``correction``, ``label``, ``x``, ``kind`` (faults),
        ``status``, ``J_total``, ``J_alpha`` (sum over vehicles [rad s]), ``J_xi``
        (sum [m s]), ``J_r`` and ``unreachable_s`` (per vehicle), ``failed``.
    """
    import tomllib

    from .sweep import runs_table

    graphs = graph_cases(0 if quick else random_trees)
    kinds = {}
    for gname, case in graphs.items():
        for label, (kind, _) in fault_cases(graph_of(case), quick).items():
            kinds[(gname, label)] = kind
    rows = []
    for part, ds in stores.items():
        table = runs_table(ds)
        n = int(ds.sizes["vehicle"])
        per = {k: ds[k].values for k in ("J_r", "J_alpha", "J_xi", "unreachable_s",
                                         "vehicle_failed") if k in ds}  # fmt: skip
        fixed_graph = None
        if part.startswith("faults_"):
            fixed_graph = next(g for g in graphs if safe_name(g) == part[len("faults_") :])
        elif part != "ideal" and "graph" not in table:
            fixed_graph = next(iter(graphs))
        for run, r in table.iterrows():
            graph = fixed_graph or r.get("graph", "thesis tree")
            row = {
                "part": part,
                "graph": graph,
                "correction": bool(r["correction.enabled"]),
                "status": r["status"],
            }
            if part == "ideal":
                row.update(label="ideal", x=0.0)
            elif part.startswith("faults_"):
                row.update(label=r["fault"], kind=kinds[(graph, r["fault"])])
            else:
                key = {"delay": "links.delay", "jitter": "links.delay",
                       "period": "links.send_every", "loss": "links.loss",
                       "bursts": "links.loss"}[part]  # fmt: skip
                label = r[key]
                value = tomllib.loads(f"v = {label}")["v"] if isinstance(label, str) else label
                row.update(label=str(label), x=figure_x(part, value), value=value)
            if r["status"] in ("finished", "limits infeasible"):
                row.update(
                    J_total=float(r["J_total"]),
                    final_alpha_lag=float(r["lag_alpha"]),
                    J_alpha=float(np.nansum(per["J_alpha"][run])),
                    J_xi=float(np.nansum(per["J_xi"][run])) if "J_xi" in per else 0.0,
                    J_r=[float(v) for v in per["J_r"][run][:n]],
                    unreachable_s=(
                        [float(v) for v in per["unreachable_s"][run]]
                        if "unreachable_s" in per and np.isfinite(per["unreachable_s"][run]).all()
                        else [0.0] * n
                    ),
                    failed=(
                        [i + 1 for i, f in enumerate(per["vehicle_failed"][run]) if f == 1]
                        if "vehicle_failed" in per
                        else []
                    ),
                )
            rows.append(row)
    return rows


# --------------------------------------------------------------------------
# row queries


def graphs_of(rows):
    return sorted({r["graph"] for r in rows}, key=lambda g: (g != "thesis tree", g))


def baseline_row(rows, graph, corr):
    """The 10 ms run (delay 0) of a graph: the reference of every other condition."""
    return next(
        r
        for r in rows
        if r["part"] == "delay" and r["graph"] == graph and r["correction"] == corr
        and r["x"] == 1e3 * T and "J_total" in r
    )  # fmt: skip


def ideal_row(rows, corr):
    return next((r for r in rows if r["part"] == "ideal" and r["correction"] == corr), None)


def _pct(new, old):
    return 100.0 * (new / old - 1.0) if old else float("nan")


def survivor_totals(row, base=None):
    """J_total of the vehicles that did not fail, in the faulted run (and in ``base``)."""
    failed = set(row.get("failed") or [])
    keep = [k for k in range(len(row["J_r"])) if k + 1 not in failed]
    mine = sum(row["J_r"][k] for k in keep)
    return mine, (sum(base["J_r"][k] for k in keep) if base else float("nan"))


def find_row(rows, graph, corr, part, label=None, x=None):
    for r in rows:
        if (r["graph"], r["correction"], r["part"]) == (graph, corr, part) and "J_total" in r:
            if (label is None or r["label"] == label) and (x is None or math.isclose(r["x"], x)):
                return r
    return None


# --------------------------------------------------------------------------
# findings and summary


def _isomorphic_to_thesis(graph) -> bool:
    """The graph is the thesis tree relabelled (isomorphic, the virtual leader matched)."""
    import networkx as nx

    from formation_blocks import THESIS_TREE

    def nx_graph(g):
        out = g.to_networkx(include_leader=True)
        nx.set_node_attributes(out, {node: node == "VL" for node in out.nodes}, "vl")
        return out

    return nx.is_isomorphic(nx_graph(graph), nx_graph(THESIS_TREE),
                            node_match=lambda a, b: a["vl"] == b["vl"])  # fmt: skip


def _condition(row) -> str:
    """A run's condition in words (``bursts, mean 50 %``)."""
    what = {"delay": "latency {:.0f} ms", "jitter": "jitter, mean {:.0f} ms",
            "period": "period {:.0f} ms", "loss": "loss {:.0f} %",
            "bursts": "bursts, mean {:.0f} %"}.get(row["part"])  # fmt: skip
    return what.format(row["x"]) if what else row["label"]


def _span(values, unit: str = "", fmt: str = "{:+.0f}") -> str:
    lo, hi = (fmt.format(v) + unit for v in values)
    return lo if lo == hi else f"{lo} to {hi}"


def study_findings(rows, graphs, margin) -> dict:
    """The numbers the verdict quotes, per graph and correction setting."""
    from formation_blocks.network.delay_margin import _modes

    out: dict = {"graphs": {}}
    for g, graph in graphs:
        mu = float(np.max(np.abs(_modes(graph))))
        per = {"max_abs_mu": mu, "time_constant_over_latency": 1 / -np.log(mu),
               "edges": [list(e) for e in graph.edges], "vl_links": graph.leaders,
               "thesis_tree_relabelled": g != "thesis tree" and _isomorphic_to_thesis(graph)}  # fmt: skip
        for corr in (True, False):
            base = baseline_row(rows, g, corr)
            side = {"J_total_10ms": base["J_total"], "J_alpha_10ms": base["J_alpha"],
                    "J_xi_10ms": base["J_xi"]}  # fmt: skip
            for part in ("delay", "jitter", "period", "loss", "bursts"):
                sel = [r for r in rows if r["part"] == part and r["graph"] == g
                       and r["correction"] == corr and "J_total" in r]  # fmt: skip
                if not sel:
                    continue
                worst = max(sel, key=lambda r: r["x"])
                side[part] = {
                    "x": worst["x"], "label": worst["label"],
                    "J_total": worst["J_total"], "J_alpha": worst["J_alpha"],
                    "J_xi": worst["J_xi"],
                    "J_total_change_pct": _pct(worst["J_total"], base["J_total"]),
                    "J_alpha_change_pct": _pct(worst["J_alpha"], base["J_alpha"]),
                    "J_xi_ratio": worst["J_xi"] / base["J_xi"] if base["J_xi"] else None,
                }  # fmt: skip
            faults = {}
            nofault = find_row(rows, g, corr, f"faults_{safe_name(g)}", "no fault")
            for r in rows:
                if r["part"] != f"faults_{safe_name(g)}" or r["correction"] != corr:
                    continue
                if r["label"] == "no fault" or "J_total" not in r:
                    continue
                mine, before = survivor_totals(r, nofault)
                faults[r["label"]] = {
                    "kind": r["kind"], "J_total": r["J_total"], "J_alpha": r["J_alpha"],
                    "J_xi": r["J_xi"], "J_total_survivors": mine,
                    "J_total_survivors_no_fault": before,
                    "J_xi_no_fault": nofault["J_xi"],
                    "cut_off": {str(i + 1): s for i, s in enumerate(r["unreachable_s"]) if s > 0},
                    "failed": r["failed"],
                }  # fmt: skip
            side["faults"] = faults
            per["with" if corr else "without"] = side
        out["graphs"][g] = per
    net = [r for r in rows if r["part"] in ("delay", "jitter", "period", "loss", "bursts")]
    changes, bursts, ratios = [], [], []
    for r in net:
        if "J_total" not in r:
            continue
        b = baseline_row(rows, r["graph"], r["correction"])
        (bursts if r["part"] == "bursts" else changes).append(_pct(r["J_total"], b["J_total"]))
        ratios.append(r["J_xi"] / b["J_xi"])
    out["network_runs"] = {
        "runs": len(net),
        "diverged": sum(r["status"] == "diverged" for r in net),
        "failed": sum(r["status"] == "failed" for r in net),
        "J_total_change_pct": [min(changes), max(changes)],
        "bursts_J_total_change_pct": [min(bursts), max(bursts)] if bursts else [0.0, 0.0],
        "J_xi_ratio_max": max(ratios),
    }
    ideal = {c: ideal_row(rows, c) for c in (True, False)}
    with_corr = [r for r in rows if r["correction"] and "J_alpha" in r and r["part"] != "ideal"]
    ref = ideal[True]["J_alpha"]
    out["J_alpha_with_correction"] = {
        "ideal": ref,
        "ideal_final_alpha_lag": ideal[True]["final_alpha_lag"],
        "runs": len(with_corr),
        "same": sum(abs(r["J_alpha"] - ref) < 0.01 for r in with_corr),
        "lower": [f"{r['graph']}: {_condition(r)}" for r in with_corr
                  if abs(r["J_alpha"] - ref) >= 0.01],
    }  # fmt: skip
    link, leaf, cut = [], [], []
    for g in out["graphs"]:
        for side in ("with", "without"):
            for label, v in out["graphs"][g][side]["faults"].items():
                ratio = v["J_xi"] / v["J_xi_no_fault"]
                if v["kind"] == "link":
                    link.append((ratio, len(v["cut_off"]), label, v["J_total"]))
                elif label.startswith("leaf"):
                    leaf.append((ratio, side, _pct(v["J_total_survivors"],
                                                   v["J_total_survivors_no_fault"])))  # fmt: skip
                else:
                    cut.append((ratio, len(v["cut_off"])))

    def span(values):
        return [min(values), max(values)] if values else [float("nan")] * 2

    out["link_faults"] = {
        "J_xi_ratio": span([x[0] for x in link]),
        "cut_off": span([x[1] for x in link]),
        "vl_lost_J_total": span([x[3] for x in link if x[2].startswith("VL link lost")]),
    }
    out["vehicle_faults"] = {
        "leaf_J_xi_ratio": span([x[0] for x in leaf]),
        "leaf_survivors_pct": {
            s: span([x[2] for x in leaf if x[1] == s]) for s in ("with", "without")
        },  # fmt: skip
        "cut_J_xi_ratio": span([x[0] for x in cut]),
        "cut_cut_off": span([x[1] for x in cut]),
    }
    out["ideal"] = {
        ("with" if c else "without"): (r or {}).get("J_total") for c, r in ideal.items()
    }
    return out


def _table(rows, graphs, part, values, head) -> list[str]:
    lines = ["| graph | correction | " + " | ".join(head) + " |",
             "|---|---|" + "---|" * len(head)]  # fmt: skip
    for g, _ in graphs:
        for corr in (True, False):
            cells = []
            for p, v in values:
                r = baseline_row(rows, g, corr) if p == "base" else find_row(rows, g, corr, p, x=v)
                cells.append("-" if r is None else
                             f"{r['J_total']:.1f} / {r['J_alpha']:.2f} / {r['J_xi']:.2f}")  # fmt: skip
            lines.append(f"| {g} | {'on' if corr else 'off'} | " + " | ".join(cells) + " |")
    return lines


def summary_markdown(rows, graphs, margin, f, total) -> str:
    xs = {p: sorted({r["x"] for r in rows if r["part"] == p}) for p in
          ("delay", "jitter", "period", "loss", "bursts")}  # fmt: skip
    ideal = f["ideal"]
    lines = [
        "# Network study: the thesis's robustness claims, measured",
        "",
        f"{total} runs of the 12-s thesis experiment (line of six, trajectory (5.5)-(5.10)) "
        "in one sweep per part (`<part>/results.zarr`, each with its own `summary.md` and "
        "`figures/`). Networked runs use 10 ms rounds; a delay d adds d rounds to the one "
        "every sampled link has (latency (1 + d) x 10 ms). Loss: the receiver holds the last "
        "value; seed 1. Faults act by silence: receivers drop a neighbour after the links' "
        "timeout (latency + 20 rounds).",
        "",
        "Three measures, each summed over the six vehicles: **J_total** (5.14), each vehicle "
        "against its *own* desired position (ERRATA C9); **J_alpha** (5.11, ERRATA E8), the "
        "heading error against the commanded alpha^r; **J_xi** = int_0.5^12 ||xi_c - xi_i||_1 "
        "(positions), how far each vehicle's frame lags the controlled reference: what the "
        "network is directly responsible for (zero with ideal links).",
        "",
        f"Ideal links (ERRATA C4): J_total {ideal['with']:.1f} with correction, "
        f"{ideal['without']:.1f} without (the thesis numbers).",
        "",
        "Graphs (edges; VL link): "
        + "; ".join(
            f"{g}: {', '.join(f'{a}-{b}' for a, b in v['edges'])}; VL-{', '.join(map(str, v['vl_links']))}"
            + (
                " (the thesis tree relabelled: the same numbers up to the vehicle numbering)"
                if v["thesis_tree_relabelled"]
                else ""
            )
            for g, v in f["graphs"].items()
        )
        + ".",
        "",
        "## The claims",
        "",
        '* Abstract: the framework is "robust to changes in the communication network".',
        '* Chapter 6: "the robustness to agent failures is given compared to a centralized '
        'solution"; also: "the communication network is assumed to be free of delays, '
        'without data losses".',
        "",
        "Table cells: J_total [m s] / J_alpha [rad s] / J_xi [m s].",
        "",
        "## Delay",
        "",
    ]
    lines += _table(rows, graphs, "delay", [("delay", x) for x in xs["delay"]],
                    [f"{x:.0f} ms" for x in xs["delay"]])  # fmt: skip
    lines += ["", "### Delay margin (exact lifted map)", ""]
    for g, _ in graphs:
        m, mu = margin[g], f["graphs"][g]["max_abs_mu"]
        lines.append(
            f"* {g}: max|mu(W)| = {mu:.4f}; rho(F_d) = {m['radius'][0]:.4f} at 10 ms, "
            f"{m['radius'][-1]:.4f} at 100 ms: stable for every delay (no finite margin). "
            f"Slowest consensus time constant {m['time_constant'][0] * 1e3:.0f} ms at 10 ms, "
            f"{m['time_constant'][-1]:.2f} s at 100 ms (= latency / -ln max|mu| = "
            f"{1 / -np.log(mu):.1f} x latency)."
        )
    lines += ["", "## Jitter and per-link period", ""]
    lines += _table(rows, graphs, "jitter", [("base", None)] + [("jitter", x) for x in
                    xs["jitter"]], ["10 ms"] + [f"jitter, mean {x:.0f} ms" for x in
                                                xs["jitter"]])  # fmt: skip
    lines += [""]
    lines += _table(rows, graphs, "period", [("period", x) for x in xs["period"]],
                    [f"period {x:.0f} ms" for x in xs["period"]])  # fmt: skip
    lines += ["", "Jitter: each packet's extra delay uniform on {0..hi} rounds, packets may "
              "overtake (the receiver keeps the freshest). Period: `links.send_every` = k, "
              "each link sends every k-th round and the receiver holds in between.", "",
              "## Packet loss", ""]  # fmt: skip
    lines += _table(rows, graphs, "loss", [("base", None)] + [("loss", x) for x in xs["loss"]
                    if x > 0] + [("bursts", x) for x in xs["bursts"]],
                    ["0 %"] + [f"{x:.0f} %" for x in xs["loss"] if x > 0] +
                    [f"bursts, mean {x:.0f} %" for x in xs["bursts"]])  # fmt: skip
    for title, kind in (("Link failures", "link"), ("Vehicle failures", "vehicle")):
        lines += ["", f"## {title}", "",
                  "| graph | fault | correction | J_total | J_total of the survivors "
                  "(no fault) | J_xi (no fault) [m s] | cut off from the leader (vehicle: s) |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for g, _ in graphs:
            for corr in (True, False):
                side = f["graphs"][g]["with" if corr else "without"]["faults"]
                for label, v in side.items():
                    if v["kind"] != kind:
                        continue
                    cut = ", ".join(f"{k}: {s:.1f}" for k, s in v["cut_off"].items()) or "-"
                    surv = (f"{v['J_total_survivors']:.1f} ({v['J_total_survivors_no_fault']:.1f})"
                            if v["failed"] else "-")  # fmt: skip
                    lines.append(
                        f"| {g} | {label} | {'on' if corr else 'off'} | {v['J_total']:.1f} | "
                        f"{surv} | {v['J_xi']:.2f} ({v['J_xi_no_fault']:.2f}) | {cut} |"
                    )
    lines += ["", "## Verdict", ""] + _verdict(f, graphs, margin)
    lines += ["", "## Figures", ""] + [f"![{p}]({p})" for p in PRODUCTS if p.endswith(".png")]
    return "\n".join(lines)


def _verdict(f, graphs, margin) -> list[str]:
    out = []
    for g, _ in graphs:
        for corr in (True, False):
            s = f["graphs"][g]["with" if corr else "without"]
            parts = []
            for part, what in (("delay", "latency"), ("jitter", "jitter (mean latency)"),
                               ("period", "link period"), ("loss", "Bernoulli loss"),
                               ("bursts", "burst loss")):  # fmt: skip
                if part not in s:
                    continue
                w = s[part]
                unit = "%" if part in ("loss", "bursts") else "ms"
                ratio = f"{w['J_xi_ratio']:.1f}x" if w["J_xi_ratio"] else "-"
                parts.append(f"{what} {w['x']:.0f} {unit}: J_total {w['J_total_change_pct']:+.0f} "
                             f"%, J_alpha {w['J_alpha_change_pct']:+.0f} %, J_xi {ratio}")  # fmt: skip
            out.append(f"* {g}, correction {'on' if corr else 'off'}, against lossless 10 ms "
                       f"links (J_total {s['J_total_10ms']:.1f}, J_xi {s['J_xi_10ms']:.2f} m s): "
                       + "; ".join(parts) + ".")  # fmt: skip
    g = graphs[0][0]
    th = f["graphs"][g]
    on, off = th["with"], th["without"]
    net = f["network_runs"]
    stable = "no run diverged" if not net["diverged"] else f"{net['diverged']} runs diverged"
    holds = "the claim holds" if not net["diverged"] else "see the diverged runs"
    out.append(
        f"* **Delay and loss, stability: {holds}.** The networked consensus is stable "
        "for every constant delay (rho(F_d) = max(e^-kappa T, max|mu|^(1/(1+d))) < 1 on any "
        "graph linked to the leader; no finite delay margin), and of the "
        f"{net['runs']} runs of the delay, jitter, period and loss sweeps {stable}. It costs "
        "speed: the slowest mode's time constant is "
        f"{th['time_constant_over_latency']:.1f} x the latency on the thesis tree "
        f"({margin[g]['time_constant'][-1]:.2f} s at 100 ms)."
    )
    if "delay" in on and "delay" in off:
        out.append(
            "* **Delay and loss, performance: J_total hides most of the cost.** Over every "
            "graph, delay, jitter, link period and Bernoulli loss change J_total by "
            f"{net['J_total_change_pct'][0]:+.0f} % to {net['J_total_change_pct'][1]:+.0f} % "
            f"against 10 ms lossless links, while J_xi, the vehicles' lag behind the controlled "
            f"reference, grows up to {net['J_xi_ratio_max']:.1f}x (thesis tree at "
            f"{on['delay']['x']:.0f} ms: {on['delay']['J_xi_ratio']:.1f}x with correction, "
            f"{off['delay']['J_xi_ratio']:.1f}x without). J_total compares each vehicle with "
            "its own desired position, which follows its own late xi_i: a slow network asks "
            "the vehicles for less, and J_total can even fall. Loss in bursts is the exception "
            f"J_total sees: {net['bursts_J_total_change_pct'][0]:+.0f} % to "
            f"{net['bursts_J_total_change_pct'][1]:+.0f} %. Judged by J_total the thesis's "
            "claim mostly holds; judged by how far the formation is from where the leader puts "
            "it (J_xi) it degrades steadily with latency and loss."
        )
        ja = f["J_alpha_with_correction"]
        lower = ", ".join(ja["lower"][:6]) + (" ..." if len(ja["lower"]) > 6 else "")
        out.append(
            "* **J_alpha cannot measure the network with the correction on.** The controlled "
            "reference does not turn at all there (final alpha lag "
            f"{ja['ideal_final_alpha_lag']:.4f} rad = the whole pi/2 turn, ideal links), so "
            "J_alpha = 6 x int |alpha^r - alpha_c| dt = "
            f"{ja['ideal']:.2f} rad s whatever the network: {ja['same']} of {ja['runs']} runs "
            "with correction have that value to 0.01 rad s"
            + (
                f"; the others ({lower}) are runs where the network made vehicles turn "
                "without the reference"
                if ja["lower"]
                else ""
            )  # fmt: skip
            + ". Without correction J_alpha grows with latency: "
            f"{off['J_alpha_10ms']:.2f} rad s at 10 ms, {off['delay']['J_alpha']:.2f} at "
            f"{off['delay']['x']:.0f} ms on the thesis tree "
            f"({off['delay']['J_alpha_change_pct']:+.0f} %)."
        )
    for corr in (True, False):
        side = th["with" if corr else "without"]["faults"]
        for label, v in side.items():
            cut = ", ".join(v["cut_off"]) or "none"
            if v["kind"] == "link":
                out.append(
                    f"* Link fault '{label}' (thesis tree, correction {'on' if corr else 'off'}): "
                    f"J_total {v['J_total']:.1f}, J_xi {v['J_xi']:.1f} vs {v['J_xi_no_fault']:.2f} "
                    f"m s without the fault; cut off from the leader: {cut}."
                )
            else:
                out.append(
                    f"* Vehicle fault '{label}' (thesis tree, correction "
                    f"{'on' if corr else 'off'}): J_total of the five survivors "
                    f"{v['J_total_survivors']:.1f} vs {v['J_total_survivors_no_fault']:.1f} "
                    f"without the fault ({_pct(v['J_total_survivors'], v['J_total_survivors_no_fault']):+.0f} %); "
                    f"J_xi {v['J_xi']:.1f} vs {v['J_xi_no_fault']:.2f} m s; cut off: {cut}."
                )  # fmt: skip
    lf, vf = f["link_faults"], f["vehicle_faults"]
    out.append(
        "* **Links: the claim 'robust to changes in the communication network' does not hold "
        "for a tree.** A tree has no redundant path: one failed edge, or the leader's only "
        "link to the virtual leader, cuts vehicles off the reference; they hold their frame "
        f"(dxi = 0) and the formation tears: over every graph J_xi grows "
        f"{_span(lf['J_xi_ratio'], 'x', '{:.1f}')}, and {_span(lf['cut_off'], '', '{:.0f}')} of the six "
        "vehicles are cut off for a while. J_total again misleads: with the VL link lost it "
        f"falls to {lf['vl_lost_J_total'][0]:.1f}-{lf['vl_lost_J_total'][1]:.1f} m s (nobody "
        "flies the manoeuvre after 6 s, so nobody has anything to track). The virtual leader "
        "hands its link to the nearest survivor only when a *vehicle* fails, not when the link "
        "itself does (random VL-link failures warn). It needs a graph with redundant paths."
    )
    out.append(
        "* **Vehicles: the agent-failure claim holds for leaves (at a price with the "
        "correction) and fails for cut vertices.** A failed leaf is forgotten (its extent "
        "leaves zeta within timeout + diameter rounds) and nobody is cut off; the survivors' "
        f"J_total changes by {_span(vf['leaf_survivors_pct']['with'], ' %')} with correction "
        f"and {_span(vf['leaf_survivors_pct']['without'], ' %')} without, and their J_xi "
        f"does not grow (ratio {_span(vf['leaf_J_xi_ratio'], '', '{:.2f}')}). A failed cut "
        f"vertex cuts {_span(vf['cut_cut_off'], '', '{:.0f}')} vehicles behind it off the "
        f"reference: J_xi grows {_span(vf['cut_J_xi_ratio'], 'x', '{:.1f}')}, "
        "while J_total of the survivors hardly changes or falls (the cut-off vehicles track "
        "their own frozen frame). The failed vehicle's mode (hover, fall, leave) changes only "
        "its own J: nothing in the model lets it disturb the others physically."
    )
    return out
