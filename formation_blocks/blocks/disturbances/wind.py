"""Wind on each vehicle: a constant wind plus seeded gusts, as a python-control block.

Block ``wind`` (one per vehicle, ``wind1`` ... ``windn`` in the formation)
    states   none
    inputs   none (a function of time)
    outputs  wind[0] wind[1] wind[2]: the air's velocity in the world frame [m/s]

The quadrotor feels it through its drag: with the disturbance ``wind`` declared
(:data:`formation_blocks.blocks.vehicle.VEHICLE_DISTURBANCES`), (3.11) acts on the
air-relative velocity, f_aer = K_aer [(v - w)|v - w|], so a hovering vehicle in a
constant wind w tilts into it until its thrust balances the drag,
tan(theta) = -k_aer,x w|w| / (m g).

The gusts are a sum of sines with a Dryden-like first-order spectrum (the
longitudinal Dryden form with the scale length over the airspeed replaced by a
correlation time T),

    S(omega) = sigma^2 (2 T / pi) / (1 + (T omega)^2),

sampled at ``components`` log-spaced frequencies from 0.01/T to 50/T, each sine
carrying its band's integral of S (amplitudes scaled so that the gusts' variance
sum_k a_k^2 / 2 is exactly sigma^2; the autocorrelation then follows
sigma^2 exp(-|tau|/T) within 0.01 sigma^2 up to tau = 2T), and random phases drawn from
``numpy.random.default_rng((seed, vehicle))``: each vehicle has its own
realisation, the same on every run. A sum of sines is a smooth function of time,
so the block is CasADi-backed and compiled like the reference trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.disturbances.registry import DisturbanceKind, register_disturbance
from formation_blocks.core.block import casadi_nlsys, make_function

__all__ = ["WindSettings", "wind_disturbance", "WIND_OUTPUTS"]

WIND_OUTPUTS = ("wind[0]", "wind[1]", "wind[2]")
"""The wind block's outputs: the disturbance inputs ``wind`` of the quadrotor."""


MAX_COMPONENTS = 1000
"""Most sines per axis in the gusts (48 by default): each is a term of every vehicle's model."""


