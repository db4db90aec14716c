"""The standard stacks: shapes per robot, the kind chosen from the model, hold(), the
weighted peer, mismatches (type and message), and a short closed loop on each robot.

The Menagerie robots come from ``mujoco_menagerie`` with ``MENAGERIE_ROOT`` pointing at a
local tree (default ``/work/shared/menagerie`` when present); without them those tests
skip. diffik's own scenes (planar3, arm7) always run.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.robots.stacks import VMAX, stack_limits

LOCAL_MENAGERIE = Path("/work/shared/menagerie")
DT = 0.01
#: Each goal's offset in the closed loops [m]: 10 cm (the CLI's humanoid default).
OFFSET = np.array([0.08, 0.0, 0.06])
_MODELS: dict[str, mujoco.MjModel] = {}


def robot(name: str) -> mujoco.MjModel:
    """A Menagerie robot's default scene, or skip with the reason."""
    if name in ("planar3", "arm7"):
        return diffik.load_scene(name)
    if name not in _MODELS:
        mm = pytest.importorskip("mujoco_menagerie", reason="mujoco_menagerie is not installed")
        if "MENAGERIE_ROOT" not in os.environ and LOCAL_MENAGERIE.is_dir():
            os.environ["MENAGERIE_ROOT"] = str(LOCAL_MENAGERIE)
        root = os.environ.get("MENAGERIE_ROOT")
        if not root or not (Path(root) / name).is_dir():
            pytest.skip(f"Menagerie robot {name!r} not found: set MENAGERIE_ROOT to a local tree")
        _MODELS[name] = mm.get(name).model("scene")
    return _MODELS[name]


def hinges_and_slides(model: mujoco.MjModel) -> list[str]:
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return [model.joint(j).name for j in range(model.njnt) if int(model.jnt_type[j]) in kinds]


def types(stack: diffik.Stack) -> list[list[str]]:
    return [[type(t).__name__ for t in level] for level in stack.levels]


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("unitree_g1", "humanoid"),
        ("unitree_h1", "humanoid"),
        ("kuka_iiwa_14", "arm"),
        ("aloha", "dual"),
        ("arm7", "arm"),
        ("planar3", "arm"),
    ],
)
def test_stack_kind_is_chosen_from_the_model(name: str, kind: str) -> None:
    model = robot(name)
    assert diffik.stack_kind(model) == kind
    assert diffik.make_stack(model).kind == kind


@pytest.mark.parametrize(
    ("name", "feet", "hands"),
    [
        ("unitree_g1", ["left_foot", "right_foot"], ["left_palm", "right_palm"]),
        ("unitree_h1", ["left_foot", "right_foot"], ["left_wrist", "right_wrist"]),
    ],
)
def test_humanoid_stack_levels(name: str, feet: list[str], hands: list[str]) -> None:
    model = robot(name)
    stack = diffik.humanoid_stack(model)
    assert types(stack) == [
        ["FrameTask", "FrameTask", "ComTask"],
        ["FrameTask"] * 2,
        ["PostureTask"],
    ]
    assert stack.level_names == [f"{feet[0]}+{feet[1]}+com", "+".join(hands), "posture"]
    assert list(stack.held) == [*feet, "com"] and list(stack.goals) == hands
    for foot in feet:  # 6-D, dead-beat
        np.testing.assert_array_equal(stack.held[foot].cost, np.ones(6))
        assert stack.held[foot].gain == 1.0
    for hand in hands:  # position only
        np.testing.assert_array_equal(stack.goals[hand].cost, [1, 1, 1, 0, 0, 0])
    cost = stack.posture.cost
    assert cost.shape == (model.nv,) and np.all(cost[:6] == 0) and np.all(cost[6:] == 1)
    assert [type(lim).__name__ for lim in stack.limits] == ["ConfigurationLimit", "VelocityLimit"]
    vel = stack.limits[1]
    assert len(vel.indices) == len(hinges_and_slides(model)) == model.nv - 6
    np.testing.assert_array_equal(vel.limit, VMAX)


