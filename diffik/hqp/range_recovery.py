r"""Recovery from outside the joint range: position-limit rows clipped to what velocity allows.

``mink.ConfigurationLimit`` (gain ``g``) asks, for a joint at ``q`` with range
``[q_min, q_max]``,

.. math::  g (q_{min} - q) \le \Delta q \le g (q_{max} - q) \quad [rad].

Outside the range (``q > q_max``, say) the upper bound is negative: the step must
bring the joint back by ``g (q - q_max)`` at once. With a velocity limit
``|\Delta q| \le v_{max} dt`` that is impossible when the excess is larger than
``v_{max} dt / g``, and the box is empty: every backend would report the limits
infeasible, and a start outside the range (a model edited, a servo pushed past its
range, a joint range tightened at run time) would stop the loop.

:func:`recover_range` clips the bounds of the position-limit rows (those of
``mink.ConfigurationLimit`` and its subclasses, e.g. :class:`diffik.JointRangeTask`)
to the velocity-feasible interval of the same joint, ``[-v_max dt, v_max dt]`` from the
other box rows:

.. math::  \Delta q \le \max(g (q_{max} - q), -v_{max} dt), \qquad
           \Delta q \ge \min(g (q_{min} - q), v_{max} dt),

so the box always contains a step toward the range, the fastest the velocity limit
allows: the joint recovers at ``v_max`` and the velocity limit is never broken. Only
axis-aligned rows (one nonzero coefficient, as mink's box limits have) are clipped;
general rows are left as they are (their conflicts are reported as
:class:`~diffik.exceptions.InfeasibleLimits`).

When it acts: only when a position row contradicts the velocity interval of its dof,
that is when the joint is outside its range by more than ``v_max dt / g`` (the tolerance,
per dof: what one step at the velocity limit takes back; 3.2e-2 rad for 3 rad/s, dt 0.01,
g 0.95). Within that, the rows already allow a step back toward the range (a joint
resting on its limit, outside by round-off, gives ``h ~ -1e-16``) and nothing is changed:
the same rows, the same object. The test is the box's emptiness when every row is in the
box (a few numpy calls), else the vectorized clip itself; there are no Python loops.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mink
import numpy as np

from .box_limits import NO_BOUND
from .hard_rows import HardRows


def position_rows(hard: HardRows, limits: Sequence[Any]) -> np.ndarray:
    """Boolean mask (r,) of the rows of ``hard`` that come from position limits."""
    kinds = {type(lim).__name__ for lim in limits if isinstance(lim, mink.ConfigurationLimit)}
    mask = np.zeros(hard.G.shape[0], dtype=bool)
    for name, rows in zip(hard.names, hard.slices, strict=True):
        if name in kinds:
            mask[rows] = True
    return mask


def _axis_rows(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(single, dof, coef)`` (r,) each: rows with one nonzero, its column and value."""
    single = np.count_nonzero(g, axis=1) == 1
    dof = np.argmax(np.abs(g), axis=1)
    return single, dof, g[np.arange(g.shape[0]), dof]


def _clipped(
    hard: HardRows, limits: Sequence[Any]
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """The position-limit bounds clipped to the velocity interval (and the axis rows,
    :func:`_axis_rows`), ``None`` if unchanged."""
    g, h = hard.G, hard.h
    nv = g.shape[1]
    pos = position_rows(hard, limits)
    if not pos.any():
        return None
    axis = _axis_rows(g)
    single, dof, coef = axis
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = h / coef
    # The velocity-feasible interval [lo, hi] of each dof from the other axis-aligned rows.
    lo, hi = np.full(nv, -np.inf), np.full(nv, np.inf)
    other = single & ~pos
    up, low = other & (coef > 0), other & (coef < 0)
    np.minimum.at(hi, dof[up], bound[up])
    np.maximum.at(lo, dof[low], bound[low])
    rows = np.flatnonzero(single & pos)
    c = coef[rows]
    edge = np.where(c > 0, lo[dof[rows]], hi[dof[rows]])  # the far side of the interval
    with np.errstate(invalid="ignore"):
        wanted = c * edge
    clip = np.isfinite(edge) & (wanted > h[rows])
    if not clip.any():
        return None
    out = np.array(h, dtype=float)
    out[rows[clip]] = wanted[clip]
    return out, axis


def needs_recovery(hard: HardRows, limits: Sequence[Any]) -> bool:
    """Whether a position-limit row contradicts the velocity limit of its dof.

    That is a joint outside its range by more than ``v_max dt / gain`` (see the module
    notes). When every row is in the box the test is the box's emptiness (cheap: the hot
    path of a loop).
    """
    if not hard.G.shape[0]:
        return False
    if hard.box is not None and hard.general is not None and not hard.general.size:
        lb, ub = hard.box
        return bool(np.subtract(ub, lb).min() < 0.0)
    return _clipped(hard, limits) is not None


def recover_range(hard: HardRows, limits: Sequence[Any]) -> HardRows:
    """``hard`` with its position-limit bounds clipped to the velocity-feasible interval.

    Args:
        hard: the hard rows of a step (:func:`diffik.hqp.hard_rows.hard_rows`).
        limits: the limits they came from.

    Returns:
        ``hard`` itself when no joint is outside its range by more than what one step at
        its velocity limit takes back, else new rows (and box).
    """
    if not hard.G.shape[0]:
        return hard
    if hard.box is not None and hard.general is not None and not hard.general.size:
        lb, ub = hard.box
        if np.subtract(ub, lb).min() >= 0.0:
            return hard
    clipped = _clipped(hard, limits)
    if clipped is None:
        return hard
    h, (single, dof, coef) = clipped
    g = hard.G
    box = hard.box
    if box is not None:
        nv = g.shape[1]
        covered = single.copy()
        if hard.general is not None:
            covered[hard.general] = False  # the rows the box does not hold
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = h / coef
        lb, ub = np.full(nv, -NO_BOUND), np.full(nv, NO_BOUND)
        up, low = covered & (coef > 0), covered & (coef < 0)
        np.minimum.at(ub, dof[up], bound[up])
        np.maximum.at(lb, dof[low], bound[low])
        box = (lb, ub)
    return HardRows(g, h, hard.names, hard.slices, box, hard.general)
