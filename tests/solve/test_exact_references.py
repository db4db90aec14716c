"""hdaqp against exact references independent of every diffik backend, on real-robot
steps a fuzz of the stacks captured (random goals, goal costs, gains, posture costs).

**unitree_h1** (``tests/data/h1_cascade_bias.npz``): level 1 against bounded least
squares, where the reference cascades are biased.

The steps: Menagerie's unitree_h1, the humanoid stack (feet + CoM / wrists / posture, the
limits as a box) in a loop whose goals, goal costs, gains and posture costs were changed
at random (seed 1 of a fuzz run, 150 steps): the 8 steps where quadprog's cascade left
level 1 more than 1e-9 above its optimum. The box is active at all of them; level 1 (the
feet and CoM held) is met exactly within it at 6 (its optimum 4e-18 to 3e-17) and
blocked by 2.2e-7 and 8.9e-7 at the other 2.

- The reference: scipy's bounded-variable least squares (``lsq_linear``, ``bvls``, an
  exact active-set method independent of every diffik backend) gives level 1's optimal
  residual in the box.
- hdaqp meets it to 2e-17 on all 8 (tolerance 1e-15: ``|b_1|`` is about 5e-5 here).
- The cascades with one QP per level and no re-solve (``refine=0``: their regularization
  1e-9, ``mu |N^T z|^2`` on the directions the level leaves free, to keep each QP
  definite) do not: quadprog's and pyqpmad's leave level 1 4.4e-7 to 1.5e-6 above the
  optimum, met or not, and the lower levels then use that slack (the step differs from
  hdaqp's by up to 0.06 rad). With the box active the regularized directions are not
  mere ties: the bias is of the order of ``sqrt(mu) |N^T z|``. A smaller regularization
  alone (1e-13) left quadprog 1.5e-9 above and made pyqpmad fail. Until issue 11's
  eighteenth session this was a strict expected failure. Now the two references' table
  entries set ``refine=2`` (``cascade._refined``): a level QP that holds a row and leaves
  free directions is solved again at 1e-12 and 1e-15 of the scale, each time centred at
  its last answer, which takes the bias out (quadprog 5.4e-13; pyqpmad 5.1e-13 but on one
  step, 7.1e-9, where the second re-solve's exact level 1 makes its level-2 QP fail on a
  degenerate vertex and the cascade keeps one). They stay independent of hdaqp's code:
  the same solver, the same QP, only its regularization moved.
- The daqp cascade (its regularization 1e-7) left level 1 0.85e-6 to 4.1e-6 above the
  optimum, above its tolerance (1e-6); since the seventeenth session of issue 11 an
  answer of it that leaves a level above the last nearly met is polished
  (``cascade._debiased``, hdaqp's polish): 1.8e-17.

**kuka_iiwa_14** (``tests/data/iiwa_fuzz_active.npz``): the arm stack (pose / posture,
the limits as a box), 12 steps of a fuzz run (seed 1, 200 steps, the goal moved and its
gain changed at random) where the answer holds 2 to 6 joints at a bound and level 1 is
blocked (its optimum 0.02 to 0.18). On 7 dofs both levels have an exact reference:
:func:`tests.test_robust_limits.lexicographic_reference` enumerates every face of the box
(3^7 of them). hdaqp meets level 1 to 1.4e-17 and level 2 to 4.1e-15 (tolerances 1e-15
and 1e-13). The cascades, for the record (not asserted): quadprog's level 2 up to
2.9e-10 *below* the optimum (it exceeds the box by up to 1e-10 on a face that pays
for it), pyqpmad's up to 1.5e-11 above, the daqp cascade's up to 1.5e-9 above.

**Level 2 of the humanoids** (``tests/data/humanoid_fuzz_level2.npz``): steps where
a kept ``IKSolver`` (warm) and a cold hdaqp solve of the same hierarchy disagreed, with
level 1 met exactly at both (its optimum 4e-19 and 9e-18), so level 2 is the equality
constrained QP ``min |A_2 x - b_2|`` on ``A_1 x = b_1`` in the box: quadprog itself on it
(``1e-10 I`` added to be definite: the reference moves by 1e-14 and 1e-8 between 1e-9
and 1e-11) is the reference.

- unitree_g1 (a fuzz run, seed 2, step 117): cold hdaqp's level 2 was 1.1e-7 above it,
  one wrist dof held at the wrong bound, 0.06 rad away: its multiplier was wrong by 2e-5
  of the level's gradient, below :data:`~diffik.solve.backends.hdaqp_polish.RELEASE_TOL` (then
  1e-4, now 1e-6; round-off leaves about 1e-8). Now met to 3e-17.
- unitree_h1 (seed 3, step 23): cold hdaqp's level 2 was 1.5 % above it (0.03664 against
  0.03610), dofs 16 and 23 held where the optimum lets them go: the polish had let them go
  once for level 1, they blocked again, and a row was never let go twice. Now a row is
  let go at most once per level (until the sixteenth session, which lets a row go again
  once its level has gained since, below): level 2 meets the reference to its spread
  (about 1e-8).
- unitree_h1 (seed 4, step 76): cold hdaqp's level 2 was 51 % above it (7.17e-4 against
  4.73e-4): with both hip yaws held, a combination of the feet and CoM rows is zero on
  every free dof (reciprocal condition 1.6e-18), so the multipliers are not unique and no
  row was let go. Now the multipliers are taken along their free direction where the
  smallest is largest (``hdaqp_polish._maximin``) and a row is let go only if that one is still
  of the wrong sign: level 2 meets the reference to 1.2e-10 (the reference's spread is
  about 1e-8).
- unitree_g1 (seed 6, step 54): cold hdaqp's level 2 was 3.8e-8 above it (2.84367e-4
  against 2.84329e-4), two wrist dofs held at the upper end of their 0.06 rad box where
  the optimum holds them at the lower: their multipliers were -3.7e-7 of the gradient,
  real (the multipliers' error there is about 1e-14 of it) but above ``RELEASE_TOL``
  (then 1e-6). Now a row is let go when its multiplier is wrong by more than 1e-11 of
  the gradient and ten times the multipliers' estimated error: level 2 meets the
  reference to 1.5e-16 (the reference moves by 2e-16 between 1e-9 and 1e-11).
- unitree_h1 (seed 2, step 56): cold hdaqp left level 1 at 8.7e-11 (met to
  ``MET_TOL``, 1e-10) for a level 2 5e-7 better than its optimum: DAQP's answer had a
  hip yaw 1.2e-10 inside its bound, within ``ACTIVE_TOL`` (1e-9), so the polish held it
  at the bound, where level 1 cannot be met, and its test of the multipliers took level
  1 as met. Now a level above ``BIAS_FLOOR`` (1e-12) is tested too (and, no row let go
  for it, counts as met for the levels below): the hip yaw is let go, level 1 is met to
  5e-18 and level 2 meets the reference to 6e-11 (its spread, about 1e-10 at that size).
- unitree_h1 (seed 3, step 62): the same leak, smaller: level 1 at 2.7e-13, which the
  first fix (a level met below 1e-12) still took as met. Now a level is met within its
  round-off (1e-14 of ``|A_1| |x| + |b_1|``): level 1 is met to 1.5e-17, level 2 is
  quadprog's and pyqpmad's cascades' to 2e-14 and the reference's to 8e-11 (the
  reference trades level 1 here: 8e-14 at 1e-10, 7e-13 at 1e-12, its level 2 moving by
  1e-9).
- unitree_h1 (seed 2, step 141): cold hdaqp's level 2 was 1.2e-6 above it (0.0211410
  against 0.0211397): the feet and CoM are of condition 1e7 on the free dofs, so the
  multipliers' error estimate is large (7.6e-4 of the gradient), and a wrist held with a
  multiplier of -6.4e-3 was within ten times it. Now a row is let go below minus the
  estimate (kept for the levels below only above ten times it): level 2 meets quadprog's
  and pyqpmad's cascades to 2e-14 and the reference to 3e-10 (the reference, through
  that ill-conditioned level 1, is the looser one here).
- unitree_h1 (seed 24, step 28, a fuzz with ``solver="hdaqp"``): cold hdaqp's level 2
  was 1.8 % above the cascades' (0.034780 against 0.034173): the feet and CoM on the
  free dofs are of reciprocal condition 1e-10, the multipliers' error estimate 2.7e3 of
  the gradient, and a knee's multiplier of -4.5 (a hip's +4.5) was not trusted. Now a
  row below -1e-3 of the gradient is let go whatever the estimate (a wrong one costs a
  round; such multipliers prove nothing): level 2 meets quadprog's and pyqpmad's
  cascades to 2e-12 (below theirs) and is 1.3e-7 below the equality-constrained
  reference, which that conditioning defeats here (the test is one-sided against it).

- unitree_h1 (seed 61, step 48, sixteenth session): cold hdaqp's level 2 was 0.15 %
  above it (0.021433 against 0.021402): the polish let go of seven wrist and elbow dofs
  for the wrists, one at a time, and one of them (dof 16) blocked again; a row was let
  go at most once per level, so its multiplier of -0.014 of the gradient was left. Now
  a row may go again once its level has gained by more than round-off since: level 2
  meets the reference to 7.7e-13 and the cascades to 7e-18.
- unitree_h1 (seed 60, step 27): cold hdaqp's level 2 was 3.3e-8 above the cascades'
  (0.0494666524 against 0.0494666508): a wrist's multiplier of -7.5e-5 of the gradient
  was within its estimated error, 4.4e-4 (the feet and CoM of reciprocal condition 2e-8
  on the free dofs), and was not let go. Now a row of the wrong sign within its error is
  let go all the same (a round if it is noise), never counted against the proof: level 2
  meets both cascades to 1.6e-14. The equality-constrained reference is 6.2e-10 below
  them there (it trades level 1 through its weakest direction): the test is one-sided
  against it.

**Level 2 below a blocked level 1 on unitree_h1** (``tests/data/h1_fuzz_blocked.npz``):
two fuzzed steps (seed 8 step 94, seed 10 step 49) whose feet and CoM are held back by
the box (1.1e-7 and 8.9e-7 above zero, BVLS's optimum to 1e-17). Level 2's reference is
quadprog on the freedom level 1's optima leave, ``x = x_1 + N w`` (``x_1`` BVLS's point,
``N`` the null space of ``A_1``, full row rank here) within the box (1e-14 looser: at
BVLS's vertex quadprog calls the tight box inconsistent); it moves by 3e-14 between
regularizations 1e-9 and 1e-13.

- Seed 8: cold hdaqp's level 2 was 4.3 % above it (0.04939 against 0.04734): a knee held
  at its bound on a multiplier for the feet and CoM of 3e-8 of their gradient, which
  is itself 4e-12 (the residual along their weakest direction), so that multiplier is
  round-off (the gradient's error is about ``eps |A| (|A| |x| + |b|)``, 1e-4 of it);
  taken as positive, the knee was kept held for the wrists. Now the multipliers' error
  counts the gradient's own, and a level not met keeps only the rows it needs.
- Seed 10: the kept ``IKSolver``'s level 2 was 19 % above it (0.03207 against 0.02695);
  the cold solve met it. Both meet it now.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import quadprog
import scipy.optimize

import diffik
import diffik.solve.backends.cascade as cascade
from diffik.hqp.problem import Hierarchy, Level
from tests.test_robust_limits import lexicographic_reference

DATA = Path(__file__).resolve().parent.parent / "data" / "h1_cascade_bias.npz"
IIWA = DATA.parent / "iiwa_fuzz_active.npz"
#: hdaqp's level-1 residual against BVLS's (absolute; measured at most 1.8e-17).
EXACT = 1e-15


def _steps(path: Path = DATA) -> list[Hierarchy]:
    z = np.load(path)
    out = []
    for n in range(int(z["count"])):
        lb, ub = z[f"s{n}_lb"], z[f"s{n}_ub"]
        nv = lb.size
        empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
        levels = [
            Level(z[f"s{n}_A{k}"], z[f"s{n}_b{k}"], empty_c, empty_d)
            for k in range(int(z["nlevels"]))
        ]
        eye = np.eye(nv)
        g, h = np.vstack([eye, -eye]), np.concatenate([ub, -lb])
        rows = (slice(0, 2 * nv),)
        out.append(Hierarchy(levels, g, h, ("box",), rows, nv, (lb, ub), np.zeros(0, int)))
    return out


STEPS = _steps()


def _level1_optimum(hierarchy: Hierarchy) -> float:
    assert hierarchy.box is not None
    lv = hierarchy.levels[0]
    ref = scipy.optimize.lsq_linear(
        lv.A, lv.b, bounds=hierarchy.box, method="bvls", tol=1e-15, max_iter=10000
    )
    assert ref.status in (1, 2, 3), ref.message
    return float(np.linalg.norm(lv.A @ ref.x - lv.b))


def _level1(hierarchy: Hierarchy, solver: str) -> float:
    dq = diffik.solve_hierarchy(hierarchy, solver, fallback=False).dq
    lv = hierarchy.levels[0]
    return float(np.linalg.norm(lv.A @ dq - lv.b))


def test_the_captured_steps_meet_level_1_or_nearly() -> None:
    assert len(STEPS) == 8
    optima = sorted(_level1_optimum(h) for h in STEPS)
    assert optima[5] < 1e-16 and 1e-7 < optima[6] < optima[7] < 1e-6, optima
    for hierarchy in STEPS:
        assert hierarchy.box is not None
        assert np.all(hierarchy.box[0] <= hierarchy.box[1])


@pytest.mark.parametrize("index", range(len(STEPS)))
def test_hdaqp_meets_level_1_as_bounded_least_squares_does(index: int) -> None:
    hierarchy = STEPS[index]
    optimum = _level1_optimum(hierarchy)
    assert abs(_level1(hierarchy, "hdaqp") - optimum) <= EXACT


@pytest.mark.parametrize("index", range(len(STEPS)))
def test_the_daqp_cascade_meets_level_1_as_bounded_least_squares_does(index: int) -> None:
    """Its regularization (1e-7) left level 1 0.85e-6 to 4.1e-6 above the optimum here,
    met or not; the cascade's answer is now polished where a level above the last is
    nearly met (``cascade._debiased``): 1.8e-17 at most."""
    hierarchy = STEPS[index]
    assert abs(_level1(hierarchy, "daqp") - _level1_optimum(hierarchy)) <= EXACT


def test_the_daqp_cascade_polishes_only_a_level_nearly_met(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The polish runs where the cascade leaves level 1 nearly met (the unitree_h1 steps)
    and not where it is held back for real (the iiwa's, 0.02 to 0.18): there the answer is
    the cascade's own, to the bit."""
    calls: list[float] = []
    real = cascade.polish

    def counted(hierarchy: Hierarchy, dq: np.ndarray, *args: Any, **kw: Any) -> Any:
        calls.append(float(np.linalg.norm(hierarchy.levels[0].A @ dq - hierarchy.levels[0].b)))
        return real(hierarchy, dq, *args, **kw)

    monkeypatch.setattr(cascade, "polish", counted)
    for hierarchy in STEPS:
        diffik.solve_hierarchy(hierarchy, "daqp", fallback=False)
    assert len(calls) == len(STEPS) and max(calls) < cascade.NEARLY_MET
    calls.clear()
    default = cascade.NEARLY_MET
    monkeypatch.setattr(cascade, "NEARLY_MET", 0.0)  # polish nothing: the cascade's own
    plain = [diffik.solve_hierarchy(h, "daqp", fallback=False).dq for h in IIWA_STEPS]
    monkeypatch.setattr(cascade, "NEARLY_MET", default)
    for hierarchy, own in zip(IIWA_STEPS, plain, strict=True):
        assert np.array_equal(diffik.solve_hierarchy(hierarchy, "daqp", fallback=False).dq, own)
    assert not calls


