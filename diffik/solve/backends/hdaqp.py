r"""The ``"hdaqp"`` backend: DAQP's native hierarchy, the whole problem in one call.

DAQP (Arnström, Bemporad, Axehill 2022) solves a lexicographic QP given its
constraints grouped by priority with ``break_points``: the first group is hard,
each later group soft, minimized (in the least-squares sense of its violations)
among the optima of the groups before it; then ``1/2 x^T H x`` picks among what
is left. DAQP normalizes constraint rows, so a level written directly as
``A_k dq = b_k`` would be met in a row-normalized metric, not as
``min |A_k dq - b_k|``. Lifting restores the true metric: with the variables

.. math::  x = [dq;\ s_1; \dots; s_p;\ t_1; \dots; t_p]

the hard group holds ``G dq <= h``, ``A_k dq - s_k = b_k`` and
``C_k dq - t_k <= d_k`` for every level, and level ``k`` asks ``s_k = 0`` and
``t_k <= 0``: unit rows, whose least violation is exactly
``min |A_k dq - b_k|^2 + |max(C_k dq - d_k, 0)|^2``. ``H = I`` then gives the
minimum-norm ``dq`` among the lexicographic optima (the slacks are fixed by
then). A last level that determines ``dq`` (full column rank: posture, joint targets,
damping) becomes DAQP's objective instead, ``H = A_p^T A_p``, ``f = -A_p^T b_p``: the
same optimum with fewer rows (:mod:`diffik.solve.backends.hdaqp_layout` writes the problem). Exit
flag 2 is DAQP's normal success for hierarchies.

**The levels the limits leave optimal come first** (:mod:`.hdaqp_reduce`). Before the
one call, the leading equality levels whose optima (without the hard rows, by the closed
form's recursion) meet the hard rows are eliminated, ``dq = x_j + Z_j z``: then DAQP
solves only what is left on ``z``, the last level alone as one plain QP where it is
definite (no soft level, so no ``rho_soft`` bias and no polish), else the remaining
levels as a reduced hierarchy; where the closed form's step itself meets the limits, it
is the answer. How many levels to eliminate is guessed from the last step's answer (a
kept hierarchy; a functional call tries them all); a guess whose optima miss the limits
is tried once with one level fewer, then the whole hierarchy is solved as below.
Measured in one process (``solve_hdaqp`` alone, 240-step loops toward random hand
goals): unitree_g1 220 against 448 us, unitree_h1 331 against 422 us; level-1 drift 1e-17.
``reduce=False`` solves the whole hierarchy at once.

**Every level but the last eliminated, in one QP on dq** (:mod:`.stacked`). Where the
levels above the last leave at least as many directions as they have rows, their rows
(proved of full row rank) are DAQP's equality rows and the last level its objective, the
box its simple bounds: no factorization of the levels above, no rows on ``z``
(:func:`_stacked`, tried before the factored elimination of the same levels). Measured
in one process, ``IKSolver`` against mink's weighted step on Menagerie's unitree_g1 (feet
and CoM, palms: 21 of 43 directions): 0.92 -> 0.84 (3 runs interleaved); unitree_h1's 21
rows leave 4 of 25 directions, where the factored way is cheaper (1.04 x with it), so it
is not taken there.

**A hierarchy that falls apart into joint groups** (a dual arm: each gripper's rows on its
own arm's joints, the posture one joint a row, the box the only hard rows) is solved by
groups where the reduction fails (:mod:`.separable`): the arms' and the fingers'
box-constrained least squares side by side as one block-diagonal problem, exact and
certified, one DAQP box QP where the joints held change, no polish; a 7-dof arm under its
gripper is decided by the gripper and the posture (the segment of optima the gripper
leaves). A kept hierarchy whose last step left a level above the last unmet goes there
first (the reduction's attempts would fail), and so does a one-off hierarchy; one whose
last step met them all takes the reduction first (a posture holding joints: the last
level's QP).
Menagerie's aloha, ``IKSolver`` against mink's weighted step: 2.04 before, 1.14 after
(0.94 with one block for all the groups);
the functional ``solve_ik`` 3.37 before, 2.74 after, and 2.25 once its builder kept the
groups of each row pattern (the hierarchy's ``plans``).

**Exit flag 3.** DAQP 0.11's hierarchical mode returns ``DAQP_EXIT_CONSTRAINED_POINT``
when a level's inner solve fails (it then returns the point of the levels before it).
Two causes were found, both fixed here:

- *The singularity tolerance.* On floating-base humanoids, at DAQP's default
  ``sing_tol = 3.7e-11``: the lifted lower levels (the posture's rows over the few
  directions the feet, the CoM and the hands leave free) make working sets whose LDL
  pivots fall between 1e-13 and 1e-12 (Menagerie's unitree_g1 step of
  ``tests/data/g1_stand_palms.npz``: flag 3 at ``sing_tol`` 1e-12 and above, flag 2 at
  1e-13 and below); DAQP then treats them as singular and the level fails, cold as
  warm. Not ``primal_tol``, not the iteration limit (100000: the same flag). The table
  (:data:`diffik.solve.registry.SOLVERS`) sets ``sing_tol = 1e-13``: the G1 loop of 4 goals x
  250 steps went from 493 failed steps to 0, the accuracy figures unchanged.
- *The reused workspace.* On an 11-DOF arm with slide joints one warm solve in 660
  stopped at flag 3 where a cold one succeeds, and the reused ``daqp.Model`` then kept
  failing at every later step (264 of 3000 steps; ``reuse=False``: 0). A warm solve
  that fails is now retried once from a cold start (a fresh ``daqp.solve``) and the
  workspace is rebuilt at the next call, before :class:`~diffik.exceptions.SolverFailure`
  names the flag (:data:`FLAG_NAMES`).
- *The soft levels' weight.* With the box limits as DAQP's simple bounds (a floating
  base whose hinges alone are limited) some G1 steps still stop at flag 3 whatever the
  ``sing_tol``, the iteration or cycling limits, at one ``rho_soft`` (DAQP's weight of
  the soft levels' regularization) and not at another: the table's 1e-8 stops on
  ``tests/data/g1_bench_flag3.npz`` (the robot benchmark's unitree_g1, where the
  earlier retry at 1e-8 left 55 of 900 steps failed), 1e-7 solves it; DAQP's 1e-6 stops
  on ``tests/data/g1_box_rho.npz``, 1e-8 solves it. A cold solve that stops at flag 3
  gets more tries (:data:`RETRY_RHO_SOFTS`); then DAQP's point, if within the limits, is
  polished and kept if the polish proves it optimal (:func:`_rescue`: a unitree_g1 step
  stopped at every ``rho_soft`` from 1e-10 to 1e-5); else the flag is named and the
  default solver falls back to the cascade (:mod:`diffik.solve.fallback`).

**Exactness (strict priorities).** DAQP meets a soft level only up to a bias of about
``rho_soft`` times the gradients of what comes after it, and it picks its working set
with that bias: on Menagerie's unitree_h1 (``tests/data/h1_bench_leak.npz``), at DAQP's
``rho_soft`` 1e-6, it left level 1 (feet and CoM) at 2.2e-6 with no bound active, where
three active bounds reach 2e-14, to meet the hands better; over the robot benchmark the
lower levels moved level 1 by up to 1.1e-6 (unitree_h1) and 3.5e-6 (aloha). The fixes:

- the table's ``rho_soft`` is 1e-8: the bias and the wrong working sets mostly go (H1:
  7.5e-7 of drift left); its conditioning is worse: an answer over the limits (5.3e-8
  on a 20-link arm) is solved again at DAQP's 1e-6 (:data:`DAQP_RHO_SOFT`);
- :func:`polish`: from DAQP's answer, the exact lexicographic optimum of its working set
  (the null-space recursion), with primal active-set steps when a bound blocks, kept
  only if it is feasible and lexicographically no worse. Skipped when every level above
  the last is met (:func:`_met_above_last`: nothing to trade; a soft last level is then
  solved on their optima, below). Measured over the four
  robots' benchmark runs (5 x 180 steps each): level-1 drift <= 1e-10 on every robot
  (H1 9.9e-11, aloha 4.6e-11, G1 5.0e-11, iiwa 1.2e-17), 0 failed steps; the ALOHA LookAtTask
  levels of ``tests/tasks/test_mink_tasks.py`` now within the tolerance 1e-7. ``exact=False``
  returns DAQP's answer as is.
- the polish lets go of a held row where a level not met gains by it (:func:`_release`:
  every level in turn, the rows a level above needs kept held; until the fifteenth
  session of issue 11 only the first level not met, and the dofs no level above
  touches, were tested), and proves its answer optimal where every multiplier has the
  right sign. Before rows were let go, a working set that the bias made wrong stayed:
  on a unitree_h1 step of the functional ``solve_ik`` (``tests/data/h1_bias_set.npz``)
  the feet and CoM were left at 4.7e-8. A level above the last left nearly met but not met
  (between :data:`BIAS_FLOOR` and :data:`BIAS_SUSPECT`) is therefore solved again, cold,
  at the smaller ``rho_soft`` values of :data:`BIAS_RETRY_RHOS` (the first where DAQP
  succeeds), and the better refined answer kept (there: 1.8e-17, as quadprog's
  cascade). Over 3 benchmark runs of each of the four robots it triggered on 17 of about
  640 refinements (16 on aloha) and improved 4 (aloha's level 1 from 1e-11 to 1e-15 and
  below).
- an answer over a hard row by more than :data:`POLISH_FEASIBLE_TOL` (within DAQP's own
  tolerance) is no incumbent: its residuals are bought with the excess (on unitree_g1 2.6e-10
  over a velocity limit bought 1e-10 of posture, ``tests/data/g1_over_limits.npz``), so the
  polish's first round, within the limits, is kept without comparing (10 of 360 G1 steps
  had paid a second DAQP solve and polish for the same point).
- where every level above the last is met, the last level is solved once more on their
  optima (:func:`_exact_last`). As a soft level (not DAQP's objective) it is traded
  against the minimum norm: the floating-base model of
  ``tests/data/floating_last_level.npz``, 2.7e-4 from DAQP, 1.5e-4 after a polish, 3e-16
  then. As DAQP's objective it is picked on the working set the soft levels' bias left:
  unitree_h1 (``tests/data/h1_objective_set.npz``, a kept hierarchy's reduced problem of
  the hands and the posture), the posture 7.6e-10 above its optimum, the step 5.9e-8 from
  quadprog's and pyqpmad's cascades, then equal to them. The same after a polish that
  meets every level above the last, whatever DAQP's objective was (:func:`_polished_last`:
  the polish holds the working set the levels' bias picked): on random free-base problems
  (``tests/solve/test_hdaqp_exact.py``) the posture was up to 1.3e-2 above its optimum
  there. On the robot benchmark's steps it costs the residual test of level 1 after each
  polish (about 3 us) and never solved the last level again (3 runs of 180 steps of each
  of the four robots: 39 to 321 polishes each); interleaved A/B in one process, arm7-poses
  and aloha within the noise.

A flag 3 is rescued from DAQP's constrained point only where the polish proves its
answer optimal (:func:`_rescue`): from a poor point (planar3 at ``iter_limit=1``) a
polish that held its working set once stayed 3e-4 above level 1's optimum.

Damping: a damped level would have to be damped relative to the higher
levels' step, which a single lexicographic call cannot express; ``damping > 0``
is accepted only through the cascade and the closed form (here it is refused).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import daqp
import numpy as np
import scipy.linalg.lapack as lapack

from ...exceptions import InvalidInput, SolverFailure
from ...hqp.conflicts import check_feasible
from ...hqp.problem import Hierarchy, Level
from ...validate import check_scalar
from ..registry import SOLVERS, own_keywords, register, solver_settings
from .cascade_qp import DAQP_SETTINGS, daqp_box, daqp_call
from .closed_form import blocks_optimum
from .elimination import (
    ACTIVE_TOL,
    MET_TOL,
    leading_optimum,
    next_guess,
    remember,
    solve_eliminated,
)
from .hdaqp_layout import Layout, fill
from .hdaqp_reduce import GUESS, last_level_qp, one_direction_step, reduced
from .separable import grouped_first, separable_step
from .stacked import stacked_step

#: DAQP exit flags that mean success (1: optimal, 2: optimal soft/hierarchical).
SUCCESS = (1, 2)

#: DAQP 0.11's hierarchical exit flag 3: a level's inner solve failed and the point of
#: the levels before it was returned (csrc/src/hierarchical.c).
CONSTRAINED_POINT = 3

#: DAQP's ``rho_soft`` of the retry after flag 3 (module notes; the table's is 1e-8).
RETRY_RHO_SOFT = 1e-7
#: The retries of a flag 3, in order: which ``rho_soft`` lets DAQP's inner level solves
#: through differs from step to step (the bench's G1 step: 1e-7 only; unitree_g1 under
#: ``diffik run`` at dt 1 ms: 5 of 1,000 steps failed at 1e-8 and 1e-7, 4 of them solved at
#: DAQP's own 1e-6, the last at 1e-5); the polish then removes the larger bias.
RETRY_RHO_SOFTS = (RETRY_RHO_SOFT, 1e-6, 1e-5)

#: DAQP's own default ``rho_soft``: the re-solve of an answer over the limits.
DAQP_RHO_SOFT = 1e-6

#: DAQP's exit flags by value (include/constants.h), named in failure messages.
FLAG_NAMES = {
    3: "DAQP_EXIT_CONSTRAINED_POINT",
    2: "DAQP_EXIT_SOFT_OPTIMAL",
    1: "DAQP_EXIT_OPTIMAL",
    -1: "DAQP_EXIT_INFEASIBLE",
    -2: "DAQP_EXIT_CYCLE",
    -3: "DAQP_EXIT_UNBOUNDED",
    -4: "DAQP_EXIT_ITERLIMIT",
    -5: "DAQP_EXIT_NONCONVEX",
    -6: "DAQP_EXIT_OVERDETERMINED_INITIAL",
    -7: "DAQP_EXIT_TIMELIMIT",
    -8: "DAQP_EXIT_UNSUPPORTED",
}

__all__ = [
    "CONSTRAINED_POINT",
    "FLAG_NAMES",
    "SUCCESS",
    "flag_message",
    "lift",
    "polish",
    "solve_hdaqp",
]


def flag_message(flag: int, cold: bool = False, rho: bool = False) -> str:
    """``"DAQP exit flag 3 (DAQP_EXIT_CONSTRAINED_POINT: ...)"``: the flag, named (and
    the retries made: from a cold start, with each ``rho_soft`` of :data:`RETRY_RHO_SOFTS`)."""
    name = FLAG_NAMES.get(flag, "unknown flag")
    if flag == CONSTRAINED_POINT:
        name += ": a level's inner solve failed, DAQP stopped at the point of the levels before it"
    retry = ", also from a cold start" if cold else ""
    if rho:
        retry += " and with rho_soft " + " and ".join(f"{r:g}" for r in RETRY_RHO_SOFTS)
    return f"DAQP exit flag {flag} ({name}){retry}"


def lift(hierarchy: Hierarchy) -> dict[str, np.ndarray | None]:
    """The one-call problem of ``hierarchy``: ``H, f, A, bupper, blower, sense, break_points``.

    Box limits (``hierarchy.box``) become DAQP's simple bounds on ``dq``; the other
    hard rows, and the lifted rows ``A_k dq - s_k = b_k``, ``C_k dq - t_k <= d_k``, form
    the hard group; each level's group holds its soft rows (``s_k = 0``, ``t_k <= 0``,
    or the level's own rows when they need no lifting, see :func:`_needs_lift`); ``f`` is
    None unless the last level is the objective (module notes).

    Returns:
        A dict of fresh arrays for ``daqp.solve``; ``x[:nv]`` of its solution is ``dq``.
    """
    lay = fill(hierarchy)
    return {
        "H": lay.H.copy(),
        "f": None if lay.f is None else lay.f.copy(),
        "A": lay.a.copy(),
        "bupper": lay.bu.copy(),
        "blower": lay.bl.copy(),
        "sense": lay.sense.copy(),
        "break_points": lay.breaks.copy(),
    }


def solve_hdaqp(
    hierarchy: Hierarchy,
    solver: str = "hdaqp",
    damping: float = 0.0,
    reuse: bool = True,
    exact: bool = True,
    reduce: bool = True,
    **settings: Any,
) -> np.ndarray:
    """Solve ``hierarchy`` with DAQP: the levels the limits leave optimal eliminated
    first (:mod:`~diffik.solve.backends.hdaqp_reduce`), else one solve of the whole.

    Args:
        hierarchy: the problem.
        solver: ignored (always ``"hdaqp"``).
        damping: must be 0 (see the module notes).
        reuse: when the hierarchy has a ``workspace`` (:class:`diffik.IKSolver`'s), solve
            through the layout's ``daqp.Model`` kept there, updated in place each call
            (see :func:`_solve_with_model`); ``False``, or a one-off hierarchy: a fresh
            ``daqp.solve`` call.
        exact: polish DAQP's answer (:func:`polish`, module notes); ``False``: DAQP's
            answer as is (and no reduction).
        reduce: eliminate the leading equality levels whose optima meet the hard rows
            before calling DAQP (:func:`_solve_reduced`), and solve a hierarchy that
            falls apart into joint groups as one block (:mod:`.separable`); ``False``:
            always the whole hierarchy in one call.
        settings: DAQP settings (``primal_tol``, ``iter_limit``, ...), passed untouched.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        SolverFailure: DAQP's exit flag is not a success (1 or 2).
        InfeasibleLimits: it failed and the hard rows alone are infeasible (a linear
            program decides; DAQP's hierarchical exit flag 3 covers both this and an
            iteration limit).
    """
    if type(damping) is not float or damping != 0.0:
        _refuse_damping(damping)
    if reduce and exact:
        dq = grouped_first(
            hierarchy,
            GUESS,
            lambda: _separable(hierarchy, settings),
            lambda: _solve_reduced(hierarchy, settings, reuse),
        )
        if dq is not None:
            return dq
    dq = _solve_whole(hierarchy, settings, reuse, exact)
    if reduce and exact and hierarchy.workspace is not None:
        # The next step eliminates the levels met at this answer (the hard rows' excess
        # only asked for when all but the last are: rarely, where level 1 was not met).
        remember(hierarchy, next_guess(hierarchy, dq, 0), GUESS)
    return dq


def _polished_last(
    hierarchy: Hierarchy, lay: Layout, dq: np.ndarray, settings: dict[str, Any], reuse: bool
) -> np.ndarray:
    """The polished answer ``dq``, its last level solved on the optima above it when the
    polish left every level above the last met (:func:`_exact_last`, whatever DAQP's
    objective was: the polish holds DAQP's working set, which the levels' bias picked, and
    the last level is exact only on the right one). On ``tests/solve/test_hdaqp_exact.py``'s
    free-base problems DAQP left level 1 at 3.6e-9, its polish met it (6e-16) and left the
    posture at 0.0778 where 0.0648 is reachable."""
    if len(hierarchy.levels) > 1 and _met_above_last(hierarchy, dq):
        return _exact_last(hierarchy, lay, dq, settings, reuse)
    return dq


def _exact_last(
    hierarchy: Hierarchy,
    lay: Layout,
    dq: np.ndarray,
    settings: dict[str, Any],
    reuse: bool,
) -> np.ndarray:
    """DAQP's (or the polish's) answer ``dq`` (within the limits, every level above the
    last met), its last level solved exactly on their optima: the reduction's solve of the
    last level (:func:`_eliminated`), kept if it is within the limits and
    lexicographically no worse (:func:`_compare`); ``dq`` when the last level is met, or
    that solve fails.

    DAQP trades a soft last level against the minimum norm, by about ``rho_soft |dq|``
    over its curvature, and may pick its working set with that bias, which a polish that
    holds it cannot undo: on the floating-base model of
    ``tests/data/floating_last_level.npz`` (velocity limits on a few dofs, the free base
    moving 142 in the step) DAQP left the posture at 2.7e-4 and its polish at 1.5e-4,
    where this solve reaches 3e-16. A last level that is DAQP's objective is no better
    off: the soft levels above it are met only to DAQP's ``rho_soft`` there, and the
    objective's working set is picked on that. On Menagerie's unitree_h1
    (``tests/data/h1_objective_set.npz``, the robot benchmark's kept hierarchy one step
    after its hands were held back: the hands and the posture on the freedom the feet
    leave) DAQP met the hands to 5e-15 and left the posture 7.6e-10 above its optimum
    with two bounds it should hold free, the step 5.9e-8 from quadprog's and pyqpmad's
    cascades (which agree to 1e-17); 14 of 496 such H1 steps were off by more than
    1e-11. Solving it again costs nothing measurable (per step, both ways on the same
    states: unitree_h1 and unitree_g1 within 1 %, the mean equal).
    """
    levels = hierarchy.levels
    if len(levels) == 1:
        return dq
    last = levels[-1]
    scale = max(1.0, float(last.b @ last.b) + float(last.d @ last.d))
    if _level_value(last, dq) <= MET_TOL * MET_TOL * scale:
        return dq
    x0, basis = leading_optimum(levels[:-1], memo=_memo(hierarchy))
    found = _eliminated(hierarchy, len(levels) - 1, x0, basis, settings, reuse, feasible=True)
    if found is None or _compare(hierarchy, found[0], dq) > 0:
        return dq
    return found[0]


def _solve_reduced(
    hierarchy: Hierarchy, settings: dict[str, Any], reuse: bool
) -> np.ndarray | None:
    """The step with the first ``j`` levels eliminated (:mod:`.hdaqp_reduce`, by
    :func:`~.elimination.solve_eliminated`), or None: nothing to eliminate, or the
    eliminated levels' optima miss the hard rows (the caller then solves the whole
    hierarchy). A one-off hierarchy (a functional call, no last step to guess from) is
    not tried again with one level fewer, nor at all where the eliminated levels'
    minimum-norm optimum misses the hard rows: on Menagerie's aloha, whose first gripper
    is often held back by the velocity limit, the attempts that fail cost more than the
    ones that succeed save (the functional ``solve_ik`` 10 % faster there without them)."""
    return solve_eliminated(
        hierarchy,
        GUESS,
        lambda depth, x0, basis: _eliminated(hierarchy, depth, x0, basis, settings, reuse),
        lambda dq: _worst(hierarchy, dq),
        POLISH_FEASIBLE_TOL,
        memo=_memo(hierarchy),
        retry_one_off=False,
        direct=lambda: _stacked(hierarchy, settings),
    )


#: The workspace key of the closed form's record of which QRs did not prove the rank.
RANK_MEMO = "hdaqp_rank"


def _memo(hierarchy: Hierarchy) -> dict[Any, int] | None:
    """A kept hierarchy's record for :func:`~.closed_form.leading_optimum` (None: one-off)."""
    space = hierarchy.workspace
    return None if space is None else space.setdefault(RANK_MEMO, {})


