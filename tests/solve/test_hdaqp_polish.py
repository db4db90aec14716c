"""hdaqp's polish (diffik.solve.backends.hdaqp_polish.polish) against its contract, written out.

:func:`_reference` below is the docstring of ``polish`` done the plain way, on an
independent linear algebra: the working set read off the start point (box bounds, general
rows and each level's inequality rows within ``ACTIVE_TOL``, the violated ones too), the
held dofs as a first level of unit rows instead of eliminated columns, the recursion by the
SVD projector (:func:`diffik.hqp.projector.task_priority`), the primal active-set steps
(the first row that blocks joins), then the lexicographic comparison with DAQP's point.
The polish must give the same answer to 1e-12, and None exactly where the reference does;
on the random hierarchies it may instead let a held row go that a level not met gains by
(the reference never does), and then its step must be lexicographically better than the
reference's and no worse than pyqpmad's cascade's.

Start points: DAQP's own answers (``exact=False``, the table's settings, and DAQP's
``rho_soft`` 1e-6, whose bias the polish removes) on random hierarchies with a box,
general rows and inequality rows in the levels, and on the captured Menagerie steps of
``tests/data``; hand-made ones for several rounds and for the None of a worse answer.
"""

from __future__ import annotations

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
from diffik.hqp.projector import task_priority
from diffik.solve.registry import SOLVERS
from tests.helpers.hqp_helpers import box_hierarchy, boxed, lexicographically_better
from tests.solve.test_exact_references import _steps
from tests.solve.test_hdaqp_exact import _load

TABLE = SOLVERS["hdaqp"].settings
#: Agreement of the polish with the reference [rad], times max(1, |dq|).
SAME = 1e-12


