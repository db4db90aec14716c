"""The functional calls' builder memo (diffik.hqp.build.reused_builder).

``diffik.solve_ik`` reuses the checks and the row layout of its last call on the same
task and limit objects; the answers must be those of a fresh build, bit for bit, in any
order of calls (no workspace: every solve starts cold), and any change of objects must
give a new builder.
"""

from __future__ import annotations

import threading
from typing import Any

import mink
import numpy as np

import diffik
from diffik.hqp.build import BUILDER_ATTR, MEMO_BUILDERS, reused_builder
from diffik.solve.api import run_solve


def _arm7() -> tuple[Any, mink.Configuration, list[list[Any]], list[Any]]:
    model = diffik.load_scene("arm7")
    cfg = mink.Configuration(model, np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0]))
    tip = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0, gain=0.5)
    target = cfg.get_transform_frame_to_world("tip", "site")
    tip.set_target(mink.SE3.from_translation(np.array([0.1, 0.05, -0.1])) @ target)
    posture = mink.PostureTask(model, cost=1.0)
    posture.set_target_from_configuration(cfg)
    limits = [mink.ConfigurationLimit(model), diffik.velocity_limit(model)]
    return model, cfg, [[tip], [posture]], limits


def _fresh(cfg: mink.Configuration, levels: list[list[Any]], limits: list[Any]) -> np.ndarray:
    """The velocity through a throwaway builder (build_hierarchy keeps no memo)."""
    h = diffik.build_hierarchy(cfg, levels, 0.01, limits)
    return run_solve(h, None, {}, None).dq / 0.01


def test_solve_ik_answers_as_a_fresh_build_in_any_order() -> None:
    model, cfg, levels, limits = _arm7()
    rng = np.random.default_rng(0)
    qs = [cfg.q + 0.3 * rng.standard_normal(model.nq) for _ in range(6)]
    for q in qs + qs[::-1]:  # the same configurations again, in the other order
        cfg.update(q)
        v = diffik.solve_ik(cfg, levels, 0.01, limits=limits)
        np.testing.assert_array_equal(v, _fresh(cfg, levels, limits))
    memo = getattr(levels[0][0], BUILDER_ATTR)
    assert list(memo) == [threading.get_ident()]  # one builder for this thread


def test_other_objects_get_another_builder() -> None:
    model, cfg, levels, limits = _arm7()
    first = reused_builder(model, levels, limits)
    assert reused_builder(model, levels, limits) is first
    assert reused_builder(model, levels, list(limits)) is first  # the same limit objects
    assert reused_builder(model, levels, limits[:1]) is not first
    assert reused_builder(model, levels, None) is not first
    other = mink.PostureTask(model, cost=2.0)
    other.set_target_from_configuration(cfg)
    edited = [levels[0], [other]]
    again = reused_builder(model, edited, limits)
    assert again is not first and again.levels[1][0] is other
    levels[1].append(other)  # a level edited in place
    assert reused_builder(model, levels, limits).levels[1] == levels[1]
    v = diffik.solve_ik(cfg, levels, 0.01, limits=limits)
    np.testing.assert_array_equal(v, _fresh(cfg, levels, limits))


def test_alternating_hierarchies_keep_their_builders() -> None:
    """The levels, then level 1 alone, in turn (the benchmark's drift measure): both kept,
    the oldest dropped past MEMO_BUILDERS."""
    model, _cfg, levels, limits = _arm7()
    full, first = reused_builder(model, levels, limits), reused_builder(model, levels[:1], limits)
    assert full is not first
    for _ in range(3):
        assert reused_builder(model, levels, limits) is full
        assert reused_builder(model, levels[:1], limits) is first
    others = [[], [limits[0]], [limits[1]], [limits[1], limits[0]]]
    assert len(others) == MEMO_BUILDERS
    for other in others:
        reused_builder(model, levels, other)
    assert len(getattr(levels[0][0], BUILDER_ATTR)[threading.get_ident()]) == MEMO_BUILDERS
    assert reused_builder(model, levels[:1], limits) is not first


def test_each_thread_has_its_own_builder() -> None:
    model, _cfg, levels, limits = _arm7()
    mine = reused_builder(model, levels, limits)
    theirs: list[Any] = []
    worker = threading.Thread(target=lambda: theirs.append(reused_builder(model, levels, limits)))
    worker.start()
    worker.join()
    assert theirs and theirs[0] is not mine
    assert reused_builder(model, levels, limits) is mine


def test_a_bad_call_still_names_the_task() -> None:
    _model, cfg, levels, limits = _arm7()
    diffik.solve_ik(cfg, levels, 0.01, limits=limits)
    unset = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
    try:
        diffik.solve_ik(cfg, [[unset], levels[1]], 0.01, limits=limits)
    except diffik.TargetNotSet as exc:
        assert "level 1, entry 1 (FrameTask)" in str(exc)
    else:
        raise AssertionError("a task without a target must raise TargetNotSet")
