"""Every example runs headless, short, and prints the figures its text promises.

The examples (``examples/*.py``) are imported and their ``main(argv)`` called in-process
with ``--json``; a few also render their video. The viewer test opens ``--viewer`` in a
real window under a virtual X display (Xvfb) and checks a screenshot is not blank.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import os
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

import diffik.solve.registry
from tests.conftest import menagerie_skip_reason

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ROBOTS = {
    "humanoid_reach": "unitree_g1",
    "strict_vs_weighted": "unitree_g1",
    "dual_arm_handover": "aloha",
    "arm_circle_with_limits": "kuka_iiwa_14",
    "from_mink": "kuka_iiwa_14",
    "swap_solvers": "unitree_g1",
}


def example(name: str) -> ModuleType:
    """The example module ``name`` (skips when its robot is not on disk)."""
    reason = menagerie_skip_reason(ROBOTS[name])
    if reason is not None:
        pytest.skip(reason)
    if str(EXAMPLES) not in sys.path:
        sys.path.insert(0, str(EXAMPLES))
    return importlib.import_module(name)


def run(name: str, tmp_path: Path, *args: str) -> dict[str, Any]:
    """``main([... , --json, --out tmp])``; the printed JSON figures."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = example(name).main([*args, "--json", "--out", str(tmp_path)])
    assert status == 0, out.getvalue()
    figures: dict[str, Any] = json.loads(out.getvalue())
    for f in figures["files"]:
        assert Path(f).is_file() and Path(f).stat().st_size > 1000, f
    return figures


def test_every_example_is_tested() -> None:
    found = {p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("_")}
    assert found == set(ROBOTS)


def test_strict_vs_weighted(tmp_path: Path) -> None:
    fig = run("strict_vs_weighted", tmp_path, "--duration", "0.2")
    drift = fig["foot_drift"]
    assert set(drift) == {"diffik", "mink 0.1", "mink 0.01", "mink 0.001"}
    assert 0.0 <= drift["diffik"] < 2e-3  # diffik: the feet held to under 2 mm
    for label, value in drift.items():  # mink, whatever the posture's weight: more
        if label != "diffik":
            assert value > 3 * drift["diffik"], (label, value)
    for label, error in fig["final_hand_error"].items():  # every hand got closer
        assert error < 0.8 * fig["initial_hand_error"], label
    files = [Path(f).name for f in fig["files"]]
    assert files == ["strict_vs_weighted.png", "strict_vs_weighted.mp4"]


def test_humanoid_reach(tmp_path: Path) -> None:
    fig = run("humanoid_reach", tmp_path, "--duration", "0.3")
    assert fig["max_foot_drift"] < 2e-3 and fig["max_com_drift"] < 2e-3
    assert fig["left_error_half"] < 0.5 * fig["reach"]["left_palm"]
    assert fig["right_error_end"] < 0.8 * fig["reach"]["right_palm"]
    assert [Path(f).suffix for f in fig["files"]] == [".png", ".mp4"]


def test_dual_arm_handover(tmp_path: Path) -> None:
    fig = run("dual_arm_handover", tmp_path, "--duration", "0.5", "--no-video")
    first, second = fig["first_error"], fig["second_error"]
    assert first[1] < 0.02 * first[0]  # level 1 nearly there (0.9 ** 50 of the way left)
    assert second[1] < second[0]
    assert second[1] > 10 * first[1]  # level 2 cannot follow: the collision limit
    assert fig["collision_active_steps"] > 0
    # the arms keep the stack's 10 mm (diffik.StepCollisionAvoidanceLimit), to linearization
    assert fig["min_arm_distance"] > 0.01 - 1e-5


def test_arm_circle_with_limits(tmp_path: Path) -> None:
    fig = run("arm_circle_with_limits", tmp_path, "--duration", "1.5", "--no-video")
    assert fig["limit_active_steps"] > 10  # the joint limit is reached on the circle
    assert fig["margin_steps"] > fig["limit_active_steps"]
    lo, hi = fig["joint_range"]
    v_lo, v_hi = fig["joint_visited"]
    assert lo - 1e-6 <= v_lo and v_hi <= hi + 1e-6  # the hard limit held
    assert abs(v_hi - hi) < 1e-6  # ... and was met
    median = fig["median_level_residuals"]
    assert median[0] < 1e-9  # the flange on the circle but where the limit acts
    assert fig["max_level_residuals"][0] < 0.01


def test_from_mink(tmp_path: Path) -> None:
    fig = run("from_mink", tmp_path, "--duration", "0.5")
    assert fig["diffik_final_error"] < 1e-9  # the posture cannot pull level 1 off
    assert 1e-5 < fig["mink_final_error"] < 1e-2  # weighted: it does, a little
    assert [Path(f).suffix for f in fig["files"]] == [".png", ".mp4"]


