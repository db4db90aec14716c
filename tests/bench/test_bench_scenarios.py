"""The scenario generators and the methods, against closed forms and the seed's figures."""

import math

import mink
import mujoco
import numpy as np
import pytest

import diffik
import diffik.solve.registry
from diffik.bench import scenarios
from diffik.bench.episode import MujocoEpisode
from diffik.bench.methods import (
    BASELINE,
    Diffik,
    MinkWeighted,
    NumpyPinv,
    WeightedCost,
    make_method,
)
from diffik.seed import reference as seed

#: The seed's exact fixed point of experiment 1 (diffik.seed.reference).
SEED_FIXED_POINT = np.array(seed.FIXED_POINT)


def episode(name: str, run: int = 0) -> MujocoEpisode:
    built = scenarios.get_scenario(name).build(run)
    assert isinstance(built, MujocoEpisode)
    return built


def test_every_scenario_builds_what_it_declares() -> None:
    every = scenarios.scenario_names()
    assert len(every) == len(set(every)) == 19
    names = [n for n in every if "robot" not in scenarios.get_scenario(n).tags]
    assert len(names) == 15  # the four robot-<name> ones: tests/bench/test_bench_robots.py
    for n in scenarios.SCALING_LINKS:
        assert f"scale-planar{n}" in names
    for name in names:
        sc = scenarios.get_scenario(name)
        ep = episode(name)
        assert ep.nlevels == sc.nlevels == len(ep.levels), name
        model = ep.model
        assert model.nv == sc.nlinks, name
        lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
        assert np.all(ep.q >= lo) and np.all(ep.q <= hi), name
        ep.begin_step(0)
        h = ep.hierarchy()
        assert h.G.shape[0] > 0, name  # joint range and velocity limits are hard rows
        assert sorted(h.limit_names) == ["ConfigurationLimit", "VelocityLimit"], name
        assert sc.quick_steps < sc.steps
    with pytest.raises(diffik.InvalidInput, match="unknown scenario 'x': expected one of seed"):
        scenarios.get_scenario("x")


def test_baseline_is_the_seed_iteration_and_reaches_its_fixed_point() -> None:
    ep = episode("seed")
    method = NumpyPinv()
    method.prepare(ep)
    for k in range(60):
        ep.begin_step(k, update=False)
        ep.advance(method.step(ep))
    np.testing.assert_allclose(ep.q, SEED_FIXED_POINT, atol=1e-8)


def test_baseline_step_equals_the_closed_form_of_the_scenario_levels() -> None:
    rng = np.random.default_rng(7)
    for name in ("seed", "circle", "arm7-seed"):
        ep = episode(name)
        method = NumpyPinv()
        method.prepare(ep)
        for k in range(3):
            ep.configuration.update(ep.q + 0.3 * rng.standard_normal(ep.model.nq))
            ep.begin_step(k)
            levels = [(lv.A, lv.b) for lv in ep.hierarchy().levels]
            dq_closed, _ = diffik.task_priority(levels)
            np.testing.assert_allclose(method.step(ep), dq_closed, atol=1e-9, err_msg=name)
            dq1, _ = diffik.task_priority(levels[:1])
            np.testing.assert_allclose(method.step_primary(ep), dq1, atol=1e-9, err_msg=name)


def test_circle_target_moves_on_the_circle_with_its_derivative() -> None:
    ep = episode("circle")
    tip = ep.levels[0][0]
    start = np.array(scenarios._tip((5.0, 4.0, 3.0), scenarios.CIRCLE_Q0))
    center = np.array([start[0] - 2.0, start[1], 0.0])
    positions = []
    for k in range(4):
        ep.begin_step(k)
        p = tip.target_position
        assert np.linalg.norm(p - center) == pytest.approx(2.0)
        positions.append(p)
    ep.begin_step(0)
    np.testing.assert_allclose(positions[0][:2], start, atol=1e-12)
    # The feed-forward velocity is d/dt of the schedule: central difference at step 1.
    ep.begin_step(1)
    fd = (positions[2] - positions[0]) / (2 * ep.dt)
    np.testing.assert_allclose(tip.target_velocity[:3], fd, rtol=1e-2)
    np.testing.assert_allclose(ep.seed.velocity, tip.target_velocity[:3])  # type: ignore[union-attr]


def test_arm7_targets_are_seeded_reachable_poses() -> None:
    a0, a0_again, a1 = episode("arm7-poses", 0), episode("arm7-poses", 0), episode("arm7-poses", 1)
    t0, t1 = a0.levels[0][0].target_position, a1.levels[0][0].target_position
    np.testing.assert_array_equal(t0, a0_again.levels[0][0].target_position)
    assert np.linalg.norm(t0 - t1) > 1e-3
    assert np.linalg.norm(t0 - np.array([0.0, 0.0, 0.36])) < 0.42 + 0.40 + 0.15  # within reach
    assert [type(e[0]).__name__ for e in a0.levels] == [
        "VelocityTask",
        "PostureTask",
        "DampingTask",
    ]
    home = a0.model.key("home").qpos
    np.testing.assert_array_equal(a0.q, home)


def test_joint_limit_scenario_pins_joint_two_at_its_limit() -> None:
    ep = episode("joint-limit")
    assert SEED_FIXED_POINT[1] > ep.model.jnt_range[1, 1] == 1.5  # the free optimum is beyond it
    method = make_method("hdaqp", "hdaqp")
    method.prepare(ep)
    for k in range(80):
        ep.begin_step(k)
        ep.advance(method.step(ep))
    ep.begin_step(80)
    assert ep.q[1] == pytest.approx(1.5, abs=1e-6)
    assert ep.primary_error() < 1e-6  # and (3, 3) is still reached