def _eliminated(
    hierarchy: Hierarchy,
    depth: int,
    x0: np.ndarray | None,
    basis: np.ndarray | None,
    settings: dict[str, Any],
    reuse: bool,
    feasible: bool = False,
) -> tuple[np.ndarray, float] | None:
    """The step with levels ``1..depth`` eliminated (their optima ``x0 + basis z``) and
    its largest hard-row excess (:func:`_worst`), or None when those optima miss the hard
    rows (or nothing is eliminated). ``feasible``: those optima are known to meet the
    hard rows (a one-off hierarchy is then tried even where ``x0`` misses them)."""
    if depth == 0 or basis is None:  # no level with rows yet: nothing to eliminate
        return None
    if x0 is None:
        x0 = np.zeros(hierarchy.nv)
    if not basis.shape[1]:  # no freedom left: the optimum of levels 1..j, if feasible
        dq = x0
    elif basis.shape[1] == 1 and not any(lv.C.shape[0] for lv in hierarchy.levels[depth:]):
        one = one_direction_step(hierarchy, depth, x0, basis[:, 0])  # exact, no DAQP call
        if one is None:
            return None
        dq = one
    elif (
        not feasible and hierarchy.workspace is None and _worst(hierarchy, x0) > POLISH_FEASIBLE_TOL
    ):
        # A one-off problem has no last step to guess from: where even the eliminated
        # levels' minimum-norm optimum misses the hard rows (a gripper at its velocity
        # limit), the attempt would mostly fail; the whole hierarchy at once (a guess
        # only, as the cascade's: the answer is the same).
        return None
    else:
        last = depth == len(hierarchy.levels) - 1
        qp = last_level_qp(hierarchy, x0, basis) if last else None
        if qp is not None:
            z = _solve_qp(hierarchy, qp, settings, reuse)
        else:
            z = _attempt(reduced(hierarchy, depth, x0, basis), settings, reuse)
        if z is None:
            return None
        dq = x0 + basis @ z
    worst = _worst(hierarchy, dq)
    return (dq, worst) if worst <= POLISH_FEASIBLE_TOL else None


