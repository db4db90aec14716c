"""An arm traces a circle while a joint-range margin and the posture sit below it.

The KUKA iiwa 14's flange (``attachment_site``) follows a 10 cm circle in the y-z plane,
its orientation held (level 1, a 6-D ``mink.FrameTask``). Level 2 is a
``diffik.JointRangeTask``: an inequality task asking every joint to stay 0.1 rad inside
its range; level 3 the posture. The hard limits are the joint ranges and 3 rad/s.
For the demo joint4 (the elbow) is given a narrow range, home +- 0.3 rad: on part of the
circle the margin has to give way (level 2's residual rises, level 1 is untouched),
and on part the hard limit itself is reached (the flange then leaves the circle by a
few millimetres: a hard limit outranks every level).

    python examples/arm_circle_with_limits.py
    python examples/arm_circle_with_limits.py --viewer
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import _common
import numpy as np

import diffik

NAME = "arm_circle_with_limits"
DT = 0.01  # control period [s]
RADIUS, PERIOD = 0.1, 4.0  # the circle [m] and its period [s]
ELBOW, HALF_RANGE = "joint4", 0.3  # the joint with a narrow range: home +- 0.3 rad
MARGIN = 0.1  # the JointRangeTask's margin [rad]


def body(run: _common.Run) -> None:
    model = diffik.load_scene("kuka_iiwa_14")
    j = model.joint(ELBOW).id
    home = model.key("home").qpos[model.jnt_qposadr[j]]
    model.jnt_range[j] = [home - HALF_RANGE, home + HALF_RANGE]  # before the limits are built

    stack = diffik.arm_stack(model)  # [[flange pose], [posture]] and the hard limits
    flange = stack.levels[0][0]
    margin = diffik.JointRangeTask(model, margin=MARGIN)
    levels = [[flange], [margin], [stack.posture]]  # the margin between the two
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    start = _common.position(configuration, flange.frame_name)
    solver = diffik.IKSolver(model, levels, DT, limits=stack.limits, fallback=True)

    n = _common.steps(run.args, DT)
    qs, residuals, targets, limit_active, margin_given = [], [], [], 0, 0
    for k in range(n):
        angle = 2 * np.pi * k * DT / PERIOD
        target = start + RADIUS * np.array([0.0, np.cos(angle) - 1.0, np.sin(angle)])
        stack.set_goal(flange.frame_name, position=target)  # orientation: held
        result = solver.solve(configuration)
        configuration.integrate_inplace(result.v, DT)
        residuals.append(result.level_residuals)  # one per level [rad of step]
        limit_active += "ConfigurationLimit" in result.active_limits
        margin_given += result.level_residuals[1] > 1e-6
        targets.append(target)
        qs.append(configuration.q.copy())
    res = np.array(residuals)
    elbow = np.array(qs)[:, model.jnt_qposadr[j]]

    run.say(f"iiwa 14, {n} steps of {DT * 1e3:g} ms, circle r = {RADIUS} m, T = {PERIOD} s")
    run.say(
        f"  {ELBOW} range [{home - HALF_RANGE:.3f}, {home + HALF_RANGE:.3f}] rad, "
        f"visited [{elbow.min():.3f}, {elbow.max():.3f}]"
    )
    run.say(
        f"  joint limit active in {limit_active} of {n} steps; "
        f"margin given way in {margin_given} steps"
    )
    run.say("  worst residual per level  " + ", ".join(f"{x:.2e}" for x in res.max(axis=0)))
    run.figures = {
        "steps": n,
        "limit_active_steps": int(limit_active),
        "margin_steps": int(margin_given),
        "max_level_residuals": [float(x) for x in res.max(axis=0)],
        "median_level_residuals": [float(x) for x in np.median(res, axis=0)],
        "joint_range": [float(home - HALF_RANGE), float(home + HALF_RANGE)],
        "joint_visited": [float(elbow.min()), float(elbow.max())],
    }

    import matplotlib.pyplot as plt

    t = DT * np.arange(1, n + 1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.4))
    for k, label in enumerate(("1: flange pose", "2: joint-range margin", "3: posture")):
        ax1.semilogy(t, np.maximum(res[:, k], 1e-14), label=label)
    ax1.set(xlabel="time [s]", ylabel="level residual", title="each level's residual")
    ax1.legend(fontsize=8)
    ax2.plot(t, elbow, label=ELBOW)
    for bound in (home - HALF_RANGE, home + HALF_RANGE):
        ax2.axhline(bound, color="r", ls="--")
    for bound in (home - HALF_RANGE + MARGIN, home + HALF_RANGE - MARGIN):
        ax2.axhline(bound, color="orange", ls=":")
    ax2.set(xlabel="time [s]", ylabel="[rad]", title=f"{ELBOW}: range (red), margin (orange)")
    run.figure(fig, f"{NAME}.png")
    targets_a = np.array(targets)[:, None, :]
    cam = _common.camera(start - [0.0, RADIUS, 0.2], 1.6, 180.0, -10.0)  # along -x
    run.video(f"{NAME}.mp4", [(model, np.array(qs), targets_a)], DT, cam)
    run.show(model, np.array(qs), cam)


def main(argv: Sequence[str] | None = None) -> int:
    return _common.main(NAME, __doc__, body, argv, duration=4.0)


if __name__ == "__main__":
    sys.exit(main())
