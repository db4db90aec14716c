"""Absurdly far targets give the bounded step toward them; badly scaled levels solve.

A FrameTask target 1e30 m away made every solver fail (DAQP exit flag -6, the cascades
"no solution found"; 1e300 m overflowed to a zero step): mink's FrameTask Jacobian
grows with the distance, and ``b`` dwarfs what any step can reach.
:func:`diffik.solve.fallback.bound_targets` scales such a level down (exact) and brings the
target within :data:`~diffik.solve.fallback.FAR_TARGET` times the reach (same direction).
"""

from __future__ import annotations

import mink
import numpy as np
import pytest

import diffik
from diffik.solve.fallback import FAR_TARGET, bound_targets, step_bound

DT = 0.01
SOLVERS = [None, "hdaqp", "daqp", "quadprog"]


def _arm7_step(distance: float, solver: str | None) -> diffik.IKResult:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model)
    cfg.update(np.full(model.nq, 0.3))
    site = model.site(model.nsite - 1).name
    task = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=0.0)
    task.set_target(mink.SE3.from_translation(np.array([distance, 0.5 * distance, 0.0])))
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target_from_configuration(cfg)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    return diffik.solve_ik_result(cfg, [[task], [posture]], DT, solver, limits)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # 1e300 squared
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("distance", [1e10, 1e30, 1e300])
def test_an_absurd_target_gives_the_bounded_step_toward_it(
    solver: str | None, distance: float
) -> None:
    far = _arm7_step(distance, solver)
    near = _arm7_step(1e4, "quadprog")  # unreachable too, but well scaled
    assert far.fallback is None
    assert np.all(np.isfinite(far.dq))
    vmax = diffik.velocity_limit(diffik.load_scene("arm7")).limit  # (nv,) [rad/s]
    assert np.all(np.abs(far.v) <= vmax * (1 + 1e-6))
    # The same direction, the same bounded step (at the velocity limit) as a 10 km target.
    np.testing.assert_allclose(far.dq, near.dq, atol=1e-6 * float(np.abs(near.dq).max()))
    assert float(np.abs(far.dq).max()) == pytest.approx(float(np.abs(near.dq).max()), rel=1e-6)


def test_scaling_a_whole_level_leaves_the_optimum_unchanged() -> None:
    rng = np.random.default_rng(3)
    a1, b1 = rng.normal(size=(2, 4)), rng.normal(size=2)
    a2, b2 = rng.normal(size=(4, 4)), rng.normal(size=4)
    g, h = np.vstack([np.eye(4), -np.eye(4)]), np.full(8, 0.3)
    plain = diffik.Hierarchy.from_arrays([(a1, b1), (a2, b2)], G=g, h=h)
    huge = diffik.Hierarchy.from_arrays([(1e12 * a1, 1e12 * b1), (a2, b2)], G=g, h=h)
    scaled = bound_targets(huge)
    assert scaled is not huge and bound_targets(plain) is plain  # untouched when sane
    top = float(np.abs(a1).max())
    np.testing.assert_allclose(scaled.levels[0].A, a1 / top, rtol=1e-14)  # max |A| = 1
    np.testing.assert_allclose(scaled.levels[0].b, b1 / top, rtol=1e-14)
    for solver in ("hdaqp", "quadprog"):
        ref = diffik.solve_hierarchy(plain, solver).dq
        np.testing.assert_allclose(diffik.solve_hierarchy(huge, solver).dq, ref, atol=1e-9)


def test_a_far_target_is_brought_within_reach_in_its_direction() -> None:
    a = np.eye(3)
    b = np.array([3e20, -4e20, 0.0])
    box = np.vstack([np.eye(3), -np.eye(3)]), np.full(6, 0.1)
    h = diffik.Hierarchy.from_arrays([(a, b)], G=box[0], h=box[1])
    assert step_bound(h) == pytest.approx(0.3)
    out = bound_targets(h).levels[0].b
    np.testing.assert_allclose(out, b * (FAR_TARGET * 0.3 / 4e20), rtol=1e-15)
    # Without a bound on every dof the step is exact however long: nothing changes.
    free = diffik.Hierarchy.from_arrays([(a, b)])
    assert step_bound(free) == float("inf") and bound_targets(free) is free
    dq = diffik.solve_hierarchy(h).dq
    np.testing.assert_allclose(dq, [0.1, -0.1, 0.0], atol=1e-9)  # the box corner toward b


def test_quadprog_takes_a_level_with_a_tiny_kept_singular_value() -> None:
    """s_2 = 3.7e-10 s_1 is kept by the cut (1e-10) but s_2^2 is below double precision:
    the Hessian was numerically indefinite and quadprog refused it."""
    u, _ = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))
    a1 = np.diag([1.8, 3.7e-10 * 1.8, 0.0]) @ u.T
    b1 = np.array([1.0, 1e-12, 0.0])
    g, h = np.vstack([np.eye(3), -np.eye(3)]), np.full(6, 0.03)
    hier = diffik.Hierarchy.from_arrays([(a1, b1), (0.01 * np.eye(3), np.zeros(3))], G=g, h=h)
    ref = diffik.solve_hierarchy(hier, "hdaqp")
    for solver in ("quadprog", "daqp"):
        sol = diffik.solve_hierarchy(hier, solver)
        assert float((g @ sol.dq - h).max()) <= 1e-9
        assert sol.level_residuals[0] == pytest.approx(ref.level_residuals[0], abs=1e-7)
