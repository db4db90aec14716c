r"""The log of a simulated run, and the figures a run is judged by.

:class:`RunLog` holds every control step as preallocated arrays (row ``k`` is step ``k``)
and saves them to ``.npz`` or ``.csv`` with the run's settings as JSON metadata.
:func:`summarize` reduces a log to a :class:`RunSummary`: final tip error, whether and
when the run converged, each level's final residual, the largest limit violations, and
the controller's step times.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..exceptions import InvalidInput
from ..scenes import joint_vmax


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

    @classmethod
    def bytes_per_step(
        cls, nq: int, nv: int, nu: int, nlevels: int, limits: tuple[str, ...]
    ) -> int:
        """The memory [bytes] one step of :meth:`empty`'s arrays takes."""
        one = cls.empty(1, nq, nv, nu, nlevels, limits)
        return sum(getattr(one, name).nbytes for name in cls.ARRAYS)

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
        """(N,) angle between frame and target orientations [rad] (NaN if position-only).

        ``2 atan2(|v|, |w|)`` of the relative quaternion ``(w, v) = conj(q_ref) q``,
        accurate near zero (``arccos`` of the dot product loses half the digits).
        """
        w0, v0 = self.target_quat[:, :1], self.target_quat[:, 1:]
        w1, v1 = self.tip_quat[:, :1], self.tip_quat[:, 1:]
        w = np.abs(np.sum(self.target_quat * self.tip_quat, axis=1))
        vec = w0 * v1 - w1 * v0 - np.cross(v0, v1)
        return 2.0 * np.arctan2(np.linalg.norm(vec, axis=1), w)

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
            arrays: dict[str, Any] = {"metadata": np.array(meta), **self._arrays()}
            np.savez_compressed(path, **arrays)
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
        """Read a log written by :meth:`save` (``.npz``).

        Raises:
            FileNotFoundError: no such file. InvalidInput: not an ``.npz`` path, or a file
                that is not a log :meth:`save` wrote.
        """
        path = Path(path)
        if path.suffix != ".npz":
            raise InvalidInput(f"RunLog.load reads .npz files, got {str(path)!r}")
        try:
            with np.load(path) as npz:
                meta = json.loads(str(npz["metadata"]))
                arrays = {name: npz[name] for name in cls.ARRAYS}
        except FileNotFoundError:
            raise
        except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
            raise InvalidInput(
                f"{str(path)!r} is not a run log written by RunLog.save "
                f"({type(exc).__name__}: {str(exc)[:120]})"
            ) from None
        names = tuple(meta.pop("limit_names", ()))
        return cls(**arrays, limit_names=names, metadata=meta)


def _cell(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, float):
        return repr(x)
    return str(x)


#: Convergence defaults: the seed's stopping tolerance 1e-3 on the tip error [m] (and
#: [rad] on the orientation), the command below 1e-3 rad/s (fixed targets), held 0.1 s.
CONVERGE_TOL = 1e-3
CONVERGE_VTOL = 1e-3
CONVERGE_HOLD = 0.1


