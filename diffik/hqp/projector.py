r"""The closed-form task-priority solution, on plain arrays.

Levels ``(A_k, b_k)``, ``k = 1..p``, highest priority first, each asking for
``A_k dq = b_k`` in the least-squares sense, each lower one only inside the
freedom the higher ones leave (Nakamura 1987; Siciliano and Slotine 1991):

.. math::

    dq_1 &= A_1^+ b_1,                            & P_1 &= I - A_1^+ A_1 \\
    dq_k &= dq_{k-1} + (A_k P_{k-1})^+ (b_k - A_k dq_{k-1}),
                                                  & P_k &= P_{k-1} - (A_k P_{k-1})^+ (A_k P_{k-1})

``dq_p`` is the lexicographic least-squares optimum of the levels and, among
those, the one of minimum norm; ``P_p`` projects onto the freedom left.

With ``damping = l > 0`` every pseudo-inverse in the ``dq`` recursion becomes the
damped one ``X^# = X^T (X X^T + l^2 I)^{-1}`` (Chiaverini 1997): its gain
``sigma / (sigma^2 + l^2) <= 1 / (2 l)`` stays bounded at and near singularities.
The projectors stay exact (built from the undamped rank), so a lower level still
cannot disturb a higher one to first order.

Rank decisions: a singular value of ``A_k P_{k-1}`` counts when it exceeds
``RCOND`` times the larger of its top singular value and the norm of ``A_k``
itself, so a level that lies in the span of higher ones (``A_k P_{k-1}`` of
round-off size) leaves no spurious freedom and gets no huge step.

Nothing here depends on MuJoCo.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg

from ..exceptions import InvalidInput
from ..validate import check_matrix, check_scalar
from .linalg import RCOND

__all__ = ["RCOND", "gradient_projection", "nullspace_projector", "pinv", "task_priority"]


def _check_damping(damping: float) -> None:
    check_scalar(damping, "damping", "finite and >= 0", nonneg=True)


def pinv(
    x: np.ndarray, damping: float = 0.0, rcond: float = RCOND, scale: float | None = None
) -> np.ndarray:
    """Pseudo-inverse (n, m) of ``x`` (m, n), damped when ``damping > 0``.

    Args:
        x: the matrix.
        damping: ``l >= 0``. 0: the Moore-Penrose pseudo-inverse, singular values
            at or below ``rcond * max(sigma_1, scale)`` treated as zero. ``l > 0``:
            ``x^T (x x^T + l^2 I)^-1``, through the SVD as ``sigma / (sigma^2 + l^2)``.
        rcond: relative cut-off of the undamped inverse.
        scale: a reference magnitude for the cut-off (default ``sigma_1``).
    """
    a = check_matrix(x, "x")
    _check_damping(damping)
    if a.size == 0:
        return np.zeros((a.shape[1], a.shape[0]))
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    if damping > 0.0:
        inv = s / (s * s + damping * damping)
    else:
        cut = rcond * max(float(s[0]), 0.0 if scale is None else float(scale))
        inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > cut)
    return (vt.T * inv) @ u.T


def _level(level: Any, k: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        a_k, b_k = level
    except (TypeError, ValueError):
        raise InvalidInput(f"level {k + 1} must be a pair (A, b), got {level!r}") from None
    a = check_matrix(a_k, f"level {k + 1}: A")
    try:
        b = np.asarray(b_k, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"level {k + 1}: b must be numbers, got {b_k!r}") from None
    if a.shape[1] != nv:
        raise InvalidInput(f"level {k + 1}: A must have shape (m, {nv}), got {a.shape}")
    if b.shape != (a.shape[0],):
        raise InvalidInput(f"level {k + 1}: b must have shape ({a.shape[0]},), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise InvalidInput(f"level {k + 1}: b must be finite, got {b.tolist()}")
    return a, b


def task_priority(
    levels: Sequence[tuple[np.ndarray, np.ndarray]],
    damping: float = 0.0,
    nv: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The recursive task-priority solution.

    Args:
        levels: ``[(A_1, b_1), ..., (A_p, b_p)]``, ``A_k`` of shape (m_k, nv),
            ``b_k`` of shape (m_k,), highest priority first.
        damping: Chiaverini's damping ``l >= 0`` [same units as A].
        nv: number of unknowns, needed only when ``levels`` is empty.

    Returns:
        ``(dq, P)``: the solution (nv,) and the orthogonal projector (nv, nv)
        onto the freedom all levels leave. Undamped, ``dq`` is the minimum-norm
        lexicographic least-squares solution.
    """
    _check_damping(damping)
    if nv is None:
        if not levels:
            raise InvalidInput("levels is empty: pass at least one (A, b) level, or nv")
        try:
            nv = int(np.shape(levels[0][0])[-1])
        except (TypeError, IndexError, KeyError):
            raise InvalidInput(f"level 1 must be a pair (A, b), got {levels[0]!r}") from None
    if isinstance(nv, bool) or not isinstance(nv, int | np.integer) or nv < 1:
        raise InvalidInput(f"nv must be a positive integer, got {nv!r}")
    dq = np.zeros(nv)
    proj = np.eye(nv)
    for k, level in enumerate(levels):
        a, b = _level(level, k, nv)
        if a.shape[0] == 0:
            continue
        ap = a @ proj
        u, s, vt = np.linalg.svd(ap, full_matrices=False)
        cut = RCOND * max(float(s[0]), float(np.linalg.norm(a)))
        keep = s > cut
        if damping > 0.0:
            inv = s / (s * s + damping * damping)
        else:
            inv = np.divide(1.0, s, out=np.zeros_like(s), where=keep)
        dq = dq + (vt.T * inv) @ (u.T @ (b - a @ dq))
        basis = vt[keep]
        proj = proj - basis.T @ basis
    return dq, proj


