"""Strictness: adding, removing or changing a lower level never changes a higher
level's residual, with and without active limits.

Hypothesis draws planar arms of 3 to 10 links (``diffik.planar_arm_xml``),
configurations, targets and lower levels. Every tight solver is checked except the
closed form in the limited case (it refuses active limits by design). The loose
solvers (HiGHS, ECOS: tolerance 1e-4) are skipped: at their tolerance a change of a
higher residual would go unnoticed, so the test could not fail for them.
"""

from __future__ import annotations

from typing import Any

import mink
import mujoco
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import diffik
from diffik.solve.registry import tight_solvers, tolerance

FREE_SOLVERS = tight_solvers()
LIMITED_SOLVERS = [s for s in tight_solvers() if s != "closed-form"]


@st.composite
def arms(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(3, 10))
    links = draw(st.lists(st.floats(0.3, 2.0), min_size=n, max_size=n))
    seed = draw(st.integers(0, 2**31 - 1))
    return {"links": links, "seed": seed}


def _setup(arm: dict[str, Any]) -> tuple[mink.Configuration, list[Any], np.random.Generator]:
    model = mujoco.MjModel.from_xml_string(diffik.planar_arm_xml(arm["links"], vmax=0.8))
    rng = np.random.default_rng(arm["seed"])
    cfg = mink.Configuration(model)
    cfg.update(rng.uniform(-2.5, 2.5, model.nq))
    reach = float(sum(arm["links"]))
    tip = diffik.VelocityTask("tip", axes="xy", gain=0.8, max_move=0.5 * reach)
    angle, radius = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.2) * reach
    tip.set_target(position=[radius * np.cos(angle), radius * np.sin(angle), 0.0])
    return cfg, [tip], rng


def _joint_level(model: mujoco.MjModel, rng: np.random.Generator) -> list[Any]:
    n = model.nv
    mask = (rng.random(n) < 0.6).astype(float)
    mask[0] = 1.0
    formulation = "seed" if rng.random() < 0.5 else "masked"
    return [
        diffik.JointTargetTask(
            model, rng.uniform(-2, 2, n), mask=mask, gain=0.8, formulation=formulation
        )
    ]


def _posture_level(model: mujoco.MjModel, rng: np.random.Generator) -> list[Any]:
    posture = mink.PostureTask(model, cost=rng.uniform(0.1, 2.0, model.nv), gain=0.5)
    posture.set_target(rng.uniform(-1, 1, model.nq))
    return [posture]


def _check(
    cfg: mink.Configuration,
    top: list[Any],
    rng: np.random.Generator,
    solvers: list[str],
    limits: list[Any],
    dt: float,
) -> None:
    model = cfg.model
    second, second_changed = _joint_level(model, rng), _joint_level(model, rng)
    third = _posture_level(model, rng)
    variants = {
        "alone": [top],
        "with level 2": [top, second],
        "level 2 changed": [top, second_changed],
        "levels 2 and 3": [top, second, third],
    }
    for solver in solvers:
        res = {
            name: diffik.solve_ik_result(cfg, levels, dt, solver, limits=limits)
            for name, levels in variants.items()
        }
        r1 = [r.level_residuals[0] for r in res.values()]
        tol = 10 * tolerance(solver) * max(1.0, max(r1))
        assert max(r1) - min(r1) <= tol, (solver, r1)
        # Level 2's residual does not depend on whether a level 3 exists.
        r2 = res["with level 2"].level_residuals[1], res["levels 2 and 3"].level_residuals[1]
        assert abs(r2[0] - r2[1]) <= 10 * tolerance(solver) * max(1.0, *r2), (solver, r2)
        if limits:
            for r in res.values():
                h = diffik.build_hierarchy(cfg, [top], dt, limits)
                assert np.all(h.G @ r.dq <= h.h + 10 * tolerance(solver))


@settings(derandomize=True, max_examples=30, deadline=None)
@given(arms())
def test_lower_levels_never_change_higher_residuals(arm: dict[str, Any]) -> None:
    cfg, top, rng = _setup(arm)
    _check(cfg, top, rng, FREE_SOLVERS, [], dt=0.01)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(arms())
def test_strictness_holds_with_active_limits(arm: dict[str, Any]) -> None:
    cfg, top, rng = _setup(arm)
    model = cfg.model
    # vmax = 0.8 rad/s and dt = 0.05: steps of at most 0.04 rad, far below what the
    # tip asks for, so the velocity limit is active; the joint ranges may be too.
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    res = diffik.solve_ik_result(cfg, [top], 0.05, "hdaqp", limits=limits)
    assert "VelocityLimit" in res.active_limits
    _check(cfg, top, rng, LIMITED_SOLVERS, limits, dt=0.05)
