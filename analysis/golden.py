"""Golden results: the thesis numbers, stored small, so a refactor cannot silently change physics.

Two records live in ``tests/golden/`` of the repository:

``thesis.json`` + ``thesis_trajectories.npz``
    The Chapter 5 runs of :func:`formation_blocks.analysis.chapter5.thesis_runs`
    (12 s, thesis defaults): with correction, without correction (ideal links)
    and the networked-links run of Section 5.3. Per run ``J_total`` [m s],
    ``J_r`` (5.13) [m s] and ``J_alpha`` (5.11, ERRATA E8) [rad s]; and, every
    :data:`THIN`-th output sample (0.1 s), the controlled reference ``xi_c``
    (``xi_contr``, 6 x k) and the vehicle positions ``r_i`` (n x 3 x k) [m].
``hover.json``
    The hover study of Section 5.1: loop poles [rad/s], Table 5.1 (thesis,
    analytic, measured) [m/s^2], the analytic terminal velocities [m/s] and
    the acceleration limits at zero velocity [m/s^2].

``tests/test_golden.py`` compares fresh runs with these files, with the
tolerances of :data:`TOLERANCES` (each one justified there). A deliberate
change of the physics updates them with one command, from the repository root::

    python -m formation_blocks.analysis.golden --update

(``--check``, the default, prints the differences without writing anything).
Say in the commit message why the numbers moved.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation_blocks.metrics import signal
from formation_blocks.run import THESIS_DURATION

from . import jsonable, write_json
from .chapter5 import thesis_runs
from .hover import hover_summary

__all__ = [
    "GOLDEN_DIR",
    "RECORDS",
    "THIN",
    "TOLERANCES",
    "Tolerance",
    "differences",
    "hover_record",
    "load",
    "main",
    "save",
    "thesis_record",
]

GOLDEN_DIR = Path("tests") / "golden"
"""The golden folder, relative to the current directory: run from the checkout's root
(where ``tests/golden/`` is), or give the folder (``--dir``, ``folder=``). An
installed package knows no checkout."""

THIN = 10
"""Keep every THIN-th output sample of a trajectory (0.1 s at the 10 ms output step)."""

RUNS = ("with_correction", "without_correction", "networked")
"""The Chapter 5 runs recorded (see :func:`~formation_blocks.analysis.chapter5.thesis_runs`)."""


@dataclass(frozen=True)
class Tolerance:
    """``|computed - stored| <= atol + rtol * |stored|``, elementwise."""

    rtol: float
    atol: float
    why: str


# Measured on the thesis run when this file was written:
# the engine is deterministic (two runs agree bit for bit), and a rounding-level
# perturbation (1e-12 on every initial state) moves J_total by 1.3e-14 relative,
# xi_c by 1.5e-12 and the positions by 3e-12 m. The tolerances below leave two
# to five orders of magnitude for harmless reordering of floating-point operations
# (another compiler, parameters as symbolic inputs instead of folded constants) and
# still catch a change as small as halving the RK4 step (10 ms -> 5 ms moves the
# with-correction J_total by 1.0e-7 relative, 100x the tolerance).
TOLERANCES: dict[str, Tolerance] = {
    "J": Tolerance(1e-9, 0.0, "deterministic fixed-step engine; rounding moves J by ~1e-14"),
    "J_alpha": Tolerance(
        1e-9, 1e-12, "as J; the ideal-links J_alpha of 1e-4 rad s is itself a rounding residue"
    ),
    "trajectory": Tolerance(1e-9, 1e-9, "rounding moves xi_c and r_i by ~3e-12 m (or rad)"),
    # hover: poles from the exact (AD) linearization -> eigenvalues of 2x2 and 4x4 blocks
    "poles": Tolerance(1e-9, 1e-9, "eigenvalues of exact Jacobians, simple roots"),
    "analytic": Tolerance(1e-12, 1e-12, "closed-form (3.61)-(3.66): a few flops"),
    # Table 5.1 'measured' comes from LSODA (rtol 1e-8, atol 1e-10, analysis.hover.SOLVER);
    # another scipy may take other steps, so allow 100x the solver's tolerance.
    "measured": Tolerance(1e-6, 1e-8, "adaptive LSODA at rtol 1e-8; scipy versions differ"),
}
"""Comparison tolerance for each kind of golden number."""


# --------------------------------------------------------------------------- records


def thesis_record() -> tuple[dict, dict[str, np.ndarray]]:
    """Run the Chapter 5 simulations and return ``(scalars, trajectories)``.

    Returns
    -------
    scalars : dict
        Per run (``with_correction``, ``without_correction``, ``networked``):
        ``J_total`` [m s], ``J_r`` [m s], ``J_alpha`` [rad s]; plus the
        duration [s] and the thinning.
    trajectories : dict of str to ndarray
        ``time`` (k,), and per run ``<run>/xi_c`` (6, k) and
        ``<run>/positions`` (n, 3, k), every :data:`THIN`-th output sample.
    """
    runs = thesis_runs(THESIS_DURATION)
    scalars: dict = {"duration_s": THESIS_DURATION, "thin": THIN}
    arrays: dict[str, np.ndarray] = {}
    for name in RUNS:
        run = getattr(runs, name)
        m, r = run.metrics, run.response
        n = run.diagram.info["n"]
        scalars[name] = {
            "J_total": m["J_total"],
            "J_r": list(m["J_r"]),
            "J_alpha": list(m["J_alpha"]),
        }
        arrays["time"] = np.asarray(r.time)[::THIN]
        arrays[f"{name}/xi_c"] = signal(r, "xi_c", 6)[:, ::THIN]
        arrays[f"{name}/positions"] = np.stack(
            [signal(r, f"r{i}", 3)[:, ::THIN] for i in range(1, n + 1)]
        )
    return jsonable(scalars), arrays


def hover_record() -> dict:
    """Run the hover study and return its golden numbers (plain Python types).

    Returns
    -------
    dict
        ``poles`` (loop -> [[re, im], ...] sorted), ``table_5_1`` (row ->
        thesis / analytic / measured), ``terminal_velocity`` (analytic, m/s),
        ``accel_limits`` (zero velocity, m/s^2).
    """
    summary = hover_summary()
    return jsonable(
        {
            "poles": {
                loop: sorted(poles, key=lambda p: (round(p[0], 9), round(p[1], 9)))
                for loop, poles in summary["poles"].items()
            },
            "table_5_1": summary["table_5_1"],
            "terminal_velocity": summary["terminal_velocity"],
            "accel_limits": summary["accel_limits"],
        }
    )


RECORDS = ("thesis", "hover")
"""The golden records, by name."""


def _compute(name: str):
    if name == "thesis":
        return thesis_record()
    if name == "hover":
        return hover_record(), None
    raise ValueError(f"unknown golden record {name!r}: choose from {', '.join(RECORDS)}")


def save(name: str, scalars: dict, arrays: dict | None = None, folder: Path = GOLDEN_DIR) -> None:
    """Write one record into ``folder`` (``<name>.json``, and ``<name>_trajectories.npz``)."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / f"{name}.json", scalars)
    if arrays is not None:
        np.savez_compressed(folder / f"{name}_trajectories.npz", **arrays)


