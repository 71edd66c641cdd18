"""Exact linearization of any python-control system by CasADi automatic differentiation.

:func:`linearize` is a drop-in for ``ct.linearize(sys, x0, u0, copy_names=True)``:
the same ``StateSpace`` with the same signal labels and the same system name
(``<name>$linearized`` by default), but the Jacobians come from automatic
differentiation of the block's CasADi definition (:func:`symbolic_block`)
instead of forward differences, so they are exact to rounding at any
operating point. Nothing is retyped: the Jacobians are taken of the very
functions that the python-control callbacks evaluate.

:func:`loop_poles` and :func:`loop_coupling` read one loop (a set of named
states) out of a linearization: the poles of its diagonal block of ``A`` and
how strongly it is wired to the other states.

:func:`operating_point` finds the equilibrium of any system at given inputs
(``ct.find_operating_point``, with the states a caller holds fixed), such as a
closed-loop vehicle with blocks of its own whose rest is not zero (a thrust
lag carries the weight, m g). :func:`linearize` finds it when asked
(``equilibrium=True``) and warns with :class:`OperatingPointWarning`, naming
the states that are not at rest, when it is asked to linearize elsewhere.
"""

from __future__ import annotations

import inspect
import os
import warnings
import weakref
from collections.abc import Sequence

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.block import SymbolicBlock
from formation_blocks.core.resolve import resolve_params

__all__ = [
    "OperatingPointWarning",
    "linearize",
    "linearize_block",
    "loop_coupling",
    "loop_indices",
    "loop_poles",
    "operating_point",
]

REST_TOL = 1e-6
"""Largest |dx/dt| (|x[k+1] - x[k]| when sampled), relative to 1 + max|x|, still at rest."""


class OperatingPointWarning(UserWarning):
    """A linearization at a point that is not an equilibrium (some state moves there)."""


# one Jacobian function per symbolic block (and time base), built once and reused
_JACOBIANS: weakref.WeakKeyDictionary[SymbolicBlock, ca.Function] = weakref.WeakKeyDictionary()
_DISCRETE_JACOBIANS: weakref.WeakKeyDictionary[SymbolicBlock, ca.Function] = (
    weakref.WeakKeyDictionary()
)


def _jacobian_function(block: SymbolicBlock, discrete: bool = False) -> ca.Function:
    """``(t, x, u, p) -> (A, B, C, D)`` for ``block``, built once.

    ``discrete``: ``A, B`` of the update ``x[k+1] = f(t, x[k], u[k])`` (the
    block's ``step_p``), as ``ct.linearize`` takes them of a discrete-time
    system's update function.
    """
    cache = _DISCRETE_JACOBIANS if discrete else _JACOBIANS
    jac = cache.get(block)
    if jac is not None:
        return jac
    n, m = block.nstates, block.ninputs
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", n), ca.MX.sym("u", m)
    p = ca.MX.sym("p", block.nparams)
    h = block.output_p(t, x, u, p)
    fcn = block.step_p if discrete else block.update_p
    f = fcn(t, x, u, p) if fcn is not None else ca.MX(0, 1)
    moving = f - x if discrete else f  # zero at an equilibrium
    jac = ca.Function(
        "linearization",
        [t, x, u, p],
        [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(h, x), ca.jacobian(h, u), moving],
        ["t", "x", "u", "p"],
        ["A", "B", "C", "D", "moving"],
    )
    if block.compiled:
        try:
            jac = jac.expand()
        except RuntimeError:  # a QP solver or callback inside: keep the MX form
            pass
    cache[block] = jac
    return jac


def _vector(value, size: int, what: str) -> np.ndarray:
    vec = np.asarray(value, dtype=float).reshape(-1)
    if vec.size == 1 and size != 1:
        vec = np.full(size, float(vec[0]))
    if vec.size != size:
        raise ValueError(f"{what} has {vec.size} elements; the system has {size}")
    if not np.all(np.isfinite(vec)):
        raise ValueError(f"{what} must be finite, got {vec}")
    return vec


