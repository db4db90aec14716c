r"""Standard stacks for the three kinds of robot: an arm, a dual arm, a humanoid.

A :class:`Stack` is a hierarchy of mink tasks (``levels``, highest priority first) with
its hard ``limits``, ready for :func:`diffik.solve_ik`, :class:`diffik.IKSolver` or
:class:`diffik.Controller`; the same tasks weighted for ``mink.solve_ik`` come from
:meth:`Stack.weighted`. Every level is a mink task (``FrameTask``, ``ComTask``,
``PostureTask``); positions are metres, angles radians.

- :func:`arm_stack`: level 1 the end-effector pose (6-D ``FrameTask``), level 2 posture.
- :func:`dual_arm_stack`: level 1 one gripper's pose, level 2 the other's, level 3
  posture; a collision-avoidance limit keeps the two arms apart.
- :func:`humanoid_stack`: level 1 both feet (6-D each) and the centre of mass held,
  level 2 the hands' positions, level 3 posture of the actuated joints (the floating
  base is free: zero posture cost on the free joint's 6 dofs).

Every stack has ``mink.ConfigurationLimit(model)`` and ``mink.VelocityLimit`` on every
named hinge and slide joint: ``vmax`` [rad/s, m/s for slides] when given, else the
scene's ``diffik_vmax`` numeric (diffik's own scenes), else :data:`VMAX`.
:func:`stack_kind` chooses the kind from the model, :func:`make_stack` builds it, and
:func:`home_configuration` starts at the model's home keyframe. A stack that does not
fit the model raises :class:`diffik.StackMismatch` naming what was looked for.

Example::

    model = mujoco_menagerie.get("unitree_g1").model("scene")
    stack = diffik.make_stack(model)              # "humanoid": feet+CoM, hands, posture
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)                     # every target at its current value
    stack.set_goal("left_palm", position=[0.3, 0.2, 0.9])
    v = diffik.solve_ik(configuration, stack.levels, 0.01, limits=stack.limits)
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput, StackMismatch
from ..scenes import has_velocity_limits, velocity_limit
from ..tasks.inequality import StepCollisionAvoidanceLimit
from ..validate import check_gain
from .stack import ScaledTask, Stack
from .stack_frames import (
    EE_NAMES,
    FOOT_WORDS,
    HAND_WORDS,
    arm_roots,
    check_model,
    default_frame,
    frame_body,
    frame_type,
    grippers,
    home_configuration,
    home_qpos,
    is_end_effector,
    side_pair,
    site_names,
    stack_kind,
    subtree_geoms,
    two_names,
)

__all__ = [
    "DETECTION_DISTANCE",
    "KINDS",
    "MIN_DISTANCE",
    "VMAX",
    "ScaledTask",
    "Stack",
    "arm_stack",
    "default_frame",
    "dual_arm_stack",
    "home_configuration",
    "home_qpos",
    "humanoid_stack",
    "make_stack",
    "stack_kind",
    "stack_limits",
]

#: Stack kinds, as :func:`stack_kind` names them.
KINDS = ("arm", "dual", "humanoid")
#: Default joint velocity limit of every stack [rad/s] (m/s for slide joints).
VMAX = 3.0
#: The dual stack's collision limit: minimum distance kept between the arms [m] and the
#: distance at which a pair of geoms starts to be watched [m].
MIN_DISTANCE = 0.01
DETECTION_DISTANCE = 0.05

_HINGE_SLIDE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


# Limits and posture. ---------------------------------------------------------------------


def stack_limits(model: mujoco.MjModel, vmax: float | None = None) -> list[Any]:
    """``[ConfigurationLimit, VelocityLimit]`` of the stacks.

    Args:
        model: the model.
        vmax: velocity limit of every named hinge and slide joint [rad/s or m/s]; None:
            the scene's ``diffik_vmax`` numeric when it has one, else :data:`VMAX`.
    """
    check_model(model)
    limits: list[Any] = [mink.ConfigurationLimit(model)]
    if vmax is None and has_velocity_limits(model):
        limits.append(velocity_limit(model))
        return limits
    value = VMAX if vmax is None else vmax
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise InvalidInput(f"vmax must be positive and finite [rad/s], got {vmax!r}")
    joints = {
        model.joint(j).name: float(value)
        for j in range(model.njnt)
        if int(model.jnt_type[j]) in _HINGE_SLIDE and model.joint(j).name
    }
    if joints:
        limits.append(mink.VelocityLimit(model, joints))
    return limits


def _posture(model: mujoco.MjModel) -> mink.PostureTask:
    """Posture of every dof but the free joints' (cost 0 there: the floating base free)."""
    cost = np.ones(model.nv)
    for j in np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
        adr = int(model.jnt_dofadr[j])
        cost[adr : adr + 6] = 0.0
    return mink.PostureTask(model, cost=cost)


