r"""The cascade backend: one QP per level through any ``qpsolvers`` solver.

Null-space form. After levels ``1..k-1`` the step is ``dq*_{k-1}`` and the
freedom they leave is ``dq = dq*_{k-1} + Z z``, ``Z`` (nv, r) an orthonormal
basis of the null space of the stacked equality rows ``A_1..A_{k-1}`` (this is
what locking ``A_j dq = A_j dq*_j`` means). With ``A_k Z = U S V^T`` (singular
values below ``RCOND`` of the level's scale dropped, as the closed form drops
them), level ``k`` solves, over ``z`` (r,) and the slacks ``s`` (p_k,) of its
inequality rows,

.. math::

    \min_{z, s}\ & \tfrac12 |A_k Z z - r_k|^2 + \tfrac{l^2}{2} |z|^2
                  + \tfrac{\mu}{2} |N^T z|^2 + \tfrac12 |s|^2,
                  \qquad r_k = b_k - A_k dq^*_{k-1} \\
    \text{s.t.}\ & C_k Z z - s \le d_k - C_k dq^*_{k-1} \\
                 & C_j Z z \le d_j + s^*_j - C_j dq^*_{k-1}   \quad (j < k) \\
                 & G Z z \le h - G dq^*_{k-1}

with ``l = damping`` and ``N`` the null space of ``A_k Z``. With no inequality
active this is exactly the damped closed form ``z = (A_k Z)^# r_k`` (``Z`` is
orthonormal, so ``(A_k P)^# = Z (A_k Z)^#``): ``mu = regularization * sigma_1^2``
acts only on the directions level ``k`` leaves free, to keep the Hessian positive
definite for every solver, and there it only breaks ties. The locked slacks are
``s*_k = max(C_k dq*_k - d_k, 0)`` at the accepted step, so ``z = 0`` is feasible
for every lower level: an infeasible level never makes a lower QP infeasible.
After the last level the remaining freedom goes to the minimum-norm ``dq`` (a QP
over ``z`` when inequality rows exist, ``z = -Z^T dq`` when not). Box limits
enter merged (one row per dof and side), never as parallel duplicates. A pinned
direction (``lb == ub``, or two opposite hard rows of zero width, to
:data:`~diffik.solve.backends.cascade_rows.PIN_TOL`) never reaches a solver as a pair
of opposite rows, a degenerate vertex on which quadprog's dual active set fails: it is
fixed before level 1 (``dq*_0`` its value, ``Z`` the free directions;
:func:`~diffik.solve.backends.cascade_rows.pinned_start`), as a locked level would be.

Why the null-space form and not the equality form (``A_j dq = A_j dq*_j`` as QP
equalities over all of ``dq``, ``eps |dq|^2`` for definiteness), measured by
benchmarks/cascade_forms.py on the 344 problems of benchmarks/solver_accuracy.py
(worst relative error against the closed form, failures, time per problem) and
on its 50 box problems (failures):

========  ================================  ================================
solver    null-space form                   equality form
========  ================================  ================================
daqp      5.7e-13, 0, 123 us; box 0         7.8e-6, 1, 177 us; box 0
quadprog  4.8e-13, 0, 105 us; box 0         5.4e-6, 109, 138 us; box 13
osqp      4.3e-9, 0, 1.5 ms; box 0          1.3e-1, 42, 3.6 ms; box 0
clarabel  8.0e-9, 0, 1.3 ms; box 0          1.9, 75, 1.0 ms; box 0
========  ================================  ================================

The equality form's locked rows are numerically redundant whenever a level is
rank-deficient or repeats a higher direction (quadprog: "constraints are
inconsistent"), its ``eps |dq|^2`` biases every level, and its QPs do not shrink;
the null-space form is exact by construction, smaller, and faster with the
active-set solvers. Its price is one SVD per level, 2 us at these sizes.

**What needs no QP** (undamped; ``eliminate=False`` turns the first three off).

- *The levels the limits leave optimal.* The optima of the leading equality levels
  ``1..j`` are ``x_j + Z_j z`` (the closed form's recursion,
  :func:`~diffik.solve.backends.elimination.leading_optimum`); where that set meets the
  hard rows it is their lexicographic optimum with the limits too, and the cascade goes
  on from ``dq* = x_j``, ``Z = Z_j``, its first QP holding the hard rows as they are at
  ``x_j`` (:func:`~diffik.solve.backends.cascade_rows.start_rows`: no floor hides an
  excess of ``x_j``). Where the whole closed form's step meets them it is the answer.
  ``j`` is guessed as hdaqp guesses (:mod:`~diffik.solve.backends.elimination`: the
  levels met at the last step's answer, kept in the workspace of an ``IKSolver``'s
  hierarchy; a one-off problem tries every leading equality level where their
  minimum-norm optimum meets the limits); an attempt whose QP is infeasible, or whose
  optimum misses a row no lower level can move, is dropped for one level fewer, then for
  the whole cascade. Exact, hence not with damping (a damped level is damped relative to
  the step of the levels above, not eliminated).
- *The last level after all the others, for DAQP* (``"daqp"``, settings DAQP takes):
  where every level above the last is eliminated, the last level's QP is posed on ``dq``
  with their rows as DAQP's equality rows (:mod:`~diffik.solve.backends.stacked`, the
  same QP as the null-space form's: the answer the same to round-off and exact on its
  active set, 1e-15 against 2e-8 for the null-space QP at the table's ``primal_tol`` on
  a captured unitree_g1 step), without the null space, the rows on ``z`` or their Gram;
  infeasible exactly where the null-space attempt would be, and then one level fewer.
  Only for DAQP, an active-set solver that meets equality rows exactly; the other
  solvers keep the null-space form (the ADMM and interior-point ones meet equality rows
  only to their tolerance: the equality form's errors in the table above).
  unitree_g1, ``cascade`` with ``daqp`` against mink's weighted step: 1.07 -> 0.85 (3
  runs interleaved, one process).
- *A hierarchy that falls apart into joint groups, for DAQP* (a dual arm: only the box
  bounds it, and each gripper acts on its own arm): solved by groups as hdaqp solves
  it (:mod:`~diffik.solve.backends.separable`: the arms' box-constrained least squares
  side by side as one, certified by its KKT conditions, DAQP's box QP only where the last
  step's held joints are not certified), tried first where a limit held a level above the
  last at the last step, else after the elimination fails (:func:`~.separable.grouped_first`).
  Exact: the step within 2.0e-14 of quadprog's cascade on random dual arms, 2.0e-14 of the
  reference cascades on aloha's closed loops (``tests/test_real_robots.py``). Menagerie's
  aloha, ``cascade`` with ``daqp`` against mink's weighted step: 1.47 -> 1.13 and 1.61 ->
  1.17 (twice 3 runs interleaved, one process): its grippers are held back on about 60 % of
  the steps, which went level by level through three QPs; both arms as one least squares,
  1.15 -> 1.02 to 1.04 (``diffik bench --scenario robot-aloha``, three sweeps each).
- *A level with one direction left* (and no inequality rows): its QP is in one variable,
  its feasible set an interval, its optimum the unconstrained one clipped to it
  (:func:`_along`, :func:`~diffik.solve.backends.cascade_rows.direction_bounds`, the same
  rows and floors as the QP would get): exact, no solver call. A 7-dof arm under a
  6-d pose task, planar3 under its tip, every step.

**A level left nearly met, for DAQP: polished.** With the box active, the regularization
``mu`` on the directions a level leaves free is no mere tie-break: it biases the level by
about ``sqrt(mu) |N^T z|``, and DAQP's cascade needs ``mu`` = 1e-7 (the registry's notes).
On Menagerie's unitree_h1 (``tests/data/h1_cascade_bias.npz``, fuzzed steps whose feet
and CoM are met or held back by up to 8.9e-7) it left them 0.85e-6 to 4.1e-6 above their
optimum, and the hands used that slack: a priority leak above its tolerance of 1e-6.
Where the cascade leaves a level above the last between round-off and
:data:`NEARLY_MET`, its answer goes through hdaqp's polish (:func:`_debiased`): exact,
1.8e-17 there. ``benchmarks/fuzz_stacks.py ROBOT --solver daqp`` (150 steps a run, seeds
1 to 16, 1 to 24 on unitree_g1), the kept solver against the cold one, before -> after:

==========  ==========================  ======================  =====================
robot       steps apart > 1e-9 rad      level 1 apart at most   level 2 apart at most
==========  ==========================  ======================  =====================
unitree_h1  123 -> 61 of 2400           3.3e-6 -> 2.6e-14       2.3e-2 -> 3.7e-10
unitree_g1  664 of 3450 -> 572 of 3600  1.8e-8 -> 6.3e-14       3.0e-6 -> 6.4e-8
aloha       7 of 2400 -> 0              5.6e-7 -> 0             5.8e-8 -> 0
iiwa 14     15 of 2400 -> 0             1.6e-7 -> 0             (the last level)
==========  ==========================  ======================  =====================

(unitree_h1's steps 0.06 rad apart at most before, 1.2e-5 after; one of unitree_g1's runs
raised a ``SolverFailure`` before, see :func:`~.cascade_qp._daqp`'s retry, and its steps
are apart by up to 0.06 rad after, 8.8e-3 before: its kept and cold paths are no longer
biased alike.) What is left are the levels held back for real, at 1e-3 and above:
G1's palms kept and cold 6.4e-8 apart at 1.03e-3, which the posture below turns into up
to 0.06 rad, within the tolerance. Polishing every answer would remove it too, at a cost
the speed targets do not allow (measured: arm7-seed's mean step 1.02 -> 1.43 x mink's,
the iiwa's 0.79 -> 1.05). The benchmark's kept loops polish on 7 of G1's and of H1's 900
steps, none of aloha's, 2 of the iiwa's, 3 of arm7-seed's 400 and 5 of planar3's: the
same times within this machine's noise (four interleaved runs, the daqp cascade against
mink: G1 0.83 and 0.80 before, 0.74 and 0.76 after; H1 0.71, 0.69 and 0.64, 0.69; aloha
0.86, 0.82 and 0.84, 0.83; arm7-seed 0.68, 0.75 and 0.71, 0.71; the iiwa 0.65, 0.63 and
0.62, 1.05, the last in a slow phase of the machine, mink's step 215 against 297 us in the
run before; medians of steps).

DAQP itself is called without qpsolvers' wrapper (:mod:`~diffik.solve.backends.cascade_qp`:
the same call, the same answer), the box as its simple bounds. Measured in one process
(``benchmarks/step_time.py --rounds 20 --block 30``, ``cascade-daqp ik / mink-daqp``,
the level-1 target beyond the velocity limit: one DAQP call per step): planar3 1.45 ->
0.99, arm7 1.62 -> 1.02; the robot benchmark (``diffik bench --quick``): unitree_g1
2.38 -> 0.82, kuka_iiwa_14 1.62 -> 0.79.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
import scipy.linalg.lapack as lapack

from ...exceptions import InvalidInput, SolverFailure
from ...hqp.box_limits import NO_BOUND
from ...hqp.conflicts import check_feasible
from ...hqp.linalg import RCOND, gram_conditioned, svd
from ...hqp.results import worst_violation
from ...validate import check_scalar
from ..registry import POSITIVE_DEFINITE, own_keywords, register, solver_settings, spec
from .cascade_qp import DAQP_SETTINGS, daqp_box, solve_qp
from .cascade_rows import (
    FEASIBLE_TOL,
    PIN_TOL,
    box_direction_bounds,
    direction_bounds,
    lock_slacks,
    locked_rows,
    merged_hard_rows,
    pinned_start,
    start_rows,
)
from .elimination import next_guess, remember, solve_eliminated
from .hdaqp_polish import POLISH_FEASIBLE_TOL, hard_excess, nearly_met, polish
from .separable import grouped_first, separable_step
from .stacked import stacked_step

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

#: Tikhonov weight ``mu`` [1] on ``|z|^2`` that keeps each level's Hessian positive definite.
REGULARIZATION = 1e-9

#: Smallest eigenvalue of a level's Hessian, relative to ``sigma_1^2``, for the solvers
#: that factor it (:data:`diffik.solve.registry.POSITIVE_DEFINITE`). A singular value kept by
#: the cut (``RCOND = 1e-10`` of the scale) but tiny gives an eigenvalue ``s^2`` under
#: double precision's ``1e-16 |P|``: the assembled ``V diag V^T`` is then numerically
#: indefinite and quadprog refuses it ("matrix P is not positive definite"; measured:
#: eigenvalue -5e-17 for s = 3.7e-10 s_1 on planar3 pointed at a far target; a
#: straight-kneed humanoid's feet do the same), and DAQP's cascade fails on such a level
#: below a floor of 1e-11 (tests/solve/test_far_targets.py). Such a direction (``s`` below
#: ``sqrt(PD_FLOOR) = 1e-5 sigma_1``) is damped to the floor instead: its step is
#: ``s y / (s^2 + floor)`` rather than ``y / s``, which only differs where the exact step
#: would be 1e5 times the level's residual over ``sigma_1``.
PD_FLOOR = 1e-10

#: Tie-break weight on ``z`` at a level of inequality rows only (relative to the rows'
#: mean squared norm; it biases the level's violation by about ``mu |z|``).
INEQUALITY_REG = 1e-9


def solve_cascade(
    hierarchy: Hierarchy,
    solver: str,
    damping: float = 0.0,
    regularization: float = REGULARIZATION,
    relax: float = 0.0,
    eliminate: bool = True,
    refine: int = 0,
    **settings: Any,
) -> np.ndarray:
    """Solve ``hierarchy`` level by level with the qpsolvers solver ``solver``.

    Args:
        hierarchy: the problem.
        solver: a qpsolvers solver name.
        damping: damping ``l >= 0`` of each level (as the closed form's).
        regularization: weight ``mu`` (relative to ``sigma_1^2``) on the directions a
            level leaves free, for a positive-definite Hessian.
        relax: floor [rad] of the locked rows' slack ``h - G dq*`` (see
            :func:`diffik.solve.backends.cascade_rows.locked_rows`); 0 by default, quadprog's table
            entry sets 1e-10.
        eliminate: undamped, solve the leading equality levels whose optima meet the hard
            rows in closed form first (:func:`_solve_eliminated`, module notes), and with
            DAQP a hierarchy that falls apart into joint groups as one block; ``False``:
            one QP per level from the first.
        refine: undamped, how many times a level QP whose answer holds a row at its
            bound and leaves free directions is solved again, each time at a thousandth
            of the last regularization and centred at the last answer (:func:`_refined`):
            the regularization's bias taken out. 0 by default; the reference cascades'
            table entries (quadprog, pyqpmad) set 2. A cascade that fails with it is solved
            again with one re-solve fewer, down to none, where a QP failed below a level
            whose re-solve was kept.
        settings: passed to the solver untouched.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        SolverFailure: the solver failed on a level (carries the level and problem).
        InfeasibleLimits: the hard rows alone are infeasible.
    """
    plain = type(damping) is float and type(regularization) is float and type(relax) is float
    if not (
        plain
        and 0.0 <= damping < math.inf
        and 0.0 <= regularization < math.inf
        and 0.0 <= relax < math.inf
    ):
        damping, regularization, relax = (
            check_scalar(value, name, "finite and >= 0", nonneg=True)
            for name, value in (
                ("damping", damping),
                ("regularization", regularization),
                ("relax", relax),
            )
        )
    if type(refine) is not int or not 0 <= refine <= MAX_REFINE:
        raise InvalidInput(
            f"refine must be an integer from 0 to {MAX_REFINE} (re-solves of a level QP), "
            f"got {refine!r}"
        )
    if solver == "daqp" and not settings.keys() <= DAQP_KEYS:
        # A level may need no DAQP call (closed form, one direction left): the settings
        # are checked here as DAQP would (solve_checked names them: InvalidInput).
        bad = sorted(settings.keys() - DAQP_KEYS)
        raise SolverFailure(solver, None, f"unknown settings {bad}") from TypeError(
            f"daqp got an unexpected keyword argument {bad[0]!r}"
        )
    terms = _Terms(damping * damping, regularization, relax, 0 if damping else refine)
    while terms.refine:
        try:
            return _solve(hierarchy, solver, terms, eliminate, settings)
        except _AfterRefine:  # an exact level's answer on a degenerate vertex (pyqpmad's)
            terms = terms._replace(refine=terms.refine - 1)
    return _solve(hierarchy, solver, terms, eliminate, settings)


class _AfterRefine(SolverFailure):
    """A QP failed below a level whose re-solve was kept (:func:`_refined`): the cascade
    is solved again with one re-solve fewer. Any other failure is raised as it is."""


class _Terms(NamedTuple):
    """The cascade's own terms: ``lam2`` the squared damping, the ``regularization``
    ``mu``, the locked rows' ``relax`` [rad] and the ``refine`` re-solves
    (:func:`solve_cascade`)."""

    lam2: float
    regularization: float
    relax: float
    refine: int


def _solve(
    hierarchy: Hierarchy, solver: str, terms: _Terms, eliminate: bool, settings: dict[str, Any]
) -> np.ndarray:
    """:func:`solve_cascade` on checked arguments."""
    if terms.lam2 or not eliminate:
        return _cascade(hierarchy, solver, 0, None, None, terms, settings)
    if solver == "daqp" and settings.keys() <= DAQP_SETTINGS:
        # DAQP called directly (cascade_qp): a dual arm's groups, the stacked last level.
        dq = grouped_first(
            hierarchy,
            GUESS,
            lambda: separable_step(hierarchy, lambda *qp: daqp_box(qp, settings), FEASIBLE_TOL),
            lambda: _solve_eliminated(hierarchy, solver, terms, settings, True),
        )
    else:
        dq = _solve_eliminated(hierarchy, solver, terms, settings, False)
    if dq is None:
        dq = _cascade(hierarchy, solver, 0, None, None, terms, settings)
        if solver == "daqp":
            dq = _debiased(hierarchy, dq)
        if hierarchy.workspace is not None:  # how many to eliminate at the next step
            remember(hierarchy, next_guess(hierarchy, dq, 0), GUESS)
    return dq


#: The settings the ``"daqp"`` cascade takes: DAQP's and qpsolvers' own for it.
DAQP_KEYS = DAQP_SETTINGS | {"verbose", "initvals"}

#: The workspace key of the number of levels the cascade eliminates at the next step.
GUESS = "cascade_prefix"


def _solve_eliminated(
    hierarchy: Hierarchy,
    solver: str,
    terms: _Terms,
    settings: dict[str, Any],
    stacked: bool,
) -> np.ndarray | None:
    """The step with the first ``j`` equality levels solved in closed form (module notes;
    by :func:`~.elimination.solve_eliminated`), or None: nothing to eliminate, or their
    optima miss the hard rows (then the caller solves the whole cascade). ``stacked``:
    every level but the last eliminated is tried as :mod:`~.stacked`'s one QP first (DAQP
    called directly)."""

    def attempt(
        depth: int, x0: np.ndarray | None, basis: np.ndarray | None
    ) -> tuple[np.ndarray, float | None] | None:
        dq = _eliminated(hierarchy, solver, depth, x0, basis, terms, settings)
        return None if dq is None else (dq, None)

    def direct() -> tuple[np.ndarray, float | None] | Literal[False] | None:
        # DAQP's step of the last level on the optima of the levels above it, those as
        # its equality rows (module notes; :mod:`~.stacked`), else the null-space cascade.
        dq = stacked_step(hierarchy, settings)
        return dq if dq is None or dq is False else (dq, None)

    return solve_eliminated(
        hierarchy,
        GUESS,
        attempt,
        lambda dq: worst_violation(hierarchy, dq),
        FEASIBLE_TOL,
        direct=direct if stacked else None,
    )


def _eliminated(
    hierarchy: Hierarchy,
    solver: str,
    depth: int,
    x0: np.ndarray | None,
    basis: np.ndarray | None,
    terms: _Terms,
    settings: dict[str, Any],
) -> np.ndarray | None:
    """The cascade of levels ``depth + 1..p`` on ``z`` in ``dq = x0 + basis z`` (the
    optima of levels ``1..depth``), or None when those optima miss the hard rows."""
    if depth == 0 or basis is None:  # no level with rows yet: nothing to eliminate
        return None
    if x0 is None:
        x0 = np.zeros(hierarchy.nv)
    if not basis.shape[1]:  # no freedom left: their optimum, if it meets the hard rows
        return x0 if worst_violation(hierarchy, x0) <= FEASIBLE_TOL else None
    if hierarchy.workspace is None and worst_violation(hierarchy, x0) > FEASIBLE_TOL:
        # A one-off problem has no last step to guess from: where even the minimum-norm
        # optimum misses the hard rows (an arm at its velocity limit), the attempt would
        # mostly fail; the whole cascade at once (a guess only: the answer is the same).
        return None
    if solver == "daqp":  # DAQP's calls warn of nothing (cascade_qp calls it directly)
        try:
            dq = _cascade(hierarchy, solver, depth, x0, basis, terms, settings, True)
        except (SolverFailure, _Missed):
            return None
        return _debiased(hierarchy, dq)
    # A solver's warnings about a QP of an attempt that fails (qpsolvers: "primal
    # infeasible") are no news: the whole cascade follows. Kept for an answer.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            dq = _cascade(hierarchy, solver, depth, x0, basis, terms, settings, True)
        except (SolverFailure, _Missed):
            return None
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return dq


#: A level above the last (a single level: that one) that the daqp cascade leaves with a
#: residual norm between :data:`~.hdaqp_polish.BIAS_FLOOR` and this (both times ``max(1,
#: |b|)``) is polished (:func:`_debiased`). The regularization's bias is about ``sqrt(mu)
#: |N^T z|`` in absolute terms wherever the box is active: it shows most on a level met or
#: held back by little (Menagerie's unitree_h1, ``tests/data/h1_cascade_bias.npz``: the
#: feet and CoM 0.85e-6 to 4.1e-6 above their optimum, met or held back by up to 8.9e-7);
#: a level held back for real (a gripper or an arm's pose against the velocity limit) is
#: at 1e-3 to 1, where it is a part in 1e4 or less (unitree_g1's palms: 6.4e-8 at 1.03e-3;
#: at 1e-4 the palms at 1.28e-4 kept a bias of 7.3e-7).
NEARLY_MET = 1e-3


def _debiased(hierarchy: Hierarchy, dq: np.ndarray) -> np.ndarray:
    """The daqp cascade's answer ``dq``, polished where it leaves a level above the last
    nearly met (:data:`NEARLY_MET`, :func:`~.hdaqp_polish.nearly_met`): hdaqp's polish
    (:func:`~.hdaqp_polish.polish`: the cascade's active rows held, the levels solved on
    them by the closed form, a held row let go where a level gains by it), kept where it
    proves its point the lexicographic optimum or finds it no worse; else ``dq``. With the
    box the only hard rows the polish starts from ``dq`` clipped to it: DAQP's answer may
    pass a bound by its ``primal_tol`` (6e-9 on a fuzzed unitree_g1 step, the feet and CoM
    left at 1.4e-8), and a point over the limits is no incumbent for the polish.

    DAQP's only: the reference cascades (quadprog's, pyqpmad's) stay independent of
    hdaqp's code, which the tests and ``benchmarks/fuzz_stacks.py`` hold to them, and the
    loose solvers keep the tolerances the registry states. Measured (module notes): on
    the captured unitree_h1 steps level 1 went from 4.1e-6 above its optimum to 1.8e-17;
    polished on 7 of G1's and of H1's 900 benchmark steps, none of aloha's, 2 of the
    iiwa's; a polish of every QP answer would take the lower levels' bias too, at a
    cost the speed targets do not allow (arm7-seed's mean step 1.02 -> 1.43 x mink's)."""
    if not nearly_met(hierarchy, dq, NEARLY_MET):
        return dq
    start = dq
    box, general = hierarchy.box, hierarchy.general
    if box is not None and general is not None and not general.size:
        start = np.minimum(np.maximum(dq, box[0]), box[1])
    feasible = hard_excess(hierarchy, start) <= POLISH_FEASIBLE_TOL
    better = polish(hierarchy, start, incumbent=feasible)
    return dq if better is None else better


class _Missed(Exception):
    """The eliminated levels' optima miss a hard row that no lower level can move."""


