"""Performance measures of Chapter 5, computed from a formation response.

All functions read the named outputs of :func:`formation_blocks.formation_system`
(``r{i}[k]``, ``rd{i}[k]``, ``xi{i}[k]``, ``xi_r[k]``, ``a_max1[k]`` ...).
"""

from __future__ import annotations

import math
import threading
import warnings
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.integrate import cumulative_trapezoid, trapezoid

__all__ = [
    "signal",
    "vehicle_count",
    "position_errors",
    "formation_performance",
    "consensus_performance",
    "limit_violation",
    "infeasible_steps",
    "run_metrics",
    "formation_shape",
    "reference_lag",
    "completion_time",
    "six_dof_completion",
    "final_pose_error",
    "manoeuvre_metrics",
    "vehicle_limit_violation",
    "shape_error",
    "commanded_performance",
    "uncommanded_rotation",
    "MANOEUVRE_KEYS",
    "HONEST_KEYS",
    "QP_SLACK_TOL",
    "COMPLETION_POSITION_TOL",
    "COMPLETION_ATTITUDE_TOL",
    "DRIFT_HORIZON",
]

QP_SLACK_TOL = 1e-6
"""A QP instant counts as infeasible when its slack exceeds this [m/s^2]."""


COMPLETION_POSITION_TOL = 0.1
"""A manoeuvre counts as complete when the reference origin r_c is this close
to the commanded one on every axis [m] (|z_c - 24 m| <= 0.1 m)."""
COMPLETION_ATTITUDE_TOL = 0.01 * math.pi / 2
"""... and every Euler angle this close [rad] (alpha >= 0.99 pi/2)."""
DRIFT_HORIZON = 10.0
"""A completed frame must not drift out of the tolerances within this time [s]: its rate
errors stay within COMPLETION_POSITION_TOL / DRIFT_HORIZON [m/s] and
COMPLETION_ATTITUDE_TOL / DRIFT_HORIZON [rad/s] (:func:`six_dof_completion`)."""


MANOEUVRE_KEYS = (
    "J_ref",
    "completion_time",
    "final_pose_error",
    "final_position_error",
    "final_attitude_error",
    "completion_tolerance_m",
    "completion_tolerance_rad",
    "completion_time_6dof",
    "final_speed_error",
    "final_turn_rate_error",
)
"""Keys :func:`manoeuvre_metrics` adds to every run's metrics."""
MANOEUVRE_UNITS = {
    "J_ref": "m s (from 0.5 s, weighted as J_total)",
    "completion_time": "s (null: not completed within the run)",
    "final_pose_error": "m (sum over vehicles of the L1 desired-position error)",
    "final_position_error": "m",
    "final_attitude_error": "rad",
    "completion_tolerance_m": "m",
    "completion_tolerance_rad": "rad",
    "completion_time_6dof": "s (as completion_time, and every rate error of xi_contr within "
    "the tolerances per DRIFT_HORIZON s from then on: no drift about any axis; null: never)",
    "final_speed_error": "m/s (largest |r_c' - r_c'^r| at the last sample)",
    "final_turn_rate_error": "rad/s (largest |delta' - delta'^r| at the last sample)",
}
"""Units of the :data:`MANOEUVRE_KEYS`, for summaries."""

HONEST_KEYS = (
    "max_limit_violation_box",
    "J_axes",
    "J_cmd",
    "J_cmd_axes",
    "shape_error_max",
    "shape_error_mean",
    "shape_error_final",
    "uncommanded_rotation_max",
    "uncommanded_rotation_final",
)
"""Keys :func:`run_metrics` adds beside J_total and J_ref, measures a controller that
refuses the manoeuvre cannot pass: see each function."""
HONEST_UNITS = {
    "max_limit_violation": "m/s^2 (every vehicle against its own limits, C6 point velocity)",
    "max_limit_violation_box": "m/s^2 (the bounding-box corners d_max, d_min, run's convention)",
    "max_speed_violation": "m/s (a ground robot's point: speed over v_max or any vertical "
    "speed; runs with ground robots)",
    "max_turn_rate_violation": "rad/s (a ground robot's path turn rate over omega_max; runs "
    "with ground robots)",
    "J_axes": "m s (J_total split into x, y, z)",
    "J_cmd": "m s (vehicles against the commanded frame xi^r, from 0.5 s)",
    "J_cmd_axes": "m s (J_cmd split into x, y, z)",
    "shape_error_max": "m (largest vehicle distance from the shape after the best rigid fit, "
    "from 0.5 s)",
    "shape_error_mean": "m (time mean of the RMS distance after the best rigid fit, from 0.5 s)",
    "shape_error_final": "m (RMS distance after the best rigid fit, last sample)",
    "uncommanded_rotation_max": "rad (largest |angle of xi_contr| about an axis xi^r never "
    "turns, whole run; 0 when every axis is commanded)",
    "uncommanded_rotation_final": "rad (the same at the last sample)",
}
"""Units and meaning of the :data:`HONEST_KEYS` and of ``max_limit_violation``."""


