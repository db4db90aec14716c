r"""The closed-form backend: the recursive task-priority projector.

For a hierarchy of equality rows only, level ``k`` asking ``A_k dq = b_k``,

.. math::

    dq_k = dq_{k-1} + (A_k P_{k-1})^\# (b_k - A_k dq_{k-1}), \qquad
    P_k = P_{k-1} - (A_k P_{k-1})^+ (A_k P_{k-1}),

with ``X^# = X^T (X X^T + l^2 I)^{-1}`` the damped pseudo-inverse (Chiaverini
1997; ``l = damping``, 0 gives the Moore-Penrose one with the relative cut-off
:data:`diffik.hqp.projector.RCOND`). It is the exact lexicographic least-squares
optimum and, after the last level, the minimum-norm one.

Inequality rows inside a level cannot be honoured by a projector: they are
refused with :class:`~diffik.exceptions.LimitsNotSupported`. Hard limits are
accepted only when the step satisfies them all (to :data:`LIMIT_TOL`): the
unconstrained lexicographic optimum is then also the constrained one, so the
answer is exact; otherwise the call is refused the same way.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ...exceptions import InvalidInput, LimitsNotSupported
from ..registry import available_solvers, register
from .elimination import leading_optimum

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy

#: Slack [rad] allowed on ``G dq <= h`` before the closed form refuses hard limits.
LIMIT_TOL = 1e-9


def _refuse(what: str) -> LimitsNotSupported:
    others = [s for s in available_solvers() if s != "closed-form"]
    return LimitsNotSupported(
        f"the closed-form backend cannot honour {what}; "
        f"use one of the QP backends: {', '.join(others)}"
    )


def solve_closed_form(
    hierarchy: Hierarchy, solver: str = "closed-form", damping: float = 0.0, **options: Any
) -> np.ndarray:
    """Solve ``hierarchy`` by the recursive projector.

    Args:
        hierarchy: levels of equality rows (inequality rows are refused).
        solver: ignored (always ``"closed-form"``).
        damping: Chiaverini's damping ``l >= 0`` of every level's pseudo-inverse.
        options: none are accepted.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        LimitsNotSupported: a level has inequality rows, or the step violates a hard limit.
    """
    if options:
        raise InvalidInput(
            f"the closed-form backend takes only 'damping', got {', '.join(sorted(options))}"
        )
    if damping != 0.0 and not (math.isfinite(damping) and damping > 0.0):
        raise InvalidInput(f"damping must be finite and >= 0, got {damping!r}")
    levels = hierarchy.levels
    last = -1  # the last level with rows: it needs no null space
    for k, lv in enumerate(levels):
        if lv.C.shape[0]:
            raise _refuse(f"the inequality rows of level {k + 1} ({', '.join(lv.names)})")
        if lv.A.shape[0]:
            last = k
    dq, _ = leading_optimum(levels[: last + 1], damping, last_basis=False)
    if dq is None:
        dq = np.zeros(hierarchy.nv)
    if hierarchy.G.shape[0]:
        viol = hierarchy.G @ dq - hierarchy.h
        # max(1, |h|) >= 1: below LIMIT_TOL itself every row passes without the scaling.
        if viol.max() > LIMIT_TOL and np.any(
            viol > LIMIT_TOL * np.maximum(1.0, np.abs(hierarchy.h))
        ):
            bad = int(np.argmax(viol))
            name = next(
                n
                for n, sl in zip(hierarchy.limit_names, hierarchy.limit_slices, strict=True)
                if sl.start <= bad < sl.stop
            )
            raise _refuse(f"the active hard limit {name} (row {bad} exceeded by {viol[bad]:.3g})")
    return dq


register("closed-form", solve_closed_form)
