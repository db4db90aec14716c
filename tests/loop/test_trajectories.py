"""Targets over time: closed-form positions, velocities against finite differences."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import diffik
from diffik.loop.trajectories import (
    CircleTrajectory,
    FixedTarget,
    JointTarget,
    JointWaypoints,
    LineTrajectory,
)

FD_STEP = 1e-6  # [s]


def central_difference(traj, t: float) -> np.ndarray:
    return (traj.sample(t + FD_STEP).position - traj.sample(t - FD_STEP).position) / (2 * FD_STEP)


def test_fixed_target_pads_planar_points_and_has_no_velocity() -> None:
    target = FixedTarget([3.0, 3.0])
    for t in (0.0, 1.5, 100.0):
        s = target.sample(t)
        np.testing.assert_array_equal(s.position, [3.0, 3.0, 0.0])
        np.testing.assert_array_equal(s.velocity, np.zeros(6))
        assert s.orientation is None
    assert not target.moving
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(FixedTarget([1, 2, 3], rot).sample(0.0).orientation, rot)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(
    t=st.floats(0.0, 20.0),
    radius=st.floats(0.05, 5.0),
    period=st.floats(0.5, 10.0),
    normal=st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda n: np.linalg.norm(n) > 0.1),
)
def test_circle_position_and_velocity(t, radius, period, normal) -> None:
    center = np.array([1.0, -2.0, 0.5])
    circle = CircleTrajectory(center, radius, period, normal=normal, phase=0.3)
    s = circle.sample(t)
    n = np.asarray(normal) / np.linalg.norm(normal)
    # On the circle: at distance r from the center, in the plane normal to n.
    assert abs(np.linalg.norm(s.position - center) - radius) < 1e-9 * max(1.0, radius)
    assert abs((s.position - center) @ n) < 1e-9
    # Speed 2 pi r / T, tangent, and the derivative of the position.
    np.testing.assert_allclose(np.linalg.norm(s.velocity[:3]), 2 * math.pi * radius / period)
    np.testing.assert_allclose(s.velocity[:3], central_difference(circle, t), atol=1e-6)
    np.testing.assert_array_equal(s.velocity[3:], np.zeros(3))
    # Counter-clockwise about n: (p - c) x v is along +n.
    assert np.cross(s.position - center, s.velocity[:3]) @ n > 0


def test_circle_phase_and_period() -> None:
    circle = CircleTrajectory([6.0, 0.0], 2.0, 4.0)
    np.testing.assert_allclose(circle.sample(0.0).position, [8.0, 0.0, 0.0])
    np.testing.assert_allclose(circle.sample(1.0).position, [6.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(circle.sample(4.0).position, [8.0, 0.0, 0.0], atol=1e-12)


def test_line_passes_the_waypoints_at_rest_and_peaks_at_speed() -> None:
    points = np.array([[3.0, 3.0, 0.0], [6.0, -1.0, 0.0], [9.0, 3.0, 1.0]])
    line = LineTrajectory(points, speed=2.0, start_time=0.5)
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    durations = 1.875 * lengths / 2.0
    np.testing.assert_allclose(line.end_time, 0.5 + durations.sum())
    corners = 0.5 + np.concatenate([[0.0], np.cumsum(durations)])
    for t, p in zip(corners, points, strict=True):
        np.testing.assert_allclose(line.sample(t).position, p, atol=1e-12)
        np.testing.assert_allclose(line.sample(t).velocity, np.zeros(6), atol=1e-12)
    ts = np.linspace(0.0, line.end_time + 1.0, 4001)
    speeds = [np.linalg.norm(line.sample(t).velocity[:3]) for t in ts]
    np.testing.assert_allclose(max(speeds), 2.0, rtol=1e-4)
    # Held before the start and after the end.
    np.testing.assert_array_equal(line.sample(0.0).position, points[0])
    np.testing.assert_array_equal(line.sample(line.end_time + 5).position, points[-1])


@settings(derandomize=True, max_examples=40, deadline=None)
@given(t=st.floats(0.0, 6.0))
def test_line_velocity_is_the_derivative_and_stays_on_the_segments(t) -> None:
    points = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]
    line = LineTrajectory(points, speed=3.0)
    s = line.sample(t)
    np.testing.assert_allclose(s.velocity[:3], central_difference(line, t), atol=1e-5)
    x, y, z = s.position
    assert z == 0.0
    on_first = abs(y) < 1e-12 and -1e-12 <= x <= 4 + 1e-12
    on_second = abs(x - 4) < 1e-12 and -1e-12 <= y <= 3 + 1e-12
    assert on_first or on_second


def test_apply_sets_the_velocity_task_target_with_the_secant_feedforward() -> None:
    task = diffik.VelocityTask("tip", axes="xy")
    circle = CircleTrajectory([6.0, 0.0], 2.0, 4.0)
    circle.apply(task, 0.3)
    s = circle.sample(0.3)
    np.testing.assert_array_equal(task.target_position, s.position)
    np.testing.assert_array_equal(task.target_velocity, s.velocity)
    dt = 0.01
    circle.apply(task, 0.3, dt)
    secant = (circle.sample(0.3 + dt).position - s.position) / dt
    np.testing.assert_allclose(task.target_velocity[:3], secant, rtol=1e-12)
    # The secant differs from the tangent by the chord's second-order term.
    assert np.linalg.norm(secant - s.velocity[:3]) > 1e-4


def test_joint_targets_set_the_task() -> None:
    model = diffik.load_scene("planar3")
    task = diffik.JointTargetTask(model, np.zeros(3))
    JointTarget([0.1, 0.2, 0.3], [0, 0, 1]).apply(task, 0.0)
    np.testing.assert_array_equal(task.q_des, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(task.mask, [0, 0, 1])
    path = JointWaypoints([0.0, 2.0], [[0.0, 0.0, 0.0], [1.0, -2.0, 4.0]], mask=[1, 1, 0])
    q, mask = path.apply(task, 0.5)
    np.testing.assert_array_equal(mask, [1, 1, 0])
    np.testing.assert_allclose(q, [0.25, -0.5, 1.0])
    np.testing.assert_array_equal(task.q_des, q)
    np.testing.assert_array_equal(task.mask, [1, 1, 0])
    np.testing.assert_allclose(path.sample(9.0)[0], [1.0, -2.0, 4.0])


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: FixedTarget([1.0]), r"position must be 2 or 3 finite numbers \[m\], got \[1.0\]"),
        (lambda: FixedTarget([1.0, math.nan]), "position must be 2 or 3 finite"),
        (lambda: FixedTarget([1, 2, 3], np.ones((3, 3))), "orientation must be a rotation"),
        (lambda: CircleTrajectory([0, 0], -1.0, 1.0), r"radius must be positive .* got -1.0"),
        (lambda: CircleTrajectory([0, 0], 1.0, math.inf), "period must be positive and finite"),
        (lambda: CircleTrajectory([0, 0], 1, 1, normal=(0, 0, 0)), "normal must be a non-zero"),
        (lambda: LineTrajectory([[0, 0]], 1.0), "at least 2 points"),
        (lambda: LineTrajectory([[0, 0], [0, 0]], 1.0), "waypoints 1 and 2 coincide"),
        (lambda: LineTrajectory([[0, 0], [1, 0]], 0.0), r"speed must be positive .*\[m/s\]"),
        (lambda: JointTarget([0, 0], [0, 2]), "mask must be 2 values, each 0 or 1"),
        (lambda: JointWaypoints([1.0, 0.0], [[0.0], [1.0]]), "strictly increasing"),
        (lambda: JointWaypoints([0.0, 1.0], [[0.0]]), r"q_des must be finite of shape \(2, n\)"),
    ],
)
def test_bad_trajectories_are_refused(build, message) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        build()


def test_non_finite_time_is_refused() -> None:
    with pytest.raises(diffik.InvalidInput, match="time must be finite"):
        FixedTarget([1.0, 2.0]).sample(math.nan)


def test_a_mink_frame_task_gets_the_feed_forward_through_its_target() -> None:
    import mink

    from diffik.loop.trajectories import CircleTrajectory, FixedTarget

    task = mink.FrameTask("tip", "site", 1.0, 0.0, gain=0.1)
    circle = CircleTrajectory([0.0, 0.0, 0.5], 0.2, 4.0)
    t, dt = 0.3, 0.01
    sample = circle.apply(task, t, dt)  # the sample reported is p(t) itself
    step = circle.sample(t + dt).position - sample.position

    def target() -> mink.SE3:
        pose = task.transform_target_to_world
        assert pose is not None
        return pose

    np.testing.assert_allclose(target().translation(), sample.position + step / 0.1, atol=1e-15)
    np.testing.assert_allclose(target().rotation().as_matrix(), np.eye(3), atol=1e-15)
    circle.apply(task, t)  # without dt: no lead
    np.testing.assert_allclose(target().translation(), sample.position)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    FixedTarget([1.0, 2.0, 3.0], rot).apply(task, t, dt)  # fixed: no lead, the rotation set
    np.testing.assert_allclose(target().translation(), [1.0, 2.0, 3.0])
    FixedTarget([0.0, 0.0, 1.0]).apply(task, t, dt)  # position only: the rotation kept
    np.testing.assert_allclose(target().rotation().as_matrix(), rot, atol=1e-12)
