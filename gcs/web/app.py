"""The web view's ASGI app (Starlette): the page, the live WebSocket, the run browser.

Read-only by construction: the only routes are GET (HEAD) pages and JSON and one WebSocket
that only sends; no route reaches a session's commands, the link or a file write. The
:class:`Guard` middleware, in front of every route, refuses

* any method but GET and HEAD (405), a request with a body (413), a request target longer
  than :data:`MAX_TARGET` bytes (414), headers above :data:`MAX_HEADERS` bytes (431; uvicorn
  itself drops a head that stays incomplete beyond 16 KiB);
* without the right token (when one is set): 401, or the WebSocket closed before accept
  (the token: query ``token=`` or header ``X-GCS-Token``, compared in constant time); only
  ``/static/*`` (the page's own code and style, no flight data) is served without it.

The WebSocket (``/ws``) accepts at most ``max_clients`` pages at once (more are closed with
1013 "try again later"); it sends the feed's init document, then each new frame; a page that
has fallen behind the feed's bounded frame buffer gets the init again; a send that does not
complete in :data:`SEND_TIMEOUT_S` closes that page. What a page sends is read and dropped
(frames above the server's ``ws_max_size`` and malformed frames end that connection only).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send
from starlette.websockets import WebSocket, WebSocketDisconnect

from gcs.web.feed import LiveFeed
from gcs.web.runs import PathRefused, ReplayCache, list_runs, run_files, served_file

STATIC = Path(__file__).parent / "static"
#: Longest request target (path + query) accepted, bytes.
MAX_TARGET = 2048
#: Largest request head (all header names and values) accepted, bytes.
MAX_HEADERS = 16 * 1024
#: Wall seconds a WebSocket send may take before that page is dropped.
SEND_TIMEOUT_S = 2.0
#: How often a page's sender looks for a new frame (s); the feed makes them at <= 10 Hz.
POLL_S = 0.05


def token_ok(expected: str | None, given: str | None) -> bool:
    """True when no token is required, or ``given`` equals it (constant-time compare)."""
    if not expected:
        return True
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8"))


def _given_token(scope: Scope) -> str | None:
    for k, v in scope.get("headers", []):
        if k == b"x-gcs-token":
            return v.decode("latin-1")
    q = parse_qs(scope.get("query_string", b"").decode("latin-1"))
    vals = q.get("token")
    return vals[0] if vals else None


class Guard:
    """ASGI middleware: methods, sizes and the token (see the module docstring)."""

    def __init__(self, app: ASGIApp, token: str | None) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        target = len(scope.get("raw_path") or b"") + len(scope.get("query_string") or b"")
        head = sum(len(k) + len(v) for k, v in scope.get("headers", []))
        if scope["type"] == "websocket":
            too_big = target > MAX_TARGET or head > MAX_HEADERS
            if too_big or not token_ok(self.token, _given_token(scope)):
                await send({"type": "websocket.close", "code": 1008})
                return
            await self.app(scope, receive, send)
            return
        refusal = self._refusal(scope, target, head)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        await self.app(scope, receive, send)

    def _refusal(self, scope: Scope, target: int, head: int) -> Response | None:
        if scope["method"] not in ("GET", "HEAD"):
            return PlainTextResponse("read-only: GET only\n", 405, headers={"Allow": "GET, HEAD"})
        if target > MAX_TARGET:
            return PlainTextResponse("request target too long\n", 414)
        if head > MAX_HEADERS:
            return PlainTextResponse("request headers too large\n", 431)
        headers = dict(scope.get("headers", []))
        length = headers.get(b"content-length", b"0").strip()
        if b"transfer-encoding" in headers or (length not in (b"", b"0")):
            return PlainTextResponse("no request bodies\n", 413)
        public = scope.get("path", "").startswith("/static/")  # the page's code, no data
        if not public and not token_ok(self.token, _given_token(scope)):
            return PlainTextResponse("token required\n", 401)
        return None


class LiveSocket:
    """The ``/ws`` endpoint over one feed, with its page cap (see the module docstring)."""

    def __init__(self, feed: LiveFeed | None, max_clients: int) -> None:
        self.feed = feed
        self.max_clients = max_clients
        self.clients = 0
        self.refused = 0
        #: the last feed seq sent to each connected page (keyed by connection)
        self._sent: dict[int, int] = {}

    def caught_up(self, seq: int) -> bool:
        """True when every connected page has been sent the feed up to ``seq`` (a page that
        is dropped, e.g. for a send that timed out, no longer counts)."""
        return all(s >= seq for s in list(self._sent.values()))

    async def endpoint(self, ws: WebSocket) -> None:
        if self.feed is None or self.clients >= self.max_clients:
            self.refused += 1  # told "try again later" (a browser shows no reason before accept)
            await ws.accept()
            await ws.close(code=1013)
            return
        self.clients += 1
        try:
            await ws.accept()
            reader = asyncio.create_task(self._drain(ws))
            try:
                await self._send_loop(ws, reader)
            finally:
                reader.cancel()
                with contextlib.suppress(BaseException):
                    await reader
        except (WebSocketDisconnect, RuntimeError, OSError, TimeoutError):
            pass
        finally:
            self.clients -= 1
            with contextlib.suppress(Exception):
                await ws.close()

    @staticmethod
    async def _drain(ws: WebSocket) -> None:
        """Read and drop what the page sends, until it goes away."""
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return

    async def _send_loop(self, ws: WebSocket, reader: asyncio.Task) -> None:
        assert self.feed is not None
        feed = self.feed
        key = id(ws)
        seq, text = feed.initial()
        try:
            await asyncio.wait_for(ws.send_text(text), SEND_TIMEOUT_S)
            self._sent[key] = seq
            await self._follow(ws, reader, feed, seq)
        finally:
            self._sent.pop(key, None)

    async def _follow(self, ws: WebSocket, reader: asyncio.Task, feed: LiveFeed, seq: int) -> None:
        key = id(ws)
        while not reader.done():
            await asyncio.sleep(POLL_S)
            frames = feed.frames_since(seq)
            if frames is None:  # fell behind the buffer: the whole state again
                seq, text = feed.initial()
                frames = [text]
            else:
                seq += len(frames)
            for text in frames:
                await asyncio.wait_for(ws.send_text(text), SEND_TIMEOUT_S)
            self._sent[key] = seq


def build_app(
    feed: LiveFeed | None,
    runs_root: Path | None,
    *,
    token: str | None = None,
    max_clients: int = 16,
    tiles: str | None = None,
) -> Starlette:
    """The app: ``/`` the page, ``/static/*``, ``/ws`` (live; refused without a feed),
    ``/api/info``, ``/api/runs``, ``/api/run/{path}``, ``/api/replay/{path}`` and
    ``/runs/{path}`` (a run's files) under ``runs_root`` (None: no run browser). ``tiles``: a
    checked map-tile URL template (:func:`gcs.web.server.check_tiles`) the page draws under
    a geographic mission's grid; the page fetches them itself, the server never does."""
    live = LiveSocket(feed, max_clients)
    replays = ReplayCache()
    root = None if runs_root is None else Path(runs_root)

    def need_root() -> Path:
        if root is None or not root.is_dir():
            raise PathRefused("no run folder")
        return root

    async def index(_: Request) -> Response:
        return FileResponse(STATIC / "index.html", media_type="text/html; charset=utf-8")

    async def info(_: Request) -> Response:
        return JSONResponse(
            {
                "live": feed is not None,
                "runs": root is not None,
                "title": "" if feed is None else feed.title,
                "clients": live.clients,
                "max_clients": live.max_clients,
                "tiles": tiles,
            }
        )

    async def runs(_: Request) -> Response:
        return JSONResponse(await run_in_threadpool(list_runs, need_root()))

    async def run(request: Request) -> Response:
        return JSONResponse(
            await run_in_threadpool(run_files, need_root(), request.path_params["path"])
        )

    async def replay(request: Request) -> Response:
        return JSONResponse(
            await run_in_threadpool(replays.replay, need_root(), request.path_params["path"])
        )

    async def run_file(request: Request) -> Response:
        path, media = served_file(need_root(), request.path_params["path"])
        return FileResponse(path, media_type=media)

    async def refused(_: Request, exc: Exception) -> Response:
        return PlainTextResponse(f"refused: {exc}\n", 404)

    routes: list[Any] = [
        Route("/", index),
        Route("/api/info", info),
        Route("/api/runs", runs),
        Route("/api/run/{path:path}", run),
        Route("/api/replay/{path:path}", replay),
        Route("/runs/{path:path}", run_file),
        WebSocketRoute("/ws", live.endpoint),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, exception_handlers={PathRefused: refused})
    app.state.live = live
    app.state.replays = replays
    app.add_middleware(Guard, token=token)
    return app
