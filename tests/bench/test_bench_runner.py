"""The sweep on a MuJoCo-free fake catalogue: blocks, rotation, rows, skipping, pool, Dask."""

import os
from pathlib import Path

import numpy as np
import pytest

from diffik import InvalidInput, UnknownSolver
from diffik.bench import runner, store
from diffik.bench.timing import (
    REPLAY_TOL,
    Job,
    _fastest,
    retime_block,
    run_block,
    run_group,
    run_scenario,
)
from tests.helpers import bench_fakes

CATALOGUE = "tests.helpers.bench_fakes"


def options(tmp_path: Path, **more: object) -> runner.SweepOptions:
    return runner.SweepOptions(
        out=tmp_path,
        catalogue=CATALOGUE,
        progress=False,
        report=False,
        **more,  # type: ignore[arg-type]
    )


def test_a_block_records_failures_and_measures_the_rest() -> None:
    scenario = bench_fakes.get_scenario("line")
    block = run_block(scenario, bench_fakes.FakeMethod("flaky", "s1"), run=0, steps=6)
    assert block.steps == 6 and block.failures == 3  # steps 1, 3, 5
    assert len(block.times) == 3 and all(t > 0 for t in block.times)
    assert block.note == "RuntimeError: flaky fails on step 1"
    # The exact hierarchy meets level 1 at the first step; level 1 alone has zero residual too.
    assert block.residuals[0][0] == pytest.approx(0.0, abs=1e-12)
    assert block.alone == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)


def test_rows_carry_leakage_ratios_and_convergence() -> None:
    bench_fakes.CALLS.clear()
    methods = tuple(bench_fakes.METHODS)
    result = run_scenario(Job(CATALOGUE, "line", methods, runs=3, steps=6, session="S", warmup=1))
    rows = {(r["method"], r["run"]): r for r in result.rows}
    assert len(result.rows) == 4 * 3
    for r in result.rows:
        assert r["ratio_to_baseline"] == pytest.approx(r["t_median_us"] / r["baseline_median_us"])
        assert r["session"] == "S" and r["worker"].endswith(f":{os.getpid()}")
    # The weighted method trades level 1 for level 2: its leakage, recomputed by hand.
    for run in range(3):
        expected = bench_fakes.expected_leakage_weighted(run, 6)
        assert expected > 1e-4
        assert rows["weighted", run]["leakage"] == pytest.approx(expected, rel=1e-9)
        assert rows["exact", run]["leakage"] == pytest.approx(0.0, abs=1e-12)
    assert rows["flaky", 0]["success_rate"] == pytest.approx(0.5)
    # The exact method meets the line at once and the step then vanishes: converged at step 2.
    assert rows["exact", 0]["steps_to_converge"] == 2
    # ... at the point of the line x + y = 1 nearest to q = 0, (0.5, 0.5, 0): level 2 (dq = -q)
    # is left with |q| = sqrt(1/2).
    assert rows["exact", 0]["res2_final"] == pytest.approx(np.sqrt(0.5), rel=1e-12)
    # Warm-up blocks first (run 0, in order), then the order rotates by one per round.
    names = [m for m, _ in methods]
    assert [c[0] for c in bench_fakes.CALLS[:4]] == names
    rounds = [[c[0] for c in bench_fakes.CALLS[4 + 4 * r : 8 + 4 * r]] for r in range(3)]
    assert rounds == [names, names[1:] + names[:1], names[2:] + names[:2]]
    assert [c[2] for c in bench_fakes.CALLS[4:16]] == [0] * 4 + [1] * 4 + [2] * 4
    # Then the timing passes 1 and 2, each over the runs, the order rotated once more per
    # pass; flaky's blocks (failed steps) are not replayed.
    replays = [
        (name, run)
        for index in (1, 2)
        for run in range(3)
        for name in (names[(run + index) % 4 :] + names[: (run + index) % 4])
        if name != "flaky"
    ]
    assert [(c[0], c[2]) for c in bench_fakes.CALLS[16:]] == replays


