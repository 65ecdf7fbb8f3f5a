"""A real LinkTrack on a serial port (marker ``hardware``, off by default).

Run with ``UWBSWARM_PORT=/dev/ttyUSB0 .venv/bin/python -m pytest -m hardware tests/device``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from uwbswarm.device import record
from uwbswarm.protocol import decode_stream

pytestmark = pytest.mark.hardware


def test_record_a_real_linktrack(tmp_path: Path) -> None:
    port = os.environ.get("UWBSWARM_PORT")
    if not port:
        pytest.skip("set UWBSWARM_PORT to the LinkTrack's serial port")
    res = record(
        port, tmp_path / "hw.bin", baud=int(os.environ.get("UWBSWARM_BAUD", "921600")), duration_s=2.0
    )
    decoded = decode_stream(res.output.read_bytes())
    assert res.summary.frames > 0 and len(decoded.frames) == res.summary.frames
    assert res.bytes_written == res.output.stat().st_size
