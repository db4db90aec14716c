"""Time per control step of every diffik backend against mink and a numpy projector.

A control step is ``configuration.update(q)`` + building the levels (every task's
error and Jacobian, every limit's rows) + solving. Two scenes:

- planar3: the seed's levels (VelocityTask "tip" xy, gain 0.8, max_move 2, target
  (3, 3); JointTargetTask q_des = 0, seed formulation) with ConfigurationLimit and
  VelocityLimit (diffik.velocity_limit);
- arm7: a full pose VelocityTask over a mink.PostureTask, same limits.

Peers: ``mink.solve_ik`` with daqp, the same tasks as weighted costs (posture cost
1e-2 of the tip's) and the same limits; for the closed form (no limits) a plain
numpy projector step: FK through the MuJoCo configuration, ``J`` by
``configuration.get_frame_jacobian``, ``dq = pinv(J) dx + (I - pinv(J) J) z``.

Two more rows break the diffik step down: "fk+tasks" (the update and the tasks' own
error, Jacobian and feed-forward calls) and "fk+build" (the update and
``build_hierarchy`` with the limits, no solve).

Protocol: every method runs a block of ``--block`` consecutive steps over the same
``--block`` configurations (a short seeded walk), the order of the methods rotated
between rounds; per-step times are the block time over its length; medians and p99
over ``--rounds`` rounds; ratios are of medians, all measured in this one process.

Usage: ``python benchmarks/step_time.py [--rounds 60] [--block 50] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import mink
import numpy as np

import diffik
from diffik.tasks import JointTargetTask, VelocityTask

Step = Callable[[np.ndarray], Any]

#: Targets: (method, peer, at most this ratio of medians).
TARGETS = (("hdaqp", "mink-daqp", 0.5), ("cascade-daqp", "mink-daqp", 1.0))
CLOSED_TARGET = ("closed-form", "numpy-pinv", 0.75)


def planar3_setup() -> tuple[mink.Configuration, list[list[Any]], list[Any], np.ndarray]:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    tip = VelocityTask("tip", axes="xy", gain=0.8, max_move=2.0)
    tip.set_target(position=np.array([3.0, 3.0, 0.0]))
    joints = JointTargetTask(model, np.zeros(3), mask=np.ones(3), gain=0.8, formulation="seed")
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    return cfg, [[tip], [joints]], limits, np.array([0.4, 0.8, -0.6])


def arm7_setup() -> tuple[mink.Configuration, list[list[Any]], list[Any], np.ndarray]:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model)
    q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])
    cfg.update(q0)
    pose = VelocityTask("tip", axes="pose", gain=0.5)
    pose.set_target(
        position=cfg.data.site("tip").xpos + np.array([0.1, 0.05, -0.1]),
        orientation=cfg.data.site("tip").xmat.reshape(3, 3),
    )
    posture = mink.PostureTask(model, cost=1.0, gain=0.5)
    posture.set_target(q0)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    return cfg, [[pose], [posture]], limits, q0


def _weighted(levels: list[list[Any]]) -> list[Any]:
    """The levels' tasks as one weighted list for mink (lower levels cost 1e-2)."""
    return [t for t in levels[0]] + [t for t in levels[1]]