def _cascade(
    hierarchy: Hierarchy,
    solver: str,
    start: int,
    dq_start: np.ndarray | None,
    z_start: np.ndarray | None,
    terms: _Terms,
    settings: dict[str, Any],
    strict: bool = False,
) -> np.ndarray:
    """The cascade of levels ``start + 1..p`` from ``dq_start + z_start z`` (None, None:
    from the first level, ``dq = 0`` and ``Z = I``); ``strict``: that start is the
    eliminated levels' optimum, not an accepted step (:func:`~.cascade_rows.start_rows`
    writes the hard rows for the first QP, :class:`_Missed` when it misses a row).

    **The box alone.** When the hard rows are a box bounding every dof and nothing else
    (ConfigurationLimit with VelocityLimit, the usual case), the rows ``[I; -I] dq <= [ub;
    -lb]`` are written out only for a QP that needs them: a level with one direction left
    reads the bounds themselves (:func:`~.cascade_rows.box_direction_bounds`), and a QP
    over all of ``dq`` hands them to :func:`~.cascade_qp.solve_qp` as the box (DAQP's
    simple bounds; the same rows for every other solver).
    """
    nv = hierarchy.nv
    lam2, regularization, relax, refine = terms
    refined = False  # a re-solve was kept at a level above (_AfterRefine)
    definite = solver in POSITIVE_DEFINITE
    dq = dq_start
    z_basis = z_start  # None: the identity (nothing locked yet)
    box = hierarchy.box
    general = hierarchy.general
    if box is not None and general is not None and not general.size:
        lb, ub = box
        if not (float(_MAX(ub)) < NO_BOUND and float(_MIN(lb)) > -NO_BOUND):
            box = None  # a dof no limit bounds (NaN: the max is NaN)
    else:
        box = None
    # The locked rows (merged_hard_rows, then each level's inequality rows), written out
    # at the first QP that needs them; None until then (then box stands for them).
    g_lock: np.ndarray | None = None
    h_lock = lock_norms = _NO_ROWS
    if dq_start is None and (box is None or not float(_MIN(box[1] - box[0])) > PIN_TOL):
        # Pinned dofs (lb == ub, or opposite rows of zero width) may exist: fixed before
        # level 1, not rows (module notes; a box wider than PIN_TOL everywhere has none).
        g_lock, h_lock, lock_norms = _lock_start(hierarchy, box)
        pinned = pinned_start(hierarchy, g_lock, h_lock)
        if pinned is not None:
            dq, z_basis = pinned
    levels = hierarchy.levels
    for k in range(start, len(levels)):
        lv = levels[k]
        m, p = lv.A.shape[0], lv.C.shape[0]
        r = nv if z_basis is None else z_basis.shape[1]
        if (m == 0 and p == 0) or r == 0:
            if p:
                if g_lock is None:
                    g_lock, h_lock, lock_norms = _lock_start(hierarchy, box)
                g_lock, h_lock, lock_norms = lock_slacks(
                    lv, _or_zero(dq, nv), g_lock, h_lock, lock_norms
                )
                box = None
            continue
        if m and r == 1 and not p:
            # One direction u left, no inequality rows of its own: a QP in one variable,
            # solved exactly on the interval the hard rows leave (no solver call).
            u = np.ones(1) if z_basis is None else z_basis[:, 0]
            a1, g1, full = _one_direction(lv, u, dq, lam2, regularization)
            here = _or_zero(dq, nv)
            if box is not None:
                bounds = box_direction_bounds(box[0], box[1], u, here, relax, strict)
            else:
                if g_lock is None:
                    g_lock, h_lock, lock_norms = _lock_start(hierarchy, None)
                bounds = direction_bounds(g_lock, h_lock, lock_norms, u, here, relax, strict)
            t = _along(solver, k, a1, g1, bounds)
            strict = False
            if t:
                dq = here + t * u
            if full:
                z_basis = u[:, None][:, :0]
            continue
        # Level k's Hessian in z from one SVD of A_k Z = U S V^T (truncated at the rank):
        # V diag(s^2 + l^2 on the row space, mu + l^2 on the null space) V^T, i.e. the
        # damped closed form's, with the regularization mu only on the free directions.
        if m and r == 1:
            u = np.ones(1) if z_basis is None else z_basis[:, 0]
            a1, g1, full = _one_direction(lv, u, dq, lam2, regularization)
            hess, grad = np.array([[a1]]), np.array([g1])
            null = np.zeros((1, 0)) if full else None
        elif m and (cols := _full_column(lv, z_basis, dq, lam2)) is not None:
            hess, grad = cols  # the level fixes every direction left (module notes)
            null = np.zeros((r, 0))
        elif m:
            x = lv.A if z_basis is None else lv.A @ z_basis
            if x.shape[0] > x.shape[1]:  # tall: V is whole in the thin SVD, U's rest unused
                u, sv, vt, info = lapack.dgesvd(x, compute_uv=1, full_matrices=0)
                if info != 0:
                    u, sv, vt = np.linalg.svd(x, full_matrices=False)
            else:
                u, sv, vt = svd(x)
            s_list = sv.tolist()
            top = s_list[0]
            # |A_k|_F: with nothing locked yet it is sqrt(sum s^2) of this very SVD.
            frob = (
                math.sqrt(sum([v * v for v in s_list]))
                if z_basis is None
                else math.sqrt(float(np.vdot(lv.A, lv.A)))
            )
            cut = RCOND * max(top, frob)
            rank = len(s_list)
            while rank and s_list[rank - 1] <= cut:  # sorted, largest first
                rank -= 1
            mu = regularization * max(1.0, top * top)
            kept = [v * v for v in s_list[:rank]]
            if definite and rank and kept[-1] < PD_FLOOR * top * top:
                floor = PD_FLOOR * top * top  # see PD_FLOOR
                kept = [max(v, floor) for v in kept]
            diag = np.array([v + lam2 for v in kept] + [mu + lam2] * (r - rank))
            hess = (vt.T * diag) @ vt
            resid = lv.b if dq is None else lv.b - lv.A @ dq
            if rank == x.shape[0]:  # full row rank: V_r S U^T r = X^T r, one product
                grad = resid @ x
            else:
                y = resid @ (u if rank == u.shape[1] else u[:, :rank])
                y *= sv[:rank]
                grad = y @ vt[:rank]
            np.negative(grad, out=grad)
            null = vt[rank:].T
            on_z = (x, resid)  # the level's rows on z and their target, for _refined
        else:
            # Only inequality rows: nothing scales z but their norm. An absolute 1e-9
            # made DAQP's dual method fail on contradicting half-planes (|C|^2 ~ 100);
            # relative to |C|^2 it does not. The weight biases the level's violation by
            # about mu |z*| (a soft row met within ~1e-8 of its bound at most here).
            c_scale = float(np.vdot(lv.C, lv.C)) / p
            mu = max(regularization, INEQUALITY_REG) * max(1.0, c_scale)
            hess = np.eye(r) * (mu + lam2)
            grad = np.zeros(r)
            null = None
        qp_box = None
        if z_basis is None and box is not None and not p:
            g, h = None, None  # the box alone on dq itself: handed over as the box
            qp_box = box
        else:
            if g_lock is None:
                g_lock, h_lock, lock_norms = _lock_start(hierarchy, box)
            g, h = _rows(strict, g_lock, h_lock, lock_norms, z_basis, dq, relax)
        strict = False
        if p:
            assert g is not None and h is not None  # no box hand-over with inequality rows
            here = _or_zero(dq, nv)
            c = lv.C if z_basis is None else lv.C @ z_basis
            big = np.zeros((r + p, r + p))
            big[:r, :r] = hess
            big[r:, r:] = np.eye(p)
            hess, grad = big, np.concatenate([grad, np.zeros(p)])
            g = np.block([[g, np.zeros((g.shape[0], p))], [c, -np.eye(p)]])
            h = np.concatenate([h, lv.d - lv.C @ here])
        try:
            x = solve_qp(solver, k, hess, grad, g, h, settings, qp_box)
        except SolverFailure as exc:
            if k == 0 and hierarchy.G.shape[0]:
                check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
            if refined:
                raise _AfterRefine(exc.solver, exc.level, exc.detail, exc.problem) from exc
            raise
        if refine and m and null is not None and null.shape[1] and _holds(x, g, h, qp_box):
            qp = (hess, grad, g, h, qp_box)
            resolved = _refined(solver, k, qp, settings, x, mu, null, on_z, refine)
            refined = refined or resolved is not x
            x = resolved
        step = x[:r] if z_basis is None else z_basis @ x[:r]
        dq = step if dq is None else dq + step
        if p:
            assert g_lock is not None
            g_lock, h_lock, lock_norms = lock_slacks(lv, dq, g_lock, h_lock, lock_norms)
            box = None
        if null is not None:
            z_basis = null if z_basis is None else z_basis @ null
    dq = _or_zero(dq, nv)
    if z_basis is None:
        z_basis = np.eye(nv)
    r = z_basis.shape[1]
    if not r:
        return dq
    if r == 1:  # the minimum norm along the one direction left, exactly
        u = z_basis[:, 0]
        if box is not None:
            bounds = box_direction_bounds(box[0], box[1], u, dq, relax, strict)
        else:
            if g_lock is None:
                g_lock, h_lock, lock_norms = _lock_start(hierarchy, None)
            bounds = direction_bounds(g_lock, h_lock, lock_norms, u, dq, relax, strict)
        t = _along(solver, len(levels) - 1, 1.0 + regularization, float(u @ dq), bounds)
        return dq + t * u if t else dq
    if g_lock is None:
        g_lock, h_lock, lock_norms = _lock_start(hierarchy, box)
    g, h = _rows(strict, g_lock, h_lock, lock_norms, z_basis, dq, relax)
    if g.shape[0]:
        hess = np.eye(r) * (1.0 + regularization)
        try:
            x = solve_qp(solver, len(levels) - 1, hess, z_basis.T @ dq, g, h, settings)
        except SolverFailure as exc:
            if refined:
                raise _AfterRefine(exc.solver, exc.level, exc.detail, exc.problem) from exc
            raise
        return dq + z_basis @ x
    return dq - z_basis @ (z_basis.T @ dq)


