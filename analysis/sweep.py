"""``formation-blocks sweep SWEEP.toml --out DIR``: a parameter sweep, its figures and summary.

Runs the sweep with :func:`formation_blocks.sweep` (Dask; ``DIR/results.zarr``),
then draws from the store

``figures/distribution_<metric>.png``
    the distribution of each metric per value of each axis (box plots; a
    random axis is cut into quintiles), with and without correction side by
    side when ``correction.enabled`` is an axis;
``figures/sensitivity_<axis>.png``
    the median J_total against the axis value (interquartile band), per
    correction setting, as the difference from that setting's mean in per cent
    of the mean (the axis spans at least +-5 %, so a spread of 0.6 % shows as
    the flat line it is; the title states the spread), and, when the
    correction is an axis, the paired ratio J_total(with) / J_total(without) of
    the same condition;

and writes ``DIR/summary.md`` (runs, failures, axes, metric ranges, the ERRATA
conventions the runs used and the axes that change them, the paired
comparison). Other studies build on :func:`run_sweep` and
:func:`add_sweep_options`.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tomllib
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import EXIT_SIMULATION, InputError, atomic_output_dir, check_output_dir

__all__ = [
    "add_arguments",
    "add_sweep_options",
    "main",
    "run_sweep",
    "runs_table",
    "paired_table",
    "write_figures",
    "format_summary",
    "METRICS",
    "dask_processes",
]

PROG = "formation-blocks sweep"
CORRECTION = "correction.enabled"
PRODUCTS = ("figures/", "summary.md")
"""What a sweep writes beside its store, moved in together."""
LOG_FLOOR = 1e-7
"""A log axis shows at most this many decades below its largest value."""
SAME_TOL = 1e-6
"""Paired J_total within this relative difference count as unchanged (the QP never acted)."""
METRICS = {
    "J_total": ("J_total", "m s", "formation error J_total (5.14)"),
    "max_position_error": ("max |r_i^d - r_i|", "m", "largest position error after 0.5 s"),
    "max_limit_violation": (
        "max limit violation",
        "m/s^2",
        "largest excess of any vehicle over its own limits",
    ),
    "qp_infeasible_steps": ("QP infeasible instants", "", "instants the QP missed the limits"),
    "lag_alpha": ("final alpha lag |alpha^r - alpha_c|", "rad", "turn not flown at the end"),
    "lag_position": ("final position lag |r^r - r_c|", "m", "distance not flown at the end"),
    "J_ref": ("J_ref", "m s", "tracking of the commanded reference"),
    "completion_time": ("completion time", "s", "when xi_contr reaches the final pose"),
    "final_pose_error": ("final pose error", "", "distance to the commanded final pose"),
}
"""Metrics drawn when present: column -> (axis label, unit, description)."""


def add_sweep_options(parser: argparse.ArgumentParser) -> None:
    """``--scheduler``, ``--workers``, ``--resume`` (shared by ``sweep`` and the studies)."""
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="a running Dask scheduler, e.g. tls://host:8786 with TLS in Dask's configuration "
        "(default: a local cluster sized to this machine that only this process can reach, "
        "or this process for small sweeps)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes of the local cluster (1: run in this process)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the sweep already in --out: run only what is not stored yet",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "sweep", metavar="SWEEP.toml", nargs="?", default=None, help="the sweep file"
    )
    parser.add_argument("--out", default=None, help="output folder (results.zarr, figures)")
    add_sweep_options(parser)
    parser.add_argument(
        "--repair",
        metavar="DIR",
        default=None,
        help="rebuild the damaged store in DIR: keep every run whose data still match their "
        "checksums and run the others again (the sweep file is optional: the store's "
        "manifest records the sweep)",
    )
    parser.add_argument(
        "--no-figures", action="store_true", help="only the store, no figures or summary"
    )


def run_sweep(
    spec,
    out_dir,
    args: argparse.Namespace | None = None,
    figures: bool = True,
    extra=None,
    **kw,
):
    """Run a sweep into ``out_dir`` and write its figures and ``summary.md``.

    The store streams into ``out_dir/results.zarr`` as chunks finish (so that
    ``--resume`` can continue it); the figures and ``summary.md`` are written
    into a temporary folder and moved in together at the end
    (:func:`~formation_blocks.analysis.atomic_output_dir`): an interrupted or
    failed study leaves the old ones, never half of the new.

    Parameters
    ----------
    spec : path, dict or SweepSpec
    out_dir : path
    args : argparse.Namespace, optional
        Parsed :func:`add_sweep_options` (``scheduler``, ``workers``, ``resume``).
    figures : bool
        Draw the figures and write the summary.
    extra : callable, optional
        ``extra(ds, table, folder) -> str``: a study's own products, written
        into ``folder`` (the temporary folder, moved in with the figures), and
        markdown appended to ``summary.md``.
    **kw
        Passed on to :func:`formation_blocks.sweep` (override ``args``).

    Returns
    -------
    xarray.Dataset
    """
    from formation_blocks.sweeps.runner import SweepError, sweep

    options = {}
    if args is not None:
        options = {
            "scheduler": getattr(args, "scheduler", None),
            "workers": getattr(args, "workers", None),
            "resume": getattr(args, "resume", False),
        }
    options.update(kw)
    out = check_output_dir(out_dir)  # "" or an unwritable folder: an error before any run
    try:
        ds = sweep(spec, out, **options)
    except SweepError as err:
        raise InputError(str(err)) from None
    except OSError as err:
        raise InputError(f"cannot run the sweep into {str(out_dir)!r}: {err}") from None
    stamp = _figures_stamp(out)
    if figures and (extra is not None or not _figures_current(out, stamp)):
        with atomic_output_dir(out, products=PRODUCTS) as tmp:
            table = runs_table(ds)
            names = write_figures(ds, table, tmp / "figures")
            text = format_summary(ds, table, names, out)
            if extra is not None:
                text += "\n\n" + extra(ds, table, tmp)
            (tmp / "summary.md").write_text(text + "\n", encoding="utf-8")
            if extra is None and stamp is not None:
                (tmp / "figures").mkdir(exist_ok=True)
                (tmp / "figures" / FIGURES_STAMP).write_text(stamp + "\n", encoding="utf-8")
    return ds


FIGURES_STAMP = ".drawn-from"
"""File in ``figures/`` holding :func:`_figures_stamp` of the store the figures show."""


def _figures_stamp(out: Path) -> str | None:
    """What the figures and summary are drawn from: the store's manifest (every chunk
    written, with its checksums) and this version; None if there is no manifest."""
    import hashlib

    from formation_blocks._version import __version__
    from formation_blocks.sweeps.manifest import MANIFEST
    from formation_blocks.sweeps.runner import STORE_NAME

    try:
        journal = (out / STORE_NAME / MANIFEST).read_bytes()
    except OSError:
        return None
    return hashlib.blake2b(journal + __version__.encode(), digest_size=16).hexdigest()


def _figures_current(out: Path, stamp: str | None) -> bool:
    """Whether ``out``'s figures and ``summary.md`` were drawn from the store as it is now
    (a ``--resume`` of a finished sweep draws nothing again)."""
    if stamp is None or not (out / "summary.md").is_file():
        return False
    try:
        return (out / "figures" / FIGURES_STAMP).read_text(encoding="utf-8").strip() == stamp
    except OSError:
        return False


def main(args: argparse.Namespace) -> int:
    from formation_blocks.sweeps.runner import check_store

    repair = getattr(args, "repair", None)
    if repair is not None:
        if args.out is not None and Path(args.out) != Path(repair):
            raise InputError(f"--out {args.out!r} and --repair {repair!r}: give one folder")
        args.out = repair
    elif args.sweep is None or args.out is None:
        raise InputError(
            "give the sweep file and --out DIR (formation-blocks sweep SWEEP.toml --out DIR), "
            "or --repair DIR to repair a damaged store"
        )
    if args.sweep is not None and not Path(args.sweep).is_file():
        raise InputError(f"no sweep file {args.sweep!r}")
    ds = run_sweep(
        args.sweep, args.out, args, figures=not args.no_figures, repair=repair is not None
    )
    stored = _runs_stored(Path(args.out))
    if stored is None:  # no record of this call: check the store itself
        report = check_store(args.out)
        if report.problem is not None:
            raise InputError(f"{Path(args.out) / 'results.zarr'}: {report.problem}")
        stored = report.runs_stored
    missing = ds.sizes["run"] - stored
    print(
        f"{stored} of {ds.sizes['run']} runs stored in "
        f"{Path(args.out) / 'results.zarr'}" + (f" ({missing} missing)" if missing else "")
    )
    status = [str(v) for v in _values(Path(args.out), "status")]
    if status and all(v in ("failed", "diverged") for v in status):  # no run gave a result
        first = str(_values(Path(args.out), "error")[0]).splitlines() or [""]
        print(
            f"{PROG}: every one of the {len(status)} runs failed (run 0: {status[0]}: "
            f"{first[0][:300]}); the errors are in the store's 'error' variable",
            file=sys.stderr,
        )
        return EXIT_SIMULATION
    return 0


def _values(out: Path, name: str) -> np.ndarray:
    """A variable of ``out``'s store, read with zarr (Dask would import distributed)."""
    import zarr

    from formation_blocks.sweeps.runner import STORE_NAME

    return np.asarray(zarr.open_group(out / STORE_NAME, mode="r")[name][:])