def _active(values: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Rows ``values >= bound`` within ACTIVE_TOL (relative above 1): active or violated."""
    return values >= bound - hdaqp.ACTIVE_TOL * np.maximum(1.0, np.abs(bound))


def _value(lv: Level, x: np.ndarray) -> float:
    """The level's residual norm ``sqrt(|A x - b|^2 + |max(C x - d, 0)|^2)``."""
    r, s = lv.A @ x - lv.b, np.maximum(lv.C @ x - lv.d, 0.0)
    return math.sqrt(float(r @ r) + float(s @ s))


def _reference(h: Hierarchy, dq: np.ndarray) -> np.ndarray | None:
    """The polish's contract: the exact lexicographic optimum of the working set at ``dq``
    (rows added as they block, never released), if feasible and no worse, else None."""
    nv = h.nv
    if h.box is not None:
        lb, ub = h.box
        general = np.zeros(0, dtype=int) if h.general is None else h.general
        at_lb = np.abs(dq - lb) <= hdaqp.ACTIVE_TOL * np.maximum(1.0, np.abs(lb))
        at_ub = np.abs(dq - ub) <= hdaqp.ACTIVE_TOL * np.maximum(1.0, np.abs(ub))
    else:
        lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
        general = np.arange(h.G.shape[0])
        at_lb, at_ub = np.zeros(nv, dtype=bool), np.zeros(nv, dtype=bool)
    g, hg = h.G[general], h.h[general]
    on_g = _active(g @ dq, hg)
    levels = []
    for lv in h.levels:
        on = _active(lv.C @ dq, lv.d)
        levels.append((np.vstack([lv.A, lv.C[on]]), np.concatenate([lv.b, lv.d[on]])))

    def infeasible(x: np.ndarray) -> bool:
        over = np.concatenate([g @ x - hg, lb - x, x - ub])
        return bool(over.size) and float(over.max()) > hdaqp_polish.POLISH_FEASIBLE_TOL

    p = dq
    for _ in range(hdaqp_polish.POLISH_ROUNDS):
        held = at_lb | at_ub
        unit = np.eye(nv)[held]
        x, _ = task_priority(
            [(unit, np.where(at_lb, lb, ub)[held]), (g[on_g], hg[on_g]), *levels], nv=nv
        )
        if not infeasible(x):
            p = x
            break
        d = x - p
        # The first row that blocks the step p -> x: general rows, then lower, then upper
        # bounds, each in index order (a later one must block strictly earlier).
        candidates = [
            *(
                ((hg[i] - g[i] @ p) / (g[i] @ d), "g", i)
                for i in range(len(hg))
                if not on_g[i] and g[i] @ d > 0
            ),
            *(((lb[i] - p[i]) / d[i], "lb", i) for i in range(nv) if not held[i] and d[i] < 0),
            *(((ub[i] - p[i]) / d[i], "ub", i) for i in range(nv) if not held[i] and d[i] > 0),
        ]
        step, kind, j = 1.0, "", 0
        for ratio, side, i in candidates:
            if ratio < step:
                step, kind, j = max(ratio, 0.0), side, i
        if not kind:
            return None
        p = p + step * d
        {"g": on_g, "lb": at_lb, "ub": at_ub}[kind][j] = True
    else:
        if infeasible(p):
            return None
    # The lexicographic comparison: the polished point better than round-off, or DAQP's
    # worse than the tie, decides; a gain bought over a hard row (beyond round-off) is none
    # against a step within them, nor, both over, within |A_k| times the excess.
    size = max(float(np.linalg.norm(p)), float(np.linalg.norm(dq)))

    def over(x: np.ndarray) -> float:
        return max(0.0, float((h.G @ x - h.h).max())) if h.G.shape[0] else 0.0

    for lv in h.levels:
        new, before = _value(lv, p), _value(lv, dq)
        eps, norm_a = hdaqp_polish.tie(lv, size)
        if -eps * hdaqp_polish.CANDIDATE_GAIN / hdaqp_polish.POLISH_TIE <= new - before <= eps:
            continue
        better, worse = (dq, p) if new > before else (p, dq)
        if over(better) > hdaqp_polish.EXCESS_ROUND and (
            over(worse) <= hdaqp_polish.EXCESS_ROUND
            or abs(new - before) <= eps + norm_a * over(better)
        ):
            continue
        return None if new > before else p
    return p


def _check(h: Hierarchy, dq: np.ndarray, released: list[int] | None = None) -> np.ndarray | None:
    """The polish and the reference agree: both None, or the same step to SAME. With
    ``released`` (a list, counting them): or the polish let a held row go (the reference
    never does) and its step is lexicographically better than the reference's (or DAQP's
    where the reference gives None), or nearer pyqpmad's cascade (a step its multipliers
    proved optimal is kept without comparing: on one of these DAQP's answer was 5e-15
    better at level 1, a tie, and 5.7e-9 better at level 2, 4.5e-9 from the cascades,
    where the polish's is 1.4e-10 from pyqpmad's and 5.9e-10 from quadprog's), and no
    worse than pyqpmad's cascade's."""
    ours, ref = hdaqp_polish.polish(h, dq), _reference(h, dq)
    scale = max(1.0, float(np.abs(dq).max()))
    if released is not None and ours is not None:
        base = dq if ref is None else ref
        if ref is None or float(np.abs(ours - ref).max()) > SAME * scale:
            cascade = diffik.solve_hierarchy(h, "pyqpmad", fallback=False).dq
            nearer = float(np.abs(ours - cascade).max()) < float(np.abs(base - cascade).max())
            better = lexicographically_better(
                h, ours, base, LEVEL_TIE, hdaqp_polish.POLISH_FEASIBLE_TOL
            )
            assert better or nearer
            assert not lexicographically_better(h, cascade, ours, CASCADE_TIE, CASCADE_EXCESS)
            released.append(1)
            return ours
    assert (ours is None) == (ref is None), (ours, ref)
    if ours is not None and ref is not None:
        assert float(np.abs(ours - ref).max()) <= SAME * max(1.0, float(np.abs(ref).max()))
    return ours


#: Residual norms closer than this are equal when the polish is compared with the
#: reference; with pyqpmad's cascade, closer than its tolerance on these (its level 1 is
#: met to 1e-9 where the polish meets it exactly), and its excess over the hard rows
#: (measured 6e-16) allowed to that.
LEVEL_TIE, CASCADE_TIE, CASCADE_EXCESS = 1e-12, 1e-8, 1e-9


def _random(seed: int, box: bool, general: int, ineq: int) -> Hierarchy:
    """A random 3-level hierarchy (nv 7 to 12): an underdetermined first level, level 2
    with ``ineq`` inequality rows, a full-rank last level; a tight box (``box``) and
    ``general`` general rows, all feasible at 0."""
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(7, 13))
    m1, m2 = int(rng.integers(2, 5)), int(rng.integers(1, 4))
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    levels = [
        Level(rng.standard_normal((m1, nv)), rng.standard_normal(m1), empty_c, empty_d),
        Level(
            rng.standard_normal((m2, nv)),
            rng.standard_normal(m2),
            rng.standard_normal((ineq, nv)),
            rng.uniform(-0.5, 0.2, ineq),
        ),
        Level(np.eye(nv), 0.1 * rng.standard_normal(nv), empty_c, empty_d),
    ]
    gen_g = rng.standard_normal((general, nv))
    gen_h = rng.uniform(0.05, 0.5, general)
    if not box:
        return Hierarchy(levels, gen_g, gen_h, ("general",), (slice(0, general),), nv)
    lb, ub = -rng.uniform(0.02, 0.3, nv), rng.uniform(0.02, 0.3, nv)
    eye = np.eye(nv)
    big_g = np.vstack([eye, -eye, gen_g])
    big_h = np.concatenate([ub, -lb, gen_h])
    rows = (slice(0, 2 * nv), slice(2 * nv, 2 * nv + general))
    return Hierarchy(
        levels,
        big_g,
        big_h,
        ("box", "general"),
        rows,
        nv,
        (lb, ub),
        np.arange(2 * nv, 2 * nv + general),
    )


