"""Scenes: the shipped MJCF files, a generator for planar n-link arms, Menagerie robots.

:func:`load_scene` takes a shipped scene's name, ``"planarN"``, an MJCF path or a
MuJoCo Menagerie robot name (through the optional ``mujoco-menagerie`` loader,
``pip install 'diffik[robots]'``).

The shipped scenes live in the repository's top-level ``scenes/`` folder; a wheel
carries them as the package data of ``diffik._scenes`` (``pyproject.toml`` maps
that package onto ``scenes/``), found through :mod:`importlib.resources`.

A planar arm lies in the world's x-y plane: link ``i`` has length ``links[i]``
along its body's x axis and turns about z through hinge joint ``joint{i+1}``;
the ``tip`` site sits at the end of the last link. Angles are radians
(``<compiler angle="radian"/>``). Each scene also stores, as MJCF custom numerics,
what diffik needs beyond MuJoCo's own fields:

- ``diffik_links``: the link lengths [m] (planar arms only);
- ``diffik_vmax``: the joint velocity limits [rad/s], one per joint.
"""

from __future__ import annotations

import difflib
import re
import socket
import urllib.parse
import urllib.request
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import Any

import mink
import mujoco
import numpy as np

from .exceptions import InvalidInput, RobotUnavailable, UnknownScene


def _find_scenes_dir() -> Path:
    """Where the shipped scenes are: the checkout's ``scenes/`` or ``diffik/_scenes``.

    In a source checkout (the package's parent holds ``pyproject.toml`` and
    ``scenes/``: ``PYTHONPATH`` or an editable install, which maps ``diffik._scenes``
    onto that very folder) the checkout's own ``scenes/``, so that a checkout on
    ``PYTHONPATH`` never reads another checkout's editable install; otherwise (a
    wheel) the installed package data ``diffik/_scenes``.
    """
    top = Path(__file__).resolve().parent.parent
    if (top / "pyproject.toml").is_file() and (top / "scenes").is_dir():
        return top / "scenes"
    return Path(str(resources.files("diffik").joinpath("_scenes")))


SCENES_DIR = _find_scenes_dir()
"""The folder of the shipped ``*.xml`` scenes (the checkout's ``scenes/``, or the
installed package data ``diffik/_scenes``)."""

#: The optional extra that brings the Menagerie loader.
ROBOTS_EXTRA = "pip install 'diffik[robots]'"

_PLANAR_NAME = re.compile(r"^planar(\d+)$")

#: The seed's arm: links 5, 4, 3 [m].
PLANAR3_LINKS = (5.0, 4.0, 3.0)
#: planar7: seven links summing to the seed arm's reach, 12 m.
PLANAR7_LINKS = (2.0, 2.0, 2.0, 2.0, 1.5, 1.5, 1.0)
#: Default joint range of the generated planar arms [rad]: +-3.5 rad (about
#: +-200 deg) covers the seed's sweep of a joint over [-pi, pi] with margin.
PLANAR_RANGE = 3.5
#: Default joint velocity limit of the generated planar arms [rad/s].
PLANAR_VMAX = np.pi
#: Most links of a generated planar arm: each link is a body nested in the one before, and
#: MuJoCo's MJCF parser refuses nesting deeper than that (496 links load here, 497 fail
#: with "Element nesting is too deep").
MAX_PLANAR_LINKS = 400


