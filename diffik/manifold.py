r"""The self-motion manifold of a planar arm: the joints that put the tip on a target.

For a tip target ``t`` (2,) the set ``{q : p(q) = t}`` has dimension ``n - 2`` where
``J`` has full rank; for the seed's 3-link arm it is a closed curve on the torus
``T^3`` (angles modulo ``2 pi``). Two ways to draw it:

- :func:`sweep_manifold` (the seed's second experiment): a joint's desired value swept over
  ``linspace(-pi, pi, points)``, each position-level solve (mask: that joint only)
  warm-started from the previous result, then every angle wrapped to ``(-pi, pi]``.
  Its points are only as accurate as the solver's stopping rule.
- :func:`trace_manifold` (continuation): from a point on the manifold, a predictor step of
  arc length ``h`` along the unit null-space direction of ``J`` (for n = 3, the
  cross product of J's rows, its orientation kept by ``t_k . t_{k-1} > 0``),
  then a Levenberg-Marquardt corrector back to ``|t - p(q)| < tol``; it stops
  when the curve comes back within one step of its start on the torus. The
  points are ordered and connected; ``winding`` says how many turns each joint
  made.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import InvalidInput
from .planar import _fk_jacobian, check_links, planar_fk, planar_reach
from .position_ik import SEED_SETTINGS, PositionIKSettings, check_vector, solve_position_ik
from .position_recovery import levenberg_marquardt

__all__ = ["ManifoldResult", "sweep_manifold", "torus_distance", "trace_manifold", "wrap_angle"]

TWO_PI = 2.0 * np.pi


def wrap_angle(q: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``(-pi, pi]`` [rad], any shape."""
    return np.pi - np.mod(np.pi - np.asarray(q, dtype=float), TWO_PI)


def torus_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance on the torus (angles modulo 2 pi) [rad], over the last axis."""
    return np.linalg.norm(wrap_angle(np.asarray(a) - np.asarray(b)), axis=-1)


@dataclass(frozen=True)
class ManifoldResult:
    """Points on a self-motion manifold.

    Attributes:
        method: ``"sweep"`` or ``"continuation"``.
        target: the tip target (2,) [m].
        points: the joints (m, n) [rad], wrapped to ``(-pi, pi]``.
        unwrapped: the same joints as computed, continuous along the curve (m, n) [rad].
        tip_errors: ``|target - p(q)|`` at each point (m,) [m].
        iterations: solver (sweep) or corrector (continuation) iterations per point (m,).
        closed: whether the curve closes on itself on the torus.
        reason: why it stopped.
        arc_length: joint-space length of the curve [rad], the closing segment included.
        winding: turns of each joint around the closed curve (n,), zeros if open.
        targets: the swept joint's desired values (m,) [rad] (sweep only).
        joint: the swept joint's index, 0-based (sweep only).
    """

    method: str
    target: np.ndarray
    points: np.ndarray
    unwrapped: np.ndarray = field(repr=False)
    tip_errors: np.ndarray = field(repr=False)
    iterations: np.ndarray = field(repr=False)
    closed: bool
    reason: str
    arc_length: float
    winding: np.ndarray
    targets: np.ndarray | None = field(default=None, repr=False)
    joint: int | None = None

    @property
    def max_task_error(self) -> float:
        """The largest tip error over the points [m]."""
        return float(self.tip_errors.max())

    @property
    def steps(self) -> np.ndarray:
        """Torus distances between consecutive points, the closing one last if closed [rad]."""
        ring = np.vstack([self.points, self.points[:1]]) if self.closed else self.points
        return torus_distance(ring[1:], ring[:-1])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary with every point."""
        out: dict[str, Any] = {
            "method": self.method,
            "target": self.target.tolist(),
            "points": self.points.tolist(),
            "tip_errors": self.tip_errors.tolist(),
            "max_task_error": self.max_task_error,
            "closed": self.closed,
            "reason": self.reason,
            "arc_length": self.arc_length,
            "winding": self.winding.tolist(),
            "iterations": int(self.iterations.sum()),
        }
        if self.targets is not None:
            out["joint"] = self.joint
            out["targets"] = self.targets.tolist()
            out["max_joint_error"] = float(
                np.abs(wrap_angle(self.points[:, self.joint] - self.targets)).max()
            )
        return out

    def write_csv(self, path: str | Path) -> Path:
        """Write the points as CSV, header ``q1,...,qn,tip_error``; returns the path."""
        path = Path(path)
        n = self.points.shape[1]
        with path.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow([f"q{i + 1}" for i in range(n)] + ["tip_error"])
            for q, err in zip(self.points, self.tip_errors, strict=True):
                writer.writerow([repr(float(x)) for x in q] + [repr(float(err))])
        return path


