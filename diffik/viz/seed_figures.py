"""Figures: planar arm poses, error traces, and the self-motion manifold.

Everything draws on matplotlib's object-oriented API (``matplotlib.figure.Figure``,
no ``pyplot``), so it needs no display and leaves the caller's backend alone;
``savefig`` renders through Agg.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import InvalidInput
from ..seed.manifold import ManifoldResult
from ..seed.planar import check_links, planar_joint_positions
from ..seed.position_ik import PositionIKResult
from .common import new_figure, save_png

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "manifold_figures",
    "plot_arm",
    "plot_error_trace",
    "plot_manifold",
    "save_ik_figures",
    "save_manifold_figures",
]


def plot_arm(
    ax: Axes,
    links: Sequence[float] | np.ndarray,
    q: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray | None = None,
    **style: Any,
) -> list[Artist]:
    """Draw a planar arm's pose on ``ax``: base, links, joints, tip, and the target.

    Args:
        ax: 2-D axes; made equal-aspect and sized to the arm's reach.
        links: link lengths (n,) [m].
        q: joint angles (n,) [rad].
        target: a tip target (2,) [m], drawn as a cross.
        **style: passed to ``ax.plot`` for the links (default ``"o-"``, width 2);
            e.g. ``color``, ``alpha``, ``label`` to overlay several poses.

    Returns:
        The artists drawn (the links line first, then the tip, then the target).
    """
    lengths = check_links(links)
    joints = planar_joint_positions(lengths, q)
    style = {"marker": "o", "linestyle": "-", "linewidth": 2.0, **style}
    (line,) = ax.plot(joints[:, 0], joints[:, 1], **style)
    artists: list[Artist] = [line]
    artists.append(ax.scatter([joints[-1, 0]], [joints[-1, 1]], s=30, color=line.get_color()))
    if target is not None:
        goal = np.asarray(target, dtype=float).reshape(2)
        (cross,) = ax.plot([goal[0]], [goal[1]], "x", color="crimson", markersize=10, mew=2)
        artists.append(cross)
    reach = 1.05 * float(lengths.sum())
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return artists


def plot_error_trace(
    ax: Axes, trace: Sequence[float] | np.ndarray, tol: float | None = None
) -> list[Artist]:
    """Tip error before each step on a log scale, with the tolerance if given."""
    values = np.asarray(trace, dtype=float)
    (line,) = ax.semilogy(np.arange(values.size), np.maximum(values, 1e-300), "o-", ms=3)
    artists: list[Artist] = [line]
    if tol is not None:
        artists.append(ax.axhline(tol, color="gray", linestyle="--", label=f"tip_tol = {tol:g} m"))
        ax.legend()
    ax.set_xlabel("iteration")
    ax.set_ylabel("|target - tip| [m]")
    ax.grid(True, which="both", alpha=0.3)
    return artists


def save_ik_figures(
    result: PositionIKResult,
    links: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    out_dir: str | Path,
    tol: float | None = None,
) -> list[Path]:
    """Write ``pose.png`` (the final pose) and ``error_trace.png`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig = new_figure(figsize=(6, 6))
    ax = fig.add_subplot()
    plot_arm(ax, links, result.q, target)
    ax.set_title(f"Final pose: {result.reason}, tip error {result.error:.2e} m")
    pose = out / "pose.png"
    save_png(fig, pose)
    fig = new_figure(figsize=(7, 4))
    ax = fig.add_subplot()
    plot_error_trace(ax, result.error_trace, tol)
    ax.set_title(f"Error trace: {result.iterations} iterations")
    trace = out / "error_trace.png"
    save_png(fig, trace)
    return [pose, trace]


def _broken(points: np.ndarray, closed: bool) -> np.ndarray:
    """Points (m, k) with a NaN row wherever an angle wraps, so lines do not jump."""
    ring = np.vstack([points, points[:1]]) if closed else points
    jumps = np.any(np.abs(np.diff(ring, axis=0)) > np.pi, axis=1)
    rows = []
    for i in range(len(ring) - 1):
        rows.append(ring[i])
        if jumps[i]:
            rows.append(np.full(ring.shape[1], np.nan))
    rows.append(ring[-1])
    return np.array(rows)


#: The three projections of the (q1, q2, q3) curve: (x index, y index).
PROJECTIONS = ((0, 1), (0, 2), (1, 2))


def plot_manifold(result: ManifoldResult) -> tuple[Figure, Figure]:
    """The 3-D curve of ``(q1, q2, q3)`` and its three 2-D projections.

    The projections are ``(q1, q2)``, ``(q1, q3)`` and ``(q2, q3)``, each axis
    labelled with the joint it shows (the seed's labels were wrong). Angles are
    wrapped to ``(-pi, pi]``; the lines break where an angle wraps. An arm with
    more than three joints shows its first three.
    """
    pts = result.points[:, :3]
    if pts.shape[1] < 3:
        raise InvalidInput(f"plot_manifold needs at least 3 joints, got {pts.shape[1]}")
    line = _broken(pts, result.closed)
    title = (
        f"Self-motion manifold of target ({result.target[0]:g}, {result.target[1]:g}), "
        f"{result.method}, {len(pts)} points" + (", closed" if result.closed else "")
    )
    fig3d = new_figure(figsize=(7, 7))
    ax = fig3d.add_subplot(projection="3d")
    ax.plot(line[:, 0], line[:, 1], line[:, 2], "-", lw=1)
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=6)
    for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        setter(-np.pi, np.pi)
    ax.set_xlabel("q1 [rad]")
    ax.set_ylabel("q2 [rad]")
    ax.set_zlabel("q3 [rad]")
    ax.set_title(title)
    fig2d = new_figure(figsize=(12, 4))
    axes = fig2d.subplots(1, 3)
    for ax2, (i, j) in zip(axes, PROJECTIONS, strict=True):
        ax2.plot(line[:, i], line[:, j], "-", lw=1)
        ax2.scatter(pts[:, i], pts[:, j], s=6)
        ax2.set_xlim(-np.pi, np.pi)
        ax2.set_ylim(-np.pi, np.pi)
        ax2.set_aspect("equal")
        ax2.set_xlabel(f"q{i + 1} [rad]")
        ax2.set_ylabel(f"q{j + 1} [rad]")
        ax2.set_title(f"(q{i + 1}, q{j + 1})")
    fig2d.suptitle(title)
    return fig3d, fig2d


def manifold_figures(result: ManifoldResult) -> dict[str, Figure]:
    """The manifold's figures by file stem: ``manifold_3d`` and ``manifold_projections``."""
    fig3d, fig2d = plot_manifold(result)
    return {"manifold_3d": fig3d, "manifold_projections": fig2d}


def save_manifold_figures(result: ManifoldResult, out_dir: str | Path) -> list[Path]:
    """Write ``manifold_3d.png``, ``manifold_projections.png`` and ``manifold.csv``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, fig in manifold_figures(result).items():
        path = out / f"{stem}.png"
        save_png(fig, path)
        written.append(path)
    written.append(result.write_csv(out / "manifold.csv"))
    return written
