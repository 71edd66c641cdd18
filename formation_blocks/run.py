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

import json
import math
import time
import warnings
from collections.abc import Mapping, MutableMapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np

from formation_blocks.blocks.consensus import NetworkedLinks
from formation_blocks.blocks.vehicle import LIMIT_PARAMS
from formation_blocks.bounds import (
    MAX_DELAY_ROUNDS,
    MAX_LINK_ROUNDS,
    MAX_OUTAGES_PER_LINK,
    MAX_VEHICLES,
    OUTPUT_STEP,
    THESIS_DURATION,
    TIME_TOLERANCE,
    DurationError,
    NetworkBoundError,
    SwarmSizeError,
    check_duration,
    check_network_size,
    check_run_duration,
    check_swarm_size,
    is_multiple,
)
from formation_blocks.core.diagram import Diagram
from formation_blocks.core.resolve import declared_params
from formation_blocks.engine.model import (
    DEFAULT_DT,
    MAX_GROWTH,
    RunStatus,
    check_run_size,
    compile_model,
    simulate,
)
from formation_blocks.formation import (
    formation_diagram,
    formation_initial_state,
    vehicle_constants,
)
from formation_blocks.metrics import (
    consensus_performance,
    run_metrics,
    signal,
    vehicle_count,
)

__all__ = [
    "FormationRun",
    "RunPlan",
    "execute",
    "run_formation",
    "check_duration",
    "check_network_size",
    "DurationError",
    "NetworkBoundError",
    "run_timepts",
    "measure_run",
    "THESIS_DURATION",
    "OUTPUT_STEP",
    # the bounds (formation_blocks.bounds), importable from here as before
    "TIME_TOLERANCE",
    "MAX_VEHICLES",
    "SwarmSizeError",
    "check_swarm_size",
    "MAX_LINK_ROUNDS",
    "MAX_DELAY_ROUNDS",
    "MAX_OUTAGES_PER_LINK",
    "is_multiple",
    "check_run_duration",
]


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
        :class:`~formation_blocks.engine.model.SimulationError` instead.
    """

    response: ct.TimeResponseData
    metrics: dict
    diagram: Diagram
    wall_time: float
    status: RunStatus = RunStatus.FINISHED


def _is_thesis_tree(graph) -> bool:
    from formation_blocks.blocks.graph import THESIS_TREE

    return (
        getattr(graph, "n", None) == THESIS_TREE.n
        and (graph.sparse_adjacency != THESIS_TREE.sparse_adjacency).nnz == 0
        and np.array_equal(graph.vl_links, THESIS_TREE.vl_links)
    )


def warn_ideal_graph(stacklevel: int = 2) -> None:
    """Warn that ideal links make the graph irrelevant (a graph other than the thesis tree).

    Parameters
    ----------
    stacklevel : int
        As for :func:`warnings.warn`, counted from the caller.
    """
    warnings.warn(
        "links='ideal' solves the consensus loop (4.4) exactly: every vehicle's "
        "error decays like exp(-kappa t) whatever the graph, so this graph gives "
        "the same result as any other linked to the virtual leader. Pass "
        "links='networked' to see the effect of the graph.",
        UserWarning,
        stacklevel=stacklevel + 1,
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
    duration = check_run_duration(duration)
    if diagram is None:
        graph = formation_kwargs.get("graph")
        if warn and graph is not None and formation_kwargs.get("links", "ideal") == "ideal":
            if not _is_thesis_tree(graph):
                warn_ideal_graph(stacklevel=3)
        check_swarm_size(formation_kwargs.get("n"))  # refuse n = 100000 before building
        if formation_kwargs.get("links", "ideal") == "networked":
            network = formation_kwargs.get("network") or NetworkedLinks()
            check_network_size(duration, network, formation_kwargs.get("faults", ()))
        if _own_limits(RunPlan(call_params=dict(params or {}))):
            formation_kwargs.setdefault("fleet_limits", True)  # the QP reads each vehicle's
        diagram = formation_diagram(**formation_kwargs)
    elif formation_kwargs:
        raise ValueError("give either a diagram or formation arguments, not both")
    elif not isinstance(diagram, Diagram):
        raise TypeError(f"diagram must be a Diagram, got {type(diagram).__name__}")
    plan = RunPlan(
        diagram=diagram,
        call_params=dict(params or {}),
        duration=duration,
        output_step=output_step,
        dt=dt,
        initial_state=initial_state,
    )
    result = execute([plan], warn=warn)[0]
    if isinstance(result, BaseException):
        raise result
    return result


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
        diagram.nstates, nvalues, steps + 1, duration / (dt or DEFAULT_DT), diagram.name,
        interval_steps=output_step / (dt or DEFAULT_DT), ninputs=len(diagram.inputs),
    )  # fmt: skip  # before anything is allocated
    timepts = np.linspace(0.0, duration, steps + 1)
    return timepts


UNDEFINED_UNHEARD = ("J_total", "J_r", "J_axes", "max_position_error",
                     "J_total_excluding_failed", "J_total_including_failed")  # fmt: skip
"""Metrics measured against the vehicles' own copy of the reference (r_i^d from xi_i): when
no vehicle ever heard the virtual leader they compare a hover with itself, so they are
NaN, not 0 (``J_cmd``, against the commanded frame, stays)."""


def reference_heard(response) -> bool:
    """False if the virtual leader's reference moved but no vehicle's xi_i ever did.

    Every xi_i starts at the same value (ERRATA C1) and changes only by what reaches the
    vehicles from the virtual leader, so a run in which no xi_i ever changes while xi^r
    does is one in which nobody heard the reference (its links down from the start, or
    every packet lost). A reference that never moves (a hover) counts as heard.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run.

    Returns
    -------
    bool
    """
    xi_r = signal(response, "xi_r", 6)
    if np.array_equal(xi_r, np.broadcast_to(xi_r[:, :1], xi_r.shape)):
        return True
    for i in range(1, vehicle_count(response) + 1):
        xi = signal(response, f"xi{i}", 6)
        if not np.array_equal(xi, np.broadcast_to(xi[:, :1], xi.shape)):
            return True
    return False


def measure_run(
    response, diagram: Diagram, warn: bool = True, params: dict | None = None
) -> tuple[dict, RunStatus]:
    """The metrics and status of one formation run, as :func:`run_formation` reports them.

    Parameters
    ----------
    response : control.TimeResponseData
        The engine's response of ``diagram`` (or of a model of the same structure).
    diagram : Diagram
        The model that ran (its ``info`` names faults).
    warn : bool
        Warn once if the correction QP was infeasible at some instants.
    params : dict, optional
        The run's call-time params: each vehicle is held to its own limits
        (:func:`~formation_blocks.formation.vehicle_constants`).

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
        fleet = vehicle_constants(diagram, params) if "vehicle" in diagram.info else None
        metrics = run_metrics(response, warn=warn, fleet=fleet)
    metrics["J_alpha"] = consensus_performance(response)
    if diagram.info.get("links") == "networked":  # what the network costs
        from formation_blocks.network.model import consensus_lag

        metrics.update(consensus_lag(response))
    if diagram.info.get("faults"):  # who failed, who was cut off, J with and without them
        from formation_blocks.network.faults import fault_metrics

        metrics.update(fault_metrics(response, diagram.info, metrics))
    if diagram.info.get("links") == "networked":
        metrics["reference_heard"] = reference_heard(response)
        if not metrics["reference_heard"]:  # J against a reference nobody had: undefined
            for key in UNDEFINED_UNHEARD:
                if key in metrics:
                    value = metrics[key]
                    metrics[key] = [math.nan] * len(value) if isinstance(value, list) else math.nan
    status = RunStatus.LIMITS_INFEASIBLE if metrics["qp_infeasible_steps"] else RunStatus.FINISHED
    metrics["status"] = status.value
    return metrics, status