#: Most re-solves ``refine`` may ask for (:func:`_refined`): each multiplies the
#: regularization by :data:`REFINE_FACTOR`, and a fourth would put it below double
#: precision's ``1e-16 sigma_1^2`` on the free directions (from the daqp table's 1e-7).
MAX_REFINE = 3
#: The regularization of each re-solve, relative to the last one's (:func:`_refined`).
REFINE_FACTOR = 1e-3
#: A re-solve is kept unless it raises the level's objective (as a norm,
#: :func:`_level_norm`) by more than this times the norm of its target.
GAIN_TOL = 1e-13
#: A row (or bound) within this of its bound, relative to ``1 + |h|``, is held
#: (:func:`_holds`): only then can the regularization bias a level.
HELD_TOL = 1e-9


def _holds(
    x: np.ndarray,
    g: np.ndarray | None,
    h: np.ndarray | None,
    box: tuple[np.ndarray, np.ndarray] | None,
) -> bool:
    """Whether the QP answer ``x`` holds a row of ``g x <= h`` or a bound of ``box`` at its
    bound (to :data:`HELD_TOL`)."""
    if box is not None:
        lb, ub = box
        if np.any(x <= lb + HELD_TOL * (1.0 + np.abs(lb))):
            return True
        if np.any(x >= ub - HELD_TOL * (1.0 + np.abs(ub))):
            return True
    if g is None or not g.shape[0]:
        return False
    assert h is not None
    return bool(np.any(g @ x >= h - HELD_TOL * (1.0 + np.abs(h))))