def _runs_stored(out: Path) -> int | None:
    """The runs this call found stored and checked (its record in ``sweep.json``)."""
    try:
        calls = json.loads((out / "sweep.json").read_text())["calls"]
        return int(calls[-1]["runs_stored"])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None


@contextmanager
def dask_processes(workers: int = 2, folder=None, timeout: float = 120.0):
    """A real ``dask scheduler`` and ``workers`` ``dask worker`` processes on 127.0.0.1.

    For the tests and the benchmark: the ``--scheduler`` path against a real
    cluster, started from the command-line tools as a user would (one thread
    per worker, no nanny, no dashboard). Every process is killed on exit.

    Parameters
    ----------
    workers : int
        Worker processes.
    folder : path, optional
        Where the scheduler file goes (a temporary folder by default).
    timeout : float
        Seconds to wait for the scheduler and the workers to come up.

    Returns
    -------
    context manager
        Yields ``(address, worker_processes)`` (``subprocess.Popen`` each).
    """
    import os
    import subprocess
    import sys
    import tempfile
    import time

    from distributed import Client

    from formation_blocks.sweeps.dask import DASK_CONFIG

    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    for key, value in DASK_CONFIG.items():  # as a local cluster of a sweep runs
        env["DASK_" + key.upper().replace(".", "__").replace("-", "_")] = str(value)
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    dask = [sys.executable, "-m", "dask"]
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(folder or tmp) / "scheduler.json"
        procs = [
            subprocess.Popen(
                [
                    *dask,
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(file),
                ],
                **quiet,
            )  # fmt: skip
        ]
        try:
            deadline = time.monotonic() + timeout
            while not file.is_file() and time.monotonic() < deadline:
                if procs[0].poll() is not None:
                    raise RuntimeError("dask scheduler exited at start")
                time.sleep(0.1)
            address = json.loads(file.read_text())["address"]
            started = [
                subprocess.Popen(
                    [
                        *dask,
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--no-nanny",
                        "--no-dashboard",
                        "--host",
                        "127.0.0.1",
                        "--name",
                        f"w{k}",
                    ],
                    **quiet,
                )  # fmt: skip
                for k in range(workers)
            ]
            procs += started
            with Client(address, timeout=timeout) as client:
                client.wait_for_workers(workers, timeout=timeout)
            yield address, started
        finally:
            for proc in procs[::-1]:
                if proc.poll() is None:
                    proc.kill()
                proc.wait(30)


