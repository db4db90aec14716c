r"""The inequality rows a cascade level sees: merged hard rows and the higher levels' locks.

The cascade (:mod:`diffik.solve.backends.cascade`) solves level ``k`` over ``z`` in
``dq = dq* + Z z``.
Every inequality it must respect is a row ``G dq <= h``: the hard limits (box limits
merged to one row per dof and side, :func:`merged_hard_rows`) and the inequality rows of the
higher levels with the slack each achieved (:func:`lock_slacks`); :func:`locked_rows`
writes them in ``z``: ``G Z z <= h - G dq*``.
A pinned direction (a box with ``lb == ub``, or two opposite rows of zero width) is not
passed as rows at all: :func:`pinned_start` fixes it before level 1 (``dq*`` and ``Z``
start from it), and :func:`locked_rows` then drops its rows, which ``Z`` cannot move.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...hqp.box_limits import NO_BOUND
from ...hqp.linalg import RCOND, svd

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

__all__ = [
    "FEASIBLE_TOL",
    "PIN_TOL",
    "SLACK_TOL",
    "box_direction_bounds",
    "box_rows",
    "direction_bounds",
    "lock_slacks",
    "locked_rows",
    "merged_hard_rows",
    "pinned_start",
    "start_rows",
]

#: Excess of ``G dq* - h`` (relative) still counted as meeting a locked row.
SLACK_TOL = 1e-6
#: Excess [rad] of ``G dq - h`` (relative to ``max(1, |h|)``) within which the eliminated
#: levels' optimum (or the closed form's step) counts as meeting a hard row
#: (:func:`start_rows`).
FEASIBLE_TOL = 1e-11

#: Width [rad, per unit row norm] up to which a two-sided bound counts as pinned: a box
#: ``ub - lb <= PIN_TOL`` (range recovery pins a joint far outside its range at exactly
#: ``lb == ub = -v_max dt``, :mod:`diffik.hqp.range_recovery`), or two opposite rows
#: ``g dq <= h_1``, ``-g dq <= h_2`` with ``|h_1 + h_2| <= PIN_TOL |g|``. The direction is
#: fixed at the midpoint, within ``PIN_TOL / 2`` of both bounds: far below every solver's
#: tolerance (1e-8 at best, :data:`diffik.solve.registry.SOLVERS`).
PIN_TOL = 1e-12


def lock_slacks(
    lv: Level, dq: np.ndarray, g_lock: np.ndarray, h_lock: np.ndarray, norms: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add level ``lv``'s inequality rows, with the slacks it achieved, to the locks
    (and 1e-20 times their squared norms to ``norms``)."""
    s_star = np.maximum(lv.C @ dq - lv.d, 0.0)
    return (
        np.vstack([g_lock, lv.C]),
        np.concatenate([h_lock, lv.d + s_star]),
        np.concatenate([norms, 1e-20 * np.add.reduce(lv.C * lv.C, 1)]),
    )


def box_rows(hierarchy: Hierarchy) -> np.ndarray:
    """``[I; -I]`` (2 nv, nv), kept in ``hierarchy.workspace`` when it has one (writable:
    DAQP refuses read-only buffers; nothing here writes to it)."""
    nv = hierarchy.nv
    space = hierarchy.workspace
    rows = None if space is None else space.get("box_rows")
    if rows is None or rows.shape[1] != nv:
        rows = np.vstack([np.eye(nv), -np.eye(nv)])
        if space is not None:
            space["box_rows"] = rows
    return rows


def merged_hard_rows(hierarchy: Hierarchy) -> tuple[np.ndarray, np.ndarray]:
    """The hard rows with the box limits merged: one upper and one lower row per dof.

    ConfigurationLimit and VelocityLimit give two parallel rows per dof and direction;
    active together they are linearly dependent, which active-set solvers (quadprog)
    fail on. ``hierarchy.box`` is their intersection; a dof no limit bounds
    (``+-NO_BOUND`` or ``+-inf``) gets no row.
    """
    if hierarchy.box is None:
        return hierarchy.G, hierarchy.h
    lb, ub = hierarchy.box
    general = hierarchy.general
    if general is not None and not general.size:
        h = np.concatenate([ub, -lb])
        if float(np.abs(h).max()) < NO_BOUND:  # every dof bounded (NaN: max is NaN)
            return box_rows(hierarchy), h
    up, low = np.abs(ub) < NO_BOUND, np.abs(lb) < NO_BOUND  # NaN: not a bound
    eye = np.eye(hierarchy.nv)
    g_gen = hierarchy.G if general is None else hierarchy.G[general]
    h_gen = hierarchy.h if general is None else hierarchy.h[general]
    return (
        np.vstack([g_gen, eye[up], -eye[low]]),
        np.concatenate([h_gen, ub[up], -lb[low]]),
    )


