"""The estimate contract: positions of tags over time with covariance and status, one status vocabulary.

Every estimator of uwbswarm (the per-epoch solvers, the joint cluster solve, the trackers, the live
pipeline) ends in an :class:`Estimates` on a grid of N output times (or epochs) by K tags, and every writer
(CSV, Parquet, NDJSON, TUM, bags) and evaluation reads that one type. Its long form, one row per time and
tag, is the estimate table:

==========================  ====================================================================
column                      meaning
==========================  ====================================================================
``t`` or ``epoch``          the key: seconds in the input's own time base, or the epoch number
``tag_id``                  the tag (1-based as in the range table)
``channel``                 only when the estimates are per channel
``x, y, z``                 position, m (NaN only where no estimate exists)
``sigma_x, sigma_y, sigma_z``  standard deviations, m
``cov_xy, cov_xz, cov_yz``  covariances, m²
``qx, qy, qz, qw``          orientation quaternion (rigid-body poses only)
``vx, vy, vz``              velocity, m/s (tracked estimates only)
``n_ranges``                ranges the estimate used at that row
``status``                  the :class:`Status` name (``OK``, ``TOO_FEW_RANGES``, ...)
==========================  ====================================================================

A row that is not OK keeps its best coordinates and a finite, positive-definite covariance; its status says
why it is not to be trusted. The codes are the same integer everywhere (solvers, coop, tracking, live).

:data:`DEFAULT_SIGMA_M` is the range standard deviation every estimator assumes when none is given; it lives
here, on the ground floor, so that every package may use it (``uwbswarm.solvers.DEFAULT_SIGMA_M`` is the
same object).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.errors import ConfigError, GeometryError

if TYPE_CHECKING:
    from collections.abc import Iterator

    import pandas as pd

__all__ = [
    "BIAS_SIGMA_M",
    "CHI2_95",
    "COMMON_BIAS_MEAN_M",
    "COMMON_BIAS_SIGMA_M",
    "DEFAULT_SIGMA_M",
    "ESTIMATE_COLUMNS",
    "MAX_SIGMA_M",
    "MAX_STATED_BIAS_M",
    "MAX_VALLEY_ARC_RAD",
    "MIN_SIGMA_M",
    "RATED_RANGE_M",
    "Estimates",
    "OnlineNoiseScale",
    "Status",
    "bias_covariance",
    "check_stated_bias",
    "fitted_link_spread",
    "inter_range_sigma",
    "layout_extent",
    "link_spread",
    "noise_scale",
    "plausible_max_range",
    "position_columns",
    "seen_unknowns",
    "status_names",
    "valley_bend",
]

#: Range standard deviation assumed when none is given: 0.1 m, the LinkTrack ranging accuracy and the
#: value Xianjia et al. 2021 simulate (their Sec. IV-A, "a conservative value based on the literature").
DEFAULT_SIGMA_M = 0.1

#: Prior standard deviations of uncalibrated steady range biases, m. A two-way range carries the antenna
#: delays of both radios: the tag's is common to all its links, each anchor's (with its mounting, cables and
#: multipath) is the link's own. Uncalibrated delays of radios of this class differ by up to a few
#: nanoseconds of light time per unit, i.e. decimetres, and the real sets this project met show link biases
#: of +0.2 to +0.6 m, mostly shared by a tag's links. A calibration (``uwbswarm calibrate``, the smoother's
#: delay self-calibration) removes what it can measure; then give 0.
BIAS_SIGMA_M = 0.1
COMMON_BIAS_SIGMA_M = 0.25
#: Prior mean of the bias common to a tag's links, m, where the anchors do not determine it (coplanar or
#: clustered anchors): uncalibrated two-way ranges read long. The real sets this project met: the Zhang et
#: al. 2025 static line-of-sight tests +0.09 m (outdoor) and +0.20 m (indoor) at the median, the TIERS
#: recordings +0.24 to +0.63 m per link (+0.36 and +0.44 m per tag), and the issue's "+0.2-0.3 m on several
#: real datasets". Not their mean (about 0.3 m): a prior mean above the true bias pulls a tag over coplanar
#: anchors toward their plane, which costs more than one below it by as much (``benchmarks/bench_honesty.py``,
#: tripods: 1.13 m 3-D on unbiased ranges against 0.75 m with +0.25 m left in).
COMMON_BIAS_MEAN_M = 0.2
#: Largest magnitude of a stated bias common to a tag's links (``--tag-bias``, ``--bias-mean``), m: about
#: seven times the largest the real sets above show per tag (+0.44 m), and the bound a network calibration
#: puts on a node's delay (``calibration.network_model.MAX_DELAY_M``). Beyond it a stated value is a slip of
#: unit or sign, and over coplanar anchors, whose ranges cannot contradict it, it would move every fix by as
#: much with status OK.
MAX_STATED_BIAS_M = 3.0

#: Rated line-of-sight range of the UWB modules, m: two-way ranging radios of this class reach a few hundred
#: metres at most (one vendor's data sheet gives 300 m at its longest-range setting); 500 m bounds them with
#: margin. A longer range is gross: it is dropped before any solve and counted.
RATED_RANGE_M = 500.0

#: The smallest noise scale taken from residuals, m: twice the 1 cm resolution of the ranges.
MIN_SIGMA_M = 0.02
#: The largest noise scale a run may measure from its residuals, m: that scale is robust and about each
#: link's own level, so steady biases and NLOS bursts stay out of it, and real sets read 0.02-0.19 m (TIERS
#: cases 4 and 2, the Zhang outdoor flights). Ten times the radios' rated 0.1 m says the ranges do not
#: belong to these anchors (the tag and anchor columns swapped read 1.99 m on a Zhang flight, its fixes OK
#: about 10 m off), and no covariance at that scale would be honest.
MAX_SIGMA_M = 1.0
#: Fewer residuals than this (after dropping links with one range) leave sigma at its prior.
MIN_RESIDUALS = 30
#: Residuals beyond this many robust deviations are outliers to the noise scale (:func:`noise_scale`): a
#: Gaussian loses 0.006 % of its mass there (a scale 0.0 % low), while NLOS ranges, decimetres to metres
#: long, fall outside it; at 3 the Gaussian's own tails would cost 2.7 % of the variance.
NOISE_TRIM = 4.0


def inter_range_sigma(sigma: float, link: float, common: float | FloatArray) -> float:
    """The deviation a tracker gives a tag-tag range, m: its noise ``sigma``, its link's own steady part
    ``link`` and the mean of its two tags' common biases (a half of each: for alike deviations ``common``,
    the variance ``common² / 2``; with one per tag, the mean of their squares). No bias floor adds those
    biases to a track, which holds its anchor ranges' alone, so they are weighed into the range itself: a
    track pulled to fit tag-tag ranges read long by them said OK metres off (TIERS case 4 in 3-D, a floor
    tag 1.65 m up at sigma_z 0.35 m)."""
    each = np.asarray(common, dtype=np.float64)
    return float(np.sqrt(sigma**2 + link**2 + 0.5 * float(np.mean(each**2))))


def check_stated_bias(option: str, value: float | None) -> None:
    """Raise :class:`~uwbswarm.errors.ConfigError` naming ``option`` unless ``value`` (m) is None or a finite
    bias within :data:`MAX_STATED_BIAS_M`."""
    if value is not None and not (np.isfinite(value) and abs(value) <= MAX_STATED_BIAS_M):
        raise ConfigError(
            f"{option} must be a finite bias within ±{MAX_STATED_BIAS_M:g} m (the radios' delays are "
            f"decimetres; a larger value is a unit or sign slip); got {value}"
        )


class Status(IntEnum):
    """Why an estimate is (or is not) to be trusted: one code per estimate, the same value everywhere.

    Per-epoch solvers give the first that applies in the order of the codes.
    """

    OK = 0
    TOO_FEW_RANGES = 1  #: too few usable ranges (4 in 3-D, 3 in 2-D) or no track yet: no estimate
    SINGULAR = 2  #: the anchors used are collinear (or worse): no estimate
    AMBIGUOUS = 3  #: a mirror image fits as well (coplanar anchors) and no prior resolves it
    ILL_CONDITIONED = 4  #: the geometry barely determines the position (normal matrix condition number)
    NOT_CONVERGED = 5  #: the iteration stopped before converging
    INCONSISTENT = 6  #: the residuals fail the chi-square test at the assumed range noise
    GATED = 7  #: a track whose ranges since the last output were all rejected by the innovation gate
    PREDICTED = 8  #: a track predicted to this time with no range update since the last output
    #: a direction of the position the ranges do not determine, so no finite covariance: a cluster's tag
    #: whose component reaches too few anchors, or a fix in coplanar anchors' plane (no range sees its height)
    UNOBSERVABLE = 9

    COPLANAR_AMBIGUOUS = 3  #: the former name of AMBIGUOUS (an alias: same value, same meaning)


def status_names(codes: npt.ArrayLike) -> npt.NDArray[np.str_]:
    """Status names (str array of the same shape) of integer status codes."""
    c = np.asarray(codes, dtype=np.int64)
    names = np.array([Status(v).name for v in range(max(Status) + 1)])
    bad = (c < 0) | (c > max(Status))
    if bad.any():
        raise GeometryError(f"status code {int(c[bad].flat[0])} is not a Status; expected 0..{max(Status)}")
    return names[c]


#: Columns of the estimate table, in order (``t``/``epoch`` first, ``channel`` and ``vx, vy, vz`` optional).
ESTIMATE_COLUMNS = (
    "tag_id",
    "x",
    "y",
    "z",
    "sigma_x",
    "sigma_y",
    "sigma_z",
    "cov_xy",
    "cov_xz",
    "cov_yz",
    "qx",
    "qy",
    "qz",
    "qw",
    "vx",
    "vy",
    "vz",
    "n_ranges",
    "status",
)


@dataclass(frozen=True, slots=True)
class Estimates:
    """Positions of K tags at N times (or epochs), with covariance, ranges used and status.

    Attributes
    ----------
    key : {"t", "epoch"}
        What ``times`` are: seconds in the input's own time base, or epoch numbers.
    times : (N,) float64
        Output times (s) or epochs (whole numbers).
    tag_ids : (K,) int64
    positions : (N, K, 3) float64, m
        NaN only where no estimate exists.
    covariance : (N, K, 3, 3) float64, m²
    n_ranges : (N, K) int64
    status : (N, K) int64
        :class:`Status` codes.
    velocities : (N, K, 3) float64, m/s, or None
        Tracked estimates only.
    channel : int or None
        The channel of per-channel estimates; None when channels were fused or absent.
    method : str
        The estimator that produced them (``auto``, ``cooperative``, ``ekf``, ``smoother``, ...).
    orientation : (N, K, 4) float64, or None
        Body-to-world rotation as a unit quaternion ``x, y, z, w`` (rigid-body poses; ``tag_ids`` are then
        body ids).
    """

    key: str
    times: FloatArray
    tag_ids: IntArray
    positions: FloatArray
    covariance: FloatArray
    n_ranges: IntArray
    status: IntArray
    velocities: FloatArray | None = None
    channel: int | None = None
    method: str = ""
    orientation: FloatArray | None = None

    def __post_init__(self) -> None:
        n, k = len(self.times), len(self.tag_ids)
        if self.key not in ("t", "epoch"):
            raise GeometryError(f"estimates: key {self.key!r}; expected 't' or 'epoch'")
        shapes = {
            "positions": (self.positions.shape, (n, k, 3)),
            "covariance": (self.covariance.shape, (n, k, 3, 3)),
            "n_ranges": (self.n_ranges.shape, (n, k)),
            "status": (self.status.shape, (n, k)),
        }
        if self.velocities is not None:
            shapes["velocities"] = (self.velocities.shape, (n, k, 3))
        if self.orientation is not None:
            shapes["orientation"] = (self.orientation.shape, (n, k, 4))
        for name, (got, want) in shapes.items():
            if got != want:
                raise GeometryError(f"estimates: {name} have shape {got}; expected {want}")

    @property
    def sigma(self) -> FloatArray:
        """(N, K, 3) per-axis standard deviations (m)."""
        diag = np.diagonal(self.covariance, axis1=-2, axis2=-1)
        return np.sqrt(np.clip(diag, 0.0, None))

    @property
    def ok(self) -> npt.NDArray[np.bool_]:
        """(N, K) True where the status is OK."""
        return np.asarray(self.status == Status.OK)

    def status_counts(self) -> dict[str, int]:
        """How many estimates have each status, by name (statuses that occur only)."""
        codes, counts = np.unique(self.status, return_counts=True)
        return {Status(int(c)).name: int(n) for c, n in zip(codes, counts, strict=True)}

    def to_frame(self, with_channel: bool = False) -> pd.DataFrame:
        """The estimate table: one row per (time, tag), columns as in the module docstring."""
        import pandas as pd

        n, k = len(self.times), len(self.tag_ids)
        pos = self.positions.reshape(n * k, 3)
        cov = self.covariance.reshape(n * k, 3, 3)
        times = np.repeat(self.times, k)
        data: dict[str, npt.ArrayLike] = {
            self.key: times.astype(np.int64) if self.key == "epoch" else times,
            "tag_id": np.tile(self.tag_ids, n),
        }
        if with_channel:
            data["channel"] = np.full(n * k, -1 if self.channel is None else self.channel, dtype=np.int64)
        data.update(position_columns(pos, cov))
        if self.orientation is not None:
            quat = self.orientation.reshape(n * k, 4)
            data.update(qx=quat[:, 0], qy=quat[:, 1], qz=quat[:, 2], qw=quat[:, 3])
        if self.velocities is not None:
            vel = self.velocities.reshape(n * k, 3)
            data.update(vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2])
        data.update(n_ranges=self.n_ranges.reshape(-1), status=status_names(self.status.reshape(-1)))
        return pd.DataFrame(data)


def position_columns(positions: FloatArray, covariance: FloatArray) -> dict[str, FloatArray]:
    """The table columns of (R, 3) positions and their (R, 3, 3) covariances: x, y, z, sigma_x, sigma_y,
    sigma_z (m; a negative variance from rounding counts as 0), cov_xy, cov_xz, cov_yz (m²)."""
    sig = np.sqrt(np.clip(np.diagonal(covariance, axis1=-2, axis2=-1), 0.0, None))
    return {
        "x": positions[:, 0],
        "y": positions[:, 1],
        "z": positions[:, 2],
        "sigma_x": sig[:, 0],
        "sigma_y": sig[:, 1],
        "sigma_z": sig[:, 2],
        "cov_xy": covariance[:, 0, 1],
        "cov_xz": covariance[:, 0, 2],
        "cov_yz": covariance[:, 1, 2],
    }


def _pinv_psd(info: FloatArray) -> FloatArray:
    """Pseudo-inverses (n, D, D) of symmetric positive semi-definite (n, D, D): a direction the matrix does
    not hold at all (below 1e-9 of its largest eigenvalue) gets nothing, not a huge number."""
    lam, vec = np.linalg.eigh(info)
    keep = lam > 1e-9 * lam[:, -1:]
    return np.asarray(
        np.einsum("nik,nk,njk->nij", vec, np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0), vec),
        dtype=np.float64,
    )


def bias_covariance(
    positions: FloatArray,
    anchors: FloatArray,
    sigma_link: float,
    sigma_common: float | FloatArray,
    *,
    dims: int = 3,
    anchor_covariance: FloatArray | None = None,
) -> FloatArray:
    """The covariance range biases add to positions (..., 3): (..., 3, 3) m² (see :func:`with_bias_floor`).

    ``sigma_common`` is one value, or one per position (broadcast to ``positions.shape[:-1]``: per tag, the
    posterior of an estimated common bias). ``anchor_covariance`` (M, 3, 3): how well the anchors are known
    (a calibration's); an anchor off by d reads every range of its links ``u . d`` long (u the unit vector
    from it to the tag), a steady bias of variance ``u^T C_m u`` added to the link's."""
    p = np.asarray(positions, dtype=np.float64)
    common = np.broadcast_to(np.asarray(sigma_common, dtype=np.float64), p.shape[:-1])
    diff = p[..., None, :] - anchors  # (..., M, 3)
    u3 = diff / np.linalg.norm(diff, axis=-1, keepdims=True)
    u = u3[..., :2] if dims == 2 else u3
    info = np.einsum("...mi,...mj->...ij", u, u)
    ok = np.isfinite(info).all(axis=(-1, -2))
    extra = np.zeros((*p.shape[:-1], 3, 3))
    if ok.any():
        # A pseudo-inverse: a direction the anchors do not observe at all (z of a tag in their plane) adds
        # nothing here; what the estimator knows of it (a track's prior, a known height) stands.
        inv = _pinv_psd(info[ok])
        g1 = np.einsum("nij,nmj->ni", inv, u[ok])  # G 1 = (H^T H)^+ H^T 1
        add = sigma_link**2 * inv + common[ok][:, None, None] ** 2 * np.einsum("ni,nj->nij", g1, g1)
        if anchor_covariance is not None:
            # G diag(u^T C_m u) G^T, with G = (H^T H)^+ H^T: one column per anchor.
            var = np.einsum("nmi,mij,nmj->nm", u3[ok], anchor_covariance, u3[ok])
            g = np.einsum("nij,nmj->nmi", inv, u[ok])  # (n, M, dims)
            add = add + np.einsum("nmi,nm,nmj->nij", g, var, g)
        if dims == 2:
            extra[ok, :2, :2] = add
        else:
            extra[ok] = add
    return extra


