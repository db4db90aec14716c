r"""Closed-form kinematics of a planar n-link arm (the seed's ``f_kine`` and ``jacobian``).

Link ``i`` has length ``l_i`` [m] and turns about z through joint ``q_i`` [rad],
measured relative to the previous link. With the absolute link angles
``theta_i = q_1 + ... + q_i``:

.. math::

    p(q) = \sum_i l_i (\cos\theta_i, \sin\theta_i),
    \qquad
    J_{:, j}(q) = \frac{\partial p}{\partial q_j}
               = \sum_{i \ge j} l_i (-\sin\theta_i, \cos\theta_i),

so column ``j`` is the tip's velocity when joint ``j`` turns at 1 rad/s, and the
Jacobian is a reversed cumulative sum over the links. Everything is
vectorized: ``q`` may carry leading batch dimensions ``(..., n)``.

The arm reaches the annulus ``r_min <= |p| <= r_max`` with ``r_max = sum(l)``
and ``r_min = max(0, 2 max(l) - sum(l))``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ..exceptions import InvalidInput

__all__ = [
    "check_links",
    "closest_reachable",
    "planar_fk",
    "planar_jacobian",
    "planar_joint_positions",
    "planar_reach",
    "torus_distance",
    "wrap_angle",
]


def check_links(links: Sequence[float] | np.ndarray) -> np.ndarray:
    """Validate link lengths: a non-empty 1-D sequence of positive finite numbers [m].

    Returns:
        A fresh float array (n,).

    Raises:
        InvalidInput: anything else.
    """
    try:
        lengths = np.array(links, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"links must be a 1-D sequence of numbers, got {links!r}") from None
    if lengths.ndim != 1 or lengths.size == 0:
        raise InvalidInput(f"links must be a non-empty 1-D sequence, got shape {lengths.shape}")
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0.0):
        raise InvalidInput(f"links must be positive and finite [m], got {lengths.tolist()}")
    return lengths


def _angles(links: np.ndarray, q: Sequence[float] | np.ndarray) -> np.ndarray:
    try:
        joints = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"q must be an array of joint angles [rad], got {q!r}") from None
    if joints.ndim == 0 or joints.shape[-1] != links.size:
        raise InvalidInput(
            f"q must have shape (..., {links.size}) for a {links.size}-link arm, got {joints.shape}"
        )
    if not np.all(np.isfinite(joints)):
        raise InvalidInput(f"q must be finite, got {joints.tolist()}")
    return np.cumsum(joints, axis=-1)


def planar_fk(links: Sequence[float] | np.ndarray, q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Tip position ``p(q)`` [m].

    Args:
        links: link lengths (n,) [m].
        q: joint angles (..., n) [rad].

    Returns:
        The tip position (..., 2) [m].
    """
    lengths = check_links(links)
    theta = _angles(lengths, q)
    return np.stack(
        [(lengths * np.cos(theta)).sum(axis=-1), (lengths * np.sin(theta)).sum(axis=-1)],
        axis=-1,
    )


def planar_jacobian(
    links: Sequence[float] | np.ndarray, q: Sequence[float] | np.ndarray
) -> np.ndarray:
    """Tip Jacobian ``dp/dq`` [m/rad].

    Args:
        links: link lengths (n,) [m].
        q: joint angles (..., n) [rad].

    Returns:
        The Jacobian (..., 2, n): row 0 is ``dx/dq``, row 1 is ``dy/dq``.
    """
    lengths = check_links(links)
    theta = _angles(lengths, q)
    # Reversed cumulative sums: column j sums links j..n-1.
    dx = -np.flip(np.cumsum(np.flip(lengths * np.sin(theta), -1), axis=-1), -1)
    dy = np.flip(np.cumsum(np.flip(lengths * np.cos(theta), -1), axis=-1), -1)
    return np.stack([dx, dy], axis=-2)


def planar_joint_positions(
    links: Sequence[float] | np.ndarray, q: Sequence[float] | np.ndarray
) -> np.ndarray:
    """Positions of the base, every joint and the tip [m].

    Args:
        links: link lengths (n,) [m].
        q: joint angles (..., n) [rad].

    Returns:
        Points (..., n + 1, 2): the base (0, 0) first, the tip last.
    """
    lengths = check_links(links)
    theta = _angles(lengths, q)
    steps = np.stack([lengths * np.cos(theta), lengths * np.sin(theta)], axis=-1)
    zero = np.zeros((*steps.shape[:-2], 1, 2))
    return np.concatenate([zero, np.cumsum(steps, axis=-2)], axis=-2)


def planar_reach(links: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """The reachable annulus ``(r_min, r_max)`` [m] of the tip around the base.

    ``r_max = sum(l)`` (stretched arm); ``r_min = max(0, 2 max(l) - sum(l))``
    (the longest link folded back against all the others).
    """
    lengths = check_links(links)
    total = float(lengths.sum())
    return max(0.0, 2.0 * float(lengths.max()) - total), total


TWO_PI = 2.0 * np.pi


def _finite_array(q: object, name: str) -> np.ndarray:
    try:
        angles = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be numbers, got {q!r}") from None
    if not np.all(np.isfinite(angles)):
        raise InvalidInput(f"{name} must be finite, got {q!r}")
    return angles


def wrap_angle(q: npt.ArrayLike) -> np.ndarray:
    """Angles wrapped to ``(-pi, pi]`` [rad], any shape."""
    return np.pi - np.mod(np.pi - _finite_array(q, "q"), TWO_PI)


def torus_distance(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Euclidean distance on the torus (angles modulo 2 pi) [rad], over the last axis."""
    first, second = _finite_array(a, "a"), _finite_array(b, "b")
    if first.shape[-1:] != second.shape[-1:]:
        raise InvalidInput(
            f"a and b must have the same last dimension, got shapes {first.shape} and "
            f"{second.shape}"
        )
    return np.linalg.norm(wrap_angle(first - second), axis=-1)


def fk_jacobian(lengths: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip (2,) and Jacobian (2, n) of one pose, unchecked: the solvers' inner loop.

    ``lengths`` (n,) and ``q`` (n,) must already be validated float arrays. Scalar
    ``math`` on lists: for a handful of links it is several times faster than numpy.
    """
    xs, ys, theta = [], [], 0.0
    for length, angle in zip(lengths.tolist(), q.tolist(), strict=True):
        theta += angle
        xs.append(length * math.cos(theta))
        ys.append(length * math.sin(theta))
    n = len(xs)
    jx, jy, sx, sy = [0.0] * n, [0.0] * n, 0.0, 0.0
    for i in range(n - 1, -1, -1):
        sx += xs[i]
        sy += ys[i]
        jx[i], jy[i] = -sy, sx
    return np.array([sum(xs), sum(ys)]), np.array([jx, jy])


def closest_reachable(links: Sequence[float] | np.ndarray, target: npt.ArrayLike) -> np.ndarray:
    """The point (2,) [m] of the reachable annulus closest to ``target`` (2,) [m].

    ``target`` itself when reachable; else its radial projection onto the annulus
    (onto ``(r_min, 0)`` for the base itself when ``r_min > 0``).
    """
    r_min, r_max = planar_reach(links)
    point = _finite_array(target, "target")
    if point.shape != (2,):
        raise InvalidInput(f"target must be a point (x, y) [m] of shape (2,), got {target!r}")
    distance = float(np.linalg.norm(point))
    if distance == 0.0:
        return np.array([r_min, 0.0])
    return point * (min(max(distance, r_min), r_max) / distance)
