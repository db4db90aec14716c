r"""Inequality tasks: linearized one-sided conditions ``C dq <= d`` for any level.

Each implements mink's limit interface, ``compute_qp_inequalities(configuration, dt) ->
mink.Constraint(G, h)``. Passed in ``limits`` they are hard rows above every level; placed
inside a level they are *soft* (Kanoun et al. 2011): the level minimizes the violation
``|max(C dq - d, 0)|`` before lower levels are considered. ``cost`` (scalar) scales the
rows inside a level.
"""

from __future__ import annotations

from collections.abc import Sequence

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput
from ..validate import check_gain, check_scalar, is_numeric
from .frames import FrameRef

_TOL_NORMAL = 1e-12


class HalfPlaneTask(mink.Limit):
    r"""Keep a frame's world position on one side of a plane: ``n . p <= offset``.

    Linearized at the current configuration, with ``p(q + dq) ~ p + J_p dq``:

    .. math::

        n^T J_p \Delta q \le a (\text{offset} - n \cdot p)

    one row, ``G = n^T J_p`` (1, nv), ``h = a (offset - n . p)`` (1,). The gain ``a`` in
    (0, 1] is the fraction of the remaining distance one step may close (as in
    ``mink.ConfigurationLimit``); when the frame is already outside, ``h < 0`` asks it
    back by ``a`` times its distance.

    The normal is stored unit length and the offset divided by the given normal's norm
    (the same half-space), so ``offset - n . p`` is a signed distance [m] and a level's
    violation is measured in metres.

    Args:
        frame_name: site, body or geom name.
        normal: (3,) world normal pointing out of the allowed side; (2,) for planar arms
            (z = 0). Non-zero.
        offset: plane offset [m] (times the given normal's norm).
        frame_type: ``"site"``, ``"body"`` or ``"geom"``.
        gain: ``a`` in (0, 1].
        cost: non-negative scalar row weight inside a level.
    """

    def __init__(
        self,
        frame_name: str,
        normal: Sequence[float] | np.ndarray,
        offset: float,
        frame_type: str = "site",
        gain: float = 1.0,
        cost: float = 1.0,
    ):
        self.frame = FrameRef(frame_name, frame_type)
        arr = np.asarray(normal, dtype=float) if is_numeric(normal) else None
        if arr is None or arr.shape not in ((2,), (3,)) or not np.all(np.isfinite(arr)):
            raise InvalidInput(f"normal must be a finite (3,) or (2,) vector, got {normal!r}")
        norm = float(np.linalg.norm(arr))
        if norm < _TOL_NORMAL:
            raise InvalidInput(f"normal must be non-zero, got {normal!r}")
        offset = check_scalar(offset, "offset", "a finite number [m]")
        self.normal = np.zeros(3)
        self.normal[: arr.size] = arr / norm
        self.offset = offset / norm
        self.gain = check_gain(gain, low_open=True)
        self.cost = check_scalar(cost, "cost", "a non-negative finite scalar", nonneg=True)
        self._g = np.zeros((1, 0))
        self._h = np.zeros(1)

    def distance(self, configuration: mink.Configuration) -> float:
        """Signed distance to the plane ``offset - n . p`` [m]; negative outside."""
        return float(self.offset - self.normal @ self.frame.position(configuration))

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        """``G = n^T J_p`` (1, nv), ``h = a (offset - n . p)`` (1,)."""
        del dt  # A position condition: the step does not depend on dt.
        jac = self.frame.jacobian(configuration)
        g = (self.normal @ jac[:3]).reshape(1, -1)
        h = np.array([self.gain * self.distance(configuration)])
        return mink.Constraint(G=g, h=h)

    def __repr__(self) -> str:
        return (
            f"HalfPlaneTask({self.frame.name!r}, normal={self.normal.tolist()}, "
            f"offset={self.offset:g}, gain={self.gain})"
        )


