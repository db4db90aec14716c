"""The sweep's block protocol for plain callables (benchmarks/step_time.py uses it)."""

import numpy as np

from diffik.bench.timing import rotated, time_blocks


def test_rotated_shifts_left_by_the_round() -> None:
    assert rotated(["a", "b", "c"], 0) == ["a", "b", "c"]
    assert rotated(["a", "b", "c"], 1) == ["b", "c", "a"]
    assert rotated(["a", "b", "c"], 5) == ["c", "a", "b"]
    assert rotated([], 3) == []


def test_time_blocks_warms_up_then_rotates_the_order_between_rounds() -> None:
    calls: list[tuple[str, int]] = []
    steps = {name: (lambda x, name=name: calls.append((name, x))) for name in "abc"}
    times = time_blocks(steps, [10, 11, 12], rounds=4, warmup=2)
    warm, timed = calls[:6], calls[6:]
    assert warm == [(n, x) for n in "abc" for x in (10, 11)]
    blocks = [timed[i : i + 3] for i in range(0, len(timed), 3)]
    assert len(blocks) == 12 and all([x for _, x in b] == [10, 11, 12] for b in blocks)
    order = [b[0][0] for b in blocks]
    assert order == list("abcbcacababc")
    assert set(times) == set("abc")
    for t in times.values():
        assert t.shape == (4,) and np.all(np.isfinite(t)) and np.all(t >= 0.0)
