r"""The MuJoCo loop: run a :class:`~diffik.loop.controller.Controller` for a while, log it.

Two modes, one control step every ``dt = controller.dt`` [s]:

- ``"kinematic"``: ``q`` is integrated exactly with the command,
  ``q <- q (+) v dt`` (``mj_integratePos``; forward kinematics runs when the controller
  reads ``q`` back). No dynamics: the limits the controller imposes hold exactly.
- ``"actuated"``: the controller drives the scene's servos (:class:`ServoDriver`) and
  the physics advances with ``mj_step`` at the model's time step; ``dt`` must be an
  integer multiple of it. The controller reads the simulated ``q`` every control step.

:func:`simulate` returns a :class:`~diffik.loop.run_log.RunLog`: preallocated arrays, one row
a control step, saved to CSV or npz with the run's settings as JSON.
"""

from __future__ import annotations

import math
import os
from typing import Any

import mujoco
import numpy as np

from ..exceptions import InvalidInput, SimulationUnstable, UnsupportedActuator
from .controller import Controller
from .run_log import RunLog

MODES = ("kinematic", "actuated")
#: A start may exceed a joint range by this much [rad or m] (round-off of a saved state).
RANGE_TOL = 1e-6


_POSITION, _VELOCITY = "position", "velocity"
_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


class ServoDriver:
    r"""Turns the controller's velocity into controls for the scene's joint servos.

    The kind of each actuator is read from its gain and bias (MuJoCo's
    ``force = gain * ctrl + bias_0 + bias_1 * length + bias_2 * velocity``):

    - position servo (``<position kp kv>``: gain ``kp``, bias ``(0, -kp, -kv)``): it is fed
      a reference ``q_ref`` integrated from the command, ``q_ref += v dt`` (clipped to the
      joint range), plus the velocity feed-forward ``(kv + d) / kp * v`` that cancels the
      servo's and the joint's damping ``d`` at the commanded speed. With the joint
      damping, the torque on the joint is then

      .. math:: \tau = k_p (q_{ref} - q) + (k_v + d)(v - \dot q),

      a PD servo that tracks both ``q_ref`` and ``v``: on a ramp it has no lag from the
      damping, only from inertia, and at rest ``q = q_ref`` exactly (no gravity in the
      joint's axis, or gravity compensated).
    - velocity servo (``<velocity kv>``: gain ``kv``, bias ``(0, 0, -kv)``): fed ``v``.

    A gear ``g`` scales lengths: the controls are ``g q_cmd`` and ``g v``.

    Every actuator must act on one hinge or slide joint; each joint at most one actuator.

    Raises:
        UnsupportedActuator: another kind of actuator (motor, tendon, site, ...).
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        nu = model.nu
        if nu == 0:
            raise UnsupportedActuator(
                "the actuated mode needs actuators: the model declares none "
                "(use the kinematic mode, or add position or velocity servos)"
            )
        self.kinds: list[str] = []
        self.dof = np.zeros(nu, dtype=int)
        self.qadr = np.zeros(nu, dtype=int)
        self.gear = np.ones(nu)
        self.lead = np.zeros(nu)
        self.lower = np.full(nu, -np.inf)
        self.upper = np.full(nu, np.inf)
        for i in range(nu):
            name = model.actuator(i).name or str(i)
            kind = self._kind(i, name)
            jnt = int(model.actuator_trnid[i, 0])
            gear = float(model.actuator_gear[i, 0])
            self.kinds.append(kind)
            self.dof[i], self.qadr[i], self.gear[i] = (
                model.jnt_dofadr[jnt],
                model.jnt_qposadr[jnt],
                gear,
            )
            if model.jnt_limited[jnt]:
                self.lower[i], self.upper[i] = model.jnt_range[jnt]
            if kind == _POSITION:
                kp, kv = float(model.actuator_gainprm[i, 0]), -float(model.actuator_biasprm[i, 2])
                damping = float(model.dof_damping[self.dof[i]])
                self.lead[i] = (kv * gear**2 + damping) / (kp * gear**2)
        self.is_position = np.array([k == _POSITION for k in self.kinds])
        # Control-range clipping, fixed per model: computed once, not every command.
        self.ctrl_limited = model.actuator_ctrllimited.astype(bool)
        self.ctrl_lower = model.actuator_ctrlrange[self.ctrl_limited, 0].copy()
        self.ctrl_upper = model.actuator_ctrlrange[self.ctrl_limited, 1].copy()
        if len(set(self.dof.tolist())) != nu:
            raise UnsupportedActuator("each joint may be driven by one actuator only")
        self.q_ref = np.zeros(nu)

    def _kind(self, i: int, name: str) -> str:
        m = self.model
        if int(m.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            raise UnsupportedActuator(f"actuator {name!r} does not act on a joint")
        jnt = int(m.actuator_trnid[i, 0])
        if int(m.jnt_type[jnt]) not in _JOINTS:
            raise UnsupportedActuator(f"actuator {name!r} drives a joint that is not hinge/slide")
        gain, bias = m.actuator_gainprm[i, :3], m.actuator_biasprm[i, :3]
        fixed = int(m.actuator_gaintype[i]) == int(mujoco.mjtGain.mjGAIN_FIXED)
        affine = int(m.actuator_biastype[i]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
        if fixed and affine and int(m.actuator_dyntype[i]) == int(mujoco.mjtDyn.mjDYN_NONE):
            if gain[0] > 0 and np.isclose(bias[1], -gain[0]) and bias[0] == 0 and bias[2] <= 0:
                return _POSITION
            if gain[0] > 0 and bias[0] == 0 and bias[1] == 0 and np.isclose(bias[2], -gain[0]):
                return _VELOCITY
        raise UnsupportedActuator(
            f"actuator {name!r} is neither a position servo (gain kp, bias 0, -kp, -kv) nor "
            f"a velocity servo (gain kv, bias 0, 0, -kv): gain {gain.tolist()}, "
            f"bias {bias.tolist()}"
        )

    def reset(self, data: mujoco.MjData) -> None:
        """Start the position references at the measured joint positions."""
        self.q_ref = np.clip(data.qpos[self.qadr], self.lower, self.upper)

    def command(self, v: np.ndarray, dt: float) -> np.ndarray:
        """The controls (nu,) for a command ``v`` (nv,) [rad/s] held for ``dt`` [s]."""
        vel = v[self.dof]
        self.q_ref = np.clip(self.q_ref + vel * dt, self.lower, self.upper)
        q_cmd = np.clip(self.q_ref + self.lead * vel, self.lower, self.upper)
        ctrl = self.gear * np.where(self.is_position, q_cmd, vel)
        if self.ctrl_lower.size:
            limited = self.ctrl_limited
            ctrl[limited] = np.clip(ctrl[limited], self.ctrl_lower, self.ctrl_upper)
        return ctrl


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


def check_in_range(
    model: mujoco.MjModel,
    q: np.ndarray,
    name: str,
    hint: str = "pass allow_outside_range=True to let the controller bring it back",
) -> None:
    """InvalidInput naming the first limited hinge/slide joint of ``q`` outside its range."""
    for j in range(model.njnt):
        if not model.jnt_limited[j] or int(model.jnt_type[j]) not in _JOINTS:
            continue
        lo, hi = model.jnt_range[j]
        value = float(q[model.jnt_qposadr[j]])
        if not lo - RANGE_TOL <= value <= hi + RANGE_TOL:
            joint = model.joint(j).name or str(j)
            raise InvalidInput(
                f"{name}: joint {joint!r} = {value:.6g} is outside its range "
                f"[{lo:.6g}, {hi:.6g}]; expected a start inside the joint ranges (or {hint})"
            )


#: The largest share of the machine's memory a run's log may take (:func:`simulate`
#: preallocates it: a duration of 1e9 s at dt = 0.01 asked numpy for 745 GiB).
MAX_LOG_SHARE = 0.5


def _empty_log(
    n: int, duration: float, dt: float, nq: int, nv: int, nu: int, controller: Controller
) -> RunLog:
    """The preallocated log of ``n`` steps, or InvalidInput when it would not fit in
    :data:`MAX_LOG_SHARE` of the machine's memory (or numpy cannot allocate it)."""
    nlevels, names = len(controller.levels), controller.limit_names
    need = n * RunLog.bytes_per_step(nq, nv, nu, nlevels, names)
    total = _physical_memory()
    message = (
        f"duration / dt = {duration:g} / {dt:g} s = {n} control steps: their log would take "
        f"{need / 2**30:.3g} GiB"
    )
    if total is not None and need > MAX_LOG_SHARE * total:
        raise InvalidInput(
            f"{message}, more than {MAX_LOG_SHARE:g} of this machine's {total / 2**30:.3g} GiB: "
            "expected a shorter duration or a longer dt"
        )
    try:
        return RunLog.empty(n, nq, nv, nu, nlevels, names)
    except MemoryError:
        raise InvalidInput(f"{message}, more than numpy could allocate") from None


