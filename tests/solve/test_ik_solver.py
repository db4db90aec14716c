"""The stateful solver: the same hierarchy and answer as the functional path, checks kept.

References: :func:`diffik.build_hierarchy` and :func:`diffik.solve_ik_result` (the
validated functional path), the seed's exact fixed point, and the error messages of the
functional path. Every comparison of built rows is exact (the same formula runs).
"""

from __future__ import annotations

from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.hqp.problem import Hierarchy
from diffik.solve.ik_solver import IKSolver
from diffik.solve.registry import tolerance
from diffik.tasks.inequality import HalfPlaneTask, JointRangeTask
from tests.helpers.hqp_helpers import SEED_FIXED_POINT, seed_levels

DT = 0.01


def walk(nq: int, count: int, seed: int = 0) -> list[np.ndarray]:
    """A seeded short walk of configurations around (0.4, 0.8, -0.6, ...)."""
    rng = np.random.default_rng(seed)
    base = np.resize([0.4, 0.8, -0.6], nq)
    return [base + 0.3 * rng.standard_normal(nq) for _ in range(count)]


def assert_same_hierarchy(a: Hierarchy, b: Hierarchy) -> None:
    """Bit-for-bit equal rows, bounds, names and layout."""
    assert len(a.levels) == len(b.levels)
    for la, lb in zip(a.levels, b.levels, strict=True):
        for x, y in ((la.A, lb.A), (la.b, lb.b), (la.C, lb.C), (la.d, lb.d)):
            assert x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        assert la.names == lb.names
    np.testing.assert_array_equal(a.G, b.G)
    np.testing.assert_array_equal(a.h, b.h)
    assert a.limit_names == b.limit_names and a.limit_slices == b.limit_slices
    assert (a.general is None) == (b.general is None)
    if a.general is not None and b.general is not None:
        np.testing.assert_array_equal(a.general, b.general)
    assert (a.box is None) == (b.box is None)
    if a.box is not None and b.box is not None:
        np.testing.assert_array_equal(a.box[0], b.box[0])
        np.testing.assert_array_equal(a.box[1], b.box[1])


@pytest.mark.parametrize("solver", ["hdaqp", "daqp", "quadprog", "closed-form"])
def test_every_step_equals_the_functional_path(planar3: mujoco.MjModel, solver: str) -> None:
    levels = seed_levels(planar3)
    limits: list[Any] = (
        [] if solver == "closed-form" else [mink.ConfigurationLimit(planar3),
                                            diffik.velocity_limit(planar3)]
    )  # fmt: skip
    ik = IKSolver(planar3, levels, DT, solver, limits)
    cfg = mink.Configuration(planar3)
    active = set()
    for q in walk(3, 12):
        cfg.update(q)
        assert_same_hierarchy(ik.build(cfg), diffik.build_hierarchy(cfg, levels, DT, limits))
        mine, ref = ik.solve(cfg), diffik.solve_ik_result(cfg, levels, DT, solver, limits)
        tol = tolerance(solver) * max(1.0, np.abs(ref.dq).max())
        np.testing.assert_allclose(mine.dq, ref.dq, rtol=0.0, atol=tol)
        np.testing.assert_allclose(mine.v, mine.dq / DT, rtol=1e-15)
        np.testing.assert_allclose(mine.level_residuals, ref.level_residuals, atol=10 * tol)
        assert mine.active_limits == ref.active_limits
        assert (mine.backend, mine.solver, mine.fallback) == (ref.backend, solver, None)
        np.testing.assert_allclose(ik.solve_v(cfg), mine.v, rtol=0.0, atol=tol / DT)
        active |= set(mine.active_limits)
    if limits:
        assert "VelocityLimit" in active  # the walk does exercise an active box


def test_seed_iteration_reaches_the_exact_fixed_point(planar3: mujoco.MjModel) -> None:
    # dt = 1 and gains 0.8: each step is the seed's dq = 0.8 J+ clamp(dx) + 0.8 P M (0 - q).
    for solver in ("closed-form", "hdaqp"):
        ik = IKSolver(planar3, seed_levels(planar3), 1.0, solver, [])
        cfg = mink.Configuration(planar3, np.array([0.4, 0.8, -0.6]))
        for _ in range(200):
            cfg.integrate_inplace(ik.solve_v(cfg), 1.0)
        np.testing.assert_allclose(cfg.q, SEED_FIXED_POINT, atol=1e-8)


