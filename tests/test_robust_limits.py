"""Infeasible limits: a start outside the joint range, velocity limits level 1 cannot meet.

- A joint outside its range: mink's ConfigurationLimit and the velocity limit give an
  empty box; diffik clips the position rows so the box holds the fastest step back
  (:mod:`diffik.hqp.range_recovery`): the joint returns at exactly ``v_max``, no velocity limit
  is broken, and once inside it stays inside.
- Velocity limits that make level 1 infeasible: level 1 is the bounded least-squares
  optimum (``scipy.optimize.lsq_linear``), level 2 the best among level 1's optima (an
  exhaustive active-set search, :func:`lexicographic_reference`), for every QP solver.

Contradictory limits are in ``test_robust_fallback.py``.
"""

from __future__ import annotations

import itertools
from typing import Any

import mink
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

import diffik
from diffik.hqp.hard_rows import hard_rows
from diffik.hqp.range_recovery import recover_range
from diffik.loop.trajectories import FixedTarget, JointTarget
from diffik.solve.fallback import violation_tolerance
from diffik.solve.registry import available_solvers, tight_solvers, tolerance

#: planar3: joint range [rad], velocity limit [rad/s] (diffik_vmax), ConfigurationLimit gain.
RANGE, VMAX, GAIN = 3.5, 3.14159, 0.95
QP_SOLVERS = [s for s in available_solvers() if s != "closed-form"]


def lexicographic_reference(
    a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """``(r1, r2)``: level 1's optimum in the box, then level 2's among level 1's optima.

    Level 1 by bounded least squares. Level 2 by enumerating every face of the box (each
    variable at its lower bound, its upper bound, or free) and solving the equality
    constrained least squares ``A_1 x = y_1`` (``y_1`` level 1's unique optimal image) on it.
    """
    ref = scipy.optimize.lsq_linear(a1, b1, bounds=(lb, ub), method="bvls", tol=1e-15)
    y1 = a1 @ ref.x
    best, n = np.inf, lb.size
    for pattern in itertools.product((0, 1, 2), repeat=n):
        code = np.array(pattern)
        fixed, value = code != 0, np.where(code == 1, lb, ub)
        free = ~fixed
        rhs1 = y1 - a1[:, fixed] @ value[fixed]
        rhs2 = b2 - a2[:, fixed] @ value[fixed]
        x = value.copy()
        if free.any():
            a1f, a2f = a1[:, free], a2[:, free]
            x0 = np.linalg.lstsq(a1f, rhs1, rcond=None)[0]
            if np.linalg.norm(a1f @ x0 - rhs1) > 1e-10 * max(1.0, float(np.linalg.norm(y1))):
                continue
            null = scipy.linalg.null_space(a1f)
            if null.shape[1]:
                x0 = x0 + null @ np.linalg.lstsq(a2f @ null, rhs2 - a2f @ x0, rcond=None)[0]
            x[free] = x0
        elif np.linalg.norm(rhs1) > 1e-10 * max(1.0, float(np.linalg.norm(y1))):
            continue
        if np.all(x >= lb - 1e-12) and np.all(x <= ub + 1e-12):
            best = min(best, float(np.linalg.norm(a2 @ x - b2)))
    return float(np.linalg.norm(a1 @ ref.x - b1)), best


def planar3_box(q: np.ndarray, dt: float, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """mink's ConfigurationLimit and VelocityLimit as a box, written out by hand [rad]."""
    vmax_dt = scale * VMAX * dt
    return np.maximum(GAIN * (-RANGE - q), -vmax_dt), np.minimum(GAIN * (RANGE - q), vmax_dt)


def seed_levels(model: Any, dt: float, q_des: np.ndarray, target: np.ndarray) -> list[list[Any]]:
    tip, joints = diffik.seed_levels(model, dt=dt)
    tip.set_target(position=np.append(target, 0.0))
    joints.set_target(q_des)
    return [[tip], [joints]]


# A start outside the joint range. -------------------------------------------------------


def test_the_empty_box_is_clipped_to_the_fastest_step_back() -> None:
    model = diffik.load_scene("planar3")
    dt = 1e-3
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    cfg = mink.Configuration(model, np.array([5.0, -4.2, 0.3]))
    raw = hard_rows(cfg, limits, dt)
    assert raw.box is not None and np.any(raw.box[0] > raw.box[1])  # mink's rows: empty
    fixed = recover_range(raw, limits)
    assert fixed.box is not None
    lb, ub = fixed.box
    vmax_dt = VMAX * dt
    # Joint 1 (1.5 rad above) must come down, joint 2 (0.7 rad below) up, both by more
    # than vmax dt: each box is the single fastest step back; joint 3 is untouched.
    np.testing.assert_allclose(lb, [-vmax_dt, vmax_dt, -vmax_dt])
    np.testing.assert_allclose(ub, [-vmax_dt, vmax_dt, vmax_dt])
    assert np.all(fixed.G @ np.array([-vmax_dt, vmax_dt, 0.0]) <= fixed.h + 1e-15)
    np.testing.assert_array_equal(fixed.h[[2, 5]], raw.h[[2, 5]])  # joint 3's rows
    inside = mink.Configuration(model, np.array([1.0, -1.0, 0.5]))
    rows = hard_rows(inside, limits, dt)
    assert recover_range(rows, limits) is rows  # inside the range: untouched


@pytest.mark.parametrize("solver", tight_solvers())
def test_every_tight_solver_steps_back_at_the_velocity_limit(solver: str) -> None:
    model = diffik.load_scene("planar3")
    dt = 1e-3
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    cfg = mink.Configuration(model, np.array([5.0, 0.0, 0.0]))
    levels = seed_levels(model, dt, np.zeros(3), np.array([3.0, 3.0]))
    if solver == "closed-form":
        res = diffik.solve_ik_result(cfg, levels, dt, solver, limits, fallback=True)
        assert res.fallback == "solver:hdaqp"  # the projector cannot honour the box
    else:
        res = diffik.solve_ik_result(cfg, levels, dt, solver, limits)
        assert res.fallback is None
    tol = violation_tolerance(solver)
    assert res.dq[0] == pytest.approx(-VMAX * dt, abs=tol)
    assert np.abs(res.dq).max() <= VMAX * dt + tol
    assert "ConfigurationLimit" in res.active_limits and "VelocityLimit" in res.active_limits


def test_the_loop_recovers_into_the_range_without_breaking_the_velocity_limit() -> None:
    model = diffik.load_scene("planar3")
    tip, joints = diffik.seed_levels(model)
    controller = diffik.Controller(model, [[tip], [joints]])
    controller.bind(tip, FixedTarget([3.0, 3.0]))
    controller.bind(joints, JointTarget(np.zeros(3), np.ones(3)))
    q0 = np.array([4.5, -4.0, 0.2])
    log = diffik.simulate(controller, 1.5, q0=q0, allow_outside_range=True)
    dt = controller.dt
    assert np.abs(log.v).max() <= VMAX + violation_tolerance("hdaqp") / dt
    # Joint 1 runs back at exactly -vmax while 0.95 of its excess exceeds vmax dt.
    k_fast = int(np.floor((q0[0] - RANGE - VMAX * dt / GAIN) / (VMAX * dt)))
    steps = np.arange(k_fast)
    np.testing.assert_allclose(log.q[steps, 0], q0[0] - steps * VMAX * dt, atol=1e-9)
    np.testing.assert_allclose(log.v[: k_fast - 1, 0], -VMAX, atol=1e-6)
    inside = np.flatnonzero(np.all(np.abs(log.q) <= RANGE + 1e-9, axis=1))
    assert inside.size and inside[0] < 2 * k_fast  # both joints are back within 0.7 s
    assert np.all(np.abs(log.q[inside[0] :]) <= RANGE + 1e-9)  # and stay inside
    assert set(log.fallback) == {""}


@settings(derandomize=True, max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    st.floats(0.05, 3.0),
    st.sampled_from([1e-3, 1e-2]),
)
def test_every_joint_outside_moves_toward_its_range(
    excess: list[float], scale: float, dt: float
) -> None:
    """Joints pushed beyond their range by ``excess`` (0 to 2 rad past a bound)."""
    model = diffik.load_scene("planar3")
    q = np.array([np.sign(e) * (RANGE + abs(e)) if abs(e) > 0.5 else e for e in excess])
    cfg = mink.Configuration(model, q)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model, scale=scale)]
    levels = seed_levels(model, dt, np.zeros(3), np.array([3.0, 3.0]))
    dq = diffik.solve_ik_result(cfg, levels, dt, "hdaqp", limits).dq
    vmax_dt, tol = scale * VMAX * dt, violation_tolerance("hdaqp")
    assert np.all(np.isfinite(dq)) and np.abs(dq).max() <= vmax_dt + tol
    over = np.abs(q) - RANGE
    for i in np.flatnonzero(over > 0):
        toward = -np.sign(q[i]) * dq[i]  # > 0: toward the range
        assert toward >= min(GAIN * over[i], vmax_dt) - tol


