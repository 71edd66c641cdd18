"""``formation-blocks study NAME --out DIR``: the shipped studies, one registry line each.

A study is one :class:`Study` entry in :data:`STUDIES` naming a module with

``add_arguments(parser: argparse.ArgumentParser) -> None``
    its options (``--out`` included);
``main(args: argparse.Namespace) -> int | None``
    the run, raising :class:`formation_blocks.analysis.InputError` for bad input.

That is the contract of a ``formation-blocks`` subcommand
(:mod:`formation_blocks.analysis.cli`); a study module is imported only when
``formation-blocks study`` is parsed. Studies built on the sweep layer use
:func:`formation_blocks.analysis.sweep.run_sweep` and
:func:`~formation_blocks.analysis.sweep.add_sweep_options`
(``/work/notes/study_registry.md``).
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import dataclass

__all__ = ["Study", "STUDIES", "add_arguments", "main"]


@dataclass(frozen=True)
class Study:
    """One ``formation-blocks study <name>``."""

    name: str
    """Word typed after ``formation-blocks study``."""
    module: str
    """Importable module with ``add_arguments(parser)`` and ``main(args)``."""
    help: str
    """One line for ``formation-blocks study --help``."""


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
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", metavar="STUDY", required=True)
    for study in STUDIES:
        module = importlib.import_module(study.module)
        child = sub.add_parser(study.name, help=study.help, description=study.help)
        module.add_arguments(child)
        child.set_defaults(_study=module.main)


def main(args: argparse.Namespace) -> int | None:
    return args._study(args)
