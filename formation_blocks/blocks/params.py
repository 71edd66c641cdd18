"""Physical constants and controller gains, one field per constant.

Every default below is the thesis value, with its unit and its source. The
dataclasses are frozen: to change a value make a new one with
:func:`dataclasses.replace` and build the block from it, or, without
rebuilding anything, pass the new value by its field name as a python-control
parameter: every block built from these classes has ``sys.params`` holding
the fields it uses (``quadrotor().params['m']``), and
``fb.simulate(sys, T, params={'k1z': 50.0})`` or
``ct.input_output_response(sys, T, params=...)`` use it at call time
(docs/params.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from formation_blocks.core.params import (
    _RULES,
    ParameterError,
    _check_rules,
    _each,
    _Rule,
    check_param_values,
    check_params,
    param_values,
)

__all__ = [
    "ParameterError",
    "QuadrotorParams",
    "VehicleGains",
    "ReferenceControllerParams",
    "check_params",
    "check_param_values",
    "param_values",
]


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical constants of one quadrotor (Parrot AR.Drone 2.0, Table 5.2).

    Raises
    ------
    ValueError
        If a constant is not finite, a mass, drag or thrust is not positive,
        a tilt limit is not in (0, pi/2), or ``ft_max`` cannot hold the
        vehicle in hover (``ft_max <= m * g``).
    """

    m: float = 0.45
    """Mass [kg] (Table 5.2)."""
    g: float = 9.81
    """Gravitational acceleration [m/s^2] (Table 5.2; unit per ERRATA E9)."""
    k_aer_x: float = 0.1
    """Quadratic drag constant along x [kg/m] (3.12), Table 5.2."""
    k_aer_y: float = 0.1
    """Quadratic drag constant along y [kg/m] (3.12), Table 5.2."""
    k_aer_z: float = 0.2
    """Quadratic drag constant along z [kg/m] (3.12), Table 5.2."""
    theta_max: float = 0.05
    """Pitch limit, theta_max = -theta_min [rad] (Table 5.2)."""
    phi_max: float = 0.05
    """Roll limit, phi_max = -phi_min [rad] (Table 5.2)."""
    ft_max: float = 5.2245
    """Largest total thrust f_t,max [N] (Table 5.2); f_t,min = 0 (Section 3.5)."""

    def __post_init__(self) -> None:
        _check_rules(self)

    @property
    def hover_thrust(self) -> float:
        """Thrust that holds the vehicle level in hover, m g [N]."""
        return self.m * self.g


_RULES[QuadrotorParams] = (
    _each(("m", "g", "ft_max"), lambda v: v > 0, "must be positive")
    + _each(
        ("k_aer_x", "k_aer_y", "k_aer_z"), lambda v: v >= 0, "drag constants cannot be negative"
    )
    + _each(
        ("theta_max", "phi_max"),
        lambda v: 0 < v < math.pi / 2,
        "a tilt limit must lie strictly between 0 and pi/2 rad",
    )
    + (
        _Rule(
            ("m", "g", "ft_max"),
            lambda m, g, ft: ft > m * g,
            lambda m, g, ft: (
                f"must exceed the hover thrust m*g = {m * g:.4g} N, or the vehicle cannot climb"
            ),
        ),
    )
)


@dataclass(frozen=True)
class VehicleGains:
    """Gains of the cascaded PD controllers (Table 5.2).

    ``k1*`` multiply the error and must be positive; ``k2*`` multiply the
    velocity and must not be negative.
    """

    k1z: float = 100.0
    """Altitude stiffness [N/m] (3.36): u~1 = k1z e_z - k2z zdot is a force, m zddot = u~1 (3.39)."""
    k2z: float = 20.0
    """Altitude damping [N s/m] (3.36)."""
    k1psi: float = 100.0
    """Yaw stiffness [1/s^2] (3.40)."""
    k2psi: float = 15.0
    """Yaw damping [1/s] (3.40)."""
    k1theta: float = 100.0
    """Pitch stiffness [1/s^2] (3.50)."""
    k2theta: float = 15.0
    """Pitch damping [1/s] (3.50)."""
    k1phi: float = 100.0
    """Roll stiffness [1/s^2] (3.59, ERRATA E2)."""
    k2phi: float = 15.0
    """Roll damping [1/s] (3.59)."""
    k1x: float = 1.2
    """x position gain [rad/m] (3.51)."""
    k2x: float = 1.0
    """x velocity gain [rad s/m] (3.51)."""
    k1y: float = 1.2
    """y position gain [rad/m] (3.60, ERRATA E3)."""
    k2y: float = 1.0
    """y velocity gain [rad s/m] (3.60, ERRATA E3)."""

    def __post_init__(self) -> None:
        _check_rules(self)


_GAINS = [f.name for f in fields(VehicleGains)]
_RULES[VehicleGains] = _each(
    [k for k in _GAINS if k.startswith("k1")], lambda v: v > 0, "must be positive"
) + _each([k for k in _GAINS if not k.startswith("k1")], lambda v: v >= 0,
          "gains cannot be negative")  # fmt: skip


@dataclass(frozen=True)
class ReferenceControllerParams:
    """Reference controller gains and QP weights (Table 5.3)."""

    kp: float = 100.0
    """Position gain k_p^r [1/s^2] (4.16, ERRATA E5)."""
    kd: float = 15.0
    """Velocity gain k_d^r [1/s] (4.16)."""
    h1: float = 1.0
    """QP weight on the x_c correction (4.19)."""
    h2: float = 1.0
    """QP weight on the y_c correction (4.19)."""
    h3: float = 1.0
    """QP weight on the z_c correction (4.19)."""
    h4: float = 1.0
    """QP weight on the alpha correction (4.19)."""
    h5: float = 1.0
    """QP weight on the beta correction (4.19)."""
    h6: float = 1.0
    """QP weight on the gamma correction (4.19)."""
    slack_weight: float = 1.0e4
    """Weight of the L1 penalty on limit violations when the QP is infeasible."""

    def __post_init__(self) -> None:
        _check_rules(self)

    @property
    def weights(self) -> tuple[float, ...]:
        """Diagonal of H_a, (h1, ..., h6)."""
        return (self.h1, self.h2, self.h3, self.h4, self.h5, self.h6)


_RULES[ReferenceControllerParams] = _each(
    [f.name for f in fields(ReferenceControllerParams)], lambda v: v > 0, "must be positive"
)
