r"""Box limits: mink's ConfigurationLimit and VelocityLimit as bounds ``lb <= dq <= ub``.

Two of mink's limits are boxes on ``dq`` with a constant ``G = [P; -P]`` (``P`` the rows
of the identity at the limited dofs, in the limit's own order):

- ``mink.ConfigurationLimit`` without limited ball joints:
  ``h = gain * [q_max - q; q - q_min]`` [rad or m] for its hinge and slide joints, the
  row at the joint's DOF address (``jnt_dofadr``), ``q`` read at its qpos address
  (``jnt_qposadr``): on a floating-base model (``nq != nv``) the two differ;
- ``mink.VelocityLimit`` on any subset of the joints (hinge, slide, ball dofs):
  ``h = dt * [v_max; v_max]`` [rad or m].

For those (exact types, not subclasses) the rows come from index arrays made once per
list of limits (:class:`BoxStack`, held by the :class:`~diffik.hqp.hard_rows.LimitRows`
of a :class:`~diffik.hqp.build.HierarchyBuilder`; nothing is cached at module level),
and the box they imply (the intersection of all box limits, ``+-NO_BOUND`` at the dofs
none of them covers) is reported too, so DAQP can take it as simple bounds.
:class:`BoxBuffers` writes ``h``, ``lb`` and ``ub`` in place with a handful of numpy
calls, on the union of the limited dofs. Their values equal mink's to round-off (checked
by the tests). :mod:`diffik.hqp.hard_rows` uses them for any list of limits.

**Per-object memo.** A functional call (:func:`diffik.solve_ik`) builds a throwaway
builder every call, with the same limit objects; so that it does not lay the box out
cold each time, the plan of a limit is kept **on that limit** (the attribute
:data:`PLAN_ATTR`, a :class:`_PlanMemo`) and the stack of a list of limits on its first
limit (:data:`STACK_ATTR`, a :class:`_StackMemo` holding the limits themselves). A memo
is used only when it was made for the very same model object (``is``) and, for a plan,
when the limit's own values it was made from (type, gain, bounds, velocity limits,
indices, projection matrix) are unchanged byte for byte; a stack only when every limit
of the list is the very same object and its plan the very same memoized plan. Anything
else makes the plan or the stack anew (and replaces the memo). Nothing is kept at
module level: a memo lives and dies with its limit. A :class:`BoxStack` is not written
after it is made (only its ``base``, replaced whole), so builders may share it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mink
import numpy as np

from ..exceptions import InvalidInput
from .entry_models import check_entry_model
from .rows import entry_name

__all__ = [
    "NO_BOUND",
    "PLAN_ATTR",
    "STACK_ATTR",
    "BoxBuffers",
    "BoxStack",
    "box_stack",
    "plan_of",
    "stack_of",
]

#: The bound of a dof no limit bounds, ``lb = -NO_BOUND``, ``ub = NO_BOUND`` [rad or m]:
#: DAQP's own infinity. Not ``inf``: DAQP returned NaN steps on a reused workspace with
#: infinite simple bounds (a floating base, 3 levels, measured), never with 1e30.
NO_BOUND = 1e30

#: The attribute of a limit holding its memoized box plan (:class:`_PlanMemo`).
PLAN_ATTR = "_diffik_box_plan"
#: The attribute of a list's first limit holding the memoized stack (:class:`_StackMemo`).
STACK_ATTR = "_diffik_box_stack"


@dataclass(frozen=True)
class _BoxPlan:
    kind: str  # "configuration" or "velocity"
    idx: np.ndarray  # (n,) the limited dofs, in the limit's row order
    g: np.ndarray  # (2 n, nv) [P; -P]
    upper: np.ndarray  # (n,) q_max [rad or m] or v_max [rad/s or m/s]
    lower: np.ndarray  # (n,) q_min or -v_max
    gain: float


@dataclass
class BoxStack:
    """The rows of a stack of box limits: constant ``G`` and how ``h`` follows ``q`` and dt.

    The bounds live on ``dofs``, the union of the limited dofs (nu of them): each limit
    gives two blocks (upper, lower side) of nu entries, ``const + dt per_dt + slope q``,
    ``+inf`` where the limit does not cover the dof; ``take`` picks ``h`` (mink's row
    order) out of those blocks, or is ``None`` when the blocks are ``h`` itself (every
    limit covers ``dofs`` in the same order).
    """

    plans: tuple[_BoxPlan, ...]
    g: np.ndarray
    names: tuple[str, ...]
    slices: tuple[slice, ...]
    general: np.ndarray
    nq: int = 0
    nv: int = 0
    # Every plan covers all dofs in order (then dofs and qadr are slice(0, nv)).
    full: bool = False
    dofs: np.ndarray | slice = field(default_factory=lambda: slice(0, 0))  # (nu,) limited dofs
    qadr: np.ndarray | slice = field(default_factory=lambda: slice(0, 0))  # (nu,) qpos addr.
    take: np.ndarray | None = None  # flat indices of h in the (2 limits, nu) blocks
    const: np.ndarray | None = None  # the part of h independent of q and dt
    per_dt: np.ndarray | None = None  # the part proportional to dt
    slope: np.ndarray | None = None  # (2 limits, nu)
    base: tuple[float, np.ndarray] | None = None  # (dt, (2 limits, nu))


def _index(idx: np.ndarray) -> np.ndarray | slice:
    """``idx`` as a slice when it is ``a, a+1, ..., a+n-1`` (cheaper than fancy indexing)."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0] + idx.size))
    return idx


