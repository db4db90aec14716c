"""An exact lexicographic reference for hierarchies of equality rows under a box.

Independent of diffik's backends. Level ``k`` minimizes ``|A_k x - b_k|`` over the optima
of the levels above, which share their image: ``lock x = lock x*_{k-1}`` with ``lock`` an
orthonormal basis of the rows of ``A_1..A_{k-1}`` (:func:`_span`), and the box. Each level
is solved:

- approximately, by SciPy's bounded least squares (``lsq_linear``, BVLS) with the lock
  weighted by :data:`LOCK`, then exactly on the active set that answer suggests (a
  crossover, :func:`_on_active_set`: the joints at a bound fixed, the rest the
  equality-constrained least squares on the lock, a null-space solve);
- where that proves nothing, by a primal active-set method from the level above's optimum
  (:func:`_active_set`, feasible and on the lock): on unitree_g1 (43 dofs, 15 to 27 rows
  locked) the weighted BVLS stopped 0.5 % above a level's optimum, with the wrong joints
  at a bound.

A point is kept only where it *proves* itself optimal by the KKT conditions
(:func:`_proved`: inside the box, stationary, the bounds' multipliers of the right sign for
some choice of the multipliers, to :data:`KKT_TOL`). A convex QP's KKT point is its
optimum, so a level proved is exact to that tolerance; one that cannot be proved returns
None (none of the property test's seeds 0 to 2599, none of 80 fuzzed unitree_g1 steps).
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

#: Weight of the locked higher levels in the approximate (BVLS) solve.
LOCK = 1e6
#: The active-set method's rounds at most, per joint (:func:`_active_set`).
ACTIVE_ROUNDS = 4
#: Distances to a bound [rad] under which a joint is tried as held (each a guess).
HOLD_TRIES = (1e-12, 1e-10, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)
#: Relative cut of the singular values that span the locked rows and the null spaces.
RCOND = 1e-10
#: The KKT test's tolerance on the stationarity residual, relative to the gradient's
#: round-off scale ``|A|_F (|A|_F |x| + |b|)`` (about 5e4 times double precision): a
#: residual above it (a multiplier of the wrong sign, a free joint not stationary) proves
#: nothing. Relative to the gradient's own scale, not to ``|A|^2``: a level held back by
#: 1e-7 (a robot's feet) has a gradient of that order.
KKT_TOL = 1e-11


def _span(rows: np.ndarray) -> np.ndarray:
    """An orthonormal basis (r, n) of the row space of ``rows``."""
    if not rows.size:
        return np.zeros((0, rows.shape[1]))
    _, s, vt = np.linalg.svd(rows, full_matrices=False)
    return vt[: int(np.sum(s > RCOND * max(1.0, s[0])))]


def _null_space(rows: np.ndarray) -> np.ndarray:
    """An orthonormal basis (n, n - rank) of the null space of ``rows`` (r, n), ``r >= 1``,
    its rank cut at :data:`RCOND` as :func:`_span`'s."""
    _, s, vt = np.linalg.svd(rows, full_matrices=True)
    return vt[int(np.sum(s > RCOND * max(1.0, float(s[0]) if s.size else 0.0))) :].T


#: A joint within this of a bound, relative to ``max(1, |lb| + |ub|)``, is at it.
AT_BOUND = 1e-13