#: The workspace key of the DAQP models of the last level's plain QPs (by shape).
QP_MODELS = "hdaqp_qp"


def _solve_qp(
    hierarchy: Hierarchy,
    qp: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    settings: dict[str, Any],
    reuse: bool,
) -> np.ndarray | None:
    """DAQP's optimum of the plain QP of :func:`~.hdaqp_reduce.last_level_qp`, or None
    when it does not succeed. A kept hierarchy reuses one ``daqp.Model`` per shape."""
    hess, f, a, bu, bl = qp
    plain = _plain(settings)
    space = hierarchy.workspace
    try:
        if reuse and space is not None and plain.keys() <= _MODEL_SETTINGS:
            models: dict[tuple[int, int], Any] = space.setdefault(QP_MODELS, {})
            key = a.shape
            model = models.get(key)
            if model is None:  # (a warm update needs no senses: all rows inequalities)
                model = daqp.Model()
                setup = model.setup(hess, f, a, bu, bl, np.zeros(bu.size, dtype=np.int32))
                flag = int(setup[0] if isinstance(setup, tuple) else setup)
                if flag < 0:
                    return None
                if plain:
                    current = model.settings
                    current.update(plain)
                    model.settings = current
                models[key] = model
            else:
                model.update(H=hess, f=f, A=a, bupper=bu, blower=bl)
            x, _, flag, _ = model.solve()
            if int(flag) not in SUCCESS:
                del models[key]  # a failed workspace is rebuilt (module notes)
                return None
        else:
            sense = np.zeros(bu.size, dtype=np.int32)
            x, _, flag, _ = daqp.solve(hess, f, a, bu, bl, sense, **plain)
            if int(flag) not in SUCCESS:
                return None
    except (TypeError, ValueError, RuntimeError):
        return None
    return np.array(x, dtype=float)


