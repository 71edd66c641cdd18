"""A system whose Python functions have side effects, run as python-control runs it.

A function that counts its calls in a closure, appends to a log or writes a
global gives an answer that depends on how often, and in which order, it is
called. Tracing, probing and the compiled step call it more often than
``ct.input_output_response`` does, so such a system
(:func:`~formation_blocks.core.purity.impure_system`) is never compiled: a plain
NumPy loop calls python-control's own evaluation of the system, once per
evaluation, in python-control's order:

- first the outputs at the start, once (python-control counts the outputs so);
- discrete time: per time point the outputs, then the update, exactly
  ``ct.input_output_response``'s loop (the same answer, bit for bit);
- continuous time: fixed RK4 (or Euler) steps of at most ``dt`` within each
  output interval, the inputs interpolated linearly, then the outputs at every
  time point once the states are known (python-control's order after its
  ``solve_ivp``): the same answer to integration error.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from formation_blocks.core.ctcompat import evaluate, update_params
from formation_blocks.core.linearization import ct_vector
from formation_blocks.engine.ctforms import _inputs
from formation_blocks.engine.grid import DEFAULT_DT, METHODS, _timepts
from formation_blocks.engine.outcome import check_method, diverged, response, run_message
from formation_blocks.engine.stability import MAX_GROWTH, _diverged, growth_bound

__all__: list[str] = []


class PythonLoop:
    """A python-control system evaluated by python-control, stepped by a NumPy loop.

    Parameters
    ----------
    sys : control.InputOutputSystem
        The system (its own ``_rhs`` and ``_out`` evaluate it).
    reason : str
        Why it is not compiled (the side effect found), for the response's message.
    """

    def __init__(self, sys, reason: str):
        self.system = sys
        self.reason = reason
        self.name = sys.name or "system"
        self.state_labels = list(sys.state_labels)
        self.input_labels = list(sys.input_labels)
        self.output_labels = list(sys.output_labels)
        self.issiso = sys.issiso()
        self.timebase = (True if sys.dt is True else float(sys.dt)) if sys.dt else 0

    @property
    def nstates(self) -> int:
        return len(self.state_labels)

    @property
    def ninputs(self) -> int:
        return len(self.input_labels)

    @property
    def noutputs(self) -> int:
        return len(self.output_labels)

    def simulate(
        self,
        timepts,
        inputs=None,
        initial_state=None,
        method: str = "rk4",
        dt: float | None = None,
        check_finite: bool = True,
        params=None,
        max_growth: float | None = MAX_GROWTH,
        check_step: bool = True,
        check_error: bool = True,
    ):
        """As :meth:`CompiledModel.simulate`; ``check_step`` and ``check_error`` would
        call the functions more often than python-control does, so neither is made."""
        check_method(method, METHODS)
        if params is not None and not isinstance(params, dict):
            raise TypeError(
                f"params must be a dict of name -> value for {self.name} (its Python "
                f"functions are called directly), got {type(params).__name__}"
            )
        timepts, delta = _timepts(timepts)
        x0 = ct_vector(
            0.0 if initial_state is None else initial_state, self.nstates, "initial_state", "X0"
        )
        U = _inputs(inputs, self.ninputs, timepts.size)
        bound = growth_bound(max_growth, check_finite, x0, U)
        update_params(self.system, params)  # once, as input_output_response does
        if getattr(self.system, "outfcn", None) is not None:  # its output count, as ct finds it
            self._vector("out", timepts[0], x0, U[:, 0], self.noutputs)
        if self.timebase:
            step = self._check_discrete(delta, dt)
            X, Y, bad_at, why = self._discrete(timepts, x0, U, check_finite, bound, max_growth)
        else:
            step = self._step(dt)
            X, bad_at, why = self._continuous(
                timepts, x0, U, step, method, check_finite, bound, max_growth
            )
            Y = self._outputs(timepts, X, U, bad_at)
        message = run_message(self, method, step) + (
            f"; Python functions called as python-control calls them ({self.reason})"
        )
        result = response(
            self, timepts, Y, X, U, message, success=bad_at is None,
            params=dict(params) if isinstance(params, dict) else params,
        )  # fmt: skip
        if bad_at is not None:
            raise diverged(self, result, X, timepts, bad_at, why, step)
        return result

    def _check_discrete(self, delta, dt) -> float:
        if dt is not None:
            warnings.warn(
                f"{self.name} is a discrete-time system: it takes one update per time "
                f"point, so dt = {dt!r} (the continuous-time integration step) is ignored",
                stacklevel=4,
            )
        if delta is None:
            raise ValueError(
                f"{self.name} is a discrete-time system (dt = {self.timebase}): its timepts "
                "must be equally spaced, as ct.input_output_response requires"
            )
        if self.timebase is not True and not np.isclose(delta, self.timebase):
            raise ValueError(
                f"{self.name} is a discrete-time system with sample period {self.timebase} s: "
                f"its timepts must be spaced by it, got {delta:g} s (ct.input_output_response: "
                "'Time steps `T` must be equal to sampling time')"
            )
        return delta

    @staticmethod
    def _step(dt) -> float:
        requested = DEFAULT_DT if dt is None else dt
        if not (
            isinstance(requested, int | float | np.floating)
            and not isinstance(requested, bool)
            and requested > 0
            and math.isfinite(requested)
        ):
            raise ValueError(f"dt = {dt!r} must be a positive step in s")
        return float(requested)

    def _vector(self, which: str, t, x, u, n: int) -> np.ndarray:
        value = np.asarray(evaluate(self.system, which, t, x, u), dtype=float).reshape(-1)
        if value.size != n:
            raise ValueError(
                f"{self.name}: its {'update' if which == 'rhs' else 'output'} function gave "
                f"{value.size} values, expected {n}"
            )
        return value

    def _discrete(self, timepts, x0, U, check_finite, bound, max_growth):
        """python-control's loop: per time point y = out(t, x, u), then x = rhs(t, x, u)."""
        npts, nx, ny = timepts.size, self.nstates, self.noutputs
        X = np.full((nx, npts), np.nan)
        Y = np.full((ny, npts), np.nan)
        x = x0.copy()
        for k in range(npts):
            X[:, k] = x
            if check_finite:
                bad, why = _diverged(X[:, k : k + 1], bound, max_growth)
                if bad is not None:
                    return X, Y, k, why
            Y[:, k] = self._vector("out", timepts[k], x, U[:, k], ny)
            x = self._vector("rhs", timepts[k], x, U[:, k], nx)  # the last one too, as ct
        return X, Y, None, ""

    def _continuous(self, timepts, x0, U, step, method, check_finite, bound, max_growth):
        """Fixed steps of at most ``step`` in each output interval; the states at timepts."""
        npts, nx = timepts.size, self.nstates
        X = np.full((nx, npts), np.nan)
        X[:, 0] = x0
        x = x0.copy()

        def f(t, x, k):
            u = U[:, k] + (t - timepts[k]) / (timepts[k + 1] - timepts[k]) * (
                U[:, k + 1] - U[:, k]
            )
            return self._vector("rhs", t, x, u, nx)

        for k in range(npts - 1):
            t0, span = timepts[k], timepts[k + 1] - timepts[k]
            n = max(1, math.ceil(span / step - 1e-9))
            h = span / n
            for j in range(n):
                t = t0 + j * h
                k1 = f(t, x, k)
                if method == "rk4":
                    k2 = f(t + h / 2, x + h / 2 * k1, k)
                    k3 = f(t + h / 2, x + h / 2 * k2, k)
                    k4 = f(t + h, x + h * k3, k)
                    x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                else:
                    x = x + h * k1
            X[:, k + 1] = x
            if check_finite:
                bad, why = _diverged(X[:, k + 1 : k + 2], bound, max_growth)
                if bad is not None:
                    return X, k + 1, why
        return X, None, ""

    def _outputs(self, timepts, X, U, bad_at) -> np.ndarray:
        stop = timepts.size if bad_at is None else bad_at
        Y = np.full((self.noutputs, timepts.size), np.nan)
        for k in range(stop):
            Y[:, k] = self._vector("out", timepts[k], X[:, k], U[:, k], self.noutputs)
        return Y