# --------------------------------------------------------------------------- the run path
#
# Every run -- run_formation, Scenario.run, each run of a sweep -- is a RunPlan
# given to execute(). A plan names the model (a diagram, or the arguments of
# formation_diagram), the values it runs with and how it is simulated. Plans
# with the same ``structure`` share one compiled model: the values the model
# declares as python-control params become the columns of one batch, and any
# other value a plan carries splits the group by that value, so that a value a
# build fixes is never taken from another run.


@dataclass(frozen=True)
class RunPlan:
    """One formation run: which model, with which values, simulated how.

    Attributes
    ----------
    build : mapping
        Arguments of :func:`~formation_blocks.formation_diagram` (ignored when
        ``diagram`` is given).
    diagram : Diagram, optional
        A model already built.
    params : mapping
        Values that may be passed as python-control params of the model built
        from ``build`` (a sweep's columns: the vehicle constants, gains, r_rel,i,
        ...). Each is a call-time param where the built model declares it and its
        build did not fix it (``diagram.info["fixed_params"]``); otherwise it is
        part of the structure, and plans that differ in it do not share a model.
    call_params : mapping
        python-control params always passed at call time (``run_formation(params=)``).
    duration, output_step, dt : float
        As for :func:`run_formation`.
    options : mapping
        Further keyword arguments of :func:`~formation_blocks.simulate` (a
        scenario's ``[run]`` keys beyond these), passed unchanged.
    initial_state : array_like, optional
        Start state; ERRATA C1's start of the model at this run's values when None.
    structure : str, optional
        Equal for plans whose models are equal up to ``params`` (a sweep's key);
        None: a model of its own.
    """

    build: Mapping[str, Any] = field(default_factory=dict)
    diagram: Diagram | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    call_params: Mapping[str, Any] = field(default_factory=dict)
    duration: float = THESIS_DURATION
    output_step: float | None = None
    dt: float | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    initial_state: Any = None
    structure: str | None = None


