"""The compiled simulation engine: a block diagram in, one fast function out.

:func:`compile_model` reads a python-control system (or a
:class:`~formation_blocks.core.diagram.Diagram`) once: it composes the CasADi
definitions of its blocks along the wiring (sparse, identical blocks batched,
see :mod:`formation_blocks.core.compose`) into one right-hand side, and builds a
fixed-step integrator around it. :func:`simulate` then runs a whole
simulation in a single CasADi call and returns ``ct.TimeResponseData`` with
the labels ``ct.input_output_response`` gives.

Sampled blocks (networked links) run at their own period with a zero-order
hold: during [t_k, t_k+T) a sampled block holds x[k]; x[k+1] = f(x[k], u(t_k))
is computed from the inputs at t_k and takes effect at t_k+T, exactly as a
discrete-time python-control system behaves.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import threading
import warnings
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field
from enum import Enum

import casadi as ca
import control as ct
import numpy as np

import formation_blocks.core.compose as _composer
from formation_blocks.core.adapt import symbolic_block, system_key, system_objects
from formation_blocks.core.block import SymbolicBlock, pack_params
from formation_blocks.core.compose import _try_expand, compose
from formation_blocks.core.diagram import Diagram, sparse_wiring
from formation_blocks.core.linearization import ct_vector, linearize_block
from formation_blocks.core.linearization import linearize as _linearize_system
from formation_blocks.core.resolve import resolve_params
from formation_blocks.engine import memory as _memory
from formation_blocks.engine.nogc import without_gc

__all__ = [
    "CompiledModel",
    "compile_model",
    "simulate",
    "linearize",
    "SimulationError",
    "RunStatus",
    "DEFAULT_DT",
    "compile_stats",
]

DEFAULT_DT = 0.01
"""Default RK4 step [s], from the convergence study ``formation-blocks convergence``
(``analysis/convergence.py``): on the thesis run, 10 ms changes J_total by
1.2e-6 (relative) and the vehicle positions by 0.2 mm against a 0.3 ms
reference, with and without correction. Halving it costs twice the time for
errors far below what a figure shows."""

METHODS = ("rk4", "euler")
CHUNK = 50
"""Output intervals integrated per CasADi call (fewer Python round trips)."""
UNROLL = 64
"""Fixed steps per output interval written out; more are one ``mapaccum``."""
MAX_GROWTH = 1e12
"""A state larger than this times the largest initial state or input (at
least 1) ends the run with :class:`SimulationError`: divergence is caught long
before inf."""
STEP_CHECK_STATES = 2000
"""Largest model whose start linearization is checked against the step."""
RK4_STABLE_RADIUS = 2.6
"""RK4 keeps |R(z)| <= 1 on the half-disc |z| <= this, Re z <= 0 (the largest such
radius is 2.6156): a step whose every eigenvalue has |lambda dt| <= it is within the
limit for every stable mode, which a norm of the Jacobian proves without an eigenvalue."""
SX_TICK_STATES = 2000
"""Largest model whose step is expanded to one SX function. Past it the step stays
MX around the (SX) right-hand side: the RK4 vector arithmetic then runs as a few
whole-vector operations instead of tens of thousands of scalar interpreter
instructions (n = 300: 0.66 s against 0.77 s CPU, the same numbers bit for bit)."""
CSTEP_MIN_STEPS = 500
"""Fewest fixed steps (over all runs of a call) for which a small model's interval is
compiled to C (:mod:`formation_blocks.engine.codegen.cstep`) when its library is already in the
cache (loading it costs about 20-60 ms); a short run is done sooner without it."""
CSTEP_BUILD_STEPS = 40_000
"""Fixed steps a model integrates in one process (all its calls and runs together)
before its compiled interval is *built*, by default (``compile_model(simd=None)``).
gcc takes 2-3 s on an idle machine for the thesis step (20-40 s for networked ones
beside other work) and saves about 50 us per step (thesis: 0.095 -> 0.037 s CPU a
12 s run), so the build pays for itself after about 40 000 steps, 33 thesis runs:
a sweep builds it, a study of a few runs per structure and the test suite do not.
``simd=True`` builds it for any call of :data:`CSTEP_MIN_STEPS` steps."""
POOLED_BUFFERS = 4
"""Chunk functions whose evaluation buffer a model keeps between runs (a swarm run uses
two: full chunks and the last one; see :meth:`_Buffered.give_back`)."""
MAX_STEPS = 10**9
"""Most fixed steps one run may take."""
MAX_BYTES = 4 * 2**30
"""Most memory the arrays of one run (states, outputs, inputs) may take."""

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
    """

    def __init__(
        self, message: str, response=None, time: float | None = None, state: str | None = None
    ):
        super().__init__(message)
        self.response = response
        self.time = time
        self.state = state


