"""Anchor positions and per-node delays from inter-node ranges: a static network surveys itself.

Each link l between nodes a and b has a robust mean range m_l with standard error s_l
(:mod:`uwbswarm.calibration.links`). The model is::

    m_l = |p_a - p_b| + delta_a + delta_b + e_l,    e_l ~ N(0, s_l^2 + tau^2)

with the positions p (D = 2 or 3 coordinates), one delay delta per node (the antenna and processing delays
every two-way range of that radio carries) and tau the scatter between links beyond their own noise
(antenna patterns, multipath that is steady over the recording), estimated from the residuals. The ranges
fix the layout only up to a rigid motion and a reflection, so a gauge is chosen:

* ``nodes`` (default): node a at the origin, node b on +x, node c in the xy-plane with y > 0 and, in 3-D,
  the first node off that plane at z > 0: those coordinates are not estimated;
* surveyed points: the same solve, then the rigid motion (and, if it fits better, the reflection) that best
  maps the nodes with a surveyed position onto them (Kabsch). The survey resolves the reflection.

The solve:

1. classical multidimensional scaling (MDS) of the link means (a missing link by its shortest path through
   the network) gives the start; when no dimension is asked for, both are solved and 3-D is kept only when it
   determines every node and lowers the chi-square significantly (:func:`_choose_dim`);
2. one robust solve on the nodes that can be placed (:mod:`uwbswarm.calibration.network_robust`): a
   robust trust-region least-squares fit (``scipy.optimize.least_squares``, sparse Jacobian; the trust
   region takes the place of Levenberg-Marquardt's damping) with passes of a one-sided Cauchy loss (NLOS
   only lengthens a range) that also re-place stuck nodes; one-sided link tests (:func:`reject_limits`:
   a good link of a network is lost once in 1 / REJECT_ALPHA_LONG calibrations); and a consensus step that
   moves a node a minimal set of its links puts where more links fit. The final fit is plain least squares
   on the kept links, so it keeps the full efficiency on clean data. With ``auto`` delays, one per node is
   kept only when it predicts each link from the others better than a common one (:func:`_choose_delays`);
3. what the links do not determine is reported rather than guessed: a node with fewer than D (+ 1 with
   delays) links, or in the null space of the Jacobian, is left out (positions NaN); a node whose links all
   come from nodes on one line (2-D) or plane (3-D), so that its mirror image across them fits the ranges
   within :data:`FLIP_CHI2`, is flagged flip-ambiguous; and the global reflection the gauge picked is said.

The model, its Jacobian, the gauge and the start are in :mod:`uwbswarm.calibration.network_model`.
The covariance of each node is the inverse Fisher information of the final fit in the chosen gauge (the
gauge's fixed coordinates have zero variance by construction) with the estimated tau.

With range times, nodes that move are found first (:mod:`uwbswarm.calibration.motion`) and only the ranges
from before their motion enter the link means: the layout is the one at the start. Ranges that are not
finite, not positive or beyond the rated range are left out and counted.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.calibration.links import MAX_RANGE_M, link_means, usable
from uwbswarm.calibration.network_model import (
    DelayModel,
    _gauge_fixed,
    _jacobian,
    _layout,
    _link_sd,
    _links_needed,
    _residual,
)
from uwbswarm.calibration.network_robust import (
    FLIP_CHI2,
    REJECT_Z,
    reject_limits,
)
from uwbswarm.calibration.network_solve import (
    _check_node_delays,
    _choose_delays,
    _choose_dim,
    _misfit_factor,
    _solve,
)
from uwbswarm.calibration.network_subsets import REJECT_ALPHA_LONG, REJECT_ALPHA_SHORT
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import position_columns

if TYPE_CHECKING:
    import pandas as pd

    from uwbswarm.io.biases import RangeBiases
    from uwbswarm.io.tables import Anchors, InterRangeTable

log = logging.getLogger(__name__)

#: An alignment onto surveyed points whose RMS is this fraction of the median link length, or more, is
#: warned: a survey of these nodes misses by about the links' noise (0.13 m against 4.9 m links on TIERS case
#: 4), while the points of other nodes miss by about the layout's size (2.7 to 3.8 m there, the ids shuffled).
ALIGNMENT_WARN_FRACTION = 0.1

__all__ = [
    "ALIGNMENT_WARN_FRACTION",
    "FLIP_CHI2",
    "REJECT_ALPHA_LONG",
    "REJECT_ALPHA_SHORT",
    "REJECT_Z",
    "DelayModel",
    "NetworkCalibration",
    "calibrate_anchors",
    "calibrate_network",
    "network_fisher",
    "reject_limits",
]


@dataclass(frozen=True, slots=True)
class NetworkCalibration:
    """What :func:`calibrate_network` returns (node indices as given; ids in the table-level wrapper).

    Attributes
    ----------
    positions : (N, 3) float64, m
        Node positions in the gauge (z = 0 in 2-D); NaN for a node the links do not determine.
    covariance : (N, 3, 3) float64, m²
        Their covariance in the gauge (NaN where not determined; the z variance is NaN in 2-D).
    delays : (N,) float64, m
        Per-node delays (0 when not estimated; NaN where not determined).
    delay_sigma : (N,) float64, m
    dim : int
        2 or 3.
    gauge : tuple of int
        The gauge nodes (a, b, c[, d]) of the solve.
    aligned : bool
        Whether the result was moved onto surveyed points.
    reflected : bool
        Whether that alignment needed a reflection of the solve's frame.
    determined : (N,) bool
    flip_ambiguous : (N,) bool
        Nodes whose mirror image across their neighbours fits the ranges as well.
    link_a, link_b : (L,) int64
        Every link (node indices).
    link_mean, link_residual : (L,) float64, m
        Its mean range and the residual of the fit (NaN for links of undetermined nodes).
    link_std_error : (L,) float64, m
    rejected : (L,) bool
        Links rejected as outliers.
    tau : float, m
        Scatter between links beyond their own noise, estimated.
    rms_m : float
        RMS residual of the kept links.
    alignment_rms_m : float
        RMS distance to the surveyed points after the alignment (NaN without).
    moving : (N,) bool
        Nodes found moving (:mod:`uwbswarm.calibration.motion`): only their ranges from before the motion
        are used, so their positions are those at the start.
    moved_at : (N,) float64, s
        When each moving node started moving (the range table's clock); NaN for the others.
    link_cut : (L,) float64, s
        Time from which a link's ranges were left out (a node of it moved); inf for a link used whole.
    ranges_left_out : int
        Ranges not finite, not positive or beyond MAX_RANGE_M: left out before anything else.
    ids : (N,) int64
        Node ids (the indices unless the table-level :func:`calibrate_anchors` named them).
    notes : list of str
        What was decided and why, as sentences.
    """

    ids: IntArray
    positions: FloatArray
    covariance: FloatArray
    delays: FloatArray
    delay_sigma: FloatArray
    dim: int
    gauge: tuple[int, ...]
    aligned: bool
    reflected: bool
    determined: BoolArray
    flip_ambiguous: BoolArray
    link_a: IntArray
    link_b: IntArray
    link_mean: FloatArray
    link_residual: FloatArray
    link_std_error: FloatArray
    rejected: BoolArray
    tau: float
    rms_m: float
    alignment_rms_m: float
    notes: list[str] = field(default_factory=list)
    moving: BoolArray = field(default_factory=lambda: np.zeros(0, bool))
    moved_at: FloatArray = field(default_factory=lambda: np.zeros(0))
    link_cut: FloatArray = field(default_factory=lambda: np.zeros(0))
    ranges_left_out: int = 0

    @property
    def sigma(self) -> FloatArray:
        """(N, 3) standard deviation of each coordinate, m."""
        return np.sqrt(np.clip(np.diagonal(self.covariance, axis1=1, axis2=2), 0.0, None))

    def anchors_frame(self) -> pd.DataFrame:
        """The anchors table of the determined nodes: anchor_id (node id), x, y, z, sigma_x, sigma_y,
        sigma_z (m), cov_xy, cov_xz, cov_yz (m²), delay_m, flip_ambiguous."""
        import pandas as pd

        ok = self.determined
        return pd.DataFrame(
            {
                "anchor_id": self.ids[ok],
                **position_columns(self.positions[ok], self.covariance[ok]),
                "delay_m": self.delays[ok],
                "flip_ambiguous": self.flip_ambiguous[ok],
            }
        )

    def biases(self) -> RangeBiases:
        """The node delays as a bias table (one anchor row per determined node)."""
        from uwbswarm.io.biases import RangeBiases

        ok = self.determined
        nan = np.full(int(ok.sum()), np.nan)
        return RangeBiases(self.ids[ok].astype(np.float64), nan, nan, self.delays[ok], self.delay_sigma[ok])


def network_fisher(
    positions: npt.ArrayLike,
    node_a: npt.ArrayLike,
    node_b: npt.ArrayLike,
    std_error: npt.ArrayLike,
    gauge: tuple[int, ...],
    *,
    delays: DelayModel | str = DelayModel.NODE,
) -> tuple[FloatArray, IntArray]:
    """Fisher information of a network calibration at known positions, in the ``nodes`` gauge.

    Parameters
    ----------
    positions : (N, D) float, m
        True positions, already in the gauge (node a at 0, b on +x, ...).
    node_a, node_b : (L,) int
    std_error : (L,) float, m
        Standard deviation of each link's mean.
    gauge : tuple of int
        (a, b[, c]) as :func:`calibrate_network` uses them.
    delays : DelayModel or str

    Returns
    -------
    fisher : (P, P) float64
        For the free coordinates then the delays.
    index : (N, D) int64
        Parameter index of each coordinate (-1 where the gauge fixes it).
    """
    x = np.asarray(positions, dtype=np.float64)
    n, dim = x.shape
    a = np.asarray(node_a, dtype=np.int64)
    b = np.asarray(node_b, dtype=np.int64)
    lay = _layout(n, dim, _gauge_fixed(n, dim, gauge), DelayModel.parse(delays), np.ones(n, bool))
    j = _jacobian(x, a, b, 1.0 / np.asarray(std_error, dtype=np.float64), lay).toarray()
    return j.T @ j, lay.index


def _flip_ambiguous(x: FloatArray, a: IntArray, b: IntArray, sd: FloatArray, active: BoolArray) -> BoolArray:
    """Nodes whose mirror across the best line (2-D) or plane (3-D) of their neighbours fits within
    FLIP_CHI2 of the links' chi-square."""
    n, dim = x.shape
    out = np.zeros(n, bool)
    for i in np.flatnonzero(active):
        mine = (a == i) | (b == i)
        nb = np.where(a[mine] == i, b[mine], a[mine])
        if len(nb) == 0:
            continue
        q = x[nb]
        c = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - c, full_matrices=True)
        normal = vt[dim - 1] if len(nb) >= dim else vt[-1]
        h = float((x[i] - c) @ normal)
        mirror = x[i] - 2.0 * h * normal
        change = np.linalg.norm(mirror - q, axis=1) - np.linalg.norm(x[i] - q, axis=1)
        out[i] = float(np.sum((change / sd[mine]) ** 2)) < FLIP_CHI2
    return out