def _json(value) -> str:
    return json.dumps(value, sort_keys=True, default=lambda a: np.asarray(a, dtype=float).tolist())


def _model(
    plan: RunPlan, models: MutableMapping | None, key, fleet_limits: bool = False
) -> tuple[Diagram, Any]:
    """The (diagram, compiled model) of a plan's structure: from ``models`` or built.

    ``fleet_limits``: some run gives a vehicle a limit constant of its own
    (``vehicle3.m``), so the correction is built to read each vehicle's.
    """
    entry = None if models is None or key is None else models.pop(key, None)
    if entry is None:
        build = dict(plan.build)
        if fleet_limits and build.get("fleet_limits") is None:
            build["fleet_limits"] = True
        diagram = plan.diagram if plan.diagram is not None else formation_diagram(**build)
        entry = (diagram, compile_model(diagram) if models is not None else None)
    if models is not None and key is not None:
        models[key] = entry  # most recently used last: the caller bounds the size
    return entry


def _fixed(plan: RunPlan, diagram: Diagram, model) -> list[str]:
    """The plan's ``params`` that are not call-time params of this model (sorted)."""
    declared = declared_params(diagram, None if model is None else model.block)
    fixed = set(diagram.info.get("fixed_params", ()))
    return sorted(k for k in plan.params if k not in declared or k in fixed)


def _check_fleet_limits(diagram: Diagram, plans) -> None:
    """Refuse a vehicle's own limit constant on a model whose correction reads the fleet's."""
    if diagram.info.get("fleet_limits", True):
        return
    names = sorted({k for plan in plans for k in (*plan.params, *plan.call_params)
                    if k.startswith("vehicle") and k.partition(".")[2] in LIMIT_PARAMS})  # fmt: skip
    raise ValueError(
        f"params {names}: this formation's reference correction reads the fleet's limit "
        "constants (m, ft_max, ...), so a vehicle's own value would change the vehicle but "
        "not the corridor; build it with formation_diagram(..., fleet_limits=True)"
    )