def _qpos_of_dofs(model: Any, dofs: np.ndarray) -> np.ndarray:
    """The qpos address of each dof of a hinge or slide joint (``nq != nv`` safe)."""
    jnt = model.dof_jntid[dofs]
    return np.asarray(model.jnt_qposadr[jnt] + (dofs - model.jnt_dofadr[jnt]), dtype=int)


@dataclass(frozen=True)
class _PlanMemo:
    """A limit's box plan (or ``None``: not a box limit), for ``model`` and ``key``."""

    model: Any
    key: tuple[Any, ...]
    plan: _BoxPlan | None


@dataclass(frozen=True)
class _StackMemo:
    """The stack of ``limits`` (their plans ``plans``) on ``model``."""

    model: Any
    limits: tuple[Any, ...]
    plans: tuple[_BoxPlan, ...]
    stack: BoxStack


def _bytes(value: Any) -> bytes | None:
    if type(value) is np.ndarray:  # the common case, checked at every build: no asarray
        return value.tobytes()
    return None if value is None else np.asarray(value).tobytes()


def limit_values(limit: Any) -> tuple[Any, ...]:
    """The values of a box limit a user may change between steps, as mink reads them at
    every call: a ConfigurationLimit's gain and bounds, a VelocityLimit's velocities
    (``()`` for any other limit). The rest of what its plan is made from (:func:`_key`:
    indices, projection, model) is fixed when the limit is made. Compared at every build
    (:meth:`~diffik.hqp.hard_rows.LimitRows.stale`)."""
    kind = type(limit)
    if kind is mink.ConfigurationLimit:
        return (float(limit.gain), _bytes(limit.upper), _bytes(limit.lower))
    if kind is mink.VelocityLimit:
        return (_bytes(limit.limit),)
    return ()


def _key(limit: Any, kind: type) -> tuple[Any, ...]:
    """What a box plan of ``limit`` is made from, as comparable values."""
    proj = getattr(limit, "projection_matrix", None)
    shape = getattr(proj, "shape", None)
    head = (kind, _bytes(getattr(limit, "indices", None)), shape, _bytes(proj))
    if kind is mink.ConfigurationLimit:
        return (*head, limit.model, len(limit._ball_qposadr), *limit_values(limit))
    if kind is mink.VelocityLimit:
        return (*head, *limit_values(limit))
    return (kind,)


def plan_of(limit: Any, nv: int, model: Any, where: tuple[int, int]) -> _BoxPlan | None:
    """The box plan of ``limit``, or ``None`` when it is not a known box limit.

    Memoized on the limit (:data:`PLAN_ATTR`) for ``model`` and the limit's current values.

    Raises:
        InvalidInput: the limit was built on a model of other sizes.
    """
    kind = type(limit)
    key = _key(limit, kind)
    memo = getattr(limit, PLAN_ATTR, None)
    if type(memo) is _PlanMemo and memo.model is model and memo.key == key:
        if memo.plan is None:  # not a box limit: its key does not say which model it has
            check_entry_model(limit, model, where)
        return memo.plan  # a box plan: checked against this model when it was made
    check_entry_model(limit, model, where)
    plan = _make_plan(limit, kind)
    try:
        setattr(limit, PLAN_ATTR, _PlanMemo(model, key, plan))
    except (AttributeError, TypeError):  # a limit with __slots__: no memo, made each time
        pass
    return plan


