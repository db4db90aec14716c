"""The linear-algebra kernels the backends share: the rank cut-off, a fast SVD, and one
level's least-squares step with the freedom it leaves.

Used by the reference projector (:mod:`diffik.hqp.projector`), the closed form and the
cascade (:mod:`diffik.solve.backends`), so every one cuts rank at the same place.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg.lapack as lapack

__all__ = [
    "FULL_RANK_MARGIN",
    "QR_MIN_RANK",
    "RCOND",
    "TALL_GRAM_COND",
    "constrained_step",
    "full_row_rank_step",
    "gershgorin_floor",
    "gram_conditioned",
    "level_step",
    "svd",
    "tall_step",
]

#: Relative singular-value cut-off of the undamped pseudo-inverses.
RCOND = 1e-10

#: How far (a factor) above the rank cut-off a pivoted QR must prove the smallest singular
#: value of a level for :func:`level_step` to use it; nearer the cut, the SVD decides.
#: The proof (:func:`_full_rank_qr`) is itself 28 to 44 times below the true smallest
#: singular value on Menagerie's unitree_h1 feet and CoM while it walks (3 benchmark runs,
#: 540 steps), and LAPACK's condition estimate it rests on is rarely off by more than a
#: factor 3: 1e3 leaves to the SVD every level within about 1e4 of the cut. There it
#: proves 96 % of the steps (1e4: 60 %); the earlier bound (``|R_00| rc / k``, the cut at
#: ``sqrt(k) |R_00|``, 1e4) proved none, and the level went through the SVD.
FULL_RANK_MARGIN = 1e3
#: Smallest ``min(m, n)`` of a level for which :func:`level_step` tries the pivoted QR:
#: below it the SVD is cheaper (measured here: 6 x 28, SVD 22 us against QR 34 us; 15 x 25,
#: SVD 56 us against QR 42 us; the QR's cost is mostly its four LAPACK calls).
QR_MIN_RANK = 12


def svd(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full SVD ``x = u diag(s) vt`` of a small matrix through LAPACK's dgesvd.

    Called directly it costs a third of ``numpy.linalg.svd`` at these sizes.
    """
    u, s, vt, info = lapack.dgesvd(x, compute_uv=1, full_matrices=1)
    if info != 0:
        return np.linalg.svd(x, full_matrices=True)
    return u, s, vt


def level_step(
    x: np.ndarray,
    res: np.ndarray,
    norm_a: float | None,
    lam2: float = 0.0,
    basis: bool = True,
    qr: bool = True,
) -> tuple[np.ndarray | None, np.ndarray | None, bool | None]:
    r"""One level of the null-space recursion: ``(y, N)`` for ``X = A_k Z`` (m, n).

    ``y`` (n,) is the minimum-norm least-squares solution of ``X y = res`` (damped by
    ``lam2 = l^2``: ``X^T (X X^T + l^2 I)^{-1} res``), singular values at or below
    ``RCOND * max(sigma_1, norm_a)`` cut (``norm_a``: the norm of ``A_k``, None for the
    first level), or None when ``X`` has no rank left; ``N`` an orthonormal basis (n, n -
    rank) of ``X``'s null space (None unless ``basis``); and whether the QR below was
    tried and proved the rank (None: not tried; ``qr=False`` does not try it).

    **Two factorizations, one answer.** Where a pivoted QR (LAPACK's dgeqp3, of ``X^T``
    when ``m <= n``, of ``X`` when taller) proves ``X`` of full rank ``min(m, n)`` with the
    smallest singular value at least :data:`FULL_RANK_MARGIN` times above the cut (the
    triangle's condition estimate, dtrcon), the step is solved on it: the same rank and
    the same minimum-norm solution as the SVD's, backward stable, in about a third of
    dgesvd's time at these sizes (15 x 43: 25 against 67 us here). Anything nearer the cut,
    smaller levels (below :data:`QR_MIN_RANK`) and every damped level go through the SVD
    (:func:`svd`).

    **A tall, well-conditioned level** (``m >= n``: a posture or joint target on the
    freedom left, which it then uses up) is solved by its normal equations first
    (:func:`_tall_gram_step`), when their Cholesky factor proves the condition number at
    most :data:`TALL_GRAM_COND`.
    """
    m, n = x.shape
    proved = None
    if qr and not lam2 and m >= n:
        y = _tall_gram_step(x, res, norm_a)
        if y is not None:
            return y, (np.zeros((n, 0)) if basis else None), True
    if qr and not lam2 and min(m, n) >= QR_MIN_RANK:
        step = _full_rank_qr(x, res, norm_a, basis)
        if step is not None:
            return step[0], step[1], True
        proved = False
    y, null = _svd_step(x, res, norm_a, lam2, basis)
    return y, null, proved


