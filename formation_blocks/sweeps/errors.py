"""The errors and warnings of a sweep."""

from __future__ import annotations

__all__ = ["SweepError", "UnauthenticatedSchedulerWarning"]


class SweepError(ValueError):
    """A sweep that cannot be run; the message names the sweep key and the problem."""


class UnauthenticatedSchedulerWarning(UserWarning):
    """The sweep connects to a Dask scheduler on another machine without TLS."""