def _make_plan(limit: Any, kind: type) -> _BoxPlan | None:
    """The box plan of ``limit`` (of type ``kind``), made anew."""
    plan = None
    if kind is mink.ConfigurationLimit:
        if limit.projection_matrix is not None and len(limit._ball_qposadr) == 0:
            idx = np.array(limit.indices, dtype=int)  # a copy: the plan outlives edits
            qidx = _qpos_of_dofs(limit.model, idx)  # mink reads q with the limit's model
            plan = _BoxPlan(
                "configuration",
                idx,
                np.vstack([limit.projection_matrix, -limit.projection_matrix]),
                np.asarray(limit.upper, dtype=float)[qidx],
                np.asarray(limit.lower, dtype=float)[qidx],
                float(limit.gain),
            )
    elif kind is mink.VelocityLimit and limit.projection_matrix is not None:
        vmax = np.array(limit.limit, dtype=float)  # a copy, as idx
        if np.all(np.isfinite(vmax)):  # infinite rows: mink's rows, dropped as for any limit
            idx = np.array(limit.indices, dtype=int)  # a copy: the plan outlives edits
            plan = _BoxPlan(
                "velocity",
                idx,
                np.vstack([limit.projection_matrix, -limit.projection_matrix]),
                vmax,
                -vmax,
                1.0,
            )
    return plan


def _layout(stack: BoxStack, model: Any) -> None:
    """Lay the bounds of ``stack`` out on the union of its dofs (see :class:`BoxStack`)."""
    plans, nv = stack.plans, stack.nv
    full = slice(0, nv)
    every = np.arange(nv)
    stack.full = all(np.array_equal(p.idx, every) for p in plans)
    dofs = every if stack.full else np.unique(np.concatenate([p.idx for p in plans]))
    nu = dofs.size
    where = every if stack.full else np.full(nv, -1)
    if not stack.full:
        where[dofs] = np.arange(nu)
    # Two blocks (upper, lower side) per plan: the part of h independent of q and dt
    # (+inf where the plan does not cover the dof), the part per dt, the slope in q.
    rows = 2 * len(plans)
    const = np.full((rows, nu), np.inf)
    per_dt = np.zeros((rows, nu))
    slope = np.zeros((rows, nu))
    take: list[np.ndarray] = []
    for j, p in enumerate(plans):
        cols = where[p.idx]
        up, low = 2 * j, 2 * j + 1
        take += (up * nu + cols, low * nu + cols)
        if p.kind == "velocity":
            per_dt[up, cols], per_dt[low, cols] = p.upper, -p.lower
            const[up, cols] = const[low, cols] = 0.0
        else:
            const[up, cols], const[low, cols] = p.gain * p.upper, -p.gain * p.lower
            slope[up, cols], slope[low, cols] = -p.gain, p.gain
    flat = np.concatenate(take)
    stack.take = None if np.array_equal(flat, np.arange(rows * nu)) else flat
    stack.dofs = _index(dofs)
    if stack.full:
        stack.qadr = full
    else:
        # qpos addresses of the dofs (any valid address where no ConfigurationLimit reads
        # q: its slope there is 0).
        kinds = model.jnt_type[model.dof_jntid[dofs]]
        hinge = (kinds == 2) | (kinds == 3)  # mjJNT_SLIDE, mjJNT_HINGE
        stack.qadr = _index(np.where(hinge, _qpos_of_dofs(model, dofs), 0))
    stack.const = const.reshape(-1)
    stack.per_dt = per_dt.reshape(-1)
    stack.slope = slope


def stack_of(limits: Sequence[Any], nv: int, model: Any) -> BoxStack | None:
    """The stack of ``limits`` when every limit is a box limit with rows, else ``None``.

    Made once by whoever evaluates these limits step after step
    (:class:`~diffik.hqp.hard_rows.LimitRows`).

    Raises:
        InvalidInput: a limit built on a model of other sizes than ``model``.
    """
    plans = []
    for i, lim in enumerate(limits):
        plan = plan_of(lim, nv, model, (-1, i))
        if plan is None:
            return None
        plans.append(plan)
    if not plans:
        return None
    first = limits[0]
    memo = getattr(first, STACK_ATTR, None)
    if (
        type(memo) is _StackMemo
        and memo.model is model
        and len(memo.limits) == len(limits)
        and all(a is b for a, b in zip(memo.limits, limits, strict=True))
        and all(a is b for a, b in zip(memo.plans, plans, strict=True))
    ):
        return memo.stack
    stack = _make_stack(limits, tuple(plans), nv, model)
    try:
        setattr(first, STACK_ATTR, _StackMemo(model, tuple(limits), tuple(plans), stack))
    except (AttributeError, TypeError):  # a limit with __slots__: no memo
        pass
    return stack