# --------------------------------------------------------------------------- tables


def axes_of(ds) -> list[str]:
    """The swept axes of a sweep dataset, in file order."""
    return json.loads(ds.attrs.get("axes", "[]"))


def runs_table(ds):
    """One row per stored run: axis values, scalar metrics, lags, status (pandas)."""
    import pandas as pd

    done = np.asarray(ds["done"].values, dtype=bool)
    cols = {}
    for name in axes_of(ds) + ["sample", "replicate"]:
        cols[name] = ds[name].values
    for name, var in ds.data_vars.items():
        if var.dims == ("run",) and name not in ("done", "scenario", "error"):
            cols[name] = var.values
    lag = ds["final_lag"].values
    cols["lag_position"] = np.linalg.norm(lag[:, :3], axis=1)
    cols["lag_alpha"] = np.abs(lag[:, 3])
    cols["lag_z"] = np.abs(lag[:, 2])
    table = pd.DataFrame(cols, index=pd.Index(ds["run"].values, name="run"))
    table = table[done]
    for key in ("qp_infeasible_steps",):
        if key in table:
            table[key] = table[key].where(table[key] >= 0)
    return table


def paired_table(table, axes: list[str]):
    """Runs paired by everything but ``correction.enabled``: J with and without, per condition."""
    if CORRECTION not in table or table[CORRECTION].nunique() < 2:
        return None
    keys = [a for a in axes if a != CORRECTION] + ["sample", "replicate"]
    ok = table[table["status"] != "failed"]
    ok = ok[ok["status"] != "diverged"]
    on = ok[ok[CORRECTION].astype(bool)].set_index(keys)
    off = ok[~ok[CORRECTION].astype(bool)].set_index(keys)
    pairs = on.merge(off, left_index=True, right_index=True, suffixes=("_on", "_off"))
    pairs["ratio"] = pairs["J_total_on"] / pairs["J_total_off"]
    pairs["lower"] = pairs["ratio"] < 1 - SAME_TOL
    pairs["higher"] = pairs["ratio"] > 1 + SAME_TOL
    return pairs.reset_index()


