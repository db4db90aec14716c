"""Which model a limit or task was built on, and the error when it is not the solver's.

mink's limits keep their model (``ConfigurationLimit.model``, ``CollisionAvoidanceLimit.
model``) or its size (``VelocityLimit.projection_matrix`` (nb, nv),
``FreeJointVelocityLimit._nv``); of its tasks, ``PostureTask`` and ``DampingTask`` keep
``nq`` and ``k = nv``, ``DofFreezingTask`` ``nv``; diffik's ``JointTargetTask`` (and any
entry with a ``model`` attribute) its model. Used with another model they fail deep
inside mink or MuJoCo (``TypeError: qpos1 should be of size nq``) or index the wrong dofs;
diffik checks first and names the entry and both models.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np

from ..exceptions import InvalidInput

Where = str | tuple[int, int]


def _label(where: Where, entry: Any) -> str:
    """``"limit 1 (VelocityLimit)"`` (as :func:`diffik.hqp.rows.label`)."""
    if isinstance(where, str):
        return where
    k, i = where
    name = type(entry).__name__
    return f"limit {i + 1} ({name})" if k < 0 else f"level {k + 1}, entry {i + 1} ({name})"


def model_text(nq: int | None, nv: int, name: str) -> str:
    """``"nq = 44, nv = 43, 'g1 scene'"`` (``nq`` and the name when known)."""
    sizes = f"nv = {nv}" if nq is None else f"nq = {nq}, nv = {nv}"
    return f"{sizes}{f', {name!r}' if name else ''}"


def model_name(model: Any) -> str:
    """The model's name (MJCF ``<mujoco model=...>``), ``""`` when it has none."""
    names = getattr(model, "names", b"")
    return bytes(names).split(b"\0", 1)[0].decode(errors="replace") if names else ""


def entry_sizes(entry: Any) -> tuple[int | None, int | None, str]:
    """``(nq, nv, name)`` of the model a limit or task was built on, as far as it records
    it (module notes); ``None`` where it does not say."""
    own = getattr(entry, "model", None)
    if own is not None and hasattr(own, "nq") and hasattr(own, "nv"):
        return int(own.nq), int(own.nv), model_name(own)
    if isinstance(entry, mink.PostureTask):  # and DampingTask: k = nv
        return _int(getattr(entry, "nq", None)), _int(getattr(entry, "k", None)), ""
    if isinstance(entry, mink.DofFreezingTask):
        return None, _int(getattr(entry, "nv", None)), ""
    proj = getattr(entry, "projection_matrix", None)
    if isinstance(proj, np.ndarray) and proj.ndim == 2:
        return None, int(proj.shape[1]), ""
    return None, _int(getattr(entry, "_nv", None)), ""


def _int(value: Any) -> int | None:
    return int(value) if isinstance(value, (int, np.integer)) else None


def check_entry_model(entry: Any, model: Any, where: Where) -> None:
    """InvalidInput when ``entry`` (a limit or task) was built on a model of other sizes
    than ``model``.

    mink itself would fail deep inside (``TypeError: qpos1 should be of size nq``) or
    index the wrong dofs; the message names the entry and both models.
    """
    nq, nv, name = entry_sizes(entry)
    if (nq is None or nq == model.nq) and (nv is None or nv == model.nv):
        return
    what = "task" if isinstance(where, tuple) and where[0] >= 0 else "limit"
    raise InvalidInput(
        f"{_label(where, entry)} was built on another model ({model_text(nq, nv or 0, name)}) "
        f"than the configuration's ({model_text(model.nq, model.nv, model_name(model))}): "
        f"build the {what} on the model you solve for"
    )
