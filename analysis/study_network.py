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
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from . import InputError, atomic_output_dir, write_json

__all__ = ["add_arguments", "main", "run", "specs", "graph_cases", "collect"]

DELAYS = (0, 1, 2, 4, 6, 9)  # extra rounds: latency 10 .. 100 ms at T = 10 ms
JITTER = (2, 4, 8)  # per-packet extra delay uniform on {0 .. hi} rounds
PERIODS = (1, 2, 5, 10)  # links.send_every: the link period in rounds
LOSSES = (0.0, 0.1, 0.2, 0.3, 0.5)
BURSTS = (0.01, 0.05, 0.1)  # Gilbert-Elliott p_gb with p_bg = 0.1: mean loss 9 %, 33 %, 50 %
P_BG = 0.1
T = 0.01
FAIL_TIME = 6.0
PRODUCTS = (
    "fig_delay.png",
    "fig_jitter_period.png",
    "fig_loss.png",
    "fig_link_faults.png",
    "fig_vehicle_faults.png",
    "fig_delay_margin.png",
    "findings.json",
    "summary.md",
)
BASE = {
    "run": {"name": "network", "duration": 12.0},
    "links": {"mode": "networked"},
}


TREE_SEEDS = (21, 22, 23, 24, 26, 28)
"""Seeds of the random trees: spanning trees of G(6, 0.6) that differ from the thesis tree and
from each other as rooted trees (seed 20 gives the thesis tree relabelled, 25 repeats 24)."""


def graph_cases(random_trees: int = 2) -> dict[str, dict]:
    """The graphs of the study as named cases: name -> scenario keys."""
    out = {"thesis tree": {"graph.kind": "thesis"}}
    for s in range(random_trees):
        seed = TREE_SEEDS[s] if s < len(TREE_SEEDS) else 100 + s
        out[f"random tree {s + 1}"] = {
            "graph.kind": "erdos_renyi",
            "graph.seed": seed,
            "formation.n": 6,
        }
    return out


def _graph(case: dict):
    from formation_blocks.sweeps.plan import build_scenario

    return build_scenario(BASE, case).communication_graph


def _leaf_and_cut(graph):
    """A leaf far from the leader, and a cut vertex that is not the leader."""
    hops = graph.hops_from_leader()
    degree = np.diff(graph.sparse_adjacency.indptr)  # neighbours per vehicle (CSR rows)
    leaves = [i for i in range(1, graph.n + 1) if degree[i - 1] == 1 and i not in graph.leaders]
    leaf = max(leaves, key=lambda i: (hops[i - 1], i))
    inner = [i for i in range(1, graph.n + 1) if degree[i - 1] > 1 and i not in graph.leaders]
    cut = min(inner, key=lambda i: (hops[i - 1], i)) if inner else None
    return leaf, cut


def fault_cases(graph, quick: bool = False) -> dict[str, tuple[str, dict]]:
    """The fault cases of one graph: name -> (kind, scenario keys); kind "link" or "vehicle"."""
    leader = graph.leaders[0]
    other = min(graph.neighbors(leader))
    leaf, cut = _leaf_and_cut(graph)
    out = {"no fault": ("none", {})}
    out[f"edge {leader}-{other} down 4-8 s"] = (
        "link",
        {"faults": [{"kind": "link", "edge": [leader, other], "start": 4.0, "end": 8.0}]},
    )
    if not quick:
        out["random link failures"] = (
            "link",
            {"faults": [{"kind": "random_links", "mttf": 3.0, "mttr": 0.5, "seed": 7}]},
        )
    out[f"VL link lost at {FAIL_TIME:g} s"] = (
        "link",
        {"faults": [{"kind": "link", "edge": [0, leader], "start": FAIL_TIME}]},
    )
    vehicles = [(leaf, "leaf", "hover")]
    if not quick:
        vehicles += [(leaf, "leaf", "fall"), (leaf, "leaf", "leave")]
        if cut is not None:
            vehicles.append((cut, "cut vertex", "hover"))
    for v, what, mode in vehicles:
        fault = {"kind": "vehicle", "vehicle": v, "time": FAIL_TIME, "mode": mode}
        out[f"{what} {v} {mode}"] = ("vehicle", {"faults": [fault]})
    return out


