"""Every input error and solver failure: its exception type and its message."""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import pytest

import diffik
from diffik.solve.registry import available_solvers
from tests.helpers.hqp_helpers import seed_levels


@pytest.fixture
def seed_problem() -> tuple[mink.Configuration, list[list[Any]]]:
    """planar3 at q = (0.3, 0.5, -0.4) with the seed's two levels (not conftest's model)."""
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.array([0.3, 0.5, -0.4]))
    return cfg, seed_levels(model)


class WrongShape:
    """A task whose Jacobian is for another model (nv = 5)."""

    gain, cost = 1.0, 1.0

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return np.zeros(2)

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return np.zeros((2, 5))


class NonFinite(WrongShape):
    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return np.array([np.nan, 0.0])

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return np.ones((2, 3))


def test_empty_hierarchy_and_empty_level(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    with pytest.raises(diffik.InvalidInput, match=r"levels must be a non-empty sequence.*\[\]"):
        diffik.solve_ik(cfg, [], 0.01)
    with pytest.raises(diffik.InvalidInput, match=r"level 2 must be a non-empty sequence"):
        diffik.solve_ik(cfg, [levels[0], []], 0.01)
    with pytest.raises(diffik.InvalidInput, match=r"level 1 must be .*wrap a single task"):
        diffik.solve_ik(cfg, [levels[0][0]], 0.01)
    with pytest.raises(diffik.InvalidInput, match="the hierarchy has no levels"):
        diffik.solve_hierarchy(diffik.Hierarchy([], np.zeros((0, 3)), np.zeros(0), (), (), 3))


def test_entry_that_is_no_task(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    with pytest.raises(
        diffik.InvalidInput, match=r"level 2, entry 2 \(str\): 'posture' is neither a task"
    ):
        diffik.solve_ik(cfg, [levels[0], [levels[1][0], "posture"]], 0.01)
    with pytest.raises(diffik.InvalidInput, match=r"limit 1 \(int\): 3 has no compute_qp"):
        diffik.solve_ik(cfg, levels, 0.01, limits=[3])


def test_jacobian_that_does_not_match_the_model(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    with pytest.raises(
        diffik.InvalidInput,
        match=r"level 2, entry 1 \(WrongShape\).*Jacobian \(k, 3\) \(nv = 3 of the model\), "
        r"got \(2,\) and \(2, 5\)",
    ):
        diffik.solve_ik(cfg, [levels[0], [WrongShape()]], 0.01)


def test_non_finite_values(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    with pytest.raises(
        diffik.InvalidInput, match=r"level 1, entry 1 \(NonFinite\): the task's error must be"
    ):
        diffik.solve_ik(cfg, [[NonFinite()]], 0.01)
    for dt in (0.0, -0.01, np.inf, np.nan, "fast"):
        with pytest.raises(diffik.InvalidInput, match=r"dt must be a positive finite number"):
            diffik.solve_ik(cfg, levels, dt)  # type: ignore[arg-type]
    with pytest.raises(diffik.InvalidInput, match=r"level 1 \(A, b\): the matrix must be finite"):
        diffik.Hierarchy.from_arrays([(np.array([[np.inf, 0.0]]), np.zeros(1))])
    with pytest.raises(diffik.InvalidInput, match=r"must have shape \(m, 2\), got \(1, 3\)"):
        diffik.Hierarchy.from_arrays([(np.eye(2), np.zeros(2)), (np.ones((1, 3)), np.zeros(1))])


def _hand_made(**change: Any) -> diffik.Hierarchy:
    """A valid 3-dof hierarchy made by the constructor (box x <= 1 on every dof), changed."""
    eye = np.eye(3)
    fields: dict[str, Any] = {
        "levels": [diffik.Level(eye[:1], np.ones(1), np.zeros((0, 3)), np.zeros(0))],
        "G": np.vstack([eye, -eye]),
        "h": np.ones(6),
        "limit_names": ("box",),
        "limit_slices": (slice(0, 6),),
        "nv": 3,
        "box": (-np.ones(3), np.ones(3)),
        "general": np.zeros(0, dtype=int),
    }
    fields.update(change)
    return diffik.Hierarchy(**fields)


def _level(a: Any, b: Any) -> diffik.Level:
    return diffik.Level(a, b, np.zeros((0, 3)), np.zeros(0))


@pytest.mark.parametrize(
    ("hierarchy", "message"),
    [
        (_hand_made(levels=[_level(np.ones((2, 4)), np.ones(2))]),
         r"level 1 \(A, b\): the matrix must have shape \(m, 3\), got \(2, 4\)"),
        (_hand_made(levels=[_level(np.ones((2, 3)), np.ones(3))]),
         r"level 1 \(A, b\): the vector must have shape \(2,\), got \(3,\)"),
        (_hand_made(levels=[_level(np.array([[np.nan, 0.0, 0.0]]), np.ones(1))]),
         r"level 1 \(A, b\): the matrix must be finite"),
        (_hand_made(levels=[_level(np.eye(3)[:1], np.array([np.inf]))]),
         r"level 1 \(A, b\): the vector must be finite, got array\(\[inf\]\)"),
        (_hand_made(levels=[_level([[1.0, 0.0, 0.0]], [1.0])]),
         r"level 1 \(A, b\): expected numpy arrays, got list and list"),
        (_hand_made(levels=[(np.eye(3), np.ones(3))]),
         r"level 1 must be a diffik.Level, got tuple \(Hierarchy.from_arrays takes"),
        (_hand_made(levels="abc"), r"the hierarchy's levels must be a list of Level, got 'abc'"),
        (_hand_made(G=np.ones((6, 2))),
         r"hard rows \(G, h\): the matrix must have shape \(m, 3\), got \(6, 2\)"),
        (_hand_made(h=np.full(6, np.nan)),
         r"hard rows \(G, h\): the vector must be finite \(or \+inf for a bound\)"),
        (_hand_made(nv=5), r"level 1 \(A, b\): the matrix must have shape \(m, 5\)"),
        (_hand_made(nv=0), r"the hierarchy's nv must be a positive integer, got 0"),
        (_hand_made(box=(np.ones(2), np.ones(2))),
         r"the hierarchy's box must be two \(3,\) arrays \(lb, ub\)"),
        (_hand_made(box=(np.full(3, np.nan), np.ones(3))),
         r"the hierarchy's box must not hold NaN"),
        (_hand_made(general=np.array([6])),
         r"the hierarchy's general must be indices of rows of G \(0 to 5\), got array\(\[6\]\)"),
    ],
)  # fmt: skip
def test_a_hand_made_hierarchy_is_checked_before_it_is_solved(
    hierarchy: diffik.Hierarchy, message: str
) -> None:
    """solve_hierarchy checks a hierarchy made by the constructor (before: a 4-column
    level on nv = 3 solved to a 4-vector, a NaN bound was ignored, a tuple level raised
    AttributeError), for every solver."""
    for solver in (None, "closed-form", "quadprog"):
        with pytest.raises(diffik.InvalidInput, match=message):
            diffik.solve_hierarchy(hierarchy, solver)
    with pytest.raises(diffik.InvalidInput, match=r"expected a diffik\.Hierarchy"):
        diffik.solve_hierarchy((np.eye(3), np.ones(3)))  # type: ignore[arg-type]
    ok = diffik.solve_hierarchy(_hand_made())
    np.testing.assert_array_equal(ok.dq, [1.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: diffik.Hierarchy.from_arrays([([[1, 0], [1]], [1, 2])]),
         r"level 1: expected arrays of numbers, got \[\[1, 0\], \[1\]\]"),
        (lambda: diffik.Hierarchy.from_arrays([([[1, 0], [1]], [1, 2])], nv=2),
         r"level 1 \(A, b\): expected arrays of numbers"),
        (lambda: diffik.Hierarchy.from_arrays([np.eye(2)]),  # type: ignore[list-item]
         r"level 1: expected \(A, b\) or \(A, b, C, d\), got array"),
        (lambda: diffik.Hierarchy.from_arrays(None),  # type: ignore[arg-type]
         r"levels must be a sequence of \(A, b\) or \(A, b, C, d\) tuples, got None"),
        (lambda: diffik.Hierarchy.from_arrays([(np.eye(2), np.ones(2))], nv="2"),  # type: ignore[arg-type]
         r"nv must be a positive integer, got '2'"),
    ],
)  # fmt: skip
def test_from_arrays_names_what_is_wrong(call: Any, message: str) -> None:
    """Were a raw ValueError (a ragged list), IndexError (an array for a level), TypeError
    (None) and a shape message about (m, 2) for nv = '2'."""
    with pytest.raises(diffik.InvalidInput, match=message):
        call()


def test_from_arrays_refuses_an_infinite_equality_target() -> None:
    with pytest.raises(diffik.InvalidInput, match=r"level 1 \(A, b\): the vector must be finite"):
        diffik.Hierarchy.from_arrays([(np.eye(2), np.array([np.inf, 0.0]))])
    bounded = diffik.Hierarchy.from_arrays(  # +inf is still a bound that never binds
        [(np.eye(2), np.zeros(2))], G=np.eye(2), h=np.array([np.inf, 1.0])
    )
    assert np.isinf(bounded.h[0])


def test_task_without_target_is_an_input_error(seed_problem: Any) -> None:
    """mink's tasks and diffik's alike: a labelled TargetNotSet, which is an InvalidInput."""
    cfg, levels = seed_problem
    posture = mink.PostureTask(cfg.model, cost=1.0)
    tip = diffik.VelocityTask("tip")
    for task, message in [
        (posture, r"^level 2, entry 1 \(PostureTask\): .*target"),
        (tip, r"^level 2, entry 1 \(VelocityTask\): VelocityTask\('tip', .*no position target"),
    ]:
        for solve in (
            lambda t: diffik.solve_ik(cfg, [levels[0], [t]], 0.01),
            lambda t: diffik.IKSolver(cfg.model, [levels[0], [t]], 0.01).solve(cfg),
        ):
            with pytest.raises(diffik.TargetNotSet, match=message) as info:
                solve(task)
            assert isinstance(info.value, diffik.InvalidInput)
            assert isinstance(
                info.value.__cause__, (mink.exceptions.TargetNotSet, diffik.TargetNotSet)
            )


def test_unknown_solver(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    with pytest.raises(diffik.UnknownSolver, match=r"unknown solver 'mosek'") as info:
        diffik.solve_ik(cfg, levels, 0.01, "mosek")
    assert info.value.available == sorted(available_solvers())
    assert isinstance(info.value, ValueError)


def test_closed_form_refuses_inequalities_and_names_the_qp_backends(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    wall = diffik.HalfPlaneTask("tip", normal=[0.0, 1.0], offset=0.0)
    with pytest.raises(
        diffik.LimitsNotSupported,
        match=r"inequality rows of level 1 \(HalfPlaneTask\); use one of the QP backends: "
        r"hdaqp, .*daqp",
    ):
        diffik.solve_ik(cfg, [[wall], *levels], 0.01, "closed-form", limits=[])
    tight = [diffik.velocity_limit(cfg.model, scale=0.01)]
    with pytest.raises(diffik.LimitsNotSupported, match=r"active hard limit VelocityLimit"):
        diffik.solve_ik(cfg, levels, 0.01, "closed-form", limits=tight)
    # Inactive limits are fine: the unconstrained optimum is then the constrained one.
    loose = [diffik.velocity_limit(cfg.model, scale=100.0)]
    np.testing.assert_allclose(
        diffik.solve_ik(cfg, levels, 0.01, "closed-form", limits=loose),
        diffik.solve_ik(cfg, levels, 0.01, "hdaqp", limits=loose),
        atol=1e-7,
    )


def test_hdaqp_refuses_damping(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    with pytest.raises(diffik.InvalidInput, match=r"hdaqp backend cannot damp.*damping=0.1"):
        diffik.solve_ik(cfg, levels, 0.01, "hdaqp", damping=0.1)
    with pytest.raises(diffik.InvalidInput, match=r"damping must be finite and >= 0, got -1"):
        diffik.solve_ik(cfg, levels, 0.01, "daqp", damping=-1.0)


def test_iteration_limit_is_a_solver_failure_with_level_and_problem(seed_problem: Any) -> None:
    cfg, levels = seed_problem
    limits = [diffik.velocity_limit(cfg.model, scale=0.05)]
    with pytest.raises(diffik.SolverFailure, match=r"solver 'osqp' failed on level 1") as info:
        diffik.solve_ik(cfg, levels, 0.01, "osqp", limits=limits, max_iter=1)
    assert info.value.level == 0
    assert info.value.solver == "osqp"
    assert info.value.problem is not None and info.value.problem.P.shape == (3, 3)
    with pytest.raises(diffik.SolverFailure, match=r"'hdaqp' failed on the hierarchy: DAQP"):
        diffik.solve_ik(cfg, levels, 0.01, "hdaqp", limits=limits, iter_limit=1)


INFEASIBLE = diffik.Hierarchy.from_arrays(
    [(np.eye(2), np.zeros(2))],
    G=np.array([[1.0, 0.0], [-1.0, 0.0]]),
    h=np.array([-1.0, -1.0]),  # x <= -1 and x >= 1
)


@pytest.mark.parametrize("solver", ["hdaqp", "daqp", "quadprog", "clarabel"])
def test_contradictory_hard_limits(solver: str) -> None:
    with pytest.raises(diffik.InfeasibleLimits, match=r"hard limits array contradict each other"):
        diffik.solve_hierarchy(INFEASIBLE, solver)