def _refined(
    solver: str,
    level: int,
    qp: tuple[Any, ...],
    settings: dict[str, Any],
    x: np.ndarray,
    mu: float,
    null: np.ndarray,
    on_z: tuple[np.ndarray, np.ndarray],
    times: int,
) -> np.ndarray:
    r"""The level QP ``qp = (hess, grad, g, h, box)`` solved again ``times`` times from its
    answer ``x`` (``x`` itself returned where no re-solve is kept): re-solve ``i`` replaces
    the regularization ``mu |N^T z|^2`` on the free directions ``N`` (``null``, the first
    ``r`` variables) by ``mu_i |N^T (z - z_{i-1})|^2``, ``mu_i = mu REFINE_FACTOR^i``,
    centred at the last answer ``z_{i-1}``.

    Why: with a row held, ``mu`` is no mere tie-break; the level pays about ``sqrt(mu)
    |N^T z|`` for a smaller ``|N^T z|``. Centred at an answer that near, the smaller weight
    moves it the rest of the way, and its own bias is ``sqrt(mu_i) |N^T (z* - z_{i-1})|``.
    Measured on the unitree_h1 steps of ``tests/data/h1_cascade_bias.npz`` (level 1 above
    its optimum, quadprog's cascade at ``mu`` = 1e-9): 1.5e-6 as it was, 1.3e-8 after one
    re-solve, 5.4e-13 after two; a plain proximal re-solve (``mu_i = mu``) took 8 for
    5.0e-7. A re-solve the solver fails on (its Hessian's smallest eigenvalue ``mu_i
    sigma_1^2``) keeps the answer before it, and so does one that raises the level's own
    objective (:func:`_level_norm`, without the regularization) by more than
    :data:`GAIN_TOL` of its target's norm: there the smaller weight only added the
    solver's noise. A tie is kept: where the level's gradient vanishes at its optimum (a
    level held back by an inconsistency of its own rows, with joints at a bound that it
    does not need), its objective is flat to second order, so a shift of its image
    ``A_k dq`` by ``d`` costs it ``|d|^2``, which a norm cannot see; the regularization
    leaves the image off by about ``mu``, and the levels below, locked to that image,
    gain or lose by it. Measured on the property test's random hierarchies against its
    exact reference (``tests/solve/test_cascade_property.py``, seeds 0 to 2599, issue
    11's nineteenth session): pyqpmad's lower levels up to 3.3e-8 from the lexicographic
    optimum with only gains kept (on seed 169 its level 1 image 8.8e-10 off), 2.2e-13
    with ties kept; in 64 fuzz runs of the four Menagerie robots (``benchmarks/
    fuzz_stacks.py --reference``, seeds 1 to 16) its cascade failed on 1 step, 4 before."""
    hess, grad, g, h, box = qp
    r = null.shape[0]
    nn = null @ null.T
    rows, target = on_z
    need = GAIN_TOL * float(np.linalg.norm(target))
    best = _level_norm(rows, target, x, r)
    for i in range(1, times + 1):
        mu_i = mu * REFINE_FACTOR**i
        hess_i = hess.copy()
        hess_i[:r, :r] -= (mu - mu_i) * nn
        grad_i = grad.copy()
        grad_i[:r] -= mu_i * (nn @ x[:r])
        try:
            x_i = solve_qp(solver, level, hess_i, grad_i, g, h, settings, box)
        except SolverFailure:
            break
        norm_i = _level_norm(rows, target, x_i, r)
        if not norm_i <= best + need:  # worse beyond the solver's noise: kept as it was
            break
        x, best = x_i, norm_i
    return x


