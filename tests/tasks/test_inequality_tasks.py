"""HalfPlaneTask and JointRangeTask: their rows, their errors, and their use as soft levels.

The rows are checked against hand kinematics and finite differences; the solved
hierarchies against closed-form optima worked out in each test (a linear row active at
the optimum, the even split of two contradicting half-planes, the corner of a velocity
box), with each solver's tolerance from ``diffik.solve.registry.tolerance``.
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.solve.registry import tight_solvers, tolerance
from diffik.tasks import JointTargetTask, VelocityTask
from diffik.tasks.inequality import HalfPlaneTask, JointRangeTask
from tests.helpers.fd import fd_jacobian

LINKS = np.array([5.0, 4.0, 3.0])
#: DAQP's native hierarchy and one cascade solver.
SOLVERS = ["hdaqp", "daqp"]
#: A level of inequality rows only, contradicting each other: every solver must find the
#: least violation (the daqp cascade once reported "no solution found" here).
CONTRADICTING_SOLVERS = [s for s in tight_solvers() if s != "closed-form"]


def planar_fk(q: np.ndarray) -> np.ndarray:
    angles = np.cumsum(q)
    return np.array([LINKS @ np.cos(angles), LINKS @ np.sin(angles)])


def planar_jacobian(q: np.ndarray) -> np.ndarray:
    angles = np.cumsum(q)
    sx, cy = LINKS * np.sin(angles), LINKS * np.cos(angles)
    return np.array([-np.cumsum(sx[::-1])[::-1], np.cumsum(cy[::-1])[::-1]])


def configuration_at(model: mujoco.MjModel, q) -> mink.Configuration:
    configuration = mink.Configuration(model)
    configuration.update(np.asarray(q, dtype=float))
    return configuration


Q0 = np.array([0.3, 0.8, 0.5])


def rows(con: mink.Constraint) -> tuple[np.ndarray, np.ndarray]:
    """``(G, h)`` of an active constraint."""
    assert con.G is not None and con.h is not None
    return con.G, con.h


# HalfPlaneTask rows. --------------------------------------------------------------------


def test_half_plane_rows_match_hand_kinematics(planar3) -> None:
    configuration = configuration_at(planar3, Q0)
    normal = np.array([0.6, 0.8])
    task = HalfPlaneTask("tip", normal, offset=4.0, gain=0.5)
    p, jac = planar_fk(Q0), planar_jacobian(Q0)
    g, h = rows(task.compute_qp_inequalities(configuration, dt=0.01))
    assert g.shape == (1, 3) and h.shape == (1,)
    np.testing.assert_allclose(g[0], normal @ jac, atol=1e-12)
    np.testing.assert_allclose(h, [0.5 * (4.0 - normal @ p)], atol=1e-12)
    np.testing.assert_allclose(task.distance(configuration), 4.0 - normal @ p, atol=1e-12)
    # G is the derivative of n . p (central differences along each joint).
    fd = fd_jacobian(lambda q: normal @ planar_fk(q), Q0)
    np.testing.assert_allclose(g[0], fd, atol=1e-7)


def test_half_plane_normal_is_normalized_with_its_offset(planar3) -> None:
    configuration = configuration_at(planar3, Q0)
    scaled = HalfPlaneTask("tip", [0.0, 3.0, 0.0], offset=6.0)  # 3 y <= 6: y <= 2.
    unit = HalfPlaneTask("tip", [0.0, 1.0], offset=2.0)
    np.testing.assert_allclose(scaled.normal, [0.0, 1.0, 0.0])
    assert scaled.offset == pytest.approx(2.0)
    g_a, h_a = rows(scaled.compute_qp_inequalities(configuration, 0.01))
    g_b, h_b = rows(unit.compute_qp_inequalities(configuration, 0.01))
    np.testing.assert_allclose(g_a, g_b, atol=1e-12)
    np.testing.assert_allclose(h_a, h_b, atol=1e-12)
    # Outside the allowed side the distance is negative and h asks the frame back.
    assert unit.distance(configuration) == pytest.approx(2.0 - planar_fk(Q0)[1])
    assert unit.distance(configuration) < 0 and h_b[0] < 0


@pytest.mark.parametrize(
    ("args", "kwargs", "message"),
    [
        (([0.0, 0.0], 1.0), {}, r"normal must be non-zero"),
        (([1.0, 0.0, 0.0, 0.0], 1.0), {}, r"normal must be a finite \(3,\) or \(2,\) vector"),
        (([np.nan, 1.0], 1.0), {}, r"normal must be a finite"),
        (([1.0, 0.0], np.inf), {}, r"offset must be a finite number \[m\], got inf"),
        (([1.0, 0.0], 1.0), {"gain": 0.0}, r"gain must be in \(0, 1\], got 0.0"),
        (([1.0, 0.0], 1.0), {"cost": -2.0}, r"cost must be a non-negative finite scalar"),
        (([1.0, 0.0], 1.0), {"frame_type": "camera"}, r"frame_type must be one of site"),
    ],
)
def test_half_plane_rejects_bad_arguments(args: tuple, kwargs: dict, message: str) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        HalfPlaneTask("tip", *args, **kwargs)


def test_half_plane_unknown_frame(planar3) -> None:
    task = HalfPlaneTask("elbow", [1.0, 0.0], 1.0)
    with pytest.raises(
        diffik.UnknownFrame, match=r"unknown site 'elbow': the model's sites are tip"
    ):
        task.compute_qp_inequalities(configuration_at(planar3, Q0), 0.01)


# JointRangeTask rows. -------------------------------------------------------------------


def test_joint_range_rows_are_the_shrunk_box(planar3) -> None:
    q = np.array([2.8, -0.2, -3.2])
    task = JointRangeTask(planar3, margin=0.5, gain=0.5)
    assert isinstance(task, mink.ConfigurationLimit)
    g, h = rows(task.compute_qp_inequalities(configuration_at(planar3, q), dt=0.01))
    np.testing.assert_array_equal(g, np.vstack([np.eye(3), -np.eye(3)]))
    # Range +-3.5, margin 0.5: dq <= 0.5 (3.0 - q) and -dq <= 0.5 (q + 3.0).
    np.testing.assert_allclose(h, np.concatenate([0.5 * (3.0 - q), 0.5 * (q + 3.0)]))
    assert h[5] < 0  # Joint 3 is inside the margin: its row asks it back.


def test_joint_range_rejects_bad_arguments(planar3) -> None:
    with pytest.raises(diffik.InvalidInput, match=r"margin must be non-negative and finite"):
        JointRangeTask(planar3, margin=-0.1)
    with pytest.raises(
        diffik.InvalidInput,
        match=r"margin 3.5 leaves no range for joint 'joint1' \(range \[-3.5, 3.5\]\): "
        r"expected margin < 3.5",
    ):
        JointRangeTask(planar3, margin=3.5)
    with pytest.raises(diffik.InvalidInput, match=r"gain must be in \(0, 1\], got 1.5"):
        JointRangeTask(planar3, margin=0.1, gain=1.5)


# Soft inequalities in a level, through diffik.solve_ik. ---------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
def test_reachable_half_plane_at_level_1_is_respected(planar3, solver: str) -> None:
    """Level 2 pulls the tip across x <= p_x + 0.05; level 1 stops it on the plane."""
    configuration = configuration_at(planar3, Q0)
    p, jac = planar_fk(Q0), planar_jacobian(Q0)
    plane = HalfPlaneTask("tip", [1.0, 0.0], offset=p[0] + 0.05)
    tip = VelocityTask("tip", axes="xy", gain=1.0)
    tip.set_target([p[0] + 0.5, p[1] + 0.2, 0.0])
    result = diffik.solve_ik_result(
        configuration, [[plane], [tip]], dt=0.1, solver=solver, limits=[]
    )
    tol = tolerance(solver)
    # The row is active: J_x dq = 0.05; J_y dq = 0.2 is still reachable; then minimum norm.
    expected = np.linalg.pinv(jac) @ np.array([0.05, 0.2])
    np.testing.assert_allclose(result.dq, expected, atol=tol)
    assert jac[0] @ result.dq <= 0.05 + tol
    assert result.level_residuals[0] == pytest.approx(0.0, abs=tol)
    assert result.level_residuals[1] == pytest.approx(0.45, abs=tol)


@pytest.mark.parametrize("solver", SOLVERS)
def test_half_plane_holds_along_a_run(planar3, solver: str) -> None:
    """Stepping toward a target beyond the plane, the tip converges onto it, never past."""
    configuration = configuration_at(planar3, Q0)
    p = planar_fk(Q0)
    offset = p[0] + 0.6
    plane = HalfPlaneTask("tip", [1.0, 0.0], offset=offset, gain=0.5)
    tip = VelocityTask("tip", axes="xy", gain=0.5)
    tip.set_target([p[0] + 2.0, p[1], 0.0])
    xs = []
    for _ in range(40):
        v = diffik.solve_ik(configuration, [[plane], [tip]], dt=0.1, solver=solver, limits=[])
        configuration.integrate_inplace(v, 0.1)
        xs.append(configuration.data.site("tip").xpos[0])
    assert max(xs) <= offset + 1e-4  # Linearization error of a 0.5-gain step.
    assert xs[-1] == pytest.approx(offset, abs=1e-4)
    assert configuration.data.site("tip").xpos[1] == pytest.approx(p[1], abs=1e-4)


@pytest.mark.parametrize("solver", CONTRADICTING_SOLVERS)
def test_contradicting_half_planes_are_violated_by_the_least_amount(planar3, solver) -> None:
    """x <= a and x >= b with b > a: the optimum splits the violation evenly."""
    configuration = configuration_at(planar3, Q0)
    p, jac = planar_fk(Q0), planar_jacobian(Q0)
    a, b = p[0] - 0.1, p[0] + 0.3
    upper = HalfPlaneTask("tip", [1.0, 0.0], offset=a)
    lower = HalfPlaneTask("tip", [-1.0, 0.0], offset=-b)
    posture = JointTargetTask(planar3, np.zeros(3), gain=0.8)
    result = diffik.solve_ik_result(
        configuration, [[upper, lower], [posture]], dt=0.1, solver=solver, limits=[]
    )
    tol = tolerance(solver)
    t = (a + b) / 2 - p[0]  # The linearized tip lands halfway.
    assert jac[0] @ result.dq == pytest.approx(t, abs=tol)
    assert result.level_residuals[0] == pytest.approx(np.sqrt(2) * (b - a) / 2, abs=tol)
    # Level 2 then: the closest dq to 0.8 (0 - q) on the plane J_x dq = t.
    z = 0.8 * (0.0 - Q0)
    g = jac[0]
    expected = z + g * (t - g @ z) / (g @ g)
    np.testing.assert_allclose(result.dq, expected, atol=10 * tol)


@pytest.mark.parametrize("solver", SOLVERS)
def test_half_plane_out_of_one_steps_reach_is_violated_least(planar3, solver) -> None:
    """A hard velocity box stops the tip short of the plane: the box corner is optimal."""
    configuration = configuration_at(planar3, Q0)
    p, jac = planar_fk(Q0), planar_jacobian(Q0)
    dt = 0.01
    plane = HalfPlaneTask("tip", [1.0, 0.0], offset=p[0] - 1.0)  # 1 m away.
    limit = diffik.velocity_limit(planar3)  # About pi rad/s on every joint.
    vmax = limit.limit
    result = diffik.solve_ik_result(configuration, [[plane]], dt=dt, solver=solver, limits=[limit])
    tol = tolerance(solver)
    g = jac[0]
    assert np.all(np.abs(g) > 0.1)
    corner = -np.sign(g) * vmax * dt  # argmin g . dq over the box
    np.testing.assert_allclose(result.dq, corner, atol=tol)
    violation = g @ corner + 1.0
    assert violation > 0
    assert result.level_residuals[0] == pytest.approx(violation, abs=tol)
    assert np.all(np.abs(result.dq) <= vmax * dt + tol)


@pytest.mark.parametrize("solver", SOLVERS)
def test_joint_range_at_level_1_beats_a_posture_asking_out(planar3, solver) -> None:
    q0 = np.array([2.5, 0.3, -2.5])
    q_des = np.array([3.4, 0.3, -3.4])  # Inside the hard range +-3.5, outside the margin.
    margin = JointRangeTask(planar3, margin=0.5, gain=0.5)
    posture = JointTargetTask(planar3, q_des, gain=0.5, formulation="masked")
    configuration = configuration_at(planar3, q0)
    for _ in range(60):
        result = diffik.solve_ik_result(configuration, [[margin], [posture]], 0.01, solver)
        configuration.integrate_inplace(result.v, 0.01)
        assert np.all(np.abs(configuration.q) <= 3.0 + 1e-9)
        assert result.level_residuals[0] == pytest.approx(0.0, abs=tolerance(solver))
    np.testing.assert_allclose(configuration.q, [3.0, 0.3, -3.0], atol=1e-6)
    # Without level 1 the posture reaches q_des: the margin was what held the joints.
    configuration.update(q0)
    for _ in range(60):
        v = diffik.solve_ik(configuration, [[posture]], 0.01, solver)
        configuration.integrate_inplace(v, 0.01)
    np.testing.assert_allclose(configuration.q, q_des, atol=1e-6)
    # A joint already inside the margin is sent back at once, against level 2.
    configuration.update(np.array([3.2, 0.3, 0.0]))
    result = diffik.solve_ik_result(configuration, [[margin], [posture]], 0.01, solver)
    assert result.dq[0] == pytest.approx(0.5 * (3.0 - 3.2), abs=tolerance(solver))


def test_closed_form_refuses_inequality_tasks(planar3) -> None:
    configuration = configuration_at(planar3, Q0)
    plane = HalfPlaneTask("tip", [1.0, 0.0], offset=0.0)
    with pytest.raises(diffik.LimitsNotSupported, match=r"hdaqp"):
        diffik.solve_ik(configuration, [[plane]], 0.01, "closed-form", limits=[])
