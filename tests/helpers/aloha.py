"""ALOHA's arms closing in: the walk the collision-limit tests share."""

from __future__ import annotations

import mink
import mujoco
import numpy as np

import diffik

DT = 0.01


def closing_in(
    model: mujoco.MjModel,
) -> tuple[diffik.Stack, diffik.IKSolver, mink.Configuration]:
    """ALOHA's dual stack, both grippers sent 10 cm above the point between them:
    ``(stack, solver, configuration)`` at home, before the first step (dt :data:`DT`)."""
    stack = diffik.make_stack(model)
    cfg = diffik.home_configuration(model)
    stack.hold(cfg)
    first, second = stack.goals
    targets = [stack.goals[name].transform_target_to_world for name in (first, second)]
    meet = sum(t.translation() for t in targets if t is not None) / 2
    for name in (first, second):
        stack.set_goal(name, position=meet + np.array([0.0, 0.0, 0.1]))
    solver = diffik.IKSolver(model, stack.levels, DT, "hdaqp", stack.limits)
    return stack, solver, cfg
