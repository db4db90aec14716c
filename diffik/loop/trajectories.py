r"""Targets over time: what the controller asks of a task at time ``t``.

A *Cartesian* trajectory gives, at every time ``t`` [s], a :class:`TargetSample`: the
reference position ``p(t)`` (3,) [m], the feed-forward world twist
``xdot(t) = [pdot(t); omega(t)]`` (6,) [m/s; rad/s], and, for pose targets, a fixed
orientation ``R`` (3, 3). ``apply(task, t)`` hands the sample to a
:class:`~diffik.tasks.VelocityTask` (``task.set_target(position, orientation,
velocity)``), whose level then asks ``J dq = dt xdot(t) - a e``: the feed-forward
carries the motion, the feedback corrects the drift.

- :class:`FixedTarget`: ``p(t) = p_0``, ``xdot = 0`` (the seed's target).
- :class:`CircleTrajectory`: ``p(t) = c + r (cos(w t + phi) u + sin(w t + phi) v)``,
  ``w = 2 pi / period``, ``(u, v)`` an orthonormal basis of the plane normal to ``n``;
  ``pdot = r w (-sin(.) u + cos(.) v)``.
- :class:`LineTrajectory`: straight segments through waypoints; along each segment of
  length ``L`` the arc length follows the minimum-jerk profile
  ``s(tau) = L (10 tau^3 - 15 tau^4 + 6 tau^5)``, ``tau = t / T``, ``T = 1.875 L / speed``,
  so the speed peaks at ``speed`` mid-segment and is zero (with zero acceleration) at every
  waypoint: the corners need no infinite acceleration. It holds the last waypoint.

A *joint* target gives ``(q_des, mask)`` at time ``t`` and ``apply(task, t)`` calls a
:class:`~diffik.tasks.JointTargetTask`'s ``set_target(q_des, mask)``:
:class:`JointTarget` (fixed) and :class:`JointWaypoints` (piecewise linear in time).

Positions may be given as (2,) for planar arms; ``z = 0`` is appended.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mink
import numpy as np

from ..exceptions import InvalidInput
from ..tasks.frames import check_rotation


@dataclass(frozen=True)
class TargetSample:
    """A Cartesian target at one instant.

    Attributes:
        position: (3,) reference position [m].
        velocity: (6,) feed-forward world twist ``[pdot; omega]`` [m/s; rad/s].
        orientation: (3, 3) reference rotation, or None for a position-only target.
    """

    position: np.ndarray
    velocity: np.ndarray
    orientation: np.ndarray | None = None


def as_point(value: Any, name: str) -> np.ndarray:
    """A finite point (3,) [m] from (3,) or (2,) (planar: ``z = 0``)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be 2 or 3 numbers [m], got {value!r}") from None
    if arr.shape not in ((2,), (3,)) or not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be 2 or 3 finite numbers [m], got {value!r}")
    return np.append(arr, 0.0) if arr.shape == (2,) else arr


