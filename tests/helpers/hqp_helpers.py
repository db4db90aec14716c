"""Problems shared by the hierarchical-QP tests: the seed's levels and numpy step.

The random array hierarchies are the library's reference problems,
:func:`diffik.hqp.problems.random_hierarchies` (shared with the benchmarks).

References here are independent of diffik's backends: numpy pseudo-inverses and
SciPy's bounded least squares.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
import scipy.linalg

import diffik
from diffik.hqp.problem import Hierarchy, Level
from diffik.hqp.results import level_residuals
from diffik.seed import reference as seed

#: The seed's gains, clamp and target (diffik.seed.reference, experiment 1).
SEED_GAIN = seed.GAIN
SEED_MAX_MOVE = seed.MAX_MOVE
SEED_TARGET = np.array([3.0, 3.0, 0.0])
#: The exact fixed point of the seed's iteration on planar3 (diffik.seed.reference).
SEED_FIXED_POINT = np.array(seed.FIXED_POINT)


def seed_levels(
    model: Any, formulation: str = "seed", mask: np.ndarray | None = None
) -> list[list[Any]]:
    """The seed's two levels: the tip (x, y) over the joint target q_des = 0."""
    n = model.nv
    tip = diffik.VelocityTask("tip", axes="xy", gain=SEED_GAIN, max_move=SEED_MAX_MOVE)
    tip.set_target(position=SEED_TARGET)
    joints = diffik.JointTargetTask(
        model,
        np.zeros(n),
        mask=np.ones(n) if mask is None else mask,
        gain=SEED_GAIN,
        formulation=formulation,
    )
    return [[tip], [joints]]


def seed_step(configuration: mink.Configuration, mask: np.ndarray, formulation: str) -> np.ndarray:
    """The seed's step in numpy, from MuJoCo's tip position and world Jacobian.

    "seed": ``dq = a J+ clamp(dx) + b P (M (q_des - q))``; "masked": level 2 is
    ``M dq = b M (q_des - q)`` restricted to the masked rows (closed form by pinv).
    """
    data = configuration.data
    model = configuration.model
    site = model.site("tip").id
    jp = np.zeros((3, model.nv))
    import mujoco

    mujoco.mj_jacSite(model, data, jp, None, site)
    jac = jp[:2]
    dx = SEED_TARGET[:2] - data.site_xpos[site][:2]
    norm = np.linalg.norm(dx)
    if norm > SEED_MAX_MOVE:
        dx = dx * SEED_MAX_MOVE / norm
    jinv = np.linalg.pinv(jac, rcond=1e-10)
    proj = np.eye(model.nv) - jinv @ jac
    z = SEED_GAIN * mask * (0.0 - data.qpos)
    dq1 = SEED_GAIN * jinv @ dx
    if formulation == "seed":
        return dq1 + proj @ z
    rows = np.eye(model.nv)[mask.astype(bool)]
    a2 = rows @ proj
    return dq1 + np.linalg.pinv(a2, rcond=1e-10) @ (rows @ z - rows @ dq1)


def relative_error(dq: np.ndarray, ref: np.ndarray) -> float:
    """``|dq - ref|_inf / max(1, |ref|_inf)``: the measure of the tolerance table."""
    return float(np.abs(dq - ref).max() / max(1.0, np.abs(ref).max()))


def box_hierarchy(
    levels: list[tuple[np.ndarray, np.ndarray]],
    lb: np.ndarray,
    ub: np.ndarray,
    workspace: dict[str, Any] | None = None,
) -> Hierarchy:
    """Equality levels ``(A, b)`` under the box ``lb <= dq <= ub`` (:func:`boxed`)."""
    nv = lb.size
    empty_c, empty_d = np.zeros((0, nv)), np.zeros(0)
    return boxed([Level(a, b, empty_c, empty_d, ("array",)) for a, b in levels], lb, ub, workspace)


def boxed(
    levels: list[Level],
    lb: np.ndarray,
    ub: np.ndarray,
    workspace: dict[str, Any] | None = None,
) -> Hierarchy:
    """``levels`` under the box ``lb <= dq <= ub`` (its rows in ``G``, no general row);
    ``workspace``: a kept one (the guesses go from call to call, as an IKSolver's), None
    for a one-off hierarchy. Either way it keeps its ``plans``, as a built one does."""
    nv = lb.size
    eye = np.eye(nv)
    return Hierarchy(
        levels,
        np.vstack([eye, -eye]),
        np.concatenate([ub, -lb]),
        ("box",),
        (slice(0, 2 * nv),),
        nv,
        (lb, ub),
        np.zeros(0, dtype=int),
        workspace=workspace,
        plans={},
    )


