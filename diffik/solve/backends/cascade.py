r"""The cascade backend: one QP per level through any ``qpsolvers`` solver.

Null-space form. After levels ``1..k-1`` the step is ``dq*_{k-1}`` and the
freedom they leave is ``dq = dq*_{k-1} + Z z``, ``Z`` (nv, r) an orthonormal
basis of the null space of the stacked equality rows ``A_1..A_{k-1}`` (this is
what locking ``A_j dq = A_j dq*_j`` means). With ``A_k Z = U S V^T`` (singular
values below ``RCOND`` of the level's scale dropped, as the closed form drops
them), level ``k`` solves, over ``z`` (r,) and the slacks ``s`` (p_k,) of its
inequality rows,

.. math::

    \min_{z, s}\ & \tfrac12 |A_k Z z - r_k|^2 + \tfrac{l^2}{2} |z|^2
                  + \tfrac{\mu}{2} |N^T z|^2 + \tfrac12 |s|^2,
                  \qquad r_k = b_k - A_k dq^*_{k-1} \\
    \text{s.t.}\ & C_k Z z - s \le d_k - C_k dq^*_{k-1} \\
                 & C_j Z z \le d_j + s^*_j - C_j dq^*_{k-1}   \quad (j < k) \\
                 & G Z z \le h - G dq^*_{k-1}

with ``l = damping`` and ``N`` the null space of ``A_k Z``. With no inequality
active this is exactly the damped closed form ``z = (A_k Z)^# r_k`` (``Z`` is
orthonormal, so ``(A_k P)^# = Z (A_k Z)^#``): ``mu = regularization * sigma_1^2``
acts only on the directions level ``k`` leaves free, to keep the Hessian positive
definite for every solver, and there it only breaks ties. The locked slacks are
``s*_k = max(C_k dq*_k - d_k, 0)`` at the accepted step, so ``z = 0`` is feasible
for every lower level: an infeasible level never makes a lower QP infeasible.
After the last level the remaining freedom goes to the minimum-norm ``dq`` (a QP
over ``z`` when inequality rows exist, ``z = -Z^T dq`` when not). Box limits
enter merged (one row per dof and side), never as parallel duplicates. A pinned
direction (``lb == ub``, or two opposite hard rows of zero width, to
:data:`~diffik.solve.backends.cascade_rows.PIN_TOL`) never reaches a solver as a pair
of opposite rows, a degenerate vertex on which quadprog's dual active set fails: it is
fixed before level 1 (``dq*_0`` its value, ``Z`` the free directions;
:func:`~diffik.solve.backends.cascade_rows.pinned_start`), as a locked level would be.

Why the null-space form and not the equality form (``A_j dq = A_j dq*_j`` as QP
equalities over all of ``dq``, ``eps |dq|^2`` for definiteness), measured by
benchmarks/cascade_forms.py on the 344 problems of benchmarks/solver_accuracy.py
(worst relative error against the closed form, failures, time per problem) and
on its 50 box problems (failures):

========  ================================  ================================
solver    null-space form                   equality form
========  ================================  ================================
daqp      5.7e-13, 0, 123 us; box 0         7.8e-6, 1, 177 us; box 0
quadprog  4.8e-13, 0, 105 us; box 0         5.4e-6, 109, 138 us; box 13
osqp      4.3e-9, 0, 1.5 ms; box 0          1.3e-1, 42, 3.6 ms; box 0
clarabel  8.0e-9, 0, 1.3 ms; box 0          1.9, 75, 1.0 ms; box 0
========  ================================  ================================

The equality form's locked rows are numerically redundant whenever a level is
rank-deficient or repeats a higher direction (quadprog: "constraints are
inconsistent"), its ``eps |dq|^2`` biases every level, and its QPs do not shrink;
the null-space form is exact by construction, smaller, and faster with the
active-set solvers. Its price is one SVD per level, 2 us at these sizes.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ...exceptions import InvalidInput, SolverFailure
from ...hqp.conflicts import check_feasible
from ...hqp.linalg import RCOND, svd
from ..registry import POSITIVE_DEFINITE, register
from .cascade_qp import solve_qp
from .cascade_rows import lock_slacks, locked_rows, merged_hard_rows, pinned_start

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

#: Tikhonov weight ``mu`` [1] on ``|z|^2`` that keeps each level's Hessian positive definite.
REGULARIZATION = 1e-9

#: Smallest eigenvalue of a level's Hessian, relative to ``sigma_1^2``, for the solvers
#: that factor it (:data:`diffik.solve.registry.POSITIVE_DEFINITE`). A singular value kept by
#: the cut (``RCOND = 1e-10`` of the scale) but tiny gives an eigenvalue ``s^2`` under
#: double precision's ``1e-16 |P|``: the assembled ``V diag V^T`` is then numerically
#: indefinite and quadprog refuses it ("matrix P is not positive definite"; measured:
#: eigenvalue -5e-17 for s = 3.7e-10 s_1 on planar3 pointed at a far target; a
#: straight-kneed humanoid's feet do the same), and DAQP's cascade fails on such a level
#: below a floor of 1e-11 (tests/solve/test_far_targets.py). Such a direction (``s`` below
#: ``sqrt(PD_FLOOR) = 1e-5 sigma_1``) is damped to the floor instead: its step is
#: ``s y / (s^2 + floor)`` rather than ``y / s``, which only differs where the exact step
#: would be 1e5 times the level's residual over ``sigma_1``.
PD_FLOOR = 1e-10

#: Tie-break weight on ``z`` at a level of inequality rows only (relative to the rows'
#: mean squared norm; it biases the level's violation by about ``mu |z|``).
INEQUALITY_REG = 1e-9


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
            :func:`diffik.solve.backends.cascade_rows.locked_rows`); 0 by default, quadprog's table
            entry sets 1e-10.
        settings: passed to the solver untouched.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        SolverFailure: the solver failed on a level (carries the level and problem).
        InfeasibleLimits: the hard rows alone are infeasible.
    """
    for name, value in (("damping", damping), ("regularization", regularization), ("relax", relax)):
        if not (math.isfinite(value) and value >= 0.0):
            raise InvalidInput(f"{name} must be finite and >= 0, got {value!r}")
    nv = hierarchy.nv
    lam2 = damping * damping
    definite = solver in POSITIVE_DEFINITE
    dq = np.zeros(nv)
    moved = False  # whether dq is nonzero yet (level 1 then needs no residual update)
    z_basis: np.ndarray | None = None  # None: the identity (nothing locked yet)
    g_lock, h_lock = merged_hard_rows(hierarchy)
    lock_norms = 1e-20 * np.add.reduce(g_lock * g_lock, 1)  # a row moves above this
    start = pinned_start(hierarchy, g_lock, h_lock)  # pinned dofs: fixed, not rows
    if start is not None:
        dq, z_basis = start
        moved = True
    for k, lv in enumerate(hierarchy.levels):
        m, p = lv.A.shape[0], lv.C.shape[0]
        r = nv if z_basis is None else z_basis.shape[1]
        if (m == 0 and p == 0) or r == 0:
            if p:
                g_lock, h_lock, lock_norms = lock_slacks(lv, dq, g_lock, h_lock, lock_norms)
            continue
        # Level k's Hessian in z from one SVD of A_k Z = U S V^T (truncated at the rank):
        # V diag(s^2 + l^2 on the row space, mu + l^2 on the null space) V^T, i.e. the
        # damped closed form's, with the regularization mu only on the free directions.
        if m and r == 1:
            hess, grad, null = _one_direction(
                lv, z_basis, dq if moved else None, lam2, regularization
            )
        elif m:
            x = lv.A if z_basis is None else lv.A @ z_basis
            u, sv, vt = svd(x)
            s_list = sv.tolist()
            top = s_list[0]
            # |A_k|_F: with nothing locked yet it is sqrt(sum s^2) of this very SVD.
            frob = (
                math.sqrt(sum([v * v for v in s_list]))
                if z_basis is None
                else math.sqrt(float(np.vdot(lv.A, lv.A)))
            )
            cut = RCOND * max(top, frob)
            rank = len(s_list)
            while rank and s_list[rank - 1] <= cut:  # sorted, largest first
                rank -= 1
            mu = regularization * max(1.0, top * top)
            s_r = sv[:rank]
            kept = [v * v for v in s_list[:rank]]
            if definite and rank and kept[-1] < PD_FLOOR * top * top:
                floor = PD_FLOOR * top * top  # see PD_FLOOR
                kept = [max(v, floor) for v in kept]
            diag = np.array([v + lam2 for v in kept] + [mu + lam2] * (r - rank))
            hess = (vt.T * diag) @ vt
            resid = lv.b - lv.A @ dq if moved else lv.b
            y = resid @ (u if rank == u.shape[1] else u[:, :rank])
            y *= s_r
            grad = y @ vt[:rank]
            np.negative(grad, out=grad)
            null = vt[rank:].T
        else:
            # Only inequality rows: nothing scales z but their norm. An absolute 1e-9
            # made DAQP's dual method fail on contradicting half-planes (|C|^2 ~ 100);
            # relative to |C|^2 it does not. The weight biases the level's violation by
            # about mu |z*| (a soft row met within ~1e-8 of its bound at most here).
            c_scale = float(np.vdot(lv.C, lv.C)) / p
            mu = max(regularization, INEQUALITY_REG) * max(1.0, c_scale)
            hess = np.eye(r) * (mu + lam2)
            grad = np.zeros(r)
            null = None
        g, h = locked_rows(g_lock, h_lock, lock_norms, z_basis, dq if moved else None, relax)
        if p:
            c = lv.C if z_basis is None else lv.C @ z_basis
            big = np.zeros((r + p, r + p))
            big[:r, :r] = hess
            big[r:, r:] = np.eye(p)
            hess, grad = big, np.concatenate([grad, np.zeros(p)])
            g = np.block([[g, np.zeros((g.shape[0], p))], [c, -np.eye(p)]])
            h = np.concatenate([h, lv.d - lv.C @ dq])
        try:
            x = solve_qp(solver, k, hess, grad, g, h, settings)
        except SolverFailure:
            if k == 0 and hierarchy.G.shape[0]:
                check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
            raise
        dq = dq + (x[:r] if z_basis is None else z_basis @ x[:r])
        moved = True
        if p:
            g_lock, h_lock, lock_norms = lock_slacks(lv, dq, g_lock, h_lock, lock_norms)
        if null is not None:
            z_basis = null if z_basis is None else z_basis @ null
    if z_basis is None:
        z_basis = np.eye(nv)
    r = z_basis.shape[1]
    if r:
        g, h = locked_rows(g_lock, h_lock, lock_norms, z_basis, dq if moved else None, relax)
        if g.shape[0]:
            hess = np.eye(r) * (1.0 + regularization)
            x = solve_qp(solver, len(hierarchy.levels) - 1, hess, z_basis.T @ dq, g, h, settings)
            dq = dq + z_basis @ x
        else:
            dq = dq - z_basis @ (z_basis.T @ dq)
    return dq


def _one_direction(
    lv: Level, z_basis: np.ndarray | None, dq: np.ndarray | None, lam2: float, reg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Level ``lv``'s ``(hess, grad, null)`` when one direction ``z`` (nv, 1) is left.

    ``X = A_k z`` is a column: its one singular value is ``|X|`` and the SVD form above
    reduces to ``hess = |X|^2 + l^2``, ``grad = -X^T r_k`` (rank 1, no freedom left), or
    ``hess = mu + l^2``, ``grad = 0`` when ``|X|`` is below the cut (rank 0; ``null``
    None: ``z`` stays free).
    """
    a = lv.A
    col = a[:, 0] if z_basis is None else (a @ z_basis)[:, 0]
    g = float(col @ col)
    top = math.sqrt(g)
    if top > RCOND * max(top, math.sqrt(float(np.vdot(a, a)))):
        resid = lv.b if dq is None else lv.b - a @ dq
        return np.array([[g + lam2]]), np.array([-float(col @ resid)]), np.zeros((1, 0))
    mu = reg * max(1.0, g)
    return np.array([[mu + lam2]]), np.zeros(1), None  # z stays free


register("cascade", solve_cascade)
