"""Tight solvers are tight on random bounded hierarchies: a property test.

Random hierarchies of raw rows (nv 3 to 9, 2 or 3 levels, a rank-deficient level 30 %
of the time, a velocity box ``|dq_i| <= v_i dt``) are checked against an independent
lexicographic reference: SciPy's bounded least squares (``lsq_linear``, BVLS) for level
1, then each level with the higher ones locked (``A_j dq = A_j dq*_j``, weighted by
:data:`LOCK`) for the next. Level 1's reference is exact; the locked ones are good to
about 2e-7 (the weight), hence the floor :data:`REF_TOL` on later levels.

The seeds in ``@example`` are the ones that failed: the ``daqp`` cascade's "level 2: no
solution found (no status)" (17, 178: a degenerate vertex with Hessian eigenvalues of
1e-8, fixed by its regularization 1e-7), clarabel at its defaults 7.3e-5 off level 2
(169; its tolerances and regularization at 1e-12 now).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.optimize
from hypothesis import example, given, settings
from hypothesis import strategies as st

import diffik
from diffik.solve.registry import tight_solvers, tolerance

#: Weight of the locked higher levels in the reference's stacked least squares.
LOCK = 1e6
#: Floor of the accepted error on levels below the first (the reference's own error).
REF_TOL = 1e-6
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


def _reference(levels: list[tuple[np.ndarray, np.ndarray]], vel: np.ndarray) -> list[float]:
    locked_a: list[np.ndarray] = []
    locked_y: list[np.ndarray] = []
    out = []
    for a, b in levels:
        if locked_a:
            m = np.vstack([LOCK * np.vstack(locked_a), a])
            rhs = np.concatenate([LOCK * np.concatenate(locked_y), b])
        else:
            m, rhs = a, b
        x = scipy.optimize.lsq_linear(m, rhs, bounds=(-vel, vel), method="bvls", tol=1e-15).x
        out.append(float(np.linalg.norm(a @ x - b)))
        locked_a.append(a)
        locked_y.append(a @ x)  # unique at the optimum
    return out


@pytest.mark.parametrize("solver", SOLVERS)
@settings(max_examples=25, derandomize=True, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
@example(seed=17)
@example(seed=178)
@example(seed=169)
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
    ref = _reference(levels, vel)
    for k, (got, want) in enumerate(zip(sol.level_residuals, ref, strict=True)):
        bound = 10 * tol if k == 0 else max(10 * tol, REF_TOL)
        assert abs(got - want) <= bound * max(1.0, want), f"level {k + 1}: {got} vs {want}"
