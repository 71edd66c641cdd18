"""The network study's design: its graphs, its fault cases and its sweeps.

The constants of the conditions (delays, jitter, link periods, losses, bursts), the
graphs as named cases (:func:`graph_cases`), the fault cases of one graph
(:func:`fault_cases`) and the sweeps, one per part (:func:`specs`). The runs, figures
and command line are :mod:`.study_network`, the rows, findings and summary
:mod:`.study_network_summary`.
"""

from __future__ import annotations

import numpy as np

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
    "fault_cases",
    "graph_cases",
    "graph_of",
    "safe_name",
    "specs",
]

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


def graph_of(case: dict):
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


def safe_name(name: str) -> str:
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
        cases = fault_cases(graph_of(case), quick)
        out[f"faults_{safe_name(gname)}"] = {
            "name": f"network-faults-{safe_name(gname)}",
            "description": f"link and vehicle failures on the {gname}",
            "base": BASE,
            "fixed": {**case, "links.seed": 1},
            "trace_step": 0.1,
            "grid": {"fault": {k: v for k, (_, v) in cases.items()}, **corr},
        }
    return out