@dataclass
class CompiledModel:
    """A model read once and ready to simulate.

    Attributes
    ----------
    name : str
    block : SymbolicBlock
        The composed CasADi functions of the whole model.
    state_labels, input_labels, output_labels : list of str
        Signal names, as ``ct.interconnect`` gives them.
    issiso : bool
        Single input and output (reported in the response like python-control).
    sample_period : float
        Period of the sampled blocks [s] (0: none).
    """

    name: str
    block: SymbolicBlock
    state_labels: list[str]
    input_labels: list[str]
    output_labels: list[str]
    issiso: bool = False
    sample_period: float = 0.0
    timebase: float | bool = 0
    """python-control's ``dt`` of a discrete-time system (a number, or True
    for an unspecified period): it then steps once per time point, as
    ``ct.input_output_response`` does. 0 for continuous time and for
    diagrams with sampled blocks beside continuous ones."""
    system: object = field(default=None, repr=False)
    """The python-control system or Diagram it was read from: its ``params``
    (and its subsystems') are read at every call, as python-control does."""
    _cache: dict = field(default_factory=dict, repr=False)
    """What is built per structure (steps, integrators, Jacobians): shared by every
    model of equal content (:func:`compile_model`)."""
    _local: dict = field(default_factory=dict, repr=False)
    """What depends on this system object (its leaves, for the parameter lookup)."""

    @property
    def nstates(self) -> int:
        return len(self.state_labels)

    @property
    def ninputs(self) -> int:
        return len(self.input_labels)

    @property
    def noutputs(self) -> int:
        return len(self.output_labels)

    @property
    def nparams(self) -> int:
        """Length of the parameter vector ``P`` of the compiled functions."""
        return self.block.nparams

    @property
    def params(self) -> dict:
        """The model's own parameter values (``sys.params``, read now)."""
        return dict(getattr(self.system, "params", {}) or {})

    # ------------------------------------------------------------------
    def param_vector(self, params: dict | None = None) -> np.ndarray:
        """The parameter vector ``P`` for call-time ``params``, as python-control resolves it.

        Every leaf block sees its own ``params``, updated with those of each
        interconnection around it (innermost first) and finally with
        ``params`` (python-control's ``_update_params``: call time over
        interconnect over block). ``P`` stacks, leaf by leaf, the values of
        the names each CasADi-backed leaf declares; plain ``ct.nlsys`` leaves
        get their dict, evaluated at call time.

        Raises
        ------
        TypeError
            If ``params`` is not a dict or a value is not a number.
        ValueError
            If a value has the wrong size or is not finite.
        """
        if self.system is None:
            if params is not None and not isinstance(params, dict):
                raise TypeError(
                    f"params must be a dict of name -> value, got {type(params).__name__}"
                )
            return self._pack_flat(params) if params else self.block.param_default.copy()
        return resolve_params(self.system, self.block, params, self._local)

    def _pack_flat(self, params: dict) -> np.ndarray:
        P = self.block.param_default.copy()
        pos = 0
        for spec in self.block.param_spec:
            size = sum(n for _, n in spec)
            P[pos : pos + size] = pack_params(spec, params, P[pos : pos + size], self.name)
            pos += size
        return P

    def _P(self, params) -> np.ndarray:
        """``P`` from a dict (resolved as python-control does) or a ready vector."""
        if isinstance(params, np.ndarray) and params.dtype != object:
            P = np.asarray(params, dtype=float).reshape(-1)
            if P.size != self.nparams or not np.all(np.isfinite(P)):
                raise ValueError(
                    f"{self.name}: a parameter vector needs {self.nparams} finite values, "
                    f"got {P.size}"
                )
            return P
        return self.param_vector(params)

    # ------------------------------------------------------------------
    def rhs(self, t: float, x, u, params=None) -> np.ndarray:
        """dx/dt of the continuous states (zero for sampled ones)."""
        if self.block.update_p is None:
            return np.zeros(self.nstates)
        return np.asarray(self.block.update_p(t, x, u, self._P(params))).reshape(-1)

    def output(self, t: float, x, u, params=None) -> np.ndarray:
        """The outputs at one instant."""
        return np.asarray(self.block.output_p(t, x, u, self._P(params))).reshape(-1)

    # ------------------------------------------------------------------
    def linearize(
        self, x0, u0=None, t: float = 0.0, name: str | None = None, params=None
    ) -> ct.StateSpace:
        """Exact (AD) linearization at ``(x0, u0)`` as a ``ct.StateSpace``.

        Only continuous-time models: a sampled block has no derivative.
        ``params`` as for :meth:`simulate`.
        """
        names = {
            "name": name or f"{self.name}$linearized",
            "inputs": self.input_labels,
            "outputs": self.output_labels,
        }
        if self.nstates:
            names["states"] = self.state_labels
        exact = self._cache.get("exact_block")
        block = exact() if exact is not None else self.block
        return linearize_block(block, x0, u0, t, label=self.name, names=names, p=self._P(params))

    # ------------------------------------------------------------------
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
        return (
            pieces[0] if len(pieces) == 1 else ca.vertcat(*[ca.reshape(v, -1, 1) for v in pieces])
        )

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
            self._cache[key] = fun
            return fun
        nx, nu = self.nstates, self.ninputs
        blk = self.block
        if self._split() is not None and blk.step_p is None and ticks <= UNROLL:
            self._cache[key] = self._split_interval(dt, ticks, steps, method)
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
        into it once (inlined), not once per step. Writing them in costs about 2 ms each
        (their gathers' index lists are copied), so an interval of ten steps with all 40
        inlined took 0.1 s to build at n = 1000 (0.25 s at n = 3000); called, the steps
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
    ) -> ct.TimeResponseData:
        """See :func:`simulate`."""
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
        timepts, grid = self._time_grid(timepts, dt, method)
        dt = grid.step
        x0 = ct_vector(
            0.0 if initial_state is None else initial_state, self.nstates, "initial_state", "X0"
        )
        U = _inputs(inputs, self.ninputs, timepts.size)
        P = self._P(params)
        if check_finite and check_step:
            self._check_step(float(timepts[0]), x0, U[:, 0], P, dt, method)

        bound = None
        if max_growth is not None and not (
            isinstance(max_growth, int | float | np.number)
            and not isinstance(max_growth, bool)
            and math.isfinite(max_growth)
            and max_growth > 0
        ):  # a NaN bound would pass every state: refused, not switched off
            raise ValueError(
                f"max_growth = {max_growth!r}: give a positive finite factor, or None to "
                "switch the growth bound off"
            )
        if check_finite and max_growth is not None:
            scale = max(1.0, float(np.max(np.abs(x0), initial=0.0)),
                        float(np.max(np.abs(U), initial=0.0)))  # fmt: skip
            bound = min(max_growth * scale, np.finfo(float).max)  # past it: non-finite
        Pdm = ca.DM(P)
        run = self._run_intervals if grid.fun is not None else self._run_steps
        X, Y, bad_at, reason = run(grid, x0, timepts, U, Pdm, check_finite, bound, max_growth)
        if bad_at is not None:
            X[:, bad_at + 1 :] = np.nan
        try:
            if bad_at is None and Y is not None:  # the last instant is the start of no step
                Y[:, -1] = np.asarray(
                    self.block.output_p(timepts[-1], X[:, -1], U[:, -1], Pdm)
                ).reshape(-1)
            else:
                Y = self._outputs(timepts, X, U, Pdm, bad_at)
        except RuntimeError as err:  # an output function raised (a QP, a user's callback)
            if not check_finite:
                raise
            Y = np.full((self.noutputs, timepts.size), np.nan)
            for k in range(timepts.size):
                try:
                    Y[:, k] = np.asarray(
                        self.block.output_p(timepts[k], X[:, k], U[:, k], Pdm)
                    ).reshape(-1)
                except RuntimeError:
                    bad_at, reason = k, "the model raised: " + _first_line(err)
                    X[:, k + 1 :] = np.nan
                    break

        response = ct.TimeResponseData(
            timepts,
            _memory.Handover(Y),  # made by this call and held nowhere else: not copied again
            _memory.Handover(X),
            U,
            issiso=self.issiso,
            output_labels=self.output_labels,
            input_labels=self.input_labels,
            state_labels=self.state_labels,
            sysname=self.name,
            title="Input/output response for " + self.name,
            return_x=True,
            success=bad_at is None,
            message=(
                f"discrete time (dt = {self.timebase}): one update per time point"
                if self.timebase
                else f"{method} with dt = {dt:g} s"
            ),
            params=dict(params) if isinstance(params, dict) else params,
        )
        if bad_at is not None:
            X_bad = X[:, bad_at]
            magnitude = np.where(np.isfinite(X_bad), np.abs(X_bad), np.inf)
            k_bad = int(np.argmax(magnitude))
            state_name = self.state_labels[k_bad] if self.nstates else "-"
            raise SimulationError(
                f"{self.name}: the simulation diverged at t = {timepts[bad_at]:.4g} s "
                f"({state_name} = {X_bad[k_bad]:.3g}: {reason}); it stopped there and the "
                f"states after that time are NaN. Try a smaller dt (now {dt:g} s) or check "
                "the model and its parameters.",
                response=response,
                time=float(timepts[bad_at]),
                state=state_name,
            )
        return response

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
                    return k, "the model raised: " + _first_line(err)
                X[:, k + 1] = np.nan
                return k + 1, "the model raised: " + _first_line(err)
            X[:, k + 1] = nxt
            if not np.all(np.isfinite(nxt)):
                return k + 1, "became non-finite"
            state = ca.DM(nxt)
        return k0 + count, ""

    def check_step(
        self, timepts, params=None, initial_state=None, inputs=None, method="rk4", dt=None
    ) -> None:
        """The check :meth:`simulate` makes before its first step, alone.

        Parameters
        ----------
        timepts, params, initial_state, inputs, method, dt
            As for :meth:`simulate` (``params`` a dict or a parameter vector).

        Raises
        ------
        SimulationError
            The message :meth:`simulate` would raise for a step past the
            method's stability limit at the start (:meth:`_check_step`).
        """
        timepts, grid = self._time_grid(timepts, dt, method, integrate=False)
        x0 = ct_vector(
            0.0 if initial_state is None else initial_state, self.nstates, "initial_state", "X0"
        )
        U = _inputs(inputs, self.ninputs, timepts.size)
        self._check_step(float(timepts[0]), x0, U[:, 0], self._P(params), grid.step, method)

    def _check_step(self, t0, x0, u0, P, dt: float, method: str) -> None:
        """Refuse a step past the method's stability limit for the linearization at the start.

        The fastest eigenvalues of df/dx at ``(t0, x0, u0)`` (the eight of
        largest magnitude, sparse ARPACK) that are stable in continuous time
        (Re < 0) must map into the method's stability region (|R(lambda dt)|
        <= 1, R the RK4 or Euler amplification factor); otherwise the run
        would grow only because of the integration.
        Skipped for models with more than :data:`STEP_CHECK_STATES` states
        (the growth bound still watches those).
        """
        if not self.nstates or self.nstates > STEP_CHECK_STATES:
            return
        jac = self._state_jacobian()
        if jac is None:
            return
        try:
            J = jac(t0, x0, u0, P)
        except RuntimeError:
            return  # a model that cannot be differentiated here: the growth bound watches it
        with np.errstate(all="ignore"):  # overflow is looked for below, and refused
            if method == "rk4" and self._within_stable_disc(J, dt):
                return
            self._cache["step_check_eigs"] = self._cache.get("step_check_eigs", 0) + 1
            lam, vec = _fastest_modes(J, self.nstates)
            if lam is not None and np.all(np.isfinite(lam)):
                amp = np.abs(_amplification(lam * dt, method))
        if lam is None or not np.all(np.isfinite(lam)):
            self._refuse_linearization(J, t0, dt)
        stable = lam.real < -1e-9 * np.maximum(1.0, np.abs(lam))
        if not np.any(stable):
            return
        bad = stable & ~(amp <= 1.0 + 1e-9)  # an overflowed amplification (inf, NaN) is bad
        if not np.any(bad):
            return
        worst = int(np.argmax(np.where(bad, np.abs(lam), -1.0)))
        limit = min(_stable_step(l, method) for l in lam[bad])
        factor = f"{amp[worst]:.4g}" if np.isfinite(amp[worst]) else "past 1e308 (it overflows)"
        state = self.state_labels[int(np.argmax(np.abs(vec[:, worst])))]
        raise SimulationError(
            f"{self.name}: dt = {dt:g} s is past the stability limit of {method} for the "
            f"linearization at t = {t0:g} s: its eigenvalue {complex(lam[worst]):.4g} (mostly "
            f"{state}) gives an amplification of {factor} per step, so the run would "
            f"diverge numerically. Use dt <= {0.9 * limit:.3g} s (the limit is {limit:.3g} s), "
            "or check the parameters (a gain that large makes the model stiff).",
            response=None,
            time=t0,
            state=state,
        )

    def _refuse_linearization(self, J: ca.DM, t0: float, dt: float) -> None:
        """The step check could not be made (df/dx or its eigenvalues not finite): refuse."""
        values = np.asarray(J.full(), dtype=float)
        with np.errstate(all="ignore"):
            bad = np.argwhere(~np.isfinite(values))
            where = (
                bad[0] if bad.size else np.unravel_index(np.argmax(np.abs(values)), values.shape)
            )
        state = self.state_labels[int(where[1])] if self.nstates else "-"
        raise SimulationError(
            f"{self.name}: the step check of dt = {dt:g} s cannot be made at t = {t0:g} s: "
            f"the linearization df/dx (d/d{state} = {values[tuple(where)]:.3g}) or its "
            "eigenvalues are not finite numbers, so the run could not be shown to be "
            "stable; check the parameters (a value that large overflows the model's "
            "arithmetic)",
            response=None,
            time=t0,
            state=state,
        )

    def _state_jacobian(self) -> ca.Function | None:
        """``(t, x, u, p) -> df/dx`` for the step check, None for a model without one.

        Compiled C (:mod:`formation_blocks.engine.codegen.cstep`) once the model's step is: loaded
        from the cache while the step is, built when the step is built (thesis run,
        0.94 ms a check interpreted; it is once a run of a sweep).
        """
        jac = self._cache.get("jac_x")
        if jac is None:
            exact = self._cache.get("exact_block")
            blk = exact() if exact is not None else self.block
            if blk.update_p is None:
                return None
            t, x = ca.MX.sym("t"), ca.MX.sym("x", self.nstates)
            u, p = ca.MX.sym("u", self.ninputs), ca.MX.sym("p", self.nparams)
            jac = ca.Function("jac_x", [t, x, u, p], [ca.jacobian(blk.update_p(t, x, u, p), x)])
            if blk.compiled:
                try:
                    jac = jac.expand()
                except RuntimeError:
                    pass
            self._cache["jac_x"] = jac
        mode = self._cache.get("cstep", False)
        if not mode:
            return jac
        hot = mode == "always" or self._cache.get("cstep_steps", 0) >= CSTEP_BUILD_STEPS
        want = "build" if hot else "load"
        if ("jac_x", want) not in self._cache:
            from formation_blocks.engine.codegen.cstep import compiled_step

            self._cache[("jac_x", want)] = compiled_step(
                jac, self.block.param_default, build=want == "build"
            )
        for compiled in (self._cache.get(("jac_x", "build")), self._cache[("jac_x", want)]):
            if compiled is not None:
                return compiled
        return jac

    def _within_stable_disc(self, J: ca.DM, dt: float) -> bool:
        """Whether every eigenvalue of ``J`` has |lambda dt| <= :data:`RK4_STABLE_RADIUS`.

        The spectral radius is at most ||D^-1 J D||_inf for any diagonal D > 0.
        D is LAPACK's balancing (powers of 2, so the scaling is exact) of the first
        Jacobian checked, kept for the model's later checks and computed again for
        a Jacobian it does not prove (thesis: ||J||_inf dt = 9.3, balanced 1.8, the
        fastest eigenvalue -1/dt). True proves the check passes; False proves
        nothing, and the eigenvalues decide (:meth:`_check_step`).
        """
        n = self.nstates
        colind, row = J.sparsity().get_ccs()
        a = np.abs(np.asarray(J.nonzeros(), dtype=float))
        if not a.size or not np.all(np.isfinite(a)):
            return False
        row = np.asarray(row, dtype=np.intp)
        col = np.repeat(np.arange(n), np.diff(colind))
        limit = RK4_STABLE_RADIUS / dt
        kept = self._cache.get("step_check_scale")
        if kept is not None and _balanced_norm(a, row, col, kept, n) <= limit:
            return True
        import scipy.linalg

        scale = scipy.linalg.matrix_balance(J.full(), permute=False, separate=True)[1][0]
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            return False  # a scaling that over- or underflowed proves nothing
        self._cache["step_check_scale"] = scale
        return bool(_balanced_norm(a, row, col, scale, n) <= limit)

    def simulate_batch(
        self,
        timepts,
        params,
        inputs=None,
        initial_state=None,
        method: str = "rk4",
        dt: float | None = None,
        check_finite: bool = True,
    ) -> list[ct.TimeResponseData]:
        """Simulate many parameter sets of this compiled model in one CasADi call.

        Parameters
        ----------
        timepts, inputs, method, dt, check_finite
            As for :meth:`simulate` (the inputs are shared by every run).
        params : sequence of dict, or array (nparams, runs)
            One python-control params dict per run (each resolved as
            :meth:`param_vector` does), or the parameter vectors as columns.
        initial_state : array_like, optional
            (nstates,) for every run, or (nstates, runs).

        Returns
        -------
        list of control.TimeResponseData
            One per run, in order. A run that diverged raises
            :class:`SimulationError` naming the run (``.run`` its index).
            Each run's states and outputs are its own C-order block of one
            (runs, n, len(timepts)) array, handed to the response without a copy.
        """
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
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
        if initial_state is None:
            X0 = np.zeros((self.nstates, runs))
        else:
            X0 = np.asarray(initial_state, dtype=float)
            X0 = X0.reshape(-1, 1) if X0.ndim == 1 else X0
            X0 = np.broadcast_to(X0, (self.nstates, runs)) if X0.shape[1] == 1 else X0
            if X0.shape != (self.nstates, runs) or not np.all(np.isfinite(X0)):
                raise ValueError(
                    f"initial_state must be {self.nstates} finite values or "
                    f"({self.nstates}, {runs}), got shape {np.shape(initial_state)}"
                )
        if check_finite:
            for r in range(runs):
                self._check_step(float(timepts[0]), X0[:, r], U[:, 0], Pm[:, r], dt, method)
        if grid.fun is None:  # the general grid: one run after the other
            return self._batch_one_by_one(timepts, Pm, U, X0, method, dt, check_finite)
        X, Ys = self._batch_intervals(grid.fun, timepts, U, Pm, X0)
        for r in range(runs):
            bad = ~np.all(np.isfinite(X[r]), axis=0)
            if check_finite and np.any(bad):
                err = SimulationError(
                    f"{self.name}: run {r} of the batch diverged at t = "
                    f"{timepts[int(np.argmax(bad))]:.4g} s; simulate it alone for details",
                    time=float(timepts[int(np.argmax(bad))]),
                )
                err.run = r
                raise err
        if ("outputs_batch", runs) not in self._cache:
            self._cache[("outputs_batch", runs)] = self.block.output_p.map(runs)
        last = self._cache[("outputs_batch", runs)](timepts[-1], X[:, :, -1].T, U[:, -1], Pm)
        Ys[:, :, -1] = np.asarray(last).T  # the last instant is the start of no step
        responses = []
        for r in range(runs):
            responses.append(
                ct.TimeResponseData(
                    timepts,
                    _memory.Handover(Ys[r]),  # run r's own block of this call's result
                    _memory.Handover(X[r]),
                    U,
                    issiso=self.issiso,
                    output_labels=self.output_labels,
                    input_labels=self.input_labels,
                    state_labels=self.state_labels,
                    sysname=self.name,
                    return_x=True,
                    title="Input/output response for " + self.name,
                    message=(
                        f"discrete time (dt = {self.timebase}): one update per time point"
                        if self.timebase
                        else f"{method} with dt = {dt:g} s"
                    )
                    + f" (batch run {r})",
                )  # fmt: skip
            )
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
        try:
            for k0 in range(0, n_int, CHUNK):
                count = min(CHUNK, n_int - k0)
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
                try:
                    call((x_in, t_in, ua_in, ub_in, P_in), (x_out.reshape(-1), y_out.reshape(-1)))
                except RuntimeError as err:
                    raise RuntimeError(f"{self.name}: the batch failed in t = "
                                       f"[{timepts[k0]:g}, {timepts[k0 + count]:g}] s") from err  # fmt: skip
                Xr[:, :, k0 + 1 : k0 + count + 1] = x_out.transpose(0, 2, 1)
                Yr[:, :, k0 : k0 + count] = y_out.transpose(0, 2, 1)
                x_in = np.ascontiguousarray(x_out[:, -1])
        finally:
            _Buffered.give_back(self._cache, taken.values())
        return Xr, Yr

    def _batch_one_by_one(self, timepts, Pm, U, X0, method, dt, check_finite):
        """:meth:`simulate_batch` on the general grid: the runs one after the other."""
        responses = []
        for r in range(Pm.shape[1]):
            try:
                resp = self.simulate(timepts, U, X0[:, r], method=method, dt=dt,
                                     check_finite=check_finite, params=Pm[:, r],
                                     check_step=False)  # fmt: skip
            except SimulationError as err:
                err.run = r
                raise
            resp.message += f" (batch run {r})"
            responses.append(resp)
        return responses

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
            return timepts, _Grid(step, self._integrator(step, ticks, steps, method, compiled))
        return timepts, _Grid(requested, None, method)

    def _compiled_step_mode(self, total: int) -> str | bool:
        """False, ``"load"`` (a library built before) or ``"build"`` for a call of ``total`` steps.

        Counts the steps this model integrates (:data:`CSTEP_BUILD_STEPS`).
        """
        mode = self._cache.get("cstep", False)
        if not mode or total < CSTEP_MIN_STEPS:
            return False
        done = self._cache["cstep_steps"] = self._cache.get("cstep_steps", 0) + total
        return "build" if mode == "always" or done >= CSTEP_BUILD_STEPS else "load"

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

    @staticmethod
    def _step_data(t, h, timepts, U, s=None, e=None) -> np.ndarray:
        """Columns ``[t, h, u(t), u(t+h/2), u(t+h), s, e]`` (inputs linear between timepts)."""
        rows = [t, h]
        for tq in (t, t + h / 2, t + h):
            rows += [np.interp(tq, timepts, U[j]) for j in range(U.shape[0])]
        zero = np.zeros(t.size)
        rows += [zero if s is None else s.astype(float), zero if e is None else e.astype(float)]
        return np.vstack(rows)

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
        for j0 in range(0, nsteps, CHUNK):
            count = min(CHUNK, nsteps - j0)
            try:
                block = np.asarray(self._chunk(fun, count)(state, D[:, j0 : j0 + count], P))
            except RuntimeError as err:
                if not check_finite:
                    raise
                bad_step, reason = j0 + 1, "the model raised: " + _first_line(err)
                Z[:, j0 + 1 :] = np.nan
                break
            block = block.reshape(nz, count)
            Z[:, j0 + 1 : j0 + count + 1] = block
            state = ca.DM(block[:, -1])
            if check_finite:
                bad, why = _diverged(block[:nx], bound, max_growth)
                if bad is not None:
                    bad_step, reason = j0 + 1 + bad, why
                    Z[:, bad_step + 1 :] = np.nan
                    break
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
                if not check_finite:
                    raise
                X[:, usable] = np.nan
                reason = reason or "the model raised: " + _first_line(err)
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
        results land in place, with no DM on the way in or out (``DM.full`` of a 139 x 50
        block goes through a list of Python floats, about 1 ms; the buffer, 10 us).
        A chunk writes its states and outputs row by row into a scratch block kept
        with the model (:meth:`_scratch`), and each block is copied, transposed, into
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
        scratch = self._scratch(min(CHUNK, n_int))
        XS, YS = scratch  # row j = x(t_k0+j+1), y(t_k0+j) of the chunk at k0
        x_start = np.array(x0, dtype=float)  # a chunk's start, apart from what it writes
        bad_at, reason = None, ""
        try:
            for k0 in range(0, n_int, CHUNK):
                count = min(CHUNK, n_int - k0)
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
                X[:, k0 + 1 : k0 + count + 1] = XS[:count].T
                Y[:, k0 : k0 + count] = YS[:count].T
                x_start[:] = XS[count - 1]
                if check_finite:
                    bad, why = _diverged(XS[:count].T, bound, max_growth)
                    if bad is not None:
                        bad_at, reason = k0 + 1 + bad, why
                        break
        finally:  # the buffers and the scratch back to the model, also after an error
            _Buffered.give_back(self._cache, [call for call, _ in calls.values()])
            free = self._cache.get(("scratch",))
            if free is None or free[0].shape[0] < XS.shape[0]:  # one kept: the largest
                self._cache[("scratch",)] = scratch
        return X, Y, bad_at, reason

    def _scratch(self, rows: int) -> tuple[np.ndarray, np.ndarray]:
        """A chunk's row-major states and outputs, at least ``rows`` x nstates and x noutputs.

        One block is kept with the model between runs (``("scratch",)`` in its cache, the
        largest used, at most :data:`CHUNK` rows) and taken out while in use, as
        :meth:`_Buffered.take` does with the chunk buffers: a run writes the same 12 MB
        (n = 1000; 36 MB at n = 3000) every time, without new pages, and two threads
        never share a block.
        """
        free = self._cache.pop(("scratch",), None)
        if free is not None and free[0].shape[0] >= rows:
            return free
        if free is not None:  # too small for this run: the new one replaces it
            rows = max(rows, free[0].shape[0])
        return _memory.empty((rows, self.nstates)), _memory.empty((rows, self.noutputs))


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


