r"""hdaqp's exactness: DAQP's answer made the exact lexicographic optimum of its working set.

DAQP meets a soft level only up to a bias of about ``rho_soft`` times the gradients of
what comes after it (:mod:`diffik.solve.backends.hdaqp`, its notes on exactness). This
module removes it, and decides between candidates:

- :func:`polish`: from DAQP's answer, the hard rows active there held as equalities,
  each level solved in turn by the closed form's recursion on the null space of what is
  before it, with primal active-set steps where a row blocks;
- :func:`_release`: the test of the held rows' multipliers at the polished point, level
  by level: the row to let go where a level not met gains by it, or the proof that the
  point is the lexicographic optimum (:func:`_signed`, :func:`_multipliers`,
  :func:`_maximin` where the multipliers are not unique);
- :func:`compare`: the lexicographic comparison of an exact candidate with an incumbent,
  residual norms within their round-off (:func:`tie`) counted as equal, a gain bought by a
  hard-row excess (:func:`hard_excess`) counted as none.

The backends decide when to polish (:mod:`.hdaqp` every DAQP answer it refines, the daqp
cascade one that leaves a level nearly met, :func:`~.cascade._debiased`); nothing here
calls DAQP.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg.lapack as lapack

from ...hqp.problem import Hierarchy, Level
from .closed_form import blocks_optimum
from .elimination import ACTIVE_TOL

# ACTIVE_TOL (elimination.py, 1e-9 [rad, or the row's units]): within it a hard row or a
# level's inequality row counts as active at DAQP's answer (DAQP holds its working set
# to primal_tol); relative above 1 in the polish.

#: Most primal active-set steps of :func:`polish` (each adds the hard row that blocked).
POLISH_ROUNDS = 64

#: Hard-row slack [rad] a DAQP or polished step may use before it is solved again or
#: rejected. 1e-11, not 1e-9: at dt = 1 ms a slack of 1e-9 rad is 1e-6 rad/s over a
#: velocity limit (measured 6.3e-7 rad/s on the seed's planar3 run at 1e-9, 4.5e-8 at
#: 1e-10, 2.2e-15 at 1e-11, with the same median step time).
POLISH_FEASIBLE_TOL = 1e-11


#: Level residual norms of two steps closer than this, relative to the scale of their
#: round-off (``|A_k| |dq| + |b_k|``, :func:`tie`), count as equal in the lexicographic
#: comparison (:func:`compare`); so does a gap up to ``|A_k|`` times the better step's
#: excess over a hard row (what that excess may buy). 1e-9, then 1e-11 relative above 1
#: were too loose: on unitree_h1 without limits DAQP kept level 1 1.7e-10 above the
#: optimum (a level of smallest singular value 2e-4) for a better level 2, its answer tied
#: and was kept, 4.6e-7 from the closed form's (5.4e-8 at 1e-11); on kuka_iiwa_14
#: (``tests/data/iiwa_tie.npz``, a warm DAQP answer) 1e-11 let level 1, held back by the
#: limits at 3.8e-3, stay 8.3e-12 above its optimum for 2.6e-11 of posture, where the
#: polish (and every cascade) reaches the optimum.
POLISH_TIE = 1e-12

#: :func:`compare`'s exact candidate (a polish, a solve on the optima above) better than
#: the incumbent by more than this, relative to the scale of :data:`POLISH_TIE`, is better:
#: the residual norms carry about ``n eps`` of round-off (4.8e-15 on 43 dofs). The
#: incumbent (DAQP's answer, biased by its ``rho_soft``) must be better by the tie. On
#: Menagerie's aloha (``tests/data/aloha_tie_trade.npz``) the candidate was better at the
#: second gripper by 1.3e-13 of the scale, which the tie (1e-12) called equal.
CANDIDATE_GAIN = 1e-14

#: A step over a hard row by more than this [rad, or the row's units] is outside the limits
#: by more than round-off: its gains against a step within them are no gains
#: (:func:`compare`). A polished step holds its active rows as equalities, to round-off:
#: up to 1.8e-14 on the random general rows of ``tests/solve/test_hdaqp_polish.py`` (norms
#: about 3), 1e-16 on the robots' box. On Menagerie's aloha
#: (``tests/data/aloha_excess_trade.npz``) DAQP's answer, 6.3e-12 over a velocity limit,
#: was better than the polish's point by 2.9e-13 at the second gripper and 6.5e-11 of
#: posture. ``|A_k|`` times the excess (the allowance before) tied the first (1.6e-11) and
#: not the second (2.5e-11): it was kept, 3.8e-10 from quadprog's and pyqpmad's cascades,
#: which the polish's point meets to 4e-16.
EXCESS_ROUND = 1e-13


def compare(
    hierarchy: Hierarchy, new: np.ndarray, old: np.ndarray, known: list[float] | tuple = ()
) -> int:
    """-1 when ``new`` (the exact candidate: a polish, a solve on the optima above) is
    lexicographically better than ``old``, 1 when worse, 0 when they tie: level by level,
    the first where ``new`` is better by more than round-off (:data:`CANDIDATE_GAIN` of the
    level's scale, :func:`tie`) or worse by more than the tie (:data:`POLISH_TIE` of it)
    decides. A gain of the step over a hard row by more than :data:`EXCESS_ROUND` is no
    gain against one within them, nor, both over, within ``|A_k|`` times its excess.
    ``known``: the squared residuals of ``old``'s first levels when already computed
    (:func:`level_value`).

    Why the two sides differ: ``new`` is exact up to its own round-off, so ``old``
    (DAQP's answer, biased by its ``rho_soft``) must beat it by more than that noise, the
    tie; ``new`` better than the precision of the residuals is better. On Menagerie's
    aloha (``tests/data/aloha_tie_trade.npz``) DAQP's answer left the second gripper
    2.0e-14 above its optimum (5.1e-3) for 4.6e-10 less posture: within a symmetric tie
    (1.6e-13 there) it was kept, 3.0e-9 from quadprog's and pyqpmad's cascades (which agree
    to 4e-16); the polish's point is theirs to 1.3e-14.
    """
    size = math.sqrt(max(float(new @ new), float(old @ old)))
    excess: dict[bool, float] = {}
    for k, lv in enumerate(hierarchy.levels):
        before = math.sqrt(known[k] if k < len(known) else level_value(lv, old))
        after = math.sqrt(level_value(lv, new))
        gap = after - before
        eps, norm_a = tie(lv, size)
        if -eps * _GAIN_OF_TIE <= gap <= eps:
            continue
        gain = gap < 0.0  # new is the better one at this level
        over = _excess(hierarchy, excess, gain, new if gain else old)
        if over > EXCESS_ROUND:  # the better one is over a hard row: what that buys is no gain
            other = _excess(hierarchy, excess, not gain, old if gain else new)
            if other <= EXCESS_ROUND or abs(gap) <= eps + norm_a * over:
                continue
        return -1 if gain else 1
    return 0


def _excess(hierarchy: Hierarchy, known: dict[bool, float], key: bool, dq: np.ndarray) -> float:
    """``dq``'s largest hard-row excess (:func:`hard_excess`), kept in ``known`` under ``key``."""
    if key not in known:
        known[key] = hard_excess(hierarchy, dq)
    return known[key]


def tie(lv: Level, size: float) -> tuple[float, float]:
    """``(eps, |A_k|)``: residual norms of level ``lv`` within ``eps`` of each other count
    as equal, :data:`POLISH_TIE` times the scale of their round-off, ``|A_k|_F size +
    |b_k|`` (``size`` the larger step norm; ``A_k`` and ``b_k`` with the inequality rows)."""
    norm_a = math.sqrt(float(np.vdot(lv.A, lv.A)) + float(np.vdot(lv.C, lv.C)))
    norm_b = math.sqrt(float(lv.b @ lv.b) + float(lv.d @ lv.d))
    return POLISH_TIE * (norm_a * size + norm_b), norm_a


#: :func:`compare`'s least gain of a level (:data:`CANDIDATE_GAIN` of its round-off scale)
#: relative to its tie (:data:`POLISH_TIE` of it).
_GAIN_OF_TIE = CANDIDATE_GAIN / POLISH_TIE


def met_to_round_off(lv: Level, dq: np.ndarray) -> bool:
    """Whether level ``lv``'s residual norm at ``dq`` is within :func:`compare`'s least
    gain (its round-off), so that no answer can be told better on it."""
    eps, _ = tie(lv, math.sqrt(float(dq @ dq)))
    return level_value(lv, dq) <= (eps * _GAIN_OF_TIE) ** 2


def hard_excess(hierarchy: Hierarchy, dq: np.ndarray) -> float:
    """The largest ``G dq - h`` of the hard rows [rad] (``-inf`` without hard rows); with
    a box, its unit rows read off the bounds (the same numbers, without the product).
    (Array methods, not ``np.max``: numpy's function wrapper costs more than the two
    reductions, 10.7 against 4.6 us on 25 dofs.)"""
    g = hierarchy.G
    if not g.shape[0]:
        return -math.inf
    box, general = hierarchy.box, hierarchy.general
    if box is None or general is None:
        return float((g @ dq - hierarchy.h).max())
    worst = max(float((dq - box[1]).max()), float((box[0] - dq).max()))
    if general.size:
        worst = max(worst, float((g[general] @ dq - hierarchy.h[general]).max()))
    return worst


def level_value(lv: Level, dq: np.ndarray) -> float:
    """``|A dq - b|^2 + |max(C dq - d, 0)|^2`` of one level."""
    r = lv.A @ dq
    r -= lv.b
    if not lv.C.shape[0]:  # no inequality rows: |max(...)|^2 is 0.0, adding it changes nothing
        return float(r @ r)
    s = lv.C @ dq
    s -= lv.d
    np.maximum(s, 0.0, out=s)
    return float(r @ r + s @ s)


#: A level whose residual norm is at most this times ``max(1, |b|)`` is met to round-off
#: for :func:`nearly_met` (1e-17 on the robots): not suspected of a bias; one at 7e-11
#: (below ``MET_TOL``, a functional unitree_h1 step) is.
BIAS_FLOOR = 1e-12


def nearly_met(hierarchy: Hierarchy, dq: np.ndarray, suspect: float) -> bool:
    """Whether a level above the last (a single level: that one) has a residual norm in
    ``(BIAS_FLOOR, suspect]`` times ``max(1, |b|)`` at ``dq``: met but for a solver's bias,
    or held back by little, where that bias shows most (a level held back for real, a
    gripper blocked by the velocity limit, is at 1e-3 to 1). The test of hdaqp's retry at
    smaller ``rho_soft`` (:func:`~.hdaqp._refine`) and of the daqp cascade's polish
    (:func:`~.cascade._debiased`), each with its own ``suspect``."""
    levels = hierarchy.levels
    for lv in levels[:-1] if len(levels) > 1 else levels:
        value = level_value(lv, dq)
        scale = max(1.0, float(lv.b @ lv.b) + float(lv.d @ lv.d))
        if BIAS_FLOOR * BIAS_FLOOR * scale < value <= suspect * suspect * scale:
            return True
    return False


def _optimum(
    blocks: list[tuple[np.ndarray, np.ndarray]], nv: int, memo: dict[Any, int] | None = None
) -> np.ndarray:
    """The closed form's step of equality blocks ``(A, b)``, highest priority first: the
    null-space recursion, then the minimum norm (zeros when no block has rows). ``memo``:
    :func:`~.closed_form.blocks_optimum`'s."""
    sub, _ = blocks_optimum(blocks, last_basis=False, memo=memo)
    return np.zeros(nv) if sub is None else sub


def _solve_held(
    blocks: list[tuple[np.ndarray, np.ndarray]],
    held: np.ndarray | None,
    at_lb: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    memo: dict[Any, int] | None = None,
) -> np.ndarray:
    """The blocks (the active general rows first, then the levels) by the closed form with
    the dofs ``held`` at a bound (``at_lb``: the lower one, else the upper) kept there: on
    the free dofs' columns only, the held dofs' part moved to the right-hand sides (the
    same optimum as unit rows for them in a first level, without their rows); ``held``
    None: no dof held. ``memo``: :func:`~.closed_form.blocks_optimum`'s."""
    if held is None:
        return _optimum([ab for ab in blocks if ab[0].shape[0]], lb.size, memo)
    x = np.where(at_lb, lb, ub)
    free = (~held).nonzero()[0]
    if not free.size:
        return x
    fixed = held.nonzero()[0]
    sub, _ = blocks_optimum(
        [ab for ab in blocks if ab[0].shape[0]],
        last_basis=False,
        held=(free, fixed, x.take(fixed)),
        memo=memo,
    )
    x[free] = 0.0 if sub is None else sub
    return x


#: A held row is let go by :func:`polish` when its multiplier at a level not met has the
#: wrong sign by more than this, relative to the largest entry of that level's gradient,
#: or by more than the multipliers' estimated error if that is larger (:func:`_signed`).
#: History: on Menagerie's unitree_h1 toward hand goals 0.8 m away
#: (``tests/data/h1_feet_release.npz``) DAQP's working set held two dofs whose multipliers
#: for the feet and CoM were -0.21 and -0.24 of it: the polish left the feet and CoM at
#: 4.9e-6 where 2.9e-6 is their optimum (BVLS agrees to 1e-19), a leak of level 1 for the
#: hands. At 1e-4 (until the fourteenth session of issue 11) a unitree_g1 step of a fuzz run
#: kept a wrist at the wrong bound, its multiplier for the palms wrong by 2e-5 of the
#: gradient: the palms 1.1e-7 above their optimum and the wrist 0.06 rad from it
#: (``tests/solve/test_exact_references.py``). At 1e-6 (until the fifteenth) another
#: unitree_g1 step held two wrist dofs at the upper end of a 0.06 rad box whose multipliers
#: for the palms were -3.7e-7 of it: the palms 3.8e-8 above their optimum
#: (``tests/data/humanoid_fuzz_level2.npz``). A row let go wrongly costs one round of the
#: polish, not the answer (the step toward the optimum without it is no worse; the row
#: blocks again and is not let go again for that level until the level has gained).
RELEASE_TOL = 1e-11
#: The multipliers' error is estimated as ``(rho + eps + err / |g|) / rcond`` of the
#: gradient ``g`` (:func:`_signed`): ``rho`` the least-squares residual of the free dofs'
#: components (relative: 1e-15 to 7e-11 in fuzz runs of unitree_h1 and unitree_g1),
#: ``err`` the gradient's own round-off, ``rcond`` the reciprocal condition of their
#: system. A row is let go when its multiplier is below minus that (a wrong one costs a
#: round), but kept held for the levels below (:func:`_release`) only when it is above
#: this many times that: a row kept wrongly would be a miss. On a fuzzed unitree_h1 step
#: (the feet and CoM of condition 1e7 on the free dofs, rho 7e-11) a wrist's multiplier
#: for the wrists of -6.4e-3 was within ten times the estimate (7.6e-3): held, the wrists
#: were 6e-5 above their optimum (``tests/data/humanoid_fuzz_level2.npz``).
RELEASE_NOISE = 10.0
#: Where the multipliers' estimated error is above this fraction of the gradient, they
#: prove nothing, but a row whose multiplier is below minus this fraction is still let go
#: (:func:`_release`). On a fuzzed unitree_h1 step the feet and CoM on the free dofs were
#: of reciprocal condition 1e-10: a knee's multiplier for the wrists was -4.5 of the
#: gradient (a hip's +4.5), the estimate 2.7e3; not let go, the wrists were 1.8 % above
#: their optimum.
RELEASE_CAP = 1e-3
#: Double precision's unit round-off (``np.finfo(float).eps``).
EPS = float(np.finfo(float).eps)
#: Smallest reciprocal condition (LAPACK's estimate, 1-norm) of the free dofs' system that
#: :func:`_release` reads unique multipliers from by QR (unitree_h1's feet and CoM:
#: condition up to 3e5; at 1e-10 the multipliers' error is still below 1e-5 of the
#: gradient). Below it the SVD decides, singular values under this fraction of the largest
#: taken as zero (:func:`_multipliers`).
RELEASE_RCOND = 1e-10


def _release(
    hierarchy: Hierarchy,
    p: np.ndarray,
    box: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    general: tuple[np.ndarray, np.ndarray] | None,
    done: dict[tuple[int, str, int], float],
) -> tuple[tuple[int, str, int] | None, bool]:
    """The held row to let go at the polished point ``p``, as ``(level, kind, index)``, or
    None, and whether ``p`` is then proved the lexicographic optimum (every level tested,
    every multiplier of the right sign; not where one was not determined, a row of the
    wrong sign was let go before, or a level's inequality row is at its bound). The row:
    at the first level not met at ``p`` that gains by letting one go, the one whose
    multiplier has the wrongest sign (:func:`_signed`, :func:`_wrongest`), not let go before
    for that level at a residual norm it has not since bettered by more than its round-off
    (``done``: ``(level, kind, index)`` to that level's residual norm then). So the search
    cannot cycle (each repeat needs a strict gain), and a row that blocks again after
    other rows changed may go again: on a fuzzed unitree_h1 step (``benchmarks/
    fuzz_stacks.py unitree_h1 --seed 61``, step 48) the polish let go of seven wrist and
    elbow dofs for the wrists one at a time, one of them (dof 16) blocked again, and with
    each row let go at most once per level the wrists stayed 0.15 % above their optimum.
    A row let go for level 1 that blocked again may be let go for level 2, where level 1
    is met (on another the feet and CoM had had dofs 16 and 23 let go, the wrists then
    needed them let go again, and level 2 stayed 1.5 % above its optimum).

    A level ``k`` minimizes ``|A_k x - b_k|^2`` (with its violated inequality rows,
    ``|C_V x - d_V|^2``) among the optima of the levels above within the held rows: those
    keep their images, ``A_j x = A_j p`` (each level's objective is strictly convex in its
    image, so all of its optima share it), and the held rows a level above needs (a
    positive multiplier there: complementarity holds for every optimum) stay held. So at
    ``p``: ``g_k + A_<k^T mu + N_kept nu + N lambda = 0``, ``g_k`` the level's gradient,
    ``N`` the outward normals of the other held rows: ``+-e_i`` for the box ``(held,
    at_lb, at_ub)``, the general rows ``general = (G, on)``. A ``lambda`` negative for
    every choice of the multipliers (they need not be unique): level ``k`` gains by
    leaving that row along a direction that keeps the levels above as they are.

    Every level not met is tested so, in order, each one's rows of a positive multiplier
    kept for the levels below; the search ends when every held row is kept (on an arm
    whose pose is held back by the box, usually at level 1: the posture below cannot let
    any go). The levels below a level not met need it: a dual arm whose first gripper is
    held back by its own arm's bounds is indifferent to a joint of the other arm that
    DAQP's bias held for the second gripper (``tests/solve/test_separable.py``: level 2
    left 8.8e-7 above its optimum); on fuzzed unitree_h1 steps whose feet and CoM were held
    back (1e-7 to 9e-7) the wrists were 4 % above their optimum (a cold solve) and 19 %
    (a kept solver), rows held that the feet and CoM are indifferent to but not untouched
    by (``tests/data/h1_fuzz_blocked.npz``). A level with an inequality row at its bound
    (within :data:`ACTIVE_TOL`: a constraint of its own there) ends the search.

    A level counts as met (not tested) when its residual norm is within its round-off,
    :data:`CANDIDATE_GAIN` times ``|A_k|_F |p| + |b_k|`` (as :func:`compare` reads
    residuals), not :data:`MET_TOL`: a level met only to ``MET_TOL`` is tested as any
    other. On a fuzzed unitree_h1 step DAQP left a hip yaw 1.2e-10 inside its bound,
    the polish held it at the bound (within ``ACTIVE_TOL``), where the feet and CoM
    cannot be met, and took them as met at 8.7e-11: a leak for the wrists
    (``tests/solve/test_exact_references.py``); on another, at 2.7e-13 (against
    :data:`BIAS_FLOOR`, 1e-12, the first fix), where 6.5e-18 is theirs."""
    # np.count_nonzero and the ufuncs' reduce, not .any() and .max(): C calls, where the
    # methods' Python wrappers cost a few us each on a test that runs at every polish.
    on_g = None if general is None or not np.count_nonzero(general[1]) else general[1]
    if box is None and on_g is None:
        # Nothing held: proved, unless a level's inequality rows were held (the polish
        # holds those within ACTIVE_TOL of active; not tested here).
        return None, not any(lv.C.shape[0] for lv in hierarchy.levels)
    certain = True
    rows_g = None if on_g is None else on_g.nonzero()[0]
    g_rows = None if rows_g is None or general is None else general[0].take(rows_g, axis=0)
    if g_rows is not None and rows_g is not None and rows_g.size > 1:
        rows_g, g_rows = _without_twins(rows_g, g_rows)
    above: list[np.ndarray] = []
    size = math.sqrt(float(p @ p))
    for k, lv in enumerate(hierarchy.levels):
        r = lv.A @ p
        r -= lv.b
        value = float(r @ r)
        scale = float(lv.b @ lv.b)
        rows = [lv.A]
        grad = None
        norm2 = float(np.vdot(lv.A, lv.A))  # |A_k|_F^2, with the violated inequality rows
        if lv.C.shape[0]:
            v = lv.C @ p - lv.d
            if bool((np.abs(v) <= ACTIVE_TOL * np.maximum(1.0, np.abs(lv.d))).any()):
                return None, False
            out = v > 0.0
            if out.any():
                c_out, v_out = lv.C[out], v[out]
                value += float(v_out @ v_out)
                scale += float(lv.d[out] @ lv.d[out])
                grad = lv.A.T @ r + c_out.T @ v_out
                rows.append(c_out)
                norm2 += float(np.vdot(c_out, c_out))
        # The residual's round-off scale, |A| |p| + |b| (with the violated inequality rows).
        round_off = math.sqrt(norm2) * size + math.sqrt(scale)
        if value > (CANDIDATE_GAIN * round_off) ** 2:
            if grad is None:
                grad = lv.A.T @ r
            err = EPS * math.sqrt(norm2) * round_off  # the gradient's round-off: |A| times r's
            signed = _signed(grad, err, above, g_rows, box)
            if signed is None:
                return None, False  # the multipliers not determined: none let go on them
            lam_g, lam_b, limit, top = signed
            limit_go = limit
            if limit > RELEASE_CAP * top:
                # Multipliers this uncertain prove nothing, but a row far enough below 0
                # is still let go (a wrong one costs a round).
                certain = False
                limit_go = max(RELEASE_CAP, RELEASE_TOL) * top
            low = float(np.minimum.reduce(lam_b, initial=0.0))
            if lam_g.size:
                low = min(low, float(np.minimum.reduce(lam_g)))
            floor = RELEASE_TOL * top
            if low < -floor:  # a row of the wrong sign (usually none)
                norm = math.sqrt(value)
                done_k = {
                    (kind, j)
                    for (level, kind, j), was in done.items()
                    if level == k and not norm < was - CANDIDATE_GAIN * round_off
                }
                # Only of the wrong sign within its estimated error: let go all the same
                # (a round if it is noise: it blocks again, no gain, not again), never
                # counted against the proof. A fuzzed unitree_h1 step (seed 60, step 27):
                # a wrist's multiplier -7.5e-5 of the gradient against an estimate of
                # 4.4e-4 (the feet and CoM of reciprocal condition 2e-8 on the free
                # dofs), held: the wrists 3.3e-8 above their optimum.
                sure = low < -limit_go
                pick = _wrongest(lam_g, rows_g, lam_b, limit_go if sure else floor, done_k)
                if pick is not None:
                    return (k, *pick), False
                if sure:
                    certain = False  # let go before for this level, no gain since
            # The rows it needs (a positive multiplier) stay held below.
            if box is not None:
                keep = lam_b > RELEASE_NOISE * limit
                if np.count_nonzero(keep):
                    box = (box[0], box[1] | keep, box[2] | keep)  # as if pinned
            if g_rows is not None and rows_g is not None:
                keep_g = lam_g > RELEASE_NOISE * limit
                if np.count_nonzero(keep_g):
                    above.append(g_rows[keep_g])  # a free multiplier below
                    g_rows, rows_g = g_rows[~keep_g], rows_g[~keep_g]
                    if not rows_g.size:
                        g_rows = rows_g = None
            if g_rows is None and (
                box is None or not np.count_nonzero(box[0] & ~(box[1] & box[2]))
            ):
                return None, certain  # every held row is kept: none to let go below
        above.extend(rows)
    return None, certain  # no level gains by letting a row go


def _without_twins(rows: np.ndarray, g_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The held general rows ``rows`` (``g_rows`` their normals) without the later ones of
    each group of the same outward direction (cosine within 1e-14 of 1): held together
    they are one constraint whose multiplier is their sum, which the first one's then
    is; their split is not determined and would make every multiplier test take the SVD
    (:func:`_multipliers`). On unitree_h1's reduced problems (the feet and CoM eliminated,
    the bounds rows of the null-space basis) two dofs' rows are often equal: 8 of the 65
    release tests of the robot benchmark, about 200 us each that way against 60."""
    found = _same_direction(g_rows)
    if found is None:  # usually
        return rows, g_rows
    near, _ = found
    np.fill_diagonal(near, False)
    keep = [j for j in range(rows.size) if not near[:j, j].any()]
    return rows[keep], g_rows[keep]


def _same_direction(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(near, norms)``: which of ``rows`` share an outward direction (cosine within
    1e-14 of 1; each row with itself) and their norms; None where no two do (usually)."""
    gram = rows @ rows.T
    norms = np.sqrt(gram.diagonal())
    near = gram > (1.0 - 1e-14) * np.multiply.outer(norms, norms)
    if np.count_nonzero(near) == np.count_nonzero(near.diagonal()):
        return None
    return near, norms


def _signed(
    grad: np.ndarray,
    err: float,
    above: list[np.ndarray],
    g_rows: np.ndarray | None,
    box: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, float, float] | None:
    """The sign-constrained multipliers of one level of gradient ``grad`` (its
    ``A_k^T r_k``, computed to about ``err``) at the polished point: the held general rows'
    (``g_rows``) and the box's (nv; 0 where free or pinned, ``lb = ub`` or kept by a level
    above: a multiplier of either sign), and ``limit``: how far from 0 they are not told
    apart from it, the larger of ``RELEASE_TOL`` of the gradient's largest entry ``top``
    (returned fourth) and their estimated error (:data:`RELEASE_NOISE`). None when they
    are not determined (more than one free direction that moves them; none seen).

    The multipliers ``y`` of the rows ``above`` (the levels above, the kept general rows)
    and the held general rows solve ``m_F y = -grad_F`` on the free dofs
    (:func:`_multipliers`); the box's are then ``grad + m y`` on the held dofs, signed.
    Their error, relative to the gradient: ``(rho + eps + err / |grad|) / rcond``, ``rho``
    the least-squares residual. The gradient's own error counts where the gradient is
    small: a unitree_h1 step's feet and CoM held back at 1.1e-7 along their weakest
    direction had a gradient of 4e-12 whose error is 1e-4 of it, and a knee's multiplier
    of 3e-8 of it, round-off, kept the knee held for the wrists (4 % above their optimum:
    ``tests/data/h1_fuzz_blocked.npz``).

    Where ``y`` is not unique (the rows above, restricted to the free dofs, short of full
    rank), the directions that move no signed multiplier do not matter (they move only
    those of the rows above or of pinned rows); along the one that does, the signed
    multipliers are affine in ``w`` and the ``w`` taken is the one that makes the smallest
    of them largest (:func:`_maximin`): a row is let go only if no choice of the
    multipliers makes every one of them nonnegative. On unitree_h1 with both hip yaws
    held, a combination of the feet and CoM rows is zero on every free dof (1 to 20 % of
    the polish's tests in a fuzz run of the stack); on a dual arm, the first gripper's
    rows with most of its arm held.

    A gradient within its own estimated error ``err`` is zero: the level is at its own
    optimum to round-off and needs no row, so every multiplier is 0 (none let go, the
    proof stands). A level held back by an inconsistency of its own rows, with joints at
    a bound it does not need, has such a gradient; before, its multipliers read as
    undetermined, nothing was proved, and the comparison kept DAQP's answer, which bought
    2.0e-7 of level 2 with 2.8e-8 of level 1's image at a tie of level 1 to 2.6e-15 (the
    property test's seed 169, ``tests/solve/test_cascade_property.py``; the polish's
    point is the exact reference's to 4e-15)."""
    nv, ng = grad.size, 0 if g_rows is None else g_rows.shape[0]
    top = float(np.maximum.reduce(np.abs(grad))) if nv else 0.0
    if not top > err:
        # At its own optimum to round-off (the gradient within its own error): every
        # multiplier 0, no row needed, none let go.
        return np.zeros(ng), np.zeros(nv), 0.0, 0.0
    full, lam_g = grad, np.zeros(0)
    normals = above if g_rows is None else [*above, g_rows]
    noise = EPS + err / top  # the multipliers' error, relative to top
    sign = np.zeros(nv)
    if box is not None:
        held, at_lb, at_ub = box
        # Full at a lower bound, -full at an upper one, 0 if free or pinned.
        sign = np.where(at_lb, 1.0, np.where(held, -1.0, 0.0))
        sign[at_lb & at_ub] = 0.0
    slope = None  # the signed multipliers' change along the free direction that matters
    big = 0.0  # the slopes' round-off: below it a signed multiplier does not move
    if normals:
        m = np.concatenate(normals).T  # (nv, columns): the free and the general multipliers
        fm, fg = (m, grad) if box is None else (m[~box[0]], grad[~box[0]])
        solved = _multipliers(fm, fg)
        if solved is None:
            return None
        y, z, rcond = solved
        full = grad + m @ y
        rho = np.maximum.reduce(np.abs(full if box is None else full[~box[0]]), initial=0.0)
        rho = float(rho) / top
        noise = (rho + noise) / rcond
        lam_g = y[y.size - ng :]
        if z.shape[1]:
            # The free directions move the signed multipliers by b = B w. Those that move
            # none (they change only the rows above's or a pinned row's multipliers, of
            # either sign) do not matter; one that does is taken (along it, the most
            # positive choice); more than one: not determined.
            big = _FLAT * float(np.abs(m).max())
            b_all = np.vstack([z[z.shape[0] - ng :], sign[:, None] * (m @ z)])
            if float(np.abs(b_all).max()) > big:
                if b_all.shape[1] == 1:  # one free direction (usually)
                    slope = b_all[:, 0]
                else:
                    _, sv, wt = np.linalg.svd(b_all, full_matrices=False)
                    if sv[1] > big:
                        return None
                    slope = b_all @ wt[0]
    lam_b = sign * full
    if slope is not None:
        most = _maximin(np.concatenate([lam_g, lam_b]), slope, big)
        lam_g, lam_b = most[:ng], most[ng:]
        lam_b[sign == 0.0] = 0.0
    return lam_g, lam_b, max(RELEASE_TOL, noise) * top, top


#: A free direction of the multipliers moves a signed one when by more than this times the
#: largest entry of their system (the directions are unit; round-off moves them by 1e-16).
_FLAT = 1e-8


def _wrongest(
    lam_g: np.ndarray,
    rows_g: np.ndarray | None,
    lam_b: np.ndarray,
    limit: float,
    done: set[tuple[str, int]],
) -> tuple[str, int] | None:
    """The held row of the most negative multiplier below ``-limit`` not let go before
    (``done``): ``("g", j)`` a general row (``rows_g[i]`` for ``lam_g[i]``), ``("b", j)``
    box dof ``j``; None if there is none."""
    best, pick = -limit, None
    if rows_g is not None:
        for j, lam in zip(rows_g.tolist(), lam_g.tolist(), strict=True):
            if lam < best and ("g", j) not in done:
                best, pick = lam, ("g", j)
    for j in np.flatnonzero(lam_b < best).tolist():
        if float(lam_b[j]) < best and ("b", j) not in done:
            best, pick = float(lam_b[j]), ("b", j)
    return pick


def _multipliers(fm: np.ndarray, fg: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A solution ``y`` of ``fm y = -fg`` (least squares), the free directions ``Z`` of
    the solutions (orthonormal columns, ``fm Z = 0``; none: ``y`` is unique) and the
    reciprocal condition of ``fm`` on the rest, or None if LAPACK fails.

    First the QR of ``fm``, whose triangle proves it of full column rank, its reciprocal
    condition at least :data:`RELEASE_RCOND` (the multipliers' signs are all that is
    needed). Else the SVD, singular values below ``RELEASE_RCOND`` of the largest taken as
    zero: ``y`` the minimum-norm solution."""
    cols = fm.shape[1]
    if fm.shape[0] >= cols:
        # dgels: LAPACK's QR least squares (dgeqrf, dormqr, dtrtrs) in one call; info > 0
        # where the triangle has an exact zero. R is the upper triangle of its first output.
        qr, x, info = lapack.dgels(fm, -fg[:, None])
        if info == 0:
            rc, info = lapack.dtrcon(qr[:cols, :cols], norm="1")
            if info == 0 and float(rc) >= RELEASE_RCOND:
                return x[:cols, 0], np.zeros((cols, 0)), float(rc)
    try:
        u, s, vt = np.linalg.svd(fm, full_matrices=True)
    except np.linalg.LinAlgError:
        return None
    rank = int(np.count_nonzero(s > RELEASE_RCOND * s[0])) if s.size else 0
    y = vt[:rank].T @ ((u[:, :rank].T @ -fg) / s[:rank])
    return y, vt[rank:].T, float(s[rank - 1] / s[0]) if rank else 1.0


def _maximin(a: np.ndarray, b: np.ndarray, flat: float) -> np.ndarray:
    """``a + b w`` at the ``w`` that maximizes its smallest entry (a one-dimensional linear
    program), entries that can be made as large as wished (``w`` unbounded that way) +inf.

    The smallest entry is concave, piecewise linear in ``w``; its maximum is the smallest
    over the pairs of a rising and a falling entry of where they cross (and no more than
    the flat entries, slope at most ``flat``: a held row the free direction does not
    reach). ``flat`` is absolute (:func:`_signed`'s round-off of the slopes), not relative
    to the largest slope: on a fuzzed unitree_h1 step (``benchmarks/fuzz_stacks.py
    unitree_h1 --seed 65``, step 73, a kept solver) the largest slope was 3.7e-8 (a CoM
    row's weight on an arm dof), a wrist's -4.9e-16 of round-off counted as sloped, its
    multiplier -1.7e-3 of the gradient went to +inf with the other's, the wrist stayed
    held and the wrists 7e-6 above their optimum. Tested against scipy's ``linprog``
    (``tests/solve/test_hdaqp_polish.py``)."""
    rise, fall = b > flat, b < -flat
    sloped = rise | fall
    lam = np.where(sloped, np.inf, a)
    ir, jf = rise.nonzero()[0], fall.nonzero()[0]
    if ir.size and jf.size:
        ar, br = a[ir][:, None], b[ir][:, None]
        af, bf = a[jf], b[jf]
        cross = (br * af - bf * ar) / (br - bf)  # the value where each pair crosses
        i, k = divmod(int(cross.argmin()), jf.size)
        w = float((af[k] - ar[i, 0]) / (br[i, 0] - bf[k]))
        lam[sloped] = a[sloped] + b[sloped] * w
    return lam


#: The workspace key of the polish's record of which QRs did not prove the rank (apart
#: from :data:`~.hdaqp.RANK_MEMO`: the polish factors the free dofs' columns, another matrix).
POLISH_MEMO = "hdaqp_polish_rank"


def _tightest_of_each_direction(g: np.ndarray, hg: np.ndarray, on: np.ndarray) -> None:
    """Of the rows ``on`` (in place) of one outward direction (cosine within 1e-14 of 1),
    keep only the tightest (the smallest ``h_i / |g_i|``): the others are implied, and
    held together as equalities with other offsets they cannot all be met. On unitree_h1's
    reduced problems two dofs' bound rows are often equal (:func:`_without_twins`); where
    DAQP's answer had both within :data:`ACTIVE_TOL` of active, the working set's closed
    form met neither, 3e-10 over one, no row blocked the step toward it, and the polish
    kept DAQP's answer, the wrists 1.1e-12 above their optimum (a kept solver:
    ``benchmarks/fuzz_stacks.py unitree_h1 --seed 501 --rate 3``, step 116)."""
    rows = on.nonzero()[0]
    found = _same_direction(g.take(rows, axis=0))
    if found is None:  # usually
        return
    near, norms = found
    reach = hg.take(rows) / np.where(norms > 0.0, norms, 1.0)  # the offset along the row
    for i in range(rows.size):
        group = np.flatnonzero(near[i])
        if group.size > 1 and on[rows[i]]:
            best = group[int(reach[group].argmin())]
            for j in group.tolist():
                if j != best:
                    on[rows[j]] = False


def _held_rows(g: np.ndarray, hg: np.ndarray, on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The general rows ``on`` of ``g dq <= hg``, as the polish's first (equality) block."""
    rows = on.nonzero()[0]
    return g.take(rows, axis=0), hg.take(rows)


def polish(
    hierarchy: Hierarchy,
    dq: np.ndarray,
    values: list[float] | None = None,
    incumbent: bool = True,
    proved_only: bool = False,
) -> np.ndarray | None:
    """The exact lexicographic optimum from DAQP's answer ``dq`` on, or None.

    DAQP meets the soft levels only up to a bias of about ``rho_soft |grad|`` (module
    notes): on Menagerie's unitree_h1 and aloha the lower levels moved level 1's residual
    by up to 3.5e-6. From ``dq`` (feasible), the hard rows active there (box bounds and
    general rows within :data:`ACTIVE_TOL`) are held as equalities, and each level in
    turn, its equality rows with its inequality rows violated or active at ``dq``, is
    solved by least squares in the null space of everything before it (the closed form,
    :func:`~diffik.solve.backends.closed_form.solve_closed_form`: the recursive projector,
    its rank cut-off, then the minimum norm).
    A primal active-set step then moves toward that point as far as the hard rows allow; the row
    that blocks joins the active set and the levels are solved again, at most
    :data:`POLISH_ROUNDS` times. At a point within the limits, a held row whose multiplier at a
    level not met has the wrong sign is let go (:func:`_release`, a row again for a level only
    after that level has gained) and the steps go on from there. Where every multiplier then has
    the right sign the point is proved the lexicographic optimum and kept; else it is kept only
    if it is no worse than DAQP's answer. The proof decides where a comparison cannot: the
    residual of a level at its optimum is flat to first order, so a step off it by ``d`` changes
    it by ``|A d|^2``; on a fuzzed unitree_h1 step a kept ``IKSolver``'s DAQP answer, 2e-9 rad
    from the optimum, tied the wrists to 1e-17 and bought 3e-9 of posture, and was kept over the
    optimum (which the cascades give).

    **Cost.** Each round is one pass of the closed form's recursion on ``(A, b)`` blocks
    (:func:`~diffik.solve.backends.closed_form.blocks_optimum`: no ``Level`` or
    ``Hierarchy`` built, the held dofs' columns taken only for the levels it reaches, none
    after the freedom is used up); the residuals of ``dq`` that :func:`~.hdaqp._met_above_last`
    computed are not computed again. Measured against the previous implementation, in one
    process, interleaved, on the steps captured at its calls (``_met_above_last`` and the
    polish, as :func:`~.hdaqp._refine` calls them): arm7 (benchmarks/step_time.py, one dof held)
    118 against 71 us; arm7 with pose, posture and damping 94 against 65 us; the reduced
    problems of Menagerie's unitree_h1 and unitree_g1 toward random hand goals 121 against
    96 and 161 against 134 us. What is left is mostly LAPACK's factorizations (on G1 the
    pivoted QR and its condition estimate of the 24 active rows in 28 dims, then an SVD)
    and numpy's per-call overhead, about 0.5 us for each of the few dozen small operations.

    Args:
        hierarchy: the problem.
        dq: (nv,) DAQP's answer.
        values: the squared residuals (:func:`level_value`) of the first levels at ``dq``
            if already computed (:func:`~.hdaqp._met_above_last`), else None.
        incumbent: whether ``dq`` is within the hard rows (to :data:`POLISH_FEASIBLE_TOL`)
            and so an answer to compare with. ``False`` (DAQP's answer over a row by more
            than that, within its own tolerance :data:`ACTIVE_TOL`): its residuals are
            bought with the excess (on unitree_g1, 1e-10 of posture for 2.6e-10 rad over
            a velocity limit), so no comparison is made; the first round's point is kept
            if it meets every hard row (then it is the exact optimum on DAQP's own working
            set), else None.
        proved_only: return the step only if the last test of its multipliers proved it
            the lexicographic optimum (:func:`_release`): the rescue of a DAQP solve that
            stopped at flag 3 (:func:`~.hdaqp._solve_whole`), whose point is no answer of its own.

    Returns:
        (nv,) the polished step if it satisfies every hard row to
        :data:`POLISH_FEASIBLE_TOL` and is proved optimal or lexicographically no worse
        than ``dq`` (the first level whose residual norm differs by more than its tie
        (:func:`tie`) must be the better), else None (keep ``dq``).
    """
    box = hierarchy.box
    g: np.ndarray | None = hierarchy.G  # the general rows (None: none)
    hg = hierarchy.h
    if box is not None:
        lb, ub = box
        general = hierarchy.general  # as hdaqp_layout.fill: None, no general rows
        if general is not None and general.size:
            g, hg = hierarchy.G[general], hg[general]
        else:
            g = None
        at_lb = np.abs(dq - lb) <= ACTIVE_TOL * np.maximum(1.0, np.abs(lb))
        at_ub = np.abs(dq - ub) <= ACTIVE_TOL * np.maximum(1.0, np.abs(ub))
        held = at_lb | at_ub
        any_held = bool(held.nonzero()[0].size)
    elif not hierarchy.G.shape[0]:
        g = None
    if g is not None:
        on_g = g @ dq >= hg - ACTIVE_TOL * np.maximum(1.0, np.abs(hg))
        if np.count_nonzero(on_g) > 1:
            _tightest_of_each_direction(g, hg, on_g)
        hard = _held_rows(g, hg, on_g)
    else:
        hard = (hierarchy.G[:0], hierarchy.h[:0])
    blocks = [hard]
    for lv in hierarchy.levels:
        a, b = lv.A, lv.b
        if lv.C.shape[0]:
            on = lv.C @ dq >= lv.d - ACTIVE_TOL * np.maximum(1.0, np.abs(lv.d))
            if on.any():
                a, b = np.vstack([a, lv.C[on]]), np.concatenate([b, lv.d[on]])
        blocks.append((a, b))
    if box is None:  # the closed form's levels: up to the last with rows
        last = len(blocks)
        while last > 1 and not blocks[last - 1][0].shape[0]:
            last -= 1
        del blocks[last:]
    tol = POLISH_FEASIBLE_TOL
    p = dq
    space = hierarchy.workspace
    memo = None if space is None else space.setdefault(POLISH_MEMO, {})
    # Each row let go, with its level's residual norm then: let go again only after a
    # gain (:func:`_release`; no cycling).
    released: dict[tuple[int, str, int], float] = {}
    proved = False  # the last test of the multipliers proved p the optimum
    for _ in range(POLISH_ROUNDS):
        if box is not None:
            x = _solve_held(blocks, held if any_held else None, at_lb, lb, ub, memo)
        else:
            x = _optimum(blocks, hierarchy.nv, memo)
        viol = None if g is None else g @ x
        if viol is not None:
            viol -= hg
        if (viol is None or viol.max() <= tol) and (
            box is None or ((lb - x).max() <= tol and (x - ub).max() <= tol)
        ):
            # Within every hard row: x is finite (a NaN or inf makes some G x - h or
            # bound gap NaN or inf, and max() carries it), unless there is no hard row.
            if g is None and box is None and not np.isfinite(x).all():
                return None
            p = x  # the whole step: the usual case, DAQP's working set was right
            row, proved = _release(
                hierarchy,
                p,
                (held, at_lb, at_ub) if box is not None and any_held else None,
                None if g is None else (g, on_g),
                released,
            )
            if row is None:
                break
            # A level not met gains by letting this row go: a primal active-set
            # step from the feasible p without it (the rows that block join again).
            released[row] = math.sqrt(level_value(hierarchy.levels[row[0]], p))
            _, kind, j = row
            if kind == "g" and g is not None:
                on_g[j] = False
                blocks[0] = _held_rows(g, hg, on_g)
            else:
                at_lb[j] = at_ub[j] = held[j] = False
                any_held = bool(held.any())
            continue
        if not np.isfinite(x).all() or (not incumbent and not released):
            return None
        # A primal active-set step from the feasible p toward x: stop at the first hard
        # row that blocks (it joins the active set).
        d = x - p
        step, kind, j = 1.0, "", 0
        if g is not None:
            gd = g @ d
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(~on_g & (gd > 0.0), (hg - g @ p) / gd, np.inf)
            k = int(ratio.argmin())
            if float(ratio[k]) < step:
                step, kind, j = max(float(ratio[k]), 0.0), "g", k
        if box is not None:
            free = ~held
            with np.errstate(divide="ignore", invalid="ignore"):
                lo = np.where(free & (d < 0.0), (lb - p) / d, np.inf)
                hi = np.where(free & (d > 0.0), (ub - p) / d, np.inf)
            for side, r in (("lb", lo), ("ub", hi)):
                k = int(r.argmin())
                if float(r[k]) < step:
                    step, kind, j = max(float(r[k]), 0.0), side, k
        p = p + step * d
        if kind == "g" and g is not None:
            on_g[j] = True
            blocks[0] = _held_rows(g, hg, on_g)
        elif kind:
            (at_lb if kind == "lb" else at_ub)[j] = True
            held[j] = any_held = True
        else:  # no row blocks, yet x is infeasible (rounding): keep DAQP's
            return None
    else:
        if g is not None and float((g @ p - hg).max()) > tol:
            return None
        if box is not None and float(np.maximum(lb - p, p - ub).max()) > tol:
            return None
    if proved_only and not proved:
        return None
    if not incumbent or proved:
        return p
    return None if compare(hierarchy, p, dq, () if values is None else values) > 0 else p
