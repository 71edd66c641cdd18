"""The zarr store of a sweep (``DIR/results.zarr``) and its checks.

The store
    ``DIR/results.zarr`` (``xarray.open_zarr``): per run ``J_total``,
    ``max_position_error``, ``max_limit_violation``, ``qp_infeasible_steps``
    (-1 for a failed run), every other scalar metric the run reports (``J_ref``,
    ``completion_time``, ``final_pose_error`` where :mod:`~formation_blocks.metrics`
    provides them), ``status`` ("finished", "limits infeasible", "diverged",
    "failed"), ``error`` (the message of a failed run, else ""), ``done``,
    ``scenario`` (the run's full scenario as TOML text, every default written
    out, loadable by ``formation-blocks simulate``); per run and vehicle
    ``J_r`` and ``J_alpha``; per run and degree of freedom ``final_lag``
    (xi^r - xi_c at the end: how far the controlled reference lags the
    commanded one); thinned traces ``position_error`` (run x vehicle x time,
    ||r_i^d - r_i||_1 [m]) and ``reference_lag`` (run x dof x time, xi^r -
    xi_c). Every axis is a coordinate on ``run`` named by its key, with
    ``replicate`` and ``sample``. Vehicles past a run's n are NaN.

Chunks of runs are Dask tasks; each finished chunk is written into its own
zarr chunk (its ``done`` flags last), then recorded with the checksum of every
file it wrote in the store's manifest (:mod:`~formation_blocks.sweeps.manifest`).
``resume=True`` checks the store against the manifest and runs what is missing
or damaged: an interrupted sweep ends with the same dataset as an uninterrupted
one. A store whose metadata is damaged is refused until ``repair=True``
(``formation-blocks sweep --repair DIR``) rebuilds it. The store is created
whole in a temporary folder and renamed into place.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from formation_blocks.sweeps import manifest
from formation_blocks.sweeps.errors import SweepError
from formation_blocks.sweeps.plan import _toml_value, build_scenario
from formation_blocks.sweeps.spec import SweepSpec, load_sweep

__all__ = ["STORE_NAME", "DOFS", "check_store"]

STORE_NAME = "results.zarr"
DOFS = ("x", "y", "z", "alpha", "beta", "gamma")
"""Degrees of freedom of xi (the dimension ``dof`` of the store)."""

MAX_TRACE_POINTS = 100_000
"""A run's thinned traces have at most this many instants (duration / trace_step)."""
MAX_CHUNK = 50
MAX_CHUNK_VEHICLES = 300
CHUNKS = 16
"""A sweep is cut into about this many chunks (Dask tasks, batches, zarr chunks), each
of at most :data:`MAX_CHUNK` runs and :data:`MAX_CHUNK_VEHICLES` vehicles (runs times
the sweep's largest formation: 50 runs of the thesis's 6, 10 of 30): larger batches
share more and write the store less often (a chunk's write costs about the same
whatever its size), smaller ones lose less to an interruption
and hold less memory (a batch's result: about 125 MB at the limit)."""
MAX_CHUNK_MEMORY = 10 * MAX_CHUNK_VEHICLES
"""Largest ``chunk_size`` times the sweep's largest formation (vehicle-runs a chunk holds
in a worker's memory, about 4 GB at the limit) that a sweep file may ask for."""
_STORE_FORMAT = manifest.FORMAT


# --------------------------------------------------------------------------- store

INT_METRICS = ("qp_infeasible_steps",)
BASE_SCALARS = ("J_total", "max_position_error", "max_limit_violation", "qp_infeasible_steps")
BASE_PER_VEHICLE = ("J_r", "J_alpha")