def planar_arm_xml(
    links: Sequence[float],
    ranges: Sequence[tuple[float, float]] | None = None,
    vmax: Sequence[float] | float = PLANAR_VMAX,
    name: str | None = None,
    timestep: float = 0.001,
    kp: float = 1e5,
    kv: float = 100.0,
) -> str:
    """MJCF text of a planar arm.

    Args:
        links: link lengths [m], each positive and finite.
        ranges: per-joint ``(lower, upper)`` [rad]; default ``+-PLANAR_RANGE``.
        vmax: joint velocity limits [rad/s], one per joint or one for all.
        name: model name; default ``planar{n}``.
        timestep: physics time step [s].
        kp: position-servo stiffness [N m / rad] of every joint's actuator. 1e5 gives a
            servo bandwidth ``sqrt(kp / I)`` of about 40 rad/s even for planar3's
            heaviest (stretched) pose, ``I`` about 66 kg m^2, well above the loop's 10 /s.
        kv: position-servo damping [N m s / rad]. Kept small: MuJoCo's Euler integrator
            treats actuator damping explicitly (kv = 2000 diverges), so most of the
            damping sits in the joints (``damping="1000"``, integrated implicitly), and
            ``armature="0.1"`` [kg m^2] lifts the smallest mass-matrix eigenvalue for the
            explicit stiffness margin ``dt sqrt(kp / I_min) < 2``.

    Returns:
        The MJCF document as a string.
    """
    lengths = np.asarray(links, dtype=float)
    if lengths.ndim != 1 or lengths.size < 1:
        raise InvalidInput(f"links must be a non-empty 1-D sequence, got {links!r}")
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise InvalidInput(f"links must be positive and finite, got {links!r}")
    n = lengths.size
    if n > MAX_PLANAR_LINKS:
        raise InvalidInput(
            f"a planar arm has at most {MAX_PLANAR_LINKS} links (MuJoCo's MJCF parser refuses "
            f"bodies nested deeper), got {n}"
        )
    if ranges is None:
        ranges = [(-PLANAR_RANGE, PLANAR_RANGE)] * n
    if len(ranges) != n:
        raise InvalidInput(f"ranges must have {n} (lower, upper) pairs, got {ranges!r}")
    for lo, hi in ranges:
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise InvalidInput(f"each range must be finite with lower < upper, got {ranges!r}")
    vmaxs = np.broadcast_to(np.asarray(vmax, dtype=float), (n,))
    if not np.all(np.isfinite(vmaxs)) or np.any(vmaxs <= 0):
        raise InvalidInput(f"vmax must be positive and finite, got {vmax!r}")
    for label, value in (("timestep", timestep), ("kp", kp), ("kv", kv)):
        if not (np.isfinite(value) and value > 0):
            raise InvalidInput(f"{label} must be positive and finite, got {value!r}")
    name = name or f"planar{n}"
    reach = float(lengths.sum())
    radius = 0.04 * float(lengths.max())

    body = []
    indent = "  "
    for i, (length, (lo, hi)) in enumerate(zip(lengths, ranges, strict=True)):
        pad = indent * (i + 2)
        pos = "0 0 0" if i == 0 else f"{lengths[i - 1]:g} 0 0"
        shade = 0.35 + 0.5 * i / max(n - 1, 1)
        body.append(f'{pad}<body name="link{i + 1}" pos="{pos}">')
        body.append(
            f'{pad}  <joint name="joint{i + 1}" type="hinge" axis="0 0 1" range="{lo:g} {hi:g}"/>'
        )
        body.append(
            f'{pad}  <geom name="link{i + 1}" type="capsule" fromto="0 0 0 {length:g} 0 0" '
            f'size="{radius:g}" mass="{0.1 * length:g}" rgba="{shade:.2f} 0.45 0.8 1"/>'
        )
    pad = indent * (n + 2)
    body.append(
        f'{pad}<site name="tip" pos="{lengths[-1]:g} 0 0" size="{1.5 * radius:g}" '
        'rgba="1 0.3 0.2 1"/>'
    )
    for i in reversed(range(n)):
        body.append(f"{indent * (i + 2)}</body>")

    actuators = "\n".join(
        f'    <position name="servo{i + 1}" joint="joint{i + 1}" kp="{kp:g}" '
        f'kv="{kv:g}" ctrlrange="{lo:g} {hi:g}"/>'
        for i, (lo, hi) in enumerate(ranges)
    )
    links_data = " ".join(f"{x:g}" for x in lengths)
    vmax_data = " ".join(f"{x:g}" for x in vmaxs)
    ranges_doc = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in ranges)
    return f"""<!-- Generated by diffik.scenes.planar_arm_xml: a planar {n}-link arm.
     Links [m]: {links_data}. Joint ranges [rad]: {ranges_doc}.
     Velocity limits [rad/s]: {vmax_data}. Angles are radians. -->
<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:g}" gravity="0 0 -9.81"/>
  <custom>
    <numeric name="diffik_links" data="{links_data}"/>
    <numeric name="diffik_vmax" data="{vmax_data}"/>
  </custom>
  <default>
    <joint damping="1000" armature="0.1"/>
    <geom contype="0" conaffinity="0"/>
  </default>
  <visual>
    <global offwidth="640" offheight="640"/>
  </visual>
  <worldbody>
    <light name="top" pos="0 0 {3 * reach:g}" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0 {2.6 * reach:g}" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" pos="0 0 -{2 * radius:g}"
          size="{1.2 * reach:g} {1.2 * reach:g} 0.1" rgba="0.92 0.92 0.92 1"/>
    <geom name="base" type="cylinder" size="{2 * radius:g} {radius:g}" rgba="0.2 0.2 0.2 1"/>
{chr(10).join(body)}
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def scene_names() -> list[str]:
    """Names of the scenes shipped in ``scenes/`` (without ``.xml``)."""
    if not SCENES_DIR.is_dir():
        return []
    return sorted(p.stem for p in SCENES_DIR.glob("*.xml"))


def load_scene(name: str | Path) -> mujoco.MjModel:
    """Load a scene by name or path.

    Tried in this order: an MJCF path, a shipped scene name, ``"planarN"``, a MuJoCo
    Menagerie robot.

    Args:
        name: a shipped scene name (``"planar3"``, ``"planar7"``, ``"arm7"``),
            ``"planarN"`` for a generated N-link planar arm with links summing to
            12 m, a path to an MJCF file, or a MuJoCo Menagerie robot name
            (``"unitree_g1"``, ``"kuka_iiwa_14"``; its default scene, with floor and
            light) optionally with an entry point (``"unitree_g1:g1"``, the robot
            alone). Menagerie robots need the ``mujoco-menagerie`` package
            (``pip install 'diffik[robots]'``); it downloads a robot on first use,
            or reads ``$MENAGERIE_ROOT/<name>`` when ``MENAGERIE_ROOT`` is set.

    Returns:
        The compiled MuJoCo model.

    Raises:
        UnknownScene: the name is none of these (the message lists the shipped
            scenes, the closest Menagerie names, or the extra to install when the
            Menagerie loader is missing).
        RobotUnavailable: a Menagerie robot that cannot be loaded here: its
            download failed, ``MENAGERIE_ROOT`` has no folder for it, or it does
            not compile. When the download host does not resolve (offline), this is
            said at once, without the loader's retries.
    """
    text = str(name)
    path = Path(text)
    if text.endswith(".xml") or path.is_file():
        if not path.is_file():
            raise UnknownScene(text, scene_names())
        return mujoco.MjModel.from_xml_path(str(path))
    shipped = SCENES_DIR / f"{text}.xml"
    if shipped.is_file():
        return mujoco.MjModel.from_xml_path(str(shipped))
    match = _PLANAR_NAME.match(text)
    if match and int(match.group(1)) >= 1:
        n = int(match.group(1))
        if n > MAX_PLANAR_LINKS:  # before the list and the text of n links are made
            raise InvalidInput(
                f"scene {text!r}: a planar arm has at most {MAX_PLANAR_LINKS} links (MuJoCo's "
                "MJCF parser refuses bodies nested deeper)"
            )
        return mujoco.MjModel.from_xml_string(planar_arm_xml([12.0 / n] * n))
    return _load_menagerie(text)


def _menagerie() -> ModuleType | None:
    """The ``mujoco_menagerie`` module, or ``None`` when it is not installed."""
    try:
        import mujoco_menagerie
    except ImportError:
        return None
    return mujoco_menagerie


def _load_menagerie(text: str) -> mujoco.MjModel:
    """Compile the Menagerie robot ``name`` or ``name:entry`` (see :func:`load_scene`)."""
    mm = _menagerie()
    if mm is None:
        raise UnknownScene(text, scene_names(), f"those need the optional loader: {ROBOTS_EXTRA}")
    robot_name, _, entry_name = text.partition(":")
    names = mm.names()
    if robot_name not in names:
        close = difflib.get_close_matches(robot_name, names, n=3, cutoff=0.6)
        hint = f"closest: {', '.join(map(repr, close))}; " if close else ""
        raise UnknownScene(
            text, scene_names(), f"{hint}`mujoco-menagerie names` lists all {len(names)}"
        )
    robot = mm.get(robot_name)
    entry = entry_name or None
    if entry is not None and entry not in robot.entry_names:
        raise UnknownScene(
            text,
            scene_names(),
            f"{robot_name!r} has no entry point {entry!r}; "
            f"its entry points are {', '.join(robot.entry_names)}",
        )
    cache = mm.Cache()
    if cache.root is not None and not (cache.root / robot_name).is_dir():
        raise RobotUnavailable(
            text,
            f"MENAGERIE_ROOT={cache.root} has no folder {robot_name!r} (put the robot's "
            "Menagerie folder there, or unset MENAGERIE_ROOT to download it)",
        )
    down = None if cache.root is not None or cache.is_cached(robot) else _host_down(cache.base_url)
    if down is not None:
        raise RobotUnavailable(text, _not_downloaded(cache, robot_name, down))
    try:
        return robot.model(entry, cache)
    except mm.DownloadError as exc:
        raise RobotUnavailable(text, _not_downloaded(cache, robot_name, _one_line(exc))) from None
    except mm.MenagerieError as exc:
        raise RobotUnavailable(text, _one_line(exc)) from None
    except ValueError as exc:  # MuJoCo's compile errors
        where = "MENAGERIE_ROOT" if cache.root is not None else "the download cache"
        raise RobotUnavailable(
            text, f"its entry point does not compile from {where}: {_one_line(exc)}"
        ) from None


def _not_downloaded(cache: Any, robot_name: str, why: str) -> str:
    """The reason of a robot neither in the download cache nor downloadable."""
    return (
        f"it is not in the download cache {str(cache.dir)!r} and downloading it failed "
        f"({why}); without internet, set MENAGERIE_ROOT to a local Menagerie tree holding "
        f"the {robot_name!r} folder"
    )


def _host_down(base_url: str) -> str | None:
    """Why a download from ``base_url`` would fail at once, or None: its host does
    not resolve (not asked behind a proxy, which resolves it itself, nor for a URL without
    a host). The loader tries three times with 1 + 2 + 4 s of sleep: offline, a benchmark
    asking for the four robots waited 28 s for four failures; this asks the resolver
    (a lookup of milliseconds) and says so at once."""
    base = str(base_url)
    host = urllib.parse.urlsplit(base).hostname
    if not host or urllib.request.getproxies():
        return None
    try:
        socket.getaddrinfo(host, None)
    except OSError as exc:
        return f"{base}: its host {host!r} does not resolve ({exc})"
    return None


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """An exception's message on one line, at most ``limit`` characters."""
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _custom_numeric(model: mujoco.MjModel, name: str) -> np.ndarray | None:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if idx < 0:
        return None
    adr, size = model.numeric_adr[idx], model.numeric_size[idx]
    return np.array(model.numeric_data[adr : adr + size])