#: The widest arc of its valley that an estimate's 95 % region may span and still be OK, radians. Along a
#: weakly observed direction the places that fit the ranges as well lie on a curve (a circle about nearly
#: collinear anchors, a sphere about a small cluster of them), not on the covariance's axis; the
#: covariance holds that bend to second order (:func:`valley_bend`). A parabola stays within 9 % of the
#: circle's sagitta up to one radian (0.5 against 1 - cos 1 = 0.46 of the radius) and is 40 % off at two.
#: Beyond one radian no ellipse describes where the tag may be: the estimate is ILL_CONDITIONED.
MAX_VALLEY_ARC_RAD = 1.0
#: The chi-square 95 % points with 2 and 3 degrees of freedom (``scipy.stats.chi2.ppf(0.95, d)``; written
#: out, as scipy.stats costs a second to import and the live path needs them on its first frame).
CHI2_95 = {2: 5.991464547107979, 3: 7.814727903251178}


def valley_bend(
    positions: FloatArray, covariance: FloatArray, anchors: FloatArray, *, dims: int = 3
) -> tuple[FloatArray, FloatArray]:
    """The second-order covariance of the valley of equal ranges along each estimate's weakest direction
    (..., 3, 3) m², and the arc of that valley its 95 % region spans (...,) radians (NaN: no estimate).

    Moving a position by s along the unit direction v of the covariance's largest variance lam changes
    its range to anchor m by ``s (u_m . v) + s²/2 k_m``, ``k_m = (1 - (u_m . v)²) / r_m`` (u_m the unit
    vector from the anchor, r_m the distance). A least-squares fit takes the second-order part up by moving
    ``s²/2 c_perp`` across v, ``c_perp = -(Q H^T H Q)^+ Q H^T k`` (H: the rows u_m, Q = I - v v^T): the
    curvature of the valley (1 / its radius). With s ~ N(0, lam) the bend's second moment is
    ``E[(s²/2)²] c_perp c_perp^T = 3/4 lam² c_perp c_perp^T``: the linear covariance leaves it out, and on
    clustered or nearly collinear anchors that is where the error goes (the first-order ellipse held 54 %
    of the errors on a line of anchors in ``benchmarks/bench_honesty.py``). The 95 % region spans
    ``sqrt(chi2_D(0.95) lam) |c_perp|`` radians of the valley (:data:`MAX_VALLEY_ARC_RAD`). All anchors
    are taken, as the bias floor takes them. With ``dims = 2`` (height known) only the horizontal block
    of the covariance counts.
    """
    p = np.asarray(positions, dtype=np.float64)
    c_in = np.asarray(covariance, dtype=np.float64)
    lead = p.shape[:-1]
    p2, c2 = p.reshape(-1, 3), c_in.reshape(-1, 3, 3)
    extra = np.zeros((len(p2), 3, 3))
    arc = np.full(len(p2), np.nan)
    sub = c2[:, :dims, :dims]
    with np.errstate(divide="ignore", invalid="ignore"):
        diff_all = p2[:, None, :] - anchors
        r_all = np.linalg.norm(diff_all, axis=-1)
    # An estimate on an anchor has no direction to it: no figure (as the bias floor gives it none).
    ok = np.isfinite(p2).all(axis=1) & np.isfinite(sub).all(axis=(1, 2)) & (r_all > 0).all(axis=1)
    if ok.any():
        lam, vec = np.linalg.eigh(sub[ok])
        v = np.zeros((int(ok.sum()), 3))
        v[:, :dims] = vec[:, :, -1]
        big = np.clip(lam[:, -1], 0.0, None)
        r = r_all[ok]
        u = diff_all[ok] / r[..., None]
        uv = np.einsum("nmi,ni->nm", u, v)
        k = (1.0 - uv**2) / r
        # The fit takes the second-order part up by moving across v only (along v is the valley itself):
        # c_perp = -(Q H^T H Q)^+ Q H^T k, Q = I - v v^T.
        h = u[..., :dims]
        q = np.eye(dims) - np.einsum("ni,nj->nij", v[:, :dims], v[:, :dims])
        hq = np.einsum("nmi,nij->nmj", h, q)
        c = np.zeros((len(v), 3))
        c[:, :dims] = -np.einsum(
            "nij,nj->ni", _pinv_psd(np.einsum("nmi,nmj->nij", hq, hq)), np.einsum("nmi,nm->ni", hq, k)
        )
        extra[ok] = 0.75 * big[:, None, None] ** 2 * np.einsum("ni,nj->nij", c, c)
        arc[ok] = np.sqrt(CHI2_95[dims] * big) * np.linalg.norm(c, axis=1)
    return extra.reshape(*lead, 3, 3), arc.reshape(lead)


