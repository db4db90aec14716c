"""The solver backends: closed form, cascade of QPs (qpsolvers), hierarchical DAQP.

The one module that imports the implementations: each registers itself with
:func:`diffik.solve.registry.register` when imported.
"""

from . import cascade, closed_form, hdaqp

__all__ = ["cascade", "closed_form", "hdaqp"]