def _positive(value: Any, name: str, unit: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be a positive number {unit}, got {value!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise InvalidInput(f"{name} must be positive and finite {unit}, got {value!r}")
    return x


def _rotation(value: Any) -> np.ndarray | None:
    return None if value is None else check_rotation(value)


def _time(t: float) -> float:
    if not math.isfinite(t):
        raise InvalidInput(f"time must be finite [s], got {t!r}")
    return float(t)


class Trajectory(ABC):
    """A Cartesian target over time; subclasses define :meth:`sample`."""

    orientation: np.ndarray | None = None

    @abstractmethod
    def sample(self, t: float) -> TargetSample:
        """The target at time ``t`` [s]."""

    def apply(self, task: Any, t: float, dt: float | None = None) -> TargetSample:
        """Set ``task``'s target (position, orientation, velocity) to the sample at ``t``.

        With a control period ``dt`` [s], the linear feed-forward is the secant
        ``(p(t + dt) - p(t)) / dt`` rather than ``pdot(t)``: a level met exactly then moves
        the tip by ``p(t + dt) - p(t)``, so the tracking error carries no ``dt^2 pddot / 2``
        per step (on a circle that term alone would leave a lag of ``dt r w^2 / (2 a)``).

        A ``mink.FrameTask`` (the standard stacks' goals) has no feed-forward: the same
        step enters through its target instead (:func:`set_frame_target`).
        """
        s = self.sample(t)
        step = None
        if dt is not None and self.moving:
            step = self.sample(t + dt).position - s.position
        if isinstance(task, mink.FrameTask):
            set_frame_target(task, s, step)
            return s
        velocity = s.velocity
        if step is not None:
            velocity = velocity.copy()
            velocity[:3] = step / dt
        task.set_target(position=s.position, orientation=s.orientation, velocity=velocity)
        return s

    @property
    def moving(self) -> bool:
        """Whether the target moves (False only for a fixed target)."""
        return True

    def describe(self) -> dict[str, Any]:
        """The trajectory's settings, JSON-ready (for the run's metadata)."""
        return {"kind": type(self).__name__}


def set_frame_target(
    task: mink.FrameTask, sample: TargetSample, step: np.ndarray | None = None
) -> None:
    r"""Set a ``mink.FrameTask``'s target pose from ``sample``.

    A position-only sample (``orientation`` None) keeps the task's target rotation (the
    identity when it has none yet). A mink task asks ``J dq = -a (p - p_ref)``; with the
    target's next step ``step = p(t + dt) - p(t)`` [m] the reference is led to
    ``p_ref = p(t) + step / a``, which turns the row into the feed-forward form
    ``J dq = step - a (p - p(t))`` of :class:`~diffik.tasks.VelocityTask`: a moving target
    is tracked without the ``speed / rate`` lag (not with ``a = 0``).
    """
    current = task.transform_target_to_world
    if sample.orientation is not None:
        rotation = mink.SO3.from_matrix(sample.orientation)
    else:
        rotation = current.rotation() if current is not None else mink.SO3.identity()
    position = sample.position
    if step is not None and task.gain > 0:
        position = position + step / task.gain
    task.set_target(mink.SE3.from_rotation_and_translation(rotation, position))


class FixedTarget(Trajectory):
    """A fixed point or pose: ``p(t) = position``, zero feed-forward.

    Args:
        position: (3,) or (2,) [m].
        orientation: (3, 3) rotation (or anything with ``as_matrix()``), or None.
    """

    def __init__(self, position: Sequence[float] | np.ndarray, orientation: Any = None):
        self.position = as_point(position, "position")
        self.orientation = _rotation(orientation)
        self._sample = TargetSample(self.position, np.zeros(6), self.orientation)

    def sample(self, t: float) -> TargetSample:
        _time(t)
        return self._sample

    @property
    def moving(self) -> bool:
        return False

    def describe(self) -> dict[str, Any]:
        return {"kind": "fixed", "position": self.position.tolist()}


class CircleTrajectory(Trajectory):
    """A circle at constant speed ``2 pi r / period``.

    Args:
        center: (3,) or (2,) [m].
        radius: [m], positive.
        period: time of one revolution [s], positive.
        normal: (3,) axis of the circle's plane (counter-clockwise about it); default z.
        phase: angle at ``t = 0`` [rad], measured from ``u`` (``u = x`` for ``normal = z``).
        orientation: fixed (3, 3) rotation for a pose target, or None.
    """

    def __init__(
        self,
        center: Sequence[float] | np.ndarray,
        radius: float,
        period: float,
        normal: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
        phase: float = 0.0,
        orientation: Any = None,
    ):
        self.center = as_point(center, "center")
        self.radius = _positive(radius, "radius", "[m]")
        self.period = _positive(period, "period", "[s]")
        n = np.asarray(normal, dtype=float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-12:
            raise InvalidInput(f"normal must be a non-zero finite (3,) vector, got {normal!r}")
        if not math.isfinite(phase):
            raise InvalidInput(f"phase must be finite [rad], got {phase!r}")
        n = n / np.linalg.norm(n)
        seed = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = seed - (seed @ n) * n
        self.u = u / np.linalg.norm(u)
        self.v = np.cross(n, self.u)
        self.normal, self.phase = n, float(phase)
        self.omega = 2.0 * math.pi / self.period  # [rad/s]
        self.orientation = _rotation(orientation)

    def sample(self, t: float) -> TargetSample:
        angle = self.omega * _time(t) + self.phase
        c, s = math.cos(angle), math.sin(angle)
        p = self.center + self.radius * (c * self.u + s * self.v)
        twist = np.zeros(6)
        twist[:3] = self.radius * self.omega * (-s * self.u + c * self.v)
        return TargetSample(p, twist, self.orientation)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "circle",
            "center": self.center.tolist(),
            "radius": self.radius,
            "period": self.period,
            "normal": self.normal.tolist(),
            "phase": self.phase,
        }


class LineTrajectory(Trajectory):
    """Straight lines through waypoints, minimum-jerk along each, resting at each waypoint.

    Args:
        waypoints: (k, 3) or (k, 2) points [m], ``k >= 2``, consecutive ones distinct.
        speed: peak speed along each segment [m/s], positive.
        start_time: time at which the first segment starts [s] (held before), >= 0.
        orientation: fixed (3, 3) rotation for a pose target, or None.
    """

    def __init__(
        self,
        waypoints: Sequence[Any] | np.ndarray,
        speed: float,
        start_time: float = 0.0,
        orientation: Any = None,
    ):
        rows = list(waypoints)
        if len(rows) < 2:
            raise InvalidInput(f"waypoints must hold at least 2 points, got {waypoints!r}")
        self.waypoints = np.array([as_point(p, f"waypoint {i + 1}") for i, p in enumerate(rows)])
        self.speed = _positive(speed, "speed", "[m/s]")
        if not (math.isfinite(start_time) and start_time >= 0.0):
            raise InvalidInput(f"start_time must be finite and >= 0 [s], got {start_time!r}")
        self.start_time = float(start_time)
        deltas = np.diff(self.waypoints, axis=0)
        self.lengths = np.linalg.norm(deltas, axis=1)
        if np.any(self.lengths < 1e-12):
            i = int(np.argmin(self.lengths))
            raise InvalidInput(f"waypoints {i + 1} and {i + 2} coincide: consecutive must differ")
        self.directions = deltas / self.lengths[:, None]
        self.durations = 1.875 * self.lengths / self.speed  # min-jerk peak speed = 1.875 L / T
        self.starts = self.start_time + np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])
        self.orientation = _rotation(orientation)

    @property
    def end_time(self) -> float:
        """When the last waypoint is reached [s]."""
        return float(self.starts[-1] + self.durations[-1])

    def sample(self, t: float) -> TargetSample:
        t = _time(t)
        twist = np.zeros(6)
        if t <= self.start_time:
            return TargetSample(self.waypoints[0].copy(), twist, self.orientation)
        if t >= self.end_time:
            return TargetSample(self.waypoints[-1].copy(), twist, self.orientation)
        i = int(np.searchsorted(self.starts, t, side="right")) - 1
        big_t, length = self.durations[i], self.lengths[i]
        tau = (t - self.starts[i]) / big_t
        s = length * tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        sdot = length * 30.0 * tau**2 * (1.0 - tau) ** 2 / big_t
        twist[:3] = sdot * self.directions[i]
        return TargetSample(self.waypoints[i] + s * self.directions[i], twist, self.orientation)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "line",
            "waypoints": self.waypoints.tolist(),
            "speed": self.speed,
            "start_time": self.start_time,
        }