def layout_extent(anchors: FloatArray) -> float:
    """The largest distance between two anchors, m (0 for fewer than two)."""
    return float(np.max(np.linalg.norm(anchors[:, None] - anchors[None], axis=-1))) if len(anchors) else 0.0


def plausible_max_range(anchors: FloatArray) -> float:
    """The longest range a tag can measure in this anchor layout: the module's rated range plus the
    layout's largest extent (a tag in range of one anchor is at most that much farther from another)."""
    return RATED_RANGE_M + layout_extent(anchors)


def seen_unknowns(positions: FloatArray, covariance: FloatArray, dims: int) -> FloatArray:
    """The unknowns a fix's ranges see, (...) float: ``dims``, less one where a placed fix has no finite
    covariance (a fix in the plane of anchors all at one height: no range sees its height there). A fit
    spends that many of its ranges, so its residuals keep ``(n - p) / n`` of their variance
    (:func:`noise_scale`'s ``redundancy``). ``positions`` (..., 3), ``covariance`` (..., 3, 3)."""
    placed = np.isfinite(positions).all(axis=-1)
    seen = np.isfinite(covariance).all(axis=(-1, -2))
    return np.where(placed & ~seen, dims - 1.0, float(dims))


def noise_scale(residuals: FloatArray, links: IntArray, redundancy: float = 1.0) -> float | None:
    """The robust range noise scale (m) of residuals, each link's median taken out; None if too few.

    The root mean square of what is left within :data:`NOISE_TRIM` robust deviations (``1.4826 x`` its median
    absolute deviation), pooled over links: a link's steady offset is a bias (:func:`bias_covariance`), not
    noise, and the cut leaves NLOS outliers out. Residuals of a fit are smaller than the errors it fits, by
    the share of redundant ranges (``redundancy``). That correction holds for their mean square (the trace
    of the fit's residual projector is ``n - p``), not for their median: where the ranges' leverages differ
    (four anchors, or a windowed fix of asynchronous ranges) a median of residuals of unequal spread read
    the noise 15 % low (``benchmarks/bench_honesty.py`` flights, four anchors at two heights).

    Parameters
    ----------
    residuals : (R,) float, m
        Measured range minus the distance from its estimate to its anchor; NaN where a range has none.
    links : (R,) int
        Link of each residual (tag and anchor).
    redundancy : float
        The share of the range variance a fit leaves in its residuals, ``(n - p) / n`` for n ranges and p
        unknowns; 1 for residuals already scaled by ``sqrt(n / (n - p))``.
    """
    ok = np.isfinite(residuals)
    r, ln = residuals[ok], links[ok]
    if len(r) < MIN_RESIDUALS:
        return None
    order = np.argsort(ln, kind="stable")
    r, ln = r[order], ln[order]
    cuts = np.flatnonzero(np.diff(ln)) + 1
    centred = [part - np.median(part) for part in np.split(r, cuts) if len(part) > 1]
    if not centred or sum(len(c) for c in centred) < MIN_RESIDUALS:
        return None
    left = np.concatenate(centred)
    robust = 1.4826 * float(np.median(np.abs(left)))
    kept = left[np.abs(left) <= NOISE_TRIM * robust]
    rms = float(np.sqrt(np.mean(kept**2))) if len(kept) else robust
    return max(MIN_SIGMA_M, rms / float(np.sqrt(max(redundancy, 1e-3))))


