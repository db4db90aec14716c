"""Closed loops on real robots (MuJoCo Menagerie), for every tight backend (issue 9, item 4).

For unitree_g1 and unitree_h1 (humanoid stack: feet and CoM, then the hands' positions,
then posture), kuka_iiwa_14 (arm stack: the attachment site's pose, then posture) and
aloha (dual stack: one gripper, the other, posture; a ``diffik.StepCollisionAvoidanceLimit``
between the arms), with the stack's ``ConfigurationLimit`` and 3 rad/s ``VelocityLimit``:

- :data:`GOALS` random reachable goals (seeded ``numpy.random.default_rng``): the goal
  frames' poses (humanoids: the hands' positions) by forward kinematics of the home
  keyframe with the arm joints moved by up to :data:`SPREAD` rad, kept :data:`MARGIN`
  inside their ranges (the dual arm's two arms kept apart);
- each goal a closed loop from the home keyframe: :data:`STEPS` steps of
  :class:`diffik.IKSolver` with the solver named and ``fallback=False`` (a failure raises),
  ``configuration.integrate_inplace(v, DT)``;
- asserted: no exception and no fallback; goals reached at least as often as mink's
  weighted solve of the same tasks (``stack.weighted(1e-2)``, ``mink.solve_ik(...,
  "daqp", limits=stack.limits)``) on the same goals, a humanoid's goal counting only if
  the feet and CoM stayed within :data:`HELD_TOL` of their start throughout; every
  limited hinge and slide joint (by qpos address) within its range to :data:`RANGE_TOL`;
  level 1 unchanged by the lower levels (strictness) at :data:`CHECKS` states of every
  goal's loop: the level-1 residual ``|A_1 dq - b_1|`` of the full hierarchy's step
  equals that of level 1 solved alone with the same limits to :data:`STRICT_TOL`
  (absolute in the step's units [rad, m]: every ``|b_1|`` here is below 1, so this is
  also the bound relative to ``max(1, |b_1|)``); on a humanoid, diffik's worst foot and
  CoM drift below 2 mm and mink's more than 10 times diffik's (both printed: ``pytest -s``).
- the closed form refuses limits: it is checked for strictness without limits, and
  against ``hdaqp`` without limits (same level-1 residual, same step).

- :func:`test_humanoid_feet_hold_where_minks_weighted_feet_slide`: hdaqp's worst feet/CoM
  drift on G1 and H1 next to mink's (the same goals), printed.
- :func:`test_hdaqp_is_the_exact_lexicographic_optimum`: hdaqp's every level against an
  exact reference proved by its KKT conditions, on fuzzed steps.

Known defects these tests find are strict xfails (:data:`KNOWN`, empty now): a fix
turns them into failures, and the entry is removed. Runtime about 10 s serial.
Every test skips, saying why, when the Menagerie robot is not on disk (tests/conftest.py).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import mink
import mujoco
import numpy as np
import pytest
import scipy.optimize

import diffik
import diffik.solve.backends.cascade as cascade
import diffik.solve.backends.hdaqp as hdaqp
import diffik.solve.backends.separable as separable
from benchmarks.fuzz_stacks import better_references, change, start
from diffik.hqp.results import level_residuals
from diffik.solve.registry import tight_solvers
from tests.conftest import load_menagerie_model, menagerie_skip_reason
from tests.helpers.hqp_helpers import count_answers, lexicographically_better
from tests.helpers.lexicographic import lexicographic_box

DT = 0.01
#: Goals per robot and steps per goal.
GOALS, STEPS = 3, 40
#: Strictness is checked at these steps of every goal's loop.
CHECKS = (0, 5, 20)
#: Largest change of a moved joint from the home keyframe [rad], and how far inside its
#: range a moved joint stays [rad].
SPREAD, MARGIN = 0.4, 0.05
#: A goal is reached when its frame is this close to the target [m] and, for 6-D goals,
#: this close in orientation [rad].
POSITION_TOL, ORIENTATION_TOL = 1e-3, 1e-2
#: A humanoid's goal counts only if the feet and CoM stayed this close to their start [m].
HELD_TOL = 2e-3
#: Joint range tolerance [rad, m] and strictness tolerance [rad, m] (see the module doc).
RANGE_TOL, STRICT_TOL = 1e-6, 1e-8
SEED = 9
#: hdaqp's step against the closed form's without limits (relative to max(1, |dq|)): its
#: tabled tolerance (measured 1.1e-14 to 3.6e-8 on unitree_g1, kuka_iiwa_14 and aloha).
STEP_TOL = 1e-7

ROBOTS = ("unitree_g1", "unitree_h1", "kuka_iiwa_14", "aloha")
LIMITED = [s for s in tight_solvers() if s != "closed-form"]
#: The independent references of the exactness check (their own cascades).
REFERENCES = ("quadprog", "pyqpmad")

_HINGE_SLIDE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


@dataclass
class Run:
    """What a closed loop over the goals measured."""

    reached: list[bool] = field(default_factory=list)
    held: float = 0.0  # worst feet/CoM distance from the start [m] (0 without held tasks)
    range_excess: float = 0.0  # worst joint beyond its range [rad or m]
    leakage: float = 0.0  # worst |r_1(full) - r_1(level 1 alone)| [rad or m]
    final: list[dict[str, tuple[float, float | None]]] = field(default_factory=list)

    @property
    def successes(self) -> int:
        return sum(self.reached)


@functools.cache
def _robot(name: str) -> tuple[mujoco.MjModel, diffik.Stack]:
    model = load_menagerie_model(name)
    return model, diffik.make_stack(model)


def robot(name: str) -> tuple[mujoco.MjModel, diffik.Stack]:
    """The robot's default scene and its standard stack (skips when not on disk)."""
    reason = menagerie_skip_reason(name)
    if reason is not None:
        pytest.skip(reason)
    return _robot(name)