def signal(response, name: str, size: int | None = None) -> np.ndarray:
    """Output ``name`` (or ``name[0..size-1]`` stacked) of a response, over time.

    Parameters
    ----------
    response : control.TimeResponseData
        Any response with output labels.
    name : str
        Output label, or the name of a vector signal when ``size`` is given.
    size : int, optional
        Stack ``name[0]`` ... ``name[size-1]``.

    Returns
    -------
    numpy.ndarray
        (len(time),), or (size, len(time)).
    """
    labels = response.output_labels
    if size is None:
        return np.asarray(response.outputs[labels.index(name)])
    outputs = np.asarray(response.outputs)  # the property builds a new array on every call
    return outputs[[labels.index(f"{name}[{k}]") for k in range(size)]]


def vehicle_count(response, require: bool = True) -> int:
    """Number of vehicles in a formation response: its outputs ``r1[0]``, ``r2[0]`` ...

    Parameters
    ----------
    response : control.TimeResponseData
        Any response (a missing ``output_labels`` counts as no vehicles).
    require : bool, optional
        Raise when there is no vehicle (otherwise return 0).

    Returns
    -------
    int

    Raises
    ------
    ValueError
        If ``require`` and the response has no vehicle outputs.
    """
    labels = set(getattr(response, "output_labels", None) or ())
    n = 0
    while f"r{n + 1}[0]" in labels:
        n += 1
    if require and n == 0:
        raise ValueError("the response has no vehicle outputs r1[0] ...: is it a formation run?")
    return n


def position_errors(response) -> np.ndarray:
    """e_ri = |r_i^d - r_i| of (5.12).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).

    Returns
    -------
    numpy.ndarray
        Shaped (n, 3, len(time)) [m].
    """
    n = vehicle_count(response)
    return np.stack([np.abs(signal(response, f"rd{i}", 3) - signal(response, f"r{i}", 3))
                     for i in range(1, n + 1)])  # fmt: skip


J_START = 0.5
"""Start of the integrals J_ri (5.13) and J_total (5.14) [s] (ERRATA C9)."""


def _integral(time: np.ndarray, values: np.ndarray, start: float, end: float | None) -> np.ndarray:
    """Trapezoid integral of ``values`` over time on [start, end] (the output samples)."""
    end = time[-1] if end is None else end
    keep = (time >= start - 1e-12) & (time <= end + 1e-12)
    return trapezoid(values[..., keep], time[keep], axis=-1)


def _running_integral(time: np.ndarray, values: np.ndarray, start: float) -> np.ndarray:
    """The integral of ``values`` from ``start`` to each sample (zero before ``start``)."""
    after = time >= start - 1e-12
    running = np.zeros_like(values)
    running[..., after] = cumulative_trapezoid(values[..., after], time[after], axis=-1, initial=0)
    return running


def formation_performance(response, start: float = J_START, end: float | None = None) -> dict:
    """J_ri (5.13) and J_total (5.14), ERRATA C9.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.

    Returns
    -------
    dict
        ``J_r`` (list, per vehicle [m s]), ``J_total`` [m s],
        ``J_axes`` (J_total's share of x, y and z [m s], summing to it),
        ``J_r_over_time`` (n x len(time), the running integral, for Figures
        5.18-5.20), ``max_position_error`` (largest component of
        |r_i^d - r_i| after ``start`` [m]).
    """
    time = np.asarray(response.time)
    err = position_errors(response)
    l1 = err.sum(axis=1)  # ||e_ri||_1
    J_r = _integral(time, l1, start, end)
    after = time >= start - 1e-12
    return {
        "J_r": J_r.tolist(),
        "J_total": float(J_r.sum()),
        "J_axes": _integral(time, err.sum(axis=0), start, end).tolist(),  # x, y, z of J_total
        "J_r_over_time": _running_integral(time, l1, start),
        "max_position_error": float(err[:, :, after].max()),
    }


def consensus_performance(response, component: int = 3, end: float | None = None) -> list[float]:
    """J_alpha per vehicle, (5.11) with ERRATA E8: integral of |alpha^r - alpha_i| [rad s].

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    component : int, optional
        Element of xi (3 = alpha; 0-2 positions [m s], 3-5 angles [rad s]).
    end : float, optional
        End of the integral [s] (from the first sample); the last sample by default.

    Returns
    -------
    list of float
        One integral per vehicle.
    """
    time = np.asarray(response.time)
    n = vehicle_count(response)
    ref = signal(response, f"xi_r[{component}]")
    errs = np.stack(
        [np.abs(ref - signal(response, f"xi{i}[{component}]")) for i in range(1, n + 1)]
    )
    return _integral(time, errs, time[0], end).tolist()


