"""Thesis Chapter 5 end to end: the runs, Figures 5.1-5.20, ``summary.json`` and ``summary.md``.

``formation-blocks thesis --out DIR [--duration S]`` runs

(a) the formation with **ideal links and reference correction** (Section 5.5.2),
(b) the same **without correction** (Section 5.5.1; with (a) the J comparison of
    Section 5.5.3),
(c) **networked links without correction** (sampled, one period of delay,
    ERRATA C4) for the reference consensus of Section 5.3 (Figures 5.6-5.7) and
    the sampled maximum-distance consensus of Section 5.4 (Figure 5.8, beside
    the ideal-links run where zeta_3 = zeta^r at once, as in the thesis),
(d) the hover study of Section 5.1 (:mod:`analysis.hover`, Figures 5.1-5.3 and
    the ``poles``, ``step_info``, ``accel_limits``, ``terminal_velocity`` keys),
    in a worker process while (a)-(c) run when the machine has two cores,

and writes into DIR ``fig5_01.png`` ... ``fig5_20.png`` (one per thesis
figure), ``summary.json``, ``summary.md`` and ``hover/`` (the hover study's own
products). Everything is written into a temporary sibling folder and moved
into place at the end (:func:`analysis.atomic_output_dir`): if anything fails,
DIR is left as it was; an existing DIR keeps its other files, and each product
in it is replaced by one rename, ``summary.json`` last.

Python API::

    >>> from analysis.chapter5 import run_chapter5        # doctest: +SKIP
    >>> summary = run_chapter5("results", duration=12.0)  # doctest: +SKIP
    >>> summary["without_correction"]["J_total"] / summary["with_correction"]["J_total"]  # doctest: +SKIP
    4.25...

:func:`thesis_runs` gives the three formation runs (python-control
``TimeResponseData`` with every named signal, plus metrics) without writing
anything, for notebooks.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import math
import multiprocessing
import os
import re
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from formation_blocks.blocks.consensus import NetworkedLinks, true_max_distance
from formation_blocks.blocks.graph import THESIS_TREE
from formation_blocks.blocks.trajectory import THESIS_TRAJECTORY
from formation_blocks.core.conventions import conventions_summary, summary_entry
from formation_blocks.core.tables import markdown_table
from formation_blocks.engine.model import DEFAULT_DT
from formation_blocks.formation import formation_diagram
from formation_blocks.metrics import (
    COMPLETION_POSITION_TOL,
    HONEST_KEYS,
    HONEST_UNITS,
    MANOEUVRE_KEYS,
    MANOEUVRE_UNITS,
    QP_SLACK_TOL,
    limit_violation,
    signal,
)
from formation_blocks.run import (
    OUTPUT_STEP,
    THESIS_DURATION,
    DurationError,
    FormationRun,
    check_duration,
    run_formation,
)
from formation_blocks.viz.style import slide_style

from . import InputError, atomic_output_dir, jsonable, raise_if_signalled, write_json
from . import figures as fig

__all__ = [
    "FIGURES",
    "FigureSpec",
    "Chapter5Runs",
    "HOVER_KEYS",
    "RUN_NAMES",
    "SNAPSHOT_TIMES",
    "ZETA_VEHICLE",
    "add_arguments",
    "chapter5_summary",
    "format_summary",
    "format_table",
    "main",
    "run_chapter5",
    "thesis_runs",
    "write_figures",
]

ProgressCallback = Callable[[int, int, str], None]
"""``progress(done, total, label)``: called after each step of :func:`run_chapter5`."""


@dataclass(frozen=True)
class FigureSpec:
    """One figure of thesis Chapter 5 and the file that reproduces it."""

    number: str
    """Thesis figure number, e.g. ``"5.9"``."""
    caption: str
    """The thesis caption."""
    shows: str
    """What the reproduction draws."""

    @property
    def filename(self) -> str:
        """``fig5_09.png`` for Figure 5.9."""
        chapter, index = self.number.split(".")
        return f"fig{chapter}_{int(index):02d}.png"


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("5.1", "Step response of the altitude controller.",
               "1 m step in z_des: linearized vs saturated nonlinear vehicle (analysis.hover)"),
    FigureSpec("5.2", "Step response of cascaded controller in x-axis direction.",
               "1 m step in x_des, with the pitch command and its limit (analysis.hover)"),
    FigureSpec("5.3", "Step response of cascaded controller in y-axis direction.",
               "1 m step in y_des, with the roll command and its limit (analysis.hover)"),
    FigureSpec("5.4", "Minimum spanning tree for G with VL connection.",
               "the thesis tree (ERRATA C8), vehicles layered by hop distance from the VL"),
    FigureSpec("5.5", "Evolution of the virtual reference frame state xi^r.",
               "xi^r(t): origin position and Euler angles, trajectory (5.5)-(5.10)"),
    FigureSpec("5.6", "Consensus algorithm for alpha_i value of xi_i.",
               "alpha_i of every vehicle vs alpha^r and the error, networked links, no correction"),
    FigureSpec("5.7", "Performance of consensus algorithm for alpha_i value of xi_i.",
               "J_alpha (5.11) per vehicle as bars, annotated with the hop distance"),
    FigureSpec("5.8", "Maximum distance estimate zeta_3 of vehicle three and true values zeta^r.",
               "zeta_3 vs zeta^r (max and min per axis), ideal links and networked links"),
    FigureSpec("5.9", "Vehicle positions for four instants of time without reference correction.",
               "3-D snapshots: desired (dots), actual (diamonds), frame cube, origin trajectory"),
    FigureSpec("5.10", "Required acceleration a_max1 and quadrotor limits without reference "
               "correction.", "a_max1 (4.10) per axis with the velocity-dependent corridor"),
    FigureSpec("5.11", "Required acceleration a_max2 and quadrotor limits without reference "
               "correction.", "a_max2 (4.11) per axis with the velocity-dependent corridor"),
    FigureSpec("5.12", "Vehicle positions for four instants of time with reference correction.",
               "3-D snapshots as Figure 5.9, with correction"),
    FigureSpec("5.13", "Required acceleration a_max1 and quadrotor limits with reference "
               "correction.", "a_max1 (4.10) per axis with the corridor, with correction"),
    FigureSpec("5.14", "Required acceleration a_max2 and quadrotor limits with reference "
               "correction.", "a_max2 (4.11) per axis with the corridor, with correction"),
    FigureSpec("5.15", "Controlled reference state xi^r_contr versus xi^r.",
               "translation: x_c, y_c, z_c of xi_contr vs xi^r, value and rate"),
    FigureSpec("5.16", "Controlled reference state xi^r_contr versus xi^r.",
               "rotation: alpha, beta, gamma of xi_contr vs xi^r, value and rate"),
    FigureSpec("5.17", "Correction vector c_a.", "the six components of c_a over time"),
    FigureSpec("5.18", "Total formation performance.",
               "J_total (5.14) with and without correction as bars, and running over time"),
    FigureSpec("5.19", "Vehicle performance without reference correction.",
               "running J_ri (5.13) per vehicle, without correction"),
    FigureSpec("5.20", "Vehicle performance with reference correction.",
               "running J_ri (5.13) per vehicle, with correction"),
)  # fmt: skip
"""Figures 5.1-5.20: number, thesis caption, what the file shows."""

_FIGURE = {spec.number: spec for spec in FIGURES}

SNAPSHOT_TIMES = (2.0, 5.0, 8.0, 12.0)
"""Instants of Figures 5.9 and 5.12 [s] for the 12-s run (scaled for other durations)."""
SNAPSHOT_CAPTIONS = ("rising", "rotation sets in", "after the rotation", "end")
"""What the thesis says each panel a)-d) shows (Section 5.5.1)."""

ZETA_VEHICLE = 3
"""Vehicle whose maximum-distance estimate Figure 5.8 plots."""

RUN_NAMES = ("with_correction", "without_correction", "networked")
"""Keys of the three formation runs in ``timing`` and :class:`Chapter5Runs`."""

HOVER_KEYS = ("poles", "step_info", "accel_limits", "terminal_velocity")
"""Keys of the hover study's summary that ``summary.json`` carries at its top level."""

