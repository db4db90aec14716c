"""Argument parsing shared by the subcommands: vectors, scenes, one-line errors."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np


class CLIError(Exception):
    """A bad command-line argument: printed as one line, exit status 2."""


def parse_vector(text: str, name: str, length: int | None = None) -> np.ndarray:
    """Parse ``"3,3"`` into a float array; reject malformed, non-finite, wrong length.

    Args:
        text: comma-separated numbers.
        name: the option's name, for the message (``"--target"``).
        length: the expected number of entries, if fixed.
    """
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise CLIError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise CLIError(f"{name}: expected finite numbers, got {text!r}")
    if length is not None and len(values) != length:
        raise CLIError(f"{name}: expected {length} numbers, got {len(values)} in {text!r}")
    return np.array(values)


def output_dir(path: Path, name: str) -> Path:
    """``path`` made now (with its parents), before any work, so that a bad ``--out`` is
    a one-line error at once rather than a traceback after the run.

    Raises:
        CLIError: it cannot be made, or it is not a writable directory.
    """
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise CLIError(f"{name}: cannot create the directory {str(path)!r} ({reason})") from None
    if not os.access(path, os.W_OK):
        raise CLIError(f"{name}: the directory {str(path)!r} is not writable")
    return path


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"diffik: error: {message}\n")
