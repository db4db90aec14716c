"""The soak, sized for CI: random arms, targets, limits and every tight solver, a few
thousand control steps, not one non-finite command, limit breach or escaped exception.

The engine is ``benchmarks/soak.py`` (the long run writes ``benchmarks/results/soak.md``);
each case is drawn from a seeded generator, and hypothesis draws the seeds.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diffik.solve.registry import tight_solvers

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "soak.py"
_SPEC = importlib.util.spec_from_file_location("diffik_soak", _PATH)
assert _SPEC is not None and _SPEC.loader is not None
soak: Any = importlib.util.module_from_spec(_SPEC)
sys.modules["diffik_soak"] = soak  # dataclasses look their module up there
_SPEC.loader.exec_module(soak)


def _assert_clean(results: list[Any]) -> dict[str, Any]:
    t = soak.totals(results)
    assert t["exceptions"] == 0, [r.exception for r in results if r.exception]
    assert t["non_finite"] == 0
    assert t["velocity_excess"] <= 1.0  # within the answering solver's tolerance
    assert t["range_excess"] <= 1.0
    assert t["recovering"] == t["outside"]  # starts outside the range come back
    return t


def test_a_ci_sized_soak_over_every_tight_solver() -> None:
    results = soak.soak(3200, seed=7, steps_per_case=200)
    t = _assert_clean(results)
    assert t["steps"] == 3200 and t["cases"] == 16
    assert {r.case.solver for r in results} == set(tight_solvers())
    assert t["unreachable"] >= 2 and any(r.case.scene == "arm7" for r in results)
    assert t["outside"] >= 1 and t["guard_steps"] > 0
    # The closed form cannot honour active limits: its steps at a limit fall back.
    closed = [r for r in results if r.case.solver == "closed-form"]
    assert sum(r.fallbacks["solver"] for r in closed) > 0
    text = soak.markdown(results, 7)
    assert "| non-finite velocities (must be 0) | 0 |" in text
    assert "| exceptions escaped the loop (must be 0) | 0 |" in text


@settings(derandomize=True, max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(tight_solvers()))
def test_random_cases_keep_every_command_finite_and_within_the_limits(
    seed: int, solver: str
) -> None:
    result = soak.run_case(soak.make_case(seed, solver, 150))
    assert result.exception is None, result.exception
    assert result.steps == 150 and result.non_finite == 0
    assert result.velocity_excess <= 1.0 and result.range_excess <= 1.0


@pytest.mark.parametrize("seed", [3, 11])
def test_starts_outside_the_range_recover_in_the_soak(seed: int) -> None:
    case = soak.make_case(seed, "hdaqp", 1500)
    case.q0[0] = case.model.jnt_range[0, 1] + 0.5  # half a radian past joint 1's upper bound
    case.outside = True
    result = soak.run_case(case)
    assert result.exception is None and result.non_finite == 0
    assert result.velocity_excess <= 1.0
    assert result.recovering and result.recovered
