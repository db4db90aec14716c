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
from dataclasses import dataclass, field
from typing import Any

import mink
import numpy as np

from .exceptions import InvalidInput, SolverFailure
from .rows import (
    check_dt,
    check_rows,
    default_limits,
    entry_name,
    equality_rows,
    inequality_rows,
    stack,
)

#: A hard row ``i`` counts as active when ``G_i dq >= h_i - ACTIVE_TOL * max(1, |h_i|)``.
ACTIVE_TOL = 1e-6


@dataclass
class Level:
    """One priority level as plain arrays.

    Attributes:
        A: (m, nv) weighted equality rows (``m`` may be 0).
        b: (m,) their right-hand side.
        C: (p, nv) soft inequality rows ``C dq <= d`` (``p`` may be 0).
        d: (p,) their bounds.
        names: class names of the level's entries, for reports.
    """

    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    d: np.ndarray
    names: tuple[str, ...] = ()

    @property
    def nrows(self) -> int:
        """Number of rows, equality plus inequality."""
        return int(self.A.shape[0] + self.C.shape[0])


@dataclass
class Hierarchy:
    """What :func:`build_hierarchy` returns: a hierarchy as plain arrays.

    Attributes:
        levels: the levels, highest priority first.
        G: (r, nv) hard rows ``G dq <= h``, shape (0, nv) when there are none.
        h: (r,) their bounds.
        limit_names: class name of each hard limit.
        limit_slices: the rows of ``G`` each limit contributed.
        nv: dimension of the tangent space.
    """

    levels: list[Level]
    G: np.ndarray
    h: np.ndarray
    limit_names: tuple[str, ...]
    limit_slices: tuple[slice, ...]
    nv: int

    @classmethod
    def from_arrays(
        cls,
        levels: Sequence[tuple[np.ndarray, ...]],
        G: np.ndarray | None = None,
        h: np.ndarray | None = None,
        nv: int | None = None,
    ) -> Hierarchy:
        """A hierarchy from ``[(A_1, b_1), (A_2, b_2, C_2, d_2), ...]`` and ``G, h``.

        Each level is ``(A, b)`` or ``(A, b, C, d)``; ``A`` may be ``None`` for a
        level of inequality rows only. ``nv`` is inferred when omitted.
        """
        if nv is None:
            shapes = [np.shape(m)[1] for lv in levels for m in lv[::2] if m is not None]
            if G is not None:
                shapes.append(np.shape(G)[1])
            if not shapes:
                raise InvalidInput("cannot infer nv from an empty hierarchy: pass nv")
            nv = int(shapes[0])
        out = []
        for k, lv in enumerate(levels):
            if len(lv) not in (2, 4):
                raise InvalidInput(
                    f"level {k + 1}: expected (A, b) or (A, b, C, d), got {len(lv)} arrays"
                )
            a, b = check_rows(lv[0], lv[1], nv, f"level {k + 1} (A, b)")
            c_in, d_in = (lv[2], lv[3]) if len(lv) == 4 else (None, None)
            c, d = check_rows(c_in, d_in, nv, f"level {k + 1} (C, d)")
            out.append(Level(a, b, c, d, ("array",)))
        g, hh = check_rows(G, h, nv, "hard rows (G, h)")
        names = ("array",) if g.shape[0] else ()
        slices = (slice(0, g.shape[0]),) if g.shape[0] else ()
        return cls(out, g, hh, names, slices, nv)


@dataclass
class HierarchySolution:
    """What :func:`solve_hierarchy` returns.

    Attributes:
        dq: (nv,) the tangent step [rad].
        level_residuals: per level ``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)``.
        active_limits: names of hard limits with a row active (see ``ACTIVE_TOL``).
        backend: ``"cascade"``, ``"hdaqp"`` or ``"closed-form"``.
        solver: the solver name as asked.
        solve_time: wall time of the solve [s].
    """

    dq: np.ndarray
    level_residuals: tuple[float, ...]
    active_limits: tuple[str, ...]
    backend: str
    solver: str
    solve_time: float


@dataclass(frozen=True)
class IKResult:
    """What :func:`solve_ik_result` returns.

    Attributes:
        v: (nv,) tangent velocity [rad/s], ``dq / dt``.
        dq: (nv,) tangent step [rad].
        level_residuals: per level ``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)``.
        active_limits: names of hard limits with at least one row active.
        backend: ``"cascade"``, ``"hdaqp"`` or ``"closed-form"``.
        solver: the solver name as asked.
        solve_time: wall time of build and solve [s].
        fallback: which safe answer was used instead of a solve, if any.
    """

    v: np.ndarray
    dq: np.ndarray
    level_residuals: tuple[float, ...]
    active_limits: tuple[str, ...]
    backend: str
    solver: str
    solve_time: float
    fallback: str | None = field(default=None)


