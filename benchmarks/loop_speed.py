"""Controller time of the MuJoCo loop: 1,000 control steps of ``diffik run``'s default.

The target (issue 4): 1,000 control steps of the default run (planar3, the seed's two
levels, hdaqp, kinematic mode, 1 kHz) in under 0.5 s of controller time. Controller
time is the wall time of :meth:`diffik.Controller.step` (read ``q``, forward kinematics,
set targets, build and solve the hierarchy), summed over the steps; the simulation's own
integration is excluded and reported separately.

Everything is measured in one process, in interleaved blocks, with ``mink.solve_ik`` on
the same tasks as a weighted single QP (daqp) as the reference, so the ratios hold even
on a shared, noisy machine. Usage::

    python benchmarks/loop_speed.py [--steps 1000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import mink
import mujoco
import numpy as np

import diffik
import diffik.scenes
from diffik.loop.controller import Controller, seed_levels
from diffik.loop.simulation import simulate
from diffik.loop.trajectories import FixedTarget, JointTarget
from diffik.scenes import default_limits

TARGET_SECONDS = 0.5  # per 1,000 control steps


def make_controller(scene: str, solver: str) -> tuple[Controller, np.ndarray]:
    model = diffik.load_scene(scene)
    tip, joints = seed_levels(model)
    controller = Controller(model, [[tip], [joints]], solver=solver)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
    q0 = model.key_qpos[key].copy() if key >= 0 else np.zeros(model.nq)
    cfg = mink.Configuration(model, q0)
    site = cfg.data.site("tip")
    if diffik.scenes.is_planar(model):
        target = FixedTarget([3.0, 3.0])
    else:
        target = FixedTarget(site.xpos + np.array([0.0, 0.2, -0.1]), site.xmat.reshape(3, 3))
    controller.bind(tip, target)
    controller.bind(joints, JointTarget(q0 if key >= 0 else np.zeros(model.nq)))
    return controller, q0


def loop_seconds(scene: str, solver: str, steps: int) -> tuple[float, float, np.ndarray]:
    """(controller time, whole-loop wall time, per-step times) for ``steps`` steps."""
    controller, q0 = make_controller(scene, solver)
    start = time.perf_counter()
    log = simulate(controller, steps * controller.dt, "kinematic", q0)
    wall = time.perf_counter() - start
    return float(log.step_time.sum()), wall, log.step_time


def mink_step_seconds(scene: str, steps: int) -> np.ndarray:
    """Per-step time of the same loop with mink.solve_ik (weighted tasks, one QP)."""
    model = diffik.load_scene(scene)
    tip, joints = seed_levels(model)
    controller, q0 = make_controller(scene, "daqp")
    cfg = mink.Configuration(model, q0)
    limits = default_limits(model)
    traj = controller.target_trajectory
    assert traj is not None
    traj.apply(tip, 0.0)
    joints.set_target(q0)
    joints.cost = np.full(model.nv, 1e-2)
    out = np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        cfg.update()
        v = mink.solve_ik(cfg, [tip, joints], controller.dt, "daqp", limits=limits)
        out[k] = time.perf_counter() - t0
        cfg.integrate_inplace(v, controller.dt)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    cases = [("planar3", "hdaqp"), ("planar3", "daqp"), ("planar7", "hdaqp"), ("arm7", "hdaqp")]
    results: dict[tuple[str, str], list[tuple[float, float, np.ndarray]]] = {c: [] for c in cases}
    mink_times: dict[str, list[np.ndarray]] = {s: [] for s in ("planar3", "arm7")}
    for _ in range(args.repeats):  # interleaved blocks
        for case in cases:
            results[case].append(loop_seconds(*case, args.steps))
        for scene in mink_times:
            mink_times[scene].append(mink_step_seconds(scene, args.steps))
    print(f"{args.steps} control steps, {args.repeats} interleaved repeats (median of repeats)")
    header = "scene     solver  ctrl [s/1000]  loop [s/1000]  median [us]  p99 [us]  / mink"
    print(header)
    print("-" * len(header))
    per = 1000.0 / args.steps
    for (scene, solver), runs in results.items():
        ctrl = float(np.median([r[0] for r in runs])) * per
        wall = float(np.median([r[1] for r in runs])) * per
        steps = np.concatenate([r[2] for r in runs]) * 1e6
        ratio = ""
        if scene in mink_times:
            ref = float(np.median(np.concatenate(mink_times[scene])))
            ratio = f"{np.median(steps) / (ref * 1e6):6.2f}"
        print(
            f"{scene:9s} {solver:7s} {ctrl:13.3f}  {wall:13.3f}  {np.median(steps):11.0f}"
            f"  {np.percentile(steps, 99):8.0f}  {ratio}"
        )
    for scene, blocks in mink_times.items():
        us = np.concatenate(blocks) * 1e6
        print(f"mink.solve_ik ({scene}, daqp, weighted): median {np.median(us):.0f} us")
    default = float(np.median([r[0] for r in results[("planar3", "hdaqp")]])) * per
    verdict = "meets" if default < TARGET_SECONDS else "MISSES"
    print(f"default run: {default:.3f} s of controller time per 1000 steps "
          f"({verdict} the {TARGET_SECONDS} s target)")  # fmt: skip


if __name__ == "__main__":
    main()
