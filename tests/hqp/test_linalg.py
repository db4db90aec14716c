"""The linear-algebra kernels of the recursion (diffik.hqp.linalg): every fast path
(the pivoted QR, the normal equations of a tall level, the constrained least squares of
stacked levels and a last one) gives the SVD's step, or declines and leaves it to the
SVD. The SVD (LAPACK's dgesvd) is the reference."""

from __future__ import annotations

import numpy as np
import pytest

import diffik.hqp.linalg as linalg
from diffik.hqp.linalg import (
    RCOND,
    TALL_GRAM_COND,
    _svd_step,
    _tall_gram_step,
    constrained_step,
    full_row_rank_step,
    level_step,
    tall_step,
)


@pytest.mark.parametrize("shape", [(15, 43), (37, 22), (12, 12), (21, 43)])
def test_the_qr_step_is_the_svd_step(shape: tuple[int, int]) -> None:
    """Full rank: the minimum-norm least-squares step and the null space agree to round-off
    (1e-12: both backward stable, condition numbers below 10 here)."""
    rng = np.random.default_rng(shape[0])
    x, res = rng.standard_normal(shape), rng.standard_normal(shape[0])
    y_qr, null_qr, proved = level_step(x, res, None)
    assert proved is True
    y_svd, null_svd = _svd_step(x, res, None, 0.0, True)
    assert y_qr is not None and y_svd is not None and null_qr is not None and null_svd is not None
    np.testing.assert_allclose(y_qr, y_svd, atol=1e-12)
    assert null_qr.shape == null_svd.shape
    np.testing.assert_allclose(null_qr @ null_qr.T, null_svd @ null_svd.T, atol=1e-12)
    np.testing.assert_allclose(null_qr.T @ null_qr, np.eye(null_qr.shape[1]), atol=1e-12)


def test_near_the_rank_cut_the_svd_decides() -> None:
    """A 15 x 43 level with one singular value at 1e3 times the cut: the QR does not prove
    full rank (FULL_RANK_MARGIN is 1e3, and its bound is below the true value), the SVD
    keeps that value; at 1e-3 times the cut the SVD drops it: one more free direction."""
    rng = np.random.default_rng(3)
    u, _ = np.linalg.qr(rng.standard_normal((15, 15)))
    v, _ = np.linalg.qr(rng.standard_normal((43, 15)))
    res = rng.standard_normal(15)
    for small, rank in ((1e-7, 15), (1e-13, 14)):  # the cut is 1e-10 (sigma_1 = 1)
        s = np.ones(15)
        s[-1] = small
        x = (u * s) @ v.T
        assert full_row_rank_step(x, res) is None
        _, null, proved = level_step(x, res, None)
        assert proved is False
        assert null is not None and null.shape[1] == 43 - rank


def _with_singular_values(rng: np.random.Generator, m: int, s: np.ndarray) -> np.ndarray:
    """A random (m, n) matrix of singular values ``s`` (n of them, m >= n)."""
    u, _ = np.linalg.qr(rng.standard_normal((m, s.size)))
    v, _ = np.linalg.qr(rng.standard_normal((s.size, s.size)))
    return (u * s) @ v.T


@pytest.mark.parametrize("small", [1e-4, 1e-3])
def test_an_ill_conditioned_full_rank_level_takes_the_qr(small: float) -> None:
    """unitree_h1's feet and CoM while it walks: 15 x 25, smallest singular value 3e5 and
    3e6 times the cut (the robot's median is 4e5; condition 3e4 and 3e3). The QR proves
    full rank and its step is the SVD's: the step to 1e-9 of its size (condition times
    round-off), the null space to 1e-12."""
    rng = np.random.default_rng(11)
    s = np.linspace(2.9, 0.05, 15)
    s[-1] = small
    x = _with_singular_values(rng, 25, s).T
    res = rng.standard_normal(15)
    y_qr, null_qr, proved = level_step(x, res, None)
    assert proved is True
    y_svd, null_svd = _svd_step(x, res, None, 0.0, True)
    assert y_qr is not None and y_svd is not None and null_qr is not None and null_svd is not None
    assert np.abs(y_svd).max() > 0.1 / small  # the small direction is in the step
    np.testing.assert_allclose(y_qr, y_svd, rtol=0, atol=1e-9 * np.abs(y_svd).max())
    np.testing.assert_allclose(null_qr @ null_qr.T, null_svd @ null_svd.T, atol=1e-12)


