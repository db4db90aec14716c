"""Frames (sites, bodies, geoms) as tasks see them: world pose, Jacobian, rotation log, rows.

A :class:`FrameRef` resolves a frame name once per model and reads MuJoCo's world-frame
quantities: position ``p`` (3,) [m], rotation ``R`` (3, 3), and the world-aligned
Jacobians ``pdot = J_p qdot`` [m/s], ``omega = J_w qdot`` [rad/s] (``mj_jacSite`` and
friends: the angular rows are in the world frame, unlike ``mink``'s
``get_frame_jacobian``, which rotates both into the local frame).
"""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
from mink.constants import (
    FRAME_TO_COUNT_ATTR,
    FRAME_TO_ENUM,
    FRAME_TO_JAC_FUNC,
    FRAME_TO_POS_ATTR,
    FRAME_TO_XMAT_ATTR,
)

from ..exceptions import InvalidInput, UnknownFrame
from ..validate import is_numeric

#: Row names of a :class:`VelocityTask`, in the order of the full 6-row error.
AXES = ("x", "y", "z", "rx", "ry", "rz")
#: Whole-string shorthands for ``axes``.
AXIS_ALIASES = {"pose": "xyzrxryrz", "position": "xyz", "orientation": "rxryrz"}

#: Per frame type: object type, count, position and rotation attributes, Jacobian function
#: (mink's own tables, :mod:`mink.constants`, in the order this module reads them).
_FRAME = {
    kind: (
        FRAME_TO_ENUM[kind],
        FRAME_TO_COUNT_ATTR[kind],
        FRAME_TO_POS_ATTR[kind],
        FRAME_TO_XMAT_ATTR[kind],
        FRAME_TO_JAC_FUNC[kind],
    )
    for kind in ("site", "body", "geom")
}


def parse_axes(axes: str) -> np.ndarray:
    """Row indices (into x, y, z, rx, ry, rz) named by ``axes``, in the order given.

    ``axes`` concatenates row names, optionally separated by spaces or commas
    (``"xy"``, ``"xyz"``, ``"x y rz"``), or is one of ``"pose"``, ``"position"``,
    ``"orientation"``.
    """
    expected = "row names among x, y, z, rx, ry, rz (or 'pose', 'position', 'orientation')"
    if not isinstance(axes, str):
        raise InvalidInput(f"axes must be a string of {expected}, got {axes!r}")
    text = AXIS_ALIASES.get(axes.strip(), axes)
    rows: list[int] = []
    i = 0
    while i < len(text):
        c = text[i]
        if c in " ,":
            i += 1
            continue
        token = text[i : i + 2] if c == "r" else c
        if token not in AXES:
            raise InvalidInput(f"axes must be {expected}, got {axes!r}")
        if AXES.index(token) in rows:
            raise InvalidInput(f"axes names {token!r} twice in {axes!r}")
        rows.append(AXES.index(token))
        i += len(token)
    if not rows:
        raise InvalidInput(f"axes must name at least one row: {expected}, got {axes!r}")
    return np.array(rows, dtype=np.intp)


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as a slice if it is a run of consecutive integers, else unchanged."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


