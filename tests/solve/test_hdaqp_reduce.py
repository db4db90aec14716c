"""hdaqp's elimination of the levels the limits leave optimal (diffik.solve.backends.hdaqp_reduce).

- ``tests/data/h1_hands_missed.npz``: Menagerie's unitree_h1 (nv 25), feet + CoM / wrists /
  posture with the limits as a box, a step of a closed loop toward random wrist goals
  (``diffik.make_stack``, dt 0.01) where the whole hierarchy in one DAQP call, refined as
  it was (solved again at DAQP's rho_soft, then polished), left the wrists' level at
  0.020 with the limits allowing 1.6e-17.

References are independent of DAQP: the recursion by SVD (diffik.hqp.projector), an
exhaustive active-set search of a two-level box problem (tests/test_robust_limits.py),
and quadprog on the null space of the eliminated levels.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mink
import numpy as np
import pytest
import quadprog
import scipy.linalg

import diffik
import diffik.solve.backends.closed_form as closed_form
import diffik.solve.backends.elimination as elimination
import diffik.solve.backends.hdaqp as hdaqp
from diffik.hqp.box_limits import NO_BOUND
from diffik.hqp.problem import Hierarchy, Level
from diffik.hqp.projector import task_priority
from diffik.hqp.results import level_residuals
from diffik.solve.backends.closed_form import (
    CONSTRAINED,
    QR_RETRY,
    blocks_optimum,
    constrained_optimum,
    leading_optimum,
    level_state,
)
from diffik.solve.backends.elimination import far_outside, next_guess, solve_eliminated
from diffik.solve.backends.hdaqp_layout import fill
from diffik.solve.backends.hdaqp_reduce import GUESS, reduced
from diffik.solve.registry import SOLVERS
from tests.helpers.hqp_helpers import box_hierarchy, count_answers
from tests.solve.test_hdaqp_exact import _load
from tests.test_robust_limits import lexicographic_reference, planar3_box, seed_levels

DATA = Path(__file__).resolve().parent.parent / "data"
TABLE = SOLVERS["hdaqp"].settings


def _random_levels(rng: np.random.Generator, nv: int, rows: list[int]) -> list[Level]:
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    return [
        Level(rng.standard_normal((m, nv)), rng.standard_normal(m), empty_c, empty_d, ())
        for m in rows
    ]


# The linear algebra: QR where it proves full rank, the SVD otherwise, the same answer. ----


def test_stacked_levels_give_the_recursions_optimum() -> None:
    """Levels whose rows together have full row rank: one factorization, the same optimum
    and freedom as the level-by-level recursion (1e-12); a level inside the span of the
    one before it is not stacked (then the recursion's SVD gives the projector's answer)."""
    rng = np.random.default_rng(8)
    levels = _random_levels(rng, 30, [6, 9, 5])
    dq, basis = leading_optimum(levels)
    state: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
    for lv in levels:
        state = level_state(lv, state)
    assert dq is not None and basis is not None and state[0] is not None and state[1] is not None
    np.testing.assert_allclose(dq, state[0], atol=1e-12)
    np.testing.assert_allclose(basis @ basis.T, state[1] @ state[1].T, atol=1e-12)
    # Rank-deficient stack: level 2 repeats two rows of level 1 with other targets.
    a2 = np.vstack([levels[0].A[:2], rng.standard_normal((3, 30))])
    deficient = [levels[0], Level(a2, rng.standard_normal(5), levels[0].C, levels[0].d, ())]
    dq_def, _ = leading_optimum(deficient)
    ref = task_priority([(lv.A, lv.b) for lv in deficient])[0]
    assert dq_def is not None
    np.testing.assert_allclose(dq_def, ref, atol=1e-10)


def test_a_failed_qr_is_not_tried_again_for_a_while() -> None:
    """Rank-deficient leading levels (row 15 of level 1 the sum of rows 1 and 2): the stacked
    block's and level 1's QRs do not prove the rank, the memo skips them for QR_RETRY
    calls, and the answers are bit for bit the memo-less ones (the SVD decides both)."""
    rng = np.random.default_rng(4)
    a1 = rng.standard_normal((15, 25))
    a1[14] = a1[0] + a1[1]
    b1 = a1 @ rng.standard_normal(25)  # consistent
    empty_c, empty_d = np.zeros((0, 25)), np.zeros(0)
    levels = [
        Level(a1, b1, empty_c, empty_d, ()),
        Level(rng.standard_normal((6, 25)), rng.standard_normal(6), empty_c, empty_d, ()),
    ]
    memo: dict[Any, int] = {}
    first = leading_optimum(levels, memo=memo)
    assert memo == {("stack", 2): QR_RETRY, ("qr", 0): QR_RETRY}
    for left in range(QR_RETRY - 1, -1, -1):
        dq, basis = leading_optimum(levels, memo=memo)
        assert memo == {("stack", 2): left, ("qr", 0): left}
        ref_dq, ref_basis = leading_optimum(levels)
        assert basis is not None and ref_basis is not None
        np.testing.assert_array_equal(basis, ref_basis)
        assert dq is not None and ref_dq is not None and first[0] is not None
        np.testing.assert_array_equal(dq, ref_dq)
        np.testing.assert_array_equal(dq, first[0])
    leading_optimum(levels, memo=memo)  # tried again: still unproved, skipped again
    assert memo == {("stack", 2): QR_RETRY, ("qr", 0): QR_RETRY}


def test_stacked_levels_and_a_last_one_in_one_constrained_solve(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Levels 1 and 2 of 6 and 9 rows on 25 dofs, a last level of 14 rows: one dgglse
    (constrained_optimum, and blocks_optimum without a basis after the last level) gives
    the projector's optimum (diffik.task_priority, pinv-based) to 1e-12; so does a level
    that uses up the freedom before the last (20 rows, then 9 on the 5 directions left).
    With level 2 repeating a row of level 1 (stack rank-deficient) it declines, remembers
    it, and the next QR_RETRY calls do not try; blocks_optimum then answers by the
    recursion, still the projector's (1e-10)."""
    rng = np.random.default_rng(12)
    levels = _random_levels(rng, 25, [6, 9, 14])
    blocks = [(lv.A, lv.b) for lv in levels]
    ref = task_priority(blocks)[0]
    x = constrained_optimum(levels)
    assert x is not None
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    dq, basis = blocks_optimum(blocks, last_basis=False)
    assert dq is not None and basis is None
    np.testing.assert_array_equal(dq, x)
    calls: list[int] = []
    real = closed_form.constrained_step

    def counted(*args: np.ndarray) -> np.ndarray | None:
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(closed_form, "constrained_step", counted)
    a2 = levels[1].A.copy()
    a2[0] = levels[0].A[0]
    deficient = [levels[0], Level(a2, levels[1].b, levels[1].C, levels[1].d, ()), levels[2]]
    memo: dict[Any, int] = {}
    assert constrained_optimum(deficient, memo) is None
    assert calls == [1] and memo[CONSTRAINED] == QR_RETRY
    for _ in range(QR_RETRY):
        assert constrained_optimum(deficient, memo) is None
    assert calls == [1] and memo[CONSTRAINED] == 0
    dq_def, _ = blocks_optimum([(lv.A, lv.b) for lv in deficient], last_basis=False, memo=memo)
    assert calls == [1, 1]  # tried again once the count ran out, and declined
    ref_def = task_priority([(lv.A, lv.b) for lv in deficient])[0]
    assert dq_def is not None
    np.testing.assert_allclose(dq_def, ref_def, rtol=0, atol=1e-10 * np.abs(ref_def).max())
    assert constrained_optimum(levels[:1]) is None  # one level: nothing to stack
    # 20 rows stacked, 9 use up the 5 directions left: level 3 cannot move dq.
    used_up = _random_levels(rng, 25, [20, 9, 14])
    x_up = constrained_optimum(used_up)
    ref_up = task_priority([(lv.A, lv.b) for lv in used_up])[0]
    assert x_up is not None
    np.testing.assert_allclose(x_up, ref_up, rtol=0, atol=1e-12 * np.abs(ref_up).max())
    short: dict[Any, int] = {}  # 24 rows in all: freedom left, not a shape it takes
    assert constrained_optimum(_random_levels(rng, 25, [20, 3, 1]), short) is None
    assert short == {}


