r"""Inequality tasks: linearized one-sided conditions ``C dq <= d`` for any level.

Each implements mink's limit interface, ``compute_qp_inequalities(configuration, dt) ->
mink.Constraint(G, h)``. Passed in ``limits`` they are hard rows above every level; placed
inside a level they are *soft* (Kanoun et al. 2011): the level minimizes the violation
``|max(C dq - d, 0)|`` before lower levels are considered. ``cost`` (scalar) scales the
rows inside a level.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput
from ..validate import check_gain, check_scalar, is_numeric
from .frames import FrameRef

_TOL_NORMAL = 1e-12


class HalfPlaneTask(mink.Limit):
    r"""Keep a frame's world position on one side of a plane: ``n . p <= offset``.

    Linearized at the current configuration, with ``p(q + dq) ~ p + J_p dq``:

    .. math::

        n^T J_p \Delta q \le a (\text{offset} - n \cdot p)

    one row, ``G = n^T J_p`` (1, nv), ``h = a (offset - n . p)`` (1,). The gain ``a`` in
    (0, 1] is the fraction of the remaining distance one step may close (as in
    ``mink.ConfigurationLimit``); when the frame is already outside, ``h < 0`` asks it
    back by ``a`` times its distance.

    The normal is stored unit length and the offset divided by the given normal's norm
    (the same half-space), so ``offset - n . p`` is a signed distance [m] and a level's
    violation is measured in metres.

    Args:
        frame_name: site, body or geom name.
        normal: (3,) world normal pointing out of the allowed side; (2,) for planar arms
            (z = 0). Non-zero.
        offset: plane offset [m] (times the given normal's norm).
        frame_type: ``"site"``, ``"body"`` or ``"geom"``.
        gain: ``a`` in (0, 1].
        cost: non-negative scalar row weight inside a level.
    """

    def __init__(
        self,
        frame_name: str,
        normal: Sequence[float] | np.ndarray,
        offset: float,
        frame_type: str = "site",
        gain: float = 1.0,
        cost: float = 1.0,
    ):
        self.frame = FrameRef(frame_name, frame_type)
        arr = np.asarray(normal, dtype=float) if is_numeric(normal) else None
        if arr is None or arr.shape not in ((2,), (3,)) or not np.all(np.isfinite(arr)):
            raise InvalidInput(f"normal must be a finite (3,) or (2,) vector, got {normal!r}")
        norm = float(np.linalg.norm(arr))
        if norm < _TOL_NORMAL:
            raise InvalidInput(f"normal must be non-zero, got {normal!r}")
        offset = check_scalar(offset, "offset", "a finite number [m]")
        self.normal = np.zeros(3)
        self.normal[: arr.size] = arr / norm
        self.offset = offset / norm
        self.gain = check_gain(gain, low_open=True)
        self.cost = check_scalar(cost, "cost", "a non-negative finite scalar", nonneg=True)
        self._g = np.zeros((1, 0))
        self._h = np.zeros(1)

    def distance(self, configuration: mink.Configuration) -> float:
        """Signed distance to the plane ``offset - n . p`` [m]; negative outside."""
        return float(self.offset - self.normal @ self.frame.position(configuration))

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        """``G = n^T J_p`` (1, nv), ``h = a (offset - n . p)`` (1,)."""
        del dt  # A position condition: the step does not depend on dt.
        jac = self.frame.jacobian(configuration)
        g = (self.normal @ jac[:3]).reshape(1, -1)
        h = np.array([self.gain * self.distance(configuration)])
        return mink.Constraint(G=g, h=h)

    def __repr__(self) -> str:
        return (
            f"HalfPlaneTask({self.frame.name!r}, normal={self.normal.tolist()}, "
            f"offset={self.offset:g}, gain={self.gain})"
        )


class JointRangeTask(mink.ConfigurationLimit):
    r"""Keep the joints ``margin`` inside their ranges: ``q_min + m <= q + dq <= q_max - m``.

    ``mink.ConfigurationLimit`` with ``min_distance_from_limits = margin``: for each
    limited hinge or slide joint two rows,

    .. math::

        \Delta q_i \le a (q_{max,i} - m - q_i), \qquad
        -\Delta q_i \le a (q_i - q_{min,i} - m)

    (ball joints: mink's angle row). Inside a level, a joint already within the margin
    of its limit is asked back (``h < 0``) as well as the level can. Unlimited joints
    give no rows.

    Args:
        model: the MuJoCo model.
        margin: distance [rad] (hinge) or [m] (slide) to keep from each limit, >= 0 and
            less than half of every limited joint's range.
        gain: ``a`` in (0, 1], the fraction of the remaining distance one step may close.
        cost: non-negative scalar row weight inside a level.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        margin: float,
        gain: float = 1.0,
        cost: float = 1.0,
    ):
        margin = check_scalar(margin, "margin", "non-negative and finite [rad]", nonneg=True)
        for j in range(model.njnt):
            if not model.jnt_limited[j] or int(model.jnt_type[j]) == int(
                mujoco.mjtJoint.mjJNT_FREE
            ):
                continue
            lo, hi = model.jnt_range[j]
            # A ball joint's range bounds its rotation angle by hi: the "width" is 2 hi.
            width = 2 * hi if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL) else hi - lo
            if 2 * margin >= width:
                name = model.joint(j).name or str(j)
                raise InvalidInput(
                    f"margin {margin:g} leaves no range for joint {name!r} "
                    f"(range [{lo:g}, {hi:g}]): expected margin < {width / 2:g}"
                )
        self.margin = margin
        super().__init__(
            model, gain=check_gain(gain, low_open=True), min_distance_from_limits=margin
        )
        self.cost = check_scalar(cost, "cost", "a non-negative finite scalar", nonneg=True)

    def __repr__(self) -> str:
        return f"JointRangeTask(margin={self.margin:g}, gain={self.gain})"


