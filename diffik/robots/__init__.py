"""Standard stacks for real robots: the model read (end effectors, feet, hands), the stacks.

Depends on :mod:`diffik.tasks` and :mod:`diffik.scenes` only; :func:`make_stack` gives the
levels and limits that :mod:`diffik.solve` and :mod:`diffik.loop` take.
"""
