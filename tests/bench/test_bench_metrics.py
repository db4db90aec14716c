"""Benchmark metrics on hand-made data: times, residuals, leakage, violation, sgm."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diffik import InvalidInput
from diffik.bench import metrics


def test_step_time_stats_are_the_interpolated_order_statistics() -> None:
    # 1, 2, ..., 100 us: the p-th percentile with linear interpolation is 1 + 99 p / 100.
    times = np.arange(1.0, 101.0) * 1e-6
    stats = metrics.step_time_stats(times[::-1])
    assert stats.median == pytest.approx(50.5e-6, rel=1e-12)
    assert stats.p95 == pytest.approx(95.05e-6, rel=1e-12)
    assert stats.p99 == pytest.approx(99.01e-6, rel=1e-12)
    assert stats.mean == pytest.approx(50.5e-6, rel=1e-12)
    assert stats.count == 100


@pytest.mark.parametrize(
    ("times", "match"),
    [([], "non-empty"), ([1.0, math.nan], "finite"), ([1.0, -1.0], r"times must be >= 0")],
)
def test_step_time_stats_rejects_bad_times(times: list[float], match: str) -> None:
    with pytest.raises(InvalidInput, match=match):
        metrics.step_time_stats(times)


def test_level_residual_counts_equalities_and_violated_inequalities_only() -> None:
    a, b = np.array([[1.0, 0.0]]), np.array([1.0])
    c, d = np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([0.5, 10.0])
    # A dq - b = 2; C dq - d = (1, -11.5): only the first row is violated, by 1.
    assert metrics.level_residual(a, b, c, d, np.array([3.0, 1.5])) == pytest.approx(math.sqrt(5))
    # Both inequalities hold: only the equality counts.
    assert metrics.level_residual(a, b, c, d, np.array([1.0, 0.0])) == 0.0
    empty = np.zeros((0, 2)), np.zeros(0)
    assert metrics.level_residual(*empty, c, d, np.array([0.0, 2.5])) == pytest.approx(2.0)


def test_violation_is_the_largest_excess_of_the_hard_rows() -> None:
    g, h = np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([1.0, 2.0])
    assert metrics.violation(g, h, np.array([1.25, 2.5])) == pytest.approx(0.5)
    assert metrics.violation(g, h, np.array([1.0, -3.0])) == 0.0
    assert metrics.violation(np.zeros((0, 2)), np.zeros(0), np.array([9.0, 9.0])) == 0.0


def test_leakage_is_the_worst_excess_of_level_one_over_alone() -> None:
    assert metrics.leakage([1.0, 2.001, 0.5], [1.0, 2.0, 0.5]) == pytest.approx(1e-3)
    # A method whose "alone" solve is worse than with the lower levels does not leak.
    assert metrics.leakage([1.0, 1.0], [1.5, 1.25]) == 0.0
    with pytest.raises(InvalidInput, match="same length, got 2 and 1"):
        metrics.leakage([1.0, 1.0], [1.0])


def test_steps_to_converge_uses_the_seed_rule() -> None:
    errors = [1.0, 0.1, 1e-4, 1e-5]
    steps = [1.0, 1.0, 1e-2, 1e-4]
    assert metrics.steps_to_converge(errors, steps) == 4
    assert metrics.steps_to_converge(errors) == 3
    assert metrics.steps_to_converge([1.0, 0.5]) is None
    with pytest.raises(InvalidInput, match="same length"):
        metrics.steps_to_converge(errors, steps[:2])


def test_shifted_geometric_mean_by_hand() -> None:
    # exp(mean(log(1 + 1), log(4 + 1))) - 1 = sqrt(10) - 1.
    assert metrics.shifted_geometric_mean([1.0, 4.0], 1.0) == pytest.approx(math.sqrt(10) - 1)
    with pytest.raises(InvalidInput, match="shift must be positive"):
        metrics.shifted_geometric_mean([1.0], 0.0)
    with pytest.raises(InvalidInput, match=r"values must be >= 0"):
        metrics.shifted_geometric_mean([1.0, -2.0], 1.0)


values = st.lists(st.floats(0.0, 1e6), min_size=1, max_size=20)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(values, st.floats(1e-3, 1e3), st.floats(1e-3, 1e3))
def test_shifted_geometric_mean_is_a_scale_equivariant_mean(
    xs: list[float], shift: float, scale: float
) -> None:
    m = metrics.shifted_geometric_mean(xs, shift)
    tol = 1e-9 * (max(xs) + shift)
    assert min(xs) - tol <= m <= max(xs) + tol
    assert m <= float(np.mean(xs)) + tol  # AM-GM on the shifted values
    scaled = metrics.shifted_geometric_mean([scale * x for x in xs], scale * shift)
    assert scaled == pytest.approx(scale * m, rel=1e-9, abs=1e-9 * scale * shift)


def test_normalized_sgm_puts_the_best_at_one() -> None:
    table = {"fast": [10.0, 20.0], "slow": [40.0, 80.0]}
    out = metrics.normalized_sgm(table, shift=1e-12)
    assert out["fast"] == 1.0
    # With a negligible shift the sgm is the geometric mean: sqrt(3200) / sqrt(200) = 4.
    assert out["slow"] == pytest.approx(4.0, rel=1e-9)
    with pytest.raises(InvalidInput, match="same number of values"):
        metrics.normalized_sgm({"a": [1.0], "b": [1.0, 2.0]}, 1.0)
    with pytest.raises(InvalidInput, match="table is empty"):
        metrics.normalized_sgm({}, 1.0)
