"""The private folder of compiled libraries: found, checked and opened safely.

Compiled libraries are loaded into the process, so the cache is treated like code
the user runs (:func:`_walk`); everything after it is opened relative to the
folder's descriptor (:func:`_open_entry`, :func:`_read_private`).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["UnsafeCacheError", "cache_dir"]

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
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_O_DIR = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | _O_CLOEXEC
_O_FILE = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | _O_CLOEXEC  # a FIFO: no blocking open
_MAX_LINKS = 40  # symbolic links followed on the cache's path (the kernel's own limit)


class UnsafeCacheError(RuntimeError):
    """The compile cache folder could be changed by someone else, so it is not used."""


class _Unwritable(OSError):
    """The cache folder cannot be created or written (read-only): builds fall back."""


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
