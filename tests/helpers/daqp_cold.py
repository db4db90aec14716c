"""DAQP's exit flag for a hierarchy solved cold, outside diffik's retries (the captured
steps of tests/solve/test_hdaqp_flags.py and tests/solve/test_hdaqp_exact.py)."""

import daqp

import diffik.solve.backends.hdaqp as hdaqp
from diffik.hqp.problem import Hierarchy


def cold_flag(hierarchy: Hierarchy, **settings: float) -> int:
    """The exit flag of one fresh ``daqp.solve`` of ``hierarchy``'s lifted problem."""
    p = hdaqp.lift(hierarchy)
    _, _, flag, _ = daqp.solve(
        p["H"], p["f"], p["A"], p["bupper"], p["blower"], p["sense"],
        break_points=p["break_points"], **settings,
    )  # fmt: skip
    return int(flag)
