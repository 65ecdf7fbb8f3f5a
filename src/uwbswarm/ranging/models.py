"""Composable, seeded range error models.

A model turns true distances into measured ranges. Every model is a frozen dataclass with

``apply(true_ranges, rng, *, channel=None, nlos=None) -> measured``

where ``true_ranges`` is any array (typically ``(N, M)`` or ``(N, K, M)``, axis 0 = epochs), the result has
the same shape and NaN marks a range that did not come (dropout, out of range). Models compose with
:class:`Chain`, which feeds each stage the previous output (stages that depend on the geometry, such as
:class:`DistanceNoise` or :class:`MaxRange`, look at the *true* range, not the corrupted one). The order of a
realistic chain is: physics (noise, bias, NLOS) -> radio (max range, dropouts) -> firmware (stale repeats,
quantisation).

Nothing draws from a global random state: every stage takes the caller's ``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.ranging.twr import TwrScheme, simulate_twr

__all__ = [
    "Chain",
    "ChannelBias",
    "DistanceBias",
    "DistanceNoise",
    "Dropout",
    "GaussianNoise",
    "LinkBias",
    "MaxRange",
    "Nlos",
    "Quantise",
    "RangeErrorModel",
    "StaleRepeat",
    "TwrClockError",
]


@runtime_checkable
class RangeErrorModel(Protocol):
    """Anything with the ``apply`` / ``step`` pair of the models in this module."""

    def apply(
        self,
        true_ranges: npt.ArrayLike,
        rng: np.random.Generator,
        *,
        channel: int | None = None,
        nlos: npt.ArrayLike | None = None,
    ) -> FloatArray: ...

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray: ...


class _Stage:
    """Shared ``apply``: validate, then run :meth:`step` on a copy of the true ranges."""

    __slots__ = ()

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        raise NotImplementedError

    def apply(
        self,
        true_ranges: npt.ArrayLike,
        rng: np.random.Generator,
        *,
        channel: int | None = None,
        nlos: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Measured ranges for ``true_ranges`` (m, any shape; NaN stays NaN).

        Parameters
        ----------
        true_ranges : array, m
        rng : numpy.random.Generator
        channel : int, optional
            LinkTrack channel (2..5 for the Zhang data), used by channel-dependent stages.
        nlos : bool array of the same shape, optional
            Which links are non-line-of-sight; :class:`Nlos` draws it when absent.
        """
        true = np.array(true_ranges, dtype=np.float64)
        if np.any(true[np.isfinite(true)] < 0):
            raise ConfigError("range model: true ranges must be non-negative")
        mask: BoolArray | None = None
        if nlos is not None:
            mask = np.broadcast_to(np.asarray(nlos, dtype=bool), true.shape)
        return self.step(true.copy(), true, rng, channel, mask)


def _check_prob(name: str, p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"{name}: probability must be in [0, 1]; got {p}")


def _check_nonneg(name: str, value: float) -> None:
    if not (value >= 0.0 and np.isfinite(value)):
        raise ConfigError(f"{name}: must be finite and non-negative; got {value}")


