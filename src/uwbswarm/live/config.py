"""The live estimator's options, kept apart from it so that the CLI reads them cheaply."""

from __future__ import annotations

from dataclasses import dataclass

from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.solvers.methods import Method

__all__ = ["DEFAULT_COOP_WINDOW_S", "EstimatorConfig", "TrackMode"]

#: Default cooperative window, s: five frame periods at 50 Hz (see :mod:`uwbswarm.live.estimate`).
DEFAULT_COOP_WINDOW_S = 0.1


class TrackMode(Choice):
    """Filtering after the per-epoch solve."""

    __label__ = "track mode"

    NONE = "none"
    EKF = "ekf"


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """How fixes are made.

    Attributes
    ----------
    method : str
        A :class:`uwbswarm.solvers.Method` value.
    track : TrackMode
    sigma_m : float, m
        Range standard deviation.
    accel_psd : float, m²/s³
        Acceleration noise power spectral density of the constant-velocity model.
    max_gap_s : float, s
        A tag silent for longer starts a new track.
    screen : bool
        With tracking: also solve every tracked tag at every frame and give its filter only the ranges the
        robust solver kept (costs the solve; by default the filter's own chi-square gate screens them).
    coop : bool
        Solve tags linked by recent inter-UAV ranges jointly (:func:`uwbswarm.coop.solve_cluster`) instead of
        one by one (see the module notes).
    coop_window_s : float, s
        With ``coop``: anchor and inter-UAV ranges heard within this time before the frame form its cluster.
    """

    method: str = "auto"
    track: TrackMode = TrackMode.EKF
    sigma_m: float = 0.1
    accel_psd: float = 1.0
    max_gap_s: float = 2.0
    screen: bool = False
    coop: bool = False
    coop_window_s: float = DEFAULT_COOP_WINDOW_S

    def __post_init__(self) -> None:
        Method.parse(self.method)
        object.__setattr__(self, "track", TrackMode.parse(self.track))
        if not self.sigma_m > 0:
            raise ConfigError(f"range sigma {self.sigma_m} m; expected > 0")
        if not self.accel_psd >= 0:
            raise ConfigError(f"acceleration PSD {self.accel_psd} m²/s³; expected >= 0")
        if not self.max_gap_s > 0:
            raise ConfigError(f"track gap {self.max_gap_s} s; expected > 0")
        if not self.coop_window_s > 0:
            raise ConfigError(f"cooperative window {self.coop_window_s} s; expected > 0")
