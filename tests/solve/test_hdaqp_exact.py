"""hdaqp's polish and its rescue of DAQP's flag 3, on steps captured from the robot benchmark.

- ``tests/data/g1_bench_flag3.npz``: Menagerie's unitree_g1 (nv 43), the humanoid stack of
  ``diffik bench --scenario robot-unitree_g1`` (feet + CoM / palms / posture, the limits
  as a box), run 2, the step where hdaqp stopped with DAQP exit flag 3 and, the robot
  then holding still, on the 54 steps after it (55 of 180 failed).
- ``tests/data/h1_bench_leak.npz``: unitree_h1 (nv 25), the same stack, run 0 step 118:
  DAQP's answer at its default ``rho_soft`` 1e-6 leaves level 1 at 2.2e-6 (2e-14
  reachable with the limits) to meet level 2 better: no bound active where three are at
  the optimum, and level 1 moves by 3.3e-8 because the lower levels exist.
- ``tests/data/h1_bias_set.npz``: unitree_h1, the same stack through the functional
  ``diffik.solve_ik`` (``diffik bench``'s ``solve_ik/hdaqp``, run 4 step 120): at the
  table's ``rho_soft`` 1e-8 DAQP holds 9 dofs at a bound and leaves the feet and CoM at
  7.9e-8; that working set is wrong, and its polish (which adds rows, never releases
  one) stops at 4.7e-8. quadprog's cascade meets them (2e-17).
- ``tests/data/h1_bias_flag3.npz``: the same, run 3 step 60: the table's ``rho_soft``
  leaves the feet and CoM at 9.7e-8 after the polish; DAQP stops at flag 3 at 1e-10 and
  1e-9, succeeds at 1e-11.
- ``tests/data/g1_over_limits.npz``: unitree_g1, the same stack, run 0: the reduced
  problem (the feet and CoM eliminated: the palms and the posture on the 28 directions
  left, the limits as 74 general rows) and the warm DAQP answer ``dq`` that is over a
  limit by 2.6e-10, inside DAQP's tolerance but outside the polish's.
- ``tests/data/floating_last_level.npz``: the floating-base model of
  ``tests/hqp/test_limits_models.py`` (hand / other tip / posture, velocity limits on a
  few dofs only), its third step: the posture is met (3e-16) only with the free base
  moving 142 in the step.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.optimize

import diffik
import diffik.solve.backends.hdaqp as hdaqp
import diffik.solve.backends.hdaqp_polish as hdaqp_polish
from diffik.hqp.problem import Hierarchy, Level
from diffik.hqp.results import level_residuals
from diffik.solve.backends.elimination import far_outside
from diffik.solve.backends.hdaqp_reduce import GUESS, reduced
from diffik.solve.registry import SOLVERS
from tests.helpers.daqp_cold import cold_flag
from tests.helpers.hqp_helpers import box_hierarchy, lexicographically_better
from tests.test_robust_limits import lexicographic_reference

DATA = Path(__file__).resolve().parent.parent / "data"


def _load(name: str) -> Hierarchy:
    z = np.load(DATA / name)
    nv = int(z["nv"])
    levels = [
        Level(z[f"A{k}"], z[f"b{k}"], z[f"C{k}"], z[f"d{k}"], ()) for k in range(int(z["nlevels"]))
    ]
    rows = slice(0, z["G"].shape[0])
    if "lb" not in z:  # a reduced problem: its limits are general rows only
        return Hierarchy(levels, z["G"], z["h"], ("limits",), (rows,), nv)
    box = (z["lb"], z["ub"])
    return Hierarchy(levels, z["G"], z["h"], ("limits",), (rows,), nv, box, z["general"])


def _leakage(hierarchy: Hierarchy, **options: Any) -> float:
    """Level 1's residual with every level minus with level 1 alone, both by hdaqp."""
    alone = dataclasses.replace(hierarchy, levels=hierarchy.levels[:1])
    full = diffik.solve_hierarchy(hierarchy, "hdaqp", **options).dq
    first = diffik.solve_hierarchy(alone, "hdaqp", **options).dq
    return level_residuals(hierarchy, full)[0] - level_residuals(alone, first)[0]


