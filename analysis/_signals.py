"""The command line's signals, recorded so that none is lost inside a long run.

Kept apart from :mod:`formation_blocks.analysis` (which imports numpy) so that the
command line installs its handlers before any heavy import.
"""

from __future__ import annotations

import signal


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` and ``with`` runs."""


_SIGNALLED: list[int] = []
"""SIGINT / SIGTERM seen by the command line's handlers in this run (:func:`note_signal`)."""


def note_signal(signum: int) -> None:
    """Record that the command line's handler saw ``signum`` (before it raises).

    The handler's exception can be lost on the way out: a signal that lands
    inside CasADi is checked by CasADi's own interrupt handler, which turns the
    pending exception into a C++ one, and the run then sees a RuntimeError (that
    a fallback may catch) or a SystemError. The record makes the signal count
    anyway (:func:`raise_if_signalled`).

    Parameters
    ----------
    signum : int
        The signal (``signal.SIGINT`` or ``signal.SIGTERM``).
    """
    _SIGNALLED.append(signum)


def signalled() -> int | None:
    """The first signal :func:`note_signal` recorded in this run, or None.

    Returns
    -------
    int or None
        ``signal.SIGINT``, ``signal.SIGTERM`` or None.
    """
    return _SIGNALLED[0] if _SIGNALLED else None


def raise_if_signalled() -> None:
    """Raise the exception of a recorded signal (:class:`Terminated`, KeyboardInterrupt)."""
    seen = signalled()
    if seen is not None:
        raise Terminated if seen == signal.SIGTERM else KeyboardInterrupt
