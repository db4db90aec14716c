r"""Hard limits as rows ``G dq <= h``, with a fast path for box limits.

Any ``mink.Limit`` gives its rows through ``compute_qp_inequalities``; mink's box limits
(ConfigurationLimit, VelocityLimit) come from index arrays made once instead
(:mod:`diffik.hqp.box_limits`), held by a :class:`LimitRows`: one per list of limits and
model, made by the :class:`~diffik.hqp.build.HierarchyBuilder` that evaluates them step
after step (:func:`hard_rows`, the one-off evaluation, makes a throwaway one). Either
way the unit rows ``+-e_i`` make the box ``lb <= dq <= ub`` (DAQP's simple bounds;
``+-NO_BOUND`` at the dofs no row bounds) and only the other rows are ``general``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import mink
import numpy as np

from ..exceptions import InvalidInput
from ..tasks.kinds import entry_kind
from .box_limits import NO_BOUND, BoxBuffers, BoxStack, plan_of, stack_of
from .limit_models import check_limit_model
from .rows import entry_name, inequality_rows, label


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
    """The positions in ``limits`` of its box limits and their stack.

    For a list that mixes box limits with others (a CollisionAvoidanceLimit, a
    FreeJointVelocityLimit): the box limits' rows are filled in place, only the others
    are evaluated through mink.

    Raises:
        InvalidInput: a limit built on a model of other sizes than ``model``.
    """
    positions = tuple(
        i for i, lim in enumerate(limits) if plan_of(lim, nv, model, (-1, i)) is not None
    )
    if not positions:
        return positions, None
    return positions, stack_of([limits[i] for i in positions], nv, model)


def _no_rows(nv: int) -> HardRows:
    return HardRows(np.zeros((0, nv)), np.zeros(0), (), (), None, np.zeros(0, dtype=int))


class LimitRows:
    """The hard rows of one list of limits on one model, evaluated step after step.

    The box limits' layout (:class:`~diffik.hqp.box_limits.BoxStack`) is made once, at
    construction; with only box limits their bounds are written in place into one
    :class:`~diffik.hqp.box_limits.BoxBuffers` (:attr:`box`), so the arrays of a step's
    :class:`HardRows` are overwritten by the next step.

    Args:
        limits: mink limits (anything with ``compute_qp_inequalities``), checked.
        model: the MuJoCo model they are evaluated on.

    Raises:
        InvalidInput: a limit built on a model of other sizes than ``model``.
    """

    def __init__(self, limits: Sequence[Any], model: Any):
        self.limits = list(limits)
        self.model = model
        nv = model.nv
        self.stack: BoxStack | None = stack_of(self.limits, nv, model) if self.limits else None
        #: The bounds of :attr:`stack` written in place (``None``: not only box limits).
        self.box = None if self.stack is None else BoxBuffers(self.stack)
        self.positions: tuple[int, ...] = ()
        self.sub: BoxStack | None = None
        if self.stack is None and self.limits:
            self.positions, self.sub = box_split(self.limits, nv, model)

    def rows(self, configuration: mink.Configuration, dt: float, check: bool = True) -> HardRows:
        """The hard rows at ``configuration`` for the time step ``dt`` [s].

        ``check=False``: the caller has checked that ``q`` is finite.

        Raises:
            InvalidInput: bad rows from a limit, a non-finite ``q``.
        """
        model = self.model
        nv = model.nv
        limits = self.limits
        if not limits:
            return _no_rows(nv)
        stack = self.stack
        if stack is not None:
            own = self.box
            assert own is not None
            own.fill(configuration.data.qpos, dt, check)
            return HardRows(
                stack.g, own.h, stack.names, stack.slices, (own.lb, own.ub), stack.general
            )
        positions, sub = self.positions, self.sub
        boxed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if sub is not None:  # the box limits' rows in place, mink only for the others
            # Fresh buffers: the other limits' unit rows are merged into this box below.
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
            return _no_rows(nv)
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


def check_limits(limits: Any, model: Any) -> list[Any]:
    """``limits`` as a list, each with ``compute_qp_inequalities`` and built on a model of
    ``model``'s sizes.

    Raises:
        InvalidInput: not a sequence (``None`` is the caller's default, ``[]`` none), a
            limit without ``compute_qp_inequalities``, a limit of another model.
    """
    if not isinstance(limits, Sequence) or isinstance(limits, (str, bytes)):
        raise InvalidInput(
            f"limits must be a sequence of mink limits (or None, or [] for none), got {limits!r}"
        )
    for i, limit in enumerate(limits):
        if entry_kind(limit) != "inequality":  # InequalityTask, at the cost of a hasattr
            raise InvalidInput(f"{label((-1, i), limit)}: {limit!r} has no compute_qp_inequalities")
        check_limit_model(limit, model, (-1, i))
    return list(limits)


def hard_rows(configuration: mink.Configuration, limits: Sequence[Any], dt: float) -> HardRows:
    """Evaluate the hard limits at ``configuration`` once (a throwaway :class:`LimitRows`).

    Box limits (:mod:`diffik.hqp.box_limits`) give their rows from their index arrays; any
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
    return LimitRows(check_limits(limits, model), model).rows(configuration, dt)
