"""Stage 3: solve a hierarchy: the registry, the backends, the fallback, the API, IKSolver.

The registry (:mod:`~diffik.solve.registry`) imports no backend; each backend module of
:mod:`diffik.solve.backends` registers itself, and importing this package imports them
(so any ``import diffik.solve.<module>`` finds every backend registered).
"""

from . import backends

__all__ = ["backends"]
