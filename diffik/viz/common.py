"""What every figure of diffik shares: how a PNG is written, the floor of log axes.

The seed's figures (:mod:`~diffik.viz.seed_figures`), a run's
(:mod:`~diffik.viz.run_figures`) and the benchmark's (:mod:`diffik.bench.figures`) are
drawn with matplotlib's object API (``matplotlib.figure.Figure``, no pyplot state, so
headless and thread safe) and written by :func:`save_png`.

matplotlib is an extra (``diffik[viz]``; ``diffik[bench]`` for the benchmark's): it is
imported when a figure is made (:func:`new_figure`), so the rest of diffik works
without it, and a missing one is a :class:`~diffik.exceptions.MissingExtra`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..exceptions import import_extra

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["DPI", "FLOOR", "new_figure", "save_png"]

#: Resolution of every PNG [dots per inch].
DPI = 110
#: Residuals and errors are drawn no lower than this on log axes (an exact 0 would
#: vanish from the axis).
FLOOR = 1e-16


def new_figure(extra: str = "viz", **kwargs: Any) -> Figure:
    """A ``matplotlib.figure.Figure(**kwargs)`` on an Agg canvas (no display needed).

    Args:
        extra: the extra named when matplotlib is missing (``"viz"``, or ``"bench"``
            for the benchmark's figures).
        **kwargs: passed to ``Figure`` (``figsize=(w, h)`` [inches]).

    Raises:
        MissingExtra: matplotlib is not installed.
    """
    feature = "the benchmark's figures" if extra == "bench" else "figures"
    figure = import_extra("matplotlib.figure", extra, feature)
    agg = import_extra("matplotlib.backends.backend_agg", extra, feature)
    fig: Figure = figure.Figure(**kwargs)
    agg.FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` as a PNG through Agg, cropped to its content, at :data:`DPI`.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    import_extra("matplotlib.backends.backend_agg", "viz", "figures").FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path
