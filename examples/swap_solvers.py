"""One hierarchy through every installed tight solver: the same answer, different times.

The Unitree G1's standard stack (feet and CoM, then hands, then posture; nv = 43) at
its stand keyframe, the hands asked 2 cm forward, the velocity limits hard (the joint
ranges are left out: the stand keyframe has a joint on its range bound, where the
closed form refuses to be the reference). Every solver that
``diffik.solve.registry.tight_solvers()`` lists solves the same step ``--steps`` times:
the table gives how far each answer is from the closed form's (the reference where
no limit is active: none is here), the tolerance the tests hold that solver to, and
the median time of a step (build and solve).

    python examples/swap_solvers.py
    python examples/swap_solvers.py --steps 200
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import _common
import mink
import numpy as np

import diffik
import diffik.solve.registry

NAME = "swap_solvers"
DT = 0.01  # control period [s]
FORWARD = np.array([0.02, 0.0, 0.0])  # each hand's target, from where it is [m]


def body(run: _common.Run) -> None:
    model = diffik.load_scene("unitree_g1")
    stack = diffik.make_stack(model, gain=0.1)
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    for hand in stack.goals:
        stack.set_goal(hand, position=_common.position(configuration, hand) + FORWARD)

    limits = [lim for lim in stack.limits if isinstance(lim, mink.VelocityLimit)]
    answers, times = {}, {}
    for name in diffik.solve.registry.tight_solvers():
        solver = diffik.IKSolver(model, stack.levels, DT, solver=name, limits=limits)
        results = [solver.solve(configuration) for _ in range(run.args.steps)]
        answers[name] = results[-1].dq
        times[name] = float(np.median([r.solve_time for r in results]))
    reference = answers["closed-form"]
    scale = max(1.0, float(np.abs(reference).max()))

    run.say(
        f"G1 stack {' > '.join(stack.level_names)}, nv = {model.nv}, {run.args.steps} solves each"
    )
    run.say(f"  {'solver':12s} {'|dq - dq_cf|':>12s} {'tolerance':>10s}  {'step time':>10s}")
    rows: list[dict[str, Any]] = []
    for name in answers:
        spread = float(np.abs(answers[name] - reference).max()) / scale
        tol = diffik.solve.registry.tolerance(name)
        rows.append({"solver": name, "spread": spread, "tolerance": tol, "step_time": times[name]})
        run.say(f"  {name:12s} {spread:12.1e} {tol:10.0e}  {times[name] * 1e6:7.0f} us")
    run.figures = {"steps": run.args.steps, "nv": int(model.nv), "table": rows}

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.barh([r["solver"] for r in rows], [1e6 * r["step_time"] for r in rows])
    title = f"G1, 3 levels, nv = {model.nv}: one step"
    ax.set(xlabel="median step time [us] (build + solve)", title=title)
    ax.invert_yaxis()
    run.figure(fig, f"{NAME}.png")


def options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=50, help="solves per solver (default 50)")


def main(argv: Sequence[str] | None = None) -> int:
    return _common.main(NAME, __doc__, body, argv, duration=1.0, extra=options)


if __name__ == "__main__":
    sys.exit(main())
