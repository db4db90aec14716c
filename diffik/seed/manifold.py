r"""The self-motion manifold of a planar arm: the joints that put the tip on a target.

For a tip target ``t`` (2,) the set ``{q : p(q) = t}`` has dimension ``n - 2`` where
``J`` has full rank; for the seed's 3-link arm it is a closed curve on the torus
``T^3`` (angles modulo ``2 pi``). Two ways to draw it:

- :func:`sweep_manifold` (the seed's second experiment): a joint's desired value swept over
  ``linspace(-pi, pi, points)``, each position-level solve (mask: that joint only)
  warm-started from the previous result, then every angle wrapped to ``(-pi, pi]``.
  Its points are only as accurate as the solver's stopping rule.
- :func:`diffik.seed.continuation.trace_manifold`: from a point on the manifold, a predictor step of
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

from ..exceptions import InvalidInput
from ..validate import check_flat_vector
from .planar import (
    TWO_PI,
    check_links,
    planar_fk,
    planar_reach,
    torus_distance,
    wrap_angle,
)
from .position_ik import SEED_SETTINGS, PositionIKSettings, solve_position_ik

__all__ = ["ManifoldResult", "sweep_manifold", "torus_distance", "wrap_angle"]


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
    goal = check_flat_vector(target, "target", 2)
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
        q = check_flat_vector(start, "start", n)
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