def test_a_group_interleaves_its_scenarios_run_by_run() -> None:
    """A group's scenarios are measured round by round and pass by pass, the scenarios'
    order rotated as the methods' are: a ratio of two scenarios compares blocks measured
    seconds apart. Each scenario's rows are those it has measured alone."""
    methods = (("base", "numpy"), ("exact", "s1"))
    jobs = [Job(CATALOGUE, name, methods, runs=2, steps=6, warmup=1) for name in ("line", "line2")]
    bench_fakes.CALLS.clear()
    results = run_group(jobs)
    calls = [(c[3], c[0], c[2]) for c in bench_fakes.CALLS]
    warm = [(s, m, 0) for s in ("line", "line2") for m in ("base", "exact")]
    first = [
        ("line", "base", 0), ("line", "exact", 0), ("line2", "base", 0), ("line2", "exact", 0),
        ("line2", "exact", 1), ("line2", "base", 1), ("line", "exact", 1), ("line", "base", 1),
    ]  # fmt: skip
    # Passes 1 and 2: run r of pass i rotates the scenarios and the methods by r + i.
    passes = [
        (scenario, method, run)
        for index in (1, 2)
        for run in (0, 1)
        for scenario in (["line", "line2"] if (run + index) % 2 == 0 else ["line2", "line"])
        for method in (["base", "exact"] if (run + index) % 2 == 0 else ["exact", "base"])
    ]
    assert calls == warm + first + passes
    assert [r.scenario for r in results] == ["line", "line2"]
    alone = run_scenario(jobs[1])
    for got, expected in zip(results[1].rows, alone.rows, strict=True):
        assert (got["method"], got["run"]) == (expected["method"], expected["run"])
        assert got["leakage"] == expected["leakage"]
        assert got["res2_final"] == expected["res2_final"]
        assert got["ratio_to_baseline"] == pytest.approx(
            got["t_median_us"] / got["baseline_median_us"]
        )


def test_a_timing_pass_keeps_each_steps_fastest_time_and_drops_a_diverging_pass() -> None:
    scenario = bench_fakes.get_scenario("line")
    method = bench_fakes.FakeMethod("exact", "s1")
    answers: list[np.ndarray] = []
    block = run_block(scenario, method, run=1, steps=6, answers=answers)
    assert len(answers) == 6 and block.failures == 0
    timed = retime_block(scenario, method, 1, answers)
    assert not isinstance(timed, str)
    times, updates = timed
    assert len(times) == len(updates) == 6 and all(t > 0 for t in times)
    first = list(block.times)
    _fastest(block, timed, 1)
    assert block.times == [min(a, b) for a, b in zip(first, times, strict=True)]
    assert block.note == ""
    # Answers within REPLAY_TOL of the first pass's are the same steps (ProxQP's last bits).
    answers[3] = answers[3] + 0.5 * REPLAY_TOL
    assert not isinstance(retime_block(scenario, method, 1, answers), str)
    # A method whose answer at step 3 is not the first pass's: the pass is dropped, named.
    answers[3] = answers[3] + 2.0 * REPLAY_TOL
    timed = retime_block(scenario, method, 1, answers)
    assert timed == "step 3 answered differently (by 2.5e-09)"
    kept = list(block.times)
    _fastest(block, timed, 2)
    assert block.times == kept
    assert block.note == "timing pass 2: step 3 answered differently (by 2.5e-09)"
    flaky = bench_fakes.FakeMethod("flaky", "s1")
    assert retime_block(scenario, flaky, 1, answers) == "step 1 failed: RuntimeError"
    assert retime_block(scenario, method, 1, answers, budget=-1.0) == (
        "stopped at step 0: block budget -1 s"
    )


def test_rows_already_measured_are_skipped(tmp_path: Path) -> None:
    first = runner.sweep(options(tmp_path, scenarios=("line",)))
    assert first.rows_written == 4 * 2 and first.measured == ["line"]
    again = runner.sweep(options(tmp_path, scenarios=("line",)))
    assert again.rows_written == 0 and again.skipped == ["line"]
    # Lose two rows of one method: only they are measured again.
    rows = store.read_rows(tmp_path / runner.CSV_NAME)
    kept = [r for r in rows if r["method"] != "weighted"]
    (tmp_path / runner.CSV_NAME).unlink()
    store.append_rows(tmp_path / runner.CSV_NAME, kept)
    jobs, skipped = runner.plan(options(tmp_path, scenarios=("line",)), store.measured_keys(kept))
    assert skipped == [] and len(jobs) == 1
    assert jobs[0].methods == (("base", "numpy"), ("weighted", "s2"))
    assert ("base", "numpy", 0) in jobs[0].skip and ("weighted", "s2", 0) not in jobs[0].skip
    third = runner.sweep(options(tmp_path, scenarios=("line",)))
    assert third.rows_written == 2
    final = store.read_rows(tmp_path / runner.CSV_NAME)
    assert len(store.measured_keys(final)) == len(final) == 8


