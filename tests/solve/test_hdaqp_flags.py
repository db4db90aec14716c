"""DAQP's hierarchical exit flag 3 (DAQP_EXIT_CONSTRAINED_POINT) on a real humanoid step.

``tests/data/g1_stand_palms.npz`` is the first step of Menagerie's unitree_g1 from its
``stand`` keyframe (nv 43: the free joint's 6 dofs and 37 hinges) with
level 1 both feet (6-D) and the CoM, level 2 both palms' positions offset by up to
12 cm, level 3 the posture (zero rows on the free joint's dofs), hard rows the
ConfigurationLimit and a 3 rad/s VelocityLimit on the hinges, dt 0.01. With DAQP's
default ``sing_tol = 3.7e-11`` this problem stops with flag 3 (a level's inner solve
failed): the loop of that goal failed on every one of its 250 steps.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
import diffik.scenes
import diffik.solve.backends.hdaqp as hdaqp
from diffik.exceptions import SolverFailure
from diffik.hqp.linalg import RCOND
from diffik.hqp.problem import Hierarchy, Level
from diffik.solve.backends.hdaqp_layout import fill
from diffik.solve.registry import SOLVERS
from tests.helpers.daqp_cold import cold_flag
from tests.helpers.lexicographic import lexicographic_box

DATA = Path(__file__).resolve().parent.parent / "data" / "g1_stand_palms.npz"


def _g1_step() -> Hierarchy:
    z = np.load(DATA)
    nv = int(z["nv"])
    empty = np.zeros((0, nv))
    levels = [Level(z[f"A{k}"], z[f"b{k}"], empty, np.zeros(0), ()) for k in range(3)]
    rows = slice(0, z["G"].shape[0])
    return Hierarchy(levels, z["G"], z["h"], ("limits",), (rows,), nv)


def _box_step(name: str) -> Hierarchy:
    """A captured step of tests/data with its limits as a box (DAQP's simple bounds)."""
    z = np.load(DATA.parent / name)
    nv = int(z["nv"])
    empty = np.zeros((0, nv))
    count = sum(1 for key in z.files if key.startswith("A"))
    levels = [Level(z[f"A{k}"], z[f"b{k}"], empty, np.zeros(0), ()) for k in range(count)]
    rows = slice(0, z["G"].shape[0])
    box = (z["lb"], z["ub"])
    return Hierarchy(levels, z["G"], z["h"], ("limits",), (rows,), nv, box, np.zeros(0, dtype=int))


def test_default_sing_tol_stops_daqp_at_a_constrained_point() -> None:
    """The reproduction: DAQP 0.11 at its default sing_tol returns flag 3 here, cold."""
    h = _g1_step()
    assert cold_flag(h, primal_tol=1e-10) == hdaqp.CONSTRAINED_POINT
    assert cold_flag(h) == hdaqp.CONSTRAINED_POINT  # not the primal_tol of the table either
    assert cold_flag(h, **SOLVERS["hdaqp"].settings) == 2  # diffik's settings: solved


def test_hdaqp_solves_the_g1_step_as_the_cascades_do() -> None:
    h = _g1_step()
    sol = diffik.solve_hierarchy(h, "hdaqp")
    ref = diffik.solve_hierarchy(h, "quadprog")
    assert sol.fallback is None and sol.backend == "hdaqp"
    assert float((h.G @ sol.dq - h.h).max()) <= 1e-8  # the limits hold
    assert sol.level_residuals[0] <= 1e-9  # both feet and the CoM met
    assert sol.level_residuals[1] == pytest.approx(ref.level_residuals[1], abs=1e-8)
    # Level 3 is extremely sensitive to the limits' tolerance on this step (24 active
    # limit rows): 5e-10 of limit slack moves its residual by 2.5e-3. Measured: quadprog
    # 0.147828 (limits 2e-10 over), the daqp cascade 0.145203 (its level 2 7e-11 worse),
    # hdaqp at rho_soft 1e-8 0.147935 with the best level 2 of the three (2.4e-13 below
    # quadprog's): lexicographically no worse, level 3 within 1e-3.
    assert sol.level_residuals[1] <= ref.level_residuals[1] + 1e-10
    assert sol.level_residuals[2] == pytest.approx(ref.level_residuals[2], abs=1e-3)


def test_failure_names_the_daqp_flag() -> None:
    h = _g1_step()
    with pytest.raises(SolverFailure, match=r"DAQP exit flag -?\d \(DAQP_EXIT_[A-Z_]+"):
        diffik.solve_hierarchy(h, "hdaqp", iter_limit=1)
    msg = hdaqp.flag_message(3, cold=True)
    assert msg.startswith("DAQP exit flag 3 (DAQP_EXIT_CONSTRAINED_POINT: ")
    assert msg.endswith(", also from a cold start")


def test_a_failed_warm_solve_is_retried_cold(monkeypatch: pytest.MonkeyPatch) -> None:
    """A reused workspace that stops at flag 3 gets one cold solve, then is rebuilt."""
    h = _g1_step()
    h.workspace = {}  # kept between solves, as an IKSolver's hierarchy: a warm DAQP model
    # The whole hierarchy in one DAQP call (no levels eliminated first: that path's
    # failures go straight to this one, tests/solve/test_hdaqp_reduce.py).
    ref = diffik.solve_hierarchy(h, "hdaqp", reduce=False).dq
    calls: list[int] = []

    def stuck(lay: object, settings: object) -> tuple[np.ndarray, int]:
        calls.append(1)
        return np.zeros(1), hdaqp.CONSTRAINED_POINT

    monkeypatch.setattr(hdaqp, "_solve_with_model", stuck)
    dq = diffik.solve_hierarchy(h, "hdaqp", reduce=False).dq
    assert calls == [1]
    np.testing.assert_allclose(dq, ref, atol=1e-12)
    assert fill(h).model is None  # the next warm solve builds a fresh workspace


def _arm11() -> mujoco.MjModel:
    """arm7 on an x-y rail (two slides) with two slide fingers: 11 DOF, all limited."""
    spec = mujoco.MjSpec.from_file(str(diffik.scenes.SCENES_DIR / "arm7.xml"))
    base = spec.body("base")
    slide = mujoco.mjtJoint.mjJNT_SLIDE
    for name, axis in (("railx", [1, 0, 0]), ("raily", [0, 1, 0])):
        base.add_joint(name=name, type=slide, axis=axis, range=[-0.5, 0.5], limited=True)
    link7 = spec.body("link7")
    for i, side in enumerate((1, -1)):
        finger = link7.add_body(name=f"finger{i}", pos=[0, 0.02 * side, 0.06])
        finger.add_joint(
            name=f"finger{i}", type=slide, axis=[0, side, 0], range=[0, 0.04], limited=True
        )
        finger.add_geom(size=[0.01, 0.01, 0.02], type=mujoco.mjtGeom.mjGEOM_BOX, mass=0.05)
    return spec.compile()


def test_a_failed_warm_workspace_is_rebuilt_on_a_slide_joint_arm(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The issue's 11-DOF arm: before, one warm flag 3 (the 637th solve here) left the
    reused workspace failing on every later step of the goal (264 of 3000 steps raised;
    ``reuse=False``: 0). Now that solve is retried cold and the workspace rebuilt."""
    model = _arm11()
    assert model.nv == 11
    warm: list[int] = []
    real = hdaqp._solve_with_model

    def counted(lay: Any, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
        x, flag = real(lay, settings)
        warm.append(flag)
        return x, flag

    monkeypatch.setattr(hdaqp, "_solve_with_model", counted)
    names = [model.joint(j).name for j in range(model.njnt)]
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    rng = np.random.default_rng(4)
    for steps in (300, 300, 60):
        cfg = mink.Configuration(model)
        cfg.update(0.5 * (lo + hi))
        goal = mink.Configuration(model)
        goal.update(rng.uniform(lo, hi))
        tip = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
        tip.set_target(goal.get_transform_frame_to_world("tip", "site"))
        posture = mink.PostureTask(model, cost=1.0)
        posture.set_target_from_configuration(cfg)
        limits = [
            mink.ConfigurationLimit(model),
            mink.VelocityLimit(model, dict.fromkeys(names, 2.0)),
        ]
        ik = diffik.IKSolver(model, [[tip], [posture]], 0.01, solver="hdaqp", limits=limits)
        for _ in range(steps):
            res = ik.solve(cfg)  # a named solver: a failure would raise
            assert res.fallback is None
            cfg.integrate_inplace(res.v, 0.01)
    # A warm failure is never followed by another: the workspace was rebuilt.
    failed = [flag not in hdaqp.SUCCESS for flag in warm]
    assert not any(a and b for a, b in itertools.pairwise(failed))


def test_flag_3_with_box_bounds_is_retried_with_a_smaller_rho_soft() -> None:
    """``tests/data/g1_box_rho.npz``: a later G1 step (same stack) with the limits as a box
    (DAQP's simple bounds): flag 3 at DAQP's default ``rho_soft`` 1e-6 whatever the
    ``sing_tol``; solved at the table's 1e-8 (and at 1e-7, the retry)."""
    h = _box_step("g1_box_rho.npz")
    table = SOLVERS["hdaqp"].settings
    assert table["rho_soft"] == 1e-8
    assert cold_flag(h, **{**table, "rho_soft": 1e-6}) == hdaqp.CONSTRAINED_POINT
    assert cold_flag(h, **{**table, "rho_soft": 1e-6, "sing_tol": 1e-15}) == 3
    assert cold_flag(h, **table) == 2
    assert cold_flag(h, **{**table, "rho_soft": hdaqp.RETRY_RHO_SOFT}) == 2
    sol = diffik.solve_hierarchy(h, "hdaqp")
    ref = diffik.solve_hierarchy(h, "quadprog")
    assert float((h.G @ sol.dq - h.h).max()) <= 1e-8
    assert sol.level_residuals[0] == pytest.approx(ref.level_residuals[0], abs=1e-8)
    assert sol.level_residuals[1] == pytest.approx(ref.level_residuals[1], abs=1e-7)
    # The caller's rho_soft 1e-6 stops at flag 3 too, then the retry at 1e-7 solves it.
    again = diffik.solve_hierarchy(h, "hdaqp", rho_soft=1e-6)
    np.testing.assert_allclose(again.dq, sol.dq, atol=1e-9)


def test_a_flag_3_at_every_rho_soft_is_rescued_by_the_proved_polish() -> None:
    """``tests/data/g1_flag3.npz``: a unitree_g1 step of a fuzz of the humanoid stack
    (tests/test_real_robots.py, the limits a box) where DAQP stops at flag 3 at every
    ``rho_soft`` it is tried at, cold. The default solver fell back to the daqp cascade
    (the palms 5.9e-10 above their optimum, the step 0.029 rad from it); now hdaqp's
    polish of DAQP's point, proved optimal by its multipliers, answers (``_rescue``):
    the feet and CoM met, the palms as quadprog's and pyqpmad's cascades (their level 2
    within 2e-15 of each other), the limits held. Not where the caller set ``iter_limit``
    (then the flag stands)."""
    h = _box_step("g1_flag3.npz")
    table = SOLVERS["hdaqp"].settings
    for rho in (table["rho_soft"], *hdaqp.RETRY_RHO_SOFTS, 1e-9, 1e-10):
        assert cold_flag(h, **{**table, "rho_soft": rho}) == hdaqp.CONSTRAINED_POINT, rho
    sol = diffik.solve_hierarchy(h)
    assert sol.fallback is None and sol.backend == "hdaqp"
    assert float((h.G @ sol.dq - h.h).max()) <= 1e-12
    assert sol.level_residuals[0] <= 1e-15
    for solver in ("quadprog", "pyqpmad"):
        ref = diffik.solve_hierarchy(h, solver)
        assert abs(sol.level_residuals[1] - ref.level_residuals[1]) <= 1e-13, solver
    daqp_cascade = diffik.solve_hierarchy(h, "daqp")
    assert daqp_cascade.level_residuals[1] - sol.level_residuals[1] > 1e-10  # its bias
    with pytest.raises(SolverFailure, match="exit flag 3"):
        diffik.solve_hierarchy(h, "hdaqp", iter_limit=1000)


def test_a_flag_3_no_polish_proves_is_rescued_by_the_best_polish_within_the_limits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``tests/data/iiwa_flag3_singular.npz``: a kuka_iiwa_14 step of the differential
    fuzz (``benchmarks/fuzz_stacks.py kuka_iiwa_14 --seed 45``, step 55: the position
    task, the posture, the velocity box at 0.003 rad) with joints 1 and 3 aligned: their
    columns of the position task are parallel to 3e-11 of its norm, below the closed
    form's cut, so the posture decides along them. DAQP stops at flag 3 at every
    ``rho_soft`` and no polish proves its point (joint 3's multiplier at its bound is
    round-off). The default solver fell back to the daqp cascade, over the box by 8.4e-7
    rad; a named ``solver="hdaqp"`` raised. Now the best polish no worse than DAQP's
    points answers: both levels the exact reference's (tests/helpers/lexicographic.py,
    whose rank cut is the closed form's) within 1e-12, the box held."""
    h = _box_step("iiwa_flag3_singular.npz")
    table = SOLVERS["hdaqp"].settings
    for rho in (table["rho_soft"], *hdaqp.RETRY_RHO_SOFTS):
        assert cold_flag(h, **{**table, "rho_soft": rho}) == hdaqp.CONSTRAINED_POINT, rho
    a1 = h.levels[0].A
    s_min = np.linalg.svd(a1[:, :3], compute_uv=False)[-1]
    assert s_min < RCOND * np.linalg.norm(a1)  # rank 2 at the cut
    assert h.box is not None
    lb, ub = h.box
    ref = lexicographic_box([(lv.A, lv.b) for lv in h.levels], lb, ub)
    sol = diffik.solve_hierarchy(h, "hdaqp", fallback=False)
    assert float(np.maximum(sol.dq - ub, lb - sol.dq).max()) <= 1e-12
    for got, exact in zip(sol.level_residuals, ref, strict=True):
        assert exact is not None and abs(got - exact) <= 1e-12
    cascade = diffik.solve_hierarchy(h, "daqp", fallback=False)  # the old answer
    assert float(np.maximum(cascade.dq - ub, lb - cascade.dq).max()) > 1e-7
    assert cascade.level_residuals[1] - sol.level_residuals[1] > 1e-8
    # Only the proved polish, as before: the flag stands.
    proved = hdaqp.polish
    monkeypatch.setattr(
        hdaqp, "polish", lambda *a, **k: proved(*a, **k) if k.get("proved_only") else None
    )
    with pytest.raises(SolverFailure, match="exit flag 3"):
        diffik.solve_hierarchy(h, "hdaqp", fallback=False)
