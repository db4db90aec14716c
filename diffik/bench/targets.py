"""The issue's targets, checked on the CSV rows, and the aggregation the report shares.

Timing ratios compare two rows of one run measured in one worker in one
session (same ``session``, ``worker`` and ``run``): ``t_a / t_b`` of their
median step times, then the median over runs. Two methods of the same
scenario measured in different sessions are still comparable through their
ratios to the numpy baseline of their own run (the baseline cancels); two
scenarios measured in different workers are not, and the check says so.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..solve.registry import tight_solvers
from .methods import BASELINE, MINK_WEIGHTS, mink_method_name

Key = tuple[str, str]
Row = Mapping[str, Any]

HDAQP: Key = ("hdaqp", "hdaqp")
CASCADE_DAQP: Key = ("cascade", "daqp")
CLOSED_FORM: Key = ("closed-form", "closed-form")
#: The weighted peer the timing targets compare with (its time hardly depends on the weight).
MINK_DAQP: Key = (mink_method_name(1e-2), "daqp")
#: Leakage at or below this counts as strict.
LEAKAGE_TARGET = 1e-9


@dataclass(frozen=True)
class Check:
    """One target: what was measured against what was asked.

    Attributes:
        name: the target, as the issue states it.
        value: the measured figure, or None if it could not be measured.
        threshold: the bound the figure must not exceed.
        unit: unit of value and threshold (``""`` for a ratio).
        detail: how the figure was obtained, or why it is missing.
    """

    name: str
    value: float | None
    threshold: float
    unit: str
    detail: str

    @property
    def met(self) -> bool | None:
        """True if measured and within the threshold, None if not measured."""
        return None if self.value is None else self.value <= self.threshold


def label(key: Key) -> str:
    """``"hdaqp"``, ``"cascade/daqp"``, ``"mink-1e-02/daqp"``, ``"numpy-pinv"``."""
    method, solver = key
    return method if method == solver or key == BASELINE else f"{method}/{solver}"


def tight_keys() -> list[Key]:
    """The method keys of diffik's tight backends (``diffik.solve.registry.tight_solvers``)."""
    return [(s, s) if s in ("hdaqp", "closed-form") else ("cascade", s) for s in tight_solvers()]


def select(rows: Iterable[Row], scenario: str, key: Key) -> list[Row]:
    """The rows of one scenario and method."""
    return [r for r in rows if r["scenario"] == scenario and (r["method"], r["solver"]) == key]


def _finite(values: Iterable[float]) -> list[float]:
    return [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]


def paired_ratio(
    rows: Sequence[Row],
    a: Key,
    b: Key,
    scenario_a: str,
    scenario_b: str | None = None,
    column: str = "t_median_us",
) -> tuple[float | None, str]:
    """Median over runs of ``column(a) / column(b)``, pairing rows of one worker and run.

    Returns:
        ``(ratio or None, how it was paired)``.
    """
    scenario_b = scenario_b or scenario_a
    rows_b = {(r["session"], r["worker"], r["run"]): r for r in select(rows, scenario_b, b)}
    ratios = []
    for r in select(rows, scenario_a, a):
        other = rows_b.get((r["session"], r["worker"], r["run"]))
        if other is not None:
            ratios.append(r[column] / other[column])
    ratios = _finite(ratios)
    if ratios:
        return float(np.median(ratios)), f"median of {len(ratios)} same-worker runs"
    if scenario_b == scenario_a and column == "t_median_us":
        by_run = {r["run"]: r["ratio_to_baseline"] for r in select(rows, scenario_b, b)}
        ratios = _finite(
            r["ratio_to_baseline"] / by_run[r["run"]]
            for r in select(rows, scenario_a, a)
            if r["run"] in by_run
        )
        if ratios:
            return float(np.median(ratios)), "via each run's numpy baseline (other sessions)"
    return None, f"no run of {label(a)} and {label(b)} measured in one worker"


def _ratio_check(
    rows: Sequence[Row], name: str, a: Key, b: Key, scenario: str, bound: float
) -> Check:
    value, how = paired_ratio(rows, a, b, scenario)
    return Check(name, value, bound, "", f"{label(a)} / {label(b)} on {scenario}: {how}")


def max_leakage(rows: Iterable[Row], key: Key, scenario: str | None = None) -> float | None:
    """Largest leakage of a method over its rows (one scenario, or all)."""
    values = _finite(
        r["leakage"]
        for r in rows
        if (r["method"], r["solver"]) == key and (scenario is None or r["scenario"] == scenario)
    )
    return max(values) if values else None


