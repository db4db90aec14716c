r"""Hard limits as rows ``G dq <= h``, with a fast path for box limits.

Any ``mink.Limit`` gives its rows through ``compute_qp_inequalities``; mink's box limits
(ConfigurationLimit, VelocityLimit) come from index arrays made once instead
(:mod:`diffik.hqp.box_limits`), held by a :class:`LimitRows`: one per list of limits and
model, made by the :class:`~diffik.hqp.build.HierarchyBuilder` that evaluates them step
after step (:func:`hard_rows`, the one-off evaluation, makes a throwaway one). Either
way the unit rows ``+-e_i`` make the box ``lb <= dq <= ub`` (DAQP's simple bounds;
``+-NO_BOUND`` at the dofs no row bounds) and only the other rows are ``general``.

:meth:`LimitRows.rows` is the validated path (every limit's rows checked, stacked anew);
a kept builder takes :meth:`LimitRows.fill` for a list that mixes box limits with others
(ALOHA's ConfigurationLimit, VelocityLimit and collision limit): the same rows, written
into buffers kept while the other limits' row counts hold, and the validated path for
anything else (a new row count, a unit row, a bad value: its InvalidInput).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import mink
import numpy as np

from ..exceptions import InvalidInput
from ..tasks.kinds import entry_kind
from .box_limits import NO_BOUND, BoxBuffers, BoxStack, limit_values, plan_of, stack_of
from .entry_models import check_entry_model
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
        #: Position in :attr:`limits` of each box limit -> its index in :attr:`sub`.
        self._boxed = {i: k for k, i in enumerate(self.positions)}
        #: The other limits, with their positions.
        self._others = [(i, lim) for i, lim in enumerate(self.limits) if i not in self._boxed]
        #: :meth:`fill`'s box bounds, kept (made at its first call).
        self._own: BoxBuffers | None = None
        self._plan: _MixedPlan | None = None
        #: What the box limits' layout was made from (:meth:`stale`): a ConfigurationLimit's
        #: gain and bounds (its arrays are writeable: their bytes), a VelocityLimit's array
        #: of velocities itself (mink keeps it read-only: a change replaces it).
        self._configured = [
            (lim, limit_values(lim)) for lim in self.limits if type(lim) is mink.ConfigurationLimit
        ]
        self._velocities = [
            (lim, lim.limit) for lim in self.limits if type(lim) is mink.VelocityLimit
        ]

    def stale(self) -> bool:
        """Whether a box limit's values (:func:`~diffik.hqp.box_limits.limit_values`: a
        ConfigurationLimit's gain or bounds, a VelocityLimit's velocities) changed since
        these rows were laid out: then they are to be made anew (mink reads them at every
        call, so a limit changed between steps takes effect at the next). Checked at every
        build, so as cheaply as that allows."""
        for velocity, array in self._velocities:
            if velocity.limit is not array:
                return True
        for position, (gain, upper, lower) in self._configured:
            if (
                position.gain != gain
                or position.upper.tobytes() != upper
                or position.lower.tobytes() != lower
            ):
                return True
        return False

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
        sub = self.sub
        blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for i, limit in enumerate(limits):
            if i not in self._boxed:
                blocks[i] = inequality_rows(limit, configuration, dt, (-1, i))
        if sub is None:
            return self._assemble(blocks, None)
        # Fresh buffers: the other limits' unit rows are merged into this box.
        out = BoxBuffers(sub)
        out.fill(configuration.data.qpos, dt, check)
        return self._assemble(blocks, out)

    def _assemble(
        self, blocks: dict[int, tuple[np.ndarray, np.ndarray]], out: BoxBuffers | None
    ) -> HardRows:
        """The rows of the box limits (their bounds in ``out``, whose ``lb, ub`` the other
        limits' unit rows tighten) and of the other limits (``blocks``, by position)."""
        nv = self.model.nv
        sub = self.sub
        parts_g, parts_h, names, slices, unit, start = [], [], [], [], [], 0
        for i, limit in enumerate(self.limits):
            k = self._boxed.get(i)
            if k is None:
                g, h = blocks[i]
            else:
                assert sub is not None and out is not None
                rows = sub.slices[k]
                g, h = sub.g[rows], out.h[rows]
            if g.shape[0]:
                parts_g.append(g)
                parts_h.append(h)
                names.append(entry_name(limit))
                slices.append(slice(start, start + g.shape[0]))
                if k is None:
                    unit.append((start, g, h))
                start += g.shape[0]
        if not parts_g:
            return _no_rows(nv)
        g = np.vstack(parts_g) if len(parts_g) > 1 else parts_g[0]
        h = np.concatenate(parts_h) if len(parts_h) > 1 else parts_h[0]
        if out is None:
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

    def fill(self, configuration: mink.Configuration, dt: float) -> tuple[HardRows, bool]:
        """The hard rows of a list that mixes box limits with others, in place.

        The box limits' bounds are written into buffers kept from step to step and only
        the other limits are evaluated; while each of them gives as many rows as at the
        last step, and none of those rows has a single nonzero (a unit row would join the
        box), their rows are copied into the kept ``G, h`` (:class:`_MixedPlan`), checked
        by one finiteness test of each limit's ``G`` and one of its ``h``. Anything else
        (a changed row count, a unit row, a value that is not a finite float array of the
        right shape) goes through the
        validated assembly (:meth:`_assemble`), and a bad value through :meth:`rows`,
        which raises the InvalidInput naming the limit. The caller has checked that
        ``q`` is finite; this is for a kept builder (:class:`~diffik.hqp.build.HierarchyBuilder`).

        Returns:
            ``(rows, in_range)``: ``in_range`` True when the box is not empty, so no joint
            needs range recovery (:mod:`diffik.hqp.range_recovery`: with no unit or
            single-nonzero row outside the box, its emptiness is the test); False: the
            caller runs :func:`~diffik.hqp.range_recovery.recover_range`.

        Raises:
            InvalidInput: bad rows from a limit.
        """
        own = self._own
        if own is None:
            if self.sub is None:  # all box limits (the caller's own path), none, no box
                return self.rows(configuration, dt, check=False), False
            own = self._own = BoxBuffers(self.sub)
        own.fill(configuration.data.qpos, dt, check=False)
        nv = self.model.nv
        plan = self._plan
        same = plan is not None  # every limit gives the rows the plan has room for
        blocks: list[tuple[np.ndarray, np.ndarray]] = []
        single = False
        for k, (_, limit) in enumerate(self._others):
            try:
                con = limit.compute_qp_inequalities(configuration, dt)
            except Exception:
                return self.rows(configuration, dt, check=False), False
            g, h = con.G, con.h
            if type(g) is not np.ndarray or type(h) is not np.ndarray:
                if g is not None or h is not None:  # lists, say: converted, checked
                    return self.rows(configuration, dt, check=False), False
                g, h = np.zeros((0, nv)), np.zeros(0)
            elif (
                g.dtype != np.float64
                or h.dtype != np.float64
                or g.ndim != 2
                or g.shape[1] != nv
                or h.shape != (g.shape[0],)
            ):
                return self.rows(configuration, dt, check=False), False
            if g.shape[0]:
                cost = getattr(limit, "cost", 1.0)
                if type(cost) is not float or cost != 1.0:  # scaled, as inequality_rows
                    ok = isinstance(cost, (float, int)) and not isinstance(cost, bool)
                    if not (ok and 0.0 < cost < math.inf):  # an array, 0, bad: validated
                        return self.rows(configuration, dt, check=False), False
                    g, h = float(cost) * g, float(cost) * h
                # Sums of squares: finite when every entry is (no inf - inf to warn about).
                if not math.isfinite(np.vdot(g, g)):
                    return self.rows(configuration, dt, check=False), False
                if not math.isfinite(h @ h):  # +inf rows are dropped, as mink's
                    keep = h != math.inf
                    g, h = g[keep], h[keep]
                    if not math.isfinite(h @ h):  # NaN or -inf
                        return self.rows(configuration, dt, check=False), False
                if g.shape[0] and not single:
                    single = bool(np.count_nonzero(np.count_nonzero(g, axis=1) == 1))
            if same:
                assert plan is not None
                same = g.shape[0] == plan.counts[k]
            blocks.append((g, h))
        if single:  # a unit row may join the box: fresh bounds, the validated assembly
            out = BoxBuffers(own.stack)
            out.fill(configuration.data.qpos, dt, check=False)
            by_position = {i: blk for (i, _), blk in zip(self._others, blocks, strict=True)}
            return self._assemble(by_position, out), False
        if not same or plan is None:
            plan = self._plan = _MixedPlan(self, own, tuple(g.shape[0] for g, _ in blocks))
        gbuf, hbuf = plan.g, plan.h
        for rows, sub_rows in plan.box_rows:
            hbuf[rows] = own.h[sub_rows]
        for k, rows in plan.other_rows:
            gbuf[rows], hbuf[rows] = blocks[k]
        return plan.hard, not np.count_nonzero(np.greater(own.lb, own.ub))


class _MixedPlan:
    """The kept rows of :meth:`LimitRows.fill` for one row count of each non-box limit.

    ``G`` holds the box limits' constant rows, written once; each step writes the box
    bounds and the other limits' rows into their slices of ``G, h``, in the order of the
    limits (as :meth:`LimitRows.rows`). ``hard`` is the :class:`HardRows` of these
    buffers; ``general`` the other limits' rows (none of them a unit row).
    """

    def __init__(self, rows: LimitRows, own: BoxBuffers, counts: tuple[int, ...]):
        sub = own.stack
        nv = rows.model.nv
        others = {i: (k, m) for k, ((i, _), m) in enumerate(zip(rows._others, counts, strict=True))}
        names, slices, general = [], [], []
        self.box_rows: list[tuple[slice, slice]] = []
        self.other_rows: list[tuple[int, slice]] = []
        start = 0
        box_g = []
        for i, limit in enumerate(rows.limits):
            k = rows._boxed.get(i)
            if k is None:
                j, m = others[i]
            else:
                m = sub.slices[k].stop - sub.slices[k].start
            if not m:
                continue
            where = slice(start, start + m)
            names.append(entry_name(limit))
            slices.append(where)
            if k is None:
                self.other_rows.append((j, where))
                general.append(np.arange(start, start + m))
            else:
                part = sub.slices[k]
                box_g.append((where, sub.g[part]))
                last = self.box_rows[-1] if self.box_rows else None
                if last is not None and last[0].stop == start and last[1].stop == part.start:
                    # one copy for consecutive box limits
                    self.box_rows[-1] = (
                        slice(last[0].start, where.stop),
                        slice(last[1].start, part.stop),
                    )
                else:
                    self.box_rows.append((where, part))
            start += m
        self.counts = counts
        self.g = np.zeros((start, nv))
        self.h = np.zeros(start)
        for where, g in box_g:
            self.g[where] = g
        idx = np.concatenate(general) if general else np.zeros(0, dtype=int)
        self.hard = HardRows(self.g, self.h, tuple(names), tuple(slices), (own.lb, own.ub), idx)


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
        check_entry_model(limit, model, (-1, i))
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
