"""Every exception diffik raises, in one place.

All derive from :class:`DiffIKError`, so ``except diffik.DiffIKError`` catches
anything the library raises on purpose. Input errors also derive from
``ValueError`` so that generic callers that expect one keep working.
Messages name the bad value and what was expected.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from types import ModuleType
from typing import Any


class DiffIKError(Exception):
    """Base class of every diffik exception."""


class InvalidInput(DiffIKError, ValueError):
    """An argument has the wrong shape, is non-finite, or is out of range."""


class UnknownScene(InvalidInput):
    """A scene name that is none of: a shipped scene, ``planarN``, a readable MJCF path,
    a MuJoCo Menagerie robot name.

    Attributes:
        name: the name asked for.
        available: the shipped scene names.
        note: what the message adds about Menagerie names (close matches, or the
            extra to install), if anything.
    """

    def __init__(self, name: str, available: Iterable[str], note: str | None = None):
        self.name = name
        self.available = sorted(available)
        self.note = note
        shipped = ", ".join(self.available) or "(no shipped scenes found)"
        super().__init__(
            f"unknown scene {name!r}: expected one of {shipped}, "
            "'planarN' (a generated N-link planar arm), a path to an MJCF file "
            "or a MuJoCo Menagerie robot name" + (f" ({note})" if note else "")
        )


class RobotUnavailable(DiffIKError):
    """A MuJoCo Menagerie robot that exists but cannot be loaded here: its download
    failed, ``MENAGERIE_ROOT`` lacks its folder, or its model does not compile.

    Attributes:
        name: the robot (``"unitree_g1"``, or ``"unitree_g1:g1"`` with an entry point).
        reason: why it cannot be loaded.
    """

    def __init__(self, name: str, reason: str):
        self.name = name
        self.reason = reason
        super().__init__(f"MuJoCo Menagerie robot {name!r} is unavailable: {reason}")


class MissingExtra(DiffIKError, ImportError):
    """A feature needs an optional dependency that is not installed: the message names
    the extra of diffik that installs it (``pip install 'diffik[viz]'``).

    The core (``pip install diffik``) solves, runs the loop and prints; figures and
    videos need ``viz``, ``diffik bench`` needs ``bench``, ``--scheduler`` needs
    ``dask``. Also an :class:`ImportError`, for callers that catch one.

    Attributes:
        module: the module that could not be imported (``"matplotlib"``).
        extra: the extra of diffik that installs it (``"viz"``).
        feature: what needs it (``"figures"``).
    """

    def __init__(self, module: str, extra: str, feature: str):
        self.module = module
        self.extra = extra
        self.feature = feature
        super().__init__(
            f"{module} is not installed (needed for {feature}): pip install 'diffik[{extra}]'",
            name=module,
        )


def import_extra(module: str, extra: str, feature: str) -> ModuleType:
    """Import ``module`` of an optional extra, or raise :class:`MissingExtra`.

    Args:
        module: the module (``"matplotlib.figure"``); its top-level package is named in
            the error.
        extra: the extra of diffik that installs it (``"viz"``).
        feature: what needs it, for the message (``"figures"``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtra(module.split(".")[0], extra, feature) from exc


class UnknownSolver(InvalidInput):
    """A solver name that is not installed or not known."""

    def __init__(self, name: str, available: Iterable[str]):
        self.name = name
        self.available = sorted(available)
        super().__init__(
            f"unknown solver {name!r}: installed solvers are {', '.join(self.available)}"
        )


class UnknownFrame(InvalidInput):
    """A frame (site, body, geom) name that the model does not have."""

    def __init__(self, name: str, frame_type: str, available: Iterable[str]):
        self.name = name
        self.frame_type = frame_type
        self.available = sorted(available)
        super().__init__(
            f"unknown {frame_type} {name!r}: the model's {frame_type}s are "
            f"{', '.join(self.available) or '(none)'}"
        )


class StackMismatch(InvalidInput):
    """A standard stack (:mod:`diffik.robots.stacks`) that does not fit the model: the frames it
    needs (feet, hands, grippers, an end effector) are not there. The message names what
    was looked for and what the model has."""


class UnsupportedJoint(InvalidInput):
    """A joint type diffik does not support (free and ball joints)."""


class LimitsNotSupported(DiffIKError):
    """A backend that cannot honour inequality rows was given some."""


class InfeasibleLimits(DiffIKError):
    """The hard limits contradict each other: no velocity satisfies them all."""


class SolverFailure(DiffIKError):
    """A backend failed to solve a level.

    Attributes:
        solver: the solver name.
        level: index of the level that failed (0 is the highest priority), or
            ``None`` when the whole hierarchy is solved in one call.
        problem: the problem handed to the solver (for debugging), if any.
        detail: what the solver reported.
    """

    def __init__(
        self,
        solver: str,
        level: int | None,
        detail: str,
        problem: Any = None,
    ):
        self.solver = solver
        self.level = level
        self.problem = problem
        self.detail = detail
        where = "the hierarchy" if level is None else f"level {level + 1}"
        super().__init__(f"solver {solver!r} failed on {where}: {detail}")


class TargetNotSet(InvalidInput):
    """A task was evaluated before its target was given (call ``set_target`` first).

    An input error like any other: inside a level, :func:`diffik.build_hierarchy` and
    :class:`diffik.IKSolver` raise it with the level and entry in front of the message
    (``"level 2, entry 1 (PostureTask): ..."``), for diffik's tasks and mink's alike.
    """


class UnsupportedActuator(InvalidInput):
    """An actuator the simulation cannot drive from a joint velocity (actuated mode needs
    position or velocity servos on hinge or slide joints)."""


class SimulationUnstable(DiffIKError):
    """MuJoCo reported non-finite or huge accelerations during a simulated run."""
