r"""The methods the benchmark compares, each a ``(method, solver)`` pair.

- ``("numpy-pinv", "numpy")``, :class:`NumpyPinv`: the seed's step in plain
  numpy, the **timing baseline** of every ratio: FK and Jacobian (analytic for
  a planar arm, MuJoCo's ``mj_kinematics`` + ``mj_jacSite`` otherwise),
  ``J+ = numpy.linalg.pinv(J)``, ``P = I - J+ J``,
  ``dq = a J+ clamp(dx) + dt J+ v + b P M (q_des - q)``. It knows only the seed's
  two levels and no limits: its quality columns describe the seed's step.
- ``("closed-form", "closed-form")``: diffik's recursive projector, run with
  ``limits=[]`` (it refuses inequality rows); the violation column shows what
  ignoring the scenario's limits costs.
- ``("hdaqp", "hdaqp")``: DAQP's native hierarchy, one call.
- ``("cascade", <qpsolvers name>)``: one QP per level through qpsolvers.
- ``("mink-<w>", <solver>)``, :class:`MinkWeighted`: the peer, ``mink.solve_ik``
  with the same tasks as weighted costs and the same limits: level ``k``
  (0-based) gets its tasks' costs times ``w**k``, so the posture level sits at
  ``w`` = 1e-3, 1e-2 or 1e-1 of the primary. Soft inequality tasks in a level
  cannot be costs: mink gets them as hard limits.
"""

from __future__ import annotations

import time
from typing import Any

import mink
import mujoco
import numpy as np
import qpsolvers
from mink.tasks import BaseTask, Objective

from ..exceptions import InvalidInput
from ..solve.fallback import solve_with_fallback
from ..solve.ik_solver import IKSolver
from .episode import MujocoEpisode, SeedStep

#: The baseline's key.
BASELINE = ("numpy-pinv", "numpy")
#: Posture weights of the weighted peer.
MINK_WEIGHTS = (1e-3, 1e-2, 1e-1)
#: Solvers the weighted peer runs with (osqp for reference: loose by default).
MINK_SOLVERS = ("daqp", "osqp")
#: Settings the benchmark adds so that no single QP can stall the sweep: HiGHS,
#: with diffik's tight settings, has been seen to run for minutes on one arm7
#: step (arm7-seed, run 2, step 4); with a time limit it reports a failure instead.
SAFETY_SETTINGS: dict[str, dict[str, Any]] = {"highs": {"time_limit": 1.0}}


def mink_method_name(weight: float) -> str:
    """``"mink-1e-02"`` style name of the weighted peer at posture weight ``weight``."""
    return f"mink-{weight:.0e}"


