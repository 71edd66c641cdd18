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
from pathlib import Path

import numpy as np

from formation_blocks.blocks.consensus import NetworkedLinks, true_max_distance
from formation_blocks.formation import formation_diagram
from formation_blocks.metrics import (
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

from . import InputError, atomic_output_dir, raise_if_signalled, write_json
from . import figures as fig
from .chapter5_spec import (
    _FIGURE,
    FIGURES,
    HOVER_KEYS,
    MAX_DURATION,
    MIN_DURATION,
    RUN_NAMES,
    SNAPSHOT_CAPTIONS,
    SNAPSHOT_TIMES,
    ZETA_VEHICLE,
    Chapter5Runs,
    FigureSpec,
)
from .chapter5_summary import (
    CLAIM_TOL,
    chapter5_summary,
    format_summary,
    format_table,
    thesis_claims,
)

__all__ = [
    "CLAIM_TOL",
    "FIGURES",
    "FigureSpec",
    "Chapter5Runs",
    "HOVER_KEYS",
    "RUN_NAMES",
    "SNAPSHOT_CAPTIONS",
    "SNAPSHOT_TIMES",
    "ZETA_VEHICLE",
    "MAX_DURATION",
    "MIN_DURATION",
    "add_arguments",
    "chapter5_summary",
    "format_summary",
    "format_table",
    "main",
    "run_chapter5",
    "thesis_claims",
    "thesis_runs",
    "write_figures",
]

ProgressCallback = Callable[[int, int, str], None]
"""``progress(done, total, label)``: called after each step of :func:`run_chapter5`."""


_SET_BY_STUDY = ("links", "correction", "name")
_FORMATION_OPTIONS = tuple(
    p for p in inspect.signature(formation_diagram).parameters if p not in _SET_BY_STUDY
)


# --------------------------------------------------------------------------- runs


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
        ``limits_velocity``, ``solver``, ``vehicle`` ...); ``network`` only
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
        summary = hover.run(folder, vehicle=params, gains=gains, quiet=True, slides=slides)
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
        Formation options for every run (see :func:`thesis_runs`); ``vehicle``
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
                overrides.get("vehicle"), overrides.get("gains"), parallel, slides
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
