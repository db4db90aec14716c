r"""Benchmark metrics on plain arrays: step times, residuals, leakage, violation.

Everything here is a pure function of numbers a run recorded, so it can be
checked on hand-made data.

- Step-time statistics: median, 95th and 99th percentiles of the per-step wall
  times [s] (linear interpolation between order statistics, numpy's default).
- Residual of one level at a step ``dq`` (nv,), rows ``A dq = b`` and
  ``C dq <= d``:

  .. math:: r = \sqrt{|A\,dq - b|^2 + |\max(C\,dq - d, 0)|^2}

- Priority leakage at one step: level 1's residual with the lower levels
  present minus its residual when level 1 is solved alone at the same
  configuration, ``max(r_1^{with} - r_1^{alone}, 0)``; a run reports the largest
  value over its steps. A strict hierarchy has zero leakage (up to solver
  tolerance); a weighted sum trades level 1 against the lower levels.
- Limit violation of the hard rows ``G dq <= h``: ``max(max(G dq - h), 0)``.
- Shifted geometric mean (as in qpsolvers' benchmark):
  ``sgm(x; s) = exp(mean(log(x_i + s))) - s``; a shift ``s > 0`` keeps tiny
  values from dominating the ranking.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..exceptions import InvalidInput

# The one residual and violation (of the report), re-exported for the benchmark.
from ..hqp.results import level_residual as level_residual
from ..hqp.results import violation as violation


@dataclass(frozen=True)
class StepTimes:
    """Statistics of per-step wall times, all in [s].

    Attributes:
        median: the median step time.
        p95: the 95th percentile.
        p99: the 99th percentile.
        mean: the mean.
        count: number of steps measured.
    """

    median: float
    p95: float
    p99: float
    mean: float
    count: int


def _finite_1d(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size == 0:
        raise InvalidInput(f"{name} must be a non-empty 1-D sequence, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInput(f"{name} must be finite, got {array.tolist()!r}")
    return array


def step_time_stats(times: Sequence[float] | np.ndarray) -> StepTimes:
    """Median, p95, p99 and mean of per-step wall times ``times`` (n,) [s]."""
    array = _finite_1d(times, "times")
    if np.any(array < 0):
        raise InvalidInput(f"times must be >= 0 [s], got min {array.min()!r}")
    p50, p95, p99 = np.percentile(array, [50.0, 95.0, 99.0])
    return StepTimes(float(p50), float(p95), float(p99), float(array.mean()), int(array.size))


def leakage(with_lower: Sequence[float] | np.ndarray, alone: Sequence[float] | np.ndarray) -> float:
    """Priority leakage of a run: ``max_t max(r_with[t] - r_alone[t], 0)``.

    Args:
        with_lower: level 1's residual at each step with every level present (n,).
        alone: level 1's residual at the same configurations, level 1 solved alone (n,).

    Returns:
        The largest excess residual over the run (0.0 for a strict method).
    """
    a = _finite_1d(with_lower, "with_lower")
    b = _finite_1d(alone, "alone")
    if a.shape != b.shape:
        raise InvalidInput(
            f"with_lower and alone must have the same length, got {a.size} and {b.size}"
        )
    return float(max(float(np.max(a - b)), 0.0))


def steps_to_converge(
    errors: Sequence[float] | np.ndarray,
    steps: Sequence[float] | np.ndarray | None = None,
    tol: float = 1e-3,
    step_tol: float = 1e-3,
) -> int | None:
    """The seed's stopping rule: first step ``k`` with ``|e_k| < tol`` and ``|dq_k| < step_tol``.

    Args:
        errors: the primary task's error norm at each step (n,).
        steps: the step norm ``|dq_k|`` at each step (n,), or None to test errors only.
        tol: error tolerance (units of the task).
        step_tol: step tolerance [rad].

    Returns:
        The number of steps taken before the rule holds (``k + 1``), or None if it never does.
    """
    e = _finite_1d(errors, "errors")
    ok = e < tol
    if steps is not None:
        s = _finite_1d(steps, "steps")
        if s.shape != e.shape:
            raise InvalidInput(
                f"errors and steps must have the same length, got {e.size} and {s.size}"
            )
        ok &= s < step_tol
    hits = np.flatnonzero(ok)
    return int(hits[0]) + 1 if hits.size else None


def shifted_geometric_mean(values: Sequence[float] | np.ndarray, shift: float) -> float:
    """``exp(mean(log(x_i + shift))) - shift`` of non-negative values (n,)."""
    x = _finite_1d(values, "values")
    if not (math.isfinite(shift) and shift > 0):
        raise InvalidInput(f"shift must be positive and finite, got {shift!r}")
    if np.any(x < 0):
        raise InvalidInput(f"values must be >= 0, got min {x.min()!r}")
    return float(np.exp(np.mean(np.log(x + shift))) - shift)


def normalized_sgm(table: Mapping[str, Sequence[float]], shift: float) -> dict[str, float]:
    """Shifted geometric means of each entry, divided by the smallest, so the best is 1.0.

    Args:
        table: ``{name: values}``; every entry must hold the same problems in the same order.
        shift: the shift of :func:`shifted_geometric_mean` (units of the values).

    Returns:
        ``{name: sgm(values) / min over names of sgm}``.
    """
    if not table:
        raise InvalidInput("table is empty: expected at least one named sequence of values")
    lengths = {name: len(v) for name, v in table.items()}
    if len(set(lengths.values())) != 1:
        raise InvalidInput(f"every entry must have the same number of values, got {lengths}")
    means = {name: shifted_geometric_mean(v, shift) for name, v in table.items()}
    best = min(means.values())
    if best <= 0:
        raise InvalidInput(
            f"the best shifted geometric mean is {best!r}: cannot normalize by a non-positive value"
        )
    return {name: m / best for name, m in means.items()}
