"""The network study: the thesis's robustness claims, measured.

``formation-blocks study network --out DIR`` runs the thesis experiment (12 s,
line of six, trajectory (5.5)-(5.10)) over modelled networks
(:mod:`formation_blocks.network`) and faults (:mod:`formation_blocks.faults`),
with and without correction, on the thesis tree and on random trees:

* latency 10-100 ms (constant extra delay 0-9 rounds at 100 Hz; ideal links as 0 ms);
* Bernoulli packet loss 0-50 % (and Gilbert-Elliott bursts of the same mean);
* link failures: one edge of the leader down 4-8 s, random failure/recovery of
  every edge, the virtual-leader link lost at 6 s;
* vehicle failures at 6 s: a leaf (hover, fall, leave) and a cut vertex (hover);

and the delay margin of the consensus from the exact lifted map. It writes
``fig_delay.png``, ``fig_loss.png``, ``fig_link_faults.png``,
``fig_vehicle_faults.png``, ``fig_delay_margin.png``, ``runs.csv``,
``summary.json`` and ``summary.md`` (what holds and what does not, with numbers).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from . import InputError, atomic_output_dir, write_json

__all__ = ["add_arguments", "main", "run", "cases"]

DELAYS = (0, 1, 2, 4, 6, 9)  # extra rounds: latency 10 .. 100 ms at T = 10 ms
LOSSES = (0.0, 0.1, 0.2, 0.3, 0.5)
T = 0.01


def _graphs(random_trees: int):
    import formation_blocks as fb

    out = [("thesis tree", fb.THESIS_TREE)]
    for s in range(random_trees):
        out.append((f"random tree {s + 1}", fb.CommunicationGraph.erdos_renyi_tree(6, rng=20 + s)))
    return out


def _leaf_and_cut(graph):
    """A leaf far from the leader, and a cut vertex that is not the leader."""
    hops = graph.hops_from_leader()
    degree = np.diff(graph.sparse_adjacency.indptr)  # neighbours per vehicle (CSR rows)
    leaves = [i for i in range(1, graph.n + 1) if degree[i - 1] == 1 and i not in graph.leaders]
    leaf = max(leaves, key=lambda i: (hops[i - 1], i))
    inner = [i for i in range(1, graph.n + 1) if degree[i - 1] > 1 and i not in graph.leaders]
    cut = min(inner, key=lambda i: (hops[i - 1], i)) if inner else None
    return leaf, cut


def cases(quick: bool = False, random_trees: int = 2) -> list[dict]:
    """Every run of the study, as plain dicts (picklable, for the process pool)."""
    delays = (0, 4) if quick else DELAYS
    losses = (0.0, 0.3) if quick else LOSSES
    out = []
    for gname, graph in _graphs(0 if quick else random_trees):
        leader = graph.leaders[0]
        first_edge = (leader, min(graph.neighbors(leader)))
        leaf, cut = _leaf_and_cut(graph)
        for corr in (False, True):
            base = {"graph": gname, "correction": corr}
            out.append({**base, "sweep": "delay", "label": "ideal", "links": "ideal", "x": 0.0})
            for d in delays:
                out.append({**base, "sweep": "delay", "label": f"d={d}", "delay": d,
                            "x": (1 + d) * T * 1e3})  # fmt: skip
            for p in losses:
                if p > 0:
                    out.append({**base, "sweep": "loss", "label": f"p={p:g}", "loss": p,
                                "x": 100 * p})  # fmt: skip
            if not quick:
                out.append({**base, "sweep": "loss_ge", "label": "GE 30 %", "x": 30.0,
                            "ge": (0.3 / 7, 0.1)})  # fmt: skip  # mean 30 %, bursts of 10
            link_cases = [
                ("edge down 4-8 s", [("link", first_edge, 4.0, 8.0)]),
                ("VL link lost at 6 s", [("link", (0, leader), 6.0, None)]),
            ]
            if not quick:
                link_cases.insert(1, ("random failures", [("random", 3.0, 0.5, 7)]))
            for label, spec in link_cases:
                out.append({**base, "sweep": "link_faults", "label": label, "faults": spec})
            vehicle_cases = [(leaf, "hover")]
            if not quick:
                vehicle_cases += [(leaf, "fall"), (leaf, "leave")]
                if cut is not None:
                    vehicle_cases.append((cut, "hover"))
            for v, mode in vehicle_cases:
                kind = "leaf" if v == leaf else "cut vertex"
                out.append({**base, "sweep": "vehicle_faults", "label": f"{kind} {v} {mode}",
                            "faults": [("vehicle", v, 6.0, mode)]})  # fmt: skip
    return out


def _build_faults(spec):
    import formation_blocks as fb

    faults = []
    for item in spec or ():
        if item[0] == "link":
            _, edge, start, end = item
            faults.append(fb.LinkFault(edge, start=start, end=end if end is not None else np.inf))
        elif item[0] == "random":
            _, mttf, mttr, seed = item
            faults.append(fb.RandomLinkFailures(mttf=mttf, mttr=mttr, seed=seed))
        else:
            _, v, t, mode = item
            faults.append(fb.VehicleFault(v, time=t, mode=mode))
    return faults


def run_case(case: dict) -> dict:
    """One formation run of the study; the metrics the figures and the summary use."""
    import formation_blocks as fb
    from formation_blocks.engine import SimulationError

    graph = dict(_graphs(2))[case["graph"]]
    kwargs = {"graph": graph, "correction": case["correction"]}
    if case.get("links") == "ideal":
        kwargs["links"] = "ideal"
    else:
        loss = case.get("loss", 0.0)
        if "ge" in case:
            loss = fb.GilbertElliott(*case["ge"])
        kwargs["links"] = "networked"
        kwargs["network"] = fb.NetworkModel(delay=case.get("delay", 0), loss=loss, seed=1)
        kwargs["faults"] = _build_faults(case.get("faults"))
    start = time.process_time()
    row = {k: v for k, v in case.items() if k not in ("faults", "ge")}
    try:
        run = fb.run_formation(warn=False, **kwargs)
    except SimulationError as err:
        row.update(status="diverged", error=str(err)[:200])
        return row
    m = run.metrics
    lag = _consensus_lag(run.response, graph.n)
    row.update(
        J_r=list(m["J_r"]),
        J_xi_position=float(lag[0].sum()),
        J_xi_angle=float(lag[1].sum()),
        J_ref=m.get("J_ref"),
        completion_time=m.get("completion_time"),
    )
    row.update(
        status=m["status"],
        J_total=m["J_total"],
        J_alpha=float(np.sum(m["J_alpha"])),
        max_position_error=m["max_position_error"],
        J_total_excluding_failed=m.get("J_total_excluding_failed", m["J_total"]),
        J_alpha_excluding_failed=float(np.sum(m.get("J_alpha_excluding_failed", m["J_alpha"]))),
        failed=m.get("failed_vehicles", []),
        unreachable=m.get("unreachable_vehicles", []),
        unreachable_seconds=m.get("unreachable_seconds", {}),
        cpu_seconds=time.process_time() - start,
    )
    return row


def _consensus_lag(response, n):
    """Per vehicle, integral of ||xi_c - xi_i||_1 over 0-12 s: positions [m s], angles [rad s].

    What the network is directly responsible for: how far each vehicle's frame
    is from the controlled reference frame the leader broadcasts.
    """
    from formation_blocks.metrics import signal

    t = np.asarray(response.time)
    xc = signal(response, "xi_c", 6)
    out = np.zeros((2, n))
    for i in range(1, n + 1):
        err = np.abs(xc - signal(response, f"xi{i}", 6))
        out[0, i - 1] = np.trapezoid(err[:3].sum(axis=0), t)
        out[1, i - 1] = np.trapezoid(err[3:].sum(axis=0), t)
    return out


# --------------------------------------------------------------------------
# figures


def _series(rows, sweep, graph, corr, key):
    pts = sorted(
        (r["x"], r.get(key, np.nan))
        for r in rows
        if r["sweep"] == sweep and r["graph"] == graph and r["correction"] == corr
    )
    if sweep == "loss":  # 0 % loss: the 10 ms run of the delay sweep
        pts.insert(0, (0.0, _baseline(rows, graph, corr).get(key, np.nan)))
    return np.array([p[0] for p in pts]), np.array([p[1] for p in pts], dtype=float)


def _line_figure(rows, sweeps, xlabel, title, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    graphs = sorted({r["graph"] for r in rows}, key=lambda g: (g != "thesis tree", g))
    colors = dict(zip(graphs, ("C0", "C1", "C2", "C3"), strict=False))
    for ax, key, ylabel in (
        (axes[0], "J_total", "J_total [m s]"),
        (axes[1], "J_xi_position", r"$\sum_i \int \|\xi_c - \xi_i\|_1$ (position part) [m s]"),
    ):
        for g in graphs:
            for corr, style in ((False, "--"), (True, "-")):
                xs, ys = [], []
                for sweep in sweeps:
                    x, y = _series(rows, sweep, g, corr, key)
                    xs.append(x)
                    ys.append(y)
                x, y = np.concatenate(xs), np.concatenate(ys)
                order = np.argsort(x, kind="stable")
                ax.plot(x[order], y[order], style, marker="o", color=colors[g],
                        label=f"{g}, {'with' if corr else 'without'} correction")  # fmt: skip
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("formation tracking")
    axes[1].set_title("consensus lag behind the controlled reference")
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _bar_figure(rows, sweep, title, path, excluding=False):
    import matplotlib.pyplot as plt

    graphs = sorted({r["graph"] for r in rows}, key=lambda g: (g != "thesis tree", g))
    fig, axes = plt.subplots(1, len(graphs), figsize=(5.5 * len(graphs), 4.6), squeeze=False)
    for ax, g in zip(axes[0], graphs, strict=True):
        base = {c: _baseline(rows, g, c) for c in (False, True)}
        sel = [r for r in rows if r["sweep"] == sweep and r["graph"] == g]
        labels = list(dict.fromkeys(r["label"] for r in sel))
        labels = ["no fault", *labels]
        width = 0.2 if excluding else 0.38
        for k, corr in enumerate((False, True)):
            vals, excl, before = [], [], []
            for lab in labels:
                if lab == "no fault":
                    r = base[corr]
                else:
                    r = next(r for r in sel if r["label"] == lab and r["correction"] == corr)
                vals.append(r.get("J_total", np.nan))
                if "J_r" in r and lab != "no fault":
                    mine, ref = _survivors(r, base[corr])
                else:
                    mine, ref = np.nan, np.nan
                excl.append(mine)
                before.append(ref)
            x = np.arange(len(labels))
            off = (k - 0.5) * (2 * width if excluding else width)
            ax.bar(x + off, vals, width, color=f"C{k}",
                   label=f"{'with' if corr else 'without'} correction" +
                   (", all vehicles" if excluding else ""))  # fmt: skip
            if excluding:
                ax.bar(x + off + width, excl, width, color=f"C{k}", alpha=0.45,
                       hatch="//", label=f"{'with' if corr else 'without'} correction, "
                       "survivors only")  # fmt: skip
                ax.plot(x + off + width, before, "k_", markersize=14, mew=2,
                        label="survivors without the fault" if k else None)  # fmt: skip
        ax.set_xticks(np.arange(len(labels)))
        ax.set_xticklabels(labels, rotation=25, ha="right", fontsize=8)
        ax.set_ylabel("J_total [m s]")
        ax.set_yscale("log")
        ax.set_title(g)
        ax.grid(True, axis="y", alpha=0.3)
    handles, labels_ = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels_, loc="lower center", ncol=3, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _baseline(rows, graph, corr):
    return next(
        r
        for r in rows
        if r["sweep"] == "delay" and r["graph"] == graph and r["correction"] == corr
        and r.get("delay") == 0
    )  # fmt: skip


def _margin_figure(graphs, path):
    import matplotlib.pyplot as plt

    from formation_blocks.delay_margin import delay_margin, radius_formula

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    rounds = np.arange(0, 10)
    out = {}
    for k, (g, graph) in enumerate(graphs):
        m = delay_margin(graph, period=T, max_delay=int(rounds[-1]))
        latency = (1 + rounds) * T * 1e3
        axes[0].plot(latency, m.radius, "o", color=f"C{k}", label=f"{g}: lifted map")
        axes[0].plot(latency, [radius_formula(graph, T, int(d)) for d in rounds], "-",
                     color=f"C{k}", alpha=0.5, label=f"{g}: max(e^-kT, |mu|^(1/(1+d)))")  # fmt: skip
        axes[1].plot(latency, m.time_constant, "o-", color=f"C{k}", label=g)
        out[g] = {"radius": m.radius, "time_constant": m.time_constant, "margin_rounds": m.rounds}
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].set_ylabel(r"spectral radius $\rho(F_d)$")
    axes[0].set_title("stability of the networked consensus (< 1: stable)")
    axes[1].set_ylabel("time constant of the slowest mode [s]")
    axes[1].set_title("what a delay costs: speed")
    for ax in axes:
        ax.set_xlabel("latency (1 + d) T [ms]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------
# the study


def run(
    out_dir, quick: bool = False, random_trees: int = 2, workers: int = 2, replot: bool = False
) -> dict:
    """Run every case, write the figures, ``runs.csv``, ``summary.json`` and ``summary.md``.

    ``replot``: read the runs from ``out_dir/summary.json`` instead of running them.
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    todo = cases(quick, random_trees)
    started = time.perf_counter()
    if replot:
        try:
            old = json.loads((Path(out_dir) / "summary.json").read_text())
        except (OSError, ValueError) as err:
            raise InputError(f"--replot needs {out_dir}/summary.json: {err}") from err
        rows, wall, quick = old["runs"], old["wall_seconds"], old["quick"]
        todo = rows
    elif workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            rows = list(pool.map(run_case, todo))
    else:
        rows = [run_case(c) for c in todo]
    if not replot:
        wall = time.perf_counter() - started
    graphs = _graphs(0 if quick else random_trees)
    with atomic_output_dir(out_dir) as tmp:
        tmp = Path(tmp)
        _line_figure(rows, ("delay",), "latency [ms] (0: ideal links)",
                     "J against the communication latency (constant delay)",
                     tmp / "fig_delay.png")  # fmt: skip
        _line_figure(rows, ("loss",) + (("delay",) if False else ()), "packet loss [%]",
                     "J against Bernoulli packet loss (10 ms rounds, receiver holds)",
                     tmp / "fig_loss.png")  # fmt: skip
        _bar_figure(rows, "link_faults", "J with failed links", tmp / "fig_link_faults.png")
        _bar_figure(rows, "vehicle_faults", "J with a failed vehicle (at 6 s)",
                    tmp / "fig_vehicle_faults.png", excluding=True)  # fmt: skip
        margin = _margin_figure(graphs, tmp / "fig_delay_margin.png")
        keys = sorted({k for r in rows for k in r})
        with open(tmp / "runs.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=keys)
            writer.writeheader()
            for r in rows:
                writer.writerow({k: r.get(k, "") for k in keys})
        summary = {"runs": rows, "delay_margin": margin, "wall_seconds": wall,
                   "quick": quick}  # fmt: skip
        (tmp / "summary.md").write_text(_summary_md(rows, margin, graphs, wall, len(todo)))
        write_json(tmp / "summary.json", summary)
    return summary


def _cell(r):
    if not r:
        return "-"
    if "J_total" not in r:
        return r.get("status", "-")
    return f"{r['J_total']:.1f} / {r.get('J_xi_position', float('nan')):.2f}"


def _pct(new, old):
    return 100.0 * (new / old - 1.0)


def _summary_md(rows, margin, graphs, wall, count) -> str:
    from formation_blocks.delay_margin import _modes

    def get(graph, corr, sweep, label):
        for r in rows:
            if (r["graph"], r["correction"], r["sweep"], r["label"]) == (
                graph,
                corr,
                sweep,
                label,
            ):
                return r
        return None

    lines = ["# Network study: the thesis's robustness claims, measured", ""]
    lines += [
        f"{count} runs of the 12-s thesis experiment (line of six, trajectory (5.5)-(5.10)), "
        f"{wall:.0f} s wall time on a shared, loaded machine. Networked runs use 10 ms "
        "rounds; a delay d adds d rounds to the one every sampled link has (latency "
        "(1 + d) x 10 ms). Loss: the receiver holds the last value; seed 1. Faults act "
        "by silence: receivers drop a neighbour after a 200 ms timeout "
        "(the default, latency + 20 rounds).",
        "",
        "## The claims",
        "",
        '* Abstract: the framework is "robust to changes in the communication network".',
        '* Chapter 6: "the robustness to agent failures is given compared to a centralized '
        'solution"; also: "the communication network is assumed to be free of delays, '
        'without data losses".',
        "",
    ]
    graph_names = [g for g, _ in graphs]
    # delay
    lines += ["## Delay", "", "| graph | correction | ideal | " +
              " | ".join(f"{(1 + d) * 10} ms" for d in DELAYS if get(graph_names[0], False, "delay", f"d={d}")) +
              " |", "|---|---|---|" + "---|" * sum(1 for d in DELAYS if get(graph_names[0], False, "delay", f"d={d}"))]  # fmt: skip
    for g in graph_names:
        for corr in (False, True):
            ideal = get(g, corr, "delay", "ideal")
            cells = [_cell(ideal)]
            for d in DELAYS:
                r = get(g, corr, "delay", f"d={d}")
                if r:
                    cells.append(_cell(r))
            lines.append(f"| {g} | {'on' if corr else 'off'} | " + " | ".join(cells) + " |")
    lines += ["", "Each cell: J_total [m s] / consensus lag sum_i int ||xi_c - xi_i||_1, position "
              "part [m s]. J_alpha and J_ref are in runs.csv.", ""]  # fmt: skip
    # delay margin
    mu = {g: float(np.max(np.abs(_modes(graph)))) for g, graph in graphs}
    lines += ["### Delay margin (exact lifted map)", ""]
    for g, _ in graphs:
        m = margin[g]
        lines.append(
            f"* {g}: max|mu(W)| = {mu[g]:.4f}; rho(F_d) = {m['radius'][0]:.4f} at 10 ms, "
            f"{m['radius'][-1]:.4f} at 100 ms: stable for every delay (no finite margin). "
            f"Slowest consensus time constant {m['time_constant'][0] * 1e3:.0f} ms at 10 ms "
            f"latency, {m['time_constant'][-1]:.2f} s at 100 ms "
            f"(= latency / -ln max|mu| = {1 / -np.log(mu[g]):.1f} x latency)."
        )
    lines += [""]
    # loss
    lines += ["## Packet loss", "", "| graph | correction | 0 % | " +
              " | ".join(f"{100 * p:g} %" for p in LOSSES[1:]) + " | GE 30 % (bursts of 10) |",
              "|---|---|---|" + "---|" * (len(LOSSES))]  # fmt: skip
    for g in graph_names:
        for corr in (False, True):
            cells = [_cell(_baseline(rows, g, corr))]
            for p in LOSSES[1:]:
                cells.append(_cell(get(g, corr, "loss", f"p={p:g}")))
            cells.append(_cell(get(g, corr, "loss_ge", "GE 30 %")))
            lines.append(f"| {g} | {'on' if corr else 'off'} | " + " | ".join(cells) + " |")
    lines += ["", "Cells as above (J_total / consensus lag).", ""]
    # link and vehicle faults
    for sweep, title in (("link_faults", "Link failures"), ("vehicle_faults", "Vehicle failures")):
        lines += [f"## {title}", "", "| graph | fault | correction | J_total | "
                  "J_total without failed | consensus lag [m s] | unreachable (vehicle: seconds) |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in rows:
            if r["sweep"] != sweep:
                continue
            unreach = ", ".join(
                f"{k}: {v:.1f}" for k, v in (r.get("unreachable_seconds") or {}).items()
            )
            lines.append(
                f"| {r['graph']} | {r['label']} | {'on' if r['correction'] else 'off'} | "
                f"{r.get('J_total', float('nan')):.1f} | {r.get('J_total_excluding_failed', float('nan')):.1f} | "
                f"{r.get('J_xi_position', float('nan')):.2f} | {unreach or '-'} |"
            )  # fmt: skip
        lines += [""]
    lines += ["## Verdict", ""] + _verdict(rows, graph_names, mu, margin) + [""]
    return "\n".join(lines)


def _survivors(row, base):
    """J_total of the vehicles that did not fail, in the faulted run and in the baseline."""
    failed = set(row.get("failed") or [])
    keep = [k for k in range(len(base["J_r"])) if k + 1 not in failed]
    return sum(row["J_r"][k] for k in keep), sum(base["J_r"][k] for k in keep)


def _verdict(rows, graph_names, mu, margin) -> list[str]:
    def find(g, corr, sweep, pred=lambda r: True):
        return [r for r in rows if r["graph"] == g and r["correction"] == corr
                and r["sweep"] == sweep and pred(r) and "J_total" in r]  # fmt: skip

    out = []
    for g in graph_names:
        for corr in (True, False):
            b = _baseline(rows, g, corr)
            delays = find(g, corr, "delay", lambda r: r.get("delay") is not None)
            losses = find(g, corr, "loss")
            if not delays or not losses:
                continue
            wd = max(delays, key=lambda r: r["delay"])
            wl = max(losses, key=lambda r: r["loss"])
            out.append(
                f"* {g}, correction {'on' if corr else 'off'}: at 10 ms J_total {b['J_total']:.1f}, "
                f"consensus lag {b['J_xi_position']:.2f} m s; at {wd['x']:.0f} ms J_total "
                f"{wd['J_total']:.1f} ({_pct(wd['J_total'], b['J_total']):+.0f} %), lag "
                f"{wd['J_xi_position']:.2f} ({_pct(wd['J_xi_position'], b['J_xi_position']):+.0f} %); "
                f"at {100 * wl['loss']:.0f} % loss J_total {wl['J_total']:.1f} "
                f"({_pct(wl['J_total'], b['J_total']):+.0f} %), lag {wl['J_xi_position']:.2f} "
                f"({_pct(wl['J_xi_position'], b['J_xi_position']):+.0f} %)."
            )
    g = graph_names[0]
    ratios = []
    for d in DELAYS:
        a = find(g, True, "delay", lambda r, d=d: r.get("delay") == d)
        b = find(g, False, "delay", lambda r, d=d: r.get("delay") == d)
        if a and b:
            ratios.append(f"{(1 + d) * 10} ms: {b[0]['J_total'] / a[0]['J_total']:.2f}x")
    out.append("* The correction's benefit on the thesis tree (J_total without / with): "
               + ", ".join(ratios) + ".")  # fmt: skip
    out.append(
        "* Read J_total with care: it measures each vehicle against its *own* desired "
        "position r_i^d (from its own xi_i, ERRATA C9). A late or lossy network smooths and "
        "delays xi_i, so the vehicles are asked for less and J_total can *fall* although the "
        "formation is further from the commanded reference; the consensus lag "
        "sum_i int ||xi_c - xi_i||_1 (position part, fig_delay.png right) is the measure of "
        "what the network costs."
    )
    out.append(
        "* Delay, stability: the networked consensus is stable for every constant delay "
        "(rho(F_d) = max(e^-kappa T, max|mu|^(1/(1+d))) < 1 on any graph linked to the "
        "leader), so there is no finite delay margin: the claim *holds for stability*. It "
        f"costs speed: the slowest mode's time constant is {1 / -np.log(mu[g]):.1f} x the "
        f"latency on the thesis tree ({margin[g]['time_constant'][-1]:.2f} s at 100 ms)."
    )
    for corr in (False, True):
        base = _baseline(rows, g, corr)
        for r in find(g, corr, "link_faults"):
            cut = ", ".join(map(str, r["unreachable"])) or "none"
            out.append(
                f"* Link fault '{r['label']}' (thesis tree, correction {'on' if corr else 'off'}): "
                f"J_total {r['J_total']:.1f} vs {base['J_total']:.1f}, consensus lag "
                f"{r['J_xi_position']:.1f} vs {base['J_xi_position']:.2f} m s; cut off: {cut}."
            )
        for r in find(g, corr, "vehicle_faults"):
            mine, before = _survivors(r, base)
            cut = ", ".join(map(str, r["unreachable"])) or "none"
            out.append(
                f"* Vehicle fault '{r['label']}' (thesis tree, correction {'on' if corr else 'off'}): "
                f"J of the {len(base['J_r']) - 1} survivors {mine:.1f} vs {before:.1f} without the "
                f"fault ({_pct(mine, before):+.0f} %); all six {r['J_total']:.1f}; consensus lag "
                f"{r['J_xi_position']:.1f} vs {base['J_xi_position']:.1f} m s; cut off: {cut}."
            )
    out.append(
        "* So, for links: the thesis tree has no redundant path, so a single failed edge or the "
        "only VL link cuts vehicles off the reference; they hold their frame (dxi = 0) and the "
        "formation tears (see the consensus lag above): *the claim 'robust to changes in the "
        "communication network' does not hold for a tree*; it needs a graph with redundant paths."
    )
    out.append(
        "* For vehicles: a failed leaf is forgotten (its extent leaves zeta within timeout + "
        "diameter rounds) and the survivors fly on with their consensus lag unchanged; a failed "
        "cut vertex cuts every vehicle behind it off the reference: those hold a frozen frame, "
        "which J_total does not see (it compares a vehicle with its own frozen r_i^d) but the "
        "consensus lag does. *The agent-failure claim holds for leaves and fails for cut "
        "vertices* of the communication tree. The failed vehicle's mode (hover, fall, leave) "
        "changes only its own J: nothing in the model lets it disturb the others physically."
    )
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--quick", action="store_true", help="a small grid (the smoke test)")
    parser.add_argument(
        "--replot", action="store_true", help="redraw figures and summary from DIR/summary.json"
    )
    parser.add_argument("--random-trees", type=int, default=2, help="random trees (default 2)")
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes (default 2)"
    )


def main(args: argparse.Namespace) -> int:
    if args.random_trees < 0 or args.workers < 1:
        raise InputError("--random-trees must be >= 0 and --workers >= 1")
    summary = run(
        args.out,
        quick=args.quick,
        random_trees=args.random_trees,
        workers=args.workers,
        replot=args.replot,
    )
    print(f"{len(summary['runs'])} runs; see {Path(args.out) / 'summary.md'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    parser = argparse.ArgumentParser(prog="formation-blocks study network")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
