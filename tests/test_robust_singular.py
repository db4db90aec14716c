"""Singularities: at and near the stretched arm and at the workspace boundary.

The seed starts at ``q = 0``, where planar3's Jacobian loses rank (its x row vanishes);
just off it the pseudo-inverse step is huge. With the limits of a loop (joint ranges and
velocity limits) every backend must give a finite step inside the velocity box, level 1
must be the bounded least-squares optimum and level 2 must still get the freedom level 1
leaves: its residual is the best among level 1's optima (the exhaustive reference of
``test_robust_limits``). On the workspace boundary (a target at full reach, or just past
it) the loop must settle with decaying velocities.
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
from diffik.scenes import default_limits
from diffik.solve.fallback import violation_tolerance
from diffik.solve.registry import available_solvers, tight_solvers, tolerance
from tests.test_robust_limits import VMAX, lexicographic_reference, planar3_box, seed_levels

DT = 1e-3
QP_SOLVERS = [s for s in available_solvers() if s != "closed-form"]
#: A joint target away from the stretched pose: level 2 asks the joints to bend.
Q_DES = np.array([0.3, -0.2, 0.5])


#: Level 2 is compared with the lexicographic reference only where level 1 is well posed:
#: its smallest nonzero singular value at least this (relative), and 1000 times the
#: solver's tolerance (a level-1 error d moves level 2 by about d / sigma_min). Between
#: diffik's rank cut (1e-10) and about 1e-6, level 1 gains ~1e-10 from its near-singular
#: direction; whether a solver at tolerance 1e-10 takes that gain decides level 2's
#: freedom, so level 2 legitimately differs between solvers there (measured at
#: sigma_min / sigma_max = 1.6e-9: level-2 residuals from 0.0029 to 0.0078).
WELL_POSED = 1e-5


def _check_step(
    cfg: mink.Configuration, levels: list[list[Any]], solver: str, fallback: bool = False
) -> diffik.IKResult | None:
    """Finite, inside the box, level 1 as the reference and, where level 1 is well posed,
    level 2 too (tolerances per solver)."""
    model = cfg.model
    limits = default_limits(model)
    try:
        res = diffik.solve_ik_result(cfg, levels, DT, solver, limits, fallback=fallback)
    except diffik.SolverFailure:
        if solver in tight_solvers():
            raise
        return None  # a loose solver may fail here; the controller then falls back
    assert np.all(np.isfinite(res.v))
    lb, ub = planar3_box(cfg.q, DT)
    tol = violation_tolerance(solver)
    assert np.all(res.dq >= lb - tol) and np.all(res.dq <= ub + tol)
    h = diffik.build_hierarchy(cfg, levels, DT, limits)
    (a1, b1), (a2, b2) = [(lv.A, lv.b) for lv in h.levels]
    r1, r2 = lexicographic_reference(a1, b1, a2, b2, lb, ub)
    scale = 10 * tolerance(solver) * max(1.0, float(np.abs(b1).max()), float(np.abs(b2).max()))
    assert res.level_residuals[0] == pytest.approx(r1, abs=scale)
    sv = np.linalg.svd(a1, compute_uv=False)
    if sv[-1] == 0.0 or sv[-1] >= max(WELL_POSED, 1e3 * tolerance(solver)) * sv[0]:
        assert res.level_residuals[1] == pytest.approx(r2, abs=scale)
    return res


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_at_the_stretched_arm_the_step_is_bounded_and_level_2_keeps_its_freedom(
    solver: str,
) -> None:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model, np.zeros(3))
    levels = seed_levels(model, DT, Q_DES, np.array([3.0, 3.0]))
    h = diffik.build_hierarchy(cfg, levels, DT, [])
    np.testing.assert_allclose(h.levels[0].A[0], 0.0, atol=1e-12)  # J_x = 0: rank 1
    _check_step(cfg, levels, solver)
    # Level 2 is not frozen by the singular level 1: it moves the joints toward Q_DES
    # (the null space of J_y = [12, 7, 3] is two-dimensional).
    res = diffik.solve_ik_result(cfg, levels, DT, "hdaqp", default_limits(model))
    alone = diffik.solve_ik_result(cfg, levels[:1], DT, "hdaqp", default_limits(model))
    assert res.level_residuals[0] == pytest.approx(alone.level_residuals[0], abs=1e-9)
    assert res.level_residuals[1] < 0.9 * float(np.linalg.norm(h.levels[1].b))


@settings(derandomize=True, max_examples=30, deadline=None)
@given(
    st.floats(-12.0, -2.0),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
        lambda u: float(np.linalg.norm(u)) > 0.1
    ),
    st.floats(0.0, 2 * np.pi),
    st.floats(0.5, 25.0),
    st.sampled_from(["hdaqp", "daqp", "clarabel"]),
)
def test_near_the_stretched_arm_every_step_is_bounded_and_lexicographic(
    log_eps: float, u: list[float], angle: float, radius: float, solver: str
) -> None:
    """``q = eps u``, eps from 1e-12 to 1e-2; targets inside, on and beyond full reach (12)."""
    model = diffik.load_scene("planar3")
    q = 10.0**log_eps * np.array(u) / np.linalg.norm(u)
    cfg = mink.Configuration(model, q)
    target = radius * np.array([np.cos(angle), np.sin(angle)])
    _check_step(cfg, seed_levels(model, DT, Q_DES, target), solver)


def test_arm7_stretched_upright_gives_a_bounded_finite_step() -> None:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model, np.zeros(7))  # every joint at 0: the arm is straight
    tip, joints = diffik.seed_levels(model)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    tip.set_target(
        position=data.site("tip").xpos + np.array([0.3, 0.0, -0.2]), orientation=np.eye(3)
    )
    joints.set_target(model.key_qpos[0])
    limits = default_limits(model)
    vmax = diffik.velocity_limit(model).limit
    h = diffik.build_hierarchy(cfg, [[tip], [joints]], DT, limits)
    s = np.linalg.svd(h.levels[0].A, compute_uv=False)
    assert s[-1] < 1e-9 * s[0]  # the straight arm is singular
    for solver in ("hdaqp", "daqp", "quadprog", "clarabel"):
        res = diffik.solve_ik_result(cfg, [[tip], [joints]], DT, solver, limits)
        assert np.all(np.isfinite(res.v))
        assert np.all(np.abs(res.v) <= vmax + violation_tolerance(solver) / DT)


def _boundary_run(radius: float) -> tuple[diffik.RunLog, diffik.Controller]:
    model = diffik.load_scene("planar3")
    tip, joints = diffik.seed_levels(model)
    controller = diffik.Controller(model, [[tip], [joints]])
    angle = 0.7
    controller.bind(tip, FixedTarget(radius * np.array([np.cos(angle), np.sin(angle)])))
    controller.bind(joints, JointTarget(np.zeros(3), np.ones(3)))
    return diffik.simulate(controller, 4.0, q0=np.array([0.3, 0.5, -0.4])), controller


@pytest.mark.parametrize(("radius", "final_error"), [(12.0, 0.0), (12.5, 0.5)])
def test_on_the_workspace_boundary_the_loop_settles(radius: float, final_error: float) -> None:
    log, controller = _boundary_run(radius)
    err, tail = log.tip_error, slice(-500, None)
    assert np.all(np.isfinite(log.v))
    assert np.abs(log.v).max() <= VMAX + violation_tolerance("hdaqp") / controller.dt
    assert err[-1] == pytest.approx(final_error, abs=1e-5)
    assert np.ptp(err[tail]) < 1e-7  # settled, not oscillating
    assert np.abs(log.v[tail]).max() < 1e-3  # velocities decayed (vmax is 3.14 rad/s)
    np.testing.assert_allclose(np.abs(log.q[-1, 1:]), 0.0, atol=2e-3)  # stretched


def test_quadprog_near_the_stretched_arm_answers_or_falls_back() -> None:
    """At sigma_min / sigma_max ~ 2e-9 the cascade's level Hessian (s^2 on the row space,
    1e-9 s_1^2 elsewhere) is too ill-conditioned for quadprog's Cholesky factorization
    ("matrix P is not positive definite", measured); with the fallback the step is still
    bounded and lexicographic."""
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model, np.array([0.0, 0.0, 1e-8]))
    levels = seed_levels(model, DT, Q_DES, np.array([1.0, 0.0]))
    res = _check_step(cfg, levels, "quadprog", fallback=True)
    assert res is not None and res.fallback in (None, "solver:hdaqp")