def build_hierarchy(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    limits: Sequence[Any] | None = None,
) -> Hierarchy:
    """Evaluate every task and limit once and stack them into a :class:`Hierarchy`.

    Args:
        configuration: the robot configuration (``configuration.update`` already done).
        levels: levels, highest priority first; each a non-empty sequence of
            equality tasks and inequality tasks.
        dt: integration time step [s].
        limits: hard limits; default ``[mink.ConfigurationLimit(model)]``, ``[]`` for none.

    Raises:
        InvalidInput: an empty hierarchy or level, an entry that is neither kind of
            task, a Jacobian that does not match ``nv``, non-finite values, ``dt <= 0``.
    """
    dt = check_dt(dt)
    nv = configuration.model.nv
    if isinstance(levels, (str, bytes)) or not isinstance(levels, Sequence) or not levels:
        raise InvalidInput(
            f"levels must be a non-empty sequence of levels (each a list of tasks), got {levels!r}"
        )
    empty = np.zeros((0, nv)), np.zeros(0)
    out: list[Level] = []
    for k, level in enumerate(levels):
        if not isinstance(level, Sequence) or isinstance(level, (str, bytes)) or not level:
            raise InvalidInput(
                f"level {k + 1} must be a non-empty sequence of tasks, got {level!r}"
                " (wrap a single task in a list: [[task]])"
            )
        eqs, ineqs = [], []
        for i, entry in enumerate(level):
            where = f"level {k + 1}, entry {i + 1} ({entry_name(entry)})"
            if hasattr(entry, "compute_qp_inequalities"):
                ineqs.append(inequality_rows(entry, configuration, dt, where))
            elif hasattr(entry, "compute_error") and hasattr(entry, "compute_jacobian"):
                eqs.append(equality_rows(entry, configuration, dt, where))
            else:
                raise InvalidInput(
                    f"{where}: {entry!r} is neither a task (compute_error, compute_jacobian) "
                    "nor an inequality task (compute_qp_inequalities)"
                )
        a, b = stack(eqs) if eqs else empty
        c, d = stack(ineqs) if ineqs else empty
        out.append(Level(a, b, c, d, tuple(entry_name(e) for e in level)))
    if limits is None:
        limits = default_limits(configuration.model)
    g_list, names, slices, start = [], [], [], 0
    for i, limit in enumerate(limits):
        where = f"limit {i + 1} ({entry_name(limit)})"
        if not hasattr(limit, "compute_qp_inequalities"):
            raise InvalidInput(f"{where}: {limit!r} has no compute_qp_inequalities")
        g, h = inequality_rows(limit, configuration, dt, where)
        if g.shape[0]:
            g_list.append((g, h))
            names.append(entry_name(limit))
            slices.append(slice(start, start + g.shape[0]))
            start += g.shape[0]
    g, h = stack(g_list) if g_list else empty
    return Hierarchy(out, g, h, tuple(names), tuple(slices), nv)


def level_residuals(hierarchy: Hierarchy, dq: np.ndarray) -> tuple[float, ...]:
    """Per level ``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)``."""
    out = []
    for lv in hierarchy.levels:
        r = lv.A @ dq - lv.b
        s = np.maximum(lv.C @ dq - lv.d, 0.0)
        out.append(float(np.sqrt(r @ r + s @ s)))
    return tuple(out)


def active_limits(hierarchy: Hierarchy, dq: np.ndarray) -> tuple[str, ...]:
    """Names of the hard limits with a row within ``ACTIVE_TOL`` of its bound."""
    if not hierarchy.limit_names:
        return ()
    h = hierarchy.h
    active = hierarchy.G @ dq >= h - ACTIVE_TOL * np.maximum(1.0, np.abs(h))
    return tuple(
        name
        for name, rows in zip(hierarchy.limit_names, hierarchy.limit_slices, strict=True)
        if active[rows].any()
    )


def solve_hierarchy(
    hierarchy: Hierarchy, solver: str = "hdaqp", **options: Any
) -> HierarchySolution:
    """Solve a hierarchy with the backend ``solver`` names (see :mod:`diffik.backends`).

    Args:
        hierarchy: the problem.
        solver: ``"hdaqp"``, ``"closed-form"`` or any installed qpsolvers name.
        options: backend options (``damping``) and solver settings, passed through.

    Raises:
        UnknownSolver: ``solver`` is not available here.
        LimitsNotSupported: the closed form was given inequality rows.
        SolverFailure: the solver failed on a level.
    """
    from .backends import get_backend

    backend, run = get_backend(solver)
    if not hierarchy.levels:
        raise InvalidInput("the hierarchy has no levels: expected at least one")
    start = time.perf_counter()
    dq = run(hierarchy, solver, **options)
    elapsed = time.perf_counter() - start
    if not np.all(np.isfinite(dq)):
        raise SolverFailure(solver, None, f"non-finite step {dq!r}", hierarchy)
    return HierarchySolution(
        dq,
        level_residuals(hierarchy, dq),
        active_limits(hierarchy, dq),
        backend,
        solver,
        elapsed,
    )


def solve_ik_result(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    solver: str = "hdaqp",
    limits: Sequence[Any] | None = None,
    **options: Any,
) -> IKResult:
    """Build and solve the hierarchy; return the velocity and a report.

    Args:
        configuration: the robot configuration.
        levels: levels of tasks, highest priority first.
        dt: integration time step [s].
        solver: backend name (see :func:`diffik.backends.available_solvers`).
        limits: hard limits; default ``[mink.ConfigurationLimit(model)]``.
        options: backend options and solver settings.
    """
    start = time.perf_counter()
    hierarchy = build_hierarchy(configuration, levels, dt, limits)
    sol = solve_hierarchy(hierarchy, solver, **options)
    elapsed = time.perf_counter() - start
    dt = float(dt)
    return IKResult(
        sol.dq / dt,
        sol.dq,
        sol.level_residuals,
        sol.active_limits,
        sol.backend,
        sol.solver,
        elapsed,
    )


def solve_ik(
    configuration: mink.Configuration,
    levels: Sequence[Sequence[Any]],
    dt: float,
    solver: str = "hdaqp",
    limits: Sequence[Any] | None = None,
    **options: Any,
) -> np.ndarray:
    """Like ``mink.solve_ik`` with strict priority levels: the velocity ``v = dq / dt``.

    Returns:
        (nv,) tangent velocity [rad/s]; integrate it with
        ``configuration.integrate_inplace(v, dt)``.
    """
    return solve_ik_result(configuration, levels, dt, solver, limits, **options).v
