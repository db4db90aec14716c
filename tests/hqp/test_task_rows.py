"""Fast rows (:mod:`diffik.hqp.task_rows`): bitwise the generic path's rows.

The reference is the generic path itself: :func:`diffik.hqp.rows.equality_rows` (mink's
``compute_error`` and ``compute_jacobian``, then ``fill_equality_rows``) for every task of
a level, stacked in order. The fast rows run the same floating-point operations on the
same inputs (mink's compiled lie operations, the same BLAS products in the same order,
the same ufuncs), so they are compared **bitwise** (``np.array_equal``), not to a
tolerance. While a kept builder fills its rows the tested tasks' ``compute_error`` and
``compute_jacobian`` are made to raise (:func:`fast_only`), so a builder that silently
took the generic path fails the test.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.hqp.build import HierarchyBuilder
from diffik.hqp.rows import equality_rows
from diffik.tasks.joint_target import JointTargetTask
from diffik.tasks.velocity import VelocityTask

ROBOTS = ["unitree_g1", "unitree_h1", "kuka_iiwa_14", "aloha"]
DT = 0.01
FAST_TYPES = (
    mink.FrameTask,
    mink.ComTask,
    mink.PostureTask,
    mink.DampingTask,
    VelocityTask,
    JointTargetTask,
)

XML = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <geom name="torso" type="box" size="0.1 0.1 0.1" mass="1"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="ball" type="ball" range="0 1.2" limited="true"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.03" mass="0.5"/>
        <body name="lower" pos="0 0 0.4" euler="0.3 0 0.2">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-2 2" limited="true"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.3"/>
          <body name="slider" pos="0.3 0 0" euler="0 0.4 0">
            <joint name="slide" type="slide" axis="1 0 0" range="-0.1 0.2" limited="true"/>
            <geom name="pad" type="box" size="0.02 0.03 0.04" pos="0.01 0.02 0" mass="0.1"
                  euler="0.1 0.2 0.3"/>
            <site name="tip" pos="0.05 0.01 0.02" euler="0.5 -0.2 1.0"/>
          </body>
        </body>
      </body>
    </body>
    <body name="arm" pos="1 0 0.5">
      <joint name="h0" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.2"/>
      <site name="hand" pos="0.3 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""


@contextmanager
def fast_only(tasks: Sequence[Any]) -> Iterator[None]:
    """Make the generic methods of the fast-typed ``tasks`` raise while inside."""
    saved = []
    for cls in {type(t) for t in tasks if type(t) in FAST_TYPES}:
        for name in ("compute_error", "compute_jacobian"):
            saved.append((cls, name, cls.__dict__.get(name)))

            def refuse(self: Any, configuration: Any, _n: str = name) -> Any:
                raise AssertionError(f"{type(self).__name__}.{_n} called: no fast rows")

            setattr(cls, name, refuse)
    try:
        yield
    finally:
        for cls, name, method in saved:
            if method is None:
                delattr(cls, name)
            else:
                setattr(cls, name, method)


def generic_levels(
    levels: Sequence[Sequence[Any]], cfg: mink.Configuration
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each level's ``(A, b)`` by the generic path, its tasks' rows stacked in order."""
    out = []
    for k, level in enumerate(levels):
        rows = [equality_rows(t, cfg, DT, (k, i)) for i, t in enumerate(level)]
        out.append((np.vstack([a for a, _ in rows]), np.concatenate([b for _, b in rows])))
    return out


def assert_fast_rows_equal(
    builder: HierarchyBuilder, levels: Sequence[Sequence[Any]], cfg: mink.Configuration
) -> None:
    """Build (fast rows only) and compare every level bitwise with the generic path."""
    want = generic_levels(levels, cfg)
    with fast_only([t for lv in levels for t in lv]):
        hierarchy = builder.build(cfg, DT)
    for k, (level, (a, b)) in enumerate(zip(hierarchy.levels, want, strict=True)):
        assert level.A.shape == a.shape, f"level {k + 1}"
        assert np.array_equal(level.A, a), (
            f"level {k + 1}: A differs by {np.abs(level.A - a).max()}"
        )
        assert np.array_equal(level.b, b), (
            f"level {k + 1}: b differs by {np.abs(level.b - b).max()}"
        )


