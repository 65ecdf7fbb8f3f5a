"""Compiled rounds of the fault exclusion's subset search (:func:`uwbswarm.solvers.robust._exclude`).

One round tries, for each fix, a list of candidate subsets that leave k of its ranges out: each candidate's
LLS start, Gauss-Newton fix, chi-square test, score ``S`` and truncated-quadratic consensus cost, and per
fix the lowest S and the lowest consensus cost replace the ones kept so far. Written by hand, as the other
loops of :mod:`uwbswarm.solvers._kernels`, because the NumPy version needs about twenty array calls per round
(sub-problems, LLS maps, residuals, scores, per-fix minima), which cost 0.2-0.3 ms whatever the number of
candidates: on a small batch that fixed cost was most of ``auto``'s time (issue 17). Here a fix's candidates
are solved one after the other in registers, by the row loops the batched solvers use (the LLS map of
:func:`~uwbswarm.solvers._kernels._linear_row`, the Levenberg-Marquardt of
:func:`~uwbswarm.solvers._kernels._lm_row`), so a candidate's fix is the one the batched call would give.

numba's disk cache of these loops is keyed on this file alone (numba does not follow the functions they
call into other files): when ``_kernels`` changes, a cached round would keep calling its old row loops. So
this file holds :data:`KERNELS_DIGEST`, the digest of ``_kernels.py`` it was last compiled with, and a test
fails until it is brought up to date, which changes this file and so its cache.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from uwbswarm.arrays import Arr
from uwbswarm.solvers._jit import _kernel
from uwbswarm.solvers._kernels import _linear_row, _lm_row

#: SHA-256 (first 16 hex digits) of ``_kernels.py`` (the module notes; tests/solvers/test_exclusion.py).
KERNELS_DIGEST = "f6507dcb5b1fb452"

__all__ = ["log_ndtr", "round_kernel"]

_SQRT2 = math.sqrt(2.0)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@_kernel()
def log_ndtr(z: float) -> float:
    """``ln Phi(z)`` of the standard normal CDF (scipy.special.log_ndtr, which numba cannot call), to about
    1e-13 relative: the complement's log1p above the median, and below z = -37, where ``erfc`` would leave
    the normal doubles, the asymptotic series of Abramowitz & Stegun 26.2.12 (its next term is below 3e-13
    there)."""
    if z > 0.0:  # ln(1 - Phi(-z)) without the cancellation of ln(Phi(z)) near 0
        return math.log1p(-0.5 * math.erfc(z / _SQRT2))
    if z > -37.0:
        return math.log(0.5 * math.erfc(-z / _SQRT2))
    q = 1.0 / (z * z)
    return (
        -0.5 * z * z
        - math.log(-z)
        - _LOG_SQRT_2PI
        + math.log1p(q * (-1.0 + q * (3.0 + q * (-15.0 + 105.0 * q))))
    )


@_kernel(parallel=True)
def round_kernel(
    at: Arr,
    offset: Arr,
    dims: int,
    first: Arr,
    fix: tuple[Arr, Arr, Arr, Arr, Arr],
    cand: tuple[Arr, Arr, Arr, Arr, Arr],
    maps: tuple[Arr, Arr, Arr, Arr, int],
    test: tuple[int, float, bool, bool, float, Arr],
    lm: tuple[int, float, float, float],
    kept: tuple[Arr, Arr, Arr, Arr],
    consensus: tuple[Arr, Arr, Arr],
) -> None:
    """One round of candidates over the fixes of the exclusion (F fixes, C candidates, M anchors).

    ``first`` (S,): the first candidate of each fix that has any. fix = ``(d, w, sigma, valid, x_full)``:
    each fix's ranges (F, M) (NaN allowed where not valid), weights ``1 / sigma^2`` (0 where not valid),
    sigma, valid mask, and its full-set fix (F, 3) (the start where a candidate's LLS has none).
    cand = ``(owner, which, drop, pattern, start)``: per candidate (sorted by owner) the fix it belongs to,
    its row of the (K, M) left-out masks ``drop``, its row of the map table, and a start (C, 3) that
    replaces the map's unless NaN (the coplanar-ambiguous LLS, solved outside). maps = ``(lw, qw, lo,
    status, ok)``: the table's per-pattern LLS maps (see :func:`uwbswarm.solvers._kernels._linear_row`),
    their status codes and the code of a usable map. test = ``(k, penalty, nlos_prior, asymmetric, c2,
    limits)``: ranges left out, the penalty per range, whether a left-out range adds its one-sided NLOS cost
    ``-2 ln Phi(r / sigma)``, whether a negative residual stays untruncated in the consensus cost, its
    truncation ``c^2``, and the chi-square limits by degrees of freedom. lm = ``(max_iter, tol, lam_start,
    lam_max)``.

    kept = ``(score, x, used, passed)`` (F,), (F, dims), (F, M), (F,) and consensus = ``(cost, x, used)``
    are updated in place: a fix's lowest-scored candidate (the first of equal ones) replaces its kept choice
    if it scores lower, and ``passed`` becomes that candidate's test result; the same for the consensus
    cost ``sum min(z^2, c^2)`` over all the fix's ranges at the candidate's fix. A candidate without a
    finite fix scores inf and replaces nothing.
    """
    d, w, sigma, valid, x_full = fix
    owner, which, drop, pattern, start = cand
    lw, qw, lo, status, usable = maps
    k, penalty, nlos_prior, asymmetric, c2, limits = test
    max_iter, tol, lam_start, lam_max = lm
    best, best_x, best_used, passed = kept
    low, low_x, low_used = consensus
    m = at.shape[1]
    for g in numba.prange(first.shape[0]):
        c_end = first[g + 1] if g + 1 < first.shape[0] else owner.shape[0]
        f = owner[first[g]]
        dc = np.empty((1, m))  # the fix's ranges and a candidate's weights, as the row loops read them
        wc = np.empty((1, m))
        for i in range(m):
            dc[0, i] = d[f, i]
        top, top_c, top_x0, top_x1, top_x2, top_ok = math.inf, -1, 0.0, 0.0, 0.0, False
        con, con_c, con_x0, con_x1, con_x2 = math.inf, -1, 0.0, 0.0, 0.0
        for c in range(first[g], c_end):
            left = drop[which[c]]
            n_kept = 0
            for i in range(m):
                keep = valid[f, i] and not left[i]
                wc[0, i] = w[f, i] if keep else 0.0
                n_kept += 1 if keep else 0
            # Start: the subset's LLS (a left-out range's column of its map is 0), else the full-set fix.
            x0, x1, x2 = start[c, 0], start[c, 1], start[c, 2]
            if math.isnan(x0) and status[pattern[c]] == usable:
                x0, x1, x2, _, _, _, _, _, _ = _linear_row(
                    dc, dc, offset, lw, qw, lo, pattern[c], 0, dims, False
                )
            if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)):
                x0, x1, x2 = x_full[f, 0], x_full[f, 1], x_full[f, 2]
            x0, x1, x2, _, _, cost = _lm_row(
                at, offset, dims, dc, wc, 0, x0, x1, x2, max_iter, tol, lam_start, lam_max
            )
            if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)):
                continue
            s = cost + k * penalty  # S = T_kept + k * penalty (+ the one-sided cost of the left-out ranges)
            score = 0.0  # sum min(z^2, c^2) over all the fix's ranges
            for i in range(m):
                if not valid[f, i]:
                    continue
                e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
                r = d[f, i] - math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
                z = r / sigma[f, i]
                if nlos_prior and left[i]:
                    s -= 2.0 * log_ndtr(z)
                z2 = z * z
                score += z2 if asymmetric and r < 0.0 else min(z2, c2)
            if s < top:
                top, top_c, top_x0, top_x1, top_x2 = s, c, x0, x1, x2
                top_ok = cost <= limits[max(n_kept - dims, 0)]
            if score < con:
                con, con_c, con_x0, con_x1, con_x2 = score, c, x0, x1, x2
        if top_c >= 0 and top < best[f]:
            best[f] = top
            passed[f] = top_ok
            _take(f, top_x0, top_x1, top_x2, dims, valid, drop[which[top_c]], best_x, best_used)
        if con_c >= 0 and con < low[f]:
            low[f] = con
            _take(f, con_x0, con_x1, con_x2, dims, valid, drop[which[con_c]], low_x, low_used)


@_kernel()
def _take(
    f: int, x0: float, x1: float, x2: float, dims: int, valid: Arr, left: Arr, out_x: Arr, out_used: Arr
) -> None:
    """Fix f's kept choice becomes the candidate at (x0, x1, x2) that leaves the ranges ``left`` out."""
    for i in range(valid.shape[1]):
        out_used[f, i] = valid[f, i] and not left[i]
    out_x[f, 0], out_x[f, 1] = x0, x1
    if dims == 3:
        out_x[f, 2] = x2
