"""``uwbswarm live``: positions of every UAV in real time from a LinkTrack, the emulator or a replay.

    uwbswarm live PORT --anchors anchors.csv [--method auto] [--track ekf] [--coop [--coop-window S]]
                  [--serve :8765] [--record capture.bin] [--json] [--udp HOST:PORT]
                  [--mavlink udpout:HOST:PORT] [--duration S]
    uwbswarm live --playback fixes.ndjson --serve :8765

``--coop`` solves the UAVs linked by recent inter-UAV ranges (NODE frames) jointly, so a UAV that hears
fewer than 4 anchors still gets a fix through its neighbours (see :mod:`uwbswarm.live.estimate`).

PORT is a serial device, the emulator's pseudo-terminal, or ``replay:capture.bin``. Tags and anchors are
numbered as ``uwbswarm decode`` numbers them (:mod:`uwbswarm.protocol.ranges`): with ANCHOR_FRAME0, LinkTrack
anchor A_j is anchor_id j + 1 of the anchors table, and a tag is its block's id byte from a device (vendor
view) or block k + 1 when replaying a Zhang 2025 hex ``.mat`` (positional view; ``--view`` to choose).
The live table goes to stdout (to stderr when ``--json`` puts the fixes on stdout, and only on a terminal);
the run's summary goes to stderr.

``-o`` (fixes, NDJSON) and ``--record`` (raw capture) are streams, written and flushed as they come, so a
killed run keeps every complete record and frame. They are checked before any work and opened only once the
source is open; a file that already holds data is never truncated: it is refused, or appended to with
``--force``. A run that ends in an error (anchors that fit no range, no anchors at all) leaves the ``-o``
file as it was: one it made is removed, with the folders made for it, one it appended to is cut back; the
``--record`` capture is kept (the device's bytes, a replay for the next try). A port that cannot be opened
at start-up is an error (exit 1); one that goes away later is reopened until it comes back.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, TextIO

from uwbswarm.cli.common import check_positive, two_floats
from uwbswarm.errors import ConfigError, DeviceError, UwbSwarmError
from uwbswarm.estimate import (
    BIAS_SIGMA_M,
    COMMON_BIAS_MEAN_M,
    COMMON_BIAS_SIGMA_M,
    DEFAULT_SIGMA_M,
    MAX_SIGMA_M,
)
from uwbswarm.live.config import DEFAULT_COOP_WINDOW_S, DEFAULT_MAX_AGE_S, EstimatorConfig, TrackMode
from uwbswarm.live.mavlink import MavlinkMessage
from uwbswarm.protocol.view import View, default_view

if TYPE_CHECKING:  # the pipeline is imported when the command runs, so that --help starts at once
    from uwbswarm.live.pipeline import RunSummary
    from uwbswarm.live.sinks import Sink

__all__ = ["register"]


def _origin(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        lat, lon, height = (float(p) for p in parts)
    except ValueError as err:
        raise ConfigError(f"--origin {text!r}; expected LAT,LON,HEIGHT in degrees, degrees, metres") from err
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(f"--origin {text!r}: latitude or longitude out of range")
    return lat, lon, height


def _web_view(args: argparse.Namespace, anchors: Any, playback: list[dict[str, Any]] | None) -> Any:
    from uwbswarm.live.server import WebView
    from uwbswarm.live.sinks import parse_host_port

    host, port = parse_host_port(args.serve)
    view = WebView(host, port, anchors=anchors, playback=playback, allow_origins=args.allow_origin or ())
    print(f"uwbswarm live: web view on {view.url}", file=sys.stderr, flush=True)
    return view


def _serve_playback(args: argparse.Namespace) -> int:
    from uwbswarm.live.records import read_fixes

    if args.serve is None:
        raise ConfigError("--playback needs --serve [HOST]:PORT to show the run")
    view = _web_view(args, None, read_fixes(args.playback))
    stop = threading.Event()
    try:
        stop.wait(args.duration)
    finally:
        view.close()
    return 0


@contextlib.contextmanager
def _stop_on_sigterm(stop: threading.Event) -> Iterator[None]:
    """SIGTERM (a service manager, ``kill``) and the first Ctrl-C (SIGINT: how a user ends a live run) end
    the run cleanly, like ``--duration`` running out: the summary, and the closing status record in ``-o``.
    A second Ctrl-C interrupts at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def first_interrupt(*_: object) -> None:
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)  # the next one raises KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    previous_int = signal.signal(signal.SIGINT, first_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


