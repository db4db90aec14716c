"""The figures of a simulated run (:class:`~diffik.loop.run_log.RunLog`), written as PNG.

- ``arm_poses.png`` (planar scenes): the arm at evenly spaced times, darker as time goes
  on, with the tip's path and the target;
- ``tip_path.png``: the tip's path against the target's (x-y for planar scenes, x, y, z
  over time otherwise) and the tip error over time (log scale);
- ``residuals.png``: each level's residual over time (log scale);
- ``joints.png``: joint positions with their ranges, and velocities with their limits.

Figures are drawn with matplotlib's object API (no pyplot state), so this works
headless and in threads.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..loop.run_log import RunLog
from ..scenes import is_planar, joint_names, joint_vmax, planar_links
from .common import FLOOR, new_figure, save_png
from .seed_figures import plot_arm

#: The joints figure has a legend up to this many joints.
LEGEND_JOINTS = 12


def arm_poses_figure(log: RunLog, model: mujoco.MjModel, path: Path, poses: int = 8) -> Path | None:
    """The arm at ``poses`` steps evenly spaced along the tip's path (planar scenes only).

    Spacing by path length rather than time keeps the poses apart while the arm moves
    and does not stack them once it rests. Returns None for non-planar scenes.
    """
    if not is_planar(model):
        return None
    links = planar_links(model)
    fig = new_figure(figsize=(6, 6))
    ax = fig.add_subplot(1, 1, 1)
    travel = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(log.tip_position, axis=0), axis=1))]
    )
    marks = np.linspace(0.0, travel[-1], poses) if travel[-1] > 0 else np.zeros(1)
    rows = np.unique(
        np.append(np.searchsorted(travel, marks), log.steps - 1).clip(0, log.steps - 1)
    )
    for j, k in enumerate(rows):
        shade = 0.85 - 0.75 * j / max(len(rows) - 1, 1)
        plot_arm(ax, links, log.q[k], color=(shade, shade, 0.9), markersize=3)
        x, y = (float(c) for c in log.tip_position[k, :2])
        ax.annotate(
            f"{log.t[k]:.2f} s", (x, y), fontsize=7, xytext=(4, -8), textcoords="offset points"
        )
    ax.plot(*log.tip_position[:, :2].T, color="tab:red", linewidth=1, label="tip path")
    _plot_target_xy(ax, log)  # plot_arm sized the axes to the reach, equal aspect
    ax.set_title(f"Arm poses over {log.t[-1]:.2f} s ({_mode(log)})")
    ax.legend(loc="lower left", fontsize=8)
    return save_png(fig, path)


def _plot_target_xy(ax: Any, log: RunLog) -> None:
    target = log.target_position[:, :2]
    if not np.all(np.isfinite(target)):
        return
    if np.ptp(target, axis=0).max() > 0:
        ax.plot(*target.T, color="tab:green", linestyle="--", linewidth=1, label="target")
    else:
        ax.plot(*target[0], marker="x", color="tab:green", markersize=10, label="target")


def _mode(log: RunLog) -> str:
    return f"{log.metadata.get('mode', '?')}, {log.metadata.get('solver', '?')}"


def tip_path_figure(log: RunLog, model: mujoco.MjModel, path: Path) -> Path:
    """The tip against the target, and the tip error over time."""
    fig = new_figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1)
    if is_planar(model):
        ax.plot(*log.tip_position[:, :2].T, color="tab:red", label="tip")
        _plot_target_xy(ax, log)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    else:
        for i, (axis, color) in enumerate(zip("xyz", ("C3", "C2", "C0"), strict=True)):
            ax.plot(log.t, log.tip_position[:, i], color=color, label=f"tip {axis}")
            ax.plot(log.t, log.target_position[:, i], color=color, linestyle="--", linewidth=1)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("position [m] (dashed: target)")
    ax.set_title("Tip path against the target")
    ax.legend(fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.semilogy(log.t, np.maximum(log.tip_error, FLOOR), label="position error [m]")
    if np.all(np.isfinite(log.target_quat)):
        ax2.semilogy(log.t, np.maximum(log.orientation_error, FLOOR), label="orientation [rad]")
    ax2.set_xlabel("t [s]")
    ax2.set_title("Tip error")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    fig.suptitle(_mode(log))
    return save_png(fig, path)


def residuals_figure(log: RunLog, path: Path, names: Sequence[str] | None = None) -> Path:
    """Each level's residual over time, log scale."""
    fig = new_figure(figsize=(7, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    levels = log.level_residuals.shape[1]
    labels = list(names) if names is not None else [f"level {k + 1}" for k in range(levels)]
    for k in range(levels):
        ax.semilogy(log.t, np.maximum(log.level_residuals[:, k], FLOOR), label=labels[k])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("residual |A dq - b| (+ inequality excess)")
    ax.set_title(f"Level residuals ({_mode(log)})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return save_png(fig, path)


def joints_figure(
    log: RunLog, model: mujoco.MjModel, path: Path, vmax: np.ndarray | None = None
) -> Path:
    """Joint positions with their ranges (dashed), velocities with their limits.

    ``vmax`` (nv,) [rad/s] (inf: none) defaults to the scene's ``diffik_vmax``. Past
    :data:`LEGEND_JOINTS` joints the legend is left out (a humanoid has dozens).
    """
    fig = new_figure(figsize=(11, 4.5))
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    names = joint_names(model)
    vmax = joint_vmax(model) if vmax is None else vmax
    colors = [f"C{i % 10}" for i in range(model.njnt)]
    for j in range(model.njnt):
        adr, dof = model.jnt_qposadr[j], model.jnt_dofadr[j]
        ax.plot(log.t, log.q[:, adr], color=colors[j], label=names[j])
        if model.jnt_limited[j]:
            for bound in model.jnt_range[j]:
                ax.axhline(bound, color=colors[j], linestyle="--", linewidth=0.8)
        ax2.plot(log.t, log.v[:, dof], color=colors[j], label=names[j])
        if vmax is not None and np.isfinite(vmax[dof]):
            for bound in (-vmax[dof], vmax[dof]):
                ax2.axhline(bound, color=colors[j], linestyle="--", linewidth=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("q [rad] (dashed: range)")
    ax.set_title("Joint positions")
    if model.njnt <= LEGEND_JOINTS:
        ax.legend(fontsize=7, ncol=2)
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("v [rad/s] (dashed: limit)")
    ax2.set_title("Commanded joint velocities")
    return save_png(fig, path)


def write_run_figures(
    log: RunLog,
    model: mujoco.MjModel,
    out_dir: str | Path,
    level_names: Sequence[str] | None = None,
    vmax: np.ndarray | None = None,
) -> list[Path]:
    """Write every figure of the run into ``out_dir`` (created); return the paths.

    ``vmax`` (nv,) [rad/s]: the velocity limits drawn (default the scene's).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        arm_poses_figure(log, model, out / "arm_poses.png"),
        tip_path_figure(log, model, out / "tip_path.png"),
        residuals_figure(log, out / "residuals.png", level_names),
        joints_figure(log, model, out / "joints.png", vmax),
    ]
    return [p for p in written if p is not None]
