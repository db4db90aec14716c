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
- :func:`polish` (:mod:`.hdaqp_polish`, with the test of its multipliers and the comparison
  of candidates): from DAQP's answer, the exact lexicographic optimum of its working set
  (the null-space recursion), with primal active-set steps when a bound blocks, kept only if
  it is proved optimal, or feasible and lexicographically no worse. Skipped when every level
  above the last is met (:func:`_met_above_last`: nothing to trade; a soft last level is
  then solved on their optima, below). Measured over the four robots' benchmark runs (5 x
  180 steps each): level-1 drift <= 1e-10 on every robot (H1 9.9e-11, aloha 4.6e-11, G1
  5.0e-11, iiwa 1.2e-17), 0 failed steps; the ALOHA LookAtTask levels of
  ``tests/tasks/test_mink_tasks.py`` now within the tolerance 1e-7. ``exact=False`` returns
  DAQP's answer as is.
- the polish lets go of a held row where a level not met gains by it
  (:func:`~.hdaqp_polish._release`: every level in turn, the rows a level above needs kept
  held; until the fifteenth session of issue 11 only the first level not met, and the dofs
  no level above touches, were tested), and proves its answer optimal where every multiplier
  has the right sign. Before rows were let go, a working set that the bias made wrong
  stayed: on a unitree_h1 step of the functional ``solve_ik``
  (``tests/data/h1_bias_set.npz``) the feet and CoM were left at 4.7e-8. A level above the
  last left nearly met but not met (between :data:`~.hdaqp_polish.BIAS_FLOOR` and
  :data:`BIAS_SUSPECT`, :func:`~.hdaqp_polish.nearly_met`) is therefore solved again,
  cold, at the smaller ``rho_soft`` values of
  :data:`BIAS_RETRY_RHOS` (the first where DAQP succeeds), and the better refined answer
  kept (there: 1.8e-17, as quadprog's cascade). Over 3 benchmark runs of each of the four
  robots it triggered on 17 of about 640 refinements (16 on aloha) and improved 4 (aloha's
  level 1 from 1e-11 to 1e-15 and below).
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

from typing import Any, Literal

import daqp
import numpy as np

from ...exceptions import InvalidInput, SolverFailure
from ...hqp.conflicts import check_feasible
from ...hqp.problem import Hierarchy
from ...validate import check_scalar
from ..registry import SOLVERS, own_keywords, register, solver_settings
from .cascade_qp import DAQP_SETTINGS, daqp_box, daqp_call
from .elimination import (
    ACTIVE_TOL,
    MET_TOL,
    leading_optimum,
    next_guess,
    remember,
    solve_eliminated,
)
from .hdaqp_layout import Layout, fill
from .hdaqp_polish import (
    POLISH_FEASIBLE_TOL,
    compare,
    hard_excess,
    met_to_round_off,
    nearly_met,
    polish,
)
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
    lexicographically no worse (:func:`compare`); ``dq`` when the last level is met, or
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
    states: unitree_h1 and unitree_g1 within 1 %, the mean equal). A last level counts as
    met, and is left as it is, only to its round-off (:func:`compare`'s gain), not to
    ``MET_TOL``: on a random hierarchy of two met levels (``tests/solve/
    test_cascade_property.py``, seed 922) DAQP left the second at 9.0e-11, 0 when solved.
    """
    levels = hierarchy.levels
    if len(levels) == 1:
        return dq
    last = levels[-1]
    if met_to_round_off(last, dq):
        return dq  # met to its round-off (compare's gain), not merely to MET_TOL
    x0, basis = leading_optimum(levels[:-1], memo=_memo(hierarchy))
    found = _eliminated(hierarchy, len(levels) - 1, x0, basis, settings, reuse, feasible=True)
    if found is None or compare(hierarchy, found[0], dq) > 0:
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
        lambda dq: hard_excess(hierarchy, dq),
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
    its largest hard-row excess (:func:`hard_excess`), or None when those optima miss the hard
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
        not feasible
        and hierarchy.workspace is None
        and hard_excess(hierarchy, x0) > POLISH_FEASIBLE_TOL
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
    worst = hard_excess(hierarchy, dq)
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
        if reuse and space is not None and plain.keys() <= DAQP_SETTINGS:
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
    worst = hard_excess(hierarchy, dq)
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
    warm = reuse and hierarchy.workspace is not None and settings.keys() <= DAQP_SETTINGS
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
    warm = reuse and hierarchy.workspace is not None and settings.keys() <= DAQP_SETTINGS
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
    the lexicographic optimum (:func:`polish`, ``proved_only``); where it proves none, the
    lexicographically best polish that is no worse than the point it started from (each
    such point within the hard rows); its last level then solved on the optima above
    (:func:`_polished_last`). Not where the caller limited DAQP's iterations
    (``iter_limit``: that flag is the answer asked for).

    On a fuzzed unitree_g1 step (``tests/data/g1_flag3.npz``) DAQP stopped at flag 3 at
    every ``rho_soft`` from 1e-10 to 1e-5, and the default solver fell back to quadprog's
    cascade, whose regularization left the palms 5.9e-10 above their optimum and the step
    0.029 rad from it; DAQP's point at 1e-8 is within the limits and its polish is the
    optimum a kept ``IKSolver`` reaches (equal to 10 digits at every level).

    On a fuzzed kuka_iiwa_14 step (``tests/data/iiwa_flag3_singular.npz``: joints 1 and 3
    aligned, their columns of the position task parallel to 3e-11 of its norm, below the
    closed form's cut, the velocity box at 0.003 rad) DAQP stopped at flag 3 at every
    ``rho_soft`` and no polish was proved: the multiplier of joint 3 at its bound is 4e-13,
    not told from 0 (the levels' rank at the cut decides it, not the multipliers). The
    default solver fell back to the daqp cascade (1e-6 tolerance: 8.4e-7 rad over the
    box, the posture 3.2e-8 above the exact reference), a named ``solver="hdaqp"``
    raised; the polish of DAQP's points is the exact reference's point (both levels within
    2e-13), and is taken."""
    feasible = [dq for dq in stopped if hard_excess(hierarchy, dq) <= POLISH_FEASIBLE_TOL]
    for dq in feasible:
        better = polish(hierarchy, dq, proved_only=True)
        if better is not None:
            return _polished_last(hierarchy, lay, better, settings, reuse)
    best = None
    for dq in feasible:  # none proved: no worse than a point within the limits
        better = polish(hierarchy, dq)
        if better is not None and (best is None or compare(hierarchy, better, best) < 0):
            best = better
    return None if best is None else _polished_last(hierarchy, lay, best, settings, reuse)


#: A level above the last whose residual norm is still between
#: :data:`~.hdaqp_polish.BIAS_FLOOR` and this (both times ``max(1, |b|)``) after the polish
#: is suspected of carrying DAQP's ``rho_soft`` bias in its working set (the test:
#: :func:`~.hdaqp_polish.nearly_met`), which a polish holding it keeps (the one that lets
#: rows go, :func:`~.hdaqp_polish._release`, now meets these steps itself). Menagerie's
#: unitree_h1 (``tests/data/h1_bias_set.npz``): at the table's 1e-8 DAQP held 9 dofs and
#: left the feet and CoM at 7.9e-8, a polish holding that set at 4.7e-8; at 1e-9 to 1e-11
#: the set is right and the polish meets them (1.8e-17), as quadprog's cascade does. A level
#: held back for real is far above this (a gripper blocked by the velocity limit: 1e-3 to
#: 1).
BIAS_SUSPECT = 1e-6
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
    kept if it is lexicographically better (:func:`compare`). ``reuse``: as
    :func:`solve_hdaqp`'s (for :func:`_exact_last`)."""
    best = _refine_once(hierarchy, lay, dq, settings, reuse)
    if not nearly_met(hierarchy, best, BIAS_SUSPECT):
        return best
    for rho in BIAS_RETRY_RHOS:
        again = _polished_at(hierarchy, lay, settings, rho)
        if again is None:
            continue  # DAQP stopped (flag 3) or ended over the limits: the next rho_soft
        return again if compare(hierarchy, again, best) < 0 else best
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
    worst = hard_excess(hierarchy, again)
    if worst > ACTIVE_TOL:
        return None
    values: list[float] = []
    _met_above_last(hierarchy, again, values)
    polished = polish(hierarchy, again, values, incumbent=worst <= POLISH_FEASIBLE_TOL)
    if polished is not None:
        return polished
    return again if worst <= POLISH_FEASIBLE_TOL else None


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
    worst = hard_excess(hierarchy, dq)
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
    elif hard_excess(hierarchy, dq) <= POLISH_FEASIBLE_TOL:
        return _exact_last(hierarchy, lay, dq, settings, reuse)
    return dq


def _solve_cold(lay: Layout, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
    """One fresh ``daqp.solve`` of the layout (no workspace, no warm start)."""
    x, _, flag, _ = daqp.solve(
        lay.H, lay.f, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks, **settings
    )
    return x, int(flag)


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


# MET_TOL (elimination.py, 1e-10): a level whose residual norm is at most this (times
# max(1, |b|)) counts as met; when every level above the last is, DAQP's answer is kept
# without a polish.


def _met_above_last(
    hierarchy: Hierarchy, dq: np.ndarray, values: list[float] | None = None
) -> bool:
    """Whether every level but the last (a single level: that one) is met at ``dq`` (to
    :data:`MET_TOL`); ``values`` (a list) gets the squared residual (:func:`level_value`)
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
