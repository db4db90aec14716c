"""The daqp cascade on Menagerie's unitree_g1: a degenerate level QP, an answer over the box.

Both from ``benchmarks/fuzz_stacks.py unitree_g1 --solver daqp`` (issue 11, seventeenth
session):

- ``tests/data/g1_daqp_degenerate_levels.npz``: two posture QPs of the cascade (19
  directions under 74 rows, 24 of them active at ``z = 0``, which meets every row) that
  DAQP at the table's ``primal_tol`` 1e-8 called infeasible (exit flag -1) and cycling
  (-2), and a third (a fuzz at three times the rate) infeasible at 1e-7 too: a named
  solver's ``SolverFailure`` mid-loop (1 of 24 fuzz runs, 3 of 24 once the nearly met
  levels were polished). ``cascade_qp._daqp`` now calls DAQP again at ten times the
  tolerance, up to its own 1e-6, where ``x = 0`` is feasible; with it the file's whole
  step (seed 1, step 88) is solved, its levels hdaqp's.
- ``tests/data/g1_daqp_over_box.npz`` (seed 13, step 30, a cold solve): DAQP's answer
  passed a bound by 6e-9 (within its ``primal_tol``) and left the feet and CoM at
  1.4e-8; the polish of a nearly met level (``cascade._debiased``) needs a point within
  the limits, so it starts from that answer clipped to the box.

And from the property test's random hierarchies (``tests/solve/test_cascade_property.py``,
issue 11's nineteenth session): two level-2 QPs (4 variables, 5 and 6 rows active at
``z = 0``) that DAQP called infeasible at every ``primal_tol`` up to its own, where
``z = 0`` is the optimum by its KKT conditions (``cascade_qp._zero_optimal``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import daqp
import numpy as np
import pytest

import diffik
import diffik.solve.backends.cascade_qp as cascade_qp
from diffik.exceptions import SolverFailure
from diffik.hqp.problem import Hierarchy
from diffik.hqp.results import level_residuals
from diffik.solve.backends.cascade_qp import solve_qp
from tests.helpers.hqp_helpers import box_hierarchy
from tests.helpers.lexicographic import lexicographic_box
from tests.solve.test_cascade_property import _problem

DATA = Path(__file__).resolve().parent.parent / "data"
DEGENERATE = np.load(DATA / "g1_daqp_degenerate_levels.npz")
#: The table's DAQP setting for the cascade (diffik.solve.registry).
TABLE = {"primal_tol": 1e-8}


def _qp(n: int) -> tuple[np.ndarray, ...]:
    return tuple(DEGENERATE[f"c{n}_{k}"] for k in "pqgh")


def _hierarchy(z: Any) -> Hierarchy:
    levels = [(z[f"A{k}"], z[f"b{k}"]) for k in range(int(z["nlevels"]))]
    return box_hierarchy(levels, z["lb"], z["ub"])


@pytest.mark.parametrize(
    ("case", "flags", "active"), [(0, (-1, 1), 24), (1, (-2, 1), 28), (2, (-1, -1, 1), 23)]
)
def test_a_degenerate_level_qp_is_solved_at_a_looser_tolerance(
    case: int, flags: tuple[int, ...], active: int
) -> None:
    p, q, g, h = _qp(case)
    assert float(h.min()) >= 0.0  # z = 0 meets every row, ``active`` of them to 1e-12
    assert int(np.count_nonzero(h < 1e-12)) == active
    sense = np.zeros(h.size, dtype=np.int32)
    for tol, flag in zip((1e-8, 1e-7, 1e-6), flags, strict=False):
        _, _, got, _ = daqp.solve(p, q, g, h, np.full(h.size, -1e30), sense, primal_tol=tol)
        assert got == flag  # what DAQP answers at the table's tolerance, then the retries'
    x = solve_qp("daqp", 2, p, q, g, h, TABLE)
    assert float((g @ x - h).max()) <= 1e-6  # the last retry's primal_tol
    # No worse than z = 0 (feasible, objective 0): the optimum is 0 to 1e-22 (SciPy's
    # SLSQP); DAQP's retries answered 4.2e-10, 4.2e-8 and 5.3e-12 from it
    # with objectives above 0, so 0 is taken.
    assert 0.5 * x @ p @ x + q @ x <= 0.0
    assert float(np.abs(x).max()) <= 1e-9


def test_the_retry_only_where_zero_is_feasible_and_below_daqps_tolerance(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Calls again at ten times the last ``primal_tol``, up to DAQP's 1e-6, only while
    DAQP answers infeasible or cycling and where ``x = 0`` meets every row and bound."""
    calls: list[dict[str, Any]] = []
    answers: list[tuple[Any, int]] = []

    def scripted(*args: Any) -> Any:
        calls.append(args[-1])
        return answers.pop(0)

    monkeypatch.setattr(cascade_qp, "daqp_call", scripted)
    # x = 0 feasible, not optimal (q pulls x_2 up, no row holds it): a failure is raised.
    p, q = np.eye(2), np.array([0.0, -1.0])
    g, h = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([0.0, 1.0])

    def run(settings: dict[str, Any], script: list[tuple[Any, int]], **kw: Any) -> list[Any]:
        calls.clear()
        answers[:] = script
        try:
            solve_qp("daqp", 1, p, q, kw.get("g", g), kw.get("h", h), settings, kw.get("box"))
        except SolverFailure:
            pass
        return list(calls)

    assert run(TABLE, [(None, -1), (np.zeros(2), 1)]) == [TABLE, {"primal_tol": 1e-7}]
    assert run(TABLE, [(None, -2), (None, -1), (None, -2)]) == [
        TABLE,
        {"primal_tol": 1e-7},
        {"primal_tol": 1e-6},
    ]
    assert run(TABLE, [(None, -1), (None, -3)]) == [TABLE, {"primal_tol": 1e-7}]  # then: no
    assert run({"primal_tol": 3e-7}, [(None, -1), (None, -1)]) == [
        {"primal_tol": 3e-7},
        {"primal_tol": 1e-6},
    ]
    assert run({"primal_tol": 1e-6}, [(None, -1)]) == [{"primal_tol": 1e-6}]  # DAQP's own
    assert run({}, [(None, -1)]) == [{}]
    assert run(TABLE, [(None, -3)]) == [TABLE]  # unbounded: no retry
    assert run(TABLE, [(None, -1)], h=np.array([-1.0, 1.0])) == [TABLE]  # x = 0 infeasible
    box = (np.array([0.5, -1.0]), np.array([1.0, 1.0]))  # lb > 0 on dof 0
    assert run(TABLE, [(None, -1)], box=box) == [TABLE]
    box = (np.array([-0.5, -1.0]), np.array([1.0, 1.0]))
    assert run(TABLE, [(None, -1), (np.zeros(2), 1)], box=box) == [TABLE, {"primal_tol": 1e-7}]
    answers[:] = [(None, -1), (None, -1), (None, -1)]
    with pytest.raises(SolverFailure, match=r"level 2: no solution found \(DAQP exit flag -1\)"):
        solve_qp("daqp", 1, p, q, g, h, TABLE)


