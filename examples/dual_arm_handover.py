"""Two arms meet for a handover; one gripper strictly outranks the other.

ALOHA's standard dual stack (``diffik.make_stack``): level 1 the left gripper's pose,
level 2 the right gripper's, level 3 posture, and a hard
``diffik.StepCollisionAvoidanceLimit`` (mink's, its bound on the step) between every
collidable geom of one arm and the
other's. Both grippers are sent to the same handover point between them, orientations
held: they cannot both get there. The left one does (level 1); the right one comes as
close as the collision limit lets it (level 2).

    python examples/dual_arm_handover.py
    python examples/dual_arm_handover.py --viewer
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import _common
import mujoco
import numpy as np

import diffik

NAME = "dual_arm_handover"
DT = 0.01  # control period [s]
LIFT = np.array([0.0, 0.0, 0.1])  # the handover point: midway between the grippers, up [m]


def arm_distance(model: mujoco.MjModel, data: mujoco.MjData, pairs: list) -> float:
    """The smallest distance between the two arms' watched geom pairs [m] (to 0.2 m)."""
    fromto = np.zeros(6)
    return min(mujoco.mj_geomDistance(model, data, a, b, 0.2, fromto) for a, b in pairs)


def body(run: _common.Run) -> None:
    model = diffik.load_scene("aloha")
    stack = diffik.make_stack(model, gain=0.1)  # [[left/gripper], [right/gripper], [posture]]
    collision = stack.limits[-1]  # the CollisionAvoidanceLimit between the arms
    configuration = diffik.home_configuration(model)  # the "neutral_pose" keyframe
    stack.hold(configuration)
    first, second = stack.goals  # level 1, level 2
    meet = (_common.position(configuration, first) + _common.position(configuration, second)) / 2
    for name in (first, second):
        stack.set_goal(name, position=meet + LIFT)  # orientation: kept as it is
    solver = diffik.IKSolver(model, stack.levels, DT, limits=stack.limits, fallback=True)

    n = _common.steps(run.args, DT)
    qs, errors, distance, active = [], [], [], 0
    for _ in range(n):
        result = solver.solve(configuration)  # the velocity and a report of the step
        configuration.integrate_inplace(result.v, DT)
        active += type(collision).__name__ in result.active_limits
        e = stack.errors(configuration)
        errors.append([e[first][0], e[second][0]])
        distance.append(arm_distance(model, configuration.data, collision.geom_id_pairs))
        qs.append(configuration.q.copy())
    errors_a = np.array(errors)

    run.say(
        f"ALOHA, {n} steps of {DT * 1e3:g} ms, both grippers sent to {np.round(meet + LIFT, 3)} m"
    )
    run.say(f"  {first} (level 1)  error {errors_a[0, 0]:.3f} -> {errors_a[-1, 0]:.2e} m")
    run.say(f"  {second} (level 2) error {errors_a[0, 1]:.3f} -> {errors_a[-1, 1]:.3f} m")
    run.say(
        f"  collision limit active in {active} of {n} steps; the arms came within "
        f"{min(distance) * 1e3:.1f} mm of each other"
    )
    run.figures = {
        "steps": n,
        "first": first,
        "second": second,
        "first_error": [float(errors_a[0, 0]), float(errors_a[-1, 0])],
        "second_error": [float(errors_a[0, 1]), float(errors_a[-1, 1])],
        "min_arm_distance": float(min(distance)),
        "collision_active_steps": int(active),
    }

    import matplotlib.pyplot as plt

    t = DT * np.arange(1, n + 1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.4))
    ax1.plot(t, errors_a[:, 0], label=f"{first} (level 1)")
    ax1.plot(t, errors_a[:, 1], label=f"{second} (level 2)")
    ax1.set(xlabel="time [s]", ylabel="gripper error [m]", title="the grippers")
    ax1.legend()
    ax2.plot(t, 1e3 * np.array(distance))
    ax2.set(xlabel="time [s]", ylabel="arm distance [mm]", title="closest geoms of the two arms")
    run.figure(fig, f"{NAME}.png")
    targets = np.repeat(np.array([meet + LIFT])[None], n, axis=0)
    cam = _common.camera(meet + LIFT / 2, 1.1, 90.0, -25.0)
    run.video(f"{NAME}.mp4", [(model, np.array(qs), targets)], DT, cam)
    run.show(model, np.array(qs), cam)


def main(argv: Sequence[str] | None = None) -> int:
    return _common.main(NAME, __doc__, body, argv, duration=2.0)


if __name__ == "__main__":
    sys.exit(main())
