"""Problems shared by the hierarchical-QP tests: random array hierarchies, the seed's levels.

References here are independent of diffik's backends: numpy pseudo-inverses and
SciPy's bounded least squares.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import mink
import numpy as np

import diffik
from diffik.hqp.projector import projected_condition
from diffik.seed import reference as seed
from diffik.solve.api import Hierarchy

#: The seed's gains, clamp and target (diffik.seed.reference, experiment 1).
SEED_GAIN = seed.GAIN
SEED_MAX_MOVE = seed.MAX_MOVE
SEED_TARGET = np.array([3.0, 3.0, 0.0])
#: The exact fixed point of the seed's iteration on planar3 (diffik.seed.reference).
SEED_FIXED_POINT = np.array(seed.FIXED_POINT)

#: Random problems are kept when their projected levels are conditioned below this:
#: beyond, "equal to the closed form" is ill-posed (errors grow with the condition).
MAX_COND = 1e2


def random_levels(
    rng: np.random.Generator, nv: int, n_levels: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """2 to 4 random equality levels, some rank-deficient, well-conditioned."""
    while True:
        levels = []
        for _ in range(n_levels):
            m = int(rng.integers(1, nv + 1))
            a = rng.normal(size=(m, nv))
            if m > 1 and rng.random() < 0.3:
                a[-1] = a[0] * rng.normal()  # a rank-deficient level
            levels.append((a, rng.normal(size=m)))
        if projected_condition(levels, nv) < MAX_COND:
            return levels


def random_hierarchies(count: int, seed: int) -> Iterator[Hierarchy]:
    rng = np.random.default_rng(seed)
    for _ in range(count):
        nv = int(rng.integers(3, 11))
        yield Hierarchy.from_arrays(random_levels(rng, nv, int(rng.integers(2, 5))), nv=nv)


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
