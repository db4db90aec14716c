"""report.md and headline.md from the CSV rows, in the spirit of qpsolvers' benchmark.

The report has a header (versions of diffik, mujoco, mink, qpsolvers and the
solvers; CPU; date), the method, the scenarios, the targets and whether they
are met, one titled table per metric (:mod:`diffik.bench.tables`), the
figures (:mod:`diffik.bench.figures`), the real-robot section
(:mod:`diffik.bench.robot_report`, its rows kept out of the generic tables, whose
ratios are to the numpy baseline), a "known limitations" section generated
from what was measured, and an optional closing note. headline.md is the short
table of targets for the README.
"""

from __future__ import annotations

import importlib.metadata
import math
import platform
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .figures import write_figures
from .methods import BASELINE
from .tables import (
    FAILURE_PENALTY,
    TIME_SHIFT_US,
    aggregate,
    fmt_pct,
    fmt_ratio,
    fmt_sci,
    fmt_time,
    method_keys,
    metric_table,
    steps_cell,
    table,
)
from .targets import Check, Key, checks, label, select, tight_keys
from .timing import REPLAY_TOL, TIMING_PASSES

Row = Mapping[str, Any]
#: Packages whose versions head the report.
PACKAGES = ("diffik", "mujoco", "mink", "qpsolvers", "numpy", "scipy")
#: qpsolvers name -> distribution name, for the solver versions.
SOLVER_PACKAGES = {
    "clarabel": "clarabel",
    "cvxopt": "cvxopt",
    "daqp": "daqp",
    "ecos": "ecos",
    "highs": "highspy",
    "osqp": "osqp",
    "piqp": "piqp",
    "proxqp": "proxsuite",
    "pyqpmad": "pyqpmad",
    "qpalm": "qpalm",
    "quadprog": "quadprog",
    "scs": "scs",
}
METHOD_TEXT = (
    "Every scenario is a closed-loop kinematic run (MuJoCo's `mj_integratePos`). A run (round) "
    "runs one block per method: a fresh episode of consecutive control steps; the method order "
    "is rotated between rounds, and all methods of a scenario run in one process (the scaling "
    "arms share one, as do the 2/3/4-level hierarchies and the robots, their rounds and "
    "passes interleaved run by run). The step time is the wall time of one "
    "control step: configuration update, building the levels and solving; each block is timed "
    f"in {TIMING_PASSES} passes (after the rounds, the others replay its states, whose answers "
    f"must be the first pass's to {REPLAY_TOL:g} rad, interleaved across methods and runs) "
    "and a step's "
    "time is its fastest pass, so that the shared machine's slow phases, seconds long, do "
    "not fall on one method's block only. Residuals, leakage "
    "and violation are evaluated untimed on the scenario's own rows. Leakage: level 1's "
    "residual with the lower levels present minus level 1 solved alone (same method, limits "
    "and configuration), worst step. Violation: the largest `G dq - h` of the hard limits "
    "(joint range, joint velocity). Steps to converge: the seed's rule `|e| < 1e-3` and "
    "`|dq| < 1e-3` (tracking: `|e| < 1e-3`). Ratios compare the median step times of two "
    "methods measured in the same worker and run. Shifted geometric means use a shift of "
    f"{TIME_SHIFT_US:g} us; a method with no time on a scenario counts {FAILURE_PENALTY:g} "
    "times that scenario's slowest."
)
BREAKDOWN_TEXT = (
    "update: targets and `configuration.update` (timed with the step); build: "
    "`diffik.build_hierarchy` (mink: `mink.build_ik`, its tasks and limits); solve: "
    "`diffik.solve_hierarchy` (mink: `qpsolvers.solve_problem`). Build and solve are measured "
    "by building and solving the same step again, so they need not add up to the step."
)
STANDING_LIMITATIONS = (
    "Timings come from a shared 2-core machine: medians are robust, p99s are not; ratios are "
    "only formed between rows of one worker and one run.",
    "The closed form runs without limits (it cannot take inequality rows): its violation "
    "column is what ignoring the limits costs, not a bug.",
    "The numpy baseline knows only the seed's two levels (tip position, joint target) and no "
    "limits; on other scenarios its quality columns describe that step, not the scenario's "
    "hierarchy.",
    "Leakage is measured on the steps a method solved only: a method that fails often (see "
    "above) shows its leakage over few steps.",
    "The weighted peer (mink) runs with its solvers' default settings, as a mink user would.",
)