#: Largest condition number of a tall level ``X`` (m >= n) that :func:`level_step` solves
#: by its normal equations: their forward error is about ``cond^2`` times round-off, 1e-12
#: relative at 100, where the SVD's and the QR's are ``cond`` times round-off plus a
#: ``cond^2`` term of the residual; a posture or joint target on the freedom left is
#: usually of condition 1 to 10. Measured: planar50's joint target on the 48 directions
#: its tip leaves, that level's step 126 us by the pivoted QR, 75 us by the normal
#: equations (one process, 180-step loops).
TALL_GRAM_COND = 100.0


def _tall_gram_step(x: np.ndarray, res: np.ndarray, norm_a: float | None) -> np.ndarray | None:
    """The least-squares solution of ``X y = res`` (``X`` (m, n), m >= n) through the
    Cholesky factor ``L`` of ``X^T X`` when it proves ``X`` of full column rank with
    condition number at most :data:`TALL_GRAM_COND`, else None.

    ``X = Q L^T``, so ``X`` and ``L`` share their singular values, and ``cond_2(L) <=
    sqrt(cond_1(L) cond_inf(L))`` (``|M|_2^2 <= |M|_1 |M|_inf``), both estimated by LAPACK
    (dtrcon). The smallest singular value is then at least ``|X|_F / (sqrt(n) cond)``,
    which must be :data:`FULL_RANK_MARGIN` times above the cut (the same rank as the
    SVD's).

    From :data:`GERSHGORIN_MIN` columns on, Gershgorin's discs of ``X^T X`` are tried
    first: eigenvalues within ``[min(2 g_ii - r_i), max(r_i)]`` (``r_i`` the absolute row
    sums), which proves both bounds at once for a nearly orthogonal ``X`` (a joint target
    on the freedom left, ``X = c Z``) for a third of the two estimates' cost (48 columns:
    6 against 17 us)."""
    n = x.shape[1]
    gram = x.T @ x
    low, info = lapack.dpotrf(gram, lower=1, clean=0)
    if info != 0:
        return None
    fro = math.sqrt(float(np.vdot(x, x)))
    cut = FULL_RANK_MARGIN * RCOND * max(fro, norm_a or 0.0)
    lowest = (
        gershgorin_floor(gram, TALL_GRAM_COND * TALL_GRAM_COND) if n >= GERSHGORIN_MIN else None
    )
    if lowest is None or not math.sqrt(lowest) > cut:
        rc1, info1 = lapack.dtrcon(low, norm="1", uplo="L")
        rci, infoi = lapack.dtrcon(low, norm="I", uplo="L")
        rc = float(rc1) * float(rci)
        if info1 != 0 or infoi != 0 or not rc * TALL_GRAM_COND * TALL_GRAM_COND >= 1.0:
            return None
        if not fro * math.sqrt(rc) / math.sqrt(n) > cut:
            return None
    y, info = lapack.dpotrs(low, res @ x, lower=1)
    return y if info == 0 else None


#: Fewest columns of a tall level for which :func:`_tall_gram_step` tries Gershgorin's
#: discs before LAPACK's condition estimates (below it the estimates are cheaper).
GERSHGORIN_MIN = 16


