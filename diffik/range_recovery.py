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
allows: the joint recovers at ``v_max`` and the velocity limit is never broken. Inside
the range nothing changes (the bounds already contain 0). Only axis-aligned rows (one
nonzero coefficient, as mink's box limits have) are clipped; general rows are left as
they are (their conflicts are reported as :class:`~diffik.exceptions.InfeasibleLimits`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mink
import numpy as np

from .hard_limits import HardRows


def position_rows(hard: HardRows, limits: Sequence[Any]) -> np.ndarray:
    """Boolean mask (r,) of the rows of ``hard`` that come from position limits."""
    kinds = {type(lim).__name__ for lim in limits if isinstance(lim, mink.ConfigurationLimit)}
    mask = np.zeros(hard.G.shape[0], dtype=bool)
    for name, rows in zip(hard.names, hard.slices, strict=True):
        if name in kinds:
            mask[rows] = True
    return mask


def needs_recovery(hard: HardRows, limits: Sequence[Any]) -> bool:
    """Whether a position-limit row excludes the zero step (a joint outside its range).

    With box limits the test is the box's emptiness (cheap: the hot path of a loop).
    """
    if not hard.G.shape[0]:
        return False
    if hard.box is not None:
        lb, ub = hard.box
        return bool(np.subtract(ub, lb).min() < 0.0)
    pos = position_rows(hard, limits)
    return bool(pos.any() and hard.h[pos].min() < 0.0)


def recover_range(hard: HardRows, limits: Sequence[Any]) -> HardRows:
    """``hard`` with its position-limit bounds clipped to the velocity-feasible interval.

    Args:
        hard: the hard rows of a step (:func:`diffik.hard_limits.hard_rows`).
        limits: the limits they came from.

    Returns:
        ``hard`` itself when no joint is outside its range, else new rows (and box).
    """
    if not needs_recovery(hard, limits):
        return hard
    g, h = hard.G, np.array(hard.h, dtype=float)
    nv = g.shape[1]
    single = np.count_nonzero(g, axis=1) == 1
    dof = np.argmax(np.abs(g), axis=1)
    coef = g[np.arange(g.shape[0]), dof]
    pos = position_rows(hard, limits)
    # The velocity-feasible interval [lo, hi] of each dof from the other axis-aligned rows.
    lo, hi = np.full(nv, -np.inf), np.full(nv, np.inf)
    for r in np.flatnonzero(single & ~pos):
        bound = h[r] / coef[r]
        if coef[r] > 0:
            hi[dof[r]] = min(hi[dof[r]], bound)
        else:
            lo[dof[r]] = max(lo[dof[r]], bound)
    for r in np.flatnonzero(single & pos):
        i, c = dof[r], coef[r]
        edge = lo[i] if c > 0 else hi[i]  # the far side of the velocity interval
        if np.isfinite(edge):
            h[r] = max(h[r], c * edge)
    box = hard.box
    if box is not None:
        lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
        for r in np.flatnonzero(single):
            bound = h[r] / coef[r]
            if coef[r] > 0:
                ub[dof[r]] = min(ub[dof[r]], bound)
            else:
                lb[dof[r]] = max(lb[dof[r]], bound)
        box = (lb, ub)
    return HardRows(g, h, hard.names, hard.slices, box, hard.general)
