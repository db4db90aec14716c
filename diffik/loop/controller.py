r"""The controller of a MuJoCo loop: levels, limits, backend and control period.

Every control period ``dt`` [s] the :class:`Controller` reads ``q`` from an ``MjData``,
sets each bound task's target for the current time (:mod:`diffik.loop.trajectories`), solves
the hierarchy as :func:`diffik.solve_ik_result` does (built in place by a
:class:`diffik.IKSolver`: levels and limits checked once) and returns a
:class:`StepRecord`: the command ``v`` (nv,) [rad/s] and what the step did.

**Gains.** mink's task gains are per step: a level asks ``J dq = dt xdot - a e``. The
seed's ``a = 0.8`` is per iteration; in a loop at ``1 / dt`` Hz the same gain is a
feedback rate of ``a / dt`` (800 /s at 1 kHz), far beyond what a servo can follow.
:func:`seed_levels` therefore takes a *rate* ``lambda`` [1/s] and sets ``a = lambda dt``:
the error then decays as ``exp(-lambda t)`` whatever the control period.

**Limits.** :func:`default_limits`: the joint range (``mink.ConfigurationLimit``) and, when
the scene declares ``diffik_vmax``, the velocity limit ``|v| <= vmax``. The velocity limit
is what makes the seed's singular start ``q = 0`` safe: without it the first steps near
the singularity are huge and the arm ends pinned at its joint limits.

:class:`diffik.loop.simulation.ServoDriver` turns the command into actuator controls.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput, UnknownFrame
from ..scenes import default_limits, is_planar
from ..solve.fallback import backup_solvers
from ..solve.ik_solver import IKSolver
from ..tasks import JointTargetTask, VelocityTask
from ..validate import check_dt
from .chatter_guard import ChatterGuard
from .trajectories import JointTrajectory, TargetSample, Trajectory

#: Default control period [s]: 1 kHz, the planar scenes' physics time step, so the
#: actuated mode takes one ``mj_step`` per control step (a common joint-servo rate).
DEFAULT_DT = 1e-3
#: Default feedback rate of both seed levels [1/s]: per-step gain ``10 * dt``, a 0.1 s
#: time constant, well inside the servo bandwidth of the planar scenes.
DEFAULT_RATE = 10.0
#: The seed's clamp of the position error [m].
SEED_MAX_MOVE = 2.0
#: Frames a Controller can report: object type, MjData position and rotation arrays.
_REPORTED = {
    "site": (mujoco.mjtObj.mjOBJ_SITE, "site_xpos", "site_xmat"),
    "body": (mujoco.mjtObj.mjOBJ_BODY, "xpos", "xmat"),
}


def seed_levels(
    model: mujoco.MjModel,
    dt: float = DEFAULT_DT,
    rate: float = DEFAULT_RATE,
    frame: str = "tip",
    axes: str | None = None,
    max_move: float | None = SEED_MAX_MOVE,
    formulation: str = "seed",
) -> tuple[VelocityTask, JointTargetTask]:
    """The seed's two levels for a loop: tip task, then joint targets (targets unset).

    Args:
        model: the scene.
        dt: control period [s].
        rate: feedback rate ``lambda`` [1/s] of both levels; per-step gain ``lambda dt``.
        frame: the site the first level moves.
        axes: its rows; default ``"xy"`` on planar arms, ``"pose"`` otherwise.
        max_move: the seed's clamp of the position error [m], or None.
        formulation: ``"seed"`` or ``"masked"`` (see :class:`diffik.JointTargetTask`).

    Returns:
        ``(tip, joints)``: use ``levels = [[tip], [joints]]``. ``joints`` starts with
        ``q_des = 0`` and every joint masked.

    Raises:
        InvalidInput: ``rate`` not positive, or ``rate * dt > 1``; ``model`` not a model.
        UnknownFrame: the model has no site ``frame``.
    """
    if not isinstance(model, mujoco.MjModel):
        raise InvalidInput(f"model must be a mujoco.MjModel, got {type(model).__name__}")
    dt = check_dt(dt)
    if not (isinstance(rate, (int, float)) and np.isfinite(rate) and rate > 0):
        raise InvalidInput(f"rate must be positive and finite [1/s], got {rate!r}")
    if rate * dt > 1.0:
        raise InvalidInput(
            f"rate * dt must be at most 1 (a per-step gain), got {rate!r} * {dt!r} = {rate * dt}"
        )
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame) < 0:
        raise UnknownFrame(frame, "site", [model.site(i).name for i in range(model.nsite)])
    gain = float(rate * dt)
    axes = axes if axes is not None else ("xy" if is_planar(model) else "pose")
    tip = VelocityTask(frame, axes=axes, gain=gain, max_move=max_move)
    joints = JointTargetTask(model, np.zeros(model.nq), gain=gain, formulation=formulation)
    return tip, joints


@dataclass(frozen=True)
class StepRecord:
    """What one control step did.

    Attributes:
        t: time [s].
        q: (nq,) the configuration read from ``MjData``.
        v: (nv,) the command [rad/s].
        tip_position: (3,) the frame's world position [m].
        tip_quat: (4,) its world orientation, quaternion ``(w, x, y, z)``.
        target: the bound Cartesian target's sample at ``t``, or None.
        level_residuals: per level, see :class:`diffik.IKResult`.
        active_limits: names of the hard limits with a row active.
        solve_time: build + solve wall time [s].
        step_time: wall time of the whole step (read, targets, solve) [s].
        backend: the backend that solved it.
        fallback: the safe answer used instead of a solve, if any.
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    tip_position: np.ndarray
    tip_quat: np.ndarray
    target: TargetSample | None
    level_residuals: tuple[float, ...]
    active_limits: tuple[str, ...]
    solve_time: float
    step_time: float
    backend: str
    fallback: str | None


