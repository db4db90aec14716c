"""The model read for the standard stacks: end effectors, feet, hands, arms, home pose.

Names are matched on the model's named sites (an explicit frame may also be a body): an end
effector is a site named one of :data:`EE_NAMES` (also as ``prefix/name``), feet and
hands a left/right pair of sites whose names contain one of :data:`FOOT_WORDS` or
:data:`HAND_WORDS`; an arm is the subtree of bodies below the two grippers' lowest
common ancestor. :func:`stack_kind` puts them together.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidInput, StackMismatch

#: Keyframes :func:`home_configuration` starts at, in this order of preference.
HOME_KEYS = ("home", "stand", "neutral_pose")
#: End-effector site names the arm and dual stacks look for (also after a ``prefix/``).
EE_NAMES = ("attachment_site", "tip", "flange", "gripper", "ee", "end_effector", "tcp", "tool")
#: Words a foot site's name contains (with ``left``/``right``), in order of preference.
FOOT_WORDS = ("foot", "sole", "ankle")
#: Words a hand site's name contains (with ``left``/``right``), in order of preference.
HAND_WORDS = ("palm", "hand", "wrist", "gripper")

_SIDES = re.compile(r"(?:^|[/_.\-])(left|right|l|r)(?:$|[/_.\-])")
_FREE = int(mujoco.mjtJoint.mjJNT_FREE)


def _names(model: mujoco.MjModel, obj: Any, count: int) -> list[str]:
    return [n for n in (mujoco.mj_id2name(model, obj, i) for i in range(count)) if n]


def site_names(model: mujoco.MjModel) -> list[str]:
    """The model's named sites, in order."""
    return _names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite)


def frame_type(model: mujoco.MjModel, name: str, role: str) -> str:
    """``"site"`` or ``"body"`` for the frame ``name``, or StackMismatch."""
    if not isinstance(name, str) or not name:
        raise StackMismatch(f"{role}: expected a site or body name, got {name!r}")
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0:
        return "site"
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) > 0:
        return "body"
    bodies = _names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)[1:]
    raise StackMismatch(
        f"{role}: unknown frame {name!r}: expected a site or body of the model; sites: "
        f"{', '.join(site_names(model)) or '(none)'}; bodies: {', '.join(bodies) or '(none)'}"
    )


def _side(name: str) -> str | None:
    low = name.lower()
    if "left" in low or "right" in low:
        return "left" if "left" in low else "right"
    m = _SIDES.search(low)
    return None if m is None else ("left" if m.group(1) in ("left", "l") else "right")


def side_pair(model: mujoco.MjModel, words: Sequence[str]) -> tuple[str, str] | None:
    """The first (left, right) pair of sites whose names contain one of ``words``."""
    sites = site_names(model)
    for word in words:
        hits = [s for s in sites if word in s.lower()]
        left = [s for s in hits if _side(s) == "left"]
        right = [s for s in hits if _side(s) == "right"]
        if left and right:
            exact = (f"left_{word}", f"right_{word}")

            def key(s: str, exact: tuple[str, str] = exact) -> tuple[bool, str]:
                return s.lower().split("/")[-1] not in exact, s  # left_foot before left_foot_2

            return min(left, key=key), min(right, key=key)
    return None


def is_end_effector(name: str) -> bool:
    """Whether a site name's last part (after ``/``) is in :data:`EE_NAMES` or ``*_gripper``."""
    last = name.lower().split("/")[-1]
    return last in EE_NAMES or last.endswith("_gripper")


def ancestors(model: mujoco.MjModel, body: int) -> list[int]:
    """``body`` and its ancestors up to the world (0)."""
    chain = [body]
    while chain[-1] != 0:
        chain.append(int(model.body_parentid[chain[-1]]))
    return chain


def frame_body(model: mujoco.MjModel, name: str, frame_type: str) -> int:
    """The body id a site (or body) frame moves with."""
    if frame_type == "site":
        return int(model.site_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)])
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def arm_roots(model: mujoco.MjModel, a: int, b: int) -> tuple[int, int] | None:
    """The two arms' root bodies (children of the frames' lowest common ancestor)."""
    chain_a, chain_b = ancestors(model, a), ancestors(model, b)
    common = next(x for x in chain_a if x in chain_b)
    if common in (a, b):
        return None
    return chain_a[chain_a.index(common) - 1], chain_b[chain_b.index(common) - 1]