MIN_DURATION = 1.0
"""Shortest run [s]: the performance integrals (5.13) start at 0.5 s (ERRATA C9)."""
MAX_DURATION = 600.0
"""Longest run the command line accepts [s]."""

_SET_BY_STUDY = ("links", "correction", "name")
_FORMATION_OPTIONS = tuple(
    p for p in inspect.signature(formation_diagram).parameters if p not in _SET_BY_STUDY
)


# --------------------------------------------------------------------------- runs


@dataclass
class Chapter5Runs:
    """The three formation runs of Chapter 5 (see :func:`thesis_runs`).

    Attributes
    ----------
    with_correction, without_correction : FormationRun
        Ideal links, reference correction on / off.
    networked : FormationRun
        Networked links, no correction; its response also has ``zeta{i}[k]``,
        the maximum-distance estimate of vehicle ``zeta_vehicle``.
    zeta_vehicle : int
        The vehicle of Figure 5.8.
    timing : dict
        Wall seconds of each run (build, simulation and metrics).
    """

    with_correction: FormationRun
    without_correction: FormationRun
    networked: FormationRun
    zeta_vehicle: int
    timing: dict[str, float] = field(default_factory=dict)


def _check_duration(duration: float, output_step: float) -> float:
    try:
        return check_duration(duration, output_step, shortest=MIN_DURATION, longest=MAX_DURATION)
    except DurationError as err:
        raise InputError(str(err)) from None


def _check_overrides(overrides: dict) -> None:
    for key in overrides:
        if key in _SET_BY_STUDY:
            raise InputError(
                f"option {key!r} is set by the study itself (ideal links with and without "
                "correction, networked links without): leave it out"
            )
        if key not in _FORMATION_OPTIONS:
            raise InputError(
                f"unknown option {key!r}: choose from {', '.join(_FORMATION_OPTIONS)} "
                "(arguments of formation_blocks.formation.formation_diagram), dt, output_step"
            )


def thesis_runs(
    duration: float = THESIS_DURATION,
    *,
    dt: float | None = None,
    output_step: float = OUTPUT_STEP,
    progress: ProgressCallback | None = None,
    **overrides,
) -> Chapter5Runs:
    """Run the three formation simulations of Chapter 5 (no files written).

    Parameters
    ----------
    duration : float, optional
        Simulated time [s] (thesis: 12).
    dt : float, optional
        Integrator step [s] (engine default :data:`formation_blocks.engine.model.DEFAULT_DT`).
    output_step : float, optional
        Spacing of the reported samples [s].
    progress : callable, optional
        ``progress(done, total, label)`` after each run (total 3).
    **overrides
        Arguments of :func:`formation_blocks.formation.formation_diagram`
        applied to every run (``n``, ``shape``, ``graph``, ``kappa``,
        ``limits_velocity``, ``solver``, ``quad_params`` ...); ``network`` only
        to the networked run. ``links`` and ``correction`` are the study's.

    Returns
    -------
    Chapter5Runs

    Raises
    ------
    InputError
        If an override is unknown or set by the study, or the duration is not
        a whole number of output steps of at least 1 s.
    """
    output_step = float(output_step)
    if not (math.isfinite(output_step) and output_step > 0):
        raise InputError(f"output_step = {output_step!r} must be a positive time in s")
    duration = _check_duration(duration, output_step)
    _check_overrides(overrides)
    network = overrides.pop("network", None) or NetworkedLinks()
    common = {"duration": duration, "output_step": output_step, "dt": dt, "warn": False}
    timing: dict[str, float] = {}
    done: dict[str, FormationRun] = {}

    def timed(name: str, **kwargs) -> None:
        start = time.perf_counter()
        done[name] = run_formation(**common, **kwargs)
        timing[name] = time.perf_counter() - start
        if progress is not None:
            progress(len(done), 3, f"formation run {name.replace('_', ' ')}")

    timed("with_correction", links="ideal", correction=True, **overrides)
    timed("without_correction", links="ideal", correction=False, **overrides)
    n = done["without_correction"].diagram.info["n"]
    vehicle = min(ZETA_VEHICLE, n)
    # the library exports only the leader-linked vehicle's zeta; Figure 5.8 is vehicle 3's
    diagram = formation_diagram(
        links="networked",
        correction=False,
        network=network,
        extra_outputs=[f"max_distance{vehicle}.zeta[{k}]" for k in range(6)],
        **overrides,
    )
    timed("networked", diagram=diagram)
    return Chapter5Runs(**done, zeta_vehicle=vehicle, timing=timing)


