"""Time per control step of every diffik backend against mink and a numpy projector.

Like with like: a control step is ``configuration.update(q)`` + building the problem
(every task's error and Jacobian, every limit's rows) + solving, for every method;
mink gets the same task objects as weighted costs (the lower level's cost times 1e-2)
and the same limits. Scenes:

- planar3: the seed's levels (VelocityTask "tip" xy, gain 0.8, max_move 2, target
  (3, 3); JointTargetTask q_des = 0, seed formulation) with ConfigurationLimit and
  VelocityLimit (diffik.velocity_limit);
- arm7: a full pose VelocityTask over a mink.PostureTask, same limits.

Methods, for each of hdaqp, the daqp cascade (through qpsolvers) and the closed form
(no limits, as the projector): ``fn`` is the functional ``diffik.solve_ik`` (the
velocity only, like ``mink.solve_ik``), ``fn+report`` ``diffik.solve_ik_result``;
``ik`` the stateful ``diffik.IKSolver.solve_v`` (velocity only), ``ik+report`` its
``solve`` (the IKResult with residuals and active limits, what the controller logs).
The peers: ``mink.solve_ik`` with daqp; for the closed form a numpy projector step
(FK through the configuration, ``J`` by ``configuration.get_frame_jacobian``,
``dq = pinv(J) dx + (I - pinv(J) J) z``). Breakdown rows: "fk+tasks" (the update and
the tasks' own calls) and "fk+build" (the update and ``IKSolver.build``).

Protocol: every method runs a block of ``--block`` consecutive steps over the same
``--block`` configurations (a short seeded walk), the order of the methods rotated
between rounds (``diffik.bench.timing.time_blocks``, the sweep's protocol); per-step times
are the block time over its length; medians and p99
over ``--rounds`` rounds; ratios are of medians, all measured in this one process.

Two loop figures (issue 5): arm7 with three levels (pose, posture, damping) and all
limits, closed loop toward random reachable poses, the p99 of single steps
(``IKSolver.solve`` with its report); and the 50-link planar arm against the 3-link
one (seed levels, start 2/n rad per joint, target (3, 3), dt 0.05), median steps of
interleaved closed-loop blocks, stateful and functional.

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
from diffik.bench.timing import time_blocks
from diffik.tasks import JointTargetTask, VelocityTask

Step = Callable[[np.ndarray], Any]

#: Targets: (method, peer, at most this ratio of medians); issue 11 asks 0.35 of the
#: stateful step and 0.6 of the functional one on a 7-DOF arm (arm7), 0.5 on planar3.
TARGETS = (
    ("hdaqp ik", "mink-daqp", 0.5),
    ("cascade-daqp ik", "mink-daqp", 1.0),
    ("closed-form ik", "numpy-pinv", 0.75),
)
ARM7_TARGETS = {"hdaqp ik": 0.35, "hdaqp fn": 0.6}
#: Issue 5: p99 of arm7's three-level step [s]; issue 11: planar50 / planar3 median step.
P99_TARGET = 1e-3
SCALING_TARGET = 2.0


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


def methods(scene: str, dt: float) -> dict[str, Step]:
    setup = planar3_setup if scene == "planar3" else arm7_setup
    cfg, levels, limits, _ = setup()
    low = levels[1][0]
    # mink gets its own copies of the tasks, the lower one weighted 1e-2.
    _, mink_levels, _, _ = setup()
    mink_levels[1][0].cost = 1e-2 * np.asarray(mink_levels[1][0].cost, dtype=float)
    weighted = [t for level in mink_levels for t in level]
    tip = levels[0][0]
    nv = cfg.model.nv
    eye = np.eye(nv)
    out: dict[str, Step] = {}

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

    out["mink-daqp"] = mink_step
    out["numpy-pinv"] = numpy_step
    for name, solver in (
        ("hdaqp", "hdaqp"),
        ("cascade-daqp", "daqp"),
        ("closed-form", "closed-form"),
    ):
        lim: list[Any] = [] if solver == "closed-form" else limits
        ik = diffik.IKSolver(cfg.model, levels, dt, solver, lim)

        def fn(q: np.ndarray, solver: str = solver, lim: list[Any] = lim) -> Any:
            cfg.update(q)
            return diffik.solve_ik(cfg, levels, dt, solver, limits=lim)

        def fn_report(q: np.ndarray, solver: str = solver, lim: list[Any] = lim) -> Any:
            cfg.update(q)
            return diffik.solve_ik_result(cfg, levels, dt, solver, limits=lim)

        def ik_v(q: np.ndarray, ik: diffik.IKSolver = ik) -> Any:
            cfg.update(q)
            return ik.solve_v(cfg)

        def ik_report(q: np.ndarray, ik: diffik.IKSolver = ik) -> Any:
            cfg.update(q)
            return ik.solve(cfg)

        out[f"{name} fn"], out[f"{name} fn+report"] = fn, fn_report
        out[f"{name} ik"], out[f"{name} ik+report"] = ik_v, ik_report
    builder = diffik.IKSolver(cfg.model, levels, dt, "hdaqp", limits)

    def tasks_step(q: np.ndarray) -> Any:
        cfg.update(q)
        for level in levels:
            for task in level:
                task.compute_error(cfg)
                task.compute_jacobian(cfg)
                if hasattr(task, "compute_feedforward"):
                    task.compute_feedforward(cfg, dt)

    def build_step(q: np.ndarray) -> Any:
        cfg.update(q)
        return builder.build(cfg)

    out["fk+tasks"] = tasks_step
    out["fk+build"] = build_step
    return out


def configurations(scene: str, n: int, seed: int = 0) -> list[np.ndarray]:
    """A seeded short walk around the scene's start configuration."""
    _, _, _, q0 = (planar3_setup if scene == "planar3" else arm7_setup)()
    rng = np.random.default_rng(seed)
    return [q0 + 0.05 * rng.standard_normal(q0.size) for _ in range(n)]