@pytest.mark.parametrize(("m", "n", "cond"), [(50, 48, 1.0), (19, 4, 10.0), (37, 6, 30.0)])
def test_a_tall_well_conditioned_level_takes_the_normal_equations(
    m: int, n: int, cond: float
) -> None:
    """planar50's joint target on its 48 free directions (condition 1), a humanoid's
    posture on the few left (19 x 4): the normal equations prove full column rank and
    give the SVD's step to 1e-13 of its size (cond^2 times round-off), no freedom left."""
    rng = np.random.default_rng(m)
    x = _with_singular_values(rng, m, np.geomspace(1.0, 1.0 / cond, n))
    res = rng.standard_normal(m)
    y, null, proved = level_step(x, res, None)
    assert proved is True and null is not None and null.shape == (n, 0)
    assert _tall_gram_step(x, res, None) is not None
    y_svd, null_svd = _svd_step(x, res, None, 0.0, True)
    assert y is not None and y_svd is not None and null_svd is not None
    assert null_svd.shape == (n, 0)
    np.testing.assert_allclose(y, y_svd, rtol=0, atol=1e-13 * np.abs(y_svd).max())


@pytest.mark.parametrize("cond", [1e3, 1e8])
def test_an_ill_conditioned_tall_level_is_left_to_the_others(cond: float) -> None:
    """Above TALL_GRAM_COND (100) the normal equations decline (their error would be
    cond^2 times round-off); level_step's answer is then the SVD's (to cond times
    round-off)."""
    assert cond > TALL_GRAM_COND
    rng = np.random.default_rng(int(np.log10(cond)))
    x = _with_singular_values(rng, 19, np.geomspace(1.0, 1.0 / cond, 4))
    res = rng.standard_normal(19)
    assert _tall_gram_step(x, res, None) is None
    y, _, proved = level_step(x, res, None)
    assert proved is None  # 4 columns: below QR_MIN_RANK, the SVD's step
    y_svd, _ = _svd_step(x, res, None, 0.0, True)
    assert y is not None and y_svd is not None
    np.testing.assert_allclose(y, y_svd, rtol=0, atol=1e-15 * cond * np.abs(y_svd).max())


def test_a_rank_deficient_tall_level_keeps_its_freedom() -> None:
    """A 19 x 4 level of rank 3 (one column repeated): the normal equations decline and
    the SVD leaves one free direction, the repeated columns' difference."""
    rng = np.random.default_rng(5)
    x = rng.standard_normal((19, 4))
    x[:, 3] = x[:, 2]
    res = rng.standard_normal(19)
    assert _tall_gram_step(x, res, None) is None
    _, null, _ = level_step(x, res, None)
    assert null is not None and null.shape == (4, 1)
    np.testing.assert_allclose(np.abs(null[:, 0]), [0.0, 0.0, 2**-0.5, 2**-0.5], atol=1e-12)


def test_a_level_small_beside_its_rows_is_not_proved() -> None:
    """X = A Z of round-off size against |A| (a level almost inside the freedom already
    used): the normal equations must not call it full rank, whatever its own condition."""
    rng = np.random.default_rng(6)
    x = _with_singular_values(rng, 19, np.ones(4)) * 1e-12
    res = rng.standard_normal(19)
    assert _tall_gram_step(x, res, None) is not None  # alone: well conditioned
    assert _tall_gram_step(x, res, 1.0) is None  # beside |A| = 1: below the cut's margin


