r"""The end-effector velocity task diffik adds to mink's tasks (:class:`VelocityTask`).

It follows mink's convention (and derives from ``mink.Task``, so they also work in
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

from ..exceptions import InvalidInput, TargetNotSet
from ..validate import check_cost, check_gain, check_vector
from .frames import FrameRef, as_slice, check_rotation, parse_axes, so3_ljacinv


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
        self._error_into(configuration, e)
        return e

    def _error_into(self, configuration: mink.Configuration, e: np.ndarray) -> None:
        """:meth:`compute_error` written into ``e`` (k,): the builder's buffer
        (:mod:`diffik.hqp.task_rows`, which makes it of the right shape)."""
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

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``d e / d q`` of the unclamped error (k, nv): rows of ``[J_p; J_l^-1(phi) J_w]``."""
        out = np.empty((self.k, configuration.model.nv))
        self._jacobian_into(configuration, out)
        return out

    def _jacobian_into(self, configuration: mink.Configuration, out: np.ndarray) -> None:
        """:meth:`compute_jacobian` written into ``out`` (k, nv), the builder's buffer."""
        jac = self.frame.jacobian(configuration)
        rows = self._rows
        if type(rows) is slice:
            out[...] = jac[rows]
        else:  # selected rows not a run ("x y rz"): taken straight into out, no temporary
            np.take(jac, rows, axis=0, out=out)
        if self._has_rot:
            if self._jrot.shape[1] != jac.shape[1]:
                self._jrot = np.empty((3, jac.shape[1]))
            so3_ljacinv(self._phi(configuration), self._ljinv)
            mujoco.mju_mulMatMat(self._jrot, self._ljinv, jac[3:])
            out[self._rot_out] = self._jrot[self._rot_sel]

    def compute_feedforward(self, configuration: mink.Configuration, dt: float) -> np.ndarray:
        """``dt * xdot_ref`` on the selected rows (k,) [m; rad]."""
        del configuration  # The reference does not depend on q.
        if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
            raise InvalidInput(f"dt must be positive and finite [s], got {dt!r}")
        out = np.empty(self.k)
        self._feedforward_into(dt, out)
        return out

    def _feedforward_into(self, dt: float, out: np.ndarray) -> None:
        """:meth:`compute_feedforward` written into ``out`` (k,), the builder's buffer
        (``dt`` checked by the builder's caller)."""
        np.multiply(dt, self._ff, out=out)

    def __repr__(self) -> str:
        return (
            f"VelocityTask({self.frame_name!r}, frame_type={self.frame_type!r}, "
            f"axes={self.axes!r}, gain={self.gain}, max_move={self.max_move})"
        )
