"""What every figure of diffik shares: how a PNG is written, the floor of log axes.

The seed's figures (:mod:`~diffik.viz.seed_figures`), a run's
(:mod:`~diffik.viz.run_figures`) and the benchmark's (:mod:`diffik.bench.figures`) are
drawn with matplotlib's object API (``matplotlib.figure.Figure``, no pyplot state, so
headless and thread safe) and written by :func:`save_png`.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["DPI", "FLOOR", "save_png"]

#: Resolution of every PNG [dots per inch].
DPI = 110
#: Residuals and errors are drawn no lower than this on log axes (an exact 0 would
#: vanish from the axis).
FLOOR = 1e-16


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` as a PNG through Agg, cropped to its content, at :data:`DPI`.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path