def ct_vector(value, size: int, what: str, name: str | None = None) -> np.ndarray:
    """A state or input vector as python-control reads one (``_process_vector_argument``).

    A list or tuple is concatenated (``[X0, 0]``, ``[xd, ud]``); a scalar fills
    the vector; anything else is flattened. A vector that is too short is padded
    with zeros, with python-control's warning ``"<name> too short; padding with
    zeros"`` when its last value is not 0.

    Parameters
    ----------
    value : array_like, list or scalar
        The vector as given.
    size : int
        Its length.
    what : str
        The argument's name, for errors.
    name : str, optional
        python-control's name of it, for the warning (``what`` when None).

    Returns
    -------
    numpy.ndarray
        ``size`` finite values.

    Raises
    ------
    ValueError
        If it is too long or not finite.
    TypeError
        If it is not numbers.
    """
    try:
        if isinstance(value, tuple | list):
            pieces = [np.asarray(v, dtype=float).reshape(-1) for v in value]
            vec = np.concatenate(pieces) if pieces else np.zeros(0)
        elif np.isscalar(value):
            vec = np.full(size, float(value))
        else:
            vec = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be numbers, got {value!r}") from None
    if vec.size < size:
        if vec.size == 0 or vec[-1] != 0:
            warnings.warn(f"{name or what} too short; padding with zeros", UserWarning,
                          stacklevel=3)  # fmt: skip
        vec = np.concatenate([vec, np.zeros(size - vec.size)])
    if vec.size != size:
        raise ValueError(f"{what} has {vec.size} elements; the system has {size}")
    if not np.all(np.isfinite(vec)):
        raise ValueError(f"{what} must be finite, got {vec}")
    return vec


def linearize(
    sys: ct.InputOutputSystem,
    x0,
    u0=None,
    t: float = 0.0,
    params: dict | None = None,
    *,
    copy_names: bool = True,
    equilibrium: bool = False,
    **kwargs,
) -> ct.StateSpace:
    """Exact linearization of ``sys`` at ``(x0, u0)`` by automatic differentiation.

    Parameters
    ----------
    sys : control.InputOutputSystem
        Any system :func:`formation_blocks.core.adapt.symbolic_block` accepts:
        a CasADi-backed block, an interconnection of them, a ``StateSpace``,
        or any ``ct.nlsys`` (differentiated by finite differences inside
        CasADi then, since its callbacks are plain Python).
    x0 : array_like or control.OperatingPoint
        State of the operating point; an ``OperatingPoint`` (the result of
        ``ct.find_operating_point``) also supplies ``u0``.
    u0 : array_like, optional
        Input of the operating point; 0 by default. A scalar is broadcast.
    t : float, optional
        Time of the operating point [s].
    params : dict, optional
        Parameter values, as ``ct.linearize(..., params=...)`` takes them
        (call time over interconnect over block, ``sys.params`` read now).
    copy_names : bool, optional
        Copy the state, input and output labels of ``sys`` and name the
        result ``<prefix><sys.name><suffix>`` from
        ``ct.config.defaults['iosys.linearized_system_name_prefix'/'_suffix']``
        (default ``'$linearized'``), exactly as ``ct.linearize(...,
        copy_names=True)``. True by default here: a linearization that
        forgets which state is which is of little use.
    equilibrium : bool, optional
        Linearize at the equilibrium nearest ``x0`` with the inputs held at
        ``u0`` (:func:`operating_point`; ``x0`` is its first guess). False by
        default: at ``x0`` as given, with an :class:`OperatingPointWarning`
        naming the states that move there when it is not an equilibrium
        (the poles of such a linearization describe no steady motion).
    **kwargs
        ``name``, ``inputs``, ``outputs``, ``states`` override the copied
        names, as in ``ct.linearize``.

    Returns
    -------
    control.StateSpace
        ``A = df/dx``, ``B = df/du``, ``C = dh/dx``, ``D = dh/du`` at the
        operating point, with the sample period of ``sys``. For a
        discrete-time system (numeric ``dt`` or ``dt=True``) ``A`` and ``B``
        are those of its update ``x[k+1] = f(t, x[k], u[k])``, and the result
        has the same ``dt``, as ``ct.linearize`` gives.

    Raises
    ------
    ValueError
        If ``x0`` or ``u0`` has the wrong size or is not finite, or ``sys``
        mixes sampled and continuous blocks (a sampled state has no
        derivative: linearize the continuous model), or ``equilibrium=True``
        and none is found.

    Warns
    -----
    OperatingPointWarning
        If ``(x0, u0)`` is not an equilibrium: some |dx/dt| is above
        :data:`REST_TOL` (1e-6) times 1 + max|x0|.

    Examples
    --------
    >>> import control as ct, numpy as np
    >>> import formation_blocks as fb
    >>> from formation_blocks.core.linearization import linearize, loop_poles
    >>> veh = fb.closed_loop_vehicle()
    >>> hover = ct.find_operating_point(veh, np.zeros(12), np.zeros(4))
    >>> lin = linearize(veh, hover)
    >>> lin.name
    'vehicle$linearized'
    >>> np.sort(loop_poles(lin, ["quadrotor_psi", "quadrotor_psidot"]).imag).round(3)
    array([-6.614,  6.614])
    """
    if equilibrium:
        if isinstance(x0, ct.OperatingPoint):
            u0 = x0.inputs if u0 is None else u0
            x0 = x0.states
        x0 = operating_point(sys, x0, u0, t=t, params=params)
    if isinstance(x0, ct.OperatingPoint):
        u0 = x0.inputs if u0 is None else u0
        x0 = x0.states
    names = {}
    if copy_names:
        names = {
            "name": ct.config.defaults["iosys.linearized_system_name_prefix"]
            + sys.name
            + ct.config.defaults["iosys.linearized_system_name_suffix"],
            "inputs": sys.input_labels,
            "outputs": sys.output_labels,
        }
        if sys.nstates:
            names["states"] = sys.state_labels
    names.update(kwargs)
    block = symbolic_block(sys)
    p = resolve_params(sys, block, params)
    return linearize_block(block, x0, u0, t, dt=sys.dt, label=sys.name, names=names, p=p)


