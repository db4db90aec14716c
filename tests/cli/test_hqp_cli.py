"""``diffik solvers``: the table and the JSON records, against facts stated here.

The tolerances and the tight set are asserted as numbers written in this file (the
values ``diffik.solve.registry.SOLVERS`` tables for a few named solvers, and the
threshold 1e-6 of "tight"), not read back from the registry the CLI prints: a wrong
``SOLVERS`` entry for these solvers fails here. ``tests/solve/test_hqp_backends.py``
checks that each solver meets its tolerance.
"""

from __future__ import annotations

import json

import pytest
import qpsolvers

from diffik.cli import main

#: (tolerance, tight) as tabled for a few solvers: the reference, the native hierarchy,
#: the dual active sets (tight) and two loose ones.
TABLED = {
    "closed-form": (1e-10, True),
    "hdaqp": (1e-7, True),
    "daqp": (1e-6, True),
    "quadprog": (1e-8, True),
    "osqp": (1e-7, False),
    "clarabel": (1e-6, False),
}


def _json_rows(capsys: pytest.CaptureFixture[str]) -> dict[str, dict]:
    assert main(["solvers", "--json"]) == 0
    return {r["name"]: r for r in json.loads(capsys.readouterr().out)}


def test_solvers_json_lists_every_available_solver(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solvers", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    names = [r["name"] for r in rows]
    assert names[:2] == ["closed-form", "hdaqp"]
    assert names[2:] == sorted(qpsolvers.available_solvers)
    by_name = {r["name"]: r for r in rows}
    assert by_name["hdaqp"]["native_hierarchy"] is True
    assert [r["name"] for r in rows if r["native_hierarchy"]] == ["hdaqp"]
    assert by_name["quadprog"]["positive_definite"] is True
    assert by_name["osqp"]["positive_definite"] is False
    assert by_name["osqp"]["matrices"] == "sparse"
    assert by_name["daqp"]["backend"] == "cascade"
    assert by_name["closed-form"]["matrices"] == "none"


@pytest.mark.parametrize(("name", "expected"), sorted(TABLED.items()))
def test_tabled_tolerance_and_tightness(
    capsys: pytest.CaptureFixture[str], name: str, expected: tuple[float, bool]
) -> None:
    rows = _json_rows(capsys)
    if name not in rows:
        pytest.skip(f"solver {name!r} is not installed here")
    assert (rows[name]["tolerance"], rows[name]["tight"]) == expected


def test_every_tight_solver_is_within_1e_6(capsys: pytest.CaptureFixture[str]) -> None:
    rows = _json_rows(capsys)
    tight = [r for r in rows.values() if r["tight"]]
    assert {"closed-form", "hdaqp", "daqp"} <= {r["name"] for r in tight}
    assert all(r["tolerance"] <= 1e-6 for r in tight)


def test_a_solver_not_installed_is_not_listed_and_an_untabled_one_is_loose(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # This machine without scs and with a qpsolvers name diffik does not table.
    installed = [s for s in qpsolvers.available_solvers if s != "scs"] + ["untabled_qp"]
    monkeypatch.setattr(qpsolvers, "available_solvers", installed)
    assert main(["solvers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    first = [line.split()[0] for line in lines[1:]]
    assert "scs" not in first
    untabled = next(line for line in lines if line.startswith("untabled_qp"))
    assert untabled.split()[1:] == ["cascade", "no", "no", "sparse", "1e-05", "no"]
    rows = _json_rows(capsys)
    assert "scs" not in rows
    assert rows["untabled_qp"]["note"] == "not tabled"


def test_solvers_table_has_one_line_per_solver(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solvers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == [
        "solver",
        "backend",
        "native",
        "needs",
        "PD",
        "matrices",
        "tolerance",
        "tight",
    ]
    assert [line.split()[0] for line in lines[1:]] == [
        "closed-form",
        "hdaqp",
        *sorted(qpsolvers.available_solvers),
    ]
    hdaqp = next(line for line in lines if line.startswith("hdaqp"))
    assert hdaqp.split()[1:] == ["hdaqp", "yes", "yes", "dense", "1e-07", "yes"]
    quadprog = next(line for line in lines if line.startswith("quadprog"))
    assert quadprog.split()[1:] == ["cascade", "no", "yes", "dense", "1e-08", "yes"]