# --------------------------------------------------------------------------- hover study


def _hover_products(
    params, gains, scratch=None, slides: bool = False
) -> tuple[dict, dict[str, bytes], float]:
    """Run :func:`analysis.hover.run` in a private scratch folder; return summary and files.

    ``scratch`` is a folder made (and removed) by the caller: a worker that is
    killed cannot remove its own.
    """
    from . import hover

    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if scratch is None:
            scratch = stack.enter_context(
                tempfile.TemporaryDirectory(prefix="formation-blocks-hover-")
            )
        folder = Path(scratch) / "hover"
        summary = hover.run(folder, params=params, gains=gains, quiet=True, slides=slides)
        files = {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}
    return summary, files, time.perf_counter() - start


def _call_into_pipe(conn, fn, args, parent_pid) -> None:  # pragma: no cover - in the worker
    from . import die_with_parent

    die_with_parent(parent_pid)  # ends with the parent; Ctrl-C is the parent's to handle
    try:
        result = (True, fn(*args))
    except BaseException as err:  # noqa: BLE001 - reported to the parent
        result = (False, f"{type(err).__name__}: {err}\n{traceback.format_exc()}")
    try:
        conn.send(result)
        conn.close()
    except OSError:  # the parent stopped listening (it was interrupted): nothing to say
        os._exit(1)


class _HoverJob:
    """The hover study, in a worker process (``parallel``) or on demand in this one.

    The worker writes only into its own scratch folder and sends the products
    back, so a failed or cancelled study cannot leave files anywhere. It ends
    with this process, whatever ends it (:func:`analysis.die_with_parent`), and
    :meth:`cancel` stops it at once.
    """

    def __init__(self, params, gains, parallel: bool, slides: bool = False):
        self._args = (params, gains)
        self._slides = slides
        self._process = None
        if parallel:
            from . import start_worker

            ctx = multiprocessing.get_context("spawn")  # no fork: CasADi and threads
            self._scratch = tempfile.mkdtemp(prefix="formation-blocks-hover-")
            self._conn, child = ctx.Pipe(duplex=False)
            self._process = ctx.Process(
                target=_call_into_pipe,
                args=(child, _hover_products, (*self._args, self._scratch, slides), os.getpid()),
                name="formation-blocks hover study",
                daemon=True,
            )
            try:
                start_worker(self._process)  # an interrupt meanwhile is raised once it runs
            except BaseException:
                self.cancel()
                raise
            finally:
                child.close()

    def result(self) -> tuple[dict, dict[str, bytes], float]:
        if self._process is None:
            return _hover_products(*self._args, slides=self._slides)
        try:
            ok, value = self._conn.recv()
        except EOFError:
            self._process.join()
            shutil.rmtree(self._scratch, ignore_errors=True)
            raise RuntimeError(
                f"the hover study's worker process ended without a result (exit code "
                f"{self._process.exitcode}); rerun with parallel=False to see the error"
            ) from None
        self._process.join()
        shutil.rmtree(self._scratch, ignore_errors=True)
        if not ok:
            raise RuntimeError(f"the hover study failed in its worker process:\n{value}")
        return value

    def cancel(self) -> None:
        if self._process is not None:
            if self._process.is_alive():
                self._process.kill()  # only the worker this job started
            self._process.join()
            self._conn.close()
            shutil.rmtree(self._scratch, ignore_errors=True)  # what the killed worker wrote


# --------------------------------------------------------------------------- figures


def _snapshot_times(duration: float) -> tuple[float, ...]:
    scale = min(1.0, duration / THESIS_DURATION)
    return tuple(t * scale for t in SNAPSHOT_TIMES)


_MATHTEXT = (
    ("xi^r_contr", r"$\xi^r_{contr}$"),
    ("xi^r", r"$\xi^r$"),
    ("xi_i", r"$\xi_i$"),
    ("alpha_i", r"$\alpha_i$"),
    ("zeta_3", r"$\zeta_3$"),
    ("zeta^r", r"$\zeta^r$"),
    ("a_max1", r"$a_{max_1}$"),
    ("a_max2", r"$a_{max_2}$"),
    ("c_a", r"$c_a$"),
)
"""Plain-text symbols of the captions and their mathtext, longest first."""


def _title(number: str, detail: str = "") -> str:
    caption = _FIGURE[number].caption.rstrip(".")
    symbols = dict(_MATHTEXT)
    caption = re.sub("|".join(re.escape(k) for k, _ in _MATHTEXT),
                     lambda m: symbols[m.group(0)], caption)  # fmt: skip
    return f"Figure {number}: {caption}" + (f"\n{detail}" if detail else "")


def write_figures(
    runs: Chapter5Runs,
    out: Path,
    step: Callable[[str], None] | None = None,
    slides: bool = False,
) -> dict:
    """Write Figures 5.4-5.20 into ``out``; return the numbers the figures show.

    Parameters
    ----------
    runs : Chapter5Runs
    out : Path
        Folder to write into.
    step : callable, optional
        ``step(label)`` after each figure.
    slides : bool, optional
        Figures for slides: drawn in ``fb.slide_style`` type and written 16:9
        at 200 dpi (:func:`formation_blocks.viz.style.as_slide`).

    Returns
    -------
    dict
        ``snapshots`` (per run: time and position error of each panel of
        Figures 5.9 and 5.12), ``zeta`` (Figure 5.8 errors).
    """
    with slide_style() if slides else contextlib.nullcontext():
        return _write_figures(runs, out, step or (lambda label: None), slides)