def scene_vmax(model: mujoco.MjModel) -> np.ndarray | None:
    """The scene's ``diffik_vmax`` numeric (one velocity limit [rad/s] per joint, as
    written), or ``None`` when it declares none: the one reader of that numeric."""
    return _custom_numeric(model, "diffik_vmax")


def has_velocity_limits(model: mujoco.MjModel) -> bool:
    """Whether the scene declares ``diffik_vmax`` (one velocity limit per joint)."""
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, "diffik_vmax") >= 0


def joint_vmax(model: mujoco.MjModel) -> np.ndarray | None:
    """The scene's ``diffik_vmax`` (nv,) [rad/s], or None when it declares none (or not
    one per dof)."""
    vmax = scene_vmax(model)
    return vmax if vmax is not None and vmax.size == model.nv else None


def is_planar(model: mujoco.MjModel) -> bool:
    """Whether the scene is a planar arm from :func:`diffik.planar_arm_xml`."""
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, "diffik_links") >= 0


def default_limits(model: mujoco.MjModel) -> list[Any]:
    """The controller's hard limits: ``[ConfigurationLimit, VelocityLimit]``, the latter
    from the scene's ``diffik_vmax`` (:func:`velocity_limit`) when it declares one.

    What :class:`diffik.Controller` and ``diffik run`` use by default. The functional API
    and :class:`diffik.IKSolver` default to mink's ``[ConfigurationLimit(model)]``
    (:func:`diffik.hqp.build.joint_range_limits`), as ``mink.solve_ik`` does.

    Raises:
        InvalidInput: ``model`` is not a MuJoCo model.
    """
    if not isinstance(model, mujoco.MjModel):
        raise InvalidInput(f"model must be a mujoco.MjModel, got {type(model).__name__}")
    limits: list[Any] = [mink.ConfigurationLimit(model)]
    if has_velocity_limits(model):
        limits.append(velocity_limit(model))
    return limits


