"""The long soak: random arms, targets, limits and solvers through the controller's loop.

Each *case* draws, from one seeded generator:

- an arm: a generated planar arm (2 to 7 links of 0.3 to 3 m, joint ranges of +-1 to
  +-3.5 rad, some asymmetric, joint velocity limits of 0.5 to 4 rad/s), or arm7;
- a start: inside the joint ranges, or (a share) outside them (the loop must bring the
  joints back at the velocity limit, :mod:`diffik.hqp.range_recovery`);
- a target: fixed, a circle or a line, a share of them out of reach (beyond full reach,
  or inside the hole around the base);
- the levels: the seed's two (tip, then joint targets, a random mask, "seed" or "masked"),
  sometimes with a soft joint-range margin between them;
- the limits: joint ranges, and a velocity limit scaled by 0.05 to 2 (or none);
- a solver: every tight solver in turn (:func:`diffik.solve.registry.tight_solvers`);
- a control period of 1, 2 or 5 ms and a feedback rate of 2 to 50 /s.

The case runs in the kinematic loop (:func:`diffik.simulate`) with the controller's
defaults (fallback chain and chatter guard on) and is judged on every step: non-finite
commands, the worst excess of the velocity limit and the joint range (in units of the
answering solver's tolerance, :func:`diffik.solve.fallback.violation_tolerance`: 1 or less is
within tolerance), exceptions that escaped the loop, fallbacks by kind, and the wall
time. Usage::

    python benchmarks/soak.py [--steps 100000] [--out benchmarks/results/soak.md]
"""

from __future__ import annotations

import argparse
import math
import platform
import time
import traceback
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

import diffik
from diffik.loop.controller import Controller, seed_levels
from diffik.loop.trajectories import CircleTrajectory, FixedTarget, JointTarget, LineTrajectory
from diffik.scenes import velocity_limit
from diffik.solve.fallback import KINDS, count_fallbacks, violation_tolerance
from diffik.solve.registry import tight_solvers

OUT = Path(__file__).resolve().parent / "results" / "soak.md"
#: Shares of the draws.
ARM7_SHARE, OUTSIDE_SHARE, UNREACHABLE_SHARE, NO_VMAX_SHARE, MARGIN_SHARE = 0.2, 0.1, 0.3, 0.1, 0.2


@dataclass
class Case:
    """One drawn run (what :func:`run_case` needs, and what the report names)."""

    seed: int
    scene: str
    model: mujoco.MjModel
    solver: str
    dt: float
    rate: float
    steps: int
    q0: np.ndarray
    outside: bool
    target: str
    unreachable: bool
    vmax_scale: float | None
    margin: bool
    formulation: str
    build: Any = field(repr=False, default=None)  # () -> Controller


@dataclass
class CaseResult:
    """What one case did."""

    case: Case
    steps: int = 0
    non_finite: int = 0
    velocity_excess: float = 0.0  # worst (|v| - vmax) / allowed, 0 when respected
    range_excess: float = 0.0  # worst excess of a step over its joint-range rows / allowed
    range_abs: float = 0.0  # worst joint-range excess [rad] of a start inside the range
    recovering: bool | None = None  # outside starts: the excess shrank and never grew
    recovered: bool | None = None  # outside starts: back inside the range at the end
    fallbacks: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    guard_steps: int = 0
    exception: str | None = None
    wall: float = 0.0


def _planar_model(rng: np.random.Generator) -> tuple[mujoco.MjModel, np.ndarray]:
    n = int(rng.integers(2, 8))
    links = rng.uniform(0.3, 3.0, n)
    ranges = []
    for _ in range(n):
        half = rng.uniform(1.0, 3.5)
        shift = rng.uniform(-0.5, 0.5) * half if rng.random() < 0.3 else 0.0
        ranges.append((-half + shift, half + shift))
    xml = diffik.planar_arm_xml(links.tolist(), ranges, vmax=rng.uniform(0.5, 4.0, n).tolist())
    return mujoco.MjModel.from_xml_string(xml), links


def _start(rng: np.random.Generator, model: mujoco.MjModel, outside: bool) -> np.ndarray:
    lo, hi = model.jnt_range.T
    q = lo + (hi - lo) * rng.uniform(0.1, 0.9, model.nq)
    if outside:
        j = int(rng.integers(model.nq))
        excess = rng.uniform(0.05, 1.0)
        q[j] = hi[j] + excess if rng.random() < 0.5 else lo[j] - excess
    return q


