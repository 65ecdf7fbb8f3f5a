"""Benchmark: the robustness figures of issue 16 (hardening), each printed against its target.

Four parts, in this order:

1. **Fuzz.** ``--cases`` streams (default 20 000): a clean run of frames (an ANCHOR_FRAME0 flight, a
   NODE_FRAME3 or NODE_FRAME2 tag stream, or every LinkTrack type mixed), a corrupted stretch (random or
   header-rich garbage, flipped, deleted or inserted bytes, a torn frame), then 12 clean frames, fed to
   :class:`uwbswarm.protocol.StreamDecoder` in random chunks. Counted: exceptions, hangs (a case over
   ``HANG_S``), returned frames that fail their check (their bytes at their offset fail the header, length
   or check rule, or do not decode), and the clean frames after the corrupted stretch that did not come
   out (exactly, at their offset), per 1e5. Targets 0, 0,
   0 and <= 1 per 1e5.
2. **ANCHOR_FRAME0 bit flips.** ``--flips`` single-bit flips (default 20 000) in the payload (bytes
   2..894) of the middle frame of 13-frame streams: a synthetic flight of 7 tags, and a real 50 Hz capture
   of the Zhang 2025 range tests when the shared copy is there. Counted per 1e5 flips, with the checks and
   without them (``checks=None``, what the decoder did before): flipped frames accepted, accepted ones
   whose tag data (the valid blocks) changed, and whose distances changed by more than 1 m; other frames
   lost (target 0).
3. **Web view.** 50 WebSocket clients, one of which never reads, while 400 batches are published at 50 Hz:
   batches lost by the 49 readers (target 0) and what the stalled client had buffered when it finally read
   (target: at most its queue plus the small socket buffers, and the newest batch among them).
4. **Bad-input CLI cases.** Every bad input of sections 1-3 of the issue, run through the real ``uwbswarm``
   command in subprocesses. Each case is ok, or a traceback, a silent result (exit 0 with nothing said, or a
   file lost), or unclear (a failure that is not exactly one line on stderr). Target: 0 tracebacks and 0
   silent results (and 0 unclear).

Run: ``.venv/bin/python benchmarks/bench_robustness.py [--cases N] [--flips N] [--skip fuzz,flips,web,cli]``.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from uwbswarm.protocol import (
    AnchorFrame0,
    NodeFrame2,
    NodeFrame3,
    StreamDecoder,
    decode_frame,
    decode_stream,
    read_capture,
)
from uwbswarm.protocol.wire import frame_bytes

HANG_S = 10.0
PER = 1e5
TARGET_LOST_PER_1E5 = 1.0
REPO = Path(__file__).resolve().parents[1]
HEADS = [
    b"\x55\x00",
    b"\x55\x01",
    b"\x55\x02",
    b"\x55\x04",
    b"\x55\x05",
    b"\x55\x06",
    b"\x54\x00",
    b"\x54\xfa",
]
HEADS += [b"\x52\x00", b"\x57\x00", b"\x57\x01", b"\x6a\x00"]


def _shared() -> Path:
    return Path(os.environ.get("UWBSWARM_SHARED", REPO.parent / "shared"))


# --- streams ------------------------------------------------------------------------------------------


def anchor_flight(rng: np.random.Generator, n: int, tags: int, t0_ms: int = 5000) -> list[bytes]:
    """``n`` ANCHOR_FRAME0 of ``tags`` tags flying at up to 5 m/s among 8 anchors, 50 Hz, 2 cm noise."""
    anchors = rng.uniform([-25, -25, 0], [25, 25, 6], (8, 3))
    start = rng.uniform([-15, -15, 1], [15, 15, 5], (tags, 3))
    velocity = rng.uniform(-3.0, 3.0, (tags, 3))
    ids = rng.choice(np.arange(30), tags, replace=False)
    out = []
    for i in range(n):
        pos = start + velocity * 0.02 * i
        dis = np.linalg.norm(pos[:, None] - anchors[None], axis=2) + rng.normal(0, 0.02, (tags, 8))
        frame = AnchorFrame0.from_ranges(dis, tag_ids=ids, positions_m=pos, local_time_ms=t0_ms + 20 * i)
        out.append(frame.encode())
    return out


def node_stream(rng: np.random.Generator, n: int, kind: str) -> list[bytes]:
    """``n`` NODE_FRAME3 (or NODE_FRAME2) frames of one tag ranging to 4..8 anchors, 50 Hz."""
    m = int(rng.integers(4, 9))
    base = rng.uniform(2, 40, m)
    out = []
    for i in range(n):
        dis = base + 0.05 * i + rng.normal(0, 0.02, m)
        if kind == "node3":
            out.append(NodeFrame3.from_ranges(2, list(range(m)), dis, 20 * i, 20 * i).encode())
        else:
            out.append(
                NodeFrame2.from_ranges(2, list(range(m)), dis, 20 * i, 20 * i, pos_m=(1, 2, 3)).encode()
            )
    return out


def mixed_pool(rng: np.random.Generator, n: int) -> list[bytes]:
    """Frames of every supported type (the protocol tests' pool), shuffled; ANCHOR_FRAME0 kept in order."""
    sys.path.insert(0, str(REPO / "tests" / "protocol"))
    from protocol_samples import synthetic_frames  # the same pool the protocol tests use

    pool = [f for f in synthetic_frames() if f[:2] != b"\x55\x00"]
    return [pool[int(k)] for k in rng.integers(0, len(pool), n)]


def garbage(rng: np.random.Generator, size: int, rich: bool) -> bytes:
    out = bytearray(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
    if rich and size > 2:
        for p in rng.integers(0, size - 2, max(size // 8, 1)):
            out[p : p + 2] = HEADS[int(rng.integers(len(HEADS)))]
    return bytes(out)


def corrupt(rng: np.random.Generator, frame: bytes) -> bytes:
    """One corrupted stretch: garbage, a damaged frame, or a mix."""
    op = int(rng.integers(6))
    if op == 0:
        return garbage(rng, int(rng.integers(1, 3000)), rich=False)
    if op == 1:
        return garbage(rng, int(rng.integers(1, 3000)), rich=True)
    raw = bytearray(frame)
    if op == 2:
        for p in rng.integers(0, len(raw), int(rng.integers(1, 6))):
            raw[p] ^= int(rng.integers(1, 256))
    elif op == 3:
        k = int(rng.integers(0, len(raw)))
        del raw[k : k + int(rng.integers(1, 40))]
    elif op == 4:
        k = int(rng.integers(0, len(raw)))
        raw[k:k] = garbage(rng, int(rng.integers(1, 40)), rich=True)
    else:
        raw = raw[: int(rng.integers(1, len(raw)))]
    return bytes(raw) + (garbage(rng, int(rng.integers(0, 200)), rich=True) if rng.random() < 0.5 else b"")


class _Hang(Exception):
    pass


def _alarm(signum: int, frame: Any) -> None:
    raise _Hang


@dataclasses.dataclass
class FuzzFigures:
    cases: int = 0
    exceptions: int = 0
    hangs: int = 0
    bad_frames: int = 0
    real_frames: int = 0
    after: int = 0
    lost_after: int = 0
    seconds: float = 0.0
    examples: list[tuple[int, str, int]] = dataclasses.field(default_factory=list)  # case, what, offset


def fuzz(cases: int, seed: int) -> FuzzFigures:
    rng = np.random.default_rng(seed)
    fig = FuzzFigures()
    start = time.perf_counter()
    signal.signal(signal.SIGALRM, _alarm)
    for case in range(cases):
        kind = ("anchor", "node3", "node2", "mixed")[case % 4]
        n = 4 + 1 + 12
        if kind == "anchor":
            frames = anchor_flight(rng, n, int(rng.integers(1, 8)))
        elif kind == "mixed":
            frames = mixed_pool(rng, n)
        else:
            frames = node_stream(rng, n, kind)
        head = b"".join(frames[:4])
        bad = corrupt(rng, frames[4])
        tail = frames[5:]
        data = head + bad + b"".join(tail)
        clean = {}
        off = 0
        for raw in frames[:4]:
            clean[off] = raw
            off += len(raw)
        off = len(head) + len(bad)
        after = {}
        for raw in tail:
            after[off] = raw
            off += len(raw)
        fig.cases += 1
        fig.real_frames += len(clean) + len(after)
        fig.after += len(after)
        signal.setitimer(signal.ITIMER_REAL, HANG_S)
        try:
            dec = StreamDecoder()
            pairs: list[tuple[int, Any]] = []
            view = memoryview(data)
            size = int(rng.integers(1, 4097))
            for i in range(0, len(data), size):
                pairs += dec.feed_with_offsets(view[i : i + size])
            pairs += dec.flush_with_offsets()
        except _Hang:
            fig.hangs += 1
            continue
        except Exception:
            fig.exceptions += 1
            continue
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        got = {}
        for o, f in pairs:
            # Fails its check: its bytes at its offset do not pass the header, length and check rules, or do
            # not decode. (Re-encoding is no test: a float32 signalling NaN in a false TAG_FRAME0 found in
            # garbage comes back quiet, see protocol.wire.Layout.)
            try:
                raw = frame_bytes(data, o, f.FRAME_TYPE)
                decode_frame(data, o)
            except Exception:
                fig.bad_frames += 1
                fig.examples.append((case, f"bad {type(f).__name__}", o))
                continue
            got[o] = raw
        lost = [o for o, raw in after.items() if got.get(o) != raw]
        fig.lost_after += len(lost)
        fig.examples += [(case, f"lost {kind}", o) for o in lost]
    fig.seconds = time.perf_counter() - start
    return fig


# --- ANCHOR_FRAME0 bit flips ----------------------------------------------------------------------------


def real_stream() -> list[bytes] | None:
    """13 consecutive frames of a real 50 Hz Zhang 2025 range-test capture, or None without the copy."""
    root = _shared() / "datasets" / "zhang2025" / "Data_set" / "Technical_validation"
    paths = sorted(root.rglob("data_hex*.mat")) if root.is_dir() else []
    for path in paths:
        res = decode_stream(read_capture(path), checks=None)
        if len(res.frames) >= 13:
            return [f.encode() for f in res.frames[:13]]
    return None


@dataclasses.dataclass
class FlipFigures:
    flips: int = 0
    accepted: int = 0
    tag_data: int = 0
    any_block: int = 0
    over_1m: int = 0
    rejected: int = 0
    collateral: int = 0


def _tag_change_m(a: AnchorFrame0, b: AnchorFrame0) -> tuple[bool, float]:
    """Whether the valid blocks differ, and the largest distance change among blocks valid in both, m."""
    va, vb = a.valid_tags(), b.valid_tags()
    if va == vb:
        return False, 0.0
    worst = 0.0
    for x, y in zip(a.blocks, b.blocks, strict=True):
        if x.valid and y.valid:
            worst = max([worst, *(abs(p - q) for p, q in zip(x.dis_m, y.dis_m, strict=True) if p and q)])
        elif x.valid != y.valid:
            worst = max(worst, max((*x.dis_m, *y.dis_m)))  # a block appeared or vanished
    return True, worst


def flips(frames: list[bytes], count: int, seed: int, checks: bool) -> FlipFigures:
    rng = np.random.default_rng(seed)
    data = b"".join(frames)
    mid = len(frames) // 2
    base = 896 * mid
    original = AnchorFrame0.decode(frames[mid])
    others = [(896 * i, AnchorFrame0.decode(f)) for i, f in enumerate(frames) if i != mid]
    fig = FlipFigures()
    for _ in range(count):
        flipped = bytearray(data)
        flipped[base + int(rng.integers(2, 895))] ^= 1 << int(rng.integers(8))
        res = decode_stream(bytes(flipped)) if checks else decode_stream(bytes(flipped), checks=None)
        pairs = list(zip(res.offsets, res.frames, strict=True))
        fig.flips += 1
        fig.collateral += sum(p not in pairs for p in others)
        hit = [f for o, f in pairs if o == base]
        if not hit:
            fig.rejected += 1
            continue
        if hit[0] == original:
            continue
        fig.accepted += 1
        assert isinstance(hit[0], AnchorFrame0)
        changed, worst = _tag_change_m(original, hit[0])
        fig.tag_data += changed
        fig.any_block += hit[0].blocks != original.blocks
        fig.over_1m += worst > 1.0
    return fig


# --- web view ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class WebFigures:
    published: int = 0
    readers: int = 0
    reader_lost: int = 0
    stalled_buffered: int = 0
    stalled_bound: int = 0
    stalled_newest: bool = False


def _stalled(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.settimeout(5.0)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    return sock


def _text_frames(data: bytes) -> list[dict[str, Any]]:
    out, i = [], 0
    while i + 2 <= len(data):
        opcode, n = data[i] & 0x0F, data[i + 1] & 0x7F
        i += 2
        if n == 126:
            n, i = int.from_bytes(data[i : i + 2], "big"), i + 2
        elif n == 127:
            n, i = int.from_bytes(data[i : i + 8], "big"), i + 8
        if i + n > len(data):
            break
        if opcode == 1:
            out.append(json.loads(data[i : i + n]))
        i += n
    return out


def web(published: int = 400, readers: int = 49) -> WebFigures:
    from websockets.sync.client import connect

    from uwbswarm.live.records import FixBatch, StageTiming, TagFix, batch_records, dumps
    from uwbswarm.live.server import _CLIENT_QUEUE, _SEND_BUFFER, WebView

    def batch(seq: int) -> FixBatch:
        fixes = tuple(
            TagFix(
                tag_id=k,
                position=np.array([1.0 + k, 2.0, 3.0]),
                covariance=np.eye(3) * 0.01,
                velocity=None,
                n_used=8,
                ranges={0: 5.0},
                status="OK",
                rate_hz=50.0,
                source="track",
            )
            for k in range(10)
        )
        return FixBatch(seq, 0.02 * seq, "AnchorFrame0", fixes, StageTiming(latency=0.001), 0.0)

    view = WebView("127.0.0.1", 0)
    fig = WebFigures(published=published, readers=readers)
    try:
        stalled = _stalled(view.port)
        got: list[list[int]] = [[] for _ in range(readers)]
        ready = threading.Barrier(readers + 1)

        def read(k: int) -> None:
            with connect(f"ws://127.0.0.1:{view.port}/ws", max_queue=None) as ws:
                ready.wait()
                while True:
                    message = json.loads(ws.recv(timeout=30))
                    if message["type"] == "batch":
                        got[k].append(message["seq"])
                        if message["seq"] == published - 1:
                            return

        threads = [threading.Thread(target=read, args=(k,), daemon=True) for k in range(readers)]
        for t in threads:
            t.start()
        ready.wait()
        tick = threading.Event()
        for seq in range(published):
            view.publish(batch(seq))
            tick.wait(0.02)
        for t in threads:
            t.join(60)
        fig.reader_lost = sum(published - len(set(g)) for g in got)
        stalled.settimeout(2.0)
        data = b""
        try:
            while chunk := stalled.recv(65536):
                data += chunk
        except TimeoutError:
            pass
        stalled.close()
        seqs = [m["seq"] for m in _text_frames(data) if m["type"] == "batch"]
        size = len(dumps({"type": "batch", "seq": 0, "t": 0.0, "fixes": batch_records(batch(0))}))
        fig.stalled_buffered = len(seqs)
        fig.stalled_bound = _CLIENT_QUEUE + (4 * _SEND_BUFFER + 64 * 1024 + 8192) // size
        fig.stalled_newest = bool(seqs) and seqs[-1] == published - 1
    finally:
        view.close()
    return fig


# --- bad-input CLI cases -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Run:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    verdict: str  # ok, traceback, silent, unclear
    detail: str


def command() -> list[str]:
    """The ``uwbswarm`` console script beside this interpreter (the real CLI), run on this checkout's src."""
    script = Path(sys.executable).with_name("uwbswarm")
    if script.is_file():
        return [sys.executable, str(script)]
    return [sys.executable, "-c", "import sys; from uwbswarm.cli.main import main; sys.exit(main())"]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO / "src")}


def uwbswarm(*argv: str, timeout: float = 120.0, cwd: Path | None = None) -> Run:
    env = _env()
    try:
        proc = subprocess.run(
            [*command(), *argv],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
            cwd=cwd,
        )
    except subprocess.TimeoutExpired as err:
        return Run(-9, str(err.stdout or ""), f"timed out after {timeout:.0f} s")
    return Run(proc.returncode, proc.stdout, proc.stderr)


def error_case(name: str, run: Run, *mentions: str) -> Case:
    """A failure: exit 1, exactly one line on stderr, no traceback, naming one of ``mentions``."""
    if "Traceback" in run.err:
        return Case(name, "traceback", run.err.strip().splitlines()[-1][:100])
    if run.code == 0:
        return Case(name, "silent", "exit 0")
    line = run.err_lines[-1] if run.err_lines else ""
    if run.code != 1 or len(run.err_lines) != 1:
        return Case(name, "unclear", f"exit {run.code}, {len(run.err_lines)} stderr lines: {line[:80]}")
    if mentions and not any(m.lower() in line.lower() for m in mentions):
        return Case(name, "unclear", f"does not name {mentions[0]!r}: {line[:80]}")
    return Case(name, "ok", line[:100])


def flagged_case(name: str, run: Run, *words: str) -> Case:
    """Either an error as :func:`error_case` or exit 0 with one of ``words`` said (a counted policy)."""
    if run.code != 0:
        return error_case(name, run, *words)
    text = (run.out + run.err).lower()
    if any(w.lower() in text for w in words):
        return Case(name, "ok", f"exit 0, says {next(w for w in words if w.lower() in text)!r}")
    return Case(name, "silent", f"exit 0 without {words[0]!r}")


class Scene:
    """The input files of the CLI cases, in a temporary folder."""

    def __init__(self, root: Path) -> None:
        import pandas as pd
        import scipy.io

        self.root = root
        rng = np.random.default_rng(0)
        box = np.array(
            [
                [0, 0, 0],
                [18, 0, 0],
                [18, 12, 0],
                [0, 12, 0],
                [0, 0, 7.9],
                [18, 0, 7.9],
                [18, 12, 7.9],
                [0, 12, 7.9],
            ]
        )
        self.box = box
        self.anchors = root / "anchors.csv"
        pd.DataFrame({"anchor_id": np.arange(1, 9), "x": box[:, 0], "y": box[:, 1], "z": box[:, 2]}).to_csv(
            self.anchors, index=False
        )
        truth = rng.uniform([1, 1, 3.0], [17, 11, 5.0], (6, 3, 3))
        d = np.linalg.norm(truth[:, :, None, :] - box, axis=-1)
        rows = [(n, 10 + k, m + 1, d[n, k, m]) for n in range(6) for k in range(3) for m in range(8)]
        self.ranges_df = pd.DataFrame(rows, columns=["epoch", "tag_id", "anchor_id", "range_m"])
        self.ranges = self.table("ranges.csv", self.ranges_df)
        self.truth_df = pd.DataFrame(
            [(n, 10 + k, *truth[n, k]) for n in range(6) for k in range(3)],
            columns=["epoch", "tag_id", "x", "y", "z"],
        )
        self.truth = self.table("truth.csv", self.truth_df)
        self.points = self.table(
            "points.csv", pd.DataFrame({"x": [9.0, 2.0], "y": [6.0, 3.0], "z": [4.0, 1.0]})
        )
        self.fixes = root / "fixes.csv"
        uwbswarm("solve", "--anchors", str(self.anchors), "--ranges", str(self.ranges), "-o", str(self.fixes))
        self.a_file = root / "a_file"
        self.a_file.write_text("not a folder\n")
        self.a_dir = root / "a_dir"
        self.a_dir.mkdir()
        # An ANCHOR_FRAME0 capture of the same anchors (anchors 1..8 are A0..A7), and its hex .mat twin.
        frames = []
        for i in range(60):
            pos = np.array([[4.0 + 0.02 * i, 5.0, 3.0], [12.0, 6.0 - 0.01 * i, 4.0]])
            dis = np.linalg.norm(pos[:, None] - box[None], axis=2)
            frames.append(
                AnchorFrame0.from_ranges(
                    dis, tag_ids=[1, 2], positions_m=pos, local_time_ms=1000 + 20 * i
                ).encode()
            )
        self.capture = root / "capture.bin"
        self.capture.write_bytes(b"".join(frames))
        hex_chars = np.array([list(f"{b:02X}") for b in self.capture.read_bytes()])
        self.hex_mat = root / "data_hex1.mat"
        scipy.io.savemat(self.hex_mat, {"data_hex1": hex_chars}, do_compression=True)
        raw = bytearray(self.hex_mat.read_bytes())
        for p in range(300, len(raw) - 100, 997):  # inside the compressed stream, past the header
            raw[p] ^= 0x5A
        self.bad_mat = root / "corrupt_hex1.mat"
        self.bad_mat.write_bytes(bytes(raw))
        self.fixes_ndjson = root / "fixes.ndjson"
        uwbswarm(
            "live",
            f"replay:{self.capture}",
            "--anchors",
            str(self.anchors),
            "--track",
            "none",
            "-o",
            str(self.fixes_ndjson),
            "--duration",
            "3",
            timeout=60,
        )
        self.dataset = root / "ds" / "Data_set"
        uwbswarm("-q", "simulate", "zhang2025", "-o", str(self.dataset), "--quick", timeout=300)

    def table(self, name: str, frame: Any) -> Path:
        path = self.root / name
        frame.to_csv(path, index=False)
        return path

    def dataset_copy(self, name: str) -> Path:
        dst = self.root / name / "Data_set"
        shutil.copytree(self.dataset, dst)
        return dst


def _outputs(scene: Scene) -> list[Case]:
    """Section 1: -o unwritable, under a file, or a directory, for each command that writes."""
    s = scene
    bad = {
        "unwritable": "/proc/uwbswarm-bench-out",
        "parent is a file": str(s.a_file / "out"),
        "is a directory": str(s.a_dir),
    }
    commands: dict[str, Callable[[str], list[str]]] = {
        "solve": lambda o: [
            "solve",
            "--anchors",
            str(s.anchors),
            "--ranges",
            str(s.ranges),
            "-o",
            o + ".csv" * (o != str(s.a_dir)),
        ],
        "crlb": lambda o: [
            "crlb",
            "--anchors",
            str(s.anchors),
            "--points",
            str(s.points),
            "-o",
            o + ".csv" * (o != str(s.a_dir)),
        ],
        "decode": lambda o: ["decode", str(s.capture), "-o", o + ".csv" * (o != str(s.a_dir))],
        "simulate": lambda o: [
            "simulate",
            "zhang2025",
            "--quick",
            "-o",
            (str(s.a_file) if o == str(s.a_dir) else o),
        ],
        "simulate sweep": lambda o: [
            "simulate",
            "sweep",
            "--flights",
            "hover",
            "--estimators",
            "lls",
            "--replicates",
            "1",
            "-o",
            o + ".csv" * (o != str(s.a_dir)),
        ],
        "live": lambda o: [
            "live",
            f"replay:{s.capture}",
            "--anchors",
            str(s.anchors),
            "--track",
            "none",
            "--duration",
            "2",
            "-o",
            o + ".ndjson" * (o != str(s.a_dir)),
        ],
    }
    cases = []
    for cmd, argv in commands.items():
        for what, path in bad.items():
            label = "is a file" if cmd == "simulate" and what == "is a directory" else what
            cases.append(
                error_case(
                    f"{cmd} -o {label}", uwbswarm(*argv(path)), "output", "-o", Path(path).name, "/proc"
                )
            )
    return cases


def _mats(scene: Scene) -> list[Case]:
    s = scene
    cases = [
        error_case("decode corrupted compressed .mat", uwbswarm("decode", str(s.bad_mat)), s.bad_mat.name)
    ]
    ds = s.dataset_copy("ds_zlib")
    victim = next(ds.rglob("Original_data/data_hex_orgin_ch2.mat"))
    raw = bytearray(victim.read_bytes())
    for p in range(300, len(raw) - 50, 499):
        raw[p] ^= 0x5A
    victim.write_bytes(bytes(raw))
    run = uwbswarm("dataset", "check", str(ds))
    if "Traceback" in run.err:
        cases.append(
            Case("dataset check corrupted .mat", "traceback", run.err.strip().splitlines()[-1][:100])
        )
    elif run.code == 0:
        cases.append(Case("dataset check corrupted .mat", "silent", "exit 0"))
    elif victim.name not in run.out + run.err:
        cases.append(Case("dataset check corrupted .mat", "unclear", "the file is not named"))
    else:
        cases.append(Case("dataset check corrupted .mat", "ok", "problem listed with the file"))
    out = s.root / "conv_zlib"
    cases.append(
        error_case(
            "dataset convert corrupted .mat",
            uwbswarm("dataset", "convert", str(ds), "-o", str(out)),
            victim.name,
        )
    )
    return cases


def _convert_over_a_file(scene: Scene) -> list[Case]:
    s = scene
    probe = s.root / "conv_probe"
    uwbswarm("dataset", "convert", str(s.dataset), "-o", str(probe), "--no-static")
    flights = sorted(p.name for p in probe.iterdir() if p.is_dir()) if probe.is_dir() else []
    out = s.root / "conv_clash"
    out.mkdir()
    (out / (flights[0] if flights else "Environment0_Flying_straight")).write_text(
        "a file where a flight folder goes\n"
    )
    run = uwbswarm("dataset", "convert", str(s.dataset), "-o", str(out), "--no-static")
    case = error_case("dataset convert with a file where a flight folder goes", run)
    left = [p for p in out.rglob("*") if p.is_file()]
    if case.verdict == "ok" and len(left) != 1:
        return [Case(case.name, "silent", f"{len(left) - 1} files left behind")]
    return [case]


def _static_names(scene: Scene) -> list[Case]:
    """The web view (``live --playback``): a NUL byte and a 10,000-character name under /static/."""
    s = scene
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = _env()
    proc = subprocess.Popen(
        [
            *command(),
            "live",
            "--playback",
            str(s.fixes_ndjson),
            "--serve",
            f"127.0.0.1:{port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    cases = []
    try:
        for _ in range(100):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        for name, path in (("NUL byte", "app%00.js"), ("10,000-character name", "a" * 10_000 + ".js")):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/static/{path}", timeout=5).close()
                status = 200
            except urllib.error.HTTPError as err:
                status = err.code
            except OSError as err:
                status = -1
                cases.append(Case(f"web /static/ {name}", "unclear", str(err)[:80]))
                continue
            cases.append(
                Case(
                    f"web /static/ {name}",
                    "ok" if status == 404 else ("traceback" if status == 500 else "unclear"),
                    f"HTTP {status}",
                )
            )
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    # The start-up line, and the one the SIGINT that ends the view gives, are not the requests' doing.
    extra = [line for line in err.splitlines() if line.strip() and "web view on" not in line]
    extra = [line for line in extra if "interrupted" not in line]
    if extra:
        cases = [
            dataclasses.replace(
                c,
                verdict="traceback" if "Traceback" in err else "unclear",
                detail=f"stderr: {extra[-1][:80]}",
            )
            for c in cases
        ]
    return cases


def _solve_inputs(scene: Scene) -> list[Case]:
    s = scene
    df = s.ranges_df

    def solve(name: str, frame: Any, anchors: Path | None = None) -> Run:
        path = s.table(name, frame)
        return uwbswarm(
            "solve",
            "--anchors",
            str(anchors or s.anchors),
            "--ranges",
            str(path),
            "-o",
            str(s.root / f"{name}.fixes.csv"),
        )

    huge = df.copy()
    huge.loc[0, "range_m"] = 1e12
    dup = df.copy()
    extra = dup.iloc[[0]].copy()
    extra["range_m"] += 56.9
    import pandas as pd

    dup = pd.concat([dup, extra], ignore_index=True)
    cases = [
        flagged_case("solve range 1e12", solve("r_huge.csv", huge), "max", "beyond", "implausible", "1e+12"),
        flagged_case("solve conflicting duplicates", solve("r_dup.csv", dup), "duplicate"),
    ]
    for col, value in (("epoch", 1.5), ("tag_id", 1.7), ("anchor_id", 1.5)):
        frac = df.copy().astype({col: float})
        frac.loc[0, col] = value
        cases.append(error_case(f"solve {col} {value}", solve(f"r_{col}.csv", frac), col))
    for label, value, words in (("inf", np.inf, ("inf", "non-finite")), ("negative", -3.0, ("negative",))):
        bad = df.copy()
        bad.loc[0, "range_m"] = value
        cases.append(flagged_case(f"solve {label} range", solve(f"r_{label}.csv", bad), *words))
    far = pd.read_csv(s.anchors)
    far.loc[3, "x"] = 1e300
    far_path = s.table("anchors_far.csv", far)
    cases.append(error_case("solve anchor at 1e300", solve("r_ok.csv", df, far_path), "anchor"))
    # A failed command keeps the previous output.
    keep = s.root / "keep.fixes.csv"
    keep.write_text("previous\n")
    run = uwbswarm("solve", "--anchors", str(far_path), "--ranges", str(s.ranges), "-o", str(keep))
    case = error_case("solve failing keeps the previous -o", run, "anchor")
    if keep.read_text() != "previous\n":
        case = Case(case.name, "silent", "the previous file was replaced")
    cases.append(case)
    return cases


def _positions(scene: Scene) -> list[Case]:
    import scipy.io

    s = scene
    cases = []
    for label, value in (("NaN", np.nan), ("1e12", 1e12)):
        ds = s.dataset_copy(f"ds_pos_{label}")
        # The planned trajectory, Position_UAV1.mat (3 x P m): the truth that convert writes to truth.csv.
        victim = next(ds.glob("Environment*/Flying_path/*/Position_UAV1.mat"))
        m = scipy.io.loadmat(victim)
        key = next(k for k in m if not k.startswith("__"))
        m[key] = m[key].astype(np.float64)
        m[key][0, 0] = value
        scipy.io.savemat(victim, {key: m[key]})
        run = uwbswarm("dataset", "check", str(ds))
        if "Traceback" in run.err:
            cases.append(
                Case(f"dataset check {label} position", "traceback", run.err.strip().splitlines()[-1][:100])
            )
        elif run.code == 0:
            cases.append(
                Case(
                    f"dataset check {label} position",
                    "silent",
                    (run.out.strip().splitlines() or [""])[-1][:80],
                )
            )
        else:
            said = [
                line for line in run.out.splitlines() if victim.name in line or "position" in line.lower()
            ]
            cases.append(
                Case(f"dataset check {label} position", "ok", (said or ["problem listed"])[0].strip()[:90])
            )
        if label == "1e12":
            out = s.root / "conv_1e12"
            run = uwbswarm("dataset", "convert", str(ds), "-o", str(out), "--no-static")
            written = (
                any(
                    "1000000000000" in p.read_text() or "1e+12" in p.read_text()
                    for p in out.rglob("truth*.csv")
                )
                if out.is_dir()
                else False
            )
            if "Traceback" in run.err:
                cases.append(
                    Case("dataset convert 1e12 position", "traceback", run.err.strip().splitlines()[-1][:100])
                )
            elif written:
                cases.append(Case("dataset convert 1e12 position", "silent", "1e12 written to truth"))
            else:
                cases.append(
                    error_case("dataset convert 1e12 position", run)
                    if run.code
                    else Case("dataset convert 1e12 position", "ok", "not written")
                )
    return cases


def _evaluate_and_crlb(scene: Scene) -> list[Case]:
    s = scene
    runs = {}
    for label, value in (("NaN", np.nan), ("inf", np.inf)):
        t = s.truth_df.copy()
        t.loc[0, "x"] = value
        runs[label] = uwbswarm(
            "evaluate", "--fixes", str(s.fixes), "--truth", str(s.table(f"truth_{label}.csv", t))
        )
    nan, inf = runs["NaN"], runs["inf"]
    if "Traceback" in nan.err + inf.err:
        case = Case("evaluate inf truth as NaN truth", "traceback", "")
    elif (nan.code == 0) != (inf.code == 0):
        case = Case("evaluate inf truth as NaN truth", "silent", f"NaN exit {nan.code}, inf exit {inf.code}")
    elif nan.code:
        case = error_case("evaluate inf truth as NaN truth", inf)
    else:
        case = Case("evaluate inf truth as NaN truth", "ok", "both counted as missing")
    cases = [case]
    import pandas as pd

    for label, value in (("NaN", np.nan), ("1e300", 1e300)):
        pts = pd.DataFrame({"x": [9.0, value], "y": [6.0, 3.0], "z": [4.0, 1.0]})
        cases.append(
            error_case(
                f"crlb {label} point",
                uwbswarm(
                    "crlb", "--anchors", str(s.anchors), "--points", str(s.table(f"pts_{label}.csv", pts))
                ),
                "x",
                "point",
            )
        )
    return cases


def _unsupported(scene: Scene) -> list[Case]:
    s = scene
    vectors = {
        v["id"]: bytes.fromhex(v["hex"])
        for v in json.loads((_shared() / "data" / "nlink_vectors.json").read_text())["vectors"]
    }
    tof_m = vectors.get("nooploop_example_tofsensem_frame0_16px", b"")
    sys.path.insert(0, str(REPO / "tests" / "protocol"))
    from protocol_samples import iot_frame  # the protocol tests' IOT_FRAME0 builder

    iot = iot_frame([b"hi", b""])
    cases = []
    for label, data in (
        ("TOFSense-M FRAME0 capture", tof_m * 40),
        ("IOT_FRAME0 capture", iot * 40),
        ("TOFSense-M among LinkTrack frames", s.capture.read_bytes()[: 896 * 10] + tof_m * 20),
    ):
        path = s.root / f"capture_{len(cases)}.bin"
        path.write_bytes(data)
        cases.append(
            flagged_case(
                f"decode {label}",
                uwbswarm("decode", str(path)),
                "unsupported",
                "TOFSENSE",
                "IOT",
                "another product",
            )
        )
    return cases


def _live_and_record(scene: Scene) -> list[Case]:
    s = scene
    keep, keep2 = s.root / "keep.ndjson", s.root / "keep2.bin"
    keep.write_text('{"type": "old"}\n')
    keep2.write_bytes(b"old capture")
    run = uwbswarm(
        "live",
        "/dev/nonexistent_tty",
        "--anchors",
        str(s.anchors),
        "-o",
        str(keep),
        "--record",
        str(keep2),
        "--force",  # existing outputs are refused without it: the missing port must be what fails
        timeout=30,
    )
    case = error_case("live on a missing port with -o and --record", run, "nonexistent_tty")
    if keep.read_text() != '{"type": "old"}\n' or keep2.read_bytes() != b"old capture":
        case = Case(case.name, "silent", "an existing output was emptied")
    cases = [case]
    old = s.root / "old_capture.bin"
    old.write_bytes(b"previous capture bytes")
    run = uwbswarm(
        "live",
        f"replay:{s.capture}",
        "--anchors",
        str(s.anchors),
        "--track",
        "none",
        "--duration",
        "2",
        "--record",
        str(old),
        timeout=60,
    )
    kept = old.read_bytes().startswith(b"previous capture bytes")
    if "Traceback" in run.err:
        cases.append(Case("live --record onto an existing capture", "traceback", run.err_lines[-1][:100]))
    elif not kept:
        cases.append(Case("live --record onto an existing capture", "silent", "the capture was truncated"))
    else:
        cases.append(Case("live --record onto an existing capture", "ok", f"exit {run.code}, old bytes kept"))
    cases.append(_record_device_gone(s))
    return cases


def _record_device_gone(s: Scene) -> Case:
    env = _env()
    emu = subprocess.Popen(
        [*command(), "emulate", "--rate", "50"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert emu.stdout is not None
        line = emu.stdout.readline()
        port = next((w for w in line.split() if w.startswith("/dev/")), "")
        if not port:
            return Case("record when the device goes away", "unclear", f"emulator said {line.strip()[:60]!r}")
        out = s.root / "gone.bin"
        rec = subprocess.Popen(
            [*command(), "record", port, "-o", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        time.sleep(3.0)
        emu.kill()
        try:
            _, err = rec.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            rec.kill()
            _, err = rec.communicate()
            return Case("record when the device goes away", "silent", "still running 30 s later")
        return error_case("record when the device goes away", Run(rec.returncode, "", err))
    finally:
        emu.kill()
        emu.wait()


def cli_cases(workdir: Path) -> list[Case]:
    scene = Scene(workdir)
    cases: list[Case] = []
    for part in (
        _outputs,
        _mats,
        _convert_over_a_file,
        _static_names,
        _solve_inputs,
        _positions,
        _evaluate_and_crlb,
        _unsupported,
        _live_and_record,
    ):
        try:
            cases += part(scene)
        except Exception as err:  # a broken case must show, not end the benchmark
            cases.append(Case(part.__name__.strip("_"), "unclear", f"the case itself failed: {err!r}"[:100]))
    return cases


# --- report ------------------------------------------------------------------------------------------------


def _row(label: str, value: str, target: str, ok: bool | None) -> None:
    mark = "" if ok is None else ("ok" if ok else "FAIL")
    print(f"  {label:<58} {value:>14}   target {target:<12} {mark}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=20_000, help="fuzzed streams (default 20000)")
    parser.add_argument(
        "--flips", type=int, default=20_000, help="ANCHOR_FRAME0 bit flips per stream (default 20000)"
    )
    parser.add_argument("--seed", type=int, default=16)
    parser.add_argument("--skip", default="", help="comma-separated parts to skip: fuzz, flips, web, cli")
    args = parser.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    failed = False
    if "fuzz" not in skip:
        f = fuzz(args.cases, args.seed)
        lost = PER * f.lost_after / max(f.after, 1)
        print(
            f"fuzz: {f.cases} streams, {f.real_frames} real frames "
            f"({f.after} after the corrupted stretch), {f.seconds:.0f} s"
        )
        _row("fuzz cases", f"{f.cases}", ">= 20000", f.cases >= 20_000)
        _row("exceptions", f"{f.exceptions}", "0", f.exceptions == 0)
        _row(f"hangs (over {HANG_S:.0f} s)", f"{f.hangs}", "0", f.hangs == 0)
        _row("frames returned that fail their check", f"{f.bad_frames}", "0", f.bad_frames == 0)
        _row(
            "real frames lost after the corruption ends, per 1e5",
            f"{lost:.2f} ({f.lost_after})",
            "<= 1",
            lost <= TARGET_LOST_PER_1E5,
        )
        failed |= f.exceptions > 0 or f.hangs > 0 or f.bad_frames > 0 or lost > TARGET_LOST_PER_1E5
    if "flips" not in skip:
        rng = np.random.default_rng(args.seed)
        streams = {"synthetic flight, 7 tags": anchor_flight(rng, 13, 7)}
        real = real_stream()
        if real is not None:
            streams["Zhang 2025 range-test capture"] = real
        print(f"ANCHOR_FRAME0 single-bit flips in the payload, {args.flips} per stream (per 1e5 flips):")
        for label, frames in streams.items():
            for checks in (False, True):
                g = flips(frames, args.flips, args.seed, checks)
                scale = PER / g.flips
                tag = "with the checks" if checks else "without (before)"
                print(f"  {label}, {tag}: rejected {g.rejected * scale:.0f}")
                _row("    accepted corruptions", f"{g.accepted * scale:.0f}", "", None)
                _row(
                    "    accepted, tag data changed (valid blocks, vendor view)",
                    f"{g.tag_data * scale:.0f}",
                    "",
                    None,
                )
                _row(
                    "    accepted, any block changed (positional view)",
                    f"{g.any_block * scale:.0f}",
                    "",
                    None,
                )
                _row("    accepted, a distance changed by > 1 m", f"{g.over_1m * scale:.0f}", "", None)
                _row("    other frames lost", f"{g.collateral}", "0", g.collateral == 0)
                failed |= g.collateral > 0
    if "web" not in skip:
        w = web()
        print(f"web view: 50 clients, one never reading, {w.published} batches at 50 Hz")
        _row("batches lost by the 49 reading clients", f"{w.reader_lost}", "0", w.reader_lost == 0)
        _row(
            "batches buffered for the stalled client",
            f"{w.stalled_buffered}",
            f"<= {w.stalled_bound}",
            w.stalled_buffered <= w.stalled_bound,
        )
        _row("the newest batch among them", f"{w.stalled_newest}", "True", w.stalled_newest)
        failed |= w.reader_lost > 0 or w.stalled_buffered > w.stalled_bound or not w.stalled_newest
    if "cli" not in skip:
        with tempfile.TemporaryDirectory(prefix="uwbswarm-robustness-") as tmp:
            cases = cli_cases(Path(tmp))
        counts = {v: sum(c.verdict == v for c in cases) for v in ("ok", "traceback", "silent", "unclear")}
        print(f"bad-input CLI cases (subprocesses): {len(cases)} tried")
        for c in cases:
            print(f"  [{c.verdict:>9}] {c.name:<52} {c.detail}")
        _row("cases tried", f"{len(cases)}", "", None)
        _row("tracebacks", f"{counts['traceback']}", "0", counts["traceback"] == 0)
        _row("silent results", f"{counts['silent']}", "0", counts["silent"] == 0)
        _row(
            "unclear failures (not one line, or not naming the input)",
            f"{counts['unclear']}",
            "0",
            counts["unclear"] == 0,
        )
        failed |= counts["traceback"] + counts["silent"] + counts["unclear"] > 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
