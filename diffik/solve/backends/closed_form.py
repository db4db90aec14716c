r"""The closed-form backend: the recursive task-priority projector.

For a hierarchy of equality rows only, level ``k`` asking ``A_k dq = b_k``,

.. math::

    dq_k = dq_{k-1} + (A_k P_{k-1})^\# (b_k - A_k dq_{k-1}), \qquad
    P_k = P_{k-1} - (A_k P_{k-1})^+ (A_k P_{k-1}),

with ``X^# = X^T (X X^T + l^2 I)^{-1}`` the damped pseudo-inverse (Chiaverini
1997; ``l = damping``, 0 gives the Moore-Penrose one with the relative cut-off
:data:`diffik.hqp.projector.RCOND`). It is the exact lexicographic least-squares
optimum and, after the last level, the minimum-norm one.

Inequality rows inside a level cannot be honoured by a projector: they are
refused with :class:`~diffik.exceptions.LimitsNotSupported`. Hard limits are
accepted only when the step satisfies them all (to :data:`LIMIT_TOL`): the
unconstrained lexicographic optimum is then also the constrained one, so the
answer is exact; otherwise the call is refused the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ...exceptions import InvalidInput, LimitsNotSupported
from ...hqp.linalg import RCOND, constrained_step, full_row_rank_step, level_step
from ...validate import check_scalar
from ..registry import available_solvers, register

if TYPE_CHECKING:
    from ...hqp.problem import Hierarchy, Level

#: Slack [rad] allowed on ``G dq <= h`` before the closed form refuses hard limits.
LIMIT_TOL = 1e-9


def _refuse(what: str) -> LimitsNotSupported:
    others = [s for s in available_solvers() if s != "closed-form"]
    return LimitsNotSupported(
        f"the closed-form backend cannot honour {what}; "
        f"use one of the QP backends: {', '.join(others)}"
    )


def solve_closed_form(
    hierarchy: Hierarchy, solver: str = "closed-form", damping: float = 0.0, **options: Any
) -> np.ndarray:
    """Solve ``hierarchy`` by the recursive projector.

    Args:
        hierarchy: levels of equality rows (inequality rows are refused).
        solver: ignored (always ``"closed-form"``).
        damping: Chiaverini's damping ``l >= 0`` of every level's pseudo-inverse.
        options: none are accepted.

    Returns:
        (nv,) the step ``dq`` [rad].

    Raises:
        LimitsNotSupported: a level has inequality rows, or the step violates a hard limit.
    """
    if options:
        check_options(solver, options)  # raises: it takes no option but damping
    if type(damping) is not float or damping != 0.0:
        damping = check_scalar(damping, "damping", "finite and >= 0", nonneg=True)
    levels = hierarchy.levels
    last = -1  # the last level with rows: it needs no null space
    for k, lv in enumerate(levels):
        if lv.C.shape[0]:
            raise _refuse(f"the inequality rows of level {k + 1} ({', '.join(lv.names)})")
        if lv.A.shape[0]:
            last = k
    dq, _ = leading_optimum(levels[: last + 1], damping, last_basis=False)
    if dq is None:
        dq = np.zeros(hierarchy.nv)
    if hierarchy.G.shape[0]:
        viol = hierarchy.G @ dq - hierarchy.h
        # max(1, |h|) >= 1: below LIMIT_TOL itself every row passes without the scaling.
        if viol.max() > LIMIT_TOL and np.any(
            viol > LIMIT_TOL * np.maximum(1.0, np.abs(hierarchy.h))
        ):
            bad = int(np.argmax(viol))
            name = next(
                n
                for n, sl in zip(hierarchy.limit_names, hierarchy.limit_slices, strict=True)
                if sl.start <= bad < sl.stop
            )
            raise _refuse(f"the active hard limit {name} (row {bad} exceeded by {viol[bad]:.3g})")
    return dq


State = tuple["np.ndarray | None", "np.ndarray | None"]
"""``(dq, Z)`` after some levels: their minimum-norm lexicographic optimum (None: still
zero) and an orthonormal basis (nv, r) of the freedom they leave (None: all of it)."""


#: After a QR that did not prove the rank (rank-deficient levels: the SVD decided), how
#: many calls with the same ``memo`` go straight to the SVD before the QR is tried again.
#: 4, not 16: unitree_h1's feet and CoM fail the proof on a few scattered steps (4 % while
#: it walks), and 16 calls after each left most steps to the SVD (leading levels 85
#: against 91 us, median, one process).
QR_RETRY = 4

Memo = dict[Any, int]


def _skip(memo: Memo | None, key: Any) -> bool:
    """Whether the fast path of ``key`` failed within the last :data:`QR_RETRY` calls
    (then count this call down)."""
    if memo is None:
        return False
    left = memo.get(key, 0)
    if left > 0:
        memo[key] = left - 1
        return True
    return False


def leading_optimum(
    levels: Sequence[Level],
    damping: float = 0.0,
    last_basis: bool = True,
    memo: Memo | None = None,
    states: list[State | None] | None = None,
) -> State:
    r"""``(dq, Z)`` after the equality rows of ``levels``: the recursion of the module notes.

    ``dq`` is the lexicographic least-squares optimum of the levels of minimum norm
    (``None``: zero, no level had rows) and ``Z`` an orthonormal basis (nv, r) of the
    freedom they leave (``None``: all of it; ``r`` may be 0), so their optima are exactly
    ``dq + Z z``, with ``dq`` orthogonal to ``Z``. ``last_basis=False``: no basis after the
    last level (``Z`` is None then: what :func:`solve_closed_form` needs). Inequality rows
    are not looked at (the caller refuses or skips them). :func:`blocks_optimum` on the
    levels' ``(A, b)``.

    **Stacked levels.** Undamped, the leading levels whose rows together are no more than
    ``nv`` are first factored as one block: when that block has full row rank (proved by
    :func:`~diffik.hqp.linalg.full_row_rank_step`) every one of those levels is met
    exactly, so their lexicographic optima are the solutions of the block, and its
    minimum-norm solution and null space are the recursion's; one factorization instead
    of one per level (Menagerie's unitree_g1 feet, CoM and palms: 21 x 43, 40 against 70
    us). Otherwise, and for the levels after the block, level by level. With
    ``last_basis=False`` the block and the next level, when that level uses up the
    freedom, are first one constrained least squares (:func:`constrained_optimum`).

    ``memo`` (a dict kept by the caller from step to step, e.g. a hierarchy's workspace):
    where the stacked block or a level's QR did not prove the rank (Menagerie's
    unitree_h1 at its home pose: its feet and CoM are then rank-deficient; of condition
    4e5 once it moves), the next :data:`QR_RETRY` calls go straight to the level-by-level
    SVD: the same answer (the SVD is what decides), without the QR's cost (17 and 15 us
    there).

    ``states`` (a list, filled here): the state after each level the recursion solved on
    its own, ``states[j]`` that of the first ``j + 1`` levels (None for the levels of the
    stacked block; none after the freedom is used up). The state of ``levels[:1]`` is
    ``leading_optimum(levels[:1])``'s, the same numbers: a caller that then needs fewer
    levels need not solve them again (:func:`~.elimination.solve_eliminated`).
    """
    return blocks_optimum(
        [(lv.A, lv.b) for lv in levels], damping, last_basis, memo=memo, states=states
    )


Block = tuple[np.ndarray, np.ndarray]
"""One level's equality rows ``(A, b)``: (m, nv) and (m,)."""


