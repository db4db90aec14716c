r"""Hard limits as rows ``G dq <= h``, with a fast path for box limits.

Any ``mink.Limit`` gives its rows through ``compute_qp_inequalities``; mink's box limits
(ConfigurationLimit, VelocityLimit) come from cached index arrays instead
(:mod:`diffik.hqp.box_limits`). Either way the unit rows ``+-e_i`` make the box
``lb <= dq <= ub`` (DAQP's simple bounds; ``+-NO_BOUND`` at the dofs no row bounds) and only
the other rows are ``general``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import mink
import numpy as np

from ..exceptions import InfeasibleLimits, InvalidInput
from .box_limits import NO_BOUND, BoxBuffers, BoxStack, plan_of, stack_of
from .rows import entry_name, inequality_rows, label

_SPLITS: dict[tuple[int, ...], tuple[tuple[Any, ...], int, int, tuple[int, ...]]] = {}


class HardRows(NamedTuple):
    """The hard rows of a step (a named tuple: cheap to build every step).

    Attributes:
        G: (r, nv) rows; (0, nv) when none.
        h: (r,) bounds.
        names: class name of each limit with rows.
        slices: the rows of ``G`` each of those limits holds.
        box: ``(lb, ub)`` (nv,) each, the box implied by the unit rows ``+-e_i`` of ``G``
            (``-+NO_BOUND`` at the dofs none bounds), or ``None`` when no row is one.
        general: indices of the rows of ``G`` not covered by ``box``.
    """

    G: np.ndarray
    h: np.ndarray
    names: tuple[str, ...]
    slices: tuple[slice, ...]
    box: tuple[np.ndarray, np.ndarray] | None
    general: np.ndarray


def unit_box(
    g: np.ndarray, h: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray] | None, np.ndarray]:
    """The box implied by the rows of ``g`` that are ``+-e_i``, and the other rows.

    Args:
        g: (r, nv) rows; h: (r,) their bounds.

    Returns:
        ``(box, general)``: ``(lb, ub)`` (nv,) each, ``-+NO_BOUND`` where no unit row
        bounds a dof (``None`` when no row is a unit row), and the indices of the other rows.
    """
    nv = g.shape[1]
    if not g.shape[0]:
        return None, np.zeros(0, dtype=int)
    dof = np.argmax(np.abs(g), axis=1)
    coef = g[np.arange(g.shape[0]), dof]
    unit = (np.count_nonzero(g, axis=1) == 1) & (np.abs(coef) == 1.0)
    if not unit.any():
        return None, np.arange(g.shape[0])
    lb, ub = np.full(nv, -NO_BOUND), np.full(nv, NO_BOUND)
    up, low = unit & (coef > 0), unit & (coef < 0)
    np.minimum.at(ub, dof[up], h[up])
    np.maximum.at(lb, dof[low], -h[low])
    return (lb, ub), np.flatnonzero(~unit)


def box_split(
    limits: Sequence[Any], nv: int, model: Any
) -> tuple[tuple[int, ...], BoxStack | None]:
    """The positions in ``limits`` of its box limits and their stack (cached per list).

    For a list that mixes box limits with others (a CollisionAvoidanceLimit, a
    FreeJointVelocityLimit): the box limits' rows are filled in place, only the others
    are evaluated through mink.

    Raises:
        InvalidInput: a limit built on a model of other sizes than ``model``.
    """
    key = tuple([id(lim) for lim in limits])
    cached = _SPLITS.get(key)
    if (
        cached is not None
        and cached[1] == nv
        and cached[2] == model.nq
        and all(a is b for a, b in zip(cached[0], limits, strict=True))
    ):
        positions = cached[3]
    else:
        positions = tuple(
            i for i, lim in enumerate(limits) if plan_of(lim, nv, model, (-1, i)) is not None
        )
        if len(_SPLITS) > 64:
            _SPLITS.clear()
        _SPLITS[key] = (tuple(limits), nv, int(model.nq), positions)
    if not positions:
        return positions, None
    return positions, stack_of([limits[i] for i in positions], nv, model)


def hard_rows(configuration: mink.Configuration, limits: Sequence[Any], dt: float) -> HardRows:
    """Evaluate the hard limits at ``configuration``.

    Box limits (:mod:`diffik.hqp.box_limits`) give their rows from cached index arrays; any
    other list of limits gives mink's own rows, and the rows among them that are unit
    rows ``+-e_i`` (every ConfigurationLimit and VelocityLimit row, the angular rows of a
    FreeJointVelocityLimit) make the box, the rest are ``general``.

    Args:
        configuration: the robot configuration.
        limits: mink limits (anything with ``compute_qp_inequalities``).
        dt: integration time step [s].

    Raises:
        InvalidInput: a limit without ``compute_qp_inequalities``, bad rows, a limit built
            on a model of other sizes.
    """
    model = configuration.model
    nv = model.nv
    if not limits:
        return HardRows(np.zeros((0, nv)), np.zeros(0), (), (), None, np.zeros(0, dtype=int))
    for i, limit in enumerate(limits):
        if not hasattr(limit, "compute_qp_inequalities"):
            raise InvalidInput(f"{label((-1, i), limit)}: {limit!r} has no compute_qp_inequalities")
    stack = stack_of(limits, nv, model)
    if stack is not None:
        out = BoxBuffers(stack)
        out.fill(configuration.data.qpos, dt)
        return HardRows(stack.g, out.h, stack.names, stack.slices, (out.lb, out.ub), stack.general)
    positions, sub = box_split(limits, nv, model)
    boxed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if sub is not None:  # the box limits' rows in place, mink only for the others
        out = BoxBuffers(sub)
        out.fill(configuration.data.qpos, dt)
        for k, i in enumerate(positions):
            rows = sub.slices[k]
            boxed[i] = (sub.g[rows], out.h[rows])
    blocks, names, slices, unit, start = [], [], [], [], 0
    for i, limit in enumerate(limits):
        block = boxed.get(i)
        g, h = inequality_rows(limit, configuration, dt, (-1, i)) if block is None else block
        if g.shape[0]:
            blocks.append((g, h))
            names.append(entry_name(limit))
            slices.append(slice(start, start + g.shape[0]))
            if block is None:
                unit.append((start, g, h))
            start += g.shape[0]
    if not blocks:
        return HardRows(np.zeros((0, nv)), np.zeros(0), (), (), None, np.zeros(0, dtype=int))
    g = np.vstack([b[0] for b in blocks]) if len(blocks) > 1 else blocks[0][0]
    h = np.concatenate([b[1] for b in blocks]) if len(blocks) > 1 else blocks[0][1]
    if sub is None:
        box, general = unit_box(g, h)
        return HardRows(g, h, tuple(names), tuple(slices), box, general)
    lb, ub = out.lb, out.ub
    parts = []
    for first, g_o, h_o in unit:  # the unit rows of the other limits join the box
        box_o, general_o = unit_box(g_o, h_o)
        if box_o is not None:
            np.maximum(lb, box_o[0], out=lb)
            np.minimum(ub, box_o[1], out=ub)
        parts.append(first + general_o)
    general = np.concatenate(parts) if parts else np.zeros(0, dtype=int)
    return HardRows(g, h, tuple(names), tuple(slices), (lb, ub), general)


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