@pytest.mark.parametrize(
    ("m", "n", "cond"), [(12, 12, 2e3), (12, 7, 1e3), (6, 1, 1.0), (40, 9, 1e5)]
)
def test_a_tall_full_rank_level_is_solved_on_its_qr(m: int, n: int, cond: float) -> None:
    """tall_step (dgels and the triangle's condition estimate): proved, and the SVD's step
    to cond times round-off of its size (both backward stable; 1e-15 cond). aloha's two
    arms as one block: 12 x 1 to 12 x 12, condition up to 2e3."""
    rng = np.random.default_rng(m + n)
    x = _with_singular_values(rng, m, np.geomspace(1.0, 1.0 / cond, n))
    res = rng.standard_normal(m)
    y = tall_step(x, res, 1.0)
    y_svd, null = _svd_step(x, res, 1.0, 0.0, True)
    assert y is not None and y_svd is not None and null is not None and null.shape == (n, 0)
    np.testing.assert_allclose(y, y_svd, rtol=0, atol=1e-15 * cond * np.abs(y_svd).max())


def test_tall_step_declines_what_it_cannot_prove() -> None:
    """None (the SVD decides) for a wide level, a rank-deficient one (a column repeated),
    one with a singular value 1e2 times the cut (inside the FULL_RANK_MARGIN of 1e3),
    and one of round-off size beside a level norm of 1 (the cut is relative to it)."""
    rng = np.random.default_rng(8)
    res = rng.standard_normal(12)
    assert tall_step(rng.standard_normal((5, 12)), res[:5], 1.0) is None
    x = rng.standard_normal((12, 6))
    x[:, 5] = x[:, 4]
    assert tall_step(x, res, 1.0) is None
    s = np.ones(6)
    s[-1] = 1e2 * RCOND
    assert tall_step(_with_singular_values(rng, 12, s), res, 1.0) is None
    small = _with_singular_values(rng, 12, np.ones(6)) * 1e-12
    assert tall_step(small, res, 0.0) is not None  # alone: well conditioned
    assert tall_step(small, res, 1.0) is None


@pytest.mark.parametrize(("m", "n", "cond", "estimates"), [(50, 48, 1.0, 0), (40, 20, 10.0, 2)])
def test_gershgorin_proves_a_nearly_orthogonal_tall_level(
    monkeypatch: pytest.MonkeyPatch, m: int, n: int, cond: float, estimates: int
) -> None:
    """From GERSHGORIN_MIN columns on, a nearly orthogonal level (planar50's joint target
    on its 48 free directions) is proved by Gershgorin's discs alone, no condition
    estimate; a mixed one of condition 10 is not, and LAPACK's two estimates decide (their
    bound, sqrt(cond_1 cond_inf) = 46 here, within TALL_GRAM_COND). Both give the SVD's
    step."""
    assert n >= linalg.GERSHGORIN_MIN
    calls: list[str] = []
    real = linalg.lapack.dtrcon

    def counted(*args: object, **kwargs: object) -> object:
        calls.append("dtrcon")
        return real(*args, **kwargs)

    monkeypatch.setattr(linalg.lapack, "dtrcon", counted)
    rng = np.random.default_rng(n)
    x = _with_singular_values(rng, m, np.geomspace(1.0, 1.0 / cond, n))
    res = rng.standard_normal(m)
    y = _tall_gram_step(x, res, None)
    assert y is not None and len(calls) == estimates
    y_svd, _ = _svd_step(x, res, None, 0.0, True)
    assert y_svd is not None
    np.testing.assert_allclose(y, y_svd, rtol=0, atol=1e-13 * np.abs(y_svd).max())


