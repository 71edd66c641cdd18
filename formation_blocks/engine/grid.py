"""The output times of a run and the grid it is integrated on.

:class:`_Grids` decides, per call, how a model steps between its output times
(:meth:`_time_grid`): one update per time point in discrete time, one compiled
function per output interval when the step divides an even spacing, else the
fixed grid ``t0 + j dt`` with one partial step to each output instant off it
(:meth:`_step_plan`). :func:`check_run_size` refuses a run too large to hold or to
finish before anything is allocated.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from formation_blocks.core.compose import _try_expand
from formation_blocks.engine.integrator import UNROLL

__all__ = ["DEFAULT_DT", "check_run_size"]

DEFAULT_DT = 0.01
"""Default RK4 step [s], from the convergence study ``formation-blocks convergence``
(``analysis/convergence.py``): on the thesis run, 10 ms changes J_total by
1.2e-6 (relative) and the vehicle positions by 0.2 mm against a 0.3 ms
reference, with and without correction. Halving it costs twice the time for
errors far below what a figure shows."""

METHODS = ("rk4", "euler")
MAX_STEPS = 10**9
"""Most fixed steps one run may take."""
MAX_BYTES = 4 * 2**30
"""Most memory the arrays of one run (states, outputs, inputs) may take."""


@dataclass
class _Grid:
    """How :meth:`CompiledModel.simulate` integrates between the output times."""

    step: float
    """The integration step [s] (the spacing for discrete time)."""
    fun: ca.Function | None
    """``(x, t0, u0, u1, P) -> x`` per output interval, or None for the general grid."""
    method: str = "rk4"
    fast: tuple | None = None
    """``(step, ticks, steps, mode, external)`` of :meth:`_Grids._fast_grid`, the compiled
    step's mode and whether ``fun`` is compiled C, when ``fun`` is its interval."""


def _timepts(timepts) -> tuple[np.ndarray, float | None]:
    """Output times (increasing) and their spacing, None when uneven."""
    timepts = np.asarray(timepts, dtype=float).reshape(-1)
    if timepts.size < 2 or not np.all(np.isfinite(timepts)):
        raise ValueError("timepts must hold at least two finite, increasing times")
    spacing = np.diff(timepts)
    if np.any(spacing <= 0):
        raise ValueError(
            f"timepts must be increasing: timepts[{int(np.argmax(spacing <= 0)) + 1}] = "
            f"{timepts[int(np.argmax(spacing <= 0)) + 1]:g} s follows "
            f"{timepts[int(np.argmax(spacing <= 0))]:g} s"
        )
    delta = float(spacing[0])
    even = np.allclose(spacing, delta, rtol=1e-9, atol=1e-12)
    return timepts, delta if even else None


def check_run_size(
    nstates: int,
    nvalues: int,
    npts: float,
    nsteps: float,
    what: str,
    interval_steps: float = 0.0,
    ninputs: int = 0,
) -> None:
    """Refuse a run too large to hold or to finish, before anything is allocated.

    Parameters
    ----------
    nstates : int
        States of the model.
    nvalues : int
        Values stored per time point (states, outputs and inputs, of all runs).
    npts : float
        Output time points.
    nsteps : float
        Fixed integration steps (of all runs).
    what : str
        The model's name, for the message.
    interval_steps : float
        Most steps between two output instants: past ``UNROLL`` they are one
        CasADi ``mapaccum``, which holds every step's state and inputs of the
        interval at once.
    ninputs : int
        Inputs of the model (of all runs).

    Raises
    ------
    ValueError
        If the sizes are not finite, the arrays would pass :data:`MAX_BYTES`, the
        steps :data:`MAX_STEPS`, or one interval's ``mapaccum`` :data:`MAX_BYTES`.
    """
    values = [float(v) for v in (npts, nsteps, interval_steps)]
    if not all(math.isfinite(v) for v in values):  # an overflowed size is a refusal
        raise ValueError(
            f"{what}: the run's size is not finite ({npts!r} time points, {nsteps!r} steps); "
            "check the duration, output step and dt"
        )
    nbytes = 8.0 * nvalues * npts
    if nbytes > MAX_BYTES:
        raise ValueError(
            f"{what}: {npts:.3g} time points x {nvalues} values would need "
            f"{nbytes / 2**30:.3g} GiB (limit {MAX_BYTES / 2**30:.0f} GiB); "
            "use a larger output step or a shorter duration"
        )
    if nsteps > MAX_STEPS:
        raise ValueError(
            f"{what}: {nsteps:.3g} integration steps ({nstates} states) is more than the "
            f"{MAX_STEPS:.0e} one run may take; use a larger dt or a shorter duration"
        )
    interval_bytes = 8.0 * interval_steps * (nstates + 3 * ninputs + 1)
    if interval_steps > UNROLL and interval_bytes > MAX_BYTES:
        raise ValueError(
            f"{what}: {interval_steps:.3g} integration steps between two output instants "
            f"would need {interval_bytes / 2**30:.3g} GiB in one step of the engine (limit "
            f"{MAX_BYTES / 2**30:.0f} GiB); use a smaller output step"
        )


