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
then). Exit flag 2 is DAQP's normal success for hierarchies.

Damping: a damped level would have to be damped relative to the higher
levels' step, which a single lexicographic call cannot express; ``damping > 0``
is accepted only through the cascade and the closed form (here it is refused).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import daqp
import numpy as np

from .exceptions import InvalidInput, SolverFailure
from .hard_limits import check_feasible

if TYPE_CHECKING:
    from .hierarchy import Hierarchy

_EQ = 5  # DAQP's sense flag of an equality row
_INF = 1e30  # DAQP's infinity
#: DAQP exit flags that mean success (1: optimal, 2: optimal soft/hierarchical).
SUCCESS = (1, 2)
#: Rows whose squared norms differ by more than this (relative) are lifted.
EQUAL_NORMS = 1e-12


def _needs_lift(rows: np.ndarray) -> bool:
    """Whether DAQP's row normalization would change the level's metric.

    A level whose rows all have the same (nonzero) norm is met in the true least-squares
    metric up to a scale, so it needs no slack lifting; one row never does.
    """
    m = rows.shape[0]
    if m == 0:
        return False
    norms = np.einsum("ij,ij->i", rows, rows)
    top = norms.max()
    if top == 0.0:
        return True
    return m > 1 and top - norms.min() > EQUAL_NORMS * top


@dataclass
class _Layout:
    """The constant part of the lifted problem for one shape of hierarchy."""

    n: int
    nb: int
    H: np.ndarray
    a: np.ndarray
    bu: np.ndarray
    bl: np.ndarray
    sense: np.ndarray
    breaks: np.ndarray
    # (row block in A, soft?) per level: where A_k and C_k go.
    eq_rows: list[slice]
    ineq_rows: list[slice]
    general_rows: slice


_LAYOUTS: dict[tuple[Any, ...], _Layout] = {}


def _layout(key: tuple[Any, ...]) -> _Layout:
    """Build (once per key) the template of the lifted problem."""
    cached = _LAYOUTS.get(key)
    if cached is not None:
        return cached
    nv, nb, n_gen, shape = key
    n_s = sum(m for m, _, lift_a, _ in shape if lift_a)
    n_t = sum(p for _, p, _, lift_c in shape if lift_c)
    n = nv + n_s + n_t
    n_lift = n_s + n_t
    n_soft = sum(m + p for m, p, _, _ in shape)
    n_rows = n_gen + n_lift + n_soft
    a = np.zeros((n_rows, n))
    bu = np.full(nb + n_rows, _INF)
    bl = np.full(nb + n_rows, -_INF)
    sense = np.zeros(nb + n_rows, dtype=np.int32)
    eq_rows: list[slice] = []
    ineq_rows: list[slice] = []
    row, col, soft = n_gen, nv, n_gen + n_lift
    breaks = [nb + n_gen + n_lift]
    for m, p, lift_a, lift_c in shape:
        for size, lift, is_eq, out in ((m, lift_a, True, eq_rows), (p, lift_c, False, ineq_rows)):
            if size == 0:
                out.append(slice(0, 0))
                continue
            eye = np.eye(size)
            if lift:  # hard: rows dq - slack (= or <=) value; soft: slack (= or <=) 0
                out.append(slice(row, row + size))
                a[row : row + size, col : col + size] = -eye
                a[soft : soft + size, col : col + size] = eye
                bu[nb + soft : nb + soft + size] = 0.0
                if is_eq:
                    bl[nb + soft : nb + soft + size] = 0.0
                    sense[nb + row : nb + row + size] = _EQ
                    sense[nb + soft : nb + soft + size] = _EQ
                row, col = row + size, col + size
            else:  # soft rows directly on dq
                out.append(slice(soft, soft + size))
                if is_eq:
                    sense[nb + soft : nb + soft + size] = _EQ
            soft += size
        if m or p:
            breaks.append(nb + soft)
    layout = _Layout(
        n,
        nb,
        np.eye(n),
        a,
        bu,
        bl,
        sense,
        np.asarray(breaks, dtype=np.int32),
        eq_rows,
        ineq_rows,
        slice(0, n_gen),
    )
    if len(_LAYOUTS) > 256:
        _LAYOUTS.clear()
    _LAYOUTS[key] = layout
    return layout


