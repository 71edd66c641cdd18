"""Parameter sweeps: many formation runs from one sweep file, on Dask, into one zarr store.

A sweep file (TOML) names a base scenario and the axes to vary::

    base = "thesis"              # a shipped scenario name or a scenario file
    replicates = 1
    [grid]                       # full factorial over dotted scenario keys
    "correction.enabled" = [true, false]
    "formation.n" = [6, 12]
    [random]                     # plus seeded random draws, combined with the grid
    samples = 20
    seed = 1
    "gains.k1x" = { uniform = [0.2, 0.4] }
    "correction.kp" = { loguniform = [30.0, 300.0] }
    "graph.seed" = { integers = [0, 1000] }

:func:`sweep` runs it (``formation-blocks sweep`` from the command line) and
returns the result dataset, also written to ``DIR/results.zarr``.

Top-level keys
    ``base``        shipped scenario name or path (relative to the sweep file),
                    or a table of scenario tables; default ``"thesis"``.
    ``replicates``  integer >= 1, default 1: each condition is run this many
                    times (coordinate ``replicate``). The engine is
                    deterministic, so replicates agree exactly unless a
                    scenario draws random numbers of its own.
    ``trace_step``  float > 0 [s], default 0.1: spacing of the thinned traces.
    ``chunk_size``  integer >= 1: runs per Dask task (and per zarr chunk; the
                    runs of a chunk that share a structure run as one batch);
                    default a sixteenth of the runs, at most 50 and at most
                    300 vehicles (runs times the largest formation).
    ``name``, ``description``  strings for the summary.
``[fixed]``    dotted keys set in every run (``"links.mode" = "networked"``).
``[grid]``     dotted key = array of values; every combination is run.
``[random]``   ``samples`` (integer >= 1) draws, ``seed`` (integer >= 0,
               default 0), and dotted key = one of ``{ uniform = [lo, hi] }``,
               ``{ loguniform = [lo, hi] }`` (lo > 0), ``{ integers = [lo, hi] }``
               (both ends included), ``{ choice = [a, b, ...] }``. Each key
               draws from its own stream (seeded by ``seed`` and the key), so
               adding an axis does not change the other axes' draws. The same
               draws are used at every grid point, so runs that differ only in
               a grid axis (e.g. ``correction.enabled``) are paired.

Keys are the dotted keys of a scenario file (``docs/scenarios.md``):
``table.key``. Two sweep-only forms:

``trajectory.scale``
    multiplies every acceleration of the base trajectory (preset or segments)
    by the value: 0.5 is the thesis manoeuvre at half the accelerations.
``"key1,key2"``
    linked keys: one axis that sets several keys to the same value, e.g.
    ``"vehicle.theta_max,vehicle.phi_max" = [0.05, 0.1]`` for the tilt limit.

Named cases: a grid axis given as a table instead of an array. Each case is
a table of dotted keys (and ``faults``, an array of ``[[faults]]`` tables that
replaces the base's) set together; the coordinate holds the case names::

    [grid.fault]
    "none" = {}
    "edge 1-2 down 4-8 s" = { faults = [{ kind = "link", edge = [1, 2], start = 4.0, end = 8.0 }] }
    "vehicle 6 hovers at 6 s" = { faults = [{ kind = "vehicle", vehicle = 6, time = 6.0 }] }

This is how faults (array tables) and several keys that only make sense
together (a graph kind and its seed) become one axis. A value that is itself a
table (``"links.delay" = [{ uniform = [0, 2] }, { uniform = [0, 4] }]``) is
stored in the coordinate as its TOML inline text (``{ uniform = [0, 2] }``);
every run's full scenario is in the store as well.

When an axis selects another choice (``formation.shape = "circle"``), keys
of the base scenario that belong only to the old choice (``formation.s_min``)
are dropped for that run; keys the sweep itself sets are never dropped.

An axis that cannot change the result is refused with the reason, for
example ``graph.*`` with ideal links (the consensus (4.4) is then solved
exactly: every graph gives the same run), correction QP settings when the
correction is off in every run, ``run.name``, or two values of one axis that
give the same scenario.

Runs are numbered ``run = 0 .. N-1`` with the grid outermost (in file order,
last key fastest), then the random sample, then the replicate.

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

import copy
import functools
import hashlib
import itertools
import json
import math
import os
import shutil
import sys
import tempfile
import time
import tomllib
import warnings
import zlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from formation_blocks.run import _json, execute
from formation_blocks.sweeps import manifest
from formation_blocks.sweeps.addresses import SchedulerAddressError, check_scheduler_address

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

STORE_NAME = "results.zarr"
DOFS = ("x", "y", "z", "alpha", "beta", "gamma")
"""Degrees of freedom of xi (the dimension ``dof`` of the store)."""

MAX_RUNS = 1_000_000
"""A sweep has at most this many runs (its run plan is listed in memory)."""
MAX_TRACE_POINTS = 100_000
"""A run's thinned traces have at most this many instants (duration / trace_step)."""
SMALL_SWEEP = 40
"""Sweeps of at most this many runs (and no scheduler) run in this process."""
MAX_CHUNK = 50
MAX_CHUNK_VEHICLES = 300
CHUNKS = 16
"""A sweep is cut into about this many chunks (Dask tasks, batches, zarr chunks), each
of at most :data:`MAX_CHUNK` runs and :data:`MAX_CHUNK_VEHICLES` vehicles (runs times
the sweep's largest formation: 50 runs of the thesis's 6, 10 of 30): larger batches
share more and write the store less often (a chunk's write costs about the same
whatever its size, ~20 arrays of 1-2 ms), smaller ones lose less to an interruption
and hold less memory (a batch's result: about 125 MB at the limit)."""
DISTRIBUTIONS = ("uniform", "loguniform", "integers", "choice")
TOP_KEYS = (
    "base",
    "replicates",
    "trace_step",
    "chunk_size",
    "name",
    "description",
    "fixed",
    "grid",
    "random",
)
SCALE_KEY = "trajectory.scale"
_INERT_RUN_KEYS = ("run.name", "run.description")
_QP_ONLY = ("solver", "h1", "h2", "h3", "h4", "h5", "h6", "slack_weight")
_STORE_FORMAT = manifest.FORMAT


