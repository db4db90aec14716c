"""An exact lexicographic reference for hierarchies of equality rows under a box.

Independent of diffik's backends: each level is first solved approximately by SciPy's
bounded least squares (``lsq_linear``, BVLS) with the levels above locked by a large
weight (good to about 1e-7 there), then exactly on the active set that answer suggests
(a crossover): the joints at a bound fixed, the rest the equality-constrained least
squares on the locked set (a null-space solve), and the result kept only where it
*proves* itself optimal by the KKT conditions (inside the box to round-off, the bounds'
multipliers of the right sign). A convex QP's KKT point is its optimum, so a verified
level is exact to round-off; a level that cannot be verified (the locked rows rank
deficient on the free joints, multipliers not unique) returns None and the caller falls
back to the weighted answer's tolerance.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

#: Weight of the locked higher levels in the approximate (BVLS) solve.
LOCK = 1e6
#: Distances to a bound [rad] under which a joint is tried as held, in turn.
HOLD_TRIES = (1e-6, 1e-5, 1e-7, 1e-8, 1e-4)
#: Relative cut of the singular values that span the locked rows and the null spaces.
RCOND = 1e-10
#: KKT tolerances, relative to the gradient's scale: a multiplier of the wrong sign or a
#: stationarity residual above this proves nothing.
KKT_TOL = 1e-9


def _span(rows: np.ndarray) -> np.ndarray:
    """An orthonormal basis (r, n) of the row space of ``rows``."""
    if not rows.size:
        return np.zeros((0, rows.shape[1]))
    _, s, vt = np.linalg.svd(rows, full_matrices=False)
    return vt[: int(np.sum(s > RCOND * max(1.0, s[0])))]


def _on_active_set(
    a: np.ndarray,
    b: np.ndarray,
    lock: np.ndarray,
    locked: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    at_lb: np.ndarray,
    at_ub: np.ndarray,
) -> np.ndarray | None:
    """``argmin |a x - b|`` over ``lock x = locked`` with the held joints at their bounds,
    the least-norm one; None where the free joints cannot meet the lock."""
    x = np.zeros(a.shape[1])
    x[at_lb], x[at_ub] = lb[at_lb], ub[at_ub]
    free = ~(at_lb | at_ub)
    lf, af = lock[:, free], a[:, free]
    target = locked - lock[:, ~free] @ x[~free]
    n_free = int(np.count_nonzero(free))
    x0, null = np.zeros(n_free), np.eye(n_free)
    if lf.shape[0] and n_free:
        x0 = np.linalg.lstsq(lf, target, rcond=None)[0]
        _, s, vt = np.linalg.svd(lf, full_matrices=True)
        null = vt[int(np.sum(s > RCOND * max(1.0, float(s[0])))) :].T
    if float(np.linalg.norm(lf @ x0 - target)) > 1e-12 * max(1.0, float(np.linalg.norm(target))):
        return None
    if null.shape[1]:
        rhs = b - a[:, ~free] @ x[~free] - af @ x0
        x0 = x0 + null @ np.linalg.lstsq(af @ null, rhs, rcond=None)[0]
    x[free] = x0
    return x


def _proved(
    a: np.ndarray,
    b: np.ndarray,
    lock: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    x: np.ndarray,
    at_lb: np.ndarray,
    at_ub: np.ndarray,
) -> bool:
    """Whether ``x`` meets the KKT conditions of ``min |a x - b|^2 / 2`` over ``lock x =
    lock x`` and the box, the held joints' bounds the only active ones: inside the box,
    and ``grad + lock^T nu + m_ub - m_lb = 0`` for some ``nu`` and ``m >= 0`` (a bounded
    least squares in ``(nu, m)`` whose residual must vanish; it needs no unique ``nu``)."""
    width = np.maximum(1.0, np.abs(lb) + np.abs(ub))
    if np.any(x < lb - 1e-13 * width) or np.any(x > ub + 1e-13 * width):
        return False
    grad = a.T @ (a @ x - b)
    scale = max(1.0, float(np.linalg.norm(a, 2)) ** 2 * max(1.0, float(np.abs(x).max())))
    nv, held = x.size, np.flatnonzero(at_lb | at_ub)
    signs = np.zeros((nv, held.size))
    signs[held, np.arange(held.size)] = np.where(at_ub[held], 1.0, -1.0)
    basis = np.hstack([lock.T, signs])
    if not basis.shape[1]:
        return float(np.abs(grad).max()) <= KKT_TOL * scale
    lower = np.concatenate([np.full(lock.shape[0], -np.inf), np.zeros(held.size)])
    fit = scipy.optimize.lsq_linear(
        basis, -grad, bounds=(lower, np.full(basis.shape[1], np.inf)), method="bvls", tol=1e-15
    )
    return float(np.abs(basis @ fit.x + grad).max()) <= KKT_TOL * scale


def lexicographic_box(
    levels: list[tuple[np.ndarray, np.ndarray]], lb: np.ndarray, ub: np.ndarray
) -> list[float | None]:
    """Each level's residual norm ``|A_k dq* - b_k|`` at the lexicographic optimum of
    ``levels`` (``(A_k, b_k)``, equality rows) in the box ``lb <= dq <= ub``, proved by its
    KKT conditions; None from the first level that cannot be proved on."""
    nv = lb.size
    lock = np.zeros((0, nv))
    x_prev = np.zeros(nv)
    out: list[float | None] = []
    for a, b in levels:
        locked = lock @ x_prev
        if lock.shape[0]:
            m = np.vstack([LOCK * lock, a])
            rhs = np.concatenate([LOCK * locked, b])
        else:
            m, rhs = a, b
        approx = scipy.optimize.lsq_linear(m, rhs, bounds=(lb, ub), method="bvls", tol=1e-15).x
        exact = None
        for tol in HOLD_TRIES:
            at_lb, at_ub = approx <= lb + tol, approx >= ub - tol
            x = _on_active_set(a, b, lock, locked, lb, ub, at_lb, at_ub)
            if x is not None and _proved(a, b, lock, lb, ub, x, at_lb, at_ub):
                exact = x
                break
        if exact is None:
            return out + [None] * (len(levels) - len(out))
        out.append(float(np.linalg.norm(a @ exact - b)))
        lock = _span(np.vstack([lock, a]))
        x_prev = exact
    return out
