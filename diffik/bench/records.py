"""What a block (one method, one run) records, and the CSV row made from it.

Times are kept in [s] while measuring and written in [us]. The breakdown
columns split a step: ``t_update_us`` is the timed ``begin_step`` (targets and
``configuration.update``); ``t_build_us`` and ``t_solve_us`` come from the
method's optional ``breakdown(episode) -> (build, solve)`` [s], which builds
and solves the same step again, untimed by the step clock, with a clock
around each half.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import metrics
from .protocol import Scenario

#: At most this many levels get their own residual columns in the CSV.
MAX_LEVELS = 4
#: Tolerances of the convergence rule (the seed's: |dx| < 1e-3 and |dq| < 1e-3).
CONVERGE_TOL = 1e-3

MethodKey = tuple[str, str]


@dataclass
class Block:
    """What one block (one method, one run) recorded, step by step."""

    times: list[float] = field(default_factory=list)
    update_times: list[float] = field(default_factory=list)
    build_times: list[float] = field(default_factory=list)
    solve_times: list[float] = field(default_factory=list)
    residuals: list[tuple[float, ...]] = field(default_factory=list)
    alone: list[float] = field(default_factory=list)
    violations: list[float] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    step_norms: list[float] = field(default_factory=list)
    failures: int = 0
    steps: int = 0
    note: str = ""
    #: The episode's own columns (``episode.summary()``, e.g. the robots' goal success).
    extra: dict[str, float] = field(default_factory=dict)


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def block_row(scenario: Scenario, key: MethodKey, run: int, block: Block) -> dict[str, Any]:
    """The CSV row of one block: times in [us], residuals, leakage, violation, convergence."""
    row: dict[str, Any] = {
        "scenario": scenario.name,
        "scene": scenario.scene,
        "method": key[0],
        "solver": key[1],
        "run": run,
        "levels": scenario.nlevels,
        "nlinks": scenario.nlinks,
        "steps": block.steps,
        "success_rate": (block.steps - block.failures) / block.steps if block.steps else 0.0,
    }
    if block.times:
        stats = metrics.step_time_stats(block.times)
        row.update(
            t_median_us=1e6 * stats.median,
            t_p95_us=1e6 * stats.p95,
            t_p99_us=1e6 * stats.p99,
            t_mean_us=1e6 * stats.mean,
        )
    else:
        row.update(t_median_us=math.nan, t_p95_us=math.nan, t_p99_us=math.nan, t_mean_us=math.nan)
    for column, values in (
        ("t_update_us", block.update_times),
        ("t_build_us", block.build_times),
        ("t_solve_us", block.solve_times),
    ):
        row[column] = 1e6 * float(np.median(values)) if values else math.nan
    res = (
        np.array(block.residuals, dtype=float)
        if block.residuals
        else np.zeros((0, scenario.nlevels))
    )
    for level in range(MAX_LEVELS):
        have = res.shape[0] > 0 and level < res.shape[1]
        row[f"res{level + 1}_median"] = float(np.median(res[:, level])) if have else math.nan
        row[f"res{level + 1}_final"] = float(res[-1, level]) if have else math.nan
    alone = np.array(block.alone, dtype=float)
    known = np.isfinite(alone)
    row["leakage"] = (
        metrics.leakage(res[known, 0], alone[known]) if res.shape[0] and known.any() else math.nan
    )
    row["violation"] = max(block.violations) if block.violations else math.nan
    errors = np.array(block.errors, dtype=float)
    norms = None if scenario.tracking else np.array(block.step_norms, dtype=float)
    finite = np.isfinite(errors)
    converged = None
    if errors.size and finite.all():
        safe_norms = None if norms is None else np.where(np.isfinite(norms), norms, 1e300)
        converged = metrics.steps_to_converge(errors, safe_norms, CONVERGE_TOL, CONVERGE_TOL)
    row["steps_to_converge"] = _nan(converged)
    row["final_error"] = float(errors[-1]) if errors.size else math.nan
    row["note"] = block.note
    row["exceptions"] = block.failures
    row["goal_success"] = float(block.extra.get("goal_success", math.nan))
    row["held_drift"] = float(block.extra.get("held_drift", math.nan))
    row["reference_gap"] = float(block.extra.get("reference_gap", math.nan))
    return row
