"""Position-level IK: the seed's first experiment reproduced, termination, recovery, inputs."""

from __future__ import annotations

import dataclasses
import json
from typing import Literal

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import diffik
from diffik.seed import reference as seed
from diffik.seed.position_ik import SEED_SETTINGS, TIGHT_SETTINGS

LINKS = [5.0, 4.0, 3.0]

# The seed's figures (diffik.seed.reference).
SEED_Q = list(seed.EXP1_Q)
SEED_TIP = list(seed.EXP1_TIP)
SEED_TRACE_HEAD = list(seed.EXP1_TRACE_HEAD)
#: The exact fixed point: the minimum-norm joints that reach (3, 3).
MIN_NORM_Q = list(seed.FIXED_POINT)
MIN_NORM_Q2 = seed.FIXED_POINT_NORM2


def _seed_i_kine_null(
    links: list[float],
    joints: np.ndarray,
    target: np.ndarray,
    q_des: np.ndarray,
    mask: np.ndarray,
    cap: int,
) -> tuple[np.ndarray, list[float], bool]:
    """The seed's ``i_kine_null`` transcribed (column vectors, its loops), with a cap.

    Its sympy Jacobian is replaced by the derivative written out: d x / d q_i is
    ``-sum_{k >= i} l_k sin(q_1 + ... + q_k)``, d y / d q_i the same with cos.
    """

    def f_kine(q: np.ndarray) -> np.ndarray:
        x = y = total = 0.0
        for length, angle in zip(links, q.flatten().tolist(), strict=True):
            total += angle
            x += length * np.cos(total)
            y += length * np.sin(total)
        return np.array([[x], [y]])

    def jacobian(q: np.ndarray) -> np.ndarray:
        angles = np.cumsum(q.flatten())
        jac = np.zeros((2, len(links)))
        for i in range(len(links)):
            jac[0, i] = -sum(links[k] * np.sin(angles[k]) for k in range(i, len(links)))
            jac[1, i] = sum(links[k] * np.cos(angles[k]) for k in range(i, len(links)))
        return jac

    current_q = joints.copy()
    e_trace: list[float] = []
    for _ in range(cap):
        delta_x = target - f_kine(current_q)
        delta_x_norm = np.linalg.norm(delta_x)
        e_trace.append(float(delta_x_norm))
        if delta_x_norm > 2:
            delta_x /= delta_x_norm / 2
        q_err = np.multiply(q_des - current_q, mask)
        jac = jacobian(current_q)
        jac_null = scipy.linalg.null_space(jac)
        null_project = jac_null @ np.linalg.inv(jac_null.T @ jac_null) @ jac_null.T
        delta_q = 0.8 * np.linalg.pinv(jac) @ delta_x + 0.8 * (null_project @ q_err)
        current_q += delta_q
        if delta_x_norm < 0.001 and np.linalg.norm(delta_q) < 0.001:
            return current_q, e_trace, True
    return current_q, e_trace, False


def _column(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=float).reshape(-1, 1)


def test_seed_experiment_one_is_reproduced() -> None:
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0])
    assert result.converged and result.reason == "converged"
    assert result.iterations == 18 == len(result.error_trace)
    np.testing.assert_allclose(result.q, SEED_Q, rtol=0, atol=1e-6)
    np.testing.assert_allclose(result.tip, SEED_TIP, rtol=0, atol=1e-6)
    assert result.error == pytest.approx(4.07e-5, abs=5e-8)
    np.testing.assert_allclose(result.error_trace[:6], SEED_TRACE_HEAD, rtol=0, atol=5e-5)
    assert result.error_trace[0] == pytest.approx(np.sqrt(90.0), abs=1e-12)  # |(3,3) - (12,0)|
    # The whole trace equals the seed's own loop to 1e-9.
    q, trace, done = _seed_i_kine_null(
        LINKS, _column([0, 0, 0]), _column([3, 3]), _column([0, 0, 0]), _column([1, 1, 1]), 100
    )
    assert done and len(trace) == 18
    np.testing.assert_allclose(result.error_trace, trace, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.q, q.ravel(), rtol=0, atol=1e-9)