def assert_replanned_equal(
    builder: HierarchyBuilder, levels: Sequence[Sequence[Any]], cfg: mink.Configuration
) -> None:
    """Build (a re-plan: the generic path is allowed) and compare every level bitwise."""
    want = generic_levels(levels, cfg)
    hierarchy = builder.build(cfg, DT)
    for k, (level, (a, b)) in enumerate(zip(hierarchy.levels, want, strict=True)):
        assert np.array_equal(level.A, a) and np.array_equal(level.b, b), f"level {k + 1}"


def random_q(model: mujoco.MjModel, rng: np.random.Generator, q0: np.ndarray) -> np.ndarray:
    """A configuration within the joint ranges: limited hinges and slides uniform in their
    range, unlimited ones near ``q0``, free and ball joints at a random orientation."""
    q = q0.copy()
    for j in range(model.njnt):
        adr, kind = int(model.jnt_qposadr[j]), int(model.jnt_type[j])
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            q[adr : adr + 3] = q0[adr : adr + 3] + 0.1 * rng.standard_normal(3)
            quat = rng.standard_normal(4)
            q[adr + 3 : adr + 7] = quat / np.linalg.norm(quat)
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            axis = rng.standard_normal(3)
            angle = rng.uniform(0.0, 1.0)
            quat = np.concatenate(
                [[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)]
            )
            q[adr : adr + 4] = quat
        elif model.jnt_limited[j]:
            lo, hi = model.jnt_range[j]
            q[adr] = rng.uniform(lo, hi)
        else:
            q[adr] = q0[adr] + rng.uniform(-1.0, 1.0)
    return q


def random_rotation(rng: np.random.Generator, angle: float | None = None) -> mink.SO3:
    """A seeded random rotation (of ``angle`` [rad] about a random axis when given)."""
    if angle is None:
        quat = rng.standard_normal(4)
        return mink.SO3(wxyz=quat / np.linalg.norm(quat))
    axis = rng.standard_normal(3)
    return mink.SO3.exp(angle * axis / np.linalg.norm(axis))


def random_targets(
    levels: Sequence[Sequence[Any]], cfg: mink.Configuration, rng: np.random.Generator, step: int
) -> None:
    """New targets for every task: frame poses moved by random translations and
    rotations (every third step within 1e-6 rad of a half turn, or exactly a half turn),
    the CoM moved, the posture a random configuration."""
    for level in levels:
        for task in level:
            if isinstance(task, mink.FrameTask):
                pose = cfg.get_transform_frame_to_world(task.frame_name, task.frame_type)
                angle = [None, np.pi - 1e-6, np.pi, 1e-9][step % 4]
                move = mink.SE3.from_rotation_and_translation(
                    random_rotation(rng, angle), 0.2 * rng.standard_normal(3)
                )
                task.set_target(pose @ move)
            elif isinstance(task, mink.ComTask):
                task.set_target(cfg.data.subtree_com[1] + 0.05 * rng.standard_normal(3))
            elif type(task) is mink.PostureTask:
                task.set_target(random_q(cfg.model, rng, cfg.model.qpos0))


@pytest.mark.parametrize("robot", ROBOTS)
def test_menagerie_stack_rows_are_the_generic_rows(menagerie_model, robot: str) -> None:
    model = menagerie_model(robot)
    stack = diffik.make_stack(model)
    levels = stack.levels
    assert {type(t) for lv in levels for t in lv} <= set(FAST_TYPES)
    cfg = diffik.home_configuration(model)
    stack.hold(cfg)
    builder = HierarchyBuilder(model, levels, [], keep=True)
    builder.build(cfg, DT)  # the plan: the validated (generic) path
    rng = np.random.default_rng(11)
    q0 = cfg.q.copy()
    for step in range(8):
        cfg.update(random_q(model, rng, q0))
        if step % 2:
            random_targets(levels, cfg, rng, step)
        assert_fast_rows_equal(builder, levels, cfg)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(XML)


