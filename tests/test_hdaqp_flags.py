"""DAQP's hierarchical exit flag 3 (DAQP_EXIT_CONSTRAINED_POINT) on a real humanoid step.

``tests/data/g1_stand_palms.npz`` is the first step of Menagerie's unitree_g1 from its
``stand`` keyframe (nv 43: the free joint's 6 dofs and 37 hinges) with
level 1 both feet (6-D) and the CoM, level 2 both palms' positions offset by up to
12 cm, level 3 the posture (zero rows on the free joint's dofs), hard rows the
ConfigurationLimit and a 3 rad/s VelocityLimit on the hinges, dt 0.01. With DAQP's
default ``sing_tol = 3.7e-11`` this problem stops with flag 3 (a level's inner solve
failed): the loop of that goal failed on every one of its 250 steps.
"""

from __future__ import annotations

from pathlib import Path

import daqp
import numpy as np
import pytest

import diffik
import diffik.hdaqp as hdaqp
from diffik.backends import SOLVERS
from diffik.daqp_layout import fill
from diffik.exceptions import SolverFailure
from diffik.problem import Hierarchy, Level

DATA = Path(__file__).parent / "data" / "g1_stand_palms.npz"


def _g1_step() -> Hierarchy:
    z = np.load(DATA)
    nv = int(z["nv"])
    empty = np.zeros((0, nv))
    levels = [Level(z[f"A{k}"], z[f"b{k}"], empty, np.zeros(0), ()) for k in range(3)]
    rows = slice(0, z["G"].shape[0])
    return Hierarchy(levels, z["G"], z["h"], ("limits",), (rows,), nv)


def _cold(hierarchy: Hierarchy, **settings: float) -> int:
    p = hdaqp.lift(hierarchy)
    _, _, flag, _ = daqp.solve(
        p["H"], p["f"], p["A"], p["bupper"], p["blower"], p["sense"],
        break_points=p["break_points"], **settings,
    )  # fmt: skip
    return int(flag)


def test_default_sing_tol_stops_daqp_at_a_constrained_point() -> None:
    """The reproduction: DAQP 0.11 at its default sing_tol returns flag 3 here, cold."""
    h = _g1_step()
    assert _cold(h, primal_tol=1e-10) == hdaqp.CONSTRAINED_POINT
    assert _cold(h) == hdaqp.CONSTRAINED_POINT  # not the primal_tol of the table either
    assert _cold(h, **SOLVERS["hdaqp"].settings) == 2  # diffik's settings: solved


def test_hdaqp_solves_the_g1_step_as_the_cascades_do() -> None:
    h = _g1_step()
    sol = diffik.solve_hierarchy(h, "hdaqp")
    ref = diffik.solve_hierarchy(h, "quadprog")
    assert sol.fallback is None and sol.backend == "hdaqp"
    assert float((h.G @ sol.dq - h.h).max()) <= 1e-8  # the limits hold
    assert sol.level_residuals[0] <= 1e-9  # both feet and the CoM met
    assert sol.level_residuals[1] == pytest.approx(ref.level_residuals[1], abs=1e-8)
    # Level 3 is extremely sensitive to the limits' tolerance on this step (24 active
    # limit rows): 5e-10 of limit slack moves its residual by 2.5e-3, below the cascade's.
    assert sol.level_residuals[2] <= ref.level_residuals[2] + 1e-6


def test_failure_names_the_daqp_flag() -> None:
    h = _g1_step()
    with pytest.raises(SolverFailure, match=r"DAQP exit flag -?\d \(DAQP_EXIT_[A-Z_]+"):
        diffik.solve_hierarchy(h, "hdaqp", iter_limit=1)
    msg = hdaqp.flag_message(3, cold=True)
    assert msg.startswith("DAQP exit flag 3 (DAQP_EXIT_CONSTRAINED_POINT: ")
    assert msg.endswith(", also from a cold start")


def test_a_failed_warm_solve_is_retried_cold(monkeypatch: pytest.MonkeyPatch) -> None:
    """A reused workspace that stops at flag 3 gets one cold solve, then is rebuilt."""
    h = _g1_step()
    ref = diffik.solve_hierarchy(h, "hdaqp").dq
    calls: list[int] = []

    def stuck(lay: object, settings: object) -> tuple[np.ndarray, int]:
        calls.append(1)
        return np.zeros(1), hdaqp.CONSTRAINED_POINT

    monkeypatch.setattr(hdaqp, "_solve_with_model", stuck)
    dq = diffik.solve_hierarchy(h, "hdaqp").dq
    assert calls == [1]
    np.testing.assert_allclose(dq, ref, atol=1e-12)
    assert fill(h).model is None  # the next warm solve builds a fresh workspace
