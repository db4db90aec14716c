"""The benchmark's long CSV (one row per scenario, method, solver and run) and its traces.

Rows are appended as each scenario finishes, so an interrupted sweep keeps
what it measured and a re-run skips it (:func:`measured_keys`). Missing
values (a method that never solved a step, a level the scenario does not
have) are written as empty cells and read back as NaN.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..exceptions import InvalidInput
from .records import MAX_LEVELS

#: The CSV's columns, in order. Times are in microseconds [us].
COLUMNS: tuple[str, ...] = (
    "scenario",
    "scene",
    "method",
    "solver",
    "run",
    "levels",
    "nlinks",
    "steps",
    "success_rate",
    "t_median_us",
    "t_p95_us",
    "t_p99_us",
    "t_mean_us",
    "t_update_us",
    "t_build_us",
    "t_solve_us",
    "baseline_median_us",
    "ratio_to_baseline",
    *(f"res{k}_{kind}" for k in range(1, MAX_LEVELS + 1) for kind in ("median", "final")),
    "leakage",
    "violation",
    "steps_to_converge",
    "final_error",
    "worker",
    "session",
    "note",
    # Added with the real-robot scenarios (a CSV written before them is migrated):
    "exceptions",
    "goal_success",
    "held_drift",
    # Added with the robots' check against the reference cascades:
    "reference_gap",
)
#: The columns of CSVs written before the real-robot scenarios: read as NaN, migrated on append.
OLD_COLUMNS: tuple[str, ...] = COLUMNS[: COLUMNS.index("note") + 1]
#: ... and before the reference gap.
ROBOT_COLUMNS: tuple[str, ...] = COLUMNS[: COLUMNS.index("held_drift") + 1]
#: Every earlier header: its rows are read with the later cells NaN, rewritten on append.
EARLIER = (OLD_COLUMNS, ROBOT_COLUMNS)
_TEXT = frozenset({"scenario", "scene", "method", "solver", "worker", "session", "note"})
_INT = frozenset({"run", "levels", "nlinks", "steps"})


def _known_header(header: Any) -> bool:
    return header is not None and (tuple(header) == COLUMNS or tuple(header) in EARLIER)


Key = tuple[str, str, str, int]


def row_key(row: Mapping[str, Any]) -> Key:
    """``(scenario, method, solver, run)``: what makes a row unique."""
    return (str(row["scenario"]), str(row["method"]), str(row["solver"]), int(row["run"]))


def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def _parse(column: str, text: str) -> Any:
    if column in _TEXT:
        return text
    if column in _INT:
        return int(text)
    return math.nan if text == "" else float(text)


def append_rows(path: Path, rows: Iterable[Mapping[str, Any]]) -> int:
    """Append rows to the CSV at ``path`` (writing the header if the file is new).

    Returns:
        The number of rows written.

    Raises:
        InvalidInput: a row lacks a column of :data:`COLUMNS`, or the existing
            file has a different header (one of :data:`EARLIER` is rewritten under
            :data:`COLUMNS` first, its new cells empty).
    """
    rows = list(rows)
    for row in rows:
        missing = [c for c in COLUMNS if c not in row]
        if missing:
            raise InvalidInput(f"row {row_key(row)} lacks the columns {missing}")
    new = not path.is_file() or path.stat().st_size == 0
    if not new:
        with path.open(newline="") as handle:
            header = next(csv.reader(handle), [])
        if tuple(header) in EARLIER:
            old = read_rows(path)
            path.write_text("")
            append_rows(path, old)
        elif tuple(header) != COLUMNS:
            raise InvalidInput(
                f"{path} has the columns {header}, expected {list(COLUMNS)}: "
                "move it away or choose another --out"
            )
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as handle:
        writer = csv.writer(handle)
        if new:
            writer.writerow(COLUMNS)
        for row in rows:
            writer.writerow([_format(row[c]) for c in COLUMNS])
    return len(rows)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Every row of the CSV at ``path`` (an empty list if there is no file)."""
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames is not None and not _known_header(reader.fieldnames):
            raise InvalidInput(
                f"{path} has the columns {reader.fieldnames}, expected {list(COLUMNS)}"
            )
        return [{c: _parse(c, row.get(c) or "") for c in COLUMNS} for row in reader]


def measured_keys(rows: Iterable[Mapping[str, Any]]) -> set[Key]:
    """The ``(scenario, method, solver, run)`` keys already in ``rows``."""
    return {row_key(r) for r in rows}


#: Significant digits of the stored traces (they only feed the figures).
TRACE_DIGITS = 5


def _clean(value: Any) -> Any:
    """NaN and infinities (an unknown leakage step) are not JSON: store them as null.

    Floats are rounded to :data:`TRACE_DIGITS` significant digits.
    """
    if isinstance(value, float):
        return float(f"{value:.{TRACE_DIGITS}g}") if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def write_traces(path: Path, traces: Iterable[Mapping[str, Any]]) -> None:
    """Merge traces into the JSON file at ``path`` (keyed by scenario, method, solver)."""
    merged = read_traces(path)
    for trace in traces:
        merged[f"{trace['scenario']}|{trace['method']}|{trace['solver']}"] = dict(trace)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(merged), allow_nan=False))


def read_traces(path: Path) -> dict[str, dict[str, Any]]:
    """The traces stored at ``path`` (empty if there is no file)."""
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    if not isinstance(data, dict):
        raise InvalidInput(f"{path} does not hold a JSON object of traces")
    return data
