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
then). Exit flag 2 is DAQP's normal success for hierarchies.

Damping: a damped level would have to be damped relative to the higher
levels' step, which a single lexicographic call cannot express; ``damping > 0``
is accepted only through the cascade and the closed form (here it is refused).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import daqp
import numpy as np

from .exceptions import InvalidInput, SolverFailure
from .hard_limits import check_feasible

if TYPE_CHECKING:
    from .hierarchy import Hierarchy

_EQ = 5  # DAQP's sense flag of an equality row
_INF = 1e30  # DAQP's infinity
#: DAQP exit flags that mean success (1: optimal, 2: optimal soft/hierarchical).
SUCCESS = (1, 2)
#: Rows whose squared norms differ by more than this (relative) are lifted.
EQUAL_NORMS = 1e-12


def _needs_lift(rows: np.ndarray) -> bool:
    """Whether DAQP's row normalization would change the level's metric.

    A level whose rows all have the same (nonzero) norm is met in the true least-squares
    metric up to a scale, so it needs no slack lifting; one row never does.
    """
    m = rows.shape[0]
    if m == 0:
        return False
    norms = np.add.reduce(rows * rows, 1).tolist()  # small: Python's min/max are cheaper
    top = max(norms)
    if top == 0.0:
        return True
    return m > 1 and top - min(norms) > EQUAL_NORMS * top


@dataclass
class _Layout:
    """The lifted problem for one shape of hierarchy, with its work buffers.

    The constant entries (slack columns, soft rows, bounds of the soft rows, senses,
    break points) are written once; each solve overwrites only the rows that carry
    the hierarchy's data. One layout per thread, so the buffers are never shared.
    """

    n: int
    nb: int
    H: np.ndarray
    a: np.ndarray
    bu: np.ndarray
    bl: np.ndarray
    sense: np.ndarray
    breaks: np.ndarray
    # Per level: (level, rows of A, entries of bu/bl, equality?) for A_k and C_k.
    writes: list[tuple[int, slice, slice, bool]]
    general_rows: slice
    general_bounds: slice
    # Views of the buffers each solve writes: per level block (level, rows of a[:, :nv],
    # upper bounds, lower bounds or None for inequality rows); the simple bounds.
    views: list[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]] = field(default_factory=list)
    box_lower: np.ndarray = field(default_factory=lambda: np.zeros(0))
    box_upper: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # The DAQP workspace reused across solves of this layout, and its settings.
    model: Any = None
    model_settings: dict[str, Any] | None = None


_LAYOUTS: dict[tuple[Any, ...], _Layout] = {}


def _layout(key: tuple[Any, ...]) -> _Layout:
    """Build (once per key) the template of the lifted problem."""
    cached = _LAYOUTS.get(key)
    if cached is not None:
        return cached
    nv, nb, n_gen, shape, _thread = key
    n_s = sum(m for m, _, lift_a, _ in shape if lift_a)
    n_t = sum(p for _, p, _, lift_c in shape if lift_c)
    n = nv + n_s + n_t
    n_lift = n_s + n_t
    n_soft = sum(m + p for m, p, _, _ in shape)
    n_rows = n_gen + n_lift + n_soft
    a = np.zeros((n_rows, n))
    bu = np.full(nb + n_rows, _INF)
    bl = np.full(nb + n_rows, -_INF)
    sense = np.zeros(nb + n_rows, dtype=np.int32)
    writes: list[tuple[int, slice, slice, bool]] = []
    row, col, soft = n_gen, nv, n_gen + n_lift
    breaks = [nb + n_gen + n_lift]
    for k, (m, p, lift_a, lift_c) in enumerate(shape):
        for size, lift, is_eq in ((m, lift_a, True), (p, lift_c, False)):
            if size == 0:
                continue
            eye = np.eye(size)
            if lift:  # hard: rows dq - slack (= or <=) value; soft: slack (= or <=) 0
                writes.append((k, slice(row, row + size), slice(nb + row, nb + row + size), is_eq))
                a[row : row + size, col : col + size] = -eye
                a[soft : soft + size, col : col + size] = eye
                bu[nb + soft : nb + soft + size] = 0.0
                if is_eq:
                    bl[nb + soft : nb + soft + size] = 0.0
                    sense[nb + row : nb + row + size] = _EQ
                    sense[nb + soft : nb + soft + size] = _EQ
                row, col = row + size, col + size
            else:  # soft rows directly on dq
                writes.append(
                    (k, slice(soft, soft + size), slice(nb + soft, nb + soft + size), is_eq)
                )
                if is_eq:
                    sense[nb + soft : nb + soft + size] = _EQ
            soft += size
        if m or p:
            breaks.append(nb + soft)
    layout = _Layout(
        n,
        nb,
        np.eye(n),
        a,
        bu,
        bl,
        sense,
        np.asarray(breaks, dtype=np.int32),
        writes,
        slice(0, n_gen),
        slice(nb, nb + n_gen),
    )
    layout.views = [
        (k, a[rows, :nv], bu[bounds], bl[bounds] if is_eq else None)
        for k, rows, bounds, is_eq in writes
    ]
    layout.box_lower, layout.box_upper = bl[:nb], bu[:nb]
    if len(_LAYOUTS) > 256:
        _LAYOUTS.clear()
    _LAYOUTS[key] = layout
    return layout


