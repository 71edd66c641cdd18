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
import warnings
from dataclasses import dataclass, field

import casadi as ca
import control as ct
import numpy as np

import formation_blocks.core.compose as _composer
from formation_blocks.core.adapt import symbolic_block, system_key, system_objects
from formation_blocks.core.block import SymbolicBlock, pack_params
from formation_blocks.core.compose import compose
from formation_blocks.core.diagram import Diagram, sparse_wiring
from formation_blocks.core.linearization import ct_vector, linearize_block, operating_point
from formation_blocks.core.linearization import linearize as _linearize_system
from formation_blocks.core.purity import impure_system
from formation_blocks.core.resolve import resolve_params

# noqa F401 below: what moved from this module into its parts stays importable from here
from formation_blocks.engine.batch import _Batch
from formation_blocks.engine.buffers import POOLED_BUFFERS, _Buffered  # noqa: F401
from formation_blocks.engine.ctforms import _at_times, _ct_keywords, _inputs
from formation_blocks.engine.grid import (  # noqa: F401
    DEFAULT_DT,
    MAX_BYTES,
    MAX_STEPS,
    METHODS,
    _Grids,
    check_run_size,
)
from formation_blocks.engine.integrator import (  # noqa: F401
    CHUNK,
    COMPILE_STATS,
    SX_TICK_STATES,
    UNROLL,
    _Integrators,
    compile_stats,
)
from formation_blocks.engine.nogc import without_gc
from formation_blocks.engine.outcome import (
    RunStatus,
    SimulationError,
    check_method,
    diverged,
    model_raised,
    response,
    run_message,
)
from formation_blocks.engine.pyloop import PythonLoop
from formation_blocks.engine.reuse import (  # noqa: F401
    _BESIDE,
    _STRUCTURES,
    STRUCTURE_STATES,
    STRUCTURES,
    _keep_beside,
    clear_models,
)
from formation_blocks.engine.runs import _Runs
from formation_blocks.engine.stability import (  # noqa: F401
    MAX_GROWTH,
    RK4_STABLE_RADIUS,
    STEP_CHECK_STATES,
    _amplification,
    _balanced_norm,
    _StepCheck,
    growth_bound,
)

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

CSTEP_MIN_STEPS = 500
"""Fewest fixed steps (over all runs of a call) for which a small model's interval is
compiled to C (:mod:`formation_blocks.engine.codegen.cstep`) when its library is already in the
cache; a short run is done sooner without it than loading the library takes
(docs/benchmarks.md)."""
CSTEP_LOAD_WORK = 1_000_000
"""Fewest steps times instructions of the interpreted interval (over all runs of a call)
for which a compiled interval is *looked up* in the cache (``"load"``): finding it
writes the interval's C source to hash it, which for a small model costs more than a
short run saves (docs/benchmarks.md); the thesis run is 1200 steps of about 7200
instructions. An interval that calls a solver
(a QP) is always looked up, and a ``"build"`` is not gated."""
_PLAIN_CLASSES = frozenset({"SXFunction", "MXFunction", "Map", "Mapaccum"})
"""Functions whose cost their instructions measure; any other (a QP solver) is looked up
whatever the work."""
CSTEP_BUILD_STEPS = 40_000
"""Fixed steps a model integrates in one process (all its calls and runs together)
before its compiled interval is *built*, by default (``compile_model(simd=None)``).
gcc takes 2-3 s on an idle machine for the thesis step (20-40 s for networked ones
beside other work) and saves about 50 us per step (thesis: 0.095 -> 0.037 s CPU a
12 s run), so the build pays for itself after about 40 000 steps, 33 thesis runs:
a sweep builds it, a study of a few runs per structure and the test suite do not.
``simd=True`` builds it for any call of :data:`CSTEP_MIN_STEPS` steps."""


