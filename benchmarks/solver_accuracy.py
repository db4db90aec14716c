"""Worst disagreement of every backend with the closed form: the numbers behind the table.

``diffik.backends.SOLVERS`` states a tolerance per solver; this script measures,
for each available solver with its tabled settings, the worst relative
``|dq - dq_cf|_inf / max(1, |dq_cf|_inf)`` over problems without an active inequality:

- 200 random array hierarchies (2 to 4 levels, nv from 3 to 10, some levels
  rank-deficient or infeasible, seeded);
- the seed's two levels on planar3 and planar7 at 50 random configurations each
  (seed and masked formulations);
- arm7 with a pose task over a posture task at 50 random configurations.

Usage: ``python benchmarks/solver_accuracy.py [solver ...]``.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Iterator

import mink
import numpy as np

import diffik
from diffik.backends import available_solvers, tolerance
from diffik.hierarchy import Hierarchy
from diffik.tasks import JointTargetTask, VelocityTask

#: Problems whose projected levels are worse conditioned than this are skipped: there
#: "equal to the closed form" is ill-posed (errors grow with the condition number).
MAX_COND = 1e2


def random_hierarchies(count: int, seed: int = 0) -> Iterator[Hierarchy]:
    """Random equality-only hierarchies, some rank-deficient, some conflicting."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        nv = int(rng.integers(3, 11))
        levels = []
        for _ in range(int(rng.integers(2, 5))):
            m = int(rng.integers(1, nv + 1))
            a = rng.normal(size=(m, nv))
            if m > 1 and rng.random() < 0.3:  # rank-deficient level
                a[-1] = a[0] * rng.normal()
            levels.append((a, rng.normal(size=m)))
        if _conditioning(levels, nv) < MAX_COND:
            yield Hierarchy.from_arrays(levels, nv=nv)


def _conditioning(levels: list[tuple[np.ndarray, np.ndarray]], nv: int) -> float:
    """Worst ``|A_k| / sigma_min(A_k P_{k-1})`` over the nonzero singular values."""
    proj, worst = np.eye(nv), 1.0
    for a, _ in levels:
        ap = a @ proj
        s = np.linalg.svd(ap, compute_uv=False)
        s = s[s > 1e-9 * np.linalg.norm(a)]
        if s.size:
            worst = max(worst, np.linalg.norm(a, 2) / s[-1])
        proj = proj - np.linalg.pinv(ap, rcond=1e-9) @ ap
    return worst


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
    if _conditioning([(lv.A, lv.b) for lv in h.levels], h.nv) < MAX_COND:
        yield h


def measure(solvers: list[str], count: int = 50) -> dict[str, float]:
    """Worst ``|dq - dq_cf|_inf / max(1, |dq_cf|_inf)`` per solver (``inf``: it failed)."""
    problems = [*random_hierarchies(4 * count), *scene_hierarchies(count)]
    refs = [diffik.solve_hierarchy(p, "closed-form").dq for p in problems]
    worst: dict[str, float] = {}
    for solver in solvers:
        err = 0.0
        for p, ref in zip(problems, refs, strict=True):
            try:
                dq = diffik.solve_hierarchy(p, solver).dq
            except diffik.DiffIKError:
                err = np.inf
                break
            err = max(err, float(np.abs(dq - ref).max() / max(1.0, np.abs(ref).max())))
        worst[solver] = err
    return worst


if __name__ == "__main__":
    warnings.simplefilter("ignore")
    names = sys.argv[1:] or available_solvers()
    for name, err in measure(names).items():
        print(f"{name:12s} worst relative error {err:.1e}   tabled tolerance {tolerance(name):.0e}")