def linearize_block(
    block: SymbolicBlock,
    x0,
    u0=None,
    t: float = 0.0,
    *,
    dt=0,
    label: str = "system",
    names: dict | None = None,
    p=None,
) -> ct.StateSpace:
    """The AD linearization of one :class:`SymbolicBlock` (see :func:`linearize`).

    ``names`` are passed to ``ct.ss`` (``name``, ``states``, ``inputs``,
    ``outputs``); ``p`` is the parameter vector (the block's defaults when None).

    Parameters
    ----------
    block : SymbolicBlock
        The block (compiled from a python-control system).
    x0, u0 : array_like or scalar
        Operating point; ``u0`` zero when None.
    t : float
        Time of the operating point.
    dt : float or True
        Time base of the result; a discrete block's own period when 0.
    label : str
        Name used in error messages.
    names : dict, optional
        Keywords for ``ct.ss`` (``name``, ``states``, ``inputs``, ``outputs``).
    p : array_like, optional
        Parameter vector; the block's defaults when None.

    Returns
    -------
    control.StateSpace
        A, B, C, D at the operating point (of the update map for a discrete block).

    Raises
    ------
    ValueError
        If the block mixes sampled and continuous states, or a vector has the wrong size.
    """
    discrete = block.step_p is not None and block.update_p is None and block.nstates > 0
    if block.step_p is not None and not discrete:
        raise ValueError(
            f"{label}: has sampled blocks (period {block.dt} s) beside continuous ones, and a "
            "sampled state has no derivative; linearize the continuous-time model"
        )
    if discrete and not dt:
        dt = block.dt
    pvec = block.param_default if p is None else p
    n, m, p = block.nstates, block.ninputs, block.noutputs
    x0 = ct_vector(x0, n, "x0")
    u0 = ct_vector(0.0 if u0 is None else u0, m, "u0")
    jac = _jacobian_function(block, discrete)
    A, B, C, D, moving = (np.array(M, dtype=float) for M in jac(t, x0, u0, pvec))
    states = (names or {}).get("states") or [f"x[{k}]" for k in range(n)]
    _warn_if_moving(moving.reshape(-1), x0, list(states), label, discrete)
    # empty matrices (a static block, a system without inputs) come back as 0 x 0
    A, B, C, D = A.reshape(n, n), B.reshape(n, m), C.reshape(p, n), D.reshape(p, m)
    lin = ct.ss(A, B, C, D, dt, remove_useless_states=False)
    return ct.ss(lin, **names) if names else lin


def loop_indices(lin: ct.InputOutputSystem, states: Sequence[str]) -> list[int]:
    """Indices of the named ``states`` of ``lin``, in the order given.

    Parameters
    ----------
    lin : control.InputOutputSystem
        A linearization with state labels (e.g. from :func:`linearize`).
    states : sequence of str
        The loop's state labels.

    Returns
    -------
    list of int

    Raises
    ------
    ValueError
        If a name is not a state of ``lin``; the message lists the states.
    """
    index = lin.state_index
    missing = [s for s in states if s not in index]
    if missing:
        raise ValueError(
            f"{lin.name}: no state named {', '.join(map(repr, missing))}; "
            f"its states are {', '.join(lin.state_labels)}"
        )
    return [index[s] for s in states]