def mjcf_levels(model: mujoco.MjModel) -> list[list[Any]]:
    """Frames of every type (by name and by id), nonuniform costs with zeros."""
    tip = mink.FrameTask(
        "tip", "site", position_cost=[1.0, 0.0, 2.0], orientation_cost=[0.5, 0.7, 0.0]
    )
    base = mink.FrameTask("base", "body", position_cost=1.0, orientation_cost=[0.0, 0.3, 0.2])
    pad_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "pad")
    pad = mink.FrameTask(
        pad_id, "geom", position_cost=0.0, orientation_cost=[1.0, 2.0, 3.0], gain=0.5
    )
    hand = mink.FrameTask("hand", "site", position_cost=[3.0, 2.0, 1.0], orientation_cost=0.0)
    com = mink.ComTask(cost=[1.0, 0.0, 0.5], gain=0.8)
    posture_cost = np.linspace(0.0, 1.0, model.nv)
    posture_cost[7] = 0.0
    posture = mink.PostureTask(model, cost=posture_cost, gain=0.3)
    damping = mink.DampingTask(model, cost=np.arange(model.nv) % 3)
    return [[tip, com], [base, pad], [hand, posture], [damping]]


def test_mjcf_frames_and_joints_rows_are_the_generic_rows(model) -> None:
    assert (model.nq, model.nv) == (7 + 4 + 1 + 1 + 1, 6 + 3 + 1 + 1 + 1)
    levels = mjcf_levels(model)
    cfg = mink.Configuration(model)
    rng = np.random.default_rng(3)
    cfg.update(random_q(model, rng, model.qpos0))
    for level in levels:
        for task in level:
            if hasattr(task, "set_target_from_configuration"):
                task.set_target_from_configuration(cfg)
    builder = HierarchyBuilder(model, levels, [], keep=True)
    builder.build(cfg, DT)
    for step in range(12):
        cfg.update(random_q(model, rng, model.qpos0))
        random_targets(levels, cfg, rng, step)
        assert_fast_rows_equal(builder, levels, cfg)


def test_changed_gains_costs_targets_and_data_between_steps(model) -> None:
    levels = mjcf_levels(model)
    (tip, com), (_base, _pad), (hand, posture), (damping,) = levels
    cfg = mink.Configuration(model)
    rng = np.random.default_rng(5)
    cfg.update(random_q(model, rng, model.qpos0))
    random_targets(levels, cfg, rng, 0)
    builder = HierarchyBuilder(model, levels, [], keep=True)
    builder.build(cfg, DT)
    assert_fast_rows_equal(builder, levels, cfg)
    rows_before = builder.hierarchy.levels[0].A.shape if builder.hierarchy else None
    # Gains and costs of the same zero pattern: the fast rows read them each step.
    tip.gain, com.gain, posture.gain, damping.gain = 0.25, 1.0, 0.9, 0.4
    tip.set_position_cost([4.0, 0.0, 0.1])
    com.set_cost([2.0, 0.0, 3.0])
    posture.cost[8:] *= 3.0
    damping.cost[1] = 5.0
    assert_fast_rows_equal(builder, levels, cfg)
    # A target changed between steps.
    tip.set_target(mink.SE3.from_translation(np.array([0.1, 0.2, 0.3])))
    com.set_target(np.array([0.5, -0.2, 0.9]))
    assert_fast_rows_equal(builder, levels, cfg)
    # A zero pattern changed: the builder plans again (more rows), then fast again.
    tip.set_orientation_cost([0.5, 0.7, 0.9])
    com.set_cost(1.0)
    posture.cost[7] = 2.0
    assert_replanned_equal(builder, levels, cfg)  # through the validated path
    assert builder.hierarchy is not None
    assert builder.hierarchy.levels[0].A.shape == (5 + 3, model.nv) != rows_before
    cfg.update(random_q(model, rng, model.qpos0))
    assert_fast_rows_equal(builder, levels, cfg)
    # A cost of no zero (all rows kept) gets one: planned again, fewer rows.
    com.set_cost([1.0, 0.0, 1.0])
    assert_replanned_equal(builder, levels, cfg)
    assert builder.hierarchy is not None
    assert builder.hierarchy.levels[0].A.shape == (5 + 2, model.nv)
    assert_fast_rows_equal(builder, levels, cfg)
    # A frame renamed: planned again on the new frame.
    hand.frame_name = "tip"
    assert_replanned_equal(builder, levels, cfg)
    assert_fast_rows_equal(builder, levels, cfg)
    # Another configuration object (another MjData) of the same model.
    other = mink.Configuration(model, random_q(model, rng, model.qpos0))
    assert_fast_rows_equal(builder, levels, other)
    assert_fast_rows_equal(builder, levels, cfg)


