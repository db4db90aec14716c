"""Argument parsing shared by the subcommands: vectors, scenes, one-line errors."""

from __future__ import annotations

import argparse
import math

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


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose errors are one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"diffik: error: {message}\n")
