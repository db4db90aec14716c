# mypy: disable-error-code="arg-type,list-item"
"""The bad-input contract: every public entry point and subcommand, one table row per bad input.

Each row names the public entry it exercises, calls it with one bad argument and states
the exception type and the message (the bad value and what was expected). Every error
is a :class:`diffik.DiffIKError`; input errors are also ``ValueError``. A last test checks
that the table covers every public callable of ``diffik.__all__``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.cli import main

FREE_XML = (
    '<mujoco><worldbody><body><freejoint name="f"/><geom size="0.1"/><site name="tip"/>'
    "</body></worldbody></mujoco>"
)
BALL_XML = (
    '<mujoco><worldbody><body><joint type="ball" name="b"/><geom size="0.1"/>'
    '<site name="tip"/></body></worldbody></mujoco>'
)


@dataclass
class World:
    """What the table's calls need: planar3, a configuration, the seed's levels."""

    model: mujoco.MjModel
    cfg: mink.Configuration
    tip: diffik.VelocityTask
    joints: diffik.JointTargetTask
    controller: diffik.Controller

    @property
    def levels(self) -> list[list[Any]]:
        return [[self.tip], [self.joints]]


@pytest.fixture(scope="module")
def world() -> World:
    model = diffik.load_scene("planar3")
    tip, joints = diffik.seed_levels(model)
    tip.set_target(position=[3.0, 3.0, 0.0])
    return World(
        model, mink.Configuration(model), tip, joints, diffik.Controller(model, [[tip], [joints]])
    )


def _nan_config(w: World) -> mink.Configuration:
    cfg = mink.Configuration(w.model)
    cfg.data.qpos[1] = math.nan
    return cfg


def _unknown_frame(w: World) -> Any:
    task = diffik.VelocityTask("hand")
    task.set_target(position=[1.0, 0.0, 0.0])
    return diffik.solve_ik(w.cfg, [[task]], 0.01)


Call = Callable[[World], Any]
E = diffik.InvalidInput
#: (public name, call, exception, message). Messages name the value and what was expected.
CASES: list[tuple[str, Call, type[Exception], str]] = [
    # Scenes.
    ("load_scene", lambda w: diffik.load_scene("planet3"), diffik.UnknownScene,
     r"unknown scene 'planet3': expected one of arm7, planar3, planar7, 'planarN'"),
    ("load_scene", lambda w: diffik.load_scene("planar0"), diffik.UnknownScene,
     r"unknown scene 'planar0'"),
    # Beyond MuJoCo's MJCF nesting limit (before: a raw XML parse error at planar1000, and
    # planar100000 ran out of memory).
    ("load_scene", lambda w: diffik.load_scene("planar100000"), E,
     r"scene 'planar100000': a planar arm has at most 400 links \(MuJoCo's MJCF parser"),
    ("planar_arm_xml", lambda w: diffik.planar_arm_xml([0.01] * 1000), E,
     r"a planar arm has at most 400 links \(MuJoCo's MJCF parser refuses .*\), got 1000"),
    ("planar_arm_xml", lambda w: diffik.planar_arm_xml([1.0, -2.0]), E,
     r"links must be positive and finite, got \[1.0, -2.0\]"),
    ("planar_arm_xml", lambda w: diffik.planar_arm_xml([1.0, 1.0], vmax=0.0), E,
     r"vmax must be positive and finite, got 0.0"),
    ("planar_arm_xml", lambda w: diffik.planar_arm_xml([1.0], ranges=[(1.0, -1.0)]), E,
     r"each range must be finite with lower < upper"),
    ("planar_links", lambda w: diffik.planar_links(diffik.load_scene("arm7")), E,
     r"no 'diffik_links' numeric: expected a planar arm"),
    ("velocity_limit", lambda w: diffik.velocity_limit(w.model, scale=math.nan), E,
     r"scale must be positive and finite, got nan"),
    # Tasks.
    ("VelocityTask", lambda w: diffik.VelocityTask("tip", axes="xq"), E,
     r"axes must be row names among x, y, z, rx, ry, rz .*got 'xq'"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip", frame_type="joint"), E,
     r"frame_type must be one of site, body, geom, got 'joint'"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip", gain=math.nan), E,
     r"gain must be in \[0, 1\] \(mink's convention\), got nan"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip", gain=math.inf), E,
     r"gain must be in \[0, 1\].*got inf"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip", cost=[1.0, 2.0, 3.0]), E,
     r"cost must be a scalar or 2 values \(one per axis of 'xy'\), got \[1.0, 2.0, 3.0\]"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip", max_move=-1.0), E,
     r"max_move must be positive and finite \[m\] or None, got -1.0"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip").set_target(position=[math.nan, 0, 0]),
     E, r"position must be finite, got \[nan, 0, 0\]"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip").set_target(position=[1.0, 0.0]), E,
     r"position must have shape \(3,\), got \[1.0, 0.0\] \(shape \(2,\)\)"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip").set_target(orientation=2 * np.eye(3)),
     E, r"orientation must be a rotation matrix"),
    ("VelocityTask", lambda w: diffik.VelocityTask("tip").set_target(velocity=[0.0] * 5), E,
     r"velocity must have shape \(6,\)"),
    ("VelocityTask", _unknown_frame, diffik.UnknownFrame,
     r"unknown site 'hand': the model's sites are tip"),
    ("VelocityTask", lambda w: diffik.solve_ik(w.cfg, [[diffik.VelocityTask("tip")]], 0.01),
     diffik.TargetNotSet,
     r"^level 1, entry 1 \(VelocityTask\): VelocityTask\('tip', axes='xy'\) has no position "
     r"target"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(w.model, [0.0, 0.0]), E,
     r"q_des must have shape \(3,\), got \[0.0, 0.0\]"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(w.model, [0, math.inf, 0]), E,
     r"q_des must be finite, got \[0, inf, 0\]"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(w.model, np.zeros(3), mask=[1, 1]), E,
     r"mask must be 3 values, each 0 or 1 \(or booleans\), got \[1, 1\]"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(w.model, np.zeros(3), mask=[1, 0.5, 1]),
     E, r"mask must be 3 values, each 0 or 1"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(w.model, np.zeros(3), gain=-0.1), E,
     r"gain must be in \[0, 1\].*got -0.1"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(w.model, np.zeros(3), formulation="x"), E,
     r"formulation must be one of 'seed', 'masked', got 'x'"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(
        mujoco.MjModel.from_xml_string(FREE_XML), np.zeros(7)), diffik.UnsupportedJoint,
     r"hinge and slide joints only: joint 'f' is a free joint"),
    ("JointTargetTask", lambda w: diffik.JointTargetTask(
        mujoco.MjModel.from_xml_string(BALL_XML), np.zeros(4)), diffik.UnsupportedJoint,
     r"hinge and slide joints only: joint 'b' is a ball joint"),
    ("HalfPlaneTask", lambda w: diffik.HalfPlaneTask("tip", [0.0, 0.0], 1.0), E,
     r"normal must be non-zero, got \[0.0, 0.0\]"),
    ("HalfPlaneTask", lambda w: diffik.HalfPlaneTask("tip", [1.0, 0.0], math.nan), E,
     r"offset must be a finite number \[m\], got nan"),
    ("HalfPlaneTask", lambda w: diffik.HalfPlaneTask("tip", [1.0, 0.0], 1.0, gain=0.0), E,
     r"gain must be in \(0, 1\], got 0.0"),
    ("JointRangeTask", lambda w: diffik.JointRangeTask(w.model, 4.0), E,
     r"margin 4 leaves no range for joint 'joint1' \(range \[-3.5, 3.5\]\): expected margin < 3.5"),
    ("JointRangeTask", lambda w: diffik.JointRangeTask(w.model, -0.1), E,
     r"margin must be non-negative and finite \[rad\], got -0.1"),
    ("StepCollisionAvoidanceLimit", lambda w: diffik.StepCollisionAvoidanceLimit(
        w.model, [(["link1"], ["link3"])], gain=2.0), E, r"gain must be in \(0, 1\], got 2.0"),
    ("StepCollisionAvoidanceLimit", lambda w: diffik.StepCollisionAvoidanceLimit(
        w.model, [(["link1"], ["link3"])], minimum_distance_from_collisions=-0.01), E,
     r"minimum_distance_from_collisions must be non-negative and finite \[m\], got -0.01"),
    ("StepCollisionAvoidanceLimit", lambda w: diffik.StepCollisionAvoidanceLimit(
        w.model, [(["link1"], ["link3"])], 0.5, 0.02, 0.01), E,
     r"collision_detection_distance \(0.01 m\) must exceed minimum_distance_from_collisions"),
    ("StepCollisionAvoidanceLimit", lambda w: diffik.StepCollisionAvoidanceLimit(
        w.model, [(["nope"], ["link1"])]), E,
     r"StepCollisionAvoidanceLimit: geom 'nope' does not exist in the model"),
    # The hierarchy.
    ("build_hierarchy", lambda w: diffik.build_hierarchy(w.cfg, [], 0.01), E,
     r"levels must be a non-empty sequence of levels \(each a list of tasks\), got \[\]"),
    ("build_hierarchy", lambda w: diffik.build_hierarchy(w.cfg, [[w.tip], []], 0.01), E,
     r"level 2 must be a non-empty sequence of tasks, got \[\]"),
    ("build_hierarchy", lambda w: diffik.build_hierarchy(w.cfg, w.levels, 0.01, limits=3), E,
     r"limits must be a sequence of mink limits \(or None, or \[\] for none\), got 3"),
    ("build_hierarchy", lambda w: diffik.build_hierarchy(w.model, w.levels, 0.01), E,
     r"configuration must be a mink.Configuration \(with model and data\), got MjModel"),
    ("build_hierarchy", lambda w: diffik.build_hierarchy(_nan_config(w), w.levels, 0.01), E,
     r"the configuration q must be finite, got \[0.0, nan, 0.0\]"),
    ("solve_ik", lambda w: diffik.solve_ik(w.cfg, w.levels, -0.01), E,
     r"dt must be a positive finite number \[s\], got -0.01"),
    ("solve_ik", lambda w: diffik.solve_ik(w.cfg, w.levels, math.inf), E,
     r"dt must be a positive finite number \[s\], got inf"),
    # float() would take these: a bool and a string are refused, not read as 1.0 and 0.01.
    ("solve_ik", lambda w: diffik.solve_ik(w.cfg, w.levels, True), E,
     r"dt must be a positive finite number \[s\], got True"),
    ("solve_ik", lambda w: diffik.solve_ik(w.cfg, w.levels, "0.01"), E,
     r"dt must be a positive finite number \[s\], got '0.01'"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, dt="0.01"), E,
     r"dt must be a positive finite number \[s\], got '0.01'"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, 0.01).solve_v(w.cfg, True), E,
     r"dt must be a positive finite number \[s\], got True"),
    ("solve_ik", lambda w: diffik.solve_ik(w.cfg, w.levels, 0.01, "mosek"), diffik.UnknownSolver,
     r"unknown solver 'mosek': installed solvers are .*closed-form.*hdaqp"),
    ("solve_ik", lambda w: diffik.solve_ik(w.cfg, w.levels, 0.01, "daqp", bogus=1), E,
     r"solver 'daqp' does not take the options \['bogus'\]"),
    ("solve_ik_result", lambda w: diffik.solve_ik_result(w.cfg, w.levels, 0.01, fallback="yes"),
     E, r"fallback must be True, False or a sequence of solver names, got 'yes'"),
    ("solve_ik_result", lambda w: diffik.solve_ik_result(w.cfg, w.levels, 0.01, fallback=["x"]),
     diffik.UnknownSolver, r"unknown solver 'x'"),
    ("solve_ik_result", lambda w: diffik.solve_ik_result(w.cfg, w.levels, 0.01, "hdaqp",
                                                         damping=0.1), E,
     r"hdaqp backend cannot damp a level \(damping=0.1\)"),
    ("solve_hierarchy", lambda w: diffik.solve_hierarchy(
        diffik.Hierarchy([], np.zeros((0, 3)), np.zeros(0), (), (), 3)), E,
     r"the hierarchy has no levels: expected at least one"),
    ("Hierarchy", lambda w: diffik.Hierarchy.from_arrays([(np.eye(2), np.zeros(3))]), E,
     r"level 1 \(A, b\): the vector must have shape \(2,\), got \(3,\)"),
    ("Hierarchy", lambda w: diffik.Hierarchy.from_arrays([]), E,
     r"cannot infer nv from an empty hierarchy: pass nv"),
    # The loop.
    ("Controller", lambda w: diffik.Controller(w.model, []), E,
     r"levels must be a non-empty sequence of levels"),
    ("Controller", lambda w: diffik.Controller(w.model, [w.tip]), E,
     r"level 1 must be a non-empty sequence of tasks, got VelocityTask\('tip'.*wrap a single"),
    ("Controller", lambda w: diffik.Controller(w.model, w.levels, dt=0.0), E,
     r"dt must be a positive finite number \[s\], got 0.0"),
    ("Controller", lambda w: diffik.Controller(w.model, w.levels, solver="gurobi"),
     diffik.UnknownSolver, r"unknown solver 'gurobi'"),
    ("Controller", lambda w: diffik.Controller(w.model, w.levels, frame="hand"),
     diffik.UnknownFrame, r"unknown site 'hand': the model's sites are tip"),
    ("Controller", lambda w: diffik.Controller("planar3", w.levels), E,
     r"model must be a mujoco.MjModel, got str"),
    ("Controller", lambda w: diffik.Controller(w.model, w.levels, limits=3), E,
     r"limits must be a sequence of mink limits.*got 3"),
    ("Controller", lambda w: w.controller.step(mujoco.MjData(diffik.load_scene("arm7"))), E,
     r"data.qpos has shape \(7,\): expected \(3,\), an MjData of the controller's model"),
    ("Controller", lambda w: w.controller.bind(w.tip, "circle"), E,
     r"trajectory must be a diffik.loop.trajectories Trajectory or JointTrajectory, got 'circle'"),
    # The stateful loop solver.
    ("IKSolver", lambda w: diffik.IKSolver(w.model, []), E,
     r"levels must be a non-empty sequence of levels \(each a list of tasks\), got \[\]"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, [w.tip]), E,
     r"level 1 must be a non-empty sequence of tasks, got VelocityTask\('tip'.*"
     r"\(wrap a single task in a list: \[\[task\]\]\)"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, solver="gurobi"),
     diffik.UnknownSolver, r"unknown solver 'gurobi': installed solvers are .*hdaqp"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, dt=0.0), E,
     r"dt must be a positive finite number \[s\], got 0.0"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, dt=-0.01), E,
     r"dt must be a positive finite number \[s\], got -0.01"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, 0.01).solve_v(w.cfg, math.inf), E,
     r"dt must be a positive finite number \[s\], got inf"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels).solve(w.cfg), E,
     r"dt must be given \(to the call or to IKSolver\) \[s\], got None"),
    ("IKSolver", lambda w: diffik.IKSolver("planar3", w.levels), E,
     r"model must be a mujoco.MjModel or a mink.Configuration, got 'planar3'"),
    ("IKSolver", lambda w: diffik.IKSolver(w.model, w.levels, 0.01).solve(
        mink.Configuration(diffik.load_scene("arm7"))), E,
     r"the configuration's model has nq = 7, nv = 7: expected the solver's \(nq = 3, nv = 3\)"),
    ("seed_levels", lambda w: diffik.seed_levels(w.model, frame="hand"), diffik.UnknownFrame,
     r"unknown site 'hand'"),
    ("seed_levels", lambda w: diffik.seed_levels(w.model, rate=math.nan), E,
     r"rate must be positive and finite \[1/s\], got nan"),
    ("seed_levels", lambda w: diffik.seed_levels(w.model, dt=0.01, rate=200.0), E,
     r"rate \* dt must be at most 1 \(a per-step gain\), got 200.0 \* 0.01"),
    ("default_limits", lambda w: diffik.default_limits("planar3"), E,
     r"model must be a mujoco.MjModel, got str"),
    ("simulate", lambda w: diffik.simulate(w.controller, 0.1, q0=[5.0, 0.0, 0.0]), E,
     r"q0: joint 'joint1' = 5 is outside its range \[-3.5, 3.5\]; expected a start inside"),
    ("simulate", lambda w: diffik.simulate(w.controller, 0.1, q0=[0.0, math.nan, 0.0]), E,
     r"q0 must be 3 finite numbers, got \[0.0, nan, 0.0\]"),
    ("simulate", lambda w: diffik.simulate(w.controller, -1.0), E,
     r"duration must be positive and finite \[s\], got -1.0"),
    ("simulate", lambda w: diffik.simulate(w.controller, 0.1, mode="dynamic"), E,
     r"mode must be one of kinematic, actuated, got 'dynamic'"),
    ("simulate", lambda w: diffik.simulate("controller", 0.1), E,
     r"controller must be a diffik.Controller, got 'controller'"),
    ("ServoDriver", lambda w: diffik.ServoDriver(mujoco.MjModel.from_xml_string(FREE_XML)),
     diffik.UnsupportedActuator, r"the actuated mode needs actuators: the model declares none"),
    # Trajectories.
    ("FixedTarget", lambda w: diffik.FixedTarget([math.nan, 0.0]), E,
     r"position must be 2 or 3 finite numbers \[m\], got \[nan, 0.0\]"),
    ("CircleTrajectory", lambda w: diffik.CircleTrajectory([6.0, 0.0], -2.0, 4.0), E,
     r"radius must be positive and finite \[m\], got -2.0"),
    ("CircleTrajectory", lambda w: diffik.CircleTrajectory([6.0, 0.0], 2.0, 0.0), E,
     r"period must be positive and finite \[s\], got 0.0"),
    ("LineTrajectory", lambda w: diffik.LineTrajectory([[0.0, 0.0]], 1.0), E,
     r"waypoints must hold at least 2 points"),
    ("LineTrajectory", lambda w: diffik.LineTrajectory([[0, 0], [1, 1]], math.inf), E,
     r"speed must be positive and finite \[m/s\], got inf"),
    ("JointTarget", lambda w: diffik.JointTarget([0.0, 0.0], mask=[1.0]), E,
     r"mask must be 2 finite numbers, got \[1.0\]"),
    ("JointWaypoints", lambda w: diffik.JointWaypoints([1.0, 0.0], [[0, 0], [1, 1]]), E,
     r"times must be strictly increasing, got \[1.0, 0.0\]"),
    # Planar kinematics, position-level IK, the manifold.
    ("planar_fk", lambda w: diffik.planar_fk([5.0, 4.0, 3.0], [0.0, 0.0]), E,
     r"q must have shape \(\.\.\., 3\) for a 3-link arm, got \(2,\)"),
    ("planar_fk", lambda w: diffik.planar_fk([5.0, 4.0, 3.0], [0.0, math.nan, 0.0]), E,
     r"q must be finite, got \[0.0, nan, 0.0\]"),
    ("planar_jacobian", lambda w: diffik.planar_jacobian([5.0, 0.0], [0.0, 0.0]), E,
     r"links must be positive and finite \[m\], got \[5.0, 0.0\]"),
    ("planar_joint_positions", lambda w: diffik.planar_joint_positions([1.0, 1.0], [0.0]), E,
     r"q must have shape \(\.\.\., 2\) for a 2-link arm, got \(1,\)"),
    ("planar_reach", lambda w: diffik.planar_reach([]), E,
     r"links must be a non-empty 1-D sequence"),
    ("solve_position_ik", lambda w: diffik.solve_position_ik([5, 4, 3], [math.inf, 0.0]), E,
     r"target must be finite, got \[inf, 0.0\]"),
    ("solve_position_ik", lambda w: diffik.solve_position_ik([5, 4, 3], [3, 3], mask=[1, 1]), E,
     r"mask must have 3 entries, got 2: \[1, 1\]"),
    ("solve_position_ik", lambda w: diffik.solve_position_ik([5, 4, 3], [3, 3], start=[0, 0]), E,
     r"start must have 3 entries, got 2"),
    ("solve_position_ik", lambda w: diffik.solve_position_ik([5, 4, 3], [3, 3], gamma=1.0), E,
     r"unknown settings \['gamma'\]: expected some of \['alpha', 'beta'"),
    ("PositionIKSettings", lambda w: diffik.PositionIKSettings(alpha=math.nan), E,
     r"alpha must be positive and finite, got nan"),
    ("PositionIKSettings", lambda w: diffik.PositionIKSettings(max_iterations=0), E,
     r"max_iterations must be a positive integer, got 0"),
    ("sweep_manifold", lambda w: diffik.sweep_manifold([5, 4, 3], [3, 3], 5, 10), E,
     r"joint must be an index in \[0, 2\], got 5"),
    ("sweep_manifold", lambda w: diffik.sweep_manifold([5, 4, 3], [20, 0], 2, 10), E,
     r"target \[20.0, 0.0\] is unreachable \(\|target\| = 20 m, the arm reaches \[0, 12\] m\)"),
    ("trace_manifold", lambda w: diffik.trace_manifold([5, 4, 3, 1], [3, 3]), E,
     r"continuation needs a 3-link arm .*got 4 links"),
    # The projector.
    ("pinv", lambda w: diffik.pinv(np.array([[math.nan, 0.0]])), E,
     r"x must be finite, got \[\[nan, 0.0\]\]"),
    ("task_priority", lambda w: diffik.task_priority([]), E,
     r"levels is empty: pass at least one \(A, b\) level, or nv"),
    ("gradient_projection", lambda w: diffik.gradient_projection(np.eye(2), np.zeros(2),
                                                                 np.zeros(3)), E,
     r"dx must have shape \(2,\) and z shape \(2,\), got \(2,\) and \(3,\)"),
    ("nullspace_projector", lambda w: diffik.nullspace_projector(np.array([[math.inf, 0.0]])), E,
     r"jacobian must be finite, got \[\[inf, 0.0\]\]"),
    # The log.
    ("RunLog", lambda w: diffik.RunLog.load("run.txt"), E,
     r"RunLog.load reads .npz files, got 'run.txt'"),
    # Stacks.
    ("stack_kind", lambda w: diffik.stack_kind("planar3"), E,
     r"model must be a mujoco.MjModel, got str"),
    ("make_stack", lambda w: diffik.make_stack(w.model, "legs"), E,
     r"unknown stack kind 'legs': expected one of arm, dual, humanoid"),
    ("arm_stack", lambda w: diffik.arm_stack(w.model, "hand"), diffik.StackMismatch,
     r"arm stack: unknown frame 'hand': expected a site or body of the model; sites: tip;"),
    ("arm_stack", lambda w: diffik.arm_stack(w.model, vmax=0.0), E,
     r"vmax must be positive and finite \[rad/s\], got 0.0"),
    ("dual_arm_stack", lambda w: diffik.dual_arm_stack(w.model), diffik.StackMismatch,
     r"dual stack: looked for two end-effector sites on different arms .* found 1: tip"),
    ("humanoid_stack", lambda w: diffik.humanoid_stack(mujoco.MjModel.from_xml_string(FREE_XML)),
     diffik.StackMismatch, r"humanoid stack: no feet: looked for sites named "
     r"left_foot/right_foot .*; the model's sites are tip"),
    ("home_configuration", lambda w: diffik.home_configuration(None), E,
     r"model must be a mujoco.MjModel, got NoneType"),
    ("Stack", lambda w: diffik.arm_stack(w.model).hold(
        mink.Configuration(diffik.load_scene("arm7"))), E,
     r"the configuration's model \(nq 7\) is not the model the arm stack was built for \(nq 3\)"),
    ("ScaledTask", lambda w: diffik.ScaledTask(mink.PostureTask(w.model, 1.0), -1.0), E,
     r"the cost factor must be finite and >= 0, got -1.0"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("name", "call", "error", "message"),
    [pytest.param(*case, id=f"{case[0]}-{i}") for i, case in enumerate(CASES)],
)
def test_bad_input_raises_a_named_diffik_error(
    world: World, name: str, call: Call, error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=message) as info:
        call(world)
    assert isinstance(info.value, diffik.DiffIKError), name
    if isinstance(info.value, diffik.InvalidInput):
        assert isinstance(info.value, ValueError)


#: Public names that take no argument a caller could get wrong, or are plain records.
NOT_CALLED = {
    "__version__", "SEED_SETTINGS", "TIGHT_SETTINGS", "scene_names", "IKResult", "Level",
    "HierarchySolution", "StepRecord", "TargetSample", "RunSummary", "ManifoldResult",
    "PositionIKResult",
}  # fmt: skip
#: Public names whose bad inputs are not yet refused with a diffik error (the report
#: lists them): NaN targets give NaN points, shape mismatches raise numpy's ValueError.
KNOWN_GAPS = {"closest_reachable", "wrap_angle", "torus_distance", "summarize"}


def test_the_table_covers_every_public_callable() -> None:
    exceptions = {n for n in diffik.__all__ if isinstance(getattr(diffik, n), type)
                  and issubclass(getattr(diffik, n), Exception)}  # fmt: skip
    covered = {case[0] for case in CASES}
    missing = set(diffik.__all__) - exceptions - NOT_CALLED - KNOWN_GAPS - covered
    assert not missing, f"public names without a bad-input row: {sorted(missing)}"


#: (argv, message on stderr). Each: exit status 2, one line, naming the option.
CLI_CASES: list[tuple[list[str], str]] = [
    (["run", "--scene", "planet3"], r"diffik run: error: unknown scene 'planet3'"),
    (["run", "--solver", "gurobi"], r"diffik run: error: unknown solver 'gurobi': installed"),
    (["run", "--dt", "0"], r"diffik run: error: --dt: expected a positive number, got 0.0"),
    (["run", "--dt", "nan"], r"--dt: expected a positive number, got nan"),
    (["run", "--rate", "-1"], r"--rate: expected a positive number, got -1.0"),
    (["run", "--rate", "2000"],
     r"--rate: rate \* dt must be at most 1 \(a per-step gain\), got 2000.0 \* 0.001"),
    (["run", "--duration", "0"], r"--duration: expected a positive number, got 0.0"),
    (["run", "--target", "1"], r"--target: expected 2 numbers, got 1 in '1'"),
    (["run", "--target", "inf,0"], r"--target: expected finite numbers, got 'inf,0'"),
    (["run", "--q0", "1,2"], r"--q0: expected 3 numbers, got 2 in '1,2'"),
    (["run", "--q0", "5,0,0"],
     r"--q0: joint 'joint1' = 5 is outside its range \[-3.5, 3.5\].*--allow-outside-range"),
    (["run", "--mask", "1,1"], r"--mask: expected 3 numbers, got 2 in '1,1'"),
    (["run", "--mask", "1,0.5,1"], r"--mask: mask must be 3 values, each 0 or 1, got '1,0.5,1'"),
    (["run", "--q-des", "0,nan,0"], r"--q-des: expected finite numbers, got '0,nan,0'"),
    (["run", "--trajectory", "circle", "--radius", "-1"], r"--radius: expected a positive"),
    (["run", "--trajectory", "line", "--waypoints", "1,1"], r"--waypoints: expected at least 2"),
    (["run", "--video", "run.avi"], r"--video: expected a .mp4 or .gif file, got 'run.avi'"),
    (["ik", "--target", "a,b"], r"diffik ik: error: --target: expected comma-separated numbers"),
    (["ik", "--mask", "1,1"], r"--mask: expected 3 numbers, got 2 in '1,1'"),
    (["ik", "--mask", "1,-1,1"], r"--mask: expected weights >= 0"),
    (["ik", "--max-iterations", "0"], r"--max-iterations: expected a positive integer, got 0"),
    (["ik", "--damping", "-1"], r"--damping: expected a finite number >= 0, got -1.0"),
    (["ik", "--scene", "arm7"], r"--scene 'arm7': not a planar arm"),
    (["manifold", "--joint", "4"], r"--joint: expected a joint number in 1..3, got 4"),
    (["manifold", "--points", "1"], r"--points: expected an integer >= 2, got 1"),
    (["manifold", "--target", "20,0"], r"--target: expected a reachable point, 0 <= \|target\|"),
    (["bench", "--workers", "0"], r"--workers: expected a positive integer, got 0"),
    (["solvers", "--bogus"], r"diffik: error: unrecognized arguments: --bogus"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "message"), CLI_CASES, ids=[" ".join(c[0]) for c in CLI_CASES])
def test_bad_cli_argument_is_one_line_and_status_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    captured = capsys.readouterr()
    assert status == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert captured.out == ""
    assert re.search(message, lines[0]), lines[0]
