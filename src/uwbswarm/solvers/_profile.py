"""The compiled scan of a fix's cost profile along its weakest direction (:func:`uwbswarm.solvers.minima.
profile_widened`).

Written by hand for the reason of :mod:`uwbswarm.solvers._kernels`: each fix's scan is a few dozen tiny
re-fits (1 or 2 unknowns across the scanned direction), which NumPy runs as hundreds of passes over small
arrays (4 ms for one fix) and a compiled loop in microseconds. Its own file, so that numba's cache of the
solver loops (keyed per file) is not rebuilt for it.
"""

from __future__ import annotations

import math

import numpy as np

from uwbswarm.arrays import Arr
from uwbswarm.solvers._jit import _kernel

__all__ = ["profile_kernel"]


@_kernel()
def _cost_at(
    x0: Arr, v: Arr, across: Arr, s: float, y: Arr, d: Arr, w: Arr, a: Arr, off: Arr, jac: Arr, res: Arr
) -> float:
    """The cost ``sum w r²`` at ``x0 + s v + across y``; also each range's residual and its derivative
    along ``across`` (into ``res`` (M,), ``jac`` (M, k))."""
    dims, k, m = x0.shape[0], y.shape[0], d.shape[0]
    p = np.empty(dims)
    for i in range(dims):
        p[i] = x0[i] + s * v[i]
        for j in range(k):
            p[i] += across[i, j] * y[j]
    cost = 0.0
    for n in range(m):
        dist2 = off[n]
        for i in range(dims):
            diff = p[i] - a[n, i]
            dist2 += diff * diff
        dist = math.sqrt(dist2)
        safe = max(dist, 1e-9)
        r = d[n] - dist
        res[n] = r
        cost += w[n] * r * r
        for j in range(k):
            g = 0.0
            for i in range(dims):
                g += (p[i] - a[n, i]) / safe * across[i, j]
            jac[n, j] = g
    return cost


@_kernel()
def profile_kernel(
    x0: Arr,
    v: Arr,
    across: Arr,
    half: Arr,
    c0: Arr,
    d: Arr,
    w: Arr,
    a: Arr,
    off: Arr,
    limit: float,
    steps: int,
    reach_mult: float,
    iters: int,
    reach: Arr,
    open_end: Arr,
) -> None:
    """For each fix r: how far along ``v[r]`` (both ways, ``steps`` steps out to ``reach_mult * half[r]``)
    its cost, re-fitted across ``v`` by ``iters`` Gauss-Newton steps at each step (warm-started from the
    one before), stays within ``limit`` of ``c0[r]`` (the end by linear interpolation between the two steps
    around it); ``open_end[r]`` where a side never reached it.

    Shapes: x0, v (R, dims); across (R, dims, dims - 1); half, c0 (R,); d, w (R, M) (w 0 for an unused
    range, whose d is then never read); a (M, dims) and off (M,) the problem's anchors and constant offsets
    (``Problem.a``, ``Problem.offset``); out: reach (R,) float, open_end (R,) bool.
    """
    rows, m = x0.shape[0], d.shape[1]
    k = across.shape[2]
    jac = np.empty((m, k))
    res = np.empty(m)
    y = np.empty(k)
    for r in range(rows):
        best = 0.0
        unbounded = False
        dr = np.where(w[r] > 0.0, d[r], 0.0)
        for sign in (1.0, -1.0):
            for j in range(k):
                y[j] = 0.0
            prev_s, prev_c = 0.0, c0[r]
            end = -1.0
            s = 0.0
            for step in range(1, steps + 1):
                s = sign * half[r] * reach_mult * step / steps
                c = 0.0
                for it in range(iters + 1):
                    c = _cost_at(x0[r], v[r], across[r], s, y, dr, w[r], a, off, jac, res)
                    if it == iters:
                        break
                    # Gauss-Newton across v: (J^T W J) dy = J^T W r, 1 or 2 unknowns.
                    i00 = i01 = i11 = g0 = g1 = 0.0
                    for n in range(m):
                        i00 += w[r, n] * jac[n, 0] * jac[n, 0]
                        g0 += w[r, n] * jac[n, 0] * res[n]
                        if k == 2:
                            i01 += w[r, n] * jac[n, 0] * jac[n, 1]
                            i11 += w[r, n] * jac[n, 1] * jac[n, 1]
                            g1 += w[r, n] * jac[n, 1] * res[n]
                    if k == 1:
                        if i00 > 0.0:
                            y[0] += g0 / i00
                    else:
                        det = i00 * i11 - i01 * i01
                        if abs(det) > 1e-12 * max(i00 * i11, 1e-300):
                            y[0] += (i11 * g0 - i01 * g1) / det
                            y[1] += (i00 * g1 - i01 * g0) / det
                if c - c0[r] >= limit:
                    frac = (c0[r] + limit - prev_c) / (c - prev_c) if c != prev_c else 0.0
                    frac = min(max(frac, 0.0), 1.0)
                    end = abs(prev_s + frac * (s - prev_s))
                    break
                prev_s, prev_c = s, c
            if end < 0.0:
                unbounded = True
                end = abs(s)
            best = max(best, end)
        reach[r] = best
        open_end[r] = unbounded
