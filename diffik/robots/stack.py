"""A standard stack: levels of mink tasks with their limits, goals and held tasks.

:mod:`diffik.robots.stacks` builds them; this module holds the :class:`Stack` and the
:class:`ScaledTask` view that :meth:`Stack.weighted` uses for the weighted peer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mink
import numpy as np

from ..exceptions import InvalidInput, StackMismatch
from ..tasks.frames import check_rotation
from ..validate import check_vector


class ScaledTask(mink.Task):
    """A view of a mink task with every row weight multiplied by ``factor``.

    Error, Jacobian, gain and target stay the underlying task's (a later ``set_target``
    on it shows here too); only ``cost`` is ``factor * task.cost``.
    """

    def __init__(self, task: mink.Task, factor: float):
        if not (isinstance(factor, (int, float)) and np.isfinite(factor) and factor >= 0):
            raise InvalidInput(f"the cost factor must be finite and >= 0, got {factor!r}")
        self.task, self.factor = task, float(factor)

    @property
    def cost(self) -> np.ndarray:  # type: ignore[override]
        return self.factor * np.asarray(self.task.cost)

    @property
    def gain(self) -> float:  # type: ignore[override]
        return float(self.task.gain)

    @property
    def lm_damping(self) -> float:  # type: ignore[override]
        return float(self.task.lm_damping)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return self.task.compute_error(configuration)

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self.task.compute_jacobian(configuration)


@dataclass
class Stack:
    """A standard hierarchy of mink tasks and its hard limits.

    Attributes:
        kind: ``"arm"``, ``"dual"`` or ``"humanoid"``.
        levels: the tasks, highest priority first (for :func:`diffik.solve_ik`).
        limits: the hard limits (``ConfigurationLimit``, ``VelocityLimit``, and for the
            dual arm a ``CollisionAvoidanceLimit``).
        goals: the end-effector tasks a user moves, by frame name.
        held: the tasks held at their start value (feet by site name, ``"com"``).
        posture: the last level's posture task.
        model: the model the stack was built for.
    """

    kind: str
    levels: list[list[Any]]
    limits: list[Any]
    goals: dict[str, mink.FrameTask]
    held: dict[str, Any]
    posture: mink.PostureTask
    model: Any = field(default=None, repr=False)

    def tasks(self) -> list[Any]:
        """Every task of every level, in priority order."""
        return [task for level in self.levels for task in level]

    def task_name(self, task: Any) -> str:
        """The name of a task of the stack: its frame, ``"com"`` or ``"posture"``."""
        named = {**self.goals, **self.held, "posture": self.posture}
        for name, t in named.items():
            if t is task:
                return name
        return str(getattr(task, "frame_name", type(task).__name__))

    @property
    def level_names(self) -> list[str]:
        """Each level's task names joined by ``+`` (``"left_foot+right_foot+com"``)."""
        return ["+".join(self.task_name(t) for t in level) for level in self.levels]

    def hold(self, configuration: mink.Configuration) -> None:
        """Set every task's target to its current value at ``configuration``.

        Feet, CoM, goals and posture then ask for no motion: every level's residual is
        zero until a goal moves.
        """
        self._check(configuration)
        for task in self.tasks():
            if hasattr(task, "set_target_from_configuration"):
                task.set_target_from_configuration(configuration)

    def set_goal(self, name: str, position: Any = None, orientation: Any = None) -> mink.FrameTask:
        """Move goal ``name`` to ``position`` (3,) [m] and/or ``orientation`` (3, 3).

        What is not given keeps the goal's current target (call :meth:`hold` first). A
        position-only goal (orientation cost 0, a humanoid's hands) keeps the orientation
        in its target but does not track it, so a pose from :meth:`goal_poses` can be
        handed back whole.

        Raises:
            StackMismatch: no goal ``name``. InvalidInput: bad position or rotation, or
                the goal has no target yet to keep a part of.
        """
        task = self.goals.get(name)
        if task is None:
            raise StackMismatch(
                f"unknown goal {name!r}: the {self.kind} stack's goals are {', '.join(self.goals)}"
            )
        current = task.transform_target_to_world
        if current is None and (position is None or orientation is None):
            raise InvalidInput(
                f"goal {name!r} has no target yet: call stack.hold(configuration) first, "
                "or give both position and orientation"
            )
        if position is not None:
            p = check_vector(position, "position", 3)
        else:
            assert current is not None
            p = current.translation()
        if orientation is not None:
            rot = mink.SO3.from_matrix(check_rotation(orientation))
        else:
            assert current is not None
            rot = current.rotation()
        task.set_target(mink.SE3.from_rotation_and_translation(rot, np.array(p, dtype=float)))
        return task

    def goal_poses(self, configuration: mink.Configuration) -> dict[str, tuple[Any, Any]]:
        """Every goal frame's pose at ``configuration``, by name: ``(position (3,) [m],
        rotation (3, 3))``, copies. Goals that a loop can reach: the poses of a
        configuration with moved joints, handed back to :meth:`set_goal`."""
        self._check(configuration)
        out = {}
        for name, task in self.goals.items():
            pose = configuration.get_transform_frame_to_world(task.frame_name, task.frame_type)
            out[name] = (pose.translation().copy(), pose.rotation().as_matrix().copy())
        return out

    def errors(self, configuration: mink.Configuration) -> dict[str, tuple[float, float | None]]:
        """Distance of every goal and held task from its target, by name.

        Returns:
            ``name -> (position error [m], orientation error [rad] or None)``: world
            distance of the frame (or CoM) to its target, and the angle of the relative
            rotation for tasks that weigh orientation (None for the CoM and for
            position-only tasks).
        """
        self._check(configuration)
        out: dict[str, tuple[float, float | None]] = {}
        for name, task in {**self.held, **self.goals}.items():
            if isinstance(task, mink.ComTask):
                com = configuration.data.subtree_com[1]
                out[name] = (float(np.linalg.norm(com - task.target_com)), None)
                continue
            target = task.transform_target_to_world
            if target is None:
                raise InvalidInput(f"task {name!r} has no target: call stack.hold first")
            pose = configuration.get_transform_frame_to_world(task.frame_name, task.frame_type)
            dist = float(np.linalg.norm(pose.translation() - target.translation()))
            weighs_rotation = bool(np.any(np.asarray(task.cost)[3:] > 0))
            rot = (target.rotation().inverse() @ pose.rotation()).log() if weighs_rotation else None
            out[name] = (dist, None if rot is None else float(np.linalg.norm(rot)))
        return out

    def weighted(self, posture_cost: float = 1e-2) -> list[Any]:
        """The same tasks flattened for ``mink.solve_ik`` (the weighted peer).

        mink minimizes ``sum_i |cost_i (J_i dq + gain_i e_i)|^2`` over all tasks. Levels
        map to costs as follows: every task above the posture keeps its own cost (1 per
        row for the stacks' frame and CoM tasks, 0 on orientation rows of position-only
        tasks), so levels 1 and 2 weigh the same and only the posture is weighted down,
        by ``posture_cost`` (a :class:`ScaledTask` view of :attr:`posture`, whose target
        follows the posture's). The priority of level 1 over level 2 is exactly what the
        weighted problem loses.

        Args:
            posture_cost: factor on the posture's cost, finite and >= 0.

        Returns:
            A flat list of tasks: the same objects as in :attr:`levels` except the posture.
        """
        flat = [t for t in self.tasks() if t is not self.posture]
        return [*flat, ScaledTask(self.posture, posture_cost)]

    def _check(self, configuration: Any) -> None:
        if not isinstance(configuration, mink.Configuration):
            raise InvalidInput(
                f"configuration must be a mink.Configuration, got {type(configuration).__name__}"
            )
        if self.model is not None and configuration.model is not self.model:
            raise InvalidInput(
                f"the configuration's model (nq {configuration.model.nq}) is not the model "
                f"the {self.kind} stack was built for (nq {self.model.nq})"
            )
