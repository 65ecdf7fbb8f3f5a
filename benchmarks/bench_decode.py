"""Benchmark: NLink decoding speed on a >= 100 MB ANCHOR_FRAME0 capture (issue 2, section 6).

Builds the capture in memory from the Zhang 2025 per-point frames (each ``data_hex_orgin_chN.mat`` of a
``Flying_point`` folder holds one aligned frame), re-encoded with advancing clocks and tiled, starting
mid-frame as the real captures do; falls back to synthetic frames when the shared copy is absent. Then times,
in the same run:

- bulk: :func:`uwbswarm.protocol.bulk.decode_anchor_frames` over the whole capture (best of 3);
- ranges: :func:`uwbswarm.protocol.bulk.decode_ranges`, the whole capture to the range contract's rows
  (bulk decoding plus :func:`uwbswarm.protocol.ranges.ranges_from_frames`; best of 3, no target);
- baseline: a straightforward per-frame loop (``bytes.find`` for the header, check the tail,
  ``struct.unpack_from`` of the whole frame, int24 by hand, results into Python lists), timed on a leading
  slice and extrapolated per byte;
- stream: :class:`uwbswarm.protocol.StreamDecoder` fed 4 KiB chunks.

Targets: bulk >= 100 MB/s and >= 20x the baseline; stream >= 5 MB/s (50x the 921600-baud line rate,
92.16 kB/s with 10 bits per byte). Run: ``.venv/bin/python benchmarks/bench_decode.py [--mb 100]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import struct
import sys
import time
from pathlib import Path

import numpy as np

from uwbswarm.protocol import AnchorFrame0, StreamDecoder, decode_frame
from uwbswarm.protocol.bulk import decode_anchor_frames, decode_ranges
from uwbswarm.protocol.capture import read_capture
from uwbswarm.protocol.view import View

MB = 1e6
LINE_RATE_BPS = 921600 / 10  # bytes per second: 8 data bits + start + stop
TARGET_BULK_MBPS = 100.0
TARGET_BULK_RATIO = 20.0
TARGET_STREAM_MBPS = 5.0
CHUNK = 4096
DISTINCT_FRAMES = 3000  # re-encoded frames before tiling


def _shared_root() -> Path:
    repo = Path(__file__).resolve().parents[1]
    return (
        Path(os.environ.get("UWBSWARM_SHARED", repo.parent / "shared"))
        / "datasets"
        / "zhang2025"
        / "Data_set"
    )


def dataset_frames() -> tuple[list[AnchorFrame0], str]:
    """The per-point dataset frames, or synthetic ones when the shared copy is absent."""
    root = _shared_root() / "Raw_data"
    paths = (
        sorted(root.glob("*/*/Flying_point*/Original_data/data_hex_orgin_ch*.mat")) if root.is_dir() else []
    )
    frames = []
    for p in paths:
        f = decode_frame(read_capture(p))
        if isinstance(f, AnchorFrame0):
            frames.append(f)
    if frames:
        return frames, f"{len(frames)} per-point frames of the shared Zhang 2025 copy"
    rng = np.random.default_rng(0)
    synth = [AnchorFrame0.from_ranges(rng.uniform(1.0, 40.0, (7, 8))) for _ in range(50)]
    return synth, "50 synthetic frames (shared Zhang copy not found)"


def build_capture(frames: list[AnchorFrame0], size_mb: float) -> bytes:
    """Re-encode DISTINCT_FRAMES frames with 20 ms clocks, tile to ``size_mb`` MB, start mid-frame."""
    parts = []
    for i in range(DISTINCT_FRAMES):
        f = frames[i % len(frames)]
        t = 20 * i
        parts.append(dataclasses.replace(f, local_time_ms=t, system_time_ms=t).encode())
    block = b"".join(parts)
    reps = int(np.ceil(size_mb * MB / len(block)))
    return parts[0][-313:] + block * reps


# The baseline's whole-frame format: 30 blocks (id, role, 3 x int24 pos, 8 x u16 dis), then the trailer.
_LOOP_FMT = struct.Struct("<2x" + "BB3s3s3s8H" * 30 + "67xI4xHIBBB")


def baseline_loop(data: bytes) -> dict[str, list[object]]:
    """A straightforward per-frame decoder: find, check, struct.unpack, int24 by hand, append to lists."""
    out: dict[str, list[object]] = {
        "offsets": [],
        "dis_cm": [],
        "block_id": [],
        "pos_m": [],
        "local_time_ms": [],
    }
    out.update({"system_time_ms": [], "voltage_v": []})
    pos = data.find(b"\x55\x00")
    end = len(data) - 896
    while 0 <= pos <= end:
        if data[pos + 895] != 0xEE:
            pos = data.find(b"\x55\x00", pos + 1)
            continue
        v = _LOOP_FMT.unpack_from(data, pos)
        ids, dis, xyz = [], [], []
        for k in range(30):
            b = v[13 * k : 13 * k + 13]
            ids.append(b[0])
            xyz.append([int.from_bytes(c, "little", signed=True) / 1000.0 for c in b[2:5]])
            dis.append(list(b[5:13]))
        out["offsets"].append(pos)
        out["block_id"].append(ids)
        out["pos_m"].append(xyz)
        out["dis_cm"].append(dis)
        out["local_time_ms"].append(v[390])
        out["voltage_v"].append(v[391] / 1000.0)
        out["system_time_ms"].append(v[392])
        pos = data.find(b"\x55\x00", pos + 896)
    return out


def best_of(n: int, fn: object, *args: object) -> tuple[float, object]:
    best = float("inf")
    result: object = None
    for _ in range(n):
        t0 = time.perf_counter()
        result = fn(*args)  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best, result


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=100.0, help="capture size in MB (default 100)")
    parser.add_argument("--loop-mb", type=float, default=8.0, help="slice timed for the baseline (MB)")
    args = parser.parse_args(argv)

    frames, source = dataset_frames()
    data = build_capture(frames, args.mb)
    size = len(data)
    print(f"capture: {size / MB:.1f} MB of ANCHOR_FRAME0 from {source}, starting mid-frame")

    t_bulk, arr = best_of(3, decode_anchor_frames, data)
    n_frames = len(arr)  # type: ignore[arg-type]
    assert n_frames == (size - 313) // 896, "bulk decoder missed frames"
    bulk_mbps = size / t_bulk / MB
    print(f"bulk     {t_bulk:7.3f} s  {bulk_mbps:8.1f} MB/s  {n_frames / t_bulk:10.0f} frames/s", end="")
    print(f"  ({n_frames} frames, best of 3)")

    t_rows, rows = best_of(3, decode_ranges, data, View.POSITIONAL)  # the dataset's frames: positional
    n_rows = len(rows.anchor)  # type: ignore[attr-defined]
    print(f"ranges   {t_rows:7.3f} s  {size / t_rows / MB:8.1f} MB/s  {n_rows / t_rows:10.0f} rows/s", end="")
    print(f"  ({n_rows} range rows, positional view, best of 3)")

    sub = data[: int(args.loop_mb * MB)]
    t_loop, ref = best_of(1, baseline_loop, sub)
    loop_mbps = len(sub) / t_loop / MB
    ref_dis = np.asarray(ref["dis_cm"], dtype=np.uint16)  # type: ignore[index]
    assert np.array_equal(ref_dis, arr.dis_cm[: len(ref_dis)]), "baseline and bulk disagree"  # type: ignore[attr-defined]
    print(
        f"loop     {t_loop:7.3f} s  {loop_mbps:8.1f} MB/s  {len(ref_dis) / t_loop:10.0f} frames/s  "
        f"(struct.unpack loop timed on the first {len(sub) / MB:.1f} MB, extrapolated: "
        f"{size / MB / loop_mbps:.1f} s for the whole capture)"
    )

    # The tiled capture repeats points of different flights one after another (no continuity between
    # frames), so the ANCHOR_FRAME0 plausibility checks are off here; bench_robustness.py times them.
    dec = StreamDecoder(checks=None)
    view = memoryview(data)
    count = 0
    t0 = time.perf_counter()
    for i in range(0, size, CHUNK):
        count += len(dec.feed(view[i : i + CHUNK]))
    dec.flush()
    t_stream = time.perf_counter() - t0
    assert count == n_frames, "stream decoder disagrees with bulk"
    stream_mbps = size / t_stream / MB
    print(f"stream   {t_stream:7.3f} s  {stream_mbps:8.1f} MB/s  {count / t_stream:10.0f} frames/s", end="")
    print(
        f"  (4 KiB chunks; failed checks {dec.stats.failed_checks}, bytes skipped {dec.stats.bytes_skipped})"
    )

    ratio = bulk_mbps / loop_mbps
    line = stream_mbps * MB / LINE_RATE_BPS
    ok_bulk = bulk_mbps >= TARGET_BULK_MBPS
    ok_ratio = ratio >= TARGET_BULK_RATIO
    ok_stream = stream_mbps >= TARGET_STREAM_MBPS
    print()
    rows = [
        ("bulk throughput", f"{bulk_mbps:8.1f} MB/s", f">= {TARGET_BULK_MBPS:.0f} MB/s", ok_bulk),
        ("bulk / loop", f"{ratio:8.1f} x", f">= {TARGET_BULK_RATIO:.0f} x", ok_ratio),
        ("stream throughput", f"{stream_mbps:8.1f} MB/s", f">= {TARGET_STREAM_MBPS:.0f} MB/s", ok_stream),
    ]
    for name, value, target, ok in rows:
        print(f"{name:<18}{value:<16}target {target:<14}{verdict(ok)}")
    print(
        f"stream / line     {line:8.0f} x      (921600 baud = {LINE_RATE_BPS / 1000:.2f} kB/s; target 50 x)"
    )
    return 0 if ok_bulk and ok_ratio and ok_stream else 1


if __name__ == "__main__":
    sys.exit(main())