def _write_figures(runs: Chapter5Runs, out: Path, step, slides: bool) -> dict:
    ideal_on, ideal_off, net = runs.with_correction, runs.without_correction, runs.networked
    graph = ideal_off.diagram.info["graph"]
    duration = float(ideal_off.response.time[-1])
    stats: dict = {"snapshots": {}}

    def save(number: str, figure) -> None:
        fig.save_figure(figure, out / _FIGURE[number].filename, slide=slides)
        step(f"Figure {number}")

    save("5.4", fig.graph_figure(graph))
    save("5.5", fig.reference_state_figure(ideal_off.response))
    save("5.6", fig.consensus_alpha_figure(net.response, graph, "networked"))
    save("5.7", fig.consensus_performance_figure(
        net.metrics["J_alpha"], graph, "networked", ideal_off.metrics["J_alpha"]))  # fmt: skip

    v = runs.zeta_vehicle
    zeta_columns = [
        (r"ideal links: $\zeta_i = \zeta^r$ at once (as Section 5.4)", ideal_off.response,
         signal(ideal_off.response, "zeta", 6)),
        (f"networked links: {net.diagram.info['network']['sample_period'] * 1e3:g} ms rounds, "
         "one hop each", net.response, signal(net.response, f"max_distance{v}_zeta", 6)),
    ]  # fmt: skip
    save("5.8", fig.max_distance_figure(zeta_columns, v))
    stats["zeta"] = {
        key: _zeta_error(response, zeta)
        for key, (_, response, zeta) in zip(("ideal", "networked"), zeta_columns, strict=True)
    }

    times = _snapshot_times(duration)
    for number, run, name, label in (
        ("5.9", ideal_off, "without_correction", "without"),
        ("5.12", ideal_on, "with_correction", "with"),
    ):
        figure, panels = fig.snapshot_figure(
            run.response, times, SNAPSHOT_CAPTIONS,
            _title(number, f"ideal links, {label} correction; "
                   r"cube: controlled reference frame $\xi_{contr}$"),
        )  # fmt: skip
        stats["snapshots"][name] = panels
        save(number, figure)

    for number, run, point in (
        ("5.10", ideal_off, 1),
        ("5.11", ideal_off, 2),
        ("5.13", ideal_on, 1),
        ("5.14", ideal_on, 2),
    ):
        save(number, fig.required_acceleration_figure(run.response, point, _title(number)))

    save(
        "5.15",
        fig.controlled_reference_figure(
            ideal_on.response, False, _title("5.15", "translation, with correction")
        ),
    )
    save(
        "5.16",
        fig.controlled_reference_figure(
            ideal_on.response, True, _title("5.16", "rotation, with correction")
        ),
    )
    save("5.17", fig.correction_figure(ideal_on.response, _title("5.17", "with correction")))
    save(
        "5.18",
        fig.total_performance_figure(
            {"without correction": ideal_off.response, "with correction": ideal_on.response}
        ),
    )
    save("5.19", fig.vehicle_performance_figure(ideal_off.response, _title("5.19")))
    save("5.20", fig.vehicle_performance_figure(ideal_on.response, _title("5.20")))  # fmt: skip
    return stats


def _zeta_error(response, zeta: np.ndarray, settle: float = 0.1) -> dict:
    """Largest |zeta_i - zeta^r| [m], overall and after ``settle`` s."""
    t = np.asarray(response.time)
    err = np.abs(zeta - true_max_distance(fig.world_offsets(response)))
    after = t >= min(settle, t[-1])
    return {"max_error": float(err.max()), f"max_error_after_{settle:g}s": float(
        err[:, after].max())}  # fmt: skip


# --------------------------------------------------------------------------- summary


def _run_summary(run: FormationRun) -> dict:
    """The summary keys of one run, plus what the figures report about it."""
    m, r = run.metrics, run.response
    violation = limit_violation(r)
    c_a = signal(r, "c_a", 6)
    return {
        "J_total": m["J_total"],
        "J_r": list(m["J_r"]),
        "max_position_error": m["max_position_error"],
        "max_limit_violation": m["max_limit_violation"],
        "qp_infeasible_steps": m["qp_infeasible_steps"],
        "max_limit_violation_per_point": violation["max_per_point"],
        "max_qp_slack": float(signal(r, "qp_slack").max()),
        "max_abs_c_a": np.abs(c_a).max(axis=1).tolist(),
        "max_abs_xi_c_minus_xi_r": np.abs(signal(r, "xi_c", 6) - signal(r, "xi_r", 6))
        .max(axis=1)
        .tolist(),
        "J_alpha": list(m["J_alpha"]),
        **{k: m[k] for k in MANOEUVRE_KEYS},
        **{k: m[k] for k in HONEST_KEYS},
        "alpha_contr_end": float(signal(r, "xi_c[3]")[-1]),
        "alpha_r_end": float(signal(r, "xi_r[3]")[-1]),
    }


CLAIM_TOL = 1e-6
"""A correction component counts as used when max |c_a| exceeds this [m/s^2, rad/s^2]."""


