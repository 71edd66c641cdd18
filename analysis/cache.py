"""The compile cache of the vectorised C: ``formation-blocks cache --info`` / ``--clear``.

Swarm runs of 32 or more identical blocks are compiled to C once and the
libraries kept in a per-user cache (:mod:`formation_blocks.engine.codegen.simd`):
``$FORMATION_BLOCKS_CACHE`` if set, else ``<user cache dir>/formation-blocks/simd``
(``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux). ``--info`` prints the folder,
whether it is private to you, the compiler and every library with its size
and whether it verifies against its record; ``--clear`` removes every library,
record and leftover temporary file (the next swarm run compiles again).
"""

from __future__ import annotations

import argparse
import os

from formation_blocks.engine.codegen import simd as _simd

from . import InputError

__all__ = ["add_arguments", "info", "main"]


def info() -> str:
    """What ``--info`` prints: the folder, its state, the compiler, the libraries."""
    folder = _simd.cache_dir()
    lines = [f"compile cache: {folder}"]
    source = f"${_simd.CACHE_ENV}" if os.environ.get(_simd.CACHE_ENV) else "the user cache dir"
    lines.append(f"  location from {source}")
    enabled = _simd.available()
    compiler = _simd._compiler() if enabled else "vectorised C disabled or no compiler"
    if isinstance(compiler, str):
        lines.append(f"  compiler: none ({compiler})")
    else:
        version = compiler[2].splitlines()[0] if compiler[2] else "?"
        lines.append(f"  compiler: {' '.join(compiler[0])} ({version})")
    try:
        checked = _simd._walk(folder, create=False)
    except _simd.UnsafeCacheError as err:
        lines.append(f"  NOT USED: {err}")
        return "\n".join(lines)
    if checked is None:
        lines.append("  not created yet: 0 libraries")
        return "\n".join(lines)
    os.close(checked.fd)
    entries = _simd.cache_entries(folder)
    skipped = [e for e in entries if e["skipped"]]
    entries = [e for e in entries if not e["skipped"]]
    total = sum(e["bytes"] for e in entries)
    noun = "library" if len(entries) == 1 else "libraries"
    lines.append(f"  private (mode 0700, yours): {len(entries)} {noun}, {total / 1024:.0f} KiB")
    for e in entries:
        state = "verified" if e["verified"] else "does not verify (rebuilt on next use)"
        built = e["record"].get("built", "?")
        lines.append(f"  {e['name']}.so  {e['bytes'] / 1024:.0f} KiB  built {built}  {state}")
    for e in skipped:
        lines.append(f"  {e['name']}.so  is {e['skipped']} (not a library; remove it by hand)")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--info`` or ``--clear``."""
    what = parser.add_mutually_exclusive_group()
    what.add_argument(
        "--info", action="store_true", help="show the cache folder and its libraries"
    )
    what.add_argument("--clear", action="store_true", help="remove every compiled library")


def main(args: argparse.Namespace) -> int:
    """Run ``formation-blocks cache``."""
    if not (args.info or args.clear):
        raise InputError("say --info (show the cache) or --clear (empty it)")
    if args.info:
        print(info())
        return 0
    folder = _simd.cache_dir()
    try:
        removed = _simd.clear_cache()
        left = [e for e in _simd.cache_entries(folder) if e["skipped"]]
    except _simd.UnsafeCacheError as err:
        raise InputError(str(err)) from None
    except OSError as err:
        raise InputError(
            f"cannot clear the compile cache {str(folder)!r}: {err.strerror or err}; make it "
            "writable (chmod u+w) and try again"
        ) from None
    print(f"removed {removed} files from {folder}")
    for e in left:
        print(f"left {e['name']}.so: it is {e['skipped'][: -len(': skipped')]}, not a library; "
              "remove it by hand")  # fmt: skip
    return 0