def blocks_optimum(
    blocks: Sequence[Block],
    damping: float = 0.0,
    last_basis: bool = True,
    held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    memo: Memo | None = None,
    states: list[State | None] | None = None,
) -> State:
    """:func:`leading_optimum` of equality blocks ``(A, b)``, highest priority first (no
    :class:`~diffik.hqp.problem.Level` needed: what the hdaqp polish solves each round).

    ``held``: ``(free, fixed, value)``, the dofs ``fixed`` held at ``value``: the blocks
    are solved on the ``free`` dofs' columns, the held dofs' part moved to the right-hand
    sides (``a[:, free]``, ``b - a[:, fixed] value``), and ``dq`` and ``Z`` are over the
    free dofs. Once no freedom is left the later blocks cannot move ``dq``: they are not
    looked at (nor, with ``held``, their columns taken). ``memo`` and ``states``: as
    :func:`leading_optimum`'s."""
    count = len(blocks)
    taken: list[Block | None] = [None] * count

    def block(k: int) -> Block:
        got = taken[k]
        if got is None:
            a, b = blocks[k]
            if held is not None:
                free, fixed, value = held
                a, b = a.take(free, axis=1), b - a.take(fixed, axis=1) @ value
            got = taken[k] = (a, b)
        return got

    state: State = (None, None)
    lam2 = damping * damping
    start = 0
    if not lam2 and count > 1:
        nv = blocks[0][0].shape[1] if held is None else held[0].size
        rows, stack = _fitting([a.shape[0] for a, _ in blocks], nv)
        # With dofs held, a level may keep fewer free columns than it has rows: then the
        # stacked blocks cannot have full row rank and their QR could only fail to prove it.
        short = held is not None and rows > 0 and _short([block(k)[0] for k in range(stack)])
        if stack < count and rows and not last_basis and not short:
            # The leading blocks stacked, the next using up their freedom (the later ones
            # cannot move dq then): one constrained least squares (constrained_optimum).
            x = _constrained([block(k) for k in range(stack)], block(stack), memo)
            if x is not None:
                return x, None
        if stack > 1 and rows and not short and not _skip(memo, ("stack", stack)):
            a = np.concatenate([block(k)[0] for k in range(stack)])
            b = np.concatenate([block(k)[1] for k in range(stack)])
            found = full_row_rank_step(a, b, last_basis or stack < count)
            if found is not None:
                state, start = found, stack
            elif memo is not None:
                memo[("stack", stack)] = QR_RETRY
    last = count - 1
    for k in range(start, count):
        basis = state[1]
        if basis is not None and not basis.shape[1]:  # no freedom left
            return state[0], (basis if last_basis else None)
        a, b = block(k)
        key = ("qr", k)
        qr = not _skip(memo, key)
        state, proved = _block_state(a, b, state, lam2, last_basis or k < last, qr)
        if qr and proved is False and memo is not None:
            memo[key] = QR_RETRY
        if states is not None:
            states.extend([None] * (k - len(states)))  # the stacked block's levels
            states.append(state)
    return state


