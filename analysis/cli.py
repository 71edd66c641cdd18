"""The ``formation-blocks`` command: one subcommand per study in :mod:`formation_blocks.analysis`.

A subcommand is one :class:`Subcommand` entry in :data:`SUBCOMMANDS` naming a
study module. The module provides

``add_arguments(parser: argparse.ArgumentParser) -> None``
    its options;
``main(args: argparse.Namespace) -> int | None``
    the run, returning the exit status (None means 0).

To add ``thesis``, ``simulate`` or ``bench``, write ``analysis/<study>.py``
with those two functions and add one line to :data:`SUBCOMMANDS`.

Errors in what the user asked for -- a bad option (argparse) or an
:class:`formation_blocks.analysis.InputError` raised by the study -- print one line on stderr
and exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["SUBCOMMANDS", "Subcommand", "build_parser", "main"]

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
    Subcommand(
        "convergence",
        "formation_blocks.analysis.convergence",
        "RK4 step-size study on the thesis run (how the engine's default step was chosen)",
    ),
    Subcommand(
        "cache",
        "formation_blocks.analysis.cache",
        "the compile cache of the vectorised C: --info shows it, --clear empties it",
    ),
)


def build_parser(subcommands: Sequence[Subcommand] = SUBCOMMANDS) -> argparse.ArgumentParser:
    """The argument parser, with one subparser per entry of ``subcommands``."""
    from formation_blocks import __version__

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Consensus-based formation control of quadrotors: the thesis studies.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in subcommands:
        module = importlib.import_module(command.module)
        child = sub.add_parser(command.name, help=command.help, description=command.help)
        module.add_arguments(child)
        child.set_defaults(_run=module.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formation-blocks`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after the program name; ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        Exit status: 0 on success, 2 for an error in the user's input.
    """
    from . import InputError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # --help, --version, or a usage error (already printed)
        return int(exit_.code or 0)
    try:
        status = args._run(args)
    except InputError as err:
        print(f"{PROG} {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
