"""Vectorised C for a run of identical blocks: one SIMD loop across the vehicles.

``Function.map(n)`` evaluates a block n times through CasADi's scalar virtual
machine, about 1 us per vehicle for the closed loop (it is trigonometry-
bound). :func:`batched` translates the block's SX instruction list into one
C loop over the vehicles, compiles it with the machine's C compiler
(``-O3 -march=native -ffast-math``, so glibc's vector math library evaluates
sin and cos several vehicles at a time) and loads it back as a CasADi
``external`` function with the same inputs and outputs as the map. Only the
simulation uses it: derivatives (linearization) keep the mapped form.

It falls back (returns None) when there is no compiler, the function holds a
call to another function (a QP solver, a Python callback), or an operation is
not translated; the caller then uses ``Function.map``. A compiler that is
named (``CC``) but fails, or a library that does not verify even after one
rebuild, also falls back, with a :class:`SimdFallbackWarning`.

The compiled libraries are kept in a per-user cache, :func:`cache_dir`:
``$FORMATION_BLOCKS_CACHE`` if set, else ``<user cache dir>/formation-blocks/simd``
(``~/.cache/formation-blocks/simd`` on Linux). Its path is walked once from ``/``
through directory descriptors, and refused (:class:`UnsafeCacheError`) unless every
folder and symbolic link on it, as given and as its links resolve, is owned by you or
root and not writable by group or others (a sticky folder like ``/tmp`` is allowed on
the way, not as the cache itself); the folder is created with mode 0700 whatever the
umask. A build writes its C source and runs the compiler in a private folder made
inside the cache, hashes the library and renames it into place while the builder
holds a lock on the folder; a library's name is the SHA-256 of its C source, the
compiler (resolved path, ``--version``, extra arguments), the flags, the CPU
(``-march=native``) and the package and CasADi versions; and a library is loaded only
through the descriptor it was hashed from, if its SHA-256 matches the record the build
wrote beside it, and only if its numbers then agree with the interpreted function.
A cache that cannot be written falls back to ``Function.map`` with one warning.
``formation-blocks cache --info`` / ``--clear`` show and empty the cache.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import secrets
import shlex
import shutil
import stat
import subprocess
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: available() is False
    fcntl = None

from formation_blocks.engine.codegen.csource import _source, external_source
from formation_blocks.engine.codegen.folder import (  # noqa: F401  (CACHE_ENV, _walk: the cache's API)
    _O_CLOEXEC,
    _O_DIR,
    CACHE_ENV,
    UnsafeCacheError,
    _Folder,
    _open_cache,
    _open_entry,
    _read_fd,
    _read_private,
    _Unwritable,
    _walk,
    cache_dir,
)

__all__ = [
    "MIN_BATCH",
    "SimdFallbackWarning",
    "UnsafeCacheError",
    "available",
    "batched",
    "cache_dir",
    "clear_cache",
]

MIN_BATCH = 32
"""Runs shorter than this stay ``Function.map`` (compiling would not pay off)."""

_CACHE: dict[tuple, ca.Function] = {}


PREFIX = "fb_batch_"
"""Every file of the cache starts with this (temporary files and build folders with ``.``
+ this)."""
_FLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp-simd", "-fPIC", "-shared")
_LIBS = ("-lmvec", "-lm")
_VECTOR_MATH = ("-fopenmp-simd", "-lmvec")  # left out in a second attempt (no libmvec)
_TIMEOUT = 600.0  # seconds for one compiler call
_STALE = 3600.0  # temporary files and build folders older than this (a killed build) go
_COMPILERS: dict[tuple[str, ...], tuple[list[str], str, str] | str] = {}
_LOADED: dict[tuple[int, int], int] = {}
"""A descriptor kept open for each library file loaded ((st_dev, st_ino) -> fd): a library
is loaded by the name ``/proc/self/fd/N`` and the dynamic loader matches a later load by
name, so N must never be reused for another file; a file loaded again is loaded through
the descriptor kept for it (one per library, however many models load it)."""
_UNWRITABLE: set[str] = set()  # the reasons already warned about: one warning each


class SimdFallbackWarning(RuntimeWarning):
    """A vectorised run could not be built or loaded; it runs through ``Function.map``."""


def _fallback(reason: str) -> None:
    warnings.warn(
        f"vectorised C not used ({reason}); running the interpreted (Function.map) path",
        SimdFallbackWarning,
        stacklevel=4,
    )


def _compiler_command() -> list[str] | None:
    cc = os.environ.get("CC")
    if cc:
        return shlex.split(cc)
    path = os.environ.get("PATH", "")
    if path not in _FOUND:  # a search of PATH per model call was a third of reusing a model
        _FOUND.clear()
        _FOUND[path] = shutil.which("gcc") or shutil.which("cc")
    found = _FOUND[path]
    return [found] if found else None


_FOUND: dict[str, str | None] = {}
"""The compiler found on the last PATH searched."""


def _compiler() -> tuple[list[str], str, str] | str:
    """(command, resolved path, version text) of the C compiler, or why there is none."""
    argv = _compiler_command()
    if not argv:
        return "no C compiler"
    hit = _COMPILERS.get(tuple(argv))
    if hit is not None:
        return hit
    found = shutil.which(argv[0])
    if found is None:
        result: tuple[list[str], str, str] | str = f"C compiler {argv[0]!r} not found"
    else:
        command = [os.path.realpath(found), *argv[1:]]
        try:
            done = subprocess.run(
                [*command, "--version"], capture_output=True, text=True, timeout=60, check=False
            )
        except (OSError, subprocess.SubprocessError) as err:
            result = f"C compiler {argv[0]!r} does not run: {err}"
        else:
            if done.returncode != 0:
                result = f"'{' '.join(argv)} --version' exited with status {done.returncode}"
            else:
                result = (command, command[0], done.stdout.strip())
    _COMPILERS[tuple(argv)] = result
    return result


def available() -> bool:
    """Whether vectorised runs are tried (a C compiler is named or found, POSIX, not disabled).

    A named compiler that turns out not to work falls back with a warning at build time.
    """
    return (
        os.name == "posix"
        and _compiler_command() is not None
        and os.environ.get("FORMATION_BLOCKS_SIMD", "1") != "0"
    )


def _cpu() -> str:
    """What ``-march=native`` depends on: the CPU's model and feature flags."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return platform.processor()
    keep = [ln for ln in text.splitlines() if ln.split(":")[0].strip() in ("model name", "flags")]
    return "\n".join(sorted(set(keep)))


