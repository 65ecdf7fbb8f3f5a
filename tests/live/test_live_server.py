from __future__ import annotations

import json
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from live_helpers import make_batch
from websockets.sync.client import connect

from uwbswarm.errors import ConfigError
from uwbswarm.live.records import LinkState, LinkStatus, batch_records
from uwbswarm.live.server import WebView

ANCHORS = (np.arange(4), np.array([[0.0, 0, 0], [10, 0, 0], [10, 8, 0], [0, 8, 3]]))


def _get(url: str) -> tuple[int, str, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as response:
            return response.status, response.headers.get("content-type", ""), response.read()
    except urllib.error.HTTPError as err:
        return err.code, "", b""


@pytest.fixture
def view() -> Iterator[WebView]:
    web = WebView("127.0.0.1", 0, anchors=ANCHORS)
    yield web
    web.close()


def _receive(ws: Any, kind: str) -> dict[str, Any]:
    while True:
        message: dict[str, Any] = json.loads(ws.recv(timeout=5))
        if message["type"] == kind:
            return message


def test_page_and_assets_are_served(view: WebView) -> None:
    status, kind, body = _get(view.url)
    assert status == 200 and kind.startswith("text/html") and b"uwbswarm" in body
    for name, mime in (("app.js", "text/javascript"), ("style.css", "text/css")):
        status, kind, body = _get(view.url + "static/" + name)
        assert status == 200 and kind.startswith(mime) and body
    assert _get(view.url + "static/../server.py")[0] == 404
    assert _get(view.url + "static/missing.js")[0] == 404


def test_websocket_streams_batches_and_state(view: WebView) -> None:
    with connect(f"ws://{view.host}:{view.port}/ws") as ws:
        anchors = _receive(ws, "anchors")
        assert anchors["ids"] == [0, 1, 2, 3]
        view.status(LinkStatus(0.1, LinkState.RUNNING, "/dev/pts/1", "port open"))
        assert _receive(ws, "status")["state"] == "running"
        batch = make_batch(seq=5, tags=3)
        view.publish(batch)
        message = _receive(ws, "batch")
    assert message["seq"] == 5
    assert [f["tag"] for f in message["fixes"]] == [0, 1, 2]
    expected = batch_records(batch)
    assert [f["x"] for f in message["fixes"]] == [f["x"] for f in expected]
    state = json.loads(_get(view.url + "api/state")[2])
    assert state["mode"] == "live" and len(state["latest"]) == 3 and state["status"]["state"] == "running"
    history = json.loads(_get(view.url + "api/history")[2])
    assert [f["seq"] for f in history["fixes"]] == [5, 5, 5]


def test_playback_mode_serves_the_file_records() -> None:
    records = [{"type": "anchors", "ids": [0], "positions": [[0.0, 0.0, 0.0]]}]
    records += batch_records(make_batch(seq=0)) + batch_records(make_batch(seq=1))
    web = WebView("127.0.0.1", 0, playback=records)
    try:
        state = json.loads(_get(web.url + "api/state")[2])
        history = json.loads(_get(web.url + "api/history")[2])
    finally:
        web.close()
    assert state["mode"] == "playback" and state["anchors"]["ids"] == [0]
    assert len(history["fixes"]) == 4


def test_port_in_use_is_a_config_error(view: WebView) -> None:
    with pytest.raises(ConfigError, match="cannot listen there"):
        WebView(view.host, view.port)


def test_history_keeps_the_newest_fixes() -> None:
    web = WebView("127.0.0.1", 0, history=5)
    try:
        for seq in range(4):
            web.publish(make_batch(seq=seq, tags=2))
        # The batches are queued on the server loop before the request arrives, so they are all in.
        history = json.loads(_get(web.url + "api/history")[2])
    finally:
        web.close()
    assert [f["seq"] for f in history["fixes"]] == [2, 2, 3, 3]
