"""Signals of a formation response by name, and the time integrals the measures share."""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid, trapezoid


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
