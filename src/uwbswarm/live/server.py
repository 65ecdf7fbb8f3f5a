"""The live web view: a Starlette app served by uvicorn in a background thread, fed over a WebSocket.

:class:`WebView` is a sink (see :mod:`uwbswarm.live.sinks`). The pipeline thread hands each frame's batch to
the server's event loop (``call_soon_threadsafe``, a few microseconds), where it is turned into JSON and
queued for every connected page; a page that cannot keep up loses its oldest messages, never the pipeline's
time. The page itself (``web/index.html``, ``app.js``, ``style.css``) draws the anchors and the UAVs (top
and side views, uncertainty ellipses, trails) and a table of the same numbers, and can play back either the
run so far or a fixes file.

Routes
------
``/``                 the page
``/static/{name}``    its script and style sheet
``/api/state``        ``{"mode", "anchors", "status", "latest"}``: what a page needs on load
``/api/history``      every ``fix`` record kept so far (live: the last ``history`` frames; playback: the file)
``/ws``               a stream of ``{"type": "batch", "seq", "t", "fixes": [...]}`` and ``status`` messages
"""

from __future__ import annotations

import asyncio
import socket
import threading
from collections import deque
from importlib import resources
from typing import Any

import numpy as np
import numpy.typing as npt
import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from uwbswarm.errors import ConfigError
from uwbswarm.live.records import (
    FixBatch,
    LinkStatus,
    anchors_record,
    batch_records,
    dumps,
    status_record,
)

__all__ = ["WebView"]

# Messages queued per page before the oldest are dropped (2 s at 50 Hz).
_CLIENT_QUEUE = 100
_STATIC_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}


def _asset(name: str) -> str:
    return resources.files("uwbswarm.live").joinpath("web", name).read_text(encoding="utf-8")