def thesis_claims(with_c: dict, without_c: dict, consensus: dict) -> list[dict]:
    """Each claim of the thesis about Chapter 5, checked against these runs.

    Parameters
    ----------
    with_c, without_c : dict
        The run summaries (:func:`chapter5_summary`'s ``with_correction`` ...).
    consensus : dict
        Its ``consensus`` block (the networked run).

    Returns
    -------
    list of dict
        ``claim``, ``source`` (where the thesis says it), ``status``
        (``reproduced``, ``refuted`` or ``untested``), ``measure`` and ``value``
        (the number behind the status; None when untested).
    """
    factor = without_c["J_total"] / with_c["J_total"] if with_c["J_total"] > 0 else None
    c_a = dict(zip(["x", "y", "z", "alpha", "beta", "gamma"], with_c["max_abs_c_a"], strict=True))
    others = {k: v for k, v in c_a.items() if k not in ("z", "alpha")}
    worst = max(others, key=others.get)
    grows = consensus.get("J_alpha_grows_with_hops")

    def claim(text, source, ok, measure, value):
        status = "untested" if ok is None else "reproduced" if ok else "refuted"
        return {"claim": text, "source": source, "status": status, "measure": measure,
                "value": value}  # fmt: skip

    return [
        claim("J_total is far lower with the reference correction", "Section 5.5.3, Fig. 5.18",
              factor is not None and factor > 1, "J_total without / with", factor),
        claim("the correction improves position keeping against the commanded motion",
              "abstract, Chapter 6", with_c["J_cmd"] < without_c["J_cmd"],
              "J_cmd with / without (vehicles against xi^r)",
              with_c["J_cmd"] / without_c["J_cmd"]),
        claim("with correction the formation shape stays recognisable throughout",
              "Section 5.5.2, Fig. 5.12", with_c["shape_error_max"] <= COMPLETION_POSITION_TOL,
              "largest distance from the shape after the best rigid fit, with [m]",
              with_c["shape_error_max"]),
        claim("without correction the formation forms again once the climb stops",
              "Section 5.5.1, Fig. 5.9d",
              without_c["shape_error_final"] <= COMPLETION_POSITION_TOL,
              "RMS distance from the shape after the best rigid fit at the end, without [m]",
              without_c["shape_error_final"]),
        claim("the required accelerations stay within the corridor (3.65)-(3.66)",
              "Section 5.5.2, Figs. 5.13-5.14", with_c["max_limit_violation"] <= 1e-6,
              "largest excess of any vehicle at its own limits (C6 point velocity), "
              "with [m/s^2]", with_c["max_limit_violation"]),
        claim("the correction limits only z and alpha", "Section 5.5.2, Figs. 5.15-5.17",
              others[worst] <= CLAIM_TOL, f"max |c_a| of another component ({worst})",
              others[worst]),
        claim("vehicles further from the virtual leader track its alpha worse",
              "Section 5.3, Figs. 5.6-5.7", grows, "J_alpha grows with hops (networked)",
              consensus.get("mean_J_alpha_by_hops")),
        claim("the framework is independent of the quadrotor (other vehicle types)",
              "abstract, Chapter 6", None, "not run by this study", None),
        claim("the distributed approach is robust to changes of the communication network "
              "and to agent failures", "abstract, Chapter 6", None,
              "not run by this study (see the network study)", None),
    ]  # fmt: skip


def _conventions(runs: Chapter5Runs, overrides: dict) -> dict:
    """ERRATA E1-E10 and C1-C10 (:mod:`formation_blocks.core.conventions`) with the values used."""
    info = runs.with_correction.diagram.info
    net_info = runs.networked.diagram.info
    quad, gains, ctrl, graph = (
        info["quad_params"],
        info["gains"],
        info["controller"],
        info["graph"],
    )
    trajectory = overrides.get("trajectory") or THESIS_TRAJECTORY
    message = runs.with_correction.response.message
    network = net_info["network"]
    return {
        **conventions_summary(
            C1=summary_entry("C1", r_rel=info["shape"]),
            C3=summary_entry(
                "C3",
                thrust_range_N=[0.0, quad.ft_max],
                theta_max_rad=quad.theta_max,
                phi_max_rad=quad.phi_max,
            ),
            C4=summary_entry(
                "C4",
                info["links"],
                J_comparison=info["links"],
                consensus_experiment=net_info["links"],
                kappa=info["kappa"],
                sample_period_s=network["sample_period"],
                delay_s=network["delay"],
            ),
            C5=summary_entry(
                "C5",
                max_distance_ideal="converged at once (ideal_max_distance)",
                max_distance_networked=f"one hop per {network['sample_period']:g} s round, "
                f"memory {max(1, int(graph.diameter))} rounds (graph diameter)",
            ),
            C6=summary_entry("C6", info["limits_velocity"]),
            C7=summary_entry(
                "C7",
                solver=info["solver"],
                weights_h=list(ctrl.weights),
                slack_weight=ctrl.slack_weight,
                kp_r=ctrl.kp,
                kd_r=ctrl.kd,
                infeasible_tolerance_m_s2=QP_SLACK_TOL,
            ),
            C8=summary_entry(
                "C8",
                "thesis" if graph == THESIS_TREE else "edges",
                edges=[list(e) for e in graph.edges],
                vl_links=graph.leaders,
                hops_from_leader=graph.hops_from_leader().tolist(),
            ),
            C9=summary_entry(
                "C9", start_s=0.5, end_s=float(runs.with_correction.response.time[-1])
            ),
            C10=summary_entry("C10", trajectory=repr(trajectory)),
        ),
        "integrator": {
            "value": message,
            "method": "rk4",
            "dt_requested_s": overrides.get("dt") or DEFAULT_DT,
            "output_step_s": float(np.diff(runs.with_correction.response.time[:2])[0]),
        },
        "vehicle": {"quad_params": asdict(quad), "gains": asdict(gains)},
        "n": info["n"],
    }