class _Store:
    """The zarr store of one sweep: created once, one region write per chunk."""

    def __init__(self, path: Path, spec: SweepSpec, resume: bool, repair: bool = False):
        self.path = path
        self.spec = spec
        self.resume = resume
        self.repair = repair
        self.N = len(spec)
        self.fingerprint = spec.fingerprint()
        self.plan, self.plan_set = spec.plan_hashes()
        self.damaged = 0
        self.values = spec.axis_arrays()
        duration = self._duration()
        if duration / spec.trace_step + 1 > MAX_TRACE_POINTS:
            raise SweepError(
                f"trace_step = {spec.trace_step:g} s gives {duration / spec.trace_step + 1:.3g} "
                f"trace instants per run over {duration:g} s, more than {MAX_TRACE_POINTS:,}: "
                "give a larger trace_step"
            )
        self.trace_times = np.round(np.arange(0.0, duration + 1e-9, spec.trace_step), 9)
        self.vehicles = self._vehicles()
        limit = min(MAX_CHUNK, MAX_CHUNK_VEHICLES // self.vehicles)
        if spec.chunk_size is not None and spec.chunk_size * self.vehicles > MAX_CHUNK_MEMORY:
            raise SweepError(
                f"chunk_size = {spec.chunk_size:,}: a chunk of that many runs of "
                f"{self.vehicles} vehicles is held whole in a worker's memory; give at most "
                f"{max(1, MAX_CHUNK_MEMORY // self.vehicles):,} (runs x vehicles at most "
                f"{MAX_CHUNK_MEMORY:,})"
            )
        chunk = spec.chunk_size or max(1, min(limit, math.ceil(self.N / CHUNKS)))
        self.chunk = max(1, min(chunk, self.N))  # a zarr chunk no larger than the runs
        self.known: set[str] = set()

    # -------------------------------------------------------------- layout
    def _duration(self) -> float:
        durations = set()
        for overrides in self._structures():
            durations.add(build_scenario(self.spec.base, overrides).run_settings.duration)
        return max(durations)

    def _structures(self) -> Iterable[dict]:
        """One override set per distinct value of the keys that decide n and duration."""
        seen = set()
        for values in self.spec.iter_runs():
            overrides = self.spec.overrides(values)
            keep = {
                k: v
                for k, v in overrides.items()
                if k.split(".")[0] in ("formation", "graph", "run")
            }
            sig = json.dumps(keep, sort_keys=True, default=str)
            if sig not in seen:
                seen.add(sig)
                yield overrides

    def _vehicles(self) -> int:
        return max(build_scenario(self.spec.base, o).n for o in self._structures())

    def chunks(self) -> list[tuple[int, int]]:
        return [(s, min(s + self.chunk, self.N)) for s in range(0, self.N, self.chunk)]

    def task(self, start: int, stop: int) -> dict:
        overrides = []
        for values in self.spec.iter_runs(start, stop):
            overrides.append(self.spec.overrides(values))
        return {
            "start": start,
            "stop": stop,
            "base": self.spec.base,
            "overrides": overrides,
            "trace_times": self.trace_times,
            "vehicles": self.vehicles,
        }

    # -------------------------------------------------------------- create/open
    def _coords(self) -> dict:
        coords: dict[str, Any] = {
            "run": np.arange(self.N),
            "vehicle": np.arange(1, self.vehicles + 1),
            "time": self.trace_times,
            "dof": list(DOFS),
        }
        for name, vals in self.values.items():
            if any(isinstance(v, Mapping | list | tuple) for v in vals):  # tables: their TOML text
                arr = np.asarray([_toml_value(v) for v in vals], dtype=object)
            else:
                arr = np.asarray(vals)
                if arr.dtype.kind in "OU":
                    arr = np.asarray([str(v) for v in vals], dtype=object)
            coords[name] = ("run", arr)
        return coords

    def _template(self, names: dict[str, tuple]) -> Any:
        import dask.array as da
        import xarray as xr

        sizes = {"run": self.N, "vehicle": self.vehicles, "time": self.trace_times.size, "dof": 6}
        data = {}
        for name, (dims, dtype, fill) in names.items():
            shape = tuple(sizes[d] for d in dims)
            chunks = tuple(self.chunk if d == "run" else sizes[d] for d in dims)
            if dtype is object:  # strings: written now (small), so their type is known
                data[name] = (dims, np.full(shape, fill, dtype=object))
            else:
                data[name] = (dims, da.full(shape, fill, dtype=dtype, chunks=chunks))
        return xr.Dataset(data)

    def _encoding(self, ds) -> dict:
        return {
            name: {"chunks": tuple(self.chunk if d == "run" else ds.sizes[d] for d in var.dims)}
            for name, var in ds.data_vars.items()
        }

    def _fixed_vars(self) -> dict[str, tuple]:
        out = {
            "done": (("run",), bool, False),
            "status": (("run",), object, ""),
            "error": (("run",), object, ""),
            "scenario": (("run",), object, ""),
            "final_lag": (("run", "dof"), np.float64, np.nan),
            "position_error": (("run", "vehicle", "time"), np.float32, np.nan),
            "reference_lag": (("run", "dof", "time"), np.float32, np.nan),
        }
        for k in BASE_SCALARS:
            if k not in INT_METRICS:
                out[k] = (("run",), np.float64, np.nan)
        for k in BASE_PER_VEHICLE:
            out[k] = (("run", "vehicle"), np.float64, np.nan)
        for k in INT_METRICS:
            out[k] = (("run",), np.int64, -1)
        return out

    def open(self) -> np.ndarray:
        """Create the store, or verify the existing one; returns which runs are stored.

        A run counts as stored only when its chunk is in the manifest and every file of
        that chunk matches its checksum; every other run is run (again).
        """
        manifest.clear_stale(self.path)
        if not (self.path.exists() or self.path.is_symlink()):
            if self.repair:
                raise SweepError(
                    f"{self.path}: no store to repair; run the sweep without --repair"
                )
            self._create()
            return np.zeros(self.N, dtype=bool)
        if not (self.resume or self.repair):
            raise SweepError(
                f"{self.path} exists: pass --resume (resume=True) to continue that sweep, "
                "or choose another output folder"
            )
        report = manifest.inspect(self.path)
        if report.header is None:
            raise SweepError(
                f"{self.path}: {report.problem}, so none of its runs can be trusted: run the "
                "sweep into another folder, or delete the store and run it again"
            )
        self._check_plan(report.header)
        if report.problem is not None:
            if not self.repair:
                raise SweepError(
                    f"{self.path}: {report.problem}: the store's metadata is damaged; "
                    f"'formation-blocks sweep --repair {self.path.parent}' rebuilds it and "
                    "reruns only the damaged runs"
                )
            self._rebuild(report)
            report = manifest.inspect(self.path)
            if report.problem is not None:  # pragma: no cover - a rebuilt store checks
                raise SweepError(f"{self.path}: still damaged after the repair: {report.problem}")
        self.chunk = int(report.header["chunk_size"])
        self.known = set(report.arrays)
        self.damaged = sum(b - a for a, b in report.damaged)
        done = np.zeros(self.N, dtype=bool)
        for a, b in report.good:
            done[a:b] = True
        return done

    def _check_plan(self, header: dict) -> None:
        if header.get("plan") == self.plan:
            return
        if header.get("plan_set") == self.plan_set:
            raise SweepError(
                f"{self.path} holds the runs of this sweep numbered differently (its axes in "
                f"the order {', '.join(header.get('axes', []))}; this sweep: "
                f"{', '.join(a.name for a in self.spec.axes)}): --resume needs the same run "
                "plan; give the axes in the stored order, or choose another output folder"
            )
        raise SweepError(
            f"{self.path} holds another sweep (plan {str(header.get('plan'))[:16]}, this one "
            f"{self.plan[:16]}): --resume continues the same sweep only; choose another "
            "output folder"
        )

    def _dataset(self, extra: dict[str, tuple] | None = None):
        ds = self._template({**self._fixed_vars(), **(extra or {})})
        ds = ds.assign_coords(self._coords())
        ds.attrs.update(
            {
                "title": f"formation-blocks sweep {self.spec.name}",
                "description": self.spec.description,
                "sweep": json.dumps(self.spec.as_dict(), default=str),
                "fingerprint": self.fingerprint,
                "chunk_size": self.chunk,
                "axes": json.dumps([a.name for a in self.spec.axes]),
                "random_axes": json.dumps([a.name for a in self.spec.random]),
                "store_format": _STORE_FORMAT,
            }
        )
        for name in self.values:
            ds[name].attrs["axis"] = "sweep axis" if name not in ("sample", "replicate") else ""
        return ds

    @staticmethod
    def _array_specs(names: dict[str, tuple]) -> dict[str, list]:
        return {
            k: [list(dims), "object" if dtype is object else np.dtype(dtype).name, fill]
            for k, (dims, dtype, fill) in names.items()
        }

    def _build(self, extra: dict[str, tuple] | None = None) -> tuple[Path, Path]:
        """A whole new store in a temporary folder beside ``path``: (folder, store)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        folder = Path(
            tempfile.mkdtemp(
                prefix=f".{self.path.name}{manifest.CREATING}{os.getpid()}-", dir=self.path.parent
            )
        )
        try:
            target = folder / self.path.name
            ds = self._dataset(extra)
            ds.to_zarr(target, mode="w-", compute=False, encoding=self._encoding(ds),
                       zarr_format=2)  # fmt: skip
            self.known = set(ds.data_vars)
            header = {
                "kind": "store",
                "format": manifest.FORMAT,
                "plan": self.plan,
                "plan_set": self.plan_set,
                "axes": [a.name for a in self.spec.axes],
                "runs": self.N,
                "chunk_size": self.chunk,
                "sweep": json.dumps(  # text: the manifest's records sort their keys
                    {
                        **self.spec.as_dict(),
                        "name": self.spec.name,
                        "description": self.spec.description,
                    },
                    default=str,
                ),  # fmt: skip
                "arrays": self._array_specs({**self._fixed_vars(), **(extra or {})}),
                "files": manifest.static_files(target, self.known),
            }
            manifest.append(target, header)
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        return folder, target

    def _create(self) -> None:
        folder, target = self._build()
        try:
            _publish(target, self.path)
        except OSError as err:
            raise SweepError(
                f"{self.path} could not be put in place ({err.strerror}): another sweep may be "
                "writing into this folder; choose another output folder"
            ) from None
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def _rebuild(self, report: manifest.StoreReport) -> None:
        """Replace a damaged store by a new one holding its runs that still check."""
        self.chunk = int(report.header["chunk_size"])
        fixed = self._fixed_vars()
        extra = {}
        for name, (dims, dtype, fill) in report.arrays.items():
            if name not in fixed:
                extra[name] = (tuple(dims), object if dtype == "object" else np.dtype(dtype), fill)
        folder, target = self._build(extra)
        try:
            for (a, b), files in sorted(report.good.items()):
                for rel, want in files.items():
                    if want is None:
                        (target / rel).unlink(missing_ok=True)
                        continue
                    data = (self.path / rel).read_bytes()
                    if manifest.digest(data) != want:  # changed since it was checked
                        break
                    (target / rel).parent.mkdir(parents=True, exist_ok=True)
                    (target / rel).write_bytes(data)
                else:
                    manifest.append(target, {"kind": "chunk", "runs": [a, b], "files": files})
            manifest.exchange(target, self.path)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        self._group = None

    def _add(self, names: dict[str, tuple]) -> None:
        new = {k: v for k, v in names.items() if k not in self.known}
        if not new:
            return
        import zarr

        ds = self._template(new)
        ds.attrs.update(zarr.open_group(self.path, mode="r").attrs.asdict())  # kept, not wiped
        with warnings.catch_warnings():  # consolidation walks into manifest/, past the journal
            warnings.filterwarnings("ignore", message="Object at journal.jsonl is not recognized")
            ds.to_zarr(self.path, mode="a", compute=False, encoding=self._encoding(ds))
        self.known |= set(new)
        self._group = None
        manifest.append(
            self.path,
            {
                "kind": "metadata",
                "arrays": self._array_specs(new),
                "files": manifest.static_files(self.path, self.known),
            },
        )

    def _arrays(self) -> dict:
        """The store's zarr arrays by name, opened once (metadata is read from disk per open)."""
        import zarr

        if getattr(self, "_group", None) is None:
            group = zarr.open_group(self.path, mode="r+")
            self._group = {name: arr for name, arr in group.arrays() if name in self.known}
        return self._group

    def write(self, result: dict) -> None:
        """One finished chunk: its data, its done flags, then its manifest record.

        The chunk covers whole zarr chunks, so every write replaces whole
        chunk files (atomically, one file each) and never mixes two tasks. Only
        the manifest record, appended last with the files' checksums, makes the
        chunk's runs count as stored.
        """
        start, stop = result["start"], result["stop"]
        count = stop - start
        new = {}
        for k in result["scalars"]:
            new[k] = (("run",), np.int64 if k in INT_METRICS else np.float64, np.nan)
        for k in result["per_vehicle"]:
            new[k] = (("run", "vehicle"), np.float64, np.nan)
        self._add(new)
        data = {k: result[k] for k in ("status", "error", "scenario", "final_lag")}
        data["position_error"] = result["position_error"]
        data["reference_lag"] = result["reference_lag"]
        group = self._arrays()
        for k in sorted(self.known - set(data) - {"done"}):
            values = result["scalars"].get(k)
            if values is None:
                values = result["per_vehicle"].get(k)
            if values is None:  # a metric this chunk's runs did not report (all failed)
                values = np.full((count,) + group[k].shape[1:], np.nan)
            if k in INT_METRICS:
                values = np.where(np.isfinite(values), values, -1).astype(np.int64)
            data[k] = values
        _write_all([(group[k], values) for k, values in data.items()], start, stop)
        group["done"][start:stop] = np.ones(count, dtype=bool)
        index = start // self.chunk
        files = {}
        for k in sorted(self.known):
            rel = f"{k}/" + ".".join([str(index)] + ["0"] * (group[k].ndim - 1))
            files[rel] = manifest.file_digest(self.path / rel)
        manifest.append(self.path, {"kind": "chunk", "runs": [start, stop], "files": files})


def _publish(built: Path, path: Path) -> None:
    """Move a store built whole in a temporary folder into place (fails if one is there)."""
    os.rename(built, path)


def check_store(out: str | os.PathLike) -> manifest.StoreReport:
    """Check ``out/results.zarr`` against its manifest.

    Parameters
    ----------
    out : path
        The sweep's output folder.

    Returns
    -------
    formation_blocks.sweeps.manifest.StoreReport
        ``runs_stored`` (runs whose every chunk file checks), ``damaged`` chunks, and
        ``problem``: damage to the schema or metadata (None when there is none).
    """
    return manifest.inspect(Path(out).expanduser() / STORE_NAME)


def _spec_of_store(path: Path) -> SweepSpec:
    """The sweep recorded in a store's manifest."""
    report = manifest.inspect(path)
    if report.header is None:
        what = "no store" if not path.exists() else report.problem
        raise SweepError(
            f"{path}: {what}, so it cannot be repaired from itself: give the sweep file, or "
            "run the sweep into another folder"
        )
    data = json.loads(report.header["sweep"])
    base_name = data.pop("base_name")
    if set(data.get("random", {})) <= {"samples", "seed"}:  # no random axis
        data.pop("random", None)
    if data.get("chunk_size") is None:
        data.pop("chunk_size", None)
    return replace(load_sweep(data), base_name=base_name)


def _write_all(arrays: list, start: int, stop: int) -> None:
    """``array[start:stop] = values`` for every array, concurrently in zarr's event loop.

    One round trip to zarr's I/O thread for the whole chunk instead of one per
    array (about 20): the driver's share of a sweep's wall time.
    """
    import asyncio

    from zarr.core.sync import sync

    async def put():
        await asyncio.gather(
            *(arr.async_array.setitem(slice(start, stop), values) for arr, values in arrays)
        )

    sync(put())