def checks(rows: Sequence[Row]) -> list[Check]:
    """Every target of the issue, checked on ``rows``."""
    out = [
        _ratio_check(rows, "DAQP hierarchy <= 0.5 x mink (daqp), planar3 seed levels + limits",
                     HDAQP, MINK_DAQP, "seed", 0.5),
        _ratio_check(rows, "DAQP hierarchy <= 0.5 x mink (daqp), arm7 seed levels + limits",
                     HDAQP, MINK_DAQP, "arm7-seed", 0.5),
        _ratio_check(rows, "cascade (daqp) <= 1.0 x mink (daqp), planar3",
                     CASCADE_DAQP, MINK_DAQP, "seed", 1.0),
        _ratio_check(rows, "cascade (daqp) <= 1.0 x mink (daqp), arm7",
                     CASCADE_DAQP, MINK_DAQP, "arm7-seed", 1.0),
        _ratio_check(rows, "closed form <= 0.75 x numpy pinv projector step, planar3",
                     CLOSED_FORM, BASELINE, "seed", 0.75),
    ]  # fmt: skip
    p99 = _finite(r["t_p99_us"] for r in select(rows, "arm7-poses", HDAQP))
    out.append(
        Check(
            "arm7, three levels (pose, posture, damping), all limits: p99 <= 1 ms",
            float(np.median(p99)) if p99 else None,
            1000.0,
            "us",
            f"hdaqp on arm7-poses, median over {len(p99)} runs of each run's p99"
            + (f" (worst run {max(p99):.0f} us)" if p99 else ""),
        )
    )
    value, how = paired_ratio(rows, HDAQP, HDAQP, "scale-planar50", "scale-planar3")
    out.append(
        Check("50-link planar arm's step <= 2 x the 3-link arm's", value, SCALING_TARGET, "",
              f"hdaqp, scale-planar50 / scale-planar3: {how}")
    )  # fmt: skip
    tight = [(label(k), max_leakage(rows, k)) for k in tight_keys()]
    measured = [(n, v) for n, v in tight if v is not None]
    worst = max(measured, key=lambda nv: nv[1]) if measured else None
    peers = ", ".join(
        f"mink {w:.0e}: {v:.1e}"
        for w in MINK_WEIGHTS
        if (v := max_leakage(rows, (mink_method_name(w), "daqp"))) is not None
    )
    out.append(
        Check(
            "tight backends' leakage < 1e-9 (next to mink's at each posture cost)",
            None if worst is None else worst[1],
            LEAKAGE_TARGET,
            "",
            (f"worst: {worst[0]}" if worst else "no tight backend measured")
            + (f"; mink (daqp), worst over scenarios: {peers}" if peers else ""),
        )
    )
    return out + robot_checks(rows)


#: Issue 11's scaling target (issue 5 asked 3).
SCALING_TARGET = 2.0
#: The robot scenarios' weighted peer and the functional call (diffik.bench.robots).
MINK_STACK: Key = ("mink-stack", "daqp")
SOLVE_IK: Key = ("solve_ik", "hdaqp")
#: Issue 11: diffik.IKSolver (hdaqp) against mink's weighted step, per robot.
ROBOT_TARGETS = (("unitree_g1", 1.0), ("unitree_h1", 1.0), ("aloha", 0.8), ("kuka_iiwa_14", 0.35))
#: Issue 11: a humanoid's p99 step at most this times its median.
P99_RATIO = 2.0


def robot_checks(rows: Sequence[Row]) -> list[Check]:
    """Issue 11's targets on the robot scenarios and arm7 (ratios of one worker and run);
    none when no robot scenario was measured (a sweep without them)."""
    if not any(str(r["scenario"]).startswith("robot-") for r in rows):
        return []
    out = [
        _ratio_check(rows, f"IKSolver (hdaqp) <= {bound:g} x mink's weighted step, {robot}",
                     HDAQP, MINK_STACK, f"robot-{robot}", bound)
        for robot, bound in ROBOT_TARGETS
    ]  # fmt: skip
    out.append(
        _ratio_check(rows, "IKSolver (hdaqp) <= 0.35 x mink (daqp), arm7 pose / posture / damping",
                     HDAQP, MINK_DAQP, "arm7-poses", 0.35)
    )  # fmt: skip
    out.append(
        _ratio_check(rows, "functional solve_ik <= 0.6 x mink's weighted step, kuka_iiwa_14",
                     SOLVE_IK, MINK_STACK, "robot-kuka_iiwa_14", 0.6)
    )  # fmt: skip
    for robot in ("unitree_g1", "unitree_h1"):
        own = _finite(
            r["t_p99_us"] / r["t_median_us"] for r in select(rows, f"robot-{robot}", HDAQP)
        )
        out.append(
            Check(
                f"IKSolver (hdaqp) p99 <= {P99_RATIO:g} x its median, {robot}",
                float(np.median(own)) if own else None,
                P99_RATIO,
                "",
                f"hdaqp on robot-{robot}: median over {len(own)} runs of p99 / median",
            )
        )
    for robot, _ in ROBOT_TARGETS:
        out.append(
            _ratio_check(rows, f"cascade (daqp) <= 1.0 x mink's weighted step, {robot}",
                         CASCADE_DAQP, MINK_STACK, f"robot-{robot}", 1.0)
        )  # fmt: skip
    return out
