"""One QP through qpsolvers, as the cascade needs it: matrices, failures, statuses.

``minimize 1/2 x^T P x + q^T x subject to G x <= h``: sparse matrices for the solvers
that take only sparse ones (no per-call conversion or warning in qpsolvers), a far box
for the solvers that qpsolvers would otherwise hand to SciPy's LSQR, and a
:class:`~diffik.exceptions.SolverFailure` carrying the level and the problem when the
solver fails.

**DAQP without the wrapper's overhead.** qpsolvers' DAQP interface
(``qpsolvers/solvers/daqp_.py``) builds a ``Problem``, checks and unpacks it, stacks the
rows, allocates ``blower = -1e30`` and a ``ctypes.c_int`` sense array (a dtype
conversion from ctypes each call), calls ``daqp.solve(H, f, A, bupper, blower, sense,
**settings)`` and wraps the answer in a ``Solution``: 22 us per call here, of which
DAQP's solve is 6. :func:`solve_qp` makes that same ``daqp.solve`` call with the same
arrays (inequality rows only, no box, settings DAQP takes), so the answer is the one
qpsolvers returns, bit for bit (``tests/solve/test_cascade_elimination.py``), with the
failure rule qpsolvers applies (``exitflag > 0`` is found).
"""

from __future__ import annotations

import math
from typing import Any

import daqp
import numpy as np
import qpsolvers
import scipy.optimize
import scipy.sparse as sp

from ...exceptions import SolverFailure

#: Solvers that take dense matrices (the others get ``scipy.sparse.csc_matrix``).
DENSE = frozenset(qpsolvers.dense_solvers)

#: qpsolvers hands unconstrained problems of these solvers to SciPy's LSQR instead
#: (inaccurate on our nearly singular Hessians); they get the far box ``|x|_inf <= FAR``.
NO_UNCONSTRAINED = frozenset({"clarabel", "scs"})
#: Solvers whose "solved inaccurate" answers are accepted when primal feasible to
#: INACCURATE_FEAS (relative).
INACCURATE_OK = frozenset({"osqp", "scs"})
INACCURATE_FEAS = 1e-7
#: The far box [rad]: far beyond any step of a time step, never active.
FAR = 1e6
#: DAQP's own settings (read once from a ``daqp.Model``).
_DAQP_DEFAULTS = daqp.Model().settings
#: The settings ``daqp.solve`` and a ``daqp.Model`` take: with others the cascade's call goes
#: through qpsolvers, and hdaqp's keeps no model.
DAQP_SETTINGS = frozenset(_DAQP_DEFAULTS)


