r"""Eliminate the levels the limits leave optimal: DAQP solves only what is left.

The optima of the equality rows of levels ``1..j`` without the hard rows are exactly

.. math::  dq = x_j + Z_j z, \qquad z \in \mathbb{R}^r,

with ``x_j`` their minimum-norm lexicographic optimum and ``Z_j`` an orthonormal basis
of the freedom they leave (the closed form's recursion,
:func:`~diffik.solve.backends.closed_form.leading_optimum`). **If that set meets the hard
rows**, the lexicographic optima of levels ``1..j`` *with* the hard rows are that
intersection, and the rest of the hierarchy is solved exactly over it: the levels
``j+1..p`` on ``z`` (rows ``A_k Z_j``, ``b_k - A_k x_j``), the hard rows on ``z``
(``G Z_j z <= h - G x_j``; a box ``lb <= x_j + Z_j z <= ub`` becomes two rows per bounded
dof), and the minimum norm ``|dq|^2 = |x_j|^2 + |z|^2`` (``x_j`` is orthogonal to
``Z_j``). That reduced problem is :func:`reduced`'s. It is infeasible exactly when the
intersection is empty, and then fewer levels are eliminated (the null-space
formulation of de Lasa, Mordatch and Hertzmann 2010, with the hard rows of Kanoun,
Lamiraux and Wieber 2011 kept as constraints, not levels).

Why it pays: on a humanoid the feet and CoM (level 1) are met at almost every step,
and the hands (level 2) at most: DAQP then solves the posture alone over a few free
directions (Menagerie's unitree_g1: 22 variables instead of 64, no soft level, no
``rho_soft`` bias, no polish); where nothing is active, the closed form's step is the
answer and DAQP is not called. Level-1 drift on the robot benchmark went from 1e-10 to
1e-17.

Which ``j`` to try (:func:`~diffik.solve.backends.elimination.next_guess`, shared with
the cascade's elimination, kept under :data:`GUESS`): as many as were met at the last
step's answer (a kept hierarchy's ``workspace``), all of them when nothing was active,
else (a one-off hierarchy) every leading equality level. A guess
whose optima miss the limits is tried once more with one level fewer, then the whole
hierarchy is solved (:mod:`diffik.solve.backends.hdaqp`).

**One direction left** (:func:`one_direction_step`: a 7-dof arm under a 6-d pose,
planar3 under its 2-d tip): the rest of the hierarchy is a problem in one variable ``t``
on ``dq = x_j + t u``, whose feasible set is the interval the hard rows leave; its
lexicographic optimum is the first level's that depends on ``t`` (or the minimum norm)
clipped to it. Exact, and no DAQP call: the cascade's rule for such a level
(:func:`~diffik.solve.backends.cascade_rows.box_direction_bounds`, the same interval).
"""

from __future__ import annotations

import math

import numpy as np

from ...hqp.box_limits import NO_BOUND
from ...hqp.linalg import RCOND, gram_conditioned
from ...hqp.problem import Hierarchy, Level
from .cascade_rows import box_direction_bounds, direction_bounds

__all__ = ["GUESS", "REDUCED", "last_level_qp", "one_direction_step", "reduced", "rows_on_z"]

#: The workspace key of the reduced hierarchies (by levels eliminated and freedom left).
REDUCED = "hdaqp_reduced"
#: The workspace key of the number of levels to eliminate at the next step.
GUESS = "hdaqp_prefix"


