"""Linear algebra of the cluster normal equations: 3x3 block helpers, block-Jacobi CG, covariances."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from uwbswarm.arrays import FloatArray

__all__ = [
    "block_diag_inverse",
    "covariances",
    "diag_block_data",
    "positive_definite",
    "solve_dense",
    "solve_normal",
]


def diag_block_data(h: sp.csr_matrix | sp.bsr_matrix, k_count: int) -> FloatArray:
    """The 3x3 diagonal blocks of ``h`` as (K, 3, 3) (every diagonal block must be stored)."""
    b = h if isinstance(h, sp.bsr_matrix) and h.blocksize == (3, 3) else sp.bsr_matrix(h, blocksize=(3, 3))
    rows = np.repeat(np.arange(k_count), np.diff(b.indptr))
    blocks = np.asarray(b.data[b.indices == rows], dtype=np.float64)
    if blocks.shape[0] != k_count:
        raise np.linalg.LinAlgError("a diagonal block of the normal matrix is empty")
    return blocks


def block_diag_inverse(h: sp.csr_matrix | sp.bsr_matrix, k_count: int) -> FloatArray:
    """Inverses of the 3x3 diagonal blocks of ``h`` as (K, 3, 3)."""
    return np.asarray(np.linalg.inv(diag_block_data(h, k_count)), dtype=np.float64)


def _bsr_from_blocks(blocks: FloatArray) -> sp.bsr_matrix:
    k_count = blocks.shape[0]
    return sp.bsr_matrix(
        (blocks, np.arange(k_count), np.arange(k_count + 1)), shape=(3 * k_count, 3 * k_count)
    )


def _pcg(h: sp.bsr_matrix, b: FloatArray, k_count: int, rtol: float, maxiter: int) -> FloatArray:
    """Conjugate gradients on ``h x = b`` with a 3x3 block-Jacobi preconditioner.

    Hand-written instead of ``scipy.sparse.linalg.cg`` because scipy's inner products go through
    multithreaded BLAS: on a loaded 2-core machine that made each solve of 5,000 UAVs about 6x slower.
    Here every reduction is a plain numpy sum and the products are single-threaded sparse kernels.
    """
    m_inv = _bsr_from_blocks(block_diag_inverse(h, k_count))
    x = np.zeros_like(b)
    r = b.copy()
    z = m_inv @ r
    d = z.copy()
    rz = float(np.sum(r * z))
    stop = rtol * float(np.sqrt(np.sum(b * b)))
    for _ in range(maxiter):
        if float(np.sqrt(np.sum(r * r))) <= stop:
            break
        hd = h @ d
        alpha = rz / float(np.sum(d * hd))
        x += alpha * d
        r -= alpha * hd
        z = m_inv @ r
        rz_new = float(np.sum(r * z))
        d = z + (rz_new / rz) * d
        rz = rz_new
    return x


def solve_normal(h: sp.bsr_matrix, g: FloatArray, k_count: int, use_direct: bool) -> FloatArray:
    """Solve ``h x = g`` by sparse LU (``use_direct``) or block-Jacobi CG."""
    if use_direct:
        hc = h.tocsc()
        hc.sum_duplicates()
        # H is symmetric positive definite: a symmetric fill-reducing order and no pivoting suit it.
        lu = spla.splu(hc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
        return np.asarray(lu.solve(g), dtype=np.float64)
    # Inexact Newton: a relative residual of 1e-3 changes the 3-iteration warm-started result by < 1e-5 m
    # (checked against 1e-6 on the 1,000-UAV benchmark) and LM iterates on anyway.
    return _pcg(h, g, k_count, rtol=1e-3, maxiter=300)


def positive_definite(h: sp.bsr_matrix | FloatArray, shift: FloatArray) -> bool:
    """Whether the symmetric ``h + diag(shift)`` (dense, or sparse) is positive definite: a Cholesky
    factorisation (dense), or LU in a symmetric order without pivoting (sparse; scipy has no sparse
    Cholesky), whose pivots are then the LDL^T ones and all positive exactly for a positive definite
    matrix."""
    if isinstance(h, np.ndarray):
        try:
            np.linalg.cholesky(h + np.diag(shift))
        except np.linalg.LinAlgError:
            return False
        return True
    hc = (h + sp.diags(shift)).tocsc()
    hc.sum_duplicates()
    try:
        lu = spla.splu(hc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
    except RuntimeError:  # an exactly singular pivot
        return False
    # A zero pivot makes SuperLU swap rows even so; then the pivots are no longer the LDL^T ones.
    return bool(np.array_equal(lu.perm_r, lu.perm_c) and np.all(lu.U.diagonal() > 0.0))


def solve_dense(h: FloatArray, g: FloatArray) -> FloatArray:
    """Solve the (damped, positive definite) dense normal equations ``h x = g``; least squares if singular."""
    try:
        return np.asarray(np.linalg.solve(h, g), dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.asarray(np.linalg.lstsq(h, g, rcond=None)[0], dtype=np.float64)


def covariances(
    hb: sp.bsr_matrix | FloatArray, k_count: int, obs: npt.NDArray[np.bool_], mode: str
) -> FloatArray:
    """Per-UAV covariances (K, 3, 3) from ``hb`` (sparse, or dense (3K, 3K)) for ``mode`` "exact", "block"
    or "none" (NaN rows where not observable)."""
    cov = np.full((k_count, 3, 3), np.nan)
    if mode == "none" or not np.any(obs):
        return cov
    if isinstance(hb, np.ndarray):
        return _dense_covariances(hb, k_count, obs, mode, cov)
    if mode == "block":
        raw = diag_block_data(hb, k_count)
        raw[~obs] = np.eye(3)
        try:
            blocks = np.linalg.inv(raw)
        except np.linalg.LinAlgError:
            return cov
        cov[obs] = blocks[obs]
        return cov
    h = hb.tocsr()
    h.sum_duplicates()
    idx = np.repeat(np.nonzero(obs)[0] * 3, 3) + np.tile(np.arange(3), int(obs.sum()))
    hs = h[idx][:, idx]
    n_obs = int(obs.sum())
    try:
        if n_obs <= 400:
            blocks = _diag_blocks(np.linalg.inv(hs.toarray()), n_obs)
        else:
            lu = spla.splu(hs.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
            blocks = np.empty((n_obs, 3, 3))
            chunk = 300
            for s0 in range(0, n_obs, chunk):
                s1 = min(n_obs, s0 + chunk)
                rhs = np.zeros((3 * n_obs, 3 * (s1 - s0)))
                rhs[np.arange(3 * s0, 3 * s1), np.arange(3 * (s1 - s0))] = 1.0
                sol = lu.solve(rhs)
                for q in range(s1 - s0):
                    k = s0 + q
                    blocks[k] = sol[3 * k : 3 * k + 3, 3 * q : 3 * q + 3]
    except (np.linalg.LinAlgError, RuntimeError):
        return cov
    cov[obs] = blocks
    return cov


def _dense_covariances(
    h: FloatArray, k_count: int, obs: npt.NDArray[np.bool_], mode: str, cov: FloatArray
) -> FloatArray:
    idx = np.repeat(np.nonzero(obs)[0] * 3, 3) + np.tile(np.arange(3), int(obs.sum()))
    try:
        if mode == "block":
            cov[obs] = np.linalg.inv(_diag_blocks(h, k_count)[obs])
        else:
            full = np.asarray(np.linalg.inv(h[np.ix_(idx, idx)]), dtype=np.float64)
            cov[obs] = _diag_blocks(full, int(obs.sum()))
    except np.linalg.LinAlgError:
        pass
    return cov


def _diag_blocks(full: FloatArray, k_count: int) -> FloatArray:
    idx = np.arange(k_count)[:, None, None] * 3
    r_ = idx + np.arange(3)[None, :, None]
    c_ = idx + np.arange(3)[None, None, :]
    return np.asarray(full[r_, c_], dtype=np.float64)
