"""The closed-form projector: projector identities, brute-force lexicographic optima, damping."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import diffik
import diffik.hqp.projector

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)


def _low_rank(rng: np.random.Generator, m: int, n: int, rank: int) -> np.ndarray:
    return rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))


def _random_levels(seed: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], int]:
    """Levels of random sizes and ranks, some rows in the span of higher levels."""
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(2, 8))
    levels: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(int(rng.integers(1, 5))):
        m = int(rng.integers(1, 5))
        a = _low_rank(rng, m, nv, int(rng.integers(0, min(m, nv) + 1)))
        if levels and rng.random() < 0.4:  # depend on a higher level
            higher = levels[int(rng.integers(len(levels)))][0]
            a = a + rng.normal(size=(m, higher.shape[0])) @ higher
        levels.append((a, rng.normal(size=m)))
    return levels, nv


def _brute_force(levels: list[tuple[np.ndarray, np.ndarray]], nv: int) -> np.ndarray:
    """Lexicographic least squares by explicit null-space bases, then minimum norm.

    Level k minimizes |A_k (x + Z y) - b_k| over y, where x + Z y (Z an orthonormal
    basis) is the set of optima of the levels above; Z shrinks to Z N(A_k Z).
    """
    x, basis = np.zeros(nv), np.eye(nv)
    for a, b in levels:
        if basis.shape[1] == 0:
            break
        reduced = a @ basis
        smax = float(np.linalg.norm(reduced, 2))
        tol = 1e-9 * max(1.0, float(np.linalg.norm(a)))
        if smax <= tol:
            continue
        y = np.linalg.lstsq(reduced, b - a @ x, rcond=float(tol / smax))[0]
        x = x + basis @ y
        basis = basis @ scipy.linalg.null_space(reduced, rcond=tol / smax)
    return x - basis @ (basis.T @ x)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(SEEDS)
def test_recursion_equals_brute_force_lexicographic_least_squares(seed: int) -> None:
    levels, nv = _random_levels(seed)
    dq, proj = diffik.task_priority(levels)
    expected = _brute_force(levels, nv)
    scale = 1.0 + float(np.linalg.norm(expected))
    np.testing.assert_allclose(dq, expected, atol=1e-7 * scale)
    # Each level's residual is the brute force's (the lexicographic optimum).
    for a, b in levels:
        assert abs(np.linalg.norm(a @ dq - b) - np.linalg.norm(a @ expected - b)) < 1e-7 * scale
    # The projector: symmetric, idempotent, annihilated by every level.
    np.testing.assert_allclose(proj, proj.T, atol=1e-10)
    np.testing.assert_allclose(proj @ proj, proj, atol=1e-9)
    for a, _ in levels:
        np.testing.assert_allclose(a @ proj, 0.0, atol=1e-8 * (1.0 + float(np.linalg.norm(a))))


@settings(derandomize=True, max_examples=200, deadline=None)
@given(SEEDS)
def test_projector_identities_on_rank_deficient_jacobians(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(1, 8))
    m = int(rng.integers(1, 5))
    rank = int(rng.integers(0, min(m, nv) + 1))
    jac = _low_rank(rng, m, nv, rank)
    _, proj = diffik.task_priority([(jac, np.zeros(m))])
    np.testing.assert_allclose(jac @ proj, 0.0, atol=1e-9 * (1.0 + float(np.linalg.norm(jac))))
    np.testing.assert_allclose(proj, proj.T, atol=1e-12)
    np.testing.assert_allclose(proj @ proj, proj, atol=1e-10)
    assert round(float(np.trace(proj))) == nv - rank
    # The seed's N (N^T N)^-1 N^T and I - J+ J are the same projector.
    np.testing.assert_allclose(diffik.nullspace_projector(jac), proj, atol=1e-9)
    np.testing.assert_allclose(
        np.eye(nv) - diffik.pinv(jac) @ jac, diffik.nullspace_projector(jac), atol=1e-9
    )


def test_singular_planar_jacobians() -> None:
    # The seed's start q = 0 (rank 1), the folded arm (rank 1) and the zero matrix.
    for jac in (
        diffik.planar_jacobian([5.0, 4.0, 3.0], [0.0, 0.0, 0.0]),
        diffik.planar_jacobian([5.0, 4.0, 3.0], [0.3, np.pi, 0.0]),
        np.zeros((2, 3)),
    ):
        rank = np.linalg.matrix_rank(jac)
        dx = np.array([1.0, 2.0])
        dq, proj = diffik.task_priority([(jac, dx)])
        assert round(float(np.trace(proj))) == 3 - rank
        np.testing.assert_allclose(jac @ proj, 0.0, atol=1e-12)
        # Least squares: the residual is orthogonal to the range of J; dq has no null part.
        np.testing.assert_allclose(jac.T @ (jac @ dq - dx), 0.0, atol=1e-10)
        np.testing.assert_allclose(proj @ dq, 0.0, atol=1e-12)
        np.testing.assert_allclose(diffik.nullspace_projector(jac), proj, atol=1e-12)


def test_a_level_in_the_span_of_higher_ones_changes_nothing() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 4)), rng.normal(size=2)
    alone, proj_alone = diffik.task_priority([(a, b)])
    both, proj_both = diffik.task_priority([(a, b), (rng.normal(size=(3, 2)) @ a, np.ones(3))])
    np.testing.assert_allclose(both, alone, atol=1e-12)
    np.testing.assert_allclose(proj_both, proj_alone, atol=1e-12)


@settings(derandomize=True, max_examples=100, deadline=None)
@given(SEEDS)
def test_seed_form_is_the_two_level_recursion(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(3, 8))
    jac = _low_rank(rng, 2, nv, int(rng.integers(1, 3)))
    dx, e = rng.normal(size=2), rng.normal(size=nv)
    mask = rng.integers(0, 2, size=nv).astype(float)
    alpha, beta = rng.uniform(0.1, 1.0, size=2)
    seed_form = diffik.gradient_projection(jac, dx, mask * e, alpha, beta)
    recursive, _ = diffik.task_priority([(jac, alpha * dx), (np.eye(nv), beta * mask * e)])
    np.testing.assert_allclose(seed_form, recursive, atol=1e-10)
    # The seed's own arithmetic: numpy pinv and N (N^T N)^-1 N^T.
    null = scipy.linalg.null_space(jac)
    literal = alpha * np.linalg.pinv(jac) @ dx + beta * (
        null @ np.linalg.inv(null.T @ null) @ null.T @ (mask * e)
    )
    np.testing.assert_allclose(seed_form, literal, atol=1e-10)


def test_masked_tracking_differs_from_the_seed_form_unless_all_joints_count() -> None:
    jac = diffik.planar_jacobian([5.0, 4.0, 3.0], [0.3, 0.8, -0.4])
    dx, e = np.array([0.2, -0.1]), np.array([0.5, -1.0, 0.7])
    for mask, differ in ((np.array([0.0, 1.0, 0.0]), True), (np.ones(3), False)):
        m = np.diag(mask)
        seed_form, _ = diffik.task_priority([(jac, dx), (np.eye(3), m @ e)])
        masked, _ = diffik.task_priority([(jac, dx), (m, m @ e)])
        # Both keep level 1 exact.
        np.testing.assert_allclose(jac @ seed_form, dx, atol=1e-12)
        np.testing.assert_allclose(jac @ masked, dx, atol=1e-12)
        # The masked form tracks the masked joints at least as well (its own optimum).
        assert np.linalg.norm(m @ masked - m @ e) <= np.linalg.norm(m @ seed_form - m @ e) + 1e-12
        assert (np.linalg.norm(masked - seed_form) > 1e-3) == differ


def test_damped_step_is_bounded_at_and_near_a_singularity() -> None:
    links = [5.0, 4.0, 3.0]
    dx = np.array([1.0, 0.0])  # along the stretched arm: the direction it cannot move
    for q in ([0.0, 1e-7, -1e-7], [0.0, 0.0, 0.0]):
        jac = diffik.planar_jacobian(links, q)
        for damping in (0.1, 1.0):
            dq, _ = diffik.task_priority([(jac, dx)], damping=damping)
            # sigma / (sigma^2 + l^2) <= 1 / (2 l)
            assert np.linalg.norm(dq) <= np.linalg.norm(dx) / (2 * damping) + 1e-12
    undamped, _ = diffik.task_priority([(diffik.planar_jacobian(links, [0.0, 1e-7, -1e-7]), dx)])
    assert np.linalg.norm(undamped) > 1e5  # what the damping prevents


def test_damped_approaches_undamped_as_damping_vanishes() -> None:
    rng = np.random.default_rng(5)
    jac = diffik.planar_jacobian([5.0, 4.0, 3.0], [0.3, 0.8, -0.4])
    levels = [(jac, rng.normal(size=2)), (np.eye(3), rng.normal(size=3))]
    exact, proj = diffik.task_priority(levels)
    gaps = [
        np.linalg.norm(diffik.task_priority(levels, damping=d)[0] - exact) for d in (1e-1, 1e-2)
    ]
    # The damped inverse differs by O(l^2): a tenth of the damping, a hundredth of the gap.
    assert gaps[1] < 0.02 * gaps[0] and gaps[1] < 1e-3
    # The damped pseudo-inverse in closed form for a full-row-rank matrix.
    lam = 0.3
    np.testing.assert_allclose(
        diffik.pinv(jac, damping=lam), jac.T @ np.linalg.inv(jac @ jac.T + lam**2 * np.eye(2))
    )
    np.testing.assert_allclose(diffik.task_priority(levels, damping=lam)[1], proj, atol=1e-12)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: diffik.task_priority([]), r"levels is empty"),
        (lambda: diffik.task_priority([(np.eye(2), np.ones(3))]), r"level 1: b must have shape"),
        (
            lambda: diffik.task_priority([(np.eye(2), np.ones(2)), (np.eye(3), np.ones(3))]),
            r"level 2: A must have shape \(m, 2\), got \(3, 3\)",
        ),
        (
            lambda: diffik.task_priority([(np.eye(2), [np.nan, 0.0])]),  # type: ignore[list-item]
            r"level 1: b must be finite",
        ),
        (
            lambda: diffik.task_priority([(np.eye(2),)]),  # type: ignore[list-item]
            r"level 1 must be a pair \(A, b\)",
        ),
        (lambda: diffik.task_priority([(np.eye(2), np.ones(2))], damping=-1), r"damping must be"),
        (lambda: diffik.pinv(np.ones(3)), r"x must be 2-D \(m, n\), got shape \(3,\)"),
        (lambda: diffik.pinv(np.full((2, 2), np.inf)), r"x must be finite"),
        (lambda: diffik.gradient_projection(np.eye(2), np.ones(3), np.ones(2)), r"dx must have"),
    ],
)
def test_bad_input_is_named(call: Callable[[], object], message: str) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        call()


def test_projected_condition_measures_near_dependence() -> None:
    eye = np.eye(3)
    # Orthogonal levels: perfectly conditioned.
    assert (
        diffik.hqp.projector.projected_condition(
            [(eye[:1], np.zeros(1)), (eye[1:], np.zeros(2))], 3
        )
        == 1.0
    )
    # Level 2 = row 0 + eps row 1: inside level 1's span up to eps, so A_2 P_1 has
    # sigma = eps against |A_2| ~ 1: condition ~ 1 / eps.
    eps = 1e-3
    a2 = (eye[0] + eps * eye[1])[None, :]
    cond = diffik.hqp.projector.projected_condition([(eye[:1], np.zeros(1)), (a2, np.zeros(1))], 3)
    np.testing.assert_allclose(cond, np.sqrt(1 + eps**2) / eps, rtol=1e-9)
    # Exactly dependent: no freedom at level 2, not an infinite condition.
    assert (
        diffik.hqp.projector.projected_condition([(eye[:1], np.zeros(1)), (eye[:1], np.ones(1))], 3)
        == 1.0
    )
