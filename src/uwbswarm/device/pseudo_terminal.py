"""A pseudo-terminal that plays the part of a LinkTrack's USB serial port.

:func:`os.openpty` gives a master and a slave end. The emulator keeps the master and writes frames into it;
a reader (``uwbswarm record``, pyserial, ``cat``) opens the slave path (``/dev/pts/N``) exactly as it would
open ``/dev/ttyUSB0``. The slave is put in raw mode (:func:`tty.setraw`) so the line discipline neither
echoes nor rewrites any byte, then closed again by this side: with no slave descriptor of our own, the
master reports ``POLLHUP`` while nobody has the port open, which is how :meth:`PseudoTerminal.has_reader`
knows whether a reader is listening. Bytes written while nobody listens would pile up in the kernel buffer
and be thrown away by the next reader's ``tcflush`` (pyserial flushes on open), possibly in the middle of a
frame, so the emulator only writes while a reader is there.

Linux and the BSDs behave this way; the module needs a POSIX system.
"""

from __future__ import annotations

import array
import errno
import fcntl
import os
import select
import termios
import threading
import time
import tty

from uwbswarm.errors import DeviceError

__all__ = ["PseudoTerminal"]

# Poll period while waiting for a reader or for buffer space (seconds).
_POLL_S = 0.01


class PseudoTerminal:
    """The master end of a raw-mode pseudo-terminal; :attr:`path` is the slave to hand to a reader.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self) -> None:
        try:
            master, slave = os.openpty()
        except OSError as err:
            raise DeviceError(f"cannot open a pseudo-terminal: {err}") from err
        try:
            self._path = os.ttyname(slave)
            tty.setraw(slave, termios.TCSANOW)
            os.set_blocking(master, False)
        except (OSError, termios.error) as err:
            os.close(master)
            raise DeviceError(f"cannot set up the pseudo-terminal: {err}") from err
        finally:
            os.close(slave)
        self._master: int | None = master
        self._lock = threading.Lock()

    @property
    def path(self) -> str:
        """Path of the slave end (for example ``/dev/pts/3``), to open like a serial port."""
        return self._path

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._master is None

    def _fd(self) -> int:
        if self._master is None:
            raise DeviceError(f"pseudo-terminal {self._path} is closed")
        return self._master

    def has_reader(self) -> bool:
        """True while some process has the slave end open."""
        poller = select.poll()
        poller.register(self._fd(), select.POLLOUT)
        events = poller.poll(0)
        return not any(ev & select.POLLHUP for _, ev in events)

    def wait_for_reader(self, timeout_s: float | None, stop: threading.Event | None = None) -> bool:
        """Wait until a reader opens the slave; return False on timeout or when ``stop`` is set.

        ``POLLHUP`` is level-triggered, so poll cannot block on its clearing; this checks every 10 ms.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.has_reader():
            if stop is not None and stop.is_set():
                return False
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)
        return True

    def write(self, data: bytes, stop: threading.Event | None = None) -> int:
        """Write all of ``data``, waiting for buffer space; return the number of bytes written.

        Returns early, with fewer bytes, if the reader goes away while the kernel buffer is full or if
        ``stop`` is set.

        Raises
        ------
        DeviceError
            If the master end fails (closed, I/O error).
        """
        fd = self._fd()
        view = memoryview(data)
        done = 0
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        while done < len(view):
            try:
                done += os.write(fd, view[done:])
                continue
            except BlockingIOError:
                pass
            except OSError as err:
                raise DeviceError(f"write to pseudo-terminal {self._path} failed: {err}") from err
            if (stop is not None and stop.is_set()) or not self.has_reader():
                break
            poller.poll(int(_POLL_S * 1000))
        return done

    def pending(self) -> int:
        """Bytes written but not yet read by the reader (0 when nobody has the port open).

        Opens the slave briefly to ask the kernel (``FIONREAD``); call it only from the thread that also
        checks :meth:`has_reader`, since that brief open hides ``POLLHUP``.
        """
        if not self.has_reader():
            return 0
        try:
            probe = os.open(self._path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as err:
            if err.errno in (errno.ENOENT, errno.EIO):
                return 0
            raise DeviceError(f"cannot query pseudo-terminal {self._path}: {err}") from err
        try:
            count = array.array("i", [0])
            fcntl.ioctl(probe, termios.FIONREAD, count)
            return int(count[0])
        finally:
            os.close(probe)

    def discard(self) -> None:
        """Throw away bytes still queued for the reader (after a reader left mid-stream)."""
        try:
            termios.tcflush(self._fd(), termios.TCIOFLUSH)
        except termios.error:
            # Not every system lets the master flush the slave's queue; the next pyserial open flushes it.
            pass

    def close(self) -> None:
        """Close the master end; readers then see end of file."""
        with self._lock:
            if self._master is not None:
                os.close(self._master)
                self._master = None

    def __enter__(self) -> PseudoTerminal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"PseudoTerminal(path={self._path!r}, {state})"
