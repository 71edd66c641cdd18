"""formation-blocks: consensus-based formation control of quadrotors as python-control blocks.

The public API is re-exported here; the implementation modules are listed in
``docs/`` and each one's docstring says what belongs in it.
"""

from formation_blocks import (
    _compat,
    _quiet_start,  # noqa: F401  first: Ctrl-C while the command imports is quiet
)
from formation_blocks._version import __version__
from formation_blocks.blocks.consensus import (
    NetworkedLinks,
    ideal_links,
    ideal_max_distance,
    link,
    max_distance_consensus,
    reference_consensus,
    true_max_distance,
)
from formation_blocks.blocks.control import (
    VEHICLE_SIGNALS,
    altitude_yaw_controller,
    attitude_controller,
    closed_loop_vehicle,
    position_controller,
)
from formation_blocks.blocks.disturbances.wind import WindSettings, wind_disturbance
from formation_blocks.blocks.governors import GovernorSettings
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.blocks.ground_robot import (
    GroundRobotParams,
    ground_robot,
    ground_robot_controller,
    ground_robot_vehicle,
)
from formation_blocks.blocks.params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from formation_blocks.blocks.reference import (
    acceleration_constraint_function,
    reference_controller,
    required_acceleration,
    solve_correction,
)
from formation_blocks.blocks.shapes import as_shape, circle, grid, line
from formation_blocks.blocks.trajectory import (
    THESIS_TRAJECTORY,
    TRAJECTORY_PRESETS,
    FunctionTrajectory,
    PiecewiseConstantTrajectory,
    reference_trajectory,
)
from formation_blocks.blocks.vehicle import (
    QUADROTOR_INPUTS,
    QUADROTOR_STATES,
    VEHICLE_DISTURBANCES,
    acceleration_limits,
    quadrotor,
    terminal_velocities,
)
from formation_blocks.core.block import casadi_nlsys, make_function
from formation_blocks.core.diagram import Diagram
from formation_blocks.core.linearization import (
    OperatingPointWarning,
    loop_coupling,
    loop_poles,
    operating_point,
)
from formation_blocks.core.rotations import rotation_matrix
from formation_blocks.engine.model import (
    CompiledModel,
    RunStatus,
    SimulationError,
    compile_model,
    linearize,
    simulate,
)
from formation_blocks.formation import (
    formation_diagram,
    formation_initial_state,
    formation_signals,
    formation_system,
)
from formation_blocks.metrics import (
    consensus_performance,
    formation_performance,
    limit_violation,
    run_metrics,
    signal,
    vehicle_limit_violation,
)
from formation_blocks.network.faults import (
    LinkAddition,
    LinkFault,
    RandomLinkFailures,
    VehicleFault,
)
from formation_blocks.network.model import GilbertElliott, LinkSettings, NetworkModel
from formation_blocks.run import FormationRun, run_formation
from formation_blocks.sweeps.runner import SweepError, load_sweep, sweep
from formation_blocks.viz.animation import animate_formation, to_html
from formation_blocks.viz.diagram_view import block_diagram
from formation_blocks.viz.style import slide_style, use_slide_style

_compat.install()  # the flat layout's module paths still import


def __getattr__(name: str):
    """``fb.shapes`` and the other modules of the flat layout, as attributes (deprecated)."""
    return _compat.moved_module(__name__, name)


__all__ = [
    "__version__",
    "CommunicationGraph",
    "CompiledModel",
    "Diagram",
    "FormationRun",
    "FunctionTrajectory",
    "GilbertElliott",
    "LinkAddition",
    "LinkFault",
    "LinkSettings",
    "NetworkModel",
    "NetworkedLinks",
    "PiecewiseConstantTrajectory",
    "QuadrotorParams",
    "ReferenceControllerParams",
    "RandomLinkFailures",
    "RunStatus",
    "SimulationError",
    "SweepError",
    "THESIS_TRAJECTORY",
    "THESIS_TREE",
    "TRAJECTORY_PRESETS",
    "VehicleFault",
    "VehicleGains",
    "acceleration_limits",
    "altitude_yaw_controller",
    "animate_formation",
    "block_diagram",
    "as_shape",
    "attitude_controller",
    "circle",
    "closed_loop_vehicle",
    "casadi_nlsys",
    "compile_model",
    "consensus_performance",
    "formation_diagram",
    "formation_initial_state",
    "formation_signals",
    "formation_performance",
    "formation_system",
    "grid",
    "make_function",
    "ideal_links",
    "ideal_max_distance",
    "limit_violation",
    "line",
    "link",
    "linearize",
    "load_sweep",
    "max_distance_consensus",
    "position_controller",
    "quadrotor",
    "reference_consensus",
    "reference_controller",
    "reference_trajectory",
    "required_acceleration",
    "run_formation",
    "run_metrics",
    "signal",
    "simulate",
    "solve_correction",
    "sweep",
    "terminal_velocities",
    "to_html",
    "true_max_distance",
]

# Helpers the teaching notebooks use: public and documented (docs/api.md, "Helpers").
__all__ += [
    "QUADROTOR_INPUTS",
    "QUADROTOR_STATES",
    "acceleration_constraint_function",
    "loop_coupling",
    "loop_poles",
    "operating_point",
    "OperatingPointWarning",
    "VEHICLE_SIGNALS",
    "rotation_matrix",
]
# Disturbances of the vehicles (docs/api.md, "Disturbances"; docs/add_a_block.md).
__all__ += ["VEHICLE_DISTURBANCES", "WindSettings", "wind_disturbance"]
# Figures for slides and print (docs/api.md, "Drawing and animation").
__all__ += ["slide_style", "use_slide_style"]
# Reference governors and the check of every vehicle's limits (notebook 7; docs/governors.md).
__all__ += ["GovernorSettings", "vehicle_limit_violation"]
# A second vehicle type, mixed with quadrotors in a formation (docs/heterogeneous.md).
__all__ += ["GroundRobotParams", "ground_robot", "ground_robot_controller", "ground_robot_vehicle"]
