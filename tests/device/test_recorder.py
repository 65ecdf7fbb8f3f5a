"""The recorder: stop conditions, live summaries, error cases and the tags/anchors it reports."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from uwbswarm.device import Emulator, Recorder, RecordSummary, StopReason, record
from uwbswarm.errors import ConfigError, DeviceError
from uwbswarm.protocol import AnchorFrame0, NodeFrame3, Role, TagFrame0, decode_stream

FRAME_LEN = 896


def _is_prefix_of_sent(data: bytes, emu: Emulator) -> bool:
    return emu.sent_bytes().startswith(data)


def test_record_for_a_duration_with_live_updates(tmp_path: Path) -> None:
    updates: list[RecordSummary] = []
    with Emulator.from_scene(tags=3, rate_hz=50.0, settle_s=0.05) as emu:
        res = record(
            emu.path, tmp_path / "cap.bin", duration_s=0.8, on_update=updates.append, update_interval_s=0.2
        )
    assert res.stop_reason is StopReason.DURATION
    data = res.output.read_bytes()
    assert len(data) == res.bytes_written > 10 * FRAME_LEN
    assert _is_prefix_of_sent(data, emu)
    assert updates and updates[-1].bytes_in <= res.bytes_written
    assert res.summary.frames == len(decode_stream(data).frames)
    assert res.summary.tags_seen == (0, 1, 2) and res.summary.anchors_seen == tuple(range(1, 9))
    assert res.summary.bytes_skipped == 0 and res.summary.failed_checks == 0
    assert res.truncated_tail_bytes == len(data) % FRAME_LEN
    assert res.to_dict()["summary"]["frames_by_type"] == {"ANCHOR_FRAME0": res.summary.frames}


def test_stop_event_and_device_going_away(tmp_path: Path) -> None:
    stop = threading.Event()
    with Emulator.from_scene(tags=1, count=10, settle_s=0.05) as emu:
        timer = threading.Timer(3.0, stop.set)  # safety net only; the emulator closing ends it first
        timer.start()
        closer = threading.Thread(target=lambda: (emu.wait(5.0), emu.stop()))
        closer.start()
        res = record(emu.path, tmp_path / "cap.bin", stop=stop)
        closer.join()
        timer.cancel()
    assert res.stop_reason is StopReason.DISCONNECTED
    assert res.output.read_bytes() == emu.sent_bytes() and res.summary.frames == 10


def test_stop_event_ends_recording(tmp_path: Path) -> None:
    stop = threading.Event()
    stop.set()
    with Emulator.from_scene(tags=1) as emu:
        res = record(emu.path, tmp_path / "cap.bin", stop=stop)
    assert res.stop_reason is StopReason.STOPPED and res.output.exists()


def test_ctrl_c_ends_cleanly(tmp_path: Path) -> None:
    def interrupt(summary: RecordSummary) -> None:
        raise KeyboardInterrupt

    with Emulator.from_scene(tags=2, settle_s=0.05) as emu:
        res = record(emu.path, tmp_path / "cap.bin", on_update=interrupt, update_interval_s=0.3)
    assert res.stop_reason is StopReason.INTERRUPTED
    data = res.output.read_bytes()
    assert data and _is_prefix_of_sent(data, emu)


def test_missing_port_leaves_no_file(tmp_path: Path) -> None:
    out = tmp_path / "cap.bin"
    with pytest.raises(DeviceError, match=r"ttyNOPE9.*does not exist"):
        record(str(tmp_path / "ttyNOPE9"), out)
    assert not out.exists()


def test_output_that_is_a_directory(tmp_path: Path) -> None:
    with Emulator.from_scene(tags=1) as emu, pytest.raises(ConfigError, match="is a directory"):
        record(emu.path, tmp_path)


@pytest.mark.parametrize("duration", [0.0, -1.0])
def test_bad_duration(tmp_path: Path, duration: float) -> None:
    with pytest.raises(ConfigError, match="duration"):
        record("loop://", tmp_path / "x.bin", duration_s=duration)


def _poll_bytes(tmp_path: Path, data: bytes) -> RecordSummary:
    """The recorder's summary after reading ``data`` (pyserial's loop:// port echoes what is written)."""
    rec = Recorder("loop://", tmp_path / f"cap{len(list(tmp_path.iterdir()))}.bin").open()  # a new capture
    try:
        rec._serial.write(data)  # the loop port gives back what is written: the device's side of the line
        while rec.bytes_in < len(data):
            rec.poll()
        return rec.summary(whole_run=True)
    finally:
        rec.close()


def test_tags_and_anchors_are_the_range_rows_ids(tmp_path: Path) -> None:
    nan = float("nan")
    anchor = AnchorFrame0.from_ranges([[1.0, 2.0] + [nan] * 6, [nan] * 7 + [3.0]], tag_ids=[4, 9])
    summary = _poll_bytes(tmp_path, anchor.encode())
    assert summary.tags_seen == (4, 9)  # a device's stream: the vendor view, tag = id byte
    assert summary.anchors_seen == (1, 2, 8)  # A0, A1, A7 are anchor_id 1, 2, 8
    node3 = NodeFrame3.from_ranges(node_id=5, anchor_ids=[2, 3], distances_m=[1.0, nan])
    tag = TagFrame0.decode(_tag_frame_bytes())
    console = NodeFrame3.from_ranges(node_id=1, anchor_ids=[0], distances_m=[2.0], role=Role.CONSOLE)
    summary = _poll_bytes(tmp_path, node3.encode() + tag.encode() + console.encode())
    # NODE frames keep the module ids (tag = the outputting node, whatever its role); TAG_FRAME0 slot 0 is 1.
    assert summary.tags_seen == (1, 5, 7) and summary.anchors_seen == (0, 1, 2)


def _tag_frame_bytes() -> bytes:
    body = bytearray(128)
    body[0:4] = b"\x55\x01\x07\x02"  # header, mark, id 7, role TAG
    body[22:25] = (1500).to_bytes(3, "little")  # dis0 = 1.5 m
    body[127] = sum(body[:127]) & 0xFF
    return bytes(body)
