"""The argument checks, in one place: gains, costs, vectors, scalars, matrices, rows, dt.

The checks of level structure and entries (``check_levels``, labelled by level and entry)
are :mod:`diffik.hqp.rows`'; those of limits :func:`diffik.hqp.hard_rows.check_limits`.

Each raises :class:`~diffik.exceptions.InvalidInput` with a message that names the
argument, the value received and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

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


def check_rows(
    a: Any, b: Any, nv: int, what: str, bounds: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(M, v)`` row block of shapes (m, nv), (m,); ``None`` gives m = 0.

    ``bounds``: ``v`` bounds inequality rows, so ``+inf`` (a row that never binds) is
    allowed; ``False`` (an equality level's ``b``): every value must be finite."""
    if a is None and b is None:
        return np.zeros((0, nv)), np.zeros(0)
    try:
        m = np.atleast_2d(np.asarray(a, dtype=float))
        v = np.atleast_1d(np.asarray(b, dtype=float))
    except (TypeError, ValueError):
        raise InvalidInput(f"{what}: expected arrays of numbers, got {a!r} and {b!r}") from None
    if m.ndim != 2 or m.shape[1] != nv:
        raise InvalidInput(f"{what}: the matrix must have shape (m, {nv}), got {np.shape(a)}")
    if v.shape != (m.shape[0],):
        raise InvalidInput(f"{what}: the vector must have shape ({m.shape[0]},), got {v.shape}")
    if not np.all(np.isfinite(m)):
        raise InvalidInput(f"{what}: the matrix must be finite, got {m!r}")
    if not bounds and not np.all(np.isfinite(v)):
        raise InvalidInput(f"{what}: the vector must be finite, got {v!r}")
    if np.any(np.isnan(v)) or np.any(v == -np.inf):
        raise InvalidInput(f"{what}: the vector must be finite (or +inf for a bound), got {v!r}")
    return m, v


def check_dt(dt: Any) -> float:
    """``dt`` as a float, or :class:`InvalidInput` unless finite and positive [s]."""
    if type(dt) is float and 0.0 < dt < math.inf:
        return dt
    if isinstance(dt, (bool, np.bool_, str, bytes)):  # float() would take True and "0.01"
        raise InvalidInput(f"dt must be a positive finite number [s], got {dt!r}")
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise InvalidInput(f"dt must be a positive finite number [s], got {dt!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise InvalidInput(f"dt must be a positive finite number [s], got {dt!r}")
    return value


def check_flat_vector(value: Any, name: str, length: int) -> np.ndarray:
    """A fresh finite float array of shape (length,), any input shape flattened (the seed's
    arguments: lists of link lengths, targets), or :class:`InvalidInput`."""
    try:
        array = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be {length} numbers, got {value!r}") from None
    if array.size != length:
        raise InvalidInput(f"{name} must have {length} entries, got {array.size}: {value!r}")
    if not np.all(np.isfinite(array)):
        raise InvalidInput(f"{name} must be finite, got {array.tolist()}")
    return array


def check_scalar(value: object, name: str, what: str, nonneg: bool = False) -> float:
    """A finite number (non-negative when ``nonneg``; not a bool) as a float, or
    InvalidInput saying ``name must be <what>``."""
    ok = (
        isinstance(value, (int, float, np.floating, np.integer))
        and not isinstance(value, bool)
        and np.isfinite(value)
    )
    if not ok or (nonneg and value < 0):  # type: ignore[operator]
        raise InvalidInput(f"{name} must be {what}, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def check_matrix(x: Any, name: str) -> np.ndarray:
    """A finite 2-D float array, or InvalidInput naming ``name``."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be a 2-D array of numbers, got {x!r}") from None
    if a.ndim != 2:
        raise InvalidInput(f"{name} must be 2-D (m, n), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} must be finite, got {a.tolist()}")
    return a
