r"""The kinds of level entry, stated once: what an object must have to sit in a level.

A level of :func:`diffik.build_hierarchy`, :func:`diffik.solve_ik` or
:class:`diffik.IKSolver` holds entries of three kinds. Each kind is a
:class:`typing.Protocol` (runtime checkable) and gives the level rows by one formula,
with ``dq = v dt`` the tangent step (nv,) [rad]:

- :class:`EqualityTask` (every ``mink.Task``; :class:`diffik.VelocityTask`): error
  ``e`` (k,), Jacobian ``J`` (k, nv), gain ``a`` (scalar) and row weights ``c``
  (a scalar or (k,)) give the least-squares rows

  .. math::  \mathrm{diag}(c) J \, dq \approx c \odot (f - a e),

  ``f`` the feed-forward of a :class:`FeedForward` task (``compute_feedforward(
  configuration, dt)``, (k,)), else 0. Rows of cost 0 are dropped. These are the rows
  of mink's own objective (``mink.Task.compute_qp_residual``: weighted Jacobian
  ``diag(c) J``, weighted error ``-c a e``); mink's ``lm_damping`` is not used, since
  priorities replace weights.
- :class:`InequalityTask` (every ``mink.Limit``; :class:`diffik.HalfPlaneTask`):
  ``compute_qp_inequalities(configuration, dt) -> mink.Constraint(G, h)`` gives the
  soft rows

  .. math::  s \, G \, dq \le s \, h,

  ``s`` the entry's optional scalar ``cost`` (default 1); rows with ``h = +inf`` are
  dropped. As a hard limit (``limits=``) the same rows, unscaled, bind every level.
- :class:`ObjectiveTask` (mink's objective-only tasks, e.g.
  ``mink.KineticEnergyRegularizationTask``): ``compute_qp_objective(configuration) ->
  mink.Objective(H, c)``, the quadratic ``1/2 dq^T H dq + c^T dq`` with ``H`` (nv, nv)
  symmetric positive semi-definite and ``c`` (nv,). With ``H = L L^T`` it is, up to a
  constant, the least-squares level

  .. math::  \tfrac12 |L^T dq + L^{-1} c|^2,

  so its rows are ``A = L^T``, ``b = -L^{-1} c`` (:func:`diffik.hqp.rows.objective_rows`:
  Cholesky, or an eigen-factorization when ``H`` is only semi-definite). mink's tasks
  contribute ``1/2 |A dq - b|^2`` with the rows above to the same sum, so an objective
  entry mixed with equality tasks in one level weighs exactly as it does in
  ``mink.solve_ik``. It is allowed in **any** level, but a positive-definite ``H``
  (a kinetic-energy term: ``H = cost M / dt^2``) has rank nv and leaves no freedom to
  the levels below it, like a full-rank posture: put it last.

An entry is classified in that order: inequality first, then equality, then objective
(every ``mink.Task`` also has ``compute_qp_objective``; it is an equality task).

``isinstance`` on a runtime-checkable Protocol costs ~10 us; :func:`entry_kind` asks
the same questions with ``hasattr`` on the Protocols' member names (~0.1 us), and the
per-step paths use it (``tests/tasks/test_task_kinds.py`` checks the two agree).
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

import mink
import numpy as np

__all__ = [
    "EqualityTask",
    "FeedForward",
    "InequalityTask",
    "Kind",
    "ObjectiveTask",
    "entry_kind",
    "has_feedforward",
    "refusal",
]


@runtime_checkable
class EqualityTask(Protocol):
    """Rows ``diag(c) J dq = c (f - a e)``: error (k,), Jacobian (k, nv), gain, cost."""

    gain: float
    cost: Any  # a scalar or (k,) row weights, non-negative

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """``e(q)`` (k,)."""
        ...

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``J(q) = de/dq`` (k, nv)."""
        ...


@runtime_checkable
class FeedForward(Protocol):
    """An equality task's feed-forward ``f`` (k,) in ``J dq = f - a e`` [task units]."""

    def compute_feedforward(self, configuration: mink.Configuration, dt: float) -> np.ndarray:
        """``f`` (k,), e.g. ``dt * xdot_ref``."""
        ...


@runtime_checkable
class InequalityTask(Protocol):
    """Rows ``G dq <= h`` (``mink.Constraint``; ``G = h = None`` for none)."""

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        """``(G (m, nv), h (m,))``."""
        ...


@runtime_checkable
class ObjectiveTask(Protocol):
    """The quadratic ``1/2 dq^T H dq + c^T dq``: ``mink.Objective(H (nv, nv), c (nv,))``."""

    def compute_qp_objective(self, configuration: mink.Configuration) -> mink.Objective:
        """``(H, c)``, ``H`` symmetric positive semi-definite."""
        ...


Kind = Literal["equality", "inequality", "objective"]


def _members(protocol: type) -> tuple[str, ...]:
    """The names a Protocol asks for: its annotated attributes and its methods."""
    names = [n for n in vars(protocol).get("__annotations__", {})]
    names += [n for n, v in vars(protocol).items() if callable(v) and not n.startswith("_")]
    return tuple(names)


_EQUALITY = _members(EqualityTask)
_FEEDFORWARD = _members(FeedForward)
_INEQUALITY = _members(InequalityTask)
_OBJECTIVE = _members(ObjectiveTask)


def entry_kind(entry: Any) -> Kind | None:
    """The kind of a level entry (inequality, equality, objective, in that order), or None.

    The same answer as ``isinstance`` on the Protocols, at the cost of a few ``hasattr``.
    """
    if all(hasattr(entry, n) for n in _INEQUALITY):
        return "inequality"
    if all(hasattr(entry, n) for n in _EQUALITY):
        return "equality"
    if all(hasattr(entry, n) for n in _OBJECTIVE):
        return "objective"
    return None


def has_feedforward(task: Any) -> bool:
    """Whether an equality task has a feed-forward (:class:`FeedForward`)."""
    return all(hasattr(task, n) for n in _FEEDFORWARD)


def refusal(entry: Any) -> str:
    """Why ``entry`` is no level entry: what it lacks of each kind (for the message)."""
    missing = [n for n in _EQUALITY if not hasattr(entry, n)]
    if len(missing) < len(_EQUALITY) and not any(n.startswith("compute") for n in missing):
        return (
            f"{entry!r} has compute_error and compute_jacobian but no "
            f"{' or '.join(missing)}: an equality task needs a gain (scalar in [0, 1]) "
            "and a cost (scalar or one weight per error row)"
        )
    return (
        f"{entry!r} is neither a task (compute_error, compute_jacobian, gain, cost), an "
        "inequality task (compute_qp_inequalities) nor an objective-only task "
        "(compute_qp_objective)"
    )