def rows_on_z(
    hierarchy: Hierarchy, x0: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hard rows on ``z`` (``dq = x0 + basis z``), two-sided: ``(A, lower, upper)``
    with ``lower <= A z <= upper``; a box gives its bounded dofs' rows ``basis[i]``
    (``lb - x0 <= . <= ub - x0``), the other rows ``G basis`` (``. <= h - G x0``, no
    lower bound); ``+-NO_BOUND`` where a side is unbounded (DAQP's infinity)."""
    r = basis.shape[1]
    parts, lower, upper = [], [], []
    box = hierarchy.box
    if box is not None:
        lb, ub = box
        bounded = np.flatnonzero((ub < NO_BOUND) | (lb > -NO_BOUND))
        parts.append(basis[bounded])
        upper.append(ub[bounded] - x0[bounded])
        lower.append(lb[bounded] - x0[bounded])
        general = hierarchy.general
        g = None if general is None or not general.size else hierarchy.G[general]
        h = None if g is None else hierarchy.h[general]
    else:
        g, h = hierarchy.G, hierarchy.h
    if g is not None and g.shape[0]:
        parts.append(g @ basis)
        upper.append(h - g @ x0)
        lower.append(np.full(g.shape[0], -NO_BOUND))
    if not parts:
        return np.zeros((0, r)), np.zeros(0), np.zeros(0)
    bu = np.concatenate(upper)
    np.minimum(bu, NO_BOUND, out=bu)
    bl = np.concatenate(lower)
    np.maximum(bl, -NO_BOUND, out=bl)
    return np.concatenate(parts), bl, bu


def reduced(hierarchy: Hierarchy, start: int, x0: np.ndarray, basis: np.ndarray) -> Hierarchy:
    """The levels ``start..p`` and the hard rows of ``hierarchy`` on ``z``, ``dq = x0 +
    basis z`` (module notes); no box (its bounded dofs become rows). A kept hierarchy
    (with a ``workspace``) reuses one reduced hierarchy per ``(start, r)`` and its own
    workspace, so DAQP's layout and model are reused from step to step."""
    r = basis.shape[1]
    levels = []
    for lv in hierarchy.levels[start:]:
        a, c = lv.A, lv.C
        levels.append(
            Level(a @ basis, lv.b - a @ x0, c @ basis, lv.d - c @ x0, lv.names)
            if c.shape[0]
            else Level(a @ basis, lv.b - a @ x0, np.zeros((0, r)), lv.d, lv.names)
        )
    a, lower, upper = rows_on_z(hierarchy, x0, basis)
    up, low = np.flatnonzero(upper < NO_BOUND), np.flatnonzero(lower > -NO_BOUND)
    g_red = np.concatenate([a[up], -a[low]])
    h_red = np.concatenate([upper[up], -lower[low]])
    rows = (slice(0, g_red.shape[0]),) if g_red.shape[0] else ()
    names = ("reduced",) if rows else ()
    space = hierarchy.workspace
    if space is None:
        return Hierarchy(levels, g_red, h_red, names, rows, r)
    cache: dict[tuple[int, int], Hierarchy] = space.setdefault(REDUCED, {})
    red = cache.get((start, r))
    if red is None:
        red = cache[(start, r)] = Hierarchy(levels, g_red, h_red, names, rows, r, workspace={})
    else:  # the same object each step: hdaqp_layout reuses its layout by identity
        red.levels, red.G, red.h, red.limit_names, red.limit_slices = (
            levels,
            g_red,
            h_red,
            names,
            rows,
        )
    return red


#: Largest condition number of the last level's Gram matrix on ``z`` for
#: :func:`last_level_qp` (DAQP factors it: its relative error grows with it).
QP_COND = 1e8


def last_level_qp(
    hierarchy: Hierarchy, x0: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    r"""The last level alone on ``z`` as one plain QP: ``(H, f, A, bu, bl)``, or None.

    With every level above the last eliminated (``dq = x0 + Z z``), the last level's
    equality rows ``M = A_p Z``, ``c = b_p - A_p x0`` give
    ``min 1/2 z^T M^T M z - (M^T c)^T z`` (``|M z - c|^2 / 2`` up to a constant) under
    two-sided rows: the bounded dofs of the box, ``lb - x0 <= Z z <= ub - x0``, and the
    other hard rows, ``G Z z <= h - G x0``. When ``M^T M`` is positive definite (its
    Cholesky factor's condition estimate at most :data:`QP_COND` squared-root) the
    optimum is unique: the minimum norm decides nothing, and no soft level is left for
    DAQP's ``rho_soft`` to bias. None otherwise (the level leaves freedom on ``z``, or
    has inequality rows): then the reduced hierarchy is solved as a hierarchy.
    """
    lv = hierarchy.levels[-1]
    if lv.C.shape[0] or lv.A.shape[0] < basis.shape[1]:
        return None
    m = lv.A @ basis
    c = lv.b - lv.A @ x0
    hess = m.T @ m
    if not gram_conditioned(hess, QP_COND):
        return None
    a, bl, bu = rows_on_z(hierarchy, x0, basis)
    if not a.shape[0]:
        return None
    return hess, -(c @ m), a, bu, bl


def one_direction_step(
    hierarchy: Hierarchy, start: int, x0: np.ndarray, u: np.ndarray
) -> np.ndarray | None:
    """The lexicographic optimum of levels ``start + 1..p`` (equality rows only) on ``dq =
    x0 + t u`` (``u`` (nv,) the one direction levels ``1..start`` leave, of unit norm)
    within the hard rows, or None when no ``t`` meets them (the eliminated levels' optima
    miss the limits; a row ``u`` cannot move that ``x0`` breaks by more than the
    cascade's ``FEASIBLE_TOL``).

    The first level whose ``A_k u`` is above the recursion's cut (``RCOND`` times
    ``max(|A_k u|, |A_k|)``) decides ``t``: its least-squares ``t`` clipped to the
    interval (the level is a convex parabola in ``t``; the ones after it cannot move
    ``t``). None decides: the minimum norm, ``t = -u^T x0`` clipped."""
    box, general = hierarchy.box, hierarchy.general
    bounds: tuple[float, float] | None = (-math.inf, math.inf)
    if box is not None and general is not None:
        bounds = box_direction_bounds(box[0], box[1], u, x0, 0.0, strict=True)
        if bounds is not None and general.size:
            bounds = _meet(
                bounds, _rows_interval(hierarchy.G[general], hierarchy.h[general], u, x0)
            )
    elif hierarchy.G.shape[0]:
        bounds = _rows_interval(hierarchy.G, hierarchy.h, u, x0)
    if bounds is None or not bounds[0] <= bounds[1]:
        return None
    t = None
    for lv in hierarchy.levels[start:]:
        col = lv.A @ u
        g = float(col @ col)
        top = math.sqrt(g)
        if top > RCOND * max(top, math.sqrt(float(np.vdot(lv.A, lv.A)))):
            t = float(col @ (lv.b - lv.A @ x0)) / g
            break
    if t is None:
        t = -float(u @ x0) / float(u @ u)
    t = min(max(t, bounds[0]), bounds[1])
    return x0 + t * u


def _rows_interval(
    g: np.ndarray, h: np.ndarray, u: np.ndarray, x0: np.ndarray
) -> tuple[float, float] | None:
    """:func:`~.cascade_rows.direction_bounds` of the rows ``g dq <= h`` (a row moves with
    ``t`` when ``(g_i u)^2 > 1e-20 |g_i|^2``, as there)."""
    norms = 1e-20 * np.einsum("ij,ij->i", g, g)
    return direction_bounds(g, h, norms, u, x0, 0.0, strict=True)


def _meet(a: tuple[float, float], b: tuple[float, float] | None) -> tuple[float, float] | None:
    """The intersection of two intervals (None: the second is None)."""
    if b is None:
        return None
    return max(a[0], b[0]), min(a[1], b[1])
