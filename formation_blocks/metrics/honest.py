"""Measures a controller that does not fly the manoeuvre cannot pass: the shape
error after the best rigid fit, J against the commanded frame, uncommanded rotation."""

from __future__ import annotations

import numpy as np
from scipy.integrate import trapezoid

from formation_blocks.metrics.desired import _desired_over, formation_shape
from formation_blocks.metrics.signals import J_START, _integral, signal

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
    Pc = P - P.mean(axis=1, keepdims=True)
    qc = shape - shape.mean(axis=0)  # the shape is the same at every sample
    Qc = np.broadcast_to(qc, P.shape)
    U, _, Vt = np.linalg.svd(np.einsum("ni,tnj->tij", qc, Pc))  # Kabsch: H = Qc' Pc
    sign = np.sign(_det3(U) * _det3(Vt))  # det(U V') of orthogonal U, V': +-1
    sign[sign == 0] = 1.0
    D = np.ones((len(time), 1, 3))
    D[:, 0, 2] = sign
    R = (Vt.transpose(0, 2, 1) * D) @ U.transpose(0, 2, 1)  # R = V D U', no reflection
    fitted = Qc @ R.transpose(0, 2, 1)  # R r_rel,i (centred), per sample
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


def _det3(A: np.ndarray) -> np.ndarray:
    """Determinants of a stack of 3 x 3 matrices (N, 3, 3), by cofactors."""
    return (
        A[:, 0, 0] * (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1])
        - A[:, 0, 1] * (A[:, 1, 0] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 0])
        + A[:, 0, 2] * (A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0])
    )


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
    n = len(shape)
    rd = _desired_over(response, "xi_r", shape)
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