def _level1_with(hierarchy: Hierarchy, solver: str, **options: Any) -> float:
    dq = diffik.solve_hierarchy(hierarchy, solver, fallback=False, **options).dq
    lv = hierarchy.levels[0]
    return float(np.linalg.norm(lv.A @ dq - lv.b))


#: The reference cascades against bounded least squares on level 1, with their table's
#: ``refine`` (2): quadprog measured 5.4e-13 at most; pyqpmad 5.1e-13 on 7 steps and
#: 7.1e-9 on the one where two re-solves make its level-2 QP fail and one is kept.
REFINED = {"quadprog": 1e-12, "pyqpmad": 1e-8}


@pytest.mark.parametrize("solver", sorted(REFINED))
def test_the_reference_cascades_meet_level_1_as_bounded_least_squares_does(solver: str) -> None:
    """Their regularization (1e-9) left level 1 4.4e-7 to 1.5e-6 above its optimum here
    (a strict expected failure until issue 11's eighteenth session); each level QP that
    holds a row and leaves free directions is now solved twice more, at 1e-12 and
    1e-15, centred at its last answer (``cascade._refined``)."""
    worst = max(abs(_level1(h, solver) - _level1_optimum(h)) for h in STEPS)
    assert worst <= REFINED[solver], f"{solver}: level 1 off its optimum by {worst:.2e}"


