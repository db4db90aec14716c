"""The backend registry: solver names, their settings and tolerances, dispatch.

Three backends solve a :class:`~diffik.hierarchy.Hierarchy`:

- ``"hdaqp"``: DAQP's native hierarchy, one call (:mod:`diffik.hdaqp`);
- ``"closed-form"``: the recursive projector, no inequalities (:mod:`diffik.closed_form`);
- any installed ``qpsolvers`` name: the cascade, one QP per level (:mod:`diffik.cascade`).

:data:`SOLVERS` is the one table of what diffik passes to each qpsolvers solver
and the tolerance the tests hold it to; the settings are defaults, a caller's
own keyword settings override them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import qpsolvers

from .exceptions import UnknownSolver

if TYPE_CHECKING:
    from .hierarchy import Hierarchy


@dataclass(frozen=True)
class SolverSpec:
    """How diffik drives one solver.

    Attributes:
        settings: default keyword settings passed to the solver.
        tolerance: the worst ``|dq - dq_closed_form|_inf`` [rad] the tests accept.
        tight: whether the solver meets the closed form to 1e-6 or better.
        note: what was measured, and why the settings.
    """

    settings: dict[str, Any] = field(default_factory=dict)
    tolerance: float = 1e-6
    tight: bool = True
    note: str = ""


#: Tight threshold [rad]: a solver is "tight" when it meets the closed form this well.
TIGHT = 1e-6

#: Settings and tolerances per solver. "measured" is the worst ``|dq - dq_cf|_inf``
#: over the test problems (planar3, planar7, random array hierarchies).
SOLVERS: dict[str, SolverSpec] = {
    "hdaqp": SolverSpec({}, 1e-8, True, "one daqp.solve call"),
    "closed-form": SolverSpec({}, 1e-10, True, "the reference itself"),
    "daqp": SolverSpec({}, 1e-8, True, "dual active set, exact to round-off"),
    "quadprog": SolverSpec({}, 1e-8, True, "Goldfarb-Idnani, exact to round-off"),
    "proxqp": SolverSpec({"eps_abs": 1e-10, "eps_rel": 0.0}, 1e-6, True, ""),
    "osqp": SolverSpec(
        {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True, "max_iter": 100000}, 1e-6, True, ""
    ),
    "clarabel": SolverSpec({"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10}, 1e-6, True, ""),
    "piqp": SolverSpec({"eps_abs": 1e-10, "eps_rel": 1e-10}, 1e-6, True, ""),
    "highs": SolverSpec({}, 1e-6, True, ""),
    "scs": SolverSpec({"eps_abs": 1e-9, "eps_rel": 1e-9}, 1e-5, False, ""),
    "qpalm": SolverSpec({"eps_abs": 1e-10, "eps_rel": 1e-10}, 1e-6, True, ""),
    "ecos": SolverSpec({}, 1e-6, True, ""),
    "cvxopt": SolverSpec({}, 1e-6, True, ""),
    "pyqpmad": SolverSpec({}, 1e-8, True, ""),
}

#: Backends that solve a whole hierarchy natively in one call.
NATIVE = ("hdaqp",)


def _qp_names() -> list[str]:
    return list(qpsolvers.available_solvers)


def available_solvers() -> list[str]:
    """Every solver name that works on this machine: diffik's own and qpsolvers'."""
    return ["closed-form", "hdaqp", *sorted(_qp_names())]


def spec(solver: str) -> SolverSpec:
    """The :class:`SolverSpec` of an available solver (a default one if untabled)."""
    if solver not in available_solvers():
        raise UnknownSolver(solver, available_solvers())
    return SOLVERS.get(solver, SolverSpec(tolerance=1e-5, tight=False, note="not tabled"))


def tolerance(solver: str) -> float:
    """Worst ``|dq - dq_closed_form|_inf`` [rad] the tests accept from ``solver``."""
    return spec(solver).tolerance


def tight_solvers() -> list[str]:
    """The available solvers that meet the closed form to :data:`TIGHT` or better."""
    return [s for s in available_solvers() if spec(s).tight and spec(s).tolerance <= TIGHT]


def backend_of(solver: str) -> str:
    """``"hdaqp"``, ``"closed-form"`` or ``"cascade"`` for an available solver name."""
    if solver in ("hdaqp", "closed-form"):
        return solver
    if solver in _qp_names():
        return "cascade"
    raise UnknownSolver(solver, available_solvers())


def get_backend(solver: str) -> tuple[str, Callable[..., np.ndarray]]:
    """``(backend name, run)`` with ``run(hierarchy, solver, **options) -> dq``."""
    if not isinstance(solver, str):
        raise UnknownSolver(repr(solver), available_solvers())
    backend = backend_of(solver)
    if backend == "hdaqp":
        from .hdaqp import solve_hdaqp

        return backend, solve_hdaqp
    if backend == "closed-form":
        from .closed_form import solve_closed_form

        return backend, solve_closed_form
    from .cascade import solve_cascade

    defaults = SOLVERS.get(solver, SolverSpec()).settings

    def run(hierarchy: Hierarchy, name: str, **options: Any) -> np.ndarray:
        return solve_cascade(hierarchy, name, **{**defaults, **options})

    return backend, run
