"""The web view in a real browser: Debian's chromium driven headless by selenium through chromedriver.

Skipped with the reason when chromium, chromedriver or selenium is absent; .ci/run installs them.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_helpers import browser_missing, make_fix, start_chromium

from uwbswarm.io.tables import Anchors, write_anchors
from uwbswarm.live.records import FixBatch, StageTiming, anchors_record, batch_records
from uwbswarm.live.server import WebView

pytestmark = pytest.mark.skipif(browser_missing() is not None, reason=str(browser_missing()))

#: Where the lead looks at the page.
NOTES_SHOT = Path("/work/notes/live_screenshot.png")
ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)
WAIT_S = 20.0


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    driver = start_chromium(str(profile))
    try:
        yield driver
    finally:
        driver.quit()


def _wait(condition: Any, timeout_s: float = WAIT_S, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _markers(driver: Any, view: str) -> dict[int, tuple[float, float]]:
    script = (
        f"return Array.from(document.querySelectorAll('#{view} circle.uav'))"
        ".map(c => [c.dataset.tag, c.getAttribute('cx'), c.getAttribute('cy')]);"
    )
    return {int(t): (float(x), float(y)) for t, x, y in driver.execute_script(script)}


def _table(driver: Any) -> list[dict[str, str]]:
    script = (
        "return Array.from(document.querySelectorAll('#table tbody tr')).map(r => ({tag: r.dataset.tag, "
        "seq: r.dataset.seq, x: r.querySelector('td.x').textContent, y: r.querySelector('td.y').textContent, "
        "z: r.querySelector('td.z').textContent}));"
    )
    rows: list[dict[str, str]] = driver.execute_script(script)
    return rows


def _save_shot(driver: Any, path: Path) -> None:
    driver.save_screenshot(str(path))
    assert path.stat().st_size > 10_000  # a real picture, not an empty page
    if NOTES_SHOT.parent.is_dir():
        try:
            shutil.copyfile(path, NOTES_SHOT)
        except OSError:
            pass  # the notes folder is a convenience for the lead, not part of the test


def _playback_records(frames: int) -> list[dict[str, Any]]:
    records = [anchors_record(np.arange(1, 9), ANCHORS_M)]
    for seq in range(frames):
        t = 0.1 * seq
        fixes = tuple(
            make_fix(k, [9 + 6 * np.cos(0.2 * t + k), 6 + 4 * np.sin(0.2 * t + k), 3 + 0.1 * k])
            for k in range(3)
        )
        records += batch_records(FixBatch(seq, t, "AnchorFrame0", fixes, StageTiming(), 0.0))
    return records


def test_playback_slider_moves_the_uavs(browser: Any, tmp_path: Path) -> None:
    records = _playback_records(100)
    view = WebView("127.0.0.1", 0, playback=records)
    try:
        browser.get(view.url)
        _wait(lambda: len(_markers(browser, "top")) == 3, what="three markers")
        assert browser.find_element("id", "mode").text == "playback"
        # The slider opens at the end of the run: the table shows the last frame.
        assert {row["seq"] for row in _table(browser)} == {"99"}
        end = _markers(browser, "top")
        browser.execute_script(
            "const s = document.getElementById('slider'); s.value = 2.0; s.dispatchEvent(new Event('input'));"
        )
        _wait(lambda: {row["seq"] for row in _table(browser)} == {"20"}, what="frame 20 in the table")
        start = _markers(browser, "top")
        assert all(np.hypot(*np.subtract(start[k], end[k])) > 5.0 for k in range(3))
        shown = {int(row["tag"]): row for row in _table(browser)}
        for record in records:
            if record.get("type") == "fix" and record["seq"] == 20:
                assert shown[record["tag"]]["x"] == f"{record['x']:.3f}"
    finally:
        view.close()


def _reader(stream: Any, sink: list[str]) -> threading.Thread:
    def run() -> None:
        for line in stream:
            sink.append(line)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_live_page_follows_the_emulator(browser: Any, tmp_path: Path) -> None:
    from uwbswarm.device.emulator import Emulator

    anchors_csv = write_anchors(Anchors(np.arange(1, 9, dtype=np.int64), ANCHORS_M), tmp_path / "anchors.csv")
    emulator = Emulator.from_scene(tags=4, seed=3).start()
    command = [
        sys.executable, "-c", "import sys; from uwbswarm.cli.main import main; sys.exit(main())",
        "live", emulator.path, "--anchors", str(anchors_csv), "--serve", "127.0.0.1:0", "--json",
        "--duration", "120",
    ]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out: list[str] = []
    err: list[str] = []
    try:
        _reader(proc.stdout, out)
        _reader(proc.stderr, err)
        line = _wait(lambda: next((e for e in err if "web view on" in e), None), what="the web view address")
        url = line.split("web view on", 1)[1].strip()
        browser.get(url)
        _wait(
            lambda: len(_markers(browser, "top")) == 4 and len(_markers(browser, "side")) == 4, what="markers"
        )
        _wait(lambda: "running" in browser.find_element("id", "link").text, what="link running")
        first = _markers(browser, "top")
        time.sleep(1.5)
        second = _markers(browser, "top")
        # The scene's tags fly about 1 m/s; in 1.5 s every marker moves by many pixels.
        assert all(np.hypot(*np.subtract(first[k], second[k])) > 3.0 for k in range(4)), (first, second)
        # A few seconds of flight, so the screenshot shows the trails.
        _wait(lambda: min(int(r["seq"]) for r in _table(browser)) >= 150, what="frame 150")
        rows = _table(browser)
        _save_shot(browser, tmp_path / "live.png")
        # Reviewing the run so far switches the page to playback of the server's history.
        browser.find_element("id", "review").click()
        _wait(lambda: browser.find_element("id", "mode").text == "playback", what="playback of this run")
        assert browser.find_element("id", "slider").is_enabled()
        assert len(_markers(browser, "top")) == 4
        proc.terminate()  # SIGTERM ends the run cleanly (exit 0, every line flushed)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)
        emulator.stop()
    assert proc.returncode == 0, "".join(err)
    fixes = {(r["seq"], r["tag"]): r for r in map(json.loads, out) if r["type"] == "fix"}
    assert len(rows) == 4
    for row in rows:
        record = fixes[(int(row["seq"]), int(row["tag"]))]
        assert (row["x"], row["y"], row["z"]) == (
            f"{record['x']:.3f}",
            f"{record['y']:.3f}",
            f"{record['z']:.3f}",
        )
