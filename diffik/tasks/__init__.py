"""Stage 1 of the data flow: the level entries (tasks, inequality tasks) and their kinds.

:mod:`~diffik.tasks.kinds` states the three kinds of level entry as Protocols, with the
formula each gives the level; the tasks diffik adds to mink's are
:class:`VelocityTask` and :class:`JointTargetTask` (equality),
:class:`HalfPlaneTask` and :class:`JointRangeTask` (inequality); :mod:`~diffik.tasks.frames`
reads frames and parses axes for them.
"""

from .inequality import HalfPlaneTask, JointRangeTask, StepCollisionAvoidanceLimit
from .joint_target import JointTargetTask
from .velocity import VelocityTask

__all__ = [
    "HalfPlaneTask",
    "JointRangeTask",
    "JointTargetTask",
    "StepCollisionAvoidanceLimit",
    "VelocityTask",
]
