r"""The seed's iteration: its step, and its loop with a cap and stall detection.

The step (:func:`seed_step`) is the seed's arithmetic: ``numpy.linalg.pinv`` with
its cut-off (1e-15 relative), the null-space basis ``N`` of
``scipy.linalg.null_space`` (rank cut eps max(m, n) relative) and the projector
``N (N^T N)^{-1} N^T``. :class:`IKProblem` holds one solve: the data, the error
trace, the best point seen, the loop (:meth:`IKProblem.iterate`) and the
recovery after a stall (:meth:`IKProblem.recover`, :mod:`diffik.seed.recovery`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from ..hqp.projector import pinv
from .planar import closest_reachable, fk_jacobian, planar_reach
from .recovery import (
    escape_saddle,
    is_stationary,
    levenberg_marquardt,
    projected_descent,
)
from .settings import PositionIKSettings

__all__ = ["IKProblem", "seed_step"]

_EPS = float(np.finfo(float).eps)


def seed_step(
    jac: np.ndarray,
    dx: np.ndarray,
    err_q: np.ndarray,
    mask: np.ndarray,
    s: PositionIKSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tip step ``alpha J# dx`` (n,), the secondary step (n,) and ``P M e`` (n,) [rad].

    Args:
        jac: the tip Jacobian (2, n) [m/rad].
        dx: the clamped tip error (2,) [m].
        err_q: ``M (q_des - q)`` (n,) [rad].
        mask: the mask weights (n,).
        s: gains, damping and the secondary form.
    """
    u, sv, vt = np.linalg.svd(jac)
    top = float(sv[0])
    if s.damping > 0.0:
        inv = sv / (sv * sv + s.damping * s.damping)
    else:
        inv = np.array([1.0 / x if x > 1e-15 * top else 0.0 for x in sv.tolist()])
    j_pinv = (vt[: sv.size].T * inv) @ u.T
    basis = vt[int(np.count_nonzero(sv > top * _EPS * max(jac.shape))) :].T
    gram = basis.T @ basis
    if gram.shape == (1, 1):  # the common case, without LAPACK's overhead
        proj = (basis * (1.0 / gram[0, 0])) @ basis.T
    else:
        proj = basis @ np.linalg.inv(gram) @ basis.T
    projected = proj @ err_q
    primary = s.alpha * j_pinv @ dx
    if s.secondary == "seed":
        return primary, s.beta * projected, projected
    # Levenberg-Marquardt damping |r|: bounded where a masked target is unattainable
    # (M P loses rank at the closest attainable value), undamped as r -> 0.
    residual = s.beta * err_q - mask * primary
    damping = float(np.linalg.norm(residual))
    return primary, pinv(mask[:, None] * proj, damping=damping) @ residual, projected


@dataclass
class IKProblem:
    """One solve's data, the best point seen, and the seed's iteration on it."""

    lengths: np.ndarray
    target: np.ndarray
    desired: np.ndarray
    weights: np.ndarray
    s: PositionIKSettings
    trace: list[float] = field(default_factory=list)
    best_q: np.ndarray = field(default_factory=lambda: np.zeros(0))
    best_err: float = np.inf

    def cost(self, q: np.ndarray) -> float:
        """The secondary objective: ``1/2 sum m e^2`` (seed) or ``1/2 |M e|^2`` (masked)."""
        e = self.desired - q
        m = self.weights if self.s.secondary == "seed" else self.weights**2
        return float(0.5 * np.sum(m * e * e))

    def secondary_step(self, q: np.ndarray, jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        err_q = np.multiply(self.desired - q, self.weights)
        _, step, projected = seed_step(jac, np.zeros(2), err_q, self.weights, self.s)
        return step, projected

    def offer(self, q: np.ndarray) -> None:
        err = float(np.linalg.norm(self.target - fk_jacobian(self.lengths, q)[0]))
        if err < self.best_err:
            self.best_q, self.best_err = q.copy(), err

    def iterate(self, q: np.ndarray) -> tuple[np.ndarray, str]:
        """The seed's loop, with a cap and stall detection; returns the last iterate."""
        s = self.s
        best, since = (np.inf, np.inf, np.inf), 0
        while len(self.trace) < s.max_iterations:
            tip, jac = fk_jacobian(self.lengths, q)
            dx = self.target - tip
            err = math.sqrt(float(dx @ dx))
            self.trace.append(err)
            if err < self.best_err:
                self.best_q, self.best_err = q.copy(), err
            if err > s.max_move:
                dx /= err / s.max_move
            err_q = np.multiply(self.desired - q, self.weights)
            primary, secondary, projected = seed_step(jac, dx, err_q, self.weights, s)
            dq = primary + secondary
            q = q + dq
            step = math.sqrt(float(dq @ dq))
            if (
                err < s.tip_tol
                and step < s.step_tol
                and (s.secondary_tol is None or math.sqrt(projected @ projected) < s.secondary_tol)
            ):
                return q, "converged"
            if err >= s.tip_tol and is_stationary(jac, dx):
                return q, "stationary"
            record = (err, np.inf, np.inf) if err >= s.tip_tol else (0.0, step, self.cost(q))
            if any(new < old * (1.0 - 1e-12) for new, old in zip(record, best, strict=True)):
                best, since = tuple(map(min, record, best)), 0  # type: ignore[assignment]
            else:
                since += 1
                if since >= s.stall_iterations:
                    return q, "no progress"
        return q, "iteration cap"

    def recover(self, reachable: bool) -> tuple[np.ndarray, str]:
        """From the best point seen: the closest point, or the target and the secondary.

        The best point's masked joints are first taken modulo 2 pi nearest to
        ``q_des`` (the same pose): the seed's unbounded steps near singular poses
        can leave them many turns away.
        """
        s, lengths, trace = self.s, self.lengths, self.trace
        masked = self.weights > 0
        turns = np.round((self.best_q - self.desired) / (2 * np.pi))
        self.best_q = np.where(masked, self.best_q - 2 * np.pi * turns, self.best_q)
        r_max = planar_reach(lengths)[1]
        budget = s.max_iterations - len(trace)
        lm = partial(
            levenberg_marquardt,
            max_move=s.max_move,
            stall_iterations=s.stall_iterations,
            trace=trace,
        )
        if not reachable:
            goal, tol = closest_reachable(lengths, self.target), min(s.tip_tol, 1e-9 * r_max)
            q, _, outcome = lm(lengths, goal, self.best_q, tol, budget, target=self.target)
            if outcome == "stationary":  # e.g. stretched away from the target
                q, outcome = escape_saddle(
                    lengths, goal, q, tol, s.max_iterations, trace, self.target
                )
            return q, "closest" if outcome == "converged" else outcome
        tol = min(s.tip_tol, 1e-10 * r_max)
        q, _, outcome = lm(lengths, self.target, self.best_q, tol, budget)
        if outcome == "stationary":
            q, outcome = escape_saddle(lengths, self.target, q, tol, s.max_iterations, trace)
        if outcome != "converged":
            return q, outcome
        return projected_descent(
            lengths, self.target, q, self.secondary_step, self.cost, tol, s.step_tol,
            s.secondary_tol, s.max_iterations, trace,
        )  # fmt: skip