def has_free_joint(model: mujoco.MjModel) -> bool:
    """Whether the model has a free joint (a floating base)."""
    return bool(np.any(model.jnt_type == _FREE))


def grippers(model: mujoco.MjModel) -> tuple[str, str] | None:
    """Two end-effector sites on different arms (sites named ``*/gripper`` etc.)."""
    ees = [s for s in site_names(model) if is_end_effector(s)]
    for i, a in enumerate(ees):
        for b in ees[i + 1 :]:
            ba, bb = frame_body(model, a, "site"), frame_body(model, b, "site")
            if arm_roots(model, ba, bb) is not None:
                return a, b
    return None


def stack_kind(model: mujoco.MjModel) -> str:
    """The kind of stack that fits ``model``.

    ``"humanoid"`` for a free joint and a left/right pair of foot sites (names with
    ``foot``, ``sole`` or ``ankle``); else ``"dual"`` for two end-effector sites on
    different arms (last name part one of :data:`EE_NAMES` or ``*_gripper``, e.g.
    ``left/gripper`` and ``right/gripper``); else ``"arm"``.
    """
    check_model(model)
    if has_free_joint(model) and side_pair(model, FOOT_WORDS) is not None:
        return "humanoid"
    return "dual" if grippers(model) is not None else "arm"


def check_model(model: Any) -> None:
    """InvalidInput unless ``model`` is a ``mujoco.MjModel``."""
    if not isinstance(model, mujoco.MjModel):
        raise InvalidInput(f"model must be a mujoco.MjModel, got {type(model).__name__}")


def default_frame(model: mujoco.MjModel) -> tuple[str, str]:
    """The arm's end effector ``(name, "site" | "body")`` chosen from the model.

    In order: a site named one of :data:`EE_NAMES` (also as ``prefix/name``), the last
    named site, the last body that moves (not welded to the world, not mocap).

    Raises:
        StackMismatch: none of these.
    """
    check_model(model)
    sites = site_names(model)
    for want in EE_NAMES:
        for s in sites:
            if s.lower().split("/")[-1] == want:
                return s, "site"
    if sites:
        return sites[-1], "site"
    for b in range(model.nbody - 1, 0, -1):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if name and model.body_weldid[b] != 0 and model.body_mocapid[b] < 0:
            return name, "body"
    raise StackMismatch(
        "arm stack: no end effector: looked for a site named "
        f"{'/'.join(EE_NAMES)}, any named site, or a named body that moves; the model "
        "has none (pass frame=NAME)"
    )


def two_names(frames: Any, role: str) -> tuple[str, str]:
    """Two frame names from a sequence or ``"a,b"``, or StackMismatch naming ``role``."""
    items = [s.strip() for s in frames.split(",")] if isinstance(frames, str) else list(frames)
    if len(items) != 2:
        raise StackMismatch(f"{role}: expected two frame names, got {frames!r}")
    return items[0], items[1]


def subtree_geoms(model: mujoco.MjModel, root: int) -> list[int]:
    """Geoms that can collide (contype or conaffinity set) on bodies under ``root``."""
    return [
        g
        for g in range(model.ngeom)
        if root in ancestors(model, int(model.geom_bodyid[g]))
        and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """(nq,) the first of the keyframes :data:`HOME_KEYS`, else keyframe 0, else qpos0."""
    check_model(model)
    for name in HOME_KEYS:
        key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, name)
        if key >= 0:
            return model.key_qpos[key].copy()
    return model.key_qpos[0].copy() if model.nkey else model.qpos0.copy()


def home_configuration(model: mujoco.MjModel) -> mink.Configuration:
    """A ``mink.Configuration`` at :func:`home_qpos` (forward kinematics done)."""
    q = home_qpos(model)
    configuration = mink.Configuration(model)
    configuration.update(q)
    return configuration