@pytest.mark.parametrize("which", ["frame", "com", "posture"])
def test_a_target_unset_between_steps_raises_target_not_set_with_the_label(
    model, which: str
) -> None:
    levels = mjcf_levels(model)
    (_tip, com), (_base, pad), (_hand, posture), (_damping,) = levels
    cfg = mink.Configuration(model)
    random_targets(levels, cfg, np.random.default_rng(1), 0)
    builder = HierarchyBuilder(model, levels, [], keep=True)
    builder.build(cfg, DT)
    assert_fast_rows_equal(builder, levels, cfg)
    if which == "frame":
        pad.transform_target_to_world = None
        where = "level 2, entry 2 (FrameTask)"
    elif which == "com":
        com.target_com = None
        where = "level 1, entry 2 (ComTask)"
    else:
        posture.target_q = None
        where = "level 3, entry 2 (PostureTask)"
    with pytest.raises(diffik.TargetNotSet, match=r"^" + re.escape(where)):
        builder.build(cfg, DT)


def test_a_target_never_set_raises_target_not_set_with_the_label(model) -> None:
    cfg = mink.Configuration(model)
    hand = mink.FrameTask("hand", "site", position_cost=1.0, orientation_cost=0.0)
    posture = mink.PostureTask(model, cost=1.0)
    posture.set_target_from_configuration(cfg)
    builder = HierarchyBuilder(model, [[posture], [hand]], [], keep=True)
    with pytest.raises(diffik.TargetNotSet, match=r"^level 2, entry 1 \(FrameTask\)"):
        builder.build(cfg, DT)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_a_non_finite_target_names_the_task(model) -> None:
    cfg = mink.Configuration(model)
    levels = mjcf_levels(model)
    random_targets(levels, cfg, np.random.default_rng(2), 0)
    builder = HierarchyBuilder(model, levels, [], keep=True)
    builder.build(cfg, DT)
    levels[1][0].set_target(mink.SE3.from_translation(np.array([0.0, np.nan, 0.0])))
    with pytest.raises(
        diffik.InvalidInput, match=r"^level 2, entry 1 \(FrameTask\): the task's error"
    ):
        builder.build(cfg, DT)
    levels[1][0].set_target(mink.SE3.identity())
    levels[2][1].gain = float("inf")
    with pytest.raises(
        diffik.InvalidInput, match=r"^level 3, entry 2 \(PostureTask\): the task's gain"
    ):
        builder.build(cfg, DT)


class DoubledFrameTask(mink.FrameTask):
    """A FrameTask whose error is twice mink's: a subclass keeps the generic path."""

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return 2.0 * super().compute_error(configuration)


def test_a_frame_task_subclass_takes_the_generic_path(model) -> None:
    cfg = mink.Configuration(model)
    cfg.update(random_q(model, np.random.default_rng(4), model.qpos0))
    plain = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
    doubled = DoubledFrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
    target = mink.SE3.from_translation(np.array([0.3, -0.1, 1.2]))
    plain.set_target(target)
    doubled.set_target(target)
    builder = HierarchyBuilder(model, [[doubled]], [], keep=True)
    builder.build(cfg, DT)
    for _ in range(2):
        hierarchy = builder.build(cfg, DT)
        want_a, want_b = equality_rows(doubled, cfg, DT, (0, 0))
        _plain_a, plain_b = equality_rows(plain, cfg, DT, (0, 0))
        assert np.array_equal(hierarchy.levels[0].b, want_b)
        assert np.array_equal(hierarchy.levels[0].A, want_a)
        # The override shows: b is twice the plain task's (gain 1, cost 1: b = -e).
        assert np.allclose(hierarchy.levels[0].b, 2.0 * plain_b, rtol=0, atol=1e-15)
        assert np.abs(plain_b).max() > 0.1
        cfg.update(random_q(model, np.random.default_rng(6), model.qpos0))


