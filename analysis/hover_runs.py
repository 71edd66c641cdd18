"""Hover study, the simulations: thesis Section 5.1, steps 3 and 4.

3. **Step responses** of Figures 5.1-5.3 (altitude, x, y): the linearization
   (``ct.step_response``, ``ct.step_info``) beside the saturated nonlinear
   model (``ct.input_output_response``). A 1 m step saturates the thrust
   (altitude) and the tilt (x, y): the nonlinear responses differ, and that
   is reported, not tuned away.
4. **Acceleration limits** measured from four simulations of the saturated
   closed loop with a far-away setpoint: full-thrust climb, free fall (thrust
   clipped at 0), full-tilt translation in x and in y (tilt starting at, and
   held at, its limit; the altitude loop holds z).

Every run starts from a :class:`~.hover_loops.Hover`; :mod:`.hover` re-exports
every name here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control as ct
import numpy as np

import formation_blocks as fb

from . import InputError
from .hover_loops import Hover, accel_limits

__all__ = [
    "FAR",
    "MANOEUVRES",
    "MAX_STEP_DURATION",
    "SOLVER",
    "STEP_AXES",
    "Manoeuvre",
    "ManoeuvreResult",
    "StepAxis",
    "StepComparison",
    "limit_manoeuvres",
    "step_responses",
]

FAR = 1.0e3
"""Distance of the setpoint in the limit manoeuvres [m]: far enough that the
clipped command stays at its limit for the whole run."""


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
