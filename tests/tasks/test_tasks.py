"""VelocityTask and JointTargetTask: values, Jacobians by finite differences, the seed's step.

References are independent of the code under test: planar forward kinematics written out
here, scipy's rotation vectors, central finite differences through ``mj_integratePos``,
and the seed's own figures (:mod:`diffik.seed.reference`).
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import diffik
from diffik.seed import reference as seed
from diffik.tasks import JointTargetTask, VelocityTask
from tests.helpers.fd import fd_jacobian

LINKS = np.array([5.0, 4.0, 3.0])  # The seed's arm [m].
TARGET = np.array([3.0, 3.0])  # The seed's experiment 1.
# The seed's figures (experiment 1, diffik.seed.reference).
SEED_TRACE_START = list(seed.EXP1_TRACE_HEAD)
SEED_ITERATIONS = seed.EXP1_ITERATIONS
SEED_FINAL = list(seed.EXP1_Q)
FIXED_POINT = list(seed.FIXED_POINT)

#: Central differences with step 1e-6: truncation ~1e-12, round-off ~1e-10 per entry.
FD_TOL = 1e-7


def planar_fk(q: np.ndarray) -> np.ndarray:
    """Tip (x, y) of the seed arm."""
    angles = np.cumsum(q)
    return np.array([LINKS @ np.cos(angles), LINKS @ np.sin(angles)])


def planar_jacobian(q: np.ndarray) -> np.ndarray:
    """d(tip)/dq (2, 3), by hand."""
    angles = np.cumsum(q)
    sx, cy = LINKS * np.sin(angles), LINKS * np.cos(angles)
    return np.array([-np.cumsum(sx[::-1])[::-1], np.cumsum(cy[::-1])[::-1]])


@pytest.fixture(scope="module")
def arm7() -> mujoco.MjModel:
    return diffik.load_scene("arm7")


def configuration_at(model: mujoco.MjModel, q: np.ndarray) -> mink.Configuration:
    configuration = mink.Configuration(model)
    configuration.update(np.asarray(q, dtype=float))
    return configuration


def random_q(model: mujoco.MjModel, rng: np.random.Generator, shrink: float = 0.9) -> np.ndarray:
    lo, hi = model.jnt_range.T
    mid, half = (lo + hi) / 2, shrink * (hi - lo) / 2
    return rng.uniform(mid - half, mid + half)


# VelocityTask: values. ------------------------------------------------------------------


def test_planar_position_error_and_jacobian_match_hand_kinematics(planar3) -> None:
    rng = np.random.default_rng(0)
    task = VelocityTask("tip", axes="xy")
    task.set_target([3.0, 3.0, 0.0])
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 3)
        configuration = configuration_at(planar3, q)
        np.testing.assert_allclose(
            task.compute_error(configuration), planar_fk(q) - TARGET, atol=1e-12
        )
        np.testing.assert_allclose(
            task.compute_jacobian(configuration), planar_jacobian(q), atol=1e-12
        )


def test_axes_order_and_rows(planar3) -> None:
    q = np.array([0.3, -0.7, 1.1])
    configuration = configuration_at(planar3, q)
    task = VelocityTask("tip", axes="y x rz")
    task.set_target([1.0, 2.0, 0.0], orientation=np.eye(3))
    e = task.compute_error(configuration)
    tip = planar_fk(q)
    # rz: a planar arm's orientation is the angle sum about z.
    np.testing.assert_allclose(e, [tip[1] - 2.0, tip[0] - 1.0, q.sum()], atol=1e-12)
    jac = task.compute_jacobian(configuration)
    np.testing.assert_allclose(jac[:2], planar_jacobian(q)[::-1], atol=1e-12)
    np.testing.assert_allclose(jac[2], [1.0, 1.0, 1.0], atol=1e-12)
    assert VelocityTask("tip", axes="pose").rows.tolist() == [0, 1, 2, 3, 4, 5]
    assert VelocityTask("tip", axes="orientation").rows.tolist() == [3, 4, 5]
    assert VelocityTask("tip", axes="x,z").rows.tolist() == [0, 2]


def test_orientation_error_is_the_world_rotation_vector(arm7) -> None:
    rng = np.random.default_rng(1)
    task = VelocityTask("tip", axes="pose")
    for _ in range(5):
        configuration = configuration_at(arm7, random_q(arm7, rng))
        r = configuration.data.site("tip").xmat.reshape(3, 3).copy()
        r_ref = Rotation.from_rotvec(rng.normal(size=3) * 0.8).as_matrix() @ r
        p_ref = rng.normal(size=3)
        task.set_target(position=p_ref, orientation=r_ref)
        expected_rot = Rotation.from_matrix(r @ r_ref.T).as_rotvec()
        e = task.compute_error(configuration)
        np.testing.assert_allclose(e[:3], configuration.data.site("tip").xpos - p_ref, atol=1e-12)
        np.testing.assert_allclose(e[3:], expected_rot, atol=1e-9)
        # A mink.SO3 target is the same target.
        task.set_target(orientation=mink.SO3.from_matrix(r_ref))
        np.testing.assert_allclose(task.compute_error(configuration)[3:], expected_rot, atol=1e-9)


def test_set_target_from_configuration_gives_zero_error(arm7) -> None:
    configuration = mink.Configuration(arm7)
    configuration.update_from_keyframe("home")
    task = VelocityTask("tip", axes="pose")
    task.set_target_from_configuration(configuration)
    np.testing.assert_allclose(task.compute_error(configuration), np.zeros(6), atol=1e-12)
    target = task.target_position
    assert target is not None
    np.testing.assert_allclose(target, configuration.data.site("tip").xpos)
    np.testing.assert_array_equal(task.target_velocity, np.zeros(6))


# VelocityTask: Jacobians by finite differences. -----------------------------------------


@pytest.mark.parametrize(
    ("frame_name", "frame_type"), [("tip", "site"), ("link6", "body"), ("link5", "geom")]
)
def test_pose_jacobian_matches_finite_differences_on_arm7(arm7, frame_name, frame_type) -> None:
    rng = np.random.default_rng(2)
    task = VelocityTask(frame_name, frame_type=frame_type, axes="pose")
    checked = 0
    for _ in range(6):
        configuration = configuration_at(arm7, random_q(arm7, rng))
        target = configuration_at(arm7, random_q(arm7, rng))
        task.set_target_from_configuration(target)
        # Stay clear of the log's cut at pi (the error is continuous only inside it).
        if np.linalg.norm(task.compute_error(configuration)[3:]) > 3.0:
            continue
        jac = task.compute_jacobian(configuration)
        fd = fd_jacobian(task.compute_error, configuration)
        np.testing.assert_allclose(jac, fd, atol=FD_TOL * max(1.0, np.abs(jac).max()))
        checked += 1
    assert checked >= 3


def test_orientation_jacobian_near_identity(arm7) -> None:
    # Tiny rotation errors use the series of J_l^-1; it must still be the derivative.
    configuration = mink.Configuration(arm7)
    configuration.update_from_keyframe("home")
    task = VelocityTask("tip", axes="orientation")
    r = configuration.data.site("tip").xmat.reshape(3, 3)
    task.set_target(orientation=Rotation.from_rotvec([2e-4, -1e-4, 3e-4]).as_matrix() @ r)
    jac = task.compute_jacobian(configuration)
    np.testing.assert_allclose(jac, fd_jacobian(task.compute_error, configuration), atol=FD_TOL)


def test_clamp_scales_the_error_and_keeps_the_plain_jacobian(planar3) -> None:
    q = np.array([0.4, 0.9, -0.3])
    configuration = configuration_at(planar3, q)
    clamped = VelocityTask("tip", axes="xy", max_move=2.0)
    plain = VelocityTask("tip", axes="xy")
    for task in (clamped, plain):
        task.set_target([3.0, 3.0, 0.0])
    dx = planar_fk(q) - TARGET
    assert np.linalg.norm(dx) > 2.0
    e = clamped.compute_error(configuration)
    np.testing.assert_allclose(e, dx * 2.0 / np.linalg.norm(dx), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(e), 2.0, atol=1e-12)
    # Documented choice: J = dp/dq, the derivative of the unclamped error, as in the seed.
    np.testing.assert_array_equal(
        clamped.compute_jacobian(configuration), plain.compute_jacobian(configuration)
    )
    np.testing.assert_allclose(
        clamped.compute_jacobian(configuration),
        fd_jacobian(plain.compute_error, configuration),
        atol=FD_TOL * 10,
    )
    # Inside the clamp radius the clamped task is the plain one, Jacobian included.
    near = planar_fk(q) + np.array([0.5, -0.3])
    clamped.set_target([*near, 0.0])
    np.testing.assert_allclose(clamped.compute_error(configuration), [-0.5, 0.3], atol=1e-12)
    np.testing.assert_allclose(
        clamped.compute_jacobian(configuration),
        fd_jacobian(clamped.compute_error, configuration),
        atol=FD_TOL * 10,
    )


def test_feedforward_is_dt_times_the_selected_twist(planar3) -> None:
    configuration = configuration_at(planar3, np.zeros(3))
    task = VelocityTask("tip", axes="y x rz")
    twist = np.array([0.1, -0.2, 0.3, 0.4, 0.5, 0.6])
    task.set_target([1.0, 2.0, 0.0], orientation=np.eye(3), velocity=twist)
    np.testing.assert_allclose(
        task.compute_feedforward(configuration, 0.01), [-0.002, 0.001, 0.006]
    )
    np.testing.assert_array_equal(task.target_velocity, twist)
    # A velocity reference is per step: a new target without one resets it to zero.
    task.set_target([1.0, 2.0, 0.0])
    np.testing.assert_array_equal(task.compute_feedforward(configuration, 0.01), np.zeros(3))
    with pytest.raises(diffik.InvalidInput, match=r"dt must be positive and finite \[s\], got 0"):
        task.compute_feedforward(configuration, 0.0)


# VelocityTask: errors. ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"axes": "xw"}, r"axes must be row names among x, y, z, rx, ry, rz .*got 'xw'"),
        ({"axes": "xyx"}, r"axes names 'x' twice in 'xyx'"),
        ({"axes": ""}, r"at least one row"),
        ({"axes": 3}, r"axes must be a string"),
        ({"gain": 1.5}, r"gain must be in \[0, 1\] \(mink's convention\), got 1.5"),
        ({"gain": float("nan")}, r"gain must be in \[0, 1\]"),
        ({"cost": -1.0}, r"cost must be non-negative and finite, got -1.0"),
        ({"cost": [1.0, 2.0, 3.0]}, r"cost must be a scalar or 2 values"),
        ({"cost": [1.0, float("inf")]}, r"cost must be non-negative and finite"),
        ({"max_move": 0.0}, r"max_move must be positive and finite \[m\] or None, got 0.0"),
        ({"frame_type": "joint"}, r"frame_type must be one of site, body, geom, got 'joint'"),
    ],
)
def test_velocity_task_rejects_bad_arguments(kwargs: dict, message: str) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        VelocityTask("tip", **kwargs)


def test_velocity_task_rejects_bad_targets() -> None:
    task = VelocityTask("tip", axes="pose")
    with pytest.raises(diffik.InvalidInput, match=r"position must have shape \(3,\)"):
        task.set_target(position=[1.0, 2.0])
    with pytest.raises(diffik.InvalidInput, match=r"position must be finite"):
        task.set_target(position=[1.0, np.nan, 0.0])
    with pytest.raises(diffik.InvalidInput, match=r"velocity must be finite"):
        task.set_target(position=[1.0, 0.0, 0.0], velocity=[0, 0, 0, 0, 0, np.inf])
    with pytest.raises(diffik.InvalidInput, match=r"velocity must have shape \(6,\)"):
        task.set_target(velocity=[0.0, 0.0, 0.0])
    with pytest.raises(diffik.InvalidInput, match=r"orientation must be a rotation matrix"):
        task.set_target(orientation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(diffik.InvalidInput, match=r"orientation must be a finite \(3, 3\)"):
        task.set_target(orientation=np.eye(2))


def test_unknown_frame_lists_the_models_frames(planar3) -> None:
    configuration = configuration_at(planar3, np.zeros(3))
    task = VelocityTask("nope", axes="xy")
    task.set_target([0.0, 0.0, 0.0])
    with pytest.raises(
        diffik.UnknownFrame, match=r"unknown site 'nope': the model's sites are tip"
    ):
        task.compute_error(configuration)
    body = VelocityTask("nope", frame_type="body")
    with pytest.raises(diffik.UnknownFrame, match=r"unknown body 'nope'.*link1, link2, link3"):
        body.set_target_from_configuration(configuration)


def test_targets_must_be_set_first(planar3) -> None:
    configuration = configuration_at(planar3, np.zeros(3))
    task = VelocityTask("tip", axes="xy rz")
    with pytest.raises(diffik.TargetNotSet, match=r"no position target: call set_target"):
        task.compute_error(configuration)
    task.set_target(position=[1.0, 0.0, 0.0])
    with pytest.raises(diffik.TargetNotSet, match=r"no orientation target"):
        task.compute_error(configuration)
    with pytest.raises(diffik.TargetNotSet, match=r"no orientation target"):
        task.compute_jacobian(configuration)


# JointTargetTask. -----------------------------------------------------------------------


def test_joint_target_seed_formulation(planar3) -> None:
    q = np.array([0.5, -1.0, 2.0])
    q_des = np.array([0.1, 0.2, 0.3])
    configuration = configuration_at(planar3, q)
    task = JointTargetTask(planar3, q_des, mask=[1, 0, 1], gain=0.8)
    np.testing.assert_allclose(task.compute_error(configuration), [0.4, 0.0, 1.7], atol=1e-15)
    np.testing.assert_array_equal(task.compute_jacobian(configuration), np.eye(3))
    # The rows ask b = -gain e: masked joints toward q_des, the unmasked one for zero.
    np.testing.assert_allclose(-task.gain * task.compute_error(configuration), [-0.32, 0.0, -1.36])
    # On the masked rows J is the derivative of e.
    fd = fd_jacobian(task.compute_error, configuration)
    np.testing.assert_allclose(fd, np.diag([1.0, 0.0, 1.0]), atol=FD_TOL)
    # set_target without a mask keeps the mask.
    task.set_target(np.zeros(3))
    np.testing.assert_allclose(task.compute_error(configuration), [0.5, 0.0, 2.0])


def test_joint_target_masked_formulation(planar3) -> None:
    q = np.array([0.5, -1.0, 2.0])
    configuration = configuration_at(planar3, q)
    task = JointTargetTask(
        planar3,
        [0.1, 0.2, 0.3],
        mask=[True, False, True],
        cost=[1.0, 5.0, 2.0],
        formulation="masked",
    )
    np.testing.assert_allclose(task.compute_error(configuration), [0.4, 1.7], atol=1e-15)
    np.testing.assert_array_equal(task.compute_jacobian(configuration), [[1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(task.cost, [1.0, 2.0])
    fd = fd_jacobian(task.compute_error, configuration)
    np.testing.assert_allclose(fd, task.compute_jacobian(configuration), atol=FD_TOL)
    task.set_target([0.0, 0.0, 0.0], mask=[0, 1, 0])
    np.testing.assert_allclose(task.compute_error(configuration), [-1.0])
    np.testing.assert_array_equal(task.cost, [5.0])
    with pytest.raises(ValueError, match="read-only"):
        task.compute_jacobian(configuration)[0, 0] = 2.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"q_des": [0.0, 0.0]}, r"q_des must have shape \(3,\)"),
        ({"q_des": [0.0, np.nan, 0.0]}, r"q_des must be finite"),
        ({"mask": [1, 0]}, r"mask must be 3 values, each 0 or 1 \(or booleans\), got \[1, 0\]"),
        ({"mask": [1, 0.5, 1]}, r"mask must be 3 values, each 0 or 1"),
        ({"formulation": "pinv"}, r"formulation must be one of 'seed', 'masked', got 'pinv'"),
        ({"gain": -0.1}, r"gain must be in \[0, 1\]"),
        ({"cost": [1.0, 1.0]}, r"cost must be a scalar or 3 values \(one per joint\)"),
    ],
)
def test_joint_target_rejects_bad_arguments(planar3, kwargs: dict, message: str) -> None:
    args = {"q_des": np.zeros(3), **kwargs}
    with pytest.raises(diffik.InvalidInput, match=message):
        JointTargetTask(planar3, **args)


def test_joint_target_refuses_free_and_ball_joints_and_other_models(planar3) -> None:
    xml = """<mujoco><worldbody><body name="b"><joint name="{name}" type="{kind}"/>
      <geom size="0.1"/></body></worldbody></mujoco>"""
    for kind in ("free", "ball"):
        model = mujoco.MjModel.from_xml_string(xml.format(name=f"my_{kind}", kind=kind))
        with pytest.raises(diffik.UnsupportedJoint, match=rf"joint 'my_{kind}' is a {kind} joint"):
            JointTargetTask(model, np.zeros(model.nq))
    task = JointTargetTask(planar3, np.zeros(3))
    other = mink.Configuration(diffik.load_scene("planar7"))
    with pytest.raises(diffik.InvalidInput, match=r"nq = 3, got a configuration with q of shape"):
        task.compute_error(other)


# The seed's step, built from the tasks the way the contract builds levels. -------------


def contract_level(task, configuration: mink.Configuration, dt: float = 1.0):
    """``A = cost J``, ``b = cost (ff - gain e)`` (the shared contract)."""
    cost = np.broadcast_to(task.cost, (task.compute_error(configuration).size,))
    ff = (
        task.compute_feedforward(configuration, dt) if hasattr(task, "compute_feedforward") else 0.0
    )
    return cost[:, None] * task.compute_jacobian(configuration), cost * (
        ff - task.gain * task.compute_error(configuration)
    )


def seed_step(q: np.ndarray, q_des: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The seed's ``0.8 J+ clamp(dx) + 0.8 N (N^T N)^-1 N^T (M (q_des - q))``."""
    jac = planar_jacobian(q)
    dx = TARGET - planar_fk(q)
    if np.linalg.norm(dx) > 2.0:
        dx = dx * 2.0 / np.linalg.norm(dx)
    n = scipy.linalg.null_space(jac)
    proj = n @ np.linalg.solve(n.T @ n, n.T)
    return 0.8 * np.linalg.pinv(jac) @ dx + 0.8 * proj @ (mask * (q_des - q))


