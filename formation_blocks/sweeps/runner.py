"""``sweep``: run a parameter sweep (the sweep file: :mod:`formation_blocks.sweeps.spec`)
into ``DIR/results.zarr`` (:mod:`formation_blocks.sweeps.store`), on Dask
(:mod:`formation_blocks.sweeps.dask`); every public name of the sweeps package is
importable from here as well."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from formation_blocks.sweeps.addresses import SchedulerAddressError, check_scheduler_address
from formation_blocks.sweeps.dask import DASK_CONFIG, SMALL_SWEEP, _execute
from formation_blocks.sweeps.errors import SweepError, UnauthenticatedSchedulerWarning
from formation_blocks.sweeps.plan import SCALE_KEY, build_scenario, scenario_tables, scenario_toml
from formation_blocks.sweeps.spec import Axis, SweepSpec, load_sweep
from formation_blocks.sweeps.store import DOFS, STORE_NAME, _spec_of_store, _Store, check_store
from formation_blocks.sweeps.worker import run_chunk

__all__ = [
    "SweepError",
    "UnauthenticatedSchedulerWarning",
    "Axis",
    "SweepSpec",
    "load_sweep",
    "sweep",
    "check_store",
    "run_chunk",
    "STORE_NAME",
    "DOFS",
]

MOVED = (DASK_CONFIG, SMALL_SWEEP, SCALE_KEY, build_scenario, scenario_tables, scenario_toml)
"""Names read from this module before the sweep code was split into modules (each is
defined in its own module now); imported here so that those imports keep working."""


# --------------------------------------------------------------------------- execution


def _progress(total: int, initial: int, enabled: bool | None):
    show = sys.stderr.isatty() if enabled is None else enabled
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(
        total=total, initial=initial, unit="run", disable=not show, smoothing=0.1, file=sys.stderr
    )


def sweep(
    spec: str | os.PathLike | Mapping | SweepSpec | None,
    out: str | os.PathLike,
    scheduler=None,
    workers: int | None = None,
    resume: bool = False,
    progress: bool | None = None,
    repair: bool = False,
):
    """Run a parameter sweep into ``out/results.zarr`` and return the dataset.

    Parameters
    ----------
    spec : path, dict or SweepSpec
        A sweep file (see :mod:`formation_blocks.sweeps.spec`), the same as a dict, or a
        parsed :class:`SweepSpec`.
    out : path
        Output folder; the store is ``out/results.zarr``, timings go to
        ``out/sweep.json``.
    scheduler : str or distributed cluster, optional
        Address of a running Dask scheduler (``tls://host:8786``, with the TLS
        settings in Dask's configuration; a ``tcp://`` address on another machine
        gets an :class:`UnauthenticatedSchedulerWarning`), or a cluster object such
        as a ``LocalCluster`` (connected with its own security). By default a
        ``distributed.LocalCluster`` with one single-threaded worker process per
        idle core that only this process can reach (TLS with credentials of its
        own), or this process alone for at most :data:`SMALL_SWEEP` runs or when no
        core is idle (:func:`~formation_blocks.sweeps.dask.local_workers`).
    workers : int, optional
        Worker processes of the local cluster (1: run in this process).
    resume : bool
        Continue the sweep already in ``out``: only the runs not yet stored are run.
        The store is checked against its manifest first: a run whose data are
        missing, unreadable or fail their checksum is run again; a store whose
        schema or metadata is damaged is refused (see ``repair``).
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).
    repair : bool
        Rebuild a damaged store: a new store holding every chunk of runs that still
        matches its checksums, then the other runs run again (``spec`` may be None:
        the sweep recorded in the store's manifest).

    Returns
    -------
    xarray.Dataset
        ``xarray.open_zarr(out / "results.zarr")``, lazily loaded.

    Raises
    ------
    SweepError
        For a bad sweep, an existing store without ``resume``, a store of another
        sweep or of this one numbered differently, or a damaged store without
        ``repair``.
    """
    import xarray as xr

    out = Path(out).expanduser()
    if spec is None:
        if not repair:
            raise SweepError("no sweep given: name a sweep file (only a repair reads the store's)")
        spec = _spec_of_store(out / STORE_NAME)
    spec = load_sweep(spec)
    if workers is not None and workers < 1:
        raise SweepError(f"workers = {workers}: give at least 1")
    if isinstance(scheduler, str):  # checked before anything is created
        try:
            scheduler = check_scheduler_address(scheduler)
        except SchedulerAddressError as err:
            raise SweepError(str(err)) from None
    with _locked(out):
        store = _Store(out / STORE_NAME, spec, resume, repair)
        fresh = not (store.path.exists() or store.path.is_symlink())
        done = store.open()
        todo = [(a, b) for a, b in store.chunks() if not done[a:b].all()]
        already = int(done.sum())
        bar = _progress(store.N, already, progress)
        stats = {
            "cpu_seconds": 0.0,
            "write_seconds": 0.0,
            "runs": 0,
            "simulated": 0,
            "pids": set(),
        }

        def on_result(result: dict) -> None:
            t0 = time.perf_counter()
            store.write(result)
            stats["write_seconds"] += time.perf_counter() - t0
            stats["cpu_seconds"] += result["cpu_seconds"]
            stats["runs"] += result["stop"] - result["start"]
            stats["simulated"] += result.get("simulated", result["stop"] - result["start"])
            stats["pids"].add(result["pid"])
            if bar is not None:
                bar.update(result["stop"] - result["start"])

        start = time.perf_counter()
        try:
            if todo:
                info = _execute(store, todo, scheduler, workers, on_result)
            else:  # every run stored and checked: no cluster, no model
                info = {"scheduler": "none", "chunks": 0, "mode": "nothing to run"}
        except BaseException:
            if fresh and stats["runs"] == 0:  # nothing stored (a failed connection): no store
                shutil.rmtree(store.path, ignore_errors=True)
            raise
        finally:
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - start
        info.update(
            runs_total=store.N,
            runs_already_stored=already,
            runs_this_call=stats["runs"],
            runs_simulated=stats["simulated"],
            wall_seconds=wall,
            worker_cpu_seconds=stats["cpu_seconds"],
            store_write_seconds=stats["write_seconds"],
            worker_processes=len(stats["pids"]),
            chunk_size=store.chunk,
            runs_damaged=store.damaged,
            runs_stored=check_store(out).runs_stored if todo else already,  # open() checked
            cpu_seconds_since_process_start=time.process_time(),  # this process, imports too
        )
        _write_info(out / "sweep.json", info)
    return xr.open_zarr(out / STORE_NAME)


@contextlib.contextmanager
def _locked(out: Path):
    """Hold an exclusive lock on the output folder ``out`` (made if missing) while a sweep
    writes into it; a second sweep into the same folder is refused at once. The lock is the
    folder's own (``flock`` on it), so it leaves no file behind and ends with the process;
    a folder this call made is removed again if it is still empty when the sweep fails."""
    made = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as err:
        raise SweepError(f"{out}: cannot use it as the output folder ({err.strerror})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepError(
                f"{out}: another sweep is writing into this folder; wait for it to end, or "
                "choose another output folder"
            ) from None
        try:
            yield
        except BaseException:
            if made:
                with contextlib.suppress(OSError):
                    out.rmdir()  # only if empty
            raise
    finally:
        os.close(fd)  # releases the lock


def _write_info(path: Path, info: dict) -> None:
    previous = []
    if path.is_file():
        try:
            previous = json.loads(path.read_text()).get("calls", [])
        except (OSError, ValueError):
            previous = []
    text = json.dumps({"calls": previous + [info]}, indent=2, default=str)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)
