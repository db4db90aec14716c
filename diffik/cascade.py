r"""The cascade backend: one QP per level through any ``qpsolvers`` solver.

Null-space form. After levels ``1..k-1`` the step is ``dq*_{k-1}`` and the
freedom they leave is ``dq = dq*_{k-1} + Z z``, ``Z`` (nv, r) an orthonormal
basis of the null space of the stacked equality rows ``A_1..A_{k-1}`` (this is
what locking ``A_j dq = A_j dq*_j`` means). Level ``k`` solves, over ``z`` (r,)
and the slacks ``s`` (p_k,) of its inequality rows,

.. math::

    \min_{z, s}\ & \tfrac12 |A_k Z z - r_k|^2 + \tfrac12 |s|^2
                  + \tfrac{\mu}{2} |z|^2, \qquad r_k = b_k - A_k dq^*_{k-1} \\
    \text{s.t.}\ & C_k Z z - s \le d_k - C_k dq^*_{k-1} \\
                 & C_j Z z \le d_j + s^*_j - C_j dq^*_{k-1}   \quad (j < k) \\
                 & G Z z \le h - G dq^*_{k-1}

with ``mu = damping^2 + regularization``. With no inequality active and
``regularization = 0`` this is exactly the damped closed form
``z = (A_k Z)^# r_k`` (because ``Z`` is orthonormal, ``(A_k P) ^# = Z (A_k Z)^#``).
``regularization`` (default :data:`REGULARIZATION`) keeps the Hessian positive
definite for every solver (quadprog, cvxopt need it). The locked slacks are
``s*_k = max(C_k dq*_k - d_k, 0)`` evaluated at the accepted step, so ``z = 0``
is feasible for every lower level: an infeasible level never makes a lower QP
infeasible. After the last level the remaining freedom goes to the minimum
norm ``dq`` (a QP over ``z`` when inequality rows exist, ``z = -Z^T dq`` when not).

Why the null-space form and not the equality form (``A_j dq = A_j dq*_j`` as QP
equalities over all of ``dq``): the QPs shrink level by level (the seed's
level 2 has 1 unknown instead of 3), the locks are exact by construction
instead of solver-tolerance equalities, numerically redundant locked rows
(two levels asking the same direction, a rank-deficient Jacobian) cannot make
a solver fail, and interior-point solvers (clarabel, ecos, cvxopt) lose
accuracy on equality-constrained problems with linearly dependent rows. The
price is one SVD per level with rows, a few microseconds at these sizes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import qpsolvers
import scipy.sparse as sp

from .exceptions import InvalidInput, SolverFailure
from .hard_limits import check_feasible
from .projector import RCOND

if TYPE_CHECKING:
    from .hierarchy import Hierarchy

#: Tikhonov weight ``mu`` [1] on ``|z|^2`` that keeps each level's Hessian positive definite.
REGULARIZATION = 1e-9

#: Solvers that take dense matrices (the others get ``scipy.sparse.csc_matrix``).
DENSE = frozenset(qpsolvers.dense_solvers)

#: qpsolvers hands unconstrained problems of these solvers to SciPy's LSQR instead
#: (inaccurate on our nearly singular Hessians); they get the far box ``|x|_inf <= FAR``.
NO_UNCONSTRAINED = frozenset({"clarabel", "scs"})
#: Solvers whose "solved inaccurate" answers are accepted when primal feasible to
#: INACCURATE_FEAS (relative).
INACCURATE_OK = frozenset({"osqp", "scs"})
INACCURATE_FEAS = 1e-7
#: Excess of ``G dq* - h`` (relative) still counted as meeting a locked row.
SLACK_TOL = 1e-6
#: The far box [rad]: far beyond any step of a time step, never active.
FAR = 1e6


def _solve_qp(
    solver: str,
    level: int | None,
    p: np.ndarray,
    q: np.ndarray,
    g: np.ndarray | None,
    h: np.ndarray | None,
    settings: dict[str, Any],
) -> np.ndarray:
    """One QP ``min 1/2 x^T p x + q^T x s.t. g x <= h``, or :class:`SolverFailure`."""
    if g is not None and not g.shape[0]:
        g = h = None
    lb = ub = None
    if g is None and solver in NO_UNCONSTRAINED:
        lb, ub = np.full(q.shape, -FAR), np.full(q.shape, FAR)
    if solver not in DENSE:
        p_m: Any = sp.csc_matrix(p)
        g_m: Any = None if g is None else sp.csc_matrix(g)
    else:
        p_m, g_m = p, g
    problem = qpsolvers.Problem(p_m, q, g_m, h, lb=lb, ub=ub)
    try:
        solution = qpsolvers.solve_problem(problem, solver=solver, **settings)
    except Exception as exc:  # qpsolvers and the solvers raise many kinds
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise SolverFailure(solver, level, f"{type(exc).__name__}: {first}", problem) from exc
    x = solution.x
    if x is None or not np.all(np.isfinite(x)):
        raise SolverFailure(solver, level, f"no solution found ({_status(solution)})", problem)
    if not solution.found and not _acceptable(solver, solution, g, h, x):
        raise SolverFailure(solver, level, f"no solution found ({_status(solution)})", problem)
    return np.asarray(x, dtype=float)


def _status(solution: qpsolvers.Solution) -> str:
    """The solver's own status word, when qpsolvers kept it."""
    extras = solution.extras if isinstance(solution.extras, dict) else {}
    info = extras.get("info", extras if "status" in extras else None)
    if info is None:
        return "no status"
    if isinstance(info, dict):
        return str(info.get("status", info.get("status_val", "no status")))
    return str(getattr(info, "status", info))