def loop_poles(lin: ct.StateSpace, states: Sequence[str]) -> np.ndarray:
    """Poles of one loop: eigenvalues of the diagonal block of ``A`` on ``states``.

    They are poles of the whole system when the loop is decoupled from the
    other states (check with :func:`loop_coupling`).

    Parameters
    ----------
    lin : control.StateSpace
        A linearization with state names, e.g. from
        :func:`formation_blocks.linearize` (``copy_names=True``).
    states : sequence of str
        The loop's states, e.g. ``["quadrotor_z", "quadrotor_zdot"]``.

    Returns
    -------
    numpy.ndarray
        The eigenvalues, sorted by decreasing real part, then by imaginary part.

    Raises
    ------
    ValueError
        If a name is not a state of ``lin`` (the message lists its states).

    Examples
    --------
    >>> import numpy as np, formation_blocks as fb
    >>> lin = fb.linearize(fb.closed_loop_vehicle(), np.zeros(12), np.zeros(4))
    >>> fb.loop_poles(lin, ["quadrotor_psi", "quadrotor_psidot"]).round(3)
    array([-7.5-6.614j, -7.5+6.614j])
    """
    idx = loop_indices(lin, states)
    poles = np.linalg.eigvals(np.asarray(lin.A)[np.ix_(idx, idx)])
    return poles[np.lexsort((poles.imag, -poles.real))]


def loop_coupling(lin: ct.StateSpace, states: Sequence[str]) -> dict[str, float]:
    """How strongly one loop is wired to the other states of ``lin``.

    Parameters
    ----------
    lin : control.StateSpace
        A linearization with state names.
    states : sequence of str
        The loop's states.

    Returns
    -------
    dict
        ``from_others``: largest ``|A[i, j]|`` with ``i`` in the loop and
        ``j`` outside (the other states drive the loop); ``to_others``: the
        same with ``i`` outside and ``j`` in the loop. Both are 0 when the
        loop is decoupled; either being 0 already makes the loop's poles
        exact poles of ``lin``.
    """
    idx = loop_indices(lin, states)
    others = [k for k in range(lin.nstates) if k not in idx]
    A = np.asarray(lin.A)
    if not others:
        return {"from_others": 0.0, "to_others": 0.0}
    return {
        "from_others": float(np.max(np.abs(A[np.ix_(idx, others)]))),
        "to_others": float(np.max(np.abs(A[np.ix_(others, idx)]))),
    }


