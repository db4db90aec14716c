"""Tight solvers are tight on random bounded hierarchies: a property test.

Random hierarchies of raw rows (nv 3 to 9, 2 or 3 levels, a rank-deficient level 30 %
of the time, a velocity box ``|dq_i| <= v_i dt``) are checked against an independent,
exact lexicographic reference (:func:`tests.helpers.lexicographic.lexicographic_box`:
SciPy's bounded least squares and a primal active-set method, each level proved optimal
by its KKT conditions). Every level is held to it, the lower ones too,
within :data:`LOWER` of the solver: a lower level may be *better* than the reference only
by a priority leak (level 1 given up below its round-off where its gradient vanishes, the
lock on its image off by up to the square root of that), and worse only by error.

Measured over seeds 0 to 2599 (worst relative error of a level below the first, issue
11's nineteenth session, before -> after its fixes): hdaqp 2.0e-7 (better: its polish
proved nothing where level 1's gradient was round-off) and 5.9e-9 (worse: a last level
met to ``MET_TOL`` was left as DAQP met it) -> 6.0e-13; pyqpmad 3.3e-8 (better: a
re-solve that tied its level was dropped) -> 2.2e-13; quadprog 1.6e-6 (better: its
``relax`` lets it over the box by 5e-10); the daqp cascade 3.3e-6 (better: its
regularization 1e-7 moves level 1's image by 9e-8), and two failures -> none (a level
QP whose optimum ``z = 0`` DAQP called infeasible). The weighted reference the test used
before (the levels above locked by a weight of 1e6) is within 6.5e-9 of the exact one on
seeds 0 to 599.

The seeds in ``@example`` are the ones that failed: the ``daqp`` cascade's "level 2: no
solution found (no status)" (17, 178: a degenerate vertex with Hessian eigenvalues of
1e-8, fixed by its regularization 1e-7), clarabel at its defaults 7.3e-5 off level 2
(169; its tolerances and regularization at 1e-12 now; also hdaqp's and pyqpmad's leaks
above, 2.0e-7 and 1.4e-8 better on level 2, level 1 met to 1e-15 at a zero gradient),
hdaqp's last level met to 9e-11 (922), the daqp cascade's failures (1962, 2306).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

import diffik
from diffik.solve.registry import tight_solvers, tolerance
from tests.helpers.lexicographic import lexicographic_box

#: Worst relative error of a level below the first against the exact reference, per
#: solver (module notes: measured over 2600 seeds, the bound about 20 times that for the
#: exact ones); a solver not named here is held to ten times its tolerance.
LOWER = {"hdaqp": 1e-11, "pyqpmad": 1e-11, "quadprog": 1e-5, "daqp": 1e-5}
SOLVERS = [s for s in tight_solvers() if s != "closed-form"]


def _problem(seed: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(3, 10))
    levels = []
    for _ in range(int(rng.integers(2, 4))):
        m = int(rng.integers(1, nv + 1))
        a = rng.normal(size=(m, nv))
        if m > 1 and rng.random() < 0.3:
            a[-1] = a[0] * rng.normal()  # a rank-deficient level
        levels.append((a, rng.normal(scale=0.1, size=m)))
    vel = rng.uniform(0.5, 3.0, nv) * 0.01  # a VelocityLimit box [rad per step]
    return levels, vel


@pytest.mark.parametrize("solver", SOLVERS)
@settings(max_examples=25, derandomize=True, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
@example(seed=17)
@example(seed=178)
@example(seed=169)
@example(seed=922)
@example(seed=1962)
@example(seed=2306)
def test_tight_solvers_meet_the_lexicographic_optimum(solver: str, seed: int) -> None:
    levels, vel = _problem(seed)
    nv = vel.size
    g, h = np.vstack([np.eye(nv), -np.eye(nv)]), np.concatenate([vel, vel])
    hier = diffik.Hierarchy.from_arrays(levels, G=g, h=h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # solvers' own status warnings
        sol = diffik.solve_hierarchy(hier, solver)  # a named solver: failures raise
    tol = tolerance(solver)
    assert float((g @ sol.dq - h).max()) <= tol * 1.0  # |h| < 1: the absolute tolerance
    ref = lexicographic_box(levels, -vel, vel)
    assume(None not in ref)  # unproved (2 of seeds 0 to 2599): no exact reference
    for k, (got, want) in enumerate(zip(sol.level_residuals, ref, strict=True)):
        assert want is not None
        bound = 10 * tol if k == 0 else LOWER.get(solver, 10 * tol)
        assert abs(got - want) <= bound * max(1.0, want), f"level {k + 1}: {got} vs {want}"
