"""The error of a scenario that cannot be run: :class:`ScenarioError`, naming the dotted key."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic_core import PydanticCustomError

__all__ = ["ScenarioError"]


class ScenarioError(ValueError):
    """A scenario that cannot be run: names the dotted key and the problem.

    Parameters
    ----------
    key : str or None
        Dotted key the problem concerns (``"graph.seed"``,
        ``"formation.positions[3]"``), or None for the file as a whole.
    problem : str
        What is wrong, and if possible what to do.
    source : str, optional
        The scenario file, prefixed to the message.

    Examples
    --------
    >>> str(ScenarioError("run.duration", "must be positive, got -1", source="a.toml"))
    'a.toml: run.duration: must be positive, got -1'
    """

    def __init__(self, key: str | None, problem: str, source: str | None = None):
        self.key = key
        self.problem = problem
        self.source = source
        parts = [p for p in (source, key, problem) if p]
        super().__init__(": ".join(parts))

    def __reduce__(self):  # pickled with its arguments (a Dask worker's error reaches the client)
        return type(self), (self.key, self.problem, self.source)

    def within(self, prefix: str) -> ScenarioError:
        """The same error with its key below ``prefix`` (``start`` -> ``x.start``).

        Parameters
        ----------
        prefix : str
            Dotted key to put in front.

        Returns
        -------
        ScenarioError
        """
        key = f"{prefix}.{self.key}" if self.key else prefix
        return ScenarioError(key, self.problem, self.source)

    def from_source(self, source: str | None) -> ScenarioError:
        """The same error, reported for the file ``source``.

        Parameters
        ----------
        source : str or None
            The scenario file.

        Returns
        -------
        ScenarioError
        """
        return ScenarioError(self.key, self.problem, source)


def _describe(value: Any) -> str:
    """A value as the error messages show it (TOML spelling where it differs)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        return f"an array {list(value)!r}" if len(repr(value)) < 60 else "an array"
    return repr(value)


def _quoted(options) -> str:
    return ", ".join(f'"{o}"' for o in options)


def _problem(key: str | None, problem: str) -> PydanticCustomError:
    """A schema check's failure, ``key`` relative to the table (None: the key that failed)."""
    return PydanticCustomError("scenario", "{problem}", {"problem": problem, "key": key})
