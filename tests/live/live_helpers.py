"""Helpers shared by the live tests: synthetic fix batches, free ports, chromium discovery."""

from __future__ import annotations

import socket
from typing import Any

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
        status="OK",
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


CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1400,1000",
)


def browser_missing() -> str | None:
    """Why the browser tests cannot run here (None when chromium, chromedriver and selenium are present)."""
    import importlib.util
    import shutil

    if importlib.util.find_spec("selenium") is None:
        return "selenium is not installed (pip install -e '.[test]')"
    if shutil.which("chromium") is None and shutil.which("chromium-browser") is None:
        return "chromium is not installed (apt-get install chromium; .ci/run does it)"
    if shutil.which("chromedriver") is None:
        return "chromedriver is not installed (apt-get install chromium-driver; .ci/run does it)"
    return None


def start_chromium(user_data_dir: str) -> Any:
    """A headless chromium under selenium, with a fresh profile and no network side traffic."""
    import shutil

    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={user_data_dir}")
    options.binary_location = shutil.which("chromium") or shutil.which("chromium-browser") or "chromium"
    service = Service(shutil.which("chromedriver") or "chromedriver")
    return webdriver.Chrome(service=service, options=options)


#: The eight anchors of the emulator's scene (Zhang et al. 2025 outdoor box), (8, 3) m.
ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)