@pytest.mark.parametrize("solver", sorted(REFINED))
def test_without_refine_the_reference_cascades_are_biased_here(solver: str) -> None:
    """The bias the re-solves take out (so the test above can fail): 4.4e-7 to 1.5e-6."""
    gaps = [_level1_with(h, solver, refine=0) - _level1_optimum(h) for h in STEPS]
    assert min(gaps) > 1e-7 and max(gaps) < 1e-5, gaps


def test_a_refined_cascade_that_fails_is_solved_with_one_re_solve_fewer(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """pyqpmad on the second step: with two re-solves its level 1 is exact, and its level-2
    QP then fails (a degenerate vertex, "no solution found"); the cascade is solved again
    with one, and its level 1 is within 7.1e-9 of the optimum (1.4e-6 with none)."""
    hierarchy = STEPS[1]
    asked: list[int] = []
    real = cascade._solve

    def counted(h: Hierarchy, solver: str, terms: Any, *args: Any) -> Any:
        asked.append(terms.refine)
        return real(h, solver, terms, *args)

    monkeypatch.setattr(cascade, "_solve", counted)
    gap = _level1(hierarchy, "pyqpmad") - _level1_optimum(hierarchy)
    assert asked == [2, 1] and 1e-10 < gap <= 1e-8, (asked, gap)
    two = cascade._Terms(0.0, cascade.REGULARIZATION, 0.0, 2)
    with pytest.raises(diffik.SolverFailure, match=r"pyqpmad.*no solution found"):
        real(hierarchy, "pyqpmad", two, True, {})


def test_a_failure_with_no_re_solve_kept_is_not_solved_again(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Only a failure below a kept re-solve is retried: a QP that fails first is raised at
    once, the cascade asked once (not with 2, 1 and 0 re-solves)."""
    asked: list[int] = []
    real = cascade._solve

    def counted(h: Hierarchy, solver: str, terms: Any, *args: Any) -> Any:
        asked.append(terms.refine)
        return real(h, solver, terms, *args)

    def failing(solver: str, level: int | None, *args: Any) -> Any:
        raise diffik.SolverFailure(solver, level, "no solution found (scripted)")

    monkeypatch.setattr(cascade, "_solve", counted)
    monkeypatch.setattr(cascade, "solve_qp", failing)
    with pytest.raises(diffik.SolverFailure, match=r"scripted") as caught:
        diffik.solve_hierarchy(STEPS[0], "quadprog", fallback=False)
    assert asked == [2] and type(caught.value) is diffik.SolverFailure


@pytest.mark.parametrize("refine", [-1, 4, 1.0, True, "2"])
def test_refine_is_an_integer_from_0_to_3(refine: Any) -> None:
    with pytest.raises(diffik.InvalidInput, match=r"refine must be an integer from 0 to 3"):
        diffik.solve_hierarchy(STEPS[0], "quadprog", fallback=False, refine=refine)


IIWA_STEPS = _steps(IIWA)
#: hdaqp against the face enumeration: level 1 (measured 1.4e-17) and level 2 (4.1e-15).
IIWA_LEVEL1, IIWA_LEVEL2 = 1e-15, 1e-13


@pytest.mark.parametrize("index", range(len(IIWA_STEPS)))
def test_hdaqp_meets_both_levels_as_the_face_enumeration_does(index: int) -> None:
    hierarchy = IIWA_STEPS[index]
    assert hierarchy.box is not None
    lb, ub = hierarchy.box
    (a1, b1), (a2, b2) = ((lv.A, lv.b) for lv in hierarchy.levels)
    r1, r2 = lexicographic_reference(a1, b1, a2, b2, lb, ub)
    dq = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    held = int(np.count_nonzero((dq >= ub - 1e-12) | (dq <= lb + 1e-12)))
    assert 2 <= held <= 6 and r1 > 1e-2  # bounds held, level 1 blocked: not the closed form
    assert np.all(dq <= ub) and np.all(dq >= lb)
    assert abs(np.linalg.norm(a1 @ dq - b1) - r1) <= IIWA_LEVEL1
    assert abs(np.linalg.norm(a2 @ dq - b2) - r2) <= IIWA_LEVEL2


LEVEL2 = DATA.parent / "humanoid_fuzz_level2.npz"


def _level2_case(n: int) -> tuple[Hierarchy, float]:
    """Case ``n`` of ``LEVEL2`` and its level-2 optimum (level 1 met exactly there)."""
    z = np.load(LEVEL2)
    lb, ub = z[f"s{n}_lb"], z[f"s{n}_ub"]
    nv = lb.size
    a = [z[f"s{n}_A{k}"] for k in range(int(z[f"s{n}_nlevels"]))]
    b = [z[f"s{n}_b{k}"] for k in range(len(a))]
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    levels = [Level(ak, bk, empty_c, empty_d) for ak, bk in zip(a, b, strict=True)]
    eye = np.eye(nv)
    g, h = np.vstack([eye, -eye]), np.concatenate([ub, -lb])
    hierarchy = Hierarchy(
        levels, g, h, ("box",), (slice(0, 2 * nv),), nv, (lb, ub), np.zeros(0, int)
    )
    assert _level1_optimum(hierarchy) < 1e-16  # met: level 1's optima are A_1 x = b_1
    bounded = np.concatenate([np.ones(a[0].shape[0], bool), lb > -1e20, ub < 1e20])
    rows = np.vstack([a[0], eye, -eye])[bounded]
    rhs = np.concatenate([b[0], lb, -ub])[bounded]
    x = quadprog.solve_qp(
        a[1].T @ a[1] + 1e-10 * eye, a[1].T @ b[1], rows.T, rhs, meq=a[0].shape[0]
    )[0]
    return hierarchy, float(np.linalg.norm(a[1] @ x - b[1]))


def _level2_gap(n: int) -> float:
    hierarchy, optimum = _level2_case(n)
    dq = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    lv = hierarchy.levels[1]
    assert float(np.linalg.norm(hierarchy.levels[0].A @ dq - hierarchy.levels[0].b)) < 1e-15
    return float(np.linalg.norm(lv.A @ dq - lv.b)) - optimum


def test_hdaqp_releases_a_wrist_held_at_the_wrong_bound_on_unitree_g1() -> None:
    assert abs(_level2_gap(0)) <= 1e-9 * max(1.0, _level2_case(0)[1])


def test_hdaqp_lets_go_again_for_level_2_a_bound_let_go_for_level_1_on_unitree_h1() -> None:
    assert abs(_level2_gap(1)) <= 1e-7  # the reference's own spread (module notes)


def test_hdaqp_meets_level_2_where_the_multipliers_are_not_unique_on_unitree_h1() -> None:
    assert abs(_level2_gap(2)) <= 1e-7


def test_hdaqp_lets_go_a_row_of_a_small_wrong_multiplier_on_unitree_g1() -> None:
    _, optimum = _level2_case(3)
    assert 2e-4 < optimum < 4e-4
    assert abs(_level2_gap(3)) <= 1e-9 * optimum  # measured 1.5e-16 (module notes)


def test_hdaqp_lets_go_a_row_far_below_zero_whatever_the_multipliers_error() -> None:
    hierarchy, _ = _level2_case(7)
    assert _level2_gap(7) <= 1e-9  # measured -1.3e-7: the reference is the worse (notes)
    dq = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    lv = hierarchy.levels[1]
    ours = float(np.linalg.norm(lv.A @ dq - lv.b))
    for solver in ("quadprog", "pyqpmad"):
        ref = diffik.solve_hierarchy(hierarchy, solver, fallback=False).dq
        assert abs(ours - float(np.linalg.norm(lv.A @ ref - lv.b))) <= 1e-9, solver


def test_hdaqp_lets_go_a_row_whose_multiplier_is_within_ten_times_its_error() -> None:
    _, optimum = _level2_case(6)
    assert 0.02 < optimum < 0.03
    assert abs(_level2_gap(6)) <= 1e-9  # measured 3.1e-10 (module notes)


@pytest.mark.parametrize("case", [4, 5])
def test_hdaqp_meets_level_1_where_a_bound_held_within_the_active_tolerance_blocks_it(
    case: int,
) -> None:
    _, optimum = _level2_case(case)
    assert 1e-3 < optimum < 0.04
    # measured 5.7e-11 and 8.4e-11; _level2_gap asserts level 1 below 1e-15
    assert abs(_level2_gap(case)) <= 1e-9


def _level2_against_the_cascades(n: int) -> float:
    """The largest gap of hdaqp's level-2 residual to quadprog's and pyqpmad's cascades."""
    hierarchy, _ = _level2_case(n)
    lv = hierarchy.levels[1]
    dq = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    ours = float(np.linalg.norm(lv.A @ dq - lv.b))
    gaps = []
    for solver in ("quadprog", "pyqpmad"):
        ref = diffik.solve_hierarchy(hierarchy, solver, fallback=False).dq
        gaps.append(abs(ours - float(np.linalg.norm(lv.A @ ref - lv.b))))
    return max(gaps)


def test_hdaqp_lets_a_row_go_again_for_a_level_that_has_gained_since() -> None:
    _, optimum = _level2_case(8)
    assert 0.02 < optimum < 0.03
    assert abs(_level2_gap(8)) <= 1e-9  # measured 7.7e-13 (module notes); 3.1e-5 before
    assert _level2_against_the_cascades(8) <= 1e-12  # measured 7e-18


def test_hdaqp_lets_go_a_row_of_the_wrong_sign_within_its_estimated_error() -> None:
    _, optimum = _level2_case(9)
    assert 0.04 < optimum < 0.06
    # One-sided against the equality-constrained reference, which trades the feet and CoM
    # through their weak direction here (6.2e-10 below hdaqp and both cascades; notes).
    assert _level2_gap(9) <= 1e-9
    assert _level2_against_the_cascades(9) <= 1e-12  # measured 1.6e-14; 1.6e-9 before


BLOCKED = DATA.parent / "h1_fuzz_blocked.npz"
BLOCKED_STEPS = _steps(BLOCKED)


def _level2_below_blocked(hierarchy: Hierarchy) -> float:
    """Level 2's optimum on level 1's optima (module notes)."""
    assert hierarchy.box is not None
    lb, ub = hierarchy.box
    (a1, b1), (a2, b2) = ((lv.A, lv.b) for lv in hierarchy.levels[:2])
    ref = scipy.optimize.lsq_linear(a1, b1, bounds=(lb, ub), method="bvls", tol=1e-15)
    x1 = ref.x
    _, s, vt = np.linalg.svd(a1)
    assert s[-1] > 1e-6 * s[0]  # full row rank: A_1 x = A_1 x_1 is the optima's image
    null = vt[a1.shape[0] :].T
    m = a2 @ null
    g = np.vstack([null, -null])
    h = np.concatenate([lb - x1, x1 - ub]) - 1e-14
    w = quadprog.solve_qp(m.T @ m + 1e-11 * np.eye(m.shape[1]), m.T @ (b2 - a2 @ x1), g.T, h)[0]
    return float(np.linalg.norm(a2 @ (x1 + null @ w) - b2))


@pytest.mark.parametrize("index", range(len(BLOCKED_STEPS)))
def test_hdaqp_meets_level_2_below_a_level_1_the_box_holds_back(index: int) -> None:
    hierarchy = BLOCKED_STEPS[index]
    optimum1 = _level1_optimum(hierarchy)
    assert 1e-7 < optimum1 < 1e-6  # held back
    assert abs(_level1(hierarchy, "hdaqp") - optimum1) <= EXACT
    dq = diffik.solve_hierarchy(hierarchy, "hdaqp", fallback=False).dq
    lv = hierarchy.levels[1]
    optimum2 = _level2_below_blocked(hierarchy)
    # measured 3e-14 and 1.7e-10 (seed 10: the reference's box 1e-14 looser buys that)
    assert abs(float(np.linalg.norm(lv.A @ dq - lv.b)) - optimum2) <= 1e-9