#: (rows and nonzero columns of level 1, of level 2, the held dof, the QRs tried): two
#: chains of 6 dofs (a dual arm, 0-5 and 6-11), a posture of 12 rows below.
SHORT_CASES = [
    # Level 1: 4 rows on dofs 0-3, dof 2 held: 3 free columns, short.
    ((4, range(4)), (4, range(6, 12)), 2, []),
    # Both levels (3 rows each) on dofs 0-3: 4 columns for 6 stacked rows, short.
    ((3, range(3)), (3, range(4)), 11, []),
    # Dof 8 held: level 2 keeps 5 columns for 4 rows; the constrained QR answers.
    ((4, range(4)), (4, range(6, 12)), 8, ["constrained"]),
]


@pytest.mark.parametrize(("first", "second", "held_dof", "expected"), SHORT_CASES)
def test_held_dofs_that_leave_a_stack_short_skip_the_stacked_qrs(
    monkeypatch: pytest.MonkeyPatch,
    first: tuple[int, range],
    second: tuple[int, range],
    held_dof: int,
    expected: list[str],
) -> None:
    """With dofs held, a stack with fewer free columns than rows (in a level, or in all
    of them together) cannot have full row rank: neither the constrained nor the stacked
    QR is tried (either would only fail to prove it) and the recursion answers, the
    projector's own answer on the free dofs (1e-12). A stack that is not short takes the
    constrained QR, which answers."""
    rng = np.random.default_rng(5)
    nv = 12
    blocks = []
    for m, cols in (first, second):
        a = np.zeros((m, nv))
        a[:, list(cols)] = rng.standard_normal((m, len(cols)))
        blocks.append((a, rng.standard_normal(m)))
    blocks.append((np.eye(nv), rng.standard_normal(nv)))
    tried: list[str] = []
    real_c, real_s = closed_form.constrained_step, closed_form.full_row_rank_step

    def constrained(*args: np.ndarray) -> np.ndarray | None:
        tried.append("constrained")
        return real_c(*args)

    def stacked(*args: Any) -> Any:
        tried.append("stacked")
        return real_s(*args)

    monkeypatch.setattr(closed_form, "constrained_step", constrained)
    monkeypatch.setattr(closed_form, "full_row_rank_step", stacked)
    free = np.array([i for i in range(nv) if i != held_dof])
    fixed, value = np.array([held_dof]), np.array([0.05])
    dq, _ = blocks_optimum(blocks, last_basis=False, held=(free, fixed, value))
    assert tried == expected
    on_free = [(a[:, free], b - a[:, fixed] @ value) for a, b in blocks]
    ref = task_priority(on_free)[0]
    assert dq is not None
    np.testing.assert_allclose(dq, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


# The reduced problem: the same rows on z. ---------------------------------------------------


def test_the_reduced_rows_are_the_hierarchys_rows_on_z() -> None:
    """``dq = x0 + Z z``: every level's residual, every bounded dof's box and every general
    row read the same on z as on dq (1e-12); unbounded dofs give no row."""
    rng = np.random.default_rng(2)
    nv = 9
    levels = _random_levels(rng, nv, [3, 2, 9])
    lb, ub = -rng.uniform(0.1, 1.0, nv), rng.uniform(0.1, 1.0, nv)
    lb[0], ub[0] = -NO_BOUND, NO_BOUND  # a floating dof
    general = rng.standard_normal((2, nv))
    eye = np.eye(nv)
    g = np.vstack([eye[1:], -eye[1:], general])
    h = np.concatenate([ub[1:], -lb[1:], rng.uniform(0.5, 1.0, 2)])
    gen_idx = np.array([2 * (nv - 1), 2 * (nv - 1) + 1])
    hier = Hierarchy(
        levels, g, h, ("box", "rows"), (slice(0, 16), slice(16, 18)), nv, (lb, ub), gen_idx
    )
    x0, basis = leading_optimum(levels[:2])
    assert x0 is not None and basis is not None and basis.shape == (nv, 4)
    red = reduced(hier, 2, x0, basis)
    assert red.nv == 4 and red.G.shape == (2 * (nv - 1) + 2, 4) and red.box is None
    for _ in range(5):
        z = rng.standard_normal(4)
        dq = x0 + basis @ z
        lv, red_lv = levels[2], red.levels[0]
        np.testing.assert_allclose(red_lv.A @ z - red_lv.b, lv.A @ dq - lv.b, atol=1e-12)
        want = np.concatenate([dq[1:] - ub[1:], general @ dq - h[16:], lb[1:] - dq[1:]])
        np.testing.assert_allclose(red.G @ z - red.h, want, atol=1e-12)


# Exactness: against references independent of DAQP. ---------------------------------------


def _null_space_qp(h: Hierarchy, eliminated: int) -> np.ndarray:
    """The last level over the optima of the others within the box, by quadprog on their
    null space (scipy's SVD): the reference of the reduction's plain QP."""
    a = np.vstack([lv.A for lv in h.levels[:eliminated]])
    b = np.concatenate([lv.b for lv in h.levels[:eliminated]])
    x0 = np.linalg.lstsq(a, b, rcond=None)[0]
    z = scipy.linalg.null_space(a)
    assert h.box is not None
    lb, ub = h.box
    ok = (ub < NO_BOUND) | (lb > -NO_BOUND)
    last = h.levels[-1]
    m, c = last.A @ z, last.b - last.A @ x0
    rows = np.vstack([-z[ok], z[ok]])  # quadprog: C^T x >= b
    bounds = np.concatenate([x0[ok] - ub[ok], lb[ok] - x0[ok]])
    sol = quadprog.solve_qp(m.T @ m, m.T @ c, rows.T, bounds)[0]
    return x0 + z @ sol


def test_the_wrist_step_is_exact_by_both_paths() -> None:
    """The captured step: DAQP at the table's rho_soft ends 3.5e-11 over a bound; the
    refinement used to solve it again at DAQP's own 1e-6, whose answer left level 1 at
    5e-6, and the polish from that working set left the wrists at 0.020 (the limits
    allow 1.6e-17). Now a violation within DAQP's tolerance is polished directly, and the
    reduction (the default) never gets there: both meet levels 1 and 2 and match quadprog
    on the null space."""
    h = _load("h1_hands_missed.npz")
    resolved, flag = hdaqp._solve_cold(fill(h), {**TABLE, "rho_soft": hdaqp.DAQP_RHO_SOFT})
    assert flag in hdaqp.SUCCESS
    assert level_residuals(h, np.array(resolved[: h.nv]))[0] > 1e-6  # why not to re-solve
    assert h.box is not None
    lb, ub = h.box
    ref = _null_space_qp(h, 2)
    assert np.all(ref >= lb - 1e-9) and np.all(ref <= ub + 1e-9)
    for reduce in (True, False):
        dq = hdaqp.solve_hdaqp(h, reduce=reduce, **TABLE)
        r = level_residuals(h, dq)
        assert r[0] <= 1e-12 and r[1] <= 1e-12  # met: both levels are consistent in the box
        assert np.all(dq >= lb - 1e-11) and np.all(dq <= ub + 1e-11)
        # The posture over that set: quadprog's optimum, to its accuracy (1e-9 here).
        assert r[2] == pytest.approx(level_residuals(h, ref)[2], rel=1e-9)
        np.testing.assert_allclose(dq, ref, atol=1e-8)


@pytest.mark.parametrize("seed", range(12))
def test_reduction_is_lexicographic_when_level_1_cannot_be_met(seed: int) -> None:
    """planar3, the box a tenth of what level 1 asks (test_robust_limits' case): level 1's
    optima miss the box, the reduction is refused, the whole solve answers; with the box
    wide, level 1 is eliminated. Both against the exhaustive reference (1e-8)."""
    model = diffik.load_scene("planar3")
    dt = 1e-2
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.0, 2.0, 3)
    cfg = mink.Configuration(model, q)
    levels = seed_levels(model, dt, rng.uniform(-1, 1, 3), rng.uniform(-6, 6, 2))
    for scale in (0.02, 1.0):
        limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model, scale=scale)]
        h = diffik.build_hierarchy(cfg, levels, dt, limits)
        (a1, b1), (a2, b2) = [(lv.A, lv.b) for lv in h.levels]
        lb, ub = planar3_box(q, dt, scale)
        r1, r2 = lexicographic_reference(a1, b1, a2, b2, lb, ub)
        dq = hdaqp.solve_hdaqp(h, **TABLE)
        tol = 1e-8 * max(1.0, float(np.abs(b1).max()))
        got = level_residuals(h, dq)
        assert got[0] == pytest.approx(r1, abs=tol)
        assert got[1] == pytest.approx(r2, abs=tol)
        assert np.all(dq >= lb - 1e-11) and np.all(dq <= ub + 1e-11)


