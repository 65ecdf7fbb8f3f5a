"""Helpers shared by the live tests: synthetic fix batches, free ports, chromium discovery."""

from __future__ import annotations

import socket

import numpy as np

from uwbswarm.live.records import FixBatch, StageTiming, TagFix

SIGMA_M = 0.05


def make_fix(tag: int, position: list[float], velocity: list[float] | None = None) -> TagFix:
    cov = np.diag([SIGMA_M**2, (2 * SIGMA_M) ** 2, (3 * SIGMA_M) ** 2])
    cov[0, 1] = cov[1, 0] = 0.5 * SIGMA_M * 2 * SIGMA_M
    return TagFix(
        tag_id=tag,
        position=np.asarray(position, dtype=np.float64),
        covariance=cov,
        velocity=None if velocity is None else np.asarray(velocity, dtype=np.float64),
        n_used=8,
        ranges={0: 5.25, 3: 7.5},
        status="ok",
        rate_hz=50.0,
        source="track",
    )


def make_batch(seq: int = 3, tags: int = 2) -> FixBatch:
    fixes = tuple(make_fix(k, [1.0 + k, 2.0 - k, 3.5], [0.1, 0.0, -0.2]) for k in range(tags))
    return FixBatch(seq, 0.06 * seq, "AnchorFrame0", fixes, StageTiming(latency=0.0012), 0.0)


def free_udp_socket() -> socket.socket:
    """A bound UDP socket on localhost with a 5 s timeout (the test reads from it)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    return sock
