r"""Rows of the common tasks (mink's four, diffik's two), written in place.

The generic path of :class:`~diffik.hqp.build.HierarchyBuilder` calls a task's
``compute_error`` and ``compute_jacobian`` and then forms its rows
(:func:`~diffik.hqp.rows.fill_equality_rows`: ``A = diag(c) J``, ``b = c (f - a e)``,
rows of cost 0 dropped). For the four tasks of every standard stack, whose type is
**exactly** ``mink.FrameTask``, ``mink.ComTask``, ``mink.PostureTask`` or
``mink.DampingTask``, a :class:`TaskRows` computes the same rows from the MuJoCo data
into buffers made once, with the frame id resolved once, by mink's own formulas and
the same floating-point operations, so the rows are bitwise those of the generic path
(``tests/hqp/test_task_rows.py``). The generic path computes a frame's pose twice (for
the error and for the Jacobian), looks its id up and allocates every array; this one
does neither and halves ``IKSolver.build`` on a humanoid (about 165 -> 90 us on the
Unitree G1). mink's compiled operations are used because its Python lie groups take
about 40 us for one ``SE3`` right-minus, the compiled one 0.5 us.

- ``FrameTask``: ``e = log(T_bt)`` (mink's SE3 right-minus of the target and the frame
  pose, ``se3_rminus``), ``J = -jlog(T_tb) Ad(T_fw) J_mj`` with ``J_mj`` MuJoCo's
  ``mj_jac{Site,Body,Geom}`` (world-aligned, stacked linear over angular) and
  ``Ad(T_fw) = diag(R^T, R^T)``, through mink's compiled lie operations
  (``mink.lie._lie_ops_c``, the ones mink's own ``FrameTask`` calls) and the same
  products in the same order (``(-jlog) (Ad J_mj)``); bitwise.
- ``ComTask``: ``e = subtree_com[1] - c*``, ``J = mj_jacSubtreeCom(body 1)``; bitwise.
- ``PostureTask``: ``e = mj_differentiatePos(q*, q)`` with the free joints' dofs
  zeroed, ``J = I`` with their columns zeroed (the task's own ``_v_ids``); bitwise.
- ``DampingTask``: ``e = 0``, ``J`` as the posture's; bitwise.

diffik's own :class:`~diffik.tasks.velocity.VelocityTask` (with its feed-forward ``dt
xdot_ref``) and :class:`~diffik.tasks.joint_target.JointTargetTask` write their error and
Jacobian into buffers made once (their internal ``_error_into``, ``_jacobian_into`` and
``_feedforward_into``, the code their ``compute_*`` methods run): bitwise, without the
generic path's allocations and checks (the seed's planar3 build 22.5 -> 20.9 us, arm7's
21.6 -> 20.2, interleaved in one process).

mink's ``lm_damping`` is not used (priorities replace weights, as in
:mod:`diffik.tasks.kinds`). The task's ``cost``, ``gain`` and target are read at every
step (users change them between steps). :meth:`TaskRows.fill` answers ``True`` (rows
written), ``False`` (the layout changed: a cost whose zero pattern changed, a frame
renamed; the builder plans again) or ``None`` (take the generic path this step: a target
not set, which the generic path reports as :class:`diffik.TargetNotSet` naming the
entry, or a cost or target not of the plain array type and shape mink gives). A
non-finite value is written as is: the builder's single finiteness check then sends the
build through the validated path, which names the task and the bad quantity.

Without mink's compiled lie operations (``MINK_DISABLE_NATIVE``), mink computes the
frame task's rows with its Python lie groups instead; a ``FrameTask`` then keeps the
generic path, so the rows are always mink's own.
"""

from __future__ import annotations

from typing import Any, Literal

import mink
import mujoco
import numpy as np
from mink import constants as mink_constants
from mink.tasks import frame_task as mink_frame_task

from ..exceptions import TargetNotSet
from ..tasks.joint_target import JointTargetTask
from ..tasks.velocity import VelocityTask
from .rows import fill_equality_rows

__all__ = ["TaskRows", "plan_task_rows"]

#: mink's compiled lie operations, as mink's ``FrameTask`` and ``Configuration`` use them
#: (None when mink runs without them: frame tasks keep the generic path).
_NATIVE: Any = getattr(mink_frame_task, "_native", None)


