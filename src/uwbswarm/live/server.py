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

Who may read it
---------------
The view streams where the UAVs are, so it answers only the page it serves:

- **Host.** A request whose ``Host`` names a machine other than this one gets 403 (a DNS-rebinding page,
  ``evil.example`` resolved to 127.0.0.1, names itself there). Accepted: IP literals, ``localhost``, the
  host the view was started on, this machine's names when it listens beyond loopback, and the hosts of
  ``allow_origins``.
- **Origin.** A request (a WebSocket above all) that carries an ``Origin`` header must come from the page
  itself (scheme and ``Host`` of the request) or from one of ``allow_origins``; any other web page open in
  the operator's browser gets 403.
- **Token.** Served on a non-loopback address, every request needs the token that :attr:`WebView.url`
  carries (``?token=...``, printed at start-up, as Jupyter does). Opening that address sets it as a cookie
  (HttpOnly, SameSite=Strict), so the page's own requests and its WebSocket carry it; scripts may send
  ``Authorization: token ...`` instead.

A page that cannot keep up loses its oldest messages: each page has a queue of ``_CLIENT_QUEUE`` messages
(drop-oldest), and the socket buffers behind it are kept small (``_SEND_BUFFER`` bytes of kernel send
buffer, the WebSocket layer's write limit above it) so that no backlog builds up where the queue cannot
drop from.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import secrets
import socket
import threading
from collections import deque
from collections.abc import Sequence
from http.cookies import CookieError, SimpleCookie
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
import numpy.typing as npt
import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.types import ASGIApp, Message, Receive, Scope, Send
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
# Kernel send buffer of every connection (the kernel doubles it), so a stalled page's backlog stays here.
_SEND_BUFFER = 32 * 1024
_STATIC_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}
_STATIC_NAMES = frozenset(
    entry.name
    for entry in resources.files("uwbswarm.live").joinpath("web").iterdir()
    if entry.name[entry.name.rfind(".") :] in _STATIC_TYPES and entry.name != "index.html"
)
_COOKIE = "uwbswarm_token"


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
    allow_origins : sequence of str
        Web origins (``https://dash.example:8443``) whose pages may also read the view, besides its own.
    token : str, optional
        The access token; by default one is drawn when ``host`` is not a loopback address, and none is
        needed on loopback (module notes).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        anchors: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
        history: int = 60_000,
        playback: list[dict[str, Any]] | None = None,
        allow_origins: Sequence[str] = (),
        token: str | None = None,
    ) -> None:
        origins = [_origin(o) for o in allow_origins]
        self.allow_origins = frozenset(origins)
        loopback = _is_loopback(host)
        self.token = token if token is not None else (None if loopback else secrets.token_urlsafe(18))
        names = {"localhost", host.lower().strip("[]")}
        if not loopback:
            names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
        names |= {urlsplit(o).hostname or "" for o in origins}
        self._host_names = frozenset(n for n in names if n)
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
            # Accepted sockets inherit the small send buffer (module notes: no backlog for a slow page).
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SEND_BUFFER)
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
        guarded = _Guard(app, self)
        config = uvicorn.Config(guarded, log_level="warning", lifespan="off", timeout_graceful_shutdown=1)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._serve, name="uwbswarm-web", daemon=True)
        self._started = threading.Event()
        self._thread.start()
        if not self._started.wait(10.0):
            raise ConfigError(f"web view on {self.url} did not start within 10 s")

    @property
    def url(self) -> str:
        """The page's address, with the token when one is needed."""
        base = f"http://{self.host}:{self.port}/"
        return base if self.token is None else f"{base}?token={self.token}"

    def allows(self, scope: Scope) -> int:
        """0 when the request of ``scope`` may be served, else the HTTP status to refuse it (403)."""
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", ())}
        host = headers.get("host", "")
        if not self._host_ok(host):
            return 403
        origin = headers.get("origin")
        if origin is not None:
            scheme = "https" if scope.get("scheme") in ("https", "wss") else "http"
            if origin.lower() != f"{scheme}://{host.lower()}" and _origin(origin) not in self.allow_origins:
                return 403
        if self.token is not None and not _token_ok(self.token, scope, headers):
            return 403
        return 0

    def _host_ok(self, host: str) -> bool:
        try:
            name = urlsplit(f"//{host}").hostname
        except ValueError:
            return False
        if not name:
            return False
        try:
            ipaddress.ip_address(name)
            return True  # an address literal cannot be rebound to this machine by DNS
        except ValueError:
            return name.lower() in self._host_names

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
        # Only the files the page needs, by exact name: a NUL byte or a 10,000-character name never
        # reaches the file system.
        name = request.path_params["name"]
        if name not in _STATIC_NAMES:
            return Response("not found", status_code=404)
        return Response(_asset(name), media_type=_STATIC_TYPES[name[name.rfind(".") :]])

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


class _Guard:
    """ASGI middleware: refuse what :meth:`WebView.allows` refuses; set the token cookie on the page."""

    def __init__(self, app: ASGIApp, view: WebView) -> None:
        self.app = app
        self.view = view

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        status = self.view.allows(scope)
        if status:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})  # before accept: a 403 response
            else:
                await Response("forbidden", status_code=status)(scope, receive, send)
            return
        token = self.view.token
        if token is None or scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                cookie = f"{_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict"
                message = {
                    **message,
                    "headers": [*message.get("headers", []), (b"set-cookie", cookie.encode())],
                }
            await send(message)

        await self.app(scope, receive, send_with_cookie)


def _token_ok(token: str, scope: Scope, headers: dict[str, str]) -> bool:
    """Whether the request carries ``token`` (query, ``Authorization: token``, or the cookie)."""
    given = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [""])[0]
    auth = headers.get("authorization", "")
    if auth.lower().startswith("token "):
        given = given or auth[6:].strip()
    if not given and "cookie" in headers:
        jar: SimpleCookie = SimpleCookie()
        try:
            jar.load(headers["cookie"])
        except CookieError:  # a malformed cookie header carries no token
            return False
        given = jar[_COOKIE].value if _COOKIE in jar else ""
    return hmac.compare_digest(given.encode(), token.encode())


def _is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback address literals (127.0.0.0/8, ::1)."""
    name = host.strip("[]").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def _origin(origin: str) -> str:
    """An origin as browsers send it: lower-case ``scheme://host[:port]``, no path, no trailing slash."""
    return origin.strip().rstrip("/").lower()


def _json(body: dict[str, Any]) -> Response:
    """A JSON response through :func:`~uwbswarm.live.records.dumps` (NaN as null, unlike Starlette's)."""
    return Response(dumps(body), media_type="application/json")


def _put(queue: asyncio.Queue[str | None], item: str | None) -> None:
    """Queue without waiting; a full queue loses its oldest message (a page that cannot keep up)."""
    if queue.full():
        queue.get_nowait()
    queue.put_nowait(item)
