"""The TIERS UAV-UGV set-up of Xianjia et al. 2021 (seed 001): anchor layouts, tags, flights, TDMA ranging.

- Anchors: four responders on a square whose side is the separation: 0.6 m (small UGV), 1.2 m (large UGV),
  and 3, 4, 12, 16 m (tripods / fixed beacons), as in the paper's Figs. 3-4. UGV anchors sit at 0.3 m on
  the robot, tripod beacons at 1.0 m.
- UAV: one tag at the centre, or two tags ``baseline_m`` apart along the body x axis (:func:`tag_offsets`).
- Flights: a vertical climb to 30 m above the anchors' centre, and an 8 x 8 m square at 5, 10 or 20 m.
- Ranging: iterative TDMA, each initiator (tag) ranging with each responder in turn at ``rate_hz`` single
  exchanges per second; range noise N(0, 0.1 m) as the paper's simulation (its Eq. 1).

A path is a polyline of waypoints flown at constant speed; :func:`sample_path` gives its position at any time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.sim.scenes import Scene

__all__ = [
    "TIERS_SEPARATIONS_M",
    "TIERS_SIGMA_M",
    "TdmaSchedule",
    "TiersFlight",
    "path_length",
    "sample_path",
    "square_path",
    "tag_offsets",
    "tdma_schedule",
    "tiers_scene",
    "vertical_path",
]

#: Anchor separations of the paper's simulations (m): small UGV, large UGV, tripods.
TIERS_SEPARATIONS_M = (0.6, 1.2, 3.0, 4.0, 12.0, 16.0)
#: Range noise of the paper's simulation (m).
TIERS_SIGMA_M = 0.1
_UGV_MAX_SEPARATION_M = 1.2


class TiersFlight(Choice):
    """The paper's simulated flights."""

    __label__ = "TIERS flight"

    VERTICAL = "vertical"
    SQUARE5 = "square5"
    SQUARE10 = "square10"
    SQUARE20 = "square20"

    def waypoints(self) -> FloatArray:
        """(W, 3) float64, m: the planned polyline."""
        if self is TiersFlight.VERTICAL:
            return vertical_path()
        return square_path(altitude_m=float(self.value.removeprefix("square")))


def tiers_scene(separation_m: float, height_m: float | None = None) -> Scene:
    """Four anchors on a square of side ``separation_m`` centred on the origin.

    Parameters
    ----------
    separation_m : float, m
        Side of the square (0.6 and 1.2 m are UGV-mounted, larger values fixed beacons).
    height_m : float, m, optional
        Anchor height; default 0.3 m on a UGV (separation <= 1.2 m), else 1.0 m on tripods.
    """
    if not separation_m > 0:
        raise ConfigError(f"TIERS scene: separation must be positive; got {separation_m} m")
    h = (0.3 if separation_m <= _UGV_MAX_SEPARATION_M else 1.0) if height_m is None else height_m
    s = separation_m / 2.0
    anchors = np.array([[-s, -s, h], [s, -s, h], [s, s, h], [-s, s, h]], dtype=np.float64)
    kind = "ugv" if separation_m <= _UGV_MAX_SEPARATION_M else "beacons"
    return Scene(
        name=f"tiers-{kind}-{separation_m:g}m", anchors=anchors, anchor_ids=np.arange(4, dtype=np.int64)
    )


def tag_offsets(n_tags: int, baseline_m: float = 0.4) -> FloatArray:
    """Tag positions in the UAV body frame: ``(n_tags, 3)`` m (1 tag at the origin, 2 along body x)."""
    if n_tags == 1:
        return np.zeros((1, 3))
    if n_tags == 2:
        return np.array([[baseline_m / 2, 0.0, 0.0], [-baseline_m / 2, 0.0, 0.0]])
    raise ConfigError(f"TIERS UAV carries 1 or 2 tags; got {n_tags}")