class TaskRows:
    """One task's rows, written into its block of the builder's row buffer.

    Args:
        task: the task (its type one of the four above).
        model: the model the builder planned for.
        keep: the kept rows (cost nonzero), None for all.
        a: the task's block of ``A`` (m, nv), written in place.
        b: the task's block of ``b`` (m,), written in place.
    """

    k: int

    def __init__(
        self,
        task: Any,
        model: mujoco.MjModel,
        keep: np.ndarray | None,
        a: np.ndarray,
        b: np.ndarray,
    ):
        self.task = task
        self.model = model
        self.keep = keep
        self.k = self.rows_of(task, model)
        self.m = self.k if keep is None else int(keep.size)
        # The kept rows as an index: a slice when they are a run (a position-only frame
        # task's 0:3, a posture's actuated dofs), which numpy takes far faster.
        self.sel: slice | np.ndarray | None = keep
        if (
            keep is not None
            and keep.size
            and np.array_equal(keep, np.arange(keep[0], keep[-1] + 1))
        ):
            self.sel = slice(int(keep[0]), int(keep[-1]) + 1)
        self.a, self.b = a, b
        self.data: mujoco.MjData | None = None
        self.setup(model)

    @classmethod
    def rows_of(cls, task: Any, model: mujoco.MjModel) -> int:
        """The task's number of rows ``k`` (before the kept ones are taken)."""
        return cls.k

    def setup(self, model: mujoco.MjModel) -> None:
        """Make the buffers the rows are computed in (once, at the plan)."""

    def bind(self, data: mujoco.MjData) -> None:
        """Take the views of ``data`` the rows read (once per data object)."""
        self.data = data

    def weights(self) -> np.ndarray | Literal[False] | None:
        """The task's kept costs (m,); False: their zero pattern changed; None: a cost
        not a (k,) array (the generic path broadcasts and checks it)."""
        cost = self.task.cost
        if type(cost) is not np.ndarray or cost.shape != (self.k,):
            return None
        sel = self.sel
        if sel is None:
            return cost if np.count_nonzero(cost) == self.k else False
        c = cost[sel]
        m = self.m
        return c if np.count_nonzero(c) == m and np.count_nonzero(cost) == m else False

    def fill(self, configuration: mink.Configuration, dt: float) -> bool | None:
        """Write this step's rows for the time step ``dt`` [s] (checked by the caller);
        False: plan again; None: take the generic path."""
        raise NotImplementedError


class FrameRows(TaskRows):
    """``mink.FrameTask``: the SE3 right-minus error and the ``-jlog`` Jacobian."""

    k = 6

    def __init__(
        self,
        task: Any,
        model: mujoco.MjModel,
        keep: np.ndarray | None,
        a: np.ndarray,
        b: np.ndarray,
        frame_id: int,
    ):
        super().__init__(task, model, keep, a, b)
        self.name, self.type = task.frame_name, task.frame_type
        self.id = frame_id
        self.jac_func = mink_constants.FRAME_TO_JAC_FUNC[self.type]
        self.pos_attr = mink_constants.FRAME_TO_POS_ATTR[self.type]
        self.xmat_attr = mink_constants.FRAME_TO_XMAT_ATTR[self.type]
        self.jac = np.empty((6, model.nv))  # MuJoCo's: linear rows then angular rows
        self.jp, self.jr = self.jac[:3], self.jac[3:]
        self.body_jac = np.empty((6, model.nv))  # Ad(T_fw) J_mj: the frame's body Jacobian
        self.task_jac = np.empty((6, model.nv))  # J = -jlog(T_tb) Ad(T_fw) J_mj
        self.xpos = self.xmat = np.empty(0)

    def bind(self, data: mujoco.MjData) -> None:
        self.data = data
        self.xpos = getattr(data, self.pos_attr)[self.id]
        self.xmat = getattr(data, self.xmat_attr)[self.id]

    def fill(self, configuration: mink.Configuration, dt: float) -> bool | None:
        task = self.task
        target = task.transform_target_to_world
        if type(target) is not mink.SE3:
            return None  # not set: the generic path raises TargetNotSet
        if task.frame_name != self.name or task.frame_type != self.type:
            return False
        c = self.weights()
        if c is None or c is False:
            return c
        gain = float(task.gain)
        data = configuration.data
        if data is not self.data:
            self.bind(data)
        xmat = self.xmat
        wxyz_xyz = target.wxyz_xyz
        frame = _NATIVE.xmat_xpos_to_wxyz_xyz(xmat, self.xpos)
        e = _NATIVE.se3_rminus(wxyz_xyz, frame)
        jlog = _NATIVE.se3_jlog(_NATIVE.se3_inverse_multiply(wxyz_xyz, frame))
        self.jac_func(self.model, data, self.jp, self.jr, self.id)
        adjoint = _NATIVE.se3_rotation_adjoint_from_xmat(xmat)
        # mink's products, in mink's order: J = (-jlog) @ (Ad(T_fw) @ J_mj).
        np.dot(adjoint, self.jac, out=self.body_jac)
        np.dot(np.negative(jlog, out=jlog), self.body_jac, out=self.task_jac)
        # fill_equality_rows's arithmetic on the kept rows.
        sel, b = self.sel, self.b
        if sel is None:
            np.multiply(e, -gain, out=b)
            jac = self.task_jac
        else:
            np.multiply(e[sel], -gain, out=b)
            jac = self.task_jac[sel]
        np.multiply(c, b, out=b)
        np.multiply(c[:, None], jac, out=self.a)
        return True


