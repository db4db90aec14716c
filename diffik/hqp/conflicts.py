"""Which hard limits contradict each other, when no step satisfies them all.

A backend that fails on infeasible hard rows raises
:class:`~diffik.exceptions.InfeasibleLimits` after a linear program confirms that no
``dq`` satisfies ``G dq <= h``. :func:`explain_infeasible` then finds an *irreducible*
conflicting set of limits by a deletion filter (Chinneck and Dravnieks 1991): drop each
limit in turn and keep it dropped if the rest is still infeasible; what remains is a
set in which every limit matters. The message names those limits (position among the
limits with rows, and class) and the bounds that clash where the rows are boxes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.optimize

from ..exceptions import InfeasibleLimits
from .problem import Hierarchy


def feasible(g: np.ndarray, h: np.ndarray) -> bool:
    """Whether some ``dq`` satisfies ``g dq <= h``: the one feasibility test (a linear
    program, HiGHS through SciPy; run only after a solver failed)."""
    if not g.shape[0]:
        return True
    res = scipy.optimize.linprog(
        np.zeros(g.shape[1]), A_ub=g, b_ub=h, bounds=[(None, None)] * g.shape[1], method="highs"
    )
    return bool(res.status != 2)


def check_feasible(g: np.ndarray, h: np.ndarray, names: Sequence[str]) -> None:
    """Raise :class:`InfeasibleLimits` if no ``dq`` satisfies ``g dq <= h`` (:func:`feasible`).

    Called by the backends only after a solver failed, to tell contradictory limits from a
    solver's own failure (:func:`explain_infeasible` then names the conflicting limits).
    """
    if not feasible(g, h):
        raise InfeasibleLimits(
            f"the hard limits {', '.join(names) or '(unnamed rows of G)'} contradict each "
            "other: no step satisfies G dq <= h"
        )


def conflicting_limits(hierarchy: Hierarchy) -> list[int] | None:
    """Indices (into ``hierarchy.limit_names``) of an irreducible infeasible set of limits.

    Returns:
        ``None`` when the hard rows are feasible.
    """
    slices = hierarchy.limit_slices
    if feasible(hierarchy.G, hierarchy.h):
        return None
    keep = list(range(len(slices)))
    for i in list(keep):
        trial = [j for j in keep if j != i]
        parts = [np.arange(slices[j].start, slices[j].stop) for j in trial]
        rows = np.concatenate(parts) if parts else np.zeros(0, dtype=int)
        if not feasible(hierarchy.G[rows], hierarchy.h[rows]):
            keep = trial
    return keep


def _box_detail(hierarchy: Hierarchy, members: list[int]) -> str:
    """``"; dof 2: limit 1 allows dq <= -0.1, limit 2 allows dq >= 0.2"`` for box rows."""
    g, h = hierarchy.G, hierarchy.h
    nv = hierarchy.nv
    ub = {j: np.full(nv, np.inf) for j in members}
    lb = {j: np.full(nv, -np.inf) for j in members}
    for j in members:
        for r in range(hierarchy.limit_slices[j].start, hierarchy.limit_slices[j].stop):
            nz = np.flatnonzero(g[r])
            if nz.size != 1:
                return ""
            i, c = int(nz[0]), float(g[r, nz[0]])
            if c > 0:
                ub[j][i] = min(ub[j][i], h[r] / c)
            else:
                lb[j][i] = max(lb[j][i], h[r] / c)
    for i in range(nv):
        low = max(members, key=lambda j: lb[j][i])
        high = min(members, key=lambda j: ub[j][i])
        if lb[low][i] > ub[high][i]:
            return (
                f"; on dof {i}, limit {low + 1} asks dq >= {lb[low][i]:.6g} and limit "
                f"{high + 1} asks dq <= {ub[high][i]:.6g} [rad]"
            )
    return ""


def explain_infeasible(hierarchy: Hierarchy, original: InfeasibleLimits) -> InfeasibleLimits:
    """An :class:`InfeasibleLimits` naming the limits that conflict (or ``original``)."""
    members = conflicting_limits(hierarchy)
    names = hierarchy.limit_names
    if not members or len(names) < 2:
        return original
    labels = [f"limit {j + 1} ({names[j]})" for j in members]
    if len(labels) == 1:
        text = (
            f"the hard limit {labels[0]} is infeasible by itself: its rows admit no "
            "step dq (G dq <= h)"
        )
    else:
        listed = ", ".join(labels[:-1]) + f" and {labels[-1]}"
        text = (
            f"the hard limits {listed} contradict each other: no step dq satisfies them "
            "all (G dq <= h)"
        )
    others = [f"{names[j]}" for j in range(len(names)) if j not in members]
    if others:
        text += f"; the other limits ({', '.join(others)}) are not involved"
    return InfeasibleLimits(text + _box_detail(hierarchy, members))
