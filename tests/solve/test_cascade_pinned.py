"""A pinned dof (``lb == ub``) or a zero-width pair of opposite rows, in every cascade solver.

Range recovery pins a joint far outside its range at ``lb == ub = -v_max dt``
(:mod:`diffik.hqp.range_recovery`); planar3 stretched at ``q = [5, 0, 0]`` then has a
rank-1 level 1. Passed as two opposite rows, that vertex made quadprog's dual active set
report "constraints are inconsistent" on 8 of the 41 problems here (12 of 100 of the same
family) and HiGHS fail on 1; the cascade now fixes pinned directions before level 1
(:func:`diffik.solve.backends.cascade_rows.pinned_start`). The exact answer is
independent of diffik: the pinned value, level 1 by bounded least squares over the
other joints, level 2 (``dq -> 0``) the minimum norm among level 1's optima by an
exhaustive search of the box's faces.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import scipy.optimize

import diffik
from diffik.hqp.problem import Hierarchy
from diffik.solve.backends.cascade_rows import PIN_TOL, merged_hard_rows, pinned_start
from diffik.solve.registry import available_solvers, tight_solvers, tolerance

#: Every qpsolvers solver the cascade drives, tight or not.
CASCADE_SOLVERS = [s for s in available_solvers() if s not in ("closed-form", "hdaqp")]
TIGHT_SOLVERS = frozenset(tight_solvers())
#: The pinned value [rad]: planar3's v_max dt at dt = 1e-3.
PIN = -3.14159e-3
#: planar3's distances [m] from each joint to the tip when stretched.
REACH = np.array([12.0, 7.0, 3.0])
#: The other joints' velocity box [rad]: +-v_max dt.
VDT = abs(PIN)


def stretched(theta: float, b1: np.ndarray, as_box: bool, width: float = 0.0) -> Hierarchy:
    """planar3 stretched along ``theta``: level 1 the tip (rank 1), level 2 ``dq -> 0``;
    joint 1 pinned at ``PIN`` (``ub - lb = width``), the others within ``+-VDT``; the box
    as ``Hierarchy.box`` or as raw rows ``[I; -I] dq <= [ub; -lb]``."""
    a1 = np.outer([-np.sin(theta), np.cos(theta)], REACH)
    lb = np.array([PIN - 0.5 * width, -VDT, -VDT])
    ub = np.array([PIN + 0.5 * width, VDT, VDT])
    g = np.vstack([np.eye(3), -np.eye(3)])
    hier = Hierarchy.from_arrays([(a1, b1), (np.eye(3), np.zeros(3))], g, np.concatenate([ub, -lb]))
    if as_box:
        hier = dataclasses.replace(hier, box=(lb, ub), general=np.zeros(0, dtype=int))
    return hier


def exact(hier: Hierarchy) -> np.ndarray:
    """The lexicographic optimum: joint 1 at ``PIN``; level 1's optimal image ``y1`` by
    bounded least squares over the free joints; then the minimum norm among level 1's
    optima, by enumerating the faces of the free joints' box (each at ``-VDT``, ``VDT``
    or free: on the face of the optimum its free joints are interior, and it is the
    minimum-norm point of ``A1 x = y1`` there)."""
    a1, b1 = hier.levels[0].A, hier.levels[0].b
    af, rhs = a1[:, 1:], b1 - a1[:, 0] * PIN
    lsq = scipy.optimize.lsq_linear(af, rhs, bounds=(-VDT, VDT), method="bvls", tol=1e-15)
    y1 = af @ lsq.x
    best = None
    for code in itertools.product((-1, 1, 0), repeat=2):
        fixed = np.array(code) != 0
        x = VDT * np.array(code, dtype=float)
        target = y1 - af[:, fixed] @ x[fixed]
        if (~fixed).any():
            x[~fixed] = np.linalg.pinv(af[:, ~fixed], rcond=1e-12) @ target
        if np.linalg.norm(af @ x - y1) > 1e-12 or np.abs(x).max() > VDT * (1 + 1e-12):
            continue
        if best is None or x @ x < best @ best:
            best = x
    assert best is not None
    return np.concatenate([[PIN], best])


def residual(hier: Hierarchy, dq: np.ndarray, k: int) -> float:
    lv = hier.levels[k]
    return float(np.linalg.norm(lv.A @ dq - lv.b))


def cases() -> list[Hierarchy]:
    rng = np.random.default_rng(0)
    out = []
    for t in range(40):
        theta, b1 = rng.uniform(0.0, 2.0 * np.pi), 0.02 * rng.standard_normal(2)
        out.append(stretched(theta, b1, as_box=t % 2 == 0))
    # planar3 at q = [5, 0, 0] toward (3, 3): the step of tests/test_robust_limits.py
    # (its answer is the vertex [-VDT, VDT, VDT]).
    out.append(stretched(5.0, np.array([-5.5667909240972e-4, 1.999225120860765e-2]), True))
    return out


@pytest.mark.parametrize("solver", CASCADE_SOLVERS)
def test_a_pinned_joint_is_met_and_the_levels_are_exact(solver: str) -> None:
    """Every solver: the pinned value and the hard rows to its tolerance, each level's
    residual within ``10 tol`` of the exact one; the tight ones the step itself too (the
    others are not held to the lexicographic optimum: PIQP stops 5e-6 rad inside a bound
    on one of these, as on the property test, tests/solve/test_cascade_property.py)."""
    tol = tolerance(solver)
    for hier in cases():
        ref = exact(hier)
        sol = diffik.solve_hierarchy(hier, solver, fallback=False)
        assert sol.dq[0] == pytest.approx(PIN, abs=tol)
        assert float((hier.G @ sol.dq - hier.h).max()) <= tol
        for k in range(2):
            want = residual(hier, ref, k)
            assert sol.level_residuals[k] == pytest.approx(want, abs=10 * tol * max(1.0, want))
        if solver in TIGHT_SOLVERS:
            assert np.abs(sol.dq - ref).max() <= tol * max(1.0, float(np.abs(ref).max()))


@pytest.mark.parametrize("width", [0.0, 0.9 * PIN_TOL, -0.9 * PIN_TOL])
def test_a_box_narrower_than_pin_tol_is_pinned_at_its_midpoint(width: float) -> None:
    hier = stretched(5.0, np.array([0.01, 0.02]), True, width=width)
    start = pinned_start(hier, *merged_hard_rows(hier))
    assert start is not None
    dq0, z_basis = start
    np.testing.assert_allclose(dq0, [PIN, 0.0, 0.0], rtol=0.0, atol=1e-18)
    np.testing.assert_array_equal(z_basis, np.eye(3)[:, 1:])
    wider = stretched(5.0, np.array([0.01, 0.02]), True, width=3 * PIN_TOL)
    assert pinned_start(wider, *merged_hard_rows(wider)) is None  # not pinned: a box


@pytest.mark.parametrize("solver", ["quadprog", "daqp", "osqp"])
def test_a_zero_width_pair_of_general_rows_is_an_equality(solver: str) -> None:
    if solver not in CASCADE_SOLVERS:
        pytest.skip(f"{solver} is not installed")
    rng = np.random.default_rng(3)
    a1 = rng.standard_normal((2, 4))
    b1 = 0.05 * rng.standard_normal(2)
    g = np.array([1.0, 1.0, 0.0, 0.0])  # dq_1 + dq_2 = c, as two opposite rows
    c = 0.004
    hier = Hierarchy.from_arrays(
        [(a1, b1), (np.eye(4), np.zeros(4))], np.vstack([g, -g]), np.array([c, -c])
    )
    # Exact: dq = x0 + N y, x0 the minimum-norm point of g dq = c, N its null space.
    x0 = g * c / (g @ g)
    null = np.linalg.svd(g[None, :])[2][1:].T
    y = np.linalg.pinv(a1 @ null) @ (b1 - a1 @ x0)  # a1 N has full column rank 2
    ref = x0 + null @ y
    start = pinned_start(hier, *merged_hard_rows(hier))
    assert start is not None  # the pair is found: dq0 = x0, Z spans N
    np.testing.assert_allclose(start[0], x0, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(g @ start[1], 0.0, atol=1e-15)
    tol = tolerance(solver)
    sol = diffik.solve_hierarchy(hier, solver, fallback=False)
    assert float(g @ sol.dq) == pytest.approx(c, abs=tol)
    assert np.abs(sol.dq - ref).max() <= tol * max(1.0, float(np.abs(ref).max()))
    assert sol.level_residuals[0] == pytest.approx(
        residual(hier, ref, 0), abs=10 * tol * max(1.0, residual(hier, ref, 0))
    )


def test_a_pin_that_breaks_another_hard_row_is_still_reported_infeasible() -> None:
    # Joint 1 pinned at PIN < 0, and a general row dq_1 >= 0: no step meets both.
    hier = stretched(5.0, np.array([0.01, 0.02]), True)
    g = np.vstack([hier.G, [-1.0, 0.0, 0.0]])
    h = np.concatenate([hier.h, [0.0]])
    hier = dataclasses.replace(
        hier,
        G=g,
        h=h,
        limit_names=("box", "floor"),
        limit_slices=(slice(0, 6), slice(6, 7)),
        general=np.array([6]),
    )
    assert pinned_start(hier, *merged_hard_rows(hier)) is None
    with pytest.raises(diffik.InfeasibleLimits):
        diffik.solve_hierarchy(hier, "quadprog" if "quadprog" in CASCADE_SOLVERS else "daqp")