def test_one_hierarchy_rewritten_in_place(planar3: mujoco.MjModel) -> None:
    levels = seed_levels(planar3)
    ik = IKSolver(planar3, levels, DT)
    cfg = mink.Configuration(planar3)
    q1, q2 = walk(3, 2)
    cfg.update(q1)
    first = ik.build(cfg)
    a1 = first.levels[0].A.copy()
    cfg.update(q2)
    second = ik.build(cfg)
    assert second is first and np.shares_memory(second.levels[0].A, first.levels[0].A)
    assert not np.array_equal(second.levels[0].A, a1)
    assert_same_hierarchy(second, diffik.build_hierarchy(cfg, levels, DT))


def test_a_shape_change_lays_the_rows_out_again(planar3: mujoco.MjModel) -> None:
    tip = diffik.VelocityTask("tip", axes="xy", gain=0.8, cost=[1.0, 1.0])
    tip.set_target(position=[3.0, 3.0, 0.0])
    joints = diffik.JointTargetTask(planar3, np.zeros(3), gain=0.5, formulation="masked")
    levels: list[list[Any]] = [[tip], [joints]]
    ik = IKSolver(planar3, levels, DT, "hdaqp", [])
    cfg = mink.Configuration(planar3, walk(3, 1)[0])
    changes = [
        lambda: joints.set_target(np.full(3, 0.2), mask=[1, 0, 1]),  # 3 rows -> 2
        lambda: setattr(tip, "cost", np.array([1.0, 0.0])),  # a row of cost 0 is dropped
        lambda: joints.set_target(np.full(3, 0.2), mask=[1, 1, 1]),  # 2 rows -> 3
        lambda: setattr(tip, "cost", np.array([2.0, 0.5])),
    ]
    for change in [lambda: None, *changes]:
        change()
        built, ref = ik.build(cfg), diffik.build_hierarchy(cfg, levels, DT, [])
        assert_same_hierarchy(built, ref)
        v_ref: np.ndarray = diffik.solve_ik(cfg, levels, DT, "hdaqp", [])
        np.testing.assert_allclose(ik.solve(cfg).dq, v_ref * DT, atol=1e-9)
    assert [lv.A.shape[0] for lv in ik.build(cfg).levels] == [2, 3]


def test_soft_inequality_levels_and_general_hard_limits(planar3: mujoco.MjModel) -> None:
    wall = HalfPlaneTask("tip", normal=[0.0, 1.0], offset=1.0)
    levels = [[wall], *seed_levels(planar3)]
    limits = [JointRangeTask(planar3, margin=0.2), diffik.velocity_limit(planar3)]
    ik = IKSolver(planar3, levels, DT, "daqp", limits)
    cfg = mink.Configuration(planar3)
    for q in walk(3, 6, seed=3):
        cfg.update(q)
        built = ik.build(cfg)
        # The general path (JointRangeTask is no box limit), its unit rows still a box.
        assert ik.builder.hard.stack is None and built.levels[0].C.shape[0] == 1
        assert built.box is not None and built.general is not None and not built.general.size
        assert_same_hierarchy(built, diffik.build_hierarchy(cfg, levels, DT, limits))
        np.testing.assert_allclose(
            ik.solve(cfg).dq,
            diffik.solve_ik_result(cfg, levels, DT, "daqp", limits).dq,
            atol=tolerance("daqp"),
        )


def test_a_joint_outside_its_range_is_recovered_as_in_build_hierarchy(
    planar3: mujoco.MjModel,
) -> None:
    levels = seed_levels(planar3)
    limits = [mink.ConfigurationLimit(planar3), diffik.velocity_limit(planar3)]
    ik = IKSolver(planar3, levels, DT, "hdaqp", limits)
    cfg = mink.Configuration(planar3)
    for q in ([3.9, 0.2, -0.1], [0.3, 0.2, -0.1], [-4.0, 0.2, 3.8], [0.3, 0.2, -0.1]):
        cfg.update(np.array(q))
        built = ik.build(cfg)
        assert_same_hierarchy(built, diffik.build_hierarchy(cfg, levels, DT, limits))
        assert built.box is not None and np.all(built.box[0] <= built.box[1])
    cfg.update(np.array([3.9, 0.2, -0.1]))
    dq = ik.solve(cfg).dq
    assert dq[0] < 0.0  # back toward the range, at the velocity limit
    assert dq[0] == pytest.approx(-DT * diffik.velocity_limit(planar3).limit[0], rel=1e-6)


class Flaky:
    """A task whose error turns NaN on its third evaluation."""

    gain, cost = 1.0, 1.0

    def __init__(self) -> None:
        self.calls = 0

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        self.calls += 1
        return np.array([np.nan if self.calls >= 3 else 0.1, 0.0])

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return np.ones((2, 3))


