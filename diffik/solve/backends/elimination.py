r"""What the QP backends share: the leading levels' optima, and how many to eliminate.

The optima of the equality rows of levels ``1..j`` without the hard rows are exactly

.. math::  dq = x_j + Z_j z, \qquad z \in \mathbb{R}^r,

with ``x_j`` their minimum-norm lexicographic optimum and ``Z_j`` an orthonormal basis
of the freedom they leave (the closed form's recursion, :func:`leading_optimum`). **If
that set meets the hard rows**, the lexicographic optima of levels ``1..j`` *with* the
hard rows are that intersection, and the rest of the hierarchy can be solved exactly
over ``z``: what hdaqp's reduction (:mod:`diffik.solve.backends.hdaqp_reduce`) and the
cascade's elimination (:mod:`diffik.solve.backends.cascade`) do. How many levels to
try: as many as were met at the last step's answer (:func:`next_guess`, kept in the
hierarchy's ``workspace`` under each backend's own key, :func:`guess`, :func:`remember`),
else every leading equality level (:func:`equality_prefix`); a guess whose ``x_j`` is
outside the box by more than the box is wide is not tried (:func:`far_outside`). A guess
of every level but the last may be solved without ``x_j`` and ``Z_j`` at all, as one QP
on ``dq`` with those levels as equality rows (:mod:`~diffik.solve.backends.stacked`, the
``direct`` of :func:`solve_eliminated`).

The recursion itself (:func:`leading_optimum`, :func:`level_state`) is the closed form's,
re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .closed_form import State, constrained_optimum, leading_optimum, level_state

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy

__all__ = [
    "ACTIVE_TOL",
    "MET_TOL",
    "State",
    "equality_prefix",
    "far_outside",
    "guess",
    "leading_optimum",
    "level_state",
    "next_guess",
    "remember",
    "solve_eliminated",
]

#: A level counts as met at ``dq`` (:func:`next_guess`) when its residual norm is at most
#: this (times ``max(1, |b|)``).
MET_TOL = 1e-10
#: A hard row whose ``G dq - h`` is above ``-ACTIVE_TOL`` [rad] counts as active.
ACTIVE_TOL = 1e-9


def equality_prefix(hierarchy: Hierarchy) -> int:
    """How many leading levels have equality rows only (those can be eliminated)."""
    j = 0
    for lv in hierarchy.levels:
        if lv.C.shape[0]:
            break
        j += 1
    return j


def next_guess(hierarchy: Hierarchy, dq: np.ndarray, start: int, worst: float | None = None) -> int:
    """How many levels to eliminate at the next step, from this step's answer ``dq``
    with ``start`` levels eliminated: those plus the levels after them met at ``dq``
    (residual norm within :data:`MET_TOL` times ``max(1, |b|)`` of zero; equality levels
    only); all of them (the closed form's step first) when every level is met or no hard
    row is active at ``dq`` (``worst``: the largest ``G dq - h``, below ``-ACTIVE_TOL``;
    None: computed here, only when it decides) with only the last level left."""
    levels = hierarchy.levels
    p = len(levels)
    count = start
    while count < p:
        lv = levels[count]
        if lv.C.shape[0]:
            return count
        r = lv.A @ dq
        r -= lv.b
        b = lv.b.tolist()  # a few values: Python's max is cheaper than numpy's
        scale = max(1.0, max(b), -min(b)) if b else 1.0
        if float(r @ r) > (MET_TOL * scale) ** 2:
            break
        count += 1
    if count == p - 1:
        if worst is None:
            g = hierarchy.G
            worst = float((g @ dq - hierarchy.h).max()) if g.shape[0] else -math.inf
        if worst < -ACTIVE_TOL:
            return p  # nothing active: next time the unconstrained optimum may do
    return count


def far_outside(hierarchy: Hierarchy, x0: np.ndarray | None) -> bool:
    """Whether ``x0`` (the eliminated levels' minimum-norm optimum) is outside the box by
    more than the box is wide on some dof (a zero-width box: by more than
    :data:`ACTIVE_TOL`): then the freedom those levels leave is not tried, the guess is
    taken as failed. A guess only: the answer is the same either way, the attempt would
    cost a QP that proves itself infeasible.

    Measured on ``diffik bench``'s humanoid and dual-arm runs (5 runs of 180 steps each),
    where ``x0`` was outside the box: every attempt that succeeded had ``x0`` within 0.11
    box widths of it (unitree_g1, 43 cases; unitree_h1 0.07, 3; aloha 0.11, 43), and the
    attempts that failed (at a new hand or gripper goal) were 1.8 to 6.4 widths out on
    unitree_g1 (14 of 14 caught), 0.21 to 5.2 on unitree_h1 (14 of 17) and 1.8 to 6500 on
    aloha (30 of 30).
    """
    box = hierarchy.box
    if box is None or x0 is None:
        return False
    # Python floats: 1.4 us on 7 dofs, 5.8 on 43, against 5 to 11 us for the numpy
    # expression (its seven calls cost more than the loop on robot sizes).
    for x, lo, hi in zip(x0.tolist(), box[0].tolist(), box[1].tolist(), strict=True):
        width = hi - lo if hi - lo > ACTIVE_TOL else ACTIVE_TOL
        if x - hi > width or lo - x > width:
            return True
    return False


def _skip(hierarchy: Hierarchy, x0: np.ndarray | None, basis: np.ndarray | None) -> bool:
    """Whether not to attempt this guess: ``x0`` far outside the box (:func:`far_outside`)
    with more than one direction left (with one or none the attempt is an interval or a
    feasibility check, cheaper than the test)."""
    return basis is not None and basis.shape[1] > 1 and far_outside(hierarchy, x0)


def guess(hierarchy: Hierarchy, prefix: int, key: str) -> int:
    """The number of levels to eliminate first: the last step's, kept under ``key`` (kept
    hierarchies), else every leading equality level (``prefix``)."""
    space = hierarchy.workspace
    if space is None:
        return prefix
    return min(int(space.get(key, prefix)), prefix)


def remember(hierarchy: Hierarchy, value: int, key: str) -> None:
    """Keep the number of levels to eliminate at the next step under ``key`` (kept
    hierarchies)."""
    space: dict[str, Any] | None = hierarchy.workspace
    if space is not None:
        space[key] = value


#: A backend's solve of the last level on the optima of all the levels above it, without
#: their factorization: ``(dq, its largest hard-row excess or None)``; None when those
#: optima miss the hard rows; False where it does not apply (see :func:`solve_eliminated`).
Direct = Callable[[], "tuple[np.ndarray, float | None] | Literal[False] | None"]

#: A backend's solve of the levels after the first ``depth``, given their optima
#: ``x0 + basis z``: ``(dq, its largest hard-row excess or None)``, or None when those
#: optima miss the hard rows (see :func:`solve_eliminated`).
Attempt = Callable[
    [int, "np.ndarray | None", "np.ndarray | None"], "tuple[np.ndarray, float | None] | None"
]


def solve_eliminated(
    hierarchy: Hierarchy,
    key: str,
    attempt: Attempt,
    worst: Callable[[np.ndarray], float],
    tol: float,
    memo: dict[Any, int] | None = None,
    retry_one_off: bool = True,
    direct: Direct | None = None,
) -> np.ndarray | None:
    """The step with the guessed leading levels eliminated, or None (then the backend
    solves the whole hierarchy): the one driver of hdaqp's reduction and the cascade's
    elimination.

    ``j`` levels are guessed (:func:`guess`, under the backend's ``key``). Every level:
    the closed form's step (in one constrained least squares where it proves the ranks,
    :func:`~.closed_form.constrained_optimum`, else by the recursion), the answer if its
    hard-row excess (``worst``) is within ``tol``. Else ``attempt(j, x_j, Z_j)`` (at most
    ``p - 1`` levels: a level must be left; not made when ``x_j`` is far outside the box
    with more than one direction left, :func:`far_outside`), and where it fails once more
    with one level fewer (not for a one-off hierarchy unless ``retry_one_off``). The levels
    met at the answer are remembered for the next step (:func:`next_guess`). ``memo``:
    :func:`leading_optimum`'s.

    ``direct``: where every level but the last is to be eliminated, the backend's solve
    of that attempt without the factorization (:mod:`~.stacked`'s one QP on ``dq``), tried
    first: its ``(dq, excess)``; None, the levels' optima miss the hard rows (then one
    level fewer, as for a failed attempt); False, it does not apply (then the attempt).
    """
    levels = hierarchy.levels
    p = len(levels)
    want = guess(hierarchy, equality_prefix(hierarchy), key)
    if want == 0:
        return None
    depth = p - 1 if want == p else want
    top = constrained_optimum(levels, memo) if want == p else None
    if top is not None and worst(top) <= tol:  # then it is the constrained optimum too
        remember(hierarchy, p, key)
        return top
    found: tuple[np.ndarray, float | None] | Literal[False] | None = False
    if direct is not None and depth == p - 1 and not (want == p and top is None):
        found = direct()
    states: list[State | None] = []  # the levels' states on the way (leading_optimum)
    if found is False:
        x0, basis = leading_optimum(levels[:depth], memo=memo, states=states)
        if want == p and top is None:  # not proved in one solve: the recursion's last level
            top, _ = level_state(levels[-1], (x0, basis), basis_after=False)
            if top is None:
                top = np.zeros(hierarchy.nv)
            if worst(top) <= tol:
                remember(hierarchy, p, key)
                return top
        found = None if _skip(hierarchy, x0, basis) else attempt(depth, x0, basis)
    if found is None and depth > 1 and (retry_one_off or hierarchy.workspace is not None):
        # The guessed levels' optima miss the hard rows now: once more with one level
        # fewer eliminated (a humanoid's hands blocked by the limits, the feet and CoM
        # still met) before the whole hierarchy.
        depth -= 1
        # Found on the way to the guess, where the recursion solved those levels level by
        # level (unitree_h1's feet and CoM at a goal switch: 90 to 150 us not spent again).
        kept = states[depth - 1] if len(states) >= depth else None
        x0, basis = kept if kept is not None else leading_optimum(levels[:depth], memo=memo)
        found = None if _skip(hierarchy, x0, basis) else attempt(depth, x0, basis)
    if not isinstance(found, tuple):
        return None
    dq, excess = found
    if hierarchy.workspace is not None:
        remember(hierarchy, next_guess(hierarchy, dq, depth, excess), key)
    return dq