class JointTrajectory(ABC):
    """Joint targets and mask over time; subclasses define :meth:`sample`."""

    @abstractmethod
    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """``(q_des (n,), mask (n,) or None)`` at time ``t`` [s]; None keeps the mask."""

    def apply(self, task: Any, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Set ``task``'s joint targets (``task.set_target(q_des, mask)``)."""
        q_des, mask = self.sample(t)
        task.set_target(q_des, mask)
        return q_des, mask


def _vector(value: Any, name: str, n: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be numbers, got {value!r}") from None
    if arr.ndim != 1 or (n is not None and arr.shape != (n,)) or not np.all(np.isfinite(arr)):
        expected = f"{n} finite numbers" if n is not None else "a finite 1-D vector"
        raise InvalidInput(f"{name} must be {expected}, got {value!r}")
    return arr


def _mask(value: Any, n: int) -> np.ndarray | None:
    if value is None:
        return None
    m = _vector(value, "mask", n)
    if not np.all((m == 0.0) | (m == 1.0)):
        raise InvalidInput(f"mask must be {n} values, each 0 or 1, got {value!r}")
    return m


class JointTarget(JointTrajectory):
    """Fixed joint targets ``q_des`` (n,) [rad] and mask (n,) of 0/1 (None: keep the task's)."""

    def __init__(self, q_des: Sequence[float] | np.ndarray, mask: Any = None):
        self.q_des = _vector(q_des, "q_des")
        self.mask = _mask(mask, self.q_des.size)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        _time(t)
        return self.q_des, self.mask


class JointWaypoints(JointTrajectory):
    """Joint targets interpolated linearly between ``(times[i], q_des[i])``, held outside.

    Args:
        times: (k,) strictly increasing [s].
        q_des: (k, n) joint targets [rad].
        mask: (n,) 0/1, or None to keep the task's.
    """

    def __init__(self, times: Sequence[float], q_des: Any, mask: Any = None):
        self.times = _vector(times, "times")
        arr = np.asarray(q_des, dtype=float)
        if arr.ndim != 2 or arr.shape[0] != self.times.size or not np.all(np.isfinite(arr)):
            raise InvalidInput(
                f"q_des must be finite of shape ({self.times.size}, n), got shape {arr.shape}"
            )
        if self.times.size < 1 or np.any(np.diff(self.times) <= 0):
            raise InvalidInput(f"times must be strictly increasing, got {list(times)!r}")
        self.q_des = arr
        self.mask = _mask(mask, arr.shape[1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        t = _time(t)
        q = np.array([np.interp(t, self.times, col) for col in self.q_des.T])
        return q, self.mask
