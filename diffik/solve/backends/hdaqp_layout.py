r"""The one-call DAQP problem of a hierarchy: lifted rows, priority groups, objective.

:mod:`diffik.solve.backends.hdaqp` hands a whole hierarchy to one ``daqp.solve`` (or a reused
``daqp.Model``). This module writes that problem. With the variables

.. math::  x = [dq;\ s_1; \dots; s_p;\ t_1; \dots; t_p]

the **hard group** holds ``G dq <= h`` (box limits as DAQP's simple bounds on ``dq``),
``A_k dq - s_k = b_k`` and ``C_k dq - t_k <= d_k``; **level k's group** asks ``s_k = 0``
and ``t_k <= 0``: unit rows, whose least violation is exactly
``min |A_k dq - b_k|^2 + |max(C_k dq - d_k, 0)|^2`` (DAQP normalizes rows, so rows of
unequal norms need this lifting; a level whose rows have equal norms goes in directly,
see :func:`_needs_lift`). ``H = I`` then picks the minimum-norm ``dq``.

**The last level as the objective.** When the last level has only equality rows and
``A_p^T A_p`` is positive definite (full column rank: a posture, joint-target or
damping level), ``dq`` is unique among the optima of the higher levels and DAQP's
objective, minimized after every group, can be that level itself:

.. math::  H = \mathrm{blockdiag}(A_p^T A_p,\ I), \qquad f = [-A_p^T b_p;\ 0],
           \qquad \tfrac12 dq^T H dq + f^T dq = \tfrac12 |A_p dq - b_p|^2 - \tfrac12 |b_p|^2

(the slacks are fixed by then). The same optimum with no rows and no tie-break for
that level. Measured on one DAQP call (cold): planar50's seed step 247 -> 42 us (52
instead of 104 rows), planar3's 15.7 -> 9.0 us, as accurate (within 1e-9 of quadprog's
cascade on planar3, 6e-7 on planar50 against 5e-7 before). Its price: DAQP meets soft
levels up to a bias of about ``rho_soft |grad of the objective|`` (``rho_soft = 1e-6``,
DAQP's default; the table's is 1e-8 and :func:`diffik.solve.backends.hdaqp_polish.polish` removes
the rest);
with ``H = I`` that bias is the same with or without lower levels, with the objective
form it follows the last level: a priority leakage of up to 3e-9 measured (the seed's
singular start at the velocity limit; below 1e-12 on the scaling arms), inside the
backend's 1e-7 tolerance but above the benchmark's 1e-9 mark of strictness. So it is
used only where it pays: a last level of at least :data:`OBJECTIVE_MIN_ROWS` rows whose
``A_p^T A_p`` Gershgorin's discs prove positive definite with a condition number at
most :data:`OBJECTIVE_COND`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ...hqp.linalg import gershgorin_floor, gram_conditioned

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

EQ = 5  # DAQP's sense flag of an equality row
INF = 1e30  # DAQP's infinity
#: Rows whose squared norms differ by more than this (relative) are lifted.
EQUAL_NORMS = 1e-12
#: Largest condition bound of ``A_p^T A_p`` for the last level to become the objective.
OBJECTIVE_COND = 1e4
#: Fewest rows of the last level for it to become the objective (see the module notes).
OBJECTIVE_MIN_ROWS = 16

Shape = tuple[tuple[int, int, bool, bool], ...]


def _needs_lift(rows: np.ndarray, metric: np.ndarray | None = None) -> bool:
    """Whether DAQP's row normalization would change the level's metric.

    A level whose rows all have the same (nonzero) norm is met in the true least-squares
    metric up to a scale, so it needs no slack lifting; one row never does. DAQP works in
    the space ``u = R x`` of ``H = R^T R``, where a row ``a`` has the norm
    ``sqrt(a H^-1 a^T)``: ``metric`` is the ``H^-1`` of ``dq`` (None: ``H = I``).
    """
    m = rows.shape[0]
    if m == 0:
        return False
    weighted = rows if metric is None else rows @ metric
    norms = np.add.reduce(weighted * rows, 1).tolist()  # small: Python's min/max are cheaper
    top = max(norms)
    if top == 0.0:
        return True
    return m > 1 and top - min(norms) > EQUAL_NORMS * top


def objective_gram(a: np.ndarray, alone: bool = False) -> np.ndarray | None:
    """``A^T A`` (nv, nv) if it is positive definite with condition number at most
    :data:`OBJECTIVE_COND`, else None (also below :data:`OBJECTIVE_MIN_ROWS` rows, unless
    ``alone``).

    Proved by Gershgorin's discs: every eigenvalue lies in ``[G_ii - R_i, G_ii + R_i]``,
    ``R_i = sum_{j != i} |G_ij|``; exact for the diagonal Gram matrices of joint-space
    levels. Where the discs cannot (a dense ``A^T A``), by LAPACK's estimate of the
    1-norm condition of its Cholesky factor ``L`` (dtrcon): ``cond_1(L)^2``, an estimate
    of ``cond_2(A^T A) = cond_2(L)^2``, at most :data:`OBJECTIVE_COND`. ``alone``: the
    level is the only one (no soft level, so no bias follows the objective): any row
    count.
    """
    if a.shape[0] < (a.shape[1] if alone else max(a.shape[1], OBJECTIVE_MIN_ROWS)):
        return None  # fewer rows than dofs: singular; or too few rows to be worth it
    gram = a.T @ a
    if gershgorin_floor(gram, OBJECTIVE_COND) is not None:
        return gram
    # Not proved by the discs (a dense Gram matrix: a level on a reduced problem's z,
    # diffik.solve.backends.hdaqp_reduce): its Cholesky factor's condition estimate.
    return gram if gram_conditioned(gram, OBJECTIVE_COND) else None


@dataclass
class Layout:
    """The lifted problem for one shape of hierarchy, with its work buffers.

    The constant entries (slack columns, soft rows, bounds of the soft rows, senses,
    break points) are written once; each solve overwrites only the rows that carry
    the hierarchy's data. One layout per thread, so the buffers are never shared.
    """

    n: int
    nb: int
    H: np.ndarray
    f: np.ndarray | None  # None unless the last level is the objective
    a: np.ndarray
    bu: np.ndarray
    bl: np.ndarray
    sense: np.ndarray
    breaks: np.ndarray
    general_rows: slice
    general_bounds: slice
    # Per level block: (level, rows of a[:, :nv], upper bounds, lower bounds or None for
    # inequality rows), views of the buffers each solve writes; the simple bounds.
    views: list[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]] = field(default_factory=list)
    box_lower: np.ndarray = field(default_factory=lambda: np.zeros(0))
    box_upper: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # The objective level: the rows its H block was computed from, the inverse of that
    # block (the metric of the soft rows on dq, see _needs_lift), and whether H changed
    # since the DAQP workspace last saw it.
    gram_rows: np.ndarray | None = None
    gram: np.ndarray | None = None
    inverse: np.ndarray | None = None
    h_changed: bool = False
    # The DAQP workspace reused across solves of this layout, and its settings.
    model: Any = None
    model_settings: dict[str, Any] | None = None

    def set_objective(self, a: np.ndarray, gram: np.ndarray) -> None:
        """Write ``H[:nv, :nv] = A^T A`` (``gram``) for the last level's rows ``a``."""
        nv = a.shape[1]
        self.H[:nv, :nv] = gram
        self.gram_rows = np.array(a)
        self.gram, self.inverse = gram, None
        self.h_changed = True

    @property
    def metric(self) -> np.ndarray | None:
        """``H^-1`` of the objective block (the soft rows' metric, :func:`_needs_lift`),
        inverted when first asked for after :meth:`set_objective` (a layout whose soft
        levels are all lifted never asks)."""
        if self.inverse is None and self.gram is not None:
            self.inverse = np.linalg.inv(self.gram)
        return self.inverse


