"""From mink to diffik: the same loop, the tasks wrapped in lists.

First a mink user's loop on the KUKA iiwa 14: a ``FrameTask`` moves the flange 20 cm,
a ``PostureTask`` weighted 1e-2 keeps the arm near home, one ``mink.solve_ik`` a step.
Then the same loop with strict priorities: ``diffik.solve_ik`` takes levels,
``[[flange], [posture]]``, and drops nothing else. The posture no longer pulls the
flange off its target, whatever its cost.

    python examples/from_mink.py
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import _common
import mink
import numpy as np

import diffik

NAME = "from_mink"
DT = 0.01  # control period [s]
MOVE = np.array([0.0, 0.2, -0.1])  # the flange's target, from where it starts [m]


def mink_loop(model, n: int, strict: bool) -> tuple[np.ndarray, np.ndarray]:
    """The loop a mink user writes; ``strict`` swaps in diffik. Returns (qs, errors)."""
    # --- a mink loop -------------------------------------------------------------------
    configuration = mink.Configuration(model, model.key("home").qpos)
    flange = mink.FrameTask("attachment_site", "site", position_cost=1.0, orientation_cost=1.0)
    posture = mink.PostureTask(model, cost=1e-2)
    posture.set_target_from_configuration(configuration)
    start = configuration.get_transform_frame_to_world("attachment_site", "site")
    target = mink.SE3.from_rotation_and_translation(start.rotation(), start.translation() + MOVE)
    flange.set_target(target)
    limits = [mink.ConfigurationLimit(model)]
    qs, errors = [], []
    for _ in range(n):
        if strict:  # --- the only change: levels, highest priority first ------------
            v = diffik.solve_ik(configuration, [[flange], [posture]], DT, limits=limits)
        else:
            v = mink.solve_ik(configuration, [flange, posture], DT, "daqp", limits=limits)
        configuration.integrate_inplace(v, DT)
        pose = configuration.get_transform_frame_to_world("attachment_site", "site")
        errors.append(np.linalg.norm(pose.translation() - target.translation()))
        qs.append(configuration.q.copy())
    return np.array(qs), np.array(errors)


def body(run: _common.Run) -> None:
    model = diffik.load_scene("kuka_iiwa_14")
    n = _common.steps(run.args, DT)
    qs_mink, err_mink = mink_loop(model, n, strict=False)
    qs_diffik, err_diffik = mink_loop(model, n, strict=True)

    run.say(f"iiwa 14, {n} steps of {DT * 1e3:g} ms, flange moved by {MOVE} m")
    run.say(f"  mink.solve_ik   final flange error {err_mink[-1]:.2e} m")
    run.say(f"  diffik.solve_ik final flange error {err_diffik[-1]:.2e} m")
    run.figures = {
        "steps": n,
        "mink_final_error": float(err_mink[-1]),
        "diffik_final_error": float(err_diffik[-1]),
        "initial_error": float(np.linalg.norm(MOVE)),
    }

    import matplotlib.pyplot as plt

    t = DT * np.arange(1, n + 1)
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.semilogy(t, np.maximum(err_mink, 1e-14), label="mink.solve_ik, posture weighted 1e-2")
    ax.semilogy(t, np.maximum(err_diffik, 1e-14), label="diffik.solve_ik, posture level 2")
    ax.set(xlabel="time [s]", ylabel="flange error [m]", title="the same loop, two solvers")
    ax.legend(fontsize=8)
    run.figure(fig, f"{NAME}.png")
    cam = _common.camera([0.4, 0.0, 0.5], 1.8, 150.0, -20.0)
    panes = [(model, qs_mink, None), (model, qs_diffik, None)]
    run.video(f"{NAME}.mp4", panes, DT, cam, labels=["mink.solve_ik", "diffik.solve_ik"])
    run.show(model, qs_diffik, cam)


def main(argv: Sequence[str] | None = None) -> int:
    return _common.main(NAME, __doc__, body, argv, duration=2.0)


if __name__ == "__main__":
    sys.exit(main())