def _frame_task(
    model: mujoco.MjModel, name: str, role: str, gain: float, orientation_cost: float = 1.0
) -> mink.FrameTask:
    kind = frame_type(model, name, role)
    return mink.FrameTask(name, kind, 1.0, orientation_cost, gain=gain)


def _gain(gain: float) -> float:
    return float(check_gain(gain))


# The stacks. -----------------------------------------------------------------------------


def arm_stack(
    model: mujoco.MjModel,
    frame: str | None = None,
    *,
    vmax: float | None = None,
    gain: float = 1.0,
    orientation_cost: float = 1.0,
) -> Stack:
    """Level 1 the end-effector pose (6-D ``FrameTask``), level 2 posture.

    Args:
        model: the model.
        frame: the end-effector site or body; default :func:`default_frame`.
        vmax: joint velocity limit (see :func:`stack_limits`).
        gain: the end-effector task's gain in [0, 1] (mink's per-step gain).
        orientation_cost: weight of its orientation rows (0: position only).

    Raises:
        StackMismatch: unknown ``frame``, or no end effector to choose.
    """
    check_model(model)
    name = frame if frame is not None else default_frame(model)[0]
    ee = _frame_task(model, name, "arm stack", _gain(gain), orientation_cost)
    posture = _posture(model)
    return Stack(
        "arm", [[ee], [posture]], stack_limits(model, vmax), {name: ee}, {}, posture, model
    )


def dual_arm_stack(
    model: mujoco.MjModel,
    frames: Sequence[str] | str | None = None,
    *,
    vmax: float | None = None,
    gain: float = 1.0,
    collision: bool = True,
    min_distance: float = MIN_DISTANCE,
    detection_distance: float = DETECTION_DISTANCE,
) -> Stack:
    """Level 1 one gripper's pose, level 2 the other's (6-D each), level 3 posture.

    The arms are found from the two frames: each arm is the subtree below the frames'
    lowest common ancestor (ALOHA: ``left/base_link`` and ``right/base_link``). The hard
    limit :class:`diffik.StepCollisionAvoidanceLimit` (mink's collision avoidance, its
    bound written for the step: one step closes at most a fraction of the margin above
    ``min_distance``) watches every pair of collidable geoms (``contype`` or
    ``conaffinity`` non-zero) of one arm against the other.

    Args:
        model: the model.
        frames: the two grippers (sites or bodies), level 1 first, as a sequence or
            ``"a,b"``; default the first two end-effector sites on different arms (see
            :func:`stack_kind`), in model order.
        vmax: joint velocity limit (see :func:`stack_limits`).
        gain: the gripper tasks' gain in [0, 1].
        collision: add the collision limit.
        min_distance: distance the arms keep [m].
        detection_distance: distance at which a geom pair becomes a constraint [m].

    Raises:
        StackMismatch: fewer than two grippers, an unknown frame, or both frames on one arm.
    """
    check_model(model)
    if frames is None:
        found = grippers(model)
        if found is None:
            ees = [s for s in site_names(model) if is_end_effector(s)]
            raise StackMismatch(
                "dual stack: looked for two end-effector sites on different arms (names "
                f"ending in {'/'.join(EE_NAMES)} or *_gripper, e.g. left/gripper, "
                f"right/gripper), found {len(ees)}: {', '.join(ees) or '(none)'} "
                "(use the arm stack, or pass frames=(a, b))"
            )
        frames = found
    first, second = two_names(frames, "dual stack")
    tasks = [_frame_task(model, f, "dual stack", _gain(gain)) for f in (first, second)]
    bodies = [
        frame_body(model, f, t.frame_type) for f, t in zip((first, second), tasks, strict=True)
    ]
    roots = arm_roots(model, bodies[0], bodies[1])
    if roots is None:
        raise StackMismatch(
            f"dual stack: {first!r} and {second!r} are on the same arm (one is below the "
            "other): expected two grippers on different arms"
        )
    limits = stack_limits(model, vmax)
    if collision:
        pairs = [(subtree_geoms(model, roots[0]), subtree_geoms(model, roots[1]))]
        limits.append(
            StepCollisionAvoidanceLimit(
                model,
                pairs,
                minimum_distance_from_collisions=min_distance,
                collision_detection_distance=detection_distance,
            )
        )
    posture = _posture(model)
    levels: list[list[Any]] = [[tasks[0]], [tasks[1]], [posture]]
    return Stack("dual", levels, limits, {first: tasks[0], second: tasks[1]}, {}, posture, model)


