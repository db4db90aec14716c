r"""The ``"hdaqp"`` backend: DAQP's native hierarchy, the whole problem in one call.

DAQP (Arnström, Bemporad, Axehill 2022) solves a lexicographic QP given its
constraints grouped by priority with ``break_points``: the first group is hard,
each later group soft, minimized (in the least-squares sense of its violations)
among the optima of the groups before it; then ``1/2 x^T H x`` picks among what
is left. DAQP normalizes constraint rows, so a level written directly as
``A_k dq = b_k`` would be met in a row-normalized metric, not as
``min |A_k dq - b_k|``. Lifting restores the true metric: with the variables

.. math::  x = [dq;\ s_1; \dots; s_p;\ t_1; \dots; t_p]

the hard group holds ``G dq <= h``, ``A_k dq - s_k = b_k`` and
``C_k dq - t_k <= d_k`` for every level, and level ``k`` asks ``s_k = 0`` and
``t_k <= 0``: unit rows, whose least violation is exactly
``min |A_k dq - b_k|^2 + |max(C_k dq - d_k, 0)|^2``. ``H = I`` then gives the
minimum-norm ``dq`` among the lexicographic optima (the slacks are fixed by
then). A last level that determines ``dq`` (full column rank: posture, joint targets,
damping) becomes DAQP's objective instead, ``H = A_p^T A_p``, ``f = -A_p^T b_p``: the
same optimum with fewer rows (:mod:`diffik.daqp_layout` writes the problem). Exit
flag 2 is DAQP's normal success for hierarchies.

**Exit flag 3.** DAQP 0.11's hierarchical mode returns ``DAQP_EXIT_CONSTRAINED_POINT``
when a level's inner solve fails (it then returns the point of the levels before it).
Two causes were found, both fixed here:

- *The singularity tolerance.* On floating-base humanoids, at DAQP's default
  ``sing_tol = 3.7e-11``: the lifted lower levels (the posture's rows over the few
  directions the feet, the CoM and the hands leave free) make working sets whose LDL
  pivots fall between 1e-13 and 1e-12 (Menagerie's unitree_g1 step of
  ``tests/data/g1_stand_palms.npz``: flag 3 at ``sing_tol`` 1e-12 and above, flag 2 at
  1e-13 and below); DAQP then treats them as singular and the level fails, cold as
  warm. Not ``primal_tol``, not the iteration limit (100000: the same flag). The table
  (:data:`diffik.backends.SOLVERS`) sets ``sing_tol = 1e-13``: the G1 loop of 4 goals x
  250 steps went from 493 failed steps to 0, the accuracy figures unchanged.
- *The reused workspace.* On an 11-DOF arm with slide joints one warm solve in 660
  stopped at flag 3 where a cold one succeeds, and the reused ``daqp.Model`` then kept
  failing at every later step (264 of 3000 steps; ``reuse=False``: 0). A warm solve
  that fails is now retried once from a cold start (a fresh ``daqp.solve``) and the
  workspace is rebuilt at the next call, before :class:`~diffik.exceptions.SolverFailure`
  names the flag (:data:`FLAG_NAMES`).
- *What is left.* With the box limits as DAQP's simple bounds (a floating base whose
  hinges alone are limited) about 3 G1 steps in 1000 still stop at flag 3 whatever the
  ``sing_tol``, the iteration or cycling limits; a smaller ``rho_soft`` (DAQP's weight
  of the soft levels' regularization: 1e-7 or 1e-8 against its 1e-6) solves them, so a
  cold solve that stops at flag 3 gets one more try with ``rho_soft =``
  :data:`RETRY_RHO_SOFT` (less bias, worse conditioned: a retry only, not the default).
  The default solver then falls back to the cascade (:mod:`diffik.fallback`) if needed.

Damping: a damped level would have to be damped relative to the higher
levels' step, which a single lexicographic call cannot express; ``damping > 0``
is accepted only through the cascade and the closed form (here it is refused).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import daqp
import numpy as np

from .daqp_layout import Layout, fill
from .exceptions import InvalidInput, SolverFailure
from .hard_limits import check_feasible

if TYPE_CHECKING:
    from .hierarchy import Hierarchy

#: DAQP exit flags that mean success (1: optimal, 2: optimal soft/hierarchical).
SUCCESS = (1, 2)

#: DAQP 0.11's hierarchical exit flag 3: a level's inner solve failed and the point of
#: the levels before it was returned (csrc/src/hierarchical.c).
CONSTRAINED_POINT = 3

#: DAQP's ``rho_soft`` (default 1e-6) of the last retry after flag 3 (module notes).
RETRY_RHO_SOFT = 1e-8

#: DAQP's exit flags by value (include/constants.h), named in failure messages.
FLAG_NAMES = {
    3: "DAQP_EXIT_CONSTRAINED_POINT",
    2: "DAQP_EXIT_SOFT_OPTIMAL",
    1: "DAQP_EXIT_OPTIMAL",
    -1: "DAQP_EXIT_INFEASIBLE",
    -2: "DAQP_EXIT_CYCLE",
    -3: "DAQP_EXIT_UNBOUNDED",
    -4: "DAQP_EXIT_ITERLIMIT",
    -5: "DAQP_EXIT_NONCONVEX",
    -6: "DAQP_EXIT_OVERDETERMINED_INITIAL",
    -7: "DAQP_EXIT_TIMELIMIT",
    -8: "DAQP_EXIT_UNSUPPORTED",
}

__all__ = ["CONSTRAINED_POINT", "FLAG_NAMES", "SUCCESS", "flag_message", "lift", "solve_hdaqp"]


def flag_message(flag: int, cold: bool = False, rho: bool = False) -> str:
    """``"DAQP exit flag 3 (DAQP_EXIT_CONSTRAINED_POINT: ...)"``: the flag, named (and
    the retries made: from a cold start, with ``rho_soft`` :data:`RETRY_RHO_SOFT`)."""
    name = FLAG_NAMES.get(flag, "unknown flag")
    if flag == CONSTRAINED_POINT:
        name += ": a level's inner solve failed, DAQP stopped at the point of the levels before it"
    retry = ", also from a cold start" if cold else ""
    if rho:
        retry += f" and with rho_soft {RETRY_RHO_SOFT:g}"
    return f"DAQP exit flag {flag} ({name}){retry}"


def lift(hierarchy: Hierarchy) -> dict[str, np.ndarray | None]:
    """The one-call problem of ``hierarchy``: ``H, f, A, bupper, blower, sense, break_points``.

    Box limits (``hierarchy.box``) become DAQP's simple bounds on ``dq``; the other
    hard rows, and the lifted rows ``A_k dq - s_k = b_k``, ``C_k dq - t_k <= d_k``, form
    the hard group; each level's group holds its soft rows (``s_k = 0``, ``t_k <= 0``,
    or the level's own rows when they need no lifting, see :func:`_needs_lift`); ``f`` is
    None unless the last level is the objective (module notes).

    Returns:
        A dict of fresh arrays for ``daqp.solve``; ``x[:nv]`` of its solution is ``dq``.
    """
    lay = fill(hierarchy)
    return {
        "H": lay.H.copy(),
        "f": None if lay.f is None else lay.f.copy(),
        "A": lay.a.copy(),
        "bupper": lay.bu.copy(),
        "blower": lay.bl.copy(),
        "sense": lay.sense.copy(),
        "break_points": lay.breaks.copy(),
    }


def solve_hdaqp(
    hierarchy: Hierarchy,
    solver: str = "hdaqp",
    damping: float = 0.0,
    reuse: bool = True,
    **settings: Any,
) -> np.ndarray:
    """Solve ``hierarchy`` with one DAQP solve of the whole hierarchy.

    Args:
        hierarchy: the problem.
        solver: ignored (always ``"hdaqp"``).
        damping: must be 0 (see the module notes).
        reuse: keep one ``daqp.Model`` workspace per problem shape and thread, updated
            in place each call (see :func:`_solve_with_model`); ``False``: a fresh
            ``daqp.solve`` call.
        settings: DAQP settings (``primal_tol``, ``iter_limit``, ...), passed untouched.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        SolverFailure: DAQP's exit flag is not a success (1 or 2).
        InfeasibleLimits: it failed and the hard rows alone are infeasible (a linear
            program decides; DAQP's hierarchical exit flag 3 covers both this and an
            iteration limit).
    """
    if damping != 0.0:
        raise InvalidInput(
            f"the hdaqp backend cannot damp a level (damping={damping!r}): "
            "use the cascade (any qpsolvers name) or closed-form for damping > 0"
        )
    lay = fill(hierarchy)
    warm = reuse and settings.keys() <= _MODEL_SETTINGS
    try:
        if warm:
            x, flag = _solve_with_model(lay, settings)
            if flag not in SUCCESS:
                # The reused workspace starts from the last working set: retry cold
                # (and build a fresh workspace next time) before calling it a failure.
                lay.model = None
                x, flag = _solve_cold(lay, settings)
        else:
            x, flag = _solve_cold(lay, settings)
        retried = flag == CONSTRAINED_POINT and "rho_soft" not in settings
        if retried:  # a level's inner solve failed: once more with softer levels met closer
            x, flag = _solve_cold(lay, {**settings, "rho_soft": RETRY_RHO_SOFT})
    except (TypeError, ValueError, RuntimeError) as exc:
        raise SolverFailure("hdaqp", None, f"{type(exc).__name__}: {exc}", lift(hierarchy)) from exc
    if flag not in SUCCESS:
        if hierarchy.G.shape[0]:
            check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
        raise SolverFailure("hdaqp", None, flag_message(flag, warm, retried), lift(hierarchy))
    return np.array(x[: hierarchy.nv], dtype=float)  # a copy: the workspace is reused


def _solve_cold(lay: Layout, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
    """One fresh ``daqp.solve`` of the layout (no workspace, no warm start)."""
    x, _, flag, _ = daqp.solve(
        lay.H, lay.f, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks, **settings
    )
    return x, int(flag)


#: The settings a ``daqp.Model`` takes (others go to ``daqp.solve``, without reuse).
_MODEL_SETTINGS = frozenset(daqp.Model().settings)


def _solve_with_model(lay: Layout, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
    """Solve through the layout's ``daqp.Model``: set up once, then updated in place.

    Measured (benchmarks/step_time.py sizes): update + solve 3.7 us against 5.7 us for
    ``daqp.solve`` on planar3, 7.8 against 9.8 us on arm7. The workspace warm-starts
    from the previous active set; the optimum (unique: ``H = I``) does not change.
    """
    model = lay.model
    if model is None or lay.model_settings != settings:
        model = daqp.Model()
        setup = model.setup(lay.H, lay.f, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks)
        flag = int(setup[0] if isinstance(setup, tuple) else setup)
        if flag < 0:  # not set up (e.g. -6, an overdetermined initial working set)
            lay.model = None
            return np.zeros(lay.n), flag
        if settings:
            current = model.settings
            current.update(settings)
            model.settings = current
        lay.model, lay.model_settings, lay.h_changed = model, dict(settings), False
    elif lay.f is None:
        model.update(A=lay.a, bupper=lay.bu, blower=lay.bl)
    elif lay.h_changed:
        model.update(H=lay.H, f=lay.f, A=lay.a, bupper=lay.bu, blower=lay.bl)
        lay.h_changed = False
    else:
        model.update(f=lay.f, A=lay.a, bupper=lay.bu, blower=lay.bl)
    x, _, flag, _ = model.solve()
    return x, int(flag)
