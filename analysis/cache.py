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
    if not os.path.lexists(folder):
        lines.append("  not created yet: 0 libraries")
        return "\n".join(lines)
    try:
        _, fd = _simd._open_cache()
    except _simd.UnsafeCacheError as err:
        lines.append(f"  NOT USED: {err}")
        return "\n".join(lines)
    os.close(fd)
    entries = _simd.cache_entries(folder)
    total = sum(e["bytes"] for e in entries)
    noun = "library" if len(entries) == 1 else "libraries"
    lines.append(f"  private (mode 0700, yours): {len(entries)} {noun}, {total / 1024:.0f} KiB")
    for e in entries:
        state = "verified" if e["verified"] else "does not verify (rebuilt on next use)"
        built = e["record"].get("built", "?")
        lines.append(f"  {e['name']}.so  {e['bytes'] / 1024:.0f} KiB  built {built}  {state}")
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
    try:
        removed = _simd.clear_cache()
    except _simd.UnsafeCacheError as err:
        raise InputError(str(err)) from None
    print(f"removed {removed} files from {_simd.cache_dir()}")
    return 0