def _daqp(h: Hierarchy, **settings: Any) -> np.ndarray:
    """DAQP's answer as is (no polish, no reduction)."""
    return hdaqp.solve_hdaqp(h, reuse=False, reduce=False, exact=False, **{**TABLE, **settings})


CASES = [(box, general, ineq) for box in (True, False) for general in (0, 3) for ineq in (0, 2)]


@pytest.mark.parametrize(("box", "general", "ineq"), CASES)
def test_polish_is_its_contract_on_random_hierarchies(box: bool, general: int, ineq: int) -> None:
    """From DAQP's answers (the table's rho_soft and DAQP's 1e-6) on 12 random hierarchies
    per shape: the same step or the same None as the reference, or a better one after a
    release (:func:`_check`); and the polish is used (a
    step returned) on most of them, with hard rows active and level 2's inequality rows
    active or violated (so held as equalities)."""
    if not box and not general:
        general = 1  # no hard row at all: nothing can be active
    returned, active, held_ineq = 0, 0, 0
    released: list[int] = []
    for seed in range(12):
        h = _random(100 * seed + 10 * general + ineq + box, box, general, ineq)
        for rho in (TABLE["rho_soft"], 1e-6):
            dq = _daqp(h, rho_soft=rho)
            out = _check(h, dq, released)
            returned += out is not None
            active += bool(np.any(_active(h.G @ dq, h.h)))
            held_ineq += bool(np.any(_active(h.levels[1].C @ dq, h.levels[1].d)))
    assert returned >= 18  # of 24
    assert active >= 6
    assert held_ineq >= (12 if ineq else 0)  # level 2's inequality rows held (16 to 22)
    assert len(released) <= 4  # measured: 2 (a box, level 2's inequality rows), else 0


@pytest.mark.parametrize("name", ["h1_bench_leak.npz", "g1_bench_flag3.npz"])
def test_polish_is_its_contract_on_captured_steps(name: str) -> None:
    """Menagerie's unitree_h1 and unitree_g1 steps of tests/data (a box and its general
    rows): from DAQP's answers at rho_soft 1e-6 and 1e-7 the polish is the reference."""
    h = _load(name)
    for rho in (1e-6, 1e-7):
        dq = _daqp(h, rho_soft=rho)
        assert _check(h, dq) is not None


