r"""The one builder of a :class:`~diffik.hqp.problem.Hierarchy`: levels and limits to arrays.

:func:`diffik.build_hierarchy` and :class:`diffik.IKSolver` both build through a
:class:`HierarchyBuilder`, so the two give the same arrays by construction:
``build_hierarchy`` is a throwaway builder's :meth:`~HierarchyBuilder.build`, the
``IKSolver`` keeps its builder (and so its buffers) from step to step.

- At construction the builder checks the levels (non-empty sequences of the entries of
  :mod:`diffik.tasks.kinds`, each classified once) and the limits (default
  ``[mink.ConfigurationLimit(model)]`` as in mink, ``[]`` for none), and makes the box
  limits' layout once (:class:`~diffik.hqp.hard_rows.LimitRows`).
- At the first build (and whenever a shape changes) it evaluates every task through the
  validated path (:func:`~diffik.hqp.rows.evaluate_task`) and lays out one buffer for all
  the equality rows, ``A`` (M, nv) and ``b`` (M,), each level a contiguous block of it.
- At every later build each task's error, Jacobian and feed-forward are written in place
  (:func:`~diffik.hqp.rows.fill_equality_rows`, the one formula ``A = diag(c) J``,
  ``b = c (f - a e)``; mink's ``FrameTask``, ``ComTask``, ``PostureTask`` and
  ``DampingTask`` straight from MuJoCo, bitwise the same rows,
  :mod:`~diffik.hqp.task_rows`), box limits fill their bounds in place (mixed with other
  limits, a collision limit say, only those are evaluated, their rows copied into kept
  buffers while their row counts hold: :meth:`~diffik.hqp.hard_rows.LimitRows.fill`),
  and a single finiteness check runs on the assembled rows. An objective-only task's rows
  (:func:`~diffik.hqp.rows.objective_rows`) are factored anew each build and copied into
  their block. A non-finite value, or a shape that changed, sends the build through the
  validated path again, which names the task and the bad quantity.
- A joint outside its range gets position-limit rows clipped to what the velocity limits
  allow (:mod:`diffik.hqp.range_recovery`).

The arrays of a kept builder's hierarchy are its buffers: overwritten by the next build
(copy them to keep them). A kept builder also gives its hierarchy a ``workspace`` (a
dict) where the backends keep what they reuse from one solve to the next (the DAQP
layout and model of :mod:`diffik.solve.backends.hdaqp_layout`); a throwaway one keeps
nothing, but the box layout of its limits is memoized on the limit objects themselves
(:mod:`diffik.hqp.box_limits`, "Per-object memo"), so a functional call with the same
limits does not lay it out again. One builder per thread.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput, TargetNotSet
from .entry_models import check_entry_model
from .hard_rows import HardRows, LimitRows, check_limits
from .problem import Hierarchy, Level
from .range_recovery import recover_range
from .rows import (
    check_configuration,
    classify_levels,
    evaluate_task,
    fill_equality_rows,
    inequality_rows,
    non_finite_rows,
    objective_rows,
    stack,
    task_cost,
    task_error,
)
from .task_rows import plan_task_rows

__all__ = ["BUILDER_ATTR", "HierarchyBuilder", "joint_range_limits", "reused_builder"]


def joint_range_limits(model: mujoco.MjModel) -> list[Any]:
    """``[mink.ConfigurationLimit(model)]``: the hard limits of ``limits=None`` (as mink's
    ``solve_ik``) in :func:`diffik.solve_ik`, :func:`diffik.build_hierarchy` and
    :class:`diffik.IKSolver`.

    Not :func:`diffik.default_limits`, which is the controller's (the joint range and the
    scene's velocity limits, :mod:`diffik.scenes`).
    """
    return [mink.ConfigurationLimit(model)]


class HierarchyBuilder:
    """Levels of tasks and hard limits on one model, built into a :class:`Hierarchy`.

    Args:
        model: the MuJoCo model.
        levels: levels of tasks, highest priority first (each a non-empty sequence of
            entries of :mod:`diffik.tasks.kinds`); the structure is fixed, the tasks'
            targets may change between builds.
        limits: hard limits; ``None``: :func:`joint_range_limits`, ``[]`` for none.
        keep: whether the builder is kept from step to step (an ``IKSolver``'s): then its
            hierarchy gets a backend ``workspace`` and a step-check buffer.

    Raises:
        InvalidInput: bad levels, an entry of no kind, bad limits, a limit or task built on
            another model.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        levels: Sequence[Sequence[Any]],
        limits: Sequence[Any] | None = None,
        keep: bool = True,
    ):
        self.model = model
        self.nv = int(model.nv)
        self.levels, self._kinds = classify_levels(levels)
        for k, level in enumerate(self.levels):
            for i, task in enumerate(level):
                check_entry_model(task, model, (k, i))
        self.limits = joint_range_limits(model) if limits is None else check_limits(limits, model)
        self.keep = keep
        # Per equality task: (task, where, e shape, J shape, kept rows, has feed-forward,
        # its A rows, its b rows, its fast rows or None), the rows being views into
        # self._rows; fast rows (task_rows.py) for mink's Frame/Com/Posture/DampingTask and
        # diffik's VelocityTask and JointTargetTask.
        self._fast: list[tuple[Any, ...]] = []
        # Per objective-only task: (task, where, its A rows, its b rows), views as above.
        self._objectives: list[tuple[Any, tuple[int, int], np.ndarray, np.ndarray]] = []
        self._soft: list[tuple[int, list[tuple[Any, tuple[int, int]]]]] = []
        self._rows = np.zeros(0)
        self._hierarchy: Hierarchy | None = None
        self._planned_for: mujoco.MjModel | None = None
        self._lay_out_limits()

    def _lay_out_limits(self) -> None:
        """The hard rows' layout from the limits' current values, and a plan to be made
        anew at the next build (its hierarchy holds the old layout's buffers)."""
        self.hard = LimitRows(self.limits, self.model)
        self._hierarchy = None
        box = self.hard.box
        if box is not None:
            self._pair = (box.lb, box.ub)

    @property
    def hierarchy(self) -> Hierarchy | None:
        """The hierarchy of the last build (``None`` before the first)."""
        return self._hierarchy

    def build(self, configuration: mink.Configuration, dt: float) -> Hierarchy:
        """The hierarchy at ``configuration`` for the time step ``dt`` [s] (checked by the
        caller: finite and positive).

        Raises:
            InvalidInput: a configuration of another model, a non-finite ``q``, a task's
                own error (a target not set), non-finite or misshapen rows.
        """
        model = getattr(configuration, "model", None)
        if model is not self.model:
            check_configuration(configuration, self.model)
        qpos = configuration.data.qpos
        if not math.isfinite(float(np.add.reduce(qpos))):
            raise InvalidInput(f"the configuration q must be finite, got {qpos.tolist()}")
        if self.hard.stale():  # a limit's bounds changed since the layout: lay it out anew
            self._lay_out_limits()
        hierarchy = self._hierarchy
        if hierarchy is None or self._planned_for is not model or not self._fill(configuration, dt):
            hierarchy = self._plan(configuration, dt)
        for k, entries in self._soft:
            lv = hierarchy.levels[k]
            lv.C, lv.d = stack([inequality_rows(e, configuration, dt, w) for e, w in entries])
        self._hard(hierarchy, configuration, dt)
        return hierarchy

    def _fill(self, configuration: mink.Configuration, dt: float) -> bool:
        """Write every task's rows in place; False when a shape changed or a value is bad."""
        where = None
        try:
            for task, where, e_shape, j_shape, keep, has_ff, a, b, fast in self._fast:
                if fast is not None:  # a known mink task's rows, from MuJoCo in place
                    done = fast.fill(configuration, dt)
                    if done:
                        continue
                    if done is False:
                        return False
                e = task.compute_error(configuration)
                jac = task.compute_jacobian(configuration)
                ff = task.compute_feedforward(configuration, dt) if has_ff else None
                if (
                    type(e) is not np.ndarray
                    or type(jac) is not np.ndarray
                    or e.shape != e_shape
                    or jac.shape != j_shape
                ):
                    return False
                cost = task.cost
                if type(cost) is not np.ndarray or cost.shape != e_shape:
                    cost = task_cost(task, e_shape[0], where)
                if keep is None:
                    if np.count_nonzero(cost) != e_shape[0]:
                        return False
                elif not np.array_equal(np.flatnonzero(cost), keep):
                    return False
                if ff is not None and (type(ff) is not np.ndarray or ff.shape != e_shape):
                    return False
                fill_equality_rows(e, jac, cost, float(task.gain), ff, keep, a, b)
        except (mink.exceptions.MinkError, TargetNotSet) as exc:
            assert where is not None  # the loop raised inside an entry
            raise task_error(where, self.levels[where[0]][where[1]], exc) from exc
        except (TypeError, ValueError, IndexError):
            return False  # planned again: the validated path names the task and the error
        for task, where, a, b in self._objectives:
            a_new, b_new = objective_rows(task, configuration, where)
            if a_new.shape != a.shape:
                return False
            a[...], b[...] = a_new, b_new
        return math.isfinite(np.add.reduce(self._rows))

    def _plan(self, configuration: mink.Configuration, dt: float) -> Hierarchy:
        """Evaluate every task through the validated path and lay out the row buffer."""
        nv = self.nv
        evaluated: list[tuple[Any, ...]] = []  # equality and objective entries, in order
        self._soft = []
        for k, level in enumerate(self.levels):
            soft = []
            for i, task in enumerate(level):
                kind = self._kinds[k][i]
                if kind == "inequality":
                    soft.append((task, (k, i)))
                elif kind == "objective":
                    rows = objective_rows(task, configuration, (k, i))
                    evaluated.append((rows[0].shape[0], (k, i), task, rows))
                else:
                    ev = evaluate_task(task, configuration, dt, (k, i))
                    keep = ev[-1]
                    evaluated.append(
                        (ev[0].shape[0] if keep is None else keep.size, (k, i), task, ev)
                    )
            if soft:
                self._soft.append((k, soft))
        total = sum(x[0] for x in evaluated)
        # One buffer: A (M, nv) then b (M,), both contiguous; one finiteness check per step.
        self._rows = np.zeros(total * (nv + 1))
        a_all, b_all = self._rows[: total * nv].reshape(total, nv), self._rows[total * nv :]
        self._fast = []
        self._objectives = []
        start = 0
        spans = [(0, 0)] * len(self.levels)  # each level's equality rows in the buffer
        for m, (k, i), task, payload in evaluated:
            a, b = a_all[start : start + m], b_all[start : start + m]
            if len(payload) == 2:  # an objective's rows (A, b), already checked
                a[...], b[...] = payload
                self._objectives.append((task, (k, i), a, b))
            else:
                e, jac, ff, cost, keep = payload
                fill_equality_rows(e, jac, cost, float(task.gain), ff, keep, a, b)
                if not math.isfinite(np.add.reduce(a, None) + np.add.reduce(b)):
                    raise non_finite_rows(task, (k, i), e, jac, cost, ff)
                fast = plan_task_rows(task, configuration.model, keep, a, b, ff is not None)
                self._fast.append(
                    (task, (k, i), e.shape, jac.shape, keep, ff is not None, a, b, fast)
                )
            spans[k] = (spans[k][0] if spans[k][1] > spans[k][0] else start, start + m)
            start += m
        empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
        levels = [
            Level(a_all[lo:hi], b_all[lo:hi], empty_c, empty_d, tuple(type(t).__name__ for t in lv))
            for (lo, hi), lv in zip(spans, self.levels, strict=True)
        ]
        box, stack_ = self.hard.box, self.hard.stack
        if box is None or stack_ is None:  # no limits: nothing changes; others: every step
            general = np.zeros(0, dtype=int)
            hierarchy = Hierarchy(levels, empty_c, empty_d, (), (), nv, None, general)
        else:
            hierarchy = Hierarchy(
                levels, stack_.g, box.h, stack_.names, stack_.slices, nv, self._pair, stack_.general
            )
            if self.keep:
                hierarchy.scratch = np.empty((2, nv))
        if self.keep:
            hierarchy.workspace = {}
        hierarchy.plans = {}  # a functional call's builder (reused_builder) keeps it too
        self._hierarchy = hierarchy
        self._planned_for = configuration.model
        return hierarchy

    def _hard(self, hierarchy: Hierarchy, configuration: mink.Configuration, dt: float) -> None:
        """Write this step's hard rows into ``hierarchy`` (box limits in place)."""
        if not self.limits:
            return
        box, stack_ = self.hard.box, self.hard.stack
        if box is not None and stack_ is not None:
            lb, ub = self._pair
            box.fill(configuration.data.qpos, dt, check=False)
            if not np.count_nonzero(np.greater(lb, ub)):  # range_recovery.needs_recovery
                hierarchy.h, hierarchy.box = box.h, self._pair
                return
            hard = HardRows(
                stack_.g, box.h, stack_.names, stack_.slices, self._pair, stack_.general
            )
        else:  # box limits and others: the box in place, only the others evaluated
            hard, in_range = self.hard.fill(configuration, dt)
            if in_range:
                hierarchy.G, hierarchy.h, hierarchy.box = hard.G, hard.h, hard.box
                hierarchy.limit_names, hierarchy.limit_slices = hard.names, hard.slices
                hierarchy.general = hard.general
                return
        hard = recover_range(hard, self.limits)
        hierarchy.G, hierarchy.h, hierarchy.box = hard.G, hard.h, hard.box
        hierarchy.limit_names, hierarchy.limit_slices = hard.names, hard.slices
        hierarchy.general = hard.general


