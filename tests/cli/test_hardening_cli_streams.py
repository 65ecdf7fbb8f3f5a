"""Hardening (issue 16), streams: ``live`` and ``record`` never lose or truncate a capture or a fixes file.

``live`` used to empty its ``-o`` and ``--record`` files before opening the source, and to exit 0 with
``0 frames`` on a port that does not exist; ``record`` exited 0 when the device went away, warning twice.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import serial

import uwbswarm.device.recorder as recorder
from uwbswarm.cli.main import main
from uwbswarm.device import Emulator, StopReason, record
from uwbswarm.errors import ConfigError, DeviceError
from uwbswarm.protocol import AnchorFrame0

ANCHORS = pd.DataFrame(
    {"anchor_id": [1, 2, 3, 4], "x": [0, 10, 10, 0], "y": [0, 0, 10, 10], "z": [0, 0, 3, 3]}
)


def _one_line(capsys: pytest.CaptureFixture[str], command: str, *words: str) -> None:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"uwbswarm {command}: error: "), err
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """anchors.csv, a 5-frame capture cap.bin, and an old keep.ndjson / keep.bin in the working folder."""
    monkeypatch.chdir(tmp_path)
    ANCHORS.to_csv("anchors.csv", index=False)
    dis = np.full((1, 8), np.nan)
    dis[0, :4] = [6.5, 7.5, 8.6, 6.0]
    Path("cap.bin").write_bytes(
        b"".join(AnchorFrame0.from_ranges(dis, local_time_ms=20 * i).encode() for i in range(5))
    )
    Path("keep.ndjson").write_text('{"old": 1}\n')
    Path("keep.bin").write_bytes(b"old capture")
    return tmp_path


@pytest.mark.parametrize("force", [False, True])
def test_live_on_a_missing_port_exits_1_and_keeps_the_old_files(
    here: Path, capsys: pytest.CaptureFixture[str], force: bool
) -> None:
    argv = ["live", "/dev/nonexistent_tty", "--anchors", "anchors.csv", "--duration", "1"]
    argv += ["-o", "keep.ndjson", "--record", "keep.bin"] + (["--force"] if force else [])
    assert main(argv) == 1
    _one_line(capsys, "live", "keep.ndjson" if not force else "/dev/nonexistent_tty")
    assert (
        Path("keep.ndjson").read_text() == '{"old": 1}\n' and Path("keep.bin").read_bytes() == b"old capture"
    )


def test_live_appends_with_force_and_flushes_every_record(
    here: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["-q", "live", "replay:cap.bin", "--anchors", "anchors.csv", "--duration", "5"]
    assert main([*argv, "-o", "keep.ndjson", "--record", "keep.bin", "--force"]) == 0
    lines = Path("keep.ndjson").read_text().splitlines()
    assert lines[0] == '{"old": 1}' and len(lines) > 5 and '"fix"' in "".join(lines)
    assert Path("keep.bin").read_bytes() == b"old capture" + Path("cap.bin").read_bytes()
    assert main([*argv, "-o", "new.ndjson", "--record", "new.bin"]) == 0  # new files need no --force
    assert Path("new.bin").read_bytes() == Path("cap.bin").read_bytes()
    capsys.readouterr()


@pytest.mark.parametrize("option", ["-o", "--record"])
def test_live_refuses_an_existing_output_without_force(
    here: Path, capsys: pytest.CaptureFixture[str], option: str
) -> None:
    target = "keep.ndjson" if option == "-o" else "keep.bin"
    argv = ["live", "replay:cap.bin", "--anchors", "anchors.csv", "--duration", "5", option, target]
    assert main(argv) == 1
    _one_line(capsys, "live", target, "never overwritten", "--force")


def test_record_refuses_an_existing_capture_and_appends_with_force(
    here: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with Emulator.from_scene(tags=1, settle_s=0.05) as emu:
        assert main(["-q", "record", emu.path, "-o", "keep.bin", "--duration", "0.3"]) == 1
        _one_line(capsys, "record", "keep.bin", "11 bytes", "--force")
        assert main(["-q", "record", emu.path, "-o", "keep.bin", "--duration", "0.5", "--force"]) == 0
    data = Path("keep.bin").read_bytes()
    assert data.startswith(b"old capture") and len(data) > len(b"old capture")
    capsys.readouterr()


def test_record_exits_1_with_one_line_when_the_device_goes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cap.bin"
    with Emulator.from_scene(tags=1, count=10, settle_s=0.05) as emu:
        closer = threading.Thread(target=lambda: (emu.wait(5.0), emu.stop()))
        closer.start()
        code = main(["-q", "record", emu.path, "-o", str(out)])
        closer.join()
        sent = emu.sent_bytes()
    assert code == 1
    _one_line(capsys, "record", emu.path, "went away", "--reconnect")
    assert out.read_bytes() == sent  # every byte received is kept


class _Port:
    """A fake serial port: serves ``data`` once, then raises as an unplugged device does."""

    def __init__(self, data: bytes) -> None:
        self._data = data
        self.in_waiting = 0

    def read(self, n: int) -> bytes:
        if not self._data:
            raise serial.SerialException("device reports readiness to read but returned no data")
        out, self._data = self._data[:n], self._data[n:]
        self.in_waiting = len(self._data)
        return out

    def close(self) -> None:
        pass


def test_record_reconnects_on_request(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    frame = AnchorFrame0.from_ranges([[1.0, 2.0] + [np.nan] * 6]).encode()
    stop = threading.Event()
    opened: list[Any] = []

    def opener(port: str, baud: int, timeout: float) -> Any:
        opened.append(port)
        if len(opened) == 2:  # gone for a moment
            raise DeviceError(f"serial port {port!r} does not exist")
        if len(opened) == 4:
            stop.set()  # the third session was served: end the recording
        return _Port(frame)

    monkeypatch.setattr(recorder, "open_serial", opener)
    res = record("/dev/ttyFAKE", tmp_path / "cap.bin", stop=stop, reconnect_s=0.01)
    assert res.stop_reason is StopReason.STOPPED and res.reconnects >= 2
    assert (tmp_path / "cap.bin").read_bytes().startswith(frame * 2) and res.summary.frames >= 2
    monkeypatch.setattr(recorder, "open_serial", lambda *a: _Port(frame))
    res = record("/dev/ttyFAKE", tmp_path / "cap2.bin")  # without reconnect_s: stops, says so once
    assert res.stop_reason is StopReason.DISCONNECTED and res.reconnects == 0


def test_recorder_never_truncates(tmp_path: Path) -> None:
    old = tmp_path / "cap.bin"
    old.write_bytes(b"x" * 10)
    with pytest.raises(ConfigError, match="already holds 10 bytes"):
        recorder.Recorder("loop://", old).open()
    assert old.read_bytes() == b"x" * 10


def test_record_reconnect_option(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    frame = AnchorFrame0.from_ranges([[1.0, 2.0] + [np.nan] * 6]).encode()
    opened: list[str] = []

    def opener(port: str, baud: int, timeout: float) -> Any:
        opened.append(port)
        if len(opened) == 2:
            raise DeviceError(f"serial port {port!r} does not exist")
        return _Port(frame)

    monkeypatch.setattr(recorder, "open_serial", opener)
    out = tmp_path / "cap.bin"
    argv = ["-q", "record", "/dev/ttyFAKE", "-o", str(out), "--duration", "1.5", "--format", "json"]
    assert main([*argv, "--reconnect"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["stop_reason"] == "duration" and doc["reconnects"] >= 1 and len(opened) >= 3
    assert out.read_bytes().startswith(frame * 2)


def test_live_missing_port_prints_nothing_before_its_error(
    here: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "live",
        "/dev/nonexistent_tty",
        "--anchors",
        "anchors.csv",
        "--serve",
        "127.0.0.1:0",
        "--duration",
        "1",
    ]
    assert main(argv) == 1  # the web view is not started (nor announced) before the port is open
    _one_line(capsys, "live", "/dev/nonexistent_tty", "does not exist")