def _own_limits(plan: RunPlan) -> bool:
    """Whether the plan gives a vehicle a limit constant of its own (``vehicle3.ft_max``)."""
    return any(
        k.startswith("vehicle") and k.partition(".")[2] in LIMIT_PARAMS
        for k in (*plan.params, *plan.call_params)
    )


def execute(
    plans: Sequence[RunPlan], warn: bool = True, models: MutableMapping | None = None
) -> list:
    """Run ``plans``: the one definition of a formation run.

    :func:`run_formation`, :meth:`Scenario.run <formation_blocks.scenario.Scenario.run>`
    and every run of a sweep come here. Plans with the same ``structure`` are
    simulated as one batch of one compiled model (identical runs once); each
    run is measured by :func:`measure_run`.

    Parameters
    ----------
    plans : sequence of RunPlan
        The runs.
    warn : bool
        Warn once per run if the correction QP was infeasible at some instants.
    models : dict, optional
        A cache of compiled models by structure, kept by the caller across
        calls (a sweep worker's); without it each structure is built afresh.

    Returns
    -------
    list
        Per plan, its :class:`FormationRun`, or the exception that run raised
        (a run that fails does not stop the others).
    """
    out: list[Any] = [None] * len(plans)
    groups: dict[Any, list[int]] = {}
    for i, plan in enumerate(plans):
        key = ("own", i) if plan.structure is None else plan.structure
        groups.setdefault(key, []).append(i)
    for key, members in groups.items():
        _run_group(plans, members, key if isinstance(key, str) else None, warn, models, out)
    return out


def _run_group(plans, members, key, warn, models, out) -> None:
    first = plans[members[0]]
    own_limits = first.diagram is None and any(_own_limits(plans[i]) for i in members)
    if own_limits and key is not None and "|fleet_limits" not in key:
        key = f"{key}|fleet_limits"
    try:
        check_run_duration(first.duration)  # before anything is built
        diagram, model = _model(first, models, key, own_limits)
        fixed = _fixed(first, diagram, model)
        if first.diagram is not None and any(_own_limits(plans[i]) for i in members):
            _check_fleet_limits(diagram, [plans[i] for i in members])
    except Exception as err:  # noqa: BLE001 - recorded per run
        for i in members:
            out[i] = err
        return
    parts: dict[str, list[int]] = {}
    for i in members:
        parts.setdefault(_json([plans[i].params.get(k) for k in fixed]), []).append(i)
    if len(parts) > 1:  # a value the model does not take at call time: a model per value
        for value, part in parts.items():
            _run_group(plans, part, f"{key}|{value}", warn, models, out)
        return
    _simulate_group(plans, members, diagram, model, fixed, warn, out)


def _call_params(plan: RunPlan, fixed) -> dict:
    params = {k: v for k, v in plan.params.items() if k not in fixed}
    return params | dict(plan.call_params)


def _start(plan: RunPlan, diagram: Diagram, params: dict):
    if plan.initial_state is not None:
        return plan.initial_state
    if params and "shape" in diagram.info:
        return formation_initial_state(diagram, params)  # at this run's m and r_rel,i
    return diagram.info.get("initial_state")


