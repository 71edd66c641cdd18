"""formation-blocks: consensus-based formation control of quadrotors as python-control blocks."""

from .params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from .quadrotor import acceleration_limits, quadrotor, terminal_velocities
from .vehicle_control import (
    altitude_yaw_controller,
    attitude_controller,
    closed_loop_vehicle,
    position_controller,
)

__version__ = "0.1.0"
