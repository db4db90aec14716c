"""Rows from tasks and limits: what each entry of a level contributes, validated.

The kinds of entry and their formulas are stated in :mod:`diffik.tasks.kinds`. An
equality task gives ``A = diag(c) J`` and ``b = c * (f - a e)`` (rows of cost 0
dropped); an inequality task or a limit gives ``C = c G`` and ``d = c h`` (rows with
``h = +inf`` dropped); an objective-only task ``1/2 dq^T H dq + c^T dq`` gives
``A = L^T``, ``b = -L^{-1} c`` with ``H = L L^T``. Every value is checked: shapes
against ``nv``, finiteness, and a task's own errors (mink's, or a target not set)
become :class:`InvalidInput` naming the level and entry.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mink
import numpy as np

from ..exceptions import DiffIKError, InvalidInput, TargetNotSet
from ..tasks.kinds import Kind, entry_kind, has_feedforward, refusal
from ..validate import check_rows
from .entry_models import check_entry_model, model_name, model_text


def entry_name(entry: Any) -> str:
    """The class name of a task or limit, for reports."""
    return type(entry).__name__


Where = str | tuple[int, int]
"""Where an entry sits, for messages: a label, or ``(level, entry)`` (0-based;
level -1 for the hard limits), formatted only when a message is raised."""


def label(where: Where, entry: Any) -> str:
    """``"level 2, entry 1 (PostureTask)"`` or ``"limit 1 (VelocityLimit)"``."""
    if isinstance(where, str):
        return where
    k, i = where
    if k < 0:
        return f"limit {i + 1} ({entry_name(entry)})"
    return f"level {k + 1}, entry {i + 1} ({entry_name(entry)})"


def task_error(where: Where, entry: Any, exc: Exception) -> InvalidInput:
    """A task's own error as a labelled :class:`InvalidInput` (``"level 2, entry 1
    (PostureTask): ..."``): a target not set (mink's or diffik's) as
    :class:`diffik.TargetNotSet`, any other ``mink.MinkError`` as :class:`InvalidInput`."""
    cls = TargetNotSet if isinstance(exc, (TargetNotSet, mink.exceptions.TargetNotSet)) else None
    return (cls or InvalidInput)(f"{label(where, entry)}: {exc}")


def _failed(where: Where, entry: Any, call: str, exc: Exception, model: Any) -> InvalidInput:
    """A ``TypeError``, ``ValueError`` or ``IndexError`` raised inside an entry's ``call``
    (MuJoCo's, say, for an entry built on another model), labelled."""
    ours = model_text(model.nq, model.nv, model_name(model))
    return InvalidInput(
        f"{label(where, entry)}: {call} failed ({type(exc).__name__}: {exc}) on the "
        f"configuration's model ({ours}); was it built on another model?"
    )


def task_cost(task: Any, k: int, where: Where) -> np.ndarray:
    """The task's row weights as a (k,) array: its ``cost``, a scalar broadcast to k rows."""
    cost = task.cost
    if type(cost) is np.ndarray and cost.shape == (k,):
        return cost
    cost = np.asarray(cost, dtype=float)
    if cost.ndim == 0:
        cost = np.full(k, float(cost))
    if cost.shape != (k,):
        raise InvalidInput(
            f"{label(where, task)}: cost must be a scalar or of shape ({k},), got {task.cost!r}"
        )
    return cost


def evaluate_task(
    task: Any, configuration: mink.Configuration, dt: float, where: Where
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None]:
    """``(e, J, f, c, keep)`` of an equality task, validated.

    ``e`` (k,) error, ``J`` (k, nv) Jacobian, ``f`` (k,) feed-forward or None, ``c`` (k,)
    row weights and ``keep`` the indices of the rows of nonzero weight (None: all k).
    Each of ``compute_error``, ``compute_jacobian`` and ``compute_feedforward`` is called
    once; the task's own errors become :class:`InvalidInput` naming the entry
    (:func:`task_error`), and so does a ``TypeError``, ``ValueError`` or ``IndexError``
    raised inside it (MuJoCo's, say, for a task of another model).
    """
    model = configuration.model
    nv = model.nv
    try:
        e = task.compute_error(configuration)
        jac = task.compute_jacobian(configuration)
        ff = task.compute_feedforward(configuration, dt) if has_feedforward(task) else None
    except (mink.exceptions.MinkError, TargetNotSet) as exc:
        raise task_error(where, task, exc) from exc
    except DiffIKError:
        raise
    except (TypeError, ValueError, IndexError) as exc:
        raise _failed(where, task, "compute_error or compute_jacobian", exc, model) from exc
    if type(e) is not np.ndarray or type(jac) is not np.ndarray:
        e, jac = np.asarray(e, dtype=float), np.asarray(jac, dtype=float)
    k = e.shape[0] if e.ndim == 1 else -1
    if jac.shape != (k, nv):
        raise InvalidInput(
            f"{label(where, task)}: the error must have shape (k,) and the Jacobian (k, {nv}) "
            f"(nv = {nv} of the model), got {e.shape} and {jac.shape}"
        )
    cost = task_cost(task, k, where)
    if ff is not None and (type(ff) is not np.ndarray or ff.shape != (k,)):
        ff = np.asarray(ff, dtype=float)
        if ff.shape != (k,):
            raise InvalidInput(
                f"{label(where, task)}: the feed-forward must have shape ({k},), got {ff.shape}"
            )
    keep = None if np.count_nonzero(cost) == k else np.flatnonzero(cost)
    return e, jac, ff, cost, keep


def fill_equality_rows(
    e: np.ndarray,
    jac: np.ndarray,
    cost: np.ndarray,
    gain: float,
    ff: np.ndarray | None,
    keep: np.ndarray | None,
    a_out: np.ndarray,
    b_out: np.ndarray,
) -> None:
    """Write ``A = diag(c) J`` into ``a_out`` (m, nv) and ``b = c * (f - a e)`` into ``b_out``.

    The one place the rows of an equality task are formed (:func:`equality_rows` and
    :class:`diffik.IKSolver`). ``keep``: the m rows kept (cost nonzero), None for all.
    """
    if keep is None:
        np.multiply(e, -gain, out=b_out)
        if ff is not None:
            b_out += ff
        b_out *= cost
        np.multiply(cost[:, None], jac, out=a_out)
        return
    c = cost[keep]
    b = e[keep] * (-gain)
    if ff is not None:
        b += ff[keep]
    np.multiply(c, b, out=b_out)
    np.multiply(c[:, None], jac[keep], out=a_out)


def non_finite_rows(
    task: Any,
    where: Where,
    e: np.ndarray,
    jac: np.ndarray,
    cost: np.ndarray,
    ff: np.ndarray | None,
) -> InvalidInput:
    """The error naming which of a task's quantities are not finite."""
    what = {
        "error": e,
        "Jacobian": jac,
        "cost": cost,
        "gain": task.gain,
        "feed-forward": ff if ff is not None else 0.0,
    }
    bad = [n for n, v in what.items() if not np.all(np.isfinite(v))]
    return InvalidInput(
        f"{label(where, task)}: the task's {', '.join(bad) or 'rows'} must be finite, got "
        + "; ".join(f"{n} = {what[n]!r}" for n in bad)
    )


def equality_rows(
    task: Any, configuration: mink.Configuration, dt: float, where: Where
) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of an equality task: ``A = diag(c) J``, ``b = c * (f - a e)``.

    Rows of cost 0 are dropped; one finiteness check on the result.
    """
    e, jac, ff, cost, keep = evaluate_task(task, configuration, dt, where)
    m = e.shape[0] if keep is None else keep.size
    a, b = np.empty((m, jac.shape[1])), np.empty(m)
    fill_equality_rows(e, jac, cost, float(task.gain), ff, keep, a, b)
    if not math.isfinite(np.add.reduce(a, None) + np.add.reduce(b)):
        raise non_finite_rows(task, where, e, jac, cost, ff)
    return a, b


def inequality_rows(
    entry: Any, configuration: mink.Configuration, dt: float, where: Where
) -> tuple[np.ndarray, np.ndarray]:
    """``(C, d)`` of a limit or inequality task: ``C = c G``, ``d = c h``, +inf rows dropped.

    Raises:
        InvalidInput: mink's errors, rows of bad shape or values, a limit built on a
            model of other sizes than the configuration's.
    """
    model = configuration.model
    nv = model.nv
    check_entry_model(entry, model, where)
    try:
        con = entry.compute_qp_inequalities(configuration, dt)
    except (mink.exceptions.MinkError, TargetNotSet) as exc:
        raise task_error(where, entry, exc) from exc
    except DiffIKError:
        raise
    except (TypeError, ValueError, IndexError) as exc:
        raise _failed(where, entry, "compute_qp_inequalities", exc, model) from exc
    if con.G is None and con.h is None:
        return np.zeros((0, nv)), np.zeros(0)
    g, h = check_rows(con.G, con.h, nv, label(where, entry))
    cost = float(getattr(entry, "cost", 1.0))
    if not np.isfinite(cost) or cost < 0:
        raise InvalidInput(
            f"{label(where, entry)}: cost must be a finite scalar >= 0, got {cost!r}"
        )
    keep = np.isfinite(h)
    if cost == 0.0:
        keep[:] = False
    if not keep.all():
        g, h = g[keep], h[keep]
    return cost * g, cost * h


#: Eigenvalues of an objective's Hessian at most this times its largest (times nv) are
#: taken as zero: the semi-definite case (the Cholesky factor is not used there).
RANK_RTOL = 1e-12
#: Symmetry asked of an objective's Hessian, relative to its largest entry.
SYMMETRY_RTOL = 1e-9


def objective_rows(
    task: Any, configuration: mink.Configuration, where: Where
) -> tuple[np.ndarray, np.ndarray]:
    r"""``(A, b)`` of an objective-only task: ``1/2 dq^T H dq + c^T dq`` as rows.

    With ``H = L L^T`` (Cholesky), ``1/2 dq^T H dq + c^T dq = 1/2 |A dq - b|^2 - 1/2 |b|^2``
    with ``A = L^T`` (nv, nv) and ``b = -L^{-1} c`` (nv,): the same scale as an equality
    task's rows, whose mink objective is ``1/2 |A dq - b|^2`` up to a constant. When
    ``H`` is only semi-definite (rank r < nv, e.g. a zero cost), the eigen-factorization
    ``H = V diag(w) V^T`` gives r rows ``A = diag(sqrt w) V^T``, ``b = -diag(1/sqrt w)
    V^T c``; ``c`` must then lie in the range of ``H`` (else the objective is unbounded
    below). The level residual reported for these rows, ``|A dq - b|``, is
    ``sqrt(2 f(dq) + |b|^2)`` with ``f`` the objective: it is smallest at f's minimizer.

    Raises:
        InvalidInput: naming the entry: ``H`` not (nv, nv), ``c`` not (nv,), a non-finite
            value, ``H`` not symmetric or not positive semi-definite, ``c`` outside the
            range of ``H``, or the task's own error (a mink ``dt`` not set).
    """
    nv = configuration.model.nv
    try:
        objective = task.compute_qp_objective(configuration)
    except (mink.exceptions.MinkError, TargetNotSet) as exc:
        raise task_error(where, task, exc) from exc
    what = label(where, task)
    try:
        hess, lin = objective
    except (TypeError, ValueError):
        raise InvalidInput(
            f"{what}: compute_qp_objective must return (H, c) (a mink.Objective), got {objective!r}"
        ) from None
    hess, lin = np.asarray(hess, dtype=float), np.asarray(lin, dtype=float)
    if hess.shape != (nv, nv) or lin.shape != (nv,):
        raise InvalidInput(
            f"{what}: the objective's H must have shape ({nv}, {nv}) and c ({nv},) "
            f"(nv = {nv} of the model), got {hess.shape} and {lin.shape}"
        )
    if not (np.all(np.isfinite(hess)) and np.all(np.isfinite(lin))):
        raise InvalidInput(f"{what}: the objective's H and c must be finite, got {objective!r}")
    scale = float(np.max(np.abs(hess), initial=0.0))
    asym = float(np.max(np.abs(hess - hess.T), initial=0.0))
    if asym > SYMMETRY_RTOL * scale:
        raise InvalidInput(
            f"{what}: the objective's H must be symmetric, got max |H - H^T| = {asym:.3g} "
            f"(max |H| = {scale:.3g})"
        )
    if scale == 0.0:
        if np.any(lin):
            raise InvalidInput(f"{what}: the objective is unbounded below: H = 0, c = {lin!r}")
        return np.zeros((0, nv)), np.zeros(0)
    hess = 0.5 * (hess + hess.T)
    try:
        low = np.linalg.cholesky(hess)
        diag = np.diag(low)
        if float(np.min(diag)) ** 2 > nv * RANK_RTOL * scale:
            return low.T.copy(), -np.linalg.solve(low, lin)
    except np.linalg.LinAlgError:
        pass
    w, vecs = np.linalg.eigh(hess)
    top = float(w[-1])
    if w[0] < -math.sqrt(RANK_RTOL) * top:
        raise InvalidInput(
            f"{what}: the objective's H must be positive semi-definite, got the smallest "
            f"eigenvalue {w[0]:.3g} (largest {top:.3g})"
        )
    keep = w > nv * RANK_RTOL * top
    w, vecs = w[keep], vecs[:, keep]
    proj = vecs.T @ lin
    outside = float(np.linalg.norm(lin - vecs @ proj))
    if outside > 1e-9 * float(np.linalg.norm(lin)):
        raise InvalidInput(
            f"{what}: the objective is unbounded below: c has a component of norm "
            f"{outside:.3g} in the null space of H (rank {w.size} of {nv})"
        )
    root = np.sqrt(w)
    return root[:, None] * vecs.T, -proj / root


def stack(blocks: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    if len(blocks) == 1:
        return blocks[0]
    return np.vstack([m for m, _ in blocks]), np.concatenate([v for _, v in blocks])


def check_levels(levels: Any) -> list[list[Any]]:
    """``levels`` as lists of entries, each of a kind of :mod:`diffik.tasks.kinds`, or
    InvalidInput naming the level and entry."""
    return classify_levels(levels)[0]


def classify_levels(levels: Any) -> tuple[list[list[Any]], list[list[Kind]]]:
    """:func:`check_levels` and the kind of every entry (each classified once).

    Raises:
        InvalidInput: as :func:`check_levels`.
    """
    ok = isinstance(levels, Sequence) and not isinstance(levels, (str, bytes)) and len(levels)
    if not ok:
        raise InvalidInput(
            f"levels must be a non-empty sequence of levels (each a list of tasks), got {levels!r}"
        )
    out = []
    kinds: list[list[Kind]] = []
    for k, level in enumerate(levels):
        if not isinstance(level, Sequence) or isinstance(level, (str, bytes)) or not level:
            raise InvalidInput(
                f"level {k + 1} must be a non-empty sequence of tasks, got {level!r}"
                " (wrap a single task in a list: [[task]])"
            )
        row = []
        for i, entry in enumerate(level):
            kind = entry_kind(entry)
            if kind is None:
                raise InvalidInput(f"{label((k, i), entry)}: {refusal(entry)}")
            row.append(kind)
        out.append(list(level))
        kinds.append(row)
    return out, kinds


def check_configuration(configuration: Any, model: Any) -> None:
    """InvalidInput unless ``configuration`` is a mink configuration of a model like ``model``."""
    other = getattr(configuration, "model", None)
    if other is None or getattr(configuration, "data", None) is None:
        raise InvalidInput(
            f"configuration must be a mink.Configuration (with model and data), "
            f"got {type(configuration).__name__}"
        )
    if other.nv != model.nv or other.nq != model.nq:
        raise InvalidInput(
            f"the configuration's model has nq = {other.nq}, nv = {other.nv}: expected the "
            f"solver's (nq = {model.nq}, nv = {model.nv})"
        )
