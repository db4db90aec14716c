"""Worst disagreement of every backend with the closed form: the numbers behind the table.

``diffik.solve.registry.SOLVERS`` states a tolerance per solver; this script measures,
for each available solver with its tabled settings, the worst relative
``|dq - dq_cf|_inf / max(1, |dq_cf|_inf)`` over problems without an active inequality:

- 200 random array hierarchies (2 to 4 levels, nv from 3 to 10, some levels
  rank-deficient or infeasible, seeded);
- the seed's two levels on planar3 and planar7 at 50 random configurations each
  (seed and masked formulations);
- arm7 with a pose task over a posture task at 50 random configurations;

and, with limits, the worst error of the level residuals over 50 random two-level
problems with an active box (nv 3 or 4), against an exhaustive active-set search.

Usage: ``python benchmarks/solver_accuracy.py [solver ...]``.
"""

from __future__ import annotations

import itertools
import sys
import warnings
from collections.abc import Iterator
from typing import Any

import mink
import mujoco
import numpy as np
import scipy.linalg

import diffik
from diffik.hqp import problems
from diffik.hqp.problems import MAX_COND
from diffik.hqp.projector import projected_condition
from diffik.solve.api import Hierarchy
from diffik.solve.registry import available_solvers, tolerance
from diffik.tasks import JointTargetTask, VelocityTask


def random_hierarchies(count: int, seed: int = 0) -> Iterator[Hierarchy]:
    """Random equality-only hierarchies, some rank-deficient, some conflicting (the
    reference problems of :mod:`diffik.hqp.problems`, ill-conditioned draws left out)."""
    return problems.random_hierarchies(count, seed, ill_conditioned="skip")


def scene_hierarchies(count: int, seed: int = 1) -> Iterator[Hierarchy]:
    """The seed's levels on planar3/planar7 and a pose over a posture on arm7."""
    rng = np.random.default_rng(seed)
    for scene in ("planar3", "planar7"):
        model = diffik.load_scene(scene)
        cfg = mink.Configuration(model)
        n = model.nv
        for formulation, mask in (("seed", np.ones(n)), ("masked", (np.arange(n) % 2 == 0))):
            tip = VelocityTask("tip", axes="xy", gain=0.8, max_move=2.0)
            tip.set_target(position=np.array([3.0, 3.0, 0.0]))
            joints = JointTargetTask(
                model, np.zeros(n), mask=mask.astype(float), gain=0.8, formulation=formulation
            )
            for _ in range(count):
                cfg.update(rng.uniform(-3.0, 3.0, n))
                yield from _well_posed(diffik.build_hierarchy(cfg, [[tip], [joints]], 0.01, []))
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model)
    pose = VelocityTask("tip", axes="pose", gain=0.5)
    posture = mink.PostureTask(model, cost=0.1, gain=0.5)
    posture.set_target(np.zeros(model.nq))
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    for _ in range(count):
        cfg.update(rng.uniform(lo, hi))
        pose.set_target(
            position=rng.uniform(-0.5, 0.5, 3) + np.array([0.0, 0.0, 0.6]), orientation=np.eye(3)
        )
        yield from _well_posed(diffik.build_hierarchy(cfg, [[pose], [posture]], 0.01, []))


def _well_posed(h: Hierarchy) -> Iterator[Hierarchy]:
    """``h`` itself if its levels are conditioned below ``MAX_COND``, else nothing."""
    if projected_condition([(lv.A, lv.b) for lv in h.levels], h.nv) < MAX_COND:
        yield h


