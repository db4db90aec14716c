"""Shared test set-up: the layout, MuJoCo Menagerie robots from a local tree (skipped when absent).

Layout: the test folders mirror the package (``tests/tasks``, ``robots``, ``hqp``, ``solve``,
``loop``, ``seed``, ``viz``, ``bench``, ``cli``); the cross-cutting files (strictness,
``test_robust_*``, architecture, README, examples, packaging, real robots) stay at the top.
Every folder is a package (an ``__init__.py``), so pytest's default ``prepend`` import mode
names each test module by its path (``tests.solve.test_ik_solver``): two folders may hold
files of the same name, and the shared helpers are imported as ``tests.helpers.<name>``
(``hqp_helpers``: the seed's levels and step; ``bench_fakes``: a fake benchmark catalogue;
``fd``: the one finite-difference Jacobian). The repository root is on ``sys.path`` (pytest
inserts it, the first folder above ``tests/`` without an ``__init__.py``), from
``python -m pytest`` at the root and ``make test`` alike. Test data: ``tests/data``.

- ``MENAGERIE_ROOT`` defaults to ``<repo>/../shared/menagerie`` when that folder exists
  (the machines here cannot download; a ``MENAGERIE_ROOT`` already set wins).
- The fixture ``planar3``: the seed's arm (``diffik.load_scene("planar3")``), one
  compiled model per test module (as each module had its own).
- The fixture ``menagerie_model`` is a function ``(name, entry=None) -> mujoco.MjModel``:
  the robot's default scene (or the named entry point) through ``diffik.load_scene``,
  compiled once per session and handed out as a fresh copy. It skips the test, saying
  why, when ``mujoco_menagerie`` is not installed or the robot is not on disk
  (``MENAGERIE_ROOT`` lacks its folder; or no ``MENAGERIE_ROOT`` and not in the loader's
  download cache): tests never download. ::

      def test_g1_stands(menagerie_model):
          model = menagerie_model("unitree_g1")            # the scene: floor and light
          arm = menagerie_model("kuka_iiwa_14", "iiwa14")  # the arm alone
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from pathlib import Path

import mujoco
import pytest

import diffik

LOCAL_MENAGERIE = Path(__file__).resolve().parent.parent.parent / "shared" / "menagerie"
if LOCAL_MENAGERIE.is_dir():
    os.environ.setdefault("MENAGERIE_ROOT", str(LOCAL_MENAGERIE))

_COMPILED: dict[tuple[str, str | None], mujoco.MjModel] = {}


def menagerie_skip_reason(name: str) -> str | None:
    """Why the Menagerie robot ``name`` cannot be loaded offline here, or ``None``."""
    try:
        import mujoco_menagerie as mm
    except ImportError:
        return "mujoco_menagerie is not installed (pip install 'diffik[robots]')"
    root = os.environ.get("MENAGERIE_ROOT")
    if root:
        if not (Path(root) / name).is_dir():
            return f"Menagerie robot {name!r} is not on disk: MENAGERIE_ROOT={root} lacks it"
        return None
    if not mm.Cache().is_cached(mm.get(name)):
        return (
            f"Menagerie robot {name!r} is not in the download cache and tests never "
            f"download: set MENAGERIE_ROOT (e.g. to {LOCAL_MENAGERIE})"
        )
    return None


def load_menagerie_model(name: str, entry: str | None = None) -> mujoco.MjModel:
    """A fresh copy of the Menagerie robot ``name`` (entry point ``entry``); skips if absent."""
    reason = menagerie_skip_reason(name)
    if reason is not None:
        pytest.skip(reason)
    key = (name, entry)
    if key not in _COMPILED:
        _COMPILED[key] = diffik.load_scene(f"{name}:{entry}" if entry else name)
    return copy.deepcopy(_COMPILED[key])


@pytest.fixture
def menagerie_model() -> Callable[..., mujoco.MjModel]:
    """``menagerie_model(name, entry=None)``: see :func:`load_menagerie_model`."""
    return load_menagerie_model


@pytest.fixture(scope="module")
def planar3() -> mujoco.MjModel:
    """The seed's arm, links 5, 4, 3 m (``diffik.load_scene("planar3")``)."""
    return diffik.load_scene("planar3")
