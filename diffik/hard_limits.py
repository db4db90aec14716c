r"""Hard limits as rows ``G dq <= h``, with a fast path for box limits.

Any ``mink.Limit`` gives its rows through ``compute_qp_inequalities``. Two of
mink's limits are boxes on ``dq`` with a constant ``G = [P; -P]`` (``P`` the rows
of the identity at the limited dofs):

- ``mink.ConfigurationLimit`` on a model of hinge and slide joints only
  (``nq = nv``): ``h = gain * [q_max - q; q - q_min]`` at the limited dofs [rad];
- ``mink.VelocityLimit``: ``h = dt * [v_max; v_max]`` [rad].

For those (exact types, not subclasses) the rows are computed here from cached
index arrays, and the box ``lb <= dq <= ub`` they imply (the intersection of all
box limits) is reported too, so DAQP can take it as simple bounds. Their values
equal mink's to round-off (checked by the tests).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import mink
import numpy as np

from .exceptions import InfeasibleLimits, InvalidInput
from .rows import entry_name, inequality_rows, label

_PLANS: dict[int, tuple[Any, _BoxPlan | None]] = {}
_STACKS: dict[tuple[int, ...], tuple[tuple[Any, ...], BoxStack]] = {}
#: The stack used last (a control loop passes the same limits every step).
_LAST: list[tuple[tuple[Any, ...], BoxStack] | None] = [None]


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


@dataclass(frozen=True)
class _BoxPlan:
    kind: str  # "configuration" or "velocity"
    idx: np.ndarray | slice  # a slice when the limited dofs are 0..n-1 in order
    g: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    gain: float


@dataclass
class BoxStack:
    """The rows of a stack of box limits: constant ``G`` and how ``h`` follows ``q`` and dt."""

    plans: tuple[_BoxPlan, ...]
    g: np.ndarray
    names: tuple[str, ...]
    slices: tuple[slice, ...]
    general: np.ndarray
    # When every plan covers all dofs in order, each (nv,) block of h (two per limit:
    # upper, lower) is base(dt) + slope * q.
    full: bool = False
    const: np.ndarray | None = None  # the part of h independent of q and dt
    per_dt: np.ndarray | None = None  # the part proportional to dt
    slope: np.ndarray | None = None  # (2 limits, nv)
    base: tuple[float, np.ndarray] | None = None  # (dt, (2 limits, nv))


def _index(idx: np.ndarray) -> np.ndarray | slice:
    """``idx`` as a slice when it is ``0, 1, ..., n-1`` (cheaper than fancy indexing)."""
    if np.array_equal(idx, np.arange(idx.size)):
        return slice(0, int(idx.size))
    return idx


def _plan(limit: Any, nv: int, model: Any) -> _BoxPlan | None:
    """The box plan of ``limit``, or ``None`` when it is not a known box limit."""
    cached = _PLANS.get(id(limit))
    if cached is not None and cached[0] is limit:
        return cached[1]
    plan = None
    kind = type(limit)
    if kind is mink.ConfigurationLimit and limit.model is model and model.nq == model.nv:
        if limit.projection_matrix is not None and len(limit._ball_qposadr) == 0:
            idx = np.asarray(limit.indices, dtype=int)
            plan = _BoxPlan(
                "configuration",
                _index(idx),
                np.vstack([limit.projection_matrix, -limit.projection_matrix]),
                np.asarray(limit.upper, dtype=float)[idx],
                np.asarray(limit.lower, dtype=float)[idx],
                float(limit.gain),
            )
    elif kind is mink.VelocityLimit and limit.projection_matrix is not None:
        if limit.projection_matrix.shape[1] == nv:
            idx = np.asarray(limit.indices, dtype=int)
            vmax = np.asarray(limit.limit, dtype=float)
            plan = _BoxPlan(
                "velocity",
                _index(idx),
                np.vstack([limit.projection_matrix, -limit.projection_matrix]),
                vmax,
                -vmax,
                1.0,
            )
    if len(_PLANS) > 64:
        _PLANS.clear()
    _PLANS[id(limit)] = (limit, plan)
    return plan


def _box_stack(limits: Sequence[Any], nv: int, model: Any) -> BoxStack | None:
    """The cached stack when every limit is a box limit with rows, else ``None``."""
    last = _LAST[0]
    if last is not None and len(last[0]) == len(limits):
        for a, b in zip(last[0], limits, strict=True):
            if a is not b:
                break
        else:
            return last[1]
    key = tuple([id(lim) for lim in limits])
    cached = _STACKS.get(key)
    if cached is not None and all(a is b for a, b in zip(cached[0], limits, strict=True)):
        _LAST[0] = cached
        return cached[1]
    plans = []
    for lim in limits:
        plan = _plan(lim, nv, model)
        if plan is None:
            return None
        plans.append(plan)
    starts = np.cumsum([0] + [p.g.shape[0] for p in plans])
    stack = BoxStack(
        tuple(plans),
        np.vstack([p.g for p in plans]) if plans else np.zeros((0, nv)),
        tuple(entry_name(lim) for lim in limits),
        tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(starts)),
        np.zeros(0, dtype=int),
    )
    full = slice(0, nv)
    if plans and all(p.idx == full for p in plans):
        const: list[np.ndarray] = []
        per_dt: list[np.ndarray] = []
        slope: list[np.ndarray] = []
        for p in plans:
            if p.kind == "velocity":
                zero = np.zeros(nv)
                const += (zero, zero)
                per_dt += (p.upper, -p.lower)
                slope += (zero, zero)
            else:
                const += (p.gain * p.upper, -p.gain * p.lower)
                per_dt += (np.zeros(nv), np.zeros(nv))
                slope += (np.full(nv, -p.gain), np.full(nv, p.gain))
        stack.full = True
        stack.const = np.concatenate(const)
        stack.per_dt = np.concatenate(per_dt)
        stack.slope = np.concatenate(slope).reshape(2 * len(plans), nv)
    if len(_STACKS) > 64:
        _STACKS.clear()
    _STACKS[key] = _LAST[0] = (tuple(limits), stack)
    return stack


def _full_box(stack: BoxStack, q: np.ndarray, dt: float, nv: int) -> HardRows:
    """The vectorized case: every box limit covers all dofs, in order."""
    out = BoxBuffers(stack)
    out.fill(q, dt)
    return HardRows(stack.g, out.h, stack.names, stack.slices, (out.lb, out.ub), stack.general)


class BoxBuffers:
    """The bounds of a full box stack, written in place: ``h`` (r,), ``lb`` and ``ub`` (nv,).

    Row block ``j`` (one per limit and side) is ``h_j = const_j + dt per_dt_j + slope_j q``:
    ``gain (q_max - q)``, ``gain (q - q_min)`` for a ConfigurationLimit, ``dt v_max`` twice
    for a VelocityLimit [rad]; ``ub`` is the least upper bound, ``lb`` the greatest lower.
    The views of the blocks are made once, so a step is a handful of numpy calls.
    """

    def __init__(self, stack: BoxStack):
        self.stack = stack
        slope = cast(np.ndarray, stack.slope)
        self.h = np.empty(stack.g.shape[0])
        self.lb, self.ub = np.empty(slope.shape[1]), np.empty(slope.shape[1])
        self._blocks = self.h.reshape(slope.shape)  # (2 limits, nv)
        self._upper = list(self._blocks[0::2])
        self._lower = list(self._blocks[1::2])

    def fill(self, q: np.ndarray, dt: float, check: bool = True) -> None:
        """Write the bounds at ``q`` (nv,) [rad] for the time step ``dt`` [s].

        ``check=False``: the caller has checked that ``q`` is finite (then so is ``h``).

        Raises:
            InvalidInput: ``q`` is not finite.
        """
        stack = self.stack
        cached = stack.base  # (dt, base): read and replaced whole, so threads cannot mix them
        slope = cast(np.ndarray, stack.slope)
        if cached is None or cached[0] != dt:
            base = cast(np.ndarray, stack.const) + dt * cast(np.ndarray, stack.per_dt)
            cached = (dt, base.reshape(slope.shape))
            stack.base = cached
        blocks = self._blocks
        np.multiply(slope, q, out=blocks)
        np.add(blocks, cached[1], out=blocks)
        for bound, rows in ((self.ub, self._upper), (self.lb, self._lower)):
            if len(rows) == 1:
                np.copyto(bound, rows[0])
            else:
                np.minimum(rows[0], rows[1], out=bound)
                for row in rows[2:]:
                    np.minimum(bound, row, out=bound)
        np.negative(self.lb, out=self.lb)
        if check and not math.isfinite(np.add.reduce(self.h)):
            raise InvalidInput(f"the configuration q must be finite, got {q!r}")


def box_stack(limits: Sequence[Any], model: Any) -> BoxStack | None:
    """The cached row layout of ``limits`` when they are all full box limits, else None.

    Full: every limit is a :class:`mink.ConfigurationLimit` (hinge and slide joints) or
    :class:`mink.VelocityLimit` covering all dofs in order; :class:`BoxBuffers` then
    writes their bounds in place. ``stack.g`` holds the constant rows ``G``.
    """
    if not limits:
        return None
    stack = _box_stack(limits, model.nv, model)
    return stack if stack is not None and stack.full else None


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
    stack = _box_stack(limits, nv, model)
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