def full_row_rank_step(
    x: np.ndarray, res: np.ndarray, basis: bool = True
) -> tuple[np.ndarray, np.ndarray | None] | None:
    """``(y, N)`` of :func:`level_step` when a pivoted QR proves ``x`` (m <= n) of full
    row rank, its smallest singular value :data:`FULL_RANK_MARGIN` times above the cut;
    else None (the caller takes another way)."""
    if x.shape[0] > x.shape[1]:
        return None
    return _full_rank_qr(x, res, None, basis)


def _full_rank_qr(
    x: np.ndarray, res: np.ndarray, norm_a: float | None, basis: bool
) -> tuple[np.ndarray, np.ndarray | None] | None:
    """The pivoted-QR step of :func:`level_step`, or None when it does not prove full rank."""
    m, n = x.shape
    wide = m <= n
    k = m if wide else n
    qr, jpvt, tau, _, info = lapack.dgeqp3(x.T if wide else x)
    if info != 0:
        return None
    tri = qr[:k, :k]  # dtrcon and dtrtrs read its upper triangle only
    rc, info_c = lapack.dtrcon(tri, norm="1")
    top = abs(float(qr[0, 0]))
    # rc = 1 / (|R|_1 |R^-1|_1) (|R^-1|_1 estimated), |R^-1|_2 <= sqrt(k) |R^-1|_1 and
    # |R|_1 >= |R_00|: sigma_min >= |R_00| rc / sqrt(k). sigma_1 <= |X|_F (= |R|_F) bounds
    # the SVD's cut from above.
    cut = RCOND * max(math.sqrt(float(np.vdot(x, x))), norm_a or 0.0)
    if info_c != 0 or not top * float(rc) / math.sqrt(k) > FULL_RANK_MARGIN * cut:
        return None
    return _qr_step(qr, jpvt, tau, tri, res, wide, basis)


def constrained_step(
    a: np.ndarray, c: np.ndarray, b: np.ndarray, d: np.ndarray
) -> np.ndarray | None:
    r"""``argmin |a x - c|`` subject to ``b x = d`` (``a`` (m, n), ``b`` (p, n), ``0 < p < n
    <= m + p``) by LAPACK's dgglse, when its factors prove ``b`` of full row rank and ``a``
    of full column rank on ``b``'s null space, each :data:`FULL_RANK_MARGIN` times above
    its cut; else None.

    dgglse factors the pair (generalized RQ): ``b Q^T = [0 T]`` and ``W^T a Q^T = [R11 R12;
    0 R22]`` with ``T`` (p, p) and ``R11`` (n - p, n - p) upper triangular, ``Q`` and ``W``
    orthogonal. ``T`` has ``b``'s singular values and ``R11`` those of ``a`` on ``b``'s
    null space (``a Q^T`` restricted to its first ``n - p`` columns). Each is proved as
    :func:`_full_rank_qr` proves its triangle: ``sigma_min >= rc |R|_1 / sqrt(k)`` (dtrcon's
    ``rc``, ``|R|_1`` bounded below by the largest diagonal entry) above
    ``FULL_RANK_MARGIN * RCOND`` times ``|b|_F`` and ``|a|_F``. Then ``b`` stacks levels that
    are all met exactly and ``a`` is a last level that uses up the freedom they leave: the
    answer is the recursion's (every level of ``b`` keeps full rank in the recursion, its
    Schur complements' eigenvalues being at least those of ``b b^T``; the last level's cut
    is at most ``RCOND |a|_F``), unique, and backward stable, in one LAPACK call where the
    recursion takes a factorization of ``b``, its null space and a solve of ``a`` on it
    (Menagerie's unitree_h1 feet, CoM and wrists stacked, 21 x 25, then its posture: 35
    against 106 us here, with the condition estimates).
    """
    p, n = b.shape
    m = a.shape[0]
    if not 0 < p < n or m + p < n:
        return None
    t, r, _, x, info = lapack.dgglse(a, b, c, d)
    if info != 0:
        return None
    k = n - p
    # dtrcon reads the upper triangles only: T is r's last p columns, R11 t's leading block.
    if not _triangle_proves(r[:, k:], b) or not _triangle_proves(t[:k, :k], a):
        return None
    return x