def test_arm_stacks_on_iiwa_and_arm7() -> None:
    iiwa = robot("kuka_iiwa_14")
    stack = diffik.arm_stack(iiwa)
    assert types(stack) == [["FrameTask"], ["PostureTask"]] and list(stack.goals) == [
        "attachment_site"
    ]
    assert stack.goals["attachment_site"].frame_type == "site" and stack.held == {}
    np.testing.assert_array_equal(stack.limits[1].limit, np.full(7, VMAX))
    arm7 = robot("arm7")
    stack = diffik.arm_stack(arm7, vmax=None)
    assert list(stack.goals) == ["tip"]
    # diffik's own scenes: the scene's diffik_vmax, not VMAX.
    np.testing.assert_array_equal(stack.limits[1].limit, diffik.velocity_limit(arm7).limit)
    body = diffik.arm_stack(arm7, "link7", vmax=1.5)
    assert body.goals["link7"].frame_type == "body"
    np.testing.assert_array_equal(body.limits[1].limit, np.full(7, 1.5))


def test_dual_arm_stack_on_aloha_keeps_the_arms_apart() -> None:
    model = robot("aloha")
    stack = diffik.dual_arm_stack(model)
    assert types(stack) == [["FrameTask"], ["FrameTask"], ["PostureTask"]]
    assert stack.level_names == ["left/gripper", "right/gripper", "posture"]
    names = [type(lim).__name__ for lim in stack.limits]
    assert names == ["ConfigurationLimit", "VelocityLimit", "StepCollisionAvoidanceLimit"]
    assert len(stack.limits[1].indices) == model.nv == 16  # 12 hinges, 4 finger slides
    collision = stack.limits[2]
    assert collision.minimum_distance_from_collisions == 0.01
    assert len(collision.geom_id_pairs) > 100
    for a, b in collision.geom_id_pairs:  # every pair: one geom on each arm
        arms = {model.body(model.geom_bodyid[g]).name.split("/")[0] for g in (a, b)}
        assert arms == {"left", "right"}, (a, b)
    swapped = diffik.make_stack(model, "dual", "right/gripper,left/gripper")
    assert swapped.level_names[:2] == ["right/gripper", "left/gripper"]


def _handover(model: mujoco.MjModel, limit_type: type) -> tuple[float, Any, Any]:
    """Both grippers sent to one point (the handover example): the closest the arms come
    [m], and the limit and configuration at the first step where a pair was watched."""
    stack = diffik.dual_arm_stack(model, gain=0.1)
    step_limit = stack.limits[-1]
    left = sorted({int(a) for a, _ in step_limit.geom_id_pairs})
    right = sorted({int(b) for _, b in step_limit.geom_id_pairs})
    collision = limit_type(
        model,
        [(left, right)],
        minimum_distance_from_collisions=step_limit.minimum_distance_from_collisions,
        collision_detection_distance=step_limit.collision_detection_distance,
    )
    same = {tuple(map(int, p)) for p in collision.geom_id_pairs}
    assert same == {tuple(map(int, p)) for p in step_limit.geom_id_pairs}
    limits = [*stack.limits[:-1], collision]
    cfg = diffik.home_configuration(model)
    stack.hold(cfg)
    first, second = stack.goals
    targets = [stack.goals[name].transform_target_to_world for name in (first, second)]
    assert all(t is not None for t in targets)
    meet = (targets[0].translation() + targets[1].translation()) / 2  # type: ignore[union-attr]
    for name in (first, second):
        stack.set_goal(name, position=meet + np.array([0.0, 0.0, 0.1]))
    solver = diffik.IKSolver(model, stack.levels, DT, "hdaqp", limits)
    closest, seen = np.inf, None
    fromto = np.zeros(6)
    for _ in range(150):
        if seen is None and np.isfinite(collision.compute_qp_inequalities(cfg, DT).h).any():
            seen = (collision, mink.Configuration(model, cfg.q.copy()))
        cfg.integrate_inplace(solver.solve_v(cfg), DT)
        d = min(
            mujoco.mj_geomDistance(model, cfg.data, a, b, 0.2, fromto)
            for a, b in collision.geom_id_pairs
        )
        closest = min(closest, d)
    assert seen is not None
    return closest, seen[0], seen[1]