# Velocity limits level 1 cannot meet. ---------------------------------------------------


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_level_1_is_met_as_well_as_the_limits_allow_and_level_2_gets_the_rest(
    solver: str,
) -> None:
    model = diffik.load_scene("planar3")
    dt, scale = 1e-2, 0.02  # the level-1 request is 10x what the box allows
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model, scale=scale)]
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = rng.uniform(-2.0, 2.0, 3)
        cfg = mink.Configuration(model, q)
        levels = seed_levels(model, dt, rng.uniform(-1, 1, 3), rng.uniform(-6, 6, 2))
        h = diffik.build_hierarchy(cfg, levels, dt, limits)
        (a1, b1), (a2, b2) = [(lv.A, lv.b) for lv in h.levels]
        lb, ub = planar3_box(q, dt, scale)
        r1, r2 = lexicographic_reference(a1, b1, a2, b2, lb, ub)
        try:
            res = diffik.solve_ik_result(cfg, levels, dt, solver, limits)
        except diffik.SolverFailure:
            if solver in tight_solvers():
                raise
            continue  # a loose solver may fail (measured: ecos), never answer wrongly
        tol = 10 * tolerance(solver) * max(1.0, float(np.abs(b1).max()))
        assert r1 > 10 * tol  # level 1 really is infeasible
        assert res.level_residuals[0] == pytest.approx(r1, abs=tol)
        assert res.level_residuals[1] == pytest.approx(r2, abs=tol)
        assert np.all(res.dq >= lb - violation_tolerance(solver))
        assert np.all(res.dq <= ub + violation_tolerance(solver))
