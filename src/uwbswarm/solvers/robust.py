"""Robust range positioning: M-estimation (IRLS) and likelihood-scored fault exclusion.

NLOS propagation makes a range longer than the line of sight (positive residual ``r = d - |x - a|``), and a
stale or glitched range can be wrong either way. Two tools:

* IRLS with a loss rho on the normalised residual ``z = r / sigma``; the weights are ``psi(z) / z / sigma^2``
  (Huber, Cauchy or Tukey; the textbook constants 1.345, 2.385 and 4.685 give 95 % efficiency on Gaussian
  noise). ``asymmetric=True`` down-weights only positive residuals (NLOS-shaped errors).
* Fault exclusion as a choice between hypotheses "these k ranges are faulty" (k = 0, 1, ... kmax). For
  M <= 10 every subset with k ranges left out is solved by Gauss-Newton and scored

      S = T_kept + k * penalty + sum_{j left out} -2 ln Phi(r_j / sigma_j)        (the last term: nlos_prior)

  with ``T_kept = sum z_i^2`` over the kept ranges at the subset's fix and ``r_j`` the left-out range's
  residual at that fix. S is -2 ln of the likelihood of the ranges under the hypothesis: kept ranges are
  Gaussian; a left-out range carries an unknown bias ``b >= 0`` of flat prior, whose integral leaves
  ``Phi(r_j / sigma_j)`` (so leaving out a range that is *shorter* than the subset fix predicts costs about
  ``z_j^2``, as if it were kept: NLOS cannot shorten a range); the constant part of that likelihood and the
  prior odds of a fault go into ``penalty``. The lowest S wins. Without the one-sided term, k = 1 is Baarda's
  data snooping: leaving range i out lowers T by its normalised residual squared ``w_i^2 = r_i^2 /
  (sigma_i^2 (1 - h_ii))``, and the default penalty 10.83 = 3.29^2 is his critical value for alpha_0 = 0.1 %.
  At most half the redundancy ``(n - dims - 1) // 2`` may be left out (a minority of faults can be
  identified, a majority cannot) and at least ``dims + 2`` ranges stay. For larger M the range with the
  worst (positive, with nlos_prior) residual is dropped one at a time until the chi-square test passes.
* The chosen fix is then checked by the chi-square test ``T_kept <= chi2_{1-alpha}(n_kept - dims)``. If it
  fails (heavier or wider errors than sigma says, as in the Zhang flights), the candidate with the lowest
  truncated-quadratic cost ``sum min(z^2, c^2)`` over *all* ranges (``c^2`` the chi-square(1) quantile at
  ``alpha``) starts a Cauchy IRLS on all ranges (:data:`FALLBACK_LOSS`: smooth, bounded influence, no hard
  cut that a misjudged sigma would misplace) and the fix is marked INCONSISTENT.

``loss="auto"`` (the default of :func:`uwbswarm.solvers.solve`) is Gauss-Newton on all ranges, then the
exclusion above. Only a fix with ``T > penalty`` can prefer a subset (every subset scores at least
``penalty``), so the exclusion runs on those fixes only (5.5 % of clean 8-anchor fixes) and the others are
exactly the Gauss-Newton fix.

How the constants were chosen (seeded Monte Carlo, 20,000 fixes per cell, as in section 2 of
``benchmarks/bench_solvers_accuracy.py``: the two Zhang anchor boxes, sigma 0.1 m, k anchors biased by
U(0.3, 1.5) m; RMSE / CRLB of the LOS subset for k = 1, 2 and RMSE loss against Gauss-Newton for k = 0;
outdoor / indoor):

=============================  ===============  ===============  ===============
setting                        k = 0            k = 1            k = 2
=============================  ===============  ===============  ===============
penalty 9.0                    +1.15 / +1.35 %  1.119 / 1.149    1.685 / 1.729
penalty 10.83, alpha 0.1 %     +0.42 / +0.58 %  1.136 / 1.166    1.728 / 1.792
penalty 12.0                   +0.21 / +0.37 %  1.150 / 1.180    1.758 / 1.823
10.83 without nlos_prior       +1.05 / +1.11 %  1.163 / 1.196    2.142 / 2.269
10.83 with alpha 1 %           +0.55 / +0.69 %  1.136 / 1.170    1.754 / 1.819
previous: chi2 test at 1 %     +1.31 / +1.41 %  1.185 / 1.219    2.118 / 2.277
=============================  ===============  ===============  ===============

The figures move slowly with the penalty, so Baarda's textbook value is kept rather than a fitted one.
``alpha`` = 0.1 % (:data:`DEFAULT_ALPHA`) beat 1 % on all six figures (a clean fix that fails a 1 % test
is better served by its Gauss-Newton fix than by the fallback) and puts the test at the penalty's level.
The one-sided term is what brings k = 2 under 2x: without it 2.7 % of the k = 2 fixes leave out two good
anchors (0.8-0.9 % with it), and in two thirds of those a left-out range is more than 3 sigma *shorter*
than the chosen fix predicts, which no NLOS bias can explain.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri, log_ndtr

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError
from uwbswarm.geometry import SigmaLike
from uwbswarm.solvers._elementwise import as3, finite_rows, row_counts
from uwbswarm.solvers._exclusion import round_kernel
from uwbswarm.solvers._kernels import CAUCHY, HUBER, TUKEY, irls_kernel, leverage_kernel
from uwbswarm.solvers.gauss_newton import (
    LAMBDA_MAX,
    LAMBDA_START,
    _broadcast_x0,
    _check_iter,
    lm_iterate_cost,
    run_chunked_rows,
    settled,
    starting_points,
)
from uwbswarm.solvers.linear import linear_initial, pattern_table
from uwbswarm.solvers.loss import LOSS_CONSTANTS, ROBUST_LOSSES, Loss, irls_weights
from uwbswarm.solvers.result import (
    FixResult,
    FixStatus,
    Problem,
    finish,
    model_distances,
    prepare,
)

__all__ = ["LOSS_CONSTANTS", "Loss", "loss_weights", "solve_robust"]


#: Loss of the IRLS fallback for fixes that no range subset explains.
FALLBACK_LOSS = Loss.CAUCHY

#: False-alarm rate of the chi-square test on the chosen fix (0.1 % of clean fixes get the fallback);
#: chosen by simulation (see the module docstring), at the level of Baarda's alpha_0.
DEFAULT_ALPHA = 0.001

#: FixStatus.OK as a plain int (an array compares with it ~3 us faster than with the IntEnum member).
_OK = int(FixStatus.OK)
_AMBIGUOUS = int(FixStatus.AMBIGUOUS)

#: Cost of declaring one range faulty, in chi-square units: chi2(1) at 1 - 1e-3 = 10.83, Baarda's
#: data-snooping critical value 3.29^2 (alpha_0 = 0.1 %). Leaving range i out lowers T by about its
#: normalised residual squared w_i^2 = r_i^2 / (sigma_i^2 (1 - h_ii)), so a range is excluded only if its
#: w-test rejects at alpha_0 (and its left-out residual looks NLOS).
EXCLUSION_PENALTY = float(chdtri(1, 1e-3))

#: A single range is tried as the fault only if its w-test statistic squared exceeds this fraction of the
#: penalty: the linearised drop of T is w_i^2, so a range with w_i^2 well below the penalty cannot win; the
#: half leaves a margin far above the curvature term (order sigma / distance, a few per cent here).
PRUNE_FRACTION = 0.5

#: A likely single fault (see PRUNE_FRACTION) other than the fix's likeliest is tried only if its linearised
#: score ``T - w_i^2 + penalty`` is below the best score found plus this fraction of the penalty: the same
#: margin for the curvature term. With one NLOS range its bias raises the other ranges' w_i^2 too (3.3
#: likely ranges per fix under U(0.3, 1.5) m at 8 anchors); this leaves about one. Accuracy unchanged
#: (benchmarks/bench_solvers_accuracy.py); tests/solvers/test_robust_accuracy.py compares with no pruning.
SCORE_MARGIN = 0.5

#: The staged trial (the likeliest fault, then the near ones; see SCORE_MARGIN) is used when it spares more
#: than this many candidates (likely ranges beyond one per fix): each extra round costs about 0.05 ms of
#: array set-up and a candidate about 1 us (its LLS start, GN and scores; 8 anchors, 2,000 NLOS fixes).
#: Measured over 25-400 at 10-20,000 NLOS fixes: no setting in that range beat another beyond the noise;
#: trying all likely ranges at once was 1.5x slower from 300 fixes.
STAGED_FROM = 200


@functools.lru_cache(maxsize=64)
def _chi2_table(alpha: float, max_dof: int) -> FloatArray:
    """``chi2.ppf(1 - alpha, k)`` for k = 0 .. max_dof (k = 0 maps to the k = 1 value).

    ``scipy.special.chdtri`` is that quantile (and spares importing scipy.stats, ~0.7 s)."""
    k = np.maximum(np.arange(max_dof + 1), 1)
    return np.asarray(chdtri(k, alpha), dtype=np.float64)


def _chi2_limit(alpha: float, dof: npt.NDArray[np.int64]) -> FloatArray:
    """Chi-square test limits per fix by table lookup (scipy's ppf costs ~1 us per element)."""
    d = np.maximum(dof, 0)  # (np.clip costs 5x more on the few fixes of a small batch)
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
    kind = Loss.parse(loss, among=ROBUST_LOSSES)
    if kind is Loss.AUTO:
        kind = Loss.TUKEY
    r = np.asarray(residuals, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    f = irls_weights(np.abs(r / s), kind, LOSS_CONSTANTS[kind])
    if asymmetric:
        f = np.where(r > 0.0, f, 1.0)
    return f / (s * s)


#: The compiled loop's code of each M-estimator (``auto`` weights as Tukey, as in :func:`loss_weights`).
_LOSS_CODES = {Loss.HUBER: HUBER, Loss.CAUCHY: CAUCHY, Loss.TUKEY: TUKEY, Loss.AUTO: TUKEY}


def _irls(
    prob: Problem, x0: FloatArray, loss: Loss, asymmetric: bool, max_iter: int, tol: float
) -> tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """IRLS with :func:`loss_weights` on the usable ranges (``lm_iterate`` with that ``weight_fn``, compiled).

    Parameters
    ----------
    x0 : (B, dims) internal starting points (NaN rows are left alone)

    Returns
    -------
    x : (B, dims), iterations : (B,) int64, converged : (B,) bool
    """
    kind = Loss.TUKEY if loss is Loss.AUTO else loss
    x = as3(x0)
    if x is x0:
        x = x0.copy()  # the loop works in place
    b = x.shape[0]
    iters, conv, w = np.empty(b, dtype=np.int64), np.empty(b, dtype=bool), np.empty((b, prob.m))
    irls_kernel(
        *(prob.at, prob.offset, prob.dims, prob.d, prob.sigma, prob.valid, x, max_iter, tol),
        *(LAMBDA_START, LAMBDA_MAX, _LOSS_CODES[kind], LOSS_CONSTANTS[kind], asymmetric, w, iters, conv),
    )
    return x[:, : prob.dims], iters, conv


@dataclass(frozen=True, slots=True)
class _Options:
    """The settings of one :func:`solve_robust` call, as its chunks see them."""

    kind: Loss
    asymmetric: bool
    alpha: float
    exclusion: bool
    max_iter: int
    tol: float
    nlos_prior: bool
    penalty: float


def _sub(prob: Problem, rows: npt.NDArray[np.int64], valid: npt.NDArray[np.bool_]) -> Problem:
    d = np.where(valid, prob.d[rows], np.nan)
    if prob.sigma.size and prob.sigma.strides == (0, 0):  # a scalar sigma stays a zero-stride view
        s = np.broadcast_to(prob.sigma.flat[0], d.shape)
    else:
        s = np.where(valid, prob.sigma[rows], np.nan)
    return Problem(
        prob.anchors, prob.origin, (len(rows),), d, valid, s, prob.dims, prob.height, prob.a, prob.offset
    )


def _gn_cost(sub: Problem, x0: FloatArray, max_iter: int, tol: float) -> tuple[FloatArray, FloatArray]:
    """GN on a sub-problem from its LLS (or x0 (B, dims) where that fails); return positions and chi-square
    costs (inf if failed)."""
    xl, _ = linear_initial(sub)
    start = np.where(finite_rows(xl)[:, None], xl, x0)
    x, _, _, cost = lm_iterate_cost(sub, start, sub.weights(), max_iter, tol)
    cost[~finite_rows(x)] = np.inf
    return x, cost


def _normalised_residuals_sq(
    at: FloatArray, offset: FloatArray, d: FloatArray, w: FloatArray, x: FloatArray
) -> FloatArray:
    """Baarda's w-test statistics squared, ``w_i^2 = r_i^2 / (sigma_i^2 (1 - h_ii))``, at the fixes x.

    ``h_ii = u_i^T (J^T W J)^{-1} u_i / sigma_i^2`` is the leverage of range i. For a linear model
    ``w_i^2`` is exactly the drop of T when range i is left out (the residual of a left-out range grows to
    ``r_i / (1 - h_ii)``); the range model's curvature changes it by a term of order sigma / distance.

    Parameters
    ----------
    at, offset : the problem's anchors as the kernels see them (``Problem.at``, ``Problem.offset``)
    d, w : (B, M) ranges and weights ``1 / sigma^2`` (0 where absent)
    x : (B, 3) internal unknowns (z 0 in 2-D mode)

    Returns
    -------
    (B, M) float64; NaN where a range is absent, inf for a range with leverage 1 (its residual is 0 and
    the others cannot check it).
    """
    out = np.empty(d.shape)
    leverage_kernel(at, offset, d, w, x, out)
    return out


def _left_out_cost(res: FloatArray, sigma: FloatArray, left: npt.NDArray[np.bool_]) -> FloatArray:
    """One-sided NLOS cost ``sum -2 ln Phi(r_j / sigma_j)`` of the left-out ranges j (per candidate).

    A left-out range is modelled as ``d_j = |x - a_j| + b_j + noise`` with an unknown bias ``b_j >= 0`` of
    flat prior; integrating b_j out leaves the likelihood ``Phi(r_j / sigma_j)`` (up to a constant that
    :data:`EXCLUSION_PENALTY` carries): about 1 for a range clearly longer than the subset fix predicts,
    ``exp(-z^2 / 2)`` for one clearly shorter (which NLOS cannot cause).
    """
    rows, cols = np.nonzero(left)  # only the k left-out ranges of each candidate
    terms = -2.0 * log_ndtr(res[rows, cols] / sigma[rows, cols])
    return np.asarray(np.bincount(rows, weights=terms, minlength=res.shape[0]), dtype=np.float64)


@functools.lru_cache(maxsize=64)
def _drop_columns(m: int, k: int) -> FloatArray:
    """(M, C) float transpose of :func:`_drop_masks` (for a matrix product with a (P, M) mask)."""
    cols = np.ascontiguousarray(_drop_masks(m, k).T, dtype=np.float64)
    cols.flags.writeable = False
    return cols


@functools.lru_cache(maxsize=64)
def _drop_masks(m: int, k: int) -> npt.NDArray[np.bool_]:
    """(C, M) masks of the ranges each k-subset of M leaves out (read-only, shared)."""
    combos = np.array(list(itertools.combinations(range(m), k)), dtype=np.int64).reshape(-1, k)
    drop = np.zeros((len(combos), m), dtype=bool)
    drop[np.arange(len(combos))[:, None], combos] = True
    drop.flags.writeable = False
    return drop


def _exclude(
    prob: Problem,
    rows: npt.NDArray[np.int64],
    x_full: FloatArray,
    t_full: FloatArray,
    o: _Options,
) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Fault exclusion for the fixes ``rows``: return positions, used masks and whether the choice passed.

    Candidates are the subsets with k = 1 .. kmax ranges left out, solved in a compiled round per level,
    scored ``S = T_kept + k * penalty`` plus, with ``nlos_prior``, the one-sided cost of the left-out ranges;
    the full set scores its own ``T``. The lowest S wins; if it fails the chi-square test the fix keeps the
    candidate with the lowest truncated-quadratic cost over all its ranges instead (the fallback's start)
    and ``passed`` is False. Work is pruned without changing the choice (up to the range model's curvature):
    level k runs only for fixes whose best S exceeds ``k * penalty`` or that do not pass yet, and at level 1
    a range whose w-test statistic squared is below ``PRUNE_FRACTION * penalty``, or whose linearised score
    is more than ``SCORE_MARGIN * penalty`` above the best found, is tried only if no candidate of the fix
    passes.
    """
    dims, m = prob.dims, prob.m
    if m > 10:
        return _exclude_greedy(prob, rows, x_full, t_full, o)
    valid = prob.valid[rows]
    n = row_counts(valid)
    d, w, x3 = prob.d[rows], prob.weights()[rows], as3(x_full)
    fixes = (d, w, np.ascontiguousarray(prob.sigma[rows]), valid, x3)
    best_x, cons_x = x_full.copy(), x_full.copy()
    best_used, cons_used = valid.copy(), valid.copy()
    passed = t_full <= _chi2_limit(o.alpha, n - dims)  # whether the best-scored candidate passes the test
    best = t_full.copy()
    consensus = np.full(len(rows), np.inf)
    limits = _chi2_table(o.alpha, m)
    c2 = float(limits[1])
    # At most half the redundancy may be excluded, and at least dims + 2 ranges stay (2 test dof).
    kmax = np.minimum((n - dims - 1) // 2, n - dims - 2)

    def attempt(k: int, pending: npt.NDArray[np.int64], allowed: npt.NDArray[np.bool_] | None) -> None:
        if len(pending) == 0:
            return
        vsel = valid[pending]
        # (P, C): only drop ranges present, i.e. all k of them (a matrix product: 10-20x faster than a
        # (P, C, M) reduction at 2,000 fixes).
        real = vsel @ _drop_columns(m, k) == k
        if allowed is not None:
            real &= allowed
        pi, ci = np.nonzero(real)
        if len(pi) == 0:
            return
        first = np.flatnonzero(np.append(True, pi[1:] != pi[:-1]))  # each fix's first candidate
        drop = _drop_masks(m, k)
        cand_valid = vsel[pi] & ~drop[ci]
        table, pattern = pattern_table(prob, cand_valid)
        start = np.full((len(pi), 3), np.nan)
        amb = table.status[pattern] == _AMBIGUOUS
        if amb.any():  # the coplanar LLS picks a side by a square root, outside the compiled map
            start[amb] = as3(linear_initial(_sub(prob, rows[pending[pi[amb]]], cand_valid[amb]))[0])
        round_kernel(
            *(prob.at, prob.offset, dims, first, fixes),
            (pending[pi], ci, drop, pattern, start),
            (table.lw, table.qw, table.lo, table.status, _OK),
            (k, o.penalty, o.nlos_prior, o.asymmetric, c2, limits),
            (o.max_iter, o.tol, LAMBDA_START, LAMBDA_MAX),
            (best, best_x, best_used, passed),
            (consensus, cons_x, cons_used),
        )

    for k in range(1, int(kmax.max(initial=0)) + 1):
        pending = np.flatnonzero((kmax >= k) & ((best > k * o.penalty) | ~passed))
        if k == 1 and o.kind is Loss.AUTO:
            # w_i^2 is the linearised drop of T (valid at the LS fix only): try the likely faults first.
            w2 = _normalised_residuals_sq(prob.at, prob.offset, d[pending], w[pending], x3[pending])
            likely = w2 > PRUNE_FRACTION * o.penalty
            # The likeliest fault of each fix first; then the other likely ones whose linearised score
            # T - w_i^2 + penalty (the one-sided term only adds) comes within SCORE_MARGIN of the best score
            # found; then, for fixes that pass no test yet, every range not tried. The staging saves work
            # only when it spares more candidates than one more round's fixed cost (STAGED_FROM): a small
            # batch tries its likely ranges at once (both ways chose alike on 60,000 simulated fixes with
            # 0-2 NLOS ranges, and on 79,996 of 80,000 with missing ranges too, 3 of the 4 others better;
            # tests/solvers/test_robust_accuracy.py compares both with no pruning).
            tried = likely
            if np.count_nonzero(likely) - len(pending) > STAGED_FROM:
                w2_known = np.where(np.isnan(w2), -np.inf, w2)
                tried = likely & (w2_known == w2_known.max(axis=1, initial=-np.inf)[:, None])
                attempt(1, pending, tried)
                limit = best[pending, None] + SCORE_MARGIN * o.penalty
                rest = likely & ~tried & (t_full[pending, None] - w2_known + o.penalty < limit)
                tried = tried | rest
                attempt(1, pending, rest)
            else:
                attempt(1, pending, likely)
            again = ~passed[pending]
            attempt(1, pending[again], ~tried[again])
        else:
            attempt(k, pending, None)
    out_x = np.where(passed[:, None], best_x, cons_x)
    out_used = np.where(passed[:, None], best_used, cons_used)
    return out_x, out_used, passed


def _exclude_greedy(
    prob: Problem, rows: npt.NDArray[np.int64], x_full: FloatArray, t_full: FloatArray, o: _Options
) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """M > 10: the subset search of :func:`_exclude`, greedily: at level k the range with the worst
    (positive, with nlos_prior or asymmetric) normalised residual of the current choice is left out, and the
    smaller set replaces the choice only if it scores lower (the same ``S`` as the exhaustive search); a fix
    goes on to level k + 1 only after an improvement, while its score exceeds ``(k + 1) * penalty`` or it
    fails the chi-square test. Same limits on k as there."""
    dims = prob.dims
    valid = prob.valid[rows]
    n = row_counts(valid)
    kmax = np.minimum((n - dims - 1) // 2, n - dims - 2)
    used, out_x, score = valid.copy(), x_full.copy(), t_full.copy()
    passed = t_full <= _chi2_limit(o.alpha, n - dims)
    one_sided = o.nlos_prior or o.asymmetric
    pending = np.arange(len(rows))
    for k in range(1, int(kmax.max(initial=0)) + 1):
        pending = pending[(kmax[pending] >= k) & ((score[pending] > k * o.penalty) | ~passed[pending])]
        if len(pending) == 0:
            break
        fix = rows[pending]
        sub = _sub(prob, fix, used[pending])
        z = (
            np.where(used[pending], sub.d - model_distances(sub, np.nan_to_num(out_x[pending])), np.nan)
            / sub.sigma
        )
        worst = np.nanargmax(z if one_sided else np.abs(z), axis=1)
        trial = used[pending].copy()
        trial[np.arange(len(pending)), worst] = False
        sub = _sub(prob, fix, trial)
        x, cost = _gn_cost(sub, out_x[pending], o.max_iter, o.tol)
        s = cost + k * o.penalty
        if o.nlos_prior:
            res_all = np.where(valid[pending], prob.d[fix] - model_distances(sub, np.nan_to_num(x)), np.nan)
            s = s + _left_out_cost(res_all, prob.sigma[fix], valid[pending] & ~trial)
        better = s < score[pending]
        take = pending[better]
        used[take], out_x[take], score[take] = trial[better], x[better], s[better]
        passed[take] = cost[better] <= _chi2_limit(o.alpha, row_counts(trial[better]) - dims)
        pending = take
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
    nlos_prior: bool = True,
    penalty: float = EXCLUSION_PENALTY,
) -> FixResult:
    """Robust fixes: Gauss-Newton + fault exclusion (``auto``) or IRLS with a given loss.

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
        Down-weight only positive residuals in the IRLS (the chosen loss and the fallback), and never
        truncate a negative residual in the fallback's consensus score.
    alpha : float
        False-alarm rate of the chi-square residual test (which subsets count as consistent).
    exclusion : bool
        Run fault detection and exclusion.
    x0 : (3,) or (..., 3), m, optional
        Starting points (default LLS).
    max_iter, tol : int, float
        Iteration limit and step tolerance (m) of each Gauss-Newton / IRLS run.
    height : float, optional
        2-D mode with known height.
    nlos_prior : bool
        Score each left-out range by its one-sided NLOS likelihood (a left-out range should be longer than
        the subset fix predicts); with False left-out ranges are unconstrained (faults of either sign).
        For M > 10 (greedy exclusion): drop the largest positive residual rather than the largest one.
    penalty : float
        Cost (in chi-square units) of declaring one range faulty; a fix whose full-set ``T`` is at most
        ``penalty`` keeps all its ranges. Must be positive.

    Returns
    -------
    FixResult
        ``used`` shows the ranges kept; fixes whose residual test fails after exclusion are INCONSISTENT.
    """
    _check_iter(max_iter, tol)
    kind = Loss.parse(loss, among=ROBUST_LOSSES)
    if not 0.0 < alpha < 1.0:
        raise GeometryError(f"alpha must be in (0, 1); got {alpha!r}")
    if not (np.isfinite(penalty) and penalty > 0.0):
        raise GeometryError(f"penalty must be a positive finite chi-square value; got {penalty!r}")
    whole = prepare(anchors, ranges, sigma, height)
    x_all = None if x0 is None else _broadcast_x0(whole, x0)
    opts = _Options(kind, asymmetric, alpha, exclusion, max_iter, tol, nlos_prior, float(penalty))

    def run(prob: Problem, rows: slice) -> FixResult:
        return _robust_chunk(prob, None if x_all is None else x_all[rows], opts)

    return run_chunked_rows(whole, run)


def _robust_chunk(prob: Problem, x0: FloatArray | None, o: _Options) -> FixResult:
    x_start, status = starting_points(prob, x0)
    w = prob.weights()
    t: FloatArray | None = None  # chi-square of the full-set fix
    if o.kind is Loss.AUTO:
        x, iters, conv, t = lm_iterate_cost(prob, x_start, w, o.max_iter, o.tol)
    else:
        x, iters, conv = _irls(prob, x_start, o.kind, o.asymmetric, o.max_iter, o.tol)
    finite = finite_rows(x)
    used = prob.valid & finite[:, None]
    status = status.copy()
    if o.exclusion:
        if t is None:  # IRLS: the test uses the plain weights
            r = np.where(used, prob.d - model_distances(prob, np.nan_to_num(x)), 0.0)
            t = np.einsum("bm,bm->b", w * r, r)
        dof = row_counts(prob.valid) - prob.dims
        # Only a fix whose T exceeds the penalty can prefer a subset; one failing the test needs the fallback.
        fail = np.flatnonzero((dof >= 1) & ((t > o.penalty) | (t > _chi2_limit(o.alpha, dof))))
        if len(fail):
            xe, ue, passed = _exclude(prob, fail, x[fail], t[fail], o)
            # Fixes no subset explains: IRLS on all their ranges from the most consistent candidate.
            bad = fail[~passed]
            if len(bad):
                sub = _sub(prob, bad, prob.valid[bad])
                xb, _, _ = _irls(sub, xe[~passed], FALLBACK_LOSS, o.asymmetric, o.max_iter, o.tol)
                xe[~passed] = xb
                ue[~passed] = prob.valid[bad]
                status[bad] = np.where(status[bad] == _OK, FixStatus.INCONSISTENT, status[bad])
            x[fail] = xe
            used[fail] = ue
            conv[fail] = True
    finite = finite_rows(x)
    if o.kind is Loss.AUTO:  # least squares: its cost is the one the decrement measures (not an IRLS loss)
        conv = settled(prob, x, np.where(used, w, 0.0), conv)
    status[(status == _OK) & ~conv & finite] = FixStatus.NOT_CONVERGED
    return finish(
        prob, x, used & finite[:, None], status, f"robust-{o.kind.value}", iterations=iters, converged=conv
    )