def _planar_target(rng: np.random.Generator, links: np.ndarray, unreachable: bool) -> np.ndarray:
    r_min, r_max = diffik.planar_reach(links)
    if unreachable:
        radius = r_max * rng.uniform(1.05, 1.6) if r_min == 0 or rng.random() < 0.7 else 0.5 * r_min
    else:
        radius = rng.uniform(r_min + 0.05 * (r_max - r_min), 0.95 * r_max)
    angle = rng.uniform(0, 2 * np.pi)
    return radius * np.array([np.cos(angle), np.sin(angle), 0.0])


def make_case(seed: int, solver: str, steps: int) -> Case:
    """Draw one case from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    arm7 = rng.random() < ARM7_SHARE
    if arm7:
        model, links = diffik.load_scene("arm7"), None
    else:
        model, links = _planar_model(rng)
    outside = rng.random() < OUTSIDE_SHARE
    q0 = _start(rng, model, outside)
    unreachable = rng.random() < UNREACHABLE_SHARE
    dt = float(rng.choice([1e-3, 2e-3, 5e-3]))
    rate = float(min(rng.uniform(2.0, 50.0), 1.0 / dt))
    vmax_scale = None if rng.random() < NO_VMAX_SHARE else float(rng.uniform(0.05, 2.0))
    margin = rng.random() < MARGIN_SHARE
    formulation = "masked" if rng.random() < 0.3 else "seed"
    kind = str(rng.choice(["fixed", "circle", "line"], p=[0.5, 0.25, 0.25]))
    mask = (rng.random(model.nv) < 0.7).astype(float)
    if not mask.any():
        mask[0] = 1.0
    lo, hi = model.jnt_range.T
    q_des = lo + (hi - lo) * rng.uniform(0.2, 0.8, model.nq)
    data = mujoco.MjData(model)
    data.qpos[:] = np.clip(q0, lo, hi)
    mujoco.mj_kinematics(model, data)
    tip0, rot0 = data.site("tip").xpos.copy(), data.site("tip").xmat.reshape(3, 3).copy()
    if arm7:
        probe = mujoco.MjData(model)
        probe.qpos[:] = lo + (hi - lo) * rng.uniform(0.25, 0.75, model.nq)
        mujoco.mj_kinematics(model, probe)
        goal = probe.site("tip").xpos + (rng.normal(size=3) * 1.5 if unreachable else 0.0)
        rot = rot0
    else:
        assert links is not None
        goal, rot = _planar_target(rng, links, unreachable), None
    reach = 1.0 if links is None else float(np.sum(links))
    radius = float(rng.uniform(0.05, 0.5) * reach)
    period, speed = float(rng.uniform(1.0, 6.0)), float(rng.uniform(0.1, 2.0))

    def build() -> Controller:
        tip, joints = seed_levels(model, dt=dt, rate=rate, formulation=formulation)
        levels: list[list[Any]] = [[tip], [joints]]
        if margin:
            levels.insert(1, [diffik.JointRangeTask(model, 0.1, gain=0.5)])
        limits: list[Any] = [diffik.default_limits(model)[0]]
        if vmax_scale is not None:
            limits.append(velocity_limit(model, vmax_scale))
        controller = Controller(model, levels, dt=dt, solver=solver, limits=limits)
        if kind == "fixed":
            trajectory: Any = FixedTarget(goal, rot)
        elif kind == "circle":
            trajectory = CircleTrajectory(goal, radius, period, orientation=rot)
        else:
            trajectory = LineTrajectory([tip0, goal], speed, orientation=rot)
        controller.bind(tip, trajectory)
        controller.bind(joints, JointTarget(q_des, mask))
        return controller

    return Case(seed, "arm7" if arm7 else f"planar{model.nq}", model, solver, dt, rate, steps,
                q0, outside, kind, unreachable, vmax_scale, margin, formulation, build)  # fmt: skip


def _allowed(tags: np.ndarray, solver: str) -> np.ndarray:
    """Per step, the allowed excess [rad] of the solver that answered it."""
    out = np.full(tags.size, violation_tolerance(solver))
    for k, tag in enumerate(tags):
        if tag.startswith("solver:"):
            out[k] = violation_tolerance(tag.split(":", 1)[1])
        elif tag:  # clipped (exact ratio test) or zero
            out[k] = violation_tolerance("closed-form")
    return out


def run_case(case: Case) -> CaseResult:
    """Run ``case``; every exception is caught and recorded, never raised."""
    result = CaseResult(case)
    start = time.perf_counter()
    try:
        controller = case.build()
        log = diffik.simulate(controller, case.steps * case.dt, q0=case.q0,
                              allow_outside_range=case.outside)  # fmt: skip
    except Exception as exc:  # the soak counts what escapes, whatever it is
        result.exception = f"{type(exc).__name__}: {exc}"[:300]
        result.wall = time.perf_counter() - start
        traceback.print_exc()
        return result
    result.wall = time.perf_counter() - start
    model, dt = case.model, case.dt
    result.steps = log.steps
    result.non_finite = int(np.count_nonzero(~np.all(np.isfinite(log.v), axis=1)))
    allowed = _allowed(log.fallback, case.solver)
    if case.vmax_scale is not None:
        vmax = case.vmax_scale * velocity_limit(model).limit
        excess = (np.abs(log.v) - vmax).max(axis=1) * dt  # [rad] per step
        result.velocity_excess = float(max(0.0, (excess / allowed).max()))
    lo, hi = model.jnt_range.T
    gain = float(controller.limits[0].gain)  # mink.ConfigurationLimit's
    now, after = log.q[:-1], log.q[1:]
    # Each step against its own joint-range rows: q + dq within q + gain (range - q).
    rows = np.maximum(after - (now + gain * (hi - now)), (now - gain * (now - lo)) - after)
    over = rows.max(axis=1)
    if case.outside:
        beyond = np.maximum(np.maximum(log.q - hi, lo - log.q), 0.0).sum(axis=1)
        shrank = beyond[-1] < beyond[0] or beyond[-1] == 0.0
        result.recovering = bool(shrank and np.all(np.diff(beyond) <= allowed[1:]))
        result.recovered = bool(beyond[-1] <= 1e-9)
    else:
        result.range_excess = float(max(0.0, (over / allowed[:-1]).max(initial=0.0)))
        beyond = np.maximum(log.q - hi, lo - log.q).max(initial=0.0)
        result.range_abs = float(max(0.0, beyond))
    result.fallbacks = count_fallbacks(log.fallback)
    result.guard_steps = controller.guard.engaged_steps if controller.guard is not None else 0
    return result


def soak(total_steps: int, seed: int = 0, steps_per_case: int = 1000,
         solvers: list[str] | None = None, verbose: bool = False) -> list[CaseResult]:  # fmt: skip
    """Cases of ``steps_per_case`` steps, solvers in turn, until ``total_steps`` steps ran."""
    names = tight_solvers() if solvers is None else solvers
    results: list[CaseResult] = []
    done, k = 0, 0
    while done < total_steps:
        steps = min(steps_per_case, total_steps - done)
        res = run_case(make_case(seed * 1_000_003 + k, names[k % len(names)], steps))
        results.append(res)
        done += max(res.steps, steps if res.exception else 0)
        k += 1
        if verbose and k % 10 == 0:
            print(f"  {k} cases, {done} steps", flush=True)
    return results


def totals(results: list[CaseResult]) -> dict[str, Any]:
    """The figures of the report's first table."""
    fallbacks: Counter[str] = Counter()
    for r in results:
        fallbacks.update(r.fallbacks)
    outside = [r for r in results if r.case.outside and r.exception is None]
    return {
        "cases": len(results),
        "steps": sum(r.steps for r in results),
        "non_finite": sum(r.non_finite for r in results),
        "velocity_excess": max([r.velocity_excess for r in results], default=0.0),
        "range_excess": max([r.range_excess for r in results], default=0.0),
        "range_abs": max([r.range_abs for r in results], default=0.0),
        "exceptions": sum(r.exception is not None for r in results),
        "fallbacks": {kind: fallbacks[kind] for kind in KINDS},
        "guard_steps": sum(r.guard_steps for r in results),
        "outside": len(outside),
        "recovering": sum(bool(r.recovering) for r in outside),
        "recovered": sum(bool(r.recovered) for r in outside),
        "unreachable": sum(r.case.unreachable for r in results),
        "wall": sum(r.wall for r in results),
    }


