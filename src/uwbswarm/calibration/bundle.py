"""The bundle adjustment behind :func:`uwbswarm.calibration.calibrate_flight`.

One robust solve of the tags' places, the free anchor corrections and the free delays (:func:`_adjust`: a
sparse trust-region least squares, reweighted by Cauchy weights at the residuals' noise scale), the
covariance of anchors and delays with the places marginalised out, and the profile of a level of delays
(:func:`_profile_sigma`), which the linearisation can misjudge. The choice of what is free, the rounds and
the report live in :mod:`uwbswarm.calibration.flight`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.geometry import anchor_frame

log = logging.getLogger(__name__)

__all__ = [
    "CAUCHY_C",
    "INLIER_WEIGHT",
    "IN_PLANE_ALPHA",
    "IRLS_PASSES",
    "MIN_FREE",
    "PLACE_ITERATIONS",
    "PROFILE_STEPS",
    "PROFILE_Z",
]

#: A range counts as an inlier of the noise scale while its Cauchy weight is at least this (|e| within
#: CAUCHY_C noise sigmas).
INLIER_WEIGHT = 0.5
#: Least share 1 - h of the noise a range's residual must carry to count in the noise scale.
MIN_FREE = 0.05
#: Where a level of delays is held for its profile: the two-sided 95 % point, the interval users read.
PROFILE_Z = 1.96
#: Steps of a level's profile out to PROFILE_Z times the sigma a determined level may have, each way (a
#: step of that sigma: a second well of the profile, as wide as a determined level's, is not missed).
PROFILE_STEPS = 2
#: Levenberg-Marquardt iterations of each place refitted alone for a level's profile (3 unknowns: a few
#: steps converge from a start inside the basin; the profile starts at the places and at their heights).
PLACE_ITERATIONS = 10
#: Level of the likelihood-ratio test that a tag's places lie in the anchors' plane (:func:`_in_plane_level`),
#: read against chi-square with one degree per place. Approximate: a place's height in the plane is not
#: identified to first order, so Wilks' theorem does not hold there; on the TIERS plate the statistic of a
#: tag in the plane came out at 340-420 on 640 degrees (the 95 % point is 700), of a tag 1 m above it in
#: the thousands.
IN_PLANE_ALPHA = 0.05
#: Cauchy constant in noise sigmas (95 % efficiency on Gaussian ranges).
CAUCHY_C = 2.385
#: Reweighting passes of the robust solve.
IRLS_PASSES = 6


@dataclass(frozen=True, slots=True)
class _Problem:
    """The ranges as indices: place g, anchor m, delay columns of the anchor (m, c) and tag (k, c)."""

    place: IntArray
    anchor: IntArray
    anchor_delay: IntArray  # index into the (M * C) anchor delays
    tag_delay: IntArray  # index into the (K * C) tag delays
    r: FloatArray
    n_places: int

    def places_subset(self, keep: BoolArray) -> tuple[_Problem, BoolArray]:
        """The problem of the places where ``keep`` (G,) holds, renumbered, and which ranges (R,) it keeps."""
        rows = keep[self.place]
        index = np.cumsum(keep) - 1
        sub = _Problem(
            index[self.place[rows]].astype(np.int64),
            self.anchor[rows],
            self.anchor_delay[rows],
            self.tag_delay[rows],
            self.r[rows],
            int(keep.sum()),
        )
        return sub, rows


@dataclass(frozen=True, slots=True)
class _Solution:
    places: FloatArray
    cov_free: FloatArray  # (n_a, n_a) covariance of the free anchor coordinates
    anchors: FloatArray
    delays: FloatArray
    cov_anchor: FloatArray
    delay_sigma: FloatArray
    sigma: float
    rms: float
    delay_cov: FloatArray  # (n_d, n_d) covariance of the free delays
    weights: FloatArray  # (R,) the final whitening sqrt(w) / sigma of each range
    cov_all: FloatArray  # (n_a + n_d, n_a + n_d) covariance of the free anchor coordinates, then delays


def _adjust(
    surveyed: FloatArray,
    p: _Problem,
    x0: FloatArray,
    kept: BoolArray,
    m: int,
    k: int,
    n_c: int,
    prior_sigma: float,
    delay_sigma: float,
    free_anchor: BoolArray,
    free_delay: BoolArray,
) -> _Solution:
    """One robust bundle adjustment with the given free anchor coordinates and delays.

    Parameters: places (G * 3), then the free anchor corrections, then the free delays (anchors' then
    tags'). Residual rows: the ranges (weighted), then one prior row per free parameter.
    """
    g = p.n_places
    n_a = int(free_anchor.sum())
    n_d = int(free_delay.sum())
    a_index = np.full((m, 3), -1, np.int64)
    a_index[free_anchor] = 3 * g + np.arange(n_a)
    d_index = np.full(len(free_delay), -1, np.int64)
    d_index[free_delay] = 3 * g + n_a + np.arange(n_d)
    n_params = 3 * g + n_a + n_d
    n_m = len(p.r)
    ad = p.anchor_delay
    td = m * n_c + p.tag_delay
    prior_scale = np.r_[np.full(n_a, 1.0 / prior_sigma), np.full(n_d, 1.0 / delay_sigma)]

    def unpack(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        x = theta[: 3 * g].reshape(g, 3)
        corr = np.zeros((m, 3))
        corr[free_anchor] = theta[3 * g : 3 * g + n_a]
        d = np.zeros(len(free_delay))
        d[free_delay] = theta[3 * g + n_a :]
        return x, surveyed + corr, d

    def ranges_residual(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
        x, a, d = unpack(theta)
        diff = x[p.place] - a[p.anchor]
        dist = np.linalg.norm(diff, axis=1)
        return p.r - dist - d[ad] - d[td], diff / np.maximum(dist, 1e-9)[:, None]

    rows = np.arange(n_m)

    def jac_of(theta: FloatArray, w: FloatArray) -> sp.csr_matrix:
        _, u = ranges_residual(theta)
        r_i, c_i, v = [], [], []
        for j in range(3):
            r_i += [rows, rows]
            c_i += [3 * p.place + j, a_index[p.anchor, j]]
            v += [-u[:, j] * w, u[:, j] * w]
        for cols in (d_index[ad], d_index[td]):
            r_i.append(rows)
            c_i.append(cols)
            v.append(-w)
        rr, cc, vv = np.concatenate(r_i), np.concatenate(c_i), np.concatenate(v)
        ok = cc >= 0
        prior_rows = n_m + np.arange(n_a + n_d)
        return sp.csr_matrix(
            (
                np.r_[vv[ok], prior_scale],
                (np.r_[rr[ok], prior_rows], np.r_[cc[ok], 3 * g + np.arange(n_a + n_d)]),
            ),
            shape=(n_m + n_a + n_d, n_params),
        )

    theta = np.r_[x0.reshape(-1), np.zeros(n_a + n_d)]
    # Every pass weighs each range by the Cauchy weight of its residual (redescending: NLOS and stale
    # ranges of a metre get almost none), at the noise scale of the residuals (MAD), starting from the
    # per-epoch robust fixes (the ranges they left out get no weight at first).
    e0, u0 = ranges_residual(theta)
    sigma = _noise_scale(e0, u0, p.place, g, kept)
    w = np.where(kept, 1.0 / (1.0 + (e0 / (CAUCHY_C * sigma)) ** 2), 0.0)
    for _it in range(IRLS_PASSES):
        sw = np.sqrt(w) / sigma

        def fun(th: FloatArray, sw: FloatArray = sw) -> FloatArray:
            e, _ = ranges_residual(th)
            return np.asarray(np.r_[e * sw, th[3 * g :] * prior_scale], dtype=np.float64)

        def jac(th: FloatArray, sw: FloatArray = sw) -> sp.csr_matrix:
            return jac_of(th, sw)

        res = least_squares(fun, theta, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=50)
        theta = np.asarray(res.x, dtype=np.float64)
        e, u = ranges_residual(theta)
        sigma = _noise_scale(e, u, p.place, g, w >= INLIER_WEIGHT)
        z = e / (CAUCHY_C * sigma)
        w = 1.0 / (1.0 + z**2)  # Cauchy weights
    x, a, d = unpack(theta)
    e, _ = ranges_residual(theta)
    j = jac_of(theta, np.sqrt(w) / sigma)
    cov_c = _marginal_covariance(j, g)
    cov_anchor = np.zeros((m, 3, 3))
    for i in range(m):
        idx = a_index[i]
        ok = idx >= 0
        sub = np.zeros((3, 3))
        sub[np.ix_(ok, ok)] = cov_c[np.ix_(idx[ok] - 3 * g, idx[ok] - 3 * g)]
        cov_anchor[i] = sub
    d_sig = np.zeros(len(free_delay))
    d_sig[free_delay] = np.sqrt(np.diag(cov_c)[n_a:])
    inl = np.abs(e) < 3.0 * sigma
    rms = float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else float("nan")
    cov_d = cov_c[n_a:, n_a:]
    return _Solution(
        x, cov_c[:n_a, :n_a], a, d, cov_anchor, d_sig, sigma, rms, cov_d, np.sqrt(w) / sigma, cov_c
    )


def _profile_sigma(
    sol: _Solution,
    p: _Problem,
    ad: IntArray,
    td: IntArray,
    free_delay: BoolArray,
    u: FloatArray,
    delay_sigma: float,
    limit: float,
) -> float:
    """The sigma of a level of delays that its profile, not its linearisation, gives (m).

    The level is l = u . d over the free delays (u (F,)), with linearised sigma s = sqrt(u C u). It is moved
    by +-D (the delays along u, the least prior cost for that move) and every place is refitted alone to its
    ranges at the final weights (:func:`_refit_places`); the cost rises by c(D), and a quadratic profile
    through that rise has sigma D / sqrt(c(D)). The distances: D = PROFILE_Z s (is the linearisation right
    where it claims the 95 % interval ends?), and PROFILE_STEPS steps out to PROFILE_Z ``limit`` (does the
    profile rule out, at 95 %, every level as far as a determined one's interval could reach? A wrong local
    optimum looks quadratic close by, and the profile between it and the truth can rise before it falls).
    Returns the largest of the sigmas (never below s): a level whose profile is flat or falls somewhere
    gets a large one. Keeping the anchors and the rest of the delays where they are makes
    each rise an upper bound of the profile's: a small one is a flat profile for certain.

    It is flat where the places' free directions absorb the level, which the linearisation cannot see:
    ranges to anchors in one plane from tags in that plane grow with a tag's height h as
    sqrt(rho² + h²) = rho + h² / (2 rho), to second order, so a smaller level is paid for by heights off the
    plane (one-sided: h² >= 0) at no cost, while at h = 0 the Jacobian says the level is determined.
    """
    places, anchors, d, sw = sol.places, sol.anchors, sol.delays, sol.weights
    s = float(np.sqrt(max(float(u @ sol.delay_cov @ u), 0.0)))
    if s == 0.0:
        return 0.0
    # The normal of the anchors' best-fit plane: the direction a place's height trades against the level.
    frame = anchor_frame(anchors)
    centre, normal = np.asarray(frame.centroid), np.asarray(frame.axes[-1])
    d_free = d[free_delay]
    count = np.maximum(np.bincount(p.place, minlength=p.n_places), 1)

    def rise(shift_free: FloatArray) -> float:
        dd = d.copy()
        dd[free_delay] = d_free + shift_free
        r_corr = p.r - dd[ad] - dd[td]
        starts = [places]
        # A start at the height that explains the level's change for places near the anchors' plane:
        # ranges longer by delta need h'² = h² + 2 rho delta + delta² (rho: the place's mean range).
        delta = -np.bincount(p.place, dd[ad] + dd[td] - d[ad] - d[td], p.n_places) / count
        h = (places - centre) @ normal
        rho = np.bincount(p.place, r_corr, p.n_places) / count
        h_new = np.sqrt(np.clip(h**2 + 2.0 * rho * delta + delta**2, 0.0, None)) * np.where(h < 0, -1.0, 1.0)
        starts.append(places + (h_new - h)[:, None] * normal)
        data = _refit_places(starts, anchors, p, r_corr, sw)
        prior = float(np.sum((dd[free_delay] / delay_sigma) ** 2))
        return data + prior

    c0 = rise(np.zeros(len(d_free)))
    out = s
    far = PROFILE_Z * max(limit, s)
    for dist in (PROFILE_Z * s, *(far * np.arange(1, PROFILE_STEPS + 1) / PROFILE_STEPS)):
        for side in (-1.0, 1.0):
            c = rise(side * dist * u / float(u @ u)) - c0
            out = max(out, dist / np.sqrt(max(c, 1e-12)))
    log.debug("level profile: linearised sigma %.4f m, profile sigma %.4f m", s, out)
    return float(out)


def _in_plane_level(
    sol: _Solution, p: _Problem, rows: BoolArray, tag_offset: int, reach: float
) -> tuple[float, float, int]:
    """A tag's places held in the anchors' plane: the shift of its ranges' level that fits them best there
    (m, within +-reach), the likelihood-ratio statistic of that fit against the free one at its own level
    (chi-square units, the final weights), and its degrees of freedom (one height per place).

    From a tag in the anchors' plane the level and the heights trade off one-sidedly (see
    :func:`_profile_sigma`): the maximum of the likelihood can sit at heights off the plane and a level
    0.2 m from the truth with a profile that rises on both sides (each free height absorbs some noise). The
    places held in the plane have no such freedom, and their level is the first-order one. When they fit
    as well (the test passes) at a level outside the free fit's interval, the data do not say which of the
    two is right. ``rows`` (R,) selects the tag's ranges (each of its places has only them); its delay
    is ``tag_offset + p.tag_delay`` in the delay vector."""
    from scipy.optimize import minimize_scalar

    anchors, d, sw = sol.anchors, sol.delays, sol.weights
    frame = anchor_frame(anchors)
    centre, axes = np.asarray(frame.centroid), np.asarray(frame.axes)
    normal, basis = axes[-1], axes[:2].T
    ids, local = np.unique(p.place[rows], return_inverse=True)
    sub = _Problem(local, p.anchor[rows], p.anchor_delay[rows], p.tag_delay[rows], p.r[rows], len(ids))
    r_corr = p.r[rows] - d[p.anchor_delay[rows]] - d[tag_offset + p.tag_delay[rows]]
    w = sw[rows]
    places = sol.places[ids]
    flat = places - np.outer((places - centre) @ normal, normal)
    free = float(_place_costs([places], anchors, sub, r_corr, w).sum())

    def held(t: float) -> float:
        return float(_place_costs([flat], anchors, sub, r_corr - t, w, basis).sum())

    best = minimize_scalar(held, bounds=(-reach, reach), method="bounded", options={"xatol": 1e-3})
    return float(best.x), float(best.fun) - free, len(ids)


def _refit_places(
    starts: list[FloatArray], anchors: FloatArray, p: _Problem, r_corr: FloatArray, sw: FloatArray
) -> float:
    """Weighted cost sum (sw (r - |x_g - a_m|))² of the ranges r_corr (R,) (the delays taken off) when each
    place is refitted alone from each of the starts (G, 3), the best start per place: Levenberg-Marquardt,
    batched over the places (each a 3 x 3 system)."""
    return float(_place_costs(starts, anchors, p, r_corr, sw).sum())


def _place_costs(
    starts: list[FloatArray],
    anchors: FloatArray,
    p: _Problem,
    r_corr: FloatArray,
    sw: FloatArray,
    basis: FloatArray | None = None,
) -> FloatArray:
    """Each place's cost (G,) of :func:`_refit_places`; with ``basis`` (3, k) orthonormal columns, each
    place moves only along them (k = 2: in a plane through its start)."""
    g = p.n_places
    w2 = sw**2
    b = np.eye(3) if basis is None else basis
    # Sums over each place's ranges as one sparse product (G, R): the normal equations' 9 + 3 sums of a
    # step in two products rather than 9 bincounts (this loop is most of a flight calibration's time).
    per_place = sp.csr_matrix((w2, (p.place, np.arange(len(p.place)))), shape=(g, len(p.place)))
    wa = anchors[p.anchor]

    def place_cost(x: FloatArray) -> FloatArray:
        e = r_corr - np.linalg.norm(x[p.place] - wa, axis=1)
        return np.asarray(per_place @ e**2, dtype=np.float64)

    best = np.full(g, np.inf)
    for x0 in starts:
        x = x0.copy()
        c = place_cost(x)
        lam = np.full(g, 1e-3)
        for _it in range(PLACE_ITERATIONS):
            diff = x[p.place] - wa
            dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
            un = diff / dist[:, None]
            e = r_corr - dist
            grad = per_place @ (e[:, None] * un)
            hess = (per_place @ (un[:, :, None] * un[:, None, :]).reshape(-1, 9)).reshape(g, 3, 3)
            hess_b = hess if basis is None else np.einsum("ia,gij,jb->gab", b, hess, b)
            grad_b = grad if basis is None else grad @ b
            # Marquardt's damping: lambda times the diagonal (and a floor for a direction no range sees).
            diag = np.diagonal(hess_b, axis1=1, axis2=2)[:, :, None] + 1e-9
            damp = lam[:, None, None] * diag * np.eye(b.shape[1])
            step = np.linalg.solve(hess_b + damp, grad_b[:, :, None])[:, :, 0]
            step = step if basis is None else step @ b.T
            trial = x + step
            c_new = place_cost(trial)
            better = c_new < c
            x[better] = trial[better]
            c = np.where(better, c_new, c)
            lam = np.where(better, lam / 3.0, lam * 10.0)
        best = np.minimum(best, c)
    return best


def _noise_scale(e: FloatArray, u: FloatArray, place: IntArray, n_places: int, inlier: BoolArray) -> float:
    """Robust noise scale of the ranges' residuals e (R,), each studentised by its leverage on its place
    (:func:`_place_leverage`, from the inliers alone); a range that carries less than MIN_FREE of its noise
    into its residual (a place fixed by its inliers alone: 3 of them) says nothing of it and is left out.

    The inliers, not the reweighted ranges, give the leverage: an NLOS range of small weight would otherwise
    count as information, the place's other ranges would read as nearly fixed by the fit, and the bias they
    take from it, divided by sqrt(1 - h), would read as noise."""
    inlier = inlier & np.isfinite(e)
    free = 1.0 - _place_leverage(u, place, n_places, inlier.astype(np.float64))
    use = inlier & (free >= MIN_FREE)
    if not use.any():
        return _mad_sigma(e[inlier])
    return _mad_sigma(e[use] / np.sqrt(free[use]))


def _place_leverage(u: FloatArray, place: IntArray, n_places: int, w: FloatArray) -> FloatArray:
    """Leverage of each range on its place's fix, ``h_i = w_i u_i^T (sum_place w u u^T)^+ u_i`` (u the unit
    vector from the anchor, w the range's weight), below 1.

    A place fitted to n ranges leaves its residuals a share (n - 3) / n of the noise's variance
    (E[e_i²] = sigma² (1 - h_i)), so the residuals of a flight with few ranges per place read the noise
    small: half of it with 4 ranges per place. Dividing each residual by sqrt(1 - h_i) (studentising it)
    takes that out. The anchors' corrections and the delays are shared by every range, so their share of
    a range's leverage (their number over the ranges') is left out. A place its ranges do not fix in some
    direction (a tag in its anchors' plane) gets no leverage along it (the pseudo-inverse)."""
    info = np.zeros((n_places, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            info[:, i, j] = info[:, j, i] = np.bincount(
                place, weights=w * u[:, i] * u[:, j], minlength=n_places
            )
    inv = np.linalg.pinv(info, rcond=1e-10, hermitian=True)
    h = w * np.einsum("ni,nij,nj->n", u, inv[place], u)
    return np.asarray(np.clip(h, 0.0, 1.0 - 1e-3), dtype=np.float64)


def _mad_sigma(e: FloatArray) -> float:
    """Robust noise scale of residuals (1.4826 x MAD), at least a millimetre."""
    if len(e) == 0:
        return DEFAULT_SIGMA_M
    return max(1.4826 * float(np.median(np.abs(e - np.median(e)))), 1e-3)


def _marginal_covariance(j: sp.csr_matrix, g: int) -> FloatArray:
    """Covariance of the non-place parameters: inverse of the Schur complement of the (block-diagonal
    3 x 3) place block in J^T J."""
    h = (j.T @ j).tocsr()
    n = h.shape[0]
    blocks = np.zeros((g, 3, 3))
    hp = h[: 3 * g, : 3 * g].tocoo()
    same = (hp.row // 3) == (hp.col // 3)
    blocks[hp.row[same] // 3, hp.row[same] % 3, hp.col[same] % 3] = hp.data[same]
    inv = np.linalg.inv(blocks + 1e-12 * np.eye(3))
    hpc = h[: 3 * g, 3 * g :].toarray().reshape(g, 3, n - 3 * g)
    hcc = h[3 * g :, 3 * g :].toarray()
    # S = H_cc - H_cp H_pp^-1 H_pc, summed place by place.
    s = hcc - np.einsum("gia,gij,gjb->ab", hpc, inv, hpc)
    return np.asarray(np.linalg.inv(s), dtype=np.float64)