class WebView:
    """Serve the live page on ``host:port`` (port 0 picks a free one; see :attr:`url`).

    Parameters
    ----------
    host : str
        Interface to listen on (``127.0.0.1`` by default: the view is meant for this machine).
    port : int
    anchors : tuple of ((M,) ids, (M, 3) positions in m), optional
        Can also be set later with :meth:`set_anchors` (anchors reported by the device).
    history : int
        Fixes kept for reviewing the live run (oldest frames dropped first; 60 000 is 40 s of 30 UAVs at
        50 Hz, or 20 min of one).
    playback : list of dict, optional
        Records of a fixes file (see :func:`uwbswarm.live.records.read_fixes`); the page opens in playback.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        anchors: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
        history: int = 60_000,
        playback: list[dict[str, Any]] | None = None,
    ) -> None:
        self._anchors: dict[str, Any] | None = None if anchors is None else anchors_record(*anchors)
        self._status: dict[str, Any] | None = None
        self._latest: dict[int, dict[str, Any]] = {}
        self._history: deque[list[dict[str, Any]]] = deque()
        self._history_cap = history
        self._history_fixes = 0
        self._playback = playback
        if playback is not None:
            for record in playback:
                if record.get("type") == "anchors":
                    self._anchors = record
        self._clients: set[asyncio.Queue[str | None]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((host, port))
            self._sock.listen(16)
        except OSError as err:
            raise ConfigError(f"--serve {host}:{port}: cannot listen there: {err.strerror or err}") from err
        self.host, self.port = self._sock.getsockname()[:2]
        app = Starlette(
            routes=[
                Route("/", self._index),
                Route("/static/{name}", self._static),
                Route("/favicon.ico", self._no_icon),
                Route("/api/state", self._state),
                Route("/api/history", self._history_route),
                WebSocketRoute("/ws", self._ws),
            ]
        )
        config = uvicorn.Config(app, log_level="warning", lifespan="off", timeout_graceful_shutdown=1)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._serve, name="uwbswarm-web", daemon=True)
        self._started = threading.Event()
        self._thread.start()
        if not self._started.wait(10.0):
            raise ConfigError(f"web view on {self.url} did not start within 10 s")

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self.port}/"

    def _serve(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._started.set()
            await self._server.serve(sockets=[self._sock])

        asyncio.run(main())

    # --- sink interface (called from the pipeline thread) ---

    def set_anchors(self, ids: npt.ArrayLike, positions: npt.ArrayLike) -> None:
        """Announce (new) anchor positions (M,) ids, (M, 3) m to every page."""
        record = anchors_record(np.asarray(ids), np.asarray(positions))
        self._call(self._on_anchors, record)

    def publish(self, batch: FixBatch) -> None:
        """Hand the batch to the server loop."""
        self._call(self._on_batch, batch)

    def status(self, status: LinkStatus) -> None:
        """Hand the link state to the server loop."""
        self._call(self._on_status, status_record(status))

    def close(self) -> None:
        """Close every page's stream, stop the server and wait for its thread."""
        self._call(self._on_close, None)
        self._server.should_exit = True
        self._thread.join(5.0)
        self._sock.close()

    def _call(self, func: Any, arg: Any) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(func, arg)
            except RuntimeError:
                # The loop closed between the check and the call (shutdown): nothing left to feed.
                pass

    # --- on the server loop ---

    def _broadcast(self, message: dict[str, Any]) -> None:
        text = dumps(message).decode()
        for queue in self._clients:
            _put(queue, text)

    def _on_batch(self, batch: FixBatch) -> None:
        fixes = batch_records(batch)
        for record in fixes:
            self._latest[record["tag"]] = record
        self._history.append(fixes)
        self._history_fixes += len(fixes)
        while self._history_fixes > self._history_cap and len(self._history) > 1:
            self._history_fixes -= len(self._history.popleft())
        self._broadcast({"type": "batch", "seq": batch.seq, "t": batch.t, "fixes": fixes})

    def _on_status(self, record: dict[str, Any]) -> None:
        self._status = record
        self._broadcast(record)

    def _on_anchors(self, record: dict[str, Any]) -> None:
        self._anchors = record
        self._broadcast(record)

    def _on_close(self, _: None) -> None:
        for queue in self._clients:
            _put(queue, None)

    async def _index(self, request: Request) -> Response:
        return HTMLResponse(_asset("index.html"))

    async def _no_icon(self, request: Request) -> Response:
        return Response(status_code=204)

    async def _static(self, request: Request) -> Response:
        name = request.path_params["name"]
        kind = _STATIC_TYPES.get(name[name.rfind(".") :] if "." in name else "")
        if kind is None or "/" in name or name.startswith("."):
            return Response("not found", status_code=404)
        try:
            return Response(_asset(name), media_type=kind)
        except FileNotFoundError:
            return Response("not found", status_code=404)

    async def _state(self, request: Request) -> Response:
        return _json(
            {
                "mode": "playback" if self._playback is not None else "live",
                "anchors": self._anchors,
                "status": self._status,
                "latest": [self._latest[k] for k in sorted(self._latest)],
            }
        )

    async def _history_route(self, request: Request) -> Response:
        if self._playback is not None:
            fixes = [r for r in self._playback if r.get("type") == "fix"]
        else:
            fixes = [record for batch in self._history for record in batch]
        return _json({"anchors": self._anchors, "fixes": fixes})

    async def _ws(self, websocket: WebSocket) -> None:
        await websocket.accept()
        queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize=_CLIENT_QUEUE)

        async def watch() -> None:
            # The page never sends anything; reading is how a closed page is noticed.
            while (await websocket.receive())["type"] != "websocket.disconnect":
                pass
            _put(queue, None)

        watcher = asyncio.create_task(watch())
        self._clients.add(queue)
        try:
            if self._anchors is not None:
                await websocket.send_text(dumps(self._anchors).decode())
            if self._status is not None:
                await websocket.send_text(dumps(self._status).decode())
            while (text := await queue.get()) is not None:
                await websocket.send_text(text)
            if not watcher.done():
                await websocket.close()
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        finally:
            self._clients.discard(queue)
            watcher.cancel()


def _json(body: dict[str, Any]) -> Response:
    """A JSON response through :func:`~uwbswarm.live.records.dumps` (NaN as null, unlike Starlette's)."""
    return Response(dumps(body), media_type="application/json")


def _put(queue: asyncio.Queue[str | None], item: str | None) -> None:
    """Queue without waiting; a full queue loses its oldest message (a page that cannot keep up)."""
    if queue.full():
        queue.get_nowait()
    queue.put_nowait(item)
