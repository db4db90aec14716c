"""What a solve reports: :class:`IKResult`, :class:`HierarchySolution`, residuals, active limits.

Level ``k``'s residual is ``sqrt(|A_k dq - b_k|^2 + |max(C_k dq - d_k, 0)|^2)``; a hard
row is active within :data:`ACTIVE_TOL` of its bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .problem import Hierarchy

#: A hard row ``i`` counts as active when ``G_i dq >= h_i - ACTIVE_TOL * max(1, |h_i|)``.
ACTIVE_TOL = 1e-6


@dataclass
class HierarchySolution:
    """What :func:`solve_hierarchy` returns.

    Attributes:
        dq: (nv,) the tangent step [rad].
        level_residuals: per level ``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)``.
        active_limits: names of hard limits with a row active (see ``ACTIVE_TOL``).
        backend: ``"cascade"``, ``"hdaqp"`` or ``"closed-form"``.
        solver: the solver name as asked.
        solve_time: wall time of the solve [s].
        fallback: the safe answer used instead (see :mod:`diffik.solve.fallback`), if any.
    """

    dq: np.ndarray
    level_residuals: tuple[float, ...]
    active_limits: tuple[str, ...]
    backend: str
    solver: str
    solve_time: float
    fallback: str | None = None


@dataclass(frozen=True)
class IKResult:
    """What :func:`solve_ik_result` returns.

    Attributes:
        v: (nv,) tangent velocity [rad/s], ``dq / dt``.
        dq: (nv,) tangent step [rad].
        level_residuals: per level ``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)``.
        active_limits: names of hard limits with at least one row active.
        backend: ``"cascade"``, ``"hdaqp"`` or ``"closed-form"`` (``"none"``: zero velocity).
        solver: the solver name as asked.
        solve_time: wall time of build and solve [s].
        fallback: which safe answer was used instead of the asked solver's:
            ``None``, ``"solver:<name>"``, ``"clipped"`` or ``"zero"``
            (:mod:`diffik.solve.fallback`).
    """

    v: np.ndarray
    dq: np.ndarray
    level_residuals: tuple[float, ...]
    active_limits: tuple[str, ...]
    backend: str
    solver: str
    solve_time: float
    fallback: str | None = field(default=None)


def level_residual(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, dq: np.ndarray
) -> float:
    """``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)`` for rows A (m, nv), C (p, nv): the one
    residual of a level (the report's, the benchmark's).

    (Without inequality rows that part is skipped: the same figure, a few numpy calls
    fewer per control step.)
    """
    r = a @ dq
    r -= b
    total = float(r @ r)
    if c.shape[0]:
        s = c @ dq
        s -= d
        np.maximum(s, 0.0, out=s)
        total += float(s @ s)
    return math.sqrt(total)


def level_residuals(hierarchy: Hierarchy, dq: np.ndarray) -> tuple[float, ...]:
    """Per level :func:`level_residual`."""
    return tuple([level_residual(lv.A, lv.b, lv.C, lv.d, dq) for lv in hierarchy.levels])


def violation(g: np.ndarray, h: np.ndarray, dq: np.ndarray, relative: bool = False) -> float:
    """The largest violation of hard rows ``G dq <= h``, G (r, nv), h (r,): the one measure.

    ``max(0, max_i (G_i dq - h_i) / s_i)`` [rad], ``s_i = max(1, |h_i|)`` when ``relative``
    (the step check's, :func:`worst_violation`; not for rows of infinite ``h``), else 1
    (the benchmark's); 0.0 without rows.
    """
    if not g.shape[0]:
        return 0.0
    excess = g @ dq - h
    worst = float(excess.max())
    if worst <= 0.0:  # every row holds: 0 whatever the scaling
        return 0.0
    if relative:  # a row of h = +inf has excess -inf and keeps it (no inf / inf)
        scale = np.maximum(1.0, np.abs(h))
        np.divide(excess, scale, out=excess, where=scale < np.inf)
        worst = float(excess.max())
    return max(0.0, worst)


def worst_violation(hierarchy: Hierarchy, dq: np.ndarray) -> float:
    """``max_i (G_i dq - h_i) / max(1, |h_i|)``, 0 when every row holds [rad]."""
    return violation(hierarchy.G, hierarchy.h, dq, relative=True)


def active_limits(hierarchy: Hierarchy, dq: np.ndarray) -> tuple[str, ...]:
    """Names of the hard limits with a row within ``ACTIVE_TOL`` of its bound."""
    if not hierarchy.limit_names:
        return ()
    h = hierarchy.h
    threshold = np.abs(h)
    np.maximum(threshold, 1.0, out=threshold)
    threshold *= -ACTIVE_TOL
    threshold += h
    active = (hierarchy.G @ dq >= threshold).tolist()
    return tuple(
        name
        for name, rows in zip(hierarchy.limit_names, hierarchy.limit_slices, strict=True)
        if True in active[rows]
    )
