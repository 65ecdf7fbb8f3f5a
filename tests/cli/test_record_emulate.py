"""``uwbswarm record`` and ``uwbswarm emulate``: in-process runs, real subprocesses, SIGKILL mid-stream."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uwbswarm.cli.main import main
from uwbswarm.cli.record import format_live, format_result
from uwbswarm.device import Emulator, RecordResult, RecordSummary, StopReason, record
from uwbswarm.protocol import decode_stream, encode_frame

# Ctrl-C as at a terminal: a test run started in the background of a non-interactive shell (as CI may be)
# inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler in the child.
CLI = [
    sys.executable,
    "-c",
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from uwbswarm.cli.main import main; sys.exit(main())",
]
WAIT_S = 15.0  # ceiling for a subprocess to start (imports) and get going on a loaded machine


def test_missing_port_exits_1_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = str(tmp_path / "ttyUSB77")
    assert main(["record", port, "-o", str(tmp_path / "cap.bin")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and port in err[0] and "does not exist" in err[0]
    assert not (tmp_path / "cap.bin").exists()


def test_busy_port_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uwbswarm.device import open_serial

    with Emulator.from_scene(tags=1) as emu:
        holder = open_serial(emu.path)
        try:
            assert main(["record", emu.path, "-o", str(tmp_path / "cap.bin")]) == 1
        finally:
            holder.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "busy" in err[0] and emu.path in err[0]


def test_record_json_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cap.bin"
    with Emulator.from_scene(tags=2, settle_s=0.05) as emu:
        code = main(["record", emu.path, "--duration", "0.6", "-o", str(out), "--format", "json"])
    assert code == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["stop_reason"] == "duration" and summary["bytes_written"] == out.stat().st_size
    assert summary["summary"]["frames_by_type"]["ANCHOR_FRAME0"] > 5
    assert summary["summary"]["tags_seen"] == [0, 1]
    assert summary["summary"]["anchors_seen"] == list(range(1, 9))  # A0..A7 are anchors 1..8
    assert emu.sent_bytes().startswith(out.read_bytes())


def test_record_text_summary_and_live_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    with Emulator.from_scene(tags=1, frame="node3", settle_s=0.05) as emu:
        assert main(["record", emu.path, "--duration", "1.3", "-o", str(tmp_path / "c.bin")]) == 0
    captured = capsys.readouterr()
    assert "NODE_FRAME3" in captured.out and "stopped by     duration" in captured.out
    assert captured.err == ""  # off a terminal no refreshed line: a failure stays the one stderr line
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    with Emulator.from_scene(tags=1, frame="node3", settle_s=0.05) as emu:
        assert main(["record", emu.path, "--duration", "1.3", "-o", str(tmp_path / "d.bin")]) == 0
    err = capsys.readouterr().err
    assert "NODE_FRAME3" in err and "tags 0" in err  # the ~1/s live line on a terminal


def test_record_kill_9_keeps_only_complete_frames(tmp_path: Path) -> None:
    out = tmp_path / "cap.bin"
    with Emulator.from_scene(tags=4, rate_hz=50.0) as emu:
        proc = subprocess.Popen(
            [*CLI, "record", emu.path, "-o", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            deadline = time.monotonic() + WAIT_S
            while not (out.exists() and out.stat().st_size >= 20 * 896):
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                assert time.monotonic() < deadline, "recorder subprocess produced too little"
                time.sleep(0.02)
            # land the kill at a moment unrelated to frame boundaries
            time.sleep(0.007)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
            if proc.stderr:
                proc.stderr.close()
        assert proc.returncode == -signal.SIGKILL
        sent = emu.frames_sent
    data = out.read_bytes()
    decoded = decode_stream(data)
    n = len(decoded.frames)
    assert n >= 20 and decoded.stats.failed_checks == 0
    whole = b"".join(f.data for f in sent[:n])
    # the capture is the first n frames sent, byte for byte, then at most part of frame n
    assert data[: len(whole)] == whole
    assert [encode_frame(f) for f in decoded.frames] == [f.data for f in sent[:n]]
    tail = data[len(whole) :]
    assert len(tail) < len(sent[n].data) if n < len(sent) else not tail
    assert sent[n].data.startswith(tail) if tail else True


def test_emulate_subprocess_prints_path_streams_and_ends_on_ctrl_c(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [*CLI, "emulate", "--tags", "3", "--seed", "4", "--frame", "node2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        res = record(path, tmp_path / "cap.bin", duration_s=0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0
    assert res.stop_reason is StopReason.DURATION
    decoded = decode_stream(res.output.read_bytes())
    assert len(decoded.frames) >= 10 and decoded.stats.bytes_skipped == 0
    assert {type(f).__name__ for f in decoded.frames} == {"NodeFrame2"}
    assert "sent" in err and "frames" in err


def test_emulate_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (
        ["emulate", "--frame", "node9"],
        ["emulate", "--tags", "many"],
        ["emulate", "--rate", "fast"],
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    capsys.readouterr()


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["emulate", "--tags", "31"], "--tags 31; expected 1 to 30 tags"),
        (["emulate", "--rate", "0"], "--rate 0 frames/s; expected a finite number > 0"),
        (["emulate", "--duration", "nan"], "--duration nan s; expected a finite number > 0"),
        (["emulate", "--count", "0"], "--count 0; expected a frame count >= 1"),
        (
            ["record", "/dev/nonexistent", "-o", "x.bin", "--duration", "-1"],
            "--duration -1 s; expected a finite number > 0",
        ),
        (["record", "/dev/nonexistent", "-o", "x.bin", "--duration", "inf"], "--duration inf s; expected"),
        (["live", "replay:nope.bin", "--stall", "-1"], "--stall -1 s; expected a finite number > 0"),
        (["emulate", "--seed", "-1"], "--seed -1; expected a finite number >= 0"),
        (
            ["simulate", "tiers", "-o", "t", "--seed", "-1", "--quick"],
            "--seed -1; expected a finite number >= 0",
        ),
        (["crlb", "--anchors", "a.csv", "--points", "p.csv", "--sigma", "inf"], "--sigma inf m; expected a"),
        (["live", "replay:nope.bin", "--baud", "0"], "--baud 0 baud; expected a finite number > 0"),
        (
            ["evaluate", "--fixes", "f.csv", "--truth", "t.csv", "--tolerance", "nan"],
            "--tolerance nan m; expected a finite number > 0",
        ),
        (
            ["evaluate", "--fixes", "f.csv", "--truth", "t.csv", "--min-separation", "-1"],
            "--min-separation -1 m; expected a finite number >= 0",
        ),
    ],
)
def test_a_value_out_of_its_range_is_one_error_line_and_exit_1(
    argv: list[str],
    said: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """As the README says (exit 2 is for a value that does not parse); these were argparse usage errors."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"uwbswarm {argv[0]}: error: {said}"), err
    assert list(tmp_path.iterdir()) == []


