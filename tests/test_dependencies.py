"""The core install and its extras (pyproject.toml, README "Install").

``pip install diffik`` installs the core: numpy, scipy, mujoco, mink, qpsolvers with
DAQP, OSQP and ProxQP. Everything else is an extra, imported where it is used, and a
missing one is one :class:`diffik.MissingExtra` naming the extra. The tests here read
the pyproject, walk the package's module-level imports, and run the core in a
subprocess where every extra's module is hidden (``sys.modules[name] = None`` makes
``import name`` raise ``ModuleNotFoundError``). ``make wheel-check`` does the same
with a real core-only install.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import diffik
from diffik.exceptions import import_extra

tomllib = pytest.importorskip("tomllib", reason="tomllib needs Python 3.11")

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
EXTRAS: dict[str, list[str]] = PYPROJECT["project"]["optional-dependencies"]

#: The core, as issue 10 states it.
CORE = {"numpy", "scipy", "mujoco", "mink", "qpsolvers", "daqp", "osqp", "proxsuite"}
#: The other solvers of the ``solvers`` extra (the old hard list minus the core's).
OTHER_SOLVERS = {
    "quadprog",
    "clarabel",
    "piqp",
    "highspy",
    "scs",
    "qpalm",
    "ecos",
    "cvxopt",
    "pyqpmad",
}
#: Modules of the extras: none may be imported at module level in diffik/.
EXTRA_MODULES = {
    "matplotlib",
    "imageio",
    "imageio_ffmpeg",
    "tqdm",
    "dask",
    "distributed",
    "mujoco_menagerie",
    "qpmad",  # pyqpmad's import name
} | OTHER_SOLVERS


def _names(requirements: list[str]) -> set[str]:
    """Distribution names of requirement strings (``"dask[distributed]>=2024.1"``: dask)."""
    return {re.match(r"[A-Za-z0-9_.-]+", r).group(0).lower() for r in requirements}  # type: ignore[union-attr]


def test_the_core_dependencies_are_the_issues_list() -> None:
    assert _names(PYPROJECT["project"]["dependencies"]) == CORE


def test_the_extras() -> None:
    assert _names(EXTRAS["solvers"]) == OTHER_SOLVERS
    assert _names(EXTRAS["viz"]) == {"matplotlib", "imageio", "imageio-ffmpeg"}
    assert _names(EXTRAS["bench"]) == {"tqdm", "matplotlib"}
    assert EXTRAS["dask"] == ["dask[distributed]>=2024.1"]
    assert EXTRAS["robots"] == ["mujoco-menagerie>=2026.10"]
    # No extra repeats a core dependency; all is the union of the others, with the
    # same version bounds; test (what `make install` installs) holds all of it.
    users = ("solvers", "viz", "bench", "dask", "robots")
    assert not any(_names(EXTRAS[e]) & CORE for e in EXTRAS)
    assert set(EXTRAS["all"]) == {r for e in users for r in EXTRAS[e]}
    assert len(EXTRAS["all"]) == len(set(EXTRAS["all"]))
    assert set(EXTRAS["all"]) <= set(EXTRAS["test"])
    assert '-e ".[test,lint]"' in (REPO / "Makefile").read_text()


def _module_level_imports(path: Path) -> set[str]:
    """Top-level packages imported by ``path`` outside functions and ``TYPE_CHECKING``."""
    out: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.Import):
                out.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                out.add(node.module.split(".")[0])
            elif isinstance(node, ast.If):
                if not (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, (ast.Try, ast.With)):
                visit(node.body)

    visit(ast.parse(path.read_text()).body)
    return out


def test_no_module_imports_an_extra_at_import_time() -> None:
    package = REPO / "diffik"
    found = {
        f"{p.relative_to(REPO)}: {m}"
        for p in sorted(package.rglob("*.py"))
        for m in _module_level_imports(p) & EXTRA_MODULES
    }
    assert not found, f"module-level imports of an extra: {sorted(found)}"
    # The walker can fail: the package imports the core at module level.
    assert "qpsolvers" in _module_level_imports(package / "solve" / "registry.py")


def test_import_extra_names_the_extra() -> None:
    with pytest.raises(diffik.MissingExtra, match=r"^no_such_mod is not installed \(needed for "
                       r"figures\): pip install 'diffik\[viz\]'$") as info:  # fmt: skip
        import_extra("no_such_mod.sub", "viz", "figures")
    exc = info.value
    assert (exc.module, exc.extra, exc.feature) == ("no_such_mod", "viz", "figures")
    assert isinstance(exc, ImportError) and isinstance(exc, diffik.DiffIKError)
    assert import_extra("json", "viz", "figures") is json


#: Runs in a subprocess with every extra's module hidden; prints one JSON object.
CORE_ONLY = r"""
import contextlib, io, json, sys
for name in HIDDEN:
    sys.modules[name] = None