def _safe(name: str) -> str:
    return name.replace(" ", "_")


def specs(quick: bool = False, random_trees: int = 2) -> dict[str, dict]:
    """The study's sweeps, part name -> sweep (the form of a sweep file, as a dict).

    Parameters
    ----------
    quick : bool
        The thesis tree only, two or three values per axis (the smoke test).
    random_trees : int
        Random spanning trees besides the thesis tree (ignored when quick).

    Returns
    -------
    dict
        Part name -> sweep dict (:func:`formation_blocks.sweeps.runner.load_sweep`).
    """
    graphs = graph_cases(0 if quick else random_trees)
    corr = {"correction.enabled": [True, False]}
    delays = (0, 4) if quick else DELAYS
    jitter = (4,) if quick else JITTER
    periods = (1, 5) if quick else PERIODS
    losses = (0.3,) if quick else LOSSES
    bursts = (0.05,) if quick else BURSTS

    def part(name, description, grid, fixed=None, base=None):
        many = {"graph": graphs} if len(graphs) > 1 else {}
        fixed = dict(fixed or {})
        if len(graphs) == 1 and "graph.kind" not in fixed:
            fixed.update(next(iter(graphs.values())))
        return {
            "name": f"network-{name}",
            "description": description,
            "base": base or BASE,
            "fixed": fixed,
            "trace_step": 0.1,
            "grid": {**many, **grid, **corr},
        }

    out = {
        "ideal": {
            "name": "network-ideal",
            "description": "ideal links (ERRATA C4): the thesis numbers",
            "base": {**BASE, "links": {"mode": "ideal"}},
            "grid": dict(corr),
        },
        "delay": part(
            "delay",
            "constant extra delay (latency (1 + d) x 10 ms)",
            {"links.delay": list(delays)},
        ),  # fmt: skip
        "jitter": part(
            "jitter",
            "per-packet delay uniform on {0..hi} extra rounds",
            {"links.delay": [{"uniform": [0, h]} for h in jitter]},
            {"links.seed": 1},
        ),  # fmt: skip
        "period": part(
            "period",
            "every link sends every k-th round (period k x 10 ms)",
            {"links.send_every": list(periods)},
        ),  # fmt: skip
        "loss": part(
            "loss",
            "Bernoulli packet loss, the receiver holds",
            {"links.loss": list(losses)},
            {"links.seed": 1},
        ),  # fmt: skip
        "bursts": part(
            "bursts",
            f"Gilbert-Elliott loss, bursts of {1 / P_BG:g} rounds",
            {"links.loss": [{"gilbert_elliott": {"p_gb": p, "p_bg": P_BG}} for p in bursts]},
            {"links.seed": 1},
        ),  # fmt: skip
    }
    for gname, case in graphs.items():
        cases = fault_cases(_graph(case), quick)
        out[f"faults_{_safe(gname)}"] = {
            "name": f"network-faults-{_safe(gname)}",
            "description": f"link and vehicle failures on the {gname}",
            "base": BASE,
            "fixed": {**case, "links.seed": 1},
            "trace_step": 0.1,
            "grid": {"fault": {k: v for k, (_, v) in cases.items()}, **corr},
        }
    return out


# --------------------------------------------------------------------------
# rows from the stores


def _x(part: str, value) -> float:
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
        for label, (kind, _) in fault_cases(_graph(case), quick).items():
            kinds[(gname, label)] = kind
    rows = []
    for part, ds in stores.items():
        table = runs_table(ds)
        n = int(ds.sizes["vehicle"])
        per = {k: ds[k].values for k in ("J_r", "J_alpha", "J_xi", "unreachable_s",
                                         "vehicle_failed") if k in ds}  # fmt: skip
        fixed_graph = None
        if part.startswith("faults_"):
            fixed_graph = next(g for g in graphs if _safe(g) == part[len("faults_") :])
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
                row.update(label=str(label), x=_x(part, value), value=value)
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
# figures

