r"""Hierarchies that fall apart into independent joint groups, solved as groups.

A dual arm's grippers act on disjoint joints: the left gripper's rows have entries only in
the left arm's columns, the right's only in the right's, and a posture's rows (one joint
each) in one column each. When **every hard row is a box bound** (no general row couples
two joints) and no level has inequality rows, the columns fall into *groups*: the
connected components of "two columns share a row". Each level's squared residual is then
a sum over the groups and the box a product of the groups' boxes, so the lexicographic
optimum is the groups' optima side by side (each level's set of optima is the product of
the groups' sets; the minimum-norm tie-break is a sum too).

A group is **decided by its first level** when the first level with rows on it has full
column rank there (a 6-dof arm under a 6-d gripper task, one joint under its posture
row): that level's box-constrained least squares

.. math::  \min_{lb \le y \le ub} |X y - r|^2, \qquad X = A_k[\text{rows}, \text{group}]

has one optimum, and the levels after it cannot move it. It is solved exactly: with the joints
held at their bounds where the group's last step held them (none: the plain least squares;
:data:`HELD` keeps them in a kept hierarchy's workspace), the others by least squares on their
columns (:func:`~diffik.hqp.linalg.tall_step` or :func:`~diffik.hqp.linalg.level_step`, its rank
proved or cut as the closed form cuts it), and the answer **certified** by the KKT conditions:
every free joint inside its box, the gradient ``X^T (X y - r)`` on each held joint pointing out
of it. A certified point is the unique optimum, to round-off, with no ``rho_soft`` bias and so
no polish: every optimum has that gradient (it depends on ``X y`` alone), so a held joint whose
gradient is not 0 is at its bound in each, and the optima differ only on the free joints, whose
columns are of full rank. A held joint of gradient 0 (to :data:`KKT_TOL`) has no such proof, and
where the free columns and its own are not of full rank the point is one of many (Menagerie's
aloha with a wrist straight: a kept solver held the forearm roll, whose column is the free wrist
rotate's, and answered a step 0.059 rad from the optimum the posture picks): then no point is
certified. Where the last step's held joints give no certified point, the backend's box QP
(hdaqp: DAQP's simple bounds) picks the bounds that hold, and a held joint whose gradient points
into the box (to :data:`KKT_TOL`; DAQP holds a joint within its tolerance of a bound where the
optimum may be just inside) is let go. A column no row touches keeps the minimum norm, ``0``
clipped to its box; a one-column group (a finger under its posture row) is decided the same way
(its least squares clipped, certified).

The groups decided by their first level, one-column ones included, are **solved
together** (:class:`Stacked`): their blocks side by side in one block-diagonal ``X``, each
group's rows of its own level, so one least squares, one certificate and at most one box
QP a step, not one each per group (the answer is theirs: the problems do not touch).
Its rank is cut at the norm of all the levels' rows together, at least each group's own
cut: a group whose smallest singular value lies between its own cut and that one is left
to the general path, never solved with a rank it does not have. The block's least
squares is solved on its QR where the triangle proves its rank
(:func:`~diffik.hqp.linalg.tall_step`: on aloha every time, 11 against 21 us for the SVD
at 12 columns). On aloha (the grippers at levels 1 and 2, the
fingers under the posture at 3), ``diffik bench --scenario robot-aloha`` (three sweeps of
each, one process each): ``IKSolver`` 1.14 to 1.17 x mink's weighted step arm by arm,
1.05 to 1.10 the arms as one block through the SVD, 1.02 on its QR, 0.97 to 0.99 with
the fingers in the block (they had their own clipped least squares: the same held joints
and box QPs, 253 in 900 steps either way), 0.94 to 0.96 with ``X`` taken in one index of
the levels' rows stacked (:attr:`Stacked.block`, not four calls a group); the daqp
cascade 1.15 to 1.16, 1.05 to 1.08, 1.02 to 1.04, 0.97 to 1.01, 0.96 to 0.98. The gap
to the reference cascades on aloha's closed loops 7.1e-14 -> 2.0e-14
(``tests/test_real_robots.py``), on random dual arms 1.3e-14 of quadprog's cascade, as
before.

A group is **decided by two levels** when its first level has rank one below its columns
(a 7-dof arm under a 6-d gripper task) and a later level has rows on it (the posture):
the first level's optima in the box are then the segment ``y* + t u`` in it (``u`` the
direction the first level leaves; its value depends on ``X y`` alone, so every optimum
has the same ``X y``), ``y*`` one of them found and certified as above (the free joints'
least squares of minimum norm), and the next level, a convex parabola in ``t``, picks
``t`` on the interval the box leaves (:func:`_segment`). One optimum, exact: the step is
the KKT point of the two levels (``tests/solve/test_separable_segments.py``, an
independent check of the conditions; measured within 1.7e-15 of it).

:func:`separable_step` returns None (the backend's general path decides) when the
hierarchy is one group, has general hard rows or inequality rows, an unbounded joint, a
group its first two levels leave freedom (a 7-dof arm under a 3-d position task, a
gripper of rank 5), or a group no certificate is found for. The groups depend only on
where the rows are nonzero; a built hierarchy keeps them per pattern (its ``plans``,
:func:`plan`). Two backends use it, each with its own box QP (DAQP's simple bounds,
:func:`~diffik.solve.backends.cascade_qp.daqp_box`): hdaqp and the daqp cascade, both
through :func:`grouped_first` (when the groups go before the reduction, when after).

Measured on Menagerie's aloha (two 6-dof arms and their fingers, grippers at levels 1 and
2, posture at 3, the velocity limit holding a gripper back on about half of the robot
benchmark's steps): those steps took DAQP's whole hierarchy and its polish, about 420 us on
a captured state here; by groups 120 to 140 us where the held joints are the last step's,
about 100 more where they change (159 of 540 steps of runs 0 to 2). ``IKSolver`` on aloha
against mink's weighted step: 2.04 before, 1.14 after in one process (``diffik bench
--scenario robot-aloha``, median over 5 runs), 1.13 in the checked-in sweep. The gap to the
reference cascades stays 3.9e-13 over the benchmark's runs; on random dual arms the step is
within 1.3e-14 of quadprog's cascade (``tests/solve/test_separable.py``). On random dual
arms of 7-dof arms (``tests/solve/test_separable_segments.py``'s, a kept hierarchy over
120 steps of a slowly moving target, 5 seeds), hdaqp's step where the box holds a gripper
back: 200 us median against 495 before (p99 385 against 870 to 1300); where the grippers
are met and the posture holds joints, the reduction goes first (167 us, against 251 with
the groups first and 182 before). Two
Menagerie iiwa 14 side by side (``python benchmarks/dual_iiwa.py --without-segments``, five
interleaved loops of 120 steps): ``IKSolver`` 1.90 to 1.48 x mink's weighted step, its p99
0.91 to 1.04 ms (the goal switches, where the reduction fails first and the groups need
two box QPs).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ...hqp.box_limits import NO_BOUND
from ...hqp.linalg import QR_MIN_RANK, RCOND, level_step, svd, tall_step
from .elimination import ACTIVE_TOL, equality_prefix, guess, next_guess, remember

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

__all__ = [
    "HELD",
    "KKT_TOL",
    "MAX_PLANS",
    "BoxQP",
    "Held",
    "Plan",
    "Stacked",
    "grouped_first",
    "plan",
    "separable_step",
]

#: ``box_qp(H, f, lb, ub)``: the minimizer of ``1/2 y^T H y + f^T y`` on ``lb <= y <= ub``
#: (``H`` positive definite), or None when the solver does not succeed.
BoxQP = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], "np.ndarray | None"]


#: A held joint's gradient ``X^T (X y - r)`` may point into the box by at most this,
#: relative to ``|X|_F max(1, |r|_inf)`` (a few hundred times round-off of the gradient),
#: else it is let go. At 1e-12 a joint held 1e-10 above its free optimum passed, the step
#: 1.2e-10 off (tests/solve/test_separable.py, a group of condition 50).
KKT_TOL = 1e-14


class Plan(NamedTuple):
    """How a hierarchy falls apart (:func:`plan`).

    Attributes:
        groups: the groups of several columns: ``(columns, k, block)``, ``k`` the level
            that decides the group and ``block`` the ``(rows, columns)`` index arrays of
            its rows there (``numpy.ix_``).
        singles: the one-column groups, by deciding level: ``(columns, k, block)``, one
            block of all their rows of level ``k`` (each row on one of the columns).
        untouched: the columns no row touches.
        outside: per level, its row count and the flat indices of its entries outside
            the groups' blocks (zero while the plan holds).
        segments: the groups whose first level has one row fewer than they have
            columns (a 7-dof arm under its 6-d gripper): ``(columns, k, block, k2,
            block2)``, ``k2`` the next level with rows on them and ``block2`` its block
            (:func:`_segment`).
        stacked: the ``groups`` and ``singles`` side by side, solved as one
            (:class:`Stacked`), or None without either.
    """

    groups: list[tuple[np.ndarray, int, tuple[np.ndarray, ...]]]
    singles: list[tuple[np.ndarray, int, tuple[np.ndarray, ...]]]
    untouched: np.ndarray
    outside: list[tuple[int, np.ndarray]]
    segments: list[tuple[np.ndarray, int, tuple[np.ndarray, ...], int, tuple[np.ndarray, ...]]]
    stacked: Stacked | None


class Stacked(NamedTuple):
    """Every group decided by its first level (one-column groups too), as one
    block-diagonal least squares.

    The groups' columns are disjoint and so are their rows (each group's rows of its own
    deciding level), so ``X = diag(X_1, ..., X_g)`` and ``r = (r_1, ..., r_g)`` give the
    groups' problems side by side: ``|X y - r|^2`` is the sum of theirs, the box is the
    product of theirs, the KKT conditions are joint by joint, and ``X`` has full column
    rank exactly where each ``X_i`` has (its singular values are theirs together). One
    least squares, one certificate and at most one box QP a step in place of one each per
    group; for one group ``X`` is that group's block.

    Attributes:
        columns: the groups' columns, one after the other (``y``'s order).
        rows: their rows (each group's of its deciding level) as indices into all the
            levels' rows one after the other.
        block: ``numpy.ix_(rows, columns)``: ``X`` out of the levels' rows stacked, in one
            index; its entries off the groups' blocks are the zeros the plan holds to
            (:func:`_still`).
    """

    columns: np.ndarray
    rows: np.ndarray
    block: tuple[np.ndarray, ...]

    @classmethod
    def of(
        cls, groups: list[tuple[np.ndarray, int, tuple[np.ndarray, ...]]], starts: list[int]
    ) -> Stacked | None:
        """The stacked block of ``groups`` (None without any), level ``k``'s rows starting
        at ``starts[k]``."""
        if not groups:
            return None
        columns = np.concatenate([g[0] for g in groups])
        rows = np.concatenate([starts[k] + block[0][:, 0] for _, k, block in groups])
        return cls(columns, rows, np.ix_(rows, columns))


def plan(hierarchy: Hierarchy) -> Plan | None:
    """The column groups of ``hierarchy`` (module notes) with the level that decides each
    (two for a segment); None when there is only one group, or a group's first level has
    more than one row fewer than the group has columns, or one fewer and no later level
    has rows on it.

    A built hierarchy's ``plans`` (:class:`~diffik.hqp.problem.Hierarchy`) keeps them per
    row pattern (at most :data:`MAX_PLANS`) with a shortcut: a row that reaches every
    column where one made the last answer None (an arm's orientation row, a CoM row),
    tested by the caller first (:func:`_witnessed`, :func:`separable_step`'s first test;
    here it would be the same answer found the long way). A
    kept hierarchy (an ``IKSolver``'s) has one more: the last plan found, which holds
    while its entries outside the groups' blocks stay zero (:func:`_still`). While either
    holds nothing else is read: a count per row or level, not the pattern's key (on arm7
    the key at every held step cost 15 % of hdaqp's step; on aloha 15.6 against 4.5 us).
    A one-off hierarchy (a functional call) takes the plan of its exact pattern only, so
    its answer does not depend on the calls before it; the plan is the same as found
    again (aloha's functional ``solve_ik``: the key about 15 us, finding the plan 70 to
    90)."""
    levels = hierarchy.levels
    kept = hierarchy.plans
    if kept is not None:
        last = kept.get(LAST) if hierarchy.workspace is not None else None
        if last is not None and _still(last, levels):
            return last
    patterns = [lv.A != 0.0 for lv in levels]
    whole = _whole_row(patterns)  # one group at once, without the closure
    if kept is None:
        return None if whole is not None else _plan(patterns, hierarchy.nv)
    kept[WHOLE_ROW] = whole
    kept[LAST] = None
    if whole is not None:
        return None
    key = (tuple(p.shape[0] for p in patterns), b"".join(p.tobytes() for p in patterns))
    if key not in kept:
        if len(kept) > MAX_PLANS + 2:  # the patterns and the two shortcuts
            kept.clear()
        kept[key] = _plan(patterns, hierarchy.nv)
    found: Plan | None = kept[key]
    kept[LAST] = found
    return found


def _witnessed(hierarchy: Hierarchy) -> bool:
    """Whether the row its ``plans`` keep as reaching every column (where the last pattern
    looked at was one group) still does: then this hierarchy is one group too (one count)."""
    kept = hierarchy.plans
    witness = kept.get(WHOLE_ROW) if kept is not None else None
    if witness is None:
        return False
    k, i = witness
    levels = hierarchy.levels
    return (
        k < len(levels)
        and i < levels[k].A.shape[0]
        and np.count_nonzero(levels[k].A[i]) == hierarchy.nv
    )


def _still(found: Plan, levels: list[Level]) -> bool:
    """Whether ``found`` still holds for ``levels``: the same row counts, and every entry
    outside its groups' blocks still zero (entries inside may come and go). A few counts,
    not the pattern's key (aloha: 4 against 12 us)."""
    if len(levels) != len(found.outside):
        return False
    for lv, (rows, outside) in zip(levels, found.outside, strict=True):
        if lv.A.shape[0] != rows or np.count_nonzero(lv.A.take(outside)):
            return False
    return True


#: The keys (in a hierarchy's ``plans``) of the row that reached every column and of the
#: last plan found.
WHOLE_ROW, LAST = "whole_row", "last"
#: Most row patterns whose plans a hierarchy keeps (then they are dropped and found again).
MAX_PLANS = 16


def _whole_row(patterns: list[np.ndarray]) -> tuple[int, int] | None:
    """``(level, row)`` of a row with no zero entry, or None."""
    for k, pattern in enumerate(patterns):
        if pattern.size:
            full = np.flatnonzero(np.logical_and.reduce(pattern, axis=1))
            if full.size:
                return k, int(full[0])
    return None


def _plan(patterns: list[np.ndarray], nv: int) -> Plan | None:
    stacked = np.concatenate(patterns) if patterns else np.zeros((0, nv), dtype=bool)
    # Which columns reach which (sharing a row, then the closure by squaring), each
    # group labelled by its smallest column.
    weights = stacked.astype(np.float64)
    reach = (weights.T @ weights + np.eye(nv)) > 0.0
    while True:
        wider = (reach.astype(np.float64) @ reach) > 0.0
        if np.array_equal(wider, reach):
            break
        reach = wider
    labels = reach.argmax(1)
    label_list = labels.tolist()
    roots = sorted(set(label_list))
    if len(roots) < 2:
        return None
    rows_label = np.where(stacked, labels, nv).min(1, initial=nv).tolist()
    # group root -> its first two levels with rows on it, each with those rows
    first: dict[int, list[tuple[int, list[int]]]] = {}
    start = 0
    for k, pattern in enumerate(patterns):
        for i in range(pattern.shape[0]):
            root = rows_label[start + i]
            if root < nv:
                entry = first.setdefault(root, [])
                if not entry or (entry[-1][0] != k and len(entry) < 2):
                    entry.append((k, []))
                if entry[-1][0] == k:
                    entry[-1][1].append(i)
        start += pattern.shape[0]
    groups: list[tuple[np.ndarray, int, tuple[np.ndarray, ...]]] = []
    segments: list[tuple[np.ndarray, int, tuple[np.ndarray, ...], int, tuple[np.ndarray, ...]]]
    segments = []
    singles: dict[int, tuple[list[int], list[int]]] = {}
    untouched: list[int] = []
    for root in roots:
        cols = [j for j, label in enumerate(label_list) if label == root]
        if root not in first:
            untouched.extend(cols)
            continue
        k, rows = first[root][0]
        if len(rows) < len(cols):
            if len(rows) + 1 < len(cols) or len(first[root]) < 2:
                return None  # the first two levels leave this group freedom
            at = np.array(cols, dtype=np.intp)
            k2, rows2 = first[root][1]
            segments.append(
                (
                    at,
                    k,
                    np.ix_(np.array(rows, dtype=np.intp), at),
                    k2,
                    np.ix_(np.array(rows2, dtype=np.intp), at),
                )
            )
            continue
        if len(cols) == 1:
            got = singles.setdefault(k, ([], []))
            got[0].append(root)
            got[1].extend(rows)
        else:
            at = np.array(cols, dtype=np.intp)
            groups.append((at, k, np.ix_(np.array(rows, dtype=np.intp), at)))
    single_blocks: list[tuple[np.ndarray, int, tuple[np.ndarray, ...]]] = []
    for k, (cols_k, rows_k) in sorted(singles.items()):
        c = np.array(cols_k, dtype=np.intp)
        single_blocks.append((c, k, np.ix_(np.array(rows_k, dtype=np.intp), c)))
    # An entry may be nonzero only where its row's group is its column's.
    row_labels = np.array(rows_label)
    outside = []
    start = 0
    for pattern in patterns:
        m = pattern.shape[0]
        inside = row_labels[start : start + m, None] == labels[None, :]
        outside.append((m, np.flatnonzero(~inside)))
        start += m
    untouched_at = np.array(untouched, dtype=np.intp)
    first_rows = np.cumsum([0] + [p.shape[0] for p in patterns]).tolist()
    together = Stacked.of(groups + single_blocks, first_rows)
    return Plan(groups, single_blocks, untouched_at, outside, segments, together)


def separable_step(hierarchy: Hierarchy, box_qp: BoxQP, tol: float) -> np.ndarray | None:
    """The lexicographic optimum of a hierarchy that falls apart into groups each decided
    by its first level, or by its first two (a segment; module notes), or None (the
    caller's general path).

    Args:
        hierarchy: the problem; only its box may bound it (no general hard row) and its
            levels have equality rows only.
        box_qp: the backend's solver of a group's box-constrained least squares where
            the unconstrained one leaves the box (it only picks the bounds that hold).
        tol: how far [rad] a free joint may be outside its box (the backend's own
            feasibility tolerance).
    """
    if _witnessed(hierarchy):  # one group (an arm's orientation row): before any other test
        return None
    box, general = hierarchy.box, hierarchy.general
    if box is None or general is None or general.size:
        return None
    lb, ub = box
    if not (float(np.maximum.reduce(ub)) < NO_BOUND and float(np.minimum.reduce(lb)) > -NO_BOUND):
        # An unbounded dof (a free base: never apart from the rest, and its pattern's key
        # is what would cost; on unitree_g1 that key made hdaqp's step 10 % slower).
        return None
    levels = hierarchy.levels
    if not levels or any(lv.C.shape[0] for lv in levels):
        return None
    found = plan(hierarchy)
    if found is None:
        return None
    dq = np.empty(hierarchy.nv)
    # |A_k|_F of each level read, once: the posture's is read by every segment and by the
    # fingers (three times a step on a 7-dof dual arm).
    norms: dict[int, float] = {}

    def norm(k: int) -> float:
        got = norms.get(k)
        if got is None:
            got = norms[k] = _norm(levels[k])
        return got

    cols = found.untouched
    if cols.size:  # no row: the minimum norm
        dq[cols] = np.minimum(np.maximum(0.0, lb[cols]), ub[cols])
    space = hierarchy.workspace
    kept = space.get(HELD) if space is not None else None
    stacked = found.stacked
    if kept is None or kept[0] is not found:  # the joints held at the last step, by group
        sizes = [] if stacked is None else [stacked.columns.size]
        sizes += [g[0].size for g in found.segments]
        kept = (found, [Held.of([], [], n) for n in sizes])
        if space is not None:
            space[HELD] = kept
    starts = kept[1]
    if stacked is not None:
        # One index into the levels' rows stacked, not one per group (four calls each).
        a_all = np.concatenate([lv.A for lv in levels])
        x = a_all[stacked.block]
        r = np.concatenate([lv.b for lv in levels])[stacked.rows]
        # |A|_F of every level together: a cut at least each group's own (module notes)
        top = math.sqrt(float(np.vdot(a_all, a_all)))
        cols = stacked.columns
        got = _decided(x, r, lb[cols], ub[cols], top, box_qp, tol, starts[0])
        if got is None:
            return None
        dq[cols] = got[0]
        starts[0] = got[1]
    for j, (cols, k, block, k2, block2) in enumerate(found.segments, stacked is not None):
        lv, lv2 = levels[k], levels[k2]
        got = _segment(
            (lv.A[block], lv.b[block[0][:, 0]], norm(k)),
            (lv2.A[block2], lv2.b[block2[0][:, 0]], norm(k2)),
            lb[cols],
            ub[cols],
            box_qp,
            tol,
            starts[j],
        )
        if got is None:
            return None
        dq[cols] = got[0]
        starts[j] = got[1]
    return dq


def grouped_first(
    hierarchy: Hierarchy,
    key: str,
    grouped: Callable[[], np.ndarray | None],
    reduced: Callable[[], np.ndarray | None],
) -> np.ndarray | None:
    """The step of a backend's two fast ways, or None (then its whole solve): ``grouped``
    (its :func:`separable_step`) and ``reduced`` (its
    :func:`~.elimination.solve_eliminated`, which remembers its own guess under ``key``).

    The groups go first where a limit held a level above the last at the last step (the
    guess under ``key`` is below ``p - 1``: a dual arm's gripper held back), where the
    reduction would fail; where none did the reduction goes first (the closed form's step,
    or the last level's QP on the optima above it: cheaper than the groups' certificates),
    and the groups follow where it fails. After a grouped step the levels met at it are
    remembered under ``key`` (:func:`~.elimination.next_guess`).

    A one-off hierarchy (no ``workspace``: a functional call) has no last step; the groups
    go first. Where a row reaches every column they decline in one count
    (:func:`_witnessed`); where they apply, the reduction fails on every step a limit
    holds a gripper back. The order depends on the problem alone, not on the calls
    before it. Measured on aloha's functional ``solve_ik`` (``diffik bench --scenario
    robot-aloha robot-kuka_iiwa_14``, two sweeps of each state in turn): 2.07 -> 1.49 to
    1.53 x mink's weighted step (the reduction went first and failed on every held step,
    and the groups then started with no joint held); the iiwa's, whose groups decline at
    the witness, 0.78 to 0.80 before and after (four sweeps each)."""
    held = (
        hierarchy.workspace is None
        or guess(hierarchy, equality_prefix(hierarchy), key) < len(hierarchy.levels) - 1
    )
    dq = grouped() if held else None
    if dq is None:
        dq = reduced()
        if dq is not None or held:
            return dq
        dq = grouped()
    if dq is not None and hierarchy.workspace is not None:
        remember(hierarchy, next_guess(hierarchy, dq, 0), key)
    return dq


class Held(NamedTuple):
    """The joints of a group held at their upper and lower bounds and the free ones
    (indices in the group), as lists and as index arrays (built once per set: a kept
    hierarchy starts the next step from it)."""

    up: list[int]
    down: list[int]
    free: list[int]
    up_at: np.ndarray
    down_at: np.ndarray
    held_at: np.ndarray
    free_at: np.ndarray

    @classmethod
    def of(cls, up: list[int], down: list[int], n: int) -> Held:
        """The set with ``up`` and ``down`` held in a group of ``n`` joints."""
        free = [i for i in range(n) if i not in up and i not in down]
        at = [np.array(v, dtype=np.intp) for v in (up, down, up + down, free)]
        return cls(up, down, free, *at)


#: The workspace key of the joints each group held at the last step (:class:`Held`, with
#: the plan they belong to): the next step starts from them.
HELD = "separable_held"


def _norm(lv: Level) -> float:
    """``|A|_F`` of a level: the scale of its rank cut."""
    return math.sqrt(float(np.vdot(lv.A, lv.A)))


def _decided(
    x: np.ndarray,
    r: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    norm_a: float,
    box_qp: BoxQP,
    tol: float,
    start: Held,
    guess: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None,
    plain: np.ndarray | None = None,
) -> tuple[np.ndarray, Held] | None:
    """``argmin |x y - r|`` on ``lo <= y <= hi`` for ``x`` of full column rank (cut as the
    closed form cuts the level of norm ``norm_a``), certified, and the joints it holds;
    None where ``x`` is not of full column rank, the box QP fails, or no answer is
    certified.

    First the joints held at the last step (``start``; none: the plain least squares),
    certified (:func:`_certified`); where that fails the box QP picks the bounds that hold,
    and a held joint whose gradient points into the box (DAQP holds a joint within its
    tolerance of a bound, where the optimum may be just inside) is let go, up to
    :data:`RELEASE_ROUNDS` times.

    ``guess``: for an ``x`` of rank one below its columns (:func:`_segment`), the box QP
    whose bounds are taken (``(H, f)``, positive definite), and the least squares of the
    free joints is the minimum-norm one: the point found is one of the optima; ``plain``
    its minimum-norm least squares of all joints, from the caller's SVD of ``x``."""
    full = guess is None
    los, his = lo.tolist(), hi.tolist()
    scale = _kkt_scale(x, r) if start.held_at.size else 0.0  # read only with joints held
    got = _certified(x, r, lo, hi, los, his, start, norm_a, scale, tol, full, plain)
    if isinstance(got, np.ndarray):
        return got, start
    if not start.held_at.size:
        scale = _kkt_scale(x, r)
    hess, f = guess() if guess is not None else (x.T @ x, -(r @ x))
    z = box_qp(hess, f, lo, hi)
    if z is None:
        return None
    up, down = [], []
    for i, v in enumerate(z.tolist()):
        if v >= his[i] - ACTIVE_TOL:
            up.append(i)
        elif v <= los[i] + ACTIVE_TOL:
            down.append(i)
    n = x.shape[1]
    for _ in range(RELEASE_ROUNDS):
        sets = Held.of(up, down, n)
        got = _certified(x, r, lo, hi, los, his, sets, norm_a, scale, tol, full, plain)
        if isinstance(got, np.ndarray):
            return got, sets
        if got is None:
            return None
        up = [i for i in up if i not in got]
        down = [i for i in down if i not in got]
    return None


def _segment(
    first: tuple[np.ndarray, np.ndarray, float],
    second: tuple[np.ndarray, np.ndarray, float],
    lo: np.ndarray,
    hi: np.ndarray,
    box_qp: BoxQP,
    tol: float,
    start: Held,
) -> tuple[np.ndarray, Held] | None:
    """The lexicographic optimum of a group whose first level ``first = (x1, r1, |A|_F)``
    has rank one below its ``n`` columns (a 7-dof arm under its 6-d gripper), decided by
    the next level ``second = (x2, r2, |A|_F)`` along the direction the first leaves, and
    the joints held for the next step; None where the ranks are not so (cut as the closed
    form cuts them) or no point is certified.

    The first level's optima in the box are ``S1 = {y in box: x1 y = x1 y*}`` for any one
    of them ``y*`` (its value depends on ``x1 y`` alone, strictly convex there), and with
    ``x1`` of rank ``n - 1`` that is the segment ``y* + t u`` in the box, ``u`` the unit
    vector of ``x1``'s null space (the last right singular vector). ``y*`` is found and
    certified as :func:`_decided` finds a group's optimum (the joints held at the last
    step first; else the box QP of the first level and ``(u^T y)^2``, weighted by
    :data:`SEGMENT_WEIGHT`, picks the bounds; the free joints' least squares of minimum
    norm), then the second level, a convex parabola in ``t`` (``|x2 u|`` above its cut),
    picks ``t`` on the interval the box leaves: one optimum, which the levels after cannot
    move."""
    x1, r1, norm1 = first
    x2, r2, norm2 = second
    n = x1.shape[1]
    u1, s, vt = svd(x1)
    sv = s.tolist()
    if len(sv) != n - 1 or not sv[-1] > RCOND * max(sv[0], norm1):
        return None  # not rank n - 1 (more rows than n - 1 go to _decided)
    u = vt[n - 1]
    # An entry of round-off size is a joint the direction does not move (an iiwa's elbow
    # at its home pose: 1.4e-17): zeroed, it neither bounds t nor moves.
    u = np.where(np.abs(u) > SEGMENT_ROUND, u, 0.0)
    col = x2 @ u
    curv = float(col @ col)
    top = math.sqrt(curv)
    if not top > RCOND * max(top, norm2):
        return None  # the second level does not decide t either

    def guess() -> tuple[np.ndarray, np.ndarray]:
        # The first level plus (u^T y)^2 weighted by SEGMENT_WEIGHT s_min^2: definite,
        # of condition SEGMENT_WEIGHT^-1 cond(x1)^2; its optimum is the point of S1
        # nearest x1's row space when the box lets it be (a guess: certified after).
        return x1.T @ x1 + (SEGMENT_WEIGHT * sv[-1] ** 2) * np.outer(u, u), -(r1 @ x1)

    # The minimum-norm least squares of all joints from this SVD, as level_step's SVD path
    # computes it (the same numbers): where no joint is held it is not factored again.
    plain = None
    if not start.held_at.size:
        plain = r1 @ u1
        plain /= s
        plain = plain @ vt[: n - 1]
    got = _decided(x1, r1, lo, hi, norm1, box_qp, tol, start, guess, plain)
    if got is None:
        return None
    y = got[0]
    # t such that lo <= y + t u <= hi (the slack of a joint y* holds is 0: it may not
    # move out); then the second level's parabola clipped to it.
    t_lo, t_hi = -math.inf, math.inf
    los, his = lo.tolist(), hi.tolist()
    for v, d, lo_i, hi_i in zip(y.tolist(), u.tolist(), los, his, strict=True):
        if d > 0.0:
            t_hi = min(t_hi, max(hi_i - v, 0.0) / d)
            t_lo = max(t_lo, -max(v - lo_i, 0.0) / d)
        elif d < 0.0:
            t_hi = min(t_hi, max(v - lo_i, 0.0) / -d)
            t_lo = max(t_lo, -max(hi_i - v, 0.0) / -d)
    t = -float(col @ (x2 @ y - r2)) / curv
    t = min(max(t, t_lo), t_hi)
    if t:
        y = y + t * u
    ys = y.tolist()
    up = [i for i in range(n) if ys[i] >= his[i] - ACTIVE_TOL]
    down = [i for i in range(n) if ys[i] <= los[i] + ACTIVE_TOL and i not in up]
    return y, (got[1] if (up, down) == (got[1].up, got[1].down) else Held.of(up, down, n))


#: Entries of :func:`_segment`'s unit direction at most this are round-off (the null
#: vector is good to about ``eps cond(x1)``, 1e-13 at condition 1000): zeroed, the step
#: moves by at most this times ``|t|`` less on such a joint.
SEGMENT_ROUND = 1e-12
#: The weight of ``(u^T y)^2`` in the box QP that picks :func:`_segment`'s bounds,
#: relative to the first level's smallest singular value squared: small, so that the
#: QP's answer is near the first level's optima (it only picks the bounds: the point is
#: certified, never returned), large enough for a well-conditioned Hessian.
SEGMENT_WEIGHT = 1e-3


def _kkt_scale(x: np.ndarray, r: np.ndarray) -> float:
    """The certificate's tolerance on a held joint's gradient: :data:`KKT_TOL` times
    ``|x|_F max(1, |r|_inf)``."""
    return KKT_TOL * math.sqrt(float(np.vdot(x, x))) * max(1.0, float(np.abs(r).max()))


#: How many times :func:`_decided` lets go of held joints before it gives up (the
#: backend's general path then decides).
RELEASE_ROUNDS = 3


def _certified(
    x: np.ndarray,
    r: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    los: list[float],
    his: list[float],
    sets: Held,
    norm_a: float,
    scale: float,
    tol: float,
    full: bool = True,
    plain: np.ndarray | None = None,
) -> np.ndarray | list[int] | None:
    """The optimum with the joints ``sets.up`` at their upper bounds and ``sets.down`` at
    their lower ones, the others solved by least squares on their columns: returned when
    it is certified (every free joint within ``tol`` of its box, the gradient ``x^T (x y -
    r)`` on each held joint pointing out of the box to ``scale``); else the held joints
    whose gradient points into it (to let go), or None (a free joint outside its box, or a
    least squares without full column rank; ``full=False``: its minimum-norm solution,
    any rank; ``full``: a held joint of gradient 0 whose column and the free ones are
    not of full rank, :func:`_full_rank`, so that the optimum is not unique). ``plain``:
    the least squares of all joints, where the caller has it."""
    if not sets.held_at.size:
        y = _least_squares(x, r, norm_a, full) if plain is None else plain
        return y if y is not None and _inside(y.tolist(), los, his, tol) else None
    y = np.empty(x.shape[1])
    y[sets.up_at] = hi[sets.up_at]
    y[sets.down_at] = lo[sets.down_at]
    free = sets.free
    if free:
        held_at = sets.held_at
        y_free = _least_squares(x[:, sets.free_at], r - x[:, held_at] @ y[held_at], norm_a, full)
        if y_free is None or not _inside(
            y_free.tolist(), [los[i] for i in free], [his[i] for i in free], tol
        ):
            return None
        y[sets.free_at] = y_free
    grad = ((x @ y - r) @ x).tolist()
    # At an upper bound the gradient must not be positive (lowering the joint would gain),
    # at a lower bound not negative; a pinned joint (lb = ub) may have either.
    wrong = [i for i in sets.up if grad[i] > scale and his[i] - los[i] > 2.0 * ACTIVE_TOL]
    wrong += [i for i in sets.down if grad[i] < -scale and his[i] - los[i] > 2.0 * ACTIVE_TOL]
    if wrong:
        return wrong
    if full:
        # Every optimum has this gradient (it depends on x y alone), so a held joint of a
        # gradient not 0 is at this bound in each one: the optima differ only on the free
        # joints and the held ones of gradient 0, and are one where those columns have full
        # rank (the free ones' is proved). A held joint of gradient 0 has no such proof:
        # aloha's forearm roll held beside the wrist rotate, the wrist straight (equal
        # columns), y one of a segment of optima that the levels below decide.
        idle = [
            i
            for i in [*sets.up, *sets.down]
            if abs(grad[i]) <= scale and his[i] - los[i] > 2.0 * ACTIVE_TOL
        ]
        if idle and not _full_rank(x[:, [*free, *idle]], norm_a):
            return None
    return y


def _full_rank(x: np.ndarray, norm_a: float) -> bool:
    """Whether ``x`` has full column rank as :func:`_least_squares` decides it (its QR's
    proof, else the closed form's cut)."""
    return _least_squares(x, np.zeros(x.shape[0]), norm_a) is not None


def _inside(y: list[float], lo: list[float], hi: list[float], tol: float) -> bool:
    """Whether every ``y_i`` is within ``tol`` of ``[lo_i, hi_i]``."""
    return all(lo_i - tol <= v <= hi_i + tol for v, lo_i, hi_i in zip(y, lo, hi, strict=True))


def _least_squares(
    x: np.ndarray, r: np.ndarray, norm_a: float, full: bool = True
) -> np.ndarray | None:
    """The least-squares solution of ``x y = r`` when ``x`` has full column rank above
    the closed form's cut, else None (``full=False``: the minimum-norm one, rank cut as the
    closed form's; None without rank). A tall ``x`` proved of full column rank by its QR
    (:func:`~diffik.hqp.linalg.tall_step`) is solved on it; the others as the closed form
    solves a level (:func:`~diffik.hqp.linalg.level_step`; below
    :data:`~diffik.hqp.linalg.QR_MIN_RANK` columns straight through the SVD: an arm's
    gripper rows are of condition 100 to 1000, where the normal equations' proof fails)."""
    if full:  # a tall block proved of full column rank: its QR (most certificates)
        y = tall_step(x, r, norm_a)
        if y is not None:
            return y
    y, null, _ = level_step(x, r, norm_a, qr=x.shape[1] >= QR_MIN_RANK)
    if y is None or null is None or (full and null.shape[1]):
        return None
    return y