class _Buffered:
    """``fun`` evaluated on contiguous float64 numpy arrays (CasADi's ``FunctionBuffer``).

    Call with the inputs' and the outputs' arrays, each the dense matrix in column-major
    order; the outputs are written in place. An output with structural zeros (a constant
    output of the model) goes through its nonzeros and is scattered, as ``DM.full`` would.
    Raises RuntimeError as ``fun`` does.
    """

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self._buffer, self._evaluate = fun.buffer()
        self._sparse = {}  # output -> (linear indices of its nonzeros, their buffer)
        for i in range(fun.n_out()):
            sp = fun.sparsity_out(i)
            if not sp.is_dense():
                self._sparse[i] = (np.asarray(sp.find(), dtype=np.intp), np.empty(sp.nnz()))
        if any(not fun.sparsity_in(i).is_dense() for i in range(fun.n_in())):  # pragma: no cover
            raise ValueError(f"{fun.name()}: a sparse input cannot be bound densely")

    @classmethod
    def take(cls, cache: dict, fun: ca.Function) -> _Buffered:
        """A buffer of ``fun`` from a model's pool (:meth:`give_back`), else a new one.

        A buffer zeroes its work vector when made: for a swarm's chunk that is 11 MB
        (n = 1000) to 32 MB (n = 3000) of fresh pages, most of the page faults of a
        run. Taken out of the pool while in use, so two threads never share one.
        """
        pool = cache.get(("buffers",))
        buffer = pool.pop(fun, None) if pool else None
        return buffer if buffer is not None else cls(fun)

    @staticmethod
    def give_back(cache: dict, buffers) -> None:
        """Return buffers taken with :meth:`take`: one kept per function, for the
        :data:`POOLED_BUFFERS` functions returned last (a run of another length has
        another last chunk: without the bound, each length would keep its 32 MB at
        n = 3000)."""
        pool = cache.setdefault(("buffers",), {})
        for buffer in buffers:
            kept = pool.pop(buffer.fun, None)
            pool[buffer.fun] = kept if kept is not None else buffer  # now the newest
        for oldest in list(pool)[:-POOLED_BUFFERS]:  # list(): one step, safe beside threads
            pool.pop(oldest, None)

    def __call__(self, ins, outs) -> None:
        for i, a in enumerate(ins):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(outs):
            self._buffer.set_res(i, memoryview(self._sparse[i][1] if i in self._sparse else r))
        self._evaluate()
        if self._buffer.ret() != 0:  # pragma: no cover - CasADi raises first
            raise RuntimeError(f"{self._buffer} returned {self._buffer.ret()}")
        for i, (where, values) in self._sparse.items():
            outs[i][:] = 0.0
            outs[i][where] = values


