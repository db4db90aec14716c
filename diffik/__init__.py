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
from .manifold import ManifoldResult, sweep_manifold, torus_distance, trace_manifold, wrap_angle
from .planar import (
    closest_reachable,
    planar_fk,
    planar_jacobian,
    planar_joint_positions,
    planar_reach,
)
from .position_ik import (
    SEED_SETTINGS,
    TIGHT_SETTINGS,
    PositionIKResult,
    PositionIKSettings,
    solve_position_ik,
)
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
    "SEED_SETTINGS",
    "TIGHT_SETTINGS",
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
    "ManifoldResult",
    "PositionIKResult",
    "PositionIKSettings",
    "SolverFailure",
    "TargetNotSet",
    "UnknownFrame",
    "UnknownScene",
    "UnknownSolver",
    "UnsupportedJoint",
    "VelocityTask",
    "__version__",
    "build_hierarchy",
    "closest_reachable",
    "gradient_projection",
    "load_scene",
    "nullspace_projector",
    "pinv",
    "planar_arm_xml",
    "planar_fk",
    "planar_jacobian",
    "planar_joint_positions",
    "planar_links",
    "planar_reach",
    "scene_names",
    "solve_hierarchy",
    "solve_ik",
    "solve_ik_result",
    "solve_position_ik",
    "sweep_manifold",
    "task_priority",
    "torus_distance",
    "trace_manifold",
    "velocity_limit",
    "wrap_angle",
]