def test_the_step_collision_limit_keeps_the_minimum_distance_where_minks_crosses_it() -> None:
    """mink's bound ``a (d - d_min) / dt`` on the step lets ALOHA's arms cross d_min = 10 mm
    within a step at dt = 0.01; the stack's bound ``a (d - d_min)`` keeps it (to the
    linearization, 1e-5 m), and its rows are mink's with h multiplied by dt (mink's
    +inf rows, the pairs beyond the detection distance, left out)."""
    model = robot("aloha")
    ours, limit, cfg = _handover(model, diffik.StepCollisionAvoidanceLimit)
    theirs, _, _ = _handover(model, mink.CollisionAvoidanceLimit)
    print(f"closest approach: step limit {ours * 1e3:.3f} mm, mink's {theirs * 1e3:.3f} mm")
    assert ours > 0.01 - 1e-5
    assert theirs < 0.005
    plain = mink.CollisionAvoidanceLimit.compute_qp_inequalities(limit, cfg, DT)
    step = limit.compute_qp_inequalities(cfg, DT)
    assert plain.h is not None and step.h is not None and plain.G is not None
    near = np.isfinite(plain.h)
    assert near.any()
    np.testing.assert_allclose(step.G, plain.G[near], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(step.h, plain.h[near] * DT)


@pytest.mark.parametrize("name", ["unitree_g1", "unitree_h1", "kuka_iiwa_14", "aloha", "arm7"])
def test_hold_makes_every_level_residual_zero(name: str) -> None:
    model = robot(name)
    stack = diffik.make_stack(model)
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    for task in stack.tasks():
        assert np.linalg.norm(task.compute_error(configuration)) < 1e-12, task
    for position, angle in stack.errors(configuration).values():
        assert position < 1e-12 and (angle is None or angle < 1e-12)
    result = diffik.IKSolver(model, stack.levels, DT, "hdaqp", stack.limits).solve(configuration)
    assert len(result.level_residuals) == len(stack.levels)
    assert max(result.level_residuals) < 1e-12
    assert np.abs(result.v).max() < 1e-9


@pytest.mark.parametrize("name", ["kuka_iiwa_14", "aloha", "arm7"])
def test_goal_poses_are_the_goal_frames_poses_and_reachable_targets(name: str) -> None:
    """``goal_poses`` at a configuration with moved joints: each goal frame's position and
    rotation there (MuJoCo's own), copies; set as goals they are met at that
    configuration (errors 0) and not at home."""
    model = robot(name)
    stack = diffik.make_stack(model)
    home = diffik.home_configuration(model)
    moved = mink.Configuration(model, home.q + 0.2)
    poses = stack.goal_poses(moved)
    assert sorted(poses) == sorted(stack.goals)
    for goal, (position, rotation) in poses.items():
        frame = moved.data.site(goal)
        np.testing.assert_array_equal(position, frame.xpos)
        np.testing.assert_allclose(rotation, frame.xmat.reshape(3, 3), rtol=0, atol=1e-15)
        position[0] += 1.0  # a copy: the configuration's data is not touched
        assert frame.xpos[0] != position[0]
    stack.hold(home)
    for goal, (position, rotation) in stack.goal_poses(moved).items():
        stack.set_goal(goal, position=position, orientation=rotation)
    for goal in stack.goals:
        position_error, angle = stack.errors(moved)[goal]
        assert position_error < 1e-12 and angle is not None and angle < 1e-12
        assert stack.errors(home)[goal][0] > 1e-3


def test_home_configuration_uses_the_named_keyframe() -> None:
    g1 = robot("unitree_g1")
    stand = mujoco.mj_name2id(g1, mujoco.mjtObj.mjOBJ_KEY, "stand")
    np.testing.assert_array_equal(diffik.home_configuration(g1).q, g1.key_qpos[stand])
    planar = robot("planar3")  # no keyframe: qpos0
    np.testing.assert_array_equal(diffik.home_configuration(planar).q, planar.qpos0)


def test_weighted_is_the_same_tasks_with_the_posture_scaled() -> None:
    model = robot("arm7")
    stack = diffik.arm_stack(model)
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    flat = stack.weighted(1e-2)
    assert flat[0] is stack.goals["tip"] and len(flat) == 2
    scaled = flat[1]
    assert isinstance(scaled, diffik.ScaledTask) and scaled.task is stack.posture
    np.testing.assert_allclose(scaled.cost, 1e-2 * stack.posture.cost, rtol=0, atol=0)
    stack.posture.set_target(configuration.q + 0.1)  # the view follows the posture's target
    np.testing.assert_allclose(scaled.compute_error(configuration), np.full(7, -0.1), atol=1e-12)
    # mink's answer equals the one with a fresh posture task of cost 1e-2, same target.
    v = mink.solve_ik(configuration, flat, DT, "daqp", limits=stack.limits)
    plain = mink.PostureTask(model, cost=1e-2)
    plain.set_target(configuration.q + 0.1)
    expected = mink.solve_ik(configuration, [flat[0], plain], DT, "daqp", limits=stack.limits)
    assert np.abs(expected).max() > 0.1  # the posture moves the arm
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-10)


