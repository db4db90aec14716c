"""The failure policy: the default solver always answers, a named solver raises.

``solver=None`` (the default) is ``"hdaqp"`` with the backup solvers: where hdaqp fails
the same hierarchy is solved by the next backup that answers and the result says so;
it raises only when no backend can. A named solver's failures raise. The failures are
real (DAQP's ``iter_limit=1``, which the backups do not inherit), not patched.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import pytest

import diffik
import diffik.solve.fallback as fb
from tests.helpers.hqp_helpers import seed_levels

DT = 0.01


@pytest.fixture(scope="module")
def problem() -> tuple[mink.Configuration, list[list[Any]], list[Any]]:
    model = diffik.load_scene("planar3")
    cfg = mink.Configuration(model, np.array([0.3, 0.5, -0.4]))
    return cfg, seed_levels(model), [diffik.velocity_limit(model, scale=0.05)]


def test_resolve_states_the_policy() -> None:
    assert fb.resolve(None, None) == ("hdaqp", True, False)  # backups, then raise
    assert fb.resolve("hdaqp", None) == ("hdaqp", False, True)  # named: raise
    assert fb.resolve(None, False) == ("hdaqp", False, True)
    assert fb.resolve("daqp", True) == ("daqp", True, True)  # the whole chain


def test_the_default_solver_falls_back_to_another_solver(problem: Any) -> None:
    cfg, levels, limits = problem
    res = diffik.solve_ik_result(cfg, levels, DT, limits=limits, iter_limit=1)
    ref = diffik.solve_ik_result(cfg, levels, DT, "daqp", limits)
    assert res.fallback == "solver:daqp" and res.backend == "cascade"
    assert res.solver == "hdaqp"
    np.testing.assert_allclose(res.dq, ref.dq, atol=1e-12)
    v = diffik.solve_ik(cfg, levels, DT, limits=limits, iter_limit=1)
    np.testing.assert_allclose(v, ref.v, atol=1e-10)
    plain = diffik.solve_ik_result(cfg, levels, DT, limits=limits)  # no failure: no fallback
    assert plain.fallback is None and plain.backend == "hdaqp"


def test_a_named_solver_raises(problem: Any) -> None:
    cfg, levels, limits = problem
    with pytest.raises(diffik.SolverFailure, match=r"'hdaqp' failed on the hierarchy: DAQP exit"):
        diffik.solve_ik_result(cfg, levels, DT, "hdaqp", limits, iter_limit=1)
    with pytest.raises(diffik.SolverFailure, match=r"'hdaqp' failed on the hierarchy: DAQP exit"):
        diffik.solve_ik(cfg, levels, DT, "hdaqp", limits, iter_limit=1)
    with pytest.raises(diffik.SolverFailure, match=r"'hdaqp' failed on the hierarchy: DAQP exit"):
        diffik.solve_ik_result(cfg, levels, DT, None, limits, fallback=False, iter_limit=1)


def test_the_default_raises_when_no_backend_can_solve(
    problem: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg, levels, limits = problem
    monkeypatch.setattr(fb, "BACKUP_SOLVERS", ("hdaqp", "osqp"))
    # osqp at its tabled settings answers this step: the chain uses it ...
    res = diffik.solve_ik_result(cfg, levels, DT, limits=limits, iter_limit=1)
    assert res.fallback == "solver:osqp"
    # ... and with no backup left the default raises, naming what was tried; it never
    # substitutes the clipped closed form or zero velocity.
    monkeypatch.setattr(fb, "BACKUP_SOLVERS", ("hdaqp",))
    with pytest.raises(
        diffik.SolverFailure,
        match=r"'hdaqp' failed on the hierarchy: DAQP exit flag .*no backup solver answered "
        r"either \(none installed\)",
    ):
        diffik.solve_ik_result(cfg, levels, DT, limits=limits, iter_limit=1)


def test_the_default_raises_on_contradictory_limits() -> None:
    h = diffik.Hierarchy.from_arrays(
        [(np.eye(2), np.zeros(2))],
        G=np.array([[1.0, 0.0], [-1.0, 0.0]]),
        h=np.array([-1.0, -1.0]),  # x <= -1 and x >= 1
    )
    with pytest.raises(diffik.InfeasibleLimits):
        diffik.solve_hierarchy(h)
    assert diffik.solve_hierarchy(h, fallback=True).fallback == "zero"  # the explicit chain


def test_ik_solver_follows_the_policy(problem: Any) -> None:
    cfg, levels, limits = problem
    ik = diffik.IKSolver(cfg.model, levels, DT, limits=limits, iter_limit=1)
    res = ik.solve(cfg)
    assert res.fallback == "solver:daqp" and res.solver == "hdaqp"
    ref = diffik.solve_ik_result(cfg, levels, DT, "daqp", limits)
    np.testing.assert_allclose(ik.solve_v(cfg), ref.v, atol=1e-10)
    named = diffik.IKSolver(cfg.model, levels, DT, solver="hdaqp", limits=limits, iter_limit=1)
    with pytest.raises(diffik.SolverFailure, match=r"DAQP exit flag"):
        named.solve(cfg)
    with pytest.raises(diffik.UnknownSolver):
        diffik.IKSolver(cfg.model, levels, DT, solver="nope")
