"""Signals of a formation response by name, and the time integrals the measures share."""

from __future__ import annotations

import weakref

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
    outputs, rows = _outputs(response)
    if size is None:
        return np.asarray(outputs[_row(response, rows, name)])
    return outputs[[_row(response, rows, f"{name}[{k}]") for k in range(size)]]


def _row(response, rows: dict, label: str) -> int:
    """The row of ``label``; a missing one raises the ValueError of ``list.index``."""
    return rows[label] if label in rows else list(response.output_labels).index(label)


_SEEN: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _outputs(response) -> tuple[np.ndarray, dict]:
    """The outputs array of a response and each label's row, read once per response.

    ``response.outputs`` builds a new array on every access, and a label's row is a
    search of the labels; the metrics of a run read some 90 signals. Kept while the
    response lives, and read again when its data, labels or squeezing change.
    """
    entry = _entry(response)
    return entry[2], entry[3]


def _entry(response) -> tuple:
    """``(state, labels, outputs, rows, derived)`` of a response, current (see :func:`_outputs`)."""
    labels = response.output_labels
    state = (response.y, response.squeeze, response.transpose, response.issiso)
    try:
        seen = _SEEN.get(response)
    except TypeError:  # not weakly referable: read it now
        seen = None
    if seen is not None:
        (y, *rest), seen_labels = seen[0], seen[1]
        if y is state[0] and rest == list(state[1:]) and seen_labels == labels:
            return seen
    outputs = np.asarray(response.outputs)
    rows = {label: k for k, label in reversed(list(enumerate(labels)))}  # the first of equals
    entry = (state, list(labels), outputs, rows, {})
    try:
        _SEEN[response] = entry
    except TypeError:
        pass
    return entry


def _derived(response, key, compute):
    """``compute()``, kept with the response's outputs under ``key`` while they are current.

    A value several measures share (the desired positions of a trajectory for a
    shape, say) is computed once per response; it is dropped with the outputs it
    was computed from when the response's data, labels or squeezing change.
    ``key`` must name everything the value depends on beyond the outputs.
    """
    cache = _entry(response)[4]
    if key not in cache:
        cache[key] = compute()
    return cache[key]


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
