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
                    300 vehicles (runs times the largest formation); at most
                    3000 runs times the largest formation when given.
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
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_blocks.sweeps.errors import SweepError
from formation_blocks.sweeps.plan import SCALE_KEY, build_scenario

__all__ = ["Axis", "SweepSpec", "load_sweep"]

MAX_RUNS = 1_000_000
"""A sweep has at most this many runs (its run plan is listed in memory)."""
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
_INERT_RUN_KEYS = ("run.name", "run.description")
_QP_ONLY = ("solver", "h1", "h2", "h3", "h4", "h5", "h6", "slack_weight")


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

    def run_values(self, i: int, draws: Mapping[str, list] | None = None) -> dict[str, Any]:
        """Every axis's value of run ``i`` (plus ``replicate`` and ``sample``), from its number.

        Runs are numbered with the grid outermost (in file order, last key fastest), then
        the random sample, then the replicate; nothing is listed to find run ``i``.

        Parameters
        ----------
        i : int
            The run, ``0 <= i < len(self)``.
        draws : mapping, optional
            :meth:`draws`, when the caller has them already.

        Returns
        -------
        dict
        """
        if not 0 <= i < len(self):
            raise IndexError(f"run {i} of a sweep of {len(self)} runs")
        draws = self.draws() if draws is None else draws
        point, rest = divmod(i, self.samples * self.replicates)
        sample, replicate = divmod(rest, self.replicates)
        out: dict[str, Any] = {}
        for axis in reversed(self.grid):
            point, k = divmod(point, len(axis.values))
            out[axis.name] = axis.values[k]
        out = {a.name: out[a.name] for a in self.grid}  # file order
        for axis in self.random:
            out[axis.name] = draws[axis.name][sample]
        out["sample"], out["replicate"] = sample, replicate
        return out

    def iter_runs(self, start: int = 0, stop: int | None = None):
        """:meth:`run_values` of runs ``start .. stop - 1``, one at a time (nothing listed).

        Parameters
        ----------
        start, stop : int, optional
            The runs (default: every run).

        Yields
        ------
        dict
        """
        draws = self.draws()
        for i in range(start, len(self) if stop is None else stop):
            yield self.run_values(i, draws)

    def axis_values(self) -> dict[str, list]:
        """Every axis's value for every run (plus ``replicate`` and ``sample``), in run order.

        Returns
        -------
        dict of str to list
            :meth:`axis_arrays` as lists (a list per axis: every run listed).
        """
        return {name: values.tolist() for name, values in self.axis_arrays().items()}

    def axis_arrays(self) -> dict[str, np.ndarray]:
        """Every axis's value for every run (plus ``replicate`` and ``sample``), in run order.

        One array per axis (the store's coordinates), computed from the run numbers.

        Returns
        -------
        dict of str to numpy.ndarray
            Object arrays for axes whose values are tables, strings or mixed.
        """
        runs = np.arange(len(self), dtype=np.int64)
        point, rest = np.divmod(runs, self.samples * self.replicates)
        sample, replicate = np.divmod(rest, self.replicates)
        index: dict[str, np.ndarray] = {}
        for axis in reversed(self.grid):
            point, index[axis.name] = np.divmod(point, len(axis.values))
        draws = self.draws()
        out: dict[str, np.ndarray] = {}
        for axis in self.axes:
            values = list(axis.values if axis in self.grid else draws[axis.name])
            try:  # numbers and strings: the array numpy makes of them (as a list would give)
                table = np.asarray(values)
            except ValueError:  # arrays of different lengths
                table = None
            if table is None or table.ndim != 1:  # tables or arrays: the values themselves
                table = np.empty(len(values), dtype=object)
                table[:] = values
            out[axis.name] = table[index[axis.name] if axis in self.grid else sample]
        out["sample"], out["replicate"] = sample, replicate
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

    def _run_texts(self):
        for values in self.iter_runs():
            yield json.dumps(self.overrides(values), sort_keys=True, default=str)

    def run_plan(self) -> list[str]:
        """Every run's scenario overrides (JSON text), in run order: what run ``i`` is."""
        return list(self._run_texts())

    def plan_hashes(self) -> tuple[str, str]:
        """Hashes of the run plan in run order (the axis order included) and as a set.

        Two sweeps with the first equal number the same runs the same way; with only
        the second equal they hold the same runs numbered differently (axes reordered).
        Both are computed run by run: the plan is never listed.
        """
        common = json.dumps(
            {"base": self.base, "trace_step": self.trace_step,
             "axes": [a.name for a in self.axes]}, sort_keys=True, default=str
        )  # fmt: skip
        ordered = hashlib.sha256((common + "\n").encode())
        common_set = json.dumps({"base": self.base, "trace_step": self.trace_step},
                                sort_keys=True, default=str)  # fmt: skip
        total = 0  # the sum of the runs' hashes: the same in any order
        for k, run in enumerate(self._run_texts()):
            ordered.update((("\n" if k else "") + run).encode())
            total = (total + int.from_bytes(hashlib.sha256(run.encode()).digest(), "big")) % 2**256
        as_set = hashlib.sha256(f"{common_set}\n{total:064x}".encode())
        return ordered.hexdigest(), as_set.hexdigest()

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
    formation_blocks.sweeps.errors.SweepError: grid."graph.seed": cannot change the result: ...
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
