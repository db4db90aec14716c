r"""What the position-level solver does when the seed's iteration stalls.

Three robust pieces, on the analytic planar kinematics:

1. :func:`levenberg_marquardt`: the tip alone to a goal,
   ``dq = J^T (J J^T + mu |dx|^2 I)^{-1} dx`` (``dx`` clamped to ``max_move``), a step
   kept only if it lowers ``|goal - p(q)|``, ``mu`` divided by 4 on success and
   multiplied by 4 on failure (Levenberg-Marquardt with error-dependent damping,
   Sugihara 2011). It converges to a reachable goal, also to a singular one on
   the workspace boundary (the closest point of an unreachable target), and stops
   at a pose where the tip cannot approach the goal, ``|J^T dx|`` below
   ``1e-9 |J| |dx|``. It is also the corrector of the manifold tracer.
2. :func:`escape_saddle`: from a pose where the tip cannot approach the goal to
   first order (a saddle or a maximum of the distance), Levenberg-Marquardt from
   small perturbations.
3. :func:`projected_descent`: with the tip on the target, descend the secondary
   objective along the self-motion manifold: the secondary step ``d`` (the seed's
   ``beta P M e``, or the masked level-2 step), scaled by ``g``, then corrected
   back to the manifold; kept only if the objective fell (then ``g`` doubles up
   to 1), else ``g`` halves. Converged when the full step ``|d|`` is below
   ``step_tol``: the seed's stopping rule, now met at a stationary point.

Every iteration appends the tip error to the caller's target [m] to ``trace``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .planar import fk_jacobian

#: |J^T dx| below this fraction of sigma_max(J) |dx|: the tip cannot approach the goal.
STATIONARY = 1e-9


def is_stationary(jac: np.ndarray, dx: np.ndarray) -> bool:
    """Whether ``dx`` (2,) is orthogonal to the range of ``jac`` (2, n), to ``STATIONARY``.

    Relative to the Frobenius norm of ``jac`` (cheaper than sigma_max, within sqrt 2).
    """
    g = jac.T @ dx
    return bool(g @ g <= STATIONARY**2 * float((jac * jac).sum()) * float(dx @ dx))


def levenberg_marquardt(
    lengths: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    tol: float,
    max_iterations: int,
    max_move: float = np.inf,
    stall_iterations: int = 30,
    trace: list[float] | None = None,
    target: np.ndarray | None = None,
) -> tuple[np.ndarray, float, str]:
    """Move the tip to ``goal`` (2,) [m] from ``q`` (n,) [rad]; ``q`` is not modified.

    Returns:
        ``(q, error, outcome)``: the joints, ``|goal - p(q)|`` [m], and
        ``"converged"`` (error below ``tol``), ``"stationary"``, ``"no progress"``
        (``stall_iterations`` rejected or negligible steps) or ``"iteration cap"``
        (``max_iterations`` iterations, each appending to ``trace``).
    """
    trace = [] if trace is None else trace
    target = goal if target is None else target
    mu, since = 1.0, 0
    tip, jac = fk_jacobian(lengths, q)
    err = float(np.linalg.norm(goal - tip))
    for _ in range(max_iterations):
        trace.append(float(np.linalg.norm(target - tip)))
        dx = goal - tip
        if err < tol:
            return q, err, "converged"
        if is_stationary(jac, dx):
            return q, err, "stationary"
        if err > max_move:
            dx = dx * (max_move / err)
        gram = jac @ jac.T + (mu * (dx @ dx)) * np.eye(2)
        q_new = q + jac.T @ np.linalg.solve(gram, dx)
        tip_new, jac_new = fk_jacobian(lengths, q_new)
        err_new = float(np.linalg.norm(goal - tip_new))
        if err_new < err:
            since = 0 if err_new < err * (1.0 - 1e-12) else since + 1
            q, tip, jac, err, mu = q_new, tip_new, jac_new, err_new, max(mu / 4.0, 1e-12)
        else:
            mu, since = 4.0 * mu, since + 1
        if since >= stall_iterations:
            return q, err, "no progress"
    return q, err, "iteration cap"


def escape_saddle(
    lengths: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    tol: float,
    max_iterations: int,
    trace: list[float],
    target: np.ndarray | None = None,
    radius: float = 0.1,
) -> tuple[np.ndarray, str]:
    """Leave a stationary point of the distance to a goal: ``J^T dx = 0``, ``dx != 0``.

    First order sees no way down there (the seed's start ``q = 0`` with the goal
    on the x axis, ahead of the tip or behind the base); second order does. Try
    :func:`levenberg_marquardt` from ``q +- radius v`` for each right singular
    vector ``v`` of ``J`` [rad], null-space directions first; the first that
    converges wins. ``trace`` gets the tip error to ``target`` (default ``goal``).

    Returns:
        ``(q, outcome)``: ``"converged"``, ``"stationary"`` (no escape) or ``"iteration cap"``.
    """
    _, sv, vt = np.linalg.svd(fk_jacobian(lengths, q)[1])
    rank = int(np.sum(sv > 1e-12 * sv[0]))
    for direction in np.vstack([vt[rank:], vt[:rank]]):  # null-space directions first
        for sign in (1.0, -1.0):
            budget = max_iterations - len(trace)
            if budget <= 0:
                return q, "iteration cap"
            start = q + sign * radius * direction
            escaped, _, outcome = levenberg_marquardt(
                lengths, goal, start, tol, budget, trace=trace, target=target
            )
            if outcome == "converged":
                return escaped, outcome
    return q, "stationary"


def projected_descent(
    lengths: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    secondary_step: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    cost: Callable[[np.ndarray], float],
    tol: float,
    step_tol: float,
    secondary_tol: float | None,
    max_iterations: int,
    trace: list[float],
) -> tuple[np.ndarray, str]:
    """Descend ``cost`` along the self-motion manifold of ``goal``, from ``q`` on it.

    Args:
        lengths: link lengths (n,) [m].
        goal: the tip target (2,) [m].
        q: joints (n,) [rad] with the tip within ``tol`` of ``goal``.
        secondary_step: ``(q, jac) -> (d, P M e)``, the full secondary step (n,) [rad]
            and the projected secondary error (n,) [rad].
        cost: the secondary objective whose descent direction ``d`` is.
        tol: tip tolerance of the corrector [m].
        step_tol: converged when ``|d|`` is below this [rad] ...
        secondary_tol: ... and ``|P M e|`` below this [rad] (``None``: not checked).
        max_iterations: cap on the length of ``trace``.
        trace: tip errors [m], appended to.

    Returns:
        ``(q, outcome)``: ``"converged"``, ``"no progress"`` or ``"iteration cap"``.
    """
    # Correct well below tol, or the corrector's residual drowns the cost's decrease.
    inner = max(1e-3 * tol, 1e-15 * float(lengths.sum()))
    q = levenberg_marquardt(lengths, goal, q, inner, 20, trace=trace)[0]
    gain, current = 1.0, cost(q)
    step, projected = secondary_step(q, fk_jacobian(lengths, q)[1])
    while len(trace) < max_iterations:
        trace.append(float(np.linalg.norm(goal - fk_jacobian(lengths, q)[0])))
        if np.linalg.norm(step) < step_tol and (
            secondary_tol is None or np.linalg.norm(projected) < secondary_tol
        ):
            return q, "converged"
        budget = min(20, max_iterations - len(trace))
        trial, err, _ = levenberg_marquardt(
            lengths, goal, q + gain * step, inner, budget, trace=trace
        )
        value = cost(trial)
        trial_step, trial_projected = secondary_step(trial, fk_jacobian(lengths, trial)[1])
        # Near a stationary point the cost is flat to rounding: then the step must shrink.
        flat = abs(value - current) <= 1e-13 * max(1.0, abs(current))
        shrinks = np.linalg.norm(trial_step) < np.linalg.norm(step)
        if err < tol and ((value < current and not flat) or (flat and shrinks)):
            q, current, gain = trial, value, min(1.0, 2.0 * gain)
            step, projected = trial_step, trial_projected
        else:
            gain *= 0.5
            if gain < 1e-12:
                return q, "no progress"
    return q, "iteration cap"