def masked_step(q: np.ndarray, q_des: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Level 1 exactly, then least squares of the masked joints only, then minimum norm."""
    jac = planar_jacobian(q)
    dx = TARGET - planar_fk(q)
    if np.linalg.norm(dx) > 2.0:
        dx = dx * 2.0 / np.linalg.norm(dx)
    dq1 = np.linalg.lstsq(jac, 0.8 * dx, rcond=None)[0]
    n = scipy.linalg.null_space(jac)  # Orthonormal basis: dq = dq1 + N z.
    rows = np.flatnonzero(mask)
    z = np.linalg.lstsq(n[rows], 0.8 * (q_des - q)[rows] - dq1[rows], rcond=None)[0]
    return dq1 + n @ z


@settings(derandomize=True, max_examples=40, deadline=None)
@given(
    q=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    q_des=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    mask=st.lists(st.sampled_from([0.0, 1.0]), min_size=3, max_size=3),
)
def test_closed_form_of_the_tasks_is_the_seeds_step(q, q_des, mask) -> None:
    q, q_des, mask = np.array(q), np.array(q_des), np.array(mask)
    if np.linalg.svd(planar_jacobian(q), compute_uv=False)[-1] < 1e-2:
        return  # Near-singular: both sides are ill-conditioned; compared elsewhere.
    model = diffik.load_scene("planar3")
    configuration = configuration_at(model, q)
    tip = VelocityTask("tip", axes="xy", gain=0.8, max_move=2.0)
    tip.set_target([3.0, 3.0, 0.0])
    n = scipy.linalg.null_space(planar_jacobian(q))
    sv = np.linalg.svd(n[np.flatnonzero(mask)], compute_uv=False)
    cases = [("seed", seed_step)]
    if sv.size == 0 or sv.max() > 1e-2:  # Else masked level 2 is algorithmically singular.
        cases.append(("masked", masked_step))
    for formulation, reference in cases:
        posture = JointTargetTask(model, q_des, mask=mask, gain=0.8, formulation=formulation)
        levels = [contract_level(tip, configuration), contract_level(posture, configuration)]
        dq, _ = diffik.task_priority(levels, nv=3)
        np.testing.assert_allclose(dq, reference(q, q_des, mask), atol=1e-9)


def test_seed_experiment_1_iteration_reproduces_the_seeds_figures(planar3) -> None:
    """Iterating the closed form from q = 0 (singular) retraces the seed's run."""
    configuration = mink.Configuration(planar3)
    tip = VelocityTask("tip", axes="xy", gain=0.8, max_move=2.0)
    tip.set_target([3.0, 3.0, 0.0])
    posture = JointTargetTask(planar3, np.zeros(3), mask=np.ones(3), gain=0.8)
    q = np.zeros(3)
    trace: list[float] = []
    for _ in range(100):
        configuration.update(q)
        trace.append(float(np.linalg.norm(TARGET - configuration.data.site("tip").xpos[:2])))
        dq, _ = diffik.task_priority(
            [contract_level(tip, configuration), contract_level(posture, configuration)]
        )
        q = q + dq
        if trace[-1] < 1e-3 and np.linalg.norm(dq) < 1e-3:  # The seed's stopping rule.
            break
    np.testing.assert_allclose(trace[:6], SEED_TRACE_START, atol=1e-4)
    assert len(trace) == SEED_ITERATIONS
    np.testing.assert_allclose(q, SEED_FINAL, atol=1e-9)
    for _ in range(100):  # Past the seed's stop: the exact fixed point.
        configuration.update(q)
        dq, _ = diffik.task_priority(
            [contract_level(tip, configuration), contract_level(posture, configuration)]
        )
        q = q + dq
    np.testing.assert_allclose(q, FIXED_POINT, atol=1e-9)


def test_tasks_work_in_mink_solve_ik_as_weighted_costs(planar3) -> None:
    # Dead-beat position task plus a tiny damping: mink's QP gives the damped least squares.
    configuration = configuration_at(planar3, np.array([0.3, 0.8, 0.5]))
    tip = VelocityTask("tip", axes="xy", gain=1.0)
    tip.set_target([6.0, 5.0, 0.0])
    damping = mink.DampingTask(planar3, cost=1e-3)
    v = mink.solve_ik(configuration, [tip, damping], dt=0.1, solver="daqp", limits=[])
    jac = tip.compute_jacobian(configuration)
    b = -tip.compute_error(configuration)
    lam2 = 1e-3**2 + 1e-12  # DampingTask weighs dq by its cost; mink adds damping 1e-12.
    expected = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(2), b)
    np.testing.assert_allclose(v * 0.1, expected, atol=1e-8)
    # mink knows no feed-forward: a twist changes nothing there (documented).
    tip.set_target([6.0, 5.0, 0.0], velocity=[1.0, 0, 0, 0, 0, 0])
    v2 = mink.solve_ik(configuration, [tip, damping], dt=0.1, solver="daqp", limits=[])
    np.testing.assert_allclose(v2, v, atol=1e-12)


def test_so3_ljacinv_equals_minks() -> None:
    # diffik's inverse left Jacobian of SO(3) (a faster rewrite, with a small-angle series)
    # against mink.SO3.ljacinv, from 1e-3 rad (mink's formula is accurate there) to pi.
    from diffik.tasks.frames import so3_ljacinv

    rng = np.random.default_rng(5)
    for theta in (1e-3, 1e-2, 0.1, 0.5, 1.0, 2.0, 3.0, np.pi - 1e-6):
        axis = rng.normal(size=3)
        phi = theta * axis / np.linalg.norm(axis)
        np.testing.assert_allclose(so3_ljacinv(phi), mink.SO3.ljacinv(phi), rtol=0, atol=1e-9)
    # Below 1e-8 rad mink's formula loses its digits; diffik's series gives I - [phi]x / 2.
    tiny = np.array([1e-10, -2e-10, 3e-10])
    expected = np.eye(3) - 0.5 * np.array(
        [[0.0, -tiny[2], tiny[1]], [tiny[2], 0.0, -tiny[0]], [-tiny[1], tiny[0], 0.0]]
    )
    np.testing.assert_allclose(so3_ljacinv(tiny), expected, rtol=0, atol=1e-15)