def test_bad_values_at_run_time_name_the_task(planar3: mujoco.MjModel) -> None:
    ik = IKSolver(planar3, [[Flaky()]], DT, "hdaqp", [])
    cfg = mink.Configuration(planar3)
    ik.build(cfg)  # the validated first step
    ik.build(cfg)  # the fast path
    with pytest.raises(
        diffik.InvalidInput, match=r"level 1, entry 1 \(Flaky\): the task's error must be finite"
    ):
        ik.build(cfg)
    posture = mink.PostureTask(planar3, cost=1.0)
    ik = IKSolver(planar3, [seed_levels(planar3)[0], [posture]], DT)
    with pytest.raises(diffik.InvalidInput, match=r"level 2, entry 1 \(PostureTask\): .*target"):
        ik.solve(cfg)
    cfg.data.qpos[1] = np.nan
    with pytest.raises(diffik.InvalidInput, match=r"the configuration q must be finite"):
        IKSolver(planar3, seed_levels(planar3), DT).solve(cfg)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"levels": []}, diffik.InvalidInput, r"levels must be a non-empty sequence"),
        ({"levels": [[]]}, diffik.InvalidInput, r"level 1 must be a non-empty sequence"),
        ({"levels": "tip"}, diffik.InvalidInput, r"levels must be a non-empty sequence"),
        ({"levels": [["posture"]]}, diffik.InvalidInput,
         r"level 1, entry 1 \(str\): 'posture' is neither a task"),
        ({"limits": [3]}, diffik.InvalidInput, r"limit 1 \(int\): 3 has no compute_qp"),
        ({"solver": "mosek"}, diffik.UnknownSolver, r"unknown solver 'mosek'"),
        ({"fallback": ["mosek"]}, diffik.UnknownSolver, r"unknown solver 'mosek'"),
        ({"dt": 0.0}, diffik.InvalidInput, r"dt must be a positive finite number"),
        ({"model": "planar3"}, diffik.InvalidInput,
         r"model must be a mujoco.MjModel or a mink.Configuration, got 'planar3'"),
    ],
)  # fmt: skip
def test_bad_construction_fails_at_once(
    planar3: mujoco.MjModel, kwargs: dict[str, Any], error: type[Exception], message: str
) -> None:
    args: dict[str, Any] = {"model": planar3, "levels": seed_levels(planar3), "dt": DT}
    args.update(kwargs)
    with pytest.raises(error, match=message):
        IKSolver(**args)


def test_dt_per_call_and_foreign_configurations(planar3: mujoco.MjModel) -> None:
    levels = seed_levels(planar3)
    ik = IKSolver(mink.Configuration(planar3), levels)  # a configuration gives its model
    cfg = mink.Configuration(planar3, walk(3, 1)[0])
    with pytest.raises(diffik.InvalidInput, match=r"dt must be given \(to the call or to IKSolver"):
        ik.solve(cfg)
    for dt in (0.01, 0.05):
        np.testing.assert_allclose(
            ik.solve(cfg, dt).v, diffik.solve_ik(cfg, levels, dt, limits=None), atol=1e-7 / dt
        )
    with pytest.raises(diffik.InvalidInput, match=r"dt must be a positive finite number"):
        ik.solve(cfg, -1.0)
    arm7 = mink.Configuration(diffik.load_scene("arm7"))
    with pytest.raises(diffik.InvalidInput, match=r"nq = 7, nv = 7: expected the solver's"):
        ik.solve(arm7, DT)
    with pytest.raises(diffik.InvalidInput, match=r"must be a mink.Configuration"):
        ik.solve(planar3, DT)


def test_the_controller_builds_with_its_solver(planar3: mujoco.MjModel) -> None:
    tip, joints = diffik.seed_levels(planar3, dt=DT)
    tip.set_target(position=[3.0, 3.0, 0.0])
    controller = diffik.Controller(planar3, [[tip], [joints]], dt=DT, chatter_guard=False)
    assert isinstance(controller.ik, IKSolver)
    data = mujoco.MjData(planar3)
    data.qpos[:] = walk(3, 1)[0]
    record = controller.step(data)
    cfg = mink.Configuration(planar3, data.qpos.copy())
    ref = diffik.solve_ik_result(cfg, [[tip], [joints]], DT, "hdaqp", controller.limits)
    np.testing.assert_allclose(record.v, ref.v, atol=1e-7 / DT)
    assert record.active_limits == ref.active_limits