class StepCollisionAvoidanceLimit(mink.CollisionAvoidanceLimit):
    r"""mink's collision avoidance with its bound written for the step ``dq``, not ``dq / dt``.

    For each watched geom pair closer than the detection distance, at distance ``d`` with
    contact normal ``n``, ``mink.CollisionAvoidanceLimit`` gives the row

    .. math::  -n^T (J_1 - J_2)\, \Delta q \le a (d - d_{min}) / dt + r

    on the step ``Delta q = v dt`` [m]: one step may close ``a / dt`` times the margin, so
    for ``dt < a`` a pair can cross ``d_min`` within one step (measured on ALOHA's dual
    stack at dt = 0.01 s: the arms 0.6 mm apart with ``d_min`` = 10 mm). This subclass
    multiplies mink's bound by ``dt``,

    .. math::  -n^T (J_1 - J_2)\, \Delta q \le a (d - d_{min}) + r\, dt,

    so one step closes at most the fraction ``a`` (``gain``, in (0, 1]) of the margin: the
    discrete velocity damper, as ``mink.ConfigurationLimit`` bounds a joint's approach to
    its range. Every argument is mink's (``geom_pairs``, ``gain``,
    ``minimum_distance_from_collisions``, ``collision_detection_distance``,
    ``bound_relaxation`` [m/s]).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geom_pairs: Sequence[tuple[Sequence[int | str], Sequence[int | str]]],
        gain: float = 0.85,
        minimum_distance_from_collisions: float = 0.005,
        collision_detection_distance: float = 0.01,
        bound_relaxation: float = 0.0,
    ):
        gain = check_gain(gain, low_open=True)
        low = check_scalar(
            minimum_distance_from_collisions,
            "minimum_distance_from_collisions",
            "non-negative and finite [m]",
            nonneg=True,
        )
        high = check_scalar(
            collision_detection_distance,
            "collision_detection_distance",
            "non-negative and finite [m]",
            nonneg=True,
        )
        if not high > low:
            raise InvalidInput(
                f"collision_detection_distance ({high!r} m) must exceed "
                f"minimum_distance_from_collisions ({low!r} m)"
            )
        try:
            super().__init__(model, geom_pairs, gain, low, high, bound_relaxation)
        except mink.exceptions.MinkError as exc:
            raise InvalidInput(f"StepCollisionAvoidanceLimit: {exc}") from exc
        self._state: _PairState | None = None  # made at the first evaluation

    def compute_qp_inequalities(
        self, configuration: mink.Configuration, dt: float
    ) -> mink.Constraint:
        r"""The rows of the pairs within the detection distance, in mink's pair order.

        mink's rows without those of the pairs beyond the detection distance (mink's
        ``h = +inf`` rows, of zero ``G``), ``h`` multiplied by ``dt``: ``G`` (k, nv) and
        ``h`` (k,), ``k`` the number of pairs within the detection distance (0 when
        none). The same pairs as mink's (its broadphase, then ``mj_geomDistance`` per
        survivor) and the same formulas, but the broadphase on kept buffers and the rows
        ``-+n^T (J_2 - J_1)`` of all the pairs at once (:meth:`_rows`) instead of two
        ``mj_jac`` per pair: ``h`` equal to mink's times ``dt``, ``G`` to round-off (tested).
        """
        model = self.model
        data = configuration.data
        state = self._state
        pairs = self.geom_id_pairs
        if (
            state is None
            or state.pairs is not pairs
            or len(state.ids) != len(pairs)
            or state.model is not model
        ):  # the pairs (or the model) changed since: laid out again
            state = self._state = _PairState(self, model)
        distmax = self.collision_detection_distance
        survivors: Any
        if self.broadphase and self.max_num_contacts >= self.broadphase_min_pairs:
            survivors = state.survivors(self, data, distmax).tolist()
        else:
            survivors = range(self.max_num_contacts)
        fromto, ids = state.fromto, state.ids
        gain, low = self.gain, self.minimum_distance_from_collisions
        relax = self.bound_relaxation
        found: list[int] = []
        bounds: list[float] = []
        signs: list[float] = []
        geom_distance = mujoco.mj_geomDistance
        for j in survivors:
            g1, g2 = ids[j]
            dist = geom_distance(model, data, g1, g2, distmax, fromto[j])
            if abs(dist - distmax) < 1e-12:
                continue
            found.append(j)
            # mink's bound, times dt
            bounds.append(((gain * (dist - low) / dt) + relax if dist > low else relax) * dt)
            signs.append(-1.0 if dist >= 0 else 1.0)
        if not found:
            return mink.Constraint(G=np.zeros((0, model.nv)), h=np.zeros(0))
        g = self._rows(state, data, np.array(found), np.array(signs))
        return mink.Constraint(G=g, h=np.array(bounds))

    @staticmethod
    def _rows(
        state: _PairState, data: mujoco.MjData, idx: np.ndarray, sign: np.ndarray
    ) -> np.ndarray:
        r"""The rows ``sign n^T (J_2 - J_1)`` (k, nv) of the pairs ``idx`` (their points
        ``p_1, p_2`` in ``state.fromto``), mink's formula on all the pairs at once.

        ``n`` is mink's ``mju_normalize3(p_2 - p_1)`` and ``J_i`` MuJoCo's ``mj_jac`` at
        ``p_i`` on geom ``i``'s body: over the dofs of the body's chain (``state.chain``),
        ``cdof_lin + cdof_ang x (p_i - c)`` with ``c`` the subtree centre of mass of its
        tree, zero elsewhere. So ``n^T J_i`` is ``n^T [cdof_ang]x (p_i - c) + n^T
        cdof_lin`` on the chain: one product for all the points and dofs.
        """
        k = idx.size
        ft = state.fromto[idx]  # (k, 6): p_1, p_2
        normal = ft[:, 3:] - ft[:, :3]
        norm = np.sqrt(np.einsum("ij,ij->i", normal, normal))
        if norm.min() < _MJ_MINVAL:  # mju_normalize3's (1, 0, 0)
            tiny = norm < _MJ_MINVAL
            normal[tiny], norm[tiny] = (1.0, 0.0, 0.0), 1.0
        normal *= (sign / norm)[:, None]  # the sign of each row folded into n
        off = ft.reshape(k, 2, 3) - data.subtree_com[state.roots[idx]]  # (k, 2, 3)
        # n . (a x o) = n^T [a]x o = sum_rs n_r o_s [a]x_rs: one product with the
        # skew matrices [a]x of the dofs' cdof_ang (9 rows) and cdof_lin (3 rows).
        w = np.empty((k, 2, 4, 3))
        np.multiply(normal[:, None, :, None], off[:, :, None, :], out=w[:, :, :3])
        w[:, :, 3] = normal[:, None, :]
        basis = np.take(data.cdof, _SKEW_LIN, axis=1)  # (nv, 12)
        basis *= _SKEW_SIGN
        proj = (w.reshape(2 * k, 12) @ basis.T).reshape(k, 2, -1)  # n^T J(p) on every dof
        proj *= state.chains[idx]  # -1 on p_1's chain, +1 on p_2's, 0 elsewhere
        return proj[:, 0] + proj[:, 1]


#: The columns of cdof (ang 0-2, lin 3-5) and their signs making ``[a]x`` (row-major,
#: 9 entries: 0, -a2, a1; a2, 0, -a0; -a1, a0, 0) and then ``lin``.
_SKEW_LIN = np.array([0, 2, 1, 2, 0, 0, 1, 0, 0, 3, 4, 5])
_SKEW_SIGN = np.array([0.0, -1.0, 1.0, 1.0, 0.0, -1.0, -1.0, 1.0, 0.0, 1.0, 1.0, 1.0])
#: MuJoCo's ``mjMINVAL``: ``mju_normalize3`` gives ``(1, 0, 0)`` below this norm.
_MJ_MINVAL = 1e-15
#: Slack [m] of the kept broadphase over mink's: a few more survivors (for round-off),
#: never fewer; a survivor beyond the detection distance gives no row.
_BROADPHASE_SLACK = 1e-9


class _PairState:
    """What :class:`StepCollisionAvoidanceLimit` keeps for its pairs on one model.

    ``ids`` the pairs as Python ints, ``fromto`` (pairs, 6) the points of the last
    ``mj_geomDistance`` of each, ``roots`` (pairs, 2) the tree root body of each geom,
    ``chains`` (pairs, 2, nv) ``-1`` (first geom) and ``+1`` (second) at the dofs that
    move its body (``mj_jac``'s chain), 0 elsewhere; and the buffers of the broadphase's
    sphere-sphere test (mink's ``_broadphase_survivors``; its other groups, planes and
    unbounded geoms, are left to mink's).
    """

    def __init__(self, limit: StepCollisionAvoidanceLimit, model: mujoco.MjModel):
        self.pairs = limit.geom_id_pairs
        self.model = model
        pairs = np.array(self.pairs, dtype=int).reshape(-1, 2)
        self.ids = [(int(a), int(b)) for a, b in pairs]
        self.fromto = np.zeros((len(self.ids), 6))
        bodies = model.geom_bodyid[pairs]
        self.roots = model.body_rootid[bodies]
        self.chains = _chains(model)[bodies] * np.array([-1.0, 1.0])[None, :, None]
        limit._init_broadphase(model)  # mink's groups, for these pairs
        ss = limit._ss_idx
        self.ss = ss
        n = ss.size
        self.rsum = limit._ss_rsum
        # Flat indices into geom_xpos of the coordinates (rows) of the first geoms of the
        # pairs, then of the second ones (columns): every product below runs along pairs.
        geoms = np.concatenate([limit._ss_g1, limit._ss_g2])
        self._flat = (3 * geoms[None, :] + np.arange(3)[:, None]).reshape(-1)  # (3, 2n)
        self._ab = np.empty(6 * n)
        ab = self._ab.reshape(3, 2 * n)
        self._first, self._second = ab[:, :n], ab[:, n:]
        self._data: mujoco.MjData | None = None
        self._xpos = np.zeros(0)
        self._diff = np.empty((3, n))
        self._dist = np.empty(n)
        self._margin = math.nan
        self._bound = np.empty(n)
        self._all = bool(np.array_equal(ss, np.arange(len(self.ids))))
        self.others = bool(limit._keep_idx.size or limit._pg_idx.size)

    def survivors(
        self, limit: StepCollisionAvoidanceLimit, data: mujoco.MjData, margin: float
    ) -> np.ndarray:
        """mink's broadphase survivors (and a few more, :data:`_BROADPHASE_SLACK`), in
        increasing pair order."""
        if margin != self._margin:
            bound = self.rsum + (margin + _BROADPHASE_SLACK)
            self._bound = bound * bound
            self._margin = margin
        if data is not self._data:  # geom_xpos flat, a view of this MjData's own array
            self._data, self._xpos = data, data.geom_xpos.reshape(-1)
        diff, dist = self._diff, self._dist
        self._xpos.take(self._flat, 0, self._ab, "clip")
        np.subtract(self._first, self._second, diff)
        np.multiply(diff, diff, diff)
        np.add.reduce(diff, 0, out=dist)
        near = dist <= self._bound
        kept = near.nonzero()[0] if self._all else self.ss[near]
        if not self.others:  # only sphere-sphere pairs (ALOHA's)
            return kept
        return np.sort(limit._broadphase_survivors(data))  # planes, unbounded geoms: mink's


def _chains(model: mujoco.MjModel) -> np.ndarray:
    """(nbody, nv): 1 at the dofs ``mj_jac`` sums for a point on each body, else 0.

    ``mj_jac``'s chain: from the body's first ancestor (itself included) with dofs, its
    last dof and the dofs' parents (``dof_parentid``) up to the root; none for a body
    welded to the world.
    """
    out = np.zeros((model.nbody, model.nv))
    for body in range(model.nbody):
        b = body
        while b and not model.body_dofnum[b]:
            b = int(model.body_parentid[b])
        if not b:
            continue
        i = int(model.body_dofadr[b] + model.body_dofnum[b] - 1)
        while i >= 0:
            out[body, i] = 1.0
            i = int(model.dof_parentid[i])
    return out
