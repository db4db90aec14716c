"""Dual arms of 7-dof arms: groups decided by two levels (diffik.solve.backends.separable).

A 7-dof arm under its 6-d gripper keeps one direction ``u`` after its first level: the
first level's optima in the box are the segment ``y* + t u`` in it, and the next level with
rows on the arm (the posture) picks ``t``. The reference is independent of that path: the
**KKT conditions** (``tests.helpers.hqp_helpers.kkt_reference``, with numpy's least
squares and scipy's null space). At the step's own bounds (the joints it holds), the
levels' equality-constrained optimum is computed anew (level 1 by minimum-norm least
squares on the free joints, level 2 on its null space) and must be the step; then the
first level's gradient on each held joint must point out of the box, and the second
level's stationarity on the first level's optima (``x2^T (x2 y - r2) + x1^T mu + lambda
= 0``, ``lambda`` on the held joints the first level does not pin) must hold with
multipliers of the right signs. For a convex
problem that proves the step the lexicographic optimum, where the cascades are not
reliable: a first level not met leaves a slab of optima to round-off (its width about
``sqrt(2 eps |r|) / s_min``, here up to 1e-7), in which a cascade trades at the second
level (measured: pyqpmad's cascade up to 1.5e-7 from the step, its first level 2.8e-15
worse).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import quadprog

import diffik
import diffik.solve.backends.hdaqp as hdaqp
import diffik.solve.backends.hdaqp_polish as hdaqp_polish
from diffik.hqp.problem import Hierarchy, Level
from diffik.solve.backends.separable import HELD, plan, separable_step
from diffik.solve.registry import SOLVERS
from tests.helpers.hqp_helpers import (
    KKT_AT_BOUND,
    box_hierarchy,
    boxed,
    count_answers,
    kkt_reference,
)

TABLE = SOLVERS["hdaqp"].settings
#: Joints per arm, gripper rows per arm, fingers per arm.
ARM, GRIPPER, FINGERS = 7, 6, 2
SIDE = ARM + FINGERS
#: The grippers' Jacobians are of condition at most COND.
COND = 50.0
#: The step against the reference at its own bounds [rad]: both solve the same linear
#: systems, of condition up to COND (measured 2e-16).
REF_TOL = 1e-12
#: Joints within this of a bound [rad] count as held (kkt_reference's).
AT_BOUND = KKT_AT_BOUND


def _jacobian(rng: np.random.Generator) -> np.ndarray:
    """A random (GRIPPER, ARM) matrix of rank GRIPPER, condition at most COND."""
    u, _ = np.linalg.qr(rng.standard_normal((GRIPPER, GRIPPER)))
    v, _ = np.linalg.qr(rng.standard_normal((ARM, ARM)))
    return (u * np.geomspace(1.0, 1.0 / COND, GRIPPER)) @ v[:GRIPPER]


def dual_arm_7(
    rng: np.random.Generator,
    width: float,
    workspace: dict[str, Any] | None = None,
    reach: float = 0.3,
    pull: float = 0.1,
) -> Hierarchy:
    """Joints ``[left arm, left fingers, right arm, right fingers]``; level 1 the left
    gripper, level 2 the right (each the image of a joint motion of up to ``reach``),
    level 3 a posture on every joint (targets of scale ``pull``); the box ``|dq| <=
    width`` (a tenth of the joints ten times wider)."""
    nv = 2 * SIDE
    levels = []
    for arm in (0, 1):
        a = np.zeros((GRIPPER, nv))
        x = _jacobian(rng)
        a[:, arm * SIDE : arm * SIDE + ARM] = x
        levels.append((a, x @ rng.uniform(-reach, reach, ARM)))
    levels.append((np.diag(rng.uniform(0.1, 1.0, nv)), rng.standard_normal(nv) * pull))
    ub = np.full(nv, width) * np.where(rng.random(nv) < 0.1, 10.0, 1.0)
    return box_hierarchy(levels, -ub, ub, workspace)


def _box_qp(*qp: np.ndarray) -> np.ndarray | None:
    return hdaqp._box_qp(qp, TABLE)


def _arms(h: Hierarchy) -> list[tuple[slice, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per arm: its columns and its first two levels' rows there ``(x1, r1, x2, r2)``."""
    out = []
    for arm in (0, 1):
        cols = slice(arm * SIDE, arm * SIDE + ARM)
        posture = h.levels[2]
        out.append(
            (
                cols,
                h.levels[arm].A[:, cols],
                h.levels[arm].b,
                posture.A[cols, cols],
                posture.b[cols],
            )
        )
    return out


