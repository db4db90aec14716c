r"""Real-robot scenarios: the four Menagerie robots with diffik's standard stacks, against mink.

Each scenario is a closed-loop kinematic run (dt :data:`DT` = 0.01 s) of the robot's
standard stack (:func:`diffik.make_stack`) from its home keyframe, through
:data:`GOALS` random reachable goals of :data:`STEPS_PER_GOAL` steps each, the goals
seeded by the run index so every method of a run sees the same goals:

================  ===========  ===================================================================
robot             stack        goals
================  ===========  ===================================================================
unitree_g1        humanoid     feet + CoM held / both palms / posture; each palm's target the
                               stand pose's plus a random offset of norm up to 12 cm
unitree_h1        humanoid     the same with the wrists
kuka_iiwa_14      arm          attachment_site pose / posture; the pose of FK of a random
                               in-range configuration near home
aloha             dual         left gripper pose / right gripper pose / posture, with
                               ``StepCollisionAvoidanceLimit``; both poses from one random
                               configuration near ``neutral_pose``
================  ===========  ===================================================================

"Near home": every hinge and slide joint of home plus ``U(-0.5, 0.5)`` [rad or m, times the
joint's range width for slides], clipped to 90 % of its range (:func:`random_configuration`).

A goal is **reached** when, at the last state of its segment, every goal frame is within
:data:`POSITION_TOL` of its target position and (arm, dual arm) :data:`ORIENTATION_TOL` of its
orientation; on a humanoid it counts only if, over the whole segment, the feet and the CoM
stayed within :data:`HELD_TOL` (2 mm) of where they started (:class:`RobotEpisode`).

The methods (:func:`robot_method_keys`): the weighted peer ``("mink-stack", "daqp")`` first
(every ratio of these scenarios is to it, same run and worker), then diffik's tight backends
through :class:`diffik.IKSolver`. The peer is ``mink.solve_ik`` on
``stack.weighted(posture_cost=1e-2)`` with the stack's limits: the tasks of levels 1 and 2 at
their own cost, the posture at 1e-2 -- the stack's semantics, not the ``weight**k`` of the
generic ``mink-<w>`` methods (:class:`MinkStack`).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import DiffIKError
from ..robots.stack import Stack
from ..robots.stacks import home_qpos, make_stack
from ..scenes import load_scene
from ..solve.api import solve_hierarchy
from .episode import MujocoEpisode
from .protocol import Scenario

__all__ = [
    "DT",
    "GOALS",
    "HELD_TOL",
    "MINK_STACK",
    "ORIENTATION_TOL",
    "POSITION_TOL",
    "ROBOTS",
    "SOLVE_IK",
    "FunctionalSolveIK",
    "MinkStack",
    "RobotEpisode",
    "random_configuration",
    "robot_method_keys",
    "robot_scenarios",
    "unavailable",
]

#: Control period of the robot scenarios [s].
DT = 0.01
#: Goals per episode and control steps per goal (``--quick`` runs the first goal only, once,
#: and only when the scenario is named: a plain ``--quick`` sweep leaves the robots out).
GOALS = 3
STEPS_PER_GOAL = 60
#: A goal is reached within these: frame position [m], orientation angle [rad].
POSITION_TOL = 2e-3
ORIENTATION_TOL = 1e-2
#: On a humanoid, feet and CoM must stay within this of their start [m].
HELD_TOL = 2e-3
#: Every REFERENCE_EVERY-th step the method's step is compared, untimed, with quadprog's
#: and pyqpmad's cascades on the same rows where the two agree to REFERENCE_AGREE [rad]
#: (they are good to about 1e-10 on unitree_g1, their regularization's floor, 1e-17 on
#: the others): ``reference_gap`` is the largest ``|dq - dq_ref|_inf`` [rad] to the nearer
#: (:meth:`RobotEpisode.score_step`). For mink's weighted step it is how far the weights
#: put it from the strict optimum.
REFERENCES = ("quadprog", "pyqpmad")
REFERENCE_EVERY = 4
REFERENCE_AGREE = 1e-10
#: Largest hand offset of a humanoid goal [m]; joint spread of the arm goals [rad].
HAND_OFFSET = 0.12
JOINT_SPREAD = 0.5
#: The weighted peer's key and its posture cost.
MINK_STACK = ("mink-stack", "daqp")
#: The functional call a mink user swaps in first, with its defaults (solver hdaqp).
SOLVE_IK = ("solve_ik", "hdaqp")
POSTURE_COST = 1e-2
#: Robot -> stack kind (the scenario is named ``robot-<robot>``).
ROBOTS: dict[str, str] = {
    "unitree_g1": "humanoid",
    "unitree_h1": "humanoid",
    "kuka_iiwa_14": "arm",
    "aloha": "dual",
}


@functools.cache
def _load(robot: str) -> mujoco.MjModel | str:
    try:
        return load_scene(robot)
    except DiffIKError as exc:
        return f"{type(exc).__name__}: {exc}".replace("\n", " ")


def unavailable(robot: str) -> str | None:
    """Why the Menagerie robot cannot be loaded here (one line), or None if it can."""
    found = _load(robot)
    return found if isinstance(found, str) else None


def _model(robot: str) -> mujoco.MjModel:
    found = _load(robot)
    if isinstance(found, str):
        raise DiffIKError(f"robot scenario {robot!r} is not available: {found}")
    return found


def random_configuration(
    model: mujoco.MjModel, home: np.ndarray, rng: np.random.Generator, spread: float
) -> np.ndarray:
    """``home`` (nq,) with each limited hinge/slide joint moved by ``U(-spread, spread)``.

    Slides move by the spread times their range width; each joint is clipped to the middle
    90 % of its range. Free and ball joints keep their home value.
    """
    q = np.array(home, dtype=float)
    for j in range(model.njnt):
        kind = int(model.jnt_type[j])
        if kind not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            continue
        adr = int(model.jnt_qposadr[j])
        lo, hi = (float(x) for x in model.jnt_range[j])
        width = hi - lo if model.jnt_limited[j] else 2.0
        step = spread * (width if kind == int(mujoco.mjtJoint.mjJNT_SLIDE) else 1.0)
        value = q[adr] + rng.uniform(-step, step)
        if model.jnt_limited[j]:
            margin = 0.05 * width
            value = min(max(value, lo + margin), hi - margin)
        q[adr] = value
    return q


class RobotEpisode(MujocoEpisode):
    """A real-robot episode: the stack's levels and limits, goals changing every segment.

    Beyond :class:`MujocoEpisode` it keeps score, untimed: the held tasks' drift (feet and
    CoM, position error from their start) at every step, and whether each goal was reached
    at the end of its segment. :meth:`summary` returns the extra CSV columns.

    Args:
        stack: the robot's standard stack (its levels and limits are the episode's).
        q0: start configuration (nq,).
        goals: per goal, ``{frame: (position (3,), rotation (3, 3) or None)}``.
        steps_per_goal: control steps of each goal's segment.
    """

    def __init__(
        self,
        stack: Stack,
        q0: np.ndarray,
        goals: list[dict[str, tuple[np.ndarray, np.ndarray | None]]],
        steps_per_goal: int,
    ):
        self.stack = stack
        self.goals = goals
        self.steps_per_goal = int(steps_per_goal)
        super().__init__(stack.model, q0, stack.levels, stack.limits, DT, self._schedule)
        stack.hold(self.configuration)
        self._k = 0
        self._scored: list[bool] = []
        self._segment_drift = 0.0
        self.held_drift = 0.0
        self.reference_gap = math.nan
        self.reference_steps = 0

    def _schedule(self, k: int, t: float) -> None:
        self._k = k
        if k % self.steps_per_goal == 0:
            goal = self.goals[min(k // self.steps_per_goal, len(self.goals) - 1)]
            for name, (position, rotation) in goal.items():
                self.stack.set_goal(name, position=position, orientation=rotation)

    def goal_errors(self, index: int) -> dict[str, tuple[float, float | None]]:
        """Goal ``index``'s frames at the current state: ``name -> (position error [m],
        orientation error [rad] or None for a position-only goal)``, against the stored goal
        (the stack's targets may already show the next goal)."""
        out: dict[str, tuple[float, float | None]] = {}
        for name, (position, rotation) in self.goals[index].items():
            task = self.stack.goals[name]
            pose = self.configuration.get_transform_frame_to_world(name, task.frame_type)
            dist = float(np.linalg.norm(pose.translation() - position))
            angle = None
            if rotation is not None:
                relative = mink.SO3.from_matrix(rotation).inverse() @ pose.rotation()
                angle = float(np.linalg.norm(relative.log()))
            out[name] = (dist, angle)
        return out

    def score_step(self, dq: np.ndarray) -> None:
        """Every :data:`REFERENCE_EVERY`-th step: ``dq`` against the reference cascades on
        this step's rows (:data:`REFERENCES`), where they agree (:data:`REFERENCE_AGREE`);
        untimed. A reference that fails leaves the step out."""
        if self._k % REFERENCE_EVERY:
            return
        rows = self.hierarchy()
        try:
            refs = [solve_hierarchy(rows, s, fallback=False).dq for s in REFERENCES]
        except DiffIKError:
            return
        if float(np.max(np.abs(refs[0] - refs[1]))) > REFERENCE_AGREE:
            return
        gap = min(float(np.max(np.abs(dq - ref))) for ref in refs)
        self.reference_steps += 1
        self.reference_gap = gap if math.isnan(self.reference_gap) else max(self.reference_gap, gap)

    def _goal_reached(self, index: int) -> bool:
        for dist, angle in self.goal_errors(index).values():
            if dist > POSITION_TOL or (angle is not None and angle > ORIENTATION_TOL):
                return False
        return True

    def _drift(self) -> float:
        if not self.stack.held:
            return 0.0
        errors = self.stack.errors(self.configuration)
        return max(errors[name][0] for name in self.stack.held)

    def _score(self) -> None:
        """At the current state (fresh FK): the drift, and the goal whose segment just ended."""
        drift = self._drift()
        k = self._k
        if k > 0 and k % self.steps_per_goal == 0 and len(self._scored) < k // self.steps_per_goal:
            self._close(k // self.steps_per_goal - 1)
        self._segment_drift = max(self._segment_drift, drift)
        self.held_drift = max(self.held_drift, drift)

    def _close(self, index: int) -> None:
        ok = self._goal_reached(index) and self._segment_drift <= HELD_TOL
        self._scored.append(ok)
        self._segment_drift = self._drift()

    def primary_error(self) -> float:
        """Largest position error [m] of the current goal's frames (scores the step, untimed)."""
        if not self._fresh:
            self.configuration.update()
            self._fresh = True
        self._score()
        index = min(self._k // self.steps_per_goal, len(self.goals) - 1)
        return max(dist for dist, _ in self.goal_errors(index).values())

    def summary(self) -> dict[str, float]:
        """``goal_success`` (fraction of goals reached), ``held_drift`` [m] (NaN: no feet)
        and ``reference_gap`` [rad] (NaN: no step compared, :meth:`score_step`).

        Scores the final state as the end of the last goal's segment.
        """
        self.configuration.update()
        self._fresh = True
        drift = self._drift()
        self._segment_drift = max(self._segment_drift, drift)
        self.held_drift = max(self.held_drift, drift)
        segments = max(1, math.ceil((self._k + 1) / self.steps_per_goal))
        while len(self._scored) < min(segments, len(self.goals)):
            self._close(len(self._scored))
        success = float(np.mean(self._scored)) if self._scored else math.nan
        held = self.held_drift if self.stack.held else math.nan
        return {"goal_success": success, "held_drift": held, "reference_gap": self.reference_gap}


def _goals(
    robot: str, stack: Stack, home: np.ndarray, run: int, count: int
) -> list[dict[str, tuple[np.ndarray, np.ndarray | None]]]:
    """``count`` goals of run ``run`` (seeded by it): see the module docstring."""
    model = stack.model
    rng = np.random.default_rng(5000 + run)
    data = mujoco.MjData(model)
    goals: list[dict[str, tuple[np.ndarray, np.ndarray | None]]] = []
    for _ in range(count):
        if stack.kind == "humanoid":
            data.qpos[:] = home
            mujoco.mj_kinematics(model, data)
            goal: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
            for name in stack.goals:
                direction = rng.normal(size=3)
                direction /= np.linalg.norm(direction)
                offset = direction * HAND_OFFSET * rng.uniform(0.0, 1.0)
                goal[name] = (np.array(data.site(name).xpos) + offset, None)
        else:
            data.qpos[:] = random_configuration(model, home, rng, JOINT_SPREAD)
            mujoco.mj_kinematics(model, data)
            goal = {}
            for name, task in stack.goals.items():
                if task.frame_type == "site":
                    frame = data.site(name)
                else:
                    frame = data.body(name)
                goal[name] = (np.array(frame.xpos), np.array(frame.xmat).reshape(3, 3))
        goals.append(goal)
    return goals


def _build(robot: str) -> Any:
    def build(run: int) -> RobotEpisode:
        model = _model(robot)
        stack = make_stack(model, ROBOTS[robot])
        home = home_qpos(model)
        return RobotEpisode(stack, home, _goals(robot, stack, home, run, GOALS), STEPS_PER_GOAL)

    return build


def robot_scenarios() -> list[Scenario]:
    """The four ``robot-<name>`` scenarios (``tags`` hold ``"robot"`` and the stack kind)."""
    out = []
    for robot, kind in ROBOTS.items():
        levels = 2 if kind == "arm" else 3
        out.append(
            Scenario(
                f"robot-{robot}",
                f"Menagerie {robot}, {kind} stack, {GOALS} random reachable goals, dt {DT} s",
                robot,
                _build(robot),
                GOALS * STEPS_PER_GOAL,
                STEPS_PER_GOAL,
                runs=5,
                quick_runs=1,
                tags=frozenset({"robot", kind}),
                nlevels=levels,
                group="robots",
            )
        )
    return out


def robot_method_keys(quick: bool = False) -> list[tuple[str, str]]:
    """The peer first (the ratios' reference), then hdaqp and the daqp cascade, then (full)
    the functional ``diffik.solve_ik`` with its defaults (:class:`FunctionalSolveIK`) and
    every other tight backend but the closed form (it cannot take the limits)."""
    from ..solve.registry import tight_solvers

    keys = [MINK_STACK, ("hdaqp", "hdaqp"), ("cascade", "daqp")]
    if not quick:
        keys.append(SOLVE_IK)
        keys += [
            ("cascade", s) for s in tight_solvers() if s not in ("closed-form", "hdaqp", "daqp")
        ]
    return keys


class MinkStack:
    """The peer: ``mink.solve_ik`` on ``episode.stack.weighted(posture_cost=1e-2)``, daqp.

    Same tasks (levels 1 and 2 at their own cost, posture at 1e-2), same limits. Level 1
    alone (for the drift) is ``mink.solve_ik`` on level 1's tasks with the same limits.
    """

    uses_configuration = True

    def __init__(self, solver: str = "daqp"):
        self.method, self.solver = MINK_STACK[0], solver

    def prepare(self, episode: RobotEpisode) -> None:
        self._tasks = episode.stack.weighted(posture_cost=POSTURE_COST)
        self._primary = list(episode.levels[0])
        self._limits = list(episode.limits)

    def _solve(self, episode: RobotEpisode, tasks: list[Any]) -> np.ndarray:
        v = mink.solve_ik(
            episode.configuration, tasks, episode.dt, self.solver, limits=self._limits
        )
        return np.asarray(v) * episode.dt

    def step(self, episode: RobotEpisode) -> np.ndarray:
        return self._solve(episode, self._tasks)

    def step_primary(self, episode: RobotEpisode) -> np.ndarray:
        return self._solve(episode, self._primary)


class FunctionalSolveIK:
    """``diffik.solve_ik(configuration, levels, dt, limits=limits)`` each step, its defaults.

    No solver object is kept between steps (the functional call a mink user swaps in for
    ``mink.solve_ik``); level 1 alone is the same call on level 1.
    """

    uses_configuration = True
    method, solver = SOLVE_IK

    def prepare(self, episode: RobotEpisode) -> None:
        self._limits = list(episode.limits)

    def _solve(self, episode: RobotEpisode, levels: list[list[Any]]) -> np.ndarray:
        from ..solve.api import solve_ik

        v = solve_ik(episode.configuration, levels, episode.dt, limits=self._limits)
        return np.asarray(v) * episode.dt

    def step(self, episode: RobotEpisode) -> np.ndarray:
        return self._solve(episode, episode.levels)

    def step_primary(self, episode: RobotEpisode) -> np.ndarray:
        return self._solve(episode, episode.levels[:1])