def version(dist: str) -> str:
    """The installed version of a distribution, or ``"not installed"``."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's ``model name`` from /proc/cpuinfo with the core count, else platform's."""
    try:
        lines = cpuinfo.read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    names = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")]
    return f"{names[0]} ({len(names)} cores)" if names else platform.machine()


def _verdict(check: Check) -> str:
    return {True: "met", False: "**missed**", None: "not measured"}[check.met]


def _value(check: Check) -> str:
    if check.value is None:
        return "—"
    if check.unit == "us":
        return f"{check.value:.0f} us"
    return fmt_sci(check.value) if check.threshold < 1e-3 else f"{check.value:.2f}"


def _bound(check: Check) -> str:
    if check.unit == "us":
        return f"{check.threshold:.0f} us"
    return f"{check.threshold:.0e}" if check.threshold < 1e-3 else f"{check.threshold:.2f}"


def headline(rows: Sequence[Row]) -> str:
    """The short table of the targets for the README."""
    body = [[c.name, _value(c), _bound(c), _verdict(c)] for c in checks(rows)]
    return table(["target", "measured", "bound", ""], body, "lrrl") + "\n"


def limitations(rows: Sequence[Row], found: Sequence[Check], keys: Sequence[Key]) -> list[str]:
    """Missed and unmeasured targets, methods that failed steps, standing caveats."""
    out = []
    for c in found:
        if c.met is False:
            out.append(
                f"- **Target missed**: {c.name}: measured {_value(c)}, bound {_bound(c)} "
                f"({c.detail})."
            )
        elif c.met is None:
            out.append(f"- **Target not measured**: {c.name} ({c.detail}).")
    for s in scenario_order(rows):
        for k in keys:
            sel = select(rows, s, k)
            rate = aggregate(sel, "success_rate", "mean")
            if sel and math.isfinite(rate) and rate < 1.0:
                note = next((str(r["note"]) for r in sel if r["note"]), "")
                out.append(
                    f"- {label(k)} failed {100 * (1 - rate):.0f} % of the steps of {s}"
                    + (f": `{note}`" if note else "")
                    + "."
                )
    tight = ", ".join(sorted(label(k) for k in tight_keys()))
    out += [f"- {text}" for text in STANDING_LIMITATIONS]
    out.append(f"- Tight backends (`diffik.solve.registry.tight_solvers()`): {tight}.")
    return out


def scenario_order(rows: Sequence[Row]) -> list[str]:
    """The scenarios of ``rows`` in catalogue order, unknown ones last (as first seen)."""
    from .scenarios import SCENARIOS

    seen = list(dict.fromkeys(str(r["scenario"]) for r in rows))
    rank = {name: i for i, name in enumerate(SCENARIOS)}
    return sorted(seen, key=lambda s: (rank.get(s, len(rank)), seen.index(s)))


def _scenario_rows(rows: Sequence[Row], scenarios: Sequence[str]) -> list[list[str]]:
    from .scenarios import SCENARIOS

    body = []
    for s in scenarios:
        sel = [r for r in rows if r["scenario"] == s]
        runs = {(r["session"], r["run"]) for r in sel if (r["method"], r["solver"]) == BASELINE}
        info = SCENARIOS[s].description if s in SCENARIOS else ""
        first = sel[0]
        body.append([s, str(first["scene"]), str(first["levels"]), str(first["steps"]),
                     str(len(runs)), info])  # fmt: skip
    return body


def _metric_sections(
    rows: Sequence[Row], keys: Sequence[Key], scenarios: Sequence[str]
) -> list[str]:
    levels = {str(r["scenario"]): int(r["levels"]) for r in rows}
    sections: list[tuple[str, str, str, Callable[[float], str], bool]] = [
        ("Step time, median [us]", "t_median_us", "median", fmt_time, True),
        ("Step time, p95 [us]", "t_p95_us", "median", fmt_time, True),
        ("Step time, p99 [us]", "t_p99_us", "median", fmt_time, True),
        ("Step time / numpy baseline of the same run", "ratio_to_baseline", "median", fmt_ratio,
         False),
        ("Success rate [% of steps]", "success_rate", "mean", fmt_pct, False),
        ("Priority leakage (worst step)", "leakage", "max", fmt_sci, False),
        ("Largest limit violation [rad]", "violation", "max", fmt_sci, False),
    ]  # fmt: skip
    sections += [
        (f"Level {k} residual at the last step", f"res{k}_final", "median", fmt_sci, False)
        for k in range(1, 5)
    ]
    md = []
    for title, column, how, fmt, sgm in sections:
        cols = list(scenarios)
        if column.startswith("res"):
            cols = [s for s in scenarios if levels[s] >= int(column[3])]
        if cols:
            md += [f"### {title}", "", metric_table(rows, keys, cols, column, how, fmt, sgm), ""]
    steps = [[label(k), *(steps_cell(select(rows, s, k)) for s in scenarios)] for k in keys]
    md += ["### Steps to converge (median over runs; never: not within the run)", ""]
    md += [table(["method", *scenarios], steps), ""]
    return md