def lift(hierarchy: Hierarchy) -> dict[str, np.ndarray]:
    """The one-call problem of ``hierarchy``: ``H, A, bupper, blower, sense, break_points``.

    Box limits (``hierarchy.box``) become DAQP's simple bounds on ``dq``; the other
    hard rows, and the lifted rows ``A_k dq - s_k = b_k``, ``C_k dq - t_k <= d_k``, form
    the hard group; each level's group holds its soft rows (``s_k = 0``, ``t_k <= 0``,
    or the level's own rows when they need no lifting, see :func:`_needs_lift`).

    Returns:
        A dict of the arrays handed to ``daqp.solve``; ``x[:nv]`` of its solution is ``dq``.
    """
    nv = hierarchy.nv
    box = hierarchy.box
    if box is not None:
        general = hierarchy.general
        g = hierarchy.G if general is None else hierarchy.G[general]
        h = hierarchy.h if general is None else hierarchy.h[general]
    else:
        g, h = hierarchy.G, hierarchy.h
    nb = nv if box is not None else 0
    shape = tuple(
        (lv.A.shape[0], lv.C.shape[0], _needs_lift(lv.A), _needs_lift(lv.C))
        for lv in hierarchy.levels
    )
    lay = _layout((nv, nb, g.shape[0], shape))
    a, bu, bl = lay.a.copy(), lay.bu.copy(), lay.bl.copy()
    if box is not None:
        bl[:nv], bu[:nv] = box
    if g.shape[0]:
        a[lay.general_rows, :nv] = g
        bu[nb : nb + g.shape[0]] = h
    for lv, eq, ineq in zip(hierarchy.levels, lay.eq_rows, lay.ineq_rows, strict=True):
        if eq.stop > eq.start:
            a[eq, :nv] = lv.A
            bu[nb + eq.start : nb + eq.stop] = lv.b
            bl[nb + eq.start : nb + eq.stop] = lv.b
        if ineq.stop > ineq.start:
            a[ineq, :nv] = lv.C
            bu[nb + ineq.start : nb + ineq.stop] = lv.d
    return {
        "H": lay.H,
        "A": a,
        "bupper": bu,
        "blower": bl,
        "sense": lay.sense.copy(),
        "break_points": lay.breaks,
    }


def solve_hdaqp(
    hierarchy: Hierarchy, solver: str = "hdaqp", damping: float = 0.0, **settings: Any
) -> np.ndarray:
    """Solve ``hierarchy`` with one ``daqp.solve`` call.

    Args:
        hierarchy: the problem.
        solver: ignored (always ``"hdaqp"``).
        damping: must be 0 (see the module notes).
        settings: DAQP settings (``primal_tol``, ``iter_limit``, ...), passed untouched.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        SolverFailure: DAQP's exit flag is not a success (1 or 2).
        InfeasibleLimits: it failed and the hard rows alone are infeasible (a linear
            program decides; DAQP's hierarchical exit flag 3 covers both this and an
            iteration limit).
    """
    if damping != 0.0:
        raise InvalidInput(
            f"the hdaqp backend cannot damp a level (damping={damping!r}): "
            "use the cascade (any qpsolvers name) or closed-form for damping > 0"
        )
    problem = lift(hierarchy)
    try:
        x, _, flag, _ = daqp.solve(
            problem["H"],
            None,
            problem["A"],
            problem["bupper"],
            problem["blower"],
            problem["sense"],
            break_points=problem["break_points"],
            **settings,
        )
    except (TypeError, ValueError) as exc:
        raise SolverFailure("hdaqp", None, f"{type(exc).__name__}: {exc}", problem) from exc
    if flag not in SUCCESS:
        if hierarchy.G.shape[0]:
            check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
        raise SolverFailure("hdaqp", None, f"DAQP exit flag {flag}", problem)
    return np.asarray(x[: hierarchy.nv], dtype=float)
