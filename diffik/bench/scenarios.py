"""The benchmark's scenarios (generators of episodes) and its method catalogue.

Every scenario runs the seed's levels or their extensions on a diffik scene,
closed loop, kinematic mode. Unless stated, level 1 is the seed's tip task
``VelocityTask("tip", axes="xy", gain=0.8, max_move=2.0)``, level 2 the seed's
joint target ``JointTargetTask(model, 0, mask=1, gain=0.8, formulation="seed")``,
and the hard limits are the joint range (``mink.ConfigurationLimit``) and the
scene's velocity limits (``diffik.velocity_limit``).

=================  ====================================================================
seed               planar3 from q = 0 (singular) to the seed's target (3, 3)
circle             planar3 tracking a circle (feed-forward plus feedback)
joint-limit        planar3 with joint 2 limited to +-1.5 rad: the target (3, 3) drives it
                   into its limit
singular           planar3 from nearly stretched to a target at 99.6 % of the reach
unreachable        planar3 toward the seed's unreachable (20, 0)
arm7-seed          arm7: tip position (xyz) and joint target, random reachable targets
arm7-poses         arm7: pose (position and orientation), posture, damping; all limits;
                   random reachable poses
scale-planarN      planar arms of N = 3, 7, 15, 30, 50 links (``load_scene("planarN")``)
levels-2/3/4       planar7 with 2, 3, 4 levels: the tip, then the last 1, 2 or 3 of
                   (joint 1 to 0.5 rad, joints 2-3 to 0, the seed's posture)
robot-<name>       the Menagerie robots unitree_g1, unitree_h1, kuka_iiwa_14, aloha with
                   their standard stacks against mink (:mod:`diffik.bench.robots`)
=================  ====================================================================

Random targets are seeded by the run index, so every method of a run sees
the same targets. This module is the catalogue the runner loads
(``get_scenario``, ``scenario_names``, ``method_keys``, ``make_method``,
``solver_names``); ``benchmarks/scenarios.py`` re-exports it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput
from ..scenes import PLANAR3_LINKS, load_scene, planar_arm_xml, planar_links, velocity_limit
from ..solve.registry import available_solvers
from ..tasks import JointTargetTask, VelocityTask
from .episode import MujocoEpisode, SeedStep
from .methods import BASELINE, MINK_SOLVERS, MINK_WEIGHTS, make_method, mink_method_name
from .protocol import Scenario
from .robots import robot_method_keys, robot_scenarios, unavailable

__all__ = [
    "SCALING_LINKS",
    "get_scenario",
    "make_method",
    "method_keys",
    "scenario_names",
    "scenario_unavailable",
    "solver_names",
]

#: Link counts of the scaling scenarios.
SCALING_LINKS = (3, 7, 15, 30, 50)
#: The seed's gains and clamp.
ALPHA = BETA = 0.8
MAX_MOVE = 2.0
#: Control period [s] of the planar scenarios and of arm7.
DT_PLANAR = 0.05
DT_ARM7 = 0.01
#: Methods run with --quick (besides the baseline), unless --solver asks for others.
QUICK_SOLVERS = ("closed-form", "hdaqp", "daqp", "quadprog", "osqp")


#: Start of the circle scenario [rad]; the circle starts at this pose's tip.
CIRCLE_Q0 = np.array([0.3, 1.2, 1.0])


def _tip(links: tuple[float, ...], q: np.ndarray) -> tuple[float, float]:
    """Tip (x, y) [m] of a planar arm: ``sum_i l_i (cos, sin)(q_1 + ... + q_i)``."""
    angles = np.cumsum(q)
    lengths = np.asarray(links)
    return float(lengths @ np.cos(angles)), float(lengths @ np.sin(angles))


def _model(scene: str) -> mujoco.MjModel:
    """The scene's model, compiled for each episode (a few ms; no module-level cache, so
    no episode sees another's model)."""
    if scene == "planar3-limited":
        ranges = [(-3.5, 3.5), (-1.5, 1.5), (-3.5, 3.5)]
        return mujoco.MjModel.from_xml_string(
            planar_arm_xml(PLANAR3_LINKS, ranges=ranges, name=scene)
        )
    return load_scene(scene)


def _limits(model: mujoco.MjModel) -> list[mink.Limit]:
    return [mink.ConfigurationLimit(model), velocity_limit(model)]


