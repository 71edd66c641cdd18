"""``formation-blocks study NAME --out DIR``: the shipped studies, one registry line each.

A study is one :class:`Study` entry in :data:`STUDIES` naming a module with

``add_arguments(parser: argparse.ArgumentParser) -> None``
    its options (``--out`` included);
``main(args: argparse.Namespace) -> int | None``
    the run, raising :class:`formation_blocks.analysis.InputError` for bad input.

That is the contract of a ``formation-blocks`` subcommand
(:mod:`formation_blocks.analysis.cli`), and a study is registered with the same
:class:`~formation_blocks.analysis.cli.Subcommand` record and
:func:`~formation_blocks.analysis.cli.add_subcommands` loop as a subcommand. A
study module is imported only when ``formation-blocks study`` is parsed. Studies
built on the sweep layer use :func:`formation_blocks.analysis.sweep.run_sweep` and
:func:`~formation_blocks.analysis.sweep.add_sweep_options`.
"""

from __future__ import annotations

import argparse

from .cli import Subcommand as Study
from .cli import add_subcommands

__all__ = ["Study", "STUDIES", "add_arguments", "main"]


STUDIES: tuple[Study, ...] = (
    Study(
        "feedback",
        "formation_blocks.analysis.study_feedback",
        "when does formation feedback help? >= 1000 runs paired with/without correction",
    ),
    Study(
        "network",
        "formation_blocks.analysis.study_network",
        "delays, packet loss, link and vehicle failures against the thesis's robustness claims",
    ),
    Study(
        "governors",
        "formation_blocks.analysis.study_governors",
        "reference governors vs the thesis controller: J_total, J_ref, completion, limits",
    ),
    Study(
        "heterogeneous",
        "formation_blocks.analysis.study_heterogeneous",
        "mixed masses, limits and vehicle types: nominal vs own limits vs MPC",
    ),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", metavar="STUDY", required=True)
    add_subcommands(sub, STUDIES, "_study")


def main(args: argparse.Namespace) -> int | None:
    return args._study(args)
