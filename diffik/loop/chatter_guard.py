r"""Chatter guard: damping of the levels for a loop whose command chatters near a singularity.

Near a singular pose of level 1 (the stretched arm of an unreachable target, or an
arm whose remaining joints are aligned while another sits at its limit) a strict
hierarchy is a Gauss-Newton step: level 1 takes the whole velocity box for a gain of
second order, crosses the singular pose and comes back the next step. The loop then
locks into a +/- maximum-velocity oscillation (seen with mink on a 7-DOF arm, and here
on planar3 for the target (20, 0) and on arm7 out of reach) while the tip stands still.
A per-step rule cannot tell this from the legitimate first step off the singular start
``q = 0`` (both are a near-singular ``J`` with a large request), so the guard watches
the loop instead, as Levenberg-Marquardt watches its iterations:

- **chatter**: the command reverses, ``dq_k . dq_{k-1} < -|dq_k| |dq_{k-1}| / 2``, twice
  in a row, while the previous command was carried out (``|q_k - q_{k-1}|_inf <= 2
  |dq_{k-1}|_inf``; a caller that jumps between unrelated states is never "chattering");
- then the levels are damped with weight ``mu`` (relative to ``|A_1|_F^2``), starting at
  :data:`MU_START` and multiplied by :data:`GROWTH` at each further reversal, up to
  :data:`MU_MAX`;
- after :data:`QUIET` steps without a reversal, with level 1 met (residual at most
  :data:`MET` of its request) and no singular value of ``A_1`` near zero, ``mu`` is reset
  to 0: away from trouble the loop is the exact strict hierarchy. At an unreachable
  target (level 1 not met) or a target on the workspace boundary (``A_1`` nearly
  singular there) the damping stays, so the chatter does not come back.

**Damping that keeps the priorities** (:func:`damp_levels`). The hierarchy is solved
with Chiaverini's damping under the hard limits (the cascade with DAQP, damping
``lambda^2 = mu |A_1|_F^2`` at every level: each level's step is the damped least-squares
step in the freedom the higher levels leave, which are locked at what they achieved),
and each level's request is replaced by what that damped step ``dq_mu`` achieves,

.. math::  b_k \leftarrow A_k\, dq_\mu, \qquad d_k \leftarrow d_k + \max(C_k\, dq_\mu - d_k, 0).

Every level is then exactly attainable, so the asked backend meets all of them (its
answer is ``dq_mu``, checked as any other), and a level's strict priority over the lower
ones is kept: damping only shortens each level's own step. Damping level 1 alone is not
enough: near the stretched arm the lower levels' null-space motion flips sign with the
bend and chatters in turn (planar3, targets (0, -13) and (-13, 2)). The residuals the
loop reports are those of the original requests.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..exceptions import InfeasibleLimits, LimitsNotSupported, SolverFailure
from ..hqp.problem import Hierarchy, Level
from ..solve.registry import get_backend

#: Damping weight ``mu`` (relative to ``|A_1|_F^2``) when chatter is first detected.
MU_START = 1e-2
#: Largest damping weight.
MU_MAX = 1.0
#: Factor on ``mu`` at each further reversal.
GROWTH = 4.0
#: Consecutive reversals that mean chatter.
REVERSALS = 2
#: Cosine between consecutive steps below which the command reversed.
REVERSAL_COS = -0.5
#: Steps smaller than this [rad] (inf-norm) never count as reversing.
STEP_FLOOR = 1e-9
#: Level 1 counts as met when its residual is at most this fraction of its request.
MET = 0.5
#: Steps without a reversal before the damping may be lifted.
QUIET = 100
#: Singular values of ``A_1`` (relative to the largest) in (RANK_CUT, NEAR_SINGULAR) mean
#: "near a singularity": the damping stays.
NEAR_SINGULAR = 1e-2
RANK_CUT = 1e-10


def damp_levels(hierarchy: Hierarchy, mu: float) -> Hierarchy:
    """``hierarchy`` with every level's request replaced by a damped solve's (module notes).

    Args:
        hierarchy: the problem.
        mu: damping weight ``>= 0``, relative to ``|A_1|_F^2``; 0 returns ``hierarchy``.

    Returns:
        The damped problem (the same rows and limits, new right-hand sides), or
        ``hierarchy`` when level 1 has no equality rows or the damped solve fails.
    """
    if mu <= 0.0 or not hierarchy.levels or not hierarchy.levels[0].A.shape[0]:
        return hierarchy
    a1 = hierarchy.levels[0].A
    lam = math.sqrt(mu * float(np.vdot(a1, a1)))
    try:
        dq = get_backend("daqp")[1](hierarchy, "daqp", damping=lam)
    except (SolverFailure, InfeasibleLimits, LimitsNotSupported):
        return hierarchy
    if not np.all(np.isfinite(dq)):
        return hierarchy
    levels = [
        Level(
            lv.A,
            lv.A @ dq,
            lv.C,
            lv.d + np.maximum(lv.C @ dq - lv.d, 0.0) if lv.C.shape[0] else lv.d,
            lv.names,
        )
        for lv in hierarchy.levels
    ]
    # The same hard rows, buffers and backend workspace: only the levels change.
    return dataclasses.replace(hierarchy, levels=levels)


class ChatterGuard:
    """Detects a chattering command and damps the levels until the trouble is over.

    Use ``hierarchy = guard.prepare(hierarchy)`` before each solve and
    ``guard.observe(q, dq, original)`` after it.

    Attributes:
        mu: the current damping weight (0: off).
        reversals: consecutive reversals seen.
        quiet: steps since the last reversal while ``mu > 0``.
        engaged_steps: steps solved with ``mu > 0`` so far.
    """

    def __init__(self) -> None:
        self.mu = 0.0
        self.reversals = 0
        self.quiet = 0
        self.engaged_steps = 0
        self._q: np.ndarray | None = None
        self._dq: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the history (a new run)."""
        self.__init__()  # type: ignore[misc]

    def prepare(self, hierarchy: Hierarchy) -> Hierarchy:
        """The problem to solve this step: ``hierarchy``, damped while ``mu > 0``."""
        if self.mu <= 0.0:
            return hierarchy
        self.engaged_steps += 1
        return damp_levels(hierarchy, self.mu)

    def observe(self, q: np.ndarray, dq: np.ndarray, hierarchy: Hierarchy) -> None:
        """Record the step ``dq`` (nv,) [rad] taken at ``q`` for the undamped ``hierarchy``."""
        prev_q, prev_dq = self._q, self._dq
        self._q, self._dq = q.copy(), dq.copy()
        reversed_ = False
        if prev_q is not None and prev_dq is not None and prev_q.shape == q.shape:
            dot = float(dq @ prev_dq)
            if dot < 0.0:  # the common case (dot >= 0) needs nothing more
                step, last = float(np.abs(dq).max()), float(np.abs(prev_dq).max())
                carried_out = float(np.abs(q - prev_q).max()) <= 2.0 * last + 1e-12
                norms = float(np.linalg.norm(dq) * np.linalg.norm(prev_dq))
                reversed_ = (
                    carried_out and min(step, last) > STEP_FLOOR and dot < REVERSAL_COS * norms
                )
        if reversed_:
            self.reversals += 1
            self.quiet = 0
            if self.reversals >= REVERSALS:
                self.mu = min(MU_MAX, max(MU_START, GROWTH * self.mu))
            return
        self.reversals = 0
        if self.mu > 0.0:
            self.quiet += 1
            if self.quiet >= QUIET and _settled(hierarchy, dq):
                self.mu, self.quiet = 0.0, 0


def _settled(hierarchy: Hierarchy, dq: np.ndarray) -> bool:
    """Level 1 met (residual at most :data:`MET` of its request) away from a singularity
    (no singular value of ``A_1`` within (:data:`RANK_CUT`, :data:`NEAR_SINGULAR`) of the
    largest): the damping can be lifted without the chatter coming back."""
    if not hierarchy.levels:
        return True
    lv = hierarchy.levels[0]
    violated = np.maximum(-lv.d, 0.0)
    request = float(np.sqrt(lv.b @ lv.b + violated @ violated))
    r = lv.A @ dq - lv.b
    s = np.maximum(lv.C @ dq - lv.d, 0.0)
    if float(np.sqrt(r @ r + s @ s)) > MET * request:
        return False
    if not lv.A.shape[0]:
        return True
    sv = np.linalg.svd(lv.A, compute_uv=False)
    ratio = sv / sv[0] if sv[0] > 0.0 else sv
    return not bool(np.any((ratio > RANK_CUT) & (ratio < NEAR_SINGULAR)))