def _fill(hierarchy: Hierarchy) -> _Layout:
    """Write ``hierarchy`` into its layout's buffers (see :func:`lift`)."""
    nv = hierarchy.nv
    box = hierarchy.box
    general = hierarchy.general
    if box is not None and general is not None:
        g = hierarchy.G[general] if general.size else None
        h = hierarchy.h[general] if general.size else None
    elif box is not None:
        g = h = None
    else:
        g, h = hierarchy.G, hierarchy.h
    n_gen = 0 if g is None else g.shape[0]
    levels = hierarchy.levels
    shape = []
    for lv in levels:
        a_k, c_k = lv.A, lv.C
        m, p = a_k.shape[0], c_k.shape[0]
        shape.append((m, p, m > 0 and _needs_lift(a_k), p > 0 and _needs_lift(c_k)))
    lay = _layout((nv, nv if box is not None else 0, n_gen, tuple(shape), threading.get_ident()))
    if box is not None:
        lay.box_lower[:], lay.box_upper[:] = box
    if n_gen:
        lay.a[lay.general_rows, :nv] = g
        lay.bu[lay.general_bounds] = h
    for k, a_rows, upper, lower in lay.views:
        lv = levels[k]
        if lower is not None:
            a_rows[...] = lv.A
            upper[...] = lv.b
            lower[...] = lv.b
        else:
            a_rows[...] = lv.C
            upper[...] = lv.d
    return lay


def lift(hierarchy: Hierarchy) -> dict[str, np.ndarray]:
    """The one-call problem of ``hierarchy``: ``H, A, bupper, blower, sense, break_points``.

    Box limits (``hierarchy.box``) become DAQP's simple bounds on ``dq``; the other
    hard rows, and the lifted rows ``A_k dq - s_k = b_k``, ``C_k dq - t_k <= d_k``, form
    the hard group; each level's group holds its soft rows (``s_k = 0``, ``t_k <= 0``,
    or the level's own rows when they need no lifting, see :func:`_needs_lift`).

    Returns:
        A dict of fresh arrays for ``daqp.solve``; ``x[:nv]`` of its solution is ``dq``.
    """
    lay = _fill(hierarchy)
    return {
        "H": lay.H.copy(),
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
    lay = _fill(hierarchy)
    try:
        if reuse and settings.keys() <= _MODEL_SETTINGS:
            x, flag = _solve_with_model(lay, settings)
        else:
            x, _, flag, _ = daqp.solve(
                lay.H, None, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks, **settings
            )
    except (TypeError, ValueError) as exc:
        raise SolverFailure("hdaqp", None, f"{type(exc).__name__}: {exc}", lift(hierarchy)) from exc
    if flag not in SUCCESS:
        if hierarchy.G.shape[0]:
            check_feasible(hierarchy.G, hierarchy.h, hierarchy.limit_names)
        raise SolverFailure("hdaqp", None, f"DAQP exit flag {flag}", lift(hierarchy))
    return np.array(x[: hierarchy.nv], dtype=float)  # a copy: the workspace is reused


#: The settings a ``daqp.Model`` takes (others go to ``daqp.solve``, without reuse).
_MODEL_SETTINGS = frozenset(daqp.Model().settings)


def _solve_with_model(lay: _Layout, settings: dict[str, Any]) -> tuple[np.ndarray, int]:
    """Solve through the layout's ``daqp.Model``: set up once, then updated in place.

    Measured (benchmarks/step_time.py sizes): update + solve 3.7 us against 5.7 us for
    ``daqp.solve`` on planar3, 7.8 against 9.8 us on arm7. The workspace warm-starts
    from the previous active set; the optimum (unique: ``H = I``) does not change.
    """
    model = lay.model
    if model is None or lay.model_settings != settings:
        model = daqp.Model()
        model.setup(lay.H, None, lay.a, lay.bu, lay.bl, lay.sense, break_points=lay.breaks)
        if settings:
            current = model.settings
            current.update(settings)
            model.settings = current
        lay.model, lay.model_settings = model, dict(settings)
    else:
        model.update(A=lay.a, bupper=lay.bu, blower=lay.bl)
    x, _, flag, _ = model.solve()
    return x, int(flag)
