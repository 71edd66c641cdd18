"""Keywords that were renamed, still accepted for one release with a warning.

``params`` means python-control's parameter dict everywhere in the public API;
the parameter dataclasses are passed as ``vehicle=`` (QuadrotorParams,
GroundRobotParams), ``gains=`` (VehicleGains) and ``controller=``
(ReferenceControllerParams), and the reference controller is chosen with
``correction=`` (``docs/development/names.md``). A function whose keyword was
renamed is wrapped once with :func:`renamed_keywords`: the old spelling gives
the same call as the new one and one :class:`DeprecationWarning` that names the
new keyword; both spellings at once are a ``TypeError``.
"""

from __future__ import annotations

import functools
import inspect
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

_PACKAGE = str(Path(__file__).resolve().parents[1])

RENAMED: dict[str, dict[str, str]] = {}
"""``"module.function"`` -> ``{old keyword: new keyword}``, for every wrapped function."""

MESSAGE = "{function}() keyword {old}= is now {new}="
"""The start of every warning :func:`renamed_keywords` gives (tests filter on it)."""


def _outside_stacklevel() -> int:
    """The ``stacklevel`` of the first frame outside the package: the user's call."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE):
        frame, level = frame.f_back, level + 1
    return level


def renamed_keywords(merge: dict[str, Callable] | None = None, **old_to_new: str):
    """Decorator: accept each old keyword ``old=`` as ``new=``, with a DeprecationWarning.

    Parameters
    ----------
    merge : dict, optional
        ``{old: f}`` for an old keyword whose value combines with the new one's
        instead of excluding it: ``f(old_value, new_value)`` gives the new
        keyword's value (``new_value`` is ``inspect.Parameter.empty`` when the
        call did not give it) and raises ``TypeError`` for a combination it refuses.
    **old_to_new : str
        Old keyword -> the keyword of the function's signature that replaces it.

    Returns
    -------
    callable
        The decorator. The wrapped function keeps its signature and docstring
        (``inspect.signature`` shows the new keywords only).

    Examples
    --------
    >>> @renamed_keywords(params="vehicle")
    ... def f(vehicle=None):
    ...     return vehicle
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as w:
    ...     warnings.simplefilter("always")
    ...     f(params=3), str(w[0].message).split(";")[0]
    (3, 'f() keyword params= is now vehicle=')
    """
    merge = dict(merge or {})

    def wrap(fn):
        signature = inspect.signature(fn)
        names = list(signature.parameters)
        if any(p.kind is p.VAR_POSITIONAL for p in signature.parameters.values()):
            raise TypeError(f"{fn.__qualname__}: a function with *args cannot be wrapped")
        for old, new in old_to_new.items():
            if new not in signature.parameters or old in signature.parameters:
                raise TypeError(f"{fn.__qualname__}: cannot rename {old}= to {new}=")

        @functools.wraps(fn)
        def call(*args, **kwargs):
            positional = names[: len(args)]  # no *args (refused above)
            for old in [k for k in kwargs if k in old_to_new]:
                new, value = old_to_new[old], kwargs.pop(old)
                if old in merge:
                    if new in positional:
                        i = positional.index(new)
                        args = (*args[:i], merge[old](value, args[i]), *args[i + 1 :])
                    else:
                        kwargs[new] = merge[old](value, kwargs.get(new, inspect.Parameter.empty))
                elif new in kwargs or new in positional:
                    raise TypeError(
                        f"{fn.__name__}() got both {new}= and its old name {old}=: give {new}= only"
                    )
                else:
                    kwargs[new] = value
                warnings.warn(
                    MESSAGE.format(function=fn.__name__, old=old, new=new)
                    + f"; {old}= is deprecated and will be removed",
                    DeprecationWarning,
                    stacklevel=_outside_stacklevel(),
                )
            return fn(*args, **kwargs)

        RENAMED[f"{fn.__module__}.{fn.__qualname__}"] = dict(old_to_new)
        return call

    return wrap
