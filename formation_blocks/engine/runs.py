"""The run loops of one simulation: chunks of output intervals, or the general grid.

:class:`_Runs` integrates a run once its grid is chosen
(:meth:`~formation_blocks.engine.grid._Grids._time_grid`): :meth:`_run_intervals`
evaluates ``CHUNK`` output intervals per call on numpy buffers, :meth:`_run_steps`
the fixed grid with its partial steps; both stop where the run diverged or the
model raised and say why.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from formation_blocks.engine import memory as _memory
from formation_blocks.engine.buffers import _Buffered, give_back_scratch, take_scratch
from formation_blocks.engine.integrator import CHUNK
from formation_blocks.engine.outcome import _first_line, model_raised
from formation_blocks.engine.pacing import Pace
from formation_blocks.engine.stability import _diverged

__all__: list[str] = []


class _Runs:
    """The run loops of :meth:`CompiledModel.simulate` (mixed in)."""

    def _outputs(self, timepts, X, U, P, bad_at) -> np.ndarray:
        npts = timepts.size
        if bad_at is None:
            key = ("outputs", npts)
            if key not in self._cache:  # building the map is costly for big models
                self._cache[key] = self.block.output_p.map(npts)
            Y = np.asarray(self._cache[key](timepts, X, U, P))
            return Y.reshape(self.noutputs, npts)
        Y = np.full((self.noutputs, npts), np.nan)
        good = bad_at  # the outputs of the states before the bad one
        if good:
            try:
                Yg = self.block.output_p.map(good)(timepts[:good], X[:, :good], U[:, :good], P)
                Y[:, :good] = np.asarray(Yg).reshape(self.noutputs, good)
            except RuntimeError:
                pass
        return Y

    def _locate_failure(self, fun, state, k0, count, timepts, U, P, X):
        """Step one interval at a time to find where a chunk failed; fill X up to there."""
        for k in range(k0, k0 + count):
            try:
                nxt = np.asarray(fun(state, timepts[k], U[:, k], U[:, k + 1], P)[0]).reshape(-1)
            except RuntimeError as err:
                try:  # the step raised: in its outputs at t_k, or later in the step?
                    self.block.output_p(timepts[k], X[:, k], U[:, k], P)
                except RuntimeError:
                    X[:, k + 1 :] = np.nan
                    return k, model_raised(err, True)
                X[:, k + 1] = np.nan
                return k + 1, model_raised(err, True)
            X[:, k + 1] = nxt
            if not np.all(np.isfinite(nxt)):
                return k + 1, "became non-finite"
            state = ca.DM(nxt)
        return k0 + count, ""

    def _run_steps(self, grid, x0, timepts, U, P, check_finite, bound, max_growth):
        """Integrate on the general grid (see :meth:`_time_grid`); the states at ``timepts``."""
        plan, nx = self._step_plan(timepts, grid.step, U), self.nstates
        ticks = plan["grid"]
        fun = self._tick_var(grid.method)
        nz = 2 * nx if self.block.step_p is not None else nx
        Z = np.empty((nz, ticks.size))
        Z[:, 0] = np.concatenate([x0, np.zeros(nz - nx)])
        nsteps = ticks.size - 1
        D = self._step_data(ticks[:-1], np.diff(ticks), timepts, U,
                            plan["sample"][:-1], plan["sample"][1:])  # fmt: skip
        bad_step, reason = None, ""
        state = ca.DM(Z[:, 0])
        pace = Pace(self._cache, fun, CHUNK)  # calls of bounded wall time: signals are heard
        j0 = 0
        while j0 < nsteps:
            count = pace.size(nsteps - j0)
            pace.start()
            try:
                block = np.asarray(self._chunk(fun, count)(state, D[:, j0 : j0 + count], P))
            except RuntimeError as err:
                bad_step, reason = j0 + 1, model_raised(err, check_finite)
                Z[:, j0 + 1 :] = np.nan
                break
            pace.done(count)
            block = block.reshape(nz, count)
            Z[:, j0 + 1 : j0 + count + 1] = block
            state = ca.DM(block[:, -1])
            if check_finite:
                bad, why = _diverged(block[:nx], bound, max_growth)
                if bad is not None:
                    bad_step, reason = j0 + 1 + bad, why
                    Z[:, bad_step + 1 :] = np.nan
                    break
            j0 += count
        idx, branch = plan["idx"], plan["branch"]
        X = Z[:nx, idx].copy()
        usable = branch & (idx < (nsteps + 1 if bad_step is None else bad_step))
        if np.any(usable):
            src = idx[usable]
            Db = self._step_data(ticks[src], plan["off"][usable], timepts, U)
            key = ("branches", fun, int(src.size))
            if key not in self._cache:
                self._cache[key] = fun.map(int(src.size))
            try:
                Xb = np.asarray(self._cache[key](ca.DM(Z[:, src]), Db, P))
                X[:, usable] = Xb.reshape(nz, src.size)[:nx]
            except RuntimeError as err:
                why = model_raised(err, check_finite)
                X[:, usable] = np.nan
                reason = reason or why
        X[:, branch & ~usable] = np.nan
        bad_at = None
        if bad_step is not None:  # the first output at or after the failed grid point
            bad_at = int(np.searchsorted(timepts, ticks[bad_step] - 1e-9 * grid.step))
            bad_at = min(max(bad_at, 1), timepts.size - 1)
            X[:, bad_at] = Z[:nx, bad_step]
        if check_finite:
            bad, why = _diverged(X, bound, max_growth)
            if bad is not None and (bad_at is None or bad < bad_at):
                bad_at, reason = bad, reason or why
        return X, None, bad_at, reason  # the outputs: one mapped evaluation afterwards

    def _run_intervals(self, grid, x0, timepts, U, Pdm, check_finite, bound, max_growth):
        """Integrate with one compiled function per output interval (see :meth:`_time_grid`).

        The chunks are evaluated through CasADi's ``FunctionBuffer`` on numpy arrays: the
        results land in place, with no DM on the way in or out (``DM.full`` of a block
        goes through a list of Python floats, the buffer does not).
        A chunk writes its states and outputs row by row into a scratch block kept
        with the model (:func:`~formation_blocks.engine.buffers.take_scratch`), and each block is copied, transposed, into
        the columns of the result: the only fresh memory of a run is the result itself
        (:func:`formation_blocks.engine.memory.empty`), which the response then holds without
        a copy. Before, a whole row-major copy of the run came first (87 MB at
        n = 3000, transposed afterwards).
        """
        fun = grid.fun
        npts, n_int = timepts.size, timepts.size - 1
        X = _memory.empty((self.nstates, npts))  # the result, column k = x(t_k)
        X[:, 0] = x0
        Y = _memory.empty((self.noutputs, npts))  # y(t_k) from the step at t_k
        UT = np.ascontiguousarray(U.T)
        t_all = np.ascontiguousarray(timepts, dtype=float)
        P = Pdm.full().reshape(-1)
        unrolled = self.block.param_split is not None  # a swarm: P read once, row by row
        calls: dict[int, tuple[_Buffered, np.ndarray]] = {}
        scratch = take_scratch(self._cache, min(CHUNK, n_int), self.nstates, self.noutputs)
        XS, YS = scratch  # row j = x(t_k0+j+1), y(t_k0+j) of the chunk at k0
        x_start = np.array(x0, dtype=float)  # a chunk's start, apart from what it writes
        bad_at, reason = None, ""
        pace = Pace(self._cache, fun, CHUNK)  # calls of bounded wall time: signals are heard
        k0 = 0
        try:
            while k0 < n_int:
                count = pace.size(n_int - k0)
                if count not in calls and unrolled:
                    calls[count] = (
                        _Buffered.take(self._cache, self._chunk_unrolled(fun, count)),
                        P,
                    )
                elif count not in calls:  # P once per step of the chunk, as the mapaccum takes it
                    calls[count] = (_Buffered.take(self._cache, self._chunk(fun, count)),
                                    np.tile(P, count))  # fmt: skip
                call, Ps = calls[count]
                ins = (x_start, t_all[k0 : k0 + count], UT[k0 : k0 + count].reshape(-1),
                       UT[k0 + 1 : k0 + count + 1].reshape(-1), Ps)  # fmt: skip
                if unrolled:  # each state and output its own output of the chunk: its row
                    outs = (*XS[:count], *YS[:count])
                else:
                    outs = (XS[:count].reshape(-1), YS[:count].reshape(-1))
                pace.start()
                try:
                    call(ins, outs)
                except RuntimeError as err:  # e.g. inf reaching the bounds of the correction QP
                    if not check_finite:
                        raise
                    bad_at, reason = self._locate_failure(
                        fun, ca.DM(x_start), k0, count, timepts, U, Pdm, X
                    )
                    reason = reason or _first_line(err)
                    break
                pace.done(count)
                X[:, k0 + 1 : k0 + count + 1] = XS[:count].T
                Y[:, k0 : k0 + count] = YS[:count].T
                x_start[:] = XS[count - 1]
                if check_finite:
                    bad, why = _diverged(XS[:count].T, bound, max_growth)
                    if bad is not None:
                        bad_at, reason = k0 + 1 + bad, why
                        break
                k0 += count
        finally:  # the buffers and the scratch back to the model, also after an error
            _Buffered.give_back(self._cache, [call for call, _ in calls.values()])
            give_back_scratch(self._cache, scratch)  # one kept: the largest
        return X, Y, bad_at, reason