def test_zero_is_taken_where_every_retry_fails_only_if_its_kkt_conditions_hold() -> None:
    """``x = 0`` optimal iff ``-q`` is in the cone of the rows active there (or ``q = 0``),
    for general rows and for DAQP's simple bounds (``lb``, ``h`` the upper bound)."""
    g = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    h = np.array([0.0, 0.0, 1.0])  # rows 0 and 1 active at 0, row 2 not
    assert cascade_qp._zero_optimal(np.array([-1.0, -2.0]), g, h, None)
    assert not cascade_qp._zero_optimal(np.array([1.0, -2.0]), g, h, None)  # x_1 < 0 gains
    assert not cascade_qp._zero_optimal(np.array([-1.0, -1.0]), g[2:], h[2:], None)
    assert cascade_qp._zero_optimal(np.zeros(2), g, h, None)
    none = np.zeros((0, 2))
    lb, ub = np.array([0.0, -1.0]), np.array([1.0, 0.0])  # dof 0 at lb, dof 1 at ub
    assert cascade_qp._zero_optimal(np.array([1.0, -1.0]), none, ub, lb)
    assert not cascade_qp._zero_optimal(np.array([-1.0, -1.0]), none, ub, lb)


@pytest.mark.parametrize("seed", [1962, 2306])
def test_a_level_qp_daqp_calls_infeasible_at_every_tolerance_is_solved_at_zero(
    seed: int,
) -> None:
    """Two random hierarchies of the property test whose level-2 QP (4 variables, 5 and 6
    rows active at ``z = 0``) DAQP calls infeasible up to its own ``primal_tol``: ``z = 0``
    is its optimum, and the cascade's levels are the exact reference's to 1.1e-9 (the daqp
    cascade's regularization moves level 1's image; tolerance 1e-5 as the property test's)."""
    levels, vel = _problem(seed)
    hierarchy = box_hierarchy(levels, -vel, vel)
    got = diffik.solve_hierarchy(hierarchy, "daqp", fallback=False).level_residuals
    want = lexicographic_box(levels, -vel, vel)
    for a, b in zip(got, want, strict=True):
        assert b is not None and abs(a - b) <= 1e-5 * max(1.0, b)


def test_the_degenerate_step_is_solved_and_its_levels_are_hdaqps() -> None:
    hierarchy = _hierarchy(DEGENERATE)
    dq = diffik.solve_hierarchy(hierarchy, "daqp", fallback=False).dq
    exact = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    lb, ub = DEGENERATE["lb"], DEGENERATE["ub"]
    assert float(np.maximum(lb - dq, dq - ub).max()) <= 1e-7
    mine, theirs = level_residuals(hierarchy, dq), level_residuals(hierarchy, exact)
    assert mine[0] <= 1e-15 and theirs[0] <= 1e-15
    assert abs(mine[1] - theirs[1]) <= 1e-12  # measured 4.7e-15


def test_an_answer_over_the_box_is_clipped_before_the_polish() -> None:
    z = np.load(DATA / "g1_daqp_over_box.npz")
    hierarchy = _hierarchy(z)
    dq = diffik.solve_hierarchy(hierarchy, "daqp", fallback=False).dq
    exact = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    mine, theirs = level_residuals(hierarchy, dq), level_residuals(hierarchy, exact)
    assert mine[0] <= 1e-15  # 1.4e-8 before, the polish refusing a point over the box
    assert abs(mine[1] - theirs[1]) <= 1e-15 and abs(mine[2] - theirs[2]) <= 1e-12
    assert float(np.maximum(z["lb"] - dq, dq - z["ub"]).max()) <= 0.0
