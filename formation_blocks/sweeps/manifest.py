"""The manifest of a sweep store: what was written, with checksums, so damage is seen.

``results.zarr/manifest/journal.jsonl`` is a journal of records, one JSON line each, every
line carrying the checksum of its own text (``"check"``):

``store``
    written once, when the store is created (before it is moved into place): the
    format, the run plan's hash (:func:`plan_hash`, the axis order included), the
    sweep itself (to repair the store without its file), the chunk size, the data
    arrays, and the checksum of every *static* file: the zarr metadata (``.zgroup``,
    ``.zattrs``, ``.zarray``, ``.zmetadata``) and the coordinate arrays' chunks.
``metadata``
    after arrays are added to the store (a metric the first runs did not report):
    the new arrays and the checksums of every static file.
``chunk``
    after a chunk of runs is written, data first: its runs ``[start, stop)`` and the
    checksum of each data array's chunk file (``null``: no file, the fill value).

A line is appended with one ``write`` after the data it describes, so a process
killed at any point leaves at worst a last line that does not check, and a chunk
without a valid line is not stored. :func:`inspect` compares the store with the
journal: a static file missing or changed is damage to the schema (the store is
refused until repaired); a chunk file missing, changed or unreadable marks its
chunk's runs as not stored.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["MANIFEST", "StoreReport", "inspect"]

MANIFEST = "manifest/journal.jsonl"
"""The journal, in a zarr group of its own (``manifest/``) that zarr and xarray pass over."""
FORMAT = 2
CREATING = ".creating-"
"""Infix of the temporary folder a store is created in (``.results.zarr.creating-PID-*``)."""


def digest(data: bytes) -> str:
    return hashlib.blake2b(data, digest_size=16).hexdigest()


def file_digest(path: Path) -> str | None:
    """The checksum of a file's bytes; ``None`` when there is no such file."""
    try:
        with open(path, "rb") as fh:
            return digest(fh.read())
    except FileNotFoundError:
        return None
    except IsADirectoryError:
        return "a folder"


def _line(record: dict) -> bytes:
    body = json.dumps(record, sort_keys=True, default=str)
    return (json.dumps({"check": digest(body.encode()), "record": record}, sort_keys=True,
                       default=str) + "\n").encode()  # fmt: skip


def append(store: Path, record: dict) -> None:
    """Append one record to the store's journal, in one ``write``."""
    if not (store / MANIFEST).parent.is_dir():
        (store / MANIFEST).parent.mkdir()
        (store / MANIFEST).parent.joinpath(".zgroup").write_text('{"zarr_format": 2}')
    fd = os.open(store / MANIFEST, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, _line(record))
    finally:
        os.close(fd)


def _records(store: Path) -> tuple[list[dict | None], str | None]:
    """The journal's records (``None`` for a line that does not check) and a problem."""
    try:
        raw = (store / MANIFEST).read_bytes()
    except FileNotFoundError:
        return [], f"{MANIFEST} is missing"
    except OSError as err:
        return [], f"{MANIFEST} cannot be read ({err.strerror})"
    out: list[dict | None] = []
    for text in raw.split(b"\n"):
        if not text.strip():
            continue
        try:
            entry = json.loads(text)
            record = entry["record"]
            body = json.dumps(record, sort_keys=True, default=str)
            out.append(record if entry["check"] == digest(body.encode()) else None)
        except (ValueError, KeyError, TypeError):
            out.append(None)
    return out, None


def static_files(store: Path, data_vars) -> dict[str, str | None]:
    """Checksums of the store's metadata files and coordinate chunks (not the data chunks)."""
    out = {}
    data_vars = set(data_vars)
    for root, dirs, files in os.walk(store):
        dirs.sort()
        rel_root = Path(root).relative_to(store)
        for name in sorted(files):
            rel = rel_root / name
            if rel.parts[0] == Path(MANIFEST).parts[0]:
                continue
            top = rel.parts[0] if len(rel.parts) > 1 else None
            if top in data_vars and not name.startswith(".z"):
                continue  # a data chunk: recorded per chunk
            out[rel.as_posix()] = file_digest(store / rel)
    return out