def test_a_kept_solver_guesses_from_the_last_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """arm7 pose / posture in a loop: at rest the closed form's step is feasible (the
    guess is every level); a pose goal 22 cm away first saturates the velocity limit
    with the pose unmet (guess 0: the whole solve), then with the pose met (guess 1: the
    posture alone on the one direction left, clipped to its interval without a DAQP
    call), then nothing is active (guess 2). Every step equals the whole solve's within
    the table's tolerance (1e-7 relative)."""
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model, np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0]))
    pose = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0, gain=0.06)
    pose.set_target_from_configuration(cfg)
    posture = mink.PostureTask(model, cost=1.0)
    posture.set_target_from_configuration(cfg)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    ik = diffik.IKSolver(model, [[pose], [posture]], 0.01, solver="hdaqp", limits=limits)
    directions = _count_one_direction(monkeypatch)
    ik.solve(cfg)
    assert ik.hierarchy is not None and ik.hierarchy.workspace is not None
    assert ik.hierarchy.workspace[GUESS] == 2  # every level met, nothing active
    target = cfg.get_transform_frame_to_world("tip", "site")
    pose.set_target(mink.SE3.from_translation(np.array([0.2, 0.1, 0.0])) @ target)
    guesses = []
    for _ in range(30):
        res = ik.solve(cfg)
        h = ik.hierarchy
        assert h is not None and h.workspace is not None
        guesses.append(h.workspace[GUESS])
        copy = Hierarchy(h.levels, h.G, h.h, h.limit_names, h.limit_slices, h.nv, h.box, h.general)
        whole = hdaqp.solve_hdaqp(copy, reduce=False, **TABLE)
        np.testing.assert_allclose(res.dq, whole, atol=1e-7 * max(1.0, np.abs(whole).max()))
        cfg.integrate_inplace(res.v, 0.01)
    assert {0, 1, 2} <= set(guesses)
    assert directions.count(True) >= guesses.count(1)  # every guess-1 step, exactly
    assert hdaqp.QP_MODELS not in ik.hierarchy.workspace  # no plain QP was needed


