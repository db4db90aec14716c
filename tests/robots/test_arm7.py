"""The 7-DOF arm scene: structure, units, proportions, limits, home pose, tasks on it."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.tasks import VelocityTask
from tests.helpers.fd import fd_jacobian

DEG = np.pi / 180.0
# The specification (an iiwa 14 kind of arm), in degrees as the data sheets give it.
RANGES_DEG = [170, 120, 170, 120, 170, 120, 175]
VMAX_DEG_S = [85, 85, 100, 75, 130, 135, 135]
AXES = ["z", "y", "z", "y", "z", "y", "z"]
HOME = [0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0]
# Base to shoulder, shoulder to elbow, elbow to wrist [m]; tip 0.15 m past the wrist.
SHOULDER_Z, ELBOW_Z, WRIST_Z, TIP_Z = 0.36, 0.78, 1.18, 1.33
UNIT = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return diffik.load_scene("arm7")


def test_seven_hinges_with_alternating_axes_and_radian_ranges(model) -> None:
    assert model.nq == model.nv == model.njnt == 7
    for j in range(7):
        assert model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_limited[j]
        np.testing.assert_array_equal(model.jnt_axis[j], UNIT[AXES[j]])
    # Radians: +-170 deg is +-2.967 rad (a degree-read MJCF would hold +-0.0518).
    np.testing.assert_allclose(
        model.jnt_range, [[-r * DEG, r * DEG] for r in RANGES_DEG], rtol=0, atol=1e-9
    )


def test_velocity_limits_read_back_in_radians_per_second(model) -> None:
    limit = diffik.velocity_limit(model)
    np.testing.assert_allclose(limit.limit, np.array(VMAX_DEG_S) * DEG, atol=1e-9)


def test_proportions_of_the_zero_pose(model) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    anchors = data.xanchor  # World positions of the joint axes.
    np.testing.assert_allclose(anchors[:, :2], 0.0, atol=1e-12)  # Straight up.
    np.testing.assert_allclose(anchors[[1, 3, 5], 2], [SHOULDER_Z, ELBOW_Z, WRIST_Z], atol=1e-9)
    np.testing.assert_allclose(data.site("tip").xpos, [0.0, 0.0, TIP_Z], atol=1e-9)
    np.testing.assert_allclose(data.site("flange").xpos[2] - WRIST_Z, 0.126, atol=1e-9)
    # The zero pose is singular (the iiwa's straight-up pose): rank below 6.
    jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
    mujoco.mj_jacSite(model, data, jp, jr, model.site("tip").id)
    assert np.linalg.matrix_rank(np.vstack([jp, jr]), tol=1e-9) < 6


def test_home_keyframe_is_inside_the_limits_and_not_singular(model) -> None:
    configuration = mink.Configuration(model)
    configuration.update_from_keyframe("home")
    np.testing.assert_allclose(configuration.q, HOME)
    lo, hi = model.jnt_range.T
    assert np.all(configuration.q > lo) and np.all(configuration.q < hi)
    configuration.check_limits()  # mink raises if a joint is out of range.
    jac = np.zeros((6, 7))
    mujoco.mj_jacSite(model, configuration.data, jac[:3], jac[3:], model.site("tip").id)
    sigma = np.linalg.svd(jac, compute_uv=False)
    assert sigma.size == 6 and sigma[-1] > 0.1, sigma  # Full pose rank, well conditioned.


def test_mass_actuators_and_physics_settings(model) -> None:
    total = mujoco.mj_getTotalmass(model)
    assert 20.0 <= total <= 40.0, total
    assert np.all(model.body_mass[1:] > 0)
    np.testing.assert_allclose(model.opt.gravity, [0.0, 0.0, -9.81])
    assert model.nu == 7
    for a in range(7):
        assert model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        assert model.actuator_trnid[a, 0] == a
        np.testing.assert_allclose(model.actuator_ctrlrange[a], model.jnt_range[a])
        assert model.actuator_gainprm[a, 0] > 0  # Position servo: force = kp (ctrl - q) ...
        assert model.actuator_biasprm[a, 1] == -model.actuator_gainprm[a, 0]
        assert model.actuator_biasprm[a, 2] < 0  # ... - kv qdot.
    assert np.all(model.dof_damping > 0) and np.all(model.dof_armature > 0)
    assert np.all(model.geom_contype[model.geom_bodyid > 0] == 0)  # No self-collision.
    assert model.ncam >= 1 and model.nlight >= 1


def test_servos_hold_home_and_track_a_step_under_gravity(model) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(500):  # 0.5 s holding home.
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos, HOME, atol=1e-3)
    target = np.array(HOME) + 0.2
    data.ctrl[:] = target
    for _ in range(1500):  # 1.5 s after a 0.2 rad step on every joint.
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos, target, atol=1e-3)
    assert np.abs(data.qvel).max() < 1e-2


def test_pose_tasks_on_arm7_agree_with_finite_differences(model) -> None:
    rng = np.random.default_rng(7)
    configuration = mink.Configuration(model)
    configuration.update_from_keyframe("home")
    goal = mink.Configuration(model)
    goal.update(configuration.q + rng.uniform(-0.4, 0.4, 7))
    frame_task = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
    frame_task.set_target_from_configuration(goal)
    pose_task = VelocityTask("tip", axes="pose")
    pose_task.set_target_from_configuration(goal)
    configuration.update(configuration.q + rng.uniform(-0.1, 0.1, 7))
    for task in (frame_task, pose_task):
        jac = task.compute_jacobian(configuration)
        assert jac.shape == (6, 7)
        assert np.linalg.matrix_rank(jac, tol=1e-6) == 6
        np.testing.assert_allclose(jac, fd_jacobian(task.compute_error, configuration), atol=1e-7)
    # Both are zero at the goal; the world-frame position rows are p - p_ref.
    np.testing.assert_allclose(
        pose_task.compute_error(configuration)[:3],
        configuration.data.site("tip").xpos - goal.data.site("tip").xpos,
        atol=1e-12,
    )
