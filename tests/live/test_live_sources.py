from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from uwbswarm.device.emulator import Emulator
from uwbswarm.errors import ConfigError, DeviceError
from uwbswarm.live.records import LinkState, LinkStatus
from uwbswarm.live.sources import Chunk, ReplayLink, SerialLink, open_source

WAIT_S = 15.0


class Watch:
    """Iterate a source's events in a thread and keep them."""

    def __init__(self, source: SerialLink | ReplayLink) -> None:
        self.events: list[Chunk | LinkStatus] = []
        self.stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(source,), daemon=True)
        self._thread.start()

    def _run(self, source: SerialLink | ReplayLink) -> None:
        for event in source.events(self.stop):
            self.events.append(event)

    def states(self) -> list[str]:
        return [e.state.value for e in list(self.events) if isinstance(e, LinkStatus)]

    def chunks(self) -> int:
        return sum(isinstance(e, Chunk) for e in list(self.events))

    def wait_for(self, condition: object, what: str) -> None:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            if condition():  # type: ignore[operator]
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for {what}; states so far {self.states()}")

    def close(self) -> None:
        self.stop.set()
        self._thread.join(5.0)


def test_stall_unplug_and_reconnect(tmp_path: Path) -> None:
    port = tmp_path / "ttyUWB0"  # a stable name, like a udev symlink, that outlives each device
    first = Emulator.from_scene(tags=2, seed=0, count=20).start()
    os.symlink(first.path, port)
    watch = Watch(SerialLink(str(port), stall_s=0.3, reconnect_s=0.05))
    second = None
    try:
        watch.wait_for(lambda: "stalled" in watch.states(), "a stall after the 20 frames")
        assert watch.chunks() > 0
        first.stop()  # unplugged: reads fail
        watch.wait_for(lambda: "disconnected" in watch.states(), "the disconnection")
        seen = watch.chunks()
        second = Emulator.from_scene(tags=2, seed=1, count=20).start()
        os.remove(port)
        os.symlink(second.path, port)  # plugged back in
        watch.wait_for(lambda: watch.chunks() > seen + 5, "data after reconnecting")
    finally:
        watch.close()
        first.stop()
        if second is not None:
            second.stop()
    states = watch.states()
    assert states[:2] == ["connecting", "running"]
    assert states.index("stalled") < states.index("disconnected") < len(states) - 1
    assert "running" in states[states.index("disconnected") :]
    messages = [e.message for e in watch.events if isinstance(e, LinkStatus)]
    assert "reconnected" in messages


def test_missing_port_is_reported_and_retried(tmp_path: Path) -> None:
    watch = Watch(SerialLink(str(tmp_path / "absent"), reconnect_s=0.05))
    try:
        watch.wait_for(lambda: "disconnected" in watch.states(), "the missing port report")
        time.sleep(0.2)
    finally:
        watch.close()
    assert watch.states() == ["connecting", "disconnected"]  # reported once, not at every retry
    status = [e for e in watch.events if isinstance(e, LinkStatus)][-1]
    assert "does not exist" in status.message and "retrying" in status.message


def test_replay_runs_at_the_recorded_rate(tmp_path: Path) -> None:
    with Emulator.from_scene(tags=2, seed=2, count=25) as emulator:
        from uwbswarm.device.serial_port import open_serial

        handle = open_serial(emulator.path)
        data = b""
        deadline = time.monotonic() + WAIT_S
        while emulator.frames_count < 25 or len(data) < len(emulator.sent_bytes()):
            data += handle.read(4096)
            assert time.monotonic() < deadline
        handle.close()
    capture = tmp_path / "capture.bin"
    capture.write_bytes(data)
    source = open_source(f"replay:{capture}")
    assert isinstance(source, ReplayLink) and len(source) == 25
    start = time.monotonic()
    events = list(source.events(threading.Event()))
    elapsed = time.monotonic() - start
    chunks = [e for e in events if isinstance(e, Chunk)]
    assert b"".join(c.data for c in chunks) == data
    assert [e.state for e in events if isinstance(e, LinkStatus)] == [LinkState.RUNNING, LinkState.ENDED]
    # 25 frames at 50 Hz on their local clock: 24 gaps of 20 ms (no timing assertion beyond "not instant").
    assert elapsed >= 0.4


def test_bad_sources(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="PORT is empty"):
        open_source("")
    with pytest.raises(DeviceError, match="does not exist"):
        open_source(f"replay:{tmp_path / 'none.bin'}")
    with pytest.raises(ConfigError, match="must be > 0"):
        SerialLink("/dev/null", stall_s=0.0)
