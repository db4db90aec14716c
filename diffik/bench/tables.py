"""Markdown tables of the benchmark: aggregation over runs, formatting, normalized sgm.

Over the runs of one (scenario, method, solver), a cell shows the median of
the runs' values, except where the table says otherwise (worst leakage, worst
violation, mean success rate). Time tables end with the
shifted geometric mean over scenarios (shift :data:`TIME_SHIFT_US`),
normalized so that the best method is 1.0; a method with no time on a
scenario counts :data:`FAILURE_PENALTY` times that scenario's slowest.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from . import metrics
from .methods import BASELINE
from .targets import Key, label, select

Row = Mapping[str, Any]
#: Shift of the shifted geometric mean of step times [us].
TIME_SHIFT_US = 10.0
#: A method with no time on a scenario counts as this many times the slowest (sgm penalty).
FAILURE_PENALTY = 10.0


def table(header: Sequence[str], body: Sequence[Sequence[str]], align: str = "") -> str:
    """A GitHub markdown table.

    Args:
        header: column titles.
        body: rows of cells.
        align: one letter per column, ``l`` or ``r``; default: the first column
            left-aligned, the others right-aligned (numbers).
    """
    align = align or "l" + "r" * (len(header) - 1)
    lines = ["| " + " | ".join(header) + " |"]
    lines.append("|" + "|".join(":---" if a == "l" else "---:" for a in align) + "|")
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def fmt_time(x: float) -> str:
    """Microseconds: no decimals from 100 us, one below; a dash for NaN."""
    return "—" if not math.isfinite(x) else f"{x:.0f}" if x >= 100 else f"{x:.1f}"


def fmt_sci(x: float) -> str:
    """Scientific notation with two digits; exact zeros as 0; a dash for NaN."""
    return "—" if not math.isfinite(x) else "0" if x == 0 else f"{x:.1e}"


def fmt_ratio(x: float) -> str:
    """Two decimals; a dash for NaN."""
    return "—" if not math.isfinite(x) else f"{x:.2f}"


def fmt_pct(x: float) -> str:
    """A fraction as a whole percentage; a dash for NaN."""
    return "—" if not math.isfinite(x) else f"{100 * x:.0f}"


def finite(values: Sequence[Any]) -> list[float]:
    """The finite values, as floats."""
    return [float(v) for v in values if math.isfinite(float(v))]


def aggregate(rows: Sequence[Row], column: str, how: str = "median") -> float:
    """``column`` over one method's rows (runs): ``median``, ``max`` or ``mean``; NaN if none."""
    values = finite([r[column] for r in rows])
    if not values:
        return math.nan
    if how == "max":
        return max(values)
    if how == "mean":
        return float(np.mean(values))
    return float(np.median(values))


def method_keys(rows: Sequence[Row]) -> list[Key]:
    """Methods in report order: baseline, closed form, hdaqp, the cascades, then the peers."""
    order = {BASELINE[0]: 0, "closed-form": 1, "hdaqp": 2, "cascade": 3}

    def rank(key: Key) -> tuple[int, str, str]:
        return (order.get(key[0], 4), key[1] if key[0] != "cascade" else "", key[0] + key[1])

    return sorted({(str(r["method"]), str(r["solver"])) for r in rows}, key=rank)


def metric_table(
    rows: Sequence[Row],
    keys: Sequence[Key],
    scenarios: Sequence[str],
    column: str,
    how: str,
    fmt: Callable[[float], str],
    sgm: bool = False,
) -> str:
    """One metric: a row per method, a column per scenario, optionally the normalized sgm."""
    grid = {(k, s): aggregate(select(rows, s, k), column, how) for k in keys for s in scenarios}
    header = ["method", *scenarios]
    means: dict[str, float] = {}
    if sgm and keys and scenarios:
        header.append("sgm (best = 1)")
        filled: dict[str, list[float]] = {label(k): [] for k in keys}
        for s in scenarios:
            present = [grid[k, s] for k in keys if math.isfinite(grid[k, s])]
            worst = max(present) if present else 1.0
            for k in keys:
                v = grid[k, s]
                filled[label(k)].append(v if math.isfinite(v) else FAILURE_PENALTY * worst)
        means = metrics.normalized_sgm(filled, TIME_SHIFT_US)
    body = []
    for k in keys:
        line = [label(k), *(fmt(grid[k, s]) for s in scenarios)]
        if means:
            line.append(f"{means[label(k)]:.2f}")
        body.append(line)
    return table(header, body)


def steps_cell(rows: Sequence[Row]) -> str:
    """Median steps to converge over the runs that converged, with the count if not all."""
    values = [float(r["steps_to_converge"]) for r in rows]
    hit = finite(values)
    if not values:
        return "—"
    if not hit:
        return "never"
    text = f"{np.median(hit):.0f}"
    return text if len(hit) == len(values) else f"{text} ({len(hit)}/{len(values)})"
