"""Check a recorded capture against what the emulator sent: frames intact, range table, range errors.

This is the device stage of the demo: the emulator writes ANCHOR_FRAME0 frames onto a pseudo-terminal, the
recorder stores what arrives, and here the capture is decoded in bulk into range-contract rows (a raw
capture, so the vendor view: tag = the block's id byte, which the emulator sets to k for tag k; anchor A_j is
anchor_id j + 1) whose ranges are compared with the true distances of the emulated scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.device import RoundtripResult, roundtrip
from uwbswarm.io.tables import RangeTable
from uwbswarm.protocol.bulk import ranging_frames
from uwbswarm.protocol.ranges import ranges_from_frames
from uwbswarm.protocol.view import default_view
from uwbswarm.ranging.stats import ErrorStats, error_stats

__all__ = ["CaptureCheck", "check_capture", "run_device_roundtrip"]


@dataclass(frozen=True, slots=True)
class CaptureCheck:
    """The decoded capture of an emulator round trip, compared with the emulator's truth.

    Attributes
    ----------
    frames_sent, frames_decoded : int
    bytes_sent, bytes_received : int
    intact : bool
        The capture equals the bytes sent.
    ranges : RangeTable
        Columns ``t`` (s, from the frame's local time), ``tag_id`` (0..K-1, the id bytes), ``anchor_id``
        (1..8), ``range_m``, plus ``error_m`` (range minus true distance, m).
    per_tag : DataFrame
        One row per tag: ``tag_id`` (0..K-1), ``ranges``, ``mean_m``, ``median_m``, ``std_m``, ``p95_m``
        (|error|).
    overall : ErrorStats
        Range-error statistics over every range.
    rate_hz : float
        Frame rate the emulator achieved.
    elapsed_s : float
        Wall time of the round trip.
    """

    frames_sent: int
    frames_decoded: int
    bytes_sent: int
    bytes_received: int
    intact: bool
    ranges: RangeTable
    per_tag: pd.DataFrame
    overall: ErrorStats
    rate_hz: float
    elapsed_s: float


def check_capture(result: RoundtripResult) -> CaptureCheck:
    """Decode ``result.capture`` in bulk and compare its ranges with the true distances of the scene."""
    frames = ranging_frames(Path(result.capture).read_bytes())
    # A raw capture: the vendor view, tag = the block's id byte (the emulator gives tag k id k), A_j = j + 1.
    rows = ranges_from_frames(frames, default_view(result.capture)).anchor
    n_tags = result.truth_m.shape[1]
    n = min(len(frames), result.truth_m.shape[0])
    keep = (rows.frame_index < n) & (rows.tag_id < n_tags)
    f, k, m = rows.frame_index[keep], rows.tag_id[keep], rows.anchor_id[keep] - 1
    anchors = np.asarray(result.anchors_m, dtype=np.float64)
    error = rows.range_m[keep] - np.linalg.norm(result.truth_m[f, k] - anchors[m], axis=-1)
    frame = pd.DataFrame(
        {
            "t": rows.t[keep],
            "tag_id": rows.tag_id[keep],
            "anchor_id": rows.anchor_id[keep],
            "range_m": rows.range_m[keep],
            "error_m": error,
        }
    )
    per_tag = []
    for tag in range(n_tags):
        s = error_stats(error[k == tag])
        per_tag.append(
            {
                "tag_id": tag,
                "ranges": s.count,
                "mean_m": s.mean_m,
                "median_m": s.median_m,
                "std_m": s.std_m,
                "p95_m": s.p95_m,
            }
        )
    return CaptureCheck(
        frames_sent=len(result.frames_sent),
        frames_decoded=len(frames),
        bytes_sent=result.bytes_sent,
        bytes_received=result.bytes_received,
        intact=result.intact,
        ranges=RangeTable(frame=frame),
        per_tag=pd.DataFrame(per_tag),
        overall=error_stats(error),
        rate_hz=result.achieved_rate_hz,
        elapsed_s=result.elapsed_s,
    )


def run_device_roundtrip(
    folder: str | Path, duration_s: float = 1.0, tags: int = 4, seed: int = 0, noise_std_m: float = 0.05
) -> CaptureCheck:
    """Emulate a LinkTrack for ``duration_s``, record it over a pseudo-terminal into ``folder``, check it."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    result = roundtrip(
        duration_s=duration_s, tags=tags, seed=seed, output=out / "capture.bin", noise_std_m=noise_std_m
    )
    return check_capture(result)
