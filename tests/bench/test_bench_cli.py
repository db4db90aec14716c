"""``diffik bench --quick`` end to end on one reduced scenario, and its errors."""

import json
import math
from pathlib import Path

import pytest

from diffik.bench import scenarios, store
from diffik.cli import main


def test_quick_bench_on_the_seed_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["bench", "--quick", "--scenario", "seed", "--solver", "hdaqp", "--out", str(tmp_path),
            "--json", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    runs = scenarios.get_scenario("seed").quick_runs
    assert runs >= 2
    assert summary["rows_written"] == 2 * runs  # baseline and hdaqp
    assert summary["measured"] == ["seed"] and summary["skipped"] == []
    rows = store.read_rows(tmp_path / "results.csv")
    expected = {(m, run) for m in ("numpy-pinv", "hdaqp") for run in range(runs)}
    assert {(r["method"], r["run"]) for r in rows} == expected
    for r in rows:
        assert r["steps"] == scenarios.get_scenario("seed").quick_steps
        assert r["success_rate"] == 1.0
        assert r["t_median_us"] > 0 and r["t_p99_us"] >= r["t_p95_us"] >= r["t_median_us"]
    hdaqp = [r for r in rows if r["method"] == "hdaqp"]
    base = [r for r in rows if r["method"] == "numpy-pinv"]
    # Strict levels with hard limits: no leakage, the limits hold. The seed's own step
    # ignores the velocity limit (pi rad/s, 0.05 s): its first step is far beyond 0.157 rad.
    assert all(r["leakage"] < 1e-9 and r["violation"] < 1e-9 for r in hdaqp)
    assert all(r["violation"] > 0.5 for r in base)
    assert all(r["res1_final"] < 1e-6 for r in hdaqp + base)  # both reach (3, 3)
    for r in hdaqp:  # the breakdown is measured (no timing comparison: a loaded machine)
        for key in ("t_update_us", "t_build_us", "t_solve_us"):
            assert math.isfinite(r[key]) and r[key] > 0, key
    assert all(math.isnan(r["t_build_us"]) for r in base)  # the baseline has no breakdown
    text = (tmp_path / "report.md").read_text()
    assert "## Targets" in text and "| seed |" in text
    assert "### Where the time goes" in text and "| seed | hdaqp |" in text
    assert (tmp_path / "headline.md").is_file() and (tmp_path / "step_time.png").is_file()

    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["rows_written"] == 0 and again["skipped"] == ["seed"]
    assert len(store.read_rows(tmp_path / "results.csv")) == 2 * runs

    assert main([*argv, "--fresh"]) == 0  # forget the CSV: everything measured again
    fresh = json.loads(capsys.readouterr().out)
    assert fresh["rows_written"] == 2 * runs and fresh["skipped"] == []
    sessions = {r["session"] for r in store.read_rows(tmp_path / "results.csv")}
    assert sessions == {fresh["session"]} != {summary["session"]}


def test_bench_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        "diffik bench: error: --workers: expected a positive integer, got 0"
    )
    assert main(["bench", "--report-only", "--out", str(tmp_path)]) == 2
    assert "--report-only: no rows in" in capsys.readouterr().err
    assert main(["bench", "--quick", "--scenario", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown scenario 'nope': expected one of seed, circle" in capsys.readouterr().err
    assert main(["bench", "--notes", str(tmp_path / "absent.md"), "--out", str(tmp_path)]) == 2
    assert "--notes: no such file" in capsys.readouterr().err


def test_bench_list_names_every_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--list", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert "seed" in listing and "scale-planar50" in listing
    assert listing["seed"]["methods"][0] == "numpy-pinv/numpy"
    assert "hdaqp/hdaqp" in listing["arm7-poses"]["methods"]