def chapter5_summary(
    runs: Chapter5Runs,
    hover_summary: dict,
    timing: dict[str, float],
    figure_stats: dict | None = None,
    overrides: dict | None = None,
) -> dict:
    """The JSON-ready summary of Chapter 5 (plain types).

    Returns
    -------
    dict
        ``with_correction``, ``without_correction`` (``J_total`` [m s], ``J_r``,
        ``max_position_error`` [m], ``max_limit_violation`` [m/s^2],
        ``qp_infeasible_steps`` and more), ``improvement_factor``,
        ``consensus`` (``J_alpha`` per vehicle [rad s], ``links`` ...), the
        hover keys ``poles``, ``step_info``, ``accel_limits``,
        ``terminal_velocity``, ``conventions``, ``timing`` [s], ``figures``.
    """
    missing = [k for k in HOVER_KEYS if k not in hover_summary]
    if missing:
        raise RuntimeError(f"the hover study's summary lacks {missing}: update analysis.hover")
    figure_stats = figure_stats or {}
    overrides = overrides or {}
    on, off, net = runs.with_correction, runs.without_correction, runs.networked
    with_c, without_c = _run_summary(on), _run_summary(off)
    for name, block in (("with_correction", with_c), ("without_correction", without_c)):
        if name in figure_stats.get("snapshots", {}):
            block["snapshots"] = figure_stats["snapshots"][name]
    graph = net.diagram.info["graph"]
    hops = graph.hops_from_leader()
    j_alpha = list(net.metrics["J_alpha"])
    by_hop = {int(h): float(np.mean([j for j, k in zip(j_alpha, hops, strict=True) if k == h]))
              for h in sorted(set(hops.tolist()))}  # fmt: skip
    network = net.diagram.info["network"]
    consensus = {
        "J_alpha": j_alpha,
        "links": {
            "mode": net.diagram.info["links"],
            "sample_period": network["sample_period"],
            "delay": network["delay"],
            "kappa": net.diagram.info["kappa"],
            "max_distance_rounds_remembered": max(1, int(graph.diameter)),
            "description": "each vehicle's (xi, dxi) sampled every sample_period and "
            "delivered one period later, held in between; the maximum-distance broadcast "
            "advances one hop per period",
        },
        "hops_from_leader": hops.tolist(),
        "worst_vehicle": int(np.argmax(j_alpha)) + 1,
        "mean_J_alpha_by_hops": by_hop,
        "J_alpha_grows_with_hops": bool(np.all(np.diff(list(by_hop.values())) > 0)),
        "J_alpha_ideal_links": list(off.metrics["J_alpha"]),
        "max_distance": {"vehicle": runs.zeta_vehicle, **figure_stats.get("zeta", {})},
        "networked_formation": {
            k: v for k, v in _run_summary(net).items() if k in ("J_total", "max_limit_violation")
        },
    }
    summary = {
        "study": "chapter5",
        "thesis": "Chapter 5: Figures 5.1-5.20, Sections 5.1-5.5",
        "duration": float(off.response.time[-1]),
        "with_correction": with_c,
        "without_correction": without_c,
        "improvement_factor": without_c["J_total"] / with_c["J_total"]
        if with_c["J_total"] > 0
        else None,
        "consensus": consensus,
        "claims": thesis_claims(with_c, without_c, consensus),
        **{k: hover_summary[k] for k in HOVER_KEYS},
        "hover": {
            "products": "hover/ (the hover study's own summary.json and figures)",
            "table_5_1": hover_summary.get("table_5_1"),
            "loops_decoupled": {
                name: loop.get("decoupled")
                for name, loop in hover_summary.get("loops", {}).items()
            },
        },
        "conventions": _conventions(runs, overrides),
        "timing": timing,
        "figures": {spec.filename: f"Figure {spec.number}: {spec.shows}" for spec in FIGURES},
        "units": {
            "J_total": "m s",
            "J_r": "m s",
            "J_alpha": "rad s",
            "max_position_error": "m",
            "max_limit_violation": "m/s^2",
            "max_abs_c_a": "m/s^2 (x, y, z), rad/s^2 (alpha, beta, gamma)",
            "timing": "s (wall clock)",
            **MANOEUVRE_UNITS,
            **HONEST_UNITS,
        },
    }
    return jsonable(summary)


def _g(value, digits: int = 4) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, int | np.integer):
        return str(value)
    if value != 0 and (abs(value) < 10 ** -(digits - 1) or abs(value) >= 1e5):
        return f"{value:.{max(digits - 2, 1)}e}"
    return f"{value:.{digits}g}"


def _table(header: Sequence[str], rows: Sequence[Sequence]) -> list[str]:
    return markdown_table(header, rows, cell=_g, align=True)


def format_table(summary: dict) -> str:
    """The headline tables (formation performance, consensus): what the command prints."""
    on, off = summary["with_correction"], summary["without_correction"]
    lines = [f"Chapter 5, {summary['duration']:g} s, ideal links (J comparison)", ""]
    lines += _table(
        ["quantity", "without correction", "with correction"],
        [
            ["J_total (5.14), the thesis's measure [m s]", off["J_total"], on["J_total"]],
            *[[f"  J_total, {a} part [m s]", b, c] for a, b, c in
              zip("xyz", off["J_axes"], on["J_axes"], strict=True)],
            ["J_cmd, vehicles against xi^r [m s]", off["J_cmd"], on["J_cmd"]],
            *[[f"  J_cmd, {a} part [m s]", b, c] for a, b, c in
              zip("xyz", off["J_cmd_axes"], on["J_cmd_axes"], strict=True)],
            ["shape error after rigid fit, max [m]", off["shape_error_max"],
             on["shape_error_max"]],
            ["shape error after rigid fit, at the end [m]", off["shape_error_final"],
             on["shape_error_final"]],
            ["max position error [m]", off["max_position_error"], on["max_position_error"]],
            ["max limit violation, every vehicle [m/s^2]", off["max_limit_violation"],
             on["max_limit_violation"]],
            ["max limit violation, box corners [m/s^2]", off["max_limit_violation_box"],
             on["max_limit_violation_box"]],
            ["QP infeasible steps", off["qp_infeasible_steps"], on["qp_infeasible_steps"]],
            ["J_ref, lag behind xi^r [m s]", off["J_ref"], on["J_ref"]],
            ["completion time [s]", off["completion_time"], on["completion_time"]],
            ["final pose error [m]", off["final_pose_error"], on["final_pose_error"]],
        ],
    )  # fmt: skip
    lines.append("")
    lines.append(f"improvement factor J_total(without) / J_total(with) = "
                 f"{_g(summary['improvement_factor'])}; against the command, "
                 f"J_cmd(without) / J_cmd(with) = {_g(off['J_cmd'] / on['J_cmd'])}")  # fmt: skip
    lines += ["", "Thesis claims", ""]
    lines += _table(["status", "claim (where)", "measure", "value"],
                    [[c["status"], f"{c['claim']} ({c['source']})", c["measure"],
                      _claim_value(c["value"])] for c in summary.get("claims", ())])  # fmt: skip
    c = summary["consensus"]
    links = c["links"]
    lines += [
        "",
        f"Reference consensus (Section 5.3): {links['mode']} links, sample period "
        f"{links['sample_period'] * 1e3:g} ms, delay {links['delay'] * 1e3:g} ms, "
        f"kappa {links['kappa']:g}",
        "",
    ]
    lines += _table(
        ["vehicle", "hops from VL", "J_alpha networked [rad s]", "J_alpha ideal [rad s]"],
        [
            [str(i + 1), str(h), j, ji]
            for i, (h, j, ji) in enumerate(
                zip(c["hops_from_leader"], c["J_alpha"], c["J_alpha_ideal_links"], strict=True)
            )
        ],
    )
    return "\n".join(lines)


