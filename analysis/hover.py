"""Hover study of one closed-loop vehicle: thesis Section 5.1.

What it does, in order:

1. **Hover equilibrium** of :func:`formation_blocks.closed_loop_vehicle`, found by
   ``ct.find_operating_point`` (not assumed), and its **exact linearization**
   (:func:`formation_blocks.core.linearization.linearize`, CasADi AD).
2. **Loop poles**: the diagonal block of ``A`` on the states of each loop of
   Figure 3.4 -- altitude (z, zdot), yaw (psi, psidot), x (x, xdot, theta,
   thetadot), y (y, ydot, phi, phidot) -- with damping ratio and natural
   frequency per pole, and a check that the loops decouple at hover.
3. **Step responses** of Figures 5.1-5.3 (altitude, x, y): the linearization
   (``ct.step_response``, ``ct.step_info``) beside the saturated nonlinear
   model (``ct.input_output_response``). A 1 m step saturates the thrust
   (altitude) and the tilt (x, y): the nonlinear responses differ, and that
   is reported, not tuned away.
4. **Acceleration limits** (3.61)-(3.66): analytic at zero velocity (Table
   5.1) and as functions of velocity, and measured from four simulations of
   the saturated closed loop with a far-away setpoint: full-thrust climb,
   free fall (thrust clipped at 0), full-tilt translation in x and in y
   (tilt starting at, and held at, its limit; the altitude loop holds z).

Every number comes from evaluating the blocks; no model equation is retyped
here. :func:`hover_summary` returns the JSON-ready summary (reused by the
Chapter 5 study); :func:`run` also writes ``fig5_01.png``, ``fig5_02.png``,
``fig5_03.png``, ``accel_limits.png`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import control as ct
import numpy as np
from matplotlib.figure import Figure

import formation_blocks as fb
from formation_blocks.core.conventions import conventions_summary, summary_entry
from formation_blocks.core.linearization import linearize, loop_coupling, loop_poles

from . import InputError, atomic_output_dir, jsonable, write_json
from .figures import save_figure

__all__ = [
    "LOOPS",
    "MANOEUVRES",
    "STEP_AXES",
    "TABLE_5_1",
    "Hover",
    "HoverStudy",
    "LoopAnalysis",
    "Manoeuvre",
    "ManoeuvreResult",
    "StepAxis",
    "StepComparison",
    "accel_limits",
    "add_arguments",
    "format_summary",
    "hover_equilibrium",
    "hover_study",
    "hover_summary",
    "limit_manoeuvres",
    "loop_analysis",
    "main",
    "run",
    "step_responses",
]

LOOPS: dict[str, tuple[str, ...]] = {
    "altitude": ("z", "zdot"),  # (3.31), (3.35)-(3.36)
    "yaw": ("psi", "psidot"),  # (3.34), (3.40)
    "x": ("x", "xdot", "theta", "thetadot"),  # (3.46)-(3.51)
    "y": ("y", "ydot", "phi", "phidot"),  # (3.55)-(3.60), ERRATA E2, E3
}
"""The loops of Figure 3.4, each by the vehicle outputs that are its states."""

TABLE_5_1: dict[str, float] = {"x": 0.5, "y": 0.5, "z_pos": 1.8, "z_neg": 9.81}
"""Thesis Table 5.1: largest acceleration magnitude per direction [m/s^2]."""

FAR = 1.0e3
"""Distance of the setpoint in the limit manoeuvres [m]: far enough that the
clipped command stays at its limit for the whole run."""


# --------------------------------------------------------------------------- hover


@dataclass(frozen=True)
class Hover:
    """A closed-loop vehicle at its hover equilibrium.

    Attributes
    ----------
    vehicle : control.InterconnectedSystem
        :func:`formation_blocks.closed_loop_vehicle`.
    params, gains : QuadrotorParams, VehicleGains
    operating_point : control.OperatingPoint
        From ``ct.find_operating_point`` with the inputs held at the setpoint.
    linearization : control.StateSpace
        Exact (AD) linearization at the operating point, labels copied.
    residual : float
        Largest ``|dx/dt|`` at the operating point.
    """

    vehicle: ct.InterconnectedSystem
    params: fb.QuadrotorParams
    gains: fb.VehicleGains
    operating_point: ct.OperatingPoint
    linearization: ct.StateSpace
    residual: float

    def state(self, short: str) -> str:
        """Full state label of a vehicle signal: ``'z'`` -> ``'quadrotor_z'``."""
        return _state_label(self.vehicle, short)


def _state_label(sys: ct.InputOutputSystem, short: str) -> str:
    delim = ct.config.defaults["iosys.state_name_delim"]
    matches = [s for s in sys.state_labels if s == short or s.endswith(delim + short)]
    if len(matches) != 1:
        raise ValueError(f"{sys.name}: {len(matches)} states named like {short!r}: {matches}")
    return matches[0]


def hover_equilibrium(
    params: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    altitude: float = 0.0,
) -> Hover:
    """Hover equilibrium of the closed-loop vehicle and its exact linearization.

    Parameters
    ----------
    params, gains : optional
        Table 5.2 by default.
    altitude : float, optional
        Hover altitude z_des [m]; x_des = y_des = psi_des = 0.

    Returns
    -------
    Hover

    Raises
    ------
    RuntimeError
        If ``ct.find_operating_point`` does not converge.
    """
    params, gains = params or fb.QuadrotorParams(), gains or fb.VehicleGains()
    veh = fb.closed_loop_vehicle(params, gains)
    setpoint = np.zeros(veh.ninputs)
    setpoint[veh.input_index["z_des"]] = altitude
    # the guess must lie within the unsaturated band (|z - z_des| < ~8 mm for Table 5.2):
    # farther out u1 sits on a clip, the residual is flat in z and the root finder stalls
    guess = np.zeros(veh.nstates)
    guess[veh.state_index[_state_label(veh, "z")]] = altitude
    op = ct.find_operating_point(veh, guess, setpoint, return_result=True)
    if not op.result.success:
        raise RuntimeError(f"no hover equilibrium found: {op.result.message}")
    residual = float(np.max(np.abs(veh.dynamics(0.0, op.states, op.inputs))))
    return Hover(veh, params, gains, op, linearize(veh, op), residual)


# --------------------------------------------------------------------------- poles


@dataclass(frozen=True)
class LoopAnalysis:
    """Poles of one loop of the linearized vehicle.

    Attributes
    ----------
    name : str
    states : tuple of str
        Full state labels of the loop.
    poles : ndarray of complex
        Eigenvalues of the loop's diagonal block of ``A``.
    zeta, wn : ndarray
        Damping ratio and natural frequency [rad/s] per pole
        (``zeta = -Re p / |p|``, ``wn = |p|``, as ``ct.damp``).
    characteristic_polynomial : ndarray
        Coefficients of det(sI - A_loop), highest power first.
    coupling : dict
        :func:`formation_blocks.core.linearization.loop_coupling` of the loop.
    """

    name: str
    states: tuple[str, ...]
    poles: np.ndarray
    zeta: np.ndarray
    wn: np.ndarray
    characteristic_polynomial: np.ndarray
    coupling: dict[str, float]

    @property
    def decoupled(self) -> bool:
        """No entry of ``A`` links the loop to another state (within 1e-9)."""
        return max(self.coupling.values()) <= 1e-9


def loop_analysis(hover: Hover) -> dict[str, LoopAnalysis]:
    """Poles, damping and natural frequency of each loop in :data:`LOOPS`.

    Returns
    -------
    dict
        Loop name -> :class:`LoopAnalysis`.
    """
    lin = hover.linearization
    out = {}
    for name, shorts in LOOPS.items():
        states = tuple(hover.state(s) for s in shorts)
        poles = loop_poles(lin, states)
        wn = np.abs(poles)
        zeta = np.where(wn > 0, -poles.real / np.where(wn > 0, wn, 1.0), -1.0)
        idx = [lin.state_index[s] for s in states]
        charpoly = np.real(np.poly(np.asarray(lin.A)[np.ix_(idx, idx)]))
        out[name] = LoopAnalysis(
            name, states, poles, zeta, wn, charpoly, loop_coupling(lin, states)
        )
    return out


# --------------------------------------------------------------------------- steps


@dataclass(frozen=True)
class StepAxis:
    """One step-response figure of Section 5.1."""

    name: str
    setpoint: str
    """Vehicle input that steps."""
    output: str
    """Vehicle output that responds."""
    detail: str
    """Second signal plotted: what saturates or what shows it."""
    detail_label: str
    filename: str
    figure: str


STEP_AXES: tuple[StepAxis, ...] = (
    StepAxis("altitude", "z_des", "z", "zdot", "climb rate zdot [m/s]", "fig5_01.png", "5.1"),
    StepAxis("x", "x_des", "x", "theta", "pitch theta [rad]", "fig5_02.png", "5.2"),
    StepAxis("y", "y_des", "y", "phi", "roll phi [rad]", "fig5_03.png", "5.3"),
)


@dataclass(frozen=True)
class StepComparison:
    """Linear and nonlinear response to a step of one setpoint.

    ``linear`` and ``nonlinear`` map a vehicle output label to its time
    history (absolute values, hover added back to the linear response);
    ``*_info`` are ``ct.step_info`` dictionaries of the normalised response.
    """

    axis: StepAxis
    step: float
    time: np.ndarray
    linear: dict[str, np.ndarray]
    nonlinear: dict[str, np.ndarray]
    linear_info: dict[str, float]
    nonlinear_info: dict[str, float]
    settled: dict[str, bool] = field(default_factory=dict)


SOLVER = {"method": "LSODA", "rtol": 1e-8, "atol": 1e-10}
"""``solve_ivp`` options for the nonlinear runs: LSODA is the fastest of the
scipy methods on this stiff-ish (poles from -0.5 to -39), clipped model."""


def _step_info(y: np.ndarray, time: np.ndarray) -> dict[str, float]:
    """``ct.step_info`` of a normalised (0 -> 1) response, NaN if it never rises."""
    try:
        return ct.step_info(y, time, final_output=1.0)
    except IndexError:  # never reached 10 % / 90 % of the step
        keys = ("RiseTime", "SettlingTime", "Overshoot", "Peak", "PeakTime")
        return dict.fromkeys(keys, math.nan)


MAX_STEP_DURATION = 120.0
"""Longest step-response run [s]: a run that has not settled is doubled up to this."""


def _step_duration(hover: Hover, axis: StepAxis, step: float, linear_settling: float) -> float:
    """Twice the linear settling time plus the time to cover the step twice at
    the terminal speed of that direction (saturated runs are slower)."""
    vt = fb.terminal_velocities(hover.params)
    key = {"altitude": "z_up" if step > 0 else "z_down", "x": "x", "y": "y"}[axis.name]
    travel = 2 * abs(step) / vt[key] if math.isfinite(vt[key]) else 0.0
    return math.ceil(2 * (2 * linear_settling + travel)) / 2


def step_responses(
    hover: Hover,
    step: float = 1.0,
    duration: float | None = None,
    dt: float = 5e-3,
    axes: tuple[StepAxis, ...] = STEP_AXES,
) -> dict[str, StepComparison]:
    """Step responses of Figures 5.1-5.3, linear and nonlinear side by side.

    Parameters
    ----------
    hover : Hover
        From :func:`hover_equilibrium`; the steps start there.
    step : float, optional
        Step size [m] added to the hover setpoint.
    duration : float, optional
        Simulated time [s]. By default twice the linear settling time plus
        the time to cover the step twice at terminal speed, doubled (up to
        :data:`MAX_STEP_DURATION`) until the nonlinear response has settled.
    dt : float, optional
        Sample period of the returned histories [s].
    axes : tuple of StepAxis, optional

    Returns
    -------
    dict
        Axis name -> :class:`StepComparison`.
    """
    if not (math.isfinite(step) and step != 0):
        raise InputError(f"step = {step!r}: must be a finite, nonzero distance in m")
    veh, lin, op = hover.vehicle, hover.linearization, hover.operating_point
    y0 = np.asarray(veh.output(0.0, op.states, op.inputs), dtype=float)
    out = {}
    for axis in axes:
        i_in = lin.input_index[axis.setpoint]
        i_out = lin.output_index[axis.output]
        linear_info = ct.step_info(lin[i_out, i_in])
        t_end = duration or _step_duration(hover, axis, step, linear_info["SettlingTime"])
        while True:
            time = np.arange(0.0, t_end + dt / 2, dt)
            inputs = np.repeat(np.asarray(op.inputs, dtype=float)[:, None], time.size, axis=1)
            inputs[i_in] += step
            sim = ct.input_output_response(veh, time, inputs, op.states, solve_ivp_kwargs=SOLVER)
            normalised = (sim.outputs[i_out] - y0[i_out]) / step
            nonlinear_info = _step_info(normalised, time)
            # settled: inside the 2 % band for at least the last quarter of the run
            settled = bool(nonlinear_info["SettlingTime"] <= 0.75 * t_end)
            if settled or duration is not None or t_end >= MAX_STEP_DURATION:
                break
            t_end = min(2 * t_end, MAX_STEP_DURATION)  # saturated runs can be much slower
        resp = ct.step_response(lin, time, input=i_in)
        linear = {
            label: y0[k] + step * resp.outputs[k, 0] for k, label in enumerate(lin.output_labels)
        }
        nonlinear = {label: sim.outputs[k] for k, label in enumerate(veh.output_labels)}
        out[axis.name] = StepComparison(
            axis,
            step,
            time,
            linear,
            nonlinear,
            linear_info,
            nonlinear_info,
            settled={
                "linear": bool(linear_info["SettlingTime"] <= 0.75 * t_end),
                "nonlinear": settled,
            },
        )
    return out


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class Manoeuvre:
    """A saturated run that measures one acceleration limit of Table 5.1."""

    name: str
    description: str
    setpoint: str
    """Vehicle input moved :data:`FAR` away, so its clipped command saturates."""
    sign: int
    """Direction of the setpoint offset."""
    velocity: str
    """Vehicle output whose rate is the measured acceleration."""
    limit: str
    """Key of the analytic limit in ``accel_limits``."""
    terminal: str
    """Key in ``terminal_velocities``."""
    tilt: tuple[str, str, int] | None = None
    """(state, QuadrotorParams field, sign): start tilted at the limit."""


MANOEUVRES: tuple[Manoeuvre, ...] = (
    Manoeuvre("climb", "full-thrust climb: z_des far above, u1 clipped at ft_max, level",
              "z_des", +1, "zdot", "z_pos", "z_up"),
    Manoeuvre("free_fall", "free fall: z_des far below, u1 clipped at 0",
              "z_des", -1, "zdot", "z_neg", "z_down"),
    Manoeuvre("x_full_tilt", "full tilt along +x: theta at theta_max, altitude loop holds z",
              "x_des", +1, "xdot", "x_pos", "x", ("theta", "theta_max", +1)),
    Manoeuvre("y_full_tilt", "full tilt along +y: phi at -phi_max (ERRATA E3), altitude holds z",
              "y_des", +1, "ydot", "y_pos", "y", ("phi", "phi_max", -1)),
)  # fmt: skip


@dataclass(frozen=True)
class ManoeuvreResult:
    """Measured history of one :class:`Manoeuvre`.

    Attributes
    ----------
    manoeuvre : Manoeuvre
    time : ndarray
    velocity, acceleration : ndarray
        The manoeuvre's velocity [m/s] and its rate [m/s^2], the latter the
        closed loop's own ``dynamics`` along the simulated trajectory.
    altitude_drift : float
        Largest ``|z - z(0)|`` [m] (zero for a held altitude).
    """

    manoeuvre: Manoeuvre
    time: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    altitude_drift: float

    @property
    def initial_acceleration(self) -> float:
        return float(self.acceleration[0])

    @property
    def terminal_velocity(self) -> float:
        return float(self.velocity[-1])

    @property
    def final_acceleration(self) -> float:
        return float(self.acceleration[-1])


def limit_manoeuvres(
    hover: Hover, settle: float = 5.0, samples: int = 301
) -> dict[str, ManoeuvreResult]:
    """Run :data:`MANOEUVRES` on the saturated closed loop from hover.

    Parameters
    ----------
    hover : Hover
    settle : float, optional
        Each run lasts ``settle`` time constants v_t / a_0 of the drag-limited
        approach to the terminal speed (``v = v_t tanh(a_0 t / v_t)``), so the
        final speed is within ``1 - tanh(settle)`` of terminal.
    samples : int, optional
        Samples per run.

    Returns
    -------
    dict
        Manoeuvre name -> :class:`ManoeuvreResult`.
    """
    veh, op = hover.vehicle, hover.operating_point
    limits = accel_limits(hover.params)
    vt = fb.terminal_velocities(hover.params)
    z_index = veh.output_index["z"]
    out = {}
    for man in MANOEUVRES:
        a0, v_t = abs(limits[man.limit]), vt[man.terminal]
        t_end = min(settle * v_t / a0, 60.0) if math.isfinite(v_t) else 20.0
        time = np.linspace(0.0, t_end, samples)
        x0 = np.array(op.states, dtype=float)
        if man.tilt is not None:
            state, limit_field, sign = man.tilt
            x0[veh.state_index[hover.state(state)]] = sign * getattr(hover.params, limit_field)
        u = np.array(op.inputs, dtype=float)
        u[veh.input_index[man.setpoint]] += man.sign * FAR
        inputs = np.repeat(u[:, None], time.size, axis=1)
        sim = ct.input_output_response(
            veh, time, inputs, x0, solve_ivp_kwargs=SOLVER, return_states=True
        )
        k = veh.output_index[man.velocity]
        k_state = veh.state_index[hover.state(man.velocity)]
        accel = np.array(
            [veh.dynamics(t, x, u)[k_state] for t, x in zip(time, sim.states.T, strict=True)]
        )
        drift = float(np.max(np.abs(sim.outputs[z_index] - sim.outputs[z_index][0])))
        out[man.name] = ManoeuvreResult(man, time, sim.outputs[k], accel, drift)
    return out


def accel_limits(params: fb.QuadrotorParams, velocity=(0.0, 0.0, 0.0)) -> dict[str, float]:
    """(3.61)-(3.66) at one velocity, as ``x_pos ... z_neg`` [m/s^2], signed."""
    a_pos, a_neg = fb.acceleration_limits(params, velocity)
    return {
        f"{axis}_{side}": float(a[i])
        for i, axis in enumerate("xyz")
        for side, a in (("pos", a_pos), ("neg", a_neg))
    }


# --------------------------------------------------------------------------- summary


def _pole_list(poles) -> list[list[float]]:
    return [[float(p.real), float(p.imag)] for p in poles]


def _info(info: dict[str, float]) -> dict[str, float]:
    return {
        "rise_time": info["RiseTime"],
        "settling_time": info["SettlingTime"],
        "overshoot": info["Overshoot"],
        "peak": info["Peak"],
        "peak_time": info["PeakTime"],
    }


@dataclass
class HoverStudy:
    """Everything the hover study computes (the summary and the figures use it)."""

    hover: Hover
    loops: dict[str, LoopAnalysis]
    steps: dict[str, StepComparison]
    manoeuvres: dict[str, ManoeuvreResult]


def hover_study(
    params: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    step: float = 1.0,
    altitude: float = 0.0,
) -> HoverStudy:
    """Compute the whole hover study (no files written)."""
    if not (math.isfinite(step) and step != 0):
        raise InputError(f"step = {step!r}: must be a finite, nonzero distance in m")
    hover = hover_equilibrium(params, gains, altitude)
    return HoverStudy(
        hover, loop_analysis(hover), step_responses(hover, step), limit_manoeuvres(hover)
    )


def hover_summary(
    params: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    step: float = 1.0,
    *,
    study: HoverStudy | None = None,
) -> dict:
    """The JSON-ready summary of the hover study.

    Parameters
    ----------
    params, gains : optional
        Table 5.2 by default; ignored when ``study`` is given.
    step : float, optional
        Step size of Figures 5.1-5.3 [m].
    study : HoverStudy, optional
        A study already computed by :func:`hover_study`.

    Returns
    -------
    dict
        ``poles`` (loop -> list of [re, im]), ``loops`` (loop -> states,
        poles, zeta, wn, characteristic polynomial, coupling),
        ``step_info`` (axis -> ``linear``/``nonlinear`` -> rise_time [s],
        settling_time [s, 2 %], overshoot [%], peak, peak_time),
        ``accel_limits`` (``x_pos`` ... ``z_neg`` at zero velocity, signed,
        m/s^2), ``terminal_velocity`` (``x``, ``y``, ``z_up``, ``z_down``,
        analytic, m/s), ``measured`` (per manoeuvre: initial acceleration,
        terminal velocity), ``table_5_1`` (thesis vs analytic vs measured
        magnitudes), plus the operating point, parameters and conventions.
        Plain Python types only.
    """
    study = study or hover_study(params, gains, step)
    hover = study.hover
    p = hover.params
    limits = accel_limits(p)
    terminal = fb.terminal_velocities(p)
    measured = {
        name: {
            "description": r.manoeuvre.description,
            "limit": r.manoeuvre.limit,
            "initial_acceleration": r.initial_acceleration,
            "terminal_velocity": r.terminal_velocity,
            "final_acceleration": r.final_acceleration,
            "duration": float(r.time[-1]),
            "altitude_drift": r.altitude_drift,
        }
        for name, r in study.manoeuvres.items()
    }
    by_limit = {r.manoeuvre.limit: r for r in study.manoeuvres.values()}
    table = {}
    for row, thesis in TABLE_5_1.items():
        key = {"x": "x_pos", "y": "y_pos"}.get(row, row)
        table[row] = {
            "thesis": thesis,
            "analytic": abs(limits[key]),
            "measured": abs(by_limit[key].initial_acceleration) if key in by_limit else None,
        }
    first = next(iter(study.steps.values()), None)
    summary = {
        "study": "hover",
        "thesis": "Section 5.1: Figures 5.1-5.3, Tables 5.1-5.2; Sections 3.4-3.5",
        "conventions": conventions_summary(
            ("E1", "E2", "E3", "E9", "C2", "C3", "C6"),
            C3=summary_entry(
                "C3",
                thrust_range_N=[0.0, p.ft_max],
                theta_max_rad=p.theta_max,
                phi_max_rad=p.phi_max,
            ),  # fmt: skip
            # Table 5.1 at zero velocity; accel_limits.png shows the limits against velocity
            C6=summary_entry("C6", "zero"),
        ),
        "params": asdict(p),
        "gains": asdict(hover.gains),
        "operating_point": {
            "states": dict(
                zip(hover.vehicle.state_labels, hover.operating_point.states, strict=True)
            ),
            "inputs": dict(
                zip(hover.vehicle.input_labels, hover.operating_point.inputs, strict=True)
            ),
            "max_abs_derivative": hover.residual,
        },
        "poles": {name: _pole_list(loop.poles) for name, loop in study.loops.items()},
        "loops": {
            name: {
                "states": list(loop.states),
                "poles": _pole_list(loop.poles),
                "zeta": loop.zeta,
                "wn": loop.wn,
                "characteristic_polynomial": loop.characteristic_polynomial,
                "coupling": loop.coupling,
                "decoupled": loop.decoupled,
            }
            for name, loop in study.loops.items()
        },
        "all_poles": _pole_list(
            sorted(hover.linearization.poles(), key=lambda z: (-z.real, z.imag))
        ),
        "step": first.step if first else step,
        "step_info": {
            name: {
                "linear": _info(s.linear_info),
                "nonlinear": _info(s.nonlinear_info),
                "settled": s.settled,
                "duration": float(s.time[-1]),
                "max_abs_detail": {
                    "signal": s.axis.detail,
                    "linear": float(np.max(np.abs(s.linear[s.axis.detail]))),
                    "nonlinear": float(np.max(np.abs(s.nonlinear[s.axis.detail]))),
                },
            }
            for name, s in study.steps.items()
        },
        "accel_limits": limits,
        "terminal_velocity": terminal,
        "measured": measured,
        "table_5_1": table,
        "units": {
            "poles": "rad/s",
            "wn": "rad/s",
            "rise_time": "s (10 %-90 %)",
            "settling_time": "s (2 %)",
            "overshoot": "% of the step",
            "accel_limits": "m/s^2",
            "terminal_velocity": "m/s",
        },
    }
    return jsonable(summary)


def _fmt_pole(re: float, im: float) -> str:
    if abs(im) < 1e-9:
        return f"{re:9.3f}"
    return f"{re:9.3f} ± {abs(im):6.3f}j"


def format_summary(summary: dict) -> str:
    """The summary as the short table the command line prints."""
    lines = [f"Hover study (thesis Section 5.1), step {summary['step']:g} m", ""]
    lines.append(f"{'loop':9s} {'pole [rad/s]':22s} {'zeta':>6s} {'wn [rad/s]':>11s}")
    for name, loop in summary["loops"].items():
        seen = set()
        for (re, im), zeta, wn in zip(loop["poles"], loop["zeta"], loop["wn"], strict=True):
            key = (round(re, 9), round(abs(im), 9))
            if abs(im) > 1e-9 and key in seen:
                continue  # print a complex pair once
            seen.add(key)
            lines.append(f"{name:9s} {_fmt_pole(re, im):22s} {zeta:6.3f} {wn:11.3f}")
            name = ""
    decoupled = all(loop["decoupled"] for loop in summary["loops"].values())
    lines.append(f"loops decoupled at hover: {'yes' if decoupled else 'NO'}")
    lines.append("")
    lines.append(
        f"{'step':9s} {'rise [s]':>17s} {'settle 2% [s]':>17s} {'overshoot [%]':>17s}"
        "   (linear / nonlinear)"
    )
    for name, info in summary["step_info"].items():
        cells = []
        for key in ("rise_time", "settling_time", "overshoot"):
            lin, nl = info["linear"][key], info["nonlinear"][key]
            cells.append(f"{_num(lin):>8s} /{_num(nl):>7s}")
        lines.append(f"{name:9s} " + " ".join(f"{c:>17s}" for c in cells))
    lines.append("")
    lines.append(
        f"{'Table 5.1 [m/s^2]':18s} {'thesis':>7s} {'(3.61)-(3.66)':>14s} {'measured':>9s}"
    )
    for row, cells in summary["table_5_1"].items():
        lines.append(
            f"{row:18s} {cells['thesis']:7.2f} {cells['analytic']:14.4f} "
            f"{_num(cells['measured'], 4):>9s}"
        )
    lines.append("")
    lines.append(f"{'terminal velocity [m/s]':24s} {'analytic':>9s} {'measured':>9s}")
    by_terminal = {m.terminal: m.name for m in MANOEUVRES}
    for key, value in summary["terminal_velocity"].items():
        man = summary["measured"].get(by_terminal.get(key, ""), {})
        meas = man.get("terminal_velocity")
        lines.append(f"{key:24s} {value:9.4f} {_num(None if meas is None else abs(meas), 4):>9s}")
    return "\n".join(lines)


def _num(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


# --------------------------------------------------------------------------- figures


def _step_figure(comparison: StepComparison, params: fb.QuadrotorParams) -> Figure:
    axis, t = comparison.axis, comparison.time
    lin, nl = comparison.linear, comparison.nonlinear
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    start = nl[axis.output][0]
    top.plot(t, np.where(t > 0, start + comparison.step, start), "k:", lw=1, label="setpoint")
    top.plot(t, lin[axis.output], lw=1.8, label="linearized at hover")
    top.plot(t, nl[axis.output], "--", lw=1.8, label="nonlinear, saturated")
    top.set_ylabel(f"{axis.output} [m]")
    top.legend(loc="lower right")
    top.grid(alpha=0.3)
    top.set_title(f"{axis.name} response to a {comparison.step:g} m step in {axis.setpoint}")

    bottom.plot(t, lin[axis.detail], lw=1.5, label="linearized at hover")
    bottom.plot(t, nl[axis.detail], "--", lw=1.5, label="nonlinear, saturated")
    if axis.detail in ("theta", "phi"):
        bound = getattr(params, f"{axis.detail}_max")
        for sgn in (1, -1):
            bottom.axhline(sgn * bound, color="r", lw=1, ls=":")
        bottom.plot([], [], "r:", label=f"command limit ±{bound:g} rad")
        peak = float(np.max(np.abs(lin[axis.detail])))
        if peak > 4 * bound:
            bottom.set_ylim(-4 * bound, 4 * bound)
            bottom.text(
                0.98,
                0.04,
                f"linearized peak |{axis.detail}| = {peak:.2f} rad (off scale)",
                transform=bottom.transAxes,
                ha="right",
                va="bottom",
                fontsize=9,
            )
    else:  # altitude: the thrust clip caps the slope of zdot at z_pos (climb) or z_neg
        key = "z_pos" if comparison.step > 0 else "z_neg"
        accel = accel_limits(params)[key]
        vmax = 1.1 * float(np.max(np.abs(lin[axis.detail])))
        ramp = accel * t
        shown = np.abs(ramp) < vmax
        bottom.plot(
            t[shown],
            ramp[shown],
            "r:",
            lw=1,
            label=f"zdot = {accel:.2f} m/s^2 * t (thrust clip, Table 5.1 {key})",
        )
    bottom.set_ylabel(axis.detail_label)
    bottom.set_xlabel("time t [s]")
    bottom.legend(loc="best", fontsize=9)
    bottom.grid(alpha=0.3)
    fig.suptitle(f"Figure {axis.figure}: step response, {axis.name} (thesis Section 5.1)")
    return fig


def _limits_figure(params: fb.QuadrotorParams, manoeuvres: dict[str, ManoeuvreResult]) -> Figure:
    vt = fb.terminal_velocities(params)
    fig = Figure(figsize=(13, 4.6), layout="constrained")
    panels = fig.subplots(1, 3)
    spans = {"x": 1.4 * vt["x"], "y": 1.4 * vt["y"], "z": 1.2 * vt["z_down"]}
    for i, (ax, axis) in enumerate(zip(panels, "xyz", strict=True)):
        span = spans[axis] if math.isfinite(spans[axis]) else 5.0
        v = np.linspace(-span, span, 401)
        a_pos, a_neg = fb.acceleration_limits(params, np.vstack([v, v, v]))
        ax.fill_between(
            v, a_neg[i], a_pos[i], color="C0", alpha=0.15, label="feasible (3.65)-(3.66)"
        )
        ax.plot(v, a_pos[i], "C0", lw=1.8, label="a_quadpos")
        ax.plot(v, a_neg[i], "C1", lw=1.8, label="a_quadneg")
        for k, r in enumerate(manoeuvres.values()):
            if r.manoeuvre.velocity != f"{axis}dot":
                continue
            ax.plot(
                r.velocity,
                r.acceleration,
                "o",
                ms=3,
                mfc="none",
                color=f"C{2 + k}",
                label=f"measured: {r.manoeuvre.name.replace('_', ' ')}",
            )
        keys = {"x": ("x", "x"), "y": ("y", "y"), "z": ("z_up", "z_down")}[axis]
        for sgn, key in zip((1, -1), keys, strict=True):
            if math.isfinite(vt[key]):
                ax.axvline(sgn * vt[key], color="grey", ls=":", lw=1)
                ax.annotate(
                    f"{sgn * vt[key]:+.2f} m/s",
                    (sgn * vt[key], 0),
                    textcoords="offset points",
                    xytext=(3, 4),
                    fontsize=8,
                    color="grey",
                )
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel(f"velocity {axis}dot [m/s]")
        ax.set_ylabel(f"acceleration {axis}ddot [m/s^2]")
        ax.set_title(f"{axis} axis")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    fig.suptitle(
        "Acceleration limits (3.61)-(3.66) vs velocity (Table 5.1 at zero velocity)\n"
        "with the acceleration measured in saturated closed-loop runs; dotted: terminal velocities"
    )
    return fig


# --------------------------------------------------------------------------- run


def run(
    out_dir: str | os.PathLike,
    step: float = 1.0,
    params: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    quiet: bool = False,
    slides: bool = False,
) -> dict:
    """Run the hover study and write its products into ``out_dir``.

    Writes ``fig5_01.png``, ``fig5_02.png``, ``fig5_03.png`` (Figures
    5.1-5.3), ``accel_limits.png`` and ``summary.json`` atomically (see
    :func:`analysis.atomic_output_dir`), and prints :func:`format_summary`.

    Parameters
    ----------
    out_dir : path
        Output folder; created if missing, other files in it are kept.
    step : float, optional
        Step size of Figures 5.1-5.3 [m].
    params, gains : optional
        Table 5.2 by default.
    quiet : bool, optional
        Do not print the table.
    slides : bool, optional
        Figures for slides: 16:9 at 200 dpi, in ``fb.slide_style`` type.

    Returns
    -------
    dict
        The summary (as written to ``summary.json``).
    """
    if not (math.isfinite(step) and step != 0):
        raise InputError(f"step = {step!r}: must be a finite, nonzero distance in m")
    with atomic_output_dir(out_dir) as tmp:
        study = hover_study(params, gains, step)
        summary = hover_summary(study=study)
        p = study.hover.params
        with fb.slide_style() if slides else contextlib.nullcontext():
            for comparison in study.steps.values():
                save_figure(_step_figure(comparison, p), tmp / comparison.axis.filename,
                            dpi=120, slide=slides)  # fmt: skip
            save_figure(_limits_figure(p, study.manoeuvres), tmp / "accel_limits.png",
                        dpi=120, slide=slides)  # fmt: skip
        write_json(tmp / "summary.json", summary)
    if not quiet:
        print(format_summary(summary))
        print(f"\nwrote {', '.join(PRODUCTS)} to {Path(out_dir)}")
    return summary


PRODUCTS = tuple(a.filename for a in STEP_AXES) + ("accel_limits.png", "summary.json")
"""Files :func:`run` writes."""

MAX_STEP = 100.0
"""Largest step the command line accepts [m] (the run time grows with it)."""


def _step_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value == 0 or abs(value) > MAX_STEP:
        raise argparse.ArgumentTypeError(
            f"{text!r}: the step must be a nonzero distance of at most {MAX_STEP:g} m"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``formation-blocks hover``."""
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--step",
        type=_step_arg,
        default=1.0,
        metavar="M",
        help="step size of Figures 5.1-5.3 in m (default 1)",
    )
    parser.add_argument("--quiet", action="store_true", help="do not print the table")


def main(args: argparse.Namespace) -> int:
    """``formation-blocks hover``: run the study with parsed options."""
    run(args.out, step=args.step, quiet=args.quiet)
    return 0