class NumpyPinv:
    """The seed's step in plain numpy (the timing baseline; see the module docstring)."""

    method, solver = BASELINE
    uses_configuration = False

    def prepare(self, episode: MujocoEpisode) -> None:
        if episode.seed is None:
            raise InvalidInput("the scenario defines no seed step for the numpy baseline")
        self._data = mujoco.MjData(episode.model)
        self._site = mujoco.mj_name2id(episode.model, mujoco.mjtObj.mjOBJ_SITE, episode.seed.site)
        self._jacp = np.zeros((3, episode.model.nv))

    def _fk(self, episode: MujocoEpisode, seed: SeedStep) -> tuple[np.ndarray, np.ndarray]:
        q = episode.q
        rows = list(seed.rows)
        if seed.links is not None:
            angles = np.cumsum(q)
            lx = seed.links * np.cos(angles)
            ly = seed.links * np.sin(angles)
            p = np.array([lx.sum(), ly.sum(), 0.0])
            jac = np.vstack([-np.cumsum(ly[::-1])[::-1], np.cumsum(lx[::-1])[::-1], 0.0 * q])
            return p[rows], jac[rows]
        model, data = episode.model, self._data
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, self._jacp, None, self._site)
        return data.site_xpos[self._site][rows], self._jacp[rows]

    def _primary(self, episode: MujocoEpisode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        seed = episode.seed
        assert seed is not None  # checked in prepare
        p, jac = self._fk(episode, seed)
        dx = seed.target[list(seed.rows)] - p
        norm = float(np.linalg.norm(dx))
        if seed.max_move is not None and norm > seed.max_move:
            dx = dx * (seed.max_move / norm)
        jac_pinv = np.linalg.pinv(jac)
        dq = jac_pinv @ (seed.alpha * dx + episode.dt * seed.velocity[list(seed.rows)])
        return dq, jac, jac_pinv

    def step(self, episode: MujocoEpisode) -> np.ndarray:
        seed = episode.seed
        assert seed is not None
        dq, jac, jac_pinv = self._primary(episode)
        proj = np.eye(jac.shape[1]) - jac_pinv @ jac
        return dq + seed.beta * proj @ (seed.mask * (seed.q_des - episode.q))

    def step_primary(self, episode: MujocoEpisode) -> np.ndarray:
        return self._primary(episode)[0]


class Diffik:
    """A diffik backend through one :class:`diffik.IKSolver` per episode, as a loop uses it.

    ``prepare`` builds the solver on the episode's own level and limit objects (the
    episode moves the targets; ``closed-form`` gets ``limits=[]``); ``step`` is
    ``IKSolver.solve_v`` (velocity only, like ``mink.solve_ik``) times ``dt``.
    """

    uses_configuration = True

    def __init__(self, method: str, solver: str):
        self.method, self.solver = method, solver
        self._drop_limits = solver == "closed-form"
        self._options = SAFETY_SETTINGS.get(solver, {})

    def prepare(self, episode: MujocoEpisode) -> None:
        self._limits = [] if self._drop_limits else episode.limits
        self._ik = IKSolver(
            episode.model, episode.levels, episode.dt, self.solver, self._limits, **self._options
        )
        self._ik_primary = IKSolver(
            episode.model,
            episode.levels[:1],
            episode.dt,
            self.solver,
            self._limits,
            **self._options,
        )

    def step(self, episode: MujocoEpisode) -> np.ndarray:
        return self._ik.solve_v(episode.configuration, episode.dt) * episode.dt

    def step_primary(self, episode: MujocoEpisode) -> np.ndarray:
        return self._ik_primary.solve_v(episode.configuration, episode.dt) * episode.dt

    def breakdown(self, episode: MujocoEpisode) -> tuple[float, float]:
        """``(build, solve)`` [s]: ``IKSolver.build`` and the checked solve of this step."""
        t0 = time.perf_counter()
        hierarchy = self._ik.build(episode.configuration, episode.dt)
        t1 = time.perf_counter()
        solve_with_fallback(hierarchy, self.solver, self._options, False)
        return t1 - t0, time.perf_counter() - t1


class WeightedCost(BaseTask):
    r"""A task as a mink cost with weight ``w``: rows ``w c J dq = w c (f - a e)``.

    ``c`` is the task's cost, ``a`` its gain, ``f`` its feed-forward (if it has
    ``compute_feedforward``): the same rows diffik builds, so mink minimizes
    ``sum_k |A_k dq - b_k|^2`` weighted instead of in strict order. (mink's own
    ``compute_qp_residual`` would drop the feed-forward.)
    """

    def __init__(self, task: Any, weight: float, dt: float):
        self.task, self.weight, self.dt = task, float(weight), float(dt)
        self._ff = hasattr(task, "compute_feedforward")

    def compute_qp_residual(
        self, configuration: mink.Configuration
    ) -> tuple[np.ndarray, np.ndarray, float]:
        task = self.task
        e = task.compute_error(configuration)
        b = -task.gain * e
        if self._ff:
            b = b + task.compute_feedforward(configuration, self.dt)
        cost = self.weight * np.broadcast_to(np.asarray(task.cost, dtype=float), e.shape)
        return cost[:, None] * task.compute_jacobian(configuration), cost * b, 0.0

    def compute_qp_objective(self, configuration: mink.Configuration) -> Objective:
        jac, b, _ = self.compute_qp_residual(configuration)
        return Objective(jac.T @ jac, -(b @ jac))


class MinkWeighted:
    """The peer: ``mink.solve_ik`` with level ``k`` weighted by ``weight**k``."""

    uses_configuration = True

    def __init__(self, weight: float, solver: str):
        self.weight = float(weight)
        self.method, self.solver = mink_method_name(weight), solver

    def prepare(self, episode: MujocoEpisode) -> None:
        self._tasks: list[WeightedCost] = []
        self._primary: list[WeightedCost] = []
        self._limits = list(episode.limits)
        for k, level in enumerate(episode.levels):
            for entry in level:
                if hasattr(entry, "compute_qp_inequalities"):
                    self._limits.append(entry)
                    continue
                self._tasks.append(WeightedCost(entry, self.weight**k, episode.dt))
                if k == 0:
                    self._primary.append(WeightedCost(entry, 1.0, episode.dt))

    def _solve(self, episode: MujocoEpisode, tasks: list[WeightedCost]) -> np.ndarray:
        v = mink.solve_ik(
            episode.configuration, tasks, episode.dt, self.solver, limits=self._limits
        )
        return np.asarray(v) * episode.dt

    def step(self, episode: MujocoEpisode) -> np.ndarray:
        return self._solve(episode, self._tasks)

    def step_primary(self, episode: MujocoEpisode) -> np.ndarray:
        return self._solve(episode, self._primary)

    def breakdown(self, episode: MujocoEpisode) -> tuple[float, float]:
        """``(build, solve)`` [s]: ``mink.build_ik`` and ``qpsolvers.solve_problem``."""
        t0 = time.perf_counter()
        problem = mink.build_ik(episode.configuration, self._tasks, episode.dt, limits=self._limits)
        t1 = time.perf_counter()
        qpsolvers.solve_problem(problem, solver=self.solver)
        return t1 - t0, time.perf_counter() - t1


def make_method(method: str, solver: str) -> Any:
    """The method object of a ``(method, solver)`` key (see the module docstring).

    ``("mink-stack", solver)`` is the real-robot scenarios' peer,
    :class:`diffik.bench.robots.MinkStack`; ``("solve_ik", "hdaqp")`` their functional
    :class:`diffik.bench.robots.FunctionalSolveIK`.
    """
    if method == "mink-stack":
        from .robots import MinkStack

        return MinkStack(solver)
    if (method, solver) == ("solve_ik", "hdaqp"):
        from .robots import FunctionalSolveIK

        return FunctionalSolveIK()
    if (method, solver) == BASELINE:
        return NumpyPinv()
    if method in ("closed-form", "hdaqp") and solver == method:
        return Diffik(method, solver)
    if method == "cascade":
        return Diffik(method, solver)
    for weight in MINK_WEIGHTS:
        if method == mink_method_name(weight):
            return MinkWeighted(weight, solver)
    raise InvalidInput(f"unknown benchmark method {(method, solver)!r}")