def format_summary(summary: dict) -> str:
    """``summary.md``: every part of the summary as Markdown tables."""
    on, off = summary["with_correction"], summary["without_correction"]
    out = ["# Thesis Chapter 5: reproduction summary", ""]
    out += [format_table(summary), ""]
    out += ["## J_ri per vehicle (5.13) [m s]", ""]
    out += _table(
        ["vehicle", "without correction", "with correction"],
        [[str(i + 1), a, b] for i, (a, b) in enumerate(zip(off["J_r"], on["J_r"], strict=True))],
    )
    out += ["", "## Correction and the controlled reference (with correction)", ""]
    names = ["x_c", "y_c", "z_c", "alpha", "beta", "gamma"]
    out += _table(
        ["component", "max abs c_a", "max abs (xi_contr - xi^r)"],
        [
            [n, a, b]
            for n, a, b in zip(
                names, on["max_abs_c_a"], on["max_abs_xi_c_minus_xi_r"], strict=True
            )
        ],
    )
    out += [
        "",
        f"At t = {summary['duration']:g} s the controlled frame has turned by alpha_contr = "
        f"{on['alpha_contr_end']:.3f} rad with correction and {off['alpha_contr_end']:.3f} rad "
        f"without (alpha^r = {on['alpha_r_end']:.3f} rad).",
    ]
    if "snapshots" in off:
        out += ["", "## Snapshots (Figures 5.9, 5.12): largest component of r^d - r [m]", ""]
        rows = []
        for a, b in zip(off["snapshots"], on.get("snapshots", off["snapshots"]), strict=True):
            rows.append([f"{a['time']:.2f} s", a["max_error"], b["max_error"]])
        out += _table(["time", "without correction", "with correction"], rows)
    md = summary["consensus"]["max_distance"]
    out += ["", f"## Maximum-distance consensus (Figure 5.8), vehicle {md['vehicle']}", ""]
    rows = [[k, v.get("max_error"), v.get("max_error_after_0.1s")]
            for k, v in md.items() if isinstance(v, dict)]  # fmt: skip
    out += _table(["links", "max abs(zeta_i - zeta^r) [m]", "after 0.1 s [m]"], rows)

    out += ["", "## Hover study (Section 5.1)", ""]
    rows = []
    for loop, poles in summary["poles"].items():
        text = ", ".join(f"{re:.3f}{im:+.3f}j" if abs(im) > 1e-9 else f"{re:.3f}"
                         for re, im in poles)  # fmt: skip
        rows.append([loop, text])
    out += _table(["loop", "poles [rad/s]"], rows)
    out.append("")
    rows = []
    for axis, info in summary["step_info"].items():
        lin, nl = info["linear"], info["nonlinear"]
        rows.append([axis, lin["rise_time"], nl["rise_time"], lin["settling_time"],
                     nl["settling_time"], lin["overshoot"], nl["overshoot"]])  # fmt: skip
    out += _table(["step", "rise lin [s]", "rise nonlin [s]", "settle lin [s]",
                   "settle nonlin [s]", "overshoot lin [%]", "overshoot nonlin [%]"], rows)  # fmt: skip
    out.append("")
    out += _table(["acceleration limit", "[m/s^2]"],
                  [[k, v] for k, v in summary["accel_limits"].items()])  # fmt: skip
    out.append("")
    out += _table(["terminal velocity", "[m/s]"],
                  [[k, v] for k, v in summary["terminal_velocity"].items()])  # fmt: skip

    out += ["", "## Conventions (ERRATA C1-C10) used by these runs", ""]
    rows = []
    for key, entry in summary["conventions"].items():
        if isinstance(entry, dict):
            values = "; ".join(f"{k} = {_short(v)}" for k, v in entry.items() if k != "value")
            text = entry.get("value", "")
            if values:
                text = f"{text} ({values})" if text else values
            rows.append([key, text])
        else:
            rows.append([key, _short(entry)])
    out += _table(["convention", "value"], rows)
    out += ["", "## Timing (wall clock) [s]", ""]
    out += _table(["step", "seconds"], [[k, v] for k, v in summary["timing"].items()])
    out += ["", "## Figures", ""]
    out += _table(["file", "shows"], [[k, v] for k, v in summary["figures"].items()])
    return "\n".join(out) + "\n"


def _claim_value(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_g(v, 3)}" for k, v in value.items())
    return _g(value)


