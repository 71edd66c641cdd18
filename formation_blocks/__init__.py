"""formation-blocks: consensus-based formation control of quadrotors as python-control blocks.

The public API is re-exported here; the implementation modules are listed in
``docs/`` and each one's docstring says what belongs in it.
"""

from . import _quiet_start  # noqa: F401  first: Ctrl-C while the command imports is quiet
from ._symbolic import casadi_nlsys, make_function
from .animation import animate_formation, to_html
from .consensus import (
    NetworkedLinks,
    ideal_links,
    ideal_max_distance,
    link,
    max_distance_consensus,
    reference_consensus,
    true_max_distance,
)
from .diagram import Diagram
from .diagram_view import block_diagram
from .engine import (
    CompiledModel,
    RunStatus,
    SimulationError,
    compile_model,
    linearize,
    simulate,
)
from .experiment import FormationRun, run_formation
from .faults import LinkAddition, LinkFault, RandomLinkFailures, VehicleFault
from .figure_style import slide_style, use_slide_style
from .formation import formation_diagram, formation_initial_state, formation_system
from .graph import THESIS_TREE, CommunicationGraph
from .linearization import loop_coupling, loop_poles
from .metrics import (
    consensus_performance,
    formation_performance,
    limit_violation,
    run_metrics,
    signal,
)
from .network import GilbertElliott, LinkSettings, NetworkModel
from .params import QuadrotorParams, ReferenceControllerParams, VehicleGains
from .reference_control import (
    acceleration_constraint_function,
    reference_controller,
    required_acceleration,
    solve_correction,
)
from .rotations import rotation_matrix
from .shapes import as_shape, circle, grid, line
from .sweeps import SweepError, load_sweep, sweep
from .trajectory import (
    THESIS_TRAJECTORY,
    TRAJECTORY_PRESETS,
    FunctionTrajectory,
    PiecewiseConstantTrajectory,
    reference_trajectory,
)
from .vehicle_control import (
    altitude_yaw_controller,
    attitude_controller,
    closed_loop_vehicle,
    position_controller,
)
from .vehicle_model import (
    QUADROTOR_INPUTS,
    QUADROTOR_STATES,
    VEHICLE_DISTURBANCES,
    acceleration_limits,
    quadrotor,
    terminal_velocities,
)
from .wind import WindSettings, wind_disturbance

__version__ = "0.1.0"

__all__ = [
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
    "rotation_matrix",
]
# Disturbances of the vehicles (docs/api.md, "Disturbances"; docs/add_a_block.md).
__all__ += ["VEHICLE_DISTURBANCES", "WindSettings", "wind_disturbance"]
# Figures for slides and print (docs/api.md, "Drawing and animation").
__all__ += ["slide_style", "use_slide_style"]