def test_feed_forward_and_orientation_rows_follow_every_change() -> None:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model, np.array(model.key("home").qpos))
    pose = diffik.VelocityTask("tip", axes="pose", gain=0.5, max_move=0.2)
    pose.set_target_from_configuration(cfg)
    posture = mink.PostureTask(model, cost=0.3, gain=0.5)
    posture.set_target(cfg.q)
    levels: list[list[Any]] = [[pose], [posture], [mink.DampingTask(model, cost=1.0)]]
    ik = IKSolver(model, levels, DT)
    rng = np.random.default_rng(5)
    for k, q in enumerate(walk(7, 8, seed=5)):
        cfg.update(q)
        twist = rng.uniform(-0.3, 0.3, 6)
        rotation = mink.SO3.exp(rng.uniform(-0.4, 0.4, 3)).as_matrix()
        pose.set_target(orientation=rotation if k % 2 else None, velocity=twist)
        built = ik.build(cfg)
        assert_same_hierarchy(built, diffik.build_hierarchy(cfg, levels, DT))
        # Level 1's right-hand side: cost * (dt * twist - gain * e), e from a fresh task.
        fresh = diffik.VelocityTask("tip", axes="pose", gain=0.5, max_move=0.2)
        fresh.set_target(position=pose.target_position, orientation=pose.target_orientation)
        np.testing.assert_allclose(
            built.levels[0].b, DT * twist - 0.5 * fresh.compute_error(cfg), atol=1e-14
        )


def test_the_rotation_log_is_recomputed_when_pose_or_target_change() -> None:
    model = diffik.load_scene("arm7")
    q1, q2 = walk(7, 2, seed=8)
    cfg = mink.Configuration(model, q1)
    task = diffik.VelocityTask("tip", axes="orientation", gain=1.0)
    targets = [mink.SO3.exp(np.array(w)).as_matrix() for w in ([0.3, 0, 0], [0, -0.5, 0.2])]
    for rotation in targets:
        task.set_target(orientation=rotation)
        for q in (q1, q2, q1):  # pose changes, then back to a pose seen before
            cfg.update(q)
            fresh = diffik.VelocityTask("tip", axes="orientation", gain=1.0)
            fresh.set_target(orientation=rotation)
            np.testing.assert_array_equal(task.compute_error(cfg), fresh.compute_error(cfg))
            np.testing.assert_array_equal(task.compute_jacobian(cfg), fresh.compute_jacobian(cfg))


def _limit_changes(model: mujoco.MjModel) -> list[tuple[str, Any]]:
    """Each way a user changes a box limit between steps, as a function of the limits."""

    def slower(limits: list[Any]) -> None:  # mink keeps VelocityLimit.limit read-only
        limits[1].limit = limits[1].limit * 0.1

    def narrower(limits: list[Any]) -> None:  # ConfigurationLimit.upper is writeable
        limits[0].upper[1] = 0.45

    def softer(limits: list[Any]) -> None:
        limits[0].gain = 0.05

    return [("velocity", slower), ("bound in place", narrower), ("gain", softer)]


@pytest.mark.parametrize("change", range(3))
def test_a_limit_changed_between_steps_takes_effect_at_the_next(
    planar3: mujoco.MjModel, change: int
) -> None:
    """mink reads a limit's values at every call. Before, the box laid out when the
    IKSolver (or the functional call's reused builder) was made kept the old bounds: a
    VelocityLimit slowed to a tenth still let the joints move at full speed."""
    name, edit = _limit_changes(planar3)[change]
    levels = seed_levels(planar3)
    limits = [mink.ConfigurationLimit(planar3, gain=0.5), diffik.velocity_limit(planar3)]
    cfg = mink.Configuration(planar3)
    cfg.update(np.array([0.4, 0.42, -3.45]))
    solver = IKSolver(planar3, levels, DT, limits=limits)
    before = solver.solve_v(cfg)
    functional = diffik.solve_ik(cfg, levels, DT, limits=limits)
    np.testing.assert_allclose(functional, before, atol=1e-9)
    edit(limits)
    fresh = diffik.solve_hierarchy(diffik.build_hierarchy(cfg, levels, DT, limits)).dq / DT
    assert np.abs(fresh - before).max() > 1e-3, name  # the change matters here
    assert_same_hierarchy(solver.build(cfg, DT), diffik.build_hierarchy(cfg, levels, DT, limits))
    np.testing.assert_allclose(solver.solve_v(cfg), fresh, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(diffik.solve_ik(cfg, levels, DT, limits=limits), fresh, atol=1e-9)