def _level_norm(rows: np.ndarray, target: np.ndarray, x: np.ndarray, r: int) -> float:
    """The level's own objective at the QP answer ``x`` as a norm, ``sqrt(|X z - t|^2 +
    |s|^2)`` (``X`` its ``rows`` on ``z = x[:r]``, ``t`` their ``target``, ``s = x[r:]`` the
    slacks of its inequality rows): computed from the residual, not from the QP's
    objective, whose terms cancel to round-off of ``|t|^2`` where the level is met."""
    res = rows @ x[:r] - target
    slack = x[r:]
    return math.sqrt(float(res @ res) + float(slack @ slack))


#: An empty array for the locked rows not written out yet (read-only; never used as rows).
_NO_ROWS = np.zeros(0)
_NO_ROWS.setflags(write=False)
_MAX, _MIN = np.maximum.reduce, np.minimum.reduce  # the ufuncs' own reductions: no wrapper


def _or_zero(dq: np.ndarray | None, nv: int) -> np.ndarray:
    """``dq``, or zeros (nv,) when nothing has moved yet (None)."""
    return np.zeros(nv) if dq is None else dq


def _lock_start(
    hierarchy: Hierarchy, box: tuple[np.ndarray, np.ndarray] | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hard rows as locked rows: :func:`~.cascade_rows.merged_hard_rows` and 1e-20
    times their squared norms (``box`` not None: they are the box's unit rows)."""
    space, general = hierarchy.workspace, hierarchy.general
    if hierarchy.box is not None and space is not None and general is not None and not general.size:
        # The box alone, some dofs unbounded (a floating base): merged_hard_rows' rows
        # [I_up; -I_low], kept per pattern of bounded dofs (they are the same every step),
        # their bounds taken fresh. Pinned dofs (lb = ub) take merged_hard_rows' way.
        lb, ub = hierarchy.box
        up, low = np.abs(ub) < NO_BOUND, np.abs(lb) < NO_BOUND  # NaN: not a bound
        if bool((lb < ub).all()):
            kept: dict[tuple[bytes, bytes], tuple[np.ndarray, np.ndarray, bool]]
            kept = space.setdefault(LOCK_ROWS, {})
            key = (up.tobytes(), low.tobytes())
            got = kept.get(key)
            if got is None:
                rows, _ = merged_hard_rows(hierarchy)  # [I_up; -I_low]: no general row
                got = kept[key] = (
                    rows,
                    np.full(rows.shape[0], 1e-20),
                    bool(up.all() and low.all()),
                )
            rows, norms, every = got
            bounds = np.concatenate([ub, -lb] if every else [ub[up], -lb[low]])
            return rows, bounds, norms
    g_lock, h_lock = merged_hard_rows(hierarchy)
    if box is not None and g_lock.shape[0] == 2 * hierarchy.nv:
        return g_lock, h_lock, np.full(g_lock.shape[0], 1e-20)
    return g_lock, h_lock, 1e-20 * np.add.reduce(g_lock * g_lock, 1)


#: The workspace key (with the patterns of bounded dofs) of the box's unit rows.
LOCK_ROWS = "cascade_box_rows"


def _rows(
    strict: bool,
    g_lock: np.ndarray,
    h_lock: np.ndarray,
    norms: np.ndarray,
    z_basis: np.ndarray | None,
    dq: np.ndarray | None,
    relax: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a level's QP: :func:`~.cascade_rows.locked_rows`, or for the first QP
    after the eliminated levels (``strict``) :func:`~.cascade_rows.start_rows`
    (:class:`_Missed` when their optimum misses a row no lower level can move)."""
    if not strict:
        return locked_rows(g_lock, h_lock, norms, z_basis, dq, relax)
    assert z_basis is not None and dq is not None  # the eliminated levels' optimum
    rows = start_rows(g_lock, h_lock, norms, z_basis, dq, relax)
    if rows is None:
        raise _Missed
    return rows


#: Largest condition number of a level's Gram matrix ``X^T X`` for :func:`_full_column`
#: (the Cholesky factor's estimate squared): far inside the SVD's rank cut (1e20) and
#: its PD_FLOOR (1e10), so the rank and the Hessian are the SVD's.
GRAM_COND = 1e8


def _full_column(
    lv: Level, z_basis: np.ndarray | None, dq: np.ndarray | None, lam2: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(hess, grad)`` of a level with at least as many rows as directions left when
    ``X = A_k Z`` has full column rank, proved by a Cholesky factor of ``X^T X`` of
    condition (squared) below :data:`GRAM_COND`; else None (the SVD decides).

    Then the SVD form is ``V diag(s^2 + l^2) V^T = X^T X + l^2 I`` and ``V S U^T r = X^T
    r``: the same QP without the SVD (a humanoid's posture over the 22 directions its feet,
    CoM and palms leave: 37 x 22, the thin SVD 50 us, this 10).
    """
    r = lv.A.shape[1] if z_basis is None else z_basis.shape[1]
    if lv.A.shape[0] < r or r < 2:
        return None
    x = lv.A if z_basis is None else lv.A @ z_basis
    gram = x.T @ x
    if not gram_conditioned(gram, GRAM_COND):
        return None
    if lam2:
        gram[np.diag_indices_from(gram)] += lam2
    resid = lv.b if dq is None else lv.b - lv.A @ dq
    grad = resid @ x
    np.negative(grad, out=grad)
    return gram, grad


def _one_direction(
    lv: Level, u: np.ndarray, dq: np.ndarray | None, lam2: float, reg: float
) -> tuple[float, float, bool]:
    """Level ``lv``'s ``(hess, grad, full)`` on ``dq + t u`` when one direction ``u`` (nv,)
    is left.

    ``X = A_k u`` is a column: its one singular value is ``|X|`` and the SVD form above
    reduces to ``hess = |X|^2 + l^2``, ``grad = -X^T r_k`` (rank 1: ``full``, no freedom
    left), or ``hess = mu + l^2``, ``grad = 0`` when ``|X|`` is below the cut (rank 0:
    ``t`` stays free).
    """
    a = lv.A
    col = a @ u
    g = float(col @ col)
    top = math.sqrt(g)
    if top > RCOND * max(top, math.sqrt(float(np.vdot(a, a)))):
        resid = lv.b if dq is None else lv.b - a @ dq
        return g + lam2, -float(col @ resid), True
    return reg * max(1.0, g) + lam2, 0.0, False


def _along(
    solver: str, k: int, hess: float, grad: float, bounds: tuple[float, float] | None
) -> float:
    """The optimum ``t`` of ``hess t^2 / 2 + grad t`` on the interval ``bounds`` the
    locked rows leave (:func:`~.cascade_rows.direction_bounds`): the unconstrained
    ``-grad / hess`` clipped to it. What every solver approximates; exact here, no call.

    Raises:
        SolverFailure: the interval is empty (the solver's infeasibility report).
        _Missed: ``bounds`` is None (the eliminated levels' optimum misses a row).
    """
    if bounds is None:
        raise _Missed
    lo, hi = bounds
    if lo > hi:
        raise SolverFailure(
            solver,
            k,
            f"no solution found (one direction left, its rows allow none: [{lo:.3g}, {hi:.3g}])",
        )
    return min(max(-grad / hess, lo), hi)


def check_options(solver: str, options: dict[str, Any]) -> None:
    """The cascade's options (:func:`diffik.solve.registry.check_options`): its own
    keywords (the numbers finite and >= 0, ``eliminate`` a boolean), and the solver's
    settings by one QP of one variable through the cascade's own call
    (:func:`~.cascade_qp.solve_qp`) with them over the tabled ones: a name or a value the
    solver refuses (its TypeError or ValueError) is an input error, a failed solve is not."""
    settings = solver_settings(solve_cascade, options)
    if solver == "daqp" and not settings.keys() <= DAQP_KEYS:
        raise InvalidInput(
            f"solver 'daqp' does not take the options {sorted(settings.keys() - DAQP_KEYS)}: "
            f"expected the cascade's own ({', '.join(sorted(own_keywords(solve_cascade)))}) "
            "or DAQP's settings"
        )
    if not settings:
        return
    merged = {**solver_settings(solve_cascade, spec(solver).settings), **settings}
    one = np.ones(1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a dense matrix converted, a status warned
            solve_qp(solver, None, np.eye(1), -2.0 * one, np.eye(1), one, merged)
    except (SolverFailure, TypeError, ValueError) as exc:
        cause = exc.__cause__ if isinstance(exc, SolverFailure) else exc
        if isinstance(cause, (TypeError, ValueError)):  # a name or a value refused
            raise InvalidInput(
                f"solver {solver!r} does not take the options {sorted(settings)}: "
                f"{type(cause).__name__}: {str(cause).strip().splitlines()[0][:200]}"
            ) from None
        # else the solver failed with them (an iteration cap): the fallback's to handle


register("cascade", solve_cascade, check_options)
