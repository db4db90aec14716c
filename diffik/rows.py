"""Rows from tasks and limits: what each entry of a level contributes, validated.

An equality task gives ``A = diag(c) J`` and ``b = c * (f - a e)`` (rows of cost 0
dropped); an inequality task or a limit gives ``C = c G`` and ``d = c h`` (rows with
``h = +inf`` dropped). Every value is checked: shapes against ``nv``, finiteness,
and mink's own errors (a task without a target) become :class:`InvalidInput`.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np

from .exceptions import InvalidInput

_DEFAULT_LIMITS: dict[int, tuple[Any, list[Any]]] = {}


def check_rows(a: Any, b: Any, nv: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(M, v)`` row block of shapes (m, nv), (m,); ``None`` gives m = 0."""
    if a is None and b is None:
        return np.zeros((0, nv)), np.zeros(0)
    m = np.atleast_2d(np.asarray(a, dtype=float))
    v = np.atleast_1d(np.asarray(b, dtype=float))
    if m.ndim != 2 or m.shape[1] != nv:
        raise InvalidInput(f"{what}: the matrix must have shape (m, {nv}), got {np.shape(a)}")
    if v.shape != (m.shape[0],):
        raise InvalidInput(f"{what}: the vector must have shape ({m.shape[0]},), got {v.shape}")
    if not np.all(np.isfinite(m)):
        raise InvalidInput(f"{what}: the matrix must be finite, got {m!r}")
    if np.any(np.isnan(v)) or np.any(v == -np.inf):
        raise InvalidInput(f"{what}: the vector must be finite (or +inf for a bound), got {v!r}")
    return m, v


def entry_name(entry: Any) -> str:
    return type(entry).__name__


def equality_rows(
    task: Any, configuration: mink.Configuration, dt: float, where: str
) -> tuple[np.ndarray, np.ndarray]:
    nv = configuration.model.nv
    try:
        e = np.asarray(task.compute_error(configuration), dtype=float)
        jac = np.asarray(task.compute_jacobian(configuration), dtype=float)
        ff = (
            np.asarray(task.compute_feedforward(configuration, dt), dtype=float)
            if hasattr(task, "compute_feedforward")
            else None
        )
    except mink.exceptions.MinkError as exc:
        raise InvalidInput(f"{where}: {exc}") from exc
    k = e.shape[0] if e.ndim == 1 else -1
    if k < 0 or jac.shape != (k, nv):
        raise InvalidInput(
            f"{where}: the error must have shape (k,) and the Jacobian (k, {nv}) "
            f"(nv = {nv} of the model), got {e.shape} and {jac.shape}"
        )
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(jac))):
        raise InvalidInput(f"{where}: the error and Jacobian must be finite, got e = {e!r}")
    gain = float(task.gain)
    if not np.isfinite(gain):
        raise InvalidInput(f"{where}: the gain must be finite, got {task.gain!r}")
    cost = np.asarray(task.cost, dtype=float)
    if cost.ndim == 0:
        cost = np.full(k, float(cost))
    if cost.shape != (k,) or not np.all(np.isfinite(cost)):
        raise InvalidInput(f"{where}: cost must be a finite scalar or shape ({k},), got {cost!r}")
    b = -gain * e
    if ff is not None:
        if ff.shape != (k,) or not np.all(np.isfinite(ff)):
            raise InvalidInput(f"{where}: the feed-forward must be finite of shape ({k},)")
        b = b + ff
    keep = cost != 0.0
    if not keep.all():
        return cost[keep, None] * jac[keep], cost[keep] * b[keep]
    return cost[:, None] * jac, cost * b


def inequality_rows(
    entry: Any, configuration: mink.Configuration, dt: float, where: str
) -> tuple[np.ndarray, np.ndarray]:
    nv = configuration.model.nv
    try:
        con = entry.compute_qp_inequalities(configuration, dt)
    except mink.exceptions.MinkError as exc:
        raise InvalidInput(f"{where}: {exc}") from exc
    if con.G is None and con.h is None:
        return np.zeros((0, nv)), np.zeros(0)
    g, h = check_rows(con.G, con.h, nv, where)
    cost = float(getattr(entry, "cost", 1.0))
    if not np.isfinite(cost) or cost < 0:
        raise InvalidInput(f"{where}: cost must be a finite scalar >= 0, got {cost!r}")
    keep = np.isfinite(h)
    if cost == 0.0:
        keep[:] = False
    if not keep.all():
        g, h = g[keep], h[keep]
    return cost * g, cost * h


def default_limits(model: Any) -> list[Any]:
    """``[mink.ConfigurationLimit(model)]``, built once per model."""
    cached = _DEFAULT_LIMITS.get(id(model))
    if cached is None or cached[0] is not model:
        if len(_DEFAULT_LIMITS) > 16:
            _DEFAULT_LIMITS.clear()
        cached = (model, [mink.ConfigurationLimit(model)])
        _DEFAULT_LIMITS[id(model)] = cached
    return cached[1]


def check_dt(dt: Any) -> float:
    """``dt`` as a float, or :class:`InvalidInput` unless finite and positive [s]."""
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise InvalidInput(f"dt must be a positive finite number [s], got {dt!r}") from None
    if not (np.isfinite(value) and value > 0.0):
        raise InvalidInput(f"dt must be a positive finite number [s], got {dt!r}")
    return value


def stack(blocks: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    if len(blocks) == 1:
        return blocks[0]
    return np.vstack([m for m, _ in blocks]), np.concatenate([v for _, v in blocks])