def test_tight_settings_reach_the_minimum_norm_fixed_point() -> None:
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0], settings=TIGHT_SETTINGS)
    assert result.converged and result.error < TIGHT_SETTINGS.tip_tol
    np.testing.assert_allclose(result.q, MIN_NORM_Q, rtol=0, atol=2e-10)
    assert float(result.q @ result.q) == pytest.approx(MIN_NORM_Q2, abs=1e-9)
    # Stationarity: the gradient q of |q|^2 / 2 lies in the row space of J.
    jac = diffik.planar_jacobian(LINKS, result.q)
    residual = result.q - jac.T @ np.linalg.lstsq(jac.T, result.q, rcond=None)[0]
    assert np.linalg.norm(residual) < 1e-9 and result.secondary_error < 1e-9


def test_unreachable_target_ends_at_the_closest_point() -> None:
    seed_start = _column(SEED_Q)
    # The seed's loop never meets its stopping rule from experiment 1's result.
    _, trace, done = _seed_i_kine_null(
        LINKS, seed_start, _column([20, 0]), _column([0, 0, 0]), _column([1, 1, 1]), 200
    )
    assert not done and min(trace) > 8.0 and max(trace[20:]) > 15.0
    for start in ([0.0, 0.0, 0.0], SEED_Q, [0.1, 0.1, 0.1], [1.0, -1.0, 0.5], [3.0, -2.0, 1.0]):
        result = diffik.solve_position_ik(LINKS, [20.0, 0.0], start=start)
        assert not result.converged
        assert result.iterations <= SEED_SETTINGS.max_iterations
        assert result.reason.startswith("stalled: target unreachable")
        assert result.reason.endswith("closest point returned")
        assert np.linalg.norm(result.tip - [12.0, 0.0]) < 1e-3
        assert result.error == pytest.approx(8.0, abs=1e-3)


def test_target_behind_the_stretched_arm() -> None:
    # At q = 0 the tip is at the farthest point from (-13, 0): a maximum, J^T dx = 0.
    result = diffik.solve_position_ik(LINKS, [-13.0, 0.0])
    assert not result.converged and result.reason.endswith("closest point returned")
    np.testing.assert_allclose(result.tip, [-12.0, 0.0], atol=1e-6)
    assert len(result.error_trace) == result.iterations <= SEED_SETTINGS.max_iterations


@settings(derandomize=True, max_examples=25, deadline=None)
@given(
    st.floats(-np.pi, np.pi),
    st.floats(12.5, 30.0),
    st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3),
)
def test_any_unreachable_target_ends_at_its_closest_point(
    angle: float, distance: float, start: list[float]
) -> None:
    target = distance * np.array([np.cos(angle), np.sin(angle)])
    result = diffik.solve_position_ik(LINKS, target, start=start)
    assert not result.converged and "closest point returned" in result.reason
    np.testing.assert_allclose(result.tip, 12.0 * target / distance, atol=1e-6)


@settings(derandomize=True, max_examples=25, deadline=None)
@given(
    st.floats(-np.pi, np.pi),
    st.floats(0.5, 11.9),
    st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3),
)
def test_reachable_targets_converge_from_any_start(
    angle: float, distance: float, start: list[float]
) -> None:
    target = distance * np.array([np.cos(angle), np.sin(angle)])
    result = diffik.solve_position_ik(LINKS, target, start=start)
    assert result.converged, result.reason
    assert result.error < SEED_SETTINGS.tip_tol
    np.testing.assert_allclose(diffik.planar_fk(LINKS, result.q), result.tip, atol=1e-14)


def test_singular_saddle_is_detected_and_escaped() -> None:
    # At q = 0 the target (6, 0) lies along the arm: J^T dx = 0, no first-order move.
    stuck = diffik.solve_position_ik(LINKS, [6.0, 0.0], recover=False)
    assert not stuck.converged and stuck.iterations == 1
    assert stuck.reason.startswith("stalled: singular pose")
    np.testing.assert_array_equal(stuck.q, [0.0, 0.0, 0.0])
    assert stuck.error == pytest.approx(6.0, abs=1e-12)
    # The recovery leaves the saddle along the null space and converges.
    result = diffik.solve_position_ik(LINKS, [6.0, 0.0])
    assert result.converged and result.recovery_iteration == 1
    assert result.error < SEED_SETTINGS.tip_tol


