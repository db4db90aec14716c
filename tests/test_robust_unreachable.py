"""Unreachable targets: the loop and the position-level IK settle at the closest point.

"Settled, not oscillating" is measured on the last :data:`TAIL` steps: the tip error's
range is tiny, the joint velocities have decayed (below :data:`V_SETTLED`, against
velocity limits of 1.3 to 3.1 rad/s) and the command does not reverse (consecutive
commands with a negative dot product, counted where ``|v| > 1e-6``). The failure mode
is measured too: without the chatter guard (``chatter_guard=False``), and in mink's own
loop on arm7, the command locks into a +/- maximum-velocity oscillation while the tip
stands still.
"""

from __future__ import annotations

from typing import Any

import mink
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import diffik
from diffik.loop.trajectories import FixedTarget, JointTarget
from diffik.solve.fallback import violation_tolerance

TAIL = 500
#: Joint velocities [rad/s] below this at the end count as decayed (the slowest case, a
#: joint held at its limit while the others creep along it, measured 1.2e-2 -> 7e-3
#: over the tail, without a single reversal).
V_SETTLED = 2e-2
#: The tip error's range [m] over the tail below this counts as settled (a damped approach
#: to a singular closest point still creeps by ~2e-5 m over the tail; chatter does not
#: show in the error at all, only in the velocities).
ERROR_RANGE = 1e-4
DURATION = 4.0
PLANAR3_LINKS = [5.0, 4.0, 3.0]
Q0 = np.array([0.3, 0.5, -0.4])


def _planar_run(target: list[float], guard: bool = True) -> tuple[diffik.RunLog, Any]:
    model = diffik.load_scene("planar3")
    tip, joints = diffik.seed_levels(model)
    controller = diffik.Controller(model, [[tip], [joints]], chatter_guard=guard)
    controller.bind(tip, FixedTarget(target))
    controller.bind(joints, JointTarget(np.zeros(3), np.ones(3)))
    return diffik.simulate(controller, DURATION, q0=Q0), controller


def _arm7_target(offset: list[float]) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    model = diffik.load_scene("arm7")
    data = mujoco.MjData(model)
    data.qpos[:] = model.key_qpos[0]
    mujoco.mj_kinematics(model, data)
    return model, data.site("tip").xpos + np.array(offset), data.site("tip").xmat.reshape(3, 3)


def _arm7_run(offset: list[float], guard: bool = True) -> tuple[diffik.RunLog, Any]:
    model, position, rotation = _arm7_target(offset)
    home = model.key_qpos[0].copy()
    tip, joints = diffik.seed_levels(model)
    controller = diffik.Controller(model, [[tip], [joints]], chatter_guard=guard)
    controller.bind(tip, FixedTarget(position, rotation.copy()))
    controller.bind(joints, JointTarget(home, np.ones(7)))
    return diffik.simulate(controller, DURATION, q0=home), controller


def _assert_settled(log: diffik.RunLog, model: mujoco.MjModel, dt: float) -> None:
    assert np.all(np.isfinite(log.v))
    vmax = diffik.velocity_limit(model).limit
    assert np.all(np.abs(log.v) <= vmax + violation_tolerance("hdaqp") / dt)
    lo, hi = model.jnt_range.T
    assert np.all(log.q >= lo - 1e-9) and np.all(log.q <= hi + 1e-9)
    assert np.ptp(log.tip_error[-TAIL:]) < ERROR_RANGE
    tail = log.v[-TAIL:]
    assert np.abs(tail).max() < V_SETTLED
    moving = np.abs(tail[1:]).max(axis=1) > 1e-6
    flips = np.einsum("ij,ij->i", tail[:-1], tail[1:]) < 0
    assert np.count_nonzero(flips & moving) <= 0.01 * TAIL


@pytest.fixture(scope="module")
def seed_far() -> tuple[diffik.RunLog, Any]:
    return _planar_run([20.0, 0.0])


