"""The range bias common to a tag's links, estimated from the residuals of its fixes under a prior.

Every range of a tag carries the tag's own antenna delay and, on average, the anchors' delays: a bias b
shared by all its links. Per fix it is not separable from the position when the ranges are few or the
anchors compact (four anchors: one spare range; a small plate: b looks like a move away from it), but it
is the same in every fix, so a run of fixes measures it when the geometry varies. Linearised about the
fixes (residual ``e = r - |p_hat - a|``, unit vector ``u`` from the anchor to the fix), the ranges of fix
g read ``e_i = u_i . dp_g + b + noise``. Eliminating each fix's own move dp_g leaves, per fix, the
information ``(n_g - c_g^T A_g^+ c_g) / sigma^2`` on b (``A_g = sum u u^T``, ``c_g = sum u``, Huber
weights in every sum): the spare ranges of the fix that a move cannot explain. Summed over the fixes and
added to the prior ``N(prior_mean, prior_sigma^2)``, it gives b's posterior: the data decide it where the
geometry separates it (eight anchors about the tag), the prior where it does not (a 1 m plate, or four
anchors with one spare range). :func:`fit_common_biases` solves it for several tags at once.

Written by hand: it is a small Schur complement over batched 3 x 3 blocks in numpy; a sparse least-squares
library would rebuild the same normal equations with more overhead per call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.ranging.delays import HUBER_C

__all__ = ["CommonBiases", "fit_common_biases"]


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
    n_tags: int,
    *,
    sigma: float,
    prior_mean: float | npt.ArrayLike,
    prior_sigma: float,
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
    n_tags : int
    sigma : float, m
        Range noise.
    prior_mean : float or (K,) float, m
    prior_sigma : float, m
        The prior of each tag's bias.
    iterations : int
        IRLS passes (Huber loss: NLOS ranges read long and must not drag the bias).
    """
    u = np.asarray(direction, dtype=np.float64)
    e = np.asarray(residual, dtype=np.float64)
    fx = np.asarray(fix, dtype=np.int64)
    tg = np.asarray(tag, dtype=np.int64)
    if u.ndim != 2 or not (len(u) == len(e) == len(fx) == len(tg)):
        raise ConfigError(
            "direction (R, D), residual, fix and tag (R,) disagree: "
            f"{u.shape}, {e.shape}, {fx.shape}, {tg.shape}"
        )
    mean = np.broadcast_to(np.asarray(prior_mean, dtype=np.float64), (n_tags,))
    if not (sigma > 0 and prior_sigma > 0 and np.isfinite(mean).all()):
        raise ConfigError(f"sigma and prior_sigma must be positive; got {sigma}, {prior_sigma}")
    if len(tg) and (tg.min() < 0 or tg.max() >= n_tags):
        raise ConfigError(f"tag indices must be in 0..{n_tags - 1}")
    ok = np.isfinite(e) & np.isfinite(u).all(axis=1)
    u, e, fx, tg = u[ok], e[ok], fx[ok], tg[ok]
    groups, g = np.unique(fx, return_inverse=True)
    owner = np.zeros(len(groups), np.int64)
    owner[g] = tg
    d = u.shape[1]
    w = np.ones(len(e))
    prior_info = 1.0 / prior_sigma**2
    bias = mean.copy()
    info = np.full(n_tags, prior_info)
    for _ in range(max(iterations, 1)):
        a = np.zeros((len(groups), d, d))
        c = np.zeros((len(groups), d))
        n = np.bincount(g, weights=w, minlength=len(groups))
        gu = np.zeros((len(groups), d))
        s = np.bincount(g, weights=w * e, minlength=len(groups))
        np.add.at(a, g, w[:, None, None] * u[:, :, None] * u[:, None, :])
        np.add.at(c, g, w[:, None] * u)
        np.add.at(gu, g, (w * e)[:, None] * u)
        ainv = np.linalg.pinv(a, hermitian=True)
        ac = np.einsum("gij,gj->gi", ainv, c)
        # Per fix: what a move of the fix cannot take up, of the ranges' count and of their sum.
        info_g = np.maximum(n - np.einsum("gi,gi->g", c, ac), 0.0) / sigma**2
        score_g = (s - np.einsum("gi,gi->g", ac, gu)) / sigma**2
        info = prior_info + np.bincount(owner, weights=info_g, minlength=n_tags)
        new = (prior_info * mean + np.bincount(owner, weights=score_g, minlength=n_tags)) / info
        move = np.einsum("gij,gj->gi", ainv, gu - c * new[owner][:, None])
        left = (e - np.einsum("ri,ri->r", u, move[g]) - new[tg]) / sigma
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
