"""Opening a serial port (or a pseudo-terminal, or a pyserial URL) with errors a user can act on.

pyserial reports every failure as ``SerialException`` carrying the operating system's ``errno``; this module
turns the common ones into a :class:`~uwbswarm.errors.DeviceError` whose one-line message names the port and
says what to do. The port is opened with ``exclusive=True`` (an advisory ``flock`` on POSIX), so a second
``uwbswarm record`` on the same port fails at once instead of stealing half of the bytes.
"""

from __future__ import annotations

import errno
import os
from typing import Any

import serial

from uwbswarm.errors import DeviceError

__all__ = ["DEFAULT_BAUD", "open_serial"]

#: LinkTrack's factory baud rate.
DEFAULT_BAUD = 921600

_BUSY_ERRNOS = {errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK}
_MISSING_ERRNOS = {errno.ENOENT, errno.ENODEV, errno.ENXIO}
_PERMISSION_ERRNOS = {errno.EACCES, errno.EPERM}


def _explain(port: str, err: serial.SerialException) -> str:
    """One line saying why ``port`` could not be opened."""
    code = getattr(err, "errno", None)
    if code in _MISSING_ERRNOS or (code is None and not os.path.exists(port) and "://" not in port):
        return f"serial port {port!r} does not exist (is the device plugged in? check the path)"
    if code in _PERMISSION_ERRNOS:
        return (
            f"no permission to open serial port {port!r} "
            "(add your user to the group owning the device, e.g. 'dialout', then log in again)"
        )
    if code in _BUSY_ERRNOS or "exclusively lock" in str(err):
        return f"serial port {port!r} is busy: another program has it open"
    if code == errno.ENOTTY or "Inappropriate ioctl" in str(err):
        return f"{port!r} is not a serial device (the terminal settings cannot be applied to it)"
    if code == errno.EISDIR or os.path.isdir(port):
        return f"serial port {port!r} is a directory, not a device"
    detail = str(err).splitlines()[0] if str(err) else type(err).__name__
    return f"cannot open serial port {port!r}: {detail}"


def open_serial(port: str, baud: int = DEFAULT_BAUD, timeout_s: float = 0.05) -> Any:
    """Open ``port`` for reading raw bytes.

    Parameters
    ----------
    port : str
        A device path (``/dev/ttyUSB0``, ``COM3``, a pseudo-terminal such as ``/dev/pts/4``) or any pyserial
        URL (``socket://host:port``, ``loop://``).
    baud : int, bits per second
        Line rate; LinkTrack ships at 921600.
    timeout_s : float, seconds
        Read timeout, so a reading loop can notice a stop request.

    Returns
    -------
    serial.SerialBase
        The open port (8N1, no flow control, exclusive where the platform supports it).

    Raises
    ------
    DeviceError
        One line naming the port: missing, busy, no permission, or the operating system's message.
    """
    if baud <= 0:
        raise DeviceError(
            f"baud rate {baud} for serial port {port!r} is invalid; expected a positive integer"
        )
    if not port:
        raise DeviceError("serial port name is empty")
    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=timeout_s, exclusive=True)
    except serial.SerialException as err:
        raise DeviceError(_explain(port, err)) from err
    except ValueError as err:
        # pyserial raises ValueError for parameters the driver rejects (an exotic baud rate, for example).
        raise DeviceError(f"cannot open serial port {port!r} at {baud} baud: {err}") from err
    except OSError as err:
        raise DeviceError(f"cannot open serial port {port!r}: {err.strerror or err}") from err