class Workspace:
    """The layouts (and their DAQP models) of one hierarchy's solves, kept between solves.

    Held in ``hierarchy.workspace["hdaqp"]`` of a hierarchy that is rewritten in place
    step after step (:class:`diffik.IKSolver`'s): ``layouts`` by shape key (at most
    :data:`MAX_LAYOUTS`), ``last`` the hierarchy filled last with its shape and layout.
    """

    def __init__(self) -> None:
        self.layouts: dict[tuple[Any, ...], Layout] = {}
        self.last: tuple[Any, int, int, Shape, Layout] | None = None


#: Most layouts one workspace keeps (shapes change only when a level's row count does).
MAX_LAYOUTS = 256


def _layout(key: tuple[Any, ...]) -> Layout:
    """Build the template of the lifted problem of one shape key."""
    nv, nb, n_gen, shape, objective = key
    n_s = sum(m for m, _, lift_a, _ in shape if lift_a)
    n_t = sum(p for _, p, _, lift_c in shape if lift_c)
    n = nv + n_s + n_t
    n_lift = n_s + n_t
    n_soft = sum(m + p for m, p, _, _ in shape)
    n_rows = n_gen + n_lift + n_soft
    a = np.zeros((n_rows, n))
    bu = np.full(nb + n_rows, INF)
    bl = np.full(nb + n_rows, -INF)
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
                    sense[nb + row : nb + row + size] = EQ
                    sense[nb + soft : nb + soft + size] = EQ
                row, col = row + size, col + size
            else:  # soft rows directly on dq
                writes.append(
                    (k, slice(soft, soft + size), slice(nb + soft, nb + soft + size), is_eq)
                )
                if is_eq:
                    sense[nb + soft : nb + soft + size] = EQ
            soft += size
        if m or p:
            breaks.append(nb + soft)
    layout = Layout(
        n,
        nb,
        np.eye(n),
        np.zeros(n) if objective else None,
        a,
        bu,
        bl,
        sense,
        np.asarray(breaks, dtype=np.int32),
        slice(0, n_gen),
        slice(nb, nb + n_gen),
    )
    layout.views = [
        (k, a[rows, :nv], bu[bounds], bl[bounds] if is_eq else None)
        for k, rows, bounds, is_eq in writes
    ]
    layout.box_lower, layout.box_upper = bl[:nb], bu[:nb]
    return layout