@dataclass
class _Grid:
    """How :meth:`CompiledModel.simulate` integrates between the output times."""

    step: float
    """The integration step [s] (the spacing for discrete time)."""
    fun: ca.Function | None
    """``(x, t0, u0, u1, P) -> x`` per output interval, or None for the general grid."""
    method: str = "rk4"


def _diverged(block: np.ndarray, bound, max_growth):
    """First column of ``block`` that is non-finite or past ``bound``, and why (None, "").

    The usual answer (all finite, within the bound) comes from the column maxima and
    minima: reductions, with no temporary of the block's size (a swarm chunk is
    50 x 18 000 values read through a transposed view: ``isfinite``, ``where`` and
    ``abs`` of it cost a fresh 7 MB array each, 5 % of an n = 1000 run in page clearing).
    NaN propagates through both, inf shows in one of them, and for finite columns
    max |x| = max(|max x|, |min x|).
    """
    if block.size:
        hi, lo = block.max(axis=0), block.min(axis=0)
        if np.all(np.isfinite(hi)) and np.all(np.isfinite(lo)):
            if bound is None or not np.any(np.maximum(np.abs(hi), np.abs(lo)) > bound):
                return None, ""
    finite = np.all(np.isfinite(block), axis=0)
    grown = (
        np.max(np.abs(np.where(np.isfinite(block), block, 0.0)), axis=0, initial=0.0) > bound
        if bound is not None
        else np.zeros(block.shape[1], dtype=bool)
    )
    if np.all(finite) and not np.any(grown):
        return None, ""
    bad = int(np.argmax(~finite | grown))
    if not finite[bad]:
        return bad, "became non-finite"
    return bad, f"grew past {bound:.3g} ({max_growth:g} x the largest initial state or input)"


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

    ``nvalues`` is the number of values stored per time point (states,
    outputs and inputs), ``npts`` the number of time points, ``nsteps`` the
    number of fixed steps, and ``interval_steps`` the most steps between two
    output instants: past :data:`UNROLL` they are one CasADi ``mapaccum``,
    which holds every step's state and inputs of the interval at once.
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