def load(name: str, folder: Path = GOLDEN_DIR) -> tuple[dict, dict[str, np.ndarray] | None]:
    """Read one stored record: ``(scalars, trajectories or None)``.

    Raises
    ------
    FileNotFoundError
        If the record is missing (not a source checkout, or never written).
    """
    path = folder / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"no golden record {path}: run 'python -m formation_blocks.analysis.golden --update' "
            "from the repository root to write it"
        )
    scalars = json.loads(path.read_text(encoding="utf-8"))
    npz = folder / f"{name}_trajectories.npz"
    if not npz.is_file():
        return scalars, None
    with np.load(npz) as data:
        return scalars, {key: data[key] for key in data.files}


# --------------------------------------------------------------------------- comparison


def _kind(path: str) -> str:
    """Tolerance kind of a dotted key of a record."""
    leaf = path.rsplit(".", 1)[-1]
    if leaf in ("J_total", "J_r"):
        return "J"
    if leaf == "J_alpha":
        return "J_alpha"
    if path.startswith("poles"):
        return "poles"
    if leaf == "measured":
        return "measured"
    if "/" in path or leaf == "time":
        return "trajectory"
    return "analytic"


def _walk(stored, computed, path: str, out: list[str]) -> None:
    if isinstance(stored, dict):
        if not isinstance(computed, dict) or set(stored) != set(computed):
            keys = sorted(computed) if isinstance(computed, dict) else type(computed).__name__
            out.append(f"{path or 'record'}: keys {sorted(stored)} stored, {keys} computed")
            return
        for key in stored:
            _walk(stored[key], computed[key], f"{path}.{key}" if path else key, out)
        return
    if stored is None or isinstance(stored, str) or computed is None:
        if stored != computed:
            out.append(f"{path}: {stored!r} stored, {computed!r} computed")
        return
    a, b = np.asarray(stored, dtype=float), np.asarray(computed, dtype=float)
    if a.shape != b.shape:
        out.append(f"{path}: shape {a.shape} stored, {b.shape} computed")
        return
    tol = TOLERANCES[_kind(path)]
    excess = np.abs(b - a) - (tol.atol + tol.rtol * np.abs(a))
    if np.any(excess > 0):
        worst = tuple(int(i) for i in np.unravel_index(int(np.argmax(excess)), a.shape))
        where = f"{list(worst)}" if worst else ""
        out.append(
            f"{path}{where}: {float(a[worst])!r} stored, {float(b[worst])!r} computed "
            f"(|diff| {abs(float(b[worst] - a[worst])):.3g} > atol {tol.atol:g} + rtol {tol.rtol:g}; "
            f"{tol.why})"
        )


