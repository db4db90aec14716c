r"""A stateful solver for a control loop: the levels and limits checked once, rows in place.

:func:`diffik.solve_ik_result` validates every level, task, limit and array at every call
and allocates every row block anew; in a 1 kHz loop that is most of the step (the solve
itself is a few microseconds). :class:`IKSolver` does that work once: it keeps a
:class:`~diffik.hqp.build.HierarchyBuilder` (the one builder, also behind
:func:`diffik.build_hierarchy`: the levels and limits checked at construction, the row
buffers laid out at the first step and written in place after), and its hierarchy's
backend workspace (the DAQP layout and model reused from step to step).

The step is then solved by the one solve path of :mod:`diffik.solve.api`
(:func:`~diffik.solve.api.solve_built`: the backend, the step check, the fallback
chain, the report), the same as :func:`diffik.solve_ik_result`'s, so both give the same
answer. :class:`diffik.Controller` solves through :meth:`IKSolver.solve` too (its chatter
guard hands a damped copy through ``prepare``).

The arrays of :meth:`IKSolver.build`'s hierarchy are the solver's buffers: they are
overwritten by the next step (copy them to keep them). One solver per thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput
from ..hqp.build import HierarchyBuilder
from ..hqp.problem import Hierarchy
from ..hqp.results import IKResult
from ..validate import check_dt
from .api import run_solve, solve_built
from .fallback import Fallback, backup_solvers, resolve
from .registry import check_options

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
            :func:`diffik.solve_ik`, ``[]`` for none. As in mink, their values are read
            at every step: a ConfigurationLimit's bounds or gain, or a VelocityLimit's
            velocities, changed between steps take effect at the next (the box is laid
            out anew).
        fallback: ``None`` (default): the policy; ``True`` or solver names: take the
            safe answer of :mod:`diffik.solve.fallback` when the solver fails; ``False``: raise.
        options: backend options and solver settings, as for :func:`diffik.solve_ik`.

    Raises:
        InvalidInput: bad levels, an entry that is no task, a limit without
            ``compute_qp_inequalities``, a bad ``dt``, an option the solver does not take
            (:func:`diffik.solve.registry.check_options`).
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
        #: The builder: levels and limits checked, the row buffers and box bounds it keeps.
        self.builder = HierarchyBuilder(model, levels, limits, keep=True)
        self.levels = self.builder.levels
        self.limits = self.builder.limits
        # UnknownSolver and options it does not take now, not at the first step (or the
        # first step whose limits make the backend call its QP solver).
        check_options(resolve(solver, fallback)[0], options)
        self.solver = solver
        if fallback is not None:
            backup_solvers(fallback)  # a bad fallback argument fails now, not at the first step
        self.fallback = fallback
        self.options = options

    @property
    def hierarchy(self) -> Hierarchy | None:
        """The hierarchy of the last step (the solver's buffers), ``None`` before the first."""
        return self.builder.hierarchy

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
        return self.builder.build(configuration, self._dt(dt))

    def _dt(self, dt: float | None) -> float:
        if dt is None:
            if self.dt is None:
                raise InvalidInput("dt must be given (to the call or to IKSolver) [s], got None")
            return self.dt
        return dt if type(dt) is float and 0.0 < dt < math.inf else check_dt(dt)

    def solve(
        self,
        configuration: mink.Configuration,
        dt: float | None = None,
        prepare: Callable[[Hierarchy], Hierarchy] | None = None,
    ) -> IKResult:
        """Build and solve this step; the same result as :func:`diffik.solve_ik_result`.

        Args:
            configuration: the robot configuration (``configuration.update`` done).
            dt: time step [s]; default the solver's.
            prepare: maps the built hierarchy to the one actually solved, with the same
                limits (the controller's chatter guard, :mod:`diffik.loop.chatter_guard`,
                hands a damped copy); the report is on the built one.

        Returns:
            The velocity ``v`` (nv,) [rad/s] and the report.

        Raises:
            InvalidInput, UnknownSolver, LimitsNotSupported, SolverFailure,
            InfeasibleLimits: as :func:`diffik.solve_ik_result`.
        """
        start = time.perf_counter()
        dt = self._dt(dt)
        hierarchy = self.builder.build(configuration, dt)
        solve_on = None if prepare is None else prepare(hierarchy)
        return solve_built(
            hierarchy, dt, self.solver, self.options, self.fallback, solve_on, start=start
        )

    def solve_v(self, configuration: mink.Configuration, dt: float | None = None) -> np.ndarray:
        """The velocity only, ``v = dq / dt`` (nv,) [rad/s], like :func:`diffik.solve_ik`.

        The same solve as :meth:`solve` without the report (residuals, active limits).
        """
        dt = self._dt(dt)
        hierarchy = self.builder.build(configuration, dt)
        return run_solve(hierarchy, self.solver, self.options, self.fallback).dq / dt

    def __repr__(self) -> str:
        shape = [len(level) for level in self.levels]
        return f"IKSolver(solver={self.solver!r}, levels={shape}, limits={len(self.limits)})"
