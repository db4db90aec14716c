"""Hierarchies that fall apart into joint groups, solved group by group
(diffik.solve.backends.separable, hdaqp's and the daqp cascade's path for them).

References independent of the path: quadprog's dual active set on each group's deciding
level (its box-constrained least squares), quadprog's cascade of the whole hierarchy
(which does not group), and hdaqp's whole-hierarchy solve (``reduce=False``). The random
problems are dual arms: two groups of ``ARM`` joints, each under a gripper level of
``ARM`` rows (a random Jacobian of condition at most ``COND``), then a posture on every
joint, under a box that holds the grippers back on some problems and not on others.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import quadprog
import scipy.optimize

import diffik
import diffik.solve.backends.cascade as cascade
import diffik.solve.backends.hdaqp as hdaqp
import diffik.solve.backends.hdaqp_polish as hdaqp_polish
import diffik.solve.backends.separable as separable
from diffik.hqp.problem import Hierarchy, Level
from diffik.hqp.results import level_residuals
from diffik.solve.backends.separable import HELD, MAX_PLANS, plan, separable_step
from diffik.solve.registry import SOLVERS
from tests.helpers.hqp_helpers import (
    box_hierarchy,
    boxed,
    count_answers,
    lexicographically_better,
)

TABLE = SOLVERS["hdaqp"].settings
DATA = Path(__file__).resolve().parents[1] / "data"
#: Joints per arm and fingers per arm of the random dual arms.
ARM, FINGERS = 6, 2
#: The step against quadprog's box-constrained least squares, per group [rad]: the groups'
#: Jacobians are of condition at most COND, so both are good to about COND^2 times
#: round-off of the step (quadprog solves the normal equations; measured 4e-16).
COND = 50.0
BOX_TOL = 1e-12
#: Against quadprog's cascade: its own tolerance on these problems (measured 3e-15).
QUADPROG_TOL = 1e-10


def _jacobian(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random (n, n) matrix of condition at most :data:`COND`."""
    u, _ = np.linalg.qr(rng.standard_normal((n, n)))
    v, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (u * np.geomspace(1.0, 1.0 / COND, n)) @ v.T


def dual_arm(
    rng: np.random.Generator, width: float = 0.05, workspace: dict[str, Any] | None = None
) -> Hierarchy:
    """A random dual arm (module notes): joints ``[left arm, left fingers, right arm,
    right fingers]``, each gripper's target the image of a joint motion of up to 0.3, the
    box ``|dq| <= width`` (a tenth of the joints ten times wider)."""
    side = ARM + FINGERS
    nv = 2 * side
    levels = []
    for arm in (0, 1):
        a = np.zeros((ARM, nv))
        x = _jacobian(rng, ARM)
        a[:, arm * side : arm * side + ARM] = x
        levels.append((a, x @ rng.uniform(-0.3, 0.3, ARM)))  # the gripper's joint motion
    levels.append((np.diag(rng.uniform(0.1, 1.0, nv)), rng.standard_normal(nv) * 0.1))
    ub = np.full(nv, width) * np.where(rng.random(nv) < 0.1, 10.0, 1.0)
    return box_hierarchy(levels, -ub, ub, workspace)