def _reuse(hierarchy: Hierarchy, nb: int, n_gen: int, work: Workspace | None) -> Layout | None:
    """The last layout again when the same hierarchy object comes back with the same shapes.

    A control loop (:class:`diffik.IKSolver`) rewrites one hierarchy in place every step.
    Its lifted levels stay lifted (lifting is exact for any rows, it only costs slack
    variables); a level solved unlifted is re-checked (its rows must still have equal
    norms), an objective level too (unless its rows did not change). ``None``: build the
    key from scratch.
    """
    last = None if work is None else work.last
    if last is None or last[0] is not hierarchy or last[1] != nb or last[2] != n_gen:
        return None
    shape, lay = last[3], last[4]
    levels = hierarchy.levels
    if len(levels) != len(shape) + (lay.f is not None):
        return None
    if lay.f is not None and not _same_objective(levels[-1], lay, len(levels) == 1):
        return None
    for lv, (m, p, lift_a, lift_c) in zip(levels, shape, strict=False):
        a_k, c_k = lv.A, lv.C
        if a_k.shape[0] != m or c_k.shape[0] != p:
            return None
        if (m and not lift_a) or (p and not lift_c):
            metric = lay.metric if lay.f is not None else None
            if (m and not lift_a and _needs_lift(a_k, metric)) or (
                p and not lift_c and _needs_lift(c_k, metric)
            ):
                return None
    return lay


def _same_objective(lv: Level, lay: Layout, alone: bool) -> bool:
    """Whether ``lv`` can stay the objective of ``lay`` (its H block rewritten if needed)."""
    a = lv.A
    src = lay.gram_rows
    if lv.C.shape[0] or src is None or a.shape != src.shape:
        return False
    if np.array_equal(a, src):
        return True
    gram = objective_gram(a, alone)
    if gram is None:
        return False
    lay.set_objective(a, gram)
    return True


def fill(hierarchy: Hierarchy) -> Layout:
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
    nb = nv if box is not None else 0
    space = hierarchy.workspace
    work: Workspace | None = None
    if space is not None:
        work = space.get("hdaqp")
        if work is None:
            work = space["hdaqp"] = Workspace()
    lay = _reuse(hierarchy, nb, n_gen, work)
    if lay is None:
        top = levels[-1]
        # DAQP needs at least one row: keep a level alone (no hard rows) as its rows.
        rows = n_gen + sum([lv.A.shape[0] + lv.C.shape[0] for lv in levels[:-1]])
        gram = None if top.C.shape[0] or not rows else objective_gram(top.A, len(levels) == 1)
        metric = None if gram is None else np.linalg.inv(gram)
        shape = []
        for lv in levels if gram is None else levels[:-1]:
            a_k, c_k = lv.A, lv.C
            m, p = a_k.shape[0], c_k.shape[0]
            lift_a = m > 0 and _needs_lift(a_k, metric)
            shape.append((m, p, lift_a, p > 0 and _needs_lift(c_k, metric)))
        key = (nv, nb, n_gen, tuple(shape), gram is not None)
        found = None if work is None else work.layouts.get(key)
        lay = _layout(key) if found is None else found
        if work is not None and found is None:
            if len(work.layouts) >= MAX_LAYOUTS:
                work.layouts.clear()
            work.layouts[key] = lay
        if gram is not None and (lay.gram_rows is None or not np.array_equal(top.A, lay.gram_rows)):
            lay.set_objective(top.A, gram)
            lay.inverse = metric  # inverted above already: not again when _reuse asks
        if work is not None:
            work.last = (hierarchy, nb, n_gen, tuple(shape), lay)
    copy = np.copyto
    if box is not None:
        copy(lay.box_lower, box[0])
        copy(lay.box_upper, box[1])
    if n_gen:
        lay.a[lay.general_rows, :nv] = g
        lay.bu[lay.general_bounds] = h
    for k, a_rows, upper, lower in lay.views:
        lv = levels[k]
        if lower is not None:
            copy(a_rows, lv.A)
            copy(upper, lv.b)
            copy(lower, lv.b)
        else:
            copy(a_rows, lv.C)
            copy(upper, lv.d)
    if lay.f is not None:
        top = levels[-1]
        f = lay.f[:nv]
        np.matmul(top.b, top.A, out=f)
        np.negative(f, out=f)
    return lay
