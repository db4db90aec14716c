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

The recursion itself (:func:`leading_optimum`, :func:`level_state`) is the closed form's,
re-exported here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .closed_form import State, leading_optimum, level_state

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy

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
