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
else every leading equality level (:func:`equality_prefix`).

A neutral module: the backends import it, it imports no backend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ...hqp.linalg import RCOND, full_row_rank_step, level_step

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

__all__ = [
    "ACTIVE_TOL",
    "MET_TOL",
    "State",
    "equality_prefix",
    "guess",
    "leading_optimum",
    "level_state",
    "next_guess",
    "remember",
]

State = tuple["np.ndarray | None", "np.ndarray | None"]
"""``(dq, Z)`` after some levels: their minimum-norm lexicographic optimum (None: still
zero) and an orthonormal basis (nv, r) of the freedom they leave (None: all of it)."""


def leading_optimum(
    levels: Sequence[Level], damping: float = 0.0, last_basis: bool = True
) -> State:
    r"""``(dq, Z)`` after the equality rows of ``levels``: the recursion of the module notes.

    ``dq`` is the lexicographic least-squares optimum of the levels of minimum norm
    (``None``: zero, no level had rows) and ``Z`` an orthonormal basis (nv, r) of the
    freedom they leave (``None``: all of it; ``r`` may be 0), so their optima are exactly
    ``dq + Z z``, with ``dq`` orthogonal to ``Z``. ``last_basis=False``: no basis after the
    last level (``Z`` is None then: what :func:`solve_closed_form` needs). Inequality rows
    are not looked at (the caller refuses or skips them).

    **Stacked levels.** Undamped, the leading levels whose rows together are no more than
    ``nv`` are first factored as one block: when that block has full row rank (proved by
    :func:`~diffik.hqp.linalg.full_row_rank_step`) every one of those levels is met
    exactly, so their lexicographic optima are the solutions of the block, and its
    minimum-norm solution and null space are the recursion's; one factorization instead
    of one per level (Menagerie's unitree_g1 feet, CoM and palms: 21 x 43, 40 against 70
    us). Otherwise, and for the levels after the block, level by level.
    """
    state: State = (None, None)
    lam2 = damping * damping
    start = 0
    if not lam2 and len(levels) > 1:
        nv = levels[0].A.shape[1]
        rows, count = 0, 0
        for lv in levels:
            if rows + lv.A.shape[0] > nv:
                break
            rows += lv.A.shape[0]
            count += 1
        if count > 1 and rows:
            a = np.concatenate([lv.A for lv in levels[:count]])
            b = np.concatenate([lv.b for lv in levels[:count]])
            block = full_row_rank_step(a, b, last_basis or count < len(levels))
            if block is not None:
                state, start = block, count
    last = len(levels) - 1
    for k in range(start, len(levels)):
        state = level_state(levels[k], state, lam2, last_basis or k < last)
    return state


def level_state(lv: Level, state: State, lam2: float = 0.0, basis_after: bool = True) -> State:
    """One level of the recursion from ``state`` (:data:`State`); ``lam2`` the squared
    damping; ``basis_after=False``: no basis after it (None)."""
    dq, basis = state
    a = lv.A
    if not a.shape[0]:
        return dq, (basis if basis_after else None)
    if basis is None:
        x = a
    elif basis.shape[1] == 1:
        # One free direction z left: X = A_k z is a column, X^# = X^T / (|X|^2 + l^2),
        # its one singular value |X| (kept above the same cut as below). No SVD needed.
        col = (a @ basis)[:, 0]
        g = float(col @ col)
        if math.sqrt(g) > RCOND * max(math.sqrt(g), math.sqrt(float(np.vdot(a, a)))):
            res = lv.b if dq is None else lv.b - a @ dq
            step = basis[:, 0] * (float(col @ res) / (g + lam2))
            dq = step if dq is None else dq + step
            basis = basis[:, :0]
        return dq, (basis if basis_after else None)
    elif basis.shape[1]:
        x = a @ basis
    else:
        return dq, (basis if basis_after else None)
    res = lv.b if dq is None else lv.b - a @ dq
    norm_a = None if basis is None else math.sqrt(float(np.vdot(a, a)))
    y, null = level_step(x, res, norm_a, lam2, basis_after)
    if y is not None:
        step = y if basis is None else basis @ y
        dq = step if dq is None else dq + step
    if null is None:
        return dq, None
    return dq, (null if basis is None else basis @ null)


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