def test_ik_solver_builds_the_arrays_of_build_hierarchy_on_g1(menagerie_model) -> None:
    # The public doors: a kept IKSolver (fast rows after its first step) and the
    # functional build_hierarchy (a throwaway builder: the validated, generic path).
    model = menagerie_model("unitree_g1")
    stack = diffik.make_stack(model)
    cfg = diffik.home_configuration(model)
    stack.hold(cfg)
    ik = diffik.IKSolver(model, stack.levels, DT, "hdaqp", stack.limits)
    rng = np.random.default_rng(8)
    q0 = cfg.q.copy()
    for step in range(5):
        cfg.update(random_q(model, rng, q0))
        random_targets(stack.levels, cfg, rng, step)
        want = diffik.build_hierarchy(cfg, stack.levels, DT, limits=stack.limits)
        got = ik.build(cfg)
        for k, (lv_got, lv_want) in enumerate(zip(got.levels, want.levels, strict=True)):
            assert np.array_equal(lv_got.A, lv_want.A), f"step {step}, level {k + 1}"
            assert np.array_equal(lv_got.b, lv_want.b), f"step {step}, level {k + 1}"


def test_without_minks_compiled_lie_ops_a_frame_task_keeps_the_generic_path(
    model, monkeypatch: pytest.MonkeyPatch
) -> None:
    # mink computes with its Python lie groups then: the fast rows must not stand in.
    import diffik.hqp.task_rows as task_rows

    monkeypatch.setattr(task_rows, "_NATIVE", None)
    cfg = mink.Configuration(model)
    levels = mjcf_levels(model)
    random_targets(levels, cfg, np.random.default_rng(9), 1)
    builder = HierarchyBuilder(model, levels, [], keep=True)
    builder.build(cfg, DT)
    frame = levels[0][0]
    calls = []
    original = mink.FrameTask.compute_error

    def counted(self: mink.FrameTask, configuration: mink.Configuration) -> np.ndarray:
        calls.append(self)
        return original(self, configuration)

    monkeypatch.setattr(mink.FrameTask, "compute_error", counted)
    assert_replanned_equal(builder, levels, cfg)
    assert sum(c is frame for c in calls) == 2  # once for the reference, once by the build


def diffik_levels(model: mujoco.MjModel) -> list[list[Any]]:
    """diffik's own tasks on arm7: a pose, a position with a clamp and a cost with a zero,
    a planar subset of both kinds of rows, the seed's joint target with a mask, the
    masked formulation with nonuniform costs."""
    pose = VelocityTask("tip", axes="pose", gain=0.7, cost=[1.0, 2.0, 0.5, 1.0, 0.3, 0.2])
    clamped = VelocityTask("flange", axes="xyz", gain=1.0, cost=[1.0, 0.0, 3.0], max_move=0.02)
    mixed = VelocityTask("tip", axes="x y rz", gain=0.4, cost=[0.5, 1.5, 2.0])
    q_des = 0.3 * np.ones(model.nq)
    seed = JointTargetTask(model, q_des, mask=[1, 0, 1, 1, 0, 1, 1], gain=0.6, formulation="seed")
    masked = JointTargetTask(
        model,
        q_des,
        mask=[0, 1, 1, 0, 1, 0, 1],
        gain=0.9,
        cost=np.linspace(0.5, 2.0, model.nv),
        formulation="masked",
    )
    return [[pose], [clamped, mixed], [seed, masked]]


def diffik_targets(levels: Sequence[Sequence[Any]], rng: np.random.Generator, step: int) -> None:
    """New targets: positions near and far (the clamp on and off), rotations, velocities
    (the feed-forward) on every other step, joint targets."""
    for level in levels:
        for task in level:
            if isinstance(task, VelocityTask):
                task.set_target(
                    position=np.array([0.3, 0.1, 0.6]) + 0.3 * rng.standard_normal(3),
                    orientation=random_rotation(rng).as_matrix(),
                    velocity=rng.standard_normal(6) if step % 2 else None,
                )
            else:
                task.set_target(rng.uniform(-1.0, 1.0, task.model.nq))


