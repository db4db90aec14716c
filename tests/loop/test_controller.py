"""The controller: one step against the closed form, gains, limits, the servo driver."""

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.loop.controller import DEFAULT_DT, Controller, seed_levels
from diffik.loop.simulation import ServoDriver
from diffik.loop.trajectories import FixedTarget, JointTarget
from diffik.scenes import default_limits, has_velocity_limits
from diffik.seed import reference as seed

#: The seed's exact fixed point (diffik.seed.reference).
Q_STAR = np.array(seed.FIXED_POINT)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return diffik.load_scene("planar3")


def seed_controller(model: mujoco.MjModel, **kwargs) -> tuple[Controller, object, object]:
    tip, joints = seed_levels(model)
    controller = Controller(model, [[tip], [joints]], **kwargs)
    controller.bind(tip, FixedTarget([3.0, 3.0]))
    controller.bind(joints, JointTarget(np.zeros(3), np.ones(3)))
    return controller, tip, joints


def test_seed_levels_turn_a_rate_into_a_per_step_gain(model) -> None:
    tip, joints = seed_levels(model, dt=0.002, rate=25.0)
    assert tip.gain == pytest.approx(0.05) and joints.gain == pytest.approx(0.05)
    assert tip.axes == "xy" and tip.max_move == 2.0
    assert joints.formulation == "seed"
    with pytest.raises(diffik.InvalidInput, match=r"rate \* dt must be at most 1.*2000.0"):
        seed_levels(model, dt=0.001, rate=2000.0)
    with pytest.raises(diffik.InvalidInput, match=r"rate must be positive and finite \[1/s\]"):
        seed_levels(model, rate=-1.0)
    with pytest.raises(diffik.InvalidInput, match="dt must be a positive finite number"):
        seed_levels(model, dt=0.0)


def test_default_limits_add_the_scene_velocity_limit(model) -> None:
    limits = default_limits(model)
    assert [type(lim).__name__ for lim in limits] == ["ConfigurationLimit", "VelocityLimit"]
    np.testing.assert_allclose(limits[1].limit, [3.14159] * 3)
    bare = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="a" range="-1 1"/><geom size="0.1"/>'
        '<site name="tip"/></body></worldbody></mujoco>'
    )
    assert not has_velocity_limits(bare)
    assert [type(lim).__name__ for lim in default_limits(bare)] == ["ConfigurationLimit"]


def test_one_step_reads_mjdata_and_equals_the_seed_closed_form(model) -> None:
    """Near the target no limit is active: v = (g J+ clamp(dx) + P g M (q_des - q)) / dt."""
    controller, _, _ = seed_controller(model)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        data.qpos[:] = Q_STAR + rng.normal(scale=0.05, size=3)
        rec = controller.step(data, t=0.25)
        np.testing.assert_array_equal(rec.q, data.qpos)
        assert rec.t == 0.25 and rec.backend == "hdaqp" and rec.fallback is None
        # The seed's formula, from MuJoCo's Jacobian on an independent MjData.
        probe = mujoco.MjData(model)
        probe.qpos[:] = data.qpos
        mujoco.mj_kinematics(model, probe)
        mujoco.mj_comPos(model, probe)
        jac = np.zeros((3, 3))
        mujoco.mj_jacSite(model, probe, jac, None, 0)
        j = jac[:2]
        dx = np.array([3.0, 3.0]) - probe.site_xpos[0, :2]
        gain = 10.0 * DEFAULT_DT
        j_pinv = np.linalg.pinv(j)
        dq = gain * j_pinv @ dx + (np.eye(3) - j_pinv @ j) @ (gain * (0.0 - data.qpos))
        assert np.abs(dq).max() < np.pi * DEFAULT_DT  # the velocity limit is inactive
        np.testing.assert_allclose(rec.v, dq / DEFAULT_DT, atol=1e-9)
        np.testing.assert_allclose(rec.tip_position, probe.site_xpos[0], atol=1e-14)
        assert rec.active_limits == ()
        assert rec.level_residuals[0] < 1e-9  # hdaqp primal tolerance 1e-10 [rad]
        # Level 2's residual is the part of g M (q_des - q) outside the null space.
        b2 = gain * (0.0 - data.qpos)
        np.testing.assert_allclose(rec.level_residuals[1], np.linalg.norm(dq - b2), rtol=1e-7)
        assert rec.target is not None
        np.testing.assert_array_equal(rec.target.position, [3.0, 3.0, 0.0])


def test_near_the_singular_start_the_velocity_limit_caps_the_step(model) -> None:
    """At q = 0 the x row of J vanishes; just off it the pseudo-inverse step is huge."""
    controller, _, _ = seed_controller(model)
    data = mujoco.MjData(model)
    rec0 = controller.step(data, t=0.0)
    assert rec0.active_limits == ()  # only the y motion is possible at the singularity
    data.qpos[:] = 1e-3
    rec = controller.step(data, t=0.0)
    assert "VelocityLimit" in rec.active_limits
    vmax = 3.14159
    assert np.abs(rec.v).max() <= vmax * (1 + 1e-9)
    assert np.abs(rec.v).max() >= vmax * (1 - 1e-9)
    # Without the velocity limit the same step is two orders of magnitude larger.
    tip, joints = seed_levels(model)
    tip.set_target(position=[3.0, 3.0, 0.0])
    cfg = mink.Configuration(model, data.qpos.copy())
    free = diffik.solve_ik(cfg, [[tip], [joints]], DEFAULT_DT, limits=[])
    assert np.abs(free).max() > 100 * vmax