def _short(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


# --------------------------------------------------------------------------- progress


class _LineProgress:
    """A plain progress display: one line per step."""

    def __call__(self, done: int, total: int, label: str) -> None:
        print(f"[{done:2d}/{total}] {label}", flush=True)

    def close(self) -> None:
        pass


class _TqdmProgress:
    def __init__(self, tqdm):
        self._tqdm, self._bar = tqdm, None

    def __call__(self, done: int, total: int, label: str) -> None:
        if self._bar is None:
            self._bar = self._tqdm(total=total, unit="step", file=sys.stdout, leave=False)
        self._bar.update(done - self._bar.n)
        self._bar.set_description_str(f"done: {label}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _default_progress():
    """A progress display when stdout is a terminal, else None."""
    if not sys.stdout.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return _LineProgress()
    return _TqdmProgress(tqdm)


# --------------------------------------------------------------------------- run


def run_chapter5(
    out_dir: str | os.PathLike,
    duration: float = THESIS_DURATION,
    progress: ProgressCallback | None = None,
    *,
    dt: float | None = None,
    output_step: float = OUTPUT_STEP,
    parallel: bool | None = None,
    slides: bool = False,
    **overrides,
) -> dict:
    """Run Chapter 5 and write Figures 5.1-5.20, ``summary.json`` and ``summary.md``.

    Parameters
    ----------
    out_dir : path
        Output folder. Written atomically (see :func:`analysis.atomic_output_dir`):
        a new folder appears complete in one rename; in an existing folder the
        products are replaced one rename each, ``summary.json`` last, and other
        files are kept. If anything fails, nothing is changed.
    duration : float, optional
        Simulated time of the formation runs [s] (thesis: 12).
    progress : callable, optional
        ``progress(done, total, label)`` after each step. By default a progress
        bar (tqdm, or one line per step) when stdout is a terminal, else none.
    dt, output_step : float, optional
        Integrator step and output spacing [s] (see :func:`thesis_runs`).
    parallel : bool, optional
        Run the hover study in a worker process while the formation runs; by
        default when the machine has more than one CPU.
    slides : bool, optional
        Figures for slides: 16:9 at 200 dpi in slide type (``--slides``),
        instead of the print figures at 120 dpi.
    **overrides
        Formation options for every run (see :func:`thesis_runs`); ``quad_params``
        and ``gains`` also go to the hover study.

    Returns
    -------
    dict
        The summary, as written to ``summary.json`` (:func:`chapter5_summary`).

    Raises
    ------
    InputError
        Bad duration or option, or ``out_dir`` exists and is not a folder.
    """
    output_step = float(output_step)
    duration = _check_duration(duration, output_step)
    _check_overrides(overrides)
    display = None
    if progress is None:
        display = progress = _default_progress()
    figures_total = len(FIGURES) - 3
    total = 1 + 3 + figures_total + 1
    count = 0

    def step(label: str) -> None:
        nonlocal count
        raise_if_signalled()  # a signal whose exception was lost inside CasADi: stop here
        count += 1
        if progress is not None:
            progress(count, total, label)

    if parallel is None:
        parallel = (os.cpu_count() or 1) > 1
    start = time.perf_counter()
    try:
        with atomic_output_dir(out_dir) as tmp:
            hover_job = _HoverJob(
                overrides.get("quad_params"), overrides.get("gains"), parallel, slides
            )
            try:
                runs = thesis_runs(
                    duration,
                    dt=dt,
                    output_step=output_step,
                    progress=lambda done, n, label: step(label),
                    **overrides,
                )
                t0 = time.perf_counter()
                stats = write_figures(runs, tmp, step, slides)
                t_figures = time.perf_counter() - t0
                t0 = time.perf_counter()
                hover_summary, hover_files, t_hover = hover_job.result()
                t_wait = time.perf_counter() - t0
            except BaseException:
                hover_job.cancel()
                raise
            step("hover study (Figures 5.1-5.3)")
            hover_dir = tmp / "hover"
            hover_dir.mkdir()
            for name, data in hover_files.items():
                (hover_dir / name).write_bytes(data)
            for spec in FIGURES[:3]:
                if spec.filename not in hover_files:
                    raise RuntimeError(f"the hover study did not write {spec.filename}")
                shutil.copyfile(hover_dir / spec.filename, tmp / spec.filename)
            timing = {
                **{name: runs.timing[name] for name in RUN_NAMES},
                "hover_study": t_hover,
                "hover_study_in_worker_process": bool(parallel),
                "waited_for_hover_study": t_wait,
                "figures": t_figures,
            }
            timing["total"] = time.perf_counter() - start
            summary = chapter5_summary(runs, hover_summary, timing, stats, {**overrides, "dt": dt})
            (tmp / "summary.md").write_text(format_summary(summary), encoding="utf-8")
            write_json(tmp / "summary.json", summary)
            step("summary.json, summary.md")
    finally:
        if display is not None:
            display.close()
    return summary


# --------------------------------------------------------------------------- command line


def _duration_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    try:
        return _check_duration(value, OUTPUT_STEP)
    except InputError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``formation-blocks thesis``."""
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--duration", type=_duration_arg, default=THESIS_DURATION, metavar="S",
        help=f"simulated time in s (default {THESIS_DURATION:g}, the thesis t_sim)",
    )  # fmt: skip
    parser.add_argument(
        "--slides", action="store_true",
        help="figures for slides: 16:9 at 200 dpi, large type (default: print, 120 dpi)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="do not print the table")


PROG = "formation-blocks thesis"


def main(argv: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``formation-blocks thesis --out DIR [--duration S]``: run and print the table.

    Parameters
    ----------
    argv : sequence of str or argparse.Namespace, optional
        Command-line arguments (``sys.argv[1:]`` by default), or options already
        parsed by :mod:`formation_blocks.analysis.cli` with :func:`add_arguments`.

    Returns
    -------
    int
        0 on success, 2 for an error in the request (printed on stderr).
    """
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        parser = argparse.ArgumentParser(
            prog=PROG, description="Run thesis Chapter 5: Figures 5.1-5.20 and the summary."
        )
        add_arguments(parser)
        args = parser.parse_args(argv)
    try:
        summary = run_chapter5(
            args.out, duration=args.duration, slides=getattr(args, "slides", False)
        )
    except InputError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    if not getattr(args, "quiet", False):
        print(format_table(summary))
        print(
            f"\nwrote fig5_01.png ... fig5_20.png, summary.json, summary.md and hover/ to "
            f"{Path(args.out)} in {summary['timing']['total']:.1f} s"
        )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