def planar_links(model: mujoco.MjModel) -> np.ndarray:
    """Link lengths [m] of a planar arm made by :func:`planar_arm_xml`.

    Raises:
        InvalidInput: the model is not such an arm.
    """
    links = _custom_numeric(model, "diffik_links")
    if links is None:
        raise InvalidInput(
            "the model has no 'diffik_links' numeric: expected a planar arm made by "
            "diffik.scenes.planar_arm_xml"
        )
    return links


def joint_names(model: mujoco.MjModel) -> list[str]:
    """Names of the model's joints, in order."""
    return [model.joint(j).name for j in range(model.njnt)]


def velocity_limit(model: mujoco.MjModel, scale: float = 1.0) -> mink.VelocityLimit:
    """A ``mink.VelocityLimit`` from the scene's ``diffik_vmax`` numeric.

    Args:
        model: a diffik scene.
        scale: factor applied to every limit (positive).

    Raises:
        InvalidInput: the scene declares no velocity limits, or the wrong number.
    """
    vmax = scene_vmax(model)
    if vmax is None or vmax.size != model.njnt:
        raise InvalidInput(
            f"the model needs a 'diffik_vmax' numeric with {model.njnt} entries "
            "(one velocity limit [rad/s] per joint)"
        )
    if not (np.isfinite(scale) and scale > 0):
        raise InvalidInput(f"scale must be positive and finite, got {scale!r}")
    names = joint_names(model)
    return mink.VelocityLimit(model, {n: scale * v for n, v in zip(names, vmax, strict=True)})


def write_planar_scenes(directory: Path = SCENES_DIR) -> list[Path]:
    """Regenerate the checked-in planar scenes (planar3, planar7)."""
    written = []
    for name, links in (("planar3", PLANAR3_LINKS), ("planar7", PLANAR7_LINKS)):
        path = directory / f"{name}.xml"
        path.write_text(planar_arm_xml(links, name=name))
        written.append(path)
    return written


if __name__ == "__main__":  # pragma: no cover
    for p in write_planar_scenes():
        print(p)
