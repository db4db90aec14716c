r"""The equality tasks diffik adds to mink's: an end-effector velocity task, a joint target.

Both follow mink's convention (and derive from ``mink.Task``, so they also work in
``mink.solve_ik`` as weighted costs): a task with error ``e(q)`` (k,), Jacobian ``J(q)``
(k, nv), gain ``a`` and row weights ``W = diag(cost)`` asks for

.. math::

    W J \Delta q = W (f - a e)

where ``f`` is the task's feed-forward (``compute_feedforward``; zero for mink's tasks).
Gains follow mink: ``a`` in [0, 1], 1 being dead-beat. ``mink.solve_ik`` knows no
feed-forward: there a :class:`VelocityTask` acts as a pure position task.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput, TargetNotSet, UnsupportedJoint
from ..validate import check_cost, check_gain, check_vector, is_numeric
from .frames import FrameRef, as_slice, check_rotation, parse_axes, so3_ljacinv

_SUPPORTED_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


class VelocityTask(mink.Task):
    r"""End-effector task in world coordinates: feed-forward velocity plus pose feedback.

    The full error has six rows, all in the world frame:

    .. math::

        e = \begin{bmatrix} p - p_{ref} \\ \log(R R_{ref}^T) \end{bmatrix}
        \quad [m; rad]

    with ``p`` (3,) the frame's world position and ``R`` its world rotation;
    ``log(R R_ref^T)`` is the world-frame rotation vector taking ``R_ref`` to ``R``.
    ``axes`` selects rows (``"xy"`` for a planar arm, ``"pose"`` for all six).

    **Clamp.** With ``max_move``, the selected position rows are scaled to norm
    ``max_move`` [m] when longer (the seed's step clamp ``dx -> dx * max_move / |dx|``).

    **Jacobian.** ``J = [J_p; J_l^{-1}(phi) J_w]`` (selected rows), ``J_p``, ``J_w``
    MuJoCo's world-aligned position and angular Jacobians, ``J_l^{-1}`` the inverse left
    Jacobian of SO(3) at ``phi = log(R R_ref^T)``: the exact derivative of the unclamped
    error (``de = J dq``, checked by finite differences). The clamp scales the error only,
    as in the seed (``dq = a J^+ clamp(dx)``): it limits the step, not the direction.

    **Feed-forward.** ``compute_feedforward(configuration, dt) = dt * xdot_ref`` (selected
    rows), ``xdot_ref = [v; omega]`` (6,) a world twist [m/s; rad/s]. The level rows are
    ``J dq = dt xdot_ref - a e``.

    Args:
        frame_name: the site, body or geom name.
        frame_type: ``"site"``, ``"body"`` or ``"geom"``.
        axes: rows to keep, e.g. ``"xy"``, ``"xyz"``, ``"x y rz"``, ``"pose"``.
        gain: feedback gain ``a`` in [0, 1] (mink's convention; 0 = feed-forward only).
        cost: row weights, a scalar or one per selected row, non-negative.
        max_move: clamp of the position error norm [m], positive, or None.
    """

    def __init__(
        self,
        frame_name: str,
        frame_type: str = "site",
        axes: str = "xy",
        gain: float = 1.0,
        cost: float | Sequence[float] | np.ndarray = 1.0,
        max_move: float | None = None,
    ):
        self.frame = FrameRef(frame_name, frame_type)
        self.frame_name, self.frame_type, self.axes = frame_name, frame_type, axes
        self.rows = parse_axes(axes)
        k = self.rows.size
        self.k = k
        if max_move is not None and not (
            isinstance(max_move, (int, float, np.floating))
            and np.isfinite(max_move)
            and max_move > 0
        ):
            raise InvalidInput(
                f"max_move must be positive and finite [m] or None, got {max_move!r}"
            )
        self.max_move = None if max_move is None else float(max_move)
        super().__init__(
            cost=check_cost(cost, k, f"one per axis of {axes!r}"), gain=check_gain(gain)
        )
        # Where the position / orientation rows go in the output, and which of x, y, z.
        # (Slices where the rows are consecutive: cheaper than index arrays every step.)
        is_pos = self.rows < 3
        self._rows = as_slice(self.rows)
        self._pos_out = as_slice(np.flatnonzero(is_pos))
        self._pos_sel = as_slice(self.rows[is_pos])
        self._rot_out = as_slice(np.flatnonzero(~is_pos))
        self._rot_sel = as_slice(self.rows[~is_pos] - 3)
        self._has_pos = bool(np.any(is_pos))
        self._n_pos = int(np.count_nonzero(is_pos))
        self._has_rot = not bool(np.all(is_pos))
        self._p_ref: np.ndarray | None = None
        self._r_ref: np.ndarray | None = None
        self._quat, self._quat_err, self._quat_ref_conj = np.zeros(4), np.zeros(4), np.zeros(4)
        self._phi_buf = np.zeros(3)
        # compute_error and compute_jacobian both need phi: computed once per frame pose
        # (the key is the bytes of R; set_target(orientation=...) clears it).
        self._phi_key: bytes | None = None
        self._ljinv, self._jrot = np.zeros((3, 3)), np.zeros((3, 0))
        self._velocity = np.zeros(6)
        self._ff = np.zeros(k)

    # Targets. --------------------------------------------------------------------------

    def set_target(
        self,
        position: Sequence[float] | np.ndarray | None = None,
        orientation: np.ndarray | mink.SO3 | None = None,
        velocity: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """Set the reference.

        Args:
            position: ``p_ref`` (3,) [m]; None keeps the current one.
            orientation: ``R_ref`` as a (3, 3) rotation matrix or a ``mink.SO3``; None
                keeps the current one.
            velocity: ``xdot_ref`` (6,) world twist ``[v; omega]`` [m/s; rad/s] for this
                step; None means zero (a velocity reference is never silently reused).
        """
        if position is not None:
            self._p_ref = check_vector(position, "position", 3)
        if orientation is not None:
            self._r_ref = check_rotation(orientation)
            mujoco.mju_mat2Quat(self._quat_ref_conj, self._r_ref.ravel())
            mujoco.mju_negQuat(self._quat_ref_conj, self._quat_ref_conj.copy())
            self._phi_key = None
        self._velocity = np.zeros(6) if velocity is None else check_vector(velocity, "velocity", 6)
        self._ff = self._velocity[self.rows]

    def set_target_from_configuration(self, configuration: mink.Configuration) -> None:
        """Hold the frame's current pose: ``p_ref = p(q)``, ``R_ref = R(q)``, zero velocity."""
        self.set_target(
            position=np.array(self.frame.position(configuration)),
            orientation=np.array(self.frame.rotation(configuration)),
        )

    @property
    def target_position(self) -> np.ndarray | None:
        """``p_ref`` (3,) [m], or None before it is set."""
        return None if self._p_ref is None else self._p_ref.copy()

    @property
    def target_orientation(self) -> np.ndarray | None:
        """``R_ref`` (3, 3), or None before it is set."""
        return None if self._r_ref is None else self._r_ref.copy()

    @property
    def target_velocity(self) -> np.ndarray:
        """``xdot_ref`` (6,) [m/s; rad/s] (zeros when none was given)."""
        return self._velocity.copy()

    # Task interface. -------------------------------------------------------------------

    def _phi(self, configuration: mink.Configuration) -> np.ndarray:
        """``log(R R_ref^T)`` (3,) [rad] through quaternions (into a buffer).

        Cached on the exact bytes of ``R``: the error and the Jacobian of one step share it.
        """
        if self._r_ref is None:
            raise TargetNotSet(self._missing("orientation"))
        xmat = self.frame.xmat(configuration)
        key = xmat.tobytes()
        if key == self._phi_key:
            return self._phi_buf
        mujoco.mju_mat2Quat(self._quat, xmat)
        mujoco.mju_mulQuat(self._quat_err, self._quat, self._quat_ref_conj)
        mujoco.mju_quat2Vel(self._phi_buf, self._quat_err, 1.0)
        self._phi_key = key
        return self._phi_buf

    def _missing(self, what: str) -> str:
        return (
            f"VelocityTask({self.frame_name!r}, axes={self.axes!r}) has no {what} target: "
            f"call set_target({what}=...) or set_target_from_configuration(...) first"
        )

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """The selected rows of ``[p - p_ref; log(R R_ref^T)]`` (k,) [m; rad], the position
        part clamped to norm ``max_move``."""
        e = np.empty(self.k)
        if self._has_pos:
            if self._p_ref is None:
                raise TargetNotSet(self._missing("position"))
            sel, out = self._pos_sel, self._pos_out
            # Straight into e when the position rows are consecutive (no temporaries).
            ep = e[out] if type(out) is slice else np.empty(self._n_pos)
            np.subtract(self.frame.position(configuration)[sel], self._p_ref[sel], out=ep)
            if self.max_move is not None:
                norm = math.sqrt(float(ep @ ep))
                if norm > self.max_move:
                    ep *= self.max_move / norm
            if type(out) is not slice:
                e[out] = ep
        if self._has_rot:
            e[self._rot_out] = self._phi(configuration)[self._rot_sel]
        return e

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``d e / d q`` of the unclamped error (k, nv): rows of ``[J_p; J_l^-1(phi) J_w]``."""
        jac = self.frame.jacobian(configuration)
        out = np.array(jac[self._rows])
        if self._has_rot:
            if self._jrot.shape[1] != jac.shape[1]:
                self._jrot = np.empty((3, jac.shape[1]))
            so3_ljacinv(self._phi(configuration), self._ljinv)
            mujoco.mju_mulMatMat(self._jrot, self._ljinv, jac[3:])
            out[self._rot_out] = self._jrot[self._rot_sel]
        return out

    def compute_feedforward(self, configuration: mink.Configuration, dt: float) -> np.ndarray:
        """``dt * xdot_ref`` on the selected rows (k,) [m; rad]."""
        del configuration  # The reference does not depend on q.
        if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
            raise InvalidInput(f"dt must be positive and finite [s], got {dt!r}")
        return dt * self._ff

    def __repr__(self) -> str:
        return (
            f"VelocityTask({self.frame_name!r}, frame_type={self.frame_type!r}, "
            f"axes={self.axes!r}, gain={self.gain}, max_move={self.max_move})"
        )


class JointTargetTask(mink.Task):
    r"""The seed's secondary task: joints toward ``q_des`` under a 0/1 mask ``M``.

    Two formulations (DESIGN.md), both with ``e = q - q_des`` on hinge and slide joints:

    - ``"seed"``: nv rows, ``J = I``, ``e = M (q - q_des)``. The level asks
      ``dq = a M (q_des - q)``: the masked joints toward their targets, the unmasked ones
      for zero velocity (the seed's ``P (M e_q)``). ``J`` is the derivative of ``e`` on the
      masked rows only; on the others it is the zero-velocity request, by design.
    - ``"masked"``: only the masked rows, ``J = I[M]``, ``e = (q - q_des)[M]`` ("track only
      the masked joints", the unmasked ones free); ``J`` is the exact derivative of ``e``.

    Args:
        model: the MuJoCo model (hinge and slide joints only, so nq = nv).
        q_des: joint targets (nq,) [rad or m].
        mask: (nv,) 0/1 or booleans; default all ones.
        gain: ``a`` in [0, 1] (mink's convention).
        cost: row weights, a scalar or (nv,) (one per joint; the masked formulation keeps
            the masked joints' entries).
        formulation: ``"seed"`` or ``"masked"``.
    """

    FORMULATIONS = ("seed", "masked")

    def __init__(
        self,
        model: mujoco.MjModel,
        q_des: Sequence[float] | np.ndarray,
        mask: Sequence[float] | np.ndarray | None = None,
        gain: float = 1.0,
        cost: float | Sequence[float] | np.ndarray = 1.0,
        formulation: str = "seed",
    ):
        for j in range(model.njnt):
            if int(model.jnt_type[j]) not in _SUPPORTED_JOINTS:
                kind = mujoco.mjtJoint(model.jnt_type[j]).name.removeprefix("mjJNT_").lower()
                raise UnsupportedJoint(
                    f"JointTargetTask supports hinge and slide joints only: joint "
                    f"{model.joint(j).name or j!r} is a {kind} joint"
                )
        if formulation not in self.FORMULATIONS:
            raise InvalidInput(
                f"formulation must be one of {', '.join(map(repr, self.FORMULATIONS))}, "
                f"got {formulation!r}"
            )
        self.model = model
        self.nv = model.nv
        self.formulation = formulation
        self._cost_full = check_cost(cost, model.nv, "one per joint")
        self._eye = np.eye(model.nv)
        super().__init__(cost=self._cost_full, gain=check_gain(gain))
        self.mask = np.ones(model.nv)
        self.set_target(q_des, np.ones(model.nv) if mask is None else mask)

    def set_target(
        self,
        q_des: Sequence[float] | np.ndarray,
        mask: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """New targets ``q_des`` (nq,) and optionally a new mask (nv,); None keeps the mask."""
        self.q_des = check_vector(q_des, "q_des", self.model.nq)
        if mask is not None:
            m = np.asarray(mask, dtype=float) if is_numeric(mask) else None
            if m is None or m.shape != (self.nv,) or not np.all((m == 0.0) | (m == 1.0)):
                raise InvalidInput(
                    f"mask must be {self.nv} values, each 0 or 1 (or booleans), got {mask!r}"
                )
            self.mask = np.array(m)
        self.indices = np.flatnonzero(self.mask)
        if self.formulation == "seed":
            jac, self.cost = self._eye, self._cost_full
        else:
            jac, self.cost = self._eye[self.indices], self._cost_full[self.indices]
        self._jac = np.array(jac)
        self._jac.setflags(write=False)

    def _q(self, configuration: mink.Configuration) -> np.ndarray:
        """``q`` (nq,), a view of ``MjData.qpos`` (``configuration.q`` copies it); never written."""
        q = configuration.data.qpos
        if q.shape != (self.model.nq,):
            raise InvalidInput(
                f"JointTargetTask was built for a model with nq = {self.model.nq}, "
                f"got a configuration with q of shape {q.shape}"
            )
        return q

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """``M (q - q_des)`` (nv,) for "seed", ``(q - q_des)[M]`` (k,) for "masked"."""
        diff = self._q(configuration) - self.q_des
        if self.formulation == "seed":
            diff *= self.mask
            return diff
        return diff[self.indices]

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``I`` (nv, nv) for "seed", ``I[M]`` (k, nv) for "masked" (read-only)."""
        self._q(configuration)
        return self._jac

    def __repr__(self) -> str:
        return (
            f"JointTargetTask(formulation={self.formulation!r}, mask={self.mask.tolist()}, "
            f"gain={self.gain})"
        )