def humanoid_stack(
    model: mujoco.MjModel,
    feet: Sequence[str] | str | None = None,
    hands: Sequence[str] | str | None = None,
    *,
    vmax: float | None = None,
    gain: float = 1.0,
) -> Stack:
    """Level 1 both feet (6-D each) and the CoM held, level 2 the hands' positions,
    level 3 posture of the actuated joints (cost 0 on the free joint: the base is free).

    ``held`` holds ``{left foot, right foot, "com"}`` (gain 1, dead-beat: any drift is
    corrected at the next step); ``goals`` the hands (position only,
    ``orientation_cost=0``).

    Args:
        model: the model (a floating base: a free joint).
        feet: the two foot sites or bodies; default a left/right pair of sites whose names
            contain ``foot`` (then ``sole``, ``ankle``).
        hands: the two hand sites or bodies; default a left/right pair with ``palm``
            (then ``hand``, ``wrist``, ``gripper``).
        vmax: joint velocity limit (see :func:`stack_limits`).
        gain: the hand tasks' gain in [0, 1].

    Raises:
        StackMismatch: no feet or hands found, or an unknown frame.
    """
    check_model(model)
    foot_pair = (
        side_pair(model, FOOT_WORDS) if feet is None else two_names(feet, "humanoid stack feet")
    )
    hand_pair = (
        side_pair(model, HAND_WORDS) if hands is None else two_names(hands, "humanoid stack hands")
    )
    for pair, what, words in ((foot_pair, "feet", FOOT_WORDS), (hand_pair, "hands", HAND_WORDS)):
        if pair is None:
            raise StackMismatch(
                f"humanoid stack: no {what}: looked for sites named left_{words[0]}/"
                f"right_{words[0]} (or any left/right pair of sites whose names contain "
                f"{', '.join(repr(w) for w in words)}); the model's sites are "
                f"{', '.join(site_names(model)) or '(none)'} (pass {what}=(left, right))"
            )
    assert foot_pair is not None and hand_pair is not None
    feet_tasks = {f: _frame_task(model, f, "humanoid stack feet", 1.0) for f in foot_pair}
    com = mink.ComTask(cost=1.0)
    hand_tasks = {
        h: _frame_task(model, h, "humanoid stack hands", _gain(gain), 0.0) for h in hand_pair
    }
    posture = _posture(model)
    held: dict[str, Any] = {**feet_tasks, "com": com}
    levels: list[list[Any]] = [[*feet_tasks.values(), com], list(hand_tasks.values()), [posture]]
    return Stack("humanoid", levels, stack_limits(model, vmax), hand_tasks, held, posture, model)


def make_stack(
    model: mujoco.MjModel,
    kind: str | None = None,
    frame: Sequence[str] | str | None = None,
    **options: Any,
) -> Stack:
    """The standard stack of ``kind`` (default :func:`stack_kind`) for ``model``.

    Args:
        model: the model.
        kind: ``"arm"``, ``"dual"`` or ``"humanoid"``, or None to choose from the model.
        frame: the goal frame(s): the arm's end effector, the dual arm's two grippers, the
            humanoid's two hands (a sequence or ``"a,b"``); None: chosen from the model.
        options: passed on: the keyword options of :func:`arm_stack`,
            :func:`dual_arm_stack` or :func:`humanoid_stack` (``vmax``, ``gain``, ...).

    Raises:
        InvalidInput: unknown ``kind``, an option that stack does not take.
        StackMismatch: the stack does not fit the model.
    """
    check_model(model)
    kind = stack_kind(model) if kind is None else kind
    builders: dict[str, Callable[..., Stack]] = {
        "arm": arm_stack,
        "dual": dual_arm_stack,
        "humanoid": humanoid_stack,
    }
    build = builders.get(kind) if isinstance(kind, str) else None
    if build is None:
        raise InvalidInput(f"unknown stack kind {kind!r}: expected one of {', '.join(KINDS)}")
    known = [
        name
        for name, p in inspect.signature(build).parameters.items()
        if p.kind is inspect.Parameter.KEYWORD_ONLY
    ]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise InvalidInput(
            f"the {kind} stack takes the options {', '.join(known)}; got {', '.join(unknown)}"
        )
    if kind == "arm":
        if frame is not None and not isinstance(frame, str):
            raise StackMismatch(f"arm stack: expected one frame name, got {frame!r}")
        return arm_stack(model, frame, **options)
    if kind == "dual":
        return dual_arm_stack(model, frame, **options)
    return humanoid_stack(model, hands=frame, **options)