def test_g1_bench_step_stops_daqp_at_a_constrained_point() -> None:
    """The reproduction: cold, at the table's settings, DAQP returns flag 3 here."""
    h = _load("g1_bench_flag3.npz")
    assert cold_flag(h, **SOLVERS["hdaqp"].settings) == hdaqp.CONSTRAINED_POINT
    assert cold_flag(h, **{**SOLVERS["hdaqp"].settings, "rho_soft": 1e-6}) == 3
    assert cold_flag(h, **{**SOLVERS["hdaqp"].settings, "rho_soft": 1e-9}) == 3
    assert cold_flag(h, **{**SOLVERS["hdaqp"].settings, "rho_soft": hdaqp.RETRY_RHO_SOFT}) == 2


def _check_against_quadprog(h: Hierarchy, dq: np.ndarray) -> None:
    ref = diffik.solve_hierarchy(h, "quadprog")
    assert float((h.G @ dq - h.h).max()) <= 1e-9  # the limits hold
    res = level_residuals(h, dq)
    assert res[0] <= ref.level_residuals[0] + 1e-10  # feet and CoM as exact as quadprog
    assert res[1] <= ref.level_residuals[1] + 1e-8


def test_g1_bench_flag3_step_is_solved() -> None:
    """The flag 3 is retried with rho_soft 1e-7 (flag 2), then polished: an answer."""
    h = _load("g1_bench_flag3.npz")
    sol = diffik.solve_hierarchy(h, "hdaqp")
    assert sol.backend == "hdaqp" and sol.fallback is None
    _check_against_quadprog(h, sol.dq)


