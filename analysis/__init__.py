"""Studies that use the formation_blocks library, one module per study.

``hover``
    One closed-loop vehicle about hover: equilibrium, exact linearization,
    loop poles, the step responses of Figures 5.1-5.3 and the acceleration
    limits of Table 5.1 (``formation-blocks hover``); its linear part in
    ``hover_loops``, its simulations in ``hover_runs``.
``chapter5``
    The Chapter 5 experiment with and without correction, Figures 5.1-5.20,
    J (``formation-blocks thesis``); its figure list in ``chapter5_spec``, its
    summary in ``chapter5_summary``.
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
products: :func:`atomic_output_dir` and :func:`write_json`, and what its worker
processes need: :func:`die_with_parent`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ._signals import Terminated, note_signal, raise_if_signalled, signalled

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock, renames only
    fcntl = None

__all__ = [
    "EXIT_SIMULATION",
    "InputError",
    "OutputError",
    "Terminated",
    "atomic_output_dir",
    "check_output_dir",
    "deferred_signals",
    "die_with_parent",
    "start_worker",
    "jsonable",
    "note_signal",
    "raise_if_signalled",
    "signalled",
    "write_json",
]

SUMMARY_FILE = "summary.json"
EXIT_SIMULATION = 3
"""Exit status of a study whose simulation diverged (2 is an error in the request)."""


class InputError(ValueError):
    """A study was asked for something it cannot do (bad option, bad path).

    The command line reports it on stderr and exits with status 2.
    """


class OutputError(InputError):
    """The products could not be moved into the output folder; it was left as it was."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back while the body runs, then act on them.

    For the few milliseconds that move products into place or remove a temporary
    folder: an interrupt then cannot leave half of either. Outside the main
    thread (where handlers cannot be set) the body just runs.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    names = [signal.SIGINT, signal.SIGTERM]
    old = {sig: signal.getsignal(sig) for sig in names}
    for sig in names:
        signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)  # now handled as it would have been


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive lock (flock) on ``folder`` itself: no lock file is left behind."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        fd = None
    if fd is None or fcntl is None:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _partial_prefix(out: Path) -> str:
    return f".{out.name}.partial-"


