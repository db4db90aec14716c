"""The ``diffik`` command line: one module per subcommand under ``diffik.cli``.

Each subcommand module defines ``register(subparsers)``, which adds its parser
and sets ``func`` to a callable ``(args) -> int`` (the exit status).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from collections.abc import Sequence

from ..exceptions import DiffIKError
from .common import ArgumentParser, CLIError

#: Subcommand modules, in the order ``diffik --help`` lists them.
SUBCOMMANDS = ("run", "ik", "manifold", "bench", "solvers")


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="diffik",
        description="Strict-priority differential inverse kinematics in MuJoCo.",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"diffik {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    for name in SUBCOMMANDS:
        module_name = f"{__name__}.{name}"
        if importlib.util.find_spec(module_name) is None:
            continue
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``diffik`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (CLIError, DiffIKError) as exc:
        print(f"diffik {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (``diffik ... --json | head``): no traceback; send the
        # interpreter's final flush to /dev/null and exit as a SIGPIPE'd tool would.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