def test_random_7dof_dual_arms_are_their_kkt_points() -> None:
    """120 random dual arms: under a narrow, a middle and a wide box (0.02, 0.05, 0.5),
    and under the middle one with grippers near (0.01) and a posture far (1): the
    grouped path takes every one (two arms as segments, four fingers), and each arm's
    step is the KKT reference's at its own bounds (REF_TOL) with every condition met;
    hdaqp's whole-hierarchy solve (DAQP and its polish) agrees to 1e-6 (the slab of the
    module notes; measured 3.4e-8). All three kinds of arm are met: a gripper held back
    (level 1 not met), a gripper met with joints held (by the posture), every joint free."""
    rng = np.random.default_rng(31)
    kinds = {"blocked": 0, "held": 0, "free": 0}
    worst = 0.0
    for i in range(120):
        near = i % 4 == 3
        h = dual_arm_7(rng, (0.02, 0.05, 0.5, 0.05)[i % 4], reach=0.01 if near else 0.3,
                       pull=1.0 if near else 0.1)  # fmt: skip
        found = plan(h)
        assert found is not None and not found.groups
        assert [s[0].tolist() for s in found.segments] == [list(range(7)), list(range(9, 16))]
        assert [(s[1], s[3]) for s in found.segments] == [(0, 2), (1, 2)]
        dq = separable_step(h, _box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert dq is not None
        lb, ub = h.box  # type: ignore[misc]
        for cols, x1, r1, x2, r2 in _arms(h):
            ref, verdict = kkt_reference(x1, r1, x2, r2, lb[cols], ub[cols], dq[cols])
            assert verdict == "ok", (i, verdict)
            assert np.max(np.abs(dq[cols] - ref)) <= REF_TOL
            worst = max(worst, float(np.max(np.abs(dq[cols] - ref))))
            met = np.linalg.norm(x1 @ dq[cols] - r1) <= 1e-12
            at = np.any(np.abs(np.abs(dq[cols]) - ub[cols]) <= AT_BOUND)
            kinds["held" if met and at else "free" if met else "blocked"] += 1
        whole = hdaqp.solve_hdaqp(h, reduce=False, **TABLE)
        assert np.max(np.abs(dq - whole)) <= 1e-6
        ours = diffik.solve_hierarchy(h, "hdaqp", fallback=False).dq  # or the closed form's
        assert np.max(np.abs(ours - dq)) <= REF_TOL
    print(f"\n{kinds}, worst against the reference {worst:.2g}")
    assert min(kinds.values()) >= 20, kinds  # of 240 arms


def test_a_kept_hierarchy_starts_the_segment_from_the_joints_held_last_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The second solve of a held-back dual arm through a kept workspace holds the first
    solve's joints without a box QP and answers the same bit for bit."""
    calls = count_answers(monkeypatch, hdaqp, "_box_qp")
    space: dict[str, Any] = {}
    h = dual_arm_7(np.random.default_rng(32), 0.02, workspace=space)
    first = hdaqp.solve_hdaqp(h, **TABLE)
    assert calls and HELD in space
    before = len(calls)
    again = hdaqp.solve_hdaqp(h, **TABLE)
    assert len(calls) == before
    assert np.array_equal(first, again)


def test_a_kept_hierarchy_whose_grippers_were_met_takes_the_reduction_first(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Grippers met, the posture holding joints at the last step: the next solve takes the
    reduction (the last level's QP on the grippers' optima, cheaper there: 167 against
    251 us with the groups first, diffik.solve.backends.separable's notes), not the groups, and
    answers the groups' step (REF_TOL); a held-back gripper goes to the groups first."""
    grouped = count_answers(monkeypatch, hdaqp, "_separable")
    for near, width in ((True, 0.05), (False, 0.02)):
        space: dict[str, Any] = {}
        h = dual_arm_7(np.random.default_rng(34), width, space, 0.01 if near else 0.3,
                       1.0 if near else 0.1)  # fmt: skip
        hdaqp.solve_hdaqp(h, **TABLE)  # the first step: what the next one guesses from
        before = len(grouped)
        dq = hdaqp.solve_hdaqp(h, **TABLE)
        assert grouped[before:] == ([] if near else [True])
        ref = separable_step(h, _box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert ref is not None and np.max(np.abs(dq - ref)) <= REF_TOL
        assert h.box is not None
        assert np.any(np.abs(np.abs(dq) - h.box[1]) <= AT_BOUND)  # a joint held, either way


def test_a_joint_the_free_direction_does_not_move_does_not_bound_it() -> None:
    """An arm whose gripper's free direction ``u`` does not move joint 3 (exactly zero
    there; the SVD gives round-off, as on two iiwa 14 at their home pose, where this
    was found: ``tests/test_dual_7dof.py``), joint 3 held at its bound by the gripper,
    the posture pulling along ``+u`` or ``-u``: the step is the KKT point (before, the
    round-off entry bounded ``t`` at 0 on one side, the posture 1.0228 where 1.0156 is
    reachable on the robot)."""
    rng = np.random.default_rng(35)
    nv = 2 * SIDE
    u = rng.standard_normal(ARM)
    u[3] = 0.0
    u /= np.linalg.norm(u)
    for sign in (1.0, -1.0):
        # Joint 3 on a row of its own, the other six under five rows orthogonal to u; the
        # rows mixed (the same null space, u's entry 3 no longer an exact zero).
        x = np.zeros((GRIPPER, ARM))
        others = [0, 1, 2, 4, 5, 6]
        block = rng.standard_normal((GRIPPER - 1, ARM - 1))
        x[:-1, others] = block - np.outer(block @ u[others], u[others])
        x[-1, 3] = 1.0
        x = np.linalg.qr(rng.standard_normal((GRIPPER, GRIPPER)))[0] @ x
        left = np.zeros((GRIPPER, nv))
        left[:, :ARM] = x
        q = rng.uniform(-0.005, 0.005, ARM)
        q[3] = 0.2  # far beyond joint 3's bound: held there, the others met
        right = dual_arm_7(rng, 0.05).levels[1]
        posture = np.zeros(nv)
        posture[:ARM] = sign * 0.04 * u  # along the free direction, within the box
        h = box_hierarchy(
            [(left, x @ q), (right.A, right.b), (np.eye(nv), posture)],
            np.full(nv, -0.05),
            np.full(nv, 0.05),
        )
        dq = separable_step(h, _box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert dq is not None
        assert dq[3] == 0.05
        cols = slice(0, ARM)
        lb, ub = h.box  # type: ignore[misc]
        ref, verdict = kkt_reference(
            x, x @ q, np.eye(ARM), posture[:ARM], lb[cols], ub[cols], dq[cols]
        )
        assert verdict == "ok", (sign, verdict)
        assert np.max(np.abs(dq[cols] - ref)) <= REF_TOL


def test_a_7dof_arm_beside_a_6dof_one_each_by_its_own_way() -> None:
    """A left 7-dof arm (a segment) and a right 6-dof arm (its gripper decides it), held
    back and free, through a kept workspace twice (the joints each held, kept in one
    record for both kinds, start the second solve): the left arm is the KKT point of its
    two levels, the right one quadprog's box-constrained least squares of its gripper."""
    rng = np.random.default_rng(36)
    for width in (0.02, 0.05, 0.5):
        h7 = dual_arm_7(rng, width)
        right = slice(SIDE, SIDE + ARM - 1)  # the right arm's first 6 joints
        a2 = np.zeros_like(h7.levels[1].A)
        a2[:, right] = _jacobian(rng)[:, : ARM - 1]
        b2 = a2[:, right] @ rng.uniform(-0.3, 0.3, ARM - 1)
        lb, ub = h7.box  # type: ignore[misc]
        lb, ub = lb.copy(), ub.copy()
        lb[SIDE + ARM - 1] = ub[SIDE + ARM - 1] = 0.0  # its 7th joint pinned: no row on it
        space: dict[str, Any] = {}
        h = box_hierarchy(
            [(h7.levels[0].A, h7.levels[0].b), (a2, b2), (h7.levels[2].A, h7.levels[2].b)],
            lb,
            ub,
            space,
        )
        found = plan(h)
        assert found is not None
        assert [g[0].tolist() for g in found.groups] == [list(range(SIDE, SIDE + ARM - 1))]
        assert [s[0].tolist() for s in found.segments] == [list(range(ARM))]
        for _ in range(2):
            dq = separable_step(h, _box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
            assert dq is not None
            cols = slice(0, ARM)
            x1, x2 = h.levels[0].A[:, cols], h.levels[2].A[cols, cols]
            ref, verdict = kkt_reference(
                x1, h.levels[0].b, x2, h.levels[2].b[cols], lb[cols], ub[cols], dq[cols]
            )
            assert verdict == "ok" and np.max(np.abs(dq[cols] - ref)) <= REF_TOL
            x = a2[:, right]
            n = ARM - 1
            eye = np.eye(n)
            box_ls = quadprog.solve_qp(
                x.T @ x, x.T @ b2, np.hstack([eye, -eye]), np.concatenate([lb[right], -ub[right]])
            )[0]
            assert np.max(np.abs(dq[right] - box_ls)) <= 1e-12
            assert dq[SIDE + ARM - 1] == 0.0


def _rank_deficient(h: Hierarchy) -> Hierarchy:
    """The left gripper with two equal rows: rank 5 on the arm's 7 joints."""
    a = h.levels[0].A.copy()
    a[1] = a[0]
    b = h.levels[0].b.copy()
    b[1] = b[0]
    lv = h.levels[0]
    return boxed([Level(a, b, lv.C, lv.d, ()), *h.levels[1:]], *h.box)  # type: ignore[misc]


def _no_posture(h: Hierarchy) -> Hierarchy:
    """No posture row on the left arm: its gripper is the only level on it."""
    lv = h.levels[2]
    keep = np.r_[7:18]
    return boxed(
        [*h.levels[:2], Level(lv.A[keep], lv.b[keep], lv.C, lv.d, ())],
        *h.box,  # type: ignore[misc]
    )


@pytest.mark.parametrize("change", [_rank_deficient, _no_posture])
def test_what_two_levels_do_not_decide_goes_the_general_way(change: Any) -> None:
    """A gripper of rank 5 on its 7-dof arm, or no second level on the arm: no grouped
    step, and hdaqp's general path answers within its tabled tolerance of pyqpmad's
    cascade."""
    rng = np.random.default_rng(33)
    for width in (0.02, 0.5):
        h = change(dual_arm_7(rng, width))
        assert separable_step(h, _box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL) is None
        ours = diffik.solve_hierarchy(h, "hdaqp", fallback=False).dq
        ref = diffik.solve_hierarchy(h, "pyqpmad", fallback=False).dq
        assert np.max(np.abs(ours - ref)) <= SOLVERS["hdaqp"].tolerance