def _box_ls(x: np.ndarray, r: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``argmin |x y - r|`` on ``lo <= y <= hi`` by quadprog's dual active set (scipy's
    BVLS stopped 2e-4 above the optimum on one of these problems, tol 1e-15)."""
    n = lo.size
    eye = np.eye(n)
    return np.asarray(
        quadprog.solve_qp(x.T @ x, x.T @ r, np.hstack([eye, -eye]), np.concatenate([lo, -hi]))[0]
    )


#: hdaqp's box QP (DAQP), kept before any test replaces it.
_BOX_QP = hdaqp._box_qp


def _daqp_box_qp(*qp: np.ndarray) -> np.ndarray | None:
    return _BOX_QP(qp, {k: v for k, v in TABLE.items() if k != "rho_soft"})


def test_random_dual_arms_are_solved_by_groups_as_quadprog_solves_them() -> None:
    """60 random dual arms, half under a narrow box (0.05) and half under a wide one
    (0.5): the path takes every one (4 fingers and 2 arms as groups), each arm's answer is
    quadprog's of its gripper level in its box (BOX_TOL; measured 4e-14) and the whole
    step quadprog's cascade's (QUADPROG_TOL; measured 1.3e-14), as hdaqp's. Both
    kinds of arm are met: held by a bound, and free inside the box."""
    rng = np.random.default_rng(11)
    held = free = 0
    for i in range(60):
        h = dual_arm(rng, width=0.05 if i % 2 else 0.5)
        found = plan(h)
        assert found is not None
        assert [g[0].tolist() for g in found.groups] == [list(range(6)), list(range(8, 14))]
        assert sorted(found.singles[0][0].tolist()) == [6, 7, 14, 15]
        stacked = found.stacked  # both arms and the fingers as one block-diagonal problem
        assert stacked is not None
        assert stacked.columns.tolist() == [*range(6), *range(8, 14), 6, 7, 14, 15]
        # the grippers' rows (levels 1 and 2: rows 0 to 11), the posture's on the fingers
        assert stacked.rows.tolist() == [*range(12), *(12 + np.array([6, 7, 14, 15]))]
        a_all = np.concatenate([lv.A for lv in h.levels])
        x = a_all[stacked.block]  # block diagonal: the left arm, the right arm, the fingers
        assert np.array_equal(x[:6, :6], h.levels[0].A[:, :6])
        assert np.array_equal(x[6:12, 6:12], h.levels[1].A[:, 8:14])
        assert np.count_nonzero(x[:6, 6:]) == np.count_nonzero(x[6:12, :6]) == 0
        fingers = x[12:, 12:]  # each finger's posture row on its own column
        assert np.array_equal(fingers, np.diag(np.diag(fingers)))
        assert np.count_nonzero(x[12:, :12]) == np.count_nonzero(x[:12, 12:]) == 0
        dq = separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert dq is not None
        lb, ub = h.box  # type: ignore[misc]
        for arm, cols in enumerate((slice(0, 6), slice(8, 14))):
            lv = h.levels[arm]
            ref = _box_ls(lv.A[:, cols], lv.b, lb[cols], ub[cols])
            assert np.max(np.abs(dq[cols] - ref)) <= BOX_TOL
            if np.any(np.abs(np.abs(dq[cols]) - ub[cols]) <= 1e-15):
                held += 1
            else:
                free += 1
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        assert np.max(np.abs(dq - quad)) <= QUADPROG_TOL
        ours = diffik.solve_hierarchy(h, "hdaqp", fallback=False).dq  # or the closed form's
        assert np.max(np.abs(ours - quad)) <= QUADPROG_TOL
    assert held >= 20 and free >= 20  # of 120 arms (measured: 60 and 60)


def test_both_grippers_on_one_level_are_one_block() -> None:
    """Both grippers at level 1 (12 rows), the posture at 2: the two arms are decided by
    the same level, their rows its first twelve in the block, and on 40 random dual arms
    (half held back by a narrow box) the grouped step is quadprog's cascade's
    (QUADPROG_TOL; measured 6e-14)."""
    rng = np.random.default_rng(5)
    for i in range(40):
        two = dual_arm(rng, width=0.05 if i % 2 else 0.5)
        grippers = (
            np.vstack([two.levels[0].A, two.levels[1].A]),
            np.concatenate([two.levels[0].b, two.levels[1].b]),
        )
        h = box_hierarchy([grippers, (two.levels[2].A, two.levels[2].b)], *two.box)  # type: ignore[misc]
        found = plan(h)
        assert found is not None and found.stacked is not None
        assert [g[1] for g in found.groups] == [0, 0]
        assert found.stacked.rows.tolist() == [*range(12), *(12 + np.array([6, 7, 14, 15]))]
        dq = separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert dq is not None
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        assert np.max(np.abs(dq - quad)) <= QUADPROG_TOL


def test_the_daqp_cascade_solves_the_groups_as_quadprog_solves_them(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The daqp cascade (qpsolvers' name "daqp", DAQP called directly) takes the same path
    with DAQP's box QP (:func:`~diffik.solve.backends.cascade_qp.daqp_box`): on 40 random
    dual arms, half of them held back by a narrow box, its step is quadprog's cascade's
    (QUADPROG_TOL; measured 2.0e-14), by groups on every held-back problem (where the
    reduction fails: one-off problems try it first); ``eliminate=False`` does not group."""
    grouped = count_answers(monkeypatch, cascade, "separable_step")
    rng = np.random.default_rng(13)
    for i in range(40):
        h = dual_arm(rng, width=0.05 if i % 2 else 0.5)
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        ours = cascade.solve_cascade(h, "daqp", **SOLVERS["daqp"].settings)
        assert np.max(np.abs(ours - quad)) <= QUADPROG_TOL
    assert sum(grouped) >= 20  # measured: 20
    calls = len(grouped)  # eliminate=False: one QP per level, no groups
    plain = cascade.solve_cascade(h, "daqp", eliminate=False, **SOLVERS["daqp"].settings)
    assert len(grouped) == calls
    assert np.max(np.abs(plain - quad)) <= SOLVERS["daqp"].tolerance


