"""Many parameter sets of one compiled model in one CasADi call.

:class:`_Batch` maps one chunk of output intervals over the runs, each run's
parameter vector read once, on numpy buffers; a general grid runs the runs one
after the other.
"""

from __future__ import annotations

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.engine import memory as _memory
from formation_blocks.engine.buffers import _Buffered
from formation_blocks.engine.ctforms import _inputs
from formation_blocks.engine.grid import METHODS
from formation_blocks.engine.integrator import CHUNK
from formation_blocks.engine.outcome import SimulationError, check_method, response, run_message
from formation_blocks.engine.pacing import Pace

__all__: list[str] = []


class _Batch:
    """Many parameter sets in one call (mixed into ``CompiledModel``)."""

    def simulate_batch(
        self,
        timepts,
        params,
        inputs=None,
        initial_state=None,
        method: str = "rk4",
        dt: float | None = None,
        check_finite: bool = True,
        check_error: bool = True,
    ) -> list[ct.TimeResponseData]:
        """Simulate many parameter sets of this compiled model in one CasADi call.

        Parameters
        ----------
        timepts, inputs, method, dt, check_finite
            As for :meth:`simulate` (the inputs are shared by every run).
        params : sequence of dict, or array (nparams, runs)
            One python-control params dict per run (each resolved as
            :meth:`param_vector` does), or the parameter vectors as columns.
            A system whose Python functions have side effects (see
            :func:`~formation_blocks.core.purity.impure_system`) is not compiled:
            each run is python-control's own evaluation in a NumPy loop, as
            :meth:`simulate` runs it, and takes only dicts.
        initial_state : array_like, optional
            (nstates,) for every run, or (nstates, runs).
        check_error : bool
            Watch each run's integration error over the whole run, as
            :meth:`simulate` does (with ``check_finite``); False switches it off.

        Returns
        -------
        list of control.TimeResponseData
            One per run, in order. A run that diverged raises
            :class:`SimulationError` naming the run (``.run`` its index).
            Each run's states and outputs are its own C-order block of one
            (runs, n, len(timepts)) array, handed to the response without a copy.
        """
        check_method(method, METHODS)
        impure = self._cache.get("impure")
        if impure and self.system is not None:  # its functions called only as ct calls them
            return self._batch_python(timepts, params, inputs, initial_state, method, dt,
                                      check_finite, impure)  # fmt: skip
        if isinstance(params, np.ndarray) and params.dtype != object:
            Pm = np.asarray(params, dtype=float)
            if Pm.ndim != 2 or Pm.shape[0] != self.nparams or not np.all(np.isfinite(Pm)):
                raise ValueError(
                    f"params: an array must be ({self.nparams}, runs) of finite values, "
                    f"got shape {Pm.shape}"
                )
        else:
            Pm = np.column_stack([self.param_vector(p) for p in params])
        runs = Pm.shape[1]
        timepts, grid = self._time_grid(timepts, dt, method, runs=runs)
        dt = grid.step
        U = _inputs(inputs, self.ninputs, timepts.size)
        X0 = self._batch_starts(initial_state, runs)
        if check_finite:
            for r in range(runs):
                self._check_step(float(timepts[0]), X0[:, r], U[:, 0], Pm[:, r], dt, method)
        if grid.fun is None:  # the general grid: one run after the other
            return self._batch_one_by_one(timepts, Pm, U, X0, method, dt, check_finite,
                                          check_error)  # fmt: skip
        X, Ys = self._batch_intervals(grid.fun, timepts, U, Pm, X0)
        for r in range(runs):
            bad = ~np.all(np.isfinite(X[r]), axis=0)
            if check_finite and np.any(bad):
                at = float(timepts[int(np.argmax(bad))])
                raise SimulationError(
                    f"{self.name}: run {r} of the batch diverged at t = {at:.4g} s; "
                    "simulate it alone for details",
                    time=at,
                    run=r,
                )
        if ("outputs_batch", runs) not in self._cache:
            self._cache[("outputs_batch", runs)] = self.block.output_p.map(runs)
        last = self._cache[("outputs_batch", runs)](timepts[-1], X[:, :, -1].T, U[:, -1], Pm)
        Ys[:, :, -1] = np.asarray(last).T  # the last instant is the start of no step
        message = run_message(self, method, dt)
        results = [
            response(self, timepts, Ys[r], X[r], U, message + f" (batch run {r})")
            for r in range(runs)  # run r's own block of this call's result
        ]
        if check_finite and check_error:  # each run's error over the whole run, as simulate
            for r in range(runs):
                err = self._check_error(timepts, X[r], U, Pm[:, r], dt, method, grid.fast)
                if err is not None:
                    raise SimulationError(f"run {r} of the batch: {err}", response=results[r],
                                          time=err.time, state=err.state, run=r)  # fmt: skip
        return results

    def _batch_starts(self, initial_state, runs: int) -> np.ndarray:
        """The initial states as (nstates, runs): one for every run, or one per run."""
        if initial_state is None:
            return np.zeros((self.nstates, runs))
        X0 = np.asarray(initial_state, dtype=float)
        X0 = X0.reshape(-1, 1) if X0.ndim == 1 else X0
        X0 = np.broadcast_to(X0, (self.nstates, runs)) if X0.shape[1] == 1 else X0
        if X0.shape != (self.nstates, runs) or not np.all(np.isfinite(X0)):
            raise ValueError(
                f"initial_state must be {self.nstates} finite values or "
                f"({self.nstates}, {runs}), got shape {np.shape(initial_state)}"
            )
        return X0

    def _batch_python(self, timepts, params, inputs, initial_state, method, dt, check_finite,
                      impure) -> list[ct.TimeResponseData]:  # fmt: skip
        """:meth:`simulate_batch` of a system with side effects: each run python-control's
        own evaluation in a NumPy loop (:class:`~formation_blocks.engine.pyloop.PythonLoop`),
        one after the other, its functions called only as python-control calls them."""
        from formation_blocks.engine.pyloop import PythonLoop

        if isinstance(params, np.ndarray) or not all(isinstance(p, dict) for p in params):
            raise TypeError(
                f"params of {self.name}: give one dict of name -> value per run (its Python "
                f"functions have a side effect, {impure}, so they are called directly and a "
                "parameter vector cannot reach them)"
            )
        sets = list(params)
        X0 = self._batch_starts(initial_state, len(sets))
        loop = PythonLoop(self.system, impure)
        responses = []
        for r, p in enumerate(sets):
            try:
                resp = loop.simulate(timepts, inputs, X0[:, r], method=method, dt=dt,
                                     check_finite=check_finite, params=p)  # fmt: skip
            except SimulationError as err:
                err.run = r
                raise
            resp.message += f" (batch run {r})"
            responses.append(resp)
        return responses

    def _batch_intervals(self, fun, timepts, U, Pm, X0) -> tuple[np.ndarray, np.ndarray]:
        """States and outputs of ``runs`` runs, ``CHUNK`` output intervals per call.

        One mapped function per chunk size takes each run's parameter vector once
        (not once per step) and the shared time points and inputs once; it runs
        on numpy buffers (``Function.buffer``), so nothing is converted to CasADi
        matrices. Returns X (runs, nstates, len(timepts)) and the outputs at
        the starts of the intervals, Y (runs, noutputs, len(timepts)), the last
        column left to the caller.
        """
        nx, ny, nu, npar = self.nstates, self.noutputs, self.ninputs, self.nparams
        runs, n_int = Pm.shape[1], timepts.size - 1
        # run r's states and outputs, each one C-order block: what its response holds
        Xr = _memory.empty((runs, nx, timepts.size))
        Yr = _memory.empty((runs, ny, timepts.size))
        Xr[:, :, 0] = X0.T
        P_in = np.ascontiguousarray(Pm.T)  # the buffers hold column after column
        x_in = np.ascontiguousarray(X0.T)
        taken: dict = {}  # this call's buffers (a buffer is not shared between threads)
        pace = Pace(self._cache, ("batch", fun, runs), CHUNK)  # bounded calls: signals heard
        k0 = 0
        try:
            while k0 < n_int:
                count = pace.size(n_int - k0)
                key = ("batch", fun, count, runs)
                if key not in self._cache:
                    x, p = ca.MX.sym("x", nx), ca.MX.sym("P", npar)
                    t = ca.MX.sym("t", 1, count)
                    ua, ub = ca.MX.sym("ua", nu, count), ca.MX.sym("ub", nu, count)
                    X, Y = self._chunk(fun, count)(x, t, ua, ub, ca.repmat(p, 1, count))
                    one = ca.Function("run_chunk", [x, t, ua, ub, p], [X, Y])
                    self._cache[key] = one.map("batch_chunk", "serial", runs, [1, 2, 3], [])
                call = taken.get(key)
                if (
                    call is None
                ):  # one buffer per chunk size, out of the pool while this call has it
                    call = taken[key] = _Buffered.take(self._cache, self._cache[key])
                t_in = np.ascontiguousarray(timepts[k0 : k0 + count])
                ua_in = np.ascontiguousarray(U[:, k0 : k0 + count].T)
                ub_in = np.ascontiguousarray(U[:, k0 + 1 : k0 + count + 1].T)
                x_out, y_out = np.empty((runs, count, nx)), np.empty((runs, count, ny))
                pace.start()
                try:
                    call((x_in, t_in, ua_in, ub_in, P_in), (x_out.reshape(-1), y_out.reshape(-1)))
                except RuntimeError as err:
                    raise RuntimeError(f"{self.name}: the batch failed in t = "
                                       f"[{timepts[k0]:g}, {timepts[k0 + count]:g}] s") from err  # fmt: skip
                pace.done(count)
                Xr[:, :, k0 + 1 : k0 + count + 1] = x_out.transpose(0, 2, 1)
                Yr[:, :, k0 : k0 + count] = y_out.transpose(0, 2, 1)
                x_in = np.ascontiguousarray(x_out[:, -1])
                k0 += count
        finally:
            _Buffered.give_back(self._cache, taken.values())
        return Xr, Yr

    def _batch_one_by_one(self, timepts, Pm, U, X0, method, dt, check_finite, check_error):
        """:meth:`simulate_batch` on the general grid: the runs one after the other."""
        responses = []
        for r in range(Pm.shape[1]):
            try:
                resp = self.simulate(timepts, U, X0[:, r], method=method, dt=dt,
                                     check_finite=check_finite, params=Pm[:, r],
                                     check_step=False, check_error=check_error)  # fmt: skip
            except SimulationError as err:
                err.run = r  # the run's own error, named by its index in the batch
                raise
            resp.message += f" (batch run {r})"
            responses.append(resp)
        return responses