def _append(path: str, option: str, mode: str) -> Any:
    """Open a stream output for appending (never truncated); unbuffered for bytes."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        if mode == "ab":
            return Path(path).open(mode, buffering=0)
        return Path(path).open(mode, encoding="utf-8")
    except OSError as err:
        raise DeviceError(f"{option} {path}: cannot write: {err.strerror or err}") from err


def _remove_made(path: Path, made: list[Path]) -> None:
    """Remove the file ``path`` and the folders ``made`` for it (deepest first, only while empty)."""
    with contextlib.suppress(OSError):
        path.unlink()
    for folder in made:
        with contextlib.suppress(OSError):
            folder.rmdir()


@contextlib.contextmanager
def _stream_output(path: str, option: str, mode: str, *, undo_on_error: bool) -> Iterator[Any]:
    """A stream output (:func:`_append`) that a run leaves as it found it when it wrote nothing: a file it
    made stays only once a record is in it, and the folders made for it go with it. With
    ``undo_on_error``, a run that fails (a :class:`~uwbswarm.errors.UwbSwarmError`: anchors that fit no
    range, no anchors at all) removes what it made, or cuts a file it appended to (``--force``) back to
    its old length; an interrupt keeps every record, as a killed run does."""
    p = Path(path)
    made = [d for d in (p.parent, *p.parent.parents) if not d.exists()]  # deepest first
    size = p.stat().st_size if p.is_file() else None
    handle = _append(path, option, mode)
    undone = False
    try:
        yield handle
    except UwbSwarmError:
        handle.close()
        if undo_on_error:
            undone = True
            if size is None:
                _remove_made(p, made)
            else:
                with contextlib.suppress(OSError), p.open("r+b") as fh:
                    fh.truncate(size)
        raise
    finally:
        # Every way out (an interrupt, a disk error, a bug too) closes the file and leaves none it made
        # empty.
        handle.close()
        if not undone and size is None and p.is_file() and p.stat().st_size == 0:
            _remove_made(p, made)


#: How a run ended (:attr:`RunSummary.reason`), in words.
_ENDED = {
    "duration": "ended at --duration",
    "stopped": "stopped",
    "ended": "the source ended",
    "frames": "ended",
}


def _summary(summary: RunSummary) -> str:
    median, p99, worst = summary.latency_ms
    stages = ", ".join(f"{name} {ms:.2f}" for name, ms in summary.stages_ms.items())
    return (
        f"uwbswarm live: {_ENDED.get(summary.reason, summary.reason)} after {summary.elapsed_s:.1f} s: "
        f"{summary.frames} frames, "
        f"{summary.fixes} fixes; latency median {median:.2f} ms, p99 {p99:.2f} ms, max {worst:.2f} ms; "
        f"stage medians (ms): {stages}{_scale(summary)}{_gross(summary)}"
        + (f"; {summary.stream}" if summary.stream else "")
        + "".join(f"; {note}" for note in summary.notes)
    )


def _gross(summary: RunSummary) -> str:
    if not summary.gross_ranges:
        return ""
    n = summary.gross_ranges
    return f"; {n} impossible range(s) dropped before solving (<= 0 m or past the rated range)"


def _scale(summary: RunSummary) -> str:
    if not math.isfinite(summary.sigma_m):
        return ""
    how = "measured from the fixes' residuals" if summary.sigma_measured else "assumed"
    said = f"; range noise scale {summary.sigma_m:.3f} m ({how})"
    if summary.sigma_measured and summary.sigma_m > MAX_SIGMA_M:
        # solve stops on such a scale; a live run goes on, and says it.
        said += (
            f", beyond {MAX_SIGMA_M:g} m: the ranges do not fit the anchors (their table or ids are not this "
            "device's, or not in metres)"
        )
    return said


def _run(args: argparse.Namespace) -> int:
    check_positive("--stall", args.stall, "s")
    check_positive("--baud", args.baud, "baud")
    if args.playback is not None:
        if args.port is not None:
            raise ConfigError("give either PORT or --playback FILE, not both")
        return _serve_playback(args)
    if args.port is None:
        raise ConfigError("PORT is missing: a serial device, a pseudo-terminal or replay:FILE")
    from uwbswarm.io.outputs import check_stream_output
    from uwbswarm.io.tables import read_anchors

    # Before any work: a bad or existing output fails at once, and nothing is opened yet.
    if args.output is not None:
        check_stream_output(args.output, append=args.force, what="-o fixes file")
    if args.record is not None:
        from uwbswarm.io.bagfile import is_bag

        if args.port is not None and is_bag(args.port.removeprefix("replay:")):
            raise ConfigError(
                f"--record {args.record}: a bag replay has no byte stream to record (its ranges are already "
                "in the bag); record a serial device or a capture's replay"
            )
        check_stream_output(args.record, append=args.force, what="--record capture")
    anchors = read_anchors(args.anchors) if args.anchors is not None else None
    # The estimators (numba, scipy) are imported once the first input is in.
    from uwbswarm.live.mavlink import MavlinkSink
    from uwbswarm.live.pipeline import Pipeline, run_live
    from uwbswarm.live.sinks import NdjsonSink, TerminalTable, UdpJsonSink
    from uwbswarm.live.sources import REPLAY_PREFIX, open_source

    config = EstimatorConfig(
        method=args.method,
        track=TrackMode.parse(args.track),
        sigma_m=DEFAULT_SIGMA_M if args.sigma is None else args.sigma,
        estimate_sigma=args.sigma is None,
        bias_sigma=(BIAS_SIGMA_M, COMMON_BIAS_SIGMA_M) if args.bias_sigma is None else args.bias_sigma,
        estimate_link_sigma=args.bias_sigma is None,
        tag_bias=args.tag_bias,
        bias_mean=args.bias_mean,
        side=args.side,
        accel_psd=args.q,
        max_gap_s=args.max_gap,
        max_age_s=args.max_age,
        screen=args.screen,
        coop=args.coop,
        coop_window_s=args.coop_window,
    )
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration {args.duration} s; expected > 0")
    # The network outputs' options are checked (their sockets made) before the port is opened.
    net: list[Sink] = []
    if args.udp is not None:
        net.append(UdpJsonSink(args.udp))
    if args.mavlink:
        net.append(
            MavlinkSink(args.mavlink, MavlinkMessage.parse(args.mavlink_message), _origin(args.origin))
        )
    # The compiled loops before the port: a first use would hold the stream's first frames for seconds.
    from uwbswarm.live.estimate import warm_up

    warm_up(config)
    # The source first (a missing port is one error line, exit 1), then the outputs.
    source = open_source(
        args.port, baud=args.baud, stall_s=args.stall, clock=lambda: pipeline.elapsed(), speed=args.speed
    )
    source.open()
    sinks: list[Sink] = []
    with contextlib.ExitStack() as stack:
        if args.json:
            sinks.append(NdjsonSink(sys.stdout))
        if args.output is not None:
            handle: TextIO = stack.enter_context(_stream_output(args.output, "-o", "a", undo_on_error=True))
            sinks.append(NdjsonSink(handle))  # flushed per frame: a killed run keeps every complete record
        sinks += net
        table_stream = sys.stderr if args.json else sys.stdout
        if not args.quiet and (not args.json or table_stream.isatty()):
            sinks.append(TerminalTable(table_stream, ansi=table_stream.isatty()))
        if args.serve is not None:
            view = _web_view(args, None if anchors is None else (anchors.ids, anchors.positions), None)
            stack.callback(view.close)
            sinks.append(view)
        record: BinaryIO | None = None
        if args.record is not None:
            # The capture is the device's bytes, as good a replay after a failed run as after any other.
            record = stack.enter_context(_stream_output(args.record, "--record", "ab", undo_on_error=False))
        view = args.view if args.view is not None else default_view(args.port.removeprefix(REPLAY_PREFIX))
        biases = None
        if args.biases is not None:
            from uwbswarm.io.biases import read_biases

            biases = read_biases(args.biases)
        pipeline = Pipeline(sinks, anchors, config, record, view=view, biases=biases)
        stop = threading.Event()
        watch = _AnchorWatch(pipeline, stop) if anchors is None else None
        with _stop_on_sigterm(stop):
            try:
                summary = run_live(source, pipeline, args.duration, stop)
            finally:
                if watch is not None:
                    watch.close()
                pipeline.close()
        if pipeline.anchor_ids is None and pipeline.stats.frames_without_anchors:
            raise ConfigError(
                f"{args.port}: {pipeline.stats.frames_without_anchors} ranging frame(s) in "
                f"{summary.elapsed_s:.1f} s and no anchor positions: no --anchors table was given and the "
                "stream carried no SETTING_FRAME0 with anchors; give --anchors anchors.csv (uwbswarm "
                "emulate --anchors-out writes the emulator's)"
            )
        stats = pipeline.stats
        if stats.anchor_pairs and stats.tag_ranges == 0:  # raised inside: the outputs are undone
            raise ConfigError(
                f"{args.port}: {stats.anchor_pairs} ranges in {summary.elapsed_s:.1f} s, every one between "
                f"two nodes of the anchors table {args.anchors}, so no node is a tag: list only the anchors "
                "there (the nodes not listed are the tags)"
            )
    print(_summary(summary), file=sys.stderr)
    return 0


#: Without an anchors table, how long ranging frames may arrive before the device has reported its anchors
#: (s): a module answers with SETTING_FRAME0 within a second; a replay has no device to wait for.
ANCHOR_WAIT_S = 3.0


class _AnchorWatch:
    """Stops the run when ranging frames have come for :data:`ANCHOR_WAIT_S` with no anchor known."""

    def __init__(self, pipeline: Any, stop: threading.Event) -> None:
        self._pipeline = pipeline
        self._stop = stop
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live anchor watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        first: float | None = None
        while not self._done.wait(0.1):
            if self._pipeline.anchor_ids is not None:
                return
            if self._pipeline.stats.frames_without_anchors:
                first = time.monotonic() if first is None else first
                if time.monotonic() - first >= ANCHOR_WAIT_S:
                    self._stop.set()
                    return

    def close(self) -> None:
        self._done.set()
        self._thread.join()


def register(sub: Any) -> None:
    """Add the ``live`` subcommand."""
    parser = sub.add_parser(
        "live",
        help="real-time positions from a LinkTrack, the emulator or a replay",
        description="Decode, solve (per UAV, or jointly with --coop) and track in real time; print, stream "
        "(JSON, UDP, MAVLink), serve a page.",
    )
    parser.add_argument(
        "port", nargs="?", help="serial device, pseudo-terminal, replay:capture.bin, or replay:run.bag"
    )
    parser.add_argument("--anchors", help="anchors table (CSV/Parquet: anchor_id, x, y, z in m)")
    parser.add_argument(
        "--biases",
        help="range offsets to remove (uwbswarm calibrate --biases-out: anchor_id, tag_id, bias_m)",
    )
    parser.add_argument(
        "--method", default="auto", help="positioning method of uwbswarm.solvers (default auto)"
    )
    parser.add_argument(
        "--track", default="ekf", choices=["none", "ekf"], help="filter per UAV (default ekf)"
    )
    parser.add_argument(
        "--q",
        type=float,
        default=None,
        help="tracker process noise, m²/s³ (default: each tag's learned from its latest ranges' innovations)",
    )
    parser.add_argument(
        "--max-gap", type=float, default=2.0, help="restart a track after this many s (default 2)"
    )
    parser.add_argument(
        "--max-age",
        type=float,
        default=DEFAULT_MAX_AGE_S,
        help="window of the tracker's fixes, s (default 0.1)",
    )
    parser.add_argument(
        "--screen", action="store_true", help="with --track ekf, also run the robust solver on tracked UAVs"
    )
    parser.add_argument(
        "--coop",
        action="store_true",
        help="solve UAVs linked by recent inter-UAV ranges (NODE frames) jointly: a UAV hearing fewer than "
        "4 anchors gets a fix through its neighbours",
    )
    parser.add_argument(
        "--coop-window",
        type=float,
        default=DEFAULT_COOP_WINDOW_S,
        metavar="S",
        help=f"with --coop: ranges heard within S s form a frame's cluster (default {DEFAULT_COOP_WINDOW_S}: "
        "a few frame periods at 50 Hz)",
    )
    parser.add_argument(
        "--view",
        choices=[v.value for v in View],
        default=None,
        help="ANCHOR_FRAME0 tags: vendor (valid blocks, tag = id byte; default for a device) or positional "
        "(block k is tag k + 1; default for replay: of a Zhang 2025 hex .mat)",
    )
    parser.add_argument(
        "--sigma",
        type=float,
        default=None,
        help=f"range standard deviation, m (default: measured from the fixes' residuals as the run goes, "
        f"starting from {DEFAULT_SIGMA_M})",
    )
    parser.add_argument(
        "--bias-sigma",
        type=two_floats,
        default=None,
        metavar="LINK[,COMMON]",
        help="prior standard deviations (m) of steady range biases per link and common to a tag's links, "
        f"added to every covariance (default {BIAS_SIGMA_M},{COMMON_BIAS_SIGMA_M}, the per-link one raised "
        "to the links' level scatter measured as the run goes where that is larger; 0 once calibrated)",
    )
    parser.add_argument(
        "--tag-bias",
        type=float,
        default=None,
        metavar="M",
        help="a range bias common to each tag's links, m, taken off every anchor range (default: measured "
        f"as the run goes where the anchors determine it, else its prior {COMMON_BIAS_MEAN_M:+g} m less what "
        "the ranges say against it; nothing on top of --biases)",
    )
    parser.add_argument(
        "--bias-mean",
        type=float,
        default=None,
        metavar="M",
        help="prior mean (m) of the range bias common to a tag's links where the anchors do not determine it "
        f"(default {COMMON_BIAS_MEAN_M:+g}); its deviation is --bias-sigma's COMMON",
    )
    parser.add_argument(
        "--side",
        choices=["above", "below"],
        default=None,
        help="the side of coplanar anchors' plane the tags are on, which resolves their mirror (default: "
        "above when every anchor lies in one horizontal plane, else the fixes say AMBIGUOUS)",
    )
    parser.add_argument("--serve", metavar="[HOST]:PORT", help="serve the live web view (e.g. :8765)")
    parser.add_argument(
        "--allow-origin",
        action="append",
        metavar="ORIGIN",
        help="also let pages from ORIGIN (e.g. https://dash.example:8443) read the web view; repeatable "
        "(served beyond loopback, the view also needs the token of the address it prints)",
    )
    parser.add_argument("--record", metavar="FILE", help="write every byte read to a raw capture")
    parser.add_argument(
        "--force",
        action="store_true",
        help="append to an -o or --record file that already holds data (never truncated; refused otherwise)",
    )
    parser.add_argument("--json", action="store_true", help="newline-delimited JSON fixes on stdout")
    parser.add_argument(
        "-o", "--output", metavar="FILE", help="also write the JSON fixes to FILE (a fixes file)"
    )
    parser.add_argument("--udp", metavar="HOST:PORT", help="send each JSON fix as a UDP datagram")
    parser.add_argument("--mavlink", action="append", metavar="[TAG=]udpout:HOST:PORT", help="MAVLink output")
    parser.add_argument(
        "--mavlink-message",
        default="vision",
        choices=[m.value for m in MavlinkMessage],
        help="MAVLink message",
    )
    parser.add_argument("--origin", metavar="LAT,LON,HEIGHT", help="geodetic origin of the anchors (for gps)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="replay:FILE at X times its recorded rate (default 1; 10 plays a minute in 6 s)",
    )
    parser.add_argument("--baud", type=int, default=921600, help="serial baud rate (default 921600)")
    parser.add_argument(
        "--stall", type=float, default=1.0, metavar="S", help="report a stall after S s of silence"
    )
    parser.add_argument(
        "--playback", metavar="FIXES", help="serve a finished run (fixes file) instead of PORT"
    )
    parser.set_defaults(func=_run)
