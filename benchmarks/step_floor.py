"""The floor of an arm's step in Python: what the parts a step cannot skip cost, beside mink.

Issue 11 asks ``IKSolver`` for at most 0.35 x mink's weighted step on a 7-dof arm (pose,
posture, ``ConfigurationLimit`` and ``VelocityLimit``). This measures, on the robot
benchmark's run of ``robot-<robot>`` (its goals, a kept ``IKSolver`` stepping the
configuration), at every ``--every``-th state and in one process, blocks of each in turn
(the fastest of ``--repeat`` blocks of ``--number`` calls, the order rotated by state):

- ``mink``: ``mink.solve_ik`` on the stack's weighted tasks (posture cost 1e-2), daqp:
  the benchmark's peer;
- ``IKSolver``: ``IKSolver.solve_v`` at that state (the kept solver's warm path: the
  same call again; in the loop the benchmark times, its first call at a state);
- ``update``: ``mink.Configuration.update`` (forward kinematics), timed in the benchmark;
- ``build``: ``IKSolver.build`` (the rows of the tasks and limits, in place);
- ``one QP``: a single ``daqp.solve`` of the whole step as one plain QP, the first level
  as equality rows, the last as the objective (``A_p^T A_p``, a posture: definite), the
  box as DAQP's simple bounds. Where the first level's optimum meets the box it is the
  lexicographic optimum; elsewhere DAQP proves it infeasible. No proof of ranks or
  optimality, no check of the answer, no fallback: what is left when everything that
  makes the answer exact and safe is taken away.

Printed: each part's median [us] and its ratio to mink's, ``update + build + one QP``
against mink's (the floor of a step that reuses mink's tasks and DAQP), and, on the
states where the one QP succeeds, its largest distance to ``IKSolver``'s answer [rad].
Only for arm stacks of two levels with box limits. Usage::

    MENAGERIE_ROOT=... python benchmarks/step_floor.py [kuka_iiwa_14] [--run 1]
"""

from __future__ import annotations

import argparse
import timeit
from collections.abc import Callable
from typing import Any

import daqp
import numpy as np

import diffik
from diffik.bench.robots import MinkStack, RobotEpisode, robot_scenarios, unavailable

PARTS = ("mink", "IKSolver", "update", "build", "one QP")


def _best(call: Callable[[], Any], number: int, repeat: int) -> float:
    """The fastest of ``repeat`` blocks of ``number`` calls, per call [us]."""
    return min(timeit.repeat(call, number=number, repeat=repeat)) / number * 1e6


def _calls(
    peer: MinkStack, ik: diffik.IKSolver, episode: RobotEpisode, robot: str
) -> dict[str, Callable[[], Any]]:
    """The parts of :data:`PARTS` at the episode's current state, as calls."""
    cfg, dt = episode.configuration, episode.dt
    h = ik.build(cfg, dt)
    if h.box is None or (h.general is not None and h.general.size):
        raise SystemExit(f"{robot}: limits other than a box; this floor is for a box")
    top, last = h.levels[0], h.levels[-1]
    s_mat, s_vec = top.A.copy(), top.b.copy()
    hess, f = last.A.T @ last.A, -(last.b @ last.A)
    lb, ub = h.box[0].copy(), h.box[1].copy()
    upper, lower = np.concatenate([ub, s_vec]), np.concatenate([lb, s_vec])
    sense = np.zeros(upper.size, dtype=np.int32)
    sense[ub.size :] = 5  # equality rows: active and immutable
    return {
        "mink": lambda: peer.step(episode),
        "IKSolver": lambda: ik.solve_v(cfg, dt),
        "update": cfg.update,
        "build": lambda: ik.build(cfg, dt),
        "one QP": lambda: daqp.solve(hess, f, s_mat, upper, lower, sense),
    }


def measure(
    robot: str, run: int, every: int, number: int, repeat: int
) -> tuple[dict[str, list[float]], float, int]:
    """Each part's time at the sampled states [us], the largest ``|dq_QP - dq_IKSolver|``
    where the one QP succeeded, and on how many states it did."""
    scenario = next(s for s in robot_scenarios() if s.name == f"robot-{robot}")
    episode = scenario.build(run)
    assert isinstance(episode, RobotEpisode)  # a robot scenario's
    if len(episode.levels) != 2:
        raise SystemExit(f"{robot}: {len(episode.levels)} levels; this floor is for two")
    peer = MinkStack()
    peer.prepare(episode)
    ik = diffik.IKSolver(episode.model, episode.levels, episode.dt, "hdaqp", episode.limits)
    times: dict[str, list[float]] = {part: [] for part in PARTS}
    gap, solved = 0.0, 0
    for k in range(scenario.steps):
        episode.begin_step(k)
        if k % every == 0:
            calls = _calls(peer, ik, episode, robot)
            for part in PARTS[k % len(PARTS) :] + PARTS[: k % len(PARTS)]:
                times[part].append(_best(calls[part], number, repeat))
            x, _, flag, _ = calls["one QP"]()
            if int(flag) in (1, 2):
                solved += 1
                dq = ik.solve_v(episode.configuration, episode.dt) * episode.dt
                gap = max(gap, float(np.abs(np.asarray(x) - dq).max()))
        episode.advance(ik.solve_v(episode.configuration, episode.dt) * episode.dt)
    return times, gap, solved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", nargs="?", default="kuka_iiwa_14")
    parser.add_argument("--run", type=int, default=1, help="the benchmark run (its goals)")
    parser.add_argument("--every", type=int, default=6, help="sample every N-th state")
    parser.add_argument("--number", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    why = unavailable(args.robot)
    if why:
        raise SystemExit(why)
    times, gap, solved = measure(args.robot, args.run, args.every, args.number, args.repeat)
    med = {part: float(np.median(v)) for part, v in times.items()}
    print(f"{args.robot}, run {args.run}: {len(times['mink'])} states, medians [us]")
    for part in PARTS:
        print(f"  {part:9s} {med[part]:7.1f}   {med[part] / med['mink']:.2f} x mink")
    floor = med["update"] + med["build"] + med["one QP"]
    print(f"  update + build + one QP {floor:.1f} us = {floor / med['mink']:.2f} x mink")
    print(f"  the one QP succeeded on {solved} states, within {gap:.1e} rad of IKSolver's")


if __name__ == "__main__":
    main()
