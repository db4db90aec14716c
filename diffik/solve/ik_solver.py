r"""A stateful solver for a control loop: the levels and limits checked once, rows in place.

:func:`diffik.solve_ik_result` validates every level, task, limit and array at every call
and allocates every row block anew; in a 1 kHz loop that is most of the step (the solve
itself is a few microseconds). :class:`IKSolver` does that work once:

- at construction it checks the levels (non-empty sequences of the entries of
  :mod:`diffik.tasks.kinds`: equality, inequality and objective-only tasks, each
  classified once), the limits and the solver name, with the same messages as
  :func:`diffik.build_hierarchy`;
- at the first step (and whenever a shape changes) it evaluates every task through the
  validated path (:func:`diffik.hqp.rows.evaluate_task`) and lays out one buffer for all the
  equality rows, ``A`` (M, nv) and ``b`` (M,), each level a contiguous block of it;
- at every later step each task's error, Jacobian and feed-forward are written in place
  (:func:`diffik.hqp.rows.fill_equality_rows`, the one formula ``A = diag(c) J``,
  ``b = c (f - a e)``), box limits fill their bounds in place
  (:class:`diffik.hqp.box_limits.BoxBuffers`), and a single finiteness check runs on the
  assembled rows. An objective-only task's rows (:func:`diffik.hqp.rows.objective_rows`) are
  factored anew each step and copied into their block. A non-finite value, or a shape
  that changed, sends the step through the validated path again, which names the task
  and the bad quantity.

The step is then solved exactly as :func:`diffik.solve_ik_result` solves it
(:func:`diffik.solve.api.solve_built`: the backend, the step check, the optional
fallback chain, the report), so both give the same answer.

The arrays of :meth:`IKSolver.build`'s hierarchy are the solver's buffers: they are
overwritten by the next step (copy them to keep them). One solver per thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InfeasibleLimits, InvalidInput, TargetNotSet
from ..hqp.box_limits import BoxBuffers, BoxStack, box_stack
from ..hqp.conflicts import explain_infeasible
from ..hqp.hard_rows import HardRows, hard_rows
from ..hqp.limit_models import check_limit_model
from ..hqp.problem import Hierarchy, Level
from ..hqp.range_recovery import recover_range
from ..hqp.rows import (
    check_configuration,
    check_dt,
    check_levels,
    default_limits,
    evaluate_task,
    fill_equality_rows,
    inequality_rows,
    label,
    non_finite_rows,
    objective_rows,
    stack,
    task_cost,
    task_error,
)
from ..tasks.kinds import InequalityTask, entry_kind
from .api import IKResult, solve_built
from .fallback import Fallback, backup_solvers, resolve, solve_with_fallback
from .registry import backend_of

__all__ = ["IKSolver"]


class IKSolver:
    """Strict-priority differential IK with the checks and allocations done once.

    Args:
        model: the MuJoCo model (or a ``mink.Configuration``, whose model is taken).
        levels: levels of tasks, highest priority first (as for :func:`diffik.solve_ik`);
            the structure is fixed, the tasks' targets may change between steps.
        dt: default integration time step [s] (each call may pass its own).
        solver: backend name (:func:`diffik.solve.registry.available_solvers`); ``None``
            (default): ``"hdaqp"`` with the backup solvers where it fails, as for
            :func:`diffik.solve_ik` (the policy of :mod:`diffik.solve.fallback`).
        limits: hard limits; default ``[mink.ConfigurationLimit(model)]`` as in
            :func:`diffik.solve_ik`, ``[]`` for none.
        fallback: ``None`` (default): the policy; ``True`` or solver names: take the
            safe answer of :mod:`diffik.solve.fallback` when the solver fails; ``False``: raise.
        options: backend options and solver settings, as for :func:`diffik.solve_ik`.

    Raises:
        InvalidInput: bad levels, an entry that is no task, a limit without
            ``compute_qp_inequalities``, a bad ``dt``.
        UnknownSolver: ``solver`` is not available.
    """

    def __init__(
        self,
        model: mujoco.MjModel | mink.Configuration,
        levels: Sequence[Sequence[Any]],
        dt: float | None = None,
        solver: str | None = None,
        limits: Sequence[Any] | None = None,
        fallback: Fallback = None,
        **options: Any,
    ):
        if isinstance(model, mink.Configuration):
            model = model.model
        if not isinstance(model, mujoco.MjModel):
            raise InvalidInput(
                f"model must be a mujoco.MjModel or a mink.Configuration, got {model!r}"
            )
        self.model = model
        self.nv = int(model.nv)
        self.dt = None if dt is None else check_dt(dt)
        self.levels = check_levels(levels)
        self._kinds = [[entry_kind(e) for e in level] for level in self.levels]
        backend_of(resolve(solver, fallback)[0])  # UnknownSolver now, not at the first step
        self.solver = solver
        if fallback is not None:
            backup_solvers(fallback)  # a bad fallback argument fails now, not at the first step
        self.fallback = fallback
        self.options = options
        self.limits = list(default_limits(model) if limits is None else limits)
        for i, limit in enumerate(self.limits):
            if not isinstance(limit, InequalityTask):  # once, at construction
                raise InvalidInput(
                    f"{label((-1, i), limit)}: {limit!r} has no compute_qp_inequalities"
                )
            check_limit_model(limit, model, (-1, i))
        self._box: BoxStack | None = box_stack(self.limits, model)
        # Per equality task: (task, where, e shape, J shape, kept rows, has feed-forward,
        # its A rows, its b rows), the rows being views into self._rows.
        self._fast: list[tuple[Any, ...]] = []
        # Per objective-only task: (task, where, its A rows, its b rows), views as above.
        self._objectives: list[tuple[Any, tuple[int, int], np.ndarray, np.ndarray]] = []
        self._soft: list[tuple[int, list[tuple[Any, tuple[int, int]]]]] = []
        self._rows = np.zeros(0)
        self._hierarchy: Hierarchy | None = None
        self._planned_for: mujoco.MjModel | None = None
        if self._box is not None:
            self._bounds = BoxBuffers(self._box)
            self._h, self._lb, self._ub = self._bounds.h, self._bounds.lb, self._bounds.ub
            self._pair = (self._lb, self._ub)

    # Building. ---------------------------------------------------------------------------

    def build(self, configuration: mink.Configuration, dt: float | None = None) -> Hierarchy:
        """The hierarchy of this step, as :func:`diffik.build_hierarchy` would build it.

        Args:
            configuration: the robot configuration (``configuration.update`` done).
            dt: time step [s]; default the solver's.

        Returns:
            The hierarchy; its arrays are the solver's buffers (valid until the next step).

        Raises:
            InvalidInput: as :func:`diffik.build_hierarchy`.
        """
        dt = self._dt(dt)
        model = getattr(configuration, "model", None)
        if model is not self.model:
            check_configuration(configuration, self.model)
        qpos = configuration.data.qpos
        if not math.isfinite(float(np.add.reduce(qpos))):
            raise InvalidInput(f"the configuration q must be finite, got {qpos!r}")
        hierarchy = self._hierarchy
        if hierarchy is None or self._planned_for is not model or not self._fill(configuration, dt):
            hierarchy = self._plan(configuration, dt)
        for k, entries in self._soft:
            lv = hierarchy.levels[k]
            lv.C, lv.d = stack([inequality_rows(e, configuration, dt, w) for e, w in entries])
        self._hard(hierarchy, configuration, dt)
        return hierarchy

    def _dt(self, dt: float | None) -> float:
        if dt is None:
            if self.dt is None:
                raise InvalidInput("dt must be given (to the call or to IKSolver) [s], got None")
            return self.dt
        return dt if type(dt) is float and 0.0 < dt < math.inf else check_dt(dt)

    def _fill(self, configuration: mink.Configuration, dt: float) -> bool:
        """Write every task's rows in place; False when a shape changed or a value is bad."""
        where = None
        try:
            for task, where, e_shape, j_shape, keep, has_ff, a, b in self._fast:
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
                self._fast.append((task, (k, i), e.shape, jac.shape, keep, ff is not None, a, b))
            spans[k] = (spans[k][0] if spans[k][1] > spans[k][0] else start, start + m)
            start += m
        empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
        levels = [
            Level(a_all[lo:hi], b_all[lo:hi], empty_c, empty_d, tuple(type(t).__name__ for t in lv))
            for (lo, hi), lv in zip(spans, self.levels, strict=True)
        ]
        box = self._box
        if box is None:  # no limits: nothing changes; other limits: written every step
            general = np.zeros(0, dtype=int)
            self._hierarchy = Hierarchy(levels, empty_c, empty_d, (), (), nv, None, general)
        else:
            self._hierarchy = Hierarchy(
                levels, box.g, self._h, box.names, box.slices, nv, self._pair, box.general
            )
            self._hierarchy.scratch = np.empty((2, nv))
        self._planned_for = configuration.model
        return self._hierarchy

    def _hard(self, hierarchy: Hierarchy, configuration: mink.Configuration, dt: float) -> None:
        """Write this step's hard rows into ``hierarchy`` (box limits in place)."""
        if not self.limits:
            return
        box = self._box
        if box is not None:
            lb, ub = self._lb, self._ub
            self._bounds.fill(configuration.data.qpos, dt, check=False)
            if not np.count_nonzero(np.greater(lb, ub)):  # range_recovery.needs_recovery
                hierarchy.h, hierarchy.box = self._h, self._pair
                return
            hard = HardRows(box.g, self._h, box.names, box.slices, self._pair, box.general)
        else:
            hard = hard_rows(configuration, self.limits, dt)
        hard = recover_range(hard, self.limits)
        hierarchy.G, hierarchy.h, hierarchy.box = hard.G, hard.h, hard.box
        hierarchy.limit_names, hierarchy.limit_slices = hard.names, hard.slices
        hierarchy.general = hard.general

    # Solving. ----------------------------------------------------------------------------

    def solve(self, configuration: mink.Configuration, dt: float | None = None) -> IKResult:
        """Build and solve this step; the same result as :func:`diffik.solve_ik_result`.

        Args:
            configuration: the robot configuration (``configuration.update`` done).
            dt: time step [s]; default the solver's.

        Returns:
            The velocity ``v`` (nv,) [rad/s] and the report.

        Raises:
            InvalidInput, UnknownSolver, LimitsNotSupported, SolverFailure,
            InfeasibleLimits: as :func:`diffik.solve_ik_result`.
        """
        start = time.perf_counter()
        dt = self._dt(dt)
        hierarchy = self.build(configuration, dt)
        return solve_built(hierarchy, dt, self.solver, self.options, self.fallback, start=start)

    def solve_v(self, configuration: mink.Configuration, dt: float | None = None) -> np.ndarray:
        """The velocity only, ``v = dq / dt`` (nv,) [rad/s], like :func:`diffik.solve_ik`.

        The same solve as :meth:`solve` without the report (residuals, active limits).
        """
        dt = self._dt(dt)
        hierarchy = self.build(configuration, dt)
        # _solve_dq without its argument checks (solver and levels were checked once).
        try:
            out = solve_with_fallback(hierarchy, self.solver, self.options, self.fallback)
        except InfeasibleLimits as exc:
            raise explain_infeasible(hierarchy, exc) from exc
        return out.dq / dt

    def __repr__(self) -> str:
        shape = [len(level) for level in self.levels]
        return f"IKSolver(solver={self.solver!r}, levels={shape}, limits={len(self.limits)})"
