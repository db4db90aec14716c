r"""The last level on the optima of every level above it, as one QP in ``dq``.

When every level but the last is an equality level and those levels stacked,

.. math::  S = \begin{bmatrix} A_1 \\ \vdots \\ A_{p-1} \end{bmatrix}, \qquad
           s = \begin{bmatrix} b_1 \\ \vdots \\ b_{p-1} \end{bmatrix},

have full row rank, each of them is met exactly on ``S dq = s``, so that set is their
lexicographic optimum without the hard rows; **where it meets the hard rows** it is
their optimum with them too (what :mod:`~diffik.solve.backends.elimination` rests on).
The last level (equality rows ``A_p, b_p``) is then the QP

.. math::

    \min_{dq}\ & \tfrac12 dq^T (A_p^T A_p + \alpha S^T S)\, dq
                 - (A_p^T b_p + \alpha S^T s)^T dq \\
    \text{s.t.}\ & S dq = s, \qquad lb \le dq \le ub, \qquad G dq \le h

whose objective is ``|A_p dq - b_p|^2 / 2 + alpha |S dq - s|^2 / 2`` up to a constant:
the second term is zero on ``S dq = s``, so the optimum is the last level's, for any
``alpha > 0``. It makes the Hessian positive definite exactly when ``A_p`` has full
column rank on the null space of ``S`` (the last level's optimum is unique: the
minimum norm decides nothing); ``alpha = |A_p|_F^2 / |S|_F^2`` puts both terms on one
scale. DAQP holds the rows of ``S`` as equalities (its ``sense`` 5: active, immutable),
the box as its simple bounds and the other hard rows as rows. Infeasible exactly when
the levels' optima miss the hard rows: then one level fewer is eliminated, as there.

Why: the elimination's way to the same QP factors ``S`` (a pivoted QR, its null space
``Z`` formed), writes the last level and the hard rows on ``z`` (``A_p Z``, ``Z``'s
bounded rows) and factors the last level's Gram on ``z``; here one Gram of ``S`` and one
of the QP are factored (each to prove its condition) and DAQP does the rest in C. On
Menagerie's unitree_g1 (feet and CoM, palms, posture: ``S`` 21 x 43), 170 captured steps
solved both ways, interleaved: hdaqp's whole solve 0.88 x the factored way's (median),
the answers 8e-16 apart; in the loop, ``IKSolver`` 0.92 -> 0.84 x mink's weighted step.

Both proofs are LAPACK's (:func:`~diffik.hqp.linalg.gram_conditioned`): ``S S^T`` of
condition at most :data:`STACK_COND` (``S``'s at most 1e4), the Hessian at most
:data:`~diffik.solve.backends.hdaqp_reduce.QP_COND`. Where either fails, or the shapes do
not fit (more rows in ``S`` than directions it leaves: there the factored way is cheaper,
measured on Menagerie's unitree_h1, 21 rows on 25 dofs: ``IKSolver`` 1.04 x slower with
it), :func:`stacked_qp` answers False and the factored way is taken.

**A guess that fails.** At a new hand goal the levels' optima often miss the box, and
DAQP takes 20 to 30 iterations to prove the QP infeasible (on unitree_g1 about 320 us,
where the factored attempt's guess takes 190 to see it coming). The same guess is made
here: the levels' minimum-norm optimum ``S^T (S S^T)^-1 s``, from the Cholesky factor
the proof made, far outside the box (:func:`~.elimination.far_outside`) answers None,
as a failed attempt. unitree_g1, 5 runs interleaved, ``IKSolver`` against mink: median
0.84 -> 0.80, mean 0.98 -> 0.94, p99 2.22 -> 1.73 x mink's p99 (without the stacked
QP: 0.94, 1.07, 2.12).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import scipy.linalg.lapack as lapack

from ...hqp.box_limits import NO_BOUND
from ...hqp.linalg import gram_conditioned, gram_factor
from ...hqp.problem import Hierarchy
from .cascade_qp import daqp_call
from .elimination import far_outside
from .hdaqp_reduce import QP_COND

__all__ = ["EQUALITY", "INFEASIBLE", "STACK_COND", "StackedQP", "stacked_qp", "stacked_step"]

#: Largest condition number of ``S S^T`` (the stacked levels' Gram) for :func:`stacked_qp`.
STACK_COND = 1e8
#: DAQP's ``sense`` of an equality row: active (1) and immutable (4).
EQUALITY = 5
#: DAQP's exit flag of a problem it proved infeasible: the levels' optima miss the hard
#: rows (any other failure sends the backend the factored way instead).
INFEASIBLE = -1

#: ``(H, f, A, bupper, blower, sense)``: DAQP's arguments, the box its simple bounds.
StackedQP = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def stacked_qp(hierarchy: Hierarchy) -> StackedQP | Literal[False] | None:
    """The QP of the module notes for ``hierarchy``; False where it does not apply (a
    level with inequality rows, a single level, ``S`` not of full row rank to
    :data:`STACK_COND`, the Hessian not definite to ``QP_COND``, more rows in ``S`` than
    directions it leaves); None where the levels' minimum-norm optimum is far outside the
    box (:func:`~.elimination.far_outside`: their optima are taken to miss the hard rows,
    a guess whose failure DAQP would take 20 to 30 iterations to prove)."""
    levels = hierarchy.levels
    nv = hierarchy.nv
    if len(levels) < 2 or any(lv.C.shape[0] for lv in levels):
        return False
    above, last = levels[:-1], levels[-1]
    m = sum(lv.A.shape[0] for lv in above)
    if not 0 < m or 2 * m > nv or not last.A.shape[0]:
        return False
    s_mat = above[0].A if len(above) == 1 else np.concatenate([lv.A for lv in above])
    low = gram_factor(s_mat @ s_mat.T, STACK_COND)
    if low is None:
        return False
    s_vec = above[0].b if len(above) == 1 else np.concatenate([lv.b for lv in above])
    # Their minimum-norm optimum S^T (S S^T)^-1 s, for the elimination's guess: far outside
    # the box, their optima are taken to miss it, as the factored attempt takes them.
    w, info = lapack.dpotrs(low, s_vec, lower=1)
    if info == 0 and far_outside(hierarchy, w @ s_mat):
        return None
    a_p = last.A
    alpha = float(np.vdot(a_p, a_p)) / float(np.vdot(s_mat, s_mat))
    if not (alpha > 0.0 and math.isfinite(alpha)):
        return False
    hess = a_p.T @ a_p
    hess += alpha * (s_mat.T @ s_mat)
    if not gram_conditioned(hess, QP_COND):
        return False
    f = last.b @ a_p
    f += alpha * (s_vec @ s_mat)
    np.negative(f, out=f)
    box, general = hierarchy.box, hierarchy.general
    if box is not None:
        lb, ub = box
        rows = hierarchy.G[general] if general is not None and general.size else None
        h = hierarchy.h[general] if rows is not None else None
    else:
        lb = np.full(nv, -NO_BOUND)
        ub = np.full(nv, NO_BOUND)
        rows, h = (hierarchy.G, hierarchy.h) if hierarchy.G.shape[0] else (None, None)
    if rows is None or h is None:
        a = s_mat
        upper = np.concatenate([ub, s_vec])
        lower = np.concatenate([lb, s_vec])
    else:
        a = np.concatenate([rows, s_mat])
        upper = np.concatenate([ub, h, s_vec])
        lower = np.concatenate([lb, np.full(h.size, -NO_BOUND), s_vec])
    np.minimum(upper, NO_BOUND, out=upper)
    np.maximum(lower, -NO_BOUND, out=lower)
    sense = np.zeros(upper.size, dtype=np.int32)
    sense[upper.size - m :] = EQUALITY
    return hess, f, a, upper, lower, sense


def stacked_step(
    hierarchy: Hierarchy, settings: dict[str, Any]
) -> np.ndarray | Literal[False] | None:
    """DAQP's optimum of :func:`stacked_qp`, one cold ``daqp.solve`` with ``settings``;
    None where DAQP proves it infeasible (:data:`INFEASIBLE`) or :func:`stacked_qp` is
    None; False where it does not apply or DAQP fails otherwise (then the backend's
    factored way). Cold, never through a kept ``daqp.Model``: the Hessian changes every
    step, so a warm model factors it again anyway (the same time on unitree_g1's loop),
    and its updated factors met the levels above less closely (1.3e-15 there, cold
    3.8e-17)."""
    qp = stacked_qp(hierarchy)
    if qp is None or qp is False:
        return qp
    try:
        x, flag = daqp_call(*qp, settings)
    except (TypeError, ValueError, RuntimeError):
        return False
    if x is None:
        return None if flag == INFEASIBLE else False
    return x