def _at_bounds(x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which joints of ``x`` are at their lower and at their upper bound (:data:`AT_BOUND`)."""
    width = np.maximum(1.0, np.abs(lb) + np.abs(ub))
    return x <= lb + AT_BOUND * width, x >= ub - AT_BOUND * width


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
        null = _null_space(lf)
    if float(np.linalg.norm(lf @ x0 - target)) > 1e-12 * max(1.0, float(np.linalg.norm(target))):
        return None
    if null.shape[1]:
        rhs = b - a[:, ~free] @ x[~free] - af @ x0
        x0 = x0 + null @ np.linalg.lstsq(af @ null, rhs, rcond=None)[0]
    x[free] = x0
    return x


def _multipliers(
    a: np.ndarray,
    b: np.ndarray,
    lock: np.ndarray,
    x: np.ndarray,
    at_lb: np.ndarray,
    at_ub: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """At ``x``: the gradient ``grad`` of ``|a x - b|^2 / 2``, the normals ``basis`` (the
    lock's rows, then ``+e_i`` for a joint at its upper bound and ``-e_i`` at its lower),
    the least-squares multipliers ``y`` of ``basis y = -grad`` (the bounds' last, ``>= 0``
    where needed) and the tolerance, :data:`KKT_TOL` times the gradient's round-off scale."""
    held = np.flatnonzero(at_lb | at_ub)
    signs = np.zeros((x.size, held.size))
    signs[held, np.arange(held.size)] = np.where(at_ub[held], 1.0, -1.0)
    basis = np.hstack([lock.T, signs])
    grad = a.T @ (a @ x - b)
    norm_a = float(np.linalg.norm(a))
    tol = KKT_TOL * norm_a * (norm_a * float(np.linalg.norm(x)) + float(np.linalg.norm(b)))
    y = np.linalg.lstsq(basis, -grad, rcond=None)[0] if basis.shape[1] else np.zeros(0)
    return grad, basis, y, tol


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
    and ``grad + lock^T nu + m_ub - m_lb = 0`` for some ``nu`` and ``m >= 0``, to
    :func:`_multipliers`' tolerance (a multiplier within it of 0 is 0). The least-squares
    multipliers first; where they have the wrong sign and are not unique, non-negative
    least squares looks for others (its residual must vanish; ``lock`` has orthonormal
    rows, :func:`_span`)."""
    width = np.maximum(1.0, np.abs(lb) + np.abs(ub))
    if np.any(x < lb - AT_BOUND * width) or np.any(x > ub + AT_BOUND * width):
        return False
    grad, basis, y, tol = _multipliers(a, b, lock, x, at_lb, at_ub)
    if float(np.abs(basis @ y + grad).max(initial=0.0)) > tol:
        return False  # not stationary on the free joints
    n_lock = lock.shape[0]
    if float(np.min(y[n_lock:], initial=0.0)) >= -tol:
        return True
    if np.linalg.matrix_rank(basis) == basis.shape[1]:
        return False  # unique multipliers, one of the wrong sign
    # Other multipliers: nu eliminated (the lock's rows are orthonormal, so the best nu
    # leaves the part of grad + S m off their span), m >= 0 by non-negative least squares.
    off = np.eye(x.size) - lock.T @ lock
    _, residual = scipy.optimize.nnls(off @ basis[:, n_lock:], -(off @ grad), maxiter=50 * x.size)
    return float(residual) <= tol


def _face_step(
    a: np.ndarray, b: np.ndarray, lock: np.ndarray, x: np.ndarray, free: np.ndarray
) -> np.ndarray:
    """The least-norm step ``d`` from ``x`` (which meets the lock) to a minimizer of ``|a (x
    + d) - b|`` that keeps the lock and moves only the ``free`` joints."""
    d = np.zeros(x.size)
    lf = lock[:, free]
    if lf.shape[0]:
        null = _null_space(lf)
    else:
        null = np.eye(int(np.count_nonzero(free)))
    if null.shape[1]:
        d[free] = null @ np.linalg.lstsq(a[:, free] @ null, b - a @ x, rcond=None)[0]
    return d


def _active_set(
    a: np.ndarray,
    b: np.ndarray,
    lock: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    x: np.ndarray,
    release: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A primal active-set method from the feasible ``x`` (in the box, on the lock; the
    joint ``release`` not held there even at a bound): step
    to the face's minimizer (:func:`_face_step`) as far as the box allows, a joint that
    blocks joins the held set; at a face's minimizer within the box, a held joint whose
    multiplier has the wrong sign (least squares ones) is let go. ``(x, at_lb, at_ub)``
    once :func:`_proved` holds, None if it does not within :data:`ACTIVE_ROUNDS` times
    the joints or the multipliers do not tell which joint to let go."""
    x = x.copy()
    at_lb, at_ub = _at_bounds(x, lb, ub)
    x[at_lb], x[at_ub] = lb[at_lb], ub[at_ub]
    if release is not None:
        at_lb[release] = at_ub[release] = False
    for _ in range(ACTIVE_ROUNDS * x.size):
        free = ~(at_lb | at_ub)
        d = _face_step(a, b, lock, x, free)
        # A joint blocks only where the step moves it beyond round-off: one the face fixes
        # (its normal in the span of the lock and the held joints) moves by 1e-17.
        moves = free & (np.abs(d) > 1e-12 * float(np.abs(d).max(initial=0.0)))
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(d < 0.0, (lb - x) / d, np.where(d > 0.0, (ub - x) / d, np.inf))
        room[~moves] = np.inf
        j = int(np.argmin(room))
        if room[j] < 1.0:
            x = x + max(float(room[j]), 0.0) * d
            (at_lb if d[j] < 0.0 else at_ub)[j] = True
            x[j] = lb[j] if d[j] < 0.0 else ub[j]
            continue
        x = x + d
        if _proved(a, b, lock, lb, ub, x, at_lb, at_ub):
            return x, at_lb, at_ub
        held = np.flatnonzero(at_lb | at_ub)
        if not held.size:
            return None
        _, _, y, tol = _multipliers(a, b, lock, x, at_lb, at_ub)
        mu = y[lock.shape[0] :]  # >= 0 where the bound is needed
        k = int(np.argmin(mu))
        if not mu[k] < -tol:
            return None  # no multiplier clearly of the wrong sign: nothing to let go
        at_lb[held[k]] = at_ub[held[k]] = False
    return None


def _improved(
    a: np.ndarray, b: np.ndarray, lock: np.ndarray, lb: np.ndarray, ub: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """``x`` (proved, :func:`_proved`) with each held joint whose multiplier is below 0, if
    only within the KKT test's tolerance, let go in turn (:func:`_active_set` from there),
    kept where the level's residual drops. Near a met level the objective is flat: on a
    fuzzed unitree_h1 step the feet and CoM held a hip at a bound with a multiplier of
    -7e-16 (proved, at 4.16e-9) and reached 3.14e-9 with it free, 6 mm away."""
    value = float(np.linalg.norm(a @ x - b))
    for _ in range(x.size):
        at_lb, at_ub = _at_bounds(x, lb, ub)
        held = np.flatnonzero(at_lb | at_ub)
        if not held.size:
            return x
        _, _, y, _ = _multipliers(a, b, lock, x, at_lb, at_ub)
        mu = y[lock.shape[0] :]
        k = int(np.argmin(mu))
        if not mu[k] < 0.0:
            return x
        found = _active_set(a, b, lock, lb, ub, x, release=int(held[k]))
        if found is None:
            return x
        better = float(np.linalg.norm(a @ found[0] - b))
        if not better < value - 1e-15 * max(1.0, float(np.linalg.norm(b))):
            return x
        x, value = found[0], better
    return x


def lexicographic_box(
    levels: list[tuple[np.ndarray, np.ndarray]], lb: np.ndarray, ub: np.ndarray
) -> list[float | None]:
    """Each level's residual norm ``|A_k dq* - b_k|`` at the lexicographic optimum of
    ``levels`` (``(A_k, b_k)``, equality rows) in the box ``lb <= dq <= ub``, proved by its
    KKT conditions; None from the first level that cannot be proved on (module notes)."""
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
        # Every guess that proves itself, the lowest residual kept: a joint 1e-10 inside
        # its bound, held, can leave a met level at 4e-12 within the KKT test's tolerance
        # (unitree_h1's feet and CoM, met to 6e-18 with it free).
        proved = []
        for tol in HOLD_TRIES:
            at_lb, at_ub = approx <= lb + tol, approx >= ub - tol
            x = _on_active_set(a, b, lock, locked, lb, ub, at_lb, at_ub)
            if x is not None and _proved(a, b, lock, lb, ub, x, at_lb, at_ub):
                proved.append((float(np.linalg.norm(a @ x - b)), x))
        exact = min(proved, key=lambda t: t[0])[1] if proved else None
        if exact is None and out:  # from the last level's optimum: feasible, on the lock
            found = _active_set(a, b, lock, lb, ub, x_prev)
            exact = None if found is None else found[0]
        if exact is None:
            return out + [None] * (len(levels) - len(out))
        exact = _improved(a, b, lock, lb, ub, exact)
        out.append(float(np.linalg.norm(a @ exact - b)))
        lock = _span(np.vstack([lock, a]))
        x_prev = exact
    return out
