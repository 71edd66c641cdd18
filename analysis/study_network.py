"""The network study: the thesis's robustness claims, measured.

``formation-blocks study network --out DIR`` flies the thesis experiment (12 s,
line of six, trajectory (5.5)-(5.10)) over modelled networks
(:mod:`formation_blocks.network.model`) and faults (:mod:`formation_blocks.network.faults`),
each condition with and without correction, on the thesis tree and on random
trees. It is a set of ordinary sweeps (:mod:`formation_blocks.sweeps.runner`, one
folder each, ``DIR/<part>/results.zarr`` with its own figures and summary):

``ideal``       ideal links (ERRATA C4), the thesis numbers 338.7 / 79.65;
``delay``       constant extra delay 0-9 rounds (latency 10-100 ms at T = 10 ms);
``jitter``      per-packet delay uniform on {0..hi} rounds (``links.delay`` tables);
``period``      per-link period ``links.send_every`` = 1, 2, 5, 10 rounds;
``loss``        Bernoulli packet loss 0-50 %;
``bursts``      Gilbert-Elliott loss (bursts of 10 rounds) of mean 9-50 %;
``faults_<graph>``  one sweep per graph, a named-case axis ``fault``: an edge of
                the leader down 4-8 s, random failure/recovery of every edge, the
                virtual-leader link lost at 6 s, and at 6 s a leaf (hover, fall,
                leave) and a cut vertex (hover) failing.

The graphs are a named-case axis ``graph`` (``graph.kind`` with its seed). The
study then writes, from the stores, ``fig_delay.png``, ``fig_jitter_period.png``,
``fig_loss.png``, ``fig_link_faults.png``, ``fig_vehicle_faults.png``,
``fig_delay_margin.png``, ``findings.json`` and ``summary.md`` (what holds and
what does not, with numbers). ``--resume`` continues an interrupted study; on a
finished one it only redraws.

The design (graphs, fault cases, the sweeps) is :mod:`.study_network_spec`, the
reading of the stores (rows, findings, ``summary.md``) :mod:`.study_network_summary`.
This module runs the sweeps, draws the figures and is the command; it re-exports the
public names of both (``specs``, ``collect`` ...), so ``study_network`` stays the one
import path.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from . import InputError, atomic_output_dir, write_json
from .study_network_spec import (
    BASE,
    BURSTS,
    DELAYS,
    FAIL_TIME,
    JITTER,
    LOSSES,
    P_BG,
    PERIODS,
    PRODUCTS,
    TREE_SEEDS,
    T,
    fault_cases,
    graph_cases,
    graph_of,
    specs,
)
from .study_network_summary import (
    baseline_row,
    collect,
    figure_x,
    find_row,
    graphs_of,
    ideal_row,
    study_findings,
    summary_markdown,
    survivor_totals,
)

__all__ = [
    "BASE",
    "BURSTS",
    "DELAYS",
    "FAIL_TIME",
    "JITTER",
    "LOSSES",
    "PERIODS",
    "PRODUCTS",
    "P_BG",
    "T",
    "TREE_SEEDS",
    "add_arguments",
    "collect",
    "fault_cases",
    "figure_x",
    "find_row",
    "graph_cases",
    "main",
    "run",
    "specs",
]

# --------------------------------------------------------------------------
# figures

METRIC_AXES = (
    ("J_total", "J_total (5.14) [m s]", "formation tracking"),
    ("J_alpha", r"$\sum_i J_{\alpha,i}$ (5.11) [rad s]", "heading consensus"),
    ("J_xi", r"$\sum_i \int \|\xi_c - \xi_i\|_1$, positions [m s]",
     "lag behind the controlled reference"),
)  # fmt: skip


def _line_figure(rows, parts, xlabel, title, path, ideal=False):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    graphs = graphs_of(rows)
    colors = dict(zip(graphs, ("C0", "C1", "C2", "C3", "C4"), strict=False))
    markers = ("o", "s", "^", "D")
    for ax, (key, ylabel, sub) in zip(axes, METRIC_AXES, strict=True):
        for g in graphs:
            for corr, style in ((True, "-"), (False, "--")):
                for k, part in enumerate(parts):
                    pts = sorted(
                        (r["x"], r[key])
                        for r in rows
                        if r["part"] == part and r["graph"] == g and r["correction"] == corr
                        and key in r
                    )  # fmt: skip
                    if part == "loss" or part == "bursts":  # 0 %: the lossless 10 ms run
                        pts.insert(0, (0.0, baseline_row(rows, g, corr)[key]))
                    if not pts:
                        continue
                    x, y = np.array(pts).T
                    label = f"{g}, {'with' if corr else 'without'} correction"
                    if len(parts) > 1:
                        label += f" ({part})"
                    wide = g == "thesis tree"  # drawn under a relabelled copy, if any
                    ax.plot(x, y, style, marker=markers[k % 4], color=colors[g], label=label,
                            alpha=0.9 if corr else 0.6, lw=3.5 if wide else 1.5,
                            ms=9 if wide else 6, zorder=1 if wide else 2)  # fmt: skip
        if ideal:
            for corr, m in ((True, "*"), (False, "X")):
                r = ideal_row(rows, corr)
                if r is not None and key in r:
                    ax.plot([0.0], [r[key]], m, color="k", markersize=10,
                            label=f"ideal links, {'with' if corr else 'without'} correction")  # fmt: skip
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(sub)
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.16 if len(labels) > 8 else 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bar_figure(rows, kind, title, path):
    import matplotlib.pyplot as plt

    graphs = graphs_of(rows)
    fig, axes = plt.subplots(2, len(graphs), figsize=(5.6 * len(graphs), 8.0), squeeze=False)
    for col, g in enumerate(graphs):
        sel = [r for r in rows if r["part"].startswith("faults_") and r["graph"] == g]
        labels = ["no fault"] + list(dict.fromkeys(r["label"] for r in sel if r["kind"] == kind))
        x = np.arange(len(labels))
        for row, (key, ylabel) in enumerate(
            (("J_total", "J_total [m s]"), ("J_xi", r"$\sum_i \int\|\xi_c-\xi_i\|_1$ [m s]"))
        ):
            ax = axes[row][col]
            for k, corr in enumerate((True, False)):
                vals, survivors = [], []
                for lab in labels:
                    r = next((r for r in sel if r["label"] == lab and r["correction"] == corr), {})
                    vals.append(r.get(key, np.nan))
                    if key == "J_total" and r.get("failed"):
                        survivors.append(survivor_totals(r)[0])
                    else:
                        survivors.append(np.nan)
                off = (k - 0.5) * 0.4
                ax.bar(x + off, vals, 0.38, color=f"C{k}",
                       label=f"{'with' if corr else 'without'} correction")  # fmt: skip
                if key == "J_total" and np.isfinite(survivors).any():
                    ax.plot(x + off, survivors, "k_", markersize=16, mew=2,
                            label="survivors only" if k == 0 else None)  # fmt: skip
            ax.set_xticks(x)
            ax.set_xticklabels(labels, rotation=25, ha="right", fontsize=8)
            ax.set_ylabel(ylabel)
            ax.set_yscale("log")
            ax.grid(True, axis="y", alpha=0.3)
            if row == 0:
                ax.set_title(g)
        axes[0][col].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _margin_figure(graphs, path):
    import matplotlib.pyplot as plt

    from formation_blocks.network.delay_margin import delay_margin, radius_formula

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
        out[g] = {
            "radius": [float(v) for v in m.radius],
            "time_constant": [float(v) for v in m.time_constant],
            "margin_rounds": m.rounds,
        }
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].set_ylabel(r"spectral radius $\rho(F_d)$ [-]")
    axes[0].set_title("stability of the networked consensus (< 1: stable)")
    axes[1].set_ylabel("time constant of the slowest mode [s]")
    axes[1].set_title("what a delay costs: speed")
    for ax in axes:
        ax.set_xlabel("latency (1 + d) T [ms]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------
# the study


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .sweep import add_sweep_options

    parser.add_argument("--out", required=True, help="output folder (one sweep per part)")
    add_sweep_options(parser)
    parser.add_argument("--quick", action="store_true",
                        help="the thesis tree, a few values per axis (smoke test)")  # fmt: skip
    parser.add_argument("--random-trees", type=int, default=2, help="random trees (default 2)")


def main(args: argparse.Namespace) -> int:
    if args.random_trees < 0 or (args.workers is not None and args.workers < 1):
        raise InputError("--random-trees must be >= 0 and --workers >= 1")
    result = run(args.out, args=args, quick=args.quick, random_trees=args.random_trees)
    print(f"{len(result['rows'])} runs in {len(result['parts'])} sweeps; see "
          f"{Path(args.out) / 'summary.md'}")  # fmt: skip
    return 0


def run(
    out_dir,
    args: argparse.Namespace | None = None,
    quick: bool = False,
    random_trees: int = 2,
    **kw,
) -> dict:
    """Run every part (a sweep each) into ``out_dir``, then the study's figures and summary.

    Parameters
    ----------
    out_dir : path
        Output folder: ``<part>/`` per sweep, the figures, ``findings.json``, ``summary.md``.
    args : argparse.Namespace, optional
        ``--scheduler``, ``--workers``, ``--resume`` (:func:`~.sweep.add_sweep_options`).
    quick : bool
        The smoke-test grid (:func:`specs`).
    random_trees : int
        Random trees besides the thesis tree.
    **kw
        Passed to :func:`formation_blocks.sweep` (``workers``, ``resume``, ``scheduler``).

    Returns
    -------
    dict
        ``rows`` (:func:`collect`), ``findings``, ``parts`` (part -> dataset).
    """
    import matplotlib

    matplotlib.use("Agg")
    from formation_blocks.sweeps.dask import (
        DASK_CONFIG,
        SMALL_SWEEP,
        _local_cluster,
        _machine_workers,
    )
    from formation_blocks.sweeps.runner import load_sweep

    from .sweep import run_sweep

    options = {}
    if args is not None:
        options = {k: getattr(args, k, None) for k in ("scheduler", "workers", "resume")}
    options.update(kw)
    options = {k: v for k, v in options.items() if v is not None}
    out = Path(out_dir)
    spec_of = specs(quick, random_trees)
    parsed = {name: load_sweep(spec) for name, spec in spec_of.items()}  # every error first
    total = sum(len(s) for s in parsed.values())
    workers = options.get("workers")
    cluster = None
    todo = _pending(parsed, out) if options.get("resume") else total
    if "scheduler" not in options and workers != 1 and todo > SMALL_SWEEP:
        import dask
        import distributed  # noqa: F401 - its defaults first: set() restores only what it saw

        count = workers or _machine_workers()
        with dask.config.set(DASK_CONFIG):  # one cluster for every part, only ours to reach
            cluster = _local_cluster(count)
        options["scheduler"] = cluster
        options.pop("workers", None)
    stores = {}
    try:
        with atomic_output_dir(out, PRODUCTS) as tmp:
            for name, spec in parsed.items():
                stores[name] = run_sweep(spec, out / name, **options)
            rows = collect(stores, spec_of, quick, random_trees)
            findings = _write_products(rows, Path(tmp), quick, random_trees, total)
    finally:
        if cluster is not None:
            cluster.close()
    return {"rows": rows, "findings": findings, "parts": stores}


def _pending(parsed: dict, out: Path) -> int:
    """Runs of the parts not stored yet in ``out`` (what a resumed study still has to run)."""
    import xarray as xr

    from formation_blocks.sweeps.runner import STORE_NAME

    count = 0
    for name, spec in parsed.items():
        store = out / name / STORE_NAME
        try:
            count += int((~np.asarray(xr.open_zarr(store)["done"].values, bool)).sum())
        except Exception:  # noqa: BLE001 - missing or unreadable: the sweep itself will say
            count += len(spec)
    return count


def _write_products(rows, tmp: Path, quick, random_trees, total) -> dict:
    graphs = [(g, graph_of(c)) for g, c in graph_cases(0 if quick else random_trees).items()]
    _line_figure(rows, ("delay",), "latency (1 + d) x 10 ms [ms] (0: ideal links)",
                 "J against the communication latency (constant delay)",
                 tmp / "fig_delay.png", ideal=True)  # fmt: skip
    _line_figure(rows, ("jitter", "period"),
                 "mean latency (jitter) or link period k x 10 ms (period) [ms]",
                 "J against per-packet jitter and the per-link period (links.send_every)",
                 tmp / "fig_jitter_period.png")  # fmt: skip
    _line_figure(rows, ("loss", "bursts"), "mean packet loss [%]",
                 "J against packet loss: Bernoulli and Gilbert-Elliott bursts (receiver holds)",
                 tmp / "fig_loss.png")  # fmt: skip
    _bar_figure(rows, "link", "J with failed links", tmp / "fig_link_faults.png")
    _bar_figure(rows, "vehicle", f"J with a failed vehicle (at {FAIL_TIME:g} s)",
                tmp / "fig_vehicle_faults.png")  # fmt: skip
    margin = _margin_figure(graphs, tmp / "fig_delay_margin.png")
    findings = study_findings(rows, graphs, margin)
    write_json(tmp / "findings.json", {"findings": findings, "delay_margin": margin,
                                       "runs": total, "quick": quick})  # fmt: skip
    (tmp / "summary.md").write_text(summary_markdown(rows, graphs, margin, findings, total) + "\n")
    return findings
