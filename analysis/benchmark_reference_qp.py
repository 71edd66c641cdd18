"""Benchmark: microseconds per evaluation of the reference-controller correction QP.

Run ``python -m analysis.benchmark_reference_qp [--cases N]``. For each CasADi
conic plugin it evaluates :func:`formation_blocks.blocks.reference.correction_function`
(the same function the block calls) on three sets of random instants, all
inside one mapped CasADi call so Python overhead is not counted:

* ``inside``     c = 0 meets the limits: the QP is skipped (kinematics only);
* ``active``     the limits are reachable but c = 0 violates them;
* ``infeasible`` a fast rotation: the limits cannot be met, the slack is used.

``qp`` is ``active - inside``, the cost of one solve. It also prints the
largest difference of c_a from qpOASES on the active set. Timings are
wall-clock of this machine, best of ``--repeat`` runs; tests never assert them.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from formation_blocks.blocks.reference import correction_function

PLUGINS = ("daqp", "qpoases", "osqp", "highs")
D_MAX = np.array([1.5, 1.0, 0.5])
D_MIN = -D_MAX


def _cases(rng: np.random.Generator, n: int, kind: str) -> list[np.ndarray]:
    """Columns (xi, dxi, u_r, d_max, d_min) of ``n`` random instants of one kind."""
    reference = correction_function(solver="qpoases")
    cols: list[list[np.ndarray]] = [[], [], [], [], []]
    rate, accel = {"inside": (0.05, 0.05), "active": (0.2, 4.0), "infeasible": (3.0, 1.0)}[kind]
    while len(cols[0]) < n:
        xi = np.r_[rng.normal(size=3), rng.uniform(-0.4, 0.4, 3)]
        dxi = np.r_[rng.normal(scale=0.5 if kind != "inside" else 0.05, size=3)]
        dxi = np.r_[dxi, rng.normal(scale=rate, size=3)]
        u_r = rng.normal(scale=accel, size=6)
        out = reference(xi, dxi, u_r, D_MAX, D_MIN)
        active, slack = float(out[9]), float(out[1])
        keep = {
            "inside": active == 0,
            "active": active == 1 and slack == 0,
            "infeasible": slack > 1e-6,
        }[kind]
        if keep:
            for col, value in zip(cols, (xi, dxi, u_r, D_MAX, D_MIN), strict=True):
                col.append(value)
    return [np.column_stack(c) for c in cols]


def _time(fcn: ca.Function, args, repeat: int) -> tuple[float, np.ndarray]:
    mapped = fcn.map(args[0].shape[1], "serial")
    out = mapped(*args)  # warm-up
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        mapped(*args)
        best = min(best, time.perf_counter() - start)
    return best / args[0].shape[1] * 1e6, np.asarray(out[0])


def qp_benchmark(cases: int = 500, repeat: int = 5) -> dict:
    """Microseconds per evaluation by plugin: ``inside``, ``active``, ``infeasible``, ``qp``.

    ``max_dc_vs_qpoases`` is the largest difference in c_a from qpOASES on the
    active set.
    """
    rng = np.random.default_rng(0)
    sets = {kind: _cases(rng, cases, kind) for kind in ("inside", "active", "infeasible")}
    reference = None
    results = {}
    for plugin in ("qpoases", *[p for p in PLUGINS if p != "qpoases"]):
        fcn = correction_function(solver=plugin)
        t_in, _ = _time(fcn, sets["inside"], repeat)
        t_act, c_act = _time(fcn, sets["active"], repeat)
        t_inf, _ = _time(fcn, sets["infeasible"], repeat)
        if reference is None:
            reference = c_act
        results[plugin] = {
            "inside": t_in,
            "active": t_act,
            "infeasible": t_inf,
            "qp": t_act - t_in,
            "max_dc_vs_qpoases": float(np.abs(c_act - reference).max()),
        }
    return {p: results[p] for p in PLUGINS}


def format_table(results: dict) -> str:
    """The plugin table as text."""
    head = ("plugin", "inside", "active", "infeas.", "qp", "|dc| max")
    unit = ("", "[us]", "[us]", "[us]", "[us]", "vs qpOASES")
    lines = [
        f"{r[0]:8s}" + "".join(f" {c:>9s}" for c in r[1:5]) + f" {r[5]:>10s}" for r in (head, unit)
    ]
    for plugin, r in results.items():
        lines.append(
            f"{plugin:8s} {r['inside']:9.1f} {r['active']:9.1f} {r['infeasible']:9.1f} "
            f"{r['qp']:9.1f} {r['max_dc_vs_qpoases']:10.1e}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=500, help="instants per set")
    parser.add_argument("--repeat", type=int, default=5, help="timing runs (best is kept)")
    args = parser.parse_args(argv)
    print(format_table(qp_benchmark(args.cases, args.repeat)))


if __name__ == "__main__":
    main()