def solve_qp(
    solver: str,
    level: int | None,
    p: np.ndarray,
    q: np.ndarray,
    g: np.ndarray | None,
    h: np.ndarray | None,
    settings: dict[str, Any],
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """One QP ``min 1/2 x^T p x + q^T x s.t. g x <= h``, or :class:`SolverFailure`.

    ``box = (lb, ub)`` (finite) instead of ``g, h``: the rows ``[I; -I] x <= [ub; -lb]``,
    written out for every solver but DAQP, which takes them as its simple bounds.
    """
    fast = solver == "daqp" and settings.keys() <= DAQP_SETTINGS
    if box is not None:
        if fast:
            return _daqp(level, p, q, np.zeros((0, q.shape[0])), box[1], settings, box[0])
        eye = np.eye(q.shape[0])
        g, h = np.vstack([eye, -eye]), np.concatenate([box[1], -box[0]])
    if g is not None and not g.shape[0]:
        g = h = None
    if fast:
        return _daqp(level, p, q, g, h, settings)
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None
    if g is None and solver in NO_UNCONSTRAINED:
        lb, ub = np.full(q.shape, -FAR), np.full(q.shape, FAR)
    if solver not in DENSE:
        p_m: Any = sp.csc_matrix(p)
        g_m: Any = None if g is None else sp.csc_matrix(g)
    else:
        p_m, g_m = p, g
    problem = qpsolvers.Problem(p_m, q, g_m, h, lb=lb, ub=ub)
    try:
        solution = qpsolvers.solve_problem(problem, solver=solver, **settings)
    except Exception as exc:  # qpsolvers and the solvers raise many kinds
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise SolverFailure(solver, level, f"{type(exc).__name__}: {first}", problem) from exc
    x = solution.x
    if x is None or not math.isfinite(float(np.add.reduce(x))):
        raise SolverFailure(solver, level, f"no solution found ({_status(solution)})", problem)
    if not solution.found and not _acceptable(solver, solution, g, h, x):
        raise SolverFailure(solver, level, f"no solution found ({_status(solution)})", problem)
    return np.asarray(x, dtype=float)


def _daqp(
    level: int | None,
    p: np.ndarray,
    q: np.ndarray,
    g: np.ndarray | None,
    h: np.ndarray | None,
    settings: dict[str, Any],
    lb: np.ndarray | None = None,
) -> np.ndarray:
    """qpsolvers' DAQP call without its wrapper (module notes): the same ``daqp.solve``
    (DAQP's defaults ``blower = -1e30``, ``sense = 0`` are qpsolvers' arrays). ``lb``:
    ``g`` has no rows and ``lb <= x <= h`` are DAQP's simple bounds.

    **A degenerate vertex called infeasible.** Where DAQP answers infeasible or cycling
    (:data:`WRONG_AT_ZERO`) although ``x = 0`` meets every row (the cascade's level QPs,
    whose locked rows leave ``z = 0`` feasible by construction) and the call's
    ``primal_tol`` is below DAQP's own, it is called again at :data:`RETRY_TOL_FACTOR`
    times that tolerance, and again, up to DAQP's own. The table's 1e-8 (the registry: a
    tighter one calls more such QPs infeasible) did so on unitree_g1's posture QP, 19
    directions under 74 rows of which 24 active at ``z = 0``
    (``tests/data/g1_daqp_degenerate_levels.npz``, two fuzzed steps with
    ``solver="daqp"``): a named solver's ``SolverFailure`` in 1 of 24 fuzz runs of 150
    steps, 3 of 24 once the cascade's nearly met levels were polished (other states),
    none with one retry at 1e-7; of 60 more at three times the changes' rate one failed
    at 1e-7 too and was solved at 1e-6 (the third QP of the file: 23 rows active, 5e-12
    over them). The retry's answer is no worse than ``x = 0``, which meets every
    row: on the second of those QPs DAQP at 1e-7 answered 4.2e-8 over its rows with an
    objective 8.9e-9 above 0 (SciPy's SLSQP: the optimum is 0 to 1e-22), and 0 is taken.
    Where every retry fails, ``x = 0`` is still the answer if it is the optimum, proved
    by its KKT conditions (:func:`_zero_optimal`): on two of the property test's random
    hierarchies (``tests/solve/test_cascade_property.py``, seeds 1962 and 2306 of 0 to
    2599) a level-2 QP in 4 variables with 5 and 6 rows active at ``z = 0`` was called
    infeasible at every ``primal_tol`` up to 1e-6 (with ``h`` opened by 1e-10 too), where
    ``-q`` is in the cone of those rows' normals (NNLS residual 0): ``z = 0`` is optimal.
    A first call that succeeds is qpsolvers' answer bit for bit, as before."""
    if g is None or h is None:
        g, h = np.zeros((0, q.shape[0])), np.zeros(0)
    try:
        x, flag = daqp_call(p, q, g, h, lb, None, settings)
        if x is None and flag in WRONG_AT_ZERO and _zero_feasible(h, lb):
            tol = settings.get("primal_tol", DAQP_PRIMAL_TOL)
            while x is None and flag in WRONG_AT_ZERO and tol < DAQP_PRIMAL_TOL:
                tol = min(RETRY_TOL_FACTOR * tol, DAQP_PRIMAL_TOL)
                x, flag = daqp_call(p, q, g, h, lb, None, {**settings, "primal_tol": tol})
            if x is not None and 0.5 * float(x @ p @ x) + float(q @ x) > 0.0:
                x = np.zeros(q.size)  # worse than x = 0, which meets every row
            elif x is None and flag in WRONG_AT_ZERO and _zero_optimal(q, g, h, lb):
                x = np.zeros(q.size)
    except Exception as exc:  # as solve_qp's: DAQP raises TypeError, ValueError
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise SolverFailure(
            "daqp", level, f"{type(exc).__name__}: {first}", _problem(p, q, g, h, lb)
        ) from exc
    if x is None:
        raise SolverFailure(
            "daqp", level, f"no solution found (DAQP exit flag {flag})", _problem(p, q, g, h, lb)
        )
    return x


#: DAQP's exit flags that ``x = 0`` feasible contradicts: -1 (infeasible) and -2
#: (cycling, which DAQP reports on the same degenerate vertices).
WRONG_AT_ZERO = frozenset({-1, -2})
#: DAQP's own ``primal_tol``, the loosest a retry takes.
DAQP_PRIMAL_TOL = float(_DAQP_DEFAULTS["primal_tol"])
#: Each retry's ``primal_tol``: this many times the last one's (at most DAQP's own).
RETRY_TOL_FACTOR = 10.0


#: A row within this of active at ``x = 0`` (``h_i`` or ``-lb_i`` at most this) is held
#: there for :func:`_zero_optimal`; its KKT residual may be this times ``|q|``.
ZERO_ACTIVE_TOL = 1e-12


def _zero_optimal(q: np.ndarray, g: np.ndarray, h: np.ndarray, lb: np.ndarray | None) -> bool:
    """Whether ``x = 0`` (feasible: :func:`_zero_feasible`) is the optimum of ``1/2 x^T P x
    + q^T x`` over ``g x <= h`` (with ``lb``: ``lb <= x <= h``, ``g`` without rows): its
    KKT conditions, ``-q = N^T lam`` with ``lam >= 0`` for the normals ``N`` of the rows
    active there (``P x = 0`` at ``x = 0``), by non-negative least squares."""
    scale = float(np.linalg.norm(q))
    if not scale > 0.0:
        return True  # q = 0: x = 0 is the unconstrained optimum
    if lb is None:
        normals = g[h <= ZERO_ACTIVE_TOL]
    else:
        eye = np.eye(q.size)
        normals = np.vstack([eye[h <= ZERO_ACTIVE_TOL], -eye[lb >= -ZERO_ACTIVE_TOL]])
    if not normals.shape[0]:
        return False
    _, residual = scipy.optimize.nnls(normals.T, -q)
    return float(residual) <= ZERO_ACTIVE_TOL * scale


def _zero_feasible(h: np.ndarray, lb: np.ndarray | None) -> bool:
    """Whether ``x = 0`` meets the rows ``g x <= h`` (every ``h >= 0``) and, with ``lb``
    (then ``h`` is the upper bound), the box ``lb <= x <= h``."""
    if h.size and not float(np.minimum.reduce(h)) >= 0.0:
        return False
    return lb is None or not lb.size or float(np.maximum.reduce(lb)) <= 0.0


def daqp_call(
    p: np.ndarray,
    q: np.ndarray,
    a: np.ndarray,
    upper: np.ndarray,
    lower: np.ndarray | None,
    sense: np.ndarray | None,
    settings: dict[str, Any],
) -> tuple[np.ndarray | None, int]:
    """``daqp.solve(p, q, a, upper, lower, sense, **settings)``: ``(x, exit flag)``, ``x``
    None where the flag is no success (qpsolvers' rule: ``flag > 0``) or ``x`` is not
    finite. DAQP's own exceptions pass through."""
    x, _, flag, _ = daqp.solve(p, q, a, upper, lower, sense, **settings)
    if flag <= 0 or not math.isfinite(np.add.reduce(x)):
        return None, int(flag)
    return x, int(flag)


def daqp_box(qp: tuple[np.ndarray, ...], settings: dict[str, Any]) -> np.ndarray | None:
    """DAQP's minimizer of ``1/2 y^T hess y + f^T y`` on ``lower <= y <= upper`` (its
    simple bounds, no rows; ``qp = (hess, f, lower, upper)``), or None where DAQP does not
    succeed or refuses the call: the box QP of
    :func:`~diffik.solve.backends.separable.separable_step`, hdaqp's and the daqp
    cascade's."""
    hess, f, lower, upper = qp
    try:
        x, _ = daqp_call(hess, f, np.zeros((0, f.size)), upper, lower, None, settings)
    except (TypeError, ValueError, RuntimeError):
        return None
    return x


def _problem(
    p: np.ndarray, q: np.ndarray, g: np.ndarray, h: np.ndarray, lb: np.ndarray | None
) -> qpsolvers.Problem:
    """The problem of a failed DAQP call, as qpsolvers writes it."""
    if lb is not None:
        return qpsolvers.Problem(p, q, lb=lb, ub=h)
    m = h.shape[0]
    return qpsolvers.Problem(p, q, g if m else None, h if m else None)


def _status(solution: qpsolvers.Solution) -> str:
    """The solver's own status word, when qpsolvers kept it."""
    extras = solution.extras if isinstance(solution.extras, dict) else {}
    info = extras.get("info", extras if "status" in extras else None)
    if info is None:
        return "no status"
    if isinstance(info, dict):
        return str(info.get("status", info.get("status_val", "no status")))
    return str(getattr(info, "status", info))


def _acceptable(
    solver: str, solution: qpsolvers.Solution, g: np.ndarray | None, h: np.ndarray | None, x: Any
) -> bool:
    """Accept the ADMM solvers' "solved inaccurate" answers that are primal feasible.

    OSQP and SCS stop at "solved inaccurate" on degenerate active sets (measured: 6 of
    64 limit problems for SCS at eps 1e-10); their tolerances in the table cover it.
    """
    if solver not in INACCURATE_OK or "inaccurate" not in _status(solution):
        return False
    if g is None or h is None:
        return True
    return bool(np.all(g @ x <= h + INACCURATE_FEAS * np.maximum(1.0, np.abs(h))))
