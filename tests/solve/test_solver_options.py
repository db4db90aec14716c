"""A solve's options are checked when it is set up (:func:`diffik.solve.registry.check_options`).

Before, an option was only seen by the QP solver: an ``IKSolver`` with a misspelt or
mistyped DAQP setting ran for as long as no limit was active (the closed form's steps call
no QP) and raised mid-motion at the first that was.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import pytest

import diffik
from diffik.solve.registry import SOLVERS, available_solvers, check_options

DT = 0.01


@pytest.fixture
def planar3() -> tuple[Any, mink.Configuration, list[list[Any]], list[Any]]:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model)
    cfg.update(np.array([0.3, 0.5, -0.4]))
    levels = [[diffik.JointTargetTask(model, np.zeros(3), gain=0.01)]]  # never near a limit
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    return model, cfg, levels, limits


BAD = [
    ("hdaqp", {"primal_tl": 1e-9}, r"solver 'hdaqp' does not take the options \['primal_tl'\]: "
     r"expected its own \(damping, exact, reduce, reuse\) or DAQP's settings \(.*primal_tol"),
    ("hdaqp", {"primal_tol": "1e-9"}, r"solver 'hdaqp' does not take the options "
     r"\['primal_tol'\]: must be real number, not str"),
    ("hdaqp", {"reuse": "yes"}, r"reuse must be True or False, got 'yes'"),
    ("hdaqp", {"damping": 0.1}, r"the hdaqp backend cannot damp a level \(damping=0.1\)"),
    ("daqp", {"bogus": 1}, r"solver 'daqp' does not take the options \['bogus'\]: expected the "
     r"cascade's own"),
    ("daqp", {"primal_tol": "x"}, r"solver 'daqp' does not take the options \['primal_tol'\]: "
     r"TypeError: must be real number, not str"),
    ("quadprog", {"bogus": 1}, r"solver 'quadprog' does not take the options \['bogus'\]: "
     r"TypeError: solve_qp\(\) got an unexpected keyword argument 'bogus'"),
    ("osqp", {"eps_abs": "x"}, r"solver 'osqp' does not take the options \['eps_abs'\]: "
     r"TypeError"),
    ("quadprog", {"regularization": -1.0}, r"regularization must be finite and >= 0, got -1.0"),
    ("quadprog", {"eliminate": 1}, r"eliminate must be True or False, got 1"),
    ("closed-form", {"rcond": 1e-3}, r"the closed-form backend takes only 'damping', got rcond"),
]  # fmt: skip


@pytest.mark.parametrize(("solver", "options", "message"), BAD)
def test_a_bad_option_is_refused_where_the_solve_is_set_up(
    planar3: Any, solver: str, options: dict[str, Any], message: str
) -> None:
    model, cfg, levels, limits = planar3
    # The closed form's step meets the limits here: the QP solver is never called, so only
    # the set-up check can see the option.
    ok = diffik.solve_ik(cfg, levels, DT, solver="quadprog", limits=limits)
    np.testing.assert_allclose(ok, diffik.solve_ik(cfg, levels, DT, "closed-form"), atol=1e-9)
    calls = [
        lambda: diffik.IKSolver(model, levels, DT, solver, limits, **options),
        lambda: diffik.Controller(model, levels, DT, solver, limits, **options),
        lambda: diffik.solve_ik(cfg, levels, DT, solver, limits, **options),
        lambda: diffik.solve_ik_result(cfg, levels, DT, solver, limits, **options),
        lambda: diffik.solve_hierarchy(diffik.build_hierarchy(cfg, levels, DT, limits), solver,
                                       **options),
    ]  # fmt: skip
    for call in calls:
        with pytest.raises(diffik.InvalidInput, match=message):
            call()


@pytest.mark.parametrize("solver", ["closed-form", "hdaqp", "daqp", "quadprog", "osqp"])
@pytest.mark.parametrize("damping", ["0.1", True, float("nan"), -1.0])
def test_a_damping_that_is_no_number_is_named_by_every_backend(
    planar3: Any, solver: str, damping: Any
) -> None:
    """Before, damping='a' was a raw TypeError from a comparison deep in the backend."""
    model, cfg, levels, limits = planar3
    with pytest.raises(diffik.InvalidInput, match=r"damping must be finite and >= 0, got "):
        diffik.solve_ik(cfg, levels, DT, solver, limits if solver != "closed-form" else [],
                        damping=damping)  # fmt: skip
    with pytest.raises(diffik.InvalidInput, match=r"damping must be finite and >= 0, got "):
        diffik.IKSolver(model, levels, DT, solver, damping=damping)


def test_a_setting_that_only_makes_the_solver_fail_is_left_to_the_fallback(planar3: Any) -> None:
    """An iteration cap of 1 is a setting, not an input error: accepted at set-up; where
    the solver then fails, the fallback policy decides (tests/test_robust_fallback.py)."""
    model, _cfg, levels, limits = planar3
    cases: list[tuple[str, dict[str, Any]]] = [
        ("hdaqp", {"iter_limit": 1}),
        ("osqp", {"max_iter": 1}),
    ]
    for solver, options in cases:
        check_options(solver, options)
        diffik.IKSolver(model, levels, DT, solver, limits, **options)


@pytest.mark.parametrize("solver", [s for s in available_solvers() if SOLVERS.get(s)])
def test_every_solver_takes_its_own_tabled_settings(solver: str) -> None:
    check_options(solver, dict(SOLVERS[solver].settings))


def test_an_unknown_solver_is_named_before_its_options() -> None:
    with pytest.raises(diffik.UnknownSolver, match=r"unknown solver 'gurobi'"):
        check_options("gurobi", {"bogus": 1})
    with pytest.raises(diffik.UnknownSolver, match=r"unknown solver 'gurobi'"):
        check_options("gurobi", {})


def test_a_backends_own_keywords_are_read_off_its_signature() -> None:
    from diffik.solve.backends.cascade import solve_cascade
    from diffik.solve.backends.hdaqp import solve_hdaqp
    from diffik.solve.registry import own_keywords, solver_settings

    assert own_keywords(solve_hdaqp) == {"damping", "reuse", "exact", "reduce"}
    assert own_keywords(solve_cascade) == {
        "damping",
        "regularization",
        "relax",
        "eliminate",
        "refine",
    }
    options = {"relax": 1e-9, "eliminate": False, "eps_abs": 1e-8}
    assert solver_settings(solve_cascade, options) == {"eps_abs": 1e-8}
    with pytest.raises(diffik.InvalidInput, match=r"relax must be finite and >= 0, got nan"):
        solver_settings(solve_cascade, {"relax": float("nan")})
