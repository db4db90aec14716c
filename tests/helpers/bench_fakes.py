"""A MuJoCo-free catalogue for the benchmark runner's tests (loaded by module name).

The episode is linear: ``q`` (3,), level 1 asks ``A1 dq = b1 - A1 q`` (a point
on a line), level 2 ``dq = -q`` (stay near zero), hard rows ``G dq <= h``.
Methods: ``exact`` (the closed-form hierarchy), ``weighted`` (weighted least
squares with weight ``w`` on level 2, in closed form), ``flaky`` (fails on odd
steps). Every method logs its blocks in :data:`CALLS` so tests can see the order.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from diffik.bench.protocol import Evaluation, Scenario

A1 = np.array([[1.0, 1.0, 0.0]])
B1 = np.array([1.0])
G = np.array([[0.0, 0.0, 1.0]])
H = np.array([0.5])
WEIGHT = 0.1
#: (method, solver, run, scenario) of every block started, in order.
CALLS: list[tuple[str, str, int, str]] = []


class LinearEpisode:
    """A linear two-level problem; see the module docstring."""

    nlevels = 2

    def __init__(self, run: int, scenario: str = "line"):
        self.run, self.scenario = run, scenario
        self.q = np.array([0.5, -0.5, 0.25 * run])
        self.k = -1

    def levels(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(A1, B1 - A1 @ self.q), (np.eye(3), -self.q)]

    def begin_step(self, k: int, update: bool = True) -> None:
        self.k = k

    def evaluate(self, dq: np.ndarray) -> Evaluation:
        res = tuple(float(np.linalg.norm(a @ dq - b)) for a, b in self.levels())
        return Evaluation(res, max(float(np.max(G @ dq - H)), 0.0))

    def primary_error(self) -> float:
        return float(np.linalg.norm(A1 @ self.q - B1))

    def advance(self, dq: np.ndarray) -> None:
        self.q = self.q + dq


def exact_step(episode: LinearEpisode) -> np.ndarray:
    """The closed-form two-level solution: ``A1+ b1 + P (b2 - dq1)`` with ``P = I - A1+ A1``."""
    (a1, b1), (_, b2) = episode.levels()
    a1p = np.linalg.pinv(a1)
    dq1 = a1p @ b1
    return dq1 + (np.eye(3) - a1p @ a1) @ (b2 - dq1)


def weighted_step(episode: LinearEpisode, weight: float = WEIGHT) -> np.ndarray:
    """``argmin |A1 dq - b1|^2 + w^2 |dq - b2|^2``: ``(A1^T A1 + w^2 I)^-1 (A1^T b1 + w^2 b2)``."""
    (a1, b1), (_, b2) = episode.levels()
    w2 = weight * weight
    return np.linalg.solve(a1.T @ a1 + w2 * np.eye(3), a1.T @ b1 + w2 * b2)


class FakeMethod:
    """``exact``, ``weighted`` or ``flaky`` (see the module docstring)."""

    uses_configuration = True

    def __init__(self, method: str, solver: str):
        if method not in ("exact", "weighted", "flaky", "base"):
            raise ValueError(f"unknown fake method {method!r}")
        self.method, self.solver = method, solver

    def prepare(self, episode: Any) -> None:
        CALLS.append((self.method, self.solver, episode.run, episode.scenario))

    def step(self, episode: Any) -> np.ndarray:
        if self.method == "flaky" and episode.k % 2 == 1:
            raise RuntimeError(f"flaky fails on step {episode.k}")
        if self.method == "weighted":
            return weighted_step(episode)
        return exact_step(episode)

    def step_primary(self, episode: Any) -> np.ndarray:
        (a1, b1), _ = episode.levels()
        return np.linalg.pinv(a1) @ b1


def _scenario(name: str, steps: int = 6, group: str = "") -> Scenario:
    return Scenario(
        name, f"fake {name}", "none", functools.partial(LinearEpisode, scenario=name), steps, 3,
        runs=2, quick_runs=2,
        nlinks=3, group=group,
    )  # fmt: skip


SCENARIOS = {s.name: s for s in (_scenario("line"), _scenario("line2"))}
METHODS = [("base", "numpy"), ("exact", "s1"), ("weighted", "s2"), ("flaky", "s1")]


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    return SCENARIOS[name]


def solver_names() -> list[str]:
    return ["numpy", "s1", "s2"]


def method_keys(scenario: Scenario, quick: bool = False) -> list[tuple[str, str]]:
    return METHODS[:2] if quick else list(METHODS)


def make_method(method: str, solver: str) -> FakeMethod:
    return FakeMethod(method, solver)


def expected_leakage_weighted(run: int, steps: int) -> float:
    """The weighted method's worst leakage over a run, recomputed step by step."""
    episode = LinearEpisode(run)
    worst = 0.0
    for k in range(steps):
        episode.begin_step(k)
        dq = weighted_step(episode)
        (a1, b1), _ = episode.levels()
        alone = float(np.linalg.norm(a1 @ (np.linalg.pinv(a1) @ b1) - b1))
        worst = max(worst, float(np.linalg.norm(a1 @ dq - b1)) - alone)
        episode.advance(dq)
    return worst if math.isfinite(worst) else math.nan


def full_row(**values: Any) -> dict[str, Any]:
    """A CSV row with every column: NaN numbers and empty texts unless given."""
    from diffik.bench.store import COLUMNS

    row: dict[str, Any] = {c: math.nan for c in COLUMNS}
    row.update(scenario="s", scene="planar3", method="hdaqp", solver="hdaqp", run=0, levels=2,
               nlinks=3, steps=10, worker="w1", session="S1", note="")  # fmt: skip
    row.update(values)
    return row