def calibrate_network(
    node_a: npt.ArrayLike,
    node_b: npt.ArrayLike,
    range_m: npt.ArrayLike,
    n_nodes: int,
    *,
    dim: int | None = None,
    gauge: tuple[int, ...] | None = None,
    surveyed: npt.ArrayLike | None = None,
    delays: DelayModel | str = DelayModel.AUTO,
    ids: npt.ArrayLike | None = None,
    t: npt.ArrayLike | None = None,
    motion: bool = True,
) -> NetworkCalibration:
    """Node positions, delays and covariances from inter-node ranges (see the module docstring).

    Parameters
    ----------
    node_a, node_b : (R,) int
        Node indices of each range, 0 .. n_nodes - 1.
    range_m : (R,) float, m
    n_nodes : int
    dim : {2, 3} or None
        None: chosen from the MDS eigenvalues.
    gauge : tuple of int, optional
        (a, b, c) node indices of the ``nodes`` gauge; default the first nodes that make a good triangle.
    surveyed : (N, 3) float, m, optional
        Surveyed positions, NaN rows for nodes without: the result is moved onto them (at least 2 nodes in
        2-D, 3 in 3-D).
    delays : DelayModel or str
        ``auto`` (default), ``node``, ``common`` or ``none`` (ranges taken as unbiased); see DelayModel.
    ids : (N,) int, optional
        Node ids, for the result and its notes (default the indices).
    t : (R,) float, s, optional
        Time of each range: with ``motion``, nodes that move are found and only the ranges from before
        their motion are used (:func:`uwbswarm.calibration.static_parts`). Without times every range is
        taken as measured in one layout.
    motion : bool
        Look for moving nodes (needs ``t``).

    Returns
    -------
    NetworkCalibration
    """
    if dim not in (None, 2, 3):
        raise ConfigError(f"--dim must be 2 or 3; got {dim}")
    delays = DelayModel.parse(delays)
    names = np.arange(n_nodes, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
    if names.shape != (n_nodes,):
        raise ConfigError(f"{names.shape[0]} ids for {n_nodes} nodes")

    def listed(sel: BoolArray) -> str:
        return ", ".join(str(int(v)) for v in names[sel])

    notes: list[str] = []
    na = np.asarray(node_a, dtype=np.int64)
    nb = np.asarray(node_b, dtype=np.int64)
    rm = np.asarray(range_m, dtype=np.float64)
    good = usable(rm) if na.shape == rm.shape else np.ones(rm.shape, bool)
    left_out = int((~good).sum())
    if left_out:
        notes.append(
            f"{left_out} of {len(rm)} ranges left out: {int((~np.isfinite(rm)).sum())} not finite, "
            f"{int((rm <= 0).sum())} zero or negative, {int((rm >= MAX_RANGE_M).sum())} beyond "
            f"{MAX_RANGE_M:.0f} m (the rated range)"
        )
    moving = np.zeros(n_nodes, bool)
    moved_at = np.full(n_nodes, np.nan)
    cut: FloatArray | None = None
    if t is not None and motion:
        from uwbswarm.calibration.motion import static_parts

        parts = static_parts(t, na, nb, rm, n_nodes)
        moving, moved_at = parts.moving, parts.moved_at
        na, nb, rm = na[parts.keep], nb[parts.keep], rm[parts.keep]
        cut = parts.link_cut
        if moving.any():
            t0 = float(np.min(np.asarray(t, dtype=np.float64)))
            when = ", ".join(f"{names[i]} at {moved_at[i] - t0:.1f} s" for i in np.flatnonzero(moving))
            notes.append(
                f"{'node' if moving.sum() == 1 else 'nodes'} {listed(moving)} "
                f"{'moves (most of its' if moving.sum() == 1 else 'move (most of their'} links leave their "
                f"starting level; {when} "
                f"from the start): only the {int(np.isfinite(cut).sum())} links' ranges from before the "
                f"motion are used ({int((~parts.keep).sum())} of {len(parts.keep)} ranges left out), and "
                "the layout is the one at the start"
            )
        elif parts.link_deviates.any():
            pairs = ", ".join(
                f"{names[i]}-{names[j]}"
                for i, j in zip(
                    parts.link_a[parts.link_deviates], parts.link_b[parts.link_deviates], strict=True
                )
            )
            notes.append(
                f"no node moves; links {pairs} change level in time without a node moving (multipath): "
                "used whole"
            )
    links = link_means(na, nb, rm, n_nodes)
    if cut is None or len(cut) != len(links.a):
        cut = np.full(len(links.a), np.inf)
    active = np.zeros(n_nodes, bool)
    active[links.a] = True
    active[links.b] = True
    if active.sum() < 3:
        raise GeometryError(
            f"inter-node ranges link only {int(active.sum())} nodes; a layout needs 3 or more"
            + (
                f" ({left_out} ranges not usable: not finite, not positive or beyond {MAX_RANGE_M:.0f} m)"
                if left_out
                else ""
            )
        )
    linked = active.copy()
    if gauge is not None:
        bad = [g for g in gauge if not (0 <= g < n_nodes and active[g])]
        if len(set(gauge)) != len(gauge) or len(gauge) != 3 or bad:
            raise ConfigError(f"the gauge needs 3 distinct linked nodes; got {gauge}")
    first = DelayModel.COMMON if delays is DelayModel.AUTO else delays
    if dim is None:
        dim, trial = _choose_dim(links, n_nodes, active, gauge, first, notes)
    else:
        trial = _solve(links, n_nodes, dim, active, gauge, first)
    if delays is DelayModel.AUTO:
        delays, trial = _choose_delays(links, n_nodes, dim, active, gauge, trial, notes)
    elif delays is DelayModel.NODE:
        _check_node_delays(links, n_nodes, dim, gauge, trial, notes)
    active, x, dvec, cov, dsig = trial.active, trial.x, trial.delays, trial.cov, trial.delay_sigma
    g, tau, rejected, used = trial.gauge, trial.tau, trial.rejected, trial.used
    misfit = _misfit_factor(links, n_nodes, dim, trial, delays)
    if misfit > 1.0:
        cov, dsig = cov * misfit, dsig * np.sqrt(misfit)
        notes.append(
            f"the links' leave-one-out prediction errors are {np.sqrt(misfit):.1f} times what the fit "
            "expects (a model the links do not follow): every sigma is scaled up by that"
        )
    if (~active & linked).any():
        deg = np.bincount(links.a, minlength=n_nodes) + np.bincount(links.b, minlength=n_nodes)
        need = _links_needed(dim, delays)
        counts = ", ".join(f"{names[i]} has {deg[i]}" for i in np.flatnonzero(~active & linked))
        notes.append(
            f"nodes {listed(~active & linked)} are not determined by the links and are left out: a node "
            f"needs {need} links to placed nodes, not all on one line{' or plane' if dim == 3 else ''}, for "
            f"its {dim}-D place{' and delay' if need > dim else ''} ({counts} links in all)"
        )
    a, b = links.a, links.b
    sd = _link_sd(links.std_error, tau)
    resid = np.full(len(a), np.nan)
    resid[used] = _residual(x, dvec, a[used], b[used], links.mean[used])
    kept = used & ~rejected
    flips = _flip_ambiguous(x, a[kept], b[kept], sd[kept], active)
    if flips.any():
        notes.append(
            f"nodes {listed(flips)} are flip-ambiguous: their mirror image "
            "across their neighbours fits the ranges as well"
        )
    if rejected.any():
        z_long, z_short = reject_limits(int(used.sum()))
        pairs = ", ".join(f"{names[i]}-{names[j]}" for i, j in zip(a[rejected], b[rejected], strict=True))
        notes.append(
            f"links rejected as outliers (studentised residual above {z_long:.2f} long or {z_short:.2f} "
            f"short: a good link of these {int(used.sum())} is lost once in "
            f"{1 / REJECT_ALPHA_LONG:.0f} calibrations): {pairs}"
        )
    pos = np.full((n_nodes, 3), np.nan)
    pos[active, :dim] = x[active]
    if dim == 2:
        pos[active, 2] = 0.0
    cov3 = np.full((n_nodes, 3, 3), np.nan)
    cov3[active] = 0.0
    blocks = np.einsum("iaib->iab", cov)  # each node's own (D, D)
    cov3[np.ix_(active, np.arange(dim), np.arange(dim))] = blocks[active]
    if dim == 2:
        cov3[active, 2, 2] = np.nan  # a 2-D layout says nothing about heights: z = 0 is the model's
    gn = [int(names[i]) for i in g]
    gauge_text = f"node {gn[0]} at the origin, node {gn[1]} on +x, node {gn[2]} in the xy-plane at y > 0" + (
        f", node {gn[3]} at z > 0" if dim == 3 else ""
    )
    rms = float(np.sqrt(np.mean(resid[kept] ** 2))) if kept.any() else float("nan")
    aligned, reflected, align_rms = False, False, float("nan")
    if surveyed is None:
        notes.append(
            f"ranges fix the layout up to a rigid motion and a reflection: gauge {gauge_text} (the mirror "
            "image fits the ranges as well)"
        )
    else:
        pos, cov3, reflected, align_rms = _align(
            pos, cov3, np.asarray(surveyed, dtype=np.float64), dim, active, cov
        )
        aligned = True
        notes.append(
            f"ranges fix the layout up to a rigid motion and a reflection: solved with {gauge_text}, then "
            f"moved onto the surveyed points (RMS {align_rms:.3f} m"
            + (", with a reflection: the survey resolves the mirror)" if reflected else ")")
        )
        scale = float(np.median(links.mean[kept])) if kept.any() else float("nan")
        if align_rms > ALIGNMENT_WARN_FRACTION * scale:
            said = (
                f"the surveyed points do not fit the layout: aligned at RMS {align_rms:.3g} m, against links "
                f"of median length {scale:.3g} m that fit to {rms:.3g} m RMS (other nodes' points, another "
                "frame or other units?)"
            )
            notes.append(said)
            log.warning("%s", said)
    dout = np.where(active, dvec, np.nan)
    dsig_out = np.where(active, dsig, np.nan)
    return NetworkCalibration(
        names,
        pos,
        cov3,
        dout,
        dsig_out,
        dim,
        g,
        aligned,
        reflected,
        active.copy(),
        flips,
        a,
        b,
        links.mean,
        resid,
        links.std_error,
        rejected,
        tau,
        rms,
        align_rms,
        notes,
        moving,
        moved_at,
        cut,
        left_out,
    )


def _align(
    pos: FloatArray, cov: FloatArray, surveyed: FloatArray, dim: int, active: BoolArray, joint: FloatArray
) -> tuple[FloatArray, FloatArray, bool, float]:
    """Rigid motion (reflection allowed) of the layout onto the surveyed points (Kabsch on the active
    nodes with a survey): positions, their covariances in the surveyed frame, whether reflected, RMS
    residual.

    The solve's covariance ``joint`` (N, D, N, D) is that of its gauge (node a fixed, ...). In the surveyed
    frame the fitted motion takes out the rigid part of every error, as the surveyed nodes see it:
    ``dy = R S dx`` with ``S = I - G (G^T W G)^-1 G^T W``, G the layout's infinitesimal rigid motions and W
    the surveyed nodes (the S-transformation of geodetic networks), so ``C = R S C_gauge S^T R^T``. The
    gauge nodes' zero sigmas were the gauge's, not the survey's: TIERS case 4 aligned on nodes 1-4 put
    node 1 at sigma 0 and 0.06 m from its mocap place."""
    if surveyed.shape != pos.shape:
        raise ConfigError(f"surveyed positions have shape {surveyed.shape}; expected {pos.shape}")
    have = active & np.isfinite(surveyed).all(axis=1)
    if have.sum() < dim:
        raise ConfigError(
            f"aligning a {dim}-D layout needs {dim} surveyed nodes or more; {int(have.sum())} given"
        )
    p, q = pos[have, :dim], surveyed[have, :dim]
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    rot = (u @ vt).T  # may be a reflection: ranges cannot tell, the survey can
    reflected = bool(np.linalg.det(rot) < 0)
    out = pos.copy()
    out[:, :dim] = (pos[:, :dim] - pc) @ rot.T + qc
    if dim == 2:
        out[active, 2] = float(np.mean(surveyed[have, 2]))
    n = len(pos)
    x = np.where(active[:, None], pos[:, :dim], 0.0)
    # G: D translations, then the rotations about the surveyed centroid (2-D: one; 3-D: three).
    g = [np.tile(np.eye(dim)[k], n) for k in range(dim)]
    centred = x - pc
    if dim == 2:
        g.append(np.column_stack([-centred[:, 1], centred[:, 0]]).ravel())
    else:
        for axis in np.eye(3):
            g.append(np.cross(axis, centred).ravel())
    gm = np.stack(g, axis=1) * np.repeat(active, dim)[:, None]
    w = np.repeat(have, dim).astype(np.float64)
    s_mat = np.eye(n * dim) - gm @ np.linalg.solve(gm.T @ (w[:, None] * gm), (w[:, None] * gm).T)
    c = joint.reshape(n * dim, n * dim)
    aligned = (s_mat @ c @ s_mat.T).reshape(n, dim, n, dim)
    own = np.einsum("iaib->iab", aligned)
    cov_out = cov.copy()
    cov_out[active, :dim, :dim] = np.einsum("ij,njk,lk->nil", rot, own[active], rot)
    if dim == 2 and have.sum() > 1 and np.ptp(surveyed[have, 2]) > 0:
        # A 2-D layout puts every node at the surveyed nodes' mean height; how far their own heights lie
        # from it is what a node's height may be off by (empty sigma_z claimed it known exactly).
        cov_out[active, 2, 2] = float(np.var(surveyed[have, 2], ddof=1))
    if dim == 3:
        cov_out[active] = np.einsum("ij,njk,lk->nil", rot, own[active], rot)
    rms = float(np.sqrt(np.mean(np.sum((out[have, :dim] - q) ** 2, axis=1))))
    return out, cov_out, reflected, rms


def calibrate_anchors(
    inter: InterRangeTable,
    *,
    dim: int | None = None,
    gauge: tuple[int, int, int] | None = None,
    surveyed: Anchors | None = None,
    delays: DelayModel | str = DelayModel.AUTO,
    source: str = "inter-node ranges",
    motion: bool = True,
) -> NetworkCalibration:
    """:func:`calibrate_network` on an inter-node range table, by node id.

    Parameters
    ----------
    inter : InterRangeTable
        Columns t|epoch, node_a, node_b, range_m (every channel pooled).
    dim : {2, 3} or None
    gauge : (3,) node ids, optional
        Node at the origin, node on +x, node in the xy-plane.
    surveyed : Anchors, optional
        Surveyed positions of some nodes (by id): the result is moved onto them.
    delays : DelayModel or str
    source : str
        Name of the table in error messages.
    motion : bool
        Find nodes that move and use only their ranges from before (needs a ``t`` column, s).

    Returns
    -------
    NetworkCalibration
        With ``ids`` the node ids.
    """

    f = inter.frame
    ids = np.unique(np.concatenate([f["node_a"].to_numpy(np.int64), f["node_b"].to_numpy(np.int64)]))
    if len(ids) < 3:
        raise GeometryError(f"{source}: ranges between {len(ids)} nodes; a layout needs 3 or more")
    a = np.searchsorted(ids, f["node_a"].to_numpy(np.int64))
    b = np.searchsorted(ids, f["node_b"].to_numpy(np.int64))
    g = None
    if gauge is not None:
        missing = [i for i in gauge if i not in ids]
        if missing:
            raise ConfigError(f"--gauge nodes {missing} have no range in {source} (nodes {ids.tolist()})")
        if len(set(gauge)) != len(gauge):
            raise ConfigError(f"--gauge {','.join(map(str, gauge))}: the gauge needs distinct nodes")
        g = tuple(int(np.searchsorted(ids, i)) for i in gauge)
    surv = None
    if surveyed is not None:
        surv = np.full((len(ids), 3), np.nan)
        known = np.isin(surveyed.ids, ids)
        surv[np.searchsorted(ids, surveyed.ids[known])] = surveyed.positions[known]
    times = f["t"].to_numpy(np.float64) if "t" in f.columns else None
    if times is None and motion:
        log.info("%s: no t column; every range is taken as measured in one layout", source)
    r = f["range_m"].to_numpy(np.float64)
    solve = functools.partial(
        calibrate_network, a, b, r, len(ids), gauge=g, delays=delays, ids=ids, t=times, motion=motion
    )
    try:
        out = solve(dim=dim, surveyed=surv)
        if out.dim == 3 and surveyed is None:
            out = _planar_if_flat(out, solve(dim=2))
    except (GeometryError, ConfigError) as err:
        # One line that names the input: what was wrong with the ranges of which file.
        raise type(err)(f"{source}: {err}") from err
    return dataclasses.replace(out, gauge=tuple(int(ids[i]) for i in out.gauge))


#: A 3-D layout whose heights a planar one fits as well as this (the F-test of the heights the gauge leaves
#: free, against the 3-D fit's own residual scatter) has heights the links do not determine.
PLANAR_ALPHA = 0.001


def _planar_if_flat(solid: NetworkCalibration, flat: NetworkCalibration) -> NetworkCalibration:
    """The planar layout ``flat`` in 3-D when it fits the links as well as the 3-D one ``solid`` (else
    ``solid``): then the heights are noise and biases. Over a nearly coplanar network a height changes the
    ranges only to second order, so a link biased long lifts its nodes off the plane: TIERS case 4, eight
    nodes on a floor, came out 1.2-3.3 m up at sigmas of 0.5-0.9 m (2-4 sigma off), and a planar fit is no
    worse (F = 1.1 on 5 and 9 degrees of freedom). The test compares both fits on the links the 3-D one
    kept (a plane that must reject a link to fit is no fit), with the degrees of freedom of the nodes it
    placed. Written as the plane instead (z = 0), each node's height gets the deviation of
    :func:`_height_sigma`, and what the 3-D solve found otherwise is said."""
    from scipy.special import fdtrc

    if len(solid.link_a) != len(flat.link_a) or not np.array_equal(solid.determined, flat.determined):
        return solid
    keep = ~solid.rejected & np.isfinite(solid.link_residual) & np.isfinite(flat.link_residual)
    rss3 = float(np.sum(solid.link_residual[keep] ** 2))
    rss2 = float(np.sum(flat.link_residual[keep] ** 2))
    n = int(solid.determined.sum())
    d = solid.delays[solid.determined]
    n_delays = 0 if not np.any(d) else (1 if np.allclose(d, d[0]) else n)
    heights = n - 3  # the 3-D gauge fixes three heights
    left = int(keep.sum()) - (3 * n - 6 + n_delays)
    if heights < 1 or left < 1 or rss3 <= 0.0:
        return solid
    f = max(rss2 - rss3, 0.0) / heights / (rss3 / left)
    p = float(fdtrc(heights, left, f))
    if p < PLANAR_ALPHA:
        return solid
    cov = flat.covariance.copy()
    sz = _height_sigma(flat, solid)
    cov[:, 2, :] = 0.0
    cov[:, :, 2] = 0.0
    cov[:, 2, 2] = np.where(flat.determined, sz**2, np.nan)
    positions = flat.positions.copy()
    positions[flat.determined, 2] = 0.0
    free = sz[np.isfinite(sz)]
    notes = [
        *flat.notes,
        f"the heights are not determined: a planar layout fits the links as well (RMS {flat.rms_m:.3f} m "
        f"against {solid.rms_m:.3f} m in 3-D; F = {f:.2g} on {heights} and {left} degrees of freedom, "
        f"p = {p:.2g}), so heights off the plane would be the links' biases. Written as the plane (z = 0), "
        f"each sigma_z the larger of the height its links would not notice and its height in the 3-D fit "
        f"({free.min():.2f}-{free.max():.2f} m); --dim 2, or surveyed heights, state them",
    ]
    names = solid.ids
    said = []
    if (solid.rejected & ~flat.rejected).any():
        pairs = ", ".join(
            f"{names[i]}-{names[j]}"
            for i, j in zip(
                solid.link_a[solid.rejected & ~flat.rejected],
                solid.link_b[solid.rejected & ~flat.rejected],
                strict=True,
            )
        )
        said.append(f"rejected links {pairs}")
    if solid.flip_ambiguous.any():
        said.append(
            f"nodes {', '.join(str(names[i]) for i in np.flatnonzero(solid.flip_ambiguous))} flip-ambiguous"
        )
    if said:
        notes.append(f"the 3-D solve (not written) also found: {'; '.join(said)}")
    return dataclasses.replace(flat, dim=3, positions=positions, covariance=cov, notes=notes)


def _height_sigma(flat: NetworkCalibration, solid: NetworkCalibration) -> FloatArray:
    """Per node of a planar layout, the deviation of its height off the plane: the larger of

    * the height its links would not notice: a node h off the plane lengthens a link of length d by about
      ``h² / (2 d)``, so its links' chi-square (at the planar fit's own link scatter s) grows by
      ``h⁴ sum 1 / (4 d² s²)``; the height at which that reaches the 95 % point of chi-square(1), over
      1.96. (The other nodes held: a refit that lets them and the delays take some of it up notices less,
      so this alone is too small; hence the second.)
    * its distance from the best-fit plane of the 3-D layout, which fits the links as well: the data allow
      it there.

    Every node gets one, the 3-D gauge's too: the plane is the nodes' common one, not that of three."""
    from scipy.special import chdtri

    keep = ~flat.rejected & np.isfinite(flat.link_residual)
    s2 = float(np.mean(flat.link_residual[keep] ** 2)) if keep.any() else np.nan
    length = np.maximum(flat.link_mean, 1e-3)
    w = np.where(keep, 1.0 / (4.0 * length**2), 0.0)
    n = len(flat.ids)
    per_node = np.bincount(flat.link_a, w, n) + np.bincount(flat.link_b, w, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        h95 = (chdtri(1, 0.05) * s2 / per_node) ** 0.25
    quartic = np.where(per_node > 0, h95 / 1.96, np.nan)
    placed = solid.determined & np.isfinite(solid.positions).all(axis=1)
    lifted = np.full(n, np.nan)
    if placed.sum() >= 3:
        x = solid.positions[placed]
        centre = x.mean(axis=0)
        normal = np.linalg.svd(x - centre)[2][-1]
        lifted[placed] = np.abs((x - centre) @ normal)
    return np.asarray(np.fmax(quartic, lifted), dtype=np.float64)