def _planar(
    scene: str,
    q0: np.ndarray | Callable[[int], np.ndarray],
    target: tuple[float, float],
    extra: Callable[[mujoco.MjModel], list[list[Any]]] | None = None,
    circle: tuple[float, float] | None = None,
) -> Callable[[int], MujocoEpisode]:
    """Episode builder of a planar scenario: seed levels (or ``extra`` below level 1)."""

    def build(run: int) -> MujocoEpisode:
        model = _model(scene)
        n = model.nv
        start = q0(n) if callable(q0) else np.asarray(q0, dtype=float)
        tip = VelocityTask("tip", axes="xy", gain=ALPHA, max_move=MAX_MOVE)
        goal = np.array([target[0], target[1], 0.0])
        tip.set_target(position=goal)
        lower = (
            extra(model)
            if extra is not None
            else [[JointTargetTask(model, np.zeros(n), gain=BETA, formulation="seed")]]
        )
        seed = SeedStep(
            "tip", (0, 1), ALPHA, BETA, MAX_MOVE, np.zeros(n), np.ones(n),
            planar_links(model), goal.copy(), np.zeros(3),
        )  # fmt: skip
        schedule = None
        if circle is not None:
            radius, omega = circle
            center = goal - np.array([radius, 0.0, 0.0])

            def schedule(k: int, t: float) -> None:
                c, s = np.cos(omega * t), np.sin(omega * t)
                seed.target = center + radius * np.array([c, s, 0.0])
                seed.velocity = radius * omega * np.array([-s, c, 0.0])
                tip.set_target(seed.target, velocity=np.r_[seed.velocity, 0.0, 0.0, 0.0])

        return MujocoEpisode(
            model, start, [[tip], *lower], _limits(model), DT_PLANAR, schedule, seed
        )

    return build


def _levels(count: int) -> Callable[[mujoco.MjModel], list[list[Any]]]:
    def lower(model: mujoco.MjModel) -> list[list[Any]]:
        n = model.nv
        mask1 = np.eye(n)[0]
        mask23 = np.eye(n)[1] + np.eye(n)[2]
        joint1 = JointTargetTask(model, 0.5 * mask1, mask1, gain=BETA, formulation="masked")
        joints23 = JointTargetTask(model, np.zeros(n), mask23, gain=BETA, formulation="masked")
        posture = JointTargetTask(model, np.zeros(n), gain=BETA, formulation="seed")
        lower_levels: list[list[Any]] = [[joint1], [joints23], [posture]]
        return lower_levels[len(lower_levels) - (count - 1) :]

    return lower


def _arm7(pose: bool) -> Callable[[int], MujocoEpisode]:
    """arm7 toward a random reachable target: the tip pose of a random q (seeded by run)."""

    def build(run: int) -> MujocoEpisode:
        model = _model("arm7")
        data = mujoco.MjData(model)
        home = np.array(model.key("home").qpos)
        rng = np.random.default_rng(1000 + run)
        lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
        data.qpos[:] = np.clip(home + rng.uniform(-0.6, 0.6, model.nq), 0.8 * lo, 0.8 * hi)
        mujoco.mj_kinematics(model, data)
        goal = np.array(data.site("tip").xpos)
        rotation = np.array(data.site("tip").xmat).reshape(3, 3)
        limits = _limits(model)
        if pose:
            tip = VelocityTask("tip", axes="pose", gain=ALPHA, max_move=0.2)
            tip.set_target(position=goal, orientation=rotation)
            posture = mink.PostureTask(model, cost=1.0)
            posture.set_target(home)
            levels: list[list[Any]] = [[tip], [posture], [mink.DampingTask(model, cost=1.0)]]
        else:
            tip = VelocityTask("tip", axes="xyz", gain=ALPHA, max_move=0.2)
            tip.set_target(position=goal)
            levels = [[tip], [JointTargetTask(model, home, gain=BETA, formulation="seed")]]
        seed = SeedStep(
            "tip", (0, 1, 2), ALPHA, BETA, 0.2, home, np.ones(model.nv), None, goal, np.zeros(3)
        )
        return MujocoEpisode(model, home, levels, limits, DT_ARM7, None, seed)

    return build


