"""The backend registry: solver names, their settings and tolerances, dispatch.

Three backends solve a :class:`~diffik.solve.api.Hierarchy`:

- ``"hdaqp"``: DAQP's native hierarchy, one call (:mod:`diffik.solve.backends.hdaqp`);
- ``"closed-form"``: the recursive projector, no inequalities
  (:mod:`diffik.solve.backends.closed_form`);
- any installed ``qpsolvers`` name: the cascade, one QP per level
  (:mod:`diffik.solve.backends.cascade`).

:data:`SOLVERS` is the one table of what diffik passes to each qpsolvers solver
and the tolerance the tests hold it to; the settings are defaults, a caller's
own keyword settings override them.

**The registry imports no backend.** Each backend module ends with a call of
:func:`register` (``register("hdaqp", solve_hdaqp)``), and
:mod:`diffik.solve.backends` imports the three modules; every import then points one
way: backends -> registry, fallback -> registry, API -> fallback -> registry.

Adding a backend:

1. write ``diffik/solve/backends/<name>.py`` with ``solve_<name>(hierarchy, solver,
   **settings) -> dq`` (raise :class:`~diffik.exceptions.SolverFailure` on a failure,
   never return a non-finite step unchecked) and end it with ``register("<kind>",
   solve_<name>)``;
2. import it in ``diffik/solve/backends/__init__.py``;
3. name it in :func:`available_solvers` and :func:`backend_of`, and table its settings
   and tolerance in :data:`SOLVERS` (the tests hold it to that tolerance);
4. add it to ``tests/solve/test_hqp_backends.py``'s comparison with the closed form.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import qpsolvers

from ..exceptions import InvalidInput, UnknownSolver
from ..validate import check_scalar

if TYPE_CHECKING:
    from ..hqp.problem import Hierarchy


@dataclass(frozen=True)
class SolverSpec:
    """How diffik drives one solver.

    Attributes:
        settings: default keyword settings passed to the solver.
        tolerance: the worst ``|dq - dq_closed_form|_inf`` [rad] the tests accept.
        tight: whether the solver meets the closed form to 1e-6 or better, reliably.
        note: what was measured, and why the settings.
    """

    settings: dict[str, Any] = field(default_factory=dict)
    tolerance: float = 1e-6
    tight: bool = True
    note: str = ""


#: Solvers that need a positive-definite Hessian: the Goldfarb-Idnani dual methods
#: (quadprog, pyqpmad), DAQP's dual active set, and ECOS through qpsolvers' Cholesky
#: (SOCP) reformulation. The others accept semi-definite ones.
POSITIVE_DEFINITE = frozenset({"daqp", "hdaqp", "quadprog", "pyqpmad", "ecos"})


#: Tight threshold: a solver is "tight" when its tolerance is this or better.
TIGHT = 1e-6

#: Settings and tolerances per solver. A tolerance ``tol`` means the tests accept
#: ``|dq - dq_ref|_inf <= tol * max(1, |dq_ref|_inf)`` [rad] against the closed form, and
#: level residuals within ``10 tol`` (relative) of exact bounded least squares.
#: "measured" (benchmarks/solver_accuracy.py) gives the worst relative error "free":
#: against the closed form over 344 problems without active inequalities (random
#: hierarchies of 2 to 4 levels, nv 3 to 10, projected condition numbers below 100;
#: the seed's levels on planar3 and planar7, seed and masked; arm7 pose over posture);
#: and "limits": the level residuals of 50 two-level problems with an active box
#: against an exhaustive active-set search; "arm": failures over 320 steps of planar
#: arms (3, 6, 9 links) at their velocity limit with 2 or 3 levels, the degenerate
#: vertices where all joints sit at a bound (tight = accurate and no failure there);
#: "property": the worst relative level-residual error and failures over 2600 random
#: hierarchies of raw rows (nv 3 to 9, 2 or 3 levels, a rank-deficient level 30 % of the
#: time, a velocity box; seeds 0 to 2599 of tests/solve/test_cascade_property.py) against
#: an exact lexicographic reference (tests/helpers/lexicographic.py: bounded least
#: squares, then each level solved on its active set and proved optimal by its KKT
#: conditions; issue 11's nineteenth session; before it, a reference good to about 1e-6 on
#: the levels below the first).
#: ``regularization`` is the cascade's own
#: option (weight on the directions a level leaves free, relative to sigma_1^2; it
#: never biases a level's optimum without active inequalities, and biases it by about
#: its own size with them).
SOLVERS: dict[str, SolverSpec] = {
    # DAQP's hierarchy stops at primal_tol = 1e-6 by default (free: 3.3e-6). sing_tol
    # 1e-13 (default 3.7e-11): flag 3 on humanoid steps otherwise
    # (diffik.solve.backends.hdaqp notes;
    # unitree_g1 with feet+CoM, palms, posture: 493 of 1000 loop steps failed, then 0).
    # rho_soft 1e-8 (default 1e-6): DAQP's soft levels trade their residual against the
    # lower ones by about rho_soft; with the polish (diffik.solve.backends.hdaqp notes) the robot
    # benchmark's level-1 drift went from 1.1e-6 (unitree_h1) and 3.5e-6 (aloha) to
    # below 1e-10 on all four robots, 0 failed steps of 3600 (unitree_g1 had 55 flag-3
    # steps in 900 with the retry at 1e-8; the retry is now 1e-7); with the levels the
    # limits leave optimal eliminated first (diffik.solve.backends.hdaqp_reduce), 1e-17 on
    # the humanoids and the iiwa, 4e-11 on aloha (the checked-in run of issue 11).
    # solver_accuracy.py measures 1.2e-14 free and 9.5e-16 with limits (the note's 1.5e-8
    # and 2.5e-12 were from before the reduction and the polish). With the last level solved
    # again on the optima above and the comparison favouring the exact candidate
    # (diffik.solve.backends.hdaqp_polish.compare), the step of the four robots' closed loops is
    # within 3e-14 of quadprog's and pyqpmad's cascades wherever they agree
    # (tests/test_real_robots.py; before, 5.5e-8 off on unitree_g1). The tolerance stays
    # 1e-7: it also sets the step check's allowed excess (fallback.violation_tolerance).
    "hdaqp": SolverSpec(
        {"primal_tol": 1e-10, "sing_tol": 1e-13, "rho_soft": 1e-8},
        1e-7,
        True,
        "free 1.2e-14, limits 9.5e-16, arm 0/320; property 6.0e-13, 0/2600; robots: the"
        " cascades' step to 3e-14",
    ),
    "closed-form": SolverSpec({}, 1e-10, True, "the reference itself"),
    # DAQP accepts limit violations up to its primal_tol = 1e-6 (measured 1.3e-7 on a
    # 6-link arm at its velocity limit), hence 1e-6; a tighter primal_tol makes it call
    # feasible degenerate level QPs infeasible (1e-10: 27 of 320 arm steps, 1e-8: 13; both
    # at regularization 1e-9).
    # With the cascade's default regularization 1e-9 it also called 2 of 300 random box
    # hierarchies' level 2 infeasible ("no solution found": a degenerate vertex, z = 0
    # feasible, Hessian eigenvalues 1e-8); regularization 1e-7: 0 of 600, the level
    # residuals within 1.4e-6 of the lexicographic reference (property test), limits 1.9e-7.
    # primal_tol 1e-8 (with regularization 1e-7): at the default 1e-6 a unitree_g1 loop
    # step (tests/test_real_robots.py) passed a joint 1.04e-6 rad beyond its range and
    # the 3 rad/s velocity limit by 9.4e-5 rad/s; at 1e-8: 9.6e-9 rad and 6e-7 rad/s, the
    # figures below unchanged (solver_accuracy.py: 0 failures, arm 0/320; property 0/600;
    # 2 of 2600, level-2 QPs DAQP called infeasible at z = 0, its optimum: solved there
    # since the nineteenth session, cascade_qp._zero_optimal).
    # An answer that leaves a level above the last nearly met is polished (cascade._debiased,
    # issue 11's seventeenth session): the property test's level 1 within 6.3e-14 of the
    # reference over seeds 0 to 599 (1.6e-7 before), the lower levels 1.4e-6 as before;
    # unitree_h1's captured feet and CoM 1.8e-17 (4.1e-6 before). No refine (the
    # reference cascades' re-solves, cascade._refined; issue 11's eighteenth session):
    # with refine 2 the property test's lower levels stay at 1.4e-6 (level 1 5.0e-14;
    # 2.7e-7 against the exact reference of the nineteenth session, seeds 0 to 599),
    # and DAQP's calls a step went from 0.64 to 1.26 on arm7-seed and from 0.30 to 0.87
    # on the iiwa's benchmark loops, where this cascade's speed target is 1.0 x mink.
    "daqp": SolverSpec(
        {"regularization": 1e-7, "primal_tol": 1e-8},
        1e-6,
        True,
        "free 5.7e-13, limits 1.9e-7, arm 0/320, violations 1.3e-7; property 3.3e-6, 0/2600",
    ),
    # Goldfarb-Idnani fails on degenerate vertices unless they are opened by 1e-10 rad
    # (diffik.solve.backends.cascade_rows.locked_rows: 9 of 80 arm steps at the velocity
    # limit, then 0).
    # Its Cholesky refused a level Hessian with a kept singular value below ~1e-8 sigma_1
    # ("matrix P is not positive definite"); the cascade floors such eigenvalues
    # (diffik.solve.backends.cascade.PD_FLOOR).
    # A pinned dof (lb == ub) as two opposite rows made it report "constraints are
    # inconsistent" on 12 of 100 stretched planar3 steps with joint 1 pinned (the
    # range-recovery step of tests/test_robust_limits.py among them); the cascade fixes
    # pinned directions before level 1 (cascade_rows.pinned_start): 0 of 100
    # (tests/solve/test_cascade_pinned.py).
    # With a row held, its regularization biased a level by about sqrt(mu) |N^T z|:
    # unitree_h1's captured feet and CoM (tests/data/h1_cascade_bias.npz) 1.5e-6 above
    # their optimum; refine 2 (cascade._refined, issue 11's eighteenth session): 5.4e-13.
    # Its relax lets the step over the box by up to 5e-10, which buys a lower level up to
    # 1.6e-6 against the property test's exact reference (seed 1962; 2.2e-13 for pyqpmad).
    "quadprog": SolverSpec(
        {"relax": 1e-10, "refine": 2},
        1e-8,
        True,
        "free 5.2e-13, limits 1.9e-9, arm 0/320; property 1.6e-6 (its relax), 0/2600",
    ),
    # On fuzzed Menagerie steps (benchmarks/fuzz_stacks.py --reference, issue 11's
    # sixteenth session) its cascade found no solution on 22 of 7,500 iiwa and G1
    # steps, at level 2 or 3: degenerate vertices, which quadprog's relax opens (here that
    # relax cost the posture 3e-7 at 1e-12 and 3e-5 at 1e-10; not given, so the two
    # references keep their own biases).
    # refine 2 as quadprog's (its bias the same, 1.5e-6 on unitree_h1's captured steps);
    # with a re-solve that ties its level kept (nineteenth session) the property test's
    # lower levels went from 3.3e-8 to 2.2e-13 of the exact reference.
    "pyqpmad": SolverSpec(
        {"refine": 2},
        1e-8,
        True,
        "free 3.4e-13, limits 1.9e-9, arm 0/320; property 2.2e-13, 0/2600",
    ),
    # At its defaults CVXOPT's interior point stops at 8.3e-6 with limits.
    "cvxopt": SolverSpec(
        {"abstol": 1e-12, "reltol": 1e-12, "feastol": 1e-12},
        1e-8,
        False,
        "free 5.8e-13, limits 1.9e-9; arm: 0/320, 1/320 on the tests' arms",
    ),
    # At its defaults (1e-8) Clarabel left level 2 of the property test 7.3e-5 from the
    # lexicographic optimum (the 3.5e-6 on level 1); at 1e-12 gaps and feasibility
    # alone it stops "AlmostSolved" on 83 of 300; with tol_ktratio and its static
    # regularization at 1e-12 too: 1.9e-8, 0 failures in 600.
    "clarabel": SolverSpec(
        {
            "tol_gap_abs": 1e-12,
            "tol_gap_rel": 1e-12,
            "tol_feas": 1e-12,
            "tol_ktratio": 1e-12,
            "static_regularization_constant": 1e-12,
        },
        1e-6,
        False,
        "free 5.9e-13, limits 1.9e-9, arm 0/320; property 1.9e-8, 0/600; not tight: on"
        " unitree_g1's first step (feet+CoM, palms, posture) it stops 'AlmostSolved' on level"
        " 2 (static regularization 1e-10 or 1e-8: level 3 or 1; tests/test_real_robots.py)",
    ),
    # PIQP at eps 1e-10 misses the lexicographic optimum of the property test by up to
    # 2.8e-5 (level 2 of 600 random box hierarchies, tests/solve/test_cascade_property.py);
    # at eps and duality gaps 1e-12 it meets it to 1.4e-8 but hits its iteration limit
    # on 1 of 344 free problems and 3 of 320 arm steps (max_iter 2000). Not tight.
    "piqp": SolverSpec(
        {"eps_abs": 1e-10, "eps_rel": 1e-10},
        1e-6,
        False,
        "free 5.7e-9, limits 8.5e-8, arm 0/320; lexicographic (property) 2.8e-5",
    ),
    # QPALM stalls at its iteration limit on degenerate vertices (10000 or 100000).
    "qpalm": SolverSpec(
        {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000},
        1e-7,
        False,
        "free 1.7e-10, limits 1.9e-9 (defaults: 2e-4, 3e-4); arm: 0/320, 3/320 on the tests' arms",
    ),
    # SCS stops at "solved inaccurate" on degenerate vertices (6 of 64); those answers
    # are accepted when primal feasible (diffik.solve.backends.cascade_qp.INACCURATE_OK).
    "scs": SolverSpec(
        {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iters": 20000},
        1e-7,
        False,
        "free 1.1e-9, limits 2.2e-8, arm 0/320 (defaults: 1.2e-2); not tight: the benchmark's"
        " arm7-seed loop hits max_iters on level 2 in 14 % of its steps",
    ),
    # OSQP flags the nearly flat directions as dual infeasible unless told not to.
    "osqp": SolverSpec(
        {
            "eps_abs": 1e-10,
            "eps_rel": 1e-10,
            "eps_dual_inf": 1e-30,
            "polishing": False,  # polishing prints to stdout and did not help here
            "raise_error": False,
            "max_iter": 100000,
            "rho": 1.0,  # the default 0.1 stalls on degenerate vertices (1 of 64)
        },
        1e-7,
        False,
        "free 4.3e-9, limits 2.0e-9; arm: 6/320 (max_iter reached)",
    ),
    # ProxQP's preconditioner triggers false dual-infeasibility reports (21 of 344);
    # it still reports levels with Hessian eigenvalues below ~1e-4 dual infeasible, and
    # feasible limit problems primal infeasible: 2 of 50 box problems, 5 of 30 steps of
    # a 3-link arm at its velocity limit (with the preconditioner: 3 and 0; no setting
    # tried avoids both). Accurate when it answers, but not reliable: not "tight".
    "proxqp": SolverSpec(
        {"eps_abs": 1e-12, "eps_rel": 0.0, "compute_preconditioner": False},
        1e-6,
        False,
        "free 1.7e-10, limits 5.8e-9; 2/394 and arm 20/320 false infeasibility reports",
    ),
    # HiGHS regularizes its QPs by 1e-7 by default (free: 7.1e-5), and without our
    # regularization of 1e-6 it misses arm7 by 4e-2; it stops near 1e-5.
    "highs": SolverSpec(
        {
            "qp_regularization_value": 0.0,
            "regularization": 1e-6,
            "dual_feasibility_tolerance": 1e-10,
            "primal_feasibility_tolerance": 1e-10,
            "optimality_tolerance": 1e-10,
            "kkt_tolerance": 1e-10,
        },
        1e-4,
        False,
        "free 8.5e-6, limits 1.9e-6, arm 0/320",
    ),
    # ECOS solves the QP as an SOCP through a Cholesky factor of the Hessian: it needs
    # a regularized Hessian (1e-9: 1 failure in 344) and stays near 1e-5; at 1e-10
    # tolerances it fails 2 of 50 limit problems.
    "ecos": SolverSpec(
        {"abstol": 1e-9, "reltol": 1e-9, "feastol": 1e-9, "regularization": 1e-6},
        1e-4,
        False,
        "free 3.3e-5, limits 3.6e-6, arm 1/320",
    ),
}

#: Backends that solve a whole hierarchy natively in one call.
NATIVE = ("hdaqp",)


def describe() -> list[dict[str, Any]]:
    """One record per available solver: what ``diffik solvers`` prints.

    Keys: ``name``, ``backend``, ``native_hierarchy`` (one call for the whole
    hierarchy), ``positive_definite`` (needs a positive-definite Hessian),
    ``matrices`` ("dense", "sparse" or "none"), ``tolerance``, ``tight``, ``note``.
    """
    rows = []
    for name in available_solvers():
        sp = spec(name)
        backend = backend_of(name)
        if backend == "cascade":
            matrices = "dense" if name in qpsolvers.dense_solvers else "sparse"
        else:
            matrices = "dense" if backend == "hdaqp" else "none"
        rows.append(
            {
                "name": name,
                "backend": backend,
                "native_hierarchy": name in NATIVE,
                "positive_definite": name in POSITIVE_DEFINITE,
                "matrices": matrices,
                "tolerance": sp.tolerance,
                "tight": name in tight_solvers(),
                "note": sp.note,
            }
        )
    return rows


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
    if solver in qpsolvers.available_solvers:  # (no copy: called at every solve)
        return "cascade"
    raise UnknownSolver(solver, available_solvers())


#: The registry: backend kind (``"hdaqp"``, ``"closed-form"``, ``"cascade"``) -> its solve
#: function ``impl(hierarchy, solver, **settings) -> dq``, filled by :func:`register` when
#: :mod:`diffik.solve.backends` is imported (not a cache: written once per kind).
_BACKENDS: dict[str, Callable[..., np.ndarray]] = {}


#: Per backend kind, its check of a call's options (:func:`check_options`), filled by
#: :func:`register` as :data:`_BACKENDS` is.
_OPTION_CHECKS: dict[str, Callable[[str, dict[str, Any]], None]] = {}


def register(
    kind: str,
    impl: Callable[..., np.ndarray],
    check: Callable[[str, dict[str, Any]], None],
) -> None:
    """Make ``impl(hierarchy, solver, **settings) -> dq`` the backend ``kind``, and
    ``check(solver, options)`` its check of a call's options (raises InvalidInput).

    Called once by each backend module (:mod:`diffik.solve.backends`).
    """
    _BACKENDS[kind] = _with_defaults(impl)
    _OPTION_CHECKS[kind] = check


def own_keywords(impl: Callable[..., np.ndarray]) -> frozenset[str]:
    """A backend's own keywords, read off its signature (``damping``, ...): its other
    options are its QP solver's settings."""
    return _own(inspect.signature(impl).parameters)


