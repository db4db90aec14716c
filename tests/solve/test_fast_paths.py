"""The per-step fast paths against independent references.

- one free direction left (closed form and cascade without an SVD) against the
  pinv-based projector (:func:`diffik.task_priority`), rank 1 and rank 0;
- DAQP's objective form of a large last level against the soft-row form, the
  quadprog cascade and the closed form, and its Gershgorin test;
- the soft-row norms DAQP sees under a non-identity objective;
- box bounds written in place against mink's own limit rows.
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

import diffik
import diffik.solve.backends.hdaqp_layout as layout
from diffik.hqp.box_limits import PLAN_ATTR, STACK_ATTR, BoxBuffers, box_stack
from diffik.hqp.problem import Hierarchy
from diffik.solve.backends.hdaqp import lift
from diffik.solve.registry import tolerance
from tests.helpers.hqp_helpers import relative_error, seed_levels


def one_direction_problems(count: int, seed: int) -> list[Hierarchy]:
    """nv = 3 to 7, level 1 of rank nv - 1, level 2 random; every fourth level 2 is
    orthogonal to the direction left (rank 0 there)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        nv = int(rng.integers(3, 8))
        a1 = rng.normal(size=(nv - 1, nv))
        a2 = rng.normal(size=(int(rng.integers(1, nv + 2)), nv))
        if i % 4 == 3:
            z = np.linalg.svd(a1)[2][-1]  # the direction level 1 leaves
            a2 -= np.outer(a2 @ z, z)
        levels = [(a1, rng.normal(size=nv - 1)), (a2, rng.normal(size=a2.shape[0]))]
        out.append(Hierarchy.from_arrays(levels, nv=nv))
    return out


@pytest.mark.parametrize("solver", ["closed-form", "daqp", "quadprog"])
def test_one_free_direction_equals_the_projector(solver: str) -> None:
    for h in one_direction_problems(24, seed=11):
        ref, _ = diffik.task_priority([(lv.A, lv.b) for lv in h.levels])
        dq = diffik.solve_hierarchy(h, solver).dq
        assert relative_error(dq, ref) <= max(1e-12, tolerance(solver)), solver
    for damping in (0.1, 1.0):  # damped: Chiaverini's X^T (X X^T + l^2)^-1 at every level
        for h in one_direction_problems(8, seed=12):
            ref, _ = diffik.task_priority([(lv.A, lv.b) for lv in h.levels], damping)
            dq = diffik.solve_hierarchy(h, solver, damping=damping).dq
            assert relative_error(dq, ref) <= max(1e-12, tolerance(solver))


def planar_problem(n: int, q: np.ndarray, limited: bool) -> Hierarchy:
    model = mujoco.MjModel.from_xml_string(diffik.planar_arm_xml([12.0 / n] * n, vmax=0.8))
    cfg = mink.Configuration(model, q)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)] if limited else []
    return diffik.build_hierarchy(cfg, seed_levels(model), 0.05, limits)