def locked_rows(
    g_lock: np.ndarray,
    h_lock: np.ndarray,
    norms: np.ndarray,
    z_basis: np.ndarray | None,
    dq: np.ndarray | None,
    relax: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The inequality rows ``G dq <= h`` seen by ``z`` in ``dq* + Z z``: ``G Z z <= h - G dq*``.

    Rows that ``Z`` cannot move (``G_i Z = 0``, their direction is locked by the higher
    levels) are dropped: they hold or not whatever ``z``. The right-hand side is kept
    ``>= 0`` so ``z = 0`` stays feasible when ``dq*`` exceeds a row by no more than
    ``SLACK_TOL`` (relative; a solver's own tolerance); the row then forbids any further
    excess. Larger excesses are kept: the solver then reports the infeasibility.
    ``relax > 0`` floors it at ``relax`` instead: a vertex where more rows are active
    than ``z`` has dimensions (all joints at their velocity limit) is degenerate, and
    quadprog's dual active set reports it inconsistent (measured: 9 of 80 arm steps; 0
    with ``relax = 1e-10``). ``z_basis = None`` means nothing is locked (``Z = I``);
    ``dq = None`` means ``dq* = 0``: then the rows are returned as they are. ``norms``
    holds ``1e-20`` times the squared row norms of ``g_lock``.
    """
    if not g_lock.shape[0]:
        return g_lock[:, : g_lock.shape[1] if z_basis is None else z_basis.shape[1]], h_lock
    if dq is None:
        if z_basis is None:
            return g_lock, h_lock
        h = h_lock
    else:
        h = h_lock - g_lock @ dq
    low = float(np.minimum.reduce(h))
    if low < relax:
        if low > -SLACK_TOL:  # every row met (max(1, |h|) >= 1): just the floor
            h = np.maximum(h, relax)
        else:
            small = h > -SLACK_TOL * np.maximum(1.0, np.abs(h_lock))  # met, to a tolerance
            h = np.where(small, np.maximum(h, relax), h)
    if z_basis is None:
        return g_lock, h
    g = g_lock @ z_basis
    moving = np.add.reduce(g * g, 1) > norms  # norms: 1e-20 |G_i|^2
    if np.count_nonzero(moving) < moving.size:
        g, h = g[moving], h[moving]
    return g, h


def start_rows(
    g_lock: np.ndarray,
    h_lock: np.ndarray,
    norms: np.ndarray,
    z_basis: np.ndarray,
    x0: np.ndarray,
    relax: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The hard rows ``G Z z <= h - G x0`` of the first QP after the eliminated levels
    (``dq = x0 + Z z``, their optima), or None when those optima miss a row.

    Unlike :func:`locked_rows`, ``x0`` is no accepted step: it may violate rows. A row it
    violates by more than :data:`FEASIBLE_TOL` keeps its negative right-hand side (the QP
    must move it back, or reports that it cannot); a row ``Z`` cannot move (``G_i Z = 0``)
    that ``x0`` violates so means the optima miss the hard rows: None. The other rows are
    floored at ``relax`` as there.
    """
    h = h_lock - g_lock @ x0
    g = g_lock @ z_basis
    moving = np.add.reduce(g * g, 1) > norms  # norms: 1e-20 |G_i|^2
    low = float(np.minimum.reduce(h)) if h.size else 0.0
    if low < relax:
        met = h >= -FEASIBLE_TOL * np.maximum(1.0, np.abs(h_lock))
        if not (met | moving).all():
            return None
        h = np.where(met, np.maximum(h, relax), h)
    if np.count_nonzero(moving) < moving.size:
        g, h = g[moving], h[moving]
    return g, h


def direction_bounds(
    g_lock: np.ndarray,
    h_lock: np.ndarray,
    norms: np.ndarray,
    direction: np.ndarray,
    dq: np.ndarray,
    relax: float,
    strict: bool = False,
) -> tuple[float, float] | None:
    """``[lo, hi]``: the ``t`` for which ``dq + t u`` (``u = direction``, (nv,)) meets the
    rows :func:`locked_rows` (``strict``: :func:`start_rows`) would give for ``Z = u``, with
    the same floors, without writing them out (a level with one direction left is a QP
    in one variable). None where :func:`start_rows` is None. ``lo > hi``: no ``t`` does.
    A loop over Python floats: a handful of rows, cheaper than a dozen numpy calls."""
    c = (g_lock @ direction).tolist()
    n = norms.tolist()
    return _interval(
        c,
        (h_lock - g_lock @ dq).tolist(),
        h_lock.tolist(),
        [x * x > y for x, y in zip(c, n, strict=True)],
        relax,
        strict,
    )


def box_direction_bounds(
    lb: np.ndarray,
    ub: np.ndarray,
    direction: np.ndarray,
    dq: np.ndarray,
    relax: float,
    strict: bool = False,
) -> tuple[float, float] | None:
    """:func:`direction_bounds` for the rows of :func:`merged_hard_rows` when they are the
    box alone (``[I; -I] dq <= [ub; -lb]``, unit rows, every dof bounded), from the bounds
    themselves: the same rows, the same floors (:func:`_floor`), no product."""
    tol = FEASIBLE_TOL if strict else SLACK_TOL
    lo, hi = -math.inf, math.inf
    for c, d, low, up in zip(
        direction.tolist(), dq.tolist(), lb.tolist(), ub.tolist(), strict=True
    ):
        on = c * c > 1e-20  # 1e-20 |G_i|^2 of a unit row
        h_up, h_low = up - d, d - low  # the slacks of the rows dq_i <= ub_i, -dq_i <= -lb_i
        if h_up < relax:
            h_up = _floor(h_up, up, relax, tol, strict, on)
            if h_up is None:
                return None
        if h_low < relax:
            h_low = _floor(h_low, -low, relax, tol, strict, on)
            if h_low is None:
                return None
        if on:
            if c > 0.0:  # c t <= h_up, -c t <= h_low
                hi = min(hi, h_up / c)
                lo = max(lo, -h_low / c)
            else:
                lo = max(lo, h_up / c)
                hi = min(hi, -h_low / c)
    return lo, hi


def _floor(h: float, h0: float, relax: float, tol: float, strict: bool, on: bool) -> float | None:
    """One row's slack ``h < relax`` after the floors of :func:`locked_rows` (``strict``:
    :func:`start_rows`): ``relax`` when met to ``tol`` (relative to ``max(1, |h0|)``,
    ``h0`` the row's own bound), else ``h`` itself, or None (``strict``, a row ``on`` is
    False for: no ``t`` moves it).

    :func:`locked_rows` floors every row when all are met to ``SLACK_TOL`` in absolute
    terms, else the rows met to it relatively: one rule, since ``max(1, |h0|) >= 1``.
    """
    if h >= -tol * max(1.0, abs(h0)):
        return relax
    if strict and not on:
        return None
    return h


def _interval(
    c_list: list[float],
    h_list: list[float],
    h0_list: list[float],
    moving: list[bool],
    relax: float,
    strict: bool,
) -> tuple[float, float] | None:
    """``[lo, hi]`` of ``t`` with ``c_i t <= h_i`` for the rows ``i`` that move (``h0``:
    the rows' own bounds, for the relative tolerances), after the floors of
    :func:`locked_rows` (``strict``: :func:`start_rows`; None where that is None)."""
    tol = FEASIBLE_TOL if strict else SLACK_TOL
    lo, hi = -math.inf, math.inf
    for c, slack, h0, on in zip(c_list, h_list, h0_list, moving, strict=True):
        h = _floor(slack, h0, relax, tol, strict, on) if slack < relax else slack
        if h is None:
            return None
        if on:
            if c > 0.0:
                hi = min(hi, h / c)
            else:
                lo = max(lo, h / c)
    return lo, hi


def pinned_start(
    hierarchy: Hierarchy, g_lock: np.ndarray, h_lock: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(dq0, Z)``: the pinned directions fixed at their value, or ``None`` if none is.

    A pinned dof's pair of opposite rows is a degenerate vertex for an active-set solver:
    quadprog's dual method adds one, then finds the other violated by a rounding and
    linearly dependent on it, and reports "constraints are inconsistent" (measured on
    planar3 stretched at ``q = [5, 0, 0]``, ``dt = 1e-3``: joint 1 pinned at ``-v_max dt``,
    a rank-1 level 1). The cascade instead starts from ``dq* = dq0`` (the pinned values;
    the minimum-norm point of the pinned equalities ``E dq = f``) with ``Z`` an orthonormal
    basis of ``E``'s null space (the identity's free columns for box pins), exactly as a
    higher level's locked equality rows; every solver then sees only the free directions.

    ``None`` as well when the pins contradict each other (``|E dq0 - f| > PIN_TOL``) or a
    hard row that only the pinned directions move does not hold at ``dq0`` (by more than
    ``PIN_TOL``): the solver then gets the rows as they are and reports the infeasibility.
    ``g_lock, h_lock`` are :func:`merged_hard_rows`.
    """
    nv = hierarchy.nv
    rows: list[np.ndarray] = []
    values: list[float] = []
    box_pins = np.zeros(nv, dtype=bool)
    box_mid = np.zeros(nv)
    if hierarchy.box is not None:
        lb, ub = hierarchy.box
        width = ub - lb
        if float(np.minimum.reduce(width)) <= PIN_TOL:  # NaN: never pinned
            box_pins = (np.abs(width) <= PIN_TOL) & (np.abs(lb) < NO_BOUND)  # not an empty box
            box_mid[box_pins] = 0.5 * (lb[box_pins] + ub[box_pins])
    general = hierarchy.general
    if general is None or general.size > 1:
        g_gen = hierarchy.G if general is None else hierarchy.G[general]
        h_gen = hierarchy.h if general is None else hierarchy.h[general]
        norm = np.sqrt(np.add.reduce(g_gen * g_gen, 1))
        # A zero-width pair has e_i + e_j in [-PIN_TOL, PIN_TOL] (e = h / |g|): one of
        # them has e <= PIN_TOL / 2; a hierarchy without such a row costs nothing more.
        cand = np.flatnonzero((h_gen <= 0.5 * PIN_TOL * norm) & (norm > 0.0))
        if cand.size:
            ok = norm > 0.0
            unit = np.zeros_like(g_gen)
            unit[ok] = g_gen[ok] / norm[ok, None]
            e = np.full(h_gen.shape, np.inf)
            e[ok] = h_gen[ok] / norm[ok]
            opposite = (unit[cand] @ unit.T <= -1.0 + 1e-12) & (
                np.abs(e[cand, None] + e[None, :]) <= PIN_TOL
            )
            for i, hits in zip(cand.tolist(), opposite, strict=True):
                if hits.any():
                    j = int(np.flatnonzero(hits)[0])
                    rows.append(unit[i])
                    values.append(0.5 * float(e[i] - e[j]))
    if not rows:
        if not box_pins.any():
            return None
        dq0 = box_mid
        z_basis = np.eye(nv)[:, ~box_pins]
    else:
        e_rows = np.vstack([np.eye(nv)[box_pins], np.array(rows)])
        f = np.concatenate([box_mid[box_pins], values])
        u, s, vt = svd(e_rows)
        rank = int(np.count_nonzero(s > RCOND * s[0]))
        dq0 = vt[:rank].T @ ((u[:, :rank].T @ f) / s[:rank])
        if np.abs(e_rows @ dq0 - f).max() > PIN_TOL:
            return None  # contradicting pins
        z_basis = vt[rank:].T
    if g_lock.shape[0]:
        g = g_lock @ z_basis
        fixed = np.add.reduce(g * g, 1) <= 1e-20 * np.add.reduce(g_lock * g_lock, 1)
        if fixed.any() and np.any(g_lock[fixed] @ dq0 > h_lock[fixed] + PIN_TOL):
            return None  # a row only the pins move is broken: the solver reports it
    return dq0, z_basis
