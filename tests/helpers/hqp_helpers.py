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
