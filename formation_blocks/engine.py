"""The compiled simulation engine: a block diagram in, one fast function out.

:func:`compile_model` reads a python-control system (or a
:class:`~formation_blocks.diagram.Diagram`) once: it composes the CasADi
definitions of its blocks along the wiring (sparse, identical blocks batched,
see :mod:`formation_blocks._compose`) into one right-hand side, and builds a
fixed-step integrator around it. :func:`simulate` then runs a whole
simulation in a single CasADi call and returns ``ct.TimeResponseData`` with
the labels ``ct.input_output_response`` gives.

Sampled blocks (networked links) run at their own period with a zero-order
hold: during [t_k, t_k+T) a sampled block holds x[k]; x[k+1] = f(x[k], u(t_k))
is computed from the inputs at t_k and takes effect at t_k+T, exactly as a
discrete-time python-control system behaves.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field
from enum import Enum

import casadi as ca
import control as ct
import numpy as np

from ._compose import _try_expand, compose
from ._symbolic import SymbolicBlock, symbolic_block
from .diagram import Diagram, sparse_wiring
from .linearization import _vector, linearize_block
from .linearization import linearize as _linearize_system

__all__ = [
    "CompiledModel",
    "compile_model",
    "simulate",
    "linearize",
    "SimulationError",
    "RunStatus",
    "DEFAULT_DT",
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


class RunStatus(Enum):
    """How a simulation ended."""

    FINISHED = "finished"
    DIVERGED = "diverged"
    LIMITS_INFEASIBLE = "limits infeasible"


class SimulationError(RuntimeError):
    """A simulation diverged; ``response`` holds what was computed up to then."""

    def __init__(self, message: str, response=None, time: float | None = None):
        super().__init__(message)
        self.response = response
        self.time = time


@dataclass
class CompiledModel:
    """A model read once and ready to simulate.

    Attributes
    ----------
    name : str
    block : SymbolicBlock
        The composed CasADi functions of the whole model.
    state_labels, input_labels, output_labels : list of str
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
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def nstates(self) -> int:
        return len(self.state_labels)

    @property
    def ninputs(self) -> int:
        return len(self.input_labels)

    @property
    def noutputs(self) -> int:
        return len(self.output_labels)

    # ------------------------------------------------------------------
    def rhs(self, t: float, x, u) -> np.ndarray:
        """dx/dt of the continuous states (zero for sampled ones)."""
        if self.block.update is None:
            return np.zeros(self.nstates)
        return np.asarray(self.block.update(t, x, u)).reshape(-1)

    def output(self, t: float, x, u) -> np.ndarray:
        """The outputs at one instant."""
        return np.asarray(self.block.output(t, x, u)).reshape(-1)

    # ------------------------------------------------------------------
    def linearize(self, x0, u0=None, t: float = 0.0, name: str | None = None) -> ct.StateSpace:
        """Exact (AD) linearization at ``(x0, u0)`` as a ``ct.StateSpace``.

        Only continuous-time models: a sampled block has no derivative.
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
        return linearize_block(block, x0, u0, t, label=self.name, names=names)

    # ------------------------------------------------------------------
    def _tick(self, dt: float, method: str) -> ca.Function:
        """One fixed step ``(x, t, u_t, u_mid, u_end) -> x(t + dt)``, SX when possible."""
        key = ("tick", dt, method)
        if key not in self._cache:
            nx, nu, blk = self.nstates, self.ninputs, self.block
            x, t = ca.MX.sym("x", nx), ca.MX.sym("t")
            ua, um, ub = (ca.MX.sym(s, nu) for s in ("ua", "um", "ub"))

            def f(tt, xx, uu):
                return blk.update(tt, xx, uu) if blk.update is not None else ca.MX(nx, 1)

            if method == "rk4":
                k1 = f(t, x, ua)
                k2 = f(t + dt / 2, x + dt / 2 * k1, um)
                k3 = f(t + dt / 2, x + dt / 2 * k2, um)
                k4 = f(t + dt, x + dt * k3, ub)
                xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            else:
                xn = x + dt * f(t, x, ua)
            fun = ca.Function("tick", [x, t, ua, um, ub], [xn])
            self._cache[key] = _try_expand(fun, cse=False) if blk.compiled else fun
        return self._cache[key]

    def _integrator(self, dt: float, ticks: int, steps: int, method: str) -> ca.Function:
        """One output interval: ``steps`` sample periods of ``ticks`` fixed steps each.

        The step function is built (and expanded to SX) once; the interval
        calls it, so its size does not grow with the number of steps.
        """
        key = ("interval", dt, ticks, steps, method)
        if key in self._cache:
            return self._cache[key]
        nx, nu = self.nstates, self.ninputs
        blk = self.block
        tick = self._tick(dt, method)
        x = ca.MX.sym("x", nx)
        t0 = ca.MX.sym("t0")
        u0 = ca.MX.sym("u0", nu)
        u1 = ca.MX.sym("u1", nu)
        span = dt * ticks * steps

        def u_at(t):  # inputs interpolated linearly over the interval, as python-control does
            return u0 + (t - t0) / span * (u1 - u0) if nu else u0

        sel = ca.DM(self._cache.get("sampled_mask", np.zeros(nx)))
        xs = x
        for m in range(steps):
            tm = t0 + m * ticks * dt
            if blk.step is not None:
                nxt = blk.step(tm, xs, u_at(tm))  # x[k+1] from the inputs at t_k ...
            for j in range(ticks):
                t = tm + j * dt
                xs = tick(xs, t, u_at(t), u_at(t + dt / 2), u_at(t + dt))
            if blk.step is not None:
                xs = sel * nxt + (1 - sel) * xs  # ... takes effect at t_k + T
        fun = ca.Function("interval", [x, t0, u0, u1], [xs])
        if blk.compiled and steps * ticks == 1:
            fun = _try_expand(fun, cse=False)
        self._cache[key] = fun
        return fun

    def simulate(
        self,
        timepts,
        inputs=None,
        initial_state=None,
        method: str = "rk4",
        dt: float | None = None,
        check_finite: bool = True,
    ) -> ct.TimeResponseData:
        """See :func:`simulate`."""
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: choose one of {', '.join(METHODS)}")
        timepts = np.asarray(timepts, dtype=float).reshape(-1)
        if timepts.size < 2 or not np.all(np.isfinite(timepts)):
            raise ValueError("timepts must hold at least two finite, increasing times")
        spacing = np.diff(timepts)
        delta = float(spacing[0])
        if delta <= 0 or not np.allclose(spacing, delta, rtol=1e-9, atol=1e-12):
            raise ValueError(
                "timepts must be evenly spaced and increasing (the engine integrates with a "
                "fixed step and reports every output interval)"
            )
        dt, ticks, steps = self._grid(delta, dt)
        x0 = _vector(
            0.0 if initial_state is None else initial_state, self.nstates, "initial_state"
        )
        U = _inputs(inputs, self.ninputs, timepts.size)

        fun = self._integrator(dt, ticks, steps, method)
        X = np.empty((self.nstates, timepts.size))
        X[:, 0] = x0
        diverged_at = None
        state = ca.DM(x0)
        n_int = timepts.size - 1
        for k0 in range(0, n_int, CHUNK):
            count = min(CHUNK, n_int - k0)
            key = ("chunk", fun, count)
            if key not in self._cache:  # built once per size, not on every call
                self._cache[key] = fun.mapaccum(count)
            chunk = self._cache[key]
            rows = slice(k0, k0 + count)
            block = np.asarray(
                chunk(state, timepts[rows], U[:, rows], U[:, k0 + 1 : k0 + count + 1])
            ).reshape(self.nstates, count)
            X[:, k0 + 1 : k0 + count + 1] = block
            state = ca.DM(block[:, -1])
            if check_finite and not np.all(np.isfinite(block)):
                bad = int(np.argmax(~np.all(np.isfinite(block), axis=0)))
                diverged_at = k0 + 1 + bad
                X[:, diverged_at + 1 :] = np.nan
                break
        Y = np.asarray(self.block.output.map(timepts.size)(timepts, X, U))
        Y = Y.reshape(self.noutputs, timepts.size)

        response = ct.TimeResponseData(
            timepts,
            Y,
            X,
            U,
            issiso=self.issiso,
            output_labels=self.output_labels,
            input_labels=self.input_labels,
            state_labels=self.state_labels,
            sysname=self.name,
            title="Input/output response for " + self.name,
            return_x=True,
            success=True,
            message=f"{method} with dt = {dt:g} s",
        )
        if diverged_at is not None:
            X_bad = X[:, diverged_at]
            state_name = self.state_labels[int(np.argmax(~np.isfinite(X_bad)))]
            raise SimulationError(
                f"{self.name}: the simulation diverged at t = {timepts[diverged_at]:.4g} s "
                f"({state_name} became non-finite); it stopped there and the states after "
                f"that time are NaN. Try a smaller dt (now {dt:g} s) or check the model.",
                response=response,
                time=float(timepts[diverged_at]),
            )
        return response

    def _grid(self, delta: float, dt: float | None) -> tuple[float, int, int]:
        """Step, ticks per sample period and macro steps per output interval."""
        requested = DEFAULT_DT if dt is None else float(dt)
        if not (requested > 0 and math.isfinite(requested)):
            raise ValueError(f"dt = {dt!r} must be a positive step in s")
        if self.sample_period:
            T = self.sample_period
            ratio = delta / T
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(
                    f"the output spacing {delta:g} s must be a multiple of the sample period "
                    f"{T:g} s of the sampled blocks"
                )
            ticks = max(1, math.ceil(T / requested - 1e-9))
            step = T / ticks
            if dt is not None and abs(step - requested) > 1e-12 * T:
                warnings.warn(
                    f"dt = {requested:g} s does not divide the sample period {T:g} s; "
                    f"using dt = {step:g} s",
                    stacklevel=3,
                )
            return step, ticks, int(round(ratio))
        ticks = max(1, math.ceil(delta / requested - 1e-9))
        step = delta / ticks
        if dt is not None and abs(step - requested) > 1e-12 * delta:
            warnings.warn(
                f"dt = {requested:g} s does not divide the output spacing {delta:g} s; "
                f"using dt = {step:g} s",
                stacklevel=3,
            )
        return step, ticks, 1


def _inputs(inputs, nu: int, npts: int) -> np.ndarray:
    if nu == 0:
        return np.zeros((0, npts))
    if inputs is None:
        return np.zeros((nu, npts))
    U = np.asarray(inputs, dtype=float)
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


def compile_model(sys, simd: bool | None = None) -> CompiledModel:
    """Read a model once: a ``ct`` system, or a :class:`Diagram`.

    The result is cached on the object, so calling :func:`simulate` again on
    the same model does not recompile it.

    Parameters
    ----------
    sys : InputOutputSystem or Diagram
        The model.
    simd : bool, optional
        Evaluate long runs of identical blocks (32 vehicles or more) with
        vectorised compiled C (``formation_blocks._simd``); default: when
        a C compiler is available. Results agree with the mapped form to
        rounding (``-ffast-math``); linearization always uses the exact
        CasADi form.

    Returns
    -------
    CompiledModel
    """
    from . import _simd

    simd = _simd.available() if simd is None else bool(simd)
    cache = getattr(sys, "_formation_blocks_compiled", None)
    if isinstance(cache, dict) and simd in cache:
        return cache[simd]
    if isinstance(sys, Diagram):
        blocks = [symbolic_block(b) for b in sys.blocks]
        _notice_uncompiled(sys.blocks, blocks)
        wiring = sparse_wiring(sys)

        @functools.cache
        def exact():
            return compose(blocks, *wiring, name=sys.name)

        block = compose(blocks, *wiring, name=sys.name, simd=simd) if simd else exact()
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
            block = compose(subsystems, *maps, name=sys.name or "system", simd=True)
        labels = (list(sys.state_labels), list(sys.input_labels), list(sys.output_labels))
        issiso = sys.issiso()
    else:
        raise TypeError(
            f"cannot simulate a {type(sys).__name__}: pass a python-control system "
            "(ct.nlsys, ct.ss, ct.interconnect) or a formation_blocks Diagram"
        )
    model = CompiledModel(
        sys.name or "system", block, *labels, issiso=issiso, sample_period=block.dt
    )
    model._cache["exact_block"] = exact
    model._cache["simd"] = simd
    if block.step is not None:
        model._cache["sampled_mask"] = _sampled_mask(sys, model.nstates)
    try:
        if not isinstance(cache, dict):
            cache = {}
            sys._formation_blocks_compiled = cache
        cache[simd] = model
    except AttributeError:
        pass
    return model


def _sampled_mask(sys, nstates: int) -> np.ndarray:
    blocks = sys.blocks if isinstance(sys, Diagram) else getattr(sys, "syslist", [sys])
    mask = []
    for b in blocks:
        mask += [1.0 if b.dt else 0.0] * b.nstates
    return np.asarray(mask) if len(mask) == nstates else np.zeros(nstates)


def _notice_uncompiled(systems, blocks) -> None:
    names = [s.name for s, b in zip(systems, blocks, strict=True) if not b.compiled]
    if names:
        print(
            f"formation_blocks: {', '.join(names)} not CasADi-backed; evaluated numerically "
            "(not compiled)"
        )


def simulate(
    sys,
    timepts,
    inputs=None,
    initial_state=None,
    method: str = "rk4",
    dt: float | None = None,
    check_finite: bool = True,
    simd: bool | None = None,
) -> ct.TimeResponseData:
    """Simulate a model with the compiled fixed-step engine.

    Parameters
    ----------
    sys : InputOutputSystem or Diagram
        A python-control system (any mix of CasADi-backed blocks,
        ``ct.ss`` and plain ``ct.nlsys``) or a formation Diagram.
    timepts : array_like
        Evenly spaced output times [s]; the response is reported there.
    inputs : array_like, optional
        External inputs: a scalar, one value per input, or an array
        (ninputs, len(timepts)), interpolated linearly in between as
        ``ct.input_output_response`` does. Zero by default.
    initial_state : array_like, optional
        Initial state; zero by default (``sys.initial_state`` for formation
        systems, see :func:`formation_blocks.formation_system`).
    method : {"rk4", "euler"}
        Fixed-step method.
    dt : float, optional
        Integration step [s]; default :data:`DEFAULT_DT`, shortened so it
        divides the output spacing (and the sample period).
    check_finite : bool
        Raise :class:`SimulationError` if the run diverged.
    simd : bool, optional
        Vectorised compiled C for runs of 32 or more identical blocks
        (default: when a C compiler is available); see :func:`compile_model`.

    Returns
    -------
    control.TimeResponseData
        With the labels of ``ct.input_output_response`` for the same model.

    Examples
    --------
    >>> import numpy as np, formation_blocks as fb
    >>> veh = fb.closed_loop_vehicle()
    >>> resp = fb.simulate(veh, np.linspace(0, 5, 501), inputs=[0, 0, 1, 0])
    >>> round(float(resp.outputs[2, -1]), 3)
    1.0
    """
    if initial_state is None:
        initial_state = getattr(sys, "initial_state", None)
        if initial_state is None and isinstance(sys, Diagram):
            initial_state = sys.info.get("initial_state")
    return compile_model(sys, simd=simd).simulate(
        timepts, inputs, initial_state, method=method, dt=dt, check_finite=check_finite
    )


def linearize(sys, x0, u0=None, t: float = 0.0, **kwargs) -> ct.StateSpace:
    """Exact linearization of a python-control system or a Diagram (CasADi AD).

    For python-control systems this is :func:`formation_blocks.linearization.linearize`
    (a drop-in for ``ct.linearize(..., copy_names=True)``); a Diagram is
    compiled first.
    """
    if isinstance(sys, Diagram):
        return compile_model(sys).linearize(x0, u0, t=t, name=kwargs.get("name"))
    return _linearize_system(sys, x0, u0, t, **kwargs)
