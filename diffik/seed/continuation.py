r"""Continuation along the self-motion manifold of a 3-link planar arm.

From a point on the manifold of a tip target ``t``, a predictor step of arc
length ``h`` [rad] along the unit null-space direction of ``J`` (the cross product
of J's two rows, its orientation kept by ``t_k . t_{k-1} > 0``), then a
Levenberg-Marquardt corrector back to ``|t - p(q)| < tol``; a failed correction
halves ``h``. The walk stops when it comes back within one step of its start on
the torus (angles modulo 2 pi): an ordered, connected, closed curve whose
``winding`` says how many turns each joint made.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..exceptions import InvalidInput
from ..validate import check_flat_vector
from .manifold import ManifoldResult, _checked, _summary
from .planar import fk_jacobian, torus_distance, wrap_angle
from .position_ik import solve_position_ik
from .recovery import levenberg_marquardt

__all__ = ["trace_manifold"]


def _tangent(jac: np.ndarray) -> np.ndarray | None:
    """The unit null vector (3,) of a (2, 3) Jacobian, ``None`` where it is singular."""
    t = np.cross(jac[0], jac[1])
    norm = float(np.linalg.norm(t))
    if norm <= 1e-9 * float(np.linalg.norm(jac[0]) * np.linalg.norm(jac[1])):
        return None
    return t / norm


def trace_manifold(
    links: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    start: Sequence[float] | np.ndarray | None = None,
    step: float = 0.02,
    points: int | None = None,
    tol: float = 1e-12,
    max_points: int = 20000,
) -> ManifoldResult:
    """Walk the self-motion manifold of ``target`` by continuation.

    Args:
        links: link lengths (3,) [m]: the manifold of a 2-D tip target is 1-D.
        target: tip target (2,) [m], reachable.
        start: a pose (3,) [rad] near the manifold, corrected onto it; default the
            seed's experiment 1 result.
        step: predictor arc length ``h`` [rad].
        points: if given, the curve is resampled to this many points equally
            spaced in arc length, each corrected onto the manifold.
        tol: tip tolerance of the corrector [m].
        max_points: stop, open, after this many points.

    Returns:
        A :class:`ManifoldResult`; ``closed`` when the walk came back within one
        step of its start on the torus.

    Raises:
        InvalidInput: not a 3-link arm, an unreachable target, bad settings, or a
            start the corrector cannot bring onto the manifold.
    """
    lengths, goal = _checked(links, target)
    if lengths.size != 3:
        raise InvalidInput(
            f"continuation needs a 3-link arm (a 1-D self-motion manifold), got {lengths.size} "
            "links: use the sweep"
        )
    for name, value in {"step": step, "tol": tol}.items():
        if not (np.isfinite(value) and value > 0):
            raise InvalidInput(f"{name} must be positive and finite, got {value!r}")
    if points is not None and (isinstance(points, bool) or points < 2):
        raise InvalidInput(f"points must be an integer >= 2, got {points!r}")
    if start is None:
        q0 = solve_position_ik(lengths, goal).q
    else:
        q0 = check_flat_vector(start, "start", 3)
    q, err, outcome = levenberg_marquardt(lengths, goal, q0, tol, 100)
    if outcome != "converged":
        raise InvalidInput(f"start {q0.tolist()}: the corrector could not reach the target")

    walk, errors, counts = [q], [err], [0]
    t = _tangent(fk_jacobian(lengths, q)[1])
    if t is None:
        raise InvalidInput(f"start {q.tolist()} is a singular pose: no unique tangent")
    t = t if t[-1] >= 0 else -t
    closed, reason, left, h = False, f"stopped after {max_points} points", False, step
    while len(walk) < max_points:
        trial: list[float] = []
        q_new, err, outcome = levenberg_marquardt(lengths, goal, q + h * t, tol, 50, trace=trial)
        t_new = _tangent(fk_jacobian(lengths, q_new)[1])
        if outcome != "converged" or t_new is None or np.linalg.norm(q_new - q) > 2 * h:
            h *= 0.5
            if h < 1e-6 * step:
                reason = "stopped: the corrector failed (a singular pose on the manifold?)"
                break
            continue
        q, t, h = q_new, (t_new if t_new @ t > 0 else -t_new), min(step, 2 * h)
        walk.append(q)
        errors.append(err)
        counts.append(len(trial))
        distance = float(torus_distance(q, walk[0]))
        left = left or distance > 3 * step
        if left and distance < step:
            closed, reason = True, f"closed after {len(walk)} points"
            break
    unwrapped = np.array(walk)
    closing = unwrapped[-1] + wrap_angle(unwrapped[0] - unwrapped[-1]) if closed else None
    if points is not None:
        unwrapped, errors, counts = _resample(lengths, goal, unwrapped, closing, int(points), tol)
        closing = unwrapped[-1] + wrap_angle(unwrapped[0] - unwrapped[-1]) if closed else None
    arc_length, winding = _summary(unwrapped, closing)
    return ManifoldResult(
        method="continuation",
        target=goal,
        points=wrap_angle(unwrapped),
        unwrapped=unwrapped,
        tip_errors=np.array(errors),
        iterations=np.array(counts),
        closed=closed,
        reason=reason,
        arc_length=arc_length,
        winding=winding,
    )


def _resample(
    lengths: np.ndarray,
    goal: np.ndarray,
    walk: np.ndarray,
    closing: np.ndarray | None,
    count: int,
    tol: float,
) -> tuple[np.ndarray, list[float], list[int]]:
    """``count`` points equally spaced in arc length along the polyline, corrected."""
    ring = walk if closing is None else np.vstack([walk, closing])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ring, axis=0), axis=1))])
    stations = np.linspace(0.0, arc[-1], count, endpoint=closing is None)
    guesses = np.stack([np.interp(stations, arc, ring[:, j]) for j in range(3)], axis=1)
    out, errors, counts = [], [], []
    for guess in guesses:
        trial: list[float] = []
        q, err, _ = levenberg_marquardt(lengths, goal, guess, tol, 50, trace=trial)
        out.append(q)
        errors.append(err)
        counts.append(len(trial))
    return np.array(out), errors, counts
