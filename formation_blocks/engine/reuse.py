"""Compiled models kept for reuse: by content in a bounded cache, and beside the object.

Nothing is stored on a user's system: :data:`_BESIDE` is keyed by its ``id`` and
cleaned by a weak-reference finalizer when the system goes.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict

__all__ = ["clear_models"]


class _Structures:
    """Compiled models by content key, least recently used dropped first (thread-safe).

    At most :data:`STRUCTURES` models and :data:`STRUCTURE_STATES` states in all (the
    newest is always kept): a swarm's buffers are tens of MB.
    """

    def __init__(self):
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def recall(self, key):
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                return hit[0]
            return None

    def remember(self, key, value, weight: int) -> None:
        with self._lock:
            self._items[key] = (value, weight)
            self._items.move_to_end(key)
            while len(self._items) > 1 and (
                len(self._items) > STRUCTURES
                or sum(w for _, w in self._items.values()) > STRUCTURE_STATES
            ):
                self._items.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


STRUCTURES = 32
"""Most compiled models kept for reuse by content (:func:`compile_model`)."""
STRUCTURE_STATES = 50_000
"""Most states of the compiled models kept for reuse, together."""
_STRUCTURES = _Structures()
_BESIDE: dict[int, tuple] = {}
"""``id(system) -> (weakref, content key, ids of its subsystems, {mode: model})``: the
model last bound to a live system object, kept beside it (never on it)."""


def _keep_beside(sys, key, objects, mode, model) -> None:
    beside = _BESIDE.get(id(sys))
    if beside is not None and beside[0]() is sys:
        models = beside[3] if beside[1] == key and beside[2] == objects else {}
        models[mode] = model
        _BESIDE[id(sys)] = (beside[0], key, objects, models)
        return
    try:
        ref = weakref.ref(sys)
    except TypeError:  # not weakly referable: nothing kept beside it
        return
    _BESIDE[id(sys)] = (ref, key, objects, {mode: model})
    weakref.finalize(sys, _BESIDE.pop, id(sys), None)


def clear_models() -> None:
    """Forget every compiled model kept for reuse (the next call builds afresh)."""
    _STRUCTURES.clear()
    _BESIDE.clear()