def _plain(settings: dict[str, Any]) -> dict[str, Any]:
    """``settings`` for a plain QP (no soft level): without ``rho_soft``."""
    return {k: v for k, v in settings.items() if k != "rho_soft"} if settings else settings


def _stacked(
    hierarchy: Hierarchy, settings: dict[str, Any]
) -> tuple[np.ndarray, float | None] | Literal[False] | None:
    """The step of :func:`~.stacked.stacked_step` (every level but the last eliminated, as
    equality rows in one QP on ``dq``) and its hard-row excess; None and False as there;
    False also where the answer uses more slack than :data:`POLISH_FEASIBLE_TOL` (then
    the factored way, :func:`_eliminated`, is taken)."""
    dq = stacked_step(hierarchy, _plain(settings))
    if dq is None or dq is False:
        return dq
    worst = _worst(hierarchy, dq)
    return (dq, worst) if worst <= POLISH_FEASIBLE_TOL else False


def _separable(hierarchy: Hierarchy, settings: dict[str, Any]) -> np.ndarray | None:
    """:func:`~.separable.separable_step` with DAQP's box QP (:func:`_box_qp`)."""
    return separable_step(hierarchy, lambda *qp: _box_qp(qp, settings), POLISH_FEASIBLE_TOL)


def _box_qp(qp: tuple[np.ndarray, ...], settings: dict[str, Any]) -> np.ndarray | None:
    """:func:`~.cascade_qp.daqp_box` (a plain QP, no soft level: ``settings`` without
    ``rho_soft``): the box QP of :func:`~.separable.separable_step`."""
    return daqp_box(qp, _plain(settings))


