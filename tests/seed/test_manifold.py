"""The self-motion manifold: the seed's sweep reproduced, tight sweeps, continuation, figures."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import diffik
from diffik.seed import reference as seed
from diffik.viz.seed_figures import PROJECTIONS, plot_manifold, save_manifold_figures

LINKS = [5.0, 4.0, 3.0]
TARGET = [3.0, 3.0]

# The seed's figures for its second experiment (diffik.seed.reference).
SEED_FIRST_POINT = list(seed.EXP2_FIRST_POINT)
SEED_TOTAL_ITERATIONS = seed.EXP2_TOTAL_ITERATIONS
SEED_ITERATIONS_RANGE = seed.EXP2_ITERATIONS_RANGE
SEED_MEDIAN_ITERATIONS = seed.EXP2_MEDIAN_ITERATIONS
SEED_MAX_TIP_ERROR = seed.EXP2_MAX_TIP_ERROR
SEED_WITHIN_1E3 = seed.EXP2_WITHIN_1E3
SEED_WORST_JOINT_ERROR = seed.EXP2_WORST_JOINT_ERROR


@pytest.fixture(scope="module")
def seed_sweep() -> diffik.ManifoldResult:
    return diffik.sweep_manifold(LINKS, TARGET)


@pytest.fixture(scope="module")
def tight_sweep() -> diffik.ManifoldResult:
    return diffik.sweep_manifold(LINKS, TARGET, settings=diffik.TIGHT_SETTINGS)


@pytest.fixture(scope="module")
def curve() -> diffik.ManifoldResult:
    return diffik.trace_manifold(LINKS, TARGET, step=0.02)


def test_seed_sweep_reproduces_the_seed(seed_sweep: diffik.ManifoldResult) -> None:
    assert seed_sweep.points.shape == (100, 3)
    np.testing.assert_allclose(seed_sweep.points[0], SEED_FIRST_POINT, atol=1e-4)
    assert int(seed_sweep.iterations.sum()) == SEED_TOTAL_ITERATIONS
    assert (seed_sweep.iterations.min(), seed_sweep.iterations.max()) == SEED_ITERATIONS_RANGE
    assert np.median(seed_sweep.iterations) == SEED_MEDIAN_ITERATIONS
    assert seed_sweep.max_task_error < SEED_MAX_TIP_ERROR
    # The seed's stopping rule does not check the secondary task.
    joint_error = np.abs(diffik.wrap_angle(seed_sweep.points[:, 2] - seed_sweep.targets))
    assert int(np.sum(joint_error < 1e-3)) == SEED_WITHIN_1E3
    assert joint_error.max() == pytest.approx(SEED_WORST_JOINT_ERROR, abs=1e-4)
    assert seed_sweep.targets is not None
    np.testing.assert_allclose(seed_sweep.targets, np.linspace(-np.pi, np.pi, 100))
    assert np.all(seed_sweep.points > -np.pi) and np.all(seed_sweep.points <= np.pi)


def test_sweep_starts_from_experiment_one(seed_sweep: diffik.ManifoldResult) -> None:
    start = diffik.solve_position_ik(LINKS, TARGET).q
    explicit = diffik.sweep_manifold(LINKS, TARGET, points=3, start=start)
    np.testing.assert_allclose(explicit.points[0], seed_sweep.points[0], atol=1e-12)


def test_tight_sweep_is_on_the_manifold(tight_sweep: diffik.ManifoldResult) -> None:
    assert tight_sweep.max_task_error < 1e-9
    tips = diffik.planar_fk(LINKS, tight_sweep.points)
    assert np.abs(tips - TARGET).max() < 1e-9
    joint_error = np.abs(diffik.wrap_angle(tight_sweep.points[:, 2] - tight_sweep.targets))
    assert joint_error.max() < 1e-6
    # -pi and pi are the same angle: the sweep comes back to its first point.
    assert tight_sweep.closed
    assert diffik.torus_distance(tight_sweep.points[0], tight_sweep.points[-1]) < 1e-6


def test_continuation_closes_on_the_torus(curve: diffik.ManifoldResult) -> None:
    assert curve.closed and curve.reason.startswith("closed")
    assert curve.max_task_error < 1e-12
    assert np.abs(diffik.planar_fk(LINKS, curve.unwrapped) - TARGET).max() < 1e-11
    # Consecutive points, the closing pair included, are one step apart at most.
    steps = curve.steps
    assert steps.max() <= 0.02 * 1.05 and np.median(steps) == pytest.approx(0.02, rel=0.05)
    # q3 turns once, q1 and q2 come back: the curve is a graph over q3.
    np.testing.assert_array_equal(curve.winding, [0, 0, 1])
    # Tangent steps: q_{k+1} - q_k lies in null(J) to second order.
    for q, q_next in zip(curve.unwrapped[:-1:20], curve.unwrapped[1::20], strict=True):
        move = q_next - q
        jac = diffik.planar_jacobian(LINKS, q)
        assert np.linalg.norm(jac @ move) < 0.02 * np.linalg.norm(move) * np.linalg.norm(jac)


def test_continuation_and_sweep_draw_the_same_curve(
    curve: diffik.ManifoldResult, tight_sweep: diffik.ManifoldResult
) -> None:
    # Every sweep point lies within the chord error of the continuation polyline.
    distances = np.array(
        [diffik.torus_distance(curve.points, point).min() for point in tight_sweep.points]
    )
    assert distances.max() < 0.02
    # Both lengths are of the same closed curve (the sweep's chords are a little shorter).
    assert tight_sweep.arc_length == pytest.approx(curve.arc_length, rel=2e-3)
    assert tight_sweep.arc_length <= curve.arc_length


def test_resampled_curve_is_evenly_spaced(curve: diffik.ManifoldResult) -> None:
    sampled = diffik.trace_manifold(LINKS, TARGET, step=0.02, points=50)
    assert sampled.points.shape == (50, 3) and sampled.closed
    assert sampled.max_task_error < 1e-12
    spacing = sampled.arc_length / 50
    np.testing.assert_allclose(sampled.steps, spacing, rtol=0.02)
    assert sampled.arc_length == pytest.approx(curve.arc_length, rel=1e-3)


def test_the_elbow_flipped_branch_is_another_closed_curve(curve: diffik.ManifoldResult) -> None:
    # At fixed q3, links 2-3 are one rigid link 4 + 3 e^{i q3} = L e^{i phi}: a two-link arm
    # (5, L) with elbow angle gamma = q2 + phi. Its other elbow is -gamma, with link 1
    # turned by 2 arg(5 + L e^{i gamma}) so that the tip stays put.
    q = curve.unwrapped[0]
    rigid = 4.0 + 3.0 * np.exp(1j * q[2])
    gamma = q[1] + np.angle(rigid)
    other_start = np.array(
        [
            q[0] + 2 * np.angle(5.0 + abs(rigid) * np.exp(1j * gamma)),
            -q[1] - 2 * np.angle(rigid),
            q[2],
        ]
    )
    np.testing.assert_allclose(diffik.planar_fk(LINKS, other_start), TARGET, atol=1e-12)
    other = diffik.trace_manifold(LINKS, TARGET, start=other_start)
    assert other.closed and other.max_task_error < 1e-12
    # Disjoint from the first branch, and as long (the two are mirror images).
    assert min(diffik.torus_distance(curve.points, p).min() for p in other.points) > 0.5
    assert other.arc_length == pytest.approx(curve.arc_length, rel=1e-6)
    np.testing.assert_array_equal(other.winding, [0, 0, 1])


def test_csv_has_the_points(tmp_path: Path, curve: diffik.ManifoldResult) -> None:
    path = curve.write_csv(tmp_path / "curve.csv")
    with path.open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["q1", "q2", "q3", "tip_error"]
    values = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(values[:, :3], curve.points)
    np.testing.assert_array_equal(values[:, 3], curve.tip_errors)


def test_figures_are_labelled_with_what_they_plot(
    tmp_path: Path, seed_sweep: diffik.ManifoldResult
) -> None:
    fig3d, fig2d = plot_manifold(seed_sweep)
    (ax3d,) = fig3d.axes
    assert (ax3d.get_xlabel(), ax3d.get_ylabel()) == ("q1 [rad]", "q2 [rad]")
    assert ax3d.get_zlabel() == "q3 [rad]"  # type: ignore[attr-defined]
    assert len(fig2d.axes) == 3
    for ax, (i, j) in zip(fig2d.axes, PROJECTIONS, strict=True):
        assert ax.get_xlabel() == f"q{i + 1} [rad]" and ax.get_ylabel() == f"q{j + 1} [rad]"
        scatter = ax.collections[0]
        np.testing.assert_allclose(scatter.get_offsets(), seed_sweep.points[:, [i, j]])  # type: ignore[arg-type]
    assert [(i, j) for i, j in PROJECTIONS] == [(0, 1), (0, 2), (1, 2)]
    written = save_manifold_figures(seed_sweep, tmp_path / "out")
    assert [p.name for p in written] == [
        "manifold_3d.png",
        "manifold_projections.png",
        "manifold.csv",
    ]
    for path in written[:2]:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_wrap_angle_convention() -> None:
    np.testing.assert_allclose(
        diffik.wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi / 2, -0.5, 7.0])),
        [np.pi, np.pi, -np.pi / 2, -0.5, 7.0 - 2 * np.pi],
    )
    assert diffik.torus_distance(np.array([3.1, 0.0]), np.array([-3.1, 0.0])) == pytest.approx(
        2 * np.pi - 6.2
    )


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: diffik.trace_manifold([2.0] * 7, TARGET), r"continuation needs a 3-link arm"),
        (lambda: diffik.trace_manifold(LINKS, [20.0, 0.0]), r"target \[20.0, 0.0\] is unreachable"),
        (lambda: diffik.trace_manifold(LINKS, TARGET, step=0.0), r"step must be positive"),
        (lambda: diffik.trace_manifold(LINKS, TARGET, points=1), r"points must be an integer >= 2"),
        (
            lambda: diffik.sweep_manifold(LINKS, TARGET, joint=3),
            r"joint must be an index in \[0, 2\]",
        ),
        (lambda: diffik.sweep_manifold(LINKS, TARGET, points=1), r"points must be an integer >= 2"),
        (lambda: diffik.sweep_manifold(LINKS, [np.nan, 0.0]), r"target must be finite"),
    ],
)
def test_bad_input_is_named(call: Callable[[], object], message: str) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        call()
