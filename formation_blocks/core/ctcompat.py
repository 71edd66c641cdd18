"""Every use of python-control's private attributes, in one place.

python-control 0.10 keeps a system's working parameter values in
``_current_params``, fills them with ``_update_params`` (call time over
interconnect over block) and evaluates an interconnection through ``_rhs`` and
``_out``. The library needs these to resolve parameters as python-control does
and to stamp copies of a wired vehicle; nothing else reads them. When a
python-control release renames them, this module is the one to change
(``tests/test_layers.py`` fails on a private attribute used anywhere else).
"""

from __future__ import annotations

__all__ = [
    "PRIVATE",
    "current_params",
    "evaluate",
    "replace_update_params",
    "set_params",
    "update_params",
]

PRIVATE = frozenset({"_current_params", "_update_params", "_rhs", "_out"})
"""The python-control attributes this module wraps."""


def current_params(sys) -> dict:
    """The parameter values ``sys`` evaluates with now (python-control's working copy).

    Parameters
    ----------
    sys : control.InputOutputSystem

    Returns
    -------
    dict
    """
    return sys._current_params


def update_params(sys, params: dict | None) -> None:
    """Push ``params`` into ``sys`` and its subsystems, as python-control does at call time.

    Parameters
    ----------
    sys : control.InputOutputSystem
    params : dict or None
    """
    sys._update_params(params)


def replace_update_params(sys, push) -> None:
    """Make ``sys`` push its params with ``push(params)`` instead of python-control's own.

    python-control's update and output functions of an interconnection call
    ``self._update_params(params)`` first; the scoped push of a
    :class:`~formation_blocks.core.diagram.Diagram` takes its place.

    Parameters
    ----------
    sys : control.InterconnectedSystem
    push : callable
        ``push(params)``, params a dict or None.
    """
    sys._update_params = push


def set_params(sys, params: dict, current: dict | None = None) -> None:
    """Give ``sys`` its own ``params`` and working values (a stamped copy).

    Parameters
    ----------
    sys : control.InputOutputSystem
    params : dict
        Its ``params``.
    current : dict, optional
        Its working values; a copy of ``params`` when None.
    """
    sys.params = dict(params)
    sys._current_params = dict(params if current is None else current)


def evaluate(sys, which: str, t, x, u):
    """``sys``'s right-hand side (``"rhs"``) or output (``"out"``) with its working values.

    Parameters
    ----------
    sys : control.InterconnectedSystem
    which : {"rhs", "out"}
    t, x, u
        Time, state and input.

    Returns
    -------
    numpy.ndarray
    """
    return (sys._rhs if which == "rhs" else sys._out)(t, x, u)
