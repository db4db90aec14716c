"""Reference problems: seeded random strict-priority hierarchies, for tests and benchmarks.

One generator for ``tests/solve/test_hqp_backends.py`` and
``benchmarks/solver_accuracy.py`` (and ``benchmarks/cascade_forms.py``): random
equality-only levels of raw rows, some rank-deficient (a level's last row a multiple of its
first, 30 % of the levels with two rows or more), conflicting across levels, kept when
their projected levels are conditioned below :data:`MAX_COND`. Plain numpy, drawn from a
seeded ``np.random.Generator``: the same seed gives the same problems, bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Literal

import numpy as np

from diffik.hqp.problem import Hierarchy
from diffik.hqp.projector import projected_condition

#: Problems whose projected levels are worse conditioned than this are left out: there
#: "equal to the closed form" is ill-posed (errors grow with the condition number).
MAX_COND = 1e2


def draw_levels(
    rng: np.random.Generator, nv: int, n_levels: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """One draw of ``n_levels`` random equality levels ``A_k dq = b_k`` on ``nv`` DOFs.

    Args:
        rng: The generator drawn from; per level: its row count ``m`` in 1..nv, ``A``
            of shape (m, nv) standard normal, a rank-deficiency coin (when ``m > 1``) and
            ``b`` of shape (m,) standard normal.
        nv: The number of DOFs.
        n_levels: The number of levels.

    Returns:
        The levels as ``(A, b)`` pairs, in priority order.
    """
    levels = []
    for _ in range(n_levels):
        m = int(rng.integers(1, nv + 1))
        a = rng.normal(size=(m, nv))
        if m > 1 and rng.random() < 0.3:
            a[-1] = a[0] * rng.normal()  # a rank-deficient level
        levels.append((a, rng.normal(size=m)))
    return levels


def well_conditioned(levels: list[tuple[np.ndarray, np.ndarray]], nv: int) -> bool:
    """Whether the projected levels are conditioned below :data:`MAX_COND`."""
    return bool(projected_condition(levels, nv) < MAX_COND)


def random_levels(
    rng: np.random.Generator, nv: int, n_levels: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`draw_levels` drawn again until :func:`well_conditioned`."""
    while True:
        levels = draw_levels(rng, nv, n_levels)
        if well_conditioned(levels, nv):
            return levels


def random_hierarchies(
    count: int, seed: int = 0, *, ill_conditioned: Literal["redraw", "skip"] = "redraw"
) -> Iterator[Hierarchy]:
    """``count`` random hierarchies: nv in 3..10, 2 to 4 levels (:func:`draw_levels`).

    Args:
        count: How many problems are drawn.
        seed: The seed of ``np.random.default_rng``.
        ill_conditioned: ``"redraw"``: an ill-conditioned problem's levels are drawn
            again (same nv and level count), so exactly ``count`` come out (the tests);
            ``"skip"``: it is left out, so fewer may (the accuracy benchmark).

    Yields:
        Each problem as a :class:`~diffik.hqp.problem.Hierarchy` of raw rows.
    """
    rng = np.random.default_rng(seed)
    for _ in range(count):
        nv = int(rng.integers(3, 11))
        n_levels = int(rng.integers(2, 5))
        if ill_conditioned == "redraw":
            yield Hierarchy.from_arrays(random_levels(rng, nv, n_levels), nv=nv)
            continue
        levels = draw_levels(rng, nv, n_levels)
        if well_conditioned(levels, nv):
            yield Hierarchy.from_arrays(levels, nv=nv)
