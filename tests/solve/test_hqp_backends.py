"""Every backend equals the closed form when no inequality is active.

Parametrized over every installed solver (``available_solvers()``), each held to its
tabled tolerance ``|dq - dq_cf|_inf <= tol * max(1, |dq_cf|_inf)``. The closed-form
backend itself is checked against independent references: diffik.hqp.projector's
recursive formula and the seed's own step written in numpy.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import pytest

import diffik
from diffik.hqp.problems import random_hierarchies
from diffik.solve.registry import (
    SOLVERS,
    TIGHT,
    available_solvers,
    backend_of,
    tight_solvers,
    tolerance,
)
from tests.helpers.hqp_helpers import relative_error, seed_levels, seed_step

SOLVER_NAMES = available_solvers()
QP_SOLVERS = [s for s in SOLVER_NAMES if s != "closed-form"]


def test_registry_lists_diffik_backends_and_qpsolvers() -> None:
    import qpsolvers

    names = available_solvers()
    assert names[:2] == ["closed-form", "hdaqp"]
    assert set(names[2:]) == set(qpsolvers.available_solvers)
    assert backend_of("hdaqp") == "hdaqp"
    assert backend_of("closed-form") == "closed-form"
    assert backend_of("daqp") == "cascade"
    for name in names:
        assert 0.0 < tolerance(name) <= 1e-4
    assert set(tight_solvers()) == {n for n in names if tolerance(n) <= TIGHT and SOLVERS[n].tight}
    assert {"closed-form", "hdaqp", "daqp", "quadprog"} <= set(tight_solvers())


def test_unknown_solver_lists_the_installed_ones() -> None:
    with pytest.raises(diffik.UnknownSolver, match=r"unknown solver 'gurobi9'.*daqp.*hdaqp"):
        tolerance("gurobi9")
    h = diffik.Hierarchy.from_arrays([(np.eye(2), np.ones(2))])
    with pytest.raises(diffik.UnknownSolver, match=r"installed solvers are .*closed-form"):
        diffik.solve_hierarchy(h, "nosuchsolver")


RANDOM = list(random_hierarchies(24, seed=3))


def test_closed_form_matches_the_projector_formula() -> None:
    for h in RANDOM:
        ref, _ = diffik.task_priority([(lv.A, lv.b) for lv in h.levels], nv=h.nv)
        assert relative_error(diffik.solve_hierarchy(h, "closed-form").dq, ref) < 1e-12


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_random_hierarchies_equal_the_closed_form(solver: str) -> None:
    tol = tolerance(solver)
    for h in RANDOM:
        ref = diffik.solve_hierarchy(h, "closed-form")
        sol = diffik.solve_hierarchy(h, solver)
        assert relative_error(sol.dq, ref.dq) <= tol, (solver, h.nv)
        # The level residuals follow: the higher levels are met as well as possible.
        np.testing.assert_allclose(
            sol.level_residuals, ref.level_residuals, atol=tol * max(1.0, *ref.level_residuals)
        )
        assert sol.active_limits == ()


def _scene_cases(
    scene: str, formulation: str, seed: int
) -> list[tuple[mink.Configuration, list[list[Any]]]]:
    model = diffik.load_scene(scene)
    n = model.nv
    mask = np.ones(n) if formulation == "seed" else (np.arange(n) % 2 == 0).astype(float)
    rng = np.random.default_rng(seed)
    cases: list[tuple[mink.Configuration, np.ndarray]] = []
    while len(cases) < 4:
        q = rng.uniform(-2.5, 2.5, n)
        cfg = mink.Configuration(model)
        cfg.update(q)
        jac = np.zeros((3, n))
        import mujoco

        mujoco.mj_jacSite(model, cfg.data, jac, None, model.site("tip").id)
        s = np.linalg.svd(jac[:2], compute_uv=False)
        if s[-1] > 0.1 * s[0]:  # away from singular poses
            cases.append((cfg, mask))
    return [(c, seed_levels(model, formulation, m)) for c, m in cases]


@pytest.mark.parametrize("scene", ["planar3", "planar7"])
@pytest.mark.parametrize("formulation", ["seed", "masked"])
def test_closed_form_is_the_seed_step(scene: str, formulation: str) -> None:
    for cfg, levels in _scene_cases(scene, formulation, seed=5):
        mask = levels[1][0].mask
        ref = seed_step(cfg, np.asarray(mask, dtype=float), formulation)
        dq = diffik.solve_ik(cfg, levels, 1.0, "closed-form", limits=[])
        np.testing.assert_allclose(dq, ref, atol=1e-10)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_seed_levels_equal_the_closed_form(solver: str) -> None:
    tol = tolerance(solver)
    for scene in ("planar3", "planar7"):
        for formulation in ("seed", "masked"):
            for cfg, levels in _scene_cases(scene, formulation, seed=11):
                ref = diffik.solve_ik(cfg, levels, 0.01, "closed-form", limits=[])
                dq = diffik.solve_ik(cfg, levels, 0.01, solver, limits=[])
                assert relative_error(dq, ref) <= tol, (scene, formulation)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_arm7_pose_over_posture_equals_the_closed_form(solver: str) -> None:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model)
    q0 = np.array([0.3, 0.7, -0.2, -1.3, 0.4, 1.0, 0.1])
    cfg.update(q0)
    pose = diffik.VelocityTask("tip", axes="pose", gain=0.5)
    site = cfg.data.site("tip")
    pose.set_target(
        position=site.xpos + np.array([0.05, -0.03, 0.04]), orientation=site.xmat.reshape(3, 3)
    )
    posture = mink.PostureTask(model, cost=0.3, gain=0.5)
    posture.set_target(np.zeros(7))
    levels: list[list[Any]] = [[pose], [posture]]
    ref = diffik.solve_ik_result(cfg, levels, 0.01, "closed-form", limits=[])
    res = diffik.solve_ik_result(cfg, levels, 0.01, solver, limits=[])
    assert relative_error(res.dq, ref.dq) <= tolerance(solver)
    # A 6-row pose task on 7 joints is met exactly; the posture gets one direction.
    assert ref.level_residuals[0] < 1e-10
    assert res.level_residuals[0] <= 10 * tolerance(solver)
    assert ref.level_residuals[1] > 1e-3