def test_the_groups_and_the_whole_daqp_solve_agree_with_quadprog() -> None:
    """hdaqp's whole solve (``reduce=False``: DAQP and its polish, no grouping) is within
    its tabled tolerance of quadprog's cascade on the same problems; the grouped step is
    within QUADPROG_TOL (measured: both 1.8e-15)."""
    rng = np.random.default_rng(12)
    tolerance = SOLVERS["hdaqp"].tolerance
    for _ in range(20):
        h = dual_arm(rng)
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        grouped = hdaqp.solve_hdaqp(h, **TABLE)
        whole = hdaqp.solve_hdaqp(h, reduce=False, **TABLE)
        assert np.max(np.abs(grouped - quad)) <= QUADPROG_TOL
        assert np.max(np.abs(whole - quad)) <= tolerance


def test_a_kept_hierarchy_starts_from_the_joints_held_last_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The second solve of the same problem through a kept workspace holds the joints of
    the first without a box QP, and answers the same bit for bit; a one-off hierarchy
    calls the QP each time."""
    calls = []
    box_qp = hdaqp._box_qp

    def counted(*args: Any) -> np.ndarray | None:
        calls.append(1)
        return box_qp(*args)

    monkeypatch.setattr(hdaqp, "_box_qp", counted)
    rng = np.random.default_rng(13)
    space: dict[str, Any] = {}
    h = dual_arm(rng, width=0.02, workspace=space)
    first = hdaqp.solve_hdaqp(h, **TABLE)
    assert len(calls) >= 1 and HELD in space
    before = len(calls)
    again = hdaqp.solve_hdaqp(h, **TABLE)
    assert len(calls) == before
    assert np.array_equal(first, again)
    one_off = dual_arm(np.random.default_rng(13), width=0.02)
    hdaqp.solve_hdaqp(one_off, **TABLE)
    assert len(calls) > before


def _held_as_in(h: Hierarchy, dq: np.ndarray) -> None:
    """Seed ``h``'s workspace as a kept solver's whose last step was ``dq``: the stacked
    block's joints at a bound of ``h``'s box held there."""
    assert h.box is not None and h.workspace is not None
    found = plan(h)
    assert found is not None and found.stacked is not None and not found.segments
    cols = found.stacked.columns
    lb, ub = h.box[0][cols], h.box[1][cols]
    up = [i for i in range(cols.size) if dq[cols[i]] >= ub[i] - 1e-9]
    down = [i for i in range(cols.size) if dq[cols[i]] <= lb[i] + 1e-9 and i not in up]
    h.workspace[HELD] = (found, [separable.Held.of(up, down, cols.size)])


def test_a_held_joint_in_the_span_of_the_free_ones_leaves_the_group_undecided() -> None:
    """Menagerie's aloha (``tests/data/aloha_straight_wrist.npz``, step 23 of
    ``benchmarks/fuzz_stacks.py aloha --seed 51``): the right wrist straight, the forearm
    roll's and the wrist rotate's columns of the right gripper's rows are equal (rank 5 of
    6, smallest singular value 7.7e-18). The kept solver's last step held the forearm roll
    at its upper bound (and three joints of the left arm); on the free joints, of full
    rank, the certificate held and that point was the answer: one of a segment of the
    gripper's optima, not the posture's choice among them (its residual 0.739 against
    0.690; 0.059 rad from quadprog's and pyqpmad's cascades, which agree to 7e-17). The
    held forearm roll's gradient is 0 (its column is the free wrist rotate's), so its
    bound is not the same in every optimum: the certificate now asks the free columns and
    those of the held joints of gradient 0 for full rank, the groups decline, and hdaqp's
    general path answers the cascades' step (measured 2.2e-16 from quadprog's), as does
    the daqp cascade, which takes the same groups."""
    z = np.load(DATA / "aloha_straight_wrist.npz")
    refs = [diffik.solve_hierarchy(_captured(z), s).dq for s in ("quadprog", "pyqpmad")]
    assert np.abs(refs[0] - refs[1]).max() <= 1e-15
    assert np.abs(z["dq"] - refs[0]).max() > 0.05  # the kept solver's answer then
    h = _captured(z, {})
    _held_as_in(h, z["dq"])
    assert separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL) is None
    for solve in (
        lambda h: hdaqp.solve_hdaqp(h, **TABLE),
        lambda h: cascade.solve_cascade(h, "daqp", **SOLVERS["daqp"].settings),
    ):
        h = _captured(z, {})
        _held_as_in(h, z["dq"])
        assert np.abs(solve(h) - refs[0]).max() <= QUADPROG_TOL


def _captured(z: Any, workspace: dict[str, Any] | None = None) -> Hierarchy:
    """The box hierarchy of a captured step (``A{k}``, ``b{k}``, ``lb``, ``ub``)."""
    levels = [(z[f"A{k}"], z[f"b{k}"]) for k in range(int(z["nlevels"]))]
    return box_hierarchy(levels, z["lb"], z["ub"], workspace)


def _segment_reference(h: Hierarchy, pair: tuple[int, int], arm: range) -> np.ndarray:
    """The exact optimum of the right gripper (level 2) and then the posture on ``arm``'s
    joints, where the gripper's columns of joints ``pair = (i, j)`` are equal: the gripper
    depends on ``y_i + y_j`` alone, so its box-constrained least squares on the merged
    column (scipy's BVLS) fixes the sum and the other joints, and the posture, diagonal,
    picks the split on the segment the box leaves (a parabola, clipped). Independent of
    every backend."""
    assert h.box is not None
    lb, ub = h.box
    i, j = pair
    others = [k for k in arm if k not in pair]
    x, r = h.levels[1].A, h.levels[1].b
    merged = np.column_stack([x[:, j], x[:, others]])
    lo = np.concatenate([[lb[i] + lb[j]], lb[others]])
    hi = np.concatenate([[ub[i] + ub[j]], ub[others]])
    fit = scipy.optimize.lsq_linear(merged, r, bounds=(lo, hi), method="bvls", tol=1e-15)
    total = float(fit.x[0])
    w = np.diag(h.levels[2].A)
    t = h.levels[2].b / w  # the posture's target of each joint
    wi, wj = w[i] ** 2, w[j] ** 2
    yi = (wi * t[i] + wj * (total - t[j])) / (wi + wj)
    yi = min(max(yi, lb[i], total - ub[j]), ub[i], total - lb[j])
    y = np.zeros(h.nv)
    y[others] = fit.x[1:]
    y[i], y[j] = yi, total - yi
    return y[list(arm)]


@pytest.mark.parametrize("seed", range(6))
def test_a_kept_group_whose_held_joint_loses_its_own_direction_is_not_certified(
    seed: int,
) -> None:
    """A random dual arm solved twice through a kept workspace; between the solves a joint the
    first held gets the column of a free joint of its arm at the right gripper (a wrist passing
    through straight). The held joints' certificate proves the free columns' rank, which the
    held joint does not change, and its gradient is then 0: the rank of the free columns and
    that one's is now proved as well. The right arm's step is then the exact one
    (:func:`_segment_reference`, to 1e-12: both solve systems of condition at most :data:`COND`;
    measured 7.8e-16), the rest quadprog's cascade's (:data:`QUADPROG_TOL`; not on the right
    arm, where its regularization trades 5e-17 of the gripper for 1e-8 of posture, 1.7e-8 rad on
    seed 5). Before, the certified point was kept on seeds 3 and 4, its posture worse than the
    optimum's."""
    rng = np.random.default_rng(105 + seed)
    h = dual_arm(rng, width=0.08, workspace={})
    first = hdaqp.solve_hdaqp(h, **TABLE)
    assert h.box is not None and h.workspace is not None and HELD in h.workspace
    ub = h.box[1]
    side = ARM + FINGERS
    right = range(side, side + ARM)
    held = [j for j in right if abs(abs(first[j]) - ub[j]) <= 1e-12]
    free = [j for j in right if abs(first[j]) < ub[j] - 1e-6]
    assert held and free  # the box holds the right gripper back, not every joint
    gripper = h.levels[1].A
    gripper[:, held[0]] = gripper[:, free[0]]
    cascade_step = diffik.solve_hierarchy(dataclasses.replace(h, workspace=None), "quadprog").dq
    exact = _segment_reference(h, (held[0], free[0]), right)
    dq = hdaqp.solve_hdaqp(h, **TABLE)
    assert np.abs(dq[list(right)] - exact).max() <= 1e-12
    rest = [k for k in range(h.nv) if k not in right]
    assert np.abs(dq[rest] - cascade_step[rest]).max() <= QUADPROG_TOL


def test_a_kept_plan_is_dropped_when_a_row_reaches_into_another_group() -> None:
    """A kept hierarchy's arrays change in place from step to step (an IKSolver's
    buffers): when a row of the second gripper gains an entry on the first arm's joint,
    the kept plan no longer holds, the groups are found again (one group now: no grouped
    step) and hdaqp's answer is still quadprog's cascade's; when the entry goes back to
    zero, the grouped step again."""
    rng = np.random.default_rng(19)
    space: dict[str, Any] = {}
    h = dual_arm(rng, workspace=space)
    assert separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL) is not None
    h.levels[1].A[0, 0] = 0.3  # in place, as the builder writes its rows
    assert separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL) is None
    ours = hdaqp.solve_hdaqp(h, **TABLE)
    quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
    assert np.max(np.abs(ours - quad)) <= SOLVERS["hdaqp"].tolerance
    h.levels[1].A[0, 0] = 0.0
    dq = separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
    assert dq is not None
    quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
    assert np.max(np.abs(dq - quad)) <= QUADPROG_TOL


