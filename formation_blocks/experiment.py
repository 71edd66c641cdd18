"""One call per formation run: build, simulate with the engine, measure.

>>> import formation_blocks as fb
>>> run = fb.run_formation(correction=True, duration=1.0)
>>> run.response.outputs.shape[1]
101
>>> {"J_total", "J_r", "J_alpha"} <= set(run.metrics)
True
>>> run.status.value
'finished'
"""

from __future__ import annotations

import math
import numbers
import time
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np

from .diagram import Diagram
from .engine import DEFAULT_DT, RunStatus, check_run_size, simulate
from .formation import formation_diagram, formation_initial_state
from .metrics import J_START, consensus_performance, run_metrics

__all__ = [
    "FormationRun",
    "run_formation",
    "check_duration",
    "DurationError",
    "run_timepts",
    "measure_run",
    "THESIS_DURATION",
    "OUTPUT_STEP",
]

THESIS_DURATION = 12.0
"""t_sim of Section 5.2.3 [s]."""
OUTPUT_STEP = 0.01
"""Spacing of the reported samples [s] (the integrator's step is finer)."""

TIME_TOLERANCE = 1e-9
"""Relative tolerance when one time must be a whole number of another."""


class DurationError(ValueError):
    """A run length or output step that cannot be simulated.

    Parameters
    ----------
    key : str
        ``"duration"`` or ``"output_step"``: the value that is wrong.
    value : object
        The value given.
    problem : str
        What is wrong, starting with the value (``"12.005 s is not ..."``).
    """

    def __init__(self, key: str, value, problem: str):
        self.key, self.value, self.problem = key, value, problem
        super().__init__(f"{key} = {problem}")


def is_multiple(big: float, small: float) -> bool:
    """True if ``big`` is a whole number (>= 1) of ``small``, to :data:`TIME_TOLERANCE`.

    Parameters
    ----------
    big, small : float
        Positive times [s].

    Returns
    -------
    bool
    """
    ratio = big / small
    whole = round(ratio)
    return whole >= 1 and abs(ratio - whole) <= TIME_TOLERANCE * max(1.0, ratio)


def check_duration(
    duration,
    output_step: float | None = None,
    *,
    shortest: float = 0.0,
    longest: float = math.inf,
) -> float:
    """Check a run length (and its output step); the one check every entry point uses.

    :func:`run_formation`, the scenario's ``[run]`` table, the Chapter 5 study
    and its ``--duration`` option all call this.

    Parameters
    ----------
    duration : float
        Simulated time [s]: finite and positive (or in ``[shortest, longest]``).
    output_step : float, optional
        Spacing of the reported samples [s]; if given, it must be positive, at
        most ``duration``, and ``duration`` a whole number of it.
    shortest, longest : float, optional
        Range the caller accepts [s]; by default any positive time.

    Returns
    -------
    float
        ``duration`` as a float.

    Raises
    ------
    DurationError
        Naming ``duration`` or ``output_step`` and the problem.

    Examples
    --------
    >>> check_duration(12.0, 0.01)
    12.0
    >>> try:
    ...     check_duration(1.005, 0.01)
    ... except DurationError as err:
    ...     print(err.key, "-", err.problem)
    duration - 1.005 s is not a whole number of output steps of 0.01 s: round it to 1 s
    """
    if isinstance(duration, bool) or not isinstance(duration, numbers.Real):
        raise DurationError("duration", duration, f"{duration!r} is not a number of seconds")
    value = float(duration)
    if not (math.isfinite(value) and value > 0):
        raise DurationError("duration", duration, f"{duration!r}: must be a positive time in s")
    if not shortest <= value <= longest:
        raise DurationError(
            "duration", duration, f"{value:g} s: must lie in [{shortest:g}, {longest:g}] s"
        )
    if output_step is None:
        return value
    if isinstance(output_step, bool) or not (
        isinstance(output_step, int | float) and math.isfinite(output_step) and output_step > 0
    ):
        raise DurationError(
            "output_step", output_step, f"{output_step!r}: must be a positive time in s"
        )
    if output_step > value * (1 + TIME_TOLERANCE):
        raise DurationError(
            "output_step",
            output_step,
            f"{output_step:g} s is longer than the duration {value:g} s",
        )
    if not is_multiple(value, output_step):
        raise DurationError(
            "duration",
            duration,
            f"{value:g} s is not a whole number of output steps of {output_step:g} s: "
            f"round it to {max(1, round(value / output_step)) * output_step:g} s",
        )
    return value