def _check_size(model: CompiledModel, timepts: np.ndarray, dt: float, runs: int = 1) -> None:
    nsteps = (timepts[-1] - timepts[0]) / dt
    widest = float(np.max(np.diff(timepts), initial=0.0)) / dt if np.isfinite(dt) else 0.0
    nvalues = (model.nstates + model.noutputs + model.ninputs) * runs
    check_run_size(
        model.nstates, nvalues, timepts.size, nsteps * runs, model.name,
        interval_steps=widest, ninputs=model.ninputs * runs,
    )  # fmt: skip


def _first_line(err: Exception) -> str:
    """The cause of a CasADi error: its last line without the source location."""
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
    if not lines:
        return type(err).__name__
    cause = re.sub(r"^\S*\.(cpp|cxx|hpp|h):\d+:\s*", "", lines[-1])
    return cause[:300]


def _fastest_modes(J: ca.DM, n: int, k: int = 8):
    """The ``k`` largest-magnitude eigenvalues (and vectors) of a sparse Jacobian.

    ARPACK on the sparse matrix: milliseconds even for a thousand states,
    where a dense ``eig`` takes seconds. Small matrices are solved densely.
    """
    import scipy.sparse as sparse
    import scipy.sparse.linalg as sla

    sp_ = J.sparsity()
    colind, row = sp_.get_ccs()
    A = sparse.csc_matrix((np.asarray(J.nonzeros(), dtype=float), row, colind), shape=(n, n))
    if A.nnz == 0:
        return np.zeros(0, dtype=complex), np.zeros((n, 0))
    if not np.all(np.isfinite(A.data)):
        return None, None
    if n <= 3 * k + 2:
        return np.linalg.eig(A.toarray())
    try:
        v0 = np.random.default_rng(0).standard_normal(n)  # ARPACK's own start is random:
        return sla.eigs(A, k=k, which="LM", tol=1e-6, maxiter=20 * n, v0=v0)  # same answer
    except (sla.ArpackNoConvergence, sla.ArpackError):
        return np.linalg.eig(A.toarray())  # not converged: the dense answer, not a pass