def lexicographically_better(
    h: Hierarchy, ours: np.ndarray, ref: np.ndarray, tie: float, excess_tol: float
) -> bool:
    """Whether ``ours`` is lexicographically better than ``ref`` (the first level whose
    residual norms differ by more than ``tie`` decides) and within the hard rows of ``h``
    to ``excess_tol``: what an exactness check accepts where a reference is itself
    inexact."""
    excess = float(np.max(h.G @ ours - h.h)) if h.G.shape[0] else 0.0
    if excess > excess_tol:
        return False
    for a, b in zip(level_residuals(h, ours), level_residuals(h, ref), strict=True):
        if abs(a - b) > tie:
            return a < b
    return False


def count_answers(monkeypatch: Any, module: Any, name: str) -> list[bool]:
    """Record each call of ``module.name`` (through ``monkeypatch``, pytest's fixture):
    True where it answered (not None)."""
    calls: list[bool] = []
    real = getattr(module, name)

    def counted(*args: Any, **kwargs: Any) -> Any:
        out = real(*args, **kwargs)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(module, name, counted)
    return calls


#: kkt_reference's tolerance on the gradients and multipliers, relative to ``|x| max(1,
#: |r|)``: round-off of the gradients (measured 6e-16 on random arms).
KKT_REF_TOL = 1e-12
#: kkt_reference: joints within this of a bound [rad] count as held.
KKT_AT_BOUND = 1e-12


def kkt_reference(
    x1: np.ndarray,
    r1: np.ndarray,
    x2: np.ndarray,
    r2: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    y: np.ndarray,
) -> tuple[np.ndarray, str]:
    """The optimum of two levels ``(x1, r1)``, ``(x2, r2)`` on one group of joints under
    the box ``lo <= y <= hi``, at the bounds the step ``y`` holds, and what the KKT
    conditions say of it: ``"ok"``, or the first condition that fails.

    Independent of the backends: at the joints ``y`` holds (within :data:`KKT_AT_BOUND`)
    the levels' equality-constrained optimum by numpy's minimum-norm least squares (level
    1 on the free joints) and scipy's null space (level 2 on what level 1 leaves); then
    level 1's gradient on each held joint must point out of the box, and level 2 must be
    stationary on level 1's optima, ``x2^T (x2 y - r2) + x1^T mu + lambda = 0`` (the rows
    of the joints level 1 pins dropped), with ``lambda`` of the right sign on the other
    held joints; all to :data:`KKT_REF_TOL` of ``|x| max(1, |r|)``. For a convex problem
    that proves the step the two levels' lexicographic optimum
    (``tests/solve/test_separable_segments.py``)."""
    n = y.size
    up = np.abs(y - hi) <= KKT_AT_BOUND
    down = ~up & (np.abs(y - lo) <= KKT_AT_BOUND)
    held = up | down
    free = ~held
    ref = np.where(up, hi, np.where(down, lo, 0.0))
    rhs1 = r1 - x1[:, held] @ ref[held]
    y1 = np.linalg.lstsq(x1[:, free], rhs1, rcond=1e-12)[0]
    null = scipy.linalg.null_space(x1[:, free], rcond=1e-12)
    if null.shape[1]:
        rhs2 = r2 - x2[:, held] @ ref[held] - x2[:, free] @ y1
        y1 = y1 + null @ np.linalg.lstsq(x2[:, free] @ null, rhs2, rcond=1e-12)[0]
    ref[free] = y1
    if np.any(ref > hi + KKT_AT_BOUND) or np.any(ref < lo - KKT_AT_BOUND):
        return ref, "a free joint outside the box"
    g1 = x1.T @ (x1 @ ref - r1)
    tol1 = KKT_REF_TOL * np.linalg.norm(x1) * max(1.0, float(np.abs(r1).max()))
    if np.any(g1[up] > tol1) or np.any(g1[down] < -tol1):
        return ref, "level 1 gains by letting a held joint go"
    # The joints level 1 pins (its multiplier strictly of the right sign) are fixed on its
    # optima: their rows of level 2's stationarity are dropped (a free multiplier).
    pinned = held & (np.abs(g1) > tol1)
    rows = ~pinned
    if not rows.any():
        return ref, "ok"  # level 1 pins every joint: its optima are this one point
    other = held & ~pinned
    g2 = x2.T @ (x2 @ ref - r2)
    lhs = np.hstack([x1.T, np.eye(n)[:, other]])[rows]
    sol, *_ = np.linalg.lstsq(lhs, -g2[rows], rcond=1e-12)
    tol2 = KKT_REF_TOL * np.linalg.norm(x2) * max(1.0, float(np.abs(r2).max()))
    if np.max(np.abs(lhs @ sol + g2[rows])) > tol2 * max(1.0, float(np.abs(sol).max())):
        return ref, "level 2 not stationary on level 1's optima"
    lam = np.zeros(n)
    lam[other] = sol[x1.shape[0] :]
    # y_j <= hi_j active: lambda_j >= 0; lo_j <= y_j active: lambda_j <= 0.
    if np.any(lam[up & other] < -tol2) or np.any(lam[down & other] > tol2):
        return ref, "level 2 gains by letting a held joint go"
    return ref, "ok"
