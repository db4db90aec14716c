"""A humanoid reaches with one hand, then the other, its feet and CoM held strictly.

The Unitree G1's standard stack (``diffik.make_stack``): level 1 both feet (6-D) and
the centre of mass held where they stand, level 2 both hands' positions, level 3
posture. The left hand reaches first, then the right; the hand that is not reaching
holds its place. Prints the worst foot drift over the whole run.

    python examples/humanoid_reach.py                 # video + figure
    python examples/humanoid_reach.py --viewer        # then replay it in the viewer
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import _common
import numpy as np

import diffik

NAME = "humanoid_reach"
DT = 0.01  # control period [s]
# Each hand's target, from where it starts [m]: forward, outward, up.
REACH = {"left_palm": np.array([0.2, 0.1, 0.15]), "right_palm": np.array([0.2, -0.1, 0.15])}


def body(run: _common.Run) -> None:
    model = diffik.load_scene("unitree_g1")
    stack = diffik.make_stack(model, gain=0.1)  # hands close 10 % of their error a step
    configuration = diffik.home_configuration(model)  # the "stand" keyframe
    stack.hold(configuration)  # every target where it is now: nothing moves yet
    solver = diffik.IKSolver(model, stack.levels, DT, limits=stack.limits, fallback=True)

    n = _common.steps(run.args, DT)
    hands = list(stack.goals)  # ["left_palm", "right_palm"]
    start = {h: _common.position(configuration, h) for h in hands}
    qs, drift, com, errors = [], [], [], []
    targets = []  # each step, both hands' targets [m]
    goal = {h: start[h] for h in hands}
    for k in range(n):
        if k in (0, n // 2):  # the left hand first, the right at half time
            hand = hands[0] if k == 0 else hands[1]
            goal[hand] = start[hand] + REACH[hand]
            stack.set_goal(hand, position=goal[hand])
        v = solver.solve_v(configuration)  # (nv,) [rad/s], strictly prioritized
        configuration.integrate_inplace(v, DT)
        e = stack.errors(configuration)  # name -> (position error [m], angle or None)
        drift.append(max(e["left_foot"][0], e["right_foot"][0]))
        com.append(e["com"][0])
        errors.append([e[h][0] for h in hands])
        targets.append([goal[h] for h in hands])
        qs.append(configuration.q.copy())
    errors_a = np.array(errors)

    run.say(
        f"G1, {n} steps of {DT * 1e3:g} ms: {hands[0]}, then {hands[1]} at t = {n // 2 * DT:g} s"
    )
    run.say(f"  worst foot drift  {max(drift):.2e} m, CoM drift {max(com):.2e} m")
    run.say(
        f"  hand errors       {hands[0]} {errors_a[n // 2 - 1, 0]:.4f} m at half time, "
        f"{hands[1]} {errors_a[-1, 1]:.4f} m at the end"
    )
    run.figures = {
        "steps": n,
        "max_foot_drift": float(max(drift)),
        "max_com_drift": float(max(com)),
        "reach": {h: float(np.linalg.norm(REACH[h])) for h in hands},
        "left_error_half": float(errors_a[n // 2 - 1, 0]),
        "right_error_end": float(errors_a[-1, 1]),
    }

    import matplotlib.pyplot as plt

    t = DT * np.arange(1, n + 1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.4))
    for j, h in enumerate(hands):
        ax1.plot(t, errors_a[:, j], label=h)
    ax1.set(xlabel="time [s]", ylabel="hand error [m]", title="level 2: the hands")
    ax1.legend()
    ax2.semilogy(t, np.maximum(drift, 1e-12), label="worst foot")
    ax2.semilogy(t, np.maximum(com, 1e-12), label="CoM")
    ax2.set(xlabel="time [s]", ylabel="drift [m]", title="level 1: held")
    ax2.legend()
    run.figure(fig, f"{NAME}.png")
    cam = _common.camera([0.1, 0.0, 0.7], 2.2, 150.0, -15.0)
    run.video(f"{NAME}.mp4", [(model, np.array(qs), np.array(targets))], DT, cam)
    run.show(model, np.array(qs), cam)


def main(argv: Sequence[str] | None = None) -> int:
    return _common.main(NAME, __doc__, body, argv, duration=3.0)


if __name__ == "__main__":
    sys.exit(main())
