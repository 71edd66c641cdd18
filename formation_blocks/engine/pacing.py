"""How much one CasADi call of a run loop may do: bounded wall time, so signals are heard.

A CasADi call (interpreted or compiled C) does not return to Python until it is done,
and Python runs its signal handlers only between calls: a call of a minute leaves
SIGINT and SIGTERM unanswered for a minute. The run loops
(:mod:`formation_blocks.engine.runs`, :mod:`formation_blocks.engine.batch`) therefore
size each call from the measured time of the ones before: a first call of one output
interval (or step), then as many as :data:`CALL_SECONDS` affords, at most ``CHUNK``.
The rate is kept with the model's structure, so the next run starts at the right
size. Each interval is the same function on the same numbers whatever the size of the
call around it, so the result is the same bit for bit.
"""

from __future__ import annotations

import time

__all__ = ["CALL_SECONDS"]

CALL_SECONDS = 0.1
"""Wall time one call of a run loop aims at; between two calls Python answers signals."""


class Pace:
    """The size of the next call of one loop, from the time per item measured so far.

    Parameters
    ----------
    cache : dict
        The model's structure cache, where the rate of ``key`` is kept.
    key : hashable
        What is called (its function), so that runs of it share the rate.
    largest : int
        Most items one call may take (the loop's ``CHUNK``).
    """

    def __init__(self, cache: dict, key, largest: int):
        self.cache, self.key, self.largest = cache, ("pace", key), int(largest)
        self.started = 0.0

    def size(self, remaining: int) -> int:
        """Items for the next call: 1 while the rate is unknown, then a power of two
        (or ``largest``) that :data:`CALL_SECONDS` affords, never more than ``remaining``."""
        rate = self.cache.get(self.key)
        if rate is None:
            return 1 if remaining > 1 else remaining
        afford = CALL_SECONDS / rate if rate > 0 else float(self.largest)
        if afford >= self.largest:
            count = self.largest
        else:
            count = 1
            while 2 * count <= afford:
                count *= 2
        return max(1, min(count, remaining))

    def start(self) -> None:
        """Just before the call."""
        self.started = time.perf_counter()

    def done(self, count: int) -> None:
        """Just after a call of ``count`` items: the rate of this loop, per item."""
        rate = (time.perf_counter() - self.started) / max(1, count)
        kept = self.cache.get(self.key)
        # a slower call counts at once (signals wait on it); a faster one half, so that
        # one quick call among slow ones does not make the next call too long
        self.cache[self.key] = rate if kept is None or rate > kept else (kept + rate) / 2
