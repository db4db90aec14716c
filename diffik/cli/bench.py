"""``diffik bench``: the benchmark sweep and its report.

Examples::

    diffik bench                      # the full sweep into benchmarks/results/
    diffik bench --quick              # about a minute, into out/bench-quick/
    diffik bench --scenario seed --solver hdaqp daqp --workers 2
    diffik bench --scheduler tcp://127.0.0.1:8786   # on a Dask cluster
    diffik bench --report-only        # rewrite report.md from results.csv
    diffik bench --fresh              # forget results.csv: measure everything again

Rows already in ``results.csv`` are not measured again: ``--fresh`` deletes
the CSV (and the traces) first to measure everything afresh.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..scenes import SCENES_DIR
from .common import CLIError, output_dir

#: The source checkout's top directory (where benchmarks/ lives).
REPO = SCENES_DIR.parent
DEFAULT_OUT = REPO / "benchmarks" / "results"
QUICK_OUT = REPO / "out" / "bench-quick"
#: The closing note of the checked-in report (used when writing into DEFAULT_OUT).
DEFAULT_NOTES = DEFAULT_OUT / "notes.md"


def register(subparsers: Any) -> None:
    """Add the ``bench`` subcommand."""
    parser = subparsers.add_parser(
        "bench",
        help="benchmark backends and solvers against mink and the closed form",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    parser.add_argument("--quick", action="store_true", help="short runs, fewer solvers (~1 min)")
    parser.add_argument(
        "--scenario", nargs="+", action="extend", metavar="NAME", help="only these scenarios"
    )
    parser.add_argument(
        "--solver", nargs="+", action="extend", metavar="NAME", help="only these solvers"
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler, tcp://host:port")
    parser.add_argument(
        "--out",
        type=Path,
        help=f"output directory (default {DEFAULT_OUT}; with --quick {QUICK_OUT})",
    )
    parser.add_argument(
        "--notes",
        type=Path,
        help=f"closing note (markdown; default {DEFAULT_NOTES} for the default --out)",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="delete the CSV and traces first: measure everything"
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite the report from the CSV, measure nothing",
    )
    parser.add_argument("--list", action="store_true", help="list scenarios and methods, then exit")
    parser.set_defaults(func=run)


def _notes(path: Path | None, out: Path) -> str | None:
    if path is None:
        default = out.resolve() == DEFAULT_OUT.resolve() and DEFAULT_NOTES.is_file()
        return DEFAULT_NOTES.read_text() if default else None
    if not path.is_file():
        raise CLIError(f"--notes: no such file {str(path)!r}")
    return path.read_text()


def _list(as_json: bool) -> int:
    from ..bench import scenarios

    listing = {
        name: {
            "description": scenarios.get_scenario(name).description,
            "methods": ["/".join(k) for k in scenarios.method_keys(scenarios.get_scenario(name))],
        }
        for name in scenarios.scenario_names()
    }
    if as_json:
        print(json.dumps(listing, indent=2))
        return 0
    for name, info in listing.items():
        print(f"{name:16s} {info['description']}")
    first = next(iter(listing.values()))
    print("methods:", ", ".join(first["methods"]))
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the sweep (or only the report) and print where the results went."""
    from ..bench import runner, store
    from ..bench.report import write_report

    if args.list:
        return _list(args.json)
    if args.workers < 1:
        raise CLIError(f"--workers: expected a positive integer, got {args.workers}")
    out = output_dir(args.out or (QUICK_OUT if args.quick else DEFAULT_OUT), "--out")
    notes = _notes(args.notes, out)
    if args.report_only:
        rows = store.read_rows(out / runner.CSV_NAME)
        if not rows:
            raise CLIError(f"--report-only: no rows in {out / runner.CSV_NAME}")
        report = write_report(out, rows, notes=notes)
        summary: dict[str, Any] = {"csv": str(out / runner.CSV_NAME), "report": str(report)}
    else:
        options = runner.SweepOptions(
            out=out,
            scenarios=tuple(args.scenario) if args.scenario else None,
            solvers=tuple(args.solver) if args.solver else None,
            quick=args.quick,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not args.no_progress,
            notes=notes,
            fresh=args.fresh,
        )
        summary = runner.summary(runner.sweep(options))
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    for key, value in summary.items():
        print(f"{key}: {value}")
    headline = out / "headline.md"
    if headline.is_file():
        print(headline.read_text(), end="")
    return 0
