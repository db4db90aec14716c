"""Offscreen rendering: frames show the arm and the target where they are; videos decode."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math
from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np
import pytest

import diffik
from diffik.loop.run_log import RunLog
from diffik.viz.video import frame_indices, render_frames, write_video

SIZE = 240


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return diffik.load_scene("planar3")


def pixel(model: mujoco.MjModel, x: float, y: float) -> tuple[int, int]:
    """Where the top camera (looking down -z, x right, y up) sees the point (x, y, 0)."""
    cam = model.camera("top")
    half = float(cam.pos[2]) * math.tan(math.radians(model.cam_fovy[cam.id]) / 2)
    col = SIZE / 2 + x / half * SIZE / 2
    row = SIZE / 2 - y / half * SIZE / 2
    return round(row), round(col)


def background_only(model: mujoco.MjModel) -> mujoco.MjModel:
    """The same scene with the arm's links and tip site transparent."""
    bg = diffik.load_scene("planar3")
    for i in range(bg.ngeom):
        if bg.geom(i).name.startswith("link"):
            bg.geom_rgba[i, 3] = 0.0
    bg.site_rgba[:, 3] = 0.0
    return bg


def test_a_frame_shows_the_arm_along_its_links(model) -> None:
    frame = render_frames(model, np.zeros((1, 3)), width=SIZE, height=SIZE)[0]
    assert frame.shape == (SIZE, SIZE, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0  # not blank
    bg = render_frames(background_only(model), np.zeros((1, 3)), width=SIZE, height=SIZE)[0]
    diff = np.abs(frame.astype(int) - bg.astype(int)).sum(axis=2)
    # q = 0: the arm lies along +x from the base to x = 12; nothing of it at -x.
    for x in (2.5, 6.5, 10.5):
        row, col = pixel(model, x, 0.0)
        assert diff[row - 1 : row + 2, col - 1 : col + 2].max() > 60, f"no arm at x = {x}"
    row, col = pixel(model, -6.0, 0.0)
    assert diff[row - 3 : row + 4, col - 3 : col + 4].max() == 0
    # Turning joint 1 by pi puts the arm on the other side.
    flipped = render_frames(model, np.array([[math.pi, 0.0, 0.0]]), width=SIZE, height=SIZE)[0]
    row, col = pixel(model, -6.5, 0.0)
    assert np.abs(flipped[row, col].astype(int) - bg[row, col].astype(int)).sum() > 60


def test_the_target_is_drawn_where_it_is(model) -> None:
    q = np.zeros((1, 3))
    target = np.array([[-6.0, 6.0, 0.0]])
    plain = render_frames(model, q, width=SIZE, height=SIZE)[0].astype(int)
    marked = render_frames(model, q, target, width=SIZE, height=SIZE)[0].astype(int)
    diff = np.abs(marked - plain).sum(axis=2)
    row, col = pixel(model, -6.0, 6.0)
    assert diff[row, col] > 60
    assert marked[row, col, 1] > marked[row, col, 0]  # green
    rows, cols = np.nonzero(diff)
    assert abs(rows.mean() - row) < 3 and abs(cols.mean() - col) < 3  # only there


def test_several_targets_a_frame_are_all_drawn(model) -> None:
    q = np.zeros((1, 3))
    targets = np.array([[[-6.0, 6.0, 0.0], [6.0, -6.0, 0.0], [np.nan, 0.0, 0.0]]])  # (1, 3, 3)
    plain = render_frames(model, q, width=SIZE, height=SIZE)[0].astype(int)
    marked = render_frames(model, q, targets, width=SIZE, height=SIZE)[0].astype(int)
    diff = np.abs(marked - plain).sum(axis=2)
    for x, y in ((-6.0, 6.0), (6.0, -6.0)):
        row, col = pixel(model, x, y)
        assert diff[row, col] > 60 and marked[row, col, 1] > marked[row, col, 0]
    with pytest.raises(
        diffik.InvalidInput, match=r"targets must have shape \(1, 3\) or \(1, k, 3\)"
    ):
        render_frames(model, q, np.zeros((1, 2, 2)), width=SIZE, height=SIZE)


def test_frame_indices_follow_the_video_clock() -> None:
    t = np.arange(2000) * 1e-3
    rows = frame_indices(t, fps=25.0)
    assert rows.size == 50 and rows[0] == 0
    np.testing.assert_array_equal(np.diff(rows), 40)
    np.testing.assert_array_equal(frame_indices(t, fps=25.0, speed=2.0)[:3], [0, 80, 160])
    with pytest.raises(diffik.InvalidInput, match="fps and speed must be positive"):
        frame_indices(t, fps=0.0)


def _short_log(model: mujoco.MjModel, steps: int = 400) -> RunLog:
    log = RunLog.empty(steps, 3, 3, 0, 2, ())
    log.t[:] = np.arange(steps) * 1e-3
    log.q[:, 0] = np.linspace(0.0, 1.5, steps)
    log.target_position[:] = [3.0, 3.0, 0.0]
    return log


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_videos_decode_with_the_expected_frames(model, tmp_path: Path, suffix: str) -> None:
    log = _short_log(model)
    path = write_video(model, log, tmp_path / f"run{suffix}", fps=20.0, size=(160, 160))
    frames = imageio.mimread(path)
    assert len(frames) == frame_indices(log.t, 20.0).size == 8
    first, last = (np.asarray(f)[..., :3].astype(int) for f in (frames[0], frames[-1]))
    assert first.shape == (160, 160, 3)
    assert first.std() > 5.0
    assert np.abs(first - last).mean() > 0.5  # the arm turned


def test_bad_video_arguments(model, tmp_path: Path) -> None:
    log = _short_log(model, 10)
    with pytest.raises(diffik.InvalidInput, match=r"must end in \.mp4 or \.gif, got '.*run\.avi'"):
        write_video(model, log, tmp_path / "run.avi")
    with pytest.raises(diffik.InvalidInput, match="unknown camera 'side': the model's cameras"):
        render_frames(model, np.zeros((1, 3)), camera="side")
    with pytest.raises(diffik.InvalidInput, match="within the model's offscreen buffer 640x640"):
        render_frames(model, np.zeros((1, 3)), width=1000, height=100)
    with pytest.raises(diffik.InvalidInput, match=r"qs must be finite of shape \(F, 3\)"):
        render_frames(model, np.zeros((1, 2)))