def moved_joints(model: mujoco.MjModel, stack: diffik.Stack) -> list[int]:
    """The joints a goal moves: a humanoid's shoulders and elbows, an arm's hinges."""
    hinges = [j for j in range(model.njnt) if int(model.jnt_type[j]) in _HINGE_SLIDE]
    if stack.kind == "humanoid":
        return [j for j in hinges if any(w in model.joint(j).name for w in ("shoulder", "elbow"))]
    return [j for j in hinges if int(model.jnt_type[j]) == _HINGE_SLIDE[0]]


def _apart(model: mujoco.MjModel, stack: diffik.Stack, data: mujoco.MjData) -> bool:
    """Whether every geom pair the collision limit watches is at least 5 cm apart."""
    for limit in stack.limits:
        if isinstance(limit, mink.CollisionAvoidanceLimit):
            for g1, g2 in limit.geom_id_pairs:
                if mujoco.mj_geomDistance(model, data, g1, g2, 0.05, None) < 0.05:
                    return False
    return True


@functools.cache
def goals(name: str) -> list[dict[str, tuple[np.ndarray, np.ndarray]]]:
    """:data:`GOALS` reachable goals: per goal frame (position (3,) [m], rotation (3, 3))."""
    model, stack = robot(name)
    rng = np.random.default_rng(SEED)
    home = diffik.home_configuration(model)
    joints = moved_joints(model, stack)
    out: list[dict[str, tuple[np.ndarray, np.ndarray]]] = []
    while len(out) < GOALS:
        q = home.q.copy()
        for j in joints:
            adr = int(model.jnt_qposadr[j])
            lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-math.inf, math.inf)
            q[adr] = np.clip(q[adr] + rng.uniform(-SPREAD, SPREAD), lo + MARGIN, hi - MARGIN)
        configuration = mink.Configuration(model, q)
        if not _apart(model, stack, configuration.data):
            continue
        out.append(stack.goal_poses(configuration))
    return out


