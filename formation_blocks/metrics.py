"""Performance measures of Chapter 5, computed from a formation response.

All functions read the named outputs of :func:`formation_blocks.formation_system`
(``r{i}[k]``, ``rd{i}[k]``, ``xi{i}[k]``, ``xi_r[k]``, ``a_max1[k]`` ...).
"""

from __future__ import annotations

import warnings

import numpy as np

__all__ = [
    "signal",
    "position_errors",
    "formation_performance",
    "consensus_performance",
    "limit_violation",
    "infeasible_steps",
    "run_metrics",
    "QP_SLACK_TOL",
]

QP_SLACK_TOL = 1e-6
"""A QP instant counts as infeasible when its slack exceeds this [m/s^2]."""


def signal(response, name: str, size: int | None = None) -> np.ndarray:
    """Output ``name`` (or ``name[0..size-1]`` stacked) of a response, over time."""
    labels = response.output_labels
    if size is None:
        return np.asarray(response.outputs[labels.index(name)])
    return np.vstack([response.outputs[labels.index(f"{name}[{k}]")] for k in range(size)])


def _vehicle_count(response) -> int:
    n = 0
    while f"r{n + 1}[0]" in response.output_labels:
        n += 1
    if n == 0:
        raise ValueError("the response has no vehicle outputs r1[0] ...: is it a formation run?")
    return n


def position_errors(response) -> np.ndarray:
    """e_ri = |r_i^d - r_i| of (5.12), shaped (n, 3, len(time))."""
    n = _vehicle_count(response)
    return np.stack([np.abs(signal(response, f"rd{i}", 3) - signal(response, f"r{i}", 3))
                     for i in range(1, n + 1)])  # fmt: skip


def _integral(time: np.ndarray, values: np.ndarray, start: float, end: float | None) -> np.ndarray:
    end = time[-1] if end is None else end
    keep = (time >= start - 1e-12) & (time <= end + 1e-12)
    return np.trapezoid(values[..., keep], time[keep], axis=-1)


def formation_performance(response, start: float = 0.5, end: float | None = None) -> dict:
    """J_ri (5.13) and J_total (5.14), ERRATA C9.

    Returns
    -------
    dict
        ``J_r`` (list, per vehicle [m s]), ``J_total`` [m s],
        ``J_r_over_time`` (n x len(time), the running integral, for Figures
        5.18-5.20), ``max_position_error`` (largest component of
        |r_i^d - r_i| after ``start`` [m]).
    """
    time = np.asarray(response.time)
    err = position_errors(response)
    l1 = err.sum(axis=1)  # ||e_ri||_1
    J_r = _integral(time, l1, start, end)
    running = np.zeros_like(l1)
    after = time >= start - 1e-12
    for i in range(l1.shape[0]):
        seg = np.concatenate([[0.0], np.cumsum(np.diff(time[after]) * 0.5 *
                                               (l1[i, after][1:] + l1[i, after][:-1]))])  # fmt: skip
        running[i, after] = seg
    return {
        "J_r": J_r.tolist(),
        "J_total": float(J_r.sum()),
        "J_r_over_time": running,
        "max_position_error": float(err[:, :, after].max()),
    }


def consensus_performance(response, component: int = 3, end: float | None = None) -> list[float]:
    """J_alpha per vehicle, (5.11) with ERRATA E8: integral of |alpha^r - alpha_i| [rad s].

    ``component`` selects another element of xi (3 = alpha).
    """
    time = np.asarray(response.time)
    n = _vehicle_count(response)
    ref = signal(response, f"xi_r[{component}]")
    errs = np.stack(
        [np.abs(ref - signal(response, f"xi{i}[{component}]")) for i in range(1, n + 1)]
    )
    return _integral(time, errs, time[0], end).tolist()


def limit_violation(response) -> dict:
    """How far the required accelerations (4.10)/(4.11) leave the corridor [m/s^2].

    Returns
    -------
    dict
        ``max`` (largest amount over time, axes and both points), ``over_time``
        (per sample, the largest amount), ``max_per_point`` (``d_max``,
        ``d_min``).
    """
    out = {}
    over = []
    for k, label in ((1, "d_max"), (2, "d_min")):
        a = signal(response, f"a_max{k}", 3)
        hi = signal(response, f"a_pos{k}", 3)
        lo = signal(response, f"a_neg{k}", 3)
        v = np.maximum(np.maximum(a - hi, lo - a), 0.0).max(axis=0)
        over.append(v)
        out[label] = float(v.max())
    over_time = np.maximum(*over)
    return {"max": float(over_time.max()), "over_time": over_time, "max_per_point": out}


def infeasible_steps(response, tol: float = QP_SLACK_TOL) -> int:
    """Output instants where the correction QP could not meet the limits."""
    return int(np.count_nonzero(signal(response, "qp_slack") > tol))


def run_metrics(response, warn: bool = True) -> dict:
    """The metrics of one formation run, as ``summary.json`` reports them.

    Warns once when the correction QP was infeasible at some instants.
    """
    perf = formation_performance(response)
    steps = infeasible_steps(response)
    if warn and steps:
        worst = float(signal(response, "qp_slack").max())
        warnings.warn(
            f"the correction QP could not keep the limits at {steps} of {len(response.time)} "
            f"instants (largest shortfall {worst:.3g} m/s^2); it applied the least-violation "
            "correction there",
            RuntimeWarning,
            stacklevel=2,
        )
    return {
        "J_total": perf["J_total"],
        "J_r": perf["J_r"],
        "max_position_error": perf["max_position_error"],
        "max_limit_violation": limit_violation(response)["max"],
        "qp_infeasible_steps": steps,
    }