def _short(arrays: Sequence[np.ndarray]) -> bool:
    """Whether a block, or the stack of all, has fewer columns with a nonzero entry than
    rows: then the stack's rank is below its row count and no factorization can prove it
    full. On the polish's held dofs (Menagerie's aloha: a gripper's six rows on the five
    arm joints left free) this caught every constrained and stacked QR that failed, and no
    other, on run 0 of each of the four robots (the functional ``solve_ik``: 178 of 178
    failures, all on aloha)."""
    union = None
    for a in arrays:
        nonzero = np.logical_or.reduce(a != 0.0, axis=0)
        if int(np.count_nonzero(nonzero)) < a.shape[0]:
            return True
        union = nonzero if union is None else union | nonzero
    rows = sum(a.shape[0] for a in arrays)
    return union is not None and int(np.count_nonzero(union)) < rows


#: The memo key of :func:`constrained_optimum`'s path (:func:`blocks_optimum`).
CONSTRAINED = "constrained"


def constrained_optimum(levels: Sequence[Level], memo: Memo | None = None) -> np.ndarray | None:
    r"""The lexicographic optimum of ``levels`` (equality rows) when the leading levels
    whose rows together are at most ``nv`` have full row rank and the next level uses up
    the freedom they leave: then those are all met, the next is least squares on their
    solutions, and the later levels cannot move ``dq``. One constrained least squares
    (:func:`~diffik.hqp.linalg.constrained_step`, LAPACK's dgglse, both ranks proved).
    None where that does not hold or is not proved (the caller takes the recursion,
    :func:`leading_optimum`); ``memo``: as its (a failed proof skips this path for the next
    :data:`QR_RETRY` calls).

    The same answer as the recursion (see ``constrained_step``), which :func:`blocks_optimum`
    also takes this way when it needs no basis after the last level. Measured in one
    process on the leading levels and the posture of the robot benchmark's first steps:
    unitree_h1 35 against 106 us, unitree_g1 114 against 199, kuka_iiwa_14 22 against 64;
    per step (both ways on the same states, alternating; three runs each): ``IKSolver`` on
    unitree_h1 0.84 to 0.89 x, the iiwa 0.84 to 0.95, arm7's tip and posture 0.88 to 0.91,
    the closed form on planar3 0.88, unitree_g1 and aloha unchanged (a limit is active on
    most of their steps). Accuracy against a 50-digit solution of the KKT system, on
    unitree_h1's worst steps (the feet and CoM of condition 2e5 to 3e5): the step within
    3.5e-10 of its size (the recursion 7e-11), the stacked levels met to 1e-19 and the
    posture at its optimum to 4e-16, as the recursion's.
    """
    if len(levels) < 2:
        return None
    _, stack = _fitting([lv.A.shape[0] for lv in levels], levels[0].A.shape[1])
    if stack == len(levels):
        return None
    nxt = levels[stack]
    return _constrained([(lv.A, lv.b) for lv in levels[:stack]], (nxt.A, nxt.b), memo)