def _catalogue() -> dict[str, Scenario]:
    planar = frozenset({"planar3"})
    out = [
        Scenario("seed", "the seed's experiment 1: planar3, q = 0 to (3, 3)", "planar3",
                 _planar("planar3", np.zeros(3), (3.0, 3.0)), 80, 20,
                 tags=planar | {"seed", "limits"}, nlinks=3, trace=True),
        Scenario("circle", "planar3 tracks a circle of radius 2 m at 0.5 Hz", "planar3",
                 _planar("planar3", CIRCLE_Q0, _tip(PLANAR3_LINKS, CIRCLE_Q0),
                         circle=(2.0, np.pi)), 120, 30,
                 tracking=True, tags=planar | {"limits"}, nlinks=3, trace=True),
        Scenario("joint-limit", "planar3, joint 2 limited to +-1.5 rad, target (3, 3)",
                 "planar3-limited", _planar("planar3-limited", np.zeros(3), (3.0, 3.0)), 80, 20,
                 tags=planar | {"limits"}, nlinks=3, trace=True),
        Scenario("singular", "planar3 nearly stretched, target at 99.6 % of the reach",
                 "planar3", _planar("planar3", np.array([0.0, 0.05, 0.05]),
                                    (11.95 * np.cos(0.3), 11.95 * np.sin(0.3))), 80, 20,
                 tags=planar | {"limits"}, nlinks=3),
        Scenario("unreachable", "planar3 toward the seed's unreachable (20, 0)", "planar3",
                 _planar("planar3", np.array([0.3, -0.2, 0.4]), (20.0, 0.0)), 80, 20,
                 tags=planar | {"limits"}, nlinks=3, trace=True),
        Scenario("arm7-seed", "arm7: tip position and joint target, random reachable targets",
                 "arm7", _arm7(pose=False), 80, 20, tags=frozenset({"arm7", "limits"}),
                 nlinks=7),
        Scenario("arm7-poses", "arm7: pose, posture, damping, all limits, random poses",
                 "arm7", _arm7(pose=True), 150, 20, tags=frozenset({"arm7", "limits"}),
                 nlinks=7, nlevels=3),
    ]  # fmt: skip
    for n in SCALING_LINKS:
        out.append(
            Scenario(f"scale-planar{n}", f"planar{n} ({n} links), seed levels, to (3, 3)",
                     f"planar{n}", _planar(f"planar{n}", lambda count: np.full(count, 2.0 / count),
                                           (3.0, 3.0)), 60, 15,
                     tags=frozenset({"scaling", "limits"}), nlinks=n, group="scaling")
        )  # fmt: skip
    for count in (2, 3, 4):
        out.append(
            Scenario(f"levels-{count}", f"planar7 with {count} levels, to (3, 3)", "planar7",
                     _planar("planar7", np.full(7, 0.3), (3.0, 3.0), extra=_levels(count)),
                     60, 15, tags=frozenset({"levels", "limits"}), nlinks=7, nlevels=count,
                     group="levels")
        )  # fmt: skip
    out += robot_scenarios()
    return {s.name: s for s in out}


SCENARIOS: dict[str, Scenario] = _catalogue()


def scenario_names() -> list[str]:
    """Every scenario's name, in catalogue order."""
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``.

    Raises:
        InvalidInput: no such scenario (the message lists them).
    """
    if name not in SCENARIOS:
        raise InvalidInput(f"unknown scenario {name!r}: expected one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def scenario_unavailable(name: str) -> str | None:
    """Why scenario ``name`` cannot run here (a Menagerie robot not on disk), or None."""
    scenario = get_scenario(name)
    if "robot" not in scenario.tags:
        return None
    return unavailable(scenario.scene)


def solver_names() -> list[str]:
    """Every solver name a method can have: the baseline's, diffik's, qpsolvers'."""
    return [BASELINE[1], *available_solvers()]


def method_keys(scenario: Scenario, quick: bool = False) -> list[tuple[str, str]]:
    """The ``(method, solver)`` pairs run on ``scenario``, the baseline first.

    Full: the baseline, the closed form, DAQP's hierarchy, the cascade with every
    installed qpsolvers solver, and mink at each posture weight with daqp and osqp
    (unless a level holds soft inequalities). Quick: :data:`QUICK_SOLVERS` only.
    A real-robot scenario (tag ``"robot"``) has its own list,
    :func:`diffik.bench.robots.robot_method_keys`: the weighted peer first.
    """
    if "robot" in scenario.tags:
        return robot_method_keys(quick)
    keys: list[tuple[str, str]] = [BASELINE, ("closed-form", "closed-form"), ("hdaqp", "hdaqp")]
    keys += [("cascade", s) for s in available_solvers() if s not in ("closed-form", "hdaqp")]
    if not scenario.soft_inequalities:
        keys += [(mink_method_name(w), s) for s in MINK_SOLVERS for w in MINK_WEIGHTS]
    if quick:
        keys = [k for k in keys if k == BASELINE or k[1] in QUICK_SOLVERS]
    return keys
