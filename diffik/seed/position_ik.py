r"""Position-level IK of a planar arm to convergence: the seed's ``i_kine_null``, done right.

Each iteration measures the tip error ``dx = t - p(q)`` [m] (before the step),
clamps it to ``|dx| <= max_move`` and takes the two-level step

.. math::

    dq = \alpha J^{\#} dx + \beta P (M e), \qquad e = q_{des} - q, \quad M = diag(mask),

with ``P = N (N^T N)^{-1} N^T``, ``N`` an orthonormal basis of ``null(J)`` (the
seed's secondary term, ``secondary="seed"``: the projected gradient of
``1/2 sum_i m_i e_i^2``), or the least-squares tracking of the masked joints
only, level 2 ``M dq = beta M e`` inside ``null(J)`` (``secondary="masked"``).
``J^#`` is ``numpy.linalg.pinv`` (the seed's arithmetic) or, with ``damping = l``,
``J^T (J J^T + l^2 I)^{-1}``.

It stops when ``|dx| < tip_tol`` and ``|dq| < step_tol`` (the seed's rule) and,
if asked, ``|P M e| < secondary_tol`` (the secondary task is stationary on the
self-motion manifold). Unlike the seed it always terminates: an iteration cap,
and stall detection: a tip that cannot approach the target (``J^T dx = 0``: a
closest point or a singular saddle), or ``stall_iterations`` iterations without
a new best tip error (above ``tip_tol``) or, below it, without a new best step
or secondary objective (the seed's step oscillates near singular poses and
when a long null-space move leaves the linear regime). After a stall it
recovers (:mod:`diffik.seed.recovery`) from the best point seen: an
unreachable target's closest reachable point by Levenberg-Marquardt (no
freedom is left there for the secondary task), or a reachable target by
Levenberg-Marquardt and then projected descent of the secondary objective
along the self-motion manifold. A failed solve returns the best point it saw.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import InvalidInput
from ..validate import check_flat_vector
from .iteration import IKProblem
from .planar import check_links, fk_jacobian, planar_reach
from .settings import SEED_SETTINGS, TIGHT_SETTINGS, PositionIKSettings

__all__ = [
    "SEED_SETTINGS",
    "TIGHT_SETTINGS",
    "PositionIKResult",
    "PositionIKSettings",
    "solve_position_ik",
]


@dataclass(frozen=True)
class PositionIKResult:
    """What :func:`solve_position_ik` found.

    Attributes:
        q: the joints (n,) [rad]: the last iterate if converged, else the best seen.
        tip: the tip at ``q`` (2,) [m].
        error: ``|target - tip|`` at ``q`` [m].
        converged: whether the stopping rule was met.
        iterations: number of steps taken (the length of ``error_trace``).
        error_trace: ``|dx|`` measured before each step (iterations,) [m].
        reason: ``"converged"``, ``"iteration cap"`` or ``"stalled: ..."``.
        secondary_error: ``|P M e|`` at ``q`` [rad].
        recovery_iteration: the iteration where the recovery began, if any.
    """

    q: np.ndarray
    tip: np.ndarray
    error: float
    converged: bool
    iterations: int
    error_trace: np.ndarray = field(repr=False)
    reason: str
    secondary_error: float
    recovery_iteration: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every field."""
        return {
            "q": self.q.tolist(),
            "tip": self.tip.tolist(),
            "error": self.error,
            "converged": self.converged,
            "iterations": self.iterations,
            "error_trace": self.error_trace.tolist(),
            "reason": self.reason,
            "secondary_error": self.secondary_error,
            "recovery_iteration": self.recovery_iteration,
        }


def solve_position_ik(
    links: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    q_des: Sequence[float] | np.ndarray | None = None,
    mask: Sequence[float] | np.ndarray | None = None,
    start: Sequence[float] | np.ndarray | None = None,
    settings: PositionIKSettings = SEED_SETTINGS,
    **overrides: Any,
) -> PositionIKResult:
    """Move the tip of a planar arm to ``target``, the masked joints toward ``q_des``.

    Args:
        links: link lengths (n,) [m].
        target: tip target (2,) [m].
        q_des: desired joints (n,) [rad]; default zeros.
        mask: weights (n,) of the joints that track ``q_des`` (0 or 1 as in the
            seed, >= 0); default ones.
        start: the initial joints (n,) [rad]; default zeros. Never modified.
        settings: gains and tolerances; the default reproduces the seed.
        **overrides: fields of :class:`PositionIKSettings` to replace.

    Returns:
        A :class:`PositionIKResult`.

    Raises:
        InvalidInput: a bad shape, a non-finite value, a negative mask or setting.
    """
    lengths = check_links(links)
    n = lengths.size
    goal = check_flat_vector(target, "target", 2)
    desired = np.zeros(n) if q_des is None else check_flat_vector(q_des, "q_des", n)
    weights = np.ones(n) if mask is None else check_flat_vector(mask, "mask", n)
    if np.any(weights < 0):
        raise InvalidInput(f"mask must be >= 0, got {weights.tolist()}")
    q = np.zeros(n) if start is None else check_flat_vector(start, "start", n)
    if overrides:
        names = {f.name for f in dataclasses.fields(PositionIKSettings)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise InvalidInput(f"unknown settings {unknown}: expected some of {sorted(names)}")
        settings = dataclasses.replace(settings, **overrides)

    r_min, r_max = planar_reach(lengths)
    distance = float(np.linalg.norm(goal))
    reachable = r_min <= distance <= r_max
    problem = IKProblem(lengths, goal, desired, weights, settings)
    q, outcome = problem.iterate(q)
    recovery_iteration: int | None = None
    if outcome in ("stationary", "no progress") and settings.recover:
        recovery_iteration = len(problem.trace)
        q, outcome = problem.recover(reachable)
    if outcome in ("converged", "iteration cap"):
        reason = outcome
    elif not reachable:
        reason = (
            f"stalled: target unreachable (|target| = {distance:.6g} m, the arm reaches "
            f"[{r_min:.6g}, {r_max:.6g}] m), "
            + ("closest point returned" if outcome == "closest" else "best point returned")
        )
    elif outcome == "stationary":
        reason = (
            "stalled: singular pose, the tip cannot move toward the target; best point returned"
        )
    else:
        reason = (
            f"stalled: no progress in {settings.stall_iterations} iterations; best point returned"
        )
    if outcome not in ("converged", "closest"):
        problem.offer(q)
        q = problem.best_q
    tip, jac = fk_jacobian(lengths, q)
    _, projected = problem.secondary_step(q, jac)
    return PositionIKResult(
        q=q.copy(),
        tip=tip,
        error=float(np.linalg.norm(goal - tip)),
        converged=outcome == "converged",
        iterations=len(problem.trace),
        error_trace=np.array(problem.trace),
        reason=reason,
        secondary_error=float(np.linalg.norm(projected)),
        recovery_iteration=recovery_iteration,
    )
