"""The web view answers only its own page: Host and Origin checks, the token, static names, slow pages."""

from __future__ import annotations

import base64
import json
import os
import socket
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_helpers import make_batch
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from uwbswarm.live.records import batch_records, dumps
from uwbswarm.live.server import _CLIENT_QUEUE, WebView

ANCHORS = (np.arange(4), np.array([[0.0, 0, 0], [10, 0, 0], [10, 8, 0], [0, 8, 3]]))
READERS = 49  # plus one page that never reads: 50 clients
# What the kernel and the WebSocket layer may hold for a page that stopped reading, generously: the server's
# send buffer (twice _SEND_BUFFER), the transport's write limit (64 KiB) and the client's receive buffer.
SOCKET_BUFFERS = 256 * 1024


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), b""


@pytest.fixture
def view() -> Iterator[WebView]:
    web = WebView("127.0.0.1", 0, anchors=ANCHORS, allow_origins=["https://Dash.example:8443/"])
    yield web
    web.close()


def _base(view: WebView) -> str:
    return f"http://{view.host}:{view.port}/"


def test_a_foreign_host_is_refused_on_http_and_websocket(view: WebView) -> None:
    """DNS rebinding: a page of evil.example whose name now points at 127.0.0.1."""
    assert _get(_base(view) + "api/state")[0] == 200
    assert _get(_base(view) + "api/state", {"Host": f"localhost:{view.port}"})[0] == 200
    assert _get(_base(view) + "api/state", {"Host": f"evil.example:{view.port}"})[0] == 403
    assert _get(_base(view), {"Host": "evil.example"})[0] == 403
    assert _handshake(view.port, "evil.example").startswith(b"HTTP/1.1 403")
    assert _handshake(view.port, f"127.0.0.1:{view.port}").startswith(b"HTTP/1.1 101")


def test_a_foreign_origin_is_refused_and_allowed_origins_pass(view: WebView) -> None:
    url = f"ws://{view.host}:{view.port}/ws"
    with pytest.raises(InvalidStatus, match="403"):
        connect(url, origin="http://evil.example").close()  # type: ignore[arg-type]
    with connect(url, origin=f"http://{view.host}:{view.port}") as ws:  # type: ignore[arg-type]
        assert json.loads(ws.recv(timeout=5))["type"] == "anchors"
    with connect(url, origin="https://dash.example:8443") as ws:  # type: ignore[arg-type]
        assert json.loads(ws.recv(timeout=5))["type"] == "anchors"
    status, _, _ = _get(_base(view) + "api/history", {"Origin": "http://evil.example"})
    assert status == 403


def test_served_beyond_loopback_every_request_needs_the_printed_token() -> None:
    web = WebView("0.0.0.0", 0, anchors=ANCHORS)
    try:
        assert web.token and web.url.endswith(f"/?token={web.token}")
        base = f"http://127.0.0.1:{web.port}/"
        assert _get(base)[0] == 403
        assert _get(base + "api/state")[0] == 403
        assert _get(base + "api/state?token=wrong")[0] == 403
        assert _get(base + "api/state", {"Authorization": f"token {web.token}"})[0] == 200
        status, headers, body = _get(base + f"?token={web.token}")
        assert status == 200 and b"uwbswarm" in body
        cookie = headers["set-cookie"].split(";")[0]
        assert "HttpOnly" in headers["set-cookie"] and "SameSite=Strict" in headers["set-cookie"]
        assert _get(base + "api/state", {"Cookie": cookie})[0] == 200  # the page's own requests
        with pytest.raises(InvalidStatus, match="403"):
            connect(f"ws://127.0.0.1:{web.port}/ws").close()
        with connect(f"ws://127.0.0.1:{web.port}/ws", additional_headers={"Cookie": cookie}) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "anchors"
    finally:
        web.close()


def test_loopback_needs_no_token(view: WebView) -> None:
    assert view.token is None and "token" not in view.url


@pytest.mark.parametrize("name", ["app%00.js", "a" * 10_000 + ".js", "%00", "index.html", "..%2fserver.py"])
def test_odd_static_names_are_404_with_nothing_on_stderr(
    view: WebView, name: str, capfd: pytest.CaptureFixture[str]
) -> None:
    assert _get(_base(view) + "static/" + name)[0] == 404
    assert _get(_base(view) + "static/app.js")[0] == 200
    assert capfd.readouterr().err == ""