def _checked(links: Sequence[float] | np.ndarray, target: Any) -> tuple[np.ndarray, np.ndarray]:
    lengths = check_links(links)
    goal = check_vector(target, "target", 2)
    r_min, r_max = planar_reach(lengths)
    distance = float(np.linalg.norm(goal))
    if not r_min <= distance <= r_max:
        raise InvalidInput(
            f"target {goal.tolist()} is unreachable (|target| = {distance:.6g} m, the arm "
            f"reaches [{r_min:.6g}, {r_max:.6g}] m): its self-motion manifold is empty"
        )
    return lengths, goal


def _summary(unwrapped: np.ndarray, closing: np.ndarray | None) -> tuple[float, np.ndarray]:
    """Arc length and winding of a curve, closed through ``closing`` if given."""
    ring = unwrapped if closing is None else np.vstack([unwrapped, closing])
    length = float(np.linalg.norm(np.diff(ring, axis=0), axis=1).sum())
    if closing is None:
        return length, np.zeros(unwrapped.shape[1], dtype=int)
    return length, np.rint((closing - unwrapped[0]) / TWO_PI).astype(int)


def sweep_manifold(
    links: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    joint: int = 2,
    points: int = 100,
    start: Sequence[float] | np.ndarray | None = None,
    settings: PositionIKSettings = SEED_SETTINGS,
) -> ManifoldResult:
    """The seed's sweep: joint ``joint`` asked for each of ``linspace(-pi, pi, points)``.

    Args:
        links: link lengths (n,) [m].
        target: tip target (2,) [m].
        joint: the swept joint, 0-based (the seed sweeps the third, 2).
        points: number of desired values (>= 2).
        start: the first solve's initial joints (n,) [rad]; default the seed's
            experiment 1 (from zeros, all joints toward zero) with ``settings``.
        settings: the position-level solver's settings (default the seed's).

    Returns:
        A :class:`ManifoldResult` whose ``closed`` says whether the last point
        (desired value ``pi``) is within half the median spacing of the first (``-pi``).
    """
    lengths, goal = _checked(links, target)
    n = lengths.size
    if isinstance(joint, bool) or not isinstance(joint, int | np.integer) or not 0 <= joint < n:
        raise InvalidInput(f"joint must be an index in [0, {n - 1}], got {joint!r}")
    if isinstance(points, bool) or not isinstance(points, int | np.integer) or points < 2:
        raise InvalidInput(f"points must be an integer >= 2, got {points!r}")
    if start is None:
        q = solve_position_ik(lengths, goal, settings=settings).q
    else:
        q = check_vector(start, "start", n)
    mask = np.zeros(n)
    mask[joint] = 1.0
    values = np.linspace(-np.pi, np.pi, int(points))
    raw, iterations = [], []
    for value in values:
        desired = np.zeros(n)
        desired[joint] = value
        result = solve_position_ik(lengths, goal, desired, mask, start=q, settings=settings)
        q = result.q
        raw.append(q)
        iterations.append(result.iterations)
    unwrapped = np.array(raw)
    wrapped = wrap_angle(unwrapped)
    spacing = torus_distance(wrapped[1:], wrapped[:-1])
    gap = float(torus_distance(wrapped[-1], wrapped[0]))
    closed = gap <= 0.5 * float(np.median(spacing))
    # The closing point: the first one, taken modulo 2 pi nearest to the last one.
    closing = unwrapped[-1] + wrap_angle(unwrapped[0] - unwrapped[-1])
    arc_length, winding = _summary(unwrapped, closing if closed else None)
    return ManifoldResult(
        method="sweep",
        target=goal,
        points=wrapped,
        unwrapped=unwrapped,
        tip_errors=np.linalg.norm(planar_fk(lengths, unwrapped) - goal, axis=1),
        iterations=np.array(iterations),
        closed=closed,
        reason=f"swept joint {joint + 1} over {points} values",
        arc_length=arc_length,
        winding=winding,
        targets=values,
        joint=int(joint),
    )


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
        q0 = check_vector(start, "start", 3)
    q, err, outcome = levenberg_marquardt(lengths, goal, q0, tol, 100)
    if outcome != "converged":
        raise InvalidInput(f"start {q0.tolist()}: the corrector could not reach the target")

    walk, errors, counts = [q], [err], [0]
    t = _tangent(_fk_jacobian(lengths, q)[1])
    if t is None:
        raise InvalidInput(f"start {q.tolist()} is a singular pose: no unique tangent")
    t = t if t[-1] >= 0 else -t
    closed, reason, left, h = False, f"stopped after {max_points} points", False, step
    while len(walk) < max_points:
        trial: list[float] = []
        q_new, err, outcome = levenberg_marquardt(lengths, goal, q + h * t, tol, 50, trace=trial)
        t_new = _tangent(_fk_jacobian(lengths, q_new)[1])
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