@dataclass(frozen=True)
class WindSettings:
    """Constant wind plus gusts (scenario table ``[wind]``).

    Parameters
    ----------
    mean : tuple of 3 float
        Constant wind velocity in the world frame [m/s].
    gust_rms : float
        RMS of the gusts on each axis [m/s]; 0 for a constant wind.
    gust_time : float
        Correlation time T of the gust spectrum [s] (larger: slower gusts).
    seed : int
        Seed of the gusts' phases; vehicle i draws from ``(seed, i)``.
    components : int
        Number of sines per axis.
    """

    mean: tuple = field(
        default=(0.0, 0.0, 0.0),
        metadata={"doc": "Constant wind velocity in the world frame.", "unit": "m/s"},
    )
    gust_rms: float = field(
        default=0.0,
        metadata={
            "doc": "RMS of the gusts on each axis; 0: constant wind only.",
            "unit": "m/s",
            "ge": 0,
        },
    )
    gust_time: float = field(
        default=2.0,
        metadata={
            "doc": "Correlation time T of the Dryden-like gust spectrum.",
            "unit": "s",
            "gt": 0,
        },
    )
    seed: int = field(
        default=0,
        metadata={
            "doc": "Seed of the gusts; vehicle i has its own realisation (seed, i).",
            "ge": 0,
        },
    )
    components: int = field(
        default=48,
        metadata={"doc": "Sines per axis in the gusts.", "ge": 1, "le": MAX_COMPONENTS},
    )
    # fmt: skip

    def __post_init__(self) -> None:
        try:
            mean = tuple(float(v) for v in self.mean)
        except (TypeError, ValueError):
            raise ValueError(
                f"WindSettings.mean = {self.mean!r}: must be 3 numbers [m/s]"
            ) from None
        if len(mean) != 3 or not np.all(np.isfinite(mean)):
            raise ValueError(f"WindSettings.mean = {self.mean!r}: must be 3 finite numbers [m/s]")
        object.__setattr__(self, "mean", mean)
        for name, low, strict in (("gust_rms", 0.0, False), ("gust_time", 0.0, True)):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not np.isfinite(value)
            ):
                raise ValueError(f"WindSettings.{name} = {value!r}: must be a finite number")
            if value < low or (strict and value == low):
                raise ValueError(
                    f"WindSettings.{name} = {value!r}: must be "
                    f"{'positive' if strict else 'zero or positive'}"
                )
        for name, low in (("seed", 0), ("components", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"WindSettings.{name} = {value!r}: must be an integer >= {low}")
        if self.components > MAX_COMPONENTS:  # every sine is a term of each vehicle's model
            raise ValueError(
                f"WindSettings.components = {self.components!r}: must be at most "
                f"{MAX_COMPONENTS} sines per axis"
            )

    def gusts(self, vehicle: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sines of vehicle ``vehicle``'s gusts.

        Parameters
        ----------
        vehicle : int
            Vehicle number (its own seed ``(seed, vehicle)``).

        Returns
        -------
        omega : ndarray (components,)
            Frequencies [rad/s].
        amplitude : ndarray (components,)
            Amplitude of each sine [m/s], the same on every axis.
        phase : ndarray (3, components)
            Phase of each sine per axis [rad].
        """
        T, N = float(self.gust_time), int(self.components)
        edges = np.geomspace(0.01 / T, 50.0 / T, N + 1)
        omega = np.sqrt(edges[:-1] * edges[1:])
        # each sine carries its band's share of the spectrum, the exact integral of S over
        # the band (2/pi)(atan(T b) - atan(T a)), scaled so that the variance is rms^2
        share = np.diff(np.arctan(T * edges))
        amplitude = self.gust_rms * np.sqrt(2.0 * share / share.sum())
        phase = np.random.default_rng((int(self.seed), int(vehicle))).uniform(0, 2 * np.pi, (3, N))
        return omega, amplitude, phase

    def block(self, vehicle: int, name: str) -> ct.NonlinearIOSystem:
        """This wind as vehicle ``vehicle``'s block (what the formation calls).

        Parameters
        ----------
        vehicle : int
            Vehicle number.
        name : str
            Block name.

        Returns
        -------
        control.NonlinearIOSystem
            See :func:`wind_disturbance`.
        """
        return wind_disturbance(self, vehicle=vehicle, name=name)


@lru_cache(maxsize=8)
def _wind_function(components: int) -> ca.Function:
    """``wind(t, x, u, p)``, p = [mean(3), omega(N), amplitude(N), phase(3 N)]."""
    N = components

    def law(t, x, u, p):
        mean, omega, amplitude = p[0:3], p[3 : 3 + N], p[3 + N : 3 + 2 * N]
        out = []
        for axis in range(3):
            phase = p[3 + 2 * N + axis * N : 3 + 2 * N + (axis + 1) * N]
            out.append(mean[axis] + ca.dot(amplitude, ca.sin(omega * t + phase)))
        return out

    return make_function("wind_output", law, 0, 0, nparams=3 + 5 * N)


def wind_disturbance(
    settings: WindSettings | None = None, vehicle: int = 1, name: str = "wind"
) -> ct.NonlinearIOSystem:
    """Constant wind plus Dryden-like gusts as a block (see the module docstring).

    Parameters
    ----------
    settings : WindSettings, optional
        Mean wind and gusts; no wind by default.
    vehicle : int, optional
        Which vehicle's gust realisation (seed ``(settings.seed, vehicle)``).
    name : str, optional
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        No inputs, no states; outputs ``wind[0..2]`` [m/s], the air's velocity
        in the world frame, for the quadrotor's disturbance inputs of the same
        names.

    Examples
    --------
    >>> import formation_blocks as fb
    >>> w = fb.wind_disturbance(fb.WindSettings(mean=(2.0, 0.0, 0.0)))
    >>> [float(v) for v in w.output(3.0, [], [])]
    [2.0, 0.0, 0.0]
    """
    settings = WindSettings() if settings is None else settings
    if not isinstance(settings, WindSettings):
        raise TypeError(f"settings must be a WindSettings, got {type(settings).__name__}")
    omega, amplitude, phase = settings.gusts(vehicle)
    param = np.concatenate([settings.mean, omega, amplitude, phase.reshape(-1)])
    output = _wind_function(settings.components)
    return casadi_nlsys(None, output, inputs=(), outputs=WIND_OUTPUTS, name=name, param=param)


register_disturbance(
    DisturbanceKind(
        "wind",
        WindSettings,
        drives="wind",
        description="Wind on every vehicle (optional; without it the air is still). The drag "
        "(3.11) acts on the air-relative velocity; the block is ``fb.wind_disturbance`` (the "
        'page "Add a block to Figure 4.3").',
    )
)
