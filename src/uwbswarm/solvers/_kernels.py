"""Compiled per-fix loops behind the batched solvers (numba, parallel over fixes).

Written by hand because no library solves millions of independent 3-unknown least-squares problems well:
NumPy needs one pass over (B, M) temporaries per arithmetic step (a Levenberg-Marquardt iteration is ~30
passes), and SciPy / GTSAM solve one problem per Python call. Each loop here keeps one fix in registers and
walks its M ranges once per step, so the cost is the memory traffic of the inputs and outputs.

Conventions (internal to :mod:`uwbswarm.solvers`):

* ``at`` (3, M): the problem's centred anchor coordinates the unknowns see, one row per axis (so the loops
  over anchors run on contiguous memory and vectorise), with a zero z row in 2-D (known-height) mode, where
  ``offset`` (M,) carries ``(h - a_z)^2``; ``dims`` is 3 or 2.
* In 2-D mode the unknown z stays 0: the z row and column of every normal matrix are set to the identity,
  which leaves the x, y block (and so the 2-D solution) unchanged.
* ``w`` (B, M) weights, 0 for an unused range (whose range, maybe NaN, is then never used).
* Inner loops over anchors are branch-free (selects instead of ``continue``) and may reassociate sums
  (``fastmath`` reassoc/contract only: NaN and inf keep their IEEE meaning).

The NumPy versions in ``result.py`` / ``gauss_newton.py`` compute the same quantities and are kept for the
cases these loops do not cover (IRLS weight functions); tests/solvers/test_kernels.py compares the two. One
exception: plain Levenberg-Marquardt over anchors all at one height runs in (x, y, h²) here
(:func:`_lm_row`), while the NumPy loop holds z in their plane and steps off it where it is a saddle.

The decorator of every compiled loop (cached builds, the serial build for small batches, the threading
layer) is in :mod:`uwbswarm.solvers._jit`, and the array passes that call no loop of this file (valid
ranges, masked copies, pattern codes, gathers, row counts) in :mod:`uwbswarm.solvers._elementwise`.

numba's disk cache is keyed on each defining file alone: :mod:`uwbswarm.solvers._exclusion` calls the row
loops here, so its ``KERNELS_DIGEST`` must follow this file (a test says when), or a cached round keeps
calling an old loop.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from uwbswarm.arrays import Arr, FloatArray
from uwbswarm.solvers._jit import _kernel

__all__ = [
    "CAUCHY",
    "GIVEN",
    "HUBER",
    "INFORMATION",
    "LINEAR",
    "MIN_DIST",
    "TUKEY",
    "finish_kernel",
    "irls_kernel",
    "leverage_kernel",
    "linear_map_kernel",
    "lm_kernel",
    "model_distances_kernel",
    "outer_products",
]

#: Distances below this (m) are floored when dividing by them (a tag sitting exactly on an anchor).
MIN_DIST = 1e-9


@_kernel()
def _inv3(c00: float, c01: float, c02: float, c11: float, c12: float, c22: float) -> tuple[float, ...]:
    """Cofactor inverse of a symmetric 3x3 matrix: (i00, i01, i02, i11, i12, i22); NaN if singular."""
    k00 = c11 * c22 - c12 * c12
    k01 = c02 * c12 - c01 * c22
    k02 = c01 * c12 - c02 * c11
    det = c00 * k00 + c01 * k01 + c02 * k02
    if det == 0.0:
        nan = math.nan
        return nan, nan, nan, nan, nan, nan
    s = 1.0 / det
    return (
        k00 * s,
        k01 * s,
        k02 * s,
        (c00 * c22 - c02 * c02) * s,
        (c01 * c02 - c00 * c12) * s,
        (c00 * c11 - c01 * c01) * s,
    )


@_kernel()
def _lm_step(
    c00: float,
    c01: float,
    c02: float,
    c11: float,
    c12: float,
    c22: float,
    g0: float,
    g1: float,
    g2: float,
    lam: float,
    dims: int,
) -> tuple[float, float, float, bool]:
    """The damped Gauss-Newton step ``(C + lam diag C)^-1 g`` (z held in 2-D); a NaN component is 0; and
    whether C was singular in 3-D. Then z is held too and the step is in x, y (a point in coplanar anchors'
    plane, where no range sees its normal: :func:`_across_plane` says whether to leave it)."""
    f = 1.0 + lam
    held = False
    if dims == 2:
        i00, i01, i02, i11, i12, i22 = _inv3(c00 * f, c01, 0.0, c11 * f, 0.0, 1.0)
    else:
        i00, i01, i02, i11, i12, i22 = _inv3(c00 * f, c01, c02, c11 * f, c12, c22 * f)
        if math.isnan(i00):
            held = True
            i00, i01, i02, i11, i12, i22 = _inv3(c00 * f, c01, 0.0, c11 * f, 0.0, 1.0)
            i02 = i12 = i22 = 0.0
    s0 = i00 * g0 + i01 * g1 + i02 * g2
    s1 = i01 * g0 + i11 * g1 + i12 * g2
    s2 = i02 * g0 + i12 * g1 + i22 * g2 if dims == 3 else 0.0
    return (
        0.0 if math.isnan(s0) else s0,
        0.0 if math.isnan(s1) else s1,
        0.0 if math.isnan(s2) else s2,
        held,
    )


@_kernel()
def _across_plane(at: Arr, offset: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, x2: float) -> float:
    """The move off coplanar anchors' plane (along +z) from a point in it, m: 0 where the plane is the
    cost's minimum across it.

    In the plane no range sees the height h, so Gauss-Newton has no step for it. To fourth order, with the
    residuals e_i and distances rho_i in the plane, the cost is ``sum w (e - h² / (2 rho))²`` = ``cost -
    h² sum(w e / rho) + h⁴ / 4 sum(w / rho²)``: where the ranges are longer than the plane allows
    (``sum w e / rho > 0``) the plane is a saddle and the minimum lies at ``h² = 2 sum(w e / rho) / sum(w /
    rho²)``; elsewhere it is the minimum. Without this step a fix started in the plane stayed in it.
    """
    a = 0.0
    q = 0.0
    for i in range(at.shape[1]):
        wi = w[b, i]
        if wi == 0.0:
            continue
        e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
        dist = max(math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0)), MIN_DIST)
        a += wi * (d[b, i] - dist) / dist
        q += wi / (dist * dist)
    if not (a > 0.0 and q > 0.0):  # NaN too
        return 0.0
    return math.sqrt(2.0 * a / q)


@_kernel()
def _cond(c00: float, c01: float, c02: float, c11: float, c12: float, c22: float, dims: int) -> float:
    """2-norm condition number of a symmetric PSD matrix (the x, y block when dims is 2).

    Same closed forms and zero threshold as :func:`uwbswarm.geometry.cond_sym`.
    """
    if dims == 2:
        m = 0.5 * (c00 + c11)
        h = math.hypot(0.5 * (c00 - c11), c01)
        lo, hi = abs(m - h), abs(m + h)
        if lo > hi:
            lo, hi = hi, lo
    else:
        q = (c00 + c11 + c22) / 3.0
        b00, b11, b22 = c00 - q, c11 - q, c22 - q
        p1 = c01 * c01 + c02 * c02 + c12 * c12
        p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
        detb = b00 * (b11 * b22 - c12 * c12) - c01 * (c01 * b22 - c12 * c02) + c02 * (c01 * c12 - b11 * c02)
        r = detb / (2.0 * p * p * p) if p > 0.0 else 0.0
        r = min(max(r, -1.0), 1.0)
        phi = math.acos(r) / 3.0
        e_hi = q + 2.0 * p * math.cos(phi)
        e_lo = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
        e_mid = 3.0 * q - e_hi - e_lo
        lo = min(abs(e_lo), abs(e_mid), abs(e_hi))
        hi = max(abs(e_lo), abs(e_mid), abs(e_hi))
    if math.isnan(hi) or math.isnan(lo):
        return math.nan
    if lo > hi * 1e-13:
        return hi / lo
    return math.inf


@_kernel()
def _normal(
    at: Arr, offset: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, x2: float
) -> tuple[float, ...]:
    """Normal matrix ``sum w u u^T``, ``sum w r u`` (= -J^T W r) and the cost ``sum w r^2`` at x."""
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    g0 = g1 = g2 = 0.0
    cost = 0.0
    for i in range(at.shape[1]):
        wi = w[b, i]
        e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
        dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
        r = d[b, i] - dist if wi != 0.0 else 0.0
        cost += wi * r * r
        inv = 1.0 / max(dist, MIN_DIST)
        q = wi * inv * inv
        c00 += q * e0 * e0
        c01 += q * e0 * e1
        c02 += q * e0 * e2
        c11 += q * e1 * e1
        c12 += q * e1 * e2
        c22 += q * e2 * e2
        t = wi * r * inv
        g0 += t * e0
        g1 += t * e1
        g2 += t * e2
    return c00, c01, c02, c11, c12, c22, g0, g1, g2, cost


@_kernel()
def _one_level(at: Arr, w: Arr, b: int) -> float:
    """The height every anchor that fix b uses shares, or NaN when they are not all at one height."""
    level = math.nan
    for i in range(at.shape[1]):
        if w[b, i] == 0.0:
            continue
        if math.isnan(level):
            level = at[2, i]
        elif at[2, i] != level:
            return math.nan
    return level


@_kernel()
def _flat_normal(at: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, s: float) -> tuple[float, ...]:
    """:func:`_normal` in the unknowns (x, y, s = h²) of anchors all at one height (h above it: the flat
    fixes of :func:`_lm_row`)."""
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    g0 = g1 = g2 = 0.0
    cost = 0.0
    for i in range(at.shape[1]):
        wi = w[b, i]
        if wi == 0.0:
            continue
        e0, e1 = x0 - at[0, i], x1 - at[1, i]
        dist = max(math.sqrt(e0 * e0 + e1 * e1 + s), MIN_DIST)
        r = d[b, i] - dist
        cost += wi * r * r
        j0, j1, j2 = e0 / dist, e1 / dist, 0.5 / dist  # d dist / d (x, y, s)
        c00 += wi * j0 * j0
        c01 += wi * j0 * j1
        c02 += wi * j0 * j2
        c11 += wi * j1 * j1
        c12 += wi * j1 * j2
        c22 += wi * j2 * j2
        g0 += wi * r * j0
        g1 += wi * r * j1
        g2 += wi * r * j2
    return c00, c01, c02, c11, c12, c22, g0, g1, g2, cost


@_kernel()
def _normal_at(
    at: Arr, offset: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, x2: float, level: float
) -> tuple[float, ...]:
    """:func:`_normal` at (x0, x1, x2), or with ``level`` not NaN :func:`_flat_normal` at (x0, x1, s = x2)."""
    if math.isnan(level):
        return _normal(at, offset, d, w, b, x0, x1, x2)
    return _flat_normal(at, d, w, b, x0, x1, x2)


@_kernel()
def _lm_row(
    at: Arr,
    offset: Arr,
    dims: int,
    d: Arr,
    w: Arr,
    b: int,
    x0: float,
    x1: float,
    x2: float,
    max_iter: int,
    tol: float,
    lam_start: float,
    lam_max: float,
) -> tuple[float, float, float, int, bool, float]:
    """Levenberg-Marquardt on fix b of (d, w) from (x0, x1, x2), the schedule of ``gauss_newton.lm_iterate``:
    the final point, iterations, whether it converged and the final cost ``sum w r^2``.

    A trial point's cost and normal equations come from one pass over its ranges (kept if the step is
    accepted, which is the usual case). A step shorter than ``tol`` ends the fix without that pass (the
    fix moves by less than ``tol`` less than in ``lm_iterate``'s NumPy loop, which takes it). A start
    holding NaN is returned as it is (0 iterations, not converged, cost 0).

    A 3-D fix whose ranges all come from anchors at one height (``level``) is solved in x, y and s = h², the
    squared height above them (kept >= 0), on the side of the plane the start is on (+z from a start in it,
    or within rounding of it: the mirror is the pipeline's to resolve); not the NumPy loop's schedule
    there. In x, y, z a point in the plane is singular (no range sees the height there) and near it the cost
    is quartic in the height, where Gauss-Newton crawls: a fix started in the plane stayed at its start (a
    ground robot's responders: residuals 2.6x the least-squares ones for tags in their plane), and one whose
    minimum is in the plane did not converge in 20 steps. In s the distances are smooth at the plane
    (``d dist / d s = 1 / (2 dist)``), so the minimum in the plane (s = 0, where the ranges are not longer
    than it allows) and off it are both found at Gauss-Newton's rate. In 3-D the offsets are 0
    (``result.prepare``), so the flat normals do not read them.
    """
    if math.isnan(x0) or math.isnan(x1) or math.isnan(x2):
        return x0, x1, x2, 0, False, 0.0
    level = _one_level(at, w, b) if dims == 3 else math.nan
    flat = not math.isnan(level)
    side = 1.0
    if flat:
        side = 1.0 if x2 >= level else -1.0
        x2 = (x2 - level) * (x2 - level)  # s, from here on
    iters = 0
    conv = False
    lam = lam_start
    c00, c01, c02, c11, c12, c22, g0, g1, g2, cost = _normal_at(at, offset, d, w, b, x0, x1, x2, level)
    for _ in range(max_iter):
        s0, s1, s2, _ = _lm_step(c00, c01, c02, c11, c12, c22, g0, g1, g2, lam, dims)
        moved = s2
        if flat:
            if x2 + s2 < 0.0:  # the bound s = 0 holds: the step in x, y with s moved there (an active set)
                s0, s1, _, _ = _lm_step(
                    c00, c01, c02, c11, c12, c22, g0 + c02 * x2, g1 + c12 * x2, 0.0, lam, 2
                )
                s2 = -x2
            moved = math.sqrt(x2 + s2) - math.sqrt(x2)  # the height's move
        iters += 1
        if math.sqrt(s0 * s0 + s1 * s1 + moved * moved) < tol:  # converged: the step is not worth a pass
            conv = True
            break
        t0, t1, t2 = x0 + s0, x1 + s1, x2 + s2
        n00, n01, n02, n11, n12, n22, h0, h1, h2, cost_t = _normal_at(at, offset, d, w, b, t0, t1, t2, level)
        if cost_t < cost:  # accept: the normal equations move with the point
            x0, x1, x2, cost = t0, t1, t2, cost_t
            c00, c01, c02, c11, c12, c22, g0, g1, g2 = n00, n01, n02, n11, n12, n22, h0, h1, h2
            lam = max(lam * 0.1, 1e-12)
        else:
            lam = lam * 10.0
        if lam > lam_max:
            break
    if flat:
        x2 = level + side * math.sqrt(x2)
    return x0, x1, x2, iters, conv, cost


@_kernel(parallel=True)
def lm_kernel(
    at: Arr,
    offset: Arr,
    dims: int,
    d: Arr,
    w: Arr,
    x: Arr,
    max_iter: int,
    tol: float,
    lam_start: float,
    lam_max: float,
    iters: Arr,
    conv: Arr,
    cost_out: Arr,
) -> None:
    """:func:`_lm_row` in place on every row of x (B, 3); iters, conv and cost_out (B,) get its other
    results."""
    for b in numba.prange(x.shape[0]):
        x[b, 0], x[b, 1], x[b, 2], iters[b], conv[b], cost_out[b] = _lm_row(
            at, offset, dims, d, w, b, x[b, 0], x[b, 1], x[b, 2], max_iter, tol, lam_start, lam_max
        )


#: ``loss`` codes of :func:`irls_kernel` (the M-estimator weights of ``loss.irls_weights``).
HUBER, CAUCHY, TUKEY = 0, 1, 2


@_kernel()
def _irls_weight(r: float, s: float, loss: int, c: float, asymmetric: bool) -> float:
    """``w(|r / s|) / s^2`` (``loss.irls_weights``); with ``asymmetric`` a residual <= 0 keeps ``1 / s^2``."""
    if asymmetric and not r > 0.0:
        return 1.0 / (s * s)
    u = abs(r / s)
    if loss == CAUCHY:
        f = 1.0 / (1.0 + (u / c) * (u / c))
    elif loss == HUBER:
        f = 1.0 if u <= c else c / max(u, 1e-300)
    else:
        f = (1.0 - (u / c) * (u / c)) ** 2 if u < c else 0.0
    return f / (s * s)


@_kernel()
def _irls_reweight(
    at: Arr,
    offset: Arr,
    d: Arr,
    sigma: Arr,
    b: int,
    x0: float,
    x1: float,
    x2: float,
    loss: int,
    c: float,
    asymmetric: bool,
    w: Arr,
) -> None:
    """w[b] = the IRLS weights at x where w[b] is not 0 (a range that lost its weight, e.g. beyond Tukey's
    c, stays out, as in the NumPy loop); NaN sigma counts as 1."""
    for i in range(at.shape[1]):
        e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
        dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
        s = sigma[b, i]
        s = 1.0 if math.isnan(s) else s
        w[b, i] = _irls_weight(d[b, i] - dist, s, loss, c, asymmetric) if w[b, i] != 0.0 else 0.0


@_kernel(parallel=True)
def irls_kernel(
    at: Arr,
    offset: Arr,
    dims: int,
    d: Arr,
    sigma: Arr,
    used: Arr,
    x: Arr,
    max_iter: int,
    tol: float,
    lam_start: float,
    lam_max: float,
    loss: int,
    c: float,
    asymmetric: bool,
    w: Arr,
    iters: Arr,
    conv: Arr,
) -> None:
    """IRLS by Levenberg-Marquardt in place on x (B, 3): the schedule of ``gauss_newton.lm_iterate`` with a
    loss's weights (the NumPy loop's ``weight_fn``), recomputed at every accepted point into w (B, M).

    A trial point is judged with the weights of the current point; an accepted point is taken even when its
    step is below ``tol`` (which then ends the fix), as in the NumPy loop. Ranges with ``used`` False (maybe
    NaN) get weight 0 and are never read. Rows of x holding NaN are left alone.
    """
    for b in numba.prange(x.shape[0]):
        x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        iters[b] = 0
        conv[b] = False
        if math.isnan(x0) or math.isnan(x1) or math.isnan(x2):
            continue
        lam = lam_start
        for i in range(at.shape[1]):
            w[b, i] = 1.0 if used[b, i] else 0.0
        _irls_reweight(at, offset, d, sigma, b, x0, x1, x2, loss, c, asymmetric, w)
        c00, c01, c02, c11, c12, c22, g0, g1, g2, cost = _normal(at, offset, d, w, b, x0, x1, x2)
        for _ in range(max_iter):
            s0, s1, s2, held = _lm_step(c00, c01, c02, c11, c12, c22, g0, g1, g2, lam, dims)
            if held:
                s2 = _across_plane(at, offset, d, w, b, x0, x1, x2) / (1.0 + lam)
            iters[b] += 1
            done = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) < tol
            t0, t1, t2 = x0 + s0, x1 + s1, x2 + s2
            cost_t = _normal(at, offset, d, w, b, t0, t1, t2)[9]
            if cost_t < cost:  # accept, and reweight at the new point
                x0, x1, x2 = t0, t1, t2
                _irls_reweight(at, offset, d, sigma, b, x0, x1, x2, loss, c, asymmetric, w)
                c00, c01, c02, c11, c12, c22, g0, g1, g2, cost = _normal(at, offset, d, w, b, x0, x1, x2)
                lam = max(lam * 0.1, 1e-12)
            else:
                lam = lam * 10.0
            if done or lam > lam_max:
                conv[b] = lam <= lam_max
                break
        x[b, 0], x[b, 1], x[b, 2] = x0, x1, x2


@_kernel(parallel=True)
def model_distances_kernel(at: Arr, offset: Arr, x: Arr, out: Arr) -> None:
    """out (B, M) = distances from x (B, 3) to every anchor (NaN rows give NaN)."""
    for b in numba.prange(x.shape[0]):
        x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        for i in range(at.shape[1]):
            e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
            out[b, i] = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))


#: ``mode`` of :func:`finish_kernel`: covariance given by the caller, ``(J^T W J)^-1`` at x, or x and its
#: covariance from the per-pattern linear map (one pass for the linear methods).
GIVEN, INFORMATION, LINEAR = 0, 1, 2


#: Order of the covariance entries in the outer products ``lo`` of the linear maps.
UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def outer_products(lw: FloatArray) -> FloatArray:
    """(P, 6, M) products ``lw[p, k, i] lw[p, j, i]`` for the (k, j) of :data:`UPPER` (0 beyond dims)."""
    p, dims, m = lw.shape
    out = np.zeros((p, len(UPPER), m))
    for n, (k, j) in enumerate(UPPER):
        if k < dims and j < dims:
            out[:, n] = lw[:, k] * lw[:, j]
    return out


@_kernel()
def _linear_row(
    d: Arr, sigma: Arr, offset: Arr, lw: Arr, qw: Arr, lo: Arr, p: int, b: int, dims: int, want_cov: bool
) -> tuple[float, ...]:
    """Fix b from pattern p's map ``x = L (d^2 - offset) + q`` and the upper triangle of
    ``L diag(var(d^2)) L^T`` (``var(d^2) = 4 d^2 s^2 + 2 s^4``; ``lo`` from :func:`outer_products`);
    missing (NaN) ranges count as 0."""
    x0, x1 = qw[p, 0], qw[p, 1]
    x2 = qw[p, 2] if dims == 3 else 0.0
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for i in range(lw.shape[2]):
        di = d[b, i]
        di = 0.0 if math.isnan(di) else di  # its column of L is 0
        sq = di * di - offset[i]
        x0 += lw[p, 0, i] * sq
        x1 += lw[p, 1, i] * sq
        if dims == 3:
            x2 += lw[p, 2, i] * sq
        if want_cov:
            s2 = sigma[b, i] * sigma[b, i] if di != 0.0 else 0.0
            v = (4.0 * di * di + 2.0 * s2) * s2
            c00 += lo[p, 0, i] * v
            c01 += lo[p, 1, i] * v
            c02 += lo[p, 2, i] * v
            c11 += lo[p, 3, i] * v
            c12 += lo[p, 4, i] * v
            c22 += lo[p, 5, i] * v
    return x0, x1, x2, c00, c01, c02, c11, c12, c22


@_kernel(parallel=True)
def finish_kernel(
    at: Arr,
    offset: Arr,
    origin: Arr,
    height: float,
    dims: int,
    d: Arr,
    sigma: Arr,
    used: Arr,
    x: Arr,
    mode: int,
    lin: tuple[Arr, Arr, Arr, Arr],
    pos: Arr,
    res: Arr,
    cost: Arr,
    n_used: Arr,
    cov: Arr,
    cond: Arr,
) -> None:
    """World positions, residuals (NaN where unused), chi-square cost and ranges used of every fix; the
    covariance (into cov (B, 3, 3), dims block) as ``mode`` says.

    ``mode`` INFORMATION: ``(J^T W J)^-1`` at x and its condition number (into cond). LINEAR: x is not
    read but formed from ``lin = (lw (P, dims, M), qw (P, dims), lo (P, 6, M), pattern (B,))`` (see
    :func:`_linear_row`),
    with its propagated covariance. GIVEN: cov and cond are not touched. A fix with NaN x gets NaN position,
    residuals, cost and covariance; its condition is that of the normal matrix at the origin (as in
    ``result.finish``). In 2-D mode the world z is ``height``.
    """
    m = at.shape[1]
    lw, qw, lo, pattern = lin
    # A scalar sigma (a zero-stride view) gives one weight for all ranges: no division per range.
    w0 = 1.0 / (sigma[0, 0] * sigma[0, 0]) if sigma.size and sigma.strides == (0, 0) else math.nan
    scalar = not math.isnan(w0)
    linear = mode == LINEAR  # passed as a variable: the literal True would compile _linear_row once more
    for b in numba.prange(pos.shape[0]):
        if linear:
            x0, x1, x2, l00, l01, l02, l11, l12, l22 = _linear_row(
                d, sigma, offset, lw, qw, lo, pattern[b], b, dims, linear
            )
        else:
            x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        failed = math.isnan(x0) or math.isnan(x1) or math.isnan(x2)
        if failed:
            x0 = x1 = x2 = 0.0
            pos[b, 0] = pos[b, 1] = pos[b, 2] = math.nan
        else:
            pos[b, 0], pos[b, 1] = x0 + origin[0], x1 + origin[1]
            pos[b, 2] = x2 + origin[2] if dims == 3 else height
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        acc = 0.0
        n = 0
        for i in range(m):
            e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
            dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
            u = used[b, i]
            r = d[b, i] - dist if u else 0.0
            res[b, i] = r if u and not failed else math.nan
            if scalar:
                wi = w0 if u else 0.0
            else:
                s = sigma[b, i] if u else 1.0
                wi = 1.0 / (s * s) if u else 0.0
            n += 1 if u else 0
            acc += wi * r * r
            if mode == INFORMATION:
                inv = 1.0 / max(dist, MIN_DIST)
                q = wi * inv * inv
                c00 += q * e0 * e0
                c01 += q * e0 * e1
                c02 += q * e0 * e2
                c11 += q * e1 * e1
                c12 += q * e1 * e2
                c22 += q * e2 * e2
        n_used[b] = n
        cost[b] = math.nan if failed else acc
        if mode == GIVEN:
            continue
        if mode == INFORMATION:
            cond[b] = _cond(c00, c01, c02, c11, c12, c22, dims)
            if dims == 2:
                i00, i01, i02, i11, i12, i22 = _inv3(c00, c01, 0.0, c11, 0.0, 1.0)
                i22 = 0.0
            else:
                i00, i01, i02, i11, i12, i22 = _inv3(c00, c01, c02, c11, c12, c22)
        else:
            i00, i01, i02, i11, i12, i22 = l00, l01, l02, l11, l12, l22
        if failed:
            i00 = i01 = i02 = i11 = i12 = i22 = math.nan
        cov[b, 0, 0], cov[b, 0, 1], cov[b, 0, 2] = i00, i01, i02
        cov[b, 1, 0], cov[b, 1, 1], cov[b, 1, 2] = i01, i11, i12
        cov[b, 2, 0], cov[b, 2, 1], cov[b, 2, 2] = i02, i12, i22


@_kernel(parallel=True)
def linear_map_kernel(
    d: Arr, sigma: Arr, offset: Arr, lw: Arr, qw: Arr, lo: Arr, pattern: Arr, want_cov: bool, x: Arr, cov: Arr
) -> None:
    """:func:`_linear_row` for every fix: x (B, dims) and, with ``want_cov``, cov (B, dims, dims)."""
    dims = lw.shape[1]
    for b in numba.prange(d.shape[0]):
        x0, x1, x2, c00, c01, c02, c11, c12, c22 = _linear_row(
            d, sigma, offset, lw, qw, lo, pattern[b], b, dims, want_cov
        )
        x[b, 0], x[b, 1] = x0, x1
        if dims == 3:
            x[b, 2] = x2
        if want_cov:
            cov[b, 0, 0], cov[b, 0, 1], cov[b, 1, 0], cov[b, 1, 1] = c00, c01, c01, c11
            if dims == 3:
                cov[b, 0, 2], cov[b, 2, 0], cov[b, 1, 2], cov[b, 2, 1], cov[b, 2, 2] = c02, c02, c12, c12, c22


@_kernel(parallel=True)
def leverage_kernel(at: Arr, offset: Arr, d: Arr, w: Arr, x: Arr, out: Arr) -> None:
    """out (B, M) = ``r_i^2 w_i / (1 - h_ii)`` at x (B, 3), with the leverage
    ``h_ii = w_i u_i^T (J^T W J)^-1 u_i``; NaN where w is 0 (or x NaN), inf where ``h_ii >= 1``. In 2-D
    mode (z row of ``at`` 0, x z 0) the z block is the identity, as in :func:`lm_kernel`."""
    m = at.shape[1]
    for b in numba.prange(x.shape[0]):
        x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        c00, c01, c02, c11, c12, c22 = _normal(at, offset, d, w, b, x0, x1, x2)[:6]
        if c22 == 0.0:
            c22 = 1.0
        i00, i01, i02, i11, i12, i22 = _inv3(c00, c01, c02, c11, c12, c22)
        for i in range(m):
            wi = w[b, i]
            e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
            dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
            inv = 1.0 / max(dist, MIN_DIST)
            u0, u1, u2 = e0 * inv, e1 * inv, e2 * inv
            quad = u0 * (i00 * u0 + i01 * u1 + i02 * u2)
            quad += u1 * (i01 * u0 + i11 * u1 + i12 * u2)
            quad += u2 * (i02 * u0 + i12 * u1 + i22 * u2)
            free = 1.0 - wi * quad
            r = d[b, i] - dist
            if wi == 0.0 or math.isnan(free):
                out[b, i] = math.nan
            elif free <= 0.0:
                out[b, i] = math.inf
            else:
                out[b, i] = r * r * wi / free
