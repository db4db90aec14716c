r"""Strict-priority levels over mink tasks: build the hierarchy, solve it, report.

A hierarchy is a sequence of levels, highest priority first. Each level holds

- **equality tasks** (any object with ``compute_error``, ``compute_jacobian``,
  ``gain`` and ``cost``; every ``mink.Task`` qualifies). A task with error
  ``e`` (k,), Jacobian ``J`` (k, nv), gain ``a`` and row weights ``c`` gives
  the rows

  .. math::  A = \mathrm{diag}(c) J, \qquad b = c \odot (f - a e),

  where ``f = task.compute_feedforward(configuration, dt)`` if the task has that
  method (diffik's velocity task: ``dt * xdot_ref``), else 0. Rows of cost 0 are
  dropped. mink's ``lm_damping`` is not used: priorities replace weights.
- **inequality tasks** (any object with ``compute_qp_inequalities(configuration,
  dt) -> mink.Constraint``, e.g. any ``mink.Limit``): soft rows ``C dq <= d`` at
  that priority, scaled by the entry's optional scalar ``cost`` (default 1).
- **objective-only tasks** (any object with only ``compute_qp_objective(configuration)
  -> mink.Objective(H, c)``, e.g. ``mink.KineticEnergyRegularizationTask``): the
  least-squares rows ``A = L^T``, ``b = -L^{-1} c`` of ``1/2 dq^T H dq + c^T dq`` with
  ``H = L L^T``, in any level (a positive-definite ``H`` leaves no freedom below it).

The contracts are the Protocols of :mod:`diffik.tasks.kinds`.

``limits`` (default ``[mink.ConfigurationLimit(model)]`` as in mink, ``[]``
disables) are **hard** rows ``G dq <= h`` above every level. Rows with
``h = +inf`` can never be active and are dropped.

Level ``k`` then asks, in the tangent step ``dq = v dt`` [rad],

.. math::  \min |A_k dq - b_k|^2 + |\max(C_k dq - d_k, 0)|^2

among the optima of the higher levels, subject to ``G dq <= h``; the remaining
freedom goes to the minimum-norm ``dq``. :class:`Hierarchy` is that problem as
plain arrays: it can be built and solved without MuJoCo.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import mink
import numpy as np

from ..exceptions import InfeasibleLimits, InvalidInput
from ..hqp.build import HierarchyBuilder, reused_builder
from ..hqp.conflicts import explain_infeasible
from ..hqp.problem import Hierarchy, Level, check_hierarchy
from ..hqp.results import ACTIVE_TOL, HierarchySolution, IKResult, active_limits, level_residuals
from ..validate import check_dt
from .fallback import Fallback, Outcome, resolve, solve_with_fallback
from .registry import check_options, get_backend

__all__ = [
    "ACTIVE_TOL",
    "Hierarchy",
    "HierarchySolution",
    "IKResult",
    "Level",
    "active_limits",
    "build_hierarchy",
    "check_dt",
    "level_residuals",
    "run_solve",
    "solve_built",
    "solve_hierarchy",
    "solve_ik",
    "solve_ik_result",
]


def build_hierarchy(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    limits: Sequence[Any] | None = None,
) -> Hierarchy:
    """Evaluate every task and limit once and stack them into a :class:`Hierarchy`.

    A throwaway :class:`~diffik.hqp.build.HierarchyBuilder` (the builder an
    :class:`diffik.IKSolver` keeps): the same arrays as ``IKSolver.build``.

    Args:
        configuration: the robot configuration (``configuration.update`` already done).
        levels: levels, highest priority first; each a non-empty sequence of
            equality, inequality and objective-only tasks (:mod:`diffik.tasks.kinds`).
        dt: integration time step [s].
        limits: hard limits; default ``[mink.ConfigurationLimit(model)]``, ``[]`` for none.

    A joint outside its range gets position-limit rows clipped to what the velocity
    limits allow, so it recovers toward the range (:mod:`diffik.hqp.range_recovery`).

    Raises:
        InvalidInput: an empty hierarchy or level, an entry of no kind of
            :mod:`diffik.tasks.kinds`, a task's own error (a target not set: the
            subclass :class:`diffik.TargetNotSet`), an objective whose ``H`` is not
            symmetric positive semi-definite, a Jacobian that does not match ``nv``,
            non-finite values (``q`` included), ``dt <= 0``, a ``configuration`` that
            is not a mink one.
    """
    dt = check_dt(dt)
    if getattr(configuration, "data", None) is None or not hasattr(configuration, "model"):
        raise InvalidInput(
            f"configuration must be a mink.Configuration (with model and data), "
            f"got {type(configuration).__name__}"
        )
    builder = HierarchyBuilder(configuration.model, levels, limits, keep=False)
    return builder.build(configuration, dt)


def _check_solve(
    hierarchy: Hierarchy, solver: str | None, fallback: Fallback, options: dict[str, Any]
) -> None:
    """The checks of a functional solve's arguments (:class:`diffik.IKSolver` makes them
    once, at construction; here at every call, the options too: the cascade's check of a
    QP solver's settings solves a one-variable QP)."""
    name = resolve(solver, fallback)[0]
    get_backend(name)  # UnknownSolver before anything else
    check_options(name, options)
    if not hierarchy.levels:
        raise InvalidInput("the hierarchy has no levels: expected at least one")


