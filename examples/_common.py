"""What the examples share: options, one-line errors, figures, videos and the viewer.

Every example is ``main(argv) -> exit status`` built by :func:`main`: headless by
default (a video and figures into ``out/examples/NAME/``), ``--viewer`` replays the run
in MuJoCo's passive viewer, ``--duration`` shortens it, ``--json`` prints the key
figures as one JSON object (what the tests read). A diffik error (a Menagerie robot
that is not on disk, say) is one line on stderr and exit status 2, as ``diffik run``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display

import matplotlib

matplotlib.use("Agg")
import mujoco
import numpy as np

import diffik

#: Where the examples write, one folder each.
OUT = Path("out") / "examples"
#: What to install or set when a Menagerie robot is missing.
ROBOTS_HINT = (
    "the examples need MuJoCo Menagerie robots: pip install 'diffik[robots]' and set "
    "MENAGERIE_ROOT to a local Menagerie tree, or let the loader download it"
)


def has_display() -> bool:
    """Whether an X11 or Wayland display is available (the viewer needs one)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@dataclass
class Run:
    """One example's run: its options, its output folder, what it prints and shows."""

    name: str
    args: argparse.Namespace
    out: Path
    figures: dict[str, Any] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    replays: list[tuple[mujoco.MjModel, np.ndarray, Any]] = field(default_factory=list)

    def say(self, text: str) -> None:
        """Print a line unless ``--json`` asked for the JSON object only."""
        if not self.args.json:
            print(text)

    def figure(self, fig: Any, filename: str) -> Path:
        """Save a matplotlib figure into the output folder (and close it)."""
        import matplotlib.pyplot as plt

        path = self.out / filename
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        self.files.append(str(path))
        return path

    def video(
        self,
        filename: str,
        panes: Sequence[tuple[mujoco.MjModel, np.ndarray, np.ndarray | None]],
        dt: float,
        camera: Any = None,
        size: int = 320,
        fps: float = 20.0,
        labels: Sequence[str] = (),
    ) -> Path | None:
        """Render one or more runs side by side into an MP4 (skipped with ``--no-video``).

        Args:
            filename: e.g. ``"run.mp4"``.
            panes: ``(model, qs (N, nq), targets (N, k, 3) [m] or None)`` per pane.
            dt: time between rows of ``qs`` [s].
            camera: a ``mujoco.MjvCamera``, a camera name, or None (the free camera).
            size: each pane's width and height [px].
            fps: frames per second (rows are sub-sampled to real time).
            labels: a caption for each pane, drawn in its top-left corner.
        """
        if self.args.no_video:
            return None
        import imageio.v2 as imageio

        from diffik.viz.video import render_frames

        steps = len(panes[0][1])
        rows = np.unique(np.round(np.arange(0, steps * dt, 1.0 / fps) / dt).astype(int))
        rows = rows[rows < steps]
        images = [
            render_frames(
                model,
                qs[rows],
                None if targets is None else targets[rows],
                camera,
                size,
                size,
            )
            for model, qs, targets in panes
        ]
        for pane, label in zip(images, labels, strict=False):
            for k, image in enumerate(pane):
                pane[k] = caption(image, label)
        path = self.out / filename
        writer: Any = imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=16)
        with writer:
            for frame in zip(*images, strict=True):
                writer.append_data(np.hstack(frame))
        self.files.append(str(path))
        return path

    def show(self, model: mujoco.MjModel, qs: np.ndarray, cam: Any = None) -> None:
        """Queue a run for the viewer (``--viewer``): ``qs`` (N, nq), one row a step;
        ``cam`` a ``mujoco.MjvCamera`` to start from (see :func:`camera`)."""
        self.replays.append((model, np.asarray(qs), cam))


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with ``text`` written in white at its top left."""
    from PIL import Image, ImageDraw

    picture = Image.fromarray(image)
    ImageDraw.Draw(picture).text((8, 6), text, fill=(255, 255, 255))
    return np.asarray(picture)


def parser(name: str, doc: str | None, duration: float) -> argparse.ArgumentParser:
    """The options every example takes."""
    p = argparse.ArgumentParser(
        prog=f"examples/{name}.py",
        description=(doc or "").strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--duration", type=float, default=duration, help=f"[s] (default {duration})")
    p.add_argument("--out", type=Path, default=OUT / name, help=f"default {OUT / name}")
    p.add_argument("--json", action="store_true", help="print the key figures as JSON only")
    p.add_argument("--no-video", action="store_true", help="write the figures only")
    p.add_argument("--viewer", action="store_true", help="replay the run in MuJoCo's viewer")
    p.add_argument(
        "--hold",
        type=float,
        default=None,
        help="with --viewer: close the window this long after the replay [s] "
        "(default: when you close it)",
    )
    return p


def main(
    name: str,
    doc: str | None,
    body: Callable[[Run], None],
    argv: Sequence[str] | None = None,
    duration: float = 3.0,
    extra: Callable[[argparse.ArgumentParser], None] | None = None,
) -> int:
    """Parse ``argv``, run ``body``, print its figures, replay it; the exit status.

    ``body(run)`` fills ``run.figures`` (JSON-able) and writes its files. Exit 0, or 2
    with one line on stderr for a bad option, a missing display or a diffik error.
    """
    p = parser(name, doc, duration)
    if extra is not None:
        extra(p)
    args = p.parse_args(argv)
    if not (np.isfinite(args.duration) and args.duration > 0):
        return _fail(name, f"--duration must be positive [s], got {args.duration!r}")
    if args.hold is not None and not (np.isfinite(args.hold) and args.hold >= 0):
        return _fail(name, f"--hold must be >= 0 [s], got {args.hold!r}")
    if args.viewer and not has_display():
        return _fail(
            name,
            "--viewer needs a display: neither DISPLAY nor WAYLAND_DISPLAY is set "
            f"(without --viewer the video and figures go to {args.out})",
        )
    run = Run(name, args, args.out)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        body(run)
    except (diffik.RobotUnavailable, diffik.UnknownScene) as exc:
        return _fail(name, f"{exc} ({ROBOTS_HINT})")
    except diffik.DiffIKError as exc:
        return _fail(name, str(exc))
    run.figures["files"] = run.files
    if args.json:
        print(json.dumps(run.figures))
    else:
        print("wrote " + ", ".join(run.files))
    if args.viewer:
        replay(run.replays, args.hold)
    return 0


def _fail(name: str, message: str) -> int:
    print(f"{name}: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def replay(runs: Sequence[tuple[mujoco.MjModel, np.ndarray, Any]], hold: float | None) -> None:
    """Replay each run in the passive viewer at 100 steps a second, then wait ``hold`` s."""
    import mujoco.viewer

    for model, qs, cam in runs:
        data = mujoco.MjData(model)
        before = set(threading.enumerate())
        viewer = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
        window = [t for t in threading.enumerate() if t not in before]  # its render thread
        try:
            if cam is not None:
                viewer.cam.lookat[:] = cam.lookat
                viewer.cam.distance, viewer.cam.azimuth = cam.distance, cam.azimuth
                viewer.cam.elevation = cam.elevation
            for q in qs:
                if not viewer.is_running():
                    return
                data.qpos[:] = q
                mujoco.mj_forward(model, data)
                viewer.sync()
                time.sleep(0.01)
            end = time.perf_counter() + (np.inf if hold is None else hold)
            while viewer.is_running() and time.perf_counter() < end:
                viewer.sync()
                time.sleep(0.02)
        finally:
            viewer.close()
            # close() only asks the render thread to stop. Leaving before it has destroyed
            # its window runs GLFW's atexit terminate under its last buffer swap: a
            # segfault or GLXBadDrawable under Xvfb (4 of 24 runs with a fixed sleep).
            for thread in window:
                thread.join(10.0)


def camera(
    lookat: Sequence[float] | np.ndarray, distance: float, azimuth: float, elevation: float
) -> Any:
    """A free camera looking at ``lookat`` [m] from ``distance`` [m], angles in degrees."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    return cam


def position(configuration: Any, name: str, kind: str = "site") -> np.ndarray:
    """World position (3,) [m] of a site or body."""
    return np.array(configuration.get_transform_frame_to_world(name, kind).translation())


def steps(args: argparse.Namespace, dt: float) -> int:
    """Control steps in ``--duration`` at period ``dt`` (at least 2)."""
    return max(2, round(args.duration / dt))