def _remove_stale(folder: Path, out: Path) -> None:
    """Remove temporary folders of ``out`` left by processes that no longer exist (SIGKILL)."""
    prefix = _partial_prefix(out)
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        pid = entry.name[len(prefix) :].split("-", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(entry.path, ignore_errors=True)
        except OSError:
            pass


def _kind(path: Path) -> str:
    return "folder" if path.is_dir() and not path.is_symlink() else "file"


def _check_replaceable(out: Path, name: str, kind: str) -> None:
    target = out / name
    if os.path.lexists(target) and _kind(target) != kind:
        raise OutputError(
            f"output folder {str(out)!r}: {name!r} exists as a {_kind(target)} and would be "
            f"replaced by a {kind}; move it away (nothing was written)"
        )


def _commit(tmp: Path, out: Path, staging: Path) -> None:
    """Move every product of ``tmp`` into ``out``, all or nothing (called under the lock)."""
    tmp.chmod(0o777 & ~_umask())  # mkdtemp makes it private; a results folder is not
    if not out.exists():
        os.replace(tmp, out)  # a new folder appears complete, in one rename
        return
    items = sorted(tmp.iterdir(), key=lambda p: (p.name == SUMMARY_FILE, p.name))
    for item in items:  # before anything moves
        _check_replaceable(out, item.name, _kind(item))
    backup = Path(
        tempfile.mkdtemp(prefix=f"{_partial_prefix(out)}{os.getpid()}-old-", dir=staging)
    )
    moved: list[tuple[str, bool]] = []
    try:
        for item in items:
            target, kept = out / item.name, backup / item.name
            had = os.path.lexists(target)
            if had:
                os.replace(target, kept)
            try:
                os.replace(item, target)
            except BaseException:
                if had:
                    os.replace(kept, target)
                raise
            moved.append((item.name, had))
    except OSError as err:
        for name, had in reversed(moved):  # put everything back as it was
            os.replace(out / name, tmp / name)
            if had:
                os.replace(backup / name, out / name)
        raise OutputError(
            f"could not move the products into {str(out)!r} ({err}); it was left as it was"
        ) from err
    finally:
        shutil.rmtree(backup, ignore_errors=True)
    tmp.rmdir()


def _output_path(out_dir) -> Path:
    if not isinstance(out_dir, str | os.PathLike):
        raise InputError(f"output folder must be a path, not {type(out_dir).__name__}")
    text = os.fspath(out_dir)
    if not str(text).strip():
        raise InputError("the output folder is empty (''): name one, e.g. --out results/")
    out = Path(text).expanduser().absolute()
    if out.is_symlink() and out.is_dir():
        out = Path(os.path.realpath(out))  # write into the folder the link points to
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {str(out_dir)!r} exists and is not a folder")
    return out


def check_output_dir(out_dir: str | os.PathLike, products: Iterable[str] = ()) -> Path:
    """Check, before any work, that ``out_dir`` can take the products; return its path.

    ``products`` are file names (a trailing ``/`` marks a folder) that must not
    collide with a folder (or file) of the same name already in ``out_dir``.

    Raises
    ------
    InputError
        If ``out_dir`` is empty, exists and is not a folder, or cannot be
        created or written.
    """
    out = _output_path(out_dir)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create output folder {str(out_dir)!r}: {err}") from err
    where = out if out.is_dir() else out.parent
    try:  # a real probe: permissions, read-only file systems, root or not
        os.rmdir(tempfile.mkdtemp(prefix=f"{_partial_prefix(out)}{os.getpid()}-probe-", dir=where))
    except OSError as err:
        raise InputError(
            f"output folder {str(out_dir)!r}: cannot write in {str(where)!r} ({err.strerror or err})"
        ) from err
    if out.is_dir():
        for name in products:
            _check_replaceable(out, name.rstrip("/"), "folder" if name.endswith("/") else "file")
    return out


@contextmanager
def atomic_output_dir(out_dir: str | os.PathLike, products: Iterable[str] = ()) -> Iterator[Path]:
    """Write a study's products into a temporary folder, then move them in, all or nothing.

    Yields the temporary folder (a hidden sibling ``.DIR.partial-<pid>-*`` of
    ``out_dir``). Enter it before the long computation: ``out_dir`` is checked
    at once (:func:`check_output_dir`), so an unwritable folder fails in
    milliseconds rather than after the simulation.

    If the ``with`` body raises -- an error, KeyboardInterrupt (SIGINT), or the
    exception the command line turns SIGTERM into -- the temporary folder is
    removed and ``out_dir`` is left exactly as it was. Otherwise, holding an
    exclusive lock on the parent folder (so two writers to one ``out_dir``
    take turns), a new ``out_dir`` is moved into place in one rename; into an
    existing ``out_dir`` each product is moved with one rename, ``summary.json``
    last, and other files already there are kept. If a product cannot be moved
    (say a folder stands where a file goes), every product already moved is
    put back and the old files restored before the error is raised. Signals
    are held back while products move. Temporary folders of killed processes
    (SIGKILL) are removed by the next run into the same ``out_dir``.

    Raises
    ------
    InputError
        If ``out_dir`` is empty, exists and is not a folder, or cannot be
        created or written (:class:`OutputError` if the products could not be
        moved in).
    """
    products = tuple(products)
    out = check_output_dir(out_dir, products)
    staging = out.parent
    if out.is_dir() and os.stat(out).st_dev != os.stat(out.parent).st_dev:
        staging = out  # out is a mount point: stay on its file system (renames)
    _remove_stale(staging, out)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f"{_partial_prefix(out)}{os.getpid()}-", dir=staging))
    except OSError as err:
        raise InputError(f"cannot write output folder {str(out_dir)!r}: {err}") from err
    try:
        yield tmp
        raise_if_signalled()  # a signal whose exception the run lost: no products
        with deferred_signals(), _locked(out.parent):
            _commit(tmp, out, staging)
    except BaseException:
        with deferred_signals():
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def start_worker(process) -> None:
    """``process.start()`` with SIGINT ignored, so the worker starts deaf to Ctrl-C.

    Ctrl-C reaches the whole process group; a worker still importing would
    print a ``KeyboardInterrupt`` traceback. An ignored signal stays ignored
    across ``exec`` and Python then installs no handler of its own, so the new
    process never sees it (its :func:`die_with_parent` keeps it so). Meanwhile
    SIGINT is blocked here: one that arrives is delivered when ``process`` is
    known and can be stopped.
    """
    with deferred_signals():
        if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
            process.start()
            return
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        old_handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            process.start()
        finally:
            signal.signal(signal.SIGINT, old_handler)
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def die_with_parent(parent_pid: int) -> None:
    """Make this (child) process end when ``parent_pid`` ends, and ignore SIGINT.

    For a worker process: on Linux the kernel sends it SIGKILL when the parent
    dies (``prctl(PR_SET_PDEATHSIG)``), elsewhere a watchdog thread notices the
    new parent. SIGINT (Ctrl-C reaches the whole process group) is left to the
    parent, which stops its workers itself.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(1, signal.SIGKILL, 0, 0, 0) != 0:  # PR_SET_PDEATHSIG = 1
            raise OSError
    except (OSError, AttributeError):

        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(0.2)
            os._exit(1)

        threading.Thread(target=watch, name="die-with-parent", daemon=True).start()
    if os.getppid() != parent_pid:  # the parent was gone before the request took effect
        os._exit(1)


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