def _check_size(model, timepts: np.ndarray, dt: float, runs: int = 1) -> None:
    nsteps = (timepts[-1] - timepts[0]) / dt
    widest = float(np.max(np.diff(timepts), initial=0.0)) / dt if np.isfinite(dt) else 0.0
    nvalues = (model.nstates + model.noutputs + model.ninputs) * runs
    check_run_size(
        model.nstates, nvalues, timepts.size, nsteps * runs, model.name,
        interval_steps=widest, ninputs=model.ninputs * runs,
    )  # fmt: skip


class _Grids:
    """Output times and the grid they are integrated on (mixed into ``CompiledModel``)."""

    def _time_grid(self, timepts, dt, method: str, runs: int = 1, integrate: bool = True):
        """The output times and how to integrate between them (a :class:`_Grid`).

        ``integrate=False`` (a check, no run follows): the steps are not counted
        towards :data:`CSTEP_BUILD_STEPS` and no compiled step is loaded or built.

        * discrete time (:attr:`timebase`): one update per time point, which
          must be evenly spaced by the sample period (any spacing for
          ``dt=True``), exactly as ``ct.input_output_response``;
        * evenly spaced times whose spacing (and the sample period) the step
          divides: one compiled function per output interval, mapped over the
          run (the thesis run; ``dt`` None takes :data:`DEFAULT_DT` shortened
          to divide the spacing);
        * anything else (uneven times, a ``dt`` that does not divide the
          spacing, output instants between sample instants): the fixed grid
          ``t0 + j dt`` (plus the sample instants), and every output instant
          off that grid reached by one partial step from the grid point before
          it, so the integration does not depend on the output times.
        """
        timepts, delta = _timepts(timepts)
        if self.timebase:
            _check_size(self, timepts, np.inf, runs=runs)
            return timepts, self._discrete_grid(timepts, delta, dt)
        requested = DEFAULT_DT if dt is None else dt
        if not (
            isinstance(requested, int | float | np.floating)
            and not isinstance(requested, bool)
            and requested > 0
            and math.isfinite(requested)
        ):
            raise ValueError(f"dt = {dt!r} must be a positive step in s")
        requested = float(requested)
        _check_size(self, timepts, requested, runs=runs)  # before anything is built
        fast = self._fast_grid(delta, requested, exact=dt is not None)
        if fast is not None:
            step, ticks, steps = fast
            total = (timepts.size - 1) * ticks * steps * runs
            compiled = self._compiled_step_mode(total) if integrate else False
            if compiled == "load" and not self._worth_loading(
                self._integrator(step, ticks, steps, method), total
            ):
                compiled = False  # too little work to pay for looking the library up
            fun = self._integrator(step, ticks, steps, method, compiled)
            external = fun.class_name() == "External"  # a compiled step was loaded or built
            return timepts, _Grid(step, fun, method, (*fast, compiled, external))
        return timepts, _Grid(requested, None, method)

    def _fast_grid(self, delta, requested: float, exact: bool):
        """``(step, ticks, steps)`` when one function per output interval fits, else None."""
        if delta is None:
            return None
        span = self.sample_period or delta
        if self.sample_period:
            ratio = delta / self.sample_period
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                return None
        ticks = max(1, math.ceil(span / requested - 1e-9))
        step = span / ticks
        if exact and abs(step - requested) > 1e-12 * span:
            return None
        return step, ticks, int(round(delta / span))

    def _discrete_grid(self, timepts, delta, dt) -> _Grid:
        if dt is not None:
            warnings.warn(
                f"{self.name} is a discrete-time system: it takes one update per time "
                f"point, so dt = {dt!r} (the continuous-time integration step) is ignored",
                stacklevel=4,
            )
        if self.nstates and delta is None:
            raise ValueError(
                f"{self.name} is a discrete-time system (dt = {self.timebase}): its timepts "
                "must be equally spaced, as ct.input_output_response requires"
            )
        if self.nstates and self.timebase is not True and not np.isclose(delta, self.timebase):
            raise ValueError(
                f"{self.name} is a discrete-time system with sample period {self.timebase} s: "
                f"its timepts must be spaced by it, got {delta:g} s (ct.input_output_response: "
                "'Time steps `T` must be equal to sampling time')"
            )
        key = ("discrete",)
        if key not in self._cache:
            nx, nu, blk = self.nstates, self.ninputs, self.block
            x, t0 = ca.MX.sym("x", nx), ca.MX.sym("t0")
            u0, u1 = ca.MX.sym("u0", nu), ca.MX.sym("u1", nu)
            P = ca.MX.sym("P", self.nparams)
            xn = blk.step_p(t0, x, u0, P) if blk.step_p is not None else ca.MX(nx, 1)
            y0 = blk.output_p(t0, x, u0, P)  # y[k] = h(t_k, x[k], u[k]), as python-control
            fun = ca.Function("interval", [x, t0, u0, u1, P], [xn, y0])
            self._cache[key] = _try_expand(fun, cse=False) if blk.compiled else fun
        step = delta if delta is not None else float(timepts[1] - timepts[0])
        return _Grid(step, self._cache[key])

    def _step_plan(self, timepts: np.ndarray, dt: float, U: np.ndarray) -> dict:
        """The fixed grid of :meth:`_time_grid`'s general case and where each output lies on it.

        The grid is ``t0 + j dt``, plus the sample instants and the time points
        where the linearly interpolated inputs bend (RK4 keeps its order only
        on smooth pieces); every other output instant is a branch: one partial
        step from the grid point before it.
        """
        t0, tf = float(timepts[0]), float(timepts[-1])
        tol = 1e-9 * dt
        grid = t0 + dt * np.arange(int(np.floor((tf - t0) / dt + 1e-9)) + 1)
        if U.shape[0] and timepts.size > 2:  # where the interpolated inputs bend: a step
            slope = np.diff(U, axis=1) / np.diff(timepts)  # across a kink would lose RK4's order
            scale = np.max(np.abs(slope), axis=1, initial=0.0)[:, None]
            bend = np.any(np.abs(np.diff(slope, axis=1)) > 1e-12 * np.maximum(scale, 1.0), axis=0)
            grid = np.union1d(grid, timepts[1:-1][bend])
        period = self.sample_period
        instants = np.zeros(0)
        if period:  # the sampled blocks update exactly at t0 + m T
            instants = t0 + period * np.arange(int(np.floor((tf - t0) / period + 1e-9)) + 1)
            grid = np.union1d(grid, instants)
        grid = grid[np.concatenate([[True], np.diff(grid) > tol])]
        sample = np.zeros(grid.size, dtype=bool)
        sample[np.minimum(np.searchsorted(grid, instants - tol), grid.size - 1)] = True
        idx = np.searchsorted(grid, timepts + tol, side="right") - 1
        off = timepts - grid[idx]
        return {"grid": grid, "sample": sample, "idx": idx, "off": off, "branch": off > tol}

    @staticmethod
    def _step_data(t, h, timepts, U, s=None, e=None) -> np.ndarray:
        """Columns ``[t, h, u(t), u(t+h/2), u(t+h), s, e]`` (inputs linear between timepts)."""
        rows = [t, h]
        for tq in (t, t + h / 2, t + h):
            rows += [np.interp(tq, timepts, U[j]) for j in range(U.shape[0])]
        zero = np.zeros(t.size)
        rows += [zero if s is None else s.astype(float), zero if e is None else e.astype(float)]
        return np.vstack(rows)
