"""The seed's reference figures: its two experiments as it printed them, and the exact answer.

The seed (the null-space notebook this project grew from) ran, on the planar arm with
links 5, 4, 3 m, ``dq = alpha pinv(J) dx + beta P M (q_des - q)`` with
``alpha = beta = 0.8``, ``dx`` clamped to 2 m, stopping when ``|dx| < 1e-3`` and
``|dq| < 1e-3``. These are its figures, run as written (re-indented), kept here so that the
tests, the benchmarks and the CLI's checks read them from the repository:

- **Experiment 1**: start ``q = 0``, target (3, 3), ``q_des = 0``, mask (1, 1, 1): it
  stops after :data:`EXP1_ITERATIONS` iterations at :data:`EXP1_Q` (the tip at
  :data:`EXP1_TIP`, error 4.07e-5 m), the error trace starting :data:`EXP1_TRACE_HEAD`.
  Its exact fixed point, the minimum-norm joints that reach (3, 3) (a constrained
  minimization, stationary to 1e-16), is :data:`FIXED_POINT`, ``|q|^2 =``
  :data:`FIXED_POINT_NORM2`; the seed stops within 1e-5 rad of it.
- **Experiment 2** (the self-motion manifold): mask (0, 0, 1), 100 targets of the third
  joint in ``linspace(-pi, pi, 100)``, each warm-started from the last:
  :data:`EXP2_TOTAL_ITERATIONS` iterations in all (:data:`EXP2_ITERATIONS_RANGE` a target,
  median :data:`EXP2_MEDIAN_ITERATIONS`), every tip error below :data:`EXP2_MAX_TIP_ERROR`
  m, the third joint within 1e-3 rad of its target for :data:`EXP2_WITHIN_1E3` of the
  100 (worst :data:`EXP2_WORST_JOINT_ERROR` rad); the first point (q3 target ``-pi``) is
  :data:`EXP2_FIRST_POINT`.
- The unreachable target (20, 0) (the arm reaches 12 m): the seed oscillates with an
  error between 8 and 15 m and never stops.

Lengths [m], angles [rad].
"""

from __future__ import annotations

#: The seed's arm: link lengths [m].
LINKS = (5.0, 4.0, 3.0)
#: Experiment 1's target [m].
TARGET = (3.0, 3.0)
#: The seed's gains (tip and secondary step) and its clamp of ``|dx|`` [m].
GAIN = 0.8
MAX_MOVE = 2.0

#: Experiment 1: the seed's final joints [rad], tip [m], iterations, first errors [m].
EXP1_Q = (-0.48308608737933123, 1.756662755140693, 1.3452202776964834)
EXP1_TIP = (2.999999703648058, 2.9999592757268956)
EXP1_ITERATIONS = 18
EXP1_TRACE_HEAD = (9.4868, 9.3283, 11.2173, 5.4065, 8.7816, 15.1974)
#: The exact fixed point of experiment 1 [rad] (minimum norm reaching (3, 3)) and its |q|^2.
FIXED_POINT = (-0.4830776535, 1.7566590416, 1.3452163841)
FIXED_POINT_NORM2 = 5.1288221279

#: Experiment 2 (the manifold sweep).
EXP2_TOTAL_ITERATIONS = 848
EXP2_ITERATIONS_RANGE = (5, 46)
EXP2_MEDIAN_ITERATIONS = 6
EXP2_MAX_TIP_ERROR = 7.7e-6
EXP2_WITHIN_1E3 = 89
EXP2_WORST_JOINT_ERROR = 4.2e-3
EXP2_FIRST_POINT = (0.64348, 2.50870, -3.13803)

#: The unreachable target of the seed's notes [m].
UNREACHABLE_TARGET = (20.0, 0.0)
