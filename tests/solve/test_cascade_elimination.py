"""The cascade's elimination and its exact one-direction levels (diffik.solve.backends.cascade).

- With the leading equality levels eliminated (their optima ``x0 + Z z`` when those meet the
  hard rows), the answer is still the lexicographic optimum: checked against an independent
  reference (``tests/test_robust_limits.py``'s exhaustive search over the faces of the box,
  SciPy's BVLS for level 1) on random two-level box problems with active bounds and
  rank-deficient levels, for every QP solver within its tabled tolerance, and against the
  closed form where no limit is active.
- A level with one direction left is solved exactly on the interval its rows leave: that
  interval is the one :func:`~diffik.solve.backends.cascade_rows.locked_rows` and
  ``start_rows`` write out.
- The direct DAQP call gives qpsolvers' DAQP answer bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

import diffik
from diffik.hqp.problem import Hierarchy
from diffik.solve.backends import cascade_qp, cascade_rows
from diffik.solve.backends.cascade import GUESS, solve_cascade
from diffik.solve.registry import SOLVERS, available_solvers, tight_solvers, tolerance
from tests.helpers.hqp_helpers import box_hierarchy
from tests.test_robust_limits import lexicographic_reference

QP_SOLVERS = [s for s in available_solvers() if s not in ("closed-form", "hdaqp")]
TIGHT = [s for s in tight_solvers() if s in QP_SOLVERS]


def _box_hierarchy(
    levels: list[tuple[np.ndarray, np.ndarray]], lb: np.ndarray, ub: np.ndarray
) -> Hierarchy:
    """:func:`~tests.helpers.hqp_helpers.box_hierarchy` with a workspace (the guess is kept
    from call to call, as an IKSolver's)."""
    return box_hierarchy(levels, lb, ub, workspace={})


def _problem(seed: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
    """Two random levels on nv 3 to 5 under a box; level 1 rank-deficient half the time;
    its target near (``reach`` small) or far (the box active at its optimum)."""
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(3, 6))
    m1 = int(rng.integers(1, nv))
    a1 = rng.normal(size=(m1, nv))
    if m1 > 1 and seed % 2:
        a1[-1] = a1[0] * rng.normal()  # rank-deficient (consistent or not: b is random)
    reach = 0.02 if seed % 3 else 0.5  # 0.5: beyond the box, level 1 is limited
    b1 = rng.normal(scale=reach, size=m1)
    a2 = rng.normal(size=(nv, nv))
    b2 = rng.normal(scale=0.1, size=nv)
    half = rng.uniform(0.02, 0.1, nv)
    return [(a1, b1), (a2, b2)], -half, half


def _residuals(levels: list[tuple[np.ndarray, np.ndarray]], dq: np.ndarray) -> list[float]:
    return [float(np.linalg.norm(a @ dq - b)) for a, b in levels]


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_eliminated_levels_keep_the_lexicographic_optimum(solver: str) -> None:
    """Every QP solver, 24 random box problems solved twice on one kept hierarchy (the
    second call eliminates what the first met): level residuals within 10 tolerances of
    the exhaustive reference, the box held to the solver's tolerance."""
    settings = dict(SOLVERS[solver].settings) if solver in SOLVERS else {}
    tol = 10 * tolerance(solver)
    eliminated = 0
    for seed in range(24):
        levels, lb, ub = _problem(seed)
        r1, r2 = lexicographic_reference(*levels[0], *levels[1], lb, ub)
        hierarchy = _box_hierarchy(levels, lb, ub)
        for _ in range(2):
            try:
                dq = solve_cascade(hierarchy, solver, **settings)
            except diffik.SolverFailure:
                if solver in TIGHT:
                    raise
                continue  # a loose solver may fail, never answer wrongly
            res = _residuals(levels, dq)
            scale = max(1.0, float(np.abs(levels[0][1]).max()))
            assert res[0] == pytest.approx(r1, abs=tol * scale), (seed, res, r1)
            assert res[1] == pytest.approx(r2, abs=max(tol, 1e-6) * scale), (seed, res, r2)
            assert np.all(dq >= lb - tol) and np.all(dq <= ub + tol)
        assert hierarchy.workspace is not None
        eliminated += int(hierarchy.workspace[GUESS] > 0)
    assert eliminated >= 8  # the elimination was exercised (level 1 met, often)


@pytest.mark.parametrize("solver", TIGHT)
def test_without_active_limits_the_answer_is_the_closed_form(solver: str) -> None:
    """A wide box (never active): the closed form's step, with rank-deficient levels and
    three levels; the guess then eliminates every level."""
    rng = np.random.default_rng(7)
    settings = dict(SOLVERS[solver].settings)
    for trial in range(10):
        nv = int(rng.integers(4, 8))
        rows = [int(rng.integers(1, nv - 1)), int(rng.integers(1, nv)), nv]
        levels = []
        for m in rows:
            a = rng.normal(size=(m, nv))
            if m > 1 and trial % 2:
                a[-1] = 2.0 * a[0]
            levels.append((a, rng.normal(scale=0.01, size=m)))
        lb, ub = np.full(nv, -10.0), np.full(nv, 10.0)
        hierarchy = _box_hierarchy(levels, lb, ub)
        ref = diffik.solve_hierarchy(
            Hierarchy.from_arrays(levels, nv=nv), "closed-form", fallback=False
        ).dq
        for _ in range(2):
            dq = solve_cascade(hierarchy, solver, **settings)
            np.testing.assert_allclose(
                dq, ref, atol=tolerance(solver) * max(1.0, np.abs(ref).max())
            )
        assert hierarchy.workspace is not None
        assert hierarchy.workspace[GUESS] == len(levels)


def test_elimination_and_the_whole_cascade_agree() -> None:
    """daqp and quadprog, the 24 problems: the step with the elimination and without it
    (one QP per level from the first) within the tolerance."""
    for solver in ("daqp", "quadprog"):
        settings = dict(SOLVERS[solver].settings)
        for seed in range(24):
            levels, lb, ub = _problem(seed)
            hierarchy = _box_hierarchy(levels, lb, ub)
            solve_cascade(hierarchy, solver, **settings)  # the guess from this step
            dq = solve_cascade(hierarchy, solver, **settings)
            whole = solve_cascade(hierarchy, solver, eliminate=False, **settings)
            np.testing.assert_allclose(dq, whole, atol=10 * tolerance(solver))


def test_damping_skips_the_elimination() -> None:
    """With damping the elimination (exact undamped only) is not used: the same step as
    with ``eliminate=False``, bit for bit, and no guess is kept."""
    levels, lb, ub = _problem(2)
    hierarchy = _box_hierarchy(levels, lb, ub)
    damped = solve_cascade(hierarchy, "daqp", damping=0.05, **SOLVERS["daqp"].settings)
    plain = solve_cascade(
        hierarchy, "daqp", damping=0.05, eliminate=False, **SOLVERS["daqp"].settings
    )
    np.testing.assert_array_equal(damped, plain)
    assert hierarchy.workspace is not None and GUESS not in hierarchy.workspace


def test_missed_optima_fall_back_to_the_whole_cascade() -> None:
    """A guess that eliminates level 1 when its optima miss the box (the target moved out
    of reach): the answer is still the reference's, and the guess drops to 0."""
    levels, lb, ub = _problem(0)  # seed 0: level 1 far, the box active
    r1, r2 = lexicographic_reference(*levels[0], *levels[1], lb, ub)
    hierarchy = _box_hierarchy(levels, lb, ub)
    assert hierarchy.workspace is not None
    hierarchy.workspace[GUESS] = 1  # as if level 1 had been met at the last step
    dq = solve_cascade(hierarchy, "daqp", **SOLVERS["daqp"].settings)
    assert r1 > 1e-3  # level 1 really is out of reach
    res = _residuals(levels, dq)
    tol = 10 * tolerance("daqp")  # the table's tolerance, as the tests above
    assert res[0] == pytest.approx(r1, abs=tol) and res[1] == pytest.approx(r2, abs=tol)
    assert hierarchy.workspace[GUESS] == 0


# The one-direction interval is the one the written-out rows give. -----------------------


def _interval_of(g: np.ndarray, h: np.ndarray) -> tuple[float, float]:
    """``[lo, hi]`` of ``t`` with ``g t <= h`` (g (k, 1)), rows with ``g = 0`` skipped."""
    col = g[:, 0]
    up, down = col > 0, col < 0
    hi = float(np.min(h[up] / col[up])) if up.any() else np.inf
    lo = float(np.max(h[down] / col[down])) if down.any() else -np.inf
    return lo, hi


@pytest.mark.parametrize("strict", [False, True])
def test_direction_bounds_are_the_written_rows_interval(strict: bool) -> None:
    """Random rows, slacks met, slightly violated (within the floors) and violated, a row
    the direction cannot move, ``relax`` 0 and 1e-10: the same interval (or the same
    None) as locked_rows / start_rows written out; the box version as the general one."""
    rng = np.random.default_rng(3)
    checked = 0
    for trial in range(200):
        nv = int(rng.integers(2, 6))
        lb, ub = -rng.uniform(0.01, 0.1, nv), rng.uniform(0.01, 0.1, nv)
        u = rng.normal(size=nv)
        u /= np.linalg.norm(u)
        if trial % 5 == 0:
            u[int(rng.integers(nv))] = 0.0  # a dof the direction does not move
        dq = rng.uniform(lb, ub)
        kind = trial % 4
        if kind == 1:  # at a bound, within round-off
            dq[0] = ub[0] + 1e-13
        elif kind == 2:  # over a bound by more than the floors allow
            dq[0] = ub[0] + 1e-3
        elif kind == 3:  # over a bound within the locked rows' SLACK_TOL
            dq[0] = ub[0] + 1e-8
        relax = 1e-10 if trial % 2 else 0.0
        eye = np.eye(nv)
        g_lock, h_lock = np.vstack([eye, -eye]), np.concatenate([ub, -lb])
        norms = np.full(2 * nv, 1e-20)
        basis = u[:, None]
        if strict:
            rows = cascade_rows.start_rows(g_lock, h_lock, norms, basis, dq, relax)
        else:
            rows = cascade_rows.locked_rows(g_lock, h_lock, norms, basis, dq, relax)
        general = cascade_rows.direction_bounds(g_lock, h_lock, norms, u, dq, relax, strict)
        box = cascade_rows.box_direction_bounds(lb, ub, u, dq, relax, strict)
        if rows is None:
            assert general is None and box is None
            continue
        expected = _interval_of(*rows)
        assert general is not None and box is not None
        np.testing.assert_allclose(general, expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(box, expected, rtol=1e-12, atol=1e-15)
        checked += 1
    assert checked > 100


def test_the_direct_daqp_call_is_qpsolvers_daqp() -> None:
    """Random strictly convex QPs with inequality rows: cascade_qp's DAQP call returns
    qpsolvers' DAQP answer bit for bit; an infeasible one is a SolverFailure as there."""
    rng = np.random.default_rng(11)
    for _ in range(100):
        n = int(rng.integers(1, 8))
        m = int(rng.integers(0, 2 * n + 1))
        f = rng.normal(size=(n, n))
        p, q = f @ f.T + 1e-3 * np.eye(n), rng.normal(size=n)
        g, h = rng.normal(size=(m, n)), rng.uniform(0.0, 0.5, m)
        ref = qpsolvers.solve_problem(
            qpsolvers.Problem(p, q, g if m else None, h if m else None),
            solver="daqp",
            primal_tol=1e-8,
        )
        x = cascade_qp.solve_qp("daqp", 0, p, q, g, h, {"primal_tol": 1e-8})
        assert ref.found
        np.testing.assert_array_equal(x, ref.x)
    g = np.array([[1.0], [-1.0]])
    with pytest.raises(diffik.SolverFailure, match="no solution found"):
        cascade_qp.solve_qp("daqp", 0, np.eye(1), np.zeros(1), g, np.array([-1.0, -1.0]), {})
