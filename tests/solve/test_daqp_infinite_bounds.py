"""Infinite bounds reach DAQP unclipped and are safe: ``hierarchy.box`` with ``±inf`` entries
(the library's own boxes use ``diffik.hqp.box_limits.NO_BOUND = 1e30``, DAQP's infinity; a caller
may build a :class:`diffik.Hierarchy` with ``inf``) and general hard rows with ``h = +inf``
give the same step as the same problem with ``1e30``, and as quadprog's cascade."""

from __future__ import annotations

import numpy as np
import pytest

import diffik
from diffik.hqp.problem import Hierarchy, Level
from diffik.solve.backends.hdaqp_layout import INF

NV = 3
B = np.array([0.5, -0.2, 0.1])  # level 1 asks dq = B
EXPECTED = np.array([0.1, -0.1, 0.1])  # clipped to ub[0], lb[1], ub[2]


def _hierarchy(big: float) -> Hierarchy:
    """Level 1 ``dq = B``; box ``[-0.1, -0.1, -big] <= dq <= [0.1, big, 0.1]``; one general
    row ``dq_0 + dq_1 <= big`` (never active)."""
    lb, ub = np.array([-0.1, -0.1, -big]), np.array([0.1, big, 0.1])
    eye = np.eye(NV)
    general = np.array([[1.0, 1.0, 0.0]])
    g = np.vstack([eye, -eye, general])
    h = np.concatenate([ub, -lb, [big]])
    empty = np.zeros((0, NV))
    levels = [Level(np.eye(NV), B.copy(), empty, np.zeros(0))]
    return Hierarchy(
        levels, g, h, ("box", "row"), (slice(0, 6), slice(6, 7)), NV, (lb, ub), np.array([6])
    )


# diffik.hqp.results.active_limits computes h - 1e-6 max(1, |h|): inf - inf, a NaN threshold
# (never active, so the report is right) and numpy's RuntimeWarning; left as it is.
@pytest.mark.filterwarnings("ignore:invalid value encountered in add:RuntimeWarning")
@pytest.mark.parametrize("solver", ["hdaqp", "quadprog"])
def test_infinite_bounds_give_the_step_of_daqps_infinity(solver: str) -> None:
    dq_inf = diffik.solve_hierarchy(_hierarchy(np.inf), solver, fallback=False).dq
    dq_big = diffik.solve_hierarchy(_hierarchy(INF), solver, fallback=False).dq
    np.testing.assert_allclose(dq_inf, EXPECTED, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dq_inf, dq_big, rtol=0, atol=1e-12)
    solution = diffik.solve_hierarchy(_hierarchy(np.inf), solver, fallback=False)
    assert solution.active_limits == ("box",)  # the general row at h = inf is not active
