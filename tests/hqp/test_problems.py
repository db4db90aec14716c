"""The reference problems of :mod:`diffik.hqp.problems`: seeded, well conditioned, counted."""

from __future__ import annotations

import numpy as np

from diffik.hqp.problems import MAX_COND, random_hierarchies
from diffik.hqp.projector import projected_condition


def _arrays(h) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(lv.A, lv.b) for lv in h.levels]


def test_redraw_gives_count_problems_all_conditioned_below_max_cond() -> None:
    problems = list(random_hierarchies(24, seed=3))
    assert len(problems) == 24
    for h in problems:
        assert 3 <= h.nv <= 10 and 2 <= len(h.levels) <= 4
        assert projected_condition(_arrays(h), h.nv) < MAX_COND


def test_skip_leaves_out_the_ill_conditioned_draws_of_the_same_sequence() -> None:
    skipped = list(random_hierarchies(200, ill_conditioned="skip"))
    assert len(skipped) == 195  # 5 of the 200 draws of seed 0 exceed MAX_COND
    assert all(projected_condition(_arrays(h), h.nv) < MAX_COND for h in skipped)


def test_the_same_seed_gives_the_same_problems_bit_for_bit() -> None:
    first, second = random_hierarchies(5, seed=11), random_hierarchies(5, seed=11)
    for a, b in zip(first, second, strict=True):
        for (a1, b1), (a2, b2) in zip(_arrays(a), _arrays(b), strict=True):
            assert np.array_equal(a1, a2) and np.array_equal(b1, b2)
    other = next(random_hierarchies(1, seed=12))
    assert not np.array_equal(next(random_hierarchies(1, seed=11)).levels[0].A, other.levels[0].A)