def _not_at_rest(moving: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Indices of the states whose |dx/dt| is above the rest tolerance, largest first."""
    moving = np.abs(np.asarray(moving, dtype=float).reshape(-1))
    limit = REST_TOL * (1.0 + np.max(np.abs(x0), initial=0.0))
    bad = np.flatnonzero(~(moving <= limit))  # NaN counts as moving
    return bad[np.argsort(-np.nan_to_num(moving[bad], nan=np.inf))]


def _moving_states(moving, x0, labels, discrete: bool) -> str:
    """``"thrust_lag_f (88.3), quadrotor_zdot (-9.81)"``: the states not at rest."""
    what = "x[k+1] - x[k]" if discrete else "dx/dt"
    bad = _not_at_rest(moving, x0)
    shown = ", ".join(f"{labels[k]} ({what} = {moving[k]:.3g})" for k in bad[:6])
    return shown + (f" and {bad.size - 6} more" if bad.size > 6 else "")


def _caller_stacklevel() -> int:
    """``stacklevel`` of the first frame outside this package (the user's call)."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    frame, level = inspect.currentframe().f_back, 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(package):
        frame, level = frame.f_back, level + 1
    return level


def _warn_if_moving(moving, x0, labels, label: str, discrete: bool) -> None:
    if moving.size and _not_at_rest(moving, x0).size:
        warnings.warn(
            f"{label}: linearizing away from an equilibrium; not at rest: "
            f"{_moving_states(moving, x0, labels, discrete)}. Find the equilibrium with "
            "fb.operating_point(sys, x0, u0), or pass equilibrium=True",
            OperatingPointWarning,
            stacklevel=_caller_stacklevel(),
        )


def operating_point(
    sys: ct.InputOutputSystem,
    x0=0.0,
    u0=None,
    *,
    t: float = 0.0,
    params: dict | None = None,
    fixed_states: Sequence = (),
) -> ct.OperatingPoint:
    """The equilibrium of ``sys`` near ``x0`` with its inputs held at ``u0``.

    A closed-loop vehicle with blocks of its own (a thrust lag, a filter, a
    trim integrator) rests at a state that is not zero: a lag's state carries
    the weight, m g. This finds it with ``ct.find_operating_point`` and checks
    it: every |dx/dt| (|x[k+1] - x[k]| for a sampled system) at most
    :data:`REST_TOL` times 1 + max|x|.

    Parameters
    ----------
    sys : control.InputOutputSystem
        Any python-control system with states (``ct.nlsys``, an
        interconnection, a vehicle from
        :func:`~formation_blocks.closed_loop_vehicle`).
    x0 : array_like or scalar, optional
        First guess of the state (python-control's vector rules: a scalar
        fills it, a short list is padded with zeros); returned as it is when
        it is an equilibrium already.
    u0 : array_like or scalar, optional
        The inputs, held fixed; 0 by default.
    t : float, optional
        Time [s], for a time-varying system.
    params : dict, optional
        Parameter values, as ``ct.find_operating_point`` takes them.
    fixed_states : sequence of int or str, optional
        States held at their value in ``x0`` (indices or state labels), such
        as a vehicle's position where a formation places it. The others are
        solved so that the whole system is at rest; if that has no solution,
        so that the free states are (their own derivatives zero).

    Returns
    -------
    control.OperatingPoint
        ``.states`` and ``.inputs`` (= ``u0``); pass it to :func:`linearize`.

    Raises
    ------
    ValueError
        If no equilibrium is found from ``x0``; the message names the states
        that still move and by how much.

    Examples
    --------
    The guess must be where the commands are not clipped (the thesis
    vehicle's thrust clips ~8 mm from z_des): a hover at 2 m from a guess there,

    >>> import numpy as np, formation_blocks as fb
    >>> guess = np.r_[0.0, 0.0, 2.0, np.zeros(9)]
    >>> hover = fb.operating_point(fb.closed_loop_vehicle(), guess, [0, 0, 2.0, 0])
    >>> float(hover.states[2])  # z at z_des
    2.0
    """
    n, m = sys.nstates, sys.ninputs
    x = ct_vector(x0, n, "x0")
    u = ct_vector(0.0 if u0 is None else u0, m, "u0")
    discrete = bool(sys.isdtime(strict=True))
    index = sys.state_index
    fixed = []
    for s in fixed_states:
        if isinstance(s, str):
            if s not in index:
                raise ValueError(
                    f"{sys.name}: fixed_states names {s!r}, which is not one of its states "
                    f"({', '.join(sys.state_labels)})"
                )
            s = index[s]
        fixed.append(int(s))
    fixed = sorted(set(fixed))
    free = [k for k in range(n) if k not in set(fixed)]

    def moving(state):
        f = np.asarray(sys.dynamics(t, state, u, params), dtype=float).reshape(-1)
        return f - state if discrete else f

    def rests(state, which=None):
        if state is None or not np.all(np.isfinite(state)):
            return False
        f = moving(state)
        return _not_at_rest(f if which is None else f[which], state).size == 0

    if n == 0 or rests(x):
        return ct.OperatingPoint(x, u)
    attempts = [{}] if not fixed else [
        {"ix": fixed, "root_method": "lm"},  # all of it at rest: more equations than unknowns
        {"ix": fixed, "idx": free},  # the free states at rest (their own derivatives)
    ]  # fmt: skip
    for kw in attempts:
        if fixed and not free:
            break
        if "idx" in kw and rests(x, free):  # the free states at rest already: kept exactly
            return ct.OperatingPoint(x, u)
        with warnings.catch_warnings():  # "number of constraints ... does not match": meant
            warnings.simplefilter("ignore", UserWarning)
            op = ct.find_operating_point(
                sys, x, u, t=t, params=params, iu=list(range(m)) if kw else None,
                return_result=True, **kw,
            )  # fmt: skip
        state = None if op.states is None else np.asarray(op.states, dtype=float)
        if rests(state, None if "idx" not in kw else free):
            return ct.OperatingPoint(state, u)
    labels = list(sys.state_labels)
    held = f", holding {', '.join(labels[k] for k in fixed)}" if fixed else ""
    raise ValueError(
        f"{sys.name}: no equilibrium found near x0 with the inputs at u0{held}; at x0 "
        f"not at rest: {_moving_states(moving(x), x, labels, discrete)}. Give a better "
        "guess x0 (a saturated command has no slope to follow), or check the block's "
        "equations"
    )