def methods(scene: str, dt: float) -> dict[str, Step]:
    setup = planar3_setup if scene == "planar3" else arm7_setup
    cfg, levels, limits, _ = setup()
    low = levels[1][0]
    # mink gets its own copies of the tasks, the lower one weighted 1e-2.
    _, mink_levels, _, _ = setup()
    mink_levels[1][0].cost = 1e-2 * np.asarray(mink_levels[1][0].cost, dtype=float)
    weighted = _weighted(mink_levels)
    tip = levels[0][0]
    nv = cfg.model.nv
    eye = np.eye(nv)
    out: dict[str, Step] = {}

    def diffik_step(solver: str, lim: list[Any]) -> Step:
        def step(q: np.ndarray) -> Any:
            cfg.update(q)
            return diffik.solve_ik(cfg, levels, dt, solver, limits=lim)

        return step

    def mink_step(q: np.ndarray) -> Any:
        cfg.update(q)
        return mink.solve_ik(cfg, weighted, dt, "daqp", limits=limits)

    site = cfg.model.site("tip").id
    target_p = np.asarray(tip.target_position, dtype=float)
    target_r = tip.target_orientation
    q_des = np.zeros(nv) if scene == "planar3" else np.array(low.target_q, dtype=float)

    def numpy_step(q: np.ndarray) -> Any:
        cfg.update(q)
        rot = cfg.data.site_xmat[site].reshape(3, 3)
        jac = cfg.get_frame_jacobian("tip", "site")  # body frame: rotate to world
        dx = target_p - cfg.data.site_xpos[site]
        if scene == "planar3":
            norm = np.linalg.norm(dx[:2])
            dx = dx[:2] * min(1.0, 2.0 / norm) if norm > 0 else dx[:2]
            jac = (rot @ jac[:3])[:2]
        else:
            w = mink.SO3.from_matrix(target_r @ rot.T).log()
            dx = np.concatenate([dx, w])
            jac = np.vstack([rot @ jac[:3], rot @ jac[3:]])
        jp = np.linalg.pinv(jac)
        z = low.gain * (q_des - cfg.q)
        return tip.gain * (jp @ dx) + (eye - jp @ jac) @ z

    def build_step(q: np.ndarray) -> Any:
        cfg.update(q)
        return diffik.build_hierarchy(cfg, levels, dt, limits)

    def tasks_step(q: np.ndarray) -> Any:
        cfg.update(q)
        for level in levels:
            for task in level:
                task.compute_error(cfg)
                task.compute_jacobian(cfg)
                if hasattr(task, "compute_feedforward"):
                    task.compute_feedforward(cfg, dt)

    out["mink-daqp"] = mink_step
    out["hdaqp"] = diffik_step("hdaqp", limits)
    out["cascade-daqp"] = diffik_step("daqp", limits)
    out["closed-form"] = diffik_step("closed-form", [])
    out["numpy-pinv"] = numpy_step
    # The breakdown: FK + the tasks' own error and Jacobian calls, and FK + building the
    # hierarchy with the limits (tasks, validation, rows), without solving.
    out["fk+tasks"] = tasks_step
    out["fk+build"] = build_step
    return out


def configurations(scene: str, n: int, seed: int = 0) -> list[np.ndarray]:
    """A seeded short walk around the scene's start configuration."""
    _, _, _, q0 = (planar3_setup if scene == "planar3" else arm7_setup)()
    rng = np.random.default_rng(seed)
    return [q0 + 0.05 * rng.standard_normal(q0.size) for _ in range(n)]


def time_blocks(steps: dict[str, Step], qs: list[np.ndarray], rounds: int) -> dict[str, np.ndarray]:
    names = list(steps)
    for name in names:  # warm-up
        for q in qs[:5]:
            steps[name](q)
    times: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        order = names[r % len(names) :] + names[: r % len(names)]
        for name in order:
            step = steps[name]
            start = time.perf_counter()
            for q in qs:
                step(q)
            times[name].append((time.perf_counter() - start) / len(qs))
    return {n: np.array(t) for n, t in times.items()}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=60)
    parser.add_argument("--block", type=int, default=50)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args(argv)
    report: dict[str, Any] = {}
    for scene in ("planar3", "arm7"):
        steps = methods(scene, 0.01)
        t = time_blocks(steps, configurations(scene, args.block), args.rounds)
        med = {n: float(np.median(v)) for n, v in t.items()}
        p99 = {n: float(np.percentile(v, 99)) for n, v in t.items()}
        print(f"\n{scene}: per step, median / p99 over {args.rounds} blocks of {args.block}")
        for n in t:
            print(f"  {n:13s} {med[n] * 1e6:8.1f} us  {p99[n] * 1e6:8.1f} us")
        ratios = {}
        for method, peer, target in (*TARGETS, CLOSED_TARGET):
            ratio = med[method] / med[peer]
            ratios[f"{method}/{peer}"] = ratio
            verdict = "met" if ratio <= target else "MISSED"
            print(f"  {method} / {peer} = {ratio:.2f} (target <= {target}): {verdict}")
        report[scene] = {"median_s": med, "p99_s": p99, "ratios": ratios}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return report


if __name__ == "__main__":
    main()