def test_emulate_missing_replay_file_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "--replay", str(tmp_path / "nope.bin"), "--count", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.bin" in err[0]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_record_ctrl_c_ends_cleanly(tmp_path: Path, sig: signal.Signals) -> None:
    # SIGTERM too (kill, a service manager): it ended the process at once, with no summary.
    out = tmp_path / "cap.bin"
    with Emulator.from_scene(tags=2) as emu:
        proc = subprocess.Popen(
            [*CLI, "record", emu.path, "-o", str(out), "--format", "json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            deadline = time.monotonic() + WAIT_S
            while not (out.exists() and out.stat().st_size >= 10 * 896):
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(0.02)
            proc.send_signal(sig)
            summary_text, _ = proc.communicate(timeout=WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        sent = emu.sent_bytes()
    assert proc.returncode == 0
    summary = json.loads(summary_text)
    assert summary["stop_reason"] == "interrupted"
    assert summary["bytes_written"] == out.stat().st_size
    data = out.read_bytes()
    assert sent.startswith(data)
    assert summary["summary"]["frames_by_type"]["ANCHOR_FRAME0"] == len(decode_stream(data).frames) >= 10


def test_final_summary_lines_keep_the_columns_apart() -> None:
    summary = RecordSummary(
        "p", 7.5, 1000, {"ANCHOR_FRAME0": 375, "NODE_FRAME3": 4}, {"ANCHOR_FRAME0": 50.0}, (0,), (1, 2), 0, 0
    )
    text = format_result(RecordResult(Path("c.bin"), "p", 921600, 1000, StopReason.DURATION, summary, 0))
    assert "  ANCHOR_FRAME0  375 (50.0/s)" in text and "  NODE_FRAME3    4 (0.0/s)" in text
    assert "anchors seen   1,2" in text and "anchors 1,2" in format_live(summary)
    assert "also" not in text
    other = dataclasses.replace(summary, anomalies="other products' frames IOT_FRAME0 2")
    text = format_result(RecordResult(Path("c.bin"), "p", 921600, 1000, StopReason.DURATION, other, 0))
    assert "also           other products' frames IOT_FRAME0 2" in text
