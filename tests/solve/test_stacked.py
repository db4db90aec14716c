"""The last level on the optima of the levels above it as one QP on ``dq``
(diffik.solve.backends.stacked), through hdaqp and the daqp cascade.

References are independent of the stacked form and of DAQP: quadprog on the null space
of the levels above (scipy's SVD, ``tests/solve/test_hdaqp_reduce.py``), and the factored
way of the same backend (the stacked attempt switched off), which the existing tests
prove against the cascades of quadprog and pyqpmad.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import diffik.solve.backends.cascade as cascade
import diffik.solve.backends.hdaqp as hdaqp
import diffik.solve.backends.stacked as stacked
from diffik.hqp.box_limits import NO_BOUND
from diffik.hqp.problem import Hierarchy, Level
from diffik.hqp.results import level_residuals
from diffik.solve.backends.cascade_qp import daqp_call
from diffik.solve.backends.stacked import EQUALITY, INFEASIBLE, stacked_qp
from diffik.solve.registry import SOLVERS
from tests.solve.test_hdaqp_reduce import _null_space_qp

TABLE = SOLVERS["hdaqp"].settings
CASCADE = SOLVERS["daqp"].settings


def _level(a: np.ndarray, b: np.ndarray, c: np.ndarray | None = None) -> Level:
    nv = a.shape[1]
    if c is None:
        return Level(a, b, np.zeros((0, nv)), np.zeros(0), ("array",))
    return Level(a, b, c, np.ones(c.shape[0]), ("array",))


def _hierarchy(
    levels: list[Level],
    lb: np.ndarray,
    ub: np.ndarray,
    rows: tuple[np.ndarray, np.ndarray] | None = None,
    workspace: dict[str, Any] | None = None,
) -> Hierarchy:
    """``levels`` under the box (its bounded dofs' rows in ``G``) and ``rows`` (general)."""
    nv = lb.size
    eye = np.eye(nv)
    up, low = ub < NO_BOUND, lb > -NO_BOUND
    g = [eye[up], -eye[low]]
    h = [ub[up], -lb[low]]
    if rows is not None:
        g.append(rows[0])
        h.append(rows[1])
    g_all, h_all = np.vstack(g), np.concatenate(h)
    boxed = int(up.sum() + low.sum())
    general = np.arange(boxed, g_all.shape[0])
    return Hierarchy(
        levels,
        g_all,
        h_all,
        ("box",),
        (slice(0, g_all.shape[0]),),
        nv,
        (lb, ub),
        general,
        workspace=workspace,
        plans={},
    )


def _problem(seed: int, nv: int = 24, rows: tuple[int, ...] = (6, 5), width: float = 0.3):
    """Random levels ``rows`` (full row rank together) and a posture-like last level of
    ``nv`` rows, under a box ``width`` wide around the levels' minimum-norm optimum, so
    that they meet it and several bounds hold the last level; dofs 0-2 unbounded (a base)."""
    rng = np.random.default_rng(seed)
    above = [_level(rng.standard_normal((m, nv)), np.zeros(m)) for m in rows]
    s_mat = np.vstack([lv.A for lv in above])
    # Their minimum-norm optimum (in the row space of S), of entries about 1.
    inside = s_mat.T @ rng.uniform(-1.0, 1.0, s_mat.shape[0]) / np.sqrt(s_mat.shape[0])
    for lv in above:
        lv.b[...] = lv.A @ inside  # a point of every level's optima
    last = _level(np.diag(rng.uniform(0.5, 2.0, nv)), rng.uniform(-3.0, 3.0, nv))
    lb = inside - rng.uniform(0.05, width, nv)
    ub = inside + rng.uniform(0.05, width, nv)
    lb[:3], ub[:3] = -NO_BOUND, NO_BOUND  # as the builder writes an unbounded dof
    return [*above, last], lb, ub


def _answers(monkeypatch: pytest.MonkeyPatch, module: Any, name: str = "_stacked") -> list[Any]:
    """What ``module.<name>`` (hdaqp's ``_stacked``, the cascade's ``stacked_step``)
    answers, call by call: None, False or "step"."""
    seen: list[Any] = []
    real = getattr(module, name)

    def counted(*args: Any) -> Any:
        out = real(*args)
        seen.append(out if out is None or out is False else "step")
        return out

    monkeypatch.setattr(module, name, counted)
    return seen


# The QP itself. -------------------------------------------------------------------------


def test_the_stacked_qp_is_the_last_level_with_the_levels_above_as_equalities() -> None:
    """``H = A_p^T A_p + alpha S^T S`` with ``alpha = |A_p|_F^2 / |S|_F^2``, ``f`` to match,
    the box as DAQP's simple bounds (infinite ones at DAQP's 1e30), the general rows next
    with no lower side, then ``S dq = s`` as equality rows (sense 5); exact to round-off."""
    levels, lb, ub = _problem(0)
    rng = np.random.default_rng(1)
    general = (rng.standard_normal((2, 24)), np.array([0.5, 0.7]))
    h = _hierarchy(levels, lb, ub, general)
    qp = stacked_qp(h)
    assert isinstance(qp, tuple)
    hess, f, a, upper, lower, sense = qp
    s_mat = np.vstack([levels[0].A, levels[1].A])
    s_vec = np.concatenate([levels[0].b, levels[1].b])
    a_p, b_p = levels[2].A, levels[2].b
    alpha = np.sum(a_p * a_p) / np.sum(s_mat * s_mat)
    np.testing.assert_allclose(hess, a_p.T @ a_p + alpha * s_mat.T @ s_mat, rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(f, -(a_p.T @ b_p + alpha * s_mat.T @ s_vec), rtol=1e-14, atol=1e-13)
    np.testing.assert_array_equal(a, np.vstack([general[0], s_mat]))
    np.testing.assert_array_equal(upper, np.concatenate([np.minimum(ub, 1e30), general[1], s_vec]))
    np.testing.assert_array_equal(
        lower, np.concatenate([np.maximum(lb, -1e30), [-1e30] * 2, s_vec])
    )
    assert upper[0] == NO_BOUND and lower[0] == -NO_BOUND  # the unbounded base dofs
    lb[0], ub[0] = -np.inf, np.inf  # infinite bounds: DAQP's 1e30
    again = stacked_qp(_hierarchy(levels, lb, ub, general))
    assert isinstance(again, tuple)
    assert again[3][0] == NO_BOUND and again[4][0] == -NO_BOUND
    np.testing.assert_array_equal(sense, [0] * (24 + 2) + [EQUALITY] * 11)


def _refusals() -> list[tuple[str, Any]]:
    rng = np.random.default_rng(2)
    nv = 10
    a1 = rng.standard_normal((3, nv))
    posture = _level(np.eye(nv), rng.standard_normal(nv))
    deficient = a1.copy()
    deficient[2] = deficient[0] + 1e-9 * rng.standard_normal(nv)  # cond(S S^T) ~ 1e19
    free = np.eye(nv)[:5]  # rank 5 on a 7-dimensional freedom: not unique
    return [
        ("one level", [posture]),
        ("inequality rows", [_level(a1, np.zeros(3), rng.standard_normal((2, nv))), posture]),
        ("levels above not of full row rank", [_level(deficient, np.zeros(3)), posture]),
        ("the last level leaves freedom", [_level(a1, np.zeros(3)), _level(free, np.zeros(5))]),
        (
            "more rows above than directions left",
            [_level(rng.standard_normal((6, nv)), np.zeros(6)), posture],
        ),
    ]


@pytest.mark.parametrize(("why", "levels"), _refusals(), ids=[w for w, _ in _refusals()])
def test_the_stacked_qp_refuses_what_it_cannot_prove(why: str, levels: list[Level]) -> None:
    """False (the factored way then) for each case the module notes exclude; the same
    levels with a full-rank stack and a definite last level are taken (the control)."""
    nv = 10
    assert stacked_qp(_hierarchy(levels, -np.ones(nv), np.ones(nv))) is False, why
    rng = np.random.default_rng(3)
    control = [_level(rng.standard_normal((3, nv)), np.zeros(3)), _level(np.eye(nv), np.ones(nv))]
    assert isinstance(stacked_qp(_hierarchy(control, -np.ones(nv), np.ones(nv))), tuple)


# The steps: exact, against references independent of it. -------------------------------


@pytest.mark.parametrize("seed", range(16))
def test_the_stacked_step_is_the_null_space_optimum(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Random problems (nv 24, levels of 6 and 5 rows met inside a narrow box, the base's
    three dofs unbounded, 10 to 13 bounds holding the last level): hdaqp answers by the
    stacked QP (counted); the levels above are met to 1e-12 and the box to 1e-11 (hdaqp's
    polish tolerance); the step equals quadprog's on the null space to 1e-8 (quadprog's
    accuracy on these problems, as in test_hdaqp_reduce; measured 2.6e-14) and hdaqp's
    factored way to 1e-11 (measured 4.4e-15: both DAQP on a condition-proved QP, S to 1e4
    and the Hessian to 1e8). The daqp cascade takes the same QP at its table's primal_tol
    1e-8: within 1e-7 of it (measured: equal), inside the box to 1e-8."""
    levels, lb, ub = _problem(seed)
    answers = _answers(monkeypatch, hdaqp)
    h = _hierarchy(levels, lb, ub)
    dq = hdaqp.solve_hdaqp(h, **TABLE)
    assert answers == ["step"]
    held = int(np.sum((dq <= lb + 1e-9) | (dq >= ub - 1e-9)))
    assert held >= 5  # the bounds are active: the closed form's step is not the answer
    r = level_residuals(h, dq)
    assert r[0] <= 1e-12 and r[1] <= 1e-12
    assert np.all(dq >= lb - 1e-11) and np.all(dq <= ub + 1e-11)
    np.testing.assert_allclose(dq, _null_space_qp(h, 2), atol=1e-8)
    monkeypatch.setattr(hdaqp, "_stacked", lambda *args: False)
    factored = hdaqp.solve_hdaqp(_hierarchy(levels, lb, ub), **TABLE)
    np.testing.assert_allclose(dq, factored, atol=1e-11)
    seen = _answers(monkeypatch, cascade, "stacked_step")
    step = cascade.solve_cascade(_hierarchy(levels, lb, ub), "daqp", **CASCADE)
    assert seen == ["step"]
    np.testing.assert_allclose(step, dq, atol=1e-7)
    assert np.all(step >= lb - 1e-8) and np.all(step <= ub + 1e-8)


def test_general_rows_are_held_as_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two general hard rows beside the box, one of them holding the step (a collision
    pair's row): the stacked step meets it (1e-11) and is hdaqp's factored step (1e-11)."""
    levels, lb, ub = _problem(4)
    rng = np.random.default_rng(5)
    row = rng.standard_normal((2, 24))
    free = hdaqp.solve_hdaqp(_hierarchy(levels, lb, ub), **TABLE)
    bound = row @ free - np.array([0.05, -1.0])  # the first row cuts the free answer
    answers = _answers(monkeypatch, hdaqp)
    h = _hierarchy(levels, lb, ub, (row, bound))
    dq = hdaqp.solve_hdaqp(h, **TABLE)
    assert answers == ["step"]
    assert float(row[0] @ dq - bound[0]) == pytest.approx(0.0, abs=1e-11)  # held
    assert np.all(row @ dq <= bound + 1e-11)
    monkeypatch.setattr(hdaqp, "_stacked", lambda *args: False)
    factored = hdaqp.solve_hdaqp(_hierarchy(levels, lb, ub, (row, bound)), **TABLE)
    np.testing.assert_allclose(dq, factored, atol=1e-11)


def test_optima_that_miss_the_box_go_one_level_fewer(monkeypatch: pytest.MonkeyPatch) -> None:
    """The second level's optima just outside the box (a row of it off the base's dofs
    asking 5 % more than the box allows it, its other rows as they were), where the
    far-outside guess does not catch it (switched off here): DAQP proves the stacked QP
    infeasible (flag -1), and the attempt is not made again the factored way: the answer
    is one level fewer's, level 1 met, the whole hierarchy's step (hdaqp without the
    reduction) to 1e-9."""
    levels, lb, ub = _problem(6)
    row = levels[1].A[0]
    row[:3] = 0.0  # the unbounded base cannot help this row
    reach = float(np.sum(np.maximum(row * lb, row * ub)))  # its largest value in the box
    levels[1].b[0] = reach + 0.05 * abs(reach)
    monkeypatch.setattr(stacked, "far_outside", lambda *args: False)
    answers = _answers(monkeypatch, hdaqp)
    attempts: list[int] = []
    real = hdaqp._eliminated

    def counted(h: Hierarchy, depth: int, *args: Any, **kwargs: Any) -> Any:
        attempts.append(depth)
        return real(h, depth, *args, **kwargs)

    monkeypatch.setattr(hdaqp, "_eliminated", counted)
    h = _hierarchy(levels, lb, ub, workspace={})  # kept: a failed guess is tried with one fewer
    qp = stacked_qp(h)
    assert isinstance(qp, tuple)  # not far outside: the QP is posed
    plain = {k: v for k, v in TABLE.items() if k != "rho_soft"}
    assert daqp_call(*qp, plain) == (None, INFEASIBLE)
    assert stacked.stacked_step(h, plain) is None
    dq = hdaqp.solve_hdaqp(h, **TABLE)
    assert answers == [None]
    assert 2 not in attempts  # not again the factored way
    assert level_residuals(h, dq)[0] <= 1e-12
    whole = hdaqp.solve_hdaqp(_hierarchy(levels, lb, ub), reduce=False, **TABLE)
    np.testing.assert_allclose(dq, whole, atol=1e-9)
    assert np.all(dq >= lb - 1e-11) and np.all(dq <= ub + 1e-11)


def test_optima_far_outside_the_box_are_not_posed(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same with the target moved three box widths: the levels' minimum-norm optimum
    is far outside the box (elimination.far_outside), so the QP is not posed (None: the
    guess fails without DAQP's 20 to 30 iterations to prove it); the answer is the whole
    hierarchy's (1e-9)."""
    levels, lb, ub = _problem(6)
    push = np.zeros(24)
    push[10] = 3.0 * (ub[10] - lb[10]) + (ub[10] - lb[10])
    shift = np.vstack([levels[0].A, levels[1].A]) @ push
    levels[0].b[...] += shift[:6]
    levels[1].b[...] += shift[6:]
    h = _hierarchy(levels, lb, ub, workspace={})
    assert stacked_qp(h) is None
    answers = _answers(monkeypatch, hdaqp)
    dq = hdaqp.solve_hdaqp(h, **TABLE)
    assert answers == [None]
    whole = hdaqp.solve_hdaqp(_hierarchy(levels, lb, ub), reduce=False, **TABLE)
    np.testing.assert_allclose(dq, whole, atol=1e-9)


def test_a_kept_hierarchy_solves_it_cold(monkeypatch: pytest.MonkeyPatch) -> None:
    """An IKSolver-like kept hierarchy solved four times with moving targets: the stacked
    QP each time, cold (no ``daqp.Model`` kept for it: a warm model's updated factors met
    the levels above to 1.3e-15 on unitree_g1's loop, cold ones to 3.8e-17), the levels
    above met to round-off (1e-13: ``|A_k| |dq|`` is about 20 here) and each answer a
    one-off hierarchy's, bit for bit."""
    levels, lb, ub = _problem(7)
    space: dict[str, Any] = {}
    h = _hierarchy(levels, lb, ub, workspace=space)
    answers = _answers(monkeypatch, hdaqp)
    rng = np.random.default_rng(8)
    for _ in range(4):
        levels[2].b[...] = rng.uniform(-3.0, 3.0, 24)
        dq = hdaqp.solve_hdaqp(h, **TABLE)
        r = level_residuals(h, dq)
        assert r[0] <= 1e-13 and r[1] <= 1e-13
        cold = hdaqp.solve_hdaqp(_hierarchy(levels, lb, ub), **TABLE)
        np.testing.assert_array_equal(dq, cold)
    assert answers.count("step") == 8
    assert not space.get(hdaqp.QP_MODELS)


def test_only_daqp_cascades_take_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """The other solvers keep the null-space form (module notes of the cascade): quadprog's
    cascade never asks for the stacked QP, nor does DAQP's with a setting qpsolvers takes
    and DAQP does not (then qpsolvers' own call); quadprog's answer is the stacked one to
    1e-8 (its table's tolerance; measured 2e-15)."""
    levels, lb, ub = _problem(9)
    seen = _answers(monkeypatch, cascade, "stacked_step")
    ours = cascade.solve_cascade(_hierarchy(levels, lb, ub), "daqp", **CASCADE)
    assert seen == ["step"]
    other = cascade.solve_cascade(
        _hierarchy(levels, lb, ub), "quadprog", **SOLVERS["quadprog"].settings
    )
    assert seen == ["step"]  # not asked again
    np.testing.assert_allclose(other, ours, atol=1e-8)
    cascade.solve_cascade(_hierarchy(levels, lb, ub), "daqp", verbose=False, **CASCADE)
    assert seen == ["step"]


def test_hard_rows_without_a_box_are_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only general hard rows (no box: a collision-only limit set): every dof gets DAQP's
    infinite simple bounds and the rows keep no lower side; the stacked step meets them
    (1e-11), holds at least one, and is hdaqp's factored step (1e-11)."""
    levels, lb, ub = _problem(10)
    boxed = _hierarchy(levels, lb, ub)
    g, h = boxed.G[3:9], boxed.h[3:9]  # six of the box's rows, as general rows
    plain = Hierarchy(levels, g, h, ("rows",), (slice(0, 6),), 24, workspace=None, plans={})
    qp = stacked_qp(plain)
    assert isinstance(qp, tuple)
    _, _, a, upper, lower, sense = qp
    np.testing.assert_array_equal(upper[:24], NO_BOUND)
    np.testing.assert_array_equal(lower[:24], -NO_BOUND)
    np.testing.assert_array_equal(a[:6], g)
    np.testing.assert_array_equal(lower[24:30], -NO_BOUND)
    np.testing.assert_array_equal(sense, [0] * 30 + [EQUALITY] * 11)
    answers = _answers(monkeypatch, hdaqp)
    dq = hdaqp.solve_hdaqp(plain, **TABLE)
    assert answers == ["step"]
    assert np.all(g @ dq <= h + 1e-11)
    assert np.any(g @ dq >= h - 1e-9)  # a row holds the step
    monkeypatch.setattr(hdaqp, "_stacked", lambda *args: False)
    factored = hdaqp.solve_hdaqp(
        Hierarchy(levels, g, h, ("rows",), (slice(0, 6),), 24, plans={}), **TABLE
    )
    np.testing.assert_allclose(dq, factored, atol=1e-11)
