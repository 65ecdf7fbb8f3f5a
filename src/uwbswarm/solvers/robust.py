"""Robust range positioning: M-estimation (IRLS) and residual-test fault exclusion.

NLOS propagation makes a range longer than the line of sight (positive residual ``r = d - |x - a|``), and a
stale or glitched range can be wrong either way. Two tools:

* IRLS with a loss rho on the normalised residual ``z = r / sigma``; the weights are ``psi(z) / z / sigma^2``
  (Huber, Cauchy or Tukey; the textbook constants 1.345, 2.385 and 4.685 give 95 % efficiency on Gaussian
  noise). ``asymmetric=True`` down-weights only positive residuals (NLOS-shaped errors).
* Fault detection and exclusion: the fix's weighted residual sum ``T = sum z_i^2`` is tested against the
  chi-square quantile with ``n - dims`` degrees of freedom at false-alarm rate ``alpha``. A fix that fails is
  re-solved on subsets of its ranges: for M <= 10 every subset with 1, 2, ... ranges left out (gated: only
  fixes that fail, and only until some subset passes). At most half the redundancy ``(n - dims - 1) // 2``
  may be left out (a minority of faults can be identified, a majority cannot) and at least ``dims + 2``
  ranges stay so that the test keeps 2 degrees of freedom. For larger M the range with the worst (positive,
  if asymmetric) residual is dropped one at a time. The passing subset with the lowest T wins.
* If no subset passes (heavier or wider errors than sigma says, as in the Zhang flights), the candidate with
  the lowest truncated-quadratic cost ``sum min(z^2, c^2)`` over *all* ranges (``c^2`` the chi-square(1)
  quantile at ``alpha``) starts a Cauchy IRLS on all ranges (:data:`FALLBACK_LOSS`: smooth, bounded
  influence, no hard cut that a misjudged sigma would misplace) and the fix is marked INCONSISTENT.

``loss="auto"`` (the default of :func:`uwbswarm.solvers.solve`) is: Gauss-Newton, the chi-square test, then
fault exclusion. On clean data it returns the Gauss-Newton fix for a fraction ``1 - alpha`` of the fixes, so
it keeps Gauss-Newton's efficiency.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from uwbswarm.choice import Choice
from uwbswarm.errors import GeometryError
from uwbswarm.geometry import SigmaLike
from uwbswarm.geometry.linalg import FloatArray
from uwbswarm.solvers.gauss_newton import (
    _broadcast_x0,
    _check_iter,
    lm_iterate,
    run_chunked_rows,
    starting_points,
)
from uwbswarm.solvers.linear import linear_initial
from uwbswarm.solvers.result import (
    FixResult,
    FixStatus,
    Problem,
    finish,
    model_distances,
    prepare,
)

__all__ = ["LOSS_CONSTANTS", "Loss", "loss_weights", "solve_robust"]


class Loss(Choice):
    """Robust loss for :func:`solve_robust`; accepts its string value."""

    __label__ = "loss"

    AUTO = "auto"
    HUBER = "huber"
    CAUCHY = "cauchy"
    TUKEY = "tukey"


#: Tuning constants (in sigmas) that give 95 % asymptotic efficiency under Gaussian noise.
LOSS_CONSTANTS = {Loss.HUBER: 1.345, Loss.CAUCHY: 2.385, Loss.TUKEY: 4.685}

#: Loss of the IRLS fallback for fixes that no range subset explains.
FALLBACK_LOSS = Loss.CAUCHY

#: False-alarm rate of the residual chi-square test: 1 % of clean fixes are re-examined.
DEFAULT_ALPHA = 0.01


@functools.lru_cache(maxsize=64)
def _chi2_table(alpha: float, max_dof: int) -> FloatArray:
    """``chi2.ppf(1 - alpha, k)`` for k = 0 .. max_dof (k = 0 maps to the k = 1 value)."""
    k = np.maximum(np.arange(max_dof + 1), 1)
    return np.asarray(chi2.ppf(1.0 - alpha, k), dtype=np.float64)


def _chi2_limit(alpha: float, dof: npt.NDArray[np.int64]) -> FloatArray:
    """Chi-square test limits per fix by table lookup (scipy's ppf costs ~1 us per element)."""
    d = np.clip(dof, 0, None)
    table = _chi2_table(alpha, int(d.max(initial=0)))
    return table[d]


def loss_weights(
    residuals: npt.ArrayLike, sigma: npt.ArrayLike, loss: Loss | str, asymmetric: bool = False
) -> FloatArray:
    """IRLS weights ``psi(z) / z / sigma^2`` with ``z = r / sigma``.

    Parameters
    ----------
    residuals : (...,) float, m
    sigma : (...,) float, m
    loss : Loss or str
        huber, cauchy or tukey.
    asymmetric : bool
        Leave negative residuals at full weight ``1 / sigma^2``.

    Returns
    -------
    (...,) float64, 1/m^2
    """
    kind = Loss.parse(loss)
    if kind is Loss.AUTO:
        kind = Loss.TUKEY
    r = np.asarray(residuals, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    z = np.abs(r / s)
    c = LOSS_CONSTANTS[kind]
    if kind is Loss.HUBER:
        f = np.minimum(1.0, c / np.maximum(z, 1e-300))
    elif kind is Loss.CAUCHY:
        f = 1.0 / (1.0 + (z / c) ** 2)
    else:
        f = np.where(z < c, (1.0 - (z / c) ** 2) ** 2, 0.0)
    if asymmetric:
        f = np.where(r > 0.0, f, 1.0)
    return f / (s * s)


def _tukey_cost(r: FloatArray, s: FloatArray) -> FloatArray:
    """Tukey biweight rho(z) summed over the last axis (NaN residuals ignored), in units of sigma^2."""
    c = LOSS_CONSTANTS[Loss.TUKEY]
    z2 = np.minimum((r / s) ** 2 / c**2, 1.0)
    rho = (c**2 / 6.0) * (1.0 - (1.0 - z2) ** 3)
    return np.asarray(np.nansum(rho, axis=-1), dtype=np.float64)


def _sub(prob: Problem, rows: npt.NDArray[np.int64], valid: npt.NDArray[np.bool_]) -> Problem:
    d = np.where(valid, prob.d[rows], np.nan)
    s = np.where(valid, prob.sigma[rows], np.nan)
    return Problem(
        prob.anchors, prob.origin, (len(rows),), d, valid, s, prob.dims, prob.height, prob.a, prob.offset
    )


def _gn_cost(sub: Problem, x0: FloatArray | None, max_iter: int, tol: float) -> tuple[FloatArray, FloatArray]:
    """GN on a sub-problem from its LLS (or x0); return positions and chi-square costs (inf if failed)."""
    xl, _ = linear_initial(sub)
    if x0 is not None:
        xl = np.where(np.isfinite(xl).all(axis=1, keepdims=True), xl, x0)
    w = sub.weights()
    x, _, _ = lm_iterate(sub, xl, w, max_iter, tol)
    r = np.where(sub.valid, np.nan_to_num(sub.d) - model_distances(sub, x), 0.0)
    cost = np.einsum("bm,bm->b", w * r, r)
    cost = np.where(np.isfinite(x).all(axis=1), cost, np.inf)
    return x, cost


def _msac_score(res: FloatArray, sigma: FloatArray, c2: float, asymmetric: bool) -> FloatArray:
    """Truncated-quadratic consensus cost ``sum min(z^2, c^2)`` over the present ranges (NaN = absent).

    With ``asymmetric`` a negative residual (a range shorter than predicted, which NLOS cannot cause) is never
    truncated.
    """
    z2 = (res / sigma) ** 2
    cut = np.minimum(z2, c2)
    if asymmetric:
        cut = np.where(res < 0.0, z2, cut)
    return np.asarray(np.nansum(cut, axis=-1), dtype=np.float64)


def _exclude(
    prob: Problem,
    rows: npt.NDArray[np.int64],
    x_full: FloatArray,
    alpha: float,
    asymmetric: bool,
    max_iter: int,
    tol: float,
) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Fault exclusion for the fixes ``rows``: return positions, used masks and whether a subset passed.

    Levels k = 1 .. (n - dims - 1) // 2 ranges left out; at each level every subset is solved (batched) and
    a fix is accepted at the first level where some subset passes the chi-square test; the passing subset
    with the lowest chi-square wins. Fixes that never pass keep the candidate with the lowest
    truncated-quadratic cost over all their ranges.
    """
    dims, m = prob.dims, prob.m
    if m > 10:
        return _exclude_greedy(prob, rows, x_full, alpha, asymmetric, max_iter, tol)
    valid = prob.valid[rows]
    n = valid.sum(axis=1)
    out_x = x_full.copy()
    out_used = valid.copy()
    passed = np.zeros(len(rows), dtype=bool)
    fallback = np.full(len(rows), np.inf)
    # At most half the redundancy may be excluded, and at least dims + 2 ranges stay (2 test dof).
    kmax = np.minimum((n - dims - 1) // 2, n - dims - 2)
    c2 = float(chi2.ppf(1.0 - alpha, 1))
    pending = np.flatnonzero(kmax >= 1)
    for k in range(1, int(kmax.max(initial=0)) + 1):
        pending = pending[kmax[pending] >= k]
        if len(pending) == 0:
            break
        combos = np.array(list(itertools.combinations(range(m), k)), dtype=np.int64)
        drop = np.zeros((len(combos), m), dtype=bool)
        drop[np.arange(len(combos))[:, None], combos] = True
        vsel = valid[pending]
        real = ~(drop[None, :, :] & ~vsel[:, None, :]).any(axis=2)  # (P, C): only drop ranges present
        pi, ci = np.nonzero(real)
        fix = rows[pending[pi]]
        cand_valid = vsel[pi] & ~drop[ci]
        sub = _sub(prob, fix, cand_valid)
        x, cost = _gn_cost(sub, x_full[pending[pi]], max_iter, tol)
        kept = cand_valid.sum(axis=1)
        ok = cost <= _chi2_limit(alpha, kept - dims)
        res_all = np.where(vsel[pi], prob.d[fix] - model_distances(sub, np.nan_to_num(x)), np.nan)
        if asymmetric:  # a left-out range should look NLOS: longer than the subset fix predicts
            left = drop[ci] & vsel[pi]
            ok &= ~(left & (res_all < -3.0 * prob.sigma[fix])).any(axis=1)
        score = np.where(np.isfinite(cost), _msac_score(res_all, prob.sigma[fix], c2, asymmetric), np.inf)
        key = np.where(ok, cost, np.inf)
        # Best passing candidate per fix, else best fallback score (vectorised group-by over pi).
        for values, chosen_ok in ((key, True), (score, False)):
            order = np.lexsort((values, pi))
            first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
            f = pending[pi[first]]
            if chosen_ok:
                take = np.isfinite(values[first])
                passed[f[take]] = True
            else:
                take = ~passed[f] & (values[first] < fallback[f])
                fallback[f[take]] = values[first][take]
            out_x[f[take]] = x[first[take]]
            out_used[f[take]] = cand_valid[first[take]]
        pending = pending[~passed[pending]]
    return out_x, out_used, passed


def _exclude_greedy(
    prob: Problem,
    rows: npt.NDArray[np.int64],
    x_full: FloatArray,
    alpha: float,
    asymmetric: bool,
    max_iter: int,
    tol: float,
) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """M > 10: drop the range with the worst (positive, if asymmetric) residual and re-solve, repeatedly."""
    dims, m = prob.dims, prob.m
    used = prob.valid[rows].copy()
    out_x = x_full.copy()
    passed = np.zeros(len(rows), dtype=bool)
    pending = np.arange(len(rows))
    for _ in range(m - dims - 2):
        pending = pending[used[pending].sum(axis=1) > dims + 2]
        if len(pending) == 0:
            break
        sub = _sub(prob, rows[pending], used[pending])
        r = np.where(used[pending], sub.d - model_distances(sub, np.nan_to_num(out_x[pending])), np.nan)
        r = r / sub.sigma
        worst = np.nanargmax(r if asymmetric else np.abs(r), axis=1)
        used[pending, worst] = False
        sub = _sub(prob, rows[pending], used[pending])
        x, cost = _gn_cost(sub, out_x[pending], max_iter, tol)
        ok = cost <= _chi2_limit(alpha, used[pending].sum(axis=1) - dims)
        out_x[pending] = x
        passed[pending] = ok
        pending = pending[~ok]
    return out_x, used, passed


def solve_robust(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    loss: Loss | str = "auto",
    asymmetric: bool = False,
    alpha: float = DEFAULT_ALPHA,
    exclusion: bool = True,
    x0: npt.ArrayLike | None = None,
    max_iter: int = 20,
    tol: float = 1e-6,
    height: float | None = None,
) -> FixResult:
    """Robust fixes: Gauss-Newton + chi-square fault exclusion (``auto``) or IRLS with a given loss.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        NaN, 0 and negative values are missing.
    sigma : float, array_like or callable sigma(d), m, optional
        Range noise of line-of-sight ranges (default 0.1 m); sets the test and the loss scale.
    loss : {"auto", "huber", "cauchy", "tukey"}
        ``auto``: no loss, Gauss-Newton + fault exclusion. Otherwise IRLS with that loss, followed by fault
        exclusion when ``exclusion`` is True.
    asymmetric : bool
        Down-weight only positive residuals (IRLS), and exclude only ranges that look NLOS (longer than the
        fix predicts; for the greedy exclusion, the largest positive residual).
    alpha : float
        False-alarm rate of the chi-square residual test.
    exclusion : bool
        Run fault detection and exclusion.
    x0 : (3,) or (..., 3), m, optional
        Starting points (default LLS).
    max_iter, tol : int, float
        Iteration limit and step tolerance (m) of each Gauss-Newton / IRLS run.
    height : float, optional
        2-D mode with known height.

    Returns
    -------
    FixResult
        ``used`` shows the ranges kept; fixes whose residual test fails after exclusion are INCONSISTENT.
    """
    _check_iter(max_iter, tol)
    kind = Loss.parse(loss)
    if not 0.0 < alpha < 1.0:
        raise GeometryError(f"alpha must be in (0, 1); got {alpha!r}")
    whole = prepare(anchors, ranges, sigma, height)
    x_all = None if x0 is None else _broadcast_x0(whole, x0)

    def run(prob: Problem, rows: slice) -> FixResult:
        return _robust_chunk(
            prob, None if x_all is None else x_all[rows], kind, asymmetric, alpha, exclusion, max_iter, tol
        )

    return run_chunked_rows(whole, run)


def _robust_chunk(
    prob: Problem,
    x0: FloatArray | None,
    kind: Loss,
    asymmetric: bool,
    alpha: float,
    exclusion: bool,
    max_iter: int,
    tol: float,
) -> FixResult:
    x_start, status = starting_points(prob, x0)
    w = prob.weights()
    if kind is Loss.AUTO:
        x, iters, conv = lm_iterate(prob, x_start, w, max_iter, tol)
    else:
        c_loss, asym = kind, asymmetric

        def wfn(r: FloatArray, s: FloatArray) -> FloatArray:
            return loss_weights(r, s, c_loss, asym)

        x, iters, conv = lm_iterate(prob, x_start, w, max_iter, tol, weight_fn=wfn)
    used = prob.valid & np.isfinite(x).all(axis=1, keepdims=True)
    status = status.copy()
    if exclusion:
        dist = model_distances(prob, np.nan_to_num(x))
        r = np.where(used, prob.d - dist, 0.0)
        t = np.einsum("bm,bm->b", w * r, r)
        dof = used.sum(axis=1) - prob.dims
        fail = np.flatnonzero((dof >= 1) & (t > _chi2_limit(alpha, dof)))
        if len(fail):
            xe, ue, passed = _exclude(prob, fail, x[fail], alpha, asymmetric, max_iter, tol)
            # Fixes no subset explains: IRLS on all their ranges from the most consistent candidate.
            bad = fail[~passed]
            if len(bad):
                sub = _sub(prob, bad, prob.valid[bad])

                def fallback(r: FloatArray, s: FloatArray) -> FloatArray:
                    return loss_weights(r, s, FALLBACK_LOSS, asymmetric)

                xb, _, _ = lm_iterate(sub, xe[~passed], sub.weights(), max_iter, tol, weight_fn=fallback)
                rb = np.abs(sub.d - model_distances(sub, xb)) / sub.sigma
                xe[~passed] = xb
                keep = (
                    rb < LOSS_CONSTANTS[Loss.TUKEY] if FALLBACK_LOSS is Loss.TUKEY else np.ones_like(rb, bool)
                )
                ue[~passed] = prob.valid[bad] & keep
                status[bad] = np.where(status[bad] == FixStatus.OK, FixStatus.INCONSISTENT, status[bad])
            x[fail] = xe
            used[fail] = ue
            conv[fail] = True
    finite = np.asarray(np.isfinite(x).all(axis=1), dtype=bool)
    status[(status == FixStatus.OK) & ~conv & finite] = FixStatus.NOT_CONVERGED
    return finish(
        prob, x, used & finite[:, None], status, f"robust-{kind.value}", iterations=iters, converged=conv
    )