def test_the_seeds_unreachable_target_settles_at_the_closest_point(seed_far: Any) -> None:
    log, controller = seed_far
    _assert_settled(log, controller.model, controller.dt)
    closest = diffik.closest_reachable(PLANAR3_LINKS, np.array([20.0, 0.0]))
    np.testing.assert_allclose(closest, [12.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(log.tip_position[-1, :2], closest, atol=1e-4)
    assert log.tip_error[-1] == pytest.approx(8.0, abs=1e-8)
    assert controller.guard.engaged_steps > 0  # the guard did the work
    assert set(log.fallback) == {""}


def test_without_the_guard_the_same_loop_chatters_at_the_velocity_limit(seed_far: Any) -> None:
    log, _ = _planar_run([20.0, 0.0], guard=False)
    vmax = 3.14159
    assert np.abs(log.v[-TAIL:]).max() > 0.9 * vmax  # the +/- vmax oscillation
    reversals = np.einsum("ij,ij->i", log.v[-TAIL:-1], log.v[-TAIL + 1 :]) < 0
    assert reversals.mean() > 0.9  # the command flips nearly every step
    guarded, _ = seed_far
    assert guarded.tip_error[-1] <= log.tip_error[-TAIL:].min() + 1e-9  # and gets no closer


@pytest.mark.parametrize("target", [[0.0, -13.0], [-13.0, 2.0], [9.0, 9.0]])
def test_other_unreachable_targets_settle_at_the_closest_point(target: list[float]) -> None:
    log, controller = _planar_run(target)
    _assert_settled(log, controller.model, controller.dt)
    closest = diffik.closest_reachable(PLANAR3_LINKS, np.array(target))
    np.testing.assert_allclose(log.tip_position[-1, :2], closest, atol=1e-4)


def test_a_target_lost_behind_a_joint_limit_settles_without_chattering() -> None:
    """(0.5, 0.5) needs joint 2 beyond its range: it sits at the limit, and the two free
    joints are then aligned (a singularity of the remaining arm)."""
    log, controller = _planar_run([0.5, 0.5])
    _assert_settled(log, controller.model, controller.dt)
    assert log.q[-1, 1] == pytest.approx(3.5, abs=1e-9)  # joint 2 at its limit
    bare, _ = _planar_run([0.5, 0.5], guard=False)
    assert np.abs(bare.v[-TAIL:]).max() > 0.9 * 3.14159


@pytest.mark.parametrize("offset", [[2.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
def test_arm7_out_of_reach_settles_where_level_1_is_stationary(offset: list[float]) -> None:
    log, controller = _arm7_run(offset)
    model = controller.model
    _assert_settled(log, model, controller.dt)
    # First-order optimality of level 1 at the end: its request b is orthogonal to the
    # range of its rows A (no joint at a limit), A^T b = 0: the closest pose it can reach.
    cfg = mink.Configuration(model, log.q[-1])
    h = diffik.build_hierarchy(cfg, controller.levels, controller.dt, [])
    a, b = h.levels[0].A, h.levels[0].b
    assert np.linalg.norm(a.T @ b) < 1e-4 * np.linalg.norm(a) * np.linalg.norm(b)
    assert np.linalg.norm(b) > 1e-3  # the target really is out of reach


def test_mink_on_arm7_locks_into_the_max_velocity_oscillation_diffik_avoids() -> None:
    model, position, rotation = _arm7_target([2.0, 0.0, 0.0])
    home = model.key_qpos[0].copy()
    cfg = mink.Configuration(model, home.copy())
    frame = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0, gain=0.01)
    frame.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rotation),
                                                            position))  # fmt: skip
    posture = mink.PostureTask(model, cost=1e-2, gain=0.01)
    posture.set_target(home)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    vs = []
    for _ in range(int(DURATION / 1e-3)):
        v = mink.solve_ik(cfg, [frame, posture], 1e-3, "daqp", limits=limits)
        cfg.integrate_inplace(v, 1e-3)
        vs.append(v)
    tail = np.array(vs[-TAIL:])
    vmax = diffik.velocity_limit(model).limit
    assert np.any(np.isclose(np.abs(tail).max(axis=0), vmax, rtol=1e-6))  # at the limit
    assert np.all(np.einsum("ij,ij->i", tail[:-1], tail[1:]) < 0)  # flipping every step
    bare, _ = _arm7_run([2.0, 0.0, 0.0], guard=False)  # diffik without its guard: the same
    assert np.abs(bare.v[-TAIL:]).max() > 0.9 * vmax.min()


# Position-level IK. ---------------------------------------------------------------------


def test_position_ik_settles_at_the_closest_point_of_the_seeds_target() -> None:
    res = diffik.solve_position_ik(PLANAR3_LINKS, [20.0, 0.0], start=Q0)
    np.testing.assert_allclose(res.tip, [12.0, 0.0], atol=1e-6)
    assert res.error == pytest.approx(8.0, abs=1e-8)
    assert res.reason.startswith("stalled: target unreachable")
    assert res.recovery_iteration is not None
    trace = res.error_trace
    before, after = trace[: res.recovery_iteration], trace[res.recovery_iteration :]
    assert before.max() > 20.0 and before.min() < 8.1  # the seed's iteration thrashes
    assert np.all(np.diff(after) <= 1e-12)  # the recovery never goes back


@settings(derandomize=True, max_examples=25, deadline=None)
@given(
    st.lists(st.floats(0.5, 5.0), min_size=3, max_size=5),
    st.floats(0.0, 2 * np.pi),
    st.floats(1.05, 2.0),
)
def test_position_ik_reaches_the_closest_point_of_random_unreachable_targets(
    links: list[float], angle: float, factor: float
) -> None:
    """Random planar arms; targets beyond full reach (factor > 1) or, for arms whose
    longest link exceeds the others together, inside the hole around the base (from a
    bent start: from the stretched q = 0 toward a target on the arm's own axis the solver
    stays put, a known gap)."""
    lengths = np.array(links)
    r_min, r_max = diffik.planar_reach(lengths)
    radius = factor * r_max if r_min == 0.0 else r_min / factor
    target = radius * np.array([np.cos(angle), np.sin(angle)])
    start = np.linspace(0.3, -0.4, lengths.size)
    res = diffik.solve_position_ik(lengths, target, start=start)
    closest = diffik.closest_reachable(lengths, target)
    np.testing.assert_allclose(res.tip, closest, atol=1e-5)
    assert res.error == pytest.approx(float(np.linalg.norm(target - closest)), abs=1e-6)
    if res.recovery_iteration is not None:  # the recovery's errors never go back up
        assert np.all(np.diff(res.error_trace[res.recovery_iteration :]) <= 1e-12)