def test_polish_takes_several_rounds_when_bounds_block(monkeypatch: pytest.MonkeyPatch) -> None:
    """From 0 toward (2, 3) in the box [-1, 1]^2 (no row active at the start): round 1 is
    blocked by the upper bound of dof 2 (ratio 1/3), round 2 by dof 1's; round 3 is the
    optimum (1, 1), held on both bounds, better than the start for level 1."""
    rounds: list[str] = []
    for name in ("_solve_held", "_optimum"):  # the box's round, the general rows' round
        real = getattr(hdaqp_polish, name)

        def counted(*args: Any, real: Any = real, name: str = name) -> Any:
            rounds.append(name)
            return real(*args)

        monkeypatch.setattr(hdaqp_polish, name, counted)
    nv = 2
    level = Level(np.eye(nv), np.array([2.0, 3.0]), np.zeros((0, nv)), np.zeros(0))
    h = boxed([level], -np.ones(nv), np.ones(nv))
    out = _check(h, np.zeros(nv))
    assert out is not None and rounds.count("_solve_held") == 3
    np.testing.assert_allclose(out, [1.0, 1.0], atol=1e-15)
    # The same problem without the box (the limits as general rows): the same rounds.
    g = Hierarchy([level], h.G, h.h, ("rows",), (slice(0, 4),), nv)
    rounds.clear()
    out_g = _check(g, np.zeros(nv))
    assert out_g is not None and rounds == ["_optimum"] * 3
    np.testing.assert_allclose(out_g, [1.0, 1.0], atol=1e-15)


def test_polish_returns_none_when_its_working_set_is_worse() -> None:
    """Level 1's inequality x_1 <= 1 is within ACTIVE_TOL of active at the start (x_1 = 1 -
    5e-10), so the polish holds it as x_1 = 1; level 2 asks exactly the start, which the
    held row then misses by 5e-10, beyond the tie: worse, None (keep the start); the same
    with a box. From a start over the box the polished step is feasible and better."""
    nv = 2
    start = np.array([1.0 - 5e-10, 0.25])
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    levels = [
        Level(np.zeros((0, nv)), np.zeros(0), np.array([[1.0, 0.0]]), np.array([1.0])),
        Level(np.eye(nv), start.copy(), empty_c, empty_d),
    ]
    h = Hierarchy(levels, np.zeros((0, nv)), np.zeros(0), (), (), nv)
    assert _check(h, start) is None
    box_h = boxed(levels, -np.ones(nv), np.ones(nv))
    assert _check(box_h, start) is None
    out = _check(box_h, np.array([3.0, 0.0]))
    assert out is not None
    np.testing.assert_allclose(out, [1.0, 0.25], atol=1e-15)


def test_the_row_let_go_is_the_wrong_signed_one() -> None:
    """min |x - b|^2 in the box |x| <= 0.1, b = (1, -1, 0.05): the optimum holds dof 0 at
    its upper bound and dof 1 at its lower one, dof 2 free at 0.05. Held wrongly at its
    lower bound, dof 2's multiplier is r_2 = -0.15 (the level gains by leaving it): it is
    the row let go, once; a pinned dof (lb = ub) or one let go before is never."""
    b = np.array([1.0, -1.0, 0.05])
    lb, ub = np.full(3, -0.1), np.full(3, 0.1)
    h = box_hierarchy([(np.eye(3), b)], lb, ub)
    p = np.array([0.1, -0.1, -0.1])
    held = np.ones(3, dtype=bool)
    at_lb, at_ub = np.array([False, True, True]), np.array([True, False, False])
    assert hdaqp_polish._release(h, p, (held, at_lb, at_ub), None, {})[0] == (0, "b", 2)
    here = float(np.linalg.norm(p - b))  # the level's residual norm at p
    assert hdaqp_polish._release(h, p, (held, at_lb, at_ub), None, {(0, "b", 2): here})[0] is None
    # Let go before at a larger residual (the level has gained since): let go again.
    again = {(0, "b", 2): here + 1e-9}
    assert hdaqp_polish._release(h, p, (held, at_lb, at_ub), None, again)[0] == (0, "b", 2)
    # Let go for another level before: still let go for this one.
    other = {(1, "b", 2): here}
    assert hdaqp_polish._release(h, p, (held, at_lb, at_ub), None, other)[0] == (0, "b", 2)
    pinned = np.array([False, True, True]), np.array([True, False, True])  # dof 2: lb = ub
    assert hdaqp_polish._release(h, p, (held, *pinned), None, {})[0] is None
    good = np.array([0.1, -0.1, 0.05])  # the optimum: every multiplier of the right sign
    held2 = np.array([True, True, False])
    assert (
        hdaqp_polish._release(h, good, (held2, at_lb & held2, at_ub & held2), None, {})[0] is None
    )
    # The polish from the wrongly held point reaches the optimum (dof 2 let go).
    out = hdaqp_polish.polish(h, p)
    assert out is not None and np.allclose(out, good, atol=1e-15)


