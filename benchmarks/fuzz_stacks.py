"""A differential fuzz of the standard stacks: a kept IKSolver, a cold solve, the functional call.

At every step of a closed loop on a Menagerie robot's standard stack, with changes a user
makes between steps drawn at random (seeded): a goal moved, a goal's orientation cost
switched, the posture's target or cost, a ``VelocityLimit``'s velocities, a
``ConfigurationLimit``'s gain. Each step is solved three ways on the same configuration:

- a kept ``diffik.IKSolver`` (warm: DAQP's workspace, the levels met last, the held joints);
- ``diffik.solve_hierarchy`` of a fresh ``diffik.build_hierarchy`` (cold);
- ``diffik.solve_ik`` (the functional call: its answer must be the cold one bit for bit).

A step is printed where the warm and cold steps differ by more than ``--tol`` [rad], with
each one's level residuals, so the lexicographically better one shows; at the end, how far
apart their level residuals came at most, level by level. This is how the
fourteenth session of issue 11 found the stale limit box (``0e2fdbf``) and hdaqp's polish
misses (``2a0188d``, ``5629cab``), and the fifteenth the rest: multipliers not unique,
small or noisy; levels met only to ``MET_TOL``; levels below a level held back; a DAQP
answer kept on a tie; a flag 3 at every ``rho_soft`` (each a test against an independent
reference: ``tests/solve/test_exact_references.py``, ``test_hdaqp_polish.py``,
``test_hdaqp_flags.py``); the sixteenth, on new seeds, a grouped step certified where a
held joint's column was a free one's (aloha), a row let go only once per level, a
multiplier within its error kept, a slope of round-off taken as real (unitree_h1).
``tests/test_real_robots.py`` keeps a short version of it as a test (:func:`change` at
three times its rate, 80 steps on each robot).

``--reference quadprog pyqpmad`` also solves each step with those cascades and prints
the steps where the cold solve is lexicographically worse than both (a miss the kept and
the cold solve share; :func:`fuzz`). Usage::

    MENAGERIE_ROOT=../shared/menagerie python benchmarks/fuzz_stacks.py unitree_h1 --seed 4
    MENAGERIE_ROOT=../shared/menagerie python benchmarks/fuzz_stacks.py aloha --seed 3 \
        --tol 1e-9 --reference quadprog pyqpmad
"""

from __future__ import annotations

import argparse
from typing import Any

import mink
import mujoco
import numpy as np

import diffik
from diffik.hqp.results import level_residuals
from diffik.solve.backends.hdaqp_polish import compare

DT = 0.01


def change(
    stack: diffik.Stack,
    limits: list[Any],
    full_speed: np.ndarray | None,
    poses: dict[str, tuple[np.ndarray, np.ndarray]],
    rng: np.random.Generator,
    rate: float = 1.0,
) -> str | None:
    """At most one random change of what a user sets between steps, then perhaps a goal
    moved (by 8 cm, normal): its name, or None. ``rate`` scales every chance (1: 3 % each
    for a ``VelocityLimit``'s velocities (``full_speed`` times 0.1, 0.5 or 1), a
    ``ConfigurationLimit``'s gain, a goal's orientation cost switched off or on, the
    posture's target (a joint by 0.1), 2 % the posture's cost, 6 % a goal moved)."""
    goals = list(stack.goals)
    task = stack.goals[goals[rng.integers(len(goals))]]
    velocity = [lim for lim in limits if type(lim) is mink.VelocityLimit]
    position = [lim for lim in limits if type(lim) is mink.ConfigurationLimit]
    r = rng.random()
    event = None
    if r < 0.03 * rate and velocity and full_speed is not None:
        velocity[0].limit = full_speed * float(rng.choice([0.1, 0.5, 1.0]))
        event = "velocity"
    elif r < 0.06 * rate and position:
        position[0].gain = float(rng.choice([0.3, 0.95]))
        event = "gain"
    elif r < 0.09 * rate:
        cost = np.array(task.cost)
        cost[3:] = 0.0 if cost[3] else 0.5
        task.cost[:] = cost
        event = "orientation cost"
    elif r < 0.12 * rate:
        target = np.array(stack.posture.target_q)
        target[rng.integers(target.size)] += 0.1
        stack.posture.set_target(target)
        event = "posture target"
    elif r < 0.14 * rate:
        stack.posture.cost[:] = float(rng.choice([1e-3, 1e-2, 1.0]))
        event = "posture cost"
    if rng.random() < 0.06 * rate:
        name = goals[rng.integers(len(goals))]
        stack.set_goal(name, position=poses[name][0] + rng.normal(0.0, 0.08, 3))
        event = "goal"
    return event


Start = tuple[
    diffik.Stack,
    mink.Configuration,
    list[Any],
    "np.ndarray | None",
    dict[str, tuple[np.ndarray, np.ndarray]],
]


def start(model: mujoco.MjModel) -> Start:
    """The fuzz's start on ``model``: its standard stack (gain 0.3; its own, for
    :func:`change` to change), the home configuration with every target held there, the
    stack's limits (a list, for :func:`change`), the ``VelocityLimit``'s full speed (None
    without one) and the goal poses at home: ``(stack, configuration, limits, full_speed,
    poses)``."""
    stack = diffik.make_stack(model, gain=0.3)
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    limits = list(stack.limits)
    velocity = [lim for lim in limits if type(lim) is mink.VelocityLimit]
    full_speed = velocity[0].limit.copy() if velocity else None
    return stack, configuration, limits, full_speed, stack.goal_poses(configuration)


