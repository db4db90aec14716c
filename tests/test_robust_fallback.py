"""Solver failures: real failure modes trigger the fallback chain, and the result says which.

The failures are the solvers' own: an iteration limit of 1 (OSQP's ``max_iter``, DAQP's
``iter_limit``), tolerances so loose that the step leaves the velocity box, the closed
form given active limits, contradictory limits. Nothing is patched. References are
independent of the chain: the backup solver called directly, the projector of
:mod:`diffik.hqp.projector` clipped by numpy, a bisection for the line search.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.loop.trajectories import FixedTarget, JointTarget
from diffik.solve.fallback import CLIP_DAMPING, count_fallbacks, violation_tolerance
from tests.helpers.hqp_helpers import seed_levels

DT = 0.01
#: planar3's velocity limit [rad/s] (its diffik_vmax).
VMAX = 3.14159
#: A velocity limit this tight (0.05 of planar3's) is active in every step here.
SCALE = 0.05


@pytest.fixture(autouse=True)
def _quiet() -> Iterator[None]:
    with warnings.catch_warnings():  # OSQP and SCS warn about their own statuses
        warnings.simplefilter("ignore")
        yield


@pytest.fixture(scope="module")
def problem() -> tuple[mink.Configuration, list[list[Any]], list[Any]]:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model, np.array([0.3, 0.5, -0.4]))
    return cfg, seed_levels(model), [diffik.velocity_limit(model, scale=SCALE)]


def _within_limits(h: diffik.Hierarchy, dq: np.ndarray, solver: str) -> bool:
    excess = (h.G @ dq - h.h) / np.maximum(1.0, np.abs(h.h))
    return bool(excess.max() <= violation_tolerance(solver))


#: The cascades' failures with ``eliminate=False``: with it, levels whose optima the closed
#: form gives exactly (and levels left with one direction) are solved without the solver,
#: and a failing solver would not be asked on every level.
FAILURES = [
    (
        "osqp",
        {"max_iter": 1, "eliminate": False},
        r"solver 'osqp' failed on level 1: no solution found",
    ),
    ("hdaqp", {"iter_limit": 1}, r"solver 'hdaqp' failed on the hierarchy: DAQP exit flag"),
    ("daqp", {"iter_limit": 1}, r"solver 'daqp' failed on level 1"),
    (
        "scs",
        {"eps_abs": 0.1, "eps_rel": 0.1, "eliminate": False},
        # its loose level 1 leaves level 2's one direction no room within the limit
        r"solver 'scs' failed on level 2: no solution found \(one direction left, its rows "
        r"allow none",
    ),
    ("closed-form", {}, r"closed-form backend cannot honour the active hard limit VelocityLimit"),
]
#: The first backup of diffik.solve.fallback.BACKUP_SOLVERS that is not the failing solver.
BACKUP = {"osqp": "hdaqp", "hdaqp": "daqp", "daqp": "hdaqp", "scs": "hdaqp", "closed-form": "hdaqp"}


@pytest.mark.parametrize(("solver", "options", "message"), FAILURES, ids=[f[0] for f in FAILURES])
def test_a_failure_raises_without_the_fallback(
    problem: Any, solver: str, options: dict[str, Any], message: str
) -> None:
    cfg, levels, limits = problem
    with pytest.raises((diffik.SolverFailure, diffik.LimitsNotSupported), match=message):
        diffik.solve_ik_result(cfg, levels, DT, solver, limits, **options)


@pytest.mark.parametrize(("solver", "options", "message"), FAILURES, ids=[f[0] for f in FAILURES])
def test_a_failure_falls_back_to_another_solver(
    problem: Any, solver: str, options: dict[str, Any], message: str
) -> None:
    cfg, levels, limits = problem
    res = diffik.solve_ik_result(cfg, levels, DT, solver, limits, fallback=True, **options)
    backup = BACKUP[solver]
    ref = diffik.solve_ik_result(cfg, levels, DT, backup, limits)
    assert res.fallback == f"solver:{backup}"
    assert res.solver == solver and res.backend == ref.backend
    np.testing.assert_allclose(res.dq, ref.dq, atol=1e-12)
    assert res.level_residuals == pytest.approx(ref.level_residuals, abs=1e-12)
    h = diffik.build_hierarchy(cfg, levels, DT, limits)
    assert _within_limits(h, res.dq, backup)
    assert res.active_limits == ("VelocityLimit",)


def test_the_clipped_closed_form_when_no_backup_answers(problem: Any) -> None:
    cfg, levels, limits = problem
    res = diffik.solve_ik_result(cfg, levels, DT, "osqp", limits, fallback=(), max_iter=1)
    assert (res.fallback, res.backend) == ("clipped", "closed-form")
    # The reference: the damped projector of diffik.hqp.projector, clipped to the box by numpy.
    h = diffik.build_hierarchy(cfg, levels, DT, limits)
    scale = max([1.0] + [float(np.linalg.norm(lv.A)) for lv in h.levels])
    target, _ = diffik.task_priority([(lv.A, lv.b) for lv in h.levels], CLIP_DAMPING * scale)
    vmax_dt = SCALE * VMAX * DT
    np.testing.assert_allclose(res.dq, np.clip(target, -vmax_dt, vmax_dt), atol=1e-12)
    assert np.abs(res.dq).max() <= vmax_dt * (1 + 1e-12)
    # Backups named in the call are tried first: quadprog answers.
    named = diffik.solve_ik_result(cfg, levels, DT, "osqp", limits, fallback=["quadprog"],
                                   max_iter=1)  # fmt: skip
    assert named.fallback == "solver:quadprog"


def test_the_clipped_step_is_the_longest_feasible_one_toward_the_closed_form() -> None:
    """General rows (a half-plane through a box corner): the ratio test against bisection."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        a1, b1 = rng.normal(size=(2, 4)), rng.normal(size=2)
        g = np.vstack([np.eye(4), -np.eye(4), rng.normal(size=(3, 4))])
        h_vec = np.concatenate([np.full(8, 0.3), rng.uniform(0.01, 0.2, 3)])  # 0 is feasible
        hier = diffik.Hierarchy.from_arrays([(a1, b1)], G=g, h=h_vec)
        res = diffik.solve_hierarchy(hier, "osqp", fallback=(), max_iter=1, eliminate=False)
        assert res.fallback == "clipped"
        target, _ = diffik.task_priority(
            [(a1, b1)], CLIP_DAMPING * max(1.0, float(np.linalg.norm(a1)))
        )
        lo, hi = 0.0, 1.0  # the largest t with g (t target) <= h, by bisection
        if np.all(g @ target <= h_vec):
            lo = 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if np.all(g @ (mid * target) <= h_vec) else (lo, mid)
        np.testing.assert_allclose(res.dq, lo * target, atol=1e-9)
        assert np.all(g @ res.dq <= h_vec + 1e-12)