def test_a_row_is_let_go_where_the_multipliers_are_not_unique() -> None:
    """Level 1 ``x_0 = x_1`` acts on held dofs only (dofs 0 and 1 at their upper bound 1),
    so its multiplier ``mu`` is not determined by the free dof 2: the box multipliers of
    level 2 (``min |x - (0, 0, 0.5)|^2``, gradient (1, 1, 0)) are ``-(1 + mu)`` and
    ``-(1 - mu)``, both -1 at best: no choice of ``mu`` makes both nonnegative, so a row
    is let go (the first), then the other (its multiplier then determined: -2), and the
    polish reaches the optimum (0, 0, 0.5). Before the SVD path (issue 11, fifteenth
    session) no row was let go where the QR did not prove the rank."""
    lb, ub = -np.ones(3), np.ones(3)
    c = np.array([0.0, 0.0, 0.5])
    h = box_hierarchy([(np.array([[1.0, -1.0, 0.0]]), np.zeros(1)), (np.eye(3), c)], lb, ub)
    p = np.array([1.0, 1.0, 0.5])
    held = np.array([True, True, False])
    box = (held, np.zeros(3, dtype=bool), held.copy())
    assert hdaqp_polish._release(h, p, box, None, {})[0] == (1, "b", 0)
    here = float(np.linalg.norm(p - c))
    assert hdaqp_polish._release(h, p, box, None, {(1, "b", 0): here})[0] == (1, "b", 1)
    # Toward c = (0, 3, 0.5) (gradient (1, -2, 0)) they are -(1 + mu) and 2 + mu, both
    # nonnegative for mu in [-2, -1]: no row is let go.
    right = box_hierarchy(
        [(np.array([[1.0, -1.0, 0.0]]), np.zeros(1)), (np.eye(3), np.array([0.0, 3.0, 0.5]))],
        lb,
        ub,
    )
    assert hdaqp_polish._release(right, p, box, None, {})[0] is None
    out = hdaqp_polish.polish(h, p)
    assert out is not None and np.allclose(out, c, atol=1e-15)


