"""Every mink limit on models with free, ball, hinge and slide joints (issues 9 and 11).

- A ``VelocityLimit`` on a subset of the joints no longer crashes ``IKSolver`` or
  ``solve_ik``; box limits become simple bounds by DOF (``jnt_dofadr``), ``q`` read at
  the qpos address (``jnt_qposadr``), on floating-base models too.
- The rows diffik uses equal mink's own ``compute_qp_inequalities`` to round-off
  (inline MJCF and Menagerie's G1, H1, iiwa and aloha), and every limit gives a step
  within mink's rows.
- A limit built on another model is an ``InvalidInput`` naming it and both models.
- Range recovery acts only when a joint is outside its range by more than one step at
  its velocity limit takes back; the vectorized recovery equals the former loop.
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
from diffik.exceptions import SolverFailure
from diffik.hqp.box_limits import NO_BOUND, box_stack
from diffik.hqp.hard_rows import HardRows, hard_rows
from diffik.hqp.range_recovery import needs_recovery, position_rows, recover_range
from diffik.solve.fallback import check_step, violation_tolerance

#: A floating base with a limited ball joint, a hinge, a slide, an unlimited and a
#: limited hinge on a second branch: nq = 15, nv = 13.
FLOATING_XML = """
<mujoco model="floating_mix">
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.1 0.1 0.1" mass="1"/>
      <body name="upper" pos="0.15 0 0">
        <joint name="shoulder" type="ball" range="0 {ball}" limited="{limited}"/>
        <geom name="arm1" type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <body name="lower" pos="0.3 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
          <geom name="arm1b" type="capsule" fromto="0 0 0 0.25 0 0" size="0.03"/>
          <body name="slider" pos="0.25 0 0">
            <joint name="extend" type="slide" axis="1 0 0" range="-0.05 0.1"/>
            <geom name="hand" type="sphere" size="0.03"/>
            <site name="hand"/>
          </body>
        </body>
      </body>
      <body name="other" pos="-0.15 0 0">
        <joint name="yaw" type="hinge" axis="0 0 1"/>
        <joint name="tilt" type="hinge" axis="0 1 0" range="-1 1"/>
        <geom name="arm2" type="capsule" fromto="0 0 0 -0.3 0 0" size="0.03"/>
        <site name="other_tip" pos="-0.3 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

#: A 3-hinge arm with a two-finger slide gripper (nq = nv = 5), every joint limited.
GRIPPER_XML = """
<mujoco model="gripper_arm">
  <compiler angle="radian"/>
  <worldbody>
    <body name="l1">
      <joint name="j1" type="hinge" axis="0 0 1" range="-2 2"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
      <body name="l2" pos="0.3 0 0">
        <joint name="j2" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
        <body name="l3" pos="0.3 0 0">
          <joint name="j3" type="hinge" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.02"/>
          <site name="tip" pos="0.1 0 0"/>
          <body name="f1" pos="0.1 0 0">
            <joint name="finger1" type="slide" axis="0 1 0" range="0 0.04"/>
            <geom type="box" size="0.01 0.01 0.01"/>
          </body>
          <body name="f2" pos="0.1 0 0">
            <joint name="finger2" type="slide" axis="0 -1 0" range="0 0.04"/>
            <geom type="box" size="0.01 0.01 0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

DT = 0.01
RTOL, ATOL = 1e-14, 1e-15  # round-off


def floating(limited_ball: bool = True) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(
        FLOATING_XML.format(ball=0.8, limited="true" if limited_ball else "false")
    )


def gripper() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(GRIPPER_XML)


def random_q(model: mujoco.MjModel, rng: np.random.Generator, inside: float = 0.9) -> np.ndarray:
    """A configuration with every limited hinge/slide within ``inside`` of its range."""
    q = model.qpos0.copy()
    for j in range(model.njnt):
        adr, kind = model.jnt_qposadr[j], model.jnt_type[j]
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            q[adr : adr + 3] = rng.uniform(-1.0, 1.0, 3)
            quat = rng.normal(size=4)
            q[adr + 3 : adr + 7] = quat / np.linalg.norm(quat)
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            axis = rng.normal(size=3)
            angle = rng.uniform(0.1, 0.6)
            quat = np.empty(4)
            mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), angle)
            q[adr : adr + 4] = quat
        elif model.jnt_limited[j]:
            lo, hi = model.jnt_range[j]
            mid, half = (lo + hi) / 2, inside * (hi - lo) / 2
            q[adr] = rng.uniform(mid - half, mid + half)
        else:
            q[adr] = rng.uniform(-3.0, 3.0)
    return q


def minks_rows(
    cfg: mink.Configuration, limits: list[Any], dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """mink's own rows of every limit, rows with ``h = +inf`` dropped (as diffik does)."""
    gs, hs = [], []
    for lim in limits:
        con = lim.compute_qp_inequalities(cfg, dt)
        if con.G is None:
            continue
        g, h = np.asarray(con.G, dtype=float), np.asarray(con.h, dtype=float)
        keep = np.isfinite(h)
        gs.append(g[keep])
        hs.append(h[keep])
    nv = cfg.model.nv
    return (np.vstack(gs), np.concatenate(hs)) if gs else (np.zeros((0, nv)), np.zeros(0))


