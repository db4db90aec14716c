"""Planar kinematics in closed form: against MuJoCo, finite differences and hand values."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import pytest
from matplotlib.figure import Figure

import diffik
import diffik.seed.planar
from diffik.viz.seed_figures import plot_arm
from tests.helpers.fd import fd_jacobian

SEED_LINKS = [5.0, 4.0, 3.0]


def _mujoco_tip(model: mujoco.MjModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, model.site("tip").id)
    return data.site("tip").xpos.copy(), jacp


@pytest.mark.parametrize("scene", ["planar3", "planar7"])
def test_tip_and_jacobian_equal_mujoco(scene: str) -> None:
    model = diffik.load_scene(scene)
    links = diffik.planar_links(model)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, model.nq)
        xpos, jacp = _mujoco_tip(model, q)
        np.testing.assert_allclose(diffik.planar_fk(links, q), xpos[:2], rtol=0, atol=1e-10)
        np.testing.assert_allclose(diffik.planar_jacobian(links, q), jacp[:2], rtol=0, atol=1e-10)
        # The arm stays in its plane: no z motion.
        assert abs(xpos[2]) < 1e-12 and np.abs(jacp[2]).max() < 1e-12


@pytest.mark.parametrize("links", [SEED_LINKS, [2.0, 2.0, 2.0, 2.0, 1.5, 1.5, 1.0], [0.3]])
def test_jacobian_matches_central_differences(links: list[float]) -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(-4.0, 4.0, len(links))
        numeric = fd_jacobian(lambda x: diffik.planar_fk(links, x), q)
        np.testing.assert_allclose(
            diffik.planar_jacobian(links, q), numeric, atol=1e-7 * sum(links)
        )


def test_hand_values() -> None:
    np.testing.assert_allclose(diffik.planar_fk(SEED_LINKS, [0, 0, 0]), [12.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(
        diffik.planar_fk(SEED_LINKS, [math.pi / 2, 0, 0]), [0.0, 12.0], atol=1e-14
    )
    # Elbow folded back: 5 - 4 + 3 along x.
    np.testing.assert_allclose(
        diffik.planar_fk(SEED_LINKS, [0, math.pi, math.pi]), [4.0, 0.0], atol=1e-14
    )
    # At q = 0 the Jacobian has rank 1: only y moves, at 12, 7 and 3 m/rad.
    np.testing.assert_allclose(
        diffik.planar_jacobian(SEED_LINKS, [0, 0, 0]), [[0, 0, 0], [12, 7, 3]], atol=1e-15
    )


def test_batches_equal_one_pose_at_a_time() -> None:
    q = np.random.default_rng(1).normal(size=(4, 5, 3))
    tips = diffik.planar_fk(SEED_LINKS, q)
    jacs = diffik.planar_jacobian(SEED_LINKS, q)
    joints = diffik.planar_joint_positions(SEED_LINKS, q)
    assert tips.shape == (4, 5, 2) and jacs.shape == (4, 5, 2, 3) and joints.shape == (4, 5, 4, 2)
    for i in range(4):
        for j in range(5):
            np.testing.assert_allclose(tips[i, j], diffik.planar_fk(SEED_LINKS, q[i, j]))
            np.testing.assert_allclose(jacs[i, j], diffik.planar_jacobian(SEED_LINKS, q[i, j]))


def test_joint_positions_chain_the_links() -> None:
    q = np.array([0.3, -1.2, 2.0])
    joints = diffik.planar_joint_positions(SEED_LINKS, q)
    np.testing.assert_array_equal(joints[0], [0.0, 0.0])
    np.testing.assert_allclose(joints[-1], diffik.planar_fk(SEED_LINKS, q), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(np.diff(joints, axis=0), axis=1), SEED_LINKS)
    # Link 2 points along q1 + q2.
    direction = (joints[2] - joints[1]) / 4.0
    np.testing.assert_allclose(direction, [math.cos(-0.9), math.sin(-0.9)], atol=1e-14)


def test_reach_and_closest_point() -> None:
    assert diffik.planar_reach(SEED_LINKS) == (0.0, 12.0)
    assert diffik.planar_reach([5.0, 1.0, 1.0]) == (3.0, 7.0)
    np.testing.assert_allclose(diffik.closest_reachable(SEED_LINKS, np.array([20.0, 0.0])), [12, 0])
    np.testing.assert_allclose(diffik.closest_reachable(SEED_LINKS, np.array([3.0, 3.0])), [3, 3])
    np.testing.assert_allclose(
        diffik.closest_reachable([5.0, 1.0, 1.0], np.array([0.0, 1.0])), [0.0, 3.0]
    )


@pytest.mark.parametrize(
    ("links", "q", "message"),
    [
        ([5.0, -4.0], [0.0, 0.0], r"links must be positive and finite \[m\], got \[5.0, -4.0\]"),
        ([], [], r"links must be a non-empty 1-D sequence"),
        ([5.0, 4.0], [0.0, 0.0, 0.0], r"q must have shape \(\.\.\., 2\) for a 2-link arm"),
        ([5.0, 4.0], [0.0, float("nan")], r"q must be finite, got \[0.0, nan\]"),
        ([5.0, 4.0], ["a", "b"], r"q must be an array of joint angles"),
    ],
)
def test_bad_input_is_named(links: list[float], q: list, message: str) -> None:
    for function in (diffik.planar_fk, diffik.planar_jacobian, diffik.planar_joint_positions):
        with pytest.raises(diffik.InvalidInput, match=message):
            function(links, q)


def test_plot_arm_draws_the_pose_and_the_target() -> None:
    fig = Figure()
    ax = fig.add_subplot()
    q = np.array([0.4, -0.7, 1.1])
    artists = plot_arm(ax, SEED_LINKS, q, target=[3.0, 3.0], color="k", label="pose")
    line = artists[0]
    theta = np.cumsum(q)
    xs = np.concatenate([[0.0], np.cumsum(np.multiply(SEED_LINKS, np.cos(theta)))])
    ys = np.concatenate([[0.0], np.cumsum(np.multiply(SEED_LINKS, np.sin(theta)))])
    np.testing.assert_allclose(line.get_xdata(), xs, atol=1e-14)  # type: ignore[attr-defined]
    np.testing.assert_allclose(line.get_ydata(), ys, atol=1e-14)  # type: ignore[attr-defined]
    assert line.get_label() == "pose" and line.get_color() == "k"  # type: ignore[attr-defined]
    cross = artists[-1]
    np.testing.assert_array_equal(cross.get_xydata(), [[3.0, 3.0]])  # type: ignore[attr-defined]
    assert ax.get_xlim() == pytest.approx((-12.6, 12.6))
    # Reusable: a second pose on the same axes adds a second line.
    plot_arm(ax, SEED_LINKS, np.zeros(3), alpha=0.3)
    assert len(ax.lines) == 3


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: diffik.seed.planar.closest_reachable([5, 4, 3], [np.nan, 0.0]),
            "target must be finite",
        ),
        (lambda: diffik.seed.planar.closest_reachable([5, 4, 3], [1.0, 2.0, 3.0]), r"shape \(2,\)"),
        (lambda: diffik.seed.planar.wrap_angle("x"), "q must be numbers"),
        (lambda: diffik.seed.planar.wrap_angle([np.inf]), "q must be finite"),
        (lambda: diffik.seed.planar.torus_distance([0.0, 1.0], [0.0]), "same last dimension"),
    ],
)
def test_planar_helpers_reject_bad_input(call: Any, message: str) -> None:
    with pytest.raises(diffik.InvalidInput, match=message):
        call()


def test_closest_reachable_projects_onto_the_annulus() -> None:
    # links 5, 4, 3: reach 12; the inner radius is 0 (5 < 4 + 3).
    np.testing.assert_allclose(
        diffik.seed.planar.closest_reachable([5, 4, 3], [20.0, 0.0]), [12, 0]
    )
    np.testing.assert_allclose(diffik.seed.planar.closest_reachable([5, 4, 3], [3.0, 3.0]), [3, 3])
    # links 10, 1, 1: inner radius 8; a point at radius 2 goes out to radius 8.
    np.testing.assert_allclose(diffik.seed.planar.closest_reachable([10, 1, 1], [0.0, 2.0]), [0, 8])
