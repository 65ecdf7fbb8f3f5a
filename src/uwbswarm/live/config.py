"""The live estimator's options, kept apart from it so that the CLI reads them cheaply."""

from __future__ import annotations

import math
from dataclasses import dataclass

from uwbswarm.errors import ConfigError
from uwbswarm.estimate import (
    BIAS_SIGMA_M,
    COMMON_BIAS_MEAN_M,
    COMMON_BIAS_SIGMA_M,
    DEFAULT_SIGMA_M,
    check_stated_bias,
)
from uwbswarm.pipeline.options import TrackMode
from uwbswarm.solvers.methods import Method
from uwbswarm.solvers.mirror import Side
from uwbswarm.tracking.models import MAX_Q

__all__ = ["DEFAULT_COOP_WINDOW_S", "DEFAULT_MAX_AGE_S", "EstimatorConfig", "TrackMode"]

#: Default cooperative window, s: five frame periods at 50 Hz (see :mod:`uwbswarm.live.estimate`).
DEFAULT_COOP_WINDOW_S = 0.1
#: Default window of the tracker's windowed fixes (starts and integrity checks), s: five frame periods at
#: 50 Hz. A frame of ANCHOR_FRAME0 or NODE_FRAME2/3 carries all of a tag's ranges at one time, so any window
#: holds them; the window matters for sources whose ranges come one by one.
DEFAULT_MAX_AGE_S = 0.1


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """How fixes are made.

    Attributes
    ----------
    method : str
        A :class:`uwbswarm.solvers.Method` value.
    track : TrackMode
    sigma_m : float, m
        Range standard deviation: the prior of the measured scale, or the scale itself with
        ``estimate_sigma=False``.
    estimate_sigma : bool
        Measure the range noise scale from the fixes' residuals as the run goes
        (:class:`uwbswarm.estimate.OnlineNoiseScale`) and use it in every solve, gate and covariance; off
        when the user states sigma (``live --sigma``).
    accel_psd : float or None, m²/s³
        Acceleration noise power spectral density of the constant-velocity model; None: each tag's
        learned from the innovations of its latest ranges as the run goes
        (:class:`uwbswarm.tracking.batch.OnlineProcessNoise`), from the default 1 m²/s³.
    max_gap_s : float, s
        A track without an accepted range for longer starts again from a fix.
    max_age_s : float, s
        Oldest range of the tracker's windowed fixes.
    screen : bool
        With tracking: also solve every tag at every frame and give the tracker only the ranges the robust
        solver kept (costs the solve; by default the tracker's own chi-square gate screens them).
    coop : bool
        Solve tags linked by recent inter-UAV ranges jointly (:func:`uwbswarm.coop.solve_cluster`) instead of
        one by one (see the module notes).
    coop_window_s : float, s
        With ``coop``: anchor and inter-UAV ranges heard within this time before the frame form its cluster.
    side : {"above", "below"} or None
        The side of coplanar anchors' plane the tags are on (resolves the mirror); None: above when every
        anchor lies in one horizontal plane (:func:`uwbswarm.solvers.mirror.default_side`), else none.
    bias_sigma : (float, float), m
        Prior standard deviations of steady range biases per link and common to a tag's links, added to
        every reported covariance (:func:`uwbswarm.estimate.bias_covariance`; 0, 0 once calibrated).
    estimate_link_sigma : bool or None
        Whether the per-link deviation is raised to the links' level scatter measured as the run goes,
        where that is larger (with ``estimate_sigma``). None: when ``bias_sigma`` is the library's prior
        (a stated one stands, as ``solve``'s does).
    tag_bias : float or None, m
        A stated bias common to each tag's links, taken off every anchor range (``live --tag-bias``). None:
        measured as the run goes (:class:`uwbswarm.ranging.common_bias.OnlineCommonBias`, as ``solve``
        does over the run), unless the radios are calibrated (a bias table, or no common deviation) or the
        frames bring tag-tag ranges.
    bias_mean : float or None, m
        The prior's mean of that bias where the anchors do not determine it (``live --bias-mean``; None:
        :data:`uwbswarm.estimate.COMMON_BIAS_MEAN_M`). Nothing to estimate with a stated ``tag_bias`` or no
        common deviation, so a mean with either is an error.
    """

    method: str = "auto"
    track: TrackMode = TrackMode.EKF
    sigma_m: float = DEFAULT_SIGMA_M
    estimate_sigma: bool = True
    accel_psd: float | None = None
    max_gap_s: float = 2.0
    max_age_s: float = DEFAULT_MAX_AGE_S
    screen: bool = False
    coop: bool = False
    coop_window_s: float = DEFAULT_COOP_WINDOW_S
    bias_sigma: tuple[float, float] = (BIAS_SIGMA_M, COMMON_BIAS_SIGMA_M)
    estimate_link_sigma: bool | None = None
    side: str | None = None
    tag_bias: float | None = None
    bias_mean: float | None = None

    def __post_init__(self) -> None:
        Method.parse(self.method)
        if self.estimate_link_sigma is None:
            prior = tuple(self.bias_sigma) == (BIAS_SIGMA_M, COMMON_BIAS_SIGMA_M)
            object.__setattr__(self, "estimate_link_sigma", prior)
        if self.side is not None:
            object.__setattr__(self, "side", Side.parse(self.side).value)
        object.__setattr__(self, "track", TrackMode.parse(self.track))
        if self.track not in (TrackMode.NONE, TrackMode.EKF):
            raise ConfigError(f"live tracking is causal: --track none or ekf, not {self.track.value}")
        # Each value names its option; inf passed "> 0" and was refused by the tracker under its own names.
        if not (math.isfinite(self.max_age_s) and self.max_age_s > 0):
            raise ConfigError(f"--max-age: window {self.max_age_s} s; expected a finite value > 0")
        if not (math.isfinite(self.sigma_m) and self.sigma_m > 0):
            raise ConfigError(f"--sigma: range sigma {self.sigma_m} m; expected a finite value > 0")
        if self.accel_psd is not None and not 0 < self.accel_psd <= MAX_Q:
            raise ConfigError(
                f"--q (tracker process noise) {self.accel_psd:g} m²/s³; expected > 0 and at most {MAX_Q:g}"
            )
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise ConfigError(f"--max-gap: track gap {self.max_gap_s} s; expected a finite value > 0")
        if not (math.isfinite(self.coop_window_s) and self.coop_window_s > 0):
            raise ConfigError(
                f"--coop-window: cooperative window {self.coop_window_s} s; expected a finite value > 0"
            )
        # As solve's (it was checked after a return, never: -1 ran).
        if len(self.bias_sigma) != 2 or not all(math.isfinite(v) and v >= 0 for v in self.bias_sigma):
            raise ConfigError(f"--bias-sigma {self.bias_sigma}; expected LINK,COMMON in m, finite, 0 or more")
        check_stated_bias("--tag-bias", self.tag_bias)
        check_stated_bias("--bias-mean", self.bias_mean)
        if self.bias_mean is not None:
            if self.tag_bias is not None:
                raise ConfigError("--bias-mean with --tag-bias: a stated bias is taken off, not estimated")
            if len(self.bias_sigma) == 2 and self.bias_sigma[1] == 0:
                raise ConfigError(
                    "--bias-mean with a common --bias-sigma of 0 (calibrated radios): nothing is estimated; "
                    "--tag-bias states a bias"
                )

    @property
    def common_bias_mean(self) -> float:
        """The prior's mean of the common bias, m (``bias_mean``, or the library's)."""
        return COMMON_BIAS_MEAN_M if self.bias_mean is None else self.bias_mean
