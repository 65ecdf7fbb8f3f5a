"""Live pipeline latency: 50 Hz ANCHOR_FRAME0 with 30 tags and 8 anchors, emulated over a pseudo-terminal.

A writer process (the emulator's scene and pseudo-terminal, frames encoded in advance so that the writer
costs no CPU during the run) writes frame i at ``t0 + i / 50 s`` and notes ``time.perf_counter()`` just
after the write returns, i.e. when the frame's last byte is in the port. This process runs the real
``uwbswarm live`` pipeline on the slave end (:class:`SerialLink` -> decode -> ranges -> solve/track ->
NDJSON sink) and notes the instant each frame's fixes are published. ``perf_counter`` is CLOCK_MONOTONIC
on Linux, shared by both processes, so the difference is the latency from a frame's last byte to its fix.

Targets (issue 8): no growing backlog; median latency < 5 ms. Baseline timed in the same run, offline on
the same frames: the straightforward composition, one robust batched solve of all tags plus one
``uwbswarm.tracking.ClusterEkf`` object per UAV updated range by range.

    .venv/bin/python benchmarks/bench_live_latency.py [--seconds 30] [--screen] [--serve] [--coop]
        [--busy-core]

``--coop`` runs the cooperative solve instead (``live --coop``): NODE_FRAME2 of 6 tags, each at 50 Hz (300
frames/s, one tag per frame), each reporting its ranges to the 8 anchors (tag 5 to 3 only) and to its two
neighbours in a ring of inter-UAV links; the offline comparison is then the same pipeline without ``coop``.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import multiprocessing as mp
import os
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from scipy.stats import theilslopes

RATE_HZ = 50.0
TAGS = 30
TARGET_MEDIAN_MS = 5.0
COOP_TAGS = 6
COOP_SPARSE_ANCHORS = (0, 2, 5)  # what the last tag of the --coop run hears
# The range contract's anchor ids of LinkTrack anchors A0..A7: slot j + 1 in ANCHOR_FRAME0, the module id j
# in NODE frames.
ANCHOR_FRAME_IDS = np.arange(1, 9)
NODE_FRAME_IDS = np.arange(8)


def coop_frames(frames: int, seed: int) -> list[bytes]:
    """``frames`` NODE_FRAME2 of the --coop run: tag ``i % COOP_TAGS`` at ``t = i / (50 Hz * COOP_TAGS)``."""
    import dataclasses

    from uwbswarm.device.scene import ZHANG_OUTDOOR_ANCHORS_M as anchors
    from uwbswarm.protocol import NodeFrame2, NodeRange, Role, encode_frame

    rng = np.random.default_rng(seed)
    centre = anchors.mean(axis=0)
    out = []
    for i in range(frames):
        t = i / (RATE_HZ * COOP_TAGS)
        phase = 2 * np.pi * np.arange(COOP_TAGS) / COOP_TAGS + 0.2 * t  # a ring turning at 0.2 rad/s
        pos = centre + np.stack([3.0 * np.cos(phase), 3.0 * np.sin(phase), 0.3 * np.sin(phase)], axis=1)
        k = i % COOP_TAGS
        ids = list(COOP_SPARSE_ANCHORS) if k == COOP_TAGS - 1 else list(range(len(anchors)))
        dis = np.linalg.norm(anchors[ids] - pos[k], axis=1) + rng.normal(0.0, 0.05, len(ids))
        frame = NodeFrame2.from_ranges(k, ids, dis, local_time_ms=round(t * 1000))
        peers = tuple(
            NodeRange(Role.TAG, j, float(np.linalg.norm(pos[j] - pos[k]) + rng.normal(0.0, 0.05)), -80.0,
                      -78.0, bytes(6))
            for j in ((k - 1) % COOP_TAGS, (k + 1) % COOP_TAGS)
        )  # fmt: skip
        out.append(encode_frame(dataclasses.replace(frame, nodes=frame.nodes + peers)))
    return out


def _writer(conn: Connection, frames: int, seed: int, coop: bool = False) -> None:
    from uwbswarm.device.pseudo_terminal import PseudoTerminal
    from uwbswarm.device.scene import MovingScene
    from uwbswarm.device.sources import SceneSource

    if coop:
        data = coop_frames(frames, seed)
        period = 1.0 / (RATE_HZ * COOP_TAGS)
    else:
        source = SceneSource(MovingScene(n_tags=TAGS), np.random.default_rng(seed), rate_hz=RATE_HZ)
        data = [source.frame_at(i / RATE_HZ).data for i in range(frames)]
        period = 1.0 / RATE_HZ
    with PseudoTerminal() as pty:
        conn.send(pty.path)
        pty.wait_for_reader(30.0)
        time.sleep(0.3)  # pyserial flushes the input queue just after opening
        written = np.zeros(frames)
        pending = np.zeros(frames, dtype=np.int64)
        t0 = time.perf_counter()
        for i, frame in enumerate(data):
            delay = t0 + i * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            pty.write(frame)
            written[i] = time.perf_counter()
            if i % 10 == 0:
                pending[i] = pty.pending()  # bytes the reader has not taken yet
        conn.send((written, pending))
        conn.recv()  # keep the port open until the reader is done


def _drain(page: Any) -> None:
    try:
        while True:
            page.recv()
    except Exception:  # the connection closes at the end of the run
        return


class _Stamp:
    """Sink noting when each frame's fixes were published."""

    def __init__(self, frames: int, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.published = np.full(frames, np.nan)
        self.cpu = np.full(frames, np.nan)
        self.sparse = [0, 0]  # --coop: fixes of the tag that hears 3 anchors, and how many are finite

    def publish(self, batch: object) -> None:
        # The frame's index from its device clock (frame i is stamped i / rate): a lost frame must not
        # shift every later fix onto the write time of the frame before it.
        t_device = batch.t_device  # type: ignore[attr-defined]
        seq = batch.seq if t_device is None else round(t_device * self.rate_hz)  # type: ignore[attr-defined]
        if 0 <= seq < len(self.published):
            self.published[seq] = time.perf_counter()
        for fix in batch.fixes:  # type: ignore[attr-defined]
            if fix.tag_id == COOP_TAGS - 1:
                self.sparse[0] += 1
                self.sparse[1] += bool(np.isfinite(fix.position).all())

    def status(self, status: object) -> None:
        pass

    def close(self) -> None:
        pass


def _baseline_ms(frames: list[bytes], anchors: np.ndarray) -> float:
    """Median per-frame cost of solve(all tags) + one ClusterEkf per UAV, range by range (offline)."""
    from uwbswarm.live.ranges import frame_ranges
    from uwbswarm.protocol import StreamDecoder
    from uwbswarm.solvers import solve
    from uwbswarm.tracking import ekf as tracking_ekf

    decoder = StreamDecoder()
    filters: dict[int, tracking_ekf.ClusterEkf] = {}
    costs = []
    for i, data in enumerate(frames):
        start = time.perf_counter()
        # An ANCHOR_FRAME0 is held until the next frame confirms it: a chunk completes 0, 1 or 2 frames.
        done = decoder.feed(data)
        for frame in done:
            fr = frame_ranges(frame, ANCHOR_FRAME_IDS)
            assert fr is not None
            fix = solve(anchors, fr.ranges, method="auto", sigma=0.1)
            for k, tag in enumerate(fr.tag_ids.tolist()):
                ekf = filters.get(tag)
                if ekf is None:
                    p0 = np.diag([1.0, 1.0, 1.0, 4.0, 4.0, 4.0])
                    filters[tag] = tracking_ekf.ClusterEkf(
                        anchors, np.r_[fix.positions[k], 0, 0, 0][None], p0
                    )
                    continue
                ekf.predict(1.0 / RATE_HZ)
                for m in np.flatnonzero(np.isfinite(fr.ranges[k])).tolist():
                    ekf.update_anchor(0, m, fr.ranges[k, m], 0.1)
        if i >= 10 and done:
            costs.append((time.perf_counter() - start) / len(done))  # per frame
    return float(np.median(costs) * 1e3)


def _offline_ms(
    frames: list[bytes],
    anchors: np.ndarray,
    screen: bool,
    coop: bool = False,
    track: str = "ekf",
    ids: np.ndarray = ANCHOR_FRAME_IDS,
) -> float:
    from uwbswarm.io.tables import Anchors
    from uwbswarm.live.estimate import EstimatorConfig, TrackMode
    from uwbswarm.live.pipeline import Pipeline
    from uwbswarm.live.sources import Chunk

    pipe = Pipeline(
        [],
        Anchors(ids, anchors),
        EstimatorConfig(track=TrackMode.parse(track), screen=screen, coop=coop),
    )
    costs = []
    for i, data in enumerate(frames):
        start = time.perf_counter()
        pipe.feed(Chunk(data, start))
        if i >= 10:
            costs.append(time.perf_counter() - start)
    return float(np.median(costs) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="length of the live run (default 30 s)")
    parser.add_argument("--screen", action="store_true", help="also run the robust solver on tracked tags")
    parser.add_argument(
        "--serve", action="store_true", help="also feed the web view, with one page connected"
    )
    parser.add_argument(
        "--coop", action="store_true", help="NODE_FRAME2 of 6 linked tags through the cooperative solve"
    )
    parser.add_argument(
        "--track", default="ekf", choices=["ekf", "none"], help="filter per UAV (default ekf)"
    )
    parser.add_argument(
        "--busy-core",
        action="store_true",
        help="keep one core busy during the run (a spinning process started and stopped here)",
    )
    args = parser.parse_args()
    if args.busy_core:
        spin = "import time\nend = time.monotonic() + 3600\nwhile time.monotonic() < end:\n    pass\n"
        busy = subprocess.Popen([sys.executable, "-c", spin])
        atexit.register(busy.kill)

    from uwbswarm.device.scene import ZHANG_OUTDOOR_ANCHORS_M, MovingScene
    from uwbswarm.device.sources import SceneSource
    from uwbswarm.io.tables import Anchors
    from uwbswarm.live.estimate import EstimatorConfig, TrackMode
    from uwbswarm.live.pipeline import Pipeline, run_live
    from uwbswarm.live.sinks import NdjsonSink
    from uwbswarm.live.sources import SerialLink

    frame_rate = RATE_HZ * (COOP_TAGS if args.coop else 1)
    frames = int(args.seconds * frame_rate)
    anchors = ZHANG_OUTDOOR_ANCHORS_M.copy()
    anchor_ids = NODE_FRAME_IDS if args.coop else ANCHOR_FRAME_IDS
    load0 = os.getloadavg()[0]
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    writer = ctx.Process(target=_writer, args=(child, frames, 0, args.coop), daemon=True)
    writer.start()
    path = parent.recv()

    stamp = _Stamp(frames, frame_rate)
    with contextlib.ExitStack() as stack:
        devnull = stack.enter_context(open(os.devnull, "w", encoding="utf-8"))
        sinks: list[Any] = [NdjsonSink(devnull), stamp]
        page = None
        if args.serve:
            from websockets.sync.client import connect

            from uwbswarm.live.server import WebView

            view = WebView("127.0.0.1", 0, anchors=(anchor_ids, anchors))
            sinks.insert(0, view)
            stack.callback(view.close)
            # A page that reads every message.
            page = stack.enter_context(connect(f"ws://127.0.0.1:{view.port}/ws"))
            threading.Thread(target=_drain, args=(page,), daemon=True).start()
        config = EstimatorConfig(track=TrackMode.parse(args.track), screen=args.screen, coop=args.coop)
        pipe = Pipeline(sinks, Anchors(anchor_ids, anchors), config)
        source = SerialLink(path, stall_s=5.0)
        cpu0 = time.process_time()
        summary = run_live(source, pipe, duration_s=args.seconds + 30.0, until_frames=frames)
        cpu = time.process_time() - cpu0
        written, pending = parent.recv()
        parent.send("done")
        if page is not None:
            page.close()
    writer.join(10.0)
    load1 = os.getloadavg()[0]

    lat = (stamp.published - written) * 1e3
    got = np.isfinite(lat)
    lat = lat[got]
    third = len(lat) // 3
    first, last = np.median(lat[:third]), np.median(lat[-third:])
    # Theil-Sen slope of latency against time: robust to the spikes of other processes on a shared machine,
    # while a real backlog (a pipeline slower than the frame rate) raises every later latency.
    slope = theilslopes(lat[::2], np.arange(0, len(lat), 2) / frame_rate)[0]
    utilisation = cpu / frames * frame_rate
    timings = pipe.stats.timings
    stages = {n: np.median([getattr(t, n) for t in timings]) * 1e3 for n in ("decode", "solve", "track")}
    scene = (
        f"{COOP_TAGS} tags x 8 anchors (one tag 3), {RATE_HZ:.0f} Hz NODE_FRAME2 per tag with a ring of "
        f"inter-UAV ranges, --coop"
        if args.coop
        else f"{TAGS} tags x 8 anchors, {RATE_HZ:.0f} Hz ANCHOR_FRAME0"
    )
    print(
        f"live latency, {scene} over a pseudo-terminal, {frames} frames ({args.seconds:.0f} s), "
        f"track={args.track}, screen={args.screen}, web view={args.serve}"
    )
    print(f"  machine load average {load0:.2f} -> {load1:.2f} on {os.cpu_count()} CPUs (shared)")
    print(f"  frames published {int(got.sum())} / {frames}; run ended by {summary.reason}")
    print(
        f"  latency last byte -> published fix: median {np.median(lat):.2f} ms, p99 "
        f"{np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms   (target median < {TARGET_MEDIAN_MS} ms: "
        f"{'met' if np.median(lat) < TARGET_MEDIAN_MS else 'NOT met'})"
    )
    print(
        f"  stages (median): decode {stages['decode']:.2f} ms, solve {stages['solve']:.2f} ms, "
        f"track {stages['track']:.2f} ms; pipeline CPU {cpu / max(frames, 1) * 1e3:.2f} ms per frame "
        f"({utilisation:.0%} of the {1e3 / frame_rate:.1f} ms frame period)"
    )
    grows = slope > 0.05 or utilisation >= 1.0
    print(
        f"  backlog: median latency first third {first:.2f} ms, last third {last:.2f} ms, trend "
        f"{slope:+.4f} ms/s (Theil-Sen); unread bytes in the port: median {int(np.median(pending[::10]))}, "
        f"max {int(pending.max())} "
        f"({'growing' if grows else 'no growing backlog'})"
    )
    if args.coop:
        print(f"  tag {COOP_TAGS - 1} (3 anchors): {stamp.sparse[1]} of {stamp.sparse[0]} fixes finite")
        data = coop_frames(200 * COOP_TAGS, 1)
        coop_ms = _offline_ms(data, anchors, args.screen, coop=True, track=args.track, ids=NODE_FRAME_IDS)
        alone_ms = _offline_ms(data, anchors, args.screen, coop=False, track=args.track, ids=NODE_FRAME_IDS)
        print(
            f"  offline per-frame cost: uwbswarm.live --coop {coop_ms:.2f} ms; the same without --coop "
            f"(per-tag solve, the sparse tag gets no fix) {alone_ms:.2f} ms; ratio coop / per-tag = "
            f"{coop_ms / alone_ms:.1f}x"
        )
        return
    offline = _offline_ms(frames_for_offline(anchors, SceneSource, MovingScene), anchors, args.screen)
    baseline = _baseline_ms(frames_for_offline(anchors, SceneSource, MovingScene), anchors)
    print(
        f"  offline per-frame cost: uwbswarm.live {offline:.2f} ms; baseline (solve + ClusterEkf per UAV) "
        f"{baseline:.2f} ms; ratio baseline / live = {baseline / offline:.1f}x"
    )


def frames_for_offline(anchors: np.ndarray, source_cls: type, scene_cls: type) -> list[bytes]:
    """200 frames of the same scene, for the offline comparison."""
    source = source_cls(scene_cls(n_tags=TAGS, anchors_m=anchors), np.random.default_rng(1), rate_hz=RATE_HZ)
    return [source.frame_at(i / RATE_HZ).data for i in range(200)]


if __name__ == "__main__":
    main()