def _limited_joints(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos addresses, lower, upper) of the limited hinge and slide joints."""
    joints = [
        j
        for j in range(model.njnt)
        if model.jnt_limited[j] and int(model.jnt_type[j]) in _HINGE_SLIDE
    ]
    adr = model.jnt_qposadr[joints]
    return adr, model.jnt_range[joints, 0], model.jnt_range[joints, 1]


def _reached(stack: diffik.Stack, errors: dict[str, tuple[float, float | None]]) -> bool:
    """Whether every goal frame is within POSITION_TOL (and ORIENTATION_TOL) of its target."""
    for goal in stack.goals:
        position, orientation = errors[goal]
        if position > POSITION_TOL or (orientation is not None and orientation > ORIENTATION_TOL):
            return False
    return True


def level1_leakage(configuration: mink.Configuration, stack: diffik.Stack, solver: str) -> float:
    """``|r_1(full hierarchy's step) - r_1(level 1 alone)|`` at ``configuration``."""
    limits = [] if solver == "closed-form" else stack.limits
    full = diffik.build_hierarchy(configuration, stack.levels, DT, limits)
    alone = diffik.build_hierarchy(configuration, stack.levels[:1], DT, limits)
    r_full = diffik.solve_hierarchy(full, solver, fallback=False).level_residuals[0]
    r_alone = diffik.solve_hierarchy(alone, solver, fallback=False).level_residuals[0]
    return abs(r_full - r_alone)


def run(name: str, solver: str | None, checks: bool = True) -> Run:
    """The closed loop over :func:`goals` with ``solver`` (``None``: mink's weighted solve);
    ``checks``: measure the strictness leakage at the steps :data:`CHECKS`."""
    model, stack = robot(name)
    adr, lo, hi = _limited_joints(model)
    ik = None
    if solver is not None:
        ik = diffik.IKSolver(model, stack.levels, DT, solver, stack.limits, fallback=False)
    weighted = stack.weighted(1e-2)
    out = Run()
    for poses in goals(name):
        configuration = diffik.home_configuration(model)
        stack.hold(configuration)
        for goal, (position, rotation) in poses.items():
            stack.set_goal(goal, position=position, orientation=rotation)
        held = 0.0
        for step in range(STEPS):
            if ik is None or solver is None:
                v = mink.solve_ik(configuration, weighted, DT, "daqp", limits=stack.limits)
            else:
                if checks and step in CHECKS:
                    out.leakage = max(out.leakage, level1_leakage(configuration, stack, solver))
                result = ik.solve(configuration)
                assert result.fallback is None, (name, solver, step, result.fallback)
                v = result.v
            configuration.integrate_inplace(v, DT)
            errors = stack.errors(configuration)
            held = max([held, *(errors[n][0] for n in stack.held)])
            q = configuration.q[adr]
            out.range_excess = max(out.range_excess, float(np.max(q - hi)), float(np.max(lo - q)))
        out.held = max(out.held, held)
        out.final.append(errors)
        out.reached.append(_reached(stack, errors) and held <= HELD_TOL)
    return out


@functools.cache
def mink_run(name: str) -> Run:
    """mink's weighted solve over the same goals (computed once per robot and process)."""
    return run(name, None)


#: Fixed, and kept as a record: hdaqp leaked level 1 on unitree_h1 by up to 1.6e-6 (DAQP's
#: rho_soft 1e-6 biased the soft levels and with them its active bounds); rho_soft 1e-8 and
#: the polish to the exact optimum of its active set (diffik.solve.backends.hdaqp_polish.polish)
#: brought it to 5e-11 (tests/test_hdaqp_exact.py keeps the captured step).
#: Known defects, found by these tests (strict: a fix makes them fail, remove the entry).
KNOWN: dict[tuple[str, str], str] = {}


def cases() -> list[object]:
    """Every (robot, limited tight solver), the known defects marked strict xfail."""
    out: list[object] = []
    for name in ROBOTS:
        for solver in LIMITED:
            reason = KNOWN.get((name, solver))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            out.append(pytest.param(name, solver, marks=marks, id=f"{name}-{solver}"))
    return out


@pytest.mark.parametrize(("name", "solver"), cases())
def test_closed_loop_on_a_real_robot(name: str, solver: str) -> None:
    ours, theirs = run(name, solver), mink_run(name)
    print(
        f"\n{name} {solver}: reached {ours.successes}/{GOALS} (mink {theirs.successes}/{GOALS}),"
        f" held {ours.held:.3g} m (mink {theirs.held:.3g} m), range excess"
        f" {ours.range_excess:.3g} (mink {theirs.range_excess:.3g}), leakage {ours.leakage:.3g}"
    )
    assert ours.successes >= theirs.successes, (ours.final, theirs.final)
    assert ours.range_excess <= RANGE_TOL
    assert ours.leakage <= STRICT_TOL
    _, stack = robot(name)
    if stack.kind == "humanoid":
        assert ours.held < HELD_TOL
        assert theirs.held > 10 * ours.held


@pytest.mark.parametrize(
    "name",
    [n for n in ROBOTS],
)
def test_closed_form_is_strict_and_matches_hdaqp_without_limits(name: str) -> None:
    """The closed form refuses limits: without them, at states of a closed-form loop, level
    1 alone and the full hierarchy leave the same level-1 residual (to STRICT_TOL), and
    hdaqp without limits gives the same level-1 residual (to STRICT_TOL) and step (to
    :data:`STEP_TOL` relative to max(1, |dq|))."""
    model, stack = robot(name)
    ik = diffik.IKSolver(model, stack.levels, DT, "closed-form", [], fallback=False)
    leakage = disagreement = step_gap = 0.0
    for poses in goals(name):
        configuration = diffik.home_configuration(model)
        stack.hold(configuration)
        for goal, (position, rotation) in poses.items():
            stack.set_goal(goal, position=position, orientation=rotation)
        for step in range(max(CHECKS) + 1):
            if step in CHECKS:
                leakage = max(leakage, level1_leakage(configuration, stack, "closed-form"))
                full = diffik.build_hierarchy(configuration, stack.levels, DT, [])
                ours = diffik.solve_hierarchy(full, "closed-form", fallback=False)
                daqp = diffik.solve_hierarchy(full, "hdaqp", fallback=False)
                disagreement = max(
                    disagreement, abs(ours.level_residuals[0] - daqp.level_residuals[0])
                )
                scale = max(1.0, float(np.max(np.abs(ours.dq))))
                step_gap = max(step_gap, float(np.max(np.abs(ours.dq - daqp.dq))) / scale)
            result = ik.solve(configuration)
            assert result.fallback is None
            configuration.integrate_inplace(result.v, DT)
    print(
        f"\n{name} closed-form: leakage {leakage:.3g}, |r_1 - r_1(hdaqp)| {disagreement:.3g}, "
        f"step gap to hdaqp {step_gap:.3g}"
    )
    assert leakage <= STRICT_TOL
    assert disagreement <= STRICT_TOL
    assert step_gap <= STEP_TOL


@pytest.mark.parametrize("name", ["unitree_g1", "unitree_h1"])
def test_humanoid_feet_hold_where_minks_weighted_feet_slide(name: str) -> None:
    """The default backend (named: hdaqp) against mink on the same goals: the worst distance
    of a foot or the CoM from its start over the whole run (printed with ``pytest -s``)."""
    ours, theirs = run(name, "hdaqp", checks=False), mink_run(name)
    print(f"\n{name}: worst feet/CoM drift diffik {ours.held:.3g} m, mink {theirs.held:.3g} m")
    assert ours.held < HELD_TOL  # measured: G1 0.61 mm, H1 0.34 mm
    assert theirs.held > 10 * ours.held  # measured: G1 5.7 cm, H1 7.3 cm


#: quadprog's and pyqpmad's cascades are the reference at a step where their steps agree to
#: REF_AGREE [rad] (they are good to about 1e-10 on unitree_g1: their regularization,
#: diffik.solve.backends.cascade.REGULARIZATION, sets that floor; 1e-17 elsewhere). There
#: hdaqp's step must be within EXACT_TOL [rad] of the nearer one, or better
#: lexicographically (the cascades' own inexactness: on kuka_iiwa_14 both left the pose at
#: 2.1e-10 where hdaqp meets it to 4e-17) and within the hard rows to EXCESS_TOL [rad].
#: Measured: within 1e-12 of them on every robot.
REF_AGREE, EXACT_TOL, EXCESS_TOL = 1e-10, 1e-10, 1e-13
#: Residual norms closer than this [rad, m] are equal in that comparison.
LEVEL_TIE = 1e-13


#: The kept solvers checked against the reference cascades: hdaqp on every robot, and the
#: daqp cascade where it takes the arm-by-arm path too (aloha).
KEPT = [(name, "hdaqp") for name in ROBOTS] + [("aloha", "daqp")]


@pytest.mark.parametrize(("name", "solver"), KEPT)
def test_the_kept_solver_is_the_reference_cascades_with_limits(
    name: str, solver: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """hdaqp through a kept ``IKSolver`` (its guesses and warm DAQP models, the way a loop
    uses it) over the closed loops of :func:`goals`: at every step where quadprog's and
    pyqpmad's cascades agree (REF_AGREE), their step (EXACT_TOL) or a better one. Found by
    this check on the robot benchmark's runs, before the fixes: unitree_h1's posture
    7.6e-10 above its optimum (the step 5.9e-8 off) where DAQP had it as its objective,
    aloha's steps 3.0e-9 and 3.8e-10 off where DAQP's answer beat the polish by a tie or by
    an excess over a limit (tests/solve/test_hdaqp_exact.py keeps those steps). On aloha
    the steps where a limit held a gripper are solved arm by arm
    (:mod:`diffik.solve.backends.separable`; measured: 51 of 52 tried), on the others never;
    the daqp cascade takes the same path there (:data:`KEPT`; measured: 51 steps, the
    worst gap 2.0e-14, where its level-by-level QPs were 5.9e-11 off in the benchmark).
    On unitree_g1 the steps with the feet, CoM and palms met and a limit holding the
    posture are one QP on ``dq`` (:mod:`diffik.solve.backends.stacked`; measured: 84 of
    120), on the others never (H1's 21 rows above leave 4 of 25 directions: too few)."""
    # Each backend's own calls: the cascade's of separable_step and stacked_step (a step:
    # an array), hdaqp's wrappers of them (a step: a tuple with its excess).
    module, group_fn, stack_fn = {
        "daqp": (cascade, "separable_step", "stacked_step"),
        "hdaqp": (hdaqp, "_separable", "_stacked"),
    }[solver]
    grouped = count_answers(monkeypatch, module, group_fn)
    stacked: list[bool] = []
    real_stacked = getattr(module, stack_fn)

    def counted_stacked(*args: Any) -> Any:
        out = real_stacked(*args)
        stacked.append(out is not None and out is not False)
        return out

    monkeypatch.setattr(module, stack_fn, counted_stacked)
    model, stack = robot(name)
    ik = diffik.IKSolver(model, stack.levels, DT, solver, stack.limits, fallback=False)
    compared, worst = 0, 0.0
    for poses in goals(name):
        configuration = diffik.home_configuration(model)
        stack.hold(configuration)
        for goal, (position, rotation) in poses.items():
            stack.set_goal(goal, position=position, orientation=rotation)
        for _ in range(STEPS):
            h = diffik.build_hierarchy(configuration, stack.levels, DT, stack.limits)
            result = ik.solve(configuration)
            assert result.fallback is None
            refs = [diffik.solve_hierarchy(h, s, fallback=False).dq for s in REFERENCES]
            if float(np.max(np.abs(refs[0] - refs[1]))) <= REF_AGREE:
                compared += 1
                gap = min(float(np.max(np.abs(result.dq - ref))) for ref in refs)
                if gap > EXACT_TOL:
                    assert lexicographically_better(h, result.dq, refs[0], LEVEL_TIE, EXCESS_TOL), (
                        name,
                        gap,
                    )
                else:
                    worst = max(worst, gap)
            configuration.integrate_inplace(result.v, DT)
    print(
        f"\n{name} {solver}: {compared} of {GOALS * STEPS} steps compared, worst gap {worst:.3g},"
        f" {sum(grouped)} grouped, {sum(stacked)} stacked"
    )
    assert compared >= GOALS * STEPS // 4  # measured: 33 (unitree_g1) to 120 (aloha)
    assert sum(grouped) >= (40 if name == "aloha" else 0)
    if name != "aloha":
        assert not any(grouped)
    assert sum(stacked) >= (60 if name == "unitree_g1" else 0)
    if name != "unitree_g1":
        assert not any(stacked)


def test_the_functional_call_keeps_the_dual_arms_groups(monkeypatch: pytest.MonkeyPatch) -> None:
    """``diffik.solve_ik`` on aloha, the call a mink user swaps in, over the first goal's
    loop: its builder (reused from call to call) keeps the joint groups of each row
    pattern (:mod:`diffik.solve.backends.separable`), so they are found at a few calls
    only (measured: at 1 of 40; before, at each of the 13 grouped calls), and each step is
    bit for bit the step of the same problem built anew (``diffik.build_hierarchy``,
    nothing kept): the answer does not depend on the calls before it."""
    found = count_answers(monkeypatch, separable, "_plan")
    grouped = count_answers(monkeypatch, hdaqp, "_separable")
    model, stack = robot("aloha")
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    for goal, (position, rotation) in goals("aloha")[0].items():
        stack.set_goal(goal, position=position, orientation=rotation)
    in_calls = 0
    for _ in range(STEPS):
        before = len(found)
        v = diffik.solve_ik(configuration, stack.levels, DT, limits=stack.limits)
        in_calls += len(found) - before
        h = diffik.build_hierarchy(configuration, stack.levels, DT, stack.limits)
        assert np.array_equal(v, diffik.solve_hierarchy(h).dq / DT)  # solve_ik: v = dq / dt
        configuration.integrate_inplace(v, DT)
    print(f"\naloha functional: groups found at {in_calls} of {STEPS} calls")
    # each step counted twice (the call and the one built anew), the groups tried first
    assert sum(grouped) >= 60  # measured: 80 of 80 (26 before they went first)
    assert in_calls <= 2


#: Hand goals this far from the stand pose [m]: beyond reach, so the hands pull on the
#: feet and CoM, which the box holds back from meeting exactly at some steps.
FAR = 0.8


@pytest.mark.parametrize("name", ["unitree_h1", "unitree_g1"])
def test_the_feet_keep_their_optimum_toward_unreachable_hands(name: str) -> None:
    """A kept hdaqp ``IKSolver`` toward hand goals FAR away (random directions, seeded):
    at every step level 1 (feet and CoM) is at its optimum within the limits, the bounded
    least squares of level 1 alone (scipy's BVLS, an independent reference), to 1e-12 of
    ``max(1, r)``. Before the polish let go of rows, unitree_h1 left the feet and CoM up to
    2e-6 above it (4 of 240 steps, three of them in this loop's 45), the hands gaining."""
    model, stack = robot(name)
    ik = diffik.IKSolver(model, stack.levels, DT, "hdaqp", stack.limits, fallback=False)
    rng = np.random.default_rng(0)
    configuration = diffik.home_configuration(model)
    stack.hold(configuration)
    for goal, task in stack.goals.items():
        pose = configuration.get_transform_frame_to_world(goal, task.frame_type)
        offset = rng.standard_normal(3)
        stack.set_goal(goal, position=pose.translation() + FAR * offset / np.linalg.norm(offset))
    worst, unmet = 0.0, 0
    for _ in range(45):
        h = diffik.build_hierarchy(configuration, stack.levels, DT, stack.limits)
        assert h.box is not None and h.general is not None and not h.general.size
        a1, b1 = h.levels[0].A, h.levels[0].b
        best = scipy.optimize.lsq_linear(a1, b1, bounds=h.box, method="bvls", tol=1e-15)
        optimum = float(np.linalg.norm(a1 @ best.x - b1))
        result = ik.solve(configuration)
        leak = float(np.linalg.norm(a1 @ result.dq - b1)) - optimum
        assert leak <= 1e-12 * max(1.0, optimum), (name, leak, optimum)
        worst, unmet = max(worst, leak), unmet + (optimum > 1e-9)
        configuration.integrate_inplace(result.v, DT)
    print(
        f"\n{name}: level 1 unmet at {unmet} of 45 steps, worst excess over its optimum {worst:.3g}"
    )


@pytest.mark.parametrize("name", ROBOTS)
def test_changes_between_steps_give_the_answer_of_a_fresh_build(name: str) -> None:
    """What a user changes between steps (a goal, a goal's orientation cost, the posture's
    target and cost, a VelocityLimit's velocities, a ConfigurationLimit's gain), at
    random (seeded, :func:`benchmarks.fuzz_stacks.change` at three times its rate): the
    functional ``solve_ik`` is bit for bit a fresh build's solve (its answer depends only
    on its arguments) and a kept ``IKSolver`` within 1e-9 rad of it (measured 8e-17 on
    kuka_iiwa_14 to 6.9e-11 on unitree_h1). This differential fuzz found the box of a changed limit
    kept stale by both (2.1 rad/s on arm7), and on the humanoids the polish's misses that
    ``tests/solve/test_exact_references.py`` keeps (a wrist 0.06 rad from its optimum)
    and a unitree_g1 step where cold DAQP stopped at flag 3 at every ``rho_soft`` and the
    default solver fell back to the daqp cascade, 0.029 rad from the optimum
    (``tests/solve/test_hdaqp_flags.py``). The fresh step is also never lexicographically
    worse than both reference cascades (quadprog's and pyqpmad's; by hdaqp's own rule,
    :func:`~diffik.solve.backends.hdaqp_polish.compare`, where more than 1e-9 rad from
    them): a miss the kept and the fresh solve would share (``benchmarks/fuzz_stacks.py
    --reference``: none in 342 runs). One cascade alone may beat it by its own
    regularization's trades (quadprog's ``relax`` of the box by 1e-10 on the iiwa)."""
    model, _ = robot(name)
    # A stack of its own (the tasks and limits are changed), as benchmarks/fuzz_stacks.py's.
    stack, configuration, limits, full_speed, poses = start(model)
    ik = diffik.IKSolver(model, stack.levels, DT, limits=limits)
    rng = np.random.default_rng(2)
    kinds: set[str] = set()
    worst = 0.0
    for _ in range(80):
        event = change(stack, limits, full_speed, poses, rng, rate=3.0)
        if event is not None:
            kinds.add(event)
        v = ik.solve_v(configuration)
        functional = diffik.solve_ik(configuration, stack.levels, DT, limits=limits)
        hierarchy = diffik.build_hierarchy(configuration, stack.levels, DT, limits)
        fresh = diffik.solve_hierarchy(hierarchy).dq / DT
        np.testing.assert_array_equal(functional, fresh)
        worst = max(worst, float(np.abs(v - fresh).max()) * DT)
        beaten = better_references(hierarchy, fresh * DT, ("quadprog", "pyqpmad"), 1e-9)
        assert len(beaten) < 2, event
        configuration.integrate_inplace(v, DT)
    assert kinds >= {"goal", "velocity", "gain", "orientation cost", "posture target"}, kinds
    assert worst <= 1e-9, worst


#: Fuzzed steps of :func:`test_hdaqp_is_the_exact_lexicographic_optimum`, and the bound
#: on every level's residual against the exact reference, relative to ``max(1, r)``.
EXACT_STEPS, EXACT_LEVEL_TOL = 60, 1e-9


@pytest.mark.parametrize("name", ROBOTS)
def test_hdaqp_is_the_exact_lexicographic_optimum(name: str) -> None:
    """hdaqp, kept and fresh, against an exact lexicographic reference at every level
    (:func:`tests.helpers.lexicographic.lexicographic_box`: bounded least squares and a
    primal active-set method, each level proved optimal by its KKT conditions; independent
    of diffik's backends) on the steps of a fuzzed closed loop (:func:`benchmarks.
    fuzz_stacks.change`, seed 3): within :data:`EXACT_LEVEL_TOL` on every level of every
    step the reference proves, and it proves at least 90 % of them (a step with rows other
    than the box, aloha's collision limit when it has some, is not its kind). Measured
    (issue 11's nineteenth session, 150 steps each of seeds 1 to 3): hdaqp within 5e-13 on
    unitree_g1, kuka_iiwa_14 and aloha, 3e-10 on unitree_h1 (a hand level under feet and
    CoM held back by 4e-9, where the objective is flat); the reference cascades,
    quadprog's and pyqpmad's, left unitree_h1's feet and CoM up to 4.6e-8 above their
    optimum on a few steps, and the hands 2.5e-3 below theirs with it."""
    model, _ = robot(name)
    stack, configuration, limits, full_speed, poses = start(model)
    ik = diffik.IKSolver(model, stack.levels, DT, limits=limits)
    rng = np.random.default_rng(3)
    proved, worst = 0, 0.0
    for _ in range(EXACT_STEPS):
        change(stack, limits, full_speed, poses, rng)
        kept = ik.solve(configuration).dq
        h = diffik.build_hierarchy(configuration, stack.levels, DT, limits)
        fresh = diffik.solve_hierarchy(h).dq
        configuration.integrate_inplace(kept / DT, DT)
        general = h.general is not None and h.general.size
        if h.box is None or general or any(lv.C.shape[0] for lv in h.levels):
            continue
        ref = lexicographic_box([(lv.A, lv.b) for lv in h.levels], *h.box)
        if None in ref:
            continue
        proved += 1
        for dq in (kept, fresh):
            for k, (got, want) in enumerate(zip(level_residuals(h, dq), ref, strict=True)):
                assert want is not None
                gap = abs(got - want) / max(1.0, want)
                assert gap <= EXACT_LEVEL_TOL, (name, k + 1, got, want)
                worst = max(worst, gap)
    print(f"\n{name}: {proved} of {EXACT_STEPS} steps proved, hdaqp's worst level gap {worst:.2g}")
    assert proved >= 0.9 * EXACT_STEPS


@pytest.mark.parametrize("name", ["unitree_h1", "unitree_g1"])
def test_the_daqp_cascade_kept_and_fresh_meet_the_feet_alike(name: str) -> None:
    """The same changes at random (seed 2, three times the rate), ``solver="daqp"``: a
    kept ``IKSolver`` and a fresh build's solve meet level 1 (the feet and CoM) alike, to
    1e-12, and neither raises. Before the seventeenth session of issue 11 the cascade's
    regularization left unitree_h1's level 1 up to 3.3e-8 apart between the two here
    (the cold solve's feet for its hands; now 8e-15: an answer leaving a level nearly met
    is polished, ``cascade._debiased``), and unitree_g1's kept solver raised a
    ``SolverFailure`` where DAQP called a feasible degenerate posture QP infeasible (now
    tried again at a looser ``primal_tol``, ``cascade_qp._daqp``)."""
    model, _ = robot(name)
    stack, configuration, limits, full_speed, poses = start(model)
    ik = diffik.IKSolver(model, stack.levels, DT, "daqp", limits=limits)
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(80):
        change(stack, limits, full_speed, poses, rng, rate=3.0)
        kept = ik.solve(configuration)
        hierarchy = diffik.build_hierarchy(configuration, stack.levels, DT, limits)
        fresh = diffik.solve_hierarchy(hierarchy, "daqp")
        worst = max(worst, abs(kept.level_residuals[0] - fresh.level_residuals[0]))
        configuration.integrate_inplace(kept.v, DT)
    assert worst <= 1e-12, worst