def _acceptable(
    solver: str, solution: qpsolvers.Solution, g: np.ndarray | None, h: np.ndarray | None, x: Any
) -> bool:
    """Accept the ADMM solvers' "solved inaccurate" answers that are primal feasible.

    OSQP and SCS stop at "solved inaccurate" on degenerate active sets (measured: 6 of
    64 limit problems for SCS at eps 1e-10); their tolerances in the table cover it.
    """
    if solver not in INACCURATE_OK or "inaccurate" not in _status(solution):
        return False
    if g is None or h is None:
        return True
    return bool(np.all(g @ x <= h + INACCURATE_FEAS * np.maximum(1.0, np.abs(h))))


def _split(a: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Rank-revealing split of ``a = A_k Z`` (m, r).

    Singular values below ``RCOND * max(sigma_1, scale)`` (``scale`` the norm of
    ``A_k`` itself) are round-off of rows that lie in the higher levels' span:
    they are dropped, as the closed form's truncated pseudo-inverse drops them.

    Returns:
        ``(a_eff, null, sigma_1)``: the truncated ``a`` (m, r), an orthonormal basis
        (r, r - rank) of its null space, and its largest singular value.
    """
    u, s, vt = np.linalg.svd(a, full_matrices=True)
    rank = int(np.count_nonzero(s > RCOND * max(s[0], scale))) if s.size else 0
    a_eff = (u[:, :rank] * s[:rank]) @ vt[:rank]
    return a_eff, vt[rank:].T, float(s[0]) if s.size else 0.0


def solve_cascade(
    hierarchy: Hierarchy,
    solver: str,
    damping: float = 0.0,
    regularization: float = REGULARIZATION,
    relax: float = 0.0,
    **settings: Any,
) -> np.ndarray:
    """Solve ``hierarchy`` level by level with the qpsolvers solver ``solver``.

    Args:
        hierarchy: the problem.
        solver: a qpsolvers solver name.
        damping: damping ``l >= 0`` of each level (as the closed form's).
        regularization: weight ``mu`` (relative to ``sigma_1^2``) on the directions a
            level leaves free, for a positive-definite Hessian.
        relax: floor [rad] of the locked rows' slack ``h - G dq*`` (see
            :func:`_locked_rows`); 0 by default, quadprog's table entry sets 1e-10.
        settings: passed to the solver untouched.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        SolverFailure: the solver failed on a level (carries the level and problem).
        InfeasibleLimits: the hard rows alone are infeasible.
    """
    for name, value in (("damping", damping), ("regularization", regularization), ("relax", relax)):
        if not (np.isfinite(value) and value >= 0.0):
            raise InvalidInput(f"{name} must be finite and >= 0, got {value!r}")
    nv = hierarchy.nv
    dq = np.zeros(nv)
    z_basis = np.eye(nv)
    g_lock, h_lock = _hard_rows(hierarchy)
    for k, lv in enumerate(hierarchy.levels):
        m, p = lv.A.shape[0], lv.C.shape[0]
        r = z_basis.shape[1]
        if (m == 0 and p == 0) or r == 0:
            if p:
                s_star = np.maximum(lv.C @ dq - lv.d, 0.0)
                g_lock = np.vstack([g_lock, lv.C])
                h_lock = np.concatenate([h_lock, lv.d + s_star])
            continue
        if m:
            a, null, s1 = _split(lv.A @ z_basis, float(np.linalg.norm(lv.A)))
        else:
            a, null, s1 = np.zeros((0, r)), np.eye(r), 0.0
        # Damping on all of z (the damped closed form); the positive-definite
        # regularization only on the directions level k leaves free, so it
        # never biases the level's own optimum (only breaks ties among optima).
        hess = a.T @ a + (regularization * max(1.0, s1 * s1)) * (null @ null.T)
        hess.flat[:: r + 1] += damping * damping
        grad = -(a.T @ (lv.b - lv.A @ dq))
        g, h = _locked_rows(g_lock, h_lock, z_basis, dq, relax)
        if p:
            c = lv.C @ z_basis
            big = np.zeros((r + p, r + p))
            big[:r, :r] = hess
            big[r:, r:] = np.eye(p)
            hess, grad = big, np.concatenate([grad, np.zeros(p)])
            g = np.block([[g, np.zeros((g.shape[0], p))], [c, -np.eye(p)]])
            h = np.concatenate([h, lv.d - lv.C @ dq])
        try:
            x = _solve_qp(solver, k, hess, grad, g, h, settings)
        except SolverFailure:
            if k == 0 and hierarchy.G.shape[0]:
                check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
            raise
        dq = dq + z_basis @ x[:r]
        if p:
            s_star = np.maximum(lv.C @ dq - lv.d, 0.0)
            g_lock = np.vstack([g_lock, lv.C])
            h_lock = np.concatenate([h_lock, lv.d + s_star])
        if m:
            z_basis = z_basis @ null
    r = z_basis.shape[1]
    if r:
        g, h = _locked_rows(g_lock, h_lock, z_basis, dq, relax)
        if g.shape[0]:
            hess = np.eye(r) * (1.0 + regularization)
            x = _solve_qp(solver, len(hierarchy.levels) - 1, hess, z_basis.T @ dq, g, h, settings)
            dq = dq + z_basis @ x
        else:
            dq = dq - z_basis @ (z_basis.T @ dq)
    return dq


def _hard_rows(hierarchy: Hierarchy) -> tuple[np.ndarray, np.ndarray]:
    """The hard rows with the box limits merged: one upper and one lower row per dof.

    ConfigurationLimit and VelocityLimit give two parallel rows per dof and direction;
    active together they are linearly dependent, which active-set solvers (quadprog)
    fail on. ``hierarchy.box`` is their intersection.
    """
    if hierarchy.box is None:
        return hierarchy.G, hierarchy.h
    lb, ub = hierarchy.box
    eye = np.eye(hierarchy.nv)
    up, low = np.isfinite(ub), np.isfinite(lb)
    general = hierarchy.general
    g_gen = hierarchy.G if general is None else hierarchy.G[general]
    h_gen = hierarchy.h if general is None else hierarchy.h[general]
    return (
        np.vstack([g_gen, eye[up], -eye[low]]),
        np.concatenate([h_gen, ub[up], -lb[low]]),
    )


def _locked_rows(
    g_lock: np.ndarray, h_lock: np.ndarray, z_basis: np.ndarray, dq: np.ndarray, relax: float
) -> tuple[np.ndarray, np.ndarray]:
    """The inequality rows ``G dq <= h`` seen by ``z`` in ``dq* + Z z``: ``G Z z <= h - G dq*``.

    Rows that ``Z`` cannot move (``G_i Z = 0``, their direction is locked by the higher
    levels) are dropped: they hold or not whatever ``z``. The right-hand side is kept
    ``>= 0`` so ``z = 0`` stays feasible when ``dq*`` exceeds a row by the solver's own
    tolerance; the row then forbids any further excess. ``relax > 0`` floors it at
    ``relax`` instead: a vertex where more rows are active than ``z`` has dimensions
    (all joints at their velocity limit) is degenerate, and quadprog's dual active set
    reports it inconsistent (measured: 9 of 80 arm steps; 0 with ``relax = 1e-10``).
    """
    if not g_lock.shape[0]:
        return g_lock[:, : z_basis.shape[1]], h_lock
    g = g_lock @ z_basis
    h = h_lock - g_lock @ dq
    small = h > -SLACK_TOL * np.maximum(1.0, np.abs(h_lock))  # met, up to a solver's tolerance
    h = np.where(small, np.maximum(h, relax), h)
    scale = np.einsum("ij,ij->i", g_lock, g_lock)
    moving = np.einsum("ij,ij->i", g, g) > 1e-20 * scale
    if not moving.all():
        g, h = g[moving], h[moving]
    return g, h