@dataclass
class FormationRun:
    """The result of :func:`run_formation`.

    Attributes
    ----------
    response : control.TimeResponseData
        Every named output of the formation model over time.
    metrics : dict
        ``J_total``, ``J_r``, ``max_position_error``, ``max_limit_violation``,
        ``qp_infeasible_steps`` and, for every run, ``J_alpha``.
    diagram : Diagram
        The model that ran (blocks, wiring, options in ``diagram.info``).
    wall_time : float
        Seconds spent simulating (compilation included on a first run).
    status : RunStatus
        ``FINISHED``, or ``LIMITS_INFEASIBLE`` when the correction QP could
        not keep the limits at some instants (it then applied the
        least-violation correction). A diverged run raises
        :class:`~formation_blocks.engine.SimulationError` instead.
    """

    response: ct.TimeResponseData
    metrics: dict
    diagram: Diagram
    wall_time: float
    status: RunStatus = RunStatus.FINISHED


def _is_thesis_tree(graph) -> bool:
    from .graph import THESIS_TREE

    return (
        getattr(graph, "n", None) == THESIS_TREE.n
        and (graph.sparse_adjacency != THESIS_TREE.sparse_adjacency).nnz == 0
        and np.array_equal(graph.vl_links, THESIS_TREE.vl_links)
    )


def run_formation(
    duration: float = THESIS_DURATION,
    output_step: float | None = None,
    dt: float | None = None,
    diagram: Diagram | None = None,
    warn: bool = True,
    initial_state=None,
    params: dict | None = None,
    **formation_kwargs,
) -> FormationRun:
    """Build the Figure 4.3 model, simulate it with the engine and measure it.

    Parameters
    ----------
    duration : float
        Simulated time [s] (thesis: 12).
    output_step : float, optional
        Spacing of the reported samples [s]; default :data:`OUTPUT_STEP`
        (0.01 s), whatever the links' sample period (the engine integrates on
        its own grid and reports at any instant).
    dt : float, optional
        Integrator step (engine default when None).
    diagram : Diagram, optional
        A model already built; otherwise ``formation_diagram(**formation_kwargs)``.
    warn : bool
        Warn once if the correction QP was infeasible at some instants.
    initial_state : array_like, optional
        Start state; the formation's own (ERRATA C1, ``diagram.info
        ["initial_state"]``) by default: vehicles hovering at r_rel,i and the
        states of blocks added to a vehicle at their equilibrium there
        (:func:`formation_blocks.formation_initial_state`; recomputed with
        ``params`` when they are given). It is passed to the engine
        explicitly: :func:`formation_blocks.simulate`, like python-control,
        starts from zero when it is not given.
    params : dict, optional
        Parameter values for this run (python-control params, e.g.
        ``{"kappa": 50.0, "kp": 80.0}``), without rebuilding the model.
    **formation_kwargs
        Arguments of :func:`formation_blocks.formation_diagram` (``n``,
        ``shape``, ``graph``, ``links``, ``correction``, ``trajectory`` ...).

        With the default ``links="ideal"`` the consensus loop (4.4) is solved
        exactly and every vehicle's consensus error decays like
        ``exp(-kappa t)`` on *any* graph linked to the virtual leader, so the
        ``graph`` does not change the result (notebook 2 shows why). Passing a
        ``graph`` other than the thesis tree with ideal links therefore warns; use
        ``links="networked"`` to see the graph's effect.

    Returns
    -------
    FormationRun
    """
    duration = check_duration(duration)
    if duration < J_START:
        raise DurationError(
            "duration", duration,
            f"{duration:g} s ends before J (5.13)-(5.14) starts at {J_START:g} s (ERRATA C9): "
            f"run for at least {J_START:g} s, or simulate the diagram with fb.simulate",
        )  # fmt: skip
    if diagram is None:
        graph = formation_kwargs.get("graph")
        if warn and graph is not None and formation_kwargs.get("links", "ideal") == "ideal":
            if not _is_thesis_tree(graph):
                warnings.warn(
                    "links='ideal' solves the consensus loop (4.4) exactly: every vehicle's "
                    "error decays like exp(-kappa t) whatever the graph, so this graph gives "
                    "the same result as any other linked to the virtual leader. Pass "
                    "links='networked' to see the effect of the graph.",
                    UserWarning,
                    stacklevel=2,
                )
        from .scenario import _check_swarm_size  # refuse n = 100000 before building

        _check_swarm_size(formation_kwargs.get("n"))
        diagram = formation_diagram(**formation_kwargs)
    elif formation_kwargs:
        raise ValueError("give either a diagram or formation arguments, not both")
    elif not isinstance(diagram, Diagram):
        raise TypeError(f"diagram must be a Diagram, got {type(diagram).__name__}")
    timepts = run_timepts(diagram, duration, output_step, dt)
    if initial_state is None and params and "shape" in diagram.info:
        initial_state = formation_initial_state(diagram, params)  # added states at this run's m
    elif initial_state is None:
        initial_state = diagram.info.get("initial_state")
    start = time.perf_counter()
    response = simulate(diagram, timepts, initial_state=initial_state, dt=dt, params=params)
    wall = time.perf_counter() - start
    metrics, status = measure_run(response, diagram, warn)
    return FormationRun(response, metrics, diagram, wall, status)


