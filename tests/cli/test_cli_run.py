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
from diffik.loop.run_log import RunLog
from diffik.seed import reference as seed

Q_STAR = np.array(seed.FIXED_POINT)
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
    assert result["stack"] == "arm" and result["level_names"] == ["tip", "posture"]
    # The arm stack's FrameTask follows a circle without lag (the feed-forward led into
    # its target): measured 3.2e-6 m at the end, 1.6 cm without the lead.
    status, result = run_json(capsys, "--scene", "arm7", "--trajectory", "circle")
    assert status == 0 and result["final_error"] < 1e-4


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
        (
            ["--scene", "arm7", "--stack", "humanoid"],
            r"humanoid stack: no feet: looked for sites named left_foot/right_foot .* the "
            r"model's sites are flange, tip",
        ),
        (["--scene", "arm7", "--stack", "dual"], "dual stack: looked for two end-effector"),
        (["--scene", "arm7", "--frame", "hand"], "arm stack: unknown frame 'hand': expected a"),
        (["--scene", "arm7", "--mask", "1,1,1,1,1,1,1"], "--mask: applies to the seed's levels"),
        (["--frame", "hand"], "unknown site 'hand': the model's sites are tip"),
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


# Standard stacks on Menagerie robots (MJCF paths; skipped without the local tree). -----

MENAGERIE = Path(os.environ.get("MENAGERIE_ROOT", "/work/shared/menagerie"))
#: Keys a stack's run adds to planar3's JSON.
STACK_KEYS = {"level_names", "goals", "held", "max_held_drift"}


def menagerie_scene(name: str) -> str:
    scene = MENAGERIE / name / "scene.xml"
    if not scene.is_file():
        pytest.skip(f"Menagerie robot {name!r} not found under {MENAGERIE} (set MENAGERIE_ROOT)")
    return str(scene)


def test_planar3_json_names_no_stack(capsys) -> None:
    _, result = run_json(capsys, "--duration", "0.05")
    assert result["stack"] is None and not STACK_KEYS & set(result)
    assert len(result["max_level_residuals"]) == 2
    assert result["max_level_residuals"][0] >= result["level_residuals"][0]


@pytest.mark.parametrize(
    ("name", "kind", "levels"),
    [("unitree_g1", "humanoid", 3), ("kuka_iiwa_14", "arm", 2), ("aloha", "dual", 3)],
)
def test_menagerie_robots_run_and_report_as_planar3(capsys, name, kind, levels) -> None:
    scene = menagerie_scene(name)
    _, planar = run_json(capsys, "--duration", "0.05")
    status, result = run_json(capsys, "--scene", scene, "--dt", "0.01", "--duration", "1")
    assert status == 0 and result["converged"] is True, result
    assert set(result) - set(planar) == STACK_KEYS and set(planar) <= set(result)
    assert result["stack"] == kind and result["steps"] == 100
    # hdaqp's DAQP exit flag 3 (issue 9, fixed on another branch) sends a step or two to
    # the fallback (iiwa: step 2 solved by the daqp cascade); the run never fails.
    assert result["fallbacks"] <= 5
    assert len(result["level_residuals"]) == len(result["level_names"]) == levels
    assert result["max_limit_violation"] < 1e-6
    for goal in result["goals"].values():  # 10 cm (humanoid), 7.1 cm (dual), 22 cm (arm)
        assert goal["initial_error"] > 0.05 and goal["final_error"] < 1e-3
    if kind == "humanoid":
        assert set(result["held"]) == {"left_foot", "right_foot", "com"}
        assert result["max_held_drift"] < 2e-3  # measured 4.4e-4 m
        assert result["max_level_residuals"][0] < 1e-8
    else:
        assert result["held"] == {} and result["max_held_drift"] is None


def test_a_g1_run_writes_figures_and_an_offscreen_video(capsys, tmp_path: Path) -> None:
    scene = menagerie_scene("unitree_g1")
    out, video = tmp_path / "g1", tmp_path / "g1.gif"
    args = ["--scene", scene, "--dt", "0.01", "--duration", "0.2", "--out", str(out)]
    status, result = run_json(capsys, *args, "--video", str(video))
    assert status == 1  # 0.2 s: the hands are still on their way
    names = {"log.npz", "log.csv", "summary.json", "tip_path.png", "residuals.png", "joints.png"}
    assert {Path(f).name for f in result["files"]} == names | {"g1.gif"}
    log = RunLog.load(out / "log.npz")
    assert log.metadata["stack"] == "humanoid" and log.metadata["frame"] == "left_palm"
    assert log.level_residuals.shape == (20, 3)
    frames = imageio.mimread(video)
    assert len(frames) == 6 and np.asarray(frames[-1]).std() > 5.0


def test_the_text_summary_of_a_humanoid_run(capsys) -> None:
    scene = menagerie_scene("unitree_g1")
    assert main(["run", "--scene", scene, "--dt", "0.01", "--duration", "1"]) == 0
    out = capsys.readouterr().out
    for needle in (
        "stack              humanoid: left_foot+right_foot+com > left_palm+right_palm > posture",
        "level 1 (left_foot+right_foot+com) ",
        "goals              left_palm 0.1 -> ",
        "held, worst drift  left_foot ",
    ):
        assert needle in out, needle


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--duration", "0.01", "--out"],
        ["run", "--duration", "0.01", "--video"],
        ["ik", "--out"],
        ["manifold", "--out"],
        ["bench", "--quick", "--out"],
    ],
)
def test_an_output_folder_that_cannot_be_made_is_one_line_before_any_work(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str]
) -> None:
    """Before, ``--out`` under a file was a FileNotFoundError traceback after the run."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    target = blocker / ("run.gif" if argv[-1] == "--video" else "out")
    status = main([*argv, str(target)])
    err = capsys.readouterr().err.strip()
    assert status == 2
    folder = blocker if argv[-1] == "--video" else target
    assert re.fullmatch(
        rf"diffik {argv[0]}: error: {argv[-1]}: cannot create the directory "
        rf"'{re.escape(str(folder))}' \(.+\)",
        err,
    ), err