def _attempt(hierarchy: Hierarchy, settings: dict[str, Any], reuse: bool) -> np.ndarray | None:
    """DAQP's answer for a reduced hierarchy, refined as :func:`_solve_whole`'s; None
    when DAQP does not succeed (infeasible: the eliminated levels' optima miss the hard
    rows), without the retries of the whole solve."""
    lay = fill(hierarchy)
    warm = reuse and hierarchy.workspace is not None and settings.keys() <= _MODEL_SETTINGS
    try:
        x, flag = _solve_with_model(lay, settings) if warm else _solve_cold(lay, settings)
    except (TypeError, ValueError, RuntimeError):
        lay.model = None
        return None
    if flag not in SUCCESS:
        lay.model = None  # a failed workspace is rebuilt (module notes)
        return None
    return _refine(hierarchy, lay, np.array(x[: hierarchy.nv], dtype=float), settings, reuse)


def _solve_whole(
    hierarchy: Hierarchy, settings: dict[str, Any], reuse: bool, exact: bool
) -> np.ndarray:
    """One DAQP solve of the whole hierarchy, with the retries of the module notes."""
    lay = fill(hierarchy)
    # A one-off hierarchy (no workspace) keeps no model: one fresh daqp.solve (the same
    # numbers as a fresh daqp.Model, measured bit for bit, and 15-25 us cheaper).
    warm = reuse and hierarchy.workspace is not None and settings.keys() <= _MODEL_SETTINGS
    try:
        if warm:
            x, flag = _solve_with_model(lay, settings)
            if flag not in SUCCESS:
                # The reused workspace starts from the last working set: retry cold
                # (and build a fresh workspace next time) before calling it a failure.
                lay.model = None
                x, flag = _solve_cold(lay, settings)
        else:
            x, flag = _solve_cold(lay, settings)
        retried = flag == CONSTRAINED_POINT
        stopped = [np.array(x[: hierarchy.nv], dtype=float)] if retried else []
        for rho in RETRY_RHO_SOFTS if retried else ():
            if flag != CONSTRAINED_POINT:
                break
            if settings.get("rho_soft") == rho:
                continue
            # A level's inner solve failed: again, the soft levels weighted apart.
            x, flag = _solve_cold(lay, {**settings, "rho_soft": rho})
            if flag == CONSTRAINED_POINT:
                stopped.append(np.array(x[: hierarchy.nv], dtype=float))
    except (TypeError, ValueError, RuntimeError) as exc:
        raise SolverFailure("hdaqp", None, f"{type(exc).__name__}: {exc}", lift(hierarchy)) from exc
    if flag == CONSTRAINED_POINT and exact and "iter_limit" not in settings:
        rescued = _rescue(hierarchy, lay, stopped, settings, reuse)
        if rescued is not None:
            return rescued
    if flag not in SUCCESS:
        if hierarchy.G.shape[0]:
            check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
        raise SolverFailure("hdaqp", None, flag_message(flag, warm, retried), lift(hierarchy))
    dq = np.array(x[: hierarchy.nv], dtype=float)  # a copy: the workspace is reused
    return _refine(hierarchy, lay, dq, settings, reuse) if exact else dq


def _rescue(
    hierarchy: Hierarchy,
    lay: Layout,
    stopped: list[np.ndarray],
    settings: dict[str, Any],
    reuse: bool,
) -> np.ndarray | None:
    """The answer from the points where DAQP stopped at flag 3 (``stopped``, in the order
    of its tries), or None: the polish of the first within the hard rows that it proves
    the lexicographic optimum (:func:`polish`, ``proved_only``), its last level then
    solved on the optima above (:func:`_polished_last`). Not where the caller limited
    DAQP's iterations (``iter_limit``: that flag is the answer asked for).

    On a fuzzed unitree_g1 step (``tests/data/g1_flag3.npz``) DAQP stopped at flag 3 at
    every ``rho_soft`` from 1e-10 to 1e-5, and the default solver fell back to quadprog's
    cascade, whose regularization left the palms 5.9e-10 above their optimum and the step
    0.029 rad from it; DAQP's point at 1e-8 is within the limits and its polish is the
    optimum a kept ``IKSolver`` reaches (equal to 10 digits at every level)."""
    for dq in stopped:
        if _worst(hierarchy, dq) <= POLISH_FEASIBLE_TOL:
            better = polish(hierarchy, dq, proved_only=True)
            if better is not None:
                return _polished_last(hierarchy, lay, better, settings, reuse)
    return None


#: A level above the last whose residual norm is still between :data:`BIAS_FLOOR` and this
#: (both times ``max(1, |b|)``) after the polish is suspected of carrying DAQP's
#: ``rho_soft`` bias in its working set, which a polish holding it keeps (the one that
#: lets rows go, :func:`_release`, now meets these steps itself). Menagerie's unitree_h1
#: (``tests/data/h1_bias_set.npz``): at the table's 1e-8 DAQP held 9 dofs and left the
#: feet and CoM at 7.9e-8, a polish holding that set at 4.7e-8; at 1e-9 to 1e-11 the set
#: is right and the polish meets them (1.8e-17), as quadprog's cascade does. A level held
#: back for real is far above this (a gripper blocked by the velocity limit: 1e-3 to 1).
BIAS_SUSPECT = 1e-6
#: ... and above this: a level met to round-off (1e-17 on the robots) is not suspected;
#: one at 7e-11 (below :data:`MET_TOL`, a functional unitree_h1 step) is.
BIAS_FLOOR = 1e-12
#: The ``rho_soft`` values of the further solves of a suspected answer (:func:`_refine`),
#: in order: on ``tests/data/h1_bias_flag3.npz`` DAQP stops at flag 3 at 1e-10 and 1e-9
#: and succeeds at 1e-11 (then the polish meets the feet and CoM, 4e-17, where the
#: table's 1e-8 left them at 9.7e-8).
BIAS_RETRY_RHOS = (1e-10, 1e-11, 1e-9)