def gradient_projection(
    jacobian: np.ndarray,
    dx: np.ndarray,
    z: np.ndarray,
    alpha: float = 1.0,
    beta: float = 1.0,
) -> np.ndarray:
    """The seed's two-level form ``dq = alpha J^+ dx + beta (I - J^+ J) z``.

    It equals :func:`task_priority` with levels ``(J, alpha dx)`` and
    ``(I, beta z)``: the second level asks every joint for ``beta z`` and gets
    its projection onto ``null(J)``.

    Args:
        jacobian: ``J`` (m, nv).
        dx: the task step (m,).
        z: the joint-space step asked of the null space (nv,).
        alpha: gain of the task step.
        beta: gain of the null-space step.
    """
    j = check_matrix(jacobian, "jacobian")
    m, nv = j.shape
    task = np.asarray(dx, dtype=float)
    joint = np.asarray(z, dtype=float)
    if task.shape != (m,) or joint.shape != (nv,):
        raise InvalidInput(
            f"dx must have shape ({m},) and z shape ({nv},), got {task.shape} and {joint.shape}"
        )
    if not (np.all(np.isfinite(task)) and np.all(np.isfinite(joint))):
        raise InvalidInput("dx and z must be finite")
    if not (np.isfinite(alpha) and np.isfinite(beta)):
        raise InvalidInput(f"alpha and beta must be finite, got {alpha!r} and {beta!r}")
    j_pinv = pinv(j)
    return alpha * j_pinv @ task + beta * (np.eye(nv) - j_pinv @ j) @ joint


def nullspace_projector(jacobian: np.ndarray, rcond: float = RCOND) -> np.ndarray:
    """The seed's projector ``N (N^T N)^-1 N^T``, ``N`` a basis of ``null(J)`` (nv, nv).

    ``N`` is ``scipy.linalg.null_space(J, rcond)`` (orthonormal, so ``N^T N = I``
    up to rounding). A cross-check of ``I - J^+ J``: both are the orthogonal
    projector onto the null space of ``jacobian`` (m, nv), at singular poses too.
    """
    j = check_matrix(jacobian, "jacobian")
    if j.shape[0] == 0:
        return np.eye(j.shape[1])
    basis = scipy.linalg.null_space(j, rcond=rcond)
    if basis.shape[1] == 0:
        return np.zeros((j.shape[1], j.shape[1]))
    return basis @ np.linalg.solve(basis.T @ basis, basis.T)


def projected_condition(levels: Sequence[tuple[np.ndarray, np.ndarray]], nv: int) -> float:
    """How well posed a hierarchy is: ``max_k |A_k| / sigma_min(A_k P_{k-1})``.

    The smallest singular value taken is the smallest nonzero one (above ``1e-9 |A_k|``):
    a level inside the span of higher ones has no freedom, not a bad condition. A large
    value means a lower level is nearly dependent on the higher ones, where solvers may
    legitimately disagree. Returns at least 1.
    """
    proj, worst = np.eye(nv), 1.0
    for a, _ in levels:
        ap = a @ proj
        s = np.linalg.svd(ap, compute_uv=False)
        s = s[s > 1e-9 * np.linalg.norm(a)]
        if s.size:
            worst = max(worst, float(np.linalg.norm(a, 2) / s[-1]))
        proj = proj - np.linalg.pinv(ap, rcond=1e-9) @ ap
    return worst