import mink
import numpy as np
import diffik
from diffik.cli import main

out = {}
model = diffik.load_scene("planar3")
configuration = mink.Configuration(model)
tip = diffik.VelocityTask("tip", axes="xy", gain=0.01)
tip.set_target(position=[3.0, 3.0, 0.0])
posture = diffik.JointTargetTask(model, q_des=np.zeros(3), gain=0.01)
out["v"] = diffik.solve_ik(configuration, [[tip], [posture]], 1e-3).tolist()
out["solver_v"] = diffik.IKSolver(model, [[tip], [posture]]).solve(configuration, 1e-3).v.tolist()
try:
    diffik.solve_ik(configuration, [[tip], [posture]], 1e-3, solver="quadprog")
except diffik.UnknownSolver as exc:
    out["quadprog"] = str(exc)


def cli(*argv):
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = main(list(argv))
    return [status, stdout.getvalue(), stderr.getvalue()]


tmp = sys.argv[1]
out["solvers"] = cli("solvers")
out["run_json"] = cli("run", "--scene", "arm7", "--json", "--duration", "0.2")
out["run_out"] = cli("run", "--scene", "arm7", "--duration", "0.2", "--out", tmp + "/run")
out["run_video"] = cli("run", "--scene", "arm7", "--duration", "0.2", "--video", tmp + "/v.mp4")
out["ik"] = cli("ik", "--json")
out["ik_out"] = cli("ik", "--out", tmp + "/ik")
out["bench"] = cli("bench", "--quick", "--out", tmp + "/bench")
out["modules"] = sorted(m for m in HIDDEN if sys.modules.get(m) is not None)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def core_only(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("core")
    code = f"HIDDEN = {sorted(EXTRA_MODULES)!r}\n" + CORE_ONLY
    proc = subprocess.run(
        [sys.executable, "-c", code, str(tmp)],
        capture_output=True,
        text=True,
        cwd=tmp,
        env={**_environ(), "PYTHONPATH": str(REPO)},
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    result: dict[str, Any] = json.loads(proc.stdout.splitlines()[-1])
    result["tmp"] = tmp
    return result


def _environ() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def test_the_core_solves_without_any_extra(core_only: dict[str, Any]) -> None:
    v = core_only["v"]
    assert len(v) == 3 and max(abs(x) for x in v) > 0.1
    assert core_only["solver_v"] == pytest.approx(v, abs=1e-9)
    assert core_only["modules"] == []


def test_a_solver_of_the_extra_is_unknown_and_the_installed_are_listed(
    core_only: dict[str, Any],
) -> None:
    assert core_only["quadprog"] == (
        "unknown solver 'quadprog': installed solvers are closed-form, daqp, hdaqp, osqp, proxqp"
    )
    status, stdout, _ = core_only["solvers"]
    assert status == 0
    assert sorted(line.split()[0] for line in stdout.splitlines()[1:]) == [
        "closed-form",
        "daqp",
        "hdaqp",
        "osqp",
        "proxqp",
    ]


def test_the_cli_runs_without_any_extra(core_only: dict[str, Any]) -> None:
    status, stdout, stderr = core_only["run_json"]
    assert status in (0, 1), stderr
    report = json.loads(stdout)
    assert report["scene"] == "arm7" and report["steps"] == 200
    assert report["max_limit_violation"] < 1e-6
    status, stdout, stderr = core_only["ik"]
    assert status == 0, stderr
    assert json.loads(stdout)["converged"] is True


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("run_out", "diffik run: error: matplotlib is not installed (needed for --out's "
                    "figures): pip install 'diffik[viz]'"),
        ("run_video", "diffik run: error: imageio is not installed (needed for --video): "
                      "pip install 'diffik[viz]'"),
        ("ik_out", "diffik ik: error: matplotlib is not installed (needed for figures): "
                   "pip install 'diffik[viz]'"),
        ("bench", "diffik bench: error: tqdm is not installed (needed for diffik bench): "
                  "pip install 'diffik[bench]'"),
    ],
)  # fmt: skip
def test_a_missing_extra_is_one_line_naming_it(
    core_only: dict[str, Any], case: str, message: str
) -> None:
    status, stdout, stderr = core_only[case]
    assert (status, stdout, stderr) == (2, "", message + "\n")


def test_run_checks_its_extras_before_running(core_only: dict[str, Any]) -> None:
    # --out without matplotlib fails before the run: no log written.
    assert not (core_only["tmp"] / "run").exists()
