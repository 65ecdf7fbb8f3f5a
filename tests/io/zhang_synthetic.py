"""Builder of a small synthetic Zhang-layout dataset, so the reader is tested without the shared copy.

Two environments like the real ones: Environment0 with ``Flying_straight`` and Environment1 with
``Flying_circle`` (whose frames, as in the real data, carry id 0xFF in block 5 while still holding UAV6's
ranges), five points, seven UAVs, channels 2 and 3, and four static captures that start mid-frame.
"""

from __future__ import annotations

import numpy as np

from uwbswarm.io import Environment, Flight, PointChannel, StaticCapture, ZhangDataset
from uwbswarm.protocol.linktrack import AnchorFrame0

POINTS = 5
UAVS = 7
CHANNELS = (2, 3)
OUTDOOR_ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]]
)
INDOOR_ANCHORS_M = np.array(
    [
        [0, 0, 0],
        [18.8, 0, 0],
        [18.8, 15, 0],
        [0, 15, 0],
        [0, 0, 6.6],
        [18.8, 0, 6.6],
        [18.8, 15, 6.6],
        [0, 15, 6.6],
    ]
)
#: Block id bytes of blocks 0..6 in the synthetic circle flight (block 5 = 0xFF, as in the real one).
CIRCLE_IDS = (0, 0, 1, 0, 1, 0xFF, 1)


def _ranges(rng: np.random.Generator, planned: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(P, K, 8) noisy ranges with a few missing ones."""
    d = np.linalg.norm(planned[:, :, None, :] - anchors[None, None], axis=-1)
    r = d + rng.normal(0.0, 0.3, size=d.shape)
    r[rng.random(d.shape) < 0.05] = np.nan
    return r


def make_dataset(seed: int = 2025) -> ZhangDataset:
    """The synthetic dataset (deterministic in ``seed``)."""
    rng = np.random.default_rng(seed)
    straight = rng.uniform([1, 3, 4.7], [17, 8, 5.0], size=(POINTS, UAVS, 3))
    circle = rng.uniform([3, 1, 0.5], [11, 9, 4.8], size=(POINTS, UAVS, 3))
    ranges_s = {c: _ranges(rng, straight, OUTDOOR_ANCHORS_M) for c in CHANNELS}
    fixes_s = {c: straight + rng.normal(0, 1.0, size=straight.shape) for c in CHANNELS}
    flight_s = Flight.from_si(0, "Flying_straight", straight, ranges_s, fixes_s)
    meas = []
    for c in CHANNELS:
        r = _ranges(rng, circle, INDOOR_ANCHORS_M)
        for i in range(POINTS):
            frame = AnchorFrame0.from_ranges(
                r[i], tag_ids=CIRCLE_IDS, system_time_ms=10_000 - 100 * i
            ).encode()
            meas.append(PointChannel.from_si(i + 1, c, r[i], circle[i] + 0.5, frame=frame))
    flight_c = Flight.from_measurements(1, "Flying_circle", circle, meas)
    envs = {
        0: Environment.from_si(0, OUTDOOR_ANCHORS_M, {flight_s.name: flight_s}),
        1: Environment.from_si(1, INDOOR_ANCHORS_M, {flight_c.name: flight_c}),
    }
    static = []
    for n, (site, prop, ch, dist) in enumerate(
        [
            ("Outdoor", "LOS", 2, 1),
            ("Outdoor", "NLOS", 5, 7),
            ("Indoor", "LOS", 3, 2),
            ("Indoor", "NLOS", 4, 7),
        ]
    ):
        true = StaticCapture.from_bytes(site, prop, ch, dist, 1, b"").true_m
        frames = [
            AnchorFrame0.from_ranges(
                [[true + rng.normal(0, 0.1)] + [np.nan] * 7], local_time_ms=20 * i
            ).encode()
            for i in range(6 + n)
        ]
        # start mid-frame and end with a torn frame, like the real captures
        data = frames[0][300:] + b"".join(frames[1:]) + frames[0][:100]
        static.append(StaticCapture.from_bytes(site, prop, ch, dist, n + 1, data))
    return ZhangDataset(envs, tuple(static))