#: Scenarios and methods of the time breakdown table.
BREAKDOWN_SCENARIOS = ("seed", "arm7-seed", "arm7-poses", "scale-planar3", "scale-planar50")


def breakdown_table(rows: Sequence[Row]) -> str | None:
    """Median update, build and solve times [us] next to the whole step, or None without data."""
    from .targets import CASCADE_DAQP, CLOSED_FORM, HDAQP, MINK_DAQP

    body = []
    for s in BREAKDOWN_SCENARIOS:
        for key in (HDAQP, CASCADE_DAQP, CLOSED_FORM, MINK_DAQP, BASELINE):
            sel = select(rows, s, key)
            if sel:
                cells = [aggregate(sel, c) for c in ("t_update_us", "t_build_us", "t_solve_us")]
                total = aggregate(sel, "t_median_us")
                body.append([s, label(key), *map(fmt_time, cells), fmt_time(total)])
    head = ["scenario", "method", "update", "build", "solve", "step"]
    return table(head, body, "llrrrr") if body else None


def write_report(
    out: Path,
    rows: Sequence[Row],
    traces: Mapping[str, Mapping[str, Any]] | None = None,
    notes: str | None = None,
) -> Path:
    """Write report.md, headline.md and the figures under ``out``; return report.md's path.

    Args:
        out: output directory.
        rows: every CSV row (:func:`diffik.bench.store.read_rows`).
        traces: residual traces (default: ``out/traces.json`` if present).
        notes: markdown for the closing note (why targets are missed), or None.
    """
    from .robot_report import drift_figure, is_robot, robot_section
    from .store import read_traces

    out.mkdir(parents=True, exist_ok=True)
    traces = read_traces(out / "traces.json") if traces is None else traces
    all_rows, robot_rows = rows, [r for r in rows if is_robot(str(r["scenario"]))]
    rows = [r for r in rows if not is_robot(str(r["scenario"]))]
    keys = method_keys(rows)
    scenarios = scenario_order(rows)
    found = checks(all_rows)  # the robot targets select their own rows
    figures = write_figures(out, rows, traces, keys) if rows else {}
    drift = drift_figure(robot_rows, out / "robot_drift.png")
    sessions = sorted({str(r["session"]) for r in all_rows})
    header = [[name, version(name)] for name in PACKAGES]
    header += [
        ["Date", datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")],
        ["CPU", cpu_model()],
        ["Rows", str(len(all_rows))],
        ["Sessions", ", ".join(sessions) or "—"],
        ["Workers", str(len({str(r["worker"]) for r in all_rows}))],
    ]
    solvers = [[s, d, version(d)] for s, d in SOLVER_PACKAGES.items()]
    checks_body = [[c.name, _value(c), _bound(c), _verdict(c), c.detail] for c in found]
    md = ["# diffik benchmark", "", table(["", ""], header, "ll"), ""]
    md += ["## Method", "", METHOD_TEXT, ""]
    md += ["## Solvers", "", table(["solver", "package", "version"], solvers, "lll"), ""]
    md += ["## Scenarios", ""]
    head = ["scenario", "scene", "levels", "steps", "runs", ""]
    md += [table(head, _scenario_rows(rows, scenarios), "llrrrl"), ""]
    head = ["target", "measured", "bound", "", "how"]
    md += ["## Targets", "", table(head, checks_body, "lrrll"), ""]
    md += ["## Results by metric", "", *_metric_sections(rows, keys, scenarios)]
    split = breakdown_table(rows)
    if split:
        md += ["### Where the time goes (medians [us])", "", BREAKDOWN_TEXT, "", split, ""]
    if figures:
        md += ["## Figures", ""]
        for title, path in figures.items():
            md += [f"### {title}", "", f"![{title}]({path.name})", ""]
    md += robot_section(robot_rows, drift)
    md += ["## Known limitations", "", *limitations(rows, found, keys), ""]
    if notes:
        md += ["## Closing note", "", notes.strip(), ""]
    path = out / "report.md"
    path.write_text("\n".join(md))
    (out / "headline.md").write_text(headline(all_rows))
    return path