@dataclass
class CompiledModel(_Integrators, _Grids, _StepCheck, _Runs, _Batch):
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
    ) -> ct.TimeResponseData:
        """See :func:`simulate`."""
        impure = self._cache.get("impure")
        if impure and self.system is not None:  # its functions called only as ct calls them
            return PythonLoop(self.system, impure).simulate(
                timepts, inputs, initial_state, method, dt, check_finite, params, max_growth
            )  # its own step, one evaluation per stage: no extra calls for a check
        check_method(method, METHODS)
        timepts, grid = self._time_grid(timepts, dt, method)
        dt = grid.step
        x0 = ct_vector(
            0.0 if initial_state is None else initial_state, self.nstates, "initial_state", "X0"
        )
        U = _inputs(inputs, self.ninputs, timepts.size)
        P = self._P(params)
        if check_finite and check_step:
            self._check_step(float(timepts[0]), x0, U[:, 0], P, dt, method)
        bound = growth_bound(max_growth, check_finite, x0, U)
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
            why = model_raised(err, check_finite)
            Y = np.full((self.noutputs, timepts.size), np.nan)
            for k in range(timepts.size):
                try:
                    Y[:, k] = np.asarray(
                        self.block.output_p(timepts[k], X[:, k], U[:, k], Pdm)
                    ).reshape(-1)
                except RuntimeError:
                    bad_at, reason = k, why
                    X[:, k + 1 :] = np.nan
                    break
        result = response(
            self, timepts, Y, X, U, run_message(self, method, dt), success=bad_at is None,
            params=dict(params) if isinstance(params, dict) else params,
        )  # fmt: skip
        if bad_at is not None:
            raise diverged(self, result, X, timepts, bad_at, reason, dt)
        if check_finite and check_error:
            err = self._check_error(timepts, X, U, P, dt, method, grid.fast)
            if err is not None:
                err.response = result
                raise err
        return result

    def _compiled_step_mode(self, total: int) -> str | bool:
        """False, ``"load"`` (a library built before) or ``"build"`` for a call of ``total`` steps.

        Counts the steps this model integrates (:data:`CSTEP_BUILD_STEPS`).
        """
        mode = self._cache.get("cstep", False)
        if not mode or total < CSTEP_MIN_STEPS:
            return False
        self._cache["cstep_steps"] = self._cache.get("cstep_steps", 0) + total
        return "build" if self._compiled_step_hot() else "load"

    def _worth_loading(self, fun, total: int) -> bool:
        """Whether a run of ``total`` steps of the interpreted interval ``fun`` is work
        enough to look its compiled form up (:data:`CSTEP_LOAD_WORK`)."""
        from formation_blocks.engine.codegen.cstep import _size

        key = ("interval_size", fun)
        if key not in self._cache:
            plain = {g.class_name() for g in fun.find_functions()} <= _PLAIN_CLASSES
            self._cache[key] = _size(fun) if plain else None  # None: a solver inside
        size = self._cache[key]
        return size is None or total * size >= CSTEP_LOAD_WORK

    def _compiled_step_hot(self) -> bool:
        """Whether the compiled step is built now (:data:`CSTEP_BUILD_STEPS`), not only loaded."""
        mode = self._cache.get("cstep", False)
        return mode == "always" or self._cache.get("cstep_steps", 0) >= CSTEP_BUILD_STEPS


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
        this machine (and the run is work enough to look it up,
        :data:`CSTEP_LOAD_WORK`), and built once the model has integrated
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
    model._cache["impure"] = impure_system(sys) if isinstance(sys, ct.InputOutputSystem) else None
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
    check_error: bool = True,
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
    check_error : bool
        Watch the integration error over the whole run (with
        ``check_finite``): a few output intervals spread over the run, and the
        last, are integrated again at half the step; an error per step above
        :data:`~formation_blocks.engine.stability.ERROR_TOL` of a state's size,
        a state at rest while its rate is not zero, or a step past the
        stability limit where the error is largest (a run that became stiff,
        a step on a spurious fixed point of RK4) raises
        :class:`SimulationError` naming the time and a step that works.
        Continuous-time models without sampled blocks; False switches it off.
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
    impure = impure_system(sys) if isinstance(sys, ct.InputOutputSystem) else None
    model = PythonLoop(sys, impure) if impure else compile_model(sys, simd=simd)
    t_eval = given["evaluation_times"]
    run = functools.partial(model.simulate, method=method, dt=dt, check_finite=check_finite,
                            params=params, max_growth=max_growth, check_step=check_step,
                            check_error=check_error)  # fmt: skip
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
        ``name``, ``copy_names``, ``equilibrium`` and the other keywords of
        ``ct.linearize``; a Diagram takes ``name``, ``copy_names`` and
        ``equilibrium`` (at the rest point nearest ``x0``, found on
        ``sys.interconnect()``), and refuses any other.

    Returns
    -------
    control.StateSpace
        The linearization, with python-control's signal names and time base.
    """
    if isinstance(sys, Diagram):
        unknown = sorted(set(kwargs) - {"name", "copy_names", "equilibrium"})
        if unknown:
            raise TypeError(
                f"linearize() of a Diagram got unexpected keyword arguments {unknown}: it takes "
                "name, copy_names and equilibrium (a Diagram's names are always its own)"
            )
        if kwargs.get("equilibrium"):  # at the rest point nearest x0, found on its ct system
            op = operating_point(sys.interconnect(), x0, u0, t=t, params=params)
            x0, u0 = op.states, op.inputs
        return compile_model(sys).linearize(x0, u0, t=t, name=kwargs.get("name"), params=params)
    return _linearize_system(sys, x0, u0, t, params=params, **kwargs)
