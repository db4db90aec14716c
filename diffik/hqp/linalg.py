"""The linear-algebra kernels the backends share: the rank cut-off and a fast SVD.

Used by the reference projector (:mod:`diffik.hqp.projector`), the closed form and the
cascade (:mod:`diffik.solve.backends`), so every one cuts rank at the same place.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg.lapack as lapack

__all__ = ["RCOND", "svd"]

#: Relative singular-value cut-off of the undamped pseudo-inverses.
RCOND = 1e-10


def svd(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full SVD ``x = u diag(s) vt`` of a small matrix through LAPACK's dgesvd.

    Called directly it costs a third of ``numpy.linalg.svd`` at these sizes.
    """
    u, s, vt, info = lapack.dgesvd(x, compute_uv=1, full_matrices=1)
    if info != 0:
        return np.linalg.svd(x, full_matrices=True)
    return u, s, vt