def test_weighted_peer_is_the_weighted_least_squares_step() -> None:
    ep = episode("seed")
    ep.configuration.update(np.array([0.3, 0.9, 0.6]))
    ep.begin_step(0)
    (a1, b1), (a2, b2) = [(lv.A, lv.b) for lv in ep.hierarchy().levels]
    w = 1e-2
    rows = WeightedCost(ep.levels[1][0], w, ep.dt).compute_qp_residual(ep.configuration)
    np.testing.assert_allclose(rows[0], w * a2)
    np.testing.assert_allclose(rows[1], w * b2)
    peer = MinkWeighted(w, "daqp")
    ep.limits = []
    peer.prepare(ep)
    hess = a1.T @ a1 + w * w * a2.T @ a2 + 1e-12 * np.eye(3)
    expected = np.linalg.solve(hess, a1.T @ b1 + w * w * a2.T @ b2)
    np.testing.assert_allclose(peer.step(ep), expected, atol=1e-9)
    assert isinstance(peer._tasks[0], mink.tasks.BaseTask)
    # With a feed-forward (the circle), the cost rows are still diffik's level rows.
    circle = episode("circle")
    circle.begin_step(3)
    level1 = circle.hierarchy().levels[0]
    assert np.linalg.norm(circle.levels[0][0].compute_feedforward(circle.configuration, 0.05)) > 0
    jac, rhs, mu = WeightedCost(circle.levels[0][0], 1.0, circle.dt).compute_qp_residual(
        circle.configuration
    )
    np.testing.assert_allclose(jac, level1.A)
    np.testing.assert_allclose(rhs, level1.b)
    assert mu == 0.0


def test_method_keys_cover_every_installed_solver() -> None:
    seed = scenarios.get_scenario("seed")
    keys = scenarios.method_keys(seed)
    assert keys[0] == BASELINE
    cascade = {s for m, s in keys if m == "cascade"}
    assert cascade == set(diffik.solve.registry.available_solvers()) - {"hdaqp", "closed-form"}
    assert ("hdaqp", "hdaqp") in keys and ("closed-form", "closed-form") in keys
    assert {m for m, _ in keys if m.startswith("mink")} == {
        "mink-1e-03",
        "mink-1e-02",
        "mink-1e-01",
    }
    quick = scenarios.method_keys(seed, quick=True)
    assert quick[0] == BASELINE and set(quick) < set(keys)
    assert {s for _, s in quick[1:]} <= set(scenarios.QUICK_SOLVERS)
    with pytest.raises(diffik.InvalidInput, match="unknown benchmark method"):
        make_method("nope", "daqp")


def test_planar_scaling_arms_share_a_group_and_the_seed_target() -> None:
    for n in scenarios.SCALING_LINKS:
        sc = scenarios.get_scenario(f"scale-planar{n}")
        assert sc.group == "scaling"
        ep = episode(sc.name)
        data = mujoco.MjData(ep.model)
        mujoco.mj_kinematics(ep.model, data)
        assert data.site("tip").xpos[0] == pytest.approx(12.0)  # every arm reaches 12 m
        np.testing.assert_array_equal(ep.levels[0][0].target_position, [3.0, 3.0, 0.0])


DIFFIK_METHODS = [("closed-form", "closed-form"), ("hdaqp", "hdaqp"), ("cascade", "daqp")]


@pytest.mark.parametrize(("method", "solver"), DIFFIK_METHODS)
def test_diffik_method_follows_the_moving_targets_with_one_solver(method: str, solver: str) -> None:
    """One IKSolver per episode: each step is the step of that step's rows (the circle's
    target moves), against the projector without limits and the functional call with them."""
    from diffik.hqp.projector import task_priority

    ep = episode("circle")
    runner = make_method(method, solver)
    assert isinstance(runner, Diffik)
    runner.prepare(ep)
    limits = [] if solver == "closed-form" else ep.limits
    moved = []
    for k in range(6):
        ep.begin_step(k)
        dq = np.asarray(runner.step(ep))
        first = np.asarray(runner.step_primary(ep))
        if solver == "closed-form":
            rows = [(lv.A, lv.b) for lv in ep.hierarchy().levels]
            np.testing.assert_allclose(dq, task_priority(rows)[0], atol=1e-12)
            np.testing.assert_allclose(first, task_priority(rows[:1])[0], atol=1e-12)
        expected = diffik.solve_ik_result(ep.configuration, ep.levels, ep.dt, solver, limits).dq
        np.testing.assert_allclose(dq, expected, rtol=1e-12, atol=1e-14)
        one = diffik.solve_ik_result(ep.configuration, ep.levels[:1], ep.dt, solver, limits).dq
        np.testing.assert_allclose(first, one, rtol=1e-12, atol=1e-14)
        build, solve = runner.breakdown(ep)
        assert math.isfinite(build) and build > 0.0  # measured (no bound: a loaded machine)
        assert math.isfinite(solve) and solve > 0.0
        np.testing.assert_allclose(runner.step(ep), dq, rtol=1e-12, atol=1e-14)
        moved.append(np.asarray(ep.levels[0][0].target_position, dtype=float).copy())
        ep.advance(dq)
    assert np.ptp(np.array(moved), axis=0).max() > 1e-3  # the target did move
