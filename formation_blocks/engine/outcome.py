"""How a run ends: its response, or the error that names where and why it stopped.

One place for what every run path reports: :func:`response` (the
``ct.TimeResponseData`` with python-control's labels), :func:`model_raised` (the
reason when the model itself raised) and :class:`SimulationError`.
"""

from __future__ import annotations

import re
from enum import Enum

import control as ct
import numpy as np

from formation_blocks.engine import memory as _memory

__all__ = ["RunStatus", "SimulationError"]


class RunStatus(Enum):
    """How a simulation ended."""

    FINISHED = "finished"
    DIVERGED = "diverged"
    LIMITS_INFEASIBLE = "limits infeasible"


class SimulationError(RuntimeError):
    """A simulation diverged or was refused as numerically unstable.

    Attributes
    ----------
    response : control.TimeResponseData or None
        What was computed up to the failure (later states NaN); None when
        the run was refused before it started.
    time : float
        Time of the failure [s] (the start time for a refused run).
    state : str
        Label of the state that went bad (for a refused run: the state that
        dominates the fastest unstable mode).
    run : int or None
        In a batch (:meth:`CompiledModel.simulate_batch`): the index of the run
        that failed; None for a single run.
    """

    def __init__(
        self,
        message: str,
        response=None,
        time: float | None = None,
        state: str | None = None,
        run: int | None = None,
    ):
        super().__init__(message)
        self.response = response
        self.time = time
        self.state = state
        self.run = run


def _first_line(err: Exception) -> str:
    """The cause of a CasADi error: its last line without the source location."""
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
    if not lines:
        return type(err).__name__
    cause = re.sub(r"^\S*\.(cpp|cxx|hpp|h):\d+:\s*", "", lines[-1])
    return cause[:300]


def model_raised(err: Exception, check_finite: bool) -> str:
    """The reason a watched run stops because the model raised ``err``.

    Every run path (a chunk, a branch step, the outputs) ends this way: an
    unwatched run (``check_finite`` False) raises ``err`` itself instead.
    """
    if not check_finite:
        raise err
    return "the model raised: " + _first_line(err)


def response(
    model, timepts, Y, X, U, message: str, success: bool = True, params=None
) -> ct.TimeResponseData:
    """``ct.TimeResponseData`` of ``model`` with python-control's labels and title.

    ``Y`` and ``X`` made by this call and held nowhere else are handed over
    without a copy (:class:`formation_blocks.engine.memory.Handover`).
    """
    return ct.TimeResponseData(
        timepts,
        _memory.Handover(Y),
        _memory.Handover(X),
        U,
        issiso=model.issiso,
        output_labels=model.output_labels,
        input_labels=model.input_labels,
        state_labels=model.state_labels,
        sysname=model.name,
        title="Input/output response for " + model.name,
        return_x=True,
        message=message,
        success=success,
        params=params,
    )


def run_message(model, method: str, dt: float) -> str:
    """How the run was integrated, for the response's ``message``."""
    if model.timebase:
        return f"discrete time (dt = {model.timebase}): one update per time point"
    return f"{method} with dt = {dt:g} s"


def check_method(method, methods) -> None:
    """Refuse an integration method that is not one of ``methods``."""
    if method not in methods:
        raise ValueError(f"method = {method!r}: choose one of {', '.join(methods)}")


def diverged(model, result, X, timepts, bad_at: int, reason: str, dt: float) -> SimulationError:
    """The error of a run that stopped at ``timepts[bad_at]``, ``result`` its response.

    Names the time and the state of largest magnitude there (non-finite first).
    """
    X_bad = X[:, bad_at]
    magnitude = np.where(np.isfinite(X_bad), np.abs(X_bad), np.inf)
    k_bad = int(np.argmax(magnitude))
    state = model.state_labels[k_bad] if model.nstates else "-"
    t_bad = float(timepts[bad_at])
    return SimulationError(
        f"{model.name}: the simulation diverged at t = {t_bad:.4g} s "
        f"({state} = {X_bad[k_bad]:.3g}: {reason}); it stopped there and the "
        f"states after that time are NaN. Try a smaller dt (now {dt:g} s) or check "
        "the model and its parameters.",
        response=result,
        time=t_bad,
        state=state,
    )