def _refine(
    hierarchy: Hierarchy, lay: Layout, dq: np.ndarray, settings: dict[str, Any], reuse: bool
) -> np.ndarray:
    """DAQP's answer made exact (:func:`_refine_once`); where a level above the last is
    then nearly met but not met (:data:`BIAS_SUSPECT`), DAQP again from a cold start at
    the first ``rho_soft`` of :data:`BIAS_RETRY_RHOS` where it succeeds, polished, and
    kept if it is lexicographically better (:func:`_compare`). ``reuse``: as
    :func:`solve_hdaqp`'s (for :func:`_exact_last`)."""
    best = _refine_once(hierarchy, lay, dq, settings, reuse)
    if not _nearly_met(hierarchy, best):
        return best
    for rho in BIAS_RETRY_RHOS:
        again = _polished_at(hierarchy, lay, settings, rho)
        if again is None:
            continue  # DAQP stopped (flag 3) or ended over the limits: the next rho_soft
        return again if _compare(hierarchy, again, best) < 0 else best
    return best


def _polished_at(
    hierarchy: Hierarchy, lay: Layout, settings: dict[str, Any], rho: float
) -> np.ndarray | None:
    """DAQP's cold answer at ``rho_soft = rho``, polished (or as is when the polish finds
    nothing better and it is within the limits); None when DAQP does not succeed or the
    answer is over a hard row by more than :data:`ACTIVE_TOL`."""
    x, flag = _solve_cold(lay, {**settings, "rho_soft": rho})
    if flag not in SUCCESS:
        return None
    again = np.array(x[: hierarchy.nv], dtype=float)
    worst = _worst(hierarchy, again)
    if worst > ACTIVE_TOL:
        return None
    values: list[float] = []
    _met_above_last(hierarchy, again, values)
    polished = polish(hierarchy, again, values, incumbent=worst <= POLISH_FEASIBLE_TOL)
    if polished is not None:
        return polished
    return again if worst <= POLISH_FEASIBLE_TOL else None


def _nearly_met(hierarchy: Hierarchy, dq: np.ndarray) -> bool:
    """Whether a level above the last (a single level: that one) has a residual norm in
    ``(BIAS_FLOOR, BIAS_SUSPECT]`` times ``max(1, |b|)`` (as :func:`_met_above_last`
    scales)."""
    levels = hierarchy.levels
    for lv in levels[:-1] if len(levels) > 1 else levels:
        value = _level_value(lv, dq)
        scale = max(1.0, float(lv.b @ lv.b) + float(lv.d @ lv.d))
        if BIAS_FLOOR * BIAS_FLOOR * scale < value <= BIAS_SUSPECT * BIAS_SUSPECT * scale:
            return True
    return False


def _compare(
    hierarchy: Hierarchy, new: np.ndarray, old: np.ndarray, known: list[float] | tuple = ()
) -> int:
    """-1 when ``new`` (the exact candidate: a polish, a solve on the optima above) is
    lexicographically better than ``old``, 1 when worse, 0 when they tie: level by level,
    the first where ``new`` is better by more than round-off (:data:`CANDIDATE_GAIN` of the
    level's scale, :func:`tie`) or worse by more than the tie (:data:`POLISH_TIE` of it)
    decides. A gain of the step over a hard row by more than :data:`EXCESS_ROUND` is no
    gain against one within them, nor, both over, within ``|A_k|`` times its excess.
    ``known``: the squared residuals of ``old``'s first levels when already computed
    (:func:`_level_value`).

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
        before = math.sqrt(known[k] if k < len(known) else _level_value(lv, old))
        after = math.sqrt(_level_value(lv, new))
        gap = after - before
        eps, norm_a = tie(lv, size)
        if -eps * (CANDIDATE_GAIN / POLISH_TIE) <= gap <= eps:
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
    """``dq``'s largest hard-row excess (:func:`_worst`), kept in ``known`` under ``key``."""
    if key not in known:
        known[key] = _worst(hierarchy, dq)
    return known[key]


def tie(lv: Level, size: float) -> tuple[float, float]:
    """``(eps, |A_k|)``: residual norms of level ``lv`` within ``eps`` of each other count
    as equal, :data:`POLISH_TIE` times the scale of their round-off, ``|A_k|_F size +
    |b_k|`` (``size`` the larger step norm; ``A_k`` and ``b_k`` with the inequality rows)."""
    norm_a = math.sqrt(float(np.vdot(lv.A, lv.A)) + float(np.vdot(lv.C, lv.C)))
    norm_b = math.sqrt(float(lv.b @ lv.b) + float(lv.d @ lv.d))
    return POLISH_TIE * (norm_a * size + norm_b), norm_a


def _refine_once(
    hierarchy: Hierarchy,
    lay: Layout,
    dq: np.ndarray,
    settings: dict[str, Any],
    reuse: bool = True,
) -> np.ndarray:
    """DAQP's answer made exact: polished (:func:`polish`) unless every level above the
    last is met (then the last level is solved on their optima, :func:`_exact_last`)
    or the problem had no soft level (the last level as the objective of a plain QP);
    solved again at DAQP's ``rho_soft`` first if it is over the limits by more
    than DAQP's tolerance on a row (:data:`ACTIVE_TOL`: the polish holds such a row), or
    over them by less and the polish's first round does not meet them either (an answer
    over the limits is no incumbent, see :func:`polish`)."""
    worst = _worst(hierarchy, dq)
    if len(lay.breaks) == 1 and lay.f is not None and worst <= POLISH_FEASIBLE_TOL:
        return dq  # a plain QP: DAQP's optimum carries no soft levels' bias
    if worst <= ACTIVE_TOL:
        values: list[float] = []
        feasible = worst <= POLISH_FEASIBLE_TOL
        if feasible and _met_above_last(hierarchy, dq, values):
            return _exact_last(hierarchy, lay, dq, settings, reuse)
        better = polish(hierarchy, dq, values, incumbent=feasible)
        if better is not None:
            return _polished_last(hierarchy, lay, better, settings, reuse)
        if feasible:
            return dq
    if settings.get("rho_soft") != DAQP_RHO_SOFT:
        # Over the limits: DAQP at a small rho_soft is worse conditioned (5.3e-8 over the
        # box on a 20-link arm at 1e-8, cold as warm; 1.8e-10 at 1e-6). Once more at
        # DAQP's own rho_soft, then the polish removes that one's bias.
        x_def, flag_def = _solve_cold(lay, {**settings, "rho_soft": DAQP_RHO_SOFT})
        if flag_def in SUCCESS:
            dq = np.array(x_def[: hierarchy.nv], dtype=float)
    values = []
    if not _met_above_last(hierarchy, dq, values):
        better = polish(hierarchy, dq, values)
        if better is not None:
            return _polished_last(hierarchy, lay, better, settings, reuse)
    elif _worst(hierarchy, dq) <= POLISH_FEASIBLE_TOL:
        return _exact_last(hierarchy, lay, dq, settings, reuse)
    return dq


