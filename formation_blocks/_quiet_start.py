"""Ctrl-C while the ``formation-blocks`` command is still importing exits quietly.

The console script imports this package (CasADi, python-control, matplotlib:
a second or more) before :func:`formation_blocks.analysis.cli.main` can set up
its handlers, so an interrupt then would print a ``KeyboardInterrupt``
traceback. When, and only when, this process is that command
(``formation-blocks ...`` or ``python -m formation_blocks``), SIGINT is made to
print one line and exit at once with status 130 until the command line takes
over (:func:`formation_blocks.analysis.cli.main` restores the usual handler).
Imported as a library, nothing changes.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

CLI_MODULES = ("formation_blocks", "formation_blocks.analysis.cli")


def _is_cli() -> bool:
    argv = list(getattr(sys, "orig_argv", sys.argv))
    if any(os.path.basename(a) == "formation-blocks" for a in argv[:2]):
        return True
    return "-m" in argv and argv[argv.index("-m") + 1 : argv.index("-m") + 2] in (
        [m] for m in CLI_MODULES
    )


def _exit_quietly(signum, frame):  # pragma: no cover - exercised in a subprocess
    # Nothing is open or half-written yet: exit at once. (Raising SystemExit here
    # is not enough: an exception inside a C extension's import, numpy's for one,
    # is turned into an ImportError with a traceback.)
    os.write(2, b"formation-blocks: interrupted\n")
    os._exit(130)


def install() -> None:
    """Make SIGINT exit quietly if this process is the command and nothing else set it."""
    if threading.current_thread() is not threading.main_thread() or not _is_cli():
        return
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _exit_quietly)


install()
