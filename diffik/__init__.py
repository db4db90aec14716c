"""diffik: strict-priority differential inverse kinematics for redundant arms."""

__version__ = "0.1.0"

from .exceptions import (
    DiffIKError,
    InfeasibleLimits,
    InvalidInput,
    LimitsNotSupported,
    MissingExtra,
    RobotUnavailable,
    SimulationUnstable,
    SolverFailure,
    StackMismatch,
    TargetNotSet,
    UnknownFrame,
    UnknownScene,
    UnknownSolver,
    UnsupportedActuator,
    UnsupportedJoint,
)
from .hqp.projector import gradient_projection, nullspace_projector, pinv, task_priority
from .loop.controller import Controller, StepRecord, seed_levels
from .loop.run_log import RunLog, RunSummary, summarize
from .loop.simulation import ServoDriver, simulate
from .loop.trajectories import (
    CircleTrajectory,
    FixedTarget,
    JointTarget,
    JointWaypoints,
    LineTrajectory,
    TargetSample,
)
from .robots.stacks import (
    ScaledTask,
    Stack,
    arm_stack,
    dual_arm_stack,
    home_configuration,
    humanoid_stack,
    make_stack,
    stack_kind,
)
from .scenes import (
    default_limits,
    load_scene,
    planar_arm_xml,
    planar_links,
    scene_names,
    velocity_limit,
)
from .seed.continuation import trace_manifold
from .seed.manifold import ManifoldResult, sweep_manifold, torus_distance, wrap_angle
from .seed.planar import (
    closest_reachable,
    planar_fk,
    planar_jacobian,
    planar_joint_positions,
    planar_reach,
)
from .seed.position_ik import (
    SEED_SETTINGS,
    TIGHT_SETTINGS,
    PositionIKResult,
    PositionIKSettings,
    solve_position_ik,
)

# Each module's public names are added below, one block per module.
from .solve.api import (
    Hierarchy,
    HierarchySolution,
    IKResult,
    Level,
    build_hierarchy,
    solve_hierarchy,
    solve_ik,
    solve_ik_result,
)
from .solve.ik_solver import IKSolver
from .tasks import JointTargetTask, VelocityTask
from .tasks.inequality import HalfPlaneTask, JointRangeTask, StepCollisionAvoidanceLimit

__all__ = [
    "SEED_SETTINGS",
    "TIGHT_SETTINGS",
    "CircleTrajectory",
    "Controller",
    "DiffIKError",
    "FixedTarget",
    "HalfPlaneTask",
    "Hierarchy",
    "HierarchySolution",
    "IKResult",
    "IKSolver",
    "InfeasibleLimits",
    "InvalidInput",
    "JointRangeTask",
    "JointTarget",
    "JointTargetTask",
    "JointWaypoints",
    "Level",
    "LimitsNotSupported",
    "LineTrajectory",
    "ManifoldResult",
    "MissingExtra",
    "PositionIKResult",
    "PositionIKSettings",
    "RobotUnavailable",
    "RunLog",
    "RunSummary",
    "ScaledTask",
    "ServoDriver",
    "SimulationUnstable",
    "SolverFailure",
    "Stack",
    "StackMismatch",
    "StepCollisionAvoidanceLimit",
    "StepRecord",
    "TargetNotSet",
    "TargetSample",
    "UnknownFrame",
    "UnknownScene",
    "UnknownSolver",
    "UnsupportedActuator",
    "UnsupportedJoint",
    "VelocityTask",
    "__version__",
    "arm_stack",
    "build_hierarchy",
    "closest_reachable",
    "default_limits",
    "dual_arm_stack",
    "gradient_projection",
    "home_configuration",
    "humanoid_stack",
    "load_scene",
    "make_stack",
    "nullspace_projector",
    "pinv",
    "planar_arm_xml",
    "planar_fk",
    "planar_jacobian",
    "planar_joint_positions",
    "planar_links",
    "planar_reach",
    "scene_names",
    "seed_levels",
    "simulate",
    "solve_hierarchy",
    "solve_ik",
    "solve_ik_result",
    "solve_position_ik",
    "stack_kind",
    "summarize",
    "sweep_manifold",
    "task_priority",
    "torus_distance",
    "trace_manifold",
    "velocity_limit",
    "wrap_angle",
]