def arm7_three_levels(steps: int, seed: int = 0) -> np.ndarray:
    """Single-step times [s] of arm7 with pose, posture and damping and all limits.

    A closed loop (kinematic integration) toward a new random reachable pose every 100
    steps, ``IKSolver.solve`` (with its report), dt 0.01.
    """
    model = diffik.load_scene("arm7")
    home = np.array(model.key("home").qpos)
    cfg = mink.Configuration(model, home)
    probe = mink.Configuration(model, home)
    tip = VelocityTask("tip", axes="pose", gain=0.8, max_move=0.2)
    posture = mink.PostureTask(model, cost=1.0)
    posture.set_target(home)
    levels: list[list[Any]] = [[tip], [posture], [mink.DampingTask(model, cost=1.0)]]
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    ik = diffik.IKSolver(model, levels, 0.01, "hdaqp", limits)
    rng = np.random.default_rng(seed)
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    out = np.empty(steps)
    for k in range(steps):
        if k % 100 == 0:
            probe.update(np.clip(home + rng.uniform(-0.6, 0.6, model.nq), 0.8 * lo, 0.8 * hi))
            tip.set_target_from_configuration(probe)
        start = time.perf_counter()
        cfg.update()
        result = ik.solve(cfg)
        out[k] = time.perf_counter() - start
        cfg.integrate_inplace(result.v, 0.01)
    return out


def planar_loop(n: int) -> dict[str, Callable[[], None]]:
    """One closed-loop step of the n-link arm (seed levels), stateful and functional."""
    model = diffik.load_scene(f"planar{n}")
    cfg = mink.Configuration(model, np.full(n, 2.0 / n))
    tip = VelocityTask("tip", axes="xy", gain=0.8, max_move=2.0)
    tip.set_target(position=np.array([3.0, 3.0, 0.0]))
    joints = JointTargetTask(model, np.zeros(n), gain=0.8, formulation="seed")
    levels: list[list[Any]] = [[tip], [joints]]
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    ik = diffik.IKSolver(model, levels, 0.05, "hdaqp", limits)
    q0 = cfg.q.copy()

    def restart_if_done() -> None:
        if np.abs(cfg.data.qpos - q0).max() > 3.0:  # keep the loop moving, within range
            cfg.update(q0)

    def stateful() -> None:
        cfg.update()
        cfg.integrate_inplace(ik.solve(cfg).v, 0.05)
        restart_if_done()

    def functional() -> None:
        cfg.update()
        cfg.integrate_inplace(diffik.solve_ik_result(cfg, levels, 0.05, "hdaqp", limits).v, 0.05)
        restart_if_done()

    return {"ik": stateful, "fn": functional}


