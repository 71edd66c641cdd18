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

_UNARY = {
    "OP_ASSIGN": "{0}",
    "OP_NEG": "(-{0})",
    "OP_EXP": "exp({0})",
    "OP_LOG": "log({0})",
    "OP_SQRT": "sqrt({0})",
    "OP_SQ": "({0}*{0})",
    "OP_TWICE": "(2.0*{0})",
    "OP_SIN": "sin({0})",
    "OP_COS": "cos({0})",
    "OP_TAN": "tan({0})",
    "OP_ASIN": "asin({0})",
    "OP_ACOS": "acos({0})",
    "OP_ATAN": "atan({0})",
    "OP_SINH": "sinh({0})",
    "OP_COSH": "cosh({0})",
    "OP_TANH": "tanh({0})",
    "OP_FABS": "fabs({0})",
    "OP_FLOOR": "floor({0})",
    "OP_CEIL": "ceil({0})",
    "OP_NOT": "((double)(!({0})))",
    "OP_SIGN": "((double)(({0})>0) - (double)(({0})<0))",
    "OP_INV": "(1.0/{0})",
    "OP_ERF": "erf({0})",
}
_BINARY = {
    "OP_ADD": "({0}+{1})",
    "OP_SUB": "({0}-{1})",
    "OP_MUL": "({0}*{1})",
    "OP_DIV": "({0}/{1})",
    "OP_POW": "pow({0},{1})",
    "OP_CONSTPOW": "pow({0},{1})",
    "OP_LT": "((double)({0}<{1}))",
    "OP_LE": "((double)({0}<={1}))",
    "OP_EQ": "((double)({0}=={1}))",
    "OP_NE": "((double)({0}!={1}))",
    "OP_AND": "((double)({0}&&{1}))",
    "OP_OR": "((double)({0}||{1}))",
    "OP_FMIN": "fmin({0},{1})",
    "OP_FMAX": "fmax({0},{1})",
    "OP_IF_ELSE_ZERO": "(({0})?({1}):0.0)",
    "OP_ATAN2": "atan2({0},{1})",
    "OP_FMOD": "fmod({0},{1})",
    "OP_COPYSIGN": "copysign({0},{1})",
    "OP_HYPOT": "hypot({0},{1})",
}


def _table(names: dict) -> dict[int, str]:
    return {getattr(ca, k): v for k, v in names.items() if hasattr(ca, k)}


UNARY, BINARY = _table(_UNARY), _table(_BINARY)
_CACHE: dict[tuple, ca.Function] = {}


TILE = 32
"""Vehicles per tile: the kernel copies a tile's inputs into structure-of-arrays
buffers (one row of TILE values per signal), runs the vector loop over them, and
copies the outputs back into CasADi's interleaved (vehicle-major) layout."""

_HALF_PI = 1.5707963267948966