# --------------------------------------------------------------------------- figures


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_")


def _groups(table, axis: str, random_axes: list[str]):
    """(labels, masks) of the values of ``axis``: each value, or quintiles of a random axis."""
    values = table[axis]
    if axis in random_axes and values.nunique() > 6:
        edges = np.unique(np.quantile(values.astype(float), np.linspace(0, 1, 6)))
        labels, masks = [], []
        for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            last = k == len(edges) - 2
            mask = (values >= lo) & ((values <= hi) if last else (values < hi))
            labels.append(f"{lo:.3g}-{hi:.3g}")
            masks.append(mask.to_numpy())
        return labels, masks
    uniq = sorted(values.unique(), key=lambda v: (str(type(v)), v))
    return [_label(v) for v in uniq], [(values == v).to_numpy() for v in uniq]


def _tick_style(labels) -> dict:
    """Slanted tick labels when there are many, or long ones (named cases, table values)."""
    if len(labels) > 4 or max((len(str(x)) for x in labels), default=0) > 12:
        return {"rotation": 30, "ha": "right"}
    return {"rotation": 0}


def _label(value) -> str:
    if isinstance(value, Mapping | list):  # a table value: its TOML text, as in the store
        from formation_blocks.sweeps.plan import _toml_value

        return _toml_value(value)
    if isinstance(value, bool | np.bool_):
        return "on" if value else "off"
    if isinstance(value, float | np.floating):
        return f"{value:g}"
    return str(value)


def _metric_label(metric: str, markdown: bool = False) -> str:
    label, unit, _ = METRICS.get(metric, (metric, "", ""))
    text = f"{label} [{unit}]" if unit else label
    return text.replace("|", "\\|") if markdown else text


MIN_RELATIVE_RANGE = 5.0
"""Smallest half-height of a sensitivity plot's axis [% of the mean]: a spread of a few
tenths of a per cent stays a flat line instead of filling the plot as a trend."""


def _log_scale(ax, values) -> None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() / max(v.min(), 1e-300) > 100:
        ax.set_yscale("log")
        floor = v.max() * LOG_FLOOR
        if v.min() < floor:  # rounding noise (1e-15 where a quantity is zero) is not drawn
            ax.set_ylim(bottom=floor)
            ax.text(0.99, 0.01, f"values below {floor:.1g} at the bottom edge", fontsize=7,
                    ha="right", va="bottom", transform=ax.transAxes, color="0.4")  # fmt: skip