def _simulate_group(plans, members, diagram, model, fixed, warn, out) -> None:
    first = plans[members[0]]
    try:
        check_run_duration(first.duration)
        timepts = run_timepts(diagram, first.duration, first.output_step, first.dt)
        columns = [_call_params(plans[i], fixed) for i in members]
        starts = [_start(plans[i], diagram, c) for i, c in zip(members, columns, strict=True)]
    except Exception as err:  # noqa: BLE001 - recorded per run
        for i in members:
            out[i] = err
        return
    if len(members) == 1 or model is None:
        for i, params, x0 in zip(members, columns, starts, strict=True):
            plan = plans[i]
            start = time.perf_counter()
            try:
                run = simulate if model is None else _bound(model)
                response = run(
                    diagram,
                    timepts,
                    initial_state=x0,
                    dt=plan.dt,
                    params=params or None,
                    **plan.options,
                )
            except Exception as err:  # noqa: BLE001 - recorded per run
                out[i] = err
                continue
            out[i] = _measured(response, diagram, time.perf_counter() - start, warn, params)
        return
    unique: dict[str, int] = {}
    order = [
        unique.setdefault(_json([c, x0]), len(unique))
        for c, x0 in zip(columns, starts, strict=True)
    ]
    picks = [order.index(k) for k in range(len(unique))]
    start = time.perf_counter()
    try:
        P = np.column_stack([model.param_vector(columns[k]) for k in picks])
        X0 = np.column_stack([np.asarray(starts[k], dtype=float) for k in picks])
        results = _simulate_batch(model, timepts, first.dt, P, X0, first.options)
    except Exception as err:  # noqa: BLE001 - recorded per run
        results = [err] * len(picks)
    wall = (time.perf_counter() - start) / max(1, len(picks))
    for j, (i, k) in enumerate(zip(members, order, strict=True)):
        result = results[k]
        out[i] = (
            result
            if isinstance(result, BaseException)
            else _measured(result, diagram, wall, warn, columns[j])
        )


def _bound(model):
    """``simulate(diagram, ...)`` on a model compiled already (a sweep worker's)."""

    def run(_diagram, timepts, **kwargs):
        return model.simulate(timepts, **kwargs)

    return run


def _measured(response, diagram, wall, warn, params=None):
    try:
        metrics, status = measure_run(response, diagram, warn, params)
    except Exception as err:  # noqa: BLE001 - recorded per run
        return err
    return FormationRun(response, metrics, diagram, wall, status)


def _simulate_batch(model, timepts, dt, P: np.ndarray, X0: np.ndarray, options) -> list:
    """Responses (or the exception of each failed run) of runs of one compiled model.

    Each run is checked up front as it would be alone (the engine's refusal of a
    step past the stability limit, the only check before its first step); the
    others run as one batch. A run whose batch result is not finite or grew past
    the engine's bound is run again alone, which gives its error exactly as an
    unbatched run does; if the batch itself raises (a QP fed inf), every run of
    it is run alone.
    """
    runs = P.shape[1]
    out: list[Any] = [None] * runs

    def alone(r: int) -> Any:
        try:
            return model.simulate(
                timepts, initial_state=X0[:, r], dt=dt, params=P[:, r], **options
            )
        except Exception as err:  # noqa: BLE001 - recorded per run
            return err

    live = []
    for r in range(runs):
        try:
            model.check_step(timepts, P[:, r], X0[:, r], dt=dt, **options)
            live.append(r)
        except Exception as err:  # noqa: BLE001 - recorded per run
            out[r] = err
    if not live:
        return out
    try:
        batch = model.simulate_batch(
            timepts, P[:, live], initial_state=X0[:, live], dt=dt, check_finite=False, **options
        )
    except Exception:  # noqa: BLE001 - one run broke the batch: each alone
        batch = [None] * len(live)
    for r, response in zip(live, batch, strict=True):
        if response is not None:
            X = np.asarray(response.states)
            scale = max(1.0, float(np.max(np.abs(X0[:, r]), initial=0.0)),
                        float(np.max(np.abs(response.inputs), initial=0.0)))  # fmt: skip
            finite = np.all(np.isfinite(X)) and np.all(np.isfinite(response.outputs))
            if finite and float(np.max(np.abs(X), initial=0.0)) <= 0.5 * MAX_GROWTH * scale:
                out[r] = response
                continue
        out[r] = alone(r)
    return out
