r"""Hard limits as rows ``G dq <= h``, with a fast path for box limits.

Any ``mink.Limit`` gives its rows through ``compute_qp_inequalities``; mink's box limits
(ConfigurationLimit, VelocityLimit) come from cached index arrays instead, with the box
``lb <= dq <= ub`` they imply (:mod:`diffik.box_limits`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import mink
import numpy as np

from .box_limits import BoxBuffers, BoxStack, stack_of
from .exceptions import InfeasibleLimits, InvalidInput
from .rows import entry_name, inequality_rows, label


class HardRows(NamedTuple):
    """The hard rows of a step (a named tuple: cheap to build every step).

    Attributes:
        G: (r, nv) rows; (0, nv) when none.
        h: (r,) bounds.
        names: class name of each limit with rows.
        slices: the rows of ``G`` each of those limits holds.
        box: ``(lb, ub)`` (nv,) each, the box implied by the box limits, or ``None``.
        general: indices of the rows of ``G`` not covered by ``box``.
    """

    G: np.ndarray
    h: np.ndarray
    names: tuple[str, ...]
    slices: tuple[slice, ...]
    box: tuple[np.ndarray, np.ndarray] | None
    general: np.ndarray


def _full_box(stack: BoxStack, q: np.ndarray, dt: float, nv: int) -> HardRows:
    """The vectorized case: every box limit covers all dofs, in order."""
    out = BoxBuffers(stack)
    out.fill(q, dt)
    return HardRows(stack.g, out.h, stack.names, stack.slices, (out.lb, out.ub), stack.general)


def hard_rows(configuration: mink.Configuration, limits: Sequence[Any], dt: float) -> HardRows:
    """Evaluate the hard limits at ``configuration``.

    Args:
        configuration: the robot configuration.
        limits: mink limits (anything with ``compute_qp_inequalities``).
        dt: integration time step [s].

    Raises:
        InvalidInput: a limit without ``compute_qp_inequalities``, or bad rows.
    """
    model = configuration.model
    nv = model.nv
    if not limits:
        return HardRows(np.zeros((0, nv)), np.zeros(0), (), (), None, np.zeros(0, dtype=int))
    stack = stack_of(limits, nv, model)
    if stack is not None:
        q = configuration.data.qpos
        if stack.full:
            return _full_box(stack, q, dt, nv)
        lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
        parts: list[np.ndarray] = []
        for plan in stack.plans:
            idx = plan.idx
            if plan.kind == "velocity":
                up = low = dt * plan.upper
            else:
                qi = q[idx]
                up, low = plan.gain * (plan.upper - qi), plan.gain * (qi - plan.lower)
            parts += (up, low)
            ub[idx] = np.minimum(ub[idx], up)
            lb[idx] = np.maximum(lb[idx], -low)
        h = np.concatenate(parts)
        if not math.isfinite(h.sum()):
            raise InvalidInput(f"the configuration q must be finite, got {q!r}")
        return HardRows(stack.g, h, stack.names, stack.slices, (lb, ub), stack.general)
    blocks, names, slices, start = [], [], [], 0
    for i, limit in enumerate(limits):
        if not hasattr(limit, "compute_qp_inequalities"):
            raise InvalidInput(f"{label((-1, i), limit)}: {limit!r} has no compute_qp_inequalities")
        g, h = inequality_rows(limit, configuration, dt, (-1, i))
        if g.shape[0]:
            blocks.append((g, h))
            names.append(entry_name(limit))
            slices.append(slice(start, start + g.shape[0]))
            start += g.shape[0]
    if not blocks:
        return HardRows(np.zeros((0, nv)), np.zeros(0), (), (), None, np.zeros(0, dtype=int))
    g = np.vstack([b[0] for b in blocks]) if len(blocks) > 1 else blocks[0][0]
    h = np.concatenate([b[1] for b in blocks]) if len(blocks) > 1 else blocks[0][1]
    return HardRows(g, h, tuple(names), tuple(slices), None, np.arange(g.shape[0]))


def check_feasible(g: np.ndarray, h: np.ndarray, names: Sequence[str]) -> None:
    """Raise :class:`InfeasibleLimits` if no ``dq`` satisfies ``g dq <= h``.

    A linear program (HiGHS through SciPy): called only after a solver failed, to tell
    contradictory limits from a solver's own failure.
    """
    import scipy.optimize

    res = scipy.optimize.linprog(
        np.zeros(g.shape[1]), A_ub=g, b_ub=h, bounds=[(None, None)] * g.shape[1], method="highs"
    )
    if res.status == 2:
        raise InfeasibleLimits(
            f"the hard limits {', '.join(names)} contradict each other: no step satisfies G dq <= h"
        )
