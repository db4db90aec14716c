"""The seed's experiment driven through diffik.solve_ik, singular poses and damping.

The loop ``v = solve_ik(...); configuration.integrate_inplace(v, dt)`` with the seed's
levels from ``q = 0`` must reach the exact fixed point of :mod:`diffik.seed.reference` (the
minimum-norm joints reaching (3, 3)) to 1e-6 with every tight solver.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import pytest

import diffik
from diffik.solve.registry import available_solvers, tight_solvers, tolerance
from tests.helpers.hqp_helpers import SEED_FIXED_POINT, seed_levels


def _run(solver: str, limits: list[Any], steps: int = 80) -> np.ndarray:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.zeros(3))
    levels = seed_levels(model)
    dt = 1.0  # the seed's iteration: q += dq with dq = v dt
    for _ in range(steps):
        v = diffik.solve_ik(cfg, levels, dt, solver, limits=limits)
        cfg.integrate_inplace(v, dt)
    return cfg.q


@pytest.mark.parametrize("solver", tight_solvers())
def test_seed_loop_reaches_the_exact_fixed_point(solver: str) -> None:
    q = _run(solver, [])
    np.testing.assert_allclose(q, SEED_FIXED_POINT, atol=1e-6)
    # |q|^2 of the fixed point (diffik.seed.reference): the minimum-norm solution.
    assert float(q @ q) == pytest.approx(5.1288221279, abs=1e-5)


def _run_dt(solver: str, limits: list[Any], dt: float, steps: int) -> np.ndarray:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.zeros(3))
    levels = seed_levels(model)
    for _ in range(steps):
        cfg.integrate_inplace(diffik.solve_ik(cfg, levels, dt, solver, limits=limits), dt)
    return cfg.q


@pytest.mark.parametrize("solver", ["hdaqp", "daqp", "quadprog"])
def test_singular_start_needs_a_velocity_limit(solver: str) -> None:
    # From the singular q = 0, the first steps are huge; with joint ranges
    # alone the arm ends pinned at them, far from the target; a velocity limit fixes it.
    model = diffik.load_scene("planar3")
    pinned = _run_dt(solver, [mink.ConfigurationLimit(model)], 1.0, 100)
    np.testing.assert_allclose(np.abs(pinned), model.jnt_range[:, 1], atol=1e-6)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    q = _run_dt(solver, limits, 0.1, 600)
    np.testing.assert_allclose(q, SEED_FIXED_POINT, atol=1e-6)


@pytest.mark.parametrize("solver", available_solvers())
def test_singular_start_gives_a_finite_bounded_step(solver: str) -> None:
    # q = 0: the arm is stretched along x, the planar Jacobian has rank 1 (x row zero).
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.zeros(3))
    res = diffik.solve_ik_result(cfg, seed_levels(model), 1.0, solver, limits=[])
    assert np.all(np.isfinite(res.dq))
    # Only the y part of the clamped request 0.8 * 2 * (-3, 1) / sqrt(10) is reachable:
    # J_y = [12, 7, 3], so the minimum-norm step has |J_y dq| = 0.506 and is small.
    j_y = np.array([12.0, 7.0, 3.0])
    dy = 0.8 * 2.0 / np.sqrt(10.0)
    np.testing.assert_allclose(j_y @ res.dq, dy, atol=10 * tolerance(solver))
    assert np.linalg.norm(res.dq) < 1.0


def test_near_singular_step_is_huge_undamped_and_bounded_damped() -> None:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.array([0.0, 1e-6, 0.0]))  # almost stretched: J_x = -1e-6 [7, 7, 3]
    levels = seed_levels(model)
    undamped = diffik.solve_ik(cfg, levels, 1.0, "closed-form", limits=[])
    assert np.linalg.norm(undamped) > 1e4  # the x row is 1e-5 long and asked for -1.5
    for solver in ("closed-form", "daqp", "quadprog"):
        damped = diffik.solve_ik(cfg, levels, 1.0, solver, limits=[], damping=0.5)
        assert np.linalg.norm(damped) < 1.0
    # The cascade's damping is the closed form's (Chiaverini's damped pseudo-inverse).
    np.testing.assert_allclose(
        diffik.solve_ik(cfg, levels, 1.0, "daqp", limits=[], damping=0.5),
        diffik.solve_ik(cfg, levels, 1.0, "closed-form", limits=[], damping=0.5),
        atol=1e-8,
    )


def test_damping_matches_the_projector_formula() -> None:
    rng = np.random.default_rng(4)
    a1, a2 = rng.normal(size=(2, 4)), rng.normal(size=(3, 4))
    b1, b2 = rng.normal(size=2), rng.normal(size=3)
    h = diffik.Hierarchy.from_arrays([(a1, b1), (a2, b2)])
    ref, _ = diffik.task_priority([(a1, b1), (a2, b2)], damping=0.3)
    for solver in ("closed-form", "daqp", "cvxopt"):
        dq = diffik.solve_hierarchy(h, solver, damping=0.3).dq
        np.testing.assert_allclose(dq, ref, atol=1e-7)


def test_solve_ik_result_reports_the_solve() -> None:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.array([0.2, 0.4, -0.3]))
    levels = seed_levels(model)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model, scale=0.2)]
    res = diffik.solve_ik_result(cfg, levels, 0.01, "daqp", limits=limits)
    np.testing.assert_allclose(res.v, res.dq / 0.01, rtol=1e-15)
    np.testing.assert_allclose(res.v, diffik.solve_ik(cfg, levels, 0.01, "daqp", limits=limits))
    assert (res.backend, res.solver, res.fallback) == ("cascade", "daqp", None)
    assert res.active_limits == ("VelocityLimit",)
    assert 0.0 < res.solve_time < 1.0
    h = diffik.build_hierarchy(cfg, levels, 0.01, limits)
    a, b = h.levels[0].A, h.levels[0].b
    assert res.level_residuals[0] == pytest.approx(float(np.linalg.norm(a @ res.dq - b)))