def test_step_matches_solve_ik_result_with_the_same_limits(model) -> None:
    controller, tip, joints = seed_controller(model, solver="daqp")
    data = mujoco.MjData(model)
    data.qpos[:] = [0.4, -0.9, 1.2]
    rec = controller.step(data, t=0.0)
    cfg = mink.Configuration(model, data.qpos.copy())
    ref = diffik.solve_ik_result(cfg, [[tip], [joints]], DEFAULT_DT, "daqp", controller.limits)
    np.testing.assert_allclose(rec.v, ref.v, atol=1e-12)
    assert rec.level_residuals == pytest.approx(ref.level_residuals, abs=1e-12)


def test_controller_refuses_bad_frames_and_bindings(model) -> None:
    tip, joints = seed_levels(model)
    with pytest.raises(diffik.UnknownFrame, match="unknown site 'hand': the model's sites are tip"):
        Controller(model, [[tip], [joints]], frame="hand")
    controller = Controller(model, [[tip], [joints]])
    with pytest.raises(diffik.InvalidInput, match=r"trajectory must be a diffik\.loop\.traj"):
        controller.bind(tip, [3.0, 3.0])  # type: ignore[arg-type]
    with pytest.raises(diffik.UnknownSolver, match="unknown solver 'nope'"):
        Controller(model, [[tip], [joints]], solver="nope")


def test_a_binding_that_would_set_the_wrong_target_is_refused(model) -> None:
    """Before, a JointTarget bound to the tip set the tip's position to the joint values
    and ran; a task outside the levels was bound and never solved for; a circle on the
    joint task failed mid-run inside set_target."""
    tip, joints = seed_levels(model)
    controller = Controller(model, [[tip], [joints]])
    with pytest.raises(
        diffik.InvalidInput,
        match=r"a joint trajectory \(JointTarget\) sets "
        r"the targets of a diffik\.JointTargetTask, got VelocityTask\('tip'",
    ):
        controller.bind(tip, JointTarget(np.zeros(3)))
    circle = diffik.CircleTrajectory([6.0, 0.0], 2.0, 4.0)
    with pytest.raises(
        diffik.InvalidInput,
        match=r"a Cartesian trajectory \(CircleTrajectory\)"
        r" sets the target of a diffik\.VelocityTask or a mink\.FrameTask, got "
        r"JointTargetTask",
    ):
        controller.bind(joints, circle)
    stranger = diffik.VelocityTask("tip")
    with pytest.raises(
        diffik.InvalidInput,
        match=r"cannot bind VelocityTask\('tip'.*: it is not "
        r"in the controller's levels",
    ):
        controller.bind(stranger, FixedTarget([3.0, 3.0]))
    with pytest.raises(
        diffik.InvalidInput,
        match=r"JointTarget gives q_des of shape \(5,\): "
        r"expected q_des \(3,\) and a mask \(3,\)",
    ):
        controller.bind(joints, JointTarget(np.zeros(5)))
    waypoints = diffik.JointWaypoints([0.0, 1.0], np.zeros((2, 4)), mask=np.ones(4))
    with pytest.raises(
        diffik.InvalidInput,
        match=r"q_des of shape \(4,\) and a mask of shape "
        r"\(4,\): expected q_des \(3,\) and a mask \(3,\)",
    ):
        controller.bind(joints, waypoints)
    assert controller._cartesian == [] and controller._joint == []  # nothing was bound
    frame = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=0.0)
    mixed = Controller(model, [[frame], [joints]])
    mixed.bind(frame, FixedTarget([3.0, 3.0]))  # a mink.FrameTask takes a Cartesian one
    mixed.bind(joints, JointTarget(np.zeros(3), np.ones(3)))
    assert [t for t, _ in mixed._cartesian] == [frame] and [t for t, _ in mixed._joint] == [joints]


def test_servo_driver_reads_position_servos(model) -> None:
    driver = ServoDriver(model)
    assert driver.kinds == ["position"] * 3
    # The scene's kp 1e5, kv 100 and joint damping 1000: lead (kv + d) / kp.
    np.testing.assert_allclose(driver.lead, (100.0 + 1000.0) / 1e5)
    data = mujoco.MjData(model)
    data.qpos[:] = [0.1, 3.49, -0.2]
    driver.reset(data)
    v = np.array([1.0, 2.0, -3.0])
    ctrl = driver.command(v, 0.001)
    np.testing.assert_allclose(driver.q_ref, [0.101, 3.492, -0.203])
    expected = np.minimum(driver.q_ref + driver.lead * v, 3.5)
    np.testing.assert_allclose(ctrl, expected)
    assert ctrl[1] == 3.5  # the command is clipped to the joint range
    for _ in range(100):
        driver.command(v, 0.001)
    assert driver.q_ref[1] == 3.5


def _one_joint(actuator: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="j" type="hinge" range="-1 1" damping="2"/>'
        f'<geom size="0.1" mass="1"/></body></worldbody><actuator>{actuator}</actuator></mujoco>'
    )


def test_servo_driver_velocity_servo_and_refusals() -> None:
    driver = ServoDriver(_one_joint('<velocity joint="j" kv="50" gear="2"/>'))
    assert driver.kinds == ["velocity"]
    np.testing.assert_allclose(driver.command(np.array([0.3]), 0.001), [0.6])  # gear * v
    with pytest.raises(diffik.UnsupportedActuator, match="actuator 'm' is neither a position"):
        ServoDriver(_one_joint('<motor name="m" joint="j"/>'))
    bare = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(diffik.UnsupportedActuator, match="the model declares none"):
        ServoDriver(bare)