def differences(name: str, computed=None, folder: Path = GOLDEN_DIR) -> list[str]:
    """Compare a fresh computation of record ``name`` with the stored one.

    Parameters
    ----------
    name : {"thesis", "hover"}
        The record.
    computed : tuple, optional
        ``(scalars, trajectories)`` already computed; run the study otherwise.
    folder : Path, optional
        Where the stored record lives.

    Returns
    -------
    list of str
        One line per number outside its tolerance (empty when all agree).
    """
    stored_scalars, stored_arrays = load(name, folder)
    scalars, arrays = computed if computed is not None else _compute(name)
    out: list[str] = []
    _walk(stored_scalars, scalars, "", out)
    if (stored_arrays is None) != (arrays is None):
        out.append(f"{name}: trajectories stored {stored_arrays is not None}, computed "
                   f"{arrays is not None}")  # fmt: skip
    elif arrays is not None:
        _walk(stored_arrays, arrays, "", out)
    return out


# --------------------------------------------------------------------------- command line


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m formation_blocks.analysis.golden [--update] [RECORD ...]``.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (``sys.argv[1:]`` by default).

    Returns
    -------
    int
        0 when every record agrees (or was written), 1 when ``--check`` found
        differences.
    """
    parser = argparse.ArgumentParser(
        prog="python -m formation_blocks.analysis.golden",
        description="Check (default) or rewrite the golden results in tests/golden/.",
    )
    parser.add_argument("records", nargs="*", metavar="RECORD",
                        help=f"which records ({', '.join(RECORDS)}; default all)")  # fmt: skip
    parser.add_argument("--update", action="store_true",
                        help="rewrite the stored files from a fresh run (a deliberate change)")  # fmt: skip
    parser.add_argument("--dir", type=Path, default=GOLDEN_DIR, help="golden folder")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.records) - set(RECORDS))
    if unknown:
        parser.error(f"unknown record(s) {', '.join(unknown)}: choose from {', '.join(RECORDS)}")
    status = 0
    for name in args.records or RECORDS:
        computed = _compute(name)
        if args.update:
            save(name, *computed, folder=args.dir)
            print(f"{name}: written to {args.dir}")
            continue
        diffs = differences(name, computed, folder=args.dir)
        print(f"{name}: " + ("agrees with the stored record" if not diffs else "DIFFERS"))
        for line in diffs:
            print(f"  {line}")
        status = status or (1 if diffs else 0)
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
