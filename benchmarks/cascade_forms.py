"""Null-space form against equality form of the cascade: the measurement behind the choice.

The equality form solves level k over all of ``dq`` with the higher levels locked as QP
equalities ``A_j dq = A_j dq*_j`` (and ``eps |dq|^2`` for a positive-definite Hessian);
the null-space form (diffik.solve.backends.cascade) parametrizes ``dq = dq* + Z z``.
Both run through
qpsolvers with the tabled settings, on the problems of benchmarks/solver_accuracy.py:
worst relative error against the closed form, failures, time per problem (344
problems without limits), and failures on 50 problems with an active box.

Usage: ``python benchmarks/cascade_forms.py [solver ...]`` (default: daqp quadprog osqp
clarabel).
"""

from __future__ import annotations

import functools
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as sp
from solver_accuracy import box_problems, random_hierarchies, scene_hierarchies

import diffik
from diffik.solve.api import Hierarchy
from diffik.solve.backends.cascade import solve_cascade
from diffik.solve.registry import SOLVERS


def equality_cascade(h: Hierarchy, solver: str, eps: float = 1e-9, **settings: Any) -> np.ndarray:
    """The equality form: one QP per level over ``dq``, higher levels as equalities."""
    nv = h.nv
    dq = np.zeros(nv)
    locks_a: list[np.ndarray] = []
    locks_b: list[np.ndarray] = []
    for lv in h.levels:
        p: Any = lv.A.T @ lv.A + eps * max(1.0, float(np.linalg.norm(lv.A, 2)) ** 2) * np.eye(nv)
        q = -lv.A.T @ lv.b
        a: Any = np.vstack(locks_a) if locks_a else None
        b = np.concatenate(locks_b) if locks_b else None
        g: Any = h.G if h.G.shape[0] else None
        hh = h.h if h.G.shape[0] else None
        if solver not in qpsolvers.dense_solvers:
            p = sp.csc_matrix(p)
            a = None if a is None else sp.csc_matrix(a)
            g = None if g is None else sp.csc_matrix(g)
        problem = qpsolvers.Problem(p, q, g, hh, a, b)
        sol = qpsolvers.solve_problem(problem, solver=solver, **settings)
        if not sol.found or sol.x is None:
            raise diffik.SolverFailure(solver, None, "no solution found")
        dq = sol.x
        locks_a.append(lv.A)
        locks_b.append(lv.A @ dq)
    return dq


def main(solvers: list[str]) -> None:
    problems = [*random_hierarchies(200), *scene_hierarchies(30)]
    refs = [diffik.solve_hierarchy(p, "closed-form").dq for p in problems]
    boxed = [h for h, _ in box_problems(50)]
    for solver in solvers:
        table = SOLVERS[solver].settings
        plain = {k: v for k, v in table.items() if k not in ("regularization", "relax")}
        forms: dict[str, Callable[[Hierarchy], np.ndarray]] = {
            "null-space": functools.partial(solve_cascade, solver=solver, **table),
            "equality": functools.partial(equality_cascade, solver=solver, **plain),
        }
        for name, run in forms.items():
            worst, fails = 0.0, 0
            start = time.perf_counter()
            for p, ref in zip(problems, refs, strict=True):
                try:
                    dq = run(p)
                except Exception:  # any solver error counts as a failure here
                    fails += 1
                    continue
                worst = max(worst, float(np.abs(dq - ref).max() / max(1.0, np.abs(ref).max())))
            per = (time.perf_counter() - start) / len(problems)
            box_fails = 0
            for h in boxed:
                try:
                    run(h)
                except Exception:
                    box_fails += 1
            print(
                f"{solver:9s} {name:10s} free: worst {worst:.1e}, {fails} failures of "
                f"{len(problems)}, {per * 1e6:.0f} us/problem; box: {box_fails} failures of 50"
            )


if __name__ == "__main__":
    warnings.simplefilter("ignore")
    main(sys.argv[1:] or ["daqp", "quadprog", "osqp", "clarabel"])