def scaling(rounds: int, block: int) -> dict[str, float]:
    """Median step [s] of planar3 and planar50, interleaved blocks, both paths."""
    loops = {f"planar{n} {kind}": f for n in (3, 50) for kind, f in planar_loop(n).items()}
    steps = {name: (lambda _, loop=loop: loop()) for name, loop in loops.items()}
    times = time_blocks(steps, range(block), rounds, warmup=0)
    return {k: float(np.median(v)) for k, v in times.items()}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=60)
    parser.add_argument("--block", type=int, default=50)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args(argv)
    print(
        "Like with like: per control step = configuration.update + build + solve for every "
        "method; mink.solve_ik gets the same tasks as weighted costs (level 2 x 1e-2) and "
        "the same limits; 'ik' = diffik.IKSolver.solve_v (velocity only, like mink), "
        "'+report' adds residuals and active limits, 'fn' = the functional diffik.solve_ik."
    )
    report: dict[str, Any] = {}
    for scene in ("planar3", "arm7"):
        steps = methods(scene, 0.01)
        t = time_blocks(steps, configurations(scene, args.block), args.rounds)
        med = {n: float(np.median(v)) for n, v in t.items()}
        p99 = {n: float(np.percentile(v, 99)) for n, v in t.items()}
        print(f"\n{scene}: per step, median / p99 over {args.rounds} blocks of {args.block}")
        for n in t:
            print(f"  {n:24s} {med[n] * 1e6:8.1f} us  {p99[n] * 1e6:8.1f} us")
        ratios = {}
        for method, peer, target in TARGETS:
            for variant in ("", "+report"):
                name = method + variant
                fn_name = name.replace(" ik", " fn")
                ratio, fn_ratio = med[name] / med[peer], med[fn_name] / med[peer]
                ratios[f"{name}/{peer}"], ratios[f"{fn_name}/{peer}"] = ratio, fn_ratio
                verdict = "met" if ratio <= target else "MISSED"
                print(
                    f"  {name} / {peer} = {ratio:.2f} (target <= {target}): {verdict}"
                    f"   [functional {fn_name}: {fn_ratio:.2f}]"
                )
        if scene == "arm7":
            for name, target in ARM7_TARGETS.items():
                ratio = med[name] / med["mink-daqp"]
                verdict = "met" if ratio <= target else "MISSED"
                print(f"  {name} / mink-daqp = {ratio:.2f} (issue 11: <= {target}): {verdict}")
        report[scene] = {"median_s": med, "p99_s": p99, "ratios": ratios}
    single = arm7_three_levels(max(2000, 40 * args.rounds))[50:]
    p99_single = float(np.percentile(single, 99))
    verdict = "met" if p99_single <= P99_TARGET else "MISSED"
    print(
        f"\narm7, three levels (pose, posture, damping), all limits, {single.size} single "
        f"steps: median {np.median(single) * 1e6:.1f} us, p99 {p99_single * 1e6:.1f} us "
        f"(target <= {P99_TARGET * 1e6:.0f} us): {verdict}"
    )
    scale = scaling(max(10, args.rounds // 3), args.block)
    print("\nplanar arms, closed loop, median step:")
    for kind in ("ik", "fn"):
        ratio = scale[f"planar50 {kind}"] / scale[f"planar3 {kind}"]
        verdict = "met" if ratio <= SCALING_TARGET else "MISSED"
        print(
            f"  {kind}: planar3 {scale[f'planar3 {kind}'] * 1e6:.1f} us, planar50 "
            f"{scale[f'planar50 {kind}'] * 1e6:.1f} us, ratio {ratio:.2f} "
            f"(target <= {SCALING_TARGET}): {verdict}"
        )
    report["arm7_three_levels"] = {"median_s": float(np.median(single)), "p99_s": p99_single}
    report["scaling_median_s"] = scale
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return report


if __name__ == "__main__":
    main()