def run_solve(
    hierarchy: Hierarchy,
    solver: str | None,
    options: dict[str, Any],
    fallback: Fallback = None,
) -> Outcome:
    """The one solve path of every door (the functions here, :class:`diffik.IKSolver`,
    :class:`diffik.Controller`): run the backend ``solver`` names, check its answer
    (finite, within the hard limits, :func:`diffik.solve.fallback.check_step`), and fall
    back by the policy of :mod:`diffik.solve.fallback` (``solver=None``: the default solver
    with the solver chain); contradictory limits are named
    (:func:`diffik.hqp.conflicts.explain_infeasible`). The arguments are checked by the
    caller."""
    try:
        return solve_with_fallback(hierarchy, solver, options, fallback)
    except InfeasibleLimits as exc:
        raise explain_infeasible(hierarchy, exc) from exc


def solve_hierarchy(
    hierarchy: Hierarchy,
    solver: str | None = None,
    fallback: Fallback = None,
    **options: Any,
) -> HierarchySolution:
    """Solve a hierarchy with the backend ``solver`` names (see :mod:`diffik.solve.registry`).

    Args:
        hierarchy: the problem.
        solver: ``"hdaqp"``, ``"closed-form"`` or any installed qpsolvers name;
            ``None`` (default): ``"hdaqp"``, and where it fails the next backup solver
            that answers (``fallback`` says which; the policy of :mod:`diffik.solve.fallback`).
        fallback: ``None`` (default): the policy; ``True`` or a sequence of solver names:
            on a failure take the safe answer of :mod:`diffik.solve.fallback` instead of
            raising; ``False``: raise on any failure.
        options: backend options (``damping``, the cascade's ``regularization``) and
            solver settings, passed through (they override :data:`diffik.solve.registry.SOLVERS`).

    Raises:
        UnknownSolver: ``solver`` is not available here.
        LimitsNotSupported: the closed form was given inequality rows (without fallback).
        SolverFailure: the solver failed, or its step is non-finite or violates a hard
            limit beyond tolerance (a named solver without fallback; the default solver
            only when no backup solver answered either).
        InfeasibleLimits: the hard limits contradict each other (named in the message).
    """
    start = time.perf_counter()
    check_hierarchy(hierarchy)  # made by hand, perhaps: its arrays are checked here
    _check_solve(hierarchy, solver, fallback, options)
    out = run_solve(hierarchy, solver, options, fallback)
    elapsed = time.perf_counter() - start
    return HierarchySolution(
        out.dq,
        level_residuals(hierarchy, out.dq),
        active_limits(hierarchy, out.dq),
        out.backend,
        resolve(solver, fallback)[0],
        elapsed,
        out.fallback,
    )


