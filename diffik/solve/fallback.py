r"""The fallback chain: a safe step when a backend fails, for loops that must not stop.

A solve *fails* when the backend raises :class:`~diffik.exceptions.SolverFailure`
(an error, an iteration limit, an infeasibility report, a non-finite step), when the
closed form refuses active limits (:class:`~diffik.exceptions.LimitsNotSupported`),
or when its step violates a hard row ``G dq <= h`` by more than
:func:`violation_tolerance` (relative to ``max(1, |h_i|)``). With the chain enabled
(``fallback=True``) the step then falls back, in this order, to

1. **another solver** (``"solver:<name>"``): the first of :data:`BACKUP_SOLVERS` (or of
   the names given as ``fallback``) that is installed, is not the one that failed, and
   answers with a finite step within the limits. Run at diffik's own settings: the
   caller's options (an iteration limit, a tolerance) are meant for the solver that was
   asked; only ``damping`` is kept.
2. **the clipped closed form** (``"clipped"``): the damped recursive projector on the
   equality rows (inequality rows ignored, damping :data:`CLIP_DAMPING` times the
   largest level's Frobenius norm), pulled into the limits along the segment from an
   anchor ``p``, ``dq = p + alpha (dq_cf - p)`` with the largest ``alpha`` in [0, 1]
   that satisfies every row (an exact ratio test, the line search toward ``p``):

   .. math::  \alpha = \min\Big(1, \min_{i:\, G_i d > 0} \frac{h_i - G_i p}{G_i d}\Big),
              \qquad d = \mathrm{clip}(dq_{cf}) - p.

   ``p = 0`` (feasible whenever ``h >= 0``), or with box limits the point of the box
   nearest to 0 (feasible when the box is not empty, also after a start outside the
   joint range). When only box limits exist, the step is simply clipped to the box.
3. **zero velocity** (``"zero"``): when no anchor satisfies the limits (contradictory
   limits, :class:`~diffik.exceptions.InfeasibleLimits`) or nothing else worked.

Which answer was used is :attr:`diffik.IKResult.fallback` (``None``: the asked solver's).

**Defaults: the policy.** Who chose the solver decides what a failure does.

- **The default solver** (``solver=None``, the default of :func:`diffik.solve_ik`,
  :func:`diffik.solve_ik_result`, :func:`diffik.solve_hierarchy` and
  :class:`diffik.IKSolver`) is :data:`DEFAULT_SOLVER` with the solver part of the chain
  on: where ``hdaqp`` fails (after its own cold retry, :mod:`diffik.solve.backends.hdaqp`) the same
  hierarchy is solved by the next of :data:`BACKUP_SOLVERS` that answers, and
  :attr:`diffik.IKResult.fallback` says ``"solver:<name>"``. Only when no backend can
  solve it does the call raise :class:`~diffik.exceptions.SolverFailure` (naming every
  solver tried); it never substitutes the clipped closed form or zero velocity, which
  solve another problem. Contradictory limits raise
  :class:`~diffik.exceptions.InfeasibleLimits`.
- **A solver named by the caller** (``solver="hdaqp"``, ``"quadprog"``, ...) is taken at
  its word: with ``fallback`` left at its default its failures raise.
- **An explicit** ``fallback`` (``True``, ``False`` or a sequence of names) overrides
  both: ``True`` or names run the whole chain above (solvers, clipped, zero), ``False``
  none.
- The controller (:class:`diffik.Controller`) has ``fallback=True``: a controller that
  raises mid-motion is dangerous, so it always commands a finite step and its log counts
  each fallback.

Input errors (:class:`~diffik.exceptions.InvalidInput`) always raise.

**Badly scaled levels and absurd targets** (:func:`bound_targets`, before any solver).
A level whose target and largest entry exceed :data:`LARGE_LEVEL` is divided by the
latter: exact (a
positive factor on a whole level leaves its optima unchanged; skipped with damping,
which is absolute), and needed: mink's FrameTask Jacobian grows with the target's
distance, and with entries of 1e4 (a target 1e4 m away) hdaqp and quadprog failed
(DAQP exit flag 3, "no solution found") where the scaled level solves. A target far
beyond reach (a level's ``|b|`` more than
:data:`FAR_TARGET` times what any step inside the hard limits can reach,
``max|A_k| * sum_j max(|lb_j|, |ub_j|)``) is solved as the same direction at that
distance: the step is the bounded step toward the target that
any unreachable target gets, not a solver failure on a badly scaled QP (a target 1e10 m
away stopped DAQP at exit flag -6 and the cascades with "no solution found"; 1e300 m
overflowed to a zero step). The optimum moves by about ``1 / FAR_TARGET`` of the step
(``min |A dq - t u|`` over a bounded set converges to its limit as ``t`` grows like
``reach / t``); the residuals are reported on the asked targets. Without limits that
bound every dof the step is the exact least-squares one, however long.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..exceptions import (
    DiffIKError,
    InfeasibleLimits,
    InvalidInput,
    LimitsNotSupported,
    SolverFailure,
    UnknownSolver,
)
from ..hqp.problem import Hierarchy, Level
from ..hqp.results import worst_violation
from .backends.closed_form import solve_closed_form
from .registry import SOLVERS, available_solvers, get_backend, spec

#: Solvers tried after a failure, in order (the asked one and missing ones skipped):
#: DAQP's hierarchy, then the cascade with DAQP and with quadprog (other algorithms).
BACKUP_SOLVERS = ("hdaqp", "daqp", "quadprog")
#: The solver of ``solver=None`` (with the solver chain on, see the module notes).
DEFAULT_SOLVER = "hdaqp"
#: Damping of the clipped closed form, relative to the largest level's Frobenius norm.
CLIP_DAMPING = 1e-2
#: Floor of the allowed violation of a hard row [rad], relative to ``max(1, |h_i|)``.
VIOLATION_FLOOR = 1e-9
#: Allowed violation in units of the solver's tolerance (diffik.solve.registry.tolerance).
VIOLATION_FACTOR = 10.0
#: Beyond this many times the reach of any step, a level's target is brought to that
#: distance (same direction; see the module notes).
FAR_TARGET = 1e6
#: A level whose largest entry exceeds this is divided by it (exact; see bound_targets).
LARGE_LEVEL = 1e2
#: Fallback kinds, in the order the chain tries them (``"solver"`` is ``"solver:<name>"``).
KINDS = ("solver", "clipped", "zero")


class Outcome(NamedTuple):
    """What :func:`solve_with_fallback` returns.

    Attributes:
        backend: the backend that produced ``dq`` (``"none"`` for zero velocity).
        dq: (nv,) the step [rad].
        fallback: ``None``, ``"solver:<name>"``, ``"clipped"`` or ``"zero"``.
    """

    backend: str
    dq: np.ndarray
    fallback: str | None


_MAX = np.maximum.reduce
#: :func:`violation_tolerance` of the tabled solvers (a constant: the table is).
VIOLATION_TOLERANCES = {
    name: max(VIOLATION_FLOOR, VIOLATION_FACTOR * sp.tolerance) for name, sp in SOLVERS.items()
}


def violation_tolerance(solver: str) -> float:
    """Allowed excess of ``G dq - h`` [rad] per unit of ``max(1, |h|)`` for ``solver``:
    :data:`VIOLATION_FACTOR` times its tolerance (:func:`diffik.solve.registry.tolerance`),
    at least :data:`VIOLATION_FLOOR`."""
    tol = VIOLATION_TOLERANCES.get(solver)
    if tol is None:
        tol = max(VIOLATION_FLOOR, VIOLATION_FACTOR * spec(solver).tolerance)
    return tol


def check_step(hierarchy: Hierarchy, dq: np.ndarray, solver: str) -> None:
    """Raise :class:`SolverFailure` if ``dq`` is non-finite or violates a hard row.

    The cheap test first: ``G dq - h`` below the tolerance itself passes without the
    relative scaling (``max(1, |h|) >= 1``). With box limits (``hierarchy.box``, the
    rows ``general`` not in it) that test is ``dq - ub`` and ``lb - dq`` in one buffer:
    the same numbers as the unit rows of ``G`` give, and a non-finite ``dq`` fails it
    (NaN propagates through the maximum; ``inf - inf`` is NaN), so the finiteness
    test runs first only without a box.
    """
    g = hierarchy.G
    box, general = hierarchy.box, hierarchy.general
    if box is not None and general is not None and g.shape[0]:
        buf = hierarchy.scratch
        if buf is None or buf.shape != (2, dq.shape[0]):
            buf = np.empty((2, dq.shape[0]))
        np.subtract(dq, box[1], out=buf[0])
        np.subtract(box[0], dq, out=buf[1])
        tol = violation_tolerance(solver)
        if _MAX(buf, None) <= tol and (
            not general.size or np.subtract(g[general] @ dq, hierarchy.h[general]).max() <= tol
        ):
            return
        if not math.isfinite(np.add.reduce(dq)):
            raise SolverFailure(solver, None, f"non-finite step {dq!r}", hierarchy)
    else:
        if not math.isfinite(np.add.reduce(dq)):
            raise SolverFailure(solver, None, f"non-finite step {dq!r}", hierarchy)
        if not g.shape[0]:
            return
        tol = violation_tolerance(solver)
        if np.subtract(g @ dq, hierarchy.h).max() <= tol:
            return
    excess = worst_violation(hierarchy, dq)
    if excess > tol:
        row = int(
            np.argmax((hierarchy.G @ dq - hierarchy.h) / np.maximum(1.0, np.abs(hierarchy.h)))
        )
        name = _limit_of(hierarchy, row)
        raise SolverFailure(
            solver,
            None,
            f"the step violates the hard limit {name} (row {row}) by {excess:.3g} "
            f"(relative), beyond the tolerance {tol:.1g}",
            hierarchy,
        )


def _limit_of(hierarchy: Hierarchy, row: int) -> str:
    for name, rows in zip(hierarchy.limit_names, hierarchy.limit_slices, strict=True):
        if rows.start <= row < rows.stop:
            return name
    return "(unnamed)"


def solve_checked(
    hierarchy: Hierarchy, solver: str, options: dict[str, Any]
) -> tuple[str, np.ndarray]:
    """``(backend, dq)`` from the backend ``solver`` names, checked by :func:`check_step`."""
    backend, run = get_backend(solver)
    try:
        dq = run(hierarchy, solver, **options)
    except SolverFailure as exc:
        cause = exc.__cause__
        if isinstance(cause, TypeError) and "keyword argument" in str(cause):
            raise InvalidInput(
                f"solver {solver!r} does not take the options {sorted(options)}: {cause}"
            ) from exc
        raise
    check_step(hierarchy, dq, solver)
    return backend, dq


def backup_solvers(fallback: bool | Sequence[str]) -> tuple[str, ...]:
    """The backup solvers a ``fallback`` argument names: ``True`` gives
    :data:`BACKUP_SOLVERS`, ``False`` none, a sequence of names those (``()``: straight
    to the clipped closed form).

    Raises:
        UnknownSolver: a name that is not available.
        InvalidInput: neither a bool nor a sequence of names.
    """
    if fallback is True or fallback is False:
        return BACKUP_SOLVERS if fallback else ()
    if isinstance(fallback, str) or not isinstance(fallback, Sequence):
        raise InvalidInput(
            f"fallback must be True, False or a sequence of solver names, got {fallback!r}"
        )
    installed = available_solvers()
    for name in fallback:
        if name not in installed:
            raise UnknownSolver(str(name), installed)
    return tuple(fallback)


Fallback = bool | Sequence[str] | None


def resolve(solver: str | None, fallback: Fallback) -> tuple[str, bool | Sequence[str], bool]:
    """``(solver, fallback, safe)`` of a call's arguments, by the policy of the module notes.

    ``solver=None`` is :data:`DEFAULT_SOLVER`; ``fallback=None`` is the solver chain
    (:data:`BACKUP_SOLVERS`) for the default solver and no chain for a named one.
    ``safe``: whether the chain may end in the clipped closed form or zero velocity
    (``False``: it raises when no solver answers).
    """
    if fallback is None:
        return (DEFAULT_SOLVER, True, False) if solver is None else (solver, False, True)
    return (DEFAULT_SOLVER if solver is None else solver), fallback, True


def solve_with_fallback(
    hierarchy: Hierarchy,
    solver: str | None,
    options: dict[str, Any],
    fallback: Fallback = True,
) -> Outcome:
    """Solve with ``solver``; on a failure, walk the chain of the module notes.

    Args:
        hierarchy: the problem.
        solver: the solver asked for; ``None``: :data:`DEFAULT_SOLVER`, with the solver
            chain on unless ``fallback`` says otherwise (:func:`resolve`).
        options: its options (only ``damping`` reaches the backup solvers).
        fallback: ``False``: no chain, failures raise; ``True``: the chain with
            :data:`BACKUP_SOLVERS`; a sequence of solver names: the chain with those;
            ``None``: by the policy (:func:`resolve`).

    Raises:
        SolverFailure: the chain is off, or (default solver) no backend could solve.
        LimitsNotSupported, InfeasibleLimits: only when the chain is off (the latter also
            for the default solver).
        InvalidInput: bad options, always.
    """
    solver, fallback, safe = resolve(solver, fallback)
    hierarchy = bound_targets(hierarchy, not options.get("damping"))
    if fallback is not True and fallback is not False:
        backup_solvers(fallback)  # a bad argument is an error now, not at a failure
    try:
        backend, dq = solve_checked(hierarchy, solver, options)
        return Outcome(backend, dq, None)
    except (SolverFailure, LimitsNotSupported) as exc:
        if fallback is False:
            raise
        first: DiffIKError = exc
    except InfeasibleLimits:
        if fallback is False or not safe:
            raise
        return Outcome("none", np.zeros(hierarchy.nv), "zero")
    return _backups(hierarchy, solver, options, backup_solvers(fallback), first, safe)


def _backups(
    hierarchy: Hierarchy,
    solver: str,
    options: dict[str, Any],
    backups: tuple[str, ...],
    first: DiffIKError,
    safe: bool,
) -> Outcome:
    damping = float(options.get("damping", 0.0))
    installed = available_solvers()
    tried: list[str] = []
    for name in backups:
        if name == solver or name not in installed or (name == "hdaqp" and damping):
            continue
        try:
            backend, dq = solve_checked(hierarchy, name, {"damping": damping} if damping else {})
        except InfeasibleLimits:
            if not safe:
                raise
            return Outcome("none", np.zeros(hierarchy.nv), "zero")
        except (SolverFailure, LimitsNotSupported) as exc:
            tried.append(f"{name}: {exc}")
            continue
        return Outcome(backend, dq, f"solver:{name}")
    if not safe:
        raise _exhausted(solver, first, tried) from first
    dq_clipped = clipped_closed_form(hierarchy)
    if dq_clipped is not None:
        return Outcome("closed-form", dq_clipped, "clipped")
    return Outcome("none", np.zeros(hierarchy.nv), "zero")


def step_bound(hierarchy: Hierarchy) -> float:
    """An upper bound of ``|dq|_1`` [rad] inside the hard limits, ``inf`` if unbounded.

    From ``hierarchy.box``, else from the rows of ``G`` with one nonzero (``+-c e_i``).
    """
    box = hierarchy.box
    if box is not None:
        lb, ub = box
    else:
        g, h = hierarchy.G, hierarchy.h
        if not g.shape[0]:
            return math.inf
        nonzero = g != 0.0
        unit = np.add.reduce(nonzero, 1) == 1
        lb, ub = np.full(hierarchy.nv, -math.inf), np.full(hierarchy.nv, math.inf)
        rows, cols = np.nonzero(nonzero & unit[:, None])
        coef = g[rows, cols]
        bound = h[rows] / coef
        up = coef > 0
        np.minimum.at(ub, cols[up], bound[up])
        np.maximum.at(lb, cols[~up], bound[~up])
    return float(np.add.reduce(np.maximum(np.abs(lb), np.abs(ub))))


def bound_targets(hierarchy: Hierarchy, scale: bool = True) -> Hierarchy:
    """``hierarchy`` with its huge levels scaled down and absurd targets brought within
    reach (module notes).

    Only levels with ``max|b_k| > LARGE_LEVEL`` are looked at. Such a level with
    ``max|A_k| > LARGE_LEVEL`` is divided by ``max|A_k|`` (exact: a positive
    factor on a whole level leaves its optima unchanged; mink's FrameTask Jacobian grows
    with the target's distance). Then a level's ``b`` is scaled by one positive factor
    (its direction kept) to :data:`FAR_TARGET` times ``max|A_k|`` times
    :func:`step_bound` when it is larger. Returns ``hierarchy`` itself when no level
    needs either (the common case: two reductions of ``b`` per level). ``scale=False``: no
    level scaling (a damped solve: damping is absolute, so scaling a level is not exact).
    """
    far = []
    for k, lv in enumerate(hierarchy.levels):
        values = lv.b.tolist()  # small: Python's max/min are cheaper than numpy's
        # The gate: both remedies are for levels whose targets are large; a large A
        # with a small b (a big cost near its target) solved before.
        if values and (max(values) > LARGE_LEVEL or min(values) < -LARGE_LEVEL):
            a = lv.A
            bmax = max(max(values), -min(values))
            amax = max(float(a.max()), -float(a.min()))
            far.append((k, bmax, amax))
    if not far:
        return hierarchy
    step = step_bound(hierarchy)
    levels = list(hierarchy.levels)
    changed = False
    for k, bmax, amax in far:
        lv = levels[k]
        a, b, c, d = lv.A, lv.b, lv.C, lv.d
        if scale and amax > LARGE_LEVEL:
            a, b, c, d = a / amax, b / amax, c / amax, d / amax
            bmax, amax = bmax / amax, 1.0
            changed = True
        limit = FAR_TARGET * amax * step
        if bmax > limit:  # (never with an unbounded step: limit is inf)
            b = b * (limit / bmax)
            changed = True
        levels[k] = Level(a, b, c, d, lv.names)
    return dataclasses.replace(hierarchy, levels=levels) if changed else hierarchy


def _exhausted(solver: str, first: DiffIKError, tried: list[str]) -> SolverFailure:
    """The failure of the default solver when no backup solver answered either."""
    level = getattr(first, "level", None)
    detail = getattr(first, "detail", str(first))
    backups = "; ".join(tried) if tried else "none installed"
    return SolverFailure(
        solver,
        level,
        f"{detail}; no backup solver answered either ({backups})",
        getattr(first, "problem", None),
    )


def anchor(hierarchy: Hierarchy) -> np.ndarray | None:
    """A step that satisfies every hard row, or ``None``: 0, or the box point nearest 0."""
    p = np.zeros(hierarchy.nv)
    if hierarchy.box is not None:
        lb, ub = hierarchy.box
        if np.any(lb > ub):
            return None
        p = np.clip(p, lb, ub)
    if hierarchy.G.shape[0] and worst_violation(hierarchy, p) > VIOLATION_FLOOR:
        return None
    return p


def clipped_closed_form(hierarchy: Hierarchy) -> np.ndarray | None:
    """The damped closed form of the equality rows, pulled into the limits (see above).

    Returns:
        (nv,) a step that satisfies every hard row, or ``None`` if no anchor does.
    """
    p = anchor(hierarchy)
    if p is None:
        return None
    empty_c, empty_d = np.zeros((0, hierarchy.nv)), np.zeros(0)
    levels = [Level(lv.A, lv.b, empty_c, empty_d, lv.names) for lv in hierarchy.levels]
    scale = max([1.0] + [math.sqrt(float(np.vdot(lv.A, lv.A))) for lv in levels])
    bare = Hierarchy(levels, np.zeros((0, hierarchy.nv)), np.zeros(0), (), (), hierarchy.nv)
    try:
        target = solve_closed_form(bare, damping=CLIP_DAMPING * scale)
    except Exception:  # pragma: no cover - the projector on finite rows does not fail
        return p
    if not np.all(np.isfinite(target)):
        return p
    if hierarchy.box is not None:
        target = np.clip(target, *hierarchy.box)
    if not hierarchy.G.shape[0]:
        return target
    d = target - p
    gd = hierarchy.G @ d
    slack = np.maximum(hierarchy.h - hierarchy.G @ p, 0.0)
    moving = gd > 0.0
    alpha = 1.0
    if moving.any():
        alpha = float(min(1.0, (slack[moving] / gd[moving]).min()))
    return p + max(0.0, alpha) * d


def count_fallbacks(tags: Iterable[str | None]) -> dict[str, int]:
    """Steps per fallback kind (:data:`KINDS`) in a sequence of tags (a log's column).

    ``None`` and ``""`` (no fallback) are not counted; ``"solver:daqp"`` counts as
    ``"solver"``.
    """
    counts = dict.fromkeys(KINDS, 0)
    for tag in tags:
        if tag:
            kind = str(tag).split(":", 1)[0]
            counts[kind] = counts.get(kind, 0) + 1
    return counts
