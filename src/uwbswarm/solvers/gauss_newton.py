"""Maximum-likelihood range positioning by batched Levenberg-Marquardt (Xianjia et al. 2021, Eq. 2).

Cost of one fix, with weights ``w_i = 1 / sigma_i^2`` (or robust IRLS weights) over the usable ranges:

    F(x) = sum_i w_i r_i(x)^2,     r_i(x) = d_i - |x - a_i|        (measured minus predicted)

Jacobian of the residuals (one row per anchor; in 2-D mode the z column is absent and
``|x - a_i|^2`` carries the constant ``(h - a_iz)^2``):

    dr_i/dx = -u_i^T,   u_i = (x - a_i) / |x - a_i|

    J = - [ u_1x  u_1y  u_1z ]
          [ u_2x  u_2y  u_2z ]
          [  ...             ]
          [ u_Mx  u_My  u_Mz ]

The damped normal equations ``(J^T W J + lambda diag(J^T W J)) delta = -J^T W r`` give the step. A step is
kept only if it lowers F (otherwise lambda grows tenfold and the fix stays put), so F never increases;
lambda shrinks tenfold after each success. All fixes of a batch iterate together and a fix leaves the
active set once its step is below ``tol``. Each iteration evaluates the distances once: the trial point's
distances are the next iteration's linearisation point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError
from uwbswarm.geometry import SigmaLike, inv_sym
from uwbswarm.geometry.linalg import matvec
from uwbswarm.solvers._elementwise import as3
from uwbswarm.solvers._kernels import MIN_DIST, lm_kernel
from uwbswarm.solvers.linear import linear_initial, pattern_table
from uwbswarm.solvers.result import (
    FixResult,
    FixStatus,
    Problem,
    compiled_chunk,
    finish,
    information_matrix,
    model_distances,
    prepare,
    run_chunked,
)

__all__ = [
    "lm_iterate",
    "lm_iterate_cost",
    "range_jacobian",
    "range_residuals",
    "run_chunked_rows",
    "settled",
    "solve_gauss_newton",
]

#: Initial and limiting Levenberg-Marquardt damping (relative to diag(J^T W J)).
LAMBDA_START = 1e-4
LAMBDA_MAX = 1e8
#: Anchors whose spread off their best-fit plane is under this share of their largest spread are thin: the
#: closed-form start of their fixes takes its height from the ranges instead (:func:`_thin_starts`).
THIN_ANCHORS = 0.05

#: A fix whose iteration limit ran out has still converged when the Gauss-Newton step left would lower its
#: cost by less than this (chi-square units): the Newton decrement ``g^T (J^T W J)^-1 g``, g = J^T W r, is the
#: squared length of that step in the fix's own standard deviations, so 1e-4 leaves it within 1 % of one.
#: Far from zero residuals (0.3 m noise) Gauss-Newton converges linearly along a weakly seen height, and a
#: step tolerance in metres left 22 % of 6-anchor fixes NOT_CONVERGED that more iterations moved by 0.2 mm.
DECREMENT_TOL = 1e-4

#: Weight function of IRLS: (residuals (n, M), sigma (n, M)) -> weights (n, M); None = plain least squares.
WeightFn = Callable[[FloatArray, FloatArray], FloatArray]


def range_residuals(anchors: npt.ArrayLike, ranges: npt.ArrayLike, x: npt.ArrayLike) -> FloatArray:
    """Residuals ``d_i - |x - a_i|`` for positions x.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
    x : (..., 3) float, m

    Returns
    -------
    (..., M) float64, m
    """
    a = np.asarray(anchors, dtype=np.float64)
    p = np.asarray(x, dtype=np.float64)
    out = np.asarray(ranges, dtype=np.float64) - np.linalg.norm(p[..., None, :] - a, axis=-1)
    return np.asarray(out, dtype=np.float64)


def range_jacobian(anchors: npt.ArrayLike, x: npt.ArrayLike) -> FloatArray:
    """Analytic Jacobian of :func:`range_residuals` with respect to x: ``-u_i^T`` per row.

    Returns
    -------
    (..., M, 3) float64
    """
    a = np.asarray(anchors, dtype=np.float64)
    p = np.asarray(x, dtype=np.float64)
    diff = p[..., None, :] - a
    return np.asarray(-diff / np.linalg.norm(diff, axis=-1, keepdims=True), dtype=np.float64)


def _cost(prob: Problem, w: FloatArray, d: FloatArray, dist: FloatArray) -> FloatArray:
    r = d - dist  # d is 0 where w is 0, so w r^2 vanishes there
    r *= r
    r *= w
    return r @ np.ones(prob.m)


def lm_iterate(
    prob: Problem,
    x0: FloatArray,
    w: FloatArray,
    max_iter: int,
    tol: float,
    weight_fn: WeightFn | None = None,
) -> tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """Batched Levenberg-Marquardt on the internal unknowns.

    Parameters
    ----------
    prob : Problem
    x0 : (B, dims) starting points (rows with NaN are left alone)
    w : (B, M) base weights (0 = unused)
    max_iter : int
    tol : float
        Step norm (m) below which a fix has converged.
    weight_fn : callable, optional
        IRLS: the effective weights are ``weight_fn(residuals, sigma) * (w > 0)`` recomputed at every
        accepted point, and the cost is evaluated with the weights of the current linearisation point.

    Returns
    -------
    x : (B, dims)
    iterations : (B,) int64
    converged : (B,) bool
    """
    b, dims = x0.shape
    if weight_fn is None:
        return lm_iterate_cost(prob, x0, w, max_iter, tol)[:3]
    x = x0.copy()
    iters = np.zeros(b, dtype=np.int64)
    conv = np.zeros(b, dtype=bool)
    act = np.flatnonzero(np.isfinite(x0).all(axis=1))
    if max_iter <= 0 or len(act) == 0:
        return x, iters, conv
    xa, wa, da = x[act], w[act], np.nan_to_num(prob.d[act])
    lam = np.full(len(act), LAMBDA_START)
    sub = replace(prob.rows(act), d=da)  # missing ranges as 0 (their weight is 0)
    dist = model_distances(sub, xa)
    if weight_fn is not None:
        wa = weight_fn(np.where(wa > 0.0, da - dist, 0.0), np.nan_to_num(sub.sigma, nan=1.0)) * (wa > 0.0)
    cost = _cost(sub, wa, da, dist)
    for _ in range(max_iter):
        # Normal equations at the current (accepted) points.
        info = information_matrix(sub, xa, wa, dist)
        t = da - dist
        t *= wa
        t /= np.maximum(dist, 1e-9)  # w r / |x - a|
        rhs = (t @ np.ones(sub.m))[:, None] * xa - t @ sub.a  # sum w r u = -J^T W r
        idx = np.arange(dims)
        info[:, idx, idx] *= 1.0 + lam[:, None]
        inv, _ = inv_sym(info)
        flat = _hold_unseen_z(info, inv) if dims == 3 else None
        step = np.nan_to_num(matvec(inv, rhs))
        if flat is not None:
            step[flat, 2] = _across_plane(wa[flat], da[flat], dist[flat]) / (1.0 + lam[flat])
        xt = xa + step
        dist_t = model_distances(sub, xt)
        cost_t = _cost(sub, wa, da, dist_t)
        accept = cost_t < cost
        # Rounding can make an exact zero-residual step look non-decreasing; a step that small has converged.
        snorm = np.sqrt((step * step) @ np.ones(dims))
        done = snorm < tol
        iters[act] += 1
        xa = np.where(accept[:, None], xt, xa)
        dist = np.where(accept[:, None], dist_t, dist)
        if weight_fn is not None:
            wnew = weight_fn(np.where(wa > 0.0, da - dist, 0.0), np.nan_to_num(sub.sigma, nan=1.0)) * (
                wa > 0.0
            )
            wa = np.where(accept[:, None], wnew, wa)
            cost = np.where(accept, _cost(sub, wa, da, dist), cost)
        else:
            cost = np.where(accept, cost_t, cost)
        lam = np.where(accept, np.maximum(lam * 0.1, 1e-12), lam * 10.0)
        done |= lam > LAMBDA_MAX
        x[act] = xa
        conv[act] = done & (lam <= LAMBDA_MAX)
        keep = ~done
        if not keep.any():
            break
        if keep.mean() < 0.75:  # compress the active set once enough fixes have converged
            act, xa, wa, da, lam, dist, cost = (
                act[keep],
                xa[keep],
                wa[keep],
                da[keep],
                lam[keep],
                dist[keep],
                cost[keep],
            )
            sub = replace(prob.rows(act), d=da)
    return x, iters, conv


def _hold_unseen_z(info: FloatArray, inv: FloatArray) -> npt.NDArray[np.bool_] | None:
    """Where the damped 3-D normal matrix is singular (a point in coplanar anchors' plane: no range sees its
    normal), the inverse of its x, y block with z held, in place; and which rows (None: none), for which
    :func:`_across_plane` says whether to leave the plane. The compiled IRLS loop does the same
    (``_kernels._lm_step``); its plain loop solves anchors at one height in (x, y, h²) instead
    (``_kernels._lm_row``)."""
    flat = np.asarray(~np.isfinite(inv).all(axis=(1, 2)), dtype=bool)
    if not flat.any():
        return None
    held = info[flat].copy()
    held[:, 2, :] = 0.0
    held[:, :, 2] = 0.0
    held[:, 2, 2] = 1.0
    sub, _ = inv_sym(held)
    sub[:, 2, 2] = 0.0
    inv[flat] = sub
    return flat


def _across_plane(w: FloatArray, d: FloatArray, dist: FloatArray) -> FloatArray:
    """The move off coplanar anchors' plane (+z, m) from points in it: ``_kernels._across_plane``, which
    says why, over rows (the residuals ``d - dist`` with weights w, distances ``dist`` in the plane)."""
    near = np.maximum(dist, MIN_DIST)
    a = np.sum(w * (d - dist) / near, axis=1)
    q = np.sum(w / (near * near), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((a > 0.0) & (q > 0.0), np.sqrt(2.0 * a / q), 0.0)


def lm_iterate_cost(
    prob: Problem, x0: FloatArray, w: FloatArray, max_iter: int, tol: float
) -> tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.bool_], FloatArray]:
    """:func:`lm_iterate` without a weight function, also returning each fix's final cost
    ``sum w r^2`` (B,) (0 for rows of x0 holding NaN). One compiled loop per fix, same schedule (but for
    fixes over anchors at one height, which it solves in (x, y, h²): ``_kernels._lm_row``)."""
    x = as3(x0)
    if x is x0:
        x = x0.copy()  # the loop works in place; the caller's starting points stay
    iters = np.empty(x.shape[0], dtype=np.int64)
    conv = np.empty(x.shape[0], dtype=bool)
    cost = np.empty(x.shape[0])
    # Ranges with weight 0 are never used, so missing (NaN) ones need no masking.
    lm_kernel(
        *(prob.at, prob.offset, prob.dims, prob.d, w, x, max_iter, tol, LAMBDA_START, LAMBDA_MAX),
        *(iters, conv, cost),
    )
    return x[:, : prob.dims], iters, conv, cost


def settled(
    prob: Problem, x: FloatArray, w: FloatArray, converged: npt.NDArray[np.bool_]
) -> npt.NDArray[np.bool_]:
    """``converged`` (B,) with the fixes whose remaining Gauss-Newton step is negligible added
    (:data:`DECREMENT_TOL`); ``x`` (B, dims) internal unknowns, ``w`` (B, M) the weights they were fitted
    with."""
    out = np.asarray(converged, dtype=bool).copy()
    rows = np.flatnonzero(~out & np.isfinite(x).all(axis=1))
    if not len(rows):
        return out
    sub = prob.rows(rows)
    xr, wr = x[rows], w[rows]
    dist = model_distances(sub, xr)
    t = np.nan_to_num(sub.d) - dist
    t *= wr
    t /= np.maximum(dist, MIN_DIST)  # w r / |x - a|
    grad = (t @ np.ones(sub.m))[:, None] * xr - t @ sub.a  # sum w r u
    inv, _ = inv_sym(information_matrix(sub, xr, wr, dist))
    decrement = np.einsum("bi,bi->b", grad, np.nan_to_num(matvec(inv, grad), nan=np.inf))
    out[rows] = decrement < DECREMENT_TOL
    return out


def _check_iter(max_iter: int, tol: float) -> None:
    if max_iter < 0:
        raise GeometryError(f"max_iter must be >= 0; got {max_iter}")
    if not tol > 0.0:
        raise GeometryError(f"tol must be positive (m); got {tol}")


def _broadcast_x0(prob: Problem, x0: npt.ArrayLike) -> FloatArray:
    """World starting points (3,) or (..., 3) broadcast to the flat batch (B, 3)."""
    p0 = np.asarray(x0, dtype=np.float64)
    try:
        return np.ascontiguousarray(np.broadcast_to(p0, (*prob.lead, 3)).reshape(-1, 3))
    except ValueError as err:
        raise GeometryError(f"x0 has shape {p0.shape}; expected (3,) or {(*prob.lead, 3)}") from err


def run_chunked_rows(prob: Problem, fn: Callable[[Problem, slice], FixResult]) -> FixResult:
    """:func:`run_chunked` for functions that also need the rows of the chunk (to slice per-fix inputs)."""
    chunk = compiled_chunk(prob)
    starts = iter(range(0, max(prob.b, 1), chunk))  # an empty batch is one (empty) chunk

    def call(sub: Problem) -> FixResult:
        i = next(starts)
        return fn(sub, slice(i, i + sub.b))

    return run_chunked(prob, call, chunk)


def _thin_starts(prob: Problem, x: FloatArray) -> FloatArray:
    """Closed-form starts over thin anchors (not coplanar, but nearly: a survey's millimetres, tripods),
    with the height off their best-fit plane taken from the ranges.

    The linear fix's unknowns x, y, z and ``R = |p|²`` see the height through the anchors' own small spread
    across the plane, whose column is nearly that of R: 1 mm across a 1 m plate put starts hundreds of
    metres off, Gauss-Newton did not come back, and the noise scale measured from those fixes read 200 m.
    Its in-plane part is sound. So the start is that point in the plane, moved along the plane's normal (on
    the +z side, as coplanar anchors' closed form does: the mirror is the pipeline's) by the height h that
    fits the ranges on average, ``h² = mean(r² - rho²)`` with rho the in-plane distances.
    """
    if prob.dims != 3 or not np.isfinite(x).any():
        return x
    table, rows = pattern_table(prob, prob.valid)
    sv = table.singular_values[rows]
    thin = (sv[:, 2] < THIN_ANCHORS * sv[:, 0]) & (table.rank[rows] == 3) & np.isfinite(x).all(axis=1)
    if not thin.any():
        return x
    centre = table.centroid[rows[thin]]
    normal = table.axes[rows[thin], 2]
    off = np.einsum("bi,bi->b", x[thin] - centre, normal)
    flat = x[thin] - off[:, None] * normal
    across = np.einsum("mi,bi->bm", prob.a, normal) - np.einsum("bi,bi->b", centre, normal)[:, None]
    rho2 = np.sum((flat[:, None, :] - prob.a[None]) ** 2, axis=2) - across**2
    used = prob.valid[thin]
    h2 = np.sum(np.where(used, np.nan_to_num(prob.d[thin]) ** 2 - rho2, 0.0), axis=1) / np.maximum(
        used.sum(axis=1), 1
    )
    out = x.copy()
    out[thin] = flat + np.sqrt(np.maximum(h2, 0.0))[:, None] * normal
    return out


def starting_points(prob: Problem, x0: FloatArray | None) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Internal starting points: the given world x0 (B, 3) or the LLS fix (over thin anchors with its
    height from the ranges: :func:`_thin_starts`); and the pattern status."""
    xl, status = linear_initial(prob)
    if x0 is None:
        return _thin_starts(prob, xl), status
    xs = prob.from_world(x0)
    few = status == FixStatus.TOO_FEW_RANGES
    xs = np.where(few[:, None], np.nan, xs)
    status = np.where((status == FixStatus.SINGULAR) & ~few, FixStatus.OK, status)
    return xs, status


