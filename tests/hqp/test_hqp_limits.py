"""With hard limits active: the limits hold, level 1 is a bounded least-squares optimum
and level 2 is optimal among level 1's optima; soft inequalities inside a level.

References are independent of diffik's backends: ``scipy.optimize.lsq_linear`` for the
bounded level 1, and an exhaustive active-set search (every variable at its lower
bound, its upper bound or free; nv <= 4) for the lexicographic level 2.
"""

from __future__ import annotations

import itertools

import mink
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

import diffik
from diffik.solve.registry import available_solvers, tolerance
from tests.helpers.hqp_helpers import seed_levels

QP_SOLVERS = [s for s in available_solvers() if s != "closed-form"]


def _box_rows(lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = lb.size
    return np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([ub, -lb])


def _box_of(h: diffik.Hierarchy) -> tuple[np.ndarray, np.ndarray]:
    """The box ``lb <= dq <= ub`` of hard rows that are all of the form ``+-e_i``."""
    lb, ub = np.full(h.nv, -np.inf), np.full(h.nv, np.inf)
    for g, bound in zip(h.G, h.h, strict=True):
        (i,) = np.flatnonzero(g)
        if g[i] > 0:
            ub[i] = min(ub[i], bound / g[i])
        else:
            lb[i] = max(lb[i], bound / g[i])
    return lb, ub


def _lexicographic_reference(
    a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """``(r1, r2)``: level 1's bounded optimum, then level 2's among level 1's optima."""
    ref1 = scipy.optimize.lsq_linear(a1, b1, bounds=(lb, ub), method="bvls", tol=1e-14)
    y1 = a1 @ ref1.x  # unique at the optimum (strictly convex in a1 x)
    best = np.inf
    n = lb.size
    for pattern in itertools.product((0, 1, 2), repeat=n):  # 0 free, 1 at lb, 2 at ub
        fixed = np.array([p != 0 for p in pattern])
        value = np.where(np.array(pattern) == 1, lb, ub)
        free = ~fixed
        rhs1 = y1 - a1[:, fixed] @ value[fixed]
        rhs2 = b2 - a2[:, fixed] @ value[fixed]
        a1f, a2f = a1[:, free], a2[:, free]
        if free.any():
            x0 = np.linalg.lstsq(a1f, rhs1, rcond=None)[0]
            if np.linalg.norm(a1f @ x0 - rhs1) > 1e-9 * max(1.0, float(np.linalg.norm(rhs1))):
                continue
            null = scipy.linalg.null_space(a1f)
            if null.shape[1]:
                w = np.linalg.lstsq(a2f @ null, rhs2 - a2f @ x0, rcond=None)[0]
                x0 = x0 + null @ w
        else:
            x0 = np.zeros(0)
            if np.linalg.norm(rhs1) > 1e-9 * max(1.0, float(np.linalg.norm(y1))):
                continue
        x = value.copy()
        x[free] = x0
        if np.all(x >= lb - 1e-9) and np.all(x <= ub + 1e-9):
            best = min(best, float(np.linalg.norm(a2 @ x - b2)))
    return float(np.linalg.norm(a1 @ ref1.x - b1)), best


def _array_cases(count: int, seed: int) -> list[diffik.Hierarchy]:
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(count):
        nv = int(rng.integers(3, 5))
        a1 = rng.normal(size=(int(rng.integers(1, nv)), nv))
        a2 = rng.normal(size=(nv, nv))
        b1 = rng.normal(scale=3.0, size=int(a1.shape[0]))
        b2 = rng.normal(scale=3.0, size=nv)
        lb, ub = -rng.uniform(0.2, 1.0, nv), rng.uniform(0.2, 1.0, nv)
        g, h = _box_rows(lb, ub)
        cases.append(diffik.Hierarchy.from_arrays([(a1, b1), (a2, b2)], G=g, h=h))
    return cases


def _scene_cases() -> list[diffik.Hierarchy]:
    """The seed's levels on planar3 with a tight velocity limit and the joint ranges."""
    model = diffik.load_scene("planar3")
    rng = np.random.default_rng(2)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model, scale=0.3)]
    cases = []
    for _ in range(4):
        cfg = mink.Configuration(model)
        cfg.update(rng.uniform(-3.3, 3.3, 3))
        cases.append(diffik.build_hierarchy(cfg, seed_levels(model), 0.05, limits))
    return cases


CASES = _array_cases(8, seed=7) + _scene_cases()


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_limits_hold_and_levels_are_lexicographic_optima(solver: str) -> None:
    tol = tolerance(solver)
    any_active = False
    for h in CASES:
        sol = diffik.solve_hierarchy(h, solver)
        scale = max(1.0, float(np.abs(h.h).max()))
        assert np.all(h.G @ sol.dq <= h.h + tol * scale), "a hard limit is violated"
        lb, ub = _box_of(h)
        a1, b1, a2, b2 = h.levels[0].A, h.levels[0].b, h.levels[1].A, h.levels[1].b
        r1, r2 = _lexicographic_reference(a1, b1, a2, b2, lb, ub)
        atol = 10 * tol * max(1.0, r1, r2, float(np.abs(b1).max()), float(np.abs(b2).max()))
        assert sol.level_residuals[0] == pytest.approx(r1, abs=atol)
        assert sol.level_residuals[1] == pytest.approx(r2, abs=atol)
        any_active = any_active or bool(sol.active_limits)
    assert any_active  # the cases do exercise active limits


