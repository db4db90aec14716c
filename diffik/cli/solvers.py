"""``diffik solvers``: the installed backends and solvers, and how diffik drives them.

Examples::

    diffik solvers            # a table
    diffik solvers --json     # one JSON record per solver

Columns: the name to pass as ``solver``; the backend (``cascade``: one QP per level
through qpsolvers; ``hdaqp``: DAQP's native hierarchy, one call; ``closed-form``: the
recursive projector, no inequalities); whether it solves a hierarchy natively;
whether it needs a positive-definite Hessian; the matrices it is given; the tolerance
the tests hold it to (relative, see ``diffik.solve.registry.SOLVERS``); whether it is tight.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from ..solve.registry import describe


def register(subparsers: Any) -> None:
    """Add the ``solvers`` subcommand."""
    parser = subparsers.add_parser(
        "solvers",
        help="list the installed backends and solvers",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    parser.add_argument("--json", action="store_true", help="print JSON records instead")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rows = describe()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    header = ("solver", "backend", "native", "needs PD", "matrices", "tolerance", "tight")
    table = [
        (
            r["name"],
            r["backend"],
            "yes" if r["native_hierarchy"] else "no",
            "yes" if r["positive_definite"] else "no",
            r["matrices"],
            f"{r['tolerance']:.0e}",
            "yes" if r["tight"] else "no",
        )
        for r in rows
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(header, *table, strict=False)]
    for line in (header, *table):
        print("  ".join(str(x).ljust(w) for x, w in zip(line, widths, strict=True)).rstrip())
    return 0
