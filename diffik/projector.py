r"""The closed-form task-priority solution, on plain arrays.

Levels ``(A_k, b_k)``, ``k = 1..p``, highest priority first, each asking for
``A_k dq = b_k`` in the least-squares sense, each lower one only inside the
freedom the higher ones leave (Nakamura 1987; Siciliano and Slotine 1991):

.. math::

    dq_1 &= A_1^+ b_1,                            & P_1 &= I - A_1^+ A_1 \\
    dq_k &= dq_{k-1} + (A_k P_{k-1})^+ (b_k - A_k dq_{k-1}),
                                                  & P_k &= P_{k-1} - (A_k P_{k-1})^+ (A_k P_{k-1})

With ``damping = l > 0`` every pseudo-inverse becomes the damped one
``X^# = X^T (X X^T + l^2 I)^{-1}`` (Chiaverini 1997), which stays bounded at
and near singularities; the projectors are then kept exact (built from the
undamped pseudo-inverse), so the priority order still holds.

Nothing here depends on MuJoCo.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg

from .exceptions import InvalidInput

#: Relative singular-value cut-off of the undamped pseudo-inverses.
RCOND = 1e-10


def pinv(x: np.ndarray, damping: float = 0.0, rcond: float = RCOND) -> np.ndarray:
    """Pseudo-inverse of ``x`` (m, n), damped when ``damping > 0``.

    ``damping = 0``: the Moore-Penrose pseudo-inverse, singular values below
    ``rcond * max(sigma)`` treated as zero. ``damping = l > 0``:
    ``x^T (x x^T + l^2 I)^-1``, computed through the SVD as
    ``sigma / (sigma^2 + l^2)``.
    """
    if x.size == 0:
        return np.zeros((x.shape[1], x.shape[0]))
    u, s, vt = np.linalg.svd(x, full_matrices=False)
    if damping > 0.0:
        inv = s / (s * s + damping * damping)
    else:
        cut = rcond * (s[0] if s.size else 0.0)
        inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > cut)
    return (vt.T * inv) @ u.T


def _check_level(a: np.ndarray, b: np.ndarray, nv: int, k: int) -> None:
    if a.ndim != 2 or a.shape[1] != nv:
        raise InvalidInput(f"level {k + 1}: A must have shape (m, {nv}), got {a.shape}")
    if b.shape != (a.shape[0],):
        raise InvalidInput(f"level {k + 1}: b must have shape ({a.shape[0]},), got {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InvalidInput(f"level {k + 1}: A and b must be finite")


def task_priority(
    levels: Sequence[tuple[np.ndarray, np.ndarray]],
    damping: float = 0.0,
    nv: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The recursive task-priority solution.

    Args:
        levels: ``[(A_1, b_1), ..., (A_p, b_p)]``, ``A_k`` of shape (m_k, nv).
        damping: Chiaverini's damping ``l >= 0`` [same units as A].
        nv: number of unknowns, needed only when ``levels`` is empty.

    Returns:
        ``(dq, P)``: the solution (nv,), and the projector (nv, nv) onto the
        freedom all levels leave. After the last level ``dq`` is the
        minimum-norm solution among the lexicographic optima.
    """
    if not np.isfinite(damping) or damping < 0.0:
        raise InvalidInput(f"damping must be finite and >= 0, got {damping!r}")
    if nv is None:
        if not levels:
            raise InvalidInput("levels is empty: pass at least one (A, b) level or nv")
        nv = np.asarray(levels[0][0]).shape[-1]
    dq = np.zeros(nv)
    proj = np.eye(nv)
    for k, (a_k, b_k) in enumerate(levels):
        a = np.asarray(a_k, dtype=float)
        b = np.asarray(b_k, dtype=float)
        _check_level(a, b, nv, k)
        ap = a @ proj
        dq = dq + pinv(ap, damping) @ (b - a @ dq)
        proj = proj - pinv(ap) @ ap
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
    ``(I, beta z)``.
    """
    j = np.asarray(jacobian, dtype=float)
    j_pinv = pinv(j)
    nv = j.shape[1]
    return alpha * j_pinv @ dx + beta * (np.eye(nv) - j_pinv @ j) @ z


def nullspace_projector(jacobian: np.ndarray) -> np.ndarray:
    """The seed's projector ``N (N^T N)^-1 N^T``, ``N`` a null-space basis of J.

    A cross-check of ``I - J^+ J``: both are the orthogonal projector onto
    the null space of ``jacobian`` (shape (nv, nv)).
    """
    j = np.asarray(jacobian, dtype=float)
    basis = scipy.linalg.null_space(j, rcond=RCOND)
    if basis.shape[1] == 0:
        return np.zeros((j.shape[1], j.shape[1]))
    return basis @ np.linalg.solve(basis.T @ basis, basis.T)