def limit_violation(response) -> dict:
    """How far the required accelerations (4.10)/(4.11) leave the corridor [m/s^2].

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).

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
    """Output instants where the correction QP could not meet the limits.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    tol : float, optional
        Slack above which an instant counts [m/s^2].

    Returns
    -------
    int
    """
    return int(np.count_nonzero(signal(response, "qp_slack") > tol))


def run_metrics(response, warn: bool = True, fleet=None) -> dict:
    """The metrics of one formation run, as ``summary.json`` reports them.

    J_total (5.14) and the limit checks, and the measures J_total cannot see
    (:func:`manoeuvre_metrics`: ``J_ref`` [m s], ``completion_time`` [s, NaN
    if not reached], ``final_pose_error`` [m]; and the :data:`HONEST_KEYS`).
    ``max_limit_violation`` is every vehicle against its own limits at its
    point's velocity (ERRATA C6, :func:`vehicle_limit_violation`), whatever
    convention the run's controller used; the bounding-box corners the thesis
    QP constrains are ``max_limit_violation_box`` (:func:`limit_violation`).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    warn : bool, optional
        Warn once (RuntimeWarning) when the correction QP was infeasible at
        some instants.
    fleet : sequence of QuadrotorParams or GroundRobotParams, optional
        Each vehicle's constants in this run; Table 5.2 for all when None. With
        a ground robot in it the metrics add ``max_speed_violation`` [m/s] and
        ``max_turn_rate_violation`` [rad/s] (its limits model; ``max_limit_violation``
        stays the quadrotors' [m/s^2]).

    Returns
    -------
    dict
        ``J_total``, ``J_r``, ``max_position_error``, ``max_limit_violation``,
        ``qp_infeasible_steps``, the :data:`MANOEUVRE_KEYS` and the
        :data:`HONEST_KEYS`.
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
    shape = formation_shape(response)
    fit = shape_error(response, shape=shape)
    cmd = commanded_performance(response, shape=shape)
    own = vehicle_limit_violation(response, shape=shape, fleet=fleet)
    robots = {}
    if any(type(q).__name__ == "GroundRobotParams" for q in fleet or ()):
        robots = {"max_speed_violation": own["max_speed"],
                  "max_turn_rate_violation": own["max_turn_rate"]}  # fmt: skip
    return {
        "J_total": perf["J_total"],
        "J_r": perf["J_r"],
        "max_position_error": perf["max_position_error"],
        "max_limit_violation": own["max"],
        **robots,
        "qp_infeasible_steps": steps,
        **manoeuvre_metrics(response),
        "max_limit_violation_box": limit_violation(response)["max"],
        "J_axes": perf["J_axes"],
        "J_cmd": cmd["J_cmd"],
        "J_cmd_axes": cmd["J_cmd_axes"],
        "shape_error_max": fit["max"],
        "shape_error_mean": fit["mean"],
        "shape_error_final": fit["final"],
        **{f"uncommanded_rotation_{k}": v for k, v in uncommanded_rotation(response).items()},
    }


# --------------------------------------------------------------------------- manoeuvre metrics
# J_total (5.14) measures how well the vehicles track the *controlled* reference
# xi_contr, so a controller that refuses the manoeuvre scores best. The metrics
# below measure the manoeuvre itself: how far xi_contr lags the commanded xi^r.


@lru_cache(maxsize=1)
def _desired_positions_function() -> ca.Function:
    """``(xi, r_rel) -> r^d``, (4.5), taken from the reference consensus block itself."""
    from formation_blocks.blocks.consensus import _consensus_functions

    output = _consensus_functions()[1]  # p = (kappa, r_rel); rd does not depend on kappa
    xi, r_rel = ca.SX.sym("xi", 6), ca.SX.sym("r_rel", 3)
    p = ca.vertcat(1.0, r_rel)
    rd = output(0.0, xi, ca.DM.zeros(12), p)[12:15]  # (4.5): r_c + W_R_R(delta) r_rel
    return ca.Function("desired_position", [xi, r_rel], [rd], ["xi", "r_rel"], ["rd"])


@lru_cache(maxsize=8)
def _desired_positions_map(columns: int) -> ca.Function:
    """(4.5) over ``columns`` samples at once (built once per size)."""
    return _desired_positions_function().map(columns)


DESIRED_BLOCK = 1024
"""Columns of one call of the compiled (4.5) kernel (:func:`_desired_positions_kernel`)."""
DESIRED_BUILD_CALLS = 8
"""Large evaluations of (4.5) in one process before its kernel is built (gcc, about
0.1 s idle); a kernel built before is loaded at once. A study builds it, a few runs do not."""
_DESIRED_CALLS = [0]


def _desired_positions_kernel(build: bool):
    """(4.5) over :data:`DESIRED_BLOCK` columns as compiled C: the kernel, or None.

    CasADi writes the block's own function, mapped, as C; it is built with the
    exact flags of :func:`formation_blocks.engine.codegen.simd.compiled` (IEEE arithmetic in
    the order written), so it gives the interpreter's numbers bit for bit
    (tested), several times faster: the interpreter's Map is most of a run's
    metrics (docs/benchmarks.md). None without a C compiler or with
    ``FORMATION_BLOCKS_SIMD=0``; ``build=False`` only loads a kernel built before.
    """
    if _KERNEL:
        return _KERNEL[0]
    from formation_blocks.engine.codegen import cstep as _cstep
    from formation_blocks.engine.codegen import simd as _simd

    if not (_cstep.wanted() and _simd.available()):
        _KERNEL.append(None)
        return None
    fun, source = _desired_positions_source()
    kernel = _simd.compiled(fun, source, _cstep._HINT, build=build)
    if kernel is None and not build:
        return None  # none built before: a later call may build it
    _KERNEL.append(kernel)
    return kernel


_KERNEL: list = []  # [None] or [function] once decided
_BUFFERS = threading.local()  # the kernel's buffer, one per thread (a buffer is not shareable)


def _kernel_buffer(kernel: ca.Function):
    """This thread's ``(buffer, evaluate)`` of the compiled (4.5) kernel."""
    held = getattr(_BUFFERS, "held", None)
    if held is None or held[0] is not kernel:
        held = _BUFFERS.held = (kernel, *kernel.buffer())
    return held[1:]


@lru_cache(maxsize=1)
def _desired_positions_source() -> tuple[ca.Function, str]:
    from formation_blocks.engine.codegen.cstep import _source

    fun = _desired_positions_map(DESIRED_BLOCK)
    return fun, _source(fun)


def _evaluate(buffer, evaluate, xi_in: np.ndarray, r_in: np.ndarray, rd: np.ndarray) -> None:
    buffer.set_arg(0, memoryview(xi_in))
    buffer.set_arg(1, memoryview(r_in))
    buffer.set_res(0, memoryview(rd))
    evaluate()
    if buffer.ret():
        raise RuntimeError("evaluating the desired positions (4.5) failed")


def _desired_positions(xi: np.ndarray, r_rel: np.ndarray) -> np.ndarray:
    """(4.5) at every sample: xi (6, N) and r_rel (3, N) -> r^d (3, N).

    The block's own function for all columns (vehicles and samples side by
    side) on numpy buffers, no conversion to CasADi matrices: in blocks of
    :data:`DESIRED_BLOCK` columns through the compiled kernel where there is
    one and the call is large, else in one interpreted evaluation.
    """
    columns = xi.shape[1]
    xi_in = np.ascontiguousarray(xi.T, dtype=float)  # (N, 6): the columns one after the other
    r_in = np.ascontiguousarray(r_rel.T, dtype=float)
    rd = np.empty((columns, 3))
    kernel = None
    if columns >= DESIRED_BLOCK:
        _DESIRED_CALLS[0] += 1
        kernel = _desired_positions_kernel(build=_DESIRED_CALLS[0] >= DESIRED_BUILD_CALLS)
    if kernel is None:
        _evaluate(*_desired_positions_map(columns).buffer(), xi_in, r_in, rd)
        return rd.T
    buffer = _kernel_buffer(kernel)
    full = columns - columns % DESIRED_BLOCK
    for a in range(0, full, DESIRED_BLOCK):
        b = a + DESIRED_BLOCK
        _evaluate(*buffer, xi_in[a:b], r_in[a:b], rd[a:b])
    if full < columns:  # the last columns, padded with zeros
        xi_pad, r_pad = np.zeros((DESIRED_BLOCK, 6)), np.zeros((DESIRED_BLOCK, 3))
        xi_pad[: columns - full], r_pad[: columns - full] = xi_in[full:], r_in[full:]
        out = np.empty((DESIRED_BLOCK, 3))
        _evaluate(*buffer, xi_pad, r_pad, out)
        rd[full:] = out[: columns - full]
    return rd.T


def formation_shape(response) -> np.ndarray:
    """The desired relative positions r_rel,i (n, 3), read back from a response.

    Inverts (4.5) at the first sample: r_rel,i = W_R_R(delta_i)' (r_i^d - r_c,i),
    so a response carries its own shape and the metrics need nothing else.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).

    Returns
    -------
    numpy.ndarray
        Shaped (n, 3) [m].
    """
    from formation_blocks.core.rotations import rotation_matrix

    n = vehicle_count(response)
    shape = np.zeros((n, 3))
    for i in range(1, n + 1):
        xi0 = signal(response, f"xi{i}", 6)[:, 0]
        rd0 = signal(response, f"rd{i}", 3)[:, 0]
        shape[i - 1] = rotation_matrix(xi0[3:6]).T @ (rd0 - xi0[0:3])
    return shape


def _reference_errors(response, shape, samples=slice(None)) -> np.ndarray:
    """|r^d_i(xi^r) - r^d_i(xi_contr)| per vehicle, (n, 3, N): the formation's lag.

    ``samples`` selects the output instants (all by default).
    """
    shape = formation_shape(response) if shape is None else np.asarray(shape, dtype=float)
    xi_r = signal(response, "xi_r", 6)[:, samples]
    xi_c = signal(response, "xi_c", 6)[:, samples]
    n, N = len(shape), xi_r.shape[1]
    if n == 0:
        return np.zeros((0, 3, N))
    # every vehicle's r^d(xi^r) and r^d(xi_contr) in one evaluation: (6, 2 n N)
    rd = _desired_positions(
        np.tile(np.hstack([xi_r, xi_c]), n), np.repeat(shape.T, 2 * N, axis=1)
    ).reshape(3, n, 2, N)
    return np.ascontiguousarray(np.abs(rd[:, :, 0] - rd[:, :, 1]).transpose(1, 0, 2))


def reference_lag(response, start: float = J_START, end: float | None = None, shape=None) -> dict:
    """J_ref: how far the controlled reference lags the commanded one [m s].

    ``J_ref = sum_i integral ||r^d_i(xi^r) - r^d_i(xi_contr)||_1 dt`` over the
    interval of J_total (ERRATA C9: from 0.5 s), with r^d from (4.5): the
    deviation of xi_contr from xi^r weighted exactly as J weighs a position
    error, the L1 norm of each vehicle's desired position, summed over the
    vehicles. It is zero only when xi_contr = xi^r.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        ``J_ref`` [m s] and ``J_ref_over_time`` (running integral, zero before ``start``).
    """
    time = np.asarray(response.time)
    l1 = _reference_errors(response, shape).sum(axis=(0, 1))
    return {
        "J_ref": float(_integral(time, l1, start, end)),
        "J_ref_over_time": _running_integral(time, l1, start),
    }


def completion_time(
    response,
    position_tol: float = COMPLETION_POSITION_TOL,
    attitude_tol: float = COMPLETION_ATTITUDE_TOL,
) -> float:
    """When xi_contr reaches the commanded final pose and stays there [s].

    The command ends at the first sample after the last one where xi_ddot^r is nonzero (10 s in
    the thesis trajectory (5.5)-(5.10)); after it the commanded pose is
    xi^r(t) (a constant velocity, such as the thesis's 1 m/s in x, is part of
    it). The completion time is the first instant at or after the end of the
    command from which, to the end of the run, |r_c - r_c^r| <= position_tol
    on every axis and |delta - delta^r| <= attitude_tol on every angle. NaN
    when that never happens within the run (reported as null in JSON).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    position_tol : float, optional
        Largest |r_c - r_c^r| per axis [m].
    attitude_tol : float, optional
        Largest |delta - delta^r| per angle [rad].

    Returns
    -------
    float
        Time [s], or NaN.
    """
    for value, what in ((position_tol, "position_tol"), (attitude_tol, "attitude_tol")):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{what} = {value!r} must be a positive tolerance")
    err = np.abs(signal(response, "xi_c", 6) - signal(response, "xi_r", 6))
    inside = (err[0:3].max(axis=0) <= position_tol) & (err[3:6].max(axis=0) <= attitude_tol)
    return _settled_from(response, inside)


def _settled_from(response, inside: np.ndarray) -> float:
    """The first instant at or after the command's end from which ``inside`` holds to the end."""
    time = np.asarray(response.time)
    moving = np.flatnonzero(np.abs(signal(response, "ddxi_r", 6)).max(axis=0) > 0)
    first = min(int(moving[-1]) + 1, len(time) - 1) if moving.size else 0
    outside = np.flatnonzero(~inside[first:])
    if outside.size == 0:
        return float(time[first])
    k = first + int(outside[-1]) + 1
    return float(time[k]) if k < len(time) else math.nan


def six_dof_completion(
    response,
    position_tol: float = COMPLETION_POSITION_TOL,
    attitude_tol: float = COMPLETION_ATTITUDE_TOL,
    horizon: float = DRIFT_HORIZON,
) -> dict:
    """Completion over all six degrees of freedom of the frame, drift included.

    :func:`completion_time` asks the pose of xi_contr to reach xi^r's and stay; a
    frame inside the tolerance at the run's end but still turning about an axis
    passes it. Here each axis is also checked alone, and the frame counts as
    complete only once every rate error is small enough that it cannot leave
    the tolerance within ``horizon`` seconds either (|r_c' - r_c'^r| <=
    position_tol / horizon, |delta' - delta'^r| <= attitude_tol / horizon).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run with ``xi_r``, ``dxi_r``, ``ddxi_r``, ``xi_c``, ``dxi_c``.
    position_tol, attitude_tol : float, optional
        As for :func:`completion_time` [m], [rad].
    horizon : float, optional
        Time the frame must not drift out of the tolerances in [s].

    Returns
    -------
    dict
        ``completion_time_6dof`` [s, NaN: never], ``completion_axes`` (six
        completion times, x, y, z, alpha, beta, gamma, each alone [s, NaN: never]),
        ``final_speed_error`` [m/s] and ``final_turn_rate_error`` [rad/s] (the
        largest rate errors at the last sample).
    """
    for value, what in ((position_tol, "position_tol"), (attitude_tol, "attitude_tol"),
                        (horizon, "horizon")):  # fmt: skip
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{what} = {value!r} must be positive")
    err = np.abs(signal(response, "xi_c", 6) - signal(response, "xi_r", 6))
    rate = np.abs(signal(response, "dxi_c", 6) - signal(response, "dxi_r", 6))
    tol = np.repeat([position_tol, attitude_tol], 3)[:, None]
    axes = [_settled_from(response, err[k] <= tol[k, 0]) for k in range(6)]
    held = np.all(err <= tol, axis=0) & np.all(rate <= tol / horizon, axis=0)
    return {
        "completion_time_6dof": _settled_from(response, held),
        "completion_axes": axes,
        "final_speed_error": float(rate[0:3, -1].max()),
        "final_turn_rate_error": float(rate[3:6, -1].max()),
    }


def final_pose_error(response, shape=None) -> dict:
    """How far xi_contr is from the commanded pose at the end of the run.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        ``final_pose_error`` (the integrand of J_ref at the last sample,
        sum_i ||r^d_i(xi^r) - r^d_i(xi_contr)||_1 [m]), ``final_position_error``
        (largest |r_c - r_c^r| [m]) and ``final_attitude_error`` (largest
        |delta - delta^r| [rad]).
    """
    err = np.abs(signal(response, "xi_c", 6)[:, -1] - signal(response, "xi_r", 6)[:, -1])
    return {
        "final_pose_error": float(_reference_errors(response, shape, slice(-1, None)).sum()),
        "final_position_error": float(err[0:3].max()),
        "final_attitude_error": float(err[3:6].max()),
    }


def manoeuvre_metrics(response, start: float = J_START, end: float | None = None) -> dict:
    """J_ref, completion_time and final_pose_error of one run (see each function).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.

    Returns
    -------
    dict
        The :data:`MANOEUVRE_KEYS`.
    """
    shape = formation_shape(response)  # read back once for both
    return {
        "J_ref": reference_lag(response, start, end, shape)["J_ref"],
        "completion_time": completion_time(response),
        **final_pose_error(response, shape),
        "completion_tolerance_m": COMPLETION_POSITION_TOL,
        "completion_tolerance_rad": COMPLETION_ATTITUDE_TOL,
        **{k: v for k, v in six_dof_completion(response).items() if k != "completion_axes"},
    }


def vehicle_limit_violation(
    response, quad_params=None, limits_velocity: str = "point", shape=None, fleet=None
) -> dict:
    """How far each *vehicle's* required acceleration leaves its own corridor [m/s^2].

    :func:`limit_violation` checks the two bounding-box extremes d_max, d_min
    (4.9) that the thesis controller constrains; they are vehicles only for
    some shapes (the line). This evaluates (4.10) at every vehicle's desired
    offset W_R_R(delta_c) r_rel,i with the controlled reference's
    acceleration ``ddxi_c``, against that vehicle's (3.65)-(3.66) at the
    point's velocity (ERRATA C6), so it cannot be passed by constraining other
    points.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run with the signals ``xi_c``, ``dxi_c`` and ``ddxi_c``.
    quad_params : QuadrotorParams, optional
        Vehicle constants of the limits, for every vehicle; Table 5.2 when None.
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits are evaluated (ERRATA C6).
    shape : array_like (n, 3), optional
        The offsets r_rel,i; read from ``response`` when None.
    fleet : sequence of QuadrotorParams or GroundRobotParams, optional
        Each vehicle's own constants (a mixed fleet); overrides ``quad_params``.
        A ground robot is held to its own limits model instead
        (:func:`~formation_blocks.blocks.ground_robot.ground_robot_limit_violation`:
        the speed [m/s] and turn rate [rad/s] its point's reference asks for).

    Returns
    -------
    dict
        ``max`` [m/s^2], ``over_time`` (per sample, the largest amount) and
        ``per_vehicle`` (each vehicle's largest amount; 0 for a robot), the
        quadrotors'; ``max_speed`` [m/s], ``max_turn_rate`` [rad/s] and their
        ``speed_per_vehicle``, ``turn_rate_per_vehicle`` the robots' (0 for a
        quadrotor).
    """
    from formation_blocks.blocks.ground_robot import (
        GroundRobotParams,
        ground_robot_limit_violation,
    )
    from formation_blocks.blocks.params import QuadrotorParams

    shape = formation_shape(response) if shape is None else np.asarray(shape, dtype=float)
    n = len(shape)
    fleet = list(fleet) if fleet else [quad_params or QuadrotorParams()] * n
    if len(fleet) != n:
        raise ValueError(f"fleet has {len(fleet)} vehicles, the response {n}: one per vehicle")
    xi, dxi = signal(response, "xi_c", 6), signal(response, "dxi_c", 6)
    ddxi = signal(response, "ddxi_c", 6)
    npts = xi.shape[1]
    # (4.10) and the point velocity (C6) are affine in the offset d: their values at
    # d = 0, e1, e2, e3 (one CasADi evaluation per sample and point) give every vehicle's
    a0, A, v0, B = _affine_kinematics(xi, dxi, ddxi)
    R = np.asarray(_rotation_map(npts)(xi[3:6])).reshape(3, 3, npts, order="F")
    d = np.einsum("ijt,nj->nit", R, shape)  # W_R_R(delta_c) r_rel,i, (4.5)
    a = a0[None] + np.einsum("ikt,nkt->nit", A, d)
    v = v0[None] + np.einsum("ikt,nkt->nit", B, d)
    velocity = {"point": v, "origin": np.broadcast_to(dxi[None, 0:3], v.shape),
                "zero": np.zeros_like(v)}[limits_velocity]  # fmt: skip
    over = np.zeros((n, npts))
    speed, turn = np.zeros((n, npts)), np.zeros((n, npts))
    for q in dict.fromkeys(fleet):  # each distinct set of constants once
        rows = [k for k, other in enumerate(fleet) if other == q]
        if isinstance(q, GroundRobotParams):  # its own limits model: speed and turn rate
            for k in rows:
                robot = ground_robot_limit_violation(q, v[k], a[k])
                speed[k], turn[k] = robot["speed"], robot["turn_rate"]
            continue
        hi, lo = _limits_at(q, velocity[rows])
        ak = a[rows]
        over[rows] = np.maximum(np.maximum(ak - hi, lo - ak), 0.0).max(axis=1)
    over_time = over.max(axis=0) if n else np.zeros(npts)
    return {
        "max": float(over_time.max(initial=0.0)),
        "over_time": over_time,
        "per_vehicle": over.max(axis=1, initial=0.0).tolist(),
        "max_speed": float(speed.max(initial=0.0)),
        "max_turn_rate": float(turn.max(initial=0.0)),
        "speed_per_vehicle": speed.max(axis=1, initial=0.0).tolist(),
        "turn_rate_per_vehicle": turn.max(axis=1, initial=0.0).tolist(),
    }


def _affine_kinematics(xi, dxi, ddxi):
    """(4.10) and the point velocity as ``a = a0 + A d``, ``v = v0 + B d`` per sample.

    Both are affine in the world-frame offset d (a = r_c'' + omega' x d + omega x
    (omega x d), v = r_c' + omega x d), so the one definition evaluated at d = 0
    and at the unit vectors gives a0, v0 (3, N) and A, B (3, 3, N) exactly.
    """
    npts = xi.shape[1]
    basis = np.concatenate([np.zeros((3, 1)), np.eye(3)], axis=1)  # d = 0, e1, e2, e3
    kin = _kinematics_map(4 * npts)
    a, v, _, _ = kin(np.repeat(xi, 4, axis=1), np.repeat(dxi, 4, axis=1),
                     np.repeat(ddxi, 4, axis=1), np.tile(basis, npts))  # fmt: skip
    a = np.asarray(a).reshape(3, npts, 4)
    v = np.asarray(v).reshape(3, npts, 4)
    A = (a[:, :, 1:] - a[:, :, :1]).transpose(0, 2, 1)  # (3, 3, N): column k = a(e_k) - a0
    B = (v[:, :, 1:] - v[:, :, :1]).transpose(0, 2, 1)
    return a[:, :, 0], A, v[:, :, 0], B


@lru_cache(maxsize=8)
def _kinematics_map(count: int) -> ca.Function:
    """(4.10) over ``count`` samples, built once per run length."""
    from formation_blocks.blocks.reference import required_acceleration_function

    return required_acceleration_function().map(count)


@lru_cache(maxsize=8)
def _rotation_map(npts: int) -> ca.Function:
    from formation_blocks.core.rotations import rotation_matrix

    delta = ca.SX.sym("delta", 3)
    R = ca.Function("W_R_R", [delta], [ca.reshape(rotation_matrix(delta), 9, 1)])
    return R.map(npts)


def _limits_at(quad_params, velocity: np.ndarray):
    """(3.65)-(3.66) of one vehicle at velocities (m, 3, N), from the one definition.

    The limits are affine in w = v|v| per axis (the drag (3.11)), so their values at
    v = 0 and v = e_k give them exactly for every velocity.
    """
    from formation_blocks.blocks.vehicle import acceleration_limits

    hi, lo = acceleration_limits(quad_params, np.concatenate([np.zeros((3, 1)), np.eye(3)], 1))
    slope_hi = np.diag(hi[:, 1:] - hi[:, :1])[None, :, None]  # d a_pos,k / d w_k
    slope_lo = np.diag(lo[:, 1:] - lo[:, :1])[None, :, None]
    w = velocity * np.abs(velocity)
    return hi[None, :, :1] + slope_hi * w, lo[None, :, :1] + slope_lo * w


def shape_error(response, start: float = J_START, shape=None) -> dict:
    """How far the vehicles are from the desired shape after the best rigid fit [m].

    At each instant the desired offsets r_rel,i are moved by the rotation R and
    translation t that bring them closest to the vehicles' positions r_i in the
    least-squares sense (Kabsch: R from the SVD of the cross-covariance of the
    centred point sets, a reflection excluded). What is left, |R r_rel,i + t -
    r_i| per vehicle, is formation keeping alone, whatever the frame does: a
    formation that is late, turned or displaced but holds its shape scores 0.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Instants before it are left out of ``max`` and ``mean`` [s] (0.5, as J).
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        ``over_time`` (RMS distance per sample), ``max`` (largest distance of
        any vehicle from ``start``), ``mean`` (time mean of the RMS from
        ``start``) and ``final`` (RMS at the last sample), all [m].
    """
    shape = formation_shape(response) if shape is None else np.asarray(shape, dtype=float)
    time = np.asarray(response.time)
    n = len(shape)
    P = np.stack([signal(response, f"r{i}", 3) for i in range(1, n + 1)]).transpose(2, 0, 1)
    Q = np.broadcast_to(shape, P.shape)
    Pc = P - P.mean(axis=1, keepdims=True)
    Qc = Q - Q.mean(axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(np.einsum("tni,tnj->tij", Qc, Pc))  # Kabsch: H = Qc' Pc
    sign = np.sign(np.linalg.det(np.einsum("tij,tjk->tik", U, Vt)))
    sign[sign == 0] = 1.0
    D = np.zeros((len(time), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = sign
    R = np.einsum("tji,tjk,tlk->til", Vt, D, U)  # R = V D U', no reflection
    fitted = np.einsum("tij,tnj->tni", R, Qc)
    dist = np.linalg.norm(fitted - Pc, axis=2)  # (N, n)
    rms = np.sqrt(np.mean(dist**2, axis=1))
    after = time >= start - 1e-12
    span = time[after][-1] - time[after][0] if after.sum() > 1 else 0.0
    mean = float(trapezoid(rms[after], time[after]) / span) if span > 0 else float(rms[-1])
    return {
        "over_time": rms,
        "max": float(dist[after].max(initial=0.0)),
        "mean": mean,
        "final": float(rms[-1]),
    }


def commanded_performance(
    response, start: float = J_START, end: float | None = None, shape=None
) -> dict:
    """J against the commanded frame: the vehicles against where xi^r puts them [m s].

    ``J_cmd = sum_i integral ||r^d_i(xi^r) - r_i||_1 dt``, (5.13)-(5.14) with the
    desired positions (4.5) of the *commanded* trajectory instead of the
    controlled one. J_total measures tracking of xi_contr, so refusing the
    manoeuvre lowers it; J_cmd does not reward that, and J_cmd <= J_total +
    J_ref (the triangle inequality).

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).
    start : float, optional
        Start of the integral [s] (ERRATA C9: 0.5).
    end : float, optional
        End of the integral [s]; the last sample by default.
    shape : array_like (n, 3), optional
        r_rel,i [m]; read back from the response (:func:`formation_shape`) by default.

    Returns
    -------
    dict
        ``J_cmd`` [m s] and ``J_cmd_axes`` (its x, y and z parts).
    """
    shape = formation_shape(response) if shape is None else np.asarray(shape, dtype=float)
    time = np.asarray(response.time)
    xi_r = signal(response, "xi_r", 6)
    n, N = len(shape), xi_r.shape[1]
    rd = _desired_positions(np.tile(xi_r, n), np.repeat(shape.T, N, axis=1)).reshape(3, n, N)
    r = np.stack([signal(response, f"r{i}", 3) for i in range(1, n + 1)], axis=1)
    axes = _integral(time, np.abs(rd - r).sum(axis=1), start, end)
    return {"J_cmd": float(axes.sum()), "J_cmd_axes": axes.tolist()}


def uncommanded_rotation(response) -> dict:
    """How far the controlled frame turns about axes the command never turns [rad].

    An Euler angle of xi^r is uncommanded when it, its rate and its acceleration
    are zero at every sample (the thesis trajectory commands alpha only, so beta
    and gamma). A controller that holds the frame still about those axes scores
    0; the thesis QP, trading them for the limits, may not.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run with ``xi_r``, ``dxi_r``, ``ddxi_r`` and ``xi_c``.

    Returns
    -------
    dict
        ``max`` (largest |angle| over the run) and ``final`` (at the last sample).
    """
    commanded = np.zeros(3, dtype=bool)
    for name in ("xi_r", "dxi_r", "ddxi_r"):
        commanded |= np.abs(signal(response, name, 6)[3:6]).max(axis=1) > 0
    angles = np.abs(signal(response, "xi_c", 6)[3:6][~commanded])
    if angles.size == 0:
        return {"max": 0.0, "final": 0.0}
    return {"max": float(angles.max()), "final": float(angles[:, -1].max())}
