"""Compiled array passes of the batched solvers: valid ranges, masked copies, range-pattern codes, gathers
and row counts, and the small array helpers beside them.

Each parallel pass has a NumPy twin with exactly the same (integer or boolean) results, which runs below
:data:`uwbswarm.solvers._jit.SERIAL_BELOW` (see :func:`~uwbswarm.solvers._jit._kernel`); tests/solvers/
test_kernels.py compares the builds. Nothing here calls a loop of another file, so numba's per-file cache
of these stays valid on its own.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import Arr, FloatArray
from uwbswarm.solvers._jit import _kernel

__all__ = [
    "as3",
    "finite_rows",
    "lookup_kernel",
    "masked_copy_kernel",
    "pattern_codes_kernel",
    "row_counts",
    "valid_ranges_kernel",
]


def _pattern_codes_numpy(valid: Arr, codes: Arr, seen: Arr) -> None:
    codes[:] = valid.astype(np.int64) @ (np.int64(1) << np.arange(valid.shape[1], dtype=np.int64))
    seen[codes] = True


@_kernel(parallel=True, small=_pattern_codes_numpy)
def pattern_codes_kernel(valid: Arr, codes: Arr, seen: Arr) -> None:
    """codes (B,) = sum_i valid[b, i] 2^i (M <= 20), and seen[code] = True for every code present
    (threads may set one flag at once: they all write True)."""
    for b in numba.prange(valid.shape[0]):
        c = 0
        for i in range(valid.shape[1]):
            if valid[b, i]:
                c |= 1 << i
        codes[b] = c
        seen[c] = True


def _lookup_numpy(table: Arr, keys: Arr, out: Arr) -> None:
    np.take(table, keys, out=out)


@_kernel(parallel=True, small=_lookup_numpy)
def lookup_kernel(table: Arr, keys: Arr, out: Arr) -> None:
    """out = table[keys] (a parallel gather)."""
    for b in numba.prange(keys.shape[0]):
        out[b] = table[keys[b]]


def _valid_ranges_numpy(d: Arr, valid: Arr) -> int:
    np.greater(d, 0.0, out=valid)
    valid &= d < math.inf
    return int(valid.size - np.count_nonzero(valid))


@_kernel(parallel=True, small=_valid_ranges_numpy)
def valid_ranges_kernel(d: Arr, valid: Arr) -> int:
    """valid = finite and positive ranges, for C-contiguous d and valid of one shape; returns how many are
    not."""
    flat, out = d.reshape(-1), valid.reshape(-1)
    bad = 0
    for j in numba.prange(flat.shape[0]):
        v = flat[j]
        ok = (v > 0.0) & (v < math.inf)
        out[j] = ok
        bad += 0 if ok else 1
    return bad


def _masked_copy_numpy(d: Arr, valid: Arr, out: Arr) -> None:
    np.copyto(out, np.where(valid, d, math.nan))


@_kernel(parallel=True, small=_masked_copy_numpy)
def masked_copy_kernel(d: Arr, valid: Arr, out: Arr) -> None:
    """out = d where valid, else NaN (C-contiguous arrays of one shape)."""
    src, keep, dst = d.reshape(-1), valid.reshape(-1), out.reshape(-1)
    for j in numba.prange(src.shape[0]):
        dst[j] = src[j] if keep[j] else math.nan


def _row_counts_numpy(mask: Arr, out: Arr) -> None:
    out[:] = np.count_nonzero(mask, axis=1)


@_kernel(parallel=True, small=_row_counts_numpy)
def row_counts_kernel(mask: Arr, out: Arr) -> None:
    """out (B,) = number of True entries in each row of mask (B, M)."""
    for b in numba.prange(mask.shape[0]):
        n = 0
        for i in range(mask.shape[1]):
            n += 1 if mask[b, i] else 0
        out[b] = n


def row_counts(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """(B,) True entries per row of a (B, M) mask (NumPy's axis-1 sum of narrow rows is ~10x slower)."""
    out = np.empty(mask.shape[0], dtype=np.int64)
    row_counts_kernel(mask, out)
    return out


def finite_rows(x: FloatArray) -> npt.NDArray[np.bool_]:
    """(B,) rows of x (B, D) without NaN or inf (one small matrix product instead of an axis-1 reduction)."""
    return np.asarray(np.isfinite(x @ np.ones(x.shape[1])), dtype=bool)


def as3(x: FloatArray) -> FloatArray:
    """(B, dims) internal unknowns as a contiguous (B, 3) array (z = 0 in 2-D mode); x itself if it is one."""
    if x.shape[1] == 3:
        return np.ascontiguousarray(x, dtype=np.float64)
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out