@pytest.mark.parametrize("limited", [False, True])
def test_a_large_last_level_as_daqp_objective(
    limited: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(4)
    n = 20
    for _ in range(6):
        h = planar_problem(n, np.full(n, 0.1) + 0.3 * rng.standard_normal(n), limited)
        assert lift(h)["f"] is not None  # the objective form is used
        dq = diffik.solve_hierarchy(h, "hdaqp").dq
        ref = diffik.solve_hierarchy(h, "quadprog" if limited else "closed-form").dq
        assert relative_error(dq, ref) <= tolerance("hdaqp")
        with monkeypatch.context() as m:
            m.setattr(layout, "OBJECTIVE_MIN_ROWS", 10**6)  # the soft-row form
            assert h.workspace is None  # a one-off hierarchy: every solve lays out anew
            assert lift(h)["f"] is None
            soft = diffik.solve_hierarchy(h, "hdaqp").dq
        assert relative_error(dq, soft) <= tolerance("hdaqp")
        if limited:  # DAQP's primal_tol 1e-10 on normalized rows: both forms below 1.2e-9
            assert np.all(h.G @ dq <= h.h + 1e-8)


def test_objective_only_for_provably_well_conditioned_large_levels() -> None:
    n = layout.OBJECTIVE_MIN_ROWS
    gram = layout.objective_gram(np.diag(np.linspace(1.0, 50.0, n)))  # cond 2500
    assert gram is not None
    np.testing.assert_allclose(gram, np.diag(np.linspace(1.0, 50.0, n) ** 2))
    assert layout.objective_gram(np.diag(np.linspace(1.0, 200.0, n))) is None  # cond 4e4
    assert layout.objective_gram(np.eye(n)[:-1]) is None  # fewer rows than dofs
    singular = np.eye(n)
    singular[:, 0] = singular[:, 1]
    assert layout.objective_gram(singular) is None  # rank-deficient
    small = np.eye(n - 1)
    assert layout.objective_gram(small) is None  # too few rows to be worth it
    rng = np.random.default_rng(2)
    dense = rng.normal(size=(3 * n, n))  # well conditioned but not diagonally dominant
    assert np.linalg.cond(dense.T @ dense) < layout.OBJECTIVE_COND
    gram = layout.objective_gram(dense)  # not by Gershgorin: by the Cholesky estimate
    assert gram is not None
    np.testing.assert_allclose(gram, dense.T @ dense, rtol=1e-14)
    # Dense and ill conditioned (cond 1e6): refused by the estimate too.
    u, _ = np.linalg.qr(rng.normal(size=(3 * n, n)))
    v, _ = np.linalg.qr(rng.normal(size=(n, n)))
    assert layout.objective_gram((u * np.geomspace(1.0, 1e-3, n)) @ v.T) is None


def test_soft_row_norms_in_daqps_metric() -> None:
    rows = np.array([[1.0, 0.0], [0.0, 1.0]])  # equal norms with H = I
    assert not layout._needs_lift(rows)
    metric = np.linalg.inv(np.diag([1.0, 4.0]))  # H = diag(1, 4): norms 1 and 1/2
    assert layout._needs_lift(rows, metric)
    assert not layout._needs_lift(rows * [1.0, 2.0], metric)  # rows scaled back to equal
    assert layout._needs_lift(np.zeros((1, 2)))  # a zero row is always lifted


def test_box_bounds_in_place_equal_minks_rows() -> None:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model)
    limits = [mink.ConfigurationLimit(model, gain=0.7), diffik.velocity_limit(model)]
    stack = box_stack(limits, model)
    assert stack is not None
    out = BoxBuffers(stack)
    h, lb, ub = out.h, out.lb, out.ub
    rng = np.random.default_rng(9)
    for dt in (0.01, 0.002, 0.01):
        q = rng.uniform(-1.0, 1.0, model.nq)
        cfg.update(q)
        out.fill(q, dt)
        rows = [lim.compute_qp_inequalities(cfg, dt) for lim in limits]
        g_ref = np.vstack([np.asarray(r.G, dtype=float) for r in rows])
        h_ref = np.concatenate([np.asarray(r.h, dtype=float) for r in rows])
        np.testing.assert_allclose(stack.g, g_ref, atol=0.0)
        np.testing.assert_allclose(h, h_ref, rtol=1e-14, atol=1e-15)
        inside = np.all(stack.g @ np.clip(np.zeros(model.nv), lb, ub) <= h + 1e-15)
        assert inside and np.all(lb <= ub)
        np.testing.assert_allclose(ub, np.minimum(h[:7], h[14:21]), rtol=0.0)
        np.testing.assert_allclose(lb, -np.minimum(h[7:14], h[21:28]), rtol=0.0)
    q[2] = np.inf
    with (
        np.errstate(invalid="ignore"),
        pytest.raises(diffik.InvalidInput, match=r"the configuration q must be finite"),
    ):
        out.fill(q, 0.01)


def test_box_plan_memo_is_per_limit_and_per_model() -> None:
    """The box layout is memoized on the limits themselves (no module-level cache): the same
    stack for the same limits and model, a new one for another model object, another list,
    or a limit whose values changed (then still equal to mink's rows)."""
    model = diffik.load_scene("arm7")
    config, velocity = mink.ConfigurationLimit(model, gain=0.7), diffik.velocity_limit(model)
    limits = [config, velocity]
    stack = box_stack(limits, model)
    assert stack is not None
    assert box_stack(list(limits), model) is stack  # a new list of the same limit objects
    memo = getattr(config, PLAN_ATTR)
    assert memo.model is model and memo.plan is stack.plans[0]
    assert getattr(velocity, PLAN_ATTR).plan is stack.plans[1]
    assert getattr(config, STACK_ATTR).stack is stack and not hasattr(velocity, STACK_ATTR)
    other = diffik.load_scene("arm7")  # equal sizes, another object: laid out anew
    assert box_stack(limits, other) is not stack
    with pytest.raises(diffik.InvalidInput, match=r"limit 1 \(ConfigurationLimit\) was built"):
        box_stack(limits, diffik.load_scene("planar3"))  # the memo does not skip the check
    swapped = box_stack([velocity, config], model)
    assert swapped is not None and swapped.names == ("VelocityLimit", "ConfigurationLimit")
    # Another limit object of the same kind keeps its own memo.
    twin = mink.ConfigurationLimit(model, gain=0.7)
    twin_stack = box_stack([twin, velocity], model)
    assert twin_stack is not None and twin_stack is not box_stack(limits, model)
    assert getattr(twin, PLAN_ATTR) is not getattr(config, PLAN_ATTR)
    # Values changed on the limit: a new plan, whose rows are mink's.
    config.gain = 0.3
    velocity.limit = 0.5 * velocity.limit
    changed = box_stack(limits, model)
    assert changed is not None and changed is not stack
    cfg = mink.Configuration(model)
    q = np.linspace(-0.5, 0.5, model.nq)
    cfg.update(q)
    out = BoxBuffers(changed)
    out.fill(q, 0.01)
    h_ref = np.concatenate([lim.compute_qp_inequalities(cfg, 0.01).h for lim in limits])
    np.testing.assert_allclose(out.h, h_ref, rtol=1e-14, atol=1e-15)