def better_references(
    hierarchy: diffik.Hierarchy, dq: np.ndarray, references: tuple[str, ...], tol: float
) -> list[tuple[str, np.ndarray]]:
    """Each reference solver (a cascade: quadprog, pyqpmad) whose step is lexicographically
    better than ``dq`` by hdaqp's own rule (:func:`diffik.solve.backends.hdaqp_polish.compare`)
    and more than ``tol`` [rad] from it (not round-off of one point), with that step.

    Raises:
        SolverFailure: a reference failed on this hierarchy.
    """
    out = []
    for name in references:
        ref = diffik.solve_hierarchy(hierarchy, name).dq
        if float(np.abs(dq - ref).max()) > tol and compare(hierarchy, dq, ref) > 0:
            out.append((name, ref))
    return out


def fuzz(
    robot: str,
    seed: int,
    steps: int,
    solver: str | None,
    tol: float,
    references: tuple[str, ...] = (),
    rate: float = 1.0,
) -> int:
    """Run the loop; print the disagreeing steps, then how far the warm and cold level
    residuals were apart at most over the run (per level: a solver that trades a level
    for the next shows there, ``--solver daqp`` before the seventeenth session of issue
    11 by 3.3e-6 at unitree_h1's level 1); return their count. ``references``: also
    solve each step with those solvers (the reference cascades: quadprog, pyqpmad) and
    print the steps where the cold solve is lexicographically worse than every one of
    them by hdaqp's own rule (:func:`diffik.solve.backends.hdaqp_polish.compare`: the
    first level where they differ by more than round-off decides, the reference better
    by more than the tie) and more than ``tol`` from it: a miss that a kept and a cold
    solve share (on unitree_h1 steps whose feet and CoM are of condition 1e5, a cold
    step 7e-12 rad from both cascades reads 1e-13 worse at the wrists). The cascades'
    regularization trades a little of a level for the next (aloha seed 3, step 116:
    quadprog's level 2 6e-15 above hdaqp's and pyqpmad's, its posture 3e-8 below): a tie
    loose enough to hide that (1e-9 of the residual) flagged it on most runs."""
    model = diffik.load_scene(robot)
    stack, configuration, limits, full_speed, poses = start(model)
    ik = diffik.IKSolver(model, stack.levels, DT, solver, limits)
    rng = np.random.default_rng(seed)
    disagreements = 0
    apart: list[float] = []  # per level, the largest |r_k(warm) - r_k(cold)| of the run
    for k in range(steps):
        event = change(stack, limits, full_speed, poses, rng, rate)
        warm = ik.solve(configuration).dq
        hierarchy = diffik.build_hierarchy(configuration, stack.levels, DT, limits)
        cold = diffik.solve_hierarchy(hierarchy, solver).dq
        functional = diffik.solve_ik(configuration, stack.levels, DT, solver, limits)
        if not np.array_equal(functional, cold / DT):
            print(f"step {k}: the functional call differs from the cold solve")
        if references:
            try:
                beaten = better_references(hierarchy, cold, references, tol)
            except diffik.SolverFailure as exc:
                print(f"step {k}: a reference failed: {exc}")
                beaten = []
            if beaten and len(beaten) == len(references):
                disagreements += 1
                print(f"step {k} ({event or 'no change'}): cold worse than every reference")
                for name, dq in (("cold", cold), *beaten):
                    residuals = ", ".join(f"{r:.12e}" for r in level_residuals(hierarchy, dq))
                    print(f"  {name:8s} level residuals {residuals}")
        warm_r, cold_r = level_residuals(hierarchy, warm), level_residuals(hierarchy, cold)
        here = [abs(w - c) for w, c in zip(warm_r, cold_r, strict=True)]
        apart = [max(a, b) for a, b in zip(apart, here, strict=True)] if apart else here
        gap = float(np.abs(warm - cold).max())
        if gap > tol:
            disagreements += 1
            print(f"step {k} ({event or 'no change'}): warm and cold differ by {gap:.2e} rad")
            for name, values in (("warm", warm_r), ("cold", cold_r)):
                residuals = ", ".join(f"{r:.10e}" for r in values)
                print(f"  {name:5s} level residuals {residuals}")
        configuration.integrate_inplace(warm / DT, DT)
    worst = ", ".join(f"{a:.2e}" for a in apart)
    print(f"{robot}, seed {seed}: warm and cold level residuals apart by at most {worst}")
    print(f"{robot}, seed {seed}: {disagreements} of {steps} steps disagree beyond {tol:g} rad")
    return disagreements


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", help="a Menagerie robot: unitree_g1, unitree_h1, aloha, ...")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--solver", default=None, help="default: hdaqp with its backups")
    parser.add_argument("--tol", type=float, default=1e-7, help="[rad]")
    parser.add_argument(
        "--reference",
        nargs="*",
        default=(),
        help="also against these solvers' cascades (quadprog pyqpmad): worse than all of them",
    )
    parser.add_argument("--rate", type=float, default=1.0, help="scales every change's chance")
    args = parser.parse_args()
    refs = tuple(args.reference)
    fuzz(args.robot, args.seed, args.steps, args.solver, args.tol, refs, args.rate)


if __name__ == "__main__":
    main()