@pytest.mark.parametrize("seed", range(40))
def test_maximin_is_the_linear_program_s_optimum(seed: int) -> None:
    """:func:`hdaqp_polish._maximin` against scipy's HiGHS: ``max t`` with ``a + b w >= t``
    (``w`` and ``t`` free), on random entries, some flat (``b = 0``), some seeds with
    slopes of one sign only (then the sloped entries are unbounded: +inf, and the optimum
    is the smallest flat entry)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 10))
    a, b = rng.normal(size=n), rng.normal(size=n)
    b[rng.random(n) < 0.3] = 0.0
    if seed % 4 == 0:
        b = np.abs(b)
    lam = hdaqp_polish._maximin(a, b, 1e-8 * float(np.abs(b).max()))
    sloped = b != 0.0
    if not ((b > 0).any() and (b < 0).any()):
        assert np.all(np.isinf(lam[sloped])) and np.array_equal(lam[~sloped], a[~sloped])
        flat = a[~sloped]
        if flat.size:
            assert float(lam.min()) == float(flat.min())
        return
    lp = scipy.optimize.linprog(
        [0.0, -1.0],
        A_ub=np.column_stack([-b, np.ones(n)]),
        b_ub=a,
        bounds=[(None, None), (None, None)],
        method="highs",
    )
    assert lp.status == 0
    assert abs(float(lam.min()) - float(-lp.fun)) <= 1e-12 * max(1.0, abs(lp.fun))
    # One w gives every entry: a + b w with w = (lam - a) / b on the sloped entries.
    w = (lam[sloped] - a[sloped]) / b[sloped]
    np.testing.assert_allclose(w, w[0], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(("below", "let_go"), [(1e-9, True), (1e-13, False)])
def test_a_small_wrong_multiplier_is_let_go_above_round_off(below: float, let_go: bool) -> None:
    """min |x - b|^2 in |x| <= 0.1, b = (1, -1, 0.1 - below): dof 2 held at its upper
    bound has the multiplier ``-below`` (the gradient's largest entry 0.9). Let go at
    1.1e-9 of the gradient (a unitree_g1 step kept two such rows at -3.7e-7, the palms
    3.8e-8 above their optimum: tests/solve/test_exact_references.py), kept at 1.1e-13,
    below :data:`hdaqp_polish.RELEASE_TOL` (1e-11: no level above, so the multipliers are the
    gradient itself, their error round-off)."""
    b = np.array([1.0, -1.0, 0.1 - below])
    h = box_hierarchy([(np.eye(3), b)], np.full(3, -0.1), np.full(3, 0.1))
    p = np.array([0.1, -0.1, 0.1])
    held = np.ones(3, dtype=bool)
    box = (held, np.array([False, True, False]), np.array([True, False, True]))
    assert hdaqp_polish._release(h, p, box, None, {})[0] == ((0, "b", 2) if let_go else None)


def test_a_slope_of_round_off_does_not_move_a_multiplier() -> None:
    """``tests/data/h1_flat_slope.npz``: the wrists' test of the multipliers at a kept
    solver's polished point on a fuzzed unitree_h1 step (``benchmarks/fuzz_stacks.py
    unitree_h1 --seed 65``, step 73). One free direction of the feet and CoM multipliers
    moves the held dofs 8 and 20 by -4.9e-16 and -3.7e-8 (a CoM row's weight on an arm
    dof): dof 8's is round-off, so its multiplier, -1.7e-3 of the gradient, is its own
    (of the wrong sign, its error 1e-11: let go), and dof 20's can be made as large as
    wished. Before, slopes within 1e-8 of the largest counted as sloped, dof 8 rose to
    +inf with dof 20, no row was let go, and the wrists stayed 7e-6 above their optimum
    (``fuzz_stacks`` then: warm 0.0257272 against cold 0.0257271)."""
    z = np.load(Path(__file__).resolve().parent.parent / "data" / "h1_flat_slope.npz")
    box = (z["held"], z["at_lb"], z["at_ub"])
    signed = hdaqp_polish._signed(z["grad"], float(z["err"]), [z["above"]], None, box)
    assert signed is not None
    _, lam_b, limit, top = signed
    assert -1e-2 * top < float(lam_b[8]) < -1e6 * limit
    assert float(lam_b[20]) == np.inf
    # The flat threshold is absolute: a slope of 1e-16 is flat beside one of 1e-8.
    a, b = np.array([-1.0, -2.0]), np.array([-1e-16, -1e-8])
    assert hdaqp_polish._maximin(a, b, 1e-12).tolist() == [-1.0, np.inf]
    assert hdaqp_polish._maximin(a, b, 1e-20).tolist() == [np.inf, np.inf]


def test_of_held_rows_of_one_direction_only_the_tightest_is_held() -> None:
    """``tests/data/h1_twin_rows_held.npz``: a kept solver's reduced problem on a fuzzed
    unitree_h1 step (``benchmarks/fuzz_stacks.py unitree_h1 --seed 501 --rate 3``, step
    116: the wrists and the posture on the 10 directions the feet and CoM leave, their
    bounds as general rows) and DAQP's answer for it. Two held bound rows are of one
    direction with other offsets: as equalities together they cannot both be met, the
    working set's closed form was 3e-10 over one, no row blocked the step toward it, and
    the polish kept DAQP's answer, the wrists 1.1e-12 above their optimum. Now only the
    tightest of such rows is held: the wrists meet quadprog's and pyqpmad's cascades (to
    1e-14 of their residual; measured 3e-18), within the rows."""
    z = np.load(Path(__file__).resolve().parent.parent / "data" / "h1_twin_rows_held.npz")
    nv = int(z["nv"])
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    levels = [Level(z[f"A{k}"], z[f"b{k}"], empty_c, empty_d) for k in range(int(z["nlevels"]))]
    h = Hierarchy(levels, z["G"], z["h"], ("reduced",), (slice(0, z["G"].shape[0]),), nv)
    wrists = h.levels[0]
    refs = [
        float(np.linalg.norm(wrists.A @ diffik.solve_hierarchy(h, s).dq - wrists.b))
        for s in ("quadprog", "pyqpmad")
    ]
    daqp_answer = z["daqp"]
    assert float(np.linalg.norm(wrists.A @ daqp_answer - wrists.b)) > min(refs) + 1e-12
    out = hdaqp_polish.polish(h, daqp_answer)
    assert out is not None
    assert hdaqp_polish.hard_excess(h, out) <= hdaqp_polish.POLISH_FEASIBLE_TOL
    assert abs(float(np.linalg.norm(wrists.A @ out - wrists.b)) - min(refs)) <= 1e-14


def test_a_proved_polish_is_kept_over_a_tie_that_buys_a_lower_level() -> None:
    """``tests/data/h1_flat_tie.npz``: a fuzzed unitree_h1 step (no bound active) and a
    kept ``IKSolver``'s DAQP answer for it, 2.1e-9 rad from the optimum: the wrists (level
    2) at their optimum to 1.4e-17, a tie (a residual is flat to first order at its
    optimum), the posture 3.2e-9 lower. The comparison alone kept DAQP's answer; the
    polish's point, proved optimal by its multipliers (none held: the closed form), is
    kept: the SVD projector's step (:func:`task_priority`, independent of the polish's
    QR recursion) to 1e-12."""
    path = Path(__file__).resolve().parent.parent / "data" / "h1_flat_tie.npz"
    (h,) = _steps(path)
    daqp_answer = np.load(path)["s0_daqp"]
    exact, _ = task_priority([(lv.A, lv.b) for lv in h.levels])
    assert 1e-9 < float(np.abs(daqp_answer - exact).max()) < 1e-8
    out = hdaqp_polish.polish(h, daqp_answer)
    assert out is not None
    assert float(np.abs(out - exact).max()) <= 1e-12  # measured 5.6e-14


def test_held_rows_of_one_direction_are_one_constraint() -> None:
    """Two held general rows of the same outward direction (``x_0 <= 0.5`` and
    ``2 x_0 <= 1``, as two dofs of equal null-space rows give in a reduced problem) are one
    constraint: the later is left out of the multiplier test (:func:`_without_twins`; an
    opposite row is not a twin), whose sum of multipliers the first one's then is. Toward
    (0, 0.5) from (0.5, 0.5) that sum is -0.5 (the level gains by leaving): the first row
    is let go, then the second, and the polish reaches the optimum."""
    g = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    rows, kept = hdaqp_polish._without_twins(np.array([3, 5, 7, 9]), g)
    assert rows.tolist() == [3, 7, 9] and np.array_equal(kept, g[[0, 2, 3]])
    target = np.array([0.0, 0.5])
    empty_c, empty_d = np.zeros((0, 2)), np.zeros(0)
    levels = [Level(np.eye(2), target, empty_c, empty_d)]
    h = Hierarchy(levels, g[:2], np.array([0.5, 1.0]), ("general",), (slice(0, 2),), 2)
    p = np.array([0.5, 0.5])
    on = np.array([True, True])
    assert hdaqp_polish._release(h, p, None, (g[:2], on), {})[0] == (0, "g", 0)
    first = {(0, "g", 0): float(np.linalg.norm(p - target))}
    second = hdaqp_polish._release(h, p, None, (g[:2], np.array([False, True])), first)
    assert second[0] == (0, "g", 1)
    out = hdaqp_polish.polish(h, p)
    assert out is not None and np.allclose(out, target, atol=1e-15)