class JointRangeTask(mink.ConfigurationLimit):
    r"""Keep the joints ``margin`` inside their ranges: ``q_min + m <= q + dq <= q_max - m``.

    ``mink.ConfigurationLimit`` with ``min_distance_from_limits = margin``: for each
    limited hinge or slide joint two rows,

    .. math::

        \Delta q_i \le a (q_{max,i} - m - q_i), \qquad
        -\Delta q_i \le a (q_i - q_{min,i} - m)

    (ball joints: mink's angle row). Inside a level, a joint already within the margin
    of its limit is asked back (``h < 0``) as well as the level can. Unlimited joints
    give no rows.

    Args:
        model: the MuJoCo model.
        margin: distance [rad] (hinge) or [m] (slide) to keep from each limit, >= 0 and
            less than half of every limited joint's range.
        gain: ``a`` in (0, 1], the fraction of the remaining distance one step may close.
        cost: non-negative scalar row weight inside a level.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        margin: float,
        gain: float = 1.0,
        cost: float = 1.0,
    ):
        margin = check_scalar(margin, "margin", "non-negative and finite [rad]", nonneg=True)
        for j in range(model.njnt):
            if not model.jnt_limited[j] or int(model.jnt_type[j]) == int(
                mujoco.mjtJoint.mjJNT_FREE
            ):
                continue
            lo, hi = model.jnt_range[j]
            # A ball joint's range bounds its rotation angle by hi: the "width" is 2 hi.
            width = 2 * hi if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL) else hi - lo
            if 2 * margin >= width:
                name = model.joint(j).name or str(j)
                raise InvalidInput(
                    f"margin {margin:g} leaves no range for joint {name!r} "
                    f"(range [{lo:g}, {hi:g}]): expected margin < {width / 2:g}"
                )
        self.margin = margin
        super().__init__(
            model, gain=check_gain(gain, low_open=True), min_distance_from_limits=margin
        )
        self.cost = check_scalar(cost, "cost", "a non-negative finite scalar", nonneg=True)

    def __repr__(self) -> str:
        return f"JointRangeTask(margin={self.margin:g}, gain={self.gain})"


class StepCollisionAvoidanceLimit(mink.CollisionAvoidanceLimit):
    r"""mink's collision avoidance with its bound written for the step ``dq``, not ``dq / dt``.

    For each watched geom pair closer than the detection distance, at distance ``d`` with
    contact normal ``n``, ``mink.CollisionAvoidanceLimit`` gives the row

    .. math::  -n^T (J_1 - J_2)\, \Delta q \le a (d - d_{min}) / dt + r

    on the step ``Delta q = v dt`` [m]: one step may close ``a / dt`` times the margin, so
    for ``dt < a`` a pair can cross ``d_min`` within one step (measured on ALOHA's dual
    stack at dt = 0.01 s: the arms 0.6 mm apart with ``d_min`` = 10 mm). This subclass
    multiplies mink's bound by ``dt``,

    .. math::  -n^T (J_1 - J_2)\, \Delta q \le a (d - d_{min}) + r\, dt,

    so one step closes at most the fraction ``a`` (``gain``, in (0, 1]) of the margin: the
    discrete velocity damper, as ``mink.ConfigurationLimit`` bounds a joint's approach to
    its range. Every argument is mink's (``geom_pairs``, ``gain``,
    ``minimum_distance_from_collisions``, ``collision_detection_distance``,
    ``bound_relaxation`` [m/s]).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geom_pairs: Sequence[tuple[Sequence[int | str], Sequence[int | str]]],
        gain: float = 0.85,
        minimum_distance_from_collisions: float = 0.005,
        collision_detection_distance: float = 0.01,
        bound_relaxation: float = 0.0,
    ):
        gain = check_gain(gain, low_open=True)
        low = check_scalar(
            minimum_distance_from_collisions,
            "minimum_distance_from_collisions",
            "non-negative and finite [m]",
            nonneg=True,
        )
        high = check_scalar(
            collision_detection_distance,
            "collision_detection_distance",
            "non-negative and finite [m]",
            nonneg=True,
        )
        if not high > low:
            raise InvalidInput(
                f"collision_detection_distance ({high!r} m) must exceed "
                f"minimum_distance_from_collisions ({low!r} m)"
            )
        try:
            super().__init__(model, geom_pairs, gain, low, high, bound_relaxation)
        except mink.exceptions.MinkError as exc:
            raise InvalidInput(f"StepCollisionAvoidanceLimit: {exc}") from exc

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        con = super().compute_qp_inequalities(configuration, dt)
        if con.h is None:
            return con
        return mink.Constraint(G=con.G, h=np.asarray(con.h) * dt)
