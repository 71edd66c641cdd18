"""The ``formation-blocks`` command: one subcommand per study in :mod:`formation_blocks.analysis`.

A subcommand is one :class:`Subcommand` entry in :data:`SUBCOMMANDS` naming a
study module. The module provides

``add_arguments(parser: argparse.ArgumentParser) -> None``
    its options;
``main(args: argparse.Namespace) -> int | None``
    the run, returning the exit status (None means 0).

To add ``thesis``, ``simulate`` or ``bench``, write ``analysis/<study>.py``
with those two functions and add one line to :data:`SUBCOMMANDS`.

Every error prints one line on stderr, never a traceback (``--debug``, before or
after the subcommand, prints it as well), and the exit status says what kind:
2 for an error in what the user asked for (a bad option, scenario or output
folder: argparse or :class:`formation_blocks.analysis.InputError`), 3 for a
diverged simulation (:class:`formation_blocks.SimulationError`, with the time
and the state that went bad) or a sweep in which every run failed, 1 for anything else, 130 after SIGINT (Ctrl-C)
and 143 after SIGTERM. SIGTERM is turned into an exception (:class:`Terminated`),
so a terminated run cleans up as an interrupted one does: no half-written
output folder, no worker process left running.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
import traceback
from collections.abc import Sequence
from dataclasses import dataclass

from ._signals import _SIGNALLED, Terminated, note_signal, raise_if_signalled, signalled

__all__ = ["SUBCOMMANDS", "Subcommand", "Terminated", "add_subcommands", "build_parser", "main"]

PROG = "formation-blocks"


@dataclass(frozen=True)
class Subcommand:
    """One ``formation-blocks <name>`` subcommand."""

    name: str
    """Word typed after ``formation-blocks``."""
    module: str
    """Importable module with ``add_arguments(parser)`` and ``main(args)``."""
    help: str
    """One line for ``formation-blocks --help``."""


SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand(
        "hover",
        "formation_blocks.analysis.hover",
        "one vehicle about hover: loop poles, Figures 5.1-5.3, Table 5.1 (Section 5.1)",
    ),
    Subcommand(
        "thesis",
        "formation_blocks.analysis.chapter5",
        "the Chapter 5 experiment with and without correction: Figures 5.1-5.20, J",
    ),
    Subcommand(
        "simulate",
        "formation_blocks.analysis.simulate",
        "run a scenario file (TOML): any formation, graph, trajectory, links, correction",
    ),
    Subcommand(
        "bench",
        "formation_blocks.analysis.bench",
        "engine benchmarks: thesis run vs python-control, swarm scaling, QP plugins",
    ),
    Subcommand("sweep", "formation_blocks.analysis.sweep", "a parameter sweep (TOML) on Dask"),
    Subcommand(
        "study", "formation_blocks.analysis.study", "shipped studies: study NAME --out DIR"
    ),
    Subcommand(
        "convergence",
        "formation_blocks.analysis.convergence",
        "RK4 step-size study on the thesis run (how the engine's default step was chosen)",
    ),
    Subcommand(
        "course-kit",
        "formation_blocks.analysis.course_kit",
        "what a lecturer hands out: the wheel, student notebooks, the offline site, solutions",
    ),
    Subcommand(
        "cache",
        "formation_blocks.analysis.cache",
        "the compile cache of the vectorised C: --info shows it, --clear empties it",
    ),
)


EXIT_FAILED = 1
"""An unexpected error (a bug, the machine): one line, ``--debug`` for the traceback."""
EXIT_USAGE = 2
"""A bad option, scenario or output folder (nothing was run or written)."""
EXIT_SIMULATION = 3  # = formation_blocks.analysis.EXIT_SIMULATION
"""The simulation diverged (:class:`formation_blocks.SimulationError`)."""
EXIT_INTERRUPTED = 130
"""SIGINT (Ctrl-C), 128 + 2."""
EXIT_TERMINATED = 143
"""SIGTERM, 128 + 15."""


def _raise_terminated(signum, frame):
    note_signal(signum)
    raise Terminated


def _raise_interrupt(signum, frame):
    note_signal(signum)
    signal.default_int_handler(signum, frame)


def build_parser(
    subcommands: Sequence[Subcommand] = SUBCOMMANDS, argv: Sequence[str] | None = None
) -> argparse.ArgumentParser:
    """The argument parser, with one subparser per entry of ``subcommands``.

    Parameters
    ----------
    subcommands : sequence of Subcommand
        The registry.
    argv : sequence of str, optional
        The arguments this parser will read. Given, only the module of the
        subcommand they name is imported (the others get their one line of help,
        which is all ``formation-blocks --help`` shows); without them every
        module is imported, so that any subcommand parses.

    Returns
    -------
    argparse.ArgumentParser
    """
    from formation_blocks._version import __version__

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Consensus-based formation control of quadrotors: the thesis studies.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="print the traceback of an error as well"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    only = None if argv is None else _named_command(argv)
    for child in add_subcommands(sub, subcommands, "_run", only=only):
        child.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS
        )
    return parser


def _named_command(argv: Sequence[str]) -> str:
    """The subcommand ``argv`` names (its first word that is not an option), or ""."""
    for word in argv:
        if word == "--":
            break
        if not word.startswith("-"):
            return word
    return ""


def add_subcommands(
    sub: argparse._SubParsersAction,
    entries: Sequence[Subcommand],
    run_attr: str,
    only: str | None = None,
) -> list[argparse.ArgumentParser]:
    """Add one subparser per entry, its module's options, and its ``main`` as ``run_attr``.

    Shared by the top-level command and ``formation-blocks study`` so that a study
    and a subcommand are registered the same way.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        What ``parser.add_subparsers(...)`` returned.
    entries : sequence of Subcommand
        The registry; each module is imported here.
    run_attr : str
        Attribute of the parsed namespace that receives the module's ``main``.
    only : str, optional
        Import the module of this entry only; every other entry gets a subparser
        with its help line and no options (the command line parses one
        subcommand, and need not import the others). None: every module.

    Returns
    -------
    list of argparse.ArgumentParser
        The subparsers, in the order of ``entries``.
    """
    children = []
    for entry in entries:
        child = sub.add_parser(entry.name, help=entry.help, description=entry.help)
        if only is None or entry.name == only:
            module = importlib.import_module(entry.module)
            module.add_arguments(child)
            child.set_defaults(**{run_attr: module.main})
        children.append(child)
    return children


def _one_line(err: BaseException, limit: int = 400) -> str:
    """The error message on one line (a CasADi error's first line), at most ``limit`` long."""
    lines = [" ".join(ln.split()) for ln in str(err).splitlines() if ln.strip()]
    text = lines[0] if lines else type(err).__name__
    if len(lines) > 1 and len(" ".join(lines)) <= limit:
        text = " ".join(lines)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _stopped(status: int) -> int:
    """End the ``formation-blocks`` process at once after a signal was answered.

    By then every ``finally`` has run (no half-written output, the sweep's cluster
    stopped) and the one line is printed; what is left is the interpreter's teardown,
    a second or two of freeing the library on a busy machine, and the exit hooks of
    Dask, which would wait for what was stopped already. In the command's own
    process the streams are flushed and it exits; called from Python (a test, a
    notebook), ``status`` is returned.
    """
    from formation_blocks._quiet_start import _is_cli

    if not _is_cli() or threading.current_thread() is not threading.main_thread():
        return status
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formation-blocks`` console script.

    Every error is reported as one line on stderr, never a traceback
    (``--debug`` adds it), with the exit status saying what kind it was.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after the program name; ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        Exit status: 0 on success, :data:`EXIT_USAGE` (2) for an error in the
        user's input, :data:`EXIT_SIMULATION` (3) for a diverged simulation,
        :data:`EXIT_FAILED` (1) for any other error, 130 after SIGINT and 143
        after SIGTERM.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    _SIGNALLED.clear()  # this run's signals only (main may run more than once in a process)
    name = PROG
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {
            signal.SIGINT: signal.signal(signal.SIGINT, _raise_interrupt),
            signal.SIGTERM: signal.signal(signal.SIGTERM, _raise_terminated),
        }

    def report(message: str, status: int) -> int:
        if debug:
            traceback.print_exc()
        print(f"{name}: {message}", file=sys.stderr)
        return status

    try:
        from formation_blocks.engine.codegen.simd import UnsafeCacheError
        from formation_blocks.engine.model import SimulationError

        from . import InputError

        parser = build_parser(SUBCOMMANDS, argv)  # the named subcommand's module only
        try:
            args = parser.parse_args(argv)
        except SystemExit as exit_:  # --help, --version, or a usage error (already printed)
            return int(exit_.code or 0)
        name = f"{PROG} {args.command}"
        try:
            status = int(args._run(args) or 0)
            raise_if_signalled()  # a signal whose exception was lost in the run
            return status
        except InputError as err:
            return report(f"error: {_one_line(err)}", EXIT_USAGE)
        except SimulationError as err:
            return report(f"the simulation failed: {_one_line(err, 1000)}", EXIT_SIMULATION)
        except UnsafeCacheError as err:
            return report(f"error: {_one_line(err, 1000)}", EXIT_FAILED)
        except BrokenPipeError:  # stdout closed early (| head): not an error of the run
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return EXIT_FAILED
    except KeyboardInterrupt:
        return _stopped(report("interrupted", EXIT_INTERRUPTED))
    except Terminated:
        return _stopped(report("terminated", EXIT_TERMINATED))
    except Exception as err:  # noqa: BLE001 - the one place that turns any error into a line
        if signalled() == signal.SIGTERM:  # e.g. a SystemError around the lost Terminated
            return _stopped(report("terminated", EXIT_TERMINATED))
        if signalled() == signal.SIGINT:
            return _stopped(report("interrupted", EXIT_INTERRUPTED))
        hint = "" if debug else " (--debug shows the traceback)"
        return report(f"error: {type(err).__name__}: {_one_line(err)}{hint}", EXIT_FAILED)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