@pytest.fixture(scope="module")
def arm7() -> mujoco.MjModel:
    return diffik.load_scene("arm7")


def test_diffik_task_rows_are_the_generic_rows(arm7) -> None:
    """diffik's VelocityTask (error, Jacobian and feed-forward) and JointTargetTask (both
    formulations) written in place: bitwise the generic path's rows over random
    configurations and targets, the clamp active and not."""
    levels = diffik_levels(arm7)
    cfg = mink.Configuration(arm7)
    rng = np.random.default_rng(4)
    diffik_targets(levels, rng, 0)
    builder = HierarchyBuilder(arm7, levels, [], keep=True)
    builder.build(cfg, DT)
    clamped = levels[1][0]
    far = 0
    for step in range(12):
        cfg.update(random_q(arm7, rng, arm7.qpos0))
        diffik_targets(levels, rng, step)
        err = np.linalg.norm(clamped.frame.position(cfg) - clamped.target_position)
        far += err > clamped.max_move
        assert_fast_rows_equal(builder, levels, cfg)
    assert far >= 6  # the clamp was on


def test_diffik_tasks_changed_between_steps(arm7) -> None:
    """Gains, costs of the same zero pattern, the clamp, the seed formulation's mask: read
    each step (fast rows, bitwise). A new mask of the masked formulation changes its rows
    and a zero cost drops one: the builder plans again, then takes the fast rows."""
    levels = diffik_levels(arm7)
    (pose,), (clamped, mixed), (seed, masked) = levels
    cfg = mink.Configuration(arm7)
    rng = np.random.default_rng(6)
    diffik_targets(levels, rng, 1)
    builder = HierarchyBuilder(arm7, levels, [], keep=True)
    builder.build(cfg, DT)
    pose.gain, mixed.gain, seed.gain = 0.2, 1.0, 0.1
    pose.cost[2] = 4.0
    seed.cost[3] = 0.25
    clamped.max_move = 1e-3
    seed.set_target(seed.q_des, mask=[0, 0, 1, 1, 1, 1, 0])
    assert_fast_rows_equal(builder, levels, cfg)
    masked.set_target(masked.q_des, mask=[1, 1, 1, 0, 1, 0, 1])  # 5 rows, not 4
    assert_replanned_equal(builder, levels, cfg)
    assert builder.hierarchy is not None
    assert builder.hierarchy.levels[2].A.shape == (7 + 5, arm7.nv)
    cfg.update(random_q(arm7, rng, arm7.qpos0))
    assert_fast_rows_equal(builder, levels, cfg)
    mixed.cost[1] = 0.0  # a zero: one row fewer
    assert_replanned_equal(builder, levels, cfg)
    assert builder.hierarchy is not None
    assert builder.hierarchy.levels[1].A.shape == (2 + 2, arm7.nv)
    assert_fast_rows_equal(builder, levels, cfg)


def test_a_velocity_task_without_its_orientation_names_the_entry(arm7) -> None:
    """A pose task whose orientation target is missing (its position set): at the plan
    (the generic path) and at a fast-rows step (white box: the target dropped after the
    plan, which the fast rows leave to the generic path), TargetNotSet with the label."""
    levels = diffik_levels(arm7)
    cfg = mink.Configuration(arm7)
    diffik_targets(levels, np.random.default_rng(7), 0)
    fresh = VelocityTask("tip", axes="pose")
    fresh.set_target(position=np.zeros(3))
    levels[1][1] = fresh
    builder = HierarchyBuilder(arm7, levels, [], keep=True)
    with pytest.raises(diffik.TargetNotSet, match=r"^level 2, entry 2 \(VelocityTask\)"):
        builder.build(cfg, DT)
    fresh.set_target(orientation=np.eye(3))
    assert_replanned_equal(builder, levels, cfg)
    assert_fast_rows_equal(builder, levels, cfg)
    fresh._r_ref = None  # no public way to unset it: the fast rows' guard, white box
    with pytest.raises(diffik.TargetNotSet, match=r"^level 2, entry 2 \(VelocityTask\)"):
        builder.build(cfg, DT)
