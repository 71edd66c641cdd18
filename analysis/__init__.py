"""Studies that use the formation_blocks library, one module per study.

``hover``
    One closed-loop vehicle about hover: equilibrium, exact linearization,
    loop poles, the step responses of Figures 5.1-5.3 and the acceleration
    limits of Table 5.1 (``formation-blocks hover``).
``chapter5``
    The Chapter 5 experiment with and without correction, Figures 5.1-5.20,
    J (``formation-blocks thesis``).
``simulate``
    Any scenario file (``formation-blocks simulate SCENARIO.toml``).
``bench``, ``convergence``
    Engine benchmarks and the step-size study behind its default step.
``golden``
    The golden thesis and hover results in ``tests/golden/``
    (``python -m formation_blocks.analysis.golden --update`` rewrites them).

Each study module offers ``run(out_dir, ...)`` (compute, write figures and
``summary.json``, return the summary) and, for the command line,
``add_arguments(parser)`` and ``main(args)``; :mod:`formation_blocks.analysis.cli`
lists them. This package also holds what every study needs to write its
products: :func:`atomic_output_dir` and :func:`write_json`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["InputError", "atomic_output_dir", "jsonable", "write_json"]

SUMMARY_FILE = "summary.json"


class InputError(ValueError):
    """A study was asked for something it cannot do (bad option, bad path).

    The command line reports it on stderr and exits with status 2.
    """


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_output_dir(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Write a study's products into a temporary sibling folder, then move them in.

    Yields the temporary folder. If the ``with`` body raises, the folder is
    removed and ``out_dir`` is left exactly as it was. Otherwise a new
    ``out_dir`` is moved into place in one rename; into an existing
    ``out_dir`` each product is moved with one atomic rename (other files
    already there are kept), ``summary.json`` last, so a complete summary
    means a complete set of products.

    Raises
    ------
    InputError
        If ``out_dir`` exists and is not a folder, or cannot be created.
    """
    out = Path(out_dir).expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {str(out_dir)!r} exists and is not a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    except OSError as err:
        raise InputError(f"cannot create output folder {str(out_dir)!r}: {err}") from err
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    tmp.chmod(0o777 & ~_umask())  # mkdtemp makes it private; a results folder is not
    if not out.exists():
        os.replace(tmp, out)
        return
    for item in sorted(tmp.iterdir(), key=lambda p: (p.name == SUMMARY_FILE, p.name)):
        target = out / item.name
        if item.is_dir() and target.is_dir():
            shutil.rmtree(target)
        os.replace(item, target)
    tmp.rmdir()


def jsonable(value):
    """``value`` with numpy scalars and arrays made plain, NaN and inf as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def write_json(path: str | os.PathLike, data) -> None:
    """Write ``data`` as strict JSON (no NaN), indented, with a final newline."""
    text = json.dumps(jsonable(data), indent=2, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")
