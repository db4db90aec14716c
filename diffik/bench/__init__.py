"""diffik's benchmark: backends and solvers against mink and the closed form.

``diffik bench`` (:mod:`diffik.cli.bench`) runs :func:`sweep` over the
scenarios of :mod:`diffik.bench.scenarios` (re-exported by
``benchmarks/scenarios.py``) and writes ``results.csv``, ``report.md``,
``headline.md`` and the figures. The pieces:

- :mod:`~diffik.bench.protocol`: what a scenario, an episode and a method are;
- :mod:`~diffik.bench.episode`, :mod:`~diffik.bench.methods`,
  :mod:`~diffik.bench.scenarios`: the MuJoCo episodes, the compared methods, the catalogue;
- :mod:`~diffik.bench.timing`: one scenario in one process (blocks, rotation, rows);
- :mod:`~diffik.bench.runner`: the sweep (skip measured rows, process pool, Dask);
- :mod:`~diffik.bench.metrics`, :mod:`~diffik.bench.targets`: the numbers and the targets;
- :mod:`~diffik.bench.store`, :mod:`~diffik.bench.tables`, :mod:`~diffik.bench.report`,
  :mod:`~diffik.bench.figures`: the CSV, the markdown, the PNGs.
"""

from .metrics import (
    StepTimes,
    leakage,
    level_residual,
    normalized_sgm,
    shifted_geometric_mean,
    step_time_stats,
    steps_to_converge,
    violation,
)
from .protocol import Episode, Evaluation, Method, Scenario
from .report import write_report
from .runner import SweepOptions, SweepResult, sweep
from .store import COLUMNS, append_rows, read_rows

__all__ = [
    "COLUMNS",
    "Episode",
    "Evaluation",
    "Method",
    "Scenario",
    "StepTimes",
    "SweepOptions",
    "SweepResult",
    "append_rows",
    "leakage",
    "level_residual",
    "normalized_sgm",
    "read_rows",
    "shifted_geometric_mean",
    "step_time_stats",
    "steps_to_converge",
    "sweep",
    "violation",
    "write_report",
]