def _balanced_norm(a, row, col, scale, n: int) -> float:
    """||D^-1 A D||_inf of a sparse A given as |values| ``a`` at (``row``, ``col``), D = diag(scale)."""
    return float(np.bincount(row, a * scale[col] / scale[row], minlength=n).max())


def _amplification(z, method: str):
    """Growth factor R(z) of one step for dx/dt = lambda x, z = lambda dt."""
    if method == "rk4":
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    return 1 + z


def _stable_step(lam: complex, method: str) -> float:
    """The largest dt with |R(lambda dt)| <= 1 (bisection from the origin)."""
    lo, hi = 0.0, 1.0 / abs(lam)
    while abs(_amplification(lam * hi, method)) <= 1.0 and hi < 1e6:
        hi *= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        if abs(_amplification(lam * mid, method)) <= 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def _inputs(inputs, nu: int, npts: int) -> np.ndarray:
    U = _input_array(inputs, nu, npts)
    if not np.all(np.isfinite(U)):
        bad = np.argwhere(~np.isfinite(U))[0]
        raise ValueError(
            f"inputs must be finite: input {int(bad[0])} at time point {int(bad[1])} is "
            f"{U[tuple(bad)]} (a NaN would pass through the limits as a plausible number)"
        )
    return U


def _input_array(inputs, nu: int, npts: int) -> np.ndarray:
    if nu == 0:
        return np.zeros((0, npts))
    if inputs is None:
        return np.zeros((nu, npts))
    if isinstance(inputs, tuple | list) and len(inputs) != npts:
        inputs = _stacked(inputs, npts)  # python-control's [U[0], 0, 1], [Xd, Ud]
    try:
        U = np.asarray(inputs, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"inputs must be numbers, got {type(inputs).__name__}") from None
    if U.ndim == 0:
        return np.full((nu, npts), float(U))
    if U.ndim == 1:
        if U.size == nu:
            return np.repeat(U[:, None], npts, axis=1)
        if nu == 1 and U.size == npts:
            return U[None, :]
    if U.shape == (nu, npts):
        return U
    raise ValueError(
        f"inputs must be a scalar, {nu} values, or an array ({nu}, {npts}); got shape {U.shape}"
    )


def _stacked(parts, npts: int) -> np.ndarray:
    """A list of inputs as ``ct.input_output_response`` stacks it: each element a scalar
    or a vector (one value per signal, held) or a signal over the time points."""
    rows = []
    for i, part in enumerate(parts):
        try:
            u = np.asarray(part, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"inputs[{i}] must be numbers, got {part!r}") from None
        if u.ndim == 0 or (u.ndim == 1 and u.shape[0] != npts):
            u = np.outer(u, np.ones(npts))
        elif not (u.ndim == 1 or (u.ndim == 2 and u.shape[1] == npts)):
            raise ValueError(
                f"inputs[{i}] has shape {u.shape}: give a scalar, one value per signal, or "
                f"a signal over the {npts} time points"
            )
        rows.append(u.reshape(-1, npts))
    return np.vstack(rows) if rows else np.zeros((0, npts))


@without_gc
def compile_model(sys, simd: bool | None = None) -> CompiledModel:
    """Read a model once: a ``ct`` system, or a :class:`Diagram`.

    What is built is kept for reuse under the model's content (its matrices,
    wiring, signal names, sample period, CasADi definitions, and the code,
    closures and globals of its Python functions:
    :func:`formation_blocks.core.adapt.system_key`), never on the object: a call
    on a system edited in place, or on a copy with other names, builds what
    changed, and a model built afresh with equal content (``run_formation``'s
    diagram, each call) reuses the integrators, Jacobians and compiled steps.
    Parameter values are not part of the content: they are read at every call.

    Parameters
    ----------
    sys : InputOutputSystem or Diagram
        The model.
    simd : bool, optional
        Evaluate long runs of identical blocks (32 vehicles or more) with
        vectorised compiled C (``formation_blocks.engine.codegen.simd``); default: when
        a C compiler is available. Results agree with the mapped form to
        rounding (``-ffast-math``); linearization always uses the exact
        CasADi form. It also switches the compiled step of small models
        (``formation_blocks.engine.codegen.cstep``: the output interval, correction QP
        inside, written as C by CasADi; the same numbers bit for bit) for
        runs of :data:`CSTEP_MIN_STEPS` steps or more: ``True`` builds it
        for such runs; by default it is loaded when it was built before on
        this machine, and built once the model has integrated
        :data:`CSTEP_BUILD_STEPS` steps in this process. Without a C
        compiler the interpreted step runs (the same numbers), with one INFO
        log record and no warning.

    Returns
    -------
    CompiledModel
    """
    from formation_blocks.engine.codegen import cstep as _cstep
    from formation_blocks.engine.codegen import simd as _simd

    if simd is None:  # load a compiled step built before; build it once the model is hot
        cstep = "auto" if _cstep.wanted() else False
    else:
        cstep = "always" if simd else False
    simd = _simd.available() if simd is None else bool(simd)
    # how it is built: the switches, and the sizes at which the build changes form
    mode = (simd, cstep, _composer.GATHER_STATES, SX_TICK_STATES, UNROLL)
    key = system_key(sys)  # the content now: a changed system is a new structure
    objects = system_objects(sys)
    beside = _BESIDE.get(id(sys))
    if key is not None and beside is not None:
        ref, seen_key, seen_objects, models = beside
        if ref() is sys and seen_objects == objects and seen_key == key and mode in models:
            return models[mode]
    template = _STRUCTURES.recall((key, mode)) if key is not None else None
    if template is None:
        template = _build_model(sys, simd, cstep)
        if key is not None:
            _STRUCTURES.remember((key, mode), template, template.nstates)
    model = dataclasses.replace(template, system=sys, _local={})  # the structure's cache shared
    if key is not None:
        _keep_beside(sys, key, objects, mode, model)
    return model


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


