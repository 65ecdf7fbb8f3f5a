"""The options of the solve pipeline (kept light, so that the CLI lists them without loading numba)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import check_stated_bias
from uwbswarm.pipeline.pose import Body
from uwbswarm.solvers.methods import Method
from uwbswarm.solvers.mirror import Side
from uwbswarm.tracking.models import DEFAULT_MAX_GAP_S, MAX_Q

if TYPE_CHECKING:
    from uwbswarm.io.biases import RangeBiases

__all__ = ["DEFAULT_MAX_GAP_S", "CalibrationMode", "ChannelMode", "SolveOptions", "TrackMode"]


class ChannelMode(Choice):
    """How several channels per epoch are used: ``fuse`` into one fix, or one fix per ``each`` channel."""

    __label__ = "channel mode"

    FUSE = "fuse"
    EACH = "each"


class CalibrationMode(Choice):
    """Self-calibration of ranging delays: ``none``; ``delays`` or ``auto`` (the default): the smoother
    estimates one delay per node (:mod:`uwbswarm.ranging.delays`) from the ranges whose geometry is known
    (anchor-anchor ranges, tags at rest at a stated start) and smooths again; without such ranges nothing
    changes."""

    __label__ = "calibration"

    NONE = "none"
    DELAYS = "delays"
    AUTO = "auto"


class TrackMode(Choice):
    """``none``: one fix per epoch or time window; ``ekf``: a constant-velocity EKF updated by every range at
    its own time; ``smoother``: that EKF and a Rauch-Tung-Striebel smoother; ``flight``: the robust
    whole-flight smoother with self-calibrated link offsets (:func:`uwbswarm.tracking.track_flight`)."""

    __label__ = "track mode"

    NONE = "none"
    EKF = "ekf"
    SMOOTHER = "smoother"
    FLIGHT = "flight"


@dataclass(frozen=True, slots=True)
class SolveOptions:
    """Everything :func:`uwbswarm.pipeline.solve_ranges` may be told; None means "derive from the data".

    Attributes
    ----------
    method : Method
        Per-fix method (``track = none``, and the fixes that start tracks).
    sigma : float or None, m
        Range standard deviation (default :data:`uwbswarm.solvers.DEFAULT_SIGMA_M`).
    track : TrackMode
    channels : ChannelMode
    height : float or None, m
        Known height: solve and track x, y only (``--2d --height``).
    height_column : bool
        Known height per range from the table's ``height`` column (``--2d`` without ``--height``).
    rate : float or None, Hz
        Output rate of asynchronous input (default: one output per period of a link, measured).
    at : (N,) float or None, s
        Output times (``--at``); overrides ``rate``.
    max_age : float or None, s
        Oldest range of a window (asynchronous input; default 1.5 link periods, measured).
    q : float or None, m²/s³
        Process noise of the EKF and smoother; default: each tag's from the innovation likelihood of its
        ranges (:mod:`uwbswarm.tracking.process_noise`). ``--track flight`` relaxes its own.
    max_gap : float, s
        A track without an accepted range for longer restarts.
    max_range : float or None, m
        Ranges above it are counted and not used (default: a rated 500 m plus the anchor
        layout's extent, :func:`uwbswarm.pipeline.solve.plausible_max_range`).
    side : {"above", "below"} or None
        The side of coplanar anchors' plane that resolves their mirror.
    x0 : (K, 3) float or None, with ``x0_tags`` (K,) ids, ``x0_time`` (K,) s and ``x0_sigma`` (K,) m
        Known start positions of some tags.
    calibrate : CalibrationMode
        Self-calibration of ranging delays (smoother only; default auto).
    bodies : tuple of Body or None
        Rigid bodies carrying several tags with known offsets: estimate their poses (``--pose``).
    pose_dof : {4, 6} or None
        4: position and yaw (a level body); 6: full rotation. Default 6 when every body has 3 tags or more,
        else 4 (two tags leave the roll about their baseline unobserved).
    bias_sigma : (float, float) or None, m
        Prior standard deviations of the steady range biases per link and common to a tag's links, added
        to every covariance (default :data:`uwbswarm.pipeline.quality.BIAS_SIGMA_M` and
        ``COMMON_BIAS_SIGMA_M``; 0, 0 after a calibration).
    tag_bias : float or None, m
        A stated bias common to each tag's links (``--tag-bias``): removed from every anchor range and
        tag-tag range (alike radios), not estimated. None (default): estimated per tag from the ranges where
        they determine it, and elsewhere the prior's mean taken off
        (:func:`uwbswarm.pipeline.quality.common_bias_prior`).
    bias_mean : float or None, m
        The prior's mean of that bias where the anchors do not determine it (``--bias-mean``; default
        :data:`uwbswarm.estimate.COMMON_BIAS_MEAN_M`, or what a bias table leaves of it,
        :meth:`uwbswarm.io.biases.RangeBiases.tag_delay_left`; a stated mean stands on top of the table).
        With ``tag_bias`` or no common deviation nothing is estimated, so a mean with either is an error.
    estimate_sigma : bool
        Without ``sigma``, measure the noise scale from per-fix residuals and run the estimator with it
        (:mod:`uwbswarm.pipeline.quality`).
    biases : RangeBiases or None
        Range offsets to remove before any estimator sees the ranges (``--biases``, the table
        ``uwbswarm calibrate`` writes; :mod:`uwbswarm.io.biases`).
    tag_bias_sigma : tuple of float or None, m
        Set by the pipeline for a joint (cluster) solve: the deviation of each tag's common bias (the group's
        tags in order) once its estimate is taken off, for the joint bias floor
        (:func:`uwbswarm.coop.joint.bias_floor`); None: the common prior.
    bias_sigma_from_table : bool
        Set by the pipeline: ``bias_sigma`` is what a bias table leaves (not stated), so the links' measured
        spread may still raise its per-link part, as it raises the prior's.
    """

    method: Method = Method.AUTO
    sigma: float | None = None
    track: TrackMode = TrackMode.NONE
    channels: ChannelMode = ChannelMode.FUSE
    height: float | None = None
    height_column: bool = False
    rate: float | None = None
    at: npt.NDArray[np.float64] | None = None
    max_age: float | None = None
    q: float | None = None
    max_gap: float = DEFAULT_MAX_GAP_S
    max_range: float | None = None
    side: str | None = None
    x0: npt.NDArray[np.float64] | None = None
    x0_tags: npt.NDArray[np.int64] | None = None
    x0_time: npt.NDArray[np.float64] | None = None
    x0_sigma: npt.NDArray[np.float64] | None = None
    calibrate: CalibrationMode = CalibrationMode.AUTO
    bodies: tuple[Body, ...] | None = None
    pose_dof: int | None = None
    bias_sigma: tuple[float, float] | None = None
    tag_bias: float | None = None
    bias_mean: float | None = None
    estimate_sigma: bool = True
    biases: RangeBiases | None = None
    tag_bias_sigma: tuple[float, ...] | None = None
    bias_sigma_from_table: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", Method.parse(self.method))
        object.__setattr__(self, "track", TrackMode.parse(self.track))
        object.__setattr__(self, "channels", ChannelMode.parse(self.channels))
        object.__setattr__(self, "calibrate", CalibrationMode.parse(self.calibrate))
        for name in ("sigma", "rate", "max_age", "max_gap", "q", "max_range"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ConfigError(f"--{name.replace('_', '-')} must be a finite number > 0; got {value}")
        if self.q is not None and self.q > MAX_Q:
            raise ConfigError(
                f"--q must be at most {MAX_Q:g} m²/s³ (beyond any UAV's motion); got {self.q:g}"
            )
        if self.bias_sigma is not None and not (
            len(self.bias_sigma) == 2 and all(np.isfinite(v) and v >= 0 for v in self.bias_sigma)
        ):
            raise ConfigError(f"--bias-sigma must be LINK,COMMON in m, 0 or more; got {self.bias_sigma}")
        check_stated_bias("--tag-bias", self.tag_bias)
        check_stated_bias("--bias-mean", self.bias_mean)
        if self.bias_mean is not None:
            if self.tag_bias is not None:
                raise ConfigError("--bias-mean with --tag-bias: a stated bias is taken off, not estimated")
            if self.bias_sigma is not None and len(self.bias_sigma) == 2 and self.bias_sigma[1] == 0:
                raise ConfigError(
                    "--bias-mean with a common --bias-sigma of 0 (calibrated radios): nothing is estimated; "
                    "--tag-bias states a bias"
                )
        if self.height is not None and not np.isfinite(self.height):
            raise ConfigError(f"--height must be finite (m); got {self.height}")
        if self.side is not None:
            object.__setattr__(self, "side", Side.parse(self.side))
        if self.pose_dof not in (None, 4, 6):
            raise ConfigError(f"--pose-dof must be 4 or 6; got {self.pose_dof}")
        if self.at is not None and (len(self.at) == 0 or not np.isfinite(self.at).all()):
            raise ConfigError("--at needs at least one finite output time")

    @property
    def two_d(self) -> bool:
        """Whether the height is known (a constant or per range)."""
        return self.height is not None or self.height_column

    @property
    def dof(self) -> int:
        """Degrees of freedom of the poses (see ``pose_dof``)."""
        if self.pose_dof is not None:
            return self.pose_dof
        return 6 if self.bodies and all(len(b.tag_ids) >= 3 for b in self.bodies) else 4