def test_contradictory_limits_name_the_limits_or_give_zero_velocity(problem: Any) -> None:
    cfg, levels, _ = problem
    model = cfg.model
    left = diffik.HalfPlaneTask("tip", normal=[1.0, 0.0], offset=2.0)  # x <= 2
    right = diffik.HalfPlaneTask("tip", normal=[-1.0, 0.0], offset=-10.0)  # x >= 10
    limits = [mink.ConfigurationLimit(model), left, diffik.velocity_limit(model), right]
    for solver in ("hdaqp", "daqp", "quadprog", "clarabel"):
        with pytest.raises(
            diffik.InfeasibleLimits,
            match=r"the hard limits limit 2 \(HalfPlaneTask\) and limit 4 \(HalfPlaneTask\) "
            r"contradict each other: no step dq satisfies them all .*the other limits "
            r"\(ConfigurationLimit, VelocityLimit\) are not involved",
        ):
            diffik.solve_ik_result(cfg, levels, DT, solver, limits)
        res = diffik.solve_ik_result(cfg, levels, DT, solver, limits, fallback=True)
        assert (res.fallback, res.backend) == ("zero", "none")
        np.testing.assert_array_equal(res.v, np.zeros(3))


class ForbiddenBox:
    """A hard limit ``dq_1 <= -bound`` (a box that misses the velocity box)."""

    def __init__(self, nv: int, bound: float):
        self.g, self.h = np.eye(nv)[:1], np.array([-bound])

    def compute_qp_inequalities(self, configuration: Any, dt: float) -> mink.Constraint:
        return mink.Constraint(G=self.g, h=self.h)


def test_boxes_that_do_not_intersect_are_named_with_their_bounds(problem: Any) -> None:
    cfg, levels, _ = problem
    limits = [diffik.velocity_limit(cfg.model), ForbiddenBox(3, 0.5)]
    with pytest.raises(
        diffik.InfeasibleLimits,
        match=r"limit 1 \(VelocityLimit\) and limit 2 \(ForbiddenBox\) contradict each other"
        r".*on dof 0, limit 1 asks dq >= -0.0314159 and limit 2 asks dq <= -0.5 \[rad\]",
    ):
        diffik.solve_ik_result(cfg, levels, DT, "hdaqp", limits)


def _loop(solver: str, fallback: Any = True, **options: Any) -> diffik.RunLog:
    model = diffik.load_scene("planar3")
    tip, joints = diffik.seed_levels(model)
    controller = diffik.Controller(model, [[tip], [joints]], solver=solver, fallback=fallback,
                                   **options)  # fmt: skip
    controller.bind(tip, FixedTarget([3.0, 3.0]))
    controller.bind(joints, JointTarget(np.zeros(3), np.ones(3)))
    return diffik.simulate(controller, 0.3)


