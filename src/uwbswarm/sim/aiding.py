"""Error models of the other positioning sources the TIERS paper compares with UWB: GNSS and VIO.

GNSS in an urban canyon (:class:`GnssModel`): the error of each axis is a constant bias drawn per run
(multipath from a building does not average out), plus a first-order Gauss-Markov process
``b[k+1] = exp(-dt/tau) b[k] + w``, ``var(w) = sigma^2 (1 - exp(-2 dt/tau))`` (stationary std ``sigma``),
plus white noise; vertical sigmas are larger than horizontal ones. Outages (no fix) start as a Poisson process
and last an exponentially distributed time.

Visual-inertial odometry (:class:`VioModel`): starts exact; its error is a random walk whose increments grow
with altitude (features get farther and fewer): ``de = sigma_rw sqrt(dt) (1 + z / altitude_scale_m) n``.
Above ``loss_altitude_m`` tracking is lost (the paper: VIO unusable beyond about 8 m): from then on the
estimate diverges with a constant velocity error and ``valid`` is False.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.errors import ConfigError

__all__ = ["AidingTrack", "GnssModel", "VioModel"]


@dataclass(frozen=True, slots=True)
class AidingTrack:
    """Positions reported by an aiding source.

    Attributes
    ----------
    times_s : (N,) float64, s
    positions : (N, 3) float64, m
        NaN where the source gave nothing (GNSS outage).
    valid : (N,) bool
        The source reports a usable fix.
    """

    times_s: FloatArray
    positions: FloatArray
    valid: BoolArray


def _check_track(times_s: npt.ArrayLike, truth: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(times_s, dtype=np.float64)
    p = np.asarray(truth, dtype=np.float64)
    if t.ndim != 1 or p.shape != (len(t), 3):
        raise ConfigError(f"aiding: times {t.shape} and positions {p.shape} must be (N,) and (N, 3)")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ConfigError("aiding: times must increase strictly")
    return t, p


@dataclass(frozen=True, slots=True)
class GnssModel:
    """Urban-multipath GNSS receiver (see the module docstring); sigmas in m, times in s.

    Attributes
    ----------
    bias_sigma_m : (horizontal, vertical) std of the per-run bias
    correlated_sigma_m : (horizontal, vertical) stationary std of the Gauss-Markov error
    tau_s : correlation time of the Gauss-Markov error
    white_sigma_m : (horizontal, vertical) std of the white noise
    outage_rate_hz : mean outages per second
    outage_mean_s : mean outage duration
    """

    bias_sigma_m: tuple[float, float] = (1.5, 3.0)
    correlated_sigma_m: tuple[float, float] = (1.0, 2.0)
    tau_s: float = 30.0
    white_sigma_m: tuple[float, float] = (0.3, 0.6)
    outage_rate_hz: float = 1.0 / 120.0
    outage_mean_s: float = 5.0

    def __post_init__(self) -> None:
        values = (*self.bias_sigma_m, *self.correlated_sigma_m, *self.white_sigma_m, self.outage_rate_hz)
        if min(values) < 0 or not self.tau_s > 0 or not self.outage_mean_s > 0:
            raise ConfigError(f"GnssModel: sigmas and rates must be >= 0, times > 0; got {self}")

    def apply(self, times_s: npt.ArrayLike, truth: npt.ArrayLike, rng: np.random.Generator) -> AidingTrack:
        """GNSS fixes of a true trajectory ``truth`` ``(N, 3)`` m sampled at ``times_s`` ``(N,)`` s."""
        t, p = _check_track(times_s, truth)
        n = len(t)
        axis = np.array([0, 0, 1])
        bias = rng.normal(0.0, np.asarray(self.bias_sigma_m)[axis])
        sig = np.asarray(self.correlated_sigma_m)[axis]
        dt = np.diff(t, prepend=t[0] if n else 0.0)
        phi = np.exp(-dt / self.tau_s)
        drive = rng.standard_normal((n, 3)) * sig * np.sqrt(1.0 - phi**2)[:, None]
        gm = np.empty((n, 3))
        if n:
            gm[0] = rng.normal(0.0, sig)
        for k in range(1, n):  # first-order recursion; scipy.signal.lfilter needs a constant dt
            gm[k] = phi[k] * gm[k - 1] + drive[k]
        white = rng.standard_normal((n, 3)) * np.asarray(self.white_sigma_m)[axis]
        valid = np.ones(n, dtype=bool)
        if n and self.outage_rate_hz > 0:
            span = t[-1] - t[0]
            starts = t[0] + rng.uniform(0.0, span, rng.poisson(self.outage_rate_hz * span))
            for s, d in zip(starts, rng.exponential(self.outage_mean_s, len(starts)), strict=True):
                valid &= ~((t >= s) & (t < s + d))
        out = p + bias + gm + white
        out[~valid] = np.nan
        return AidingTrack(times_s=t, positions=out, valid=valid)


@dataclass(frozen=True, slots=True)
class VioModel:
    """Visual-inertial odometry drifting with time and altitude, lost above a height (module docstring).

    Attributes
    ----------
    random_walk_m_per_sqrt_s : float
        Position random-walk intensity near the ground.
    altitude_scale_m : float
        Altitude at which the drift rate has doubled.
    loss_altitude_m : float
        Tracking is lost the first time the true altitude exceeds this.
    divergence_mps : float
        Speed of the error growth after the loss.
    """

    random_walk_m_per_sqrt_s: float = 0.02
    altitude_scale_m: float = 3.0
    loss_altitude_m: float = 8.0
    divergence_mps: float = 0.5

    def __post_init__(self) -> None:
        if self.random_walk_m_per_sqrt_s < 0 or not self.altitude_scale_m > 0 or self.divergence_mps < 0:
            raise ConfigError(f"VioModel: parameters must be non-negative (scale > 0); got {self}")

    def apply(self, times_s: npt.ArrayLike, truth: npt.ArrayLike, rng: np.random.Generator) -> AidingTrack:
        """VIO positions of ``truth`` ``(N, 3)`` m at ``times_s`` ``(N,)`` s; the error starts at 0."""
        t, p = _check_track(times_s, truth)
        n = len(t)
        dt = np.diff(t, prepend=t[0] if n else 0.0)
        growth = 1.0 + np.maximum(p[:, 2], 0.0) / self.altitude_scale_m
        steps = rng.standard_normal((n, 3)) * (self.random_walk_m_per_sqrt_s * np.sqrt(dt) * growth)[:, None]
        err = np.cumsum(steps, axis=0)
        above = p[:, 2] > self.loss_altitude_m
        valid = ~np.maximum.accumulate(above) if n else np.zeros(0, dtype=bool)
        if n and not valid.all():
            k0 = int(np.argmin(valid))
            direction = rng.standard_normal(3)
            direction /= np.linalg.norm(direction)
            err[k0:] += np.outer(t[k0:] - t[k0], direction * self.divergence_mps)
        return AidingTrack(times_s=t, positions=p + err, valid=valid)
