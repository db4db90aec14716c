"""The level-entry Protocols (diffik.tasks.kinds) and objective-only tasks as levels.

References are independent of diffik's solvers: numpy's null space and pseudo-inverse,
and mink's own weighted solve (``mink.solve_ik``, equality ``constraints`` for a level
that is met exactly).
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import pytest

import diffik
from diffik.hqp.rows import objective_rows
from diffik.solve.registry import tolerance
from diffik.tasks.kinds import (
    EqualityTask,
    FeedForward,
    InequalityTask,
    ObjectiveTask,
    entry_kind,
    has_feedforward,
)
from tests.helpers.hqp_helpers import relative_error
from tests.tasks.test_mink_tasks import (
    DT,
    TASKS,
    damping_task,
    frame_task,
    kinetic_energy_task,
    robot,
)


class NoGain:
    cost = 1.0

    def compute_error(self, configuration: Any) -> np.ndarray:
        return np.zeros(1)

    def compute_jacobian(self, configuration: Any) -> np.ndarray:
        return np.zeros((1, 7))


class Quadratic:
    """An objective-only task with a given ``(H, c)``."""

    def __init__(self, hess: Any, lin: Any) -> None:
        self.hess, self.lin = hess, lin

    def compute_qp_objective(self, configuration: Any) -> Any:
        return mink.Objective(np.asarray(self.hess), np.asarray(self.lin))


def entries() -> list[Any]:
    r = robot("arm")
    out = [make(r) for make, _ in TASKS.values()]
    out += [mink.ConfigurationLimit(r.model), mink.VelocityLimit(r.model, {"j1": 1.0})]
    out += [diffik.VelocityTask("tip"), diffik.HalfPlaneTask("tip", [0.0, 1.0], 0.0)]
    out += [NoGain(), Quadratic(np.eye(7), np.zeros(7)), "posture", 3.0, None]
    return out


def test_entry_kind_is_isinstance_on_the_protocols() -> None:
    expected = {
        "KineticEnergyRegularizationTask": "objective",
        "ConfigurationLimit": "inequality",
        "VelocityLimit": "inequality",
        "HalfPlaneTask": "inequality",
        "Quadratic": "objective",
        "NoGain": None,
        "str": None,
        "float": None,
        "NoneType": None,
    }
    for entry in entries():
        name = type(entry).__name__
        by_protocol = (
            "inequality"
            if isinstance(entry, InequalityTask)
            else "equality"
            if isinstance(entry, EqualityTask)
            else "objective"
            if isinstance(entry, ObjectiveTask)
            else None
        )
        assert entry_kind(entry) == by_protocol == expected.get(name, "equality"), name
        assert has_feedforward(entry) == isinstance(entry, FeedForward)
    assert has_feedforward(diffik.VelocityTask("tip"))
    assert not has_feedforward(frame_task(robot("arm")))


def test_entries_of_no_kind_are_refused_with_what_they_lack() -> None:
    r = robot("arm")
    for levels, message in [
        ([[NoGain()]], r"level 1, entry 1 \(NoGain\): .* has compute_error and "
         r"compute_jacobian but no gain: an equality task needs a gain"),
        ([[damping_task(r)], ["posture"]], r"level 2, entry 1 \(str\): 'posture' is neither a "
         r"task \(compute_error, compute_jacobian, gain, cost\), an inequality task "
         r"\(compute_qp_inequalities\) nor an objective-only task \(compute_qp_objective\)"),
    ]:  # fmt: skip
        with pytest.raises(diffik.InvalidInput, match=message):
            diffik.build_hierarchy(r.cfg, levels, DT)
        with pytest.raises(diffik.InvalidInput, match=message):
            diffik.IKSolver(r.model, levels, DT)


def null_space_minimizer(
    a1: np.ndarray, b1: np.ndarray, hess: np.ndarray, lin: np.ndarray
) -> np.ndarray:
    """argmin 1/2 x^T H x + c^T x over the least-squares optima of |A1 x - b1| (numpy)."""
    x1 = np.linalg.pinv(a1) @ b1
    _, s, vt = np.linalg.svd(a1)
    rank = int(np.sum(s > 1e-10 * s[0]))
    n = vt[rank:].T
    z = -np.linalg.pinv(n.T @ hess @ n) @ n.T @ (hess @ x1 + lin)
    return x1 + n @ z


@pytest.mark.parametrize("model_name", ["arm", "floating", "iiwa"])
def test_kinetic_energy_as_last_level_is_its_minimizer_in_the_null_space(model_name: str) -> None:
    r = robot(model_name)
    cfg = r.cfg
    frame = mink.FrameTask(r.site, "site", position_cost=1.0, orientation_cost=0.0)
    target = cfg.get_transform_frame_to_world(r.site, "site") @ mink.SE3.exp(
        np.array([0.01, -0.02, 0.01, 0.0, 0.0, 0.0]))  # fmt: skip
    frame.set_target(target)
    energy = kinetic_energy_task(r)
    levels = [[frame], [energy]]
    h = diffik.build_hierarchy(cfg, levels, DT, limits=[])
    hess, lin = energy.compute_qp_objective(cfg)
    ref = null_space_minimizer(h.levels[0].A, h.levels[0].b, hess, lin)
    for solver in ("closed-form", "hdaqp"):
        dq = diffik.solve_ik(cfg, levels, DT, solver=solver, limits=[]) * DT
        assert relative_error(dq, ref) <= max(1e-9, tolerance(solver)), solver
    ik = diffik.IKSolver(r.model, levels, DT, limits=[])
    assert relative_error(ik.solve_v(cfg) * DT, ref) <= tolerance("hdaqp")
    # mink: the energy minimized subject to a 6-D frame task held exactly (mink's
    # equality constraints take J dq = -a e unweighted: the frame task at cost 1).
    six = mink.FrameTask(r.site, "site", position_cost=1.0, orientation_cost=1.0)
    six.set_target(target)
    v_mink = mink.solve_ik(cfg, [energy], DT, "daqp", damping=0.0, limits=[], constraints=[six])
    v = diffik.solve_ik(cfg, [[six], [energy]], DT, solver="closed-form", limits=[])
    assert r.model.nv > 6  # freedom is left to the energy
    assert relative_error(v * DT, v_mink * DT) <= 1e-7


def test_an_objective_and_tasks_in_one_level_weigh_as_in_mink() -> None:
    """One level [DampingTask, KineticEnergyRegularizationTask, FrameTask]: the weighted
    sum mink minimizes (with lm_damping 0 and no global damping)."""
    r = robot("arm")
    tasks = [damping_task(r), kinetic_energy_task(r), frame_task(r)]
    v_mink = mink.solve_ik(r.cfg, tasks, DT, "daqp", damping=0.0, limits=[])
    for solver in ("closed-form", "hdaqp"):
        v = diffik.solve_ik(r.cfg, [tasks], DT, solver=solver, limits=[])
        assert relative_error(v * DT, v_mink * DT) <= max(1e-8, tolerance(solver)), solver


def test_ik_solver_refactors_the_objective_every_step() -> None:
    r = robot("arm")
    energy = kinetic_energy_task(r)
    levels = [[frame_task(r)], [energy]]
    ik = diffik.IKSolver(r.model, levels, DT, limits=[])
    cfg = mink.Configuration(r.model, r.q)
    for step in range(4):
        built = ik.build(cfg)
        ref = diffik.build_hierarchy(cfg, levels, DT, limits=[])
        for lv, want in zip(built.levels, ref.levels, strict=True):
            np.testing.assert_array_equal(lv.A, want.A)
            np.testing.assert_array_equal(lv.b, want.b)
        hess = energy.compute_qp_objective(cfg).H
        np.testing.assert_allclose(
            built.levels[1].A.T @ built.levels[1].A, hess, rtol=1e-10, atol=1e-12 * hess.max()
        )
        cfg.integrate_inplace(ik.solve_v(cfg), DT)
        assert step >= 0


def test_semi_definite_objectives_give_rank_rows() -> None:
    r = robot("arm")
    cfg = r.cfg
    rng = np.random.default_rng(5)
    basis = np.linalg.qr(rng.standard_normal((7, 7)))[0][:, :3]
    hess = basis @ np.diag([4.0, 1.0, 0.25]) @ basis.T
    lin = basis @ np.array([1.0, -2.0, 0.5])
    a, b = objective_rows(Quadratic(hess, lin), cfg, (1, 0))
    assert a.shape == (3, 7) and b.shape == (3,)
    np.testing.assert_allclose(a.T @ a, hess, atol=1e-12)
    np.testing.assert_allclose(a.T @ b, -lin, atol=1e-12)
    a, b = objective_rows(Quadratic(np.zeros((7, 7)), np.zeros(7)), cfg, (1, 0))
    assert a.shape == (0, 7) and b.shape == (0,)
    # As the last level under a 2-row level: the minimizer within the null space.
    freeze = mink.DofFreezingTask(r.model, [0, 3])
    levels: list[list[Any]] = [[freeze], [Quadratic(hess, lin)], [damping_task(r)]]
    h = diffik.build_hierarchy(cfg, levels, DT, limits=[])
    dq = diffik.solve_ik(cfg, levels, DT, solver="closed-form", limits=[]) * DT
    x = null_space_minimizer(h.levels[0].A, h.levels[0].b, hess, lin)
    np.testing.assert_allclose(hess @ dq + lin, hess @ x + lin, atol=1e-10)  # same optimum


@pytest.mark.parametrize(
    ("hess", "lin", "message"),
    [
        (np.diag([1.0] * 6 + [0.0]), np.eye(7)[6], r"unbounded below: c has a component of "
         r"norm 1 in the null space of H \(rank 6 of 7\)"),
        (np.zeros((7, 7)), np.eye(7)[0], r"unbounded below: H = 0"),
        (np.triu(np.ones((7, 7))), np.zeros(7), r"H must be symmetric, got max \|H - H\^T\| = 1"),
        (np.diag([1.0] * 6 + [-1.0]), np.zeros(7), r"H must be positive semi-definite, got the "
         r"smallest eigenvalue -1 \(largest 1\)"),
        (np.eye(6), np.zeros(6), r"H must have shape \(7, 7\) and c \(7,\) \(nv = 7 of the "
         r"model\), got \(6, 6\) and \(6,\)"),
        (np.eye(7) * np.nan, np.zeros(7), r"H and c must be finite"),
    ],
)  # fmt: skip
def test_bad_objectives_are_named_input_errors(hess: Any, lin: Any, message: str) -> None:
    r = robot("arm")
    levels = [[damping_task(r)], [Quadratic(hess, lin)]]
    with pytest.raises(diffik.InvalidInput, match=r"^level 2, entry 1 \(Quadratic\): .*" + message):
        diffik.solve_ik(r.cfg, levels, DT, limits=[])
    with pytest.raises(diffik.InvalidInput, match=r"^level 2, entry 1 \(Quadratic\): .*" + message):
        diffik.IKSolver(r.model, levels, DT, limits=[]).solve(r.cfg)


def test_objective_task_errors_are_labelled() -> None:
    r = robot("arm")
    energy = mink.KineticEnergyRegularizationTask(cost=1.0)  # no set_dt
    with pytest.raises(
        diffik.InvalidInput,
        match=r"^level 2, entry 1 \(KineticEnergyRegularizationTask\): No integration timestep "
        r"set for KineticEnergyRegularizationTask",
    ):
        diffik.solve_ik(r.cfg, [[damping_task(r)], [energy]], DT)

    class NotAPair:
        def compute_qp_objective(self, configuration: Any) -> Any:
            return 3.0

    with pytest.raises(
        diffik.InvalidInput,
        match=r"^level 1, entry 1 \(NotAPair\): compute_qp_objective must return \(H, c\)",
    ):
        diffik.build_hierarchy(r.cfg, [[NotAPair()]], DT)


def test_a_limit_must_be_an_inequality_task() -> None:
    r = robot("arm")
    levels = [[damping_task(r)]]
    message = r"^limit 2 \(DampingTask\): .* has no compute_qp_inequalities"
    limits = [mink.ConfigurationLimit(r.model), damping_task(r)]
    with pytest.raises(diffik.InvalidInput, match=message):
        diffik.IKSolver(r.model, levels, DT, limits=limits)
    with pytest.raises(diffik.InvalidInput, match=message):
        diffik.build_hierarchy(r.cfg, levels, DT, limits=limits)