def _box_reference(
    a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """``(r1, r2)`` of a two-level box problem by exhaustive active-set search (nv <= 4)."""
    best1, best2 = np.inf, np.inf
    n = lb.size
    patterns = list(itertools.product((0, 1, 2), repeat=n))  # 0 free, 1 at lb, 2 at ub

    def solve(pattern: tuple[int, ...], eq: tuple[np.ndarray, np.ndarray] | None) -> Any:
        fixed = np.array([p != 0 for p in pattern])
        x = np.where(np.array(pattern) == 1, lb, ub).astype(float)
        free = ~fixed
        rhs2 = b2 - a2[:, fixed] @ x[fixed] if eq is not None else b1 - a1[:, fixed] @ x[fixed]
        m2 = a2[:, free] if eq is not None else a1[:, free]
        base = np.zeros(int(free.sum()))
        null = np.eye(base.size)
        if eq is not None:
            rhs1 = eq[1] - eq[0][:, fixed] @ x[fixed]
            a1f = eq[0][:, free]
            if base.size:
                base = np.linalg.lstsq(a1f, rhs1, rcond=None)[0]
                null = scipy.linalg.null_space(a1f)
            if np.linalg.norm(a1f @ base - rhs1) > 1e-9 * max(1.0, float(np.linalg.norm(rhs1))):
                return None
        if null.shape[1]:
            base = base + null @ np.linalg.lstsq(m2 @ null, rhs2 - m2 @ base, rcond=None)[0]
        x[free] = base
        return x if np.all(x >= lb - 1e-9) and np.all(x <= ub + 1e-9) else None

    x1 = None
    for pat in patterns:
        x = solve(pat, None)
        if x is not None and np.linalg.norm(a1 @ x - b1) < best1 - 1e-12:
            best1, x1 = float(np.linalg.norm(a1 @ x - b1)), x
    assert x1 is not None
    y1 = a1 @ x1
    for pat in patterns:
        x = solve(pat, (a1, y1))
        if x is not None:
            best2 = min(best2, float(np.linalg.norm(a2 @ x - b2)))
    return best1, best2


def box_problems(count: int, seed: int = 2) -> list[tuple[Hierarchy, tuple[float, float]]]:
    """Two-level random problems with an active box, with their exact residuals."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        nv = int(rng.integers(3, 5))
        a1 = rng.normal(size=(int(rng.integers(1, nv)), nv))
        a2 = rng.normal(size=(nv, nv))
        b1 = rng.normal(scale=3.0, size=int(a1.shape[0]))
        b2 = rng.normal(scale=3.0, size=nv)
        lb, ub = -rng.uniform(0.2, 1.0, nv), rng.uniform(0.2, 1.0, nv)
        g = np.vstack([np.eye(nv), -np.eye(nv)])
        h = Hierarchy.from_arrays([(a1, b1), (a2, b2)], G=g, h=np.concatenate([ub, -lb]))
        out.append((h, _box_reference(a1, b1, a2, b2, lb, ub)))
    return out


def arm_steps() -> list[tuple[mink.Configuration, list[list[Any]], list[Any]]]:
    """320 steps of planar arms at their velocity limit: degenerate vertices.

    Arms of 3, 6 (twice) and 9 links, vmax 0.8 rad/s, dt 0.05 s, random configurations
    and targets; levels: the tip over a random joint target, and that plus a posture.
    """
    steps = []
    for links in ([1.0] * 6, [1.0, 1.0, 1.0, 1.5, 1.75, 0.5], [0.5, 1.0, 1.0], [1.0] * 9):
        model = mujoco.MjModel.from_xml_string(diffik.planar_arm_xml(links, vmax=0.8))
        limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
        n, reach = model.nv, float(sum(links))
        for seed in range(40):
            rng = np.random.default_rng(seed)
            cfg = mink.Configuration(model)
            cfg.update(rng.uniform(-2.5, 2.5, n))
            tip = VelocityTask("tip", axes="xy", gain=0.8, max_move=0.5 * reach)
            angle, radius = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.2) * reach
            tip.set_target(position=[radius * np.cos(angle), radius * np.sin(angle), 0.0])
            for with_posture in (False, True):
                mask = (rng.random(n) < 0.6).astype(float)
                mask[0] = 1.0
                joints = JointTargetTask(model, rng.uniform(-2, 2, n), mask=mask, gain=0.8)
                levels: list[list[Any]] = [[tip], [joints]]
                if with_posture:
                    posture = mink.PostureTask(model, cost=rng.uniform(0.1, 2.0, n), gain=0.5)
                    posture.set_target(rng.uniform(-1, 1, n))
                    levels.append([posture])
                steps.append((cfg, levels, limits))
    return steps


def measure(solvers: list[str], count: int = 50) -> dict[str, tuple[float, float, int, int]]:
    """Per solver: worst relative error without limits, and with an active box.

    Without limits: ``|dq - dq_cf|_inf / max(1, |dq_cf|_inf)``. With the box: the worst
    ``|r_k - r_k_ref| / max(1, r_ref, |b|_inf)`` of the two levels' residuals; and the
    number of problems the solver failed on (out of 394); its failures on the 320
    arm steps of :func:`arm_steps`.
    """
    problems = [*random_hierarchies(4 * count), *scene_hierarchies(count)]
    refs = [diffik.solve_hierarchy(p, "closed-form").dq for p in problems]
    boxed = box_problems(count)
    arms = arm_steps()
    worst: dict[str, tuple[float, float, int, int]] = {}
    for solver in solvers:
        free = limited = 0.0
        fails = 0
        for p, ref in zip(problems, refs, strict=True):
            try:
                dq = diffik.solve_hierarchy(p, solver).dq
            except diffik.DiffIKError:
                fails += 1
                continue
            free = max(free, float(np.abs(dq - ref).max() / max(1.0, np.abs(ref).max())))
        for h, (r1, r2) in boxed if solver != "closed-form" else []:
            try:
                res = diffik.solve_hierarchy(h, solver).level_residuals
            except diffik.DiffIKError:
                fails += 1
                continue
            scale = max(1.0, r1, r2, *np.abs(h.levels[0].b), *np.abs(h.levels[1].b))
            limited = max(limited, abs(res[0] - r1) / scale, abs(res[1] - r2) / scale)
        arm_fails = 0
        for cfg, levels, limits in arms if solver != "closed-form" else []:
            try:
                diffik.solve_ik(cfg, levels, 0.05, solver, limits=limits)
            except diffik.DiffIKError:
                arm_fails += 1
        worst[solver] = (free, limited, fails, arm_fails)
    return worst


if __name__ == "__main__":
    warnings.simplefilter("ignore")
    names = sys.argv[1:] or available_solvers()
    for name, (free, limited, fails, arm) in measure(names).items():
        print(
            f"{name:12s} worst relative error {free:.1e} free, {limited:.1e} with limits, "
            f"{fails} failures; arm: {arm} failures in 320; tabled tolerance "
            f"{tolerance(name):.0e}"
        )