def _key(source: str, compiler: tuple[list[str], str, str], flags: tuple = _FLAGS) -> str:
    """SHA-256 over everything the library depends on."""
    from formation_blocks._version import __version__

    parts = {
        "source": hashlib.sha256(source.encode()).hexdigest(),
        "compiler": compiler[1],
        "compiler_version": compiler[2],
        "compiler_args": compiler[0][1:],
        "flags": list(flags),
        "libs": list(_LIBS),
        "fallback_without": list(_VECTOR_MATH),
        "formation_blocks": __version__,
        "casadi": ca.__version__,
        "machine": platform.machine(),
        "cpu": _cpu(),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


CHECK_COLUMNS = 8
"""A loaded batch library is checked on the first and the last ``CHECK_COLUMNS`` of its
columns (where the vector loop starts and where its scalar tail ends) and on as many
drawn between them, against the interpreter on those columns (:func:`_agrees`)."""


def _agrees(fun: ca.Function, sx: ca.Function, count: int, probe=None) -> bool:
    """Whether the loaded library gives the interpreted map's numbers at a test point.

    The point is ``probe`` (the inputs) if given, else random in [-0.5, 0.5]. The
    library computes all ``count`` columns; past ``3 * CHECK_COLUMNS`` of them the
    interpreter checks only :data:`CHECK_COLUMNS`' columns (interpreting all 3000
    vehicles of a swarm took 0.1 s of its setup).
    """
    rng = np.random.default_rng(20161)
    args = probe or [
        rng.uniform(-0.5, 0.5, (fun.size1_in(i), fun.size2_in(i))) for i in range(fun.n_in())
    ]
    cols = None
    if count > 3 * CHECK_COLUMNS:
        inner = rng.choice(np.arange(CHECK_COLUMNS, count - CHECK_COLUMNS), CHECK_COLUMNS,
                           replace=False)  # fmt: skip
        ends = np.r_[0:CHECK_COLUMNS, count - CHECK_COLUMNS : count]
        cols = np.unique(np.r_[ends, inner])
    try:
        got = fun.call(args)
        if cols is None:
            want = sx.map(count, "serial").call(args)
        else:
            arrays = [np.asarray(a, dtype=float) for a in args]
            some = [a[:, cols] if a.shape[1] == count else a for a in arrays]
            want = sx.map(cols.size, "serial").call(some)
            got = [np.asarray(g)[:, cols] for g in got]
    except RuntimeError:
        return False
    return all(
        np.allclose(np.asarray(g), np.asarray(w), rtol=1e-6, atol=1e-9, equal_nan=True)
        for g, w in zip(got, want)
    )


def _fd_path(fd: int) -> str | None:
    """The name by which the loader opens the file of ``fd`` itself, or None without /proc.

    The ``.`` keeps CasADi from appending ``.so`` to a name without a suffix.
    """
    path = f"/proc/./self/fd/{fd}"
    return path if os.path.exists(path) else None


def _shadow(path: str) -> str | None:
    """A file that CasADi's ``external`` would load instead of ``path``, or None.

    It tries ``<folder>/<path>`` for each folder of ``CASADI_PLUGIN_SEARCH_PATH``, its own
    folder and each of ``CASADIPATH`` before ``path`` itself.
    """
    env = [os.environ.get(k, "") for k in ("CASADI_PLUGIN_SEARCH_PATH", "CASADIPATH")]
    folders = [
        *env[0].split(os.pathsep),
        ca.GlobalOptions.getCasadiPath(),
        *env[1].split(os.pathsep),
    ]
    for folder in folders:
        if folder and os.path.lexists(folder + "/" + path):
            return folder + "/" + path
    return None


def _try_load(folder: _Folder, name: str, key: str, sx, count: int, probe=None):
    """(function, "") if the cached library verifies and loads, else (None, why not).

    The library is opened once (no link followed, a regular file of ours), hashed from that
    descriptor and loaded through it (:func:`_fd_path`): what is loaded is what was hashed.
    """
    record = _read_private(folder, f"{name}.json")
    if record is None:
        return None, "is not in the cache"
    try:
        meta = json.loads(record)
        expected = meta["sha256"]
        if meta["key"] != key:
            return None, "has a record for another key"
    except (ValueError, KeyError, TypeError):
        return None, "has a damaged record"
    fd = _open_entry(folder.fd, f"{name}.so")
    if fd is None:
        return None, "is missing or not a private regular file"
    loaded = False
    try:
        data = _read_fd(fd)
        if hashlib.sha256(data).hexdigest() != expected:
            return None, f"is damaged ({len(data)} bytes, SHA-256 does not match its record)"
        st = os.fstat(fd)
        kept = _LOADED.get((st.st_dev, st.st_ino))  # the same file: it cannot have changed
        path = _fd_path(fd if kept is None else kept)
        if path is None:
            return None, "cannot be loaded by its descriptor (/proc is not mounted: mount it)"
        other = _shadow(path)
        if other is not None:
            return None, (
                f"would not be the file loaded: CasADi would load {other!r} first (remove it, "
                "or take its folder out of CASADIPATH / CASADI_PLUGIN_SEARCH_PATH)"
            )
        try:
            fun = ca.external(name, path)
        except RuntimeError as err:
            return None, f"does not load ({str(err).strip().splitlines()[0][:200]})"
        if kept is None:
            _LOADED[(st.st_dev, st.st_ino)] = fd
            loaded = True
        if not _agrees(fun, sx, count, probe):
            return None, "gives numbers different from the interpreted function"
        return fun, ""
    finally:
        if not loaded:
            os.close(fd)


def _write_new(dir_fd: int, name: str, data: bytes) -> None:
    """Write a new private file ``name`` (0600, ``O_EXCL``: never an existing one)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | _O_CLOEXEC
    fd = os.open(name, flags, 0o600, dir_fd=dir_fd)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)


def _remove_tree(dir_fd: int, name: str) -> None:
    """Remove the folder ``name`` of ``dir_fd`` and what it holds, following no link."""
    fd = os.open(name, _O_DIR, dir_fd=dir_fd)
    try:
        for entry in os.scandir(fd):
            if entry.is_dir(follow_symlinks=False):
                _remove_tree(fd, entry.name)
            else:
                os.unlink(entry.name, dir_fd=fd)
    finally:
        os.close(fd)
    os.rmdir(name, dir_fd=dir_fd)


def _remove_stale(folder: _Folder) -> None:
    """Remove temporary files and build folders left by killed builds (over an hour old)."""
    now = time.time()
    for entry in os.scandir(folder.fd):
        if entry.name.startswith("." + PREFIX):
            try:
                if now - entry.stat(follow_symlinks=False).st_mtime <= _STALE:
                    continue
                if entry.is_dir(follow_symlinks=False):
                    _remove_tree(folder.fd, entry.name)
                else:
                    os.unlink(entry.name, dir_fd=folder.fd)
            except OSError:
                pass


def _build(
    folder: _Folder, name: str, key: str, source: str, compiler, flags: tuple = _FLAGS, libs=()
) -> str | None:
    """Compile into the cache; None, or why it failed.

    The source is written and compiled in a new private folder inside the cache (made
    through the folder's descriptor, mode 0700, a random name); the library is opened
    there without following links, hashed, and renamed into place with its record.
    ``libs``: link arguments placed after the source (static libraries), before :data:`_LIBS`.

    Raises
    ------
    _Unwritable
        When the cache folder cannot be written.
    """
    _remove_stale(folder)
    work = f".{PREFIX}build.{secrets.token_hex(8)}"
    try:
        os.mkdir(work, 0o700, dir_fd=folder.fd)
    except OSError as err:
        raise _Unwritable(f"cannot write into {folder.real!r}: {err.strerror}") from err
    try:
        work_fd = os.open(work, _O_DIR, dir_fd=folder.fd)
        try:
            os.fchmod(work_fd, 0o700)
            return _compile_in(folder, work, work_fd, name, key, source, compiler, flags, libs)
        finally:
            os.close(work_fd)
    finally:
        with contextlib.suppress(OSError):
            _remove_tree(folder.fd, work)


def _compile_in(folder, work, work_fd, name, key, source, compiler, flags, libs) -> str | None:
    """:func:`_build` inside its private folder ``work`` (descriptor ``work_fd``)."""
    _write_new(work_fd, "kernel.c", source.encode())
    # every component of this path was checked by _walk, and work is ours, mode 0700
    where = f"{folder.real.rstrip('/')}/{work}"
    env = {**os.environ, "TMPDIR": where}  # the compiler's own temporary files too
    cmd = [*compiler[0], *flags, "kernel.c", "-o", "kernel.so", *libs, *_LIBS]
    failure = None
    for attempt in (cmd, [c for c in cmd if c not in _VECTOR_MATH]):
        try:
            done = subprocess.run(attempt, cwd=where, env=env, capture_output=True, text=True,
                                  timeout=_TIMEOUT, check=False)  # fmt: skip
        except (OSError, subprocess.SubprocessError) as err:
            return f"the C compiler failed to run: {err}"
        if done.returncode == 0:
            failure = None
            break
        last = (done.stderr.strip().splitlines() or [""])[-1][:200]
        failure = f"the C compiler exited with status {done.returncode}: {last}"
    if failure:
        return failure
    fd = _open_entry(work_fd, "kernel.so", writable=0)  # its mode went through the umask
    if fd is None:
        return "the C compiler wrote no library (no regular file kernel.so)"
    try:
        os.fchmod(fd, 0o700)
        data = _read_fd(fd)
    finally:
        os.close(fd)
    record = {
        "key": key,
        "sha256": hashlib.sha256(data).hexdigest(),
        "compiler": compiler[1],
        "compiler_version": compiler[2].splitlines()[0] if compiler[2] else "",
        "command": [*compiler[0], *flags, *libs, *_LIBS],
        "built": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    _write_new(work_fd, "kernel.json", json.dumps(record, indent=1).encode())
    try:
        os.replace("kernel.so", f"{name}.so", src_dir_fd=work_fd, dst_dir_fd=folder.fd)
        os.replace("kernel.json", f"{name}.json", src_dir_fd=work_fd, dst_dir_fd=folder.fd)
    except OSError as err:  # e.g. a folder of that name in the cache
        return f"cannot put the library in place as {name}.so in {folder.real!r}: {err}"
    return None


@contextlib.contextmanager
def _locked(fd: int):
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)


def _unwritable(err: _Unwritable, fallback) -> None:
    """Fall back for a cache that cannot be written: one warning per reason and process."""
    reason = str(err)
    if reason in _UNWRITABLE:
        return
    _UNWRITABLE.add(reason)
    fallback(
        f"the compile cache cannot be written: {reason}; make it writable, or set "
        f"{CACHE_ENV} to a folder you can write"
    )


def _load_or_build(
    sx: ca.Function,
    count: int,
    source: str,
    name_hint: str,
    flags: tuple = _FLAGS,
    libs: tuple = (),
    fallback=_fallback,
    probe=None,
    build: bool = True,
) -> ca.Function | None:
    """The cached library of ``source``, built once; None (after ``fallback(why)``) if not.

    ``probe``: the inputs at which the library is checked against ``sx`` (random if None).
    ``build=False``: None, without a word, when no library was built before. A cache that
    cannot be written (read-only) still serves the libraries in it and otherwise falls
    back with one warning.
    """
    compiler = _compiler()
    if isinstance(compiler, str):
        fallback(compiler)
        return None
    key = _key(source, compiler, flags + tuple(libs))
    name = f"{PREFIX}{key[:32]}"
    source = source.replace(name_hint, name)
    try:
        folder = _open_cache(create=build)
    except _Unwritable as err:
        _unwritable(err, fallback)
        return None
    if folder is None:  # build=False and no cache yet
        return None
    with folder:
        fun, why = _try_load(folder, name, key, sx, count, probe)
        if fun is not None or not build:
            return fun
        with _locked(folder.fd):  # one builder at a time; the others then load its library
            fun, why = _try_load(folder, name, key, sx, count, probe)
            if fun is not None:
                return fun
            try:
                failure = _build(folder, name, key, source, compiler, flags, libs)
            except _Unwritable as err:
                _unwritable(err, fallback)
                return None
        if failure:
            fallback(failure)
            return None
        fun, why = _try_load(folder, name, key, sx, count, probe)
        if fun is None:
            fallback(f"the library {str(Path(folder.real) / name)!r}.so, built once more, {why}")
        return fun


def batched(fcn: ca.Function, count: int) -> ca.Function | None:
    """``fcn.map(count)`` as vectorised compiled C, or None when that is not possible.

    The first input (``t``) is shared by all vehicles; every other input and
    output is a (rows x count) matrix, as for ``Function.map``. (A single
    swarm-wide block, such as the ideal links at n = 1000, is not compiled:
    gcc takes minutes over 50 000 lines of straight-line code.)

    Raises
    ------
    UnsafeCacheError
        If the cache folder (:func:`cache_dir`) could be written by someone else.
    """
    if count < MIN_BATCH or not available():
        return None
    key = (id(fcn), count)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is fcn:
        return hit[1]
    try:
        sx = fcn if fcn.is_a("SXFunction") else fcn.expand()
    except RuntimeError:
        return None
    if any(sx.sparsity_in(i).nnz() != sx.size1_in(i) * sx.size2_in(i) for i in range(sx.n_in())):
        return None
    if (
        sx.n_in() == 0
        or sx.size1_in(0) * sx.size2_in(0) != 1
        or any(sx.size2_in(i) != 1 for i in range(sx.n_in()))
    ):
        return None
    hint = "fb_batch_NAME"
    source = _source(sx, count, hint)
    if source is None:
        return None
    fun = _load_or_build(sx, count, source, hint)
    if fun is not None:
        _CACHE[key] = (fcn, fun)
    return fun


EXACT_FLAGS = ("-O2", "-fno-fast-math", "-ffp-contract=off", "-fPIC", "-shared")
"""Flags of a :func:`compiled` kernel: IEEE arithmetic in the order written, no fused
multiply-add, so it gives the interpreter's numbers bit for bit."""


def compiled(
    sx: ca.Function,
    source: str,
    name_hint: str,
    flags=(),
    libs=(),
    fallback=None,
    probe=None,
    build: bool = True,
) -> ca.Function | None:
    """A C kernel ``source`` for the function ``sx``, or None.

    ``source`` defines the CasADi external-function interface under the name
    ``name_hint`` (replaced by the cache name). It is built with
    :data:`EXACT_FLAGS` (plus ``flags``; ``libs`` are linked after the source)
    into the same private cache as :func:`batched` and loaded only when it
    gives ``sx``'s numbers at a random point (1e-6; the tests hold such
    kernels to bit equality). None without a C compiler. ``fallback(why)``
    is called when a build or load fails (default: a :class:`SimdFallbackWarning`);
    ``probe`` is the check's point (the inputs) where random ones make no sense.
    ``build=False`` only loads a library built before (None if there is none).

    Raises
    ------
    UnsafeCacheError
        If the cache folder (:func:`cache_dir`) could be written by someone else.
    """
    if not available():
        return None
    key = (id(sx), source)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is sx:
        return hit[1]
    fun = _load_or_build(sx, 1, source, name_hint, EXACT_FLAGS + tuple(flags), tuple(libs),
                         fallback or _fallback, probe, build)  # fmt: skip
    if fun is not None:
        _CACHE[key] = (sx, fun)
    return fun


RK4_MIN = 1024
"""Smallest state piece whose RK4 stages go through :func:`rk4_kernels`."""


def rk4_kernels(rows: int, cols: int) -> tuple[ca.Function, ca.Function] | None:
    """One RK4 stage and the RK4 sum over a (rows x cols) state piece, as exact C.

    ``stage(x, k, h) = x + h k`` and ``combine(x, k1, k2, k3, k4, h) = x + h (k1 +
    2 k2 + 2 k3 + k4)``, element by element in the order the engine's MX step
    writes them (the sum left to right), built with :data:`EXACT_FLAGS`: the same
    numbers bit for bit, in one pass over memory instead of one per operation
    (a swarm's step made 13 passes of 18 000 values at n = 1000). None without a
    C compiler or below :data:`RK4_MIN` values.

    Raises
    ------
    UnsafeCacheError
        If the cache folder (:func:`cache_dir`) could be written by someone else.
    """
    size = rows * cols
    if size < RK4_MIN or not available():
        return None
    key = ("rk4", rows, cols)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    shape, scalar = (rows, cols), (1, 1)
    # the reference the loaded kernels are checked against, as whole-matrix MX: in SX, one
    # node per element made building it 0.36 s of the first call at n = 3000
    x, h = ca.MX.sym("x", rows, cols), ca.MX.sym("h")
    k = [ca.MX.sym(f"k{i}", rows, cols) for i in range(1, 5)]
    stage_sx = ca.Function("rk4_stage", [x, k[0], h], [x + h * k[0]])
    combine_sx = ca.Function(
        "rk4_combine", [x, *k, h], [x + h * (k[0] + 2 * k[1] + 2 * k[2] + k[3])]
    )
    hint = "fb_batch_NAME"
    zeros = f"if (absent) {{ memset(w, 0, {size} * sizeof(double)); }}"  # CasADi: NULL is 0
    stage_src = external_source(hint, [shape, shape, scalar], [shape], size, [
        "double* y = res[0];",
        "if (!y) return 0;",
        "const int absent = !arg[0] || !arg[1];",
        zeros,
        "const double* x = arg[0] ? arg[0] : w; const double* k = arg[1] ? arg[1] : w;",
        "const double h = arg[2] ? arg[2][0] : 0.0;",
        f"for (casadi_int j = 0; j < {size}; ++j) y[j] = x[j] + h * k[j];",
    ])  # fmt: skip
    combine_src = external_source(hint, [shape] * 5 + [scalar], [shape], size, [
        "double* y = res[0];",
        "if (!y) return 0;",
        "const int absent = !arg[0] || !arg[1] || !arg[2] || !arg[3] || !arg[4];",
        zeros,
        "const double* x = arg[0] ? arg[0] : w; const double* a = arg[1] ? arg[1] : w;",
        "const double* b = arg[2] ? arg[2] : w; const double* c = arg[3] ? arg[3] : w;",
        "const double* d = arg[4] ? arg[4] : w;",
        "const double h = arg[5] ? arg[5][0] : 0.0;",
        f"for (casadi_int j = 0; j < {size}; ++j)",
        "  y[j] = x[j] + h * (((a[j] + 2.0 * b[j]) + 2.0 * c[j]) + d[j]);",
    ])  # fmt: skip
    stage = compiled(stage_sx, stage_src, hint)
    combine = compiled(combine_sx, combine_src, hint) if stage is not None else None
    if stage is None or combine is None:
        return None
    _CACHE[key] = (stage, combine)
    return _CACHE[key]


def cache_entries(folder: Path | None = None) -> list[dict]:
    """The libraries in the cache (``folder``, default :func:`cache_dir`), checked first.

    Each is a dict: name, size in bytes, whether it verifies, its record, and ``skipped``:
    why an entry named like a library is not one (a folder, a FIFO, a link), else "".

    Raises
    ------
    UnsafeCacheError
        If the folder is not private to this user.
    """
    checked = _walk(Path(folder).absolute() if folder is not None else cache_dir(), False)
    if checked is None:
        return []
    entries = []
    with checked:
        for entry in sorted(os.scandir(checked.fd), key=lambda e: e.name):
            if not (entry.name.startswith(PREFIX) and entry.name.endswith(".so")):
                continue
            name = entry.name[: -len(".so")]
            st = entry.stat(follow_symlinks=False)
            skipped = "" if stat.S_ISREG(st.st_mode) else _kind(st) + ": skipped"
            data = None if skipped else _read_private(checked, entry.name)
            raw = _read_private(checked, f"{name}.json")
            try:
                meta = json.loads(raw) if raw is not None else {}
            except ValueError:
                meta = {}
            ok = data is not None and hashlib.sha256(data).hexdigest() == meta.get("sha256")
            entries.append({"name": name, "bytes": st.st_size if not skipped else 0,
                            "verified": ok, "record": meta, "skipped": skipped})  # fmt: skip
    return entries


def _kind(st: os.stat_result) -> str:
    if stat.S_ISDIR(st.st_mode):
        return "a folder"
    if stat.S_ISLNK(st.st_mode):
        return "a symbolic link"
    if stat.S_ISFIFO(st.st_mode):
        return "a FIFO"
    return "not a regular file"


def clear_cache() -> int:
    """Remove every library, record, temporary file and build folder; return how many.

    Anything else named like a library (a folder, a FIFO) is left alone
    (:func:`cache_entries` lists it as skipped).

    Raises
    ------
    UnsafeCacheError
        If the cache folder is not private to this user (it is then left alone).
    OSError
        If the folder cannot be written (read-only).
    """
    folder = _open_cache(create=False)
    if folder is None:
        return 0
    removed = 0
    with folder, _locked(folder.fd):
        for entry in os.scandir(folder.fd):
            if not entry.name.startswith((PREFIX, "." + PREFIX)):
                continue
            if entry.is_dir(follow_symlinks=False):
                if entry.name.startswith("." + PREFIX):  # a killed build's folder
                    _remove_tree(folder.fd, entry.name)
                    removed += 1
                continue
            os.unlink(entry.name, dir_fd=folder.fd)  # a symbolic link is removed, not its target
            removed += 1
    return removed