def _triangle_proves(tri: np.ndarray, x: np.ndarray, norm_a: float = 0.0) -> bool:
    """Whether the upper triangle ``tri`` (k, k) of a factorization of ``x`` proves its
    smallest singular value above :data:`FULL_RANK_MARGIN` times the cut ``RCOND
    max(|x|_F, norm_a)`` (at least the closed form's, ``RCOND max(sigma_1, norm_a)``):
    ``sigma_min >= rc max|R_ii| / sqrt(k)`` (dtrcon's ``rc``; ``|R|_1`` is at least the
    largest diagonal entry), as :func:`constrained_step` and :func:`tall_step` need it.

    A triangle of one or two rows has its smallest singular value computed exactly in
    Python floats instead (``|r_00|``; ``|r_00 r_11| / sigma_1`` with ``sigma_1^2`` the
    larger root of ``s^2 - |R|_F^2 s + (r_00 r_11)^2``): no estimate, and no LAPACK call
    (0.6 against 2.4 us; the seed's planar3 and a 7-dof arm under a 6-d pose have such a
    block at every step)."""
    k = tri.shape[0]
    cut = FULL_RANK_MARGIN * RCOND * max(math.sqrt(float(np.vdot(x, x))), norm_a)
    if k <= 2:
        return _small_sigma_min(tri, k) > cut
    rc, info = lapack.dtrcon(tri, norm="1")
    if info != 0:
        return False
    top = max(map(abs, tri.diagonal().tolist()))
    return top * float(rc) / math.sqrt(k) > cut


def _small_sigma_min(tri: np.ndarray, k: int) -> float:
    """The smallest singular value of the upper triangle ``tri`` (k, k), ``k`` 1 or 2
    (NaN for a non-finite entry: then no proof)."""
    if k == 1:
        one = abs(float(tri[0, 0]))
        return one if one < math.inf else math.nan
    (a, b), c = tri[0].tolist(), float(tri[1, 1])
    det = abs(a * c)
    total = a * a + b * b + c * c  # |R|_F^2 = sigma_1^2 + sigma_2^2
    # sigma_1^2 = (total + sqrt(total^2 - 4 det^2)) / 2; sigma_2 = det / sigma_1 (stable).
    gap = (total - 2.0 * det) * (total + 2.0 * det)
    big = math.sqrt(0.5 * (total + math.sqrt(gap if gap > 0.0 else 0.0)))
    return det / big if big > 0.0 else 0.0


def tall_step(x: np.ndarray, res: np.ndarray, norm_a: float) -> np.ndarray | None:
    """The least-squares solution of ``X y = res`` for ``X`` (m, n), ``m >= n``, where the
    triangle of its QR proves it of full column rank :data:`FULL_RANK_MARGIN` above the
    cut ``RCOND max(sigma_1, norm_a)`` (:func:`_triangle_proves`); else None (then
    :func:`level_step` decides).

    One LAPACK call factors and solves (dgels: Householder QR, ``y = R^-1 Q_1^T res``),
    one estimates the triangle's condition (dtrcon): the rank the SVD would find and its
    solution, backward stable. Measured on the certificates of Menagerie's aloha (both
    arms' free joints as one block, 12 x 1 to 12 x 12, condition up to 1.9e3; 339 of
    them): 11 against 21 us for the SVD's path, every one proved, the two within 3e-13
    of the exact solution (rational arithmetic) and of each other.
    """
    m, n = x.shape
    if not 0 < n <= m:
        return None
    qr, y, info = lapack.dgels(x, res)
    if info != 0 or not _triangle_proves(qr[:n], x, norm_a):
        return None
    return y[:n]