def _build_model(sys, simd: bool, cstep) -> CompiledModel:
    """A compiled model of ``sys`` (its structure: bound to a system by the caller)."""
    from formation_blocks.engine.codegen import simd as _simd

    if isinstance(sys, Diagram):
        blocks = [symbolic_block(b) for b in sys.blocks]
        _notice_uncompiled(sys.blocks, blocks)
        wiring = sparse_wiring(sys)
        names = [b.name for b in sys.blocks]
        name = sys.name

        @functools.cache
        def exact():
            return compose(blocks, *wiring, name=name, names=names)

        block = (
            compose(blocks, *wiring, name=sys.name, simd=_simd.batched, names=names)
            if simd
            else exact()
        )
        labels = (sys.state_labels, list(sys.inputs), list(sys.outputs))
        issiso = False
    elif isinstance(sys, ct.InputOutputSystem):
        if isinstance(sys, ct.InterconnectedSystem):
            subsystems = [symbolic_block(s) for s in sys.syslist]
            _notice_uncompiled(sys.syslist, subsystems)
        block = symbolic_block(sys)
        if not isinstance(sys, ct.InterconnectedSystem):
            _notice_uncompiled([sys], [block])
        exact_block = block

        def exact():
            return exact_block

        if simd and isinstance(sys, ct.InterconnectedSystem):
            maps = (sys.connect_map, sys.input_map, sys.output_map)
            block = compose(
                subsystems,
                *maps,
                name=sys.name or "system",
                simd=_simd.batched,
                names=[s.name for s in sys.syslist],
            )
        labels = (list(sys.state_labels), list(sys.input_labels), list(sys.output_labels))
        issiso = sys.issiso()
    else:
        raise TypeError(
            f"cannot simulate a {type(sys).__name__}: pass a python-control system "
            "(ct.nlsys, ct.ss, ct.interconnect) or a formation_blocks Diagram"
        )
    COMPILE_STATS["models"] += 1
    timebase = 0  # python-control's discrete time: every block sampled, one timebase
    if isinstance(sys, ct.InputOutputSystem) and sys.dt and block.update_p is None:
        timebase = True if sys.dt is True else float(sys.dt)
    model = CompiledModel(
        sys.name or "system",
        block,
        *labels,
        issiso=issiso,
        sample_period=0.0 if timebase else float(block.dt),
        timebase=timebase,
        system=sys,
    )
    model._cache["exact_block"] = exact
    model._cache["simd"] = simd
    model._cache["cstep"] = cstep
    if block.step is not None:
        model._cache["sampled_mask"] = _sampled_mask(sys, model.nstates)
    model.system = None  # the structure holds no system: each call binds its own
    return model


def _sampled_mask(sys, nstates: int) -> np.ndarray:
    """1.0 for each state of a sampled (discrete-time) leaf block, 0.0 for a continuous one."""

    def leaves(block):
        subs = block.blocks if isinstance(block, Diagram) else getattr(block, "syslist", None)
        if not subs:
            yield block
            return
        for sub in subs:
            yield from leaves(sub)

    mask = [1.0 if leaf.dt else 0.0 for leaf in leaves(sys) for _ in range(leaf.nstates)]
    if len(mask) != nstates:  # never guess: a wrong mask would mis-scale the divergence checks
        raise RuntimeError(
            f"formation_blocks: the blocks of {getattr(sys, 'name', sys)!r} have {len(mask)} "
            f"states but the compiled model has {nstates}; please report this with the model"
        )
    return np.asarray(mask)


def _notice_uncompiled(systems, blocks) -> None:
    names = [s.name for s, b in zip(systems, blocks, strict=True) if not b.compiled]
    if names:
        warnings.warn(
            f"formation_blocks: {', '.join(names)} not CasADi-backed; evaluated numerically "
            "(not compiled)",
            stacklevel=4,
        )


def simulate(
    sys,
    timepts=None,
    inputs=None,
    initial_state=None,
    method: str = "rk4",
    dt: float | None = None,
    check_finite: bool = True,
    simd: bool | None = None,
    params: dict | None = None,
    max_growth: float | None = MAX_GROWTH,
    check_step: bool = True,
    *,
    transpose: bool = False,
    return_states: bool = False,
    squeeze: bool | None = None,
    evaluation_times="T",
    ignore_errors: bool = False,
    solve_ivp_kwargs: dict | None = None,
    **kwargs,
) -> ct.TimeResponseData:
    """Simulate a model with the compiled fixed-step engine.

    Parameters
    ----------
    sys : InputOutputSystem or Diagram
        A python-control system (any mix of CasADi-backed blocks,
        ``ct.ss`` and plain ``ct.nlsys``) or a formation Diagram.
    timepts : array_like
        Increasing output times [s], evenly spaced or not; the response is
        reported there. For a discrete-time system (``dt`` a number or
        True) one update is taken per time point, and the points must be
        spaced by its ``dt`` (equally, for ``dt=True``), as
        ``ct.input_output_response`` requires.
    inputs : array_like, optional
        External inputs: a scalar, one value per input, or an array
        (ninputs, len(timepts)), interpolated linearly in between as
        ``ct.input_output_response`` does. Zero by default.
    initial_state : array_like, optional
        Initial state; zero by default, as ``ct.input_output_response``. A
        formation's own start (ERRATA C1) is ``sys.initial_state``
        (:func:`formation_blocks.formation_system`) or
        ``diagram.info["initial_state"]``; pass it explicitly
        (:func:`formation_blocks.run_formation` does).
    method : {"rk4", "euler"}
        Fixed-step method.
    dt : float, optional
        Integration step [s] of continuous time, independent of the output
        times: the run steps on ``t0 + j dt`` (and the sample instants of
        sampled blocks) and reaches each output instant off that grid by one
        partial step from the grid point before it. Default
        :data:`DEFAULT_DT`, shortened to divide an even output spacing.
    check_finite : bool
        Watch for divergence: refuse a step past the method's stability
        limit for the linearization at the start (``check_step``) and stop
        with :class:`SimulationError` when a state becomes non-finite or
        grows past ``max_growth`` times the largest initial state or input.
    simd : bool, optional
        Vectorised compiled C for runs of 32 or more identical blocks
        (default: when a C compiler is available); see :func:`compile_model`.
    params : dict, optional
        Parameter values for this call, as ``ct.input_output_response``
        takes them: they update every block's ``params`` (call time over
        interconnect over block, ``sys.params`` read now). The compiled
        model is reused: parameters are inputs of its functions.
    max_growth : float or None
        Growth bound (default :data:`MAX_GROWTH`); None: only non-finite
        states end the run.
    check_step : bool
        Refuse up front a ``dt`` past the stability limit (see above).
    transpose, return_states, squeeze
        As for ``ct.input_output_response``: time along the first axis;
        ``t, y, x = response`` instead of ``t, y = response`` (the states are
        in ``response.states`` either way); squeezing of single signals.
    evaluation_times : array_like or "T"
        Report the response at these times (within ``timepts``; the inputs
        stay defined on ``timepts``), as ``ct.input_output_response``'s
        ``t_eval``; ``"T"`` (default): at ``timepts``.
    ignore_errors : bool
        Return the partial response of a run that diverged (``success``
        False, later states NaN) instead of raising :class:`SimulationError`.
    solve_ivp_kwargs : dict, optional
        Refused: the engine integrates with its own fixed step (``method``,
        ``dt``); for SciPy's ``solve_ivp`` call ``ct.input_output_response``.
    **kwargs
        python-control's aliases: ``T`` (timepts), ``U`` (inputs), ``X0``
        (initial_state), ``return_x`` (return_states), ``t_eval``
        (evaluation_times), and the legacy ``u`` and ``x0`` (with
        python-control's ``PendingDeprecationWarning``). ``solve_ivp_method``
        is refused as ``solve_ivp_kwargs`` is.

    Returns
    -------
    control.TimeResponseData
        With the labels of ``ct.input_output_response`` for the same model;
        it unpacks as python-control's does (``t, y = response``, or ``t, y,
        x`` with ``return_states=True``).

    Examples
    --------
    >>> import numpy as np, formation_blocks as fb
    >>> veh = fb.closed_loop_vehicle()
    >>> resp = fb.simulate(veh, np.linspace(0, 5, 501), inputs=[0, 0, 1, 0])
    >>> round(float(resp.outputs[2, -1]), 3)
    1.0
    """
    given = {"timepts": timepts, "inputs": inputs, "initial_state": initial_state,
             "return_states": return_states, "evaluation_times": evaluation_times}  # fmt: skip
    given = _ct_keywords(given, kwargs, method, solve_ivp_kwargs)
    timepts, inputs, initial_state = given["timepts"], given["inputs"], given["initial_state"]
    if timepts is None:
        raise TypeError("simulate() needs timepts (python-control's T): the output times")
    if not (squeeze is None or squeeze is True or squeeze is False):
        raise ValueError(f"squeeze = {squeeze!r} must be None, True or False")
    model = compile_model(sys, simd=simd)
    t_eval = given["evaluation_times"]
    run = functools.partial(model.simulate, method=method, dt=dt, check_finite=check_finite,
                            params=params, max_growth=max_growth, check_step=check_step)  # fmt: skip
    try:
        if isinstance(t_eval, str) and t_eval == "T":
            response = run(timepts, inputs, initial_state)
        else:
            response = _at_times(model, run, timepts, inputs, initial_state, t_eval)
    except SimulationError as err:
        if not ignore_errors or err.response is None:
            raise
        response = err.response
    response.transpose = bool(transpose)
    response.squeeze = squeeze
    response.return_x = bool(given["return_states"])
    return response


