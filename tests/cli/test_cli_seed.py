"""``diffik ik`` and ``diffik manifold``: exit codes, JSON, files, one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diffik.cli import main
from diffik.seed import reference as seed

# The seed's figures (diffik.seed.reference).
SEED_Q = list(seed.EXP1_Q)
SEED_FIRST_POINT = list(seed.EXP2_FIRST_POINT)
PNG = b"\x89PNG\r\n\x1a\n"


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    out, err = capsys.readouterr()
    return status, out, err


def test_ik_default_is_the_seeds_first_experiment(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = _run(["ik"], capsys)
    assert status == 0 and err == ""
    assert "planar3: target (3, 3), converged in 18 iterations" in out
    assert "q     = [-0.483086087, 1.756662755, 1.345220278] rad" in out
    assert "reason: converged" in out


def test_ik_json(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = _run(["ik", "--scene", "planar3", "--target", "3,3", "--json"], capsys)
    data = json.loads(out)
    assert status == 0
    assert {"q", "tip", "error", "iterations", "converged", "reason"} <= set(data)
    np.testing.assert_allclose(data["q"], SEED_Q, atol=1e-6)
    assert data["iterations"] == 18 and data["converged"] is True
    assert data["reason"] == "converged" and data["error"] == pytest.approx(4.07e-5, abs=5e-8)
    assert len(data["error_trace"]) == 18 and data["files"] == []


def test_ik_unreachable_exits_1_with_the_closest_point(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = _run(["ik", "--target", "20,0", "--start", "0.1,0.1,0.1", "--json"], capsys)
    data = json.loads(out)
    assert status == 1 and data["converged"] is False
    assert "target unreachable" in data["reason"]
    np.testing.assert_allclose(data["tip"], [12.0, 0.0], atol=1e-3)


def test_ik_options_reach_the_solver(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["ik", "--q-des", "0,2,0", "--mask", "0,1,0", "--start", "0,0,0"]
    status, out, _ = _run([*argv, "--preset", "tight", "--secondary", "masked", "--json"], capsys)
    data = json.loads(out)
    assert status == 0 and data["q"][1] == pytest.approx(2.0, abs=1e-9)
    status, out, _ = _run(["ik", "--max-iterations", "3", "--json"], capsys)
    assert status == 1 and json.loads(out)["iterations"] == 3


def test_ik_out_writes_the_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = _run(["ik", "--out", str(tmp_path / "ik"), "--json"], capsys)
    files = [Path(f) for f in json.loads(out)["files"]]
    assert status == 0
    assert [f.name for f in files] == ["pose.png", "error_trace.png"]
    for path in files:
        assert path.read_bytes()[:8] == PNG and path.stat().st_size > 5_000


def test_manifold_sweep_json(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = _run(["manifold", "--json"], capsys)
    data = json.loads(out)
    assert status == 0
    assert {"points", "max_task_error", "closed"} <= set(data)
    assert len(data["points"]) == 100 and data["iterations"] == 848
    np.testing.assert_allclose(data["points"][0], SEED_FIRST_POINT, atol=1e-4)
    assert data["max_task_error"] < 1e-5 and data["closed"] is True


def test_manifold_continuation_writes_figures_and_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["manifold", "--method", "continuation", "--points", "40", "--out", str(tmp_path)]
    status, out, _ = _run([*argv, "--json"], capsys)
    data = json.loads(out)
    assert status == 0 and data["closed"] is True and len(data["points"]) == 40
    assert data["max_task_error"] < 1e-9 and data["winding"] == [0, 0, 1]
    names = [Path(f).name for f in data["files"]]
    assert names == ["manifold_3d.png", "manifold_projections.png", "manifold.csv"]
    with (tmp_path / "manifold.csv").open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["q1", "q2", "q3", "tip_error"] and len(rows) == 41
    np.testing.assert_allclose(np.array(rows[1:], dtype=float)[:, :3], data["points"])
    status, out, _ = _run(["manifold", "--method", "continuation", "--points", "40"], capsys)
    assert status == 0 and "continuation: 40 points, closed (winding [0, 0, 1])" in out


def test_manifold_sweep_of_another_joint(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["manifold", "--joint", "2", "--points", "12", "--preset", "tight", "--json"]
    status, out, _ = _run(argv, capsys)
    data = json.loads(out)
    assert status == 0 and data["joint"] == 1 and len(data["points"]) == 12
    assert data["max_task_error"] < 1e-9


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ik", "--target", "3"], "--target: expected 2 numbers, got 1 in '3'"),
        (["ik", "--target", "3,x"], "--target: expected comma-separated numbers, got '3,x'"),
        (["ik", "--target", "nan,3"], "--target: expected finite numbers, got 'nan,3'"),
        (["ik", "--start", "0,0"], "--start: expected 3 numbers, got 2 in '0,0'"),
        (["ik", "--q-des", "0,inf,0"], "--q-des: expected finite numbers"),
        (["ik", "--mask", "1,-1,1"], "--mask: expected weights >= 0"),
        (["ik", "--scene", "nope"], "--scene: unknown scene 'nope': expected one of"),
        (["ik", "--scene", "arm7"], "--scene 'arm7': not a planar arm"),
        (["ik", "--max-iterations", "0"], "--max-iterations: expected a positive integer, got 0"),
        (["ik", "--damping", "-1"], "--damping: expected a finite number >= 0, got -1.0"),
        (["manifold", "--joint", "4"], "--joint: expected a joint number in 1..3, got 4"),
        (["manifold", "--points", "1"], "--points: expected an integer >= 2, got 1"),
        (
            ["manifold", "--target", "20,0"],
            "--target: expected a reachable point, 0 <= |target| <= 12 m, got '20,0'",
        ),
        (
            ["manifold", "--scene", "planar7", "--method", "continuation"],
            "--method continuation: expected a 3-link arm",
        ),
        (["manifold", "--points", "many"], "argument --points: invalid int value: 'many'"),
        (["manifold", "--method", "walk"], "argument --method: invalid choice: 'walk'"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    status, out, err = _run(argv, capsys)
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and err.endswith("\n")
    assert message in err and "Traceback" not in err


def test_unreadable_scene_file_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body>\n</mujoco>\n")
    status, out, err = _run(["ik", "--scene", str(broken)], capsys)
    assert status == 2 and out == "" and err.count("\n") == 1
    assert err.startswith(f"diffik ik: error: --scene '{broken}': could not load it: XML")


def test_console_script() -> None:
    script = Path(sys.executable).with_name("diffik")
    done = subprocess.run(
        [str(script), "ik", "--json"], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    np.testing.assert_allclose(data["q"], SEED_Q, atol=1e-6)
    bad = subprocess.run(
        [str(script), "ik", "--target", "1,nan"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr == "diffik ik: error: --target: expected finite numbers, got '1,nan'\n"