@dataclass
class StoreReport:
    """What :func:`inspect` found in a store.

    Attributes
    ----------
    header : dict or None
        The journal's ``store`` record (None: no usable journal).
    problem : str or None
        Damage to the schema or metadata (the store cannot be used until repaired).
    arrays : dict
        Data array name -> ``[dims, dtype, fill]``.
    good : dict
        ``(start, stop)`` -> chunk record files, for chunks whose files all check.
    damaged : list of (start, stop)
        Chunks recorded as written whose data are missing or changed.
    """

    header: dict | None = None
    problem: str | None = None
    arrays: dict = field(default_factory=dict)
    good: dict = field(default_factory=dict)
    damaged: list = field(default_factory=list)

    @property
    def runs_stored(self) -> int:
        return sum(b - a for a, b in self.good)


def inspect(store: Path) -> StoreReport:
    """Check a store against its journal (see the module docstring); changes nothing.

    Parameters
    ----------
    store : Path
        The ``results.zarr`` folder.

    Returns
    -------
    StoreReport
        The journal's header, the damage to the schema (``problem``), and which
        chunks of runs check (``good``) and which do not (``damaged``).
    """
    report = StoreReport()
    records, problem = _records(store)
    if problem is None and (not records or records[0] is None
                            or records[0].get("kind") != "store"):  # fmt: skip
        problem = f"{MANIFEST} is damaged (its first record does not check)"
    if problem is None and records[0].get("format") != FORMAT:
        problem = f"{MANIFEST} is of store format {records[0].get('format')!r}, not {FORMAT}"
    if problem is not None:
        report.problem = problem
        return report
    header = records[0]
    report.header = header
    report.arrays = dict(header["arrays"])
    expected = dict(header["files"])
    chunks: dict[tuple[int, int], dict] = {}
    chunk_size, runs = int(header["chunk_size"]), int(header["runs"])
    for record in records[1:]:
        if record is None:
            continue  # a torn or garbled line: what it described is not trusted
        if record.get("kind") == "metadata":
            report.arrays.update(record["arrays"])
            expected = dict(record["files"])
        elif record.get("kind") == "chunk":
            a, b = record["runs"]
            if a % chunk_size == 0 and b == min(a + chunk_size, runs):
                chunks[(a, b)] = record["files"]
    for rel, want in sorted(expected.items()):
        have = file_digest(store / rel)
        if have != want:
            what = "is missing" if have is None else "does not match its checksum"
            report.problem = f"{rel} {what}"
            break
    if report.problem is None:
        extra = set(static_files(store, report.arrays)) - set(expected)
        arrays = sorted({Path(r).parts[0] for r in extra if len(Path(r).parts) > 1})
        if extra:
            report.problem = (
                f"{', '.join(arrays) or sorted(extra)[0]}: not in the manifest "
                "(an array added by a process that was stopped)"
            )
    for key, files in sorted(chunks.items()):
        if all(file_digest(store / rel) == want for rel, want in files.items()):
            report.good[key] = files
        else:
            report.damaged.append(key)
    return report


def clear_stale(store: Path) -> None:
    """Remove temporary creation folders beside ``store`` left by killed processes."""
    parent = store.parent
    if not parent.is_dir():
        return
    prefix = f".{store.name}{CREATING}"
    for entry in parent.iterdir():
        if not entry.name.startswith(prefix) or entry.is_symlink() or not entry.is_dir():
            continue
        try:
            pid = int(entry.name[len(prefix) :].split("-", 1)[0])
        except ValueError:
            continue
        if pid == os.getpid() or _alive(pid):
            continue
        shutil.rmtree(entry, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def exchange(a: Path, b: Path) -> None:
    """Swap two folders atomically (Linux ``renameat2(RENAME_EXCHANGE)``).

    Elsewhere: ``b`` is moved aside and ``a`` into its place, a moment without ``b``.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        renameat2 = None
    if renameat2 is not None:
        at_fdcwd, rename_exchange = -100, 2
        if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
            return
        errno = ctypes.get_errno()
        if errno not in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: fall back
            raise OSError(errno, os.strerror(errno), str(b))
    aside = a.with_name(a.name + ".old")
    os.rename(b, aside)
    os.rename(a, b)
    os.rename(aside, a)