@dataclass(frozen=True, slots=True)
class GaussianNoise(_Stage):
    """Additive zero-mean Gaussian noise of standard deviation ``sigma_m`` (m)."""

    sigma_m: float

    def __post_init__(self) -> None:
        _check_nonneg("GaussianNoise.sigma_m", self.sigma_m)

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        return np.asarray(measured + rng.normal(0.0, self.sigma_m, measured.shape), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class DistanceNoise(_Stage):
    """Gaussian noise whose standard deviation grows with the true distance: ``sigma0_m + slope * d``.

    Attributes
    ----------
    sigma0_m : float, m
    slope : float, m per m (dimensionless)
    """

    sigma0_m: float
    slope: float

    def __post_init__(self) -> None:
        _check_nonneg("DistanceNoise.sigma0_m", self.sigma0_m)
        _check_nonneg("DistanceNoise.slope", self.slope)

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        sigma = self.sigma0_m + self.slope * np.nan_to_num(true)
        return np.asarray(measured + rng.standard_normal(measured.shape) * sigma, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class DistanceBias(_Stage):
    """A deterministic offset that may grow with the true distance: ``bias0_m + slope * d``.

    Attributes
    ----------
    bias0_m : float, m
    slope : float, m per m (either sign)
    """

    bias0_m: float
    slope: float = 0.0

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        return np.asarray(measured + self.bias0_m + self.slope * true, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class ChannelBias(_Stage):
    """A constant offset per channel; channels not listed (or no channel given) get ``default_m``.

    Attributes
    ----------
    biases_m : tuple of (channel, bias_m) pairs
    default_m : float, m
    """

    biases_m: tuple[tuple[int, float], ...]
    default_m: float = 0.0

    def bias(self, channel: int | None) -> float:
        """The offset (m) applied on ``channel``."""
        for ch, b in self.biases_m:
            if ch == channel:
                return b
        return self.default_m

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        return np.asarray(measured + self.bias(channel), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class LinkBias(_Stage):
    """A constant Gaussian offset per link, drawn once per call and held over all epochs (axis 0).

    Models the per-setup systematic offsets seen in the Zhang static tests (a link's median error differs
    from the channel's trend by a few centimetres to decimetres) and in the flights (links biased by metres).

    Attributes
    ----------
    sigma_m : float, m
        Standard deviation of the per-link offset.
    """

    sigma_m: float

    def __post_init__(self) -> None:
        _check_nonneg("LinkBias.sigma_m", self.sigma_m)

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        link_shape = measured.shape[1:] if measured.ndim > 0 else ()
        return np.asarray(measured + rng.normal(0.0, self.sigma_m, link_shape), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Nlos(_Stage):
    """Non-line-of-sight excess delay: a positive, Gamma-distributed bias on NLOS links.

    A link is NLOS where the caller's ``nlos`` mask says so; without a mask each range is NLOS with
    ``probability``. The excess is ``offset_m + Gamma(shape, scale_m)`` (always >= ``offset_m`` >= 0, so the
    bias is positive), plus Gaussian noise ``extra_sigma_m``.

    Attributes
    ----------
    probability : float
    shape : float
        Gamma shape k (> 0).
    scale_m : float, m
        Gamma scale theta; the mean excess is ``offset_m + shape * scale_m``.
    offset_m : float, m
    extra_sigma_m : float, m
    """

    probability: float
    shape: float
    scale_m: float
    offset_m: float = 0.0
    extra_sigma_m: float = 0.0

    def __post_init__(self) -> None:
        _check_prob("Nlos.probability", self.probability)
        if not self.shape > 0:
            raise ConfigError(f"Nlos.shape: Gamma shape must be positive; got {self.shape}")
        _check_nonneg("Nlos.scale_m", self.scale_m)
        _check_nonneg("Nlos.offset_m", self.offset_m)
        _check_nonneg("Nlos.extra_sigma_m", self.extra_sigma_m)

    @property
    def mean_bias_m(self) -> float:
        """Mean excess range on an NLOS link (m)."""
        return self.offset_m + self.shape * self.scale_m

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        mask = rng.random(measured.shape) < self.probability if nlos is None else nlos
        excess = self.offset_m + rng.gamma(self.shape, self.scale_m, measured.shape)
        excess = (
            excess + rng.normal(0.0, self.extra_sigma_m, measured.shape) if self.extra_sigma_m else excess
        )
        return np.asarray(np.where(mask, measured + excess, measured), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class MaxRange(_Stage):
    """No range (NaN) where the true distance exceeds ``max_m``."""

    max_m: float

    def __post_init__(self) -> None:
        if not self.max_m > 0:
            raise ConfigError(f"MaxRange.max_m must be positive; got {self.max_m}")

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        return np.asarray(np.where(true > self.max_m, np.nan, measured), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Dropout(_Stage):
    """Each range is lost (NaN) independently with ``probability``."""

    probability: float

    def __post_init__(self) -> None:
        _check_prob("Dropout.probability", self.probability)

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        return np.asarray(np.where(rng.random(measured.shape) < self.probability, np.nan, measured))


@dataclass(frozen=True, slots=True)
class StaleRepeat(_Stage):
    """With ``probability`` a range repeats the previous epoch's reported value on the same link.

    Axis 0 is time. A repeat of a repeat carries the older value forward, as a module that keeps sending
    its last distance does. The first epoch is never stale.
    """

    probability: float

    def __post_init__(self) -> None:
        _check_prob("StaleRepeat.probability", self.probability)

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        if measured.ndim == 0 or measured.shape[0] < 2 or self.probability == 0:
            return measured
        out = measured.copy()
        stale = rng.random(measured.shape) < self.probability
        # Sequential over epochs (each repeat depends on the previous output); vectorised over links.
        for i in range(1, out.shape[0]):
            out[i] = np.where(stale[i], out[i - 1], out[i])
        return out


@dataclass(frozen=True, slots=True)
class Quantise(_Stage):
    """Round to a resolution (1 cm for ANCHOR_FRAME0's uint16 centimetres) and clip at ``min_m``."""

    step_m: float = 0.01
    min_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.step_m > 0:
            raise ConfigError(f"Quantise.step_m must be positive; got {self.step_m}")

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        return np.asarray(np.maximum(np.round(measured / self.step_m) * self.step_m, self.min_m))


@dataclass(frozen=True, slots=True)
class TwrClockError(_Stage):
    """The clock-drift and tick error of a two-way ranging scheme, from the timestamp simulation.

    Each range is one simulated exchange (:func:`uwbswarm.ranging.twr.simulate_twr`) at its true distance with
    fresh random drifts in ``[-drift_ppm, drift_ppm]``; the stage adds that exchange's error. Use
    ``"ss"`` to see what single-sided TWR would do to a scene.

    Attributes
    ----------
    scheme : str
        ``"ss"``, ``"ds-symmetric"`` or ``"ds-asymmetric"``.
    drift_ppm : float
    reply1_s, reply2_s : float, s
    """

    scheme: str = "ds-asymmetric"
    drift_ppm: float = 20.0
    reply1_s: float = 1e-3
    reply2_s: float = 1e-3

    def __post_init__(self) -> None:
        TwrScheme.parse(self.scheme)
        _check_nonneg("TwrClockError.drift_ppm", self.drift_ppm)
        if not (self.reply1_s > 0 and self.reply2_s > 0):
            raise ConfigError(
                f"TwrClockError: reply times must be positive; got {self.reply1_s}, {self.reply2_s}"
            )

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        flat = np.nan_to_num(true.ravel())
        res = simulate_twr(flat, self.scheme, rng, self.reply1_s, self.reply2_s, drift_ppm=self.drift_ppm)
        return np.asarray(measured + res.error_m.reshape(true.shape), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Chain(_Stage):
    """Apply ``stages`` in order, each to the previous one's output."""

    stages: tuple[RangeErrorModel, ...] = field(default_factory=tuple)

    def step(
        self,
        measured: FloatArray,
        true: FloatArray,
        rng: np.random.Generator,
        channel: int | None,
        nlos: BoolArray | None,
    ) -> FloatArray:
        for stage in self.stages:
            measured = stage.step(measured, true, rng, channel, nlos)
        return np.asarray(measured, dtype=np.float64)

    def then(self, *more: RangeErrorModel) -> Chain:
        """A new chain with ``more`` stages appended."""
        return Chain(stages=(*self.stages, *more))
