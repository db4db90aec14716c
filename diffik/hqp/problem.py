"""A hierarchy as plain arrays: :class:`Level` and :class:`Hierarchy`.

What :func:`diffik.build_hierarchy` makes from tasks and limits, and what every
backend solves; it can also be written directly from arrays
(:meth:`Hierarchy.from_arrays`), without MuJoCo. :func:`check_hierarchy` checks one made
by its constructor (:func:`diffik.solve_hierarchy` does, before it solves).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import InvalidInput
from ..validate import check_rows


@dataclass
class Level:
    """One priority level as plain arrays.

    Attributes:
        A: (m, nv) weighted equality rows (``m`` may be 0).
        b: (m,) their right-hand side.
        C: (p, nv) soft inequality rows ``C dq <= d`` (``p`` may be 0).
        d: (p,) their bounds.
        names: class names of the level's entries, for reports.
    """

    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    d: np.ndarray
    names: tuple[str, ...] = ()

    @property
    def nrows(self) -> int:
        """Number of rows, equality plus inequality."""
        return int(self.A.shape[0] + self.C.shape[0])


@dataclass
class Hierarchy:
    """What :func:`build_hierarchy` returns: a hierarchy as plain arrays.

    Attributes:
        levels: the levels, highest priority first.
        G: (r, nv) hard rows ``G dq <= h``, shape (0, nv) when there are none.
        h: (r,) their bounds.
        limit_names: class name of each hard limit.
        limit_slices: the rows of ``G`` each limit contributed.
        nv: dimension of the tangent space.
        box: ``(lb, ub)`` (nv,) each when the hard rows include box limits
            (ConfigurationLimit, VelocityLimit) whose intersection is
            ``lb <= dq <= ub``; ``None`` otherwise. Redundant with ``G, h``: a
            backend may use it as simple bounds.
        general: indices of the rows of ``G`` that ``box`` does not cover
            (``None``: all of them).
        scratch: (2, nv) work buffer of the step check
            (:func:`diffik.solve.fallback.check_step`), or ``None`` (one is allocated per
            check); a hierarchy reused every step (:class:`diffik.IKSolver`) keeps one.
        workspace: what the backends reuse from one solve of this hierarchy to the next
            (``"hdaqp"``: its layouts and DAQP model, :mod:`diffik.solve.backends.hdaqp_layout`;
            ``"box_rows"``: the cascade's ``[I; -I]``), or ``None``: a one-off problem, each
            solve starts cold. Given by the :class:`~diffik.hqp.build.HierarchyBuilder` an
            :class:`diffik.IKSolver` keeps, shared by the copies made of the hierarchy
            (``dataclasses.replace``, the chatter guard's damped copy).
        plans: what a backend finds from where the rows are nonzero alone (the joint
            groups of :mod:`diffik.solve.backends.separable`), kept by pattern: the same
            answer with it as without, so every builder's hierarchy keeps one, a one-off
            (functional) call's too; ``None``: found again at every solve.
    """

    levels: list[Level]
    G: np.ndarray
    h: np.ndarray
    limit_names: tuple[str, ...]
    limit_slices: tuple[slice, ...]
    nv: int
    box: tuple[np.ndarray, np.ndarray] | None = None
    general: np.ndarray | None = None
    scratch: np.ndarray | None = field(default=None, repr=False, compare=False)
    workspace: dict[str, Any] | None = field(default=None, repr=False, compare=False)
    plans: dict[Any, Any] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_arrays(
        cls,
        levels: Sequence[Sequence[Any]],
        G: np.ndarray | None = None,
        h: np.ndarray | None = None,
        nv: int | None = None,
    ) -> Hierarchy:
        """A hierarchy from ``[(A_1, b_1), (A_2, b_2, C_2, d_2), ...]`` and ``G, h``.

        Each level is ``(A, b)`` or ``(A, b, C, d)``; ``A`` may be ``None`` for a
        level of inequality rows only. ``nv`` is inferred when omitted.
        """
        if not isinstance(levels, Sequence) or isinstance(levels, (str, bytes)):
            raise InvalidInput(
                f"levels must be a sequence of (A, b) or (A, b, C, d) tuples, got {levels!r}"
            )
        for k, lv in enumerate(levels):
            if not isinstance(lv, (tuple, list)) or len(lv) not in (2, 4):
                raise InvalidInput(f"level {k + 1}: expected (A, b) or (A, b, C, d), got {lv!r}")
        if nv is not None and (
            isinstance(nv, bool) or not isinstance(nv, (int, np.integer)) or nv < 1
        ):
            raise InvalidInput(f"nv must be a positive integer, got {nv!r}")
        if nv is None:
            shapes = []
            found: list[tuple[str, Any]] = [
                *((f"level {k + 1}", m) for k, lv in enumerate(levels) for m in lv[::2]),
                ("G", G),
            ]
            for what, m in found:
                try:
                    shape = np.shape(m)
                except ValueError:  # a ragged list
                    raise InvalidInput(f"{what}: expected arrays of numbers, got {m!r}") from None
                if len(shape) == 2:
                    shapes.append(shape[1])
            if not shapes:
                raise InvalidInput("cannot infer nv from an empty hierarchy: pass nv")
            nv = int(shapes[0])
        out = []
        for k, lv in enumerate(levels):
            a, b = check_rows(lv[0], lv[1], nv, f"level {k + 1} (A, b)", bounds=False)
            c_in, d_in = (lv[2], lv[3]) if len(lv) == 4 else (None, None)
            c, d = check_rows(c_in, d_in, nv, f"level {k + 1} (C, d)")
            out.append(Level(a, b, c, d, ("array",)))
        g, hh = check_rows(G, h, nv, "hard rows (G, h)")
        names = ("array",) if g.shape[0] else ()
        slices = (slice(0, g.shape[0]),) if g.shape[0] else ()
        return cls(out, g, hh, names, slices, nv)


def check_hierarchy(hierarchy: Any) -> None:
    """InvalidInput unless ``hierarchy`` is a :class:`Hierarchy` whose arrays are what its
    fields say: the checks of :meth:`Hierarchy.from_arrays` (numpy arrays of the stated
    shapes, finite rows, equality right-hand sides finite, bounds finite or ``+inf``), on
    one made by the constructor; and ``box`` two (nv,) arrays without NaN, ``general``
    indices of rows of ``G``."""
    if not isinstance(hierarchy, Hierarchy):
        raise InvalidInput(
            "expected a diffik.Hierarchy (diffik.build_hierarchy, Hierarchy.from_arrays), "
            f"got {type(hierarchy).__name__}"
        )
    nv = hierarchy.nv
    if isinstance(nv, bool) or not isinstance(nv, (int, np.integer)) or nv < 1:
        raise InvalidInput(f"the hierarchy's nv must be a positive integer, got {nv!r}")
    levels = hierarchy.levels
    if not isinstance(levels, Sequence) or isinstance(levels, (str, bytes)):
        raise InvalidInput(f"the hierarchy's levels must be a list of Level, got {levels!r}")
    blocks = []
    for k, lv in enumerate(levels):
        if not isinstance(lv, Level):
            raise InvalidInput(
                f"level {k + 1} must be a diffik.Level, got {type(lv).__name__} "
                "(Hierarchy.from_arrays takes (A, b) or (A, b, C, d) tuples)"
            )
        blocks += [(lv.A, lv.b, f"level {k + 1} (A, b)", False)]
        blocks += [(lv.C, lv.d, f"level {k + 1} (C, d)", True)]
    blocks.append((hierarchy.G, hierarchy.h, "hard rows (G, h)", True))
    for m, v, what, bounds in blocks:
        if type(m) is not np.ndarray or type(v) is not np.ndarray:
            raise InvalidInput(
                f"{what}: expected numpy arrays, got {type(m).__name__} and {type(v).__name__} "
                "(Hierarchy.from_arrays converts)"
            )
        check_rows(m, v, nv, what, bounds)
    if hierarchy.box is not None:
        box = hierarchy.box
        ok = isinstance(box, tuple) and len(box) == 2
        if not ok or any(type(x) is not np.ndarray or x.shape != (nv,) for x in box):
            raise InvalidInput(
                f"the hierarchy's box must be two ({nv},) arrays (lb, ub), got {box!r}"
            )
        if np.any(np.isnan(box[0])) or np.any(np.isnan(box[1])):
            raise InvalidInput(f"the hierarchy's box must not hold NaN, got {box!r}")
    general = hierarchy.general
    if general is not None:
        rows = hierarchy.G.shape[0]
        if (
            type(general) is not np.ndarray
            or general.ndim != 1
            or general.dtype.kind not in "iu"
            or (general.size and (general.min() < 0 or general.max() >= rows))
        ):
            raise InvalidInput(
                f"the hierarchy's general must be indices of rows of G (0 to {rows - 1}), "
                f"got {general!r}"
            )
