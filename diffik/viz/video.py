"""Offscreen rendering of a run to MP4 or GIF with MuJoCo's renderer.

Headless machines render through EGL: ``MUJOCO_GL=egl`` is set here (when unset) before
MuJoCo is imported. When MuJoCo was imported earlier, without ``MUJOCO_GL``, it chose
GLFW, which needs a display; :func:`render_frames` then switches MuJoCo's offscreen
context class to EGL if there is no display. The target is drawn as a green sphere.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..exceptions import InvalidInput, import_extra
from ..loop.run_log import RunLog

VIDEO_SUFFIXES = (".mp4", ".gif")
_OFF_FLAGS = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)
#: Target marker colour (RGBA).
TARGET_RGBA = np.array([0.1, 0.75, 0.25, 0.55], dtype=np.float32)


def has_display() -> bool:
    """Whether an X11 or Wayland display is available."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _headless_context() -> None:
    from mujoco.rendering.classic import gl_context

    cls = getattr(gl_context, "GLContext", None)
    if has_display() or cls is None or "glfw" not in getattr(cls, "__module__", ""):
        return
    from mujoco.egl import GLContext

    gl_context.GLContext = GLContext


def default_camera(model: mujoco.MjModel) -> int:
    """The model's first camera (planar scenes: ``top``), or -1 for the free camera."""
    return 0 if model.ncam > 0 else -1


def _camera_id(
    model: mujoco.MjModel, camera: str | int | mujoco.MjvCamera | None
) -> int | mujoco.MjvCamera:
    if isinstance(camera, mujoco.MjvCamera):
        return camera
    if camera is None:
        return default_camera(model)
    if isinstance(camera, str):
        idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if idx < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise InvalidInput(
                f"unknown camera {camera!r}: the model's cameras are {', '.join(names) or '(none)'}"
            )
        return idx
    if not -1 <= int(camera) < model.ncam:
        raise InvalidInput(f"camera id must be in [-1, {model.ncam - 1}], got {camera!r}")
    return int(camera)


def _check_size(model: mujoco.MjModel, width: int, height: int) -> None:
    bw, bh = model.vis.global_.offwidth, model.vis.global_.offheight
    if not (0 < width <= bw and 0 < height <= bh):
        raise InvalidInput(
            f"image size {width}x{height} must be positive and within the model's offscreen "
            f"buffer {bw}x{bh} (<visual><global offwidth offheight/>)"
        )


def render_frames(
    model: mujoco.MjModel,
    qs: np.ndarray,
    targets: np.ndarray | None = None,
    camera: str | int | mujoco.MjvCamera | None = None,
    width: int = 480,
    height: int = 480,
) -> list[np.ndarray]:
    """Render configurations.

    Args:
        model: the scene.
        qs: (F, nq) configurations, one per frame.
        targets: (F, 3) target positions [m] drawn as spheres (NaN rows: none), or
            (F, k, 3) for ``k`` targets a frame (a stack's goals), or None.
        camera: camera name or id, or a ``mujoco.MjvCamera`` (a free camera placed by
            the caller); default the model's first camera, else the free one.
        width, height: image size [px], within the model's offscreen buffer.

    Returns:
        F images, each (height, width, 3) uint8.
    """
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    if qs.shape[1] != model.nq or not np.all(np.isfinite(qs)):
        raise InvalidInput(f"qs must be finite of shape (F, {model.nq}), got {qs.shape}")
    if targets is not None:
        targets = np.atleast_2d(np.asarray(targets, dtype=float))
        if targets.ndim == 2:
            targets = targets[:, None, :]
        if targets.ndim != 3 or targets.shape[0] != qs.shape[0] or targets.shape[2] != 3:
            raise InvalidInput(
                f"targets must have shape ({qs.shape[0]}, 3) or ({qs.shape[0]}, k, 3), "
                f"got {targets.shape}"
            )
    cam = _camera_id(model, camera)
    _check_size(model, width, height)
    _headless_context()
    data = mujoco.MjData(model)
    radius = 0.035 * float(model.stat.extent)
    frames = []
    with mujoco.Renderer(model, height, width) as renderer:
        for i, q in enumerate(qs):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            for flag in _OFF_FLAGS:  # software GL: shadows and reflections cost 7x
                renderer.scene.flags[flag] = False
            for target in () if targets is None else targets[i]:
                if np.all(np.isfinite(target)):
                    _add_sphere(renderer.scene, target, radius)
            frames.append(renderer.render().copy())
    return frames


def _add_sphere(scene: mujoco.MjvScene, pos: np.ndarray, radius: float) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(
        scene.geoms[scene.ngeom],
        mujoco.mjtGeom.mjGEOM_SPHERE,
        np.array([radius, 0.0, 0.0]),
        np.asarray(pos, dtype=float),
        np.eye(3).ravel(),
        TARGET_RGBA,
    )
    scene.ngeom += 1


def frame_indices(t: np.ndarray, fps: float, speed: float = 1.0) -> np.ndarray:
    """Log rows to show at ``fps`` frames per second of video, ``speed`` x real time."""
    if not (np.isfinite(fps) and fps > 0 and np.isfinite(speed) and speed > 0):
        raise InvalidInput(f"fps and speed must be positive, got fps={fps!r}, speed={speed!r}")
    duration = float(t[-1] - t[0])
    times = t[0] + np.arange(0.0, duration + 1e-12, speed / fps)
    return np.clip(np.searchsorted(t, times - 1e-12), 0, t.size - 1)


def write_video(
    model: mujoco.MjModel,
    log: RunLog,
    path: str | Path,
    fps: float = 30.0,
    speed: float = 1.0,
    camera: str | int | None = None,
    size: Sequence[int] = (480, 480),
    targets: np.ndarray | None = None,
) -> Path:
    """Render ``log`` to ``path`` (``.mp4`` through ffmpeg, or ``.gif``).

    Args:
        model: the scene the log was run on.
        log: the run.
        path: output file, ``.mp4`` or ``.gif``.
        fps: frames per second of the video.
        speed: simulated seconds per video second.
        camera: camera name or id (see :func:`render_frames`).
        size: ``(width, height)`` [px].
        targets: (N, k, 3) the targets to draw at every log row [m]; default the log's
            ``target_position``.

    Returns:
        The path written.

    Raises:
        InvalidInput: ``path`` ends in neither ``.mp4`` nor ``.gif``.
        MissingExtra: imageio (or, for ``.mp4``, imageio-ffmpeg) is not installed
            (``pip install 'diffik[viz]'``).
    """
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise InvalidInput(f"video file must end in .mp4 or .gif, got {str(path)!r}")
    imageio = import_extra("imageio.v2", "viz", "videos")
    if path.suffix.lower() == ".mp4":
        import_extra("imageio_ffmpeg", "viz", "mp4 videos")
    rows = frame_indices(log.t, fps, speed)
    width, height = int(size[0]), int(size[1])
    drawn = log.target_position if targets is None else np.asarray(targets, dtype=float)
    frames = render_frames(model, log.q[rows], drawn[rows], camera, width, height)
    if path.suffix.lower() == ".gif":
        images: list[Any] = list(frames)
        imageio.mimsave(path, images, duration=1000.0 / fps, loop=0)
    else:
        writer: Any = imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=16)
        with writer:
            for frame in frames:
                writer.append_data(frame)
    return path
