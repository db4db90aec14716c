"""Argument checks shared by the task classes: gains, costs, finite vectors.

Each raises :class:`~diffik.exceptions.InvalidInput` with a message that names the
argument, the value received and what was expected.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .exceptions import InvalidInput


def check_gain(gain: float, name: str = "gain", low_open: bool = False) -> float:
    """A gain in [0, 1] (mink's convention), or (0, 1] when ``low_open``."""
    ok = isinstance(gain, (int, float, np.floating)) and np.isfinite(gain)
    lo_ok = ok and (gain > 0.0 if low_open else gain >= 0.0)
    if not (lo_ok and gain <= 1.0):
        interval = "(0, 1]" if low_open else "[0, 1] (mink's convention)"
        raise InvalidInput(f"{name} must be in {interval}, got {gain!r}")
    return float(gain)


def check_cost(cost: float | Sequence[float] | np.ndarray, k: int, what: str) -> np.ndarray:
    """Row weights: a non-negative finite scalar or ``k`` of them, returned as (k,)."""
    arr = np.asarray(cost, dtype=float) if is_numeric(cost) else None
    if arr is None or arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (k,)):
        raise InvalidInput(f"cost must be a scalar or {k} values ({what}), got {cost!r}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise InvalidInput(f"cost must be non-negative and finite, got {cost!r}")
    return np.array(np.broadcast_to(arr, (k,)), dtype=float)


def check_vector(value: object, name: str, length: int) -> np.ndarray:
    """A finite float vector of the given length, as a fresh (length,) array."""
    arr = np.asarray(value, dtype=float) if is_numeric(value) else None
    if arr is None or arr.shape != (length,):
        shape = "?" if arr is None else arr.shape
        raise InvalidInput(f"{name} must have shape ({length},), got {value!r} (shape {shape})")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be finite, got {value!r}")
    return np.array(arr)


def is_numeric(value: object) -> bool:
    """Whether ``value`` converts to a float array."""
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True