def test_swap_solvers_agree_within_each_tolerance(tmp_path: Path) -> None:
    fig = run("swap_solvers", tmp_path, "--steps", "2")
    table = {row["solver"]: row for row in fig["table"]}
    assert list(table) == diffik.solve.registry.tight_solvers()
    for name, row in table.items():
        assert row["tolerance"] == diffik.solve.registry.tolerance(name)
        assert 0.0 <= row["spread"] <= row["tolerance"], name
        assert row["step_time"] > 0.0


# Bad input. ----------------------------------------------------------------------------


def call(module: ModuleType, *args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = module.main(list(args))
    return status, out.getvalue(), err.getvalue()


def test_without_the_robots_one_line_exit_2(tmp_path: Path, monkeypatch: Any) -> None:
    module = example("from_mink")
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))  # a tree without the robot
    status, out, err = call(module, "--out", str(tmp_path / "out"))
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("from_mink: error: MuJoCo Menagerie robot 'kuka_iiwa_14'")
    assert "MENAGERIE_ROOT" in err and "pip install 'diffik[robots]'" in err


def test_viewer_without_a_display_one_line_exit_2(tmp_path: Path, monkeypatch: Any) -> None:
    module = example("from_mink")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    status, out, err = call(module, "--viewer", "--out", str(tmp_path))
    assert status == 2 and out == ""
    assert err.strip().splitlines() == [
        "from_mink: error: --viewer needs a display: neither DISPLAY nor WAYLAND_DISPLAY is "
        f"set (without --viewer the video and figures go to {tmp_path})"
    ]
    assert not any(tmp_path.iterdir())  # refused before anything ran


def test_bad_duration_exit_2(tmp_path: Path) -> None:
    status, _, err = call(example("from_mink"), "--duration", "-1", "--out", str(tmp_path))
    assert status == 2
    assert err.strip() == "from_mink: error: --duration must be positive [s], got -1.0"
    status, _, err = call(example("from_mink"), "--hold", "nan", "--out", str(tmp_path))
    assert status == 2
    assert err.strip() == "from_mink: error: --hold must be >= 0 [s], got nan"


# The viewer in a real window. ----------------------------------------------------------


@contextlib.contextmanager
def virtual_display() -> Any:
    """An Xvfb server on a free display number; yields ``":N"``. ``-noreset``: an X server
    resets when its last client leaves, and a client connecting then is refused: the
    likely cause of the viewer's "Failed to open display" right after the screenshot's
    connection closed (once in six CI runs)."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("no virtual display here: Xvfb not found (apt-get install xvfb)")
    read, write = os.pipe()
    args = ["-displayfd", str(write), "-screen", "0", "1280x1024x24", "-br", "-noreset"]
    server = subprocess.Popen(
        [exe, *args, "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    try:
        ready, _, _ = select.select([read], [], [], 20.0)
        number = os.read(read, 64).decode().strip() if ready else ""
        if not number:
            pytest.skip("no virtual display here: Xvfb did not start")
        yield f":{number}"
    finally:
        os.close(read)
        server.terminate()
        server.wait(10)


def screenshot(display: str) -> np.ndarray:
    """(H, W, 3) the root window of ``display``."""
    from PIL import ImageGrab

    return np.asarray(ImageGrab.grab(xdisplay=display).convert("RGB"))


def test_viewer_opens_steps_and_closes_in_a_real_window(tmp_path: Path) -> None:
    example("from_mink")
    with virtual_display() as display:
        assert np.ptp(screenshot(display)) == 0  # the bare root window: blank
        env = {**os.environ, "DISPLAY": display, "MUJOCO_GL": "glfw"}
        env["PYTHONPATH"] = os.pathsep.join([str(EXAMPLES.parent), env.get("PYTHONPATH", "")])
        cmd = [sys.executable, str(EXAMPLES / "from_mink.py"), "--viewer", "--hold", "3"]
        cmd += ["--duration", "0.2", "--no-video", "--json", "--out", str(tmp_path)]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        colours, deadline = 0, time.monotonic() + 40.0
        while proc.poll() is None and time.monotonic() < deadline:
            image = screenshot(display)
            colours = len(np.unique(image.reshape(-1, 3)[::7], axis=0))
            if colours > 50:  # the robot, its floor and shading: a rendered scene
                break
            time.sleep(0.5)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err.decode()
    assert colours > 50, f"the viewer's window stayed blank ({colours} colours)"
    assert json.loads(out)["steps"] == 20