def write_figures(ds, table, fig_dir) -> list[str]:
    """The distribution and sensitivity figures; returns the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    axes = axes_of(ds)
    random_axes = json.loads(ds.attrs.get("random_axes", "[]"))
    ok = table[~table["status"].isin(["failed", "diverged"])]
    if ok.empty:
        return []
    paired = CORRECTION in axes and ok[CORRECTION].nunique() == 2
    shown = [a for a in axes if not (paired and a == CORRECTION)] or axes
    colors = {True: "tab:blue", False: "tab:orange"}
    written = []
    metrics = [m for m in METRICS if m in ok and np.isfinite(ok[m].astype(float)).any()]
    for metric in metrics:
        cols = min(3, len(shown))
        rows = math.ceil(len(shown) / cols)
        fig, grid = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False)
        for ax, axis in zip(grid.flat, shown):
            labels, masks = _groups(ok, axis, random_axes)
            pos = np.arange(len(labels), dtype=float)
            if paired:
                for offset, flag in ((-0.2, True), (0.2, False)):
                    sel = ok[CORRECTION].astype(bool).to_numpy() == flag
                    data = [ok[metric][m & sel].astype(float).dropna().to_numpy() for m in masks]
                    _boxes(ax, data, pos + offset, colors[flag], 0.35)
                handles = [
                    plt.Rectangle((0, 0), 1, 1, color=colors[f], alpha=0.5) for f in (True, False)
                ]
                ax.legend(handles, ["with correction", "without"], fontsize=8, loc="best")
            else:
                data = [ok[metric][m].astype(float).dropna().to_numpy() for m in masks]
                _boxes(ax, data, pos, "tab:blue", 0.6)
            ax.set_xticks(pos, labels, fontsize=8, **_tick_style(labels))
            ax.set_xlabel(axis)
            ax.set_ylabel(_metric_label(metric))
            _log_scale(ax, ok[metric])
            ax.grid(alpha=0.3, axis="y")
        for ax in list(grid.flat)[len(shown) :]:
            ax.axis("off")
        fig.suptitle(f"{_metric_label(metric)} per axis value ({len(ok)} runs)")
        fig.tight_layout()
        name = f"distribution_{_safe(metric)}.png"
        fig.savefig(fig_dir / name, dpi=110)
        plt.close(fig)
        written.append(name)
    pairs = paired_table(table, axes) if paired else None
    for axis in shown:
        pairs_here = pairs is not None and axis in pairs  # not the correction switch itself
        ncols = 2 if pairs_here else 1
        fig, axs = plt.subplots(1, ncols, figsize=(6.0 * ncols, 4.0), squeeze=False)
        labels, masks = _groups(ok, axis, random_axes)
        x = np.arange(len(labels), dtype=float)
        ax = axs[0, 0]
        flags = (True, False) if paired else (None,)
        spreads = []
        for flag in flags:
            sel = (
                np.ones(len(ok), bool)
                if flag is None
                else (ok[CORRECTION].astype(bool).to_numpy() == flag)
            )
            q = np.array(
                [
                    np.nanpercentile(ok["J_total"][m & sel].astype(float), [25, 50, 75])
                    if (m & sel).any()
                    else [np.nan] * 3
                    for m in masks
                ]
            )
            mean = float(np.nanmean(ok["J_total"][sel].astype(float)))
            rel = 100.0 * (q / mean - 1.0)  # [%] of this setting's mean
            spreads.append(np.nanmax(rel[:, 1]) - np.nanmin(rel[:, 1]))
            color = colors.get(flag, "tab:blue")
            label = {True: "with correction", False: "without", None: "all runs"}[flag]
            ax.plot(x, rel[:, 1], "o-", color=color,
                    label=f"{label}: median (mean {mean:.4g} m s)")  # fmt: skip
            ax.fill_between(x, rel[:, 0], rel[:, 2], color=color, alpha=0.2, label=f"{label}: IQR")
        ax.axhline(0.0, color="k", lw=0.8)
        low, high = ax.get_ylim()  # at least +-MIN_RELATIVE_RANGE: a 0.6 % change looks flat
        ax.set_ylim(min(low, -MIN_RELATIVE_RANGE), max(high, MIN_RELATIVE_RANGE))
        ax.set_xticks(x, labels, fontsize=8, **_tick_style(labels))
        ax.set_xlabel(axis)
        ax.set_ylabel("J_total - its mean [% of the mean]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"J_total against {axis}: the medians span {max(spreads):.2g} % of the mean")
        if pairs_here:
            ax = axs[0, 1]
            plabels, pmasks = _groups(pairs, axis, random_axes)
            data = [pairs["ratio"][m].dropna().to_numpy() for m in pmasks]
            _boxes(ax, data, np.arange(len(plabels), dtype=float), "tab:green", 0.6)
            ax.axhline(1.0, color="k", lw=0.8, ls="--", label="ratio 1: no change")
            ax.set_xticks(
                np.arange(len(plabels)),
                plabels,
                **_tick_style(plabels),
                fontsize=8,
            )
            ax.set_xlabel(axis)
            ax.set_ylabel("J_total(with) / J_total(without) [-]")
            _log_scale(ax, pairs["ratio"])
            ax.grid(alpha=0.3, axis="y")
            ax.legend(fontsize=8)
            ax.set_title("paired: below 1, the correction lowers J_total")
        fig.tight_layout()
        name = f"sensitivity_{_safe(axis)}.png"
        fig.savefig(fig_dir / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


def _boxes(ax, data, positions, color, width) -> None:
    keep = [(d, p) for d, p in zip(data, positions) if len(d)]
    if not keep:
        return
    parts = ax.boxplot(
        [d for d, _ in keep],
        positions=[p for _, p in keep],
        widths=width,
        patch_artist=True,
        showfliers=True,
        flierprops={"markersize": 2, "alpha": 0.4},
        medianprops={"color": "k"},
    )
    for box in parts["boxes"]:
        box.set_facecolor(color)
        box.set_alpha(0.5)


# --------------------------------------------------------------------------- summary


def _fmt(value) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float | np.floating):
        return f"{value:.4g}"
    return str(value)


def format_summary(ds, table, figures: list[str], out: Path | None = None) -> str:
    """``summary.md``: the sweep, its runs, metric ranges and the paired comparison."""
    axes = axes_of(ds)
    spec = json.loads(ds.attrs.get("sweep", "{}"))
    total = ds.sizes["run"]
    lines = [f"# {ds.attrs.get('title', 'sweep')}", ""]
    if ds.attrs.get("description"):
        lines += [ds.attrs["description"], ""]
    status = table["status"].value_counts().to_dict()
    lines += [
        f"- runs: {total}, stored: {len(table)}, by status: "
        + ", ".join(f"{k} {v}" for k, v in sorted(status.items())),
        f"- base scenario: {spec.get('base_name', '?')}; replicates {spec.get('replicates')}; "
        f"random samples {spec.get('random', {}).get('samples', 1)} "
        f"(seed {spec.get('random', {}).get('seed', 0)})",
        "- store: `results.zarr` (`xarray.open_zarr`), dimension `run`",
    ]
    if out is not None and (out / "sweep.json").is_file():
        calls = json.loads((out / "sweep.json").read_text()).get("calls", [])
        ran = [c for c in calls if c.get("runs_this_call")]
        if ran:

            def total(key):
                return sum(c.get(key, 0) for c in ran)

            modes = ", ".join(sorted({f"{c.get('mode')} x{c.get('workers', 1)}" for c in ran}))
            lines.append(
                f"- computed in {len(ran)} call(s) ({modes}): {total('runs_this_call')} runs, "
                f"{total('wall_seconds'):.1f} s wall, {total('worker_cpu_seconds'):.1f} s worker "
                f"CPU, store writes {total('store_write_seconds'):.2f} s (`sweep.json`)"
            )
    lines += ["", "## Axes", "", "| axis | kind | values |", "|---|---|---|"]
    for name, values in spec.get("grid", {}).items():
        lines.append(f"| `{name}` | grid | {', '.join(_label(v) for v in values)} |")
    for name, values in spec.get("random", {}).items():
        if name in ("samples", "seed"):
            continue
        ((kind, vals),) = values.items()
        lines.append(f"| `{name}` | {kind} | {vals} |")
    ok = table[~table["status"].isin(["failed", "diverged"])]
    lines += ["", "## Metrics over the runs", ""]
    lines += ["| metric | min | median | max |", "|---|---|---|---|"]
    for metric in METRICS:
        if metric in ok and np.isfinite(ok[metric].astype(float)).any():
            v = ok[metric].astype(float)
            lines.append(
                f"| {_metric_label(metric, True)} | {_fmt(v.min())} | {_fmt(v.median())} | "
                f"{_fmt(v.max())} |"
            )
    pairs = paired_table(table, axes)
    if pairs is not None and len(pairs):
        share = float(pairs["lower"].mean())
        lines += [
            "",
            "## With against without correction (paired conditions)",
            "",
            f"- {len(pairs)} conditions; the correction lowers J_total in "
            f"{int(pairs['lower'].sum())} ({100 * share:.1f} %), raises it in "
            f"{int(pairs['higher'].sum())} ({100 * pairs['higher'].mean():.1f} %), and leaves it "
            f"unchanged (within {SAME_TOL:g} relative) in "
            f"{int((~pairs['lower'] & ~pairs['higher']).sum())}.",
            f"- J_total(with) / J_total(without): median {pairs['ratio'].median():.3g}, "
            f"quartiles {pairs['ratio'].quantile(0.25):.3g} - {pairs['ratio'].quantile(0.75):.3g}, "
            f"range {pairs['ratio'].min():.3g} - {pairs['ratio'].max():.3g}.",
            "",
            "| axis | value | conditions | correction lowers J_total | median ratio |",
            "|---|---|---|---|---|",
        ]
        for axis in axes:
            if axis == CORRECTION:
                continue
            labels, masks = _groups(pairs, axis, json.loads(ds.attrs.get("random_axes", "[]")))
            for label, mask in zip(labels, masks):
                sub = pairs[mask]
                if len(sub):
                    lines.append(
                        f"| `{axis}` | {label} | {len(sub)} | {100 * sub['lower'].mean():.0f} % | "
                        f"{sub['ratio'].median():.3g} |"
                    )
    lines += conventions_section(ds, table)
    failed = table[table["status"].isin(["failed", "diverged"])]
    if len(failed):
        lines += ["", "## Failed runs", ""]
        errors = ds["error"].values
        for run in failed.index[:10]:
            lines.append(f"- run {run}: {failed.loc[run, 'status']}: {errors[run][:300]}")
        if len(failed) > 10:
            lines.append(f"- ... and {len(failed) - 10} more (variable `error` of the store)")
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"- [`figures/{name}`](figures/{name})" for name in figures]
    return "\n".join(lines)


def conventions_section(ds, table, per_axis: int = 8) -> list[str]:
    """The ERRATA entries the runs used (:mod:`formation_blocks.core.conventions`), as markdown.

    Each entry's text is read from the runs' own scenarios
    (:meth:`formation_blocks.Scenario.conventions`, the one copy); an entry
    that differs between runs says which axes change it and the settings it took.
    A few runs stand for each axis: up to ``per_axis`` of its values, spread over
    their range, so the section costs a few scenario reads, not one per run.

    Parameters
    ----------
    ds : xarray.Dataset
        The sweep's store (variables ``scenario`` and ``done``).
    table : pandas.DataFrame
        :func:`runs_table` of ``ds``.
    per_axis : int
        Largest number of runs read per axis.

    Returns
    -------
    list of str
        The lines of the section; empty when no run is stored.
    """
    from formation_blocks.core.conventions import ENTRIES
    from formation_blocks.scenario.model import Scenario

    if not len(table):
        return []
    texts = ds["scenario"].values
    cache: dict[int, dict] = {}

    def conventions(run: int) -> dict:
        if run not in cache:
            cache[run] = Scenario.from_dict(tomllib.loads(str(texts[run]))).conventions()
        return cache[run]

    first = int(table.index[0])
    changed_by: dict[str, list[str]] = {}
    taken: dict[str, list[dict]] = {}
    for axis in axes_of(ds):
        order = table[axis].astype(str).drop_duplicates().index
        picks = np.unique(np.linspace(0, len(order) - 1, per_axis).astype(int))
        runs = [first] + [int(order[k]) for k in picks]
        for key in conventions(first):
            entries = [conventions(run)[key] for run in runs]
            if any(entry != entries[0] for entry in entries):
                changed_by.setdefault(key, []).append(f"`{axis}`")
                taken.setdefault(key, []).extend(entries)
    lines = ["", "## Conventions (ERRATA.md)", "", "| entry | in this sweep |", "|---|---|"]
    for key, entry in conventions(first).items():
        text = " ".join(str(entry["value"]).split())
        text = text if len(text) <= 140 else text[:137] + "..."
        if key in changed_by:
            fields = [f for f in entry if len({json.dumps(e.get(f)) for e in taken[key]}) > 1]
            setting = ENTRIES[key.split("_")[0]].setting if key.split("_")[0] in ENTRIES else ""
            shown = [setting] if setting in fields else [f for f in fields if f != "value"]
            shown = shown or ["value"]
            values = "; ".join(
                f"{f} = " + ", ".join(sorted({json.dumps(e.get(f)) for e in taken[key]}))
                for f in shown
            )
            text = f"varies with {', '.join(changed_by[key])}: {values[:240]}"
        lines.append(f"| `{key}` | {text.replace('|', chr(92) + '|')} |")
    return lines


def _plain(value):  # pragma: no cover - helper for studies that print tables
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value
