"""Progress bars: drawn on a terminal even when it reports no size; none off a terminal or with -q."""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import os
import struct
import sys
import termios
from collections.abc import Iterator

import pytest

from uwbswarm.cli.common import bar_size, progress


@contextlib.contextmanager
def _stderr_on_a_pty(monkeypatch: pytest.MonkeyPatch, rows: int = 0, cols: int = 0) -> Iterator[int]:
    """sys.stderr on a fresh pseudo-terminal of rows x cols (0 x 0: never sized); yields the reader fd.

    Set inside the test body: pytest puts its own capture back on sys.stderr between setup and call.
    """
    master, slave = os.openpty()
    if rows or cols:
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    handle = os.fdopen(slave, "w", buffering=1)
    with monkeypatch.context() as m:
        m.setattr(sys, "stderr", handle)
        yield master
    handle.close()
    os.close(master)


def _read(fd: int) -> str:
    """What the terminal has shown so far (read before the writer closes)."""
    sys.stderr.flush()
    os.set_blocking(fd, False)
    try:
        return os.read(fd, 65536).decode("utf-8", "replace")
    except BlockingIOError:
        return ""


def test_an_unsized_terminal_gets_80_by_24_and_shows_the_bar(monkeypatch: pytest.MonkeyPatch) -> None:
    with _stderr_on_a_pty(monkeypatch) as master:
        assert bar_size() == {"ncols": 80, "nrows": 24}
        assert list(progress(range(3), argparse.Namespace(quiet=False), "drawing figures", 3)) == [0, 1, 2]
        shown = _read(master)
    assert "drawing figures:   0%|" in shown and "0/3" in shown


def test_a_sized_terminal_is_left_to_tqdm(monkeypatch: pytest.MonkeyPatch) -> None:
    with _stderr_on_a_pty(monkeypatch, rows=40, cols=120):
        assert bar_size() == {}


def test_no_bars_with_quiet_or_off_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    with _stderr_on_a_pty(monkeypatch) as master:
        list(progress(range(3), argparse.Namespace(quiet=True), "drawing figures", 3))
        assert "drawing figures" not in _read(master)
    assert bar_size() == {"ncols": 80, "nrows": 24}  # pytest's captured stderr is no terminal