def solve_gauss_newton(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    x0: npt.ArrayLike | None = None,
    max_iter: int = 20,
    tol: float = 1e-6,
    height: float | None = None,
) -> FixResult:
    """Maximum-likelihood fixes by Levenberg-Marquardt, started from the LLS fix (or ``x0``).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        NaN, 0 and negative values are missing.
    sigma : float, array_like or callable sigma(d), m, optional
        Range noise: weights ``1 / sigma^2``. Default 0.1 m.
    x0 : (3,) or (..., 3) float, m, optional
        Starting points (default the LLS fix, which is exact on noise-free ranges).
    max_iter : int
        Iteration limit (each iteration is one trial step).
    tol : float
        Step norm (m) at which a fix counts as converged.
    height : float, optional
        2-D mode with known height.

    Returns
    -------
    FixResult
        ``status`` NOT_CONVERGED where ``max_iter`` ran out.
    """
    _check_iter(max_iter, tol)
    prob = prepare(anchors, ranges, sigma, height)
    x_all = None if x0 is None else _broadcast_x0(prob, x0)

    def run(sub: Problem, rows: slice) -> FixResult:
        x_start, status = starting_points(sub, None if x_all is None else x_all[rows])
        w = sub.weights()
        x, iters, conv = lm_iterate(sub, x_start, w, max_iter, tol)
        conv = settled(sub, x, w, conv)
        status[(status == FixStatus.OK) & ~conv & np.isfinite(x).all(axis=1)] = FixStatus.NOT_CONVERGED
        bad = np.asarray(~np.isfinite(x).all(axis=1), dtype=bool)
        return finish(sub, x, sub.valid & ~bad[:, None], status, "gn", iterations=iters, converged=conv)

    return run_chunked_rows(prob, run)