def markdown(results: list[CaseResult], seed: int) -> str:
    """The report: totals, then one row per solver."""
    t = totals(results)
    fb = t["fallbacks"]
    lines = [
        "# Soak: random arms, targets, limits and solvers through the loop",
        "",
        f"`python benchmarks/soak.py --steps {t['steps']} --seed {seed}`; diffik "
        f"{diffik.__version__}, MuJoCo {mujoco.__version__}, Python {platform.python_version()}, "
        f"{platform.machine()}, {time.strftime('%Y-%m-%d')}.",
        "",
        "| figure | value |",
        "| --- | --- |",
        f"| cases (planar arms and arm7) | {t['cases']} |",
        f"| control steps | {t['steps']} |",
        f"| non-finite velocities (must be 0) | {t['non_finite']} |",
        f"| worst velocity-limit excess, in tolerances (<= 1: within) | "
        f"{t['velocity_excess']:.3g} |",
        f"| worst joint-range excess, in tolerances (<= 1: within) | {t['range_excess']:.3g} |",
        f"| worst joint position outside its range [rad] | {t['range_abs']:.2g} |",
        f"| exceptions escaped the loop (must be 0) | {t['exceptions']} |",
        f"| fallbacks: another solver / clipped closed form / zero | "
        f"{fb['solver']} / {fb['clipped']} / {fb['zero']} |",
        f"| steps with the chatter guard engaged | {t['guard_steps']} |",
        f"| starts outside the joint range / excess only shrinking / back inside at the end | "
        f"{t['outside']} / {t['recovering']} / {t['recovered']} |",
        f"| cases with an unreachable target | {t['unreachable']} |",
        f"| wall time [s] | {t['wall']:.1f} |",
        "",
        "Tolerance: the answering solver's allowed excess of a hard row, "
        "`diffik.solve.fallback.violation_tolerance` (10 times its tolerance against the "
        "closed form, "
        "per unit of max(1, |h|)), each step against its own rows (the joint range as mink's "
        "ConfigurationLimit writes it, q + dq within q + 0.95 (range - q): a joint a solver "
        "left 1e-7 rad outside comes back by 95% a step). Joint ranges are judged for starts "
        "inside them; starts "
        "outside are judged on recovery: the excess must shrink and never grow (a slow velocity "
        "limit may need longer than the case to bring the joint all the way back).",
        "",
        "| solver | cases | steps | non-finite | velocity excess | range excess | exceptions "
        "| fallbacks (solver/clipped/zero) | guard steps | wall [s] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in sorted({r.case.solver for r in results}):
        rs = [r for r in results if r.case.solver == name]
        s = totals(rs)
        f = s["fallbacks"]
        lines.append(
            f"| {name} | {s['cases']} | {s['steps']} | {s['non_finite']} | "
            f"{s['velocity_excess']:.3g} | {s['range_excess']:.3g} | {s['exceptions']} | "
            f"{f['solver']}/{f['clipped']}/{f['zero']} | {s['guard_steps']} | {s['wall']:.1f} |"
        )
    errors = [r for r in results if r.exception]
    if errors:
        lines += ["", "Exceptions:", ""]
        lines += [f"- seed {r.case.seed} ({r.case.scene}, {r.case.solver}): {r.exception}"
                  for r in errors]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--steps", type=int, default=100_000, help="total control steps")
    parser.add_argument("--out", type=Path, default=OUT, help=f"markdown report (default {OUT})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps-per-case", type=int, default=1000)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.steps_per_case < 1:
        parser.error("--steps and --steps-per-case must be positive")
    with warnings.catch_warnings():  # qpsolvers warns on every inaccurate status (SCS)
        warnings.simplefilter("ignore")
        results = soak(args.steps, args.seed, args.steps_per_case, verbose=True)
    text = markdown(results, args.seed)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    t = totals(results)
    ok = t["non_finite"] == 0 and t["exceptions"] == 0
    ok = ok and t["velocity_excess"] <= 1.0 and t["range_excess"] <= 1.0
    ok = ok and t["recovering"] == t["outside"]
    return 0 if ok and not math.isnan(t["velocity_excess"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
