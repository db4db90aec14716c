"""``diffik solvers``: the table and the JSON records."""

from __future__ import annotations

import json

import pytest

from diffik.cli import main
from diffik.solve.registry import available_solvers, tight_solvers, tolerance


def test_solvers_json_lists_every_available_solver(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solvers", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == available_solvers()
    by_name = {r["name"]: r for r in rows}
    assert by_name["hdaqp"]["native_hierarchy"] is True
    assert [r["name"] for r in rows if r["native_hierarchy"]] == ["hdaqp"]
    assert by_name["quadprog"]["positive_definite"] is True
    assert by_name["osqp"]["positive_definite"] is False
    assert by_name["osqp"]["matrices"] == "sparse"
    assert by_name["daqp"]["backend"] == "cascade"
    for r in rows:
        assert r["tolerance"] == tolerance(r["name"])
        assert r["tight"] == (r["name"] in tight_solvers())


def test_solvers_table_has_one_line_per_solver(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solvers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:3] == ["solver", "backend", "native"]
    assert [line.split()[0] for line in lines[1:]] == available_solvers()
    hdaqp = next(line for line in lines if line.startswith("hdaqp"))
    assert hdaqp.split()[1:4] == ["hdaqp", "yes", "yes"]
