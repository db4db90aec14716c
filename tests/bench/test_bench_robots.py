"""The real-robot scenarios: they build and run on each Menagerie robot, the drift and
goal scores are right on constructed cases, the report section renders, the CSV migrates."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pytest

import diffik
from diffik.bench import robot_report, robots, runner, scenarios, store
from diffik.bench.records import Block, block_row
from diffik.bench.timing import run_block
from diffik.robots.stacks import home_qpos
from tests.helpers.bench_fakes import full_row

PNG = b"\x89PNG\r\n\x1a\n"
LIMITS = {
    "humanoid": ["ConfigurationLimit", "VelocityLimit"],
    "arm": ["ConfigurationLimit", "VelocityLimit"],
    "dual": ["ConfigurationLimit", "StepCollisionAvoidanceLimit", "VelocityLimit"],
}


@pytest.mark.parametrize("robot", list(robots.ROBOTS))
def test_robot_scenario_builds_and_runs_a_short_episode(
    robot: str, menagerie_model: Callable[..., mujoco.MjModel]
) -> None:
    menagerie_model(robot)  # skips, saying why, without the Menagerie robot
    kind = robots.ROBOTS[robot]
    scenario = scenarios.get_scenario(f"robot-{robot}")
    assert scenarios.scenario_unavailable(scenario.name) is None
    assert scenario.tags >= {"robot", kind} and scenario.scene == robot
    keys = scenarios.method_keys(scenario, quick=True)
    assert keys == [robots.MINK_STACK, ("hdaqp", "hdaqp"), ("cascade", "daqp")]
    episode = scenario.build(0)
    assert isinstance(episode, robots.RobotEpisode)
    assert episode.dt == robots.DT == 0.01
    assert episode.nlevels == scenario.nlevels == (2 if kind == "arm" else 3)
    assert len(episode.goals) == robots.GOALS
    again = scenario.build(0)  # seeded by the run: every method sees the same goals
    assert isinstance(again, robots.RobotEpisode)
    for mine, theirs in zip(episode.goals, again.goals, strict=True):
        for name, (p, _) in mine.items():
            np.testing.assert_array_equal(p, theirs[name][0])
    assert sorted(type(limit).__name__ for limit in episode.limits) == LIMITS[kind]
    assert episode.limits == episode.stack.limits and episode.levels == episode.stack.levels
    for key in keys[:2]:
        block = run_block(scenario, scenarios.make_method(*key), 0, steps=4)
        assert block.steps == 4 and block.failures == 0, (key, block.note)
        assert set(block.extra) == {"goal_success", "held_drift", "reference_gap"}
        assert block.extra["goal_success"] in (0.0, 1.0)  # 4 steps: only goal 1 is scored
        assert math.isnan(block.extra["held_drift"]) == (kind != "humanoid"), key
        assert max(block.violations) < 1e-6, key
        row = block_row(scenario, key, 0, block)
        assert row["exceptions"] == 0 and math.isfinite(row["leakage"])
        if key[0] == "hdaqp":
            # Strict: issue 9's 1e-8 (the checked-in sweep: 1e-10 at worst, on H1; before
            # rho_soft 1e-8 and the polish, 1.1e-6 there).
            assert row["leakage"] < 1e-8
            # The cascades' step where they agree (step 0 is scored; NaN: they did not).
            gap = row["reference_gap"]
            assert math.isnan(gap) or gap <= robots.REFERENCE_AGREE, gap
            if kind == "humanoid":
                assert row["held_drift"] < robots.HELD_TOL


def arm7_episode(held_com: bool = False) -> robots.RobotEpisode:
    model = diffik.load_scene("arm7")
    stack = diffik.make_stack(model, "arm", "tip")
    if held_com:
        stack.held["com"] = mink.ComTask(cost=1.0)
        stack.levels[0].append(stack.held["com"])
    home = home_qpos(model)
    data = mujoco.MjData(model)
    data.qpos[:] = home
    mujoco.mj_kinematics(model, data)
    here = (np.array(data.site("tip").xpos), np.array(data.site("tip").xmat).reshape(3, 3))
    far = (here[0] + np.array([0.0, 0.0, 0.05]), here[1])
    return robots.RobotEpisode(stack, home, [{"tip": here}, {"tip": far}], steps_per_goal=2)


def test_goal_scores_on_a_constructed_case() -> None:
    # The arm holds still: goal 1 (its own pose) is reached, goal 2 (5 cm up) is not.
    episode = arm7_episode()
    for k in range(4):
        episode.begin_step(k)
        assert episode.primary_error() == pytest.approx(0.0 if k < 2 else 0.05, abs=1e-12)
        episode.advance(np.zeros(episode.model.nv))
    assert episode.summary() == {
        "goal_success": 0.5,
        "held_drift": pytest.approx(math.nan, nan_ok=True),
        "reference_gap": pytest.approx(math.nan, nan_ok=True),  # no step scored
    }


def test_held_drift_is_the_com_displacement() -> None:
    episode = arm7_episode(held_com=True)
    model = episode.model
    data = mujoco.MjData(model)
    data.qpos[:] = episode.q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    start = np.array(data.subtree_com[1])
    episode.begin_step(0)
    episode.primary_error()
    dq = np.zeros(model.nv)
    dq[1] = 0.2  # the shoulder swings the arm: the CoM moves
    episode.advance(dq)
    mujoco.mj_integratePos(model, data.qpos, dq, 1.0)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    moved = float(np.linalg.norm(data.subtree_com[1] - start))
    assert moved > 1e-3
    summary = episode.summary()
    assert summary["held_drift"] == pytest.approx(moved, rel=1e-9)
    assert summary["goal_success"] == 0.0  # the tip left goal 1 and the CoM moved > 2 mm


def test_the_reference_gap_is_the_distance_to_the_nearer_cascade() -> None:
    # arm7's pose and posture with limits, the posture pulling away from the pose: at each
    # scored step (every REFERENCE_EVERY-th) the gap is |dq - dq_ref| to the nearer of
    # quadprog's and pyqpmad's steps on the episode's rows, the summary the largest.
    episode = arm7_episode()
    episode.stack.posture.set_target(episode.q + 0.3)
    offsets = {0: 0.0, 1: 5.0, 4: 3e-3, 8: 1e-3}  # step 1 is not scored
    for k in range(9):
        episode.begin_step(k)
        if k in offsets:
            rows = episode.hierarchy()
            refs = [diffik.solve_hierarchy(rows, s).dq for s in robots.REFERENCES]
            assert np.abs(refs[0] - refs[1]).max() <= robots.REFERENCE_AGREE
            dq = refs[0].copy()
            dq[2] += offsets[k]
            episode.score_step(dq)
            expected = min(float(np.abs(dq - ref).max()) for ref in refs)
            assert expected == pytest.approx(offsets[k], abs=1e-12)
            if k == 0:
                assert episode.reference_gap == pytest.approx(0.0, abs=1e-12)
        episode.advance(np.zeros(episode.model.nv))
    assert episode.reference_steps == 3
    assert episode.summary()["reference_gap"] == pytest.approx(3e-3, abs=1e-12)


def test_level1_drift_is_with_minus_alone_for_mink_and_diffik() -> None:
    # One step of each method: the row's drift is level 1's residual with every level minus
    # level 1 solved alone, recomputed here from mink.solve_ik and the episode's rows.
    episode = arm7_episode()
    episode.begin_step(0)
    episode.stack.posture.set_target(episode.q + 0.3)  # posture pulls away from the pose
    episode.stack.set_goal("tip", position=episode.goals[0]["tip"][0] + [0.02, 0.0, 0.0])
    rows = episode.hierarchy()
    a, b = rows.levels[0].A, rows.levels[0].b
    limits = episode.limits
    v_all = mink.solve_ik(episode.configuration, episode.stack.weighted(1e-2), 0.01, "daqp",
                          limits=limits)  # fmt: skip
    v_one = mink.solve_ik(episode.configuration, episode.levels[0], 0.01, "daqp", limits=limits)
    expected = float(
        np.linalg.norm(a @ (v_all * 0.01) - b) - np.linalg.norm(a @ (v_one * 0.01) - b)
    )
    method = robots.MinkStack()
    method.prepare(episode)
    with_all = episode.evaluate(method.step(episode)).residuals[0]
    alone = episode.evaluate(method.step_primary(episode)).residuals[0]
    assert with_all - alone == pytest.approx(expected, rel=1e-6, abs=1e-12)
    assert expected > 1e-8  # the weighted peer trades level 1 (a little) for the posture
    block = Block(residuals=[(with_all, 0.0)], alone=[alone], steps=1)
    assert block_row(scenarios.get_scenario("robot-kuka_iiwa_14"), robots.MINK_STACK, 0,
                     block)["leakage"] == pytest.approx(expected, rel=1e-6)  # fmt: skip
    strict = scenarios.make_method("hdaqp", "hdaqp")
    strict.prepare(episode)
    gap = episode.evaluate(strict.step(episode)).residuals[0]
    gap -= episode.evaluate(strict.step_primary(episode)).residuals[0]
    assert abs(gap) < 1e-9
    functional = scenarios.make_method(*robots.SOLVE_IK)
    assert isinstance(functional, robots.FunctionalSolveIK)
    functional.prepare(episode)
    np.testing.assert_allclose(functional.step(episode), strict.step(episode), atol=1e-10)
    np.testing.assert_allclose(
        functional.step_primary(episode), strict.step_primary(episode), atol=1e-10
    )


def robot_rows() -> list[dict[str, Any]]:
    common = dict(scenario="robot-unitree_g1", scene="unitree_g1", levels=3, steps=180)
    mink_row = full_row(**common, method="mink-stack", solver="daqp", goal_success=1 / 3,
                        exceptions=0, violation=1e-7, leakage=3.2e-2, held_drift=2.9e-2,
                        reference_gap=4.1e-2, t_median_us=300.0, t_p99_us=500.0,
                        ratio_to_baseline=1.0)  # fmt: skip
    hdaqp_row = full_row(**common, method="hdaqp", solver="hdaqp", goal_success=1.0,
                         exceptions=2, violation=1e-11, leakage=1e-10, held_drift=4e-4,
                         reference_gap=2e-14, t_median_us=520.0, t_p99_us=900.0,
                         ratio_to_baseline=1.75,
                         note="SolverFailure: DAQP exit flag 3")  # fmt: skip
    return [mink_row, hdaqp_row]


def test_robot_section_renders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(robots, "unavailable", lambda r: "no folder" if r == "unitree_h1" else None)
    figure = robot_report.drift_figure(robot_rows(), tmp_path / "robot_drift.png")
    assert figure is not None and figure.read_bytes()[:8] == PNG
    assert robot_report.drift_figure([], tmp_path / "none.png") is None
    text = "\n".join(robot_report.robot_section(robot_rows(), figure))
    g1 = text.split("### unitree_g1 (humanoid stack)")[1].split("###")[0]
    lines = [ln for ln in g1.splitlines() if ln.startswith("|")]
    assert lines[0].startswith("| method | goals reached [%] | exceptions | worst violation |")
    assert (
        lines[2]
        == "| mink-stack/daqp | 33 | 0 | 1.0e-07 | 3.2e-02 | 2.9e-02 | 4.1e-02 | 300 | 500 | 1.00 |"
    )
    assert (
        lines[3] == "| hdaqp | 100 | 2 | 1.0e-11 | 1.0e-10 | 4.0e-04 | 2.0e-14 | 520 | 900 | 1.75 |"
    )
    assert "- hdaqp: `SolverFailure: DAQP exit flag 3`" in g1
    assert "its Menagerie model is unavailable (no folder)" in text  # unitree_h1
    assert "not run in this sweep (`diffik bench --scenario robot-aloha`)" in text
    assert "posture at 1e-2" in text and "dt 0.01 s" in text
    assert "](robot_drift.png)" in text
    path = diffik.bench.write_report(tmp_path, robot_rows(), traces={})
    report = path.read_text()
    assert "## Real robots" in report
    before = report.split("## Real robots")[0]
    # The generic tables leave the robots out; issue 11's targets name their scenarios.
    assert "robot-unitree_g1" not in before.split("## Results by metric")[1]
    assert "IKSolver (hdaqp) <= 1 x mink's weighted step, unitree_g1" in before


def test_old_csv_is_migrated_and_robots_stay_out_of_quick(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "results.csv"
    old = full_row(scenario="seed")
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(store.OLD_COLUMNS)
        writer.writerow([store._format(old[c]) for c in store.OLD_COLUMNS])
    assert math.isnan(store.read_rows(path)[0]["goal_success"])
    # ... and one written before the reference gap.
    robot_path = tmp_path / "robots.csv"
    with robot_path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(store.ROBOT_COLUMNS)
        writer.writerow([store._format(old[c]) for c in store.ROBOT_COLUMNS])
    assert math.isnan(store.read_rows(robot_path)[0]["reference_gap"])
    assert store.append_rows(robot_path, [full_row(scenario="robot-aloha", reference_gap=1e-14)])
    assert robot_path.read_text().splitlines()[0].split(",") == list(store.COLUMNS)
    assert [r["reference_gap"] for r in store.read_rows(robot_path)][1] == 1e-14
    assert store.append_rows(path, [full_row(scenario="robot-aloha", goal_success=0.5)]) == 1
    assert path.read_text().splitlines()[0].split(",") == list(store.COLUMNS)
    back = store.read_rows(path)
    assert [r["scenario"] for r in back] == ["seed", "robot-aloha"] and back[1][
        "goal_success"
    ] == 0.5
    quick = runner.plan(runner.SweepOptions(out=tmp_path, quick=True), set())[0]
    assert not any(job.scenario.startswith("robot-") for job in quick)
    monkeypatch.setattr(scenarios, "unavailable", lambda robot: f"{robot} is not on disk")
    why: dict[str, str] = {}
    named = ("robot-aloha", "seed")
    jobs, _ = runner.plan(runner.SweepOptions(out=tmp_path, scenarios=named), set(), "", why)
    assert [job.scenario for job in jobs] == ["seed"]
    assert why == {"robot-aloha": "aloha is not on disk"}