def test_solver_filter_keeps_the_baseline(tmp_path: Path) -> None:
    jobs, _ = runner.plan(options(tmp_path, solvers=("s2",)), set())
    assert [j.methods for j in jobs] == [(("base", "numpy"), ("weighted", "s2"))] * 2
    quick, _ = runner.plan(options(tmp_path, quick=True), set())
    assert quick[0].methods == (("base", "numpy"), ("exact", "s1"))
    assert quick[0].steps == 3 and quick[0].runs == 2


def test_bad_names_list_what_exists(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput, match="unknown scenario 'nope': expected one of line, line2"):
        runner.sweep(options(tmp_path, scenarios=("nope",)))
    with pytest.raises(UnknownSolver, match="unknown solver 'nope': installed solvers are numpy"):
        runner.sweep(options(tmp_path, solvers=("nope",)))
    with pytest.raises(InvalidInput, match="workers must be >= 1, got 0"):
        runner.sweep(options(tmp_path, workers=0))


def test_groups_bundle_scenarios_of_one_group() -> None:
    jobs = [Job(CATALOGUE, name, (), 1, 1) for name in ("a", "b", "c")]
    bundles = runner.groups(jobs, {"a": "g", "b": "", "c": "g"})
    assert [[j.scenario for j in g] for g in bundles] == [["a", "c"], ["b"]]


def test_worker_processes_measure_the_scenarios(tmp_path: Path) -> None:
    result = runner.sweep(options(tmp_path, workers=2))
    assert result.rows_written == 2 * 4 * 2
    rows = store.read_rows(tmp_path / runner.CSV_NAME)
    assert sorted(result.measured) == ["line", "line2"]
    pids = {r["worker"].rsplit(":", 1)[1] for r in rows}
    assert str(os.getpid()) not in pids
    # Each scenario's rows come from one worker.
    for name in ("line", "line2"):
        assert len({r["worker"] for r in rows if r["scenario"] == name}) == 1


def test_dask_cluster_on_loopback(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1",
        protocol="tcp://", dashboard_address=None,
    ) as cluster:  # fmt: skip
        result = runner.sweep(options(tmp_path, scheduler=cluster.scheduler_address))
    assert result.rows_written == 2 * 4 * 2
    rows = store.read_rows(tmp_path / runner.CSV_NAME)
    workers = {r["worker"] for r in rows}
    assert len(workers) == 1 and workers.pop().startswith("tcp://127.0.0.1:")
    leak = [r["leakage"] for r in rows if r["method"] == "weighted" and r["run"] == 1]
    assert leak == pytest.approx([bench_fakes.expected_leakage_weighted(1, 6)] * 2)
    assert np.isfinite([r["t_median_us"] for r in rows if r["method"] != "flaky"]).all()


def test_quiet_output_silences_file_descriptor_one(capfd: pytest.CaptureFixture[str]) -> None:
    from diffik.bench.timing import quiet_output

    os.write(1, b"before\n")
    with quiet_output():
        os.write(1, b"from C, e.g. osqp's polish note\n")
        print("from python")
    os.write(1, b"after\n")
    assert capfd.readouterr().out == "before\nafter\n"


def test_a_block_stops_at_its_time_budget() -> None:
    scenario = bench_fakes.get_scenario("line")
    method = bench_fakes.FakeMethod("exact", "s1")
    block = run_block(scenario, method, run=0, steps=6, budget=-1.0)
    assert block.steps == 0 and block.times == []
    assert block.note == "stopped after 0 of 6 steps: block budget -1 s"
    result = run_scenario(Job(CATALOGUE, "line", (("base", "numpy"),), 1, 6, budget=-1.0))
    (row,) = result.rows
    assert row["steps"] == 0 and row["success_rate"] == 0.0 and np.isnan(row["t_median_us"])
    assert run_block(scenario, method, run=0, steps=6, budget=60.0).steps == 6
