"""Joint cluster positioning: all K UAVs of one epoch solved together from anchor and inter-UAV ranges.

Problem
-------
Unknown ``x = [p_1; ...; p_K]`` (3K,), metres. Measurements: anchor ranges ``z_km = |p_k - a_m| + e`` and
inter-UAV ranges ``z_ij = |p_i - p_j| + e``, each with its own sigma. The cost is

    C(x) = sum_l rho( (d_l(x) - z_l) / sigma_l ),

with ``rho`` a robust loss (``l2`` gives least squares). It is minimised by Levenberg-Marquardt on the
normalised residuals, with IRLS weights ``w_l = rho'(u_l) / u_l`` refreshed every iteration.

Jacobian
--------
One block row per range, one 3-column block per UAV; ``u`` is the unit vector divided by sigma::

               p_1      p_2      p_3     ...   p_K
    z_1,a   [ u_1a^T    0        0       ...    0  ]     anchor range of UAV 1 to anchor a
    z_2,b   [  0      u_2b^T     0       ...    0  ]
      ...
    z_1,2   [ u_12^T  -u_12^T    0       ...    0  ]     inter-UAV range 1-2
    z_2,3   [  0       u_23^T  -u_23^T   ...    0  ]

``u_ka = (p_k - a) / (|p_k - a| sigma)``, ``u_ij = (p_i - p_j) / (|p_i - p_j| sigma)``. It is built once per
iteration from vectorised COO indices. The normal matrix ``H = J^T W J`` is block-sparse with the pattern of
the UAV neighbour graph, solved by a sparse LU (SuperLU) or, for large clusters, by conjugate gradients with a
3x3 block-Jacobi preconditioner. The per-UAV covariance is the 3x3 diagonal block of ``H^{-1}`` (the exact
marginal covariance in the Gaussian case; Cramer-Rao bound at the truth).

Gauge: a group of UAVs connected by inter-UAV ranges is located only when its anchor ranges together reach
at least three distinct anchors (locally observable; with exactly three the start must lie on the right side
of the anchors' plane); otherwise its UAVs come back NaN with status
``UNOBSERVABLE``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.choice import Choice
from uwbswarm.coop._linalg import covariances, positive_definite, solve_dense, solve_normal
from uwbswarm.coop._loss import DEFAULT_SCALE, Loss
from uwbswarm.coop._normal import NormalEquations
from uwbswarm.coop.links import (
    ClusterLinks,
    build_links,
    cluster_jacobian,
    cluster_residuals,
    links_from_edges,
    observable,
)
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M, Status
from uwbswarm.solvers.loss import IRLS_LOSSES, irls_weights, loss_rho

__all__ = [
    "ClusterFix",
    "ClusterLinks",
    "ClusterStatus",
    "CovarianceMode",
    "LinearSolver",
    "bias_floor",
    "build_links",
    "cluster_jacobian",
    "cluster_residuals",
    "links_from_edges",
    "residual_test",
    "solve_cluster",
    "solve_cluster_links",
]

# Direct (SuperLU) solves below this many unknowns in "auto" mode; CG above.
_DIRECT_MAX_UNKNOWNS = 900

#: Relative cost decrease below which an accepted LM step counts as converged (rounding level).
_STALL_RTOL = 1e-12
#: Converged also when the iterations run out with a last step whose squared Mahalanobis length
#: ``dx^T H dx`` (H the information of the positions) is below this: the step is under 1/1000 of the
#: estimate's own standard deviation. Along a flat valley (tags in the plane of coplanar anchors, where a
#: range changes with the height only to second order) LM converges linearly and the step in metres stays
#: above ``tol`` for hundreds of iterations: on the TIERS case-4 network 30 iterations left 99 % of the
#: windows NOT_CONVERGED 0.05-1 mm from their limit. (A damped step understates the distance left; in
#: tests that stayed under 0.005 sigma.)
_STEP_MAHAL2 = 1e-6
#: Plain Gauss-Newton steps before Newton's H is tried: they are cheaper (no test that H is positive definite)
#: and converge fast where the residuals are small, as in a warm-started epoch (bench_coop's 3 steps).
_GAUSS_NEWTON_STEPS = 3
#: Weight (relative to the largest diagonal entry of H, plus 1) pinning the height of a UAV whose height is
#: known: its z step is then below 1e-10 of what the ranges pull, and z is reset to the height after every
#: step, so rounding cannot move it.
_PIN = 1e10

#: Up to this many unknowns (50 UAVs) the direct solver works on a dense matrix: building and factorising a
#: sparse one costs more than the whole dense solve there (about 0.5 ms per LM step for a handful of UAVs).
_DENSE_MAX_UNKNOWNS = 150


#: Per-UAV outcome of a joint solve, in the one status vocabulary (:class:`uwbswarm.estimate.Status`):
#: OK, NOT_CONVERGED, INCONSISTENT (its residual test fails, :func:`residual_test`), or UNOBSERVABLE (the
#: UAV's component of the graph reaches too few anchors).
ClusterStatus = Status


class CovarianceMode(Choice):
    """How per-UAV covariances are computed: ``exact`` blocks of H^-1, ``block`` (inverse of the UAV's own
    3x3 block of H: the covariance if its neighbours were known, cheap), or ``none`` (NaN)."""

    __label__ = "covariance mode"

    EXACT = "exact"
    BLOCK = "block"
    NONE = "none"


class LinearSolver(Choice):
    """Linear solver of the normal equations: ``direct`` (SuperLU), ``cg`` (block-Jacobi CG), ``auto``."""

    __label__ = "linear solver"

    AUTO = "auto"
    DIRECT = "direct"
    CG = "cg"


@dataclass(frozen=True, slots=True)
class ClusterFix:
    """Result of one joint epoch solve.

    Attributes
    ----------
    positions : (K, 3) float, m
        NaN for unobservable UAVs.
    covariance : (K, 3, 3) float, m^2
        Per-UAV marginal covariance (see :class:`CovarianceMode`); NaN when not computed or unobservable.
    residuals_anchor : (K, M) float, m
        ``d - z`` per anchor range, NaN where no range.
    inter_edges : (L, 2) int
        The UAV pairs of the inter-UAV ranges used (as in :class:`ClusterLinks`).
    residuals_inter : (L,) float, m
        ``d - z`` per inter-UAV range of ``inter_edges``.
    weights_anchor, weights_inter : (K, M), (L,) float
        Final IRLS weights (1 for ``l2``; near 0 for ranges the robust loss rejected); NaN where no range.
    n_anchor, n_inter : (K,) int
        Anchor and inter-UAV ranges used per UAV.
    status : (K,) int
        :class:`~uwbswarm.estimate.Status` codes (OK, NOT_CONVERGED, INCONSISTENT or UNOBSERVABLE).
    iterations : int
    converged : bool
    cost : float
        Final robust cost (dimensionless).
    """

    positions: FloatArray
    covariance: FloatArray
    residuals_anchor: FloatArray
    inter_edges: IntArray
    residuals_inter: FloatArray
    weights_anchor: FloatArray
    weights_inter: FloatArray
    n_anchor: IntArray
    n_inter: IntArray
    status: IntArray
    iterations: int
    converged: bool
    cost: float


def _robust_cost(u: FloatArray, loss: Loss, c: float) -> float:
    return float(np.sum(loss_rho(u, loss, c)))


def solve_cluster(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    x0: npt.ArrayLike,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float | npt.ArrayLike | None = None,
    loss: Loss | str = Loss.L2,
    loss_scale: float | None = None,
    max_iter: int = 30,
    tol: float = 1e-9,
    covariance: CovarianceMode | str = CovarianceMode.EXACT,
    linear_solver: LinearSolver | str = LinearSolver.AUTO,
    heights: npt.ArrayLike | None = None,
    bias_sigma: tuple[float, npt.ArrayLike] | None = None,
) -> ClusterFix:
    """Solve the positions of K UAVs of one epoch jointly (sparse Levenberg-Marquardt, IRLS robust loss).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (K, M) float, m
        Anchor-UAV ranges, NaN where missing.
    inter_ranges : (K, K) float, m, optional
        UAV-UAV ranges, NaN where missing (see :func:`build_links` for the pair convention). For large
        clusters use :func:`links_from_edges` and :func:`solve_cluster_links`.
    x0 : (K, 3) float, m
        Starting positions (previous epoch, or per-UAV fixes; see :func:`uwbswarm.coop.initial_positions`).
        Non-finite rows are replaced by the mean of the finite ones.
    sigma, sigma_inter : float or (K, M) / (K, K) float, m
        Range standard deviations.
    loss : {"l2", "huber", "cauchy", "tukey"}
    loss_scale : float, optional
        Loss constant in units of sigma (default: the 95 %-efficiency value of the loss).
    max_iter : int
        Maximum LM iterations (each one a Jacobian, a weight refresh and a sparse solve).
    tol : float, m
        Converged when the step is below ``tol`` (max-norm over all coordinates), or when an accepted step
        lowers the cost by less than 1e-12 of it (rounding level); out of iterations, when the last step's
        Mahalanobis length is below 1/1000 of the estimate's standard deviation.
    covariance : {"exact", "block", "none"}
    linear_solver : {"auto", "direct", "cg"}
    heights : (K,) float, m, optional
        Known heights (``--2d``): a UAV with a finite height is solved in x, y only, its z held at it (and
        its covariance's z row and column 0, as in 2-D per-UAV fixes). NaN: z free.
    bias_sigma : (float, float or (K,) float), m, optional
        Deviations of steady range biases, per link and common to each UAV's links, added to the
        covariance through the joint geometry (:func:`bias_floor`); a tag-tag range carries the mean of its
        two UAVs' common biases. None: the noise alone.

    Returns
    -------
    ClusterFix
    """
    links = build_links(anchors, ranges, inter_ranges, sigma=sigma, sigma_inter=sigma_inter)
    return solve_cluster_links(
        links,
        x0=x0,
        loss=loss,
        loss_scale=loss_scale,
        max_iter=max_iter,
        tol=tol,
        covariance=covariance,
        linear_solver=linear_solver,
        heights=heights,
        bias_sigma=bias_sigma,
    )


def solve_cluster_links(
    links: ClusterLinks,
    *,
    x0: npt.ArrayLike,
    loss: Loss | str = Loss.L2,
    loss_scale: float | None = None,
    max_iter: int = 30,
    tol: float = 1e-9,
    covariance: CovarianceMode | str = CovarianceMode.EXACT,
    linear_solver: LinearSolver | str = LinearSolver.AUTO,
    heights: npt.ArrayLike | None = None,
    bias_sigma: tuple[float, npt.ArrayLike] | None = None,
) -> ClusterFix:
    """:func:`solve_cluster` on ranges already collected by :func:`build_links` / :func:`links_from_edges`."""
    lossv = Loss.parse(loss, among=IRLS_LOSSES)
    cov_mode = CovarianceMode.parse(covariance)
    solver = LinearSolver.parse(linear_solver)
    use_direct = solver is LinearSolver.DIRECT or (
        solver is LinearSolver.AUTO and 3 * links.n_uav <= _DIRECT_MAX_UNKNOWNS
    )
    dense = use_direct and 3 * links.n_uav <= _DENSE_MAX_UNKNOWNS
    if max_iter < 0:
        raise ConfigError(f"max_iter is {max_iter}; expected >= 0")
    c = DEFAULT_SCALE[lossv] if loss_scale is None else float(loss_scale)
    if c <= 0:
        raise ConfigError(f"loss_scale is {c}; expected > 0")
    k_count = links.n_uav
    x = np.array(x0, dtype=np.float64, copy=True)
    if x.shape != (k_count, 3):
        raise GeometryError(f"x0 has shape {x.shape}; expected ({k_count}, 3)")
    bad_rows = ~np.all(np.isfinite(x), axis=1)
    if np.all(bad_rows):
        x[:] = links.anchors.mean(axis=0)
    elif np.any(bad_rows):
        x[bad_rows] = x[~bad_rows].mean(axis=0)
    h = np.full(k_count, np.nan)
    if heights is not None:
        h = np.asarray(heights, dtype=np.float64)
        h = np.full(k_count, float(h)) if h.ndim == 0 else h
        if h.shape != (k_count,):
            raise GeometryError(f"heights has shape {h.shape}; expected ({k_count},)")
        if np.isinf(h).any():
            bad = h[np.isinf(h)][0]
            raise GeometryError(f"heights hold {bad}; expected heights in m, or NaN for a free z")
    pinned = np.isfinite(h)
    obs = observable(links)
    # Jitter coincident starts: a zero-length inter-UAV vector has no direction.
    if links.i_uav.size:
        same = np.linalg.norm(x[links.i_uav] - x[links.j_uav], axis=1) < 1e-6
        if np.any(same):
            x[links.j_uav[same]] += 1e-3 * np.array([1.0, 0.7, 0.3])
    x[pinned, 2] = h[pinned]  # after the jitter: a known height is held exactly
    # Unobservable UAVs get a unit prior on their start so H stays invertible; they are reported NaN.
    prior = np.repeat(np.where(obs, 0.0, 1.0), 3)
    pin_rows = 3 * np.flatnonzero(pinned) + 2
    lam, nu = 1e-4, 2.0
    converged = negligible = False
    it = 0
    ne = NormalEquations.from_links(links)
    slot = ne.diag_slot
    u, ga, gi = ne.gradients(x)
    w = irls_weights(u, lossv, c)
    cost = _robust_cost(u, lossv, c)
    while it < max_iter:
        it += 1
        data, g = ne.assemble(u, ga, gi, w)
        diag = np.einsum("kii->ki", data[slot]).ravel()
        pin = np.zeros(3 * k_count)
        pin[pin_rows] = _PIN * (1.0 + float(diag.max(initial=0.0)))
        accepted = False
        step = np.zeros(3 * k_count)
        # After _GAUSS_NEWTON_STEPS, H with the ranges' curvature added (Newton's H for l2; for a robust
        # loss the IRLS H plus that curvature) where it is positive definite, as it is near a minimum:
        # Gauss-Newton's alone converges only linearly where the residuals are large against that curvature
        # (tags near the plane of coplanar anchors, ranges with a common bias): 30+ alternating steps per
        # window on the TIERS case-4 network. Farther out, Gauss-Newton's H.
        h_dense = None
        if use_direct and it > _GAUSS_NEWTON_STEPS:
            full = data + ne.curvature(x, u, w)
            h_full = ne.dense(full) if dense else ne.matrix(full)
            if positive_definite(h_full, prior + pin):
                data = full
                h_dense = h_full if dense else None  # the dense H tested is the one solved with
        if dense and h_dense is None:
            h_dense = ne.dense(data)
        for _ in range(8):
            # Marquardt damping: (H + lambda diag(H)) dx = -g
            damping = lam * diag + prior + pin + 1e-12
            if h_dense is not None:
                damped_h = h_dense.copy()
                damped_h[np.diag_indices(3 * k_count)] += damping
                step = solve_dense(damped_h, -g)
            else:
                damped = data.copy()
                damped[slot, np.arange(3)[:, None], np.arange(3)[:, None]] += damping.reshape(k_count, 3).T
                step = solve_normal(ne.matrix(damped), -g, k_count, use_direct)
            x_new = x + step.reshape(k_count, 3)
            x_new[pinned, 2] = h[pinned]
            cost_new = _robust_cost(ne.residuals(x_new), lossv, c)
            if cost_new <= cost:
                # Nielsen's damping update from the gain ratio (actual / predicted cost reduction):
                # a good quadratic model lowers lambda by up to 3x, a poor one raises it smoothly.
                predicted = 0.5 * float(step @ (damping * step - g))
                rho = (cost - cost_new) / predicted if predicted > 0.0 else 0.0
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
                nu = 2.0
                accepted = True
                break
            lam *= nu
            nu *= 2.0
        # dx^T H dx from (H + D) dx = -g, without forming H dx: -g . dx - dx^T D dx (D the damping, which
        # holds the pins: their z steps are ~0, so they add nothing).
        mahal2 = -float(g @ step) - float(step @ (damping * step))
        small = step.size == 0 or float(np.max(np.abs(step))) < tol
        negligible = mahal2 < _STEP_MAHAL2
        if not accepted:
            converged = small or negligible or cost == 0.0
            break
        # Converged also when an accepted step no longer lowers the cost beyond rounding: along a flat
        # valley (few anchors per UAV) Gauss-Newton converges only linearly and the step can stay above tol.
        stalled = cost - cost_new <= _STALL_RTOL * cost
        x = x_new
        u, ga, gi = ne.gradients(x)
        cost = _robust_cost(u, lossv, c)
        w = irls_weights(u, lossv, c)
        if small or stalled:
            converged = True
            break
    # Out of iterations with a last step the estimate's covariance cannot tell from none: converged.
    converged = converged or negligible
    data, _g = ne.assemble(u, ga, gi, w)
    if pinned.any():
        # A known height is known: pinned in H, then its row and column of the covariance are 0.
        top = _PIN * (1.0 + float(np.einsum("kii->ki", data[slot]).max(initial=0.0)))
        data[slot[pinned], 2, 2] += top
    h_final = ne.dense(data) if dense else ne.matrix(data)
    cov = covariances(h_final, k_count, obs, cov_mode.value)
    if bias_sigma is not None and cov_mode is not CovarianceMode.NONE and obs.any():
        h_dense = h_final if isinstance(h_final, np.ndarray) else h_final.toarray()
        cov = cov + bias_floor(links, x, w, h_dense + np.diag(prior), bias_sigma)
    if pinned.any():
        cov[pinned, 2, :] = 0.0
        cov[pinned, :, 2] = 0.0
    return _pack(links, x, u, w, cov, obs, it, converged, cost, np.where(pinned, 2, 3))


def bias_floor(
    links: ClusterLinks, x: FloatArray, w: FloatArray, h: FloatArray, bias_sigma: tuple[float, npt.ArrayLike]
) -> FloatArray:
    """Per-UAV covariance (K, 3, 3) that steady range biases add to a joint fix: ``G Cov(b) G^T``, G the
    least-squares sensitivity of the positions to each range's bias (``H^-1 J^T W`` per metre, H the
    information of the solve), ``Cov(b) = link² I + S diag(common²) S^T`` with S mapping each UAV's common
    bias onto its ranges: 1 on its anchor ranges, 1/2 on each tag-tag range of it (the two radios' mean).
    The per-UAV floor of the fixes (:func:`uwbswarm.estimate.bias_covariance`) sees a UAV's anchors alone;
    here a common bias also moves the cluster through its tag-tag ranges, alike on both ends (3 anchors per
    UAV, radios 0.1-0.2 m each: OK joint fixes had a mean squared Mahalanobis error of 7-8 for 3)."""
    link, common = bias_sigma
    k, la, li = links.n_uav, links.a_uav.size, links.i_uav.size
    _u, jac = cluster_jacobian(x, links)  # rows already divided by their sigma
    sig = np.concatenate([links.a_sigma, links.i_sigma])
    jw = np.asarray(jac.multiply((w / sig)[:, None]).toarray())  # (R, 3K): per metre of each range
    # (A pseudo-inverse: a direction no range observes, singular in H, moves with no bias.)
    g = np.linalg.pinv(h, hermitian=True) @ jw.T  # (3K, R)
    spread = np.zeros((la + li, k))
    spread[np.arange(la), links.a_uav] = 1.0
    spread[la + np.arange(li), links.i_uav] += 0.5
    spread[la + np.arange(li), links.j_uav] += 0.5
    gs = (g @ spread) * np.broadcast_to(np.asarray(common, dtype=np.float64), (k,))
    full = float(link) ** 2 * (g @ g.T) + gs @ gs.T
    return np.asarray(np.einsum("iaib->iab", full.reshape(k, 3, k, 3)), dtype=np.float64)


def residual_test(links: ClusterLinks, u: FloatArray, w: FloatArray, unknowns: IntArray) -> BoolArray:
    """Per UAV, whether its ranges fail the chi-square test at their sigmas (false-alarm rate
    :data:`~uwbswarm.solvers.robust.DEFAULT_ALPHA`, the per-fix solvers' rate).

    The cluster's ``sum w u²`` over all ranges, on ``sum w - unknowns`` degrees of freedom, is split among
    the UAVs: each gets its anchor ranges and half of each inter-UAV range it is an end of, and their
    degrees of freedom likewise less its own unknowns. A UAV with no degree of freedom left is not tested.
    (The weights are the robust loss's: a range it set aside does not count.)"""
    from scipy.special import chdtri  # (scipy.stats costs 1.5 s to import)

    from uwbswarm.solvers.robust import DEFAULT_ALPHA

    k_count, la = links.n_uav, links.a_uav.size

    def per_uav(values: FloatArray) -> FloatArray:
        # (bincount of no weights is integer: float from the start)
        own = np.bincount(links.a_uav, values[:la], k_count).astype(np.float64)
        ends = np.bincount(links.i_uav, values[la:], k_count) + np.bincount(links.j_uav, values[la:], k_count)
        return own + 0.5 * ends

    t = per_uav(w * u * u)
    dof = per_uav(w) - unknowns
    tested = dof >= 1.0
    out = np.zeros(k_count, dtype=bool)
    out[tested] = t[tested] > chdtri(dof[tested], DEFAULT_ALPHA)
    return out


def _pack(
    links: ClusterLinks,
    x: FloatArray,
    u: FloatArray,
    w: FloatArray,
    cov: FloatArray,
    obs: npt.NDArray[np.bool_],
    it: int,
    converged: bool,
    cost: float,
    unknowns: IntArray | None = None,
) -> ClusterFix:
    """The result of a solve, with each UAV's status: UNOBSERVABLE, NOT_CONVERGED, INCONSISTENT (its
    residual test fails, :func:`residual_test`) or OK. ``unknowns`` (K,): coordinates solved per UAV (3;
    2 where the height is known)."""
    k_count, m_count = links.n_uav, links.anchors.shape[0]
    la = links.a_uav.size
    res_a = np.full((k_count, m_count), np.nan)
    wa = np.full((k_count, m_count), np.nan)
    res_a[links.a_uav, links.a_anchor] = u[:la] * links.a_sigma
    wa[links.a_uav, links.a_anchor] = w[:la]
    n_anchor = np.bincount(links.a_uav, minlength=k_count).astype(np.int64)
    n_inter = np.bincount(links.i_uav, minlength=k_count) + np.bincount(links.j_uav, minlength=k_count)
    ok_code = ClusterStatus.OK if converged else ClusterStatus.NOT_CONVERGED
    status = np.where(obs, int(ok_code), int(ClusterStatus.UNOBSERVABLE)).astype(np.int64)
    free = np.full(k_count, 3, np.int64) if unknowns is None else unknowns
    fails = residual_test(links, u, w, free) & (status == ClusterStatus.OK)
    status[fails] = int(ClusterStatus.INCONSISTENT)
    return ClusterFix(
        positions=np.where(obs[:, None], x, np.nan),
        covariance=cov,
        residuals_anchor=res_a,
        inter_edges=np.stack([links.i_uav, links.j_uav], axis=1),
        residuals_inter=u[la:] * links.i_sigma,
        weights_anchor=wa,
        weights_inter=w[la:].copy(),
        n_anchor=n_anchor,
        n_inter=n_inter.astype(np.int64),
        status=status,
        iterations=it,
        converged=converged,
        cost=cost,
    )
