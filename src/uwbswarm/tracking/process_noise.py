"""Each tag's process noise from its own ranges: the innovation likelihood over a grid of q.

The constant-velocity model's acceleration PSD ``q`` says how far a tag may stray from a straight line
between ranges. A fixed value is right for one kind of motion only: larger than the motion needs, the
filter follows the ranges' noise and reports regions wider than its errors; smaller, it lags the turns and
reports regions too small. The ranges themselves say which: each range's innovation ``nu`` is Gaussian
with variance ``S = H P Hᵀ + R`` when the model fits, so the negative log-likelihood of the innovations,

    L(q) = sum over ranges of  log S_i(q) + rho(nu_i² / S_i(q)),

is least near the q of the motion (the prediction-error form of maximum likelihood, Mehra 1970, *IEEE
Trans. Automatic Control* 15(2)). ``rho`` is the Huber loss of the filter's own update, capped at the gate
(a burst of NLOS ranges costs a bounded amount, as the filter treats it), so the few long ranges the gate
rejects do not call for a larger q.

:func:`innovation_cost` sums L per tag over the ranges every candidate predicted (a track that restarts
under one q and not another leaves ranges that only some of them scored; comparing sums over different
sets would favour the q that scored fewer). :func:`best_q` adds a weak prior, log10 q ~ N(log10 q0, 1)
about the default q0 (a few seconds of ranges cannot pull q decades away; a minute of them outweighs it by
thousands), takes each tag's least cost on the grid and refines it with a parabola through its neighbours
in log q.

Each tag's q is chosen as if the tags were independent: every candidate pass gives all tags the same q,
and the cost is summed per tag. An inter-tag range counts for both of its tags, and its S holds the other
tag's variance too, so tags that range each other lean a little on each other's q.

The grid spans hovering (0.01 m²/s³: a 1 cm/s velocity change per second, one sigma) to racing (30 m²/s³) in
half-decades: one filter pass per candidate, about a microsecond per range each.
"""

from __future__ import annotations

import numpy as np

from uwbswarm.arrays import FloatArray, IntArray

__all__ = ["Q_GRID", "Q_PRIOR_DECADES", "best_q", "innovation_cost"]

#: Candidate process noises, m²/s³: 0.01 to 31.6 in half-decades.
Q_GRID: FloatArray = 10.0 ** np.arange(-2.0, 1.75, 0.5)
#: Standard deviation of the prior on log10 q about the default, decades.
Q_PRIOR_DECADES = 1.0


def innovation_cost(
    nis: FloatArray, s: FloatArray, tags: IntArray, n_tags: int, gate: float, huber_c: float
) -> tuple[FloatArray, IntArray]:
    """The innovation cost of each candidate per tag, and the ranges it is summed over per tag.

    Parameters
    ----------
    nis, s : (G, R) float
        NIS and innovation variance of every range under each of G candidates (NaN where the tag had no
        track).
    tags : (R,) int
        Tag index of each range.
    n_tags : int
    gate : float
        The filter's chi-square gate on the NIS (the cap of each range's cost).
    huber_c : float
        The filter's Huber constant in innovation sigmas (0: Gaussian).

    Returns
    -------
    cost : (G, K) float
    count : (K,) int
    """
    seen = np.isfinite(nis).all(axis=0) & np.isfinite(s).all(axis=0) & (s > 0).all(axis=0)
    u = np.sqrt(np.minimum(nis[:, seen], gate))
    # Huber's rho of the standardised innovation: u² inside c, 2 c |u| - c² beyond (the update's weight).
    rho = u**2 if huber_c <= 0 else np.where(u <= huber_c, u**2, 2.0 * huber_c * u - huber_c**2)
    per_range = np.log(s[:, seen]) + rho
    cost = np.zeros((len(nis), n_tags))
    for g in range(len(nis)):
        cost[g] = np.bincount(tags[seen], weights=per_range[g], minlength=n_tags)
    return cost, np.bincount(tags[seen], minlength=n_tags)


def best_q(grid: FloatArray, cost: FloatArray, count: IntArray, prior_q: float) -> FloatArray:
    """Each tag's q of least cost (``cost`` (G, K) over ``grid``: (G,), or (G, K) for a grid per tag, even
    in log q) plus the prior's ``((log10 q - log10 prior_q) / Q_PRIOR_DECADES)²``, refined by a parabola in
    log q through the least and its two neighbours; ``prior_q`` for tags with no scored range."""
    lg_all = np.log10(np.broadcast_to(np.asarray(grid, dtype=np.float64).reshape(len(cost), -1), cost.shape))
    out = np.full(cost.shape[1], float(prior_q))
    for k in np.flatnonzero(count > 0).tolist():
        lg = lg_all[:, k]
        c = cost[:, k] + ((lg - np.log10(prior_q)) / Q_PRIOR_DECADES) ** 2
        i = int(np.argmin(c))
        if 0 < i < len(lg) - 1:
            # The vertex of the parabola through (lg[i-1], c[i-1]), (lg[i], c[i]), (lg[i+1], c[i+1]).
            h = lg[i + 1] - lg[i]  # the grid is even in log q
            curv = c[i - 1] - 2.0 * c[i] + c[i + 1]
            shift = 0.5 * h * (c[i - 1] - c[i + 1]) / curv if curv > 0 else 0.0
            out[k] = 10.0 ** (lg[i] + float(np.clip(shift, -0.5 * h, 0.5 * h)))
        else:
            out[k] = 10.0 ** float(lg[i])
    return out