def solve_ik_result(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    solver: str | None = None,
    limits: Sequence[Any] | None = None,
    fallback: Fallback = None,
    **options: Any,
) -> IKResult:
    """Build and solve the hierarchy; return the velocity and a report.

    Args:
        configuration: the robot configuration.
        levels: levels of tasks, highest priority first.
        dt: integration time step [s].
        solver: backend name (see :func:`diffik.solve.registry.available_solvers`); ``None``
            (default): ``"hdaqp"``, and where it fails the same hierarchy solved by the
            next backup solver that answers (``IKResult.fallback`` says which); it
            raises only when none can. A named solver's failures raise.
        limits: hard limits; default ``[mink.ConfigurationLimit(model)]``.
        fallback: ``None`` (default): the policy above; ``True`` or a sequence of solver
            names: on a failure take the safe answer of :mod:`diffik.solve.fallback` (reported
            in ``IKResult.fallback``: another solver, the clipped closed form or zero
            velocity) instead of raising; ``False``: raise on any failure.
        options: backend options and solver settings.

    Raises:
        The errors of :func:`build_hierarchy` and :func:`solve_hierarchy`.
    """
    start = time.perf_counter()
    hierarchy = _build_reused(configuration, levels, dt, limits)
    _check_solve(hierarchy, solver, fallback, options)
    return solve_built(hierarchy, dt, solver, options, fallback, start=start)


def _build_reused(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    limits: Sequence[Any] | None,
) -> Hierarchy:
    """:func:`build_hierarchy` through the builder memoized on the tasks
    (:func:`~diffik.hqp.build.reused_builder`): the same checks and arrays, the checks and
    the layout made once for a call repeated on the same objects."""
    dt = check_dt(dt)
    if getattr(configuration, "data", None) is None or not hasattr(configuration, "model"):
        raise InvalidInput(
            f"configuration must be a mink.Configuration (with model and data), "
            f"got {type(configuration).__name__}"
        )
    return reused_builder(configuration.model, levels, limits).build(configuration, dt)


def solve_built(
    hierarchy: Hierarchy,
    dt: float,
    solver: str | None,
    options: dict[str, Any],
    fallback: Fallback = None,
    solve_on: Hierarchy | None = None,
    start: float | None = None,
) -> IKResult:
    """Solve a built hierarchy into an :class:`IKResult` (the report on ``hierarchy``), by
    :func:`run_solve` (the arguments checked by the caller).

    ``solve_on`` (default ``hierarchy``) is the problem actually solved: the controller's
    chatter guard hands a damped copy (:mod:`diffik.loop.chatter_guard`) with the same limits.
    """
    start = time.perf_counter() if start is None else start
    out = run_solve(hierarchy if solve_on is None else solve_on, solver, options, fallback)
    dq = out.dq
    return IKResult(
        dq / float(dt),
        dq,
        level_residuals(hierarchy, dq),
        active_limits(hierarchy, dq),
        out.backend,
        resolve(solver, fallback)[0],
        time.perf_counter() - start,
        out.fallback,
    )


def solve_ik(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    solver: str | None = None,
    limits: Sequence[Any] | None = None,
    fallback: Fallback = None,
    **options: Any,
) -> np.ndarray:
    """Like ``mink.solve_ik`` with strict priority levels: the velocity ``v = dq / dt``.

    The same solve as :func:`solve_ik_result` without the report (residuals, active
    limits), the cheapest call for a control loop that does not log them. The same
    failure policy: ``solver=None`` falls back to another solver where ``"hdaqp"`` fails,
    a named solver raises (:mod:`diffik.solve.fallback`).

    Returns:
        (nv,) tangent velocity [rad/s]; integrate it with
        ``configuration.integrate_inplace(v, dt)``.
    """
    hierarchy = _build_reused(configuration, levels, dt, limits)
    _check_solve(hierarchy, solver, fallback, options)
    return run_solve(hierarchy, solver, options, fallback).dq / float(dt)