def _make_stack(
    limits: Sequence[Any], plans: tuple[_BoxPlan, ...], nv: int, model: Any
) -> BoxStack:
    """The stack of ``limits`` (their box plans ``plans``), made anew."""
    starts = np.cumsum([0] + [p.g.shape[0] for p in plans])
    stack = BoxStack(
        tuple(plans),
        np.vstack([p.g for p in plans]),
        tuple(entry_name(lim) for lim in limits),
        tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(starts)),
        np.zeros(0, dtype=int),
        int(model.nq),
        nv,
    )
    _layout(stack, model)
    return stack


class BoxBuffers:
    """The bounds of a box stack, written in place: ``h`` (r,), ``lb`` and ``ub`` (nv,).

    Row block ``j`` (one per limit and side) is ``h_j = const_j + dt per_dt_j + slope_j q``
    on the limited dofs: ``gain (q_max - q)``, ``gain (q - q_min)`` for a
    ConfigurationLimit, ``dt v_max`` twice for a VelocityLimit [rad]; ``ub`` is the least
    upper bound, ``lb`` the greatest lower, ``NO_BOUND`` and ``-NO_BOUND`` at the dofs no
    limit covers. The views of the blocks are made once, so a step is a handful of numpy calls.
    """

    def __init__(self, stack: BoxStack):
        self.stack = stack
        slope = stack.slope
        assert slope is not None  # every stack of stack_of is laid out
        self._slope = slope
        nv = stack.nv
        self._take = stack.take
        self._qadr = stack.qadr
        self._blocks = np.empty(slope.shape)  # (2 limits, nu)
        self.h = self._blocks.reshape(-1) if stack.take is None else np.empty(stack.take.size)
        # ub and lb are the two rows of one buffer: one reduction writes both.
        self._bounds = np.empty((2, nv))
        self._bounds[0], self._bounds[1] = NO_BOUND, -NO_BOUND  # dofs no limit covers
        self.ub, self.lb = self._bounds[0], self._bounds[1]
        dofs = stack.dofs
        self._scatter = None if isinstance(dofs, slice) else dofs
        self._limited = (
            self._bounds[:, dofs] if isinstance(dofs, slice) else np.empty((2, slope.shape[1]))
        )  # [ub; -lb] on the limited dofs
        self._sides = self._blocks.reshape(slope.shape[0] // 2, 2, slope.shape[1])

    def fill(self, q: np.ndarray, dt: float, check: bool = True) -> None:
        """Write the bounds at ``q`` (nq,) [rad] for the time step ``dt`` [s].

        ``check=False``: the caller has checked that ``q`` is finite (then so is ``h``).

        Raises:
            InvalidInput: ``q`` is not finite.
        """
        stack = self.stack
        cached = stack.base  # (dt, base): read and replaced whole, so threads cannot mix them
        slope = self._slope
        if cached is None or cached[0] != dt:
            const, per_dt = stack.const, stack.per_dt
            assert const is not None and per_dt is not None
            with np.errstate(invalid="ignore"):  # inf + 0 dt is inf: the uncovered dofs
                base = const + dt * per_dt
            cached = (dt, base.reshape(slope.shape))
            stack.base = cached
        blocks = self._blocks
        np.multiply(slope, q[self._qadr], out=blocks)
        np.add(blocks, cached[1], out=blocks)
        limited = self._limited
        np.minimum.reduce(self._sides, axis=0, out=limited)  # [ub; -lb]
        np.negative(limited[1], out=limited[1])
        if self._scatter is not None:
            self._bounds[:, self._scatter] = limited
        if self._take is not None:
            np.take(blocks, self._take, out=self.h)
        if check and not math.isfinite(np.add.reduce(self.h)):
            raise InvalidInput(f"the configuration q must be finite, got {q!r}")


def box_stack(limits: Sequence[Any], model: Any) -> BoxStack | None:
    """The row layout of ``limits`` when they are all box limits, else None.

    Box limits: :class:`mink.ConfigurationLimit` without limited ball joints and
    :class:`mink.VelocityLimit` (exact types), on any subset of the dofs, floating base
    or not; :class:`BoxBuffers` then writes their bounds in place. ``stack.g`` holds the
    constant rows ``G``.

    Raises:
        InvalidInput: a limit built on a model of other sizes than ``model``.
    """
    if not limits:
        return None
    return stack_of(limits, model.nv, model)
