"""``benchmarks/step_floor.py``: the floor it measures is of the step IKSolver takes.

The script's "one QP" (the first level as equality rows, the posture as the objective,
the box as simple bounds; no proof, no check) stands for the cheapest call that could
answer an arm's step. Its answer must be ``IKSolver``'s wherever DAQP solves it (the first
level's optimum then meets the box and the QP is the lexicographic problem), and it must
be solved on some of the benchmark's states, else the floor would time a call that never
answers. Its timings are not asserted (no speed in unit tests).
"""

from __future__ import annotations

import math

import pytest

from benchmarks.step_floor import PARTS, measure
from tests.conftest import menagerie_skip_reason


def test_the_one_qp_is_iksolvers_step_where_it_answers() -> None:
    reason = menagerie_skip_reason("kuka_iiwa_14")
    if reason is not None:
        pytest.skip(reason)
    times, gap, solved = measure("kuka_iiwa_14", run=1, every=20, number=1, repeat=1)
    assert set(times) == set(PARTS)
    assert all(len(v) == 9 for v in times.values())  # 180 steps, every 20th
    assert all(math.isfinite(t) and t > 0.0 for v in times.values() for t in v)
    # Solved on the states where the pose is met within the box (5 of 9 here), and
    # then the same step to round-off: 1e-12 rad (measured 3.7e-16; the steps are ~1e-2).
    assert solved >= 3
    assert gap <= 1e-12
