"""The report's real-robot section and its figure of level-1 drift, diffik against mink.

:func:`robot_section` renders one table per Menagerie robot (``robot-<name>`` scenarios of
:mod:`diffik.bench.robots`): per method, the goals reached, exceptions, worst hard-limit
violation, level-1 drift, feet/CoM drift (humanoids), the gap to the reference cascades,
step time median and p99, and the ratio to mink's weighted step of the same run and
worker. A robot without rows says why (its Menagerie model unavailable, or not run in
this sweep). :func:`drift_figure` draws the level-1 drift per robot on a log axis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..viz.common import new_figure
from . import robots
from .tables import aggregate, fmt_pct, fmt_ratio, fmt_sci, fmt_time, table
from .targets import Key, label, select

Row = Mapping[str, Any]
#: Smallest drift drawn on the log axis.
FLOOR = 1e-17
#: The diffik methods the figure draws next to mink.
FIGURE_KEYS: tuple[Key, ...] = (("hdaqp", "hdaqp"), ("cascade", "daqp"))

INTRO = (
    "Menagerie robots with diffik's standard stacks (`diffik.make_stack`), closed loop, "
    f"kinematic, dt {robots.DT} s, from the home keyframe; {robots.GOALS} random reachable "
    f"goals per run, {robots.STEPS_PER_GOAL} steps each, seeded by the run index (every "
    "method sees the same goals). Arm and dual arm: the goal poses are the FK of a random "
    f"configuration near home (each joint +-{robots.JOINT_SPREAD} rad, within 90 % of its "
    "range); humanoids: each hand's target is its stand-pose position plus a random offset "
    f"of norm up to {100 * robots.HAND_OFFSET:.0f} cm, the feet and CoM held. A goal is "
    f"reached when, at the end of its segment, every goal frame is within "
    f"{1e3 * robots.POSITION_TOL:g} mm (and, with an orientation, {robots.ORIENTATION_TOL:g} "
    f"rad) of its target; on a humanoid only if the feet and CoM also stayed within "
    f"{1e3 * robots.HELD_TOL:g} mm of their start over the segment. mink: `mink.solve_ik` "
    "with daqp on `stack.weighted(posture_cost=1e-2)` and the stack's limits: the tasks of "
    "levels 1 and 2 at their own cost, the posture at 1e-2 (the stack's semantics, not the "
    "`weight**k` of the generic `mink-<w>` rows above). Level-1 drift: level 1's residual "
    "with every level minus level 1 solved alone (same method, limits, configuration), worst "
    "step over the runs. Feet/CoM drift: largest distance of a foot or the CoM from its start "
    "over an episode [m]. Violation: the largest `G dq - h` of the hard limits (joint range, "
    "joint velocity, collision avoidance). Ratio: median step over mink's median step, same "
    "run and worker, median over runs. Exceptions: steps that raised, summed over runs (the "
    "robot then holds still for that step; step times and drift cover the steps that "
    "returned). diffik's methods are `diffik.IKSolver` with the backend named, so a failing "
    "backend raises instead of falling back. Gap to the cascades: every "
    f"{robots.REFERENCE_EVERY}th step, untimed, the method's step against quadprog's and "
    "pyqpmad's cascades (diffik's, an independent QP each) on the same rows, where the two "
    f"agree to {robots.REFERENCE_AGREE:g} rad: the largest `|dq - dq_ref|` [rad] to the "
    "nearer, over the runs (for mink: how far its weights put the step from the strict "
    "optimum; for those two cascades: their distance from each other)."
)
HEAD = [
    "method",
    "goals reached [%]",
    "exceptions",
    "worst violation",
    "level-1 drift",
    "feet/CoM drift [m]",
    "gap to the cascades [rad]",
    "median [us]",
    "p99 [us]",
    "ratio to mink",
]


def is_robot(scenario: str) -> bool:
    """True for a real-robot scenario name (``robot-<name>``)."""
    return scenario.startswith("robot-")


def _keys(rows: Sequence[Row]) -> list[Key]:
    found = list(dict.fromkeys((str(r["method"]), str(r["solver"])) for r in rows))
    order = {k: i for i, k in enumerate(robots.robot_method_keys())}
    return sorted(found, key=lambda k: (order.get(k, len(order)), k))


def _sum(rows: Sequence[Row], column: str) -> float:
    values = [float(r[column]) for r in rows if math.isfinite(float(r[column]))]
    return float(sum(values)) if values else math.nan


def robot_table(rows: Sequence[Row], scenario: str) -> str | None:
    """The table of one robot scenario, or None without rows."""
    sel = [r for r in rows if r["scenario"] == scenario]
    if not sel:
        return None
    body = []
    for key in _keys(sel):
        mine = select(sel, scenario, key)
        exceptions = _sum(mine, "exceptions")
        body.append(
            [
                label(key),
                fmt_pct(aggregate(mine, "goal_success", "mean")),
                "—" if not math.isfinite(exceptions) else f"{exceptions:.0f}",
                fmt_sci(aggregate(mine, "violation", "max")),
                fmt_sci(aggregate(mine, "leakage", "max")),
                fmt_sci(aggregate(mine, "held_drift", "max")),
                fmt_sci(aggregate(mine, "reference_gap", "max")),
                fmt_time(aggregate(mine, "t_median_us")),
                fmt_time(aggregate(mine, "t_p99_us")),
                fmt_ratio(aggregate(mine, "ratio_to_baseline")),
            ]
        )
    return table(HEAD, body)


def _notes(rows: Sequence[Row], scenario: str) -> list[str]:
    out = []
    for key in _keys([r for r in rows if r["scenario"] == scenario]):
        mine = select(rows, scenario, key)
        note = next((str(r["note"]) for r in mine if r["note"]), "")
        if note:
            out.append(f"- {label(key)}: `{note}`")
    return out


def robot_section(rows: Sequence[Row], figure: Path | None = None) -> list[str]:
    """Markdown lines of the section ``## Real robots`` (one subsection per robot)."""
    md = ["## Real robots", "", INTRO, ""]
    for robot, kind in robots.ROBOTS.items():
        scenario = f"robot-{robot}"
        md += [f"### {robot} ({kind} stack)", ""]
        body = robot_table(rows, scenario)
        if body is None:
            reason = robots.unavailable(robot)
            why = (
                f"its Menagerie model is unavailable ({reason})"
                if reason
                else f"not run in this sweep (`diffik bench --scenario {scenario}`)"
            )
            md += [f"Not measured: {why}.", ""]
            continue
        runs = {(r["session"], r["run"]) for r in rows if r["scenario"] == scenario}
        md += [f"{len(runs)} runs of {rows_steps(rows, scenario)} steps.", "", body, ""]
        notes = _notes(rows, scenario)
        if notes:
            md += ["First message of a failed step or a stopped block, per method:", "", *notes, ""]
    if figure is not None:
        md += ["### Level-1 drift, diffik against mink", "", f"![level-1 drift]({figure.name})", ""]
    return md


