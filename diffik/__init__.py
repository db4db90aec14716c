"""diffik: strict-priority differential inverse kinematics for redundant arms."""

__version__ = "0.1.0"

from .exceptions import (
    DiffIKError,
    InfeasibleLimits,
    InvalidInput,
    LimitsNotSupported,
    SolverFailure,
    UnknownFrame,
    UnknownScene,
    UnknownSolver,
    UnsupportedJoint,
)
from .projector import gradient_projection, nullspace_projector, pinv, task_priority
from .scenes import (
    load_scene,
    planar_arm_xml,
    planar_links,
    scene_names,
    velocity_limit,
)

# Each module's public names are added below, one block per module.

__all__ = [
    "DiffIKError",
    "InfeasibleLimits",
    "InvalidInput",
    "LimitsNotSupported",
    "SolverFailure",
    "UnknownFrame",
    "UnknownScene",
    "UnknownSolver",
    "UnsupportedJoint",
    "__version__",
    "gradient_projection",
    "load_scene",
    "nullspace_projector",
    "pinv",
    "planar_arm_xml",
    "planar_links",
    "scene_names",
    "task_priority",
    "velocity_limit",
]