class SweepError(ValueError):
    """A sweep that cannot be run; the message names the sweep key and the problem."""


class UnauthenticatedSchedulerWarning(UserWarning):
    """The sweep connects to a Dask scheduler on another machine without TLS."""


# --------------------------------------------------------------------------- spec


@dataclass(frozen=True)
class Axis:
    """One swept key (or group of linked keys).

    Attributes
    ----------
    name : str
        The key as written (``"gains.k1x"``, ``"vehicle.theta_max,vehicle.phi_max"``);
        the coordinate name in the store.
    keys : tuple of str
        The dotted scenario keys it sets.
    kind : str
        ``"grid"`` or a distribution of :data:`DISTRIBUTIONS`.
    values : tuple
        Grid values, or the choices; for uniform/loguniform/integers ``(lo, hi)``;
        the case names of a named-case axis.
    cases : tuple
        A named-case axis (a ``[grid.NAME]`` table): ``(name, overrides)`` per
        case, each a dict of dotted key (or ``faults``) -> value; else empty.
    """

    name: str
    keys: tuple[str, ...]
    kind: str
    values: tuple
    cases: tuple = ()

    @property
    def where(self) -> str:
        table = "grid" if self.kind == "grid" else "random"
        return f'{table}."{self.name}"'

    def draw(self, samples: int, seed: int) -> list:
        """``samples`` values from this axis's own stream (seed, key)."""
        rng = np.random.default_rng([seed, zlib.crc32(self.name.encode())])
        if self.kind == "uniform":
            return [float(v) for v in rng.uniform(*self.values, samples)]
        if self.kind == "loguniform":
            lo, hi = np.log(self.values)
            return [float(v) for v in np.exp(rng.uniform(lo, hi, samples))]
        if self.kind == "integers":
            lo, hi = self.values
            return [int(v) for v in rng.integers(lo, hi + 1, samples)]
        picks = rng.integers(0, len(self.values), samples)
        return [self.values[int(k)] for k in picks]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see the module docstring); build it with :func:`load_sweep`.

    Attributes
    ----------
    base : dict
        The base scenario's tables, as read from its file.
    base_name : str
    replicates, samples, seed : int
    grid, random : tuple of Axis
    fixed : dict
        Dotted key -> value set in every run.
    trace_step : float
    chunk_size : int or None
    name, description : str
    source : str or None
    """

    base: dict
    base_name: str = "thesis"
    replicates: int = 1
    grid: tuple[Axis, ...] = ()
    random: tuple[Axis, ...] = ()
    samples: int = 1
    seed: int = 0
    fixed: dict = field(default_factory=dict)
    trace_step: float = 0.1
    chunk_size: int | None = None
    name: str = "sweep"
    description: str = ""
    source: str | None = None

    # ------------------------------------------------------------------ shape
    @property
    def axes(self) -> tuple[Axis, ...]:
        return self.grid + self.random

    @property
    def grid_points(self) -> int:
        return math.prod(len(a.values) for a in self.grid)

    def __len__(self) -> int:
        return self.grid_points * self.samples * self.replicates

    def draws(self) -> dict[str, list]:
        """The random axes' values, one list of ``samples`` per axis."""
        return {a.name: a.draw(self.samples, self.seed) for a in self.random}

    def axis_values(self) -> dict[str, list]:
        """Every axis's value for every run (plus ``replicate`` and ``sample``), in run order."""
        draws = self.draws()
        out: dict[str, list] = {a.name: [] for a in self.axes}
        out["sample"], out["replicate"] = [], []
        for point in itertools.product(*(a.values for a in self.grid)):
            for s in range(self.samples):
                for r in range(self.replicates):
                    for axis, value in zip(self.grid, point):
                        out[axis.name].append(value)
                    for axis in self.random:
                        out[axis.name].append(draws[axis.name][s])
                    out["sample"].append(s)
                    out["replicate"].append(r)
        return out

    def overrides(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Dotted key -> value for one run, from its axis values (fixed keys included)."""
        out = dict(self.fixed)
        for axis in self.axes:
            if axis.cases:  # a named case sets its own keys
                out.update(copy.deepcopy(dict(axis.cases)[values[axis.name]]))
                continue
            for key in axis.keys:
                out[key] = values[axis.name]
        return out

    def run_plan(self) -> list[str]:
        """Every run's scenario overrides (JSON text), in run order: what run ``i`` is."""
        values = self.axis_values()
        names = [a.name for a in self.axes]
        return [
            json.dumps(self.overrides({n: values[n][i] for n in names}), sort_keys=True,
                       default=str)
            for i in range(len(self))
        ]  # fmt: skip

    def plan_hashes(self) -> tuple[str, str]:
        """Hashes of the run plan in run order (the axis order included) and as a set.

        Two sweeps with the first equal number the same runs the same way; with only
        the second equal they hold the same runs numbered differently (axes reordered).
        """
        runs = self.run_plan()
        common = json.dumps(
            {"base": self.base, "trace_step": self.trace_step,
             "axes": [a.name for a in self.axes]}, sort_keys=True, default=str
        )  # fmt: skip
        ordered = hashlib.sha256((common + "\n" + "\n".join(runs)).encode()).hexdigest()
        common_set = json.dumps({"base": self.base, "trace_step": self.trace_step},
                                sort_keys=True, default=str)  # fmt: skip
        as_set = hashlib.sha256((common_set + "\n" + "\n".join(sorted(runs))).encode())
        return ordered, as_set.hexdigest()

    def fingerprint(self) -> str:
        """A hash of everything that decides the runs and the store layout."""
        text = json.dumps(self.as_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def as_dict(self) -> dict:
        """The sweep as plain data (stored in the dataset's attributes)."""

        def axis(a: Axis):
            if a.cases:
                return dict(a.cases)
            return list(a.values) if a.kind == "grid" else {a.kind: list(a.values)}

        return {
            "base": self.base,
            "base_name": self.base_name,
            "replicates": self.replicates,
            "trace_step": self.trace_step,
            "chunk_size": self.chunk_size,
            "fixed": self.fixed,
            "grid": {a.name: axis(a) for a in self.grid},
            "random": {
                "samples": self.samples,
                "seed": self.seed,
                **{a.name: axis(a) for a in self.random},
            },
        }


def _fail(source: str | None, where: str, problem: str) -> SweepError:
    return SweepError(": ".join(p for p in (source, where, problem) if p))


def _integer(value, where: str, source, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise _fail(source, where, f"expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _keys_of(name: str, where: str, source) -> tuple[str, ...]:
    keys = tuple(k.strip() for k in name.split(","))
    for key in keys:
        table, _, rest = key.partition(".")
        if not table or not rest:
            raise _fail(
                source,
                where,
                f'"{key}" is not a dotted scenario key; write "table.key", e.g. "gains.k1x"',
            )
    if len(set(keys)) != len(keys):
        raise _fail(source, where, "a key is repeated in the linked keys")
    return keys


def _read_base(base, source_dir: Path | None, source) -> tuple[dict, str]:
    from formation_blocks.scenario.model import ScenarioError, scenario_path

    if isinstance(base, Mapping):
        return copy.deepcopy(dict(base)), "inline"
    if not isinstance(base, str | os.PathLike):
        raise _fail(source, "base", f"expected a scenario name or file, got {base!r}")
    candidate = Path(base)
    if source_dir is not None and not candidate.is_absolute():
        near = source_dir / candidate
        if near.is_file():
            candidate = near
    try:
        path = scenario_path(candidate if candidate.is_file() else base)
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except ScenarioError as err:
        raise _fail(source, "base", str(err)) from None
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise _fail(source, "base", f"cannot read {base!r}: {err}") from None
    return data, str(base)


def _case_axis(name, spec: Mapping, where: str, source) -> Axis:
    """A named-case axis: ``[grid.NAME]`` with one table of scenario keys per case."""
    if not spec:
        raise _fail(source, where, "a table of named cases needs at least one case")
    cases, keys = [], []
    for case, table in spec.items():
        at = f'{where}."{case}"'
        if not isinstance(table, Mapping):
            raise _fail(source, at, "expected a table of scenario keys (dotted keys, or faults = "
                        f"[...]) for the case, got {table!r}")  # fmt: skip
        overrides = {}
        for key, value in table.items():
            if key == "faults":  # the case's [[faults]] tables, replacing the base's
                if not isinstance(value, list | tuple):
                    raise _fail(
                        source, f"{at}.faults", f"expected an array of tables, got {value!r}"
                    )
                overrides["faults"] = [dict(f) if isinstance(f, Mapping) else f for f in value]
                continue
            for k in _keys_of(key, f'{at}."{key}"', source):
                overrides[k] = value
        cases.append((str(case), overrides))
        keys += [k for k in overrides if k not in keys]
    return Axis(name, tuple(keys), "grid", tuple(c for c, _ in cases), tuple(cases))


def _parse_axis(name, spec, kind_table: str, source) -> Axis:
    where = f'{kind_table}."{name}"'
    if kind_table == "grid" and isinstance(spec, Mapping):
        return _case_axis(name, spec, where, source)
    keys = _keys_of(name, where, source)
    if kind_table == "grid":
        if isinstance(spec, str) or not isinstance(spec, list | tuple) or not spec:
            raise _fail(source, where, f"expected a non-empty array of values, got {spec!r}")
        return Axis(name, keys, "grid", tuple(spec))
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise _fail(
            source,
            where,
            "expected one distribution, e.g. { uniform = [0.2, 0.4] }; choose one of "
            + ", ".join(DISTRIBUTIONS),
        )
    ((kind, values),) = spec.items()
    if kind not in DISTRIBUTIONS:
        raise _fail(
            source,
            where,
            f'unknown distribution "{kind}"; choose one of ' + ", ".join(DISTRIBUTIONS),
        )
    if isinstance(values, str) or not isinstance(values, list | tuple) or not values:
        raise _fail(source, where, f"{kind}: expected an array, got {values!r}")
    if kind == "choice":
        return Axis(name, keys, kind, tuple(values))
    if len(values) != 2:
        raise _fail(source, where, f"{kind}: expected [low, high], got {list(values)!r}")
    if kind == "integers":
        lo, hi = (_integer(v, where, source, minimum=-(2**62)) for v in values)
    else:
        if any(isinstance(v, bool) or not isinstance(v, int | float) for v in values):
            raise _fail(source, where, f"{kind}: bounds must be numbers, got {list(values)!r}")
        lo, hi = (float(v) for v in values)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise _fail(source, where, f"{kind}: bounds must be finite")
    if not lo < hi:
        raise _fail(source, where, f"{kind}: low must be below high, got [{lo}, {hi}]")
    if kind == "loguniform" and lo <= 0:
        raise _fail(source, where, f"loguniform: low must be positive, got {lo}")
    return Axis(name, keys, kind, (lo, hi))


def load_sweep(sweep: str | os.PathLike | Mapping | SweepSpec) -> SweepSpec:
    """A sweep from a TOML file, a dict in the same form, or a :class:`SweepSpec`.

    Every axis is checked against the scenario schema and for whether it can
    change the result (see the module docstring).

    Parameters
    ----------
    sweep : str, os.PathLike, mapping or SweepSpec
        A sweep TOML file, the same as a dict, or a spec (returned as it is).

    Returns
    -------
    SweepSpec

    Raises
    ------
    SweepError
        Naming the sweep key and the problem.

    Examples
    --------
    >>> spec = load_sweep({"grid": {"correction.enabled": [True, False]}})
    >>> len(spec), spec.grid[0].name
    (2, 'correction.enabled')
    >>> load_sweep({"grid": {"graph.seed": [1, 2]}, "fixed": {"graph.kind": "erdos_renyi"}})
    Traceback (most recent call last):
    ...
    formation_blocks.sweeps.runner.SweepError: grid."graph.seed": cannot change the result: ...
    """
    if isinstance(sweep, SweepSpec):
        return sweep
    source, source_dir = None, None
    if isinstance(sweep, Mapping):
        data = dict(sweep)
    else:
        path = Path(sweep).expanduser()
        source, source_dir = str(sweep), path.parent
        if not path.is_file():
            raise SweepError(f"{sweep}: no such sweep file")
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as err:
            raise SweepError(f"{sweep}: not valid TOML: {err}") from None
        except UnicodeDecodeError as err:
            raise SweepError(
                f"{sweep}: not UTF-8 text (byte {err.start}): a sweep file is TOML, saved as UTF-8"
            ) from None
        except OSError as err:
            raise SweepError(f"{sweep}: cannot read the sweep file ({err.strerror})") from None
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise _fail(source, unknown[0], "unknown sweep key; known keys: " + ", ".join(TOP_KEYS))
    base, base_name = _read_base(data.get("base", "thesis"), source_dir, source)
    replicates = _integer(data.get("replicates", 1), "replicates", source, 1)
    trace_step = data.get("trace_step", 0.1)
    if (
        isinstance(trace_step, bool)
        or not isinstance(trace_step, int | float)
        or not math.isfinite(trace_step)
        or trace_step <= 0
    ):
        raise _fail(
            source, "trace_step", f"expected a positive finite time in s, got {trace_step!r}"
        )
    chunk = data.get("chunk_size")
    chunk = None if chunk is None else _integer(chunk, "chunk_size", source, 1)
    for table in ("fixed", "grid", "random"):
        if not isinstance(data.get(table, {}), Mapping):
            raise _fail(source, table, "expected a table")
    fixed = dict(data.get("fixed", {}))
    for key in fixed:
        _keys_of(key, f'fixed."{key}"', source)
    grid = tuple(_parse_axis(k, v, "grid", source) for k, v in data.get("grid", {}).items())
    random_table = dict(data.get("random", {}))
    samples = random_table.pop("samples", None)
    seed = _integer(random_table.pop("seed", 0), "random.seed", source, 0)
    random = tuple(_parse_axis(k, v, "random", source) for k, v in random_table.items())
    if random and samples is None:
        raise _fail(source, "random.samples", "required with random axes: how many draws")
    if samples is not None and not random:
        raise _fail(source, "random.samples", "given without any random axis")
    samples = 1 if samples is None else _integer(samples, "random.samples", source, 1)
    names = [a.name for a in grid + random]
    keys = [k for a in grid + random for k in a.keys]
    for key in keys:
        if keys.count(key) > 1:
            raise _fail(source, key, "is swept by more than one axis")
        if key in fixed:
            raise _fail(source, f'fixed."{key}"', "is also an axis; give it in one place")
    for name in ("sample", "replicate", "run"):
        if name in names:
            raise _fail(source, name, "is a reserved coordinate name")
    factors = {"grid": math.prod(len(a.values) for a in grid), "random.samples": samples,
               "replicates": replicates}  # fmt: skip
    if math.prod(factors.values()) > MAX_RUNS:
        key = max(factors, key=factors.get)
        product = " x ".join(f"{v} ({k})" for k, v in factors.items())
        raise _fail(
            source, key,
            f"the sweep has {math.prod(factors.values()):.3g} runs ({product}), more than "
            f"{MAX_RUNS:,}: split it into several sweeps, or use fewer values",
        )  # fmt: skip
    spec = SweepSpec(
        base=base,
        base_name=base_name,
        replicates=replicates,
        grid=grid,
        random=random,
        samples=samples,
        seed=seed,
        fixed=fixed,
        trace_step=float(trace_step),
        chunk_size=chunk,
        name=str(data.get("name", Path(source).stem if source else "sweep")),
        description=str(data.get("description", "")),
        source=source,
    )
    _validate(spec)
    return spec


# --------------------------------------------------------------------------- scenarios


@functools.lru_cache(maxsize=16)
def _trajectory_of(table_json: str):
    """The trajectory object of a ``[trajectory]`` table (JSON text), built once."""
    from formation_blocks.scenario.model import Scenario

    return Scenario.from_dict({"trajectory": json.loads(table_json)}).reference_trajectory


def _scaled_trajectory(tables: dict, factor: float) -> dict:
    """``[trajectory]`` with every acceleration of the base trajectory times ``factor``."""
    from formation_blocks.blocks.trajectory import COMPONENTS

    segments = _trajectory_of(json.dumps(tables.get("trajectory", {}), sort_keys=True)).segments
    return {
        "segments": [
            {
                "component": COMPONENTS[s.component],
                "start": float(s.t_start),
                "end": float(s.t_end),
                "value": float(s.value) * float(factor),
            }
            for s in segments
        ]
    }


def scenario_tables(base: Mapping, overrides: Mapping[str, Any]) -> dict:
    """The base scenario's tables with dotted-key ``overrides`` applied (before validation)."""
    data = copy.deepcopy(dict(base))
    scale = None
    for key, value in overrides.items():
        if key == SCALE_KEY:
            scale = value
            continue
        if key == "faults":  # a named case's [[faults]] (named-case axes)
            data["faults"] = copy.deepcopy(list(value))
            continue
        table, _, rest = key.partition(".")
        target = data.setdefault(table, {})
        if not isinstance(target, dict):
            raise SweepError(f"{key}: [{table}] is not a table in the base scenario")
        head, _, name = rest.partition(".")
        if head.isdigit() and name:  # vehicle.3.m: the m of table [vehicle.3]
            target = target.setdefault(head, {})
            rest = name
        target[rest] = value
    if scale is not None:
        data["trajectory"] = _scaled_trajectory(data, scale)
    return data


def build_scenario(base: Mapping, overrides: Mapping[str, Any]):
    """The validated :class:`~formation_blocks.scenario.model.Scenario` of one run.

    Keys of ``base`` that belong only to a choice an override replaced are
    dropped (a line's ``formation.s_min`` when ``formation.shape`` is swept).
    """
    from formation_blocks.scenario.model import Scenario, ScenarioError

    data = scenario_tables(base, overrides)
    protected = set(overrides)
    for _ in range(16):
        try:
            return Scenario.from_dict(data)
        except ScenarioError as err:
            key = err.key or ""
            table, _, rest = key.partition(".")
            if (
                "only used with" in err.problem
                and key not in protected
                and isinstance(data.get(table), dict)
                and rest in data[table]
            ):
                del data[table][rest]
                continue
            raise
    raise SweepError("could not resolve the scenario's conflicting keys")  # pragma: no cover


def _comparable(scenario) -> dict:
    tables = scenario.to_dict()
    tables["run"].pop("name", None)
    tables["run"].pop("description", None)
    return tables


def _structural(key: str) -> bool:
    return key.split(".")[0] in ("formation", "graph", "links", "run", "faults")


def _validate(spec: SweepSpec) -> None:
    """Check every axis against the scenario schema and for whether it can matter."""
    from formation_blocks.scenario.model import ScenarioError

    source = spec.source
    draws = spec.draws()
    first = {a.name: draws[a.name][0] for a in spec.random}

    def build(overrides, where):
        try:
            return build_scenario(spec.base, overrides)
        except ScenarioError as err:
            raise _fail(source, where, str(err)) from None
        except (ValueError, TypeError) as err:
            raise _fail(source, where, str(err)) from None

    def typical():
        values = {a.name: a.values[0] for a in spec.grid}
        values.update(first)
        return values

    # 1. Each value of each axis, the other axes at their first value.
    for axis in spec.axes:
        candidates = list(axis.values)
        if axis.kind == "integers":
            candidates = [axis.values[0], axis.values[1]]
        seen: dict[str, Any] = {}
        for value in candidates:
            values = typical()
            values[axis.name] = value
            scenario = build(spec.overrides(values), f"{axis.where} = {value!r}")
            if axis.kind in ("grid", "choice") and not set(axis.keys) & set(_INERT_RUN_KEYS):
                text = json.dumps(_comparable(scenario), sort_keys=True, default=str)
                if text in seen:
                    raise _fail(
                        source,
                        axis.where,
                        f"cannot change the result: the values {seen[text]!r} and {value!r} "
                        "give the same scenario",
                    )
                seen[text] = value
    # 2. Grid combinations with the first random draw: every combination of the
    #    axes that choose a structure (formation, graph, links, run), the others at
    #    their first value (other combinations fail, if at all, as recorded runs).
    structural = [a for a in spec.grid if any(_structural(k) for k in a.keys)]
    for point in itertools.islice(itertools.product(*(a.values for a in structural)), 512):
        values = typical()
        values.update({a.name: v for a, v in zip(structural, point)})
        where = ", ".join(f"{a.name} = {v!r}" for a, v in zip(structural, point)) or "base"
        build(spec.overrides(values), f"the run with {where}")
    # 3. Axes that are valid but cannot matter.
    deciding = [a for a in spec.grid if set(a.keys) & {"links.mode", "correction.enabled"}]
    link_modes, enabled = set(), set()
    for point in itertools.product(*(a.values for a in deciding)):
        values = typical()
        values.update({a.name: v for a, v in zip(deciding, point)})
        scenario = build(spec.overrides(values), "base")
        link_modes.add(scenario.links.mode)
        enabled.add(scenario.correction.enabled)
    for axis in spec.random:  # a random choice of the mode or the switch
        if "links.mode" in axis.keys:
            link_modes |= set(axis.values)
        if "correction.enabled" in axis.keys:
            enabled |= {bool(v) for v in axis.values}
    for axis in spec.axes:
        for key in axis.keys:
            table, _, rest = key.partition(".")
            if key in _INERT_RUN_KEYS:
                raise _fail(source, axis.where, f"cannot change the result: {key} is only a label")
            if table == "graph" and link_modes == {"ideal"}:
                raise _fail(
                    source,
                    axis.where,
                    'cannot change the result: with ideal links (links.mode = "ideal", '
                    "ERRATA C4) the consensus (4.4) is solved exactly and the maximum "
                    "distance converges at once, so every graph gives the same run (50 "
                    "random trees: J_total 79.6456 each). Sweep the graph with links.mode = "
                    '"networked" (in [fixed] or as an axis), or remove the axis',
                )
            if table == "correction" and rest in _QP_ONLY and enabled == {False}:
                raise _fail(
                    source,
                    axis.where,
                    f"cannot change the result: correction.{rest} is a setting of the "
                    "correction QP, and the correction is off (correction.enabled = false) "
                    "in every run",
                )
            if key == SCALE_KEY:
                scenario = build(spec.overrides(typical()), axis.where)
                if not scenario.reference_trajectory.segments:
                    raise _fail(
                        source,
                        axis.where,
                        "cannot change the result: the base trajectory has no "
                        "accelerations to scale (a hover)",
                    )


# --------------------------------------------------------------------------- TOML text


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, np.generic):
        return _toml_value(value.item())
    raise TypeError(f"cannot write {value!r} as TOML")


def scenario_toml(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """Scenario tables (``Scenario.to_dict()``) as TOML text that loads back to the same."""
    lines = []
    for table, entries in tables.items():
        for entry in entries if isinstance(entries, list) else [entries]:  # [[faults]]
            lines.append(f"[[{table}]]" if isinstance(entries, list) else f"[{table}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in entry.items()]
            lines.append("")
    return "\n".join(lines)


# --------------------------------------------------------------------------- running


def _metric_arrays(metrics: dict, n: int) -> tuple[dict, dict]:
    scalars, per_vehicle = {}, {}
    for key, value in metrics.items():
        if key == "status":
            continue
        if isinstance(value, bool | np.bool_):
            scalars[key] = float(value)
        elif isinstance(value, int | float | np.integer | np.floating):
            scalars[key] = value
        elif isinstance(value, list | tuple | np.ndarray):
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):  # records, not numbers (a run's fault events)
                continue
            if arr.shape == (n,):
                per_vehicle[key] = arr
    return scalars, per_vehicle


def _prepare(base, overrides) -> dict:
    """Build and validate one run's scenario; a run that cannot be built is recorded.

    A run of a ``trajectory.scale`` axis also keeps the trajectory it scales
    and the factor (``_scaled_from``), so that its run plan can make the
    factor a parameter column.
    """
    out: dict[str, Any] = {"error": "", "scalars": {}, "per_vehicle": {}}
    try:
        scenario = build_scenario(base, overrides)
        out["scenario"] = scenario_toml(scenario.to_dict())
        if SCALE_KEY in overrides:
            unscaled = scenario_tables(base, {k: v for k, v in overrides.items()
                                              if k != SCALE_KEY})  # fmt: skip
            table = json.dumps(unscaled.get("trajectory", {}), sort_keys=True)
            out["_scaled_from"] = (_trajectory_of(table), float(overrides[SCALE_KEY]))
    except Exception as err:  # noqa: BLE001 - a run that cannot be built is recorded
        out.update(status="failed", error=f"{type(err).__name__}: {err}", scenario="")
        return out
    out["_scenario"] = scenario
    return out


def _record(out: dict, response, metrics: dict, n: int, trace_times, nveh: int) -> None:
    """A finished run's metrics and thinned traces into ``out`` (one run of a chunk)."""
    from formation_blocks.metrics import position_errors, signal

    out["status"] = metrics["status"]
    out["scalars"], out["per_vehicle"] = _metric_arrays(metrics, n)
    time_ = np.asarray(response.time)
    lag = signal(response, "xi_r", 6) - signal(response, "xi_c", 6)
    out["final_lag"] = lag[:, -1]
    idx = np.rint(np.asarray(trace_times) / (time_[1] - time_[0])).astype(int)
    ok = idx < time_.size
    pos = np.full((nveh, len(trace_times)), np.nan)
    pos[:n, ok] = position_errors(response).sum(axis=1)[:, idx[ok]]
    lag_t = np.full((6, len(trace_times)), np.nan)
    lag_t[:, ok] = lag[:, idx[ok]]
    out["position_error"], out["reference_lag"] = pos, lag_t


def _record_failure(out: dict, err: BaseException) -> None:
    from formation_blocks.engine.model import RunStatus, SimulationError

    if isinstance(err, SimulationError):
        out.update(status=RunStatus.DIVERGED.value, error=str(err))
    else:
        out.update(status="failed", error=f"{type(err).__name__}: {err}")


# --------------------------------------------------------------------------- batches
#
# A sweep's runs go through the one run path (formation_blocks.run.execute): each
# run is its scenario's RunPlan (Scenario.run_plan), whose structure key leaves
# out the values the model may take as python-control params. Runs of one
# structure share one compiled model, kept by the worker for its next chunks;
# which values really are columns of the batch the run path reads from the model.

BATCH_MODELS = 4
"""Compiled models a worker keeps (least recently used dropped): one per structure."""


class _Models(dict):
    """The worker's compiled models by structure, at most :data:`BATCH_MODELS` of them."""

    def __setitem__(self, key, value) -> None:
        super().__setitem__(key, value)
        while len(self) > BATCH_MODELS:
            del self[next(iter(self))]


_MODELS = _Models()


def run_chunk(task: dict) -> dict:
    """Run one chunk of a sweep (a Dask task): ``task`` -> arrays for the store.

    ``task`` holds ``start``, ``stop``, ``base``, ``overrides`` (one dict per
    run), ``trace_times`` and ``vehicles``. Each run is built and validated
    from its scenario tables; runs that share a structure (their run plans')
    are simulated as one batch of one compiled model (kept by the worker for
    the next chunk), identical runs once; each run is measured as
    :func:`~formation_blocks.run.run_formation` measures it, and a run
    that fails is recorded with its error without stopping the others.
    ``task["batch"] = False`` runs every run alone, on a model of its own.

    Parameters
    ----------
    task : dict
        One chunk, as the sweep's scheduler builds it.

    Returns
    -------
    dict
        Numpy arrays (one row per run), the chunk's CPU seconds and how many
        runs it simulated (``simulated``: identical runs count once).
    """
    cpu0 = time.process_time()
    nveh, times = task["vehicles"], np.asarray(task["trace_times"])
    runs = [_prepare(task["base"], ov) for ov in task["overrides"]]
    live = [r for r in runs if "_scenario" in r]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plans = [r["_scenario"].run_plan(r.get("_scaled_from")) for r in live]
        if not task.get("batch", True):  # every run alone, a model of its own
            plans = [replace(p, params={}, structure=None) for p in plans]
        results = execute(plans, warn=False, models=_MODELS if task.get("batch", True) else None)
    for r, result in zip(live, results, strict=True):
        if isinstance(result, BaseException):
            _record_failure(r, result)
            continue
        try:
            _record(r, result.response, result.metrics, r["_scenario"].n, times, nveh)
        except Exception as err:  # noqa: BLE001 - recorded with its error, not dropped
            _record_failure(r, err)
    simulated = len({(p.structure, _json(p.params)) for p in plans}) if plans else 0
    count = len(runs)
    scal_keys = sorted({k for r in runs for k in r["scalars"]})
    veh_keys = sorted({k for r in runs for k in r["per_vehicle"]})
    out: dict[str, Any] = {
        "start": task["start"],
        "stop": task["stop"],
        "status": np.array([r["status"] for r in runs], dtype=object),
        "error": np.array([r["error"] for r in runs], dtype=object),
        "scenario": np.array([r.get("scenario", "") for r in runs], dtype=object),
        "final_lag": np.full((count, 6), np.nan),
        "position_error": np.full((count, nveh, times.size), np.nan, dtype=np.float32),
        "reference_lag": np.full((count, 6, times.size), np.nan, dtype=np.float32),
        "scalars": {k: np.full(count, np.nan) for k in scal_keys},
        "per_vehicle": {k: np.full((count, nveh), np.nan) for k in veh_keys},
    }
    for i, r in enumerate(runs):
        for k, v in r["scalars"].items():
            out["scalars"][k][i] = v
        for k, v in r["per_vehicle"].items():
            out["per_vehicle"][k][i, : v.size] = v
        if "final_lag" in r:
            out["final_lag"][i] = r["final_lag"]
            out["position_error"][i] = r["position_error"]
            out["reference_lag"][i] = r["reference_lag"]
    out["cpu_seconds"] = time.process_time() - cpu0
    out["simulated"] = simulated
    out["pid"] = os.getpid()
    return out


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
        self.values = spec.axis_values()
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
        self.chunk = spec.chunk_size or max(1, min(limit, math.ceil(self.N / CHUNKS)))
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
        for i in range(self.N):
            values = {a.name: self.values[a.name][i] for a in self.spec.axes}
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
        for i in range(start, stop):
            values = {a.name: self.values[a.name][i] for a in self.spec.axes}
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


def _machine_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_DASK_TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"
"""Dask starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (to hand freed memory
back to the system at once). That also fixes glibc's mmap threshold at 128 KiB, so
every array of a batch is mapped fresh and faulted in page by page: 3.1 times the page
faults and 4 ms more CPU a run (27.8 against 23.6 ms, the thesis sweep's chunks in one
process with and without it). The local cluster's workers keep glibc's own adaptive
thresholds; a batch's arrays are bounded (:data:`MAX_CHUNK_VEHICLES`), and so is what a
worker keeps. Workers started by hand (``--scheduler``) keep their own setting."""


DASK_CONFIG = {
    "distributed.worker.profile.enabled": False,  # a stack sample every 10 ms per worker
    "distributed.admin.tick.interval": "1s",  # the event-loop health check, every 20 ms
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.scheduler.work-stealing": False,  # few chunks in flight, queued centrally
    "distributed.scheduler.active-memory-manager.start": False,  # no replicas to manage
    "distributed.worker.memory.monitor-interval": "1s",  # was 100 ms; results stream out
    _DASK_TRIM: None,  # glibc's own malloc thresholds in the local workers (_DASK_TRIM)
}
"""Dask settings of a sweep's client and local cluster: the defaults' periodic work
cost an idle two-worker cluster 4.7 % of a core in this process and 3.5 % in each
worker (1.1 % and 0.45 % with these), which a long sweep pays in full; and the local
workers start without Dask's malloc setting (:data:`_DASK_TRIM`)."""


def _execute(
    store: _Store,
    todo: list[tuple[int, int]],
    scheduler,
    workers: int | None,
    on_result: Callable[[dict], None],
) -> dict:
    """Run the chunks ``todo`` in this process or on Dask; call ``on_result`` as each ends."""
    runs = sum(b - a for a, b in todo)
    where = scheduler
    if scheduler is not None and not isinstance(scheduler, str):
        where = scheduler.scheduler_address  # a cluster object
    info: dict[str, Any] = {"scheduler": where or "local", "chunks": len(todo)}
    if scheduler is None and (workers == 1 or (workers is None and runs <= SMALL_SWEEP)):
        info["mode"] = "in-process"
        for a, b in todo:
            on_result(run_chunk(store.task(a, b)))
        return info
    import dask
    import distributed  # noqa: F401 - its defaults first: set() restores only what it saw

    with dask.config.set(DASK_CONFIG):  # the workers of a local cluster get it too
        return _execute_dask(store, todo, scheduler, workers, on_result, info)


def _local_cluster(count: int):
    """A ``distributed.LocalCluster`` of ``count`` single-threaded worker processes that only
    this process can reach.

    Its scheduler, nannies and workers listen on 127.0.0.1 over TLS with a key and a
    self-signed certificate made for this cluster alone (``Security.temporary()``: held in
    memory, handed to the workers through the pipe that starts them), and each side asks
    the other for a certificate signed by that key: a client without it, another local
    user's, cannot connect, let alone run code in the workers. No dashboard, and the HTTP
    servers Dask starts anyway (on a free port of 127.0.0.1) serve no pages. Made inside
    ``dask.config.set(DASK_CONFIG)``: its workers are spawned with it."""
    import dask
    from distributed import LocalCluster
    from distributed.security import Security

    no_pages = {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
    with dask.config.set(no_pages):
        return LocalCluster(
            n_workers=count,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            security=Security.temporary(),
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            silence_logs=40,
        )


_WARNED_SCHEDULERS: set[str] = set()


def _warn_if_unauthenticated(address: str) -> None:
    """Warn once per address when a scheduler on another machine is reached without TLS."""
    import ipaddress
    from urllib.parse import urlsplit

    scheme = address.split("://", 1)[0] if "://" in address else "tcp"
    if scheme in ("tls", "inproc") or address in _WARNED_SCHEDULERS:
        return
    try:
        host = urlsplit(address if "://" in address else f"tcp://{address}").hostname or ""
    except ValueError:
        host = ""
    try:
        local = ipaddress.ip_address(host).is_loopback
    except ValueError:
        local = host == "localhost"
    if local:
        return
    _WARNED_SCHEDULERS.add(address)
    warnings.warn(
        f"the Dask scheduler {address!r} is reached without TLS: anyone who can reach its "
        "port can run code in its workers and read the runs; start it with TLS and "
        "connect to tls://... with a Security configuration (see 'Security' in docs/sweeps.md)",
        UnauthenticatedSchedulerWarning,
        stacklevel=2,
    )


def _check_tls_settings(address: str) -> None:
    """Refuse a ``tls://`` scheduler when Dask's configuration holds no client certificate."""
    if not address.startswith("tls://"):
        return
    from distributed.security import Security

    security = Security()  # from Dask's configuration, as Client(address) reads it
    if not (security.tls_ca_file and security.tls_client_cert):
        raise SweepError(
            f"scheduler {address!r} is TLS, but Dask's configuration names no CA file and "
            "client certificate: set distributed.comm.tls.ca-file and "
            "distributed.comm.tls.client.cert/key (see 'Security' in docs/sweeps.md)"
        )


def _execute_dask(store, todo, scheduler, workers, on_result, info) -> dict:
    from distributed import Client, as_completed

    cluster = None
    if scheduler is None:
        count = max(1, min(workers or _machine_workers(), len(todo)))
        cluster = _local_cluster(count)
        client = Client(cluster)
        info.update(mode="LocalCluster", workers=count)
    elif isinstance(scheduler, str):
        _warn_if_unauthenticated(scheduler)
        _check_tls_settings(scheduler)
        client = Client(scheduler, timeout=30)
        info.update(mode="scheduler", workers=len(client.scheduler_info()["workers"]))
    else:  # a cluster object (a study's shared local cluster): its own security
        client = Client(scheduler)
        info.update(mode="scheduler", workers=len(client.scheduler_info()["workers"]))
    try:
        in_flight = max(4, 3 * max(1, info["workers"]))
        pending = iter(todo)
        futures = as_completed()
        for a, b in itertools.islice(pending, in_flight):
            futures.add(client.submit(run_chunk, store.task(a, b), pure=False))
        for future in futures:
            result = future.result()
            future.release()
            on_result(result)
            nxt = next(pending, None)
            if nxt is not None:
                futures.add(client.submit(run_chunk, store.task(*nxt), pure=False))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return info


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
        A sweep file (see the module docstring), the same as a dict, or a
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
        core that only this process can reach (TLS with credentials of its own),
        or this process alone for at most :data:`SMALL_SWEEP` runs.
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
    store = _Store(out / STORE_NAME, spec, resume, repair)
    done = store.open()
    todo = [(a, b) for a, b in store.chunks() if not done[a:b].all()]
    already = int(done.sum())
    bar = _progress(store.N, already, progress)
    stats = {"cpu_seconds": 0.0, "write_seconds": 0.0, "runs": 0, "simulated": 0, "pids": set()}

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
        info = _execute(store, todo, scheduler, workers, on_result)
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
        runs_stored=check_store(out).runs_stored,
    )
    _write_info(out / "sweep.json", info)
    return xr.open_zarr(out / STORE_NAME)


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
