"""The range bias common to a tag's links, estimated from the residuals of its fixes under a prior.

Every range of a tag carries the tag's own antenna delay and, on average, the anchors' delays: a bias b
shared by all its links, and each link's own part on top. Linearised about the fixes (residual
``e = r - |p_hat - a|``, unit vector ``u`` from the anchor to the fix), the ranges of fix g read
``e_i = u_i . dp_g + b + b_link(i) + noise``. Eliminating each fix's own move dp_g leaves range i of it
the weight ``q_i = 1 - u_i . A_g^+ c_g`` (``A_g = sum u u^T``, ``c_g = sum u``, Huber weights in every
sum): the part of the range a move of the fix cannot take up. Summed over a link's ranges, ``q`` and
``q e`` give that link's estimate of ``b + b_link`` and its variance; the links' estimates are then
combined as a random-effects mean (each link's own part N(0, link_sigma²), or the links' measured spread
when wider), with the prior ``N(prior_mean, prior_sigma²)``. So the data decide b where the geometry
separates it from the position (eight anchors about the tag), the prior where it does not, and no run is
long enough to know b better than the links' own parts allow (at best link_sigma / sqrt(links)).

A fix whose ranges barely separate a bias from a move (``sum q / n`` under ``min_separation``) says
nothing: four coplanar anchors on a rectangle obey ``r1² + r3² = r2² + r4²`` wherever the tag is, so a
common bias shows only through ``r1 + r3 - r2 - r4``, and far from nearly collinear anchors it looks like
a move away from them. Their tiny per-fix information, summed over a run, would add up to a confident
answer that the model's second-order terms, not the ranges, decide.

Written by hand: it is a small Schur complement over batched 3 x 3 blocks in numpy and a weighted mean
per link; a sparse least-squares library would rebuild the same normal equations with more overhead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.ranging.delays import HUBER_C

__all__ = ["MIN_SEPARATION", "CommonBiases", "fit_common_biases"]

#: The least share of a fix's range weight left once its own move is taken out, for its ranges to speak of
#: the bias (see the module notes). Eight anchors about a tag leave 0.6-0.9 of it, four at two heights about
#: it 0.6-1; four coplanar ones on a rectangle leave under 0.002, four near a line 0.01-0.04 (the layouts of
#: ``benchmarks/bench_honesty.py``). A tenth lies an order of magnitude from both.
MIN_SEPARATION = 0.1


@dataclass(frozen=True, slots=True)
class CommonBiases:
    """The common biases of several tags.

    Attributes
    ----------
    bias : (K,) float64, m
        Each tag's posterior mean bias (the prior mean where no range speaks of it).
    sigma : (K,) float64, m
        Its posterior standard deviation (at most the prior's).
    data_share : (K,) float64
        The share of the posterior information that the ranges give (0: the prior alone; 1: the data).
    n_ranges : (K,) int64
        Finite residuals of each tag.
    """

    bias: FloatArray
    sigma: FloatArray
    data_share: FloatArray
    n_ranges: npt.NDArray[np.int64]


def fit_common_biases(
    direction: npt.ArrayLike,
    residual: npt.ArrayLike,
    fix: npt.ArrayLike,
    tag: npt.ArrayLike,
    link: npt.ArrayLike,
    n_tags: int,
    *,
    sigma: float,
    prior_mean: float | npt.ArrayLike,
    prior_sigma: float,
    link_sigma: float,
    min_separation: float = MIN_SEPARATION,
    iterations: int = 10,
) -> CommonBiases:
    """Robust posterior of one bias per tag from the residuals of its ranges about its fixes.

    Parameters
    ----------
    direction : (R, D) float
        Unit vector from each range's anchor to its fix (D = 3; 2 with the height known: its horizontal
        part).
    residual : (R,) float, m
        Range minus the distance from its fix to its anchor; NaN rows are left out.
    fix : (R,) int
        The fix each range belongs to (any ids; a fix belongs to one tag).
    tag : (R,) int
        Each range's tag, in 0 .. n_tags - 1.
    link : (R,) int
        Each range's link (any ids; a link belongs to one tag).
    n_tags : int
    sigma : float, m
        Range noise.
    prior_mean : float or (K,) float, m
    prior_sigma : float, m
        The prior of each tag's bias.
    link_sigma : float, m
        The prior spread of each link's own part about its tag's bias.
    min_separation : float
        The least share of its ranges' weight a fix keeps once its move is taken out, for it to speak.
    iterations : int
        IRLS passes (Huber loss: NLOS ranges read long and must not drag the bias).
    """
    u = np.asarray(direction, dtype=np.float64)
    e = np.asarray(residual, dtype=np.float64)
    fx = np.asarray(fix, dtype=np.int64)
    tg = np.asarray(tag, dtype=np.int64)
    lk = np.asarray(link, dtype=np.int64)
    if u.ndim != 2 or not (len(u) == len(e) == len(fx) == len(tg) == len(lk)):
        raise ConfigError(
            "direction (R, D), residual, fix, tag and link (R,) disagree: "
            f"{u.shape}, {e.shape}, {fx.shape}, {tg.shape}, {lk.shape}"
        )
    mean = np.broadcast_to(np.asarray(prior_mean, dtype=np.float64), (n_tags,))
    if not (sigma > 0 and prior_sigma > 0 and link_sigma >= 0 and np.isfinite(mean).all()):
        raise ConfigError(
            f"sigma and prior_sigma must be positive and link_sigma 0 or more; got {sigma}, {prior_sigma}, "
            f"{link_sigma}"
        )
    if len(tg) and (tg.min() < 0 or tg.max() >= n_tags):
        raise ConfigError(f"tag indices must be in 0..{n_tags - 1}")
    ok = np.isfinite(e) & np.isfinite(u).all(axis=1)
    u, e, fx, tg, lk = u[ok], e[ok], fx[ok], tg[ok], lk[ok]
    groups, g = np.unique(fx, return_inverse=True)
    links, li = np.unique(lk, return_inverse=True)
    link_tag = np.zeros(len(links), np.int64)
    link_tag[li] = tg
    d = u.shape[1]
    w = np.ones(len(e))
    prior_info = 1.0 / prior_sigma**2
    bias = mean.copy()
    info = np.full(n_tags, prior_info)
    for _ in range(max(iterations, 1)):
        a = np.zeros((len(groups), d, d))
        c = np.zeros((len(groups), d))
        np.add.at(a, g, w[:, None, None] * u[:, :, None] * u[:, None, :])
        np.add.at(c, g, w[:, None] * u)
        ac = np.einsum("gij,gj->gi", np.linalg.pinv(a, hermitian=True), c)
        q = w * (1.0 - np.einsum("ri,ri->r", u, ac[g]))  # what a move of the fix cannot take up
        kept = np.bincount(g, weights=q, minlength=len(groups))
        n = np.bincount(g, weights=w, minlength=len(groups))
        q = np.where(kept[g] >= min_separation * n[g], q, 0.0)
        # Each link's estimate of its tag's bias plus its own part, and that estimate's variance.
        info_l = np.bincount(li, weights=q, minlength=len(links)) / sigma**2
        has = info_l > 0
        beta = np.where(has, np.bincount(li, weights=q * e, minlength=len(links)) / sigma**2, 0.0)
        beta = np.divide(beta, info_l, out=np.zeros(len(links)), where=has)
        var_l = np.divide(1.0, info_l, out=np.full(len(links), np.inf), where=has)
        spread = np.maximum(link_sigma**2, _link_spread(beta, var_l, link_tag, n_tags)[link_tag])
        omega = np.where(has, 1.0 / (var_l + spread), 0.0)
        info = prior_info + np.bincount(link_tag, weights=omega, minlength=n_tags)
        new = (prior_info * mean + np.bincount(link_tag, weights=omega * beta, minlength=n_tags)) / info
        # Huber weights about each link's own level: a link's steady part is not an outlier.
        level = np.where(has, beta, new[link_tag])
        move = _moves(u, e - level[li], w, g, len(groups), d)
        left = (e - np.einsum("ri,ri->r", u, move[g]) - level[li]) / sigma
        w = np.where(np.abs(left) > HUBER_C, HUBER_C / np.maximum(np.abs(left), 1e-12), 1.0)
        converged = np.max(np.abs(new - bias), initial=0.0) < 1e-6
        bias = new
        if converged:
            break
    return CommonBiases(
        bias,
        1.0 / np.sqrt(info),
        1.0 - prior_info / info,
        np.bincount(tg, minlength=n_tags).astype(np.int64),
    )


def _moves(
    u: FloatArray, e: FloatArray, w: FloatArray, g: npt.NDArray[np.int64], n_g: int, d: int
) -> FloatArray:
    """Each fix's weighted least-squares move that explains the residuals ``e`` of its ranges."""
    a = np.zeros((n_g, d, d))
    b = np.zeros((n_g, d))
    np.add.at(a, g, w[:, None, None] * u[:, :, None] * u[:, None, :])
    np.add.at(b, g, (w * e)[:, None] * u)
    out: FloatArray = np.einsum("gij,gj->gi", np.linalg.pinv(a, hermitian=True), b)
    return out


def _link_spread(beta: FloatArray, var: FloatArray, owner: npt.NDArray[np.int64], n_tags: int) -> FloatArray:
    """Per tag, the variance of its links' own parts measured from their estimates' scatter (the
    DerSimonian-Laird moment estimate; 0 when the scatter is what the estimates' variances explain)."""
    finite = np.isfinite(var) & (var > 0)
    wt = np.where(finite, 1.0 / np.where(finite, var, 1.0), 0.0)
    sw = np.bincount(owner, weights=wt, minlength=n_tags)
    sw2 = np.bincount(owner, weights=wt**2, minlength=n_tags)
    m = np.bincount(owner, weights=wt * beta, minlength=n_tags) / np.maximum(sw, 1e-300)
    qstat = np.bincount(owner, weights=wt * (beta - m[owner]) ** 2, minlength=n_tags)
    k = np.bincount(owner, weights=finite.astype(float), minlength=n_tags)
    denom = sw - sw2 / np.maximum(sw, 1e-300)
    out: FloatArray = np.where(
        (k > 1) & (denom > 0), np.maximum(qstat - (k - 1), 0.0) / np.where(denom > 0, denom, 1.0), 0.0
    )
    return out
