"""Timestamp-level two-way ranging (TWR) between two free-running clocks.

Two transceivers, an *initiator* A (the UAV tag) and a *responder* B (the anchor), each count time with a
DW1000-style 40-bit counter of period ``TICK_S = 1 / (128 * 499.2 MHz)`` (about 15.65 ps; the counter wraps
every 2**40 ticks, about 17.2 s). Each clock runs fast or slow by ``drift_ppm`` and starts at an arbitrary
offset, so the raw counter values of the two sides cannot be compared; only differences of one side's own
timestamps can.

The exchange simulated (true times ``t1 .. t6``; ``tof`` = distance / c)::

    A (initiator)            B (responder)
    t1  POLL  tx  TA1 ──────> t2  rx  TB1
                              t3  RESP tx TB2     (B waits reply1 on its own clock)
    t4  RESP  rx  TA2 <──────
    t5  FINAL tx  TA3 ──────> t6  rx  TB3         (A waits reply2 on its own clock)

With the names of the Zhang et al. 2025 paper (their Eq. 12; U = initiator, B = responder)::

    T_roundU = TA2 - TA1      T_replyU = TB2 - TB1      (the reply measured at B)
    T_roundB = TB3 - TB2      T_replyB = TA3 - TA2      (the reply measured at A)

the estimators are

* SS-TWR (only the first round trip):  ``tof = (T_roundU - T_replyU) / 2``
* symmetric DS-TWR: ``tof = (T_roundU - T_replyU + T_roundB - T_replyB) / 4``; exact only when both reply
  times are equal, otherwise biased by roughly ``(e_A - e_B) (reply1 - reply2) / 4``
* asymmetric DS-TWR (their Eq. 11):
  ``tof = (T_roundU T_roundB - T_replyU T_replyB) / (T_roundU + T_roundB + T_replyU + T_replyB)``,
  whose clock error is only of the order ``tof * (e_A + e_B) / 2`` (sub-millimetre for ppm crystals).

Distance = tof * c (their Eq. 13). SS-TWR's error is about ``(e_A - e_B) * reply / 2``: 40 ppm of relative
drift over a 1 ms reply is 20 ns, i.e. 6 m.

Everything is vectorised over ``n`` exchanges (arrays broadcast to ``(n,)``). Timestamps are carried as
float64 tick counts in ``[0, 2**40)``: integer-valued when ``quantise=True`` (float64 holds integers up to
2**53 exactly, so no precision is lost), fractional otherwise so that the clock-drift error alone can be
isolated. Wrap-around is undone by taking every difference modulo 2**40.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError

__all__ = [
    "COUNTER_BITS",
    "COUNTER_MODULUS",
    "SPEED_OF_LIGHT",
    "TICK_S",
    "TwrResult",
    "TwrScheme",
    "TwrTimestamps",
    "counter_ticks",
    "estimate_tof",
    "simulate_timestamps",
    "simulate_twr",
    "tick_difference",
]

#: Speed of light in vacuum (m/s); UWB propagation in air differs by ~3e-4, below this module's concern.
SPEED_OF_LIGHT = 299_792_458.0
#: DW1000 timestamp resolution: 1 / (128 * 499.2 MHz), about 15.65 ps.
TICK_S = 1.0 / (128 * 499.2e6)
#: Width of the DW1000 system-time and timestamp counters.
COUNTER_BITS = 40
#: The counters wrap at this many ticks (about 17.2 s).
COUNTER_MODULUS = float(2**COUNTER_BITS)


class TwrScheme(Choice):
    """Which two-way ranging estimator to apply to the timestamps."""

    __label__ = "TWR scheme"

    SS = "ss"
    DS_SYMMETRIC = "ds-symmetric"
    DS_ASYMMETRIC = "ds-asymmetric"


@dataclass(frozen=True, slots=True)
class TwrTimestamps:
    """The six counter readings of one batch of exchanges, in ticks (float64, in ``[0, 2**40)``).

    Attributes
    ----------
    ta1, ta2, ta3 : (n,) float64, ticks
        Initiator: POLL tx, RESP rx, FINAL tx (the paper's T_U1, T_U2, T_U3).
    tb1, tb2, tb3 : (n,) float64, ticks
        Responder: POLL rx, RESP tx, FINAL rx (the paper's T_B1, T_B2, T_B3).
    """

    ta1: FloatArray
    ta2: FloatArray
    ta3: FloatArray
    tb1: FloatArray
    tb2: FloatArray
    tb3: FloatArray


@dataclass(frozen=True, slots=True)
class TwrResult:
    """Ranges estimated from simulated exchanges.

    Attributes
    ----------
    scheme : TwrScheme
    tof_s : (n,) float64, s
        Estimated time of flight.
    range_m : (n,) float64, m
        ``tof_s * SPEED_OF_LIGHT`` (Eq. 13).
    error_m : (n,) float64, m
        ``range_m`` minus the true distance.
    """

    scheme: TwrScheme
    tof_s: FloatArray
    range_m: FloatArray
    error_m: FloatArray


def counter_ticks(local_time_s: npt.ArrayLike, quantise: bool = True) -> FloatArray:
    """Reading of a 40-bit tick counter at a local (clock) time.

    Parameters
    ----------
    local_time_s : (n,) float, s
        Time as the device's own clock sees it (may exceed the wrap period).
    quantise : bool
        Truncate to whole ticks as the hardware does; ``False`` keeps the fractional part.

    Returns
    -------
    (n,) float64, ticks in ``[0, 2**40)``
    """
    return _wrap(np.asarray(local_time_s, dtype=np.float64) / TICK_S, quantise)


def _wrap(ticks: FloatArray, quantise: bool) -> FloatArray:
    if quantise:
        ticks = np.floor(ticks)
    return np.asarray(np.mod(ticks, COUNTER_MODULUS), dtype=np.float64)


def tick_difference(later: npt.ArrayLike, earlier: npt.ArrayLike) -> FloatArray:
    """``later - earlier`` in ticks, undoing one wrap of the 40-bit counter.

    Valid for true intervals shorter than the wrap period (about 17.2 s).
    """
    diff = np.asarray(later, dtype=np.float64) - np.asarray(earlier, dtype=np.float64)
    return np.asarray(np.mod(diff, COUNTER_MODULUS), dtype=np.float64)


def simulate_timestamps(
    distance_m: npt.ArrayLike,
    reply1_s: npt.ArrayLike,
    reply2_s: npt.ArrayLike,
    drift_a_ppm: npt.ArrayLike,
    drift_b_ppm: npt.ArrayLike,
    offset_a_s: npt.ArrayLike = 0.0,
    offset_b_s: npt.ArrayLike = 0.0,
    start_s: npt.ArrayLike = 0.0,
    jitter_s: float = 0.0,
    rng: np.random.Generator | None = None,
    quantise: bool = True,
) -> TwrTimestamps:
    """Simulate the six timestamps of POLL / RESP / FINAL exchanges.

    Parameters
    ----------
    distance_m : (n,) float, m
        True distance between the antennas (constant during an exchange).
    reply1_s, reply2_s : (n,) float, s
        Reply delays as programmed on the responder (RESP after POLL) and the initiator (FINAL after RESP),
        each measured on that device's own clock.
    drift_a_ppm, drift_b_ppm : (n,) float, ppm
        Frequency error of each clock: local time = offset + (1 + drift * 1e-6) * true time.
    offset_a_s, offset_b_s : (n,) float, s
        Clock offsets (any value; the counters wrap).
    start_s : (n,) float, s
        True time of the POLL transmission.
    jitter_s : float, s
        Standard deviation of Gaussian timestamp noise added to every reading (leading-edge detection);
        needs ``rng`` when positive.
    rng : numpy.random.Generator, optional
    quantise : bool
        Truncate readings to whole ticks.

    Returns
    -------
    TwrTimestamps
        All arrays broadcast to the common shape ``(n,)``.
    """
    d, r1, r2, ea, eb, oa, ob, t1 = np.broadcast_arrays(
        *(
            np.atleast_1d(np.asarray(v, dtype=np.float64))
            for v in (
                distance_m,
                reply1_s,
                reply2_s,
                drift_a_ppm,
                drift_b_ppm,
                offset_a_s,
                offset_b_s,
                start_s,
            )
        )
    )
    if np.any(d < 0) or not np.all(np.isfinite(d)):
        raise ConfigError("TWR: distances must be finite and non-negative")
    if np.any(r1 <= 0) or np.any(r2 <= 0):
        raise ConfigError(
            f"TWR: reply times must be positive; got min reply1 {r1.min()} s, reply2 {r2.min()} s"
        )
    if jitter_s < 0:
        raise ConfigError(f"TWR: timestamp jitter must be non-negative; got {jitter_s} s")
    if jitter_s > 0 and rng is None:
        raise ConfigError("TWR: a numpy.random.Generator is needed for timestamp jitter")
    ka = 1.0 + ea * 1e-6
    kb = 1.0 + eb * 1e-6
    tof = d / SPEED_OF_LIGHT
    # True event times; a programmed delay of r local seconds lasts r / k true seconds.
    t2 = t1 + tof
    t3 = t2 + r1 / kb
    t4 = t3 + tof
    t5 = t4 + r2 / ka
    t6 = t5 + tof

    def read(offset: FloatArray, k: FloatArray, t: FloatArray) -> FloatArray:
        # Offset and elapsed time are converted separately so that large offsets do not eat the
        # float64 mantissa of the sub-tick part (both stay well below 2**53 ticks).
        local = np.mod(offset / TICK_S, COUNTER_MODULUS) + k * t / TICK_S
        if jitter_s > 0 and rng is not None:
            local = local + rng.normal(0.0, jitter_s / TICK_S, size=local.shape)
        return _wrap(local, quantise)

    return TwrTimestamps(
        ta1=read(oa, ka, t1),
        ta2=read(oa, ka, t4),
        ta3=read(oa, ka, t5),
        tb1=read(ob, kb, t2),
        tb2=read(ob, kb, t3),
        tb3=read(ob, kb, t6),
    )


def estimate_tof(ts: TwrTimestamps, scheme: TwrScheme | str) -> FloatArray:
    """Time of flight (s) from the six timestamps with the chosen estimator (module docstring)."""
    scheme = TwrScheme.parse(scheme)
    round_u = tick_difference(ts.ta2, ts.ta1)  # T_roundU, Eq. 12
    reply_u = tick_difference(ts.tb2, ts.tb1)  # T_replyU
    if scheme is TwrScheme.SS:
        return (round_u - reply_u) / 2.0 * TICK_S
    round_b = tick_difference(ts.tb3, ts.tb2)  # T_roundB
    reply_b = tick_difference(ts.ta3, ts.ta2)  # T_replyB
    if scheme is TwrScheme.DS_SYMMETRIC:
        return (round_u - reply_u + round_b - reply_b) / 4.0 * TICK_S
    # Eq. 11. Products are ~1e17 ticks^2 for 5 ms replies: float64 rounding there (~16 ticks^2) is
    # 1e-8 ticks after the division, far below one tick.
    num = round_u * round_b - reply_u * reply_b
    den = round_u + round_b + reply_u + reply_b
    return np.asarray(num / den * TICK_S, dtype=np.float64)


def simulate_twr(
    distance_m: npt.ArrayLike,
    scheme: TwrScheme | str,
    rng: np.random.Generator,
    reply1_s: npt.ArrayLike = 1e-3,
    reply2_s: npt.ArrayLike = 1e-3,
    drift_ppm: float = 20.0,
    jitter_s: float = 0.0,
    quantise: bool = True,
) -> TwrResult:
    """Range many exchanges between randomly drifting clocks and estimate the distance.

    Parameters
    ----------
    distance_m : (n,) float, m
    scheme : TwrScheme or str
        ``"ss"``, ``"ds-symmetric"`` or ``"ds-asymmetric"``.
    rng : numpy.random.Generator
        Draws each side's drift uniformly in ``[-drift_ppm, +drift_ppm]``, the clock offsets uniformly over
        the counter period (so wrap-arounds happen) and the start times in ``[0, 1)`` s.
    reply1_s, reply2_s : (n,) float, s
        Responder and initiator reply delays.
    drift_ppm : float, ppm
        Crystal tolerance (e.g. 20 for +-20 ppm).
    jitter_s : float, s
        Timestamp noise standard deviation.
    quantise : bool
        Truncate timestamps to whole ticks.

    Returns
    -------
    TwrResult
    """
    scheme = TwrScheme.parse(scheme)
    d = np.atleast_1d(np.asarray(distance_m, dtype=np.float64))
    n = d.shape[0]
    period = COUNTER_MODULUS * TICK_S
    ts = simulate_timestamps(
        d,
        reply1_s,
        reply2_s,
        drift_a_ppm=rng.uniform(-drift_ppm, drift_ppm, n),
        drift_b_ppm=rng.uniform(-drift_ppm, drift_ppm, n),
        offset_a_s=rng.uniform(0.0, period, n),
        offset_b_s=rng.uniform(0.0, period, n),
        start_s=rng.uniform(0.0, 1.0, n),
        jitter_s=jitter_s,
        rng=rng,
        quantise=quantise,
    )
    tof = estimate_tof(ts, scheme)
    rng_m = tof * SPEED_OF_LIGHT
    return TwrResult(scheme=scheme, tof_s=tof, range_m=rng_m, error_m=rng_m - d)