class ComRows(TaskRows):
    """``mink.ComTask``: the centre of mass of body 1's subtree and its Jacobian."""

    k = 3

    def setup(self, model: mujoco.MjModel) -> None:
        self.e = np.empty(3)
        self.jac = np.empty((3, model.nv))
        self.com = np.empty(0)

    def bind(self, data: mujoco.MjData) -> None:
        self.data = data
        self.com = data.subtree_com[1]

    def fill(self, configuration: mink.Configuration, dt: float) -> bool | None:
        task = self.task
        target = task.target_com
        if type(target) is not np.ndarray or target.shape != (3,):
            return None
        c = self.weights()
        if c is None or c is False:
            return c
        data = configuration.data
        if data is not self.data:
            self.bind(data)
        np.subtract(self.com, target, out=self.e)
        mujoco.mj_jacSubtreeCom(self.model, data, self.jac, 1)
        fill_equality_rows(
            self.e, self.jac, task.cost, float(task.gain), None, self.keep, self.a, self.b
        )
        return True


class PostureRows(TaskRows):
    """``mink.PostureTask`` (``q ⊖ q*``) and ``mink.DampingTask`` (``e = 0``)."""

    def __init__(
        self,
        task: Any,
        model: mujoco.MjModel,
        keep: np.ndarray | None,
        a: np.ndarray,
        b: np.ndarray,
        free_dofs: np.ndarray | None,
    ):
        super().__init__(task, model, keep, a, b)
        self.damping = type(task) is mink.DampingTask
        # The free joints' dofs (zeroed in e), a slice when they are a run (one free base).
        self.free_dofs: slice | np.ndarray | None = free_dofs
        if free_dofs is not None and free_dofs.size:
            lo, hi = int(free_dofs[0]), int(free_dofs[-1]) + 1
            if np.array_equal(free_dofs, np.arange(lo, hi)):
                self.free_dofs = slice(lo, hi)
        self.e = np.zeros(self.k)  # the damping task's error stays 0
        jac = np.eye(self.k)
        if free_dofs is not None:
            jac[:, free_dofs] = 0.0
        self.jac = jac if keep is None else jac[keep]  # the kept rows of J, constant
        self.qpos = np.empty(0)

    @classmethod
    def rows_of(cls, task: Any, model: mujoco.MjModel) -> int:
        return int(model.nv)

    def bind(self, data: mujoco.MjData) -> None:
        self.data = data
        self.qpos = data.qpos

    def fill(self, configuration: mink.Configuration, dt: float) -> bool | None:
        task = self.task
        e = self.e
        if not self.damping:
            target = task.target_q
            if (
                type(target) is not np.ndarray
                or target.shape != (self.model.nq,)
                or target.dtype != np.float64
            ):
                return None
        c = self.weights()
        if c is None or c is False:
            return c
        gain = float(task.gain)
        if not self.damping:
            data = configuration.data
            if data is not self.data:
                self.bind(data)
            mujoco.mj_differentiatePos(self.model, e, 1.0, target, self.qpos)
            if self.free_dofs is not None:
                e[self.free_dofs] = 0.0
        # fill_equality_rows's arithmetic, with the kept rows of J taken once.
        b = self.b
        sel = self.sel
        if sel is None:
            np.multiply(e, -gain, out=b)
        else:
            np.multiply(e[sel], -gain, out=b)
        np.multiply(c, b, out=b)
        np.multiply(c[:, None], self.jac, out=self.a)
        return True


