"""The range bias common to a tag's links, estimated from the residuals of its fixes under a prior.

Every range of a tag carries the tag's own antenna delay and, on average, the anchors' delays: a bias b
shared by all its links, and each link's own part on top. Linearised about the fixes (residual
``e = r - |p_hat - a|``, unit vector ``u`` from the anchor to the fix), the ranges of fix g read
``e_i = u_i . dp_g + b + b_link(i) + noise``. Each fix's move dp_g is eliminated exactly (a Schur
complement per fix), which leaves normal equations in the links' biases alone; each link's bias is its
tag's plus its own part, a random effect N(0, link_sigma²), and each tag's bias has the prior
``N(prior_mean, prior_sigma²)``. The posterior of b then says what the run knows: the data decide it where
the geometry separates it from the position (eight anchors about the tag), the prior where it does not,
and no run knows it better than its links' own parts allow (at best about link_sigma / sqrt(links)).
Huber weights about each link's level keep NLOS ranges from dragging it.

A fix whose ranges barely separate a bias from a move (``sum q / n`` under ``min_separation``) says
nothing: four coplanar anchors on a rectangle obey ``r1² + r3² = r2² + r4²`` wherever the tag is, so a
common bias shows only through ``r1 + r3 - r2 - r4``, and far from nearly collinear anchors it looks like
a move away from them. Their tiny per-fix information, summed over a run, would add up to a confident
answer that the model's second-order terms, not the ranges, decide.

Written by hand: it is a Schur complement over batched 3 x 3 blocks in numpy and one sparse product (scipy)
for the links' normal matrix; a general sparse least-squares solver would rebuild the same equations with
more overhead per call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.ranging.delays import HUBER_C

__all__ = [
    "DATA_SHARE_MIN",
    "MIN_SEPARATION",
    "CommonBiases",
    "OnlineCommonBias",
    "fit_common_biases",
    "kept_prior",
]

#: The least share of a fix's range weight left once its own move is taken out, for its ranges to speak of
#: the bias (see the module notes). Eight anchors about a tag leave 0.6-0.9 of it, four at two heights about
#: it 0.6-1; four coplanar ones on a rectangle leave under 0.002, four near a line 0.01-0.04 (the layouts of
#: ``benchmarks/bench_honesty.py``). A tenth lies an order of magnitude from both.
MIN_SEPARATION = 0.1
#: Passes stop once no bias and no links' spread moves by more than this, m (a hundredth of a range's noise).
CONVERGED_M = 1e-3
#: The share of a common bias's posterior information the ranges must give for the estimate to stand (its
#: deviation at most half the prior's); under it the tag keeps the prior: an estimate the ranges barely
#: inform moves the tag by its own error for little gain.
DATA_SHARE_MIN = 0.75


def kept_prior(bias: float | FloatArray, share: float | FloatArray, prior_mean: float) -> FloatArray:
    """The posterior mean under N(prior_mean, s²) of a bias fitted about 0 under N(0, s²) (``bias``, with
    ``share`` of its information from the ranges): ``share * data + (1 - share) * prior_mean``, as the fit
    about 0 is already ``share * data``. What a tag keeps where its ranges do not determine its bias."""
    return np.asarray(bias, dtype=np.float64) + (1.0 - np.asarray(share, dtype=np.float64)) * prior_mean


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
    iterations: int = 30,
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
        Passes of the Huber reweighting and of the links' spread (NLOS ranges read long and must not drag
        the bias).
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
    for name, value in (("sigma", sigma), ("prior_sigma", prior_sigma)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be positive and finite (m); got {value}")
    if not (np.isfinite(link_sigma) and link_sigma >= 0):
        raise ConfigError(f"link_sigma must be 0 or more and finite (m); got {link_sigma}")
    prior = np.asarray(prior_mean, dtype=np.float64)
    if (prior.ndim and prior.shape != (n_tags,)) or not np.isfinite(prior).all():
        raise ConfigError(
            f"prior_mean must be one finite value or {n_tags} (one per tag); got {prior.tolist()}"
        )
    mean = np.broadcast_to(prior, (n_tags,))
    if len(tg) and (tg.min() < 0 or tg.max() >= n_tags):
        raise ConfigError(f"tag indices must be in 0..{n_tags - 1}")
    ok = np.isfinite(e) & np.isfinite(u).all(axis=1)
    u, e, fx, tg, lk = u[ok], e[ok], fx[ok], tg[ok], lk[ok]
    groups, g = np.unique(fx, return_inverse=True)
    links, li = np.unique(lk, return_inverse=True)
    link_tag = np.zeros(len(links), np.int64)
    link_tag[li] = tg
    if (link_tag[li] != tg).any():
        bad = int(lk[link_tag[li] != tg][0])
        raise ConfigError(f"link {bad} has ranges of several tags; a link belongs to one tag")
    d = u.shape[1]
    n_links = len(links)
    w = np.ones(len(e))
    prior_info = 1.0 / prior_sigma**2
    # Unknowns: each tag's bias, then each link's own part (none when link_sigma is 0), solved in blocks of
    # the tags that share fixes (one tag; its channels, when fixes fuse them): the rest do not couple.
    own = link_sigma > 0
    blocks = _blocks(g, tg, len(groups), n_tags, link_tag, own)
    # Each link's own part has the prior spread link_sigma, or what the links show once it is wider (the EM
    # update of a variance component, per tag: the mean of each part's squared estimate plus its variance).
    spread = np.full(n_tags, float(link_sigma) ** 2)
    n_cols = n_tags + (n_links if own else 0)
    rhs_prior = np.concatenate([prior_info * mean, np.zeros(n_cols - n_tags)])
    bias = mean.copy()
    var_x = np.full(n_cols, 1.0 / prior_info)
    for _ in range(max(iterations, 1)):
        prior = np.concatenate([np.full(n_tags, prior_info), 1.0 / spread[link_tag] if own else np.zeros(0)])
        ainv, root = _inverse_and_root(u, w, g, len(groups), d)
        ac = np.einsum("gij,gj->gi", ainv, _sum_u(u, w, g, len(groups)))
        q = w * (1.0 - np.einsum("ri,ri->r", u, ac[g]))  # what a move of the fix cannot take up
        kept = np.bincount(g, weights=q, minlength=len(groups))
        n = np.bincount(g, weights=w, minlength=len(groups))
        ws = np.where(kept[g] >= min_separation * n[g], w, 0.0)  # fixes that cannot tell a bias say nothing
        # (A fix left out has every ws 0: the root of its A under w adds nothing.)
        info_l, score_l = _link_normal(u, e, ws, g, li, root, n_links)
        x = np.zeros(n_cols)
        for rows, cols, t_mat in blocks:
            info = t_mat.T @ (info_l[rows][:, rows].toarray() / sigma**2) @ t_mat + np.diag(prior[cols])
            cov = np.linalg.inv(info)
            x[cols] = cov @ (t_mat.T @ (score_l[rows] / sigma**2) + rhs_prior[cols])
            var_x[cols] = np.diag(cov)
        new = x[:n_tags]
        level = x[link_tag] + (x[n_tags:] if own else 0.0)  # each link's bias: its tag's plus its own part
        before = spread
        if own:
            parts = x[n_tags:] ** 2 + var_x[n_tags:]
            counts = np.bincount(link_tag, minlength=n_tags)
            shown = np.bincount(link_tag, weights=parts, minlength=n_tags) / np.maximum(counts, 1)
            spread = np.maximum(float(link_sigma) ** 2, shown)
        # Huber weights about each link's own level: a link's steady part is not an outlier.
        move = np.einsum("gij,gj->gi", ainv, _sum_u(u, w * (e - level[li]), g, len(groups)))
        left = (e - np.einsum("ri,ri->r", u, move[g]) - level[li]) / sigma
        w = np.where(np.abs(left) > HUBER_C, HUBER_C / np.maximum(np.abs(left), 1e-12), 1.0)
        converged = np.max(np.abs(new - bias), initial=0.0) < CONVERGED_M
        converged &= np.max(np.abs(np.sqrt(spread) - np.sqrt(before)), initial=0.0) < CONVERGED_M
        bias = new
        if converged:
            break
    var = var_x[:n_tags]
    return CommonBiases(
        bias,
        np.sqrt(var),
        np.clip(1.0 - var * prior_info, 0.0, 1.0),
        np.bincount(tg, minlength=n_tags).astype(np.int64),
    )


def _blocks(
    g: npt.NDArray[np.int64],
    tg: npt.NDArray[np.int64],
    n_g: int,
    n_tags: int,
    link_tag: npt.NDArray[np.int64],
    own: bool,
) -> list[tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray]]:
    """The independent blocks of the unknowns: the tags linked by shared fixes. Per block, its links (rows
    of the links' normal matrix), its unknowns (columns: its tags' biases, then its links' own parts) and
    the map T from the unknowns to each link's bias."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    fixes_tags = sparse.csr_matrix((np.ones(len(g)), (g, tg)), shape=(n_g, n_tags))
    _, comp = connected_components(fixes_tags.T @ fixes_tags, directed=False)
    out = []
    for c in range(int(comp.max(initial=-1)) + 1):
        tags = np.flatnonzero(comp == c)
        rows = np.flatnonzero(np.isin(link_tag, tags))
        cols = np.concatenate([tags, n_tags + rows if own else np.zeros(0, np.int64)])
        t_mat = np.zeros((len(rows), len(cols)))
        t_mat[np.arange(len(rows)), np.searchsorted(tags, link_tag[rows])] = 1.0
        if own:
            t_mat[:, len(tags) :] = np.eye(len(rows))
        out.append((rows, cols, t_mat))
    return out


def _sum_u(u: FloatArray, w: FloatArray, g: npt.NDArray[np.int64], n_g: int) -> FloatArray:
    c = np.zeros((n_g, u.shape[1]))
    np.add.at(c, g, w[:, None] * u)
    return c


def _inverse_and_root(
    u: FloatArray, w: FloatArray, g: npt.NDArray[np.int64], n_g: int, d: int
) -> tuple[FloatArray, FloatArray]:
    """Per fix, ``A^+`` of ``A = sum w u u^T`` and a root ``S`` with ``S S^T = A^+`` (pseudo-inverse: a
    direction no range of the fix observes is not a move it can make)."""
    a = np.zeros((n_g, d, d))
    np.add.at(a, g, w[:, None, None] * u[:, :, None] * u[:, None, :])
    lam, vec = np.linalg.eigh(a)
    tol = 1e-10 * np.maximum(lam[:, -1:], 1e-300)
    inv_root = np.where(lam > tol, 1.0 / np.sqrt(np.where(lam > tol, lam, 1.0)), 0.0)
    root = vec * inv_root[:, None, :]
    return np.einsum("gik,gjk->gij", root, root), root


def _link_normal(
    u: FloatArray,
    e: FloatArray,
    w: FloatArray,
    g: npt.NDArray[np.int64],
    li: npt.NDArray[np.int64],
    root: FloatArray,
    n_links: int,
) -> tuple[Any, FloatArray]:
    """The normal equations of the links' biases once every fix's move is eliminated (times sigma²; N as a
    sparse matrix):
    ``N = sum_g E^T (W - W H A^+ H^T W) E`` and ``h = sum_g E^T (W - W H A^+ H^T W) e``, E mapping a fix's
    ranges to their links. The rank-d term of each fix is ``V^T V`` with ``V = S^T H^T W E`` (``S S^T =
    A^+``, per fix in ``root``), built as one sparse matrix: no fix's pairs of ranges are formed."""
    from scipy import sparse

    n_g, d = root.shape[:2]
    proj = np.einsum("ri,rik->rk", w[:, None] * u, root[g])  # (R, d): S^T (w u) of each range
    rows = (g[:, None] * d + np.arange(d)).ravel()
    v = sparse.csr_matrix((proj.ravel(), (rows, np.repeat(li, d))), shape=(n_g * d, n_links))
    gu = np.zeros((n_g, d))
    np.add.at(gu, g, (w * e)[:, None] * u)
    z = np.einsum("gik,gi->gk", root, gu).ravel()  # S^T H^T W e per fix
    diag = np.bincount(li, weights=w, minlength=n_links).astype(np.float64)
    info = (sparse.diags(diag, dtype=np.float64) - v.T @ v).tocsr()
    score = np.bincount(li, weights=w * e, minlength=n_links) - v.T @ z
    return info, np.asarray(score, dtype=np.float64)


class OnlineCommonBias:
    """The bias common to each tag's links in a running estimator: :func:`fit_common_biases` over the
    tag's latest fixes, refitted once every ``refresh`` new fixes.

    The fixes are of ranges with the bias in use taken off; their residuals are taken with it added back,
    so that every fix in the window speaks of the whole bias whatever was in use when it came, and the fit
    has the offline prior N(0, prior_sigma²) where the ranges determine it. Until they do (at least
    :data:`DATA_SHARE_MIN` of the information from the ranges), the bias in use is the posterior mean under
    N(prior_mean, prior_sigma²) (:func:`kept_prior`) with the prior's deviation; before the first refit,
    ``start`` (default ``prior_mean``). The default window, 150 fixes, spans 30 s at the live probe rate of
    5 fixes per second and tag. A refit every 25 (5 s) costs about 4 ms; each call makes one at most (the
    tags due wait their turn), so that tags that started together do not all refit in one frame.

    Parameters
    ----------
    anchors : (M, 3) float, m
    prior_mean, prior_sigma, link_sigma : float, m
        As for :func:`fit_common_biases`; ``prior_mean`` is what stands where the ranges do not determine
        the bias.
    window, refresh : int
    start : float or None, m
        The bias in use before a tag's first refit (None: ``prior_mean``).
    """

    def __init__(
        self,
        anchors: npt.ArrayLike,
        *,
        prior_mean: float,
        prior_sigma: float,
        link_sigma: float,
        window: int = 150,
        refresh: int = 25,
        start: float | None = None,
    ) -> None:
        self.anchors = np.asarray(anchors, dtype=np.float64)
        self.prior_mean, self.prior_sigma, self.link_sigma = float(prior_mean), float(prior_sigma), link_sigma
        self.window, self.refresh = int(window), int(refresh)
        self.start = self.prior_mean if start is None else float(start)
        self._rings: dict[int, tuple[FloatArray, FloatArray]] = {}  # tag: (W, 3) fixes, (W, M) residuals
        self._count: dict[int, int] = {}
        self._fit: dict[int, tuple[float, float, float]] = {}  # tag: (bias, sigma, data share) standing
        self._kept: dict[int, float] = {}  # tag: the prior's posterior mean, where no estimate stands
        self._due: dict[int, None] = {}  # tags waiting for their refit, in order
        # Loaded now, not at the first refit (half a second on a cold start, in the middle of a live run).
        from scipy.sparse.csgraph import connected_components  # noqa: F401

    def bias(self, tag_ids: npt.ArrayLike) -> FloatArray:
        """(K,) the bias in use per tag, m: its estimate where it stands, else what the prior keeps
        (:func:`kept_prior`; ``start`` before its first refit)."""
        ids = np.asarray(tag_ids, dtype=np.int64).tolist()
        mean = [self._fit[t][0] if t in self._fit else self._kept.get(t, self.start) for t in ids]
        return np.array(mean, dtype=np.float64)

    def sigma(self, tag_ids: npt.ArrayLike) -> FloatArray:
        """(K,) the deviation of the bias in use per tag, m (the prior's until the ranges determine it)."""
        ids = np.asarray(tag_ids, dtype=np.int64).tolist()
        return np.array([self._fit.get(t, (0.0, self.prior_sigma))[1] for t in ids], dtype=np.float64)

    def standing(self) -> dict[int, tuple[float, float, float]]:
        """Each tag whose estimate stands: (bias m, deviation m, share of its information from the ranges)."""
        return dict(self._fit)

    def add(
        self, tag_ids: npt.ArrayLike, positions: npt.ArrayLike, ranges: npt.ArrayLike, sigma: float
    ) -> None:
        """Take fixes (K, 3) of ranges (K, M; NaN where missing) that had :meth:`bias` taken off, and refit
        each tag whose ``refresh``-th new fix this is, at range noise ``sigma``."""
        ids = np.asarray(tag_ids, dtype=np.int64)
        m = len(self.anchors)
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        dist = np.linalg.norm(p[:, None, :] - self.anchors, axis=2)
        resid = np.asarray(ranges, dtype=np.float64).reshape(-1, m) + self.bias(ids)[:, None] - dist
        for k, tag in enumerate(ids.tolist()):
            if not np.isfinite(p[k]).all():
                continue
            ring = self._rings.get(tag)
            if ring is None:
                ring = self._rings[tag] = (
                    np.full((self.window, 3), np.nan),
                    np.full((self.window, m), np.nan),
                )
                self._count[tag] = 0
            slot = self._count[tag] % self.window
            ring[0][slot], ring[1][slot] = p[k], resid[k]
            self._count[tag] += 1
            if self._count[tag] % self.refresh == 0:
                self._due[tag] = None
        if self._due:
            tag = next(iter(self._due))
            del self._due[tag]
            self._refit(tag, sigma)

    def _refit(self, tag: int, sigma: float) -> None:
        fixes, resid = self._rings[tag]
        diff = fixes[:, None, :] - self.anchors  # (W, M, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = diff / np.linalg.norm(diff, axis=2, keepdims=True)
        w, m = resid.shape
        fit = fit_common_biases(
            u.reshape(-1, 3),
            resid.ravel(),
            np.repeat(np.arange(w), m),
            np.zeros(w * m, np.int64),
            np.tile(np.arange(m), w),
            1,
            sigma=sigma,
            prior_mean=0.0,
            prior_sigma=self.prior_sigma,
            link_sigma=self.link_sigma,
        )
        share = float(fit.data_share[0])
        if share >= DATA_SHARE_MIN:
            self._fit[tag] = (float(fit.bias[0]), float(fit.sigma[0]), share)
        else:
            # The prior stands, about its mean: its posterior mean, as offline (pipeline.quality).
            self._fit.pop(tag, None)
            self._kept[tag] = float(kept_prior(fit.bias[0], share, self.prior_mean))