def test_the_g1_bench_step_fails_without_the_retry(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the rho_soft retries made no-ops, the polish of DAQP's point, proved optimal,
    answers (``hdaqp._rescue``); with that off too, the whole hierarchy's flag 3 is named,
    never a silent answer; the default solver then answers through its backup, and says
    so. A kept hierarchy's reduction never meets the flag here: the feet and CoM
    eliminated, DAQP solves the rest (diffik.solve.backends.hdaqp_reduce)."""
    h = _load("g1_bench_flag3.npz")
    monkeypatch.setattr(hdaqp, "RETRY_RHO_SOFTS", ())
    rescued = hdaqp.solve_hdaqp(h, reuse=False, reduce=False, **SOLVERS["hdaqp"].settings)
    _check_against_quadprog(h, rescued)
    monkeypatch.setattr(hdaqp, "_rescue", lambda *args: None)
    with pytest.raises(diffik.SolverFailure, match=r"DAQP exit flag 3 \(DAQP_EXIT_CONSTRAINED"):
        hdaqp.solve_hdaqp(h, reuse=False, reduce=False, **SOLVERS["hdaqp"].settings)
    sol = diffik.solve_hierarchy(h, reduce=False)
    assert sol.fallback == "solver:daqp" and sol.backend == "cascade"
    # A one-off hierarchy: the closed form's step and the posture alone miss the limits,
    # then the whole hierarchy (flag 3 again); a kept one (an IKSolver's) also tries the
    # feet and CoM eliminated, which DAQP solves.
    assert diffik.solve_hierarchy(h).fallback == "solver:daqp"
    h.workspace = {}
    sol = diffik.solve_hierarchy(h)
    assert sol.fallback is None and sol.backend == "hdaqp"
    _check_against_quadprog(h, sol.dq)


def test_flag_3_walks_the_rho_soft_ladder_until_a_solve_succeeds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A cold flag 3 is retried at each rho_soft of RETRY_RHO_SOFTS in order (the table's
    own skipped), stopping at the first success; the answer is that solve's, polished."""
    h = _load("g1_bench_flag3.npz")
    table = SOLVERS["hdaqp"].settings
    solve_cold = hdaqp._solve_cold
    tried: list[float] = []

    def only_the_last(lay: Any, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
        rho = float(settings["rho_soft"])
        tried.append(rho)
        if rho != hdaqp.RETRY_RHO_SOFTS[-1]:
            return np.zeros(lay.n), hdaqp.CONSTRAINED_POINT
        return solve_cold(lay, settings)

    monkeypatch.setattr(hdaqp, "_solve_cold", only_the_last)
    dq = hdaqp.solve_hdaqp(h, reuse=False, reduce=False, **table)
    assert tried[: 1 + len(hdaqp.RETRY_RHO_SOFTS)] == [table["rho_soft"], *hdaqp.RETRY_RHO_SOFTS]
    # Against quadprog's cascade: level 1 exact (strict); level 2 within the table's level
    # tolerance, 10 x hdaqp's 1e-7 (measured 4.1e-8: at rho_soft 1e-5 the polish does not
    # recover all of DAQP's bias); level 3 (a posture, ill-conditioned on this step, see
    # test_hdaqp_flags) within 1e-3.
    ours, theirs = level_residuals(h, dq), diffik.solve_hierarchy(h, "quadprog").level_residuals
    assert abs(ours[0] - theirs[0]) <= 1e-8
    assert abs(ours[1] - theirs[1]) <= 10 * SOLVERS["hdaqp"].tolerance
    assert ours[2] <= theirs[2] * (1 + 1e-3)


def test_h1_bench_step_leaks_at_daqps_default_rho_soft() -> None:
    """The reproduction: DAQP's own answer (no polish) at rho_soft 1e-6 leaves level 1 at
    2.2e-6 with every level (quadprog: 2e-14), 3.3e-8 above its level 1 alone (itself
    biased to 2.2e-6)."""
    h = _load("h1_bench_leak.npz")
    leak = _leakage(h, rho_soft=1e-6, exact=False)
    assert leak > 1e-8
    raw = diffik.solve_hierarchy(h, "hdaqp", rho_soft=1e-6, exact=False)
    ref = diffik.solve_hierarchy(h, "quadprog")
    assert raw.level_residuals[0] > 1e-6 > 1e-12 > ref.level_residuals[0]


@pytest.mark.parametrize("rho_soft", [1e-8, 1e-6])
def test_h1_bench_step_is_strict_and_exact(rho_soft: float) -> None:
    """Polished (rho_soft 1e-6 too, here): leakage <= 1e-8 and quadprog's answer."""
    h = _load("h1_bench_leak.npz")
    assert abs(_leakage(h, rho_soft=rho_soft)) <= 1e-8
    sol = diffik.solve_hierarchy(h, "hdaqp", rho_soft=rho_soft)
    ref = diffik.solve_hierarchy(h, "quadprog")
    tol = SOLVERS["hdaqp"].tolerance
    scale = max(1.0, float(np.abs(ref.dq).max()))
    assert float(np.abs(sol.dq - ref.dq).max()) <= tol * scale
    _check_against_quadprog(h, sol.dq)


def test_polish_refuses_a_start_outside_the_limits() -> None:
    """From a point far outside the box the polish returns None (keep what DAQP gave),
    never a step over the limits; from DAQP's biased answer it returns the exact one."""
    h = _load("h1_bench_leak.npz")
    assert hdaqp_polish.polish(h, np.full(h.nv, 10.0)) is None
    raw = diffik.solve_hierarchy(h, "hdaqp", rho_soft=1e-6, exact=False).dq
    out = hdaqp_polish.polish(h, raw)
    assert out is not None
    assert float((h.G @ out - h.h).max()) <= hdaqp_polish.POLISH_FEASIBLE_TOL
    assert level_residuals(h, out)[0] <= 1e-12 < level_residuals(h, raw)[0]


@pytest.mark.parametrize(
    ("name", "flag3_first"), [("h1_bias_set.npz", False), ("h1_bias_flag3.npz", True)]
)
def test_a_working_set_biased_by_rho_soft_is_solved_again(
    name: str, flag3_first: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A polish that holds DAQP's working set (no row let go: RELEASE_TOL infinite) leaves
    level 1 nearly met (4.7e-8 and 9.7e-8, inside BIAS_SUSPECT); the refinement then
    solves DAQP again at the smaller rho_soft of BIAS_RETRY_RHOS (on h1_bias_flag3.npz the
    first stops at flag 3), whose working set is right. The polish that lets rows go meets
    level 1 from the first answer. Either way: level 1 met to 1e-15, level 2 within 1e-10
    of quadprog's cascade (the independent reference), the posture within 1e-8 (the
    cascades of quadprog, daqp and proxqp spread by 1.3e-9 there: the last level is met
    to each QP solver's tolerance)."""
    h = _load(name)
    settings = SOLVERS["hdaqp"].settings
    raw = hdaqp.solve_hdaqp(h, reduce=False, exact=False, **settings)
    lay = hdaqp.fill(h)
    assert level_residuals(h, hdaqp._refine_once(h, lay, raw, dict(settings)))[0] < 1e-15
    ref = level_residuals(h, diffik.solve_hierarchy(h, "quadprog").dq)
    for releases in (True, False):
        if not releases:
            monkeypatch.setattr(hdaqp_polish, "RELEASE_TOL", math.inf)
            once = hdaqp._refine_once(h, lay, raw, dict(settings))
            assert 1e-8 < level_residuals(h, once)[0] <= hdaqp.BIAS_SUSPECT
            first_retry = cold_flag(h, **{**settings, "rho_soft": hdaqp.BIAS_RETRY_RHOS[0]})
            assert (first_retry == hdaqp.CONSTRAINED_POINT) is flag3_first
            assert hdaqp_polish.nearly_met(h, once, hdaqp.BIAS_SUSPECT)
        dq = hdaqp.solve_hdaqp(h, **settings)
        got = level_residuals(h, dq)
        assert got[0] < 1e-15 and ref[0] < 1e-15
        assert got[1] == pytest.approx(ref[1], abs=1e-10)
        assert got[2] == pytest.approx(ref[2], abs=1e-8)
        assert hdaqp_polish.hard_excess(h, dq) <= hdaqp_polish.POLISH_FEASIBLE_TOL
        assert _leakage(h) < 1e-15


def test_an_answer_over_the_limits_is_no_incumbent(monkeypatch: pytest.MonkeyPatch) -> None:
    """DAQP's warm answer here is over a limit by 2.6e-10 (within DAQP's own tolerance,
    outside POLISH_FEASIBLE_TOL) and buys 1e-10 of posture with it: compared with it by a
    tie of 1e-11, the polish's exact point (its first round, on DAQP's working set) lost,
    and the step cost one more DAQP solve and polish. As no incumbent, the first round is
    kept, and compared it now ties too (a gain within |A_k| times the better step's excess
    is no gain): within the
    limits, equal to what that second solve and polish give (1e-12, measured bit for bit),
    the palms equal to pyqpmad's cascade to 1e-12 (measured 3.6e-14), the posture to 1e-9
    (measured 2.8e-11). How much an excess buys here: quadprog's cascade, 1e-10 over a
    limit (its feasibility tolerance), has the posture 1e-6 lower."""
    h = _load("g1_over_limits.npz")
    dq = np.load(DATA / "g1_over_limits.npz")["dq"]
    worst = hdaqp_polish.hard_excess(h, dq)
    assert hdaqp_polish.POLISH_FEASIBLE_TOL < worst <= hdaqp.ACTIVE_TOL
    out = hdaqp_polish.polish(h, dq, incumbent=False)
    assert out is not None
    compared = hdaqp_polish.polish(h, dq)  # the excess's gain is a tie: the exact point is kept
    assert compared is not None and np.array_equal(compared, out)
    assert hdaqp_polish.hard_excess(h, out) <= hdaqp_polish.POLISH_FEASIBLE_TOL
    settings = dict(SOLVERS["hdaqp"].settings)
    again = hdaqp.solve_hdaqp(h, reduce=False, **settings)  # cold: the second solve's path
    assert float(np.abs(out - again).max()) <= 1e-12
    got = level_residuals(h, out)
    ref = diffik.solve_hierarchy(h, "pyqpmad").dq
    assert hdaqp_polish.hard_excess(h, ref) <= hdaqp_polish.POLISH_FEASIBLE_TOL
    assert got[0] == pytest.approx(level_residuals(h, ref)[0], abs=1e-12)
    assert got[1] == pytest.approx(level_residuals(h, ref)[1], abs=1e-9)
    over = diffik.solve_hierarchy(h, "quadprog").dq
    assert 1e-11 < hdaqp_polish.hard_excess(h, over) <= 2e-10
    assert level_residuals(h, over)[1] < got[1] - 5e-7

    def no_daqp(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the refinement called DAQP again")

    monkeypatch.setattr(hdaqp, "_solve_cold", no_daqp)
    refined = hdaqp._refine_once(h, hdaqp.fill(h), dq, settings)
    assert np.array_equal(refined, out)


def test_a_tie_is_round_off_not_a_trade() -> None:
    """Menagerie's kuka_iiwa_14 (tests/data/iiwa_tie.npz, a step of the robot benchmark):
    the pose, held back by the limits, has its optimum at 3.8e-3; DAQP's warm answer left
    it 8.3e-12 above that for 2.6e-11 less posture. A tie of 1e-11 (relative above 1)
    called level 1 equal and kept DAQP's answer; the tie at round-off (1e-12 of |A| |dq| +
    |b|: 1.6e-13 for level 1 here) keeps the polish's, which is quadprog's and pyqpmad's
    cascade: level 1 to 1e-15, level 2 to 1e-12."""
    h = _load("iiwa_tie.npz")
    dq = np.load(DATA / "iiwa_tie.npz")["dq"]
    refs = [diffik.solve_hierarchy(h, s).dq for s in ("quadprog", "pyqpmad")]
    best = [level_residuals(h, ref) for ref in refs]
    assert abs(best[0][0] - best[1][0]) <= 1e-15
    start = level_residuals(h, dq)
    assert start[0] - best[0][0] > 8e-12 and start[1] < best[0][1] - 2e-11  # the trade
    out = hdaqp_polish.polish(h, dq)
    assert out is not None
    got = level_residuals(h, out)
    assert got[0] == pytest.approx(best[0][0], abs=1e-15)
    assert got[1] == pytest.approx(best[0][1], abs=1e-12)
    refined = hdaqp._refine_once(h, hdaqp.fill(h), dq, dict(SOLVERS["hdaqp"].settings))
    assert np.array_equal(refined, out)


def test_a_soft_last_level_is_solved_exactly_on_the_optima_above(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The eliminated levels' optimum is far outside the box here (elimination.far_outside
    skips the guess), so the whole hierarchy goes to DAQP. Its last level is a soft level
    (the posture leaves the free base's columns empty: no objective), which DAQP trades
    against the minimum norm: 2.7e-4 at its answer, and still 1.5e-4 after a polish that
    holds its working set (picked with that bias). The polish lets go of the rows whose
    multipliers for the posture have the wrong sign and meets it; and where levels 1 and
    2 are met the posture is solved once more on their optima: either way equal to
    pyqpmad's and quadprog's cascades (1e-12; the posture measured at 3.3e-16 and,
    without the reduction, 4.1e-13: the plain QP's own tolerance), with and without the
    reduction."""
    h = _load("floating_last_level.npz")
    settings = dict(SOLVERS["hdaqp"].settings)
    x0, _ = hdaqp.leading_optimum(h.levels[:2])
    assert far_outside(h, x0)
    raw = hdaqp.solve_hdaqp(h, reduce=False, exact=False, **settings)
    daqp_only = level_residuals(h, raw)
    assert daqp_only[0] < 1e-12 and daqp_only[1] < 1e-12 and daqp_only[2] > 1e-4
    polished = hdaqp_polish.polish(h, raw)  # it lets go of the rows the posture does not need
    assert polished is not None and level_residuals(h, polished)[2] < 1e-12
    refs = [level_residuals(h, diffik.solve_hierarchy(h, n).dq) for n in ("pyqpmad", "quadprog")]
    for releases in (True, False):
        if not releases:  # holding DAQP's working set, the polish leaves the posture
            monkeypatch.setattr(hdaqp_polish, "RELEASE_TOL", math.inf)
            held = hdaqp_polish.polish(h, raw)
            assert held is not None and level_residuals(h, held)[2] > 1e-4
        for reduce in (True, False):
            got = level_residuals(h, hdaqp.solve_hdaqp(h, reduce=reduce, **settings))
            for ref in refs:
                assert got == pytest.approx(ref, abs=1e-12)
            assert got[2] < 1e-12


def test_the_last_level_is_exact_when_a_free_base_moves_far(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Random two-level problems shaped like a floating base: two "base" dofs (bounds
    1e4: free) that move level 1 little per unit, and four joints in a tight box; level 1
    (two rows on every dof) is met only with the base moving 300 to 4000; level 2 a
    posture on the joints (weight 0.1, targets outside the box, the base columns empty:
    a soft level). DAQP's answer misses level 1 by up to 7e-8 and picks its working set
    with that bias; a polish that holds that set meets level 1 but leaves the posture up
    to 1.3e-2 above its optimum on some seeds. Against the exhaustive lexicographic
    reference (every face of the box): level 1 to 1e-11 (measured 1.6e-12: the base's
    columns make it of condition about 500), the posture to 1e-9 (measured 1.3e-14), by
    hdaqp as a kept solver uses it (twice: the second solve starts from its guess) and
    one-off, with and without the reduction. (The QP cascades are no reference here:
    quadprog's, pyqpmad's and daqp's leave level 1 at 1e-3 to 0.6.)"""
    settings = dict(SOLVERS["hdaqp"].settings)
    polish_off = 0
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        nv = 6
        a1 = rng.standard_normal((2, nv))
        a1[:, :2] *= 0.002
        b1 = rng.uniform(0.5, 1.0, 2) * rng.choice([-1.0, 1.0], 2)
        a2 = np.zeros((nv - 2, nv))
        a2[:, 2:] = 0.1 * np.eye(nv - 2)
        b2 = 0.1 * rng.uniform(-0.5, 0.5, nv - 2)
        lb = np.concatenate([np.full(2, -1e4), np.full(nv - 2, -0.05)])
        ub = -lb
        r1, r2 = lexicographic_reference(a1, b1, a2, b2, lb, ub)
        one_off = box_hierarchy([(a1, b1), (a2, b2)], lb, ub)
        raw = hdaqp.solve_hdaqp(one_off, reduce=False, exact=False, **settings)
        with monkeypatch.context() as holding:  # the polish holding DAQP's working set
            holding.setattr(hdaqp_polish, "RELEASE_TOL", math.inf)
            polished = hdaqp_polish.polish(one_off, raw)
        if polished is not None and level_residuals(one_off, polished)[1] > r2 + 1e-4:
            polish_off += 1
        for kept in (False, True):
            for reduce in (True, False):
                h = box_hierarchy([(a1, b1), (a2, b2)], lb, ub, {} if kept else None)
                for _ in range(2 if kept else 1):
                    dq = hdaqp.solve_hdaqp(h, reduce=reduce, **settings)
                    got = level_residuals(h, dq)
                    assert got[0] == pytest.approx(r1, abs=1e-11)
                    assert got[1] == pytest.approx(r2, abs=1e-9)
                    assert hdaqp_polish.hard_excess(h, dq) <= hdaqp_polish.POLISH_FEASIBLE_TOL
    assert polish_off >= 2  # the polish holding DAQP's working set would fail this test


def test_an_objective_last_level_is_solved_again_on_the_optima_above() -> None:
    """Menagerie's unitree_h1 (tests/data/h1_objective_set.npz, a step of the robot
    benchmark): a kept hierarchy whose hands were held back at the last step eliminates
    the feet and CoM only, and DAQP solves the hands and the posture on their freedom, the
    posture as its objective. DAQP meets the hands (5e-15) and leaves the posture 7.6e-10
    above its optimum with two bounds free that it should hold: the step 5.9e-8 from
    quadprog's and pyqpmad's cascades, which agree to 1.4e-17. The posture is now solved
    again on the optima above whether or not it was DAQP's objective: 1.7e-15 from them
    (bound 1e-13, a hundred times that and far below the 5.9e-8), the posture equal to
    6.7e-16 (bound 1e-14)."""
    h = _load("h1_objective_set.npz")
    settings = dict(SOLVERS["hdaqp"].settings)
    refs = [diffik.solve_hierarchy(h, s).dq for s in ("quadprog", "pyqpmad")]
    assert np.abs(refs[0] - refs[1]).max() <= 1e-15
    best = level_residuals(h, refs[0])
    # The trap: DAQP's own answer of the reduced problem, the posture its objective.
    x0, basis = hdaqp.leading_optimum(h.levels[:1])
    assert x0 is not None and basis is not None
    red = reduced(h, 1, x0, basis)
    lay = hdaqp.fill(red)
    assert lay.f is not None  # the posture is DAQP's objective there
    z, flag = hdaqp._solve_cold(lay, settings)
    assert flag in hdaqp.SUCCESS
    raw = x0 + basis @ np.asarray(z[: red.nv])
    got_raw = level_residuals(h, raw)
    assert got_raw[1] < 1e-13 and got_raw[2] - best[2] > 5e-10
    # A kept hierarchy that eliminates one level takes that path; a one-off one does not.
    for workspace in ({GUESS: 1}, None):
        out = hdaqp.solve_hdaqp(dataclasses.replace(h, workspace=workspace), **settings)
        assert np.abs(out - refs[0]).max() <= 1e-13
        assert level_residuals(h, out)[2] == pytest.approx(best[2], abs=1e-14)


def test_the_polish_wins_a_gain_the_tie_hid() -> None:
    """Menagerie's aloha (tests/data/aloha_tie_trade.npz, a step of the robot benchmark):
    DAQP's answer left the second gripper 2.0e-14 above its optimum for 4.6e-10 less
    posture. A symmetric tie (1.6e-13 at that level) called the grippers equal and kept
    DAQP's answer, 3.0e-9 from quadprog's and pyqpmad's cascades (which agree to 4.4e-16).
    The polish's point is better there by more than round-off (CANDIDATE_GAIN: 1.6e-15
    here) and is kept: the cascades' step to 1e-13 (measured 1.3e-14), every level to
    1e-15 of theirs."""
    _polished_is_the_cascades("aloha_tie_trade.npz", excess=False)


def test_a_gain_bought_over_a_limit_loses_to_a_step_within_them() -> None:
    """Menagerie's aloha (tests/data/aloha_excess_trade.npz): DAQP's answer, 6.3e-12 over a
    velocity limit (within POLISH_FEASIBLE_TOL), was better than the polish's point by
    2.9e-13 at the second gripper and 6.5e-11 of posture, more than |A_k| times its excess
    at the posture: it was kept, 3.8e-10 from the cascades. A gain over a hard row (beyond
    EXCESS_ROUND) is none against a step within them: the polish's point, the cascades' to
    1e-13 (measured 4e-16)."""
    _polished_is_the_cascades("aloha_excess_trade.npz", excess=True)


def _polished_is_the_cascades(name: str, excess: bool) -> None:
    h = _load(name)
    dq = np.load(DATA / name)["dq"]
    refs = [diffik.solve_hierarchy(h, s).dq for s in ("quadprog", "pyqpmad")]
    assert np.abs(refs[0] - refs[1]).max() <= 1e-15
    assert np.abs(dq - refs[0]).max() > 3e-10  # DAQP's answer: the trade
    assert (hdaqp_polish.hard_excess(h, dq) > hdaqp_polish.EXCESS_ROUND) is excess
    best = level_residuals(h, refs[0])
    for out in (
        hdaqp_polish.polish(h, dq),
        hdaqp._refine_once(h, hdaqp.fill(h), dq, dict(SOLVERS["hdaqp"].settings)),
    ):
        assert out is not None
        assert np.abs(out - refs[0]).max() <= 1e-13
        assert hdaqp_polish.hard_excess(h, out) <= hdaqp_polish.EXCESS_ROUND
        assert np.allclose(level_residuals(h, out), best, rtol=0.0, atol=1e-15)


def _guess_problem(seed: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
    """A random humanoid-like hierarchy (nv 10 to 19): two underdetermined task levels and
    a posture without the first 0 to 3 ("free base") columns, under a tight box."""
    rng = np.random.default_rng(seed)
    nv, base = int(rng.integers(10, 20)), int(rng.integers(0, 4))
    m1, m2 = int(rng.integers(3, 7)), int(rng.integers(2, 6))
    levels = [
        (rng.standard_normal((m1, nv)), 0.05 * rng.standard_normal(m1)),
        (rng.standard_normal((m2, nv)), 0.3 * rng.standard_normal(m2)),
        (np.eye(nv)[base:], 0.2 * rng.standard_normal(nv - base)),
    ]
    width = rng.uniform(0.02, 0.1, nv)
    return levels, -width, width


def test_every_guess_of_a_kept_hierarchy_is_the_reference() -> None:
    """A kept hierarchy eliminates as many levels as its guess says (0 to 3 here: the whole
    hierarchy to DAQP, the reduced problems, the closed form's step): on 200 random
    humanoid-like hierarchies under a tight box, wherever quadprog's and pyqpmad's cascades
    agree (to 1e-12: 29 of them), every guess gives their step to 1e-10 (measured 2.8e-11)
    or a lexicographically better one within the box (the cascades' own inexactness, one
    problem). Before the last level was solved again as DAQP's objective and the exact
    candidate favoured in the comparison, 12 of the 116 solves were worse than the
    cascades by 1.3e-10 to 1e-9."""
    settings = dict(SOLVERS["hdaqp"].settings)
    compared = 0
    for seed in range(200):
        levels, lb, ub = _guess_problem(seed)
        h = box_hierarchy(levels, lb, ub)
        refs = [diffik.solve_hierarchy(h, s).dq for s in ("quadprog", "pyqpmad")]
        if np.abs(refs[0] - refs[1]).max() > 1e-12:
            continue
        compared += 1
        for guess in range(4):
            kept = box_hierarchy(levels, lb, ub, workspace={GUESS: guess})
            out = hdaqp.solve_hdaqp(kept, **settings)
            if np.abs(out - refs[0]).max() > 1e-10:
                assert lexicographically_better(h, out, refs[0], 1e-13, 1e-13), (seed, guess)
    assert compared >= 25


def test_the_polish_lets_go_of_a_row_the_feet_do_not_need(monkeypatch: pytest.MonkeyPatch) -> None:
    """Menagerie's unitree_h1 toward hand goals 0.8 m away (tests/data/h1_feet_release.npz,
    a kept IKSolver's step): the feet and CoM cannot be met (the box holds them), their
    optimum 2.87e-6 (BVLS, level 1 alone: an independent reference; hdaqp alone agrees).
    DAQP's answer leaves them at 5.4e-6 for the hands, whatever its rho_soft; holding its
    working set, the polish reaches 4.9e-6 (a leak of 2e-6), two held dofs with
    multipliers of the wrong sign for the feet (-0.21 and -0.24 of their gradient). The
    polish lets them go: the feet and CoM at their optimum to 1e-17 (measured 6.5e-19),
    within the box, and the whole solve with it. (quadprog's and pyqpmad's cascades are
    no reference here: both leave level 1 at 3.9e-6.)"""
    h = _load("h1_feet_release.npz")
    settings = dict(SOLVERS["hdaqp"].settings)
    a1, b1 = h.levels[0].A, h.levels[0].b
    assert h.box is not None
    best = scipy.optimize.lsq_linear(a1, b1, bounds=h.box, method="bvls", tol=1e-15)
    optimum = float(np.linalg.norm(a1 @ best.x - b1))
    assert 2e-6 < optimum < 4e-6
    raw = hdaqp.solve_hdaqp(h, reduce=False, exact=False, **settings)
    assert level_residuals(h, raw)[0] > optimum + 2e-6
    with monkeypatch.context() as holding:
        holding.setattr(hdaqp_polish, "RELEASE_TOL", math.inf)
        held = hdaqp_polish.polish(h, raw)
    assert held is not None and level_residuals(h, held)[0] > optimum + 1.5e-6
    out = hdaqp_polish.polish(h, raw)
    assert out is not None
    assert level_residuals(h, out)[0] == pytest.approx(optimum, abs=1e-17)
    assert hdaqp_polish.hard_excess(h, out) <= hdaqp_polish.EXCESS_ROUND
    spaces: tuple[dict[str, Any] | None, ...] = (None, {})
    for workspace in spaces:
        dq = hdaqp.solve_hdaqp(dataclasses.replace(h, workspace=workspace), **settings)
        assert level_residuals(h, dq)[0] == pytest.approx(optimum, abs=1e-17)