def _solve_cold(lay: Layout, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
    """One fresh ``daqp.solve`` of the layout (no workspace, no warm start)."""
    x, _, flag, _ = daqp.solve(
        lay.H, lay.f, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks, **settings
    )
    return x, int(flag)


#: The settings a ``daqp.Model`` takes (others go to ``daqp.solve``, without reuse).
_MODEL_SETTINGS = frozenset(daqp.Model().settings)


def _solve_with_model(lay: Layout, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
    """Solve through the layout's ``daqp.Model``: set up once, then updated in place.

    Measured (benchmarks/step_time.py sizes): update + solve 3.7 us against 5.7 us for
    ``daqp.solve`` on planar3, 7.8 against 9.8 us on arm7. The workspace warm-starts
    from the previous active set; the optimum (unique: ``H = I``) does not change.
    """
    model = lay.model
    if model is None or lay.model_settings != settings:
        model = daqp.Model()
        setup = model.setup(lay.H, lay.f, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks)
        flag = int(setup[0] if isinstance(setup, tuple) else setup)
        if flag < 0:  # not set up (e.g. -6, an overdetermined initial working set)
            lay.model = None
            return np.zeros(lay.n), flag
        if settings:
            current = model.settings
            current.update(settings)
            model.settings = current
        lay.model, lay.model_settings, lay.h_changed = model, dict(settings), False
    elif lay.f is None:
        model.update(A=lay.a, bupper=lay.bu, blower=lay.bl)
    elif lay.h_changed:
        model.update(H=lay.H, f=lay.f, A=lay.a, bupper=lay.bu, blower=lay.bl)
        lay.h_changed = False
    else:
        model.update(f=lay.f, A=lay.a, bupper=lay.bu, blower=lay.bl)
    x, _, flag, _ = model.solve()
    return x, int(flag)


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
#: comparison (:func:`_compare`); so does a gap up to ``|A_k|`` times the better step's
#: excess over a hard row (what that excess may buy). 1e-9, then 1e-11 relative above 1
#: were too loose: on unitree_h1 without limits DAQP kept level 1 1.7e-10 above the
#: optimum (a level of smallest singular value 2e-4) for a better level 2, its answer tied
#: and was kept, 4.6e-7 from the closed form's (5.4e-8 at 1e-11); on kuka_iiwa_14
#: (``tests/data/iiwa_tie.npz``, a warm DAQP answer) 1e-11 let level 1, held back by the
#: limits at 3.8e-3, stay 8.3e-12 above its optimum for 2.6e-11 of posture, where the
#: polish (and every cascade) reaches the optimum.
POLISH_TIE = 1e-12

#: :func:`_compare`'s exact candidate (a polish, a solve on the optima above) better than
#: the incumbent by more than this, relative to the scale of :data:`POLISH_TIE`, is better:
#: the residual norms carry about ``n eps`` of round-off (4.8e-15 on 43 dofs). The
#: incumbent (DAQP's answer, biased by its ``rho_soft``) must be better by the tie. On
#: Menagerie's aloha (``tests/data/aloha_tie_trade.npz``) the candidate was better at the
#: second gripper by 1.3e-13 of the scale, which the tie (1e-12) called equal.
CANDIDATE_GAIN = 1e-14

#: A step over a hard row by more than this [rad, or the row's units] is outside the limits
#: by more than round-off: its gains against a step within them are no gains
#: (:func:`_compare`). A polished step holds its active rows as equalities, to round-off:
#: up to 1.8e-14 on the random general rows of ``tests/solve/test_hdaqp_polish.py`` (norms
#: about 3), 1e-16 on the robots' box. On Menagerie's aloha
#: (``tests/data/aloha_excess_trade.npz``) DAQP's answer, 6.3e-12 over a velocity limit,
#: was better than the polish's point by 2.9e-13 at the second gripper and 6.5e-11 of
#: posture. ``|A_k|`` times the excess (the allowance before) tied the first (1.6e-11) and
#: not the second (2.5e-11): it was kept, 3.8e-10 from quadprog's and pyqpmad's cascades,
#: which the polish's point meets to 4e-16.
EXCESS_ROUND = 1e-13


# MET_TOL (elimination.py, 1e-10): a level whose residual norm is at most this (times
# max(1, |b|)) counts as met; when every level above the last is, DAQP's answer is kept
# without a polish.


def _met_above_last(
    hierarchy: Hierarchy, dq: np.ndarray, values: list[float] | None = None
) -> bool:
    """Whether every level but the last (a single level: that one) is met at ``dq`` (to
    :data:`MET_TOL`); ``values`` (a list) gets the squared residual (:func:`_level_value`)
    of each level looked at, in order (what :func:`polish` compares with).

    Then no soft level trades its residual against a lower one (the bias the polish
    removes): DAQP's answer is exact up to its tolerances, the polish is skipped. The
    last level is exact where DAQP had it as its objective; as a soft level it trades
    its residual against the minimum norm, and :func:`_exact_last` solves it again. A
    single unmet level is polished: its bias against the hard rows was 2.2e-6 on
    unitree_h1 at ``rho_soft`` 1e-6 (``tests/data/h1_bench_leak.npz``, level 1 alone).
    """
    levels = hierarchy.levels
    for lv in levels[:-1] if len(levels) > 1 else levels:
        r = lv.A @ dq
        r -= lv.b
        total = float(r @ r)
        scale = float(lv.b @ lv.b)
        if lv.C.shape[0]:
            c = lv.C @ dq
            c -= lv.d
            np.maximum(c, 0.0, out=c)
            total += float(c @ c)
            scale += float(lv.d @ lv.d)
        if values is not None:
            values.append(total)
        if total > MET_TOL * MET_TOL * max(1.0, scale):
            return False
    return True


def _worst(hierarchy: Hierarchy, dq: np.ndarray) -> float:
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


def _level_value(lv: Level, dq: np.ndarray) -> float:
    """``|A dq - b|^2 + |max(C dq - d, 0)|^2`` of one level."""
    r = lv.A @ dq
    r -= lv.b
    if not lv.C.shape[0]:  # no inequality rows: |max(...)|^2 is 0.0, adding it changes nothing
        return float(r @ r)
    s = lv.C @ dq
    s -= lv.d
    np.maximum(s, 0.0, out=s)
    return float(r @ r + s @ s)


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
#: blocks again and is not let go twice for that level).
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
    done: set[tuple[int, str, int]],
) -> tuple[tuple[int, str, int] | None, bool]:
    """The held row to let go at the polished point ``p``, as ``(level, kind, index)``, or
    None, and whether ``p`` is then proved the lexicographic optimum (every level tested,
    every multiplier of the right sign; not where one was not determined, a row of the
    wrong sign was let go before, or a level's inequality row is at its bound). The row:
    at the first level not met at ``p`` that gains by letting one go, the one whose
    multiplier has the wrongest sign (:func:`_signed`, :func:`_wrongest`), not let go before
    for that level (``done``: a row let go for level 1 that blocked again may be let go for
    level 2, where level 1 is met; on a unitree_h1 step of a fuzz run the feet and CoM had
    had dofs 16 and 23 let go, the wrists then needed them let go again, and level 2 stayed
    1.5 % above its optimum).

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
    :data:`CANDIDATE_GAIN` times ``|A_k|_F |p| + |b_k|`` (as :func:`_compare` reads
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
            if low < -limit_go:  # a row of the wrong sign (usually none)
                done_k = {(kind, j) for level, kind, j in done if level == k}
                pick = _wrongest(lam_g, rows_g, lam_b, limit_go, done_k)
                if pick is not None:
                    return (k, *pick), False
                certain = False  # that row was let go before for this level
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
    gram = g_rows @ g_rows.T
    norms = np.sqrt(gram.diagonal())
    near = gram > (1.0 - 1e-14) * np.multiply.outer(norms, norms)
    if np.count_nonzero(near) == np.count_nonzero(near.diagonal()):  # usually
        return rows, g_rows
    np.fill_diagonal(near, False)
    keep = [j for j in range(rows.size) if not near[:j, j].any()]
    return rows[keep], g_rows[keep]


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
    rows with most of its arm held."""
    nv, ng = grad.size, 0 if g_rows is None else g_rows.shape[0]
    top = float(np.maximum.reduce(np.abs(grad))) if nv else 0.0
    if not top > 0.0:
        return np.zeros(ng), np.zeros(nv), 0.0, 0.0  # at its own optimum: every multiplier 0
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
        most = _maximin(np.concatenate([lam_g, lam_b]), slope)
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


def _maximin(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a + b w`` at the ``w`` that maximizes its smallest entry (a one-dimensional linear
    program), entries that can be made as large as wished (``w`` unbounded that way) +inf.

    The smallest entry is concave, piecewise linear in ``w``; its maximum is the smallest
    over the pairs of a rising and a falling entry of where they cross (and no more than
    the flat entries, slope within 1e-8 of the largest slope: a held row the free direction
    does not reach). Tested against scipy's ``linprog`` (``tests/solve/test_hdaqp_polish.py``)."""
    tol = 1e-8 * float(np.abs(b).max()) if b.size else 0.0
    rise, fall = b > tol, b < -tol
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
#: from :data:`RANK_MEMO`: the polish factors the free dofs' columns, another matrix).
POLISH_MEMO = "hdaqp_polish_rank"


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
    A primal active-set step then moves toward that point as far as the hard rows allow;
    the row that blocks joins the active set and the levels are solved again, at most
    :data:`POLISH_ROUNDS` times. At a point within the limits, a held row whose
    multiplier at a level not met has the wrong sign is let go (:func:`_release`, each
    row once per level) and the steps go on from there. Where every multiplier then has
    the right sign the point is proved the lexicographic optimum and kept; else it is
    kept only if it is no worse than DAQP's answer. The proof decides where a comparison
    cannot: the residual of a level at its optimum is flat to first order, so a step off
    it by ``d`` changes it by ``|A d|^2``; on a fuzzed unitree_h1 step a kept
    ``IKSolver``'s DAQP answer, 2e-9 rad from the optimum, tied the wrists to 1e-17 and
    bought 3e-9 of posture, and was kept over the optimum (which the cascades give).

    **Cost.** Each round is one pass of the closed form's recursion on ``(A, b)`` blocks
    (:func:`~diffik.solve.backends.closed_form.blocks_optimum`: no ``Level`` or
    ``Hierarchy`` built, the held dofs' columns taken only for the levels it reaches, none
    after the freedom is used up); the residuals of ``dq`` that :func:`_met_above_last`
    computed are not computed again. Measured against the previous implementation, in one
    process, interleaved, on the steps captured at its calls (``_met_above_last`` and the
    polish, as :func:`_refine` calls them): arm7 (benchmarks/step_time.py, one dof held)
    118 against 71 us; arm7 with pose, posture and damping 94 against 65 us; the reduced
    problems of Menagerie's unitree_h1 and unitree_g1 toward random hand goals 121 against
    96 and 161 against 134 us. What is left is mostly LAPACK's factorizations (on G1 the
    pivoted QR and its condition estimate of the 24 active rows in 28 dims, then an SVD)
    and numpy's per-call overhead, about 0.5 us for each of the few dozen small operations.

    Args:
        hierarchy: the problem.
        dq: (nv,) DAQP's answer.
        values: the squared residuals (:func:`_level_value`) of the first levels at ``dq``
            if already computed (:func:`_met_above_last`), else None.
        incumbent: whether ``dq`` is within the hard rows (to :data:`POLISH_FEASIBLE_TOL`)
            and so an answer to compare with. ``False`` (DAQP's answer over a row by more
            than that, within its own tolerance :data:`ACTIVE_TOL`): its residuals are
            bought with the excess (on unitree_g1, 1e-10 of posture for 2.6e-10 rad over
            a velocity limit), so no comparison is made; the first round's point is kept
            if it meets every hard row (then it is the exact optimum on DAQP's own working
            set), else None.
        proved_only: return the step only if the last test of its multipliers proved it
            the lexicographic optimum (:func:`_release`): the rescue of a DAQP solve that
            stopped at flag 3 (:func:`_solve_whole`), whose point is no answer of its own.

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
    released: set[tuple[int, str, int]] = set()  # let go once per level (no cycling)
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
            released.add(row)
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
    return None if _compare(hierarchy, p, dq, () if values is None else values) > 0 else p


def _refuse_damping(damping: Any) -> None:
    """InvalidInput for any ``damping`` but 0 (a bad value, or one this backend cannot
    honour: module notes)."""
    damping = check_scalar(damping, "damping", "finite and >= 0", nonneg=True)
    if damping != 0.0:
        raise InvalidInput(
            f"the hdaqp backend cannot damp a level (damping={damping!r}): "
            "use the cascade (any qpsolvers name) or closed-form for damping > 0"
        )


def check_options(solver: str, options: dict[str, Any]) -> None:
    """hdaqp's options (:func:`diffik.solve.registry.check_options`): its own keywords
    (``damping`` 0, the switches booleans), and DAQP settings by name, then their values
    by one DAQP call on a one-variable QP with them over the tabled ones."""
    if "damping" in options:
        _refuse_damping(options["damping"])
    settings = solver_settings(solve_hdaqp, options)
    unknown = sorted(settings.keys() - DAQP_SETTINGS)
    if unknown:
        own = ", ".join(sorted(own_keywords(solve_hdaqp)))
        raise InvalidInput(
            f"solver {solver!r} does not take the options {unknown}: expected its own "
            f"({own}) or DAQP's settings ({', '.join(sorted(DAQP_SETTINGS))})"
        )
    if settings:  # a failed solve is the solver's (an iteration cap), not an input error
        tabled = solver_settings(solve_hdaqp, SOLVERS[solver].settings)
        one = np.ones(1)
        sense = np.zeros(1, dtype=np.int32)
        try:
            daqp_call(np.eye(1), -2.0 * one, np.eye(1), one, -one, sense, {**tabled, **settings})
        except (TypeError, ValueError, OverflowError) as exc:
            raise InvalidInput(
                f"solver {solver!r} does not take the options {sorted(settings)}: {exc}"
            ) from None


register("hdaqp", solve_hdaqp, check_options)
