"""``diffik run``: exit codes, the JSON object, the files written, one-line errors."""

import json
import os
import re
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v2 as imageio
import numpy as np
import pytest

from diffik.cli import main
from diffik.run_log import RunLog

Q_STAR = np.array([-0.4830776535, 1.7566590416, 1.3452163841])
JSON_KEYS = {
    "final_error",
    "converged",
    "steps",
    "level_residuals",
    "max_limit_violation",
    "step_time_us",
    "solver",
    "time_to_converge",
    "backend",
    "limit_violations",
    "final_q",
}


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict]:
    status = main(["run", "--json", *args])
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert len(lines) == 1, out  # one JSON object, nothing else
    return status, json.loads(lines[0])


def test_the_seed_run_converges_to_the_fixed_point(capsys) -> None:
    status, result = run_json(capsys, "--duration", "2.5")
    assert status == 0
    assert JSON_KEYS <= set(result)
    assert result["converged"] is True and result["steps"] == 2500
    assert result["solver"] == "hdaqp" and result["backend"] == "hdaqp"
    np.testing.assert_allclose(result["final_q"], Q_STAR, atol=1e-6)
    assert result["final_error"] < 1e-6
    assert result["max_limit_violation"] < 1e-8
    assert len(result["level_residuals"]) == 2
    assert set(result["step_time_us"]) == {"median", "p99"}
    assert 0 < result["step_time_us"]["median"] <= result["step_time_us"]["p99"]


def test_a_run_too_short_to_converge_exits_1(capsys) -> None:
    status, result = run_json(capsys, "--duration", "0.2")
    assert status == 1 and result["converged"] is False
    assert result["time_to_converge"] is None and result["final_error"] > 1e-3


def test_the_text_summary(capsys) -> None:
    assert main(["run", "--duration", "2", "--solver", "daqp"]) == 0
    out = capsys.readouterr().out
    for needle in (
        "final tip error",
        "converged          yes, at t = ",
        "level 1 (VelocityTask)",
        "level 2 (JointTargetTask)",
        "joint range 0 rad",
        "median",
        "p99",
        "backend cascade",
        "per 1000 steps",
    ):
        assert needle in out, needle


def test_out_writes_the_log_summary_and_figures(capsys, tmp_path: Path) -> None:
    out = tmp_path / "run"
    status, result = run_json(
        capsys, "--mode", "actuated", "--duration", "2.5", "--out", str(out), "--mask", "1,1,1"
    )
    assert status == 0
    names = {
        "log.npz",
        "log.csv",
        "summary.json",
        "arm_poses.png",
        "tip_path.png",
        "residuals.png",
        "joints.png",
    }
    assert {Path(f).name for f in result["files"]} == names
    for name in names:
        assert (out / name).stat().st_size > 500, name
    log = RunLog.load(out / "log.npz")
    assert log.metadata["mode"] == "actuated" and log.metadata["scene"] == "planar3"
    assert log.metadata["trajectory"] == {"kind": "fixed", "position": [3.0, 3.0, 0.0]}
    np.testing.assert_array_equal(log.q[-1], result["final_q"])
    assert "ctrl_range" in result["limit_violations"]
    saved = json.loads((out / "summary.json").read_text())
    assert saved == {k: v for k, v in result.items() if k != "files"}
    png = imageio.imread(out / "arm_poses.png")
    assert png.std() > 5.0


def test_video_file_is_written_and_not_blank(capsys, tmp_path: Path) -> None:
    video = tmp_path / "run.gif"
    status = main(["run", "--duration", "0.5", "--video", str(video), "--json"])
    capsys.readouterr()
    assert status == 1  # half a second is too short to converge
    frames = imageio.mimread(video)
    assert len(frames) == 15  # 0.5 s at 30 frames per second
    assert np.asarray(frames[0]).std() > 5.0


def test_trajectories_and_arm7(capsys) -> None:
    status, result = run_json(
        capsys, "--trajectory", "circle", "--center", "6,0", "--radius", "2", "--duration", "3"
    )
    assert status == 0 and result["converged"]
    status, result = run_json(
        capsys, "--trajectory", "line", "--waypoints", "3,3;6,-2", "--speed", "4", "--duration", "3"
    )
    assert status == 0 and result["final_error"] < 1e-3
    status, result = run_json(capsys, "--scene", "arm7", "--duration", "2")
    assert status == 0 and result["final_orientation_error"] < 1e-6


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--target", "3"], "--target: expected 2 numbers, got 1 in '3'"),
        (["--target", "a,b"], "--target: expected comma-separated numbers, got 'a,b'"),
        (["--scene", "arm7", "--target", "1,2"], "--target: expected 3 numbers, got 2"),
        (["--solver", "nope"], "unknown solver 'nope': installed solvers are"),
        (["--scene", "nope"], "unknown scene 'nope'"),
        (["--mask", "1,2,1"], "mask must be 3 values, each 0 or 1"),
        (["--q-des", "0,0"], "--q-des: expected 3 numbers, got 2"),
        (["--duration", "-1"], "--duration: expected a positive number, got -1.0"),
        (["--rate", "5000"], r"rate \* dt must be at most 1"),
        (["--mode", "actuated", "--dt", "0.0015"], "must be an integer multiple"),
        (["--trajectory", "line", "--waypoints", "3,3"], "--waypoints: expected at least 2"),
        (["--video", "run.avi"], "--video: expected a .mp4 or .gif file"),
    ],
)
def test_bad_arguments_give_one_line_and_status_2(capsys, args, message) -> None:
    assert main(["run", *args]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("diffik run: error: ")
    assert re.search(message, lines[0]), lines[0]
    assert captured.out == ""


def test_argparse_errors_exit_2_with_one_line(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--mode", "flying"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'flying'" in err[0]


def test_viewer_without_a_display_says_so(capsys, monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["run", "--viewer"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "diffik run: error: --viewer needs a display: neither DISPLAY nor WAYLAND_DISPLAY is set"
    ]
