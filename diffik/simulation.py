r"""The MuJoCo loop: run a :class:`~diffik.controller.Controller` for a while, log it.

Two modes, one control step every ``dt = controller.dt`` [s]:

- ``"kinematic"``: ``q`` is integrated exactly with the command,
  ``q <- q (+) v dt`` (``mj_integratePos``; forward kinematics runs when the controller
  reads ``q`` back). No dynamics: the limits the controller imposes hold exactly.
- ``"actuated"``: the controller drives the scene's servos
  (:class:`~diffik.controller.ServoDriver`) and the physics advances with ``mj_step``
  at the model's time step; ``dt`` must be an integer multiple of it. The controller reads
  the simulated ``q`` every control step.

:func:`simulate` returns a :class:`RunLog`: preallocated arrays, one row a control step,
saved to CSV or npz with the run's settings as JSON; :func:`summarize` reduces it to the
figures ``diffik run`` prints.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .controller import Controller, ServoDriver
from .exceptions import InvalidInput, SimulationUnstable

MODES = ("kinematic", "actuated")


@dataclass
class RunLog:
    """Every control step of a run, as arrays (row ``k`` is step ``k``, time ``t[k]``).

    Attributes:
        t: (N,) time [s] at which the step read the state.
        q: (N, nq) the configuration read [rad].
        v: (N, nv) the command [rad/s].
        qvel: (N, nv) the measured joint velocity [rad/s] (the command, kinematic mode).
        ctrl: (N, nu) the controls sent (actuated mode; (N, 0) in kinematic mode).
        q_ref: (N, nu) the position references after the step (actuated mode).
        tip_position: (N, 3) the frame's world position [m].
        tip_quat: (N, 4) its orientation ``(w, x, y, z)``.
        target_position: (N, 3) the target [m] (NaN rows when no target was bound).
        target_quat: (N, 4) the target orientation (NaN when position-only).
        level_residuals: (N, L) each level's residual.
        active: (N, nlimits) whether each hard limit had a row active.
        solve_time: (N,) build + solve wall time [s].
        step_time: (N,) whole controller step wall time [s].
        backend: (N,) the backend that solved each step.
        fallback: (N,) the fallback used ("" for none).
        limit_names: the hard limits' names (columns of ``active``).
        metadata: the run's settings (scene, mode, solver, dt, ...), JSON-ready.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    q_ref: np.ndarray
    tip_position: np.ndarray
    tip_quat: np.ndarray
    target_position: np.ndarray
    target_quat: np.ndarray
    level_residuals: np.ndarray
    active: np.ndarray
    solve_time: np.ndarray
    step_time: np.ndarray
    backend: np.ndarray
    fallback: np.ndarray
    limit_names: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    ARRAYS = (
        "t q v qvel ctrl q_ref tip_position tip_quat target_position target_quat "
        "level_residuals active solve_time step_time backend fallback"
    ).split()

    @classmethod
    def empty(cls, n: int, nq: int, nv: int, nu: int, nlevels: int, limits: tuple[str, ...]):
        """Preallocated arrays for ``n`` steps."""
        z = np.zeros
        return cls(
            z(n), z((n, nq)), z((n, nv)), z((n, nv)), z((n, nu)), z((n, nu)),
            z((n, 3)), z((n, 4)), np.full((n, 3), np.nan), np.full((n, 4), np.nan),
            z((n, nlevels)), z((n, len(limits)), dtype=bool), z(n), z(n),
            np.full(n, "", dtype="U16"), np.full(n, "", dtype="U32"), limits,
        )  # fmt: skip

    @property
    def steps(self) -> int:
        """Number of control steps."""
        return int(self.t.size)

    @property
    def tip_error(self) -> np.ndarray:
        """(N,) distance from the frame to the target [m]."""
        return np.linalg.norm(self.tip_position - self.target_position, axis=1)

    @property
    def orientation_error(self) -> np.ndarray:
        """(N,) angle between frame and target orientations [rad] (NaN if position-only)."""
        dots = np.abs(np.sum(self.tip_quat * self.target_quat, axis=1))
        return 2.0 * np.arccos(np.clip(dots, 0.0, 1.0))

    def columns(self) -> dict[str, np.ndarray]:
        """The log as named 1-D columns (one per array column), for CSV."""
        out: dict[str, np.ndarray] = {}
        for name in self.ARRAYS:
            arr = getattr(self, name)
            if arr.ndim == 1:
                out[name] = arr
            else:
                for j in range(arr.shape[1]):
                    out[f"{name}_{j}"] = arr[:, j]
        return out

    def save(self, path: str | Path) -> Path:
        """Write ``.npz`` (arrays + ``metadata`` JSON) or ``.csv`` (``# {json}`` header).

        Raises:
            InvalidInput: another suffix.
        """
        path = Path(path)
        meta = json.dumps({**self.metadata, "limit_names": list(self.limit_names)})
        if path.suffix == ".npz":
            np.savez_compressed(path, metadata=np.array(meta), **self._arrays())
        elif path.suffix == ".csv":
            cols = self.columns()
            with path.open("w") as f:
                f.write(f"# {meta}\n")
                f.write(",".join(cols) + "\n")
                rows = zip(*[c.tolist() for c in cols.values()], strict=True)
                for row in rows:
                    f.write(",".join(_cell(x) for x in row) + "\n")
        else:
            raise InvalidInput(f"log file must end in .npz or .csv, got {str(path)!r}")
        return path

    def _arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in self.ARRAYS}

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        """Read a log written by :meth:`save` (``.npz``)."""
        path = Path(path)
        if path.suffix != ".npz":
            raise InvalidInput(f"RunLog.load reads .npz files, got {str(path)!r}")
        with np.load(path) as npz:
            meta = json.loads(str(npz["metadata"]))
            arrays = {name: npz[name] for name in cls.ARRAYS}
        names = tuple(meta.pop("limit_names", ()))
        return cls(**arrays, limit_names=names, metadata=meta)


