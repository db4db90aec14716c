"""The settings of the seed's position IK: :class:`PositionIKSettings` and two presets.

Their own module so that the solve (:mod:`diffik.seed.position_ik`) and the iteration
(:mod:`diffik.seed.iteration`) both import them without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..exceptions import InvalidInput

__all__ = ["SEED_SETTINGS", "TIGHT_SETTINGS", "PositionIKSettings"]


@dataclass(frozen=True)
class PositionIKSettings:
    """Gains, tolerances and safeguards; the defaults are the seed's.

    Attributes:
        alpha: gain of the tip step (dimensionless, > 0).
        beta: gain of the secondary step (dimensionless, >= 0).
        max_move: clamp of ``|dx|`` [m].
        tip_tol: converged when ``|dx|`` before the step is below this [m] ...
        step_tol: ... and ``|dq|`` of the step is below this [rad] ...
        secondary_tol: ... and ``|P M e|`` is below this [rad]; ``None`` skips it.
        max_iterations: iteration cap (the length of the error trace).
        stall_iterations: iterations without progress that mean a stall.
        damping: damping ``l`` [m] of the tip step; 0 is the seed's pseudo-inverse.
        recover: after a stall, recover from the best point seen (else return it).
        secondary: ``"seed"`` (``beta P M e``) or ``"masked"`` (level 2 ``M dq = beta M e``).
    """

    alpha: float = 0.8
    beta: float = 0.8
    max_move: float = 2.0
    tip_tol: float = 1e-3
    step_tol: float = 1e-3
    secondary_tol: float | None = None
    max_iterations: int = 1000
    stall_iterations: int = 30
    damping: float = 0.0
    recover: bool = True
    secondary: Literal["seed", "masked"] = "seed"

    def __post_init__(self) -> None:
        positive = {"alpha": self.alpha, "max_move": self.max_move, "tip_tol": self.tip_tol}
        positive |= {"step_tol": self.step_tol}
        if self.secondary_tol is not None:
            positive["secondary_tol"] = self.secondary_tol
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be positive and finite, got {value!r}")
        for name, value in {"beta": self.beta, "damping": self.damping}.items():
            if not (np.isfinite(value) and value >= 0):
                raise InvalidInput(f"{name} must be finite and >= 0, got {value!r}")
        for name, count in {
            "max_iterations": self.max_iterations,
            "stall_iterations": self.stall_iterations,
        }.items():
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise InvalidInput(f"{name} must be a positive integer, got {count!r}")
        if self.secondary not in ("seed", "masked"):
            raise InvalidInput(f"secondary must be 'seed' or 'masked', got {self.secondary!r}")


#: The seed's settings: its gains, clamp and stopping rule (plus the safeguards).
SEED_SETTINGS = PositionIKSettings()
#: Tight settings: the tip to 1e-11 m and the secondary task stationary to 1e-10.
TIGHT_SETTINGS = PositionIKSettings(
    tip_tol=1e-11, step_tol=1e-10, secondary_tol=1e-10, max_iterations=5000
)
