"""The fixed-step integration of a compiled model: steps, output intervals, chunks.

:class:`_Integrators` builds, once per structure and kept in the model's cache,
the CasADi functions a run evaluates: one RK4 or Euler step (:meth:`_tick`, SX
where the model allows), one output interval of sample periods and steps
(:meth:`_integrator`, a swarm's cut into its runs by
:meth:`_split_interval`), ``CHUNK`` intervals in one call (:meth:`_chunk`,
:meth:`_chunk_unrolled`) and the step of any length of the general grid
(:meth:`_tick_var`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from formation_blocks.core.compose import _try_expand

__all__ = ["compile_stats"]

COMPILE_STATS = {"models": 0, "integrators": 0}
"""How many models were composed and integration steps built (each a
compilation to CasADi functions) since import: a parameter change never adds
to these."""


def compile_stats() -> dict:
    """A copy of :data:`COMPILE_STATS`: compare before and after to count compiles.

    Returns
    -------
    dict
        ``models`` (composed models) and ``integrators`` (RK4 steps built) so far.
    """
    return dict(COMPILE_STATS)


CHUNK = 50
"""Output intervals integrated per CasADi call (fewer Python round trips)."""
UNROLL = 64
"""Fixed steps per output interval written out; more are one ``mapaccum``."""
SX_TICK_STATES = 2000
"""Largest model whose step is expanded to one SX function. Past it the step stays
MX around the (SX) right-hand side: the RK4 vector arithmetic then runs as a few
whole-vector operations instead of tens of thousands of scalar interpreter
instructions (n = 300: 0.66 s against 0.77 s CPU, the same numbers bit for bit)."""


def _step(f, dt: float, method: str, x: list, t, ua, um, ub, first=None, fused=None) -> list:
    """One fixed step of ``dx/dt = f(t, x, u)`` over the state pieces ``x`` (a list).

    ``f(t, pieces, u)`` gives the pieces' rates; ``first``: the rates at ``(t, x, ua)``
    when already known. ``x`` is one whole vector or a swarm's runs: the arithmetic is
    elementwise, so the pieces give the whole vector's numbers. ``fused``: per piece
    None or the compiled ``(stage, combine)`` of :func:`formation_blocks.engine.codegen.simd.rk4_kernels`,
    which compute the same expressions in one pass.
    """
    fused = fused or [None] * len(x)

    def stage(h, ks):  # x + h k
        return [xi + h * ki if kern is None else kern[0](xi, ki, h)
                for xi, ki, kern in zip(x, ks, fused)]  # fmt: skip

    k1 = first if first is not None else f(t, x, ua)
    if method == "rk4":  # the classical Runge-Kutta step
        k2 = f(t + dt / 2, stage(dt / 2, k1), um)
        k3 = f(t + dt / 2, stage(dt / 2, k2), um)
        k4 = f(t + dt, stage(dt, k3), ub)
        return [xi + dt / 6 * (a + 2 * b + 2 * c + d) if kern is None
                else kern[1](xi, a, b, c, d, dt / 6)
                for xi, a, b, c, d, kern in zip(x, k1, k2, k3, k4, fused)]  # fmt: skip
    return stage(dt, k1)  # Euler


class _Integrators:
    """The integration steps of a :class:`~formation_blocks.engine.model.CompiledModel` (mixed in)."""

    def _update_output(self) -> ca.Function:
        """``(t, x, u, P) -> (dx/dt, y)``: one graph where the model has it (composed)."""
        blk = self.block
        if blk.update_output_p is not None:
            return blk.update_output_p
        key = ("update_output",)
        if key not in self._cache:
            t, x = ca.MX.sym("t"), ca.MX.sym("x", self.nstates)
            u, P = ca.MX.sym("u", self.ninputs), ca.MX.sym("P", self.nparams)
            dx = blk.update_p(t, x, u, P) if blk.update_p is not None else ca.MX(self.nstates, 1)
            self._cache[key] = ca.Function(
                "update_output", [t, x, u, P], [dx, blk.output_p(t, x, u, P)]
            )
        return self._cache[key]

    def _tick(self, dt: float, method: str, with_output: bool = False) -> ca.Function:
        """One fixed step ``(x, t, u_t, u_mid, u_end, P) -> x(t + dt)``, SX when possible.

        ``with_output``: also ``y(t, x, u_t)``, from the same evaluation as the
        first stage (a correction QP there is solved once for both).
        """
        key = ("tick", dt, method, with_output)
        if key not in self._cache:
            COMPILE_STATS["integrators"] += 1
            nx, nu, blk = self.nstates, self.ninputs, self.block
            x, t = ca.MX.sym("x", nx), ca.MX.sym("t")
            ua, um, ub = (ca.MX.sym(s, nu) for s in ("ua", "um", "ub"))
            P = ca.MX.sym("P", self.nparams)
            split = self._split()
            if split is not None:  # a swarm: P sliced once for the four evaluations
                xn, y = self._split_step(
                    dt, method, self._slices(x, P), t, ua, um, ub, with_output
                )
                xn = self._whole(xn)
            else:

                def f(tt, xx, uu):
                    return [
                        blk.update_p(tt, xx[0], uu, P)
                        if blk.update_p is not None
                        else ca.MX(nx, 1)
                    ]

                first = None
                if with_output:
                    k1, y = self._update_output()(t, x, ua, P)
                    first = [k1]
                (xn,) = _step(f, dt, method, [x], t, ua, um, ub, first)
            outs = [xn, y] if with_output else [xn]
            fun = ca.Function("tick", [x, t, ua, um, ub, P], outs)
            sx = blk.compiled and nx <= SX_TICK_STATES
            self._cache[key] = _try_expand(fun, cse=False) if sx else fun
        return self._cache[key]

    def _split(self):
        """The swarm's :class:`~formation_blocks.core.compose.Split`, or None (not a swarm)."""
        return self.block.param_split if self.nstates > SX_TICK_STATES else None

    def _slices(self, x, P) -> tuple[list, list]:
        """``x`` and ``P`` cut into the swarm's runs (:class:`~formation_blocks.core.compose.Split`)."""
        split = self._split()
        ps = [ca.reshape(P[s : s + r * c], r, c) for s, r, c in split.params]
        if split.states is None:
            return [x], ps
        return [ca.reshape(x[s : s + r * c], r, c) for s, r, c in split.states], ps

    def _split_step(self, dt, method, slices, t, ua, um, ub, with_output=False):
        """One step of a swarm on its runs' states: ``(x_1..x_m, y or None)``, x whole.

        The rates are the split functions' (:class:`~formation_blocks.core.compose.Split`)
        written into the caller's graph (inlined), so each stage's states go to the
        kernels as they are computed, and each run's rates come back on their own: no
        slice of x, no concatenation of dx/dt, no copy of the functions' outputs per
        evaluation (36 000 doubles of 150 000 at n = 1000). The arithmetic of each run is
        the whole-vector step's, element by element, so the numbers are the same.
        """
        split = self._split()
        xs, ps = slices

        def f(tt, xx, uu):
            return split.update.call([tt, *xx, uu, *ps], True, False)

        first, y = None, None
        if with_output:
            *first, y = split.update_output.call([t, *xs, ua, *ps], True, False)
        fused = None
        if self._cache.get("simd") and split.states is not None:
            from formation_blocks.engine.codegen.simd import rk4_kernels

            fused = [rk4_kernels(r, c) for _, r, c in split.states]
        return _step(f, dt, method, xs, t, ua, um, ub, first, fused), y

    @staticmethod
    def _whole(pieces: list) -> ca.MX:
        """The runs' states as the one state vector."""
        if len(pieces) == 1:  # one run of identical blocks (a plain interconnect): a column
            return ca.reshape(pieces[0], -1, 1)
        return ca.vertcat(*[ca.reshape(v, -1, 1) for v in pieces])

    def _integrator(
        self, dt: float, ticks: int, steps: int, method: str, compiled: bool = False
    ) -> ca.Function:
        """One output interval: ``steps`` sample periods of ``ticks`` fixed steps each.

        ``(x, t0, u0, u1, P) -> (x(t0 + span), y(t0))``: the outputs at the
        interval's start come from the first step's own evaluation of the
        model (:meth:`_tick` ``with_output``), not from a second one. The
        step function is built (and expanded to SX) once; the interval calls
        it, so its size does not grow with the number of steps (many steps:
        one ``mapaccum``).

        ``compiled``: ``"build"`` or ``"load"`` (only a library built before): the
        same function written as C (:mod:`formation_blocks.engine.codegen.cstep`), where the
        model allows it; else the CasADi one.
        """
        key = ("interval", dt, ticks, steps, method, compiled)
        if key in self._cache:
            return self._cache[key]
        if compiled:  # small models: the whole interval as C, the QP inside, the same numbers
            from formation_blocks.engine.codegen.cstep import compiled_step

            built = self._cache.get(("interval", dt, ticks, steps, method, "build"))
            fun = self._integrator(dt, ticks, steps, method)
            if built is not None:  # a build is never undone by a later "load"
                fun = built
            else:
                step = compiled_step(fun, self.block.param_default, build=compiled == "build")
                fun = step or fun
            if fun.class_name() == "External":  # the step check's df/dx is worth C too
                self._cache["cstep_used"] = True
            self._cache[key] = fun
            return fun
        nx, nu = self.nstates, self.ninputs
        blk = self.block
        if self._split() is not None and blk.step_p is None and ticks <= UNROLL:
            self._cache[key] = self._split_interval(dt, ticks, steps, method)
            return self._cache[key]
        if steps == 1 and blk.step_p is None and 1 < ticks <= UNROLL and nu:
            self._cache[key] = self._rows_interval(dt, ticks, method)
            return self._cache[key]
        tick = self._tick(dt, method)
        first = self._tick(dt, method, with_output=True)
        x = ca.MX.sym("x", nx)
        t0 = ca.MX.sym("t0")
        u0 = ca.MX.sym("u0", nu)
        u1 = ca.MX.sym("u1", nu)
        P = ca.MX.sym("P", self.nparams)
        span = dt * ticks * steps

        def u_at(t):  # inputs interpolated linearly over the interval, as python-control does
            return u0 + (t - t0) / span * (u1 - u0) if nu else u0

        sel = ca.DM(self._cache.get("sampled_mask", np.zeros(nx)))
        xs = x
        y0 = None
        for m in range(steps):
            tm = t0 + m * ticks * dt
            if blk.step_p is not None:
                nxt = blk.step_p(tm, xs, u_at(tm), P)  # x[k+1] from the inputs at t_k ...
            j0 = 0
            if m == 0:  # the first step also gives the outputs at t0
                if ticks <= UNROLL:
                    u_first = [u_at(tm + shift) for shift in (0.0, dt / 2, dt)]
                else:  # the inputs as the mapaccum below writes them (the same rounding)
                    base = (tm - t0) / span
                    u_first = [u0 + (u1 - u0) * (base + 0.0 + shift / span) if nu else u0
                               for shift in (0.0, dt / 2, dt)]  # fmt: skip
                xs, y0 = first(xs, tm, *u_first, P)
                j0 = 1
            if ticks <= UNROLL:
                for j in range(j0, ticks):
                    t = tm + j * dt
                    xs = tick(xs, t, u_at(t), u_at(t + dt / 2), u_at(t + dt), P)
            elif ticks > j0:  # many steps per interval: one mapaccum, not an unrolled graph
                offsets = ca.DM(np.arange(j0, ticks)[None, :] * dt)
                frac = offsets / span
                ones = ca.DM.ones(1, ticks - j0)

                base = (tm - t0) / span
                rows = [
                    ca.mtimes(u0, ones) + ca.mtimes(u1 - u0, base + frac + shift / span)
                    if nu
                    else ca.MX(0, ticks - j0)
                    for shift in (0.0, dt / 2, dt)
                ]
                run = tick.mapaccum(ticks - j0)
                xs = run(xs, tm + offsets, *rows, P)[:, -1]
            if blk.step_p is not None:
                xs = sel * nxt + (1 - sel) * xs  # ... takes effect at t_k + T
        fun = ca.Function("interval", [x, t0, u0, u1, P], [xs, y0])
        if blk.compiled and steps * ticks == 1:
            fun = _try_expand(fun, cse=False)
        self._cache[key] = fun
        return fun

    def _rows_interval(self, dt: float, ticks: int, method: str) -> ca.Function:
        """:meth:`_integrator`'s interval of ``ticks`` steps (no sampled blocks), its inputs
        written as three rows, not three expressions per step.

        Every input value is computed as ``u_at`` of :meth:`_integrator` writes it
        (``u0 + (t - t0) / span * (u1 - u0)`` with ``t = t0 + j dt`` and its half and
        whole steps), elementwise on rows, and the steps after the first are one
        ``mapaccum`` of the same step function: the unrolled interval's numbers.
        Built in a few CasADi operations, where the unrolled interval writes five per
        input value and step.
        """
        nx, nu = self.nstates, self.ninputs
        tick = self._tick(dt, method)
        first = self._tick(dt, method, with_output=True)
        x, t0 = ca.MX.sym("x", nx), ca.MX.sym("t0")
        u0, u1 = ca.MX.sym("u0", nu), ca.MX.sym("u1", nu)
        P = ca.MX.sym("P", self.nparams)
        span = dt * ticks
        tm = t0 + 0 * ticks * dt
        offsets = ca.DM([[j * dt for j in range(1, ticks)]])
        times = tm + offsets  # t_j = tm + j dt for the steps after the first, elementwise
        du = ca.repmat(u1 - u0, 1, ticks - 1)
        # as the unrolled graph has them: CasADi folds (t0 + c) - t0 to c, not
        # ((t0 + c) + dt/2) - t0, so the first step's inputs and the steps' starts are
        # constants over span, the half and whole steps after the first computed
        fracs = [offsets / span, (times + dt / 2 - t0) / span, (times + dt - t0) / span]
        rows = [ca.repmat(u0, 1, ticks - 1) + ca.repmat(frac, nu, 1) * du for frac in fracs]
        u_first = [u0 + shift / span * (u1 - u0) for shift in (0.0, dt / 2, dt)]
        xs, y0 = first(x, tm, *u_first, P)
        xs = tick.mapaccum(ticks - 1)(xs, times, *rows, P)[:, -1]
        return ca.Function("interval", [x, t0, u0, u1, P], [xs, y0])

    def _check_interval(self, dt: float, ticks: int, method: str) -> ca.Function:
        """One output interval of ``ticks`` steps for the error check, ``(x, t0, u0, u1, P)
        -> x(t0 + ticks dt)``: one ``mapaccum`` of the step, no outputs (the check reads
        none), so it costs one step function to build, not two and a graph per step."""
        key = ("check_interval", dt, ticks, method)
        if key not in self._cache:
            nx, nu = self.nstates, self.ninputs
            tick = self._tick(dt, method)
            x, t0 = ca.MX.sym("x", nx), ca.MX.sym("t0")
            u0, u1 = ca.MX.sym("u0", nu), ca.MX.sym("u1", nu)
            P = ca.MX.sym("P", self.nparams)
            times = t0 + ca.DM([[j * dt for j in range(ticks)]])
            if nu:
                du = ca.repmat(u1 - u0, 1, ticks)
                rows = [ca.repmat(u0, 1, ticks) + ca.repmat((tq - t0) / (dt * ticks), nu, 1) * du
                        for tq in (times, times + dt / 2, times + dt)]  # fmt: skip
            else:
                rows = [ca.MX(0, ticks)] * 3
            end = tick.mapaccum(ticks)(x, times, *rows, P)[:, -1]
            self._cache[key] = ca.Function("check_interval", [x, t0, u0, u1, P], [end])
        return self._cache[key]

    def _split_interval(self, dt: float, ticks: int, steps: int, method: str) -> ca.Function:
        """:meth:`_integrator`'s interval for a swarm: x and P cut into runs once, not per step.

        The steps are calls of one step function on the runs' states
        (:meth:`_split_step_function`), so between the first and the last step no state
        vector is sliced, concatenated or copied out of a function; the numbers are
        those of the chained ticks.
        """
        COMPILE_STATS["integrators"] += 1
        nx, nu = self.nstates, self.ninputs
        x, t0 = ca.MX.sym("x", nx), ca.MX.sym("t0")
        u0, u1 = ca.MX.sym("u0", nu), ca.MX.sym("u1", nu)
        P = ca.MX.sym("P", self.nparams)
        span = dt * ticks * steps

        def u_at(t):  # inputs interpolated linearly over the interval, as python-control does
            return u0 + (t - t0) / span * (u1 - u0) if nu else u0

        xr, ps = self._slices(x, P)
        y0 = None
        for m in range(steps):
            tm = t0 + m * ticks * dt
            for j in range(ticks):
                t = tm + j * dt
                u_t = [u_at(t + shift) for shift in (0.0, dt / 2, dt)]
                if m == 0 and j == 0:  # the first step also gives the outputs at t0
                    *xr, y0 = self._split_step_function(dt, method, True).call([t, *u_t, *xr, *ps])
                else:
                    xr = self._split_step_function(dt, method).call([t, *u_t, *xr, *ps])
        return ca.Function("interval", [x, t0, u0, u1, P], [self._whole(xr), y0])

    def _split_step_function(self, dt: float, method: str, with_output: bool = False):
        """:meth:`_split_step` as one function ``(t, u_t, u_mid, u_end, x_1..x_m, p_1..p_k)``.

        Gives ``(x_1..x_m)`` at ``t + dt`` (and ``y`` at ``t`` with ``with_output``). The
        interval calls it once per step: its four evaluations of the model are written
        into it once (inlined), not once per step. Writing them in is costly (their
        gathers' index lists are copied), so an interval of ten steps with all 40
        inlined is slow to build for large swarms; called, the steps
        are the same operations in the same order, evaluated as fast (the callee's work
        vector is shared by its calls: half the interval's).
        """
        key = ("split_step", dt, method, with_output)
        if key not in self._cache:
            split = self._split()
            runs = split.states or ((0, self.nstates, 1),)
            xs = [ca.MX.sym(f"x{i}", r, c) for i, (_, r, c) in enumerate(runs)]
            ps = [ca.MX.sym(f"p{i}", r, c) for i, (_, r, c) in enumerate(split.params)]
            t = ca.MX.sym("t")
            us = [ca.MX.sym(s, self.ninputs) for s in ("ua", "um", "ub")]
            xn, y = self._split_step(dt, method, (xs, ps), t, *us, with_output)
            self._cache[key] = ca.Function(
                "split_step", [t, *us, *xs, *ps], xn + ([y] if with_output else [])
            )
        return self._cache[key]

    def _chunk(self, fun: ca.Function, count: int) -> ca.Function:
        key = ("chunk", fun, count)
        if key not in self._cache:  # built once per size, not on every call
            self._cache[key] = fun.mapaccum(count)
        return self._cache[key]

    def _chunk_unrolled(self, fun: ca.Function, count: int) -> ca.Function:
        """:meth:`_chunk` written out as ``count`` calls of ``fun`` that all read one ``P``.

        ``(x0, t0s, U0, U1, P) -> (x_1, ..., x_count, y_0, ..., y_count-1)`` with ``P``
        one column: the columns of what ``fun.mapaccum(count)`` gives for ``count``
        copies of ``P``, bit for bit (the same function on the same numbers), each its
        own output so that it lands in its own row of the result (no concatenation to
        build or to copy through). For a swarm's MX interval it is built in
        milliseconds, where the ``mapaccum`` takes 0.35 s (n = 1000) to 1.4 s
        (n = 3000) per chunk size, and it needs no ``count`` copies of ``P`` (10 MB
        a chunk at n = 1000).
        """
        key = ("chunk_unrolled", fun, count)
        if key not in self._cache:
            x0 = ca.MX.sym("x0", fun.sparsity_in(0))
            t0 = ca.MX.sym("t0", 1, count)
            U0 = ca.MX.sym("U0", fun.size1_in(2), count)
            U1 = ca.MX.sym("U1", fun.size1_in(3), count)
            P = ca.MX.sym("P", fun.sparsity_in(4))
            x, xs, ys = x0, [], []
            for k in range(count):
                x, y = fun(x, t0[k], U0[:, k], U1[:, k], P)
                xs.append(x)
                ys.append(y)
            self._cache[key] = ca.Function(f"chunk{count}", [x0, t0, U0, U1, P], xs + ys)
        return self._cache[key]

    def integrator(self, timepts, dt: float | None = None, method: str = "rk4") -> ca.Function:
        """The whole run as one CasADi function ``(x0, U, P) -> X``.

        ``U`` is (ninputs, len(timepts)), ``X`` (nstates, len(timepts) - 1):
        the states at ``timepts[1:]``. It is built once per grid and takes
        the parameter vector ``P`` (:meth:`param_vector`) as an input, so
        ``integrator(...).map(runs)`` integrates many parameter sets at once
        (:meth:`simulate_batch` does that). No checks are made here.
        """
        timepts, grid = self._time_grid(timepts, dt, method)
        if grid.fun is None:
            raise ValueError(
                "integrator() needs evenly spaced timepts and a dt that divides their spacing "
                "(and the sample period); use simulate() for any other grid"
            )
        fun = grid.fun
        n_int = timepts.size - 1
        x0 = ca.MX.sym("x0", self.nstates)
        U = ca.MX.sym("U", self.ninputs, timepts.size)
        P = ca.MX.sym("P", self.nparams)
        X, _ = self._chunk(fun, n_int)(x0, ca.DM(timepts[:-1]).T, U[:, :-1], U[:, 1:], P)
        return ca.Function("trajectory", [x0, U, P], [X], ["x0", "U", "P"], ["X"])

    def _tick_var(self, method: str) -> ca.Function:
        """One step of any length: ``(z, d, P) -> z`` for the general grid.

        ``z`` is the state, followed (with sampled blocks) by the sampled
        blocks' next values; ``d = [t, h, u(t), u(t+h/2), u(t+h), s, e]``:
        ``s`` = 1 when ``t`` is a sample instant (the next values are computed
        from the state there), ``e`` = 1 when ``t + h`` is one (they take
        effect then), as in :meth:`_integrator`.
        """
        key = ("tick_var", method)
        if key in self._cache:
            return self._cache[key]
        COMPILE_STATS["integrators"] += 1
        nx, nu, blk = self.nstates, self.ninputs, self.block
        sampled = blk.step_p is not None
        z = ca.MX.sym("z", 2 * nx if sampled else nx)
        d = ca.MX.sym("d", 4 + 3 * nu)
        P = ca.MX.sym("P", self.nparams)
        x, t, h = z[:nx], d[0], d[1]
        ua, um, ub = d[2 : 2 + nu], d[2 + nu : 2 + 2 * nu], d[2 + 2 * nu : 2 + 3 * nu]
        if sampled:
            nxt = ca.if_else(d[2 + 3 * nu] > 0.5, blk.step_p(t, x, ua, P), z[nx:], True)

        def f(tt, xx, uu):
            return blk.update_p(tt, xx, uu, P) if blk.update_p is not None else ca.MX(nx, 1)

        if method == "rk4":
            k1 = f(t, x, ua)
            k2 = f(t + h / 2, x + h / 2 * k1, um)
            k3 = f(t + h / 2, x + h / 2 * k2, um)
            k4 = f(t + h, x + h * k3, ub)
            xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:
            xn = x + h * f(t, x, ua)
        if sampled:
            sel = ca.DM(self._cache.get("sampled_mask", np.zeros(nx)))
            jump = sel * nxt + (1 - sel) * xn
            xn = ca.vertcat(ca.if_else(d[3 + 3 * nu] > 0.5, jump, xn), nxt)
        fun = ca.Function("tick_var", [z, d, P], [xn])
        sx = blk.compiled and nx <= SX_TICK_STATES
        self._cache[key] = _try_expand(fun, cse=False) if sx else fun
        return self._cache[key]