def _own(parameters: Mapping[str, inspect.Parameter]) -> frozenset[str]:
    return frozenset(
        name
        for name, parameter in parameters.items()
        if parameter.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
        and name not in ("hierarchy", "solver")
    )


def solver_settings(impl: Callable[..., np.ndarray], options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` less ``impl``'s own keywords, which are checked by their defaults'
    types: a bool default takes True or False, a float one a finite number >= 0.

    Raises:
        InvalidInput: a bad value of an own keyword.
    """
    parameters = inspect.signature(impl).parameters
    own = _own(parameters)
    for name in own & options.keys():
        default, value = parameters[name].default, options[name]
        if isinstance(default, bool) and not isinstance(value, bool):
            raise InvalidInput(f"{name} must be True or False, got {value!r}")
        if isinstance(default, float):
            check_scalar(value, name, "finite and >= 0", nonneg=True)
    return {k: v for k, v in options.items() if k not in own}


def check_options(solver: str, options: Mapping[str, Any]) -> None:
    """InvalidInput unless ``solver``'s backend takes ``options`` (its own keywords, and
    the solver's settings tried on a one-variable QP): checked when the solve is set up
    (once per :class:`diffik.IKSolver`; at each functional call that passes options), not
    when a limit first makes the backend call its QP solver, perhaps thousands of steps
    into a run. A setting that makes the solver fail (an iteration cap of 1) is no input
    error: the fallback policy handles the failures.

    Raises:
        UnknownSolver: ``solver`` is not available. InvalidInput: an option it does not
            take, or a value it refuses.
    """
    kind = backend_of(solver)
    if options:
        _OPTION_CHECKS[kind](solver, dict(options))


def _with_defaults(impl: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """``impl`` with the tabled settings of the solver it is called for (:data:`SOLVERS`)
    under the caller's options."""

    def run(hierarchy: Hierarchy, name: str, **options: Any) -> np.ndarray:
        sp = SOLVERS.get(name)
        defaults = _NO_SETTINGS if sp is None else sp.settings
        if options:
            return impl(hierarchy, name, **{**defaults, **options})
        return impl(hierarchy, name, **defaults)

    return run


#: The settings of an untabled solver: none (read-only).
_NO_SETTINGS: Mapping[str, Any] = MappingProxyType({})


def get_backend(solver: str) -> tuple[str, Callable[..., np.ndarray]]:
    """``(backend name, run)`` with ``run(hierarchy, solver, **options) -> dq``.

    ``run`` applies the solver's tabled settings (:data:`SOLVERS`) under the caller's
    options.

    Raises:
        UnknownSolver: ``solver`` is not an available name.
    """
    if not isinstance(solver, str):
        raise UnknownSolver(repr(solver), available_solvers())
    backend = backend_of(solver)
    return backend, _BACKENDS[backend]