def _mismatch(call: Any, message: str, error: type[Exception] = diffik.StackMismatch) -> None:
    with pytest.raises(error, match=message) as info:
        call()
    assert isinstance(info.value, diffik.InvalidInput)


def test_a_stack_that_does_not_fit_the_model_names_what_was_looked_for() -> None:
    iiwa = robot("kuka_iiwa_14")
    _mismatch(
        lambda: diffik.humanoid_stack(iiwa),
        r"^humanoid stack: no feet: looked for sites named left_foot/right_foot \(or any "
        r"left/right pair of sites whose names contain 'foot', 'sole', 'ankle'\); the model's "
        r"sites are attachment_site \(pass feet=\(left, right\)\)$",
    )
    _mismatch(
        lambda: diffik.dual_arm_stack(iiwa),
        r"^dual stack: looked for two end-effector sites on different arms .* found 1: "
        r"attachment_site \(use the arm stack, or pass frames=\(a, b\)\)$",
    )
    _mismatch(
        lambda: diffik.arm_stack(iiwa, "hand"),
        r"^arm stack: unknown frame 'hand': expected a site or body of the model; sites: "
        r"attachment_site; bodies: base, link1, ",
    )
    g1 = robot("unitree_g1")
    _mismatch(
        lambda: diffik.humanoid_stack(g1, hands=("left_palm", "left_glove")),
        r"unknown frame 'left_glove'",
    )
    aloha = robot("aloha")
    _mismatch(
        lambda: diffik.dual_arm_stack(aloha, ("left/gripper", "left/left_finger")),
        r"^dual stack: 'left/gripper' and 'left/left_finger' are on the same arm",
    )
    _mismatch(lambda: diffik.make_stack(aloha, "arm", ["a", "b"]), r"expected one frame name")
    _mismatch(
        lambda: diffik.make_stack(aloha, "biped"),
        r"unknown stack kind 'biped': expected one of arm, dual, humanoid",
        diffik.InvalidInput,
    )
    _mismatch(  # an option of another stack: named, not a raw TypeError
        lambda: diffik.make_stack(aloha, "dual", orientation_cost=1.0),
        r"the dual stack takes the options vmax, gain, collision, min_distance, "
        r"detection_distance; got orientation_cost",
        diffik.InvalidInput,
    )
    _mismatch(
        lambda: diffik.make_stack(iiwa, bogus=1, collision=False),
        r"the arm stack takes the options vmax, gain, orientation_cost; got bogus, collision",
        diffik.InvalidInput,
    )
    stack = diffik.arm_stack(iiwa)
    _mismatch(lambda: stack.set_goal("flange", [0, 0, 1]), r"unknown goal 'flange'")
    _mismatch(
        lambda: stack.set_goal("attachment_site", [0, 0, 1]),
        r"goal 'attachment_site' has no target yet: call stack.hold",
        diffik.InvalidInput,
    )
    _mismatch(lambda: stack_limits(iiwa, vmax=-1.0), r"vmax must be positive", diffik.InvalidInput)