class FrameRef:
    """A named site, body or geom, resolved once per model (ids cached)."""

    def __init__(self, frame_name: str, frame_type: str = "site"):
        if frame_type not in _FRAME:
            raise InvalidInput(f"frame_type must be one of {', '.join(_FRAME)}, got {frame_type!r}")
        if not isinstance(frame_name, str) or not frame_name:
            raise InvalidInput(f"frame_name must be a non-empty string, got {frame_name!r}")
        self.name = frame_name
        self.type = frame_type
        self._enum, self._count, self._pos, self._mat, self.jac_func = _FRAME[frame_type]
        self.model: mujoco.MjModel | None = None
        self.id = -1
        self.jac = np.zeros((6, 0))  # [jacp; jacr] (6, nv), world-aligned at the frame

    def resolve(self, model: mujoco.MjModel) -> int:
        """The frame's id in ``model``; raises UnknownFrame listing that type's frames."""
        if model is self.model:
            return self.id
        frame_id = mujoco.mj_name2id(model, self._enum, self.name)
        if frame_id < 0:
            names = (
                mujoco.mj_id2name(model, self._enum, i) for i in range(getattr(model, self._count))
            )
            raise UnknownFrame(self.name, self.type, [n for n in names if n])
        self.model, self.id = model, frame_id
        self.jac = np.zeros((6, model.nv))
        return frame_id

    def position(self, configuration: mink.Configuration) -> np.ndarray:
        """World position p (3,) [m] (a view into MjData)."""
        return getattr(configuration.data, self._pos)[self.resolve(configuration.model)]

    def rotation(self, configuration: mink.Configuration) -> np.ndarray:
        """World rotation matrix R (3, 3) (a view into MjData)."""
        return getattr(configuration.data, self._mat)[self.resolve(configuration.model)].reshape(
            3, 3
        )

    def xmat(self, configuration: mink.Configuration) -> np.ndarray:
        """World rotation matrix R flattened row-major (9,) (a view into MjData)."""
        return getattr(configuration.data, self._mat)[self.resolve(configuration.model)]

    def jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``[J_p; J_w]`` (6, nv): MuJoCo's world-aligned Jacobian of p and of the
        angular velocity, ``pdot = J_p qdot``, ``omega = J_w qdot`` (world frame).
        Returns the internal buffer, overwritten on the next call."""
        frame_id = self.resolve(configuration.model)
        self.jac_func(configuration.model, configuration.data, self.jac[:3], self.jac[3:], frame_id)
        return self.jac


def so3_ljacinv(phi: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    r"""Inverse left Jacobian of SO(3) at the rotation vector ``phi`` (3,), shape (3, 3).

    .. math::

        J_l^{-1}(\phi) = I - \tfrac12 [\phi]_\times + \beta [\phi]_\times^2, \qquad
        \beta = \frac{1}{\theta^2} - \frac{\cot(\theta/2)}{2\theta}, \quad \theta = |\phi|

    (``beta -> 1/12`` as ``theta -> 0``; finite up to ``theta = pi``). It maps a world
    angular velocity to the rate of ``log(R R_ref^T)``: ``dphi = J_l^{-1}(phi) omega dt``.
    Same values as ``mink.SO3.ljacinv`` (which overflows for ``theta`` below about 1e-8),
    with fewer calls: it runs every control step. Written into ``out`` (3, 3) if given.
    """
    x, y, z = phi.tolist()
    t2 = x * x + y * y + z * z
    if t2 < 1e-4:  # Series: 1/12 + t^2/720 + t^4/30240, error below 1e-18 here.
        beta = 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 / 30240.0)
    else:
        t = math.sqrt(t2)
        beta = 1.0 / t2 - 0.5 / (t * math.tan(0.5 * t))
    # I - S/2 + beta (phi phi^T - t2 I), S = [phi]x.
    d = 1.0 - beta * t2
    bx, by, bz = beta * x, beta * y, beta * z
    res = np.empty((3, 3)) if out is None else out
    # fmt: off
    res.flat[:] = (
        d + bx * x, 0.5 * z + bx * y, -0.5 * y + bx * z,
        -0.5 * z + bx * y, d + by * y, 0.5 * x + by * z,
        0.5 * y + bx * z, -0.5 * x + by * z, d + bz * z,
    )
    # fmt: on
    return res


def check_rotation(orientation: np.ndarray | mink.SO3) -> np.ndarray:
    """``orientation`` as a (3, 3) rotation matrix (a fresh array), or InvalidInput."""
    if isinstance(orientation, mink.SO3):
        return orientation.as_matrix()
    arr = np.asarray(orientation, dtype=float) if is_numeric(orientation) else None
    if arr is None or arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise InvalidInput(
            "orientation must be a finite (3, 3) rotation matrix or a mink.SO3, "
            f"got {orientation!r}"
        )
    if np.abs(arr.T @ arr - np.eye(3)).max() > 1e-6 or np.linalg.det(arr) <= 0:
        raise InvalidInput(
            f"orientation must be a rotation matrix (R^T R = I to 1e-6, det R = +1), got {arr!r}"
        )
    return np.array(arr)