@dataclass(frozen=True)
class RunSummary:
    """What :func:`summarize` reports about a run.

    Attributes:
        steps: control steps; duration: simulated time [s].
        final_error: tip-to-target distance at the last step [m] (None without target).
        final_orientation_error: angle to the target orientation [rad] (None if none).
        converged: the criterion held from ``time_to_converge`` to the end, for at
            least ``hold`` seconds.
        time_to_converge: first time after which it always held [s], or None.
        level_residuals: each level's residual at the last step.
        limit_violations: largest excess over the run: ``joint_range`` (measured q
            outside its range [rad]), ``velocity`` (command above vmax [rad/s]), and in the
            actuated mode ``ctrl_range`` (position references outside the range [rad])
            and ``measured_velocity`` (simulated qvel above vmax; not a hard limit).
        max_limit_violation: the largest of the hard ones (all but measured_velocity).
        step_time_us: ``median`` and ``p99`` controller step wall time [us].
        controller_time: total controller wall time [s].
        backend, solver: how the steps were solved; fallbacks: steps that used one.
        criterion: the tolerances used.
    """

    steps: int
    duration: float
    final_error: float | None
    final_orientation_error: float | None
    converged: bool
    time_to_converge: float | None
    level_residuals: tuple[float, ...]
    limit_violations: dict[str, float]
    max_limit_violation: float
    step_time_us: dict[str, float]
    controller_time: float
    backend: str
    solver: str
    fallbacks: int
    criterion: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the ``diffik run --json`` object)."""
        out = dict(self.__dict__)
        out["level_residuals"] = list(self.level_residuals)
        return out


def summarize(
    log: RunLog,
    model: mujoco.MjModel,
    tol: float = CONVERGE_TOL,
    vtol: float = CONVERGE_VTOL,
    hold: float = CONVERGE_HOLD,
    moving: bool | None = None,
    errors: np.ndarray | None = None,
    vmax: np.ndarray | None = None,
) -> RunSummary:
    """Reduce a log to the run's figures.

    Converged at ``t_c`` when, for every step from ``t_c`` on, the tip error is below
    ``tol`` [m], the orientation error (pose targets) below ``tol`` [rad], every column of
    ``errors`` below ``tol``, and, unless the target moves, ``|v|_inf < vtol`` [rad/s];
    and the run lasted ``hold`` [s] past ``t_c``. ``moving`` defaults to whether the
    target position changed during the run.

    Args:
        errors: (N, m) further errors [m or rad] that must also fall below ``tol`` (the
            other goals of a stack), or None.
        vmax: (nv,) velocity limits [rad/s] (inf: none) for the velocity violation;
            default the scene's ``diffik_vmax``.
    """
    if log.steps == 0:
        raise InvalidInput("the log has no steps")
    if log.q.shape[1] != model.nq or log.v.shape[1] != model.nv:
        raise InvalidInput(
            f"the log was recorded on a model with nq = {log.q.shape[1]}, nv = {log.v.shape[1]}: "
            f"expected the model given (nq = {model.nq}, nv = {model.nv})"
        )
    for name, value in (("tol", tol), ("vtol", vtol), ("hold", hold)):
        if not (np.isfinite(value) and value > 0):
            raise InvalidInput(f"{name} must be positive and finite, got {value!r}")
    dt = float(log.metadata.get("dt", log.t[1] - log.t[0] if log.steps > 1 else 1.0))
    has_target = bool(np.all(np.isfinite(log.target_position)))
    has_rot = bool(np.all(np.isfinite(log.target_quat)))
    if moving is None:
        moving = has_target and bool(np.ptp(log.target_position, axis=0).max() > 0)
    ok = np.ones(log.steps, dtype=bool)
    err = log.tip_error if has_target else None
    rot = log.orientation_error if has_rot else None
    if err is not None:
        ok &= err < tol
    if rot is not None:
        ok &= rot < tol
    if errors is not None:
        extra = np.asarray(errors, dtype=float).reshape(log.steps, -1)
        ok &= np.all(extra < tol, axis=1)
    if not moving:
        ok &= np.abs(log.v).max(axis=1) < vtol
    bad = np.flatnonzero(~ok)
    start = 0 if bad.size == 0 else int(bad[-1]) + 1
    t_end = float(log.t[-1]) + dt
    t_c = float(log.t[start]) if start < log.steps else None
    converged = has_target and t_c is not None and t_end - t_c >= hold - 1e-12
    violations = limit_violations(log, model, vmax)
    hard = [v for k, v in violations.items() if k != "measured_velocity"]
    us = log.step_time * 1e6
    return RunSummary(
        steps=log.steps,
        duration=t_end,
        final_error=None if err is None else float(err[-1]),
        final_orientation_error=None if rot is None else float(rot[-1]),
        converged=bool(converged),
        time_to_converge=t_c if converged else None,
        level_residuals=tuple(float(x) for x in log.level_residuals[-1]),
        limit_violations=violations,
        max_limit_violation=max(hard),
        step_time_us={"median": float(np.median(us)), "p99": float(np.percentile(us, 99))},
        controller_time=float(log.step_time.sum()),
        backend="+".join(sorted(set(log.backend.tolist()))),
        solver=str(log.metadata.get("solver", "")),
        fallbacks=int(np.count_nonzero(log.fallback != "")),
        criterion={"tol": tol, "vtol": vtol, "hold": hold, "moving": float(moving)},
    )


def limit_violations(
    log: RunLog, model: mujoco.MjModel, vmax: np.ndarray | None = None
) -> dict[str, float]:
    """Largest excess of each limit over the run (0 when always respected).

    ``vmax`` (nv,) [rad/s] (inf where unlimited) defaults to :func:`joint_vmax`.
    """
    limited = model.jnt_limited.astype(bool)
    qadr = model.jnt_qposadr[limited]
    lo, hi = model.jnt_range[limited, 0], model.jnt_range[limited, 1]
    q = log.q[:, qadr]
    out = {"joint_range": float(max(0.0, np.max(q - hi, initial=0), np.max(lo - q, initial=0)))}
    vmax = joint_vmax(model) if vmax is None else np.asarray(vmax, dtype=float)
    out["velocity"] = 0.0 if vmax is None else float(max(0.0, (np.abs(log.v) - vmax).max()))
    if log.ctrl.shape[1]:
        ref = log.q_ref
        lo_u, hi_u = _actuator_ranges(model)
        out["ctrl_range"] = float(max(0.0, np.max(ref - hi_u), np.max(lo_u - ref)))
        if vmax is not None:
            out["measured_velocity"] = float(max(0.0, (np.abs(log.qvel) - vmax).max()))
    return out


def velocity_bounds(limits: Any, nv: int) -> np.ndarray | None:
    """(nv,) the tightest ``mink.VelocityLimit`` bound per dof [rad/s] (inf where none),
    or None when ``limits`` holds no velocity limit."""
    import mink

    vmax = np.full(nv, np.inf)
    found = False
    for limit in limits:
        if isinstance(limit, mink.VelocityLimit) and limit.projection_matrix is not None:
            idx = np.asarray(limit.indices, dtype=int)
            vmax[idx] = np.minimum(vmax[idx], np.asarray(limit.limit, dtype=float))
            found = True
    return vmax if found else None


def _actuator_ranges(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    jnt = model.actuator_trnid[:, 0]
    lo = np.where(model.jnt_limited[jnt], model.jnt_range[jnt, 0], -np.inf)
    hi = np.where(model.jnt_limited[jnt], model.jnt_range[jnt, 1], np.inf)
    return lo, hi