def _body(fcn: ca.Function) -> list[str] | None:
    """C statements for vehicle ``jj`` of a tile, or None if an op is not translated.

    Two things keep gcc from vectorising the loop, both checked on the compiled
    object: interleaved loads and stores (stride = the block's signal
    count; read from the tile's SoA buffers instead), and ``sin(x)``, ``cos(x)`` of
    one value, which gcc fuses into ``sincos``, a call without a vector variant
    that leaves the whole loop scalar. So ``cos(x)`` is written ``sin(x + pi/2)``
    (equal to rounding; the kernels run with -ffast-math anyway).
    """
    lines = []
    for k in range(fcn.n_instructions()):
        op = fcn.instruction_id(k)
        ins, outs = fcn.instruction_input(k), fcn.instruction_output(k)
        if op == ca.OP_INPUT:
            i, nz = ins
            src = "in0[0]" if i == 0 else f"tin{i}[{nz * TILE} + jj]"
            lines.append(f"w{outs[0]} = {src};")
        elif op == ca.OP_OUTPUT:
            o, nz = outs
            lines.append(f"tout{o}[{nz * TILE} + jj] = w{ins[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"w{outs[0]} = {float(fcn.instruction_constant(k))!r};")
        elif op == ca.OP_COS:
            lines.append(f"w{outs[0]} = sin(w{ins[0]} + {_HALF_PI!r});")
        elif op in UNARY and len(ins) >= 1:
            lines.append(f"w{outs[0]} = " + UNARY[op].format(f"w{ins[0]}") + ";")
        elif op in BINARY and len(ins) >= 2:
            lines.append(f"w{outs[0]} = " + BINARY[op].format(f"w{ins[0]}", f"w{ins[1]}") + ";")
        else:
            return None
    return lines


def _preamble(sp_in, sp_out) -> list[str]:
    """Includes and the dense (rows, cols) sparsity patterns of a CasADi external."""
    src = [
        "#include <math.h>",
        "#include <string.h>",
        "typedef long long int casadi_int;",
        '#define EXPORT __attribute__ ((visibility ("default")))',
    ]
    for k, (r, c) in enumerate(sp_in):
        src.append(f"static const casadi_int sp_in{k}[3] = {{{r}, {c}, 1}};")
    for k, (r, c) in enumerate(sp_out):
        src.append(f"static const casadi_int sp_out{k}[3] = {{{r}, {c}, 1}};")
    return src


def _interface(name: str, n_in: int, n_out: int, sz_w: int) -> list[str]:
    """The entry points CasADi's ``external`` looks up beside the kernel ``name``."""
    return [
        f"EXPORT casadi_int {name}_n_in(void) {{ return {n_in}; }}",
        f"EXPORT casadi_int {name}_n_out(void) {{ return {n_out}; }}",
        f"EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{",
        "  switch (i) {",
        *[f"    case {k}: return sp_in{k};" for k in range(n_in)],
        "    default: return 0;",
        "  }",
        "}",
        f"EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{",
        "  switch (i) {",
        *[f"    case {k}: return sp_out{k};" for k in range(n_out)],
        "    default: return 0;",
        "  }",
        "}",
        f"EXPORT int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,"
        " casadi_int* sz_w) {",
        f"  if (sz_arg) *sz_arg = {n_in};",
        f"  if (sz_res) *sz_res = {n_out};",
        "  if (sz_iw) *sz_iw = 0;",
        f"  if (sz_w) *sz_w = {sz_w};",
        "  return 0;",
        "}",
    ]


def external_source(name: str, sp_in, sp_out, sz_w: int, body: list[str]) -> str:
    """C source of a CasADi external ``name`` around ``body`` (the kernel's statements).

    ``body`` sees ``arg``, ``res`` (CasADi's pointers, possibly NULL) and a
    work vector ``w`` of ``sz_w`` doubles; ``sp_in``/``sp_out`` are the dense
    shapes of the inputs and outputs.
    """
    src = _preamble(sp_in, sp_out)
    src.append(
        f"EXPORT int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{"
    )
    src += [f"  {line}" for line in body]
    src += ["  return 0;", "}"]
    src += _interface(name, len(sp_in), len(sp_out), sz_w)
    return "\n".join(src) + "\n"


def _source(fcn: ca.Function, count: int, name: str) -> str | None:
    body = _body(fcn)
    if body is None:
        return None
    n_in, n_out = fcn.n_in(), fcn.n_out()
    rows_in = [fcn.size1_in(i) for i in range(n_in)]
    rows_out = [fcn.size1_out(i) for i in range(n_out)]
    zeros = max([rows_in[i] * count for i in range(1, n_in)] + [1])
    sink = max([r * count for r in rows_out] + [1])
    sp_in = [(1, 1) if i == 0 else (rows_in[i], count) for i in range(n_in)]
    sp_out = [(r, count) for r in rows_out]
    decl = ", ".join(f"w{k}" for k in range(max(fcn.sz_w(), 1)))
    src = _preamble(sp_in, sp_out)
    src += [
        f"EXPORT int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{",
        f"  double* zero = w; double* sink = w + {zeros};",
    ]
    # the zero input is needed only for an absent argument: clearing it on every call
    # was 3 % of a warm n = 3000 run (a parameter block is 20 values per vehicle)
    absent = " || ".join(f"!arg[{i}]" for i in range(n_in)) or "0"
    src.append(f"  if ({absent}) memset(zero, 0, {zeros} * sizeof(double));")
    for i in range(n_in):
        src.append(f"  const double* restrict in{i} = arg[{i}] ? arg[{i}] : zero;")
    for o in range(n_out):
        src.append(f"  double* restrict out{o} = res[{o}] ? res[{o}] : sink;")
    T = TILE
    src += [f"  double tin{i}[{rows_in[i] * T}];" for i in range(1, n_in)]
    src += [f"  double tout{o}[{max(rows_out[o], 1) * T}];" for o in range(n_out)]
    src += [
        f"  for (casadi_int jb = 0; jb < {count}; jb += {T}) {{",
        f"    const casadi_int m = {count} - jb < {T} ? {count} - jb : {T};",
    ]
    for i in range(1, n_in):  # gather the tile into rows (zeros past the last vehicle)
        src += [
            f"    for (casadi_int jj = 0; jj < {T}; ++jj)",
            f"      for (casadi_int r = 0; r < {rows_in[i]}; ++r)",
            f"        tin{i}[r*{T} + jj] = jj < m ? in{i}[r + {rows_in[i]}*(jb + jj)] : 0.0;",
        ]
    src += [
        "    #pragma omp simd",
        f"    for (casadi_int jj = 0; jj < {T}; ++jj) {{",
        f"      double {decl};",
        *[f"      {line}" for line in body],
        "    }",
    ]
    for o in range(n_out):  # scatter the tile back, vehicle-major
        src += [
            "    for (casadi_int jj = 0; jj < m; ++jj)",
            f"      for (casadi_int r = 0; r < {rows_out[o]}; ++r)",
            f"        out{o}[r + {rows_out[o]}*(jb + jj)] = tout{o}[r*{T} + jj];",
        ]
    src += [
        "  }",
        "  return 0;",
        "}",
    ]
    src += _interface(name, n_in, n_out, zeros + sink)
    return "\n".join(src) + "\n"


# --- the compile cache ------------------------------------------------------------------
#
# Compiled libraries are loaded into the process, so the cache is treated like code the user
# runs. Its folder is found once, by walking its path from / one component at a time through
# directory descriptors opened with O_NOFOLLOW (:func:`_walk`): every folder and symbolic link
# on the way, those of the path as given and those its links lead to, must be owned by the
# user or root and not be writable by group or others, except a sticky folder like /tmp on
# the way (not the cache itself), whose next component is then the user's or root's own and
# cannot be renamed by anyone else: ssh's StrictModes rule. The folder itself is the user's,
# mode 0700. Everything after that is done relative to the folder's descriptor: a build
# writes its source and runs the compiler in a private folder made inside it, hashes the
# library and renames it into place; a library is opened without following links, checked (a
# regular file of the user's whose SHA-256 is its record's) and loaded through
# /proc/self/fd, so that the file loaded is the file checked. Its results must then agree
# with the interpreted function.

CACHE_ENV = "FORMATION_BLOCKS_CACHE"
"""Environment variable naming the cache folder (overrides the platform's user cache)."""
PREFIX = "fb_batch_"
"""Every file of the cache starts with this (temporary files and build folders with ``.``
+ this)."""
_FLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp-simd", "-fPIC", "-shared")
_LIBS = ("-lmvec", "-lm")
_VECTOR_MATH = ("-fopenmp-simd", "-lmvec")  # left out in a second attempt (no libmvec)
_TIMEOUT = 600.0  # seconds for one compiler call
_STALE = 3600.0  # temporary files and build folders older than this (a killed build) go
_COMPILERS: dict[tuple[str, ...], tuple[list[str], str, str] | str] = {}
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_O_DIR = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | _O_CLOEXEC
_O_FILE = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | _O_CLOEXEC  # a FIFO: no blocking open
_MAX_LINKS = 40  # symbolic links followed on the cache's path (the kernel's own limit)
_LOADED: dict[tuple[int, int], int] = {}
"""A descriptor kept open for each library file loaded ((st_dev, st_ino) -> fd): a library
is loaded by the name ``/proc/self/fd/N`` and the dynamic loader matches a later load by
name, so N must never be reused for another file; a file loaded again is loaded through
the descriptor kept for it (one per library, however many models load it)."""
_UNWRITABLE: set[str] = set()  # the reasons already warned about: one warning each


class UnsafeCacheError(RuntimeError):
    """The compile cache folder could be changed by someone else, so it is not used."""


class SimdFallbackWarning(RuntimeWarning):
    """A vectorised run could not be built or loaded; it runs through ``Function.map``."""


class _Unwritable(OSError):
    """The cache folder cannot be created or written (read-only): builds fall back."""


def _fallback(reason: str) -> None:
    warnings.warn(
        f"vectorised C not used ({reason}); running the interpreted (Function.map) path",
        SimdFallbackWarning,
        stacklevel=4,
    )


def cache_dir() -> Path:
    """The folder of compiled libraries: ``$FORMATION_BLOCKS_CACHE``, else the user cache.

    The default is ``<user cache dir>/formation-blocks/simd``, where the user cache dir
    comes from platformdirs (``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux).
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser().absolute()
    try:
        import platformdirs

        root = Path(platformdirs.user_cache_dir("formation-blocks", appauthor=False))
    except ImportError:  # pragma: no cover - platformdirs is a dependency
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        root = (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache") / "formation-blocks"
    return (root / "simd").absolute()


def _why_not_private(st: os.stat_result) -> str | None:
    """Why the cache folder with this (l)stat is not private to this user, or None."""
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    if st.st_uid != os.geteuid():
        return f"is owned by uid {st.st_uid}, not by you (uid {os.geteuid()})"
    if st.st_mode & 0o022:
        return f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def _why_not_trusted(st: os.stat_result, last: bool) -> str | None:
    """Why a folder or symbolic link on the cache's path lets someone else change it, or None.

    ``last``: the component is the cache folder itself (no sticky exception there).
    """
    link = stat.S_ISLNK(st.st_mode)
    if not link and not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    if st.st_uid not in (0, os.geteuid()):
        return f"is owned by uid {st.st_uid}, not by you (uid {os.geteuid()}) or root"
    if link or not st.st_mode & 0o022:
        return None
    mode = stat.S_IMODE(st.st_mode)
    if last:
        return f"is writable by group or others (mode {mode:04o})"
    if not st.st_mode & stat.S_ISVTX:
        return f"is writable by group or others without the sticky bit (mode {mode:04o})"
    return None


def _unsafe(folder: Path, shown: str, reason: str, what: str) -> UnsafeCacheError:
    where = {
        "cache": "the cache folder",
        "link": f"the symbolic link {shown!r} on its path",
        "parent": f"its parent {shown!r}",
    }[what]
    if reason == "is not a folder":
        return UnsafeCacheError(
            f"refusing the compile cache {str(folder)!r}: {where} {reason}; set {CACHE_ENV} "
            "to a folder of your own"
        )
    return UnsafeCacheError(
        f"refusing the compile cache {str(folder)!r}: {where} {reason}, so someone else could "
        f"plant code there; remove it, fix its owner/mode (chmod 700 the cache folder, chmod "
        f"go-w or +t a folder above it), or set {CACHE_ENV} to a folder of your own"
    )


class _Folder:
    """The checked cache folder: its path as given, its physical path, a descriptor on it."""

    __slots__ = ("fd", "path", "real")

    def __init__(self, path: Path, real: str, fd: int):
        self.path, self.real, self.fd = path, real, fd

    def __enter__(self) -> _Folder:
        return self

    def __exit__(self, *exc) -> None:
        os.close(self.fd)


def _walk(path: Path, create: bool) -> _Folder | None:
    """Open the cache folder ``path`` from / one component at a time (see the notes above).

    Each component is looked at with ``lstat`` relative to the descriptor of the folder
    before it, checked (:func:`_why_not_trusted`), and then either opened with
    ``O_NOFOLLOW`` (and must be the very folder just checked) or, a symbolic link, read and
    its target walked in the same way. Missing folders are created with mode 0700 when
    ``create``; else None is returned for a missing one.

    Raises
    ------
    UnsafeCacheError
        Naming the first component that someone else could change.
    _Unwritable
        When a missing folder cannot be created.
    """
    fd = os.open("/", _O_DIR)
    try:
        why = _why_not_trusted(os.fstat(fd), last=False)
        if why:
            raise _unsafe(path, "/", why, "parent")
        real: list[str] = []
        pending = list(reversed(path.parts[1:]))
        links = 0
        while pending:
            name = pending.pop()
            if name in ("", "."):
                continue
            if name == "..":  # the physical parent, checked on the way down
                up = os.open("..", _O_DIR, dir_fd=fd)
                os.close(fd)
                fd, real = up, real[:-1]
                continue
            shown = "/" + "/".join([*real, name])
            created = False
            try:
                st = os.stat(name, dir_fd=fd, follow_symlinks=False)
            except FileNotFoundError:
                if not create:
                    return None
                try:
                    os.mkdir(name, 0o700, dir_fd=fd)
                    created = True
                except FileExistsError:  # made by someone else meanwhile: checked below
                    pass
                except OSError as err:
                    raise _Unwritable(f"cannot create {shown!r}: {err.strerror}") from err
                st = os.stat(name, dir_fd=fd, follow_symlinks=False)
            last = not pending and not stat.S_ISLNK(st.st_mode)
            why = _why_not_trusted(st, last)
            if why:
                kind = "link" if stat.S_ISLNK(st.st_mode) else "cache" if last else "parent"
                raise _unsafe(path, shown, why, kind)
            if stat.S_ISLNK(st.st_mode):
                links += 1
                if links > _MAX_LINKS:
                    raise _unsafe(path, shown, f"is one of more than {_MAX_LINKS}", "link")
                target = os.readlink(name, dir_fd=fd)
                parts = Path(target).parts
                if target.startswith("/"):
                    top = os.open("/", _O_DIR)
                    os.close(fd)
                    fd, real, parts = top, [], parts[1:]
                pending.extend(reversed(parts))
                continue
            try:
                inner = os.open(name, _O_DIR, dir_fd=fd)
            except OSError as err:  # replaced by a link or a file since the lstat
                raise _unsafe(path, shown, f"changed while it was checked ({err.strerror})",
                              "cache" if last else "parent") from err  # fmt: skip
            opened = os.fstat(inner)
            os.close(fd)
            fd = inner
            if (opened.st_dev, opened.st_ino) != (st.st_dev, st.st_ino):
                raise _unsafe(path, shown, "changed while it was checked", "parent")
            if created:
                os.fchmod(fd, 0o700)  # mkdir's mode went through the umask
            real.append(name)
        why = _why_not_private(os.fstat(fd))  # the folder opened is the folder checked
        if why:
            raise _unsafe(path, "/" + "/".join(real), why, "cache")
        folder, fd = _Folder(path, "/" + "/".join(real), fd), -1
        return folder
    finally:
        if fd >= 0:
            os.close(fd)


def _open_cache(create: bool = True) -> _Folder | None:
    """The cache folder (:func:`cache_dir`), checked and opened (:func:`_walk`)."""
    return _walk(cache_dir(), create)


def _open_entry(dir_fd: int, name: str, writable: int = 0o022) -> int | None:
    """A descriptor on ``name`` in the folder ``dir_fd`` if it is a regular file of ours
    not writable by others (any bit of ``writable``); None otherwise (missing, a symbolic
    link, a FIFO, a folder, another user's)."""
    try:
        fd = os.open(name, _O_FILE, dir_fd=dir_fd)
    except OSError:  # missing, or a symbolic link (ELOOP)
        return None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & writable:
        os.close(fd)
        return None
    return fd


def _read_fd(fd: int) -> bytes:
    with os.fdopen(os.dup(fd), "rb") as handle:
        handle.seek(0)
        return handle.read()


def _read_private(folder: _Folder, name: str) -> bytes | None:
    """The bytes of ``name`` in the folder if :func:`_open_entry` accepts it, else None."""
    fd = _open_entry(folder.fd, name)
    if fd is None:
        return None
    try:
        return _read_fd(fd)
    finally:
        os.close(fd)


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