class Controller:
    """Strict-priority differential IK at a fixed control period.

    Args:
        model: the MuJoCo model.
        levels: levels of tasks, highest priority first (as for :func:`diffik.solve_ik`).
        dt: control period [s].
        solver: backend name (:func:`diffik.solve.registry.available_solvers`).
        limits: hard limits; default :func:`default_limits`, ``[]`` for none.
        frame: the site (or body, with ``frame_type="body"``) whose pose the records
            report.
        frame_type: ``"site"`` or ``"body"``.
        fallback: when the solver fails, command the safe answer of
            :mod:`diffik.solve.fallback` (another solver, the clipped closed form, zero
            velocity) and record which in ``StepRecord.fallback``, instead of raising
            mid-motion. On by default; ``False`` raises as :func:`diffik.solve_ik_result`;
            a sequence of solver names sets the backup solvers.
        chatter_guard: damp level 1 while the command chatters near a singularity
            (:mod:`diffik.loop.chatter_guard`); off, the loop is the bare strict hierarchy.
        options: backend options, passed to the solver.

    Raises:
        InvalidInput: ``model`` is not a MuJoCo model, ``levels`` is not a non-empty
            sequence of non-empty levels, or a bad ``dt``.
        UnknownSolver, UnknownFrame: as named.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        levels: Sequence[Sequence[Any]],
        dt: float = DEFAULT_DT,
        solver: str = "hdaqp",
        limits: Sequence[Any] | None = None,
        frame: str = "tip",
        fallback: bool | Sequence[str] = True,
        chatter_guard: bool = True,
        frame_type: str = "site",
        **options: Any,
    ):
        if not isinstance(model, mujoco.MjModel):
            raise InvalidInput(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        self.model = model
        self.dt = check_dt(dt)
        self.fallback = fallback if isinstance(fallback, bool) else backup_solvers(fallback)
        self.guard = ChatterGuard() if chatter_guard else None
        self.solver = solver
        self.options = options
        self.configuration = mink.Configuration(model)
        # The one solve path: levels, limits and solver checked once by the IKSolver, the
        # rows written in place every step, the chatter guard's damping through `prepare`.
        self.ik = IKSolver(
            model,
            levels,
            self.dt,
            solver,
            default_limits(model) if limits is None else limits,
            self.fallback,
            **options,
        )
        self.levels, self.limits = self.ik.levels, self.ik.limits
        self.frame, self.frame_type = frame, frame_type
        if frame_type not in _REPORTED:
            raise InvalidInput(f"frame_type must be 'site' or 'body', got {frame_type!r}")
        obj, self._xpos, self._xmat = _REPORTED[frame_type]
        #: The reported frame's id (a site id unless ``frame_type="body"``).
        self.site_id = mujoco.mj_name2id(model, obj, frame)
        if self.site_id < 0:
            count = model.nsite if frame_type == "site" else model.nbody
            names = [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]
            raise UnknownFrame(frame, frame_type, [n for n in names if n])
        self._cartesian: list[tuple[Any, Trajectory]] = []
        self._joint: list[tuple[Any, JointTrajectory]] = []
        self._quat = np.zeros(4)

    def reset(self) -> None:
        """Forget the step history (the chatter guard's): call before a new run."""
        if self.guard is not None:
            self.guard.reset()

    @property
    def limit_names(self) -> tuple[str, ...]:
        """Class names of the hard limits, in order."""
        return tuple(type(limit).__name__ for limit in self.limits)

    def bind(self, task: Any, trajectory: Trajectory | JointTrajectory) -> None:
        """Set ``task``'s target from ``trajectory`` at the start of every step.

        The first Cartesian trajectory bound is the one the records report as target.

        Raises:
            InvalidInput: ``trajectory`` is neither kind; ``task`` is not one of the
                controller's levels' (the binding would set a target nobody solves for);
                a Cartesian trajectory on a task other than a :class:`~diffik.VelocityTask`
                or ``mink.FrameTask``, a joint trajectory on one other than a
                :class:`~diffik.JointTargetTask` (a ``JointTarget`` on a tip task would set
                its position to the joint values), or joint targets or a mask of another
                size than the task's model.
        """
        if not any(task is t for level in self.levels for t in level):
            raise InvalidInput(
                f"cannot bind {task!r}: it is not in the controller's levels (bind one of "
                "the tasks the controller was built with)"
            )
        if isinstance(trajectory, Trajectory):
            if not isinstance(task, (VelocityTask, mink.FrameTask)):
                raise InvalidInput(
                    f"a Cartesian trajectory ({type(trajectory).__name__}) sets the target of a "
                    f"diffik.VelocityTask or a mink.FrameTask, got {task!r}"
                )
            self._cartesian.append((task, trajectory))
        elif isinstance(trajectory, JointTrajectory):
            if not isinstance(task, JointTargetTask):
                raise InvalidInput(
                    f"a joint trajectory ({type(trajectory).__name__}) sets the targets of a "
                    f"diffik.JointTargetTask, got {task!r}"
                )
            q_des, mask = trajectory.sample(0.0)
            nq, nv = task.model.nq, task.model.nv
            if q_des.shape != (nq,) or (mask is not None and mask.shape != (nv,)):
                got = f"q_des of shape {q_des.shape}" + (
                    "" if mask is None else f" and a mask of shape {mask.shape}"
                )
                raise InvalidInput(
                    f"{type(trajectory).__name__} gives {got}: expected q_des ({nq},) and a "
                    f"mask ({nv},), the sizes of {task!r}'s model"
                )
            self._joint.append((task, trajectory))
        else:
            raise InvalidInput(
                f"trajectory must be a diffik.loop.trajectories Trajectory or JointTrajectory, "
                f"got {trajectory!r}"
            )

    @property
    def target_trajectory(self) -> Trajectory | None:
        """The reported Cartesian trajectory (the first bound), or None."""
        return self._cartesian[0][1] if self._cartesian else None

    def step(self, data: mujoco.MjData, t: float | None = None) -> StepRecord:
        """One control step from the state in ``data`` at time ``t`` (default ``data.time``).

        Returns:
            The record; its ``v`` (nv,) [rad/s] is the command for the next ``dt``.
        """
        start = time.perf_counter()
        now = float(data.time if t is None else t)
        if data.qpos.shape != (self.model.nq,):
            raise InvalidInput(
                f"data.qpos has shape {data.qpos.shape}: expected ({self.model.nq},), "
                "an MjData of the controller's model"
            )
        self.configuration.update(data.qpos)
        sample = None
        for k, (task, trajectory) in enumerate(self._cartesian):
            s = trajectory.apply(task, now, self.dt)
            sample = s if k == 0 else sample
        for task, joint_trajectory in self._joint:
            joint_trajectory.apply(task, now)
        guard = self.guard
        result = self.ik.solve(
            self.configuration, self.dt, None if guard is None else guard.prepare
        )
        cdata = self.configuration.data
        if guard is not None:
            built = self.ik.hierarchy
            assert built is not None  # solve built it
            guard.observe(cdata.qpos, result.dq, built)
        mujoco.mju_mat2Quat(self._quat, getattr(cdata, self._xmat)[self.site_id])
        return StepRecord(
            t=now,
            q=cdata.qpos.copy(),
            v=result.v,
            tip_position=getattr(cdata, self._xpos)[self.site_id].copy(),
            tip_quat=self._quat.copy(),
            target=sample,
            level_residuals=result.level_residuals,
            active_limits=result.active_limits,
            solve_time=result.solve_time,
            step_time=time.perf_counter() - start,
            backend=result.backend,
            fallback=result.fallback,
        )
