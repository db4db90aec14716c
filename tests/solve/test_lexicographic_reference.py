"""The exact lexicographic reference of the property test and of the real-robot test
(tests/helpers/lexicographic.py) is exact: it agrees with bounded least squares on level 1,
with an interior-point solve of the equality-locked level 2, is no worse than any
feasible step on two hard Menagerie steps (where its active-set method and its release of
a bound held at a multiplier of round-off are needed), and its KKT test rejects a point
that is not optimal."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import qpsolvers
import scipy.optimize

import diffik
from tests.helpers import lexicographic
from tests.helpers.hqp_helpers import box_hierarchy
from tests.helpers.lexicographic import _proved, lexicographic_box
from tests.solve.test_cascade_property import _problem

#: Seed 169 of the property test: level 1 (5 rows, one repeated) is held back at a
#: vanishing gradient with five joints at a bound, so its image is fixed only by its
#: own optimality; every solver's level 2 differed from the lexicographic optimum there.
DEGENERATE = 169


@pytest.mark.parametrize("seed", [3, 43, DEGENERATE, 452])
def test_level_1_is_bounded_least_squares(seed: int) -> None:
    levels, vel = _problem(seed)
    a1, b1 = levels[0]
    best = scipy.optimize.lsq_linear(a1, b1, bounds=(-vel, vel), method="bvls", tol=1e-15)
    ref = lexicographic_box(levels, -vel, vel)
    assert ref[0] is not None
    assert abs(ref[0] - float(np.linalg.norm(a1 @ best.x - b1))) <= 1e-15


def test_level_2_is_the_equality_locked_optimum_of_an_interior_point_solver() -> None:
    """Clarabel at 1e-13 on ``min |A2 dq - b2|`` over ``A1 dq = A1 dq1*`` and the box (the
    equality form, not the reference's null-space solve): the same level 2 to 1e-12, while
    the weighted reference (level 1 locked by a weight of 1e6) is 6.1e-11 off."""
    levels, vel = _problem(DEGENERATE)
    nv = vel.size
    (a1, b1), (a2, b2) = levels
    x1 = scipy.optimize.lsq_linear(a1, b1, bounds=(-vel, vel), method="bvls", tol=1e-15).x
    g, h = np.vstack([np.eye(nv), -np.eye(nv)]), np.concatenate([vel, vel])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # qpsolvers' conversion of dense matrices
        x2 = qpsolvers.solve_qp(
            a2.T @ a2,
            -a2.T @ b2,
            g,
            h,
            a1,
            a1 @ x1,
            solver="clarabel",
            tol_gap_abs=1e-13,
            tol_gap_rel=1e-13,
            tol_feas=1e-13,
            tol_ktratio=1e-13,
        )
    assert x2 is not None
    ref = lexicographic_box(levels, -vel, vel)
    assert ref[1] is not None
    assert abs(ref[1] - float(np.linalg.norm(a2 @ x2 - b2))) <= 1e-12
    weighted = scipy.optimize.lsq_linear(
        np.vstack([1e6 * a1, a2]),
        np.concatenate([1e6 * (a1 @ x1), b2]),
        bounds=(-vel, vel),
        method="bvls",
        tol=1e-15,
    ).x
    assert abs(ref[1] - float(np.linalg.norm(a2 @ weighted - b2))) > 1e-11


def test_the_kkt_test_rejects_a_point_off_the_optimum() -> None:
    """Level 1 of a box problem (seed 0: seven of eight joints held, multipliers 2.7e-2 and
    up): the optimum passes, the optimum moved along its free joint by 1e-6 does not, nor
    does a joint held at the wrong bound."""
    levels, vel = _problem(0)
    a1, b1 = levels[0]
    lb, ub = -vel, vel
    best = scipy.optimize.lsq_linear(a1, b1, bounds=(lb, ub), method="bvls", tol=1e-15).x
    at_lb, at_ub = best <= lb + 1e-12, best >= ub - 1e-12
    lock = np.zeros((0, vel.size))
    assert _proved(a1, b1, lock, lb, ub, best, at_lb, at_ub)
    free = np.flatnonzero(~(at_lb | at_ub))
    assert free.size and at_lb.sum() + at_ub.sum() > 0  # a case with both kinds of joints
    moved = best.copy()
    moved[free[0]] += 1e-6
    assert not _proved(a1, b1, lock, lb, ub, moved, at_lb, at_ub)
    held = int(np.flatnonzero(at_lb | at_ub)[0])
    flipped = best.copy()
    flipped[held] = ub[held] if at_lb[held] else lb[held]
    swap_lb, swap_ub = at_lb.copy(), at_ub.copy()
    swap_lb[held], swap_ub[held] = at_ub[held], at_lb[held]
    assert not _proved(a1, b1, lock, lb, ub, flipped, swap_lb, swap_ub)


def test_every_level_of_seeds_0_to_99_is_proved() -> None:
    """Seeds 0 to 99 of the property test: every level proved (no None)."""
    for seed in range(100):
        levels, vel = _problem(seed)
        assert None not in lexicographic_box(levels, -vel, vel), seed


#: Two fuzzed Menagerie steps (``benchmarks/fuzz_stacks.py``, issue 11's nineteenth
#: session): unitree_g1 seed 1 step 4, where the weighted BVLS's active set proves nothing
#: at level 2; unitree_h1 seed 2 step 68, where the feet and CoM (held back by 3e-9) are
#: proved at a hip bound whose multiplier is -7e-16 and are lower with that hip free.
HARD = np.load(Path(__file__).resolve().parent.parent / "data" / "lexicographic_hard_steps.npz")


def _hard(tag: str) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
    levels = [
        (HARD[f"{tag}_A{i}"], HARD[f"{tag}_b{i}"]) for i in range(int(HARD[f"{tag}_nlevels"]))
    ]
    return levels, HARD[f"{tag}_lb"], HARD[f"{tag}_ub"]


def _feasible_values(tag: str, level: int) -> list[float]:
    """Level ``level``'s residual at each tight cascade's step (feasible: clipped to the
    box, within 1e-9 of it), an upper bound on its optimum when the levels above agree."""
    levels, lb, ub = _hard(tag)
    h = box_hierarchy(levels, lb, ub)
    a, b = levels[level]
    out = []
    for solver in ("pyqpmad", "daqp"):
        dq = np.clip(diffik.solve_hierarchy(h, solver, fallback=False).dq, lb, ub)
        out.append(float(np.linalg.norm(a @ dq - b)))
    return out


def test_the_active_set_method_proves_what_the_weighted_guess_does_not(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    levels, lb, ub = _hard("g1")
    ref = lexicographic_box(levels, lb, ub)
    assert None not in ref
    for k in (0, 1):  # level 3 below: the daqp cascade trades 5e-14 of level 2 for it
        value = ref[k]
        assert value is not None and value <= min(_feasible_values("g1", k)) + 1e-12
    monkeypatch.setattr(lexicographic, "_active_set", lambda *args, **kwargs: None)
    assert lexicographic_box(levels, lb, ub)[1:] == [None, None]


def test_a_bound_held_at_a_multiplier_of_round_off_is_let_go(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    levels, lb, ub = _hard("h1")
    best = min(_feasible_values("h1", 0))  # 3.14e-9 (the daqp cascade's step)
    ref = lexicographic_box(levels, lb, ub)
    assert ref[0] is not None and ref[0] <= best + 1e-15
    monkeypatch.setattr(lexicographic, "_improved", lambda a, b, lock, lb, ub, x: x)
    held = lexicographic_box(levels, lb, ub)[0]
    assert held is not None and held > best + 1e-9  # 4.16e-9: proved, within the KKT test
