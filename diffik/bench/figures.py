"""The report's figures (PNG, matplotlib's Agg canvas: no display needed).

- ``step_time.png``: median step time per method (bars, log scale) with the p99
  as a whisker, on the seed's scenario and the two arm7 scenarios.
- ``scaling.png``: median step time against the number of links (3 to 50).
- ``leakage.png``: priority leakage per scenario, mink at each posture weight
  next to the worst of diffik's tight backends.
- ``residual_traces.png``: level 1 and level 2 residuals step by step (run 0).

Values at or below :data:`FLOOR` are drawn at the floor of the log axes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..viz.common import FLOOR, new_figure, save_png
from .methods import BASELINE, MINK_WEIGHTS, mink_method_name
from .targets import CASCADE_DAQP, CLOSED_FORM, HDAQP, MINK_DAQP, Key, label, select, tight_keys

if TYPE_CHECKING:
    from matplotlib.figure import Figure

Row = Mapping[str, Any]
#: Methods drawn in the scaling and trace figures.
HEADLINE_KEYS: tuple[Key, ...] = (BASELINE, CLOSED_FORM, HDAQP, CASCADE_DAQP, MINK_DAQP)


def _median(rows: Sequence[Row], column: str) -> float:
    values = [float(r[column]) for r in rows if math.isfinite(float(r[column]))]
    return float(np.median(values)) if values else math.nan


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    return save_png(fig, path)


def step_time_figure(rows: Sequence[Row], keys: Sequence[Key], path: Path) -> Path:
    """Grouped bars of median step time [us] per method, p99 whiskers, log scale."""
    scenarios = [
        s for s in ("seed", "arm7-seed", "arm7-poses") if any(r["scenario"] == s for r in rows)
    ]
    fig = new_figure("bench", figsize=(10, 0.32 * max(len(keys), 4) + 1.5))
    ax = fig.add_subplot(1, 1, 1)
    height = 0.8 / max(len(scenarios), 1)
    for i, scenario in enumerate(scenarios):
        med = np.array([_median(select(rows, scenario, k), "t_median_us") for k in keys])
        p99 = np.array([_median(select(rows, scenario, k), "t_p99_us") for k in keys])
        ypos = np.arange(len(keys)) + i * height
        ax.barh(ypos, med, height=height, label=scenario)
        ax.errorbar(p99, ypos, fmt="|", color="black", markersize=6)
    ax.set_yticks(np.arange(len(keys)) + 0.4 - height / 2, [label(k) for k in keys])
    ax.set_xscale("log")
    ax.invert_yaxis()
    ax.set_xlabel("step time [us] (bar: median, tick: p99)")
    ax.set_title("Step time per backend and solver")
    ax.legend(loc="lower right")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return _save(fig, path)


def scaling_figure(rows: Sequence[Row], path: Path) -> Path | None:
    """Median step time [us] against the number of links, one line per method (None: no data)."""
    scaling = sorted(
        {
            (int(r["nlinks"]), str(r["scenario"]))
            for r in rows
            if str(r["scenario"]).startswith("scale-")
        }
    )
    lines = []
    for key in HEADLINE_KEYS:
        points = [(n, _median(select(rows, s, key), "t_median_us")) for n, s in scaling]
        points = [(n, t) for n, t in points if math.isfinite(t)]
        if points:
            lines.append((key, points))
    if not lines:
        return None
    fig = new_figure("bench", figsize=(6.5, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    for key, points in lines:
        ax.plot(*zip(*points, strict=True), marker="o", label=label(key))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of links (planar arm)")
    ax.set_ylabel("median step time [us]")
    ax.set_title("Scaling with the number of joints")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def leakage_figure(rows: Sequence[Row], path: Path) -> Path:
    """Per scenario: mink's leakage at each posture weight and diffik's worst tight backend."""
    scenarios = list(dict.fromkeys(str(r["scenario"]) for r in rows))
    fig = new_figure("bench", figsize=(10, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(scenarios))

    def worst(keys: Sequence[Key], scenario: str) -> float:
        values = [
            float(r["leakage"])
            for k in keys
            for r in select(rows, scenario, k)
            if math.isfinite(float(r["leakage"]))
        ]
        return max(max(values), FLOOR) if values else math.nan

    for w in MINK_WEIGHTS:
        key = (mink_method_name(w), "daqp")
        ax.plot(
            x, [worst([key], s) for s in scenarios], marker="o", label=f"mink, posture cost {w:.0e}"
        )
    ax.plot(x, [worst(tight_keys(), s) for s in scenarios], marker="s", color="black",
            label="diffik, worst tight backend")  # fmt: skip
    ax.axhline(1e-9, color="red", linestyle="--", linewidth=1, label="1e-9")
    ax.set_xticks(x, scenarios, rotation=45, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("leakage (level 1 residual: with - alone)")
    ax.set_title("Priority leakage: weighted costs against strict levels")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def trace_figure(traces: Mapping[str, Mapping[str, Any]], scenario: str, path: Path) -> Path | None:
    """Level 1 and level 2 residuals per step on ``scenario`` (run 0), or None without traces."""
    keys = [*HEADLINE_KEYS, *((mink_method_name(w), "daqp") for w in MINK_WEIGHTS)]
    chosen = [(k, traces.get(f"{scenario}|{k[0]}|{k[1]}")) for k in dict.fromkeys(keys)]
    present = [(k, t) for k, t in chosen if t and t.get("residuals")]
    if not present:
        return None
    fig = new_figure("bench", figsize=(10, 4))
    for level in (0, 1):
        ax = fig.add_subplot(1, 2, level + 1)
        for key, trace in present:
            res = [
                max(r[level], FLOOR) if r[level] is not None else math.nan
                for r in trace["residuals"]
                if len(r) > level
            ]
            ax.plot(res, label=label(key), linewidth=1.2)
        ax.set_yscale("log")
        ax.set_xlabel("control step")
        ax.set_ylabel(f"level {level + 1} residual")
        ax.set_title(f"{scenario}: level {level + 1}")
        ax.grid(True, which="both", alpha=0.3)
    fig.axes[0].legend(fontsize=7)
    return _save(fig, path)


def write_figures(
    out: Path, rows: Sequence[Row], traces: Mapping[str, Mapping[str, Any]], keys: Sequence[Key]
) -> dict[str, Path]:
    """Write every figure under ``out``; returns ``{title: path}`` of those written."""
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, Path | None] = {
        "Step time per backend": step_time_figure(rows, keys, out / "step_time.png"),
        "Step time against the number of links": scaling_figure(rows, out / "scaling.png"),
        "Leakage: mink's weights against diffik's strict levels": leakage_figure(
            rows, out / "leakage.png"
        ),
    }
    for scenario in ("seed", "joint-limit"):
        path = out / f"residual_traces_{scenario}.png"
        figures[f"Residual traces, {scenario}"] = trace_figure(traces, scenario, path)
    return {title: path for title, path in figures.items() if path is not None}
