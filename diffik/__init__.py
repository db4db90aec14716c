"""diffik: strict-priority differential inverse kinematics for redundant arms."""

__version__ = "0.1.0"

from .exceptions import (
    DiffIKError,
    InfeasibleLimits,
    InvalidInput,
    LimitsNotSupported,
    SolverFailure,
    TargetNotSet,
    UnknownFrame,
    UnknownScene,
    UnknownSolver,
    UnsupportedJoint,
)

# Each module's public names are added below, one block per module.
from .hierarchy import (
    Hierarchy,
    HierarchySolution,
    IKResult,
    Level,
    build_hierarchy,
    solve_hierarchy,
    solve_ik,
    solve_ik_result,
)
from .inequality_tasks import HalfPlaneTask, JointRangeTask
from .projector import gradient_projection, nullspace_projector, pinv, task_priority
from .scenes import (
    load_scene,
    planar_arm_xml,
    planar_links,
    scene_names,
    velocity_limit,
)
from .tasks import JointTargetTask, VelocityTask

__all__ = [
    "DiffIKError",
    "HalfPlaneTask",
    "Hierarchy",
    "HierarchySolution",
    "IKResult",
    "InfeasibleLimits",
    "InvalidInput",
    "JointRangeTask",
    "JointTargetTask",
    "Level",
    "LimitsNotSupported",
    "SolverFailure",
    "TargetNotSet",
    "UnknownFrame",
    "UnknownScene",
    "UnknownSolver",
    "UnsupportedJoint",
    "VelocityTask",
    "__version__",
    "build_hierarchy",
    "gradient_projection",
    "load_scene",
    "nullspace_projector",
    "pinv",
    "planar_arm_xml",
    "planar_links",
    "scene_names",
    "solve_hierarchy",
    "solve_ik",
    "solve_ik_result",
    "task_priority",
    "velocity_limit",
]