#: The attribute of a hierarchy's first task holding the builders of the functional calls
#: on it (:func:`reused_builder`), one per thread: the per-object memo of this module.
BUILDER_ATTR = "_diffik_builders"
#: Most builders the memo keeps per thread (the newest first): a loop that alternates a
#: few hierarchies on the same first task (the levels, then level 1 alone) keeps them all.
MEMO_BUILDERS = 4


def _same(a: Sequence[Any] | None, b: Sequence[Any] | None) -> bool:
    """Whether two sequences hold the same objects (identity) in the same places."""
    if a is None or b is None:
        return a is b
    return len(a) == len(b) and all(x is y for x, y in zip(a, b, strict=True))


def reused_builder(
    model: mujoco.MjModel, levels: Sequence[Sequence[Any]], limits: Sequence[Any] | None
) -> HierarchyBuilder:
    """The builder of a functional call (:func:`diffik.solve_ik`), reused across calls.

    Per-object memo: the first task of the first level keeps, per thread, the last
    :data:`MEMO_BUILDERS` builders made for a model, task objects in their places and
    limit objects (all compared by identity, so a level edited in place or another
    limit list gets a new builder). Its hierarchy keeps no workspace (``keep=False``): every
    solve starts cold and the answer depends only on the call's arguments; only the
    checks and the row layout of the first call are reused, the rows are written anew
    (:meth:`HierarchyBuilder.build`). Not for :func:`diffik.build_hierarchy`, whose
    arrays the caller keeps: they would be the memo's buffers.
    """
    try:
        first = levels[0][0]
        memo = getattr(first, BUILDER_ATTR, None)
    except (TypeError, IndexError, KeyError):
        return HierarchyBuilder(model, levels, limits, keep=False)  # the checks name it
    thread = threading.get_ident()
    kept = memo.get(thread) if isinstance(memo, dict) else None
    for entry in kept or ():
        if (
            entry[0] is model
            and _same(entry[2], limits)
            and len(entry[1]) == len(levels)
            and all(_same(a, b) for a, b in zip(entry[1], levels, strict=True))
        ):
            return entry[3]
    builder = HierarchyBuilder(model, levels, limits, keep=False)
    frozen = [tuple(level) for level in levels]
    record = (model, frozen, None if limits is None else tuple(limits), builder)
    try:
        if not isinstance(memo, dict):
            memo = {}
            setattr(first, BUILDER_ATTR, memo)
        memo[thread] = [record, *(kept or [])][:MEMO_BUILDERS]
    except (AttributeError, TypeError):
        pass  # a task that takes no attribute: no memo, a fresh builder each call
    return builder