def _count_one_direction(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """Record each call of hdaqp's one-direction step (True: it found the answer)."""
    return count_answers(monkeypatch, hdaqp, "one_direction_step")


def _one_direction_problem(
    rng: np.random.Generator, box: bool, decides: bool
) -> tuple[Hierarchy, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """nv 3, level 1 two rows met inside the box (one direction ``u`` left), level 2 three
    rows (``decides``: it moves along ``u``; else its rows are orthogonal to ``u`` and the
    minimum norm decides). The limits as a box, or (``box=False``) as general rows."""
    nv = 3
    a1 = rng.standard_normal((2, nv))
    u = scipy.linalg.null_space(a1)[:, 0]
    half = rng.uniform(0.2, 1.0, nv)
    lb, ub = -half, half
    b1 = a1 @ rng.uniform(0.5 * lb, 0.5 * ub)  # met at an inner point
    a2 = rng.standard_normal((3, nv))
    if not decides:
        a2 -= np.outer(a2 @ u, u)
    b2 = rng.uniform(-3.0, 3.0, 3)
    hier = box_hierarchy([(a1, b1), (a2, b2)], lb, ub)
    if not box:
        hier = Hierarchy(hier.levels, hier.G, hier.h, ("rows",), hier.limit_slices, nv)
    return hier, a2, b2, lb, ub


@pytest.mark.parametrize("box", [True, False])
@pytest.mark.parametrize("seed", range(12))
def test_one_direction_left_is_the_lexicographic_optimum(seed: int, box: bool) -> None:
    """Level 1 met with one direction left: the reduction clips level 2's (or the minimum
    norm's) optimum along it to the interval the limits leave, without DAQP. Against the
    exhaustive reference level by level (1e-10), the whole DAQP solve to its tolerance
    (1e-8), and inside the limits; a level 2 orthogonal to the direction leaves the
    minimum norm to decide: against quadprog's minimum-norm point of level 1's optima in
    the box (1e-10; DAQP's whole solve, whose norm is its last and least accurate stage,
    is 1e-6 away there with the same residuals)."""
    rng = np.random.default_rng(seed)
    decides = seed % 3 != 0
    hier, a2, b2, lb, ub = _one_direction_problem(rng, box, decides)
    with pytest.MonkeyPatch.context() as mp:
        calls = _count_one_direction(mp)
        dq = hdaqp.solve_hdaqp(hier, **TABLE)
    whole = hdaqp.solve_hdaqp(hier, reduce=False, **TABLE)
    lv1 = hier.levels[0]
    r1, r2 = lexicographic_reference(lv1.A, lv1.b, a2, b2, lb, ub)
    got = level_residuals(hier, dq)
    assert got[0] == pytest.approx(r1, abs=1e-10) and r1 < 1e-12
    assert got[1] == pytest.approx(r2, abs=1e-10)
    if decides:
        np.testing.assert_allclose(dq, whole, atol=1e-8)
    else:
        nv = lb.size
        cons = np.hstack([lv1.A.T, np.eye(nv), -np.eye(nv)])
        rhs = np.concatenate([lv1.b, lb, -ub])
        ref = quadprog.solve_qp(np.eye(nv), np.zeros(nv), cons, rhs, meq=lv1.A.shape[0])[0]
        np.testing.assert_allclose(dq, ref, atol=1e-10)
        np.testing.assert_allclose(dq, whole, atol=1e-5)
    assert np.all(dq >= lb - 1e-12) and np.all(dq <= ub + 1e-12)
    closed, _ = leading_optimum(hier.levels)
    assert closed is not None
    if np.all(closed >= lb) and np.all(closed <= ub):
        assert calls == []  # the closed form's step was the answer
    else:
        assert calls == [True]


def test_one_direction_left_misses_a_row_it_cannot_move() -> None:
    """Level 1 met only outside the box along a dof the direction does not move: no
    interval, None (the caller eliminates fewer levels)."""
    nv = 3
    a1 = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # u = e_3
    lb, ub = -np.ones(nv), np.ones(nv)
    hier = box_hierarchy([(a1, np.array([2.0, 0.0])), (np.eye(nv), np.zeros(nv))], lb, ub)
    x0, basis = leading_optimum(hier.levels[:1])
    assert x0 is not None and basis is not None and basis.shape == (3, 1)
    assert hdaqp.one_direction_step(hier, 1, x0, basis[:, 0]) is None
    dq = hdaqp.solve_hdaqp(hier, **TABLE)  # the whole solve: dof 1 at its bound
    np.testing.assert_allclose(dq, [1.0, 0.0, 0.0], atol=1e-9)


def test_next_guess_counts_the_levels_met() -> None:
    rng = np.random.default_rng(1)
    levels = _random_levels(rng, 6, [2, 2, 6])
    h = Hierarchy(levels, np.zeros((0, 6)), np.zeros(0), (), (), 6)
    x2, _ = leading_optimum(levels[:2])
    assert x2 is not None
    assert next_guess(h, x2, 0, -np.inf) == 3  # levels 1 and 2 met, nothing active: all
    assert next_guess(h, x2, 0, 0.0) == 2  # a hard row active: the last level stays
    assert next_guess(h, np.zeros(6), 0, -np.inf) == 0


@pytest.mark.parametrize("seed", range(20))
def test_a_kept_hierarchy_stays_lexicographic_through_its_guesses(seed: int) -> None:
    """Random two-level box problems (nv 4; level 1 two rows, rank-deficient for odd seeds;
    level 2 four rows) solved in sequence on one kept hierarchy, each a small change of the
    last, so every guess of the reduction is exercised (met, missed, closed form): every
    answer within 1e-8 of the exhaustive reference, level by level, and inside the box to
    DAQP's primal tolerance (the table's 1e-10: a warm whole solve may end 3.7e-11 over a
    bound, which its polish cannot remove without a worse level)."""
    rng = np.random.default_rng(seed)
    nv = 4
    a1 = rng.standard_normal((2, nv))
    if seed % 2:
        a1[1] = 2.0 * a1[0]  # dependent rows
    a2 = rng.standard_normal((4, nv))
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    h = Hierarchy(
        [
            Level(a1, np.zeros(2), empty_c, empty_d, ()),
            Level(a2, np.zeros(4), empty_c, empty_d, ()),
        ],
        np.vstack([np.eye(nv), -np.eye(nv)]),
        np.zeros(2 * nv),
        ("box",),
        (slice(0, 2 * nv),),
        nv,
        (np.zeros(nv), np.zeros(nv)),
        np.zeros(0, dtype=int),
        workspace={},
    )
    for _ in range(6):
        b1 = rng.uniform(-1.0, 1.0, 2)
        if seed % 2:
            b1[1] = 2.0 * b1[0] + rng.choice([0.0, 0.3])  # consistent or not
        half = rng.uniform(0.05, 1.0, nv)
        lb, ub = -half, half * rng.uniform(0.2, 1.0, nv)
        h.levels[0].b[...] = b1
        h.levels[1].b[...] = rng.uniform(-1.0, 1.0, 4)
        assert h.box is not None
        h.box[0][...], h.box[1][...] = lb, ub
        h.h[...] = np.concatenate([ub, -lb])
        dq = hdaqp.solve_hdaqp(h, **TABLE)
        r1, r2 = lexicographic_reference(a1, b1, a2, h.levels[1].b, lb, ub)
        got = level_residuals(h, dq)
        assert got[0] == pytest.approx(r1, abs=1e-8)
        assert got[1] == pytest.approx(r2, abs=1e-8)
        primal = TABLE["primal_tol"]
        assert np.all(dq >= lb - primal) and np.all(dq <= ub + primal)


def test_far_outside_measures_the_excess_in_box_widths() -> None:
    """Outside by more than the box is wide on some dof: True; by less, or inside, or on
    a dof without a bound (NO_BOUND), or without a box: False. A zero-width box (a pinned
    dof) counts from ACTIVE_TOL."""
    lb, ub = np.array([-0.1, -NO_BOUND, 0.2]), np.array([0.1, NO_BOUND, 0.2])
    h = box_hierarchy([(np.eye(3)[:1], np.zeros(1))], lb, ub)
    assert not far_outside(h, np.array([0.0, 0.0, 0.2]))
    assert not far_outside(h, np.array([0.29, 5.0, 0.2]))  # 0.19 out: under 0.2 wide
    assert far_outside(h, np.array([0.31, 0.0, 0.2]))
    assert far_outside(h, np.array([-0.31, 0.0, 0.2]))
    assert not far_outside(h, np.array([0.0, 1e29, 0.2]))  # no bound: never far
    assert not far_outside(h, np.array([0.0, 0.0, 0.2 + 1e-10]))
    assert far_outside(h, np.array([0.0, 0.0, 0.2 + 1e-8]))  # a pinned dof
    assert not far_outside(h, None)
    rows = Hierarchy(h.levels, h.G, h.h, ("rows",), h.limit_slices, 3)  # no box
    assert not far_outside(rows, np.array([9.0, 0.0, 0.2]))


def test_a_guess_far_outside_the_box_is_not_attempted() -> None:
    """solve_eliminated hands no far-outside guess with more than one direction left to
    the backend's attempt, at either depth: level 1 asking dof 0 for twenty box widths,
    neither depth 2 nor the retry at depth 1 is attempted (None: the whole hierarchy
    next); 0.05 out, both are; level 2 far out alone, only depth 1 is. With one direction
    left (3 dofs) the attempt is made anyway (it is an interval)."""
    calls: list[int] = []

    def attempt(depth: int, x0: Any, basis: Any) -> None:
        calls.append(depth)
        return None

    def solve(b1: float, b2: float, nv: int = 4) -> list[int]:
        eye = np.eye(nv)
        levels = [(eye[:1], np.array([b1])), (eye[1:2], np.array([b2])), (eye, np.zeros(nv))]
        lb, ub = np.full(nv, -0.1), np.full(nv, 0.1)
        h = box_hierarchy(levels, lb, ub)
        worst = lambda dq: float(np.maximum(dq - ub, lb - dq).max())  # noqa: E731
        calls.clear()
        assert solve_eliminated(h, GUESS, attempt, worst, 1e-11) is None
        return list(calls)

    assert solve(4.0, 0.0) == []
    assert solve(0.15, 0.0) == [2, 1]
    assert solve(0.05, 4.0) == [1]
    assert solve(4.0, 0.0, nv=3) == [2]  # one direction left at depth 2


def test_the_retry_with_one_level_fewer_reuses_the_recursions_state(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Where the recursion solved the guessed levels level by level (a stack it cannot
    prove: level 2 repeats level 1's row), the retry with one level fewer takes level 1's
    state from that recursion (``leading_optimum``'s ``states``): one call, not two, and the
    attempt gets bit for bit what a fresh ``leading_optimum`` of level 1 gives. Where the
    stack is proved there is no such state and none is listed."""
    calls = count_answers(monkeypatch, elimination, "leading_optimum")
    seen: list[tuple[int, np.ndarray, np.ndarray]] = []

    def attempt(depth: int, x0: Any, basis: Any) -> None:
        seen.append((depth, x0.copy(), basis.copy()))
        return None

    eye = np.eye(4)
    levels = [
        (eye[:1], np.array([0.15])),  # 0.05 outside the box: attempted, not far
        (eye[:2], np.array([0.0, 0.05])),
        (eye, np.zeros(4)),
    ]
    lb, ub = np.full(4, -0.1), np.full(4, 0.1)
    h = box_hierarchy(levels, lb, ub)
    worst = lambda dq: float(np.maximum(dq - ub, lb - dq).max())  # noqa: E731
    assert solve_eliminated(h, GUESS, attempt, worst, 1e-11) is None
    assert [depth for depth, _, _ in seen] == [2, 1]
    assert len(calls) == 1
    ref_x, ref_basis = leading_optimum(h.levels[:1])
    assert ref_x is not None and ref_basis is not None
    np.testing.assert_array_equal(seen[1][1], ref_x)
    np.testing.assert_array_equal(seen[1][2], ref_basis)
    states: list[Any] = []
    leading_optimum(_random_levels(np.random.default_rng(8), 30, [6, 9]), states=states)
    assert states == []  # the two levels in one proved block: no state of level 1 alone