def _cell(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, float):
        return repr(x)
    return str(x)


def control_substeps(model: mujoco.MjModel, dt: float) -> int:
    """``dt / timestep`` as an integer, or InvalidInput when ``dt`` is not a multiple."""
    h = float(model.opt.timestep)
    n = round(dt / h)
    if n < 1 or abs(n * h - dt) > 1e-9 * dt:
        raise InvalidInput(
            f"the control period dt = {dt!r} s must be an integer multiple of the model's "
            f"time step {h!r} s in the actuated mode"
        )
    return n


def simulate(
    controller: Controller,
    duration: float,
    mode: str = "kinematic",
    q0: np.ndarray | None = None,
    metadata: dict[str, Any] | None = None,
) -> RunLog:
    """Run ``controller`` for ``duration`` [s] in ``mode``; return the log.

    Args:
        controller: the controller (its model is simulated; its bound targets move).
        duration: simulated time [s]; ``ceil(duration / dt)`` control steps.
        mode: ``"kinematic"`` or ``"actuated"``.
        q0: (nq,) start configuration; default the model's ``qpos0``.
        metadata: settings stored with the log (JSON-ready).

    Raises:
        InvalidInput: bad mode, duration, q0, or ``dt`` not a multiple of the time step.
        UnsupportedActuator: actuated mode on actuators it cannot drive.
        SimulationUnstable: MuJoCo flagged a diverging simulation.
    """
    model, dt = controller.model, controller.dt
    if mode not in MODES:
        raise InvalidInput(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise InvalidInput(f"duration must be positive and finite [s], got {duration!r}")
    data = mujoco.MjData(model)
    if q0 is not None:
        q = np.asarray(q0, dtype=float)
        if q.shape != (model.nq,) or not np.all(np.isfinite(q)):
            raise InvalidInput(f"q0 must be {model.nq} finite numbers, got {q0!r}")
        data.qpos[:] = q
    mujoco.mj_forward(model, data)
    actuated = mode == "actuated"
    driver = ServoDriver(model) if actuated else None
    substeps = control_substeps(model, dt) if actuated else 0
    if driver is not None:
        driver.reset(data)
    n = max(1, math.ceil(duration / dt - 1e-9))
    nu = model.nu if actuated else 0
    log = RunLog.empty(n, model.nq, model.nv, nu, len(controller.levels), controller.limit_names)
    index = {name: j for j, name in enumerate(controller.limit_names)}
    for k in range(n):
        t = k * dt
        rec = controller.step(data, t)
        log.t[k], log.q[k], log.v[k] = t, rec.q, rec.v
        log.tip_position[k], log.tip_quat[k] = rec.tip_position, rec.tip_quat
        if rec.target is not None:
            log.target_position[k] = rec.target.position
            if rec.target.orientation is not None:
                mujoco.mju_mat2Quat(log.target_quat[k], rec.target.orientation.ravel())
        log.level_residuals[k] = rec.level_residuals
        for name in rec.active_limits:
            log.active[k, index[name]] = True
        log.solve_time[k], log.step_time[k] = rec.solve_time, rec.step_time
        log.backend[k], log.fallback[k] = rec.backend, rec.fallback or ""
        if driver is None:
            log.qvel[k] = rec.v
            mujoco.mj_integratePos(model, data.qpos, rec.v, dt)
            data.qvel[:] = rec.v
            data.time = t + dt
            continue
        log.qvel[k] = data.qvel
        data.ctrl[:] = log.ctrl[k] = driver.command(rec.v, dt)
        log.q_ref[k] = driver.q_ref
        for _ in range(substeps):
            mujoco.mj_step(model, data)
        if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
            raise SimulationUnstable(
                f"MuJoCo reported a diverging simulation at t = {t:.4f} s "
                f"(mode {mode!r}, dt = {dt} s): check the servo gains and time step"
            )
    log.metadata = {"mode": mode, "dt": dt, "solver": controller.solver, **(metadata or {})}
    return log
