"""Hover study, the linear part: thesis Section 5.1, steps 1 and 2.

1. **Hover equilibrium** of :func:`formation_blocks.closed_loop_vehicle`, found by
   ``ct.find_operating_point`` (not assumed), and its **exact linearization**
   (:func:`formation_blocks.core.linearization.linearize`, CasADi AD).
2. **Loop poles**: the diagonal block of ``A`` on the states of each loop of
   Figure 3.4 -- altitude (z, zdot), yaw (psi, psidot), x (x, xdot, theta,
   thetadot), y (y, ydot, phi, phidot) -- with damping ratio and natural
   frequency per pole, and a check that the loops decouple at hover.

Also the analytic acceleration limits (3.61)-(3.66) of Table 5.1
(:func:`accel_limits`). The simulations are :mod:`.hover_runs`; the study, its
summary, figures and command line :mod:`.hover`, which re-exports every name here.
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

import formation_blocks as fb
from formation_blocks.core.linearization import linearize, loop_coupling, loop_poles
from formation_blocks.core.renames import renamed_keywords

__all__ = [
    "LOOPS",
    "TABLE_5_1",
    "Hover",
    "LoopAnalysis",
    "accel_limits",
    "hover_equilibrium",
    "loop_analysis",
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


@renamed_keywords(params="vehicle")
def hover_equilibrium(
    vehicle: fb.QuadrotorParams | None = None,
    gains: fb.VehicleGains | None = None,
    altitude: float = 0.0,
) -> Hover:
    """Hover equilibrium of the closed-loop vehicle and its exact linearization.

    Parameters
    ----------
    vehicle, gains : optional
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
    vehicle, gains = vehicle or fb.QuadrotorParams(), gains or fb.VehicleGains()
    veh = fb.closed_loop_vehicle(vehicle, gains)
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
    return Hover(veh, vehicle, gains, op, linearize(veh, op), residual)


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


# --------------------------------------------------------------------------- limits


@renamed_keywords(params="vehicle")
def accel_limits(vehicle: fb.QuadrotorParams, velocity=(0.0, 0.0, 0.0)) -> dict[str, float]:
    """(3.61)-(3.66) at one velocity, as ``x_pos ... z_neg`` [m/s^2], signed."""
    a_pos, a_neg = fb.acceleration_limits(vehicle, velocity)
    return {
        f"{axis}_{side}": float(a[i])
        for i, axis in enumerate("xyz")
        for side, a in (("pos", a_pos), ("neg", a_neg))
    }
