"""Stage 2: from level entries to a strict-priority problem as plain arrays.

Rows of each entry (:mod:`~diffik.hqp.rows`; mink's common tasks' rows straight from
MuJoCo, :mod:`~diffik.hqp.task_rows`), the hard limits as rows and boxes
(:mod:`~diffik.hqp.hard_rows`, :mod:`~diffik.hqp.box_limits`, recovery into the range
:mod:`~diffik.hqp.range_recovery`, conflicts :mod:`~diffik.hqp.conflicts`), the problem
and what a solve reports (:mod:`~diffik.hqp.problem`, :mod:`~diffik.hqp.results`), the
builder (:mod:`~diffik.hqp.build`), the reference maths (:mod:`~diffik.hqp.projector`) and
the reference problems of tests and benchmarks (:mod:`~diffik.hqp.problems`).
Imports :mod:`diffik.tasks`, never :mod:`diffik.solve`.
"""