def _physical_memory() -> int | None:
    """The machine's physical memory [bytes], or None where the platform does not say."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def simulate(
    controller: Controller,
    duration: float,
    mode: str = "kinematic",
    q0: np.ndarray | None = None,
    metadata: dict[str, Any] | None = None,
    allow_outside_range: bool = False,
) -> RunLog:
    """Run ``controller`` for ``duration`` [s] in ``mode``; return the log.

    Args:
        controller: the controller (its model is simulated; its bound targets move).
        duration: simulated time [s]; ``ceil(duration / dt)`` control steps.
        mode: ``"kinematic"`` or ``"actuated"``.
        q0: (nq,) start configuration; default the model's ``qpos0``.
        metadata: settings stored with the log (JSON-ready).
        allow_outside_range: accept a ``q0`` outside the joint ranges (beyond
            :data:`RANGE_TOL`); the controller then brings the joints back at the speed
            the velocity limits allow (:mod:`diffik.hqp.range_recovery`). Off by default: such
            a start is usually a mistake (degrees for radians, a wrong joint order).

    Raises:
        InvalidInput: bad mode, duration, q0 (shape, finiteness, outside the joint ranges),
            ``dt`` not a multiple of the time step, or a run whose log would not fit in
            memory (:data:`MAX_LOG_SHARE`).
        UnsupportedActuator: actuated mode on actuators it cannot drive.
        SimulationUnstable: MuJoCo flagged a diverging simulation.
    """
    if not isinstance(controller, Controller):
        raise InvalidInput(f"controller must be a diffik.Controller, got {controller!r}")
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
        if not allow_outside_range:
            check_in_range(model, q, "q0")
        data.qpos[:] = q
    mujoco.mj_forward(model, data)
    actuated = mode == "actuated"
    driver = ServoDriver(model) if actuated else None
    substeps = control_substeps(model, dt) if actuated else 0
    if driver is not None:
        driver.reset(data)
    controller.reset()
    n = max(1, math.ceil(duration / dt - 1e-9))
    nu = model.nu if actuated else 0
    log = _empty_log(n, duration, dt, model.nq, model.nv, nu, controller)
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