def _open_ws(port: int, host: str) -> tuple[socket.socket, bytes]:
    """A raw WebSocket handshake naming ``host``; the socket (small receive buffer) and the response head."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.settimeout(5.0)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head and (byte := sock.recv(1)):
        head += byte
    return sock, head


def _handshake(port: int, host: str) -> bytes:
    sock, head = _open_ws(port, host)
    sock.close()
    return head


def _stalled_client(port: int) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads."""
    sock, head = _open_ws(port, f"127.0.0.1:{port}")
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


def _drain_messages(sock: socket.socket) -> list[dict[str, Any]]:
    """Read what the stalled client was sent, until 2 s of silence; parse the (unmasked) text frames."""
    sock.settimeout(2.0)
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except TimeoutError:
        pass
    messages = []
    i = 0
    while i + 2 <= len(data):
        opcode, n = data[i] & 0x0F, data[i + 1] & 0x7F
        i += 2
        if n == 126:
            n, i = int.from_bytes(data[i : i + 2], "big"), i + 2
        elif n == 127:
            n, i = int.from_bytes(data[i : i + 8], "big"), i + 8
        if i + n > len(data):
            break
        if opcode == 1:
            messages.append(json.loads(data[i : i + n]))
        i += n
    return messages


def test_a_page_that_does_not_read_keeps_no_backlog_and_the_others_lose_nothing(view: WebView) -> None:
    published = 400  # 8 s at the device's 50 Hz, some 1.2 MB: far more than the socket buffers hold
    stalled = _stalled_client(view.port)
    got: list[list[int]] = [[] for _ in range(READERS)]
    ready = threading.Barrier(READERS + 1)

    def read(k: int) -> None:
        with connect(f"ws://{view.host}:{view.port}/ws", max_queue=None) as ws:
            ready.wait()
            while True:
                message = json.loads(ws.recv(timeout=20))
                if message["type"] == "batch":
                    got[k].append(message["seq"])
                    if message["seq"] == published - 1:
                        return

    threads = [threading.Thread(target=read, args=(k,)) for k in range(READERS)]
    for t in threads:
        t.start()
    ready.wait()
    done = threading.Event()
    for seq in range(published):
        view.publish(make_batch(seq=seq, tags=10))
        done.wait(0.02)
    for t in threads:
        t.join(60)
    backlog = [m["seq"] for m in _drain_messages(stalled) if m["type"] == "batch"]
    stalled.close()
    assert all(seqs == list(range(published)) for seqs in got), [len(s) for s in got]
    # The stalled page holds at most its queue plus what the small socket buffers fit, and what it holds
    # is the newest: the oldest were dropped.
    size = len(dumps({"type": "batch", "seq": 0, "t": 0.0, "fixes": batch_records(make_batch(tags=10))}))
    assert len(backlog) <= _CLIENT_QUEUE + SOCKET_BUFFERS // size, (len(backlog), size)
    assert backlog and backlog[-1] == published - 1


def test_the_live_command_passes_allow_origin_to_the_view(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``live --allow-origin`` (repeatable) reaches the view; the printed address is the view's."""
    import uwbswarm.live.server as server
    from uwbswarm.cli.main import main

    seen: list[WebView] = []

    class Recording(WebView):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            seen.append(self)

    monkeypatch.setattr(server, "WebView", Recording)
    fixes = tmp_path / "fixes.ndjson"
    fixes.write_text('{"type": "anchors", "ids": [1], "positions": [[0.0, 0.0, 0.0]]}\n')
    argv = ["live", "--playback", str(fixes), "--serve", "127.0.0.1:0", "--duration", "0.2"]
    argv += ["--allow-origin", "https://dash.example:8443", "--allow-origin", "http://lab.example"]
    assert main(argv) == 0
    assert seen and seen[0].allow_origins == {"https://dash.example:8443", "http://lab.example"}
    assert f"web view on {seen[0].url}" in capsys.readouterr().err