class VelocityRows(TaskRows):
    """diffik's :class:`~diffik.tasks.velocity.VelocityTask`: its error, Jacobian and
    feed-forward ``dt xdot_ref`` written by the task into buffers made once, then
    :func:`~diffik.hqp.rows.fill_equality_rows`'s arithmetic."""

    @classmethod
    def rows_of(cls, task: Any, model: mujoco.MjModel) -> int:
        return int(task.k)

    def setup(self, model: mujoco.MjModel) -> None:
        self.e = np.empty(self.k)
        self.jac = np.empty((self.k, model.nv))
        self.ff = np.empty(self.k)

    def fill(self, configuration: mink.Configuration, dt: float) -> bool | None:
        task = self.task
        if task.k != self.k:
            return False
        c = self.weights()
        if c is None or c is False:
            return c
        try:
            task._error_into(configuration, self.e)
        except TargetNotSet:
            return None  # the generic path raises it, naming the entry
        task._jacobian_into(configuration, self.jac)
        task._feedforward_into(dt, self.ff)
        fill_equality_rows(
            self.e, self.jac, task.cost, float(task.gain), self.ff, self.keep, self.a, self.b
        )
        return True


class JointTargetRows(TaskRows):
    """diffik's :class:`~diffik.tasks.joint_target.JointTargetTask`: its error written by
    the task into a buffer made once, its constant Jacobian, then
    :func:`~diffik.hqp.rows.fill_equality_rows`'s arithmetic."""

    @classmethod
    def rows_of(cls, task: Any, model: mujoco.MjModel) -> int:
        return int(task.jacobian.shape[0])

    def setup(self, model: mujoco.MjModel) -> None:
        self.e = np.empty(self.k)
        self.scratch = np.empty(model.nv)

    def fill(self, configuration: mink.Configuration, dt: float) -> bool | None:
        task = self.task
        jac = task.jacobian
        if jac.shape[0] != self.k:
            return False  # a new mask changed the masked formulation's rows
        c = self.weights()
        if c is None or c is False:
            return c
        task._error_into(configuration, self.e, self.scratch)
        fill_equality_rows(
            self.e, jac, task.cost, float(task.gain), None, self.keep, self.a, self.b
        )
        return True


def _frame_id(model: mujoco.MjModel, name: Any, frame_type: Any) -> int | None:
    """The frame's id as mink resolves it, or None (the generic path reports it)."""
    if frame_type not in mink_constants.SUPPORTED_FRAMES:
        return None
    if isinstance(name, str):
        frame_id = mujoco.mj_name2id(model, mink_constants.FRAME_TO_ENUM[frame_type], name)
        return None if frame_id == -1 else int(frame_id)
    try:
        frame_id = int(name)
    except (TypeError, ValueError):
        return None
    count = getattr(model, mink_constants.FRAME_TO_COUNT_ATTR[frame_type])
    return frame_id if 0 <= frame_id < count else None


def plan_task_rows(
    task: Any,
    model: mujoco.MjModel,
    keep: np.ndarray | None,
    a: np.ndarray,
    b: np.ndarray,
    has_ff: bool = False,
) -> TaskRows | None:
    """The fast rows of ``task`` (its type exactly one of the six above), else None.

    Called once the task has been evaluated through the validated path at this
    configuration; ``a`` (m, nv) and ``b`` (m,) are its blocks of the row buffer.
    ``has_ff``: the task has a feed-forward (only a ``VelocityTask``'s is written here).
    """
    kind = type(task)
    if kind is VelocityTask:
        return VelocityRows(task, model, keep, a, b)
    if has_ff:
        return None
    if kind is JointTargetTask:
        return JointTargetRows(task, model, keep, a, b)
    if kind is mink.FrameTask:
        if _NATIVE is None:
            return None
        frame_id = _frame_id(model, task.frame_name, task.frame_type)
        return None if frame_id is None else FrameRows(task, model, keep, a, b, frame_id)
    if kind is mink.ComTask:
        return ComRows(task, model, keep, a, b) if model.nbody > 1 else None
    if kind is mink.PostureTask or kind is mink.DampingTask:
        free = getattr(task, "_v_ids", ())
        if free is not None and (type(free) is not np.ndarray or free.ndim != 1):
            return None
        if getattr(task, "k", None) != model.nv:
            return None
        return PostureRows(task, model, keep, a, b, None if free is None else free.copy())
    return None