METRIC_AXES = (
    ("J_total", "J_total (5.14) [m s]", "formation tracking"),
    ("J_alpha", r"$\sum_i J_{\alpha,i}$ (5.11) [rad s]", "heading consensus"),
    ("J_xi", r"$\sum_i \int \|\xi_c - \xi_i\|_1$, positions [m s]",
     "lag behind the controlled reference"),
)  # fmt: skip


def _graphs_of(rows):
    return sorted({r["graph"] for r in rows}, key=lambda g: (g != "thesis tree", g))


def _baseline(rows, graph, corr):
    """The 10 ms run (delay 0) of a graph: the reference of every other condition."""
    return next(
        r
        for r in rows
        if r["part"] == "delay" and r["graph"] == graph and r["correction"] == corr
        and r["x"] == 1e3 * T and "J_total" in r
    )  # fmt: skip


def _ideal(rows, corr):
    return next((r for r in rows if r["part"] == "ideal" and r["correction"] == corr), None)


def _line_figure(rows, parts, xlabel, title, path, ideal=False):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    graphs = _graphs_of(rows)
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
                        pts.insert(0, (0.0, _baseline(rows, g, corr)[key]))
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
                r = _ideal(rows, corr)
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

    graphs = _graphs_of(rows)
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
                        survivors.append(_survivors(r)[0])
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
    graphs = [(g, _graph(c)) for g, c in graph_cases(0 if quick else random_trees).items()]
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
    findings = _findings(rows, graphs, margin)
    write_json(tmp / "findings.json", {"findings": findings, "delay_margin": margin,
                                       "runs": total, "quick": quick})  # fmt: skip
    (tmp / "summary.md").write_text(_summary_md(rows, graphs, margin, findings, total) + "\n")
    return findings


# --------------------------------------------------------------------------
# findings and summary


def _pct(new, old):
    return 100.0 * (new / old - 1.0) if old else float("nan")


def _survivors(row, base=None):
    """J_total of the vehicles that did not fail, in the faulted run (and in ``base``)."""
    failed = set(row.get("failed") or [])
    keep = [k for k in range(len(row["J_r"])) if k + 1 not in failed]
    mine = sum(row["J_r"][k] for k in keep)
    return mine, (sum(base["J_r"][k] for k in keep) if base else float("nan"))


def _get(rows, graph, corr, part, label=None, x=None):
    for r in rows:
        if (r["graph"], r["correction"], r["part"]) == (graph, corr, part) and "J_total" in r:
            if (label is None or r["label"] == label) and (x is None or math.isclose(r["x"], x)):
                return r
    return None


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


def _findings(rows, graphs, margin) -> dict:
    """The numbers the verdict quotes, per graph and correction setting."""
    from formation_blocks.network.delay_margin import _modes

    out: dict = {"graphs": {}}
    for g, graph in graphs:
        mu = float(np.max(np.abs(_modes(graph))))
        per = {"max_abs_mu": mu, "time_constant_over_latency": 1 / -np.log(mu),
               "edges": [list(e) for e in graph.edges], "vl_links": graph.leaders,
               "thesis_tree_relabelled": g != "thesis tree" and _isomorphic_to_thesis(graph)}  # fmt: skip
        for corr in (True, False):
            base = _baseline(rows, g, corr)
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
            nofault = _get(rows, g, corr, f"faults_{_safe(g)}", "no fault")
            for r in rows:
                if r["part"] != f"faults_{_safe(g)}" or r["correction"] != corr:
                    continue
                if r["label"] == "no fault" or "J_total" not in r:
                    continue
                mine, before = _survivors(r, nofault)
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
        b = _baseline(rows, r["graph"], r["correction"])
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
    ideal = {c: _ideal(rows, c) for c in (True, False)}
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
                r = _baseline(rows, g, corr) if p == "base" else _get(rows, g, corr, p, x=v)
                cells.append("-" if r is None else
                             f"{r['J_total']:.1f} / {r['J_alpha']:.2f} / {r['J_xi']:.2f}")  # fmt: skip
            lines.append(f"| {g} | {'on' if corr else 'off'} | " + " | ".join(cells) + " |")
    return lines


def _summary_md(rows, graphs, margin, f, total) -> str:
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