def _qr_step(
    qr: np.ndarray,
    jpvt: np.ndarray,
    tau: np.ndarray,
    tri: np.ndarray,
    res: np.ndarray,
    wide: bool,
    basis: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The full-rank step on the pivoted QR (see :func:`level_step`)."""
    rows, k = qr.shape
    perm = jpvt - 1
    if wide:  # X^T P = Q R: X y = res <=> R^T (Q_1^T y) = P^T res; y = Q_1 R^-T P^T res
        w, _ = lapack.dtrtrs(tri, res.take(perm), trans=1)
        # y = Q [w; 0] and the null space Q [0; I] by one application of the reflectors
        # (dormqr), not Q formed (dorgqr) and multiplied: 29 against 25 us on 24 x 28.
        free = rows - k if basis else 0
        c = np.zeros((rows, 1 + free), order="F")
        c[:k, 0] = w
        if free:
            c[k:, 1:] = np.eye(free)
        out, _, _ = lapack.dormqr("L", "N", qr, tau, c, c.shape[1], overwrite_c=1)
        return out[:, 0], (out[:, 1:] if basis else None)
    # X P = Q R (X tall, full column rank): y = P R^-1 Q_1^T res; no freedom is left.
    q, _, _ = lapack.dorgqr(qr, tau)
    w, _ = lapack.dtrtrs(tri, res @ q)
    y = np.empty(k)
    y[perm] = w
    return y, (np.zeros((k, 0)) if basis else None)


def _svd_step(
    x: np.ndarray, res: np.ndarray, norm_a: float | None, lam2: float, basis: bool
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The step through the SVD (see :func:`level_step`)."""
    u, s, vt = svd(x)
    sv = s.tolist()  # a few values: Python floats are cheaper than numpy scalars
    # Relative to the level's own scale: A_k P_{k-1} of round-off size is no freedom.
    scale = sv[0] if norm_a is None else max(sv[0], norm_a)
    cut = RCOND * scale
    rank = len(sv)
    while rank and sv[rank - 1] <= cut:  # singular values come sorted, largest first
        rank -= 1
    y = None
    if rank:
        y = res @ (u if rank == u.shape[1] else u[:, :rank])
        s_r = s if rank == s.size else s[:rank]
        if lam2:
            y *= s_r / (s_r * s_r + lam2)
        else:
            y /= s_r
        y = y @ (vt if rank == vt.shape[0] else vt[:rank])
    return y, (vt[rank:].T if basis else None)


def gershgorin_floor(gram: np.ndarray, cond: float) -> float | None:
    """A lower bound of the eigenvalues of the symmetric ``gram`` (n, n) when Gershgorin's
    discs prove it positive definite with condition number at most ``cond``, else None.

    Every eigenvalue lies in ``[G_ii - R_i, G_ii + R_i]``, ``R_i = sum_{j != i} |G_ij|``:
    between ``min(2 G_ii - r_i)`` and ``max(r_i)`` with ``r_i`` the absolute row sums
    (``G_ii >= 0`` on a Gram matrix's diagonal). Exact for a diagonal ``gram``; cheap, and
    the first test of a joint-space level or a nearly orthogonal one."""
    rows = np.add.reduce(np.abs(gram), 1)
    lowest = float(np.minimum.reduce(2.0 * np.diagonal(gram) - rows))
    if lowest > 0.0 and float(np.maximum.reduce(rows)) <= cond * lowest:
        return lowest
    return None


def gram_conditioned(gram: np.ndarray, cond: float) -> bool:
    """Whether the symmetric ``gram`` (n, n) is positive definite with condition number at
    most ``cond``, by LAPACK: its Cholesky factor ``L`` exists (dpotrf) and the estimate
    of ``cond_1(L)^2`` (dtrcon), that of ``cond_2(gram) = cond_2(L)^2``, is within ``cond``."""
    return gram_factor(gram, cond) is not None


def gram_factor(gram: np.ndarray, cond: float) -> np.ndarray | None:
    """The lower Cholesky factor of ``gram`` (its upper triangle not cleared: solve with
    ``dpotrs(..., lower=1)``) where :func:`gram_conditioned` holds, else None."""
    low, info = lapack.dpotrf(gram, lower=1, clean=0)
    if info != 0:
        return None
    rc, info = lapack.dtrcon(low, norm="1", uplo="L")
    return low if info == 0 and float(rc) * float(rc) * cond >= 1.0 else None
