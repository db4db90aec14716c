r"""The joint-target task diffik adds to mink's tasks (:class:`JointTargetTask`).

It follows mink's convention (and derives from ``mink.Task``, so it also works in
``mink.solve_ik`` as a weighted cost): error ``e(q)`` (k,), Jacobian ``J`` (k, nv), gain
``a`` in [0, 1] and row weights ``W = diag(cost)`` ask ``W J dq = -a W e`` (no
feed-forward). The formula of every equality task is stated in :mod:`diffik.tasks.kinds`.
"""

from __future__ import annotations

from collections.abc import Sequence

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput, UnsupportedJoint
from ..validate import check_cost, check_gain, check_vector, is_numeric

_SUPPORTED_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


class JointTargetTask(mink.Task):
    r"""The seed's secondary task: joints toward ``q_des`` under a 0/1 mask ``M``.

    Two formulations, both with ``e = q - q_des`` on hinge and slide joints:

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

    def _error_into(
        self, configuration: mink.Configuration, e: np.ndarray, scratch: np.ndarray
    ) -> None:
        """:meth:`compute_error` written into ``e`` (k,), with ``scratch`` (nv,) for the
        masked formulation's ``q - q_des``: the builder's buffers
        (:mod:`diffik.hqp.task_rows`, which makes them of the right shapes)."""
        q = self._q(configuration)
        if self.formulation == "seed":
            np.subtract(q, self.q_des, out=e)
            e *= self.mask
        else:
            np.subtract(q, self.q_des, out=scratch)
            np.take(scratch, self.indices, out=e)

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``I`` (nv, nv) for "seed", ``I[M]`` (k, nv) for "masked" (read-only)."""
        self._q(configuration)
        return self._jac

    @property
    def jacobian(self) -> np.ndarray:
        """The constant Jacobian :meth:`compute_jacobian` returns (read-only)."""
        return self._jac

    def __repr__(self) -> str:
        return (
            f"JointTargetTask(formulation={self.formulation!r}, mask={self.mask.tolist()}, "
            f"gain={self.gain})"
        )
