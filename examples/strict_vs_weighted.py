"""Strict priorities against weights on a humanoid: do the feet stay put?

The Unitree G1 holds both feet and its centre of mass (level 1) while both hands reach
for targets 36 cm ahead and up, a little further than it can reach standing (level 2),
posture last. diffik solves the levels strictly; ``mink.solve_ik`` gets the same tasks
weighted (``Stack.weighted``: feet, CoM and hands weigh 1, the posture less). Weighted,
the hands pull the feet along, whatever the posture's weight.

    python examples/strict_vs_weighted.py              # figure + two-pane video
    python examples/strict_vs_weighted.py --viewer     # then replay both in the viewer
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

import _common
import mink
import numpy as np

import diffik

NAME = "strict_vs_weighted"
DT = 0.01  # control period [s]
REACH = np.array([0.3, 0.0, 0.2])  # each hand's target, from its start [m]
GAIN = 0.1  # the hand tasks' gain (fraction of the error closed per step)
POSTURE_COSTS = (1e-1, 1e-2, 1e-3)  # mink's posture weight, relative to the tasks


def simulate(model: Any, stack: diffik.Stack, solve: Callable[[Any], np.ndarray], n: int) -> dict:
    """Run ``n`` steps from the stand keyframe; foot drift and hand error at each."""
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)  # feet, CoM, hands and posture: targets where they are
    for name in stack.goals:
        stack.set_goal(name, position=_common.position(configuration, name) + REACH)
    targets = np.array([_common.position(configuration, h) + REACH for h in stack.goals])
    errors = stack.errors(configuration)
    qs, drift = [configuration.q.copy()], [0.0]
    hand: list[float] = [max(errors[h][0] for h in stack.goals)]
    for _ in range(n):
        v = solve(configuration)
        configuration.integrate_inplace(v, DT)
        errors = stack.errors(configuration)
        drift.append(max(errors[f][0] for f in stack.held if f != "com"))
        hand.append(max(errors[h][0] for h in stack.goals))
        qs.append(configuration.q.copy())
    return {
        "qs": np.array(qs),
        "drift": np.array(drift),
        "hand": np.array(hand),
        "targets": targets,
    }


def body(run: _common.Run) -> None:
    model = diffik.load_scene("unitree_g1")
    # [[feet, CoM], [hands], [posture]]; the hands close GAIN of their error a step.
    stack = diffik.make_stack(model, gain=GAIN)
    n = _common.steps(run.args, DT)

    # Strict: the levels as they are (DAQP's hierarchy; its safe fallback on a failure).
    solver = diffik.IKSolver(model, stack.levels, DT, limits=stack.limits, fallback=True)
    runs = {"diffik": simulate(model, stack, solver.solve_v, n)}
    # Weighted: the same tasks in one mink QP, at a few posture weights.
    for cost in POSTURE_COSTS:
        tasks = stack.weighted(posture_cost=cost)

        def weighted(c: Any, tasks: list = tasks) -> np.ndarray:
            return mink.solve_ik(c, tasks, DT, "daqp", limits=stack.limits)

        runs[f"mink {cost:g}"] = simulate(model, stack, weighted, n)

    run.say(f"G1, {n} steps of {DT * 1e3:g} ms, both hands reaching {REACH} m from the stand")
    run.say(f"{'':12s} {'worst foot drift':>17s} {'final hand error':>17s}")
    for label, r in runs.items():
        run.say(f"{label:12s} {r['drift'].max():15.2e} m {r['hand'][-1]:15.3f} m")
    run.figures = {
        "steps": n,
        "foot_drift": {k: float(r["drift"].max()) for k, r in runs.items()},
        "final_hand_error": {k: float(r["hand"][-1]) for k, r in runs.items()},
        "initial_hand_error": float(runs["diffik"]["hand"][0]),
    }

    import matplotlib.pyplot as plt

    t = DT * np.arange(n + 1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, r in runs.items():
        style = {"color": "k", "lw": 2.2} if label == "diffik" else {"lw": 1.4}
        ax1.semilogy(t[1:], np.maximum(r["drift"][1:], 1e-9), label=label, **style)
        ax2.plot(t, r["hand"], label=label, **style)
    ax1.set(xlabel="time [s]", ylabel="worst foot drift [m]", title="feet (level 1)")
    ax2.set(xlabel="time [s]", ylabel="worst hand error [m]", title="hands (level 2)")
    ax1.legend(title="solver (posture cost)", fontsize=8)
    ax1.grid(True, which="both", alpha=0.3)
    ax2.grid(True, alpha=0.3)
    fig.suptitle("G1 reaching: strict priorities (diffik) against weights (mink.solve_ik)")
    run.figure(fig, f"{NAME}.png")

    cam = _common.camera([0.15, 0.0, 0.7], 2.4, 135.0, -15.0)
    targets = [np.repeat(r["targets"][None], n + 1, axis=0) for r in runs.values()]
    mink_run = runs[f"mink {POSTURE_COSTS[1]:g}"]
    panes = [(model, runs["diffik"]["qs"], targets[0]), (model, mink_run["qs"], targets[0])]
    labels = ["diffik: strict levels", f"mink.solve_ik: weighted, posture {POSTURE_COSTS[1]:g}"]
    run.video(f"{NAME}.mp4", panes, DT, cam, labels=labels)
    run.show(model, runs["diffik"]["qs"], cam)
    run.show(model, mink_run["qs"], cam)


def main(argv: Sequence[str] | None = None) -> int:
    return _common.main(NAME, __doc__, body, argv, duration=1.5)


if __name__ == "__main__":
    sys.exit(main())
