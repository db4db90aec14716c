"""MuJoCo Menagerie robots by name in ``diffik.load_scene`` and ``--scene``, and the
one-line errors when the loader, the download or the local tree is missing.

The robots come from the local tree (``MENAGERIE_ROOT``, see ``conftest.py``); the
error cases point the loader at empty temporary folders and a ``file://`` URL, or at an
https host with the resolver and the download replaced, so nothing here reaches the
network.
"""

from __future__ import annotations

import socket
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import pytest

import diffik
from diffik import scenes
from diffik.cli import main

mm = pytest.importorskip("mujoco_menagerie", reason="mujoco_menagerie is not installed")

Loader = Callable[..., mujoco.MjModel]

#: (robot, nq, nv, a site it must have): floating bases have nq = nv + 1 (a quaternion).
ROBOTS = [
    ("unitree_g1", 44, 43, "left_palm"),
    ("unitree_h1", 26, 25, "left_wrist"),
    ("kuka_iiwa_14", 7, 7, "attachment_site"),
    ("aloha", 16, 16, "left/gripper"),
]


def _geom_names(model: mujoco.MjModel) -> set[str]:
    return {model.geom(i).name for i in range(model.ngeom)}


@pytest.mark.parametrize(("name", "nq", "nv", "site"), ROBOTS, ids=[r[0] for r in ROBOTS])
def test_robot_loads_by_name(
    menagerie_model: Loader, name: str, nq: int, nv: int, site: str
) -> None:
    model = menagerie_model(name)
    assert (model.nq, model.nv) == (nq, nv)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site) >= 0
    # The default entry point is the robot's scene: it adds the floor.
    assert "floor" in _geom_names(model)


def test_name_with_entry_point(menagerie_model: Loader) -> None:
    robot = menagerie_model("unitree_g1", "g1")  # the robot alone: no floor
    assert (robot.nq, robot.nv) == (44, 43)
    assert "floor" not in _geom_names(robot)
    arm = menagerie_model("kuka_iiwa_14", "iiwa14")
    assert (arm.nq, arm.nv) == (7, 7)
    assert "floor" not in _geom_names(arm)


def test_shipped_scene_names_take_precedence(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "kuka_iiwa_14.xml").write_text(
        '<mujoco model="impostor"><worldbody><body><joint name="j"/>'
        '<geom size="0.1"/></body></worldbody></mujoco>'
    )
    monkeypatch.setattr(scenes, "SCENES_DIR", tmp_path)
    model = diffik.load_scene("kuka_iiwa_14")
    assert (model.nq, model.nv) == (1, 1)
    assert model.joint(0).name == "j"


def _one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(exc.value)
    assert "\n" not in text, text
    return text


def test_unknown_name_lists_scenes_and_closest_robots() -> None:
    with pytest.raises(diffik.UnknownScene) as info:
        diffik.load_scene("unitree_g2")
    text = _one_line(info)
    assert text.startswith(
        "unknown scene 'unitree_g2': expected one of arm7, planar3, planar7, 'planarN' "
        "(a generated N-link planar arm), a path to an MJCF file or a MuJoCo Menagerie "
        "robot name (closest: "
    ), text
    closest = text.split("closest: ")[1].split(";")[0]
    assert "'unitree_g1'" in closest
    assert text.endswith(f"`mujoco-menagerie names` lists all {len(mm.names())})"), text
    assert isinstance(info.value, diffik.InvalidInput)


def test_unknown_name_without_a_close_robot() -> None:
    with pytest.raises(diffik.UnknownScene) as info:
        diffik.load_scene("zzqqxx")
    text = _one_line(info)
    assert "closest" not in text
    assert text.endswith(
        f"MuJoCo Menagerie robot name (`mujoco-menagerie names` lists all {len(mm.names())})"
    ), text


def test_unknown_entry_point_lists_the_robots_entries() -> None:
    with pytest.raises(diffik.UnknownScene) as info:
        diffik.load_scene("kuka_iiwa_14:nope")
    assert _one_line(info).endswith(
        "('kuka_iiwa_14' has no entry point 'nope'; its entry points are iiwa14, scene)"
    )