#: Fewest links (of :data:`LINK_MIN_RESIDUALS` residuals or more) for :func:`link_spread` to speak.
LINK_SPREAD_MIN_LINKS = 6
#: Fewest residuals of a link (of a link in one :data:`LINK_SEGMENT_S` segment, with times) for its level
#: to count in :func:`link_spread`.
LINK_MIN_RESIDUALS = 5
#: Length (s) of the time segments over which :func:`link_spread` takes a timed link's level (or
#: :data:`LINK_MIN_RESIDUALS` link periods, if longer). An error that changes slower than a tracker's
#: memory is a bias to it: at the process noise the innovations give and 10-40 Hz links that memory is
#: 0.2-0.5 s, so an anchor surveyed off its place, whose range error changes as the tag moves, is a bias to
#: the tracks but not a steady one. Measured on the 4-anchor square of ``benchmarks/bench_honesty.py`` with
#: one anchor 1 m off: the level scatter reads 0.13-0.15 m for segments of 0.25-2 s and 0.11 m at 4 s (the
#: change then falls inside a segment); with none off, 0.00-0.03 m.
LINK_SEGMENT_S = 1.0


def _group_medians(values: FloatArray, group: IntArray) -> tuple[FloatArray, IntArray, IntArray]:
    """(median, size, group index of each value) of the groups ``group`` numbers, in sorted group order.
    Sorted once, each median is read at its group's middle, where a loop of ``np.median`` over thousands of
    link segments would not scale to long runs."""
    _, inv, counts = np.unique(group, return_inverse=True, return_counts=True)
    ordered = values[np.lexsort((values, inv))]
    start = np.concatenate(([0], np.cumsum(counts)[:-1]))
    median = 0.5 * (ordered[start + (counts - 1) // 2] + ordered[start + counts // 2])
    return median, counts, inv


def link_spread(
    residuals: FloatArray,
    links: IntArray,
    tags: IntArray,
    redundancy: float = 1.0,
    times: FloatArray | None = None,
    segment_s: float = LINK_SEGMENT_S,
) -> float | None:
    """The robust spread (m) of the links' levels about their tags' common level, from fit residuals; None
    with too few links.

    Each link's level is the median of its residuals (noise averages out; a bias stays), less its tag's
    mean level (its common bias, :mod:`uwbswarm.ranging.common_bias`), with that mean's degree of freedom
    (``sqrt(n / (n - 1))`` over the tag's n links); the spread is the root mean square of what is
    left within :data:`NOISE_TRIM` robust deviations (a link seen through a wall is not a level), over the
    share ``redundancy`` of a link's bias a fit leaves in its residuals (as :func:`noise_scale`). With
    ``times`` (:func:`_timed_levels`) the levels are those of time segments, so that a level which moves
    as the tag does (an anchor surveyed off its place, multipath) counts as well as a steady one; where
    they say nothing (too few ranges per segment), the steady levels speak. The estimators' floor of
    per-link biases (:func:`bias_covariance`) uses this where it exceeds its prior.

    Parameters
    ----------
    residuals : (R,) float, m
    links, tags : (R,) int
        Each residual's link, and the tag the link belongs to.
    redundancy : float
    times : (R,) float, s, optional
        When each residual's range was measured.
    segment_s : float, s
        The shortest segment (:data:`LINK_SEGMENT_S`).
    """
    ok = np.isfinite(residuals)
    if times is not None:
        timed = _timed_levels(residuals[ok], links[ok], tags[ok], times[ok], segment_s)
        if timed is not None:
            return _spread(*timed, redundancy)
    r, ln, tg = residuals[ok], links[ok], tags[ok]
    if not len(r):
        return None
    level, counts, inv = _group_medians(r, ln)
    owner = np.zeros(len(level), np.int64)
    owner[inv] = tg
    keep = counts >= LINK_MIN_RESIDUALS
    if int(keep.sum()) < LINK_SPREAD_MIN_LINKS:
        return None
    return _spread(
        level[keep], owner[keep], np.arange(int(keep.sum())), np.zeros(int(keep.sum())), redundancy
    )


def _timed_levels(
    r: FloatArray, links: IntArray, tags: IntArray, t: FloatArray, segment_s: float
) -> tuple[FloatArray, IntArray, IntArray, FloatArray] | None:
    """(level m, its tag, its link, its noise variance m²) of every link over each time segment, or None
    when too few speak.

    The white noise is read from successive residuals of a link (``1.4826 MAD / sqrt 2`` of their
    differences: a level that moves slowly hardly changes between two ranges, where the spread about a
    few ranges' own median reads 0.73 of the noise at 5 ranges). A segment spans ``segment_s`` or
    :data:`LINK_MIN_RESIDUALS` link periods, whichever is longer (a 3 Hz link's 1 s held no level). A
    level is the mean of its segment's ranges within :data:`NOISE_TRIM` noise deviations of their
    median (one NLOS range does not move it), of variance ``noise² / n``. Each is taken about its tag's
    mean over the run, as steady levels are: an anchor off its place moves its links' levels with the tag
    and, through the fit, every other link's too, so about the tag's mean in each segment much of it
    cancels (one of four anchors 2 m off: 0.10 m against 0.25 m), and a tag's common level that drifts,
    which a track no more averages than a link's, counts with them."""
    fin = np.isfinite(t)
    r, links, tags, t = r[fin], links[fin], tags[fin], t[fin]
    if len(r) < 2:
        return None
    order = np.lexsort((t, links))
    r, links, tags, t = r[order], links[order], tags[order], t[order]
    same = links[1:] == links[:-1]
    steps, gaps = np.diff(r)[same], np.diff(t)[same]
    if len(steps) < LINK_MIN_RESIDUALS:
        return None
    white = 1.4826 * float(np.median(np.abs(steps - np.median(steps)))) / np.sqrt(2.0)
    period = float(np.median(gaps[gaps > 0])) if (gaps > 0).any() else 0.0
    span = max(segment_s, LINK_MIN_RESIDUALS * period)
    seg = np.floor((t - t.min()) / span).astype(np.int64)
    key = links * (int(seg.max()) + 1) + seg
    median, _, of = _group_medians(r, key)
    near = np.abs(r - median[of]) <= NOISE_TRIM * max(white, MIN_SIGMA_M)
    ids, of, n = np.unique(key[near], return_inverse=True, return_counts=True)
    level = np.bincount(of, weights=r[near]) / n
    link_of = ids // (int(seg.max()) + 1)
    tag_of = np.zeros(len(ids), np.int64)
    tag_of[of] = tags[near]
    used = n >= LINK_MIN_RESIDUALS
    if len(np.unique(link_of[used])) < 3:
        return None
    return level[used], tag_of[used], link_of[used], white**2 / n[used]


def _spread(
    level: FloatArray, tag: IntArray, link: IntArray, noise: FloatArray, redundancy: float
) -> float | None:
    """:func:`link_spread` of levels (L,) of links ``link`` about their tags' means, each of noise variance
    ``noise`` (L,) m²; None with fewer than :data:`LINK_SPREAD_MIN_LINKS` levels of tags with two links or
    more (``link`` counts each tag's links for the degree of freedom its mean takes)."""
    _, g, n = np.unique(tag, return_inverse=True, return_counts=True)
    pairs = np.unique(np.c_[g, link], axis=0)
    n_links = np.bincount(pairs[:, 0], minlength=len(n)).astype(np.float64)[g]
    several = n_links > 1  # a tag's one link has no level apart from its tag's
    if int(several.sum()) < LINK_SPREAD_MIN_LINKS:
        return None
    mean = np.bincount(g, weights=level) / n
    dof = (n_links / np.maximum(n_links - 1.0, 1.0))[several]
    centred = (level - mean[g])[several] * np.sqrt(dof)
    return _trimmed_spread(centred, noise[several] * dof) / float(np.sqrt(max(redundancy, 1e-3)))


def _trimmed_spread(centred: FloatArray, noise: FloatArray) -> float:
    """The root mean square of levels ``centred`` about their tags' (L,) m, less their noise variances
    ``noise`` (L,) m², over those within :data:`NOISE_TRIM` robust deviations (as :func:`noise_scale`: a
    link seen through a wall is not a level); 0 where the noise holds it all."""
    robust = 1.4826 * float(np.median(np.abs(centred)))
    inside = np.abs(centred) <= NOISE_TRIM * robust
    if not inside.any():
        inside[:] = True
    return float(np.sqrt(max(float(np.mean(centred[inside] ** 2) - np.mean(noise[inside])), 0.0)))


#: Fewest links :func:`fitted_link_spread` reads a spread from: four anchors of one tag. What it reads is
#: these links' own levels, whose spread the floor needs (not a population's, which four links would tell
#: poorly); the whitened test says whether the levels are there at all. (With 4 anchors and links 0.3 m
#: apart the smoother's regions held 48 % of the errors, nothing said, at the 0.1 m floor.)
FITTED_MIN_LINKS = 4
#: False-alarm rate of :func:`fitted_link_spread`'s test that its levels scatter beyond their noise.
FITTED_SPREAD_ALPHA = 0.01
#: Fixes per chunk of :func:`fitted_link_spread`'s projectors (a chunk holds F x n² of them: 4096 fixes of
#: 12 ranges are 4.7 MB).
FITTED_SPREAD_CHUNK = 4096


def fitted_link_spread(
    residuals: FloatArray,
    links: IntArray,
    tags: IntArray,
    fixes: IntArray,
    directions: FloatArray,
) -> float | None:
    """The spread (m) of the links' steady levels about their tags' common level, the levels estimated
    jointly with every fix's position; None with too few links.

    A fix absorbs part of the biases of the links it used, and a different part at each place: its
    residuals are ``P_k (b + e)``, with ``P_k = I - H_k (H_k^T H_k)^-1 H_k^T`` the projector off the
    directions H_k (unit vectors from the anchors) of fix k, b the links' biases and e the noise. A link's
    median residual (:func:`link_spread`) then reads its bias shrunk by the geometry and mixed with the
    others' (0.3 m of link biases over 6 anchors read 0.16 m, and the smoother held 14 % of its errors).
    The least-squares levels of all fixes at once, ``(sum_k P_k) b = sum_k P_k r_k`` (the linearised
    bundle adjustment of positions and link biases), undo that mixing. Their noise, ``sigma² (sum P_k)^+``
    with sigma from what the levels leave of the residuals, is taken out of their spread; the spread is
    taken about each tag's mean with that mean's degree of freedom, and links more than
    :data:`NOISE_TRIM` robust deviations out do not count, as in :func:`link_spread`. A common level that
    the fixes do not determine (coplanar anchors) is no link's: only the spread about it is asked.

    Parameters
    ----------
    residuals : (R,) float, m
        Each range's residual at the fix that used it (NaN: none).
    links, tags : (R,) int
    fixes : (R,) int
        Which fix each residual is of (-1: none).
    directions : (R, 3) float
        Unit vectors from each range's anchor to its fix.
    """
    from scipy.special import chdtri

    ok = np.isfinite(residuals) & (fixes >= 0) & np.isfinite(directions).all(axis=1)
    _, fi, per_fix = np.unique(fixes[ok], return_inverse=True, return_counts=True)
    keep = per_fix[fi] > 3  # a fix of 3 ranges fits them exactly: its residuals say nothing
    r, u = residuals[ok][keep], directions[ok][keep]
    link_ids, li = np.unique(links[ok][keep], return_inverse=True)
    n_links = len(link_ids)
    if n_links < FITTED_MIN_LINKS:
        return None
    _, fi = np.unique(fi[keep], return_inverse=True)
    n_fix = int(fi.max()) + 1
    # Each fix's ranges as a padded (F, n) table of residual indices.
    order = np.argsort(fi, kind="stable")
    counts = np.bincount(fi, minlength=n_fix)
    slot = np.arange(len(r)) - np.repeat(np.concatenate(([0], np.cumsum(counts)[:-1])), counts)
    table = np.full((n_fix, int(counts.max())), -1, np.int64)
    table[fi[order], slot] = order

    def chunks() -> Iterator[tuple[FloatArray, FloatArray, IntArray, npt.NDArray[np.bool_]]]:
        """(projectors (F, n, n), residuals (F, n), links (F, n), valid (F, n)) a chunk of fixes at a time
        (all of them at once would hold F x n² floats: 660 MB for 90,000 fixes of 12 ranges)."""
        for lo in range(0, n_fix, FITTED_SPREAD_CHUNK):
            valid = table[lo : lo + FITTED_SPREAD_CHUNK] >= 0
            idx = np.where(valid, table[lo : lo + FITTED_SPREAD_CHUNK], 0)
            h = np.where(valid[..., None], u[idx], 0.0)  # (F, n, 3)
            inv = np.linalg.pinv(np.einsum("fni,fnj->fij", h, h), hermitian=True)
            eye = np.eye(valid.shape[1])[None] * valid[:, :, None] * valid[:, None, :]
            yield eye - np.einsum("fni,fij,fmj->fnm", h, inv, h), np.where(valid, r[idx], 0.0), li[idx], valid

    normal = np.zeros((n_links, n_links))
    rhs = np.zeros(n_links)
    for proj, rr, lk, valid in chunks():
        pair = valid[:, :, None] & valid[:, None, :]
        rows = np.broadcast_to(lk[:, :, None], proj.shape)[pair]
        cols = np.broadcast_to(lk[:, None, :], proj.shape)[pair]
        np.add.at(normal, (rows, cols), proj[pair])
        rhs += np.bincount(lk[valid], weights=np.einsum("fnm,fm->fn", proj, rr)[valid], minlength=n_links)
    cov = np.linalg.pinv(normal, hermitian=True, rcond=1e-9)
    level = cov @ rhs
    # What the levels leave of the residuals is the noise: n_k - 3 degrees of freedom per fix, less the
    # links' own.
    left2 = 0.0
    for proj, rr, lk, valid in chunks():
        left = rr - np.einsum("fnm,fm->fn", proj, np.where(valid, level[lk], 0.0))
        left2 += float(np.sum(left[valid] ** 2))
    dof = float(len(r) - 3 * n_fix - n_links)
    if dof <= 0:
        return None
    sigma2 = left2 / dof
    owner = np.zeros(n_links, np.int64)
    owner[li] = tags[ok][keep]
    _, g, n = np.unique(owner, return_inverse=True, return_counts=True)
    several = n[g] > 1
    if int(several.sum()) < FITTED_MIN_LINKS:
        return None
    centre = np.eye(n_links) - (g[:, None] == g[None, :]) / n[g][:, None]
    centred = centre @ level
    spread_cov = sigma2 * (centre @ cov @ centre.T)  # the centred levels' noise
    # Levels that the noise alone would give 1 time in 100 are no spread (measured without biases: 2 % of
    # runs at 0.1 m noise, 7.5 % at 0.3 m over 300 fixes, where the fits' curvature adds to the noise;
    # what they then read is 0.02-0.05 m). The levels are correlated through
    # the fits, so the test is on their whitened length: c^T (cov of c)^+ c ~ chi-square(its rank).
    eig = np.linalg.eigvalsh(spread_cov)
    rank = int(np.sum(eig > 1e-9 * max(float(eig.max()), 1e-300)))
    whitened = float(centred @ np.linalg.pinv(spread_cov, hermitian=True, rcond=1e-9) @ centred)
    if rank == 0 or whitened <= float(chdtri(rank, FITTED_SPREAD_ALPHA)):
        return 0.0
    noise = np.diag(spread_cov)
    dof_tag = (n / np.maximum(n - 1.0, 1.0))[g]
    return _trimmed_spread((centred * np.sqrt(dof_tag))[several], (noise * dof_tag)[several])


class OnlineNoiseScale:
    """The range noise scale of a running estimator: :func:`noise_scale` over each link's latest residuals.

    Recursive in the windowed sense: each link keeps its last ``window`` residuals in a ring, and the pooled
    statistic is recomputed once every ``refresh`` new residuals, so a change of the radios' noise (a
    motor start, a new room) shows within a window while the cost per residual stays a ring write. The
    default window, 256 per link, pools 2,048 residuals over 8 anchors: the MAD's relative standard error is
    then about ``1.1 / sqrt(2048)``, under 3 %; at the live probe rate of 5 fixes per second and tag it spans
    about 50 s. Until :data:`MIN_RESIDUALS` are in, :attr:`sigma` is the prior.

    Parameters
    ----------
    prior_m : float, m
        The scale before the data says otherwise.
    window, refresh : int
    """

    def __init__(self, prior_m: float, window: int = 256, refresh: int = 64) -> None:
        self.prior_m = float(prior_m)
        self.window = int(window)
        self.refresh = int(refresh)
        self._rings: dict[int, FloatArray] = {}
        self._times: dict[int, FloatArray] = {}
        self._count: dict[int, int] = {}
        self._since = 0
        self._sigma: float | None = None
        self._refreshes = 0
        self._spread: tuple[int, float | None] = (-1, None)

    @property
    def sigma(self) -> float:
        """The current scale, m (the prior while too few residuals are in)."""
        return self.prior_m if self._sigma is None else self._sigma

    @property
    def measured(self) -> bool:
        """True once the scale comes from residuals."""
        return self._sigma is not None

    def residuals(self) -> tuple[IntArray, FloatArray]:
        """(links (R,), residuals (R,) m) held in the rings now (what :func:`noise_scale` pools)."""
        links, values, _ = self._held()
        return links, values

    def _held(self) -> tuple[IntArray, FloatArray, FloatArray]:
        """(links, residuals m, their ranges' times s), (R,) each, held in the rings now."""
        if not self._rings:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
        links = np.concatenate([np.full(self.window, k, dtype=np.int64) for k in self._rings])
        values = np.concatenate(list(self._rings.values()))
        times = np.concatenate([self._times[k] for k in self._rings])
        keep = np.isfinite(values)
        return links[keep], values[keep], times[keep]

    def add(self, links: npt.ArrayLike, residuals: npt.ArrayLike, t: float = np.nan) -> None:
        """Take residuals (m; NaN ignored), each of its link, already scaled for the fit's redundancy, of
        ranges measured at ``t`` (s; for :meth:`link_spread`)."""
        values = np.asarray(residuals, dtype=np.float64).tolist()
        for link, r in zip(np.asarray(links).tolist(), values, strict=True):
            if r != r:  # NaN
                continue
            ring = self._rings.get(link)
            if ring is None:
                ring = self._rings[link] = np.full(self.window, np.nan)
                self._times[link] = np.full(self.window, np.nan)
                self._count[link] = 0
            slot = self._count[link] % self.window
            ring[slot] = r
            self._times[link][slot] = t
            self._count[link] += 1
            self._since += 1
        if self._since >= self.refresh or (self._sigma is None and self._since >= MIN_RESIDUALS):
            self._since = 0
            self._refreshes += 1
            ids = list(self._rings)
            resid = np.concatenate([self._rings[i] for i in ids])
            scale = noise_scale(resid, np.repeat(np.array(ids, dtype=np.int64), self.window))
            if scale is not None:
                self._sigma = scale

    def link_spread(self, n_anchors: int, segment_s: float) -> float | None:
        """:func:`link_spread` of the residuals in the rings now, by their times in ``segment_s`` segments
        (links numbered ``tag * n_anchors + anchor``), recomputed once per refresh of the scale; None while
        it does not speak."""
        if self._spread[0] != self._refreshes:
            links, values, times = self._held()
            self._spread = (
                self._refreshes,
                link_spread(values, links, links // n_anchors, 1.0, times, segment_s),
            )
        return self._spread[1]
