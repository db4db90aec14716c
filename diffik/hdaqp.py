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

from typing import TYPE_CHECKING, Any

import daqp
import numpy as np

from .exceptions import InfeasibleLimits, InvalidInput, SolverFailure

if TYPE_CHECKING:
    from .hierarchy import Hierarchy

_EQ = 5  # DAQP's sense flag of an equality row
#: DAQP exit flags that mean success (1: optimal, 2: optimal soft/hierarchical).
SUCCESS = (1, 2)
#: DAQP exit flags that mean the hard group is infeasible.
INFEASIBLE = (-1,)


def lift(hierarchy: Hierarchy) -> dict[str, np.ndarray]:
    """The lifted one-call problem of ``hierarchy``: ``H, A, bupper, blower, sense, break_points``.

    Returns:
        A dict of the arrays handed to ``daqp.solve``; ``x[:nv]`` of its solution is ``dq``.
    """
    nv = hierarchy.nv
    levels = hierarchy.levels
    ms = [lv.A.shape[0] for lv in levels]
    ps = [lv.C.shape[0] for lv in levels]
    n_s, n_t = sum(ms), sum(ps)
    n = nv + n_s + n_t
    n_g = hierarchy.G.shape[0]
    n_hard = n_g + n_s + n_t
    n_rows = n_hard + n_s + n_t
    a = np.zeros((n_rows, n))
    bu = np.empty(n_rows)
    bl = np.full(n_rows, -1e30)
    sense = np.zeros(n_rows, dtype=np.int32)
    a[:n_g, :nv] = hierarchy.G
    bu[:n_g] = hierarchy.h
    row, col_s, col_t = n_g, nv, nv + n_s
    soft = n_hard
    breaks = [n_hard]
    for lv, m, p in zip(levels, ms, ps, strict=True):
        if m:
            a[row : row + m, :nv] = lv.A
            a[row : row + m, col_s : col_s + m] = -np.eye(m)
            bu[row : row + m] = bl[row : row + m] = lv.b
            sense[row : row + m] = _EQ
            a[soft : soft + m, col_s : col_s + m] = np.eye(m)
            bu[soft : soft + m] = bl[soft : soft + m] = 0.0
            sense[soft : soft + m] = _EQ
            row, col_s, soft = row + m, col_s + m, soft + m
        if p:
            a[row : row + p, :nv] = lv.C
            a[row : row + p, col_t : col_t + p] = -np.eye(p)
            bu[row : row + p] = lv.d
            a[soft : soft + p, col_t : col_t + p] = np.eye(p)
            bu[soft : soft + p] = 0.0
            row, col_t, soft = row + p, col_t + p, soft + p
        if m or p:
            breaks.append(soft)
    return {
        "H": np.eye(n),
        "A": a,
        "bupper": bu,
        "blower": bl,
        "sense": sense,
        "break_points": np.asarray(breaks, dtype=np.int32),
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
        SolverFailure: DAQP's exit flag is not a success.
        InfeasibleLimits: DAQP reports the hard rows infeasible.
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
        if flag in INFEASIBLE and hierarchy.G.shape[0]:
            raise InfeasibleLimits(
                f"the hard limits {', '.join(hierarchy.limit_names)} contradict each other "
                f"(DAQP exit flag {flag}): no step satisfies G dq <= h"
            )
        raise SolverFailure("hdaqp", None, f"DAQP exit flag {flag}", problem)
    return np.asarray(x[: hierarchy.nv], dtype=float)