def _svd_constrained(a: np.ndarray, c: np.ndarray, b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The recursion by SVD: ``b``'s minimum-norm solution, its null space, then ``a``'s
    least squares on it (the reference of the constrained step)."""
    y_b, null = _svd_step(b, d, None, 0.0, True)
    assert y_b is not None and null is not None
    y_a, _ = _svd_step(a @ null, c - a @ y_b, float(np.linalg.norm(a)), 0.0, False)
    assert y_a is not None
    return y_b + null @ y_a


@pytest.mark.parametrize(("m", "p", "n"), [(19, 21, 25), (37, 21, 43), (7, 6, 7), (3, 2, 3)])
def test_the_constrained_step_is_the_recursions(m: int, p: int, n: int) -> None:
    """unitree_h1's and unitree_g1's feet, CoM and hands stacked (21 rows) under their
    posture, an arm's pose under its posture, planar3's tip under its joint target, random
    and well conditioned: dgglse proves both ranks and its solution is the SVD recursion's
    to 1e-12 of its size (both backward stable, condition below 100 here); the stacked
    rows are met to 1e-13."""
    rng = np.random.default_rng(m + p + n)
    a, c = rng.standard_normal((m, n)), rng.standard_normal(m)
    b, d = rng.standard_normal((p, n)), rng.standard_normal(p)
    x = constrained_step(a, c, b, d)
    assert x is not None
    ref = _svd_constrained(a, c, b, d)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(b @ x, d, rtol=0, atol=1e-13 * max(1.0, np.abs(d).max()))


def test_the_constrained_step_declines_what_it_cannot_prove() -> None:
    """A stacked block of rank p - 1 (a repeated row), a last level of rank n - p - 1 on the
    stacked block's null space (one row of it inside b's row space: it cannot fill the
    freedom), and shapes it does not take (no freedom left, too few rows to use it up, no
    stacked row): None, and the caller takes the recursion."""
    rng = np.random.default_rng(21)
    m, p, n = 19, 21, 25
    a, c = rng.standard_normal((m, n)), rng.standard_normal(m)
    b, d = rng.standard_normal((p, n)), rng.standard_normal(p)
    b_def = b.copy()
    b_def[-1] = b_def[0]
    assert constrained_step(a, c, b_def, d) is None
    # 4 rows for the 4 free directions, one of them in b's row space: rank 3 there.
    a_def = np.vstack([b[0] + b[1], rng.standard_normal((3, n))])
    assert constrained_step(a_def, c[:4], b, d) is None
    assert constrained_step(a[:, :p], c, b[:, :p], d) is None  # p == n: no freedom left
    assert constrained_step(a[:3], c[:3], b, d) is None  # 3 + 21 < 25 rows
    assert constrained_step(a, c, b[:0], d[:0]) is None  # nothing stacked


@pytest.mark.parametrize(("small", "proved"), [(1e-4, True), (1e2 * RCOND, False)])
def test_near_the_cut_the_constrained_step_leaves_it_to_the_svd(small: float, proved: bool) -> None:
    """The stacked block's smallest singular value at 1e-4 (the cut RCOND |b|_F is 5.8e-10
    here: 1.7e5 times it, as unitree_h1's feet and CoM while it walks): proved, the SVD's
    answer to cond times round-off; at 1e-8 (17 times the cut, inside the margin of
    FULL_RANK_MARGIN = 1e3 times): not proved."""
    rng = np.random.default_rng(31)
    s = np.linspace(2.0, 0.5, 21)
    s[-1] = small
    b = _with_singular_values(rng, 25, s).T
    d = rng.standard_normal(21)
    a, c = rng.standard_normal((19, 25)), rng.standard_normal(19)
    x = constrained_step(a, c, b, d)
    assert (x is not None) is proved
    if x is not None:
        ref = _svd_constrained(a, c, b, d)
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-15 / small * np.abs(ref).max())


def test_a_small_triangle_has_its_smallest_singular_value_exactly() -> None:
    """The proof of a one- or two-row triangle (planar3's tip under its joint target; an
    arm's one free direction under a 6-d pose) computes its smallest singular value in
    Python floats: LAPACK's SVD's to 1e-13 relative over triangles whose entries span 11
    decades; a non-finite entry proves nothing."""
    rng = np.random.default_rng(5)
    for i in range(4000):
        k = 1 + i % 2
        tri = np.triu(rng.standard_normal((k, k)) * 10.0 ** rng.uniform(-8, 3, (k, k)))
        ref = np.linalg.svd(tri, compute_uv=False)[-1]
        assert abs(linalg._small_sigma_min(tri, k) - ref) <= 1e-13 * ref
    for bad in (np.nan, np.inf):
        tri = np.array([[bad, 1.0], [0.0, 1.0]])
        assert not linalg._triangle_proves(tri, np.ones((2, 3)))
        assert not linalg._triangle_proves(tri[:1, :1], np.ones((1, 3)))


@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_planar3s_constrained_step_is_proved_exactly_down_to_the_margin(factor: float) -> None:
    """planar3's shape (the tip's 2 rows stacked over 3 joints, the joint target's 3 rows
    below). The stacked rows' smallest singular value at ``factor`` times the margin's cut
    (FULL_RANK_MARGIN * RCOND times their Frobenius norm): at twice the cut it is proved
    and the step is the SVD recursion's; at half of it, not proved. The 2 x 2 triangle is
    exact: an estimate of the condition would have to be within a factor of two of the
    truth to decide both the same way."""
    rng = np.random.default_rng(8)
    margin = linalg.FULL_RANK_MARGIN * RCOND
    b = _with_singular_values(rng, 3, np.array([1.0, factor * margin])).T  # (2, 3), |b|_F ~ 1
    d = rng.standard_normal(2)
    a, c = np.eye(3) + 0.1 * rng.standard_normal((3, 3)), rng.standard_normal(3)
    s_b = np.linalg.svd(b, compute_uv=False)
    assert s_b[-1] == pytest.approx(factor * margin * np.linalg.norm(b), rel=1e-6)
    x = constrained_step(a, c, b, d)
    assert (x is not None) is (factor > 1.0)
    if x is not None:
        ref = _svd_constrained(a, c, b, d)
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-15 / s_b[-1] * np.abs(ref).max())


@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_the_last_levels_one_free_direction_is_proved_exactly(factor: float) -> None:
    """The last level on the one direction ``z`` two stacked rows leave of 3 (its 1 x 1
    triangle is ``|a z|``): at twice the margin's cut (FULL_RANK_MARGIN * RCOND |a|_F)
    proved, at half of it not. Where proved, the stacked rows are met and the last
    level's residual is the SVD recursion's (the steps themselves lie apart as the
    problem's condition, 5e6, allows)."""
    rng = np.random.default_rng(9)
    margin = linalg.FULL_RANK_MARGIN * RCOND
    b = _with_singular_values(rng, 3, np.array([1.0, 0.5])).T
    z = np.linalg.svd(b)[2][-1]  # b z = 0, |z| = 1
    a_perp = rng.standard_normal((3, 3))
    a_perp -= np.outer(a_perp @ z, z)  # nothing along z
    u = rng.standard_normal(3)
    u /= np.linalg.norm(u)
    a = a_perp + factor * margin * np.linalg.norm(a_perp) * np.outer(u, z)
    assert np.linalg.norm(a @ z) == pytest.approx(factor * margin * np.linalg.norm(a), rel=1e-6)
    c, d = rng.standard_normal(3), rng.standard_normal(2)
    x = constrained_step(a, c, b, d)
    assert (x is not None) is (factor > 1.0)
    if x is not None:  # a least squares of condition 5e6: compare what it minimizes
        ref = _svd_constrained(a, c, b, d)
        np.testing.assert_allclose(b @ x, d, rtol=0, atol=1e-12 * np.abs(ref).max())
        assert np.linalg.norm(a @ x - c) == pytest.approx(np.linalg.norm(a @ ref - c), rel=1e-12)