def test_iteration_cap_returns_the_best_point_seen() -> None:
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0], max_iterations=5, recover=False)
    assert result.reason == "iteration cap" and result.iterations == 5
    assert not result.converged
    assert result.error <= result.error_trace.min() + 1e-12


def test_caller_arrays_are_not_mutated() -> None:
    start, q_des, mask = np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0])
    target = np.array([3.0, 3.0])
    copies = [a.copy() for a in (start, q_des, mask, target)]
    result = diffik.solve_position_ik(LINKS, target, q_des, mask, start)
    for array, copy in zip((start, q_des, mask, target), copies, strict=True):
        np.testing.assert_array_equal(array, copy)
    result.q[0] = 99.0  # the result owns its arrays
    np.testing.assert_array_equal(start, copies[0])


@pytest.mark.parametrize("secondary", ["seed", "masked"])
def test_one_masked_joint_reaches_its_target_or_the_nearest_attainable(
    secondary: Literal["seed", "masked"],
) -> None:
    mask = [0.0, 1.0, 0.0]
    tight = dataclasses.replace(TIGHT_SETTINGS, secondary=secondary)
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0], [0.0, 2.0, 0.0], mask, settings=tight)
    assert result.converged and result.error < 1e-11
    assert result.q[1] == pytest.approx(2.0, abs=1e-9)
    # q2 = 1 is not on the manifold of (3, 3): with q2 fixed the tip lies on circles of
    # radius 3 around 5 + 4 e^{i q2}, reaching |t| = 3 sqrt 2 only for cos q2 <= c below.
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0], [0.0, 1.0, 0.0], mask, settings=tight)
    nearest = np.arccos(((3.0 * np.sqrt(2.0) + 3.0) ** 2 - 41.0) / 40.0)
    assert result.converged and result.error < 1e-11
    assert result.q[1] == pytest.approx(nearest, abs=1e-8)
    assert np.all(np.abs(result.q) < 2 * np.pi)  # no runaway along the manifold


def test_damped_tip_step_still_converges() -> None:
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0], settings=TIGHT_SETTINGS, damping=0.5)
    assert result.converged
    np.testing.assert_allclose(result.q, MIN_NORM_Q, atol=1e-8)


def test_result_is_json_ready() -> None:
    result = diffik.solve_position_ik(LINKS, [3.0, 3.0])
    data = json.loads(json.dumps(result.to_dict()))
    assert data["iterations"] == 18 and data["converged"] is True
    np.testing.assert_allclose(data["q"], SEED_Q, atol=1e-6)
    assert len(data["error_trace"]) == 18 and data["recovery_iteration"] is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"target": [3.0]}, r"target must have 2 entries, got 1"),
        ({"target": [3.0, np.nan]}, r"target must be finite, got \[3.0, nan\]"),
        ({"start": [0.0, 0.0]}, r"start must have 3 entries, got 2"),
        ({"q_des": "abc"}, r"q_des must be 3 numbers, got 'abc'"),
        ({"mask": [1.0, -1.0, 1.0]}, r"mask must be >= 0, got \[1.0, -1.0, 1.0\]"),
        ({"alpha": 0.0}, r"alpha must be positive and finite, got 0.0"),
        ({"beta": np.inf}, r"beta must be finite and >= 0, got inf"),
        ({"max_iterations": 0}, r"max_iterations must be a positive integer, got 0"),
        ({"secondary": "other"}, r"secondary must be 'seed' or 'masked', got 'other'"),
        ({"gain": 1.0}, r"unknown settings \['gain'\]: expected some of \['alpha'"),
    ],
)
def test_bad_input_is_named(kwargs: dict, message: str) -> None:
    arguments = {"links": LINKS, "target": [3.0, 3.0], **kwargs}
    with pytest.raises(diffik.InvalidInput, match=message):
        diffik.solve_position_ik(**arguments)
