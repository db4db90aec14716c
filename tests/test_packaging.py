"""Packaging: the wheel lists every package and carries the MJCF scenes.

``make wheel-check`` (in CI) builds the real wheel and runs it outside the checkout;
these tests check the pyproject against the tree, and that an installed layout
(``diffik/_scenes/*.xml``, no checkout around it) finds its scenes.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import diffik
from diffik import scenes

tomllib = pytest.importorskip("tomllib", reason="tomllib needs Python 3.11")

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def test_every_package_is_listed() -> None:
    found = {
        ".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "diffik").rglob("__init__.py")
    }
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    assert listed == found | {"diffik._scenes"}, "pyproject's packages do not match diffik/"


def test_the_scenes_folder_is_package_data() -> None:
    setuptools = PYPROJECT["tool"]["setuptools"]
    assert setuptools["package-dir"] == {"diffik._scenes": "scenes"}
    assert setuptools["package-data"] == {"diffik": ["py.typed"], "diffik._scenes": ["*.xml"]}
    assert (REPO / "diffik" / "py.typed").is_file()
    shipped = sorted(p.stem for p in (REPO / "scenes").glob("*.xml"))
    assert shipped == ["arm7", "planar3", "planar7"]
    # In a checkout the scenes are read from the checkout's own scenes/.
    assert scenes.SCENES_DIR == REPO / "scenes"
    assert diffik.scene_names() == shipped


def test_the_robots_extra_is_in_the_test_extra() -> None:
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert extras["robots"] == ["mujoco-menagerie>=2026.10"]
    assert "mujoco-menagerie>=2026.10" in extras["test"]


def test_an_installed_layout_finds_its_scenes(tmp_path: Path) -> None:
    # What the wheel installs: diffik/ with the scenes as diffik/_scenes, no pyproject.
    site = tmp_path / "site"
    shutil.copytree(REPO / "diffik", site / "diffik", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "scenes", site / "diffik" / "_scenes")
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = (
        "import diffik, diffik.scenes as s; "
        "print(s.SCENES_DIR); print(','.join(diffik.scene_names())); "
        "print(diffik.load_scene('arm7').nq)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(site / "diffik" / "_scenes"), "arm7,planar3,planar7", "7"]