def test_active_limits_names_the_limits_at_their_bounds() -> None:
    (h,) = _scene_cases()[:1]
    sol = diffik.solve_hierarchy(h, "hdaqp")
    # The scaled velocity limit binds: some |dq_i| = dt * 0.3 * vmax.
    vmax = diffik.velocity_limit(diffik.load_scene("planar3"), scale=0.3).limit
    assert "VelocityLimit" in sol.active_limits
    assert np.isclose(np.abs(sol.dq).max(), 0.05 * vmax.max(), rtol=1e-9)
    free = diffik.solve_hierarchy(
        diffik.Hierarchy.from_arrays([(np.eye(2), np.zeros(2))], G=np.eye(2), h=np.ones(2)),
        "hdaqp",
    )
    assert free.active_limits == ()


def test_box_fast_path_rows_equal_minks() -> None:
    model = diffik.load_scene("planar7")
    cfg = mink.Configuration(model)
    cfg.update(np.linspace(-1.0, 1.2, 7))
    limits = [mink.ConfigurationLimit(model, gain=0.7), diffik.velocity_limit(model, scale=0.5)]
    posture = mink.PostureTask(model, cost=1.0)
    posture.set_target(np.zeros(7))
    h = diffik.build_hierarchy(cfg, [[posture]], 0.02, limits)
    g = np.vstack([np.asarray(lim.compute_qp_inequalities(cfg, 0.02).G) for lim in limits])
    hh = np.concatenate([np.asarray(lim.compute_qp_inequalities(cfg, 0.02).h) for lim in limits])
    np.testing.assert_array_equal(h.G, g)
    np.testing.assert_allclose(h.h, hh, rtol=0, atol=1e-14)
    assert h.limit_names == ("ConfigurationLimit", "VelocityLimit")
    assert h.limit_slices == (slice(0, 14), slice(14, 28))
    assert h.box is not None
    lb, ub = h.box
    np.testing.assert_allclose(ub, np.minimum(hh[:7], hh[14:21]), atol=1e-15)
    np.testing.assert_allclose(lb, -np.minimum(hh[7:14], hh[21:28]), atol=1e-15)


# Soft inequalities at level 1 (Kanoun et al. 2011), on arrays: level 1 asks
# x_0 <= -1 (a half-plane), level 2 pulls every variable to 2.


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_reachable_half_plane_is_respected(solver: str) -> None:
    n = 3
    c = np.array([[1.0, 0.0, 0.0]])
    h = diffik.Hierarchy.from_arrays(
        [(None, None, c, np.array([-1.0])), (np.eye(n), 2.0 * np.ones(n))], nv=n
    )
    sol = diffik.solve_hierarchy(h, solver)
    tol = 10 * tolerance(solver)
    np.testing.assert_allclose(sol.dq, [-1.0, 2.0, 2.0], atol=tol)
    assert sol.level_residuals[0] == pytest.approx(0.0, abs=tol)
    assert sol.level_residuals[1] == pytest.approx(3.0, abs=tol)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_unreachable_half_planes_are_violated_least(solver: str) -> None:
    # x_0 <= -1 and x_0 >= 1 cannot both hold: the least violation is x_0 = 0, sqrt(2).
    c = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = diffik.Hierarchy.from_arrays(
        [(None, None, c, np.array([-1.0, -1.0])), (np.eye(2), np.array([5.0, 5.0]))], nv=2
    )
    sol = diffik.solve_hierarchy(h, solver)
    tol = 10 * tolerance(solver)
    np.testing.assert_allclose(sol.dq, [0.0, 5.0], atol=tol)
    assert sol.level_residuals[0] == pytest.approx(np.sqrt(2.0), abs=tol)
    # Level 2 could pull x_0 to 5 but may not: level 1 keeps its optimum.
    assert sol.level_residuals[1] == pytest.approx(5.0, abs=tol)


@pytest.mark.parametrize("solver", ["hdaqp", "daqp", "quadprog", "osqp"])
def test_tip_half_plane_task_in_level_one(solver: str) -> None:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.array([0.3, 0.4, 0.2]))
    levels = seed_levels(model)
    tip_y = float(cfg.data.site("tip").xpos[1])
    jac = np.zeros((3, 3))
    import mujoco

    mujoco.mj_jacSite(model, cfg.data, jac, None, model.site("tip").id)
    free = diffik.solve_ik(cfg, levels, 0.05, solver, limits=[]) * 0.05
    rise = float(jac[1] @ free)  # how far the free step moves the tip along y
    side = np.sign(rise)
    assert abs(rise) > 0.05
    # Reachable: allow only half of that motion; the target pulls the tip across.
    wall = diffik.HalfPlaneTask("tip", normal=[0.0, side], offset=side * tip_y + 0.5 * abs(rise))
    res = diffik.solve_ik_result(cfg, [[wall], *levels], 0.05, solver, limits=[])
    tol = 10 * tolerance(solver)
    assert side * (jac[1] @ res.dq) == pytest.approx(0.5 * abs(rise), abs=tol)  # at the wall
    assert res.level_residuals[0] == pytest.approx(0.0, abs=tol)
    # Unreachable with a small velocity limit: the violation is the least the box allows.
    wall_far = diffik.HalfPlaneTask("tip", normal=[0.0, 1.0], offset=tip_y - 1.0)
    vlim = diffik.velocity_limit(model, scale=0.1)
    res = diffik.solve_ik_result(cfg, [[wall_far], *levels], 0.05, solver, limits=[vlim])
    bound = 0.05 * vlim.limit
    best = -(bound * np.abs(jac[1])).sum()  # min of J_y dq over the box
    assert best > -1.0
    assert res.level_residuals[0] == pytest.approx(best + 1.0, abs=tol)
    np.testing.assert_allclose(res.dq, -bound * np.sign(jac[1]), atol=tol)