def run_timepts(diagram: Diagram, duration: float, output_step: float | None, dt) -> np.ndarray:
    """The output times of a run of ``diagram`` (checked), as :func:`run_formation` uses them.

    Parameters
    ----------
    diagram : Diagram
        The model.
    duration : float
        Simulated time [s].
    output_step : float or None
        Spacing of the reported samples [s]; see :func:`run_formation`.
    dt : float or None
        Integrator step [s] (checked here, used by the engine).

    Returns
    -------
    numpy.ndarray
        ``0, output_step, ..., duration``.
    """
    if output_step is None:  # whatever the sample period: the engine reports at any instant
        output_step = OUTPUT_STEP
    check_duration(duration, output_step)
    steps = int(round(duration / output_step))
    if dt is not None and not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r} must be a positive step in s")
    nvalues = diagram.nstates + len(diagram.outputs) + len(diagram.inputs)
    check_run_size(
        diagram.nstates, nvalues, steps + 1, duration / (dt or DEFAULT_DT), diagram.name
    )  # before anything is allocated
    timepts = np.linspace(0.0, duration, steps + 1)
    return timepts


def measure_run(response, diagram: Diagram, warn: bool = True) -> tuple[dict, RunStatus]:
    """The metrics and status of one formation run, as :func:`run_formation` reports them.

    Parameters
    ----------
    response : control.TimeResponseData
        The engine's response of ``diagram`` (or of a model of the same structure).
    diagram : Diagram
        The model that ran (its ``info`` names faults).
    warn : bool
        Warn once if the correction QP was infeasible at some instants.

    Returns
    -------
    metrics : dict
        :func:`~formation_blocks.metrics.run_metrics`, ``J_alpha``, the fault
        metrics of a run with faults, and ``status``.
    status : RunStatus
    """
    with warnings.catch_warnings():
        if not warn:
            warnings.simplefilter("ignore", RuntimeWarning)
        metrics = run_metrics(response, warn=warn)
    metrics["J_alpha"] = consensus_performance(response)
    if diagram.info.get("links") == "networked":  # what the network costs (issue 11)
        from .network import consensus_lag

        metrics.update(consensus_lag(response))
    if diagram.info.get("faults"):  # who failed, who was cut off, J with and without them
        from .faults import fault_metrics

        metrics.update(fault_metrics(response, diagram.info, metrics))
    status = RunStatus.LIMITS_INFEASIBLE if metrics["qp_infeasible_steps"] else RunStatus.FINISHED
    metrics["status"] = status.value
    return metrics, status