def test_a_kept_workspace_keeps_a_bounded_number_of_plans() -> None:
    """Many row patterns through one kept workspace (posture entries zeroed in turn, as a
    zero weight would): at most MAX_PLANS of them are kept, and every grouped step is
    still quadprog's cascade's."""
    rng = np.random.default_rng(20)
    space: dict[str, Any] = {}
    h = dual_arm(rng, workspace=space)
    posture = h.levels[2].A.copy()
    for i, j in [(i, j) for i in range(6) for j in range(8, 12)]:  # 24 patterns
        h.levels[2].A[:] = posture
        h.levels[2].A[i, i] = h.levels[2].A[j, j] = 0.0
        dq = separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert dq is not None
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        assert np.max(np.abs(dq - quad)) <= QUADPROG_TOL
        assert h.plans is not None and len(h.plans) <= MAX_PLANS + 3


def test_a_one_off_hierarchy_keeps_the_plan_of_its_exact_pattern(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A functional call's hierarchy (no workspace; its builder keeps ``plans`` from call
    to call) finds the groups of a row pattern once, and each answer is bit for bit that
    of the same hierarchy finding them again (``plans=None``). Also after a finger's
    posture entry goes to zero in place: the last plan would still fit (entries inside a
    group may come and go), but a one-off hierarchy takes only its exact pattern's, so
    its answer does not depend on the calls before it."""
    found = count_answers(monkeypatch, separable, "_plan")
    grouped = count_answers(monkeypatch, hdaqp, "_separable")
    h = dual_arm(np.random.default_rng(21), width=0.02)
    assert h.workspace is None and h.plans == {}
    again = dataclasses.replace(h, plans=None)  # the same arrays, no plans kept
    first = hdaqp.solve_hdaqp(h, **TABLE)
    assert found == [True] and grouped[-1]
    assert np.array_equal(hdaqp.solve_hdaqp(h, **TABLE), first)
    assert len(found) == 1  # the kept plan
    assert np.array_equal(hdaqp.solve_hdaqp(again, **TABLE), first)
    assert len(found) == 2
    h.levels[2].A[ARM, ARM] = 0.0  # the left arm's first finger: no row on it now
    dq = hdaqp.solve_hdaqp(h, **TABLE)
    assert len(found) == 3 and grouped[-1]  # its own pattern's plan, found
    assert np.array_equal(hdaqp.solve_hdaqp(again, **TABLE), dq)
    quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
    assert np.max(np.abs(dq - quad)) <= QUADPROG_TOL


def test_a_one_off_hierarchy_takes_the_groups_first(monkeypatch: pytest.MonkeyPatch) -> None:
    """No workspace, no last step: hdaqp and the daqp cascade try the groups before the
    reduction, which is never called where they answer (a dual arm held back by a narrow
    box, where it would fail); the answer is quadprog's cascade's. A hierarchy whose row
    reaches every column (the witness its plans keep) declines at once: no plan is looked
    up, the reduction answers."""
    rng = np.random.default_rng(31)
    problems = [dual_arm(rng, width=0.02) for _ in range(10)]
    # the references first: quadprog's cascade goes through the cascade module too
    quads = [diffik.solve_hierarchy(h, "quadprog", fallback=False).dq for h in problems]
    grouped = count_answers(monkeypatch, hdaqp, "_separable")
    reduced = count_answers(monkeypatch, hdaqp, "_solve_reduced")
    cascade_grouped = count_answers(monkeypatch, cascade, "separable_step")
    cascade_reduced = count_answers(monkeypatch, cascade, "_solve_eliminated")
    for h, quad in zip(problems, quads, strict=True):
        assert h.workspace is None
        assert np.max(np.abs(hdaqp.solve_hdaqp(h, **TABLE) - quad)) <= QUADPROG_TOL
        ours = cascade.solve_cascade(h, "daqp", **SOLVERS["daqp"].settings)
        assert np.max(np.abs(ours - quad)) <= QUADPROG_TOL
    assert grouped == [True] * 10 and reduced == []
    assert cascade_grouped == [True] * 10 and cascade_reduced == []
    whole = dual_arm(rng, width=0.5)
    whole.levels[0].A[0] = 0.1  # a gripper row on every joint: one group
    hdaqp.solve_hdaqp(whole, **TABLE)  # found once: the witness is kept in its plans
    assert whole.plans is not None and whole.plans[separable.WHOLE_ROW] == (0, 0)
    looked_up = count_answers(monkeypatch, separable, "plan")
    hdaqp.solve_hdaqp(whole, **TABLE)
    assert grouped[-1] is False and looked_up == [] and reduced[-1] is True


def _wrong_box_qp(kind: str) -> Any:
    """A box QP that holds the wrong joints: every joint at its lower bound (``"low"``),
    or DAQP's answer with the free joint nearest a bound held there too (``"extra"``, as
    DAQP may hold a joint within its tolerance of a bound)."""

    def solve(hess: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        if kind == "low":
            return lo.copy()
        z = _daqp_box_qp(hess, f, lo, hi)
        assert z is not None
        gap = np.minimum(hi - z, z - lo)
        free = gap > 1e-9
        if free.any():
            i = int(np.flatnonzero(free)[np.argmin(gap[free])])
            z[i] = hi[i] if hi[i] - z[i] < z[i] - lo[i] else lo[i]
        return z

    return solve


@pytest.mark.parametrize(("kind", "least"), [("low", 0), ("extra", 10)])
def test_a_wrong_box_qp_answer_is_never_returned(
    monkeypatch: pytest.MonkeyPatch, kind: str, least: int
) -> None:
    """The certificate: with a box QP that holds the wrong joints, hdaqp's step is still
    quadprog's cascade's: the grouped step corrected (the joints let go of: to
    QUADPROG_TOL) or refused, and then the general path's (to hdaqp's tabled tolerance). A
    joint held too many is let go on most problems (``least`` of 40 grouped steps;
    measured: extra 17, low 0)."""
    grouped = count_answers(monkeypatch, hdaqp, "separable_step")
    monkeypatch.setattr(hdaqp, "_box_qp", lambda qp, settings: _wrong_box_qp(kind)(*qp))
    rng = np.random.default_rng(14)
    for _ in range(40):
        h = dual_arm(rng)
        ours = diffik.solve_hierarchy(h, "hdaqp", fallback=False).dq
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        tol = QUADPROG_TOL if grouped[-1] else SOLVERS["hdaqp"].tolerance
        assert np.max(np.abs(ours - quad)) <= tol
    assert sum(grouped) >= least


def test_a_joint_held_within_the_qps_tolerance_but_free_at_the_optimum_is_let_go() -> None:
    """An arm whose optimum holds joint 0 at its upper bound and leaves joint 1 free 1e-10
    below its own (built from the KKT conditions: the residual's gradient zero on the free
    joints, pointing out of the box on joint 0): a box QP that holds joint 1 too (as DAQP
    may, within its ACTIVE_TOL) is corrected, joint 1 let go, and the step is that optimum
    (and BVLS's)."""
    n = ARM
    x = _jacobian(np.random.default_rng(15), n)
    hi = np.full(n, 0.05)
    lo = -hi
    best = np.full(n, 0.01)
    best[0], best[1] = hi[0], hi[1] - 1e-10
    grad = np.zeros(n)
    grad[0] = -0.3  # x^T (x y - r) at the optimum: pulls joint 0 beyond its bound
    r = x @ best - np.linalg.solve(x.T, grad)
    ref = _box_ls(x, r, lo, hi)
    assert np.max(np.abs(ref - best)) <= BOX_TOL  # the optimum is the one built
    nv = 2 * n
    a1 = np.zeros((n, nv))
    a1[:, :n] = x
    a2 = np.zeros((n, nv))
    a2[:, n:] = _jacobian(np.random.default_rng(16), n)
    h = box_hierarchy(
        [(a1, r), (a2, np.zeros(n))], np.concatenate([lo, lo]), np.concatenate([hi, hi])
    )
    held_1 = []

    def holds_joint_1(*qp: np.ndarray) -> np.ndarray | None:
        z = _daqp_box_qp(*qp)
        # the two arms' stacked box QP (left arm's columns first)
        if z is not None and z.size == 2 * n and z[1] > qp[3][1] - 1e-9:
            z[1] = qp[3][1]
            held_1.append(1)
        return z

    dq = separable_step(h, holds_joint_1, hdaqp_polish.POLISH_FEASIBLE_TOL)
    assert held_1  # the QP's answer did hold joint 1
    assert dq is not None
    assert np.max(np.abs(dq[:n] - best)) <= BOX_TOL
    assert dq[0] == hi[0] and dq[1] < hi[1] - 5e-11


def _coupled(h: Hierarchy) -> Hierarchy:
    """The dual arm with one row of level 2 reaching into the left arm."""
    a = h.levels[1].A.copy()
    a[0, 0] = 0.3
    levels = [h.levels[0], Level(a, h.levels[1].b, h.levels[1].C, h.levels[1].d, ())]
    return boxed(levels + h.levels[2:], *h.box)  # type: ignore[misc]


def _short(h: Hierarchy) -> Hierarchy:
    """The dual arm with a 3-row (position) task for the left gripper: the arm keeps
    freedom after it."""
    lv = h.levels[0]
    levels = [Level(lv.A[:3], lv.b[:3], lv.C, lv.d, ()), *h.levels[1:]]
    return boxed(levels, *h.box)  # type: ignore[misc]


def _general(h: Hierarchy) -> Hierarchy:
    """The dual arm with one general hard row (a collision pair between the arms)."""
    row = np.zeros((1, h.nv))
    row[0, 0], row[0, 8] = 1.0, -1.0
    g = np.vstack([h.G, row])
    out = boxed(h.levels, *h.box)  # type: ignore[misc]
    out.G, out.h = g, np.concatenate([h.h, [0.01]])
    out.general = np.array([g.shape[0] - 1])
    return out


def _soft_inequality(h: Hierarchy) -> Hierarchy:
    """The dual arm with a soft inequality row on level 2."""
    lv = h.levels[1]
    c = np.zeros((1, h.nv))
    c[0, 8] = 1.0
    levels = [h.levels[0], Level(lv.A, lv.b, c, np.array([0.0]), ()), h.levels[2]]
    return boxed(levels, *h.box)  # type: ignore[misc]


def _unbounded(h: Hierarchy) -> Hierarchy:
    """The dual arm with one finger unbounded (a free joint)."""
    lb, ub = (v.copy() for v in h.box)  # type: ignore[union-attr]
    lb[6], ub[6] = -1e30, 1e30
    return boxed(h.levels, lb, ub)


@pytest.mark.parametrize("change", [_coupled, _short, _general, _soft_inequality, _unbounded])
def test_what_does_not_fall_apart_goes_the_general_way(change: Any) -> None:
    """Coupled groups, a group its first level leaves free, a general hard row, a soft
    inequality row, an unbounded joint: no grouped step (None), and hdaqp's answer is
    still quadprog's cascade's, to hdaqp's tabled tolerance (its general path: measured
    up to 6.6e-8 on these; the soft inequality row: the next test)."""
    rng = np.random.default_rng(17)
    for _ in range(5):
        h = change(dual_arm(rng))
        assert separable_step(h, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL) is None
        if change is _soft_inequality:
            continue
        ours = diffik.solve_hierarchy(h, "hdaqp", fallback=False).dq
        quad = diffik.solve_hierarchy(h, "quadprog", fallback=False).dq
        assert np.max(np.abs(ours - quad)) <= SOLVERS["hdaqp"].tolerance


def test_a_soft_inequality_row_under_the_box_keeps_its_priority() -> None:
    """The dual arm with a soft inequality row on level 2 (joint 8 <= 0), which the
    grouping leaves to the general path: hdaqp's step is quadprog's, pyqpmad's and daqp's
    cascades' level by level (to 1e-9) or lexicographically better within the hard rows.
    Found by this file: the polish let go only of rows the first level not met gains by;
    here level 1 (the left gripper, held back by its own arm's bounds) is indifferent to
    joint 8, which DAQP held at its bound, and level 2 was left 8.8e-7 above its optimum
    (0.239046370 against the cascades' 0.239045486). Where the cascades are worse (one
    problem, by 6.7e-9 on level 3, all three alike: their formulation, not their solvers;
    not their regularization either, the same from 1e-9 to 1e-13), hdaqp's step is the
    better one within the hard rows."""
    rng = np.random.default_rng(17)
    for _ in range(5):
        h = _soft_inequality(dual_arm(rng))
        dq = diffik.solve_hierarchy(h, "hdaqp", fallback=False).dq
        ours = level_residuals(h, dq)
        for solver in ("quadprog", "pyqpmad", "daqp"):
            ref_dq = diffik.solve_hierarchy(h, solver, fallback=False).dq
            ref = level_residuals(h, ref_dq)
            if np.max(np.abs(np.subtract(ours, ref))) > 1e-9:
                assert lexicographically_better(h, dq, ref_dq, 1e-13, 1e-11), (solver, ours, ref)


def test_a_pinned_joint_is_held_whatever_its_gradient() -> None:
    """A joint pinned by its box (``lb = ub``, as range recovery pins one far outside its
    range), at either end of an arm, above or below zero: held there whatever the sign of
    its gradient, the others their optimum; the step is quadprog's cascade's and keeps the
    grouped path."""
    rng = np.random.default_rng(21)
    for i, value in [(0, 0.02), (3, -0.02), (9, 0.02), (12, -0.02)] * 3:
        h = dual_arm(rng)
        lb, ub = (v.copy() for v in h.box)  # type: ignore[union-attr]
        lb[i] = ub[i] = value
        pinned = boxed(h.levels, lb, ub)
        dq = separable_step(pinned, _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
        assert dq is not None
        assert dq[i] == value
        quad = diffik.solve_hierarchy(pinned, "quadprog", fallback=False).dq
        assert np.max(np.abs(dq - quad)) <= QUADPROG_TOL


def test_a_joint_no_row_touches_keeps_the_minimum_norm() -> None:
    """A joint no level's rows reach is ``0`` clipped to its box (a box that excludes
    ``0``, as range recovery pins one: its nearer bound)."""
    rng = np.random.default_rng(18)
    h = dual_arm(rng)
    levels = [h.levels[0], h.levels[1]]  # no posture: the fingers untouched
    lb, ub = (v.copy() for v in h.box)  # type: ignore[union-attr]
    lb[7], ub[7] = 0.01, 0.02
    dq = separable_step(boxed(levels, lb, ub), _daqp_box_qp, hdaqp_polish.POLISH_FEASIBLE_TOL)
    assert dq is not None
    assert dq[6] == 0.0 and dq[7] == 0.01 and dq[14] == 0.0 and dq[15] == 0.0
