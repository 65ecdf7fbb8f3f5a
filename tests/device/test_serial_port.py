"""Opening ports: pseudo-terminals, and one clear DeviceError line for missing, busy or forbidden ports."""

from __future__ import annotations

import errno
from pathlib import Path
from typing import Any

import pytest
import serial

from uwbswarm.device import serial_port
from uwbswarm.device.pseudo_terminal import PseudoTerminal
from uwbswarm.device.serial_port import open_serial
from uwbswarm.errors import DeviceError

POLL_S = 0.01


def test_pseudo_terminal_round_trip_bytes() -> None:
    with PseudoTerminal() as pty:
        assert not pty.has_reader()
        port = open_serial(pty.path, timeout_s=0.5)
        try:
            assert pty.has_reader()
            payload = bytes(range(256)) * 4  # every byte value survives raw mode
            assert pty.write(payload) == len(payload)
            got = b""
            while len(got) < len(payload):
                chunk = port.read(len(payload) - len(got))
                assert chunk, "pseudo-terminal delivered nothing within the timeout"
                got += chunk
            assert got == payload
        finally:
            port.close()
        assert not pty.has_reader()
    assert pty.closed


def test_reader_sees_end_of_file_when_master_closes() -> None:
    pty = PseudoTerminal()
    port = open_serial(pty.path, timeout_s=0.2)
    try:
        pty.close()
        with pytest.raises(serial.SerialException):
            port.read(1)
    finally:
        port.close()


def test_write_gives_up_when_nobody_reads_a_full_buffer() -> None:
    with PseudoTerminal() as pty:
        # No reader: the kernel buffer fills and write returns what fitted instead of blocking forever.
        written = pty.write(bytes(1 << 20))
        assert 0 < written < 1 << 20


def test_missing_port_is_one_line_naming_it(tmp_path: Path) -> None:
    port = str(tmp_path / "ttyNOPE0")
    with pytest.raises(DeviceError, match="does not exist") as exc:
        open_serial(port)
    assert port in str(exc.value) and "\n" not in str(exc.value)


def test_busy_port_is_reported() -> None:
    with PseudoTerminal() as pty:
        first = open_serial(pty.path)
        try:
            with pytest.raises(DeviceError, match="busy"):
                open_serial(pty.path)
        finally:
            first.close()
        open_serial(pty.path).close()  # free again once the first reader closed it


def test_regular_file_is_not_a_serial_device(tmp_path: Path) -> None:
    path = tmp_path / "plain.bin"
    path.write_bytes(b"x")
    with pytest.raises(DeviceError, match="not a serial device"):
        open_serial(str(path))


def test_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DeviceError, match="directory"):
        open_serial(str(tmp_path))


@pytest.mark.parametrize(
    ("code", "match"),
    [
        (errno.EACCES, "no permission"),
        (errno.EPERM, "no permission"),
        (errno.EBUSY, "busy"),
        (errno.EIO, "cannot"),
    ],
)
def test_os_errors_map_to_one_line(monkeypatch: pytest.MonkeyPatch, code: int, match: str) -> None:
    # Tests run as root here, so permission errors are simulated at pyserial's boundary.
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise serial.SerialException(code, f"could not open port /dev/ttyX: [Errno {code}] refused")

    monkeypatch.setattr(serial_port.serial, "serial_for_url", refuse)
    with pytest.raises(DeviceError, match=match) as exc:
        open_serial("/dev/ttyX")
    assert "/dev/ttyX" in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("baud", [0, -9600])
def test_bad_baud(baud: int) -> None:
    with pytest.raises(DeviceError, match="baud rate"):
        open_serial("loop://", baud)


def test_empty_port_name() -> None:
    with pytest.raises(DeviceError, match="empty"):
        open_serial("")


def test_pyserial_url_opens() -> None:
    port = open_serial("loop://")
    try:
        port.write(b"\x55\x00")
        assert port.read(2) == b"\x55\x00"
    finally:
        port.close()