def vertical_path(
    altitude_m: float = 30.0, start_altitude_m: float = 1.5, xy: tuple[float, float] = (1.0, 1.0)
) -> FloatArray:
    """Straight vertical climb from ``start_altitude_m`` to ``altitude_m`` above ``xy``: ``(2, 3)`` m."""
    if not altitude_m > start_altitude_m:
        raise ConfigError(
            f"vertical path: altitude {altitude_m} m must exceed the start {start_altitude_m} m"
        )
    return np.array([[xy[0], xy[1], start_altitude_m], [xy[0], xy[1], altitude_m]], dtype=np.float64)


def square_path(
    side_m: float = 8.0, altitude_m: float = 5.0, corner: tuple[float, float] = (-4.0, -4.0)
) -> FloatArray:
    """An ``side_m`` square at constant altitude, closed: ``(5, 3)`` m (start corner repeated at the end)."""
    if not side_m > 0 or not altitude_m > 0:
        raise ConfigError(f"square path: side and altitude must be positive; got {side_m}, {altitude_m}")
    x0, y0 = corner
    xy = np.array([[x0, y0], [x0 + side_m, y0], [x0 + side_m, y0 + side_m], [x0, y0 + side_m], [x0, y0]])
    return np.column_stack([xy, np.full(5, altitude_m)])


def path_length(waypoints: npt.ArrayLike) -> float:
    """Length of a polyline ``(W, 3)`` (m)."""
    w = np.asarray(waypoints, dtype=np.float64)
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())


def sample_path(waypoints: npt.ArrayLike, speed_mps: float, times_s: npt.ArrayLike) -> FloatArray:
    """Position along a polyline flown at constant speed, at each time (clamped at the ends).

    Parameters
    ----------
    waypoints : (W, 3) float, m
    speed_mps : float, m/s
    times_s : (N,) float, s

    Returns
    -------
    (N, 3) float64, m
    """
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 2:
        raise ConfigError(f"path: waypoints have shape {w.shape}; expected (W >= 2, 3)")
    if not speed_mps > 0:
        raise ConfigError(f"path: speed must be positive; got {speed_mps} m/s")
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.clip(np.asarray(times_s, dtype=np.float64) * speed_mps, 0.0, cum[-1])
    return np.column_stack([np.interp(s, cum, w[:, i]) for i in range(3)])


@dataclass(frozen=True, slots=True)
class TdmaSchedule:
    """Iterative TDMA: slot ``s`` at ``times_s[s]`` ranges initiator ``initiator[s]`` with ``responder[s]``.

    Attributes
    ----------
    times_s : (S,) float64, s
    initiator : (S,) int64
        Tag index 0..K-1.
    responder : (S,) int64
        Anchor index 0..M-1.
    cycle : (S,) int64
        Index of the round in which every (initiator, responder) pair ranged once.
    """

    times_s: FloatArray
    initiator: IntArray
    responder: IntArray
    cycle: IntArray

    @property
    def cycles(self) -> int:
        """Number of complete rounds."""
        return int(self.cycle.max()) + 1 if len(self.cycle) else 0


def tdma_schedule(n_initiators: int, n_responders: int, rate_hz: float, duration_s: float) -> TdmaSchedule:
    """Each initiator ranges with each responder in turn, ``rate_hz`` exchanges per second, whole rounds only.

    Parameters
    ----------
    n_initiators, n_responders : int
    rate_hz : float
        Single exchanges per second (the round rate is ``rate_hz / (n_initiators * n_responders)``).
    duration_s : float, s
    """
    if n_initiators < 1 or n_responders < 1:
        raise ConfigError(f"TDMA: need initiators and responders; got {n_initiators}, {n_responders}")
    if not rate_hz > 0 or not duration_s > 0:
        raise ConfigError(f"TDMA: rate and duration must be positive; got {rate_hz} Hz, {duration_s} s")
    per_cycle = n_initiators * n_responders
    cycles = int(duration_s * rate_hz // per_cycle)
    if cycles < 1:
        raise ConfigError(
            f"TDMA: {duration_s} s at {rate_hz} Hz holds no complete round of {per_cycle} slots"
        )
    slot = np.arange(cycles * per_cycle)
    within = slot % per_cycle
    return TdmaSchedule(
        times_s=slot / rate_hz,
        initiator=(within // n_responders).astype(np.int64),
        responder=(within % n_responders).astype(np.int64),
        cycle=(slot // per_cycle).astype(np.int64),
    )