def rows_steps(rows: Sequence[Row], scenario: str) -> int:
    """The largest step count of a scenario's rows."""
    return max(int(r["steps"]) for r in rows if r["scenario"] == scenario)


def drift_figure(rows: Sequence[Row], path: Path) -> Path | None:
    """Worst level-1 drift per robot: mink against hdaqp and the daqp cascade (log scale).

    Returns None when no robot scenario has rows. Values at or below :data:`FLOOR` are
    drawn at the floor.
    """
    present = [r for r in robots.ROBOTS if any(x["scenario"] == f"robot-{r}" for x in rows)]
    if not present:
        return None
    keys = [robots.MINK_STACK, *FIGURE_KEYS]
    fig = new_figure("bench", figsize=(8, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(keys)
    x = np.arange(len(present))
    for i, key in enumerate(keys):
        values = [aggregate(select(rows, f"robot-{r}", key), "leakage", "max") for r in present]
        heights = [max(v, FLOOR) if math.isfinite(v) else math.nan for v in values]
        name = (
            "mink weighted (posture 1e-2)" if key == robots.MINK_STACK else f"diffik {label(key)}"
        )
        ax.bar(x + (i - (len(keys) - 1) / 2) * width, heights, width, label=name)
    ax.set_xticks(x, present)
    ax.set_yscale("log")
    ax.set_ylim(bottom=FLOOR / 10)
    ax.set_ylabel("level-1 drift (residual: with lower levels - alone)")
    ax.set_title("Level 1 moved by the lower levels, worst step per robot")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=len(keys))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
