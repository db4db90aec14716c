"""The benchmark's CSV store: round trip, NaN cells, header checks, keys, traces."""

import math
from pathlib import Path

import pytest

from diffik import InvalidInput
from diffik.bench import store
from tests.helpers.bench_fakes import full_row


def test_rows_round_trip_with_missing_values(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    first = full_row(run=0, t_median_us=12.5, leakage=0.0, note="ok, fine")
    second = full_row(run=1, t_median_us=1e-17, res1_final=3.25e-9)
    assert store.append_rows(path, [first]) == 1
    assert store.append_rows(path, [second]) == 1  # appends under the same header
    rows = store.read_rows(path)
    assert len(rows) == 2
    assert path.read_text().count("scenario,scene,method") == 1
    assert rows[0]["t_median_us"] == 12.5 and rows[0]["note"] == "ok, fine"
    assert rows[1]["t_median_us"] == 1e-17 and rows[1]["res1_final"] == 3.25e-9
    assert rows[1]["run"] == 1 and isinstance(rows[1]["run"], int)
    assert math.isnan(rows[0]["res4_final"])
    assert store.measured_keys(rows) == {("s", "hdaqp", "hdaqp", 0), ("s", "hdaqp", "hdaqp", 1)}


def test_a_row_without_every_column_is_refused(tmp_path: Path) -> None:
    row = full_row()
    del row["leakage"]
    with pytest.raises(InvalidInput, match=r"lacks the columns \['leakage'\]"):
        store.append_rows(tmp_path / "r.csv", [row])


def test_a_csv_with_other_columns_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(InvalidInput, match="has the columns"):
        store.append_rows(path, [full_row()])
    with pytest.raises(InvalidInput, match="has the columns"):
        store.read_rows(path)
    assert store.read_rows(tmp_path / "absent.csv") == []


def test_traces_merge_and_store_nan_as_null(tmp_path: Path) -> None:
    path = tmp_path / "traces.json"
    trace = {"scenario": "s", "method": "m", "solver": "x", "residuals": [[1.0, 2.0]],
             "alone": [math.nan], "errors": [0.123456789, 1.0000049e-13]}  # fmt: skip
    store.write_traces(path, [trace])
    store.write_traces(path, [{**trace, "solver": "y"}])
    data = store.read_traces(path)
    assert sorted(data) == ["s|m|x", "s|m|y"]
    assert data["s|m|x"]["alone"] == [None]
    assert data["s|m|x"]["residuals"] == [[1.0, 2.0]]
    assert "NaN" not in path.read_text()
    assert data["s|m|x"]["errors"] == [0.12346, 1.0e-13]  # five significant digits
