"""Reference trajectories of the virtual reference frame, Section 5.2.3.

A trajectory gives the reference pose and its first two time derivatives,

    xi^r(t) = [x_c, y_c, z_c, alpha, beta, gamma]    (positions [m], Euler angles [rad]),
    xi_dot^r(t),  xi_ddot^r(t),

as one CasADi function ``t -> (xi, xi_dot, xi_ddot)`` (three 6-vectors). That
function is the single definition: :meth:`Trajectory.evaluate` maps it over
numeric times and :func:`reference_trajectory` wraps it as a block.

Trajectories
    :class:`PiecewiseConstantTrajectory`  xi_ddot^r piecewise constant, integrated
        exactly in closed form (ERRATA C10); :data:`THESIS_TRAJECTORY` is (5.5)-(5.10).
    :class:`FunctionTrajectory`  any user function of t.
    :data:`TRAJECTORY_PRESETS`  named trajectories for scenario files.

Block ``reference_trajectory`` (static, no inputs, no states)
    outputs  xi_r[0] .. xi_r[5], dxi_r[0] .. dxi_r[5], ddxi_r[0] .. ddxi_r[5]
             (xi^r, xi_dot^r, xi_ddot^r in the component order above)
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from itertools import pairwise
from types import MappingProxyType
from typing import NamedTuple

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.core.block import SymbolicBlock, attach, casadi_nlsys, make_function

__all__ = [
    "COMPONENTS",
    "REFERENCE_OUTPUTS",
    "Segment",
    "Trajectory",
    "PiecewiseConstantTrajectory",
    "FunctionTrajectory",
    "THESIS_TRAJECTORY",
    "TRAJECTORY_PRESETS",
    "SCALE_PARAM",
    "reference_trajectory",
]

COMPONENTS = ("x", "y", "z", "alpha", "beta", "gamma")
"""Names of the six components of xi^r, (4.2), in order."""

REFERENCE_OUTPUTS = (
    tuple(f"xi_r[{k}]" for k in range(6))
    + tuple(f"dxi_r[{k}]" for k in range(6))
    + tuple(f"ddxi_r[{k}]" for k in range(6))
)
"""Output signals of the :func:`reference_trajectory` block, in order."""

_OUT_NAMES = ("xi", "xi_dot", "xi_ddot")
_DEFAULT_PROBE_END = 12.0  # [s], the thesis simulation time t_sim
_DEFAULT_PROBE_POINTS = 25


def _finite_times(t, what: str = "t") -> np.ndarray:
    try:
        t = np.asarray(t, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number or an array of numbers [s]") from None
    if not np.isfinite(t).all():
        raise ValueError(f"{what} contains NaN or inf: times must be finite [s]")
    return t


class Trajectory(ABC):
    """A reference trajectory xi^r(t) with its first two derivatives.

    Subclasses build one CasADi function ``t -> (xi, xi_dot, xi_ddot)``;
    everything else here evaluates that function.

    Attributes
    ----------
    duration : float or None
        Intended length of a run [s] (12 s for the thesis trajectory), or None.
    compiled : bool
        False when the function calls back into Python (slower, no C code).
    """

    duration: float | None = None
    compiled: bool = True

    @abstractmethod
    def casadi_function(self) -> ca.Function:
        """CasADi function ``t -> (xi, xi_dot, xi_ddot)``, three 6 x 1 outputs."""

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """xi^r, xi_dot^r, xi_ddot^r at the times ``t`` [s].

        Evaluates :meth:`casadi_function` (mapped over the times).

        Parameters
        ----------
        t : float or array_like
            Finite times [s].

        Returns
        -------
        xi, xi_dot, xi_ddot : ndarray
            Shape (6,) for a scalar ``t``, else (6,) + ``t.shape``, e.g.
            (6, len(t)) for a 1-D array.
        """
        t = _finite_times(t)
        flat = t.reshape(1, -1)
        count = flat.shape[1]
        if count == 0:
            return tuple(np.zeros((6,) + t.shape) for _ in range(3))
        fcn = self.casadi_function()
        outs = (fcn if count == 1 else fcn.map(count))(flat)
        return tuple(np.asarray(o, dtype=float).reshape((6,) + t.shape) for o in outs)

    def _block_output(self) -> ca.Function:
        """``(t, x, u) -> [xi; xi_dot; xi_ddot]`` for the block (built once per trajectory)."""
        cached = getattr(self, "_block_output_cache", None)
        if cached is not None:
            return cached
        fcn = self.casadi_function()
        if self.compiled:
            output = make_function(
                "reference_trajectory_output", lambda t, x, u: ca.vertcat(*fcn(t)), 0, 0
            )
        else:  # a Python callback inside: it takes MX, not SX
            t, x, u = ca.MX.sym("t"), ca.MX.sym("x", 0), ca.MX.sym("u", 0)
            output = ca.Function(
                "reference_trajectory_output",
                [t, x, u],
                [ca.vertcat(*fcn(t))],
                ["t", "x", "u"],
                ["y"],
            )
            output._trajectory = self  # keeps the Python callback alive with the function
        self._block_output_cache = output
        return output


# ---------------------------------------------------------------------- piecewise constant


class Segment(NamedTuple):
    """One constant-acceleration piece: xi_ddot^r[component] = value on [t_start, t_end)."""

    component: int
    """Index 0..5 into COMPONENTS."""
    t_start: float
    """Start [s], included."""
    t_end: float
    """End [s], excluded."""
    value: float
    """Acceleration [m/s^2] or angular acceleration [rad/s^2]."""

    def describe(self) -> str:
        return (
            f"{COMPONENTS[self.component]} = {self.value:g} on [{self.t_start:g}, {self.t_end:g})"
        )


def _component_index(component, where: str) -> int:
    if isinstance(component, str) and component in COMPONENTS:
        return COMPONENTS.index(component)
    if (
        isinstance(component, int | np.integer)
        and not isinstance(component, bool)
        and 0 <= component < 6
    ):
        return int(component)
    raise ValueError(
        f"{where}: unknown component {component!r}; use an index 0..5 or one of "
        + ", ".join(COMPONENTS)
    )


def _segment(entry, number: int) -> Segment:
    where = f"segment {number} {tuple(entry) if isinstance(entry, Sequence) else entry!r}"
    if isinstance(entry, str) or not isinstance(entry, Sequence) or len(entry) != 4:
        raise ValueError(f"segment {number} = {entry!r}: give (component, t_start, t_end, value)")
    component = _component_index(entry[0], where)
    try:
        t_start, t_end, value = (float(v) for v in entry[1:])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: t_start, t_end and value must be numbers") from None
    if not all(math.isfinite(v) for v in (t_start, t_end, value)):
        raise ValueError(f"{where}: t_start, t_end and value must be finite (no NaN or inf)")
    if t_start < 0:
        raise ValueError(
            f"{where}: t_start = {t_start:g} s is negative; segments start at t >= 0, "
            "where the initial conditions (5.4) hold"
        )
    if not t_end > t_start:
        raise ValueError(f"{where}: t_end = {t_end:g} s must be after t_start = {t_start:g} s")
    return Segment(component, t_start, t_end, value)


def _six(value, what: str) -> np.ndarray:
    if value is None:
        out = np.zeros(6)
    else:
        try:
            out = np.array(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be 6 numbers {list(COMPONENTS)}") from None
        if out.size != 6:
            raise ValueError(f"{what} has {out.size} entries; it needs 6: {list(COMPONENTS)}")
        if not np.isfinite(out).all():
            raise ValueError(f"{what} = {out.tolist()}: entries must be finite")
    out.setflags(write=False)
    return out


def _check_duration(duration) -> float | None:
    if duration is None:
        return None
    try:
        duration = float(duration)
    except (TypeError, ValueError):
        raise ValueError(f"duration = {duration!r}: expected a number of seconds") from None
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r}: must be positive and finite [s]")
    return duration


def _piecewise_constant_expr(t, segments: Sequence[Segment], xi0, xi_dot0, scale=None):
    """Closed form of xi^r, xi_dot^r, xi_ddot^r at ``t`` (ERRATA C10).

    The one place the integration is written. For a segment of value a on
    [t0, t0 + D) let tau = clamp(t - t0, 0, D). Its contributions are
    a 1[t0 <= t < t0 + D] to xi_ddot, a tau to xi_dot, and
    a (tau^2 / 2 + D max(t - t0 - D, 0)) to xi; the initial conditions
    (5.4) add xi0 + xi_dot0 t and xi_dot0. A symbolic ``scale`` multiplies
    every value (a = scale * value, the product :meth:`~PiecewiseConstantTrajectory.scaled`
    rounds to, so both give the same numbers).
    """
    xi0, xi_dot0 = [float(v) for v in xi0], [float(v) for v in xi_dot0]
    xi = [xi0[k] + xi_dot0[k] * t for k in range(6)]
    xi_dot = [xi_dot0[k] + 0 * t for k in range(6)]
    xi_ddot = [0 * t for _ in range(6)]
    for seg in segments:
        k, a, t0 = seg.component, seg.value, seg.t_start
        if scale is not None:
            a = scale * a
        span = seg.t_end - seg.t_start
        tau = ca.fmin(ca.fmax(t - t0, 0), span)
        after = ca.fmax(t - t0 - span, 0)
        xi_ddot[k] += a * ca.if_else(ca.logic_and(t >= t0, t < seg.t_end), 1, 0)
        xi_dot[k] += a * tau
        xi[k] += a * (tau**2 / 2 + span * after)
    return ca.vertcat(*xi), ca.vertcat(*xi_dot), ca.vertcat(*xi_ddot)


SCALE_PARAM = "trajectory_scale"
"""python-control parameter of a :meth:`PiecewiseConstantTrajectory.with_scale_parameter`
block: the factor on every acceleration (1: the trajectory as given)."""


class PiecewiseConstantTrajectory(Trajectory):
    """xi_ddot^r piecewise constant per component, integrated exactly (Section 5.2.3).

    Each segment sets one component of xi_ddot^r (5.3) to a constant on a
    half-open interval [t_start, t_end); elsewhere that component's
    acceleration is 0. xi_dot^r and xi^r are the exact integrals from
    xi^r(0) = ``xi0`` and xi_dot^r(0) = ``xi_dot0`` (zeros by default, (5.4)),
    in closed form (ERRATA C10). Before t = 0 the frame moves with its
    initial velocity.

    Parameters
    ----------
    segments : sequence of (component, t_start, t_end, value)
        ``component`` is an index 0..5 or a name in :data:`COMPONENTS`;
        times [s] finite with 0 <= t_start < t_end; ``value`` finite
        [m/s^2 or rad/s^2]. Segments of one component must not overlap
        (they may touch: [4, 5) and [5, 6)).
    xi0, xi_dot0 : array_like, shape (6,), optional
        Initial pose and rate; zeros by default (5.4).
    duration : float, optional
        Intended run length [s]; None by default.

    Raises
    ------
    ValueError
        Naming the segment, for an unknown component, a non-finite time or
        value, t_end <= t_start, t_start < 0, or overlapping segments on one
        component; and for bad ``xi0``, ``xi_dot0`` or ``duration``.

    Examples
    --------
    >>> traj = PiecewiseConstantTrajectory([("x", 0, 2, 0.5)])
    >>> xi, xi_dot, xi_ddot = traj.evaluate(3.0)
    >>> float(xi[0]), float(xi_dot[0]), float(xi_ddot[0])
    (2.0, 1.0, 0.0)
    """

    scale_parameter: bool = False
    """The block declares :data:`SCALE_PARAM` (:meth:`with_scale_parameter`)."""

    def __init__(
        self,
        segments: Sequence[Sequence],
        xi0=None,
        xi_dot0=None,
        duration: float | None = None,
    ) -> None:
        if isinstance(segments, str) or not isinstance(segments, Sequence):
            raise ValueError(
                "segments must be a list of (component, t_start, t_end, value) tuples"
            )
        parsed = tuple(_segment(entry, k + 1) for k, entry in enumerate(segments))
        for component in range(6):
            mine = sorted(
                (seg.t_start, k + 1, seg)
                for k, seg in enumerate(parsed)
                if seg.component == component
            )
            for (_, k_prev, prev), (_, k_next, nxt) in pairwise(mine):
                if nxt.t_start < prev.t_end:
                    first, second = sorted([(k_prev, prev), (k_next, nxt)])
                    raise ValueError(
                        f"segment {second[0]} ({second[1].describe()}) overlaps segment "
                        f"{first[0]} ({first[1].describe()}): segments of one component "
                        "must not overlap; add the values into one segment per interval"
                    )
        self._segments = parsed
        self._xi0 = _six(xi0, "xi0")
        self._xi_dot0 = _six(xi_dot0, "xi_dot0")
        self.duration = _check_duration(duration)
        t = ca.SX.sym("t")
        self._function = ca.Function(
            "piecewise_constant_trajectory",
            [t],
            list(_piecewise_constant_expr(t, parsed, self._xi0, self._xi_dot0)),
            ["t"],
            list(_OUT_NAMES),
        )

    @property
    def segments(self) -> tuple[Segment, ...]:
        """The validated segments, in the order given."""
        return self._segments

    @property
    def xi0(self) -> np.ndarray:
        """xi^r(0), read-only."""
        return self._xi0

    @property
    def xi_dot0(self) -> np.ndarray:
        """xi_dot^r(0), read-only."""
        return self._xi_dot0

    def casadi_function(self) -> ca.Function:
        return self._function

    def scaled(self, factor: float) -> PiecewiseConstantTrajectory:
        """The same segments with every acceleration multiplied by ``factor``."""
        factor = float(factor)
        return PiecewiseConstantTrajectory(
            [(s.component, s.t_start, s.t_end, factor * s.value) for s in self._segments],
            self._xi0,
            self._xi_dot0,
            self.duration,
        )

    def with_scale_parameter(self) -> PiecewiseConstantTrajectory:
        """This trajectory whose block takes the scale of its accelerations as a parameter.

        :func:`reference_trajectory` of the result declares the python-control
        parameter :data:`SCALE_PARAM` (default 1): with value ``f`` the block
        gives what the block of :meth:`scaled` ``(f)`` gives, to the last bit,
        so runs that differ only in how aggressive the manoeuvre is share one
        compiled model (a sweep's ``trajectory.scale`` axis). The initial pose
        and rate are not scaled.

        Returns
        -------
        PiecewiseConstantTrajectory
        """
        out = PiecewiseConstantTrajectory(self._segments, self._xi0, self._xi_dot0, self.duration)
        out.scale_parameter = True
        return out

    def _block_output(self) -> ca.Function:
        if not self.scale_parameter:
            return super()._block_output()
        cached = getattr(self, "_block_output_cache", None)
        if cached is None:
            segments, xi0, xi_dot0 = self._segments, self._xi0, self._xi_dot0

            def body(t, x, u, p):
                scale = getattr(p, SCALE_PARAM)
                return ca.vertcat(*_piecewise_constant_expr(t, segments, xi0, xi_dot0, scale))

            cached = make_function(
                "reference_trajectory_output", body, 0, 0, params={SCALE_PARAM: 1.0}
            )
            self._block_output_cache = cached
        return cached

    def __repr__(self) -> str:
        segs = ", ".join(
            f"({COMPONENTS[s.component]!r}, {s.t_start:g}, {s.t_end:g}, {s.value:g})"
            for s in self._segments
        )
        extra = ""
        if self._xi0.any():
            extra += f", xi0={self._xi0.tolist()}"
        if self._xi_dot0.any():
            extra += f", xi_dot0={self._xi_dot0.tolist()}"
        if self.duration is not None:
            extra += f", duration={self.duration:g}"
        return f"PiecewiseConstantTrajectory([{segs}]{extra})"


# ---------------------------------------------------------------------- user functions


def _numeric_triplet(out, t: float) -> list[np.ndarray]:
    """Check a user function's value at ``t``: three finite 6-vectors."""
    if not isinstance(out, Sequence | np.ndarray) or len(out) != 3:
        raise ValueError(
            f"the trajectory function returned {type(out).__name__} at t = {t:g} s; it must "
            "return (xi, xi_dot, xi_ddot), three 6-vectors"
        )
    values = []
    for label, value in zip(_OUT_NAMES, out, strict=True):
        try:
            v = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(
                f"the trajectory function's {label} at t = {t:g} s is not numeric: {value!r}"
            ) from None
        if v.size != 6:
            raise ValueError(
                f"the trajectory function's {label} at t = {t:g} s has {v.size} entries; "
                f"each of xi, xi_dot, xi_ddot needs 6 ({', '.join(COMPONENTS)})"
            )
        if not np.isfinite(v).all():
            raise ValueError(
                f"the trajectory function's {label} at t = {t:g} s is {v.tolist()}: "
                "it must be finite (no NaN or inf)"
            )
        values.append(v)
    return values


def _sx_vector(value) -> ca.SX:
    """A 6 x 1 SX from what a user function returned for a symbolic t."""
    if isinstance(value, ca.MX):
        raise TypeError("MX output")
    if isinstance(value, ca.SX | ca.DM | int | float | np.number):
        expr = ca.SX(value)
    else:
        items = np.asarray(value, dtype=object).reshape(-1)
        expr = ca.vertcat(*[ca.SX(item) for item in items])
    if expr.numel() != 6:
        raise ValueError("wrong size")
    return ca.reshape(expr, 6, 1)


class _TrajectoryCallback(ca.Callback):
    """Evaluate a Python trajectory function ``t -> (xi, xi_dot, xi_ddot)`` inside CasADi."""

    def __init__(self, name: str, fn: Callable):
        ca.Callback.__init__(self)
        self._fn = fn
        self.construct(name, {"enable_fd": True})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 3

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(6, 1)

    def eval(self, args):
        t = float(args[0])
        return [ca.DM(v) for v in _numeric_triplet(self._fn(t), t)]


class FunctionTrajectory(Trajectory):
    """A trajectory from a user function ``fn(t) -> (xi, xi_dot, xi_ddot)``.

    ``fn`` takes a time [s] and returns three 6-vectors (any array-like).
    If it also works on a CasADi ``SX`` symbol (written with ``casadi`` or
    ``numpy`` functions such as ``np.sin``, ``np.where``; no Python ``if`` on
    t), the CasADi function is built symbolically from it (``compiled =
    True``). Otherwise — or if the symbolic result disagrees with plain calls
    on the probe grid — it is wrapped numerically in a CasADi callback
    (``compiled = False``; slower, evaluated in Python).

    The derivatives are taken as given: ``fn`` is responsible for
    ``xi_dot`` and ``xi_ddot`` being the derivatives of ``xi``.

    Parameters
    ----------
    fn : callable
        ``t -> (xi, xi_dot, xi_ddot)``.
    duration : float, optional
        Intended run length [s]; None by default.
    probe_times : array_like, optional
        Times [s] at which ``fn`` is checked at construction; 25 points on
        [0, duration] (or [0, 12 s] without a duration) by default.

    Raises
    ------
    ValueError
        If at a probe time ``fn`` raises, does not return three 6-vectors, or
        returns NaN or inf. Times off the probe grid are not checked here.

    Examples
    --------
    >>> import numpy as np
    >>> def circle(t):
    ...     c, s = np.cos(t), np.sin(t)
    ...     return [c, s, 0, 0, 0, 0], [-s, c, 0, 0, 0, 0], [-c, -s, 0, 0, 0, 0]
    >>> FunctionTrajectory(circle).compiled
    True
    """

    def __init__(
        self,
        fn: Callable,
        duration: float | None = None,
        probe_times=None,
    ) -> None:
        if not callable(fn):
            raise ValueError(f"fn = {fn!r}: expected a function t -> (xi, xi_dot, xi_ddot)")
        self._fn = fn
        self.duration = _check_duration(duration)
        if probe_times is None:
            end = self.duration if self.duration is not None else _DEFAULT_PROBE_END
            probe = np.linspace(0.0, end, _DEFAULT_PROBE_POINTS)
        else:
            probe = _finite_times(probe_times, "probe_times").reshape(-1)
            if probe.size == 0:
                raise ValueError("probe_times is empty: give at least one time [s]")
        self.probe_times = probe
        expected = np.array([self._call(tp) for tp in probe])  # (N, 3, 6)

        function = self._symbolic_function()
        if function is not None:
            got = np.stack(
                [np.asarray(o).reshape(6, -1).T for o in function.map(probe.size)(probe[None])],
                axis=1,
            )
            if not np.allclose(got, expected, rtol=1e-9, atol=1e-12):
                function = None  # e.g. numpy code that means something else on symbols
        if function is None:
            self._callback = _TrajectoryCallback("function_trajectory_callback", fn)
            t = ca.MX.sym("t")
            function = ca.Function(
                "function_trajectory", [t], list(self._callback(t)), ["t"], list(_OUT_NAMES)
            )
            function._callback = self._callback  # keep the callback alive with the function
            self.compiled = False
        else:
            self.compiled = True
        self._function = function

    def _call(self, t: float) -> list[np.ndarray]:
        try:
            out = self._fn(float(t))
        except Exception as exc:
            raise ValueError(
                f"the trajectory function raised {type(exc).__name__} at t = {t:g} s: {exc}"
            ) from exc
        return _numeric_triplet(out, float(t))

    def _symbolic_function(self) -> ca.Function | None:
        t = ca.SX.sym("t")
        try:
            with warnings.catch_warnings():
                # casadi's notice about numpy functions on symbols: the result is
                # checked against plain numeric calls below
                warnings.simplefilter("ignore", FutureWarning)
                out = self._fn(t)
                parts = [_sx_vector(v) for v in out]
            if len(parts) != 3:
                return None
            return ca.Function("function_trajectory", [t], parts, ["t"], list(_OUT_NAMES))
        except Exception:
            return None  # not expressible on symbols: wrap numerically instead

    @property
    def fn(self) -> Callable:
        """The user function."""
        return self._fn

    def casadi_function(self) -> ca.Function:
        return self._function

    def __repr__(self) -> str:
        name = getattr(self._fn, "__qualname__", repr(self._fn))
        dur = f", duration={self.duration:g}" if self.duration is not None else ""
        return f"FunctionTrajectory({name}{dur}, compiled={self.compiled})"


# ---------------------------------------------------------------------- presets


def _thesis_segments(scale: float = 1.0) -> list[tuple]:
    """(5.5)-(5.10): the printed intervals, made half-open (ERRATA C10)."""
    return [
        ("x", 0.0, 2.0, scale * 0.5),  # (5.5)  [m/s^2]
        ("z", 0.0, 2.0, scale * 1.5),  # (5.7)  [m/s^2]
        ("z", 8.0, 10.0, scale * -1.5),  # (5.7)
        ("alpha", 4.0, 5.0, scale * math.pi / 2),  # (5.8)  [rad/s^2]
        ("alpha", 5.0, 6.0, scale * -math.pi / 2),  # (5.8)
    ]  # (5.6), (5.9), (5.10): y, beta, gamma accelerations are 0


THESIS_TRAJECTORY = PiecewiseConstantTrajectory(_thesis_segments(), duration=12.0)
"""The thesis trajectory (5.5)-(5.10) from rest (5.4), t_sim = 12 s.

Rise at 1.5 m/s^2 and move forward at 0.5 m/s^2 for 2 s (reaching 3 m/s up,
faster than a quadrotor's terminal climb speed, and 1 m/s forward), turn the
frame by alpha = pi/2 between 4 s and 6 s, brake the climb between 8 s and 10 s.
The printed closed intervals overlap at the switching instants; here they are
half-open, which only decides xi_ddot^r at those instants.
"""

TRAJECTORY_PRESETS = MappingProxyType(
    {
        "thesis": THESIS_TRAJECTORY,
        "hover": PiecewiseConstantTrajectory([], duration=12.0),
        "climb_and_turn_slow": PiecewiseConstantTrajectory(_thesis_segments(0.5), duration=12.0),
    }
)
"""Named trajectories for scenario files (read-only mapping).

``thesis``                (5.5)-(5.10), 12 s.
``hover``                 xi^r = 0 throughout, 12 s.
``climb_and_turn_slow``   the thesis segments at half the accelerations: climbs at
                          1.5 m/s (below the 2.0 m/s terminal climb speed of Table 5.2's
                          quadrotor) and turns by pi/4; 12 s.
"""


def _resolve(trajectory) -> Trajectory:
    if trajectory is None:
        return THESIS_TRAJECTORY
    if isinstance(trajectory, Trajectory):
        return trajectory
    if isinstance(trajectory, str):
        try:
            return TRAJECTORY_PRESETS[trajectory]
        except KeyError:
            raise ValueError(
                f"unknown trajectory preset {trajectory!r}; choose one of "
                + ", ".join(sorted(TRAJECTORY_PRESETS))
            ) from None
    if callable(trajectory):
        return FunctionTrajectory(trajectory)
    raise ValueError(
        f"trajectory = {trajectory!r}: give a Trajectory, a preset name "
        f"({', '.join(sorted(TRAJECTORY_PRESETS))}) or a function t -> (xi, xi_dot, xi_ddot)"
    )


# ---------------------------------------------------------------------- block


def reference_trajectory(
    trajectory: Trajectory | str | Callable | None = None,
    name: str = "reference_trajectory",
) -> ct.NonlinearIOSystem:
    """The reference trajectory as a static block driven by time (Section 5.2.3).

    Parameters
    ----------
    trajectory : Trajectory, str or callable, optional
        A :class:`Trajectory`, the name of a preset in
        :data:`TRAJECTORY_PRESETS`, or a function for
        :class:`FunctionTrajectory`; :data:`THESIS_TRAJECTORY` by default.
    name : str, optional
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        No inputs, no states; outputs ``xi_r[0..5]``, ``dxi_r[0..5]``,
        ``ddxi_r[0..5]`` (xi^r, xi_dot^r, xi_ddot^r at time t).

    Examples
    --------
    >>> ref = reference_trajectory()
    >>> ref.output_labels[:3]
    ['xi_r[0]', 'xi_r[1]', 'xi_r[2]']
    >>> [round(float(v), 6) for v in ref.output(2.0, [], [])[:3]]
    [1.0, 0.0, 3.0]
    """
    trajectory = _resolve(trajectory)
    output = trajectory._block_output()
    params = {SCALE_PARAM: 1.0} if getattr(trajectory, "scale_parameter", False) else None
    sys = casadi_nlsys(
        None, output, inputs=(), outputs=REFERENCE_OUTPUTS, name=name, params=params
    )
    if not trajectory.compiled:
        attach(sys, SymbolicBlock(None, output, compiled=False))
    return sys
