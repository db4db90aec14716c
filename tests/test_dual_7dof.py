"""A 7-dof dual arm from Menagerie: two kuka_iiwa_14 side by side (``MjSpec.attach``).

Menagerie has no dual arm of 7-dof arms; two copies of its iiwa 14, 0.8 m apart, make one
(``left/`` and ``right/``, 14 joints; ``benchmarks/dual_iiwa.py`` builds it and times it
against mink), with the standard dual stack
(``diffik.make_stack(model, "dual", ...)``: level 1 the left flange's pose, level 2 the
right's, level 3 posture; ``ConfigurationLimit``, 3 rad/s ``VelocityLimit``,
``diffik.StepCollisionAvoidanceLimit`` between the arms). Each arm keeps one direction
after its flange's 6-d task, so hdaqp solves it as a segment
(:mod:`diffik.solve.backends.separable`) where the velocity limit holds a flange back.

Closed loops toward the random reachable goals of ``benchmarks/dual_iiwa.py`` (the model
and the goals are its; forward kinematics of the home pose with every joint moved by up
to 0.6 rad, far enough that the velocity limit holds the flanges back for the first
steps), 40 steps each of a kept ``diffik.IKSolver`` (hdaqp, and the daqp cascade;
``fallback=False``). Asserted at every step without a collision row (every step here: the
arms stay apart): each arm's step is the KKT point of its two levels
(``tests.helpers.hqp_helpers.kkt_reference``, independent of the backends), whatever path
the backend took; the grouped path took the steps where a flange was held back.
"""

from __future__ import annotations

import functools

import mink
import mujoco
import numpy as np
import pytest

import diffik
import diffik.solve.backends.cascade as cascade
import diffik.solve.backends.hdaqp as hdaqp
from benchmarks.dual_iiwa import DT, FRAMES, STEPS, dual_iiwa_model, goals
from tests.conftest import menagerie_skip_reason
from tests.helpers.hqp_helpers import count_answers, kkt_reference

#: The step against the KKT reference at its own bounds [rad] (measured 5.6e-16).
REF_TOL = 1e-12


def dual_iiwa() -> tuple[mujoco.MjModel, np.ndarray, diffik.Stack]:
    """The model, its home pose (both arms' ``home`` keyframe) and its dual stack."""
    reason = menagerie_skip_reason("kuka_iiwa_14")
    if reason is not None:
        pytest.skip(reason)
    model, home = _model()
    return model, home, diffik.make_stack(model, "dual", frame=FRAMES)


@functools.cache
def _model() -> tuple[mujoco.MjModel, np.ndarray]:
    return dual_iiwa_model()


@pytest.mark.parametrize("solver", ["hdaqp", "daqp"])
def test_every_step_of_a_7dof_dual_arm_is_each_arms_kkt_point(
    solver: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The closed loops of the module notes: at every step each arm's step is the KKT
    point of its flange and posture levels (REF_TOL; every condition met), no collision
    row; the grouped path answered at least 40 of the 120 steps (measured: 66, the steps
    where a flange was held back), for hdaqp and for the daqp cascade, which takes the
    same path (its own box QP; measured: 66, worst gap 6.3e-16). Found by this test: a
    joint the free direction does not move (an entry of round-off size, 1.4e-17) bounded
    the segment at ``t = 0``, the posture 1.0228 where 1.0156 is reachable
    (``SEGMENT_ROUND``)."""
    if solver == "daqp":
        grouped = count_answers(monkeypatch, cascade, "separable_step")
    else:
        grouped = count_answers(monkeypatch, hdaqp, "_separable")
    model, home, stack = dual_iiwa()
    names = [model.joint(j).name for j in range(model.njnt)]
    arms = [
        np.array([model.jnt_dofadr[j] for j, n in enumerate(names) if n.startswith(side)])
        for side in ("left/", "right/")
    ]
    ik = diffik.IKSolver(model, stack.levels, DT, solver, stack.limits, fallback=False)
    worst, checked = 0.0, 0
    for poses in goals(model, home, stack):
        configuration = mink.Configuration(model, home)
        stack.hold(configuration)  # the posture's target: the home pose
        for goal, (position, rotation) in poses.items():
            stack.set_goal(goal, position=position, orientation=rotation)
        for _ in range(STEPS):
            result = ik.solve(configuration)
            h = ik.hierarchy
            assert h is not None and h.box is not None and h.general is not None
            assert not h.general.size  # the arms stay apart: no collision row
            lb, ub = h.box
            for k, cols in enumerate(arms):
                x1, r1 = h.levels[k].A[:, cols], h.levels[k].b
                posture = h.levels[2]
                x2, r2 = posture.A[np.ix_(cols, cols)], posture.b[cols]
                ref, verdict = kkt_reference(x1, r1, x2, r2, lb[cols], ub[cols], result.dq[cols])
                assert verdict == "ok", verdict
                gap = float(np.max(np.abs(result.dq[cols] - ref)))
                assert gap <= REF_TOL
                worst = max(worst, gap)
            checked += 1
            configuration.integrate_inplace(result.v, DT)
    print(f"\ndual iiwa {solver}: {checked} steps, {sum(grouped)} grouped, worst gap {worst:.2g}")
    assert sum(grouped) >= 40