def reference_box(g: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lb, ub, general)`` by a loop: unit rows ``+-e_i`` bound ``dq_i``, the rest general."""
    nv = g.shape[1]
    lb, ub, general = np.full(nv, -NO_BOUND), np.full(nv, NO_BOUND), []
    for r in range(g.shape[0]):
        nz = np.flatnonzero(g[r])
        if nz.size == 1 and abs(g[r, nz[0]]) == 1.0:
            i = nz[0]
            if g[r, i] > 0:
                ub[i] = min(ub[i], h[r])
            else:
                lb[i] = max(lb[i], -h[r])
        else:
            general.append(r)
    return lb, ub, np.array(general, dtype=int)


def hinge_velocities(model: mujoco.MjModel, vmax: float = 3.0) -> dict[str, float]:
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    return {model.joint(j).name: vmax for j in range(model.njnt) if model.jnt_type[j] == hinge}


def floating_limits(model: mujoco.MjModel) -> dict[str, list[Any]]:
    """Every mink limit, alone and together, on the floating model."""
    config = mink.ConfigurationLimit(model)
    # Dict order not the dof order, ball and slide dofs included, the free joint not.
    subset = mink.VelocityLimit(model, {"tilt": 2.0, "shoulder": [1.0, 1.5, 2.0], "extend": 0.3})
    hinges = mink.VelocityLimit(model, hinge_velocities(model))
    base = mink.FreeJointVelocityLimit(model, max_linear_velocity=1.0, max_angular_velocity=2.0)
    collision = mink.CollisionAvoidanceLimit(
        model, [(["hand", "arm1b"], ["arm2"])], collision_detection_distance=2.0
    )
    return {
        "config": [config],
        "velocity-subset": [subset],
        "config+velocity-subset": [config, subset],
        "config+velocity-hinges": [config, hinges],
        "free-joint": [base],
        "config+free-joint": [config, base],
        "collision": [collision],
        "all": [config, subset, base, collision],
    }


def assert_rows_equal_minks(cfg: mink.Configuration, limits: list[Any], dt: float) -> HardRows:
    hard = hard_rows(cfg, limits, dt)
    g_ref, h_ref = minks_rows(cfg, limits, dt)
    np.testing.assert_array_equal(hard.G, g_ref)
    np.testing.assert_allclose(hard.h, h_ref, rtol=RTOL, atol=ATOL)
    lb, ub, general = reference_box(g_ref, h_ref)
    if general.size == g_ref.shape[0]:
        assert hard.box is None
    else:
        assert hard.box is not None
        np.testing.assert_allclose(hard.box[0], lb, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(hard.box[1], ub, rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(hard.general, general)
    return hard


# The crash and the box path. -------------------------------------------------------------


def test_a_velocity_limit_on_some_joints_solves_instead_of_crashing() -> None:
    """Issue 9: ``ValueError: The truth value of an array ...`` from ``stack_of``."""
    model = gripper()
    cfg = mink.Configuration(model, np.array([0.3, -0.5, 0.8, 0.01, 0.02]))
    vmax = 1.5
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, hinge_velocities(model, vmax)),
    ]
    tip = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=0.0)
    target = cfg.get_transform_frame_to_world("tip", "site")
    tip.set_target(mink.SE3.from_translation(np.array([0.2, 0.1, 0.0])) @ target)
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target_from_configuration(cfg)
    levels: list[list[Any]] = [[tip], [posture]]
    stack = box_stack(limits, model)
    assert stack is not None and not stack.full  # the box path, not general rows
    solver = diffik.IKSolver(model, levels, DT, limits=limits)
    v = solver.solve_v(cfg)
    v_fn = diffik.solve_ik(cfg, levels, DT, limits=limits)
    np.testing.assert_allclose(v, v_fn, atol=1e-9)
    assert np.abs(v[:3]).max() == pytest.approx(vmax, rel=1e-6)  # the hinges at 1.5 rad/s
    g, h = minks_rows(cfg, limits, DT)
    assert np.max(g @ (v * DT) - h) <= violation_tolerance("hdaqp")
    hierarchy = solver.build(cfg)
    assert hierarchy.box is not None and hierarchy.general is not None
    assert not hierarchy.general.size


def test_only_a_velocity_limit_on_the_hinges_leaves_the_fingers_unbounded() -> None:
    model = gripper()
    cfg = mink.Configuration(model)
    limits = [mink.VelocityLimit(model, {"j3": 1.0, "j1": 2.0})]  # not in dof order
    hard = assert_rows_equal_minks(cfg, limits, DT)
    assert hard.box is not None
    np.testing.assert_array_equal(hard.box[1], [2.0 * DT, NO_BOUND, 1.0 * DT, NO_BOUND, NO_BOUND])
    np.testing.assert_array_equal(hard.box[0], -hard.box[1])
    # Infinite bounds keep the step check finite: a finite step passes, NaN fails.
    posture = mink.PostureTask(model, cost=1.0)
    posture.set_target_from_configuration(cfg)
    built = diffik.build_hierarchy(cfg, [[posture]], DT, limits)
    check_step(built, np.full(5, 0.005), "hdaqp")
    with pytest.raises(SolverFailure, match="non-finite step"):
        check_step(built, np.full(5, np.nan), "hdaqp")
    with pytest.raises(SolverFailure):
        check_step(built, np.array([0.0, 0.0, 0.02, 0.0, 0.0]), "hdaqp")  # 2 x v_max dt


@pytest.mark.parametrize("limited_ball", [False, True])
def test_floating_base_box_rows_equal_minks(limited_ball: bool) -> None:
    model = floating(limited_ball)
    assert (model.nq, model.nv) == (15, 13)
    cfg = mink.Configuration(model)
    rng = np.random.default_rng(4)
    for name, limits in floating_limits(model).items():
        only_boxes = name in ("velocity-subset", "config+velocity-hinges", "config+velocity-subset")
        only_boxes = only_boxes or (name == "config" and not limited_ball)
        only_boxes = only_boxes and not (limited_ball and "config" in name)
        assert (box_stack(limits, model) is not None) == only_boxes, name
        for dt in (0.01, 0.002):
            cfg.update(random_q(model, rng))
            hard = assert_rows_equal_minks(cfg, limits, dt)
            if only_boxes:
                assert not hard.general.size, name


def test_the_box_of_a_floating_base_reads_q_at_the_qpos_address() -> None:
    model = floating(limited_ball=False)
    cfg = mink.Configuration(model)
    q = model.qpos0.copy()
    q[model.jnt_qposadr[model.joint("elbow").id]] = 1.2  # 0.3 rad below the upper limit
    q[model.jnt_qposadr[model.joint("extend").id]] = -0.04  # 0.01 m above the lower limit
    cfg.update(q)
    hard = hard_rows(cfg, [mink.ConfigurationLimit(model, gain=0.5)], DT)
    assert hard.box is not None
    lb, ub = hard.box
    elbow, extend = (
        model.jnt_dofadr[model.joint("elbow").id],
        model.jnt_dofadr[model.joint("extend").id],
    )
    assert (elbow, extend) == (9, 10)  # dof addresses, not qpos addresses (10 and 11)
    assert ub[elbow] == pytest.approx(0.5 * 0.3, rel=1e-12)
    assert lb[extend] == pytest.approx(-0.5 * 0.01, rel=1e-12)
    assert np.all(ub[:9] == NO_BOUND) and np.all(lb[:9] == -NO_BOUND)  # free joint and ball


# Every limit through every entry point. ----------------------------------------------------


@pytest.mark.parametrize("case", list(floating_limits(floating())))
def test_every_mink_limit_gives_a_step_within_minks_rows(case: str) -> None:
    model = floating()
    limits = floating_limits(model)[case]
    rng = np.random.default_rng(11)
    cfg = mink.Configuration(model, random_q(model, rng))
    hand = mink.FrameTask("hand", "site", position_cost=1.0, orientation_cost=0.0)
    hand.set_target(
        mink.SE3.from_translation(np.array([0.3, -0.2, 0.4]))
        @ cfg.get_transform_frame_to_world("hand", "site")
    )
    other = mink.FrameTask("other_tip", "site", position_cost=1.0, orientation_cost=0.0)
    other.set_target_from_configuration(cfg)
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target_from_configuration(cfg)
    levels: list[list[Any]] = [[hand], [other], [posture]]
    solver = diffik.IKSolver(model, levels, DT, limits=limits)
    tol = violation_tolerance("hdaqp")
    for _ in range(5):
        g, h = minks_rows(cfg, limits, DT)
        v = solver.solve_v(cfg)
        v_fn = diffik.solve_ik(cfg, levels, DT, limits=limits)
        assert np.all(np.isfinite(v))
        np.testing.assert_allclose(v, v_fn, atol=1e-8)
        assert g.shape[0] == 0 or np.max(g @ (v * DT) - h) <= tol
        cfg.integrate_inplace(v, DT)


# A limit built on another model. ------------------------------------------------------------


def test_a_limit_built_on_another_model_names_the_limit_and_both_models() -> None:
    model_a, model_b = floating(), gripper()
    cfg_b = mink.Configuration(model_b)
    posture = mink.PostureTask(model_b, cost=1.0)
    posture.set_target_from_configuration(cfg_b)
    levels = [[posture]]
    both = r"nq = 15, nv = 13, 'floating_mix'.*nq = 5, nv = 5, 'gripper_arm'"
    cases = [
        (mink.ConfigurationLimit(model_a), r"limit 2 \(ConfigurationLimit\).*" + both),
        (mink.VelocityLimit(model_a, {"tilt": 1.0}), r"limit 2 \(VelocityLimit\).*nv = 13\)"),
        (
            mink.FreeJointVelocityLimit(model_a, max_angular_velocity=1.0),
            r"limit 2 \(FreeJointVelocityLimit\).*nv = 13\)",
        ),
        (
            mink.CollisionAvoidanceLimit(model_a, [(["hand"], ["arm2"])]),
            r"limit 2 \(CollisionAvoidanceLimit\).*" + both,
        ),
    ]
    for foreign, message in cases:
        limits = [mink.ConfigurationLimit(model_b), foreign]
        calls = [
            lambda lim=limits: diffik.solve_ik(cfg_b, levels, DT, limits=lim),
            lambda lim=limits: diffik.build_hierarchy(cfg_b, levels, DT, lim),
            lambda lim=limits: diffik.IKSolver(model_b, levels, DT, limits=lim),
        ]
        for call in calls:
            with pytest.raises(diffik.InvalidInput, match=message):
                call()


def test_a_task_built_on_another_model_names_the_task_and_both_models() -> None:
    """mink's PostureTask of another model failed inside MuJoCo (``TypeError: qpos1 should
    be of size nq``); every task that records its model is checked when the builder is made."""
    model_a, model_b = floating(), gripper()
    cfg_b = mink.Configuration(model_b)
    posture_a = mink.PostureTask(model_a, cost=1.0)
    posture_a.set_target_from_configuration(mink.Configuration(model_a))
    both = r"\(nq = 15, nv = 13\) than the configuration's \(nq = 5, nv = 5, 'gripper_arm'\)"
    named = r"\(nq = 15, nv = 13, 'floating_mix'\) than the configuration's \(nq = 5, nv = 5"
    cases = [
        (posture_a, r"level 2, entry 1 \(PostureTask\) was built on another model " + both),
        (mink.DampingTask(model_a, cost=1.0), r"level 2, entry 1 \(DampingTask\) .*" + both),
        (
            mink.DofFreezingTask(model_a, dof_indices=[6]),
            r"level 2, entry 1 \(DofFreezingTask\) was built on another model \(nv = 13\)",
        ),
        (
            diffik.JointTargetTask(diffik.load_scene("planar3"), np.zeros(3)),
            r"level 2, entry 1 \(JointTargetTask\) was built on another model \(nq = 3, nv = 3, "
            r"'planar3'\)",
        ),
        (  # the same sizes: accepted (only the sizes are compared)
            diffik.JointTargetTask(
                mujoco.MjModel.from_xml_string(GRIPPER_XML.replace("gripper_arm", "twin")),
                np.zeros(5),
            ),
            None,
        ),
    ]
    own = mink.PostureTask(model_b, cost=1.0)
    own.set_target_from_configuration(cfg_b)
    for foreign, message in cases:
        levels = [[own], [foreign]]
        calls = [
            lambda lv=levels: diffik.solve_ik(cfg_b, lv, DT),
            lambda lv=levels: diffik.build_hierarchy(cfg_b, lv, DT),
            lambda lv=levels: diffik.IKSolver(model_b, lv, DT),
        ]
        for call in calls:
            if message is None:
                call()
                continue
            with pytest.raises(diffik.InvalidInput, match=message + "|" + named):
                call()
            with pytest.raises(diffik.InvalidInput, match="build the task on the model you solve"):
                call()


def test_a_task_that_fails_inside_mujoco_is_named_at_the_first_build_and_later() -> None:
    """A task raising a TypeError (MuJoCo's, say) is an InvalidInput naming it, whether at
    the first build or at a later step of a kept solver (planned again, then named)."""

    class Fragile(mink.Task):
        broken = False

        def __init__(self) -> None:
            super().__init__(cost=np.ones(2), gain=1.0)

        def compute_error(self, configuration: Any) -> np.ndarray:
            if self.broken:
                raise TypeError("qpos1 should be of size nq")
            return np.zeros(2)

        def compute_jacobian(self, configuration: Any) -> np.ndarray:
            return np.ones((2, configuration.model.nv))

    model = gripper()
    cfg = mink.Configuration(model)
    message = (
        r"level 1, entry 1 \(Fragile\): compute_error or compute_jacobian failed \(TypeError: "
        r"qpos1 should be of size nq\) on the configuration's model \(nq = 5, nv = 5, "
        r"'gripper_arm'\); was it built on another model\?"
    )
    task = Fragile()
    solver = diffik.IKSolver(model, [[task]], DT)
    assert np.array_equal(solver.solve_v(cfg), np.zeros(5))  # e = 0: no motion
    task.broken = True
    with pytest.raises(diffik.InvalidInput, match=message):
        solver.solve_v(cfg)
    with pytest.raises(diffik.InvalidInput, match=message):
        diffik.solve_ik(cfg, [[task]], DT)


def test_a_cached_limit_list_is_checked_against_each_new_model() -> None:
    model_a, model_b = floating(limited_ball=False), gripper()
    limits = [mink.ConfigurationLimit(model_a), mink.VelocityLimit(model_a, {"tilt": 1.0})]
    cfg_a = mink.Configuration(model_a)
    assert hard_rows(cfg_a, limits, DT).box is not None  # the stack is now cached
    with pytest.raises(diffik.InvalidInput, match=r"limit 1 \(ConfigurationLimit\) was built"):
        hard_rows(mink.Configuration(model_b), limits, DT)
    mixed = [*limits, mink.FreeJointVelocityLimit(model_a, max_angular_velocity=1.0)]
    assert hard_rows(cfg_a, mixed, DT).general.size == 0  # the angular rows are unit rows
    with pytest.raises(diffik.InvalidInput, match=r"limit 1 \(ConfigurationLimit\) was built"):
        hard_rows(mink.Configuration(model_b), mixed, DT)


def test_a_limit_that_fails_inside_mink_is_named() -> None:
    class Broken(mink.Limit):
        def compute_qp_inequalities(self, configuration: Any, dt: float) -> Any:
            raise TypeError("qpos1 should be of size nq")

    model = gripper()
    cfg = mink.Configuration(model)
    with pytest.raises(
        diffik.InvalidInput,
        match=r"limit 1 \(Broken\): compute_qp_inequalities failed \(TypeError: qpos1 should "
        r"be of size nq\) on the configuration's model \(nq = 5, nv = 5, 'gripper_arm'\)",
    ):
        hard_rows(cfg, [Broken()], DT)


# Range recovery. ---------------------------------------------------------------------------


def loop_recovery(hard: HardRows, limits: list[Any]) -> np.ndarray:
    """The former Python-loop clip of the position rows (the reference)."""
    g, h = hard.G, np.array(hard.h, dtype=float)
    nv = g.shape[1]
    single = np.count_nonzero(g, axis=1) == 1
    dof = np.argmax(np.abs(g), axis=1)
    coef = g[np.arange(g.shape[0]), dof]
    pos = position_rows(hard, limits)
    lo, hi = np.full(nv, -np.inf), np.full(nv, np.inf)
    for r in np.flatnonzero(single & ~pos):
        bound = h[r] / coef[r]
        if coef[r] > 0:
            hi[dof[r]] = min(hi[dof[r]], bound)
        else:
            lo[dof[r]] = max(lo[dof[r]], bound)
    for r in np.flatnonzero(single & pos):
        edge = lo[dof[r]] if coef[r] > 0 else hi[dof[r]]
        if np.isfinite(edge):
            h[r] = max(h[r], coef[r] * edge)
    return h


@pytest.mark.parametrize("with_general", [False, True])
def test_recovery_acts_only_beyond_one_step_at_the_velocity_limit(with_general: bool) -> None:
    model = floating(limited_ball=False)
    vmax, gain = 2.0, 0.95
    limits: list[Any] = [
        mink.ConfigurationLimit(model, gain=gain),
        mink.VelocityLimit(model, hinge_velocities(model, vmax)),
    ]
    if with_general:  # general rows too: the vectorized clip decides, not the box
        limits.append(mink.FreeJointVelocityLimit(model, max_linear_velocity=1.0))
    cfg = mink.Configuration(model)
    elbow_q = model.jnt_qposadr[model.joint("elbow").id]
    elbow = model.jnt_dofadr[model.joint("elbow").id]
    tolerance = vmax * DT / gain  # [rad] what one step at v_max takes back
    for excess, acts in [(0.0, False), (1e-12, False), (0.9 * tolerance, False), (0.2, True)]:
        q = model.qpos0.copy()
        q[elbow_q] = 1.5 + excess  # at (or beyond) the upper limit
        cfg.update(q)
        hard = hard_rows(cfg, limits, DT)
        assert needs_recovery(hard, limits) is acts
        fixed = recover_range(hard, limits)
        assert (fixed is not hard) is acts
        np.testing.assert_array_equal(fixed.h, loop_recovery(hard, limits))
        assert fixed.box is not None
        lb, ub = fixed.box
        assert lb[elbow] <= ub[elbow]
        if acts:
            assert ub[elbow] == pytest.approx(-vmax * DT, rel=1e-12)  # back at v_max


def test_recovery_equals_the_loop_on_random_rows() -> None:
    model = floating(limited_ball=True)  # ball rows: general rows among the position rows
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, {"tilt": 2.0, "shoulder": [1.0, 1.5, 2.0], "extend": 0.3}),
    ]
    cfg = mink.Configuration(model)
    rng = np.random.default_rng(5)
    changed = 0
    for _ in range(20):
        q = random_q(model, rng, inside=1.6)  # some joints far outside their range
        cfg.update(q)
        hard = hard_rows(cfg, limits, DT)
        fixed = recover_range(hard, limits)
        np.testing.assert_array_equal(fixed.h, loop_recovery(hard, limits))
        changed += fixed is not hard
        if fixed.box is not None:
            lb, ub = fixed.box
            assert np.all(lb <= ub)
    assert 0 < changed < 20


def _menagerie(name: str) -> Any:
    mm = pytest.importorskip("mujoco_menagerie")
    root = os.environ.get("MENAGERIE_ROOT")
    if not root or not (Path(root) / name).is_dir():
        pytest.skip(f"{name} not in MENAGERIE_ROOT ({root!r}); set it to a local Menagerie tree")
    return mm.get(name)


MENAGERIE = {
    "unitree_g1": "stand",
    "unitree_h1": "stand",
    "kuka_iiwa_14": "home",
    "aloha": "neutral_pose",
}


@pytest.mark.parametrize("name", list(MENAGERIE))
def test_menagerie_box_rows_equal_minks(name: str) -> None:
    model = _menagerie(name).model("scene")
    cfg = mink.Configuration(model)
    cfg.update_from_keyframe(MENAGERIE[name])
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, hinge_velocities(model))]
    stack = box_stack(limits, model)
    assert stack is not None  # simple bounds, floating base or not
    rng = np.random.default_rng(6)
    for _ in range(3):
        hard = assert_rows_equal_minks(cfg, limits, DT)
        assert not hard.general.size and hard.box is not None
        cfg.update(random_q(model, rng))


def test_aloha_collision_avoidance_keeps_the_joint_bounds_as_a_box() -> None:
    model = _menagerie("aloha").model("scene")
    cfg = mink.Configuration(model)
    cfg.update_from_keyframe("neutral_pose")
    left = [model.geom(g).name for g in range(model.ngeom) if model.geom(g).name.startswith("left")]
    right = [
        model.geom(g).name for g in range(model.ngeom) if model.geom(g).name.startswith("right")
    ]
    if not left or not right:
        left = [g for g in range(model.ngeom) if "left" in model.body(model.geom_bodyid[g]).name]
        right = [g for g in range(model.ngeom) if "right" in model.body(model.geom_bodyid[g]).name]
    collision = mink.CollisionAvoidanceLimit(
        model, [(left, right)], collision_detection_distance=1.0
    )
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, hinge_velocities(model)),
        collision,
    ]
    hard = assert_rows_equal_minks(cfg, limits, DT)
    assert hard.general.size > 0  # the collision rows
    assert hard.box is not None and np.isfinite(hard.box[1]).sum() > 0


def test_a_g1_run_resting_on_its_limits_never_recovers() -> None:
    model = _menagerie("unitree_g1").model("scene")
    cfg = mink.Configuration(model)
    cfg.update_from_keyframe("stand")
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, hinge_velocities(model))]
    posture = mink.PostureTask(model, cost=1.0)
    target = cfg.q.copy()
    hinge_q = model.jnt_qposadr[1:]
    target[hinge_q] = model.jnt_range[1:, 1] + 0.5  # every joint pushed past its upper limit
    posture.set_target(target)
    solver = diffik.IKSolver(model, [[posture]], DT, limits=limits)
    resting = 0
    for _ in range(60):
        hard = hard_rows(cfg, limits, DT)
        assert not needs_recovery(hard, limits)
        assert recover_range(hard, limits) is hard
        cfg.integrate_inplace(solver.solve_v(cfg), DT)
        q = cfg.q[hinge_q]
        resting += int(np.sum(np.abs(q - model.jnt_range[1:, 1]) < 1e-9))
        assert np.max(q - model.jnt_range[1:, 1]) <= 1e-6
    assert resting > 0  # joints did reach and rest on their limits