def closed_loop(name: str, steps: int = 30) -> tuple[diffik.Stack, dict[str, Any]]:
    """``steps`` of dt 0.01 through one IKSolver (fallback on) toward goals 10 cm away."""
    model = robot(name)
    stack = diffik.make_stack(model)
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    for goal, task in stack.goals.items():
        pose = configuration.get_transform_frame_to_world(goal, task.frame_type)
        stack.set_goal(goal, position=pose.translation() + OFFSET)
    start = stack.errors(configuration)
    ik = diffik.IKSolver(model, stack.levels, DT, "hdaqp", stack.limits, True)
    drift, worst_range, fallbacks = 0.0, 0.0, 0
    limited = model.jnt_limited.astype(bool)
    adr, (lo, hi) = model.jnt_qposadr[limited], model.jnt_range[limited].T
    for _ in range(steps):
        result = ik.solve(configuration)
        fallbacks += result.fallback is not None
        configuration.integrate_inplace(result.v, DT)
        errors = stack.errors(configuration)
        drift = max([drift, *(errors[n][0] for n in stack.held)])
        q = configuration.q[adr]
        worst_range = max(worst_range, float(np.max(q - hi)), float(np.max(lo - q)))
    return stack, {
        "start": start,
        "end": stack.errors(configuration),
        "drift": drift,
        "range": worst_range,
        "fallbacks": fallbacks,
        "configuration": configuration,
    }


@pytest.mark.parametrize("name", ["unitree_g1", "unitree_h1", "kuka_iiwa_14", "aloha"])
def test_a_short_closed_loop_holds_level_1_and_reaches_the_goals(name: str) -> None:
    stack, run = closed_loop(name)
    assert run["drift"] < 2e-3  # feet and CoM (humanoids): below 2 mm over the run
    assert run["range"] < 1e-6
    for goal in stack.goals:
        assert run["start"][goal][0] == pytest.approx(0.1, abs=1e-12)
        assert run["end"][goal][0] < 1e-3, (goal, run["end"][goal])


def test_g1_feet_hold_strictly_where_minks_weighted_solve_lets_them_slide() -> None:
    stack, run = closed_loop("unitree_g1")
    model = stack.model
    assert run["drift"] < 1e-3
    weighted = diffik.make_stack(model)
    configuration = diffik.home_configuration(model)
    weighted.hold(configuration)
    for goal, task in weighted.goals.items():
        pose = configuration.get_transform_frame_to_world(goal, task.frame_type)
        weighted.set_goal(goal, position=pose.translation() + OFFSET)
    mink_drift = 0.0
    for _ in range(30):
        v = mink.solve_ik(
            configuration, weighted.weighted(1e-2), DT, "daqp", limits=weighted.limits
        )
        configuration.integrate_inplace(v, DT)
        errors = weighted.errors(configuration)
        mink_drift = max([mink_drift, *(errors[n][0] for n in weighted.held)])
    assert mink_drift > 1e-2 > 10 * run["drift"]  # measured: mink 4.3 cm, diffik 0.56 mm