def test_download_failure_names_menagerie_root(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv("MENAGERIE_ROOT", raising=False)
    monkeypatch.setenv("MENAGERIE_CACHE_DIR", str(tmp_path / "cache"))
    # A file:// URL to nowhere: the loader fails at once ("not found"), no retries.
    monkeypatch.setenv("MENAGERIE_BASE_URL", (tmp_path / "nowhere").as_uri())
    with pytest.raises(diffik.RobotUnavailable) as info:
        diffik.load_scene("aloha")
    text = _one_line(info)
    assert text.startswith(
        "MuJoCo Menagerie robot 'aloha' is unavailable: it is not in the download cache "
        f"{str(tmp_path / 'cache')!r} and downloading it failed ("
    ), text
    assert text.endswith(
        "without internet, set MENAGERIE_ROOT to a local Menagerie tree holding the 'aloha' folder"
    ), text
    assert (tmp_path / "nowhere").as_uri() in text  # the loader's own detail: the URL
    assert isinstance(info.value, diffik.DiffIKError)
    assert info.value.name == "aloha"


@pytest.fixture
def offline_loader(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[str]:
    """The loader pointed at an empty cache and an https host, no proxy; ``Robot.model``
    (the download) records the robots asked for and fails unless a test replaces it."""
    monkeypatch.delenv("MENAGERIE_ROOT", raising=False)
    monkeypatch.setenv("MENAGERIE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("MENAGERIE_BASE_URL", "https://menagerie.example/assets")
    monkeypatch.setattr(urllib.request, "getproxies", dict)
    asked: list[str] = []

    def download(robot: Any, entry: Any = None, cache: Any = None) -> mujoco.MjModel:
        asked.append(robot.name)
        raise AssertionError("no download expected")

    monkeypatch.setattr(mm.Robot, "model", download)
    return asked


def _failing(asked: list[str], cause: OSError) -> Callable[..., mujoco.MjModel]:
    """A ``Robot.model`` that fails as the loader does after its retries, from ``cause``."""

    def download(robot: Any, entry: Any = None, cache: Any = None) -> mujoco.MjModel:
        asked.append(robot.name)
        raise mm.DownloadError(f"https://menagerie.example/assets/{robot.name}: {cause}") from cause

    return download


def test_an_unresolvable_host_fails_at_once(
    offline_loader: list[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Offline, the loader's three attempts per robot (7 s of sleeps) are not made."""

    def no_dns(host: str, *args: Any) -> Any:
        assert host == "menagerie.example"
        raise socket.gaierror(-2, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", no_dns)
    for robot in ("aloha", "unitree_g1"):
        with pytest.raises(diffik.RobotUnavailable) as info:
            diffik.load_scene(robot)
        assert _one_line(info) == (
            f"MuJoCo Menagerie robot {robot!r} is unavailable: it is not in the download cache "
            f"{str(tmp_path / 'cache')!r} and downloading it failed "
            "(https://menagerie.example/assets: its host 'menagerie.example' does not resolve "
            "([Errno -2] Name or service not known)); without internet, set MENAGERIE_ROOT to "
            f"a local Menagerie tree holding the {robot!r} folder"
        )
    assert offline_loader == []  # the download was never attempted


def test_a_cached_robot_loads_offline(
    offline_loader: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """In the download cache, a robot needs no host: the resolver is not asked."""
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a: pytest.fail("resolved the host"))
    monkeypatch.setattr(mm.Cache, "is_cached", lambda self, robot: robot.name == "aloha")
    planar = diffik.load_scene("planar3")
    monkeypatch.setattr(mm.Robot, "model", lambda robot, entry=None, cache=None: planar)
    assert diffik.load_scene("aloha") is planar


def test_behind_a_proxy_the_host_is_not_resolved_first(
    offline_loader: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A proxy resolves the host itself: the loader is asked, its failure reported."""
    monkeypatch.setattr(urllib.request, "getproxies", lambda: {"https": "http://proxy:3128"})
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a: pytest.fail("resolved the host"))
    monkeypatch.setattr(mm.Robot, "model", _failing(offline_loader, OSError("HTTP 407 from proxy")))
    with pytest.raises(diffik.RobotUnavailable) as info:
        diffik.load_scene("aloha")
    assert "(https://menagerie.example/assets/aloha: HTTP 407 from proxy)" in _one_line(info)
    assert offline_loader == ["aloha"]


def test_a_host_that_resolves_is_downloaded_from(
    offline_loader: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Online the loader downloads as before (here it fails: its reason is reported)."""
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a: [])
    cause = urllib.error.URLError(ConnectionRefusedError(111, "Connection refused"))
    monkeypatch.setattr(mm.Robot, "model", _failing(offline_loader, cause))
    with pytest.raises(diffik.RobotUnavailable) as info:
        diffik.load_scene("aloha")
    assert f"(https://menagerie.example/assets/aloha: {cause}); without internet" in _one_line(info)
    assert offline_loader == ["aloha"]


def test_menagerie_root_without_the_robot(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(diffik.RobotUnavailable) as info:
        diffik.load_scene("unitree_h1:h1")
    assert _one_line(info) == (
        f"MuJoCo Menagerie robot 'unitree_h1:h1' is unavailable: MENAGERIE_ROOT={tmp_path} "
        "has no folder 'unitree_h1' (put the robot's Menagerie folder there, or unset "
        "MENAGERIE_ROOT to download it)"
    )


def test_a_robot_that_does_not_compile(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    (tmp_path / "kuka_iiwa_14").mkdir()
    (tmp_path / "kuka_iiwa_14" / "scene.xml").write_text("<mujoco><worldbody><bogus/>")
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(diffik.RobotUnavailable) as info:
        diffik.load_scene("kuka_iiwa_14")
    assert _one_line(info).startswith(
        "MuJoCo Menagerie robot 'kuka_iiwa_14' is unavailable: its entry point does not "
        "compile from MENAGERIE_ROOT: "
    )


def _cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str]:
    status = main(argv)
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return status, err.strip()


@pytest.mark.parametrize("command", ["run", "ik", "manifold"])
def test_every_scene_option_goes_through_load_scene(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    command: str,
) -> None:
    status, err = _cli(capsys, [command, "--scene", "unitree_g2"])
    assert status == 2
    assert f"diffik {command}: error: " in err
    assert "unknown scene 'unitree_g2'" in err and "'unitree_g1'" in err
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    status, err = _cli(capsys, [command, "--scene", "aloha"])
    assert status == 2
    assert f"MENAGERIE_ROOT={tmp_path} has no folder 'aloha'" in err


def test_ik_loads_the_robot_then_asks_for_a_planar_arm(
    capsys: pytest.CaptureFixture[str], menagerie_model: Loader
) -> None:
    menagerie_model("kuka_iiwa_14")  # skips unless the robot is on disk
    status, err = _cli(capsys, ["ik", "--scene", "kuka_iiwa_14"])
    assert status == 2
    assert err == (
        "diffik ik: error: --scene 'kuka_iiwa_14': not a planar arm (expected a scene "
        "made by diffik.scenes.planar_arm_xml, e.g. planar3 or planar7)"
    )
