"""The scenario files shipped with the package (:data:`SCENARIO_DIR`) and how a name finds its file."""

from __future__ import annotations

import os
from pathlib import Path

from formation_blocks.scenario.errors import ScenarioError

__all__ = ["SCENARIO_DIR", "list_scenarios", "scenario_path"]

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
"""Folder of the example scenarios shipped with the package."""


def list_scenarios() -> list[str]:
    """Names of the example scenarios shipped with the package, sorted.

    Returns
    -------
    list of str
        File names without ``.toml``, in :data:`SCENARIO_DIR`.

    Examples
    --------
    >>> "thesis" in list_scenarios()
    True
    """
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(scenario: str | os.PathLike) -> Path:
    """The file for a path or the bare name of a shipped scenario.

    An existing file wins; otherwise a name without a folder (``thesis`` or
    ``thesis.toml``) is looked up in :data:`SCENARIO_DIR`.

    Parameters
    ----------
    scenario : str or os.PathLike
        A path, or the name of a shipped scenario (:func:`list_scenarios`).

    Returns
    -------
    Path

    Raises
    ------
    ScenarioError
        If there is no such file and no shipped scenario of that name.
    """
    path = Path(scenario).expanduser()
    if path.is_file():
        return path
    if path.parent == Path(".") and path.suffix in ("", ".toml"):
        shipped = SCENARIO_DIR / f"{path.stem}.toml"
        if shipped.is_file():
            return shipped
    if path.is_dir():
        raise ScenarioError(None, f"{str(scenario)!r} is a folder, not a scenario file")
    raise ScenarioError(
        None,
        f"no scenario file {str(scenario)!r} and no shipped scenario of that name; "
        "shipped: " + ", ".join(list_scenarios()),
    )
