"""A 7-dof dual arm: two Menagerie kuka_iiwa_14 side by side, IKSolver against mink.

Menagerie has no dual arm of 7-dof arms; :func:`dual_iiwa_model` makes one from two copies
of its iiwa 14 (``MjSpec.attach``, prefixes ``left/`` and ``right/``, bases 0.8 m apart),
with the standard dual stack (``diffik.make_stack(model, "dual", ...)``: the left flange's
pose, the right's, posture; ``ConfigurationLimit``, 3 rad/s ``VelocityLimit`` and the
collision avoidance between the arms). ``tests/test_dual_7dof.py`` checks every step of
these loops against the KKT conditions.

Measured here, in one process: closed loops toward :data:`GOALS` random reachable goals
(:func:`goals`), :data:`STEPS` steps each, one loop per method and round, the order of
the methods rotated between rounds:

- ``mink``: ``mink.solve_ik`` on the stack's weighted tasks (posture cost 1e-2), daqp;
- ``diffik``: a kept ``diffik.IKSolver`` (hdaqp, its defaults), ``solve_v``;
- ``diffik-no-segments`` (``--without-segments``): the same with the arms whose gripper
  leaves them a direction solved the general way, as before they were solved as segments
  (``diffik.solve.backends.separable._plan`` wrapped to give no plan for them): what the
  segments buy.

Printed: per method the median and p99 step of each round, and the median over rounds of
each round's ratio of medians to mink's. Usage::

    python benchmarks/dual_iiwa.py [--rounds 5] [--without-segments]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import mink
import mujoco
import numpy as np

import diffik

DT = 0.01
GOALS, STEPS = 3, 40
#: Largest change of every joint from the home pose for a goal [rad], and how far inside
#: its range a moved joint stays [rad].
SPREAD, MARGIN = 0.6, 0.05
SEED = 5
FRAMES = "left/attachment_site,right/attachment_site"


def dual_iiwa_model() -> tuple[mujoco.MjModel, np.ndarray]:
    """Two Menagerie iiwa 14, 0.8 m apart, and the home pose of both (``mujoco_menagerie``
    must find the robot: ``MENAGERIE_ROOT`` or its download cache)."""
    import mujoco_menagerie as mm

    spec = mujoco.MjSpec()
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # the iiwa's own
    homes = []
    for name, y in (("left", 0.4), ("right", -0.4)):
        arm = mm.get("kuka_iiwa_14").spec()
        homes.append(np.array(arm.keys[0].qpos))
        spec.attach(arm, prefix=f"{name}/", frame=spec.worldbody.add_frame(pos=[0.0, y, 0.0]))
    for key in list(spec.keys):
        spec.delete(key)
    return spec.compile(), np.concatenate(homes)


def goals(
    model: mujoco.MjModel, home: np.ndarray, stack: diffik.Stack, seed: int = SEED
) -> list[dict[str, tuple[np.ndarray, np.ndarray]]]:
    """:data:`GOALS` goals: both flanges' poses at the home pose with every joint moved by
    up to :data:`SPREAD` (kept :data:`MARGIN` inside its range)."""
    rng = np.random.default_rng(seed)
    lo, hi = model.jnt_range[:, 0] + MARGIN, model.jnt_range[:, 1] - MARGIN
    out = []
    for _ in range(GOALS):
        q = np.clip(home + rng.uniform(-SPREAD, SPREAD, model.nq), lo, hi)
        out.append(stack.goal_poses(mink.Configuration(model, q)))
    return out


def loop(method: str, model: mujoco.MjModel, home: np.ndarray, stack: diffik.Stack) -> np.ndarray:
    """The step times [s] of one pass over the goals' loops with ``method``."""
    from diffik.solve.backends import separable

    real = separable._plan

    def no_segments(patterns: Any, nv: int) -> Any:
        found = real(patterns, nv)
        return None if found is not None and found.segments else found

    separable._plan = no_segments if method == "diffik-no-segments" else real
    try:
        ik = None
        if method != "mink":
            ik = diffik.IKSolver(model, stack.levels, DT, limits=stack.limits)
        weighted = stack.weighted(1e-2)
        times = []
        for poses in goals(model, home, stack):
            configuration = mink.Configuration(model, home)
            stack.hold(configuration)
            for goal, (position, rotation) in poses.items():
                stack.set_goal(goal, position=position, orientation=rotation)
            for _ in range(STEPS):
                start = time.perf_counter()
                if ik is None:
                    v = mink.solve_ik(configuration, weighted, DT, "daqp", limits=stack.limits)
                else:
                    v = ik.solve_v(configuration)
                times.append(time.perf_counter() - start)
                configuration.integrate_inplace(v, DT)
        return np.array(times)
    finally:
        separable._plan = real


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--without-segments", action="store_true")
    args = parser.parse_args()
    model, home = dual_iiwa_model()
    stack = diffik.make_stack(model, "dual", frame=FRAMES)
    methods = ["mink", "diffik"] + (["diffik-no-segments"] if args.without_segments else [])
    results: dict[str, list[np.ndarray]] = {m: [] for m in methods}
    for r in range(args.rounds):
        for method in methods[r % len(methods) :] + methods[: r % len(methods)]:
            results[method].append(loop(method, model, home, stack))
    peer = np.array([np.median(t) for t in results["mink"]])
    for method, runs in results.items():
        medians = [np.median(t) * 1e6 for t in runs]
        p99 = [np.percentile(t, 99) * 1e6 for t in runs]
        ratio = float(np.median(np.array([np.median(t) for t in runs]) / peer))
        print(
            f"{method:20s} median {' '.join(f'{m:.0f}' for m in medians)} us, "
            f"p99 {' '.join(f'{p:.0f}' for p in p99)} us, x mink {ratio:.2f}"
        )


if __name__ == "__main__":
    main()
