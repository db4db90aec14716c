r"""Box limits: mink's ConfigurationLimit and VelocityLimit as bounds ``lb <= dq <= ub``.

Two of mink's limits are boxes on ``dq`` with a constant ``G = [P; -P]`` (``P`` the rows
of the identity at the limited dofs):

- ``mink.ConfigurationLimit`` on a model of hinge and slide joints only
  (``nq = nv``): ``h = gain * [q_max - q; q - q_min]`` at the limited dofs [rad];
- ``mink.VelocityLimit``: ``h = dt * [v_max; v_max]`` [rad].

For those (exact types, not subclasses) the rows come from cached index arrays
(:class:`BoxStack`, one per list of limits), and the box they imply (the intersection
of all box limits) is reported too, so DAQP can take it as simple bounds. When every
limit covers all dofs in order, :class:`BoxBuffers` writes ``h``, ``lb`` and ``ub`` in
place with a handful of numpy calls. Their values equal mink's to round-off (checked
by the tests). :mod:`diffik.hard_limits` uses them for any list of limits.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import mink
import numpy as np

from .exceptions import InvalidInput
from .rows import entry_name

__all__ = ["BoxBuffers", "BoxStack", "box_stack", "stack_of"]

_PLANS: dict[int, tuple[Any, _BoxPlan | None]] = {}
_STACKS: dict[tuple[int, ...], tuple[tuple[Any, ...], BoxStack]] = {}
#: The stack used last (a control loop passes the same limits every step).
_LAST: list[tuple[tuple[Any, ...], BoxStack] | None] = [None]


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


def stack_of(limits: Sequence[Any], nv: int, model: Any) -> BoxStack | None:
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
        self._slope = slope
        nv = slope.shape[1]
        self.h = np.empty(stack.g.shape[0])
        # ub and lb are the two rows of one buffer: one reduction writes both.
        self._bounds = np.empty((2, nv))
        self.ub, self.lb = self._bounds[0], self._bounds[1]
        self._blocks = self.h.reshape(slope.shape)  # (2 limits, nv)
        self._sides = self.h.reshape(slope.shape[0] // 2, 2, nv)  # (limits, upper/lower, nv)

    def fill(self, q: np.ndarray, dt: float, check: bool = True) -> None:
        """Write the bounds at ``q`` (nv,) [rad] for the time step ``dt`` [s].

        ``check=False``: the caller has checked that ``q`` is finite (then so is ``h``).

        Raises:
            InvalidInput: ``q`` is not finite.
        """
        stack = self.stack
        cached = stack.base  # (dt, base): read and replaced whole, so threads cannot mix them
        slope = self._slope
        if cached is None or cached[0] != dt:
            base = cast(np.ndarray, stack.const) + dt * cast(np.ndarray, stack.per_dt)
            cached = (dt, base.reshape(slope.shape))
            stack.base = cached
        blocks = self._blocks
        np.multiply(slope, q, out=blocks)
        np.add(blocks, cached[1], out=blocks)
        np.minimum.reduce(self._sides, axis=0, out=self._bounds)  # [ub; -lb]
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
    stack = stack_of(limits, model.nv, model)
    return stack if stack is not None and stack.full else None