def _fitting(rows: list[int], nv: int) -> tuple[int, int]:
    """``(total, count)``: the rows and the number of the leading blocks (``rows`` each)
    whose rows together are at most ``nv`` (what may be stacked as one full-row-rank block)."""
    total = count = 0
    for m in rows:
        if total + m > nv:
            break
        total += m
        count += 1
    return total, count


def _constrained(above: list[Block], last: Block, memo: Memo | None) -> np.ndarray | None:
    """:func:`~diffik.hqp.linalg.constrained_step` of the blocks ``above`` stacked and the
    block ``last``; None where the shapes do not fit (``0 < p < n <= m + p``), or it is not
    proved (then the next :data:`QR_RETRY` calls skip it), or skipped."""
    m, n = last[0].shape
    p = sum(ab[0].shape[0] for ab in above)
    if not 0 < p < n or m + p < n or _skip(memo, CONSTRAINED):
        return None
    if len(above) == 1:
        a, b = above[0]
    else:
        a = np.concatenate([ab[0] for ab in above])
        b = np.concatenate([ab[1] for ab in above])
    x = constrained_step(last[0], last[1], a, b)
    if x is None and memo is not None:
        memo[CONSTRAINED] = QR_RETRY
    return x


def level_state(lv: Level, state: State, lam2: float = 0.0, basis_after: bool = True) -> State:
    """One level of the recursion from ``state`` (:data:`State`); ``lam2`` the squared
    damping; ``basis_after=False``: no basis after it (None)."""
    return block_state(lv.A, lv.b, state, lam2, basis_after)


def block_state(
    a: np.ndarray, b: np.ndarray, state: State, lam2: float = 0.0, basis_after: bool = True
) -> State:
    """:func:`level_state` of the equality rows ``a dq = b``."""
    return _block_state(a, b, state, lam2, basis_after, True)[0]


def _block_state(
    a: np.ndarray, b: np.ndarray, state: State, lam2: float, basis_after: bool, qr: bool
) -> tuple[State, bool | None]:
    """:func:`block_state`, and whether a QR was tried and proved the rank (None: none was
    tried); ``qr=False``: the SVD without trying."""
    dq, basis = state
    if not a.shape[0]:
        return (dq, (basis if basis_after else None)), None
    if basis is None:
        x = a
    else:
        r = basis.shape[1]
        if r == 1:
            # One free direction z left: X = A_k z is a column, X^# = X^T / (|X|^2 + l^2),
            # its one singular value |X| (kept above the same cut as below). No SVD needed.
            col = (a @ basis)[:, 0]
            g = float(col @ col)
            if math.sqrt(g) > RCOND * max(math.sqrt(g), math.sqrt(float(np.vdot(a, a)))):
                res = b if dq is None else b - a @ dq
                step = basis[:, 0] * (float(col @ res) / (g + lam2))
                dq = step if dq is None else dq + step
                basis = basis[:, :0]
            return (dq, (basis if basis_after else None)), None
        if not r:
            return (dq, (basis if basis_after else None)), None
        x = a @ basis
    res = b if dq is None else b - a @ dq
    norm_a = None if basis is None else math.sqrt(float(np.vdot(a, a)))
    y, null, proved = level_step(x, res, norm_a, lam2, basis_after, qr)
    if y is not None:
        step = y if basis is None else basis @ y
        dq = step if dq is None else dq + step
    if null is None:
        return (dq, None), proved
    return (dq, (null if basis is None else basis @ null)), proved


def check_options(solver: str, options: dict[str, Any]) -> None:
    """The closed form's options (:func:`diffik.solve.registry.check_options`): only
    ``damping``, finite and >= 0."""
    del solver
    extra = sorted(options.keys() - {"damping"})
    if extra:
        raise InvalidInput(f"the closed-form backend takes only 'damping', got {', '.join(extra)}")
    if "damping" in options:
        check_scalar(options["damping"], "damping", "finite and >= 0", nonneg=True)


register("closed-form", solve_closed_form, check_options)
