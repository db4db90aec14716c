"""A closed-loop kinematic episode on a MuJoCo scene: what every method of a scenario runs.

An episode holds a ``mink.Configuration``, the levels (highest priority
first), the hard limits, the control period ``dt`` [s] and, optionally, a
target schedule ``targets(k, t)`` called at the start of step ``k`` (time
``t = k dt``). Each step: ``begin_step`` (targets, ``configuration.update``;
timed), a method's step ``dq`` (timed), ``evaluate`` (untimed: the step's
residuals on the episode's own rows, built once per step by
:func:`diffik.build_hierarchy`), ``advance`` (``q <- q (+) dq``, MuJoCo's
``mj_integratePos``; kinematic mode).

:class:`SeedStep` describes the seed's two levels for the plain-numpy
baseline (:class:`diffik.bench.methods.NumpyPinv`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import mink
import mujoco
import numpy as np

from ..solve.api import Hierarchy, build_hierarchy, level_residuals
from . import metrics
from .protocol import Evaluation


@dataclass
class SeedStep:
    """The seed's step ``dq = a J+ clamp(dx) + dt v + b P M (q_des - q)``, for the baseline.

    Attributes:
        site: the tip site's name.
        rows: which of x, y, z the primary task keeps, e.g. ``(0, 1)``.
        alpha: tip gain ``a``.
        beta: joint-target gain ``b``.
        max_move: clamp of ``|dx|`` [m], or None.
        q_des: joint targets (nv,) [rad].
        mask: 0/1 mask (nv,).
        links: link lengths [m] of a planar arm (analytic FK and Jacobian in
            numpy), or None to use MuJoCo's FK and ``mj_jacSite``.
        target: the tip target (3,) [m], updated by the schedule.
        velocity: the tip's reference velocity (3,) [m/s] (feed-forward).
    """

    site: str
    rows: tuple[int, ...]
    alpha: float
    beta: float
    max_move: float | None
    q_des: np.ndarray
    mask: np.ndarray
    links: np.ndarray | None
    target: np.ndarray
    velocity: np.ndarray


class MujocoEpisode:
    """One run of a scenario for one method.

    Args:
        model: the scene.
        q0: the start configuration (nq,) [rad].
        levels: levels of tasks, highest priority first.
        limits: hard limits (``mink.Limit`` objects).
        dt: control period [s].
        targets: ``targets(k, t)``, called at the start of step ``k``, or None.
        seed: the seed's two levels for the numpy baseline, or None.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        q0: np.ndarray,
        levels: Sequence[Sequence[Any]],
        limits: Sequence[Any],
        dt: float,
        targets: Callable[[int, float], None] | None = None,
        seed: SeedStep | None = None,
    ):
        self.model = model
        self.configuration = mink.Configuration(model, np.array(q0, dtype=float))
        self.levels = [list(level) for level in levels]
        self.limits = list(limits)
        self.dt = float(dt)
        self.targets = targets
        self.seed = seed
        self.nlevels = len(self.levels)
        self._hierarchy: Hierarchy | None = None
        self._fresh = True

    @property
    def q(self) -> np.ndarray:
        """The current configuration (nq,) [rad] (a view of ``data.qpos``)."""
        return self.configuration.data.qpos

    def begin_step(self, k: int, update: bool = True) -> None:
        """Targets for step ``k``; ``configuration.update()`` unless ``update`` is False."""
        if self.targets is not None:
            self.targets(k, k * self.dt)
        self._hierarchy = None
        self._fresh = update
        if update:
            self.configuration.update()

    def hierarchy(self) -> Hierarchy:
        """The current step's rows (built once per step, untimed)."""
        if not self._fresh:
            self.configuration.update()
            self._fresh = True
        if self._hierarchy is None:
            self._hierarchy = build_hierarchy(self.configuration, self.levels, self.dt, self.limits)
        return self._hierarchy

    def evaluate(self, dq: np.ndarray) -> Evaluation:
        """Each level's residual and the hard rows' largest violation at ``dq`` (nv,)."""
        h = self.hierarchy()
        return Evaluation(level_residuals(h, dq), metrics.violation(h.G, h.h, dq))

    def primary_error(self) -> float:
        """Norm of the first task's error (level 1, entry 1) at the current step."""
        if not self._fresh:
            self.configuration.update()
            self._fresh = True
        task = self.levels[0][0]
        return float(np.linalg.norm(task.compute_error(self.configuration)))

    def advance(self, dq: np.ndarray) -> None:
        """``q <- q (+) dq`` (``mj_integratePos`` with unit time); FK waits for the next step."""
        mujoco.mj_integratePos(self.model, self.configuration.data.qpos, dq, 1.0)
        self._fresh = False
