"""Model construction without the cyclic garbage collector walking the heap.

Building a swarm allocates about a million objects (n = 3000: signal tables,
connection specs, CasADi nodes), none of them garbage. Each full collection in
between walks the whole heap, about 0.1 s at n = 3000, and there are more of
them the more is allocated, so the collector's share grows like n^2
(15 % of building and compiling n = 3000). Reference counting frees as usual
while the collector is paused; a reference cycle left behind waits for the next
collection after it.
"""

from __future__ import annotations

import functools
import gc


def without_gc(fn):
    """``fn`` with the cyclic collector paused while it runs (as it was after, also on error).

    Parameters
    ----------
    fn : callable
        A function that allocates much and frees little (a model builder).

    Returns
    -------
    callable
        The same function, with the same signature and docstring.
    """

    @functools.wraps(fn)
    def paused(*args, **kwargs):
        if not gc.isenabled():  # paused already (a caller, or the user): leave it so
            return fn(*args, **kwargs)
        gc.disable()
        try:
            return fn(*args, **kwargs)
        finally:
            gc.enable()

    return paused
