"""What the benchmark runner needs from a scenario and from a method.

A **scenario** builds, for one run, a fresh **episode**: a closed-loop
kinematic run of a fixed number of control steps from a fixed start, with its
levels, limits and targets. A **method** turns the episode's current state into
a tangent step ``dq`` (nv,) [rad] (one control step), and can also solve
level 1 alone at the same state (for the priority leakage).

The runner times ``episode.begin_step(k)`` (configuration update, targets for
step ``k``) plus ``method.step(episode)`` (building the levels and solving),
and evaluates everything else untimed. Both are protocols, so the runner and
its tests work with hand-made fakes as well as with MuJoCo scenes. A method may
also define ``breakdown(episode) -> (build, solve)``: the same step built and
solved again with a clock around each half [s], for the report's breakdown.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class Evaluation:
    """A step's quality, measured on the scenario's own rows.

    Attributes:
        residuals: each level's residual ``sqrt(|A dq - b|^2 + |max(C dq - d, 0)|^2)``.
        violation: the largest violation of the hard rows, ``max(G dq - h, 0)``.
    """

    residuals: tuple[float, ...]
    violation: float


class Episode(Protocol):
    """One closed-loop run of a scenario, for one method."""

    nlevels: int

    def begin_step(self, k: int, update: bool = True) -> None:
        """Set the targets for step ``k`` and, if ``update``, run FK (timed)."""

    def evaluate(self, dq: np.ndarray) -> Evaluation:
        """Residuals and violation of ``dq`` (nv,) at the current step (untimed)."""

    def primary_error(self) -> float:
        """Norm of level 1's task error at the current step (untimed)."""

    def advance(self, dq: np.ndarray) -> None:
        """Integrate the step ``dq`` (nv,) [rad] into the configuration (untimed)."""


class Method(Protocol):
    """A way to compute one control step: a backend with a solver, or a peer."""

    method: str
    solver: str
    #: False for a method that computes its own kinematics (the numpy baseline):
    #: the episode then skips ``configuration.update`` in the timed part.
    uses_configuration: bool

    def prepare(self, episode: Any) -> None:
        """Get ready for a fresh episode (untimed): e.g. weight its tasks."""

    def step(self, episode: Any) -> np.ndarray:
        """The step ``dq`` (nv,) [rad] with every level (timed)."""

    def step_primary(self, episode: Any) -> np.ndarray:
        """The step ``dq`` (nv,) [rad] with level 1 alone and the same limits (untimed)."""


@dataclass(frozen=True)
class Scenario:
    """A benchmark scenario: a generator of episodes plus how long to run them.

    Attributes:
        name: unique name (CSV key).
        description: one line for the report.
        scene: the scene's name (``diffik.load_scene``).
        build: ``build(run) -> Episode``: a fresh episode for run ``run`` (its
            random targets, if any, are seeded by ``run``).
        steps: control steps per run in the full benchmark.
        quick_steps: control steps per run with ``--quick``.
        runs: runs (rounds) in the full benchmark.
        quick_runs: runs with ``--quick``.
        tracking: True for a moving target: steps to converge then counts the
            first step whose error is below tolerance, ignoring ``|dq|``.
        tags: free-form tags (``"seed"``, ``"limits"``, ``"scaling"``, ``"levels"``).
        nlinks: number of joints, for the scaling figure.
        nlevels: number of levels.
        soft_inequalities: True if a level holds inequality tasks (the weighted
            peer cannot express those and is not run).
        trace: keep the per-step residual traces of run 0 for the figures.
        group: scenarios with the same non-empty group run in one worker, one
            after the other, so their timings can be compared (the scaling arms).
    """

    name: str
    description: str
    scene: str
    build: Callable[[int], Episode]
    steps: int
    quick_steps: int
    runs: int = 5
    quick_runs: int = 3
    tracking: bool = False
    tags: frozenset[str] = field(default_factory=frozenset)
    nlinks: int = 0
    nlevels: int = 2
    soft_inequalities: bool = False
    trace: bool = False
    group: str = ""