_ALIASES = {  # python-control 0.10's (aliases, legacy names) of input_output_response
    "timepts": (("T",), ()),
    "inputs": (("U",), ("u",)),
    "initial_state": (("X0",), ("x0",)),
    "return_states": (("return_x",), ()),
    "evaluation_times": (("t_eval",), ()),
}
_DEFAULTS = {"timepts": None, "inputs": None, "initial_state": None, "return_states": False,
             "evaluation_times": "T"}  # fmt: skip
_SCIPY_METHODS = frozenset({"RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"})


def _ct_keywords(given: dict, kwargs: dict, method, solve_ivp_kwargs) -> dict:
    """python-control's keyword aliases resolved into ``given``; anything else refused."""
    scipy = kwargs.pop("solve_ivp_method", None)
    scipy_name = isinstance(method, str) and method in _SCIPY_METHODS
    if scipy is not None or solve_ivp_kwargs or scipy_name:
        what = (f"solve_ivp_method={scipy!r}" if scipy is not None else
                f"method={method!r}" if scipy_name else "solve_ivp_kwargs")  # fmt: skip
        raise ValueError(
            f"{what}: fb.simulate integrates with its own fixed step (method='rk4' or "
            "'euler', step dt), not SciPy's solve_ivp; for solve_ivp call "
            "ct.input_output_response with the same arguments"
        )
    for name, (aliases, legacy) in _ALIASES.items():
        for alias in legacy + aliases:
            if alias not in kwargs:
                continue
            if alias in legacy:
                warnings.warn(
                    f"alias `{alias}` is legacy name; use `{name}` instead",
                    PendingDeprecationWarning,
                    stacklevel=3,
                )
            value = kwargs.pop(alias)
            if not _is_default(given[name], _DEFAULTS[name]):
                raise TypeError(f"simulate() got {name} twice (also as {alias})")
            given[name] = value
    if kwargs:
        raise TypeError(f"simulate() got unexpected keyword(s) {', '.join(map(repr, kwargs))}")
    return given


def _is_default(value, default) -> bool:
    return value is default or (isinstance(value, str) and value == default)


def _at_times(model: CompiledModel, run, timepts, inputs, initial_state, t_eval):
    """The response at ``t_eval``, the inputs defined on ``timepts`` (python-control's
    ``t_eval``): one run on both sets of times, reported at ``t_eval``."""
    if t_eval is None:
        raise ValueError(
            "evaluation_times=None asks for the solver's own time points; the engine "
            "steps on its own grid: give the times to report (or 'T' for timepts)"
        )
    T, _ = _timepts(timepts)
    t_eval = np.asarray(t_eval, dtype=float).reshape(-1)
    if t_eval.size < 1 or not np.all(np.isfinite(t_eval)) or np.any(np.diff(t_eval) <= 0):
        raise ValueError("evaluation_times must be finite, increasing times")
    if t_eval[0] < T[0] - 1e-12 or t_eval[-1] > T[-1] + 1e-12:
        raise ValueError(
            f"evaluation_times must lie within timepts [{T[0]:g}, {T[-1]:g}] s, got "
            f"[{t_eval[0]:g}, {t_eval[-1]:g}] s"
        )
    U = _inputs(inputs, model.ninputs, T.size)
    if model.timebase:  # discrete time: one update per reported instant, as python-control
        grid = t_eval
    else:
        grid = np.union1d(T, t_eval)
    Ug = (
        np.vstack([np.interp(grid, T, row) for row in U])
        if U.shape[0]
        else np.zeros((0, grid.size))
    )
    resp = run(grid, Ug, initial_state)
    pick = np.searchsorted(grid, t_eval)
    return ct.TimeResponseData(
        t_eval,
        resp.y[:, pick],
        resp.x[:, pick],
        resp.u[:, pick],
        issiso=model.issiso,
        output_labels=model.output_labels,
        input_labels=model.input_labels,
        state_labels=model.state_labels,
        sysname=model.name,
        title="Input/output response for " + model.name,
        return_x=True,
        success=resp.success,
        message=resp.message,
        params=resp.params,
    )


def linearize(sys, x0, u0=None, t: float = 0.0, params=None, **kwargs) -> ct.StateSpace:
    """Exact linearization of a python-control system or a Diagram (CasADi AD).

    For python-control systems this is :func:`formation_blocks.core.linearization.linearize`
    (a drop-in for ``ct.linearize(..., params=..., copy_names=True)``); a
    Diagram is compiled first. ``params`` as for :func:`simulate`.

    Parameters
    ----------
    sys : control.InputOutputSystem or Diagram
        The system to linearize.
    x0 : array_like or scalar
        State of the operating point.
    u0 : array_like or scalar, optional
        Input of the operating point; zero when None.
    t : float
        Time of the operating point.
    params : dict, optional
        Parameter values at call time (python-control's precedence).
    **kwargs
        ``name``, ``copy_names`` and the other keywords of ``ct.linearize``.

    Returns
    -------
    control.StateSpace
        The linearization, with python-control's signal names and time base.
    """
    if isinstance(sys, Diagram):
        return compile_model(sys).linearize(x0, u0, t=t, name=kwargs.get("name"), params=params)
    return _linearize_system(sys, x0, u0, t, params=params, **kwargs)
