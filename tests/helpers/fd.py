"""The one finite-difference Jacobian of the tests: central differences on the tangent space.

Every test that checks a Jacobian against numbers differentiates through
:func:`fd_jacobian`, on a ``mink.Configuration`` (steps through ``mujoco.mj_integratePos``,
so free and ball joints move on their manifold) or on a plain joint vector (``q ± h e_i``,
which is what ``mj_integratePos`` does for hinge and slide joints).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mink
import mujoco
import numpy as np

#: Default central-difference step (rad or m along one tangent direction); the truncation
#: error is O(h^2) ~ 1e-12 and the rounding error O(eps / h) ~ 1e-10 for O(1) functions.
FD_STEP = 1e-6


def fd_jacobian(
    f: Callable[[Any], Any], at: mink.Configuration | Any, step: float = FD_STEP
) -> np.ndarray:
    """Central differences of ``f`` along each tangent direction at ``at``.

    Args:
        f: The function, of a ``mink.Configuration`` when ``at`` is one, else of a joint
            vector of shape (n,); returns an array of shape (m,) (or anything
            ``np.asarray`` makes one of).
        at: A ``mink.Configuration`` (stepped by ``mj_integratePos`` along each of its
            ``nv`` DOFs, then restored to its ``q``) or a joint vector of shape (n,).
        step: The step ``h`` along each direction.

    Returns:
        The Jacobian, shape (m, nv) or (m, n): column ``i`` is
        ``(f(x + h e_i) - f(x - h e_i)) / (2 h)``.
    """
    if isinstance(at, mink.Configuration):
        model, q0 = at.model, at.q.copy()
        cols = []
        for i in range(model.nv):
            vals = []
            for sign in (1.0, -1.0):
                q = q0.copy()
                v = np.zeros(model.nv)
                v[i] = sign * step
                mujoco.mj_integratePos(model, q, v, 1.0)
                at.update(q)
                vals.append(np.asarray(f(at), dtype=float))
            cols.append((vals[0] - vals[1]) / (2 * step))
        at.update(q0)
        return np.stack(cols, axis=-1)
    x0 = np.asarray(at, dtype=float)
    cols = []
    for i in range(x0.size):
        dx = np.zeros(x0.size)
        dx[i] = step
        plus = np.asarray(f(x0 + dx), dtype=float)
        minus = np.asarray(f(x0 - dx), dtype=float)
        cols.append((plus - minus) / (2 * step))
    return np.stack(cols, axis=-1)