def test_the_loop_survives_a_failing_solver_and_counts_each_fallback() -> None:
    # Every step fails: one iteration never converges (eliminate=False: see FAILURES).
    log = _loop("osqp", max_iter=1, eliminate=False)
    reference = _loop("hdaqp")
    counts = count_fallbacks(log.fallback)
    assert counts == {"solver": log.steps, "clipped": 0, "zero": 0}
    assert set(log.fallback) == {"solver:hdaqp"}
    assert diffik.summarize(log, diffik.load_scene("planar3")).fallbacks == log.steps
    np.testing.assert_allclose(log.q, reference.q, atol=1e-12)  # hdaqp's own trajectory
    assert (
        np.all(np.isfinite(log.v))
        and np.abs(log.v).max() <= VMAX + violation_tolerance("hdaqp") / 1e-3
    )
    assert count_fallbacks(reference.fallback) == {"solver": 0, "clipped": 0, "zero": 0}


def test_the_loop_without_fallback_raises_mid_motion() -> None:
    model = diffik.load_scene("planar3")
    tip, joints = diffik.seed_levels(model)
    tip.set_target(position=[3.0, 3.0, 0.0])
    controller = diffik.Controller(model, [[tip], [joints]], solver="osqp", fallback=False,
                                   max_iter=1, eliminate=False)  # fmt: skip
    with pytest.raises(diffik.SolverFailure, match=r"solver 'osqp' failed on level 1"):
        controller.step(mujoco.MjData(model))


def test_the_checks_refuse_a_non_finite_step() -> None:
    hier = diffik.Hierarchy.from_arrays([(np.eye(2), np.zeros(2))])
    from diffik.solve.fallback import check_step

    with pytest.raises(diffik.SolverFailure, match=r"'daqp' failed on the hierarchy: non-finite"):
        check_step(hier, np.array([np.nan, 0.0]), "daqp")
    check_step(hier, np.zeros(2), "daqp")  # a finite step without hard rows passes
    assert count_fallbacks(["", None, "solver:daqp", "zero", "clipped", "solver:quadprog"]) == {
        "solver": 2, "clipped": 1, "zero": 1,
    }  # fmt: skip


def _verdict(hier: diffik.Hierarchy, dq: np.ndarray) -> str:
    from diffik.solve.fallback import check_step

    try:
        check_step(hier, dq, "daqp")
    except diffik.SolverFailure as exc:
        return "non-finite" if "non-finite" in str(exc) else "violation"
    return "ok"


@pytest.mark.parametrize("scratch", [False, True])
def test_the_box_check_gives_the_verdict_of_the_rows(scratch: bool) -> None:
    """With box limits the step is checked against lb/ub; the verdict is the G-row one."""
    nv = 3
    lb, ub = np.array([-0.1, -0.2, -0.3]), np.array([0.1, 0.05, 0.3])
    general_row = np.array([[1.0, 1.0, 0.0]])  # a row the box does not cover
    g = np.vstack([np.eye(nv), -np.eye(nv), general_row])
    h = np.concatenate([ub, -lb, [0.12]])
    levels = [diffik.Level(np.eye(nv), np.zeros(nv), np.zeros((0, nv)), np.zeros(0), ("a",))]
    names, slices = ("box", "plane"), (slice(0, 2 * nv), slice(2 * nv, 2 * nv + 1))
    rows = diffik.Hierarchy(levels, g, h, names, slices, nv)  # no box: the G-row test
    boxed = diffik.Hierarchy(levels, g, h, names, slices, nv, (lb, ub), np.array([2 * nv]))
    if scratch:
        boxed.scratch = np.full((2, nv), np.nan)
    tol = violation_tolerance("daqp")
    rng = np.random.default_rng(3)
    steps = [rng.uniform(-0.35, 0.35, nv) for _ in range(200)]
    edge = np.array([0.1, 0.0, 0.3])  # on the box, inside the plane
    steps += [edge + 0.5 * tol, edge + 2.0 * tol, lb - 2.0 * tol, np.array([0.1, 0.05, 0.0])]
    verdicts = [_verdict(boxed, dq) for dq in steps]
    assert verdicts == [_verdict(rows, dq) for dq in steps]
    assert verdicts[-4:] == ["ok", "violation", "violation", "violation"]  # the last: plane
    assert {"ok", "violation"} <= set(verdicts[:200])
    for bad in (np.nan, np.inf, -np.inf):
        assert _verdict(boxed, np.array([0.0, bad, 0.0])) == "non-finite"
